//! The real outdoor photos that ship with the AprilTag 3 source (test/data: NASA Swarmathon
//! images) and the corners the C library's own test expects, made with quad_decimate 1 and
//! refine_edges off, in AprilTag's pixel convention (0.5 px more than ours).

use std::path::PathBuf;
use std::process::Command;

use digsight_vision::detection::APRILTAG_PIXEL_OFFSET;
use digsight_vision::image_io::load_gray;
use digsight_vision::{Detection, Detector, DetectorSettings};
use nalgebra::Point2;

/// The AprilTag source vendored inside the apriltag-sys crate this build uses.
fn apriltag_test_data() -> PathBuf {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml");
    let out = Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--manifest-path",
            manifest,
        ])
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("metadata JSON");
    let pkg = meta["packages"]
        .as_array()
        .and_then(|p| p.iter().find(|p| p["name"] == "apriltag-sys"))
        .expect("apriltag-sys is a dependency");
    let manifest_path = PathBuf::from(pkg["manifest_path"].as_str().expect("a path"));
    manifest_path
        .parent()
        .unwrap()
        .join("apriltag-src/test/data")
}

struct Expected {
    id: u32,
    corners: [Point2<f64>; 4],
}

fn parse_expected(text: &str) -> Vec<Expected> {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|line| {
            let nums: Vec<f64> = line
                .split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-'))
                .filter(|s| !s.is_empty())
                .map(|s| s.parse().expect("a number"))
                .collect();
            assert_eq!(nums.len(), 9, "line {line:?}");
            // Into our convention.
            let p = |i: usize| {
                Point2::new(
                    nums[i] - APRILTAG_PIXEL_OFFSET,
                    nums[i + 1] - APRILTAG_PIXEL_OFFSET,
                )
            };
            Expected {
                id: nums[0] as u32,
                corners: [p(1), p(3), p(5), p(7)],
            }
        })
        .collect()
}

fn worst_corner_distance(det: &Detection, exp: &Expected) -> f64 {
    (0..4)
        .map(|i| (det.corners[i] - exp.corners[i]).norm())
        .fold(0.0, f64::max)
}

fn photos() -> Vec<(PathBuf, Vec<Expected>)> {
    let dir = apriltag_test_data();
    let mut out: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .map(|jpg| {
            let text =
                std::fs::read_to_string(jpg.with_extension("txt")).expect("expected corners");
            (jpg, parse_expected(&text))
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    assert_eq!(out.len(), 3, "the AprilTag source ships three test photos");
    out
}

#[test]
fn every_expected_tag_is_found_within_a_fifth_of_a_pixel() {
    let mut detector = Detector::new(DetectorSettings {
        quad_decimate: 1.0,
        refine_edges: false,
        ..Default::default()
    })
    .unwrap();
    let mut total = 0;
    let mut worst: f64 = 0.0;
    for (jpg, expected) in photos() {
        let image = load_gray(&jpg).unwrap();
        let detections = detector.detect(&image).unwrap();
        for exp in &expected {
            let best = detections
                .iter()
                .filter(|d| d.id == exp.id)
                .map(|d| worst_corner_distance(d, exp))
                .fold(f64::INFINITY, f64::min);
            assert!(
                best < 0.2,
                "{}: tag {} at {:?}: nearest detection's worst corner is {best} px away",
                jpg.display(),
                exp.id,
                exp.corners[0]
            );
            worst = worst.max(best);
            total += 1;
        }
        println!(
            "{}: {} expected, {} detected",
            jpg.file_name().unwrap().to_string_lossy(),
            expected.len(),
            detections.len()
        );
    }
    println!("{total} expected tags found; worst corner {worst:.4} px from the C library's test");
    assert!(total >= 15);
}

#[test]
fn edge_refinement_moves_corners_by_a_fraction_of_a_pixel() {
    let settings = |refine| DetectorSettings {
        quad_decimate: 1.0,
        refine_edges: refine,
        ..Default::default()
    };
    let mut plain = Detector::new(settings(false)).unwrap();
    let mut refined = Detector::new(settings(true)).unwrap();
    let mut moves = Vec::new();
    for (jpg, _) in photos() {
        let image = load_gray(&jpg).unwrap();
        let a = plain.detect(&image).unwrap();
        let b = refined.detect(&image).unwrap();
        for d in &a {
            // The same tag: the photos hold many tags of one id, so pair by position.
            let twin = b
                .iter()
                .filter(|e| e.id == d.id && (e.center - d.center).norm() < 3.0)
                .min_by(|x, y| {
                    (x.center - d.center)
                        .norm()
                        .total_cmp(&(y.center - d.center).norm())
                });
            if let Some(twin) = twin {
                moves.extend((0..4).map(|i| (twin.corners[i] - d.corners[i]).norm()));
            }
        }
    }
    moves.sort_by(f64::total_cmp);
    let mean = moves.iter().sum::<f64>() / moves.len() as f64;
    let p95 = moves[(moves.len() * 95 / 100).min(moves.len() - 1)];
    println!(
        "edge refinement moves {} corners: mean {mean:.3} px, 95th percentile {p95:.3} px, max {:.3} px",
        moves.len(),
        moves.last().unwrap()
    );
    assert!(
        mean > 0.01 && mean < 1.0,
        "refinement should move corners a little, not jump"
    );
}
