//! Vision: camera models, AprilTag detection, markers and the synthetic scene renderer.
//! No async, no network.

pub mod camera;
pub mod detection;
pub mod family;
pub mod image_io;
pub(crate) mod lagrange_table;
pub mod marker;
pub mod noise;
pub(crate) mod normal;
pub(crate) mod pixel_footprint;
pub mod refine;
pub mod render;
pub(crate) mod step_table;
pub mod tracking;

pub use camera::{CameraError, CameraModel, Distortion, Intrinsics, Projection};
pub use detection::{Detection, Detector, DetectorError, DetectorSettings, WhiteBlackDiff};
pub use family::{TagBitmap, TagFamily};
pub use marker::{BoardTag, MarkerBoard, MarkerError};
pub use refine::{
    FitMemory, FitStart, NotRefined, RefineError, RefineSettings, Refined, refine_corners,
    refine_corners_from, refine_detections, refine_detections_from,
};
pub use tracking::{Region, Tracker, TrackerStats, TrackingSettings};
