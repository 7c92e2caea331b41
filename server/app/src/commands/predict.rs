//! `digsight predict`: the covariance a layout can give, without images (paper 3.3.2).
//!
//! - `--config SITE`: the site's planned layout. Every body the estimator solves for (a body
//!   without `pose`) needs `planned`, its pose in its parent's frame (like `pose`; the parent is
//!   the world unless given). Cameras see what is in their image and faces them
//!   ([`digsight_network::Pairs::Auto`]). For every body and point: the predicted 1σ in world x,
//!   y, z, the largest 1σ and its direction, and the angle between that direction and the line
//!   of sight of each camera that links the body to the network.
//! - `--study single-camera` / `--study prototype`: the built-in studies ([`crate::studies`]).
//!
//! `--out DIR` also writes every table as CSV and every plot as SVG.

use std::collections::BTreeSet;
use std::io::Write;

use anyhow::{Context, anyhow, bail};
use digsight_network::{Network, NodeId, Pairs, PredictSettings, Prediction, predict};
use nalgebra::{Isometry3, Point3, Vector3};

use crate::cli::{PredictArgs, Study};
use crate::layout::Layout;
use crate::site::{SiteConfig, WORLD};
use crate::studies::geometry::angle_between_lines_deg;
use crate::studies::report::Report;
use crate::studies::table::Table;
use crate::studies::{prototype, single_camera};

/// σ_u of the studies when `--sigma-u` is not given: the paper's fig. 11.
const DEFAULT_SIGMA_U_PX: f64 = 0.2;

pub fn run(args: &PredictArgs) -> anyhow::Result<()> {
    if let Some(s) = args.sigma_u
        && !(s.is_finite() && s > 0.0)
    {
        bail!("--sigma-u must be a positive number of pixels (the corner noise 1σ), got {s}");
    }
    let report = match (&args.config, args.study) {
        (Some(path), None) => {
            let site = SiteConfig::load(path)?;
            site_report(&site, args.sigma_u.unwrap_or(site.estimator.sigma_u_px))?
        }
        (None, Some(Study::SingleCamera)) => {
            single_camera::run(args.sigma_u.unwrap_or(DEFAULT_SIGMA_U_PX))
                .context("single-camera study")?
        }
        (None, Some(Study::Prototype)) => {
            prototype::run(args.sigma_u.unwrap_or(DEFAULT_SIGMA_U_PX)).context("prototype study")?
        }
        (None, None) => bail!(
            "nothing to predict: give --config SITE (a site whose bodies have `planned` poses) or \
             --study single-camera|prototype"
        ),
        (Some(_), Some(_)) => bail!("give either --config or --study, not both"),
    };
    let mut stdout = std::io::stdout().lock();
    report
        .print(&mut stdout)
        .context("writing to standard output")?;
    if let Some(dir) = &args.out {
        let written = report.write_files(dir)?;
        writeln!(stdout)?;
        for path in written {
            writeln!(stdout, "wrote {}", path.display())?;
        }
    }
    Ok(())
}

/// `T_world_body` at the planned layout: a known body's pose chained through its parents, a
/// solved-for body's `planned` pose (in its parent's frame).
fn planned_world_pose(
    site: &SiteConfig,
    name: &str,
    chain: &mut Vec<String>,
) -> anyhow::Result<Isometry3<f64>> {
    if name == WORLD {
        return Ok(Isometry3::identity());
    }
    let file = site.path.display();
    if chain.iter().any(|n| n == name) {
        bail!(
            "{file}: bodies {:?}: the parents form a loop ({} → {name})",
            chain[0],
            chain.join(" → ")
        );
    }
    chain.push(name.to_string());
    let body = site
        .bodies
        .iter()
        .find(|b| b.name == name)
        .ok_or_else(|| anyhow!("{file}: no body {name:?}"))?;
    let parent = planned_world_pose(site, &body.parent, chain)?;
    let local = match (&body.pose, &body.planned) {
        (Some(pose), _) => pose.isometry(),
        (None, Some(planned)) => planned.isometry(),
        (None, None) => bail!(
            "{file}: body {name:?} has no `planned` pose: `digsight predict` needs one for every \
             body the estimator solves for (a body without `pose`), e.g. \
             planned = {{ translation = [0.0, 10.0, 1.0], quaternion = [1.0, 0.0, 0.0, 0.0] }}"
        ),
    }
    .map_err(|m| anyhow!("{file}: body {name:?}: {m}"))?;
    Ok(parent * local)
}

