//! Faults on a jobsite, end to end (issue 8, item 1): the real server plays frames of the
//! simulated excavator (rendered once, at 10 Hz, with the 250 ms stale limit) that the test
//! damages — a camera that stops and comes back, the stick marker covered for 2 s, 10 % of the
//! frames lost, garbage images, a wrong tag, a potentiometer out of range and then stuck. For
//! each: what the stream says and how soon, that guidance comes back by itself, and that the
//! session record is complete.

mod common;

use common::server::*;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Frames of the base render: 0–49 in view, the stick marker covered 5.0–7.0 s (50–69), in view
/// again 70–79.
const FRAMES: u64 = 80;
const COVERED: std::ops::Range<u64> = 50..70;
const CAMERAS: [&str; 2] = ["bench", "stick"];

struct Base {
    _dir: tempfile::TempDir,
    site: PathBuf,
    frames: PathBuf,
}

/// The base render, made once for every test of this file.
fn base() -> &'static Base {
    static BASE: OnceLock<Base> = OnceLock::new();
    BASE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let site = sim_site_copy(dir.path(), |mut text| {
            text.push_str(
                "\n[[server.sim_occlusions]]\nmarker = \"stick-marker\"\nfrom_s = 5.0\nto_s = 7.0\n",
            );
            text
        });
        let frames = dir.path().join("frames");
        render_sim(&site, FRAMES, "10", &frames);
        Base {
            _dir: dir,
            site,
            frames,
        }
    })
}

fn frame_file(dir: &Path, camera: &str, n: u64) -> PathBuf {
    dir.join(camera).join(format!("{n:06}.pgm"))
}

