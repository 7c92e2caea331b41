//! Rendered, really detected views of a 6×8 tag36h11 calibration board, for the intrinsic
//! calibration tests: the board, its 18 view poses, rendering through a given lens, AprilTag 3
//! detection, and the re-fit of the corners through a first calibration's camera.

// Each test crate that includes this uses part of it.
#![allow(dead_code)]

use digsight_network::calibration::CalibrationView;
use digsight_vision::render::analytic::{self, AnalyticSettings, Psf};
use digsight_vision::render::{PlacedMarker, RenderSettings, Rendered, Scene, render};
use digsight_vision::{
    CameraModel, Detection, Detector, DetectorSettings, Distortion, MarkerBoard, RefineSettings,
    TagFamily, refine_corners,
};
use image::GrayImage;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;

/// A 1280×960 camera with radial distortion only.
pub fn radial_lens() -> CameraModel {
    CameraModel::pinhole(1280, 960, 1731.0, 1729.0, 641.3, 478.8).with_distortion(Distortion {
        k1: -0.20,
        k2: 0.05,
        ..Distortion::default()
    })
}

/// [`radial_lens`] with the tangential distortion of a decentred element: p1 4e-4, p2 −3e-4
/// (issue 15, item 6).
pub fn tangential_lens() -> CameraModel {
    let mut camera = radial_lens();
    camera.distortion.p1 = 4e-4;
    camera.distortion.p2 = -3e-4;
    camera
}

/// 6 rows × 8 columns of 40 mm tags with 10 mm gaps: 0.40 m × 0.30 m of tags, 870 px wide at
/// 0.8 m and 460 px at 1.5 m.
pub fn board() -> MarkerBoard {
    MarkerBoard::grid(TagFamily::Tag36h11, 6, 8, 0.04, 0.01, 0)
}

pub const VIEWS: usize = 18;

/// T_camera_board for view i: tilts of 20–45° about both board axes with alternating signs,
/// distances 0.85–1.45 m, and the board centre moved about the image.
pub fn view_pose(i: usize) -> Isometry3<f64> {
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

/// One rendered view and AprilTag's detections in it.
pub struct Captured {
    pub image: GrayImage,
    pub detections: Vec<Detection>,
    /// Board tags in view (the renderer's truth), for the log.
    pub in_view: usize,
}

/// The [`VIEWS`] views through `camera`, rendered with `RenderSettings::outdoor` (seeds 1000 +
/// i) and detected with the default detector, several at once.
pub fn capture(camera: &CameraModel) -> Vec<Captured> {
    capture_with(|scene, seed| {
        render(
            camera,
            &Isometry3::identity(),
            scene,
            &RenderSettings::outdoor(seed),
        )
        .expect("the view renders")
    })
}

/// A clean, static camera (issue 15's conditions) on the supersampling renderer: Gaussian blur
/// 0.6 px, noise σ 2 grey levels, no JPEG, even light and background, 4×4 supersampling.
pub fn clean_supersampled(camera: &CameraModel, scene: &Scene, seed: u64) -> Rendered {
    let settings = RenderSettings {
        defocus_sigma_px: 0.6,
        read_noise: 2.0,
        jpeg_quality: None,
        illumination_gradient: 0.0,
        clutter: false,
        ..RenderSettings::outdoor(seed)
    };
    render(camera, &Isometry3::identity(), scene, &settings).expect("the view renders")
}

/// The same conditions on the analytic renderer (exact area coverage, Gaussian PSF σ 0.6 px,
/// noise σ 2 grey levels).
pub fn clean_analytic(camera: &CameraModel, scene: &Scene, seed: u64) -> Rendered {
    let settings = AnalyticSettings {
        black_reflectance: 0.12,
        white_reflectance: 0.55,
        psf: Psf::Gaussian { sigma_px: 0.6 },
        noise_grey_levels: 2.0,
        seed,
        ..AnalyticSettings::default()
    };
    analytic::render(camera, &Isometry3::identity(), scene, &settings).expect("the view renders")
}

/// The [`VIEWS`] views rendered by `render(scene, seed)` (seeds 1000 + i) and detected with the
/// default detector, several at once.
pub fn capture_with(render: impl Fn(&Scene, u64) -> Rendered + Sync) -> Vec<Captured> {
    (0..VIEWS)
        .into_par_iter()
        .map_init(
            || Detector::new(DetectorSettings::default()).expect("default detector"),
            |detector, i| {
                let scene = Scene {
                    markers: vec![PlacedMarker {
                        board: board(),
                        pose: view_pose(i),
                    }],
                };
                let rendered = render(&scene, 1000 + i as u64);
                let detections = detector.detect(&rendered.image).expect("detection runs");
                Captured {
                    in_view: rendered.truth.iter().filter(|t| t.in_view).count(),
                    image: rendered.image,
                    detections,
                }
            },
        )
        .collect()
}

/// AprilTag's own corners as calibration views.
pub fn detected_views(captured: &[Captured]) -> Vec<CalibrationView> {
    captured
        .iter()
        .map(|c| CalibrationView::from_detections(&board(), &c.detections))
        .collect()
}

/// Every tag's corners re-fitted by `refine_corners` through `camera`; tags that cannot be
/// refined are left out and counted.
pub fn refined_views(camera: &CameraModel, captured: &[Captured]) -> (Vec<CalibrationView>, usize) {
    let board = board();
    let mut refused = 0;
    let views = captured
        .iter()
        .map(|c| {
            let refined: Vec<_> = c
                .detections
                .iter()
                .filter_map(|d| {
                    match refine_corners(&c.image, camera, d, &RefineSettings::default()) {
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
    (views, refused)
}
