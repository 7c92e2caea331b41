//! Machine kinematics on a realistic 20-t excavator: the bucket pin ~11 m from the world origin,
//! a camera-network-like pin-pose covariance (≈1 mrad, ≈3 mm), a 0.5–4.5 V potentiometer on a
//! 1.03 m stroke and a 1.0 m wide bucket with 2 mm calibration σ per tooth.
//!
//! Run with `--nocapture` to see the figures.

use digsight_guidance::kinematics::{
    AngleMap, AnglePolynomial, BucketModel, Kinematics, KinematicsError, LinkageAngle, Matrix9,
    ToothPoint, pin_pose_in_world, tooth_world_jacobians,
};
use digsight_guidance::linkage::{LinkageDimensions, PotentiometerMap};
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Matrix6, Point2, Point3, SMatrix, SVector,
    SymmetricEigen, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

/// 4 V over the 1.03 m stroke, 0.5 V at zero stroke.
const VOLTS_PER_METRE: f64 = 4.0 / 1.03;
const READING_SIGMA: f64 = 0.002;
const ANGLE_SIGMA: f64 = 1e-3;

// ---------------------------------------------------------------------------------------------
// SE(3) bits for building truths (the network crate's conventions, re-derived here)
// ---------------------------------------------------------------------------------------------

fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// Group exponential of (ω, v): `R = exp([ω]×)`, `t = J_l(ω)·v`.
fn exp_se3(xi: &Vector6<f64>) -> Isometry3<f64> {
    let w = Vector3::new(xi[0], xi[1], xi[2]);
    let v = Vector3::new(xi[3], xi[4], xi[5]);
    let theta = w.norm();
    let k = hat(&w);
    let jl = if theta < 1e-6 {
        Matrix3::identity() + k * 0.5 + k * k / 6.0
    } else {
        Matrix3::identity()
            + k * ((1.0 - theta.cos()) / theta.powi(2))
            + k * k * ((theta - theta.sin()) / theta.powi(3))
    };
    Isometry3::from_parts(
        Translation3::from(jl * v),
        UnitQuaternion::from_scaled_axis(w),
    )
}

fn adjoint(t: &Isometry3<f64>) -> Matrix6<f64> {
    let r = t.rotation.to_rotation_matrix().into_inner();
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(hat(&t.translation.vector) * r));
    ad
}

/// First-order left error `δ` with `to ≈ exp(δ)·from`, good to O(|δ|²).
fn left_error(from: &Isometry3<f64>, to: &Isometry3<f64>) -> Vector6<f64> {
    let d = to * from.inverse();
    let w = d.rotation.scaled_axis();
    let v = d.translation.vector;
    Vector6::new(w.x, w.y, w.z, v.x, v.y, v.z)
}

// ---------------------------------------------------------------------------------------------
// The machine
// ---------------------------------------------------------------------------------------------

/// The linkage tests' 20-t backhoe.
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

fn linkage_angle(sign: f64, offset: f64) -> LinkageAngle {
    LinkageAngle::new(
        excavator_20t(),
        1.0 / VOLTS_PER_METRE,
        -0.5 / VOLTS_PER_METRE,
        sign,
        offset,
    )
    .expect("valid linkage")
}

/// A cubic fitted to the linkage over the stroke, as a stick calibration would.
fn polynomial_map() -> PotentiometerMap {
    let linkage = linkage_angle(1.0, 0.0);
    let samples: Vec<(f64, f64)> = (0..40)
        .map(|i| {
            let v = 0.5 + 4.0 * i as f64 / 39.0;
            (v, linkage.evaluate(v).expect("in stroke").0)
        })
        .collect();
    PotentiometerMap::fit(&samples, 3).expect("well-posed fit")
}

/// Random SPD matrix with the given σ's and moderate correlations.
fn covariance<const N: usize>(rng: &mut StdRng, sigmas: [f64; N]) -> SMatrix<f64, N, N> {
    let a = SMatrix::<f64, N, N>::from_fn(|_, _| rng.random_range(-0.4..0.4))
        + SMatrix::<f64, N, N>::identity();
    let c = a * a.transpose();
    let s = SMatrix::<f64, N, N>::from_fn(|i, j| {
        sigmas[i] * sigmas[j] / (c[(i, i)] * c[(j, j)]).sqrt()
    });
    c.component_mul(&s)
}

