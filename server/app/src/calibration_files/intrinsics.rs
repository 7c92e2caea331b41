//! `kind = "intrinsics"`: one camera's calibrated intrinsics, written by `digsight calibrate
//! intrinsics`.

use std::path::{Path, PathBuf};

use digsight_vision::{CameraModel, MarkerBoard, TagFamily};
use nalgebra::SMatrix;
use serde::{Deserialize, Serialize};

use super::common::{
    FORMAT_VERSION, FieldError, FieldResult, RawParams, check_non_negative, check_rfc3339_utc,
    covariance_from_rows, parse_json, read_json, refuse, rows_of, write_json,
};

pub const KIND: &str = "intrinsics";

/// Covariance of `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`.
pub type IntrinsicsCovariance = SMatrix<f64, 9, 9>;

/// Where an [`IntrinsicsFile`] came from: only digsight's own files carry a covariance.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum IntrinsicsSource {
    /// digsight's JSON (or built in memory, to be saved as such).
    Digsight,
    /// A Kalibr camchain or camera YAML; `entry` is the camera's key (`cam0`, …).
    Kalibr { entry: String },
    /// An OpenCV FileStorage YAML (`%YAML:1.0`, `!!opencv-matrix`).
    OpenCv,
    /// A ROS `camera_info` YAML (`distortion_model: plumb_bob`).
    RosCameraInfo,
}

impl IntrinsicsSource {
    pub fn describe(&self) -> String {
        match self {
            IntrinsicsSource::Digsight => "digsight intrinsics file".into(),
            IntrinsicsSource::Kalibr { entry } => format!("Kalibr camchain, {entry}"),
            IntrinsicsSource::OpenCv => "OpenCV calibration YAML".into(),
            IntrinsicsSource::RosCameraInfo => "ROS camera_info YAML".into(),
        }
    }
}

/// One image of the calibration as the command used it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewRecord {
    /// The image's path as it was given.
    pub image: String,
    pub used: bool,
    /// RMS reprojection error of the view's corners, px; null when it was left out before the
    /// solve.
    pub rms_px: Option<f64>,
    /// Why the view was not used; null when it was.
    pub rejected: Option<String>,
}

/// The board layout the calibration saw (`board_layout.rs`'s fields without the paper margin).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardRecord {
    pub family: TagFamily,
    pub rows: u32,
    pub cols: u32,
    /// Edge of a tag's black square, metres.
    pub tag_size: f64,
    /// Between neighbouring black squares, metres.
    pub gap: f64,
    pub first_id: u32,
}

impl BoardRecord {
    pub fn from_board(board: &MarkerBoard, first_id: u32) -> Self {
        BoardRecord {
            family: board.family,
            rows: board.rows,
            cols: board.cols,
            tag_size: board.tag_size,
            gap: board.gap,
            first_id,
        }
    }

    fn check(&self) -> FieldResult<()> {
        check_positive("board.tag_size", self.tag_size)?;
        check_non_negative("board.gap", self.gap)?;
        if self.rows == 0 || self.cols == 0 {
            return Err(FieldError::new(
                "board",
                format!(
                    "{}x{} tags: expected at least one row and column",
                    self.rows, self.cols
                ),
            ));
        }
        Ok(())
    }
}

fn check_positive(field: &str, v: f64) -> FieldResult<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("{v}: expected a positive number"),
        ))
    }
}

/// How the distortion model was chosen, what the data say of it, and the field error its
/// covariance implies (`digsight calibrate intrinsics`, README "Choosing the distortion model").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCheckRecord {
    /// The distortion terms of `intrinsics`, e.g. `"k1,k2,p1,p2"`.
    pub distortion_model: String,
    /// `"data"` (chosen by the tests) or `"forced"` (`--distortion`).
    pub chosen_by: String,
    /// What the data choose; differs from `distortion_model` only when forced.
    pub selected: String,
    /// Significance of the nested-model and residual-structure tests.
    pub significance: f64,
    pub candidates: Vec<CandidateRecord>,
    pub tests: Vec<NestedTestRecord>,
    /// The 1σ field error of `intrinsics` at the centre, edge midpoints, corners and the worst
    /// place of the image.
    pub field_error: Vec<FieldPointRecord>,
    /// Empty when nothing is wrong; otherwise each names its evidence.
    pub warnings: Vec<String>,
}

