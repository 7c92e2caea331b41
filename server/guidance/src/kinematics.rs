//! Machine kinematics (issue 5): the stick's pin-frame pose and the bucket potentiometer →
//! bucket pin, bucket angle and the three teeth reference points in the world, with their
//! first-order covariance.
//!
//! # The model
//!
//! Frames are [`crate::stick_calibration`]'s: the **pin frame** has its origin at the bucket pin
//! centre and z along the pin axis; the **bucket frame** is the pin frame turned by the bucket
//! angle θ about z. A tooth given in the bucket frame as `t` is, in the world,
//!
//! ```text
//! p = T_world_pin · Rz(θ) · t,        θ = angle_map(reading)
//! ```
//!
//! # Errors and their propagation
//!
//! Four independent error sources, all zero-mean and first order:
//!
//! - the pin pose: `T_true = exp(δ)·T_est`, δ = (ω, v) ~ N(0, P), ordered (rotation,
//!   translation), perturbation on the left, in the world frame (DESIGN.md). A world point moves
//!   by `ω × p + v`, so its Jacobian is `[−[p]×, I]`. P should already hold the stick
//!   calibration's `T_marker_pin` uncertainty ([`pin_pose_in_world`] composes the two);
//! - the potentiometer's noise σ_r (reading units), through dθ/dreading;
//! - the angle map's own uncertainty `angle_sigma` (radians), so
//!   `σ_θ² = σ_r² (dθ/dr)² + angle_sigma²`; `∂p/∂θ = R · (e_z × Rz(θ) t)`;
//! - each tooth's calibration covariance (bucket frame), rotated by `R·Rz(θ)`.
//!
//! The three teeth share the pose and θ errors, so they are correlated: [`Kinematics::teeth_covariance`]
//! is their joint 9×9 covariance (left, centre, right), which differences between teeth (the
//! cross-slope, the bucket edge against a utility) need. The teeth's calibration errors are taken
//! as independent of each other and of the pose (the calibration file stores 3×3 blocks only).
//!
//! # Readings out of range
//!
//! A polynomial map is fitted over a reading range and extrapolates badly beyond it; a linkage
//! cannot move beyond its stroke. Readings are evaluated at the reading clamped to the usable
//! range (the polynomial's calibrated range widened by `reading_margin`; the linkage's stroke
//! range), and the clamped-off excess is added to θ's uncertainty as `(dθ/dr · excess)²` so a
//! clamped angle is never reported as precise. A reading more than `reading_margin` outside the
//! calibrated range sets [`Kinematics::reading_out_of_range`]: the server reports the Fix
//! degraded (`potentiometer_out_of_range`).
//!
//! # Cross-slope
//!
//! The slope of the line from the left tooth to the right tooth: rise (Δz) over horizontal run
//! (‖Δxy‖), dimensionless, positive when the right tooth is higher. Its σ comes from the joint
//! covariance, so the shared pose error is counted once.

use nalgebra::{Isometry3, Matrix3, Matrix3x6, Matrix6, Point3, Rotation3, SMatrix, Vector3};
use thiserror::Error;

use crate::linkage::{LinkageDimensions, LinkageError, PotentiometerMap};

/// 9×9 joint covariance of the three teeth (left, centre, right; x, y, z each), m².
pub type Matrix9 = SMatrix<f64, 9, 9>;

/// Number of error inputs: pose (6), θ (1), three teeth (3 each).
const INPUTS: usize = 16;

/// Below this horizontal run (m) between the outer teeth the cross-slope is undefined (the
/// cutting edge is vertical).
const MIN_CROSS_RUN: f64 = 1e-6;

