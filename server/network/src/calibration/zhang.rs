//! Zhang's closed-form initialisation of the intrinsics (zero skew) and of each view's pose.

use digsight_vision::Intrinsics;
use nalgebra::{DMatrix, Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::CalibrationError;

/// Smallest ratio of the constraint system's second-smallest to largest singular value we
/// accept: below it the null space of the constraints is (close to) two-dimensional, which is
/// what views that differ only by a rotation about the optical axis, or all fronto-parallel
/// views, give.
const NULL_SPACE_RATIO: f64 = 1e-7;

/// `v_ij` of Zhang's paper for the zero-skew unknowns `b = [B11, B22, B13, B23, B33]`.
fn v(h: &Matrix3<f64>, i: usize, j: usize) -> [f64; 5] {
    let (hi, hj) = (h.column(i), h.column(j));
    [
        hi[0] * hj[0],
        hi[1] * hj[1],
        hi[2] * hj[0] + hi[0] * hj[2],
        hi[2] * hj[1] + hi[1] * hj[2],
        hi[2] * hj[2],
    ]
}

/// fx, fy, cx, cy from the plane-to-pixel homographies of at least three views (two would do
/// with zero skew when they are well placed; three are asked for). `scale` is a pixel scale used
/// to condition the system (e.g. the image width + height) and `centre` the image centre.
///
/// Pixels are first mapped by `T = [s, 0, −s·cx₀; 0, s, −s·cy₀; 0, 0, 1]`, which keeps zero
/// skew (`T K` is again upper triangular with zero skew), so `K = T⁻¹ K'`.
pub fn zhang_intrinsics(
    homographies: &[Matrix3<f64>],
    centre: (f64, f64),
    scale: f64,
) -> Result<Intrinsics, CalibrationError> {
    if homographies.len() < 3 {
        return Err(CalibrationError::Degenerate(format!(
            "Zhang's initialisation needs 3 homographies, got {}",
            homographies.len()
        )));
    }
    let s = 1.0 / scale;
    let t = Matrix3::new(s, 0.0, -s * centre.0, 0.0, s, -s * centre.1, 0.0, 0.0, 1.0);
    let n = homographies.len();
    let mut a = DMatrix::<f64>::zeros((2 * n).max(5), 5);
    for (k, h) in homographies.iter().enumerate() {
        let hn = t * h;
        let hn = hn / hn.norm();
        let v12 = v(&hn, 0, 1);
        let v11 = v(&hn, 0, 0);
        let v22 = v(&hn, 1, 1);
        for c in 0..5 {
            a[(2 * k, c)] = v12[c];
            a[(2 * k + 1, c)] = v11[c] - v22[c];
        }
    }
    let svd = a.svd(false, true);
    let v_t = svd
        .v_t
        .ok_or_else(|| CalibrationError::Degenerate("SVD failed".into()))?;
    let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
    order.sort_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]));
    let (s0, s1) = (svd.singular_values[order[0]], svd.singular_values[order[1]]);
    let largest = svd.singular_values[order[4]];
    if s1 < NULL_SPACE_RATIO * largest {
        return Err(CalibrationError::Degenerate(format!(
            "the views do not determine the intrinsics (constraint singular values {s0:e}, \
             {s1:e} of {largest:e}): too similar orientations or all fronto-parallel"
        )));
    }
    let mut b = v_t.row(order[0]).transpose();
    if b[0] < 0.0 {
        b = -b;
    }
    let (b11, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4]);
    if b11 <= 0.0 || b22 <= 0.0 {
        return Err(CalibrationError::Degenerate(format!(
            "B is not positive definite (B11 = {b11:e}, B22 = {b22:e})"
        )));
    }
    let cx = -b13 / b11;
    let cy = -b23 / b22;
    let lambda = b33 - b11 * cx * cx - b22 * cy * cy;
    if lambda / b11 <= 0.0 {
        return Err(CalibrationError::Degenerate(format!(
            "B gives no real focal length (λ = {lambda:e})"
        )));
    }
    let fx = (lambda / b11).sqrt();
    let fy = (lambda / b22).sqrt();
    // Undo the conditioning: K = T⁻¹ K'.
    Ok(Intrinsics {
        fx: fx * scale,
        fy: fy * scale,
        cx: cx * scale + centre.0,
        cy: cy * scale + centre.1,
    })
}

