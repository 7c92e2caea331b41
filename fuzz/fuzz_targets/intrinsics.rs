#![no_main]
//! `cargo fuzz run intrinsics`: the target `intrinsics` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::intrinsics(data);
});
