//! Alarm levels from a clearance, with hysteresis so a bucket hovering at a threshold does not
//! make the alarm chatter.
//!
//! Thresholds, for a utility that requires `required` metres:
//! - **Stop** when clearance < required;
//! - **Caution** when clearance < required + caution band (1.0 m by default);
//! - **Clear** otherwise.
//!
//! A level is **raised at once** (the first frame below a threshold). It is **lowered only** when
//! the clearance exceeds the threshold by the hysteresis margin (0.1 m by default) — and, with a
//! hold time, only once that has stayed true for the hold time (0 s by default: the margin alone
//! stops the chatter of noise smaller than it). A clearance that is not a number (a lost fix)
//! counts as Stop: the alarm fails safe.

use super::clearance::UtilityClearance;

/// Ordered: Clear < Caution < Stop. The per-frame result's own type ([`crate::fix`]), so the
/// level decided here is the one the server streams.
pub use crate::fix::AlarmLevel;

/// The thresholds and the hysteresis of the alarm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlarmThresholds {
    /// Caution when the clearance is within this of the required clearance (m).
    pub caution_band_m: f64,
    /// A level is lowered only when the clearance exceeds its threshold by this (m).
    pub hysteresis_m: f64,
    /// …and has done so for this long (s).
    pub hold_s: f64,
}

impl Default for AlarmThresholds {
    fn default() -> Self {
        AlarmThresholds {
            caution_band_m: 1.0,
            hysteresis_m: 0.1,
            hold_s: 0.0,
        }
    }
}

impl AlarmThresholds {
    /// The level of a clearance without hysteresis.
    pub fn level(&self, clearance_m: f64, required_m: f64) -> AlarmLevel {
        if clearance_m.is_nan() || clearance_m < required_m {
            AlarmLevel::Stop
        } else if clearance_m < required_m + self.caution_band_m {
            AlarmLevel::Caution
        } else {
            AlarmLevel::Clear
        }
    }
}

/// One utility's alarm: feed it the clearance each frame.
#[derive(Debug, Clone, PartialEq)]
pub struct AlarmState {
    thresholds: AlarmThresholds,
    level: AlarmLevel,
    /// Since when (s) the clearance has been past a lower level's threshold by the margin.
    lowering_since: Option<f64>,
}

impl AlarmState {
    /// Starts Clear: the first frame raises the level to whatever the clearance says.
    pub fn new(thresholds: AlarmThresholds) -> AlarmState {
        AlarmState {
            thresholds,
            level: AlarmLevel::Clear,
            lowering_since: None,
        }
    }

    pub fn level(&self) -> AlarmLevel {
        self.level
    }

    /// The level after this frame's clearance at time `time_s` (s, any monotonic clock).
    pub fn update(&mut self, clearance_m: f64, required_m: f64, time_s: f64) -> AlarmLevel {
        let raw = self.thresholds.level(clearance_m, required_m);
        if raw > self.level {
            self.level = raw;
            self.lowering_since = None;
            return self.level;
        }
        // The level the clearance would have if it were the margin smaller: lower only to that.
        let lowered = self
            .thresholds
            .level(clearance_m - self.thresholds.hysteresis_m, required_m);
        if lowered >= self.level {
            self.lowering_since = None;
            return self.level;
        }
        let since = *self.lowering_since.get_or_insert(time_s);
        if time_s - since >= self.thresholds.hold_s {
            self.level = lowered;
            self.lowering_since = None;
        }
        self.level
    }
}

/// The alarms of every utility of a map, by utility index.
#[derive(Debug, Clone, PartialEq)]
pub struct UtilityAlarms {
    thresholds: AlarmThresholds,
    states: Vec<AlarmState>,
}

impl UtilityAlarms {
    pub fn new(utility_count: usize, thresholds: AlarmThresholds) -> UtilityAlarms {
        UtilityAlarms {
            thresholds,
            states: vec![AlarmState::new(thresholds); utility_count],
        }
    }

    /// Feeds each utility's clearance and replaces its `level` by the level with hysteresis;
    /// returns the worst level. A utility missing from this frame keeps its level: no news is
    /// not good news.
    pub fn update(&mut self, clearances: &mut [UtilityClearance], time_s: f64) -> AlarmLevel {
        for c in clearances.iter_mut() {
            if c.index >= self.states.len() {
                self.states
                    .resize(c.index + 1, AlarmState::new(self.thresholds));
            }
            c.level = self.states[c.index].update(c.clearance_m, c.required_m, time_s);
        }
        self.worst()
    }

    pub fn worst(&self) -> AlarmLevel {
        self.states
            .iter()
            .map(AlarmState::level)
            .max()
            .unwrap_or(AlarmLevel::Clear)
    }

    /// The level of utility `index` (Clear if unknown).
    pub fn level(&self, index: usize) -> AlarmLevel {
        self.states
            .get(index)
            .map_or(AlarmLevel::Clear, AlarmState::level)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_without_hysteresis() {
        let t = AlarmThresholds::default();
        assert_eq!(t.level(0.49, 0.5), AlarmLevel::Stop);
        assert_eq!(t.level(0.5, 0.5), AlarmLevel::Caution);
        assert_eq!(t.level(1.49, 0.5), AlarmLevel::Caution);
        assert_eq!(t.level(1.5, 0.5), AlarmLevel::Clear);
        assert_eq!(t.level(f64::NAN, 0.5), AlarmLevel::Stop);
        assert!(AlarmLevel::Clear < AlarmLevel::Caution && AlarmLevel::Caution < AlarmLevel::Stop);
    }
}
