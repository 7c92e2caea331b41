#![no_main]
//! `cargo fuzz run stick`: the target `stick` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::stick(data);
});
