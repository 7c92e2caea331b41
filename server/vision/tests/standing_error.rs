//! The refined corners' standing error against the part of their covariance that says it does
//! not average out (`Refined::standing_covariance`), on the analytic renderer: a static camera,
//! one sub-pixel phase, fresh noise only — the normal case for a benchmark tag. Per phase the
//! corners' mean error over the noise draws is what the camera keeps; its NEES against the
//! standing covariance plus the noise part over the draws says whether the covariance covers it.
//! Over PSF shapes (Gaussian, defocus disk, box), blur from sharp to soft, and tag sizes from
//! 20 px cells to 5 px.

mod analytic_common;
mod common;

use analytic_common::{PHASES, phased_camera};
use common::{board_ahead, camera_pose, tag36h11};
use digsight_vision::render::analytic::{self, AnalyticSettings, Psf};
use digsight_vision::render::placement::turned;
use digsight_vision::{Detector, DetectorSettings, RefineSettings, TagFamily, refine_corners};
use nalgebra::{SMatrix, SVector};

/// Noise draws per phase.
const DRAWS: usize = 6;

struct CellResult {
    refined: usize,
    /// Mean over phases of NEES/8 of the draws' mean error, with and without the standing part.
    nees: f64,
    nees_without: f64,
    /// RMS (px, per coordinate) of the observed standing error and of the predicted standing σ.
    observed: f64,
    predicted: f64,
    /// Means over the edges: fitted blur σ, the odd misfit's edge move (px) and the standing σ.
    sigma: f64,
    odd_px: f64,
    even_px: f64,
    standing_px: f64,
}

fn measure(
    detector: &mut Detector,
    refine: &RefineSettings,
    psf: Psf,
    distance: f64,
    noise: f64,
) -> CellResult {
    let mut scene = board_ahead(tag36h11(0, 0.46), distance, 20f64.to_radians());
    scene.markers[0].pose = turned(&scene.markers[0].pose, 0.0, 10f64.to_radians());
    let (mut nees, mut nees_without, mut observed, mut predicted) = (0.0, 0.0, 0.0, 0.0);
    let mut refined = 0;
    let (mut sigma, mut odd_px, mut even_px, mut standing_px, mut edges) =
        (0.0, 0.0, 0.0, 0.0, 0.0);
    for k in 0..PHASES {
        let camera = phased_camera(k);
        let settings = AnalyticSettings {
            psf,
            ..AnalyticSettings::default()
        };
        let linear = analytic::render_linear(&camera, &camera_pose(), &scene, &settings).unwrap();
        let mut errors = Vec::new();
        let (mut total, mut standing) = (SMatrix::<f64, 8, 8>::zeros(), SMatrix::zeros());
        for draw in 0..DRAWS {
            let exposure = AnalyticSettings {
                noise_grey_levels: noise,
                seed: 1000 * k as u64 + draw as u64,
                ..AnalyticSettings::default()
            };
            let r = analytic::expose(&linear, &exposure).unwrap();
            let truth = r.truth_for(TagFamily::Tag36h11, 0).unwrap().corners;
            let Some(d) = detector
                .detect(&r.image)
                .unwrap()
                .into_iter()
                .find(|d| d.id == 0)
            else {
                continue;
            };
            let Ok(fit) = refine_corners(&r.image, &camera, &d, refine) else {
                continue;
            };
            errors.push(SVector::<f64, 8>::from_fn(|i, _| {
                let e = fit.corners[i / 2] - truth[i / 2];
                if i % 2 == 0 { e.x } else { e.y }
            }));
            for e in &fit.edges {
                sigma += e.sigma_px;
                odd_px +=
                    e.misfit_shape * e.sigma_px * (2.0 * std::f64::consts::PI).sqrt() / e.contrast;
                even_px += e.misfit_asymmetric * e.sigma_px * (2.0 * std::f64::consts::PI).sqrt()
                    / e.contrast;
                standing_px += e.standing_px;
                edges += 1.0;
            }
            total += fit.covariance;
            standing += fit.standing_covariance;
        }
        if errors.len() < 2 {
            continue;
        }
        refined += 1;
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<SVector<f64, 8>>() / n;
        let (total, standing) = (total / n, standing / n);
        let averaged = standing + (total - standing) / n;
        let without = (total - standing) / n;
        let chi = |c: SMatrix<f64, 8, 8>| (mean.transpose() * c.try_inverse().unwrap() * mean)[0];
        nees += chi(averaged) / 8.0;
        nees_without += chi(without) / 8.0;
        observed += mean.norm_squared() / 8.0;
        predicted += standing.trace() / 8.0;
    }
    let m = refined.max(1) as f64;
    CellResult {
        refined,
        nees: nees / m,
        nees_without: nees_without / m,
        observed: (observed / m).sqrt(),
        predicted: (predicted / m).sqrt(),
        sigma: sigma / edges,
        odd_px: odd_px / edges,
        even_px: even_px / edges,
        standing_px: standing_px / edges,
    }
}

