//! Extrinsic calibration of a two-camera cluster from rendered, really detected views of four
//! surveyed markers (paper §3.2, fig. 6).
//!
//! The scene: a cab at 2.5 m with two 1280×960 cameras (f ≈ 1731 px, mild barrel distortion that
//! the models know) 0.45 m apart, turned ~10° from each other; four 2×2 boards of 0.46 m
//! tag36h11 tags at 4.5–9.5 m (near and far markers in one view decouple the focal length from
//! the distance when the intrinsics are refined). The left camera sees markers 0–2, the right
//! 1–3. Markers 0 and 3 are surveyed exactly, 1 and 2 to 1 mrad / 3 mm (the survey handed to the
//! calibration is the truth moved by a draw from that covariance). Each calibration
//! concatenates static frames: the same geometry rendered with `RenderSettings::outdoor`
//! (defocus, sensor noise, JPEG, clutter) and independent noise, detected by AprilTag 3 and
//! refined by the edge model, whose 8×8 corner covariances whiten the observations.

use digsight_network::calibration::{
    ClusterCalibration, ClusterCamera, ClusterObservation, ClusterSettings, SurveyedMarker,
    calibrate_cluster, observations_from_detections,
};
use digsight_network::chi_square_quantile;
use digsight_network::se3::{exp_se3, local_left};
use digsight_vision::render::placement::{facing, look_at, turned};
use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
use digsight_vision::{
    CameraModel, Detector, DetectorSettings, Distortion, MarkerBoard, RefineSettings, TagFamily,
    refine_detections,
};
use nalgebra::{
    Isometry3, Matrix6, Point3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

/// Static frames concatenated per calibration.
const FRAMES: u64 = 5;
/// One per Monte Carlo trial, for the runtime (three gave a mean NEES of 6.4, also in the band,
/// in four times the time).
const MC_FRAMES: u64 = 1;
/// Monte Carlo trials, each a fresh cab position, survey draw and set of renders.
const TRIALS: u64 = 30;
/// χ²(6) at p = 0.9973 (3σ of a Gaussian).
const CHI2_6_3SIGMA: f64 = 20.06;

fn camera_model(fx: f64) -> CameraModel {
    CameraModel::pinhole(1280, 960, fx, fx + 1.5, 641.2, 478.6).with_distortion(Distortion {
        k1: -0.08,
        k2: 0.02,
        ..Distortion::default()
    })
}

fn survey_covariance() -> Matrix6<f64> {
    Matrix6::from_diagonal(&Vector6::new(1e-6, 1e-6, 1e-6, 9e-6, 9e-6, 9e-6))
}

/// The true scene: cameras in the cab frame, the cab, the markers.
struct Truth {
    models: [CameraModel; 2],
    t_cab_camera: [Isometry3<f64>; 2],
    t_world_cab: Isometry3<f64>,
    markers: Vec<PlacedMarker>,
}

impl Truth {
    fn new() -> Self {
        let cab = Point3::new(0.0, 0.0, 2.5);
        let eyes = [cab, Point3::new(0.45, 0.05, 2.45)];
        let targets = [Point3::new(-0.5, 7.0, 1.6), Point3::new(1.1, 7.0, 1.6)];
        let t_world_cab =
            Isometry3::from_parts(Translation3::from(cab.coords), UnitQuaternion::identity());
        let t_cab_camera =
            [0, 1].map(|i| t_world_cab.inverse() * look_at(eyes[i], targets[i]).unwrap());
        let centres = [
            Point3::new(-1.3, 4.5, 1.6),
            Point3::new(-0.3, 9.5, 2.3),
            Point3::new(0.9, 6.5, 1.0),
            Point3::new(1.8, 4.5, 1.9),
        ];
        let yaw = [25.0f64, -15.0, 20.0, -30.0];
        let markers = (0..4)
            .map(|j| PlacedMarker {
                board: MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.10, 4 * j as u32),
                pose: turned(&facing(centres[j], cab).unwrap(), yaw[j].to_radians(), 0.1),
            })
            .collect();
        Truth {
            models: [camera_model(1731.0), camera_model(1727.0)],
            t_cab_camera,
            t_world_cab,
            markers,
        }
    }

    fn t_ref_cam(&self) -> Isometry3<f64> {
        self.t_cab_camera[0].inverse() * self.t_cab_camera[1]
    }

    /// The surveys handed to the calibration: markers 1 and 2 off by a draw from their
    /// covariance.
    fn surveyed(&self, rng: &mut StdRng) -> Vec<SurveyedMarker> {
        let l = survey_covariance().cholesky().unwrap().l();
        self.markers
            .iter()
            .enumerate()
            .map(|(j, m)| {
                let uncertain = j == 1 || j == 2;
                let error = if uncertain {
                    l * Vector6::from_fn(|_, _| gaussian(rng))
                } else {
                    Vector6::zeros()
                };
                SurveyedMarker {
                    name: format!("marker {j}"),
                    board: m.board.clone(),
                    t_world_marker: exp_se3(&error) * m.pose,
                    covariance: uncertain.then(survey_covariance),
                }
            })
            .collect()
    }

    /// Renders, detects and refines `frames` static frames of both cameras with the cab at
    /// `t_world_cab`; corners refined through `refine_models`.
    fn observe(
        &self,
        t_world_cab: &Isometry3<f64>,
        markers: &[SurveyedMarker],
        refine_models: &[CameraModel; 2],
        frames: u64,
        seed: u64,
    ) -> Vec<ClusterObservation> {
        let scene = Scene {
            markers: self.markers.clone(),
        };
        let jobs: Vec<(u64, usize)> = (0..frames).flat_map(|f| [(f, 0), (f, 1)]).collect();
        let per_job: Vec<Vec<ClusterObservation>> = jobs
            .par_iter()
            .map_init(detector, |det, &(frame, cam)| {
                let pose = t_world_cab * self.t_cab_camera[cam];
                let settings = RenderSettings::outdoor(seed * 1000 + frame * 2 + cam as u64);
                let image = render(&self.models[cam], &pose, &scene, &settings)
                    .unwrap()
                    .image;
                let mut found = det.detect(&image).unwrap();
                refine_detections(
                    &image,
                    &refine_models[cam],
                    &mut found,
                    &RefineSettings::default(),
                );
                let (obs, unmatched) = observations_from_detections(cam, markers, &found);
                assert!(unmatched.is_empty(), "{unmatched:?}");
                obs
            })
            .collect();
        per_job.into_iter().flatten().collect()
    }
}

