//! [`SimSource`]: the simulated excavator as a frame source. Frame `n` is the machine's state at
//! `n / rate` s into its dig cycle, rendered by every site camera (in parallel) with the outdoor
//! settings and a seed fixed by (seed, n, camera), and the potentiometer's reading with Gaussian
//! noise of the site's `bucket.potentiometer_sigma`, also fixed by (seed, n). The cameras stand
//! still on the cab, so each renders what stands still once ([`FixedCamera`]) and each frame
//! only the dipper's markers, with fresh sensor noise: fast enough for the demo's 15 Hz. The images and the
//! reading are all the estimator gets; the truth comes beside them for tests and the recorder.

use std::path::Path;

use anyhow::{Context, anyhow};
use digsight_guidance::design::Design;
use digsight_guidance::kinematics::AnglePolynomial;
use image::GrayImage;
use nalgebra::{Isometry3, Point3};
use rayon::prelude::*;

use super::motion::{
    DEFAULT_PERIOD_S, DigCycle, MachineGeometry, MachineState, Phase, tooth_in_world,
};
use super::scene::SimScene;
use crate::calibration_files::StickFile;
use crate::site::{SiteConfig, WORLD};
use digsight_vision::render::fixed_camera::FixedCamera;

/// What really happened at a frame: for tests and the recorder, never for the estimator.
#[derive(Debug, Clone, PartialEq)]
pub struct SimTruth {
    pub t_world_pin: Isometry3<f64>,
    pub bucket_angle: f64,
    /// Left, centre, right (world).
    pub teeth: [Point3<f64>; 3],
    /// Δ = z_tooth − z_design of each tooth (NaN where the design gives no elevation).
    pub cut_fill: [f64; 3],
    /// The potentiometer's noise-free reading.
    pub reading: f64,
    pub phase: Phase,
}

/// One simulated frame.
#[derive(Debug, Clone)]
pub struct SimFrame {
    pub frame: u64,
    /// Capture time, s since the Unix epoch: the source's start plus `frame / rate`.
    pub time: f64,
    /// One image per site camera, in the site's camera order.
    pub images: Vec<Option<GrayImage>>,
    /// The potentiometer's reading, with its noise.
    pub reading: f64,
    pub truth: SimTruth,
}

/// The simulated excavator.
#[derive(Debug, Clone)]
pub struct SimSource {
    cycle: DigCycle,
    scene: SimScene,
    teeth: [Point3<f64>; 3],
    seed: u64,
    rate_hz: f64,
    start_epoch: f64,
    reading_sigma: f64,
    stick_camera: usize,
    occlusions: Vec<crate::site::SimOcclusion>,
    /// Each camera's view of what stands still, rendered once (`None`: the camera moves).
    views: std::sync::Arc<Vec<Option<FixedCamera>>>,
}

impl SimSource {
    /// The site's machine digging its design, one cycle every 12 s, frames at `rate_hz`.
    pub fn new(site: &SiteConfig, seed: u64, rate_hz: f64) -> anyhow::Result<SimSource> {
        SimSource::with_period(site, seed, rate_hz, DEFAULT_PERIOD_S)
    }

