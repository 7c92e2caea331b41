#![no_main]
//! `cargo fuzz run potentiometer`: the target `potentiometer` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::potentiometer(data);
});
