//! Design surfaces and trench profiles (issue 5): what the teeth are compared with.
//!
//! - [`alignment`]: horizontal alignment (lines, circular arcs), station and offset.
//! - [`profile`]: vertical profile (PVIs, parabolic and circular vertical curves).
//! - [`cross_section`]: design cross-sections, interpolated between stations.
//! - [`surface`]: TIN surfaces, barycentric elevation with a grid index.
//! - [`trench`]: digsight's native JSON trench (format documented there).
//! - [`landxml_design`]: LandXML into the above.
//! - [`mod@inspect`]: a report of everything a design file holds, and what digsight does not use.
//!
//! [`Design`] is the facade the guidance calls each frame: [`Design::query`] gives the station,
//! offset (+ left of increasing station), design elevation, cross slope and the cut/fill band
//! for a teeth position in the project frame (X east, Y north, Z up, m). Cut/fill follows
//! DESIGN.md: Δ = z_teeth − z_design, CUT when Δ > 0.

pub mod alignment;
pub mod cross_section;
pub mod inspect;
pub mod landxml_design;
pub mod profile;
pub mod surface;
pub mod trench;

use std::path::Path;

use nalgebra::{Point2, Point3, Vector2};
use serde::{Deserialize, Serialize};

use crate::landxml::{self, LandXmlError, Units, child, descendants};
pub use alignment::{Alignment, Element, StationOffset};
pub use cross_section::{CrossSection, CrossSections};
pub use inspect::{Inspection, inspect, inspect_text};
pub use profile::{Profile, Pvi};
pub use surface::{Extents, TinSurface};
pub use trench::{SideSlopes, Trench};

/// The on-grade band, metres: on grade when −below ≤ Δ ≤ above.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerance {
    pub above: f64,
    pub below: f64,
}

/// The band for LandXML designs, which carry no tolerance: ±3 cm, a common trench spec.
pub const DEFAULT_TOLERANCE: Tolerance = Tolerance {
    above: 0.03,
    below: 0.03,
};

/// Where the teeth are relative to the design (DESIGN.md: Δ > 0 is CUT).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum GradeBand {
    /// Above the band: dig more.
    Cut,
    OnGrade,
    /// Below the band: over-dug.
    Fill,
}

/// Every failure to load a design names the file and, for LandXML, the line and element.
#[derive(Debug, thiserror::Error)]
pub enum DesignError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    LandXml(#[from] LandXmlError),
    /// Valid LandXML that digsight cannot use yet (Spiral, UnsymParaCurve, non-TIN surface).
    #[error("{0}")]
    Unsupported(LandXmlError),
    /// JSON that does not parse or has an unknown/missing field (serde_json's line, column).
    #[error("{file}:{line}:{column}: {message}")]
    Json {
        file: String,
        line: usize,
        column: usize,
        message: String,
    },
    /// A trench JSON field with a value that cannot be a trench.
    #[error("{file}: field `{field}`: {message}")]
    Trench {
        file: String,
        field: String,
        message: String,
    },
    #[error("{file}: {message}")]
    NoDesign { file: String, message: String },
}

/// The answer for one teeth position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DesignQuery {
    /// None for a surface-only design, or off the alignment's ends.
    pub station: Option<f64>,
    /// + left of the direction of increasing station (m).
    pub offset: Option<f64>,
    pub design_elevation: Option<f64>,
    /// dz/d(offset) as a ratio (0.5 = rising 1 in 2 to the left; negative rises to the right).
    pub design_cross_slope: Option<f64>,
    /// Longitudinal grade of the profile (ratio, + rising with station).
    pub design_grade: Option<f64>,
    /// Within the design's plan extents (trench: |offset| ≤ half bottom + side run to the
    /// depth and the station within range; corridor: station in range and a design
    /// elevation there — on a section, on the surface, or anywhere across with the profile
    /// alone; surface: on a triangle).
    pub inside: bool,
    /// Δ = z − z_design (m), CUT when > 0.
    pub cut_fill: Option<f64>,
    pub band: Option<GradeBand>,
}

/// An alignment with what gives it elevations (in order of precedence: cross-sections, a TIN
/// surface, the profile carried level across).
#[derive(Debug, Clone, PartialEq)]
pub struct Corridor {
    pub alignment: Alignment,
    pub profile: Option<Profile>,
    pub sections: Option<CrossSections>,
    pub surface: Option<TinSurface>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum DesignKind {
    Trench(Trench),
    Corridor(Corridor),
    Surface(TinSurface),
}

/// A point of the sampled centreline, for the views.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CentrelinePoint {
    pub station: f64,
    pub x: f64,
    pub y: f64,
    /// Profile (trench: bottom) elevation, if the design has one there.
    pub z: Option<f64>,
}

