//! The site configuration: cameras, markers, rigid bodies and points of interest, in TOML.
//! The format is documented in README.md ("Site configuration"); `config/` holds examples.
//!
//! Every error names the file and the field (`cameras[1].pose`, `markers[0].ids`, ...) and says
//! what was expected: a wrong site file is the commonest way to get a wrong number on the machine.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use digsight_vision::render::placement::{facing, look_at, turned};
use digsight_vision::{
    CameraModel, DetectorSettings, Distortion, Intrinsics, MarkerBoard, RefineSettings, TagFamily,
    TrackingSettings,
};
use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Quaternion, Rotation3, SMatrix, Translation3,
    UnitQuaternion, Vector3,
};
use serde::Deserialize;

/// The frame every body, camera and marker is ultimately placed in.
pub const WORLD: &str = "world";

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteConfig {
    #[serde(default)]
    pub estimator: EstimatorConfig,
    #[serde(default)]
    pub detector: DetectorSettings,
    #[serde(default)]
    pub refine: RefineConfig,
    /// Detecting in regions of interest around each tag's predicted position between full-frame
    /// searches (`digsight_vision::tracking`).
    #[serde(default)]
    pub tracking: TrackingSettings,
    #[serde(default)]
    pub bodies: Vec<BodyConfig>,
    pub cameras: Vec<CameraConfig>,
    pub markers: Vec<MarkerConfig>,
    #[serde(default)]
    pub points: Vec<PointConfig>,
    /// The bucket on the stick: what turns the stick's pose and the potentiometer's reading into
    /// teeth positions. Absent: no teeth, no guidance.
    #[serde(default)]
    pub bucket: Option<BucketConfig>,
    /// The design and the utilities the teeth are compared with.
    #[serde(default)]
    pub guidance: Option<GuidanceConfig>,
    /// The onboard server.
    #[serde(default)]
    pub server: ServerConfig,
    /// The Rerun visualiser.
    #[serde(default)]
    pub rerun: RerunConfig,
    /// Where the file was read from, for messages.
    #[serde(skip)]
    pub path: PathBuf,
    /// Poses, intrinsics and uncertainties with every calibration file read: what the estimator
    /// uses. Filled by [`SiteConfig::load`].
    #[serde(skip)]
    pub resolved: Resolved,
}

/// How well a configured pose is known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Uncertainty {
    Exact,
    /// A prior the estimator may adjust (`pose_sigma`).
    Prior(Matrix6<f64>),
    /// A calibration, held exact, whose uncertainty is added to the result.
    Calibrated(Matrix6<f64>),
}

/// A child frame's pose in its parent and how well it is known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub pose: Isometry3<f64>,
    pub uncertainty: Uncertainty,
}

#[derive(Debug, Clone)]
pub struct ResolvedCamera {
    pub model: CameraModel,
    pub intrinsics_covariance: Option<SMatrix<f64, 9, 9>>,
    pub placement: Placement,
}

