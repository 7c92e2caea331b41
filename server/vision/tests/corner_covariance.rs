//! The refinement's corner covariance against the corners' real spread over repeated renders of a
//! static scene (the paper's fig. 11 method, applied to the whole 8×8 covariance, correlations
//! included). The spread is what fresh noise moves, so it is held against the covariance less its
//! standing part (`tests/standing_error.rs` holds that part against what a static camera keeps).

mod common;

use common::*;
use digsight_vision::render::RenderSettings;
use digsight_vision::{Detector, DetectorSettings, RefineSettings, refine_corners};
use nalgebra::{SMatrix, SVector};

#[test]
fn predicted_corner_covariance_matches_the_spread() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let camera = paper_camera();
    println!("outdoor renders, 40 per row; NEES/8 of the 8-vector of corners about their mean");
    println!("distance  yaw  spread/predicted  NEES/8");
    let (mut spread_total, mut predicted_total) = (0.0, 0.0);
    for distance in [3.0, 5.0, 10.0, 15.0] {
        for yaw_deg in [0.0f64, 35.0] {
            let scene = board_ahead(tag36h11(0, 0.46), distance, yaw_deg.to_radians());
            let mut xs = Vec::new();
            let mut covs = Vec::new();
            for seed in 0..40 {
                let r = render_ahead(&scene, &RenderSettings::outdoor(seed));
                let d = detector.detect(&r.image).unwrap();
                let d = d.iter().find(|d| d.id == 0).unwrap();
                let f = refine_corners(&r.image, &camera, d, &RefineSettings::default()).unwrap();
                xs.push(SVector::<f64, 8>::from_iterator(
                    f.corners.iter().flat_map(|c| [c.x, c.y]),
                ));
                // What fresh noise moves: the standing part stays with the static scene.
                covs.push(f.covariance - f.standing_covariance);
            }
            let n = xs.len() as f64;
            let mean = xs.iter().sum::<SVector<f64, 8>>() / n;
            let pred = covs.iter().sum::<SMatrix<f64, 8, 8>>() / n;
            let inv = pred.try_inverse().unwrap();
            let nees: f64 = xs
                .iter()
                .map(|x| ((x - mean).transpose() * inv * (x - mean))[0])
                .sum::<f64>()
                / (n - 1.0);
            let spread: f64 = xs.iter().map(|x| (x - mean).norm_squared()).sum::<f64>() / (n - 1.0);
            let ratio = (spread / pred.trace()).sqrt();
            println!(
                "{distance:6.1} m {yaw_deg:4.0}°  {ratio:16.3}  {:6.3}",
                nees / 8.0
            );
            spread_total += spread;
            predicted_total += pred.trace();
            // The statistical spread of NEES/8 over 40 renders is about ±0.08; the correlation
            // model is not perfect (JPEG's 8-pixel blocks when a cell is about as wide), so the
            // bound is looser than that.
            assert!(
                (0.75..1.4).contains(&(nees / 8.0)),
                "NEES/8 {} at {distance} m {yaw_deg}°",
                nees / 8.0
            );
        }
    }
    let pooled = (spread_total / predicted_total).sqrt();
    println!("pooled spread / predicted = {pooled:.3}");
    assert!((0.9..1.1).contains(&pooled), "{pooled}");
}

/// The whole covariance, standing part included, against the corners' error from the truth over
/// outdoor renders (clutter, uneven light, JPEG and noise fresh in every render): what a solve
/// from one frame is told. The standing part is a bound (`tests/standing_error.rs`), so the NEES
/// may sit under 1; it must not sit over it, and without the standing part it does at 10–15 m.
#[test]
fn the_whole_covariance_covers_the_error_from_the_truth() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let camera = paper_camera();
    println!("outdoor renders, 20 per row; NEES/8 of the corners' error from the truth");
    println!("distance  yaw  whole covariance  without the standing part");
    let mut without_over = 0;
    for distance in [3.0, 5.0, 10.0, 15.0] {
        for yaw_deg in [0.0f64, 35.0] {
            let scene = board_ahead(tag36h11(0, 0.46), distance, yaw_deg.to_radians());
            let (mut whole, mut without) = (0.0, 0.0);
            const RENDERS: u64 = 20;
            for seed in 0..RENDERS {
                let r = render_ahead(&scene, &RenderSettings::outdoor(seed));
                let truth = r
                    .truth_for(digsight_vision::TagFamily::Tag36h11, 0)
                    .unwrap()
                    .corners;
                let d = detector.detect(&r.image).unwrap();
                let d = d.iter().find(|d| d.id == 0).unwrap();
                let f = refine_corners(&r.image, &camera, d, &RefineSettings::default()).unwrap();
                let e = SVector::<f64, 8>::from_fn(|i, _| {
                    let v = f.corners[i / 2] - truth[i / 2];
                    if i % 2 == 0 { v.x } else { v.y }
                });
                let chi = |c: SMatrix<f64, 8, 8>| (e.transpose() * c.try_inverse().unwrap() * e)[0];
                whole += chi(f.covariance) / 8.0;
                without += chi(f.covariance - f.standing_covariance) / 8.0;
            }
            let (whole, without) = (whole / RENDERS as f64, without / RENDERS as f64);
            println!("{distance:6.1} m {yaw_deg:4.0}°  {whole:16.2}  {without:25.2}");
            // 20 renders of 8 coordinates: the mean's statistical spread is about ±0.1.
            assert!(whole < 1.25, "NEES/8 {whole:.2} at {distance} m {yaw_deg}°");
            without_over += usize::from(without > 1.1);
        }
    }
    // Measured 2026-12: whole 0.57–1.06, without 0.81–1.33 (over 1.1 at 10 and 15 m).
    assert!(without_over >= 2, "the standing part covered nothing");
}
