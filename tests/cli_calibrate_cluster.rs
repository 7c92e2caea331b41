//! `digsight calibrate cluster` end to end: a site with two cab cameras 0.45 m apart and four
//! surveyed 2×2 boards at 4.5–9.5 m, three static frames rendered and written as PNG; the written
//! cluster file must give the right camera's pose relative to the left one within 5 mm and 0.1°,
//! the truth within its 3σ; and a site that takes the pose from that file must load and predict.

mod common;

use common::*;

use std::path::Path;

use digsight_vision::render::placement::{facing, look_at, turned};
use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
use digsight_vision::{CameraModel, MarkerBoard, TagFamily};
use nalgebra::{Isometry3, Matrix6, Point3, Quaternion, Translation3, UnitQuaternion, Vector6};

const CAB: [f64; 3] = [0.0, 0.0, 2.5];
/// Eyes and targets in the cab frame (the cab is world-aligned at CAB).
const EYES: [[f64; 3]; 2] = [[0.0, 0.0, 0.0], [0.45, 0.05, -0.05]];
const TARGETS: [[f64; 3]; 2] = [[-0.5, 7.0, -0.9], [1.1, 7.0, -0.9]];
const CENTRES: [[f64; 3]; 4] = [
    [-1.3, 4.5, 1.6],
    [-0.3, 9.5, 2.3],
    [0.9, 6.5, 1.0],
    [1.8, 4.5, 1.9],
];
const YAW_DEG: [f64; 4] = [25.0, -15.0, 20.0, -30.0];
const PITCH_DEG: f64 = 5.0;

fn model() -> CameraModel {
    CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5)
}

fn t_cab_camera(i: usize) -> Isometry3<f64> {
    look_at(Point3::from(EYES[i]), Point3::from(TARGETS[i])).unwrap()
}

fn marker_pose(j: usize) -> Isometry3<f64> {
    turned(
        &facing(Point3::from(CENTRES[j]), Point3::from(CAB)).unwrap(),
        YAW_DEG[j].to_radians(),
        PITCH_DEG.to_radians(),
    )
}