/// One candidate model's fit on the same views.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CandidateRecord {
    pub model: String,
    pub rms_px: f64,
    /// √(Σr² / (m − n)), px.
    pub sigma_hat_px: f64,
    pub bic: f64,
    /// Residual structure over the image's cells: χ², its dof and p-value, the worst cell's
    /// mean residual (px).
    pub cells_chi2: f64,
    pub cells_dof: usize,
    pub cells_p_value: f64,
    pub worst_cell_mean_px: f64,
    /// Views the richest model used that this one lost to the RMS limit.
    pub lost_views: Vec<usize>,
}

/// A nested-model test: `richer` against `simpler`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NestedTestRecord {
    pub simpler: String,
    pub richer: String,
    pub chi2: f64,
    pub dof: usize,
    pub p_value: f64,
    /// How far apart the two fits put the same ray, at most (px), and the simpler fit's 1σ
    /// field error there.
    pub max_difference_px: f64,
    pub simpler_sigma_px: f64,
}

/// The 1σ pixel ellipse of a ray at one place of the image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldPointRecord {
    pub place: String,
    /// Pixel, (0, 0) at the centre of the top-left pixel.
    pub u: f64,
    pub v: f64,
    pub sigma_major_px: f64,
    pub sigma_minor_px: f64,
}

impl ModelCheckRecord {
    fn check(&self) -> FieldResult<()> {
        for (i, p) in self.field_error.iter().enumerate() {
            let field = format!("model_check.field_error[{i}]");
            check_non_negative(&format!("{field}.sigma_major_px"), p.sigma_major_px)?;
            check_non_negative(&format!("{field}.sigma_minor_px"), p.sigma_minor_px)?;
        }
        Ok(())
    }
}

/// One camera's intrinsics and how well they are known.
#[derive(Debug, Clone, PartialEq)]
pub struct IntrinsicsFile {
    pub camera: String,
    pub model: CameraModel,
    /// Of `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`, zero rows and columns for fixed parameters.
    /// None for imported YAML, which never carries one: see [`IntrinsicsFile::covariance_warning`].
    pub covariance: Option<IntrinsicsCovariance>,
    /// Corner noise σ the covariance is scaled by, px.
    pub sigma_px: Option<f64>,
    /// RMS reprojection error over all used corners, px.
    pub rms_px: Option<f64>,
    pub views: Vec<ViewRecord>,
    pub board: Option<BoardRecord>,
    /// digsight's own calibrations since the model check; None for older files and imports.
    pub model_check: Option<ModelCheckRecord>,
    /// RFC 3339 UTC; for an import, the YAML file's modification time.
    pub created: String,
    pub digsight_version: String,
    pub source: IntrinsicsSource,
    /// The file it was loaded from, if any.
    pub path: Option<PathBuf>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawIntrinsicsFile {
    kind: String,
    format_version: u32,
    camera: String,
    width: u32,
    height: u32,
    intrinsics: RawParams,
    covariance: Option<Vec<Vec<f64>>>,
    sigma_px: Option<f64>,
    rms_px: Option<f64>,
    views_used: usize,
    views: Vec<ViewRecord>,
    board: Option<BoardRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    model_check: Option<ModelCheckRecord>,
    created: String,
    digsight_version: String,
}

impl IntrinsicsFile {
    pub fn views_used(&self) -> usize {
        self.views.iter().filter(|v| v.used).count()
    }

    /// `Some(text to warn with)` when the intrinsics come without a covariance, so that whoever
    /// uses them knows they will be taken as exact.
    pub fn covariance_warning(&self) -> Option<String> {
        if self.covariance.is_some() {
            return None;
        }
        let from = self
            .path
            .as_ref()
            .map(|p| format!("{} ({})", p.display(), self.source.describe()))
            .unwrap_or_else(|| self.source.describe());
        Some(format!(
            "{from}: no covariance of camera {}'s intrinsics; they will be taken as exact",
            self.camera
        ))
    }

