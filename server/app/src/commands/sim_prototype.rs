//! `digsight sim prototype` and `digsight sim bench`: the frames and the timing of the
//! side-by-side benchmark against an OpenCV pipeline (`bench/opencv/compare.py`, issue 8).
//!
//! `sim prototype` renders the fixed-distance scene of `shared/scenes/prototype.md` as the site
//! file describes it (layout A or B: config/prototype-a.toml, config/prototype-b.toml): the cab
//! at its `planned` pose, its cameras where the site mounts them, the surveyed benchmark where
//! the site puts it, and the stick marker centred at (0.5, d, 1.0) facing the camera that
//! watches it — with a fresh, independent jitter per frame (height and yaw) and fresh sensor
//! noise, so that an RMS over the folder is over independent frames; or, with `--cycle`, along
//! prototype.md's digging trajectory. The folder is what
//! `digsight estimate` reads, plus `truth.jsonl` (per frame the stick marker's true pose and
//! every tag's true image corners) and `scene.json` (intrinsics, the rig's extrinsics and the
//! boards' geometry, for a pipeline that does not read the site file).
//!
//! `sim bench` times the estimator compute-only: every frame decoded into memory first, then
//! `Estimator::estimate` per frame (detection, refinement, solve, covariance), which is what the
//! OpenCV side is timed on too. `digsight estimate` itself is the end-to-end figure.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, anyhow, bail};
use clap::Args;
use digsight_vision::render::analytic::{self, AnalyticSettings, Psf};
use digsight_vision::render::placement::{facing, turned};
use digsight_vision::render::{RenderSettings, TruthTag, render};
use digsight_vision::{Detection, Detector, refine_detections};
use nalgebra::{Isometry3, Point3, Vector3};
use serde::Serialize;
use serde_json::json;

use crate::estimation::Estimator;
use crate::frames::{FrameFolder, load_frame};
use crate::sim::motion::{MachineState, Phase};
use crate::sim::scene::{Mount, SimScene};
use crate::sim::source::body_world_pose;
use crate::site::{SiteConfig, WORLD};
use crate::studies::rng::SplitMix64;

#[derive(Debug, Args)]
pub struct PrototypeArgs {
    /// `a` (the paper's single benchmark tag) or `b` (the 2×2 benchmark board): picks
    /// config/prototype-<layout>.toml unless `--config` is given.
    #[arg(long, default_value = "b")]
    pub layout: String,
    /// The site file to render (its cameras, benchmark and stick marker).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The stick body (carries the stick marker; its pose is what each frame varies).
    #[arg(long, default_value = "dipper")]
    pub body: String,
    /// d: the stick marker's nominal centre is (0.5, d, 1.0), metres.
    #[arg(long, default_value_t = 10.0)]
    pub distance: f64,
    /// How many frames.
    #[arg(long)]
    pub frames: u64,
    /// Seeds the jitter and every image's sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The marker's height varies uniformly by ± this much per frame, metres.
    #[arg(long, default_value_t = 0.2)]
    pub height_jitter: f64,
    /// The marker's yaw (about its vertical axis) varies uniformly by ± this much, degrees.
    #[arg(long, default_value_t = 5.0)]
    pub yaw_jitter_deg: f64,
    /// The stick marker follows prototype.md's digging trajectory over the frames instead of
    /// jittering about (0.5, d, 1.0): reached out at 2.0 m from 5 to 12 m, lowered to 0.3 m,
    /// dragged back to 7 m, lifted back to 2.0 m at 5 m, its top pitched away from the camera up
    /// to 30° and its yaw swinging ±10° ([`dig_cycle`]). Not with `--distance` or the jitters.
    #[arg(long, conflicts_with_all = ["distance", "height_jitter", "yaw_jitter_deg"])]
    pub cycle: bool,
    /// How the frames are made: `outdoor` (the supersampling renderer's outdoor camera: defocus
    /// σ 2 px, clutter, uneven light, noise 8, JPEG 75), `clean` (the same renderer, issue 15's
    /// clean camera: Gaussian blur 0.6 px applied to the pixels, noise σ 2, 4×4 supersampling,
    /// no JPEG, an even background) or `analytic` (the second, independent renderer: exact area
    /// coverage convolved with a Gaussian PSF of σ 0.6 px, noise σ 2).
    #[arg(long, value_enum, default_value_t = Renderer::Outdoor)]
    pub renderer: Renderer,
    /// `png` or `pgm`.
    #[arg(long, default_value = "png")]
    pub format: String,
    /// The folder to fill (created; must be empty or absent).
    #[arg(long)]
    pub out: PathBuf,
}

