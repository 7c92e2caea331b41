//! Append-only JSON-lines files, crash-safe, and their tolerant reader.
//!
//! # Loss bound
//!
//! Each record is one line written whole by a single `write_all` of line + `'\n'` on an
//! unbuffered file opened for appending, then `flush`ed: once [`JsonlWriter::append`] returns,
//! the line is in the kernel, so a crash of the process (panic, kill -9) loses nothing. A power
//! cut loses what the kernel had not yet written to disk. Standalone, a writer `sync_data`s its
//! file every `sync_every_lines` lines, and at the next line or [`JsonlWriter::sync_if_due`]
//! once `sync_interval` has passed. With a [`Syncer`] (what the recorder uses) the syncs run on
//! the syncer's thread instead, off the per-frame path: every file with new lines is synced
//! every `sync_interval`, and at once after `sync_every_lines` new lines. So a power cut loses
//! at most the last `sync_interval` (plus one `sync_data`'s duration) of lines, and never more
//! than about `sync_every_lines` lines per file; at most one line is torn (left without its
//! newline, or as garbage). The reader ignores a torn last line and reports it; it never fails
//! the lines before it.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// An append-only JSON-lines file.
pub struct JsonlWriter {
    path: PathBuf,
    file: File,
    sync_every_lines: u64,
    sync_interval: Duration,
    unsynced: u64,
    last_sync: Instant,
    lines: u64,
    bytes: u64,
    /// New lines since the syncer's last sync of this file.
    dirty: Arc<AtomicBool>,
    /// With a [`Syncer`]: wakes it after `sync_every_lines` lines.
    nudge: Option<SyncSender<()>>,
}

impl JsonlWriter {
    /// Creates the file (it must not exist: a session's files are never reopened for writing).
    pub fn create(
        path: &Path,
        sync_every_lines: u64,
        sync_interval: Duration,
    ) -> anyhow::Result<Self> {
        let file = OpenOptions::new()
            .append(true)
            .create_new(true)
            .open(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        Ok(JsonlWriter {
            path: path.to_owned(),
            file,
            sync_every_lines: sync_every_lines.max(1),
            sync_interval,
            unsynced: 0,
            last_sync: Instant::now(),
            lines: 0,
            bytes: 0,
            dirty: Arc::new(AtomicBool::new(false)),
            nudge: None,
        })
    }

    /// Appends one record as one line.
    pub fn append<T: Serialize + ?Sized>(&mut self, record: &T) -> anyhow::Result<()> {
        let mut line = serde_json::to_vec(record)?;
        self.append_raw(&mut line)
    }

    /// Appends a line of JSON already serialized (no newline in it).
    pub fn append_raw(&mut self, line: &mut Vec<u8>) -> anyhow::Result<()> {
        line.push(b'\n');
        self.file
            .write_all(line)
            .and_then(|()| self.file.flush())
            .with_context(|| format!("cannot append to {}", self.path.display()))?;
        self.lines += 1;
        self.bytes += line.len() as u64;
        self.unsynced += 1;
        if let Some(nudge) = &self.nudge {
            self.dirty.store(true, Ordering::Release);
            if self.unsynced >= self.sync_every_lines {
                self.unsynced = 0;
                let _ = nudge.try_send(());
            }
        } else if self.unsynced >= self.sync_every_lines {
            self.sync()?;
        } else {
            self.sync_if_due()?;
        }
        Ok(())
    }

    /// Syncs if lines are waiting and `sync_interval` has passed since the last sync.
    pub fn sync_if_due(&mut self) -> anyhow::Result<()> {
        if self.nudge.is_none()
            && self.unsynced > 0
            && self.last_sync.elapsed() >= self.sync_interval
        {
            self.sync()?;
        }
        Ok(())
    }

    /// Syncs now, on this thread.
    pub fn sync(&mut self) -> anyhow::Result<()> {
        if self.unsynced > 0 || self.dirty.swap(false, Ordering::AcqRel) {
            self.file
                .sync_data()
                .with_context(|| format!("cannot sync {}", self.path.display()))?;
        }
        self.unsynced = 0;
        self.last_sync = Instant::now();
        Ok(())
    }

    /// The file's hard links: 0 once it has been deleted.
    pub fn links(&self) -> anyhow::Result<u64> {
        use std::os::unix::fs::MetadataExt;
        let meta = self
            .file
            .metadata()
            .with_context(|| format!("cannot stat {}", self.path.display()))?;
        Ok(meta.nlink())
    }

    pub fn lines(&self) -> u64 {
        self.lines
    }

    pub fn bytes(&self) -> u64 {
        self.bytes
    }
}

/// A file the syncer syncs: a handle to it, its writer's dirty flag, its path.
type SyncedFile = (File, Arc<AtomicBool>, PathBuf);

/// A thread that syncs its writers' files: every `interval` those with new lines, and at once
/// when a writer has `sync_every_lines` new lines. Stops on [`Syncer::finish`] or drop.
pub struct Syncer {
    tx: SyncSender<()>,
    stop: Arc<AtomicBool>,
    files: Arc<Mutex<Vec<SyncedFile>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Syncer {
    pub fn start(interval: Duration) -> anyhow::Result<Syncer> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<()>(1);
        let stop = Arc::new(AtomicBool::new(false));
        let files: Arc<Mutex<Vec<SyncedFile>>> = Arc::default();
        let (s, f) = (Arc::clone(&stop), Arc::clone(&files));
        let interval = interval.max(Duration::from_millis(10));
        let thread = std::thread::Builder::new()
            .name("recorder-sync".into())
            .spawn(move || {
                loop {
                    let woken = rx.recv_timeout(interval);
                    for (file, dirty, path) in f.lock().expect("syncer lock").iter() {
                        if dirty.swap(false, Ordering::AcqRel)
                            && let Err(e) = file.sync_data()
                        {
                            eprintln!("recorder: cannot sync {}: {e}", path.display());
                        }
                    }
                    if s.load(Ordering::Acquire) || woken == Err(RecvTimeoutError::Disconnected) {
                        return;
                    }
                }
            })?;
        Ok(Syncer {
            tx,
            stop,
            files,
            thread: Some(thread),
        })
    }

