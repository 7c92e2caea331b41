//! The project's detector and corner refinement on images of the second, independent renderer
//! (`render::analytic`: exact area coverage, closed-form PSF integrals): does AprilTag find the
//! tags, and what bias and RMS does `refine_corners` have over sub-pixel phases, blur, PSF shape
//! and noise? Issue 15 found 0.015–0.035 px on another renderer's images; this table measures it
//! on ours, as the input to fixing it, for the default profile fit and for the pixel-direct one
//! (`RefineSettings::pixel_model`). The assertions hold today's figures with a margin so a
//! regression shows; they are not targets.

mod analytic_common;
mod common;

use analytic_common::*;
use common::*;
use digsight_vision::render::analytic::{self, AnalyticSettings, Psf};
use digsight_vision::{
    Detector, DetectorSettings, RefineSettings, TagFamily, refine_corners, refine_corners_from,
};
use nalgebra::Vector2;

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
        "PSF       blur σ  noise | refined: found   bias  outward     RMS   worst | pixel model: found   bias  outward     RMS   worst | AprilTag: bias     RMS"
    );
    let pixel = RefineSettings {
        pixel_model: true,
        ..RefineSettings::default()
    };
    let profile = RefineSettings {
        pixel_model: false,
        ..RefineSettings::default()
    };
    let mut pixel_table = Vec::new();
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
                let (raw, c) = measure_with(&mut detector, &renders, &profile);
                let (_, x) = measure_with(&mut detector, &renders, &pixel);
                println!(
                    "{name:9} {sigma:5.1}  {noise:5.1} |          {:2}/{PHASES} {:6.4} {:+8.4} {:7.4} {:7.4} |              {:2}/{PHASES} {:6.4} {:+8.4} {:7.4} {:7.4} |           {:6.4} {:7.4}",
                    c.found,
                    c.bias,
                    c.outward,
                    c.rms,
                    c.worst,
                    x.found,
                    x.bias,
                    x.outward,
                    x.rms,
                    x.worst,
                    raw.bias,
                    raw.rms
                );
                table.push((name, sigma, noise, c));
                pixel_table.push((name, sigma, noise, x));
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
    // The pixel-direct fit (`RefineSettings::pixel_model`) on the same renders, measured 2026-12:
    // bias ≤ 0.0027 / 0.0076 / 0.026 px and RMS 0.003–0.008 / 0.005–0.011 / 0.019–0.032 px at
    // σ 0.4 / 1 / 2 (the profile fit's RMS: 0.035–0.043 / 0.011–0.016 / 0.020–0.036). What is left
    // at σ 2 is the bias both fits share (the background two cells out, which the default
    // settings do not model), not the sampling. Limits with a margin, and at σ 0.4 the pixel
    // model must keep its RMS under a third of the profile fit's: that is what it is for.
    for ((name, sigma, noise, x), (_, _, _, c)) in pixel_table.iter().zip(&table) {
        assert_eq!(
            x.found, PHASES,
            "pixel model, {name} σ {sigma} noise {noise}: not every phase refined"
        );
        let (bias_limit, rms_limit) = match (*name, *sigma) {
            (_, 0.4) => (0.006, 0.012),
            (_, 1.0) => (0.010, 0.015),
            ("Gaussian", _) => (0.025, 0.032),
            _ => (0.035, 0.040),
        };
        assert!(
            x.bias <= bias_limit && x.rms <= rms_limit,
            "pixel model, {name} σ {sigma} noise {noise}: bias {:.4} (limit {bias_limit}), RMS {:.4} (limit {rms_limit})",
            x.bias,
            x.rms
        );
        if *sigma == 0.4 {
            assert!(
                x.rms < c.rms / 3.0,
                "pixel model, {name} σ 0.4 noise {noise}: RMS {:.4} against the profile fit's {:.4}",
                x.rms,
                c.rms
            );
        }
    }
}

