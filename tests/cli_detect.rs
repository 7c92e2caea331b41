//! `digsight detect` as other tools use it: the real binary on rendered images and on bad input.

mod common;

use common::*;

use std::path::Path;
use std::process::Output;

use digsight_vision::render::placement::{facing, look_at};
use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
use digsight_vision::{CameraModel, MarkerBoard, TagFamily};
use nalgebra::Point3;

/// Two tags of different families 6 m ahead, as PNG; returns their true corners.
fn write_scene(path: &Path) -> Vec<(TagFamily, u32, [[f64; 2]; 4])> {
    let camera = CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5);
    let eye = Point3::new(0.0, 0.0, 1.0);
    let pose = look_at(eye, Point3::new(0.0, 6.0, 1.0)).unwrap();
    let place = |board, x: f64| PlacedMarker {
        board,
        pose: facing(Point3::new(x, 6.0, 1.0), eye).unwrap(),
    };
    let scene = Scene {
        markers: vec![
            place(MarkerBoard::single(TagFamily::Tag36h11, 5, 0.3), -0.5),
            place(
                MarkerBoard::single(TagFamily::TagStandard41h12, 17, 0.3),
                0.5,
            ),
        ],
    };
    let r = render(&camera, &pose, &scene, &RenderSettings::clean()).unwrap();
    r.image.save(path).unwrap();
    r.truth
        .iter()
        .map(|t| (t.family, t.id, t.corners.map(|c| [c.x, c.y])))
        .collect()
}

fn detections(out: &Output) -> Vec<serde_json::Value> {
    assert!(out.status.success(), "{}", stderr(out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    v["detections"]
        .as_array()
        .expect("a detections array")
        .clone()
}

#[test]
fn detects_both_families_with_corners_in_our_convention() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("scene.png");
    let truth = write_scene(&png);
    let png = png.to_str().unwrap();
    let out = digsight(&[
        "detect",
        png,
        "--family",
        "tag36h11",
        "--family",
        "tagStandard41h12",
    ]);
    let found = detections(&out);
    assert_eq!(found.len(), 2, "{found:?}");
    for (family, id, corners) in truth {
        let d = found
            .iter()
            .find(|d| d["family"] == family.name() && d["id"] == id)
            .unwrap_or_else(|| panic!("{family} {id} not detected"));
        assert_eq!(d["hamming"], 0);
        assert!(d["decision_margin"].as_f64().unwrap() > 50.0);
        for (c, t) in d["corners"].as_array().unwrap().iter().zip(corners) {
            let (u, v) = (c[0].as_f64().unwrap(), c[1].as_f64().unwrap());
            assert!(
                (u - t[0]).hypot(v - t[1]) < 0.3,
                "{family} {id}: {c} vs {t:?}"
            );
        }
    }
    // One family only finds its own tag; the flags are accepted.
    let out = digsight(&["detect", png, "--decimate", "1", "--no-refine-edges"]);
    let found = detections(&out);
    assert_eq!(found.len(), 1);
    assert_eq!(found[0]["id"], 5);
}

#[test]
fn a_missing_file_is_named() {
    let out = digsight(&["detect", "/no/such/dir/frame.png"]);
    assert!(!out.status.success());
    let msg = stderr(&out);
    assert!(
        msg.contains("/no/such/dir/frame.png") && msg.contains("No such file"),
        "{msg}"
    );
}

#[test]
fn a_file_that_is_not_an_image_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notes.png");
    std::fs::write(&path, "these are survey notes, not an image\n").unwrap();
    let out = digsight(&["detect", path.to_str().unwrap()]);
    assert!(!out.status.success());
    let msg = stderr(&out);
    assert!(
        msg.contains("notes.png") && msg.contains("not an image format"),
        "{msg}"
    );
    assert!(out.stdout.is_empty(), "no half report on stdout");
}

#[test]
fn a_truncated_image_is_reported_as_damaged() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("scene.png");
    write_scene(&png);
    let bytes = std::fs::read(&png).unwrap();
    std::fs::write(&png, &bytes[..bytes.len() / 2]).unwrap();
    let out = digsight(&["detect", png.to_str().unwrap()]);
    assert!(!out.status.success());
    let msg = stderr(&out);
    assert!(
        msg.contains("scene.png") && msg.contains("damaged"),
        "{msg}"
    );
}

#[test]
fn unknown_families_and_bad_settings_list_what_is_expected() {
    let out = digsight(&["detect", "x.png", "--family", "tag99h9"]);
    assert_eq!(out.status.code(), Some(2));
    let msg = stderr(&out);
    assert!(
        msg.contains("tag99h9") && msg.contains("tag36h11") && msg.contains("tagStandard41h12"),
        "{msg}"
    );
    let out = digsight(&["detect", "x.png", "--decimate", "0.5"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains(">= 1"));
    let out = digsight(&["detect", "x.png", "--max-hamming", "5"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("max_hamming"), "{}", stderr(&out));
}