    /// Takes over the syncing of a writer's file.
    pub fn add(&self, writer: &mut JsonlWriter) -> anyhow::Result<()> {
        let file = writer.file.try_clone()?;
        self.files.lock().expect("syncer lock").push((
            file,
            Arc::clone(&writer.dirty),
            writer.path.clone(),
        ));
        writer.nudge = Some(self.tx.clone());
        Ok(())
    }

    /// Syncs what is pending and ends the thread.
    pub fn finish(&mut self) {
        self.stop.store(true, Ordering::Release);
        let _ = self.tx.try_send(());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Syncer {
    fn drop(&mut self) {
        self.finish();
    }
}

/// What a tolerant read found besides the records.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReadIssues {
    /// The last line, if it was torn (no newline, or not a record): ignored.
    pub torn: Option<String>,
    /// Earlier lines that were not records (line number from 1, error): skipped.
    pub skipped: Vec<(usize, String)>,
}

impl ReadIssues {
    pub fn is_clean(&self) -> bool {
        self.torn.is_none() && self.skipped.is_empty()
    }

    /// One line per issue, with the file's name.
    pub fn describe(&self, path: &Path) -> Vec<String> {
        let file = path.display();
        let mut out: Vec<String> = self
            .skipped
            .iter()
            .map(|(n, e)| format!("{file} line {n}: skipped: {e}"))
            .collect();
        if let Some(t) = &self.torn {
            out.push(format!("{file}: torn last line ignored: {t}"));
        }
        out
    }
}

/// Reads a JSON-lines file line by line, tolerating a torn end. A missing file is empty.
pub struct JsonlReader<T, R = BufReader<File>> {
    lines: Option<R>,
    number: usize,
    pub issues: ReadIssues,
    _record: std::marker::PhantomData<T>,
}

impl<T: DeserializeOwned> JsonlReader<T> {
    /// Opens the file; a symbolic link is refused (see [`super::session::open_no_follow`]).
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let lines = match super::session::open_no_follow(path) {
            Ok(f) => Some(BufReader::new(f)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
        };
        Ok(JsonlReader::with_lines(lines))
    }
}

impl<T: DeserializeOwned, R: BufRead> JsonlReader<T, R> {
    /// Reads the lines of any buffered reader as [`JsonlReader::open`] reads a file's (a
    /// file's bytes in memory, for tests and fuzzing).
    #[allow(dead_code)] // The binary reads files; fuzz/targets.rs reads bytes.
    pub fn from_reader(reader: R) -> Self {
        JsonlReader::with_lines(Some(reader))
    }

    fn with_lines(lines: Option<R>) -> Self {
        JsonlReader {
            lines,
            number: 0,
            issues: ReadIssues::default(),
            _record: std::marker::PhantomData,
        }
    }

