//! The usual field print — only AprilTag's one-cell white quiet zone, mounted on dark steel or a
//! grey surface — through both renderers, and the wide white plate it must not make worse.
//! Issue 15: "the edge profiles reach past the border into the background"; the edge model now
//! places the background's step at the quiet zone's outer boundary
//! (`RefineSettings::quiet_zone_cells`).

mod analytic_common;
mod common;

use analytic_common::*;
use common::*;
use digsight_vision::render::analytic::{self, AnalyticSettings, Psf};
use digsight_vision::render::{RenderSettings, render};
use digsight_vision::{Detector, DetectorSettings, RefineSettings};

const SIGMAS: [f64; 3] = [0.4, 1.0, 2.0];

#[derive(Clone, Copy, Debug)]
enum Renderer {
    /// `render::render`, 8×8 rays per pixel, its Gaussian sampled at whole pixels.
    Supersampler,
    /// `render::analytic`, exact area coverage convolved with the PSF.
    Analytic,
}

/// The tilted 10 m scene at the 16 phases: `margin` cells of plate beyond the bitmap (whose own
/// outer ring is the one-cell quiet zone) on an even background of reflectance `background`.
fn renders(
    renderer: Renderer,
    sigma: f64,
    margin: f64,
    background: f64,
) -> Vec<(
    digsight_vision::CameraModel,
    digsight_vision::render::Rendered,
)> {
    let scene = tilted_scene_at_10_m();
    (0..PHASES)
        .map(|k| {
            let camera = phased_camera(k);
            let r = match renderer {
                Renderer::Supersampler => {
                    let settings = RenderSettings {
                        supersampling: 8,
                        defocus_sigma_px: sigma,
                        plate_margin_cells: margin,
                        background_reflectance: background,
                        ..RenderSettings::clean()
                    };
                    render(&camera, &camera_pose(), &scene, &settings).unwrap()
                }
                Renderer::Analytic => {
                    let settings = AnalyticSettings {
                        psf: Psf::Gaussian { sigma_px: sigma },
                        plate_margin_cells: margin,
                        background_reflectance: background,
                        ..AnalyticSettings::default()
                    };
                    analytic::render(&camera, &camera_pose(), &scene, &settings).unwrap()
                }
            };
            (camera, r)
        })
        .collect()
}

/// Refined-corner bias (px) of the one-cell quiet zone on dark steel (0.1) and on grey (0.35),
/// per σ, and of the renderers' default plate (one more cell of white) on grey.
/// The last is the wide plate refined without the background's step, on the same renders.
fn table(renderer: Renderer) -> Vec<(f64, Cell, Cell, Cell, Cell)> {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    println!("{renderer:?}, no noise, 16 phases; refined corners, px");
    println!(
        "blur σ | quiet zone on 0.1: bias outward RMS | quiet zone on 0.35: bias outward RMS | wide plate on 0.35: bias outward RMS"
    );
    SIGMAS
        .iter()
        .map(|&sigma| {
            let [dark, grey, wide] = [(0.0, 0.1), (0.0, 0.35), (1.0, 0.35)].map(|(m, bg)| {
                measure_with(&mut detector, &renders(renderer, sigma, m, bg), &modelling()).1
            });
            let plain = measure_with(
                &mut detector,
                &renders(renderer, sigma, 1.0, 0.35),
                &RefineSettings::default(),
            )
            .1;
            println!(
                "{sigma:6.1} |              {:6.4} {:+7.4} {:6.4} |               {:6.4} {:+7.4} {:6.4} |               {:6.4} {:+7.4} {:6.4}",
                dark.bias,
                dark.outward,
                dark.rms,
                grey.bias,
                grey.outward,
                grey.rms,
                wide.bias,
                wide.outward,
                wide.rms
            );
            (sigma, dark, grey, wide, plain)
        })
        .collect()
}