/// A named 3D polyline of the design (trench edges, section limits), for the views.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DesignEdge {
    pub name: String,
    pub points: Vec<[f64; 3]>,
}

/// Which parts of a LandXML file to use (None: the first alignment with a profile, the first
/// TIN surface).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoadOptions {
    pub alignment: Option<String>,
    pub surface: Option<String>,
}

/// A loaded design.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    pub name: String,
    pub kind: DesignKind,
    tolerance: Tolerance,
}

/// Views sample the centreline at most this far apart (m).
const SAMPLE_STEP_M: f64 = 1.0;

/// At most this many samples between two PVIs or along one alignment element: at 1 m steps,
/// 100 km. A station range beyond (a typo, a bad export: 1e26 m) would otherwise be sampled
/// for ever (found by fuzzing).
pub const MAX_SAMPLES_PER_SPAN: usize = 100_000;

impl Design {
    pub fn load(path: &Path) -> Result<Design, DesignError> {
        Design::load_with(path, &LoadOptions::default())
    }

    pub fn load_with(path: &Path, options: &LoadOptions) -> Result<Design, DesignError> {
        let file = path.display().to_string();
        let text = read_text(path)?;
        Design::from_text(&file, &text, options)
    }

    /// A design from a file's bytes as [`Design::load_with`] reads them: UTF-8, or else
    /// ISO-8859-1 (Inframodel's encoding); `file` names it in errors.
    pub fn from_bytes(
        file: &str,
        bytes: &[u8],
        options: &LoadOptions,
    ) -> Result<Design, DesignError> {
        Design::from_text(file, &decode_text(bytes), options)
    }

    /// A design from its text, by content: JSON (`{`) is a trench, otherwise LandXML.
    pub fn from_text(file: &str, text: &str, options: &LoadOptions) -> Result<Design, DesignError> {
        if text.trim_start().starts_with('{') {
            return Design::trench(file, text);
        }
        Design::landxml(file, text, options)
    }

    fn trench(file: &str, text: &str) -> Result<Design, DesignError> {
        let t = load_trench(file, text)?;
        Ok(Design {
            name: t.name.clone(),
            tolerance: t.tolerance,
            kind: DesignKind::Trench(t),
        })
    }

    fn landxml(file: &str, text: &str, options: &LoadOptions) -> Result<Design, DesignError> {
        let doc = landxml::parse(file, text)?;
        let units = Units::of(file, &doc)?;
        let root = doc.root_element();
        let surface = pick_surface(file, root, &units, options)?;
        let Some(node) = pick_alignment(file, root, options)? else {
            let surface = surface.ok_or_else(|| DesignError::NoDesign {
                file: file.into(),
                message: "no alignment with a profile and no TIN surface".into(),
            })?;
            return Ok(Design {
                name: surface.name.clone(),
                kind: DesignKind::Surface(surface),
                tolerance: DEFAULT_TOLERANCE,
            });
        };
        let corridor = Corridor {
            alignment: landxml_design::read_alignment(file, node, &units)?,
            profile: landxml_design::read_profile(file, node, &units)?,
            sections: landxml_design::read_cross_sections(file, node, &units)?,
            surface,
        };
        Ok(Design {
            name: corridor.alignment.name.clone(),
            kind: DesignKind::Corridor(corridor),
            tolerance: DEFAULT_TOLERANCE,
        })
    }

    pub fn tolerance(&self) -> Tolerance {
        self.tolerance
    }

    /// The alignment, if the design has one.
    pub fn alignment(&self) -> Option<&Alignment> {
        match &self.kind {
            DesignKind::Trench(t) => Some(&t.alignment),
            DesignKind::Corridor(c) => Some(&c.alignment),
            DesignKind::Surface(_) => None,
        }
    }

    /// The profile (trench: its bottom), if the design has one.
    pub fn profile(&self) -> Option<&Profile> {
        match &self.kind {
            DesignKind::Trench(t) => Some(&t.profile),
            DesignKind::Corridor(c) => c.profile.as_ref(),
            DesignKind::Surface(_) => None,
        }
    }

    pub fn surface(&self) -> Option<&TinSurface> {
        match &self.kind {
            DesignKind::Trench(_) => None,
            DesignKind::Corridor(c) => c.surface.as_ref(),
            DesignKind::Surface(s) => Some(s),
        }
    }

    pub fn station_range(&self) -> Option<(f64, f64)> {
        self.alignment().map(|a| (a.sta_start, a.sta_end()))
    }

    /// Station, offset, design elevation and cut/fill band at a teeth position.
    pub fn query(&self, p: Point3<f64>) -> DesignQuery {
        let xy = Point2::new(p.x, p.y);
        let mut q = match &self.kind {
            DesignKind::Trench(t) => query_trench(t, xy),
            DesignKind::Corridor(c) => query_corridor(c, xy),
            DesignKind::Surface(s) => query_surface(s, xy),
        };
        if let Some(z) = q.design_elevation {
            let d = p.z - z;
            q.cut_fill = Some(d);
            q.band = Some(self.band(d));
        }
        q
    }

