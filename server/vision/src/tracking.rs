//! Tag tracking: between full-frame searches, detect only in regions of interest around each
//! tag's predicted position.
//!
//! A frame's detection costs about its area, and on a grade-control camera the tags cover a few
//! percent of it; the rest is sky, ground and steel searched again every frame for tags that are
//! not there. A [`Tracker`] predicts where each tag seen last will be (its last corners moved by
//! its image velocity over the time since), and the detector reads only boxes around those
//! predictions. Two rules keep it from missing anything a full search would find:
//!
//! - **a tag missing from its region** (moved further than the margin, occluded, decoded wrong)
//!   sends the same frame through a full search at once, so a tracked tag that is still in the
//!   image is never lost for a frame; a tag the full search does not find either is dropped;
//! - **a full search on a schedule**: never more than `max_search_gap_s` apart (the next frame's
//!   time is predicted from the last interval, and the full search runs on the last frame before
//!   the gap would be exceeded), so a tag that comes into view is found within that gap.
//!
//! The schedule runs on capture times, not on the clock, so a recorded sequence detects the same
//! way every time it is played.

use image::GrayImage;
use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

use crate::detection::{Detection, Detector, DetectorError};
use crate::family::TagFamily;

/// How the tracker searches (site file `[tracking]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackingSettings {
    /// Off: every frame is searched whole.
    pub enabled: bool,
    /// The longest time between two full-frame searches (s): the bound on finding a tag that
    /// comes into view, or one lost and come back.
    pub max_search_gap_s: f64,
    /// A region reaches this many of the tag's own sizes past its predicted corners…
    pub margin_tag_sizes: f64,
    /// …and at least this many pixels (the detector needs the tag's white border and a few of
    /// its 4×4-pixel threshold tiles around it).
    pub min_margin_px: f64,
    /// Above this share of the image the regions are not worth it: the frame is searched whole.
    pub max_region_fraction: f64,
    /// A tag last seen longer ago than this (s) is predicted where it was, without velocity.
    pub max_velocity_age_s: f64,
}

impl Default for TrackingSettings {
    fn default() -> Self {
        TrackingSettings {
            enabled: true,
            max_search_gap_s: 0.2,
            margin_tag_sizes: 1.0,
            min_margin_px: 24.0,
            max_region_fraction: 0.5,
            max_velocity_age_s: 0.5,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("tracking setting `{field}` = {value}: expected {expected}")]
pub struct TrackingSettingError {
    pub field: &'static str,
    pub value: f64,
    pub expected: &'static str,
}

impl TrackingSettings {
    pub fn validate(&self) -> Result<(), TrackingSettingError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let checks = [
            (
                "max_search_gap_s",
                self.max_search_gap_s,
                positive(self.max_search_gap_s),
                "a positive time in seconds",
            ),
            (
                "margin_tag_sizes",
                self.margin_tag_sizes,
                self.margin_tag_sizes.is_finite() && self.margin_tag_sizes >= 0.25,
                "at least 0.25 (a quarter of the tag's size)",
            ),
            (
                "min_margin_px",
                self.min_margin_px,
                self.min_margin_px.is_finite() && self.min_margin_px >= 8.0,
                "at least 8 pixels",
            ),
            (
                "max_region_fraction",
                self.max_region_fraction,
                positive(self.max_region_fraction) && self.max_region_fraction <= 1.0,
                "a share of the image in (0, 1]",
            ),
            (
                "max_velocity_age_s",
                self.max_velocity_age_s,
                self.max_velocity_age_s.is_finite() && self.max_velocity_age_s >= 0.0,
                "a time in seconds, 0 or more",
            ),
        ];
        match checks.into_iter().find(|c| !c.2) {
            Some((field, value, _, expected)) => Err(TrackingSettingError {
                field,
                value,
                expected,
            }),
            None => Ok(()),
        }
    }
}

/// A rectangle of the image, in whole pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Region {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl Region {
    fn right(&self) -> u32 {
        self.x + self.width
    }
    fn bottom(&self) -> u32 {
        self.y + self.height
    }
    pub fn area(&self) -> u64 {
        u64::from(self.width) * u64::from(self.height)
    }
    /// The two overlap or touch.
    fn meets(&self, other: &Region) -> bool {
        self.x <= other.right()
            && other.x <= self.right()
            && self.y <= other.bottom()
            && other.y <= self.bottom()
    }
    fn union(&self, other: &Region) -> Region {
        let x = self.x.min(other.x);
        let y = self.y.min(other.y);
        Region {
            x,
            y,
            width: self.right().max(other.right()) - x,
            height: self.bottom().max(other.bottom()) - y,
        }
    }
}

/// What a frame is searched in.
#[derive(Debug, Clone, PartialEq)]
pub enum Search {
    Full(FullReason),
    Regions(Vec<Region>),
}

