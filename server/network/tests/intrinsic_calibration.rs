//! Intrinsic calibration from rendered, really detected views of a 6×8 tag36h11 board: Zhang's
//! initialisation and LM over the intrinsics (k1, k2 free) and the view poses.
//!
//! Two passes: the first calibrates from AprilTag's own corners (`Detector` with default
//! settings); the second re-fits every tag's corners with `refine_corners` through the first
//! pass's camera (it needs a camera model to straighten the edges) and calibrates again. The
//! asserted result is the second pass's.

#[path = "common/board_views.rs"]
mod board_views;

use board_views::{VIEWS, capture, detected_views, radial_lens, refined_views, view_pose};
use digsight_network::calibration::{Calibration, CalibrationSettings, calibrate};
use digsight_vision::CameraModel;

#[test]
fn calibration_from_rendered_views_recovers_the_camera() {
    let camera = radial_lens();
    let captured = capture(&camera);
    for (i, c) in captured.iter().enumerate() {
        println!(
            "view {i:2}: {} tags detected of {} in view",
            c.detections.len(),
            c.in_view
        );
    }
    assert_eq!(captured.len(), VIEWS);
    let views = detected_views(&captured);
    let first = calibrate(1280, 960, &views, &CalibrationSettings::default()).unwrap();
    report("pass 1 (AprilTag corners)", &first, &camera);
    let (refined_views, refused) = refined_views(&first.camera, &captured);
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
