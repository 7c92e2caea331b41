//! Utilities from GeoJSON: a `FeatureCollection` (or one `Feature`) of `LineString` and
//! `MultiLineString` features.
//!
//! Coordinates are `[x, y, z]` in the **project frame**, metres: GeoJSON's order, easting then
//! northing, is the project frame's x then y (not LandXML's "northing easting"). A fourth number
//! (a measure) is ignored. `z` is the pipe's **axis** unless `z_reference` says otherwise. A
//! position without z is refused: a utility needs its depth.
//!
//! | property | | meaning |
//! |---|---|---|
//! | `type` | required | utility kind: gas, water, sewer/sanitary, storm, electric/power, telecom, unknown |
//! | `diameter_m` | one of the two | outside diameter, metres |
//! | `diameter` + `diameter_unit` | | diameter in m, cm, mm, in or ft |
//! | `name` | optional | label; defaults to "feature N" |
//! | `required_clearance_m` | optional | overrides the kind's default required clearance |
//! | `z_reference` | optional | "axis" (default), "invert" (inside bottom: axis = z + d/2) or "top" (axis = z − d/2) |
//!
//! A `MultiLineString` gives one utility per line, named "name [k]".

use std::fmt;

use nalgebra::Point3;
use serde_json::{Map, Value};

use super::utility::{Source, Utility, UtilityKind};

/// A GeoJSON error: the file, the feature (0-based index and its name, when known), what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct GeoJsonError {
    pub file: String,
    pub feature: Option<usize>,
    pub feature_name: Option<String>,
    pub message: String,
}

impl fmt::Display for GeoJsonError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if let Some(i) = self.feature {
            write!(f, ": feature {i}")?;
        }
        if let Some(name) = &self.feature_name {
            write!(f, " ({name:?})")?;
        }
        write!(f, ": {}", self.message)
    }
}

/// Where errors of one feature point to.
struct Context<'a> {
    file: &'a str,
    index: usize,
    name: Option<String>,
}

impl Context<'_> {
    fn error(&self, message: impl Into<String>) -> GeoJsonError {
        GeoJsonError {
            file: self.file.to_string(),
            feature: Some(self.index),
            feature_name: self.name.clone(),
            message: message.into(),
        }
    }
}

fn file_error(file: &str, message: impl Into<String>) -> GeoJsonError {
    GeoJsonError {
        file: file.to_string(),
        feature: None,
        feature_name: None,
        message: message.into(),
    }
}

/// The utilities of a GeoJSON text.
pub fn parse_geojson(file: &str, text: &str) -> Result<Vec<Utility>, GeoJsonError> {
    let root: Value = serde_json::from_str(text)
        .map_err(|e| file_error(file, format!("not JSON (line {}): {e}", e.line())))?;
    let features = match root.get("type").and_then(Value::as_str) {
        Some("FeatureCollection") => root
            .get("features")
            .and_then(Value::as_array)
            .ok_or_else(|| file_error(file, "a FeatureCollection without a \"features\" array"))?
            .iter()
            .collect::<Vec<_>>(),
        Some("Feature") => vec![&root],
        other => {
            return Err(file_error(
                file,
                format!("expected a FeatureCollection or a Feature, found type {other:?}"),
            ));
        }
    };
    let mut utilities = Vec::new();
    for (index, feature) in features.into_iter().enumerate() {
        utilities.extend(read_feature(file, index, feature)?);
    }
    Ok(utilities)
}

/// Where `z` is on the pipe's section.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ZReference {
    Axis,
    Invert,
    Top,
}

impl ZReference {
    /// The axis elevation from a z at this reference.
    fn axis(self, z: f64, diameter: f64) -> f64 {
        match self {
            ZReference::Axis => z,
            ZReference::Invert => z + diameter / 2.0,
            ZReference::Top => z - diameter / 2.0,
        }
    }
}

fn read_feature(file: &str, index: usize, feature: &Value) -> Result<Vec<Utility>, GeoJsonError> {
    let mut cx = Context {
        file,
        index,
        name: None,
    };
    let empty = Map::new();
    let props = match feature.get("properties") {
        Some(Value::Object(m)) => m,
        None | Some(Value::Null) => &empty,
        Some(_) => return Err(cx.error("\"properties\" is not an object")),
    };
    cx.name = match props.get("name") {
        None | Some(Value::Null) => None,
        Some(Value::String(s)) => Some(s.clone()),
        Some(v) => Some(v.to_string()),
    };
    let kind = read_kind(&cx, props)?;
    let diameter = read_diameter(&cx, props)?;
    let z_reference = read_z_reference(&cx, props)?;
    let required = match props.get("required_clearance_m") {
        None | Some(Value::Null) => kind.default_required_clearance_m(),
        Some(v) => non_negative(&cx, "required_clearance_m", v)?,
    };
    let lines = read_lines(&cx, feature, diameter, z_reference)?;
    let base = cx
        .name
        .clone()
        .unwrap_or_else(|| format!("feature {index}"));
    let multi = lines.len() > 1;
    Ok(lines
        .into_iter()
        .enumerate()
        .map(|(k, centreline)| {
            let (name, element) = if multi {
                (format!("{base} [{k}]"), format!("feature {index} line {k}"))
            } else {
                (base.clone(), format!("feature {index}"))
            };
            let source = Source {
                file: file.to_string(),
                element,
            };
            let mut utility = Utility::new(name, kind, centreline, diameter, source);
            utility.required_clearance_m = required;
            utility
        })
        .collect())
}