#[test]
fn the_standing_covariance_covers_what_a_static_camera_keeps_pixel_model() {
    check(&RefineSettings::default(), "pixel model (the default)");
}

#[test]
fn the_standing_covariance_covers_what_a_static_camera_keeps_profile_fit() {
    let profile = RefineSettings {
        pixel_model: false,
        ..RefineSettings::default()
    };
    check(&profile, "profile fit");
}

fn check(refine: &RefineSettings, label: &str) {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    println!(
        "{label}: standing error of refined corners, analytic renders, 0.46 m tag36h11 yaw 20° \
         pitch 10°, {PHASES} phases × {DRAWS} noise draws; NEES/8 of the draws' mean error"
    );
    println!(
        "PSF       σ px  dist  noise | phases  observed  predicted | NEES/8  without | edge σ  shape px  asym px  standing px"
    );
    let mut rows = Vec::new();
    for sigma in [0.4, 1.0, 2.0] {
        for (name, psf) in [
            ("Gaussian", Psf::Gaussian { sigma_px: sigma }),
            (
                "disk",
                Psf::Disk {
                    radius_px: 2.0 * sigma,
                },
            ),
            (
                "box",
                Psf::Box {
                    width_px: 12f64.sqrt() * sigma,
                },
            ),
        ] {
            for (distance, noise) in [(5.0, 2.0), (10.0, 2.0), (10.0, 8.0), (20.0, 2.0)] {
                let c = measure(&mut detector, refine, psf, distance, noise);
                println!(
                    "{label:7.7} {name:9} {sigma:4.1} {distance:5.0} {noise:6.1} | {:6} {:9.4} {:10.4} | {:6.2} {:7.2} | {:6.3} {:7.4} {:7.4} {:7.4}",
                    c.refined,
                    c.observed,
                    c.predicted,
                    c.nees,
                    c.nees_without,
                    c.sigma,
                    c.odd_px,
                    c.even_px,
                    c.standing_px
                );
                rows.push((name, sigma, distance, noise, c));
            }
        }
    }
    // The safe side is held: no cell's standing error is outside what the covariance says
    // (NEES/8 ≤ 1 would be exact; 16 phases leave about ±0.25 of statistical spread). The model
    // is a bound, so some cells are conservative: the pixel model's phase-ripple term is set by
    // images filtered after sampling (`refine.rs`, PIXEL_RIPPLE), which this renderer's smooth
    // blur is not, lowered where the residuals show less mismatch (MISMATCH_GAIN). Measured
    // 2026-12-25 (fits built on their own corners, soft gain 0.2, misfit counted when
    // significant, the ripple from the mismatch): pixel model 0.03–0.80, σ 0.4 cells 0.04–0.32
    // (0.00–0.07 with the bound alone; without the standing part 10 of 36 cells over 1.25, up to
    // 33×); profile fit 0.04–1.00 (without it 24 of 36 over, up to 21×).
    for (name, sigma, distance, noise, c) in &rows {
        assert_eq!(
            c.refined, PHASES,
            "{label}: {name} σ {sigma} {distance} m noise {noise}"
        );
        assert!(
            c.nees <= 1.25,
            "{label}: {name} σ {sigma} {distance} m noise {noise}: NEES/8 {:.2}, standing error {:.4} px \
             observed against {:.4} predicted",
            c.nees,
            c.observed,
            c.predicted
        );
    }
}
