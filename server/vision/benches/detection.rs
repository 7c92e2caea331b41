//! Detection of one 1280×960 frame of the paper's camera with a 0.46 m tag36h11 tag at 10 m, on one
//! core (nthreads = 1), for a clean render and an outdoor one (defocus, noise, JPEG, clutter: the
//! `RenderSettings::outdoor` preset), with and without decimation. Also the renderer itself.

use criterion::{Criterion, criterion_group, criterion_main};
use digsight_vision::render::analytic::{self, AnalyticSettings, Psf};
use digsight_vision::render::fixed_camera::FixedCamera;
use digsight_vision::render::placement::facing;
use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
use digsight_vision::{
    CameraModel, Detector, DetectorSettings, MarkerBoard, RefineSettings, TagFamily,
    WhiteBlackDiff, refine_corners, refine_corners_from,
};
use nalgebra::{Isometry3, Point3};
use std::hint::black_box;

mod common;
use common::scene_at;

fn scene() -> (CameraModel, Isometry3<f64>, Scene) {
    scene_at(10.0)
}

fn detection(c: &mut Criterion) {
    let (camera, pose, scene) = scene();
    let frames = [
        ("clean", RenderSettings::clean()),
        ("outdoor", RenderSettings::outdoor(7)),
    ];
    let mut group = c.benchmark_group("detect_1280x960");
    for (name, settings) in &frames {
        let image = render(&camera, &pose, &scene, settings).unwrap().image;
        // min_white_black_diff 40 keeps the outdoor frame's flat-area noise (σ 8 grey levels,
        // a 12×12 neighbourhood's range ≈ 5σ) out of the segmentation.
        for (decimate, diff) in [
            (1.0, WhiteBlackDiff::Fixed(5)),
            (2.0, WhiteBlackDiff::Fixed(5)),
            (2.0, WhiteBlackDiff::Fixed(40)),
            (2.0, WhiteBlackDiff::Auto),
        ] {
            let mut detector = Detector::new(DetectorSettings {
                quad_decimate: decimate,
                min_white_black_diff: diff,
                nthreads: 1,
                ..Default::default()
            })
            .unwrap();
            assert_eq!(detector.detect(&image).unwrap().len(), 1, "{name}");
            let id = format!("{name}/decimate{decimate}/min_white_black_diff {diff:?}");
            group.bench_function(id, |b| {
                b.iter(|| detector.detect(black_box(&image)).unwrap())
            });
        }
    }
    group.finish();

    let image = render(&camera, &pose, &scene, &RenderSettings::outdoor(7))
        .unwrap()
        .image;
    // A tracked frame (`tracking`): the same outdoor frame searched only in the region a
    // tracker would give the 10 m tag (its box and one tag size around it).
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let found = detector.detect(&image).unwrap();
    let mut tracker = digsight_vision::Tracker::new(Default::default()).unwrap();
    tracker.detect(&mut detector, &image, 0.0).unwrap();
    let digsight_vision::tracking::Search::Regions(regions) =
        tracker.plan(1.0 / 30.0, image.width(), image.height(), &detector)
    else {
        panic!("a 10 m tag is tracked in a region")
    };
    assert_eq!(
        detector.detect_regions(&image, &regions).unwrap().len(),
        found.len()
    );
    c.bench_function("detect_1280x960/outdoor/tracked region/auto", |b| {
        b.iter(|| {
            detector
                .detect_regions(black_box(&image), &regions)
                .unwrap()
        })
    });

    // What "auto" adds to every detection: the flat tiles' range of a 1280×960 frame.
    c.bench_function("flat_tile_range/outdoor 1280x960 decimate 2", |b| {
        b.iter(|| digsight_vision::noise::flat_tile_range(black_box(&image), 2.0))
    });

    let image = render(&camera, &pose, &scene, &RenderSettings::outdoor(7))
        .unwrap()
        .image;
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let detection = detector.detect(&image).unwrap().remove(0);
    // The profile fit (bilinear samples along profiles normal to each edge, `pixel_model =
    // false`) and the default pixel-direct fit on the same frame, and both on clean analytic
    // renders of the same tag, sharp (σ 0.4 px) and blurred (σ 2 px): the pixel model's cost
    // depends on how many pixels each step's blur reaches.
    let refine = RefineSettings {
        pixel_model: false,
        ..RefineSettings::default()
    };
    c.bench_function("refine_corners/outdoor 10 m tag/profiles", |b| {
        b.iter(|| refine_corners(black_box(&image), &camera, &detection, &refine).unwrap())
    });
    let pixel = RefineSettings::default();
    c.bench_function("refine_corners/outdoor 10 m tag/pixel model", |b| {
        b.iter(|| refine_corners(black_box(&image), &camera, &detection, &pixel).unwrap())
    });
    // Through a distorted lens no two pixels of an edge share a footprint exactly, so the
    // steps are evaluated pixel by pixel instead of read from a table (`step_table`).
    let lens = common::distorted(&camera);
    let image_lens = render(&lens, &pose, &scene, &RenderSettings::outdoor(7))
        .unwrap()
        .image;
    let detection_lens = detector.detect(&image_lens).unwrap().remove(0);
    c.bench_function(
        "refine_corners/outdoor 10 m tag, distorted lens/pixel model",
        |b| {
            b.iter(|| {
                refine_corners(black_box(&image_lens), &lens, &detection_lens, &pixel).unwrap()
            })
        },
    );
    // Large tags' edges are thinned, then polished on every pixel (`thin_large_edges`): at 10 m
    // (1 300 pixels an edge) and 5 m (2 800), against iterating on every pixel.
    let every = RefineSettings {
        thin_large_edges: false,
        ..RefineSettings::default()
    };
    for distance in [10.0, 5.0] {
        let (camera, pose, scene) = scene_at(distance);
        let image = render(&camera, &pose, &scene, &RenderSettings::outdoor(7))
            .unwrap()
            .image;
        let detection = detector.detect(&image).unwrap().remove(0);
        for (name, settings) in [("thinned", &pixel), ("every pixel", &every)] {
            c.bench_function(
                &format!("refine_corners/outdoor {distance} m tag/pixel model, {name}"),
                |b| {
                    b.iter(|| {
                        refine_corners(black_box(&image), &camera, &detection, settings).unwrap()
                    })
                },
            );
        }
        // The same frame, its fits started from the last frame's (a still tag, fresh noise):
        // what a tracked sequence does (`RefineSettings::warm_start`).
        let last = render(&camera, &pose, &scene, &RenderSettings::outdoor(8))
            .unwrap()
            .image;
        let last_detection = detector.detect(&last).unwrap().remove(0);
        let start = refine_corners(&last, &camera, &last_detection, &pixel)
            .unwrap()
            .start;
        c.bench_function(
            &format!("refine_corners/outdoor {distance} m tag/pixel model, from the last frame"),
            |b| {
                b.iter(|| {
                    refine_corners_from(
                        black_box(&image),
                        &camera,
                        &detection,
                        &pixel,
                        Some(&start),
                    )
                    .unwrap()
                })
            },
        );
    }
    for sigma in [0.4, 2.0] {
        let settings = AnalyticSettings {
            psf: Psf::Gaussian { sigma_px: sigma },
            ..AnalyticSettings::default()
        };
        let image = analytic::render(&camera, &pose, &scene, &settings)
            .unwrap()
            .image;
        let detection = detector.detect(&image).unwrap().remove(0);
        for (name, refine) in [("profiles", &refine), ("pixel model", &pixel)] {
            c.bench_function(
                &format!("refine_corners/analytic 10 m tag σ {sigma}/{name}"),
                |b| {
                    b.iter(|| {
                        refine_corners(black_box(&image), &camera, &detection, refine).unwrap()
                    })
                },
            );
        }
    }

    let mut group = c.benchmark_group("render_1280x960");
    group.sample_size(10);
    for (name, settings) in &frames {
        group.bench_function(*name, |b| {
            b.iter(|| render(&camera, &pose, &scene, black_box(settings)).unwrap())
        });
    }
    // The simulator's cameras (`render::fixed_camera`): the 10 m tag stands still and is
    // rendered once; each frame draws a second tag, at 7 m, where it has moved to, and the
    // sensor's noise and the JPEG round trip afresh.
    let view = FixedCamera::new(&camera, &pose, &scene, &RenderSettings::outdoor(7)).unwrap();
    let moving = Scene {
        markers: vec![PlacedMarker {
            board: MarkerBoard::single(TagFamily::Tag36h11, 11, 0.46),
            pose: facing(Point3::new(-0.8, 7.0, 1.5), Point3::new(0.0, 0.0, 2.5)).unwrap(),
        }],
    };
    group.bench_function("outdoor/fixed camera, one moving tag", |b| {
        b.iter(|| view.image(black_box(&moving), 3).unwrap())
    });
    group.finish();
}

criterion_group!(benches, detection);
criterion_main!(benches);
