#![no_main]
//! `cargo fuzz run cluster`: the target `cluster` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::cluster(data);
});
