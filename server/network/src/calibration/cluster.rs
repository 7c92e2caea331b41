//! Extrinsic calibration of a cluster of rigidly connected cameras from surveyed markers (paper
//! §3.2, fig. 6): the cameras' poses in the world, and so their poses relative to each other,
//! from static views of markers whose world poses were surveyed (a total station).
//!
//! Inputs: the cameras ([`ClusterCamera`]: model, optionally the 9×9 covariance of its
//! intrinsics from an intrinsic calibration), the markers ([`SurveyedMarker`]: board, surveyed
//! `T_world_marker`, optionally the survey's 6×6 covariance), and tag observations
//! ([`ClusterObservation`]: which camera saw which tag of which marker, its four corners and
//! optionally their 8×8 covariance, e.g. from [`digsight_vision::refine_detections`]). Several
//! static frames are simply concatenated: the same tag seen in five frames is five observations.
//! [`observations_from_detections`] builds them from one camera's detections.
//!
//! Method:
//! 1. Each camera's initial `T_world_camera`: for every marker it sees, the single-marker pose
//!    from all its observations of that marker (IPPE's two candidates, each refined,
//!    [`crate::planar_pose`]), composed with the survey as `T_world_marker · T_marker_camera`;
//!    of all these candidates the one with the lowest robust reprojection cost over *all* of
//!    the camera's observations is kept. A mirror-flipped IPPE pose explains its own marker
//!    almost as well as the true one but not the camera's other markers, so this also resolves
//!    IPPE's ambiguity whenever the camera sees two markers.
//! 2. Levenberg–Marquardt (Nielsen's damping, as [`crate::bundle_adjustment`]) over every
//!    camera's pose (left perturbation, 6), every marker with a survey covariance (6, with the
//!    prior residual `L⁻¹ log(T_world_marker · T_survey⁻¹)`, `P = L Lᵀ`; exact markers are fixed)
//!    and, with [`ClusterSettings::refine_intrinsics`], each camera's free intrinsics (additive,
//!    with the prior `L⁻¹ (θ − θ_model)` when an intrinsic covariance is given). Residuals: each
//!    observation's 8 corner errors whitened by its covariance (or σ_u), a robust loss on each
//!    corner's whitened 2-vector ([`crate::robust`]). Analytic Jacobians, dense normal equations.
//! 3. The joint covariance `H⁻¹` of all estimated parameters, and from it each camera's pose
//!    relative to the reference camera with its 6×6 covariance (cross-covariances included:
//!    two cameras that see the same uncertain marker share its error, which largely cancels in
//!    their relative pose).
//!
//! Conventions (see [`crate::se3`]): `T_a_b` maps b coordinates to a; pose covariances are 6×6,
//! (rotation, translation), left perturbation. For `T_world_camera` that is in the world frame;
//! for a relative pose `T_ref_cam` in the reference camera's frame, `T_true = exp(δ) · T_est`,
//! `δ ~ N(0, P)`. Intrinsics are `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`; a prior's centre is the
//! camera model's own values. The solve runs in the world frame translated to the markers'
//! centroid (see [`crate::covariance`]: project coordinates far from their origin would make the
//! normal matrix ill-conditioned); results are converted back.
//!
//! What the covariance means: first order (linearised at the solution), scaled by the corner
//! covariances given (or σ_u when none): it is as right as they are, and not rescaled by the
//! residuals (the reduced χ² `chi2 / dof` is reported to judge that). It includes the marker
//! survey covariances, the intrinsic priors of refined cameras and — unless
//! [`ClusterSettings::propagate_held_intrinsics`] is off — the intrinsic covariance of parameters
//! held at their model values (`P + P B P_θ Bᵀ P`, B the coupling of poses and held intrinsics
//! in the normal equations). With narrow lenses the focal length's uncertainty can dominate the
//! camera-to-camera distance along the optical axes: σ_f = 2 px of f = 1731 px scales a 7 m
//! distance by 8 mm.
//!
//! Limits:
//! - Biases that repeat from frame to frame are not averaged away by concatenating frames: a
//!   static scene meets the pixel grid at the same sub-pixel phases in every frame, so the
//!   corner refinement's residual bias (0.01–0.05 px) is common to them, and many static
//!   frames make the covariance optimistic. In the rendered Monte Carlo (30 calibrations) the
//!   mean NEES of the relative pose is 5.5 with one frame per calibration and 6.4 with three,
//!   both inside the 99 % band [4.5, 7.75] of χ²(6); moving the cluster between frames would
//!   average the bias.
//! - No χ² gating of outlier tags: the Huber loss only bounds their pull; check
//!   [`ClusterCalibration::observations`].
//! - A camera must see at least one marker. Its intrinsics are refined only if its views fix
//!   them (markers at several depths and orientations, or a prior):
//!   [`ClusterError::IntrinsicsUnsupported`] otherwise. A prior's cross-covariance between
//!   refined and held parameters is ignored (each part is used as its marginal).
//! - Survey covariances are world-frame left perturbations, whose rotation–translation coupling
//!   grows with the distance to the world origin: at UTM coordinates (10⁶ m) a mm/mrad survey
//!   covariance is numerically singular. Give them in a world frame with its origin near the
//!   site (the relative poses do not depend on it).
//! - Dense normal equations: meant for a handful of cameras and markers.

use std::ops::AddAssign;

use digsight_vision::camera::{N_INTRINSICS, PARAM_NAMES};
use digsight_vision::{CameraError, CameraModel, Detection, MarkerBoard, TagFamily};
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix6, Point2, Point3, SMatrix, SVector, Translation3, Vector3,
    Vector6,
};

use crate::bundle_adjustment::DEFAULT_SIGMA_U_PX;
use crate::covariance::{invert_information, translation_adjoint};
use crate::marker_pose::{LmSettings, MAX_DAMPING, MarkerPoseSettings, planar_pose};
use crate::observation::whitening_of;
use crate::robust::Loss;
use crate::se3::{adjoint, exp_se3, left_jacobian_se3_inv, local_left, point_jacobian_wrt_pose};

/// Default smallest reciprocal condition number ([`ClusterSettings::min_intrinsics_rcond`]) of
/// a camera's pose-and-intrinsics information, Jacobi-scaled. Its inverse bounds the variance
/// inflation of the worst parameter combination over what it would have alone, so 1e-7 allows
/// σ to grow ~3000-fold through correlation and no further. Measured on the unit tests' scene
/// (mild distortion): one 2×2 board at 6 m gives 4e-9 (a single plane fixes only two of the
/// pinhole intrinsics; distortion barely breaks the tie), three boards 2e-5.
pub const MIN_INTRINSICS_RCOND: f64 = 1e-7;

/// Safety factor on the rounding estimate of a cost, as in [`crate::marker_pose`].
const COST_RESOLUTION_FACTOR: f64 = 64.0;

/// Relative asymmetry above which a covariance is taken as a mistake rather than rounding.
const SYMMETRY_TOLERANCE: f64 = 1e-9;

/// 8×8 covariance of a tag's four corners, px², ordered (u₀, v₀, u₁, v₁, …).
pub type CornerCovariance = SMatrix<f64, 8, 8>;

/// 9×9 covariance of `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`.
pub type IntrinsicsCovariance = SMatrix<f64, N_INTRINSICS, N_INTRINSICS>;

#[derive(Debug, Clone, PartialEq)]
pub struct ClusterCamera {
    pub name: String,
    pub model: CameraModel,
    /// Covariance of the model's intrinsics (from [`super::calibrate`]); the prior when they are
    /// refined. Parameters with zero variance are held fixed.
    pub intrinsics_covariance: Option<IntrinsicsCovariance>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SurveyedMarker {
    pub name: String,
    pub board: MarkerBoard,
    pub t_world_marker: Isometry3<f64>,
    /// Covariance of the survey: world-frame left perturbation, (rotation, translation). None:
    /// exact, the marker is not estimated.
    pub covariance: Option<Matrix6<f64>>,
}

/// One tag seen by one camera in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterObservation {
    /// Index into the cameras.
    pub camera: usize,
    /// Index into the markers.
    pub marker: usize,
    pub tag_id: u32,
    /// AprilTag's corner order, our pixel convention.
    pub corners: [Point2<f64>; 4],
    /// None: independent corners of σ_u ([`ClusterSettings::sigma_u_px`]).
    pub covariance: Option<CornerCovariance>,
}

/// A detection [`observations_from_detections`] matched to no marker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnmatchedTag {
    pub family: TagFamily,
    pub id: u32,
}

