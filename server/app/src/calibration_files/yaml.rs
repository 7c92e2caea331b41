//! Import of camera intrinsics that other tools wrote as YAML: Kalibr's camchain (or single
//! camera) files, OpenCV's FileStorage (`%YAML:1.0`, `!!opencv-matrix`) and ROS `camera_info`.
//!
//! Pixel convention: OpenCV, Kalibr (whose `pinhole`/`radtan` projection is OpenCV's) and ROS
//! (whose `camera_info` is OpenCV's `plumb_bob`) all put (0, 0) at the centre of the top-left
//! pixel, as digsight does (DESIGN.md), so cx and cy are taken as they are, with no half-pixel
//! shift.
//!
//! None of these files carries a covariance of the intrinsics: imports have `covariance: None`
//! and [`IntrinsicsFile::covariance_warning`] says so.

use std::path::Path;
use std::time::UNIX_EPOCH;

use anyhow::Context;
use digsight_vision::CameraModel;
use yaml_rust2::parser::{Event, Parser};
use yaml_rust2::{Yaml, YamlLoader};

use super::common::{FieldError, FieldResult, digsight_version, now_rfc3339, rfc3339_from_unix};
use super::intrinsics::{IntrinsicsFile, IntrinsicsSource};
use super::{kalibr, opencv};

/// Reads intrinsics from the YAML `text` of `path`; `camera` picks a camera of a Kalibr camchain
/// and names the result.
pub fn import_yaml(
    path: &Path,
    text: &str,
    camera: Option<&str>,
) -> anyhow::Result<IntrinsicsFile> {
    let file = path.display();
    let docs = load_yaml(&without_opencv_directive(text))
        .with_context(|| format!("{file}: not valid YAML"))?;
    let root = docs
        .first()
        .filter(|d| matches!(d, Yaml::Hash(_)))
        .with_context(|| format!("{file}: expected a YAML mapping of calibration fields"))?;
    let imported = if get(root, "camera_matrix").is_some() {
        let opencv = text.trim_start().starts_with("%YAML") || text.contains("!!opencv-matrix");
        opencv::opencv_or_ros(root, opencv)
    } else if get(root, "camera_model").is_some() {
        kalibr::one_camera("(top level)", root).map(|model| Imported {
            name: None,
            model,
            rms_px: None,
            source: IntrinsicsSource::Kalibr {
                entry: "(top level)".into(),
            },
        })
    } else if kalibr::entries(root).next().is_some() {
        kalibr::camchain(root, camera)
    } else {
        return Err(anyhow::anyhow!(
            "{file}: not a camera calibration digsight reads: expected digsight's JSON \
             (\"kind\": \"intrinsics\"), a Kalibr camchain (cam0: {{camera_model: pinhole, …}}), \
             an OpenCV FileStorage YAML (camera_matrix: !!opencv-matrix) or a ROS camera_info \
             YAML (camera_matrix: {{rows, cols, data}})"
        ));
    }
    .map_err(|e| e.in_file(path))?;
    let name = camera
        .map(str::to_owned)
        .or(imported.name)
        .or_else(|| path.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .unwrap_or_else(|| "camera".into());
    Ok(IntrinsicsFile {
        camera: name,
        model: imported.model,
        covariance: None,
        sigma_px: None,
        rms_px: imported.rms_px,
        views: Vec::new(),
        board: None,
        model_check: None,
        created: modified_time(path),
        digsight_version: digsight_version(),
        source: imported.source,
        path: Some(path.to_owned()),
    })
}

/// Deeper than any calibration file nests (Kalibr's are 3 levels), shallow enough for any
/// thread's stack: yaml-rust2's loader recurses once per level, and 10,000 nested `- ` overflow
/// a 2 MiB stack (found by fuzzing).
const MAX_DEPTH: usize = 64;

/// The documents of a YAML text, as `YamlLoader::load_from_str` gives them, once a first pass
/// over its events found no nesting beyond [`MAX_DEPTH`] and no aliases: none of the tools
/// writes them, and each alias is a deep copy of its anchor, so a few kilobytes of nested
/// aliases would grow to gigabytes.
fn load_yaml(text: &str) -> anyhow::Result<Vec<Yaml>> {
    let mut parser = Parser::new_from_str(text);
    let mut depth = 0usize;
    loop {
        let (event, mark) = parser.next_token()?;
        match event {
            Event::SequenceStart(..) | Event::MappingStart(..) => {
                depth += 1;
                if depth > MAX_DEPTH {
                    anyhow::bail!(
                        "line {}: nested deeper than {MAX_DEPTH} levels, expected a calibration's \
                         few",
                        mark.line()
                    );
                }
            }
            Event::SequenceEnd | Event::MappingEnd => depth = depth.saturating_sub(1),
            Event::Alias(_) => anyhow::bail!(
                "line {}: an alias (*name): calibration files are read without YAML aliases",
                mark.line()
            ),
            Event::StreamEnd => break,
            _ => {}
        }
    }
    Ok(YamlLoader::load_from_str(text)?)
}

/// What a YAML file says about one camera.
pub(super) struct Imported {
    /// The camera's own name in the file, if it has one.
    pub(super) name: Option<String>,
    pub(super) model: CameraModel,
    pub(super) rms_px: Option<f64>,
    pub(super) source: IntrinsicsSource,
}

/// OpenCV writes `%YAML:1.0`, which is not a YAML 1.2 directive (that would be `%YAML 1.2`): the
/// line is blanked rather than removed so that the parser's line numbers stay the file's.
fn without_opencv_directive(text: &str) -> String {
    match text.split_once('\n') {
        Some((first, rest)) if first.trim_start().starts_with("%YAML") => format!("\n{rest}"),
        None if text.trim_start().starts_with("%YAML") => String::new(),
        _ => text.to_owned(),
    }
}

/// When the tool wrote the file: the only creation time an import has.
fn modified_time(path: &Path) -> String {
    std::fs::metadata(path)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map(|d| rfc3339_from_unix(d.as_secs()))
        .unwrap_or_else(now_rfc3339)
}

pub(super) fn get<'a>(map: &'a Yaml, key: &str) -> Option<&'a Yaml> {
    match &map[key] {
        Yaml::BadValue => None,
        v => Some(v),
    }
}

