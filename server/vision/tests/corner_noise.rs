//! σ_u as the paper's fig. 11 measures it: repeated images of a static scene, the spread of each
//! corner about its own mean. `RenderSettings::outdoor` must put it in the paper's 0.1–0.2 px
//! through physical effects (defocus, sensor noise, JPEG), never noise added to true corners.

mod common;

use common::*;
use digsight_vision::render::RenderSettings;
use digsight_vision::{Detector, DetectorSettings};

#[test]
fn outdoor_renders_give_the_papers_corner_noise() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let (mut pooled, mut n) = (0.0, 0.0);
    println!("outdoor preset, 0.46 m tag36h11, 1280x960 f=1731, decimate 2, 24 renders each");
    println!("distance  yaw   sigma_u(px)  bias(px)");
    for distance in [5.0, 10.0, 15.0] {
        for yaw_deg in [0.0f64, 30.0] {
            let scene = board_ahead(tag36h11(0, 0.46), distance, yaw_deg.to_radians());
            let renders = (0..24).map(|seed| render_ahead(&scene, &RenderSettings::outdoor(seed)));
            let s = corner_stats(renders, &mut detector, 0);
            assert_eq!(s.found, s.renders, "tag lost at {distance} m");
            println!(
                "{distance:6.1} m {yaw_deg:4.0}°  {:9.3}  {:9.3}",
                s.spread, s.bias
            );
            pooled += s.spread * s.spread;
            n += 1.0;
        }
    }
    let sigma_u = (pooled / n).sqrt();
    println!("pooled sigma_u = {sigma_u:.3} px");
    assert!(
        (0.1..=0.2).contains(&sigma_u),
        "sigma_u {sigma_u} px outside the paper's 0.1–0.2 px"
    );
}

#[test]
fn clean_renders_have_no_corner_noise_at_all() {
    // The control: with no sensor noise every render is the same, so spread is zero and what the
    // outdoor test measures is the camera's effects, not the renderer's.
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let scene = board_ahead(tag36h11(0, 0.46), 10.0, 0.3);
    let renders = (0..4).map(|seed| render_ahead(&scene, &RenderSettings::clean().with_seed(seed)));
    let s = corner_stats(renders, &mut detector, 0);
    assert_eq!(s.found, 4);
    assert!(s.spread < 1e-9, "{s:?}");
}
