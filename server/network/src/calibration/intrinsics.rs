//! Levenberg–Marquardt refinement of the intrinsics and every view's pose, the covariance of the
//! intrinsics, and the rejection of unusable views.

use digsight_vision::camera::{N_INTRINSICS, PARAM_NAMES};
use digsight_vision::{CameraModel, Intrinsics};
use nalgebra::{DMatrix, DVector, Isometry3, Point2, SMatrix, Vector6};

use super::zhang::{pose_from_homography_k, zhang_intrinsics};
use super::{CalibrationError, CalibrationView};
use crate::homography::Homography;
use crate::se3::{point_jacobian_wrt_pose, retract_left};

/// Fewest views a calibration is attempted with.
pub const MIN_VIEWS: usize = 3;

/// Thickness-to-length ratio (√(λ_min/λ_max) of the board points' scatter) below which a view's
/// points are taken as collinear: a single row of tags is about 0.1, one tag's four corners 1.
pub const COLLINEAR_RATIO: f64 = 0.05;

/// Board points farther than this (metres) from the board plane z = 0 make a view unusable.
pub const PLANE_TOLERANCE: f64 = 1e-9;

/// LM gives up raising the damping above this: the cost no longer falls at working precision,
/// which at a minimum is convergence.
const MAX_DAMPING: f64 = 1e12;

#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationSettings {
    /// Which of `[k1, k2, p1, p2, k3]` are estimated; the others are held at zero. Default: k1
    /// and k2 free, p1, p2 and k3 fixed at 0.
    pub free_distortion: [bool; 5],
    /// Fewest corners a view must have (default 16, four tags' worth; fewer than 4 can never fix
    /// a homography).
    pub min_corners: usize,
    /// Views whose RMS reprojection error after the solve exceeds this (px) are rejected and the
    /// solve repeated without them (default 1 px, about 5σ of AprilTag's corner noise).
    pub max_view_rms_px: f64,
    /// Corner noise σ (px) for the covariance; None estimates it from the residuals as
    /// `σ² = Σr² / (m − n)` (m residuals, n free parameters).
    pub sigma_px: Option<f64>,
    pub max_iterations: usize,
    /// Converged when an accepted step lowers the cost by less than this fraction.
    pub relative_tolerance: f64,
}

impl Default for CalibrationSettings {
    fn default() -> Self {
        CalibrationSettings {
            free_distortion: [true, true, false, false, false],
            min_corners: 16,
            max_view_rms_px: 1.0,
            sigma_px: None,
            max_iterations: 200,
            relative_tolerance: 1e-12,
        }
    }
}

/// Why one view was left out.
#[derive(Debug, Clone, PartialEq)]
pub enum ViewRejection {
    /// Fewer corners than [`CalibrationSettings::min_corners`] (or than the 4 a homography needs).
    TooFewCorners { got: usize, needed: usize },
    /// Board points and pixels differ in number.
    LengthMismatch { points: usize, pixels: usize },
    /// A board point is off the board plane z = 0.
    NotPlanar { z: f64 },
    /// The board points lie (nearly) on a line: thickness/length ratio below [`COLLINEAR_RATIO`].
    Collinear { ratio: f64 },
    /// The homography could not be fitted.
    Homography(String),
    /// Zhang's pose could not be formed or puts a corner behind the camera.
    Pose(String),
    /// RMS reprojection error after the solve above [`CalibrationSettings::max_view_rms_px`].
    HighRms { rms_px: f64, limit_px: f64 },
}

#[derive(Debug, Clone, PartialEq)]
pub struct RejectedView {
    /// Index into the views passed to [`calibrate`].
    pub view: usize,
    pub reason: ViewRejection,
}

