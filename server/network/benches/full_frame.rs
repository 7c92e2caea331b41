//! One full frame of the prototype network (layout B, stick marker at 10 m): two 1280×960
//! outdoor frames → AprilTag detection → edge refinement → initialisation → bundle adjustment →
//! covariance, the two cameras detected in parallel on the machine's two cores. And the solve
//! alone. Renders are made once, outside the measurement.

use criterion::{Criterion, criterion_group, criterion_main};
use digsight_network::{Frame, Network, NodeId, SolveSettings, solve};
use digsight_vision::render::placement::{facing, look_at};
use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
use digsight_vision::{
    CameraModel, Detection, Detector, DetectorSettings, MarkerBoard, RefineSettings, TagFamily,
    WhiteBlackDiff, refine_detections,
};
use image::GrayImage;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use std::hint::black_box;

struct Prototype {
    net: Network,
    cameras: [NodeId; 2],
    images: [GrayImage; 2],
}

fn prototype() -> Prototype {
    let model = CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5);
    let cab_position = Point3::new(0.0, 0.0, 2.5);
    let stick_eye = Point3::new(0.3, 0.0, 2.5);
    let bench_centre = Point3::new(-1.5, 4.75, 1.0);
    let stick_centre = Point3::new(0.5, 10.0, 1.0);
    let cab = Isometry3::from_parts(
        Translation3::from(cab_position.coords),
        UnitQuaternion::identity(),
    );
    let views = [
        look_at(cab_position, bench_centre).unwrap(),
        look_at(stick_eye, stick_centre).unwrap(),
    ];
    let benchmark = PlacedMarker {
        board: MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.10, 0),
        pose: facing(bench_centre, cab_position).unwrap(),
    };
    let stick = PlacedMarker {
        board: MarkerBoard::single(TagFamily::Tag36h11, 10, 0.46),
        pose: facing(stick_centre, stick_eye).unwrap(),
    };
    let scene = Scene {
        markers: vec![benchmark.clone(), stick.clone()],
    };
    let images = [0, 1].map(|i| {
        render(
            &model,
            &views[i],
            &scene,
            &RenderSettings::outdoor(i as u64),
        )
        .unwrap()
        .image
    });
    let mut net = Network::new();
    let cab_node = net.add_body("cab").unwrap();
    let dipper = net.add_body("dipper").unwrap();
    let cameras = [0, 1].map(|i| {
        let c = net.add_camera(["bench", "stick"][i], model).unwrap();
        net.add_constraint(cab_node, c, cab.inverse() * views[i], None)
            .unwrap();
        c
    });
    let bm = net.add_marker("benchmark", benchmark.board).unwrap();
    net.add_constraint(net.world(), bm, benchmark.pose, None)
        .unwrap();
    let sm = net.add_marker("stick-marker", stick.board).unwrap();
    net.add_constraint(dipper, sm, Isometry3::identity(), None)
        .unwrap();
    Prototype {
        net,
        cameras,
        images,
    }
}

fn detect(detector: &mut Detector, image: &GrayImage, camera: &CameraModel) -> Vec<Detection> {
    let mut found = detector.detect(image).unwrap();
    refine_detections(image, camera, &mut found, &RefineSettings::default());
    found
}

fn full_frame(c: &mut Criterion) {
    let p = prototype();
    let model = *p.net.camera(p.cameras[0]).unwrap();
    let settings = SolveSettings::default();
    for (name, diff) in [
        ("min_white_black_diff 5", WhiteBlackDiff::Fixed(5)),
        ("min_white_black_diff 40", WhiteBlackDiff::Fixed(40)),
        ("min_white_black_diff auto", WhiteBlackDiff::Auto),
    ] {
        let mut detectors = [0, 1].map(|_| {
            Detector::new(DetectorSettings {
                min_white_black_diff: diff,
                ..Default::default()
            })
            .unwrap()
        });
        c.bench_function(
            &format!("full frame, 2 cameras in parallel ({name})"),
            |b| {
                b.iter(|| {
                    let seen: Vec<Vec<Detection>> = std::thread::scope(|s| {
                        let handles: Vec<_> = detectors
                            .iter_mut()
                            .zip(&p.images)
                            .map(|(d, image)| s.spawn(move || detect(d, image, &model)))
                            .collect();
                        handles.into_iter().map(|h| h.join().unwrap()).collect()
                    });
                    let mut frame = Frame::new();
                    for (camera, found) in p.cameras.iter().zip(&seen) {
                        frame.add_detections(&p.net, *camera, found).unwrap();
                    }
                    black_box(solve(&p.net, &frame, &settings).unwrap())
                })
            },
        );
    }
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let mut frame = Frame::new();
    for (camera, image) in p.cameras.iter().zip(&p.images) {
        let found = detect(&mut detector, image, &model);
        frame.add_detections(&p.net, *camera, &found).unwrap();
    }
    c.bench_function("solve alone (refined corners, layout B at 10 m)", |b| {
        b.iter(|| solve(&p.net, black_box(&frame), &settings).unwrap())
    });
}

criterion_group!(benches, full_frame);
criterion_main!(benches);