fn read_kind(cx: &Context, props: &Map<String, Value>) -> Result<UtilityKind, GeoJsonError> {
    let word = props
        .get("type")
        .and_then(Value::as_str)
        .ok_or_else(|| cx.error(format!("no \"type\" property ({})", UtilityKind::names())))?;
    UtilityKind::parse(word).ok_or_else(|| {
        cx.error(format!(
            "type {word:?} is not a utility kind digsight knows ({})",
            UtilityKind::names()
        ))
    })
}

fn non_negative(cx: &Context, field: &str, v: &Value) -> Result<f64, GeoJsonError> {
    v.as_f64()
        .filter(|x| x.is_finite() && *x >= 0.0)
        .ok_or_else(|| cx.error(format!("{field} = {v} is not a non-negative number")))
}

fn positive(cx: &Context, field: &str, v: &Value) -> Result<f64, GeoJsonError> {
    v.as_f64()
        .filter(|x| x.is_finite() && *x > 0.0)
        .ok_or_else(|| cx.error(format!("{field} = {v} is not a positive number")))
}

fn read_diameter(cx: &Context, props: &Map<String, Value>) -> Result<f64, GeoJsonError> {
    if let Some(v) = props.get("diameter_m") {
        return positive(cx, "diameter_m", v);
    }
    let Some(v) = props.get("diameter") else {
        return Err(cx.error(
            "missing diameter: give \"diameter_m\" (or \"diameter\" and \"diameter_unit\")",
        ));
    };
    let value = positive(cx, "diameter", v)?;
    let unit = props
        .get("diameter_unit")
        .and_then(Value::as_str)
        .ok_or_else(|| cx.error("\"diameter\" without \"diameter_unit\" (m, cm, mm, in, ft)"))?;
    let scale = match unit {
        "m" => 1.0,
        "cm" => 1e-2,
        "mm" => 1e-3,
        "in" => 0.0254,
        "ft" => 0.3048,
        _ => {
            return Err(cx.error(format!(
                "diameter_unit {unit:?}: expected m, cm, mm, in or ft"
            )));
        }
    };
    Ok(value * scale)
}

fn read_z_reference(cx: &Context, props: &Map<String, Value>) -> Result<ZReference, GeoJsonError> {
    match props.get("z_reference") {
        None | Some(Value::Null) => Ok(ZReference::Axis),
        Some(v) => match v.as_str() {
            Some("axis") => Ok(ZReference::Axis),
            Some("invert") => Ok(ZReference::Invert),
            Some("top") => Ok(ZReference::Top),
            _ => Err(cx.error(format!(
                "z_reference = {v}: expected \"axis\", \"invert\" or \"top\""
            ))),
        },
    }
}

/// The feature's lines as pipe axes.
fn read_lines(
    cx: &Context,
    feature: &Value,
    diameter: f64,
    z_reference: ZReference,
) -> Result<Vec<Vec<Point3<f64>>>, GeoJsonError> {
    let geometry = feature
        .get("geometry")
        .filter(|g| !g.is_null())
        .ok_or_else(|| cx.error("no geometry"))?;
    let coordinates = geometry
        .get("coordinates")
        .and_then(Value::as_array)
        .ok_or_else(|| cx.error("geometry without a \"coordinates\" array"))?;
    let line = |positions: &[Value]| read_line(cx, positions, diameter, z_reference);
    match geometry.get("type").and_then(Value::as_str) {
        Some("LineString") => Ok(vec![line(coordinates)?]),
        Some("MultiLineString") => coordinates
            .iter()
            .map(|l| {
                l.as_array()
                    .ok_or_else(|| cx.error("a MultiLineString part is not an array"))
                    .and_then(|p| line(p))
            })
            .collect(),
        other => Err(cx.error(format!(
            "geometry type {other:?}: a utility is a LineString or MultiLineString"
        ))),
    }
}

fn read_line(
    cx: &Context,
    positions: &[Value],
    diameter: f64,
    z_reference: ZReference,
) -> Result<Vec<Point3<f64>>, GeoJsonError> {
    if positions.len() < 2 {
        return Err(cx.error(format!(
            "a line needs at least 2 positions, found {}",
            positions.len()
        )));
    }
    positions
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let numbers: Vec<f64> = p
                .as_array()
                .map(|a| a.iter().filter_map(Value::as_f64).collect())
                .unwrap_or_default();
            let valid = p.as_array().is_some_and(|a| a.len() == numbers.len());
            if !valid || numbers.len() < 2 || numbers.iter().any(|v| !v.is_finite()) {
                return Err(cx.error(format!("position {i} = {p} is not an array of numbers")));
            }
            if numbers.len() == 2 {
                return Err(cx.error(format!(
                    "position {i} = {p} has no z: a utility needs its depth"
                )));
            }
            Ok(Point3::new(
                numbers[0],
                numbers[1],
                z_reference.axis(numbers[2], diameter),
            ))
        })
        .collect()
}