/// Why kinematics cannot be evaluated.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum KinematicsError {
    #[error("`{field}` is not finite")]
    NonFinite { field: &'static str },
    #[error("`{field}` must be non-negative, got {value}")]
    Negative { field: &'static str, value: f64 },
    #[error("angle polynomial needs at least one coefficient")]
    NoCoefficients,
    #[error("reading range [{lo}, {hi}] must have lo < hi")]
    EmptyRange { lo: f64, hi: f64 },
    #[error("stroke_per_reading must be non-zero")]
    ZeroStrokeScale,
    #[error("linkage sign must be +1 or −1, got {sign}")]
    BadSign { sign: f64 },
    #[error("linkage: {0}")]
    Linkage(#[from] LinkageError),
}

// ---------------------------------------------------------------------------------------------
// Angle maps
// ---------------------------------------------------------------------------------------------

/// A bucket-angle polynomial as a stick calibration file stores it: coefficients in ascending
/// powers of `t = (reading − centre) / half_span`, centre and half-span being the middle and
/// half-width of the calibrated reading range. Same numbers as [`PotentiometerMap`].
#[derive(Debug, Clone, PartialEq)]
pub struct AnglePolynomial {
    coefficients: Vec<f64>,
    reading_range: (f64, f64),
}

impl AnglePolynomial {
    /// From a file's `coefficients` and `reading_range` (`lo < hi`).
    pub fn new(coefficients: Vec<f64>, reading_range: (f64, f64)) -> Result<Self, KinematicsError> {
        if coefficients.is_empty() {
            return Err(KinematicsError::NoCoefficients);
        }
        if coefficients.iter().any(|c| !c.is_finite()) {
            return Err(KinematicsError::NonFinite {
                field: "coefficients",
            });
        }
        let (lo, hi) = reading_range;
        check_finite("reading_range", &[lo, hi])?;
        if lo >= hi {
            return Err(KinematicsError::EmptyRange { lo, hi });
        }
        Ok(Self {
            coefficients,
            reading_range,
        })
    }

    pub fn coefficients(&self) -> &[f64] {
        &self.coefficients
    }

    pub fn reading_range(&self) -> (f64, f64) {
        self.reading_range
    }

    /// Angle and d(angle)/d(reading) at `reading`, extrapolating outside the range.
    pub fn evaluate(&self, reading: f64) -> (f64, f64) {
        let (lo, hi) = self.reading_range;
        let (centre, half_span) = (0.5 * (lo + hi), 0.5 * (hi - lo));
        let t = (reading - centre) / half_span;
        // Horner's rule for the polynomial and its derivative together.
        let (p, dp) = self
            .coefficients
            .iter()
            .rev()
            .fold((0.0, 0.0), |(p, dp), &c| (p * t + c, dp * t + p));
        (p, dp / half_span)
    }
}

impl From<&PotentiometerMap> for AnglePolynomial {
    /// A fitted map's range always has `lo < hi` (a fit over one reading is refused as
    /// degenerate), so this cannot fail.
    fn from(map: &PotentiometerMap) -> Self {
        Self {
            coefficients: map.normalised_coefficients().to_vec(),
            reading_range: map.reading_range(),
        }
    }
}

/// The bucket angle from the linkage: `stroke = stroke_per_reading · reading +
/// stroke_at_zero_reading`, and `θ = sign · linkage_angle(stroke) + offset`, as
/// [`crate::stick_calibration::LinkageFit`] reports (`sign` = +1 when the linkage's stick-frame z
/// is along the pin axis).
#[derive(Debug, Clone, PartialEq)]
pub struct LinkageAngle {
    dimensions: LinkageDimensions,
    stroke_per_reading: f64,
    stroke_at_zero_reading: f64,
    sign: f64,
    offset: f64,
}

impl LinkageAngle {
    /// Validates the linkage over its whole stroke once, so per-frame solves cannot hit a toggle.
    pub fn new(
        dimensions: LinkageDimensions,
        stroke_per_reading: f64,
        stroke_at_zero_reading: f64,
        sign: f64,
        offset: f64,
    ) -> Result<Self, KinematicsError> {
        dimensions.validate()?;
        check_finite(
            "linkage angle parameters",
            &[stroke_per_reading, stroke_at_zero_reading, sign, offset],
        )?;
        if stroke_per_reading == 0.0 {
            return Err(KinematicsError::ZeroStrokeScale);
        }
        if sign.abs() != 1.0 {
            return Err(KinematicsError::BadSign { sign });
        }
        Ok(Self {
            dimensions,
            stroke_per_reading,
            stroke_at_zero_reading,
            sign,
            offset,
        })
    }

    pub fn dimensions(&self) -> &LinkageDimensions {
        &self.dimensions
    }

    /// Readings at zero and full stroke, ascending.
    pub fn reading_range(&self) -> (f64, f64) {
        let at = |stroke: f64| (stroke - self.stroke_at_zero_reading) / self.stroke_per_reading;
        let (a, b) = (at(0.0), at(self.dimensions.max_stroke));
        (a.min(b), a.max(b))
    }

    /// Angle and d(angle)/d(reading) at `reading`, which must map into the stroke range.
    pub fn evaluate(&self, reading: f64) -> Result<(f64, f64), KinematicsError> {
        let raw = self.stroke_per_reading * reading + self.stroke_at_zero_reading;
        // A reading clamped to a range end can map a few ulps outside the stroke by rounding;
        // anything further out is the linkage's out-of-range error.
        let max = self.dimensions.max_stroke;
        let slack = 1e-12 * max;
        let stroke = if raw >= -slack && raw <= max + slack {
            raw.clamp(0.0, max)
        } else {
            raw
        };
        let angle = self.dimensions.solve(stroke)?.bucket_angle;
        let slope = self.dimensions.bucket_angle_derivative(stroke)?;
        Ok((
            self.sign * angle + self.offset,
            self.sign * slope * self.stroke_per_reading,
        ))
    }
}

/// How the potentiometer reading becomes the bucket angle θ (radians, pin frame x → bucket
/// frame x about the pin axis).
#[derive(Debug, Clone, PartialEq)]
pub enum AngleMap {
    Polynomial(AnglePolynomial),
    Linkage(LinkageAngle),
}

impl AngleMap {
    /// The calibrated reading range: the polynomial's fit range, or the linkage's stroke.
    pub fn reading_range(&self) -> (f64, f64) {
        match self {
            AngleMap::Polynomial(p) => p.reading_range(),
            AngleMap::Linkage(l) => l.reading_range(),
        }
    }

    /// Where the map may be evaluated: the polynomial extrapolates up to `margin`, the linkage
    /// never leaves its stroke.
    fn usable_range(&self, margin: f64) -> (f64, f64) {
        let (lo, hi) = self.reading_range();
        match self {
            AngleMap::Polynomial(_) => (lo - margin, hi + margin),
            AngleMap::Linkage(_) => (lo, hi),
        }
    }

    /// Angle and d(angle)/d(reading), without any range handling.
    pub fn evaluate(&self, reading: f64) -> Result<(f64, f64), KinematicsError> {
        match self {
            AngleMap::Polynomial(p) => Ok(p.evaluate(reading)),
            AngleMap::Linkage(l) => l.evaluate(reading),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Calibration and result types
// ---------------------------------------------------------------------------------------------

/// A tooth reference point in the bucket frame with its calibration covariance (m, m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToothPoint {
    pub position_bucket: Point3<f64>,
    pub covariance: Matrix3<f64>,
}

/// The bucket's calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct BucketModel {
    pub angle: AngleMap,
    /// Left, centre, right (as seen from the cab), bucket frame.
    pub teeth: [ToothPoint; 3],
    /// The angle map's own uncertainty (radians, 1σ), e.g. the calibration's prediction σ.
    pub angle_sigma: f64,
    /// How far (reading units) beyond the calibrated range a reading is still taken as valid.
    pub reading_margin: f64,
}

/// A world point with its covariance (m, m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldPoint {
    pub position: Point3<f64>,
    pub covariance: Matrix3<f64>,
}

impl WorldPoint {
    /// Vertical standard deviation, metres.
    pub fn sigma_z(&self) -> f64 {
        self.covariance[(2, 2)].max(0.0).sqrt()
    }
}

/// The bucket angle for one reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BucketAngle {
    /// Radians.
    pub theta: f64,
    /// 1σ, radians: reading noise, map uncertainty and any clamped-off excess.
    pub sigma: f64,
    /// d(θ)/d(reading) at the evaluated reading, radians per reading unit.
    pub dtheta_dreading: f64,
    /// The reading was more than the margin outside the calibrated range.
    pub out_of_range: bool,
}

/// A value with its standard deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub value: f64,
    pub sigma: f64,
}

