//! From a frame's network solution and the potentiometer's reading to the guidance result (the
//! Fix, `digsight_guidance::fix`): the bucket's kinematics, cut/fill of each tooth against the
//! design, clearance to every utility with its alarm level. Set up once from the site's
//! `[bucket]` and `[guidance]`; the offline `estimate` command and (later) the server share it.

use std::path::Path;

use anyhow::{Context, anyhow};
use digsight_guidance::design::{Design, DesignQuery as DesignAnswer};
use digsight_guidance::fix::{CutFill, DesignQuery, Fix, Reason, ReasonCode, ToothName};
use digsight_guidance::kinematics::{AngleMap, AnglePolynomial, BucketModel, ToothPoint};
use digsight_guidance::utilities::{AlarmThresholds, BucketGeometry, UtilityAlarms, UtilityMap};
use digsight_network::{Network, NodeId, Solution};

use crate::calibration_files::StickFile;
use crate::site::{GuidanceConfig, SiteConfig};

/// How many utilities a Fix lists, nearest first.
const LISTED_UTILITIES: usize = 5;

pub struct Guidance {
    /// The body whose frame is the bucket-pin frame.
    pin_body: NodeId,
    model: BucketModel,
    reading_sigma: f64,
    design: Option<Design>,
    utilities: UtilityMap,
    alarms: UtilityAlarms,
    thresholds: AlarmThresholds,
    k_sigma: f64,
    stuck: StuckReading,
}

/// Watches for a reading that repeats exactly: (its bits, when it started, how many times).
#[derive(Debug, Clone, Default)]
struct StuckReading {
    after_s: f64,
    last: Option<(u64, f64, u32)>,
}

/// A stuck reading must also have repeated this many times (one repeat over a long gap is no
/// evidence).
const STUCK_MIN_REPEATS: u32 = 5;

impl StuckReading {
    /// Takes this frame's reading; how long it has been stuck, if it counts as stuck.
    fn observe(&mut self, reading: f64, time: f64) -> Option<f64> {
        let bits = reading.to_bits();
        let (since, count) = match self.last {
            Some((b, since, count)) if b == bits => (since, count + 1),
            _ => (time, 1),
        };
        self.last = Some((bits, since, count));
        let held = time - since;
        (self.after_s > 0.0 && held >= self.after_s && count >= STUCK_MIN_REPEATS).then_some(held)
    }
}

impl Guidance {
    /// None when the site has no `[bucket]`: there are no teeth to guide.
    pub fn new(site: &SiteConfig, pin_body: Option<NodeId>) -> anyhow::Result<Option<Guidance>> {
        let Some(bucket) = &site.bucket else {
            return Ok(None);
        };
        let file = site.path.display();
        let pin_body = pin_body.ok_or_else(|| {
            anyhow!(
                "{file}: bucket.body: {:?} is not a body of the network",
                bucket.body
            )
        })?;
        let model = bucket_model(&relative(site, &bucket.calibration), bucket.reading_margin)
            .with_context(|| format!("{file}: bucket.calibration"))?;
        let default_guidance = GuidanceConfig {
            design: None,
            utilities: Vec::new(),
            k_sigma: 3.0,
            caution_band_m: 1.0,
            hysteresis_m: 0.1,
        };
        let g = site.guidance.as_ref().unwrap_or(&default_guidance);
        let design = g
            .design
            .as_ref()
            .map(|d| Design::load(&relative(site, d)))
            .transpose()
            .with_context(|| format!("{file}: guidance.design"))?;
        let mut utilities = UtilityMap::default();
        for (i, u) in g.utilities.iter().enumerate() {
            let map = UtilityMap::load(relative(site, u))
                .with_context(|| format!("{file}: guidance.utilities[{i}]"))?;
            utilities.merge(map);
        }
        let thresholds = AlarmThresholds {
            caution_band_m: g.caution_band_m,
            hysteresis_m: g.hysteresis_m,
            ..AlarmThresholds::default()
        };
        Ok(Some(Guidance {
            pin_body,
            alarms: UtilityAlarms::new(utilities.len(), thresholds),
            model,
            reading_sigma: bucket.potentiometer_sigma,
            design,
            utilities,
            thresholds,
            k_sigma: g.k_sigma,
            stuck: StuckReading {
                after_s: bucket.stuck_after_s,
                last: None,
            },
        }))
    }