/// Which renderer and camera `sim prototype` makes its frames with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Renderer {
    Outdoor,
    Clean,
    Analytic,
}

impl Renderer {
    /// The settings of the supersampling renderer for camera `index` and noise `seed`.
    fn supersampled(self, index: usize, seed: u64) -> RenderSettings {
        match self {
            Renderer::Clean => RenderSettings::sharp(seed),
            // Cameras fixed on the cab see the same background in every frame, as in the
            // simulator; the sensor noise is new in every image.
            _ => RenderSettings {
                background_seed: Some(0x5eed_0000 + index as u64),
                ..RenderSettings::outdoor(seed)
            },
        }
    }

    /// The clean camera of [`RenderSettings::sharp`], its blur as a true PSF.
    fn analytic(seed: u64) -> AnalyticSettings {
        let clean = RenderSettings::sharp(seed);
        AnalyticSettings {
            psf: Psf::Gaussian {
                sigma_px: clean.defocus_sigma_px,
            },
            noise_grey_levels: clean.read_noise,
            seed,
            ..AnalyticSettings::default()
        }
    }

    fn render(
        self,
        camera: &digsight_vision::CameraModel,
        t_world_camera: &Isometry3<f64>,
        world: &digsight_vision::render::Scene,
        index: usize,
        seed: u64,
    ) -> anyhow::Result<digsight_vision::render::Rendered> {
        Ok(match self {
            Renderer::Analytic => {
                analytic::render(camera, t_world_camera, world, &Renderer::analytic(seed))?
            }
            _ => render(
                camera,
                t_world_camera,
                world,
                &self.supersampled(index, seed),
            )?,
        })
    }

    /// The settings as `scene.json` states them.
    fn description(self) -> anyhow::Result<serde_json::Value> {
        Ok(match self {
            Renderer::Analytic => serde_json::to_value(Renderer::analytic(0))?,
            _ => serde_json::to_value(self.supersampled(0, 0))?,
        })
    }
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Site configuration.
    #[arg(long)]
    pub config: PathBuf,
    /// The frame folder (as `digsight estimate` reads it).
    #[arg(long)]
    pub frames: PathBuf,
    /// Passes over the folder (the first also warms caches; every pass is reported).
    #[arg(long, default_value_t = 1)]
    pub repeat: u32,
    /// The frames are taken as captured at this rate, in number order: the tag tracker's
    /// schedule runs on capture times (`[tracking]`).
    #[arg(long, default_value_t = 30.0)]
    pub rate: f64,
    /// Search every frame whole, whatever the site's `[tracking]` says.
    #[arg(long)]
    pub no_tracking: bool,
}

/// A pose as `truth.jsonl` and `scene.json` write it: T_parent_child as a 4×4 matrix, rows.
fn matrix(t: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = t.to_homogeneous();
    [0, 1, 2, 3].map(|r| [0, 1, 2, 3].map(|c| m[(r, c)]))
}

#[derive(Serialize)]
struct TruthCorners {
    id: u32,
    /// The black square's corners in AprilTag's order, pixels (our convention: (0, 0) is the
    /// centre of the top-left pixel, as OpenCV's).
    corners: [[f64; 2]; 4],
}

#[derive(Serialize)]
struct TruthLine {
    frame: u64,
    /// The stick marker.
    marker: String,
    /// Its centre in the world, m: what the depth error is measured against.
    centre: [f64; 3],
    /// T_world_marker (the marker frame: x right, y down, z into the tag).
    t_world_marker: [[f64; 4]; 4],
    /// T_world_body of the stick body.
    t_world_body: [[f64; 4]; 4],
    /// This frame's departure from the upright marker facing its camera at the nominal centre
    /// ((0.5, d, 1.0), or the dig cycle's middle (0.5, 8.5, 1.15)): the height above it, the yaw
    /// and the pitch ([`turned`]).
    height_offset_m: f64,
    yaw_rad: f64,
    pitch_rad: f64,
    /// Per camera, every tag in full view and its true corners.
    corners: std::collections::BTreeMap<String, Vec<TruthCorners>>,
}