/// Why a frame was searched whole.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FullReason {
    Disabled,
    /// The first frame, or a frame older than the last (a restart).
    Start,
    /// Nothing to track.
    NoTracks,
    /// The schedule: the next frame would be past `max_search_gap_s`.
    Scheduled,
    /// The regions would cover too much of the image.
    LargeRegions,
    /// A tracked tag was not found in its region (this frame's second search).
    TagMissing,
}

/// Counts of what the tracker did, for benches and the server's status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct TrackerStats {
    pub frames: u64,
    /// Frames searched only in regions.
    pub region_searches: u64,
    /// Frames searched whole (on the schedule, at a start, with nothing tracked, …)…
    pub full_searches: u64,
    /// …of which after a tracked tag was missing from its region.
    pub missing_fallbacks: u64,
}

#[derive(Debug, Clone)]
struct Track {
    family: TagFamily,
    id: u32,
    corners: [Point2<f64>; 4],
    time: f64,
    /// Image velocity of the tag's centre, px/s (zero until it was seen twice).
    velocity: Vector2<f64>,
}

impl Track {
    fn centre(&self) -> Point2<f64> {
        centre(&self.corners)
    }
}

fn centre(c: &[Point2<f64>; 4]) -> Point2<f64> {
    Point2::from((c[0].coords + c[1].coords + c[2].coords + c[3].coords) / 4.0)
}

/// One camera's tracker. Not shared: each camera's detector has its own.
#[derive(Debug, Clone)]
pub struct Tracker {
    settings: TrackingSettings,
    tracks: Vec<Track>,
    last_full: Option<f64>,
    last_time: Option<f64>,
    /// The last interval between frames (s), to tell whether the next would be too late.
    period: f64,
    stats: TrackerStats,
    last_search: Option<Search>,
}

impl Tracker {
    pub fn new(settings: TrackingSettings) -> Result<Tracker, TrackingSettingError> {
        settings.validate()?;
        Ok(Tracker {
            settings,
            tracks: Vec::new(),
            last_full: None,
            last_time: None,
            period: 0.0,
            stats: TrackerStats::default(),
            last_search: None,
        })
    }

    pub fn settings(&self) -> &TrackingSettings {
        &self.settings
    }

    pub fn stats(&self) -> TrackerStats {
        self.stats
    }

    /// How the last frame was searched (its final search, when a missing tag made it two).
    pub fn last_search(&self) -> Option<&Search> {
        self.last_search.as_ref()
    }

    /// Forgets every track: the next frame is searched whole.
    pub fn reset(&mut self) {
        self.tracks.clear();
        self.last_full = None;
        self.last_time = None;
        self.period = 0.0;
    }

    /// Detects the tags of the frame captured at `time` (s): in regions around the tracked
    /// tags when it can, the whole image when it must (see the module's rules).
    pub fn detect(
        &mut self,
        detector: &mut Detector,
        image: &GrayImage,
        time: f64,
    ) -> Result<Vec<Detection>, DetectorError> {
        let mut search = self.plan(time, image.width(), image.height(), detector);
        let found = match &search {
            Search::Full(_) => detector.detect(image)?,
            Search::Regions(regions) => {
                let found = detector.detect_regions(image, regions)?;
                if self.all_found(&found) {
                    found
                } else {
                    search = Search::Full(FullReason::TagMissing);
                    detector.detect(image)?
                }
            }
        };
        self.record(time, &search, &found);
        Ok(found)
    }

    /// Where to search the frame captured at `time` (s).
    pub fn plan(&self, time: f64, width: u32, height: u32, detector: &Detector) -> Search {
        if !self.settings.enabled {
            return Search::Full(FullReason::Disabled);
        }
        let (Some(last_full), Some(last_time)) = (self.last_full, self.last_time) else {
            return Search::Full(FullReason::Start);
        };
        if !(time.is_finite() && time > last_time) {
            return Search::Full(FullReason::Start);
        }
        if self.tracks.is_empty() {
            return Search::Full(FullReason::NoTracks);
        }
        // The frame after this one, if this one were not searched whole.
        let period = self.period.max(time - last_time);
        if time + period - last_full > self.settings.max_search_gap_s {
            return Search::Full(FullReason::Scheduled);
        }
        let regions = self.regions(time, width, height, detector.settings().quad_decimate);
        let covered: u64 = regions.iter().map(Region::area).sum();
        if covered as f64 > self.settings.max_region_fraction * f64::from(width) * f64::from(height)
        {
            return Search::Full(FullReason::LargeRegions);
        }
        Search::Regions(regions)
    }

