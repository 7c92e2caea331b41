//! What every end-to-end test of the binary needs.
#![allow(dead_code)]

pub mod server;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the real `digsight` binary to completion.
pub fn digsight(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_digsight"))
        .args(args)
        .output()
        .expect("the binary starts")
}

pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The sample site of the prototype's layout A.
pub fn prototype_a_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/prototype-a.toml")
}

/// The sample site of the prototype's layout B.
pub fn prototype_b_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/prototype-b.toml")
}

/// The prototype's cameras (config/prototype-b.toml): the bench camera's and the stick camera's
/// eyes in the world, and the benchmark board's centre.
pub const BENCH_EYE: [f64; 3] = [0.0, 0.0, 2.5];
pub const STICK_EYE: [f64; 3] = [0.3, 0.0, 2.5];
const BENCHMARK_CENTRE: [f64; 3] = [-1.5, 4.75, 1.0];
const STICK_TARGET: [f64; 3] = [0.5, 8.5, 1.15];

/// Renders frame `n` of layout B as config/prototype-b.toml describes it — the 2×2 benchmark
/// and the single stick tag (id 10, 0.46 m) at `t_world_stick_marker` — for both cameras, as
/// `DIR/<camera>/<n>.png`, with outdoor effects seeded by `seed`.
pub fn render_prototype_frame(
    dir: &Path,
    n: u64,
    t_world_stick_marker: &nalgebra::Isometry3<f64>,
    seed: u64,
) {
    use digsight_vision::{MarkerBoard, TagFamily};
    let benchmark = (
        MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.10, 0),
        BENCHMARK_CENTRE,
    );
    render_layout_frame(dir, n, benchmark, t_world_stick_marker, seed, |_, r| {
        r.image.clone()
    });
}

/// Layout A's benchmark (config/prototype-a.toml): one tag36h11 tag, id 0, 0.46 m.
pub const BENCHMARK_A_CENTRE: [f64; 3] = [-2.4, 7.6, 1.0];

/// Renders frame `n` of a prototype layout — `benchmark` (board, centre) facing the bench
/// camera, which looks at its centre, and the stick tag (id 10, 0.46 m) at
/// `t_world_stick_marker` — for both cameras as `DIR/<camera>/<n>.png`, with outdoor effects
/// seeded by `seed`; `tamper` may change each camera's image before it is written.
pub fn render_layout_frame(
    dir: &Path,
    n: u64,
    benchmark: (digsight_vision::MarkerBoard, [f64; 3]),
    t_world_stick_marker: &nalgebra::Isometry3<f64>,
    seed: u64,
    tamper: impl Fn(&str, &digsight_vision::render::Rendered) -> image::GrayImage,
) {
    use digsight_vision::render::placement::{facing, look_at};
    use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
    use digsight_vision::{CameraModel, MarkerBoard, TagFamily};
    use nalgebra::Point3;

    let camera = CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5);
    let bench_eye = Point3::from(BENCH_EYE);
    let bench_centre = Point3::from(benchmark.1);
    let scene = Scene {
        markers: vec![
            PlacedMarker {
                board: benchmark.0,
                pose: facing(bench_centre, bench_eye).unwrap(),
            },
            PlacedMarker {
                board: MarkerBoard::single(TagFamily::Tag36h11, 10, 0.46),
                pose: *t_world_stick_marker,
            },
        ],
    };
    let views = [
        ("bench", look_at(bench_eye, bench_centre).unwrap()),
        (
            "stick",
            look_at(Point3::from(STICK_EYE), Point3::from(STICK_TARGET)).unwrap(),
        ),
    ];
    for (name, pose) in views {
        let settings = RenderSettings::outdoor(seed * 2 + (name == "stick") as u64);
        let r = render(&camera, &pose, &scene, &settings).unwrap();
        std::fs::create_dir_all(dir.join(name)).unwrap();
        tamper(name, &r)
            .save(dir.join(name).join(format!("{n:06}.png")))
            .unwrap();
    }
}

/// A pose as calibration files write it.
pub fn pose_json(t: &nalgebra::Isometry3<f64>) -> String {
    let v = t.translation.vector;
    let q = t.rotation.quaternion();
    format!(
        "{{\"translation\": [{}, {}, {}], \"quaternion\": [{}, {}, {}, {}]}}",
        v.x, v.y, v.z, q.w, q.i, q.j, q.k
    )
}

/// A diagonal covariance with these 1σ, as calibration files write it (rows).
pub fn diagonal_json(sigma: &[f64]) -> String {
    let rows: Vec<String> = (0..sigma.len())
        .map(|r| {
            let row: Vec<String> = (0..sigma.len())
                .map(|c| {
                    if r == c {
                        format!("{:e}", sigma[r] * sigma[r])
                    } else {
                        "0.0".into()
                    }
                })
                .collect();
            format!("[{}]", row.join(", "))
        })
        .collect();
    format!("[{}]", rows.join(", "))
}
