//! Clearance between the bucket and a buried utility (DESIGN.md, "Conventions"):
//!
//! > clearance = distance from the bucket's reference points/envelope to the utility's surface
//! > **minus** the k·σ uncertainty buffer along that direction.
//!
//! The bucket is its three tooth points (left, centre, right), optionally a back (heel) point,
//! each with its 3×3 world covariance, and an **envelope**: the segments left–centre and
//! centre–right (the cutting edge) and, with a back point, left–back, centre–back and
//! right–back (the bucket's sides and spine), all swept by a sphere of `envelope_radius_m` (a
//! capsule around each segment; 0 for the bare edge). The utility is its axis polyline swept by
//! its radius. Distances between segments are exact (closest points of two segments).
//!
//! For each candidate pair (bucket point or segment × pipe segment):
//! - the closest points `b` (bucket) and `u` (axis), the axis distance `d = |u − b|`;
//! - the surface distance `d − pipe radius − envelope radius`;
//! - the approach direction `n = (u − b)/d`;
//! - σ along n of the bucket there: `sqrt(nᵀ P n)` at a point; along a segment at parameter s,
//!   `(1 − s)·σ_a + s·σ_b`. That is the σ of `(1 − s)a + s·b` when the two points' errors are
//!   fully correlated (a rigid bucket whose pose is uncertain) and an upper bound for any
//!   correlation (σ of a sum ≤ sum of σ), so the buffer is never too small;
//! - buffer = k·σ, clearance = surface distance − buffer.
//!
//! When the axis passes through the bucket point (d = 0) n is undefined; the largest σ of any
//! direction is used, which is the conservative choice. The candidate with the least clearance
//! is the utility's result (with equal covariances it is the geometrically closest pair).

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

use super::alarm::{AlarmLevel, AlarmThresholds};
use super::utility::{Utility, UtilityKind};

/// A bucket point in the project frame with its 3×3 world position covariance (m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BucketPoint {
    pub position: Point3<f64>,
    pub covariance: Matrix3<f64>,
}

impl BucketPoint {
    pub fn new(position: Point3<f64>, covariance: Matrix3<f64>) -> BucketPoint {
        BucketPoint {
            position,
            covariance,
        }
    }

    /// σ (m) of the position along the unit direction `n`: sqrt(nᵀ P n).
    pub fn sigma_along(&self, n: &Vector3<f64>) -> f64 {
        (n.dot(&(self.covariance * n))).max(0.0).sqrt()
    }

    /// The largest σ (m) in any direction: sqrt of P's largest eigenvalue.
    pub fn sigma_max(&self) -> f64 {
        let sym = 0.5 * (self.covariance + self.covariance.transpose());
        SymmetricEigen::new(sym).eigenvalues.max().max(0.0).sqrt()
    }
}

/// Which reference point of the bucket.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BucketRef {
    LeftTooth,
    CentreTooth,
    RightTooth,
    Back,
}

/// Where on the bucket the closest approach is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BucketPart {
    Point(BucketRef),
    /// On the envelope segment `from`–`to`, at `t` ∈ [0, 1] from `from`.
    Segment {
        from: BucketRef,
        to: BucketRef,
        t: f64,
    },
}

/// The bucket as clearance sees it: see the module's note on the envelope.
#[derive(Debug, Clone, PartialEq)]
pub struct BucketGeometry {
    /// Left, centre, right tooth points.
    pub teeth: [BucketPoint; 3],
    /// The back (heel) of the bucket, if the envelope should include the bucket's body.
    pub back: Option<BucketPoint>,
    /// The radius (m) swept around every envelope segment and point.
    pub envelope_radius_m: f64,
}

impl BucketGeometry {
    /// Just the three teeth, no body, no radius.
    pub fn teeth(teeth: [BucketPoint; 3]) -> BucketGeometry {
        BucketGeometry {
            teeth,
            back: None,
            envelope_radius_m: 0.0,
        }
    }

    /// The teeth of a per-frame result ([`crate::fix::Teeth`]), with an envelope radius.
    pub fn from_fix_teeth(teeth: &crate::fix::Teeth, envelope_radius_m: f64) -> BucketGeometry {
        let point = |p: &crate::fix::PointFix| {
            let c = &p.covariance;
            BucketPoint::new(
                Point3::from(p.position),
                Matrix3::new(
                    c[0][0], c[0][1], c[0][2], c[1][0], c[1][1], c[1][2], c[2][0], c[2][1], c[2][2],
                ),
            )
        };
        BucketGeometry {
            teeth: [
                point(&teeth.left),
                point(&teeth.centre),
                point(&teeth.right),
            ],
            back: None,
            envelope_radius_m,
        }
    }