    /// The tracked tags' regions, merged where they meet.
    fn regions(&self, time: f64, width: u32, height: u32, decimate: f32) -> Vec<Region> {
        // Regions start and end on the detector's threshold tiles (4 decimated pixels), so a tag
        // inside one is thresholded on the same grid as in a full search.
        let align = (4.0 * f64::from(decimate.max(1.0))).ceil();
        let mut regions: Vec<Region> = self
            .tracks
            .iter()
            .filter_map(|t| {
                let shift = self.predicted_shift(t, time);
                let mut lo = Point2::new(f64::INFINITY, f64::INFINITY);
                let mut hi = Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
                for c in &t.corners {
                    // Both where it was and where it should be: a wrong velocity costs area,
                    // not the tag.
                    for p in [*c, c + shift] {
                        lo = lo.inf(&p);
                        hi = hi.sup(&p);
                    }
                }
                let size = (hi - lo).max().max(1.0);
                let margin =
                    (self.settings.margin_tag_sizes * size).max(self.settings.min_margin_px);
                let x0 = ((lo.x - margin) / align).floor() * align;
                let y0 = ((lo.y - margin) / align).floor() * align;
                let x1 = ((hi.x + margin) / align).ceil() * align;
                let y1 = ((hi.y + margin) / align).ceil() * align;
                let clip = |v: f64, max: u32| v.clamp(0.0, f64::from(max)) as u32;
                let (x0, x1) = (clip(x0, width), clip(x1, width));
                let (y0, y1) = (clip(y0, height), clip(y1, height));
                (x1 > x0 && y1 > y0).then_some(Region {
                    x: x0,
                    y: y0,
                    width: x1 - x0,
                    height: y1 - y0,
                })
            })
            .collect();
        merge(&mut regions);
        regions
    }

    fn predicted_shift(&self, t: &Track, time: f64) -> Vector2<f64> {
        let dt = time - t.time;
        if dt > self.settings.max_velocity_age_s {
            Vector2::zeros()
        } else {
            t.velocity * dt
        }
    }

    /// Every tracked tag is among `found`.
    fn all_found(&self, found: &[Detection]) -> bool {
        self.tracks
            .iter()
            .all(|t| found.iter().any(|d| d.family == t.family && d.id == t.id))
    }

    fn record(&mut self, time: f64, search: &Search, found: &[Detection]) {
        self.stats.frames += 1;
        match search {
            Search::Full(reason) => {
                self.stats.full_searches += 1;
                self.stats.missing_fallbacks += u64::from(*reason == FullReason::TagMissing);
                self.last_full = Some(time);
            }
            Search::Regions(_) => self.stats.region_searches += 1,
        }
        if let Some(last) = self.last_time
            && time > last
        {
            self.period = time - last;
        }
        self.last_time = Some(time);
        self.last_search = Some(search.clone());
        self.update_tracks(time, found);
    }

    /// The tracks become this frame's tags, each keeping the velocity its last sighting gives.
    fn update_tracks(&mut self, time: f64, found: &[Detection]) {
        let old = std::mem::take(&mut self.tracks);
        self.tracks = found
            .iter()
            .map(|d| {
                let now = centre(&d.corners);
                let before = old
                    .iter()
                    .filter(|t| t.family == d.family && t.id == d.id && t.time < time)
                    .min_by(|a, b| {
                        let da = (a.centre() - now).norm_squared();
                        let db = (b.centre() - now).norm_squared();
                        da.total_cmp(&db)
                    });
                let velocity = match before {
                    Some(t) if time - t.time <= self.settings.max_velocity_age_s => {
                        (now - t.centre()) / (time - t.time)
                    }
                    _ => Vector2::zeros(),
                };
                Track {
                    family: d.family,
                    id: d.id,
                    corners: d.corners,
                    time,
                    velocity,
                }
            })
            .collect();
    }
}

/// Merges regions that meet until none do.
fn merge(regions: &mut Vec<Region>) {
    let mut merged = true;
    while merged {
        merged = false;
        'outer: for i in 0..regions.len() {
            for j in i + 1..regions.len() {
                if regions[i].meets(&regions[j]) {
                    regions[i] = regions[i].union(&regions[j]);
                    regions.swap_remove(j);
                    merged = true;
                    break 'outer;
                }
            }
        }
    }
    regions.sort_by_key(|r| (r.y, r.x));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn region(x: u32, y: u32, w: u32, h: u32) -> Region {
        Region {
            x,
            y,
            width: w,
            height: h,
        }
    }

    #[test]
    fn regions_that_meet_are_merged_and_the_others_kept() {
        let mut r = vec![
            region(0, 0, 10, 10),
            region(100, 100, 10, 10),
            region(10, 5, 10, 10),
            region(15, 14, 5, 5),
        ];
        merge(&mut r);
        assert_eq!(r, vec![region(0, 0, 20, 19), region(100, 100, 10, 10)]);
    }

    #[test]
    fn bad_settings_are_refused_naming_the_field() {
        let bad = TrackingSettings {
            max_search_gap_s: 0.0,
            ..TrackingSettings::default()
        };
        let e = Tracker::new(bad).unwrap_err();
        assert_eq!(e.field, "max_search_gap_s");
        let bad = TrackingSettings {
            max_region_fraction: 1.5,
            ..TrackingSettings::default()
        };
        assert!(
            Tracker::new(bad)
                .unwrap_err()
                .to_string()
                .contains("max_region_fraction")
        );
    }
}
