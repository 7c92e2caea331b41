//! SO(3) and SE(3): exponential and logarithm, adjoint, and the Jacobians the estimators chain.
//!
//! Conventions, used by every estimator and covariance in this crate (DESIGN.md):
//!
//! - A pose `T_a_b: Isometry3<f64>` maps coordinates in frame b to frame a: `p_a = T_a_b · p_b`.
//! - A tangent vector of SE(3) is a 6-vector ordered **(rotation ω, translation v)**. Pose
//!   covariances are 6×6 in that order.
//! - Perturbations are on the **left**: `T' = exp(δ) · T` ([`retract_left`]). For `T_a_b` the
//!   perturbation δ (and so the covariance) is expressed in frame a, the frame the pose maps into:
//!   the covariance of `T_camera_marker` is that of the marker's pose as seen from the camera.
//! - `exp(ω, v)` is the group exponential: `R = exp([ω]×)`, `t = J_l(ω) · v`, with `J_l` the left
//!   Jacobian of SO(3). So v is not the translation itself except when ω = 0.
//!
//! Small angles: the trigonometric coefficients become 0/0 at θ = 0 and lose digits to
//! cancellation just above it, so below a threshold they are evaluated by their Taylor series.
//! Each threshold is placed where the series' truncation error and the closed form's rounding
//! error are both at the level of 1e-16 in the result, so the two agree where they meet (tested).

use nalgebra::{
    Isometry3, Matrix3, Matrix3x6, Matrix4, Matrix6, Point3, Quaternion, Translation3,
    UnitQuaternion, Vector3, Vector6,
};

/// Below this angle `sin(θ/2)/θ` is evaluated by its series: the closed form is exact for any
/// θ > 0 but divides by zero at θ = 0, and the two-term series is exact to 1e-33 here.
const TINY_ANGLE: f64 = 1e-8;

/// Below this angle the left Jacobian's `(θ − sin θ)/θ³` and its inverse's
/// `1/θ² − cot(θ/2)/(2θ)` are evaluated by their series (truncation ~1e-18 at 1e-2); above it the
/// closed forms' cancellation costs at most ~1e-12 relative, which multiplied by θ² is < 1e-16.
const SERIES_ANGLE: f64 = 1e-2;

/// Below this ‖q_v‖ the quaternion logarithm uses `atan(n/w)/n ≈ (1 − n²/(3w²))/w`.
const TINY_SINE: f64 = 1e-6;

/// `[ω]×`: the skew-symmetric matrix with `[ω]× p = ω × p`.
pub fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// Inverse of [`hat`]: the vector of a skew-symmetric matrix (the symmetric part is ignored).
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

/// The 4×4 Lie-algebra matrix of a tangent vector (ω, v): `[[ω]×, v; 0, 0]`.
pub fn hat6(xi: &Vector6<f64>) -> Matrix4<f64> {
    let mut m = Matrix4::zeros();
    m.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&hat(&rotation_part(xi)));
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&translation_part(xi));
    m
}

/// Inverse of [`hat6`].
pub fn vee6(m: &Matrix4<f64>) -> Vector6<f64> {
    let w = vee(&m.fixed_view::<3, 3>(0, 0).into_owned());
    let v = m.fixed_view::<3, 1>(0, 3).into_owned();
    tangent(&w, &v)
}

/// Assembles a tangent vector from its rotation and translation parts.
pub fn tangent(w: &Vector3<f64>, v: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(w.x, w.y, w.z, v.x, v.y, v.z)
}

/// The rotation part ω of a tangent vector (its first three entries).
pub fn rotation_part(xi: &Vector6<f64>) -> Vector3<f64> {
    xi.fixed_rows::<3>(0).into_owned()
}

/// The translation part v of a tangent vector (its last three entries).
pub fn translation_part(xi: &Vector6<f64>) -> Vector3<f64> {
    xi.fixed_rows::<3>(3).into_owned()
}

