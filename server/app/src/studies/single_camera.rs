//! The paper's single-camera single-marker study (section 3.3.2, figures 7–9), redone with our
//! prediction, and a verdict on each of its three "empirical findings".
//!
//! One camera (1280×960, f = 1731 px unless varied, σ_u in pixels), one 0.46 m tag36h11 tag. The
//! camera frame is the world here, so every position covariance is in the camera frame, as in the
//! paper. For each configuration the marker position's 3×3 covariance is predicted and split
//! into its principal 1σ values (largest first) and the direction of the largest.
//!
//! (a) random poses (seeded): is the largest direction along the line of sight c_t_m?
//! (b) distance 2–20 m on the optical axis, fronto-parallel: how do the three σ grow?
//! (c) focal length 400–3000 px at a fixed resolution and σ_u: once at a fixed distance (a longer
//!     lens at the same place), once at a fixed image size of the tag (distance ∝ f: what one
//!     gets by re-solving the *same pixels* with another focal length), because the paper's
//!     finding 3 holds only for the second.

use anyhow::{Context, anyhow};
use digsight_network::{Network, Pairs, PredictSettings, predict};
use digsight_vision::{CameraModel, MarkerBoard, TagFamily};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};

use super::fit::log_log_slope;
use super::geometry::{angle_between_lines_deg, board_in_view};
use super::plot::{Plot, Series};
use super::report::Report;
use super::rng::SplitMix64;
use super::table::Table;

pub const WIDTH: u32 = 1280;
pub const HEIGHT: u32 = 960;
pub const FOCAL_PX: f64 = 1731.0;
pub const TAG_SIZE_M: f64 = 0.46;
/// Printed with the table so that anyone can reproduce the poses.
pub const SEED: u64 = 20_140_601;
pub const RANDOM_POSES: usize = 24;
/// Random poses: distance range and the largest tilt of the tag from facing the camera squarely.
const DISTANCE_M: (f64, f64) = (2.0, 20.0);
const MAX_TILT_DEG: f64 = 60.0;
/// The fixed distance of the focal-length sweep.
const FOCAL_SWEEP_DISTANCE_M: f64 = 10.0;

fn camera(focal_px: f64) -> CameraModel {
    CameraModel::pinhole(
        WIDTH,
        HEIGHT,
        focal_px,
        focal_px,
        (WIDTH as f64 - 1.0) / 2.0,
        (HEIGHT as f64 - 1.0) / 2.0,
    )
}

fn tag() -> MarkerBoard {
    MarkerBoard::single(TagFamily::Tag36h11, 0, TAG_SIZE_M)
}

/// The predicted uncertainty of the marker's position in the camera frame.
#[derive(Debug, Clone, Copy)]
pub struct Principal {
    /// Principal 1σ, metres, largest first.
    pub sigmas: [f64; 3],
    /// Direction of the largest (unit, sign arbitrary).
    pub largest: Vector3<f64>,
}

/// Predicts the marker position's covariance for the tag at `T_camera_marker`.
pub fn principal(
    focal_px: f64,
    t_c_m: &Isometry3<f64>,
    sigma_u_px: f64,
) -> anyhow::Result<Principal> {
    let model = camera(focal_px);
    let board = tag();
    if !board_in_view(&model, t_c_m, &board) {
        return Err(anyhow!(
            "the tag at {:?} is not in view of the camera (f = {focal_px} px)",
            t_c_m.translation.vector.as_slice()
        ));
    }
    let mut net = Network::new();
    let cam = net.add_camera("camera", model)?;
    // The camera frame is the world: covariances come out in the camera frame.
    net.add_constraint(net.world(), cam, Isometry3::identity(), None)?;
    let marker = net.add_marker("tag", board)?;
    let settings = PredictSettings {
        sigma_u_px,
        pairs: Pairs::Listed(vec![(cam, marker)]),

        ..PredictSettings::default()
    };
    let prediction = predict(&net, &[(marker, *t_c_m)], &settings)?;
    let (_, cov) = prediction
        .point(marker, &Point3::origin())
        .ok_or_else(|| anyhow!("the tag is unobserved"))?;
    let eig = cov.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    Ok(Principal {
        sigmas: order.map(|k| eig.eigenvalues[k].max(0.0).sqrt()),
        largest: eig.eigenvectors.column(order[0]).into_owned(),
    })
}

