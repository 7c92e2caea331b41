//! `digsight estimate --config SITE --frames DIR [--out FILE]`: the estimator offline, one JSON
//! line per frame (DESIGN.md's contract).

use std::io::Write;

use anyhow::Context;

use crate::cli::EstimateArgs;
use crate::estimation::Estimator;
use crate::frames::{AtomicFile, FrameFolder, load_frame, read_sensors};
use crate::site::SiteConfig;

pub fn run(args: &EstimateArgs) -> anyhow::Result<()> {
    let mut site = SiteConfig::load(&args.config)?;
    // A folder's frames need not be a sequence (their times are file dates): each is searched
    // whole, so its result does not depend on the frames before it.
    site.tracking.enabled = false;
    let mut estimator = Estimator::new(site)?;
    let cameras: Vec<String> = estimator
        .layout
        .cameras
        .iter()
        .map(|(n, _)| n.clone())
        .collect();
    let folder = FrameFolder::scan(&args.frames, &cameras)?;
    let strokes = read_sensors(&args.frames)?;
    let mut out = match &args.out {
        Some(path) => Output::File(AtomicFile::create(path)?),
        None => Output::Stdout(std::io::stdout().lock()),
    };
    for (&number, paths) in &folder.frames {
        let images = load_frame(paths)?;
        let time = capture_time(paths);
        let result = estimator
            .estimate(number, &images, strokes.get(&number).copied(), time)
            .with_context(|| format!("frame {number}"))?;
        let line = serde_json::to_string(&result)?;
        writeln!(out.writer(), "{line}")?;
    }
    if let Output::File(f) = out {
        f.commit()?;
    }
    Ok(())
}

/// Offline frames carry no capture time: the first image's modification time stands in for it
/// (s since the Unix epoch; 0 if the file system does not say).
fn capture_time(paths: &[Option<std::path::PathBuf>]) -> f64 {
    paths
        .iter()
        .flatten()
        .find_map(|p| std::fs::metadata(p).ok()?.modified().ok())
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0.0, |d| d.as_secs_f64())
}

enum Output<'a> {
    File(AtomicFile),
    Stdout(std::io::StdoutLock<'a>),
}

impl Output<'_> {
    fn writer(&mut self) -> &mut dyn Write {
        match self {
            Output::File(f) => &mut f.file,
            Output::Stdout(s) => s,
        }
    }
}
