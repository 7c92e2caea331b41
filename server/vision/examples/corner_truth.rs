//! Refined corners against the truth of a `digsight sim prototype` folder (or one another tool
//! redrew, e.g. `bench/opencv/opencv_render.py`): per camera and tag, the corners' RMS error,
//! their reported σ, the mean NEES/8 of the corner vector, the standing part's share, and the
//! mean error (the part a static scene keeps), so a renderer's bias shows beside the error model.
//!
//!     cargo run --release -p digsight-vision --example corner_truth -- FOLDER [--profile] [--per-frame]

use std::collections::BTreeMap;
use std::path::PathBuf;

use digsight_vision::image_io::load_gray;
use digsight_vision::refine::{RefineSettings, refine_detections};
use digsight_vision::{CameraModel, Detector, DetectorSettings, Distortion};
use nalgebra::{Point2, SVector};
use serde_json::Value;

#[derive(Default)]
struct Stats {
    n: usize,
    sum_sq: f64,
    var_sum: f64,
    nees: f64,
    standing_var: f64,
    mean: [f64; 8],
    lost: usize,
}

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// The JSON field `key` of `v`, or an error naming it.
fn field<'a>(v: &'a Value, key: &str) -> Result<&'a Value> {
    v.get(key)
        .ok_or_else(|| format!("missing field `{key}`").into())
}

/// `v` as a number, or an error naming what it was meant to be.
fn number(v: &Value, what: &str) -> Result<f64> {
    v.as_f64()
        .ok_or_else(|| format!("{what}: expected a number, found {v}").into())
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(folder) = args.first().map(PathBuf::from) else {
        return Err("usage: corner_truth FOLDER [--profile] [--per-frame]".into());
    };
    let profile = args.iter().any(|a| a == "--profile");
    let per_frame = args.iter().any(|a| a == "--per-frame");
    let scene: Value = serde_json::from_str(&std::fs::read_to_string(folder.join("scene.json"))?)?;
    let truth = std::fs::read_to_string(folder.join("truth.jsonl"))?;
    let mut detector = Detector::new(DetectorSettings {
        quad_decimate: 2.0,
        ..DetectorSettings::default()
    })?;
    let settings = RefineSettings {
        pixel_model: !profile,
        ..RefineSettings::default()
    };
    let mut stats: BTreeMap<(String, u32), Stats> = BTreeMap::new();
    for line in truth.lines() {
        let frame: Value = serde_json::from_str(line)?;
        let index = number(field(&frame, "frame")?, "truth.jsonl frame")? as u64;
        for cam in field(&scene, "cameras")?.as_array().into_iter().flatten() {
            let name = field(cam, "name")?
                .as_str()
                .ok_or("camera name: expected a string")?
                .to_string();
            let f = |k: &str| field(cam, k).and_then(|v| number(v, k));
            let d = field(cam, "distortion")?
                .as_array()
                .into_iter()
                .flatten()
                .map(|v| number(v, "distortion"))
                .collect::<Result<Vec<f64>>>()?;
            if d.len() != 5 {
                return Err(format!(
                    "camera {name}: distortion has {} terms, expected 5",
                    d.len()
                )
                .into());
            }
            let camera = CameraModel::pinhole(
                f("width")? as u32,
                f("height")? as u32,
                f("fx")?,
                f("fy")?,
                f("cx")?,
                f("cy")?,
            )
            .with_distortion(Distortion {
                k1: d[0],
                k2: d[1],
                p1: d[2],
                p2: d[3],
                k3: d[4],
            });
            let image = load_gray(&folder.join(&name).join(format!("{index:06}.png")))?;
            let mut found = detector.detect(&image)?;
            refine_detections(&image, &camera, &mut found, &settings);
            for t in frame["corners"][&name].as_array().into_iter().flatten() {
                let id = number(field(t, "id")?, "tag id")? as u32;
                let s = stats.entry((name.clone(), id)).or_default();
                let Some(det) = found.iter().find(|d| d.id == id) else {
                    s.lost += 1;
                    continue;
                };
                let Some(cov) = det.corner_covariance else {
                    s.lost += 1;
                    continue;
                };
                let mut e = SVector::<f64, 8>::zeros();
                for (k, c) in field(t, "corners")?
                    .as_array()
                    .into_iter()
                    .flatten()
                    .enumerate()
                {
                    let p = Point2::new(number(&c[0], "corner u")?, number(&c[1], "corner v")?);
                    let d = det.corners[k] - p;
                    e[2 * k] = d.x;
                    e[2 * k + 1] = d.y;
                }
                let nees = cov
                    .try_inverse()
                    .map(|inv| (e.transpose() * inv * e)[(0, 0)])
                    .unwrap_or(f64::NAN);
                if per_frame {
                    println!(
                        "{name} frame {index} tag {id}: error {:?} NEES/8 {:.2}",
                        e.iter()
                            .map(|v| (v * 1000.0).round() / 1000.0)
                            .collect::<Vec<_>>(),
                        nees / 8.0
                    );
                }
                s.n += 1;
                s.sum_sq += e.norm_squared();
                s.var_sum += cov.trace();
                s.nees += nees;
                s.standing_var += det.corner_standing_covariance.map_or(0.0, |c| c.trace());
                for i in 0..8 {
                    s.mean[i] += e[i];
                }
            }
        }
    }
    println!(
        "{:<8} {:>4} {:>6} {:>9} {:>9} {:>9} {:>8} {:>5}  mean error per coordinate (px)",
        "camera", "tag", "n", "rms px", "σ px", "standing", "NEES/8", "lost"
    );
    for ((camera, id), s) in &stats {
        let n = s.n.max(1) as f64;
        let mean: Vec<String> = s.mean.iter().map(|m| format!("{:+.3}", m / n)).collect();
        println!(
            "{camera:<8} {id:>4} {:>6} {:>9.4} {:>9.4} {:>9.4} {:>8.2} {:>5}  {}",
            s.n,
            (s.sum_sq / (8.0 * n)).sqrt(),
            (s.var_sum / (8.0 * n)).sqrt(),
            (s.standing_var / (8.0 * n)).sqrt(),
            s.nees / (8.0 * n),
            s.lost,
            mean.join(" ")
        );
    }
    Ok(())
}
