//! What every LandXML reader of the crate shares: parsing the document (roxmltree), finding
//! elements whatever their namespace (LandXML 1.2's, Inframodel's, none), the `Units` element,
//! numbers and "northing easting elevation" points converted to the project frame, and errors
//! that name the file, the line and the element.
//!
//! Project frame (DESIGN.md): X east, Y north, Z up, metres. LandXML writes points as
//! "northing easting [elevation]" in the file's linear unit: `N E Z` becomes `(E, N, Z) · unit`.

use std::fmt;

use nalgebra::{Point2, Point3};
use roxmltree::{Document, Node};

/// Metres per US survey foot (1200/3937 m exactly, by its definition).
pub const US_SURVEY_FOOT_M: f64 = 1200.0 / 3937.0;
/// Metres per international foot.
pub const FOOT_M: f64 = 0.3048;

/// A LandXML error: the file, the line (1-based; 0 when unknown), the element, what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct LandXmlError {
    pub file: String,
    pub line: u32,
    pub element: String,
    pub message: String,
}

impl fmt::Display for LandXmlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line > 0 {
            write!(
                f,
                "{}:{}: <{}>: {}",
                self.file, self.line, self.element, self.message
            )
        } else {
            write!(f, "{}: <{}>: {}", self.file, self.element, self.message)
        }
    }
}

/// An angle unit of `angularUnit` / `directionUnit`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AngleUnit {
    Radians,
    Grads,
    DecimalDegrees,
    /// "decimal dd.mm.ss": degrees, minutes and seconds packed in one decimal number.
    DegreesMinutesSeconds,
}

impl AngleUnit {
    fn parse(s: &str) -> Option<Self> {
        match s {
            "radians" => Some(AngleUnit::Radians),
            "grads" | "gradians" => Some(AngleUnit::Grads),
            "decimal degrees" => Some(AngleUnit::DecimalDegrees),
            "decimal dd.mm.ss" => Some(AngleUnit::DegreesMinutesSeconds),
            _ => None,
        }
    }

    /// The angle `value` in this unit, in radians.
    pub fn to_radians(self, value: f64) -> f64 {
        match self {
            AngleUnit::Radians => value,
            AngleUnit::Grads => value * std::f64::consts::PI / 200.0,
            AngleUnit::DecimalDegrees => value.to_radians(),
            AngleUnit::DegreesMinutesSeconds => {
                let sign = value.signum();
                let v = value.abs();
                let degrees = v.trunc();
                let minutes = ((v - degrees) * 100.0).trunc();
                let seconds = ((v - degrees) * 100.0 - minutes) * 100.0;
                (sign * (degrees + minutes / 60.0 + seconds / 3600.0)).to_radians()
            }
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            AngleUnit::Radians => "radians",
            AngleUnit::Grads => "grads",
            AngleUnit::DecimalDegrees => "decimal degrees",
            AngleUnit::DegreesMinutesSeconds => "decimal dd.mm.ss",
        }
    }
}

/// The file's `Units`: how to turn its numbers into metres and radians.
#[derive(Debug, Clone, PartialEq)]
pub struct Units {
    /// "Metric" or "Imperial", as the file says.
    pub system: String,
    /// The `linearUnit` as written, and metres per unit.
    pub linear_name: String,
    pub linear_m: f64,
    /// The `diameterUnit` as written (defaults to the linear unit), and metres per unit.
    pub diameter_name: String,
    pub diameter_m: f64,
    pub angular: AngleUnit,
    pub direction: AngleUnit,
}

fn length_unit(name: &str) -> Option<f64> {
    match name {
        "meter" | "metre" => Some(1.0),
        "millimeter" | "millimetre" => Some(1e-3),
        "centimeter" | "centimetre" => Some(1e-2),
        "kilometer" | "kilometre" => Some(1e3),
        "foot" | "feet" => Some(FOOT_M),
        "USSurveyFoot" => Some(US_SURVEY_FOOT_M),
        "inch" => Some(0.0254),
        _ => None,
    }
}

