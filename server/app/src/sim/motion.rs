//! The dig cycle: a pure function of time giving the machine's state (the cab's pose, the
//! bucket-pin frame's pose, the bucket angle and the potentiometer's noise-free reading).
//!
//! **Frames.** The pin frame's axes are those of the site's planned dipper pose turned about the
//! pin axis by the stick pitch φ: `R_world_pin = R_planned · Rz(φ)`. The planned pose must have
//! its x axis pointing down; its y axis is then the horizontal *reach* direction `d` (north on
//! the sample site) and its z axis the pin axis (east). The pin moves in the vertical plane of
//! the planned pin perpendicular to the pin axis: `pin = P₀ + (reach − d·P₀)·d + (height −
//! P₀.z)·ẑ`. A tooth at `(a, b, c)` in the bucket frame is at `T_world_pin · Rz(θ) · (a, b, c)`,
//! i.e. with `r = √(a² + b²)`, `β = atan2(b, a)` and `γ = φ + θ + β`:
//! `z_tooth = z_pin − r·cos γ`, `reach_tooth = reach_pin + r·sin γ`, `c` along the pin axis.
//!
//! **The cycle** (period `P`, 12 s by default; times below for 12 s, they scale with `P`):
//!
//! | phase | time (s) | what happens |
//! | --- | --- | --- |
//! | reach | 0.0–2.5 | from the home pose (pin 8.5 m out, 0.6 m up, stick pitched 14°, bucket 0.7 rad) out over the far end of the trench (pin 11 m out, 0.9 m up, 18°, 0.8 rad; the centre tooth ≈ 1.4 m above grade) |
//! | lower | 2.5–4.0 | the teeth come down to 5 cm above grade at 12 m (pin 10.96 m out, −0.1 m, θ 0.52 rad) |
//! | drag | 4.0–9.0 | the centre tooth is pulled along the trench centreline (x = 0.5) from 12 m to 6 m towards the cab at a commanded Δ over the design: +5 cm → +3 cm (at 10.8 m) held to 9.6 m, on grade at 9.0 m, a 4 cm over-dig (Δ = −4 cm, FILL) from 8.7 m to 8.4 m (about 6.6–6.9 s), on grade at 8.1 m, +1 cm at 7 m, +2 cm from 6.5 m; the pin rises from −0.1 m to 0.2 m (ending 5.3 m out, θ 0.32 rad) and the stick pitch goes from 18° to 12° |
//! | curl | 9.0–10.0 | the bucket closes (θ → 0.08 rad) while the pin rises to 0.8 m, 5.6 m out |
//! | lift | 10.0–11.0 | up and out with the load (pin 7 m out, 0.7 m up, 13°) |
//! | return | 11.0–12.0 | back to the home pose, the bucket opening (dumping) on the way |
//!
//! The stick pitch stays between 12° and 18° so that the stick marker is never seen head-on
//! (12–23° from its line of sight over the cycle, at 4.8–10.3 m): a single tag seen within a
//! few degrees of frontal has an ill-determined tilt, which 3 m away at the teeth is 2–4 cm of
//! σ. The marker stays ≥ 90 px inside the stick camera's image (tests in `sim/mod.rs`).
//!
//! During the drag the bucket angle follows from the commanded tooth height: with the pin
//! height and the pitch given, `γ = acos((z_pin − z_tooth)/r)`, `θ = γ − φ − β`, and the pin's
//! reach is the tooth's minus `r·sin γ`. Elsewhere the pin, the pitch and the bucket angle are
//! interpolated between key poses (smoothstep, so the machine stops at every key pose). The
//! reading is the potentiometer polynomial inverted at θ (bisection: the polynomial is checked
//! monotonic over its calibrated range, which also bounds θ: [0.05, 1.45] rad for the sample).

use anyhow::{anyhow, bail};
use digsight_guidance::design::Design;
use digsight_guidance::kinematics::AnglePolynomial;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// The default period of one dig cycle, s.
pub const DEFAULT_PERIOD_S: f64 = 12.0;

