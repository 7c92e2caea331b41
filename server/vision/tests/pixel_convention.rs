//! DESIGN.md: "(0, 0) at the centre of the top-left pixel; AprilTag's C detector reports corners
//! 0.5 px more in u and v: convert at the wrapper, and prove it with a rendered edge at a known
//! position". Both halves are proved here: the renderer puts an edge where the camera model says,
//! and the detector's converted corners have no half-pixel offset against that truth.

mod common;

use common::*;
use digsight_vision::render::{RenderSettings, render};
use digsight_vision::{CameraModel, Detector, DetectorSettings, TagFamily};
use nalgebra::Vector2;

/// Position of a light-to-dark step edge in `row[from..=to]`, from the dark area it covers: a
/// pixel's grey level is the mean over its area, so the window [from − ½, to + ½] is dark over
/// exactly (to + ½ − edge) of its width. Exact for a box-filtered step, whatever the phase.
fn step_edge(row: &[u8], from: usize, to: usize, dark: f64, light: f64) -> f64 {
    let dark_width: f64 = row[from..=to]
        .iter()
        .map(|&v| ((light - v as f64) / (light - dark)).clamp(0.0, 1.0))
        .sum();
    to as f64 + 0.5 - dark_width
}

#[test]
fn rendered_edge_lies_where_the_camera_model_projects_it() {
    let settings = RenderSettings {
        supersampling: 16,
        ..RenderSettings::clean()
    };
    // The levels the 8-bit image can hold for the board's black and white.
    let (dark, light) = (
        (255.0 * settings.black_reflectance).round(),
        (255.0 * settings.white_reflectance).round(),
    );
    let mut worst: f64 = 0.0;
    for k in 0..8 {
        // Sub-pixel phases of the principal point move the edge across a pixel.
        let mut camera = paper_camera();
        camera.intrinsics.cx += k as f64 / 8.0;
        let scene = board_ahead(tag36h11(0, 0.46), 5.0, 0.0);
        let r = render(&camera, &camera_pose(), &scene, &settings).unwrap();
        let truth = r.truth[0].corners;
        // Rows through the middle of the tag cross the left black border from the white quiet
        // zone; the border's outer edge is the line from corner 3 (top-left) to 0. The
        // supersampling's jitter differs from pixel to pixel, so 21 rows are averaged.
        let mid = ((truth[0].y + truth[3].y) / 2.0).round() as usize;
        let mut error = 0.0;
        for v in mid - 10..=mid + 10 {
            let row = &r.image.as_raw()[v * 1280..(v + 1) * 1280];
            let edge_true = truth[3].x
                + (truth[0].x - truth[3].x) * (v as f64 - truth[3].y) / (truth[0].y - truth[3].y);
            let from = (edge_true - 6.0) as usize;
            error += (step_edge(row, from, from + 12, dark, light) - edge_true) / 21.0;
        }
        worst = worst.max(error.abs());
    }
    println!("rendered edge vs camera model: worst {worst:.4} px");
    assert!(
        worst < 0.005,
        "rendered edge is {worst} px from its projection"
    );
}

#[test]
fn detected_corners_have_no_half_pixel_offset() {
    let mut sums = [Vector2::<f64>::zeros(); 2];
    let mut n = 0.0;
    for refine in [false, true] {
        let mut detector = Detector::new(DetectorSettings {
            quad_decimate: 1.0,
            refine_edges: refine,
            ..Default::default()
        })
        .unwrap();
        for k in 0..16 {
            let mut camera: CameraModel = paper_camera();
            camera.intrinsics.cx += (k % 4) as f64 / 4.0;
            camera.intrinsics.cy += (k / 4) as f64 / 4.0;
            let scene = board_ahead(tag36h11(7, 0.46), 6.0, 0.0);
            let r = render(&camera, &camera_pose(), &scene, &RenderSettings::clean()).unwrap();
            let det = detector.detect(&r.image).unwrap();
            assert_eq!(det.len(), 1);
            let truth = r.truth_for(TagFamily::Tag36h11, 7).unwrap();
            for e in corner_errors(&det[0], &truth.corners) {
                sums[refine as usize] += e;
                n += 0.5;
            }
        }
    }
    for (refine, s) in sums.iter().enumerate() {
        let mean: Vector2<f64> = s / (n / 2.0);
        println!(
            "refine_edges={}: mean corner offset ({:+.4}, {:+.4}) px",
            refine == 1,
            mean.x,
            mean.y
        );
        // Half a pixel would be a convention error; what is left is the detector's own rounding.
        assert!(mean.norm() < 0.05, "mean offset {mean}");
    }
}

#[test]
fn corners_come_in_apriltag_order_counter_clockwise_in_the_image() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    for yaw in [-0.6, 0.0, 0.6] {
        let scene = board_ahead(tag36h11(42, 0.3), 4.0, yaw);
        let r = render_ahead(&scene, &RenderSettings::clean());
        let det = detector.detect(&r.image).unwrap();
        let truth = r.truth_for(TagFamily::Tag36h11, 42).unwrap();
        assert_eq!(det.len(), 1);
        for (d, t) in det[0].corners.iter().zip(&truth.corners) {
            assert!((d - t).norm() < 0.5, "corner {d} vs truth {t}");
        }
        // Corner 0 is the upright tag's bottom-left; y grows downwards in the image.
        let c = det[0].corners;
        assert!(c[0].y > c[3].y && c[0].x < c[1].x);
        let area: f64 = (0..4)
            .map(|i| c[i].x * c[(i + 1) % 4].y - c[(i + 1) % 4].x * c[i].y)
            .sum();
        assert!(
            area < 0.0,
            "counter-clockwise on screen has negative (x, y-down) area"
        );
    }
}
