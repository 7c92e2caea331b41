//! Pose of one marker board in one camera from its detected tag corners: IPPE for the two
//! candidate poses, then Levenberg–Marquardt on the pixel reprojection error for each.
//!
//! Why both candidates are refined and returned: a small or distant marker seen nearly face-on has
//! two poses, mirror images about the line of sight, whose reprojection errors differ by less than
//! the corner noise. Picking one silently puts a rotation error of twice the tilt into the network
//! now and then; returning both with the ratio of their errors lets the caller (the network
//! initialisation, a filter over time, another camera) resolve it.
//!
//! Poses are `T_camera_marker`; the normal matrix and covariance are in the crate's tangent
//! convention (see [`crate::se3`]): (rotation, translation), left perturbation, i.e. in the camera
//! frame.

use digsight_vision::{CameraError, CameraModel, Detection, MarkerBoard, MarkerError};
use nalgebra::{Isometry3, Matrix2x6, Matrix6, Point2, Point3, Vector2, Vector6};

use crate::ippe::{IppeError, ippe};
use crate::se3::{point_jacobian_wrt_pose, retract_left};

/// Default ratio (second solution's RMS error / best's) below which the pose is ambiguous.
///
/// Why 4: with Gaussian corner noise the best solution's sum of squares is σ²·χ²(2N − 6); a
/// single tag (N = 4) leaves only 2 degrees of freedom, so even the *true* pose's error is very
/// variable. If the two solutions were equally valid explanations with independent residuals, the
/// ratio of their sums of squares would follow F(2, 2), for which P(ratio > r²) = 1/(1 + r²):
/// a ratio of RMS errors of 4 (16 in squares) is exceeded by chance only 6% of the time (3 gives
/// 10%, 5 gives 4%). More corners (a board, several tags) tighten the distribution, so the same
/// threshold is conservative there.
pub const DEFAULT_AMBIGUITY_THRESHOLD: f64 = 4.0;

/// Two refined candidates whose projections of the corners differ by less than this RMS (px) are
/// the same minimum reached twice (IPPE's two rotations coincide for a view straight down the
/// optical axis), not an ambiguity: a ten-thousandth of a pixel is far below any detector's noise.
pub const SAME_MINIMUM_PX: f64 = 1e-4;

/// Smallest eigenvalue of the Jacobi-scaled (unit-diagonal) normal matrix for the pose to count
/// as determined. Double precision leaves ~1e-16 of rounding in JᵀJ; below 1e-12 the inverse
/// would be dominated by it.
pub const RCOND_TOLERANCE: f64 = 1e-12;

/// Relative damping beyond which LM gives up: the step is then ~1e-32 of the gradient's, so no
/// step it can still take would change the pose.
pub const MAX_DAMPING: f64 = 1e32;

