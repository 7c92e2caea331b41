//! Stick calibration on a synthetic but realistic excavator: a 20-t class stick with its marker
//! ~2 m from the bucket pin, a 1.0 m bucket, six positions 8–12 m from the world origin with
//! camera-network-like marker covariances, 3 mm total-station shots and a potentiometer.
//!
//! Run with `--nocapture` to see the figures.

use std::f64::consts::PI;

use digsight_guidance::linkage::LinkageDimensions;
use digsight_guidance::stick_calibration::{
    StickCalibration, StickCalibrationError, StickPosition, StickSettings, SurveyTarget,
    SurveyedPoint, Tooth, calibrate,
};
use nalgebra::{
    Isometry3, Matrix2, Matrix3, Matrix6, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
    Vector6,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

const SHOT_SIGMA: f64 = 0.003;
/// A linear potentiometer over the 1.03 m stroke spanning 4 V.
const VOLTS_PER_METRE: f64 = 4.0 / 1.03;
/// 0.5 mm of stroke.
const READING_SIGMA: f64 = 0.5e-3 * VOLTS_PER_METRE;

/// The true machine and session.
struct Machine {
    /// Pin centre (the shot point on the pin's left end face), marker frame.
    centre: Vector3<f64>,
    /// Pin axis, marker frame, pointing from the left tooth to the right one.
    axis: Vector3<f64>,
    /// Teeth in the bucket frame: left, centre, right.
    teeth: [Vector3<f64>; 3],
    thetas: Vec<f64>,
    readings: Vec<f64>,
    poses: Vec<Isometry3<f64>>,
    covariances: Vec<Matrix6<f64>>,
    /// Offsets along the axis of the pin ends, if they are shot.
    pin_ends: Option<[f64; 2]>,
}

/// The pin frame under the calibration's convention (reference direction marker −y).
fn pin_rotation(axis: &Vector3<f64>) -> Matrix3<f64> {
    let r = -Vector3::y();
    let a = axis.normalize();
    let x = (r - a * r.dot(&a)).normalize();
    Matrix3::from_columns(&[x, a.cross(&x), a])
}

fn rot_z(theta: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::z_axis(), theta).matrix()
}

/// A smooth, mildly nonlinear potentiometer curve: 1.0–3.5 V over ~90° of bucket angle.
fn true_angle(reading: f64) -> f64 {
    let d = reading - 1.0;
    -0.2 - 0.68 * d + 0.035 * d * d - 0.006 * d * d * d
}

fn normal(rng: &mut StdRng) -> f64 {
    StandardNormal.sample(rng)
}

/// A marker covariance like the camera network's at `range`: rotation σ 0.05–0.2 mrad,
/// translation σ 1–3 mm, with random correlations.
fn marker_covariance(range: f64, rng: &mut StdRng) -> Matrix6<f64> {
    let f = ((range - 8.0) / 4.0).clamp(0.0, 1.0);
    let (sr, st) = (0.05e-3 + 0.15e-3 * f, 1e-3 + 2e-3 * f);
    let a = Matrix6::from_fn(|_, _| normal(rng));
    let c = a * a.transpose() + Matrix6::identity() * 6.0;
    let d = Matrix6::from_diagonal(&Vector6::from_fn(|i, _| {
        (if i < 3 { sr } else { st }) / c[(i, i)].sqrt()
    }));
    d * c * d
}