/// One row of the site table: a body's origin or a named point.
struct Row {
    label: String,
    node: NodeId,
    position: Point3<f64>,
}

fn site_report(site: &SiteConfig, sigma_u_px: f64) -> anyhow::Result<Report> {
    let file = site.path.display().to_string();
    let layout = Layout::build(site)?;
    let net = &layout.network;

    // Truth for every body, camera and marker: the prediction needs one pose per rigid group,
    // and a camera or marker with a `pose_sigma` is a group of its own.
    let mut truth = Vec::new();
    for (name, id) in &layout.bodies {
        truth.push((*id, planned_world_pose(site, name, &mut Vec::new())?));
    }
    for (c, r) in site.cameras.iter().zip(&site.resolved.cameras) {
        let t_world_body = planned_world_pose(site, &c.body, &mut Vec::new())?;
        truth.push((net.find(&c.name)?, t_world_body * r.placement.pose));
    }
    for (m, placement) in site.markers.iter().zip(&site.resolved.markers) {
        let t_world_body = planned_world_pose(site, &m.body, &mut Vec::new())?;
        truth.push((net.find(&m.name)?, t_world_body * placement.pose));
    }
    let settings = PredictSettings {
        sigma_u_px,
        pairs: Pairs::Auto,
        calibration_covariance: site.estimator.calibration_covariance,
    };
    let prediction = predict(net, &truth, &settings)
        .with_context(|| format!("{file}: predicting the planned layout"))?;

    let mut report = Report::default();
    let mut seen: Vec<String> = Vec::new();
    let pairs: BTreeSet<(NodeId, NodeId)> = prediction
        .observations()
        .iter()
        .map(|o| (o.camera, o.marker))
        .collect();
    for &(camera, marker) in &pairs {
        let ids: Vec<String> = prediction
            .observations()
            .iter()
            .filter(|o| o.camera == camera && o.marker == marker)
            .map(|o| o.tag_id.to_string())
            .collect();
        seen.push(format!(
            "{} sees {} (tags {})",
            name(net, camera),
            name(net, marker),
            ids.join(", ")
        ));
    }
    report.text(format!(
        "Predicted uncertainty of the planned layout of {file} at σ_u = {sigma_u_px} px (no \
         images: the best this layout can give; detectability is not modelled).\nSeen at the \
         planned poses (in the image and facing the camera): {}",
        if seen.is_empty() {
            "nothing".to_string()
        } else {
            seen.join("; ")
        }
    ));

    let rows: Vec<Row> = layout
        .bodies
        .iter()
        .map(|(n, id)| Row {
            label: format!("body {n}"),
            node: *id,
            position: Point3::origin(),
        })
        .chain(layout.points.iter().map(|p| Row {
            label: format!("point {}", p.name),
            node: p.node,
            position: p.position,
        }))
        .collect();
    let mut table = Table::new(
        "site_prediction",
        "Predicted 1σ (world frame; a body's row is its origin)",
        &[
            "body / point",
            "position (m)",
            "σx (mm)",
            "σy (mm)",
            "σz (mm)",
            "largest σ (mm)",
            "largest along (world x y z)",
            "angle to line of sight",
        ],
    );
    let mut notes = Vec::new();
    let mut carries_cameras = false;
    for row in &rows {
        table.push(site_row(
            net,
            &prediction,
            &pairs,
            row,
            &mut notes,
            &mut carries_cameras,
        )?);
    }
    report.table(table);
    if prediction.estimate().calibration_parameters() > 0 {
        report.table(split_table(&prediction, &rows));
    }
    if carries_cameras {
        notes.push(
            "A body that carries the cameras (camera→marker lines above) is placed by what they \
             see, and its largest uncertainty is usually across those lines of sight, not along \
             them: a camera located from one marker swings about it (rotation error × range). \
             The paper's finding 1 is about the marker in the camera's frame, not the camera in \
             the marker's."
                .into(),
        );
    }
    if !notes.is_empty() {
        report.text(notes.join("\n"));
    }
    Ok(report)
}

