#![no_main]
//! `cargo fuzz run survey`: the target `survey` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::survey(data);
});