impl Units {
    /// Reads `LandXML/Units/(Metric|Imperial)`. A file without `Units` is refused: guessing the
    /// unit of a design is how a trench ends up dug in feet.
    pub fn of(file: &str, doc: &Document) -> Result<Units, LandXmlError> {
        let root = doc.root_element();
        let units = child(root, "Units")
            .ok_or_else(|| error(file, root, "no <Units>: the file's linear unit is unknown"))?;
        let system = units.children().find(|n| n.is_element()).ok_or_else(|| {
            error(
                file,
                units,
                "expected <Metric> or <Imperial> inside <Units>",
            )
        })?;
        let system_name = system.tag_name().name().to_string();
        if system_name != "Metric" && system_name != "Imperial" {
            return Err(error(
                file,
                system,
                &format!("expected <Metric> or <Imperial>, found <{system_name}>"),
            ));
        }
        let linear_name = system
            .attribute("linearUnit")
            .ok_or_else(|| error(file, system, "missing linearUnit"))?
            .to_string();
        let linear_m = length_unit(&linear_name).ok_or_else(|| {
            error(
                file,
                system,
                &format!(
                    "linearUnit {linear_name:?} is not a unit digsight knows (meter, millimeter, \
                     centimeter, kilometer, foot, USSurveyFoot, inch)"
                ),
            )
        })?;
        let diameter_name = system
            .attribute("diameterUnit")
            .unwrap_or(&linear_name)
            .to_string();
        let diameter_m = length_unit(&diameter_name).ok_or_else(|| {
            error(
                file,
                system,
                &format!("diameterUnit {diameter_name:?} is not a unit digsight knows"),
            )
        })?;
        let angle = |attribute: &str| -> Result<AngleUnit, LandXmlError> {
            match system.attribute(attribute) {
                None => Ok(AngleUnit::Radians),
                Some(s) => AngleUnit::parse(s).ok_or_else(|| {
                    error(
                        file,
                        system,
                        &format!(
                            "{attribute} {s:?}: expected radians, grads, decimal degrees or \
                             decimal dd.mm.ss"
                        ),
                    )
                }),
            }
        };
        Ok(Units {
            system: system_name,
            linear_name,
            linear_m,
            diameter_name,
            diameter_m,
            angular: angle("angularUnit")?,
            direction: angle("directionUnit")?,
        })
    }
}

/// Parses a LandXML text. A file that is not XML is refused with the parser's line and column.
pub fn parse<'a>(file: &str, text: &'a str) -> Result<Document<'a>, LandXmlError> {
    let doc = Document::parse_with_options(
        text,
        roxmltree::ParsingOptions {
            allow_dtd: true,
            ..Default::default()
        },
    )
    .map_err(|e| LandXmlError {
        file: file.into(),
        line: e.pos().row,
        element: "?".into(),
        message: format!("not well-formed XML: {e}"),
    })?;
    let root = doc.root_element();
    if root.tag_name().name() != "LandXML" {
        return Err(error(
            file,
            root,
            &format!(
                "the root element is <{}>, not <LandXML>",
                root.tag_name().name()
            ),
        ));
    }
    Ok(doc)
}

/// The 1-based line a node starts on.
pub fn line_of(node: Node) -> u32 {
    node.document().text_pos_at(node.range().start).row
}

/// An error at `node`.
pub fn error(file: &str, node: Node, message: &str) -> LandXmlError {
    LandXmlError {
        file: file.into(),
        line: line_of(node),
        element: node.tag_name().name().into(),
        message: message.into(),
    }
}

/// The first child element with this local name (any namespace).
pub fn child<'a, 'input>(node: Node<'a, 'input>, name: &str) -> Option<Node<'a, 'input>> {
    node.children()
        .find(|n| n.is_element() && n.tag_name().name() == name)
}

/// Every child element with this local name (any namespace).
pub fn children<'a, 'input>(
    node: Node<'a, 'input>,
    name: &'a str,
) -> impl Iterator<Item = Node<'a, 'input>> + 'a {
    node.children()
        .filter(move |n| n.is_element() && n.tag_name().name() == name)
}

/// Every descendant element with this local name (any namespace), in document order.
pub fn descendants<'a, 'input>(
    node: Node<'a, 'input>,
    name: &'a str,
) -> impl Iterator<Item = Node<'a, 'input>> + 'a {
    node.descendants()
        .filter(move |n| n.is_element() && n.tag_name().name() == name)
}

/// A numeric attribute, None if absent; "INF" is infinity (spiral radii).
pub fn attr_f64(file: &str, node: Node, name: &str) -> Result<Option<f64>, LandXmlError> {
    let Some(text) = node.attribute(name) else {
        return Ok(None);
    };
    parse_number(text.trim()).map(Some).ok_or_else(|| {
        error(
            file,
            node,
            &format!("attribute {name}={text:?} is not a number"),
        )
    })
}

/// A numeric attribute that must be there.
pub fn required_f64(file: &str, node: Node, name: &str) -> Result<f64, LandXmlError> {
    attr_f64(file, node, name)?
        .ok_or_else(|| error(file, node, &format!("missing attribute {name}")))
}

fn parse_number(s: &str) -> Option<f64> {
    match s {
        "INF" | "inf" | "Infinity" => Some(f64::INFINITY),
        "-INF" | "-inf" | "-Infinity" => Some(f64::NEG_INFINITY),
        // LandXML writes "0." and "1.e-3" as C's printf does; Rust's parser takes both.
        _ => s.parse::<f64>().ok(),
    }
}

