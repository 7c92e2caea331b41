//! σ_u as the paper's fig. 11 measures it: repeated images of a static scene, the spread of each
//! corner about its own mean. `RenderSettings::outdoor` must put AprilTag's corner noise in the
//! paper's 0.1–0.2 px through physical effects (defocus, sensor noise, JPEG), never noise added to
//! true corners; the refined corners' own σ_u is measured beside it.

mod common;

use common::*;
use digsight_vision::render::RenderSettings;
use digsight_vision::{Detector, DetectorSettings};

#[test]
fn outdoor_renders_give_the_papers_corner_noise() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let (mut pooled, mut pooled_refined, mut n) = (0.0, 0.0, 0.0);
    println!("outdoor preset, 0.46 m tag36h11, 1280x960 f=1731, decimate 2, 24 renders each");
    println!("distance  yaw | AprilTag sigma_u  bias | refined sigma_u  bias");
    for distance in [5.0, 10.0, 15.0] {
        for yaw_deg in [0.0f64, 30.0] {
            let scene = board_ahead(tag36h11(0, 0.46), distance, yaw_deg.to_radians());
            let renders: Vec<_> = (0..24)
                .map(|seed| render_ahead(&scene, &RenderSettings::outdoor(seed)))
                .collect();
            let s = corner_stats(renders.iter().cloned(), &mut detector, 0);
            let r = refined_corner_stats(renders.into_iter(), &mut detector, 0);
            assert_eq!(s.found, s.renders, "tag lost at {distance} m");
            println!(
                "{distance:6.1} m {yaw_deg:4.0}° | {:16.3} {:5.3} | {:15.3} {:5.3}",
                s.spread, s.bias, r.spread, r.bias
            );
            pooled += s.spread * s.spread;
            pooled_refined += r.spread * r.spread;
            n += 1.0;
        }
    }
    let sigma_u = (pooled / n).sqrt();
    let refined = (pooled_refined / n).sqrt();
    println!("pooled sigma_u: AprilTag {sigma_u:.3} px, refined {refined:.3} px");
    // The refinement fits every pixel along an edge, so it is less noisy than the detector whose
    // noise the paper measured; the renders are held to the paper's figure for that detector.
    assert!(refined < sigma_u);
    assert!(
        (0.1..=0.2).contains(&sigma_u),
        "sigma_u {sigma_u} px outside the paper's 0.1–0.2 px"
    );
}

#[test]
fn renders_repeat_exactly_and_supersampling_adds_almost_no_noise() {
    // The control: one seed gives one image, and with no camera effects the only thing that
    // varies between seeds is the supersampling's jitter, whose corner noise must be far below
    // what the outdoor test measures, so that figure is the camera's effects, not the renderer's.
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let scene = board_ahead(tag36h11(0, 0.46), 10.0, 0.3);
    let again = |seed| render_ahead(&scene, &RenderSettings::outdoor(seed)).image;
    assert_eq!(again(3), again(3));
    let renders = (0..8).map(|seed| render_ahead(&scene, &RenderSettings::clean().with_seed(seed)));
    let s = corner_stats(renders, &mut detector, 0);
    println!(
        "clean renders, jitter only: AprilTag corner spread {:.4} px",
        s.spread
    );
    assert_eq!(s.found, 8);
    assert!(s.spread < 0.03, "{s:?}");
}