/// Waypoints of the dig cycle (distance along y, height of the marker's centre), m: reach out
/// high, lower into the trench, drag back along its bottom, lift out — the trench's low end stays
/// far enough out that the marker stays in the stick camera's view, which looks at the cycle's
/// middle (prototype.md).
const DIG_WAYPOINTS: [(f64, f64); 5] =
    [(5.0, 2.0), (12.0, 2.0), (12.0, 0.3), (7.0, 0.3), (5.0, 2.0)];

/// The middle of the dig cycle's box of distances and heights, at the marker's x: what
/// prototype.md has the stick camera look at, (0.5, 8.5, 1.15).
fn dig_cycle_middle() -> Point3<f64> {
    let span = |f: fn(&(f64, f64)) -> f64| {
        let values = DIG_WAYPOINTS.iter().map(f);
        let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
        0.5 * (lo + hi)
    };
    Point3::new(0.5, span(|w| w.0), span(|w| w.1))
}

/// The stick marker at phase `s` ∈ [0, 1) of the dig cycle: (distance, height, yaw, pitch), m
/// and radians. Equal time on each leg; the pitch (top away from the camera) peaks at 30° as
/// the teeth reach the bottom, the yaw swings ±10° once per cycle.
fn dig_cycle(s: f64) -> (f64, f64, f64, f64) {
    let legs = (DIG_WAYPOINTS.len() - 1) as f64;
    let at = (s.rem_euclid(1.0) * legs).min(legs - 1e-12);
    let (leg, t) = (at.floor() as usize, at.fract());
    let ((d0, h0), (d1, h1)) = (DIG_WAYPOINTS[leg], DIG_WAYPOINTS[leg + 1]);
    let turn = 2.0 * std::f64::consts::PI * s;
    (
        d0 + (d1 - d0) * t,
        h0 + (h1 - h0) * t,
        10f64.to_radians() * turn.sin(),
        30f64.to_radians() * (0.5 * turn).sin().powi(2),
    )
}

/// Corner error of a detector against the renders' true corners.
#[derive(Default, Serialize)]
struct CornerError {
    /// Corners compared.
    corners: usize,
    /// RMS of the error per image coordinate (u and v pooled), px: the σ_u these renders give
    /// (bias included).
    rms_px: f64,
    /// Mean error per coordinate (u, v), px: the bias.
    mean_px: [f64; 2],
    #[serde(skip)]
    sums: [f64; 3],
}

impl CornerError {
    fn add(&mut self, found: &[nalgebra::Point2<f64>; 4], truth: &[nalgebra::Point2<f64>; 4]) {
        for (f, t) in found.iter().zip(truth) {
            let e = f - t;
            self.sums[0] += e.x;
            self.sums[1] += e.y;
            self.sums[2] += e.x * e.x + e.y * e.y;
            self.corners += 1;
        }
    }

    fn finish(mut self) -> Self {
        let n = self.corners.max(1) as f64;
        self.rms_px = (self.sums[2] / (2.0 * n)).sqrt();
        self.mean_px = [self.sums[0] / n, self.sums[1] / n];
        self
    }
}

