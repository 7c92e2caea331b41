//! The sessions under a root folder: listing, reading, exporting, deleting, and the disk budget.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use digsight_guidance::fix::{Fix, ToothName};
use serde::Serialize;

use super::lock::{SessionLock, is_locked};
use super::session::{FIXES_FILE, SessionMeta, start_time_of_id, validate_id};
use super::writer::{JsonlReader, ReadIssues};

/// Why the store refused or failed a request about one session. Paths in it are relative to
/// the sessions folder: these messages reach HTTP clients.
#[derive(Debug)]
pub enum SessionError {
    /// Not a session id (the grammar of [`validate_id`]).
    BadId(String),
    /// No session folder of that id (or one that is a symbolic link: never followed).
    NotFound(String),
    /// Its recorder holds its lock (this process or another).
    Running(String),
    /// A file system operation failed on `path` (relative to the sessions folder).
    Io {
        path: String,
        what: &'static str,
        source: std::io::Error,
    },
}

impl std::fmt::Display for SessionError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SessionError::BadId(e) => f.write_str(e),
            SessionError::NotFound(id) => write!(f, "no session {id}"),
            SessionError::Running(id) => write!(
                f,
                "session {id} is being recorded (its folder is locked by a running recorder, \
                 in this server or another): stop it first"
            ),
            SessionError::Io { path, what, source } => write!(f, "cannot {what} {path}: {source}"),
        }
    }
}

impl std::error::Error for SessionError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            SessionError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// A session's state as listed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SessionState {
    /// A recorder holds its lock, in this process or another.
    Running,
    /// Stopped properly.
    Closed,
    /// Neither: it ended without being stopped (a crash); its counts are those of its last
    /// `session.json`.
    Interrupted,
    /// Its `session.json` cannot be read or is not a session file: still listed, counted
    /// against the disk budget and deletable.
    Unreadable,
}

/// A session as listed: its `session.json`'s fields (when readable) with `id` the folder's
/// name (a copied folder keeps the id it was recorded under: that is `recorded_id`, shown
/// when it differs), `start_time`, `state`, `bytes` and, when unreadable, `reason`.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionInfo {
    /// The folder's name: what addresses the session.
    pub id: String,
    pub state: SessionState,
    /// Disk use of its folder.
    pub bytes: u64,
    /// s since the Unix epoch: `session.json`'s, else what the id encodes, else the folder's
    /// modification time. Orders the listing and the budget.
    pub start_time: f64,
    pub meta: Option<SessionMeta>,
    /// Why `session.json` is unreadable (paths relative to the sessions folder).
    pub reason: Option<String>,
}

