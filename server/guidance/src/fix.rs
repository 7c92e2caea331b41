//! The per-frame guidance result (issue 5): one [`Fix`] per frame, streamed by the server
//! (WebSocket/HTTP), drawn by the browser views, recorded per session.
//!
//! # JSON form
//!
//! Stable: fields are only ever added. Plain numbers and arrays; metres, radians, seconds; world
//! (project) frame, Z up, X east, Y north. Absent values are `null`, never omitted. See
//! [`FIX_JSON_EXAMPLE`].
//!
//! | field | type | meaning |
//! | --- | --- | --- |
//! | `time` | number | capture time of the frame, s since the Unix epoch (UTC) |
//! | `age_s` | number | now − `time` when sent, s (filled by the sender; 0 until then) |
//! | `frame` | integer | frame number of the source (same number = same instant on every camera) |
//! | `sequence` | integer | position in this server's stream of Fixes, filled by the sender |
//! | `status` | string | `"ok"`, `"degraded"` (teeth shown, but see `reasons`) or `"no_fix"` (no teeth) |
//! | `reasons` | array | `{code, message}`: why not ok; `code` one of [`ReasonCode`]'s, message for people |
//! | `reference_tooth` | string | `"left"`, `"centre"` or `"right"`: the tooth the operator grades with |
//! | `teeth` | object/null | `{left, centre, right}`, each a point (below) |
//! | `pin` | object/null | the bucket pin centre, a point |
//! | point | object | `{position: [x, y, z] m, covariance: 3×3 rows m², sigma_z: m}` |
//! | `bucket_angle_rad`, `bucket_angle_sigma_rad` | number/null | bucket angle about the pin axis (pin frame x → bucket frame x), its 1σ |
//! | `cross_slope`, `cross_slope_sigma` | number/null | left → right teeth: rise / horizontal run (positive: right tooth higher), its 1σ |
//! | `design_cross_slope` | number/null | the design surface's slope along the same horizontal direction, same sign |
//! | `design` | object/null | `{name, station m, offset m, design_elevation m, tolerance_above_m, tolerance_below_m}` at the reference tooth; offset positive to the left looking up-station |
//! | `cut_fill` | array | per tooth `{tooth, delta_m, sigma_m, label, on_grade}`, below |
//! | `utilities` | array | nearest (smallest clearance) first, below |
//! | `alarm` | string | highest utility `level`; `"clear"` when there are none |
//! | `rms_reprojection_px` | number/null | RMS reprojection error of the frame's solve, px |
//! | `observations` | integer | marker corners used in the solve |
//!
//! **Cut/fill** entries: `delta_m` = Δ = z_tooth − z_design at the tooth's own station/offset;
//! `sigma_m` its 1σ (the tooth's position covariance seen through the design surface's slope);
//! `label` `"CUT"` when Δ > `tolerance_above_m` (above grade: dig more), `"FILL"` when
//! Δ < −`tolerance_below_m` (below grade: over-dug), else `"ON_GRADE"`; `on_grade` the same as
//! a boolean.
//!
//! **Utilities** entries: `{name, kind, surface_distance_m, buffer_m, clearance_m, required_m,
//! level}`: distance from the bucket to the utility's surface, the k-σ uncertainty buffer along
//! that direction, clearance = distance − buffer, the clearance the site requires, and
//! `"clear" | "caution" | "stop"` as the utilities module decided it (with its hysteresis).
//!
//! # Status rules ([`Fix::status_from`])
//!
//! - no teeth → `no_fix` (whatever the reasons);
//! - teeth, and the reference tooth's vertical 3σ exceeds the tighter side of the design
//!   tolerance → `uncertainty_too_large` is added;
//! - teeth and any reason (given by the pipeline: `camera_down`, `potentiometer_out_of_range`,
//!   `outside_design`, `no_design`, `stale`, ...) → `degraded`; else `ok`.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::kinematics::{Kinematics, WorldPoint};

