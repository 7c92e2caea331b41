//! Buried utilities and clearance (issue 5).
//!
//! - [`utility`]: what a utility is (kind, axis, diameter, required clearance, source) and the
//!   default clearance of each kind (to be set per site).
//! - [`pipe_network`]: LandXML `PipeNetworks` (structures, pipes, inverts) → utilities.
//! - [`geojson`]: GeoJSON line features with 3-D coordinates in the project frame → utilities.
//! - [`clearance`]: the bucket (teeth, envelope, covariances) and the k-σ clearance to a pipe.
//! - [`alarm`]: clear / caution / stop, with hysteresis.
//!
//! [`UtilityMap`] holds the utilities of a site, loaded from any number of files.

pub mod alarm;
pub mod clearance;
pub mod geojson;
pub mod pipe_network;
pub mod utility;

use std::path::Path;

use serde::Serialize;

pub use alarm::{AlarmLevel, AlarmState, AlarmThresholds, UtilityAlarms};
pub use clearance::{BucketGeometry, BucketPart, BucketPoint, BucketRef, UtilityClearance};
pub use geojson::{GeoJsonError, parse_geojson};
pub use pipe_network::{
    PipeNetworkFile, StructureInfo, decode_text, parse_pipe_network_file, parse_pipe_networks,
};
pub use utility::{Source, Utility, UtilityKind};

use crate::landxml::LandXmlError;

/// Why utilities could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum UtilityError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    LandXml(#[from] LandXmlError),
    #[error(transparent)]
    GeoJson(#[from] GeoJsonError),
    #[error(
        "{file}: neither LandXML nor GeoJSON (expected '<' or '{{' first, or a .xml/.geojson/.json name)"
    )]
    UnknownFormat { file: String },
    #[error(
        "{file}: no utilities (no PipeNetwork pipe, no line feature): refusing what is likely \
         the wrong file, since an empty map raises no alarm"
    )]
    Empty { file: String },
    #[error("{origin}: utility {name:?}: {message}")]
    Invalid {
        name: String,
        origin: Source,
        message: String,
    },
}

/// A utility's geometry for drawing: its axis, diameter and kind.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct UtilityPolyline {
    pub name: String,
    pub kind: UtilityKind,
    pub diameter_m: f64,
    pub required_clearance_m: f64,
    /// The axis, project frame `[x, y, z]`, metres.
    pub points: Vec<[f64; 3]>,
}

/// The buried utilities of a site.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct UtilityMap {
    utilities: Vec<Utility>,
}

/// The format of a utility file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    LandXml,
    GeoJson,
}

/// By content first (the first character that is not whitespace or a byte-order mark), else by
/// the file's extension.
fn format_of(file: &str, text: &str) -> Option<Format> {
    match text
        .trim_start_matches(['\u{feff}', ' ', '\t', '\r', '\n'])
        .chars()
        .next()
    {
        Some('<') => return Some(Format::LandXml),
        Some('{') => return Some(Format::GeoJson),
        _ => {}
    }
    let lower = file.to_ascii_lowercase();
    if lower.ends_with(".xml") {
        Some(Format::LandXml)
    } else if lower.ends_with(".geojson") || lower.ends_with(".json") {
        Some(Format::GeoJson)
    } else {
        None
    }
}

/// Refuses a utility clearance could not be computed for, or would compute wrongly.
fn validate(u: &Utility) -> Result<(), UtilityError> {
    let invalid = |message: &str| UtilityError::Invalid {
        name: u.name.clone(),
        origin: u.source.clone(),
        message: message.into(),
    };
    if u.centreline.len() < 2 {
        return Err(invalid("the axis needs at least 2 points"));
    }
    if u.centreline
        .iter()
        .any(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        return Err(invalid("the axis has a coordinate that is not finite"));
    }
    if !(u.diameter_m.is_finite() && u.diameter_m > 0.0) {
        return Err(invalid("the diameter is not positive"));
    }
    if !(u.required_clearance_m.is_finite() && u.required_clearance_m >= 0.0) {
        return Err(invalid(
            "the required clearance is not a non-negative number",
        ));
    }
    Ok(())
}