/// The site with its calibration files read, index for index with the configuration's lists.
#[derive(Debug, Clone, Default)]
pub struct Resolved {
    pub bodies: Vec<Option<Placement>>,
    pub cameras: Vec<ResolvedCamera>,
    pub markers: Vec<Placement>,
    /// Warnings to show the user (intrinsics imported without a covariance, ...).
    pub warnings: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Corner noise σ_u in pixels (paper fig. 11: 0.2 px).
    pub sigma_u_px: f64,
    /// "huber" or "cauchy".
    pub robust_loss: String,
    /// Observations whose χ² exceeds this quantile are rejected.
    pub gate_probability: f64,
    /// Add the calibration's uncertainty (intrinsics and `calibration_sigma` / calibration-file
    /// poses) to the reported covariances. Off, they are the image noise's alone.
    pub calibration_covariance: bool,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            sigma_u_px: 0.2,
            robust_loss: "huber".into(),
            gate_probability: 0.999,
            calibration_covariance: true,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineConfig {
    /// Fit each tag edge with the blurred-step model (vision::refine) after AprilTag.
    pub enabled: bool,
    #[serde(flatten)]
    pub settings: RefineSettings,
}

impl Default for RefineConfig {
    fn default() -> Self {
        RefineConfig {
            enabled: true,
            settings: RefineSettings::default(),
        }
    }
}

/// A rigid body whose pose the estimator finds each frame (the cab, the stick, ...), or that is
/// known: `pose` places it in its parent (exactly, or with `pose_sigma`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyConfig {
    pub name: String,
    /// Known placement; absent for a body the estimator solves for.
    #[serde(default)]
    pub pose: Option<PoseConfig>,
    #[serde(default = "world")]
    pub parent: String,
    #[serde(default)]
    pub pose_sigma: Option<PoseSigma>,
    /// 1σ of a known pose as a calibration: held exact, its uncertainty added to the result.
    #[serde(default)]
    pub calibration_sigma: Option<PoseSigma>,
    /// The pose the layout is planned for: used by `digsight predict`, never by the estimator.
    #[serde(default)]
    pub planned: Option<PoseConfig>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub name: String,
    /// The body (or "world") the camera is fixed to.
    #[serde(default = "world")]
    pub body: String,
    /// Intrinsics inline (all of width, height, fx, fy, cx, cy) or from `intrinsics_file`.
    #[serde(default)]
    pub width: Option<u32>,
    #[serde(default)]
    pub height: Option<u32>,
    #[serde(default)]
    pub fx: Option<f64>,
    #[serde(default)]
    pub fy: Option<f64>,
    #[serde(default)]
    pub cx: Option<f64>,
    #[serde(default)]
    pub cy: Option<f64>,
    #[serde(default)]
    pub distortion: Option<Distortion>,
    /// 1σ of inline intrinsics (their calibration's uncertainty).
    #[serde(default)]
    pub intrinsics_sigma: Option<IntrinsicsSigma>,
    /// A calibration file with the intrinsics (and their covariance): digsight's JSON
    /// (`digsight calibrate intrinsics`, or a cluster file with refined intrinsics), a Kalibr
    /// camchain or an OpenCV / ROS YAML. Relative to the site file.
    #[serde(default)]
    pub intrinsics_file: Option<PathBuf>,
    /// Which camera of a multi-camera file (Kalibr's `cam0`, ...); default: this camera's name,
    /// or the file's only camera.
    #[serde(default)]
    pub intrinsics_camera: Option<String>,
    /// T_body_camera; or `pose_from`.
    #[serde(default)]
    pub pose: Option<PoseConfig>,
    /// A cluster calibration file (`digsight calibrate cluster`): the camera's pose relative to
    /// the cluster's reference camera, which must be on the same body with its own `pose`.
    #[serde(default)]
    pub pose_from: Option<PathBuf>,
    /// 1σ of the pose as a prior the estimator may adjust (a soft constraint); absent = exact.
    #[serde(default)]
    pub pose_sigma: Option<PoseSigma>,
    /// 1σ of the pose as a calibration: held exact, its uncertainty added to the result.
    #[serde(default)]
    pub calibration_sigma: Option<PoseSigma>,
    /// The V4L2 device delivering its frames (`--source v4l`).
    #[serde(default)]
    pub device: Option<crate::v4l_source::DeviceConfig>,
}

/// 1σ of each intrinsic parameter, independent; absent ones are exact.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IntrinsicsSigma {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl IntrinsicsSigma {
    pub(crate) fn covariance(&self) -> Result<SMatrix<f64, 9, 9>, String> {
        let s = [
            self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2, self.k3,
        ];
        if s.iter().any(|v| !v.is_finite() || *v < 0.0) {
            return Err("every σ must be a finite number ≥ 0".into());
        }
        Ok(SMatrix::<f64, 9, 9>::from_diagonal(
            &SMatrix::<f64, 9, 1>::from_iterator(s.iter().map(|v| v * v)),
        ))
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerConfig {
    pub name: String,
    #[serde(default = "world")]
    pub body: String,
    pub family: TagFamily,
    pub tag_size: f64,
    #[serde(default = "one")]
    pub rows: u32,
    #[serde(default = "one")]
    pub cols: u32,
    #[serde(default)]
    pub gap: f64,
    pub ids: Vec<u32>,
    /// T_body_marker; or `pose_from`.
    #[serde(default)]
    pub pose: Option<PoseConfig>,
    /// A stick calibration file (`digsight calibrate stick`): the marker's pose in the bucket-pin
    /// frame, which must be its body's frame.
    #[serde(default)]
    pub pose_from: Option<PathBuf>,
    /// 1σ of the pose as a prior the estimator may adjust (a soft constraint); absent = exact.
    #[serde(default)]
    pub pose_sigma: Option<PoseSigma>,
    /// 1σ of the pose as a calibration or survey: held exact, its uncertainty added to the result.
    #[serde(default)]
    pub calibration_sigma: Option<PoseSigma>,
}

/// The bucket: its pin frame is the frame of `body` (the stick, after `digsight calibrate
/// stick`), its teeth and bucket-angle map come from a stick calibration file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BucketConfig {
    /// The body whose frame is the bucket-pin frame.
    pub body: String,
    /// A stick calibration file (teeth in the bucket frame, potentiometer → angle map).
    pub calibration: PathBuf,
    /// 1σ of a potentiometer reading, in its own unit (`bucket_stroke_m`).
    pub potentiometer_sigma: f64,
    /// Readings may lie this far outside the calibrated range before the fix is degraded.
    #[serde(default = "default_reading_margin")]
    pub reading_margin: f64,
    /// A reading repeated exactly for this long (s) degrades the Fix as `potentiometer_stuck`;
    /// 0: never.
    #[serde(default = "default_stuck_after_s")]
    pub stuck_after_s: f64,
}