fn tooth_points(rng: &mut StdRng) -> [ToothPoint; 3] {
    // Bucket frame: x from the pin to the centre tooth (1.45 m), z along the pin axis from the
    // left tooth to the right one; a 1.0 m wide bucket, outer teeth slightly behind.
    let positions = [
        Point3::new(1.44, -0.02, -0.50),
        Point3::new(1.45, 0.0, 0.0),
        Point3::new(1.44, -0.02, 0.50),
    ];
    positions.map(|p| ToothPoint {
        position_bucket: p,
        covariance: covariance(rng, [0.002, 0.002, 0.002]),
    })
}

fn bucket_model(angle: AngleMap, rng: &mut StdRng) -> BucketModel {
    BucketModel {
        angle,
        teeth: tooth_points(rng),
        angle_sigma: ANGLE_SIGMA,
        reading_margin: 0.05,
    }
}

/// Pin pose ~11 m from the origin: pin axis horizontal, pin x 35° below the horizontal in the
/// vertical stick plane, yawed 30°; its covariance from a
/// local one (1 mrad, 3 mm, correlated) carried into the world frame as the network reports it.
fn pin_pose(rng: &mut StdRng) -> (Isometry3<f64>, Matrix6<f64>) {
    let rotation = UnitQuaternion::from_euler_angles(0.0, 0.0, 30f64.to_radians())
        * UnitQuaternion::from_euler_angles(90f64.to_radians(), 0.0, 0.0)
        * UnitQuaternion::from_euler_angles(0.0, 0.0, -35f64.to_radians());
    let t = Isometry3::from_parts(Translation3::new(9.2, 5.7, 2.3), rotation);
    let local = covariance(rng, [1e-3, 1e-3, 1e-3, 0.003, 0.003, 0.003]);
    let ad = adjoint(&t);
    (t, ad * local * ad.transpose())
}

fn sample<const N: usize>(rng: &mut StdRng, cov: &SMatrix<f64, N, N>) -> SVector<f64, N> {
    // Eigen-decomposition (not Cholesky) so positive semi-definite covariances work too.
    let eig = SymmetricEigen::new(DMatrix::from_fn(N, N, |i, j| cov[(i, j)]));
    let z = DVector::from_fn(N, |i, _| {
        eig.eigenvalues[i].max(0.0).sqrt() * rng.sample::<f64, _>(StandardNormal)
    });
    let x = eig.eigenvectors * z;
    SVector::<f64, N>::from_fn(|i, _| x[i])
}

fn relative_error<const R: usize, const C: usize>(
    numeric: &SMatrix<f64, R, C>,
    analytic: &SMatrix<f64, R, C>,
) -> f64 {
    (numeric - analytic).norm() / analytic.norm()
}

// ---------------------------------------------------------------------------------------------
// Jacobians
// ---------------------------------------------------------------------------------------------

#[test]
fn tooth_jacobians_match_central_differences() {
    let mut rng = StdRng::seed_from_u64(1);
    let (t, _) = pin_pose(&mut rng);
    let tooth = Point3::new(1.44, -0.02, 0.5);
    let mut worst = [0.0f64; 3];
    for theta in [-2.5, -1.2, -0.3, 0.4] {
        let (_, jac) = tooth_world_jacobians(&t, theta, &tooth);

        let h = 1e-6;
        let mut pose = SMatrix::<f64, 3, 6>::zeros();
        for i in 0..6 {
            let mut d = Vector6::zeros();
            d[i] = h;
            let plus = tooth_world_jacobians(&(exp_se3(&d) * t), theta, &tooth).0;
            let minus = tooth_world_jacobians(&(exp_se3(&-d) * t), theta, &tooth).0;
            pose.set_column(i, &((plus - minus) / (2.0 * h)));
        }
        let plus = tooth_world_jacobians(&t, theta + h, &tooth).0;
        let minus = tooth_world_jacobians(&t, theta - h, &tooth).0;
        let dtheta = (plus - minus) / (2.0 * h);
        let mut dtooth = Matrix3::zeros();
        for i in 0..3 {
            let mut e = Vector3::zeros();
            e[i] = h;
            let plus = tooth_world_jacobians(&t, theta, &(tooth + e)).0;
            let minus = tooth_world_jacobians(&t, theta, &(tooth - e)).0;
            dtooth.set_column(i, &((plus - minus) / (2.0 * h)));
        }
        worst[0] = worst[0].max(relative_error(&pose, &jac.pose));
        worst[1] = worst[1].max(relative_error(&dtheta, &jac.theta));
        worst[2] = worst[2].max(relative_error(&dtooth, &jac.tooth));
    }
    println!(
        "tooth Jacobians vs central differences, max relative error: pose {:.1e}, θ {:.1e}, \
         tooth point {:.1e}",
        worst[0], worst[1], worst[2]
    );
    assert!(worst.iter().all(|&e| e < 1e-7), "{worst:?}");
}

