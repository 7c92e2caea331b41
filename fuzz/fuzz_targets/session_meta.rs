#![no_main]
//! `cargo fuzz run session_meta`: the target `session_meta` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::session_meta(data);
});