    /// The next whole line (without its newline) and its record, or the parse error.
    fn next_line(&mut self) -> Option<(Vec<u8>, Result<T, String>)> {
        let reader = self.lines.as_mut()?;
        let mut buf = Vec::new();
        loop {
            buf.clear();
            match reader.read_until(b'\n', &mut buf) {
                Ok(0) => {
                    self.lines = None;
                    return None;
                }
                Ok(_) => {}
                Err(e) => {
                    self.issues.torn = Some(format!("read error: {e}"));
                    self.lines = None;
                    return None;
                }
            }
            self.number += 1;
            if buf.last() != Some(&b'\n') {
                self.issues.torn = Some(format!(
                    "line {}: {} bytes without a newline",
                    self.number,
                    buf.len()
                ));
                self.lines = None;
                return None;
            }
            buf.pop();
            if buf.iter().all(u8::is_ascii_whitespace) {
                continue;
            }
            let parsed = serde_json::from_slice(&buf).map_err(|e| e.to_string());
            return Some((buf, parsed));
        }
    }

    /// The next record with its line's bytes; unreadable lines are skipped and noted in
    /// `issues` (as torn when it is the last line).
    pub fn next_with_line(&mut self) -> Option<(Vec<u8>, T)> {
        loop {
            let (line, parsed) = self.next_line()?;
            match parsed {
                Ok(record) => return Some((line, record)),
                Err(e) => self.issues.skipped.push((self.number, e)),
            }
        }
    }

    /// Moves a skipped last line to `torn` once the file is read to its end.
    fn settle(&mut self) {
        if self.lines.is_none()
            && self.issues.torn.is_none()
            && let Some((n, e)) = self.issues.skipped.last().cloned()
            && n == self.number
        {
            self.issues.skipped.pop();
            self.issues.torn = Some(format!("line {n}: {e}"));
        }
    }

    /// Every record of the file, and what was wrong.
    pub fn read_all(mut self) -> (Vec<T>, ReadIssues) {
        let mut out = Vec::new();
        while let Some((_, r)) = self.next_with_line() {
            out.push(r);
        }
        self.settle();
        (out, self.issues)
    }
}

impl<T: DeserializeOwned, R: BufRead> Iterator for JsonlReader<T, R> {
    type Item = T;

    fn next(&mut self) -> Option<T> {
        let r = self.next_with_line().map(|(_, r)| r);
        if r.is_none() {
            self.settle();
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_syncer_syncs_off_the_writers_thread() {
        let dir = tempfile::tempdir().unwrap();
        let mut syncer = Syncer::start(Duration::from_millis(20)).unwrap();
        let mut w = JsonlWriter::create(&dir.path().join("s.jsonl"), 3, Duration::ZERO).unwrap();
        syncer.add(&mut w).unwrap();
        for i in 0..10 {
            w.append(&i).unwrap();
        }
        std::thread::sleep(Duration::from_millis(60));
        assert!(!w.dirty.load(Ordering::Acquire), "synced by the thread");
        w.append(&10).unwrap();
        syncer.finish();
        assert!(!w.dirty.load(Ordering::Acquire), "synced at finish");
        w.append(&11).unwrap();
        w.sync().unwrap();
        let (all, issues) = JsonlReader::<u32>::open(&dir.path().join("s.jsonl"))
            .unwrap()
            .read_all();
        assert_eq!(all, (0..12).collect::<Vec<_>>());
        assert!(issues.is_clean());
    }

    #[test]
    fn a_torn_last_line_loses_only_itself() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.jsonl");
        let mut w = JsonlWriter::create(&path, 2, Duration::from_secs(1)).unwrap();
        for i in 0..5u32 {
            w.append(&serde_json::json!({ "i": i, "s": "x".repeat(20) }))
                .unwrap();
        }
        assert_eq!(w.lines(), 5);
        assert!(JsonlWriter::create(&path, 2, Duration::from_secs(1)).is_err());
        drop(w);
        let len = std::fs::metadata(&path).unwrap().len();
        // Cut the last line in the middle: four records remain, the tear is reported.
        let f = OpenOptions::new().write(true).open(&path).unwrap();
        f.set_len(len - 10).unwrap();
        let (records, issues) = JsonlReader::<serde_json::Value>::open(&path)
            .unwrap()
            .read_all();
        assert_eq!(records.len(), 4);
        assert!(issues.torn.unwrap().contains("without a newline"));
        assert!(issues.skipped.is_empty());
        // A garbage last line with its newline (zeros after a power cut) is torn too.
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"\n\0\0\0\n").unwrap();
        let (records, issues) = JsonlReader::<serde_json::Value>::open(&path)
            .unwrap()
            .read_all();
        assert_eq!(records.len(), 4);
        assert!(issues.torn.is_some());
        assert_eq!(
            issues.skipped.len(),
            1,
            "the torn fifth line, now followed by more"
        );
        // A missing file is empty.
        let (none, issues) = JsonlReader::<serde_json::Value>::open(&dir.path().join("no"))
            .unwrap()
            .read_all();
        assert!(none.is_empty() && issues.is_clean());
    }
}