/// Kinematics of one frame, world frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Kinematics {
    /// Bucket pin centre.
    pub pin: WorldPoint,
    pub bucket_angle: BucketAngle,
    /// Left, centre, right; each covariance is the diagonal block of `teeth_covariance`.
    pub teeth: [WorldPoint; 3],
    /// Joint covariance of (left, centre, right), m².
    pub teeth_covariance: Matrix9,
    /// Left → right rise over horizontal run; `None` when the edge is vertical.
    pub cross_slope: Option<Estimate>,
    /// Same as `bucket_angle.out_of_range`: report the Fix degraded.
    pub reading_out_of_range: bool,
}

/// Jacobians of a world tooth `p = T·Rz(θ)·t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToothJacobians {
    /// w.r.t. the pose's left perturbation (ω, v), world frame.
    pub pose: Matrix3x6<f64>,
    /// w.r.t. θ.
    pub theta: Vector3<f64>,
    /// w.r.t. the tooth's bucket-frame position.
    pub tooth: Matrix3<f64>,
}

// ---------------------------------------------------------------------------------------------
// Evaluation
// ---------------------------------------------------------------------------------------------

/// `[w]×`: `hat(w)·p = w × p`.
fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// Jacobian of a world point w.r.t. a left pose perturbation: `[−[p]×, I]`.
fn point_jacobian_wrt_pose(p: &Point3<f64>) -> Matrix3x6<f64> {
    let mut j = Matrix3x6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-hat(&p.coords)));
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    j
}

