#![no_main]
//! `cargo fuzz run utilities`: the target `utilities` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::utilities(data);
});