/// The calibrated camera and how well it is known.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub camera: CameraModel,
    /// Zhang's closed-form estimate the solve started from.
    pub initial: Intrinsics,
    /// Which of `[fx, fy, cx, cy, k1, k2, p1, p2, k3]` were estimated.
    pub free: [bool; N_INTRINSICS],
    /// Per input view: `T_camera_board`, None when the view was rejected.
    pub poses: Vec<Option<Isometry3<f64>>>,
    /// Per input view: RMS reprojection error (px, over the 2-D corner errors), None when rejected
    /// before the solve; rejected-for-RMS views keep their last value.
    pub view_rms_px: Vec<Option<f64>>,
    /// RMS reprojection error over all used corners, px: `sqrt(Σ‖r‖² / corners)`.
    pub rms_px: f64,
    /// σ (px per coordinate) the covariance is scaled by.
    pub sigma_px: f64,
    /// Whether `sigma_px` was estimated from the residuals (`Σr² / (m − n)`) rather than given.
    pub sigma_estimated: bool,
    /// Covariance of `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`, `σ² (JᵀJ)⁻¹` marginalised over the
    /// poses; rows and columns of fixed parameters are zero.
    pub covariance: SMatrix<f64, N_INTRINSICS, N_INTRINSICS>,
    pub rejected: Vec<RejectedView>,
    /// LM iterations of the final solve.
    pub iterations: usize,
    /// Corners used.
    pub corners: usize,
}

impl Calibration {
    /// 1σ of each intrinsic parameter (0 for fixed ones).
    pub fn std_dev(&self) -> [f64; N_INTRINSICS] {
        std::array::from_fn(|i| self.covariance[(i, i)].max(0.0).sqrt())
    }

    /// Names of the parameters, in order.
    pub fn param_names() -> [&'static str; N_INTRINSICS] {
        PARAM_NAMES
    }
}

/// One view's residuals and Jacobians, from [`view_residuals`].
#[derive(Debug, Clone)]
pub struct ViewResiduals {
    /// `predicted − detected`, 2N (u₀, v₀, u₁, v₁, …).
    pub residuals: DVector<f64>,
    /// 2N×9, with respect to `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`.
    pub d_intrinsics: DMatrix<f64>,
    /// 2N×6, with respect to a left perturbation (rotation, translation) of `T_camera_board`.
    pub d_pose: DMatrix<f64>,
}

/// Residuals `predicted − detected` (2 per corner, u then v) of one view and their Jacobians
/// with respect to the 9 intrinsics (2N×9) and to a left perturbation of `T_camera_board`
/// (2N×6, (rotation, translation)).
pub fn view_residuals(
    camera: &CameraModel,
    t_camera_board: &Isometry3<f64>,
    view: &CalibrationView,
) -> Result<ViewResiduals, CalibrationError> {
    let n = view.len();
    let mut r = DVector::zeros(2 * n);
    let mut j_intr = DMatrix::zeros(2 * n, N_INTRINSICS);
    let mut j_pose = DMatrix::zeros(2 * n, 6);
    for (k, (p, px)) in view.board_points.iter().zip(&view.pixels).enumerate() {
        let pc = t_camera_board * p;
        let proj = camera
            .project_with_jacobians(&pc)
            .map_err(|e| CalibrationError::Degenerate(e.to_string()))?;
        let d = proj.pixel - px;
        r[2 * k] = d.x;
        r[2 * k + 1] = d.y;
        j_intr
            .view_mut((2 * k, 0), (2, N_INTRINSICS))
            .copy_from(&proj.d_intrinsics);
        j_pose
            .view_mut((2 * k, 0), (2, 6))
            .copy_from(&(proj.d_point * point_jacobian_wrt_pose(&pc)));
    }
    Ok(ViewResiduals {
        residuals: r,
        d_intrinsics: j_intr,
        d_pose: j_pose,
    })
}

