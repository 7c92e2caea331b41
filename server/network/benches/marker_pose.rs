//! Single-marker pose (undistortion, IPPE, LM refinement of both candidates, ambiguity verdict)
//! for one tag and for a 2×2 board, on exact synthetic corners from the paper's 1280×960,
//! f = 1731 px camera at 5 m. The corners carry uniform noise of ±0.35 px (σ ≈ 0.2 px, the
//! design's default) so that LM iterates as it would on real detections instead of stopping at
//! once on an exact start.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use digsight_network::{MarkerPoseSettings, estimate_marker_pose, ippe};
use digsight_vision::{CameraModel, Detection, MarkerBoard, TagFamily};
use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector2};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn detections(camera: &CameraModel, board: &MarkerBoard, pose: &Isometry3<f64>) -> Vec<Detection> {
    let mut rng = StdRng::seed_from_u64(1);
    let mut noise =
        move || Vector2::new(rng.random_range(-0.35..0.35), rng.random_range(-0.35..0.35));
    board
        .tags()
        .map(|tag| Detection {
            family: board.family,
            id: tag.id,
            hamming: 0,
            decision_margin: 100.0,
            center: camera.project(&(pose * tag.centre)).expect("in front"),
            corners: board
                .tag_corners(&tag)
                .map(|c| camera.project(&(pose * c)).expect("in front") + noise()),
            corner_covariance: None,
            corner_standing_covariance: None,
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let camera = CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5);
    let rotation = UnitQuaternion::from_euler_angles(0.5, -0.3, 0.2);
    let pose = Isometry3::from_parts(Translation3::new(0.4, -0.3, 5.0), rotation);
    let settings = MarkerPoseSettings::default();
    let cases = [
        (
            "one tag (4 corners)",
            MarkerBoard::single(TagFamily::Tag36h11, 0, 0.46),
        ),
        (
            "2x2 board (16 corners)",
            MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.2, 0.05, 0),
        ),
    ];
    let mut group = c.benchmark_group("marker_pose");
    for (name, board) in cases {
        let dets = detections(&camera, &board, &pose);
        group.bench_function(name, |b| {
            b.iter(|| {
                estimate_marker_pose(
                    black_box(&camera),
                    black_box(&board),
                    black_box(&dets),
                    &settings,
                )
                .expect("pose")
            })
        });
    }
    // The closed-form start alone, to show how the time splits between IPPE and LM.
    let board = MarkerBoard::single(TagFamily::Tag36h11, 0, 0.46);
    let dets = detections(&camera, &board, &pose);
    let corners = board.corners_of(0).expect("on the board");
    let plane: Vec<Point2<f64>> = corners.iter().map(|p| p.xy()).collect();
    let normalised: Vec<Point2<f64>> = dets[0]
        .corners
        .iter()
        .map(|u| Point2::from(camera.pixel_to_normalized(u)))
        .collect();
    group.bench_function("ippe alone (4 corners)", |b| {
        b.iter(|| ippe(black_box(&plane), black_box(&normalised)).expect("ippe"))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
