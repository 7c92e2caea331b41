//! `digsight design inspect`: what a design file holds, in metres, and a warning for every
//! element digsight does not use (never silently dropped). The whole file is read first: a
//! malformed file is an error naming its file and line, never half a report. Unsupported but
//! valid content (a Spiral) makes its alignment unusable, reported in the alignment's
//! `status` and as warnings, and the inspection still succeeds.

use std::collections::{BTreeMap, HashSet};
use std::fmt;
use std::path::Path;

use roxmltree::Node;
use serde::Serialize;

use super::landxml_design::{self, name_of};
use super::{DesignError, Extents, Tolerance, Trench};
use crate::landxml::{self, Units, attr_f64, child, children, descendants, line_of};

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Inspection {
    pub file: String,
    /// "LandXML" or "digsight trench (JSON)".
    pub format: String,
    pub units: Option<UnitsReport>,
    pub coordinate_system: Option<CoordinateSystemReport>,
    pub application: Option<ApplicationReport>,
    pub project: Option<String>,
    pub alignments: Vec<AlignmentReport>,
    pub surfaces: Vec<SurfaceReport>,
    pub pipe_networks: Vec<PipeNetworkReport>,
    pub trench: Option<TrenchReport>,
    pub warnings: Vec<Warning>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct UnitsReport {
    pub system: String,
    pub linear: String,
    pub metres_per_unit: f64,
    pub angular: String,
    pub direction: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CoordinateSystemReport {
    pub name: Option<String>,
    pub epsg: Option<String>,
    /// Every attribute as written.
    pub attributes: BTreeMap<String, String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ApplicationReport {
    pub name: Option<String>,
    pub version: Option<String>,
    pub manufacturer: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AlignmentReport {
    pub name: String,
    pub line: u32,
    /// The `length` attribute, in metres.
    pub length_m: Option<f64>,
    /// The length of the geometry digsight built (None if it could not).
    pub computed_length_m: Option<f64>,
    pub station_start_m: f64,
    pub station_end_m: Option<f64>,
    /// Horizontal elements by kind (Line, Curve, Spiral, …) and count.
    pub elements: BTreeMap<String, usize>,
    /// "ok", or why digsight cannot use it.
    pub status: String,
    pub profile: Option<ProfileReport>,
    pub cross_sections: Option<CrossSectionsReport>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProfileReport {
    pub name: String,
    /// `PVI` elements (sharp breaks and ends); curves are counted apart.
    pub pvi_count: usize,
    pub vertical_curves: Vec<VerticalCurveReport>,
    pub station_range_m: Option<(f64, f64)>,
    pub elevation_range_m: Option<(f64, f64)>,
    pub status: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VerticalCurveReport {
    /// ParaCurve, CircCurve, UnsymParaCurve…
    pub kind: String,
    pub station_m: f64,
    pub length_m: Option<f64>,
    pub radius_m: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CrossSectionsReport {
    pub count: usize,
    pub station_range_m: Option<(f64, f64)>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SurfaceReport {
    pub name: String,
    pub surf_type: String,
    pub points: usize,
    /// Every `F`, and those digsight uses (not flagged invisible with `i="1"`).
    pub faces: usize,
    pub visible_faces: usize,
    pub extents: Option<Extents>,
    pub status: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PipeNetworkReport {
    pub name: String,
    pub structures: usize,
    pub pipes: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrenchReport {
    pub name: String,
    pub length_m: f64,
    pub station_range_m: (f64, f64),
    pub pvi_count: usize,
    /// Grade of each tangent between PVIs (ratio).
    pub grades: Vec<f64>,
    pub bottom_width_m: f64,
    pub side_slopes: (f64, f64),
    pub depth_m: Option<f64>,
    pub tolerance: Tolerance,
}

/// An element digsight does not use.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Warning {
    pub element: String,
    pub line: u32,
    pub message: String,
}

/// Inspects a design file (JSON trench or LandXML, by content).
pub fn inspect(path: &Path) -> Result<Inspection, DesignError> {
    let text = super::read_text(path)?;
    inspect_text(&path.display().to_string(), &text)
}

pub fn inspect_text(file: &str, text: &str) -> Result<Inspection, DesignError> {
    if text.trim_start().starts_with('{') {
        return inspect_trench(file, text);
    }
    let doc = landxml::parse(file, text)?;
    let units = Units::of(file, &doc)?;
    let root = doc.root_element();
    let mut warnings = Vec::new();
    unused(root, &mut warnings);
    let alignments = descendants(root, "Alignment")
        .map(|a| alignment_report(file, a, &units))
        .collect::<Result<Vec<_>, _>>()?;
    let surfaces = descendants(root, "Surface")
        .filter(|s| {
            s.parent()
                .is_some_and(|p| p.tag_name().name() == "Surfaces")
        })
        .map(|s| surface_report(file, s, &units))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Inspection {
        file: file.into(),
        format: "LandXML".into(),
        units: Some(UnitsReport {
            system: units.system.clone(),
            linear: units.linear_name.clone(),
            metres_per_unit: units.linear_m,
            angular: units.angular.name().into(),
            direction: units.direction.name().into(),
        }),
        coordinate_system: child(root, "CoordinateSystem").map(coordinate_system),
        application: child(root, "Application").map(|a| ApplicationReport {
            name: a.attribute("name").map(String::from),
            version: a.attribute("version").map(String::from),
            manufacturer: a.attribute("manufacturer").map(String::from),
        }),
        project: child(root, "Project").map(|p| name_of(p).to_string()),
        alignments,
        surfaces,
        pipe_networks: descendants(root, "PipeNetwork").map(pipe_network).collect(),
        trench: None,
        warnings,
    })
}

fn inspect_trench(file: &str, text: &str) -> Result<Inspection, DesignError> {
    let t = super::load_trench(file, text)?;
    Ok(Inspection {
        file: file.into(),
        format: "digsight trench (JSON)".into(),
        units: None,
        coordinate_system: None,
        application: None,
        project: None,
        alignments: Vec::new(),
        surfaces: Vec::new(),
        pipe_networks: Vec::new(),
        trench: Some(trench_report(&t)),
        warnings: Vec::new(),
    })
}

fn trench_report(t: &Trench) -> TrenchReport {
    let pvis = t.profile.pvis();
    TrenchReport {
        name: t.name.clone(),
        length_m: t.alignment.length(),
        station_range_m: (t.alignment.sta_start, t.alignment.sta_end()),
        pvi_count: pvis.len(),
        grades: pvis
            .windows(2)
            .map(|w| (w[1].elevation - w[0].elevation) / (w[1].station - w[0].station))
            .collect(),
        bottom_width_m: t.bottom_width,
        side_slopes: (t.side_slopes.left, t.side_slopes.right),
        depth_m: t.depth,
        tolerance: t.tolerance,
    }
}

fn coordinate_system(n: Node) -> CoordinateSystemReport {
    CoordinateSystemReport {
        name: n.attribute("name").map(String::from),
        epsg: n.attribute("epsgCode").map(String::from),
        attributes: n
            .attributes()
            .map(|a| (a.name().to_string(), a.value().to_string()))
            .collect(),
    }
}

fn pipe_network(n: Node) -> PipeNetworkReport {
    PipeNetworkReport {
        name: name_of(n).into(),
        structures: descendants(n, "Struct").count(),
        pipes: descendants(n, "Pipe").count(),
    }
}

/// The status of a part: "ok", the unsupported reason, or the error for malformed input.
fn status<T>(r: Result<T, DesignError>) -> Result<(Option<T>, String), DesignError> {
    match r {
        Ok(v) => Ok((Some(v), "ok".into())),
        Err(DesignError::Unsupported(u)) => Ok((None, format!("not usable: {u}"))),
        Err(e) => Err(e),
    }
}

fn alignment_report(file: &str, a: Node, units: &Units) -> Result<AlignmentReport, DesignError> {
    let s = units.linear_m;
    let mut elements = BTreeMap::new();
    for e in child(a, "CoordGeom")
        .iter()
        .flat_map(|g| g.children().filter(|n| n.is_element()))
    {
        *elements.entry(e.tag_name().name().to_string()).or_insert(0) += 1;
    }
    let (built, status) = status(landxml_design::read_alignment(file, a, units))?;
    let station_start_m = attr_f64(file, a, "staStart")?.unwrap_or(0.0) * s;
    Ok(AlignmentReport {
        name: name_of(a).into(),
        line: line_of(a),
        length_m: attr_f64(file, a, "length")?.map(|l| l * s),
        computed_length_m: built.as_ref().map(|b| b.length()),
        station_start_m,
        station_end_m: built.as_ref().map(|b| b.sta_end()),
        elements,
        status,
        profile: profile_report(file, a, units)?,
        cross_sections: cross_sections_report(file, a, units)?,
    })
}

fn profile_report(
    file: &str,
    a: Node,
    units: &Units,
) -> Result<Option<ProfileReport>, DesignError> {
    let Some(prof) = child(a, "Profile").and_then(|p| child(p, "ProfAlign")) else {
        return Ok(None);
    };
    let s = units.linear_m;
    let mut vertical_curves = Vec::new();
    for n in prof
        .children()
        .filter(|n| n.is_element() && n.tag_name().name() != "PVI")
    {
        let station = landxml::numbers(file, n)?
            .first()
            .copied()
            .unwrap_or(f64::NAN)
            * s;
        vertical_curves.push(VerticalCurveReport {
            kind: n.tag_name().name().into(),
            station_m: station,
            length_m: attr_f64(file, n, "length")?.map(|l| l * s),
            radius_m: attr_f64(file, n, "radius")?.map(|r| r * s),
        });
    }
    let (built, status) = status(landxml_design::read_profile(file, a, units))?;
    let built = built.flatten();
    let elevations = built.as_ref().map(|p| {
        let z = p.sample(1.0).into_iter().map(|(_, z)| z);
        z.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), z| {
            (lo.min(z), hi.max(z))
        })
    });
    Ok(Some(ProfileReport {
        name: name_of(prof).into(),
        pvi_count: children(prof, "PVI").count(),
        vertical_curves,
        station_range_m: built.as_ref().map(|p| (p.sta_start(), p.sta_end())),
        elevation_range_m: elevations,
        status,
    }))
}

fn cross_sections_report(
    file: &str,
    a: Node,
    units: &Units,
) -> Result<Option<CrossSectionsReport>, DesignError> {
    let (built, _) = status(landxml_design::read_cross_sections(file, a, units))?;
    Ok(built.flatten().map(|cs| CrossSectionsReport {
        count: cs.sections().len(),
        station_range_m: cs.station_range(),
    }))
}

fn surface_report(file: &str, s: Node, units: &Units) -> Result<SurfaceReport, DesignError> {
    let def = child(s, "Definition");
    let count = |list: &str, item: &str| {
        def.and_then(|d| child(d, list))
            .map_or(0, |l| children(l, item).count())
    };
    let (built, status) = status(landxml_design::read_surface(file, s, units))?;
    Ok(SurfaceReport {
        name: name_of(s).into(),
        surf_type: def
            .and_then(|d| d.attribute("surfType"))
            .unwrap_or("?")
            .into(),
        points: count("Pnts", "P"),
        faces: count("Faces", "F"),
        visible_faces: built.as_ref().map_or(0, |b| b.face_count()),
        extents: built.as_ref().map(|b| b.extents()),
        status,
    })
}

/// Children digsight reads under each element; anything else is warned about. Elements not
/// listed here are leaves digsight reads whole (or hands to another reader).
fn used_children(parent: &str) -> Option<&'static [&'static str]> {
    Some(match parent {
        "LandXML" => &[
            "Units",
            "CoordinateSystem",
            "Application",
            "Project",
            "Alignments",
            "Surfaces",
            "PipeNetworks",
        ],
        "Project" => &[],
        "Alignments" => &["Alignment"],
        "Alignment" => &["CoordGeom", "Profile", "CrossSects"],
        "CoordGeom" => &["Line", "Curve"],
        "Line" => &["Start", "End"],
        "Curve" => &["Start", "End", "Center", "PI"],
        "Profile" => &["ProfAlign"],
        "ProfAlign" => &["PVI", "ParaCurve", "CircCurve"],
        "CrossSects" => &["CrossSect"],
        "CrossSect" => &["DesignCrossSectSurf", "CrossSectSurf"],
        "DesignCrossSectSurf" | "CrossSectSurf" => &["PntList2D", "CrossSectPnt"],
        "Surfaces" => &["Surface"],
        "Surface" => &["Definition"],
        "Definition" => &["Pnts", "Faces"],
        _ => return None,
    })
}

/// Elements of which digsight reads only the first under a parent.
const FIRST_ONLY: [&str; 4] = [
    "Project",
    "ProfAlign",
    "DesignCrossSectSurf",
    "CrossSectSurf",
];

fn unused(node: Node, warnings: &mut Vec<Warning>) {
    let parent = node.tag_name().name();
    let Some(used) = used_children(parent) else {
        return;
    };
    let mut seen = HashSet::new();
    for c in node.children().filter(|n| n.is_element()) {
        let tag = c.tag_name().name();
        let repeated = FIRST_ONLY.contains(&tag) && !seen.insert(tag);
        if used.contains(&tag) && !repeated {
            unused(c, warnings);
            continue;
        }
        let message = if tag == "Spiral" {
            format!(
                "Spiral: not supported yet (alignment {:?}): the alignment cannot be used",
                node.parent().map(name_of).unwrap_or("")
            )
        } else if repeated {
            format!("a second <{tag}> under <{parent}>: only the first is used")
        } else {
            format!("<{tag}> under <{parent}> is not used by digsight")
        };
        warnings.push(Warning {
            element: tag.into(),
            line: line_of(c),
            message,
        });
    }
}

fn range(r: Option<(f64, f64)>) -> String {
    r.map_or("—".into(), |(a, b)| format!("{a:.3} … {b:.3}"))
}

impl fmt::Display for Inspection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{} ({})", self.file, self.format)?;
        if let Some(u) = &self.units {
            writeln!(
                f,
                "  units: {} {} ({} m), angles {}, directions {}",
                u.system, u.linear, u.metres_per_unit, u.angular, u.direction
            )?;
        }
        if let Some(c) = &self.coordinate_system {
            let attrs: Vec<String> = c
                .attributes
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect();
            writeln!(f, "  coordinate system: {}", attrs.join(" "))?;
        }
        if let Some(a) = &self.application {
            let o = |s: &Option<String>| s.clone().unwrap_or_else(|| "?".into());
            writeln!(
                f,
                "  application: {} {} ({})",
                o(&a.name),
                o(&a.version),
                o(&a.manufacturer)
            )?;
        }
        if let Some(p) = &self.project {
            writeln!(f, "  project: {p:?}")?;
        }
        for a in &self.alignments {
            write_alignment(f, a)?;
        }
        for s in &self.surfaces {
            writeln!(
                f,
                "  surface {:?} ({}): {} points, {} faces ({} visible); status: {}",
                s.name, s.surf_type, s.points, s.faces, s.visible_faces, s.status
            )?;
            if let Some(e) = &s.extents {
                writeln!(
                    f,
                    "    x {:.3} … {:.3}, y {:.3} … {:.3}, z {:.3} … {:.3} m",
                    e.min_x, e.max_x, e.min_y, e.max_y, e.min_z, e.max_z
                )?;
            }
        }
        for p in &self.pipe_networks {
            writeln!(
                f,
                "  pipe network {:?}: {} structures, {} pipes",
                p.name, p.structures, p.pipes
            )?;
        }
        if let Some(t) = &self.trench {
            write_trench(f, t)?;
        }
        writeln!(f, "  warnings: {}", self.warnings.len())?;
        for w in &self.warnings {
            writeln!(f, "    line {}: {}", w.line, w.message)?;
        }
        Ok(())
    }
}

fn write_alignment(f: &mut fmt::Formatter<'_>, a: &AlignmentReport) -> fmt::Result {
    let kinds: Vec<String> = a.elements.iter().map(|(k, n)| format!("{n} {k}")).collect();
    let len = a.computed_length_m.or(a.length_m).unwrap_or(f64::NAN);
    writeln!(
        f,
        "  alignment {:?} (line {}): length {:.3} m, stations {}; status: {}",
        a.name,
        a.line,
        len,
        range(a.station_end_m.map(|e| (a.station_start_m, e))),
        a.status
    )?;
    writeln!(f, "    horizontal: {}", kinds.join(", "))?;
    if let Some(p) = &a.profile {
        let mut by_kind: BTreeMap<&str, Vec<String>> = BTreeMap::new();
        for c in &p.vertical_curves {
            let l = c.length_m.map_or("?".into(), |l| format!("{l:.3}"));
            by_kind.entry(&c.kind).or_default().push(l);
        }
        let curves: Vec<String> = by_kind
            .iter()
            .map(|(k, ls)| format!("{} {k} (lengths {} m)", ls.len(), ls.join(", ")))
            .collect();
        writeln!(
            f,
            "    profile {:?}: {} PVI, {}; stations {}, elevations {}; status: {}",
            p.name,
            p.pvi_count,
            if curves.is_empty() {
                "no curves".into()
            } else {
                curves.join(", ")
            },
            range(p.station_range_m),
            range(p.elevation_range_m),
            p.status
        )?;
    }
    if let Some(c) = &a.cross_sections {
        writeln!(
            f,
            "    cross-sections: {}, stations {}",
            c.count,
            range(c.station_range_m)
        )?;
    }
    Ok(())
}

fn write_trench(f: &mut fmt::Formatter<'_>, t: &TrenchReport) -> fmt::Result {
    let grades: Vec<String> = t
        .grades
        .iter()
        .map(|g| format!("{:+.3} %", g * 100.0))
        .collect();
    writeln!(
        f,
        "  trench {:?}: length {:.3} m, stations {}",
        t.name,
        t.length_m,
        range(Some(t.station_range_m))
    )?;
    writeln!(
        f,
        "    bottom: {} PVI, grades {}",
        t.pvi_count,
        grades.join(", ")
    )?;
    writeln!(
        f,
        "    bottom width {:.3} m, side slopes left {} right {} (run per rise), depth {}",
        t.bottom_width_m,
        t.side_slopes.0,
        t.side_slopes.1,
        t.depth_m.map_or("—".into(), |d| format!("{d:.3} m"))
    )?;
    writeln!(
        f,
        "    tolerance +{:.3} / −{:.3} m",
        t.tolerance.above, t.tolerance.below
    )
}
