//! Reading LandXML into the design types: `Alignment/CoordGeom` (Line, Curve), its
//! `Profile/ProfAlign` (PVI, ParaCurve, CircCurve), its `CrossSects`, and TIN `Surface`s.
//! Everything is converted to metres in the project frame on the way in.
//!
//! Unsupported elements (Spiral, UnsymParaCurve, non-TIN surfaces) give
//! [`DesignError::Unsupported`], naming the element, its line and its parent; malformed input
//! gives [`DesignError::LandXml`]. Every element is read before an unsupported one is
//! reported, so a malformed file is never excused as merely unsupported.
//!
//! Cross-section offsets: LandXML exports (Civil 3D's convention) write left offsets
//! negative; digsight's offsets are + left, so they are negated on load.

use std::collections::HashMap;

use nalgebra::Point2;
use roxmltree::Node;

use super::DesignError;
use super::alignment::{Alignment, Element};
use super::cross_section::{CrossSection, CrossSections};
use super::profile::{Profile, Pvi};
use super::surface::TinSurface;
use crate::landxml::{self, LandXmlError, Units, attr_f64, child, children, error, numbers};

/// How far (m) consecutive elements' end and start may be apart: exports round coordinates,
/// but a gap wider than this is a broken chain.
const CONTINUITY_M: f64 = 0.005;
/// Agreement asked of an arc's radii (start, end, attribute): 1 mm plus 10 ppm of the radius.
fn radius_tolerance(r: f64) -> f64 {
    1e-3 + 1e-5 * r
}

fn unsupported(file: &str, node: Node, message: &str) -> DesignError {
    DesignError::Unsupported(error(file, node, message))
}

/// The name attribute, or "" for an unnamed element.
pub fn name_of<'a>(node: Node<'a, '_>) -> &'a str {
    node.attribute("name").unwrap_or("")
}

/// A required child point (2 or 3 numbers) in the project frame.
fn plan_point(
    file: &str,
    parent: Node,
    name: &str,
    units: &Units,
) -> Result<Point2<f64>, LandXmlError> {
    let node =
        child(parent, name).ok_or_else(|| error(file, parent, &format!("missing <{name}>")))?;
    Ok(landxml::point2(file, node, units)?.0)
}

/// The horizontal alignment of an `<Alignment>`.
pub fn read_alignment(file: &str, node: Node, units: &Units) -> Result<Alignment, DesignError> {
    let name = name_of(node);
    let geom = child(node, "CoordGeom").ok_or_else(|| {
        error(
            file,
            node,
            &format!("alignment {name:?} has no <CoordGeom>"),
        )
    })?;
    let mut elements = Vec::new();
    let mut first_unsupported = None;
    for e in geom.children().filter(|n| n.is_element()) {
        match read_element(file, e, units, name) {
            Ok(el) => elements.push(el),
            Err(DesignError::Unsupported(u)) => {
                first_unsupported.get_or_insert(u);
            }
            Err(other) => return Err(other),
        }
    }
    if let Some(u) = first_unsupported {
        return Err(DesignError::Unsupported(u));
    }
    check_continuity(file, geom, &elements)?;
    let sta_start = attr_f64(file, node, "staStart")?.unwrap_or(0.0) * units.linear_m;
    Alignment::new(name, sta_start, elements).ok_or_else(|| {
        DesignError::LandXml(error(
            file,
            geom,
            &format!("alignment {name:?} has no elements"),
        ))
    })
}

fn read_element(
    file: &str,
    e: Node,
    units: &Units,
    alignment: &str,
) -> Result<Element, DesignError> {
    match e.tag_name().name() {
        "Line" => Ok(Element::Line {
            start: plan_point(file, e, "Start", units)?,
            end: plan_point(file, e, "End", units)?,
        }),
        "Curve" => read_curve(file, e, units),
        other => Err(unsupported(
            file,
            e,
            &format!("{other}: not supported yet (in alignment {alignment:?})"),
        )),
    }
}

fn read_curve(file: &str, e: Node, units: &Units) -> Result<Element, DesignError> {
    let start = plan_point(file, e, "Start", units)?;
    let centre = plan_point(file, e, "Center", units)?;
    let end = plan_point(file, e, "End", units)?;
    let ccw = match e.attribute("rot") {
        Some("ccw") => true,
        Some("cw") => false,
        Some(r) => {
            return Err(error(file, e, &format!("rot={r:?}: expected \"cw\" or \"ccw\"")).into());
        }
        None => return Err(error(file, e, "missing attribute rot (cw or ccw)").into()),
    };
    let (r0, r1) = ((start - centre).norm(), (end - centre).norm());
    if (r0 - r1).abs() > radius_tolerance(r0) {
        let msg = format!("Start is {r0:.4} m from Center but End {r1:.4} m: not a circular arc");
        return Err(error(file, e, &msg).into());
    }
    if let Some(r) = attr_f64(file, e, "radius")? {
        let r = r * units.linear_m;
        if (r - r0).abs() > radius_tolerance(r) {
            let msg = format!("radius {r:.4} m disagrees with its points ({r0:.4} m from Center)");
            return Err(error(file, e, &msg).into());
        }
    }
    if r0 < 1e-6 {
        return Err(error(file, e, "zero radius").into());
    }
    Ok(Element::arc(start, end, centre, ccw))
}

