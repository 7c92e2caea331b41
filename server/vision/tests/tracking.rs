//! Tag tracking on a rendered 30 Hz sequence (the paper's camera, outdoor renders): what the
//! tracker finds in its regions is what a full search finds, to the same corners after
//! refinement; a tag that jumps out of its region is found in the same frame; one that comes
//! into view, or back from behind an occlusion, within `max_search_gap_s`.

mod common;

use common::*;
use digsight_vision::render::placement::{facing, turned};
use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
use digsight_vision::tracking::{FullReason, Search};
use digsight_vision::{
    Detection, Detector, DetectorSettings, RefineSettings, Tracker, TrackingSettings,
    refine_detections,
};
use nalgebra::Point3;

const RATE_HZ: f64 = 30.0;
const FRAMES: u32 = 36;
/// Tag 2 comes into view at this frame…
const APPEARS: u32 = 7;
/// …tag 0 jumps 1.2 m sideways (a frame dropped, a swing) at this one…
const JUMP: u32 = 15;
/// …and tag 1 is hidden over these frames.
const HIDDEN: std::ops::Range<u32> = 22..26;

fn placed(id: u32, centre: Point3<f64>, yaw_deg: f64) -> PlacedMarker {
    PlacedMarker {
        board: tag36h11(id, 0.46),
        pose: turned(
            &facing(centre, CAMERA_POSITION).unwrap(),
            yaw_deg.to_radians(),
            0.0,
        ),
    }
}

/// Frame `k`: tag 0 sweeping sideways at 10 m (0.9 m/s, turning), tag 1 still at 7 m (hidden
/// over `HIDDEN`), tag 2 at 14 m from `APPEARS` on.
fn scene(k: u32) -> Scene {
    let t = f64::from(k) / RATE_HZ;
    let jump = if k >= JUMP { 1.2 } else { 0.0 };
    let mut markers = vec![placed(
        0,
        Point3::new(-1.5 + 0.9 * t + jump, 10.0, 1.0 + 0.2 * t),
        20.0 * t,
    )];
    if !HIDDEN.contains(&k) {
        markers.push(placed(1, Point3::new(1.2, 7.0, 0.6), -25.0));
    }
    if k >= APPEARS {
        markers.push(placed(2, Point3::new(-0.4, 14.0, 1.6), 10.0));
    }
    Scene { markers }
}

fn ids(d: &[Detection]) -> Vec<u32> {
    d.iter().map(|d| d.id).collect()
}

