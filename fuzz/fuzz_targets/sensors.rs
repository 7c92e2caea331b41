#![no_main]
//! `cargo fuzz run sensors`: the target `sensors` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::sensors(data);
});
