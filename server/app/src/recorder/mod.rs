//! The session recorder and replay (issue 6, item 6). Each run records its raw inputs (the
//! refined detections per camera per frame, the sensor readings, camera images at a reduced
//! rate as JPEG) and its outputs (Fixes, events, the configuration and calibration used),
//! append-only and crash-safe (`writer`'s loss bound); a replay of the inputs reproduces the
//! recorded Fixes exactly (`replay`); sessions are listed, exported, deleted, and kept under a
//! disk budget, oldest first (`store`).
//!
//! # On disk
//!
//! | path | what |
//! | --- | --- |
//! | `<root>/<id>/` | one session; `id` = UTC start `YYYYMMDDTHHMMSSZ` (`-2`, `-3`, … if taken) |
//! | `session.json` | [`session::SessionMeta`]: id, start/end time, version, source, site file, cameras, counts, `closed`, settings, `config_files`; rewritten atomically at start, every 5 s, at stop |
//! | `config/<site>.toml` | the site file, its file names pointing at the copies beside it (`<site>.toml.original`: as read) |
//! | `config/<file>` | every calibration, design and utilities file the site names, under its own name |
//! | `inputs.jsonl` | one [`records::FrameRecord`] per frame: `frame`, `time`, `reading`, `cameras` (site order; null or `{detections, unrefined}`) |
//! | `fixes.jsonl` | one Fix per line, its README JSON form |
//! | `events.jsonl` | [`records::EventRecord`]s: `start`, `stop`, `camera_down`/`camera_up`, `alarm`, `budget`, and the caller's |
//! | `images/<camera>/<frame>.jpg` | grey JPEG of every Nth frame (a frame folder: `digsight estimate` reads it) |
//! | `recording.rrd` | the Rerun recording of the run (`crate::visualiser`), when `[rerun] record` |
//!
//! While a session records, its recorder holds an `flock` on the session's folder (`lock`):
//! that, not this process's memory, is what "running" means, to this server and to any other
//! on the same sessions folder. Nothing under the sessions folder that is a symbolic link is
//! followed (`session::open_no_follow`).

// A few accessors (a session's folder and metadata, a reader's issues) serve the tests and the
// review views to come (issue 7).
#![allow(dead_code)]

pub mod export;
pub mod lock;
pub mod recording;
pub mod records;
pub mod replay;
pub mod session;
pub mod store;
pub mod writer;

pub use export::export_tar_gz;
pub use recording::{Recorder, RecorderSettings};
pub use replay::{replay, replay_fixes};
pub use session::validate_id;
pub use store::SessionStore;

/// The session's Rerun recording, written by the visualiser.
pub const RRD_FILE: &str = "recording.rrd";

#[cfg(test)]
mod tests {
    use std::path::{Path, PathBuf};
    use std::time::Instant;

    use super::store::SessionState;
    use super::*;
    use crate::estimation::Estimator;
    use crate::sim::SimSource;
    use crate::site::SiteConfig;

