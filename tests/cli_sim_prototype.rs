//! `digsight sim prototype` (the frames of the OpenCV comparison, bench/opencv) and `digsight
//! sim bench` end to end: the folder is one `digsight estimate` reads, its truth is what the
//! estimator finds within its own covariance, and bad requests are refused.

mod common;

use common::*;

use nalgebra::{Matrix3, Vector3};

fn json_lines(text: &str) -> Vec<serde_json::Value> {
    text.lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

#[test]
fn renders_the_prototype_at_10_m_and_the_estimator_finds_the_truth_within_3_sigma() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    render_prototype(&frames, &["--layout", "b", "--frames", "3", "--seed", "7"]);
    for camera in ["bench", "stick"] {
        for n in 0..3 {
            let image = frames.join(camera).join(format!("{n:06}.png"));
            assert!(image.is_file(), "{} missing", image.display());
        }
    }
    let scene: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(frames.join("scene.json")).unwrap()).unwrap();
    assert_eq!(scene["stick"]["body"], "dipper");
    assert_eq!(scene["cameras"].as_array().unwrap().len(), 2);
    // The renders carry the paper's corner noise (shared/scenes/prototype.md), not clean edges.
    let sigma_u = scene["corner_error_vs_truth"]["apriltag"]["rms_px"]
        .as_f64()
        .unwrap();
    assert!((0.1..=0.3).contains(&sigma_u), "σ_u {sigma_u} px");
    let truth = json_lines(&std::fs::read_to_string(frames.join("truth.jsonl")).unwrap());
    assert_eq!(truth.len(), 3);
    // The jitter moves the marker from frame to frame, within its bounds.
    let heights: Vec<f64> = truth
        .iter()
        .map(|t| t["centre"][2].as_f64().unwrap())
        .collect();
    assert!(
        heights.iter().all(|z| (z - 1.0).abs() <= 0.2),
        "{heights:?}"
    );
    assert!(heights[0] != heights[1] && heights[1] != heights[2]);
    assert_eq!(truth[0]["corners"]["bench"].as_array().unwrap().len(), 4);

    let config = prototype_b_config();
    let _ = assert_estimates_cover_the_truth(&config, &frames, &truth);

    let timing = sim_bench(&config, &frames, &["--repeat", "2"]);
    assert_eq!(timing["frames"], 3);
    assert_eq!(timing["not_ok"], 0);
    let passes = timing["seconds_per_frame"].as_array().unwrap();
    assert_eq!(passes.len(), 2);
    assert!(
        passes
            .iter()
            .flat_map(|p| p.as_array().unwrap())
            .all(|s| s.as_f64().unwrap() > 0.0)
    );
    // At 30 Hz each pass starts with a full search and tracks the tags from there (the jitter,
    // up to 0.2 m a frame, stays within a region's margin of a tag size).
    for camera in timing["tracking"].as_array().unwrap() {
        assert_eq!(camera["frames"], 6, "{timing}");
        assert_eq!(camera["full_searches"], 2, "{timing}");
        assert_eq!(camera["region_searches"], 4, "{timing}");
        assert_eq!(camera["missing_fallbacks"], 0, "{timing}");
    }
    let timing = sim_bench(&config, &frames, &["--no-tracking"]);
    for camera in timing["tracking"].as_array().unwrap() {
        assert_eq!(camera["full_searches"], 3, "{timing}");
    }
}

/// `digsight sim bench` of `frames` with `args`: its JSON.
fn sim_bench(
    config: &std::path::Path,
    frames: &std::path::Path,
    args: &[&str],
) -> serde_json::Value {
    let mut all = vec![
        "sim",
        "bench",
        "--config",
        config.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
    ];
    all.extend_from_slice(args);
    let out = digsight(&all);
    assert!(out.status.success(), "{}", stderr(&out));
    serde_json::from_str(stdout(&out).trim()).unwrap()
}

