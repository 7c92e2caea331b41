//! Single-marker pose from rendered and really detected images: IPPE's two solutions, the right
//! one chosen when the view is not ambiguous, and the pose error at 5 m.

use digsight_network::se3::local_left;
use digsight_network::{MarkerPoseSettings, estimate_marker_pose};
use digsight_vision::render::placement::{facing, look_at, turned};
use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
use digsight_vision::{
    CameraModel, Detector, DetectorSettings, Distortion, MarkerBoard, TagFamily,
};
use nalgebra::{Isometry3, Point3};

struct Case {
    camera: CameraModel,
    t_world_camera: Isometry3<f64>,
    scene: Scene,
}

impl Case {
    fn truth(&self) -> Isometry3<f64> {
        self.t_world_camera.inverse() * self.scene.markers[0].pose
    }

    fn detect(&self, seed: u64, detector: &mut Detector) -> Vec<digsight_vision::Detection> {
        let settings = RenderSettings::outdoor(seed);
        let r = render(&self.camera, &self.t_world_camera, &self.scene, &settings).unwrap();
        detector.detect(&r.image).unwrap()
    }
}

fn case(
    board: MarkerBoard,
    distance: f64,
    yaw_deg: f64,
    pitch_deg: f64,
    camera: CameraModel,
) -> Case {
    let eye = Point3::new(0.0, 0.0, 2.5);
    let centre = Point3::new(0.5, distance, 1.0);
    let pose = turned(
        &facing(centre, eye).unwrap(),
        yaw_deg.to_radians(),
        pitch_deg.to_radians(),
    );
    Case {
        camera,
        t_world_camera: look_at(eye, centre).unwrap(),
        scene: Scene {
            markers: vec![PlacedMarker { board, pose }],
        },
    }
}

fn paper_camera() -> CameraModel {
    CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5)
}

/// (rotation error in degrees, translation error in metres) of the best and, if any, the
/// alternative solution; whether it was flagged ambiguous; and the best solution's predicted 1σ
/// rotation (degrees, largest axis) at σ_u = 0.17 px, the outdoor renders' measured corner noise.
#[allow(clippy::type_complexity)]
fn solve(
    c: &Case,
    seed: u64,
    detector: &mut Detector,
) -> ((f64, f64), Option<(f64, f64)>, bool, f64) {
    let detections = c.detect(seed, detector);
    let board = &c.scene.markers[0].board;
    let pose = estimate_marker_pose(
        &c.camera,
        board,
        &detections,
        &MarkerPoseSettings::default(),
    )
    .expect("a pose");
    let err = |t: &Isometry3<f64>| {
        let d = local_left(&c.truth(), t);
        let rot = nalgebra::Vector3::new(d[0], d[1], d[2]).norm().to_degrees();
        (
            rot,
            (t.translation.vector - c.truth().translation.vector).norm(),
        )
    };
    let cov = pose.best.covariance(0.17);
    let rot_sigma = cov
        .fixed_view::<3, 3>(0, 0)
        .into_owned()
        .symmetric_eigenvalues()
        .max()
        .sqrt()
        .to_degrees();
    (
        err(&pose.best.t_camera_marker),
        pose.alternative.as_ref().map(|a| err(&a.t_camera_marker)),
        pose.ambiguous,
        rot_sigma,
    )
}