    fn sim_site() -> SiteConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim-site.toml");
        SiteConfig::load(&path).unwrap()
    }

    fn settings() -> RecorderSettings {
        RecorderSettings {
            image_every_n_frames: 3,
            jpeg_quality: 80,
            sync_every_lines: 4,
            sync_interval_s: 1.0,
            budget_bytes: 0,
        }
    }

    fn file_len(p: &Path) -> u64 {
        std::fs::metadata(p).map_or(0, |m| m.len())
    }

    /// Records 6 simulated frames as the pipeline would, replays them, then tears the files.
    #[test]
    fn record_replay_tear_and_export() {
        let site = sim_site();
        let root = tempfile::tempdir().unwrap();
        let source = SimSource::new(&site, 7, 2.0).unwrap();
        let mut estimator = Estimator::new(site.clone()).unwrap();
        let mut recorder = Recorder::start(root.path(), &site, "sim (test)", settings()).unwrap();
        let dir: PathBuf = recorder.dir().to_owned();
        let id = recorder.id().to_string();
        let store = SessionStore::new(root.path());
        assert_eq!(store.info(&id).unwrap().state, SessionState::Running);
        assert!(
            store.delete(&id).is_err(),
            "the running session is not deleted"
        );

        let mut fixes = Vec::new();
        let (mut with_images, mut without) = (Vec::new(), Vec::new());
        for n in 0..6 {
            let f = source.frame(n).unwrap();
            let seen = estimator.detect_all(&f.images).unwrap();
            let result = estimator
                .estimate_detections(f.frame, &seen, Some(f.reading), f.time)
                .unwrap();
            let fix = result.fix.expect("the sim site has a bucket");
            let t = Instant::now();
            recorder
                .record_frame(f.frame, f.time, Some(f.reading), &seen, Some(&f.images))
                .unwrap();
            recorder.record_fix(&fix).unwrap();
            let ms = t.elapsed().as_secs_f64() * 1e3;
            if n % 3 == 0 {
                &mut with_images
            } else {
                &mut without
            }
            .push(ms);
            fixes.push(fix);
        }
        recorder.event("source_ended", "test source done").unwrap();
        let inputs = file_len(&dir.join("inputs.jsonl"));
        let fixes_len = file_len(&dir.join("fixes.jsonl"));
        recorder.stop().unwrap();
        drop(recorder);
        let images = store::disk_use(&dir.join("images"));

        let info = store.info(&id).unwrap();
        assert_eq!(info.state, SessionState::Closed);
        let meta = info.meta.clone().unwrap();
        assert_eq!(meta.counts.frames, 6);
        assert_eq!(meta.counts.fixes, 6);
        assert_eq!(meta.counts.images, 4, "frames 0 and 3, two cameras");
        assert_eq!(meta.counts.images_dropped, 0);
        assert!(dir.join("images/bench/000003.jpg").is_file());
        assert!(!dir.join("images/bench/000001.jpg").exists());
        let config: Vec<_> = meta.config_files.iter().map(|c| c.copy.as_str()).collect();
        for name in [
            "sim-site.toml",
            "sim-stick.json",
            "straight-trench.json",
            "utilities.geojson",
        ] {
            assert!(config.contains(&name), "{name} in {config:?}");
            assert!(dir.join("config").join(name).is_file());
        }
        let copied = SiteConfig::load(&dir.join("config/sim-site.toml")).unwrap();
        let design = copied.guidance.as_ref().and_then(|g| g.design.clone());
        assert_eq!(design, Some(PathBuf::from("straight-trench.json")));
        assert!(dir.join("config/sim-site.toml.original").is_file());
        if std::env::var_os("RECORDER_SHOW").is_some() {
            println!(
                "{}",
                std::fs::read_to_string(dir.join("session.json")).unwrap()
            );
            println!(
                "{}",
                std::fs::read_to_string(dir.join("events.jsonl")).unwrap()
            );
            let inputs = std::fs::read_to_string(dir.join("inputs.jsonl")).unwrap();
            println!("{}", &inputs[..inputs.len().min(1500)]);
        }
        let guided = fixes.iter().filter(|f| f.teeth.is_some()).count();
        println!(
            "recorder: {:.0} B/frame without images (inputs {:.0} + fix {:.0}), {:.0} B/frame \
             of images when recorded (2 cameras, q80), {} guided Fixes of 6",
            (inputs + fixes_len) as f64 / 6.0,
            inputs as f64 / 6.0,
            fixes_len as f64 / 6.0,
            images as f64 / 2.0,
            guided
        );
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        println!(
            "recorder: record_frame + record_fix {:.2} ms without images {without:.2?}, {:.2} ms \
             with images (handed to the JPEG thread) {with_images:.2?}; syncs on the sync thread",
            mean(&without),
            mean(&with_images)
        );
        // Serialising and writing alone, steady state.
        let mut quick = Recorder::start(
            root.path(),
            &site,
            "timing",
            RecorderSettings {
                sync_every_lines: 1000,
                sync_interval_s: 1000.0,
                ..settings()
            },
        )
        .unwrap();
        let f = source.frame(1).unwrap();
        let seen = estimator.detect_all(&f.images).unwrap();
        let t = Instant::now();
        for n in 0..20 {
            quick
                .record_frame(n, f.time, Some(f.reading), &seen, None)
                .unwrap();
            quick.record_fix(&fixes[1]).unwrap();
        }
        println!(
            "recorder: record_frame + record_fix, same detections, no images, 20 frames: {:.3} ms",
            t.elapsed().as_secs_f64() * 1e3 / 20.0
        );
        let quick_id = quick.id().to_string();
        drop(quick);
        store.delete(&quick_id).unwrap();

        // The replay reproduces every Fix exactly.
        let t = Instant::now();
        let report = replay(&dir).unwrap();
        println!(
            "recorder: replay of 6 frames {:.0} ms: {report:?}",
            t.elapsed().as_secs_f64() * 1e3
        );
        assert_eq!(report.frames, 6);
        assert_eq!(report.identical, 6, "{:?}", report.first_difference);
        assert!(report.exact() && report.issues.is_empty());
        let streamed: Vec<_> = replay_fixes(&dir).unwrap().collect();
        assert_eq!(streamed.len(), 6);
        assert_eq!(streamed[2].1, fixes[2]);
        assert_eq!(streamed[2].0.to_bits(), fixes[2].time.to_bits());

        // The CSV: a header and one row per guided Fix.
        let csv = store.export_csv(&id).unwrap();
        let mut lines = csv.lines();
        let header = lines.next().unwrap();
        assert!(header.starts_with("time,frame,status,left_x,left_y,left_z,left_sigma_z,"));
        assert!(header.ends_with("right_delta_m,right_sigma_delta_m,right_label"));
        assert_eq!(header.split(',').count(), 3 + 3 * 7);
        assert_eq!(lines.clone().count(), guided);
        assert!(lines.all(|l| l.split(',').count() == 24));

        // A power cut mid-line: only the torn line is lost, and it is reported.
        let elsewhere = tempfile::tempdir().unwrap();
        let torn = elsewhere.path().join("torn");
        copy_dir(&dir, &torn);
        for file in ["inputs.jsonl", "fixes.jsonl"] {
            let p = torn.join(file);
            let f = std::fs::OpenOptions::new().write(true).open(&p).unwrap();
            f.set_len(file_len(&p) - 40).unwrap();
        }
        let report = replay(&torn).unwrap();
        assert_eq!((report.frames, report.identical), (5, 5), "{report:?}");
        assert!(report.exact());
        assert_eq!(report.issues.len(), 2, "{:?}", report.issues);
        assert!(report.issues.iter().all(|i| i.contains("torn")));
        assert_eq!(replay_fixes(&torn).unwrap().count(), 5);
        // A lost Fix is reported as missing, not as a difference.
        let p = torn.join("fixes.jsonl");
        let text = std::fs::read_to_string(&p).unwrap();
        let cut: Vec<&str> = text.lines().take(3).collect();
        std::fs::write(&p, cut.join("\n") + "\n").unwrap();
        let report = replay(&torn).unwrap();
        assert_eq!(
            (report.identical, report.missing, report.different),
            (3, 2, 0)
        );

        // Deleting.
        assert!(store.delete("../x").is_err());
        store.delete(&id).unwrap();
        assert!(store.list().unwrap().is_empty());
    }

    fn copy_dir(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap().flatten() {
            let target = to.join(e.file_name());
            if e.file_type().unwrap().is_dir() {
                copy_dir(&e.path(), &target);
            } else {
                std::fs::copy(e.path(), target).unwrap();
            }
        }
    }

    #[test]
    fn the_budget_deletes_the_oldest_and_never_the_running() {
        let site = sim_site();
        let root = tempfile::tempdir().unwrap();
        let store = SessionStore::new(root.path());
        let mut ids = Vec::new();
        for _ in 0..3 {
            let mut r = Recorder::start(root.path(), &site, "test", settings()).unwrap();
            ids.push(r.id().to_string());
            r.stop().unwrap();
        }
        // Same second: suffixed ids, and the listing is newest first.
        let listed: Vec<String> = store.list().unwrap().into_iter().map(|s| s.id).collect();
        let mut newest_first = ids.clone();
        newest_first.reverse();
        assert_eq!(listed, newest_first);
        let size = store.info(&ids[0]).unwrap().bytes;
        assert!(size > 1000);
        // A budget for two and a half sessions, with a fourth starting: it deletes the two
        // oldest, never the running one.
        let budget = size * 5 / 2;
        let running = Recorder::start(
            root.path(),
            &site,
            "test",
            RecorderSettings {
                budget_bytes: budget,
                ..settings()
            },
        )
        .unwrap();
        let left: Vec<String> = store.list().unwrap().into_iter().map(|s| s.id).collect();
        assert_eq!(left, vec![running.id().to_string(), ids[2].clone()]);
        // A session that ended without a stop (a crash) is "interrupted", and deletable.
        let p = root.path().join(&ids[2]).join("session.json");
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, text.replace("\"closed\": true", "\"closed\": false")).unwrap();
        assert_eq!(
            store.info(&ids[2]).unwrap().state,
            SessionState::Interrupted
        );
        // Even a budget of nothing keeps the running session.
        let deleted = store.enforce_budget(0, None).unwrap();
        assert_eq!(deleted, vec![ids[2].clone()]);
        assert_eq!(store.list().unwrap().len(), 1);
        assert!(store.delete(running.id()).is_err());
        let events = std::fs::read_to_string(running.dir().join("events.jsonl")).unwrap();
        assert_eq!(events.matches("\"budget\"").count(), 2, "{events}");
        drop(running);
        assert_eq!(store.list().unwrap()[0].state, SessionState::Closed);
    }
}
