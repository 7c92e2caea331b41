//! Stick calibration: where the bucket pin and the teeth are relative to the stick's marker.
//!
//! # The model
//!
//! The stick carries an AprilTag marker whose world pose `T_world_marker` (with a 6×6 covariance)
//! comes from the camera network. The bucket hangs on the bucket pin, whose axis is fixed in the
//! stick, hence in the marker frame. In a calibration session the machine stands still at N ≥ 3
//! positions (stick and bucket moved between them); at each a total station shoots, in world
//! coordinates with a stated σ, some of: the pin's centre point, both ends of the pin, and the
//! left, centre and right teeth reference points. A shot of target `y` (marker coordinates) at
//! position i is modelled as
//!
//! ```text
//! p_world = exp(ω_i)·(T_world_marker,i · y) + v_i  + noise(σ)
//! pin centre:  y = c
//! pin end j:   y = c + s_j·a
//! tooth k:     y = c + R_marker_pin · Rz(θ_i) · t_k
//! ```
//!
//! # Frames and parameterisation
//!
//! - **Pin frame** (fixed in the stick): origin `c`, the pin centre in the marker frame; z = `a`,
//!   the pin axis (unit); x = the settings' `reference_direction` (marker frame, default marker
//!   −y) made orthogonal to the axis, `x = normalize(r − (r·a)a)`; y = z × x. The axis is
//!   oriented from the left tooth towards the right one (if both are estimated), otherwise so
//!   that it has a non-negative marker-z component.
//! - **Bucket frame**: the pin frame turned by the bucket angle θ about z. Its x is the direction
//!   from the pin to the centre tooth (projected orthogonally to the axis), which is
//!   [`crate::linkage`]'s bucket-frame convention (+x along pin → teeth). So the centre tooth has
//!   bucket y = 0 by definition; if the centre tooth is never shot, the left (else the right)
//!   tooth takes its role (the "gauge tooth", [`StickCalibration::gauge_tooth`]).
//! - **θ_i** is the angle from the pin frame's x to the bucket frame's x about the axis, so the
//!   rotation about the axis that `T_marker_pin` leaves open is fixed by the reference direction.
//!   Angles are reported within π of their circular mean, so a session never straddles a 2π jump.
//! - **The pin centre** is the surveyed pin point if any was shot. Without one, it is the midpoint
//!   of the pin ends (`s_0 = −s_1`); without pin ends either, it is the point on the axis in the
//!   gauge tooth's plane of rotation (gauge tooth bucket z = 0). See [`PinCentreDefinition`].
//!
//! Estimated jointly: `c` (3), the axis (2: a rotation of the pin frame about its own x and y,
//! with the small rotation about z that keeps x on the reference convention to first order, so
//! the covariance is in the documented gauge), the pin-end offsets `s_j` (0–2), θ_i at each
//! position with a tooth shot, the teeth in the bucket frame (3 each, fewer for the gauge tooth)
//! and — as nuisance variables — each position's marker-pose error δ_i = (ω_i, v_i).
//!
//! # Noise model and covariance
//!
//! Every shot is weighted by its own σ (isotropic). Each marker pose is treated as a nuisance
//! variable with its covariance as a prior, in the camera network's convention: the true pose is
//! `exp(δ)·T_est`, δ ~ N(0, P), ordered (rotation, translation), perturbation on the left (world
//! frame). The chart used, `(exp(ω)·R, exp(ω)·t + v)`, equals SE(3)'s `exp(δ)·T` to first order;
//! the second-order difference is |ω||v| ≈ 1e-7 m here. Estimating the poses jointly (instead
//! of inflating each shot's covariance by the pose's) keeps the correlation between the shots of
//! one position exact: all of them move together when the marker pose is off.
//!
//! The problem is solved by Levenberg–Marquardt with analytic Jacobians (checked against finite
//! differences in the tests). The reported covariances are the inverse normal matrix, **not**
//! scaled by the fit's χ²: they are what the stated σ's and marker covariances imply; the χ² test
//! says whether the data agree. `T_marker_pin`'s covariance is 6×6, (rotation, translation), left
//! perturbation in the marker frame, and of rank 5: the rotation about the axis is conventional.
//!
//! # Outliers
//!
//! After a fit, each shot's residual is normalised by its own predicted covariance (the Mahalanobis
//! distance of the 3-D whitened residual under `I − J H⁻¹ Jᵀ`); the worst shot above
//! `rejection_threshold` (default 5) is dropped and the problem re-fitted, up to `max_rejections`
//! times. Rejected shots are reported with their residual against the final model. A rejection
//! that would leave the problem undetermined (say, the only tooth shot of a position needed for
//! the axis) is not made: the shot stays, flagged only by its normalised residual.
//!
//! # Bucket-angle map
//!
//! With potentiometer readings at ≥ degree + 2 positions, a [`PotentiometerMap`] is fitted to
//! (reading, θ_i), with the prediction σ propagated from the θ_i's joint covariance and the
//! reading noise. With [`LinkageDimensions`], θ_i is compared to the linkage's angle at the
//! stroke `stroke_per_reading · reading + stroke_at_zero_reading`, with a fitted offset (and the
//! sign that fits: the linkage's angles are counterclockwise in its stick frame, whose z may be
//! either way along our axis).
//!
//! # Using the result
//!
//! A tooth's world position is `T_world_marker · T_marker_pin · Rz(θ) · t_bucket`, with θ from
//! the potentiometer map (or the linkage plus [`LinkageFit::offset`]);
//! [`StickCalibration::tooth_in_marker`] gives `T_marker_pin · Rz(θ) · t_bucket` with the
//! calibration's covariance, to be combined with the live marker pose's.
//!
//! # Limits
//!
//! First-order (linearised) covariances; isotropic shot σ; a pure hinge (no pin play); the
//! marker poses of different positions are independent. The teeth must be shot at ≥ 3 positions,
//! and without pin-end shots the axis comes from a tooth's circle, so one tooth must be shot at
//! ≥ 3 positions over ≥ 10° of bucket angle.

use std::fmt;

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Matrix3x2, Matrix6, Point3, Rotation3, SymmetricEigen,
    Translation3, Unit, UnitQuaternion, Vector2, Vector3, Vector6,
};
use thiserror::Error;

use crate::linkage::{CalibrationError, LinkageDimensions, LinkageError, PotentiometerMap};

// ---------------------------------------------------------------------------------------------
// Input
// ---------------------------------------------------------------------------------------------

/// A total-station shot: world coordinates (metres) and its isotropic standard deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurveyedPoint {
    pub position: Point3<f64>,
    pub sigma_m: f64,
}

/// Everything recorded at one calibration position.
#[derive(Debug, Clone, PartialEq)]
pub struct StickPosition {
    /// The stick marker's pose from the camera network.
    pub t_world_marker: Isometry3<f64>,
    /// Its 6×6 covariance: (rotation, translation), left perturbation, world frame.
    pub marker_covariance: Matrix6<f64>,
    /// Bucket-cylinder potentiometer reading (any unit), if recorded.
    pub potentiometer: Option<f64>,
    /// A point on the pin axis (e.g. the centre of the pin's end face).
    pub pin: Option<SurveyedPoint>,
    /// Both ends of the pin (points on its axis), which give the axis directly.
    pub pin_ends: Option<[SurveyedPoint; 2]>,
    /// Teeth reference points, indexed by [`Tooth::index`]: left, centre, right.
    pub teeth: [Option<SurveyedPoint>; 3],
}

/// A teeth reference point; left and right as seen from the cab.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Tooth {
    Left,
    Centre,
    Right,
}

impl Tooth {
    pub const ALL: [Tooth; 3] = [Tooth::Left, Tooth::Centre, Tooth::Right];

    /// Index into [`StickPosition::teeth`] and [`StickCalibration::teeth`].
    pub fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for Tooth {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Tooth::Left => "left tooth",
            Tooth::Centre => "centre tooth",
            Tooth::Right => "right tooth",
        })
    }
}

/// What a shot was aimed at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SurveyTarget {
    Pin,
    /// Index 0 or 1 into [`StickPosition::pin_ends`].
    PinEnd(usize),
    Tooth(Tooth),
}

impl fmt::Display for SurveyTarget {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SurveyTarget::Pin => f.write_str("pin"),
            SurveyTarget::PinEnd(j) => write!(f, "pin end {j}"),
            SurveyTarget::Tooth(t) => write!(f, "{t}"),
        }
    }
}

/// One shot: which position, which target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ShotId {
    pub position: usize,
    pub target: SurveyTarget,
}

impl fmt::Display for ShotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} at position {}", self.target, self.position)
    }
}

/// Settings of [`calibrate`].
#[derive(Debug, Clone, PartialEq)]
pub struct StickSettings {
    /// Marker-frame direction that, made orthogonal to the axis, is θ = 0 (default marker −y).
    pub reference_direction: Vector3<f64>,
    /// Degree of the [`PotentiometerMap`] (1–5, default 2).
    pub potentiometer_degree: usize,
    /// Potentiometer reading noise σ (reading units; default 0), for the map's prediction σ.
    pub potentiometer_sigma: f64,
    /// If given, θ_i is compared with the linkage's angle at each reading's stroke.
    pub linkage: Option<LinkageDimensions>,
    /// Stroke (m) = `stroke_per_reading · reading + stroke_at_zero_reading` (default 1, 0).
    pub stroke_per_reading: f64,
    pub stroke_at_zero_reading: f64,
    /// Normalised residual above which a shot is rejected (default 5; ∞ never rejects).
    pub rejection_threshold: f64,
    /// At most this many shots are rejected (default 3).
    pub max_rejections: usize,
    /// The χ² test passes if its p-value is at least this (default 0.01).
    pub chi2_significance: f64,
    /// Levenberg–Marquardt iteration limit per fit (default 100).
    pub max_iterations: usize,
}

impl Default for StickSettings {
    fn default() -> Self {
        Self {
            reference_direction: -Vector3::y(),
            potentiometer_degree: 2,
            potentiometer_sigma: 0.0,
            linkage: None,
            stroke_per_reading: 1.0,
            stroke_at_zero_reading: 0.0,
            rejection_threshold: 5.0,
            max_rejections: 3,
            chi2_significance: 0.01,
            max_iterations: 100,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// A block of the estimated parameters, to name what a degenerate configuration fails to fix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Parameter {
    PinCentre,
    PinAxis,
    PinEndOffset,
    BucketAngle { position: usize },
    ToothPoint(Tooth),
    MarkerPose { position: usize },
}

impl fmt::Display for Parameter {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Parameter::PinCentre => f.write_str("the pin centre"),
            Parameter::PinAxis => f.write_str("the pin axis direction"),
            Parameter::PinEndOffset => f.write_str("the pin ends' offsets along the axis"),
            Parameter::BucketAngle { position } => {
                write!(f, "the bucket angle at position {position}")
            }
            Parameter::ToothPoint(t) => write!(f, "the {t}'s bucket-frame position"),
            Parameter::MarkerPose { position } => {
                write!(f, "the marker pose at position {position}")
            }
        }
    }
}

