//! Scenes shared by the vision tests: the paper's camera and a tag in front of it.
#![allow(dead_code)]

use digsight_vision::render::placement::{facing, look_at, turned};
use digsight_vision::render::{PlacedMarker, RenderSettings, Rendered, Scene, render};
use digsight_vision::{CameraModel, Detection, MarkerBoard, TagFamily};
use nalgebra::{Isometry3, Point2, Point3};

/// The paper's 1280×960 camera (f ≈ 1731 px).
pub fn paper_camera() -> CameraModel {
    CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5)
}

pub const CAMERA_POSITION: Point3<f64> = Point3::new(0.0, 0.0, 1.0);

pub fn camera_pose() -> Isometry3<f64> {
    look_at(CAMERA_POSITION, Point3::new(0.0, 10.0, 1.0)).expect("horizontal view")
}

/// A board `distance` metres straight ahead, turned by `yaw` about its vertical axis.
pub fn board_ahead(board: MarkerBoard, distance: f64, yaw: f64) -> Scene {
    let centre = Point3::new(0.0, distance, 1.0);
    let pose = turned(
        &facing(centre, CAMERA_POSITION).expect("not overhead"),
        yaw,
        0.0,
    );
    Scene {
        markers: vec![PlacedMarker { board, pose }],
    }
}

pub fn tag36h11(id: u32, size: f64) -> MarkerBoard {
    MarkerBoard::single(TagFamily::Tag36h11, id, size)
}

pub fn render_ahead(scene: &Scene, settings: &RenderSettings) -> Rendered {
    render(&paper_camera(), &camera_pose(), scene, settings).expect("valid scene")
}

/// Corner-by-corner errors (detected − true), pixels.
pub fn corner_errors(det: &Detection, truth: &[Point2<f64>; 4]) -> [nalgebra::Vector2<f64>; 4] {
    [0, 1, 2, 3].map(|i| det.corners[i] - truth[i])
}

/// Root mean square of the 2-D corner errors.
pub fn rms(errors: &[nalgebra::Vector2<f64>]) -> f64 {
    (errors.iter().map(|e| e.norm_squared()).sum::<f64>() / errors.len().max(1) as f64).sqrt()
}

/// Corner statistics over repeated renders of one static scene (the paper's fig. 11 method).
#[derive(Debug, Clone, Copy)]
pub struct CornerStats {
    /// Renders in which the tag was found.
    pub found: usize,
    pub renders: usize,
    /// Root mean square of all corner errors against the truth, pixels.
    pub rms: f64,
    /// Per-coordinate standard deviation about each corner's own mean: the noise σ_u.
    pub spread: f64,
    /// RMS over the corners of each corner's mean error: what repeated frames do not average out.
    pub bias: f64,
}

/// Detects tag `id` in every render with the AprilTag detector alone and compares with the truth.
pub fn corner_stats(
    renders: impl Iterator<Item = Rendered>,
    detector: &mut digsight_vision::Detector,
    id: u32,
) -> CornerStats {
    corner_stats_with(renders, id, |r| {
        let dets = detector.detect(&r.image).expect("detector runs");
        dets.iter().find(|d| d.id == id).map(|d| d.corners)
    })
}

/// Detection followed by the edge-model refinement (`refine_corners`) with the paper's camera.
pub fn refined_corner_stats(
    renders: impl Iterator<Item = Rendered>,
    detector: &mut digsight_vision::Detector,
    id: u32,
) -> CornerStats {
    let camera = paper_camera();
    let settings = digsight_vision::RefineSettings::default();
    corner_stats_with(renders, id, |r| {
        let dets = detector.detect(&r.image).expect("detector runs");
        let d = dets.iter().find(|d| d.id == id)?;
        let refined = digsight_vision::refine_corners(&r.image, &camera, d, &settings)
            .unwrap_or_else(|e| panic!("refinement failed: {e}"));
        Some(refined.corners)
    })
}

/// Corner statistics of whatever `corners` finds in each render.
pub fn corner_stats_with(
    renders: impl Iterator<Item = Rendered>,
    id: u32,
    mut corners: impl FnMut(&Rendered) -> Option<[Point2<f64>; 4]>,
) -> CornerStats {
    let mut per_corner: [Vec<nalgebra::Vector2<f64>>; 4] = Default::default();
    let mut count = 0;
    for r in renders {
        count += 1;
        let truth = r
            .truth_for(TagFamily::Tag36h11, id)
            .expect("tag in scene")
            .corners;
        if let Some(found) = corners(&r) {
            for i in 0..4 {
                per_corner[i].push(found[i] - truth[i]);
            }
        }
    }
    let found = per_corner[0].len();
    let all: Vec<_> = per_corner.iter().flatten().copied().collect();
    let (mut ss, mut dof, mut bias2) = (0.0, 0.0, 0.0);
    for c in &per_corner {
        if c.is_empty() {
            continue;
        }
        let mean = c.iter().sum::<nalgebra::Vector2<f64>>() / c.len() as f64;
        bias2 += mean.norm_squared() / 4.0;
        ss += c.iter().map(|e| (e - mean).norm_squared()).sum::<f64>();
        dof += 2.0 * (c.len() as f64 - 1.0);
    }
    CornerStats {
        found,
        renders: count,
        rms: rms(&all),
        spread: if dof > 0.0 {
            (ss / dof).sqrt()
        } else {
            f64::NAN
        },
        bias: bias2.sqrt(),
    }
}

/// How far two refinements of the same tag are apart: the largest corner distance (px) and the
/// largest relative difference of a corner coordinate's σ.
pub fn disagreement(a: &digsight_vision::Refined, b: &digsight_vision::Refined) -> (f64, f64) {
    let corner = a
        .corners
        .iter()
        .zip(&b.corners)
        .map(|(p, q)| (p - q).norm())
        .fold(0.0, f64::max);
    let sd = (0..8)
        .map(|i| ((a.covariance[(i, i)] / b.covariance[(i, i)]).sqrt() - 1.0).abs())
        .fold(0.0, f64::max);
    (corner, sd)
}

/// Every pixel iterated and every frame fitted from its image alone: the reference that thinning
/// and the warm start are held to. Both are built on the detector's corners alone
/// ([`on_the_detectors_corners`]), so that they fit the same model.
pub fn every_pixel_from_the_image() -> digsight_vision::RefineSettings {
    digsight_vision::RefineSettings {
        thin_large_edges: false,
        warm_start: false,
        ..on_the_detectors_corners()
    }
}

/// The default refinement, its fits built on the detector's corners once
/// (`anchor_on_refined = false`): where a fit starts must not change its minimum, but the
/// corners it is built on do, a little (`tests/analytic_refinement.rs`), so comparisons of
/// starts hold the anchor fixed.
pub fn on_the_detectors_corners() -> digsight_vision::RefineSettings {
    digsight_vision::RefineSettings {
        anchor_on_refined: false,
        ..Default::default()
    }
}

/// The pixel evaluations a refinement took over its four edges: its cost, counted rather than
/// timed, so the same on any machine.
pub fn evaluations(r: &digsight_vision::Refined) -> usize {
    r.edges.iter().map(|e| e.evaluations).sum()
}
