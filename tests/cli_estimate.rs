//! `digsight estimate` on rendered frames of the reference layout B (shared/scenes/prototype.md),
//! as config/prototype-b.toml describes it, and on bad input.

mod common;

use common::*;

use std::path::{Path, PathBuf};

use digsight_vision::render::placement::facing;
use nalgebra::{Matrix3, Point3, Vector3};

fn config() -> PathBuf {
    prototype_b_config()
}

/// Renders frame `n` with the stick marker at `distance`; returns the marker centre's truth.
fn write_frame(dir: &Path, n: u32, distance: f64, seed: u64) -> Point3<f64> {
    let stick_centre = Point3::new(0.5, distance, 1.0);
    let marker = facing(stick_centre, Point3::from(STICK_EYE)).unwrap();
    render_prototype_frame(dir, n as u64, &marker, seed);
    stick_centre
}

fn parse_matrix(v: &serde_json::Value) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| v[r][c].as_f64().unwrap())
}

#[test]
fn estimates_the_stick_marker_with_a_covariance_that_covers_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    let distances = [5.0, 10.0, 15.0];
    let truths: Vec<_> = distances
        .iter()
        .enumerate()
        .map(|(i, &d)| write_frame(&frames, i as u32, d, i as u64))
        .collect();
    let sensors: String = (0..3)
        .map(|i| {
            format!(
                "{{\"frame\": {i}, \"bucket_stroke_m\": {}}}\n",
                0.1 * i as f64
            )
        })
        .collect();
    std::fs::write(frames.join("sensors.jsonl"), sensors).unwrap();
    let out_file = dir.path().join("estimate.jsonl");
    let out = digsight(&[
        "estimate",
        "--config",
        config().to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
        "--out",
        out_file.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = std::fs::read_to_string(&out_file).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    for (i, (line, truth)) in lines.iter().zip(&truths).enumerate() {
        assert_eq!(line["frame"], i as u64);
        assert_eq!(line["status"], "ok", "{line}");
        assert!((line["bucket_stroke_m"].as_f64().unwrap() - 0.1 * i as f64).abs() < 1e-12);
        let rms = line["rms_reprojection_px"].as_f64().unwrap();
        assert!(rms < 0.5, "frame {i}: RMS reprojection {rms} px");
        let point = line["points"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == "stick-marker-centre")
            .expect("the configured point is reported");
        let p = Vector3::from_iterator(
            point["position"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap()),
        );
        let cov = parse_matrix(&point["covariance"]);
        let err = p - truth.coords;
        let nees = (err.transpose() * cov.try_inverse().unwrap() * err)[0];
        println!(
            "stick at {:4.1} m: error ({:+.4}, {:+.4}, {:+.4}) m, 1σ z {:.4} m, NEES {nees:.2}",
            distances[i],
            err.x,
            err.y,
            err.z,
            cov[(2, 2)].sqrt()
        );
        // χ²(3) 99.9 % quantile: a single frame may be anywhere in its covariance, not outside.
        assert!(
            nees < 16.27,
            "frame {i}: error {err} outside its covariance {cov}"
        );
        // Both bodies are reported.
        let bodies: Vec<&str> = line["bodies"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| b["name"].as_str().unwrap())
            .collect();
        assert_eq!(bodies, ["cab", "dipper"]);
    }
}

#[test]
fn a_frame_folder_with_an_unknown_camera_is_refused_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    write_frame(&frames, 0, 8.0, 1);
    std::fs::create_dir_all(frames.join("cam3")).unwrap();
    let out_file = dir.path().join("estimate.jsonl");
    let out = digsight(&[
        "estimate",
        "--config",
        config().to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
        "--out",
        out_file.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let msg = stderr(&out);
    assert!(
        msg.contains("cam3") && msg.contains("bench, stick"),
        "{msg}"
    );
    assert!(!out_file.exists(), "nothing partial is written");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "no stray temporary file"
    );
}

#[test]
fn a_bad_sensor_line_is_named_by_its_line_number() {
    let dir = tempfile::tempdir().unwrap();
    write_frame(dir.path(), 0, 8.0, 2);
    std::fs::write(
        dir.path().join("sensors.jsonl"),
        "{\"frame\": 0, \"bucket_stroke_m\": 0.2}\n{\"frame\": 1, \"stroke\": 0.3}\n",
    )
    .unwrap();
    let out = digsight(&[
        "estimate",
        "--config",
        config().to_str().unwrap(),
        "--frames",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let msg = stderr(&out);
    assert!(
        msg.contains("sensors.jsonl line 2") && msg.contains("bucket_stroke_m"),
        "{msg}"
    );
}

/// Writes the sample configuration with one edit and returns the error `estimate` gives.
fn config_error(edit: impl Fn(String) -> String) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("site.toml");
    std::fs::write(&path, edit(std::fs::read_to_string(config()).unwrap())).unwrap();
    std::fs::create_dir_all(dir.path().join("frames/bench")).unwrap();
    let out = digsight(&[
        "estimate",
        "--config",
        path.to_str().unwrap(),
        "--frames",
        dir.path().join("frames").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let msg = stderr(&out);
    assert!(msg.contains("site.toml"), "the file is named: {msg}");
    msg
}

#[test]
fn site_configuration_errors_name_the_file_and_the_field() {
    let msg = config_error(|s| s.replace("ids = [10]", "ids = [3]"));
    assert!(
        msg.contains("markers[1]") && msg.contains("id 3") && msg.contains("benchmark"),
        "{msg}"
    );
    let msg = config_error(|s| s.replacen("body = \"cab\"", "body = \"cabin\"", 1));
    assert!(
        msg.contains("cameras[0]")
            && msg.contains("cabin")
            && msg.contains("bodies: world, cab, dipper"),
        "{msg}"
    );
    let msg = config_error(|s| s.replacen("fx = 1731.0\n", "", 1));
    assert!(msg.contains("fx"), "{msg}");
    let msg = config_error(|s| s.replace("sigma_u_px = 0.2", "sigma_u_px = nan"));
    assert!(msg.contains("estimator.sigma_u_px"), "{msg}");
    let msg = config_error(|s| {
        s.replace(
            "quaternion = [1.0, 0.0, 0.0, 0.0] }\n\n# Points",
            "quaternion = [1.0, 0.5, 0.0, 0.0] }\n\n# Points",
        )
    });
    assert!(
        msg.contains("markers[1]") && msg.contains("unit norm"),
        "{msg}"
    );
    let msg = config_error(|s| s.replace("gap = 0.10", "gap = 0.10\ncolour = \"red\""));
    assert!(msg.contains("colour"), "{msg}");
    for (value, expected) in [("\"high\"", "\"high\""), ("300", "300")] {
        let msg = config_error(|s| {
            s.replace(
                "min_white_black_diff = \"auto\"",
                &format!("min_white_black_diff = {value}"),
            )
        });
        assert!(
            msg.contains("min_white_black_diff")
                && msg.contains(expected)
                && msg.contains("0 to 255, or \"auto\""),
            "{msg}"
        );
    }
    let msg = config_error(|s| format!("{s}\n[tracking]\nmax_search_gap_s = -1.0\n"));
    assert!(
        msg.contains("tracking")
            && msg.contains("max_search_gap_s")
            && msg.contains("-1")
            && msg.contains("a positive time in seconds"),
        "{msg}"
    );
    let msg = config_error(|s| format!("{s}\n[tracking]\nregion_margin = 2\n"));
    assert!(msg.contains("region_margin"), "{msg}");
}

/// config/prototype-a.toml with a bucket on the dipper (config/sim-stick.json's teeth and
/// potentiometer), so that every frame has a Fix.
fn prototype_a_site(dir: &Path) -> PathBuf {
    let mut site = std::fs::read_to_string(prototype_a_config()).unwrap();
    let stick = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim-stick.json");
    site += &format!(
        "\n[bucket]\nbody = \"dipper\"\ncalibration = {:?}\npotentiometer_sigma = 0.0005\n",
        stick.to_str().unwrap()
    );
    let path = dir.join("site.toml");
    std::fs::write(&path, site).unwrap();
    path
}

#[test]
fn a_benchmark_the_gate_rejects_is_named_in_the_status_and_the_fix() {
    // Layout A: the cab's only link to the world is the single benchmark tag. In frame 1 its
    // corner 2 is 3 px off in the bench camera's image (a bent plate): the gate rejects it, the
    // cab and the dipper are cut off, and both the status and the Fix must say so — with the
    // camera, the tag and its χ² — not a silent not_observed / marker_not_seen.
    use digsight_vision::render::tamper::move_corner;
    use digsight_vision::{MarkerBoard, TagFamily};
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    let marker = facing(Point3::new(0.5, 8.0, 1.0), Point3::from(STICK_EYE)).unwrap();
    for (n, offset) in [(0u64, 0.0), (1, 3.0)] {
        let benchmark = (
            MarkerBoard::single(TagFamily::Tag36h11, 0, 0.46),
            BENCHMARK_A_CENTRE,
        );
        render_layout_frame(&frames, n, benchmark, &marker, 40 + n, |camera, r| {
            let corners = r.truth_for(TagFamily::Tag36h11, 0).unwrap().corners;
            if camera != "bench" || offset == 0.0 {
                return r.image.clone();
            }
            let side = (corners[1] - corners[0]).norm();
            move_corner(
                &r.image,
                &corners,
                2,
                nalgebra::Vector2::x() * offset,
                side / 2.0,
            )
        });
    }
    std::fs::write(
        frames.join("sensors.jsonl"),
        "{\"frame\": 0, \"bucket_stroke_m\": 0.8}\n{\"frame\": 1, \"bucket_stroke_m\": 0.8}\n",
    )
    .unwrap();
    let site = prototype_a_site(dir.path());
    let out = digsight(&[
        "estimate",
        "--config",
        site.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let lines: Vec<serde_json::Value> = stdout(&out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for line in &lines {
        println!(
            "frame {}: status {}\n  fix reasons {}\n  rejected {}",
            line["frame"], line["status"], line["fix"]["reasons"], line["rejected"]
        );
    }
    // Untouched, the same tag passes (outdoor effects: its corner covariance is not the
    // over-confident one of clean frames, issue 15).
    assert_eq!(lines[0]["status"], "ok", "{}", lines[0]);
    let bent = &lines[1];
    let status = bent["status"].as_str().unwrap();
    let expected = "solve_rejected: cab, dipper cut off from the world: the χ² gate rejected \
                    camera bench: tag36h11 id 0 (marker benchmark) at χ² ";
    assert!(status.starts_with(expected), "{status}");
    let chi2 = bent["rejected"][0]["chi2"].as_f64().unwrap();
    assert!(
        status.ends_with(&format!("at χ² {chi2:.1} > 26.1")),
        "{status}"
    );
    let reason = &bent["fix"]["reasons"][0];
    assert_eq!(reason["code"], "solve_rejected", "{}", bent["fix"]);
    let message = reason["message"].as_str().unwrap();
    assert!(
        message.starts_with("the stick (dipper) cut off from the world: the χ² gate rejected")
            && message.contains("camera bench: tag36h11 id 0 (marker benchmark)")
            && message.contains(&format!("χ² {chi2:.1} > 26.1")),
        "{message}"
    );
    assert_eq!(bent["fix"]["status"], "no_fix");
}