fn machine(thetas: Vec<f64>, readings: Vec<f64>, seed: u64) -> Machine {
    let mut rng = StdRng::seed_from_u64(seed);
    let axis = Vector3::new(0.02, -0.015, 1.0).normalize();
    // Turns the marker so the pin axis is horizontal (world +y before the slew).
    let align = UnitQuaternion::rotation_between(&axis, &Vector3::y()).expect("not opposite");
    let n = thetas.len();
    let mut poses = Vec::with_capacity(n);
    let mut covariances = Vec::with_capacity(n);
    for i in 0..n {
        let i_f = i as f64;
        let range = 8.0 + 4.0 * i_f / (n - 1).max(1) as f64;
        let bearing = 0.3 + 0.05 * i_f;
        let slew = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.2 + 0.03 * i_f);
        let pitch = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -0.4 + 0.25 * i_f);
        let translation = Vector3::new(
            range * bearing.cos(),
            range * bearing.sin(),
            2.5 + 0.3 * i_f.sin(),
        );
        poses.push(Isometry3::from_parts(
            Translation3::from(translation),
            slew * pitch * align,
        ));
        covariances.push(marker_covariance(range, &mut rng));
    }
    Machine {
        centre: Vector3::new(0.25, -1.95, 0.05),
        axis,
        teeth: [
            Vector3::new(1.42, -0.06, 0.05),
            Vector3::new(1.50, 0.0, 0.55),
            Vector3::new(1.42, -0.06, 1.05),
        ],
        thetas,
        readings,
        poses,
        covariances,
        pin_ends: None,
    }
}

/// Six positions over 90° of bucket angle, readings from the potentiometer curve.
fn standard_machine() -> Machine {
    let readings: Vec<f64> = (0..6).map(|i| 1.0 + 0.5 * i as f64).collect();
    let thetas = readings.iter().map(|&v| true_angle(v)).collect();
    machine(thetas, readings, 7)
}

impl Machine {
    fn tooth_marker(&self, i: usize, k: usize) -> Vector3<f64> {
        self.centre + pin_rotation(&self.axis) * rot_z(self.thetas[i]) * self.teeth[k]
    }

    /// One recorded session: marker poses with errors drawn from their covariances
    /// (`T_true = exp(δ)·T_est`), noisy shots and readings.
    fn session(&self, rng: &mut StdRng) -> Vec<StickPosition> {
        (0..self.poses.len())
            .map(|i| {
                let truth = self.poses[i];
                let mut shoot = |marker: Vector3<f64>| SurveyedPoint {
                    position: truth.transform_point(&Point3::from(marker))
                        + Vector3::from_fn(|_, _| SHOT_SIGMA * normal(rng)),
                    sigma_m: SHOT_SIGMA,
                };
                let pin = shoot(self.centre);
                let pin_ends = self
                    .pin_ends
                    .map(|s| s.map(|s| shoot(self.centre + self.axis * s)));
                let teeth = [0, 1, 2].map(|k| Some(shoot(self.tooth_marker(i, k))));
                let l = self.covariances[i].cholesky().expect("SPD").l();
                let delta = l * Vector6::from_fn(|_, _| normal(rng));
                let w = Vector3::new(delta[0], delta[1], delta[2]);
                let v = Vector3::new(delta[3], delta[4], delta[5]);
                let undo = UnitQuaternion::from_scaled_axis(-w);
                let estimate = Isometry3::from_parts(
                    Translation3::from(undo * (truth.translation.vector - v)),
                    undo * truth.rotation,
                );
                StickPosition {
                    t_world_marker: estimate,
                    marker_covariance: self.covariances[i],
                    potentiometer: Some(self.readings[i] + READING_SIGMA * normal(rng)),
                    pin: Some(pin),
                    pin_ends,
                    teeth,
                }
            })
            .collect()
    }
}

fn settings() -> StickSettings {
    StickSettings {
        potentiometer_degree: 3,
        potentiometer_sigma: READING_SIGMA,
        ..StickSettings::default()
    }
}

fn nees(e: &Vector3<f64>, cov: &Matrix3<f64>) -> f64 {
    (e.transpose() * cov.try_inverse().expect("invertible") * e)[(0, 0)]
}

/// Axis error in the pin frame's tangent plane and its 2-dof NEES.
fn axis_nees(cal: &StickCalibration, truth: &Vector3<f64>) -> f64 {
    let r = pin_rotation(&cal.axis());
    let basis = r.fixed_view::<3, 2>(0, 0).into_owned();
    let e = basis.transpose() * (truth - cal.axis().into_inner());
    let cov: Matrix2<f64> = basis.transpose() * cal.axis_covariance * basis;
    (e.transpose() * cov.try_inverse().expect("invertible") * e)[(0, 0)]
}

