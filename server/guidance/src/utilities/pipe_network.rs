//! LandXML `PipeNetworks`: each `Pipe` becomes a [`Utility`] whose axis runs between its start
//! and end structures.
//!
//! - `PipeNetwork/@pipeNetType` gives the kind (storm, sanitary → sewer, water, gas, …; absent
//!   or "other" → unknown, which carries the strictest default clearance).
//! - `Struct`: `Center` is a plan point "northing easting [elevation]"; its `Invert` children give,
//!   per connected pipe (`refPipe`), the invert elevation `elev` there.
//! - `Pipe`: `refStart`/`refEnd` name structures; the section is `CircPipe/@diameter`, in the
//!   file's `diameterUnit`. `EggPipe (height, span)` and `RectPipe (height, width)` become a
//!   circle of the box's diagonal, centred at mid-height: it contains any section that fits the
//!   box, so the clearance it gives is never larger than the true one.
//!
//! The axis at a structure is at the invert (the inside bottom of the pipe) **plus half the
//! diameter**: the pipe's centre. Where the structure has no `Invert` for the pipe, the pipe's
//! own `elevStart`/`elevEnd` attributes are taken as the inverts at its ends; with neither, the
//! pipe is refused by name (an axis with a guessed depth is worse than none). The plan position
//! is the structure's centre: the pipe's true end is at the structure's wall, a few decimetres
//! off, on the same straight line in the usual case.
//!
//! Dangling references (a pipe naming no structure, an `Invert` naming no pipe) are errors with
//! the file, line and element: they mean the network was exported incompletely.

use std::collections::HashMap;

use nalgebra::{Point2, Point3};
use roxmltree::Node;

use super::utility::{Source, Utility, UtilityKind};
use crate::landxml::{
    LandXmlError, Units, attr_f64, child, children, descendants, error, line_of, parse, point2,
    required_f64,
};

/// The text of a LandXML file's bytes: UTF-8 if valid, else ISO-8859-1 (Latin-1), whose bytes
/// are the first 256 code points. Inframodel files declare ISO-8859-1 and roxmltree reads only
/// `&str`.
pub fn decode_text(bytes: &[u8]) -> String {
    match std::str::from_utf8(bytes) {
        Ok(s) => s.to_string(),
        Err(_) => bytes.iter().map(|&b| char::from(b)).collect(),
    }
}

/// The pipes of every `PipeNetwork` in a LandXML text, as utilities, in document order.
pub fn parse_pipe_networks(file: &str, text: &str) -> Result<Vec<Utility>, LandXmlError> {
    Ok(parse_pipe_network_file(file, text)?.pipes)
}

/// A structure (manhole, inlet) as the file gives it, for drawing and for counting.
#[derive(Debug, Clone, PartialEq)]
pub struct StructureInfo {
    pub network: String,
    pub name: String,
    /// Plan centre, project frame (m).
    pub centre: Point2<f64>,
    /// Rim (cover) and sump (bottom) elevations (m), if given.
    pub elev_rim_m: Option<f64>,
    pub elev_sump_m: Option<f64>,
    /// `CircStruct/@diameter` (m), if given.
    pub diameter_m: Option<f64>,
}

/// Everything a LandXML pipe-network file gives: pipes as utilities and the structures.
#[derive(Debug, Clone, PartialEq)]
pub struct PipeNetworkFile {
    pub network_names: Vec<String>,
    pub pipes: Vec<Utility>,
    pub structures: Vec<StructureInfo>,
}

/// Reads every `PipeNetwork` of a LandXML text.
pub fn parse_pipe_network_file(file: &str, text: &str) -> Result<PipeNetworkFile, LandXmlError> {
    let doc = parse(file, text)?;
    let units = Units::of(file, &doc)?;
    let mut out = PipeNetworkFile {
        network_names: Vec::new(),
        pipes: Vec::new(),
        structures: Vec::new(),
    };
    for network in descendants(doc.root_element(), "PipeNetwork") {
        out.network_names
            .push(network.attribute("name").unwrap_or("").to_string());
        out.pipes.extend(read_network(file, network, &units)?);
        out.structures
            .extend(structure_infos(file, network, &units)?);
    }
    Ok(out)
}

