//! The excavator's bucket linkage in the stick's plane (issue 4).
//!
//! Everything is 2-D, in metres and radians, in the **stick frame**: origin anywhere on the
//! stick (usually the boom–stick pin), x along the stick from the boom pin towards the bucket
//! pin, y perpendicular to it, pointing to the side of the stick the bucket cylinder is on.
//! Angles are counterclockwise from +x.
//!
//! The pivots of a standard backhoe bucket linkage:
//!
//! - fixed on the stick: the bucket pin `B` (stick tip), the bucket-cylinder base `C0` and the
//!   side-link (guide-link) pivot `L0` near the tip;
//! - the bucket cylinder runs from `C0` to the joint `J`, where the side link `L0–J` and the
//!   bucket link `J–K` meet;
//! - `K` is the bucket link's pin on the bucket, which rotates about `B`.
//!
//! Solving a stroke takes two cosine-rule triangles:
//!
//! 1. the **cylinder triangle** `C0–L0–J` (sides `|C0 L0|`, side link, cylinder length) gives
//!    `J`;
//! 2. the four-bar `L0–J–K–B` (ground `L0–B`, input `L0–J`, coupler `J–K`, output `B–K`) is cut
//!    across its diagonal `J–B`; the **coupler triangle** `J–K–B` (sides `|J B|`, bucket link,
//!    `|B K|`) gives the direction of `B–K`, hence the bucket's.
//!
//! Each triangle closes in two mirror images; the branch is fixed (see [`LinkageDimensions::solve`])
//! rather than guessed per call, because a real linkage cannot jump between branches without
//! passing through a toggle (a flat triangle), and [`LinkageDimensions::validate`] refuses
//! geometries that reach one within the stroke.
//!
//! [`PotentiometerMap`] turns the raw potentiometer reading into a bucket angle by a calibrated
//! polynomial, for machines where the linkage dimensions are not known well enough.

use std::f64::consts::{PI, TAU};
use std::fmt;

use nalgebra::{DMatrix, DVector, Point2, Vector2};
use thiserror::Error;

/// Which of the linkage's two triangles an error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Triangle {
    /// `C0–L0–J`: cylinder base, side-link pivot, joint.
    Cylinder,
    /// `J–K–B`: joint, bucket-link pin on the bucket, bucket pin.
    Coupler,
}

impl fmt::Display for Triangle {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Triangle::Cylinder => f.write_str("cylinder triangle C0–L0–J"),
            Triangle::Coupler => f.write_str("coupler triangle J–K–B"),
        }
    }
}

/// Why a linkage cannot be validated or solved.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum LinkageError {
    #[error("linkage dimension `{field}` is not finite")]
    NonFinite { field: &'static str },
    #[error("linkage dimension `{field}` must be positive, got {value}")]
    NonPositive { field: &'static str, value: f64 },
    #[error("linkage pivots `{a}` and `{b}` coincide")]
    CoincidentPivots { a: &'static str, b: &'static str },
    #[error("cylinder stroke {stroke} m is outside 0..={max_stroke} m")]
    StrokeOutOfRange { stroke: f64, max_stroke: f64 },
    /// `sides` are, for the cylinder triangle, `[|C0 L0|, side_link, cylinder length]`; for
    /// the coupler triangle, `[|J B|, bucket_link, bucket_k_radius]`.
    #[error("the {triangle} cannot close at stroke {stroke} m (sides {sides:?} m)")]
    TriangleOpen {
        triangle: Triangle,
        stroke: f64,
        sides: [f64; 3],
    },
    #[error("bucket-frame point {index} is not finite")]
    NonFinitePoint { index: usize },
}

/// The linkage's dimensions. Points are in the stick frame, lengths in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkageDimensions {
    /// Bucket-cylinder base pin on the stick.
    pub c0: Point2<f64>,
    /// Side-link (guide-link) pivot on the stick.
    pub l0: Point2<f64>,
    /// Bucket pin (stick tip); the bucket frame's origin.
    pub b: Point2<f64>,
    /// `|L0 J|`.
    pub side_link: f64,
    /// `|J K|`.
    pub bucket_link: f64,
    /// `|B K|`.
    pub bucket_k_radius: f64,
    /// Direction of `B→K` in the bucket frame (whose +x is `B→teeth`), radians.
    pub k_offset: f64,
    /// Pin-to-pin cylinder length at zero stroke.
    pub cylinder_retracted: f64,
    /// Full stroke; the cylinder length runs over `cylinder_retracted ..= + max_stroke`.
    pub max_stroke: f64,
}