    /// Grades against another design from the next frame on.
    pub fn set_design(&mut self, design: Design) {
        self.design = Some(design);
    }

    /// The Fix of one frame. `solution` is None when no marker was seen (`net` is the network
    /// it was solved on, for the names in the reasons); `reading` None when the potentiometer
    /// gave nothing for this frame.
    pub fn fix(
        &mut self,
        time: f64,
        frame: u64,
        net: &Network,
        solution: Option<&Solution>,
        reading: Option<f64>,
        cameras_down: &[String],
    ) -> Fix {
        let mut fix = self.fix_of(time, frame, net, solution, reading);
        for camera in cameras_down {
            fix.reasons.push(Reason::new(
                ReasonCode::CameraDown,
                format!("camera {camera} delivered no image"),
            ));
        }
        fix.finalise();
        fix
    }

    fn fix_of(
        &mut self,
        time: f64,
        frame: u64,
        net: &Network,
        solution: Option<&Solution>,
        reading: Option<f64>,
    ) -> Fix {
        let no_fix =
            |code, message: &str| Fix::no_fix(time, frame, vec![Reason::new(code, message)]);
        let Some(solution) = solution else {
            return no_fix(ReasonCode::MarkerNotSeen, "no marker was seen");
        };
        let (Some(pose), Some(covariance)) = (
            solution.pose(self.pin_body),
            solution.covariance(self.pin_body),
        ) else {
            // Seen but refused by the gate is not "not seen": name what was rejected.
            let stick = format!(
                "the stick ({})",
                net.node(self.pin_body).map_or("?", |n| n.name.as_str())
            );
            return match cut_off_reason(net, solution, &[(&stick, self.pin_body)]) {
                Some(why) => no_fix(ReasonCode::SolveRejected, &why),
                None => no_fix(ReasonCode::MarkerNotSeen, "the stick was not located"),
            };
        };
        if let Some(why) = contested(solution) {
            return no_fix(ReasonCode::SolveRejected, &why);
        }
        let Some(reading) = reading else {
            return no_fix(
                ReasonCode::PotentiometerOutOfRange,
                "no potentiometer reading for this frame",
            );
        };
        let kinematics =
            match self
                .model
                .kinematics(&pose, &covariance, reading, self.reading_sigma)
            {
                Ok(k) => k,
                Err(e) => return no_fix(ReasonCode::PotentiometerOutOfRange, &e.to_string()),
            };
        let mut fix = Fix::from_kinematics(time, frame, &kinematics);
        if let Some(held) = self.stuck.observe(reading, time) {
            fix.reasons.push(Reason::new(
                ReasonCode::PotentiometerStuck,
                format!("the potentiometer has read exactly {reading} for {held:.1} s"),
            ));
        }
        fix.rms_reprojection_px = Some(solution.rms_px());
        fix.observations = solution
            .observations()
            .iter()
            .filter(|o| o.status == digsight_network::ObservationStatus::Inlier)
            .count() as u64;
        if let Some(teeth) = fix.teeth {
            self.grade(&mut fix, &teeth);
            self.clear(&mut fix, &teeth, time);
        }
        fix
    }