/// Calibrates a `width`×`height` camera from views of a flat board. See the module
/// documentation for the method.
pub fn calibrate(
    width: u32,
    height: u32,
    views: &[CalibrationView],
    settings: &CalibrationSettings,
) -> Result<Calibration, CalibrationError> {
    let mut rejected = Vec::new();
    let mut homographies: Vec<(usize, Matrix3)> = Vec::new();
    for (i, view) in views.iter().enumerate() {
        match screen(view, settings) {
            Ok(h) => homographies.push((i, h)),
            Err(reason) => rejected.push(RejectedView { view: i, reason }),
        }
    }
    if homographies.len() < MIN_VIEWS {
        return Err(CalibrationError::TooFewViews {
            usable: homographies.len(),
            needed: MIN_VIEWS,
            rejected,
        });
    }
    let centre = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
    let hs: Vec<Matrix3> = homographies.iter().map(|(_, h)| *h).collect();
    let initial = zhang_intrinsics(&hs, centre, (width + height) as f64)?;

    let mut used: Vec<(usize, Isometry3<f64>)> = Vec::new();
    for (i, h) in &homographies {
        let pose = pose_from_homography_k(&initial, h)
            .map_err(|e| e.to_string())
            .and_then(|p| {
                if views[*i].board_points.iter().all(|q| (p * q).z > 0.0) {
                    Ok(p)
                } else {
                    Err("a corner is behind the camera".to_string())
                }
            });
        match pose {
            Ok(p) => used.push((*i, p)),
            Err(e) => rejected.push(RejectedView {
                view: *i,
                reason: ViewRejection::Pose(e),
            }),
        }
    }

    let mut free = [true; N_INTRINSICS];
    free[4..].copy_from_slice(&settings.free_distortion);
    let mut camera = CameraModel::pinhole(
        width, height, initial.fx, initial.fy, initial.cx, initial.cy,
    );
    let mut view_rms_px: Vec<Option<f64>> = vec![None; views.len()];
    loop {
        if used.len() < MIN_VIEWS {
            rejected.sort_by_key(|r| r.view);
            return Err(CalibrationError::TooFewViews {
                usable: used.len(),
                needed: MIN_VIEWS,
                rejected,
            });
        }
        let solved = solve(camera, &mut used, views, &free, settings)?;
        camera = solved.camera;
        let mut bad = Vec::new();
        for (i, pose) in &used {
            let r = view_residuals(&camera, pose, &views[*i])?.residuals;
            let rms = (r.norm_squared() / views[*i].len() as f64).sqrt();
            view_rms_px[*i] = Some(rms);
            if rms > settings.max_view_rms_px {
                bad.push(*i);
                rejected.push(RejectedView {
                    view: *i,
                    reason: ViewRejection::HighRms {
                        rms_px: rms,
                        limit_px: settings.max_view_rms_px,
                    },
                });
            }
        }
        if bad.is_empty() {
            let corners: usize = used.iter().map(|(i, _)| views[*i].len()).sum();
            let mut poses = vec![None; views.len()];
            for (i, p) in &used {
                poses[*i] = Some(*p);
            }
            rejected.sort_by_key(|r| r.view);
            return Ok(Calibration {
                camera,
                initial,
                free,
                poses,
                view_rms_px,
                rms_px: (solved.cost / corners as f64).sqrt(),
                sigma_px: solved.sigma_px,
                sigma_estimated: settings.sigma_px.is_none(),
                covariance: solved.covariance,
                rejected,
                iterations: solved.iterations,
                corners,
            });
        }
        used.retain(|(i, _)| !bad.contains(i));
    }
}

type Matrix3 = nalgebra::Matrix3<f64>;

/// The checks a view must pass before the solve, and its homography.
fn screen(
    view: &CalibrationView,
    settings: &CalibrationSettings,
) -> Result<Matrix3, ViewRejection> {
    if view.board_points.len() != view.pixels.len() {
        return Err(ViewRejection::LengthMismatch {
            points: view.board_points.len(),
            pixels: view.pixels.len(),
        });
    }
    let needed = settings.min_corners.max(4);
    if view.len() < needed {
        return Err(ViewRejection::TooFewCorners {
            got: view.len(),
            needed,
        });
    }
    if let Some(p) = view
        .board_points
        .iter()
        .find(|p| !p.z.is_finite() || p.z.abs() > PLANE_TOLERANCE)
    {
        return Err(ViewRejection::NotPlanar { z: p.z });
    }
    let plane: Vec<Point2<f64>> = view
        .board_points
        .iter()
        .map(|p| Point2::new(p.x, p.y))
        .collect();
    let ratio = thickness_ratio(&plane);
    if ratio < COLLINEAR_RATIO {
        return Err(ViewRejection::Collinear { ratio });
    }
    Homography::fit(&plane, &view.pixels)
        .map(|h| *h.matrix())
        .map_err(|e| ViewRejection::Homography(e.to_string()))
}

/// √(λ_min/λ_max) of the scatter of a point set.
fn thickness_ratio(points: &[Point2<f64>]) -> f64 {
    let n = points.len() as f64;
    let mean = points
        .iter()
        .fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords)
        / n;
    let mut s = nalgebra::Matrix2::zeros();
    for p in points {
        let d = p.coords - mean;
        s += d * d.transpose();
    }
    let e = s.symmetric_eigenvalues();
    let (lo, hi) = (e.min(), e.max());
    if hi <= 0.0 {
        0.0
    } else {
        (lo.max(0.0) / hi).sqrt()
    }
}

