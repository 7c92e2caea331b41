//! The paper's prototype and the better layout of `shared/scenes/prototype.md`, with variants:
//! how well the cab cluster places the stick marker's world height, for the stick at d = 2–20 m.
//!
//! Cab cluster: camera `bench` at (0, 0, 2.5) looking at the (first) benchmark's centre and
//! camera `stick` at (0.3, 0, 2.5) looking at the stick marker's centre (re-aimed for each d),
//! rigidly joined (exact calibration) in the cab body, whose frame is world-aligned at (0, 0, 2.5).
//! Stick marker: one 0.46 m tag36h11 tag, id 10, centre (0.5, d, 1.0), facing `stick`.
//! Benchmarks are surveyed in the world, exactly unless a variant says otherwise, each facing the
//! camera that sees it. Who sees what is listed per variant, not taken from the field of view:
//! `bench` also has the stick marker in its image at 20 m, which the layouts do not intend (and
//! which would make the far end look better than the cluster's design). A listed pair is kept
//! only where its board is really in view; the study says when one is not.

use anyhow::{Context, anyhow};
use digsight_network::{Network, NodeId, Pairs, PredictSettings, predict};
use digsight_vision::render::placement::{facing, look_at};
use digsight_vision::{CameraModel, MarkerBoard, TagFamily};
use nalgebra::{Isometry3, Matrix6, Point3, Vector3, Vector6};

use super::geometry::board_in_view;
use super::plot::{Plot, Series};
use super::report::Report;
use super::table::Table;

const CAB: Point3<f64> = Point3::new(0.0, 0.0, 2.5);
const BENCH_EYE: Point3<f64> = Point3::new(0.0, 0.0, 2.5);
const STICK_EYE: Point3<f64> = Point3::new(0.3, 0.0, 2.5);
/// The loop camera: a third cab camera also watching the stick marker, 0.6 m from `stick`.
const LOOP_EYE: Point3<f64> = Point3::new(-0.3, 0.0, 2.5);
/// A third cab camera for a second benchmark, between `bench` and `stick`.
const EAST_EYE: Point3<f64> = Point3::new(0.15, 0.0, 2.5);
const STICK_TAG_ID: u32 = 10;
const TAG_M: f64 = 0.46;
pub const DISTANCES_M: std::ops::RangeInclusive<u32> = 2..=20;
/// Where the cab's rotation is reported.
const ROTATION_REPORT_D_M: f64 = 10.0;

fn camera_model() -> CameraModel {
    CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5)
}

fn stick_centre(d: f64) -> Point3<f64> {
    Point3::new(0.5, d, 1.0)
}

#[derive(Debug, Clone)]
struct Benchmark {
    name: &'static str,
    board: MarkerBoard,
    centre: Point3<f64>,
    /// The cab camera that sees it and that it faces: `bench`, or a camera of its own.
    camera: &'static str,
    eye: Point3<f64>,
}

fn benchmark_a(tag_m: f64) -> Benchmark {
    Benchmark {
        name: "benchmark",
        board: MarkerBoard::single(TagFamily::Tag36h11, 0, tag_m),
        centre: Point3::new(-2.4, 7.6, 1.0),
        camera: "bench",
        eye: BENCH_EYE,
    }
}

fn board_2x2() -> MarkerBoard {
    MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, TAG_M, 0.10, 0)
}

fn benchmark_b() -> Benchmark {
    Benchmark {
        board: board_2x2(),
        centre: Point3::new(-1.5, 4.75, 1.0),
        ..benchmark_a(TAG_M)
    }
}

#[derive(Debug, Clone)]
pub struct Variant {
    /// Short name: the table column and the plot legend.
    pub column: &'static str,
    pub description: &'static str,
    benchmarks: Vec<Benchmark>,
    loop_camera: bool,
    /// Survey 1σ of every benchmark (rad, m); None = exact.
    survey: Option<(f64, f64)>,
}