/// NEES of `T_marker_pin` in its 5 determined dof: ξ with `T_true = exp(ξ)·T_est` (first
/// order), against the covariance's pseudo-inverse without its null direction.
fn pin_pose_nees(cal: &StickCalibration, m: &Machine) -> f64 {
    let est = cal.t_marker_pin;
    let truth = UnitQuaternion::from_matrix(&pin_rotation(&m.axis));
    let rho = (truth * est.rotation.inverse()).scaled_axis();
    let c = est.translation.vector;
    let v = m.centre - UnitQuaternion::from_scaled_axis(rho) * c;
    let xi = Vector6::new(rho.x, rho.y, rho.z, v.x, v.y, v.z);
    let eigen = cal.t_marker_pin_covariance.symmetric_eigen();
    let max = eigen.eigenvalues.max();
    eigen
        .eigenvalues
        .iter()
        .zip(eigen.eigenvectors.column_iter())
        .filter(|(l, _)| **l > 1e-9 * max)
        .map(|(l, u)| u.dot(&xi).powi(2) / l)
        .sum()
}

/// Wilson–Hilferty quantile of χ²_k (relative error < 1e-4 for k in the hundreds).
fn chi2_quantile(k: f64, z: f64) -> f64 {
    let h = 2.0 / (9.0 * k);
    k * (1.0 - h + z * h.sqrt()).powi(3)
}

fn within_3_sigma(what: &str, e: &Vector3<f64>, cov: &Matrix3<f64>) {
    for k in 0..3 {
        let s = cov[(k, k)].sqrt();
        assert!(
            e[k].abs() <= 3.0 * s + 1e-12,
            "{what}[{k}]: error {:.3} mm vs σ {:.3} mm",
            e[k] * 1e3,
            s * 1e3
        );
    }
}