/// Marker points must lie on the board plane z = 0 to this tolerance (m) for IPPE.
pub const PLANE_TOLERANCE: f64 = 1e-9;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MarkerPoseError {
    #[error("invalid marker board: {0}")]
    Board(#[from] MarkerError),
    #[error("camera: {0}")]
    Camera(#[from] CameraError),
    #[error("none of the {detections} detections is a tag of this board")]
    NoBoardTags { detections: usize },
    #[error("tag {id} is detected more than once")]
    DuplicateTag { id: u32 },
    #[error("tag {id} has a non-finite corner")]
    NonFiniteCorner { id: u32 },
    #[error("{points} marker points but {pixels} pixels")]
    LengthMismatch { points: usize, pixels: usize },
    #[error("a pose needs at least {needed} points, got {got}")]
    TooFewPoints { needed: usize, got: usize },
    #[error("point {index} is not finite")]
    NonFinite { index: usize },
    #[error("marker point {index} is off the board plane (z = {z} m)")]
    NotPlanar { index: usize, z: f64 },
    #[error("initial pose: {0}")]
    Ippe(#[from] IppeError),
    #[error("the pose is not determined by these points (singular normal matrix)")]
    Unobservable,
}

/// Levenberg–Marquardt settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmSettings {
    pub max_iterations: usize,
    /// Initial λ, relative to the diagonal of JᵀJ (Marquardt's scaling, so dimensionless).
    /// 1e-6, Nielsen's advice for a start near the solution, which IPPE's is: with 1e-3 the
    /// refinement took twice the iterations for the same result.
    pub initial_damping: f64,
    /// Converged when the Gauss–Newton step from the current pose would turn it by less than
    /// this (rad) and move it by less than this times max(distance, 1 m).
    pub step_tolerance: f64,
    /// Converged when the Gauss–Newton step from the current pose is predicted to lower the sum
    /// of squares by less than this fraction of it.
    pub cost_tolerance: f64,
}

impl Default for LmSettings {
    fn default() -> Self {
        LmSettings {
            max_iterations: 100,
            initial_damping: 1e-6,
            step_tolerance: 1e-10,
            cost_tolerance: 1e-12,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerPoseSettings {
    pub lm: LmSettings,
    /// See [`DEFAULT_AMBIGUITY_THRESHOLD`].
    pub ambiguity_threshold: f64,
}

impl Default for MarkerPoseSettings {
    fn default() -> Self {
        MarkerPoseSettings {
            lm: LmSettings::default(),
            ambiguity_threshold: DEFAULT_AMBIGUITY_THRESHOLD,
        }
    }
}

/// A pose refined by least squares on the pixel reprojection error.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseSolution {
    pub t_camera_marker: Isometry3<f64>,
    /// RMS over corners of the reprojection error's length, px: √(Σ‖r_i‖² / N).
    pub rms_px: f64,
    /// LM iterations taken.
    pub iterations: usize,
    /// Whether a convergence criterion was met before the iteration limit.
    pub converged: bool,
    normal_matrix: Matrix6<f64>,
    normal_inverse: Matrix6<f64>,
}

impl PoseSolution {
    /// The Gauss–Newton normal matrix JᵀJ at the solution, J = ∂(pixel residuals)/∂δ for the left
    /// perturbation δ = (ω, v) of `T_camera_marker`, in px²/rad² … px²/m².
    pub fn normal_matrix(&self) -> &Matrix6<f64> {
        &self.normal_matrix
    }

    /// Covariance of the left perturbation of `T_camera_marker`, (rotation, translation), for
    /// independent corner noise of `sigma_u_px` per coordinate: σ_u² (JᵀJ)⁻¹.
    pub fn covariance(&self, sigma_u_px: f64) -> Matrix6<f64> {
        self.normal_inverse * (sigma_u_px * sigma_u_px)
    }
}

/// A board's pose in a camera, with the mirror alternative when there is one.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerPose {
    /// The solution with the lower reprojection error.
    pub best: PoseSolution,
    /// The other local minimum, if it is distinct from `best` and in front of the camera.
    pub alternative: Option<PoseSolution>,
    /// `alternative.rms_px / best.rms_px`: ∞ without an alternative (or when the best fits
    /// exactly), 1 when both fit exactly.
    pub ambiguity_ratio: f64,
    /// `ambiguity_ratio` below the threshold: the data do not tell the two poses apart. This is
    /// about the mirror flip only; how precise `best` is, is its covariance's to say (a tag so
    /// small that the two minima have merged into one is unambiguous and very uncertain).
    pub ambiguous: bool,
    /// The board's tags that were used, in detection order (empty from [`planar_pose`]).
    pub tag_ids: Vec<u32>,
}

/// The pose of `board` from the detections of its tags (matched by family and id; detections of
/// other tags are ignored).
pub fn estimate_marker_pose(
    camera: &CameraModel,
    board: &MarkerBoard,
    detections: &[Detection],
    settings: &MarkerPoseSettings,
) -> Result<MarkerPose, MarkerPoseError> {
    board.validate()?;
    let mut points = Vec::with_capacity(4 * detections.len());
    let mut pixels = Vec::with_capacity(4 * detections.len());
    let mut tag_ids = Vec::new();
    for d in detections {
        if d.family != board.family {
            continue;
        }
        let Some(corners) = board.corners_of(d.id) else {
            continue;
        };
        // Two detections of one tag mean one is false, and we cannot tell which.
        if tag_ids.contains(&d.id) {
            return Err(MarkerPoseError::DuplicateTag { id: d.id });
        }
        if !d.corners.iter().all(|c| c.x.is_finite() && c.y.is_finite()) {
            return Err(MarkerPoseError::NonFiniteCorner { id: d.id });
        }
        points.extend_from_slice(&corners);
        pixels.extend_from_slice(&d.corners);
        tag_ids.push(d.id);
    }
    if tag_ids.is_empty() {
        return Err(MarkerPoseError::NoBoardTags {
            detections: detections.len(),
        });
    }
    let mut pose = planar_pose(camera, &points, &pixels, settings)?;
    pose.tag_ids = tag_ids;
    Ok(pose)
}

/// The pose of a planar target from its points (marker frame, z = 0) and their pixels:
/// undistortion, IPPE's two candidates, LM refinement of each, and the ambiguity verdict.
pub fn planar_pose(
    camera: &CameraModel,
    points: &[Point3<f64>],
    pixels: &[Point2<f64>],
    settings: &MarkerPoseSettings,
) -> Result<MarkerPose, MarkerPoseError> {
    camera.validate()?;
    check_correspondences(points, pixels, 4)?;
    if let Some(index) = points.iter().position(|p| p.z.abs() > PLANE_TOLERANCE) {
        return Err(MarkerPoseError::NotPlanar {
            index,
            z: points[index].z,
        });
    }
    let plane: Vec<Point2<f64>> = points.iter().map(|p| p.xy()).collect();
    let normalised = pixels
        .iter()
        .map(|u| {
            camera
                .undistort_normalized(&camera.pixel_to_normalized(u))
                .map(Point2::from)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let candidates = ippe(&plane, &normalised)?;

    let [first, second] =
        candidates.map(|c| refine_pose(camera, points, pixels, &c.t_camera_marker, &settings.lm));
    let (best, other) = match (first, second) {
        (Ok(a), Ok(b)) if b.rms_px < a.rms_px => (b, Some(a)),
        (Ok(a), Ok(b)) => (a, Some(b)),
        (Ok(a), Err(_)) | (Err(_), Ok(a)) => (a, None),
        (Err(e), Err(_)) => return Err(e),
    };
    let alternative =
        other.filter(|o| !same_minimum(camera, points, &best.t_camera_marker, &o.t_camera_marker));
    let ambiguity_ratio = match &alternative {
        None => f64::INFINITY,
        Some(o) if best.rms_px > 0.0 => o.rms_px / best.rms_px,
        Some(o) if o.rms_px > 0.0 => f64::INFINITY,
        Some(_) => 1.0,
    };
    Ok(MarkerPose {
        best,
        alternative,
        ambiguity_ratio,
        ambiguous: ambiguity_ratio < settings.ambiguity_threshold,
        tag_ids: Vec::new(),
    })
}

/// Whether two poses put every point on (nearly) the same pixel: see [`SAME_MINIMUM_PX`].
fn same_minimum(
    camera: &CameraModel,
    points: &[Point3<f64>],
    a: &Isometry3<f64>,
    b: &Isometry3<f64>,
) -> bool {
    let mut sum = 0.0;
    for p in points {
        match (camera.project(&(a * p)), camera.project(&(b * p))) {
            (Ok(u), Ok(v)) => sum += (u - v).norm_squared(),
            _ => return false,
        }
    }
    (sum / points.len() as f64).sqrt() < SAME_MINIMUM_PX
}

/// The reprojection residual of one point, `r = π(T·p) − u` (px), and its 2×6 Jacobian with
/// respect to the left perturbation of `T = T_camera_marker`.
pub fn corner_residual(
    camera: &CameraModel,
    t_camera_marker: &Isometry3<f64>,
    point: &Point3<f64>,
    pixel: &Point2<f64>,
) -> Result<(Vector2<f64>, Matrix2x6<f64>), CameraError> {
    let in_camera = t_camera_marker * point;
    let projection = camera.project_with_jacobians(&in_camera)?;
    let jacobian = projection.d_point * point_jacobian_wrt_pose(&in_camera);
    Ok((projection.pixel - pixel, jacobian))
}

/// The least-squares problem linearised at a pose.
struct Linearisation {
    /// JᵀJ.
    h: Matrix6<f64>,
    /// Jᵀr.
    g: Vector6<f64>,
    /// Σ‖r‖², px².
    sse: f64,
    /// How precisely Σ‖r‖² can be evaluated, px²: each residual is a difference of pixel
    /// coordinates of size ‖u‖ and carries a few ulps of them, which moves Σ‖r‖² by ~2‖r‖·ε‖u‖.
    /// Decreases smaller than this cannot be verified by evaluating the cost.
    cost_resolution: f64,
}

/// Safety factor on the rounding estimate of [`Linearisation::cost_resolution`], so that a
/// decrease above it is well clear of rounding and a step's gain ratio is meaningful.
const COST_RESOLUTION_FACTOR: f64 = 64.0;

fn linearise(
    camera: &CameraModel,
    pose: &Isometry3<f64>,
    points: &[Point3<f64>],
    pixels: &[Point2<f64>],
) -> Result<Linearisation, CameraError> {
    let mut h = Matrix6::zeros();
    let mut g = Vector6::zeros();
    let mut sse = 0.0;
    let mut rounding = 0.0;
    for (p, u) in points.iter().zip(pixels) {
        let (r, j) = corner_residual(camera, pose, p, u)?;
        h += j.transpose() * j;
        g += j.transpose() * r;
        sse += r.norm_squared();
        rounding += r.norm() * (1.0 + u.coords.norm());
    }
    Ok(Linearisation {
        h,
        g,
        sse,
        cost_resolution: COST_RESOLUTION_FACTOR * f64::EPSILON * rounding,
    })
}

/// Σ‖r‖² at a pose, without the Jacobians, for judging a trial step.
fn sum_of_squares(
    camera: &CameraModel,
    pose: &Isometry3<f64>,
    points: &[Point3<f64>],
    pixels: &[Point2<f64>],
) -> Result<f64, CameraError> {
    let mut sse = 0.0;
    for (p, u) in points.iter().zip(pixels) {
        sse += (camera.project(&(pose * p))? - u).norm_squared();
    }
    Ok(sse)
}

/// Refines `T_camera_marker` by Levenberg–Marquardt on the pixel reprojection error of any
/// (not necessarily planar) marker points, stepping on the manifold by left perturbations.
///
/// Damping follows Nielsen (1999): the step solves (JᵀJ + λ·diag(JᵀJ)) δ = −Jᵀr — the diagonal
/// scaling makes λ independent of the units of rotation and translation, whose columns differ by
/// the distance — and λ shrinks or grows with the ratio of the actual to the predicted decrease.
/// A trial step that puts a point behind the camera is rejected like one that raises the error.
pub fn refine_pose(
    camera: &CameraModel,
    points: &[Point3<f64>],
    pixels: &[Point2<f64>],
    initial: &Isometry3<f64>,
    lm: &LmSettings,
) -> Result<PoseSolution, MarkerPoseError> {
    check_correspondences(points, pixels, 3)?;
    let mut pose = *initial;
    let mut lin = linearise(camera, &pose, points, pixels)?;
    let mut lambda = lm.initial_damping;
    let mut nu = 2.0;
    let mut converged = false;
    let mut iterations = 0;
    loop {
        if gauss_newton_converged(&lin, &pose, lm) {
            converged = true;
            break;
        }
        if iterations == lm.max_iterations || lambda > MAX_DAMPING {
            break;
        }
        iterations += 1;
        // A floor on the scaling keeps the damped matrix definite if a column of J vanishes.
        let floor = 1e-12 * lin.h.diagonal().max();
        let scaling = lin.h.diagonal().map(|d| d.max(floor));
        let mut damped = lin.h;
        for i in 0..6 {
            damped[(i, i)] += lambda * scaling[i];
        }
        let accepted = damped.cholesky().and_then(|c| {
            let delta = -c.solve(&lin.g);
            let candidate = retract_left(&pose, &delta);
            let trial = sum_of_squares(camera, &candidate, points, pixels).ok()?;
            // Decrease of Σ‖r‖² predicted by the damped quadratic model: δᵀ(λ D δ − g).
            let predicted = delta.dot(&(delta.component_mul(&scaling) * lambda - lin.g));
            let rho = (lin.sse - trial) / predicted;
            (rho > 0.0).then_some((candidate, rho))
        });
        match accepted {
            Some((candidate, rho)) => {
                pose = candidate;
                lin = linearise(camera, &pose, points, pixels)?;
                lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
                nu = 2.0;
            }
            None => {
                lambda *= nu;
                nu *= 2.0;
            }
        }
    }
    let normal_inverse = invert_normal_matrix(&lin.h).ok_or(MarkerPoseError::Unobservable)?;
    Ok(PoseSolution {
        t_camera_marker: pose,
        rms_px: (lin.sse / points.len() as f64).sqrt(),
        iterations,
        converged,
        normal_matrix: lin.h,
        normal_inverse,
    })
}

/// Whether the pose is at the minimum, judged by the *undamped* Gauss–Newton step from it.
///
/// Not by the damped step or the last decrease: damping scaled by diag(JᵀJ) all but freezes a
/// weakly determined direction (a face-on tag's out-of-plane tilt is a near-cancelling mix of
/// rotation and translation about the camera), so a small damped step or a small decrease says
/// nothing about how far the minimum still is.
fn gauss_newton_converged(lin: &Linearisation, pose: &Isometry3<f64>, lm: &LmSettings) -> bool {
    let Some(cholesky) = lin.h.cholesky() else {
        return false;
    };
    let step = -cholesky.solve(&lin.g);
    let distance = pose.translation.vector.norm().max(1.0);
    let small_step = step.fixed_rows::<3>(0).norm() <= lm.step_tolerance
        && step.fixed_rows::<3>(3).norm() <= lm.step_tolerance * distance;
    // The quadratic model's decrease of Σ‖r‖² for the full step: gᵀ (JᵀJ)⁻¹ g. Below the
    // cost's resolution no trial step can be judged, so there is nothing left to gain.
    let decrease = -lin.g.dot(&step);
    small_step || decrease <= (lm.cost_tolerance * lin.sse).max(lin.cost_resolution)
}

/// (JᵀJ)⁻¹, or None when JᵀJ is numerically singular. Judged and inverted after Jacobi scaling
/// (unit diagonal), so that the test is about the geometry and not the units: rotation columns
/// are ~distance times larger than translation ones. The scaled matrix's largest eigenvalue is
/// between 1 and 6 (its trace), and 1/‖inverse‖_F is its smallest to within √6, which is all the
/// precision a threshold of [`RCOND_TOLERANCE`] needs without an eigendecomposition.
fn invert_normal_matrix(h: &Matrix6<f64>) -> Option<Matrix6<f64>> {
    let d = h.diagonal();
    if !d.iter().all(|&v| v > 0.0 && v.is_finite()) {
        return None;
    }
    let s = d.map(|v| 1.0 / v.sqrt());
    let scaled = Matrix6::from_fn(|i, j| h[(i, j)] * s[i] * s[j]);
    let inverse = scaled.cholesky()?.inverse();
    // Written so that a NaN norm also counts as singular.
    let determined = inverse.norm() * RCOND_TOLERANCE < 1.0;
    if !determined {
        return None;
    }
    Some(Matrix6::from_fn(|i, j| inverse[(i, j)] * s[i] * s[j]))
}

fn check_correspondences(
    points: &[Point3<f64>],
    pixels: &[Point2<f64>],
    needed: usize,
) -> Result<(), MarkerPoseError> {
    if points.len() != pixels.len() {
        return Err(MarkerPoseError::LengthMismatch {
            points: points.len(),
            pixels: pixels.len(),
        });
    }
    if points.len() < needed {
        return Err(MarkerPoseError::TooFewPoints {
            needed,
            got: points.len(),
        });
    }
    if let Some(index) = points.iter().zip(pixels).position(|(p, u)| {
        !(p.coords.iter().all(|v| v.is_finite()) && u.coords.iter().all(|v| v.is_finite()))
    }) {
        return Err(MarkerPoseError::NonFinite { index });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::{local_left, point_jacobian_wrt_pose};
    use crate::testing::{Gaussian, camera, chi_square_quantile, detect, marker_pose};
    use digsight_vision::{Distortion, TagFamily};
    use nalgebra::Vector3;

    const DEG: f64 = std::f64::consts::PI / 180.0;

    fn distorted_camera() -> CameraModel {
        camera().with_distortion(Distortion {
            k1: -0.20,
            k2: 0.05,
            ..Distortion::default()
        })
    }

    fn tag() -> MarkerBoard {
        MarkerBoard::single(TagFamily::Tag36h11, 7, 0.46)
    }

    fn errors(truth: &Isometry3<f64>, estimate: &Isometry3<f64>) -> (f64, f64) {
        let d = local_left(truth, estimate);
        (
            d.fixed_rows::<3>(0).norm(),
            (estimate.translation.vector - truth.translation.vector).norm(),
        )
    }

    #[test]
    fn residual_jacobian_matches_finite_differences() {
        let cam = distorted_camera();
        let pose = marker_pose(30.0 * DEG, -20.0 * DEG, 0.4, Vector3::new(0.6, -0.4, 4.0));
        let pixel = Point2::new(700.0, 400.0);
        for point in tag().corners_of(7).unwrap() {
            let (_, analytic) = corner_residual(&cam, &pose, &point, &pixel).unwrap();
            let mut numeric = Matrix2x6::zeros();
            let h = 1e-7;
            for k in 0..6 {
                let mut d = Vector6::zeros();
                d[k] = h;
                let plus = corner_residual(&cam, &retract_left(&pose, &d), &point, &pixel).unwrap();
                let minus =
                    corner_residual(&cam, &retract_left(&pose, &-d), &point, &pixel).unwrap();
                numeric.set_column(k, &((plus.0 - minus.0) / (2.0 * h)));
            }
            let err = (analytic - numeric).abs().max();
            assert!(
                err < 1e-5 * analytic.abs().max(),
                "{err:e}\n{analytic}{numeric}"
            );
        }
    }

    #[test]
    fn exact_corners_give_the_exact_pose_and_an_unambiguous_verdict() {
        let cam = camera();
        let truth = marker_pose(35.0 * DEG, 15.0 * DEG, 0.2, Vector3::new(0.4, -0.3, 5.0));
        let detections = detect(&cam, &tag(), &truth, 0.0, &mut Gaussian::new(0));
        let pose = estimate_marker_pose(&cam, &tag(), &detections, &Default::default()).unwrap();
        let (rot, trans) = errors(&truth, &pose.best.t_camera_marker);
        assert!(rot < 1e-9 && trans < 1e-9, "{rot:e} rad {trans:e} m");
        assert!(pose.best.rms_px < 1e-9 && pose.best.converged);
        assert!(!pose.ambiguous, "ratio {}", pose.ambiguity_ratio);
        let alt = pose
            .alternative
            .expect("an oblique tag has a mirror minimum");
        assert!(alt.rms_px > 0.1, "mirror fits to {} px", alt.rms_px);
        assert_eq!(pose.tag_ids, vec![7]);
    }

    #[test]
    fn exact_corners_on_a_distorted_camera() {
        let cam = distorted_camera();
        // Off to the side, where the distortion is ~20 px.
        let truth = marker_pose(-25.0 * DEG, 30.0 * DEG, -0.3, Vector3::new(-1.1, 0.7, 4.0));
        let detections = detect(&cam, &tag(), &truth, 0.0, &mut Gaussian::new(0));
        let pose = estimate_marker_pose(&cam, &tag(), &detections, &Default::default()).unwrap();
        let (rot, trans) = errors(&truth, &pose.best.t_camera_marker);
        assert!(rot < 1e-9 && trans < 1e-9, "{rot:e} rad {trans:e} m");
        assert!(pose.best.rms_px < 1e-9);
    }

    #[test]
    fn a_two_by_two_board_uses_all_its_tags_and_ignores_others() {
        let cam = distorted_camera();
        let board = MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.2, 0.05, 10);
        let truth = marker_pose(20.0 * DEG, -30.0 * DEG, 1.0, Vector3::new(0.3, 0.5, 5.0));
        let mut noise = Gaussian::new(5);
        let mut detections = detect(&cam, &board, &truth, 0.2, &mut noise);
        // A tag of the right family not on the board, and a board id of another family.
        let mut stranger = detections[0].clone();
        stranger.id = 99;
        stranger.corners = [Point2::new(1.0, 1.0); 4];
        let mut other_family = detections[1].clone();
        other_family.family = TagFamily::Tag16h5;
        other_family.corners = [Point2::new(5.0, 1.0); 4];
        detections.insert(1, stranger);
        detections.push(other_family);
        let pose = estimate_marker_pose(&cam, &board, &detections, &Default::default()).unwrap();
        assert_eq!(pose.tag_ids, vec![10, 11, 12, 13]);
        let (rot, trans) = errors(&truth, &pose.best.t_camera_marker);
        // σ from the covariance: these are the 3σ-ish bounds for this layout.
        assert!(
            rot < 0.2 * DEG && trans < 0.02,
            "{} deg {trans} m",
            rot / DEG
        );
        assert!(pose.best.rms_px < 0.4, "{}", pose.best.rms_px);
        assert!(!pose.ambiguous);
    }

    #[test]
    fn noisy_corners_errors_are_consistent_with_the_covariance() {
        // 200 trials of a single 0.46 m tag at 5 m, 0.2 px noise. NEES = δᵀ P⁻¹ δ with δ the left
        // error of the estimate and P = σ²(JᵀJ)⁻¹ evaluated at the estimate (all a real run has).
        // For a consistent estimator the mean of n NEES is χ²(6n)/n.
        let cam = camera();
        let board = tag();
        let truth = marker_pose(35.0 * DEG, -20.0 * DEG, 0.5, Vector3::new(0.5, -0.2, 5.0));
        let sigma = 0.2;
        let trials = 200;
        let mut noise = Gaussian::new(2024);
        let mut nees_sum = 0.0;
        let mut worst_nees: f64 = 0.0;
        let (mut rotation_sigma, mut position_sigma) = (Vector3::zeros(), Vector3::zeros());
        let (mut worst_rot, mut worst_trans): (f64, f64) = (0.0, 0.0);
        for _ in 0..trials {
            let detections = detect(&cam, &board, &truth, sigma, &mut noise);
            let pose =
                estimate_marker_pose(&cam, &board, &detections, &Default::default()).unwrap();
            assert!(pose.best.converged);
            assert!(pose.alternative.as_ref().is_some_and(|a| a.converged));
            assert!(!pose.ambiguous, "ratio {}", pose.ambiguity_ratio);
            let est = &pose.best;
            let delta = local_left(&truth, &est.t_camera_marker);
            let p_inv = est.normal_matrix() / (sigma * sigma);
            let nees = (delta.transpose() * p_inv * delta)[0];
            nees_sum += nees;
            worst_nees = worst_nees.max(nees);
            // The marker origin's position is T·0 = t, so its covariance is J P Jᵀ with the
            // point Jacobian [−[t]×, I].
            let j = point_jacobian_wrt_pose(&Point3::from(est.t_camera_marker.translation.vector));
            let p = est.covariance(sigma);
            rotation_sigma = p.fixed_view::<3, 3>(0, 0).diagonal().map(f64::sqrt);
            position_sigma = (j * p * j.transpose()).diagonal().map(f64::sqrt);
            let (rot, trans) = errors(&truth, &est.t_camera_marker);
            worst_rot = worst_rot.max(rot);
            worst_trans = worst_trans.max(trans);
        }
        let mean = nees_sum / trials as f64;
        let dof = 6.0 * trials as f64;
        let lo = chi_square_quantile(dof, -1.959964) / trials as f64;
        let hi = chi_square_quantile(dof, 1.959964) / trials as f64;
        eprintln!(
            "mean NEES {mean:.3} in [{lo:.3}, {hi:.3}], max {worst_nees:.2}; worst {:.4} deg, \
             {:.2} mm; σ rotation {:.4?} deg, position {:.2?} mm",
            worst_rot / DEG,
            worst_trans * 1e3,
            (rotation_sigma / DEG).as_slice(),
            (position_sigma * 1e3).as_slice(),
        );
        assert!(
            mean > lo && mean < hi,
            "mean NEES {mean} outside [{lo}, {hi}]"
        );
        // χ²(6) exceeds 33 with probability 1e-5: one such trial in 200 means a wrong minimum or
        // a covariance far too small, not bad luck.
        assert!(worst_nees < 33.0, "max NEES {worst_nees}");
        assert!(worst_rot < 1.0 * DEG && worst_trans < 0.05);
    }

    #[test]
    fn a_small_far_tag_seen_face_on_is_ambiguous_with_both_solutions_returned() {
        let cam = camera();
        let board = MarkerBoard::single(TagFamily::Tag36h11, 1, 0.10);
        let truth = marker_pose(6.0 * DEG, 4.0 * DEG, 0.0, Vector3::new(0.3, 0.1, 12.0));
        let mut noise = Gaussian::new(99);
        for trial in 0..10 {
            let detections = detect(&cam, &board, &truth, 0.2, &mut noise);
            let pose =
                estimate_marker_pose(&cam, &board, &detections, &Default::default()).unwrap();
            let alt = pose.alternative.as_ref().expect("both solutions");
            let apart = errors(&pose.best.t_camera_marker, &alt.t_camera_marker).0;
            eprintln!(
                "trial {trial}: ratio {:.3}, rms {:.3} / {:.3} px, {:.1} deg apart",
                pose.ambiguity_ratio,
                pose.best.rms_px,
                alt.rms_px,
                apart / DEG
            );
            assert!(
                pose.ambiguous,
                "trial {trial}: ratio {}",
                pose.ambiguity_ratio
            );
            assert!(apart > 2.0 * DEG, "trial {trial}: {} deg", apart / DEG);
        }
    }

    #[test]
    fn a_view_down_the_axis_has_one_minimum() {
        let cam = camera();
        let truth = marker_pose(0.0, 0.0, 0.0, Vector3::new(0.0, 0.0, 5.0));
        let detections = detect(&cam, &tag(), &truth, 0.0, &mut Gaussian::new(0));
        let pose = estimate_marker_pose(&cam, &tag(), &detections, &Default::default()).unwrap();
        assert!(pose.alternative.is_none());
        assert!(!pose.ambiguous);
        let (rot, trans) = errors(&truth, &pose.best.t_camera_marker);
        assert!(rot < 1e-9 && trans < 1e-9, "{rot:e} {trans:e}");
    }

    #[test]
    fn refuses_detections_without_board_tags_duplicates_and_bad_corners() {
        let cam = camera();
        let truth = marker_pose(0.3, 0.1, 0.0, Vector3::new(0.0, 0.0, 5.0));
        let mut detections = detect(&cam, &tag(), &truth, 0.0, &mut Gaussian::new(0));
        let settings = MarkerPoseSettings::default();
        let mut stranger = detections.clone();
        stranger[0].id = 8;
        assert_eq!(
            estimate_marker_pose(&cam, &tag(), &stranger, &settings),
            Err(MarkerPoseError::NoBoardTags { detections: 1 })
        );
        assert_eq!(
            estimate_marker_pose(&cam, &tag(), &[], &settings),
            Err(MarkerPoseError::NoBoardTags { detections: 0 })
        );
        let twice = vec![detections[0].clone(), detections[0].clone()];
        assert_eq!(
            estimate_marker_pose(&cam, &tag(), &twice, &settings),
            Err(MarkerPoseError::DuplicateTag { id: 7 })
        );
        detections[0].corners[2].x = f64::NAN;
        assert_eq!(
            estimate_marker_pose(&cam, &tag(), &detections, &settings),
            Err(MarkerPoseError::NonFiniteCorner { id: 7 })
        );
    }

    #[test]
    fn refine_refuses_mismatched_and_unobservable_inputs() {
        let cam = camera();
        let pose = marker_pose(0.0, 0.0, 0.0, Vector3::new(0.0, 0.0, 5.0));
        let points = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.1, 0.0, 0.0),
            Point3::new(0.2, 0.0, 0.0),
        ];
        let pixels: Vec<_> = points
            .iter()
            .map(|p| cam.project(&(pose * p)).unwrap())
            .collect();
        let lm = LmSettings::default();
        assert!(matches!(
            refine_pose(&cam, &points, &pixels[..2], &pose, &lm),
            Err(MarkerPoseError::LengthMismatch { .. })
        ));
        let mut lifted = points.to_vec();
        lifted.push(Point3::new(0.1, 0.1, 0.05));
        let mut more = pixels.clone();
        more.push(Point2::new(600.0, 500.0));
        assert_eq!(
            planar_pose(&cam, &lifted, &more, &MarkerPoseSettings::default()),
            Err(MarkerPoseError::NotPlanar { index: 3, z: 0.05 })
        );
        // Collinear points leave the rotation about their line free.
        assert_eq!(
            refine_pose(&cam, &points, &pixels, &pose, &lm),
            Err(MarkerPoseError::Unobservable)
        );
    }
}
