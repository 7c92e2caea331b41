#![no_main]
//! `cargo fuzz run board_layout`: the target `board_layout` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    digsight_fuzz::targets::board_layout(data);
});
