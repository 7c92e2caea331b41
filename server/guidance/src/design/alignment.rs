//! Horizontal alignment: a chain of lines and circular arcs in the project frame (X east,
//! Y north, metres), stationed from `sta_start` along its length.
//!
//! Conventions:
//! - Heading: the direction of increasing station, radians counter-clockwise from east (+X).
//! - Offset: signed distance from the chain, **positive to the left** of the direction of
//!   increasing station (looking up-station), negative to the right.
//!
//! Stations come from the geometry (cumulative element lengths), not from each element's
//! `staStart` attribute: a chain whose written stations disagree with its lengths still
//! answers consistently.

use std::f64::consts::TAU;

use super::MAX_SAMPLES_PER_SPAN;
use nalgebra::{Point2, Vector2};

/// How far (m) a point may project beyond either end of the chain and still get a station:
/// the bucket reaching a few centimetres past the last station is still on the design.
pub const END_TOLERANCE_M: f64 = 0.05;

/// One element of the chain.
#[derive(Debug, Clone, PartialEq)]
pub enum Element {
    Line {
        start: Point2<f64>,
        end: Point2<f64>,
    },
    /// A circular arc from `start` to `end` about `centre`; `sweep` is the signed angle swept
    /// (rad, > 0 counter-clockwise), so its length is `radius · |sweep|`.
    Arc {
        start: Point2<f64>,
        end: Point2<f64>,
        centre: Point2<f64>,
        radius: f64,
        sweep: f64,
    },
}

impl Element {
    /// A circular arc; `ccw` is the turning sense seen from above (LandXML `rot="ccw"`).
    /// The radius is the mean of the start and end radii; the caller checks their agreement.
    pub fn arc(start: Point2<f64>, end: Point2<f64>, centre: Point2<f64>, ccw: bool) -> Element {
        let a0 = angle_of(start - centre);
        let a1 = angle_of(end - centre);
        let ccw_sweep = (a1 - a0).rem_euclid(TAU);
        let sweep = if ccw {
            ccw_sweep
        } else {
            -((a0 - a1).rem_euclid(TAU))
        };
        let radius = 0.5 * ((start - centre).norm() + (end - centre).norm());
        Element::Arc {
            start,
            end,
            centre,
            radius,
            sweep,
        }
    }

    pub fn length(&self) -> f64 {
        match self {
            Element::Line { start, end } => (end - start).norm(),
            Element::Arc { radius, sweep, .. } => radius * sweep.abs(),
        }
    }

    pub fn start(&self) -> Point2<f64> {
        match self {
            Element::Line { start, .. } | Element::Arc { start, .. } => *start,
        }
    }

    pub fn end(&self) -> Point2<f64> {
        match self {
            Element::Line { end, .. } | Element::Arc { end, .. } => *end,
        }
    }

    pub fn kind(&self) -> &'static str {
        match self {
            Element::Line { .. } => "Line",
            Element::Arc { .. } => "Curve",
        }
    }

    /// The point and heading at distance `s` (0 ≤ s ≤ length) from the element's start.
    pub fn point_at(&self, s: f64) -> (Point2<f64>, f64) {
        match self {
            Element::Line { start, end } => {
                let d = end - start;
                let u = d / d.norm().max(f64::MIN_POSITIVE);
                (start + u * s, angle_of(d))
            }
            Element::Arc {
                start,
                centre,
                radius,
                sweep,
                ..
            } => {
                let dir = sweep.signum();
                let a = angle_of(start - centre) + dir * s / radius;
                let p = centre + Vector2::new(a.cos(), a.sin()) * *radius;
                // The tangent is the radius turned a quarter in the sense of travel.
                (p, a + dir * std::f64::consts::FRAC_PI_2)
            }
        }
    }

    /// The nearest point of the element to `p`: (distance along from its start, distance).
    fn project(&self, p: Point2<f64>) -> (f64, f64) {
        match self {
            Element::Line { start, end } => {
                let d = end - start;
                let len = d.norm();
                if len == 0.0 {
                    return (0.0, (p - start).norm());
                }
                let s = ((p - start).dot(&d) / len).clamp(0.0, len);
                (s, (p - (start + d * (s / len))).norm())
            }
            Element::Arc {
                start,
                end,
                centre,
                radius,
                sweep,
            } => {
                let dir = sweep.signum();
                let delta =
                    (dir * (angle_of(p - centre) - angle_of(start - centre))).rem_euclid(TAU);
                if delta <= sweep.abs() {
                    return (radius * delta, ((p - centre).norm() - radius).abs());
                }
                // Off the arc's angular range: the nearer end.
                let (ds, de) = ((p - start).norm(), (p - end).norm());
                if ds <= de {
                    (0.0, ds)
                } else {
                    (self.length(), de)
                }
            }
        }
    }
}