#[test]
fn fits_started_from_the_last_frame_agree_on_analytic_renders() {
    // The warm start (`RefineSettings::warm_start`) on the second renderer: a sequence of four
    // frames, fresh noise in each, the tag still or sliding 5 mm a frame, each frame's fits
    // started from the last frame's, against every pixel iterated from the image alone. 3.5 m
    // is thinned, 10 m is not; the disk PSF is a shape the edge model does not assume.
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let camera = paper_camera();
    let cold = every_pixel_from_the_image();
    let warm_settings = on_the_detectors_corners();
    let (mut worst, mut worst_sd, mut warm_cost, mut cold_cost) = (0.0f64, 0.0f64, 0usize, 0usize);
    for (distance, psf) in [
        (3.5, Psf::Gaussian { sigma_px: 0.8 }),
        (10.0, Psf::Disk { radius_px: 1.5 }),
    ] {
        for slide_mm in [0.0, 5.0] {
            let mut start = None;
            for frame in 0..4u64 {
                let mut scene = board_ahead(tag36h11(0, 0.46), distance, 0.5);
                scene.markers[0].pose.translation.vector.x += 1e-3 * slide_mm * frame as f64;
                let settings = AnalyticSettings {
                    psf,
                    noise_grey_levels: 2.0,
                    seed: frame,
                    ..AnalyticSettings::default()
                };
                let r = analytic::render(&camera, &camera_pose(), &scene, &settings).unwrap();
                let d = &detector.detect(&r.image).unwrap()[0];
                let warm =
                    refine_corners_from(&r.image, &camera, d, &warm_settings, start.as_ref())
                        .unwrap();
                let whole = refine_corners(&r.image, &camera, d, &cold).unwrap();
                let (corner, sd) = disagreement(&warm, &whole);
                worst = worst.max(corner);
                worst_sd = worst_sd.max(sd);
                if frame > 0 {
                    warm_cost += evaluations(&warm);
                    let afresh = refine_corners(&r.image, &camera, d, &warm_settings);
                    cold_cost += evaluations(&afresh.unwrap());
                }
                start = Some(warm.start);
            }
        }
    }
    let ratio = warm_cost as f64 / cold_cost as f64;
    println!(
        "analytic renders, from the last frame against every pixel from the image: corners \
         within {worst:.1e} px, σ within {:.2} %, {ratio:.2} of the evaluations of a fit from \
         the image",
        100.0 * worst_sd
    );
    // Measured 2.4e-5 px, 0.03 % and 0.94 (counted, not timed: the same on any machine). The
    // corner bound is the fits' own stopping rule (1e-4 px an offset, two edges a corner).
    assert!(worst < 3e-4, "{worst} px");
    assert!(worst_sd < 0.01, "σ differs by {:.2} %", 100.0 * worst_sd);
    assert!(ratio < 0.98, "{ratio:.2} of the cost");
}