pub fn variants() -> Vec<Variant> {
    let a = vec![benchmark_a(TAG_M)];
    let b = vec![benchmark_b()];
    vec![
        Variant {
            column: "A",
            description: "layout A, the paper's prototype: one 0.46 m benchmark tag (id 0) at (-2.4, 7.6, 1.0)",
            benchmarks: a.clone(),
            loop_camera: false,
            survey: None,
        },
        Variant {
            column: "A+loop",
            description: "A plus a third cab camera `loop` at (-0.3, 0, 2.5) also looking at the stick marker (a loop cab-stick-marker-loop-cab)",
            benchmarks: a.clone(),
            loop_camera: true,
            survey: None,
        },
        Variant {
            column: "A 0.8m",
            description: "A with a larger benchmark: one 0.8 m tag at A's place",
            benchmarks: vec![benchmark_a(0.8)],
            loop_camera: false,
            survey: None,
        },
        Variant {
            column: "A 2x2",
            description: "A with layout B's 2x2 board (0.46 m tags, 0.10 m gaps, ids 0-3) at A's place: the board without B's nearer position",
            benchmarks: vec![Benchmark {
                board: board_2x2(),
                ..benchmark_a(TAG_M)
            }],
            loop_camera: false,
            survey: None,
        },
        Variant {
            column: "A+2nd",
            description: "A plus a second benchmark, a 0.46 m tag (id 4) at (2.0, 6.0, 1.0) on the other side of the trench line, seen by a third cab camera `bench-east` at (0.15, 0, 2.5) looking at it (the benchmarks are 36 deg apart as seen from the cab, too far for `bench` to see both)",
            benchmarks: vec![
                benchmark_a(TAG_M),
                Benchmark {
                    name: "benchmark-east",
                    board: MarkerBoard::single(TagFamily::Tag36h11, 4, TAG_M),
                    centre: Point3::new(2.0, 6.0, 1.0),
                    camera: "bench-east",
                    eye: EAST_EYE,
                },
            ],
            loop_camera: false,
            survey: None,
        },
        Variant {
            column: "B",
            description: "layout B: a 2x2 benchmark board (0.46 m tags, 0.10 m gaps, ids 0-3) at (-1.5, 4.75, 1.0)",
            benchmarks: b.clone(),
            loop_camera: false,
            survey: None,
        },
        Variant {
            column: "B+loop",
            description: "B plus the loop camera at (-0.3, 0, 2.5)",
            benchmarks: b.clone(),
            loop_camera: true,
            survey: None,
        },
        Variant {
            column: "B surveyed",
            description: "B with the benchmark's survey uncertainty of config/prototype-b.toml (1 mm, 0.05 mrad 1σ per axis) instead of an exact survey",
            benchmarks: b,
            loop_camera: false,
            survey: Some((5e-5, 1e-3)),
        },
    ]
}

/// One prediction of a variant at one distance.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// 1σ of the stick marker centre's world height, metres; None if it is unobserved.
    pub sigma_z: Option<f64>,
    /// 1σ of the cab's rotation about world x, y, z (rad); None if the cab is unobserved.
    pub cab_rotation: Option<Vector3<f64>>,
    /// Listed (camera, marker) pairs left out because the board is not in that camera's view.
    pub not_in_view: Vec<String>,
}

