//! The edge-model refinement (`refine_corners`) against AprilTag 3's own corners, on the same
//! outdoor renders: the bias that repeated frames cannot average out must go, and the noise must
//! not grow.

mod common;

use common::*;
use digsight_vision::render::{RenderSettings, render};
use digsight_vision::{
    Detector, DetectorSettings, Distortion, FitMemory, RefineError, RefineSettings, TagFamily,
    refine_corners, refine_corners_from, refine_detections_from,
};

#[test]
fn refinement_removes_the_detectors_corner_bias() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    println!("0.46 m tag36h11, 1280x960 f=1731, outdoor renders (16 seeds), pixels");
    println!("distance  yaw | AprilTag spread  bias | refined spread  bias");
    for distance in [2.0, 5.0, 10.0, 15.0] {
        for yaw_deg in [0.0f64, 30.0, 50.0] {
            let scene = board_ahead(tag36h11(0, 0.46), distance, yaw_deg.to_radians());
            let renders: Vec<_> = (0..16)
                .map(|seed| render_ahead(&scene, &RenderSettings::outdoor(seed)))
                .collect();
            let raw = corner_stats(renders.iter().cloned(), &mut detector, 0);
            let fine = refined_corner_stats(renders.into_iter(), &mut detector, 0);
            println!(
                "{distance:6.1} m {yaw_deg:3.0}° | {:14.3} {:5.3} | {:13.3} {:5.3}",
                raw.spread, raw.bias, fine.spread, fine.bias
            );
            assert_eq!(fine.found, 16);
            assert!(fine.spread < raw.spread * 1.05, "refinement adds noise");
            // At 15 m and 50° (4.3 px cells across two edges, blur σ 2 px) the edge model's own
            // bias is 0.17 px, inside its standing σ of 0.11–0.15 px; a fit built once on the
            // detector's corners read 0.13 there only because their error partly cancelled it
            // (the fits built again on their own corners settle at 0.164, 0.167, 0.168).
            let limit = if yaw_deg <= 30.0 { 0.06 } else { 0.18 };
            assert!(
                fine.bias < limit,
                "refined bias {} px at {distance} m {yaw_deg}°",
                fine.bias
            );
            assert!(fine.bias < raw.bias, "refinement should reduce the bias");
        }
    }
}

#[test]
fn thinning_a_large_tags_edges_keeps_the_fit_of_every_pixel() {
    // 2–5 m: 2 800–8 600 pixels an edge, thinned 4–13 times, then polished on all of them.
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let camera = paper_camera();
    let thinning = on_the_detectors_corners();
    let every = RefineSettings {
        thin_large_edges: false,
        ..thinning.clone()
    };
    let (mut worst, mut worst_sd) = (0.0f64, 0.0f64);
    for distance in [2.0, 3.5, 5.0] {
        for yaw_deg in [0.0f64, 40.0] {
            let scene = board_ahead(tag36h11(0, 0.46), distance, yaw_deg.to_radians());
            for seed in 0..3 {
                let r = render_ahead(&scene, &RenderSettings::outdoor(seed));
                let d = &detector.detect(&r.image).unwrap()[0];
                let thinned = refine_corners(&r.image, &camera, d, &thinning).unwrap();
                let whole = refine_corners(&r.image, &camera, d, &every).unwrap();
                let (corner, sd) = disagreement(&thinned, &whole);
                worst = worst.max(corner);
                worst_sd = worst_sd.max(sd);
            }
        }
    }
    println!(
        "thinned and polished against every pixel iterated: corners within {worst:.1e} px, \
         their σ within {:.2} %",
        100.0 * worst_sd
    );
    // Measured 2.8e-4 px on these renders.
    assert!(worst < 5e-4, "{worst} px");
    assert!(worst_sd < 0.01, "σ differs by {:.2} %", 100.0 * worst_sd);
}

