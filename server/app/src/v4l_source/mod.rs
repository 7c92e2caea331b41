//! Live cameras over V4L2 (`digsight serve --source v4l`): a capture thread per camera
//! (`device`), its buffers turned into luma (`convert`), and the cameras' frames paired by
//! capture time into the instants the estimator works on (`pairing`). The site's cameras say
//! which device is theirs (`config`); `describe` is what `digsight devices` lists.

pub mod config;
pub mod convert;
pub mod describe;
pub mod device;
pub mod pairing;

use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, bail};
use image::GrayImage;

pub use config::DeviceConfig;
use device::{CameraSpec, Health};
use pairing::Pairer;
pub use pairing::PairingStats;

use crate::pipeline::{Captured, PipelineStatus, now_s};
use crate::site::SiteConfig;

/// The site's cameras on their devices, paired within `tolerance` s, a camera down after
/// `timeout` s without a frame.
#[derive(Debug)]
pub struct V4lSource {
    cameras: Vec<CameraSpec>,
    tolerance: f64,
    timeout: f64,
}

impl V4lSource {
    /// Every camera of the site must name its device.
    pub fn from_site(site: &SiteConfig) -> anyhow::Result<V4lSource> {
        let mut cameras = Vec::new();
        for (i, c) in site.cameras.iter().enumerate() {
            let Some(device) = &c.device else {
                bail!(
                    "{}: cameras[{i}] ({:?}).device: missing: --source v4l needs every camera's \
                     V4L2 device, e.g. device = {{ path = \"/dev/video0\" }} (digsight devices \
                     lists them)",
                    site.path.display(),
                    c.name
                );
            };
            let model = &site
                .resolved
                .cameras
                .get(i)
                .with_context(|| format!("camera {:?}: its intrinsics were not resolved", c.name))?
                .model;
            cameras.push(CameraSpec {
                name: c.name.clone(),
                device: device.clone(),
                width: model.width,
                height: model.height,
            });
        }
        Ok(V4lSource {
            cameras,
            tolerance: site.server.pairing_tolerance_ms / 1e3,
            timeout: site.server.camera_timeout_ms / 1e3,
        })
    }

    pub fn describe(&self) -> String {
        let n = self.cameras.len();
        format!("v4l ({n} camera{})", if n == 1 { "" } else { "s" })
    }

    /// Starts the cameras and hands every paired set to `publish` (with the time from the
    /// earliest capture to its hand-over, ms), keeping the cameras' states and the pairing's
    /// figures in `status`. Returns only when no camera thread is left.
    pub fn run(
        self,
        publish: &mut dyn FnMut(Captured, f64),
        status: &Mutex<PipelineStatus>,
    ) -> anyhow::Result<()> {
        let (tx, rx) = mpsc::channel();
        let mut healths = Vec::new();
        for (i, spec) in self.cameras.into_iter().enumerate() {
            // A slow camera must not be declared dead between two of its frames.
            let periods = spec.device.fps.map_or(0.0, |fps| 3.0 / fps);
            let read_timeout = Duration::from_secs_f64(self.timeout.max(periods));
            let health = Arc::new(Mutex::new(Health {
                reason: Some(format!("{}: opening", spec.device.path.display())),
                ..Health::default()
            }));
            let name = spec.name.clone();
            device::spawn(i, spec, read_timeout, Arc::clone(&health), tx.clone())
                .with_context(|| format!("camera {name:?}: cannot start its capture thread"))?;
            healths.push(health);
        }
        drop(tx);
        let mut pairer: Pairer<GrayImage> =
            Pairer::new(healths.len(), self.tolerance, self.timeout, now_s());
        let mut frame = 0u64;
        loop {
            // Woken by every frame, and at least every 20 ms to notice timeouts.
            match rx.recv_timeout(Duration::from_millis(20)) {
                Ok(f) => pairer.push(f.camera, f.time, f.image),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => bail!("every camera's capture thread ended"),
            }
            while let Ok(f) = rx.try_recv() {
                pairer.push(f.camera, f.time, f.image);
            }
            let now = now_s();
            while let Some(set) = pairer.next(now) {
                let images = set
                    .frames
                    .into_iter()
                    .map(|f| f.map(|(_, image)| image))
                    .collect();
                publish(
                    Captured {
                        frame,
                        time: set.time,
                        images,
                        reading: None,
                        detections: None,
                    },
                    (now - set.time).max(0.0) * 1e3,
                );
                frame += 1;
            }
            let mut s = status
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            for (camera, health) in s.cameras.iter_mut().zip(&healths) {
                let h = health
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
                camera.delivering = h.delivering;
                camera.reason.clone_from(&h.reason);
                camera.warnings.clone_from(&h.warnings);
            }
            s.pairing = Some(pairer.stats().clone());
        }
    }
}