/// d(θ)/d(reading) of both maps, and the whole chain reading → teeth through `kinematics`.
#[test]
fn reading_derivatives_match_central_differences() {
    let mut rng = StdRng::seed_from_u64(2);
    let (t, p) = pin_pose(&mut rng);
    let maps = [
        (
            "polynomial",
            AngleMap::Polynomial(AnglePolynomial::from(&polynomial_map())),
        ),
        ("linkage", AngleMap::Linkage(linkage_angle(-1.0, 0.7))),
    ];
    for (name, map) in maps {
        let model = bucket_model(map, &mut rng);
        let (mut worst_map, mut worst_chain) = (0.0f64, 0.0f64);
        for i in 1..40 {
            let v = 0.5 + 4.0 * i as f64 / 40.0;
            let h = 1e-5;
            let (_, slope) = model.angle.evaluate(v).expect("in range");
            let numeric = (model.angle.evaluate(v + h).expect("in range").0
                - model.angle.evaluate(v - h).expect("in range").0)
                / (2.0 * h);
            worst_map = worst_map.max((numeric - slope).abs() / slope.abs());

            let k = model.kinematics(&t, &p, v, READING_SIGMA).expect("valid");
            let kp = model
                .kinematics(&t, &p, v + h, READING_SIGMA)
                .expect("valid");
            let km = model
                .kinematics(&t, &p, v - h, READING_SIGMA)
                .expect("valid");
            for tooth in 0..3 {
                let numeric = (kp.teeth[tooth].position - km.teeth[tooth].position) / (2.0 * h);
                let (_, jac) = tooth_world_jacobians(
                    &t,
                    k.bucket_angle.theta,
                    &model.teeth[tooth].position_bucket,
                );
                let analytic = jac.theta * k.bucket_angle.dtheta_dreading;
                worst_chain = worst_chain.max(relative_error(&numeric, &analytic));
            }
        }
        println!(
            "{name}: dθ/dreading max relative error {worst_map:.1e}; reading → teeth {worst_chain:.1e}"
        );
        assert!(worst_map < 1e-7 && worst_chain < 1e-7);
    }
}

// ---------------------------------------------------------------------------------------------
// Consistency with the linkage
// ---------------------------------------------------------------------------------------------

/// With the pin frame = the linkage's stick frame moved to B (sign +1), or additionally turned
/// over about x (sign −1, bucket y flipped), the teeth are `LinkageDimensions::teeth`.
#[test]
fn noise_free_teeth_agree_with_the_linkage() {
    let mut rng = StdRng::seed_from_u64(3);
    let dims = excavator_20t();
    let (t_world_stick, p) = pin_pose(&mut rng);
    let mut worst: f64 = 0.0;
    for sign in [1.0, -1.0] {
        let flip = if sign > 0.0 {
            UnitQuaternion::identity()
        } else {
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0)
        };
        let t_world_pin =
            t_world_stick * Isometry3::from_parts(Translation3::new(dims.b.x, dims.b.y, 0.0), flip);
        let model = bucket_model(AngleMap::Linkage(linkage_angle(sign, 0.0)), &mut rng);
        for i in 0..=20 {
            let stroke = dims.max_stroke * i as f64 / 20.0;
            let reading = 0.5 + stroke * VOLTS_PER_METRE;
            let k = model
                .kinematics(&t_world_pin, &p, reading, 0.0)
                .expect("valid");
            let in_plane: Vec<Point2<f64>> = model
                .teeth
                .iter()
                .map(|t| Point2::new(t.position_bucket.x, sign * t.position_bucket.y))
                .collect();
            let expected = dims.teeth(stroke, &in_plane).expect("in stroke");
            for (tooth, (e, tp)) in k.teeth.iter().zip(expected.iter().zip(&model.teeth)) {
                let z = sign * tp.position_bucket.z;
                let world = t_world_stick * Point3::new(e.x, e.y, z);
                worst = worst.max((tooth.position - world).norm());
            }
        }
    }
    println!("teeth vs LinkageDimensions::teeth, max deviation {worst:.1e} m");
    assert!(worst < 1e-12);
}

