//! The onboard server end to end: the real binary serving the simulated excavator (rendered
//! frames through the real detector, estimator and guidance) over real HTTP and a real
//! WebSocket; and the stream's safety rule — when frames stop, `no_fix` with the reason `stale`
//! arrives within the limit, never the old number.

mod common;

use common::server::*;
use common::*;

use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3};

#[test]
fn serves_the_simulated_excavator_with_fixes_over_the_websocket() {
    let server = start(&["--config", repo("config/sim-site.toml").to_str().unwrap()]);
    let (code, body) = get(server.addr, "/api/health");
    assert_eq!(code, 200);
    assert!(body.contains("\"ok\""), "{body}");
    let (code, page) = get(server.addr, "/");
    assert_eq!(code, 200);
    assert!(page.contains("/api/stream"), "the web view is served");
    let (code, design) = get(server.addr, "/api/design");
    assert_eq!(code, 200);
    assert!(design.contains("centreline"), "{design}");

    let mut guided = Vec::new();
    let mut last_sequence = 0;
    stream(
        server.addr,
        "/api/stream",
        Duration::from_secs(60),
        |fix, _| {
            let sequence = fix["sequence"].as_u64().unwrap();
            assert!(sequence > last_sequence, "sequence numbers grow");
            last_sequence = sequence;
            if fix["status"] != "no_fix" {
                assert!(
                    fix["age_s"].as_f64().unwrap() < 0.9,
                    "never an old number: {fix}"
                );
                guided.push(fix.clone());
            }
            guided.len() >= 3
        },
    );
    for fix in &guided {
        let cut_fill = fix["cut_fill"].as_array().unwrap();
        assert_eq!(cut_fill.len(), 3, "{fix}");
        for c in cut_fill {
            let (delta, sigma) = (
                c["delta_m"].as_f64().unwrap(),
                c["sigma_m"].as_f64().unwrap(),
            );
            let label = c["label"].as_str().unwrap();
            assert!(sigma > 0.0 && sigma < 0.03, "{c}");
            assert!(
                (delta > 0.03 && label == "CUT")
                    || (delta < -0.03 && label == "FILL")
                    || (delta.abs() <= 0.03 && label == "ON_GRADE"),
                "{c}"
            );
        }
        assert_eq!(
            fix["teeth"]["centre"]["position"].as_array().unwrap().len(),
            3
        );
    }
    println!(
        "first guided fixes: {}",
        guided
            .iter()
            .map(|f| format!("frame {} {}", f["frame"], f["status"]))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let (code, status) = get(server.addr, "/api/status");
    assert_eq!(code, 200);
    assert!(status.contains("frames_estimated"), "{status}");
    let (code, metrics) = get(server.addr, "/metrics");
    assert_eq!(code, 200);
    assert!(
        metrics.contains("digsight_frames_estimated_total"),
        "{metrics}"
    );
}

#[test]
fn when_frames_stop_the_stream_says_stale_within_the_limit() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    for n in 0..3 {
        let marker = facing_stick(n);
        render_prototype_frame(&frames, n, &marker, 70 + n);
    }
    let site = site_with_default_limit(dir.path());
    let source = format!("frames:{}", frames.display());
    let server = start(&["--config", site.to_str().unwrap(), "--source", &source]);
    let mut last_fix: Option<Instant> = None;
    let mut frames_seen = 0;
    stream(
        server.addr,
        "/api/stream",
        Duration::from_secs(30),
        |fix, at| {
            let stale = fix["status"] == "no_fix" && fix["reasons"][0]["code"] == "stale";
            if !stale {
                frames_seen += 1;
                last_fix = Some(at);
                return false;
            }
            let Some(last) = last_fix else { return false };
            if frames_seen < 3 {
                return false;
            }
            let after = at.duration_since(last);
            println!(
                "the last frame's fix, then `stale` {:.0} ms later",
                after.as_secs_f64() * 1e3
            );
            // The limit (250 ms) after the fix's capture, plus one 50 ms check: well under 500 ms
            // after the fix was sent.
            assert!(after < Duration::from_millis(500), "{after:?}");
            true
        },
    );
}