/// Phase boundaries as fractions of the period: reach, lower, drag, curl, lift, return.
const PHASE_ENDS: [f64; 6] = [
    2.5 / 12.0,
    4.0 / 12.0,
    9.0 / 12.0,
    10.0 / 12.0,
    11.0 / 12.0,
    1.0,
];

/// The drag: the centre tooth's reach at its start and end (m).
const DRAG_FROM: f64 = 12.0;
const DRAG_TO: f64 = 6.0;
/// Commanded Δ = z_tooth − z_design (m) along the drag, by the tooth's reach (m); smoothstep
/// between knots.
const DRAG_DEPTH: [(f64, f64); 10] = [
    (12.0, 0.05),
    (10.8, 0.03),
    (9.6, 0.03),
    (9.0, 0.0),
    (8.7, -0.04),
    (8.4, -0.04),
    (8.1, 0.0),
    (7.0, 0.01),
    (6.5, 0.02),
    (6.0, 0.02),
];
/// Pin height and stick pitch at the drag's ends.
const DRAG_PIN_HEIGHT: (f64, f64) = (-0.1, 0.2);
const DRAG_PITCH_DEG: (f64, f64) = (18.0, 12.0);

/// The phase of the cycle a time falls in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Reach,
    Lower,
    Drag,
    Curl,
    Lift,
    Return,
}

/// The machine at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MachineState {
    /// The cab's pose (fixed: its planned pose).
    pub t_world_cab: Isometry3<f64>,
    /// The bucket-pin frame (the dipper body's frame).
    pub t_world_pin: Isometry3<f64>,
    /// θ, about the pin axis (rad).
    pub bucket_angle: f64,
    /// The potentiometer's reading for θ, noise-free.
    pub reading: f64,
    /// φ, the stick's rotation about the pin axis from its planned pose (rad).
    pub stick_pitch: f64,
    pub phase: Phase,
    /// During the drag: what the centre tooth is commanded to do.
    pub commanded: Option<Command>,
}

/// The centre tooth's command during the drag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Δ = z_tooth − z_design (m).
    pub depth: f64,
    /// Its world position.
    pub tooth: Point3<f64>,
}

/// The arm's configuration: what the key poses fix.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ArmPose {
    /// The pin's horizontal distance along the reach direction (m).
    reach: f64,
    /// The pin's height (m).
    height: f64,
    /// φ (rad).
    pitch: f64,
    /// θ (rad).
    angle: f64,
}

impl ArmPose {
    fn new(reach: f64, height: f64, pitch_deg: f64, angle: f64) -> Self {
        ArmPose {
            reach,
            height,
            pitch: pitch_deg.to_radians(),
            angle,
        }
    }

    fn lerp(&self, other: &ArmPose, u: f64) -> ArmPose {
        let l = |a: f64, b: f64| a + (b - a) * u;
        ArmPose {
            reach: l(self.reach, other.reach),
            height: l(self.height, other.height),
            pitch: l(self.pitch, other.pitch),
            angle: l(self.angle, other.angle),
        }
    }
}

/// What the cycle moves: the machine's fixed geometry.
#[derive(Debug, Clone)]
pub struct MachineGeometry {
    /// The cab's pose in the world.
    pub t_world_cab: Isometry3<f64>,
    /// The planned bucket-pin frame: its x axis down, y the reach direction, z the pin axis.
    pub planned_pin: Isometry3<f64>,
    /// The centre tooth in the bucket frame.
    pub centre_tooth: Point3<f64>,
    /// The potentiometer's reading → bucket-angle polynomial.
    pub angle_map: AnglePolynomial,
}

/// The dig cycle of a machine over a design.
#[derive(Debug, Clone)]
pub struct DigCycle {
    geometry: MachineGeometry,
    design: Design,
    period: f64,
    /// Horizontal reach direction (unit) and the planned pin.
    reach_dir: Vector3<f64>,
    /// θ's range over the calibrated readings (lo < hi), and whether θ rises with the reading.
    angle_range: (f64, f64),
    increasing: bool,
    /// Key poses.
    home: ArmPose,
    far_above: ArmPose,
    drag_start: ArmPose,
    drag_end: ArmPose,
    curled: ArmPose,
    lifted: ArmPose,
}

