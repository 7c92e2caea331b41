//! The native JSON trench: a straight-sided trench along a polyline, its bottom following a
//! profile. What a foreman types in when there is no LandXML.
//!
//! ```json
//! {
//!   "kind": "trench", "format_version": 1, "name": "Storm drain A",
//!   "alignment": [[0.5, 3.0], [0.5, 20.0]],
//!   "start_station": 0.0,
//!   "profile": [{ "station": 0.0, "elevation": -1.0 },
//!               { "station": 17.0, "elevation": -1.17, "curve_length": 0.0 }],
//!   "bottom_width": 0.8,
//!   "side_slopes": { "left": 0.5, "right": 0.5 },
//!   "depth": 1.5,
//!   "tolerance": { "above": 0.03, "below": 0.03 }
//! }
//! ```
//!
//! | field | meaning |
//! |---|---|
//! | `kind` | `"trench"` |
//! | `format_version` | `1` |
//! | `name` | shown in the views |
//! | `alignment` | centreline polyline `[x, y]` in the project frame (m, X east, Y north), ≥ 2 points |
//! | `start_station` | station of the first point (m), default 0 |
//! | `profile` | PVIs of the trench **bottom**: `station`, `elevation` (m), optional `curve_length` (m, symmetric parabola centred on the PVI) |
//! | `bottom_width` | m, > 0, centred on the alignment |
//! | `side_slopes.left/right` | run per unit rise (1.0 = 45°, 0 = vertical wall); left = + offset side |
//! | `depth` | optional, m above the bottom the sides reach: sets the plan extents |
//! | `tolerance.above/below` | m, the on-grade band: −below ≤ Δ ≤ above |
//!
//! Unknown fields are refused (a misspelt `bottom_widht` must not silently become a default).

use nalgebra::Point2;
use serde::Deserialize;

use super::Tolerance;
use super::alignment::Alignment;
use super::profile::{Profile, Pvi};

