#![no_main]
//! `cargo fuzz run image`: the target `image` of fuzz/targets.rs (fuzz/README.md).

libfuzzer_sys::fuzz_target!(
    init: {
        // `image_io` turns zune-jpeg's panics on damaged files into errors (catch_unwind), but
        // libfuzzer-sys's panic hook aborts before the unwinding gets there: let those through.
        let abort = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !info.location().is_some_and(|l| l.file().contains("/zune-jpeg-")) {
                abort(info);
            }
        }));
    },
    |data: &[u8]| {
        digsight_fuzz::targets::image(data);
    }
);