/// The pose `T_camera_board` of a board whose plane-to-pixel homography is `h`, for a camera
/// with intrinsics `k`: `[r1 r2 t] ∝ K⁻¹H`, scaled by the mean of ‖K⁻¹h1‖ and ‖K⁻¹h2‖, signed so
/// the board is in front of the camera, and the rotation `[r1 r2 r1×r2]` made orthonormal by SVD.
pub fn pose_from_homography_k(
    k: &Intrinsics,
    h: &Matrix3<f64>,
) -> Result<Isometry3<f64>, CalibrationError> {
    let k_inv = Matrix3::new(
        1.0 / k.fx,
        0.0,
        -k.cx / k.fx,
        0.0,
        1.0 / k.fy,
        -k.cy / k.fy,
        0.0,
        0.0,
        1.0,
    );
    let m = k_inv * h;
    let n1 = m.column(0).norm();
    let n2 = m.column(1).norm();
    if !(n1 > 0.0 && n2 > 0.0) {
        return Err(CalibrationError::Degenerate(
            "homography has a null column".into(),
        ));
    }
    let mut lambda = 2.0 / (n1 + n2);
    if m[(2, 2)] < 0.0 {
        lambda = -lambda;
    }
    let r1: Vector3<f64> = m.column(0) * lambda;
    let r2: Vector3<f64> = m.column(1) * lambda;
    let t: Vector3<f64> = m.column(2) * lambda;
    let r = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    let svd = r.svd(true, true);
    let (u, v_t) = (
        svd.u
            .ok_or_else(|| CalibrationError::Degenerate("SVD failed".into()))?,
        svd.v_t
            .ok_or_else(|| CalibrationError::Degenerate("SVD failed".into()))?,
    );
    let mut rot = u * v_t;
    if rot.determinant() < 0.0 {
        let mut d = Matrix3::identity();
        d[(2, 2)] = -1.0;
        rot = u * d * v_t;
    }
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rot));
    Ok(Isometry3::from_parts(Translation3::from(t), q))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn k_true() -> Intrinsics {
        Intrinsics {
            fx: 1731.0,
            fy: 1729.0,
            cx: 641.3,
            cy: 478.8,
        }
    }

    fn kmat(k: &Intrinsics) -> Matrix3<f64> {
        Matrix3::new(k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0)
    }

    fn poses() -> Vec<Isometry3<f64>> {
        [
            (0.4, 0.1, 0.0, 1.0),
            (-0.3, 0.5, 0.2, 1.2),
            (0.2, -0.6, -0.3, 0.9),
            (-0.5, -0.2, 0.5, 1.4),
            (0.6, 0.4, 0.1, 1.1),
        ]
        .iter()
        .map(|&(a, b, c, d)| {
            Isometry3::from_parts(
                Translation3::new(0.05 * c, -0.04 * a, d),
                UnitQuaternion::from_euler_angles(a, b, c),
            )
        })
        .collect()
    }

    /// H = K [r1 r2 t], arbitrarily scaled.
    fn homography(k: &Intrinsics, pose: &Isometry3<f64>, scale: f64) -> Matrix3<f64> {
        let r = pose.rotation.to_rotation_matrix().into_inner();
        let t = pose.translation.vector;
        kmat(k) * Matrix3::from_columns(&[r.column(0).into(), r.column(1).into(), t]) * scale
    }

    #[test]
    fn zhang_recovers_k_exactly_from_noise_free_homographies() {
        let k = k_true();
        let hs: Vec<_> = poses()
            .iter()
            .enumerate()
            .map(|(i, p)| homography(&k, p, if i.is_multiple_of(2) { 3.7 } else { -0.02 }))
            .collect();
        let est = zhang_intrinsics(&hs, (639.5, 479.5), 2240.0).unwrap();
        for (name, e, t) in [
            ("fx", est.fx, k.fx),
            ("fy", est.fy, k.fy),
            ("cx", est.cx, k.cx),
            ("cy", est.cy, k.cy),
        ] {
            assert!(((e - t) / t).abs() < 1e-6, "{name}: {e} vs {t}");
        }
        for (p, h) in poses().iter().zip(&hs) {
            let back = pose_from_homography_k(&est, h).unwrap();
            let d = crate::se3::local_left(p, &back);
            assert!(d.norm() < 1e-6, "pose error {d}");
        }
    }

    #[test]
    fn parallel_views_are_degenerate() {
        let k = k_true();
        // All fronto-parallel (rotations about the optical axis only): focal length undetermined.
        let hs: Vec<_> = [0.0, 0.5, 1.0, 1.5]
            .iter()
            .map(|&a| {
                let p = Isometry3::from_parts(
                    Translation3::new(0.1 * a, 0.0, 1.0),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a),
                );
                homography(&k, &p, 1.0)
            })
            .collect();
        assert!(matches!(
            zhang_intrinsics(&hs, (639.5, 479.5), 2240.0),
            Err(CalibrationError::Degenerate(_))
        ));
    }
}