fn structure_infos(
    file: &str,
    network: Node,
    units: &Units,
) -> Result<Vec<StructureInfo>, LandXmlError> {
    let network_name = network.attribute("name").unwrap_or("").to_string();
    let Some(structs) = child(network, "Structs") else {
        return Ok(Vec::new());
    };
    children(structs, "Struct")
        .map(|node| {
            // read_network has checked the name and the Center.
            let center = child(node, "Center")
                .ok_or_else(|| error(file, node, "a Struct without <Center>"))?;
            let (centre, _) = point2(file, center, units)?;
            let elev = |a: &str| attr_f64(file, node, a).map(|v| v.map(|e| e * units.linear_m));
            let diameter = match child(node, "CircStruct") {
                Some(c) => attr_f64(file, c, "diameter")?.map(|d| d * units.diameter_m),
                None => None,
            };
            Ok(StructureInfo {
                network: network_name.clone(),
                name: node.attribute("name").unwrap_or("").to_string(),
                centre,
                elev_rim_m: elev("elevRim")?,
                elev_sump_m: elev("elevSump")?,
                diameter_m: diameter,
            })
        })
        .collect()
}

/// A structure: its plan centre and the inverts it gives, by pipe name.
struct Structure<'a> {
    x: f64,
    y: f64,
    inverts: HashMap<&'a str, f64>,
}

fn network_kind(file: &str, network: Node) -> Result<UtilityKind, LandXmlError> {
    match network.attribute("pipeNetType") {
        None => Ok(UtilityKind::Unknown),
        Some(t) => UtilityKind::parse(t).ok_or_else(|| {
            error(
                file,
                network,
                &format!(
                    "pipeNetType {t:?} is not a kind digsight knows ({})",
                    UtilityKind::names()
                ),
            )
        }),
    }
}

fn read_network(file: &str, network: Node, units: &Units) -> Result<Vec<Utility>, LandXmlError> {
    let kind = network_kind(file, network)?;
    let network_name = network.attribute("name").unwrap_or("");
    let structures = read_structures(file, network, units)?;
    let pipes: Vec<Node> = child(network, "Pipes")
        .map(|p| children(p, "Pipe").collect())
        .unwrap_or_default();
    let mut pipe_names = HashMap::new();
    for pipe in &pipes {
        let name = pipe
            .attribute("name")
            .ok_or_else(|| error(file, *pipe, "a Pipe without a name cannot be referred to"))?;
        if pipe_names.insert(name, *pipe).is_some() {
            return Err(error(file, *pipe, &format!("a second Pipe named {name:?}")));
        }
    }
    check_invert_references(file, network, &pipe_names)?;
    pipes
        .iter()
        .map(|pipe| read_pipe(file, *pipe, network_name, kind, &structures, units))
        .collect()
}

fn read_structures<'a>(
    file: &str,
    network: Node<'a, 'a>,
    units: &Units,
) -> Result<HashMap<&'a str, Structure<'a>>, LandXmlError> {
    let mut structures = HashMap::new();
    let Some(structs) = child(network, "Structs") else {
        return Ok(structures);
    };
    for node in children(structs, "Struct") {
        let name = node
            .attribute("name")
            .ok_or_else(|| error(file, node, "a Struct without a name cannot be referred to"))?;
        let center = child(node, "Center")
            .ok_or_else(|| error(file, node, &format!("Struct {name:?} has no <Center>")))?;
        let (plan, _) = point2(file, center, units)?;
        let mut inverts = HashMap::new();
        for invert in children(node, "Invert") {
            let pipe = invert
                .attribute("refPipe")
                .ok_or_else(|| error(file, invert, "an Invert without refPipe"))?;
            let elev = required_f64(file, invert, "elev")? * units.linear_m;
            inverts.insert(pipe, elev);
        }
        let structure = Structure {
            x: plan.x,
            y: plan.y,
            inverts,
        };
        if structures.insert(name, structure).is_some() {
            return Err(error(
                file,
                node,
                &format!("a second Struct named {name:?}"),
            ));
        }
    }
    Ok(structures)
}

/// Every `Invert/@refPipe` must name a pipe of the same network.
fn check_invert_references(
    file: &str,
    network: Node,
    pipes: &HashMap<&str, Node>,
) -> Result<(), LandXmlError> {
    for invert in descendants(network, "Invert") {
        if let Some(name) = invert.attribute("refPipe")
            && !pipes.contains_key(name)
        {
            return Err(error(
                file,
                invert,
                &format!("refPipe {name:?} names no Pipe of this PipeNetwork"),
            ));
        }
    }
    Ok(())
}