/// Bias allowed on the one-cell print: issue 15 targets 0.01 px; 0.02 is the bound here, since
/// at σ 2 px the wide plate itself leaves 0.017–0.019 px (an error the quiet zone does not cause).
const QUIET_ZONE_LIMIT_PX: f64 = 0.02;
/// Slack on the wide plate's figures from before the background step was modelled.
const WIDE_MARGIN_PX: f64 = 0.002;

/// Refined-corner bias (px) of the same renders before the edge model had the quiet zone's outer
/// step (commit 373e708): per σ, [one cell on 0.1, one cell on 0.35, wide plate on 0.35].
const BEFORE_ANALYTIC: [[f64; 3]; 3] = [
    [0.0052, 0.0046, 0.0043],
    [0.0404, 0.0273, 0.0058],
    [0.2931, 0.2090, 0.0185],
];
const BEFORE_SUPERSAMPLER: [[f64; 3]; 3] = [
    [0.0028, 0.0027, 0.0030],
    [0.0395, 0.0264, 0.0055],
    [0.2903, 0.2066, 0.0171],
];

fn check(renderer: Renderer, before: [[f64; 3]; 3]) {
    let rows = table(renderer);
    println!("{renderer:?}: bias before → after, px");
    println!("blur σ | quiet zone on 0.1 | quiet zone on 0.35 | wide plate on 0.35");
    for (i, (sigma, dark, grey, wide, _)) in rows.iter().enumerate() {
        println!(
            "{sigma:6.1} |  {:6.4} → {:6.4} |   {:6.4} → {:6.4} |    {:6.4} → {:6.4}",
            before[i][0], dark.bias, before[i][1], grey.bias, before[i][2], wide.bias
        );
    }
    for (sigma, dark, grey, wide, plain) in rows {
        for (what, cell) in [("on 0.1", &dark), ("on 0.35", &grey), ("wide", &wide)] {
            assert_eq!(cell.found, PHASES, "{renderer:?} {what}, σ {sigma}");
        }
        for (what, cell) in [("on 0.1", &dark), ("on 0.35", &grey)] {
            assert!(
                cell.bias <= QUIET_ZONE_LIMIT_PX,
                "{renderer:?} quiet zone only {what}, σ {sigma}: bias {:.4}",
                cell.bias
            );
        }
        // Modelling the background costs a wide plate nothing: against the same corner fit
        // without it, on the same renders (the figures of before the pixel model, `before`,
        // are the profile fit's, whose phase ripple hid in its mean).
        assert!(
            wide.bias <= plain.bias + WIDE_MARGIN_PX,
            "{renderer:?} wide plate, σ {sigma}: bias {:.4}, without the background's step {:.4}",
            wide.bias,
            plain.bias
        );
    }
}

#[test]
fn one_cell_quiet_zone_on_the_analytic_renderer() {
    check(Renderer::Analytic, BEFORE_ANALYTIC);
}

#[test]
fn one_cell_quiet_zone_on_the_supersampler() {
    check(Renderer::Supersampler, BEFORE_SUPERSAMPLER);
}

