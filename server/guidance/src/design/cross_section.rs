//! Design cross-sections: at a few stations, the design surface across the alignment as
//! (offset, elevation) vertices, offset + left (digsight's convention, see `alignment`).
//!
//! Between two sections the design is interpolated linearly in station at equal offset: the
//! elevation at (s, o) is the blend of the two sections' elevations at o. Outside the first
//! and last sections' stations, or outside a section's offset range, there is no design.

/// One section: vertices sorted by increasing offset.
#[derive(Debug, Clone, PartialEq)]
pub struct CrossSection {
    pub station: f64,
    pub name: String,
    points: Vec<(f64, f64)>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CrossSectionError {
    #[error("a cross-section needs at least 2 (offset, elevation) points, found {0}")]
    TooFewPoints(usize),
    #[error("two points at the same offset {0}: a vertical step has no single elevation")]
    DuplicateOffset(f64),
    #[error("two cross-sections at station {0}")]
    DuplicateStation(f64),
}

impl CrossSection {
    /// A section from its points in any order (they are sorted by offset).
    pub fn new(
        station: f64,
        name: &str,
        mut points: Vec<(f64, f64)>,
    ) -> Result<CrossSection, CrossSectionError> {
        if points.len() < 2 {
            return Err(CrossSectionError::TooFewPoints(points.len()));
        }
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        if let Some(w) = points.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(CrossSectionError::DuplicateOffset(w[0].0));
        }
        Ok(CrossSection {
            station,
            name: name.into(),
            points,
        })
    }

    pub fn points(&self) -> &[(f64, f64)] {
        &self.points
    }

    /// Offset range (left-most is the largest offset).
    pub fn offset_range(&self) -> (f64, f64) {
        (self.points[0].0, self.points[self.points.len() - 1].0)
    }

    /// Elevation and cross slope dz/d(offset) at an offset; None outside the section.
    pub fn at(&self, offset: f64) -> Option<(f64, f64)> {
        let (lo, hi) = self.offset_range();
        if !(lo..=hi).contains(&offset) {
            return None;
        }
        let i =
            (self.points.partition_point(|p| p.0 <= offset).max(1) - 1).min(self.points.len() - 2);
        let (a, b) = (self.points[i], self.points[i + 1]);
        let slope = (b.1 - a.1) / (b.0 - a.0);
        Some((a.1 + slope * (offset - a.0), slope))
    }
}

/// Sections ordered by station.
#[derive(Debug, Clone, PartialEq)]
pub struct CrossSections {
    sections: Vec<CrossSection>,
}

impl CrossSections {
    pub fn new(mut sections: Vec<CrossSection>) -> Result<CrossSections, CrossSectionError> {
        sections.sort_by(|a, b| a.station.total_cmp(&b.station));
        if let Some(w) = sections.windows(2).find(|w| w[0].station == w[1].station) {
            return Err(CrossSectionError::DuplicateStation(w[0].station));
        }
        Ok(CrossSections { sections })
    }

    pub fn sections(&self) -> &[CrossSection] {
        &self.sections
    }

    pub fn station_range(&self) -> Option<(f64, f64)> {
        Some((
            self.sections.first()?.station,
            self.sections.last()?.station,
        ))
    }

    /// Design elevation and cross slope at (station, offset), interpolated between the
    /// neighbouring sections; None outside them.
    pub fn at(&self, station: f64, offset: f64) -> Option<(f64, f64)> {
        let (first, last) = self.station_range()?;
        if !(first..=last).contains(&station) {
            return None;
        }
        if self.sections.len() == 1 {
            return self.sections[0].at(offset);
        }
        let i = (self
            .sections
            .partition_point(|s| s.station <= station)
            .max(1)
            - 1)
        .min(self.sections.len() - 2);
        let (a, b) = (&self.sections[i], &self.sections[i + 1]);
        let t = (station - a.station) / (b.station - a.station);
        let (za, sa) = a.at(offset)?;
        let (zb, sb) = b.at(offset)?;
        Some((za + t * (zb - za), sa + t * (sb - sa)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_between_sections() {
        let a = CrossSection::new(0.0, "a", vec![(-2.0, 1.0), (0.0, 0.0), (2.0, 1.0)]).unwrap();
        let b = CrossSection::new(10.0, "b", vec![(2.0, 0.0), (-2.0, -1.0)]).unwrap();
        let s = CrossSections::new(vec![b, a]).unwrap();
        let (z, slope) = s.at(5.0, 1.0).unwrap();
        // a: 0.5 (slope 0.5); b: −0.25 (slope 0.25) → 0.125, slope 0.375.
        assert!((z - 0.125).abs() < 1e-12 && (slope - 0.375).abs() < 1e-12);
        assert!(s.at(5.0, 2.5).is_none() && s.at(10.5, 0.0).is_none());
        assert_eq!(
            CrossSection::new(0.0, "c", vec![(1.0, 0.0)]),
            Err(CrossSectionError::TooFewPoints(1))
        );
    }
}
