//! What a recorded pixel sees of a blurred straight step, and where a recorded pixel lies in ideal
//! (undistorted) coordinates: the two pieces the pixel-direct edge fit
//! (`RefineSettings::pixel_model`) needs.
//!
//! Why: a camera records each pixel as the integral of the blurred image over the pixel's area,
//! and bilinear interpolation between pixels is a further, phase-dependent triangle filter. On
//! sharp images (blur σ ≈ 0.4 px) a fit of a pure error function to interpolated samples keeps a
//! phase-dependent corner error of 0.035–0.043 px RMS. Fitting the pixels themselves with the
//! error function averaged over each pixel's footprint removes both.

use nalgebra::{Matrix2, Point2, Vector2};

use crate::camera::CameraModel;
use crate::normal::{CUTOFF_SIGMAS, normal_cdf_pdf};

/// From this ratio of σ² to the footprint's a² + b² on, the footprint is taken by its first two
/// even cumulants (variance (a² + b²)/12 added to σ², fourth cumulant −(a⁴ + b⁴)/120 as the
/// Edgeworth term): one exponential instead of two to four, and within 2e-5 of the step
/// (measured against quadrature in the tests, the κ₆ term being the error).
const EXPANSION_RATIO: f64 = 1.0;

/// Below this fraction of σ the narrower of the two boxes is taken to second order (its variance)
/// rather than exactly: the exact form divides a second difference by a·b, which loses digits as
/// b → 0 (an edge along a pixel row), while the next term of the expansion is under
/// b⁴/1920·|F''''| ≤ 7e-7·σ/a of the contrast.
const NARROW_BOX_SIGMAS: f64 = 0.2;

/// A blurred unit step as a pixel records it: Φ((x + U)/σ) averaged over U = A + B, A and B
/// uniform of widths `a` and `b` — the pixel's unit square projected onto the step's normal (a
/// square's projection onto direction m is the sum of two uniforms of widths |m_x| and |m_y|).
/// [`StepKernel::eval`] returns (F, dF/dx, dF/d ln σ).
///
/// Exact, from the integrals of Φ: ∫Φ = Ψ(z) = zΦ + φ and ∫Ψ = Ψ₂(z) = ((z² + 1)Φ + zφ)/2, so
/// F = σ²/(ab)·[Ψ₂(z₁) − Ψ₂(z₂) − Ψ₂(z₃) + Ψ₂(z₄)] at z = (x ± a/2 ± b/2)/σ; with b small against
/// σ, F = F_a + b²/24·F_a'' with F_a the single box. Evaluated for x ≤ 0 only (and F(x) =
/// 1 − F(−x) beyond): there the Ψ's are small and the differences keep their digits, so the
/// error stays within a few 1e-6 of the step at every σ ≥ 0.05 (tested against quadrature).
/// When σ is as wide as the footprint (`EXPANSION_RATIO`), the Edgeworth expansion instead.
///
/// The constants are taken once per σ and footprint: a window's pixels share one footprint
/// (exactly, without distortion), and the fit evaluates three steps at each of them every pass.
#[derive(Debug, Clone, Copy)]
pub(crate) struct StepKernel {
    /// The footprint's widths as given, to tell whether a pixel shares them.
    pub(crate) widths: (f64, f64),
    /// Beyond this |x| the step is 0 or 1.
    reach: f64,
    form: Form,
}

#[derive(Debug, Clone, Copy)]
enum Form {
    /// No footprint: Φ(x/σ).
    Plain { inv_sigma: f64 },
    /// The Edgeworth series: 1/σₑ, K, and d ln σₑ / d ln σ.
    Expanded {
        inv_sigma_e: f64,
        k: f64,
        ratio: f64,
    },
    /// One box of width a exactly, the narrow one (w = b²/24) to second order.
    Narrow {
        half_a: f64,
        sigma: f64,
        inv_sigma: f64,
        inv_a: f64,
        w: f64,
    },
    /// Both boxes exactly: half-widths h1 = (a + b)/2, h2 = (a − b)/2, and k = σ/(ab).
    Exact {
        h1: f64,
        h2: f64,
        sigma: f64,
        inv_sigma: f64,
        k: f64,
    },
}

