//! The Rerun visualiser end to end: the real server, simulating, writes each session's
//! `recording.rrd`; Rerun's own decoder reads it back and finds the scene (cameras with their
//! lenses and images, markers, the stick, the teeth and their 3σ ellipsoids, the design, the
//! utilities) and the time series, and the teeth it holds are the Fixes' teeth.

mod common;

use common::server::*;

use std::collections::{BTreeMap, BTreeSet};
use std::io::BufReader;
use std::path::Path;
use std::time::{Duration, Instant};

use re_chunk::Chunk;
use re_log_encoding::DecoderApp;

/// Every chunk of an .rrd file, in order; a torn tail (a killed writer) ends the list.
fn chunks(path: &Path) -> Vec<Chunk> {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut out = Vec::new();
    for message in DecoderApp::decode_lazy(BufReader::new(file)) {
        let Ok(message) = message else { break };
        if let rerun::log::LogMsg::ArrowMsg(_, arrow) = message {
            out.push(Chunk::from_arrow_msg(&arrow).expect("a chunk"));
        }
    }
    out
}

/// Entity path → the component identifiers logged to it (`Points3D:positions`, ...).
fn components(chunks: &[Chunk]) -> BTreeMap<String, BTreeSet<String>> {
    let mut map: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for c in chunks {
        let entry = map.entry(c.entity_path().to_string()).or_default();
        for d in c.component_descriptors() {
            entry.insert(d.component.to_string());
        }
    }
    map
}