/// Adjoint of a pose, (rotation, translation) ordering: carries a left perturbation in frame b
/// of `T_a_b`'s right-hand side into frame a.
fn adjoint(t: &Isometry3<f64>) -> Matrix6<f64> {
    let r = t.rotation.to_rotation_matrix().into_inner();
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(hat(&t.translation.vector) * r));
    ad
}

fn symmetrise<const N: usize>(m: SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    (m + m.transpose()) * 0.5
}

fn check_finite(field: &'static str, values: &[f64]) -> Result<(), KinematicsError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(KinematicsError::NonFinite { field })
    }
}

fn check_non_negative(field: &'static str, value: f64) -> Result<(), KinematicsError> {
    check_finite(field, &[value])?;
    if value < 0.0 {
        return Err(KinematicsError::Negative { field, value });
    }
    Ok(())
}

fn check_pose(t: &Isometry3<f64>, covariance: &Matrix6<f64>) -> Result<(), KinematicsError> {
    let q = t.rotation.quaternion();
    check_finite("pose rotation", &[q.w, q.i, q.j, q.k])?;
    check_finite("pose translation", t.translation.vector.as_slice())?;
    check_finite("pose covariance", covariance.as_slice())
}

/// World position of a bucket-frame point and its Jacobians.
pub fn tooth_world_jacobians(
    t_world_pin: &Isometry3<f64>,
    theta: f64,
    tooth_bucket: &Point3<f64>,
) -> (Point3<f64>, ToothJacobians) {
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), theta);
    let in_pin = rz * tooth_bucket;
    let p = t_world_pin * in_pin;
    let r = t_world_pin.rotation.to_rotation_matrix();
    // d/dθ of Rz(θ)·t is e_z × (Rz(θ)·t).
    let d_in_pin = Vector3::new(-in_pin.y, in_pin.x, 0.0);
    let jac = ToothJacobians {
        pose: point_jacobian_wrt_pose(&p),
        theta: r * d_in_pin,
        tooth: (r * rz).into_inner(),
    };
    (p, jac)
}

/// Cross-slope of the left → right teeth line and its gradient w.r.t. the 9-vector of teeth.
pub fn cross_slope_with_gradient(
    left: &Point3<f64>,
    right: &Point3<f64>,
) -> Option<(f64, SMatrix<f64, 1, 9>)> {
    let d = right - left;
    let run = d.x.hypot(d.y);
    if run < MIN_CROSS_RUN {
        return None;
    }
    let slope = d.z / run;
    // ∂(dz/h)/∂d = (−dz·dx/h³, −dz·dy/h³, 1/h).
    let g = Vector3::new(
        -d.z * d.x / run.powi(3),
        -d.z * d.y / run.powi(3),
        1.0 / run,
    );
    let mut grad = SMatrix::<f64, 1, 9>::zeros();
    grad.fixed_view_mut::<1, 3>(0, 0)
        .copy_from(&(-g.transpose()));
    grad.fixed_view_mut::<1, 3>(0, 6).copy_from(&g.transpose());
    Some((slope, grad))
}

