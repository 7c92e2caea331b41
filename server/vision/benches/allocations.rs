//! Heap allocations on the hot path (issue 16): how many allocations, and how many bytes, one
//! call of each per-frame stage makes through Rust's allocator, in steady state (after the same
//! call once, so that reused buffers are in place). The C detector's own `malloc`s are not
//! Rust's and are not counted (`tests/detector_memory.rs` holds that they are all freed).
//!
//! `cargo bench -p digsight-vision --bench allocations` prints the table; under `cargo test` it
//! runs the same calls once each, checking only that the bench works.

use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::sync::atomic::{AtomicUsize, Ordering};

use digsight_vision::render::{RenderSettings, render};
use digsight_vision::{
    Detector, DetectorSettings, RefineSettings, Tracker, refine_corners, refine_corners_from,
};

mod common;
use common::scene_at;

/// The system allocator, counting what goes through it.
struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
static BYTES: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is forwarded unchanged to the system allocator; the counters are atomics.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(new_size, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// (allocations, bytes) per call of `f`, over `calls` calls after one to warm up.
fn per_call(calls: usize, mut f: impl FnMut()) -> (f64, f64) {
    f();
    let (a0, b0) = (
        ALLOCATIONS.load(Ordering::Relaxed),
        BYTES.load(Ordering::Relaxed),
    );
    for _ in 0..calls {
        f();
    }
    let (a1, b1) = (
        ALLOCATIONS.load(Ordering::Relaxed),
        BYTES.load(Ordering::Relaxed),
    );
    (
        (a1 - a0) as f64 / calls as f64,
        (b1 - b0) as f64 / calls as f64,
    )
}

fn main() {
    let testing = std::env::args().any(|a| a == "--test" || a == "--list")
        || !std::env::args().any(|a| a == "--bench");
    let calls = if testing { 1 } else { 50 };
    let mut rows: Vec<(String, (f64, f64))> = Vec::new();
    let pixel = RefineSettings::default();
    // Through a distorted lens the pixels are mapped through anchors and the steps evaluated
    // pixel by pixel (no step tables).
    for (distance, distorted) in [(10.0, false), (5.0, false), (10.0, true)] {
        let (camera, pose, scene) = scene_at(distance);
        let camera = if distorted {
            common::distorted(&camera)
        } else {
            camera
        };
        let distance = if distorted {
            format!("{distance} m (distorted lens)")
        } else {
            format!("{distance} m")
        };
        let image = render(&camera, &pose, &scene, &RenderSettings::outdoor(7))
            .expect("a render")
            .image;
        let last = render(&camera, &pose, &scene, &RenderSettings::outdoor(8))
            .expect("a render")
            .image;
        let mut detector = Detector::new(DetectorSettings::default()).expect("a detector");
        let detection = detector.detect(&image).expect("a detection").remove(0);
        rows.push((
            format!("detect, whole 1280×960 frame, {distance} tag"),
            per_call(calls, || {
                black_box(detector.detect(&image).expect("a detection"));
            }),
        ));
        let mut tracker = Tracker::new(Default::default()).expect("a tracker");
        tracker
            .detect(&mut detector, &image, 0.0)
            .expect("a detection");
        if let digsight_vision::tracking::Search::Regions(regions) =
            tracker.plan(1.0 / 30.0, image.width(), image.height(), &detector)
        {
            rows.push((
                format!("detect, the tracked region of a {distance} tag"),
                per_call(calls, || {
                    black_box(
                        detector
                            .detect_regions(&image, &regions)
                            .expect("a detection"),
                    );
                }),
            ));
        }
        rows.push((
            format!("refine one {distance} tag, from the image"),
            per_call(calls, || {
                black_box(refine_corners(&image, &camera, &detection, &pixel).expect("a fit"));
            }),
        ));
        let last_detection = detector.detect(&last).expect("a detection").remove(0);
        let start = refine_corners(&last, &camera, &last_detection, &pixel)
            .expect("a fit")
            .start;
        rows.push((
            format!("refine one {distance} tag, from the last frame"),
            per_call(calls, || {
                black_box(
                    refine_corners_from(&image, &camera, &detection, &pixel, Some(&start))
                        .expect("a fit"),
                );
            }),
        ));
    }
    println!("Rust heap allocations per call, steady state ({calls} calls after one):");
    println!("| stage | allocations | bytes |");
    println!("| --- | --- | --- |");
    for (name, (count, bytes)) in rows {
        println!("| {name} | {count:.0} | {:.0} KB |", bytes / 1024.0);
    }
}