/// A Fix as the server streams it; see the module documentation for the JSON form.
pub const FIX_JSON_EXAMPLE: &str = r#"{
  "time": 1765638000.125,
  "age_s": 0.042,
  "frame": 18234,
  "sequence": 18230,
  "status": "degraded",
  "reasons": [
    {"code": "camera_down", "message": "camera cab-right: no frame for 2.0 s"}
  ],
  "reference_tooth": "centre",
  "teeth": {
    "left": {
      "position": [10.212, 6.402, 98.731],
      "covariance": [[2.5e-5, 1.0e-6, 2.0e-6], [1.0e-6, 2.2e-5, -1.5e-6], [2.0e-6, -1.5e-6, 3.6e-5]],
      "sigma_z": 0.006
    },
    "centre": {
      "position": [10.461, 5.969, 98.742],
      "covariance": [[2.3e-5, 1.0e-6, 1.8e-6], [1.0e-6, 2.0e-5, -1.2e-6], [1.8e-6, -1.2e-6, 3.2e-5]],
      "sigma_z": 0.00566
    },
    "right": {
      "position": [10.710, 5.536, 98.752],
      "covariance": [[2.6e-5, 1.1e-6, 2.1e-6], [1.1e-6, 2.3e-5, -1.6e-6], [2.1e-6, -1.6e-6, 3.7e-5]],
      "sigma_z": 0.00608
    }
  },
  "pin": {
    "position": [9.201, 5.702, 100.300],
    "covariance": [[9.0e-6, 0.0, 0.0], [0.0, 9.0e-6, 0.0], [0.0, 0.0, 9.0e-6]],
    "sigma_z": 0.003
  },
  "bucket_angle_rad": -1.874,
  "bucket_angle_sigma_rad": 0.0012,
  "cross_slope": 0.0210,
  "cross_slope_sigma": 0.0031,
  "design_cross_slope": 0.0200,
  "design": {
    "name": "Trench A",
    "station": 125.40,
    "offset": -0.35,
    "design_elevation": 98.700,
    "tolerance_above_m": 0.03,
    "tolerance_below_m": 0.03
  },
  "cut_fill": [
    {"tooth": "left", "delta_m": 0.036, "sigma_m": 0.0061, "label": "CUT", "on_grade": false},
    {"tooth": "centre", "delta_m": 0.042, "sigma_m": 0.0057, "label": "CUT", "on_grade": false},
    {"tooth": "right", "delta_m": 0.047, "sigma_m": 0.0062, "label": "CUT", "on_grade": false}
  ],
  "utilities": [
    {"name": "Water main W-3", "kind": "water", "surface_distance_m": 0.92, "buffer_m": 0.021,
     "clearance_m": 0.899, "required_m": 0.5, "level": "caution"},
    {"name": "Telecom duct T-1", "kind": "telecom", "surface_distance_m": 2.40, "buffer_m": 0.025,
     "clearance_m": 2.375, "required_m": 0.3, "level": "clear"}
  ],
  "alarm": "caution",
  "rms_reprojection_px": 0.21,
  "observations": 48
}"#;

/// Why a Fix cannot be built from the numbers given.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FixError {
    #[error("`{field}` is not finite")]
    NonFinite { field: &'static str },
    #[error("`{field}` must be non-negative, got {value}")]
    Negative { field: &'static str, value: f64 },
}

/// Overall state of a Fix.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Ok,
    /// Teeth are shown, but something in `reasons` makes them less trustworthy or incomplete.
    Degraded,
    /// No teeth this frame.
    NoFix,
}

/// Machine-readable reason codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReasonCode {
    /// The stick marker was not detected by any camera.
    MarkerNotSeen,
    /// A camera delivered no frame.
    CameraDown,
    /// The pose solve failed or its residuals failed the consistency test.
    SolveRejected,
    /// The reference tooth's vertical 3σ exceeds the design tolerance.
    UncertaintyTooLarge,
    /// The bucket potentiometer's reading is outside its calibrated range.
    PotentiometerOutOfRange,
    /// The bucket potentiometer has read exactly the same value for too long: a frozen sensor
    /// or a dead link (a live, noisy sensor never repeats itself for seconds).
    PotentiometerStuck,
    /// The Fix is older than the allowed age.
    Stale,
    /// The teeth are outside the design's extent.
    OutsideDesign,
    /// No design is loaded.
    NoDesign,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Reason {
    pub code: ReasonCode,
    pub message: String,
}

