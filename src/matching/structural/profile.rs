//! TEMPORARY profiling of the registration (env SCCLOC_MATCH_PROFILE=1): waits for the GPU at
//! every lap and accumulates wall time per key; printed per registration to stderr.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::time::Instant;

use crate::gpu::GpuContext;

thread_local! {
    static P: RefCell<Option<(Instant, BTreeMap<String, (f64, usize)>)>> = const { RefCell::new(None) };
}

pub fn enabled() -> bool {
    std::env::var_os("SCCLOC_MATCH_PROFILE").is_some()
}

pub fn start() {
    if enabled() {
        P.with(|p| *p.borrow_mut() = Some((Instant::now(), BTreeMap::new())));
    }
}

pub fn lap(ctx: &GpuContext, key: &str) {
    if !enabled() {
        return;
    }
    let _ = ctx.wait("profile");
    P.with(|p| {
        if let Some((t, m)) = p.borrow_mut().as_mut() {
            let e = m.entry(key.to_string()).or_default();
            e.0 += t.elapsed().as_secs_f64();
            e.1 += 1;
            *t = Instant::now();
        }
    });
}

pub fn note(key: &str, n: usize) {
    if !enabled() {
        return;
    }
    P.with(|p| {
        if let Some((_, m)) = p.borrow_mut().as_mut() {
            let e = m.entry(key.to_string()).or_default();
            e.0 += n as f64;
            e.1 += 1;
        }
    });
}

pub fn finish() {
    if !enabled() {
        return;
    }
    P.with(|p| {
        if let Some((_, m)) = p.borrow_mut().take() {
            let total: f64 = m.iter().filter(|(k, _)| !k.starts_with('#')).map(|(_, v)| v.0).sum();
            eprintln!("register profile: total {total:.3} s, readbacks 0");
            for (k, (t, n)) in &m {
                eprintln!("  {k:<40} {t:>9.3} x{n}");
            }
        }
    });
}