#[test]
fn realistic_session_recovers_the_geometry_within_its_covariance() {
    let m = standard_machine();
    let mut rng = StdRng::seed_from_u64(2026);
    let positions = m.session(&mut rng);
    let cal = calibrate(&positions, &settings()).expect("calibration");

    let pin_err = cal.pin_centre().coords - m.centre;
    let axis_err_deg = cal.axis().angle(&m.axis).to_degrees();
    println!(
        "pin centre error {:.2} mm (σ {:.2} {:.2} {:.2} mm), axis error {:.4}° (NEES₂ {:.2})",
        pin_err.norm() * 1e3,
        cal.pin_centre_covariance[(0, 0)].sqrt() * 1e3,
        cal.pin_centre_covariance[(1, 1)].sqrt() * 1e3,
        cal.pin_centre_covariance[(2, 2)].sqrt() * 1e3,
        axis_err_deg,
        axis_nees(&cal, &m.axis)
    );
    assert!(pin_err.norm() < 5e-3);
    assert!(axis_err_deg < 0.3);
    within_3_sigma("pin centre", &pin_err, &cal.pin_centre_covariance);
    assert!(
        axis_nees(&cal, &m.axis) < 11.8,
        "axis outside its 3σ (χ²₂ 99.7 %)"
    );

    for tooth in Tooth::ALL {
        let est = cal.teeth[tooth.index()].expect("estimated");
        let err = est.position.coords - m.teeth[tooth.index()];
        println!(
            "{tooth}: error {:.2} mm, bucket-frame σ ({:.2}, {:.2}, {:.2}) mm",
            err.norm() * 1e3,
            est.covariance[(0, 0)].sqrt() * 1e3,
            est.covariance[(1, 1)].sqrt() * 1e3,
            est.covariance[(2, 2)].sqrt() * 1e3
        );
        assert!(err.norm() < 5e-3, "{tooth}: {} mm", err.norm() * 1e3);
        within_3_sigma(&tooth.to_string(), &err, &est.covariance);
    }
    for (i, (est, truth)) in cal.bucket_angles.iter().zip(&m.thetas).enumerate() {
        let est = est.expect("angle");
        let err = est.theta - truth;
        println!(
            "θ{i} = {:8.3}°: error {:+.3} mrad (σ {:.3} mrad)",
            est.theta.to_degrees(),
            err * 1e3,
            est.sigma * 1e3
        );
        assert!(err.abs() < 3.0 * est.sigma);
    }
    println!(
        "shots RMS {:.2} mm, χ² {:.1} on {} dof (p = {:.3}), {} iterations",
        cal.rms_mm, cal.chi_square.chi2, cal.chi_square.dof, cal.chi_square.p_value, cal.iterations
    );
    assert!(cal.chi_square.passed);
    assert!(cal.rejected.is_empty(), "rejected {:?}", cal.rejected);

    // The potentiometer map against the true curve over the calibrated range.
    let fit = cal.angle_map.as_ref().expect("angle map");
    let (lo, hi) = fit.map.reading_range();
    let (mut worst_ratio, mut worst_err): (f64, f64) = (0.0, 0.0);
    for j in 0..=200 {
        let v = lo + (hi - lo) * j as f64 / 200.0;
        let err = (fit.map.angle(v) - true_angle(v)).abs();
        worst_err = worst_err.max(err);
        worst_ratio = worst_ratio.max(err / fit.prediction_sigma(v));
    }
    println!(
        "potentiometer map (degree 3): residual RMS {:.3} mrad, max error vs truth {:.3} mrad \
         = {worst_ratio:.2} × its predicted σ (σ {:.3}–{:.3} mrad)",
        fit.rms * 1e3,
        worst_err * 1e3,
        fit.prediction_sigma(0.5 * (lo + hi)) * 1e3,
        fit.prediction_sigma(lo) * 1e3
    );
    for r in &fit.residuals {
        println!(
            "  position {}: {:.4} V → {:+.3} mrad",
            r.position,
            r.reading,
            r.residual() * 1e3
        );
    }
    assert!(worst_ratio < 3.0);

    // The teeth in the marker frame at a calibration position (what guidance uses).
    let (p, cov) = cal
        .tooth_at_position(Tooth::Centre, 0)
        .expect("centre tooth");
    let err = p.coords - m.tooth_marker(0, 1);
    println!(
        "centre tooth at position 0, marker frame: error {:.2} mm, NEES₃ {:.2}",
        err.norm() * 1e3,
        nees(&err, &cov)
    );
}

#[test]
fn gross_shot_is_rejected_and_named() {
    let m = standard_machine();
    let mut rng = StdRng::seed_from_u64(99);
    let mut positions = m.session(&mut rng);
    let bad = positions[2].teeth[Tooth::Right.index()]
        .as_mut()
        .expect("shot");
    bad.position.z += 0.20;
    let cal = calibrate(&positions, &settings()).expect("calibration");
    for id in &cal.rejected {
        println!("rejected: {id}");
    }
    let gross = cal
        .shots
        .iter()
        .find(|s| s.id.position == 2 && s.id.target == SurveyTarget::Tooth(Tooth::Right))
        .expect("reported");
    println!(
        "gross shot residual {:.1} mm, normalised {:.1}; after rejection: RMS {:.2} mm, χ² p = {:.3}",
        gross.residual_m.norm() * 1e3,
        gross.normalised,
        cal.rms_mm,
        cal.chi_square.p_value
    );
    assert_eq!(cal.rejected.len(), 1);
    assert_eq!(cal.rejected[0], gross.id);
    assert!(gross.rejected && gross.normalised > 5.0);
    assert!((gross.residual_m.z - 0.2).abs() < 0.01);
    assert!(cal.chi_square.passed);
    // The remaining shots still give the geometry within its (slightly wider) covariance.
    let pin_err = cal.pin_centre().coords - m.centre;
    within_3_sigma("pin centre", &pin_err, &cal.pin_centre_covariance);
    let right = cal.teeth[Tooth::Right.index()].expect("right");
    let right_err = right.position.coords - m.teeth[Tooth::Right.index()];
    println!(
        "after rejection: pin error {:.2} mm, right tooth error {:.2} mm",
        pin_err.norm() * 1e3,
        right_err.norm() * 1e3
    );
    within_3_sigma("right tooth", &right_err, &right.covariance);
    assert!(right_err.norm() < 10e-3);
}

