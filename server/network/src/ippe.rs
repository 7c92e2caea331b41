//! Pose of a plane from its image: Infinitesimal Plane-based Pose Estimation (IPPE, Collins &
//! Bartoli, "Infinitesimal Plane-Based Pose Estimation", IJCV 2014), and the classical homography
//! decomposition as the single-solution alternative.
//!
//! Why IPPE: a small or distant plane's pose is ambiguous — two rotations, mirror images about the
//! line of sight, fit the image almost equally well. IPPE returns both in closed form from the
//! homography's first-order behaviour at one point, so the caller can refine both and judge the
//! ambiguity, where the decomposition returns one (often the wrong one at long range) and PnP
//! solvers return whichever their initialisation leads to.
//!
//! Inputs are plane points (x, y) on z = 0 of the marker frame and their images in *normalised*,
//! undistorted coordinates (the caller removes the intrinsics and distortion). Poses are
//! `T_camera_marker`.

use nalgebra::{
    Isometry3, Matrix2, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector2,
    Vector3,
};

use crate::homography::{Homography, HomographyError};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IppeError {
    #[error(transparent)]
    Homography(#[from] HomographyError),
    #[error("degenerate view: {0}")]
    Degenerate(&'static str),
}

/// One of IPPE's two poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IppeSolution {
    /// `T_camera_marker`.
    pub t_camera_marker: Isometry3<f64>,
    /// RMS reprojection error over the points, normalised image units (multiply by f for pixels);
    /// infinite if a point falls behind the camera.
    pub rms_normalized: f64,
}

/// Both IPPE poses of a plane, the better-fitting one first.
///
/// The plane is centred on its points' centroid first: IPPE reads the pose from the homography's
/// value and derivative at one point, and with noisy points the fitted homography is most
/// accurate near their centroid (the choice of Collins & Bartoli's reference code). The centring
/// is undone in the translations.
pub fn ippe(plane: &[Point2<f64>], image: &[Point2<f64>]) -> Result<[IppeSolution; 2], IppeError> {
    if plane.len() != image.len() {
        return Err(HomographyError::LengthMismatch {
            plane: plane.len(),
            image: image.len(),
        }
        .into());
    }
    if plane.len() < 4 {
        return Err(HomographyError::TooFewPoints { got: plane.len() }.into());
    }
    let centroid = plane.iter().fold(Vector2::zeros(), |s, p| s + p.coords) / plane.len() as f64;
    let centred: Vec<Point2<f64>> = plane.iter().map(|p| p - centroid).collect();
    let h = Homography::fit(&centred, image)?;
    let origin = Point2::origin();
    let v = h.map(&origin)?.coords;
    let j = h.jacobian(&origin)?;
    let (r1, r2) = ippe_rotations(&v, &j)?;

    let offset = Vector3::new(centroid.x, centroid.y, 0.0);
    let solve = |r: &Matrix3<f64>| -> Result<IppeSolution, IppeError> {
        let t = translation_least_squares(r, &centred, image)? - r * offset;
        let t_camera_marker = isometry(r, &t);
        Ok(IppeSolution {
            t_camera_marker,
            rms_normalized: rms_normalized(&t_camera_marker, plane, image),
        })
    };
    let (a, b) = (solve(&r1)?, solve(&r2)?);
    Ok(if b.rms_normalized < a.rms_normalized {
        [b, a]
    } else {
        [a, b]
    })
}

/// IPPE's two rotations (Collins & Bartoli's `IPPE_dec`) from the image `v` of the plane's origin
/// and the Jacobian `j` of the plane-to-image homography there.
///
/// `Rv` turns the camera so the line of sight through v becomes its z axis; in that frame the
/// homography's Jacobian at the origin is the rotation's upper-left 2×2 block divided by the
/// origin's depth (`A`). The block's largest singular value is that scale, and a 2×2 block with a unit
/// singular value completes to a rotation in exactly two ways, which differ by the sign of the
/// out-of-plane components (b, c): the two mirror poses.
pub fn ippe_rotations(
    v: &Vector2<f64>,
    j: &Matrix2<f64>,
) -> Result<(Matrix3<f64>, Matrix3<f64>), IppeError> {
    let t = v.norm();
    let rv = if t < f64::EPSILON {
        // The origin is on the optical axis: the camera needs no turning.
        Matrix3::identity()
    } else {
        let s = (t * t + 1.0).sqrt();
        let (cos, sin) = (1.0 / s, t / s);
        let k = Matrix3::new(0.0, 0.0, v.x, 0.0, 0.0, v.y, -v.x, -v.y, 0.0) / t;
        Matrix3::identity() + k * sin + k * k * (1.0 - cos)
    };
    // B = [I₂ | −v] · Rv[:, 0..2].
    let b_mat = rv.fixed_view::<2, 2>(0, 0) - v * rv.fixed_view::<1, 2>(2, 0);
    let b_inv = b_mat.try_inverse().ok_or(IppeError::Degenerate(
        "the line of sight is parallel to the image plane",
    ))?;
    let a = b_inv * j;
    let aa = a * a.transpose();
    let gamma2 = 0.5
        * (aa[(0, 0)]
            + aa[(1, 1)]
            + ((aa[(0, 0)] - aa[(1, 1)]).powi(2) + 4.0 * aa[(0, 1)].powi(2)).sqrt());
    let gamma = gamma2.sqrt();
    if !(gamma.is_finite() && gamma > 0.0) {
        return Err(IppeError::Degenerate(
            "the homography's Jacobian at the origin vanishes",
        ));
    }
    let r22 = a / gamma;
    // I − R22ᵀR22 has rank one (R22's largest singular value is 1): b bᵀ. Rounding can push
    // its diagonal a hair below zero.
    let h = Matrix2::identity() - r22.transpose() * r22;
    let mut b = Vector2::new(h[(0, 0)].max(0.0).sqrt(), h[(1, 1)].max(0.0).sqrt());
    if h[(0, 1)] < 0.0 {
        b.y = -b.y;
    }
    let col0 = Vector3::new(r22[(0, 0)], r22[(1, 0)], b.x);
    let col1 = Vector3::new(r22[(0, 1)], r22[(1, 1)], b.y);
    let d = col0.cross(&col1);
    let (c, a3) = (Vector2::new(d.x, d.y), d.z);
    let first = Matrix3::new(
        r22[(0, 0)],
        r22[(0, 1)],
        c.x,
        r22[(1, 0)],
        r22[(1, 1)],
        c.y,
        b.x,
        b.y,
        a3,
    );
    let second = Matrix3::new(
        r22[(0, 0)],
        r22[(0, 1)],
        -c.x,
        r22[(1, 0)],
        r22[(1, 1)],
        -c.y,
        -b.x,
        -b.y,
        a3,
    );
    Ok((rv * first, rv * second))
}

/// The translation that, with rotation `r`, best fits the images in the linear (algebraic)
/// sense: each point gives `u (Pz + tz) = Px + tx`, `v (Pz + tz) = Py + ty` with P = R·p.
/// Linear, so closed form; the pixel-error refinement comes after.
fn translation_least_squares(
    r: &Matrix3<f64>,
    plane: &[Point2<f64>],
    image: &[Point2<f64>],
) -> Result<Vector3<f64>, IppeError> {
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for (p, q) in plane.iter().zip(image) {
        let pr = r * Vector3::new(p.x, p.y, 0.0);
        let rows = [
            (Vector3::new(1.0, 0.0, -q.x), q.x * pr.z - pr.x),
            (Vector3::new(0.0, 1.0, -q.y), q.y * pr.z - pr.y),
        ];
        for (a, b) in rows {
            ata += a * a.transpose();
            atb += a * b;
        }
    }
    ata.cholesky()
        .map(|c| c.solve(&atb))
        .ok_or(IppeError::Degenerate("the translation is not determined"))
}

/// The pose of a plane from its homography to *normalised* image coordinates (H = K⁻¹·H_pixels):
/// `r1 = λ h1`, `r2 = λ h2`, `r3 = r1 × r2`, `t = λ h3`, with λ = 2/(‖h1‖ + ‖h2‖) signed to put
/// the plane in front of the camera, and [r1 r2 r3] projected onto the nearest rotation by SVD.
///
/// One solution only, and with noise its rotation is the worse-conditioned of IPPE's: prefer
/// [`ippe`] for poses; this is here as the textbook reference and a cross-check.
pub fn pose_from_homography(h: &Homography) -> Result<Isometry3<f64>, IppeError> {
    let m = h.matrix();
    let (h1, h2, h3) = (
        m.column(0).into_owned(),
        m.column(1).into_owned(),
        m.column(2).into_owned(),
    );
    let mut lambda = 2.0 / (h1.norm() + h2.norm());
    if !lambda.is_finite() {
        return Err(IppeError::Degenerate("the homography has no plane axes"));
    }
    if h3.z < 0.0 {
        lambda = -lambda;
    }
    let (r1, r2) = (h1 * lambda, h2 * lambda);
    let approx = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    let svd = approx.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(IppeError::Degenerate("the rotation's SVD failed"));
    };
    let mut r = u * v_t;
    if r.determinant() < 0.0 {
        // Flip the axis of the smallest singular value, the one the data constrain least.
        let k = svd.singular_values.imin();
        let mut u = u;
        u.column_mut(k).neg_mut();
        r = u * v_t;
    }
    Ok(isometry(&r, &(h3 * lambda)))
}