/// The diameter (m) of the pipe's section: see the module's note on egg and box sections.
fn section_diameter(file: &str, pipe: Node, units: &Units) -> Result<f64, LandXmlError> {
    let scale = units.diameter_m;
    let d = if let Some(circ) = child(pipe, "CircPipe") {
        required_f64(file, circ, "diameter")? * scale
    } else if let Some(egg) = child(pipe, "EggPipe") {
        let h = required_f64(file, egg, "height")? * scale;
        let w = required_f64(file, egg, "span")? * scale;
        h.hypot(w)
    } else if let Some(rect) = child(pipe, "RectPipe") {
        let h = required_f64(file, rect, "height")? * scale;
        let w = required_f64(file, rect, "width")? * scale;
        h.hypot(w)
    } else {
        return Err(error(
            file,
            pipe,
            "no CircPipe, EggPipe or RectPipe: the pipe's size is unknown",
        ));
    };
    if !(d.is_finite() && d > 0.0) {
        return Err(error(
            file,
            pipe,
            &format!("section size {d} m is not positive"),
        ));
    }
    Ok(d)
}

/// The invert (m) of `pipe` at one end: the structure's `Invert` for it, else the pipe's own
/// `elevStart`/`elevEnd`.
fn invert_at(
    file: &str,
    pipe: Node,
    pipe_name: &str,
    structure: &Structure,
    own_attribute: &str,
    units: &Units,
) -> Result<f64, LandXmlError> {
    if let Some(&elev) = structure.inverts.get(pipe_name) {
        return Ok(elev);
    }
    match attr_f64(file, pipe, own_attribute)? {
        Some(elev) => Ok(elev * units.linear_m),
        None => Err(error(
            file,
            pipe,
            &format!(
                "Pipe {pipe_name:?}: no Invert refPipe={pipe_name:?} at its structure and no \
                 {own_attribute}: its depth is unknown"
            ),
        )),
    }
}

fn structure_of<'s, 'a>(
    file: &str,
    pipe: Node,
    attribute: &str,
    structures: &'s HashMap<&'a str, Structure<'a>>,
) -> Result<&'s Structure<'a>, LandXmlError> {
    let name = pipe
        .attribute(attribute)
        .ok_or_else(|| error(file, pipe, &format!("missing attribute {attribute}")))?;
    structures.get(name).ok_or_else(|| {
        error(
            file,
            pipe,
            &format!("{attribute} {name:?} names no Struct of this PipeNetwork"),
        )
    })
}

fn read_pipe(
    file: &str,
    pipe: Node,
    network_name: &str,
    kind: UtilityKind,
    structures: &HashMap<&str, Structure>,
    units: &Units,
) -> Result<Utility, LandXmlError> {
    // read_network checked that every pipe has a name.
    let name = pipe.attribute("name").unwrap_or_default();
    let start = structure_of(file, pipe, "refStart", structures)?;
    let end = structure_of(file, pipe, "refEnd", structures)?;
    let diameter = section_diameter(file, pipe, units)?;
    let z_start = invert_at(file, pipe, name, start, "elevStart", units)? + diameter / 2.0;
    let z_end = invert_at(file, pipe, name, end, "elevEnd", units)? + diameter / 2.0;
    let centreline = vec![
        Point3::new(start.x, start.y, z_start),
        Point3::new(end.x, end.y, z_end),
    ];
    if (centreline[1] - centreline[0]).norm() == 0.0 {
        return Err(error(file, pipe, &format!("Pipe {name:?} has no length")));
    }
    let source = Source {
        file: file.to_string(),
        element: format!(
            "PipeNetwork {network_name:?} / Pipe {name:?} (line {})",
            line_of(pipe)
        ),
    };
    Ok(Utility::new(name, kind, centreline, diameter, source))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latin1_is_decoded_and_utf8_kept() {
        assert_eq!(decode_text(b"Hulevesiviem\xe4ri"), "Hulevesiviemäri");
        assert_eq!(decode_text("Hulevesiviemäri".as_bytes()), "Hulevesiviemäri");
    }

    #[test]
    fn a_pipe_naming_no_structure_is_refused_at_its_line() {
        let text = "<LandXML><Units><Metric linearUnit=\"meter\"/></Units>\n<PipeNetworks>\
            <PipeNetwork pipeNetType=\"water\"><Structs/>\n<Pipes><Pipe name=\"1\" refStart=\"a\" \
            refEnd=\"b\"><CircPipe diameter=\"0.1\"/></Pipe></Pipes></PipeNetwork></PipeNetworks>\
            </LandXML>";
        let e = parse_pipe_networks("w.xml", text).expect_err("dangling");
        assert_eq!((e.line, e.element.as_str()), (3, "Pipe"));
        assert!(e.message.contains("refStart \"a\""), "{e}");
    }
}