/// The whitespace-separated numbers of an element's text.
pub fn numbers(file: &str, node: Node) -> Result<Vec<f64>, LandXmlError> {
    node.text()
        .unwrap_or("")
        .split_whitespace()
        .map(|t| {
            parse_number(t)
                .filter(|v| v.is_finite())
                .ok_or_else(|| error(file, node, &format!("{t:?} is not a finite number")))
        })
        .collect()
}

/// A point element's text, "northing easting elevation", in the project frame (m). Exactly
/// three numbers.
pub fn point3(file: &str, node: Node, units: &Units) -> Result<Point3<f64>, LandXmlError> {
    let v = numbers(file, node)?;
    if v.len() != 3 {
        return Err(error(
            file,
            node,
            &format!(
                "expected 3 numbers (northing easting elevation), found {}",
                v.len()
            ),
        ));
    }
    let s = units.linear_m;
    Ok(Point3::new(v[1] * s, v[0] * s, v[2] * s))
}

/// A plan point, "northing easting" (an elevation, if written, is returned too): the project
/// frame's (x, y) in metres and the elevation in metres if there is one.
pub fn point2(
    file: &str,
    node: Node,
    units: &Units,
) -> Result<(Point2<f64>, Option<f64>), LandXmlError> {
    let v = numbers(file, node)?;
    let s = units.linear_m;
    match v.len() {
        2 => Ok((Point2::new(v[1] * s, v[0] * s), None)),
        3 => Ok((Point2::new(v[1] * s, v[0] * s), Some(v[2] * s))),
        n => Err(error(
            file,
            node,
            &format!("expected 2 or 3 numbers (northing easting [elevation]), found {n}"),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const METRIC: &str = r#"<?xml version="1.0"?>
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2">
  <Units><Metric linearUnit="meter" diameterUnit="millimeter" angularUnit="grads" directionUnit="decimal degrees"/></Units>
  <P>6399000.5 148000.25 12.5</P>
  <Q>6399000.5 148000.25 12.5 4</Q>
</LandXML>"#;

    #[test]
    fn units_and_points_in_the_project_frame() {
        let doc = parse("a.xml", METRIC).unwrap();
        let units = Units::of("a.xml", &doc).unwrap();
        assert_eq!(units.linear_m, 1.0);
        assert_eq!(units.diameter_m, 1e-3);
        assert_eq!(units.angular, AngleUnit::Grads);
        assert!((units.direction.to_radians(90.0) - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        let p = point3("a.xml", child(doc.root_element(), "P").unwrap(), &units).unwrap();
        assert_eq!(p, Point3::new(148000.25, 6399000.5, 12.5), "N E Z → E N Z");
        let e = point3("a.xml", child(doc.root_element(), "Q").unwrap(), &units).unwrap_err();
        assert_eq!(e.line, 5);
        assert!(
            e.to_string()
                .starts_with("a.xml:5: <Q>: expected 3 numbers"),
            "{e}"
        );
    }

    #[test]
    fn imperial_feet_and_dms() {
        let text = r#"<LandXML><Units><Imperial linearUnit="USSurveyFoot" angularUnit="decimal dd.mm.ss"/></Units></LandXML>"#;
        let doc = parse("b.xml", text).unwrap();
        let units = Units::of("b.xml", &doc).unwrap();
        assert_eq!(units.linear_m, US_SURVEY_FOOT_M);
        assert_eq!(units.diameter_name, "USSurveyFoot");
        let r = units.angular.to_radians(10.3030);
        assert!((r - (10.0 + 30.0 / 60.0 + 30.0 / 3600.0f64).to_radians()).abs() < 1e-9);
    }

    #[test]
    fn bad_documents_are_refused_with_their_place() {
        let cases = [
            ("<LandXML><Units>", "not well-formed"),
            ("<Other/>", "not <LandXML>"),
            ("<LandXML/>", "no <Units>"),
            (
                "<LandXML><Units><Metric/></Units></LandXML>",
                "missing linearUnit",
            ),
            (
                "<LandXML><Units><Metric linearUnit=\"furlong\"/></Units></LandXML>",
                "furlong",
            ),
            (
                "<LandXML><Units><Metric linearUnit=\"meter\" angularUnit=\"turns\"/></Units></LandXML>",
                "angularUnit",
            ),
        ];
        for (text, expected) in cases {
            let e = parse("c.xml", text).and_then(|d| Units::of("c.xml", &d).map(|_| ()));
            let e = e.unwrap_err().to_string();
            assert!(e.contains("c.xml") && e.contains(expected), "{e}");
        }
    }
}
