//! `digsight calibrate stick` end to end: rendered frames of layout B (config/prototype-b.toml)
//! with the stick marker at six machine positions around 6 m, total-station shots of the pin and
//! the teeth computed from the truth with 3 mm noise, potentiometer readings from a known curve;
//! the written stick file must place the pin and the teeth where they are.

mod common;

use common::*;

use std::path::Path;

use digsight_vision::render::placement::{facing, turned};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// The pin centre in the marker frame (x right, y down, z into the board): below the marker.
const PIN: Vector3<f64> = Vector3::new(0.05, 1.8, 0.2);
/// Teeth: 1.4 m from the pin, the outer ones 0.5 m either side along the pin axis (marker x).
const TEETH_RADIUS: f64 = 1.4;
const HALF_WIDTH: f64 = 0.5;
const SHOT_SIGMA: f64 = 0.003;

/// Tooth k (left, centre, right) in the marker frame at bucket angle θ about the pin axis.
fn tooth(k: usize, theta: f64) -> Vector3<f64> {
    let x = [-HALF_WIDTH, 0.0, HALF_WIDTH][k];
    PIN + Vector3::new(x, TEETH_RADIUS * theta.cos(), TEETH_RADIUS * theta.sin())
}

/// The stick marker's world pose at position i: around 6 m, turned and tilted a little.
fn marker_pose(i: usize) -> Isometry3<f64> {
    let f = i as f64;
    let centre = Point3::new(
        0.3 + 0.25 * (f * 1.7).sin(),
        6.0 + 0.3 * f,
        1.4 + 0.1 * (f * 2.3).cos(),
    );
    turned(
        &facing(centre, Point3::from(STICK_EYE)).unwrap(),
        (12.0 * (f * 1.1).sin()).to_radians(),
        (10.0 * (f * 0.7).cos()).to_radians(),
    )
}

fn theta(i: usize) -> f64 {
    (-45.0 + 18.0 * i as f64).to_radians()
}

/// The potentiometer's reading (m of stroke) at bucket angle θ: a smooth, monotonic curve.
fn reading(theta: f64) -> f64 {
    0.8 + 0.25 * theta + 0.03 * theta * theta
}

fn render_position(dir: &Path, i: usize) {
    render_prototype_frame(dir, i as u64, &marker_pose(i), 50 + i as u64);
}

fn shot(rng: &mut StdRng, p: Point3<f64>) -> String {
    let mut n = || {
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random();
        SHOT_SIGMA * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    format!("[{:.5}, {:.5}, {:.5}]", p.x + n(), p.y + n(), p.z + n())
}

const POSITIONS: usize = 6;

/// Renders the frames and writes sensors.jsonl and the survey; returns the survey's path.
fn session(dir: &Path) -> std::path::PathBuf {
    let frames = dir.join("frames");
    let mut sensors = String::new();
    let mut survey = format!("sigma_m = {SHOT_SIGMA}\n");
    let mut rng = StdRng::seed_from_u64(7);
    for i in 0..POSITIONS {
        render_position(&frames, i);
        sensors += &format!(
            "{{\"frame\": {i}, \"bucket_stroke_m\": {:.6}}}\n",
            reading(theta(i))
        );
        let t = marker_pose(i);
        let world = |v: Vector3<f64>| t * Point3::from(v);
        survey += &format!(
            "\n[[positions]]\nframe = {i}\npin = {}\nteeth_left = {}\nteeth_centre = {}\nteeth_right = {}\n",
            shot(&mut rng, world(PIN)),
            shot(&mut rng, world(tooth(0, theta(i)))),
            shot(&mut rng, world(tooth(1, theta(i)))),
            shot(&mut rng, world(tooth(2, theta(i)))),
        );
    }
    std::fs::write(frames.join("sensors.jsonl"), sensors).unwrap();
    let path = dir.join("survey.toml");
    std::fs::write(&path, survey).unwrap();
    path
}

fn pose_of(v: &serde_json::Value) -> Isometry3<f64> {
    let t: Vec<f64> = serde_json::from_value(v["translation"].clone()).unwrap();
    let q: Vec<f64> = serde_json::from_value(v["quaternion"].clone()).unwrap();
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
    )
}

