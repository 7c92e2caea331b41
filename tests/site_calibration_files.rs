//! A site whose cameras take their intrinsics and poses from calibration files (an intrinsics
//! JSON, a cluster JSON), read by the real binary: `digsight predict` splits the uncertainty into
//! its image and calibration parts, and every bad reference is named with its file and field.

mod common;

use common::*;

use std::path::Path;

use digsight_vision::render::placement::look_at;
use nalgebra::{Isometry3, Point3};

/// The prototype's cameras in the cab frame (config/prototype-b.toml).
fn t_cab_bench() -> Isometry3<f64> {
    look_at(Point3::origin(), Point3::new(-1.5, 4.75, -1.5)).unwrap()
}

fn t_cab_stick() -> Isometry3<f64> {
    look_at(Point3::new(0.3, 0.0, 0.0), Point3::new(0.5, 8.5, -1.35)).unwrap()
}

const CREATED: &str = "2026-12-13T12:00:00Z";

fn intrinsics_json() -> String {
    format!(
        r#"{{"kind": "intrinsics", "format_version": 1, "camera": "bench", "width": 1280, "height": 960,
  "intrinsics": {{"fx": 1731.0, "fy": 1731.0, "cx": 639.5, "cy": 479.5, "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "k3": 0.0}},
  "covariance": {}, "sigma_px": 0.1, "rms_px": 0.12, "views_used": 0, "views": [], "board": null,
  "created": "{CREATED}", "digsight_version": "test"}}"#,
        diagonal_json(&[0.8, 0.8, 0.6, 0.6, 1e-3, 3e-3, 0.0, 0.0, 0.0])
    )
}

fn cluster_json(camera: &str) -> String {
    let t_bench_stick = t_cab_bench().inverse() * t_cab_stick();
    format!(
        r#"{{"kind": "cluster", "format_version": 1, "reference": "bench",
  "cameras": [
    {{"name": "bench", "pose_in_reference": {}, "covariance": {}}},
    {{"name": "{camera}", "pose_in_reference": {}, "covariance": {}}}
  ],
  "rms_px": 0.15, "observations": 64, "markers": ["m1", "m2", "m3", "m4"],
  "created": "{CREATED}", "digsight_version": "test"}}"#,
        pose_json(&Isometry3::identity()),
        diagonal_json(&[0.0; 6]),
        pose_json(&t_bench_stick),
        diagonal_json(&[1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3]),
    )
}

/// config/prototype-b.toml with the cameras' intrinsics and the stick camera's pose taken from
/// files in `dir`.
fn write_site(dir: &Path, estimator_extra: &str) -> std::path::PathBuf {
    let prototype = std::fs::read_to_string(prototype_b_config()).unwrap();
    let cameras_start = prototype.find("[[cameras]]").unwrap();
    let markers_start = prototype.find("[[markers]]").unwrap();
    let cameras = r#"[[cameras]]
name = "bench"
body = "cab"
intrinsics_file = "bench.json"
pose = { translation = [0.0, 0.0, 0.0], look_at = [-1.5, 4.75, -1.5] }

[[cameras]]
name = "stick"
body = "cab"
width = 1280
height = 960
fx = 1731.0
fy = 1731.0
cx = 639.5
cy = 479.5
intrinsics_sigma = { fx = 0.8, fy = 0.8, cx = 0.6, cy = 0.6 }
pose_from = "cluster.json"

"#;
    let site = format!(
        "{}{cameras}{}",
        &prototype[..cameras_start],
        &prototype[markers_start..]
    )
    .replace("[estimator]\n", &format!("[estimator]\n{estimator_extra}"));
    let path = dir.join("site.toml");
    std::fs::write(&path, site).unwrap();
    path
}

