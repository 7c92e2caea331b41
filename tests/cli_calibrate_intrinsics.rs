//! `digsight calibrate intrinsics` end to end: rendered views of a board with a known camera
//! (the geometry and render settings of `server/network/tests/intrinsic_calibration.rs`) are
//! written as PNG files, the real binary calibrates them, and the file it writes is read back
//! with the file format's own loader and compared with the truth. Then the ways it must fail,
//! writing nothing.

mod common;

#[allow(dead_code)]
#[path = "../server/app/src/frames.rs"]
mod frames;

#[path = "../server/network/tests/common/board_views.rs"]
mod board_views;

// Has its own `allow(dead_code)`; its unit tests come along and run here too.
#[path = "../server/app/src/calibration_files.rs"]
mod calibration_files;

use std::path::{Path, PathBuf};
use std::time::Instant;

use board_views::{VIEWS, capture, capture_with, clean_supersampled, radial_lens, tangential_lens};
use calibration_files::{IntrinsicsFile, load_intrinsics};
use common::{digsight, stderr, stdout};
use digsight_vision::CameraModel;
use image::GrayImage;

fn true_camera() -> CameraModel {
    radial_lens()
}

/// The same board as a layout file for `--board`: 6 rows × 8 columns of 40 mm tag36h11 tags with
/// 10 mm gaps, ids from 0 (`board_views::board`).
const BOARD_TOML: &str = "\
family = \"tag36h11\"
rows = 6
cols = 8
tag_size = 0.040
gap = 0.010
first_id = 0
margin = 0.015
";

/// Renders the board's views through `camera` into `dir` as view-NN.png.
fn write_views(dir: &Path, captured: &[board_views::Captured]) {
    std::fs::create_dir_all(dir).unwrap();
    for (i, c) in captured.iter().enumerate() {
        c.image.save(dir.join(format!("view-{i:02}.png"))).unwrap();
    }
}

/// A grey image with a little structure and no tag in it.
fn blank(width: u32, height: u32) -> GrayImage {
    GrayImage::from_fn(width, height, |x, y| {
        image::Luma([(100 + (x / 40 + y / 40) % 2 * 60) as u8])
    })
}

fn write_board(dir: &Path) -> PathBuf {
    let path = dir.join("board.toml");
    std::fs::write(&path, BOARD_TOML).unwrap();
    path
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 temporary path")
}

fn calibrate(board: &Path, images: &[&Path], out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "calibrate",
        "intrinsics",
        "--board",
        s(board),
        "--camera",
        "left",
        "--out",
        s(out),
    ];
    args.push("--images");
    args.extend(images.iter().map(|p| s(p)));
    args.extend_from_slice(extra);
    digsight(&args)
}

fn assert_failed_writing_nothing(out: &std::process::Output, target: &Path, parts: &[&str]) {
    let err = stderr(out);
    assert!(
        !out.status.success(),
        "expected a failure; stdout:\n{}",
        stdout(out)
    );
    for p in parts {
        assert!(err.contains(p), "stderr {err:?} does not mention {p:?}");
    }
    assert!(!target.exists(), "{} was written", target.display());
    let dir = target.parent().unwrap();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return; // the folder itself does not exist
    };
    let partial: Vec<_> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(partial.is_empty(), "temporary files left: {partial:?}");
}