    pub fn point(&self, r: BucketRef) -> Option<&BucketPoint> {
        match r {
            BucketRef::LeftTooth => Some(&self.teeth[0]),
            BucketRef::CentreTooth => Some(&self.teeth[1]),
            BucketRef::RightTooth => Some(&self.teeth[2]),
            BucketRef::Back => self.back.as_ref(),
        }
    }

    /// The reference points the geometry has.
    pub fn points(&self) -> Vec<(BucketRef, &BucketPoint)> {
        [
            BucketRef::LeftTooth,
            BucketRef::CentreTooth,
            BucketRef::RightTooth,
            BucketRef::Back,
        ]
        .into_iter()
        .filter_map(|r| self.point(r).map(|p| (r, p)))
        .collect()
    }

    /// The envelope's segments.
    pub fn segments(&self) -> Vec<(BucketRef, BucketRef)> {
        use BucketRef::*;
        let mut s = vec![(LeftTooth, CentreTooth), (CentreTooth, RightTooth)];
        if self.back.is_some() {
            s.extend([(LeftTooth, Back), (CentreTooth, Back), (RightTooth, Back)]);
        }
        s
    }
}

/// The clearance of one utility from the bucket.
#[derive(Debug, Clone, PartialEq)]
pub struct UtilityClearance {
    /// Index of the utility in its [`super::UtilityMap`].
    pub index: usize,
    pub name: String,
    pub kind: UtilityKind,
    /// From the bucket envelope to the pipe's surface (m); negative when they overlap.
    pub surface_distance_m: f64,
    /// σ (m) of the bucket's position along the approach direction.
    pub sigma_m: f64,
    /// k·σ (m).
    pub buffer_m: f64,
    /// surface distance − buffer (m).
    pub clearance_m: f64,
    /// The clearance the site requires from this utility (m).
    pub required_m: f64,
    /// clearance − required (m): negative means STOP.
    pub margin_m: f64,
    /// Unit vector from the bucket towards the utility (zero when they touch at the axis).
    pub direction: Vector3<f64>,
    /// The closest point on the bucket's reference geometry (before the envelope radius).
    pub closest_bucket_point: Point3<f64>,
    /// The closest point on the utility's axis.
    pub closest_axis_point: Point3<f64>,
    /// The closest point on the utility's surface.
    pub closest_utility_point: Point3<f64>,
    pub bucket_part: BucketPart,
    /// The level from the thresholds alone (no hysteresis: see [`super::alarm::AlarmState`]).
    pub level: AlarmLevel,
}

impl UtilityClearance {
    /// The per-frame result's entry ([`crate::fix::UtilityClearance`]).
    pub fn to_fix(&self) -> crate::fix::UtilityClearance {
        crate::fix::UtilityClearance {
            name: self.name.clone(),
            kind: self.kind.name().to_string(),
            surface_distance_m: self.surface_distance_m,
            buffer_m: self.buffer_m,
            clearance_m: self.clearance_m,
            required_m: self.required_m,
            level: self.level,
        }
    }
}

