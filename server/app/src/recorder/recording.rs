//! [`Recorder`]: one running session. Cheap on the per-frame path: a frame is one line appended
//! to `inputs.jsonl`, a Fix one line to `fixes.jsonl`; the images of every Nth frame are copied
//! to a JPEG encoder thread (at most one frame waiting: more are dropped and counted);
//! `session.json` is rewritten (atomically) and the disk budget enforced only every few
//! seconds. The syncs of `writer`'s loss bound run on the caller's thread (a few ms each, every
//! `sync_every_lines` lines).
//!
//! The recorder holds its folder's lock ([`super::lock`]) from the folder's creation to
//! [`Recorder::stop`]: every process sees the session as running, and none deletes it. If the
//! folder is deleted anyway (by hand, or by a program that ignores the lock), the next frame
//! finds its files unlinked and the recorder fails from then on, instead of writing into
//! deleted files.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use digsight_guidance::fix::{AlarmLevel, Fix};
use image::GrayImage;
use serde::{Deserialize, Serialize};

use super::lock::SessionLock;
use super::records::{EventRecord, FrameRecord};
use super::session::{
    CONFIG_DIR, Counts, EVENTS_FILE, FIXES_FILE, IMAGES_DIR, INPUTS_FILE, SessionMeta, copy_config,
    create_session_dir, validate_id,
};
use super::store::SessionStore;
use super::writer::{JsonlWriter, Syncer};
use crate::estimation::CameraDetections;
use crate::pipeline::now_s;
use crate::site::SiteConfig;

/// How often `session.json` is rewritten while recording.
const META_INTERVAL: Duration = Duration::from_secs(5);
/// How often the disk budget is enforced while recording.
const BUDGET_INTERVAL: Duration = Duration::from_secs(30);

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RecorderSettings {
    /// Record the camera images of every Nth frame (0: none).
    pub image_every_n_frames: u64,
    /// JPEG quality, 1–100.
    pub jpeg_quality: u8,
    /// `sync_data` each file after this many lines …
    pub sync_every_lines: u64,
    /// … or once this many seconds have passed since its last sync (see `writer`'s loss bound).
    pub sync_interval_s: f64,
    /// All sessions together (the running one included) are kept under this many bytes by
    /// deleting the oldest finished ones; 0: no budget.
    pub budget_bytes: u64,
}

impl Default for RecorderSettings {
    fn default() -> Self {
        RecorderSettings {
            image_every_n_frames: 10,
            jpeg_quality: 80,
            sync_every_lines: 50,
            sync_interval_s: 2.0,
            budget_bytes: 20 << 30,
        }
    }
}

/// A session being recorded. Stopped by [`Recorder::stop`] or when dropped.
pub struct Recorder {
    dir: PathBuf,
    root: PathBuf,
    /// Held until [`Recorder::stop`] (None after it).
    lock: Option<SessionLock>,
    /// Why the recorder no longer writes (its folder was deleted under it).
    lost: Option<String>,
    settings: RecorderSettings,
    meta: SessionMeta,
    inputs: JsonlWriter,
    fixes: JsonlWriter,
    events: JsonlWriter,
    last_meta: Instant,
    last_budget: Instant,
    /// Per camera: did the last frame have an image (None before the first frame).
    delivering: Vec<Option<bool>>,
    alarm: Option<AlarmLevel>,
    encoder: ImageEncoder,
    syncer: Syncer,
    stopped: bool,
}