/// Exponential of SO(3): the rotation by angle ‖ω‖ about ω.
pub fn exp_so3(w: &Vector3<f64>) -> UnitQuaternion<f64> {
    let theta = w.norm();
    let half = 0.5 * theta;
    let s = if theta < TINY_ANGLE {
        0.5 - theta * theta / 48.0
    } else {
        half.sin() / theta
    };
    UnitQuaternion::new_normalize(Quaternion::new(half.cos(), s * w.x, s * w.y, s * w.z))
}

/// Logarithm of SO(3): the rotation vector with angle in [0, π].
///
/// Works from the quaternion, which stays well conditioned near θ = π where the usual
/// `acos((tr R − 1)/2)` and `(R − Rᵀ)/(2 sin θ)` both lose every digit.
pub fn log_so3(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    // q and −q are the same rotation; w ≥ 0 picks the angle in [0, π].
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n = v.norm();
    let scale = if n < TINY_SINE {
        // 2·atan(n/w)/n with w ≈ 1 here.
        2.0 / w * (1.0 - n * n / (3.0 * w * w))
    } else {
        2.0 * n.atan2(w) / n
    };
    v * scale
}

/// Left Jacobian of SO(3): `exp(ω + dω) ≈ exp(J_l(ω) dω) · exp(ω)`.
pub fn left_jacobian_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let theta = theta2.sqrt();
    let k = hat(w);
    // (1 − cos θ)/θ² written without the cancellation of 1 − cos θ.
    let b = if theta < TINY_ANGLE {
        0.5 - theta2 / 24.0
    } else {
        let s = (0.5 * theta).sin() / theta;
        2.0 * s * s
    };
    let c = if theta < SERIES_ANGLE {
        1.0 / 6.0 - theta2 / 120.0 + theta2 * theta2 / 5040.0
    } else {
        (theta - theta.sin()) / (theta2 * theta)
    };
    Matrix3::identity() + k * b + k * k * c
}

/// Inverse of [`left_jacobian_so3`], valid for ‖ω‖ < 2π (the logarithm's range is ‖ω‖ ≤ π).
pub fn left_jacobian_so3_inv(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let theta = theta2.sqrt();
    let k = hat(w);
    // 1/θ² − (1 + cos θ)/(2θ sin θ), with (1 + cos θ)/sin θ = cot(θ/2) so that θ = π is regular.
    let d = if theta < SERIES_ANGLE {
        1.0 / 12.0 + theta2 / 720.0 + theta2 * theta2 / 30240.0
    } else {
        let half = 0.5 * theta;
        1.0 / theta2 - half.cos() / (half.sin() * 2.0 * theta)
    };
    Matrix3::identity() - k * 0.5 + k * k * d
}

/// Below this angle the coefficients of the SE(3) left Jacobian's Q block are summed from their
/// Taylor series (alternating, twelve terms: the first omitted one is below 1e-25 here). Above
/// it the closed forms lose ~ε/θ² … ε/θ⁴ of their value to cancellation (θ − sin θ,
/// 2θ − 3 sin θ + θ cos θ), which at θ = 0.1 was measured at 2e-14 of ‖v‖; at θ ≥ 1 it is a few ε.
const SE3_SERIES_ANGLE: f64 = 1.0;