impl Reason {
    pub fn new(code: ReasonCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
        }
    }
}

/// A teeth reference point's name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ToothName {
    Left,
    Centre,
    Right,
}

impl ToothName {
    pub const ALL: [ToothName; 3] = [ToothName::Left, ToothName::Centre, ToothName::Right];

    /// Index into [`Kinematics::teeth`] (left, centre, right).
    pub fn index(self) -> usize {
        self as usize
    }

    /// The name the Fix's JSON gives it.
    pub fn name(self) -> &'static str {
        match self {
            ToothName::Left => "left",
            ToothName::Centre => "centre",
            ToothName::Right => "right",
        }
    }
}

/// A world point with its covariance, as serialized.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointFix {
    /// [x, y, z], metres.
    pub position: [f64; 3],
    /// 3×3 rows, m².
    pub covariance: [[f64; 3]; 3],
    /// `√covariance[2][2]`, metres.
    pub sigma_z: f64,
}

impl From<&WorldPoint> for PointFix {
    fn from(p: &WorldPoint) -> Self {
        Self {
            position: [p.position.x, p.position.y, p.position.z],
            covariance: std::array::from_fn(|i| std::array::from_fn(|j| p.covariance[(i, j)])),
            sigma_z: p.sigma_z(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Teeth {
    pub left: PointFix,
    pub centre: PointFix,
    pub right: PointFix,
}

impl Teeth {
    pub fn get(&self, tooth: ToothName) -> &PointFix {
        match tooth {
            ToothName::Left => &self.left,
            ToothName::Centre => &self.centre,
            ToothName::Right => &self.right,
        }
    }
}

/// The design at the reference tooth (the design module's answer, in this crate's own terms so
/// the Fix does not depend on that module).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DesignQuery {
    pub name: String,
    /// Metres along the alignment.
    pub station: f64,
    /// Metres from the alignment, positive to the left looking up-station (as
    /// [`crate::design::DesignQuery::offset`]).
    pub offset: f64,
    /// Metres.
    pub design_elevation: f64,
    /// On grade while −tolerance_below_m ≤ Δ ≤ tolerance_above_m (both ≥ 0).
    pub tolerance_above_m: f64,
    pub tolerance_below_m: f64,
}

impl DesignQuery {
    /// The tighter side of the tolerance band: the smallest error that changes a label.
    pub fn tightest_tolerance(&self) -> f64 {
        self.tolerance_above_m.min(self.tolerance_below_m)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CutFillLabel {
    #[serde(rename = "CUT")]
    Cut,
    #[serde(rename = "FILL")]
    Fill,
    #[serde(rename = "ON_GRADE")]
    OnGrade,
}

/// Cut/fill at one tooth: Δ = z_tooth − z_design.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CutFill {
    pub tooth: ToothName,
    pub delta_m: f64,
    pub sigma_m: f64,
    pub label: CutFillLabel,
    pub on_grade: bool,
}

impl CutFill {
    /// Labels Δ against the band [−tolerance_below, +tolerance_above] (edges on grade).
    pub fn new(
        tooth: ToothName,
        delta_m: f64,
        sigma_m: f64,
        tolerance_above_m: f64,
        tolerance_below_m: f64,
    ) -> Result<Self, FixError> {
        finite("delta_m", delta_m)?;
        non_negative("sigma_m", sigma_m)?;
        non_negative("tolerance_above_m", tolerance_above_m)?;
        non_negative("tolerance_below_m", tolerance_below_m)?;
        let label = if delta_m > tolerance_above_m {
            CutFillLabel::Cut
        } else if delta_m < -tolerance_below_m {
            CutFillLabel::Fill
        } else {
            CutFillLabel::OnGrade
        };
        Ok(Self {
            tooth,
            delta_m,
            sigma_m,
            label,
            on_grade: label == CutFillLabel::OnGrade,
        })
    }

    /// Cut/fill of a tooth against the design elevation at its own horizontal position, the
    /// design surface having `gradient` = (∂z/∂x, ∂z/∂y) there: σ² = gᵀ C g with
    /// g = (−∂z/∂x, −∂z/∂y, 1), so a horizontal error on a sloped surface counts too.
    pub fn at_tooth(
        tooth: ToothName,
        point: &PointFix,
        design_elevation: f64,
        gradient: [f64; 2],
        tolerance_above_m: f64,
        tolerance_below_m: f64,
    ) -> Result<Self, FixError> {
        finite("design_elevation", design_elevation)?;
        finite("gradient", gradient[0])?;
        finite("gradient", gradient[1])?;
        let g = [-gradient[0], -gradient[1], 1.0];
        let c = &point.covariance;
        let variance: f64 = (0..3)
            .flat_map(|i| (0..3).map(move |j| g[i] * c[i][j] * g[j]))
            .sum();
        Self::new(
            tooth,
            point.position[2] - design_elevation,
            variance.max(0.0).sqrt(),
            tolerance_above_m,
            tolerance_below_m,
        )
    }
}

/// Alarm levels, ordered: `Clear < Caution < Stop`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlarmLevel {
    #[default]
    Clear,
    Caution,
    Stop,
}

/// One utility's clearance (the utilities module's answer, in this crate's own terms).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UtilityClearance {
    pub name: String,
    /// E.g. "water", "gas", "electric", "telecom", "sewer".
    pub kind: String,
    /// Bucket to the utility's surface, metres.
    pub surface_distance_m: f64,
    /// k-σ uncertainty buffer along that direction, metres.
    pub buffer_m: f64,
    /// surface_distance_m − buffer_m.
    pub clearance_m: f64,
    /// The clearance the site requires, metres.
    pub required_m: f64,
    pub level: AlarmLevel,
}

/// The per-frame guidance result; field meanings in the module documentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fix {
    pub time: f64,
    pub age_s: f64,
    pub frame: u64,
    pub sequence: u64,
    pub status: Status,
    pub reasons: Vec<Reason>,
    pub reference_tooth: ToothName,
    pub teeth: Option<Teeth>,
    pub pin: Option<PointFix>,
    pub bucket_angle_rad: Option<f64>,
    pub bucket_angle_sigma_rad: Option<f64>,
    pub cross_slope: Option<f64>,
    pub cross_slope_sigma: Option<f64>,
    pub design_cross_slope: Option<f64>,
    pub design: Option<DesignQuery>,
    pub cut_fill: Vec<CutFill>,
    pub utilities: Vec<UtilityClearance>,
    pub alarm: AlarmLevel,
    pub rms_reprojection_px: Option<f64>,
    pub observations: u64,
}

fn has(reasons: &[Reason], code: ReasonCode) -> bool {
    reasons.iter().any(|r| r.code == code)
}

impl Fix {
    /// Status from what the frame has, adding `uncertainty_too_large` when the reference tooth's
    /// vertical 3σ exceeds the tighter side of the design tolerance. See the module documentation.
    pub fn status_from(
        teeth: Option<&Teeth>,
        reference_tooth: ToothName,
        design: Option<&DesignQuery>,
        reasons: &mut Vec<Reason>,
    ) -> Status {
        let Some(teeth) = teeth else {
            return Status::NoFix;
        };
        if let Some(design) = design {
            let three_sigma = 3.0 * teeth.get(reference_tooth).sigma_z;
            let tolerance = design.tightest_tolerance();
            // A NaN σ counts as too large.
            let too_large = three_sigma.is_nan() || three_sigma > tolerance;
            if too_large && !has(reasons, ReasonCode::UncertaintyTooLarge) {
                reasons.push(Reason::new(
                    ReasonCode::UncertaintyTooLarge,
                    format!(
                        "vertical 3σ {:.0} mm exceeds the {:.0} mm tolerance",
                        three_sigma * 1e3,
                        tolerance * 1e3
                    ),
                ));
            }
        }
        if reasons.is_empty() {
            Status::Ok
        } else {
            Status::Degraded
        }
    }