#[test]
fn fits_started_from_the_last_frame_reach_the_same_corners_for_less() {
    // A sequence of five frames, fresh noise in each, the tag still or sliding 5 mm a frame
    // (0.9 px at 10 m, 2.5 px at 3.5 m), each frame's fits started from the last frame's: against
    // every pixel iterated from the image alone. 3.5 and 10 m are thinned, 16 m is not.
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let camera = paper_camera();
    let every = every_pixel_from_the_image();
    let afresh = RefineSettings {
        warm_start: false,
        ..on_the_detectors_corners()
    };
    let warm = on_the_detectors_corners();
    let (mut worst, mut worst_sd) = (0.0f64, 0.0f64);
    println!("distance  yaw  slide | evaluations from the last frame / afresh");
    for distance in [3.5, 10.0, 16.0] {
        for yaw_deg in [0.0f64, 40.0] {
            for slide_mm in [0.0, 5.0] {
                let mut start = None;
                let (mut warm_cost, mut afresh_cost) = (0usize, 0usize);
                for frame in 0..5u64 {
                    let mut scene = board_ahead(tag36h11(0, 0.46), distance, yaw_deg.to_radians());
                    scene.markers[0].pose.translation.vector.x += 1e-3 * slide_mm * frame as f64;
                    let r = render_ahead(&scene, &RenderSettings::outdoor(frame));
                    let d = &detector.detect(&r.image).unwrap()[0];
                    let from_last =
                        refine_corners_from(&r.image, &camera, d, &warm, start.as_ref()).unwrap();
                    let whole = refine_corners(&r.image, &camera, d, &every).unwrap();
                    if frame > 0 {
                        warm_cost += evaluations(&from_last);
                        afresh_cost +=
                            evaluations(&refine_corners(&r.image, &camera, d, &afresh).unwrap());
                    }
                    let (corner, sd) = disagreement(&from_last, &whole);
                    worst = worst.max(corner);
                    worst_sd = worst_sd.max(sd);
                    start = Some(from_last.start);
                }
                let ratio = warm_cost as f64 / afresh_cost as f64;
                println!("{distance:6.1} m {yaw_deg:3.0}° {slide_mm:3.0} mm | {ratio:.2}");
                // Counted, not timed: the same renders give the same counts on any machine.
                // Measured 0.71–0.93 still and 0.83–0.95 sliding.
                let limit = if slide_mm == 0.0 { 0.96 } else { 1.0 };
                assert!(
                    ratio < limit,
                    "{distance} m {yaw_deg}° sliding {slide_mm} mm: {ratio:.2} of the cost"
                );
            }
        }
    }
    println!(
        "from the last frame against every pixel iterated: corners within {worst:.1e} px, their σ \
         within {:.2} %",
        100.0 * worst_sd
    );
    // Measured 2.8e-4 px on these renders.
    assert!(worst < 5e-4, "{worst} px");
    // The standing error's misfit bins the residuals by 0.25 px across the edge, so corners a
    // few 1e-4 px apart put a few pixels in other bins and move it by a few percent (2.9 %
    // measured): both are the same fit, to within what the misfit can tell.
    assert!(worst_sd < 0.05, "σ differs by {:.2} %", 100.0 * worst_sd);

    // A camera's tags in sequence: the memory holds each tag's fits of the last frame, and
    // forgets a tag that frame did not see (it starts from its image when it is back).
    let scene = board_ahead(tag36h11(0, 0.46), 10.0, 0.0);
    let mut memory = FitMemory::default();
    for frame in 0..2 {
        let r = render_ahead(&scene, &RenderSettings::outdoor(frame));
        let mut found = detector.detect(&r.image).unwrap();
        let failed = refine_detections_from(&r.image, &camera, &mut found, &warm, &mut memory);
        assert!(failed.is_empty() && found[0].corner_covariance.is_some());
        assert_eq!(memory.len(), 1);
    }
    let r = render_ahead(&scene, &RenderSettings::outdoor(2));
    let failed = refine_detections_from(&r.image, &camera, &mut Vec::new(), &warm, &mut memory);
    assert!(failed.is_empty() && memory.is_empty());
}

#[test]
fn refinement_follows_lens_distortion() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let camera = paper_camera().with_distortion(Distortion {
        k1: -0.20,
        k2: 0.05,
        ..Default::default()
    });
    // Off-axis, where the distortion bends the tag's edges most.
    let mut worst: f64 = 0.0;
    for seed in 0..6 {
        let mut scene = board_ahead(tag36h11(4, 0.46), 4.0, 0.4);
        scene.markers[0].pose.translation.vector.x += 1.3;
        scene.markers[0].pose.translation.vector.z -= 0.8;
        let r = render(
            &camera,
            &camera_pose(),
            &scene,
            &RenderSettings::clean().with_seed(seed),
        )
        .unwrap();
        let d = detector.detect(&r.image).unwrap();
        let refined = refine_corners(&r.image, &camera, &d[0], &RefineSettings::default()).unwrap();
        let truth = r.truth_for(TagFamily::Tag36h11, 4).unwrap();
        for (c, t) in refined.corners.iter().zip(&truth.corners) {
            worst = worst.max((c - t).norm());
        }
    }
    println!("distorted camera, off-axis tag: worst refined corner {worst:.4} px");
    assert!(worst < 0.05, "{worst} px");
}

#[test]
fn a_gamma_encoded_camera_is_linearised_before_fitting() {
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let gamma = 2.2;
    let settings = RenderSettings {
        gamma,
        defocus_sigma_px: 2.0,
        ..RenderSettings::clean()
    };
    let scene = board_ahead(tag36h11(0, 0.46), 6.0, 0.3);
    let bias = |refine: &RefineSettings, detector: &mut Detector| {
        let camera = paper_camera();
        let renders = (0..4).map(|seed| render_ahead(&scene, &settings.clone().with_seed(seed)));
        corner_stats_with(renders, 0, |r| {
            let d = detector.detect(&r.image).unwrap();
            Some(
                refine_corners(&r.image, &camera, &d[0], refine)
                    .unwrap()
                    .corners,
            )
        })
        .bias
    };
    let linearised = bias(
        &RefineSettings {
            gamma,
            ..Default::default()
        },
        &mut detector,
    );
    let naive = bias(&RefineSettings::default(), &mut detector);
    println!(
        "gamma 2.2, 2 px blur: corner bias {naive:.3} px fitted as linear, {linearised:.3} px linearised"
    );
    assert!(linearised < 0.05 && naive > 10.0 * linearised);
}