    /// Reads and checks a digsight intrinsics JSON; every error names the file and the field.
    pub fn load(path: &Path) -> anyhow::Result<IntrinsicsFile> {
        let raw: RawIntrinsicsFile = read_json(path, KIND)?;
        IntrinsicsFile::checked(path, &raw)
    }

    /// [`IntrinsicsFile::load`] of a file's text; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> anyhow::Result<IntrinsicsFile> {
        let raw: RawIntrinsicsFile = parse_json(path, text, KIND)?;
        IntrinsicsFile::checked(path, &raw)
    }

    fn checked(path: &Path, raw: &RawIntrinsicsFile) -> anyhow::Result<IntrinsicsFile> {
        let mut file = from_raw(raw).map_err(|e| e.in_file(path))?;
        file.path = Some(path.to_owned());
        Ok(file)
    }

    /// Writes the file atomically (temporary file, then rename) after the checks `load` makes,
    /// so that what is saved can always be loaded.
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        let raw = self.to_raw();
        from_raw(&raw).map_err(|e| refuse(path, e))?;
        write_json(path, &raw)
    }

    fn to_raw(&self) -> RawIntrinsicsFile {
        RawIntrinsicsFile {
            kind: KIND.into(),
            format_version: FORMAT_VERSION,
            camera: self.camera.clone(),
            width: self.model.width,
            height: self.model.height,
            intrinsics: RawParams::from_model(&self.model),
            covariance: self.covariance.as_ref().map(rows_of),
            sigma_px: self.sigma_px,
            rms_px: self.rms_px,
            views_used: self.views_used(),
            views: self.views.clone(),
            board: self.board.clone(),
            model_check: self.model_check.clone(),
            created: self.created.clone(),
            digsight_version: self.digsight_version.clone(),
        }
    }
}

fn from_raw(raw: &RawIntrinsicsFile) -> FieldResult<IntrinsicsFile> {
    check_camera_name("camera", &raw.camera)?;
    let model = raw.intrinsics.to_model(raw.width, raw.height)?;
    let covariance = raw
        .covariance
        .as_deref()
        .map(|rows| covariance_from_rows::<9>("covariance", rows))
        .transpose()?;
    if let Some(s) = raw.sigma_px {
        check_non_negative("sigma_px", s)?;
    }
    if let Some(r) = raw.rms_px {
        check_non_negative("rms_px", r)?;
    }
    check_views(&raw.views, raw.views_used)?;
    if let Some(board) = &raw.board {
        board.check()?;
    }
    if let Some(check) = &raw.model_check {
        check.check()?;
    }
    check_rfc3339_utc("created", &raw.created)?;
    Ok(IntrinsicsFile {
        camera: raw.camera.clone(),
        model,
        covariance,
        sigma_px: raw.sigma_px,
        rms_px: raw.rms_px,
        views: raw.views.clone(),
        board: raw.board.clone(),
        model_check: raw.model_check.clone(),
        created: raw.created.clone(),
        digsight_version: raw.digsight_version.clone(),
        source: IntrinsicsSource::Digsight,
        path: None,
    })
}

pub fn check_camera_name(field: &str, name: &str) -> FieldResult<()> {
    if name.trim().is_empty() || name.chars().any(char::is_control) {
        Err(FieldError::new(
            field,
            format!("{name:?}: expected a camera name (one line of text)"),
        ))
    } else {
        Ok(())
    }
}

fn check_views(views: &[ViewRecord], views_used: usize) -> FieldResult<()> {
    for (i, v) in views.iter().enumerate() {
        let field = format!("views[{i}]");
        if let Some(r) = v.rms_px {
            check_non_negative(&format!("{field}.rms_px"), r)?;
        }
        match (v.used, &v.rejected) {
            (true, Some(reason)) => {
                return Err(FieldError::new(
                    field,
                    format!("is marked used but also rejected ({reason:?})"),
                ));
            }
            (false, None) => {
                return Err(FieldError::new(
                    field,
                    "is marked not used but gives no `rejected` reason",
                ));
            }
            _ => {}
        }
    }
    let used = views.iter().filter(|v| v.used).count();
    if used != views_used {
        return Err(FieldError::new(
            "views_used",
            format!("is {views_used} but {used} of the `views` are marked used"),
        ));
    }
    Ok(())
}