pub fn prototype(args: &PrototypeArgs) -> anyhow::Result<()> {
    let extension = match args.format.as_str() {
        "pgm" | "png" => args.format.as_str(),
        other => bail!("--format {other:?}: expected pgm or png"),
    };
    let config = match (&args.config, args.layout.as_str()) {
        (Some(c), _) => c.clone(),
        (None, l @ ("a" | "b")) => sample_config(&format!("prototype-{l}.toml")),
        (None, other) => bail!("--layout {other:?}: expected a or b"),
    };
    if !(args.distance.is_finite() && args.distance > 0.5) {
        bail!("--distance {}: expected metres > 0.5", args.distance);
    }
    for (flag, v) in [
        ("--height-jitter", args.height_jitter),
        ("--yaw-jitter-deg", args.yaw_jitter_deg),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            bail!("{flag} {v}: expected a finite number >= 0");
        }
    }
    let occupied = args.out.exists()
        && std::fs::read_dir(&args.out)
            .with_context(|| format!("cannot read {}", args.out.display()))?
            .next()
            .is_some();
    if occupied {
        bail!(
            "{}: not empty; choose an empty or new folder",
            args.out.display()
        );
    }
    let site = SiteConfig::load(&config)?;
    let file = config.display();
    let dipper = args.body.as_str();
    let stick_index = site
        .markers
        .iter()
        .position(|m| m.body == dipper)
        .ok_or_else(|| anyhow!("{file}: no marker is on body {dipper:?} (--body)"))?;
    let t_dipper_marker = site.resolved.markers[stick_index].pose;
    // The cab: the body the cameras are on (the prototype's cluster); its `planned` pose is
    // where the renders put it, as `digsight sim render` does.
    let cab = site
        .cameras
        .iter()
        .map(|c| c.body.as_str())
        .find(|b| *b != WORLD && *b != dipper)
        .unwrap_or(WORLD)
        .to_string();
    let t_world_cab = body_world_pose(&site, &cab).ok_or_else(|| {
        anyhow!("{file}: body {cab:?} (the cameras') needs a pose or a `planned` pose")
    })?;
    let scene = SimScene::new(&site, &cab, dipper)?;
    let state = |t_world_pin: Isometry3<f64>| MachineState {
        t_world_cab,
        t_world_pin,
        bucket_angle: 0.0,
        reading: 0.0,
        stick_pitch: 0.0,
        phase: Phase::Reach,
        commanded: None,
    };
    // On the dig cycle the camera that watches the stick is the one looking at its middle.
    let nominal = if args.cycle {
        dig_cycle_middle()
    } else {
        Point3::new(0.5, args.distance, 1.0)
    };
    let still = state(Isometry3::identity());
    let watcher = watching_camera(&scene, &still, &nominal)
        .ok_or_else(|| anyhow!("{file}: no camera looks towards {nominal}"))?;
    let eye = Point3::from(scene.camera_pose(watcher, &still).translation.vector);

    for c in &scene.cameras {
        let dir = args.out.join(&c.name);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let mut detector = Detector::new(site.detector.clone())?;
    let refine = site.refine.enabled.then_some(&site.refine.settings);
    let (mut raw_error, mut refined_error) = (CornerError::default(), CornerError::default());
    let mut rng = SplitMix64::new(args.seed);
    let mut truth = Vec::new();
    let bar = super::calibrate::progress_bar(args.frames as usize, "rendering");
    for n in 0..args.frames {
        let (centre, yaw, pitch) = if args.cycle {
            let (d, height, yaw, pitch) = dig_cycle(n as f64 / args.frames as f64);
            (Point3::new(nominal.x, d, height), yaw, pitch)
        } else {
            let height_offset = rng.uniform(-args.height_jitter, args.height_jitter);
            let yaw = rng
                .uniform(-args.yaw_jitter_deg, args.yaw_jitter_deg)
                .to_radians();
            (nominal + Vector3::new(0.0, 0.0, height_offset), yaw, 0.0)
        };
        let t_world_marker = turned(
            &facing(centre, eye).ok_or_else(|| anyhow!("the stick camera is above the marker"))?,
            yaw,
            pitch,
        );
        let t_world_dipper = t_world_marker * t_dipper_marker.inverse();
        let frame_state = state(t_world_dipper);
        let world = scene.scene(&frame_state, |_| false);
        let mut corners = std::collections::BTreeMap::new();
        for (i, camera) in scene.cameras.iter().enumerate() {
            let t_world_camera = scene.camera_pose(i, &frame_state);
            let rendered = args
                .renderer
                .render(&camera.model, &t_world_camera, &world, i, rng.next_u64())
                .with_context(|| format!("frame {n}: rendering camera {:?}", camera.name))?;
            let path = args
                .out
                .join(&camera.name)
                .join(format!("{n:06}.{extension}"));
            rendered
                .image
                .save(&path)
                .with_context(|| format!("cannot write {}", path.display()))?;
            let in_view: Vec<&TruthTag> = rendered.truth.iter().filter(|t| t.in_view).collect();
            // What these renders give the site's own detector: the σ_u to state beside every
            // figure (shared/scenes/prototype.md).
            let mut detections = detector.detect(&rendered.image)?;
            let raw: Vec<Detection> = detections.clone();
            compare(&raw, &in_view, &mut raw_error, |_| true);
            if let Some(settings) = refine {
                refine_detections(&rendered.image, &camera.model, &mut detections, settings);
                compare(&detections, &in_view, &mut refined_error, |d| {
                    d.corner_covariance.is_some()
                });
            }
            corners.insert(
                camera.name.clone(),
                in_view
                    .iter()
                    .map(|t| TruthCorners {
                        id: t.id,
                        corners: t.corners.map(|p| [p.x, p.y]),
                    })
                    .collect(),
            );
        }
        let line = TruthLine {
            frame: n,
            marker: site.markers[stick_index].name.clone(),
            centre: [centre.x, centre.y, centre.z],
            t_world_marker: matrix(&t_world_marker),
            t_world_body: matrix(&t_world_dipper),
            height_offset_m: centre.z - nominal.z,
            yaw_rad: yaw,
            pitch_rad: pitch,
            corners,
        };
        writeln!(truth, "{}", serde_json::to_string(&line)?)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    let (raw_error, refined_error) = (raw_error.finish(), refined_error.finish());
    let description = scene_description(
        &site,
        &scene,
        &still,
        &config,
        args,
        watcher,
        stick_index,
        &raw_error,
        &refined_error,
    )?;
    for (name, bytes) in [
        ("truth.jsonl", truth),
        ("scene.json", serde_json::to_vec_pretty(&description)?),
    ] {
        let path = args.out.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
    }
    let stick = if args.cycle {
        "stick marker over the dig cycle".to_string()
    } else {
        format!(
            "stick marker at (0.5, {}, 1.0) ± {} m height, ± {}° yaw",
            args.distance, args.height_jitter, args.yaw_jitter_deg
        )
    };
    println!(
        "{}: {} frames of {} cameras, {stick}; corner error vs truth (RMS per coordinate): \
         AprilTag {:.3} px, refined {:.3} px",
        args.out.display(),
        args.frames,
        scene.cameras.len(),
        raw_error.rms_px,
        refined_error.rms_px,
    );
    Ok(())
}

/// A sample site under config/ (from the working directory, else the source tree's).
fn sample_config(name: &str) -> PathBuf {
    let here = Path::new("config").join(name);
    if here.exists() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config")
        .join(name)
}

/// Adds the errors of the detections `keep` accepts against the true corners of the same tag.
fn compare(
    detections: &[Detection],
    truth: &[&TruthTag],
    error: &mut CornerError,
    keep: impl Fn(&Detection) -> bool,
) {
    for d in detections.iter().filter(|d| keep(d)) {
        if let Some(t) = truth.iter().find(|t| t.family == d.family && t.id == d.id) {
            error.add(&d.corners, &t.corners);
        }
    }
}

/// The camera (not on the stick) whose optical axis points nearest to `target`.
fn watching_camera(scene: &SimScene, state: &MachineState, target: &Point3<f64>) -> Option<usize> {
    scene
        .cameras
        .iter()
        .enumerate()
        .filter(|(_, c)| !matches!(c.mount, Mount::Pin(_)))
        .map(|(i, _)| {
            let t = scene.camera_pose(i, state);
            let axis = t.rotation * Vector3::z();
            let to = (target - Point3::from(t.translation.vector)).normalize();
            (i, axis.dot(&to))
        })
        .filter(|(_, cos)| *cos > 0.0)
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

/// `scene.json`: what a pipeline that does not read the site file needs — the intrinsics, the
/// rig's extrinsics, the boards' geometry and the surveyed poses — in one frame convention.
#[allow(clippy::too_many_arguments)]
fn scene_description(
    site: &SiteConfig,
    scene: &SimScene,
    still: &MachineState,
    config: &Path,
    args: &PrototypeArgs,
    watcher: usize,
    stick_index: usize,
    raw_error: &CornerError,
    refined_error: &CornerError,
) -> anyhow::Result<serde_json::Value> {
    let cameras: Vec<serde_json::Value> = site
        .cameras
        .iter()
        .zip(&site.resolved.cameras)
        .enumerate()
        .map(|(i, (c, r))| {
            let m = &r.model;
            let d = &m.distortion;
            json!({
                "name": c.name,
                "body": c.body,
                "width": m.width,
                "height": m.height,
                "fx": m.intrinsics.fx,
                "fy": m.intrinsics.fy,
                "cx": m.intrinsics.cx,
                "cy": m.intrinsics.cy,
                "distortion": [d.k1, d.k2, d.p1, d.p2, d.k3],
                "t_body_camera": matrix(&r.placement.pose),
                "t_world_camera": matrix(&scene.camera_pose(i, still)),
            })
        })
        .collect();
    let markers: Vec<serde_json::Value> = site
        .markers
        .iter()
        .zip(&site.resolved.markers)
        .zip(&scene.markers)
        .map(|((m, r), placed)| {
            let board = site.board(m);
            let tags: Vec<serde_json::Value> = board
                .tags()
                .map(|t| {
                    json!({
                        "id": t.id,
                        "centre": [t.centre.x, t.centre.y, t.centre.z],
                        "corners": board.tag_corners(&t).map(|p| [p.x, p.y, p.z]),
                    })
                })
                .collect();
            json!({
                "name": m.name,
                "body": m.body,
                "family": m.family.to_string(),
                "tag_size": m.tag_size,
                "rows": m.rows,
                "cols": m.cols,
                "gap": m.gap,
                "ids": m.ids,
                "t_body_marker": matrix(&r.pose),
                // Known in the world (surveyed) only when it does not move with the machine.
                "t_world_marker": match placed.mount {
                    Mount::Fixed(p) => Some(matrix(&p)),
                    _ => None,
                },
                "tags": tags,
            })
        })
        .collect();
    Ok(json!({
        "config": std::fs::canonicalize(config).unwrap_or_else(|_| config.to_path_buf()),
        // The sample layout rendered (null when `--config` named another site).
        "layout": args.config.is_none().then_some(&args.layout),
        "distance_m": args.distance,
        // The stick marker over the dig cycle (`distance_m` and the jitters then unused).
        "cycle": args.cycle,
        "frames": args.frames,
        "seed": args.seed,
        "height_jitter_m": args.height_jitter,
        "yaw_jitter_deg": args.yaw_jitter_deg,
        "conventions": "poses T_a_b map b to a, 4x4 rows; marker frame x right, y down, z into \
                        the tag; corners in AprilTag's order (bottom-left, bottom-right, \
                        top-right, top-left of the upright tag); pixels with (0, 0) at the centre \
                        of the top-left pixel",
        "renderer": args.renderer,
        "render_settings": args.renderer.description()?,
        "render_settings_note": "per image: `seed` is fresh; an outdoor `background_seed` is \
                                 0x5eed0000 + the camera's index",
        "corner_error_vs_truth": {
            "apriltag": raw_error,
            "refined": refined_error,
            "detector": site.detector,
        },
        "stick": {
            "marker": site.markers[stick_index].name,
            "body": args.body,
            "camera": scene.cameras[watcher].name,
        },
        "cameras": cameras,
        "markers": markers,
    }))
}

pub fn bench(args: &BenchArgs) -> anyhow::Result<()> {
    if args.repeat == 0 {
        bail!("--repeat 0: expected at least one pass");
    }
    if !(args.rate.is_finite() && args.rate > 0.0) {
        bail!("--rate {}: expected a positive frame rate in Hz", args.rate);
    }
    let mut site = SiteConfig::load(&args.config)?;
    if args.no_tracking {
        site.tracking.enabled = false;
    }
    let detector_threads = site.detector.nthreads;
    let mut estimator = Estimator::new(site)?;
    let cameras: Vec<String> = estimator
        .layout
        .cameras
        .iter()
        .map(|(n, _)| n.clone())
        .collect();
    let folder = FrameFolder::scan(&args.frames, &cameras)?;
    // Decoded before the clock starts: compute-only, as the OpenCV side is timed.
    let frames = folder
        .frames
        .iter()
        .map(|(&n, paths)| Ok((n, load_frame(paths)?)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    if frames.is_empty() {
        bail!("{}: no frames", args.frames.display());
    }
    let mut passes = Vec::new();
    let mut not_ok = 0usize;
    let first = frames[0].0;
    for _ in 0..args.repeat {
        // Each pass is a sequence of its own, tracked from a full search.
        estimator.reset_tracking();
        let mut seconds = Vec::with_capacity(frames.len());
        for (n, images) in &frames {
            let time = (n - first) as f64 / args.rate;
            let start = Instant::now();
            let result = estimator
                .estimate(*n, images, None, time)
                .with_context(|| format!("frame {n}"))?;
            seconds.push(start.elapsed().as_secs_f64());
            not_ok += usize::from(result.status != "ok");
        }
        passes.push(seconds);
    }
    println!(
        "{}",
        json!({
            "frames": frames.len(),
            "repeat": args.repeat,
            "not_ok": not_ok,
            // The detector's own worker threads (`[detector] nthreads`); each camera is
            // detected on its own thread besides.
            "detector_threads_per_camera": detector_threads,
            "camera_threads": cameras.len(),
            "rate_hz": args.rate,
            // Per camera, over every pass: frames searched whole or in regions only.
            "tracking": estimator.tracking_stats(),
            "seconds_per_frame": passes,
        })
    );
    Ok(())
}