/// RMS distance between the normalised images of the plane points under a pose and the observed
/// ones; infinite if a point is behind the camera.
pub fn rms_normalized(
    t_camera_marker: &Isometry3<f64>,
    plane: &[Point2<f64>],
    image: &[Point2<f64>],
) -> f64 {
    let mut sum = 0.0;
    for (p, q) in plane.iter().zip(image) {
        let x = t_camera_marker * Point3::new(p.x, p.y, 0.0);
        if x.z <= 0.0 {
            return f64::INFINITY;
        }
        sum += (Vector2::new(x.x / x.z, x.y / x.z) - q.coords).norm_squared();
    }
    (sum / plane.len() as f64).sqrt()
}

fn isometry(r: &Matrix3<f64>, t: &Vector3<f64>) -> Isometry3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    Isometry3::from_parts(Translation3::from(*t), q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::local_left;
    use crate::testing::{Gaussian, marker_pose, normalised_view};

    fn square(size: f64, centre: Vector2<f64>) -> Vec<Point2<f64>> {
        let h = size / 2.0;
        [(-h, h), (h, h), (h, -h), (-h, -h)]
            .iter()
            .map(|&(x, y)| Point2::new(centre.x + x, centre.y + y))
            .collect()
    }

    /// A named view: the true pose and the plane points seen.
    type View = (&'static str, Isometry3<f64>, Vec<Point2<f64>>);

    fn views() -> Vec<View> {
        let deg = std::f64::consts::PI / 180.0;
        let tag = square(0.46, Vector2::zeros());
        let mut board = square(0.46, Vector2::new(-0.28, -0.28));
        board.extend(square(0.46, Vector2::new(0.28, 0.28)));
        vec![
            (
                "fronto-parallel on axis",
                marker_pose(0.0, 0.0, 0.0, Vector3::new(0.0, 0.0, 5.0)),
                tag.clone(),
            ),
            (
                "oblique",
                marker_pose(
                    40.0 * deg,
                    -25.0 * deg,
                    10.0 * deg,
                    Vector3::new(0.4, -0.3, 5.0),
                ),
                tag.clone(),
            ),
            (
                "rolled, off axis, far",
                marker_pose(
                    -15.0 * deg,
                    30.0 * deg,
                    120.0 * deg,
                    Vector3::new(-2.0, 1.2, 14.0),
                ),
                tag,
            ),
            (
                "off-centre points",
                marker_pose(
                    20.0 * deg,
                    35.0 * deg,
                    -5.0 * deg,
                    Vector3::new(0.3, 0.2, 3.0),
                ),
                board,
            ),
        ]
    }

    fn pose_error(truth: &Isometry3<f64>, estimate: &Isometry3<f64>) -> (f64, f64) {
        let d = local_left(truth, estimate);
        let rot = d.fixed_rows::<3>(0).norm();
        let trans = (estimate.translation.vector - truth.translation.vector).norm();
        (rot, trans)
    }

    #[test]
    fn ippe_recovers_noise_free_views_exactly() {
        for (name, truth, plane) in views() {
            let image = normalised_view(&truth, &plane);
            let [best, _] = ippe(&plane, &image).unwrap();
            let (rot, trans) = pose_error(&truth, &best.t_camera_marker);
            assert!(
                rot < 1e-9 && trans < 1e-9,
                "{name}: {rot:e} rad, {trans:e} m"
            );
            assert!(
                best.rms_normalized < 1e-12,
                "{name}: {}",
                best.rms_normalized
            );
        }
    }

    #[test]
    fn homography_decomposition_recovers_noise_free_views_exactly() {
        for (name, truth, plane) in views() {
            let image = normalised_view(&truth, &plane);
            let h = Homography::fit(&plane, &image).unwrap();
            let pose = pose_from_homography(&h).unwrap();
            let (rot, trans) = pose_error(&truth, &pose);
            assert!(
                rot < 1e-9 && trans < 1e-9,
                "{name}: {rot:e} rad, {trans:e} m"
            );
        }
    }

    #[test]
    fn oblique_views_give_two_distinct_solutions_and_the_true_one_fits_better() {
        let deg = std::f64::consts::PI / 180.0;
        let truth = marker_pose(35.0 * deg, 10.0 * deg, 0.0, Vector3::new(0.5, 0.2, 6.0));
        let plane = square(0.46, Vector2::zeros());
        let clean = normalised_view(&truth, &plane);
        let mut noise = Gaussian::new(11);
        // 0.2 px at f = 1731 px.
        let sigma = 0.2 / 1731.0;
        let noisy: Vec<_> = clean.iter().map(|q| q + noise.vector2() * sigma).collect();
        for (label, image) in [("clean", clean), ("noisy", noisy)] {
            let [first, second] = ippe(&plane, &image).unwrap();
            let (rot_first, _) = pose_error(&truth, &first.t_camera_marker);
            let (rot_second, _) = pose_error(&truth, &second.t_camera_marker);
            let apart = pose_error(&first.t_camera_marker, &second.t_camera_marker).0;
            assert!(apart > 20.0 * deg, "{label}: solutions {apart} rad apart");
            assert!(
                rot_first < 1.0 * deg,
                "{label}: best is {rot_first} rad off"
            );
            assert!(rot_second > 20.0 * deg, "{label}");
            assert!(
                second.rms_normalized > 10.0 * first.rms_normalized.max(sigma / 10.0),
                "{label}: {} vs {}",
                first.rms_normalized,
                second.rms_normalized
            );
        }
    }

    #[test]
    fn rotations_are_proper_and_orthonormal_under_noise() {
        let deg = std::f64::consts::PI / 180.0;
        let truth = marker_pose(5.0 * deg, -3.0 * deg, 0.3, Vector3::new(0.1, 0.0, 12.0));
        let plane = square(0.2, Vector2::zeros());
        let mut noise = Gaussian::new(3);
        let image: Vec<_> = normalised_view(&truth, &plane)
            .iter()
            .map(|q| q + noise.vector2() * (0.5 / 1731.0))
            .collect();
        let h = Homography::fit(&plane, &image).unwrap();
        let j = h.jacobian(&Point2::origin()).unwrap();
        let v = h.map(&Point2::origin()).unwrap().coords;
        let (r1, r2) = ippe_rotations(&v, &j).unwrap();
        for r in [r1, r2] {
            assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-12);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn refuses_too_few_points() {
        let plane = square(0.2, Vector2::zeros());
        let image = plane.clone();
        assert_eq!(
            ippe(&plane[..3], &image[..3]),
            Err(IppeError::Homography(HomographyError::TooFewPoints {
                got: 3
            }))
        );
    }
}