/// A tag facing the camera squarely at `centre` (camera frame), turned by `roll` about its
/// normal, then tilted by `tilt` about `tilt_axis` (perpendicular to the line of sight).
fn tag_pose(
    centre: Vector3<f64>,
    tilt_axis: Option<Unit<Vector3<f64>>>,
    tilt: f64,
    roll: f64,
) -> Isometry3<f64> {
    // Facing squarely: the tag's z (into the board) along the line of sight, its y as close to
    // the camera's y (down) as that allows.
    let z = centre.normalize();
    let x = Vector3::y().cross(&z).normalize();
    let y = z.cross(&x);
    let square = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    let mut r = UnitQuaternion::from_rotation_matrix(&square)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll);
    if let Some(axis) = tilt_axis {
        r = UnitQuaternion::from_axis_angle(&axis, tilt) * r;
    }
    Isometry3::from_parts(Translation3::from(centre), r)
}

#[derive(Debug, Clone, Copy)]
pub struct RandomPose {
    pub t_c_m: Isometry3<f64>,
    pub tilt_deg: f64,
    pub principal: Principal,
    /// Angle between the largest direction and the line of sight c_t_m, degrees.
    pub angle_deg: f64,
}

/// `RANDOM_POSES` random poses, every one in view and facing the camera: the centre drawn
/// uniformly in the image and in distance, the tag tilted up to `MAX_TILT_DEG` about a random
/// axis across the line of sight and rolled at random; poses whose tag leaves the image are
/// drawn again.
pub fn random_poses(sigma_u_px: f64) -> anyhow::Result<Vec<RandomPose>> {
    let model = camera(FOCAL_PX);
    let board = tag();
    let mut rng = SplitMix64::new(SEED);
    let mut poses = Vec::new();
    let mut draws = 0;
    while poses.len() < RANDOM_POSES {
        draws += 1;
        if draws > 100 * RANDOM_POSES {
            return Err(anyhow!("could not draw enough poses in view"));
        }
        let u = rng.uniform(0.0, WIDTH as f64 - 1.0);
        let v = rng.uniform(0.0, HEIGHT as f64 - 1.0);
        let d = rng.uniform(DISTANCE_M.0, DISTANCE_M.1);
        let ray = model
            .unproject(&nalgebra::Point2::new(u, v))
            .context("unprojecting a pixel")?;
        let centre = ray.normalize() * d;
        let tilt = rng.uniform(0.0, MAX_TILT_DEG).to_radians();
        let heading = rng.uniform(0.0, std::f64::consts::TAU);
        let roll = rng.uniform(0.0, std::f64::consts::TAU);
        // An axis across the line of sight, at angle `heading` about it.
        let los = centre.normalize();
        let across = Vector3::y().cross(&los).normalize();
        let axis = UnitQuaternion::from_axis_angle(&Unit::new_normalize(los), heading) * across;
        let t_c_m = tag_pose(centre, Some(Unit::new_normalize(axis)), tilt, roll);
        if !board_in_view(&model, &t_c_m, &board) {
            continue;
        }
        let principal = principal(FOCAL_PX, &t_c_m, sigma_u_px)?;
        let angle_deg = angle_between_lines_deg(&principal.largest, &centre)
            .ok_or_else(|| anyhow!("a zero line of sight"))?;
        poses.push(RandomPose {
            t_c_m,
            tilt_deg: tilt.to_degrees(),
            principal,
            angle_deg,
        });
    }
    Ok(poses)
}

/// (x, principal σ) along a sweep.
type Sweep = Vec<(f64, Principal)>;

/// The tag on the optical axis, facing the camera squarely, at 2, 3, …, 20 m.
pub fn distance_sweep(sigma_u_px: f64) -> anyhow::Result<Sweep> {
    (2..=20)
        .map(|d| {
            let d = d as f64;
            let pose = tag_pose(Vector3::new(0.0, 0.0, d), None, 0.0, 0.0);
            Ok((d, principal(FOCAL_PX, &pose, sigma_u_px)?))
        })
        .collect()
}

