//! `digsight sim render`: the simulated excavator's frames as a frame folder, with the
//! readings and the truth beside them — test data with known answers, and the frames the live
//! server bench plays back.

use std::io::Write as _;
use std::path::Path;

use anyhow::{Context, bail};
use serde::Serialize;

use crate::cli::{SimAction, SimArgs};
use crate::sim::SimSource;
use crate::site::SiteConfig;

/// One line of `truth.jsonl`.
#[derive(Serialize)]
struct TruthLine {
    frame: u64,
    /// Left, centre, right tooth, world, m.
    teeth: [[f64; 3]; 3],
    /// Δ = z_tooth − z_design per tooth, m (null where the design gives no elevation).
    cut_fill: [Option<f64>; 3],
    bucket_angle_rad: f64,
    /// The potentiometer's noise-free reading.
    reading: f64,
}

pub fn run(args: &SimArgs) -> anyhow::Result<()> {
    match &args.action {
        SimAction::Render {
            config,
            frames,
            rate,
            format,
            out,
        } => render(
            &config.clone().unwrap_or_else(super::serve::default_config),
            *frames,
            *rate,
            format,
            out,
        ),
        SimAction::Prototype(args) => super::sim_prototype::prototype(args),
        SimAction::Bench(args) => super::sim_prototype::bench(args),
    }
}

fn render(
    config: &Path,
    frames: u64,
    rate: Option<f64>,
    format: &str,
    out: &Path,
) -> anyhow::Result<()> {
    let extension = match format {
        "pgm" | "png" => format,
        other => bail!("--format {other:?}: expected pgm or png"),
    };
    if out.exists() && std::fs::read_dir(out)?.next().is_some() {
        bail!(
            "{}: not empty; choose an empty or new folder",
            out.display()
        );
    }
    let site = SiteConfig::load(config)?;
    let rate = rate.unwrap_or(site.server.sim_rate_hz);
    if !(rate.is_finite() && rate > 0.0) {
        bail!("--rate {rate}: expected a positive number of frames per second");
    }
    let source = SimSource::new(&site, site.server.sim_seed, rate)
        .with_context(|| format!("{}: the simulator", config.display()))?;
    let cameras = source.camera_names();
    for c in &cameras {
        std::fs::create_dir_all(out.join(c))
            .with_context(|| format!("cannot create {}", out.join(c).display()))?;
    }
    let mut sensors = Vec::new();
    let mut truth = Vec::new();
    let bar = super::calibrate::progress_bar(frames as usize, "rendering");
    for n in 0..frames {
        let f = source.frame(n)?;
        for (camera, image) in cameras.iter().zip(&f.images) {
            if let Some(image) = image {
                let path = out.join(camera).join(format!("{n:06}.{extension}"));
                image
                    .save(&path)
                    .with_context(|| format!("cannot write {}", path.display()))?;
            }
        }
        writeln!(
            sensors,
            "{}",
            serde_json::json!({"frame": n, "bucket_stroke_m": f.reading})
        )?;
        let t = &f.truth;
        let line = TruthLine {
            frame: n,
            teeth: t.teeth.map(|p| [p.x, p.y, p.z]),
            cut_fill: t.cut_fill.map(|d| d.is_finite().then_some(d)),
            bucket_angle_rad: t.bucket_angle,
            reading: t.reading,
        };
        writeln!(truth, "{}", serde_json::to_string(&line)?)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    for (name, bytes) in [("sensors.jsonl", sensors), ("truth.jsonl", truth)] {
        let path = out.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
    }
    println!(
        "{}: {frames} frames of {} cameras at {rate} Hz",
        out.display(),
        cameras.len()
    );
    Ok(())
}