#[test]
fn tracked_frames_find_what_full_searches_find_and_new_tags_within_the_gap() {
    let camera = paper_camera();
    let settings = TrackingSettings::default();
    let mut tracker = Tracker::new(settings.clone()).unwrap();
    let mut tracked_detector = Detector::new(DetectorSettings::default()).unwrap();
    let mut full_detector = Detector::new(DetectorSettings::default()).unwrap();
    let refine = RefineSettings::default();
    let mut worst_corner: f64 = 0.0;
    let mut first_seen_2 = None;
    let mut back_1 = None;
    let mut searches = Vec::new();
    for k in 0..FRAMES {
        let time = f64::from(k) / RATE_HZ;
        let image = render(
            &camera,
            &camera_pose(),
            &scene(k),
            &RenderSettings::outdoor(u64::from(k)),
        )
        .unwrap()
        .image;
        let mut tracked = tracker.detect(&mut tracked_detector, &image, time).unwrap();
        let mut full = full_detector.detect(&image).unwrap();
        let search = tracker.last_search().unwrap().clone();
        searches.push(search.clone());
        if ids(&tracked).contains(&2) && first_seen_2.is_none() {
            first_seen_2 = Some(k);
        }
        if k >= HIDDEN.end && ids(&tracked).contains(&1) && back_1.is_none() {
            back_1 = Some(k);
        }
        // A tag the full search has and the tracked one not may only be one not yet found:
        // tag 2 before the schedule's search, tag 1 back from behind its occlusion.
        for d in &full {
            let known = ids(&tracked).contains(&d.id);
            let waiting = (d.id == 2 && first_seen_2.is_none())
                || (d.id == 1 && k >= HIDDEN.end && back_1.is_none());
            assert!(
                known || waiting,
                "frame {k}: tag {} found by a full search, not by tracking ({search:?})",
                d.id
            );
        }
        refine_detections(&image, &camera, &mut tracked, &refine);
        refine_detections(&image, &camera, &mut full, &refine);
        for t in &tracked {
            let f = full.iter().find(|f| f.id == t.id).unwrap_or_else(|| {
                panic!("frame {k}: tag {} found by tracking only", t.id);
            });
            for (a, b) in t.corners.iter().zip(&f.corners) {
                worst_corner = worst_corner.max((a - b).norm());
            }
        }
        if k == JUMP {
            assert_eq!(
                search,
                Search::Full(FullReason::TagMissing),
                "the jump must send its frame through a full search"
            );
            assert!(
                ids(&tracked).contains(&0),
                "the jumped tag found that frame"
            );
        }
    }
    let stats = tracker.stats();
    let appear_delay = f64::from(first_seen_2.unwrap() - APPEARS) / RATE_HZ;
    let back_delay = f64::from(back_1.unwrap() - HIDDEN.end) / RATE_HZ;
    println!(
        "{FRAMES} frames at {RATE_HZ} Hz: {} in regions, {} whole ({} after a missing tag); \
         tag 2 found {:.3} s after it came into view, tag 1 {:.3} s after its occlusion; refined \
         corners tracked vs full differ by at most {worst_corner:.2e} px",
        stats.region_searches,
        stats.full_searches,
        stats.missing_fallbacks,
        appear_delay,
        back_delay
    );
    for (k, s) in searches.iter().enumerate() {
        println!("  frame {k:2}: {s:?}");
    }
    assert_eq!(stats.frames, u64::from(FRAMES));
    // The bound the schedule promises, not a measured figure.
    assert!(appear_delay <= settings.max_search_gap_s);
    assert!(back_delay <= settings.max_search_gap_s);
    // The jump, and the occlusion's first frame: one extra full search each, no more (an
    // occluded tag is dropped, not searched for again in every frame).
    assert_eq!(stats.missing_fallbacks, 2, "{searches:?}");
    // At 30 Hz and a 0.2 s gap at most every 6th frame is searched whole on the schedule.
    assert!(
        stats.region_searches as f64 >= 0.6 * f64::from(FRAMES),
        "{stats:?}"
    );
    // The regions are aligned to the detector's threshold tiles, so the refinement starts from
    // the same quads and lands on the same corners (1.1e-5 px measured): a misaligned region or a
    // wrong offset would show as 0.01–0.5 px.
    assert!(worst_corner < 1e-4, "{worst_corner} px");
}

#[test]
fn the_schedule_never_lets_two_full_searches_be_further_apart_than_the_gap() {
    let camera = paper_camera();
    let image = render(
        &camera,
        &camera_pose(),
        &board_ahead(tag36h11(3, 0.46), 8.0, 0.3),
        &RenderSettings::outdoor(5),
    )
    .unwrap()
    .image;
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    for rate in [7.0, 15.0, 30.0, 60.0, 90.0] {
        let gap = 0.2;
        let mut tracker = Tracker::new(TrackingSettings {
            max_search_gap_s: gap,
            ..TrackingSettings::default()
        })
        .unwrap();
        let mut last_full: Option<f64> = None;
        let mut longest: f64 = 0.0;
        let mut regions = 0;
        for k in 0..40 {
            let time = 100.0 + f64::from(k) / rate;
            let found = tracker.detect(&mut detector, &image, time).unwrap();
            assert_eq!(ids(&found), vec![3], "rate {rate}, frame {k}");
            match tracker.last_search().unwrap() {
                Search::Full(_) => {
                    if let Some(l) = last_full {
                        longest = longest.max(time - l);
                    }
                    last_full = Some(time);
                }
                Search::Regions(_) => regions += 1,
            }
        }
        println!(
            "{rate} Hz: longest gap between full searches {longest:.3} s, {regions}/40 in regions"
        );
        assert!(longest <= gap + 1e-9, "{rate} Hz: {longest} s");
        if rate >= 15.0 {
            assert!(regions > 0, "{rate} Hz: never tracked");
        }
    }
}