impl Recorder {
    /// Starts a session under `root`: its folder, `config/`, `session.json` and a `start`
    /// event; then enforces the disk budget (never on this session).
    pub fn start(
        root: &Path,
        site: &SiteConfig,
        source_description: &str,
        settings: RecorderSettings,
    ) -> anyhow::Result<Recorder> {
        let start = now_s();
        let (id, dir) = create_session_dir(root, start)?;
        let lock = SessionLock::new_session(&dir)
            .with_context(|| format!("{}: cannot lock the new session", dir.display()))?;
        let (site_file, config_files) = match copy_config(&site.path, &dir.join(CONFIG_DIR)) {
            Ok(c) => c,
            Err(e) => {
                // No session.json yet: a folder no listing (nor the budget) would ever see.
                let _ = std::fs::remove_dir_all(&dir);
                return Err(e.context(format!("{}: copying the configuration", dir.display())));
            }
        };
        let cameras: Vec<String> = site.cameras.iter().map(|c| c.name.clone()).collect();
        let image_dirs = cameras
            .iter()
            .enumerate()
            .map(|(i, c)| {
                if validate_id(c).is_ok() {
                    c.clone()
                } else {
                    format!("camera{i}")
                }
            })
            .collect();
        let sync = Duration::from_secs_f64(settings.sync_interval_s.max(0.0));
        let n = settings.sync_every_lines;
        let meta = SessionMeta {
            id,
            start_time: start,
            end_time: None,
            digsight_version: env!("CARGO_PKG_VERSION").into(),
            source: source_description.into(),
            site_file,
            cameras: cameras.clone(),
            image_dirs,
            counts: Counts::default(),
            closed: false,
            settings: serde_json::to_value(&settings)?,
            config_files,
        };
        let (dir_for_encoder, settings_quality) =
            (dir.join(IMAGES_DIR), settings.jpeg_quality.clamp(1, 100));
        // Created here, so that the encoder creates only the cameras' folders in it and never
        // recreates a session folder deleted under it.
        std::fs::create_dir(&dir_for_encoder)
            .with_context(|| format!("cannot create {}", dir_for_encoder.display()))?;
        let mut recorder = Recorder {
            inputs: JsonlWriter::create(&dir.join(INPUTS_FILE), n, sync)?,
            fixes: JsonlWriter::create(&dir.join(FIXES_FILE), n, sync)?,
            events: JsonlWriter::create(&dir.join(EVENTS_FILE), n, sync)?,
            root: root.to_owned(),
            dir,
            lock: Some(lock),
            lost: None,
            settings,
            meta,
            last_meta: Instant::now(),
            last_budget: Instant::now(),
            delivering: vec![None; cameras.len()],
            alarm: None,
            encoder: ImageEncoder::start(&dir_for_encoder, settings_quality)?,
            syncer: Syncer::start(sync)?,
            stopped: false,
        };
        for w in [
            &mut recorder.inputs,
            &mut recorder.fixes,
            &mut recorder.events,
        ] {
            recorder.syncer.add(w)?;
        }
        recorder.meta.write(&recorder.dir)?;
        // The new files' names survive a power cut too.
        std::fs::File::open(&recorder.dir)?.sync_all()?;
        recorder.event("start", &format!("recording {source_description}"))?;
        recorder.enforce_budget()?;
        Ok(recorder)
    }