/// Why a stick calibration failed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum StickCalibrationError {
    #[error("position {position}: `{field}` is not finite")]
    NonFinite {
        position: usize,
        field: &'static str,
    },
    #[error("{shot}: σ = {sigma} m must be positive and finite")]
    InvalidSigma { shot: ShotId, sigma: f64 },
    #[error("position {position}: the marker covariance is not symmetric positive definite")]
    MarkerCovariance { position: usize },
    #[error("setting `{field}` is invalid: {reason}")]
    InvalidSettings {
        field: &'static str,
        reason: &'static str,
    },
    #[error("teeth were shot at {got} positions; at least 3 are needed")]
    TooFewTeethPositions { got: usize },
    #[error(
        "no pin-end shots, so the pin axis must come from a tooth's circle, which needs one \
         tooth shot at 3 or more positions; the most any tooth has is {most}"
    )]
    AxisUndetermined { most: usize },
    #[error(
        "the bucket angles span only {range_deg:.2}°; without pin-end shots at least 10° is \
         needed to determine the pin axis from the teeth"
    )]
    AnglesNotSpread { range_deg: f64 },
    #[error(
        "the reference direction is only {angle_deg:.1}° from the pin axis; choose one at least \
         10° away"
    )]
    ReferenceAlongAxis { angle_deg: f64 },
    #[error(
        "position {position}: its teeth are never shot together with the gauge tooth (directly \
         or through other positions), so its bucket angle is undetermined"
    )]
    BucketAngleUndetermined { position: usize },
    #[error(
        "degenerate configuration: the normal matrix is singular (reciprocal condition \
         {rcond:.1e}); {parameter} is not determined by the shots"
    )]
    Degenerate { parameter: Parameter, rcond: f64 },
    #[error("the fit did not converge in {iterations} iterations")]
    NotConverged { iterations: usize },
    #[error("potentiometer map: {0}")]
    AngleMap(#[from] CalibrationError),
    #[error("linkage check at position {position}: {source}")]
    Linkage {
        position: usize,
        source: LinkageError,
    },
}

type Result<T> = std::result::Result<T, StickCalibrationError>;

// ---------------------------------------------------------------------------------------------
// Output
// ---------------------------------------------------------------------------------------------

/// How the pin centre's position along the axis is defined (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PinCentreDefinition {
    /// The surveyed pin point.
    PinShot,
    /// Midway between the pin ends.
    PinEndsMidpoint,
    /// On the axis, in the plane the given tooth turns in.
    ToothPlane(Tooth),
}

/// A teeth reference point in the bucket frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToothEstimate {
    pub position: Point3<f64>,
    /// Bucket frame; the gauge tooth's fixed components have zero rows and columns.
    pub covariance: Matrix3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BucketAngle {
    /// Radians, from the pin frame's x to the bucket frame's x about the axis.
    pub theta: f64,
    pub sigma: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShotResidual {
    pub id: ShotId,
    /// Measured minus predicted, world frame, metres.
    pub residual_m: Vector3<f64>,
    /// Mahalanobis distance of the residual under its predicted covariance (≈ χ with 3 dof).
    pub normalised: f64,
    pub rejected: bool,
}

impl ShotResidual {
    /// Length of the residual, millimetres.
    pub fn residual_mm(&self) -> f64 {
        self.residual_m.norm() * 1e3
    }
}

/// χ² of the fit (shots and marker priors) against its degrees of freedom.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChiSquareTest {
    pub chi2: f64,
    /// 3 × shots − estimated parameters (the marker poses and their priors cancel).
    pub dof: usize,
    /// P(χ²_dof ≥ chi2); 1 when dof = 0.
    pub p_value: f64,
    pub passed: bool,
}

/// An angle at one position against a model of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AngleResidual {
    pub position: usize,
    pub reading: f64,
    /// The calibrated bucket angle θ_i.
    pub theta: f64,
    /// The model's angle at this reading.
    pub predicted: f64,
}

impl AngleResidual {
    pub fn residual(&self) -> f64 {
        self.theta - self.predicted
    }
}

/// The potentiometer map fitted to (reading, θ_i).
#[derive(Debug, Clone, PartialEq)]
pub struct AngleMapFit {
    pub map: PotentiometerMap,
    pub residuals: Vec<AngleResidual>,
    /// RMS of the residuals, radians.
    pub rms: f64,
    /// Covariance of the polynomial's coefficients (normalised reading, ascending powers).
    coefficient_covariance: DMatrix<f64>,
}

impl AngleMapFit {
    /// σ of the map's angle at `reading` from the calibration's θ_i and reading noise.
    pub fn prediction_sigma(&self, reading: f64) -> f64 {
        let basis = normalised_powers(&self.map, reading);
        (basis.transpose() * &self.coefficient_covariance * &basis)[(0, 0)]
            .max(0.0)
            .sqrt()
    }
}

/// θ_i against the linkage's angle: `θ ≈ sign · linkage_angle + offset`.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkageFit {
    /// +1 if the linkage's stick-frame z is along our axis, −1 if against it.
    pub sign: f64,
    pub offset: f64,
    pub offset_sigma: f64,
    pub residuals: Vec<AngleResidual>,
    pub rms: f64,
}

/// The result of [`calibrate`].
#[derive(Debug, Clone, PartialEq)]
pub struct StickCalibration {
    /// The pin frame in the marker frame.
    pub t_marker_pin: Isometry3<f64>,
    /// (rotation, translation), left perturbation in the marker frame; rank 5.
    pub t_marker_pin_covariance: Matrix6<f64>,
    /// Covariance of the pin centre (marker frame).
    pub pin_centre_covariance: Matrix3<f64>,
    /// Covariance of the unit axis vector (marker frame, rank 2).
    pub axis_covariance: Matrix3<f64>,
    pub pin_centre_definition: PinCentreDefinition,
    /// The tooth that defines the bucket frame's x.
    pub gauge_tooth: Tooth,
    /// Offsets `s_j` of the pin ends along the axis from the pin centre, if shot.
    pub pin_end_offsets: Option<[f64; 2]>,
    /// Bucket-frame teeth points, by [`Tooth::index`].
    pub teeth: [Option<ToothEstimate>; 3],
    /// θ_i per position (`None` where no tooth was shot).
    pub bucket_angles: Vec<Option<BucketAngle>>,
    /// Every shot, accepted and rejected.
    pub shots: Vec<ShotResidual>,
    pub rejected: Vec<ShotId>,
    /// RMS of the accepted shots' 3-D residuals, millimetres.
    pub rms_mm: f64,
    pub chi_square: ChiSquareTest,
    pub angle_map: Option<AngleMapFit>,
    pub linkage_fit: Option<LinkageFit>,
    /// Levenberg–Marquardt iterations of the final fit.
    pub iterations: usize,
    model: Model,
}

impl StickCalibration {
    /// The pin centre in the marker frame.
    pub fn pin_centre(&self) -> Point3<f64> {
        Point3::from(self.model.state.centre)
    }

    /// The pin axis in the marker frame.
    pub fn axis(&self) -> Unit<Vector3<f64>> {
        Unit::new_normalize(self.model.state.axis())
    }

    /// A tooth in the marker frame at bucket angle `theta`, with its covariance from the
    /// calibration (θ taken as exact).
    pub fn tooth_in_marker(&self, tooth: Tooth, theta: f64) -> Option<(Point3<f64>, Matrix3<f64>)> {
        self.model.tooth_in_marker(tooth, theta, None)
    }

    /// A tooth in the marker frame at calibration position `position`, with the covariance
    /// including that of θ_position.
    pub fn tooth_at_position(
        &self,
        tooth: Tooth,
        position: usize,
    ) -> Option<(Point3<f64>, Matrix3<f64>)> {
        let col = (*self.model.layout.thetas.get(position)?)?;
        let theta = self.model.state.thetas[position];
        self.model.tooth_in_marker(tooth, theta, Some(col))
    }
}

// ---------------------------------------------------------------------------------------------
// Small SO(3) helpers (copied in spirit from the network crate's se3, which this crate must not
// depend on)
// ---------------------------------------------------------------------------------------------

/// `[w]×`: the skew-symmetric matrix with `[w]× p = w × p`.
fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    UnitQuaternion::from_scaled_axis(*w)
        .to_rotation_matrix()
        .into_inner()
}

/// Left Jacobian of SO(3): `exp(w + dw) ≈ exp(J_l(w) dw) · exp(w)`. Series below 1e-2 rad,
/// where the closed form's `(θ − sin θ)/θ³` loses digits.
fn left_jacobian_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let theta = theta2.sqrt();
    let k = hat(w);
    let (b, c) = if theta < 1e-2 {
        (
            0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0,
            1.0 / 6.0 - theta2 / 120.0 + theta2 * theta2 / 5040.0,
        )
    } else {
        let s = (0.5 * theta).sin() / theta;
        (2.0 * s * s, (theta - theta.sin()) / (theta2 * theta))
    };
    Matrix3::identity() + k * b + k * k * c
}