/// 500 sessions: the reported covariances must match the actual scatter. The mean NEES of N
/// trials times N is χ² with 3N dof; its 99 % band is checked.
#[test]
fn monte_carlo_nees_is_consistent() {
    let m = standard_machine();
    let trials = 500;
    let mut rng = StdRng::seed_from_u64(4242);
    let (mut pin, mut tooth, mut axis, mut theta, mut pose) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut passed, mut rejections, mut ratio) = (0usize, 0usize, 0.0);
    let truth_tooth = m.tooth_marker(0, 1);
    let (mut pin_errors, mut tooth_errors, mut axis_errors) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..trials {
        let positions = m.session(&mut rng);
        let cal = calibrate(&positions, &settings()).expect("calibration");
        pin += nees(
            &(cal.pin_centre().coords - m.centre),
            &cal.pin_centre_covariance,
        );
        pin_errors.push((cal.pin_centre().coords - m.centre).norm());
        axis_errors.push(cal.axis().angle(&m.axis).to_degrees());
        tooth_errors.push(
            Tooth::ALL
                .iter()
                .map(|t| {
                    let est = cal.teeth[t.index()].expect("tooth").position.coords;
                    (est - m.teeth[t.index()]).norm()
                })
                .fold(0.0, f64::max),
        );
        let (p, cov) = cal.tooth_at_position(Tooth::Centre, 0).expect("tooth");
        tooth += nees(&(p.coords - truth_tooth), &cov);
        axis += axis_nees(&cal, &m.axis);
        pose += pin_pose_nees(&cal, &m);
        let a = cal.bucket_angles[3].expect("angle");
        theta += ((a.theta - m.thetas[3]) / a.sigma).powi(2);
        passed += usize::from(cal.chi_square.passed);
        rejections += cal.rejected.len();
        ratio += cal.chi_square.chi2 / cal.chi_square.dof as f64;
    }
    let n = trials as f64;
    let band = |dof: f64| {
        (
            chi2_quantile(dof * n, -2.575_829) / n,
            chi2_quantile(dof * n, 2.575_829) / n,
        )
    };
    let (lo3, hi3) = band(3.0);
    let (lo2, hi2) = band(2.0);
    let (lo1, hi1) = band(1.0);
    let (lo5, hi5) = band(5.0);
    let (pin, tooth, axis, theta, pose) = (pin / n, tooth / n, axis / n, theta / n, pose / n);
    println!("T_marker_pin: mean NEES {pose:.3} (5 dof, 99 % band [{lo5:.3}, {hi5:.3}])");
    assert!((lo5..=hi5).contains(&pose), "pose NEES {pose}");
    println!(
        "{trials} trials; 99 % bands: 3 dof [{lo3:.3}, {hi3:.3}], 2 dof [{lo2:.3}, {hi2:.3}], 1 dof [{lo1:.3}, {hi1:.3}]"
    );
    println!(
        "mean NEES: pin centre {pin:.3} (3 dof), centre tooth at position 0 {tooth:.3} (3 dof), axis {axis:.3} (2 dof), θ3 {theta:.3} (1 dof)"
    );
    println!(
        "χ² test passed in {passed}/{trials}, mean χ²/dof {:.3}, {rejections} shots rejected in all",
        ratio / n
    );
    let p95 = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[(0.95 * v.len() as f64) as usize]
    };
    println!(
        "95th percentiles: pin error {:.2} mm, worst-tooth error {:.2} mm, axis error {:.3}°",
        p95(&mut pin_errors) * 1e3,
        p95(&mut tooth_errors) * 1e3,
        p95(&mut axis_errors)
    );
    assert!((lo3..=hi3).contains(&pin), "pin NEES {pin}");
    assert!((lo3..=hi3).contains(&tooth), "tooth NEES {tooth}");
    assert!((lo2..=hi2).contains(&axis), "axis NEES {axis}");
    assert!((lo1..=hi1).contains(&theta), "θ NEES {theta}");
    assert!(passed as f64 >= 0.97 * n);
}