/// Barfoot's Q(ω, v), the coupling block of the SE(3) left Jacobian (State Estimation for
/// Robotics, eq. 7.86, with our (rotation, translation) ordering):
///
/// `Q = ½[v] + a([ω][v] + [v][ω] + [ω][v][ω]) + b([ω]²[v] + [v][ω]² − 3[ω][v][ω])
/// + c([ω][v][ω]² + [ω]²[v][ω])`
///
/// with a = (θ − sin θ)/θ³, b = (θ²/2 + cos θ − 1)/θ⁴, c = (2θ − 3 sin θ + θ cos θ)/(2θ⁵).
fn left_jacobian_q(w: &Vector3<f64>, v: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let theta = theta2.sqrt();
    let (a, b, c) = if theta < SE3_SERIES_ANGLE {
        // a = Σ (−θ²)ᵏ/(2k+3)!, b = Σ (−θ²)ᵏ/(2k+4)!, c = ½ Σ (−θ²)ᵏ (1/(2k+4)! − 3/(2k+5)!).
        let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
        let mut power = 1.0;
        let mut fact3 = 6.0; // (2k+3)!
        for k in 0..12 {
            let n = (2 * k + 3) as f64;
            let fact4 = fact3 * (n + 1.0);
            let fact5 = fact4 * (n + 2.0);
            a += power / fact3;
            b += power / fact4;
            c += 0.5 * power * (1.0 / fact4 - 3.0 / fact5);
            power *= -theta2;
            // (2(k+1)+3)! = (2k+5)!.
            fact3 = fact5;
        }
        (a, b, c)
    } else {
        let (s, co) = theta.sin_cos();
        let t4 = theta2 * theta2;
        // θ²/2 + cos θ − 1 = θ²/2 − 2 sin²(θ/2): no cancellation between 1 and cos θ.
        let half = (0.5 * theta).sin();
        (
            (theta - s) / (theta2 * theta),
            (0.5 * theta2 - 2.0 * half * half) / t4,
            (2.0 * theta - 3.0 * s + theta * co) / (2.0 * t4 * theta),
        )
    };
    let p = hat(w);
    let r = hat(v);
    let pr = p * r;
    let rp = r * p;
    let prp = pr * p;
    let pp = p * p;
    r * 0.5 + (pr + rp + prp) * a + (pp * r + rp * p - prp * 3.0) * b + (prp * p + pp * rp) * c
}

/// Left Jacobian of SE(3) in the (rotation, translation) ordering:
/// `exp(ξ + dξ) ≈ exp(J_l(ξ) dξ) · exp(ξ)`. It is `[[J_l(ω), 0], [Q(ω, v), J_l(ω)]]`.
pub fn left_jacobian_se3(xi: &Vector6<f64>) -> Matrix6<f64> {
    let w = rotation_part(xi);
    let jl = left_jacobian_so3(&w);
    let mut j = Matrix6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&jl);
    j.fixed_view_mut::<3, 3>(3, 3).copy_from(&jl);
    j.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&left_jacobian_q(&w, &translation_part(xi)));
    j
}

/// Inverse of [`left_jacobian_se3`]: `log(exp(δ) · exp(ξ)) ≈ ξ + J_l(ξ)⁻¹ δ`, which is what a
/// residual `log(T · T_measured⁻¹)` needs to be differentiated exactly away from zero. In block
/// form `[[J⁻¹, 0], [−J⁻¹ Q J⁻¹, J⁻¹]]` with J the SO(3) left Jacobian; valid for ‖ω‖ < 2π.
pub fn left_jacobian_se3_inv(xi: &Vector6<f64>) -> Matrix6<f64> {
    let w = rotation_part(xi);
    let ji = left_jacobian_so3_inv(&w);
    let q = left_jacobian_q(&w, &translation_part(xi));
    let mut j = Matrix6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&ji);
    j.fixed_view_mut::<3, 3>(3, 3).copy_from(&ji);
    j.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-ji * q * ji));
    j
}

/// Exponential of SE(3) for a tangent vector (ω, v).
pub fn exp_se3(xi: &Vector6<f64>) -> Isometry3<f64> {
    let w = rotation_part(xi);
    let t = left_jacobian_so3(&w) * translation_part(xi);
    Isometry3::from_parts(Translation3::from(t), exp_so3(&w))
}

/// Logarithm of SE(3): the tangent vector (ω, v) with ‖ω‖ ≤ π and `exp_se3(log_se3(T)) = T`.
pub fn log_se3(t: &Isometry3<f64>) -> Vector6<f64> {
    let w = log_so3(&t.rotation);
    let v = left_jacobian_so3_inv(&w) * t.translation.vector;
    tangent(&w, &v)
}

