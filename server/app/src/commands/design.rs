//! `digsight design inspect FILE [--json]`: what a design or utility file holds, and a warning
//! for everything in it digsight does not use — the check to run before a file goes to the
//! machine (a wrong file, version or unit is the commonest grade-control mistake).
//!
//! LandXML: the design inspection (`digsight_guidance::design::inspect`) and, if it holds pipe
//! networks, the utilities read from them. A native JSON trench: its inspection. GeoJSON: the
//! utilities.

use std::io::Write;

use anyhow::Context;
use digsight_guidance::design::inspect::{Inspection, inspect};
use digsight_guidance::utilities::UtilityMap;
use serde::Serialize;

use crate::cli::{DesignAction, DesignArgs, InspectArgs};

pub fn run(args: &DesignArgs) -> anyhow::Result<()> {
    match &args.action {
        DesignAction::Inspect(a) => run_inspect(a),
    }
}

/// One utility as the report lists it.
#[derive(Debug, Serialize)]
struct UtilityReport {
    name: String,
    kind: String,
    diameter_m: f64,
    required_clearance_m: f64,
    length_m: f64,
    vertices: usize,
    elevation_range_m: [f64; 2],
}

#[derive(Debug, Serialize)]
struct Report {
    file: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    design: Option<Inspection>,
    utilities: Vec<UtilityReport>,
}

fn run_inspect(args: &InspectArgs) -> anyhow::Result<()> {
    let path = &args.file;
    let text = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let report = if is_geojson(&text) {
        Report {
            file: path.display().to_string(),
            design: None,
            utilities: utilities(&UtilityMap::load(path)?),
        }
    } else {
        let design = inspect(path)?;
        let utilities = if has_pipe_networks(&text) {
            utilities(&UtilityMap::load(path)?)
        } else {
            Vec::new()
        };
        Report {
            file: path.display().to_string(),
            design: Some(design),
            utilities,
        }
    };
    let mut out = std::io::stdout().lock();
    if args.json {
        serde_json::to_writer_pretty(&mut out, &report)?;
        writeln!(out)?;
    } else {
        print_report(&mut out, &report)?;
    }
    Ok(())
}

/// A GeoJSON utility map rather than digsight's trench JSON (which has `"kind"`).
fn is_geojson(text: &[u8]) -> bool {
    let Ok(value) = serde_json::from_slice::<serde_json::Value>(text) else {
        return false;
    };
    value.get("type").and_then(|t| t.as_str()) == Some("FeatureCollection")
}

fn has_pipe_networks(text: &[u8]) -> bool {
    text.windows(b"<PipeNetwork".len())
        .any(|w| w == b"<PipeNetwork")
}

fn utilities(map: &UtilityMap) -> Vec<UtilityReport> {
    map.utilities()
        .iter()
        .map(|u| {
            let length = u.centreline.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
            let (lo, hi) = u
                .centreline
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                    (lo.min(p.z), hi.max(p.z))
                });
            UtilityReport {
                name: u.name.clone(),
                kind: u.kind.to_string(),
                diameter_m: u.diameter_m,
                required_clearance_m: u.required_clearance_m,
                length_m: length,
                vertices: u.centreline.len(),
                elevation_range_m: [lo, hi],
            }
        })
        .collect()
}

fn print_report(out: &mut dyn Write, report: &Report) -> anyhow::Result<()> {
    if let Some(design) = &report.design {
        writeln!(out, "{design}")?;
    } else {
        writeln!(out, "{}: utility map", report.file)?;
    }
    if !report.utilities.is_empty() {
        writeln!(out, "utilities ({}):", report.utilities.len())?;
        for u in &report.utilities {
            writeln!(
                out,
                "  {:<24} {:<9} Ø {:.3} m, required clearance {:.2} m, {:.1} m long ({} vertices), \
                 axis elevation {:.3}…{:.3} m",
                u.name,
                u.kind,
                u.diameter_m,
                u.required_clearance_m,
                u.length_m,
                u.vertices,
                u.elevation_range_m[0],
                u.elevation_range_m[1]
            )?;
        }
    }
    Ok(())
}
