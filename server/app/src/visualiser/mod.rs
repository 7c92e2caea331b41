//! The Rerun visualiser (issue 6, item 7): what the estimator saw and concluded, frame by frame,
//! as a Rerun recording — streamed live to a viewer at a configured address and written to an
//! `.rrd` beside each recorded session.
//!
//! Logging runs on its own thread behind a bounded queue: a slow viewer or disk delays the
//! pictures, never guidance (a full queue drops the frame and counts it).
//!
//! # Entities (world frame Z up, metres; timelines `capture_time` and `frame`)
//!
//! | path | what |
//! | --- | --- |
//! | `world` | view coordinates: right-handed, Z up |
//! | `world/cameras/<name>` | Transform3D (T_world_camera) + Pinhole |
//! | `world/cameras/<name>/image` | the camera's image (JPEG, every Nth frame) |
//! | `world/cameras/<name>/image/tags` | the detected tags' outlines, labelled `family:id` |
//! | `world/markers/<name>` | Transform3D (T_world_marker) + the tags' outlines |
//! | `world/bodies/<name>` | Transform3D + axes of each body (the cab, the stick's pin frame) |
//! | `world/stick` | the stick: marker → pin → centre tooth |
//! | `world/teeth` | Points3D of the left, centre and right teeth, coloured by cut/fill |
//! | `world/teeth/uncertainty_3sigma` | Ellipsoids3D: each tooth's 3σ ellipsoid |
//! | `world/design/*` | the design: centreline and edges (line strips) |
//! | `world/utilities/<name>` | each utility's axis, its radius its own, coloured by alarm level |
//! | `plots/cut_fill/<tooth>` | Δ = z − z_design per tooth, m (+ above grade: cut) |
//! | `plots/clearance/<utility>` | clearance to the nearest utilities, m |
//! | `plots/reprojection_rms_px` | the solve's RMS reprojection error, px |
//! | `plots/sigma_z_m` | the reference tooth's vertical σ, m |
//! | `events` | TextLog: status changes with their reasons, alarms, design switches |

mod frame;
mod scene;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;

use anyhow::Context;
use digsight_guidance::design::Design;
use digsight_guidance::fix::Fix;
use digsight_network::NodeId;
use image::GrayImage;
use nalgebra::{Isometry3, Point2};

pub use scene::Scene;

/// Where the recording goes.
#[derive(Debug, Clone, Default)]
pub struct VisualiserSettings {
    /// A Rerun viewer's gRPC proxy, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    pub connect: Option<String>,
    /// The `.rrd` file to write.
    pub rrd: Option<PathBuf>,
    /// Log camera images on every Nth frame (0: never).
    pub image_every_n_frames: u64,
}

/// One tag as a camera saw it: for drawing.
#[derive(Debug, Clone)]
pub struct TagOutline {
    pub label: String,
    /// Our pixel convention ((0, 0) the centre of the top-left pixel).
    pub corners: [Point2<f64>; 4],
}

/// What one frame gives the visualiser.
#[derive(Debug, Clone)]
pub struct VisualFrame {
    pub frame: u64,
    /// Capture time, s since the Unix epoch.
    pub time: f64,
    /// Per camera (site order): the image, on the frames [`Visualiser::wants_images`] says.
    pub images: Vec<Option<GrayImage>>,
    /// Per camera: the tags it saw (None: no image).
    pub tags: Vec<Option<Vec<TagOutline>>>,
    /// T_world_node of every node the solve placed.
    pub poses: Vec<(NodeId, Isometry3<f64>)>,
    pub rms_reprojection_px: Option<f64>,
    pub fix: Option<Arc<Fix>>,
}

enum Message {
    Frame(Box<VisualFrame>),
    Design(Box<Design>),
}

/// The logging thread and its queue.
pub struct Visualiser {
    queue: Option<SyncSender<Message>>,
    thread: Option<JoinHandle<()>>,
    dropped: Arc<AtomicU64>,
    image_every_n_frames: u64,
    sinks: String,
}