pub(super) fn required<'a>(
    map: &'a Yaml,
    field: &str,
    key: &str,
    expected: &str,
) -> FieldResult<&'a Yaml> {
    get(map, key).ok_or_else(|| FieldError::new(field, format!("missing, expected {expected}")))
}

pub(super) fn number(field: &str, y: &Yaml) -> FieldResult<f64> {
    let v = y.as_f64().or_else(|| y.as_i64().map(|i| i as f64));
    match v {
        Some(v) if v.is_finite() => Ok(v),
        _ => Err(FieldError::new(
            field,
            format!("{}: expected a finite number", show(y)),
        )),
    }
}

pub(super) fn numbers(field: &str, y: &Yaml, expected: &str) -> FieldResult<Vec<f64>> {
    let items = y.as_vec().ok_or_else(|| {
        FieldError::new(field, format!("{}: expected a list of {expected}", show(y)))
    })?;
    items
        .iter()
        .enumerate()
        .map(|(i, v)| number(&format!("{field}[{i}]"), v))
        .collect()
}

pub(super) fn size(field: &str, y: &Yaml) -> FieldResult<u32> {
    match y.as_i64() {
        Some(v) if v > 0 && v <= u32::MAX as i64 => Ok(v as u32),
        _ => Err(FieldError::new(
            field,
            format!("{}: expected a positive whole number of pixels", show(y)),
        )),
    }
}

pub(super) fn text<'a>(field: &str, y: &'a Yaml) -> FieldResult<&'a str> {
    y.as_str()
        .ok_or_else(|| FieldError::new(field, format!("{}: expected a string", show(y))))
}

/// A short rendering of a YAML value for error messages.
pub(super) fn show(y: &Yaml) -> String {
    match y {
        Yaml::Real(s) | Yaml::String(s) => format!("{s:?}"),
        Yaml::Integer(i) => i.to_string(),
        Yaml::Boolean(b) => b.to_string(),
        Yaml::Array(a) => format!("a list of {}", a.len()),
        Yaml::Hash(_) => "a mapping".into(),
        Yaml::Null => "null".into(),
        _ => "this value".into(),
    }
}

/// Checks the count and returns the array.
pub(super) fn exactly<const N: usize>(
    field: &str,
    values: Vec<f64>,
    what: &str,
) -> FieldResult<[f64; N]> {
    <[f64; N]>::try_from(values).map_err(|v| {
        FieldError::new(
            field,
            format!("has {} numbers, expected {N} ({what})", v.len()),
        )
    })
}

pub(super) fn checked(model: CameraModel, field: &str) -> FieldResult<CameraModel> {
    model
        .validate()
        .map_err(|e| FieldError::new(field, e.to_string()))?;
    Ok(model)
}
