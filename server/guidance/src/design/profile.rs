//! Vertical profile: PVIs (station, elevation) joined by straight grades, with a symmetric
//! parabolic vertical curve of horizontal length `curve_length` centred on a PVI.
//!
//! On a curve of length L at PVI (s_i, z_i) between grades g1 (in) and g2 (out), with
//! x = s − (s_i − L/2): z = z_i − g1·L/2 + g1·x + (g2 − g1)·x²/(2L), grade = g1 + (g2 − g1)·x/L.
//!
//! LandXML `CircCurve` (a circular vertical curve of radius R) is carried as the parabola of
//! the same length: the two differ by x⁴/(8R³) at distance x from the tangent point — 0.2 mm
//! for x = 50 m, R = 1500 m — well below the trench tolerance.
//!
//! Grades are ratios (rise over run, 0.01 = 1 %).

use super::MAX_SAMPLES_PER_SPAN;

/// A point of vertical intersection; `curve_length` 0 = a sharp grade break.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pvi {
    pub station: f64,
    pub elevation: f64,
    pub curve_length: f64,
}

/// Why a list of PVIs is not a profile; the index is the PVI's position in the list.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileError {
    #[error("a profile needs at least 2 PVIs, found {0}")]
    TooFew(usize),
    #[error("PVI {0}: station {1} does not increase over the previous one")]
    NotIncreasing(usize, f64),
    #[error("PVI {0}: a number is not finite or a curve length is negative")]
    NotFinite(usize),
    #[error("PVI {0}: a vertical curve at the first or last PVI has no grade on one side")]
    CurveAtEnd(usize),
    #[error("PVI {0}: its vertical curve overlaps the neighbouring PVI's curve or passes it")]
    Overlap(usize),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    pvis: Vec<Pvi>,
    /// Grade of each tangent i → i+1.
    grades: Vec<f64>,
}

impl Profile {
    pub fn new(pvis: Vec<Pvi>) -> Result<Profile, ProfileError> {
        if pvis.len() < 2 {
            return Err(ProfileError::TooFew(pvis.len()));
        }
        for (i, p) in pvis.iter().enumerate() {
            let finite = p.station.is_finite() && p.elevation.is_finite();
            if !finite || !p.curve_length.is_finite() || p.curve_length < 0.0 {
                return Err(ProfileError::NotFinite(i));
            }
            if i > 0 && p.station <= pvis[i - 1].station {
                return Err(ProfileError::NotIncreasing(i, p.station));
            }
        }
        let last = pvis.len() - 1;
        if pvis[0].curve_length > 0.0 || pvis[last].curve_length > 0.0 {
            let i = if pvis[0].curve_length > 0.0 { 0 } else { last };
            return Err(ProfileError::CurveAtEnd(i));
        }
        for i in 1..pvis.len() {
            let room = pvis[i].station - pvis[i - 1].station;
            // A millimetre of slack: exports round curves that meet tangent-to-tangent.
            if 0.5 * (pvis[i].curve_length + pvis[i - 1].curve_length) > room + 1e-3 {
                return Err(ProfileError::Overlap(i));
            }
        }
        let grades = pvis
            .windows(2)
            .map(|w| (w[1].elevation - w[0].elevation) / (w[1].station - w[0].station))
            .collect();
        Ok(Profile { pvis, grades })
    }

    pub fn pvis(&self) -> &[Pvi] {
        &self.pvis
    }

    pub fn sta_start(&self) -> f64 {
        self.pvis[0].station
    }

    pub fn sta_end(&self) -> f64 {
        self.pvis[self.pvis.len() - 1].station
    }

    /// Elevation and grade at a station; None outside [first PVI, last PVI].
    pub fn at(&self, station: f64) -> Option<(f64, f64)> {
        if !(self.sta_start()..=self.sta_end()).contains(&station) {
            return None;
        }
        if let Some(on_curve) = self.on_curve(station) {
            return Some(on_curve);
        }
        let i = (self.pvis.partition_point(|p| p.station <= station).max(1) - 1)
            .min(self.grades.len() - 1);
        let g = self.grades[i];
        Some((
            self.pvis[i].elevation + g * (station - self.pvis[i].station),
            g,
        ))
    }

