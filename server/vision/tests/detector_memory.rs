//! The safe wrapper frees everything the C library allocates: resident memory stays flat over
//! 10,000 detections and over repeated detector construction. One test per binary, so no other
//! test's allocations disturb the reading.

mod common;

use common::*;
use digsight_vision::render::RenderSettings;
use digsight_vision::render::placement::{facing, look_at};
use digsight_vision::render::{PlacedMarker, Scene, render};
use digsight_vision::{CameraModel, Detector, DetectorSettings};
use nalgebra::Point3;

fn resident_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("Linux /proc");
    let pages: u64 = statm.split_whitespace().nth(1).unwrap().parse().unwrap();
    pages * 4096
}

#[test]
fn memory_is_flat_over_ten_thousand_detections() {
    let camera = CameraModel::pinhole(320, 240, 400.0, 400.0, 159.5, 119.5);
    let eye = Point3::new(0.0, 0.0, 1.0);
    let centre = Point3::new(0.0, 3.0, 1.0);
    let scene = Scene {
        markers: vec![PlacedMarker {
            board: tag36h11(1, 0.46),
            pose: facing(centre, eye).unwrap(),
        }],
    };
    let image = render(
        &camera,
        &look_at(eye, centre).unwrap(),
        &scene,
        &RenderSettings::outdoor(1),
    )
    .unwrap()
    .image;
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    for _ in 0..500 {
        assert_eq!(detector.detect(&image).unwrap().len(), 1);
    }
    let before = resident_bytes();
    for _ in 0..10_000 {
        let found = detector.detect(&image).unwrap();
        assert_eq!(found.len(), 1);
    }
    let after_detections = resident_bytes();
    // Whole detectors too: the family tables and the decode hash are freed with each.
    for _ in 0..50 {
        let mut d = Detector::new(DetectorSettings::default()).unwrap();
        assert_eq!(d.detect(&image).unwrap().len(), 1);
    }
    let after_detectors = resident_bytes();
    let mib = |b: u64| b as f64 / (1 << 20) as f64;
    println!(
        "resident: {:.1} MiB before, {:.1} MiB after 10,000 detections, {:.1} MiB after 50 detectors",
        mib(before),
        mib(after_detections),
        mib(after_detectors)
    );
    assert!(
        after_detections.saturating_sub(before) < 1 << 20,
        "detections leak"
    );
    assert!(
        after_detectors.saturating_sub(before) < 4 << 20,
        "detectors leak"
    );
}