/// A camera with a gamma response (sRGB-like webcams: grey = 255·light^(1/2.2)), on both
/// renderers' gamma sensors (the analytic one, and the supersampling one with its blur on the
/// light before the response). Declared (`[refine] gamma = 2.2`) the edge fits see the light
/// itself — on the same detection the refined corners are a linear camera's — but AprilTag works
/// on the encoded grey levels and its corners come out 0.6 px off, and a fit built on them
/// (its windows and ring geometry) carries about a tenth of that into the refined corners. Built
/// again on its own corners (`RefineSettings::anchor_on_refined`, the default) it sheds it.
/// Undeclared, the edge's profile is asymmetric and the tag comes out 0.3 px small, with an even
/// misfit that says so.
#[test]
fn a_declared_gamma_keeps_a_gamma_cameras_corners() {
    use digsight_vision::render::{RenderSettings, Rendered, render};
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let scene = tilted_scene_at_10_m();
    let phases = 8;
    let declared = RefineSettings {
        gamma: 2.2,
        ..RefineSettings::default()
    };
    let declared_once = RefineSettings {
        anchor_on_refined: false,
        ..declared.clone()
    };
    for analytic_renderer in [true, false] {
        let render_with = |gamma: f64, k: usize| {
            let camera = phased_camera(k);
            let r = if analytic_renderer {
                let settings = AnalyticSettings {
                    psf: Psf::Gaussian { sigma_px: 1.0 },
                    noise_grey_levels: 2.0,
                    gamma,
                    seed: k as u64,
                    ..AnalyticSettings::default()
                };
                analytic::render(&camera, &camera_pose(), &scene, &settings).unwrap()
            } else {
                let settings = RenderSettings {
                    defocus_sigma_px: 1.0,
                    read_noise: 2.0,
                    gamma,
                    seed: k as u64,
                    ..RenderSettings::clean()
                };
                render(&camera, &camera_pose(), &scene, &settings).unwrap()
            };
            (camera, r)
        };
        let linear: Vec<_> = (0..phases).map(|k| render_with(1.0, k)).collect();
        let encoded: Vec<_> = (0..phases).map(|k| render_with(2.2, k)).collect();
        let (_, on_linear) = measure(&mut detector, &linear);
        let (raw, with_gamma) = measure_with(&mut detector, &encoded, &declared);
        let (_, without) = measure(&mut detector, &encoded);
        let (_, once) = measure_with(&mut detector, &encoded, &declared_once);
        // The worst even misfit (of the contrast) with and without the gamma declared.
        let (mut even_declared, mut even_undeclared) = (0.0f64, 0.0f64);
        let worst_even = |fit: &digsight_vision::Refined| {
            fit.edges
                .iter()
                .map(|e| e.misfit_asymmetric / e.contrast)
                .fold(0.0, f64::max)
        };
        for (camera, r) in &encoded {
            let r: &Rendered = r;
            let d = detector
                .detect(&r.image)
                .unwrap()
                .into_iter()
                .find(|d| d.id == 0)
                .unwrap();
            let fit = refine_corners(&r.image, camera, &d, &declared).unwrap();
            even_declared = even_declared.max(worst_even(&fit));
            let undeclared =
                refine_corners(&r.image, camera, &d, &RefineSettings::default()).unwrap();
            even_undeclared = even_undeclared.max(worst_even(&undeclared));
        }
        let renderer = if analytic_renderer {
            "analytic"
        } else {
            "supersampling"
        };
        println!(
            "{renderer} renderer, gamma 2.2 camera, 10 m, σ 1 px, {phases} phases: AprilTag RMS \
             {:.3} px; linear camera refined {:.4} px; gamma declared {:.4} (outward {:+.4}), \
             built on the detector's corners only {:.4}, worst even misfit {:.4} of the \
             contrast; undeclared {:.4} (outward {:+.4}), even misfit {:.4}",
            raw.rms,
            on_linear.rms,
            with_gamma.rms,
            with_gamma.outward,
            once.rms,
            even_declared,
            without.rms,
            without.outward,
            even_undeclared
        );
        assert_eq!(with_gamma.found, phases, "{renderer}");
        // Measured 0.0136 / 0.0288 px declared against 0.0090 / 0.0261 on a linear camera
        // (analytic / supersampling), and 0.052 / 0.060 built on the detector's corners only.
        assert!(
            with_gamma.rms < 1.6 * on_linear.rms + 0.003,
            "{renderer}: declared gamma {} px against {} on a linear camera",
            with_gamma.rms,
            on_linear.rms
        );
        assert!(
            once.rms > 1.5 * with_gamma.rms,
            "{renderer}: built on the detector's corners {} px, on the refined ones {}",
            once.rms,
            with_gamma.rms
        );
        assert!(
            without.outward.abs() > 3.0 * with_gamma.outward.abs(),
            "{renderer}"
        );
        assert!(even_undeclared > 2.0 * even_declared, "{renderer}");
    }
}

