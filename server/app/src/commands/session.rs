//! `digsight session replay DIR`: re-runs the estimator on a recorded session's raw inputs (its
//! detections and readings, with the configuration copied into it) and compares every Fix with
//! the recorded one. Exit 1 if any differs.

use anyhow::bail;

use crate::cli::{SessionAction, SessionArgs};
use crate::recorder::replay;

pub fn run(args: &SessionArgs) -> anyhow::Result<()> {
    match &args.action {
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