/// Composes the marker's world pose with the stick calibration's `T_pin_marker` (the marker's
/// pose in the pin frame, as the calibration file stores it) into `T_world_pin` and its
/// covariance. `marker_covariance` is in the world frame and `pin_marker_covariance` in the pin
/// frame (both left perturbations, (rotation, translation)); they are taken as independent:
/// `P = P_world_marker + Ad(T_world_pin)·P_pin_marker·Ad(T_world_pin)ᵀ`.
pub fn pin_pose_in_world(
    t_world_marker: &Isometry3<f64>,
    marker_covariance: &Matrix6<f64>,
    t_pin_marker: &Isometry3<f64>,
    pin_marker_covariance: &Matrix6<f64>,
) -> (Isometry3<f64>, Matrix6<f64>) {
    let t_world_pin = t_world_marker * t_pin_marker.inverse();
    // exp(δ)·T_pin_marker inverted is T_marker_pin·exp(−δ) = exp(−Ad(T_world_pin)δ)·T_world_pin
    // once composed with T_world_marker; the sign drops out of the covariance.
    let ad = adjoint(&t_world_pin);
    let covariance = marker_covariance + ad * pin_marker_covariance * ad.transpose();
    (t_world_pin, symmetrise(covariance))
}

impl BucketModel {
    /// Checks the calibration's numbers (finite, non-negative σ's and margin).
    pub fn validate(&self) -> Result<(), KinematicsError> {
        check_non_negative("angle_sigma", self.angle_sigma)?;
        check_non_negative("reading_margin", self.reading_margin)?;
        for tooth in &self.teeth {
            check_finite("tooth position", tooth.position_bucket.coords.as_slice())?;
            check_finite("tooth covariance", tooth.covariance.as_slice())?;
        }
        Ok(())
    }

    /// θ and its σ for a reading with noise `reading_sigma` (reading units, 1σ).
    pub fn bucket_angle(
        &self,
        reading: f64,
        reading_sigma: f64,
    ) -> Result<BucketAngle, KinematicsError> {
        check_finite("potentiometer reading", &[reading])?;
        check_non_negative("reading_sigma", reading_sigma)?;
        let (lo, hi) = self.angle.reading_range();
        let out_of_range = reading < lo - self.reading_margin || reading > hi + self.reading_margin;
        let (use_lo, use_hi) = self.angle.usable_range(self.reading_margin);
        let evaluated = reading.clamp(use_lo, use_hi);
        let (theta, slope) = self.angle.evaluate(evaluated)?;
        let excess = reading - evaluated;
        let variance =
            (slope * reading_sigma).powi(2) + self.angle_sigma.powi(2) + (slope * excess).powi(2);
        Ok(BucketAngle {
            theta,
            sigma: variance.sqrt(),
            dtheta_dreading: slope,
            out_of_range,
        })
    }

    /// Pin, bucket angle and teeth in the world for one frame.
    ///
    /// `pose_covariance`: 6×6, (rotation, translation), left perturbation in the world frame.
    pub fn kinematics(
        &self,
        t_world_pin: &Isometry3<f64>,
        pose_covariance: &Matrix6<f64>,
        reading: f64,
        reading_sigma: f64,
    ) -> Result<Kinematics, KinematicsError> {
        self.validate()?;
        check_pose(t_world_pin, pose_covariance)?;
        let angle = self.bucket_angle(reading, reading_sigma)?;

        let (positions, jacobian) = self.teeth_jacobian(t_world_pin, angle.theta);
        let inputs = self.input_covariance(pose_covariance, angle.sigma);
        let joint = symmetrise(jacobian * inputs * jacobian.transpose());

        let teeth = std::array::from_fn(|k| WorldPoint {
            position: positions[k],
            covariance: joint.fixed_view::<3, 3>(3 * k, 3 * k).into_owned(),
        });
        let cross_slope =
            cross_slope_with_gradient(&positions[0], &positions[2]).map(|(value, grad)| Estimate {
                value,
                sigma: (grad * joint * grad.transpose())[(0, 0)].max(0.0).sqrt(),
            });
        Ok(Kinematics {
            pin: pin_point(t_world_pin, pose_covariance),
            bucket_angle: angle,
            teeth,
            teeth_covariance: joint,
            cross_slope,
            reading_out_of_range: angle.out_of_range,
        })
    }