impl StepKernel {
    pub(crate) fn new(sigma: f64, a: f64, b: f64) -> Self {
        let widths = (a, b);
        let (a, b) = if a >= b { (a, b) } else { (b, a) };
        let reach = 0.5 * (a + b) + CUTOFF_SIGMAS * sigma;
        let (a2, b2) = (a * a, b * b);
        let form = if a < 1e-9 {
            Form::Plain {
                inv_sigma: 1.0 / sigma,
            }
        } else if sigma * sigma >= EXPANSION_RATIO * (a2 + b2) {
            let sigma_e2 = sigma * sigma + (a2 + b2) / 12.0;
            Form::Expanded {
                inv_sigma_e: 1.0 / sigma_e2.sqrt(),
                k: -(a2 * a2 + b2 * b2) / (120.0 * 24.0 * sigma_e2 * sigma_e2),
                ratio: sigma * sigma / sigma_e2,
            }
        } else if b < NARROW_BOX_SIGMAS * sigma {
            Form::Narrow {
                half_a: 0.5 * a,
                sigma,
                inv_sigma: 1.0 / sigma,
                inv_a: 1.0 / a,
                w: b2 / 24.0,
            }
        } else {
            Form::Exact {
                h1: 0.5 * (a + b),
                h2: 0.5 * (a - b),
                sigma,
                inv_sigma: 1.0 / sigma,
                k: sigma / (a * b),
            }
        };
        StepKernel {
            widths,
            reach,
            form,
        }
    }

    /// Beyond this |x| the step is 0 or 1.
    pub(crate) fn reach(&self) -> f64 {
        self.reach
    }

    /// A bound on |d⁴F/dx⁴|: Φ's own at σ or σₑ (|φ‴| ≤ 0.56, with room for the Edgeworth
    /// term), and for the boxes the difference of φ's derivatives at their ends (|φ″| ≤ 0.4,
    /// |φ′| ≤ 0.242) over the boxes' widths. What a table of F needs to choose its spacing
    /// ([`crate::step_table::StepTable`]).
    pub(crate) fn fourth_derivative_bound(&self) -> f64 {
        match self.form {
            Form::Plain { inv_sigma } => inv_sigma.powi(4),
            Form::Expanded { inv_sigma_e, .. } => inv_sigma_e.powi(4),
            // (φ″(z₊) − φ″(z₋))/(aσ³).
            Form::Narrow {
                inv_sigma, inv_a, ..
            } => 0.8 * inv_a * inv_sigma.powi(3),
            // Σ ±φ′(zₖ)/(abσ²) over the four ends, and k = σ/(ab).
            Form::Exact { inv_sigma, k, .. } => k * inv_sigma.powi(3),
        }
    }

    /// (F, dF/dx, dF/d ln σ) at x.
    pub(crate) fn eval(&self, x: f64) -> (f64, f64, f64) {
        if x.abs() > self.reach {
            return (if x > 0.0 { 1.0 } else { 0.0 }, 0.0, 0.0);
        }
        match self.form {
            Form::Plain { inv_sigma } => {
                let z = x * inv_sigma;
                let (c, f) = normal_cdf_pdf(z);
                (c, f * inv_sigma, -z * f)
            }
            Form::Expanded {
                inv_sigma_e,
                k,
                ratio,
            } => expanded(x, inv_sigma_e, k, ratio),
            Form::Narrow {
                half_a,
                sigma,
                inv_sigma,
                inv_a,
                w,
            } => mirrored(x, |x| narrow(x, half_a, sigma, inv_sigma, inv_a, w)),
            Form::Exact {
                h1,
                h2,
                sigma,
                inv_sigma,
                k,
            } => mirrored(x, |x| exact(x, h1, h2, sigma, inv_sigma, k)),
        }
    }
}

/// The exact forms are evaluated for x ≤ 0, and F(x) = 1 − F(−x) beyond (see [`StepKernel`]).
fn mirrored(x: f64, left: impl Fn(f64) -> (f64, f64, f64)) -> (f64, f64, f64) {
    if x > 0.0 {
        let (f, dx, ds) = left(-x);
        (1.0 - f, dx, -ds)
    } else {
        left(x)
    }
}