fn detector() -> Detector {
    Detector::new(DetectorSettings {
        // As the network's rendered Monte Carlo: above the outdoor renders' flat-area noise.
        min_white_black_diff: digsight_vision::WhiteBlackDiff::Fixed(40),
        ..Default::default()
    })
    .unwrap()
}

fn gaussian(rng: &mut StdRng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A few millimetres and a few hundredths of a degree: each trial's cab meets the pixel grid
/// at new sub-pixel phases. The cameras move with it, so their relative pose does not change.
fn displaced(pose: &Isometry3<f64>, rng: &mut StdRng) -> Isometry3<f64> {
    let mut u = || rng.random_range(-1.0..1.0);
    let dt = Vector3::new(u(), u(), u()) * 0.01;
    let dr = Vector3::new(u(), u(), u()) * 0.0005;
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector + dt),
        UnitQuaternion::from_scaled_axis(dr) * pose.rotation,
    )
}

fn cameras(models: &[CameraModel; 2], prior: Option<SMatrix<f64, 9, 9>>) -> Vec<ClusterCamera> {
    ["left", "right"]
        .iter()
        .zip(models)
        .map(|(name, model)| ClusterCamera {
            name: name.to_string(),
            model: *model,
            intrinsics_covariance: prior,
        })
        .collect()
}

/// The relative pose's error (true = exp(e)·estimate), its NEES and per-component z-scores.
struct RelativeError {
    e: Vector6<f64>,
    nees: f64,
    z: Vector6<f64>,
    sigma: Vector6<f64>,
}

impl RelativeError {
    fn of(cal: &ClusterCalibration, truth: &Isometry3<f64>) -> Self {
        let rel = &cal.relative[1];
        let e = local_left(&rel.t_ref_cam, truth);
        let sigma = rel.covariance.diagonal().map(f64::sqrt);
        RelativeError {
            e,
            nees: (e.transpose() * rel.covariance.try_inverse().unwrap() * e)[0],
            z: e.component_div(&sigma),
            sigma,
        }
    }

    fn rotation_deg(&self) -> f64 {
        self.e.fixed_rows::<3>(0).norm().to_degrees()
    }
}

/// Translation error of the relative pose, m (independent of the tangent's coupling).
fn translation_error(cal: &ClusterCalibration, truth: &Isometry3<f64>) -> f64 {
    (cal.relative[1].t_ref_cam.translation.vector - truth.translation.vector).norm()
}

