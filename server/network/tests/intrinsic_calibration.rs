//! Intrinsic calibration from rendered, really detected views of a 6×8 tag36h11 board: Zhang's
//! initialisation and LM over the intrinsics (k1, k2 free) and the view poses.
//!
//! Two passes: the first calibrates from AprilTag's own corners (`Detector` with default
//! settings); the second re-fits every tag's corners with `refine_corners` through the first
//! pass's camera (it needs a camera model to straighten the edges) and calibrates again. The
//! asserted result is the second pass's.

use digsight_network::calibration::{Calibration, CalibrationSettings, CalibrationView, calibrate};
use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
use digsight_vision::{
    CameraModel, Detector, DetectorSettings, Distortion, MarkerBoard, RefineSettings, TagFamily,
    refine_corners,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn true_camera() -> CameraModel {
    CameraModel::pinhole(1280, 960, 1731.0, 1729.0, 641.3, 478.8).with_distortion(Distortion {
        k1: -0.20,
        k2: 0.05,
        ..Distortion::default()
    })
}

/// 6 rows × 8 columns of 40 mm tags with 10 mm gaps: 0.40 m × 0.30 m of tags, 870 px wide at
/// 0.8 m and 460 px at 1.5 m.
fn board() -> MarkerBoard {
    MarkerBoard::grid(TagFamily::Tag36h11, 6, 8, 0.04, 0.01, 0)
}

/// T_camera_board for view i: tilts of 20–45° about both board axes with alternating signs,
/// distances 0.85–1.45 m, and the board centre moved about the image.
fn view_pose(i: usize) -> Isometry3<f64> {
    let frac = |k: usize, n: usize| (k % n) as f64 / (n - 1) as f64;
    let sx = if i.is_multiple_of(2) { 1.0 } else { -1.0 };
    let sy = if (i / 2).is_multiple_of(2) { 1.0 } else { -1.0 };
    let ax = sx * (20.0 + 25.0 * frac(i, 4)).to_radians();
    let ay = sy * (20.0 + 25.0 * frac(i * 3 + 1, 5)).to_radians();
    let distance = 0.85 + 0.6 * frac(i * 7, 6);
    // Where the board centre lands, in normalised image coordinates.
    let (u, v) = (
        0.09 * ((i as f64) * 1.3).sin(),
        0.07 * ((i as f64) * 2.1).cos(),
    );
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), ay)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), ax);
    Isometry3::from_parts(
        Translation3::new(u * distance, v * distance, distance),
        rotation,
    )
}

const VIEWS: usize = 18;

#[test]
fn calibration_from_rendered_views_recovers_the_camera() {
    let camera = true_camera();
    let board = board();
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let mut views = Vec::new();
    let mut captured = Vec::new();
    for i in 0..VIEWS {
        let scene = Scene {
            markers: vec![PlacedMarker {
                board: board.clone(),
                pose: view_pose(i),
            }],
        };
        let rendered = render(
            &camera,
            &Isometry3::identity(),
            &scene,
            &RenderSettings::outdoor(1000 + i as u64),
        )
        .unwrap();
        let detections = detector.detect(&rendered.image).unwrap();
        let view = CalibrationView::from_detections(&board, &detections);
        println!(
            "view {i:2}: {} tags detected of {} in view",
            view.len() / 4,
            rendered.truth.iter().filter(|t| t.in_view).count()
        );
        views.push(view);
        captured.push((rendered.image, detections));
    }

    let first = calibrate(1280, 960, &views, &CalibrationSettings::default()).unwrap();
    report("pass 1 (AprilTag corners)", &first, &camera);
    let mut refused = 0;
    let refined_views: Vec<CalibrationView> = captured
        .iter()
        .map(|(image, detections)| {
            let refined: Vec<_> = detections
                .iter()
                .filter_map(|d| {
                    match refine_corners(image, &first.camera, d, &RefineSettings::default()) {
                        Ok(r) => {
                            let mut d = d.clone();
                            d.corners = r.corners;
                            Some(d)
                        }
                        Err(_) => {
                            refused += 1;
                            None
                        }
                    }
                })
                .collect();
            CalibrationView::from_detections(&board, &refined)
        })
        .collect();
    println!("{refused} tags could not be refined and were left out");
    let cal = calibrate(1280, 960, &refined_views, &CalibrationSettings::default()).unwrap();
    report("pass 2 (refined corners)", &cal, &camera);
    let truth = camera.params();
    let est = cal.camera.params();
    let sd = cal.std_dev();
    let names = Calibration::param_names();

    assert!(cal.rejected.is_empty(), "{:?}", cal.rejected);
    for k in 0..2 {
        let rel = (est[k] - truth[k]).abs() / truth[k];
        assert!(rel < 0.002, "{}: {:.3} % off", names[k], rel * 100.0);
    }
    for k in 2..4 {
        assert!(
            (est[k] - truth[k]).abs() < 1.0,
            "{}: {} vs {}",
            names[k],
            est[k],
            truth[k]
        );
    }
    assert!(cal.rms_px < 0.3, "RMS {} px", cal.rms_px);
    for k in 0..6 {
        let z = (est[k] - truth[k]) / sd[k];
        assert!(z.abs() < 3.0, "{}: error {:.2}σ", names[k], z);
    }
    // Fixed terms stay at zero with zero variance.
    for k in 6..9 {
        assert_eq!(est[k], 0.0);
        assert_eq!(sd[k], 0.0);
    }
    // Every used view's board is in front of the camera near where it was placed.
    for (i, pose) in cal.poses.iter().enumerate() {
        let p = pose.expect("view used");
        let err = (p.translation.vector - view_pose(i).translation.vector).norm();
        assert!(err < 0.01, "view {i}: translation off by {err} m");
    }
}

fn report(title: &str, cal: &Calibration, camera: &CameraModel) {
    println!("--- {title}");
    println!(
        "Zhang: fx {:.1} fy {:.1} cx {:.1} cy {:.1}",
        cal.initial.fx, cal.initial.fy, cal.initial.cx, cal.initial.cy
    );
    println!(
        "{} views used, {} rejected {:?}; {} corners; RMS {:.3} px; σ (estimated) {:.3} px; {} iterations",
        cal.poses.iter().filter(|p| p.is_some()).count(),
        cal.rejected.len(),
        cal.rejected,
        cal.corners,
        cal.rms_px,
        cal.sigma_px,
        cal.iterations
    );
    for (i, rms) in cal.view_rms_px.iter().enumerate() {
        if let Some(rms) = rms {
            println!("  view {i:2} RMS {rms:.3} px");
        }
    }
    let truth = camera.params();
    let est = cal.camera.params();
    let sd = cal.std_dev();
    let names = Calibration::param_names();
    println!("| param | true | estimated | 1σ | error/σ |");
    println!("| --- | --- | --- | --- | --- |");
    for k in 0..6 {
        println!(
            "| {} | {:.4} | {:.4} | {:.4} | {:+.2} |",
            names[k],
            truth[k],
            est[k],
            sd[k],
            (est[k] - truth[k]) / sd[k]
        );
    }
}