fn smoothstep(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

impl DigCycle {
    /// Sets up the cycle and checks it over one period (the bucket angle inside the
    /// polynomial's range, the tooth reachable, the design answering along the drag).
    pub fn new(geometry: MachineGeometry, design: Design, period: f64) -> anyhow::Result<Self> {
        if !(period.is_finite() && period > 0.0) {
            bail!("the dig cycle's period must be a positive number of seconds, not {period}");
        }
        let r = geometry.planned_pin.rotation.to_rotation_matrix();
        let (x, y) = (r * Vector3::x(), r * Vector3::y());
        if (x + Vector3::z()).norm() > 1e-6 {
            bail!(
                "the simulator needs the dipper's planned pose with its x axis pointing down \
                 (the bucket-pin frame hanging from the pin), not along {x:?}"
            );
        }
        let (lo, hi) = geometry.angle_map.reading_range();
        let samples: Vec<f64> = (0..=200)
            .map(|i| {
                geometry
                    .angle_map
                    .evaluate(lo + (hi - lo) * i as f64 / 200.0)
                    .1
            })
            .collect();
        let increasing = samples[0] > 0.0;
        if samples
            .iter()
            .any(|d| (*d > 0.0) != increasing || *d == 0.0)
        {
            bail!("the potentiometer polynomial is not monotonic over its calibrated range");
        }
        let (a0, a1) = (
            geometry.angle_map.evaluate(lo).0,
            geometry.angle_map.evaluate(hi).0,
        );
        let mut cycle = DigCycle {
            geometry,
            design,
            period,
            reach_dir: y,
            angle_range: (a0.min(a1), a0.max(a1)),
            increasing,
            home: ArmPose::new(8.5, 0.6, 14.0, 0.7),
            far_above: ArmPose::new(11.0, 0.9, 18.0, 0.8),
            drag_start: ArmPose::new(0.0, 0.0, 0.0, 0.0),
            drag_end: ArmPose::new(0.0, 0.0, 0.0, 0.0),
            curled: ArmPose::new(5.6, 0.8, 12.0, 0.08),
            lifted: ArmPose::new(7.0, 0.7, 13.0, 0.1),
        };
        cycle.drag_start = cycle.drag(0.0)?.0;
        cycle.drag_end = cycle.drag(1.0)?.0;
        let (tlo, thi) = cycle.angle_range;
        for i in 0..=2000 {
            let t = period * i as f64 / 2000.0;
            let (arm, _) = cycle.arm(t)?;
            if !(tlo..=thi).contains(&arm.angle) {
                bail!(
                    "the dig cycle at {t:.2} s needs a bucket angle of {:.3} rad, outside the \
                     potentiometer's calibrated {tlo:.3}–{thi:.3} rad",
                    arm.angle
                );
            }
        }
        Ok(cycle)
    }

    pub fn period(&self) -> f64 {
        self.period
    }

    pub fn design(&self) -> &Design {
        &self.design
    }

    /// The state at time `t` (s; the cycle repeats).
    pub fn state(&self, t: f64) -> MachineState {
        let (arm, commanded) = self
            .arm(t)
            .expect("the cycle was checked over a whole period when it was made");
        let phase = self.phase(t).0;
        MachineState {
            t_world_cab: self.geometry.t_world_cab,
            t_world_pin: self.pin_pose(&arm),
            bucket_angle: arm.angle,
            reading: self.reading_for(arm.angle),
            stick_pitch: arm.pitch,
            phase,
            commanded,
        }
    }

    /// The phase at `t` and the fraction of it gone.
    pub fn phase(&self, t: f64) -> (Phase, f64) {
        let s = (t / self.period).rem_euclid(1.0);
        let phases = [
            Phase::Reach,
            Phase::Lower,
            Phase::Drag,
            Phase::Curl,
            Phase::Lift,
            Phase::Return,
        ];
        let mut start = 0.0;
        for (phase, end) in phases.iter().zip(PHASE_ENDS) {
            if s < end {
                return (*phase, (s - start) / (end - start));
            }
            start = end;
        }
        (Phase::Return, 1.0)
    }

    fn arm(&self, t: f64) -> anyhow::Result<(ArmPose, Option<Command>)> {
        let (phase, f) = self.phase(t);
        let u = smoothstep(f);
        Ok(match phase {
            Phase::Reach => (self.home.lerp(&self.far_above, u), None),
            Phase::Lower => (self.far_above.lerp(&self.drag_start, u), None),
            Phase::Drag => {
                let (arm, depth, tooth) = self.drag(u)?;
                (arm, Some(Command { depth, tooth }))
            }
            Phase::Curl => (self.drag_end.lerp(&self.curled, u), None),
            Phase::Lift => (self.curled.lerp(&self.lifted, u), None),
            Phase::Return => (self.lifted.lerp(&self.home, u), None),
        })
    }

    /// The arm at progress `u` ∈ [0, 1] of the drag, the commanded Δ and the commanded tooth.
    fn drag(&self, u: f64) -> anyhow::Result<(ArmPose, f64, Point3<f64>)> {
        let tooth_reach = DRAG_FROM + (DRAG_TO - DRAG_FROM) * u;
        let depth = drag_depth(tooth_reach);
        let height = DRAG_PIN_HEIGHT.0 + (DRAG_PIN_HEIGHT.1 - DRAG_PIN_HEIGHT.0) * u;
        let pitch = (DRAG_PITCH_DEG.0 + (DRAG_PITCH_DEG.1 - DRAG_PITCH_DEG.0) * u).to_radians();
        let c = self.geometry.centre_tooth;
        let (r, beta) = (c.x.hypot(c.y), c.y.atan2(c.x));
        // The tooth's plan position: on the pin's plane, `c` along the pin axis.
        let axis = self.geometry.planned_pin.rotation * Vector3::z();
        let p0 = self.geometry.planned_pin.translation.vector;
        let d = self.reach_dir;
        let plan = p0 + (tooth_reach - d.dot(&p0)) * d + c.z * axis;
        let z_design = self
            .design
            .query(Point3::new(plan.x, plan.y, 0.0))
            .design_elevation
            .ok_or_else(|| {
                anyhow!(
                    "the design gives no elevation at ({:.2}, {:.2}) on the dig cycle's drag",
                    plan.x,
                    plan.y
                )
            })?;
        let z_tooth = z_design + depth;
        let cos_g = (height - z_tooth) / r;
        if !(-1.0..=1.0).contains(&cos_g) {
            bail!(
                "the dig cycle's drag cannot reach z = {z_tooth:.3} from a pin at {height:.3} m \
                 with teeth {r:.3} m from it"
            );
        }
        let gamma = cos_g.acos();
        let arm = ArmPose {
            reach: tooth_reach - r * gamma.sin(),
            height,
            pitch,
            angle: gamma - pitch - beta,
        };
        Ok((arm, depth, Point3::new(plan.x, plan.y, z_tooth)))
    }

    fn pin_pose(&self, arm: &ArmPose) -> Isometry3<f64> {
        let p0 = self.geometry.planned_pin.translation.vector;
        let d = self.reach_dir;
        let z = Vector3::z();
        let origin = p0 + (arm.reach - d.dot(&p0)) * d + (arm.height - p0.z) * z;
        let rotation = self.geometry.planned_pin.rotation
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), arm.pitch);
        Isometry3::from_parts(Translation3::from(origin), rotation)
    }

    /// The reading whose polynomial angle is `angle` (bisection over the calibrated range).
    pub fn reading_for(&self, angle: f64) -> f64 {
        let (mut lo, mut hi) = self.geometry.angle_map.reading_range();
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            let above = self.geometry.angle_map.evaluate(mid).0 > angle;
            if above == self.increasing {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        0.5 * (lo + hi)
    }

    /// The bucket angle's range over the calibrated readings.
    pub fn angle_range(&self) -> (f64, f64) {
        self.angle_range
    }
}

