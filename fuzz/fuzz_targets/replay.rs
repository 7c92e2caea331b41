#![no_main]
//! `cargo fuzz run replay`: the target `replay` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::replay(data);
});