/// F = Φ(z) + K·(3z − z³)·φ(z), z = x/σₑ, σₑ² = σ² + (a² + b²)/12, K = κ₄/(24σₑ⁴) with
/// κ₄ = −(a⁴ + b⁴)/120: the fourth-order Edgeworth series of the blurred step seen through the
/// footprint (Φ⁽⁴⁾ = φ''' = (3z − z³)φ). `ratio` is d ln σₑ / d ln σ = σ²/σₑ².
fn expanded(x: f64, inv_sigma_e: f64, k: f64, ratio: f64) -> (f64, f64, f64) {
    let z = x * inv_sigma_e;
    let z2 = z * z;
    let (c, f) = normal_cdf_pdf(z);
    let poly = z * (3.0 - z2);
    let value = c + k * poly * f;
    // dF/dz = φ + K(z⁴ − 6z² + 3)φ; dF/d ln σₑ = −z·dF/dz − 4K(3z − z³)φ (K ∝ σₑ⁻⁴).
    let d_z = f * (1.0 + k * (z2 * z2 - 6.0 * z2 + 3.0));
    let d_ln_sigma_e = -z * d_z - 4.0 * k * poly * f;
    (value, d_z * inv_sigma_e, d_ln_sigma_e * ratio)
}

/// The box of width a = 2·`half_a` exactly, the narrow one to second order: F_a + b²/24·F_a'',
/// F_a = (σ/a)[Ψ(z₊) − Ψ(z₋)], F_a'' = (φ(z₊) − φ(z₋))/(aσ).
fn narrow(x: f64, half_a: f64, sigma: f64, inv_sigma: f64, inv_a: f64, w: f64) -> (f64, f64, f64) {
    let (zp, zm) = ((x + half_a) * inv_sigma, (x - half_a) * inv_sigma);
    let ((cp, fp), (cm, fm)) = (normal_cdf_pdf(zp), normal_cdf_pdf(zm));
    let psi = |z: f64, c: f64, f: f64| z * c + f;
    let k = sigma * inv_a;
    let f = k * (psi(zp, cp, fp) - psi(zm, cm, fm));
    let dx = (cp - cm) * inv_a;
    let ds = k * (fp - fm);
    let q = inv_a * inv_sigma;
    let second = (fp - fm) * q;
    let second_dx = (-zp * fp + zm * fm) * q * inv_sigma;
    let second_ds = (-(fp - fm) + zp * zp * fp - zm * zm * fm) * q;
    (f + w * second, dx + w * second_dx, ds + w * second_ds)
}

/// Both boxes exactly: σ²/(ab)·[Ψ₂(z₁) − Ψ₂(z₂) − Ψ₂(z₃) + Ψ₂(z₄)], with dF/dx from the Ψ's
/// and dF/d ln σ from the Φ's at the same points (2Ψ₂ − zΨ = Φ).
fn exact(x: f64, h1: f64, h2: f64, sigma: f64, inv_sigma: f64, k: f64) -> (f64, f64, f64) {
    let mut f = 0.0;
    let mut dx = 0.0;
    let mut ds = 0.0;
    for (offset, sign) in [(h1, 1.0), (h2, -1.0), (-h2, -1.0), (-h1, 1.0)] {
        let z = (x + offset) * inv_sigma;
        let (c, p) = normal_cdf_pdf(z);
        let psi = z * c + p;
        let psi2 = 0.5 * ((z * z + 1.0) * c + z * p);
        f += sign * psi2;
        dx += sign * psi;
        ds += sign * c;
    }
    (k * sigma * f, k * dx, k * sigma * ds)
}

/// The widths (|m_x|, |m_y|) of the boxes whose sum is a recorded pixel's unit square projected,
/// in ideal pixels, onto ideal direction `direction`, where `to_ideal` is d(ideal)/d(recorded)
/// at the pixel: m = to_idealᵀ·direction.
pub(crate) fn footprint_widths(to_ideal: &Matrix2<f64>, direction: &Vector2<f64>) -> (f64, f64) {
    let m = to_ideal.transpose() * direction;
    (m.x.abs(), m.y.abs())
}