/// Commanded Δ at a tooth reach of the drag (smoothstep between [`DRAG_DEPTH`]'s knots).
fn drag_depth(reach: f64) -> f64 {
    let knots = &DRAG_DEPTH;
    if reach >= knots[0].0 {
        return knots[0].1;
    }
    for w in knots.windows(2) {
        let ((r0, d0), (r1, d1)) = (w[0], w[1]);
        if reach >= r1 {
            let u = smoothstep((r0 - reach) / (r0 - r1));
            return d0 + (d1 - d0) * u;
        }
    }
    knots[knots.len() - 1].1
}

/// A tooth's world position: `T_world_pin · Rz(θ) · t_bucket`.
pub fn tooth_in_world(
    t_world_pin: &Isometry3<f64>,
    bucket_angle: f64,
    tooth_bucket: &Point3<f64>,
) -> Point3<f64> {
    t_world_pin * (UnitQuaternion::from_axis_angle(&Vector3::z_axis(), bucket_angle) * tooth_bucket)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn sample_cycle() -> DigCycle {
        let site = crate::sim::tests::sample_site();
        crate::sim::source::cycle_for_site(&site, DEFAULT_PERIOD_S).unwrap()
    }

    #[test]
    fn sim_commanded_teeth_heights_are_reproduced_by_the_kinematics() {
        let cycle = sample_cycle();
        let tooth = cycle.geometry.centre_tooth;
        let mut worst: f64 = 0.0;
        let mut n = 0;
        let (mut min_depth, mut max_depth) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..1200 {
            let t = cycle.period() * i as f64 / 1200.0;
            let s = cycle.state(t);
            let world = tooth_in_world(&s.t_world_pin, s.bucket_angle, &tooth);
            let z_design = cycle.design().query(world).design_elevation.unwrap();
            let delta = world.z - z_design;
            if let Some(Command {
                depth,
                tooth: commanded,
            }) = s.commanded
            {
                worst = worst
                    .max((world - commanded).norm())
                    .max((delta - depth).abs());
                n += 1;
                min_depth = min_depth.min(delta);
                max_depth = max_depth.max(delta);
            } else {
                // Off the drag the teeth never go below grade.
                assert!(
                    delta > 0.0,
                    "at {t:.2} s the centre tooth is {delta:.3} m off grade"
                );
            }
            // The reading gives back the angle.
            let back = cycle.geometry.angle_map.evaluate(s.reading).0;
            assert!((back - s.bucket_angle).abs() < 1e-12);
        }
        println!(
            "drag: {n} samples, commanded vs kinematics worst {worst:.2e} m, Δ {min_depth:.3}..{max_depth:.3} m"
        );
        assert!(n > 400 && worst < 1e-9);
        assert!((min_depth + 0.04).abs() < 1e-6 && (max_depth - 0.05).abs() < 1e-6);
    }

    #[test]
    fn sim_cycle_is_continuous_and_periodic() {
        let cycle = sample_cycle();
        let p = cycle.period();
        let a = cycle.state(0.0);
        let b = cycle.state(p - 1e-9);
        assert!(
            (a.t_world_pin.translation.vector - b.t_world_pin.translation.vector).norm() < 1e-6
        );
        let mut worst: f64 = 0.0;
        let dt = p / 6000.0;
        for i in 0..6000 {
            let t = i as f64 * dt;
            let (s0, s1) = (cycle.state(t), cycle.state(t + dt));
            let step = (s1.t_world_pin.translation.vector - s0.t_world_pin.translation.vector)
                .norm()
                + (s1.bucket_angle - s0.bucket_angle).abs();
            worst = worst.max(step);
        }
        // No jumps: the fastest motion is a few m/s.
        assert!(worst / dt < 10.0, "fastest {:.2} per s", worst / dt);
    }
}