    /// A frame without teeth.
    pub fn no_fix(time: f64, frame: u64, reasons: Vec<Reason>) -> Self {
        Self {
            time,
            age_s: 0.0,
            frame,
            sequence: 0,
            status: Status::NoFix,
            reasons,
            reference_tooth: ToothName::Centre,
            teeth: None,
            pin: None,
            bucket_angle_rad: None,
            bucket_angle_sigma_rad: None,
            cross_slope: None,
            cross_slope_sigma: None,
            design_cross_slope: None,
            design: None,
            cut_fill: Vec::new(),
            utilities: Vec::new(),
            alarm: AlarmLevel::Clear,
            rms_reprojection_px: None,
            observations: 0,
        }
    }

    /// A frame with the machine's kinematics; design, cut/fill and utilities are to be filled
    /// in, then [`finalise`](Self::finalise) called. A reading out of range is recorded as a
    /// reason here, so it cannot be forgotten.
    pub fn from_kinematics(time: f64, frame: u64, kinematics: &Kinematics) -> Self {
        let [left, centre, right] = kinematics.teeth.each_ref().map(PointFix::from);
        let mut fix = Self::no_fix(time, frame, Vec::new());
        fix.teeth = Some(Teeth {
            left,
            centre,
            right,
        });
        fix.pin = Some(PointFix::from(&kinematics.pin));
        fix.bucket_angle_rad = Some(kinematics.bucket_angle.theta);
        fix.bucket_angle_sigma_rad = Some(kinematics.bucket_angle.sigma);
        fix.cross_slope = kinematics.cross_slope.map(|s| s.value);
        fix.cross_slope_sigma = kinematics.cross_slope.map(|s| s.sigma);
        if kinematics.reading_out_of_range {
            fix.reasons.push(Reason::new(
                ReasonCode::PotentiometerOutOfRange,
                "bucket potentiometer reading outside its calibrated range",
            ));
        }
        fix.status = Status::Ok;
        fix
    }

