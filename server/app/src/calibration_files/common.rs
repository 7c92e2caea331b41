//! What the three JSON calibration files share: the header, matrices as arrays of rows, poses,
//! the checks on them, timestamps, and reading and writing with errors that name the file and
//! the field.

use std::fmt;
use std::io::Write;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::Context;
use digsight_vision::CameraModel;
use nalgebra::{DMatrix, Isometry3, Quaternion, SMatrix, Translation3, UnitQuaternion, Vector3};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::frames::AtomicFile;

/// The only version there is; a reader refuses any other rather than guess at its meaning.
pub const FORMAT_VERSION: u32 = 1;

/// Relative tolerance of the symmetry and positive-semi-definiteness checks on covariances and of
/// the unit-norm check on quaternions: loose enough for values that went through a decimal
/// round trip or a solver's round-off, tight enough to catch a transposed or hand-edited entry.
pub const TOLERANCE: f64 = 1e-9;

/// A problem with one field of a file, before the file's name is known to it.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub field: String,
    pub message: String,
}

pub type FieldResult<T> = Result<T, FieldError>;

impl FieldError {
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        FieldError {
            field: field.into(),
            message: message.into(),
        }
    }

    /// The same error one level down, e.g. `covariance` within `cameras[1]`.
    pub fn within(self, parent: &str) -> Self {
        FieldError {
            field: format!("{parent}.{}", self.field),
            message: self.message,
        }
    }

    pub fn in_file(self, path: &Path) -> anyhow::Error {
        anyhow::anyhow!("{}: {self}", path.display())
    }
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

/// Reads a JSON calibration file of the given kind: the header is checked first so that a file
/// of another kind or version is named as such instead of as a pile of unknown fields.
pub fn read_json<T: DeserializeOwned>(path: &Path, kind: &str) -> anyhow::Result<T> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the {kind} file {}", path.display()))?;
    parse_json(path, &text, kind)
}

/// [`read_json`] of a file's text; `path` names it in errors.
pub fn parse_json<T: DeserializeOwned>(path: &Path, text: &str, kind: &str) -> anyhow::Result<T> {
    let file = path.display();
    let value: serde_json::Value =
        serde_json::from_str(text).with_context(|| format!("{file}: not valid JSON"))?;
    check_header(&value, kind).map_err(|e| e.in_file(path))?;
    // Parsed again from the text, not from `value`, so that serde's errors keep line numbers.
    serde_json::from_str(text).with_context(|| format!("{file}: not a valid {kind} file"))
}

/// `kind` and `format_version` of a parsed file.
pub fn check_header(value: &serde_json::Value, kind: &str) -> FieldResult<()> {
    let found = value.get("kind").and_then(|k| k.as_str());
    match found {
        Some(k) if k == kind => {}
        Some(k) => {
            return Err(FieldError::new(
                "kind",
                format!("the file is a {k:?} file, expected {kind:?}"),
            ));
        }
        None => {
            return Err(FieldError::new(
                "kind",
                format!("missing (or not a string), expected \"kind\": {kind:?}"),
            ));
        }
    }
    match value.get("format_version").and_then(|v| v.as_u64()) {
        Some(v) if v == FORMAT_VERSION as u64 => Ok(()),
        Some(v) => Err(FieldError::new(
            "format_version",
            format!("{v} is not a version this digsight reads (expected {FORMAT_VERSION})"),
        )),
        None => Err(FieldError::new(
            "format_version",
            format!("missing (or not a whole number), expected {FORMAT_VERSION}"),
        )),
    }
}

/// Writes `raw` as pretty JSON through a temporary file, so that a failed write leaves no half
/// file where a finished one is expected.
pub fn write_json<T: Serialize>(path: &Path, raw: &T) -> anyhow::Result<()> {
    let mut out = AtomicFile::create(path)?;
    serde_json::to_writer_pretty(&mut out.file, raw)
        .with_context(|| format!("cannot write {}", path.display()))?;
    writeln!(out.file).with_context(|| format!("cannot write {}", path.display()))?;
    out.commit()
}

/// A file about to be written failed the checks a reader would make.
pub fn refuse(path: &Path, e: FieldError) -> anyhow::Error {
    anyhow::anyhow!("refusing to write {}: {e}", path.display())
}

