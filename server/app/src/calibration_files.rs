//! Calibration result files: what `digsight calibrate …` writes and the estimator reads.
//!
//! Three JSON formats, each with `"kind"` and `"format_version": 1`; unknown fields are refused
//! and loading checks every number (finite), size, covariance (symmetric and positive
//! semi-definite within 1e-9 relative) and quaternion (unit within 1e-9), naming the file and
//! the field on error (`calib/bench.json: covariance: row 3 has 8 entries, expected 9`).
//!
//! - `kind = "intrinsics"` ([`IntrinsicsFile`]): one camera's `width`, `height`, `intrinsics`
//!   `{fx, fy, cx, cy, k1, k2, p1, p2, k3}` (px; (0, 0) at the centre of the top-left pixel),
//!   their 9×9 `covariance` in that order (zero rows for fixed parameters), `sigma_px`,
//!   `rms_px`, `views_used`, per image `views` `{image, used, rms_px, rejected}`, the `board`
//!   layout, an optional `model_check` (how the distortion model was chosen, every candidate's
//!   fit and test, the field error and any warnings), `created` (RFC 3339 UTC) and
//!   `digsight_version`.
//! - `kind = "cluster"` ([`ClusterFile`]): the `reference` camera, each camera's
//!   `pose_in_reference` and its 6×6 `covariance`, optional refined `intrinsics`, `rms_px`,
//!   `observations`, `markers`, `created`, `digsight_version`.
//! - `kind = "stick"` ([`StickFile`]): the `marker`, `marker_in_pin` and its 6×6 `covariance`,
//!   `teeth` `{left, centre, right}` positions in the bucket frame with 3×3 covariances, an
//!   optional `potentiometer` fit, `rms_mm`, `positions`, `rejected_shots`, `created`,
//!   `digsight_version`.
//!
//! Poses are `{"translation": [x, y, z], "quaternion": [w, x, y, z]}`, metres. Matrices are
//! arrays of rows. 6×6 pose covariances are ordered (rotation, translation) and are left
//! perturbations in the parent frame: `T_true = exp(δ)·T` (DESIGN.md's convention).
//!
//! [`load_intrinsics`] also imports Kalibr, OpenCV and ROS YAML (see [`yaml`]).

// The cluster and stick files, and the loaders, have their writers and readers still to come
// (`calibrate cluster`, `calibrate stick`, the estimator); until then parts of this API are unused.
#![allow(dead_code)]

#[path = "calibration_files/cluster.rs"]
pub mod cluster;
#[path = "calibration_files/common.rs"]
pub mod common;
#[path = "calibration_files/intrinsics.rs"]
pub mod intrinsics;
#[path = "calibration_files/kalibr.rs"]
mod kalibr;
#[path = "calibration_files/opencv.rs"]
mod opencv;
#[path = "calibration_files/stick.rs"]
pub mod stick;
#[path = "calibration_files/yaml.rs"]
pub mod yaml;

#[cfg(test)]
#[path = "calibration_files/tests.rs"]
mod tests;

use std::path::Path;

use anyhow::Context;

// The API for the readers to come (see above).
#[allow(unused_imports)]
pub use cluster::{CameraIntrinsics, ClusterCamera, ClusterFile};
#[allow(unused_imports)]
pub use common::{FORMAT_VERSION, digsight_version, now_rfc3339};
#[allow(unused_imports)]
pub use intrinsics::{
    BoardRecord, CandidateRecord, FieldPointRecord, IntrinsicsCovariance, IntrinsicsFile,
    IntrinsicsSource, ModelCheckRecord, NestedTestRecord, ViewRecord,
};
#[allow(unused_imports)]
pub use stick::{Potentiometer, StickFile, Teeth, Tooth};

/// A camera's intrinsics from any file digsight reads, told apart by content: digsight's JSON
/// (`"kind": "intrinsics"`), a Kalibr camchain or camera YAML, an OpenCV FileStorage YAML or a
/// ROS `camera_info` YAML. `camera` picks one camera of a Kalibr camchain (by key, `cam1`, or by
/// rostopic name, `left` for `/left/image_raw`) and names the result; for digsight's JSON it must
/// be the file's camera. Imports have no covariance: check
/// [`IntrinsicsFile::covariance_warning`].
pub fn load_intrinsics(path: &Path, camera: Option<&str>) -> anyhow::Result<IntrinsicsFile> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the intrinsics file {}", path.display()))?;
    parse_intrinsics(path, &text, camera)
}

/// [`load_intrinsics`] of a file's text; `path` names it in errors.
pub fn parse_intrinsics(
    path: &Path,
    text: &str,
    camera: Option<&str>,
) -> anyhow::Result<IntrinsicsFile> {
    if !text.trim_start().starts_with('{') {
        return yaml::import_yaml(path, text, camera);
    }
    let file = IntrinsicsFile::parse(path, text)?;
    match camera {
        Some(wanted) if wanted != file.camera => Err(anyhow::anyhow!(
            "{}: camera: the file is camera {:?}'s, expected {wanted:?}",
            path.display(),
            file.camera
        )),
        _ => Ok(file),
    }
}