// ---------------------------------------------------------------------------------------------
// Monte Carlo
// ---------------------------------------------------------------------------------------------

/// χ²(n) quantile by Wilson–Hilferty (accurate to <0.1 % for the n ≥ 6000 used here).
fn chi2_quantile(n: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * n);
    n * (1.0 - a + z * a.sqrt()).powi(3)
}

/// 99 % band of the mean of `draws` χ²(dof) values.
fn mean_nees_band(dof: usize, draws: usize) -> (f64, f64) {
    let n = (dof * draws) as f64;
    const Z: f64 = 2.575_829;
    (
        chi2_quantile(n, -Z) / draws as f64,
        chi2_quantile(n, Z) / draws as f64,
    )
}

struct Draw {
    estimate: Kinematics,
    truth: [Point3<f64>; 3],
    true_slope: f64,
}

/// One draw: true machine fixed; the estimate sees a perturbed pose, reading and teeth.
fn draw(
    rng: &mut StdRng,
    model: &BucketModel,
    t_true: &Isometry3<f64>,
    p: &Matrix6<f64>,
    reading: f64,
) -> Draw {
    let theta_true = model.angle.evaluate(reading).expect("in range").0
        + ANGLE_SIGMA * rng.sample::<f64, _>(StandardNormal);
    let truth = model
        .teeth
        .map(|t| tooth_world_jacobians(t_true, theta_true, &t.position_bucket).0);
    // T_true = exp(δ)·T_est.
    let delta = sample(rng, p);
    let t_est = exp_se3(&-delta) * t_true;
    let mut estimated_model = model.clone();
    for tooth in &mut estimated_model.teeth {
        tooth.position_bucket += sample(rng, &tooth.covariance);
    }
    let noisy = reading + READING_SIGMA * rng.sample::<f64, _>(StandardNormal);
    let estimate = estimated_model
        .kinematics(&t_est, p, noisy, READING_SIGMA)
        .expect("valid");
    let d = truth[2] - truth[0];
    Draw {
        estimate,
        truth,
        true_slope: d.z / d.x.hypot(d.y),
    }
}