pub fn check_finite(field: &str, value: f64) -> FieldResult<f64> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(FieldError::new(
            field,
            format!("{value} is not a finite number"),
        ))
    }
}

pub fn check_non_negative(field: &str, value: f64) -> FieldResult<f64> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(FieldError::new(
            field,
            format!("{value}: expected a finite number >= 0"),
        ))
    }
}

/// A fixed-length vector of finite numbers.
pub fn fixed_vector<const N: usize>(
    field: &str,
    values: &[f64],
    what: &str,
) -> FieldResult<[f64; N]> {
    if values.len() != N {
        return Err(FieldError::new(
            field,
            format!("has {} numbers, expected {N} ({what})", values.len()),
        ));
    }
    let mut out = [0.0; N];
    for (i, v) in values.iter().enumerate() {
        out[i] = check_finite(&format!("{field}[{i}]"), *v)?;
    }
    Ok(out)
}

/// An N×N matrix from an array of N rows of N numbers.
pub fn matrix_from_rows<const N: usize>(
    field: &str,
    rows: &[Vec<f64>],
) -> FieldResult<SMatrix<f64, N, N>> {
    if rows.len() != N {
        return Err(FieldError::new(
            field,
            format!("has {} rows, expected {N}", rows.len()),
        ));
    }
    let mut m = SMatrix::<f64, N, N>::zeros();
    for (r, row) in rows.iter().enumerate() {
        if row.len() != N {
            return Err(FieldError::new(
                field,
                format!("row {} has {} entries, expected {N}", r + 1, row.len()),
            ));
        }
        for (c, v) in row.iter().enumerate() {
            if !v.is_finite() {
                return Err(FieldError::new(
                    field,
                    format!(
                        "row {}, column {}: {v} is not a finite number",
                        r + 1,
                        c + 1
                    ),
                ));
            }
            m[(r, c)] = *v;
        }
    }
    Ok(m)
}

pub fn rows_of<const N: usize>(m: &SMatrix<f64, N, N>) -> Vec<Vec<f64>> {
    (0..N)
        .map(|r| (0..N).map(|c| m[(r, c)]).collect())
        .collect()
}

/// A covariance from rows, checked to be symmetric and positive semi-definite.
pub fn covariance_from_rows<const N: usize>(
    field: &str,
    rows: &[Vec<f64>],
) -> FieldResult<SMatrix<f64, N, N>> {
    let m = matrix_from_rows::<N>(field, rows)?;
    check_covariance(field, &m)?;
    Ok(m)
}

/// Symmetric within [`TOLERANCE`] of the largest entry, no negative variance, and no eigenvalue
/// below −[`TOLERANCE`] times the largest: a covariance that is not one makes every later
/// uncertainty meaningless, so it is refused at the door.
pub fn check_covariance<const N: usize>(field: &str, m: &SMatrix<f64, N, N>) -> FieldResult<()> {
    let scale = m.amax();
    if scale == 0.0 {
        return Ok(());
    }
    for r in 0..N {
        if m[(r, r)] < 0.0 {
            return Err(FieldError::new(
                field,
                format!("row {}: the variance {} is negative", r + 1, m[(r, r)]),
            ));
        }
        for c in r + 1..N {
            if (m[(r, c)] - m[(c, r)]).abs() > TOLERANCE * scale {
                return Err(FieldError::new(
                    field,
                    format!(
                        "not symmetric: entry ({}, {}) is {} but ({}, {}) is {}",
                        r + 1,
                        c + 1,
                        m[(r, c)],
                        c + 1,
                        r + 1,
                        m[(c, r)]
                    ),
                ));
            }
        }
    }
    let sym = DMatrix::from_fn(N, N, |r, c| 0.5 * (m[(r, c)] + m[(c, r)]));
    let eigen = sym.symmetric_eigenvalues();
    let smallest = eigen.min();
    if smallest < -TOLERANCE * eigen.amax() {
        return Err(FieldError::new(
            field,
            format!("not positive semi-definite: an eigenvalue is {smallest}"),
        ));
    }
    Ok(())
}

/// `T_parent_child` as written: translation in metres, rotation as a unit quaternion
/// `[w, x, y, z]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPose {
    pub translation: Vec<f64>,
    pub quaternion: Vec<f64>,
}

