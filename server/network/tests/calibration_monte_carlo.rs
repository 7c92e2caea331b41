//! The calibration term on rendered, really detected frames: the estimator is handed a
//! calibration that is wrong by an error drawn from the calibration's own stated covariance —
//! both cameras' intrinsics, the stick camera's pose in the cluster, the benchmark's survey — and
//! the stick marker's observed world errors must be covered by the reported covariance when it
//! includes the calibration term (mean NEES in its 95 % band), and must *not* be when the term is
//! switched off: that is what the term is for.
//!
//! The paper's prototype, layout B (shared/scenes/prototype.md), stick marker at 10 m. Images are
//! rendered through the *true* calibration with `RenderSettings::outdoor`, detected by AprilTag 3
//! and refined by the edge model (each tag whitened by its measured corner covariance, as in
//! `rendered_monte_carlo.rs`); every frame draws a new calibration error and moves the machine by
//! millimetres, so frames meet new sub-pixel phases.
//!
//! The stated calibration covariance is of the size our own calibrations give: focal lengths to
//! 0.05 %, principal point to 0.6 px, radial distortion to a few 10⁻³; the cluster's relative pose
//! to 0.1 mrad and 1 mm; the benchmark's survey to 0.05 mrad and 1 mm.

use digsight_network::{Frame, Network, NodeId, SolveSettings, chi_square_quantile, solve};
use digsight_vision::render::placement::{facing, look_at};
use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
use digsight_vision::{
    CameraModel, Detection, Detector, DetectorSettings, Distortion, MarkerBoard, RefineSettings,
    TagFamily, refine_detections,
};
use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, SMatrix, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

const FRAMES: u64 = 150;
const DISTANCE: f64 = 10.0;
const CAB: Point3<f64> = Point3::new(0.0, 0.0, 2.5);

fn true_camera() -> CameraModel {
    CameraModel::pinhole(1280, 960, 1731.0, 1729.0, 641.0, 478.5).with_distortion(Distortion {
        k1: -0.08,
        k2: 0.03,
        ..Distortion::default()
    })
}

/// 1σ of `[fx, fy, cx, cy, k1, k2, p1, p2, k3]` (p1, p2, k3 held at zero, as calibrated).
const INTRINSICS_SIGMA: [f64; 9] = [0.8, 0.8, 0.6, 0.6, 1.5e-3, 4e-3, 0.0, 0.0, 0.0];
/// 1σ of the stick camera's pose in the cluster: (rotation rad, translation m).
const CLUSTER_SIGMA: [f64; 6] = [1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3];
/// 1σ of the benchmark's survey.
const SURVEY_SIGMA: [f64; 6] = [5e-5, 5e-5, 5e-5, 1e-3, 1e-3, 1e-3];

fn diagonal<const N: usize>(sigma: &[f64; N]) -> SMatrix<f64, N, N> {
    SMatrix::<f64, N, N>::from_diagonal(&SMatrix::<f64, N, 1>::from_iterator(
        sigma.iter().map(|s| s * s),
    ))
}

/// The truth of the scene and its calibration.
struct Truth {
    cab: Isometry3<f64>,
    dipper: Isometry3<f64>,
    t_cab_camera: [Isometry3<f64>; 2],
    benchmark: PlacedMarker,
    stick_board: MarkerBoard,
}