    /// As [`SimSource::new`] with a dig cycle of `period_s` seconds.
    pub fn with_period(
        site: &SiteConfig,
        seed: u64,
        rate_hz: f64,
        period_s: f64,
    ) -> anyhow::Result<SimSource> {
        let file = site.path.display();
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            anyhow::bail!("the simulator's frame rate must be positive, not {rate_hz} Hz");
        }
        let parts = SiteParts::of(site)?;
        let cycle = DigCycle::new(parts.geometry, parts.design, period_s)
            .with_context(|| format!("{file}: the simulated dig cycle"))?;
        for (i, o) in site.server.sim_occlusions.iter().enumerate() {
            if !parts.scene.markers.iter().any(|m| m.name == o.marker) {
                anyhow::bail!(
                    "{file}: server.sim_occlusions[{i}].marker: no marker {:?}",
                    o.marker
                );
            }
            if !(o.from_s.is_finite() && o.to_s.is_finite() && o.from_s < o.to_s) {
                anyhow::bail!(
                    "{file}: server.sim_occlusions[{i}]: expected from_s < to_s, in seconds"
                );
            }
        }
        // What stands still is the same in every frame; the state at 0 s places it.
        let still = cycle.state(0.0);
        let views = (0..parts.scene.cameras.len())
            .into_par_iter()
            .map(|i| {
                parts
                    .scene
                    .fixed_view(i, &still, mix(seed, 0, 1 + i as u64))
            })
            .collect::<anyhow::Result<Vec<_>>>()
            .with_context(|| format!("{file}: the simulated cameras"))?;
        let start_epoch = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        Ok(SimSource {
            cycle,
            scene: parts.scene,
            teeth: parts.teeth,
            seed,
            rate_hz,
            start_epoch,
            reading_sigma: parts.reading_sigma,
            stick_camera: parts.stick_camera,
            occlusions: site.server.sim_occlusions.clone(),
            views: std::sync::Arc::new(views),
        })
    }

    /// Frame times start here (s since the Unix epoch; default: when the source was made).
    pub fn with_start_epoch(mut self, epoch: f64) -> SimSource {
        self.start_epoch = epoch;
        self
    }

    pub fn camera_names(&self) -> Vec<String> {
        self.scene.cameras.iter().map(|c| c.name.clone()).collect()
    }

    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    pub fn cycle(&self) -> &DigCycle {
        &self.cycle
    }

    pub fn scene(&self) -> &SimScene {
        &self.scene
    }

    /// The camera that watches the stick (index in the site's order).
    pub fn stick_camera(&self) -> usize {
        self.stick_camera
    }

    /// The machine at frame `n`.
    pub fn state(&self, n: u64) -> MachineState {
        self.cycle.state(n as f64 / self.rate_hz)
    }

    /// Frame `n`: the same `n` (and seed) always gives the same images and reading.
    pub fn frame(&self, n: u64) -> anyhow::Result<SimFrame> {
        let state = self.state(n);
        let t = n as f64 / self.rate_hz;
        let hidden = |name: &str| {
            self.occlusions
                .iter()
                .any(|o| o.marker == name && (o.from_s..o.to_s).contains(&t))
        };
        // A covered fixed marker changes what stands still: that frame is rendered whole.
        let fixed_hidden = self
            .occlusions
            .iter()
            .any(|o| (o.from_s..o.to_s).contains(&t) && self.scene.is_fixed(&o.marker));
        let moving = self.scene.moving(&state, hidden);
        let images = (0..self.scene.cameras.len())
            .into_par_iter()
            .map(|i| {
                let seed = mix(self.seed, n, 1 + i as u64);
                match &self.views[i] {
                    Some(view) if !fixed_hidden => view
                        .image(&moving, seed)
                        .with_context(|| format!("rendering camera {:?}", self.camera_names()[i])),
                    _ => self
                        .scene
                        .render(i, &state, &self.scene.scene(&state, hidden), seed),
                }
                .map(Some)
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let reading = state.reading + self.reading_sigma * gaussian(mix(self.seed, n, 0));
        let teeth = self
            .teeth
            .map(|t| tooth_in_world(&state.t_world_pin, state.bucket_angle, &t));
        let cut_fill = teeth.map(|t| {
            self.cycle
                .design()
                .query(t)
                .design_elevation
                .map_or(f64::NAN, |z| t.z - z)
        });
        Ok(SimFrame {
            frame: n,
            time: self.start_epoch + n as f64 / self.rate_hz,
            images,
            reading,
            truth: SimTruth {
                t_world_pin: state.t_world_pin,
                bucket_angle: state.bucket_angle,
                teeth,
                cut_fill,
                reading: state.reading,
                phase: state.phase,
            },
        })
    }
}

/// What the simulator takes from the site.
struct SiteParts {
    geometry: MachineGeometry,
    design: Design,
    scene: SimScene,
    teeth: [Point3<f64>; 3],
    reading_sigma: f64,
    stick_camera: usize,
}

impl SiteParts {
    fn of(site: &SiteConfig) -> anyhow::Result<SiteParts> {
        let file = site.path.display();
        let bucket = site.bucket.as_ref().ok_or_else(|| {
            anyhow!("{file}: the simulator needs a [bucket] (the stick body and its calibration)")
        })?;
        let dipper = bucket.body.as_str();
        let planned_pin = body_world_pose(site, dipper).ok_or_else(|| {
            anyhow!(
                "{file}: bucket.body: the simulator needs body {dipper:?} defined with a \
                 `planned` pose (the bucket-pin frame it digs from)"
            )
        })?;
        let stick_path = relative(site, &bucket.calibration);
        let stick =
            StickFile::load(&stick_path).with_context(|| format!("{file}: bucket.calibration"))?;
        let pot = stick.potentiometer.as_ref().ok_or_else(|| {
            anyhow!(
                "{}: potentiometer: the simulator needs the bucket-angle map",
                stick_path.display()
            )
        })?;
        let angle_map = AnglePolynomial::new(
            pot.coefficients.clone(),
            (pot.reading_range[0], pot.reading_range[1]),
        )
        .with_context(|| format!("{}: potentiometer", stick_path.display()))?;
        let design_path = site
            .guidance
            .as_ref()
            .and_then(|g| g.design.as_ref())
            .ok_or_else(|| {
                anyhow!("{file}: the simulator needs [guidance] design (the trench it digs)")
            })?;
        let design = Design::load(&relative(site, design_path))
            .with_context(|| format!("{file}: guidance.design"))?;
        let stick_camera = watching_camera(site, dipper, &planned_pin)?;
        let cab = site.cameras[stick_camera].body.clone();
        let t_world_cab = body_world_pose(site, &cab).ok_or_else(|| {
            anyhow!(
                "{file}: the simulator needs body {cab:?} (camera {:?}'s) with a pose or a \
                 `planned` pose",
                site.cameras[stick_camera].name
            )
        })?;
        let scene = SimScene::new(site, &cab, dipper)?;
        Ok(SiteParts {
            geometry: MachineGeometry {
                t_world_cab,
                planned_pin,
                centre_tooth: stick.teeth.centre.position,
                angle_map,
            },
            design,
            scene,
            teeth: [
                stick.teeth.left.position,
                stick.teeth.centre.position,
                stick.teeth.right.position,
            ],
            reading_sigma: bucket.potentiometer_sigma,
            stick_camera,
        })
    }
}

/// A body's world pose: its configured pose (in the world), else its planned pose.
pub(crate) fn body_world_pose(site: &SiteConfig, name: &str) -> Option<Isometry3<f64>> {
    if name == WORLD {
        return Some(Isometry3::identity());
    }
    let i = site.bodies.iter().position(|b| b.name == name)?;
    if let Some(p) = site.resolved.bodies.get(i).copied().flatten() {
        return (site.bodies[i].parent == WORLD).then_some(p.pose);
    }
    site.bodies[i].planned.as_ref()?.isometry().ok()
}

/// The camera (not on the dipper) in whose image the dipper's markers, at the planned pose,
/// are nearest the centre.
fn watching_camera(
    site: &SiteConfig,
    dipper: &str,
    planned_pin: &Isometry3<f64>,
) -> anyhow::Result<usize> {
    let file = site.path.display();
    let marker = site
        .markers
        .iter()
        .position(|m| m.body == dipper)
        .ok_or_else(|| anyhow!("{file}: the simulator needs a marker on body {dipper:?}"))?;
    let centre = planned_pin * site.resolved.markers[marker].pose * Point3::origin();
    let mut best: Option<(usize, f64)> = None;
    for (i, (c, r)) in site.cameras.iter().zip(&site.resolved.cameras).enumerate() {
        if c.body == dipper {
            continue;
        }
        let Some(body) = body_world_pose(site, &c.body) else {
            continue;
        };
        let p = (body * r.placement.pose).inverse() * centre;
        let Ok(px) = r.model.project(&p) else {
            continue;
        };
        if p.z <= 0.0 || !r.model.contains(&px) {
            continue;
        }
        let off = (px.x - r.model.intrinsics.cx).hypot(px.y - r.model.intrinsics.cy);
        if best.is_none_or(|(_, b)| off < b) {
            best = Some((i, off));
        }
    }
    best.map(|(i, _)| i).ok_or_else(|| {
        anyhow!(
            "{file}: the simulator needs a stick camera: no camera sees marker {:?} at the \
             dipper's planned pose",
            site.markers[marker].name
        )
    })
}

fn relative(site: &SiteConfig, file: &Path) -> std::path::PathBuf {
    site.path
        .parent()
        .map_or_else(|| file.to_owned(), |dir| dir.join(file))
}

/// The cycle the site's machine digs (for tests of the motion alone).
#[cfg(test)]
pub(crate) fn cycle_for_site(site: &SiteConfig, period: f64) -> anyhow::Result<DigCycle> {
    let parts = SiteParts::of(site)?;
    DigCycle::new(parts.geometry, parts.design, period)
}

/// SplitMix64 of the seed, the frame and a stream (0: the potentiometer, 1 + i: camera i).
fn mix(seed: u64, frame: u64, stream: u64) -> u64 {
    let mut z = seed
        ^ frame.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
    for _ in 0..2 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

/// A standard normal draw from a 64-bit seed (Box–Muller).
fn gaussian(seed: u64) -> f64 {
    let a = mix(seed, 0, 1);
    let b = mix(seed, 0, 2);
    let u1 = ((a >> 11) as f64 + 1.0) / (1u64 << 53) as f64; // (0, 1]
    let u2 = (b >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refusal(site: &SiteConfig) -> String {
        format!("{:#}", SimSource::new(site, 1, 5.0).unwrap_err())
    }

    #[test]
    fn sim_refuses_a_site_without_what_it_needs() {
        let site = crate::sim::tests::sample_site();
        let mut s = site.clone();
        s.bucket = None;
        assert!(refusal(&s).contains("needs a [bucket]"), "{}", refusal(&s));
        let mut s = site.clone();
        s.guidance = None;
        assert!(refusal(&s).contains("[guidance] design"), "{}", refusal(&s));
        let mut s = site.clone();
        let dipper = s.bodies.iter().position(|b| b.name == "dipper").unwrap();
        s.bodies[dipper].planned = None;
        assert!(refusal(&s).contains("`planned` pose"), "{}", refusal(&s));
        let mut s = site.clone();
        let stick = s.cameras.iter().position(|c| c.name == "stick").unwrap();
        s.cameras.remove(stick);
        s.resolved.cameras.remove(stick);
        assert!(
            refusal(&s).contains("needs a stick camera"),
            "{}",
            refusal(&s)
        );
        let mut s = site.clone();
        s.markers.retain(|m| m.body != "dipper");
        s.resolved.markers.truncate(s.markers.len());
        assert!(
            refusal(&s).contains("marker on body \"dipper\""),
            "{}",
            refusal(&s)
        );
        assert!(format!("{:#}", SimSource::new(&site, 1, 0.0).unwrap_err()).contains("rate"));
    }

    #[test]
    fn sim_gaussian_has_unit_variance() {
        let n = 20000;
        let draws: Vec<f64> = (0..n).map(|i| gaussian(mix(7, i, 0))).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        let var = draws.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.04,
            "{mean} {var}"
        );
    }
}