fn check_continuity(file: &str, geom: Node, elements: &[Element]) -> Result<(), LandXmlError> {
    let nodes: Vec<Node> = geom.children().filter(|n| n.is_element()).collect();
    for (i, w) in elements.windows(2).enumerate() {
        let gap = (w[1].start() - w[0].end()).norm();
        if gap > CONTINUITY_M {
            let msg = format!("starts {gap:.4} m away from the previous element's end");
            return Err(error(file, nodes[i + 1], &msg));
        }
    }
    Ok(())
}

/// A PVI-like element's "station elevation".
fn station_elevation(file: &str, node: Node, units: &Units) -> Result<(f64, f64), LandXmlError> {
    let v = numbers(file, node)?;
    if v.len() != 2 {
        let msg = format!("expected 2 numbers (station elevation), found {}", v.len());
        return Err(error(file, node, &msg));
    }
    Ok((v[0] * units.linear_m, v[1] * units.linear_m))
}

/// The first `Profile/ProfAlign` of an alignment, None if it has none.
pub fn read_profile(
    file: &str,
    alignment: Node,
    units: &Units,
) -> Result<Option<Profile>, DesignError> {
    let Some(prof) = child(alignment, "Profile").and_then(|p| child(p, "ProfAlign")) else {
        return Ok(None);
    };
    let mut pvis = Vec::new();
    // CircCurves: (PVI index, radius, node), checked or sized once the grades are known.
    let mut circular = Vec::new();
    let mut first_unsupported = None;
    for n in prof.children().filter(|n| n.is_element()) {
        let tag = n.tag_name().name();
        if !matches!(tag, "PVI" | "ParaCurve" | "CircCurve") {
            first_unsupported.get_or_insert_with(|| {
                error(
                    file,
                    n,
                    &format!("{tag}: not supported yet (in profile {:?})", name_of(prof)),
                )
            });
            continue;
        }
        let (station, elevation) = station_elevation(file, n, units)?;
        let length = attr_f64(file, n, "length")?.map(|l| l * units.linear_m);
        if tag == "CircCurve" {
            let radius = attr_f64(file, n, "radius")?.map(|r| r * units.linear_m);
            if radius.is_none() && length.is_none() {
                return Err(error(file, n, "CircCurve needs a length or a radius").into());
            }
            circular.extend(radius.map(|r| (pvis.len(), r, n)));
        }
        let curve_length = match (tag, length) {
            ("PVI", _) => 0.0,
            (_, Some(l)) => l,
            ("CircCurve", None) => 0.0, // sized from its radius below
            _ => return Err(error(file, n, "ParaCurve without a length").into()),
        };
        pvis.push(Pvi {
            station,
            elevation,
            curve_length,
        });
    }
    if let Some(u) = first_unsupported {
        return Err(DesignError::Unsupported(u));
    }
    circular_curves(file, &mut pvis, &circular)?;
    Profile::new(pvis)
        .map(Some)
        .map_err(|e| error(file, prof, &e.to_string()).into())
}

/// A circular vertical curve of radius R between grades g1 and g2 spans R·(g2 − g1), R > 0
/// for a sag (g2 > g1), R < 0 for a crest. A curve without a length is sized so; one with a
/// length must agree to 1 % + 1 cm, and a radius of the wrong sign is refused (it would
/// bend the profile the other way).
fn circular_curves(
    file: &str,
    pvis: &mut [Pvi],
    curves: &[(usize, f64, Node)],
) -> Result<(), LandXmlError> {
    for &(i, r, node) in curves {
        if i == 0 || i + 1 >= pvis.len() {
            continue; // Profile::new refuses a curve at an end
        }
        let g = |a: &Pvi, b: &Pvi| (b.elevation - a.elevation) / (b.station - a.station);
        let dg = g(&pvis[i], &pvis[i + 1]) - g(&pvis[i - 1], &pvis[i]);
        let from_radius = r * dg;
        if from_radius < 0.0 {
            let kind = if dg > 0.0 { "sag" } else { "crest" };
            let msg = format!("radius {r} has the wrong sign for a {kind} (grade change {dg:+.5})");
            return Err(error(file, node, &msg));
        }
        let l = pvis[i].curve_length;
        if l == 0.0 {
            pvis[i].curve_length = from_radius;
        } else if (l - from_radius).abs() > 0.01 * l + 0.01 {
            let msg = format!(
                "length {l:.3} m disagrees with radius {r} × grade change {dg:+.5} = {from_radius:.3} m"
            );
            return Err(error(file, node, &msg));
        }
    }
    Ok(())
}