    pub fn id(&self) -> &str {
        &self.meta.id
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn meta(&self) -> &SessionMeta {
        &self.meta
    }

    /// Records one frame's inputs to the estimator: its detections per camera (site order) and
    /// reading; and, every `image_every_n_frames` frames, its images (grey JPEG). Notes cameras
    /// going down or coming back as events.
    pub fn record_frame(
        &mut self,
        frame: u64,
        time: f64,
        reading: Option<f64>,
        seen: &[CameraDetections],
        images: Option<&[Option<GrayImage>]>,
    ) -> anyhow::Result<()> {
        self.still_recording()?;
        self.inputs
            .append(&FrameRecord::new(frame, time, reading, seen))?;
        // Images of the session's 1st, (N+1)th, … frame.
        let every = self.settings.image_every_n_frames;
        let with_images = every > 0 && self.meta.counts.frames.is_multiple_of(every);
        self.meta.counts.frames += 1;
        for (i, s) in seen.iter().enumerate().take(self.delivering.len()) {
            let now = s.is_some();
            if self.delivering[i] != Some(now) {
                if self.delivering[i].is_some() || !now {
                    let name = &self.meta.cameras[i];
                    let (kind, what) = if now {
                        ("camera_up", "delivering again")
                    } else {
                        ("camera_down", "no image")
                    };
                    self.event(kind, &format!("camera {name}: {what} (frame {frame})"))?;
                }
                self.delivering[i] = Some(now);
            }
        }
        if let Some(images) = images.filter(|_| with_images) {
            self.write_images(frame, images);
        }
        self.housekeeping()
    }

    /// Hands the images to the encoder thread; drops them (counted) if it is still busy.
    fn write_images(&mut self, frame: u64, images: &[Option<GrayImage>]) {
        let job = ImageJob {
            frame,
            images: images
                .iter()
                .zip(&self.meta.image_dirs)
                .filter_map(|(image, camera)| Some((camera.clone(), image.clone()?)))
                .collect(),
        };
        self.encoder.send(job);
    }

    /// Records a Fix as given (the replay compares Fixes without the sender's `age_s` and
    /// `sequence`, so stamped or not does not matter). A change of the alarm level is an event.
    pub fn record_fix(&mut self, fix: &Fix) -> anyhow::Result<()> {
        self.still_recording()?;
        self.fixes.append(fix)?;
        self.meta.counts.fixes += 1;
        if self.alarm != Some(fix.alarm) {
            if let Some(before) = self.alarm {
                let name = |a: AlarmLevel| serde_json::to_string(&a).unwrap_or_default();
                self.event(
                    "alarm",
                    &format!(
                        "alarm {} → {} (frame {})",
                        name(before).trim_matches('"'),
                        name(fix.alarm).trim_matches('"'),
                        fix.frame
                    ),
                )?;
            }
            self.alarm = Some(fix.alarm);
        }
        Ok(())
    }

    /// Records an event (`kind`: e.g. `source_ended`, `camera_down`; free `message`).
    pub fn event(&mut self, kind: &str, message: &str) -> anyhow::Result<()> {
        self.still_recording()?;
        self.events.append(&EventRecord {
            time: now_s(),
            kind: kind.into(),
            message: message.into(),
        })?;
        self.meta.counts.events += 1;
        Ok(())
    }

    /// Fails once the session's folder has been found deleted.
    fn still_recording(&self) -> anyhow::Result<()> {
        match &self.lost {
            Some(why) => bail!("session {}: not recording: {why}", self.meta.id),
            None => Ok(()),
        }
    }

    /// Notices a folder deleted under the recorder: a deleted folder or an unlinked file has
    /// no links left (two `fstat`s a frame: negligible beside the JSON of a frame).
    fn check_not_deleted(&mut self) -> anyhow::Result<()> {
        let folder_gone = match &self.lock {
            Some(lock) => lock.deleted()?,
            None => false,
        };
        let file_gone = self.inputs.links()? == 0;
        if folder_gone || file_gone {
            let why = format!(
                "its folder {} was deleted while it recorded",
                self.dir.display()
            );
            eprintln!("recorder: session {}: {why}; recording stops", self.meta.id);
            self.lost = Some(why);
            self.still_recording()?;
        }
        Ok(())
    }

    fn housekeeping(&mut self) -> anyhow::Result<()> {
        self.check_not_deleted()?;
        if self.last_meta.elapsed() >= META_INTERVAL {
            self.last_meta = Instant::now();
            self.encoder.count(&mut self.meta.counts);
            self.meta.write(&self.dir)?;
        }
        if self.last_budget.elapsed() >= BUDGET_INTERVAL {
            self.last_budget = Instant::now();
            self.enforce_budget()?;
        }
        Ok(())
    }

    /// Deletes the oldest finished sessions until all are under the budget; an event for each.
    fn enforce_budget(&mut self) -> anyhow::Result<()> {
        if self.settings.budget_bytes == 0 {
            return Ok(());
        }
        let deleted = SessionStore::new(&self.root)
            .enforce_budget(self.settings.budget_bytes, Some(&self.meta.id))
            .context("the disk budget")?;
        for id in deleted {
            self.event("budget", &format!("deleted session {id} (disk budget)"))?;
        }
        Ok(())
    }

    /// Ends the session: a `stop` event, every file synced, `session.json` closed. Idempotent.
    pub fn stop(&mut self) -> anyhow::Result<()> {
        if self.stopped {
            return Ok(());
        }
        self.stopped = true;
        if self.lost.is_some() {
            self.encoder.finish();
            self.lock = None;
            return self.still_recording();
        }
        let result = (|| {
            self.encoder.finish();
            self.encoder.count(&mut self.meta.counts);
            self.event("stop", "recording stopped")?;
            self.syncer.finish();
            self.inputs.sync()?;
            self.fixes.sync()?;
            self.events.sync()?;
            self.meta.end_time = Some(now_s());
            self.meta.closed = true;
            self.meta.write(&self.dir)
        })();
        // Released last: the session is "running" until session.json says it is closed.
        self.lock = None;
        result
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if let Err(e) = self.stop() {
            eprintln!("recorder: stopping session {}: {e:#}", self.meta.id);
        }
    }
}

/// One frame's images to encode: (folder under `images/`, image).
struct ImageJob {
    frame: u64,
    images: Vec<(String, GrayImage)>,
}

/// The JPEG encoder's thread: images are encoded and written off the per-frame path. It holds
/// at most one frame's images waiting; more are dropped (and counted), never queued without
/// bound.
struct ImageEncoder {
    tx: Option<std::sync::mpsc::SyncSender<ImageJob>>,
    thread: Option<std::thread::JoinHandle<()>>,
    written: Arc<AtomicU64>,
    /// Dropped at the hand-over, or failed to encode or write.
    failed: Arc<AtomicU64>,
}

impl ImageEncoder {
    fn start(dir: &Path, quality: u8) -> anyhow::Result<ImageEncoder> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<ImageJob>(1);
        let written = Arc::new(AtomicU64::new(0));
        let failed = Arc::new(AtomicU64::new(0));
        let (w, f, dir) = (Arc::clone(&written), Arc::clone(&failed), dir.to_owned());
        let thread = std::thread::Builder::new()
            .name("recorder-jpeg".into())
            .spawn(move || {
                crate::background::lower_this_thread();
                for job in rx {
                    for (camera, image) in job.images {
                        match write_jpeg(&dir.join(&camera), job.frame, &image, quality) {
                            Ok(()) => w.fetch_add(1, Ordering::Relaxed),
                            Err(e) => {
                                eprintln!("recorder: frame {} camera {camera}: {e:#}", job.frame);
                                f.fetch_add(1, Ordering::Relaxed)
                            }
                        };
                    }
                }
            })?;
        Ok(ImageEncoder {
            tx: Some(tx),
            thread: Some(thread),
            written,
            failed,
        })
    }

