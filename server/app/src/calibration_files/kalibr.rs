//! Kalibr's camchain (`cam0: {camera_model: pinhole, …}, cam1: …`) and single-camera YAML.
//! Kalibr's `pinhole` projection with `radtan` distortion is OpenCV's, pixel convention included.

use digsight_vision::{CameraModel, Distortion};
use yaml_rust2::Yaml;

use super::common::{FieldError, FieldResult};
use super::intrinsics::IntrinsicsSource;
use super::yaml::{Imported, checked, exactly, get, numbers, required, show, size, text};

/// The camchain's cameras in file order: keys whose value is a mapping with `camera_model`.
pub(super) fn entries(root: &Yaml) -> impl Iterator<Item = (&str, &Yaml)> {
    root.as_hash().into_iter().flatten().filter_map(|(k, v)| {
        let key = k.as_str()?;
        get(v, "camera_model").map(|_| (key, v))
    })
}

/// `/left/image_raw` → `left`: the name Kalibr users know a camera by.
fn topic_name(entry: &Yaml) -> Option<&str> {
    get(entry, "rostopic")?
        .as_str()?
        .split('/')
        .find(|s| !s.is_empty())
}

pub(super) fn camchain(root: &Yaml, camera: Option<&str>) -> FieldResult<Imported> {
    let entries: Vec<(&str, &Yaml)> = entries(root).collect();
    let matches = |key: &str, entry: &Yaml, wanted: &str| {
        key == wanted
            || topic_name(entry) == Some(wanted)
            || get(entry, "rostopic").and_then(Yaml::as_str) == Some(wanted)
    };
    let chosen = match camera {
        Some(wanted) => entries.iter().find(|(k, e)| matches(k, e, wanted)),
        None if entries.len() == 1 => entries.first(),
        None => None,
    };
    let Some((key, entry)) = chosen else {
        let listed: Vec<String> = entries
            .iter()
            .map(|(k, e)| match topic_name(e) {
                Some(t) => format!("{k} ({t})"),
                None => k.to_string(),
            })
            .collect();
        let why = match camera {
            Some(wanted) => format!("no camera {wanted:?}"),
            None => "several cameras, and none was chosen".into(),
        };
        return Err(FieldError::new(
            "camera",
            format!(
                "{why}: the camchain has {}; choose one by its key or rostopic name",
                listed.join(", ")
            ),
        ));
    };
    Ok(Imported {
        name: topic_name(entry).map(str::to_owned),
        model: one_camera(key, entry)?,
        rms_px: None,
        source: IntrinsicsSource::Kalibr {
            entry: key.to_string(),
        },
    })
}

/// One Kalibr camera: `camera_model: pinhole`, `intrinsics: [fu, fv, pu, pv]`,
/// `distortion_model: radtan` (`[k1, k2, r1, r2]`, OpenCV's k1 k2 p1 p2) or `none`,
/// `resolution: [w, h]`.
pub(super) fn one_camera(key: &str, entry: &Yaml) -> FieldResult<CameraModel> {
    let field = |name: &str| format!("{key}.{name}");
    let model = text(
        &field("camera_model"),
        required(entry, &field("camera_model"), "camera_model", "pinhole")?,
    )?;
    if model != "pinhole" {
        return Err(FieldError::new(
            field("camera_model"),
            format!(
                "Kalibr's {model:?} camera model is not supported: digsight's camera is \
                 pinhole with radial-tangential (OpenCV) distortion"
            ),
        ));
    }
    let k = required(
        entry,
        &field("intrinsics"),
        "intrinsics",
        "[fu, fv, pu, pv]",
    )?;
    let [fx, fy, cx, cy] = exactly::<4>(
        &field("intrinsics"),
        numbers(&field("intrinsics"), k, "numbers")?,
        "fu, fv, pu, pv",
    )?;
    let r = required(entry, &field("resolution"), "resolution", "[width, height]")?;
    let sizes = r.as_vec().filter(|v| v.len() == 2).ok_or_else(|| {
        FieldError::new(
            field("resolution"),
            format!("{}: expected [width, height]", show(r)),
        )
    })?;
    let width = size(&field("resolution[0]"), &sizes[0])?;
    let height = size(&field("resolution[1]"), &sizes[1])?;
    let distortion = distortion(key, entry)?;
    checked(
        CameraModel::pinhole(width, height, fx, fy, cx, cy).with_distortion(distortion),
        &field("intrinsics"),
    )
}

fn distortion(key: &str, entry: &Yaml) -> FieldResult<Distortion> {
    let model_field = format!("{key}.distortion_model");
    let coeffs_field = format!("{key}.distortion_coeffs");
    let model = text(
        &model_field,
        required(entry, &model_field, "distortion_model", "radtan")?,
    )?;
    let coeffs = match get(entry, "distortion_coeffs") {
        Some(c) => numbers(&coeffs_field, c, "numbers")?,
        None => Vec::new(),
    };
    match model {
        "radtan" => {
            let [k1, k2, p1, p2] = exactly::<4>(&coeffs_field, coeffs, "k1, k2, r1, r2")?;
            Ok(Distortion {
                k1,
                k2,
                p1,
                p2,
                k3: 0.0,
            })
        }
        "none" if coeffs.iter().all(|c| *c == 0.0) => Ok(Distortion::default()),
        "none" => Err(FieldError::new(
            coeffs_field,
            "non-zero coefficients with distortion_model none",
        )),
        other => Err(FieldError::new(
            model_field,
            format!(
                "Kalibr's {other:?} distortion model is not supported: digsight's is radtan \
                 (OpenCV's k1, k2, p1, p2, k3)"
            ),
        )),
    }
}