fn point_of(v: &serde_json::Value) -> Vector3<f64> {
    let p: Vec<f64> = serde_json::from_value(v["position"].clone()).unwrap();
    Vector3::new(p[0], p[1], p[2])
}

#[test]
fn calibrates_the_pin_and_the_teeth_from_rendered_frames_and_shots() {
    let dir = tempfile::tempdir().unwrap();
    let survey = session(dir.path());
    let out = dir.path().join("stick.json");
    let run = digsight(&[
        "calibrate",
        "stick",
        "--config",
        prototype_b_config().to_str().unwrap(),
        "--frames",
        dir.path().join("frames").to_str().unwrap(),
        "--survey",
        survey.to_str().unwrap(),
        "--marker",
        "stick-marker",
        "--out",
        out.to_str().unwrap(),
    ]);
    println!("{}{}", stdout(&run), stderr(&run));
    assert!(run.status.success());
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(file["kind"], "stick");
    assert_eq!(file["marker"], "stick-marker");
    // The pin centre in the marker frame is T_pin_marker⁻¹'s translation.
    let t_marker_pin = pose_of(&file["marker_in_pin"]).inverse();
    let pin_error = (t_marker_pin.translation.vector - PIN).norm();
    // The pin axis (pin z) is the marker's x, oriented from the left tooth to the right one.
    let axis = t_marker_pin.rotation * Vector3::z();
    let axis_error = axis.angle(&Vector3::x()).to_degrees();
    let teeth = &file["teeth"];
    let (left, centre, right) = (
        point_of(&teeth["left"]),
        point_of(&teeth["centre"]),
        point_of(&teeth["right"]),
    );
    println!(
        "pin error {:.1} mm, axis error {axis_error:.3}°, centre tooth radius {:.4} m, width {:.4} m",
        pin_error * 1e3,
        centre.x,
        right.z - left.z
    );
    // The reported 1σ is 1.4–2.0 mm per axis: 8 mm is about 4σ, tight enough to catch a
    // frame or sign error (centimetres), loose enough for the rendered noise.
    assert!(pin_error < 0.008, "pin {:.1} mm off", pin_error * 1e3);
    assert!(axis_error < 1.0, "axis {axis_error:.3}° off");
    assert!(
        (centre.x - TEETH_RADIUS).abs() < 0.015,
        "centre tooth at {centre}"
    );
    assert!(
        (right.z - left.z - 2.0 * HALF_WIDTH).abs() < 0.015,
        "{left} {right}"
    );
    let pot = &file["potentiometer"];
    assert_eq!(pot["coefficients"].as_array().unwrap().len(), 3);
    assert!(pot["residual_rms_rad"].as_f64().unwrap() < 0.01);
}

#[test]
fn a_survey_position_without_its_frame_is_named_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    render_position(&frames, 0);
    let survey = dir.path().join("survey.toml");
    std::fs::write(
        &survey,
        "sigma_m = 0.003\n[[positions]]\nframe = 0\nteeth_centre = [0.3, 7.0, 0.5]\n\
         [[positions]]\nframe = 42\nteeth_centre = [0.3, 7.0, 0.5]\n",
    )
    .unwrap();
    let out = dir.path().join("stick.json");
    let run = digsight(&[
        "calibrate",
        "stick",
        "--config",
        prototype_b_config().to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
        "--survey",
        survey.to_str().unwrap(),
        "--marker",
        "stick-marker",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!run.status.success());
    let e = stderr(&run);
    assert!(
        e.contains("survey.toml") && e.contains("positions[1]") && e.contains("frame 42"),
        "{e}"
    );
    assert!(!out.exists());
}