#[test]
fn families_without_a_quiet_zone_are_left_as_detected() {
    let mut detector = Detector::new(DetectorSettings {
        families: vec![TagFamily::TagStandard41h12],
        ..Default::default()
    })
    .unwrap();
    let board = digsight_vision::MarkerBoard::single(TagFamily::TagStandard41h12, 2, 0.3);
    let r = render_ahead(&board_ahead(board, 4.0, 0.0), &RenderSettings::clean());
    let d = detector.detect(&r.image).unwrap();
    assert_eq!(
        refine_corners(&r.image, &paper_camera(), &d[0], &RefineSettings::default()),
        Err(RefineError::ReversedBorder(TagFamily::TagStandard41h12))
    );
}

#[test]
fn refine_detections_drops_tags_cut_by_the_border_and_keeps_unmodelled_families() {
    let mut detector = Detector::new(DetectorSettings {
        families: vec![TagFamily::Tag36h11, TagFamily::TagStandard41h12],
        ..Default::default()
    })
    .unwrap();
    let camera = paper_camera();
    let place = |board, x: f64| {
        let mut s = board_ahead(board, 4.0, 0.0);
        s.markers[0].pose.translation.vector.x += x;
        s.markers.remove(0)
    };
    // A whole tag36h11 tag; a tag36h11 tag whose black square ends 3 px before the image's right
    // edge, so AprilTag decodes it but its quiet zone runs off the image; a tagStandard41h12 tag.
    let scene = digsight_vision::render::Scene {
        markers: vec![
            place(tag36h11(1, 0.3), -0.4),
            place(
                tag36h11(2, 0.3),
                639.5 * 4.0 / 1731.0 - 3.0 * 4.0 / 1731.0 - 0.15,
            ),
            place(
                digsight_vision::MarkerBoard::single(TagFamily::TagStandard41h12, 5, 0.3),
                0.4,
            ),
        ],
    };
    let r = render_ahead(&scene, &RenderSettings::clean());
    let mut found = detector.detect(&r.image).unwrap();
    let ids: Vec<u32> = found.iter().map(|d| d.id).collect();
    assert!(
        ids.contains(&1) && ids.contains(&2) && ids.contains(&5),
        "{ids:?}"
    );
    let not_refined = digsight_vision::refine_detections(
        &r.image,
        &camera,
        &mut found,
        &RefineSettings::default(),
    );
    let kept: Vec<(u32, bool)> = found
        .iter()
        .map(|d| (d.id, d.corner_covariance.is_some()))
        .collect();
    assert!(
        kept.contains(&(1, true)),
        "refined with its covariance: {kept:?}"
    );
    assert!(
        kept.contains(&(5, false)),
        "kept as detected, no covariance: {kept:?}"
    );
    assert!(
        !kept.iter().any(|(id, _)| *id == 2),
        "the cut tag is dropped: {kept:?}"
    );
    assert!(not_refined.iter().any(|n| n.id == 5 && !n.dropped));
    assert!(not_refined.iter().any(|n| n.id == 2 && n.dropped));
}

#[test]
fn a_still_tag_on_noisy_frames_is_seldom_fitted_twice() {
    // Built on the last frame's refined corners (`RefineSettings::anchor_on_refined`), a still
    // tag's fit moves from them by its noise and that of the last frame's fit: no reason to fit
    // again. Outdoor renders (σ about 0.07 px a corner), the tag still, fresh noise each frame:
    // the cost against fits built once on the detector's corners, both from the last frame.
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let camera = paper_camera();
    let once = on_the_detectors_corners();
    let anchored = RefineSettings::default();
    let (mut anchored_cost, mut once_cost) = (0usize, 0usize);
    for (distance, yaw_deg) in [(5.0, 0.0f64), (10.0, 30.0), (15.0, 0.0)] {
        let scene = board_ahead(tag36h11(0, 0.46), distance, yaw_deg.to_radians());
        let (mut start_anchored, mut start_once) = (None, None);
        for frame in 0..8u64 {
            let r = render_ahead(&scene, &RenderSettings::outdoor(100 + frame));
            let d = &detector.detect(&r.image).unwrap()[0];
            let a = refine_corners_from(&r.image, &camera, d, &anchored, start_anchored.as_ref())
                .unwrap();
            let o = refine_corners_from(&r.image, &camera, d, &once, start_once.as_ref()).unwrap();
            if frame > 0 {
                anchored_cost += evaluations(&a);
                once_cost += evaluations(&o);
            }
            start_anchored = Some(a.start);
            start_once = Some(o.start);
        }
    }
    let ratio = anchored_cost as f64 / once_cost as f64;
    println!("still tag, outdoor renders: {ratio:.2} of the evaluations of fits built once");
    // Counted, not timed. Measured 1.00; 1.31 when the test ignored the last fit's own noise.
    assert!(ratio < 1.15, "{ratio:.2}");
}