    /// Sorts the utilities nearest first, sets the alarm to the highest level and the status
    /// by [`Fix::status_from`](Self::status_from).
    pub fn finalise(&mut self) {
        self.utilities
            .sort_by(|a, b| a.clearance_m.total_cmp(&b.clearance_m));
        self.alarm = self
            .utilities
            .iter()
            .map(|u| u.level)
            .max()
            .unwrap_or_default();
        self.status = Self::status_from(
            self.teeth.as_ref(),
            self.reference_tooth,
            self.design.as_ref(),
            &mut self.reasons,
        );
    }

    /// True when the frame was captured more than `max_age_s` before `now` (s since the epoch).
    /// A capture time in the future (clock skew) is not stale.
    pub fn is_stale(&self, now: f64, max_age_s: f64) -> bool {
        // A NaN time counts as stale.
        let age = now - self.time;
        age.is_nan() || age > max_age_s
    }

    /// What the sender does just before sending: sets `age_s`, and if stale adds `stale` and
    /// degrades an ok Fix.
    pub fn stamp(&mut self, now: f64, sequence: u64, max_age_s: f64) {
        self.age_s = now - self.time;
        self.sequence = sequence;
        if self.is_stale(now, max_age_s) && !has(&self.reasons, ReasonCode::Stale) {
            self.reasons.push(Reason::new(
                ReasonCode::Stale,
                format!("frame is {:.2} s old", self.age_s),
            ));
            if self.status == Status::Ok {
                self.status = Status::Degraded;
            }
        }
    }
}

fn finite(field: &'static str, value: f64) -> Result<(), FixError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(FixError::NonFinite { field })
    }
}