/// Maps recorded pixels near one stretch of ideal coordinates (an edge's window) to ideal pixels,
/// cheaply: `CameraModel::undistort_pixel` runs Newton's method with a fresh Jacobian each step,
/// for every pixel. Here the Jacobian of the forward map (ideal → recorded, a polynomial) is
/// taken once per anchor, anchors every `ANCHOR_SPACING_PX` along the edge; a pixel starts from
/// its nearest anchor's affine map and is corrected by chord steps with that anchor's inverse
/// Jacobian until the forward map returns the pixel to `TOLERANCE_PX`. Without distortion the map
/// is the identity and costs nothing.
pub(crate) struct RecordedToIdeal<'a> {
    camera: &'a CameraModel,
    /// Row-major: `across` anchors per position along the edge. Empty without distortion.
    anchors: Vec<Anchor>,
    across: usize,
    origin: Point2<f64>,
    along: Vector2<f64>,
    normal: Vector2<f64>,
    /// Anchor spacing along and across the edge, and the first anchor's offset across it.
    step_t: f64,
    step_s: f64,
    s_from: f64,
}

struct Anchor {
    ideal: Point2<f64>,
    recorded: Point2<f64>,
    /// d(ideal)/d(recorded) at the anchor.
    to_ideal: Matrix2<f64>,
}

/// At most this far apart along and across the edge: no pixel is more than ~3 px from its anchor,
/// where the Jacobian has changed by a few tenths of a percent on a strongly distorted wide lens.
const ANCHOR_SPACING_PX: f64 = 6.0;
/// Chord steps until the forward map puts the ideal point back on the pixel within this: a
/// thousand times tighter than the 1e-3 px the fit needs.
const TOLERANCE_PX: f64 = 1e-6;
const MAX_CHORD_STEPS: usize = 12;

impl<'a> RecordedToIdeal<'a> {
    /// Anchors over the ideal band from `origin`, `length` pixels along `along` (unit) and from
    /// `s_from` to `s_to` along `normal` (unit).
    pub(crate) fn new(
        camera: &'a CameraModel,
        origin: Point2<f64>,
        (along, normal): (Vector2<f64>, Vector2<f64>),
        length: f64,
        (s_from, s_to): (f64, f64),
    ) -> Option<Self> {
        let n_t = (length / ANCHOR_SPACING_PX).ceil().max(1.0) as usize;
        let n_s = ((s_to - s_from) / ANCHOR_SPACING_PX).ceil().max(1.0) as usize;
        let (step_t, step_s) = (length / n_t as f64, (s_to - s_from) / n_s as f64);
        let mut anchors = Vec::new();
        if !camera.distortion.is_zero() {
            anchors.reserve_exact((n_t + 1) * (n_s + 1));
            for (i, j) in (0..=n_t).flat_map(|i| (0..=n_s).map(move |j| (i, j))) {
                let ideal =
                    origin + along * (step_t * i as f64) + normal * (s_from + step_s * j as f64);
                let recorded = forward(camera, &ideal);
                const H: f64 = 1e-2;
                let dx = (forward(camera, &(ideal + Vector2::new(H, 0.0)))
                    - forward(camera, &(ideal - Vector2::new(H, 0.0))))
                    / (2.0 * H);
                let dy = (forward(camera, &(ideal + Vector2::new(0.0, H)))
                    - forward(camera, &(ideal - Vector2::new(0.0, H))))
                    / (2.0 * H);
                let to_ideal = Matrix2::from_columns(&[dx, dy]).try_inverse()?;
                if !(recorded.coords.iter().all(|v| v.is_finite())
                    && to_ideal.iter().all(|v| v.is_finite()))
                {
                    return None;
                }
                anchors.push(Anchor {
                    ideal,
                    recorded,
                    to_ideal,
                });
            }
        }
        Some(RecordedToIdeal {
            camera,
            anchors,
            across: n_s + 1,
            origin,
            along,
            normal,
            step_t,
            step_s,
            s_from,
        })
    }

    /// Where ideal point `ideal` is recorded.
    pub(crate) fn to_recorded(&self, ideal: &Point2<f64>) -> Point2<f64> {
        if self.anchors.is_empty() {
            *ideal
        } else {
            forward(self.camera, ideal)
        }
    }