/// A 20-t class linkage (the linkage module's test geometry), its stroke read by the
/// potentiometer: the calibrated angles must follow the linkage's angle up to a fixed offset.
#[test]
fn linkage_model_matches_the_calibrated_angles() {
    let dims = LinkageDimensions {
        c0: nalgebra::Point2::new(0.43, 0.51),
        l0: nalgebra::Point2::new(2.54, 0.10),
        b: nalgebra::Point2::new(2.90, 0.0),
        side_link: 0.68,
        bucket_link: 0.74,
        bucket_k_radius: 0.31,
        k_offset: 150f64.to_radians(),
        cylinder_retracted: 1.52,
        max_stroke: 1.03,
    };
    dims.validate().expect("valid linkage");
    // The linkage's stick frame has its z against our axis here; its zero is 0.4 rad off ours.
    let (sign, offset) = (-1.0, 0.4 - PI / 2.0);
    let strokes: Vec<f64> = (0..6).map(|i| 0.15 + 0.12 * i as f64).collect();
    let thetas: Vec<f64> = strokes
        .iter()
        .map(|&s| sign * dims.solve(s).expect("stroke").bucket_angle + offset)
        .collect();
    let readings: Vec<f64> = strokes.iter().map(|s| 0.5 + s * VOLTS_PER_METRE).collect();
    let range = (thetas[5] - thetas[0]).abs().to_degrees();
    let m = machine(thetas, readings, 11);
    let mut rng = StdRng::seed_from_u64(5);
    let settings = StickSettings {
        linkage: Some(dims),
        stroke_per_reading: 1.0 / VOLTS_PER_METRE,
        stroke_at_zero_reading: -0.5 / VOLTS_PER_METRE,
        ..settings()
    };
    let cal = calibrate(&m.session(&mut rng), &settings).expect("calibration");
    let fit = cal.linkage_fit.as_ref().expect("linkage fit");
    println!(
        "linkage over {range:.1}°: sign {:+}, offset {:.4} rad (truth {offset:.4}, σ {:.3} mrad), \
         residual RMS {:.3} mrad",
        fit.sign,
        fit.offset,
        fit.offset_sigma * 1e3,
        fit.rms * 1e3
    );
    for r in &fit.residuals {
        println!("  position {}: {:+.3} mrad", r.position, r.residual() * 1e3);
    }
    assert!(range > 60.0);
    assert_eq!(fit.sign, sign);
    assert!((fit.offset - offset).abs() < 3.0 * fit.offset_sigma);
    // θ σ ≈ 2 mrad, reading noise ≈ 1.4 mrad: residuals of a few mrad.
    assert!(fit.rms < 5e-3, "rms {}", fit.rms);
    let map = cal.angle_map.as_ref().expect("map");
    println!(
        "potentiometer map on the same session: residual RMS {:.3} mrad",
        map.rms * 1e3
    );
}