impl Truth {
    fn new() -> Self {
        let benchmark_centre = Point3::new(-1.5, 4.75, 1.0);
        let stick_centre = Point3::new(0.5, DISTANCE, 1.0);
        let stick_eye = CAB + Vector3::new(0.3, 0.0, 0.0);
        let cab = Isometry3::from_parts(Translation3::from(CAB.coords), UnitQuaternion::identity());
        let t_cab_camera = [
            cab.inverse() * look_at(CAB, benchmark_centre).unwrap(),
            cab.inverse() * look_at(stick_eye, stick_centre).unwrap(),
        ];
        Truth {
            cab,
            dipper: facing(stick_centre, stick_eye).unwrap(),
            t_cab_camera,
            benchmark: PlacedMarker {
                board: MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.10, 0),
                pose: facing(benchmark_centre, CAB).unwrap(),
            },
            stick_board: MarkerBoard::single(TagFamily::Tag36h11, 10, 0.46),
        }
    }

    /// Renders both cameras through the true calibration and detects their tags; refines them
    /// through the calibration the estimator was given (`models`), as the machine would.
    fn observe(
        &self,
        cab: &Isometry3<f64>,
        dipper: &Isometry3<f64>,
        seed: u64,
        models: [&CameraModel; 2],
    ) -> Vec<Vec<Detection>> {
        let scene = Scene {
            markers: vec![
                self.benchmark.clone(),
                PlacedMarker {
                    board: self.stick_board.clone(),
                    pose: *dipper,
                },
            ],
        };
        let camera = true_camera();
        let mut detector = Detector::new(DetectorSettings {
            min_white_black_diff: digsight_vision::WhiteBlackDiff::Fixed(40),
            ..Default::default()
        })
        .unwrap();
        (0..2)
            .map(|i| {
                let pose = cab * self.t_cab_camera[i];
                let settings = RenderSettings::outdoor(seed * 2 + i as u64);
                let image = render(&camera, &pose, &scene, &settings).unwrap().image;
                let mut found = detector.detect(&image).unwrap();
                refine_detections(&image, models[i], &mut found, &RefineSettings::default());
                found
            })
            .collect()
    }

    /// The network the estimator is given: the calibration wrong by an error drawn from its
    /// stated covariance (fresh for every frame), with that covariance attached.
    fn network(&self, rng: &mut StdRng) -> (Network, [NodeId; 2], NodeId) {
        let mut normal = || {
            // Box–Muller: rand_distr is not a dependency of this crate.
            let u1: f64 = 1.0 - rng.random::<f64>();
            let u2: f64 = rng.random();
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        let mut wrong_camera = || {
            let mut p = true_camera().params();
            for (v, s) in p.iter_mut().zip(INTRINSICS_SIGMA) {
                *v += s * normal();
            }
            true_camera().with_params(&p)
        };
        let (bench_model, stick_model) = (wrong_camera(), wrong_camera());
        let mut wrong_pose = |sigma: &[f64; 6], pose: &Isometry3<f64>| {
            let d = Vector6::from_iterator(sigma.iter().map(|s| s * normal()));
            digsight_network::exp_se3(&d) * pose
        };
        let t_cab_stick = wrong_pose(&CLUSTER_SIGMA, &self.t_cab_camera[1]);
        let t_world_benchmark = wrong_pose(&SURVEY_SIGMA, &self.benchmark.pose);

        let mut net = Network::new();
        let cab = net.add_body("cab").unwrap();
        let dipper = net.add_body("dipper").unwrap();
        let bench = net.add_camera("bench", bench_model).unwrap();
        let stick = net.add_camera("stick", stick_model).unwrap();
        let intrinsics = diagonal(&INTRINSICS_SIGMA);
        net.set_intrinsics_covariance(bench, intrinsics).unwrap();
        net.set_intrinsics_covariance(stick, intrinsics).unwrap();
        // The cab frame is defined by the bench camera; the stick camera is calibrated to it.
        net.add_constraint(cab, bench, self.t_cab_camera[0], None)
            .unwrap();
        let cluster: Matrix6<f64> = diagonal(&CLUSTER_SIGMA);
        net.add_calibrated_constraint(cab, stick, t_cab_stick, cluster)
            .unwrap();
        let bm = net
            .add_marker("benchmark", self.benchmark.board.clone())
            .unwrap();
        net.add_calibrated_constraint(net.world(), bm, t_world_benchmark, diagonal(&SURVEY_SIGMA))
            .unwrap();
        let sm = net
            .add_marker("stick-marker", self.stick_board.clone())
            .unwrap();
        net.add_constraint(dipper, sm, Isometry3::identity(), None)
            .unwrap();
        (net, [bench, stick], dipper)
    }
}

fn displaced(pose: &Isometry3<f64>, rng: &mut StdRng, metres: f64, radians: f64) -> Isometry3<f64> {
    let mut u = || rng.random_range(-1.0..1.0);
    let dt = Vector3::new(u(), u(), u()) * metres;
    let dr = Vector3::new(u(), u(), u()) * radians;
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector + dt),
        UnitQuaternion::from_scaled_axis(dr) * pose.rotation,
    )
}

/// One frame: the stick marker's world error, and its reported covariance with the calibration
/// term, its image part, and the covariance with the term switched off.
struct Sample {
    error: Vector3<f64>,
    with_term: Matrix3<f64>,
    image_part: Matrix3<f64>,
    without_term: Matrix3<f64>,
}