struct Solved {
    camera: CameraModel,
    cost: f64,
    sigma_px: f64,
    covariance: SMatrix<f64, N_INTRINSICS, N_INTRINSICS>,
    iterations: usize,
}

/// Cost Σr², normal matrix JᵀJ and gradient Jᵀr over the free intrinsics and all poses.
fn normal_equations(
    camera: &CameraModel,
    used: &[(usize, Isometry3<f64>)],
    views: &[CalibrationView],
    free_idx: &[usize],
) -> Result<(f64, DMatrix<f64>, DVector<f64>), CalibrationError> {
    let ni = free_idx.len();
    let n = ni + 6 * used.len();
    let mut h = DMatrix::zeros(n, n);
    let mut g = DVector::zeros(n);
    let mut cost = 0.0;
    for (v, (i, pose)) in used.iter().enumerate() {
        let ViewResiduals {
            residuals: r,
            d_intrinsics: ji,
            d_pose: jp,
        } = view_residuals(camera, pose, &views[*i])?;
        cost += r.norm_squared();
        let mut a = DMatrix::zeros(r.len(), ni);
        for (c, &k) in free_idx.iter().enumerate() {
            a.set_column(c, &ji.column(k));
        }
        let o = ni + 6 * v;
        h.view_mut((0, 0), (ni, ni))
            .add_assign(&(a.transpose() * &a));
        let cross = a.transpose() * &jp;
        h.view_mut((0, o), (ni, 6)).add_assign(&cross);
        h.view_mut((o, 0), (6, ni)).add_assign(&cross.transpose());
        h.view_mut((o, o), (6, 6))
            .add_assign(&(jp.transpose() * &jp));
        g.rows_mut(0, ni).add_assign(&(a.transpose() * &r));
        g.rows_mut(o, 6).add_assign(&(jp.transpose() * &r));
    }
    Ok((cost, h, g))
}

use std::ops::AddAssign;