/// Focal lengths 400, 600, …, 3000 px at a fixed 1280×960 and σ_u; the tag on the axis at
/// `distance(f)`.
pub fn focal_sweep(sigma_u_px: f64, distance: impl Fn(f64) -> f64) -> anyhow::Result<Sweep> {
    (0..=13)
        .map(|i| {
            let f = 400.0 + 200.0 * i as f64;
            let pose = tag_pose(Vector3::new(0.0, 0.0, distance(f)), None, 0.0, 0.0);
            Ok((f, principal(f, &pose, sigma_u_px)?))
        })
        .collect()
}

/// Exponents of the three principal σ along a sweep (largest first).
pub fn exponents(sweep: &Sweep) -> [f64; 3] {
    [0, 1, 2].map(|k| {
        let pts: Vec<(f64, f64)> = sweep.iter().map(|(x, p)| (*x, p.sigmas[k])).collect();
        log_log_slope(&pts).unwrap_or(f64::NAN)
    })
}

/// Two decimals, without the "-0.00" of a tiny negative slope.
fn two(v: f64) -> String {
    let r = (v * 100.0).round() / 100.0;
    format!("{:.2}", if r == 0.0 { 0.0 } else { r })
}

fn mm(v: f64) -> String {
    format!("{:.3}", v * 1e3)
}

fn sweep_table(name: &str, title: &str, x: &str, sweep: &Sweep, extra: Option<&Sweep>) -> Table {
    let mut columns = vec![x, "σ1 largest (mm)", "σ2 (mm)", "σ3 (mm)"];
    if extra.is_some() {
        columns.extend([
            "d (m) at fixed image size",
            "σ1 (mm) fixed image",
            "σ2 (mm) fixed image",
            "σ3 (mm) fixed image",
        ]);
    }
    let mut t = Table::new(name, title, &columns);
    for (i, (x, p)) in sweep.iter().enumerate() {
        let mut row = vec![
            format!("{x}"),
            mm(p.sigmas[0]),
            mm(p.sigmas[1]),
            mm(p.sigmas[2]),
        ];
        if let Some(e) = extra {
            let (f, q) = &e[i];
            row.extend([
                format!("{:.2}", FOCAL_SWEEP_DISTANCE_M * f / FOCAL_PX),
                mm(q.sigmas[0]),
                mm(q.sigmas[1]),
                mm(q.sigmas[2]),
            ]);
        }
        t.push(row);
    }
    t
}

fn series(name: &str, sweep: &Sweep, k: usize, dashed: bool) -> Series {
    Series {
        name: name.into(),
        points: sweep.iter().map(|(x, p)| (*x, p.sigmas[k] * 1e3)).collect(),
        dashed,
    }
}