/// The stick marker facing the stick camera at 7–8 m.
fn facing_stick(n: u64) -> Isometry3<f64> {
    digsight_vision::render::placement::turned(
        &digsight_vision::render::placement::facing(
            Point3::new(0.5, 7.0 + 0.5 * n as f64, 1.6),
            Point3::from(STICK_EYE),
        )
        .unwrap(),
        20f64.to_radians(),
        15f64.to_radians(),
    )
}

#[test]
fn a_udp_potentiometer_is_paired_with_the_frames() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    for n in 0..4 {
        render_prototype_frame(&frames, n, &facing_stick(n), 90 + n);
    }
    let probe = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let pot = probe.local_addr().unwrap();
    drop(probe);
    let site = site_with_default_limit(dir.path());
    let source = format!("frames:{}", frames.display());
    let spec = format!("udp:{pot}");
    let server = start(&[
        "--config",
        site.to_str().unwrap(),
        "--source",
        &source,
        "--loop",
        "--potentiometer",
        &spec,
    ]);
    // The potentiometer streams at 50 Hz, without sample times (arrival times are used).
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sender = {
        let stop = std::sync::Arc::clone(&stop);
        std::thread::spawn(move || {
            let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = socket.send_to(b"0.80\n", pot);
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    let mut with_teeth = 0;
    stream(
        server.addr,
        "/api/stream",
        Duration::from_secs(30),
        |fix, _| {
            if fix["teeth"].is_object() {
                with_teeth += 1;
                let reasons = fix["reasons"].to_string();
                assert!(!reasons.contains("no potentiometer reading"), "{fix}");
            }
            with_teeth >= 2
        },
    );
    // The four frames play at the site's 15 Hz, looped: once through is faster than ten
    // readings arrive at 50 Hz, and the status counts them as frames are paired. It is asked
    // until it has, the sender still sending (a safety limit of 10 s, not a figure).
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    let input = loop {
        let (_, status) = get(server.addr, "/api/status");
        let v: serde_json::Value = serde_json::from_str(&status).unwrap();
        let input = v["pipeline"]["potentiometer"].clone();
        if input["readings"].as_u64().unwrap() > 10 || std::time::Instant::now() > deadline {
            break input;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    sender.join().unwrap();
    assert!(input["readings"].as_u64().unwrap() > 10, "{input}");
    assert!(input["last_skew_s"].as_f64().unwrap() < 0.1, "{input}");
}

#[test]
fn the_design_is_switched_only_to_a_listed_file() {
    let tokens = tempfile::tempdir().unwrap();
    let mut args = vec![
        "--config".to_string(),
        repo("config/sim-site.toml").display().to_string(),
    ];
    args.extend(token_args(tokens.path()));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let server = start(&args);
    let post = |addr, path: &str, json: &str| request_as_operator(addr, "POST", path, Some(json));
    let get = |addr, path: &str| request_as_operator(addr, "GET", path, None);
    let (code, list) = get(server.addr, "/api/designs");
    assert_eq!(code, 200);
    assert!(
        list.contains("curved-trench.xml") && list.contains("straight-trench.json"),
        "{list}"
    );
    let (code, body) = post(
        server.addr,
        "/api/design/active",
        r#"{"file": "curved-trench.xml"}"#,
    );
    assert_eq!(code, 200, "{body}");
    let (_, active) = get(server.addr, "/api/design");
    assert!(active.contains("Curved trench"), "{active}");
    // Only names from the listing: no way out of the design folder.
    for bad in [
        r#"{"file": "../config/sim-site.toml"}"#,
        r#"{"file": "/etc/passwd"}"#,
        r#"{"file": "nothing.xml"}"#,
    ] {
        let (code, body) = post(server.addr, "/api/design/active", bad);
        assert_eq!(code, 404, "{bad}: {body}");
    }
    let (code, _) = post(server.addr, "/api/design/active", r#"{"path": "x"}"#);
    assert!(
        code == 400 || code == 422,
        "an unknown field is refused: {code}"
    );
    let (_, active) = get(server.addr, "/api/design");
    assert!(
        active.contains("Curved trench"),
        "a refused switch changes nothing"
    );
}

#[test]
fn every_run_is_recorded_replayable_exactly_and_safe_to_address() {
    let tokens = tempfile::tempdir().unwrap();
    let mut args = vec![
        "--config".to_string(),
        repo("config/sim-site.toml").display().to_string(),
    ];
    args.extend(token_args(tokens.path()).into_iter().take(2));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut server = start(&args);
    wait_for_guided_fixes(server.addr, 3);
    let (code, list) = get(server.addr, "/api/sessions");
    assert_eq!(code, 200);
    let list: serde_json::Value = serde_json::from_str(&list).unwrap();
    let id = list[0]["id"].as_str().unwrap().to_string();
    assert_eq!(list[0]["state"], "running", "{list}");
    let (code, info) = get(server.addr, &format!("/api/sessions/{id}"));
    assert_eq!(code, 200, "{info}");
    let (code, csv) = get(server.addr, &format!("/api/sessions/{id}/as-built.csv"));
    assert_eq!(code, 200);
    assert!(
        csv.lines().count() >= 2,
        "a header and the as-built rows: {csv}"
    );
    let (code, _) =
        request_as_operator(server.addr, "DELETE", &format!("/api/sessions/{id}"), None);
    assert_eq!(code, 409, "the running session is not deleted");
    for bad in ["..%2F..%2Fetc", "a.b", "%2Fetc%2Fpasswd"] {
        let (code, body) = get(server.addr, &format!("/api/sessions/{bad}"));
        assert!(code == 400 || code == 404, "{bad}: {code} {body}");
    }
    let (code, _) = get(server.addr, "/api/sessions/20000101T000000Z");
    assert_eq!(code, 404);

    // The recorded Fixes play back over the replay stream.
    let mut replayed = 0;
    stream(
        server.addr,
        &format!("/api/sessions/{id}/replay?speed=20"),
        Duration::from_secs(20),
        |fix, _| {
            assert!(fix["frame"].is_u64());
            replayed += 1;
            replayed >= 2
        },
    );

    // A power cut: the process killed outright, while Fixes stream. At most the last second
    // is lost, and what was written replays to the same Fixes.
    let mut streamed: Vec<(u64, f64)> = Vec::new();
    stream(
        server.addr,
        "/api/stream",
        Duration::from_secs(60),
        |fix, _| {
            if let (Some(frame), Some(time)) = (fix["frame"].as_u64(), fix["time"].as_f64())
                && !fix["teeth"].is_null()
            {
                streamed.push((frame, time));
            }
            streamed.len() >= 2
        },
    );
    server.child.kill().unwrap();
    let killed_at = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    server.child.wait().unwrap();
    let dir = server.sessions.as_path().join(&id);
    let recorded: std::collections::HashSet<u64> = std::fs::read_to_string(dir.join("fixes.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|f| f["frame"].as_u64())
        .collect();
    for (frame, time) in &streamed {
        if *time < killed_at - 1.0 {
            assert!(
                recorded.contains(frame),
                "frame {frame}, {:.2} s before the kill, lost",
                killed_at - time
            );
        }
    }
    let run = digsight(&["session", "replay", dir.to_str().unwrap()]);
    let out = stdout(&run);
    println!("{out}{}", stderr(&run));
    assert!(run.status.success());
    assert!(out.contains("identical"), "{out}");

    // The next server lists it as interrupted.
    let next = start_in(
        server.sessions.as_path(),
        &["--config", repo("config/sim-site.toml").to_str().unwrap()],
    );
    let (_, list) = get(next.addr, "/api/sessions");
    let list: serde_json::Value = serde_json::from_str(&list).unwrap();
    let killed = list
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["id"] == id.as_str())
        .expect("listed");
    assert_eq!(killed["state"], "interrupted", "{killed}");
}

#[test]
fn a_recorded_session_is_a_source_that_gives_the_same_numbers_again() {
    let site = repo("config/sim-site.toml");
    let mut recorded = start(&["--config", site.to_str().unwrap()]);
    wait_for_guided_fixes(recorded.addr, 3);
    recorded.child.kill().unwrap();
    recorded.child.wait().unwrap();
    let dir = session_dir(&recorded);
    let fixes: std::collections::HashMap<u64, serde_json::Value> =
        std::fs::read_to_string(dir.join("fixes.jsonl"))
            .unwrap()
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .map(|f| (f["frame"].as_u64().unwrap(), f))
            .collect();

    // Its own configuration (from the session's copy), twice the recorded pace.
    let source = format!("replay:{}", dir.display());
    let replay = start(&["--source", &source, "--no-record", "--replay-speed", "2"]);
    let mut matched = 0;
    stream(
        replay.addr,
        "/api/stream",
        Duration::from_secs(60),
        |fix, _| {
            if fix["status"] == "no_fix" && fix["teeth"].is_null() {
                return false;
            }
            let frame = fix["frame"].as_u64().unwrap();
            let Some(then) = fixes.get(&frame) else {
                return false; // the kill took this frame's Fix line
            };
            for field in ["teeth", "cut_fill", "utilities", "status", "alarm"] {
                assert_eq!(fix[field], then[field], "frame {frame}: {field}");
            }
            assert!(
                fix["age_s"].as_f64().unwrap() < 0.9,
                "live, not then: {fix}"
            );
            matched += 1;
            matched >= 3
        },
    );
    let (_, status) = get(replay.addr, "/api/status");
    assert!(status.contains("replay of"), "{status}");
}

/// The simulator's truth for its first `frames` frames (`digsight sim render`: the same seed
/// and rate render the same frames as the live simulator), by frame number.
fn sim_truth(frames: u64, rate: &str) -> std::collections::HashMap<u64, serde_json::Value> {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("frames");
    render_sim(&repo("config/sim-site.toml"), frames, rate, &out);
    std::fs::read_to_string(out.join("truth.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .map(|t| (t["frame"].as_u64().unwrap(), t))
        .collect()
}

#[test]
fn simulated_fixes_arrive_at_its_rate_within_3_sigma_of_its_truth() {
    let site = repo("config/sim-site.toml");
    // 1 Hz: rendering two frames takes up to half a second when the tests share the cores.
    let server = start(&["--config", site.to_str().unwrap(), "--rate", "1"]);
    let mut fixes: Vec<(Instant, serde_json::Value)> = Vec::new();
    stream(
        server.addr,
        "/api/stream",
        Duration::from_secs(60),
        |fix, at| {
            if !fix["teeth"].is_null() {
                fixes.push((at, fix.clone()));
            }
            fixes.len() >= 6
        },
    );
    let span = fixes.last().unwrap().0 - fixes[0].0;
    let rate = (fixes.len() - 1) as f64 / span.as_secs_f64();
    assert!(
        (rate - 1.0).abs() < 0.15,
        "{rate:.2} Fixes/s from a 1 Hz simulator"
    );
    let last = fixes
        .iter()
        .map(|(_, f)| f["frame"].as_u64().unwrap())
        .max()
        .unwrap();
    let truth = sim_truth(last + 1, "1");
    let mut worst: f64 = 0.0;
    for (_, fix) in &fixes {
        assert_eq!(fix["status"], "ok", "{fix}");
        let t = &truth[&fix["frame"].as_u64().unwrap()];
        for c in fix["cut_fill"].as_array().unwrap() {
            let k = match c["tooth"].as_str().unwrap() {
                "left" => 0,
                "centre" => 1,
                _ => 2,
            };
            let error = c["delta_m"].as_f64().unwrap() - t["cut_fill"][k].as_f64().unwrap();
            let z = error.abs() / c["sigma_m"].as_f64().unwrap();
            assert!(
                z < 3.0,
                "frame {}: {c} vs truth {}: {z:.2}σ",
                fix["frame"],
                t["cut_fill"][k]
            );
            worst = worst.max(z);
        }
    }
    println!(
        "{} Fixes at {rate:.2}/s; worst cut/fill error {worst:.2}σ of the simulator's truth",
        fixes.len()
    );
}