    /// Hands the job over, or drops it (counted) when the encoder is busy or finished.
    fn send(&self, job: ImageJob) {
        let n = job.images.len() as u64;
        let sent = match &self.tx {
            Some(tx) => tx.try_send(job).is_ok(),
            None => false,
        };
        if !sent {
            self.failed.fetch_add(n, Ordering::Relaxed);
        }
    }

    /// Waits for the images handed over so far.
    fn finish(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    fn count(&self, counts: &mut Counts) {
        counts.images = self.written.load(Ordering::Relaxed);
        counts.images_dropped = self.failed.load(Ordering::Relaxed);
    }
}

/// `<dir>/<frame>.jpg`, whole: written beside, then renamed into place.
fn write_jpeg(dir: &Path, frame: u64, image: &GrayImage, quality: u8) -> anyhow::Result<()> {
    // Not `create_dir_all`: that would recreate a session folder deleted under the recorder.
    match std::fs::create_dir(dir) {
        Err(e) if e.kind() != std::io::ErrorKind::AlreadyExists => {
            return Err(e).with_context(|| format!("cannot create {}", dir.display()));
        }
        _ => {}
    }
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, quality)
        .encode_image(image)
        .context("JPEG encoding")?;
    let target = dir.join(format!("{frame:06}.jpg"));
    let temp = dir.join(format!(".{frame:06}.jpg.partial"));
    std::fs::write(&temp, &jpeg)
        .and_then(|()| std::fs::rename(&temp, &target))
        .with_context(|| format!("cannot write {}", target.display()))
}
