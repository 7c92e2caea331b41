//! `kind = "cluster"`: the poses of a rig's cameras in a reference camera's frame, from a
//! cluster calibration (`digsight calibrate cluster`, to come), optionally with refined
//! intrinsics.

use std::collections::BTreeSet;
use std::path::Path;

use digsight_vision::CameraModel;
use nalgebra::{Isometry3, Matrix6};
use serde::{Deserialize, Serialize};

use super::common::{
    FORMAT_VERSION, FieldError, FieldResult, RawParams, RawPose, check_non_negative,
    check_rfc3339_utc, covariance_from_rows, parse_json, read_json, refuse, rows_of, write_json,
};
use super::intrinsics::{IntrinsicsCovariance, check_camera_name};

pub const KIND: &str = "cluster";

/// One camera of the cluster.
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterCamera {
    pub name: String,
    /// `T_reference_camera`: maps this camera's coordinates into the reference camera's.
    pub pose_in_reference: Isometry3<f64>,
    /// 6×6, (rotation, translation), left perturbation in the reference frame:
    /// `T_true = exp(δ)·T`.
    pub covariance: Matrix6<f64>,
}

/// A camera's intrinsics as refined by the cluster calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraIntrinsics {
    pub camera: String,
    pub model: CameraModel,
    /// Of `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`, zero for fixed parameters.
    pub covariance: IntrinsicsCovariance,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ClusterFile {
    /// The camera whose frame the poses are in; it is one of `cameras`.
    pub reference: String,
    pub cameras: Vec<ClusterCamera>,
    /// Refined intrinsics, if the calibration refined them (empty otherwise).
    pub intrinsics: Vec<CameraIntrinsics>,
    pub rms_px: f64,
    /// Corner observations used.
    pub observations: usize,
    /// Names of the markers seen.
    pub markers: Vec<String>,
    pub created: String,
    pub digsight_version: String,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawClusterCamera {
    name: String,
    pose_in_reference: RawPose,
    covariance: Vec<Vec<f64>>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCameraIntrinsics {
    camera: String,
    width: u32,
    height: u32,
    intrinsics: RawParams,
    covariance: Vec<Vec<f64>>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawClusterFile {
    kind: String,
    format_version: u32,
    reference: String,
    cameras: Vec<RawClusterCamera>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    intrinsics: Vec<RawCameraIntrinsics>,
    rms_px: f64,
    observations: usize,
    markers: Vec<String>,
    created: String,
    digsight_version: String,
}

impl ClusterFile {
    pub fn load(path: &Path) -> anyhow::Result<ClusterFile> {
        let raw: RawClusterFile = read_json(path, KIND)?;
        from_raw(&raw).map_err(|e| e.in_file(path))
    }

    /// [`ClusterFile::load`] of a file's text; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> anyhow::Result<ClusterFile> {
        let raw: RawClusterFile = parse_json(path, text, KIND)?;
        from_raw(&raw).map_err(|e| e.in_file(path))
    }

    /// Writes the file atomically (temporary file, then rename) after the checks `load` makes,
    /// so that what is saved can always be loaded.
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        let raw = self.to_raw();
        from_raw(&raw).map_err(|e| refuse(path, e))?;
        write_json(path, &raw)
    }

    fn to_raw(&self) -> RawClusterFile {
        RawClusterFile {
            kind: KIND.into(),
            format_version: FORMAT_VERSION,
            reference: self.reference.clone(),
            cameras: self
                .cameras
                .iter()
                .map(|c| RawClusterCamera {
                    name: c.name.clone(),
                    pose_in_reference: RawPose::from_isometry(&c.pose_in_reference),
                    covariance: rows_of(&c.covariance),
                })
                .collect(),
            intrinsics: self
                .intrinsics
                .iter()
                .map(|i| RawCameraIntrinsics {
                    camera: i.camera.clone(),
                    width: i.model.width,
                    height: i.model.height,
                    intrinsics: RawParams::from_model(&i.model),
                    covariance: rows_of(&i.covariance),
                })
                .collect(),
            rms_px: self.rms_px,
            observations: self.observations,
            markers: self.markers.clone(),
            created: self.created.clone(),
            digsight_version: self.digsight_version.clone(),
        }
    }
}

fn from_raw(raw: &RawClusterFile) -> FieldResult<ClusterFile> {
    let cameras = raw
        .cameras
        .iter()
        .enumerate()
        .map(|(i, c)| camera_from_raw(c).map_err(|e| e.within(&format!("cameras[{i}]"))))
        .collect::<FieldResult<Vec<_>>>()?;
    let names = unique_names("cameras", cameras.iter().map(|c| c.name.as_str()))?;
    if !names.contains(raw.reference.as_str()) {
        return Err(FieldError::new(
            "reference",
            format!(
                "{:?} is not one of the cameras ({})",
                raw.reference,
                names.into_iter().collect::<Vec<_>>().join(", ")
            ),
        ));
    }
    let intrinsics = raw
        .intrinsics
        .iter()
        .enumerate()
        .map(|(i, c)| intrinsics_from_raw(c).map_err(|e| e.within(&format!("intrinsics[{i}]"))))
        .collect::<FieldResult<Vec<_>>>()?;
    unique_names("intrinsics", intrinsics.iter().map(|c| c.camera.as_str()))?;
    if let Some((i, c)) = intrinsics
        .iter()
        .enumerate()
        .find(|(_, c)| !names.contains(c.camera.as_str()))
    {
        return Err(FieldError::new(
            format!("intrinsics[{i}].camera"),
            format!("{:?} is not one of the cameras", c.camera),
        ));
    }
    check_non_negative("rms_px", raw.rms_px)?;
    check_rfc3339_utc("created", &raw.created)?;
    Ok(ClusterFile {
        reference: raw.reference.clone(),
        cameras,
        intrinsics,
        rms_px: raw.rms_px,
        observations: raw.observations,
        markers: raw.markers.clone(),
        created: raw.created.clone(),
        digsight_version: raw.digsight_version.clone(),
    })
}

fn camera_from_raw(raw: &RawClusterCamera) -> FieldResult<ClusterCamera> {
    check_camera_name("name", &raw.name)?;
    Ok(ClusterCamera {
        name: raw.name.clone(),
        pose_in_reference: raw.pose_in_reference.to_isometry("pose_in_reference")?,
        covariance: covariance_from_rows::<6>("covariance", &raw.covariance)?,
    })
}

fn intrinsics_from_raw(raw: &RawCameraIntrinsics) -> FieldResult<CameraIntrinsics> {
    Ok(CameraIntrinsics {
        camera: raw.camera.clone(),
        model: raw.intrinsics.to_model(raw.width, raw.height)?,
        covariance: covariance_from_rows::<9>("covariance", &raw.covariance)?,
    })
}

fn unique_names<'a>(
    field: &str,
    names: impl Iterator<Item = &'a str>,
) -> FieldResult<BTreeSet<&'a str>> {
    let mut seen = BTreeSet::new();
    for name in names {
        if !seen.insert(name) {
            return Err(FieldError::new(
                field,
                format!("camera {name:?} appears twice"),
            ));
        }
    }
    Ok(seen)
}