/// `digsight sim prototype` with `args` into `frames`, which it must fill (the stick marker at
/// 10 m unless `args` say `--cycle`).
fn render_prototype(frames: &std::path::Path, args: &[&str]) {
    let distance: &[&str] = if args.contains(&"--cycle") {
        &[]
    } else {
        &["--distance", "10"]
    };
    let out_args = [distance, &["--out", frames.to_str().unwrap()]].concat();
    let all = [&["sim", "prototype"][..], args, &out_args[..]].concat();
    let out = digsight(&all);
    assert!(out.status.success(), "{args:?}: {}", stderr(&out));
}

/// `digsight estimate` on the folder: every frame ok, the stick body's position within 3σ of its
/// covariance of the truth on every axis. Returns each frame's error, estimate − truth.
fn assert_estimates_cover_the_truth(
    config: &std::path::Path,
    frames: &std::path::Path,
    truth: &[serde_json::Value],
) -> Vec<Vector3<f64>> {
    let out = digsight(&[
        "estimate",
        "--config",
        config.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let lines = json_lines(&stdout(&out));
    assert_eq!(lines.len(), truth.len());
    let mut errors = Vec::new();
    for (line, t) in lines.iter().zip(truth) {
        assert_eq!(line["status"], "ok", "{line}");
        let body = line["bodies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|b| b["name"] == "dipper")
            .expect("the stick body is reported");
        let p = Vector3::from_fn(|i, _| body["position"][i].as_f64().unwrap());
        let truth_centre = Vector3::from_fn(|i, _| t["centre"][i].as_f64().unwrap());
        let c = Matrix3::from_fn(|r, k| body["covariance"][r][k].as_f64().unwrap());
        let e = p - truth_centre;
        for i in 0..3 {
            let sigma = c[(i, i)].sqrt();
            assert!(
                e[i].abs() < 3.0 * sigma,
                "frame {}: axis {i} error {:.4} m, 1σ {sigma:.4} m",
                t["frame"],
                e[i]
            );
        }
        errors.push(e);
    }
    errors
}

/// `--cycle`: the stick marker goes round prototype.md's dig cycle — out high, down into the
/// trench, back along it, up — pitched and yawed as it goes, in the stick camera's full view in
/// every frame, and the estimator covers the truth all the way round.
#[test]
fn the_dig_cycle_takes_the_stick_marker_round_the_trajectory_in_view() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    let args = [
        "--layout",
        "b",
        "--frames",
        "4",
        "--renderer",
        "clean",
        "--cycle",
    ];
    render_prototype(&frames, &args);
    let scene: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(frames.join("scene.json")).unwrap()).unwrap();
    assert_eq!(scene["cycle"], true);
    let truth = json_lines(&std::fs::read_to_string(frames.join("truth.jsonl")).unwrap());
    // Frames at phases 0, ¼, ½, ¾: the legs' starts. (y, z, yaw°, pitch°).
    let expected = [
        (5.0, 2.0, 0.0, 0.0),
        (12.0, 2.0, 10.0, 15.0),
        (12.0, 0.3, 0.0, 30.0),
        (7.0, 0.3, -10.0, 15.0),
    ];
    for (t, (y, z, yaw, pitch)) in truth.iter().zip(expected) {
        let centre = |i: usize| t["centre"][i].as_f64().unwrap();
        let angle = |k: &str| t[k].as_f64().unwrap().to_degrees();
        assert!((centre(0) - 0.5).abs() < 1e-9, "{t}");
        assert!(
            (centre(1) - y).abs() < 1e-9 && (centre(2) - z).abs() < 1e-9,
            "{t}"
        );
        assert!((angle("yaw_rad") - yaw).abs() < 1e-6, "{t}");
        assert!((angle("pitch_rad") - pitch).abs() < 1e-6, "{t}");
        let seen = t["corners"]["stick"].as_array().unwrap();
        assert!(
            seen.iter().any(|c| c["id"] == 10),
            "frame {}: tag 10 out of view",
            t["frame"]
        );
    }
    let _ = assert_estimates_cover_the_truth(&prototype_b_config(), &frames, &truth);
}

/// The clean camera on the first renderer and the independent analytic renderer, layout A (one
/// benchmark tag, the cab solved from it), the stick marker static: sharp frames whose refined
/// corners are within a few hundredths of a pixel, and the estimator covers the truth.
#[test]
fn the_clean_and_analytic_renderers_make_frames_the_estimator_solves() {
    // Refined corners' RMS error and the height error allowed, ~3× what each renderer gives
    // (0.025 px and 0.17 cm on the first renderer's clean frames: its blur on the pixels and its
    // 4×4 rays; 0.004 px and 0.03 cm on the analytic renderer's smooth blur).
    for (renderer, corner_px, height_m) in [("clean", 0.075, 0.005), ("analytic", 0.012, 0.001)] {
        let dir = tempfile::tempdir().unwrap();
        let frames = dir.path().join("frames");
        let still = ["--height-jitter", "0", "--yaw-jitter-deg", "0"];
        let layout = ["--layout", "a", "--frames", "2", "--renderer", renderer];
        render_prototype(&frames, &[&layout[..], &still[..]].concat());
        let scene: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(frames.join("scene.json")).unwrap())
                .unwrap();
        assert_eq!(scene["renderer"], renderer);
        let refined = scene["corner_error_vs_truth"]["refined"]["rms_px"]
            .as_f64()
            .unwrap();
        assert!(
            refined < corner_px,
            "{renderer}: refined corners {refined} px"
        );
        let truth = json_lines(&std::fs::read_to_string(frames.join("truth.jsonl")).unwrap());
        // Static: the same pose in both frames.
        assert_eq!(truth[0]["centre"], truth[1]["centre"]);
        let errors = assert_estimates_cover_the_truth(&prototype_a_config(), &frames, &truth);
        for e in errors {
            assert!(e.z.abs() < height_m, "{renderer}: height error {} m", e.z);
        }
    }
}

