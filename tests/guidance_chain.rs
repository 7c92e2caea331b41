//! The whole chain through the real binary: rendered frames of the prototype geometry (layout B,
//! config/prototype-b.toml's cameras and benchmark) → AprilTag detection → edge refinement → the
//! network → the bucket's kinematics (stick calibration file, potentiometer reading with noise)
//! → cut/fill against a straight trench. Over a Monte Carlo run the true cut/fill of every tooth
//! must lie within the reported 3σ in at least 99 % of the cases.
//!
//! The truth: the stick marker turned and tilted towards the stick camera at 6–9 m (a face-on
//! single tag at range is ambiguous in orientation; README, "Figures"); the bucket pin 1.8 m
//! below the marker, its axis along the marker's x; teeth 1.4 m from the pin, 0.5 m either side;
//! the bucket angle from the reading by the calibration file's own polynomial.

mod common;

use common::*;

use std::path::Path;

use digsight_vision::render::placement::{facing, turned};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const FRAMES: u64 = 120;
/// Teeth in the bucket frame (x from the pin to the teeth, z along the pin axis).
const TEETH: [[f64; 3]; 3] = [[1.4, 0.0, -0.5], [1.4, 0.0, 0.0], [1.4, 0.0, 0.5]];
/// The potentiometer map: θ = 0.5 t + 0.05 t², t = (reading − 0.8) / 0.3.
const COEFFICIENTS: [f64; 3] = [0.0, 0.5, 0.05];
const READING_RANGE: [f64; 2] = [0.5, 1.1];
const READING_SIGMA: f64 = 0.0005;
/// The trench: along +y from (0.5, 3.0), bottom at −2.0 m falling 1 %.
const TRENCH_START_Y: f64 = 3.0;
const TRENCH_START_Z: f64 = -2.0;
const TRENCH_GRADE: f64 = -0.01;

fn angle(reading: f64) -> f64 {
    let t = (reading - 0.8) / 0.3;
    COEFFICIENTS[0] + COEFFICIENTS[1] * t + COEFFICIENTS[2] * t * t
}

fn design_z(y: f64) -> f64 {
    TRENCH_START_Z + TRENCH_GRADE * (y - TRENCH_START_Y)
}

/// `T_marker_pin`: the pin 1.8 m below the marker's centre (marker y is down), a little behind
/// it; pin z (the axis) along marker x, pin x along marker y (down), pin y = z × x.
fn t_marker_pin() -> Isometry3<f64> {
    let x = Vector3::y();
    let z = Vector3::x();
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::new(0.0, 1.8, 0.2),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

struct Truth {
    t_world_marker: Isometry3<f64>,
    reading: f64,
}

impl Truth {
    fn teeth(&self) -> [Point3<f64>; 3] {
        let t_world_pin = self.t_world_marker * t_marker_pin();
        let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle(self.reading));
        TEETH.map(|t| t_world_pin * (rz * Point3::from(t)))
    }
}

fn draw(rng: &mut StdRng) -> Truth {
    let centre = Point3::new(
        rng.random_range(0.3..0.7),
        rng.random_range(6.0..9.0),
        rng.random_range(0.9..1.2),
    );
    let t_world_marker = turned(
        &facing(centre, Point3::from(STICK_EYE)).unwrap(),
        rng.random_range(15.0f64..30.0).to_radians(),
        rng.random_range(10.0f64..20.0).to_radians(),
    );
    Truth {
        t_world_marker,
        reading: rng.random_range(0.6..1.0),
    }
}

fn render_frame(dir: &Path, n: u64, truth: &Truth) {
    render_prototype_frame(dir, n, &truth.t_world_marker, 500 + n);
}

fn stick_file() -> String {
    let tooth = |t: [f64; 3]| {
        format!(
            "{{\"position\": [{}, {}, {}], \"covariance\": {}}}",
            t[0],
            t[1],
            t[2],
            diagonal_json(&[0.001; 3])
        )
    };
    format!(
        r#"{{"kind": "stick", "format_version": 1, "marker": "stick-marker",
  "marker_in_pin": {}, "covariance": {},
  "teeth": {{"left": {}, "centre": {}, "right": {}}},
  "potentiometer": {{"coefficients": [{}, {}, {}], "reading_range": [{}, {}], "residual_rms_rad": 0.001}},
  "rms_mm": 2.0, "positions": 8, "rejected_shots": [],
  "created": "2026-12-13T12:00:00Z", "digsight_version": "test"}}"#,
        pose_json(&t_marker_pin().inverse()),
        diagonal_json(&[1e-4, 1e-4, 1e-4, 0.001, 0.001, 0.001]),
        tooth(TEETH[0]),
        tooth(TEETH[1]),
        tooth(TEETH[2]),
        COEFFICIENTS[0],
        COEFFICIENTS[1],
        COEFFICIENTS[2],
        READING_RANGE[0],
        READING_RANGE[1],
    )
}

