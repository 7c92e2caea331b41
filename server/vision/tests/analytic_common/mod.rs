//! What the analytic-render refinement tests share: the scene, the sub-pixel phases and the
//! corner statistics.
#![allow(dead_code)]

use digsight_vision::render::Rendered;
use digsight_vision::render::placement::turned;
use digsight_vision::{CameraModel, Detector, RefineSettings, TagFamily, refine_corners};
use nalgebra::{Point2, Vector2};

use crate::common::{board_ahead, paper_camera, rms, tag36h11};

/// Errors of the four corners over the phases.
#[derive(Default)]
pub struct Errors {
    per_corner: [Vec<Vector2<f64>>; 4],
    outward: Vec<f64>,
}

impl Errors {
    pub fn add(&mut self, found: &[Point2<f64>; 4], truth: &[Point2<f64>; 4]) {
        let centre: Vector2<f64> = truth.iter().map(|p| p.coords).sum::<Vector2<f64>>() / 4.0;
        for k in 0..4 {
            let e = found[k] - truth[k];
            self.per_corner[k].push(e);
            self.outward
                .push(e.dot(&(truth[k].coords - centre).normalize()));
        }
    }

    pub fn summary(&self) -> Cell {
        let all: Vec<Vector2<f64>> = self.per_corner.iter().flatten().copied().collect();
        let bias = (self
            .per_corner
            .iter()
            .map(|c| (c.iter().sum::<Vector2<f64>>() / c.len().max(1) as f64).norm_squared())
            .sum::<f64>()
            / 4.0)
            .sqrt();
        Cell {
            found: self.per_corner[0].len(),
            bias,
            outward: self.outward.iter().sum::<f64>() / self.outward.len().max(1) as f64,
            rms: rms(&all),
            worst: all.iter().map(|e| e.norm()).fold(0.0, f64::max),
        }
    }
}

/// One cell of the table.
pub struct Cell {
    pub found: usize,
    /// RMS over the corners of each corner's mean error over the phases: what a static camera
    /// keeps. With 16 phases the phase ripple adds about RMS/4 to it.
    pub bias: f64,
    /// Mean error along each corner's outward diagonal: > 0 the tag comes out larger.
    pub outward: f64,
    pub rms: f64,
    pub worst: f64,
}

/// AprilTag's corners and the refined ones, against the truth.
pub fn measure(detector: &mut Detector, renders: &[(CameraModel, Rendered)]) -> (Cell, Cell) {
    measure_with(detector, renders, &RefineSettings::default())
}

/// [`measure`] with other refinement settings.
pub fn measure_with(
    detector: &mut Detector,
    renders: &[(CameraModel, Rendered)],
    settings: &RefineSettings,
) -> (Cell, Cell) {
    let (mut raw, mut fine) = (Errors::default(), Errors::default());
    for (camera, r) in renders {
        let truth = r.truth_for(TagFamily::Tag36h11, 0).unwrap().corners;
        let Some(d) = detector
            .detect(&r.image)
            .unwrap()
            .into_iter()
            .find(|d| d.id == 0)
        else {
            continue;
        };
        raw.add(&d.corners, &truth);
        if let Ok(refined) = refine_corners(&r.image, camera, &d, settings) {
            fine.add(&refined.corners, &truth);
        }
    }
    (raw.summary(), fine.summary())
}

pub const PHASES: usize = 16;

/// Sub-pixel phase k: the principal point moved by (k/16, 7k mod 16 / 16) px, which moves every
/// edge of the tag through the pixel grid.
pub fn phased_camera(k: usize) -> CameraModel {
    let mut camera = paper_camera();
    camera.intrinsics.cx += k as f64 / PHASES as f64;
    camera.intrinsics.cy += ((7 * k) % PHASES) as f64 / PHASES as f64;
    camera
}

pub fn tilted_scene_at_10_m() -> digsight_vision::render::Scene {
    let mut scene = board_ahead(tag36h11(0, 0.46), 10.0, 20f64.to_radians());
    scene.markers[0].pose = turned(&scene.markers[0].pose, 0.0, 10f64.to_radians());
    scene
}