/// A still tag in a sequence (fresh noise only, the benchmark's case) is built on the last
/// frame's refined corners (`RefineSettings::anchor_on_refined` with the warm start): what it
/// keeps of the detector's error is then gone without a second fit each frame. Blur σ 2 px,
/// where AprilTag's corners are 0.15 px off and a fit built on them keeps a tenth of that.
#[test]
fn a_still_tag_is_built_on_its_last_refined_corners() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let scene = tilted_scene_at_10_m();
    let once = on_the_detectors_corners();
    let anchored = RefineSettings::default();
    let frames = 5u64;
    let (mut standing_once, mut standing_cold, mut standing_warm) =
        (Errors::default(), Errors::default(), Errors::default());
    let (mut cold_cost, mut warm_cost, mut once_cost) = (0usize, 0usize, 0usize);
    for k in [0, 5, 10, 15] {
        let camera = phased_camera(k);
        let linear = analytic::render_linear(
            &camera,
            &camera_pose(),
            &scene,
            &AnalyticSettings {
                psf: Psf::Gaussian { sigma_px: 2.0 },
                ..AnalyticSettings::default()
            },
        )
        .unwrap();
        let mut start = None;
        let mut sums = [[Vector2::zeros(); 4]; 3];
        let mut truth = None;
        for frame in 0..frames {
            let settings = AnalyticSettings {
                noise_grey_levels: 2.0,
                seed: 1000 * k as u64 + frame,
                ..AnalyticSettings::default()
            };
            let r = analytic::expose(&linear, &settings).unwrap();
            let t = r.truth_for(TagFamily::Tag36h11, 0).unwrap().corners;
            let d = &detector.detect(&r.image).unwrap()[0];
            let fits = [
                refine_corners(&r.image, &camera, d, &once).unwrap(),
                refine_corners(&r.image, &camera, d, &anchored).unwrap(),
                refine_corners_from(&r.image, &camera, d, &anchored, start.as_ref()).unwrap(),
            ];
            if frame > 0 {
                once_cost += evaluations(&fits[0]);
                cold_cost += evaluations(&fits[1]);
                warm_cost += evaluations(&fits[2]);
            }
            for (sum, fit) in sums.iter_mut().zip(&fits) {
                for c in 0..4 {
                    sum[c] += fit.corners[c] - t[c];
                }
            }
            start = Some(fits[2].start);
            truth = Some(t);
        }
        // Each way's mean over the frames: what a static camera keeps.
        let truth = truth.unwrap();
        for (errors, sum) in [&mut standing_once, &mut standing_cold, &mut standing_warm]
            .into_iter()
            .zip(&sums)
        {
            let mean: [_; 4] = std::array::from_fn(|c| truth[c] + sum[c] / frames as f64);
            errors.add(&mean, &truth);
        }
    }
    let (once, cold, warm) = (
        standing_once.summary(),
        standing_cold.summary(),
        standing_warm.summary(),
    );
    let (again_ratio, once_ratio) = (
        cold_cost as f64 / once_cost as f64,
        warm_cost as f64 / once_cost as f64,
    );
    println!(
        "still tag, analytic σ 2 px, {frames} frames × 4 phases, standing RMS: built on the \
         detector's corners {:.4} px, built again on its own {:.4}, on the last frame's {:.4}; \
         evaluations against building once: built again {again_ratio:.2}, on the last frame's \
         {once_ratio:.2}",
        once.rms, cold.rms, warm.rms
    );
    // Measured 0.0250 → 0.0121 px both ways. Building again costs what building once does (1.01):
    // the second stage only polishes the first stage's thinned minimum on the new geometry
    // (0.45 of building twice when the whole fit was repeated); the last frame's corners are a
    // better start too (0.80).
    assert!(
        cold.rms < 0.6 * once.rms,
        "{} against {}",
        cold.rms,
        once.rms
    );
    assert!(
        warm.rms < 0.6 * once.rms,
        "{} against {}",
        warm.rms,
        once.rms
    );
    // Counted, not timed.
    assert!(
        again_ratio < 1.15,
        "{again_ratio:.2} of the cost of building once"
    );
    assert!(
        once_ratio < 0.95,
        "{once_ratio:.2} of the cost of building once"
    );
}