/// Adjoint of a pose in the (rotation, translation) ordering: `exp(Ad_T δ) = T · exp(δ) · T⁻¹`.
///
/// It carries a left perturbation of a pose in frame b into frame a for `T = T_a_b`, and so a
/// covariance: `P_a = Ad_T P_b Ad_Tᵀ`.
pub fn adjoint(t: &Isometry3<f64>) -> Matrix6<f64> {
    let r = t.rotation.to_rotation_matrix().into_inner();
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(hat(&t.translation.vector) * r));
    ad
}

/// `exp(δ) · T`: the pose perturbed on the left.
pub fn retract_left(t: &Isometry3<f64>, delta: &Vector6<f64>) -> Isometry3<f64> {
    exp_se3(delta) * t
}

/// Inverse of [`retract_left`]: the δ with `exp(δ) · from = to`, i.e. `log(to · from⁻¹)`.
/// It is the left error of an estimate `to` of a true pose `from`.
pub fn local_left(from: &Isometry3<f64>, to: &Isometry3<f64>) -> Vector6<f64> {
    log_se3(&(to * from.inverse()))
}

/// Jacobian of a transformed point `p' = T · p` with respect to a left perturbation of T,
/// evaluated from p' itself: `[−[p']×, I]` (3×6).
pub fn point_jacobian_wrt_pose(transformed: &Point3<f64>) -> Matrix3x6<f64> {
    let mut j = Matrix3x6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(-hat(&transformed.coords)));
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    j
}