/// The whole study: tables, plots and the verdict.
pub fn run(sigma_u_px: f64) -> anyhow::Result<Report> {
    let mut report = Report::default();
    report.text(format!(
        "Single-camera study (paper 3.3.2): one camera {WIDTH}×{HEIGHT}, f = {FOCAL_PX} px unless \
         varied, one {TAG_SIZE_M} m tag36h11 tag, σ_u = {sigma_u_px} px. Positions are the tag \
         centre's, in the camera frame (x right, y down, z forward); σ are the 1σ principal \
         values of its predicted 3×3 covariance, largest first."
    ));

    let poses = random_poses(sigma_u_px)?;
    let mut t = Table::new(
        "single_camera_poses",
        &format!(
            "(a) {RANDOM_POSES} random poses (seed {SEED}; distance {}–{} m, tilt ≤ {MAX_TILT_DEG}°, \
             tag in view and facing the camera): largest uncertainty vs line of sight",
            DISTANCE_M.0, DISTANCE_M.1
        ),
        &[
            "pose",
            "x (m)",
            "y (m)",
            "z (m)",
            "distance (m)",
            "tilt (deg)",
            "σ1 (mm)",
            "σ2 (mm)",
            "σ3 (mm)",
            "angle to line of sight (deg)",
        ],
    );
    for (i, p) in poses.iter().enumerate() {
        let c = p.t_c_m.translation.vector;
        t.push(vec![
            format!("{}", i + 1),
            format!("{:.2}", c.x),
            format!("{:.2}", c.y),
            format!("{:.2}", c.z),
            format!("{:.2}", c.norm()),
            format!("{:.1}", p.tilt_deg),
            mm(p.principal.sigmas[0]),
            mm(p.principal.sigmas[1]),
            mm(p.principal.sigmas[2]),
            format!("{:.2}", p.angle_deg),
        ]);
    }
    report.table(t);
    let max_angle = poses.iter().map(|p| p.angle_deg).fold(0.0, f64::max);
    let mean_angle = poses.iter().map(|p| p.angle_deg).sum::<f64>() / poses.len() as f64;
    let ratio_min = poses
        .iter()
        .map(|p| p.principal.sigmas[0] / p.principal.sigmas[1])
        .fold(f64::INFINITY, f64::min);

    let by_distance = distance_sweep(sigma_u_px)?;
    report.table(sweep_table(
        "single_camera_distance",
        "(b) tag on the optical axis, facing the camera squarely: principal σ vs distance",
        "distance (m)",
        &by_distance,
        None,
    ));
    let ed = exponents(&by_distance);
    report.text(format!(
        "distance exponents (log-log slope, 2–20 m): σ1 {}, σ2 {}, σ3 {}",
        two(ed[0]),
        two(ed[1]),
        two(ed[2])
    ));

    let fixed_d = focal_sweep(sigma_u_px, |_| FOCAL_SWEEP_DISTANCE_M)?;
    let fixed_image = focal_sweep(sigma_u_px, |f| FOCAL_SWEEP_DISTANCE_M * f / FOCAL_PX)?;
    report.table(sweep_table(
        "single_camera_focal",
        &format!(
            "(c) focal length at {WIDTH}×{HEIGHT} and σ_u = {sigma_u_px} px: tag on the axis at \
             {FOCAL_SWEEP_DISTANCE_M} m, and at the distance that keeps its image size fixed \
             ({:.0} px wide, as at {FOCAL_SWEEP_DISTANCE_M} m with f = {FOCAL_PX} px)",
            TAG_SIZE_M * FOCAL_PX / FOCAL_SWEEP_DISTANCE_M
        ),
        "f (px)",
        &fixed_d,
        Some(&fixed_image),
    ));
    let ef = exponents(&fixed_d);
    let ei = exponents(&fixed_image);
    report.text(format!(
        "focal-length exponents (400–3000 px): at a fixed distance σ1 {}, σ2 {}, σ3 {}; at a \
         fixed image size σ1 {}, σ2 {}, σ3 {}",
        two(ef[0]),
        two(ef[1]),
        two(ef[2]),
        two(ei[0]),
        two(ei[1]),
        two(ei[2])
    ));

    report.text(verdict(
        max_angle,
        mean_angle,
        ratio_min,
        &by_distance,
        ed,
        ef,
        ei,
    ));

    report.plots.push(Plot {
        name: "single_camera_distance".into(),
        title: format!(
            "Single camera: tag position 1σ vs distance (f = {FOCAL_PX} px, σ_u = {sigma_u_px} px)"
        ),
        x_label: "distance (m)".into(),
        y_label: "1σ (mm)".into(),
        log_x: true,
        log_y: true,
        series: vec![
            series(
                &format!("σ1 largest (slope {})", two(ed[0])),
                &by_distance,
                0,
                false,
            ),
            series(
                &format!("σ2 (slope {})", two(ed[1])),
                &by_distance,
                1,
                false,
            ),
            series(
                &format!("σ3 (slope {})", two(ed[2])),
                &by_distance,
                2,
                false,
            ),
        ],
    });
    report.plots.push(Plot {
        name: "single_camera_focal".into(),
        title: format!("Single camera: tag position 1σ vs focal length (σ_u = {sigma_u_px} px)"),
        x_label: "focal length (px)".into(),
        y_label: "1σ (mm)".into(),
        log_x: true,
        log_y: true,
        series: vec![
            series(
                &format!("σ1, d = {FOCAL_SWEEP_DISTANCE_M} m (slope {})", two(ef[0])),
                &fixed_d,
                0,
                false,
            ),
            series(
                &format!("σ2, d = {FOCAL_SWEEP_DISTANCE_M} m (slope {})", two(ef[1])),
                &fixed_d,
                1,
                false,
            ),
            series(
                &format!("σ3, d = {FOCAL_SWEEP_DISTANCE_M} m (slope {})", two(ef[2])),
                &fixed_d,
                2,
                false,
            ),
            series(
                &format!("σ1, fixed image size (slope {})", two(ei[0])),
                &fixed_image,
                0,
                true,
            ),
            series(
                &format!("σ2, fixed image size (slope {})", two(ei[1])),
                &fixed_image,
                1,
                true,
            ),
            series(
                &format!("σ3, fixed image size (slope {})", two(ei[2])),
                &fixed_image,
                2,
                true,
            ),
        ],
    });
    Ok(report)
}

