//! CPU-only: every shaders/*.wgsl parses and validates with naga, is registered, and every
//! uniform struct's size matches its Rust mirror.

use scc_loc::gpu::shaders::{SHADERS, UNIFORM_LAYOUTS};

fn parse(name: &str, src: &str) -> naga::Module {
    naga::front::wgsl::parse_str(src).unwrap_or_else(|e| panic!("{name}.wgsl: {}", e.emit_to_string(src)))
}

#[test]
fn every_shader_file_is_registered() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut files: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.strip_suffix(".wgsl")).map(str::to_string))
        .collect();
    files.sort();
    for f in &files {
        assert!(SHADERS.iter().any(|(n, _)| n == f), "shaders/{f}.wgsl is not in gpu::shaders::SHADERS");
    }
    for (n, src) in SHADERS {
        let on_disk = std::fs::read_to_string(dir.join(format!("{n}.wgsl"))).unwrap();
        assert_eq!(&on_disk, src, "{n}: registered source differs from the file");
    }
}

#[test]
fn every_shader_validates() {
    for (name, src) in SHADERS {
        let module = parse(name, src);
        let mut v = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all());
        if let Err(e) = v.validate(&module) {
            panic!("{name}.wgsl fails validation: {}", e.emit_to_string(src));
        }
    }
}

#[test]
fn uniform_structs_match_rust_layout() {
    for (shader, strukt, rust_size) in UNIFORM_LAYOUTS {
        let src = SHADERS.iter().find(|(n, _)| n == shader).unwrap_or_else(|| panic!("{shader} not registered")).1;
        let module = parse(shader, src);
        let found = module.types.iter().find_map(|(_, ty)| match (&ty.name, &ty.inner) {
            (Some(n), naga::TypeInner::Struct { span, .. }) if n == strukt => Some(*span as usize),
            _ => None,
        });
        let span = found.unwrap_or_else(|| panic!("{shader}.wgsl has no struct {strukt}"));
        assert_eq!(span, *rust_size, "{shader}.wgsl struct {strukt}: WGSL size {span}, Rust size {rust_size}");
    }
}