/// The background level is a free parameter the window always observes: on dark steel it comes
/// out dark, on a white plate wider than the setting says it comes out white and costs nothing;
/// a plate declared wider than the window reaches drops the outer step and keeps the window in
/// the white. A quiet zone that is no width at all is refused, not fitted.
#[test]
fn the_background_level_and_the_quiet_zone_setting() {
    use digsight_vision::{RefineError, TagFamily, refine_corners};
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let sigma = 1.0;
    // Mean over the four edges of every phase's fitted background step, relative to the contrast.
    fn relative_step(
        detector: &mut Detector,
        renders: &[(
            digsight_vision::CameraModel,
            digsight_vision::render::Rendered,
        )],
        settings: &RefineSettings,
    ) -> f64 {
        let (mut sum, mut n) = (0.0, 0.0);
        for (camera, r) in renders {
            let d = detector.detect(&r.image).unwrap();
            let d = d.iter().find(|d| d.id == 0).unwrap();
            let refined = refine_corners(&r.image, camera, d, settings).unwrap();
            for e in refined.edges {
                sum += e
                    .background_step
                    .map(|b| b / e.contrast)
                    .unwrap_or(f64::NAN);
                n += 1.0;
            }
        }
        sum / n
    }
    fn modelled(
        detector: &mut Detector,
        (camera, r): &(
            digsight_vision::CameraModel,
            digsight_vision::render::Rendered,
        ),
        settings: &RefineSettings,
    ) -> Vec<bool> {
        let d = detector.detect(&r.image).unwrap();
        let d = d.iter().find(|d| d.id == 0).unwrap();
        let refined = refine_corners(&r.image, camera, d, settings).unwrap();
        refined
            .edges
            .iter()
            .map(|e| e.background_modelled)
            .collect()
    }
    let defaults = modelling();
    let steel = renders(Renderer::Analytic, sigma, 0.0, 0.1);
    // White 0.85, black 0.05, steel 0.1: the background is (0.1 − 0.85)/0.8 of the contrast.
    let expected = (0.1 - 0.85) / (0.85 - 0.05);
    let found = relative_step(&mut detector, &steel, &defaults);
    println!(
        "one cell on steel: background step {found:+.4} of the contrast (expected {expected:+.4})"
    );
    assert!((found - expected).abs() < 0.02, "{found} vs {expected}");
    assert!(
        modelled(&mut detector, &steel[0], &defaults)
            .iter()
            .all(|&m| m)
    );

    let plate = renders(Renderer::Analytic, sigma, 4.0, 0.1);
    let found = relative_step(&mut detector, &plate, &defaults);
    println!("five cells of white, setting 1: background step {found:+.4} of the contrast");
    assert!(found.abs() < 0.01, "{found}");
    // White beyond the zone: the edge is fitted without the background's step.
    assert!(
        modelled(&mut detector, &plate[0], &defaults)
            .iter()
            .all(|&m| !m)
    );
    let default_bias = measure_with(&mut detector, &plate, &modelling()).1;

    // Declared as it is: five cells, wider than the window reaches at ~9 px per cell.
    let declared = RefineSettings {
        quiet_zone_cells: 5.0,
        ..modelling()
    };
    let (_, bias) = measure_with(&mut detector, &plate, &declared);
    let fits = {
        let (camera, r) = &plate[0];
        let d = detector.detect(&r.image).unwrap();
        let d = d.iter().find(|d| d.id == 0).unwrap();
        refine_corners(&r.image, camera, d, &declared)
            .unwrap()
            .edges
    };
    println!(
        "five cells of white: bias {:.4} px with setting 1, {:.4} px with setting 5",
        default_bias.bias, bias.bias
    );
    assert!(fits.iter().all(|e| e.background_step.is_none()));
    assert_eq!(bias.found, PHASES);
    assert!(
        bias.bias <= BEFORE_ANALYTIC[1][2] + WIDE_MARGIN_PX,
        "{}",
        bias.bias
    );
    assert!(
        default_bias.bias <= BEFORE_ANALYTIC[1][2] + WIDE_MARGIN_PX,
        "{}",
        default_bias.bias
    );

    let (camera, r) = &steel[0];
    let d = detector.detect(&r.image).unwrap();
    let d = d.iter().find(|d| d.id == 0).unwrap();
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let settings = RefineSettings {
            quiet_zone_cells: bad,
            ..RefineSettings::default()
        };
        match refine_corners(&r.image, camera, d, &settings) {
            Err(RefineError::QuietZone(_)) => {}
            other => panic!("quiet_zone_cells {bad}: {other:?}"),
        }
    }
    assert_eq!(d.family, TagFamily::Tag36h11);
}

/// The refinement with the background beyond the quiet zone modelled (off by default).
fn modelling() -> digsight_vision::RefineSettings {
    digsight_vision::RefineSettings {
        quiet_zone_background: true,
        ..digsight_vision::RefineSettings::default()
    }
}
