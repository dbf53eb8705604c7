//! CPU-only: every shaders/*.wgsl is registered (preludes appended to the shaders naming them),
//! every module as compiled parses and validates with naga, and every uniform struct's size
//! matches its Rust mirror.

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
        if f.starts_with("prelude_") {
            assert!(SHADERS.iter().any(|s| s.preludes.contains(&f.as_str())), "shaders/{f}.wgsl is appended to no shader in gpu::shaders::SHADERS");
        } else {
            assert!(SHADERS.iter().any(|s| s.name == f), "shaders/{f}.wgsl is not in gpu::shaders::SHADERS");
        }
    }
    let read = |n: &str| std::fs::read_to_string(dir.join(format!("{n}.wgsl"))).unwrap_or_else(|e| panic!("shaders/{n}.wgsl: {e}"));
    for s in SHADERS {
        assert!(!s.name.starts_with("prelude_"), "{}: a prelude registered as a shader", s.name);
        let mut want = read(s.name);
        for p in s.preludes {
            assert!(p.starts_with("prelude_"), "{}: {p} is not a prelude", s.name);
            want.push_str(&read(p));
        }
        assert_eq!(s.source, want, "{}: registered source differs from the file and its preludes", s.name);
    }
}

#[test]
fn every_shader_validates() {
    // Every module as compiled (each file with its preludes appended).
    for s in SHADERS {
        let module = parse(s.name, s.source);
        let mut v = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all());
        if let Err(e) = v.validate(&module) {
            panic!("{}.wgsl fails validation: {}", s.name, e.emit_to_string(s.source));
        }
    }
}

#[test]
fn uniform_structs_match_rust_layout() {
    for (shader, strukt, rust_size) in UNIFORM_LAYOUTS {
        let src = SHADERS.iter().find(|s| s.name == *shader).unwrap_or_else(|| panic!("{shader} not registered")).source;
        let module = parse(shader, src);
        let found = module.types.iter().find_map(|(_, ty)| match (&ty.name, &ty.inner) {
            (Some(n), naga::TypeInner::Struct { span, .. }) if n == strukt => Some(*span as usize),
            _ => None,
        });
        let span = found.unwrap_or_else(|| panic!("{shader}.wgsl has no struct {strukt}"));
        assert_eq!(span, *rust_size, "{shader}.wgsl struct {strukt}: WGSL size {span}, Rust size {rust_size}");
    }
}