fn solve(
    camera: CameraModel,
    used: &mut [(usize, Isometry3<f64>)],
    views: &[CalibrationView],
    free: &[bool; N_INTRINSICS],
    settings: &CalibrationSettings,
) -> Result<Solved, CalibrationError> {
    let free_idx: Vec<usize> = (0..N_INTRINSICS).filter(|&k| free[k]).collect();
    let ni = free_idx.len();
    // Fixed parameters are held at zero (only distortion terms can be fixed).
    let mut params = camera.params();
    for k in 0..N_INTRINSICS {
        if !free[k] {
            params[k] = 0.0;
        }
    }
    let mut camera = camera.with_params(&params);
    let (mut cost, mut h, mut g) = normal_equations(&camera, used, views, &free_idx)?;
    let mut lambda = 1e-3;
    let mut converged = false;
    let mut iterations = 0;
    while iterations < settings.max_iterations {
        iterations += 1;
        let mut damped = h.clone();
        for k in 0..damped.nrows() {
            damped[(k, k)] += lambda * h[(k, k)].max(1e-12);
        }
        let step = damped.cholesky().map(|c| c.solve(&(-&g)));
        let mut accepted = false;
        if let Some(step) = step {
            let mut p = camera.params();
            for (c, &k) in free_idx.iter().enumerate() {
                p[k] += step[c];
            }
            let trial_camera = camera.with_params(&p);
            let trial: Vec<(usize, Isometry3<f64>)> = used
                .iter()
                .enumerate()
                .map(|(v, (i, pose))| {
                    let d = Vector6::from_iterator(step.rows(ni + 6 * v, 6).iter().copied());
                    (*i, retract_left(pose, &d))
                })
                .collect();
            if let Ok((c2, h2, g2)) = normal_equations(&trial_camera, &trial, views, &free_idx)
                && c2.is_finite()
                && c2 < cost
            {
                let decrease = (cost - c2) / cost.max(f64::MIN_POSITIVE);
                camera = trial_camera;
                used.copy_from_slice(&trial);
                cost = c2;
                h = h2;
                g = g2;
                lambda = (lambda / 10.0).max(1e-12);
                accepted = true;
                if decrease < settings.relative_tolerance {
                    converged = true;
                    break;
                }
            }
        }
        if !accepted {
            lambda *= 10.0;
            if lambda > MAX_DAMPING {
                converged = true;
                break;
            }
        }
    }
    let m = 2 * used.iter().map(|(i, _)| views[*i].len()).sum::<usize>();
    let n = h.nrows();
    if !converged {
        return Err(CalibrationError::NotConverged {
            iterations,
            rms_px: (2.0 * cost / m as f64).sqrt(),
        });
    }
    if m <= n {
        return Err(CalibrationError::Degenerate(format!(
            "{m} residuals for {n} parameters"
        )));
    }
    let sigma_px = settings
        .sigma_px
        .unwrap_or_else(|| (cost / (m - n) as f64).sqrt());
    let inv = h.clone().cholesky().map(|c| c.inverse()).ok_or_else(|| {
        CalibrationError::Degenerate("the normal matrix is singular at the solution".into())
    })?;
    let mut covariance = SMatrix::<f64, N_INTRINSICS, N_INTRINSICS>::zeros();
    for (a, &ka) in free_idx.iter().enumerate() {
        for (b, &kb) in free_idx.iter().enumerate() {
            covariance[(ka, kb)] = sigma_px * sigma_px * inv[(a, b)];
        }
    }
    Ok(Solved {
        camera,
        cost,
        sigma_px,
        covariance,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use digsight_vision::Distortion;
    use nalgebra::{Point3, Translation3, UnitQuaternion};

    fn camera() -> CameraModel {
        CameraModel::pinhole(1280, 960, 1731.0, 1729.0, 641.3, 478.8).with_distortion(Distortion {
            k1: -0.2,
            k2: 0.05,
            p1: 0.001,
            p2: -0.002,
            k3: 0.01,
        })
    }

    fn grid() -> Vec<Point3<f64>> {
        let mut v = Vec::new();
        for r in 0..6 {
            for c in 0..8 {
                v.push(Point3::new(
                    (c as f64 - 3.5) * 0.05,
                    (r as f64 - 2.5) * 0.05,
                    0.0,
                ));
            }
        }
        v
    }

    fn poses() -> Vec<Isometry3<f64>> {
        [
            (0.4, 0.1, 0.0, 1.0, 0.05),
            (-0.3, 0.5, 0.2, 1.2, -0.1),
            (0.2, -0.6, -0.3, 0.9, 0.0),
            (-0.5, -0.2, 0.5, 1.4, 0.1),
            (0.6, 0.4, 0.1, 1.1, -0.05),
        ]
        .iter()
        .map(|&(a, b, c, d, x)| {
            Isometry3::from_parts(
                Translation3::new(x, -0.5 * x, d),
                UnitQuaternion::from_euler_angles(a, b, c),
            )
        })
        .collect()
    }

    fn synthetic_views(cam: &CameraModel, noise: f64) -> Vec<CalibrationView> {
        let mut seed = 12345u64;
        let mut rand = move || {
            // xorshift, uniform in (−1, 1)
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        };
        poses()
            .iter()
            .map(|pose| {
                let pts = grid();
                let pixels = pts
                    .iter()
                    .map(|p| {
                        let q = cam.project(&(pose * p)).unwrap();
                        Point2::new(q.x + noise * rand(), q.y + noise * rand())
                    })
                    .collect();
                CalibrationView {
                    board_points: pts,
                    pixels,
                }
            })
            .collect()
    }

    #[test]
    fn residual_jacobians_match_finite_differences() {
        let cam = camera();
        let views = synthetic_views(&cam, 0.3);
        for (pose, view) in poses().iter().zip(&views) {
            let ViewResiduals {
                residuals: r0,
                d_intrinsics: ji,
                d_pose: jp,
            } = view_residuals(&cam, pose, view).unwrap();
            let p0 = cam.params();
            for k in 0..N_INTRINSICS {
                let h = if k < 4 { 1e-6 * p0[k].abs() } else { 1e-6 };
                let (mut a, mut b) = (p0, p0);
                a[k] += h;
                b[k] -= h;
                let ra = view_residuals(&cam.with_params(&a), pose, view)
                    .unwrap()
                    .residuals;
                let rb = view_residuals(&cam.with_params(&b), pose, view)
                    .unwrap()
                    .residuals;
                let num = (ra - rb) / (2.0 * h);
                let scale = ji.column(k).amax().max(1e-3);
                let err = (num - ji.column(k)).amax();
                assert!(err < 1e-5 * scale, "{}: {err} of {scale}", PARAM_NAMES[k]);
            }
            for k in 0..6 {
                let h = 1e-6;
                let mut d = Vector6::zeros();
                d[k] = h;
                let ra = view_residuals(&cam, &retract_left(pose, &d), view)
                    .unwrap()
                    .residuals;
                let rb = view_residuals(&cam, &retract_left(pose, &-d), view)
                    .unwrap()
                    .residuals;
                let num = (ra - rb) / (2.0 * h);
                let scale = jp.column(k).amax();
                let err = (num - jp.column(k)).amax();
                assert!(err < 1e-5 * scale, "pose {k}: {err} of {scale}");
            }
            assert_eq!(r0.len(), 2 * view.len());
        }
    }

    #[test]
    fn noise_free_synthetic_views_are_recovered() {
        let cam = camera();
        let views = synthetic_views(&cam, 0.0);
        let settings = CalibrationSettings {
            free_distortion: [true; 5],
            sigma_px: Some(0.2),
            ..CalibrationSettings::default()
        };
        let cal = calibrate(1280, 960, &views, &settings).unwrap();
        let (e, t) = (cal.camera.params(), cam.params());
        for k in 0..N_INTRINSICS {
            assert!(
                (e[k] - t[k]).abs() < 1e-6 * t[k].abs().max(1.0),
                "{}: {} vs {}",
                PARAM_NAMES[k],
                e[k],
                t[k]
            );
        }
        assert!(cal.rms_px < 1e-6, "{}", cal.rms_px);
        assert!(cal.rejected.is_empty());
        assert!(!cal.sigma_estimated);
        assert!(cal.std_dev()[0] > 0.0);
    }

    #[test]
    fn noisy_views_give_a_consistent_covariance_and_bad_views_are_rejected() {
        let cam = camera();
        let mut views = synthetic_views(&cam, 0.3);
        // Too few corners; collinear (one row of the grid); a view with one corner 20 px off.
        views.push(CalibrationView {
            board_points: views[0].board_points[..3].to_vec(),
            pixels: views[0].pixels[..3].to_vec(),
        });
        views.push(CalibrationView {
            board_points: views[1].board_points[..8].to_vec(),
            pixels: views[1].pixels[..8].to_vec(),
        });
        let mut outlier = views[2].clone();
        for p in outlier.pixels.iter_mut().take(12) {
            p.x += 20.0;
        }
        views.push(outlier);
        let settings = CalibrationSettings {
            min_corners: 4,
            free_distortion: [true; 5],
            ..CalibrationSettings::default()
        };
        let cal = calibrate(1280, 960, &views, &settings).unwrap();
        let reasons: Vec<_> = cal.rejected.iter().map(|r| (r.view, &r.reason)).collect();
        assert!(matches!(
            reasons[0],
            (5, ViewRejection::TooFewCorners { got: 3, .. })
        ));
        assert!(matches!(reasons[1], (6, ViewRejection::Collinear { .. })));
        assert!(matches!(reasons[2], (7, ViewRejection::HighRms { .. })));
        assert_eq!(reasons.len(), 3);
        assert!(cal.sigma_estimated);
        // Uniform noise of half-width 0.3 has σ = 0.3/√3.
        assert!(
            (cal.sigma_px - 0.3 / 3f64.sqrt()).abs() < 0.03,
            "{}",
            cal.sigma_px
        );
        let sd = cal.std_dev();
        let (e, t) = (cal.camera.params(), cam.params());
        for k in 0..6 {
            assert!((e[k] - t[k]).abs() < 4.0 * sd[k], "{}", PARAM_NAMES[k]);
        }
    }

    #[test]
    fn too_few_views_is_an_error() {
        let cam = camera();
        let views = synthetic_views(&cam, 0.0)[..2].to_vec();
        assert!(matches!(
            calibrate(1280, 960, &views, &CalibrationSettings::default()),
            Err(CalibrationError::TooFewViews { usable: 2, .. })
        ));
    }
}