    /// The ideal point recorded at `recorded`, and d(ideal)/d(recorded) there (its nearest
    /// anchor's: it only sets the pixel's footprint, whose error that leaves is measured in the
    /// tests). None if the chord steps do not converge.
    pub(crate) fn to_ideal(&self, recorded: &Point2<f64>) -> Option<(Point2<f64>, Matrix2<f64>)> {
        if self.anchors.is_empty() {
            return Some((*recorded, Matrix2::identity()));
        }
        let mid = &self.anchors[self.anchors.len() / 2];
        let rough = mid.ideal + mid.to_ideal * (recorded - mid.recorded);
        let nearest = |offset: f64, step: f64, count: usize| {
            (offset / step).round().clamp(0.0, (count - 1) as f64) as usize
        };
        let along_count = self.anchors.len() / self.across;
        let i = nearest(
            (rough - self.origin).dot(&self.along),
            self.step_t,
            along_count,
        );
        let j = nearest(
            (rough - self.origin).dot(&self.normal) - self.s_from,
            self.step_s,
            self.across,
        );
        let anchor = &self.anchors[i * self.across + j];
        let mut p = anchor.ideal + anchor.to_ideal * (recorded - anchor.recorded);
        for _ in 0..MAX_CHORD_STEPS {
            let r = forward(self.camera, &p) - recorded;
            if !r.iter().all(|v| v.is_finite()) {
                return None;
            }
            if r.norm() < TOLERANCE_PX {
                return Some((p, anchor.to_ideal));
            }
            p -= anchor.to_ideal * r;
        }
        None
    }
}