fn trench_file() -> String {
    let end_y = 20.0;
    format!(
        r#"{{"kind": "trench", "format_version": 1, "name": "test trench",
  "alignment": [[0.5, {TRENCH_START_Y}], [0.5, {end_y}]], "start_station": 0.0,
  "profile": [{{"station": 0.0, "elevation": {TRENCH_START_Z}}}, {{"station": {}, "elevation": {}}}],
  "bottom_width": 3.0, "side_slopes": {{"left": 1.0, "right": 1.0}},
  "tolerance": {{"above": 0.03, "below": 0.03}}}}"#,
        end_y - TRENCH_START_Y,
        design_z(end_y)
    )
}

/// config/prototype-b.toml with the stick marker placed by the stick file and the bucket and
/// the design added.
fn site(dir: &Path) -> std::path::PathBuf {
    let prototype = std::fs::read_to_string(prototype_b_config()).unwrap();
    let marker = prototype.find("name = \"stick-marker\"").unwrap();
    let pose = marker + prototype[marker..].find("pose = ").unwrap();
    let end = pose + prototype[pose..].find('\n').unwrap();
    let mut site = format!(
        "{}pose_from = \"stick.json\"{}",
        &prototype[..pose],
        &prototype[end..]
    );
    site += "\n[bucket]\nbody = \"dipper\"\ncalibration = \"stick.json\"\n";
    site += &format!("potentiometer_sigma = {READING_SIGMA}\n");
    site += "\n[guidance]\ndesign = \"trench.json\"\n";
    let path = dir.join("site.toml");
    std::fs::write(&path, site).unwrap();
    std::fs::write(dir.join("stick.json"), stick_file()).unwrap();
    std::fs::write(dir.join("trench.json"), trench_file()).unwrap();
    path
}

#[test]
fn true_cut_fill_lies_within_the_reported_three_sigma() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    let mut rng = StdRng::seed_from_u64(2026);
    let truths: Vec<Truth> = (0..FRAMES).map(|_| draw(&mut rng)).collect();
    std::thread::scope(|s| {
        for chunk in truths.chunks(FRAMES as usize / 2).enumerate() {
            let frames = &frames;
            s.spawn(move || {
                for (k, truth) in chunk.1.iter().enumerate() {
                    let n = (chunk.0 * (FRAMES as usize / 2) + k) as u64;
                    render_frame(frames, n, truth);
                }
            });
        }
    });
    let mut sensors = String::new();
    for (n, truth) in truths.iter().enumerate() {
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random();
        let noise = READING_SIGMA * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        sensors += &format!(
            "{{\"frame\": {n}, \"bucket_stroke_m\": {:.7}}}\n",
            truth.reading + noise
        );
    }
    std::fs::write(frames.join("sensors.jsonl"), sensors).unwrap();
    let site = site(dir.path());
    let out = dir.path().join("estimate.jsonl");
    let run = digsight(&[
        "estimate",
        "--config",
        site.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", stderr(&run));

    let (mut checks, mut misses, mut fixes) = (0usize, 0usize, 0usize);
    let mut worst: f64 = 0.0;
    let mut sigma_sum = 0.0;
    for line in std::fs::read_to_string(&out).unwrap().lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let n = v["frame"].as_u64().unwrap() as usize;
        let fix = &v["fix"];
        let Some(cut_fill) = fix["cut_fill"].as_array() else {
            continue;
        };
        if cut_fill.is_empty() {
            continue;
        }
        fixes += 1;
        let teeth = truths[n].teeth();
        for entry in cut_fill {
            let k = match entry["tooth"].as_str().unwrap() {
                "left" => 0,
                "centre" => 1,
                "right" => 2,
                other => panic!("tooth {other:?}"),
            };
            let truth = teeth[k].z - design_z(teeth[k].y);
            let delta = entry["delta_m"].as_f64().unwrap();
            let sigma = entry["sigma_m"].as_f64().unwrap();
            let z = (delta - truth).abs() / sigma;
            worst = worst.max(z);
            sigma_sum += sigma;
            checks += 1;
            if z > 3.0 {
                misses += 1;
            }
        }
    }
    println!(
        "{fixes} of {FRAMES} frames with a fix; {checks} teeth: {misses} outside 3σ ({:.2} %), \
         worst {worst:.2}σ, mean reported σ {:.2} cm",
        100.0 * misses as f64 / checks.max(1) as f64,
        100.0 * sigma_sum / checks.max(1) as f64
    );
    assert!(fixes as u64 >= FRAMES * 95 / 100, "only {fixes} fixes");
    assert!(
        (misses as f64) <= 0.01 * checks as f64,
        "{misses} of {checks} outside 3σ"
    );
}