fn default_reading_margin() -> f64 {
    0.02
}

fn default_stuck_after_s() -> f64 {
    2.0
}

/// The onboard server's settings.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    /// A Fix older than this is never streamed as current (ms; DESIGN.md: 250).
    pub max_fix_age_ms: f64,
    /// The simulator's frame rate, Hz.
    pub sim_rate_hz: f64,
    /// The simulator's seed (the same seed renders the same frames).
    pub sim_seed: u64,
    /// Live cameras' frames are paired when their capture times are this close (ms).
    pub pairing_tolerance_ms: f64,
    /// A live camera without a frame for this long is down (ms).
    pub camera_timeout_ms: f64,
    /// The simulator's faults: markers hidden over intervals (`[[server.sim_occlusions]]`).
    pub sim_occlusions: Vec<SimOcclusion>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            max_fix_age_ms: 250.0,
            sim_rate_hz: 5.0,
            sim_seed: 1,
            pairing_tolerance_ms: 15.0,
            camera_timeout_ms: 500.0,
            sim_occlusions: Vec::new(),
        }
    }
}

/// A marker the simulator hides (as mud or the arm would cover it) over an interval of
/// simulated time: a fault to test what the stream says.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimOcclusion {
    pub marker: String,
    /// From this many seconds after the simulation's start …
    pub from_s: f64,
    /// … until this many.
    pub to_s: f64,
}

/// The Rerun visualiser: a live stream to a viewer and an `.rrd` in each recorded session.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RerunConfig {
    /// A viewer's gRPC proxy to stream to, `rerun+http://HOST:9876/proxy` (a viewer started
    /// with `rerun`); absent: no live stream. `digsight serve --rerun` overrides it.
    pub connect: Option<String>,
    /// Write `recording.rrd` into each recorded session.
    pub record: bool,
    /// Log the camera images of every Nth frame (0: none).
    pub image_every_n_frames: u64,
}

impl Default for RerunConfig {
    fn default() -> Self {
        RerunConfig {
            connect: None,
            record: true,
            image_every_n_frames: 10,
        }
    }
}

/// What the teeth are compared with.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuidanceConfig {
    /// The design (native JSON trench or LandXML), relative to the site file.
    #[serde(default)]
    pub design: Option<PathBuf>,
    /// Utility maps (LandXML pipe networks or GeoJSON), relative to the site file.
    #[serde(default)]
    pub utilities: Vec<PathBuf>,
    /// The clearance buffer is k·σ along the approach direction.
    #[serde(default = "default_k_sigma")]
    pub k_sigma: f64,
    /// Caution when the clearance is within this of the required one, m.
    #[serde(default = "default_caution_band")]
    pub caution_band_m: f64,
    /// An alarm is lowered only once the clearance exceeds its threshold by this, m.
    #[serde(default = "default_hysteresis")]
    pub hysteresis_m: f64,
}

fn default_k_sigma() -> f64 {
    3.0
}

fn default_caution_band() -> f64 {
    1.0
}

fn default_hysteresis() -> f64 {
    0.1
}

/// A point fixed on a body whose world position the estimator reports (the bucket pin, ...).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointConfig {
    pub name: String,
    pub body: String,
    pub position: [f64; 3],
}