impl UtilityMap {
    /// Reads a LandXML pipe network or a GeoJSON file (told apart by content, else extension).
    pub fn load(path: impl AsRef<Path>) -> Result<UtilityMap, UtilityError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| UtilityError::Io {
            file: file.clone(),
            source,
        })?;
        UtilityMap::parse(&file, &bytes)
    }

    /// Parses a file's bytes; `file` names it in errors and sources. LandXML may be UTF-8 or
    /// ISO-8859-1 (Inframodel's declared encoding). A file without a single utility is refused.
    pub fn parse(file: &str, bytes: &[u8]) -> Result<UtilityMap, UtilityError> {
        let decoded = decode_text(bytes);
        // serde_json does not skip a byte-order mark.
        let text = decoded.trim_start_matches('\u{feff}');
        let utilities = match format_of(file, text) {
            Some(Format::LandXml) => parse_pipe_networks(file, text)?,
            Some(Format::GeoJson) => parse_geojson(file, text)?,
            None => {
                return Err(UtilityError::UnknownFormat {
                    file: file.to_string(),
                });
            }
        };
        if utilities.is_empty() {
            return Err(UtilityError::Empty {
                file: file.to_string(),
            });
        }
        UtilityMap::from_utilities(utilities)
    }

    /// A map of these utilities, each checked (≥ 2 finite axis points, positive diameter).
    pub fn from_utilities(utilities: Vec<Utility>) -> Result<UtilityMap, UtilityError> {
        utilities.iter().try_for_each(validate)?;
        Ok(UtilityMap { utilities })
    }

    /// Appends another map's utilities (their indices follow this map's).
    pub fn merge(&mut self, other: UtilityMap) {
        self.utilities.extend(other.utilities);
    }

    pub fn utilities(&self) -> &[Utility] {
        &self.utilities
    }

    pub fn len(&self) -> usize {
        self.utilities.len()
    }

    pub fn is_empty(&self) -> bool {
        self.utilities.is_empty()
    }

    /// Every utility's clearance from the bucket with a k-σ buffer (k = 3 by DESIGN.md), least
    /// clearance first; levels from the default thresholds.
    pub fn clearances(&self, bucket: &BucketGeometry, k: f64) -> Vec<UtilityClearance> {
        self.clearances_with(bucket, k, &AlarmThresholds::default())
    }

    /// As [`UtilityMap::clearances`], with these thresholds for the levels.
    pub fn clearances_with(
        &self,
        bucket: &BucketGeometry,
        k: f64,
        thresholds: &AlarmThresholds,
    ) -> Vec<UtilityClearance> {
        let mut out: Vec<UtilityClearance> = self
            .utilities
            .iter()
            .enumerate()
            .filter_map(|(i, u)| clearance::utility_clearance(i, u, bucket, k, thresholds))
            .collect();
        out.sort_by(|a, b| {
            a.clearance_m
                .total_cmp(&b.clearance_m)
                .then(a.index.cmp(&b.index))
        });
        out
    }

    /// The `n` utilities of least clearance.
    pub fn nearest(&self, bucket: &BucketGeometry, k: f64, n: usize) -> Vec<UtilityClearance> {
        let mut all = self.clearances(bucket, k);
        all.truncate(n);
        all
    }

    /// Every utility's axis, diameter and kind, for drawing.
    pub fn polylines(&self) -> Vec<UtilityPolyline> {
        self.utilities
            .iter()
            .map(|u| UtilityPolyline {
                name: u.name.clone(),
                kind: u.kind,
                diameter_m: u.diameter_m,
                required_clearance_m: u.required_clearance_m,
                points: u.centreline.iter().map(|p| [p.x, p.y, p.z]).collect(),
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_format_is_told_by_content_then_extension() {
        assert_eq!(
            format_of("a.txt", "\u{feff}  <?xml?>"),
            Some(Format::LandXml)
        );
        assert_eq!(format_of("a.xml", "\n{\"type\": 1}"), Some(Format::GeoJson));
        assert_eq!(format_of("a.GeoJSON", ""), Some(Format::GeoJson));
        assert_eq!(format_of("a.txt", "hello"), None);
    }
}
