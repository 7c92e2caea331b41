//! The network estimator end to end — initialisation by graph paths, robust LM, χ² gating and
//! the covariance — on synthetic corners (true projections + seeded Gaussian noise, σ = 0.2 px,
//! so LM iterates as on real detections):
//!
//! - the prototype frame of `shared/scenes/prototype.md`, layouts A and B with the stick marker
//!   at 10 m (2 variable groups: the cab cluster and the stick marker), and the prediction of the
//!   same layout;
//! - scaling with network size: N = 2, 8, 32 cameras, each its own rigid group with an unknown
//!   pose (so N + 1 variable groups, 6(N + 1) unknowns: the dense normal equations grow as N²
//!   and their factorisation as N³), on an arc 8 m from two markers that every camera sees — a
//!   2×2 benchmark board fixed in the world and a 2×1 board on the "stick".

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use digsight_network::{Frame, Network, Pairs, PredictSettings, SolveSettings, predict, solve};
use digsight_vision::render::placement::{facing, look_at};
use digsight_vision::{MarkerBoard, TagFamily};
use nalgebra::{Isometry3, Point3};

#[path = "../tests/common/mod.rs"]
mod common;

use common::{Gaussian, Layout, Scene, SceneOptions, paper_camera, prototype};

const SIGMA: f64 = 0.2;

/// N cameras on an arc of radius 8 m (±40° about south of the markers, 2.5 m up), each its own
/// group, all looking between the benchmark board (world) and the stick board.
fn ring(n: usize) -> Scene {
    let bench_centre = Point3::new(-0.6, 8.0, 1.0);
    let stick_centre = Point3::new(0.6, 8.0, 1.2);
    let look = Point3::new(0.0, 8.0, 1.1);
    let south = Point3::new(0.0, 0.0, 1.0);
    let mut net = Network::new();
    let benchmark = net
        .add_marker(
            "benchmark",
            MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.3, 0.06, 0),
        )
        .unwrap();
    let t_bm = facing(bench_centre, south).unwrap();
    net.add_constraint(net.world(), benchmark, t_bm, None)
        .unwrap();
    let stick = net
        .add_marker(
            "stick marker",
            MarkerBoard::grid(TagFamily::Tag36h11, 1, 2, 0.3, 0.06, 10),
        )
        .unwrap();
    let t_stick = facing(stick_centre, south).unwrap();
    let mut world_pose = vec![(benchmark, t_bm), (stick, t_stick)];
    let mut pairs = Vec::new();
    let mut first = None;
    for k in 0..n {
        let angle = if n == 1 {
            0.0
        } else {
            (-40.0 + 80.0 * k as f64 / (n - 1) as f64).to_radians()
        };
        let eye = Point3::new(8.0 * angle.sin(), 8.0 - 8.0 * angle.cos(), 2.5);
        let cam = net.add_camera(&format!("cam{k}"), paper_camera()).unwrap();
        world_pose.push((cam, look_at(eye, look).unwrap()));
        pairs.push((cam, benchmark));
        pairs.push((cam, stick));
        first.get_or_insert(cam);
    }
    let first = first.expect("at least one camera");
    Scene {
        net,
        cab: first,
        bench: first,
        stick_camera: first,
        third: None,
        benchmark,
        stick_marker: stick,
        stick: None,
        world_pose,
        pairs,
    }
}

fn bench(c: &mut Criterion) {
    let settings = SolveSettings::default();
    let mut group = c.benchmark_group("network");
    for (name, layout) in [
        ("layout B, stick at 10 m", Layout::B),
        ("layout A, stick at 10 m", Layout::A),
    ] {
        let scene = prototype(SceneOptions::new(layout, 10.0));
        let frame: Frame = scene.frame(SIGMA, &mut Gaussian::new(3));
        let sol = solve(&scene.net, &frame, &settings).unwrap();
        eprintln!(
            "{name}: {} LM iterations, {} combinations, rms {:.3} px",
            sol.iterations(),
            sol.initialisation().combinations_tried(),
            sol.rms_px()
        );
        group.bench_function(format!("solve: {name}"), |b| {
            b.iter(|| solve(black_box(&scene.net), black_box(&frame), &settings).unwrap())
        });
    }
    let scene = prototype(SceneOptions::new(Layout::B, 10.0));
    let truth: Vec<(_, Isometry3<f64>)> = scene.truth();
    let predict_settings = PredictSettings {
        sigma_u_px: SIGMA,
        pairs: Pairs::Listed(scene.pairs.clone()),

        ..PredictSettings::default()
    };
    group.bench_function("predict: layout B, stick at 10 m", |b| {
        b.iter(|| predict(black_box(&scene.net), black_box(&truth), &predict_settings).unwrap())
    });
    group.finish();

    let mut group = c.benchmark_group("network scaling");
    group.sample_size(20);
    for n in [2, 8, 32] {
        let scene = ring(n);
        let frame = scene.frame(SIGMA, &mut Gaussian::new(7));
        let sol = solve(&scene.net, &frame, &settings).unwrap();
        eprintln!(
            "{n} cameras: {} observations, {} variable groups, {} LM iterations, {} combinations, \
             {} rejected",
            frame.observations().len(),
            sol.estimate().variable_count(),
            sol.iterations(),
            sol.initialisation().combinations_tried(),
            sol.rejected().len()
        );
        group.bench_function(format!("solve: {n} cameras, {} groups", n + 1), |b| {
            b.iter(|| solve(black_box(&scene.net), black_box(&frame), &settings).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
