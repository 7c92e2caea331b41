#![no_main]
//! `cargo fuzz run session_logs`: the target `session_logs` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::session_logs(data);
});