impl RawPose {
    pub fn from_isometry(pose: &Isometry3<f64>) -> Self {
        let q = pose.rotation.quaternion();
        RawPose {
            translation: pose.translation.vector.iter().copied().collect(),
            quaternion: vec![q.w, q.i, q.j, q.k],
        }
    }

    pub fn to_isometry(&self, field: &str) -> FieldResult<Isometry3<f64>> {
        let t = fixed_vector::<3>(
            &format!("{field}.translation"),
            &self.translation,
            "x, y, z in metres",
        )?;
        let q = fixed_vector::<4>(
            &format!("{field}.quaternion"),
            &self.quaternion,
            "w, x, y, z of a unit quaternion",
        )?;
        let q = Quaternion::new(q[0], q[1], q[2], q[3]);
        let norm = q.norm();
        if (norm - 1.0).abs() > TOLERANCE {
            return Err(FieldError::new(
                format!("{field}.quaternion"),
                format!(
                    "has norm {norm}, expected a unit quaternion [w, x, y, z] (within {TOLERANCE})"
                ),
            ));
        }
        Ok(Isometry3::from_parts(
            Translation3::from(Vector3::from(t)),
            UnitQuaternion::from_quaternion(q),
        ))
    }
}

/// The nine intrinsic parameters by name, in `CameraModel::params` order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawParams {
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

impl RawParams {
    pub fn from_model(model: &CameraModel) -> Self {
        let [fx, fy, cx, cy, k1, k2, p1, p2, k3] = model.params();
        RawParams {
            fx,
            fy,
            cx,
            cy,
            k1,
            k2,
            p1,
            p2,
            k3,
        }
    }

    /// The camera model of a `width`×`height` image, checked (finite, positive focal lengths).
    pub fn to_model(self, width: u32, height: u32) -> FieldResult<CameraModel> {
        let p = [
            self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2, self.k3,
        ];
        let model = CameraModel::pinhole(width, height, 1.0, 1.0, 0.0, 0.0).with_params(&p);
        model
            .validate()
            .map_err(|e| FieldError::new("intrinsics", e.to_string()))?;
        Ok(model)
    }
}

/// Now, as RFC 3339 in UTC to the second (`2026-12-13T14:25:00Z`), from the standard library
/// alone: the only time the files need is this one stamp.
pub fn now_rfc3339() -> String {
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    rfc3339_from_unix(secs)
}

pub fn rfc3339_from_unix(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// Days since 1970-01-01 to (year, month, day) in the proleptic Gregorian calendar (Howard
/// Hinnant's `civil_from_days`).
pub fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

/// `YYYY-MM-DDTHH:MM:SS[.fraction]Z`: RFC 3339 in UTC, which is what every file writes.
pub fn check_rfc3339_utc(field: &str, s: &str) -> FieldResult<()> {
    let fail = || {
        FieldError::new(
            field,
            format!("{s:?} is not an RFC 3339 UTC time (expected e.g. \"2026-12-13T14:25:00Z\")"),
        )
    };
    let b = s.as_bytes();
    if b.len() < 20 || b[b.len() - 1] != b'Z' {
        return Err(fail());
    }
    let num = |from: usize, to: usize| -> Option<u32> {
        let part = s.get(from..to)?;
        if part.bytes().all(|c| c.is_ascii_digit()) {
            part.parse().ok()
        } else {
            None
        }
    };
    let fields = (
        num(0, 4),
        num(5, 7),
        num(8, 10),
        num(11, 13),
        num(14, 16),
        num(17, 19),
    );
    let (Some(_), Some(mo), Some(d), Some(h), Some(mi), Some(sec)) = fields else {
        return Err(fail());
    };
    let separators =
        b[4] == b'-' && b[7] == b'-' && b[10] == b'T' && b[13] == b':' && b[16] == b':';
    let fraction = &s[19..s.len() - 1];
    let fraction_ok = fraction.is_empty()
        || (fraction.len() > 1
            && fraction.starts_with('.')
            && fraction[1..].bytes().all(|c| c.is_ascii_digit()));
    let ranges = (1..=12).contains(&mo) && (1..=31).contains(&d) && h < 24 && mi < 60 && sec <= 60;
    if separators && fraction_ok && ranges {
        Ok(())
    } else {
        Err(fail())
    }
}

/// This build's version, stamped into every file it writes.
pub fn digsight_version() -> String {
    env!("CARGO_PKG_VERSION").to_string()
}