/// The linkage solved for one stroke.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkagePose {
    /// Joint of cylinder rod, side link and bucket link, stick frame.
    pub joint_j: Point2<f64>,
    /// Bucket-link pin on the bucket, stick frame.
    pub pin_k: Point2<f64>,
    /// Direction of the bucket axis `B→teeth` in the stick frame, in `[-3π/2, π/2)`.
    ///
    /// The wrap sits at +y (teeth pointing straight back into the linkage), where no bucket can
    /// point, so the angle is continuous over the whole stroke.
    pub bucket_angle: f64,
}

/// Lower end of the bucket-angle range; see [`LinkagePose::bucket_angle`].
const BUCKET_ANGLE_MIN: f64 = -1.5 * PI;

/// Angle between the sides `a` and `b` of a triangle whose third side is `opposite`, or `None`
/// if the triangle cannot close or is flat (a toggle, where the angle's derivative blows up).
fn cosine_rule_angle(a: f64, b: f64, opposite: f64) -> Option<f64> {
    let cos = (a * a + b * b - opposite * opposite) / (2.0 * a * b);
    // Written so that NaN also fails.
    (cos.abs() < 1.0).then(|| cos.acos())
}

/// `v` rotated counterclockwise by `angle`.
fn rotate(v: Vector2<f64>, angle: f64) -> Vector2<f64> {
    let (s, c) = angle.sin_cos();
    Vector2::new(c * v.x - s * v.y, s * v.x + c * v.y)
}