#[test]
fn random_draws_do_not_panic_on_partial_sessions() {
    // Missing shots at random: the calibration either succeeds or names why not.
    let m = standard_machine();
    let mut rng = StdRng::seed_from_u64(31);
    let (mut ok, mut refused) = (0, 0);
    let mut reasons = std::collections::BTreeMap::new();
    for _ in 0..200 {
        let mut positions = m.session(&mut rng);
        for p in &mut positions {
            for t in &mut p.teeth {
                if rng.random_bool(0.4) {
                    *t = None;
                }
            }
            if rng.random_bool(0.3) {
                p.pin = None;
            }
        }
        match calibrate(&positions, &settings()) {
            Ok(cal) => {
                ok += 1;
                assert!(cal.rms_mm.is_finite());
            }
            Err(err) => {
                refused += 1;
                // Refusals are about the data, never about the solver.
                assert!(
                    !matches!(err, StickCalibrationError::NotConverged { .. }),
                    "{err}"
                );
                *reasons.entry(format!("{err}")).or_insert(0) += 1;
            }
        }
    }
    println!("partial sessions: {ok} calibrated, {refused} refused with a reason:");
    for (reason, count) in &reasons {
        println!("  {count} × {reason}");
    }
    assert!(ok > 0);
}

/// Session designs compared by Monte Carlo: how many positions, over what bucket-angle range,
/// with or without the pin ends. Prints 95th-percentile errors (the acceptance figures a site
/// would quote) and checks that the covariance stays consistent in each design.
#[test]
fn session_design_study() {
    let designs: [(&str, usize, f64, bool); 4] = [
        ("6 positions, 90°", 6, 2.5, false),
        ("8 positions, 120°", 8, 3.3, false),
        ("6 positions, 90°, pin ends", 6, 2.5, true),
        ("8 positions, 120°, pin ends", 8, 3.3, true),
    ];
    let trials = 200;
    println!("design                        p95: pin    worst tooth  axis     mean NEES pin/tooth");
    for (name, n, span, ends) in designs {
        let readings: Vec<f64> = (0..n)
            .map(|i| 1.0 + span * i as f64 / (n - 1) as f64)
            .collect();
        let thetas = readings.iter().map(|&v| true_angle(v)).collect();
        let mut m = machine(thetas, readings, 7);
        if ends {
            m.pin_ends = Some([-0.02, 1.12]);
        }
        let mut rng = StdRng::seed_from_u64(77);
        let (mut pin_e, mut tooth_e, mut axis_e) = (Vec::new(), Vec::new(), Vec::new());
        let (mut pin_nees, mut tooth_nees) = (0.0, 0.0);
        let truth_tooth = m.tooth_marker(0, 1);
        for _ in 0..trials {
            let cal = calibrate(&m.session(&mut rng), &settings()).expect("calibration");
            let e = cal.pin_centre().coords - m.centre;
            pin_e.push(e.norm());
            pin_nees += nees(&e, &cal.pin_centre_covariance);
            axis_e.push(cal.axis().angle(&m.axis).to_degrees());
            tooth_e.push(
                Tooth::ALL
                    .iter()
                    .map(|t| {
                        (cal.teeth[t.index()].expect("tooth").position.coords - m.teeth[t.index()])
                            .norm()
                    })
                    .fold(0.0, f64::max),
            );
            let (p, cov) = cal.tooth_at_position(Tooth::Centre, 0).expect("tooth");
            tooth_nees += nees(&(p.coords - truth_tooth), &cov);
        }
        let p95 = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[(0.95 * v.len() as f64) as usize]
        };
        let (pin_nees, tooth_nees) = (pin_nees / trials as f64, tooth_nees / trials as f64);
        println!(
            "{name:<30} {:5.2} mm  {:5.2} mm    {:.3}°   {pin_nees:.2} / {tooth_nees:.2}",
            p95(&mut pin_e) * 1e3,
            p95(&mut tooth_e) * 1e3,
            p95(&mut axis_e)
        );
        // Loose 99.9 % band for 200 trials of 3 dof.
        let (lo, hi) = (
            chi2_quantile(3.0 * trials as f64, -3.29) / trials as f64,
            chi2_quantile(3.0 * trials as f64, 3.29) / trials as f64,
        );
        assert!((lo..=hi).contains(&pin_nees), "{name}: pin NEES {pin_nees}");
        assert!(
            (lo..=hi).contains(&tooth_nees),
            "{name}: tooth NEES {tooth_nees}"
        );
    }
}
