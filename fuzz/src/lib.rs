//! The fuzz targets (`../targets.rs`) with the app's modules they reach, compiled in from
//! `server/app/src` as in the binary's crate root (the targets name them `crate::site`, …), as
//! `tests/fuzz_inputs.rs` does for the short run.

#[allow(dead_code)]
#[path = "../../server/app/src/board_layout.rs"]
mod board_layout;
// Has its own `allow(dead_code)`.
#[path = "../../server/app/src/calibration_files.rs"]
mod calibration_files;
#[allow(dead_code)]
#[path = "../../server/app/src/estimation.rs"]
mod estimation;
#[allow(dead_code)]
#[path = "../../server/app/src/frames.rs"]
mod frames;
#[allow(dead_code)]
#[path = "../../server/app/src/guidance_pipeline.rs"]
mod guidance_pipeline;
#[allow(dead_code)]
#[path = "../../server/app/src/layout.rs"]
mod layout;
#[allow(dead_code)]
#[path = "../../server/app/src/potentiometer.rs"]
mod potentiometer;
#[allow(dead_code)]
#[path = "../../server/app/src/site.rs"]
mod site;
#[allow(dead_code)]
#[path = "../../server/app/src/site_calibration.rs"]
mod site_calibration;
#[allow(dead_code)]
#[path = "../../server/app/src/survey.rs"]
mod survey;
#[allow(dead_code)]
#[path = "../../server/app/src/v4l_source/config.rs"]
mod v4l_source;
#[allow(dead_code)]
#[path = "../../server/app/src/recorder"]
mod recorder {
    pub mod records;
    pub mod session;
    pub mod writer;
}
/// What `potentiometer.rs` takes from the (server-side) pipeline module.
#[allow(dead_code)]
mod pipeline {
    pub fn now_s() -> f64 {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64())
    }
}

#[path = "../targets.rs"]
pub mod targets;

pub const REPO_ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