fn report(title: &str, cal: &ClusterCalibration, truth: &Isometry3<f64>, observations: usize) {
    let r = RelativeError::of(cal, truth);
    println!("--- {title}");
    println!(
        "{observations} tag observations; RMS {:.3} / {:.3} px; χ² {:.1} on {} dof; {} iterations, converged {}",
        cal.camera_rms_px[0],
        cal.camera_rms_px[1],
        cal.chi2,
        cal.dof,
        cal.iterations,
        cal.converged
    );
    println!(
        "relative pose error: translation {:.2} mm, rotation {:.4}°; NEES {:.2} (3σ bound {CHI2_6_3SIGMA})",
        translation_error(cal, truth) * 1e3,
        r.rotation_deg(),
        r.nees
    );
    println!(
        "1σ: rotation ({:.4}, {:.4}, {:.4})°, translation ({:.2}, {:.2}, {:.2}) mm; z = {:+.2?}",
        r.sigma[0].to_degrees(),
        r.sigma[1].to_degrees(),
        r.sigma[2].to_degrees(),
        r.sigma[3] * 1e3,
        r.sigma[4] * 1e3,
        r.sigma[5] * 1e3,
        r.z.as_slice()
    );
}

fn assert_relative_pose_passes(cal: &ClusterCalibration, truth: &Isometry3<f64>) {
    let r = RelativeError::of(cal, truth);
    let t = translation_error(cal, truth);
    assert!(cal.converged);
    assert!(t < 0.005, "translation error {:.2} mm", t * 1e3);
    assert!(
        r.rotation_deg() < 0.1,
        "rotation error {}°",
        r.rotation_deg()
    );
    assert!(r.nees < CHI2_6_3SIGMA, "NEES {}", r.nees);
    assert!(r.z.iter().all(|z| z.abs() < 3.0), "z {:?}", r.z.as_slice());
}

#[test]
fn rendered_cluster_calibration_recovers_the_camera_to_camera_pose() {
    let truth = Truth::new();
    let mut rng = StdRng::seed_from_u64(11);
    let markers = truth.surveyed(&mut rng);
    let obs = truth.observe(&truth.t_world_cab, &markers, &truth.models, FRAMES, 1);
    for cam in 0..2 {
        let seen: Vec<usize> = (0..4)
            .filter(|&j| obs.iter().any(|o| o.camera == cam && o.marker == j))
            .collect();
        println!("camera {cam} sees markers {seen:?}");
        assert!(seen.len() >= 2);
    }
    assert!(obs.iter().all(|o| o.covariance.is_some()));
    let cal = calibrate_cluster(
        &cameras(&truth.models, None),
        &markers,
        &obs,
        &ClusterSettings::default(),
    )
    .unwrap();
    report(
        "known intrinsics, one calibration",
        &cal,
        &truth.t_ref_cam(),
        obs.len(),
    );
    assert_relative_pose_passes(&cal, &truth.t_ref_cam());
    for i in 0..2 {
        let t = truth.t_world_cab * truth.t_cab_camera[i];
        let e = local_left(&cal.world_poses[i], &t);
        let nees = (e.transpose() * cal.world_covariance(i).unwrap().try_inverse().unwrap() * e)[0];
        println!(
            "camera {i} world pose: {:.2} mm, NEES {nees:.2}",
            (cal.world_poses[i].translation.vector - t.translation.vector).norm() * 1e3
        );
        assert!(nees < CHI2_6_3SIGMA);
    }
    // The same data with intrinsics known only to a typical calibration's covariance (held, not
    // refined): what that uncertainty adds to the camera-to-camera pose.
    let sd = [2.0, 2.0, 1.5, 1.5, 0.004, 0.002, 0.0, 0.0, 0.0];
    let prior =
        SMatrix::<f64, 9, 9>::from_diagonal(&SVector::<f64, 9>::from_fn(|k, _| sd[k] * sd[k]));
    let held = calibrate_cluster(
        &cameras(&truth.models, Some(prior)),
        &markers,
        &obs,
        &ClusterSettings::default(),
    )
    .unwrap();
    let sigma = |c: &ClusterCalibration| c.relative[1].covariance.diagonal().map(f64::sqrt);
    let (exact, uncertain) = (sigma(&cal), sigma(&held));
    println!(
        "relative translation 1σ with exact intrinsics ({:.2}, {:.2}, {:.2}) mm; with σ_f = 2 px, \
         σ_c = 1.5 px held: ({:.2}, {:.2}, {:.2}) mm",
        exact[3] * 1e3,
        exact[4] * 1e3,
        exact[5] * 1e3,
        uncertain[3] * 1e3,
        uncertain[4] * 1e3,
        uncertain[5] * 1e3
    );
    assert!(uncertain[5] > exact[5]);
    assert_eq!(held.world_poses, cal.world_poses);
}