#[test]
fn calibrates_rendered_views_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let views = dir.path().join("views");
    let board_path = write_board(dir.path());
    let started = Instant::now();
    write_views(&views, &capture(&true_camera()));
    println!(
        "rendered {VIEWS} views in {:.1} s",
        started.elapsed().as_secs_f64()
    );

    let out_path = dir.path().join("left.json");
    let started = Instant::now();
    let out = calibrate(&board_path, &[&views], &out_path, &[]);
    println!(
        "digsight calibrate intrinsics took {:.1} s",
        started.elapsed().as_secs_f64()
    );
    println!("{}", stdout(&out));
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    // Standard error is a pipe here: indicatif must have drawn no bar on it.
    let err = stderr(&out);
    assert!(
        !err.contains("detecting") && !err.contains('\r'),
        "progress drawn on a pipe: {err:?}"
    );
    assert!(stdout(&out).contains("view-17.png"));

    let file = IntrinsicsFile::load(&out_path).unwrap();
    let same = load_intrinsics(&out_path, Some("left")).unwrap();
    assert_eq!(same.model, file.model);
    let truth = true_camera().params();
    let est = file.model.params();
    let cov = file.covariance.expect("a calibration has a covariance");
    let names = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];
    println!("| param | true | estimated | 1σ | error/σ |");
    for k in 0..6 {
        let sd = cov[(k, k)].sqrt();
        let z = (est[k] - truth[k]) / sd;
        println!(
            "| {} | {:.4} | {:.4} | {:.4} | {:+.2} |",
            names[k], truth[k], est[k], sd, z
        );
        assert!(z.abs() < 3.0, "{}: error {z:.2}σ", names[k]);
    }
    for k in 0..2 {
        let rel = (est[k] - truth[k]).abs() / truth[k];
        assert!(rel < 0.002, "{}: {:.3} % off", names[k], rel * 100.0);
    }
    for k in 2..4 {
        assert!(
            (est[k] - truth[k]).abs() < 1.0,
            "{}: {} vs {}",
            names[k],
            est[k],
            truth[k]
        );
    }
    for k in 6..9 {
        assert_eq!(est[k], 0.0, "{} is fixed", names[k]);
        assert_eq!(cov[(k, k)], 0.0);
    }
    let rms = file.rms_px.unwrap();
    println!(
        "RMS {rms:.3} px, σ {:.3} px, {} of {} views used",
        file.sigma_px.unwrap(),
        file.views_used(),
        file.views.len()
    );
    assert!(rms < 0.3, "RMS {rms} px");
    // A radial lens: the data keep k1,k2 and find nothing wrong with it.
    let check = file.model_check.as_ref().expect("a model check");
    assert_eq!(check.distortion_model, "k1,k2");
    assert_eq!(check.chosen_by, "data");
    assert!(check.warnings.is_empty(), "{:?}", check.warnings);
    assert_eq!(check.candidates.len(), 4);
    assert_eq!(check.field_error.len(), 10);
    assert!(!stderr(&out).contains("WARNING"));
    assert!(stdout(&out).contains("field error"));
    assert_eq!(file.views_used(), VIEWS);
    assert_eq!(file.camera, "left");
    let board = file.board.as_ref().unwrap();
    assert_eq!((board.rows, board.cols, board.tag_size), (6, 8, 0.04));

    // Too few images with the board: two of them among blanks, which are named.
    let few = dir.path().join("few");
    std::fs::create_dir(&few).unwrap();
    for i in 0..2 {
        std::fs::copy(
            views.join(format!("view-{i:02}.png")),
            few.join(format!("view-{i:02}.png")),
        )
        .unwrap();
    }
    for i in 0..2 {
        blank(1280, 960)
            .save(few.join(format!("wall-{i}.png")))
            .unwrap();
    }
    let target = dir.path().join("few.json");
    let out = calibrate(&board_path, &[&few], &target, &[]);
    assert_failed_writing_nothing(
        &out,
        &target,
        &[
            "found in 2 of 4 images",
            "at least 3",
            "wall-0.png",
            "wall-1.png",
        ],
    );
}

#[test]
fn calibrate_intrinsics_refuses_an_empty_folder() {
    let dir = tempfile::tempdir().unwrap();
    let board_path = write_board(dir.path());
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let target = dir.path().join("left.json");
    let out = calibrate(&board_path, &[&empty], &target, &[]);
    assert_failed_writing_nothing(&out, &target, &["no images found in", "empty"]);
}

#[test]
fn calibrate_intrinsics_refuses_images_without_the_board() {
    let dir = tempfile::tempdir().unwrap();
    let board_path = write_board(dir.path());
    let walls = dir.path().join("walls");
    std::fs::create_dir(&walls).unwrap();
    for i in 0..4 {
        blank(640, 480)
            .save(walls.join(format!("wall-{i}.png")))
            .unwrap();
    }
    let target = dir.path().join("left.json");
    let out = calibrate(&board_path, &[&walls], &target, &[]);
    assert_failed_writing_nothing(&out, &target, &["found in 0 of 4 images", "wall-3.png"]);
}

#[test]
fn calibrate_intrinsics_names_a_corrupt_image() {
    let dir = tempfile::tempdir().unwrap();
    let board_path = write_board(dir.path());
    let shots = dir.path().join("shots");
    std::fs::create_dir(&shots).unwrap();
    for i in 0..3 {
        blank(640, 480)
            .save(shots.join(format!("shot-{i}.png")))
            .unwrap();
    }
    let mut bytes = std::fs::read(shots.join("shot-0.png")).unwrap();
    bytes.truncate(bytes.len() / 2);
    std::fs::write(shots.join("shot-1.png"), bytes).unwrap();
    let target = dir.path().join("left.json");
    let out = calibrate(&board_path, &[&shots.join("shot-*.png")], &target, &[]);
    assert_failed_writing_nothing(&out, &target, &["shot-1.png", "damaged or truncated"]);
}