/// Ideal pixel → recorded pixel, as `Sampler::at` maps it.
fn forward(camera: &CameraModel, ideal: &Point2<f64>) -> Point2<f64> {
    let xn = camera.pixel_to_normalized(ideal);
    camera.normalized_to_pixel(&camera.distort(&xn))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Distortion;

    fn box_step(x: f64, sigma: f64, a: f64, b: f64) -> (f64, f64, f64) {
        StepKernel::new(sigma, a, b).eval(x)
    }

    /// F by midpoint quadrature of Φ (exact, libm) against the two boxes' trapezoidal density.
    fn box_step_quadrature(x: f64, sigma: f64, a: f64, b: f64) -> f64 {
        let (a, b) = if a >= b { (a, b) } else { (b, a) };
        let (outer, inner) = (0.5 * (a + b), 0.5 * (a - b));
        let density = |u: f64| {
            if u.abs() <= inner {
                1.0 / a
            } else {
                (outer - u.abs()) / (a * b)
            }
        };
        let n = 4000;
        let h = 2.0 * outer / n as f64;
        let mut sum = 0.0;
        for i in 0..n {
            let u = -outer + (i as f64 + 0.5) * h;
            let z = (x + u) / sigma;
            sum += 0.5 * libm::erfc(-z / std::f64::consts::SQRT_2) * density(u) * h;
        }
        sum
    }

    #[test]
    fn box_step_matches_quadrature() {
        let mut worst: f64 = 0.0;
        for &sigma in &[0.05, 0.2, 0.4, 1.0, 2.0, 4.0] {
            for &(a, b) in &[
                (1.0, 0.0),
                (0.999, 0.04),
                (0.95, 0.31),
                (0.8, 0.6),
                (0.72, 0.69),
                (1.02, 0.03),
            ] {
                for i in -40..=40 {
                    let x = i as f64 * 0.1 * (sigma + 0.5);
                    let (f, _, _) = box_step(x, sigma, a, b);
                    let q = box_step_quadrature(x, sigma, a, b);
                    worst = worst.max((f - q).abs());
                    let tol = if sigma * sigma >= EXPANSION_RATIO * (a * a + b * b) {
                        2e-5
                    } else {
                        5e-6
                    };
                    assert!(
                        (f - q).abs() < tol,
                        "σ {sigma} a {a} b {b} x {x}: {f} vs {q}"
                    );
                }
            }
        }
        println!("box_step vs quadrature: worst {worst:e}");
    }

    #[test]
    fn box_step_derivatives_match_finite_differences() {
        // Off σ² = a² + b², where the exact form hands over to the expansion (a step of up to
        // 2e-5 in F, harmless to the fit, which a difference quotient across it would see).
        for &sigma in &[0.1, 0.4, 0.93, 1.1, 2.5] {
            for &(a, b) in &[(1.0, 0.0), (0.99, 0.05), (0.8, 0.6), (0.72, 0.69)] {
                for i in -30..=30 {
                    // Off x = 0, where F switches to 1 − F(−x) and a difference quotient across
                    // the switch sees the approximation's 1e-10 mismatch there.
                    let x = (i as f64 + 0.37) * 0.13 * (sigma + 0.5);
                    let (_, dx, ds) = box_step(x, sigma, a, b);
                    let h = 1e-6;
                    let nx = (box_step(x + h, sigma, a, b).0 - box_step(x - h, sigma, a, b).0)
                        / (2.0 * h);
                    let ns = (box_step(x, sigma * h.exp(), a, b).0
                        - box_step(x, sigma * (-h).exp(), a, b).0)
                        / (2.0 * h);
                    // The derivatives are exact for exact Φ; a difference quotient of F built
                    // from the approximate Φ (error 1.5e-7, its slope a few times that) differs
                    // from them by up to ~1e-5.
                    let tol = |n: f64| 3e-5 + 1e-5 * n.abs();
                    assert!(
                        (nx - dx).abs() < tol(nx),
                        "{x} {sigma} {a} {b}: d/dx {nx} vs {dx}"
                    );
                    assert!(
                        (ns - ds).abs() < tol(ns),
                        "{x} {sigma} {a} {b}: d/dlnσ {ns} vs {ds}"
                    );
                }
            }
        }
    }

    #[test]
    fn recorded_to_ideal_matches_undistortion_on_a_distorted_camera() {
        // A strongly distorted wide lens; the edge near the image's corner, where distortion's
        // curvature is largest.
        let camera = CameraModel::pinhole(1280, 960, 900.0, 900.0, 640.0, 480.0).with_distortion(
            Distortion {
                k1: -0.32,
                k2: 0.11,
                p1: 0.001,
                p2: -0.0008,
                k3: -0.015,
            },
        );
        let a = camera.undistort_pixel(&Point2::new(1100.0, 80.0)).unwrap();
        let b = camera.undistort_pixel(&Point2::new(1190.0, 150.0)).unwrap();
        let along = (b - a).normalize();
        let normal = Vector2::new(-along.y, along.x);
        let length = (b - a).norm();
        let map = RecordedToIdeal::new(&camera, a, (along, normal), length, (-20.0, 20.0)).unwrap();
        let (mut worst, mut worst_jac, mut n): (f64, f64, usize) = (0.0, 0.0, 0);
        for x in 1060..1230 {
            for y in 40..200 {
                let r = Point2::new(x as f64, y as f64);
                let exact = camera.undistort_pixel(&r).unwrap();
                let (t, s) = ((exact - a).dot(&along), (exact - a).dot(&normal));
                if !(0.0..=length).contains(&t) || s.abs() > 20.0 {
                    continue;
                }
                let (ideal, jac) = map.to_ideal(&r).unwrap();
                worst = worst.max((ideal - exact).norm());
                let h = 1e-3;
                let d = |dx: f64, dy: f64| {
                    camera
                        .undistort_pixel(&Point2::new(r.x + dx, r.y + dy))
                        .unwrap()
                };
                let num = Matrix2::from_columns(&[
                    (d(h, 0.0) - d(-h, 0.0)) / (2.0 * h),
                    (d(0.0, h) - d(0.0, -h)) / (2.0 * h),
                ]);
                worst_jac = worst_jac.max((num - jac).abs().max() / num.abs().max());
                n += 1;
            }
        }
        println!(
            "{n} pixels: worst position error {worst:e} px, worst footprint error {worst_jac:e}"
        );
        assert!(n > 2000);
        assert!(worst < 1e-3, "{worst}");
        assert!(worst_jac < 0.01, "{worst_jac}");
    }
}
