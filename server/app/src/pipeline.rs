//! The live pipeline: a frame source (the simulator, or a frame folder played at a rate) on its
//! own thread, the estimator on another, a bounded hand-over between them that keeps the newest
//! frame and drops older ones (latency must not grow when the estimator falls behind), and what
//! the server publishes: the newest Fix and the pipeline's status (frame rates, per-stage
//! timings, drops). Nothing here runs on the async runtime.

use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use digsight_guidance::fix::Fix;
use image::GrayImage;
use serde::Serialize;
use tokio::sync::watch;

use crate::estimation::{CameraDetections, Estimator};
use crate::frames::{FrameFolder, load_frame, read_sensors};
use crate::potentiometer::PotentiometerInput;
use crate::recorder::Recorder;
use crate::recorder::records::FrameRecord;
use crate::recorder::session::IMAGES_DIR;
use crate::recorder::writer::JsonlReader;
use crate::shared_fix::SharedFix;
use crate::sim::SimSource;
use crate::site::SiteConfig;
use crate::visualiser::{TagOutline, VisualFrame, Visualiser};

/// Seconds since the Unix epoch, now.
pub fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// One instant of every camera and the potentiometer.
pub struct Captured {
    pub frame: u64,
    /// Capture time, s since the Unix epoch.
    pub time: f64,
    pub images: Vec<Option<GrayImage>>,
    pub reading: Option<f64>,
    /// What each camera saw, when the source already knows it (a replayed session): the
    /// detector is then skipped, and `images` only serve the visualiser.
    pub detections: Option<Vec<CameraDetections>>,
}

/// Where frames come from.
pub enum Source {
    /// The simulated excavator: frames rendered on demand at `rate_hz`.
    Sim {
        source: Box<SimSource>,
        rate_hz: f64,
    },
    /// A frame folder (the offline layout) played once at `rate_hz`; then the source is done,
    /// as a camera that stops delivering is.
    Folder {
        frames: Vec<(u64, Vec<Option<PathBuf>>)>,
        readings: std::collections::BTreeMap<u64, f64>,
        rate_hz: f64,
        /// Play it again and again (frame numbers go on counting), for demos and benches.
        repeat: bool,
    },
    /// Live cameras over V4L2, their frames paired by capture time.
    V4l(Box<crate::v4l_source::V4lSource>),
    /// A recorded session's inputs (what each camera saw, the readings) at their recorded
    /// pace times `speed`, their capture times moved to now: the estimator runs again, with
    /// this server's configuration, on what the cameras saw then.
    Replay {
        session: PathBuf,
        inputs: Box<JsonlReader<FrameRecord>>,
        cameras: Vec<String>,
        speed: f64,
    },
}

impl Source {
    pub fn folder(
        dir: &std::path::Path,
        cameras: &[String],
        rate_hz: f64,
        repeat: bool,
    ) -> anyhow::Result<Source> {
        let folder = FrameFolder::scan(dir, cameras)?;
        if repeat && folder.frames.is_empty() {
            anyhow::bail!("{}: no frames to repeat", dir.display());
        }
        Ok(Source::Folder {
            frames: folder.frames.into_iter().collect(),
            readings: read_sensors(dir)?,
            rate_hz,
            repeat,
        })
    }

    pub fn describe(&self) -> String {
        match self {
            Source::Sim { rate_hz, .. } => format!("sim ({rate_hz} Hz)"),
            Source::Folder {
                frames,
                rate_hz,
                repeat,
                ..
            } => {
                let again = if *repeat { ", repeated" } else { "" };
                format!("frames ({} frames at {rate_hz} Hz{again})", frames.len())
            }
            Source::V4l(v) => v.describe(),
            Source::Replay { session, speed, .. } => {
                format!("replay of {} at {speed}x", session.display())
            }
        }
    }
}

