//! `digsight session replay DIR`: re-runs the estimator on a recorded session's raw inputs (its
//! detections and readings, with the configuration copied into it) and compares every Fix with
//! the recorded one. Exit 1 if any differs. `digsight session export DIR --out FILE.tar.gz`: the
//! whole session as one archive.

use std::path::Path;

use anyhow::{Context, bail};

use crate::cli::{SessionAction, SessionArgs};
use crate::recorder::{export_tar_gz, replay, validate_id};

fn export(dir: &Path, out: &Path) -> anyhow::Result<()> {
    let id = dir
        .file_name()
        .and_then(|n| n.to_str())
        .filter(|n| validate_id(n).is_ok())
        .with_context(|| format!("{}: not a session folder", dir.display()))?;
    crate::recorder::session::SessionMeta::read(dir)?;
    let partial = out.with_extension("partial");
    let file = std::fs::File::create(&partial)
        .with_context(|| format!("cannot write {}", partial.display()))?;
    let written = export_tar_gz(dir, id, std::io::BufWriter::new(file));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&partial);
        return Err(e);
    }
    std::fs::rename(&partial, out).with_context(|| format!("cannot write {}", out.display()))?;
    println!("{}: exported to {}", dir.display(), out.display());
    Ok(())
}

pub fn run(args: &SessionArgs) -> anyhow::Result<()> {
    match &args.action {
        SessionAction::Export { dir, out } => export(dir, out),
        SessionAction::Replay { dir } => {
            let report = replay(dir)?;
            println!(
                "{}: replayed {} frames: {} Fixes, {} identical to the recorded ones, {} different, \
                 {} with no recorded Fix (lost at the end of an interrupted session), {} recorded \
                 Fixes unmatched",
                dir.display(),
                report.frames,
                report.fixes,
                report.identical,
                report.different,
                report.missing,
                report.unmatched_recorded
            );
            for issue in &report.issues {
                println!("note: {issue}");
            }
            if let Some(d) = &report.first_difference {
                println!(
                    "first difference: frame {} in {}",
                    d.frame,
                    d.fields.join(", ")
                );
            }
            // A Fix lost at the end of an interrupted session is not a difference.
            if !report.exact() && (report.different > 0 || report.unmatched_recorded > 0) {
                bail!("the replay does not reproduce the recorded session");
            }
            Ok(())
        }
    }
}
