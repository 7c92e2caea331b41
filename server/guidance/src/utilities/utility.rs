//! What a buried utility is to digsight: a kind, a pipe axis in the project frame, a diameter,
//! the clearance the site requires from it and where it was read from.

use std::fmt;

use nalgebra::Point3;
use serde::Serialize;

/// The kinds of utility digsight tells apart. Each has a default required clearance; these are
/// **defaults to be set per site** (the utility owner's permit or the site's safety plan rules).
///
/// | kind | default required clearance |
/// |---|---|
/// | Gas | 0.5 m |
/// | Electric | 0.5 m |
/// | Water | 0.3 m |
/// | Sewer (sanitary, combined) | 0.3 m |
/// | Storm (storm water, drains) | 0.3 m |
/// | Telecom (cable, fibre, duct) | 0.3 m |
/// | Unknown | 0.5 m (as the most dangerous kind: an unnamed line may be gas or power) |
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum UtilityKind {
    Gas,
    Water,
    Sewer,
    Storm,
    Electric,
    Telecom,
    Unknown,
}

impl UtilityKind {
    pub const ALL: [UtilityKind; 7] = [
        UtilityKind::Gas,
        UtilityKind::Water,
        UtilityKind::Sewer,
        UtilityKind::Storm,
        UtilityKind::Electric,
        UtilityKind::Telecom,
        UtilityKind::Unknown,
    ];

    /// The default required clearance (m) of the table above.
    pub fn default_required_clearance_m(self) -> f64 {
        match self {
            UtilityKind::Gas | UtilityKind::Electric | UtilityKind::Unknown => 0.5,
            UtilityKind::Water | UtilityKind::Sewer | UtilityKind::Storm | UtilityKind::Telecom => {
                0.3
            }
        }
    }

    /// The kind a GeoJSON `type` property (or a LandXML `pipeNetType`) names, case-insensitive.
    /// None for a word digsight does not know: a typo must not silently become "unknown".
    pub fn parse(word: &str) -> Option<UtilityKind> {
        match word.trim().to_ascii_lowercase().as_str() {
            "gas" => Some(UtilityKind::Gas),
            "water" | "potable" | "drinking water" => Some(UtilityKind::Water),
            "sewer" | "sanitary" | "wastewater" | "combined" | "foul" => Some(UtilityKind::Sewer),
            "storm" | "stormwater" | "storm water" | "drain" | "drainage" => {
                Some(UtilityKind::Storm)
            }
            "electric" | "electricity" | "power" => Some(UtilityKind::Electric),
            "telecom" | "communication" | "communications" | "fibre" | "fiber" | "cable" => {
                Some(UtilityKind::Telecom)
            }
            "unknown" | "other" => Some(UtilityKind::Unknown),
            _ => None,
        }
    }

    /// The words [`UtilityKind::parse`] accepts first for each kind, for error messages.
    pub fn names() -> &'static str {
        "gas, water, sewer (sanitary), storm, electric (power), telecom, unknown"
    }

    pub fn name(self) -> &'static str {
        match self {
            UtilityKind::Gas => "gas",
            UtilityKind::Water => "water",
            UtilityKind::Sewer => "sewer",
            UtilityKind::Storm => "storm",
            UtilityKind::Electric => "electric",
            UtilityKind::Telecom => "telecom",
            UtilityKind::Unknown => "unknown",
        }
    }
}

impl fmt::Display for UtilityKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Where a utility was read from: the file and the element or feature in it, so an operator
/// (or a bug report) can find the line in the design.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Source {
    pub file: String,
    /// E.g. "PipeNetwork \"Hulevesiviemäri\" / Pipe \"8\" (line 139)" or "feature 2".
    pub element: String,
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.file, self.element)
    }
}

/// A buried utility: a circular section of `diameter_m` swept along `centreline`.
#[derive(Debug, Clone, PartialEq)]
pub struct Utility {
    pub name: String,
    pub kind: UtilityKind,
    /// The pipe's axis (the centre of its section), project frame, metres; at least 2 points.
    pub centreline: Vec<Point3<f64>>,
    /// Outside diameter (m) as the design gives it (LandXML's `diameter` is not said to be inner
    /// or outer; the wall, a few cm, is the site's to add to the required clearance if it cares).
    pub diameter_m: f64,
    /// The clearance (m) the alarm asks to keep, after the uncertainty buffer.
    pub required_clearance_m: f64,
    pub source: Source,
}

impl Utility {
    /// A utility of this kind with the kind's default required clearance.
    pub fn new(
        name: impl Into<String>,
        kind: UtilityKind,
        centreline: Vec<Point3<f64>>,
        diameter_m: f64,
        source: Source,
    ) -> Utility {
        Utility {
            name: name.into(),
            kind,
            centreline,
            diameter_m,
            required_clearance_m: kind.default_required_clearance_m(),
            source,
        }
    }

    pub fn radius_m(&self) -> f64 {
        self.diameter_m / 2.0
    }

    /// Plan length plus rise: the 3-D length of the axis (m).
    pub fn length_m(&self) -> f64 {
        self.centreline
            .windows(2)
            .map(|w| (w[1] - w[0]).norm())
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_parse_and_carry_their_defaults() {
        assert_eq!(UtilityKind::parse("Storm"), Some(UtilityKind::Storm));
        assert_eq!(UtilityKind::parse("sanitary"), Some(UtilityKind::Sewer));
        assert_eq!(UtilityKind::parse(" power "), Some(UtilityKind::Electric));
        assert_eq!(UtilityKind::parse("gaz"), None, "typos are not 'unknown'");
        for kind in UtilityKind::ALL {
            assert_eq!(UtilityKind::parse(kind.name()), Some(kind));
        }
        assert_eq!(UtilityKind::Gas.default_required_clearance_m(), 0.5);
        assert_eq!(UtilityKind::Telecom.default_required_clearance_m(), 0.3);
        assert_eq!(UtilityKind::Unknown.default_required_clearance_m(), 0.5);
    }
}