/// Per-stage timings and counts, as `/api/status` and `/metrics` report them.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PipelineStatus {
    pub source: String,
    /// "running", "ended" (a frame folder played out), or "failed: …".
    pub state: String,
    pub frames_captured: u64,
    pub frames_estimated: u64,
    /// Frames the estimator never saw because a newer one replaced them.
    pub frames_dropped: u64,
    /// Frames per second over the last few seconds.
    pub capture_rate_hz: f64,
    pub estimate_rate_hz: f64,
    /// Last frame's stage times, ms.
    pub capture_ms: f64,
    /// Detection and refinement of every camera (in parallel), then the solve and guidance;
    /// `estimate_ms` is the whole estimator stage, recording and hand-over included.
    pub detect_ms: f64,
    pub solve_ms: f64,
    pub estimate_ms: f64,
    /// Capture → Fix published, ms.
    pub latency_ms: f64,
    /// Per camera: did the last frame have an image.
    pub cameras: Vec<CameraStatus>,
    pub last_fix_time: Option<f64>,
    /// The last failure to record, if any (recording never stops guidance).
    pub recorder_error: Option<String>,
    /// The session being recorded.
    pub session: Option<String>,
    /// Frames the Rerun visualiser dropped because it was behind (None: no visualiser).
    pub visualiser_dropped: Option<u64>,
    /// The live potentiometer input, if one replaces the source's readings.
    pub potentiometer: Option<crate::potentiometer::InputStatus>,
    /// How live cameras' frames were paired (None: a source that delivers them together).
    pub pairing: Option<crate::v4l_source::PairingStats>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CameraStatus {
    pub name: String,
    pub delivering: bool,
    /// Why it is not delivering (a live camera's device error and when it retries).
    pub reason: Option<String>,
    /// Settings its device would not take; it still delivers.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

/// What the server may ask of the estimator thread; applied before its next frame.
pub enum Command {
    SetDesign(Box<digsight_guidance::design::Design>),
}

/// What the pipeline shares with the server.
#[derive(Clone)]
pub struct Published {
    /// The newest Fix, serialised once for every stream client.
    pub fix: watch::Receiver<Option<Arc<SharedFix>>>,
    pub status: Arc<Mutex<PipelineStatus>>,
    pub commands: std::sync::mpsc::Sender<Command>,
}

/// A one-slot hand-over: `put` replaces what is there (counting it as dropped), `take` waits.
struct Slot {
    state: Mutex<SlotState>,
    ready: Condvar,
}

#[derive(Default)]
struct SlotState {
    frame: Option<Captured>,
    /// The source has delivered its last frame: take what is there, then end.
    closed: bool,
    /// The server is stopping: end now.
    stopped: bool,
}

impl Slot {
    fn put(&self, c: Captured) -> bool {
        let mut guard = self.state.lock().expect("slot lock");
        if guard.stopped {
            return false;
        }
        let dropped = guard.frame.replace(c).is_some();
        self.ready.notify_one();
        dropped
    }

    fn close(&self) {
        self.state.lock().expect("slot lock").closed = true;
        self.ready.notify_one();
    }

    fn stop(&self) {
        self.state.lock().expect("slot lock").stopped = true;
        self.ready.notify_one();
    }

    fn stopped(&self) -> bool {
        self.state.lock().expect("slot lock").stopped
    }

    fn take(&self) -> Option<Captured> {
        let mut guard = self.state.lock().expect("slot lock");
        loop {
            if guard.stopped {
                return None;
            }
            if let Some(c) = guard.frame.take() {
                return Some(c);
            }
            if guard.closed {
                return None;
            }
            guard = self.ready.wait(guard).expect("slot lock");
        }
    }
}

/// Stops the estimator thread when the server stops, so that the session and the visualiser
/// end cleanly (their last lines written, the `.rrd` flushed).
pub struct Running {
    slot: Arc<Slot>,
    estimator: Option<std::thread::JoinHandle<()>>,
}

impl Running {
    pub fn stop(mut self) {
        self.slot.stop();
        if let Some(thread) = self.estimator.take() {
            let _ = thread.join();
        }
    }
}

/// A rate over the last few events.
struct Rate(std::collections::VecDeque<Instant>);

impl Rate {
    fn tick(&mut self) -> f64 {
        let now = Instant::now();
        self.0.push_back(now);
        while self.0.len() > 10 {
            self.0.pop_front();
        }
        match (self.0.front(), self.0.len()) {
            (Some(first), n) if n > 1 => (n - 1) as f64 / now.duration_since(*first).as_secs_f64(),
            _ => 0.0,
        }
    }
}

/// Starts the pipeline's threads; they run until [`Running::stop`] (or the source ends).
pub fn start(
    site: SiteConfig,
    source: Source,
    potentiometer: Option<PotentiometerInput>,
    recorder: Option<Recorder>,
    visualiser: Option<Visualiser>,
) -> anyhow::Result<(Published, Running)> {
    let cameras: Vec<String> = site.cameras.iter().map(|c| c.name.clone()).collect();
    let estimator = Estimator::new(site).context("setting up the estimator")?;
    let status = Arc::new(Mutex::new(PipelineStatus {
        session: recorder.as_ref().map(|r| r.id().to_string()),
        source: source.describe(),
        state: "running".into(),
        cameras: cameras
            .iter()
            .map(|name| CameraStatus {
                name: name.clone(),
                delivering: false,
                reason: None,
                warnings: Vec::new(),
            })
            .collect(),
        ..PipelineStatus::default()
    }));
    let (fix_tx, fix_rx) = watch::channel(None);
    let slot = Arc::new(Slot {
        state: Mutex::new(SlotState::default()),
        ready: Condvar::new(),
    });

    let capture_slot = Arc::clone(&slot);
    let capture_status = Arc::clone(&status);
    std::thread::Builder::new()
        .name("capture".into())
        .spawn(move || capture_loop(source, potentiometer, &capture_slot, &capture_status))?;

    let (commands, inbox) = std::sync::mpsc::channel::<Command>();
    let mut stage = EstimateStage {
        estimator,
        recorder,
        visualiser,
        status: Arc::clone(&status),
        fix: fix_tx,
        rate: Rate(Default::default()),
    };
    let estimate_slot = Arc::clone(&slot);
    let estimator = std::thread::Builder::new()
        .name("estimate".into())
        .spawn(move || {
            while let Some(c) = estimate_slot.take() {
                while let Ok(command) = inbox.try_recv() {
                    stage.apply(command);
                }
                stage.frame(&c);
            }
            stage.end(!estimate_slot.stopped());
        })?;
    Ok((
        Published {
            fix: fix_rx,
            status,
            commands,
        },
        Running {
            slot,
            estimator: Some(estimator),
        },
    ))
}

/// The estimator thread's state: one frame at a time through detection, the recorder, the
/// estimator, the published Fix and the visualiser.
struct EstimateStage {
    estimator: Estimator,
    recorder: Option<Recorder>,
    visualiser: Option<Visualiser>,
    status: Arc<Mutex<PipelineStatus>>,
    fix: watch::Sender<Option<Arc<SharedFix>>>,
    rate: Rate,
}

impl EstimateStage {
    fn apply(&mut self, command: Command) {
        match command {
            Command::SetDesign(design) => {
                let copy = self.visualiser.as_ref().map(|_| (*design).clone());
                match self.estimator.set_design(*design) {
                    Ok(()) => {
                        if let (Some(v), Some(d)) = (&self.visualiser, copy) {
                            v.design(d);
                        }
                    }
                    Err(e) => {
                        self.status.lock().expect("status lock").state = format!("failed: {e:#}")
                    }
                }
            }
        }
    }

    fn frame(&mut self, c: &Captured) {
        let started = Instant::now();
        let result = self.estimate_and_record(c);
        let estimate_ms = started.elapsed().as_secs_f64() * 1e3;
        let mut s = self.status.lock().expect("status lock");
        match result {
            Ok((fix, recording_error)) => {
                s.recorder_error = recording_error;
                if let Some(fix) = fix {
                    s.last_fix_time = Some(fix.time);
                    let _ = self.fix.send(Some(Arc::new(SharedFix::new(fix))));
                }
            }
            Err(e) => s.state = format!("failed: frame {}: {e:#}", c.frame),
        }
        s.frames_estimated += 1;
        s.estimate_ms = estimate_ms;
        s.estimate_rate_hz = self.rate.tick();
        s.latency_ms = (now_s() - c.time) * 1e3;
        s.visualiser_dropped = self.visualiser.as_ref().map(Visualiser::dropped);
    }

    /// One frame through detection, the recorder (its inputs), the estimator, the recorder
    /// again (its Fix) and the visualiser: the Fix, and what went wrong recording (recording
    /// never stops guidance).
    fn estimate_and_record(
        &mut self,
        c: &Captured,
    ) -> anyhow::Result<(Option<Arc<Fix>>, Option<String>)> {
        let detecting = Instant::now();
        let seen = match &c.detections {
            Some(seen) => seen.clone(),
            None => self.estimator.detect_all_at(&c.images, c.time)?,
        };
        let detect_ms = detecting.elapsed().as_secs_f64() * 1e3;
        let mut recording_error = None;
        if let Some(r) = self.recorder.as_mut()
            && let Err(e) = r.record_frame(c.frame, c.time, c.reading, &seen, Some(&c.images))
        {
            recording_error = Some(format!("{e:#}"));
        }
        let solving = Instant::now();
        let result = self
            .estimator
            .estimate_detections(c.frame, &seen, c.reading, c.time)?;
        let solve_ms = solving.elapsed().as_secs_f64() * 1e3;
        {
            let mut s = self.status.lock().expect("status lock");
            s.detect_ms = detect_ms;
            s.solve_ms = solve_ms;
        }
        if let (Some(r), Some(fix)) = (self.recorder.as_mut(), &result.fix)
            && let Err(e) = r.record_fix(fix)
        {
            recording_error = Some(format!("{e:#}"));
        }
        let fix = result.fix.map(Arc::new);
        if let Some(v) = &self.visualiser {
            v.frame(VisualFrame {
                frame: c.frame,
                time: c.time,
                images: if v.wants_images(c.frame) {
                    c.images.clone()
                } else {
                    Vec::new()
                },
                tags: seen
                    .iter()
                    .map(|s| s.as_ref().map(|(d, _)| outlines(d)))
                    .collect(),
                poses: result.poses,
                rms_reprojection_px: result.rms_reprojection_px,
                fix: fix.clone(),
            });
        }
        Ok((fix, recording_error))
    }

    fn end(mut self, source_ended: bool) {
        if let Some(r) = self.recorder.as_mut() {
            if source_ended {
                let _ = r.event("source_ended", "the frame source delivered its last frame");
            }
            let _ = r.stop();
        }
        if let Some(v) = self.visualiser.as_mut() {
            v.stop();
        }
    }
}

fn outlines(detections: &[digsight_vision::Detection]) -> Vec<TagOutline> {
    detections
        .iter()
        .map(|d| TagOutline {
            label: format!("{}:{}", d.family, d.id),
            corners: d.corners,
        })
        .collect()
}

fn capture_loop(
    source: Source,
    potentiometer: Option<PotentiometerInput>,
    slot: &Slot,
    status: &Mutex<PipelineStatus>,
) {
    let mut rate = Rate(Default::default());
    let mut publish = |mut c: Captured, capture_ms: f64| {
        // A live input replaces the source's own readings, paired by capture time.
        if let Some(input) = &potentiometer {
            c.reading = input.reading_at(c.time);
        }
        let mut s = status.lock().expect("status lock");
        s.potentiometer = potentiometer.as_ref().map(PotentiometerInput::status);
        for (i, camera) in s.cameras.iter_mut().enumerate() {
            camera.delivering = match &c.detections {
                Some(seen) => seen.get(i).is_some_and(Option::is_some),
                None => c.images.get(i).is_some_and(Option::is_some),
            };
        }
        s.frames_captured += 1;
        s.capture_ms = capture_ms;
        s.capture_rate_hz = rate.tick();
        drop(s);
        if slot.put(c) {
            status.lock().expect("status lock").frames_dropped += 1;
        }
    };
    let fail =
        |e: anyhow::Error| status.lock().expect("status lock").state = format!("failed: {e:#}");
    match source {
        Source::Sim { source, rate_hz } => {
            let period = Duration::from_secs_f64(1.0 / rate_hz);
            let start = Instant::now();
            for n in 0u64.. {
                let started = Instant::now();
                match source.frame(n) {
                    Ok(f) => publish(
                        Captured {
                            frame: f.frame,
                            // Rendering stands in for the exposure: the frame is "captured"
                            // when its images exist, so its age counts from here.
                            time: now_s(),
                            images: f.images,
                            reading: Some(f.reading),
                            detections: None,
                        },
                        started.elapsed().as_secs_f64() * 1e3,
                    ),
                    Err(e) => return fail(e),
                }
                let next = start + period * (n as u32 + 1);
                if let Some(wait) = next.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
        }
        Source::Folder {
            frames,
            readings,
            rate_hz,
            repeat,
        } => {
            let period = Duration::from_secs_f64(1.0 / rate_hz);
            let length = frames.iter().map(|(n, _)| n + 1).max().unwrap_or(0);
            let start = Instant::now();
            let mut k = 0u32;
            for round in 0u64.. {
                for (n, paths) in &frames {
                    let started = Instant::now();
                    match load_frame(paths) {
                        Ok(images) => publish(
                            Captured {
                                frame: round * length + n,
                                time: now_s(),
                                images,
                                reading: readings.get(n).copied(),
                                detections: None,
                            },
                            started.elapsed().as_secs_f64() * 1e3,
                        ),
                        Err(e) => return fail(e),
                    }
                    k += 1;
                    // On a fixed schedule, so that the rate holds whatever loading costs.
                    let next = start + period * k;
                    std::thread::sleep(next.saturating_duration_since(Instant::now()));
                }
                if !repeat {
                    break;
                }
            }
            status.lock().expect("status lock").state = "ended".into();
            slot.close();
        }
        Source::V4l(cameras) => {
            if let Err(e) = cameras.run(&mut publish, status) {
                fail(e);
            }
        }
        Source::Replay {
            session,
            inputs,
            cameras,
            speed,
        } => {
            let started = (Instant::now(), now_s());
            let mut first = None;
            for record in *inputs {
                let first = *first.get_or_insert(record.time);
                let offset = ((record.time - first) / speed).max(0.0);
                let due = started.0 + Duration::from_secs_f64(offset);
                std::thread::sleep(due.saturating_duration_since(Instant::now()));
                let loading = Instant::now();
                publish(
                    Captured {
                        frame: record.frame,
                        time: started.1 + offset,
                        images: recorded_images(&session, &cameras, record.frame),
                        reading: record.reading,
                        detections: Some(record.detections()),
                    },
                    loading.elapsed().as_secs_f64() * 1e3,
                );
            }
            status.lock().expect("status lock").state = "ended".into();
            slot.close();
        }
    }
}

/// The images a session kept of a frame (every Nth), for the visualiser.
fn recorded_images(
    session: &std::path::Path,
    cameras: &[String],
    frame: u64,
) -> Vec<Option<GrayImage>> {
    cameras
        .iter()
        .map(|c| {
            let path = session
                .join(IMAGES_DIR)
                .join(c)
                .join(format!("{frame:06}.jpg"));
            let mut bytes = Vec::new();
            // A link in a session's images is not followed (recorder::session::open_no_follow).
            crate::recorder::session::open_no_follow(&path)
                .and_then(|mut f| std::io::Read::read_to_end(&mut f, &mut bytes))
                .ok()?;
            image::load_from_memory(&bytes).ok().map(|i| i.to_luma8())
        })
        .collect()
}