/// A pose of a child frame in its parent. Give `translation` and exactly one way to orient it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    pub translation: [f64; 3],
    /// Unit quaternion [w, x, y, z].
    #[serde(default)]
    pub quaternion: Option<[f64; 4]>,
    /// Rotation matrix, rows; columns are the child's axes in the parent.
    #[serde(default)]
    pub matrix: Option<[[f64; 3]; 3]>,
    /// A camera looking at this point of its parent's frame, its x axis level (z up).
    #[serde(default)]
    pub look_at: Option<[f64; 3]>,
    /// An upright marker facing this point of its parent's frame (its z horizontal, into it).
    #[serde(default)]
    pub facing: Option<[f64; 3]>,
    /// With `facing`: turned about its vertical axis and tilted back, degrees.
    #[serde(default)]
    pub yaw_deg: f64,
    #[serde(default)]
    pub pitch_deg: f64,
}

/// 1σ of a pose: rotation (radians, about the parent's axes, left perturbation) and translation
/// (metres), taken as independent.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSigma {
    pub rotation_rad: [f64; 3],
    pub translation_m: [f64; 3],
}

fn world() -> String {
    WORLD.into()
}

fn one() -> u32 {
    1
}

impl PoseSigma {
    /// Diagonal 6×6 covariance, (rotation, translation).
    pub fn covariance(&self) -> Matrix6<f64> {
        let mut c = Matrix6::zeros();
        for i in 0..3 {
            c[(i, i)] = self.rotation_rad[i].powi(2);
            c[(i + 3, i + 3)] = self.translation_m[i].powi(2);
        }
        c
    }

    fn validate(&self) -> Result<(), String> {
        let all = self.rotation_rad.iter().chain(&self.translation_m);
        if all.clone().any(|v| !v.is_finite() || *v <= 0.0) {
            return Err(
                "every σ must be a positive finite number (omit pose_sigma for an exact pose)"
                    .into(),
            );
        }
        Ok(())
    }
}

impl PoseConfig {
    /// The isometry, or a message saying what is wrong with it.
    pub fn isometry(&self) -> Result<Isometry3<f64>, String> {
        let t = Vector3::from(self.translation);
        if t.iter().any(|v| !v.is_finite()) {
            return Err("translation must be three finite numbers".into());
        }
        let given = [
            self.quaternion.is_some(),
            self.matrix.is_some(),
            self.look_at.is_some(),
            self.facing.is_some(),
        ];
        if given.iter().filter(|g| **g).count() != 1 {
            return Err("give exactly one of quaternion, matrix, look_at or facing".into());
        }
        if (self.yaw_deg != 0.0 || self.pitch_deg != 0.0) && self.facing.is_none() {
            return Err("yaw_deg and pitch_deg go with facing".into());
        }
        let origin = Point3::from(t);
        if let Some([w, x, y, z]) = self.quaternion {
            let q = Quaternion::new(w, x, y, z);
            let n = q.norm();
            if !n.is_finite() || (n - 1.0).abs() > 1e-6 {
                return Err(format!(
                    "quaternion [w, x, y, z] must have unit norm, has {n}"
                ));
            }
            return Ok(Isometry3::from_parts(
                Translation3::from(t),
                UnitQuaternion::from_quaternion(q),
            ));
        }
        if let Some(rows) = self.matrix {
            let m = Matrix3::from_row_slice(&rows.concat());
            let orthogonality = (m.transpose() * m - Matrix3::identity()).abs().max();
            if !m.iter().all(|v| v.is_finite()) || orthogonality > 1e-6 || m.determinant() < 0.0 {
                return Err(
                    "matrix must be a proper rotation (orthonormal, determinant +1)".into(),
                );
            }
            let r = Rotation3::from_matrix_unchecked(m);
            return Ok(Isometry3::from_parts(
                Translation3::from(t),
                UnitQuaternion::from_rotation_matrix(&r),
            ));
        }
        if let Some(target) = self.look_at {
            return look_at(origin, Point3::from(target)).ok_or_else(|| {
                "look_at must not be the position itself or straight above or below it".into()
            });
        }
        let target = self.facing.expect("one of the four was given");
        let upright = facing(origin, Point3::from(target))
            .ok_or_else(|| "facing must not be straight above or below the marker".to_string())?;
        Ok(turned(
            &upright,
            self.yaw_deg.to_radians(),
            self.pitch_deg.to_radians(),
        ))
    }
}

