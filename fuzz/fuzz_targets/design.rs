#![no_main]
//! `cargo fuzz run design`: the target `design` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::design(data);
});