fn list(v: &[f64]) -> String {
    format!(
        "[{}]",
        v.iter()
            .map(|x| format!("{x:?}"))
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// The site: the right camera's pose either inline (a rough guess: the calibration does not use
/// it) or from the cluster file.
fn site(right_pose: &str) -> String {
    let mut s = format!(
        "[detector]\nfamilies = [\"tag36h11\"]\n\n[[bodies]]\nname = \"cab\"\n\
         planned = {{ translation = {}, quaternion = [1.0, 0.0, 0.0, 0.0] }}\n",
        list(&CAB)
    );
    let camera = |name: &str, pose: &str| {
        format!(
            "\n[[cameras]]\nname = \"{name}\"\nbody = \"cab\"\nwidth = 1280\nheight = 960\n\
             fx = 1731.0\nfy = 1731.0\ncx = 639.5\ncy = 479.5\n\
             intrinsics_sigma = {{ fx = 0.5, fy = 0.5, cx = 0.5, cy = 0.5 }}\n{pose}\n"
        )
    };
    s += &camera(
        "left",
        &format!(
            "pose = {{ translation = {}, look_at = {} }}",
            list(&EYES[0]),
            list(&TARGETS[0])
        ),
    );
    s += &camera("right", right_pose);
    for j in 0..4 {
        s += &format!(
            "\n[[markers]]\nname = \"m{j}\"\nfamily = \"tag36h11\"\ntag_size = 0.46\nrows = 2\n\
             cols = 2\ngap = 0.10\nids = [{}, {}, {}, {}]\n\
             pose = {{ translation = {}, facing = {}, yaw_deg = {:?}, pitch_deg = {PITCH_DEG:?} }}\n\
             calibration_sigma = {{ rotation_rad = [1e-4, 1e-4, 1e-4], translation_m = [0.001, 0.001, 0.001] }}\n",
            4 * j,
            4 * j + 1,
            4 * j + 2,
            4 * j + 3,
            list(&CENTRES[j]),
            list(&CAB),
            YAW_DEG[j]
        );
    }
    s
}

fn render_frames(dir: &Path, frames: u64) {
    let scene = Scene {
        markers: (0..4)
            .map(|j| PlacedMarker {
                board: MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.10, 4 * j as u32),
                pose: marker_pose(j),
            })
            .collect(),
    };
    let t_world_cab = Isometry3::translation(CAB[0], CAB[1], CAB[2]);
    for f in 0..frames {
        for (i, name) in ["left", "right"].iter().enumerate() {
            let pose = t_world_cab * t_cab_camera(i);
            let image = render(
                &model(),
                &pose,
                &scene,
                &RenderSettings::outdoor(40 + 2 * f + i as u64),
            )
            .unwrap()
            .image;
            std::fs::create_dir_all(dir.join(name)).unwrap();
            image
                .save(dir.join(name).join(format!("{f:06}.png")))
                .unwrap();
        }
    }
}

fn calibrate(dir: &Path, site_path: &Path, out: &Path) -> std::process::Output {
    digsight(&[
        "calibrate",
        "cluster",
        "--config",
        site_path.to_str().unwrap(),
        "--frames",
        dir.join("frames").to_str().unwrap(),
        "--reference",
        "left",
        "--out",
        out.to_str().unwrap(),
    ])
}

#[test]
fn calibrates_the_right_camera_relative_to_the_left_from_surveyed_markers() {
    let dir = tempfile::tempdir().unwrap();
    render_frames(&dir.path().join("frames"), 3);
    let guess = "pose = { translation = [0.5, 0.0, 0.0], look_at = [1.0, 7.0, -1.0] }";
    let site_path = dir.path().join("site.toml");
    std::fs::write(&site_path, site(guess)).unwrap();
    let out = dir.path().join("cluster.json");
    let run = calibrate(dir.path(), &site_path, &out);
    println!("{}{}", stdout(&run), stderr(&run));
    assert!(run.status.success());

    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(file["kind"], "cluster");
    assert_eq!(file["reference"], "left");
    let right = file["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "right")
        .unwrap();
    let t: Vec<f64> =
        serde_json::from_value(right["pose_in_reference"]["translation"].clone()).unwrap();
    let q: Vec<f64> =
        serde_json::from_value(right["pose_in_reference"]["quaternion"].clone()).unwrap();
    let estimate = Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
    );
    let rows: Vec<Vec<f64>> = serde_json::from_value(right["covariance"].clone()).unwrap();
    let covariance = Matrix6::from_fn(|r, c| rows[r][c]);
    let truth = t_cab_camera(0).inverse() * t_cab_camera(1);
    // The left error of the estimate, in the covariance's convention: T_true = exp(δ)·T_est.
    let delta = digsight_network::log_se3(&(truth * estimate.inverse()));
    let rotation_deg = Vector6::from(delta).fixed_rows::<3>(0).norm().to_degrees();
    let translation_mm = (truth.translation.vector - estimate.translation.vector).norm() * 1e3;
    let nees = (delta.transpose() * covariance.try_inverse().unwrap() * delta)[0];
    println!("right in left: {translation_mm:.2} mm, {rotation_deg:.4}°, NEES {nees:.2}");
    assert!(translation_mm < 5.0 && rotation_deg < 0.1);
    assert!(
        nees < 20.06,
        "the truth outside the reported 3σ: NEES {nees:.2}"
    );

    // The calibrated pose in use: the site reads it from the file.
    let calibrated = dir.path().join("site-calibrated.toml");
    std::fs::write(&calibrated, site("pose_from = \"cluster.json\"")).unwrap();
    let predicted = digsight(&["predict", "--config", calibrated.to_str().unwrap()]);
    assert!(predicted.status.success(), "{}", stderr(&predicted));
    assert!(stdout(&predicted).contains("Where the uncertainty comes from"));
}

#[test]
fn a_reference_that_is_not_a_camera_and_a_camera_that_sees_nothing_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    render_frames(&frames, 1);
    let site_path = dir.path().join("site.toml");
    let guess = "pose = { translation = [0.5, 0.0, 0.0], look_at = [1.0, 7.0, -1.0] }";
    std::fs::write(&site_path, site(guess)).unwrap();
    let out = dir.path().join("cluster.json");
    let run = digsight(&[
        "calibrate",
        "cluster",
        "--config",
        site_path.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
        "--reference",
        "middle",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!run.status.success());
    assert!(stderr(&run).contains("\"middle\"") && stderr(&run).contains("left, right"));
    // The right camera's images replaced by blank ones: it sees no marker.
    let blank = image::GrayImage::from_pixel(1280, 960, image::Luma([128]));
    blank.save(frames.join("right").join("000000.png")).unwrap();
    let run = calibrate(dir.path(), &site_path, &out);
    assert!(!run.status.success());
    assert!(stderr(&run).contains("right"), "{}", stderr(&run));
    assert!(!out.exists());
}