/// The alignment's `CrossSects`, None if it has none. The first `DesignCrossSectSurf` (or
/// `CrossSectSurf`) of each section is the design.
pub fn read_cross_sections(
    file: &str,
    alignment: Node,
    units: &Units,
) -> Result<Option<CrossSections>, DesignError> {
    let Some(sects) = child(alignment, "CrossSects") else {
        return Ok(None);
    };
    let mut sections = Vec::new();
    for cs in children(sects, "CrossSect") {
        sections.push(read_cross_section(file, cs, units)?);
    }
    CrossSections::new(sections)
        .map(Some)
        .map_err(|e| error(file, sects, &e.to_string()).into())
}

fn read_cross_section(file: &str, cs: Node, units: &Units) -> Result<CrossSection, DesignError> {
    let sta = match attr_f64(file, cs, "sta")? {
        Some(s) => s,
        None => attr_f64(file, cs, "station")?
            .ok_or_else(|| error(file, cs, "missing attribute sta (or station)"))?,
    } * units.linear_m;
    let surf = child(cs, "DesignCrossSectSurf")
        .or_else(|| child(cs, "CrossSectSurf"))
        .ok_or_else(|| error(file, cs, "no <DesignCrossSectSurf> or <CrossSectSurf>"))?;
    let points = section_points(file, surf, units)?;
    let name = cs.attribute("name").unwrap_or(name_of(surf));
    CrossSection::new(sta, name, points).map_err(|e| error(file, surf, &e.to_string()).into())
}

/// A section surface's (offset, elevation) vertices, offset + left: from its `PntList2D`s
/// (pairs) and its `CrossSectPnt`s (one pair each) — exporters write either.
fn section_points(file: &str, surf: Node, units: &Units) -> Result<Vec<(f64, f64)>, LandXmlError> {
    let s = units.linear_m;
    let mut points = Vec::new();
    for n in surf.children().filter(|n| n.is_element()) {
        let tag = n.tag_name().name();
        if tag != "PntList2D" && tag != "CrossSectPnt" {
            continue;
        }
        let v = numbers(file, n)?;
        let bad = v.len() % 2 != 0 || (tag == "CrossSectPnt" && v.len() != 2);
        if bad {
            let msg = format!("{} numbers: expected offset elevation pairs", v.len());
            return Err(error(file, n, &msg));
        }
        points.extend(v.chunks(2).map(|c| (-c[0] * s, c[1] * s)));
    }
    if points.is_empty() {
        let msg = "no <PntList2D> or <CrossSectPnt> (offset elevation pairs)";
        return Err(error(file, surf, msg));
    }
    Ok(points)
}

/// A `<Surface>` whose `Definition` is a TIN. Faces flagged invisible (`i="1"`, the outside
/// of a boundary) are skipped; `n` (neighbours) is not needed.
pub fn read_surface(file: &str, surface: Node, units: &Units) -> Result<TinSurface, DesignError> {
    let name = name_of(surface);
    let def = child(surface, "Definition").ok_or_else(|| {
        error(
            file,
            surface,
            &format!("surface {name:?} has no <Definition>"),
        )
    })?;
    match def.attribute("surfType") {
        Some("TIN") => {}
        other => {
            let msg = format!("surfType {other:?}: only TIN is supported (surface {name:?})");
            return Err(unsupported(file, def, &msg));
        }
    }
    let (points, index) = read_points(file, def, units)?;
    let faces = read_faces(file, def, &index)?;
    TinSurface::new(name, points, faces).map_err(|e| error(file, def, &e.to_string()).into())
}

type PointIndex = HashMap<u64, usize>;

fn read_points(
    file: &str,
    def: Node,
    units: &Units,
) -> Result<(Vec<nalgebra::Point3<f64>>, PointIndex), LandXmlError> {
    let pnts = child(def, "Pnts").ok_or_else(|| error(file, def, "no <Pnts>"))?;
    let mut points = Vec::new();
    let mut index = HashMap::new();
    for p in children(pnts, "P") {
        let id = p
            .attribute("id")
            .and_then(|s| s.trim().parse::<u64>().ok())
            .ok_or_else(|| error(file, p, "missing or non-integer id"))?;
        if index.insert(id, points.len()).is_some() {
            return Err(error(file, p, &format!("point id {id} appears twice")));
        }
        points.push(landxml::point3(file, p, units)?);
    }
    Ok((points, index))
}

fn read_faces(file: &str, def: Node, index: &PointIndex) -> Result<Vec<[usize; 3]>, LandXmlError> {
    let faces_node = child(def, "Faces").ok_or_else(|| error(file, def, "no <Faces>"))?;
    let mut faces = Vec::new();
    for f in children(faces_node, "F") {
        let ids = numbers(file, f)?;
        if ids.len() != 3 {
            let msg = format!("expected 3 point ids, found {}", ids.len());
            return Err(error(file, f, &msg));
        }
        let mut face = [0; 3];
        for (k, &id) in ids.iter().enumerate() {
            face[k] = *index
                .get(&(id as u64))
                .filter(|_| id >= 0.0 && id.fract() == 0.0)
                .ok_or_else(|| {
                    error(
                        file,
                        f,
                        &format!("refers to point id {id}, which is not in <Pnts>"),
                    )
                })?;
        }
        if f.attribute("i") != Some("1") {
            faces.push(face);
        }
    }
    Ok(faces)
}
