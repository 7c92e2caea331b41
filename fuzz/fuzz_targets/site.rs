#![no_main]
//! `cargo fuzz run site`: the target `site` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::site(data);
});