/// Frames waiting for the logging thread; beyond this they are dropped.
const QUEUE: usize = 8;

impl Visualiser {
    /// Opens the sinks, logs the static scene and starts the logging thread.
    pub fn start(scene: Scene, settings: &VisualiserSettings) -> anyhow::Result<Visualiser> {
        let rec = open_stream(settings)?;
        scene
            .log_static(&rec)
            .context("logging the static scene to Rerun")?;
        let (queue, inbox) = std::sync::mpsc::sync_channel(QUEUE);
        let thread = std::thread::Builder::new()
            .name("visualiser".into())
            .spawn(move || run(rec, scene, &inbox))?;
        let sinks = [
            settings.connect.clone(),
            settings.rrd.as_ref().map(|p| p.display().to_string()),
        ]
        .into_iter()
        .flatten()
        .collect::<Vec<_>>()
        .join(" and ");
        Ok(Visualiser {
            queue: Some(queue),
            thread: Some(thread),
            dropped: Arc::new(AtomicU64::new(0)),
            image_every_n_frames: settings.image_every_n_frames,
            sinks,
        })
    }

    /// Where the recording goes, for messages.
    pub fn sinks(&self) -> &str {
        &self.sinks
    }

    /// Whether this frame's images are logged (the caller then hands them over).
    pub fn wants_images(&self, frame: u64) -> bool {
        self.image_every_n_frames > 0 && frame.is_multiple_of(self.image_every_n_frames)
    }

    /// Queues a frame; drops it (and counts it) if the logging thread is behind.
    pub fn frame(&self, frame: VisualFrame) {
        self.send(Message::Frame(Box::new(frame)));
    }

    /// The design the teeth are now graded against.
    pub fn design(&self, design: Design) {
        self.send(Message::Design(Box::new(design)));
    }

    fn send(&self, message: Message) {
        let Some(queue) = &self.queue else { return };
        if let Err(TrySendError::Full(_)) = queue.try_send(message) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Frames dropped because the logging thread was behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Logs what is queued, flushes the sinks and ends the thread.
    pub fn stop(&mut self) {
        self.queue = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Drop for Visualiser {
    fn drop(&mut self) {
        self.stop();
    }
}

fn open_stream(settings: &VisualiserSettings) -> anyhow::Result<rerun::RecordingStream> {
    use rerun::sink::{FileSink, GrpcSink, LogSink};
    let mut sinks: Vec<Box<dyn LogSink>> = Vec::new();
    if let Some(url) = &settings.connect {
        let uri = url.parse().with_context(|| {
            format!("rerun connect address {url:?}: expected rerun+http://HOST:PORT/proxy")
        })?;
        sinks.push(Box::new(GrpcSink::new(uri)));
    }
    if let Some(path) = &settings.rrd {
        // No footer: its index of every chunk is built in memory for the whole session and
        // written only at the end — hundreds of MB over a shift, then a spike at the stop.
        // The file is still a whole .rrd, read start to end (`rerun rrd optimize` can index it).
        let options = rerun::sink::FileSinkOptions {
            write_footer: false,
        };
        let sink = FileSink::with_options(path, options)
            .with_context(|| format!("cannot write {}", path.display()))?;
        sinks.push(Box::new(sink));
    }
    if sinks.is_empty() {
        anyhow::bail!("the visualiser needs a viewer address or an .rrd file");
    }
    rerun::RecordingStreamBuilder::new("digsight")
        .set_sinks(sinks)
        .context("starting the Rerun recording")
}

fn run(rec: rerun::RecordingStream, scene: Scene, inbox: &Receiver<Message>) {
    crate::background::lower_this_thread();
    let mut logger = frame::FrameLogger::new(scene);
    while let Ok(message) = inbox.recv() {
        let logged = match message {
            Message::Frame(f) => logger.log(&rec, &f),
            Message::Design(d) => logger.switch_design(&rec, &d),
        };
        if let Err(e) = logged {
            // A broken sink must not take the server down; say it once per kind.
            logger.report(&e);
        }
    }
    let _ = rec.flush_blocking();
}