/// How much of each row's uncertainty the image noise gives and how much the calibration.
fn split_table(prediction: &Prediction, rows: &[Row]) -> Table {
    let mut table = Table::new(
        "site_prediction_sources",
        "Where the uncertainty comes from: image noise (σ_u) and calibration (intrinsics, \
         calibrated poses, surveys), 1σ in mm; they add in variance",
        &[
            "body / point",
            "σz total",
            "σz image",
            "σz calibration",
            "largest σ image",
            "largest σ calibration",
            "calibration share of the variance",
        ],
    );
    let mm = |v: f64| format!("{:.3}", v.max(0.0).sqrt() * 1e3);
    let largest = |m: &nalgebra::Matrix3<f64>| m.symmetric_eigenvalues().max();
    for row in rows {
        let Some(parts) = prediction.estimate().point_parts(row.node, &row.position) else {
            continue;
        };
        let total = parts.covariance.trace();
        let share = if total > 0.0 {
            format!("{:.0} %", 100.0 * parts.calibration.trace() / total)
        } else {
            "-".into()
        };
        table.push(vec![
            row.label.clone(),
            mm(parts.covariance[(2, 2)]),
            mm(parts.image[(2, 2)]),
            mm(parts.calibration[(2, 2)]),
            mm(largest(&parts.image)),
            mm(largest(&parts.calibration)),
            share,
        ]);
    }
    table
}

fn name(net: &Network, id: NodeId) -> String {
    net.node(id)
        .map(|n| n.name.clone())
        .unwrap_or_else(|_| format!("#{}", id.index()))
}

fn vector(v: &Vector3<f64>, decimals: usize) -> String {
    v.iter()
        .map(|x| format!("{x:+.decimals$}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn site_row(
    net: &Network,
    prediction: &Prediction,
    pairs: &BTreeSet<(NodeId, NodeId)>,
    row: &Row,
    notes: &mut Vec<String>,
    carries_cameras: &mut bool,
) -> anyhow::Result<Vec<String>> {
    let mut cells = vec![row.label.clone()];
    let Some((position, cov)) = prediction.point(row.node, &row.position) else {
        notes.push(format!(
            "{}: unobserved at this pose: no camera sees a marker that links it to the world \
             (in the image and facing the camera), so the layout says nothing about it.",
            row.label
        ));
        cells.extend(std::iter::repeat_n("-".to_string(), 5));
        cells.extend(["unobserved (see below)".to_string(), "-".to_string()]);
        return Ok(cells);
    };
    cells.push(vector(&position.coords, 2).replace('+', ""));
    if net.same_group(row.node, net.world())? {
        cells.extend(["0", "0", "0", "0"].map(String::from));
        cells.extend(["known exactly (fixed to the world)".into(), "-".into()]);
        return Ok(cells);
    }
    let sigma = |k: usize| format!("{:.3}", cov[(k, k)].max(0.0).sqrt() * 1e3);
    cells.extend([sigma(0), sigma(1), sigma(2)]);
    let (largest, mut direction) = prediction
        .largest_uncertainty(row.node, &row.position)
        .ok_or_else(|| anyhow!("{}: no covariance", row.label))?;

    // The cameras that link this body to the network: those seeing a marker on it (the line of
    // sight to the point), and its own cameras seeing markers elsewhere (the line of sight to
    // that marker, along which the camera — and so the body — is placed).
    let mut lines = Vec::new();
    for &(camera, marker) in pairs {
        let (camera_on, marker_on) = (
            net.same_group(camera, row.node)?,
            net.same_group(marker, row.node)?,
        );
        let (Some(t_w_c), Some(t_w_m)) = (prediction.pose(camera), prediction.pose(marker)) else {
            continue;
        };
        let eye = Point3::from(t_w_c.translation.vector);
        let (line, label) = match (camera_on, marker_on) {
            (false, true) => (position - eye, name(net, camera)),
            (true, false) => {
                *carries_cameras = true;
                (
                    Point3::from(t_w_m.translation.vector) - eye,
                    format!("{}→{}", name(net, camera), name(net, marker)),
                )
            }
            _ => continue,
        };
        lines.push((line, label));
    }
    // An eigenvector's sign is arbitrary: show it pointing away from the first camera, or with
    // its largest component positive.
    let reference = lines
        .first()
        .map(|l| l.0)
        .unwrap_or_else(|| direction.map(|x| x.abs()).component_mul(&direction));
    if direction.dot(&reference) < 0.0 {
        direction = -direction;
    }
    cells.push(format!("{:.3}", largest * 1e3));
    cells.push(vector(&direction, 3));
    let angles: Vec<String> = lines
        .iter()
        .filter_map(|(line, label)| {
            angle_between_lines_deg(&direction, line).map(|a| format!("{label} {a:.1}°"))
        })
        .collect();
    cells.push(if angles.is_empty() {
        "no camera links it (prior only)".into()
    } else {
        angles.join("; ")
    });
    Ok(cells)
}