/// Angle of a vector, counter-clockwise from +X.
fn angle_of(v: Vector2<f64>) -> f64 {
    v.y.atan2(v.x)
}

/// Where a plan point lies relative to the alignment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StationOffset {
    pub station: f64,
    /// + left of the direction of increasing station, − right (m).
    pub offset: f64,
    /// Index of the element the point projects onto.
    pub element: usize,
}

/// A stationed chain of elements.
#[derive(Debug, Clone, PartialEq)]
pub struct Alignment {
    pub name: String,
    pub sta_start: f64,
    elements: Vec<Element>,
    /// Station of each element's start.
    starts: Vec<f64>,
    length: f64,
    /// Kept as accumulated (not `sta_start + length`) so an end projection, computed the
    /// same way, compares equal to it.
    sta_end: f64,
}

impl Alignment {
    /// A chain from its elements (at least one). Returns None for an empty chain.
    pub fn new(name: &str, sta_start: f64, elements: Vec<Element>) -> Option<Alignment> {
        if elements.is_empty() {
            return None;
        }
        let mut starts = Vec::with_capacity(elements.len());
        let mut s = sta_start;
        for e in &elements {
            starts.push(s);
            s += e.length();
        }
        Some(Alignment {
            name: name.into(),
            sta_start,
            elements,
            starts,
            length: s - sta_start,
            sta_end: s,
        })
    }

    /// A chain of straight lines through a polyline (≥ 2 points; None otherwise).
    pub fn polyline(name: &str, sta_start: f64, points: &[Point2<f64>]) -> Option<Alignment> {
        let elements = points
            .windows(2)
            .map(|w| Element::Line {
                start: w[0],
                end: w[1],
            })
            .collect();
        Alignment::new(name, sta_start, elements)
    }

    pub fn elements(&self) -> &[Element] {
        &self.elements
    }

    pub fn length(&self) -> f64 {
        self.length
    }

    pub fn sta_end(&self) -> f64 {
        self.sta_end
    }

    /// Point and heading (rad ccw from east) at a station; None outside the station range.
    pub fn point_at(&self, station: f64) -> Option<(Point2<f64>, f64)> {
        if !(self.sta_start..=self.sta_end()).contains(&station) {
            return None;
        }
        let i = self.starts.partition_point(|&s| s <= station).max(1) - 1;
        let e = &self.elements[i];
        Some(e.point_at((station - self.starts[i]).min(e.length())))
    }

    /// The nearest projection of `p` onto the chain, with its signed offset (+ left). None if
    /// the point projects before the start or past the end by more than [`END_TOLERANCE_M`].
    pub fn station_offset(&self, p: Point2<f64>) -> Option<StationOffset> {
        let mut best: Option<(f64, StationOffset)> = None;
        for (i, e) in self.elements.iter().enumerate() {
            let (s, distance) = e.project(p);
            let (foot, heading) = e.point_at(s);
            let candidate = StationOffset {
                station: self.starts[i] + s,
                offset: signed_offset(foot, heading, p, distance),
                element: i,
            };
            if best.is_none_or(|(d, _)| distance < d) {
                best = Some((distance, candidate));
            }
        }
        let (_, so) = best?;
        self.beyond_ends(p, so)
    }

