//! The refinement's bias through both renderers on the same scene and phases, and on the usual
//! field print (only the one-cell quiet zone, against dark steel): issue 15 asks that no accuracy
//! claim rest on one renderer, and names the quiet-zone-only print as a case that biases the
//! corners.

mod analytic_common;
mod common;

use analytic_common::*;
use common::*;
use digsight_vision::render::analytic::{self, AnalyticSettings, Psf};
use digsight_vision::{Detector, DetectorSettings};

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