/// z component of the 2-D cross product.
fn cross(a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

fn wrap_bucket_angle(angle: f64) -> f64 {
    (angle - BUCKET_ANGLE_MIN).rem_euclid(TAU) + BUCKET_ANGLE_MIN
}

/// Intermediate results of a solve, kept for the derivative.
struct Solution {
    /// Angle at `L0` in the cylinder triangle.
    alpha: f64,
    /// Unit vector `L0→J`.
    w: Vector2<f64>,
    j: Point2<f64>,
    /// Angle at `B` in the coupler triangle.
    beta: f64,
    k: Point2<f64>,
    cylinder: f64,
}

impl LinkageDimensions {
    /// Cylinder pin-to-pin length at `stroke` (not range-checked).
    pub fn cylinder_length(&self, stroke: f64) -> f64 {
        self.cylinder_retracted + stroke
    }

    /// Checks that every dimension is finite, lengths are positive, and both triangles close
    /// (and stay away from a toggle) over the whole stroke range.
    pub fn validate(&self) -> Result<(), LinkageError> {
        self.validate_values()?;
        self.validate_cylinder_triangle()?;
        self.validate_coupler_triangle()
    }

    fn validate_values(&self) -> Result<(), LinkageError> {
        let points = [("c0", self.c0), ("l0", self.l0), ("b", self.b)];
        for (field, p) in points {
            if !(p.x.is_finite() && p.y.is_finite()) {
                return Err(LinkageError::NonFinite { field });
            }
        }
        if !self.k_offset.is_finite() {
            return Err(LinkageError::NonFinite { field: "k_offset" });
        }
        let lengths = [
            ("side_link", self.side_link),
            ("bucket_link", self.bucket_link),
            ("bucket_k_radius", self.bucket_k_radius),
            ("cylinder_retracted", self.cylinder_retracted),
            ("max_stroke", self.max_stroke),
        ];
        for (field, value) in lengths {
            if !value.is_finite() {
                return Err(LinkageError::NonFinite { field });
            }
            if value <= 0.0 {
                return Err(LinkageError::NonPositive { field, value });
            }
        }
        // Coincident ground pivots leave a triangle without a base direction.
        for (a, b, pa, pb) in [("c0", "l0", self.c0, self.l0), ("l0", "b", self.l0, self.b)] {
            if (pa - pb).norm() < 1e-9 {
                return Err(LinkageError::CoincidentPivots { a, b });
            }
        }
        Ok(())
    }

    /// The cylinder triangle closes on an interval of cylinder lengths, so checking both ends
    /// of the stroke covers it all.
    fn validate_cylinder_triangle(&self) -> Result<(), LinkageError> {
        for stroke in [0.0, self.max_stroke] {
            self.cylinder_angle(stroke)?;
        }
        Ok(())
    }

    /// The diagonal `|J B|` is not monotonic in the stroke, so besides both ends check where it
    /// is extremal: where `L0→J` is parallel to `L0–B`, if that happens within the stroke.
    fn validate_coupler_triangle(&self) -> Result<(), LinkageError> {
        let alpha_lo = self.cylinder_angle(0.0)?;
        let alpha_hi = self.cylinder_angle(self.max_stroke)?;
        let mut strokes = vec![0.0, self.max_stroke];
        let u = self.c0 - self.l0;
        let g = self.b - self.l0;
        let base = u.y.atan2(u.x);
        for target in [g.y.atan2(g.x), g.y.atan2(g.x) + PI] {
            // `L0→J` points at `base - alpha`.
            let alpha = (base - target).rem_euclid(TAU);
            if alpha > alpha_lo && alpha < alpha_hi {
                strokes.push(self.stroke_at_alpha(alpha));
            }
        }
        for stroke in strokes {
            let alpha = self.cylinder_angle(stroke.clamp(0.0, self.max_stroke))?;
            let j = self.joint(alpha).1;
            self.coupler_angle(j, stroke)?;
        }
        Ok(())
    }

    /// Inverse of the cylinder triangle: stroke at which the angle at `L0` is `alpha`.
    fn stroke_at_alpha(&self, alpha: f64) -> f64 {
        let d = (self.c0 - self.l0).norm();
        let s = self.side_link;
        (d * d + s * s - 2.0 * d * s * alpha.cos()).sqrt() - self.cylinder_retracted
    }

    fn check_stroke(&self, stroke: f64) -> Result<(), LinkageError> {
        // Written so that NaN is out of range too.
        if (0.0..=self.max_stroke).contains(&stroke) {
            Ok(())
        } else {
            Err(LinkageError::StrokeOutOfRange {
                stroke,
                max_stroke: self.max_stroke,
            })
        }
    }

    /// Angle at `L0` of the cylinder triangle.
    fn cylinder_angle(&self, stroke: f64) -> Result<f64, LinkageError> {
        let d = (self.c0 - self.l0).norm();
        let l = self.cylinder_length(stroke);
        cosine_rule_angle(d, self.side_link, l).ok_or(LinkageError::TriangleOpen {
            triangle: Triangle::Cylinder,
            stroke,
            sides: [d, self.side_link, l],
        })
    }

    /// Unit `L0→J` and `J` for the cylinder-triangle angle `alpha`.
    ///
    /// Branch: `L0→C0` turned *clockwise* by `alpha`, which puts `J` on the left of the
    /// directed line `C0→L0` — the cylinder's side of the stick, away from its body.
    fn joint(&self, alpha: f64) -> (Vector2<f64>, Point2<f64>) {
        let w = rotate((self.c0 - self.l0).normalize(), -alpha);
        (w, self.l0 + self.side_link * w)
    }

    /// Angle at `B` of the coupler triangle for the joint at `j`.
    fn coupler_angle(&self, j: Point2<f64>, stroke: f64) -> Result<f64, LinkageError> {
        let e = (j - self.b).norm();
        cosine_rule_angle(e, self.bucket_k_radius, self.bucket_link).ok_or(
            LinkageError::TriangleOpen {
                triangle: Triangle::Coupler,
                stroke,
                sides: [e, self.bucket_link, self.bucket_k_radius],
            },
        )
    }

    fn solve_inner(&self, stroke: f64) -> Result<Solution, LinkageError> {
        self.check_stroke(stroke)?;
        let alpha = self.cylinder_angle(stroke)?;
        let (w, j) = self.joint(alpha);
        let beta = self.coupler_angle(j, stroke)?;
        // Branch: `B→J` turned *clockwise* by `beta`, so `K` is on the right of the directed
        // diagonal `B→J`; with `L0` behind `B` on the stick that is the side opposite `L0`,
        // i.e. the open (uncrossed) four-bar every backhoe uses.
        let k = self.b + self.bucket_k_radius * rotate((j - self.b).normalize(), -beta);
        Ok(Solution {
            alpha,
            w,
            j,
            beta,
            k,
            cylinder: self.cylinder_length(stroke),
        })
    }

    fn bucket_angle_of(&self, k: Point2<f64>) -> f64 {
        let bk = k - self.b;
        wrap_bucket_angle(bk.y.atan2(bk.x) - self.k_offset)
    }

    /// Solves the linkage at `stroke` (metres, `0 ..= max_stroke`).
    ///
    /// Does not run [`validate`](Self::validate) (it is cheap, but a loop over strokes should
    /// not repeat it); non-finite or impossible dimensions still end in an error, never in a
    /// NaN pose.
    pub fn solve(&self, stroke: f64) -> Result<LinkagePose, LinkageError> {
        let sol = self.solve_inner(stroke)?;
        Ok(LinkagePose {
            joint_j: sol.j,
            pin_k: sol.k,
            bucket_angle: self.bucket_angle_of(sol.k),
        })
    }

    /// Analytic d(bucket angle)/d(stroke), radians per metre, for propagating the stroke
    /// sensor's noise to the bucket angle (σ_angle ≈ |derivative| · σ_stroke).
    pub fn bucket_angle_derivative(&self, stroke: f64) -> Result<f64, LinkageError> {
        let sol = self.solve_inner(stroke)?;
        let d = (self.c0 - self.l0).norm();
        let (s, c, r) = (self.side_link, self.bucket_link, self.bucket_k_radius);

        // Cylinder triangle: cos α = (d² + s² − l²) / (2 d s), so dα/dl = l / (d s sin α);
        // J = L0 + s·R(−α)·û moves along −perp(w) as α grows.
        let dalpha = sol.cylinder / (d * s * sol.alpha.sin());
        let dj = s * dalpha * Vector2::new(sol.w.y, -sol.w.x);

        // Diagonal v = J − B: its direction θ and length e.
        let v = sol.j - self.b;
        let e2 = v.norm_squared();
        let dtheta = cross(v, dj) / e2;
        let de = v.dot(&dj) / e2.sqrt();

        // Coupler triangle: cos β = (e² + r² − c²) / (2 e r), so
        // dβ/de = −(e² − r² + c²) / (2 e² r sin β).
        let dbeta_de = -(e2 - r * r + c * c) / (2.0 * e2 * r * sol.beta.sin());

        // Bucket angle = θ − β − k_offset.
        Ok(dtheta - dbeta_de * de)
    }

    /// Maps points given in the bucket frame (origin `B`, +x along `B→teeth`) to the stick
    /// frame at `stroke`.
    pub fn teeth(
        &self,
        stroke: f64,
        teeth_in_bucket: &[Point2<f64>],
    ) -> Result<Vec<Point2<f64>>, LinkageError> {
        if let Some(index) = teeth_in_bucket
            .iter()
            .position(|p| !(p.x.is_finite() && p.y.is_finite()))
        {
            return Err(LinkageError::NonFinitePoint { index });
        }
        let angle = self.solve(stroke)?.bucket_angle;
        Ok(teeth_in_bucket
            .iter()
            .map(|p| self.b + rotate(p.coords, angle))
            .collect())
    }
}

/// Why a potentiometer calibration cannot be fitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum CalibrationError {
    #[error("polynomial degree {degree} is outside 1..=5")]
    DegreeOutOfRange { degree: usize },
    #[error("a degree-{degree} fit needs at least {needed} samples, got {got}")]
    TooFewPoints {
        degree: usize,
        needed: usize,
        got: usize,
    },
    #[error("calibration sample {index} is not finite")]
    NonFinite { index: usize },
    #[error(
        "the readings determine only {rank} of the {needed} coefficients of a degree-{degree} \
         fit; calibrate over more distinct readings"
    )]
    Degenerate {
        degree: usize,
        rank: usize,
        needed: usize,
    },
}