    /// Cut/fill of every tooth and the design at the reference tooth.
    fn grade(&self, fix: &mut Fix, teeth: &digsight_guidance::fix::Teeth) {
        let Some(design) = &self.design else {
            fix.reasons
                .push(Reason::new(ReasonCode::NoDesign, "no design is loaded"));
            return;
        };
        let tolerance = design.tolerance();
        let mut outside = Vec::new();
        for tooth in ToothName::ALL {
            let point = teeth.get(tooth);
            let q = design.query(nalgebra::Point3::from(point.position));
            let Some(z) = q.design_elevation else {
                outside.push(tooth);
                continue;
            };
            if !q.inside {
                outside.push(tooth);
            }
            let gradient = self.gradient(design, &q);
            if let Ok(c) =
                CutFill::at_tooth(tooth, point, z, gradient, tolerance.above, tolerance.below)
            {
                fix.cut_fill.push(c);
            }
            if tooth == fix.reference_tooth {
                fix.design = reference_design(design, &q);
                // The design's cross-slope is dz/d(offset) with offset + left; the bucket's
                // runs left → right, i.e. towards − offset.
                fix.design_cross_slope = q.design_cross_slope.map(|s| -s);
            }
        }
        if !outside.is_empty() {
            let names: Vec<String> = outside
                .iter()
                .map(|t| format!("{t:?}").to_lowercase())
                .collect();
            fix.reasons.push(Reason::new(
                ReasonCode::OutsideDesign,
                format!("tooth {} beyond the design's extents", names.join(", ")),
            ));
        }
    }

    /// `∇z_design` in the plan (∂z/∂x, ∂z/∂y): the grade along the alignment's heading plus the
    /// cross-slope along its left normal; zero where the design gives neither.
    fn gradient(&self, design: &Design, q: &DesignAnswer) -> [f64; 2] {
        let heading = q
            .station
            .and_then(|s| design.alignment()?.point_at(s))
            .map(|(_, h)| h);
        match heading {
            Some(h) => {
                let (grade, cross) = (
                    q.design_grade.unwrap_or(0.0),
                    q.design_cross_slope.unwrap_or(0.0),
                );
                let (t, n) = ([h.cos(), h.sin()], [-h.sin(), h.cos()]);
                [grade * t[0] + cross * n[0], grade * t[1] + cross * n[1]]
            }
            None => [0.0, 0.0],
        }
    }

    /// Clearance to every utility, alarm levels with hysteresis.
    fn clear(&mut self, fix: &mut Fix, teeth: &digsight_guidance::fix::Teeth, time: f64) {
        if self.utilities.is_empty() {
            return;
        }
        let bucket = BucketGeometry::from_fix_teeth(teeth, 0.0);
        let mut clearances =
            self.utilities
                .clearances_with(&bucket, self.k_sigma, &self.thresholds);
        self.alarms.update(&mut clearances, time);
        fix.utilities = clearances
            .iter()
            .take(LISTED_UTILITIES)
            .map(|c| c.to_fix())
            .collect();
    }
}

fn reference_design(design: &Design, q: &DesignAnswer) -> Option<DesignQuery> {
    let tolerance = design.tolerance();
    Some(DesignQuery {
        name: design.name.clone(),
        station: q.station?,
        offset: q.offset?,
        design_elevation: q.design_elevation?,
        tolerance_above_m: tolerance.above,
        tolerance_below_m: tolerance.below,
    })
}

fn relative(site: &SiteConfig, file: &Path) -> std::path::PathBuf {
    site.path
        .parent()
        .map_or_else(|| file.to_owned(), |dir| dir.join(file))
}

/// The bucket model from a stick calibration file: its teeth and its potentiometer polynomial.
fn bucket_model(path: &Path, reading_margin: f64) -> anyhow::Result<BucketModel> {
    bucket_model_of(path, &StickFile::load(path)?, reading_margin)
}

