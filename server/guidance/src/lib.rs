//! Machine kinematics, design profiles, cut/fill and utility clearance.
//!
//! So far only the bucket linkage is here (issue 4):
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
//!
//! Design profiles, cut/fill and utility clearance come with issue 5; nothing here pretends to
//! compute them yet.

pub mod linkage;
pub mod stick_calibration;

pub use stick_calibration::{
    StickCalibration, StickCalibrationError, StickPosition, StickSettings, SurveyedPoint,
    calibrate as calibrate_stick,
};
