//! Detection of rendered 0.46 m tag36h11 tags with the paper's camera (1280×960, f = 1731 px): the
//! corner error against the truth by distance and angle, and the paper's Table 1 detectable
//! distances.

mod common;

use common::*;
use digsight_vision::render::placement::{facing, look_at, turned};
use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
use digsight_vision::{CameraModel, Detector, DetectorSettings, WhiteBlackDiff};
use nalgebra::Point3;

#[test]
fn corner_error_by_distance_and_angle() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    println!("0.46 m tag36h11, 1280x960 f=1731, default detector (decimate 2, refine_edges)");
    println!(
        "outdoor = RenderSettings::outdoor (σ_u 0.1–0.2 px), 10 renders each; clean = 1 render"
    );
    println!(
        "distance  angle  found  outdoor rms  spread  bias | clean rms | refined rms  spread  bias"
    );
    for distance in [2.0, 5.0, 10.0, 15.0] {
        for angle_deg in [0.0f64, 45.0] {
            let scene = board_ahead(tag36h11(0, 0.46), distance, angle_deg.to_radians());
            let renders: Vec<_> = (0..10)
                .map(|seed| render_ahead(&scene, &RenderSettings::outdoor(seed)))
                .collect();
            let outdoor = corner_stats(renders.iter().cloned(), &mut detector, 0);
            let refined = refined_corner_stats(renders.into_iter(), &mut detector, 0);
            let clean = corner_stats(
                std::iter::once(render_ahead(&scene, &RenderSettings::clean())),
                &mut detector,
                0,
            );
            println!(
                "{distance:6.1} m  {angle_deg:4.0}°  {:2}/{:2}  {:10.3}  {:6.3}  {:5.3} | {:8.3} | {:10.3}  {:6.3}  {:5.3}",
                outdoor.found,
                outdoor.renders,
                outdoor.rms,
                outdoor.spread,
                outdoor.bias,
                clean.rms,
                refined.rms,
                refined.spread,
                refined.bias
            );
            assert_eq!(
                outdoor.found, outdoor.renders,
                "lost at {distance} m, {angle_deg}°"
            );
            assert_eq!(clean.found, 1);
            assert!(outdoor.rms < 0.6, "outdoor corner RMS {} px", outdoor.rms);
            assert!(
                refined.rms < outdoor.rms,
                "refinement must not make corners worse"
            );
            assert!(refined.rms < 0.25, "refined corner RMS {} px", refined.rms);
            assert!(clean.rms < 0.35, "clean corner RMS {} px", clean.rms);
            assert!(
                refined.rms < outdoor.rms,
                "refinement must not make corners worse"
            );
            assert!(refined.rms < 0.25, "refined corner RMS {} px", refined.rms);
        }
    }
}

/// Whether a 0.46 m tag at `distance`, turned by `angle`, is found in all of `seeds` renders.
fn found_every_time(
    camera: &CameraModel,
    detector: &mut Detector,
    settings: &RenderSettings,
    distance: f64,
    angle: f64,
    seeds: u64,
) -> bool {
    let eye = Point3::new(0.0, 0.0, 1.0);
    let centre = Point3::new(0.0, distance, 1.0);
    let scene = Scene {
        markers: vec![PlacedMarker {
            board: tag36h11(3, 0.46),
            pose: turned(&facing(centre, eye).unwrap(), angle, 0.0),
        }],
    };
    let pose = look_at(eye, centre).unwrap();
    (0..seeds).all(|seed| {
        let r = render(camera, &pose, &scene, &settings.clone().with_seed(seed)).unwrap();
        detector.detect(&r.image).unwrap().iter().any(|d| d.id == 3)
    })
}

#[test]
fn detectable_at_least_as_far_as_the_papers_table_1() {
    // Table 1, 0.46 m tag: max detectable distance (m) at 0° and 45°.
    let cases = [
        (
            "1280x960 f=1731",
            CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5),
            [25.91, 21.64],
        ),
        (
            "640x480 f=850",
            CameraModel::pinhole(640, 480, 850.0, 850.0, 319.5, 239.5),
            [13.41, 11.28],
        ),
    ];
    // A detectability test focuses the camera on the far range, as the paper's experiment would
    // have: the outdoor preset's 2 px defocus stands for markers away from a fixed focus.
    let focused = RenderSettings {
        defocus_sigma_px: 0.8,
        ..RenderSettings::outdoor(0)
    };
    println!("outdoor renders focused far (defocus 0.8 px), 2 seeds per distance;");
    println!("reach = last 2 m step beyond the paper's distance found in every seed");
    for (name, camera, paper) in cases {
        for decimate in [1.0, 2.0] {
            let mut detector = Detector::new(DetectorSettings {
                quad_decimate: decimate,
                ..Default::default()
            })
            .unwrap();
            for (angle_deg, paper_m) in [0.0f64, 45.0].into_iter().zip(paper) {
                let angle = angle_deg.to_radians();
                let mut found = |d| found_every_time(&camera, &mut detector, &focused, d, angle, 2);
                let at_paper = found(paper_m);
                let mut max = if at_paper { paper_m } else { 0.0 };
                if at_paper {
                    while max < 80.0 && found(max + 2.0) {
                        max += 2.0;
                    }
                }
                println!(
                    "{name} decimate {decimate} {angle_deg:2.0}°: paper {paper_m:5.2} m, found at paper's: {at_paper}, ours reaches {max:5.2} m"
                );
                if decimate == 1.0 {
                    assert!(
                        at_paper,
                        "{name} {angle_deg}°: not detected at the paper's {paper_m} m"
                    );
                }
            }
        }
    }
}

/// The flat-area threshold set from each image (`min_white_black_diff = "auto"`, the default)
/// loses no tag the lowest fixed one finds: low-contrast tags (reflectance 0.25 on 0.40, about 40
/// grey levels, in the outdoor camera's noise 8 and JPEG 75), near to as far as the lowest
/// threshold still finds them, face-on and turned, in 3 seeds each.
#[test]
fn the_threshold_from_the_image_keeps_every_low_contrast_far_tag_the_lowest_one_finds() {
    let camera = CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5);
    let dull = RenderSettings {
        black_reflectance: 0.25,
        white_reflectance: 0.40,
        defocus_sigma_px: 0.8,
        ..RenderSettings::outdoor(0)
    };
    let detector = |diff| {
        Detector::new(DetectorSettings {
            min_white_black_diff: diff,
            ..Default::default()
        })
        .unwrap()
    };
    let (mut auto, mut lowest) = (
        detector(WhiteBlackDiff::Auto),
        detector(WhiteBlackDiff::Fixed(5)),
    );
    let mut found_by_lowest = 0;
    for distance in [6.0, 9.0, 12.0, 15.0] {
        for angle_deg in [0.0f64, 45.0] {
            let angle = angle_deg.to_radians();
            let low = found_every_time(&camera, &mut lowest, &dull, distance, angle, 3);
            let ours = found_every_time(&camera, &mut auto, &dull, distance, angle, 3);
            println!(
                "{distance} m {angle_deg}°: fixed 5 {low}, auto {ours} (threshold {})",
                auto.last_white_black_diff()
            );
            assert!(
                ours || !low,
                "{distance} m {angle_deg}°: lost with the threshold from the image"
            );
            found_by_lowest += low as usize;
        }
    }
    assert!(
        found_by_lowest >= 4,
        "the case is too hard to say anything: {found_by_lowest}"
    );
}
