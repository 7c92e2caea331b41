//! Machine kinematics, design profiles, cut/fill and utility clearance. Pure: no I/O beyond
//! parsing the text it is handed.
//!
//! - [`linkage`]: the bucket cylinder and four-bar linkage in the stick's plane, from cylinder
//!   stroke to bucket angle (with its analytic derivative, so potentiometer noise can be
//!   propagated) and to teeth positions in the stick frame; plus [`linkage::PotentiometerMap`],
//!   a least-squares polynomial calibration from a potentiometer reading to bucket angle.
//! - [`stick_calibration`]: from a total-station survey of the bucket pin and teeth at a few
//!   stick/bucket positions, plus the camera network's stick-marker poses, the pin frame in the
//!   marker frame, the teeth in the bucket frame and the bucket angle at each position (jointly
//!   weighted, with covariances, χ² test and gross-shot rejection), and from those the
//!   potentiometer map and a check of the linkage model.
//! - [`landxml`]: what every LandXML reader shares (units, namespaced lookup, points in the
//!   project frame, errors with file, line and element).
//! - [`design`]: alignments, profiles, cross-sections, TIN surfaces and the native JSON trench;
//!   station, offset and design elevation.
//! - [`utilities`]: buried utilities (LandXML pipe networks, GeoJSON), clearance with its k-σ
//!   buffer, alarm levels with hysteresis.
//! - [`kinematics`]: stick pose and bucket stroke → pin, bucket angle, teeth in the world with
//!   their covariance.
//! - [`fix`]: the per-frame guidance result the server streams.

pub mod design;
pub mod fix;
pub mod kinematics;
pub mod landxml;
pub mod linkage;
pub mod stick_calibration;
pub mod utilities;

pub use stick_calibration::{
    StickCalibration, StickCalibrationError, StickPosition, StickSettings, SurveyedPoint,
    calibrate as calibrate_stick,
};
