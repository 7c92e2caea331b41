//! The sessions under a root folder: listing, reading, exporting, deleting, and the disk budget.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use digsight_guidance::fix::{Fix, ToothName};
use serde::Serialize;

use super::recording::is_running;
use super::session::{FIXES_FILE, SessionMeta, validate_id};
use super::writer::{JsonlReader, ReadIssues};

/// A session as listed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SessionInfo {
    #[serde(flatten)]
    pub meta: SessionMeta,
    /// "running" (this process records it), "closed", or "interrupted" (neither: it ended
    /// without being stopped; its counts are those of its last `session.json`).
    pub state: String,
    /// Disk use of its folder.
    pub bytes: u64,
}

#[derive(Debug, Clone)]
pub struct SessionStore {
    root: PathBuf,
}

impl SessionStore {
    pub fn new(root: &Path) -> SessionStore {
        SessionStore {
            root: root.to_owned(),
        }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The folder of a session (the id validated first: never a path outside the root).
    pub fn dir(&self, id: &str) -> anyhow::Result<PathBuf> {
        validate_id(id)?;
        let dir = self.root.join(id);
        if !dir.is_dir() {
            bail!("no session {id}");
        }
        Ok(dir)
    }

    /// Every session (folders with a readable `session.json`), newest first.
    pub fn list(&self) -> anyhow::Result<Vec<SessionInfo>> {
        let entries = match std::fs::read_dir(&self.root) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => {
                return Err(e).with_context(|| format!("cannot read {}", self.root.display()));
            }
        };
        let mut out = Vec::new();
        for entry in entries {
            let name = entry?.file_name().to_string_lossy().into_owned();
            if validate_id(&name).is_err() {
                continue;
            }
            if let Ok(info) = self.info(&name) {
                out.push(info);
            }
        }
        out.sort_by(|a, b| {
            b.meta
                .start_time
                .total_cmp(&a.meta.start_time)
                .then_with(|| b.meta.id.cmp(&a.meta.id))
        });
        Ok(out)
    }

    pub fn info(&self, id: &str) -> anyhow::Result<SessionInfo> {
        let dir = self.dir(id)?;
        let meta = SessionMeta::read(&dir)?;
        let state = if is_running(&dir) {
            "running"
        } else if meta.closed {
            "closed"
        } else {
            "interrupted"
        };
        Ok(SessionInfo {
            meta,
            state: state.into(),
            bytes: disk_use(&dir),
        })
    }

    /// Deletes a session; refuses the one being recorded.
    pub fn delete(&self, id: &str) -> anyhow::Result<()> {
        let dir = self.dir(id)?;
        if is_running(&dir) {
            bail!("session {id} is being recorded: stop it first");
        }
        std::fs::remove_dir_all(&dir).with_context(|| format!("cannot delete {}", dir.display()))
    }

    /// Deletes the oldest sessions not running (and not `keep`) until all together use at most
    /// `budget_bytes`; returns the ids deleted, oldest first.
    pub fn enforce_budget(
        &self,
        budget_bytes: u64,
        keep: Option<&str>,
    ) -> anyhow::Result<Vec<String>> {
        let mut sessions = self.list()?;
        let mut total: u64 = sessions.iter().map(|s| s.bytes).sum();
        let mut deleted = Vec::new();
        // Oldest first.
        sessions.reverse();
        for s in sessions {
            if total <= budget_bytes {
                break;
            }
            if s.state == "running" || Some(s.meta.id.as_str()) == keep {
                continue;
            }
            self.delete(&s.meta.id)?;
            total = total.saturating_sub(s.bytes);
            deleted.push(s.meta.id);
        }
        Ok(deleted)
    }

    /// The session's recorded Fixes, and what was wrong with `fixes.jsonl` (a torn last line).
    pub fn fixes(&self, id: &str) -> anyhow::Result<(Vec<Fix>, ReadIssues)> {
        let dir = self.dir(id)?;
        Ok(JsonlReader::open(&dir.join(FIXES_FILE))?.read_all())
    }

    /// The as-built points as CSV: a header row, then one row per Fix with teeth:
    ///
    /// | column | meaning |
    /// | --- | --- |
    /// | `time` | capture time, s since the Unix epoch |
    /// | `frame` | frame number |
    /// | `status` | `ok` or `degraded` |
    /// | `<tooth>_x`, `<tooth>_y`, `<tooth>_z` | the tooth's world position, m (`<tooth>`: `left`, `centre`, `right`) |
    /// | `<tooth>_sigma_z` | its vertical 1σ, m |
    /// | `<tooth>_delta_m`, `<tooth>_sigma_delta_m` | cut/fill Δ = z − z_design and its 1σ, m (empty without a design) |
    /// | `<tooth>_label` | `CUT`, `FILL` or `ON_GRADE` (empty without a design) |
    pub fn export_csv(&self, id: &str) -> anyhow::Result<String> {
        let (fixes, _) = self.fixes(id)?;
        Ok(as_built_csv(&fixes))
    }
}

/// See [`SessionStore::export_csv`].
pub fn as_built_csv(fixes: &[Fix]) -> String {
    let mut out = String::from("time,frame,status");
    for t in ToothName::ALL.map(ToothName::name) {
        for c in [
            "x",
            "y",
            "z",
            "sigma_z",
            "delta_m",
            "sigma_delta_m",
            "label",
        ] {
            let _ = write!(out, ",{t}_{c}");
        }
    }
    out.push('\n');
    for fix in fixes {
        let Some(teeth) = &fix.teeth else { continue };
        let _ = write!(out, "{},{},{}", fix.time, fix.frame, plain(&fix.status));
        for tooth in ToothName::ALL {
            let p = teeth.get(tooth);
            let _ = write!(
                out,
                ",{},{},{},{}",
                p.position[0], p.position[1], p.position[2], p.sigma_z
            );
            match fix.cut_fill.iter().find(|c| c.tooth == tooth) {
                Some(c) => {
                    let _ = write!(out, ",{},{},{}", c.delta_m, c.sigma_m, plain(&c.label));
                }
                None => out.push_str(",,,"),
            }
        }
        out.push('\n');
    }
    out
}

/// A unit enum's serde name (`ok`, `CUT`, …).
fn plain<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
}

/// Bytes of every file under `dir`.
pub fn disk_use(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => disk_use(&e.path()),
            Ok(_) => e.metadata().map_or(0, |m| m.len()),
            Err(_) => 0,
        })
        .sum()
}