/// [`bucket_model`] of a stick calibration file already read from `path`.
pub(crate) fn bucket_model_of(
    path: &Path,
    stick: &StickFile,
    reading_margin: f64,
) -> anyhow::Result<BucketModel> {
    let pot = stick.potentiometer.as_ref().ok_or_else(|| {
        anyhow!(
            "{}: potentiometer: the file has no bucket-angle map (calibrate with potentiometer \
             readings in sensors.jsonl)",
            path.display()
        )
    })?;
    let angle = AnglePolynomial::new(
        pot.coefficients.clone(),
        (pot.reading_range[0], pot.reading_range[1]),
    )
    .with_context(|| format!("{}: potentiometer", path.display()))?;
    let tooth = |t: &crate::calibration_files::Tooth| ToothPoint {
        position_bucket: t.position,
        covariance: t.covariance,
    };
    let model = BucketModel {
        angle: AngleMap::Polynomial(angle),
        teeth: [
            tooth(&stick.teeth.left),
            tooth(&stick.teeth.centre),
            tooth(&stick.teeth.right),
        ],
        // The fit's residual is the map's own uncertainty at any reading.
        angle_sigma: pot.residual_rms_rad,
        reading_margin,
    };
    model
        .validate()
        .with_context(|| format!("{}: the bucket model", path.display()))?;
    Ok(model)
}

/// Why these unobserved nodes have no estimate when the χ² gate is the reason: "NAMES cut off
/// from the world: the χ² gate rejected camera …: FAMILY id N (marker …) at χ² X > GATE; …",
/// every rejection that lay on a path linking one of them to the world
/// ([`Solution::cut_off_by`]), once each; None if no rejection cut any of them off.
pub(crate) fn cut_off_reason(
    net: &Network,
    solution: &Solution,
    nodes: &[(&str, NodeId)],
) -> Option<String> {
    let mut rejections = Vec::new();
    let mut names = Vec::new();
    for (name, node) in nodes {
        let by = solution.cut_off_by(*node);
        if by.is_empty() {
            continue;
        }
        names.push(*name);
        for r in by {
            if !rejections.contains(&r) {
                rejections.push(r);
            }
        }
    }
    if rejections.is_empty() {
        return None;
    }
    let listed: Vec<String> = rejections
        .iter()
        .map(|r| r.describe(net, solution.gate_chi2()))
        .collect();
    Some(format!(
        "{} cut off from the world: the χ² gate rejected {}",
        names.join(", "),
        listed.join("; ")
    ))
}

/// A sighting the solve rejected that no other sighting of its marker outvotes: two sightings
/// disagree (a second tag with the same id, a reflection) and nothing tells which is right, so
/// the pose the solve kept may be the wrong one. Confirmed by two or more inliers, the rejected
/// sighting is an outlier and the estimate stands.
fn contested(solution: &Solution) -> Option<String> {
    let inlier = digsight_network::ObservationStatus::Inlier;
    solution.rejected().iter().find_map(|r| {
        let confirming = solution
            .observations()
            .iter()
            .filter(|o| o.marker == r.marker && o.status == inlier)
            .count();
        (confirming < 2).then(|| {
            format!(
                "sightings of tag {} disagree (one rejected, χ² {:.0}) and none outvotes the \
                 other: which is right cannot be told",
                r.tag_id, r.chi2
            )
        })
    })
}

#[cfg(test)]
mod stuck_tests {
    use super::*;

    #[test]
    fn a_reading_repeated_exactly_for_the_window_is_stuck_and_a_change_clears_it() {
        let mut s = StuckReading {
            after_s: 2.0,
            last: None,
        };
        // 10 Hz: stuck once 2 s have passed with at least 5 repeats.
        let held: Vec<Option<f64>> = (0..25).map(|k| s.observe(0.25, k as f64 * 0.1)).collect();
        assert!(held[..20].iter().all(Option::is_none), "{held:?}");
        assert!(held[20..].iter().all(Option::is_some), "{held:?}");
        assert_eq!(
            s.observe(0.2500001, 2.5),
            None,
            "any change is a live sensor"
        );
        // One repeat across a long gap is no evidence.
        let mut gap = StuckReading {
            after_s: 2.0,
            last: None,
        };
        assert_eq!(gap.observe(0.3, 0.0), None);
        assert_eq!(gap.observe(0.3, 5.0), None);
        // 0 disables it.
        let mut off = StuckReading::default();
        assert!((0..100).all(|k| off.observe(0.25, k as f64).is_none()));
    }
}