impl SiteConfig {
    /// Reads, parses and checks a site file.
    pub fn load(path: &Path) -> anyhow::Result<SiteConfig> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read site configuration {}", path.display()))?;
        SiteConfig::parse(path, &text)
    }

    /// Parses and checks a site file's text as if read from `path`: errors name `path`, and
    /// the calibration files it names are read relative to `path`'s folder.
    pub fn parse(path: &Path, text: &str) -> anyhow::Result<SiteConfig> {
        let mut config: SiteConfig = toml::from_str(text)
            .with_context(|| format!("{}: not a valid site configuration", path.display()))?;
        config.path = path.to_owned();
        config.validate()?;
        config.resolved = crate::site_calibration::resolve(&config)?;
        Ok(config)
    }

    pub(crate) fn fail(&self, field: String, message: impl std::fmt::Display) -> anyhow::Error {
        anyhow::anyhow!("{}: {field}: {message}", self.path.display())
    }

    fn validate(&self) -> anyhow::Result<()> {
        let e = &self.estimator;
        if !(e.sigma_u_px.is_finite() && e.sigma_u_px > 0.0) {
            return Err(self.fail(
                "estimator.sigma_u_px".into(),
                "expected a positive number of pixels",
            ));
        }
        if !matches!(e.robust_loss.as_str(), "huber" | "cauchy") {
            return Err(self.fail(
                "estimator.robust_loss".into(),
                format!("{:?}: expected \"huber\" or \"cauchy\"", e.robust_loss),
            ));
        }
        if !(e.gate_probability > 0.5 && e.gate_probability < 1.0) {
            return Err(self.fail(
                "estimator.gate_probability".into(),
                "expected a probability between 0.5 and 1",
            ));
        }
        self.detector
            .validate()
            .map_err(|err| self.fail("detector".into(), err))?;
        self.tracking
            .validate()
            .map_err(|err| self.fail("tracking".into(), err))?;
        if !(self.refine.settings.gamma.is_finite() && self.refine.settings.gamma > 0.0) {
            return Err(self.fail("refine.gamma".into(), "expected a positive number"));
        }

        let mut names = HashSet::from([WORLD.to_string()]);
        let mut unique = |field: String, name: &str| -> anyhow::Result<()> {
            if name.is_empty() || !names.insert(name.to_string()) {
                return Err(self.fail(field, format!("name {name:?} is empty or used twice (names are shared by bodies, cameras and markers; \"world\" is taken)")));
            }
            Ok(())
        };
        for (i, b) in self.bodies.iter().enumerate() {
            unique(format!("bodies[{i}].name"), &b.name)?;
        }
        for (i, c) in self.cameras.iter().enumerate() {
            unique(format!("cameras[{i}].name"), &c.name)?;
        }
        for (i, m) in self.markers.iter().enumerate() {
            unique(format!("markers[{i}].name"), &m.name)?;
        }
        let bodies: Vec<&str> = std::iter::once(WORLD)
            .chain(self.bodies.iter().map(|b| b.name.as_str()))
            .collect();
        let body_exists = |field: String, name: &str| -> anyhow::Result<()> {
            if bodies.contains(&name) {
                Ok(())
            } else {
                Err(self.fail(
                    field,
                    format!(
                        "body {name:?} is not defined (bodies: {})",
                        bodies.join(", ")
                    ),
                ))
            }
        };

        for (i, b) in self.bodies.iter().enumerate() {
            let at = |f: &str| format!("bodies[{i}] ({:?}).{f}", b.name);
            body_exists(at("parent"), &b.parent)?;
            if b.parent == b.name {
                return Err(self.fail(at("parent"), "a body cannot be placed in itself"));
            }
            if let Some(p) = &b.pose {
                p.isometry().map_err(|m| self.fail(at("pose"), m))?;
            } else if b.pose_sigma.is_some() || b.calibration_sigma.is_some() {
                return Err(self.fail(at("pose_sigma"), "a σ goes with a known pose"));
            }
            if let Some(p) = &b.planned {
                p.isometry().map_err(|m| self.fail(at("planned"), m))?;
            }
            self.check_sigmas(&at, b.pose_sigma.as_ref(), b.calibration_sigma.as_ref())?;
        }
        for (i, c) in self.cameras.iter().enumerate() {
            let at = |f: &str| format!("cameras[{i}] ({:?}).{f}", c.name);
            body_exists(at("body"), &c.body)?;
            self.check_inline_intrinsics(c, &at)?;
            match (&c.pose, &c.pose_from) {
                (Some(p), None) => {
                    p.isometry().map_err(|m| self.fail(at("pose"), m))?;
                }
                (None, Some(_)) => {
                    if c.pose_sigma.is_some() || c.calibration_sigma.is_some() {
                        return Err(self.fail(
                            at("pose_from"),
                            "the cluster file's covariance is the pose's uncertainty: drop \
                             pose_sigma / calibration_sigma",
                        ));
                    }
                }
                _ => {
                    return Err(self.fail(
                        at("pose"),
                        "give exactly one of pose (T_body_camera) or pose_from (a cluster \
                         calibration file)",
                    ));
                }
            }
            self.check_sigmas(&at, c.pose_sigma.as_ref(), c.calibration_sigma.as_ref())?;
            if let Some(d) = &c.device {
                d.validate()
                    .map_err(|(field, m)| self.fail(at(&format!("device.{field}")), m))?;
            }
        }
        let mut tags: BTreeMap<(TagFamily, u32), &str> = BTreeMap::new();
        for (i, m) in self.markers.iter().enumerate() {
            let at = |f: &str| format!("markers[{i}] ({:?}).{f}", m.name);
            body_exists(at("body"), &m.body)?;
            if !self.detector.families.contains(&m.family) {
                return Err(self.fail(
                    at("family"),
                    format!("{} is not among detector.families", m.family),
                ));
            }
            self.board(m)
                .validate()
                .map_err(|err| self.fail(at("ids"), err))?;
            for &id in &m.ids {
                if let Some(other) = tags.insert((m.family, id), &m.name) {
                    return Err(self.fail(at("ids"), format!("{} id {id} is also on marker {other:?}: every tag must belong to one marker", m.family)));
                }
            }
            match (&m.pose, &m.pose_from) {
                (Some(p), None) => {
                    p.isometry().map_err(|msg| self.fail(at("pose"), msg))?;
                }
                (None, Some(_)) if m.pose_sigma.is_some() || m.calibration_sigma.is_some() => {
                    return Err(self.fail(
                        at("pose_from"),
                        "the stick file's covariance is the pose's uncertainty: drop pose_sigma \
                         / calibration_sigma",
                    ));
                }
                (None, Some(_)) => {}
                _ => {
                    return Err(self.fail(
                        at("pose"),
                        "give exactly one of pose (T_body_marker) or pose_from (a stick \
                         calibration file)",
                    ));
                }
            }
            self.check_sigmas(&at, m.pose_sigma.as_ref(), m.calibration_sigma.as_ref())?;
        }
        for (i, p) in self.points.iter().enumerate() {
            let at = |f: &str| format!("points[{i}] ({:?}).{f}", p.name);
            body_exists(at("body"), &p.body)?;
            if p.position.iter().any(|v| !v.is_finite()) {
                return Err(self.fail(at("position"), "expected three finite numbers (metres)"));
            }
        }
        if let Some(b) = &self.bucket {
            body_exists("bucket.body".into(), &b.body)?;
            if b.body == WORLD {
                return Err(self.fail(
                    "bucket.body".into(),
                    "the bucket hangs on the stick, not the world",
                ));
            }
            if !(b.potentiometer_sigma.is_finite() && b.potentiometer_sigma >= 0.0) {
                return Err(self.fail(
                    "bucket.potentiometer_sigma".into(),
                    "expected a number ≥ 0 in the reading's unit",
                ));
            }
            if !(b.reading_margin.is_finite() && b.reading_margin >= 0.0) {
                return Err(self.fail("bucket.reading_margin".into(), "expected a number ≥ 0"));
            }
        }
        let sv = &self.server;
        if !(sv.max_fix_age_ms.is_finite() && sv.max_fix_age_ms > 0.0) {
            return Err(self.fail(
                "server.max_fix_age_ms".into(),
                "expected a positive number of ms",
            ));
        }
        if !(sv.sim_rate_hz.is_finite() && sv.sim_rate_hz > 0.0 && sv.sim_rate_hz <= 60.0) {
            return Err(self.fail("server.sim_rate_hz".into(), "expected a rate in (0, 60] Hz"));
        }
        if !(sv.pairing_tolerance_ms.is_finite() && sv.pairing_tolerance_ms > 0.0) {
            return Err(self.fail(
                "server.pairing_tolerance_ms".into(),
                "expected a positive number of ms",
            ));
        }
        if !(sv.camera_timeout_ms.is_finite() && sv.camera_timeout_ms >= sv.pairing_tolerance_ms) {
            return Err(self.fail(
                "server.camera_timeout_ms".into(),
                "expected a number of ms no less than server.pairing_tolerance_ms",
            ));
        }
        if let Some(g) = &self.guidance {
            let positive = [
                ("guidance.k_sigma", g.k_sigma),
                ("guidance.caution_band_m", g.caution_band_m),
                ("guidance.hysteresis_m", g.hysteresis_m),
            ];
            for (field, v) in positive {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(self.fail(field.into(), "expected a number ≥ 0"));
                }
            }
            if self.bucket.is_none() {
                return Err(self.fail(
                    "guidance".into(),
                    "guidance compares the teeth with the design: it needs a [bucket]",
                ));
            }
        }
        if self.cameras.is_empty() {
            bail!(
                "{}: cameras: at least one camera is needed",
                self.path.display()
            );
        }
        Ok(())
    }

    fn check_sigmas(
        &self,
        at: &dyn Fn(&str) -> String,
        prior: Option<&PoseSigma>,
        calibration: Option<&PoseSigma>,
    ) -> anyhow::Result<()> {
        if prior.is_some() && calibration.is_some() {
            return Err(self.fail(
                at("calibration_sigma"),
                "give pose_sigma (a prior the estimator adjusts) or calibration_sigma (a \
                 calibration held exact), not both",
            ));
        }
        if let Some(s) = prior {
            s.validate().map_err(|m| self.fail(at("pose_sigma"), m))?;
        }
        if let Some(s) = calibration {
            s.validate()
                .map_err(|m| self.fail(at("calibration_sigma"), m))?;
        }
        Ok(())
    }

    /// Inline intrinsics are all there (or none, with `intrinsics_file`) and form a valid camera.
    fn check_inline_intrinsics(
        &self,
        c: &CameraConfig,
        at: &dyn Fn(&str) -> String,
    ) -> anyhow::Result<()> {
        let inline = [
            ("width", c.width.is_some()),
            ("height", c.height.is_some()),
            ("fx", c.fx.is_some()),
            ("fy", c.fy.is_some()),
            ("cx", c.cx.is_some()),
            ("cy", c.cy.is_some()),
            ("distortion", c.distortion.is_some()),
            ("intrinsics_sigma", c.intrinsics_sigma.is_some()),
        ];
        if c.intrinsics_file.is_some() {
            if let Some((field, _)) = inline.iter().find(|(_, given)| *given) {
                return Err(self.fail(
                    at(field),
                    "the intrinsics come from intrinsics_file: drop the inline ones",
                ));
            }
            return Ok(());
        }
        if c.intrinsics_camera.is_some() {
            return Err(self.fail(at("intrinsics_camera"), "goes with intrinsics_file"));
        }
        if let Some((field, _)) = inline[..6].iter().find(|(_, given)| !*given) {
            return Err(self.fail(
                at(field),
                "missing: give width, height, fx, fy, cx and cy (pixels), or intrinsics_file",
            ));
        }
        self.inline_model(c)
            .validate()
            .map_err(|err| self.fail(at("intrinsics"), err))?;
        if let Some(sigma) = &c.intrinsics_sigma {
            sigma
                .covariance()
                .map_err(|m| self.fail(at("intrinsics_sigma"), m))?;
        }
        Ok(())
    }

    /// The inline intrinsics (checked present by `check_inline_intrinsics`).
    pub(crate) fn inline_model(&self, c: &CameraConfig) -> CameraModel {
        CameraModel {
            width: c.width.unwrap_or_default(),
            height: c.height.unwrap_or_default(),
            intrinsics: Intrinsics {
                fx: c.fx.unwrap_or_default(),
                fy: c.fy.unwrap_or_default(),
                cx: c.cx.unwrap_or_default(),
                cy: c.cy.unwrap_or_default(),
            },
            distortion: c.distortion.unwrap_or_default(),
        }
    }

    pub fn board(&self, m: &MarkerConfig) -> MarkerBoard {
        MarkerBoard {
            family: m.family,
            tag_size: m.tag_size,
            rows: m.rows,
            cols: m.cols,
            gap: m.gap,
            ids: m.ids.clone(),
        }
    }
}
