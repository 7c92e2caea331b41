//! digsight-network: the estimation mathematics of the camera-marker network (paper sections 3
//! and 4). Pure math, no I/O.
//!
//! Where each concept lives:
//!
//! | concept | module |
//! | --- | --- |
//! | SE(3): exp/log, adjoint, Jacobians, the pose and covariance conventions | [`se3`] |
//! | plane homography; IPPE's two poses of a plane | [`homography`], [`mod@ippe`] |
//! | one marker's pose in one camera, with its covariance and ambiguity verdict | [`marker_pose`] |
//! | the network: nodes, known-pose constraints, rigid groups | [`graph`] |
//! | per-frame observations, built from detections | [`observation`] |
//! | initial poses by best-conditioned graph paths, IPPE ambiguities by loop consistency | [`initialisation`] |
//! | robust losses | [`robust`] |
//! | the χ² distribution (the outlier gate, consistency tests) | [`chi_square`] |
//! | bundle adjustment: LM on the manifold, χ² gating | [`bundle_adjustment`] |
//! | which of the gate's rejections cut a group off from the world | [`lost_links`] |
//! | covariance of the estimate: marginals, point covariance | [`covariance`] |
//! | predicted covariance of a planned layout, without images | [`prediction`] |
//! | the calibration's share of the covariance (the C term) | [`calibration_covariance`] |
//! | calibration: intrinsics, camera clusters | [`calibration`] |
//!
//! A frame's estimate:
//!
//! ```
//! use digsight_network::{Frame, Network, SolveSettings, solve};
//! use digsight_vision::{CameraModel, MarkerBoard, TagFamily};
//! use nalgebra::{Isometry3, Matrix6};
//!
//! let camera = CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5);
//! let mut net = Network::new();
//! let cab = net.add_body("cab")?;
//! let bench = net.add_camera("bench", camera)?;
//! net.add_constraint(cab, bench, Isometry3::identity(), None)?; // calibrated, exact
//! let benchmark = net.add_marker("benchmark", MarkerBoard::single(TagFamily::Tag36h11, 0, 0.46))?;
//! // Surveyed, with a 2 mm / 1 mrad covariance.
//! let survey = Matrix6::from_diagonal(&nalgebra::Vector6::new(1e-6, 1e-6, 1e-6, 4e-6, 4e-6, 4e-6));
//! net.add_constraint(net.world(), benchmark, Isometry3::translation(0.0, 0.0, 8.0), Some(survey))?;
//! let detections = vec![]; // from digsight_vision::Detector::detect
//! let frame = Frame::from_detections(&net, bench, &detections)?;
//! let solution = solve(&net, &frame, &SolveSettings::default())?;
//! // Nothing was seen: the cab is unobserved, the surveyed benchmark keeps its prior.
//! assert!(solution.pose(cab).is_none());
//! assert!(solution.covariance(benchmark).is_some());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! Conventions (see [`se3`]): `T_a_b` maps frame-b coordinates to frame a; tangent vectors and
//! covariances are (rotation, translation) with the perturbation on the left, `T' = exp(δ)·T`.
//! Network covariances are world-frame left perturbations of `T_world_node`.

pub mod bundle_adjustment;
pub mod calibration;
pub mod calibration_covariance;
pub mod chi_square;
pub mod covariance;
pub mod graph;
pub mod homography;
pub mod initialisation;
pub mod ippe;
pub mod lost_links;
pub mod marker_pose;
pub mod observation;
pub mod prediction;
pub mod robust;
pub mod se3;

#[cfg(test)]
mod testing;

pub use bundle_adjustment::{
    DEFAULT_GATE_PROBABILITY, DEFAULT_SIGMA_U_PX, ObservationReport, ObservationStatus, Rejection,
    Solution, SolveError, SolveSettings, solve, solve_from,
};
pub use chi_square::{chi_square_cdf, chi_square_quantile, chi_square_sf};
pub use covariance::{Estimate, PointUncertainty};
pub use graph::{ConstraintId, Network, NetworkError, Node, NodeId, NodeKind};
pub use homography::{Homography, HomographyError};
pub use initialisation::{AMBIGUITY_MARGIN, EdgeSource, InitEdge, Initialisation, PairFailure};
pub use ippe::{IppeError, IppeSolution, ippe, pose_from_homography};
pub use marker_pose::{
    DEFAULT_AMBIGUITY_THRESHOLD, LmSettings, MarkerPose, MarkerPoseError, MarkerPoseSettings,
    PoseSolution, estimate_marker_pose, planar_pose, refine_pose,
};
pub use observation::{Frame, IgnoredDetection, ObservationError, TagObservation};
pub use prediction::{
    Pairs, PredictError, PredictSettings, PredictedObservation, Prediction, predict,
};
pub use robust::{DEFAULT_HUBER_K, Loss};
pub use se3::{adjoint, exp_se3, exp_so3, local_left, log_se3, log_so3, retract_left};