#[test]
fn rendered_monte_carlo_nees_of_the_relative_pose() {
    let truth = Truth::new();
    let results: Vec<(f64, f64, f64)> = (0..TRIALS)
        .map(|trial| {
            let mut rng = StdRng::seed_from_u64(100 + trial);
            let cab = displaced(&truth.t_world_cab, &mut rng);
            let markers = truth.surveyed(&mut rng);
            let obs = truth.observe(&cab, &markers, &truth.models, MC_FRAMES, 100 + trial);
            let cal = calibrate_cluster(
                &cameras(&truth.models, None),
                &markers,
                &obs,
                &ClusterSettings::default(),
            )
            .unwrap();
            let r = RelativeError::of(&cal, &truth.t_ref_cam());
            (
                r.nees,
                translation_error(&cal, &truth.t_ref_cam()),
                r.rotation_deg(),
            )
        })
        .collect();
    let n = TRIALS as f64;
    let mean = results.iter().map(|r| r.0).sum::<f64>() / n;
    let (lo, hi) = (
        chi_square_quantile(6.0 * n, 0.005) / n,
        chi_square_quantile(6.0 * n, 0.995) / n,
    );
    let worst_t = results.iter().map(|r| r.1).fold(0.0, f64::max);
    let worst_r = results.iter().map(|r| r.2).fold(0.0, f64::max);
    let rms_t = (results.iter().map(|r| r.1 * r.1).sum::<f64>() / n).sqrt();
    println!(
        "{TRIALS} trials × {MC_FRAMES} frames: mean NEES {mean:.2}, 99 % band for 6 dof [{lo:.2}, {hi:.2}]; \
         translation error RMS {:.2} mm, worst {:.2} mm; worst rotation {worst_r:.4}°",
        rms_t * 1e3,
        worst_t * 1e3
    );
    assert!(
        (lo..=hi).contains(&mean),
        "mean NEES {mean} outside [{lo}, {hi}]"
    );
}

#[test]
fn rendered_calibration_refines_perturbed_intrinsics_against_their_prior() {
    let truth = Truth::new();
    let sd = [4.0, 4.0, 3.0, 3.0, 0.01, 0.005, 0.0, 0.0, 0.0];
    let prior =
        SMatrix::<f64, 9, 9>::from_diagonal(&SVector::<f64, 9>::from_fn(|k, _| sd[k] * sd[k]));
    // The prior's centre 1.5σ off the truth, in a different direction for each camera.
    let signs = [
        [1.0, -1.0, 1.0, 1.0, -1.0, 1.0],
        [-1.0, -1.0, 1.0, -1.0, 1.0, -1.0],
    ];
    let believed: [CameraModel; 2] = [0, 1].map(|i| {
        let mut p = truth.models[i].params();
        for k in 0..6 {
            p[k] += 1.5 * sd[k] * signs[i][k];
        }
        truth.models[i].with_params(&p)
    });
    let mut rng = StdRng::seed_from_u64(21);
    let markers = truth.surveyed(&mut rng);
    let obs = truth.observe(&truth.t_world_cab, &markers, &believed, FRAMES, 2);
    let settings = ClusterSettings {
        refine_intrinsics: true,
        ..ClusterSettings::default()
    };
    let cal =
        calibrate_cluster(&cameras(&believed, Some(prior)), &markers, &obs, &settings).unwrap();
    report(
        "intrinsics refined against a prior 1.5σ off",
        &cal,
        &truth.t_ref_cam(),
        obs.len(),
    );
    let names = ["fx", "fy", "cx", "cy", "k1", "k2"];
    let refined = cal.intrinsics.as_ref().unwrap();
    for i in 0..2 {
        let (t, b, e) = (
            truth.models[i].params(),
            believed[i].params(),
            refined[i].model.params(),
        );
        let s = refined[i].std_dev();
        let (mut before, mut after) = (0.0, 0.0);
        for k in 0..6 {
            println!(
                "camera {i} {}: true {:.4} prior {:.4} refined {:.4} ± {:.4}",
                names[k], t[k], b[k], e[k], s[k]
            );
            before += ((b[k] - t[k]) / sd[k]).powi(2);
            after += ((e[k] - t[k]) / sd[k]).powi(2);
            assert!((e[k] - t[k]).abs() < 3.0 * s[k], "camera {i} {}", names[k]);
            // k2 is barely seen at these distances (its posterior σ is ~0.9 of the prior's):
            // it stays where its prior holds it. Every other parameter moves toward the truth.
            if k < 5 {
                assert!(
                    (e[k] - t[k]).abs() < (b[k] - t[k]).abs(),
                    "camera {i} {}",
                    names[k]
                );
            }
        }
        println!(
            "camera {i}: distance to the truth in prior σ, {:.2} → {:.2}",
            before.sqrt(),
            after.sqrt()
        );
        assert!(after < 0.5 * before, "camera {i}: {before} → {after}");
    }
    // p1, p2, k3 had zero prior variance: held.
    assert_eq!(
        refined[0].free,
        [true, true, true, true, true, true, false, false, false]
    );
    assert_relative_pose_passes(&cal, &truth.t_ref_cam());
}