/// The prediction for `variant` with the stick marker at distance `d`.
pub fn predict_variant(variant: &Variant, d: f64, sigma_u_px: f64) -> anyhow::Result<Outcome> {
    let model = camera_model();
    let t_world_cab = Isometry3::translation(CAB.x, CAB.y, CAB.z);
    let mut net = Network::new();
    let cab = net.add_body("cab")?;
    let mut cameras: Vec<(&str, NodeId, Isometry3<f64>)> = Vec::new();
    let mut add_camera = |net: &mut Network, name: &'static str, eye, target| {
        let t_world_cam = look_at(eye, target)
            .ok_or_else(|| anyhow!("camera {name} cannot look straight down"))?;
        let id = net.add_camera(name, model)?;
        net.add_constraint(cab, id, t_world_cab.inverse() * t_world_cam, None)?;
        cameras.push((name, id, t_world_cam));
        anyhow::Ok(())
    };
    let target = stick_centre(d);
    let first = variant
        .benchmarks
        .first()
        .ok_or_else(|| anyhow!("variant {} has no benchmark", variant.column))?;
    add_camera(&mut net, "bench", BENCH_EYE, first.centre)?;
    add_camera(&mut net, "stick", STICK_EYE, target)?;
    if variant.loop_camera {
        add_camera(&mut net, "loop", LOOP_EYE, target)?;
    }
    for b in &variant.benchmarks {
        if b.camera != "bench" {
            add_camera(&mut net, b.camera, b.eye, b.centre)?;
        }
    }

    let mut truth = vec![(cab, t_world_cab)];
    let mut intended: Vec<(&str, NodeId, Isometry3<f64>, MarkerBoard)> = Vec::new();
    for b in &variant.benchmarks {
        let t_world_m =
            facing(b.centre, b.eye).ok_or_else(|| anyhow!("{} cannot face its camera", b.name))?;
        let id = net.add_marker(b.name, b.board.clone())?;
        let covariance = variant.survey.map(|(rot, trans)| {
            Matrix6::from_diagonal(&Vector6::new(
                rot * rot,
                rot * rot,
                rot * rot,
                trans * trans,
                trans * trans,
                trans * trans,
            ))
        });
        net.add_constraint(net.world(), id, t_world_m, covariance)?;
        truth.push((id, t_world_m));
        intended.push((b.camera, id, t_world_m, b.board.clone()));
    }
    let stick_board = MarkerBoard::single(TagFamily::Tag36h11, STICK_TAG_ID, TAG_M);
    let t_world_sm = facing(target, STICK_EYE)
        .ok_or_else(|| anyhow!("the stick marker cannot face its camera"))?;
    let stick_marker = net.add_marker("stick-marker", stick_board.clone())?;
    truth.push((stick_marker, t_world_sm));
    intended.push(("stick", stick_marker, t_world_sm, stick_board.clone()));
    if variant.loop_camera {
        intended.push(("loop", stick_marker, t_world_sm, stick_board));
    }

    let mut pairs = Vec::new();
    let mut not_in_view = Vec::new();
    for (camera, marker, t_world_m, board) in &intended {
        let (_, cam, t_world_cam) = cameras
            .iter()
            .find(|(n, _, _)| n == camera)
            .ok_or_else(|| anyhow!("no camera {camera}"))?;
        if board_in_view(&model, &(t_world_cam.inverse() * t_world_m), board) {
            pairs.push((*cam, *marker));
        } else {
            let name = &net.node(*marker)?.name;
            not_in_view.push(format!("{camera}→{name}"));
        }
    }
    let settings = PredictSettings {
        sigma_u_px,
        pairs: Pairs::Listed(pairs),

        ..PredictSettings::default()
    };
    let prediction = predict(&net, &truth, &settings)
        .with_context(|| format!("variant {} at d = {d} m", variant.column))?;
    let sigma_z = prediction.sigma_along(stick_marker, &Point3::origin(), &Vector3::z());
    let cab_rotation = prediction
        .covariance(cab)
        .map(|c| Vector3::new(c[(0, 0)], c[(1, 1)], c[(2, 2)]).map(|v| v.max(0.0).sqrt()));
    Ok(Outcome {
        sigma_z,
        cab_rotation,
        not_in_view,
    })
}

fn cm(v: Option<f64>) -> String {
    v.map_or_else(|| "unobserved".into(), |s| format!("{:.3}", s * 100.0))
}

