//! Replaying a session: its recorded inputs through a fresh estimator built from its own copy
//! of the configuration, compared Fix by Fix with what was recorded; and the recorded Fixes as
//! a stream for the server to pace.
//!
//! Fixes are compared as JSON text (every f64 in its shortest round-trip form, so equal text is
//! equal bits) with `age_s` and `sequence` set to 0 on both sides: the sender stamps those,
//! so a recorder may be given Fixes before or after stamping. Everything else must match.
//! The guidance keeps state from frame to frame (the utilities' alarm hysteresis), so a replay
//! always starts at the session's first frame.

use std::collections::{BTreeMap, VecDeque};
use std::path::Path;

use anyhow::Context;
use digsight_guidance::fix::Fix;
use serde::Serialize;

use super::records::FrameRecord;
use super::session::{CONFIG_DIR, FIXES_FILE, INPUTS_FILE, SessionMeta};
use super::writer::{JsonlReader, ReadIssues};
use crate::estimation::Estimator;
use crate::site::SiteConfig;

/// What a replay found.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ReplayReport {
    /// Lines of `inputs.jsonl` replayed.
    pub frames: u64,
    /// Fixes the replay produced.
    pub fixes: u64,
    /// … identical to the recorded Fix of their frame.
    pub identical: u64,
    /// … different from it.
    pub different: u64,
    /// … with no recorded Fix (e.g. the recorder lost it to a power cut).
    pub missing: u64,
    /// Recorded Fixes no replayed frame produced.
    pub unmatched_recorded: u64,
    pub first_difference: Option<FixDifference>,
    /// Torn or skipped lines of the session's files.
    pub issues: Vec<String>,
}

impl ReplayReport {
    /// Every replayed Fix matched a recorded one and nothing was left over.
    pub fn exact(&self) -> bool {
        self.fixes == self.identical && self.unmatched_recorded == 0
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FixDifference {
    pub frame: u64,
    /// Top-level fields that differ.
    pub fields: Vec<String>,
    pub recorded: String,
    pub replayed: String,
}

/// A Fix as compared: its JSON without the sender's stamps.
fn comparable(mut v: serde_json::Value) -> serde_json::Value {
    if let Some(o) = v.as_object_mut() {
        o.insert("age_s".into(), 0.0.into());
        o.insert("sequence".into(), 0.into());
    }
    v
}

/// The estimator a session ran with, from its `config/` copy.
pub fn session_estimator(session_dir: &Path) -> anyhow::Result<Estimator> {
    let meta = SessionMeta::read(session_dir)?;
    let site_path = session_dir.join(CONFIG_DIR).join(&meta.site_file);
    let site = SiteConfig::load(&site_path)?;
    Estimator::new(site).with_context(|| format!("{}: the estimator", site_path.display()))
}

/// Replays a session's inputs and compares each Fix with the recorded one.
pub fn replay(session_dir: &Path) -> anyhow::Result<ReplayReport> {
    let mut estimator = session_estimator(session_dir)?;
    let fixes_path = session_dir.join(FIXES_FILE);
    let (recorded, fix_issues) = JsonlReader::<serde_json::Value>::open(&fixes_path)?.read_all();
    let mut by_frame: BTreeMap<u64, VecDeque<serde_json::Value>> = BTreeMap::new();
    for fix in recorded {
        let frame = fix
            .get("frame")
            .and_then(|f| f.as_u64())
            .unwrap_or(u64::MAX);
        by_frame
            .entry(frame)
            .or_default()
            .push_back(comparable(fix));
    }
    let inputs_path = session_dir.join(INPUTS_FILE);
    let mut inputs = JsonlReader::<FrameRecord>::open(&inputs_path)?;
    let mut report = ReplayReport::default();
    for record in inputs.by_ref() {
        report.frames += 1;
        let result = estimator
            .estimate_detections(
                record.frame,
                &record.detections(),
                record.reading,
                record.time,
            )
            .with_context(|| {
                format!(
                    "{}: frame {}: replaying",
                    inputs_path.display(),
                    record.frame
                )
            })?;
        let Some(fix) = result.fix else { continue };
        report.fixes += 1;
        let replayed = comparable(serde_json::to_value(&fix)?);
        let Some(recorded) = by_frame
            .get_mut(&record.frame)
            .and_then(VecDeque::pop_front)
        else {
            report.missing += 1;
            continue;
        };
        // As text: `Value`'s own equality would take -0.0 for 0.0.
        let (recorded_text, replayed_text) = (
            serde_json::to_string(&recorded)?,
            serde_json::to_string(&replayed)?,
        );
        if recorded_text == replayed_text {
            report.identical += 1;
            continue;
        }
        report.different += 1;
        if report.first_difference.is_none() {
            let fields = match (recorded.as_object(), replayed.as_object()) {
                (Some(a), Some(b)) => a
                    .keys()
                    .chain(b.keys())
                    .filter(|k| a.get(*k) != b.get(*k))
                    .cloned()
                    .collect::<std::collections::BTreeSet<_>>()
                    .into_iter()
                    .collect(),
                _ => vec!["(not an object)".into()],
            };
            report.first_difference = Some(FixDifference {
                frame: record.frame,
                fields,
                recorded: recorded_text,
                replayed: replayed_text,
            });
        }
    }
    report.unmatched_recorded = by_frame.values().map(|q| q.len() as u64).sum();
    report.issues = inputs.issues.describe(&inputs_path);
    report.issues.extend(fix_issues.describe(&fixes_path));
    Ok(report)
}

/// The recorded Fixes of a session in order, with their capture times, read as they are
/// consumed (a torn last line ends the stream; see [`RecordedFixes::issues`]).
pub fn replay_fixes(session_dir: &Path) -> anyhow::Result<RecordedFixes> {
    Ok(RecordedFixes(JsonlReader::open(
        &session_dir.join(FIXES_FILE),
    )?))
}

pub struct RecordedFixes(JsonlReader<Fix>);

impl RecordedFixes {
    /// What was wrong with the lines read so far.
    pub fn issues(&self) -> &ReadIssues {
        &self.0.issues
    }
}

impl Iterator for RecordedFixes {
    type Item = (f64, Fix);

    fn next(&mut self) -> Option<(f64, Fix)> {
        self.0.next().map(|f| (f.time, f))
    }
}