/// A frame folder of the base frames `range`, linked, without the (camera, frame) pairs `drop`
/// says; with the base's readings unless `readings` replaces one.
fn folder(
    dir: &Path,
    range: std::ops::Range<u64>,
    drop: impl Fn(&str, u64) -> bool,
    readings: impl Fn(u64, f64) -> f64,
) -> PathBuf {
    let b = base();
    let out = dir.join("frames");
    for camera in CAMERAS {
        std::fs::create_dir_all(out.join(camera)).unwrap();
        for n in range.clone() {
            if !drop(camera, n) {
                std::os::unix::fs::symlink(
                    frame_file(&b.frames, camera, n),
                    frame_file(&out, camera, n),
                )
                .unwrap();
            }
        }
    }
    let sensors: String = std::fs::read_to_string(b.frames.join("sensors.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| range.contains(&v["frame"].as_u64().unwrap()))
        .map(|v| {
            let n = v["frame"].as_u64().unwrap();
            let reading = readings(n, v["bucket_stroke_m"].as_f64().unwrap());
            format!(
                "{}\n",
                serde_json::json!({"frame": n, "bucket_stroke_m": reading})
            )
        })
        .collect();
    std::fs::write(out.join("sensors.jsonl"), sensors).unwrap();
    out
}

/// What a fault run gave: every message of the stream with its arrival, and the session.
struct Played {
    messages: Vec<(Instant, serde_json::Value)>,
    session: PathBuf,
    /// Keeps the session's folder (the server's scratch folder) alive.
    _server: Server,
}

impl Played {
    fn fixes(&self) -> impl Iterator<Item = &serde_json::Value> {
        self.messages
            .iter()
            .map(|(_, m)| m)
            .filter(|m| !has(m, "stale"))
    }

    fn of_frame(&self, n: u64) -> Option<&serde_json::Value> {
        self.fixes().find(|m| m["frame"].as_u64() == Some(n))
    }

    /// Frames whose Fix was guidance ([`is_guidance`]).
    fn ok_frames(&self) -> BTreeSet<u64> {
        self.fixes()
            .filter(|m| is_guidance(m))
            .filter_map(|m| m["frame"].as_u64())
            .collect()
    }

    /// From the arrival of the last ok Fix before `frame` to the first no_fix after it.
    fn no_fix_after(&self, frame: u64) -> Duration {
        let last_ok = self
            .messages
            .iter()
            .filter(|(_, m)| is_guidance(m) && m["frame"].as_u64() < Some(frame))
            .map(|(at, _)| *at)
            .next_back()
            .expect("guidance before the fault");
        let first_no = self
            .messages
            .iter()
            .find(|(at, m)| *at > last_ok && m["status"] == "no_fix")
            .map(|(at, _)| *at)
            .expect("no_fix after the fault");
        first_no - last_ok
    }
}

fn has(fix: &serde_json::Value, code: &str) -> bool {
    fix["reasons"]
        .as_array()
        .is_some_and(|r| r.iter().any(|r| r["code"] == code))
}

/// Serves the folder at 10 Hz until it has played out, stops the server cleanly, and checks
/// the session record is complete: one input line and one Fix line per frame estimated.
/// Guidance over a span of frames: at least 80 % of the frames that got a Fix were `ok`, and at
/// least half of the span got one (under load the estimator skips a frame, which then has no
/// Fix, rather than fall behind: counting `ok` frames alone would fail a busy machine).
/// A Fix of this frame's teeth: `ok`, or `degraded` only because the reference tooth's 3σz is
/// above the design's tolerance. Why the second: these tests are about faults, and on the
/// simulated site the honest σz (corners' standing error included, issue 15) is 10 mm against a
/// ±30 mm tolerance, so a frame's geometry can tip it either way without any fault.
fn is_guidance(f: &serde_json::Value) -> bool {
    f["status"] == "ok"
        || (f["status"] == "degraded"
            && f["reasons"]
                .as_array()
                .is_some_and(|r| r.iter().all(|r| r["code"] == "uncertainty_too_large")))
}

fn assert_guided(played: &Played, frames: std::ops::Range<u64>, what: &str) {
    let with_fix = frames
        .clone()
        .filter(|&n| played.of_frame(n).is_some())
        .count();
    let ok = played.ok_frames().range(frames.clone()).count();
    assert!(
        with_fix * 2 >= frames.clone().count(),
        "{what}: only {with_fix} of the frames {frames:?} got a Fix"
    );
    assert!(
        ok * 5 >= with_fix * 4,
        "{what}: {ok} of the {with_fix} Fixes of frames {frames:?} ok: {:?}",
        played.ok_frames()
    );
}

fn play(frames: &Path, count: usize) -> Played {
    let b = base();
    let source = format!("frames:{}", frames.display());
    let mut server = start(&[
        "--config",
        b.site.to_str().unwrap(),
        "--source",
        &source,
        "--rate",
        "10",
    ]);
    let mut messages = Vec::new();
    let mut ended = false;
    let mut final_status = serde_json::Value::Null;
    stream(
        server.addr,
        "/api/stream",
        Duration::from_secs(120),
        |m, at| {
            messages.push((at, m.clone()));
            // The folder has played out when the stream goes stale after its frames.
            if has(m, "stale") {
                let (_, status) = get(server.addr, "/api/status");
                ended = status.contains("\"state\":\"ended\"");
                final_status = serde_json::from_str(&status).unwrap_or_default();
            }
            ended
        },
    );
    let pid = i32::try_from(server.child.id()).unwrap();
    // SAFETY: kill(2) on the child this test started.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    assert!(server.child.wait().unwrap().success());
    let session = session_dir(&server);
    let lines = |file: &str| {
        std::fs::read_to_string(session.join(file))
            .unwrap()
            .lines()
            .count()
    };
    let estimated = lines("inputs.jsonl");
    // Under load the estimator skips a frame rather than fall behind (counted as dropped):
    // every frame the folder held is either recorded or counted so.
    let dropped = final_status["pipeline"]["frames_dropped"]
        .as_u64()
        .unwrap_or(0) as usize;
    assert_eq!(
        estimated + dropped,
        count,
        "{estimated} of {count} frames recorded and {dropped} dropped: {final_status}"
    );
    assert!(
        estimated * 2 >= count,
        "{estimated} of {count} frames recorded: the estimator kept up with fewer than half"
    );
    assert_eq!(
        lines("fixes.jsonl"),
        estimated,
        "a Fix line for every input line"
    );
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(session.join("session.json")).unwrap())
            .unwrap();
    assert_eq!(meta["closed"], true, "{meta}");
    Played {
        messages,
        session,
        _server: server,
    }
}

fn events(session: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(session.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn a_camera_that_stops_and_comes_back() {
    let dir = tempfile::tempdir().unwrap();
    // The bench camera (the one on the benchmark) delivers nothing for frames 10–24.
    let frames = folder(
        dir.path(),
        0..40,
        |c, n| c == "bench" && (10..25).contains(&n),
        |_, r| r,
    );
    let played = play(&frames, 40);
    let gap = played.no_fix_after(10);
    println!(
        "camera down: no_fix {:.0} ms after the last Fix",
        gap.as_secs_f64() * 1e3
    );
    assert!(gap < Duration::from_millis(300), "{gap:?}");
    for n in 10..25 {
        if let Some(f) = played.of_frame(n) {
            assert_eq!(f["status"], "no_fix", "{f}");
            assert!(has(f, "camera_down"), "{f}");
        }
    }
    assert_guided(&played, 25..40, "guidance came back");
    let kinds: Vec<String> = events(&played.session)
        .iter()
        .map(|e| e["kind"].as_str().unwrap_or("").to_string())
        .collect();
    assert!(kinds.iter().any(|k| k == "camera_down"), "{kinds:?}");
    assert!(kinds.iter().any(|k| k == "camera_up"), "{kinds:?}");
}

#[test]
fn the_stick_marker_covered_for_two_seconds() {
    let dir = tempfile::tempdir().unwrap();
    let frames = folder(dir.path(), 40..FRAMES, |_, _| false, |_, r| r);
    let played = play(&frames, (FRAMES - 40) as usize);
    let gap = played.no_fix_after(COVERED.start);
    println!(
        "marker covered: no_fix {:.0} ms after the last Fix",
        gap.as_secs_f64() * 1e3
    );
    assert!(gap < Duration::from_millis(300), "{gap:?}");
    for n in COVERED {
        if let Some(f) = played.of_frame(n) {
            assert_eq!(f["status"], "no_fix", "{f}");
            assert!(has(f, "marker_not_seen"), "{f}");
        }
    }
    assert_guided(&played, COVERED.end..FRAMES, "guidance came back");
}

#[test]
fn ten_percent_of_the_frames_lost() {
    let dir = tempfile::tempdir().unwrap();
    // Every 10th frame lost whole (a 200 ms gap: under the 250 ms limit), and one camera's image
    // lost in another 10 % (seeded, so the test is the same every time).
    let lost_whole = |n: u64| n % 10 == 5;
    let lost_one = |camera: &str, n: u64| {
        let h = n.wrapping_mul(0x9e37_79b9_7f4a_7c15) >> 59;
        h < 2 && (camera == "bench") == n.is_multiple_of(2)
    };
    let frames = folder(
        dir.path(),
        0..40,
        |c, n| lost_whole(n) || lost_one(c, n),
        |_, r| r,
    );
    let played = play(&frames, 36);
    let mut counted = (0, 0);
    for f in played.fixes() {
        let n = f["frame"].as_u64().unwrap();
        assert!(!lost_whole(n), "a lost frame has no Fix: {f}");
        let down = CAMERAS.iter().any(|c| lost_one(c, n));
        if down {
            assert_eq!(f["status"], "no_fix", "{f}");
            assert!(has(f, "camera_down"), "{f}");
            counted.0 += 1;
        } else {
            assert!(is_guidance(f), "{f}");
            counted.1 += 1;
        }
    }
    println!(
        "{} frames with a camera lost said so; {} were guidance",
        counted.0, counted.1
    );
    assert!(counted.0 >= 2 && counted.1 >= 25, "{counted:?}");
    // A whole frame lost between two guided ones is a 200 ms gap: the stream did not go stale
    // for it (after a camera-down frame the last valid Fix is older, and stale is right).
    for n in (0..38u64).filter(|&n| lost_whole(n)) {
        let ok = |k: u64| played.of_frame(k).is_some_and(is_guidance);
        if !(ok(n - 1) && ok(n + 1)) {
            continue;
        }
        let at = |k: u64| {
            played
                .messages
                .iter()
                .find(|(_, m)| m["frame"].as_u64() == Some(k) && !has(m, "stale"))
                .map(|(at, _)| *at)
                .unwrap()
        };
        let (from, to) = (at(n - 1), at(n + 1));
        assert!(
            !played
                .messages
                .iter()
                .any(|(t, m)| *t > from && *t < to && has(m, "stale")),
            "stale across the 200 ms gap of frame {n}"
        );
    }
}

/// Overwrites a (linked) frame file with an image of the base's size.
fn replace_image(path: &Path, image: &image::GrayImage) {
    std::fs::remove_file(path).unwrap();
    image.save(path).unwrap();
}

#[test]
fn garbage_images_never_give_a_number() {
    let dir = tempfile::tempdir().unwrap();
    let frames = folder(dir.path(), 0..40, |_, _| false, |_, r| r);
    let (w, h) = (1280, 960);
    let mut noise = image::GrayImage::new(w, h);
    let mut state = 0x2545_f491_4f6c_dd1du64;
    for p in noise.pixels_mut() {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        p.0[0] = (state >> 56) as u8;
    }
    for n in 10..25 {
        let image = match n {
            10..15 => image::GrayImage::new(w, h),
            15..20 => image::GrayImage::from_pixel(w, h, image::Luma([255])),
            _ => noise.clone(),
        };
        replace_image(&frame_file(&frames, "stick", n), &image);
    }
    let played = play(&frames, 40);
    for n in 10..25 {
        if let Some(f) = played.of_frame(n) {
            assert_eq!(f["status"], "no_fix", "frame {n}: {f}");
            assert!(f["teeth"].is_null() && f["cut_fill"].as_array().unwrap().is_empty());
        }
    }
    assert_guided(&played, 25..40, "guidance came back");
}

#[test]
fn a_wrong_tag_never_gives_a_confident_wrong_number() {
    let dir = tempfile::tempdir().unwrap();
    let frames = folder(dir.path(), 0..40, |_, _| false, |_, r| r);
    // The stick marker's tag (tag36h11 id 10) printed on something the bench camera sees at
    // the top left, where nothing of the site is: a second, wrong sighting of the stick.
    let bitmap = digsight_vision::TagFamily::Tag36h11.bitmap(10).unwrap();
    let cell = 12u32;
    for n in 10..20 {
        let path = frame_file(&frames, "bench", n);
        let mut image = image::open(&path).unwrap().to_luma8();
        let (x0, y0) = (60u32, 60u32);
        for row in 0..bitmap.width as u32 {
            for col in 0..bitmap.width as u32 {
                let v = if bitmap.is_white(col as usize, row as usize) {
                    230
                } else {
                    25
                };
                for dy in 0..cell {
                    for dx in 0..cell {
                        image.put_pixel(
                            x0 + col * cell + dx,
                            y0 + row * cell + dy,
                            image::Luma([v]),
                        );
                    }
                }
            }
        }
        replace_image(&path, &image);
    }
    let truth: Vec<serde_json::Value> = std::fs::read_to_string(base().frames.join("truth.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let played = play(&frames, 40);
    let mut statuses = Vec::new();
    for n in 10..20 {
        let Some(f) = played.of_frame(n) else {
            continue;
        };
        let codes: Vec<&str> = f["reasons"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|r| r["code"].as_str())
            .collect();
        statuses.push(format!("{n}: {} {codes:?}", f["status"]));
        if f["status"] != "ok" {
            assert!(!f["reasons"].as_array().unwrap().is_empty(), "{f}");
        }
        if f["teeth"].is_null() {
            continue;
        }
        // Any tooth shown (ok or degraded) is within 3σ of the truth, axis by axis.
        for (k, tooth) in ["left", "centre", "right"].iter().enumerate() {
            let t = &f["teeth"][tooth];
            for axis in 0..3 {
                let error = t["position"][axis].as_f64().unwrap()
                    - truth[n as usize]["teeth"][k][axis].as_f64().unwrap();
                let sigma = t["covariance"][axis][axis].as_f64().unwrap().sqrt();
                let z = error.abs() / sigma;
                assert!(
                    z < 3.0,
                    "frame {n} {tooth} axis {axis}: {z:.1}σ off ({error:.3} m)"
                );
            }
        }
    }
    println!("with a wrong tag in view: {statuses:?}");
    assert_guided(&played, 20..40, "guidance with the wrong tag out of view");
}

#[test]
fn a_potentiometer_out_of_range_and_then_stuck() {
    let dir = tempfile::tempdir().unwrap();
    // Out of its calibrated range (0.5–1.1 m) for frames 5–9; frozen from 12 to 37.
    let frames = folder(
        dir.path(),
        0..40,
        |_, _| false,
        |n, r| match n {
            5..10 => 1.3,
            12..38 => 0.8,
            _ => r,
        },
    );
    let played = play(&frames, 40);
    for n in 5..10 {
        if let Some(f) = played.of_frame(n) {
            assert_ne!(f["status"], "ok", "{f}");
            assert!(has(f, "potentiometer_out_of_range"), "{f}");
        }
    }
    // Stuck once 2 s have passed: from frame 32 on.
    let stuck: Vec<u64> = played
        .fixes()
        .filter(|f| has(f, "potentiometer_stuck"))
        .filter_map(|f| f["frame"].as_u64())
        .collect();
    println!("stuck said for frames {stuck:?}");
    assert!(stuck.iter().all(|n| (32..38).contains(n)), "{stuck:?}");
    assert!(stuck.len() >= 4, "{stuck:?}");
    for n in stuck {
        assert_eq!(played.of_frame(n).unwrap()["status"], "degraded");
    }
    let ok = played.ok_frames();
    assert!(
        ok.contains(&38) || ok.contains(&39),
        "a live reading clears it: {ok:?}"
    );
    assert_guided(&played, 12..32, "guidance while the reading is live");
}