/// Side slopes, horizontal run per unit rise.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct SideSlopes {
    pub left: f64,
    pub right: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrenchFile {
    kind: String,
    format_version: u32,
    name: String,
    alignment: Vec<[f64; 2]>,
    #[serde(default)]
    start_station: f64,
    profile: Vec<PviFile>,
    bottom_width: f64,
    side_slopes: SideSlopes,
    #[serde(default)]
    depth: Option<f64>,
    tolerance: Tolerance,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PviFile {
    station: f64,
    elevation: f64,
    #[serde(default)]
    curve_length: f64,
}

/// What is wrong with a trench file, before the file name is attached.
#[derive(Debug, Clone, PartialEq)]
pub enum TrenchError {
    /// serde_json's message with its line and column.
    Json {
        line: usize,
        column: usize,
        message: String,
    },
    Field {
        field: String,
        message: String,
    },
}

/// A loaded trench.
#[derive(Debug, Clone, PartialEq)]
pub struct Trench {
    pub name: String,
    pub alignment: Alignment,
    /// Elevation of the trench bottom.
    pub profile: Profile,
    pub bottom_width: f64,
    pub side_slopes: SideSlopes,
    pub depth: Option<f64>,
    pub tolerance: Tolerance,
}

fn field(field: &str, message: impl Into<String>) -> TrenchError {
    TrenchError::Field {
        field: field.into(),
        message: message.into(),
    }
}

fn finite_at_least(name: &str, v: f64, min: f64, strict: bool) -> Result<(), TrenchError> {
    let ok = v.is_finite() && if strict { v > min } else { v >= min };
    if ok {
        Ok(())
    } else {
        let rel = if strict { ">" } else { "≥" };
        Err(field(
            name,
            format!("{v} must be a finite number {rel} {min}"),
        ))
    }
}

impl Trench {
    /// Parses and validates a trench JSON text.
    pub fn from_json(text: &str) -> Result<Trench, TrenchError> {
        let f: TrenchFile = serde_json::from_str(text).map_err(|e| TrenchError::Json {
            line: e.line(),
            column: e.column(),
            // serde_json appends " at line L column C"; the caller prints them up front.
            message: e
                .to_string()
                .split(" at line ")
                .next()
                .unwrap_or_default()
                .to_string(),
        })?;
        if f.kind != "trench" {
            return Err(field("kind", format!("{:?}: expected \"trench\"", f.kind)));
        }
        if f.format_version != 1 {
            let msg = format!("{}: this digsight reads version 1", f.format_version);
            return Err(field("format_version", msg));
        }
        let alignment = Self::alignment(&f)?;
        let profile = Self::profile(&f, &alignment)?;
        finite_at_least("bottom_width", f.bottom_width, 0.0, true)?;
        finite_at_least("side_slopes.left", f.side_slopes.left, 0.0, false)?;
        finite_at_least("side_slopes.right", f.side_slopes.right, 0.0, false)?;
        if let Some(d) = f.depth {
            finite_at_least("depth", d, 0.0, true)?;
        }
        finite_at_least("tolerance.above", f.tolerance.above, 0.0, false)?;
        finite_at_least("tolerance.below", f.tolerance.below, 0.0, false)?;
        Ok(Trench {
            name: f.name,
            alignment,
            profile,
            bottom_width: f.bottom_width,
            side_slopes: f.side_slopes,
            depth: f.depth,
            tolerance: f.tolerance,
        })
    }

    fn alignment(f: &TrenchFile) -> Result<Alignment, TrenchError> {
        if f.alignment.len() < 2 {
            let msg = format!(
                "{} point(s): a centreline needs at least 2",
                f.alignment.len()
            );
            return Err(field("alignment", msg));
        }
        let points: Vec<Point2<f64>> = f
            .alignment
            .iter()
            .map(|&[x, y]| Point2::new(x, y))
            .collect();
        for (i, p) in points.iter().enumerate() {
            if !(p.x.is_finite() && p.y.is_finite()) {
                return Err(field(&format!("alignment[{i}]"), "not a finite point"));
            }
            if i > 0 && (p - points[i - 1]).norm() < 1e-6 {
                return Err(field(
                    &format!("alignment[{i}]"),
                    "repeats the previous point",
                ));
            }
        }
        finite_at_least("start_station", f.start_station, f64::MIN, false)?;
        Alignment::polyline(&f.name, f.start_station, &points)
            .ok_or_else(|| field("alignment", "empty"))
    }

    fn profile(f: &TrenchFile, alignment: &Alignment) -> Result<Profile, TrenchError> {
        let pvis = f
            .profile
            .iter()
            .map(|p| Pvi {
                station: p.station,
                elevation: p.elevation,
                curve_length: p.curve_length,
            })
            .collect();
        let profile = Profile::new(pvis).map_err(|e| field("profile", e.to_string()))?;
        // A millimetre of slack for stations typed from a rounded length.
        let covers = profile.sta_start() <= alignment.sta_start + 1e-3
            && profile.sta_end() >= alignment.sta_end() - 1e-3;
        if !covers {
            let msg = format!(
                "stations {:.3}…{:.3} do not cover the alignment's {:.3}…{:.3}",
                profile.sta_start(),
                profile.sta_end(),
                alignment.sta_start,
                alignment.sta_end()
            );
            return Err(field("profile", msg));
        }
        Ok(profile)
    }

    /// Plan half-width on one side: half the bottom plus the side's run to `depth` (the bottom
    /// alone without a depth).
    pub fn half_width(&self, left: bool) -> f64 {
        let slope = if left {
            self.side_slopes.left
        } else {
            self.side_slopes.right
        };
        0.5 * self.bottom_width + slope * self.depth.unwrap_or(0.0)
    }

    /// Design elevation and cross slope dz/d(offset) at (station, offset): the bottom across
    /// its width, then the side slopes rising outwards. None off the profile, or beyond the
    /// bottom on a vertical (slope 0) side.
    pub fn at(&self, station: f64, offset: f64) -> Option<(f64, f64)> {
        let z = self.profile.elevation(station)?;
        let half = 0.5 * self.bottom_width;
        let beyond = offset.abs() - half;
        if beyond <= 0.0 {
            return Some((z, 0.0));
        }
        let run = if offset > 0.0 {
            self.side_slopes.left
        } else {
            self.side_slopes.right
        };
        if run <= 0.0 {
            return None;
        }
        // Rising away from the centreline: + slope on the left (offset > 0), − on the right.
        Some((z + beyond / run, offset.signum() / run))
    }

    /// Within the plan extents: station in range and the offset within the side's half-width.
    pub fn inside(&self, station: f64, offset: f64) -> bool {
        let in_range = (self.alignment.sta_start..=self.alignment.sta_end()).contains(&station);
        in_range && offset.abs() <= self.half_width(offset > 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OK: &str = r#"{"kind": "trench", "format_version": 1, "name": "t",
        "alignment": [[0, 0], [0, 10]], "profile": [{"station": 0, "elevation": -1},
        {"station": 10, "elevation": -1.1}], "bottom_width": 1.0,
        "side_slopes": {"left": 0.5, "right": 1.0}, "depth": 2.0,
        "tolerance": {"above": 0.03, "below": 0.05}}"#;

    #[test]
    fn sides_and_extents() {
        let t = Trench::from_json(OK).unwrap();
        assert_eq!(t.at(5.0, 0.3), Some((-1.05, 0.0)));
        // Left (offset +): 0.5 m beyond the bottom at run 0.5 → +1 m.
        let (z, s) = t.at(5.0, 1.0).unwrap();
        assert!((z - -0.05).abs() < 1e-12 && (s - 2.0).abs() < 1e-12);
        let (z, s) = t.at(5.0, -1.0).unwrap();
        assert!((z - -0.55).abs() < 1e-12 && (s + 1.0).abs() < 1e-12);
        assert!(t.inside(5.0, 1.5) && !t.inside(5.0, 1.6) && t.inside(5.0, -2.5));
    }

    #[test]
    fn unknown_field_is_refused_with_its_place() {
        let bad = OK.replace("\"depth\"", "\"deep\"");
        let Err(TrenchError::Json { line, message, .. }) = Trench::from_json(&bad) else {
            panic!()
        };
        assert_eq!(line, 4);
        assert!(message.contains("deep"), "{message}");
    }
}