/// The whole study: σ_z vs d per variant, the cab's rotation, layout B's check, the plot.
pub fn run(sigma_u_px: f64) -> anyhow::Result<Report> {
    let variants = variants();
    let mut report = Report::default();
    let mut text = format!(
        "Prototype study (shared/scenes/prototype.md): cab cluster `bench` at (0, 0, 2.5) and \
         `stick` at (0.3, 0, 2.5), 1280×960, f = 1731 px, exact calibration; stick marker one \
         0.46 m tag36h11 tag (id 10) at (0.5, d, 1.0) facing `stick`, which looks at its centre. \
         Benchmarks surveyed exactly unless said. σ_u = {sigma_u_px} px. Predicted 1σ of the stick \
         marker centre's world height z, cm. Variants:\n"
    );
    for v in &variants {
        text.push_str(&format!("  {:<11} {}\n", v.column, v.description));
    }
    report.text(text);

    let mut columns = vec!["d (m)".to_string()];
    columns.extend(variants.iter().map(|v| format!("{} σz (cm)", v.column)));
    let column_refs: Vec<&str> = columns.iter().map(String::as_str).collect();
    let mut table = Table::new(
        "prototype_sigma_z",
        &format!("Stick marker world height 1σ (cm) vs distance d, σ_u = {sigma_u_px} px"),
        &column_refs,
    );
    let mut curves: Vec<Vec<(f64, f64)>> = vec![Vec::new(); variants.len()];
    let mut not_in_view: Vec<String> = Vec::new();
    for d in DISTANCES_M {
        let mut row = vec![format!("{d}")];
        for (k, v) in variants.iter().enumerate() {
            let o = predict_variant(v, d as f64, sigma_u_px)?;
            if let Some(s) = o.sigma_z {
                curves[k].push((d as f64, s * 100.0));
            }
            for p in &o.not_in_view {
                not_in_view.push(format!("{} at {d} m: {p}", v.column));
            }
            row.push(cm(o.sigma_z));
        }
        table.push(row);
    }
    report.table(table);
    if !not_in_view.is_empty() {
        report.text(format!(
            "Pairs left out because the board is not in that camera's image (the marker is then \
             seen by fewer cameras, or unobserved): {}",
            not_in_view.join("; ")
        ));
    }

    let b = variants
        .iter()
        .position(|v| v.column == "B")
        .ok_or_else(|| anyhow!("no variant B"))?;
    let show = |d: u32| {
        cm(curves[b]
            .iter()
            .find(|(x, _)| *x == d as f64)
            .map(|(_, s)| *s / 100.0))
    };
    let surveyed = variants
        .iter()
        .position(|v| v.survey.is_some())
        .ok_or_else(|| anyhow!("no surveyed variant"))?;
    let show_surveyed = |d: u32| {
        cm(curves[surveyed]
            .iter()
            .find(|(x, _)| *x == d as f64)
            .map(|(_, s)| *s / 100.0))
    };
    report.text(format!(
        "Layout B at σ_u = {sigma_u_px} px: σz = {} / {} / {} cm at 5 / 10 / 15 m with an exact \
         survey, {} / {} / {} cm with config/prototype-b.toml's survey σ. prototype.md expects \
         ≈ 0.2 / 0.9 / 1.8 cm at 0.2 px (it scales with σ_u).",
        show(5),
        show(10),
        show(15),
        show_surveyed(5),
        show_surveyed(10),
        show_surveyed(15),
    ));
    let mut rot = Table::new(
        "prototype_cab_rotation",
        &format!(
            "Cab rotation 1σ (mrad) about world x (east: pitch), y (north: roll), z (up: yaw), with \
             the stick marker at {ROTATION_REPORT_D_M} m (the stick marker does not inform it)"
        ),
        &[
            "variant",
            "about x (mrad)",
            "about y (mrad)",
            "about z (mrad)",
        ],
    );
    let mut pitch = Vec::new();
    for v in &variants {
        let o = predict_variant(v, ROTATION_REPORT_D_M, sigma_u_px)?;
        pitch.push(o.cab_rotation.map(|r| r.x));
        let cells = match o.cab_rotation {
            Some(r) => r.iter().map(|x| format!("{:.3}", x * 1e3)).collect(),
            None => vec!["unobserved".to_string(); 3],
        };
        rot.push(std::iter::once(v.column.to_string()).chain(cells).collect());
    }
    // Where each curve is lowest: the benchmark pins the cab best as a rotation about (roughly)
    // the benchmark itself — a cab turned slightly about it still sees it in the same place —
    // so a stick marker at the benchmark's range moves least in height.
    let minima: Vec<String> = variants
        .iter()
        .zip(&curves)
        .filter_map(|(v, c)| {
            let (d, s) = c.iter().min_by(|a, b| a.1.total_cmp(&b.1))?;
            Some(format!("{} {s:.3} cm at {d} m", v.column))
        })
        .collect();
    let last = *DISTANCES_M.end();
    let lever: Vec<String> = ["A", "B"]
        .iter()
        .filter_map(|name| {
            let k = variants.iter().position(|v| v.column == *name)?;
            let arm = last as f64 - variants[k].benchmarks[0].centre.y;
            let predicted = curves[k].iter().find(|(x, _)| *x == last as f64)?.1;
            Some(format!(
                "{name}: pitch 1σ {:.2} mrad × {arm:.2} m from the benchmark's range = {:.2} cm, \
                 predicted {predicted:.2} cm",
                pitch[k]? * 1e3,
                pitch[k]? * arm * 100.0
            ))
        })
        .collect();
    report.text(format!(
        "Smallest σz per variant: {}. The curves dip near the benchmark's range (A: 7.6 m, B: \
         4.75 m north) because one benchmark fixes the cab's pose best as a rotation about \
         itself: a cab turned slightly about the benchmark still sees it in the same place, and a \
         stick marker at that range moves least. Beyond it σz grows with the cab's pitch error \
         (table below) times the lever arm from that range, which only more benchmark geometry (a bigger board, a \
         second benchmark) reduces; a second camera on the stick marker (the loop) only narrows \
         the stick-side part. Check, at 20 m: {}.",
        minima.join(", "),
        lever.join("; ")
    ));
    report.table(rot);

    report.plots.push(Plot {
        name: "prototype_sigma_z".into(),
        title: format!("Stick marker world height 1σ vs distance (σ_u = {sigma_u_px} px)"),
        x_label: "stick marker distance d (m)".into(),
        y_label: "σz (cm)".into(),
        log_x: false,
        log_y: true,
        series: variants
            .iter()
            .zip(curves)
            .map(|(v, points)| Series {
                name: v.column.into(),
                points,
                dashed: v.column.contains("loop") || v.survey.is_some(),
            })
            .collect(),
    });
    Ok(report)
}