impl Serialize for SessionInfo {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::Error;
        let mut value = match &self.meta {
            Some(meta) => serde_json::to_value(meta).map_err(S::Error::custom)?,
            None => serde_json::json!({}),
        };
        if let Some(o) = value.as_object_mut() {
            if let Some(meta) = self.meta.as_ref().filter(|m| m.id != self.id) {
                o.insert("recorded_id".into(), meta.id.clone().into());
            }
            o.insert("id".into(), self.id.clone().into());
            o.insert("start_time".into(), self.start_time.into());
            o.insert(
                "state".into(),
                serde_json::to_value(self.state).map_err(S::Error::custom)?,
            );
            o.insert("bytes".into(), self.bytes.into());
            if let Some(reason) = &self.reason {
                o.insert("reason".into(), reason.clone().into());
            }
        }
        value.serialize(serializer)
    }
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

    /// The folder of a session (the id validated first: never a path outside the root; a
    /// symbolic link is no session).
    pub fn dir(&self, id: &str) -> Result<PathBuf, SessionError> {
        validate_id(id).map_err(|e| SessionError::BadId(e.to_string()))?;
        let dir = self.root.join(id);
        match std::fs::symlink_metadata(&dir) {
            Ok(m) if m.is_dir() => Ok(dir),
            _ => Err(SessionError::NotFound(id.into())),
        }
    }

    /// Every session folder (a valid id, not a link), readable or not, newest first.
    pub fn list(&self) -> Result<Vec<SessionInfo>, SessionError> {
        let entries = match std::fs::read_dir(&self.root) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(source) => {
                return Err(SessionError::Io {
                    path: "the sessions folder".into(),
                    what: "read",
                    source,
                });
            }
        };
        let mut out: Vec<SessionInfo> = entries
            .flatten()
            .filter_map(|e| e.file_name().into_string().ok())
            .filter_map(|name| self.info(&name).ok())
            .collect();
        out.sort_by(|a, b| {
            b.start_time
                .total_cmp(&a.start_time)
                .then_with(|| b.id.cmp(&a.id))
        });
        Ok(out)
    }

    pub fn info(&self, id: &str) -> Result<SessionInfo, SessionError> {
        let dir = self.dir(id)?;
        let read = SessionMeta::read(&dir);
        let state = match &read {
            _ if is_locked(&dir) => SessionState::Running,
            Ok(meta) if meta.closed => SessionState::Closed,
            Ok(_) => SessionState::Interrupted,
            Err(_) => SessionState::Unreadable,
        };
        let (meta, reason) = match read {
            Ok(meta) => (Some(meta), None),
            Err(e) => (None, Some(self.relative(&format!("{e:#}")))),
        };
        let start_time = meta
            .as_ref()
            .map(|m| m.start_time)
            .or_else(|| start_time_of_id(id))
            .unwrap_or_else(|| modified_s(&dir));
        Ok(SessionInfo {
            id: id.into(),
            state,
            bytes: disk_use(&dir),
            start_time,
            meta,
            reason,
        })
    }

    /// Deletes a session: with its lock held, so that it is never one being recorded and no
    /// recorder can start in it meanwhile.
    pub fn delete(&self, id: &str) -> Result<(), SessionError> {
        let dir = self.dir(id)?;
        let io = |what, source| SessionError::Io {
            path: id.into(),
            what,
            source,
        };
        let lock = SessionLock::try_exclusive(&dir)
            .map_err(|e| io("lock", e))?
            .ok_or_else(|| SessionError::Running(id.into()))?;
        std::fs::remove_dir_all(&dir).map_err(|e| io("delete", e))?;
        drop(lock);
        Ok(())
    }

    /// Deletes the oldest sessions not running (and not `keep`) until all together use at most
    /// `budget_bytes`; returns the ids deleted, oldest first. Unreadable sessions count and go
    /// by the start time their id encodes.
    pub fn enforce_budget(
        &self,
        budget_bytes: u64,
        keep: Option<&str>,
    ) -> Result<Vec<String>, SessionError> {
        let mut sessions = self.list()?;
        let mut total: u64 = sessions.iter().map(|s| s.bytes).sum();
        let mut deleted = Vec::new();
        // Oldest first.
        sessions.reverse();
        for s in sessions {
            if total <= budget_bytes {
                break;
            }
            if s.state == SessionState::Running || Some(s.id.as_str()) == keep {
                continue;
            }
            match self.delete(&s.id) {
                Ok(()) => {}
                // It started being recorded, or was deleted, since it was listed.
                Err(SessionError::Running(_) | SessionError::NotFound(_)) => continue,
                Err(e) => return Err(e),
            }
            total = total.saturating_sub(s.bytes);
            deleted.push(s.id);
        }
        Ok(deleted)
    }

    /// `text` with the sessions folder's path left out of every path in it (`<root>/<id>/x`
    /// becomes `<id>/x`): what a client may see of a server's paths.
    pub fn relative(&self, text: &str) -> String {
        let mut roots = vec![self.root.clone()];
        roots.extend(std::path::absolute(&self.root).ok());
        roots.extend(self.root.canonicalize().ok());
        // Longest first: a relative root may be the tail of an absolute one.
        roots.sort_by_key(|r| std::cmp::Reverse(r.as_os_str().len()));
        let mut out = text.to_string();
        for root in roots.iter().map(|r| r.display().to_string()) {
            if root.is_empty() {
                continue;
            }
            out = out.replace(&format!("{root}/"), "");
            if Path::new(&root).is_absolute() {
                out = out.replace(&root, "the sessions folder");
            }
        }
        out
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

/// A folder's modification time, s since the Unix epoch (0 if unknown).
fn modified_s(dir: &Path) -> f64 {
    std::fs::symlink_metadata(dir)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Bytes of every file under `dir` (links counted as themselves, never followed).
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unreadable_sessions_are_listed_budgeted_oldest_first_and_locked_ones_kept() {
        let root = tempfile::tempdir().unwrap();
        let store = SessionStore::new(root.path());
        for (id, meta) in [("19990101T000000Z", "{"), ("zz", "[]")] {
            std::fs::create_dir(root.path().join(id)).unwrap();
            std::fs::write(root.path().join(id).join("session.json"), meta).unwrap();
            std::fs::write(root.path().join(id).join(FIXES_FILE), [b'\n'; 1000]).unwrap();
        }
        let list = store.list().unwrap();
        let ids: Vec<&str> = list.iter().map(|s| s.id.as_str()).collect();
        assert_eq!(ids, ["zz", "19990101T000000Z"], "by id time, else mtime");
        assert!(list.iter().all(|s| s.state == SessionState::Unreadable));
        assert!(list.iter().all(|s| s.bytes > 1000));
        let reason = list[1].reason.as_deref().unwrap();
        assert!(
            reason.starts_with("19990101T000000Z/session.json"),
            "{reason}"
        );
        assert_eq!(list[1].start_time, 915_148_800.0);

        // Held by a recorder (any process): listed as running and kept by the budget.
        let held = SessionLock::new_session(&root.path().join("zz")).unwrap();
        assert_eq!(store.info("zz").unwrap().state, SessionState::Running);
        assert_eq!(store.enforce_budget(0, None).unwrap(), ["19990101T000000Z"]);
        assert!(matches!(store.delete("zz"), Err(SessionError::Running(_))));
        drop(held);
        assert_eq!(store.enforce_budget(0, None).unwrap(), ["zz"]);
        assert!(store.list().unwrap().is_empty());
    }

    #[test]
    fn messages_name_paths_relative_to_the_sessions_folder() {
        let root = tempfile::tempdir().unwrap();
        let store = SessionStore::new(root.path());
        let abs = root.path().display();
        assert_eq!(
            store.relative(&format!("cannot read {abs}/x/fixes.jsonl: gone")),
            "cannot read x/fixes.jsonl: gone"
        );
        assert_eq!(
            store.relative(&format!("cannot read {abs}: gone")),
            "cannot read the sessions folder: gone"
        );
        let relative = SessionStore::new(Path::new("sessions"));
        let cwd = std::env::current_dir().unwrap();
        let text = format!("{}/sessions/x/events.jsonl and sessions/y", cwd.display());
        assert_eq!(relative.relative(&text), "x/events.jsonl and y");
    }
}