/// The observations of one camera's detections (one frame): each detection whose family and id
/// are on a marker's board (the first such marker) becomes an observation, with the
/// detection's corner covariance when it has one; the others are returned as unmatched.
pub fn observations_from_detections(
    camera: usize,
    markers: &[SurveyedMarker],
    detections: &[Detection],
) -> (Vec<ClusterObservation>, Vec<UnmatchedTag>) {
    let mut observations = Vec::new();
    let mut unmatched = Vec::new();
    for d in detections {
        let found = markers
            .iter()
            .position(|m| m.board.family == d.family && m.board.tag(d.id).is_some());
        match found {
            Some(marker) => observations.push(ClusterObservation {
                camera,
                marker,
                tag_id: d.id,
                corners: d.corners,
                // A fit over many frames whitens with what varies between them; the standing
                // part is common to every frame of a static view and is left out, as before it
                // was measured (issue 15 leaves treating it as one shared error to calibration).
                covariance: d
                    .corner_covariance
                    .map(|c| c - d.corner_standing_covariance.unwrap_or_default()),
            }),
            None => unmatched.push(UnmatchedTag {
                family: d.family,
                id: d.id,
            }),
        }
    }
    (observations, unmatched)
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClusterSettings {
    /// Corner noise (px per coordinate) of observations without a covariance.
    pub sigma_u_px: f64,
    /// The camera the relative poses are given to.
    pub reference: usize,
    /// Estimate the intrinsics too (with each camera's intrinsic covariance as a prior if given).
    pub refine_intrinsics: bool,
    /// Which of `[fx, fy, cx, cy, k1, k2, p1, p2, k3]` may be refined. Default: all but p1, p2
    /// and k3, the terms an outdoor calibration rarely determines.
    pub free_intrinsics: [bool; N_INTRINSICS],
    /// Robust loss on each corner's whitened residual (default Huber, k = 3).
    pub loss: Loss,
    pub lm: LmSettings,
    /// Single-marker poses for the initialisation.
    pub marker_pose: MarkerPoseSettings,
    /// Smallest reciprocal condition number (of the Jacobi-scaled information of a camera's pose
    /// and intrinsics) for the intrinsics to count as determined.
    pub min_intrinsics_rcond: f64,
    /// Add to the covariance, to first order, the effect of the intrinsic covariances of the
    /// parameters that are held rather than refined (default true: the calibration's own
    /// uncertainty belongs in the result).
    pub propagate_held_intrinsics: bool,
}

impl Default for ClusterSettings {
    fn default() -> Self {
        ClusterSettings {
            sigma_u_px: DEFAULT_SIGMA_U_PX,
            reference: 0,
            refine_intrinsics: false,
            free_intrinsics: [true, true, true, true, true, true, false, false, false],
            loss: Loss::default(),
            lm: LmSettings::default(),
            marker_pose: MarkerPoseSettings::default(),
            min_intrinsics_rcond: MIN_INTRINSICS_RCOND,
            propagate_held_intrinsics: true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClusterError {
    #[error("setting {name} = {value} {why}")]
    InvalidSetting {
        name: &'static str,
        value: f64,
        why: &'static str,
    },
    #[error("reference camera {reference} of {cameras} cameras")]
    UnknownReference { reference: usize, cameras: usize },
    #[error("no observations")]
    NoObservations,
    #[error("camera {name:?}: {reason}")]
    InvalidCamera { name: String, reason: String },
    #[error("marker {name:?}: {reason}")]
    InvalidMarker { name: String, reason: String },
    #[error("observation {observation}: {reason}")]
    InvalidObservation { observation: usize, reason: String },
    #[error("camera {name:?} sees no marker")]
    CameraSeesNothing { name: String },
    #[error("camera {name:?}: no initial pose from any marker it sees ({reason})")]
    NoInitialPose { name: String, reason: String },
    #[error(
        "camera {name:?}: the observations do not determine its intrinsics (rcond {rcond:e}); \
         give it an intrinsic prior or views of more markers"
    )]
    IntrinsicsUnsupported { name: String, rcond: f64 },
    #[error("the calibration is not determined (singular information matrix)")]
    Singular,
    #[error("projection failed at an accepted step: {0}")]
    Projection(#[from] CameraError),
}

/// What one block of the joint parameter vector is.
#[derive(Debug, Clone, PartialEq)]
pub enum Parameter {
    /// Left perturbation of `T_world_camera`, 6.
    CameraPose(usize),
    /// A camera's free intrinsics, these indices of `[fx, …, k3]`.
    Intrinsics { camera: usize, free: Vec<usize> },
    /// Left perturbation of `T_world_marker`, 6.
    MarkerPose(usize),
}

#[derive(Debug, Clone, PartialEq)]
pub struct ParameterBlock {
    pub parameter: Parameter,
    /// First row of the block in [`ClusterCalibration::covariance`].
    pub offset: usize,
    pub len: usize,
}

/// A camera's pose relative to the reference camera.
#[derive(Debug, Clone, PartialEq)]
pub struct RelativePose {
    pub camera: usize,
    pub t_ref_cam: Isometry3<f64>,
    /// Left perturbation in the reference camera's frame, (rotation, translation); zero for the
    /// reference itself.
    pub covariance: Matrix6<f64>,
}

/// A camera's refined intrinsics.
#[derive(Debug, Clone, PartialEq)]
pub struct RefinedIntrinsics {
    pub model: CameraModel,
    /// Rows and columns of fixed parameters are zero.
    pub covariance: IntrinsicsCovariance,
    pub free: [bool; N_INTRINSICS],
}

impl RefinedIntrinsics {
    /// 1σ of each parameter (0 for fixed ones).
    pub fn std_dev(&self) -> [f64; N_INTRINSICS] {
        std::array::from_fn(|i| self.covariance[(i, i)].max(0.0).sqrt())
    }
}

/// How well one observation fits at the solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObservationFit {
    /// RMS over the 4 corners of the residual length, px.
    pub rms_px: f64,
    /// Σ of the 8 squared whitened residuals (no robust loss): χ²(8)-like for a good tag.
    pub chi2: f64,
}

#[derive(Debug, Clone)]
pub struct ClusterCalibration {
    /// `T_world_camera` per camera.
    pub world_poses: Vec<Isometry3<f64>>,
    /// `T_world_marker` per marker: the survey for exact markers, refined for the others.
    pub marker_poses: Vec<Isometry3<f64>>,
    /// Joint covariance of all estimated parameters (world-frame pose perturbations), laid out
    /// as `blocks` says.
    pub covariance: DMatrix<f64>,
    pub blocks: Vec<ParameterBlock>,
    /// Every camera relative to the reference, in camera order.
    pub relative: Vec<RelativePose>,
    /// Per camera, when the intrinsics were refined.
    pub intrinsics: Option<Vec<RefinedIntrinsics>>,
    /// Per camera, RMS over its corners of the residual length, px.
    pub camera_rms_px: Vec<f64>,
    /// Per observation, in input order.
    pub observations: Vec<ObservationFit>,
    /// Σ χ² of the observations plus the priors' squared residuals, and its degrees of freedom
    /// (residuals − parameters): their ratio near 1 says the covariances given fit the data.
    pub chi2: f64,
    pub dof: usize,
    pub iterations: usize,
    pub converged: bool,
    /// Working frame = world translated by −offset (the markers' centroid).
    offset: Vector3<f64>,
    working_covariance: DMatrix<f64>,
}

impl ClusterCalibration {
    /// The 6×6 covariance of `T_world_camera` (world-frame left perturbation, (rotation,
    /// translation)); None for an unknown camera.
    pub fn world_covariance(&self, camera: usize) -> Option<Matrix6<f64>> {
        let o = self.pose_offset(camera)?;
        let ad = translation_adjoint(&self.offset);
        Some(ad * self.working_covariance.fixed_view::<6, 6>(o, o) * ad.transpose())
    }

    /// The relative pose of one camera to the reference.
    pub fn relative_to_reference(&self, camera: usize) -> Option<&RelativePose> {
        self.relative.iter().find(|r| r.camera == camera)
    }

    fn pose_offset(&self, camera: usize) -> Option<usize> {
        self.blocks
            .iter()
            .find(|b| b.parameter == Parameter::CameraPose(camera))
            .map(|b| b.offset)
    }
}

/// One corner's projection error and its Jacobians with respect to the left perturbations of
/// `T_w_c` and `T_w_m` (2×6 each, in frame w) and the 9 intrinsics (2×9).
pub(crate) struct CornerLinearisation {
    pub r: nalgebra::Vector2<f64>,
    pub d_camera: SMatrix<f64, 2, 6>,
    pub d_marker: SMatrix<f64, 2, 6>,
    pub d_intrinsics: SMatrix<f64, 2, N_INTRINSICS>,
}

/// `π(T_w_c⁻¹ T_w_m p; θ) − z`. Perturbing the marker moves the world point by `[−[p_w]×, I] δ`,
/// which the camera sees rotated by `R_c_w`; perturbing the camera is the same motion reversed.
pub(crate) fn corner_linearisation(
    model: &CameraModel,
    t_w_c: &Isometry3<f64>,
    t_w_m: &Isometry3<f64>,
    p_marker: &Point3<f64>,
    pixel: &Point2<f64>,
) -> Result<CornerLinearisation, CameraError> {
    let p_w = t_w_m * p_marker;
    let p_c = t_w_c.inverse_transform_point(&p_w);
    let projection = model.project_with_jacobians(&p_c)?;
    let r_c_w = t_w_c.rotation.inverse().to_rotation_matrix().into_inner();
    let d_marker = projection.d_point * r_c_w * point_jacobian_wrt_pose(&p_w);
    Ok(CornerLinearisation {
        r: projection.pixel - pixel,
        d_camera: -d_marker,
        d_marker,
        d_intrinsics: projection.d_intrinsics,
    })
}

/// A survey prior's residual `r = L⁻¹ log(T · T_survey⁻¹)` (`P = L Lᵀ`, `sqrt_info = L⁻¹`) and
/// its Jacobian with respect to a left perturbation of T: `L⁻¹ J_l(e)⁻¹`, since
/// `log(exp(δ) exp(e)) ≈ e + J_l(e)⁻¹ δ`.
pub(crate) fn prior_residual(
    t: &Isometry3<f64>,
    survey: &Isometry3<f64>,
    sqrt_info: &Matrix6<f64>,
) -> (Vector6<f64>, Matrix6<f64>) {
    let e = local_left(survey, t);
    (sqrt_info * e, sqrt_info * left_jacobian_se3_inv(&e))
}

/// `T_ref_cam = T_w_ref⁻¹ T_w_cam` and its Jacobians with respect to left perturbations of
/// `T_w_ref` and `T_w_cam`: `T_ref⁻¹ exp(δ_c) T_cam = exp(Ad(T_ref⁻¹) δ_c) T_ref_cam`, and
/// `exp(δ_r)` on the reference enters inverted.
pub(crate) fn relative_pose(
    t_w_ref: &Isometry3<f64>,
    t_w_cam: &Isometry3<f64>,
) -> (Isometry3<f64>, Matrix6<f64>, Matrix6<f64>) {
    let t_ref_w = t_w_ref.inverse();
    let a = adjoint(&t_ref_w);
    (t_ref_w * t_w_cam, -a, a)
}

/// The whitening L⁻¹ of a covariance `P = L Lᵀ` of any size, or None if P is not finite,
/// symmetric and positive definite.
fn sqrt_information(p: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let scale = p.abs().max();
    if !p.iter().all(|v| v.is_finite())
        || (p - p.transpose()).abs().max() > SYMMETRY_TOLERANCE * scale
    {
        return None;
    }
    let sym = (p + p.transpose()) * 0.5;
    let l = sym.cholesky()?.l();
    let inv = l.solve_lower_triangular(&DMatrix::identity(p.nrows(), p.nrows()))?;
    inv.iter().all(|v| v.is_finite()).then_some(inv)
}

/// Reciprocal condition number of a symmetric information matrix in the crate's style: the
/// smallest eigenvalue of its Jacobi scaling (unit diagonal), to within √n, as 1/‖inverse‖_F;
/// 0 when it is not positive definite.
fn scaled_rcond(h: &DMatrix<f64>) -> f64 {
    let d = h.diagonal();
    if !d.iter().all(|&v| v > 0.0 && v.is_finite()) {
        return 0.0;
    }
    let s = d.map(|v| 1.0 / v.sqrt());
    let scaled = DMatrix::from_fn(h.nrows(), h.ncols(), |i, j| h[(i, j)] * s[i] * s[j]);
    match scaled.cholesky() {
        Some(c) => {
            let norm = c.inverse().norm();
            if norm.is_finite() { 1.0 / norm } else { 0.0 }
        }
        None => 0.0,
    }
}

fn finite_pose(t: &Isometry3<f64>) -> bool {
    t.translation.vector.iter().all(|v| v.is_finite())
        && t.rotation.coords.iter().all(|v| v.is_finite())
}

/// An observation ready for the solver: its marker-frame corners and whitening.
struct Prepared {
    camera: usize,
    marker: usize,
    points: [Point3<f64>; 4],
    pixels: [Point2<f64>; 4],
    whitening: CornerCovariance,
}

/// Where each variable sits in the parameter vector.
struct Layout {
    camera_pose: Vec<usize>,
    /// Per camera: (offset, free parameter indices); empty when not refined.
    intrinsics: Vec<(usize, Vec<usize>)>,
    marker_pose: Vec<Option<usize>>,
    dim: usize,
}

impl Layout {
    fn new(
        cameras: &[ClusterCamera],
        markers: &[SurveyedMarker],
        settings: &ClusterSettings,
    ) -> Self {
        let mut dim = 0;
        let mut camera_pose = Vec::new();
        let mut intrinsics = Vec::new();
        for c in cameras {
            camera_pose.push(dim);
            dim += 6;
            let free: Vec<usize> = if settings.refine_intrinsics {
                (0..N_INTRINSICS)
                    .filter(|&k| settings.free_intrinsics[k])
                    .filter(|&k| c.intrinsics_covariance.is_none_or(|p| p[(k, k)] > 0.0))
                    .collect()
            } else {
                Vec::new()
            };
            intrinsics.push((dim, free.clone()));
            dim += free.len();
        }
        let marker_pose = markers
            .iter()
            .map(|m| {
                m.covariance.map(|_| {
                    dim += 6;
                    dim - 6
                })
            })
            .collect();
        Layout {
            camera_pose,
            intrinsics,
            marker_pose,
            dim,
        }
    }

    fn blocks(&self) -> Vec<ParameterBlock> {
        let mut out = Vec::new();
        for (i, (&p, (o, free))) in self.camera_pose.iter().zip(&self.intrinsics).enumerate() {
            out.push(ParameterBlock {
                parameter: Parameter::CameraPose(i),
                offset: p,
                len: 6,
            });
            if !free.is_empty() {
                out.push(ParameterBlock {
                    parameter: Parameter::Intrinsics {
                        camera: i,
                        free: free.clone(),
                    },
                    offset: *o,
                    len: free.len(),
                });
            }
        }
        for (j, m) in self.marker_pose.iter().enumerate() {
            if let Some(o) = m {
                out.push(ParameterBlock {
                    parameter: Parameter::MarkerPose(j),
                    offset: *o,
                    len: 6,
                });
            }
        }
        out
    }

    /// The parameter indices of an observation's Jacobian columns: camera pose, marker pose
    /// (if estimated), free intrinsics.
    fn columns(&self, o: &Prepared) -> Vec<usize> {
        let mut idx: Vec<usize> = (0..6).map(|k| self.camera_pose[o.camera] + k).collect();
        if let Some(m) = self.marker_pose[o.marker] {
            idx.extend(m..m + 6);
        }
        let (off, free) = &self.intrinsics[o.camera];
        idx.extend(*off..*off + free.len());
        idx
    }
}

/// The estimate, working frame.
#[derive(Clone)]
struct State {
    cameras: Vec<Isometry3<f64>>,
    models: Vec<CameraModel>,
    markers: Vec<Isometry3<f64>>,
}

struct MarkerPrior {
    marker: usize,
    /// The marker's variable offset.
    offset: usize,
    survey: Isometry3<f64>,
    sqrt_info: Matrix6<f64>,
}

struct IntrinsicsPrior {
    camera: usize,
    centre: DVector<f64>,
    sqrt_info: DMatrix<f64>,
}

struct Problem {
    observations: Vec<Prepared>,
    marker_priors: Vec<MarkerPrior>,
    intrinsics_priors: Vec<IntrinsicsPrior>,
    layout: Layout,
    loss: Loss,
}

struct Linearised {
    h: DMatrix<f64>,
    g: DVector<f64>,
    cost: f64,
    resolution: f64,
}

/// An observation linearised: unwhitened.
struct ObservationJacobian {
    /// The 8 stacked residuals, px.
    r: SVector<f64, 8>,
    /// 8×K, over [`Layout::columns`].
    j: DMatrix<f64>,
    /// 8×9, with respect to all the camera's intrinsics (free or not).
    j_theta: SMatrix<f64, 8, N_INTRINSICS>,
}

fn observation_jacobian(
    layout: &Layout,
    o: &Prepared,
    s: &State,
) -> Result<ObservationJacobian, CameraError> {
    let (_, free) = &layout.intrinsics[o.camera];
    let marker_var = layout.marker_pose[o.marker].is_some();
    let k = 6 + if marker_var { 6 } else { 0 } + free.len();
    let mut r = SVector::<f64, 8>::zeros();
    let mut j = DMatrix::zeros(8, k);
    let mut j_theta = SMatrix::<f64, 8, N_INTRINSICS>::zeros();
    for (c, (p, z)) in o.points.iter().zip(&o.pixels).enumerate() {
        let l = corner_linearisation(
            &s.models[o.camera],
            &s.cameras[o.camera],
            &s.markers[o.marker],
            p,
            z,
        )?;
        r.fixed_rows_mut::<2>(2 * c).copy_from(&l.r);
        j_theta
            .fixed_rows_mut::<2>(2 * c)
            .copy_from(&l.d_intrinsics);
        j.view_mut((2 * c, 0), (2, 6)).copy_from(&l.d_camera);
        let mut col = 6;
        if marker_var {
            j.view_mut((2 * c, 6), (2, 6)).copy_from(&l.d_marker);
            col = 12;
        }
        for (n, &f) in free.iter().enumerate() {
            j.view_mut((2 * c, col + n), (2, 1))
                .copy_from(&l.d_intrinsics.column(f));
        }
    }
    Ok(ObservationJacobian { r, j, j_theta })
}

/// The 8 stacked residuals alone.
fn observation_residual(o: &Prepared, s: &State) -> Result<SVector<f64, 8>, CameraError> {
    let model = &s.models[o.camera];
    let mut r = SVector::<f64, 8>::zeros();
    for (c, (p, z)) in o.points.iter().zip(&o.pixels).enumerate() {
        let p_c = s.cameras[o.camera].inverse_transform_point(&(s.markers[o.marker] * p));
        r.fixed_rows_mut::<2>(2 * c)
            .copy_from(&(model.project(&p_c)? - z));
    }
    Ok(r)
}

/// Adds `jᵀ j` and `jᵀ r` (local columns) at the global indices `idx`.
fn scatter(
    h: &mut DMatrix<f64>,
    g: &mut DVector<f64>,
    idx: &[usize],
    jtj: &DMatrix<f64>,
    jtr: &DVector<f64>,
) {
    for (a, &ia) in idx.iter().enumerate() {
        g[ia] += jtr[a];
        for (b, &ib) in idx.iter().enumerate() {
            h[(ia, ib)] += jtj[(a, b)];
        }
    }
}

impl Problem {
    fn robust_cost(&self, rw: &SVector<f64, 8>) -> f64 {
        (0..4)
            .map(|k| self.loss.rho(rw.fixed_rows::<2>(2 * k).norm_squared()))
            .sum()
    }

    fn linearise(&self, s: &State) -> Result<Linearised, CameraError> {
        let n = self.layout.dim;
        let mut h = DMatrix::zeros(n, n);
        let mut g = DVector::zeros(n);
        let mut cost = 0.0;
        let mut rounding = 0.0;
        for o in &self.observations {
            let ObservationJacobian { r, j, .. } = observation_jacobian(&self.layout, o, s)?;
            let idx = self.layout.columns(o);
            let rw = o.whitening * r;
            let jw = o.whitening * j;
            let magnitude: f64 = o.pixels.iter().map(|z| 1.0 + z.coords.norm()).sum();
            rounding += rw.norm() * o.whitening.abs().max() * magnitude;
            // The robust loss acts on each corner's pair of whitened residuals.
            for k in 0..4 {
                let rk = rw.fixed_rows::<2>(2 * k);
                let jk = jw.rows(2 * k, 2);
                let s2 = rk.norm_squared();
                let w = self.loss.weight(s2);
                cost += self.loss.rho(s2);
                let jt = jk.transpose() * w;
                scatter(&mut h, &mut g, &idx, &(&jt * jk), &(&jt * rk));
            }
        }
        for p in &self.marker_priors {
            let (r, j) = prior_residual(&s.markers[p.marker], &p.survey, &p.sqrt_info);
            let o = p.offset;
            cost += r.norm_squared();
            rounding +=
                r.norm() * p.sqrt_info.abs().max() * (1.0 + p.survey.translation.vector.norm());
            h.fixed_view_mut::<6, 6>(o, o)
                .add_assign(&(j.transpose() * j));
            g.fixed_rows_mut::<6>(o).add_assign(&(j.transpose() * r));
        }
        for p in &self.intrinsics_priors {
            let (o, free) = &self.layout.intrinsics[p.camera];
            let r = self.intrinsics_prior_residual(p, s);
            cost += r.norm_squared();
            let m = free.len();
            h.view_mut((*o, *o), (m, m))
                .add_assign(&(p.sqrt_info.transpose() * &p.sqrt_info));
            g.rows_mut(*o, m)
                .add_assign(&(p.sqrt_info.transpose() * &r));
        }
        Ok(Linearised {
            h,
            g,
            cost,
            resolution: COST_RESOLUTION_FACTOR * f64::EPSILON * rounding,
        })
    }

    /// `L⁻¹ (θ_free − θ_prior)`.
    fn intrinsics_prior_residual(&self, p: &IntrinsicsPrior, s: &State) -> DVector<f64> {
        let (_, free) = &self.layout.intrinsics[p.camera];
        let params = s.models[p.camera].params();
        let theta = DVector::from_iterator(free.len(), free.iter().map(|&k| params[k]));
        &p.sqrt_info * (theta - &p.centre)
    }

    /// The cost alone, or None if a corner falls behind its camera.
    fn cost(&self, s: &State) -> Option<f64> {
        let mut cost = 0.0;
        for o in &self.observations {
            let r = observation_residual(o, s).ok()?;
            cost += self.robust_cost(&(o.whitening * r));
        }
        for p in &self.marker_priors {
            cost += prior_residual(&s.markers[p.marker], &p.survey, &p.sqrt_info)
                .0
                .norm_squared();
        }
        for p in &self.intrinsics_priors {
            cost += self.intrinsics_prior_residual(p, s).norm_squared();
        }
        Some(cost)
    }

    fn retract(&self, s: &State, delta: &DVector<f64>) -> State {
        let six = |o: usize| Vector6::from_iterator(delta.rows(o, 6).iter().copied());
        let mut out = s.clone();
        for (i, &o) in self.layout.camera_pose.iter().enumerate() {
            out.cameras[i] = exp_se3(&six(o)) * s.cameras[i];
            let (io, free) = &self.layout.intrinsics[i];
            if !free.is_empty() {
                let mut p = s.models[i].params();
                for (n, &k) in free.iter().enumerate() {
                    p[k] += delta[io + n];
                }
                out.models[i] = s.models[i].with_params(&p);
            }
        }
        for (j, o) in self.layout.marker_pose.iter().enumerate() {
            if let Some(o) = o {
                out.markers[j] = exp_se3(&six(*o)) * s.markers[j];
            }
        }
        out
    }

    /// Whether the undamped Gauss–Newton step from here is negligible (judged by that step, as in
    /// [`crate::marker_pose`], not by the damped one).
    fn converged(&self, lin: &Linearised, s: &State, lm: &LmSettings) -> bool {
        let Some(chol) = lin.h.clone().cholesky() else {
            return false;
        };
        let step = -chol.solve(&lin.g);
        let pose_small = |o: usize, t: &Isometry3<f64>| {
            let distance = t.translation.vector.norm().max(1.0);
            step.rows(o, 3).norm() <= lm.step_tolerance
                && step.rows(o + 3, 3).norm() <= lm.step_tolerance * distance
        };
        let cameras_small = self
            .layout
            .camera_pose
            .iter()
            .zip(&s.cameras)
            .all(|(&o, t)| pose_small(o, t));
        let markers_small = self
            .layout
            .marker_pose
            .iter()
            .zip(&s.markers)
            .all(|(o, t)| o.is_none_or(|o| pose_small(o, t)));
        let intrinsics_small =
            self.layout
                .intrinsics
                .iter()
                .zip(&s.models)
                .all(|((o, free), m)| {
                    let p = m.params();
                    free.iter()
                        .enumerate()
                        .all(|(n, &k)| step[o + n].abs() <= lm.step_tolerance * p[k].abs().max(1.0))
                });
        let decrease = -lin.g.dot(&step);
        (cameras_small && markers_small && intrinsics_small)
            || decrease <= (lm.cost_tolerance * lin.cost).max(lin.resolution)
    }
}

/// Intrinsics that are held (not refined) but uncertain: per camera, the parameters not free
/// whose given variance is positive.
fn held_uncertain(layout: &Layout, cameras: &[ClusterCamera]) -> Vec<Vec<usize>> {
    cameras
        .iter()
        .zip(&layout.intrinsics)
        .map(|(c, (_, free))| match &c.intrinsics_covariance {
            Some(p) => (0..N_INTRINSICS)
                .filter(|k| !free.contains(k) && p[(*k, *k)] > 0.0)
                .collect(),
            None => Vec::new(),
        })
        .collect()
}

/// The first-order effect of held intrinsics' errors on the estimate, added to its covariance.
/// At the minimum an error Δθ of held parameters moves the estimate by `Δx = −H⁻¹ B Δθ` with
/// `B = Σ w J_xᵀ J_θ` (whitened, robust-weighted), so `P ← P + P B P_θ Bᵀ P`.
fn add_held_intrinsics_covariance(
    problem: &Problem,
    state: &State,
    cameras: &[ClusterCamera],
    p: &mut DMatrix<f64>,
) -> Result<(), CameraError> {
    let held = held_uncertain(&problem.layout, cameras);
    let mut column = Vec::new();
    let mut next = 0;
    for h in &held {
        column.push(next);
        next += h.len();
    }
    if next == 0 {
        return Ok(());
    }
    let mut b = DMatrix::zeros(problem.layout.dim, next);
    for o in &problem.observations {
        let h = &held[o.camera];
        if h.is_empty() {
            continue;
        }
        let ObservationJacobian { r, j, j_theta } =
            observation_jacobian(&problem.layout, o, state)?;
        let idx = problem.layout.columns(o);
        let (rw, jw, tw) = (o.whitening * r, o.whitening * j, o.whitening * j_theta);
        for k in 0..4 {
            let w = problem
                .loss
                .weight(rw.fixed_rows::<2>(2 * k).norm_squared());
            let jk = jw.rows(2 * k, 2);
            for (n, &t) in h.iter().enumerate() {
                let contribution = jk.transpose() * tw.fixed_view::<2, 1>(2 * k, t) * w;
                for (a, &ia) in idx.iter().enumerate() {
                    b[(ia, column[o.camera] + n)] += contribution[a];
                }
            }
        }
    }
    let mut p_theta = DMatrix::zeros(next, next);
    for (i, h) in held.iter().enumerate() {
        if let Some(cov) = &cameras[i].intrinsics_covariance {
            for (a, &ka) in h.iter().enumerate() {
                for (bb, &kb) in h.iter().enumerate() {
                    p_theta[(column[i] + a, column[i] + bb)] = cov[(ka, kb)];
                }
            }
        }
    }
    let s = &*p * b;
    let added = &s * p_theta * s.transpose();
    *p += (&added + added.transpose()) * 0.5;
    Ok(())
}

/// Levenberg–Marquardt with Nielsen's damping, as [`crate::bundle_adjustment`] runs it. Returns
/// (iterations, converged, the linearisation at the solution).
fn levenberg_marquardt(
    problem: &Problem,
    state: &mut State,
    lm: &LmSettings,
) -> Result<(usize, bool, Linearised), CameraError> {
    let mut lin = problem.linearise(state)?;
    let mut lambda = lm.initial_damping;
    let mut nu = 2.0;
    let mut iterations = 0;
    let n = problem.layout.dim;
    loop {
        if problem.converged(&lin, state, lm) {
            return Ok((iterations, true, lin));
        }
        if iterations == lm.max_iterations || lambda > MAX_DAMPING {
            return Ok((iterations, false, lin));
        }
        iterations += 1;
        // A floor on the scaling keeps the damped matrix definite if a column of J vanishes.
        let floor = 1e-12 * lin.h.diagonal().max();
        let scaling = lin.h.diagonal().map(|d| d.max(floor));
        let mut damped = lin.h.clone();
        for i in 0..n {
            damped[(i, i)] += lambda * scaling[i];
        }
        let accepted = damped.cholesky().and_then(|c| {
            let delta = -c.solve(&lin.g);
            let candidate = problem.retract(state, &delta);
            let trial = problem.cost(&candidate)?;
            let predicted = delta.dot(&(delta.component_mul(&scaling) * lambda - &lin.g));
            let rho = (lin.cost - trial) / predicted;
            (rho > 0.0).then_some((candidate, rho))
        });
        match accepted {
            Some((candidate, rho)) => {
                *state = candidate;
                lin = problem.linearise(state)?;
                lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
                nu = 2.0;
            }
            None => {
                lambda *= nu;
                nu *= 2.0;
            }
        }
    }
}

fn validate_settings(settings: &ClusterSettings, cameras: usize) -> Result<(), ClusterError> {
    let bad = |name, value, why| Err(ClusterError::InvalidSetting { name, value, why });
    if !(settings.sigma_u_px.is_finite() && settings.sigma_u_px > 0.0) {
        return bad(
            "sigma_u_px",
            settings.sigma_u_px,
            "must be positive and finite",
        );
    }
    if let Some(k) = settings.loss.scale()
        && !(k.is_finite() && k > 0.0)
    {
        return bad("loss.k", k, "must be positive and finite");
    }
    if !(settings.min_intrinsics_rcond.is_finite() && settings.min_intrinsics_rcond >= 0.0) {
        return bad(
            "min_intrinsics_rcond",
            settings.min_intrinsics_rcond,
            "must be non-negative and finite",
        );
    }
    if settings.reference >= cameras {
        return Err(ClusterError::UnknownReference {
            reference: settings.reference,
            cameras,
        });
    }
    Ok(())
}

fn validate_camera(c: &ClusterCamera) -> Result<(), ClusterError> {
    let invalid = |reason: String| ClusterError::InvalidCamera {
        name: c.name.clone(),
        reason,
    };
    c.model.validate().map_err(|e| invalid(e.to_string()))?;
    if let Some(p) = &c.intrinsics_covariance {
        let scale = p.abs().max();
        if !p.iter().all(|v| v.is_finite()) {
            return Err(invalid("intrinsic covariance is not finite".into()));
        }
        if (p - p.transpose()).abs().max() > SYMMETRY_TOLERANCE * scale {
            return Err(invalid("intrinsic covariance is not symmetric".into()));
        }
        if let Some(k) = (0..N_INTRINSICS).find(|&k| p[(k, k)] < 0.0) {
            return Err(invalid(format!(
                "intrinsic covariance: negative variance of {}",
                PARAM_NAMES[k]
            )));
        }
    }
    Ok(())
}

fn validate_marker(m: &SurveyedMarker) -> Result<(), ClusterError> {
    let invalid = |reason: String| ClusterError::InvalidMarker {
        name: m.name.clone(),
        reason,
    };
    m.board.validate().map_err(|e| invalid(e.to_string()))?;
    if !finite_pose(&m.t_world_marker) {
        return Err(invalid("surveyed pose is not finite".into()));
    }
    if let Some(p) = &m.covariance
        && sqrt_information(&DMatrix::from_column_slice(6, 6, p.as_slice())).is_none()
    {
        return Err(invalid(
            "survey covariance is not finite, symmetric and positive definite".into(),
        ));
    }
    Ok(())
}

/// Checks an observation against the cameras and markers and readies it for the solver.
fn prepare(
    index: usize,
    o: &ClusterObservation,
    cameras: &[ClusterCamera],
    markers: &[SurveyedMarker],
    sigma_u: f64,
) -> Result<Prepared, ClusterError> {
    let invalid = |reason: String| ClusterError::InvalidObservation {
        observation: index,
        reason,
    };
    if o.camera >= cameras.len() {
        return Err(invalid(format!("camera {} of {}", o.camera, cameras.len())));
    }
    let Some(marker) = markers.get(o.marker) else {
        return Err(invalid(format!("marker {} of {}", o.marker, markers.len())));
    };
    let points = marker.board.corners_of(o.tag_id).ok_or_else(|| {
        invalid(format!(
            "tag {} is not on marker {:?}",
            o.tag_id, marker.name
        ))
    })?;
    if !o.corners.iter().all(|c| c.x.is_finite() && c.y.is_finite()) {
        return Err(invalid("a corner is not finite".into()));
    }
    let whitening = match &o.covariance {
        None => CornerCovariance::identity() / sigma_u,
        Some(c) => whitening_of(c).ok_or_else(|| {
            invalid("corner covariance is not finite, symmetric and positive definite".into())
        })?,
    };
    Ok(Prepared {
        camera: o.camera,
        marker: o.marker,
        points,
        pixels: o.corners,
        whitening,
    })
}

/// The survey priors in the working frame: a world-frame left perturbation δ is `Ad(−c) δ` in
/// the frame translated by −c, so `P_work = Ad(−c) P Ad(−c)ᵀ`.
fn marker_priors(
    markers: &[SurveyedMarker],
    working: &[Isometry3<f64>],
    offset: &Vector3<f64>,
    layout: &Layout,
) -> Result<Vec<MarkerPrior>, ClusterError> {
    let ad = translation_adjoint(&-offset);
    let mut out = Vec::new();
    for (j, m) in markers.iter().enumerate() {
        let (Some(cov), Some(var)) = (m.covariance, layout.marker_pose[j]) else {
            continue;
        };
        let p = ad * cov * ad.transpose();
        let w =
            sqrt_information(&DMatrix::from_column_slice(6, 6, p.as_slice())).ok_or_else(|| {
                ClusterError::InvalidMarker {
                    name: m.name.clone(),
                    reason: "survey covariance is not positive definite in the working frame"
                        .into(),
                }
            })?;
        out.push(MarkerPrior {
            marker: j,
            offset: var,
            survey: working[j],
            sqrt_info: Matrix6::from_column_slice(w.as_slice()),
        });
    }
    Ok(out)
}

/// The intrinsic priors over each refined camera's free parameters (the marginal of the given
/// covariance).
fn intrinsics_priors(
    cameras: &[ClusterCamera],
    layout: &Layout,
) -> Result<Vec<IntrinsicsPrior>, ClusterError> {
    let mut out = Vec::new();
    for (i, c) in cameras.iter().enumerate() {
        let (_, free) = &layout.intrinsics[i];
        let Some(p) = &c.intrinsics_covariance else {
            continue;
        };
        if free.is_empty() {
            continue;
        }
        let m = free.len();
        let sub = DMatrix::from_fn(m, m, |a, b| p[(free[a], free[b])]);
        let sqrt_info = sqrt_information(&sub).ok_or_else(|| ClusterError::InvalidCamera {
            name: c.name.clone(),
            reason: "intrinsic covariance of the free parameters is not positive definite".into(),
        })?;
        let params = c.model.params();
        out.push(IntrinsicsPrior {
            camera: i,
            centre: DVector::from_iterator(m, free.iter().map(|&k| params[k])),
            sqrt_info,
        });
    }
    Ok(out)
}

/// The camera's initial `T_work_camera`: of the poses each marker it sees gives (both IPPE
/// candidates), the one with the lowest robust cost over all its observations.
fn initial_camera_pose(
    camera: usize,
    cameras: &[ClusterCamera],
    markers: &[SurveyedMarker],
    working: &[Isometry3<f64>],
    observations: &[Prepared],
    settings: &ClusterSettings,
) -> Result<Isometry3<f64>, ClusterError> {
    let model = &cameras[camera].model;
    let own: Vec<&Prepared> = observations.iter().filter(|o| o.camera == camera).collect();
    if own.is_empty() {
        return Err(ClusterError::CameraSeesNothing {
            name: cameras[camera].name.clone(),
        });
    }
    let mut seen: Vec<usize> = own.iter().map(|o| o.marker).collect();
    seen.sort_unstable();
    seen.dedup();
    let cost_of = |t_w_c: &Isometry3<f64>| -> f64 {
        let mut cost = 0.0;
        for o in &own {
            let mut r = SVector::<f64, 8>::zeros();
            for (c, (p, z)) in o.points.iter().zip(&o.pixels).enumerate() {
                let p_c = t_w_c.inverse_transform_point(&(working[o.marker] * p));
                match model.project(&p_c) {
                    Ok(u) => r.fixed_rows_mut::<2>(2 * c).copy_from(&(u - z)),
                    Err(_) => return f64::INFINITY,
                }
            }
            let rw = o.whitening * r;
            cost += (0..4)
                .map(|k| settings.loss.rho(rw.fixed_rows::<2>(2 * k).norm_squared()))
                .sum::<f64>();
        }
        cost
    };
    let mut best: Option<(f64, Isometry3<f64>)> = None;
    let mut last_error = String::from("no candidate");
    for &m in &seen {
        let (points, pixels): (Vec<Point3<f64>>, Vec<Point2<f64>>) = own
            .iter()
            .filter(|o| o.marker == m)
            .flat_map(|o| o.points.iter().copied().zip(o.pixels.iter().copied()))
            .unzip();
        let pose = match planar_pose(model, &points, &pixels, &settings.marker_pose) {
            Ok(p) => p,
            Err(e) => {
                last_error = format!("marker {:?}: {e}", markers[m].name);
                continue;
            }
        };
        for solution in std::iter::once(&pose.best).chain(pose.alternative.as_ref()) {
            let t_w_c = working[m] * solution.t_camera_marker.inverse();
            let cost = cost_of(&t_w_c);
            if cost.is_finite() && best.is_none_or(|(c, _)| cost < c) {
                best = Some((cost, t_w_c));
            }
        }
    }
    best.map(|(_, t)| t)
        .ok_or_else(|| ClusterError::NoInitialPose {
            name: cameras[camera].name.clone(),
            reason: last_error,
        })
}

/// Refuses to refine a camera's intrinsics that its observations (and prior) do not fix: the
/// information of its pose and intrinsics, the rest held, must be well conditioned.
fn check_intrinsics_support(
    problem: &Problem,
    lin: &Linearised,
    cameras: &[ClusterCamera],
    min_rcond: f64,
) -> Result<(), ClusterError> {
    for (i, (o, free)) in problem.layout.intrinsics.iter().enumerate() {
        if free.is_empty() {
            continue;
        }
        let mut idx: Vec<usize> = (0..6).map(|k| problem.layout.camera_pose[i] + k).collect();
        idx.extend(*o..*o + free.len());
        let block = lin.h.select_rows(&idx).select_columns(&idx);
        let rcond = scaled_rcond(&block);
        if rcond <= min_rcond {
            return Err(ClusterError::IntrinsicsUnsupported {
                name: cameras[i].name.clone(),
                rcond,
            });
        }
    }
    Ok(())
}

/// Calibrates the cluster. See the module documentation for the method and conventions.
pub fn calibrate_cluster(
    cameras: &[ClusterCamera],
    markers: &[SurveyedMarker],
    observations: &[ClusterObservation],
    settings: &ClusterSettings,
) -> Result<ClusterCalibration, ClusterError> {
    validate_settings(settings, cameras.len())?;
    cameras.iter().try_for_each(validate_camera)?;
    markers.iter().try_for_each(validate_marker)?;
    if observations.is_empty() {
        return Err(ClusterError::NoObservations);
    }
    let prepared = observations
        .iter()
        .enumerate()
        .map(|(k, o)| prepare(k, o, cameras, markers, settings.sigma_u_px))
        .collect::<Result<Vec<_>, _>>()?;

    let offset = markers
        .iter()
        .map(|m| m.t_world_marker.translation.vector)
        .sum::<Vector3<f64>>()
        / markers.len() as f64;
    let to_work = Translation3::from(-offset);
    let working: Vec<Isometry3<f64>> = markers.iter().map(|m| to_work * m.t_world_marker).collect();
    let camera_poses = (0..cameras.len())
        .map(|i| initial_camera_pose(i, cameras, markers, &working, &prepared, settings))
        .collect::<Result<Vec<_>, _>>()?;

    let layout = Layout::new(cameras, markers, settings);
    let problem = Problem {
        marker_priors: marker_priors(markers, &working, &offset, &layout)?,
        intrinsics_priors: intrinsics_priors(cameras, &layout)?,
        observations: prepared,
        layout,
        loss: settings.loss,
    };
    let mut state = State {
        cameras: camera_poses,
        models: cameras.iter().map(|c| c.model).collect(),
        markers: working,
    };
    if settings.refine_intrinsics {
        let lin = problem.linearise(&state)?;
        check_intrinsics_support(&problem, &lin, cameras, settings.min_intrinsics_rcond)?;
    }
    let (iterations, converged, lin) = levenberg_marquardt(&problem, &mut state, &settings.lm)?;
    let mut working_covariance = invert_information(&lin.h).ok_or(ClusterError::Singular)?;
    if settings.propagate_held_intrinsics {
        add_held_intrinsics_covariance(&problem, &state, cameras, &mut working_covariance)?;
    }
    Ok(assemble(
        &problem,
        &state,
        working_covariance,
        offset,
        settings,
        (iterations, converged),
    ))
}

/// The results, converted from the working frame to the world.
fn assemble(
    problem: &Problem,
    state: &State,
    working_covariance: DMatrix<f64>,
    offset: Vector3<f64>,
    settings: &ClusterSettings,
    (iterations, converged): (usize, bool),
) -> ClusterCalibration {
    let layout = &problem.layout;
    let to_world = Translation3::from(offset);
    let blocks = layout.blocks();
    let mut t = DMatrix::identity(layout.dim, layout.dim);
    let ad = translation_adjoint(&offset);
    for b in blocks
        .iter()
        .filter(|b| b.len == 6 && !matches!(b.parameter, Parameter::Intrinsics { .. }))
    {
        t.fixed_view_mut::<6, 6>(b.offset, b.offset).copy_from(&ad);
    }
    let covariance = &t * &working_covariance * t.transpose();

    let relative = relative_poses(layout, state, &working_covariance, settings.reference);
    let intrinsics = settings.refine_intrinsics.then(|| {
        layout
            .intrinsics
            .iter()
            .zip(&state.models)
            .map(|((o, free), model)| {
                let mut cov = IntrinsicsCovariance::zeros();
                let mut mask = [false; N_INTRINSICS];
                for (a, &ka) in free.iter().enumerate() {
                    mask[ka] = true;
                    for (b, &kb) in free.iter().enumerate() {
                        cov[(ka, kb)] = working_covariance[(o + a, o + b)];
                    }
                }
                RefinedIntrinsics {
                    model: *model,
                    covariance: cov,
                    free: mask,
                }
            })
            .collect()
    });

    let (fits, camera_rms_px, chi2_obs) = fit_statistics(problem, state);
    let prior_chi2: f64 = problem
        .marker_priors
        .iter()
        .map(|p| {
            prior_residual(&state.markers[p.marker], &p.survey, &p.sqrt_info)
                .0
                .norm_squared()
        })
        .sum::<f64>()
        + problem
            .intrinsics_priors
            .iter()
            .map(|p| problem.intrinsics_prior_residual(p, state).norm_squared())
            .sum::<f64>();
    let residuals = 8 * problem.observations.len()
        + 6 * problem.marker_priors.len()
        + problem
            .intrinsics_priors
            .iter()
            .map(|p| p.centre.len())
            .sum::<usize>();
    ClusterCalibration {
        world_poses: state.cameras.iter().map(|t| to_world * t).collect(),
        marker_poses: state.markers.iter().map(|t| to_world * t).collect(),
        covariance,
        blocks,
        relative,
        intrinsics,
        camera_rms_px,
        observations: fits,
        chi2: chi2_obs + prior_chi2,
        dof: residuals.saturating_sub(layout.dim),
        iterations,
        converged,
        offset,
        working_covariance,
    }
}

/// Every camera's pose relative to the reference with its covariance
/// `A (P_cc − P_cr − P_rc + P_rr) Aᵀ`, `A = Ad(T_ref⁻¹)` (working frame blocks: the relative pose
/// does not depend on the frame).
fn relative_poses(
    layout: &Layout,
    state: &State,
    p: &DMatrix<f64>,
    reference: usize,
) -> Vec<RelativePose> {
    let r = layout.camera_pose[reference];
    let block = |a: usize, b: usize| p.fixed_view::<6, 6>(a, b).into_owned();
    (0..state.cameras.len())
        .map(|i| {
            let c = layout.camera_pose[i];
            let (t_ref_cam, d_ref, d_cam) =
                relative_pose(&state.cameras[reference], &state.cameras[i]);
            let covariance = if i == reference {
                Matrix6::zeros()
            } else {
                let cov = d_cam * block(c, c) * d_cam.transpose()
                    + d_ref * block(r, r) * d_ref.transpose()
                    + d_cam * block(c, r) * d_ref.transpose()
                    + d_ref * block(r, c) * d_cam.transpose();
                (cov + cov.transpose()) * 0.5
            };
            RelativePose {
                camera: i,
                t_ref_cam: if i == reference {
                    Isometry3::identity()
                } else {
                    t_ref_cam
                },
                covariance,
            }
        })
        .collect()
}

/// Per observation RMS and χ², per camera RMS, and Σ χ² (corners behind a camera count ∞).
fn fit_statistics(problem: &Problem, state: &State) -> (Vec<ObservationFit>, Vec<f64>, f64) {
    let n = state.cameras.len();
    let (mut ss, mut corners) = (vec![0.0; n], vec![0usize; n]);
    let mut total = 0.0;
    let fits = problem
        .observations
        .iter()
        .map(|o| match observation_residual(o, state) {
            Ok(r) => {
                let chi2 = (o.whitening * r).norm_squared();
                ss[o.camera] += r.norm_squared();
                corners[o.camera] += 4;
                total += chi2;
                ObservationFit {
                    rms_px: (r.norm_squared() / 4.0).sqrt(),
                    chi2,
                }
            }
            Err(_) => {
                total = f64::INFINITY;
                ObservationFit {
                    rms_px: f64::INFINITY,
                    chi2: f64::INFINITY,
                }
            }
        })
        .collect();
    let rms = ss
        .iter()
        .zip(&corners)
        .map(|(s, &c)| if c == 0 { 0.0 } else { (s / c as f64).sqrt() })
        .collect();
    (fits, rms, total)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::retract_left;
    use crate::testing::Gaussian;
    use digsight_vision::Distortion;
    use digsight_vision::render::placement::{facing, look_at, turned};
    use nalgebra::UnitQuaternion;

    fn distorted(fx: f64) -> CameraModel {
        CameraModel::pinhole(1280, 960, fx, fx * 0.999, 641.0, 478.0).with_distortion(Distortion {
            k1: -0.12,
            k2: 0.03,
            ..Distortion::default()
        })
    }

    /// Two cameras 0.45 m apart on a cab at 2.5 m, four 2×2 boards at 5–9 m, each camera seeing
    /// three of them; markers 1 and 2 (seen by both) carry a survey covariance.
    struct Synthetic {
        cameras: Vec<ClusterCamera>,
        markers: Vec<SurveyedMarker>,
        truth: Vec<Isometry3<f64>>,
    }

    fn survey_covariance() -> Matrix6<f64> {
        // 1 mrad, 3 mm, with a little correlation so the off-diagonal paths are exercised.
        let mut p = Matrix6::from_diagonal(&Vector6::new(1e-6, 1e-6, 1e-6, 9e-6, 9e-6, 9e-6));
        p[(0, 4)] = 1e-6;
        p[(4, 0)] = 1e-6;
        p
    }

    fn synthetic() -> Synthetic {
        let eyes = [Point3::new(0.0, 0.0, 2.5), Point3::new(0.45, 0.05, 2.45)];
        let centres = [
            Point3::new(-1.9, 6.5, 1.3),
            Point3::new(-0.4, 9.0, 2.2),
            Point3::new(1.0, 7.0, 1.0),
            Point3::new(2.5, 6.0, 1.8),
        ];
        let targets = [Point3::new(-0.5, 7.5, 1.5), Point3::new(1.4, 7.0, 1.5)];
        let truth: Vec<Isometry3<f64>> = eyes
            .iter()
            .zip(&targets)
            .map(|(e, t)| look_at(*e, *t).unwrap())
            .collect();
        let cameras = vec![
            ClusterCamera {
                name: "left".into(),
                model: distorted(1731.0),
                intrinsics_covariance: None,
            },
            ClusterCamera {
                name: "right".into(),
                model: distorted(1725.0),
                intrinsics_covariance: None,
            },
        ];
        let markers = centres
            .iter()
            .enumerate()
            .map(|(j, c)| {
                let yaw = [25.0f64, -15.0, 20.0, -30.0][j].to_radians();
                SurveyedMarker {
                    name: format!("m{j}"),
                    board: MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.1, 4 * j as u32),
                    t_world_marker: turned(&facing(*c, eyes[0]).unwrap(), yaw, 0.1),
                    covariance: (j == 1 || j == 2).then(survey_covariance),
                }
            })
            .collect();
        Synthetic {
            cameras,
            markers,
            truth,
        }
    }

    /// Which markers each camera sees.
    const SEES: [&[usize]; 2] = [&[0, 1, 2], &[1, 2, 3]];

    impl Synthetic {
        fn observations(
            &self,
            sigma: f64,
            frames: usize,
            noise: &mut Gaussian,
        ) -> Vec<ClusterObservation> {
            let mut out = Vec::new();
            for _ in 0..frames {
                for (i, seen) in SEES.iter().enumerate() {
                    for &j in *seen {
                        let m = &self.markers[j];
                        let t_c_m = self.truth[i].inverse() * m.t_world_marker;
                        for tag in m.board.tags() {
                            let corners = m.board.tag_corners(&tag).map(|p| {
                                let u = self.cameras[i].model.project(&(t_c_m * p)).unwrap();
                                assert!(self.cameras[i].model.contains(&u), "{i} {j} {u}");
                                u + noise.vector2() * sigma
                            });
                            out.push(ClusterObservation {
                                camera: i,
                                marker: j,
                                tag_id: tag.id,
                                corners,
                                covariance: None,
                            });
                        }
                    }
                }
            }
            out
        }
    }

    fn pose(a: f64, b: f64, c: f64, t: [f64; 3]) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_euler_angles(a, b, c),
        )
    }

    fn six(k: usize, h: f64) -> Vector6<f64> {
        let mut d = Vector6::zeros();
        d[k] = h;
        d
    }

    /// Max |analytic − numeric| relative to the column's scale.
    fn check_column(what: &str, analytic: &[f64], numeric: &[f64]) {
        let scale = analytic.iter().fold(1e-3f64, |a, v| a.max(v.abs()));
        let err = analytic
            .iter()
            .zip(numeric)
            .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
        assert!(err <= 1e-6 * scale, "{what}: error {err:e} of {scale:e}");
    }

    #[test]
    fn corner_jacobians_match_finite_differences() {
        let model = distorted(1731.0);
        let t_w_c = pose(-1.4, 0.1, 0.2, [0.3, -0.2, 2.5]);
        let t_w_m = pose(1.5, -0.3, 0.4, [0.8, 6.0, 1.5]);
        let p = Point3::new(0.23, -0.23, 0.0);
        let z = model
            .project(&t_w_c.inverse_transform_point(&(t_w_m * p)))
            .unwrap()
            + nalgebra::Vector2::new(3.0, -2.0);
        let l = corner_linearisation(&model, &t_w_c, &t_w_m, &p, &z).unwrap();
        let r = |m: &CameraModel, c: &Isometry3<f64>, t: &Isometry3<f64>| {
            corner_linearisation(m, c, t, &p, &z).unwrap().r
        };
        assert!((l.r.norm() - 13f64.sqrt()).abs() < 1e-9, "{}", l.r);
        for k in 0..6 {
            let h = 1e-6;
            let (a, b) = (six(k, h), six(k, -h));
            let dc = (r(&model, &retract_left(&t_w_c, &a), &t_w_m)
                - r(&model, &retract_left(&t_w_c, &b), &t_w_m))
                / (2.0 * h);
            check_column("d camera", l.d_camera.column(k).as_slice(), dc.as_slice());
            let dm = (r(&model, &t_w_c, &retract_left(&t_w_m, &a))
                - r(&model, &t_w_c, &retract_left(&t_w_m, &b)))
                / (2.0 * h);
            check_column("d marker", l.d_marker.column(k).as_slice(), dm.as_slice());
        }
        let p0 = model.params();
        for k in 0..N_INTRINSICS {
            let h = if k < 4 { 1e-4 * p0[k].abs() } else { 1e-6 };
            let (mut a, mut b) = (p0, p0);
            a[k] += h;
            b[k] -= h;
            let d = (r(&model.with_params(&a), &t_w_c, &t_w_m)
                - r(&model.with_params(&b), &t_w_c, &t_w_m))
                / (2.0 * h);
            check_column(
                PARAM_NAMES[k],
                l.d_intrinsics.column(k).as_slice(),
                d.as_slice(),
            );
        }
    }

    #[test]
    fn prior_residual_jacobian_matches_finite_differences() {
        let survey = pose(0.3, -0.2, 1.1, [3.0, -2.0, 1.0]);
        // Far enough from the survey that J_l⁻¹ is not the identity.
        let t = exp_se3(&Vector6::new(0.2, -0.1, 0.15, 0.3, 0.2, -0.4)) * survey;
        let sqrt_info = Matrix6::from_fn(|i, j| {
            if i == j {
                10.0 + i as f64
            } else if i > j {
                0.5
            } else {
                0.0
            }
        });
        let (r0, j) = prior_residual(&t, &survey, &sqrt_info);
        assert!((r0 - sqrt_info * local_left(&survey, &t)).norm() < 1e-12);
        for k in 0..6 {
            let h = 1e-6;
            let a = prior_residual(&retract_left(&t, &six(k, h)), &survey, &sqrt_info).0;
            let b = prior_residual(&retract_left(&t, &six(k, -h)), &survey, &sqrt_info).0;
            let d = (a - b) / (2.0 * h);
            check_column("prior", j.column(k).as_slice(), d.as_slice());
        }
    }

    #[test]
    fn relative_pose_jacobians_match_finite_differences() {
        let t_ref = pose(-1.4, 0.1, 0.2, [100.0, -50.0, 2.5]);
        let t_cam = pose(-1.3, 0.05, -0.3, [100.4, -50.1, 2.45]);
        let (t0, d_ref, d_cam) = relative_pose(&t_ref, &t_cam);
        assert!(
            (t0.to_homogeneous() - (t_ref.inverse() * t_cam).to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
        let err = |a: &Isometry3<f64>, b: &Isometry3<f64>| local_left(&t0, &relative_pose(a, b).0);
        for k in 0..6 {
            let h = 1e-6;
            let (p, m) = (six(k, h), six(k, -h));
            let dr = (err(&retract_left(&t_ref, &p), &t_cam)
                - err(&retract_left(&t_ref, &m), &t_cam))
                / (2.0 * h);
            check_column("d ref", d_ref.column(k).as_slice(), dr.as_slice());
            let dc = (err(&t_ref, &retract_left(&t_cam, &p))
                - err(&t_ref, &retract_left(&t_cam, &m)))
                / (2.0 * h);
            check_column("d cam", d_cam.column(k).as_slice(), dc.as_slice());
        }
    }

    /// The assembled gradient (every block: camera poses, intrinsics, marker poses, both priors,
    /// the robust weights) is half the gradient of the cost, by central differences.
    #[test]
    fn the_assembled_gradient_is_half_the_gradient_of_the_cost() {
        let s = synthetic();
        // Noise of 1 px puts some corners past Huber's k = 3 at σ_u = 0.2.
        let obs = s.observations(1.0, 1, &mut Gaussian::new(3));
        let mut cams = s.cameras.clone();
        cams[0].intrinsics_covariance = Some(IntrinsicsCovariance::from_diagonal(
            &SVector::<f64, 9>::from_column_slice(&[
                25.0, 25.0, 16.0, 16.0, 1e-4, 1e-5, 0.0, 0.0, 0.0,
            ]),
        ));
        let settings = ClusterSettings {
            refine_intrinsics: true,
            ..ClusterSettings::default()
        };
        let layout = Layout::new(&cams, &s.markers, &settings);
        let offset = Vector3::new(0.5, 7.0, 1.5);
        let to_work = Translation3::from(-offset);
        let working: Vec<_> = s
            .markers
            .iter()
            .map(|m| to_work * m.t_world_marker)
            .collect();
        let problem = Problem {
            observations: obs
                .iter()
                .enumerate()
                .map(|(k, o)| prepare(k, o, &cams, &s.markers, 0.2).unwrap())
                .collect(),
            marker_priors: marker_priors(&s.markers, &working, &offset, &layout).unwrap(),
            intrinsics_priors: intrinsics_priors(&cams, &layout).unwrap(),
            layout,
            loss: settings.loss,
        };
        let mut models: Vec<CameraModel> = cams.iter().map(|c| c.model).collect();
        let mut p = models[0].params();
        p[0] += 4.0;
        p[4] -= 0.01;
        models[0] = models[0].with_params(&p);
        let state = State {
            cameras: s
                .truth
                .iter()
                .map(|t| exp_se3(&Vector6::new(1e-3, -2e-3, 1e-3, 0.01, -0.02, 0.01)) * to_work * t)
                .collect(),
            models,
            // Off their surveys, so the priors' J_l⁻¹ is exercised.
            markers: working
                .iter()
                .map(|t| exp_se3(&Vector6::new(-2e-3, 1e-3, 3e-3, 0.004, 0.002, -0.003)) * t)
                .collect(),
        };
        let lin = problem.linearise(&state).unwrap();
        assert_eq!(problem.layout.dim, 2 * 12 + 12);
        let huber_active = problem.observations.iter().any(|o| {
            let rw = o.whitening * observation_residual(o, &state).unwrap();
            (0..4).any(|k| rw.fixed_rows::<2>(2 * k).norm() > 3.0)
        });
        assert!(huber_active);
        for k in 0..problem.layout.dim {
            let h = 1e-7;
            let mut d = DVector::zeros(problem.layout.dim);
            d[k] = h;
            let up = problem.cost(&problem.retract(&state, &d)).unwrap();
            let down = problem.cost(&problem.retract(&state, &-d)).unwrap();
            let numeric = (up - down) / (4.0 * h);
            let scale = lin.g[k].abs().max(1e-2 * lin.g.amax());
            assert!(
                (numeric - lin.g[k]).abs() < 1e-5 * scale,
                "parameter {k}: numeric {numeric} analytic {}",
                lin.g[k]
            );
        }
    }

    /// Held but uncertain intrinsics: the covariance gains `S P_θ Sᵀ`, S the sensitivity of
    /// the estimate to them, here measured by re-solving with perturbed models.
    #[test]
    fn held_intrinsics_uncertainty_is_propagated_into_the_relative_pose() {
        let s = synthetic();
        let obs = s.observations(0.0, 1, &mut Gaussian::new(1));
        let sd = [2.0, 2.0, 1.5, 1.5, 0.004, 0.002, 0.0, 0.0, 0.0];
        let p_theta =
            IntrinsicsCovariance::from_diagonal(&SVector::<f64, 9>::from_fn(|k, _| sd[k] * sd[k]));
        let mut cams = s.cameras.clone();
        cams[1].intrinsics_covariance = Some(p_theta);
        let on = ClusterSettings::default();
        let off = ClusterSettings {
            propagate_held_intrinsics: false,
            ..on
        };
        let with = calibrate_cluster(&cams, &s.markers, &obs, &on).unwrap();
        let without = calibrate_cluster(&cams, &s.markers, &obs, &off).unwrap();
        let added = with.relative[1].covariance - without.relative[1].covariance;
        let rel0 = without.relative[1].t_ref_cam;
        let mut sens = SMatrix::<f64, 6, 9>::zeros();
        for k in 0..6 {
            let rel = |h: f64| {
                let mut c = cams.clone();
                let mut p = c[1].model.params();
                p[k] += h;
                c[1].model = c[1].model.with_params(&p);
                let cal = calibrate_cluster(&c, &s.markers, &obs, &off).unwrap();
                local_left(&rel0, &cal.relative[1].t_ref_cam)
            };
            let h = 1e-3 * sd[k];
            sens.set_column(k, &((rel(h) - rel(-h)) / (2.0 * h)));
        }
        let expected = sens * p_theta * sens.transpose();
        let err = (added - expected).abs().max();
        assert!(
            err < 1e-4 * expected.abs().max(),
            "{err:e}\n{added}\n{expected}"
        );
        // The focal lengths' uncertainty dominates the depth: the added part is not negligible.
        assert!(added.trace() > without.relative[1].covariance.trace());
    }

    /// Far from the world origin the working frame keeps the solve and the relative covariance
    /// as they are near it: exact markers at UTM-like coordinates, and uncertain ones 3 km out
    /// (a world-frame survey covariance's rotation–translation coupling grows with the distance
    /// to the origin; at 5000 km it is numerically singular, see the module's limits).
    #[test]
    fn coordinates_far_from_the_origin_give_the_same_calibration() {
        let local = synthetic();
        let obs = local.observations(0.2, 1, &mut Gaussian::new(5));
        let d = ClusterSettings::default();
        let exact: Vec<SurveyedMarker> = local
            .markers
            .iter()
            .map(|m| SurveyedMarker {
                covariance: None,
                ..m.clone()
            })
            .collect();
        for (markers, shift) in [
            (&exact, Translation3::new(5.0e5, 5.2e6, 100.0)),
            (&local.markers, Translation3::new(2.0e3, -3.0e3, 100.0)),
        ] {
            let ad = translation_adjoint(&shift.vector);
            let far: Vec<SurveyedMarker> = markers
                .iter()
                .map(|m| SurveyedMarker {
                    t_world_marker: shift * m.t_world_marker,
                    covariance: m.covariance.map(|p| ad * p * ad.transpose()),
                    ..m.clone()
                })
                .collect();
            let a = calibrate_cluster(&local.cameras, markers, &obs, &d).unwrap();
            let b = calibrate_cluster(&local.cameras, &far, &obs, &d).unwrap();
            let (ra, rb) = (&a.relative[1], &b.relative[1]);
            assert!(local_left(&ra.t_ref_cam, &rb.t_ref_cam).norm() < 1e-8);
            let err = (ra.covariance - rb.covariance).abs().max();
            assert!(err < 1e-6 * ra.covariance.abs().max(), "{shift}: {err:e}");
            let moved = shift * a.world_poses[0];
            // Compared as position and angle: a world-frame tangent turns 1e-12 rad about a
            // far origin into 1e-5 m of "translation".
            let dp = (moved.translation.vector - b.world_poses[0].translation.vector).norm();
            let angle = (moved.rotation.inverse() * b.world_poses[0].rotation).angle();
            assert!(dp < 1e-6 && angle < 1e-9, "{shift}: {dp} m, {angle} rad");
        }
    }

    fn assert_recovered(cal: &ClusterCalibration, s: &Synthetic, tol: f64) {
        for (i, t) in s.truth.iter().enumerate() {
            let e = local_left(t, &cal.world_poses[i]);
            assert!(e.norm() < tol, "camera {i}: {e}");
        }
        let truth_rel = s.truth[0].inverse() * s.truth[1];
        let rel = &cal.relative[1];
        assert!(local_left(&truth_rel, &rel.t_ref_cam).norm() < tol);
        assert_eq!(cal.relative[0].t_ref_cam, Isometry3::identity());
        assert_eq!(cal.relative[0].covariance, Matrix6::zeros());
    }

    #[test]
    fn noise_free_corners_recover_the_truth() {
        let s = synthetic();
        let obs = s.observations(0.0, 1, &mut Gaussian::new(1));
        let cal =
            calibrate_cluster(&s.cameras, &s.markers, &obs, &ClusterSettings::default()).unwrap();
        assert!(cal.converged);
        assert_recovered(&cal, &s, 1e-9);
        for (j, m) in s.markers.iter().enumerate() {
            assert!(local_left(&m.t_world_marker, &cal.marker_poses[j]).norm() < 1e-9);
        }
        assert!(cal.camera_rms_px.iter().all(|&r| r < 1e-7));
        // 2 cameras + 2 uncertain markers.
        assert_eq!(cal.covariance.nrows(), 24);
        assert_eq!(cal.dof, 8 * obs.len() + 12 - 24);
        // The relative pose is better known than either camera's world pose, which shares the
        // uncertain markers' error.
        let rel = cal.relative[1].covariance;
        let world = cal.world_covariance(1).unwrap();
        assert!(rel.trace() > 0.0 && rel.trace() < world.trace());
        // The world-frame joint covariance's camera block is the one `world_covariance` gives.
        let o = cal.blocks[1].offset;
        assert!(
            (cal.covariance.fixed_view::<6, 6>(o, o) - world)
                .abs()
                .max()
                < 1e-15
        );
    }

    #[test]
    fn noise_free_corners_recover_the_intrinsics_too() {
        let s = synthetic();
        let obs = s.observations(0.0, 1, &mut Gaussian::new(1));
        let truth = s.cameras.clone();
        let mut start = s.cameras.clone();
        for c in &mut start {
            let mut p = c.model.params();
            p[0] *= 1.01;
            p[1] *= 0.99;
            p[2] += 3.0;
            p[4] += 0.02;
            c.model = c.model.with_params(&p);
        }
        let settings = ClusterSettings {
            refine_intrinsics: true,
            ..ClusterSettings::default()
        };
        let cal = calibrate_cluster(&start, &s.markers, &obs, &settings).unwrap();
        assert!(cal.converged);
        assert_recovered(&cal, &s, 1e-8);
        let refined = cal.intrinsics.as_ref().unwrap();
        for (r, t) in refined.iter().zip(&truth) {
            let (e, p) = (r.model.params(), t.model.params());
            for k in 0..N_INTRINSICS {
                assert!(
                    (e[k] - p[k]).abs() < 1e-7 * p[k].abs().max(1.0),
                    "{}",
                    PARAM_NAMES[k]
                );
            }
            assert_eq!(
                r.free,
                [true, true, true, true, true, true, false, false, false]
            );
            assert!(r.std_dev()[0] > 0.0 && r.std_dev()[8] == 0.0);
        }
    }

    /// Synthetic Gaussian corners: the spread of the relative pose over many trials matches its
    /// reported covariance (the survey errors drawn from their covariance too).
    #[test]
    fn relative_pose_covariance_is_consistent_on_synthetic_noise() {
        let s = synthetic();
        let trials = 200;
        let mut noise = Gaussian::new(7);
        let chol = survey_covariance().cholesky().unwrap().l();
        let mut nees = 0.0;
        for _ in 0..trials {
            let obs = s.observations(0.2, 2, &mut noise);
            let mut markers = s.markers.clone();
            for m in markers.iter_mut().filter(|m| m.covariance.is_some()) {
                let z = Vector6::from_fn(|_, _| noise.sample());
                m.t_world_marker = exp_se3(&(chol * z)) * m.t_world_marker;
            }
            let cal =
                calibrate_cluster(&s.cameras, &markers, &obs, &ClusterSettings::default()).unwrap();
            let e = local_left(
                &cal.relative[1].t_ref_cam,
                &(s.truth[0].inverse() * s.truth[1]),
            );
            nees += (e.transpose() * cal.relative[1].covariance.try_inverse().unwrap() * e)[0];
        }
        let mean = nees / trials as f64;
        let n = trials as f64;
        let (lo, hi) = (
            crate::chi_square_quantile(6.0 * n, 0.005) / n,
            crate::chi_square_quantile(6.0 * n, 0.995) / n,
        );
        assert!(
            (lo..=hi).contains(&mean),
            "mean NEES {mean} outside [{lo}, {hi}]"
        );
    }

    #[test]
    fn detections_are_matched_to_markers_by_family_and_id() {
        let s = synthetic();
        let det = |family, id| Detection {
            family,
            id,
            hamming: 0,
            decision_margin: 50.0,
            center: Point2::new(1.0, 2.0),
            corners: [Point2::new(1.0, 2.0); 4],
            corner_covariance: (id == 5).then(|| CornerCovariance::identity() * 0.01),
            corner_standing_covariance: None,
        };
        let detections = vec![
            det(TagFamily::Tag36h11, 5),
            det(TagFamily::Tag36h11, 99),
            det(TagFamily::Tag25h9, 2),
            det(TagFamily::Tag36h11, 12),
        ];
        let (obs, unmatched) = observations_from_detections(1, &s.markers, &detections);
        assert_eq!(obs.len(), 2);
        assert_eq!((obs[0].camera, obs[0].marker, obs[0].tag_id), (1, 1, 5));
        assert_eq!(obs[0].covariance, Some(CornerCovariance::identity() * 0.01));
        assert_eq!(
            (obs[1].marker, obs[1].tag_id, obs[1].covariance),
            (3, 12, None)
        );
        assert_eq!(
            unmatched,
            vec![
                UnmatchedTag {
                    family: TagFamily::Tag36h11,
                    id: 99
                },
                UnmatchedTag {
                    family: TagFamily::Tag25h9,
                    id: 2
                },
            ]
        );
    }

    #[test]
    fn bad_input_is_refused_with_a_typed_error() {
        let s = synthetic();
        let obs = s.observations(0.0, 1, &mut Gaussian::new(1));
        let d = ClusterSettings::default();
        let run = |cams: &[ClusterCamera],
                   marks: &[SurveyedMarker],
                   o: &[ClusterObservation],
                   st: &ClusterSettings| {
            calibrate_cluster(cams, marks, o, st).unwrap_err()
        };
        assert_eq!(
            run(&s.cameras, &s.markers, &[], &d),
            ClusterError::NoObservations
        );
        let only_left: Vec<_> = obs.iter().filter(|o| o.camera == 0).cloned().collect();
        assert_eq!(
            run(&s.cameras, &s.markers, &only_left, &d),
            ClusterError::CameraSeesNothing {
                name: "right".into()
            }
        );
        let mut bad = obs.clone();
        bad[3].marker = 9;
        assert!(matches!(
            run(&s.cameras, &s.markers, &bad, &d),
            ClusterError::InvalidObservation { observation: 3, .. }
        ));
        let mut bad = obs.clone();
        bad[4].camera = 2;
        assert!(matches!(
            run(&s.cameras, &s.markers, &bad, &d),
            ClusterError::InvalidObservation { observation: 4, .. }
        ));
        let mut bad = obs.clone();
        bad[5].tag_id = 13; // on marker 3, not on marker 0
        assert!(matches!(
            run(&s.cameras, &s.markers, &bad, &d),
            ClusterError::InvalidObservation { observation: 5, .. }
        ));
        let mut bad = obs.clone();
        bad[6].corners[2].x = f64::NAN;
        assert!(matches!(
            run(&s.cameras, &s.markers, &bad, &d),
            ClusterError::InvalidObservation { observation: 6, .. }
        ));
        let mut bad = obs.clone();
        bad[7].covariance = Some(-CornerCovariance::identity());
        assert!(matches!(
            run(&s.cameras, &s.markers, &bad, &d),
            ClusterError::InvalidObservation { observation: 7, .. }
        ));
        let mut marks = s.markers.clone();
        marks[2].t_world_marker.translation.vector.y = f64::INFINITY;
        assert!(matches!(
            run(&s.cameras, &marks, &obs, &d),
            ClusterError::InvalidMarker { .. }
        ));
        let mut marks = s.markers.clone();
        marks[1].covariance = Some(Matrix6::zeros());
        assert!(matches!(
            run(&s.cameras, &marks, &obs, &d),
            ClusterError::InvalidMarker { .. }
        ));
        let mut cams = s.cameras.clone();
        cams[0].model.intrinsics.fx = f64::NAN;
        assert!(matches!(
            run(&cams, &s.markers, &obs, &d),
            ClusterError::InvalidCamera { .. }
        ));
        let st = ClusterSettings { reference: 2, ..d };
        assert_eq!(
            run(&s.cameras, &s.markers, &obs, &st),
            ClusterError::UnknownReference {
                reference: 2,
                cameras: 2
            }
        );
        let st = ClusterSettings {
            sigma_u_px: 0.0,
            ..d
        };
        assert!(matches!(
            run(&s.cameras, &s.markers, &obs, &st),
            ClusterError::InvalidSetting {
                name: "sigma_u_px",
                ..
            }
        ));
    }

    #[test]
    fn intrinsics_a_single_marker_cannot_fix_are_refused_unless_a_prior_supports_them() {
        let s = synthetic();
        // The right camera sees only marker 3: one plane cannot fix fx, fy, cx, cy and the pose.
        let obs: Vec<_> = s
            .observations(0.0, 1, &mut Gaussian::new(1))
            .into_iter()
            .filter(|o| o.camera == 0 || o.marker == 3)
            .collect();
        let settings = ClusterSettings {
            refine_intrinsics: true,
            ..ClusterSettings::default()
        };
        match calibrate_cluster(&s.cameras, &s.markers, &obs, &settings) {
            Err(ClusterError::IntrinsicsUnsupported { name, rcond }) => {
                assert_eq!(name, "right");
                assert!(rcond < MIN_INTRINSICS_RCOND, "{rcond}");
            }
            other => panic!("{other:?}"),
        }
        // Without refining, the same data calibrate the poses.
        let cal =
            calibrate_cluster(&s.cameras, &s.markers, &obs, &ClusterSettings::default()).unwrap();
        assert_recovered(&cal, &s, 1e-9);
        // With a prior (k3 and p1, p2 at zero variance: held fixed), they are refined.
        let mut cams = s.cameras.clone();
        let prior = IntrinsicsCovariance::from_diagonal(&SVector::<f64, 9>::from_column_slice(&[
            25.0, 25.0, 16.0, 16.0, 1e-4, 1e-5, 0.0, 0.0, 0.0,
        ]));
        cams[1].intrinsics_covariance = Some(prior);
        let cal = calibrate_cluster(&cams, &s.markers, &obs, &settings).unwrap();
        let refined = &cal.intrinsics.as_ref().unwrap()[1];
        assert_eq!(
            refined.free,
            [true, true, true, true, true, true, false, false, false]
        );
        // Exact data at the prior's centre: nothing moves, and the prior bounds the variances.
        assert!((refined.model.params()[0] - s.cameras[1].model.params()[0]).abs() < 1e-6);
        assert!(refined.covariance[(0, 0)] <= 25.0 && refined.covariance[(0, 0)] > 0.0);
    }
}