fn sigterm(server: &mut Server) {
    let pid = i32::try_from(server.child.id()).unwrap();
    // SAFETY: kill(2) with a pid this test started and still owns.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let deadline = Instant::now() + Duration::from_secs(15);
    while Instant::now() < deadline {
        if let Some(status) = server.child.try_wait().unwrap() {
            assert!(status.success(), "a clean stop: {status}");
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("the server did not stop on SIGTERM");
}

#[test]
fn each_session_has_a_rerun_recording_of_the_scene_and_the_fixes() {
    let mut server = start(&["--config", repo("config/sim-site.toml").to_str().unwrap()]);
    wait_for_guided_fixes(server.addr, 4);
    let (_, list) = get(server.addr, "/api/sessions");
    let list: serde_json::Value = serde_json::from_str(&list).unwrap();
    let id = list[0]["id"].as_str().unwrap().to_string();
    wait_for_recorded_image(&server.sessions.join(&id));

    // The download route serves the file being written: Rerun's stream header first.
    let (code, rrd) = get_bytes(server.addr, &format!("/api/sessions/{id}/recording.rrd"));
    assert_eq!(code, 200);
    assert!(
        rrd.len() > 1000 && rrd.starts_with(b"RR"),
        "{} bytes",
        rrd.len()
    );
    let (code, _) = get_bytes(server.addr, "/api/sessions/..%2Fetc/recording.rrd");
    assert_eq!(
        code, 400,
        "a session id is checked before any path is formed"
    );

    // The whole session as one archive, while it is being recorded.
    let (code, archive) = get_bytes(server.addr, &format!("/api/sessions/{id}/export.tar.gz"));
    assert_eq!(code, 200);
    let mut names = BTreeSet::new();
    let mut tar = tar::Archive::new(flate2::read::GzDecoder::new(&archive[..]));
    for entry in tar.entries().expect("a tar.gz") {
        let entry = entry.expect("a whole archive");
        names.insert(entry.path().unwrap().display().to_string());
    }
    for file in [
        "session.json",
        "inputs.jsonl",
        "fixes.jsonl",
        "events.jsonl",
        "recording.rrd",
        "config/sim-site.toml",
        "images/bench/000000.jpg",
    ] {
        assert!(names.contains(&format!("{id}/{file}")), "{file}: {names:?}");
    }

    sigterm(&mut server);
    let dir = server.sessions.as_path().join(&id);
    let chunks = chunks(&dir.join("recording.rrd"));
    let logged = components(&chunks);
    let has = |entity: &str, component: &str| {
        logged
            .get(entity)
            .is_some_and(|c| c.iter().any(|x| x == component))
    };
    for (entity, component) in [
        ("/world", "ViewCoordinates:xyz"),
        ("/world/cameras/bench", "Pinhole:image_from_camera"),
        ("/world/cameras/bench", "Transform3D:translation"),
        ("/world/cameras/stick", "Pinhole:image_from_camera"),
        ("/world/cameras/bench/image", "EncodedImage:blob"),
        ("/world/cameras/stick/image/tags", "LineStrips2D:strips"),
        ("/world/markers/benchmark", "LineStrips3D:strips"),
        ("/world/markers/benchmark", "Transform3D:translation"),
        ("/world/bodies/dipper", "Transform3D:quaternion"),
        ("/world/stick", "LineStrips3D:strips"),
        ("/world/teeth", "Points3D:positions"),
        ("/world/teeth/uncertainty_3sigma", "Ellipsoids3D:half_sizes"),
        ("/world/design/centreline", "LineStrips3D:strips"),
        ("/plots/cut_fill/centre", "Scalars:scalars"),
        ("/plots/reprojection_rms_px", "Scalars:scalars"),
        ("/plots/sigma_z_m", "Scalars:scalars"),
        ("/events", "TextLog:text"),
    ] {
        assert!(
            has(entity, component),
            "{entity} lacks {component}: {logged:#?}"
        );
    }
    let utilities: Vec<&String> = logged
        .keys()
        .filter(|e| e.starts_with("/world/utilities/"))
        .collect();
    assert!(utilities.len() >= 2, "{utilities:?}");
    assert!(
        logged.keys().any(|e| e.starts_with("/plots/clearance/")),
        "{logged:#?}"
    );

    // The teeth in the recording are the Fixes' teeth, at the Fixes' capture times.
    let fixes: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("fixes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let positions = rerun::Points3D::descriptor_positions().component;
    let mut compared = 0;
    for c in chunks
        .iter()
        .filter(|c| c.entity_path().to_string() == "/world/teeth")
    {
        let Some((_, times)) = c
            .timelines()
            .iter()
            .find(|(name, _)| name.as_str() == "capture_time")
        else {
            continue;
        };
        let rows = c.iter_component::<rerun::components::Position3D>(positions);
        for (t_ns, teeth) in times.times_raw().iter().zip(rows) {
            if teeth.is_empty() {
                continue; // a Clear: no teeth that frame
            }
            let t = *t_ns as f64 * 1e-9;
            let fix = fixes
                .iter()
                .find(|f| (f["time"].as_f64().unwrap() - t).abs() < 1e-6)
                .unwrap_or_else(|| panic!("no Fix at {t}"));
            for (k, tooth) in ["left", "centre", "right"].iter().enumerate() {
                let want = &fix["teeth"][tooth]["position"];
                for axis in 0..3 {
                    let got = f64::from(teeth[k].0.0[axis]);
                    let w = want[axis].as_f64().unwrap();
                    assert!((got - w).abs() < 1e-5 * w.abs().max(1.0), "{got} vs {w}");
                }
            }
            compared += 1;
        }
    }
    assert!(compared >= 4, "{compared} frames of teeth compared");
}

/// The entity paths of the chunks a Rerun gRPC server (the one a viewer runs) receives within
/// `within`, once one of them is `until`.
fn live_entities(port: u16, within: Duration, until: &str, run: impl FnOnce()) -> BTreeSet<String> {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let addr: std::net::SocketAddr = ([127, 0, 0, 1], port).into();
    let (receiver, _handle) = runtime.block_on(async {
        re_grpc_server::spawn_with_recv(
            addr,
            re_grpc_server::ServerOptions::default(),
            re_grpc_server::shutdown::never(),
        )
    });
    run();
    let deadline = Instant::now() + within;
    let mut seen = BTreeSet::new();
    while Instant::now() < deadline && !seen.contains(until) {
        let Ok(message) = receiver.recv_timeout(Duration::from_millis(200)) else {
            continue;
        };
        if let Some(re_log_channel::DataSourceMessage::LogMsg(rerun::log::LogMsg::ArrowMsg(
            _,
            arrow,
        ))) = message.data()
        {
            seen.insert(
                Chunk::from_arrow_msg(arrow)
                    .unwrap()
                    .entity_path()
                    .to_string(),
            );
        }
    }
    seen
}

#[test]
fn streams_live_to_a_rerun_viewer_and_survives_a_kill() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    let mut server = None;
    let seen = live_entities(port, Duration::from_secs(60), "/world/teeth", || {
        server = Some(start(&[
            "--config",
            repo("config/sim-site.toml").to_str().unwrap(),
            "--rerun",
            &url,
        ]));
    });
    for entity in ["/world", "/world/cameras/bench", "/world/teeth"] {
        assert!(seen.contains(entity), "{entity} not streamed: {seen:?}");
    }

    // A power cut: the .rrd written so far still reads, to within about a second of the end.
    let mut server = server.unwrap();
    std::thread::sleep(Duration::from_secs(2));
    server.child.kill().unwrap();
    server.child.wait().unwrap();
    let dir = session_dir(&server);
    let last_fix = std::fs::read_to_string(dir.join("fixes.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|f| f["time"].as_f64())
        .fold(f64::MIN, f64::max);
    let last_logged = chunks(&dir.join("recording.rrd"))
        .iter()
        .filter(|c| c.entity_path().to_string() == "/world/teeth")
        .filter_map(|c| {
            let (_, t) = c
                .timelines()
                .iter()
                .find(|(n, _)| n.as_str() == "capture_time")?;
            t.times_raw().iter().max().map(|&ns| ns as f64 * 1e-9)
        })
        .fold(f64::MIN, f64::max);
    assert!(
        last_logged > last_fix - 1.0,
        "the recording ends {:.2} s before the last Fix",
        last_fix - last_logged
    );
}