    /// The band of a cut/fill Δ.
    pub fn band(&self, delta: f64) -> GradeBand {
        if delta > self.tolerance.above {
            GradeBand::Cut
        } else if delta < -self.tolerance.below {
            GradeBand::Fill
        } else {
            GradeBand::OnGrade
        }
    }

    /// The centreline every ≤ 1 m, with its profile elevation.
    pub fn centreline(&self) -> Vec<CentrelinePoint> {
        let Some(a) = self.alignment() else {
            return Vec::new();
        };
        let profile = self.profile();
        a.sample(SAMPLE_STEP_M)
            .into_iter()
            .map(|(station, p)| CentrelinePoint {
                station,
                x: p.x,
                y: p.y,
                z: profile.and_then(|pr| pr.elevation(station)),
            })
            .collect()
    }

    /// (station, elevation) of the profile every ≤ 1 m.
    pub fn profile_samples(&self) -> Vec<(f64, f64)> {
        self.profile()
            .map(|p| p.sample(SAMPLE_STEP_M))
            .unwrap_or_default()
    }

    /// Trench: bottom and (with a depth) top edges; corridor with sections: their left and
    /// right limits. Every ≤ 1 m along the alignment.
    pub fn edges(&self) -> Vec<DesignEdge> {
        match &self.kind {
            DesignKind::Trench(t) => trench_edges(t),
            DesignKind::Corridor(c) => section_limits(c),
            DesignKind::Surface(_) => Vec::new(),
        }
    }
}

/// A trench JSON text, its errors given the file name.
fn load_trench(file: &str, text: &str) -> Result<Trench, DesignError> {
    Trench::from_json(text).map_err(|e| match e {
        trench::TrenchError::Json {
            line,
            column,
            message,
        } => DesignError::Json {
            file: file.into(),
            line,
            column,
            message,
        },
        trench::TrenchError::Field { field, message } => DesignError::Trench {
            file: file.into(),
            field,
            message,
        },
    })
}

fn read_text(path: &Path) -> Result<String, DesignError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| DesignError::Io {
        file: file.clone(),
        source,
    })?;
    Ok(decode_text(&bytes))
}

/// Inframodel files are ISO-8859-1: every byte is its own code point, so a file that is not
/// UTF-8 is read as Latin-1 (names with "ä" stay readable, numbers are ASCII either way).
fn decode_text(bytes: &[u8]) -> String {
    match std::str::from_utf8(bytes) {
        Ok(s) => s.to_owned(),
        Err(_) => bytes.iter().map(|&b| b as char).collect(),
    }
}

/// The named alignment, or the first that has a `Profile/ProfAlign`.
fn pick_alignment<'a, 'i>(
    file: &str,
    root: roxmltree::Node<'a, 'i>,
    options: &LoadOptions,
) -> Result<Option<roxmltree::Node<'a, 'i>>, DesignError> {
    let mut all = descendants(root, "Alignment");
    let Some(name) = &options.alignment else {
        let has_profile = |a: &roxmltree::Node| {
            child(*a, "Profile")
                .and_then(|p| child(p, "ProfAlign"))
                .is_some()
        };
        return Ok(all.find(has_profile));
    };
    let names: Vec<String> = descendants(root, "Alignment")
        .map(|a| landxml_design::name_of(a).to_string())
        .collect();
    all.find(|a| landxml_design::name_of(*a) == name)
        .map(Some)
        .ok_or_else(|| DesignError::NoDesign {
            file: file.into(),
            message: format!("no alignment named {name:?} (the file has {names:?})"),
        })
}

/// The named TIN surface, or the first TIN surface (None if there is none).
fn pick_surface(
    file: &str,
    root: roxmltree::Node,
    units: &Units,
    options: &LoadOptions,
) -> Result<Option<TinSurface>, DesignError> {
    let is_tin = |s: &roxmltree::Node| {
        child(*s, "Definition").and_then(|d| d.attribute("surfType")) == Some("TIN")
    };
    let mut surfaces = descendants(root, "Surface").filter(|s| {
        s.parent()
            .is_some_and(|p| p.tag_name().name() == "Surfaces")
    });
    let node = match &options.surface {
        None => surfaces.find(is_tin),
        Some(name) => Some(
            surfaces
                .find(|s| landxml_design::name_of(*s) == name)
                .ok_or_else(|| DesignError::NoDesign {
                    file: file.into(),
                    message: format!("no surface named {name:?}"),
                })?,
        ),
    };
    node.map(|n| landxml_design::read_surface(file, n, units))
        .transpose()
}