#[test]
fn monte_carlo_nees_and_cross_slope() {
    const DRAWS: usize = 2000;
    let mut rng = StdRng::seed_from_u64(4);
    let (t_true, p) = pin_pose(&mut rng);
    let maps = [
        (
            "polynomial",
            AngleMap::Polynomial(AnglePolynomial::from(&polynomial_map())),
        ),
        ("linkage", AngleMap::Linkage(linkage_angle(1.0, -0.2))),
    ];
    let band3 = mean_nees_band(3, DRAWS);
    let band9 = mean_nees_band(9, DRAWS);
    let band1 = mean_nees_band(1, DRAWS);
    println!(
        "99 % bands of the mean NEES over {DRAWS} draws: 3 dof {:.3}–{:.3}, 9 dof {:.3}–{:.3}",
        band3.0, band3.1, band9.0, band9.1
    );
    for (name, map) in maps {
        let model = bucket_model(map, &mut rng);
        for reading in [1.1, 2.5, 3.9] {
            let mut nees = [0.0; 3];
            let mut joint_nees = 0.0;
            let mut slope_nees = 0.0;
            let (mut slope_sq, mut slope_sigma, mut sigma_z) = (0.0, 0.0, 0.0);
            for _ in 0..DRAWS {
                let d = draw(&mut rng, &model, &t_true, &p, reading);
                let mut joint_error = SVector::<f64, 9>::zeros();
                for (k, tooth_nees) in nees.iter_mut().enumerate() {
                    let e = d.truth[k] - d.estimate.teeth[k].position;
                    let info = d.estimate.teeth[k].covariance.try_inverse().expect("SPD");
                    *tooth_nees += (e.transpose() * info * e)[(0, 0)] / DRAWS as f64;
                    joint_error.fixed_rows_mut::<3>(3 * k).copy_from(&e);
                }
                let info: Matrix9 = d.estimate.teeth_covariance.try_inverse().expect("SPD");
                joint_nees += (joint_error.transpose() * info * joint_error)[(0, 0)] / DRAWS as f64;
                let slope = d.estimate.cross_slope.expect("horizontal edge");
                let e = d.true_slope - slope.value;
                slope_sq += e * e / DRAWS as f64;
                slope_nees += (e / slope.sigma).powi(2) / DRAWS as f64;
                slope_sigma += slope.sigma / DRAWS as f64;
                sigma_z += d.estimate.teeth[1].sigma_z() / DRAWS as f64;
            }
            println!(
                "{name} at {reading} V: mean NEES left {:.3}, centre {:.3}, right {:.3}, joint \
                 {joint_nees:.3}; centre σz {:.1} mm; cross-slope σ {:.5}, MC spread {:.5} \
                 (ratio {:.3}), NEES {slope_nees:.3}",
                nees[0],
                nees[1],
                nees[2],
                sigma_z * 1e3,
                slope_sigma,
                slope_sq.sqrt(),
                slope_sq.sqrt() / slope_sigma,
            );
            for n in nees {
                assert!((band3.0..=band3.1).contains(&n), "tooth NEES {n}");
            }
            assert!(
                (band9.0..=band9.1).contains(&joint_nees),
                "joint NEES {joint_nees}"
            );
            assert!(
                (band1.0..=band1.1).contains(&slope_nees),
                "slope NEES {slope_nees}"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Ranges, errors, composition
// ---------------------------------------------------------------------------------------------

#[test]
fn readings_out_of_range_are_flagged_and_clamped() {
    let mut rng = StdRng::seed_from_u64(5);
    let (t, p) = pin_pose(&mut rng);
    let poly = bucket_model(
        AngleMap::Polynomial(AnglePolynomial::from(&polynomial_map())),
        &mut rng,
    );
    let inside = poly.kinematics(&t, &p, 4.5, READING_SIGMA).expect("valid");
    let margin = poly.kinematics(&t, &p, 4.54, READING_SIGMA).expect("valid");
    let beyond = poly.kinematics(&t, &p, 4.8, READING_SIGMA).expect("valid");
    let far = poly.kinematics(&t, &p, 9.0, READING_SIGMA).expect("valid");
    assert!(!inside.reading_out_of_range && !margin.reading_out_of_range);
    assert!(beyond.reading_out_of_range && far.reading_out_of_range);
    // Beyond the margin the angle is the one at the margin, with the excess in its σ.
    assert_eq!(beyond.bucket_angle.theta, far.bucket_angle.theta);
    assert!(beyond.bucket_angle.sigma > 10.0 * inside.bucket_angle.sigma);
    assert!(far.bucket_angle.sigma > beyond.bucket_angle.sigma);
    println!(
        "σθ at 4.5 V {:.2} mrad, 4.8 V (clamped) {:.1} mrad, 9 V {:.0} mrad",
        inside.bucket_angle.sigma * 1e3,
        beyond.bucket_angle.sigma * 1e3,
        far.bucket_angle.sigma * 1e3
    );

    // The linkage never leaves its stroke: 0.45 V is 13 mm before zero stroke.
    let link = bucket_model(AngleMap::Linkage(linkage_angle(1.0, 0.0)), &mut rng);
    let low = link.kinematics(&t, &p, 0.45, READING_SIGMA).expect("valid");
    let zero = link.kinematics(&t, &p, 0.5, READING_SIGMA).expect("valid");
    assert!(!low.reading_out_of_range);
    assert!((low.bucket_angle.theta - zero.bucket_angle.theta).abs() < 1e-12);
    assert!(low.bucket_angle.sigma > zero.bucket_angle.sigma);
    assert!(
        link.kinematics(&t, &p, 0.3, READING_SIGMA)
            .expect("valid")
            .reading_out_of_range
    );

    // Without the model's clamping, the linkage refuses to leave its stroke.
    assert!(matches!(
        link.angle.evaluate(0.3),
        Err(KinematicsError::Linkage(_))
    ));

    for bad in [f64::NAN, f64::INFINITY] {
        assert!(matches!(
            poly.kinematics(&t, &p, bad, READING_SIGMA),
            Err(KinematicsError::NonFinite { .. })
        ));
    }
    assert!(matches!(
        poly.kinematics(&t, &p, 2.0, -1.0),
        Err(KinematicsError::Negative { .. })
    ));
    let mut nan_cov = p;
    nan_cov[(2, 3)] = f64::NAN;
    assert!(matches!(
        poly.kinematics(&t, &nan_cov, 2.0, READING_SIGMA),
        Err(KinematicsError::NonFinite { .. })
    ));
    assert!(matches!(
        LinkageAngle::new(excavator_20t(), 0.0, 0.0, 1.0, 0.0),
        Err(KinematicsError::ZeroStrokeScale)
    ));
    assert!(matches!(
        LinkageAngle::new(excavator_20t(), 1.0, 0.0, 0.5, 0.0),
        Err(KinematicsError::BadSign { .. })
    ));
}

/// The pin's covariance is the pose's translation seen through `[−[t]×, I]`, and the teeth's
/// diagonal blocks are their own covariances.
#[test]
fn pin_and_blocks_are_consistent() {
    let mut rng = StdRng::seed_from_u64(6);
    let (t, p) = pin_pose(&mut rng);
    let model = bucket_model(
        AngleMap::Polynomial(AnglePolynomial::from(&polynomial_map())),
        &mut rng,
    );
    let k = model.kinematics(&t, &p, 2.0, READING_SIGMA).expect("valid");
    assert_eq!(k.pin.position, Point3::from(t.translation.vector));
    // In the pin frame the pin's covariance is the local translation block.
    let ad_inv = adjoint(&t.inverse());
    let local = ad_inv * p * ad_inv.transpose();
    let r = t.rotation.to_rotation_matrix();
    let expected = r * local.fixed_view::<3, 3>(3, 3) * r.transpose();
    assert!((k.pin.covariance - expected).norm() < 1e-15);
    println!(
        "pin σ ({:.1}, {:.1}, {:.1}) mm; centre tooth σ ({:.1}, {:.1}, {:.1}) mm",
        k.pin.covariance[(0, 0)].sqrt() * 1e3,
        k.pin.covariance[(1, 1)].sqrt() * 1e3,
        k.pin.covariance[(2, 2)].sqrt() * 1e3,
        k.teeth[1].covariance[(0, 0)].sqrt() * 1e3,
        k.teeth[1].covariance[(1, 1)].sqrt() * 1e3,
        k.teeth[1].covariance[(2, 2)].sqrt() * 1e3,
    );
    for i in 0..3 {
        let block = k.teeth_covariance.fixed_view::<3, 3>(3 * i, 3 * i);
        assert_eq!(block, k.teeth[i].covariance);
    }
}

/// `pin_pose_in_world` against perturbing each input pose: the world-pin error is δ_world for
/// a marker error and −Ad(T_world_pin)·δ_pin for a calibration error.
#[test]
fn pin_pose_composition_propagates_both_errors() {
    let mut rng = StdRng::seed_from_u64(7);
    let (t_world_marker, p_marker) = pin_pose(&mut rng);
    let t_pin_marker = Isometry3::from_parts(
        Translation3::new(-2.1, 0.15, -0.3),
        UnitQuaternion::from_euler_angles(0.1, -0.2, 1.4),
    );
    let p_cal = covariance(&mut rng, [5e-4, 5e-4, 5e-4, 0.001, 0.001, 0.001]);
    let (t_world_pin, p) = pin_pose_in_world(&t_world_marker, &p_marker, &t_pin_marker, &p_cal);
    assert!((t_world_pin * t_pin_marker).to_matrix().relative_eq(
        &t_world_marker.to_matrix(),
        1e-12,
        1e-12
    ));
    let h = 1e-7;
    let mut j_cal = Matrix6::zeros();
    let mut j_marker = Matrix6::zeros();
    for i in 0..6 {
        let mut d = Vector6::zeros();
        d[i] = h;
        let (moved, _) = pin_pose_in_world(
            &t_world_marker,
            &p_marker,
            &(exp_se3(&d) * t_pin_marker),
            &p_cal,
        );
        j_cal.set_column(i, &(left_error(&t_world_pin, &moved) / h));
        let (moved, _) = pin_pose_in_world(
            &(exp_se3(&d) * t_world_marker),
            &p_marker,
            &t_pin_marker,
            &p_cal,
        );
        j_marker.set_column(i, &(left_error(&t_world_pin, &moved) / h));
    }
    let expected = j_marker * p_marker * j_marker.transpose() + j_cal * p_cal * j_cal.transpose();
    let error = relative_error(&expected, &p);
    println!(
        "pin pose composition: covariance vs perturbation Jacobians, relative error {error:.1e}"
    );
    assert!(error < 1e-5, "{error}");
}
