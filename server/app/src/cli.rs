//! Command-line grammar. DESIGN.md's contracts fix the names other tools rely on.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use digsight_vision::TagFamily;

#[derive(Debug, Parser)]
#[command(
    name = "digsight",
    version,
    about = "Vision-based excavator grade control without GNSS"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Detect AprilTags in an image and print them as JSON (corners in pixels, (0, 0) at the
    /// centre of the top-left pixel).
    Detect(DetectArgs),
}

#[derive(Debug, Args)]
pub struct DetectArgs {
    /// PNG, JPEG or PGM/PPM image (colour is reduced to its luma).
    pub image: PathBuf,
    /// Tag family; repeat to look for several.
    #[arg(long = "family", default_value = "tag36h11", value_parser = parse_family)]
    pub families: Vec<TagFamily>,
    /// Find quads on an image decimated by this factor (corners are refined at full resolution).
    #[arg(long, default_value_t = 2.0, value_parser = parse_decimate)]
    pub decimate: f32,
    /// Keep the quad fit's corners instead of snapping edges to the full-resolution gradient.
    #[arg(long)]
    pub no_refine_edges: bool,
    /// Gaussian blur (σ, pixels) before quad detection; helps on noisy images.
    #[arg(long, default_value_t = 0.0)]
    pub sigma: f32,
    /// Bit errors to correct when decoding (0 to 3).
    #[arg(long, default_value_t = 2)]
    pub max_hamming: u8,
    /// Detector threads.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

fn parse_family(s: &str) -> Result<TagFamily, String> {
    s.parse()
        .map_err(|e: digsight_vision::family::UnknownFamily| e.to_string())
}

fn parse_decimate(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() && v >= 1.0 => Ok(v),
        _ => Err(format!(
            "expected a number >= 1 (1 = full resolution), got {s:?}"
        )),
    }
}