    pub fn elevation(&self, station: f64) -> Option<f64> {
        self.at(station).map(|(z, _)| z)
    }

    pub fn grade(&self, station: f64) -> Option<f64> {
        self.at(station).map(|(_, g)| g)
    }

    fn on_curve(&self, station: f64) -> Option<(f64, f64)> {
        (1..self.pvis.len() - 1).find_map(|i| {
            let p = self.pvis[i];
            let l = p.curve_length;
            let x = station - (p.station - 0.5 * l);
            if l <= 0.0 || !(0.0..=l).contains(&x) {
                return None;
            }
            let (g1, g2) = (self.grades[i - 1], self.grades[i]);
            let z = p.elevation - g1 * 0.5 * l + g1 * x + (g2 - g1) * x * x / (2.0 * l);
            Some((z, g1 + (g2 - g1) * x / l))
        })
    }

    /// (station, elevation) every ≤ `step` m and at every PVI; a span between PVIs longer than
    /// [`super::MAX_SAMPLES_PER_SPAN`] steps is sampled that many times, more coarsely.
    pub fn sample(&self, step: f64) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        for w in self.pvis.windows(2) {
            let n = ((w[1].station - w[0].station) / step)
                .ceil()
                .max(1.0)
                .min(MAX_SAMPLES_PER_SPAN as f64) as usize;
            for k in 0..n {
                let s = w[0].station + (w[1].station - w[0].station) * k as f64 / n as f64;
                out.extend(self.elevation(s).map(|z| (s, z)));
            }
        }
        let end = self.sta_end();
        out.extend(self.elevation(end).map(|z| (end, z)));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pvi(station: f64, elevation: f64, curve_length: f64) -> Pvi {
        Pvi {
            station,
            elevation,
            curve_length,
        }
    }

    #[test]
    fn parabola_between_two_grades() {
        // +2 % then −2 %, a 20 m curve at station 50 (z 11): BVC 40 (z 10.8), EVC 60 (10.8).
        let p = Profile::new(vec![
            pvi(0.0, 10.0, 0.0),
            pvi(50.0, 11.0, 20.0),
            pvi(100.0, 10.0, 0.0),
        ])
        .unwrap();
        assert!((p.elevation(40.0).unwrap() - 10.8).abs() < 1e-12);
        // Mid-curve: 11 − (g1 − g2)·L/8 = 11 − 0.04·20/8 = 10.9.
        assert!((p.elevation(50.0).unwrap() - 10.9).abs() < 1e-12);
        assert!(p.grade(50.0).unwrap().abs() < 1e-12);
        assert!((p.elevation(80.0).unwrap() - 10.4).abs() < 1e-12);
        assert!(p.elevation(100.1).is_none());
    }

    #[test]
    fn an_absurd_station_range_is_sampled_in_bounded_time() {
        // Found by fuzzing: a trench profile ending at station 1e26 hung the design view.
        let p = Profile::new(vec![pvi(0.0, -1.0, 0.0), pvi(1e26, -1.17, 0.0)]).unwrap();
        let samples = p.sample(1.0);
        assert!(
            samples.len() <= MAX_SAMPLES_PER_SPAN + 1,
            "{}",
            samples.len()
        );
        assert_eq!(samples.last().map(|s| s.0), Some(1e26));
    }

    #[test]
    fn bad_profiles() {
        assert_eq!(
            Profile::new(vec![pvi(0.0, 1.0, 0.0)]),
            Err(ProfileError::TooFew(1))
        );
        let e = Profile::new(vec![
            pvi(0.0, 1.0, 0.0),
            pvi(5.0, 1.0, 12.0),
            pvi(10.0, 1.0, 0.0),
        ]);
        assert_eq!(e, Err(ProfileError::Overlap(1)));
    }
}