/// Closest points of segments p1–q1 and p2–q2: (s, t) with the points p1 + s(q1 − p1) and
/// p2 + t(q2 − p2), s, t ∈ [0, 1]. Degenerate segments (points) are handled; for parallel
/// segments one of the closest pairs is returned. (Ericson, Real-Time Collision Detection, 5.1.9.)
pub fn closest_segment_segment(
    p1: &Point3<f64>,
    q1: &Point3<f64>,
    p2: &Point3<f64>,
    q2: &Point3<f64>,
) -> (f64, f64) {
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.norm_squared();
    let e = d2.norm_squared();
    let f = d2.dot(&r);
    // Squared lengths below (1 nm)² are points: their direction is noise.
    const EPS: f64 = 1e-18;
    if a <= EPS && e <= EPS {
        return (0.0, 0.0);
    }
    if a <= EPS {
        return (0.0, (f / e).clamp(0.0, 1.0));
    }
    let c = d1.dot(&r);
    if e <= EPS {
        return ((-c / a).clamp(0.0, 1.0), 0.0);
    }
    let b = d1.dot(&d2);
    let denom = a * e - b * b;
    // Parallel (sin² of the angle below 1e-15): any s is as good; take the start.
    let mut s = if denom > 1e-15 * a * e {
        ((b * f - c * e) / denom).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut t = (b * s + f) / e;
    if t < 0.0 {
        t = 0.0;
        s = (-c / a).clamp(0.0, 1.0);
    } else if t > 1.0 {
        t = 1.0;
        s = ((b - c) / a).clamp(0.0, 1.0);
    }
    (s, t)
}

/// One candidate closest approach, before k is applied.
struct Approach {
    bucket: Point3<f64>,
    axis: Point3<f64>,
    part: BucketPart,
    sigma: f64,
}

impl Approach {
    fn distance(&self) -> f64 {
        (self.axis - self.bucket).norm()
    }
}

/// Unit direction from `a` to `b`, None when they coincide (closer than 1 nm).
fn direction(a: &Point3<f64>, b: &Point3<f64>) -> Option<Vector3<f64>> {
    let v = b - a;
    let d = v.norm();
    (d > 1e-9).then(|| v / d)
}

fn sigma_of(p: &BucketPoint, n: Option<&Vector3<f64>>) -> f64 {
    match n {
        Some(n) => p.sigma_along(n),
        None => p.sigma_max(),
    }
}

/// Every candidate approach between the bucket and one axis segment.
fn approaches(bucket: &BucketGeometry, u0: &Point3<f64>, u1: &Point3<f64>) -> Vec<Approach> {
    let mut out = Vec::new();
    for (r, p) in bucket.points() {
        let (_, t) = closest_segment_segment(&p.position, &p.position, u0, u1);
        let axis = u0 + (u1 - u0) * t;
        let n = direction(&p.position, &axis);
        out.push(Approach {
            bucket: p.position,
            axis,
            part: BucketPart::Point(r),
            sigma: sigma_of(p, n.as_ref()),
        });
    }
    for (from, to) in bucket.segments() {
        let (Some(a), Some(b)) = (bucket.point(from), bucket.point(to)) else {
            continue;
        };
        let (s, t) = closest_segment_segment(&a.position, &b.position, u0, u1);
        let point = a.position + (b.position - a.position) * s;
        let axis = u0 + (u1 - u0) * t;
        let n = direction(&point, &axis);
        let sigma = (1.0 - s) * sigma_of(a, n.as_ref()) + s * sigma_of(b, n.as_ref());
        out.push(Approach {
            bucket: point,
            axis,
            part: BucketPart::Segment { from, to, t: s },
            sigma,
        });
    }
    out
}

/// The clearance of `utility` (index `index` of its map) from the bucket with a k-σ buffer.
/// None only for a utility without a segment (the map refuses those).
pub fn utility_clearance(
    index: usize,
    utility: &Utility,
    bucket: &BucketGeometry,
    k: f64,
    thresholds: &AlarmThresholds,
) -> Option<UtilityClearance> {
    let shrink = utility.radius_m() + bucket.envelope_radius_m;
    let clearance_of = |a: &Approach| a.distance() - shrink - k * a.sigma;
    let best = utility
        .centreline
        .windows(2)
        .flat_map(|w| approaches(bucket, &w[0], &w[1]))
        .min_by(|a, b| {
            clearance_of(a)
                .total_cmp(&clearance_of(b))
                .then(a.distance().total_cmp(&b.distance()))
        })?;
    let d = best.distance();
    let n = direction(&best.bucket, &best.axis).unwrap_or_else(Vector3::zeros);
    let surface = d - shrink;
    let buffer = k * best.sigma;
    let clearance = surface - buffer;
    let required = utility.required_clearance_m;
    Some(UtilityClearance {
        index,
        name: utility.name.clone(),
        kind: utility.kind,
        surface_distance_m: surface,
        sigma_m: best.sigma,
        buffer_m: buffer,
        clearance_m: clearance,
        required_m: required,
        margin_m: clearance - required,
        direction: n,
        closest_bucket_point: best.bucket,
        closest_axis_point: best.axis,
        closest_utility_point: best.axis - n * utility.radius_m(),
        bucket_part: best.part,
        level: thresholds.level(clearance, required),
    })
}