/// Jacobian of a transformed point `p' = T · p` with respect to p: the rotation matrix of T.
pub fn point_jacobian_wrt_point(t: &Isometry3<f64>) -> Matrix3<f64> {
    t.rotation.to_rotation_matrix().into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Tangent vectors spanning the regimes: zero, below each series threshold, generic, and
    /// rotations just short of π where the logarithm is hardest.
    fn samples() -> Vec<Vector6<f64>> {
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        let mut out = vec![Vector6::zeros()];
        for &angle in &[
            1e-12,
            1e-9,
            3e-7,
            1e-4,
            5e-3,
            2e-2,
            0.4,
            1.3,
            2.9,
            std::f64::consts::PI - 1e-5,
        ] {
            let w = axis * angle;
            out.push(tangent(&w, &Vector3::new(0.7, -1.9, 4.2)));
        }
        out.push(tangent(
            &Vector3::new(-0.2, 0.1, 0.05),
            &Vector3::new(0.0, 0.0, 5.0),
        ));
        out
    }

    fn poses() -> Vec<Isometry3<f64>> {
        samples().iter().map(exp_se3).collect()
    }

    /// Central differences of a vector function of a 3- or 6-vector perturbation.
    fn numeric<const R: usize, const C: usize>(
        f: impl Fn(&nalgebra::SVector<f64, C>) -> nalgebra::SVector<f64, R>,
        h: f64,
    ) -> nalgebra::SMatrix<f64, R, C> {
        let mut j = nalgebra::SMatrix::<f64, R, C>::zeros();
        for k in 0..C {
            let mut e = nalgebra::SVector::<f64, C>::zeros();
            e[k] = h;
            j.set_column(k, &((f(&e) - f(&-e)) / (2.0 * h)));
        }
        j
    }

    fn assert_close<const R: usize, const C: usize>(
        what: &str,
        a: &nalgebra::SMatrix<f64, R, C>,
        b: &nalgebra::SMatrix<f64, R, C>,
        tol: f64,
    ) {
        let err = (a - b).abs().max();
        assert!(err <= tol, "{what}: error {err:e}\n{a}\n{b}");
    }

    #[test]
    fn hat_and_vee_are_inverse_and_hat_is_the_cross_product() {
        let w = Vector3::new(0.3, -1.2, 2.5);
        let p = Vector3::new(-4.0, 0.5, 1.5);
        assert_close("cross", &(hat(&w) * p), &w.cross(&p), 1e-15);
        assert_close("vee", &vee(&hat(&w)), &w, 0.0);
        let xi = Vector6::new(0.1, 0.2, 0.3, 4.0, 5.0, 6.0);
        assert_close("vee6", &vee6(&hat6(&xi)), &xi, 0.0);
    }

    #[test]
    fn exp_matches_the_matrix_exponential_of_hat6() {
        for xi in samples() {
            // exp of the 4×4 algebra element by scaling and squaring of its Taylor series.
            let m = hat6(&xi) / 1024.0;
            let mut e = Matrix4::identity();
            let mut term = Matrix4::identity();
            for k in 1..20 {
                term = term * m / k as f64;
                e += term;
            }
            for _ in 0..10 {
                e = e * e;
            }
            let t = exp_se3(&xi).to_homogeneous();
            assert_close("exp", &t, &e, 1e-9);
        }
    }

    #[test]
    fn log_inverts_exp_including_tiny_and_near_pi_angles() {
        for xi in samples() {
            let back = log_se3(&exp_se3(&xi));
            // The quaternion route keeps full precision even at π − 1e-5 (measured ~1e-15).
            let tol = 1e-13 * (1.0 + xi.norm());
            assert_close("log(exp)", &back, &xi, tol);
        }
    }

    #[test]
    fn exp_inverts_log() {
        for t in poses() {
            let back = exp_se3(&log_se3(&t));
            assert_close(
                "exp(log)",
                &back.to_homogeneous(),
                &t.to_homogeneous(),
                1e-12,
            );
        }
    }

    #[test]
    fn log_so3_is_continuous_through_the_series_threshold() {
        let axis = Vector3::new(1.0, 2.0, -2.0).normalize();
        for &angle in &[0.99 * 2e-6, 2e-6, 1.01 * 2e-6, 1e-3] {
            let w = axis * angle;
            let back = log_so3(&exp_so3(&w));
            assert!((back - w).norm() < 1e-15 * (1.0 + angle), "{angle}: {back}");
        }
    }

    #[test]
    fn adjoint_conjugates_a_perturbation() {
        let delta = Vector6::new(0.02, -0.01, 0.03, 0.1, -0.2, 0.05);
        for t in poses() {
            let lhs = exp_se3(&(adjoint(&t) * delta));
            let rhs = t * exp_se3(&delta) * t.inverse();
            assert_close("Ad", &lhs.to_homogeneous(), &rhs.to_homogeneous(), 1e-12);
        }
    }

    #[test]
    fn left_jacobian_matches_the_derivative_of_exp() {
        for xi in samples() {
            let w = rotation_part(&xi);
            let r = exp_so3(&w);
            let numeric = numeric(
                |dw: &Vector3<f64>| log_so3(&(exp_so3(&(w + dw)) * r.inverse())),
                1e-6,
            );
            assert_close("J_l", &left_jacobian_so3(&w), &numeric, 1e-8);
        }
    }

    #[test]
    fn inverse_left_jacobian_matches_the_derivative_of_log() {
        for xi in samples() {
            let w = rotation_part(&xi);
            if w.norm() > 3.0 {
                // log jumps at π: a perturbation can flip the branch.
                continue;
            }
            let r = exp_so3(&w);
            // log(exp(δ) · R) ≈ log(R) + J_l⁻¹ δ.
            let numeric = numeric(|d: &Vector3<f64>| log_so3(&(exp_so3(d) * r)), 1e-6);
            let analytic = left_jacobian_so3_inv(&w);
            assert_close("J_l⁻¹", &analytic, &numeric, 1e-8);
            assert_close(
                "J_l J_l⁻¹",
                &(left_jacobian_so3(&w) * analytic),
                &Matrix3::identity(),
                1e-14,
            );
        }
    }

    #[test]
    fn left_jacobian_series_and_closed_form_agree_at_the_threshold() {
        let axis = Vector3::new(-0.6, 0.0, 0.8);
        let below = axis * (SERIES_ANGLE * (1.0 - 1e-14));
        let above = axis * (SERIES_ANGLE * (1.0 + 1e-14));
        assert_close(
            "J_l",
            &left_jacobian_so3(&below),
            &left_jacobian_so3(&above),
            1e-15,
        );
        assert_close(
            "J_l⁻¹",
            &left_jacobian_so3_inv(&below),
            &left_jacobian_so3_inv(&above),
            1e-15,
        );
    }

    #[test]
    fn point_jacobian_wrt_a_left_perturbation_matches_finite_differences() {
        let p = Point3::new(0.23, -0.23, 0.0);
        for t in poses() {
            let transformed = t * p;
            let numeric = numeric(|d: &Vector6<f64>| (retract_left(&t, d) * p).coords, 1e-6);
            // Translations reach ~10 m, so 1e-6 steps leave ~1e-9 of truncation and rounding.
            assert_close(
                "d p'/d δ",
                &point_jacobian_wrt_pose(&transformed),
                &numeric,
                1e-8,
            );
        }
    }

    #[test]
    fn point_jacobian_wrt_the_point_matches_finite_differences() {
        let p = Point3::new(0.5, 1.5, -0.25);
        for t in poses() {
            let numeric = numeric(|d: &Vector3<f64>| (t * (p + d)).coords, 1e-6);
            assert_close("d p'/d p", &point_jacobian_wrt_point(&t), &numeric, 1e-9);
        }
    }

    #[test]
    fn se3_left_jacobian_matches_the_derivative_of_exp() {
        for xi in samples() {
            let t = exp_se3(&xi);
            // exp(ξ + d) · exp(ξ)⁻¹ = exp(J_l d) to first order.
            let numeric = numeric(
                |d: &Vector6<f64>| log_se3(&(exp_se3(&(xi + d)) * t.inverse())),
                1e-6,
            );
            assert_close("J_l SE(3)", &left_jacobian_se3(&xi), &numeric, 1e-7);
        }
    }

    #[test]
    fn se3_inverse_left_jacobian_matches_the_derivative_of_log() {
        for xi in samples() {
            if rotation_part(&xi).norm() > 3.0 {
                continue;
            }
            let t = exp_se3(&xi);
            let numeric = numeric(|d: &Vector6<f64>| log_se3(&(exp_se3(d) * t)), 1e-6);
            let analytic = left_jacobian_se3_inv(&xi);
            assert_close("J_l⁻¹ SE(3)", &analytic, &numeric, 1e-7);
            assert_close(
                "J_l J_l⁻¹ SE(3)",
                &(left_jacobian_se3(&xi) * analytic),
                &Matrix6::identity(),
                1e-13,
            );
        }
    }

    #[test]
    fn se3_left_jacobian_series_and_closed_form_agree_at_the_threshold() {
        let w = Vector3::new(0.6, 0.0, -0.8);
        let v = Vector3::new(3.0, -7.0, 2.0);
        let below = tangent(&(w * (SE3_SERIES_ANGLE * (1.0 - 1e-15))), &v);
        let above = tangent(&(w * (SE3_SERIES_ANGLE * (1.0 + 1e-15))), &v);
        assert_close(
            "Q",
            &left_jacobian_se3(&below),
            &left_jacobian_se3(&above),
            1e-13,
        );
    }

    #[test]
    fn local_left_inverts_retract_left() {
        let delta = Vector6::new(-0.3, 0.2, 0.1, 1.0, -2.0, 0.5);
        for t in poses() {
            let back = local_left(&t, &retract_left(&t, &delta));
            assert_close("local(retract)", &back, &delta, 1e-12);
        }
    }
}
