//! `digsight detect IMAGE`: DESIGN.md's contract — JSON with each detection's id, hamming,
//! decision margin and four corners in pixels.

use anyhow::Context;
use digsight_vision::image_io::load_gray;
use digsight_vision::{Detection, Detector, DetectorSettings};
use serde::Serialize;

use crate::cli::DetectArgs;

#[derive(Serialize)]
struct Report<'a> {
    image: String,
    width: u32,
    height: u32,
    /// States the corner convention so a reader never has to guess it.
    pixel_convention: &'static str,
    settings: &'a DetectorSettings,
    detections: Vec<Detection>,
}

pub fn run(args: &DetectArgs) -> anyhow::Result<()> {
    let settings = DetectorSettings {
        families: args.families.clone(),
        quad_decimate: args.decimate,
        quad_sigma: args.sigma,
        nthreads: args.threads,
        refine_edges: !args.no_refine_edges,
        max_hamming: args.max_hamming,
        ..DetectorSettings::default()
    };
    let mut detector = Detector::new(settings).context("detector settings")?;
    let image = load_gray(&args.image)?;
    let detections = detector
        .detect(&image)
        .with_context(|| format!("detecting tags in {}", args.image.display()))?;
    let report = Report {
        image: args.image.display().to_string(),
        width: image.width(),
        height: image.height(),
        pixel_convention: "(0, 0) is the centre of the top-left pixel",
        settings: detector.settings(),
        detections,
    };
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