/// Whether `x` is within `tol` of `target`.
fn near(x: f64, target: f64, tol: f64) -> bool {
    (x - target).abs() <= tol
}

fn verdict(
    max_angle: f64,
    mean_angle: f64,
    ratio_min: f64,
    by_distance: &Sweep,
    ed: [f64; 3],
    ef: [f64; 3],
    ei: [f64; 3],
) -> String {
    let mut v =
        String::from("Verdict on the paper's three findings (single camera, single marker):\n");
    let agrees = |ok: bool| if ok { "AGREES" } else { "DISAGREES" };

    v.push_str(&format!(
        "1. Largest position uncertainty along the line of sight: {}. Over {RANDOM_POSES} random \
         poses the largest principal direction is within {max_angle:.2}° of c_t_m (mean \
         {mean_angle:.2}°), and it is at least {ratio_min:.1}× the next. Why: a tag's image fixes \
         its bearing to ~σ_u/f rad but its range only through its apparent size, d·σ_u/(f·s) in \
         relative terms, which is far weaker.\n",
        agrees(max_angle <= 5.0)
    ));

    let (first, last) = (&by_distance[0], &by_distance[by_distance.len() - 1]);
    let growth = |k: usize| last.1.sigmas[k] / first.1.sigmas[k];
    v.push_str(&format!(
        "2. Largest ≈ quadratic in distance: {} (exponent {}). The smaller two grow too, with \
         exponents {} and {} (≈ linear: bearing error × range), ×{:.1} and ×{:.1} from {} \
         to {} m, so they are not negligible in relative terms; they are negligible only in \
         absolute terms next to the largest (at {} m: {:.2} and {:.2} mm vs {:.1} mm). The paper's \
         \"almost negligible\" reads its linear plot, not the growth.\n",
        agrees(near(ed[0], 2.0, 0.15)),
        two(ed[0]),
        two(ed[1]),
        two(ed[2]),
        growth(1),
        growth(2),
        first.0,
        last.0,
        last.0,
        last.1.sigmas[1] * 1e3,
        last.1.sigmas[2] * 1e3,
        last.1.sigmas[0] * 1e3,
    ));

    let falls = ef.iter().all(|e| near(*e, -1.0, 0.15));
    let paper_like = near(ei[0], 1.0, 0.15) && ei[1].abs() < 0.15 && ei[2].abs() < 0.15;
    v.push_str(&format!(
        "3. Largest ≈ linear in focal length: {} for a camera at a given distance. With σ_u fixed \
         in pixels a longer focal length is a finer angular resolution, so every σ falls ≈ 1/f: \
         at {FOCAL_SWEEP_DISTANCE_M} m the exponents are {}, {}, {}{}. The paper's curve \
         is reproduced only if the tag's image is held fixed while f changes — the tag then sits \
         at d ∝ f, and σ1 ∝ d²/f ∝ f while σ2, σ3 ∝ d/f stay put: our exponents there are {}, \
         {}, {}{}. That is what re-solving the same pixels with another assumed focal \
         length gives, not what a longer lens gives; for layout planning, a longer lens (at the \
         same resolution and σ_u) helps, in proportion, as long as the tags stay in view.\n",
        agrees(near(ef[0], 1.0, 0.2)),
        two(ef[0]),
        two(ef[1]),
        two(ef[2]),
        if falls {
            " (≈ −1)"
        } else {
            " (not ≈ −1: check)"
        },
        two(ei[0]),
        two(ei[1]),
        two(ei[2]),
        if paper_like {
            " (≈ +1, 0, 0: the paper's figure 9)"
        } else {
            " (not the paper's +1, 0, 0: check)"
        },
    ));
    v
}