fn frame(truth: &Truth, i: u64) -> Option<Sample> {
    let mut rng = StdRng::seed_from_u64(1000 + i);
    let cab = displaced(&truth.cab, &mut rng, 0.01, 0.0005);
    let dipper = displaced(&truth.dipper, &mut rng, 0.02, 0.002);
    let (net, cameras, dipper_node) = truth.network(&mut rng);
    let models = cameras.map(|c| net.camera(c).unwrap());
    let seen = truth.observe(&cab, &dipper, 5000 + i, models);
    let mut frame = Frame::new();
    for (camera, detections) in cameras.iter().zip(&seen) {
        frame.add_detections(&net, *camera, detections).unwrap();
    }
    let on = solve(&net, &frame, &SolveSettings::default()).ok()?;
    let off = solve(
        &net,
        &frame,
        &SolveSettings {
            calibration_covariance: false,
            ..SolveSettings::default()
        },
    )
    .ok()?;
    let parts = on.estimate().point_parts(dipper_node, &Point3::origin())?;
    let (position_off, without_term) = off.point(dipper_node, &Point3::origin())?;
    assert!(
        (parts.position - position_off).norm() < 1e-9,
        "the term changes the covariance, never the estimate"
    );
    Some(Sample {
        error: parts.position.coords - dipper.translation.vector,
        with_term: parts.covariance,
        image_part: parts.image,
        without_term,
    })
}

fn mean_nees(samples: &[Sample], covariance: impl Fn(&Sample) -> Matrix3<f64>) -> f64 {
    samples
        .iter()
        .map(|s| (s.error.transpose() * covariance(s).try_inverse().unwrap() * s.error)[0])
        .sum::<f64>()
        / samples.len() as f64
}

fn rms_sigma_z(samples: &[Sample], covariance: impl Fn(&Sample) -> Matrix3<f64>) -> f64 {
    (samples.iter().map(|s| covariance(s)[(2, 2)]).sum::<f64>() / samples.len() as f64).sqrt()
}

#[test]
fn the_calibration_term_covers_a_wrong_calibration_and_its_absence_does_not() {
    let truth = Truth::new();
    let samples: Vec<Sample> = (0..FRAMES)
        .into_par_iter()
        .filter_map(|i| frame(&truth, i))
        .collect();
    let n = samples.len() as f64;
    let band = (
        chi_square_quantile(3.0 * n, 0.025) / n,
        chi_square_quantile(3.0 * n, 0.975) / n,
    );
    let with_term = mean_nees(&samples, |s| s.with_term);
    let without_term = mean_nees(&samples, |s| s.without_term);
    let mean_z = samples.iter().map(|s| s.error.z).sum::<f64>() / n;
    let observed_z = (samples
        .iter()
        .map(|s| (s.error.z - mean_z).powi(2))
        .sum::<f64>()
        / (n - 1.0))
        .sqrt();
    println!(
        "layout B, stick marker at {DISTANCE} m, {} rendered frames, calibration drawn from its covariance",
        samples.len()
    );
    println!(
        "1σ z: reported with the term {:.2} cm (image {:.2} cm, calibration {:.2} cm), without {:.2} cm; observed {:.2} cm",
        rms_sigma_z(&samples, |s| s.with_term) * 100.0,
        rms_sigma_z(&samples, |s| s.image_part) * 100.0,
        rms_sigma_z(&samples, |s| s.with_term - s.image_part) * 100.0,
        rms_sigma_z(&samples, |s| s.without_term) * 100.0,
        observed_z * 100.0
    );
    println!(
        "mean NEES with the term {with_term:.3}, without {without_term:.3}; 95 % band [{:.3}, {:.3}]",
        band.0, band.1
    );
    assert!(
        samples.len() as u64 >= FRAMES - 2,
        "frames lost: {}",
        FRAMES - samples.len() as u64
    );
    // Over-confidence is held to the band. Below it, 15 % is allowed: the image part of the
    // covariance now carries the corners' standing error as a bound (issue 15; on these outdoor
    // renders the corners' NEES/8 against it is 0.57–1.06, `vision/tests/standing_error.rs` says
    // why it is a bound), so the mean sits a little under the exact figure (measured 2.58).
    let lowest = 0.85 * band.0;
    assert!(
        (lowest..=band.1).contains(&with_term),
        "with the calibration term, mean NEES {with_term:.3} is outside [{lowest:.3}, {:.3}]",
        band.1
    );
    assert!(
        without_term > band.1,
        "without the term, mean NEES {without_term:.3} should exceed the band's top {:.3}",
        band.1
    );
}
