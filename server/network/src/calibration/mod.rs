//! Intrinsic calibration of one camera from views of a flat board of tags (issue 4, item 1).
//!
//! Two stages:
//!
//! 1. [`zhang`]: Zhang's closed form. Per view, the homography from the board plane (z = 0,
//!    metres) to pixels; the zero-skew constraints on `B = K⁻ᵀK⁻¹` solved by SVD give fx, fy, cx,
//!    cy, and `K⁻¹H` (orthonormalised by SVD) each view's pose. Distortion starts at zero.
//! 2. [`intrinsics`]: Levenberg–Marquardt over the intrinsic vector `[fx, fy, cx, cy, k1, k2, p1,
//!    p2, k3]` (the distortion terms free or held as configured) and every view's pose
//!    `T_camera_board` (left perturbation, (rotation, translation)), with analytic Jacobians and
//!    dense normal equations; the covariance of the intrinsics is `σ² (JᵀJ)⁻¹` marginalised over
//!    the poses.
//!
//! The input is one [`CalibrationView`] per image: board points (z = 0 in the board frame) and
//! the pixels they were detected at, e.g. from AprilTag detections of a [`MarkerBoard`] by
//! [`CalibrationView::from_detections`].
//!
//! 3. [`model_selection`]: which distortion terms the data call for (nested-model tests of the
//!    candidate fits, the residuals' structure across the image), and [`field_error`]: the
//!    field error over the image that the intrinsics' covariance implies.
//!
//! [`cluster`]: extrinsic calibration of rigidly connected cameras from surveyed markers (paper
//! §3.2, fig. 6): every camera's world pose and its pose relative to a reference camera, with
//! their joint covariance, optionally refining the intrinsics against their prior.

pub mod cluster;
pub mod field_error;
pub mod intrinsics;
pub mod model_selection;
pub mod zhang;

use digsight_vision::{Detection, MarkerBoard};
use nalgebra::{Point2, Point3};

pub use cluster::{
    ClusterCalibration, ClusterCamera, ClusterError, ClusterObservation, ClusterSettings,
    MIN_INTRINSICS_RCOND, ObservationFit, Parameter, ParameterBlock, RefinedIntrinsics,
    RelativePose, SurveyedMarker, UnmatchedTag, calibrate_cluster, observations_from_detections,
};
pub use field_error::{
    FieldErrorReport, FieldPoint, field_difference, field_error, max_field_difference,
    ray_covariance,
};
pub use intrinsics::{
    Calibration, CalibrationSettings, RejectedView, ViewRejection, ViewResiduals, calibrate,
    view_residuals,
};
pub use model_selection::{
    CandidateFit, DistortionModel, ModelSelection, ModelWarning, NestedTest, ResidualStructure,
    select_distortion_model,
};
pub use zhang::{pose_from_homography_k, zhang_intrinsics};

/// One image of the board: board-frame points (z = 0, metres) and their detected pixels.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CalibrationView {
    pub board_points: Vec<Point3<f64>>,
    pub pixels: Vec<Point2<f64>>,
}

impl CalibrationView {
    /// The corners of every detection of `board`'s family whose id is on the board, matched to
    /// their board positions (AprilTag's corner order on both sides). Other detections are
    /// ignored; a tag detected twice (which a decoded grid should never give) is used once.
    pub fn from_detections(board: &MarkerBoard, detections: &[Detection]) -> Self {
        let mut view = CalibrationView::default();
        let mut used: Vec<u32> = Vec::new();
        for d in detections {
            if d.family != board.family || used.contains(&d.id) {
                continue;
            }
            if let Some(corners) = board.corners_of(d.id) {
                used.push(d.id);
                view.board_points.extend_from_slice(&corners);
                view.pixels.extend_from_slice(&d.corners);
            }
        }
        view
    }

    pub fn len(&self) -> usize {
        self.pixels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }
}

/// Why a calibration failed as a whole.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("{usable} usable views, at least {needed} are needed")]
    TooFewViews {
        usable: usize,
        needed: usize,
        rejected: Vec<RejectedView>,
    },
    #[error("degenerate geometry: {0}")]
    Degenerate(String),
    #[error("Levenberg–Marquardt did not converge in {iterations} iterations (RMS {rms_px} px)")]
    NotConverged { iterations: usize, rms_px: f64 },
}

#[cfg(test)]
mod tests {
    use super::*;
    use digsight_vision::TagFamily;

    fn detection(family: TagFamily, id: u32, offset: f64) -> Detection {
        Detection {
            family,
            id,
            hamming: 0,
            decision_margin: 50.0,
            center: Point2::new(offset, offset),
            corners: std::array::from_fn(|k| Point2::new(offset + k as f64, offset - k as f64)),
            corner_covariance: None,
            corner_standing_covariance: None,
        }
    }

    #[test]
    fn detections_are_matched_to_board_corners_by_id() {
        let board = MarkerBoard::grid(TagFamily::Tag36h11, 2, 3, 0.04, 0.01, 10);
        let detections = vec![
            detection(TagFamily::Tag36h11, 12, 100.0),
            detection(TagFamily::Tag36h11, 3, 200.0), // not on the board
            detection(TagFamily::Tag25h9, 11, 300.0), // other family
            detection(TagFamily::Tag36h11, 15, 400.0),
            detection(TagFamily::Tag36h11, 12, 500.0), // duplicate: the first is kept
        ];
        let view = CalibrationView::from_detections(&board, &detections);
        assert_eq!(view.len(), 8);
        assert_eq!(view.board_points[..4], board.corners_of(12).unwrap());
        assert_eq!(view.board_points[4..], board.corners_of(15).unwrap());
        assert_eq!(view.pixels[..4], detections[0].corners);
        assert_eq!(view.pixels[4..], detections[3].corners);
    }
}