fn empty_query() -> DesignQuery {
    DesignQuery {
        station: None,
        offset: None,
        design_elevation: None,
        design_cross_slope: None,
        design_grade: None,
        inside: false,
        cut_fill: None,
        band: None,
    }
}

fn query_trench(t: &Trench, xy: Point2<f64>) -> DesignQuery {
    let Some(so) = t.alignment.station_offset(xy) else {
        return empty_query();
    };
    let section = t.at(so.station, so.offset);
    DesignQuery {
        station: Some(so.station),
        offset: Some(so.offset),
        design_elevation: section.map(|s| s.0),
        design_cross_slope: section.map(|s| s.1),
        design_grade: t.profile.grade(so.station),
        inside: t.inside(so.station, so.offset),
        ..empty_query()
    }
}

fn query_corridor(c: &Corridor, xy: Point2<f64>) -> DesignQuery {
    let Some(so) = c.alignment.station_offset(xy) else {
        // Off the ends a surface still answers, but the point is outside the corridor.
        return c
            .surface
            .as_ref()
            .map(|s| DesignQuery {
                inside: false,
                ..query_surface(s, xy)
            })
            .unwrap_or_else(empty_query);
    };
    let (station, offset) = (so.station, so.offset);
    let in_range = (c.alignment.sta_start..=c.alignment.sta_end()).contains(&station);
    let from_sections = c.sections.as_ref().and_then(|s| s.at(station, offset));
    let from_surface = || {
        let s = c.surface.as_ref()?;
        let (z, g) = s.at(xy.x, xy.y)?;
        // The surface's slope along the left normal of the alignment.
        let (_, heading) = c
            .alignment
            .point_at(station.clamp(c.alignment.sta_start, c.alignment.sta_end()))?;
        let left = Vector2::new(-heading.sin(), heading.cos());
        Some((z, g[0] * left.x + g[1] * left.y))
    };
    let from_profile = || c.profile.as_ref()?.elevation(station).map(|z| (z, 0.0));
    let design = if c.sections.is_some() {
        from_sections
    } else {
        from_surface().or_else(from_profile)
    };
    let inside = in_range && design.is_some();
    DesignQuery {
        station: Some(station),
        offset: Some(offset),
        design_elevation: design.map(|d| d.0),
        design_cross_slope: design.map(|d| d.1),
        design_grade: c.profile.as_ref().and_then(|p| p.grade(station)),
        inside,
        ..empty_query()
    }
}

fn query_surface(s: &TinSurface, xy: Point2<f64>) -> DesignQuery {
    let z = s.elevation(xy.x, xy.y);
    DesignQuery {
        design_elevation: z,
        inside: z.is_some(),
        ..empty_query()
    }
}

/// A polyline at a fixed offset, its elevation from `z(station, offset)`.
fn offset_line(a: &Alignment, offset: f64, z: impl Fn(f64) -> Option<f64>) -> Vec<[f64; 3]> {
    a.sample(SAMPLE_STEP_M)
        .into_iter()
        .filter_map(|(station, _)| {
            let (p, heading) = a.point_at(station)?;
            let q = p + Vector2::new(-heading.sin(), heading.cos()) * offset;
            Some([q.x, q.y, z(station)?])
        })
        .collect()
}

fn trench_edges(t: &Trench) -> Vec<DesignEdge> {
    let half = 0.5 * t.bottom_width;
    let bottom = |s: f64| t.profile.elevation(s);
    let mut edges = vec![
        DesignEdge {
            name: "bottom left".into(),
            points: offset_line(&t.alignment, half, bottom),
        },
        DesignEdge {
            name: "bottom right".into(),
            points: offset_line(&t.alignment, -half, bottom),
        },
    ];
    if let Some(depth) = t.depth {
        let top = |s: f64| t.profile.elevation(s).map(|z| z + depth);
        for (name, offset) in [
            ("top left", t.half_width(true)),
            ("top right", -t.half_width(false)),
        ] {
            edges.push(DesignEdge {
                name: name.into(),
                points: offset_line(&t.alignment, offset, top),
            });
        }
    }
    edges
}

fn section_limits(c: &Corridor) -> Vec<DesignEdge> {
    let Some(sections) = &c.sections else {
        return Vec::new();
    };
    let limit = |left: bool| -> Vec<[f64; 3]> {
        sections
            .sections()
            .iter()
            .filter_map(|s| {
                let pts = s.points();
                let (o, z) = if left { pts[pts.len() - 1] } else { pts[0] };
                let (p, h) = c.alignment.point_at(s.station)?;
                let q = p + Vector2::new(-h.sin(), h.cos()) * o;
                Some([q.x, q.y, z])
            })
            .collect()
    };
    vec![
        DesignEdge {
            name: "left limit".into(),
            points: limit(true),
        },
        DesignEdge {
            name: "right limit".into(),
            points: limit(false),
        },
    ]
}
