//! Fuzz target `tiff`: see [`harness::tiff`].
#![no_main]

#[path = "../harness.rs"]
#[allow(dead_code)]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = harness::tiff(data);
});
