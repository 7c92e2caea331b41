//! `kind = "stick"`: where a stick-mounted marker sits relative to the bucket pin, where the
//! bucket's teeth are, and optionally the bucket potentiometer's calibration
//! (`digsight calibrate stick`, to come).

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Matrix6, Point3};
use serde::{Deserialize, Serialize};

use super::common::{
    FORMAT_VERSION, FieldError, FieldResult, RawPose, check_finite, check_non_negative,
    check_rfc3339_utc, covariance_from_rows, fixed_vector, parse_json, read_json, refuse, rows_of,
    write_json,
};

pub const KIND: &str = "stick";

/// One tooth reference point.
#[derive(Debug, Clone, PartialEq)]
pub struct Tooth {
    /// In the bucket frame, metres.
    pub position: Point3<f64>,
    pub covariance: Matrix3<f64>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Teeth {
    pub left: Tooth,
    pub centre: Tooth,
    pub right: Tooth,
}

/// Bucket angle from the potentiometer's reading.
#[derive(Debug, Clone, PartialEq)]
pub struct Potentiometer {
    /// Polynomial in the reading, constant term first, giving the angle in radians.
    pub coefficients: Vec<f64>,
    /// The readings the fit covered, `[lo, hi]`; outside it the polynomial is extrapolating.
    pub reading_range: [f64; 2],
    pub residual_rms_rad: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct StickFile {
    pub marker: String,
    /// `T_pin_marker`: the marker's pose in the bucket-pin frame.
    pub marker_in_pin: Isometry3<f64>,
    /// 6×6, (rotation, translation), left perturbation in the pin frame: `T_true = exp(δ)·T`.
    pub covariance: Matrix6<f64>,
    pub teeth: Teeth,
    pub potentiometer: Option<Potentiometer>,
    pub rms_mm: f64,
    /// Bucket positions used.
    pub positions: usize,
    /// Why each left-out shot was left out.
    pub rejected_shots: Vec<String>,
    pub created: String,
    pub digsight_version: String,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTooth {
    position: Vec<f64>,
    covariance: Vec<Vec<f64>>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTeeth {
    left: RawTooth,
    centre: RawTooth,
    right: RawTooth,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPotentiometer {
    coefficients: Vec<f64>,
    reading_range: Vec<f64>,
    residual_rms_rad: f64,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStickFile {
    kind: String,
    format_version: u32,
    marker: String,
    marker_in_pin: RawPose,
    covariance: Vec<Vec<f64>>,
    teeth: RawTeeth,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    potentiometer: Option<RawPotentiometer>,
    rms_mm: f64,
    positions: usize,
    rejected_shots: Vec<String>,
    created: String,
    digsight_version: String,
}

impl StickFile {
    pub fn load(path: &Path) -> anyhow::Result<StickFile> {
        let raw: RawStickFile = read_json(path, KIND)?;
        from_raw(&raw).map_err(|e| e.in_file(path))
    }

    /// [`StickFile::load`] of a file's text; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> anyhow::Result<StickFile> {
        let raw: RawStickFile = parse_json(path, text, KIND)?;
        from_raw(&raw).map_err(|e| e.in_file(path))
    }

    /// Writes the file atomically (temporary file, then rename) after the checks `load` makes,
    /// so that what is saved can always be loaded.
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        let raw = self.to_raw();
        from_raw(&raw).map_err(|e| refuse(path, e))?;
        write_json(path, &raw)
    }

    fn to_raw(&self) -> RawStickFile {
        let tooth = |t: &Tooth| RawTooth {
            position: t.position.coords.iter().copied().collect(),
            covariance: rows_of(&t.covariance),
        };
        RawStickFile {
            kind: KIND.into(),
            format_version: FORMAT_VERSION,
            marker: self.marker.clone(),
            marker_in_pin: RawPose::from_isometry(&self.marker_in_pin),
            covariance: rows_of(&self.covariance),
            teeth: RawTeeth {
                left: tooth(&self.teeth.left),
                centre: tooth(&self.teeth.centre),
                right: tooth(&self.teeth.right),
            },
            potentiometer: self.potentiometer.as_ref().map(|p| RawPotentiometer {
                coefficients: p.coefficients.clone(),
                reading_range: p.reading_range.to_vec(),
                residual_rms_rad: p.residual_rms_rad,
            }),
            rms_mm: self.rms_mm,
            positions: self.positions,
            rejected_shots: self.rejected_shots.clone(),
            created: self.created.clone(),
            digsight_version: self.digsight_version.clone(),
        }
    }
}

fn from_raw(raw: &RawStickFile) -> FieldResult<StickFile> {
    if raw.marker.trim().is_empty() {
        return Err(FieldError::new("marker", "expected a marker name"));
    }
    let tooth = |name: &str, t: &RawTooth| -> FieldResult<Tooth> {
        let field = format!("teeth.{name}");
        let p = fixed_vector::<3>(
            &format!("{field}.position"),
            &t.position,
            "x, y, z in metres",
        )?;
        Ok(Tooth {
            position: Point3::from(p),
            covariance: covariance_from_rows::<3>(&format!("{field}.covariance"), &t.covariance)?,
        })
    };
    let teeth = Teeth {
        left: tooth("left", &raw.teeth.left)?,
        centre: tooth("centre", &raw.teeth.centre)?,
        right: tooth("right", &raw.teeth.right)?,
    };
    let potentiometer = raw
        .potentiometer
        .as_ref()
        .map(potentiometer_from_raw)
        .transpose()
        .map_err(|e| e.within("potentiometer"))?;
    check_non_negative("rms_mm", raw.rms_mm)?;
    check_rfc3339_utc("created", &raw.created)?;
    Ok(StickFile {
        marker: raw.marker.clone(),
        marker_in_pin: raw.marker_in_pin.to_isometry("marker_in_pin")?,
        covariance: covariance_from_rows::<6>("covariance", &raw.covariance)?,
        teeth,
        potentiometer,
        rms_mm: raw.rms_mm,
        positions: raw.positions,
        rejected_shots: raw.rejected_shots.clone(),
        created: raw.created.clone(),
        digsight_version: raw.digsight_version.clone(),
    })
}

fn potentiometer_from_raw(raw: &RawPotentiometer) -> FieldResult<Potentiometer> {
    if raw.coefficients.is_empty() {
        return Err(FieldError::new(
            "coefficients",
            "is empty, expected at least the constant term",
        ));
    }
    for (i, c) in raw.coefficients.iter().enumerate() {
        check_finite(&format!("coefficients[{i}]"), *c)?;
    }
    let range = fixed_vector::<2>("reading_range", &raw.reading_range, "lo, hi")?;
    if range[0] >= range[1] {
        return Err(FieldError::new(
            "reading_range",
            format!("[{}, {}]: expected lo < hi", range[0], range[1]),
        ));
    }
    Ok(Potentiometer {
        coefficients: raw.coefficients.clone(),
        reading_range: range,
        residual_rms_rad: check_non_negative("residual_rms_rad", raw.residual_rms_rad)?,
    })
}
