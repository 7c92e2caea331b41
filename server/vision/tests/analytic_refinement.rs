//! The project's detector and corner refinement on images of the second, independent renderer
//! (`render::analytic`: exact area coverage, closed-form PSF integrals): does AprilTag find the
//! tags, and what bias and RMS does `refine_corners` have over sub-pixel phases, blur, PSF shape
//! and noise? Issue 15 found 0.015–0.035 px on another renderer's images; this table measures it
//! on ours, as the input to fixing it. The assertions hold today's figures with a margin so a
//! regression shows; they are not targets.

mod common;

use common::*;
use digsight_vision::render::analytic::{self, AnalyticSettings, Psf};
use digsight_vision::render::placement::turned;
use digsight_vision::{
    CameraModel, Detector, DetectorSettings, RefineSettings, TagFamily, refine_corners,
};
use nalgebra::{Point2, Vector2};

#[test]
fn the_detector_finds_tags_in_analytic_renders_from_5_to_15_m() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let camera = paper_camera();
    for (distance, yaw) in [(5.0, 0.3), (10.0, -0.4), (15.0, 0.2)] {
        let scene = board_ahead(tag36h11(11, 0.46), distance, yaw);
        let settings = AnalyticSettings {
            psf: Psf::Gaussian { sigma_px: 0.8 },
            noise_grey_levels: 2.0,
            seed: 3,
            ..AnalyticSettings::default()
        };
        let r = analytic::render(&camera, &camera_pose(), &scene, &settings).unwrap();
        let truth = r.truth_for(TagFamily::Tag36h11, 11).unwrap();
        assert!(truth.in_view);
        let found = detector.detect(&r.image).unwrap();
        let d = found
            .iter()
            .find(|d| d.id == 11)
            .unwrap_or_else(|| panic!("tag 11 not found at {distance} m: {found:?}"));
        let raw = corner_errors(d, &truth.corners);
        let refined = refine_corners(&r.image, &camera, d, &RefineSettings::default()).unwrap();
        let fine: Vec<Vector2<f64>> = (0..4)
            .map(|i| refined.corners[i] - truth.corners[i])
            .collect();
        println!(
            "{distance:4.0} m: AprilTag corners RMS {:.3} px, refined {:.4} px",
            rms(&raw),
            rms(&fine)
        );
        assert!(rms(&raw) < 1.0, "AprilTag's corners are off the truth");
        assert!(rms(&fine) < 0.1, "refined corners are off the truth");
    }
}

/// Errors of the four corners over the phases.
#[derive(Default)]
struct Errors {
    per_corner: [Vec<Vector2<f64>>; 4],
    outward: Vec<f64>,
}

impl Errors {
    fn add(&mut self, found: &[Point2<f64>; 4], truth: &[Point2<f64>; 4]) {
        let centre: Vector2<f64> = truth.iter().map(|p| p.coords).sum::<Vector2<f64>>() / 4.0;
        for k in 0..4 {
            let e = found[k] - truth[k];
            self.per_corner[k].push(e);
            self.outward
                .push(e.dot(&(truth[k].coords - centre).normalize()));
        }
    }

    fn summary(&self) -> Cell {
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
struct Cell {
    found: usize,
    /// RMS over the corners of each corner's mean error over the phases: what a static camera
    /// keeps. With 16 phases the phase ripple adds about RMS/4 to it.
    bias: f64,
    /// Mean error along each corner's outward diagonal: > 0 the tag comes out larger.
    outward: f64,
    rms: f64,
    worst: f64,
}

/// AprilTag's corners and the refined ones, against the truth.
fn measure(
    detector: &mut Detector,
    renders: &[(CameraModel, digsight_vision::render::Rendered)],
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
        if let Ok(refined) = refine_corners(&r.image, camera, &d, &RefineSettings::default()) {
            fine.add(&refined.corners, &truth);
        }
    }
    (raw.summary(), fine.summary())
}

const PHASES: usize = 16;

/// Sub-pixel phase k: the principal point moved by (k/16, 7k mod 16 / 16) px, which moves every
/// edge of the tag through the pixel grid.
fn phased_camera(k: usize) -> CameraModel {
    let mut camera = paper_camera();
    camera.intrinsics.cx += k as f64 / PHASES as f64;
    camera.intrinsics.cy += ((7 * k) % PHASES) as f64 / PHASES as f64;
    camera
}

#[test]
fn refinement_bias_and_rms_on_analytic_renders() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    // 0.46 m tag36h11 at 10 m (80 px square, 10 px cells), turned 20° and tilted 10°.
    let scene = tilted_scene_at_10_m();
    println!(
        "refine_corners on analytic renders: 0.46 m tag36h11 at 10 m, yaw 20°, pitch 10°, \
         {PHASES} sub-pixel phases, 1280x960 f=1731, linear sensor, levels 0.05/0.85 on 0.35"
    );
    println!(
        "PSF       blur σ  noise | refined: found   bias  outward     RMS   worst | AprilTag: bias     RMS"
    );
    let mut table = Vec::new();
    for sigma in [0.4, 1.0, 2.0] {
        // The disk with the same second moment as the Gaussian: r = 2σ.
        for (name, psf) in [
            ("Gaussian", Psf::Gaussian { sigma_px: sigma }),
            (
                "disk",
                Psf::Disk {
                    radius_px: 2.0 * sigma,
                },
            ),
        ] {
            let linear: Vec<_> = (0..PHASES)
                .map(|k| {
                    let camera = phased_camera(k);
                    let settings = AnalyticSettings {
                        psf,
                        ..AnalyticSettings::default()
                    };
                    let l = analytic::render_linear(&camera, &camera_pose(), &scene, &settings)
                        .unwrap();
                    (camera, l)
                })
                .collect();
            for noise in [0.0, 2.0] {
                let renders: Vec<_> = linear
                    .iter()
                    .enumerate()
                    .map(|(k, (camera, l))| {
                        let settings = AnalyticSettings {
                            noise_grey_levels: noise,
                            seed: 100 + k as u64,
                            ..AnalyticSettings::default()
                        };
                        (*camera, analytic::expose(l, &settings).unwrap())
                    })
                    .collect();
                let (raw, c) = measure(&mut detector, &renders);
                println!(
                    "{name:9} {sigma:5.1}  {noise:5.1} |          {:2}/{PHASES} {:6.4} {:+8.4} {:7.4} {:7.4} |           {:6.4} {:7.4}",
                    c.found, c.bias, c.outward, c.rms, c.worst, raw.bias, raw.rms
                );
                table.push((name, sigma, noise, c));
            }
        }
    }
    // Today's figures (measured 2026-12, see the printout) with a margin: a regression fails,
    // an improvement passes. Bias, RMS limits in px.
    for (name, sigma, noise, c) in &table {
        assert_eq!(
            c.found, PHASES,
            "{name} σ {sigma} noise {noise}: not every phase refined"
        );
        let (bias_limit, rms_limit) = match (*name, *sigma) {
            (_, 0.4) => (0.010, 0.060),
            (_, 1.0) => (0.012, 0.025),
            ("Gaussian", _) => (0.032, 0.040),
            _ => (0.040, 0.050),
        };
        assert!(
            c.bias <= bias_limit && c.rms <= rms_limit,
            "{name} σ {sigma} noise {noise}: bias {:.4} (limit {bias_limit}), RMS {:.4} (limit {rms_limit})",
            c.bias,
            c.rms
        );
    }
}

