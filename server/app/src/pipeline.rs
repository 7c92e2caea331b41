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

use crate::estimation::Estimator;
use crate::frames::{FrameFolder, load_frame, read_sensors};
use crate::potentiometer::PotentiometerInput;
use crate::recorder::Recorder;
use crate::sim::SimSource;
use crate::site::SiteConfig;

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
    },
}

impl Source {
    pub fn folder(
        dir: &std::path::Path,
        cameras: &[String],
        rate_hz: f64,
    ) -> anyhow::Result<Source> {
        let folder = FrameFolder::scan(dir, cameras)?;
        Ok(Source::Folder {
            frames: folder.frames.into_iter().collect(),
            readings: read_sensors(dir)?,
            rate_hz,
        })
    }

    pub fn describe(&self) -> String {
        match self {
            Source::Sim { rate_hz, .. } => format!("sim ({rate_hz} Hz)"),
            Source::Folder {
                frames, rate_hz, ..
            } => {
                format!("frames ({} frames at {rate_hz} Hz)", frames.len())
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
    /// The live potentiometer input, if one replaces the source's readings.
    pub potentiometer: Option<crate::potentiometer::InputStatus>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CameraStatus {
    pub name: String,
    pub delivering: bool,
}

/// What the server may ask of the estimator thread; applied before its next frame.
pub enum Command {
    SetDesign(Box<digsight_guidance::design::Design>),
}

/// What the pipeline shares with the server.
#[derive(Clone)]
pub struct Published {
    pub fix: watch::Receiver<Option<Arc<Fix>>>,
    pub status: Arc<Mutex<PipelineStatus>>,
    pub commands: std::sync::mpsc::Sender<Command>,
}

/// A one-slot hand-over: `put` replaces what is there (counting it as dropped), `take` waits.
struct Slot {
    frame: Mutex<(Option<Captured>, bool)>,
    ready: Condvar,
}

impl Slot {
    fn put(&self, c: Captured) -> bool {
        let mut guard = self.frame.lock().expect("slot lock");
        let dropped = guard.0.replace(c).is_some();
        self.ready.notify_one();
        dropped
    }

    fn close(&self) {
        self.frame.lock().expect("slot lock").1 = true;
        self.ready.notify_one();
    }

    fn take(&self) -> Option<Captured> {
        let mut guard = self.frame.lock().expect("slot lock");
        loop {
            if let Some(c) = guard.0.take() {
                return Some(c);
            }
            if guard.1 {
                return None;
            }
            guard = self.ready.wait(guard).expect("slot lock");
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

/// Starts the pipeline's threads; they run until the process ends (or the source ends).
pub fn start(
    site: SiteConfig,
    source: Source,
    potentiometer: Option<PotentiometerInput>,
    mut recorder: Option<Recorder>,
) -> anyhow::Result<Published> {
    let cameras: Vec<String> = site.cameras.iter().map(|c| c.name.clone()).collect();
    let mut estimator = Estimator::new(site).context("setting up the estimator")?;
    let status = Arc::new(Mutex::new(PipelineStatus {
        session: recorder.as_ref().map(|r| r.id().to_string()),
        source: source.describe(),
        state: "running".into(),
        cameras: cameras
            .iter()
            .map(|name| CameraStatus {
                name: name.clone(),
                delivering: false,
            })
            .collect(),
        ..PipelineStatus::default()
    }));
    let (fix_tx, fix_rx) = watch::channel(None);
    let slot = Arc::new(Slot {
        frame: Mutex::new((None, false)),
        ready: Condvar::new(),
    });

    let capture_slot = Arc::clone(&slot);
    let capture_status = Arc::clone(&status);
    std::thread::Builder::new()
        .name("capture".into())
        .spawn(move || capture_loop(source, potentiometer, &capture_slot, &capture_status))?;

    let estimate_status = Arc::clone(&status);
    let (commands, inbox) = std::sync::mpsc::channel::<Command>();
    std::thread::Builder::new()
        .name("estimate".into())
        .spawn(move || {
            let mut rate = Rate(Default::default());
            while let Some(c) = slot.take() {
                while let Ok(command) = inbox.try_recv() {
                    match command {
                        Command::SetDesign(design) => {
                            if let Err(e) = estimator.set_design(*design) {
                                estimate_status.lock().expect("status lock").state =
                                    format!("failed: {e:#}");
                            }
                        }
                    }
                }
                let started = Instant::now();
                let result = estimate_and_record(&mut estimator, recorder.as_mut(), &c);
                let estimate_ms = started.elapsed().as_secs_f64() * 1e3;
                let mut s = estimate_status.lock().expect("status lock");
                match result {
                    Ok((fix, recording_error)) => {
                        s.recorder_error = recording_error;
                        if let Some(fix) = fix {
                            s.last_fix_time = Some(fix.time);
                            let _ = fix_tx.send(Some(Arc::new(fix)));
                        }
                    }
                    Err(e) => s.state = format!("failed: frame {}: {e:#}", c.frame),
                }
                s.frames_estimated += 1;
                s.estimate_ms = estimate_ms;
                s.estimate_rate_hz = rate.tick();
                s.latency_ms = (now_s() - c.time) * 1e3;
            }
            if let Some(mut r) = recorder {
                let _ = r.event("source_ended", "the frame source delivered its last frame");
                let _ = r.stop();
            }
        })?;
    Ok(Published {
        fix: fix_rx,
        status,
        commands,
    })
}

/// One frame through detection, the recorder (its inputs), the estimator and the recorder
/// again (its Fix): the Fix, and what went wrong recording (recording never stops guidance).
fn estimate_and_record(
    estimator: &mut Estimator,
    mut recorder: Option<&mut Recorder>,
    c: &Captured,
) -> anyhow::Result<(Option<Fix>, Option<String>)> {
    let seen = estimator.detect_all(&c.images)?;
    let mut recording_error = None;
    if let Some(r) = recorder.as_deref_mut()
        && let Err(e) = r.record_frame(c.frame, c.time, c.reading, &seen, Some(&c.images))
    {
        recording_error = Some(format!("{e:#}"));
    }
    let result = estimator.estimate_detections(c.frame, &seen, c.reading, c.time)?;
    if let (Some(r), Some(fix)) = (recorder, &result.fix)
        && let Err(e) = r.record_fix(fix)
    {
        recording_error = Some(format!("{e:#}"));
    }
    Ok((result.fix, recording_error))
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
        for (camera, image) in s.cameras.iter_mut().zip(&c.images) {
            camera.delivering = image.is_some();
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
        } => {
            let period = Duration::from_secs_f64(1.0 / rate_hz);
            for (n, paths) in frames {
                let started = Instant::now();
                match load_frame(&paths) {
                    Ok(images) => publish(
                        Captured {
                            frame: n,
                            time: now_s(),
                            images,
                            reading: readings.get(&n).copied(),
                        },
                        started.elapsed().as_secs_f64() * 1e3,
                    ),
                    Err(e) => return fail(e),
                }
                std::thread::sleep(period.saturating_sub(started.elapsed()));
            }
            status.lock().expect("status lock").state = "ended".into();
            slot.close();
        }
    }
}