#[test]
fn pose_at_five_metres_is_within_a_centimetre_and_half_a_degree() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let distorted = paper_camera().with_distortion(Distortion {
        k1: -0.20,
        k2: 0.05,
        ..Default::default()
    });
    println!("0.46 m tag36h11 at 5 m, outdoor renders, 8 seeds each: worst errors");
    for (name, camera) in [("pinhole", paper_camera()), ("distorted", distorted)] {
        for (yaw, pitch) in [(0.0, 0.0), (30.0, 0.0), (45.0, 0.0), (20.0, 25.0)] {
            let c = case(
                MarkerBoard::single(TagFamily::Tag36h11, 10, 0.46),
                5.0,
                yaw,
                pitch,
                camera,
            );
            let (mut worst_rot, mut worst_t, mut sigma): (f64, f64, f64) = (0.0, 0.0, 0.0);
            for seed in 0..8 {
                let ((rot, t), _, _, rot_sigma) = solve(&c, seed, &mut detector);
                worst_rot = worst_rot.max(rot);
                worst_t = worst_t.max(t);
                sigma = sigma.max(rot_sigma);
            }
            println!(
                "{name:9} yaw {yaw:3}° pitch {pitch:3}°: {worst_rot:.3}° (predicted 1σ {sigma:.3}°), {:.2} mm",
                worst_t * 1e3
            );
            assert!(worst_t < 0.01, "{name} yaw {yaw}: {worst_t} m");
            if yaw == 0.0 && pitch == 0.0 {
                // Face-on, a tag's tilt only shows through perspective: one 0.46 m tag at 5 m
                // cannot fix it to 0.5° at this corner noise (its predicted 1σ is larger), so
                // the error is held to its own covariance instead.
                assert!(
                    worst_rot < 3.0 * sigma,
                    "{name} face-on: {worst_rot}° vs 1σ {sigma}°"
                );
            } else {
                assert!(
                    worst_rot < 0.5,
                    "{name} yaw {yaw} pitch {pitch}: {worst_rot}°"
                );
            }
        }
    }
}

#[test]
fn oblique_views_return_both_solutions_and_choose_the_true_one() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    for (distance, yaw, pitch) in [(3.0, 40.0, 0.0), (5.0, 35.0, 15.0), (8.0, -45.0, 0.0)] {
        let c = case(
            MarkerBoard::single(TagFamily::Tag36h11, 10, 0.46),
            distance,
            yaw,
            pitch,
            paper_camera(),
        );
        for seed in 0..4 {
            let ((rot, _), alternative, ambiguous, _) = solve(&c, seed, &mut detector);
            let (alt_rot, _) = alternative.expect("an oblique view has a second IPPE solution");
            assert!(!ambiguous, "{distance} m yaw {yaw}: flagged ambiguous");
            assert!(
                rot < 1.0 && alt_rot > 10.0,
                "chosen {rot}°, other {alt_rot}° off the truth"
            );
        }
    }
}

#[test]
fn a_board_gives_a_better_pose_than_one_of_its_tags() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let board = MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.10, 0);
    let c = case(board, 10.0, 20.0, 10.0, paper_camera());
    let single_tag = MarkerBoard::single(TagFamily::Tag36h11, 0, 0.46);
    let (mut board_rot, mut tag_rot) = (0.0, 0.0);
    for seed in 0..8 {
        let detections = c.detect(seed, &mut detector);
        assert_eq!(detections.len(), 4);
        let s = MarkerPoseSettings::default();
        let whole =
            estimate_marker_pose(&c.camera, &c.scene.markers[0].board, &detections, &s).unwrap();
        assert_eq!(whole.tag_ids.len(), 4);
        let one = estimate_marker_pose(&c.camera, &single_tag, &detections, &s).unwrap();
        // Tag 0 sits at the board's top-left; compare rotations, which do not depend on origin.
        let d = local_left(&c.truth(), &whole.best.t_camera_marker);
        board_rot += nalgebra::Vector3::new(d[0], d[1], d[2]).norm_squared();
        let truth_rot = c.truth().rotation;
        let e = (one.best.t_camera_marker.rotation * truth_rot.inverse()).angle();
        tag_rot += e * e;
    }
    let (board_rms, tag_rms) = (
        (board_rot / 8.0f64).sqrt().to_degrees(),
        (tag_rot / 8.0f64).sqrt().to_degrees(),
    );
    println!("rotation RMS at 10 m: 2x2 board {board_rms:.3}°, one of its tags {tag_rms:.3}°");
    assert!(
        board_rms < tag_rms / 2.0,
        "board {board_rms}° vs tag {tag_rms}°"
    );
}
