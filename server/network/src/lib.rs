//! digsight-network: the estimation mathematics of the camera-marker network. Pure math, no I/O.
//!
//! Now: the SE(3) toolkit every estimator here shares ([`se3`]: exp/log, adjoint, Jacobians,
//! with the crate's pose and covariance conventions), the plane homography ([`homography`]),
//! IPPE for a plane's two candidate poses ([`ippe`]) and the single-marker pose refined on the
//! pixel reprojection error with its Gauss–Newton covariance ([`marker_pose`]).
//!
//! Later (paper sections 3 and 4): the camera-marker graph and its initialisation by graph paths,
//! bundle adjustment of the whole network with a robust loss, the covariance of the result
//! including the calibration's, and the prediction of the covariance a planned layout can give.
//!
//! Conventions (see [`se3`]): `T_a_b` maps frame-b coordinates to frame a; tangent vectors and
//! covariances are (rotation, translation) with the perturbation on the left, `T' = exp(δ)·T`.

pub mod homography;
pub mod ippe;
pub mod marker_pose;
pub mod se3;

#[cfg(test)]
mod testing;

pub use homography::{Homography, HomographyError};
pub use ippe::{IppeError, IppeSolution, ippe, pose_from_homography};
pub use marker_pose::{
    DEFAULT_AMBIGUITY_THRESHOLD, LmSettings, MarkerPose, MarkerPoseError, MarkerPoseSettings,
    PoseSolution, estimate_marker_pose, planar_pose, refine_pose,
};
pub use se3::{adjoint, exp_se3, exp_so3, local_left, log_se3, log_so3, retract_left};