fn rot_z(theta: f64) -> Matrix3<f64> {
    let (s, c) = theta.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

fn wrap_pi(angle: f64) -> f64 {
    (angle + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

fn circular_mean(angles: impl Iterator<Item = f64>) -> f64 {
    let (s, c) = angles.fold((0.0, 0.0), |(s, c), a| (s + a.sin(), c + a.cos()));
    s.atan2(c)
}

/// The pin frame's rotation for `axis` under the reference convention (module doc).
fn conventional_rotation(axis: &Vector3<f64>, reference: &Vector3<f64>) -> Matrix3<f64> {
    let a = axis.normalize();
    let x = (reference - a * reference.dot(&a)).normalize();
    let y = a.cross(&x);
    Matrix3::from_columns(&[x, y, a])
}

/// Maps the axis parameters (w1, w2) to the pin frame's right perturbation `R·exp([M w]×)`.
///
/// Tilting the axis by w1 about the pin frame's x also turns the conventional x about the axis,
/// by `(r·a)/|r − (r·a)a| · w1` to first order; including that turn keeps each step (and so the
/// covariance) in the reference gauge, with the remaining O(w²) turn absorbed into θ by
/// [`retract`].
fn axis_chart(axis: &Vector3<f64>, reference: &Vector3<f64>) -> Matrix3x2<f64> {
    let along = reference.dot(axis);
    let k = along / (reference - axis * along).norm();
    Matrix3x2::new(1.0, 0.0, 0.0, 1.0, k, 0.0)
}

// ---------------------------------------------------------------------------------------------
// Problem set-up
// ---------------------------------------------------------------------------------------------

#[derive(Debug, Clone, PartialEq)]
struct Shot {
    id: ShotId,
    measured: Vector3<f64>,
    sigma: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PinEndModel {
    None,
    /// Pin shots fix the centre: both offsets free.
    Free,
    /// The centre is the midpoint: `s_0 = −s_1`, one parameter (stored in `pin_end[1]`).
    Symmetric,
}

#[derive(Debug, Clone, PartialEq)]
struct ToothCols {
    start: usize,
    /// Which bucket-frame components (0 = x, 1 = y, 2 = z) are estimated.
    components: Vec<usize>,
}

/// Where each parameter lives in the state vector: centre, axis, pin ends, teeth, angles, then
/// 6 per position for the marker-pose errors.
#[derive(Debug, Clone, PartialEq)]
struct Layout {
    pin_end: PinEndModel,
    pin_end_col: usize,
    centre_definition: PinCentreDefinition,
    gauge: Tooth,
    teeth: [Option<ToothCols>; 3],
    thetas: Vec<Option<usize>>,
    n_core: usize,
    n_positions: usize,
}

const CENTRE_COL: usize = 0;
const AXIS_COL: usize = 3;

impl Layout {
    fn delta_col(&self, position: usize) -> usize {
        self.n_core + 6 * position
    }

    fn n(&self) -> usize {
        self.n_core + 6 * self.n_positions
    }

    fn pin_end_cols(&self) -> usize {
        match self.pin_end {
            PinEndModel::None => 0,
            PinEndModel::Symmetric => 1,
            PinEndModel::Free => 2,
        }
    }

    fn parameter_of(&self, col: usize) -> Parameter {
        if col >= self.n_core {
            return Parameter::MarkerPose {
                position: (col - self.n_core) / 6,
            };
        }
        if col < AXIS_COL {
            return Parameter::PinCentre;
        }
        if col < self.pin_end_col {
            return Parameter::PinAxis;
        }
        if col < self.pin_end_col + self.pin_end_cols() {
            return Parameter::PinEndOffset;
        }
        for (tooth, cols) in Tooth::ALL.iter().zip(&self.teeth) {
            if let Some(c) = cols
                && (c.start..c.start + c.components.len()).contains(&col)
            {
                return Parameter::ToothPoint(*tooth);
            }
        }
        let position = self
            .thetas
            .iter()
            .position(|c| *c == Some(col))
            .unwrap_or(0);
        Parameter::BucketAngle { position }
    }

    fn build(n_positions: usize, shots: &[Shot]) -> Result<Self> {
        let has_pin = shots.iter().any(|s| s.id.target == SurveyTarget::Pin);
        let has_ends = shots
            .iter()
            .any(|s| matches!(s.id.target, SurveyTarget::PinEnd(_)));
        let mut tooth_count = [0usize; 3];
        let mut with_teeth = vec![false; n_positions];
        for s in shots {
            if let SurveyTarget::Tooth(t) = s.id.target {
                tooth_count[t.index()] += 1;
                with_teeth[s.id.position] = true;
            }
        }
        let got = with_teeth.iter().filter(|&&b| b).count();
        if got < 3 {
            return Err(StickCalibrationError::TooFewTeethPositions { got });
        }
        let most = tooth_count.iter().copied().max().unwrap_or(0);
        if !has_ends && most < 3 {
            return Err(StickCalibrationError::AxisUndetermined { most });
        }
        let gauge = [Tooth::Centre, Tooth::Left, Tooth::Right]
            .into_iter()
            .find(|t| tooth_count[t.index()] > 0)
            .unwrap_or(Tooth::Centre);
        let centre_definition = if has_pin {
            PinCentreDefinition::PinShot
        } else if has_ends {
            PinCentreDefinition::PinEndsMidpoint
        } else {
            PinCentreDefinition::ToothPlane(gauge)
        };
        let pin_end = match (has_ends, has_pin) {
            (false, _) => PinEndModel::None,
            (true, true) => PinEndModel::Free,
            (true, false) => PinEndModel::Symmetric,
        };
        let mut layout = Layout {
            pin_end,
            pin_end_col: AXIS_COL + 2,
            centre_definition,
            gauge,
            teeth: [None, None, None],
            thetas: vec![None; n_positions],
            n_core: 0,
            n_positions,
        };
        let mut col = layout.pin_end_col + layout.pin_end_cols();
        for tooth in Tooth::ALL {
            if tooth_count[tooth.index()] == 0 {
                continue;
            }
            let components = match (tooth == gauge, centre_definition) {
                (false, _) => vec![0, 1, 2],
                (true, PinCentreDefinition::ToothPlane(_)) => vec![0],
                (true, _) => vec![0, 2],
            };
            let n = components.len();
            layout.teeth[tooth.index()] = Some(ToothCols {
                start: col,
                components,
            });
            col += n;
        }
        for (slot, has) in layout.thetas.iter_mut().zip(&with_teeth) {
            if *has {
                *slot = Some(col);
                col += 1;
            }
        }
        layout.n_core = col;
        Ok(layout)
    }
}

/// The estimate: core parameters plus the marker-pose errors.
#[derive(Debug, Clone, PartialEq)]
struct State {
    centre: Vector3<f64>,
    /// `R_marker_pin`, always on the reference convention (columns x, y, axis).
    rotation: Matrix3<f64>,
    /// Per position; meaningless where the layout has no angle.
    thetas: Vec<f64>,
    /// Bucket frame, per [`Tooth::index`].
    teeth: [Vector3<f64>; 3],
    pin_end: [f64; 2],
    /// (ω, v) per position.
    deltas: Vec<Vector6<f64>>,
}

impl State {
    fn axis(&self) -> Vector3<f64> {
        self.rotation.column(2).into_owned()
    }

    fn pin_end_offset(&self, model: PinEndModel, end: usize) -> f64 {
        match (model, end) {
            (PinEndModel::Symmetric, 0) => -self.pin_end[1],
            _ => self.pin_end[end],
        }
    }
}

/// Inputs fixed during a fit.
#[derive(Debug, Clone, PartialEq)]
struct Problem {
    poses: Vec<Isometry3<f64>>,
    /// `L⁻¹` with `P = L Lᵀ`, per position: whitens the pose prior.
    whiteners: Vec<Matrix6<f64>>,
    shots: Vec<Shot>,
    reference: Vector3<f64>,
    layout: Layout,
}

/// A target's marker-frame point and its derivatives by the core parameters (column, ∂y/∂x).
type MarkerPoint = (Vector3<f64>, Vec<(usize, Vector3<f64>)>);

fn centre_derivatives() -> Vec<(usize, Vector3<f64>)> {
    (0..3)
        .map(|i| (CENTRE_COL + i, Vector3::ith(i, 1.0)))
        .collect()
}

/// A tooth at bucket angle `theta`; the angle's derivative goes to `theta_col` if given.
fn tooth_point(
    layout: &Layout,
    state: &State,
    reference: &Vector3<f64>,
    tooth: Tooth,
    theta: f64,
    theta_col: Option<usize>,
) -> MarkerPoint {
    let r = &state.rotation;
    let rz = rot_z(theta);
    let q = rz * state.teeth[tooth.index()];
    let y = state.centre + r * q;
    let mut d = centre_derivatives();
    // R·exp([u]×)·q ≈ R(q + u × q): ∂/∂u = −R[q]×.
    let dw = -(r * hat(&q)) * axis_chart(&state.axis(), reference);
    d.push((AXIS_COL, dw.column(0).into_owned()));
    d.push((AXIS_COL + 1, dw.column(1).into_owned()));
    if let Some(col) = theta_col {
        d.push((col, r * Vector3::z().cross(&q)));
    }
    if let Some(cols) = &layout.teeth[tooth.index()] {
        for (i, &comp) in cols.components.iter().enumerate() {
            d.push((cols.start + i, r * rz.column(comp)));
        }
    }
    (y, d)
}

fn pin_end_point(
    layout: &Layout,
    state: &State,
    reference: &Vector3<f64>,
    end: usize,
) -> MarkerPoint {
    let a = state.axis();
    let s = state.pin_end_offset(layout.pin_end, end);
    let mut d = centre_derivatives();
    let dw = -(state.rotation * hat(&Vector3::z())) * axis_chart(&a, reference) * s;
    d.push((AXIS_COL, dw.column(0).into_owned()));
    d.push((AXIS_COL + 1, dw.column(1).into_owned()));
    match layout.pin_end {
        PinEndModel::Free => d.push((layout.pin_end_col + end, a)),
        PinEndModel::Symmetric => d.push((layout.pin_end_col, if end == 0 { -a } else { a })),
        PinEndModel::None => {}
    }
    (state.centre + a * s, d)
}

fn marker_point(problem: &Problem, state: &State, id: ShotId) -> MarkerPoint {
    let layout = &problem.layout;
    match id.target {
        SurveyTarget::Pin => (state.centre, centre_derivatives()),
        SurveyTarget::PinEnd(end) => pin_end_point(layout, state, &problem.reference, end),
        SurveyTarget::Tooth(tooth) => tooth_point(
            layout,
            state,
            &problem.reference,
            tooth,
            state.thetas[id.position],
            layout.thetas[id.position],
        ),
    }
}

/// A shot's whitened residual (predicted − measured)/σ and its 3 × n Jacobian.
fn shot_rows(problem: &Problem, state: &State, shot: &Shot) -> (Vector3<f64>, DMatrix<f64>) {
    let i = shot.id.position;
    let (y, dy) = marker_point(problem, state, shot.id);
    let delta = &state.deltas[i];
    let w: Vector3<f64> = delta.fixed_rows::<3>(0).into_owned();
    let v: Vector3<f64> = delta.fixed_rows::<3>(3).into_owned();
    let rot = exp_so3(&w);
    let z = rot * problem.poses[i].transform_point(&Point3::from(y)).coords;
    let e = (z + v - shot.measured) / shot.sigma;
    let g = rot * problem.poses[i].rotation.to_rotation_matrix().into_inner() / shot.sigma;
    let mut j = DMatrix::zeros(3, problem.layout.n());
    for (col, d) in dy {
        j.fixed_view_mut::<3, 1>(0, col).copy_from(&(g * d));
    }
    let dc = problem.layout.delta_col(i);
    // d(exp(w)·x)/dw = −[exp(w)·x]× J_l(w).
    j.fixed_view_mut::<3, 3>(0, dc)
        .copy_from(&(-hat(&z) * left_jacobian_so3(&w) / shot.sigma));
    j.fixed_view_mut::<3, 3>(0, dc + 3)
        .copy_from(&(Matrix3::identity() / shot.sigma));
    (e, j)
}

/// Whitened residuals and Jacobian: shots first, then the marker-pose priors.
fn linearize(problem: &Problem, state: &State) -> (DVector<f64>, DMatrix<f64>) {
    let n_shots = problem.shots.len();
    let rows = 3 * n_shots + 6 * problem.layout.n_positions;
    let mut e = DVector::zeros(rows);
    let mut jac = DMatrix::zeros(rows, problem.layout.n());
    for (s, shot) in problem.shots.iter().enumerate() {
        let (es, js) = shot_rows(problem, state, shot);
        e.fixed_rows_mut::<3>(3 * s).copy_from(&es);
        jac.rows_mut(3 * s, 3).copy_from(&js);
    }
    for (i, (w, delta)) in problem.whiteners.iter().zip(&state.deltas).enumerate() {
        let row = 3 * n_shots + 6 * i;
        e.fixed_rows_mut::<6>(row).copy_from(&(w * delta));
        jac.fixed_view_mut::<6, 6>(row, problem.layout.delta_col(i))
            .copy_from(w);
    }
    (e, jac)
}

/// Applies a step, then puts the pin frame back on the reference convention: the leftover turn
/// φ about the new axis moves into every θ (R·Rz(φ)·Rz(θ) = R·Rz(φ + θ)), so the model's
/// predictions are unchanged by it.
fn retract(problem: &Problem, state: &State, dx: &DVector<f64>) -> State {
    let layout = &problem.layout;
    let mut s = state.clone();
    s.centre += dx.fixed_rows::<3>(CENTRE_COL);
    let u = axis_chart(&state.axis(), &problem.reference)
        * Vector2::new(dx[AXIS_COL], dx[AXIS_COL + 1]);
    let turned = state.rotation * exp_so3(&u);
    let conventional = conventional_rotation(&turned.column(2).into_owned(), &problem.reference);
    let x = turned.column(0);
    let phi = conventional
        .column(1)
        .dot(&x)
        .atan2(conventional.column(0).dot(&x));
    s.rotation = conventional;
    match layout.pin_end {
        PinEndModel::Free => {
            s.pin_end[0] += dx[layout.pin_end_col];
            s.pin_end[1] += dx[layout.pin_end_col + 1];
        }
        PinEndModel::Symmetric => s.pin_end[1] += dx[layout.pin_end_col],
        PinEndModel::None => {}
    }
    for (tooth, cols) in s.teeth.iter_mut().zip(&layout.teeth) {
        if let Some(cols) = cols {
            for (i, &comp) in cols.components.iter().enumerate() {
                tooth[comp] += dx[cols.start + i];
            }
        }
    }
    for (theta, col) in s.thetas.iter_mut().zip(&layout.thetas) {
        *theta += phi + col.map_or(0.0, |c| dx[c]);
    }
    for (i, delta) in s.deltas.iter_mut().enumerate() {
        *delta += dx.fixed_rows::<6>(layout.delta_col(i));
    }
    s
}

// ---------------------------------------------------------------------------------------------
// Validation
// ---------------------------------------------------------------------------------------------

fn validate_settings(settings: &StickSettings) -> Result<Vector3<f64>> {
    let invalid = |field, reason| Err(StickCalibrationError::InvalidSettings { field, reason });
    let r = settings.reference_direction;
    if !(r.iter().all(|x| x.is_finite()) && r.norm() > 1e-9) {
        return invalid("reference_direction", "must be finite and non-zero");
    }
    if !(1..=5).contains(&settings.potentiometer_degree) {
        return invalid("potentiometer_degree", "must be 1..=5");
    }
    if !(settings.potentiometer_sigma >= 0.0 && settings.potentiometer_sigma.is_finite()) {
        return invalid("potentiometer_sigma", "must be finite and non-negative");
    }
    if !(settings.stroke_per_reading.is_finite()
        && settings.stroke_per_reading != 0.0
        && settings.stroke_at_zero_reading.is_finite())
    {
        return invalid(
            "stroke_per_reading",
            "scale and offset must be finite, scale non-zero",
        );
    }
    // NaN must fail too.
    if settings.rejection_threshold.is_nan() || settings.rejection_threshold <= 0.0 {
        return invalid("rejection_threshold", "must be positive");
    }
    if !(settings.chi2_significance > 0.0 && settings.chi2_significance < 1.0) {
        return invalid("chi2_significance", "must be in (0, 1)");
    }
    if settings.max_iterations == 0 {
        return invalid("max_iterations", "must be at least 1");
    }
    Ok(r.normalize())
}

fn finite_point(p: &Point3<f64>) -> bool {
    p.iter().all(|x| x.is_finite())
}

fn check_shot(position: usize, target: SurveyTarget, point: &SurveyedPoint) -> Result<()> {
    if !finite_point(&point.position) {
        let field = match target {
            SurveyTarget::Pin => "pin",
            SurveyTarget::PinEnd(_) => "pin_ends",
            SurveyTarget::Tooth(_) => "teeth",
        };
        return Err(StickCalibrationError::NonFinite { position, field });
    }
    if !(point.sigma_m > 0.0 && point.sigma_m.is_finite()) {
        return Err(StickCalibrationError::InvalidSigma {
            shot: ShotId { position, target },
            sigma: point.sigma_m,
        });
    }
    Ok(())
}

/// The whitener `L⁻¹` of a marker covariance, or why there is none.
fn whitener(position: usize, p: &Matrix6<f64>) -> Result<Matrix6<f64>> {
    if !p.iter().all(|x| x.is_finite()) {
        return Err(StickCalibrationError::NonFinite {
            position,
            field: "marker_covariance",
        });
    }
    let bad = StickCalibrationError::MarkerCovariance { position };
    if (p - p.transpose()).amax() > 1e-9 * p.amax() {
        return Err(bad);
    }
    let chol = p.cholesky().ok_or(bad.clone())?;
    chol.l().try_inverse().ok_or(bad)
}

fn shots_of(pos: &StickPosition) -> Vec<(SurveyTarget, SurveyedPoint)> {
    let mut out = Vec::new();
    if let Some(p) = pos.pin {
        out.push((SurveyTarget::Pin, p));
    }
    if let Some(ends) = pos.pin_ends {
        out.push((SurveyTarget::PinEnd(0), ends[0]));
        out.push((SurveyTarget::PinEnd(1), ends[1]));
    }
    for (tooth, shot) in Tooth::ALL.iter().zip(&pos.teeth) {
        if let Some(p) = shot {
            out.push((SurveyTarget::Tooth(*tooth), *p));
        }
    }
    out
}

/// Checks every input and collects the shots.
fn collect_shots(positions: &[StickPosition]) -> Result<(Vec<Shot>, Vec<Matrix6<f64>>)> {
    let mut shots = Vec::new();
    let mut whiteners = Vec::with_capacity(positions.len());
    for (i, pos) in positions.iter().enumerate() {
        let t = &pos.t_world_marker;
        if !(t.translation.vector.iter().all(|x| x.is_finite())
            && t.rotation.coords.iter().all(|x| x.is_finite()))
        {
            return Err(StickCalibrationError::NonFinite {
                position: i,
                field: "t_world_marker",
            });
        }
        if pos.potentiometer.is_some_and(|r| !r.is_finite()) {
            return Err(StickCalibrationError::NonFinite {
                position: i,
                field: "potentiometer",
            });
        }
        whiteners.push(whitener(i, &pos.marker_covariance)?);
        for (target, point) in shots_of(pos) {
            check_shot(i, target, &point)?;
            shots.push(Shot {
                id: ShotId {
                    position: i,
                    target,
                },
                measured: point.position.coords,
                sigma: point.sigma_m,
            });
        }
    }
    Ok((shots, whiteners))
}

// ---------------------------------------------------------------------------------------------
// Initialisation
// ---------------------------------------------------------------------------------------------

/// Shots transformed into the marker frame with the measured poses, per position.
struct MarkerShots {
    pins: Vec<Vector3<f64>>,
    /// Positions with both ends: (end 0, end 1).
    end_pairs: Vec<(Vector3<f64>, Vector3<f64>)>,
    ends: Vec<(usize, Vector3<f64>)>,
    teeth: Vec<[Option<Vector3<f64>>; 3]>,
}

impl MarkerShots {
    fn new(problem: &Problem) -> Self {
        let n = problem.layout.n_positions;
        let mut out = MarkerShots {
            pins: Vec::new(),
            end_pairs: Vec::new(),
            ends: Vec::new(),
            teeth: vec![[None; 3]; n],
        };
        let mut pairs = vec![[None; 2]; n];
        for shot in &problem.shots {
            let i = shot.id.position;
            let m = problem.poses[i]
                .inverse_transform_point(&Point3::from(shot.measured))
                .coords;
            match shot.id.target {
                SurveyTarget::Pin => out.pins.push(m),
                SurveyTarget::PinEnd(j) => {
                    out.ends.push((j, m));
                    pairs[i][j] = Some(m);
                }
                SurveyTarget::Tooth(t) => out.teeth[i][t.index()] = Some(m),
            }
        }
        out.end_pairs = pairs
            .into_iter()
            .filter_map(|[a, b]| Some((a?, b?)))
            // Ends shot at (nearly) one point give no direction.
            .filter(|(a, b)| (b - a).norm() > 1e-3)
            .collect();
        out
    }
}

fn mean(points: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    (!points.is_empty()).then(|| points.iter().sum::<Vector3<f64>>() / points.len() as f64)
}

/// Plane normal and circle centre of ≥ 3 points (plane by the scatter's smallest eigenvector,
/// circle by Kåsa's algebraic fit in that plane).
fn fit_circle(points: &[Vector3<f64>]) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let m = mean(points)?;
    let scatter: Matrix3<f64> = points.iter().map(|p| (p - m) * (p - m).transpose()).sum();
    let eigen = SymmetricEigen::new(scatter);
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    let normal = eigen.eigenvectors.column(order[0]).into_owned();
    let u = eigen.eigenvectors.column(order[2]).into_owned();
    let v = normal.cross(&u);
    // x² + y² + A x + B y + C = 0 in the plane's coordinates.
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for p in points {
        let (x, y) = ((p - m).dot(&u), (p - m).dot(&v));
        let row = Vector3::new(x, y, 1.0);
        ata += row * row.transpose();
        atb -= row * (x * x + y * y);
    }
    let sol = ata.lu().solve(&atb)?;
    let centre = m + u * (-0.5 * sol.x) + v * (-0.5 * sol.y);
    centre
        .iter()
        .all(|x| x.is_finite())
        .then_some((normal, centre))
}

/// Axis and centre from the pin ends, the pin shots, or the best tooth's circle.
fn initial_pin(layout: &Layout, ms: &MarkerShots) -> Result<(Vector3<f64>, Vector3<f64>)> {
    let degenerate = StickCalibrationError::Degenerate {
        parameter: Parameter::PinAxis,
        rcond: 0.0,
    };
    let best_tooth = Tooth::ALL
        .into_iter()
        .map(|t| {
            ms.teeth
                .iter()
                .filter_map(|p| p[t.index()])
                .collect::<Vec<_>>()
        })
        .max_by_key(|v| v.len())
        .unwrap_or_default();
    let circle = if best_tooth.len() >= 3 {
        fit_circle(&best_tooth)
    } else {
        None
    };
    let axis = if ms.end_pairs.is_empty() {
        circle.ok_or(degenerate.clone())?.0
    } else {
        ms.end_pairs
            .iter()
            .map(|(a, b)| (b - a).normalize())
            .sum::<Vector3<f64>>()
            .normalize()
    };
    let midpoints: Vec<_> = ms.end_pairs.iter().map(|(a, b)| 0.5 * (a + b)).collect();
    let centre = match layout.centre_definition {
        PinCentreDefinition::PinShot => mean(&ms.pins),
        PinCentreDefinition::PinEndsMidpoint => mean(&midpoints),
        PinCentreDefinition::ToothPlane(_) => None,
    }
    .or(circle.map(|c| c.1))
    .ok_or(degenerate)?;
    Ok((axis.normalize(), centre))
}

/// θ_i from the teeth's azimuths in the pin frame, chained from the gauge tooth through
/// positions where teeth were shot together; then the teeth's bucket-frame points.
fn initial_angles(layout: &Layout, state: &mut State, ms: &MarkerShots) -> Result<()> {
    let local = |m: &Vector3<f64>| state.rotation.transpose() * (m - state.centre);
    let azimuth = |m: &Vector3<f64>| {
        let l = local(m);
        l.y.atan2(l.x)
    };
    let n = layout.n_positions;
    let mut theta: Vec<Option<f64>> = vec![None; n];
    let mut offset: [Option<f64>; 3] = [None; 3];
    offset[layout.gauge.index()] = Some(0.0);
    // Each pass links at least one more tooth or stops making progress; three teeth need at
    // most three passes after the first.
    for _ in 0..4 {
        for (th, teeth) in theta.iter_mut().zip(&ms.teeth) {
            if th.is_none() {
                *th = (0..3).find_map(|k| Some(azimuth(&teeth[k]?) - offset[k]?));
            }
        }
        for (k, off) in offset.iter_mut().enumerate() {
            if off.is_none() {
                let diffs: Vec<f64> = theta
                    .iter()
                    .zip(&ms.teeth)
                    .filter_map(|(th, teeth)| Some(azimuth(&teeth[k]?) - (*th)?))
                    .collect();
                if !diffs.is_empty() {
                    *off = Some(circular_mean(diffs.into_iter()));
                }
            }
        }
    }
    for (i, col) in layout.thetas.iter().enumerate() {
        if col.is_some() {
            state.thetas[i] =
                theta[i].ok_or(StickCalibrationError::BucketAngleUndetermined { position: i })?;
        }
    }
    for k in 0..3 {
        let points: Vec<Vector3<f64>> = ms
            .teeth
            .iter()
            .zip(&state.thetas)
            .filter_map(|(teeth, th)| Some(rot_z(-th) * local(&teeth[k]?)))
            .collect();
        if let Some(m) = mean(&points) {
            state.teeth[k] = m;
        }
    }
    apply_tooth_gauge(layout, state);
    Ok(())
}

/// Zeroes the gauge tooth's fixed components, moving the centre along the axis if its z is
/// fixed too (the tooth-plane definition).
fn apply_tooth_gauge(layout: &Layout, state: &mut State) {
    let g = layout.gauge.index();
    state.teeth[g].y = 0.0;
    if matches!(layout.centre_definition, PinCentreDefinition::ToothPlane(_)) {
        let shift = state.teeth[g].z;
        state.centre += state.axis() * shift;
        for t in &mut state.teeth {
            t.z -= shift;
        }
    }
}

fn initial_pin_ends(layout: &Layout, state: &mut State, ms: &MarkerShots) {
    let a = state.axis();
    let along = |m: &Vector3<f64>| a.dot(&(m - state.centre));
    match layout.pin_end {
        PinEndModel::Free => {
            for (end, slot) in state.pin_end.iter_mut().enumerate() {
                let s: Vec<f64> = ms
                    .ends
                    .iter()
                    .filter(|(j, _)| *j == end)
                    .map(|(_, m)| along(m))
                    .collect();
                *slot = s.iter().sum::<f64>() / s.len().max(1) as f64;
            }
        }
        PinEndModel::Symmetric => {
            let h: f64 = ms
                .ends
                .iter()
                .map(|(j, m)| if *j == 0 { -along(m) } else { along(m) })
                .sum();
            state.pin_end[1] = h / ms.ends.len().max(1) as f64;
        }
        PinEndModel::None => {}
    }
}

/// Flips the axis if it breaks the orientation convention (module doc). Predictions are
/// unchanged: R·D·Rz(−θ)·D·t = R·Rz(θ)·t with D = diag(1, −1, −1).
fn orient(layout: &Layout, state: &mut State) {
    let estimated = |t: Tooth| layout.teeth[t.index()].is_some();
    let flip = if estimated(Tooth::Left) && estimated(Tooth::Right) {
        state.teeth[Tooth::Right.index()].z < state.teeth[Tooth::Left.index()].z
    } else {
        state.axis().z < 0.0
    };
    if !flip {
        return;
    }
    let d = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    state.rotation *= d;
    for th in &mut state.thetas {
        *th = -*th;
    }
    for t in &mut state.teeth {
        *t = d * *t;
    }
    for s in &mut state.pin_end {
        *s = -*s;
    }
}

fn check_reference(axis: &Vector3<f64>, reference: &Vector3<f64>) -> Result<()> {
    let angle_deg = axis.dot(reference).abs().min(1.0).acos().to_degrees();
    if angle_deg < 10.0 {
        return Err(StickCalibrationError::ReferenceAlongAxis { angle_deg });
    }
    Ok(())
}

/// Range of the estimated angles, degrees, around their circular mean.
fn angle_range_deg(layout: &Layout, state: &State) -> f64 {
    let thetas: Vec<f64> = layout
        .thetas
        .iter()
        .zip(&state.thetas)
        .filter_map(|(c, t)| c.map(|_| *t))
        .collect();
    let m = circular_mean(thetas.iter().copied());
    let (lo, hi) = thetas
        .iter()
        .map(|t| wrap_pi(t - m))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), t| {
            (lo.min(t), hi.max(t))
        });
    (hi - lo).to_degrees()
}

fn initial_state(problem: &Problem) -> Result<State> {
    let layout = &problem.layout;
    let ms = MarkerShots::new(problem);
    let (axis, centre) = initial_pin(layout, &ms)?;
    check_reference(&axis, &problem.reference)?;
    let mut state = State {
        centre,
        rotation: conventional_rotation(&axis, &problem.reference),
        thetas: vec![0.0; layout.n_positions],
        teeth: [Vector3::zeros(); 3],
        pin_end: [0.0; 2],
        deltas: vec![Vector6::zeros(); layout.n_positions],
    };
    initial_angles(layout, &mut state, &ms)?;
    initial_pin_ends(layout, &mut state, &ms);
    if layout.pin_end == PinEndModel::None {
        let range_deg = angle_range_deg(layout, &state);
        if range_deg < 10.0 {
            return Err(StickCalibrationError::AnglesNotSpread { range_deg });
        }
    }
    orient(layout, &mut state);
    Ok(state)
}

// ---------------------------------------------------------------------------------------------
// Solving
// ---------------------------------------------------------------------------------------------

/// Refuses a singular normal matrix, naming the parameter with the largest share of its weakest
/// direction (after Jacobi scaling, so units do not matter).
fn check_rank(layout: &Layout, h: &DMatrix<f64>) -> Result<()> {
    let n = h.nrows();
    // Jacobi scaling would blow a parameter the shots do not touch (a column of rounding
    // noise) up to unit size, so such columns are caught first, relative to the largest.
    let largest = h.diagonal().max();
    let mut scale = DVector::zeros(n);
    for j in 0..n {
        let d = h[(j, j)];
        // NaN counts as undetermined too.
        if d.is_nan() || d <= 1e-14 * largest {
            return Err(StickCalibrationError::Degenerate {
                parameter: layout.parameter_of(j),
                rcond: 0.0,
            });
        }
        scale[j] = 1.0 / d.sqrt();
    }
    let scaled = DMatrix::from_fn(n, n, |i, j| h[(i, j)] * scale[i] * scale[j]);
    let eigen = SymmetricEigen::new(scaled);
    let (imin, min) = eigen.eigenvalues.argmin();
    let rcond = min / eigen.eigenvalues.max();
    if rcond > 1e-12 {
        return Ok(());
    }
    let (col, _) = eigen.eigenvectors.column(imin).abs().argmax();
    Err(StickCalibrationError::Degenerate {
        parameter: layout.parameter_of(col),
        rcond: rcond.max(0.0),
    })
}

/// Largest step component in units of its parameter's σ.
fn scaled_step(h: &DMatrix<f64>, dx: &DVector<f64>) -> f64 {
    dx.iter()
        .enumerate()
        .map(|(j, d)| d.abs() * h[(j, j)].sqrt())
        .fold(0.0, f64::max)
}

/// Levenberg–Marquardt from `state`; returns the solution and the iterations used.
fn solve(problem: &Problem, mut state: State, max_iterations: usize) -> Result<(State, usize)> {
    let (mut e, mut jac) = linearize(problem, &state);
    let mut cost = e.norm_squared();
    let mut lambda = 1e-4;
    for iteration in 1..=max_iterations {
        let h = jac.tr_mul(&jac);
        let g = jac.tr_mul(&e);
        let mut damped = h.clone();
        for j in 0..h.nrows() {
            damped[(j, j)] += lambda * h[(j, j)];
        }
        let Some(chol) = damped.cholesky() else {
            lambda *= 10.0;
            continue;
        };
        let dx = -chol.solve(&g);
        if scaled_step(&h, &dx) < 1e-10 && lambda <= 1.0 {
            return Ok((state, iteration));
        }
        let candidate = retract(problem, &state, &dx);
        let (e2, j2) = linearize(problem, &candidate);
        let cost2 = e2.norm_squared();
        // At the optimum the cost stops changing beyond rounding while the step, already far
        // below the parameters' σ, can no longer shrink: stop there too.
        let step = scaled_step(&h, &dx);
        let stalled = step < 1e-5 && (cost - cost2).abs() <= 1e-10 * cost;
        if cost2 <= cost {
            (state, e, jac, cost) = (candidate, e2, j2, cost2);
            lambda = (lambda * 0.1).max(1e-12);
        } else {
            lambda *= 10.0;
        }
        if stalled {
            return Ok((state, iteration));
        }
    }
    Err(StickCalibrationError::NotConverged {
        iterations: max_iterations,
    })
}

/// Puts every θ within π of their circular mean (a multiple of 2π changes nothing).
fn unwrap_angles(layout: &Layout, state: &mut State) {
    let m = circular_mean(
        layout
            .thetas
            .iter()
            .zip(&state.thetas)
            .filter_map(|(c, t)| c.map(|_| *t)),
    );
    for t in &mut state.thetas {
        *t = m + wrap_pi(*t - m);
    }
}

/// A converged fit with everything needed to report it.
struct Fit {
    problem: Problem,
    state: State,
    residuals: DVector<f64>,
    /// Inverse normal matrix over all parameters.
    covariance: DMatrix<f64>,
    iterations: usize,
}

fn fit_once(
    positions: &[StickPosition],
    shots: Vec<Shot>,
    whiteners: &[Matrix6<f64>],
    reference: Vector3<f64>,
    max_iterations: usize,
) -> Result<Fit> {
    let layout = Layout::build(positions.len(), &shots)?;
    let problem = Problem {
        poses: positions.iter().map(|p| p.t_world_marker).collect(),
        whiteners: whiteners.to_vec(),
        shots,
        reference,
        layout,
    };
    let initial = initial_state(&problem)?;
    let (_, j0) = linearize(&problem, &initial);
    check_rank(&problem.layout, &j0.tr_mul(&j0))?;
    let (mut state, iterations) = solve(&problem, initial, max_iterations)?;
    check_reference(&state.axis(), &problem.reference)?;
    orient(&problem.layout, &mut state);
    unwrap_angles(&problem.layout, &mut state);
    let (residuals, jacobian) = linearize(&problem, &state);
    let h = jacobian.tr_mul(&jacobian);
    check_rank(&problem.layout, &h)?;
    let covariance = h
        .cholesky()
        .ok_or(StickCalibrationError::Degenerate {
            parameter: Parameter::PinAxis,
            rcond: 0.0,
        })?
        .inverse();
    Ok(Fit {
        problem,
        state,
        residuals,
        covariance,
        iterations,
    })
}

// ---------------------------------------------------------------------------------------------
// Residuals, χ²
// ---------------------------------------------------------------------------------------------

/// `sqrt(eᵀ C⁺ e)` with small eigenvalues of C (directions a shot cannot be checked in) dropped.
fn mahalanobis(e: &Vector3<f64>, c: &Matrix3<f64>) -> f64 {
    let eigen = SymmetricEigen::new(*c);
    let max = eigen.eigenvalues.max().max(1e-300);
    eigen
        .eigenvalues
        .iter()
        .zip(eigen.eigenvectors.column_iter())
        .filter(|(l, _)| **l > 1e-9 * max.max(1.0))
        .map(|(l, v)| v.dot(e).powi(2) / l)
        .sum::<f64>()
        .sqrt()
}

/// A shot's residual against the fit; `in_fit` says whether it took part (its residual then
/// has covariance `I − J H⁻¹ Jᵀ`, else `I + J H⁻¹ Jᵀ`, whitened).
fn shot_residual(fit: &Fit, shot: &Shot, in_fit: bool) -> ShotResidual {
    let (e, j) = shot_rows(&fit.problem, &fit.state, shot);
    let jhj = &j * &fit.covariance * j.transpose();
    let jhj = Matrix3::from_fn(|r, c| jhj[(r, c)]);
    let c = if in_fit {
        Matrix3::identity() - jhj
    } else {
        Matrix3::identity() + jhj
    };
    ShotResidual {
        id: shot.id,
        residual_m: -e * shot.sigma,
        normalised: mahalanobis(&e, &c),
        rejected: !in_fit,
    }
}

/// Natural log of Γ(x), x > 0 (Lanczos, g = 7, 9 terms; ~1e-15 relative).
fn ln_gamma(x: f64) -> f64 {
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    let x = x - 1.0;
    let t = x + 7.5;
    let series = C[1..]
        .iter()
        .enumerate()
        .fold(C[0], |acc, (i, c)| acc + c / (x + 1.0 + i as f64));
    0.5 * std::f64::consts::TAU.ln() + (x + 0.5) * t.ln() - t + series.ln()
}

/// Regularised upper incomplete gamma Q(a, x): series below a + 1, Lentz's continued fraction
/// above (Numerical Recipes §6.2).
fn gamma_q(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let prefactor = (-x + a * x.ln() - ln_gamma(a)).exp();
    if x < a + 1.0 {
        let (mut term, mut sum) = (1.0 / a, 1.0 / a);
        for n in 1..1000 {
            term *= x / (a + n as f64);
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        return (1.0 - sum * prefactor).max(0.0);
    }
    const TINY: f64 = 1e-300;
    let mut b = x + 1.0 - a;
    let mut c = 1.0 / TINY;
    let mut d = 1.0 / b;
    let mut h = d;
    for i in 1..1000 {
        let an = -(i as f64) * (i as f64 - a);
        b += 2.0;
        d = an * d + b;
        d = if d.abs() < TINY { TINY } else { d };
        c = b + an / c;
        c = if c.abs() < TINY { TINY } else { c };
        d = 1.0 / d;
        let delta = d * c;
        h *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    prefactor * h
}

/// P(χ²_dof ≥ x).
fn chi_square_survival(x: f64, dof: usize) -> f64 {
    if dof == 0 {
        return 1.0;
    }
    gamma_q(0.5 * dof as f64, 0.5 * x)
}

fn chi_square_test(fit: &Fit, significance: f64) -> ChiSquareTest {
    let chi2 = fit.residuals.norm_squared();
    let dof = (3 * fit.problem.shots.len()).saturating_sub(fit.problem.layout.n_core);
    let p_value = chi_square_survival(chi2, dof);
    ChiSquareTest {
        chi2,
        dof,
        p_value,
        passed: p_value >= significance,
    }
}

// ---------------------------------------------------------------------------------------------
// Bucket-angle models
// ---------------------------------------------------------------------------------------------

/// (position, reading, θ column) for positions with both a reading and an angle.
fn angle_samples(positions: &[StickPosition], layout: &Layout) -> Vec<(usize, f64, usize)> {
    positions
        .iter()
        .zip(&layout.thetas)
        .enumerate()
        .filter_map(|(i, (p, col))| Some((i, p.potentiometer?, (*col)?)))
        .collect()
}

/// Powers 0..=degree of the reading normalised as the map does (its reading range to [−1, 1]).
fn normalised_powers(map: &PotentiometerMap, reading: f64) -> DVector<f64> {
    let (lo, hi) = map.reading_range();
    let half_span = if hi > lo { 0.5 * (hi - lo) } else { 1.0 };
    let t = (reading - 0.5 * (lo + hi)) / half_span;
    DVector::from_fn(map.degree() + 1, |p, _| t.powi(p as i32))
}

fn fit_angle_map(
    fit: &Fit,
    samples: &[(usize, f64, usize)],
    settings: &StickSettings,
) -> Result<Option<AngleMapFit>> {
    let degree = settings.potentiometer_degree;
    if samples.len() < degree + 2 {
        return Ok(None);
    }
    let pairs: Vec<(f64, f64)> = samples
        .iter()
        .map(|s| (s.1, fit.state.thetas[s.0]))
        .collect();
    let map = PotentiometerMap::fit(&pairs, degree)?;
    let cols: Vec<usize> = samples.iter().map(|s| s.2).collect();
    let mut cov_y = sub_covariance(&fit.covariance, &cols);
    for (k, s) in samples.iter().enumerate() {
        cov_y[(k, k)] += (map.angle_derivative(s.1) * settings.potentiometer_sigma).powi(2);
    }
    // The map is an unweighted least-squares fit, β = X⁺ y, so Cov β = X⁺ Cov_y X⁺ᵀ.
    let x = DMatrix::from_fn(samples.len(), degree + 1, |k, p| {
        normalised_powers(&map, samples[k].1)[p]
    });
    let pinv = x
        .pseudo_inverse(1e-12)
        .map_err(|_| CalibrationError::Degenerate {
            degree,
            rank: 0,
            needed: degree + 1,
        })?;
    let coefficient_covariance = &pinv * cov_y * pinv.transpose();
    let residuals: Vec<AngleResidual> = samples
        .iter()
        .zip(&pairs)
        .map(|(s, &(reading, theta))| AngleResidual {
            position: s.0,
            reading,
            theta,
            predicted: map.angle(reading),
        })
        .collect();
    let rms = rms(residuals.iter().map(AngleResidual::residual));
    Ok(Some(AngleMapFit {
        map,
        residuals,
        rms,
        coefficient_covariance,
    }))
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
}

fn fit_linkage(
    fit: &Fit,
    samples: &[(usize, f64, usize)],
    dims: &LinkageDimensions,
    settings: &StickSettings,
) -> Result<Option<LinkageFit>> {
    if samples.is_empty() {
        return Ok(None);
    }
    let mut link = Vec::with_capacity(samples.len());
    let mut slope = Vec::with_capacity(samples.len());
    for &(position, reading, _) in samples {
        let stroke = settings.stroke_per_reading * reading + settings.stroke_at_zero_reading;
        let err = |source| StickCalibrationError::Linkage { position, source };
        link.push(dims.solve(stroke).map_err(err)?.bucket_angle);
        slope
            .push(dims.bucket_angle_derivative(stroke).map_err(err)? * settings.stroke_per_reading);
    }
    let thetas: Vec<f64> = samples.iter().map(|s| fit.state.thetas[s.0]).collect();
    let n = samples.len() as f64;
    let candidate = |sign: f64| {
        let offset = thetas
            .iter()
            .zip(&link)
            .map(|(t, l)| t - sign * l)
            .sum::<f64>()
            / n;
        let residuals: Vec<AngleResidual> = samples
            .iter()
            .zip(thetas.iter().zip(&link))
            .map(|(s, (&theta, l))| AngleResidual {
                position: s.0,
                reading: s.1,
                theta,
                predicted: sign * l + offset,
            })
            .collect();
        let rms = rms(residuals.iter().map(AngleResidual::residual));
        (sign, offset, residuals, rms)
    };
    let (plus, minus) = (candidate(1.0), candidate(-1.0));
    let (sign, offset, residuals, rms) = if plus.3 <= minus.3 { plus } else { minus };
    // offset = mean(θ) − sign·mean(linkage angle): θ's covariance plus the readings' noise.
    let cols: Vec<usize> = samples.iter().map(|s| s.2).collect();
    let var_theta = sub_covariance(&fit.covariance, &cols).sum() / (n * n);
    let var_reading: f64 = slope
        .iter()
        .map(|d| (d * settings.potentiometer_sigma).powi(2))
        .sum::<f64>()
        / (n * n);
    Ok(Some(LinkageFit {
        sign,
        offset,
        offset_sigma: (var_theta + var_reading).sqrt(),
        residuals,
        rms,
    }))
}

// ---------------------------------------------------------------------------------------------
// Reporting
// ---------------------------------------------------------------------------------------------

/// What [`StickCalibration`] keeps to propagate its covariance to teeth positions.
#[derive(Debug, Clone, PartialEq)]
struct Model {
    layout: Layout,
    state: State,
    reference: Vector3<f64>,
    /// Covariance of the core parameters (the layout's first `n_core`).
    core_covariance: DMatrix<f64>,
}

impl Model {
    fn tooth_in_marker(
        &self,
        tooth: Tooth,
        theta: f64,
        theta_col: Option<usize>,
    ) -> Option<(Point3<f64>, Matrix3<f64>)> {
        self.layout.teeth[tooth.index()].as_ref()?;
        let (y, d) = tooth_point(
            &self.layout,
            &self.state,
            &self.reference,
            tooth,
            theta,
            theta_col,
        );
        let mut j = DMatrix::zeros(3, self.layout.n_core);
        for (col, v) in d {
            j.fixed_view_mut::<3, 1>(0, col).copy_from(&v);
        }
        let cov = &j * &self.core_covariance * j.transpose();
        Some((Point3::from(y), Matrix3::from_fn(|r, c| cov[(r, c)])))
    }
}

fn sub_covariance(cov: &DMatrix<f64>, cols: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(cols.len(), cols.len(), |a, b| cov[(cols[a], cols[b])])
}

/// `T_marker_pin` and its 6×6 covariance: the axis step w turns the frame by ρ = R M w (left,
/// marker frame); the translation's left perturbation is `dc − ρ × c`.
fn pin_pose(fit: &Fit) -> (Isometry3<f64>, Matrix6<f64>) {
    let s = &fit.state;
    let rm = s.rotation * axis_chart(&s.axis(), &fit.problem.reference);
    let mut a = DMatrix::zeros(6, 5);
    a.view_mut((0, 0), (3, 2)).copy_from(&rm);
    a.view_mut((3, 0), (3, 2)).copy_from(&(hat(&s.centre) * rm));
    a.view_mut((3, 2), (3, 3)).copy_from(&Matrix3::identity());
    let sub = sub_covariance(&fit.covariance, &[AXIS_COL, AXIS_COL + 1, 0, 1, 2]);
    let cov = &a * sub * a.transpose();
    let rotation =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(s.rotation));
    (
        Isometry3::from_parts(Translation3::from(s.centre), rotation),
        Matrix6::from_fn(|r, c| cov[(r, c)]),
    )
}

/// Covariance of the unit axis: the step w moves it by `R (w2, −w1, 0)`.
fn axis_covariance(fit: &Fit) -> Matrix3<f64> {
    let b = fit.state.rotation * Matrix3x2::new(0.0, 1.0, -1.0, 0.0, 0.0, 0.0);
    let sub = sub_covariance(&fit.covariance, &[AXIS_COL, AXIS_COL + 1]);
    let sub = nalgebra::Matrix2::from_fn(|r, c| sub[(r, c)]);
    b * sub * b.transpose()
}

fn teeth_estimates(fit: &Fit) -> [Option<ToothEstimate>; 3] {
    let mut out = [None; 3];
    for (k, cols) in fit.problem.layout.teeth.iter().enumerate() {
        if let Some(cols) = cols {
            let mut cov = Matrix3::zeros();
            for (a, &ca) in cols.components.iter().enumerate() {
                for (b, &cb) in cols.components.iter().enumerate() {
                    cov[(ca, cb)] = fit.covariance[(cols.start + a, cols.start + b)];
                }
            }
            out[k] = Some(ToothEstimate {
                position: Point3::from(fit.state.teeth[k]),
                covariance: cov,
            });
        }
    }
    out
}

fn report(
    fit: Fit,
    positions: &[StickPosition],
    all_shots: &[Shot],
    rejected: Vec<ShotId>,
    settings: &StickSettings,
) -> Result<StickCalibration> {
    let shots: Vec<ShotResidual> = all_shots
        .iter()
        .map(|s| shot_residual(&fit, s, !rejected.contains(&s.id)))
        .collect();
    let rms_mm = 1e3
        * rms(shots
            .iter()
            .filter(|s| !s.rejected)
            .map(|s| s.residual_m.norm()));
    let samples = angle_samples(positions, &fit.problem.layout);
    let angle_map = fit_angle_map(&fit, &samples, settings)?;
    let linkage_fit = match &settings.linkage {
        Some(dims) => fit_linkage(&fit, &samples, dims, settings)?,
        None => None,
    };
    let (t_marker_pin, t_marker_pin_covariance) = pin_pose(&fit);
    let layout = &fit.problem.layout;
    let bucket_angles = layout
        .thetas
        .iter()
        .zip(&fit.state.thetas)
        .map(|(col, &theta)| {
            col.map(|c| BucketAngle {
                theta,
                sigma: fit.covariance[(c, c)].sqrt(),
            })
        })
        .collect();
    let pin_end_offsets = (layout.pin_end != PinEndModel::None).then(|| {
        [
            fit.state.pin_end_offset(layout.pin_end, 0),
            fit.state.pin_end_offset(layout.pin_end, 1),
        ]
    });
    let core: Vec<usize> = (0..layout.n_core).collect();
    Ok(StickCalibration {
        t_marker_pin,
        t_marker_pin_covariance,
        pin_centre_covariance: Matrix3::from_fn(|r, c| fit.covariance[(r, c)]),
        axis_covariance: axis_covariance(&fit),
        pin_centre_definition: layout.centre_definition,
        gauge_tooth: layout.gauge,
        pin_end_offsets,
        teeth: teeth_estimates(&fit),
        bucket_angles,
        shots,
        rejected,
        rms_mm,
        chi_square: chi_square_test(&fit, settings.chi2_significance),
        angle_map,
        linkage_fit,
        iterations: fit.iterations,
        model: Model {
            layout: layout.clone(),
            state: fit.state.clone(),
            reference: fit.problem.reference,
            core_covariance: sub_covariance(&fit.covariance, &core),
        },
    })
}

/// The worst accepted shot above the threshold, if any.
fn worst_shot(fit: &Fit, threshold: f64) -> Option<ShotId> {
    fit.problem
        .shots
        .iter()
        .map(|s| shot_residual(fit, s, true))
        .filter(|r| r.normalised > threshold)
        .max_by(|a, b| a.normalised.total_cmp(&b.normalised))
        .map(|r| r.id)
}

/// Calibrates the stick: pin centre and axis in the marker frame, bucket angles, teeth in the
/// bucket frame, and the bucket-angle map (see the module doc).
pub fn calibrate(
    positions: &[StickPosition],
    settings: &StickSettings,
) -> std::result::Result<StickCalibration, StickCalibrationError> {
    let reference = validate_settings(settings)?;
    let (all_shots, whiteners) = collect_shots(positions)?;
    let active = |rejected: &[ShotId]| -> Vec<Shot> {
        all_shots
            .iter()
            .filter(|s| !rejected.contains(&s.id))
            .cloned()
            .collect()
    };
    let fit_without = |rejected: &[ShotId]| {
        fit_once(
            positions,
            active(rejected),
            &whiteners,
            reference,
            settings.max_iterations,
        )
    };
    let mut rejected: Vec<ShotId> = Vec::new();
    let mut fit = fit_without(&rejected)?;
    while rejected.len() < settings.max_rejections {
        let Some(id) = worst_shot(&fit, settings.rejection_threshold) else {
            break;
        };
        rejected.push(id);
        match fit_without(&rejected) {
            Ok(refit) => fit = refit,
            Err(_) => {
                // Without this shot the problem is no longer determined: keep it (its
                // normalised residual still shows it) rather than fail the whole calibration.
                rejected.pop();
                break;
            }
        }
    }
    report(fit, positions, &all_shots, rejected, settings)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A noise-free machine: marker-frame pin and axis, bucket-frame teeth, per-position angles
    /// and marker poses.
    struct Truth {
        centre: Vector3<f64>,
        axis: Vector3<f64>,
        teeth: [Vector3<f64>; 3],
        thetas: Vec<f64>,
        poses: Vec<Isometry3<f64>>,
        ends: [f64; 2],
    }

    fn truth(n: usize) -> Truth {
        let axis = Vector3::new(0.03, -0.02, 1.0).normalize();
        Truth {
            centre: Vector3::new(0.35, -1.9, 0.2),
            axis,
            teeth: [
                Vector3::new(1.40, -0.05, 0.1),
                Vector3::new(1.50, 0.0, 0.6),
                Vector3::new(1.40, -0.05, 1.1),
            ],
            thetas: (0..n).map(|i| -0.3 + 0.3 * i as f64).collect(),
            poses: (0..n)
                .map(|i| {
                    let i = i as f64;
                    Isometry3::new(
                        Vector3::new(8.0 + i, 3.0 - 0.5 * i, 2.0 + 0.2 * i),
                        Vector3::new(0.1 * i, -0.2, 0.5 + 0.1 * i),
                    )
                })
                .collect(),
            ends: [-0.05, 1.25],
        }
    }

    fn covariance() -> Matrix6<f64> {
        let mut p = Matrix6::from_diagonal(&Vector6::new(1e-8, 2e-8, 1e-8, 4e-6, 2e-6, 3e-6));
        // Some rotation–translation correlation, as a camera network gives.
        p[(0, 4)] = 5e-8;
        p[(4, 0)] = 5e-8;
        p
    }

    fn world(t: &Truth, i: usize, marker: Vector3<f64>) -> SurveyedPoint {
        SurveyedPoint {
            position: t.poses[i].transform_point(&Point3::from(marker)),
            sigma_m: 0.003,
        }
    }

    fn tooth_marker(t: &Truth, i: usize, k: usize) -> Vector3<f64> {
        let r = conventional_rotation(&t.axis, &-Vector3::y());
        t.centre + r * rot_z(t.thetas[i]) * t.teeth[k]
    }

    /// Positions with the pin, the pin ends and the teeth selected by the flags.
    fn positions(t: &Truth, pin: bool, ends: bool, teeth: [bool; 3]) -> Vec<StickPosition> {
        (0..t.poses.len())
            .map(|i| StickPosition {
                t_world_marker: t.poses[i],
                marker_covariance: covariance(),
                potentiometer: Some(1.0 + 0.4 * i as f64),
                pin: pin.then(|| world(t, i, t.centre)),
                pin_ends: ends.then(|| t.ends.map(|s| world(t, i, t.centre + t.axis * s))),
                teeth: [0, 1, 2].map(|k| teeth[k].then(|| world(t, i, tooth_marker(t, i, k)))),
            })
            .collect()
    }

    fn problem_for(positions: &[StickPosition]) -> Problem {
        let (shots, whiteners) = collect_shots(positions).unwrap();
        let layout = Layout::build(positions.len(), &shots).unwrap();
        Problem {
            poses: positions.iter().map(|p| p.t_world_marker).collect(),
            whiteners,
            shots,
            reference: -Vector3::y(),
            layout,
        }
    }

    /// The truth, moved off the optimum so no derivative vanishes by accident.
    fn perturbed_state(t: &Truth) -> State {
        let axis = (t.axis + Vector3::new(0.01, 0.02, 0.0)).normalize();
        State {
            centre: t.centre + Vector3::new(0.01, -0.02, 0.03),
            rotation: conventional_rotation(&axis, &-Vector3::y()),
            thetas: t.thetas.iter().map(|th| th + 0.02).collect(),
            teeth: t.teeth.map(|v| v + Vector3::new(0.01, 0.02, -0.01)),
            pin_end: [t.ends[0] + 0.01, t.ends[1] - 0.02],
            deltas: (0..t.poses.len())
                .map(|i| {
                    let i = i as f64;
                    Vector6::new(1e-3 * i, -2e-3, 1e-3, 0.01, -0.005 * i, 0.002)
                })
                .collect(),
        }
    }

    /// Every column of the analytic Jacobian against central differences through `retract`
    /// (which includes the gauge re-fixing, so the chart is checked too).
    fn check_jacobian(positions: &[StickPosition]) -> f64 {
        let t = truth(positions.len());
        let problem = problem_for(positions);
        let state = perturbed_state(&t);
        let (_, jac) = linearize(&problem, &state);
        let n = problem.layout.n();
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for j in 0..n {
            let step = DVector::from_fn(n, |i, _| if i == j { h } else { 0.0 });
            let (ep, _) = linearize(&problem, &retract(&problem, &state, &step));
            let (em, _) = linearize(&problem, &retract(&problem, &state, &(-&step)));
            let fd = (ep - em) / (2.0 * h);
            let scale = 1.0 + jac.column(j).amax();
            worst = worst.max((fd - jac.column(j)).amax() / scale);
        }
        worst
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let t = truth(5);
        let cases = [
            ("pin + ends + teeth", positions(&t, true, true, [true; 3])),
            ("ends + teeth", positions(&t, false, true, [true; 3])),
            ("teeth only", positions(&t, false, false, [true; 3])),
            (
                "pin + left/right",
                positions(&t, true, false, [true, false, true]),
            ),
        ];
        for (name, pos) in cases {
            let worst = check_jacobian(&pos);
            println!("{name}: max relative Jacobian error {worst:.2e}");
            assert!(worst < 1e-6, "{name}: {worst:e}");
        }
    }

    #[test]
    fn left_jacobian_matches_finite_differences() {
        for w in [
            Vector3::new(1e-4, -2e-4, 3e-5),
            Vector3::new(0.3, -0.2, 0.5),
            Vector3::new(0.005, 0.001, -0.004),
        ] {
            let jl = left_jacobian_so3(&w);
            let h = 1e-6;
            for j in 0..3 {
                let dw = Vector3::ith(j, h);
                // exp(w + dw)·exp(w)ᵀ ≈ exp(J_l dw); its vee over 2h by central differences.
                let plus = exp_so3(&(w + dw)) * exp_so3(&w).transpose();
                let minus = exp_so3(&(w - dw)) * exp_so3(&w).transpose();
                let d = plus - minus;
                let fd = Vector3::new(d[(2, 1)], d[(0, 2)], d[(1, 0)]) / (2.0 * h);
                assert!((fd - jl.column(j)).amax() < 1e-8, "{w:?} {j}");
            }
        }
    }

    /// The axis chart keeps the pin frame on the reference convention to first order: the turn
    /// `retract` must absorb is O(w²). Without the chart's coupling term it would be O(w).
    #[test]
    fn axis_chart_stays_in_the_reference_gauge() {
        let reference = -Vector3::y();
        for axis in [
            Vector3::new(0.03, -0.02, 1.0),
            Vector3::new(0.2, -0.6, 0.7),
            Vector3::new(-0.5, 0.4, -0.3),
        ] {
            let r = conventional_rotation(&axis, &reference);
            let chart = axis_chart(&r.column(2).into_owned(), &reference);
            for eps in [1e-3, 1e-4] {
                for w in [
                    Vector2::new(eps, 0.0),
                    Vector2::new(0.0, eps),
                    Vector2::new(eps, -eps),
                ] {
                    let turned = r * exp_so3(&(chart * w));
                    let conv = conventional_rotation(&turned.column(2).into_owned(), &reference);
                    let x = turned.column(0);
                    let phi = conv.column(1).dot(&x).atan2(conv.column(0).dot(&x));
                    assert!(phi.abs() < 5.0 * eps * eps, "{axis:?} {w:?}: φ = {phi:e}");
                }
            }
        }
    }

    fn assert_close(what: &str, a: &Vector3<f64>, b: &Vector3<f64>, tol: f64) {
        let err = (a - b).amax();
        assert!(err < tol, "{what}: {a:?} vs {b:?} (error {err:e})");
    }

    fn check_recovery(cal: &StickCalibration, t: &Truth, centre: Vector3<f64>, shift: f64) {
        assert_close("pin centre", &cal.pin_centre().coords, &centre, 1e-9);
        assert_close("axis", &cal.axis().into_inner(), &t.axis, 1e-9);
        for (k, truth_tooth) in t.teeth.iter().enumerate() {
            let est = cal.teeth[k].expect("tooth estimated").position.coords;
            let expected = truth_tooth - Vector3::z() * shift;
            assert_close("tooth", &est, &expected, 1e-9);
        }
        for (est, th) in cal.bucket_angles.iter().zip(&t.thetas) {
            let est = est.expect("angle estimated").theta;
            assert!((est - th).abs() < 1e-9, "θ {est} vs {th}");
        }
        assert!(cal.rms_mm < 1e-6, "rms {} mm", cal.rms_mm);
        assert!(cal.rejected.is_empty());
        // The pose agrees with the frame convention.
        let r = conventional_rotation(&t.axis, &-Vector3::y());
        let est_r = cal.t_marker_pin.rotation.to_rotation_matrix().into_inner();
        assert!((est_r - r).amax() < 1e-9);
    }

    #[test]
    fn noise_free_data_is_recovered_exactly() {
        let t = truth(6);
        let settings = StickSettings::default();

        let cal = calibrate(&positions(&t, true, true, [true; 3]), &settings).unwrap();
        check_recovery(&cal, &t, t.centre, 0.0);
        assert_eq!(cal.pin_centre_definition, PinCentreDefinition::PinShot);
        let ends = cal.pin_end_offsets.unwrap();
        assert!((ends[0] - t.ends[0]).abs() < 1e-9 && (ends[1] - t.ends[1]).abs() < 1e-9);
        println!("pin + ends + teeth: {} iterations", cal.iterations);

        // Pin ends only: the centre is their midpoint.
        let mid = 0.5 * (t.ends[0] + t.ends[1]);
        let cal = calibrate(&positions(&t, false, true, [true; 3]), &settings).unwrap();
        check_recovery(&cal, &t, t.centre + t.axis * mid, mid);
        assert_eq!(
            cal.pin_centre_definition,
            PinCentreDefinition::PinEndsMidpoint
        );

        // Teeth only: the centre is in the centre tooth's plane.
        let z = t.teeth[1].z;
        let cal = calibrate(&positions(&t, false, false, [true; 3]), &settings).unwrap();
        check_recovery(&cal, &t, t.centre + t.axis * z, z);
        assert_eq!(
            cal.pin_centre_definition,
            PinCentreDefinition::ToothPlane(Tooth::Centre)
        );

        // Pin and the centre tooth only (no left/right: orientation from the marker's z).
        let cal = calibrate(&positions(&t, true, false, [false, true, false]), &settings).unwrap();
        assert_close("pin", &cal.pin_centre().coords, &t.centre, 1e-9);
        assert_close("axis", &cal.axis().into_inner(), &t.axis, 1e-9);
        assert!(cal.teeth[0].is_none() && cal.teeth[2].is_none());
    }

    #[test]
    fn covariance_is_rank_five_and_in_the_gauge() {
        let t = truth(6);
        let cal = calibrate(
            &positions(&t, true, false, [true; 3]),
            &StickSettings::default(),
        )
        .unwrap();
        let eig = SymmetricEigen::new(cal.t_marker_pin_covariance).eigenvalues;
        let (min, max) = (eig.min(), eig.max());
        assert!(min.abs() < 1e-12 * max, "eigenvalues {eig:?}");
        // The axis covariance is orthogonal to the axis (a unit vector).
        let a = cal.axis().into_inner();
        assert!((cal.axis_covariance * a).norm() < 1e-12 * cal.axis_covariance.norm());
        // The centre tooth's bucket y is fixed by definition.
        let centre = cal.teeth[1].unwrap().covariance;
        assert_eq!(centre.row(1).amax(), 0.0);
        assert!(cal.chi_square.chi2 < 1e-10 && cal.chi_square.passed);
    }

    fn expect_err(positions: &[StickPosition], settings: &StickSettings) -> StickCalibrationError {
        let err = calibrate(positions, settings).unwrap_err();
        println!("{err}");
        err
    }

    #[test]
    fn too_few_teeth_positions() {
        let t = truth(6);
        let mut pos = positions(&t, true, true, [true; 3]);
        for p in &mut pos[2..] {
            p.teeth = [None; 3];
        }
        assert_eq!(
            expect_err(&pos, &StickSettings::default()),
            StickCalibrationError::TooFewTeethPositions { got: 2 }
        );
    }

    #[test]
    fn axis_needs_pin_ends_or_a_tooth_circle() {
        let t = truth(6);
        let mut pos = positions(&t, true, false, [true; 3]);
        // Each tooth at two positions only.
        for (i, p) in pos.iter_mut().enumerate() {
            p.teeth = [0, 1, 2].map(|k| if i / 2 == k { p.teeth[k] } else { None });
        }
        assert_eq!(
            expect_err(&pos, &StickSettings::default()),
            StickCalibrationError::AxisUndetermined { most: 2 }
        );
    }

    #[test]
    fn bucket_angles_must_spread() {
        let mut t = truth(6);
        t.thetas = (0..6).map(|i| 0.2 + 0.02 * i as f64).collect();
        let err = expect_err(
            &positions(&t, true, false, [true; 3]),
            &StickSettings::default(),
        );
        assert!(
            matches!(err, StickCalibrationError::AnglesNotSpread { range_deg } if range_deg < 10.0),
            "{err}"
        );
        // With pin ends the axis is direct and the same angles are fine.
        calibrate(
            &positions(&t, true, true, [true; 3]),
            &StickSettings::default(),
        )
        .unwrap();
    }

    #[test]
    fn bad_values_are_named() {
        let t = truth(5);
        let good = positions(&t, true, false, [true; 3]);
        let settings = StickSettings::default();

        let mut pos = good.clone();
        pos[1].teeth[2] = Some(SurveyedPoint {
            position: Point3::new(f64::NAN, 0.0, 0.0),
            sigma_m: 0.003,
        });
        assert_eq!(
            expect_err(&pos, &settings),
            StickCalibrationError::NonFinite {
                position: 1,
                field: "teeth"
            }
        );

        let mut pos = good.clone();
        pos[3].t_world_marker.translation.vector.x = f64::INFINITY;
        assert_eq!(
            expect_err(&pos, &settings),
            StickCalibrationError::NonFinite {
                position: 3,
                field: "t_world_marker"
            }
        );

        let mut pos = good.clone();
        pos[0].potentiometer = Some(f64::NAN);
        assert!(matches!(
            expect_err(&pos, &settings),
            StickCalibrationError::NonFinite {
                field: "potentiometer",
                ..
            }
        ));

        let mut pos = good.clone();
        if let Some(p) = &mut pos[2].pin {
            p.sigma_m = 0.0;
        }
        assert_eq!(
            expect_err(&pos, &settings),
            StickCalibrationError::InvalidSigma {
                shot: ShotId {
                    position: 2,
                    target: SurveyTarget::Pin
                },
                sigma: 0.0
            }
        );

        let mut pos = good.clone();
        pos[4].marker_covariance[(2, 2)] = -1e-8;
        assert_eq!(
            expect_err(&pos, &settings),
            StickCalibrationError::MarkerCovariance { position: 4 }
        );

        let bad_settings = StickSettings {
            potentiometer_degree: 0,
            ..StickSettings::default()
        };
        assert!(matches!(
            expect_err(&good, &bad_settings),
            StickCalibrationError::InvalidSettings {
                field: "potentiometer_degree",
                ..
            }
        ));
    }

    #[test]
    fn reference_along_the_axis_is_refused() {
        let t = truth(5);
        let settings = StickSettings {
            reference_direction: Vector3::new(0.0, 0.05, 1.0),
            ..StickSettings::default()
        };
        let err = expect_err(&positions(&t, true, false, [true; 3]), &settings);
        assert!(
            matches!(err, StickCalibrationError::ReferenceAlongAxis { .. }),
            "{err}"
        );
    }

    #[test]
    fn unlinked_bucket_angle_is_refused() {
        let t = truth(6);
        let mut pos = positions(&t, true, false, [false, true, false]);
        // Position 5 has only the right tooth, which no other position shoots.
        pos[5].teeth = [None, None, Some(world(&t, 5, tooth_marker(&t, 5, 2)))];
        assert_eq!(
            expect_err(&pos, &StickSettings::default()),
            StickCalibrationError::BucketAngleUndetermined { position: 5 }
        );
    }

    #[test]
    fn tooth_on_the_axis_is_degenerate() {
        let mut t = truth(6);
        // A "left tooth" on the pin axis cannot tell the bucket angle.
        t.teeth[0] = Vector3::new(0.0, 0.0, 0.1);
        let mut pos = positions(&t, true, false, [true; 3]);
        pos[4].teeth[1] = None;
        pos[4].teeth[2] = None;
        let err = expect_err(&pos, &StickSettings::default());
        assert!(
            matches!(
                err,
                StickCalibrationError::Degenerate {
                    parameter: Parameter::BucketAngle { position: 4 },
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("bucket angle at position 4"));
    }

    #[test]
    fn chi_square_survival_matches_known_values() {
        // χ²₂ is exponential: Q = exp(−x/2).
        for x in [0.1, 1.0, 5.0, 30.0] {
            assert!((chi_square_survival(x, 2) - (-0.5 * x).exp()).abs() < 1e-13);
        }
        // Tabulated 95 % and 99 % points.
        assert!((chi_square_survival(7.814_727_903, 3) - 0.05).abs() < 1e-8);
        assert!((chi_square_survival(23.209_251_16, 10) - 0.01).abs() < 1e-8);
        assert!((chi_square_survival(124.342_113_4, 100) - 0.05).abs() < 1e-8);
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-13);
        assert!((ln_gamma(10.0) - 362_880f64.ln()).abs() < 1e-12);
    }
}