/// Calibrated map from a potentiometer reading (volts or counts) to bucket angle (radians): a
/// least-squares polynomial.
///
/// The polynomial is in the reading normalised to `[-1, 1]` over the calibration range, which
/// keeps the fit well conditioned for raw counts in the thousands and degree 5. Outside that
/// range it extrapolates; [`reading_range`](Self::reading_range) tells where it was fitted.
#[derive(Debug, Clone, PartialEq)]
pub struct PotentiometerMap {
    centre: f64,
    half_span: f64,
    /// Ascending powers of the normalised reading.
    coefficients: Vec<f64>,
    residual_rms: f64,
    reading_range: (f64, f64),
}

/// Singular values below this fraction of the largest count as zero.
const RANK_TOLERANCE: f64 = 1e-10;

impl PotentiometerMap {
    /// Fits `angle = p(reading)` of `degree` (1–5) to `(reading, angle)` samples.
    pub fn fit(samples: &[(f64, f64)], degree: usize) -> Result<Self, CalibrationError> {
        if !(1..=5).contains(&degree) {
            return Err(CalibrationError::DegreeOutOfRange { degree });
        }
        let needed = degree + 1;
        if samples.len() < needed {
            return Err(CalibrationError::TooFewPoints {
                degree,
                needed,
                got: samples.len(),
            });
        }
        if let Some(index) = samples
            .iter()
            .position(|(x, y)| !(x.is_finite() && y.is_finite()))
        {
            return Err(CalibrationError::NonFinite { index });
        }
        let (lo, hi) = samples
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(x, _)| {
                (lo.min(x), hi.max(x))
            });
        let centre = 0.5 * (lo + hi);
        // All readings equal: keep the scale finite and let the rank check refuse it.
        let half_span = if hi > lo { 0.5 * (hi - lo) } else { 1.0 };