#[test]
fn refuses_a_bad_layout_a_full_folder_and_nonsense_distances() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("out");
    let path = out_dir.to_str().unwrap();
    let out = digsight(&[
        "sim",
        "prototype",
        "--layout",
        "c",
        "--frames",
        "1",
        "--out",
        path,
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--layout \"c\""), "{}", stderr(&out));
    let out = digsight(&[
        "sim",
        "prototype",
        "--distance",
        "0.2",
        "--frames",
        "1",
        "--out",
        path,
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--distance"), "{}", stderr(&out));
    // The dig cycle sets the distance and the pose itself: a distance or jitter beside it is a
    // mistake, not something to ignore.
    for (flag, value) in [("--distance", "10"), ("--height-jitter", "0")] {
        let out = digsight(&[
            "sim",
            "prototype",
            "--cycle",
            flag,
            value,
            "--frames",
            "1",
            "--out",
            path,
        ]);
        assert!(!out.status.success());
        let e = stderr(&out);
        assert!(e.contains("--cycle") && e.contains(flag), "{e}");
    }
    assert!(!out_dir.exists(), "a refused render writes nothing");
    std::fs::create_dir_all(&out_dir).unwrap();
    std::fs::write(out_dir.join("keep.txt"), "mine").unwrap();
    let out = digsight(&["sim", "prototype", "--frames", "1", "--out", path]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("not empty"), "{}", stderr(&out));
    assert_eq!(
        std::fs::read_to_string(out_dir.join("keep.txt")).unwrap(),
        "mine"
    );
    let out = digsight(&[
        "sim",
        "bench",
        "--config",
        prototype_b_config().to_str().unwrap(),
        "--frames",
        path,
        "--repeat",
        "0",
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--repeat 0"), "{}", stderr(&out));
}