fn non_negative(field: &'static str, value: f64) -> Result<(), FixError> {
    finite(field, value)?;
    if value < 0.0 {
        return Err(FixError::Negative { field, value });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> Fix {
        serde_json::from_str(FIX_JSON_EXAMPLE).expect("the example parses")
    }

    fn cut_fill(delta: f64) -> CutFillLabel {
        CutFill::new(ToothName::Centre, delta, 0.005, 0.03, 0.02)
            .expect("valid")
            .label
    }

    #[test]
    fn example_round_trips() {
        let fix = example();
        assert_eq!(fix.status, Status::Degraded);
        assert_eq!(fix.reasons[0].code, ReasonCode::CameraDown);
        assert_eq!(fix.alarm, AlarmLevel::Caution);
        assert_eq!(fix.cut_fill[1].label, CutFillLabel::Cut);
        let text = serde_json::to_string_pretty(&fix).expect("serializes");
        let back: Fix = serde_json::from_str(&text).expect("parses back");
        assert_eq!(back, fix);
        // Absent values are written as null, not left out.
        let none = serde_json::to_value(Fix::no_fix(1.0, 2, Vec::new())).expect("serializes");
        assert!(none["teeth"].is_null() && none["cross_slope"].is_null());
        assert_eq!(none["status"], "no_fix");
    }

    #[test]
    fn example_is_consistent_with_the_rules() {
        let fix = example();
        let mut recomputed = fix.clone();
        recomputed.finalise();
        assert_eq!(recomputed.status, fix.status);
        assert_eq!(recomputed.reasons, fix.reasons);
        assert_eq!(recomputed.alarm, fix.alarm);
        for cf in &fix.cut_fill {
            let design = fix.design.as_ref().expect("example has a design");
            let again = CutFill::new(
                cf.tooth,
                cf.delta_m,
                cf.sigma_m,
                design.tolerance_above_m,
                design.tolerance_below_m,
            )
            .expect("valid");
            assert_eq!(again.label, cf.label);
        }
    }

    #[test]
    fn labels_follow_the_sign_convention() {
        assert_eq!(cut_fill(0.05), CutFillLabel::Cut);
        assert_eq!(cut_fill(-0.05), CutFillLabel::Fill);
        assert_eq!(cut_fill(0.01), CutFillLabel::OnGrade);
        assert_eq!(cut_fill(-0.01), CutFillLabel::OnGrade);
        // The band's edges are on grade; each side has its own tolerance.
        assert_eq!(cut_fill(0.03), CutFillLabel::OnGrade);
        assert_eq!(cut_fill(-0.02), CutFillLabel::OnGrade);
        assert_eq!(cut_fill(-0.025), CutFillLabel::Fill);
        assert!(
            CutFill::new(ToothName::Left, 0.0, 0.0, 0.0, 0.0)
                .expect("valid")
                .on_grade
        );
        assert!(matches!(
            CutFill::new(ToothName::Left, f64::NAN, 0.0, 0.03, 0.03),
            Err(FixError::NonFinite { field: "delta_m" })
        ));
        assert!(matches!(
            CutFill::new(ToothName::Left, 0.0, 0.0, -0.03, 0.03),
            Err(FixError::Negative { .. })
        ));
    }

    #[test]
    fn cut_fill_at_a_tooth_counts_the_slope() {
        let point = PointFix {
            position: [1.0, 2.0, 100.05],
            covariance: [[4e-6, 0.0, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 9e-6]],
            sigma_z: 3e-3,
        };
        let flat = CutFill::at_tooth(ToothName::Centre, &point, 100.0, [0.0, 0.0], 0.03, 0.03)
            .expect("valid");
        assert!((flat.delta_m - 0.05).abs() < 1e-12 && flat.label == CutFillLabel::Cut);
        assert!((flat.sigma_m - 3e-3).abs() < 1e-15);
        // A 1:2 side slope in x: σ² = 0.25·4e-6 + 9e-6.
        let sloped = CutFill::at_tooth(ToothName::Centre, &point, 100.0, [0.5, 0.0], 0.03, 0.03)
            .expect("valid");
        assert!((sloped.sigma_m - 1e-5f64.sqrt()).abs() < 1e-15);
    }

    fn teeth(sigma_z: f64) -> Teeth {
        let p = PointFix {
            position: [0.0; 3],
            covariance: [[0.0; 3], [0.0; 3], [0.0, 0.0, sigma_z * sigma_z]],
            sigma_z,
        };
        Teeth {
            left: p,
            centre: p,
            right: p,
        }
    }

    fn design() -> DesignQuery {
        DesignQuery {
            name: "trench".into(),
            station: 10.0,
            offset: 0.0,
            design_elevation: 100.0,
            tolerance_above_m: 0.03,
            tolerance_below_m: 0.02,
        }
    }

    #[test]
    fn status_rules() {
        let mut reasons = vec![Reason::new(ReasonCode::MarkerNotSeen, "no marker")];
        assert_eq!(
            Fix::status_from(None, ToothName::Centre, Some(&design()), &mut reasons),
            Status::NoFix
        );
        assert_eq!(reasons.len(), 1);

        let mut reasons = Vec::new();
        let ok = teeth(0.006);
        assert_eq!(
            Fix::status_from(Some(&ok), ToothName::Centre, Some(&design()), &mut reasons),
            Status::Ok
        );
        // 3 × 7 mm = 21 mm > the 20 mm lower tolerance.
        let loose = teeth(0.007);
        assert_eq!(
            Fix::status_from(Some(&loose), ToothName::Left, Some(&design()), &mut reasons),
            Status::Degraded
        );
        assert_eq!(reasons[0].code, ReasonCode::UncertaintyTooLarge);
        println!("{}", reasons[0].message);
        // Not added twice when re-evaluated.
        Fix::status_from(Some(&loose), ToothName::Left, Some(&design()), &mut reasons);
        assert_eq!(reasons.len(), 1);
        // Without a design there is no tolerance to compare with.
        let mut reasons = Vec::new();
        assert_eq!(
            Fix::status_from(Some(&loose), ToothName::Centre, None, &mut reasons),
            Status::Ok
        );
        let mut reasons = Vec::new();
        assert_eq!(
            Fix::status_from(
                Some(&teeth(f64::NAN)),
                ToothName::Centre,
                Some(&design()),
                &mut reasons
            ),
            Status::Degraded
        );

        let mut reasons = vec![Reason::new(ReasonCode::PotentiometerOutOfRange, "5.1 V")];
        assert_eq!(
            Fix::status_from(Some(&ok), ToothName::Centre, Some(&design()), &mut reasons),
            Status::Degraded
        );
    }

    #[test]
    fn finalise_orders_utilities_and_raises_the_alarm() {
        let mut fix = example();
        fix.reasons.clear();
        fix.utilities.reverse();
        fix.utilities.push(UtilityClearance {
            name: "Gas G-2".into(),
            kind: "gas".into(),
            surface_distance_m: 0.3,
            buffer_m: 0.02,
            clearance_m: 0.28,
            required_m: 0.5,
            level: AlarmLevel::Stop,
        });
        fix.finalise();
        assert_eq!(fix.alarm, AlarmLevel::Stop);
        assert_eq!(fix.utilities[0].name, "Gas G-2");
        assert_eq!(fix.utilities[1].name, "Water main W-3");
        assert_eq!(fix.status, Status::Ok);
        fix.utilities.clear();
        fix.finalise();
        assert_eq!(fix.alarm, AlarmLevel::Clear);
    }

    #[test]
    fn staleness() {
        let mut fix = example();
        fix.reasons.clear();
        fix.finalise();
        assert_eq!(fix.status, Status::Ok);
        assert!(!fix.is_stale(fix.time + 0.2, 0.5));
        assert!(!fix.is_stale(fix.time - 1.0, 0.5));
        assert!(fix.is_stale(fix.time + 0.6, 0.5));
        fix.stamp(fix.time + 0.6, 7, 0.5);
        assert_eq!(fix.sequence, 7);
        assert!((fix.age_s - 0.6).abs() < 1e-6);
        assert_eq!(fix.status, Status::Degraded);
        assert_eq!(fix.reasons[0].code, ReasonCode::Stale);
        let mut none = Fix::no_fix(f64::NAN, 1, Vec::new());
        assert!(none.is_stale(0.0, 1.0));
        none.stamp(10.0, 1, 1.0);
        assert_eq!(none.status, Status::NoFix);
    }
}