        let design = DMatrix::from_fn(samples.len(), needed, |i, p| {
            ((samples[i].0 - centre) / half_span).powi(p as i32)
        });
        let angles = DVector::from_iterator(samples.len(), samples.iter().map(|s| s.1));
        let svd = design.clone().svd(true, true);
        let eps = RANK_TOLERANCE * svd.singular_values.max();
        let rank = svd.rank(eps);
        if rank < needed {
            return Err(CalibrationError::Degenerate {
                degree,
                rank,
                needed,
            });
        }
        let coefficients = svd
            .solve(&angles, eps)
            .expect("SVD was computed with U and V");
        let residuals = &design * &coefficients - &angles;
        let residual_rms = (residuals.norm_squared() / samples.len() as f64).sqrt();
        Ok(Self {
            centre,
            half_span,
            coefficients: coefficients.iter().copied().collect(),
            residual_rms,
            reading_range: (lo, hi),
        })
    }

    /// Polynomial and its derivative in the normalised reading, by Horner's rule.
    fn eval_normalised(&self, t: f64) -> (f64, f64) {
        self.coefficients
            .iter()
            .rev()
            .fold((0.0, 0.0), |(p, dp), &c| (p * t + c, dp * t + p))
    }

    fn normalise(&self, reading: f64) -> f64 {
        (reading - self.centre) / self.half_span
    }

    /// Bucket angle (radians) at `reading`.
    pub fn angle(&self, reading: f64) -> f64 {
        self.eval_normalised(self.normalise(reading)).0
    }

    /// d(angle)/d(reading), radians per reading unit, for propagating the reading's noise.
    pub fn angle_derivative(&self, reading: f64) -> f64 {
        self.eval_normalised(self.normalise(reading)).1 / self.half_span
    }

    /// Root-mean-square of the fit's residuals over the calibration samples, radians.
    pub fn residual_rms(&self) -> f64 {
        self.residual_rms
    }

    /// The polynomial's coefficients, ascending powers of the normalised reading
    /// `t = (reading − centre) / half_span`, where centre and half-span are the middle and the
    /// half-width of [`reading_range`](Self::reading_range): what a calibration file stores.
    pub fn normalised_coefficients(&self) -> &[f64] {
        &self.coefficients
    }

    pub fn degree(&self) -> usize {
        self.coefficients.len() - 1
    }

    /// Smallest and largest calibration reading.
    pub fn reading_range(&self) -> (f64, f64) {
        self.reading_range
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 20-t class backhoe (CAT 320 / PC200 proportions), stick frame with the boom–stick pin
    /// at the origin and a 2.9 m stick:
    /// - cylinder base 0.43 m along and 0.51 m above the stick line, near the boom pin;
    /// - side-link pivot 0.36 m behind the bucket pin, 0.10 m to the cylinder side;
    /// - side link 0.68 m, bucket link 0.74 m, `|B K|` 0.31 m;
    /// - `K` at 150° in the bucket frame (behind and above the bucket pin, teeth at 0°);
    /// - cylinder 1.52 m retracted, 1.03 m stroke.
    fn excavator_20t() -> LinkageDimensions {
        LinkageDimensions {
            c0: Point2::new(0.43, 0.51),
            l0: Point2::new(2.54, 0.10),
            b: Point2::new(2.90, 0.0),
            side_link: 0.68,
            bucket_link: 0.74,
            bucket_k_radius: 0.31,
            k_offset: 150f64.to_radians(),
            cylinder_retracted: 1.52,
            max_stroke: 1.03,
        }
    }

    fn strokes(dims: &LinkageDimensions, n: usize) -> impl Iterator<Item = f64> + '_ {
        (0..=n).map(move |i| dims.max_stroke * i as f64 / n as f64)
    }

    /// Both intersections of the circles (centre `p`, radius `rp`) and (centre `q`, radius
    /// `rq`) — the textbook chord construction, independent of the cosine-rule angles.
    fn circle_intersections(p: Point2<f64>, rp: f64, q: Point2<f64>, rq: f64) -> [Point2<f64>; 2] {
        let pq = q - p;
        let d = pq.norm();
        let a = (d * d + rp * rp - rq * rq) / (2.0 * d);
        let h = (rp * rp - a * a).sqrt();
        let foot = p + pq * (a / d);
        let perp = Vector2::new(-pq.y, pq.x) / d;
        [foot + h * perp, foot - h * perp]
    }

    fn angle_difference(a: f64, b: f64) -> f64 {
        (a - b + PI).rem_euclid(TAU) - PI
    }

    #[test]
    fn realistic_geometry_validates() {
        excavator_20t().validate().unwrap();
    }

    #[test]
    fn four_bar_matches_direct_construction() {
        let dims = excavator_20t();
        let mut worst: f64 = 0.0;
        for stroke in strokes(&dims, 200) {
            let pose = dims.solve(stroke).unwrap();
            let l = dims.cylinder_length(stroke);

            // J: circles about C0 (cylinder) and L0 (side link), the one left of C0→L0.
            let j = circle_intersections(dims.c0, l, dims.l0, dims.side_link)
                .into_iter()
                .find(|j| cross(dims.l0 - dims.c0, j - dims.c0) > 0.0)
                .unwrap();
            // K: circles about J (bucket link) and B (|B K|), the one right of B→J.
            let k = circle_intersections(j, dims.bucket_link, dims.b, dims.bucket_k_radius)
                .into_iter()
                .find(|k| cross(j - dims.b, k - dims.b) < 0.0)
                .unwrap();
            let bk = k - dims.b;
            let angle = bk.y.atan2(bk.x) - dims.k_offset;

            let lengths = [
                ((pose.joint_j - dims.c0).norm() - l),
                ((pose.joint_j - dims.l0).norm() - dims.side_link),
                ((pose.pin_k - pose.joint_j).norm() - dims.bucket_link),
                ((pose.pin_k - dims.b).norm() - dims.bucket_k_radius),
            ];
            let deviations = [
                (pose.joint_j - j).norm(),
                (pose.pin_k - k).norm(),
                angle_difference(pose.bucket_angle, angle),
            ];
            for dev in lengths.into_iter().chain(deviations) {
                worst = worst.max(dev.abs());
            }
        }
        println!("max deviation from the direct construction: {worst:.3e}");
        assert!(worst < 1e-9, "worst deviation {worst:e}");
    }

    #[test]
    fn derivative_matches_finite_differences() {
        let dims = excavator_20t();
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for stroke in strokes(&dims, 100) {
            let stroke = stroke.clamp(h, dims.max_stroke - h);
            let analytic = dims.bucket_angle_derivative(stroke).unwrap();
            let numeric = (dims.solve(stroke + h).unwrap().bucket_angle
                - dims.solve(stroke - h).unwrap().bucket_angle)
                / (2.0 * h);
            worst = worst.max((analytic - numeric).abs() / analytic.abs());
        }
        println!("max relative derivative error vs central differences: {worst:.3e}");
        assert!(worst < 1e-6, "worst relative error {worst:e}");
    }

    #[test]
    fn bucket_curls_monotonically_over_a_plausible_range() {
        let dims = excavator_20t();
        let angles: Vec<f64> = strokes(&dims, 400)
            .map(|s| dims.solve(s).unwrap().bucket_angle)
            .collect();
        // Curling turns the teeth from along the stick, through the side away from the cylinder,
        // back towards the boom: clockwise, so the angle falls as the cylinder extends.
        for pair in angles.windows(2) {
            assert!(pair[1] < pair[0], "not monotonic: {pair:?}");
        }
        for stroke in strokes(&dims, 100) {
            assert!(dims.bucket_angle_derivative(stroke).unwrap() < 0.0);
        }
        let total = (angles[0] - angles[angles.len() - 1]).to_degrees();
        println!(
            "bucket angle {:.1}° → {:.1}°, total rotation {total:.1}°",
            angles[0].to_degrees(),
            angles[angles.len() - 1].to_degrees()
        );
        assert!((150.0..=190.0).contains(&total), "total rotation {total}°");
    }

    #[test]
    fn teeth_follow_the_bucket() {
        let dims = excavator_20t();
        let stroke = 0.4;
        let pose = dims.solve(stroke).unwrap();
        let k_in_bucket = Point2::new(
            dims.bucket_k_radius * dims.k_offset.cos(),
            dims.bucket_k_radius * dims.k_offset.sin(),
        );
        let tip = Point2::new(1.45, 0.0);
        let mapped = dims.teeth(stroke, &[k_in_bucket, tip]).unwrap();
        assert!((mapped[0] - pose.pin_k).norm() < 1e-12);
        let bt = mapped[1] - dims.b;
        assert!((bt.norm() - 1.45).abs() < 1e-12);
        assert!(angle_difference(bt.y.atan2(bt.x), pose.bucket_angle).abs() < 1e-12);
        assert_eq!(
            dims.teeth(stroke, &[tip, Point2::new(f64::NAN, 0.0)]),
            Err(LinkageError::NonFinitePoint { index: 1 })
        );
    }

    #[test]
    fn stroke_out_of_range_is_refused() {
        let dims = excavator_20t();
        for stroke in [-0.01, dims.max_stroke + 0.01, f64::NAN] {
            assert!(matches!(
                dims.solve(stroke),
                Err(LinkageError::StrokeOutOfRange { .. })
            ));
            assert!(dims.bucket_angle_derivative(stroke).is_err());
        }
        assert!(dims.solve(0.0).is_ok());
        assert!(dims.solve(dims.max_stroke).is_ok());
    }

    #[test]
    fn impossible_geometry_names_the_triangle() {
        let short_side = LinkageDimensions {
            side_link: 0.2,
            ..excavator_20t()
        };
        let err = short_side.validate().unwrap_err();
        assert!(matches!(
            err,
            LinkageError::TriangleOpen {
                triangle: Triangle::Cylinder,
                ..
            }
        ));
        assert!(
            err.to_string().contains("cylinder triangle C0–L0–J"),
            "{err}"
        );
        println!("{err}");
        assert!(matches!(
            short_side.solve(0.0),
            Err(LinkageError::TriangleOpen {
                triangle: Triangle::Cylinder,
                ..
            })
        ));

        let short_coupler = LinkageDimensions {
            bucket_link: 0.3,
            ..excavator_20t()
        };
        let err = short_coupler.validate().unwrap_err();
        assert!(
            matches!(
                err,
                LinkageError::TriangleOpen {
                    triangle: Triangle::Coupler,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("coupler triangle J–K–B"), "{err}");
    }

    #[test]
    fn bad_values_name_the_field() {
        let nan_c0 = LinkageDimensions {
            c0: Point2::new(f64::NAN, 0.5),
            ..excavator_20t()
        };
        assert_eq!(
            nan_c0.validate(),
            Err(LinkageError::NonFinite { field: "c0" })
        );
        assert!(nan_c0.solve(0.5).is_err());
        let zero_link = LinkageDimensions {
            bucket_link: 0.0,
            ..excavator_20t()
        };
        assert_eq!(
            zero_link.validate(),
            Err(LinkageError::NonPositive {
                field: "bucket_link",
                value: 0.0
            })
        );
        let coincident = LinkageDimensions {
            l0: Point2::new(2.90, 0.0),
            ..excavator_20t()
        };
        assert_eq!(
            coincident.validate(),
            Err(LinkageError::CoincidentPivots { a: "l0", b: "b" })
        );
    }

    /// `validate` against brute force on perturbed geometries: a valid linkage solves at every
    /// sampled stroke, and a triangle error's stroke really fails (so the interior extreme of
    /// the diagonal `|J B|` is found, not only the stroke ends).
    #[test]
    fn validate_agrees_with_dense_solving() {
        let mut rng = Lcg(7);
        let (mut valid, mut interior_failures) = (0, 0);
        for _ in 0..2000 {
            let base = excavator_20t();
            let dims = LinkageDimensions {
                l0: base.l0 + Vector2::new(0.15, 0.1) * rng.next_signed(),
                side_link: base.side_link + 0.2 * rng.next_signed(),
                bucket_link: base.bucket_link + 0.3 * rng.next_signed(),
                bucket_k_radius: base.bucket_k_radius + 0.1 * rng.next_signed(),
                cylinder_retracted: base.cylinder_retracted + 0.2 * rng.next_signed(),
                ..base
            };
            match dims.validate() {
                Ok(()) => {
                    valid += 1;
                    for stroke in strokes(&dims, 500) {
                        dims.solve(stroke).unwrap();
                    }
                }
                Err(LinkageError::TriangleOpen { stroke, .. }) => {
                    assert!(dims.solve(stroke).is_err(), "{dims:?} at {stroke}");
                    if stroke > 0.0 && stroke < dims.max_stroke {
                        interior_failures += 1;
                    }
                }
                Err(other) => panic!("unexpected {other}"),
            }
        }
        println!("perturbed geometries: {valid} valid, {interior_failures} fail mid-stroke");
        assert!(valid > 0 && interior_failures > 0);
    }

    /// Small LCG (Knuth's MMIX constants): the crate has no `rand`, and a fixed seed keeps the
    /// test reproducible.
    struct Lcg(u64);

    impl Lcg {
        /// Uniform in `[-1, 1)`.
        fn next_signed(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }
    }

    #[test]
    fn potentiometer_map_recovers_a_cubic_within_the_noise() {
        // A 0.5–4.5 V potentiometer over a ~165° bucket, mildly nonlinear.
        let truth = |v: f64| 0.05 - 0.8 * v + 0.06 * v * v - 0.004 * v * v * v;
        let dtruth = |v: f64| -0.8 + 0.12 * v - 0.012 * v * v;
        let noise = 0.002; // rad, uniform ±
        let mut rng = Lcg(20_240_404);
        let samples: Vec<(f64, f64)> = (0..200)
            .map(|i| {
                let v = 0.5 + 4.0 * i as f64 / 199.0;
                (v, truth(v) + noise * rng.next_signed())
            })
            .collect();
        let map = PotentiometerMap::fit(&samples, 3).unwrap();
        assert_eq!(map.degree(), 3);
        assert_eq!(map.reading_range(), (0.5, 4.5));

        let (mut worst, mut worst_slope): (f64, f64) = (0.0, 0.0);
        for i in 0..=400 {
            let v = 0.5 + 4.0 * i as f64 / 400.0;
            worst = worst.max((map.angle(v) - truth(v)).abs());
            worst_slope = worst_slope.max((map.angle_derivative(v) - dtruth(v)).abs());
        }
        // Uniform ±a noise has σ = a/√3.
        let sigma = noise / 3f64.sqrt();
        println!(
            "cubic fit: residual RMS {:.3e} rad (noise σ {sigma:.3e}), max error {worst:.3e} rad, \
             max slope error {worst_slope:.3e} rad/V",
            map.residual_rms()
        );
        assert!(worst < noise / 2.0, "max error {worst}");
        assert!(worst_slope < noise, "max slope error {worst_slope}");
        assert!(
            (map.residual_rms() / sigma - 1.0).abs() < 0.2,
            "residual RMS {}",
            map.residual_rms()
        );
    }

    #[test]
    fn potentiometer_map_is_exact_on_exact_data_in_counts() {
        // Raw 12-bit counts: the normalisation keeps degree 5 well conditioned.
        let truth = |c: f64| 1.0 - 2e-3 * c + 1e-16 * c.powi(5);
        let samples: Vec<(f64, f64)> = (0..50)
            .map(|i| {
                let c = 200.0 + 3700.0 * i as f64 / 49.0;
                (c, truth(c))
            })
            .collect();
        let map = PotentiometerMap::fit(&samples, 5).unwrap();
        assert!(map.residual_rms() < 1e-12);
        assert!((map.angle(1234.5) - truth(1234.5)).abs() < 1e-10);
    }

    #[test]
    fn potentiometer_map_refuses_bad_input() {
        let line: Vec<(f64, f64)> = (0..4).map(|i| (i as f64, 2.0 * i as f64)).collect();
        assert_eq!(
            PotentiometerMap::fit(&line, 4),
            Err(CalibrationError::TooFewPoints {
                degree: 4,
                needed: 5,
                got: 4
            })
        );
        assert_eq!(
            PotentiometerMap::fit(&line, 0),
            Err(CalibrationError::DegreeOutOfRange { degree: 0 })
        );
        assert_eq!(
            PotentiometerMap::fit(&line, 6),
            Err(CalibrationError::DegreeOutOfRange { degree: 6 })
        );
        let mut bad = line.clone();
        bad[2].1 = f64::NAN;
        assert_eq!(
            PotentiometerMap::fit(&bad, 1),
            Err(CalibrationError::NonFinite { index: 2 })
        );
        bad[2] = (f64::INFINITY, 0.0);
        assert_eq!(
            PotentiometerMap::fit(&bad, 1),
            Err(CalibrationError::NonFinite { index: 2 })
        );
        // Enough samples but only two distinct readings cannot pin down a quadratic.
        let two_readings = [(1.0, 0.1), (1.0, 0.2), (2.0, 0.3), (2.0, 0.4)];
        assert!(matches!(
            PotentiometerMap::fit(&two_readings, 2),
            Err(CalibrationError::Degenerate { rank: 2, .. })
        ));
        let line_fit = PotentiometerMap::fit(&line, 1).unwrap();
        assert!((line_fit.angle_derivative(1.7) - 2.0).abs() < 1e-12);
    }
}