/// σz (mm) of the dipper in the sources table: (total, image, calibration).
fn dipper_sources(out: &str) -> Option<(f64, f64, f64)> {
    let table = out.split("Where the uncertainty comes from").nth(1)?;
    let line = table
        .lines()
        .find(|l| l.trim_start().starts_with("body dipper"))?;
    let v: Vec<f64> = line
        .split_whitespace()
        .skip(2)
        .take(3)
        .map(|x| x.parse().unwrap())
        .collect();
    Some((v[0], v[1], v[2]))
}

#[test]
fn predict_splits_the_uncertainty_into_image_and_calibration() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("bench.json"), intrinsics_json()).unwrap();
    std::fs::write(dir.path().join("cluster.json"), cluster_json("stick")).unwrap();
    let site = write_site(dir.path(), "");
    let with_files = digsight(&["predict", "--config", site.to_str().unwrap()]);
    let out = stdout(&with_files);
    assert!(with_files.status.success(), "{}", stderr(&with_files));
    let (total, image, calibration) = dipper_sources(&out).expect(&out);

    let prototype = digsight(&[
        "predict",
        "--config",
        prototype_b_config().to_str().unwrap(),
    ]);
    let (_, image_b, calibration_b) = dipper_sources(&stdout(&prototype)).unwrap();
    println!(
        "dipper σz: with calibration files {total:.3} mm = image {image:.3} ⊕ calibration \
         {calibration:.3}; prototype-b (survey only) image {image_b:.3}, calibration {calibration_b:.3}"
    );
    // Same geometry, same images: the same image part; the files' intrinsics and cluster
    // covariances add to the survey's.
    assert!((image - image_b).abs() < 0.002, "{image} vs {image_b}");
    assert!(
        calibration > calibration_b * 1.5,
        "{calibration} vs {calibration_b}"
    );
    assert!(((image * image + calibration * calibration).sqrt() - total).abs() < 0.002);

    let off = write_site(dir.path(), "calibration_covariance = false\n");
    let without = digsight(&["predict", "--config", off.to_str().unwrap()]);
    assert!(without.status.success(), "{}", stderr(&without));
    assert!(
        dipper_sources(&stdout(&without)).is_none(),
        "no calibration part when off"
    );
}

#[test]
fn bad_calibration_references_name_the_site_field_and_the_file() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("bench.json"), intrinsics_json()).unwrap();
    // The cluster file knows no camera "stick".
    std::fs::write(dir.path().join("cluster.json"), cluster_json("left")).unwrap();
    let site = write_site(dir.path(), "");
    let run = digsight(&["predict", "--config", site.to_str().unwrap()]);
    assert!(!run.status.success());
    let e = stderr(&run);
    for expected in [
        "site.toml",
        "cameras[1] (\"stick\").pose_from",
        "cluster.json",
        "no camera \"stick\"",
    ] {
        assert!(e.contains(expected), "{expected:?} not in {e}");
    }

    // A missing intrinsics file.
    std::fs::remove_file(dir.path().join("bench.json")).unwrap();
    std::fs::write(dir.path().join("cluster.json"), cluster_json("stick")).unwrap();
    let run = digsight(&["predict", "--config", site.to_str().unwrap()]);
    let e = stderr(&run);
    assert!(!run.status.success());
    for expected in ["cameras[0] (\"bench\").intrinsics_file", "bench.json"] {
        assert!(e.contains(expected), "{expected:?} not in {e}");
    }

    // Inline intrinsics beside a file.
    std::fs::write(dir.path().join("bench.json"), intrinsics_json()).unwrap();
    let text = std::fs::read_to_string(&site).unwrap().replace(
        "intrinsics_file = \"bench.json\"\n",
        "intrinsics_file = \"bench.json\"\nfx = 1700.0\n",
    );
    std::fs::write(&site, text).unwrap();
    let run = digsight(&["predict", "--config", site.to_str().unwrap()]);
    let e = stderr(&run);
    assert!(!run.status.success());
    assert!(
        e.contains("cameras[0] (\"bench\").fx") && e.contains("intrinsics_file"),
        "{e}"
    );
}