    /// A projection clamped to an end is re-measured along the end tangent: near the end it
    /// gets a station slightly outside the range, far beyond it none.
    fn beyond_ends(&self, p: Point2<f64>, so: StationOffset) -> Option<StationOffset> {
        let ends = [(self.sta_start, -1.0), (self.sta_end(), 1.0)];
        for (station, outward) in ends {
            if (so.station - station).abs() > 1e-9 * (1.0 + station.abs()) {
                continue;
            }
            let Some((foot, heading)) = self.point_at(station) else {
                continue;
            };
            let t = Vector2::new(heading.cos(), heading.sin());
            let along = (p - foot).dot(&t);
            if along * outward > 0.0 {
                if along.abs() > END_TOLERANCE_M {
                    return None;
                }
                let left = Vector2::new(-t.y, t.x);
                return Some(StationOffset {
                    station: station + along,
                    offset: (p - foot).dot(&left),
                    element: so.element,
                });
            }
        }
        Some(so)
    }

    /// Points every ≤ `step` m (and at every element boundary): (station, point); an element
    /// longer than [`super::MAX_SAMPLES_PER_SPAN`] steps is sampled that many times, more coarsely.
    pub fn sample(&self, step: f64) -> Vec<(f64, Point2<f64>)> {
        let mut out = Vec::new();
        for (i, e) in self.elements.iter().enumerate() {
            let n = (e.length() / step)
                .ceil()
                .max(1.0)
                .min(MAX_SAMPLES_PER_SPAN as f64) as usize;
            for k in 0..n {
                let s = e.length() * k as f64 / n as f64;
                out.push((self.starts[i] + s, e.point_at(s).0));
            }
        }
        if let Some(last) = self.elements.last() {
            out.push((self.sta_end(), last.end()));
        }
        out
    }
}

/// The offset of `p` from its foot on the chain: + left of the heading. `distance` keeps the
/// exact magnitude; the cross product gives only the side (a point off the end of an arc's
/// angular range is not perpendicular to the tangent).
fn signed_offset(foot: Point2<f64>, heading: f64, p: Point2<f64>, distance: f64) -> f64 {
    let t = Vector2::new(heading.cos(), heading.sin());
    let d = p - foot;
    let side = t.x * d.y - t.y * d.x;
    if side >= 0.0 { distance } else { -distance }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quarter() -> Alignment {
        // Line (0,0)→(10,0), then a ccw quarter circle of radius 10 about (10,10) to (20,10).
        let arc = Element::arc(
            Point2::new(10.0, 0.0),
            Point2::new(20.0, 10.0),
            Point2::new(10.0, 10.0),
            true,
        );
        let line = Element::Line {
            start: Point2::new(0.0, 0.0),
            end: Point2::new(10.0, 0.0),
        };
        Alignment::new("q", 100.0, vec![line, arc]).unwrap()
    }

    #[test]
    fn stations_offsets_on_line_and_arc() {
        let a = quarter();
        let l = 10.0 + 10.0 * std::f64::consts::FRAC_PI_2;
        assert!((a.length() - l).abs() < 1e-12);
        let so = a.station_offset(Point2::new(5.0, 1.0)).unwrap();
        assert!((so.station - 105.0).abs() < 1e-12 && (so.offset - 1.0).abs() < 1e-12);
        // 45° along the arc, 2 m outside it (right of travel for a left turn).
        let c = Point2::new(10.0, 10.0);
        let p = c + Vector2::new(1.0, -1.0).normalize() * 12.0;
        let so = a.station_offset(p).unwrap();
        assert!((so.station - (110.0 + 10.0 * std::f64::consts::FRAC_PI_4)).abs() < 1e-9);
        assert!((so.offset + 2.0).abs() < 1e-9, "{so:?}");
        let (q, h) = a
            .point_at(110.0 + 10.0 * std::f64::consts::FRAC_PI_2)
            .unwrap();
        assert!((q - Point2::new(20.0, 10.0)).norm() < 1e-9);
        assert!((h - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert!(a.station_offset(Point2::new(-1.0, 0.0)).is_none());
        let near = a.station_offset(Point2::new(-0.02, 0.3)).unwrap();
        assert!((near.station - 99.98).abs() < 1e-12 && (near.offset - 0.3).abs() < 1e-12);
    }

    #[test]
    fn clockwise_arc_sweeps_negative() {
        let e = Element::arc(
            Point2::new(0.0, 0.0),
            Point2::new(10.0, -10.0),
            Point2::new(0.0, -10.0),
            false,
        );
        let Element::Arc { sweep, .. } = e else {
            panic!()
        };
        assert!((sweep + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }
}