    /// Teeth in the world and the 9×16 Jacobian w.r.t. (pose δ, θ, tooth 0, tooth 1, tooth 2).
    fn teeth_jacobian(
        &self,
        t_world_pin: &Isometry3<f64>,
        theta: f64,
    ) -> ([Point3<f64>; 3], SMatrix<f64, 9, INPUTS>) {
        let mut jacobian = SMatrix::<f64, 9, INPUTS>::zeros();
        let mut positions = [Point3::origin(); 3];
        for (k, tooth) in self.teeth.iter().enumerate() {
            let (p, jac) = tooth_world_jacobians(t_world_pin, theta, &tooth.position_bucket);
            positions[k] = p;
            jacobian
                .fixed_view_mut::<3, 6>(3 * k, 0)
                .copy_from(&jac.pose);
            jacobian
                .fixed_view_mut::<3, 1>(3 * k, 6)
                .copy_from(&jac.theta);
            jacobian
                .fixed_view_mut::<3, 3>(3 * k, 7 + 3 * k)
                .copy_from(&jac.tooth);
        }
        (positions, jacobian)
    }

    /// Block-diagonal covariance of the independent inputs, in `teeth_jacobian`'s order.
    fn input_covariance(
        &self,
        pose: &Matrix6<f64>,
        theta_sigma: f64,
    ) -> SMatrix<f64, INPUTS, INPUTS> {
        let mut inputs = SMatrix::<f64, INPUTS, INPUTS>::zeros();
        inputs.fixed_view_mut::<6, 6>(0, 0).copy_from(pose);
        inputs[(6, 6)] = theta_sigma * theta_sigma;
        for (k, tooth) in self.teeth.iter().enumerate() {
            inputs
                .fixed_view_mut::<3, 3>(7 + 3 * k, 7 + 3 * k)
                .copy_from(&tooth.covariance);
        }
        inputs
    }
}

/// The pin frame's origin in the world with the pose's covariance.
fn pin_point(t_world_pin: &Isometry3<f64>, pose_covariance: &Matrix6<f64>) -> WorldPoint {
    let position = Point3::from(t_world_pin.translation.vector);
    let j = point_jacobian_wrt_pose(&position);
    WorldPoint {
        position,
        covariance: symmetrise(j * pose_covariance * j.transpose()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polynomial_matches_the_fitted_map() {
        let samples: Vec<(f64, f64)> = (0..20)
            .map(|i| {
                let r = 120.0 + 190.0 * i as f64;
                (r, 0.3 - 1e-3 * r + 2e-8 * r * r)
            })
            .collect();
        let map = PotentiometerMap::fit(&samples, 2).expect("well-posed fit");
        let poly = AnglePolynomial::from(&map);
        let from_file =
            AnglePolynomial::new(map.normalised_coefficients().to_vec(), map.reading_range())
                .expect("valid file numbers");
        for r in [120.0, 1000.5, 3900.0, 4100.0] {
            let (a, d) = from_file.evaluate(r);
            assert!((a - map.angle(r)).abs() < 1e-13);
            assert!((d - map.angle_derivative(r)).abs() < 1e-15);
            assert_eq!(poly.evaluate(r), from_file.evaluate(r));
        }
    }

    #[test]
    fn polynomial_refuses_bad_file_numbers() {
        assert_eq!(
            AnglePolynomial::new(vec![], (0.0, 1.0)),
            Err(KinematicsError::NoCoefficients)
        );
        assert_eq!(
            AnglePolynomial::new(vec![1.0], (1.0, 1.0)),
            Err(KinematicsError::EmptyRange { lo: 1.0, hi: 1.0 })
        );
        assert!(matches!(
            AnglePolynomial::new(vec![f64::NAN], (0.0, 1.0)),
            Err(KinematicsError::NonFinite { .. })
        ));
    }

    #[test]
    fn cross_slope_gradient_matches_finite_differences() {
        let left = Point3::new(1.0, 2.0, 0.3);
        let right = Point3::new(1.4, 2.9, 0.35);
        let (_, grad) = cross_slope_with_gradient(&left, &right).expect("horizontal run");
        let h = 1e-6;
        for i in 0..9 {
            let mut pts = [left, Point3::origin(), right];
            let mut minus = pts;
            pts[i / 3][i % 3] += h;
            minus[i / 3][i % 3] -= h;
            let f = |p: &[Point3<f64>; 3]| {
                cross_slope_with_gradient(&p[0], &p[2]).map_or(f64::NAN, |s| s.0)
            };
            let numeric = (f(&pts) - f(&minus)) / (2.0 * h);
            assert!(
                (numeric - grad[i]).abs() < 1e-8,
                "{i}: {numeric} vs {}",
                grad[i]
            );
        }
        assert!(cross_slope_with_gradient(&left, &Point3::new(1.0, 2.0, 1.0)).is_none());
    }
}