#[test]
fn calibrate_intrinsics_refuses_mixed_image_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let board_path = write_board(dir.path());
    let a = dir.path().join("a.png");
    let b = dir.path().join("b.png");
    blank(640, 480).save(&a).unwrap();
    blank(800, 600).save(&b).unwrap();
    let target = dir.path().join("left.json");
    let out = calibrate(&board_path, &[&a, &b], &target, &[]);
    assert_failed_writing_nothing(
        &out,
        &target,
        &["different sizes", "a.png is 640x480", "b.png is 800x600"],
    );
}

#[test]
fn calibrate_intrinsics_checks_its_options_before_working() {
    let dir = tempfile::tempdir().unwrap();
    let board_path = write_board(dir.path());
    let a = dir.path().join("a.png");
    blank(64, 48).save(&a).unwrap();
    let target = dir.path().join("no-such-folder").join("left.json");
    let out = calibrate(&board_path, &[&a], &target, &[]);
    assert_failed_writing_nothing(&out, &target, &["no-such-folder", "does not exist"]);
    let target = dir.path().join("left.json");
    let out = calibrate(&board_path, &[&a], &target, &["--sigma-u", "-1"]);
    assert_failed_writing_nothing(&out, &target, &["--sigma-u -1"]);
    let out = calibrate(&board_path, &[&a], &target, &["--distortion", "k1"]);
    assert_failed_writing_nothing(&out, &target, &["--distortion", "k1,k2"]);
}

/// Issue 15, item 6: through a lens with tangential distortion the command chooses
/// k1,k2,p1,p2 by itself, and forced to k1,k2 it says loudly, on standard error and in the file,
/// that the data reject it.
#[test]
fn calibrate_intrinsics_chooses_tangential_terms_and_warns_when_k1_k2_is_forced() {
    let dir = tempfile::tempdir().unwrap();
    let views = dir.path().join("views");
    let board_path = write_board(dir.path());
    let truth = tangential_lens();
    write_views(
        &views,
        &capture_with(|scene, seed| clean_supersampled(&truth, scene, seed)),
    );

    let out_path = dir.path().join("auto.json");
    let out = calibrate(&board_path, &[&views], &out_path, &[]);
    println!("{}", stdout(&out));
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    assert!(!stderr(&out).contains("WARNING"), "{}", stderr(&out));
    let file = IntrinsicsFile::load(&out_path).unwrap();
    let check = file.model_check.as_ref().unwrap();
    assert_eq!(check.distortion_model, "k1,k2,p1,p2");
    assert_eq!(check.chosen_by, "data");
    assert!(check.warnings.is_empty(), "{:?}", check.warnings);
    let (est, t) = (file.model.params(), truth.params());
    let cov = file.covariance.unwrap();
    for (k, name) in [(2, "cx"), (3, "cy"), (6, "p1"), (7, "p2")] {
        let z = (est[k] - t[k]) / cov[(k, k)].sqrt();
        println!("{name}: {:.6} vs {:.6}: {z:+.2}σ", est[k], t[k]);
        assert!(z.abs() < 3.0, "{name} {z:+.2}σ");
    }
    assert_eq!(est[8], 0.0, "k3 is not needed");
    let field: Vec<_> = check.field_error.iter().map(|p| p.place.as_str()).collect();
    assert!(field.contains(&"top-left corner") && field.contains(&"worst"));

    let forced_path = dir.path().join("forced.json");
    let out = calibrate(
        &board_path,
        &[&views],
        &forced_path,
        &["--distortion", "k1,k2"],
    );
    println!("{}", stdout(&out));
    let err = stderr(&out);
    assert!(out.status.success(), "stderr: {err}");
    assert!(
        err.contains("WARNING: the data reject the forced distortion model k1,k2"),
        "{err}"
    );
    let file = IntrinsicsFile::load(&forced_path).unwrap();
    let check = file.model_check.as_ref().unwrap();
    assert_eq!(check.distortion_model, "k1,k2");
    assert_eq!(check.chosen_by, "forced");
    assert_eq!(check.selected, "k1,k2,p1,p2");
    assert!(
        check.warnings[0].contains("reject the forced distortion model k1,k2"),
        "{:?}",
        check.warnings
    );
    assert_eq!(file.model.distortion.p1, 0.0);
}