fn tilted_scene_at_10_m() -> digsight_vision::render::Scene {
    let mut scene = board_ahead(tag36h11(0, 0.46), 10.0, 20f64.to_radians());
    scene.markers[0].pose = turned(&scene.markers[0].pose, 0.0, 10f64.to_radians());
    scene
}

/// The same scene and phases through both renderers (the supersampler at 16×16 rays, its
/// Gaussian sampled at whole pixels; ours exact), and the usual field print: only the one-cell
/// quiet zone, against dark steel (reflectance 0.1). Noise-free, so what differs is the images.
#[test]
fn refinement_bias_on_both_renderers_and_on_a_quiet_zone_only_print() {
    use digsight_vision::render::{RenderSettings, render};
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let scene = tilted_scene_at_10_m();
    println!("same scene as the table, Gaussian PSF, no noise; refined corners, px");
    println!(
        "blur σ | supersampler: bias outward RMS | analytic: bias outward RMS | quiet zone only on 0.1: bias outward RMS"
    );
    for sigma in [0.4, 1.0, 2.0] {
        let old: Vec<_> = (0..PHASES)
            .map(|k| {
                let camera = phased_camera(k);
                let settings = RenderSettings {
                    supersampling: 16,
                    defocus_sigma_px: sigma,
                    ..RenderSettings::clean()
                };
                (
                    camera,
                    render(&camera, &camera_pose(), &scene, &settings).unwrap(),
                )
            })
            .collect();
        let ours = |settings: AnalyticSettings| -> Vec<_> {
            (0..PHASES)
                .map(|k| {
                    let camera = phased_camera(k);
                    let r = analytic::render(&camera, &camera_pose(), &scene, &settings).unwrap();
                    (camera, r)
                })
                .collect()
        };
        let psf = Psf::Gaussian { sigma_px: sigma };
        let new = ours(AnalyticSettings {
            psf,
            ..AnalyticSettings::default()
        });
        let field = ours(AnalyticSettings {
            psf,
            plate_margin_cells: 0.0,
            background_reflectance: 0.1,
            ..AnalyticSettings::default()
        });
        let (_, a) = measure(&mut detector, &old);
        let (_, b) = measure(&mut detector, &new);
        let (_, c) = measure(&mut detector, &field);
        println!(
            "{sigma:6.1} |               {:6.4} {:+7.4} {:6.4} |           {:6.4} {:+7.4} {:6.4} |                          {:6.4} {:+7.4} {:6.4}",
            a.bias, a.outward, a.rms, b.bias, b.outward, b.rms, c.bias, c.outward, c.rms
        );
        for (what, cell) in [("supersampler", &a), ("analytic", &b), ("quiet zone", &c)] {
            assert_eq!(cell.found, PHASES, "{what} σ {sigma}");
        }
        // Where both renderers model the same optics the refinement's bias is the same on both
        // (measured within 3e-4 px). At σ 0.4 they do not: the supersampler samples its Gaussian
        // at whole pixels (effective σ ≈ 0.29 px), so its images alias more.
        if sigma >= 1.0 {
            assert!(
                (a.bias - b.bias).abs() < 0.003,
                "σ {sigma}: bias {:.4} vs {:.4}",
                a.bias,
                b.bias
            );
        }
        // Today's quiet-zone-only figures with a margin (measured 0.005, 0.040, 0.293 px).
        let limit = match sigma {
            0.4 => 0.010,
            1.0 => 0.060,
            _ => 0.400,
        };
        assert!(
            c.bias <= limit,
            "quiet zone only, σ {sigma}: bias {:.4}",
            c.bias
        );
    }
}
