//! The recorded sessions of a server that runs a whole shift, end to end (issue 14, items 2, 5
//! and 11, and the replay's limits): the real binary, real sockets, the real `tar` and `gzip`.
//!
//! - An export of a session being recorded is a whole archive, every time.
//! - A second server on the same sessions folder sees the first's live session as running and
//!   neither deletes it nor lets its budget do so; once the first is killed, it can.
//! - Nothing in the sessions folder that is a symbolic link is served, exported or replayed; no
//!   error of the session routes names a server path.
//! - Sessions are listed under their folder's name; an unreadable one is listed and budgeted.
//! - The replay's speed is bounded from below and its incoming messages are capped.
//!
//! Every time bound here is a safety limit with a wide margin (CI shares two cores), not a
//! measured figure.

mod common;

use common::server::*;
use common::*;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;

fn sim_config() -> String {
    repo("config/sim-site.toml").display().to_string()
}

fn json(body: &str) -> serde_json::Value {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"))
}

/// The server's sessions, as listed.
fn listed(addr: SocketAddr) -> Vec<serde_json::Value> {
    let (code, body) = request_as_operator(addr, "GET", "/api/sessions", None);
    assert_eq!(code, 200, "{body}");
    json(&body).as_array().cloned().unwrap()
}

fn state_of(addr: SocketAddr, id: &str) -> Option<String> {
    listed(addr)
        .iter()
        .find(|s| s["id"] == id)
        .map(|s| s["state"].as_str().unwrap_or("?").to_string())
}

/// The id a server records under (its status says).
fn own_session(addr: SocketAddr) -> String {
    let (code, status) = request_as_operator(addr, "GET", "/api/status", None);
    assert_eq!(code, 200, "{status}");
    json(&status)["pipeline"]["session"]
        .as_str()
        .unwrap()
        .to_string()
}

/// Runs a tool; Ok(stdout) if it succeeded, Err(stderr) if not.
fn run(tool: &str, args: &[&str]) -> Result<String, String> {
    let out = Command::new(tool)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{tool}: {e}"));
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}

/// `gzip -t` and `tar -tzf` of an archive: its entry names, or what the tools said.
fn check_archive(path: &Path) -> Result<Vec<String>, String> {
    let p = path.to_str().unwrap();
    run("gzip", &["-t", p]).map_err(|e| format!("gzip -t: {e}"))?;
    let names = run("tar", &["-tzf", p]).map_err(|e| format!("tar -tzf: {e}"))?;
    Ok(names.lines().map(str::to_owned).collect())
}

#[test]
fn every_export_of_a_session_being_recorded_is_a_whole_archive() {
    // 5 Hz: each export reads the session slowly (2 MB/s) while it grows, so a session that
    // grows faster than about a fifth of that makes each export longer than the last (at 30 Hz
    // the eight took over ten minutes). Appends every 0.2 s still meet every copy.
    let server = start(&["--config", &sim_config(), "--rate", "5"]);
    wait_for_guided_fixes(server.addr, 3);
    let id = own_session(server.addr);
    let scratch = tempfile::tempdir().unwrap();
    const EXPORTS: usize = 8;
    let mut corrupt = Vec::new();
    for n in 0..EXPORTS {
        // Spaced, so that each export meets the recorder at another point of its files (and
        // a larger session: the more there is to copy, the likelier an append meanwhile).
        std::thread::sleep(Duration::from_millis(1500));
        let path = format!("/api/sessions/{id}/export.tar.gz");
        // Slowly: the export's copy of each file then lasts while the recorder appends.
        let (code, bytes) = get_bytes_slowly(server.addr, &path, 8 << 10, Duration::from_millis(4));
        assert_eq!(code, 200);
        let path = scratch.path().join(format!("{n}.tar.gz"));
        std::fs::write(&path, &bytes).unwrap();
        match check_archive(&path) {
            Ok(names) => {
                for file in [
                    "session.json",
                    "inputs.jsonl",
                    "fixes.jsonl",
                    "events.jsonl",
                ] {
                    let name = format!("{id}/{file}");
                    assert!(names.contains(&name), "{name} in {names:?}");
                }
                assert!(
                    !names.iter().any(|n| n.ends_with(".partial")),
                    "no temporary file: {names:?}"
                );
            }
            Err(e) => corrupt.push(format!("export {n} ({} bytes): {e}", bytes.len())),
        }
    }
    println!(
        "{} of {EXPORTS} exports of the running session corrupt",
        corrupt.len()
    );
    assert!(corrupt.is_empty(), "{corrupt:#?}");
    assert_eq!(state_of(server.addr, &id).as_deref(), Some("running"));
}

#[test]
fn a_second_server_sees_the_live_session_as_running_and_deletes_it_only_once_its_recorder_died() {
    let tokens = tempfile::tempdir().unwrap();
    let mut args = vec!["--config".to_string(), sim_config()];
    args.extend(token_args(tokens.path()));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut first = start(&args);
    let live = own_session(first.addr);
    let live_dir = first.sessions.join(&live);

    // A budget of one byte: the second server's start deletes every session it may.
    let mut second_args = args.clone();
    second_args.extend(["--sessions-budget-bytes", "1"]);
    let second = start_in(&first.sessions, &second_args);
    let own = own_session(second.addr);
    assert_ne!(own, live);
    assert_eq!(state_of(second.addr, &live).as_deref(), Some("running"));
    assert!(live_dir.is_dir(), "the budget left the live session alone");
    let events = std::fs::read_to_string(first.sessions.join(&own).join("events.jsonl")).unwrap();
    assert!(!events.contains("\"budget\""), "{events}");

    let (code, body) = request_as_operator(
        second.addr,
        "DELETE",
        &format!("/api/sessions/{live}"),
        None,
    );
    assert_eq!(code, 409, "{body}");
    assert!(body.contains("being recorded"), "{body}");
    assert!(
        !body.contains(first.sessions.to_str().unwrap()),
        "no server path: {body}"
    );
    assert!(live_dir.is_dir());

    // SIGKILL: the kernel drops the lock with the process.
    first.child.kill().unwrap();
    first.child.wait().unwrap();
    assert_eq!(state_of(second.addr, &live).as_deref(), Some("interrupted"));
    let (code, body) = request_as_operator(
        second.addr,
        "DELETE",
        &format!("/api/sessions/{live}"),
        None,
    );
    assert_eq!(code, 204, "{body}");
    assert!(!live_dir.exists());

    // Deleted under its recorder anyway (by hand, ignoring the lock): the recorder says so,
    // and does not bring the folder back.
    let own_dir = second.sessions.join(&own);
    std::fs::remove_dir_all(&own_dir).unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let error = loop {
        let (_, status) = request_as_operator(second.addr, "GET", "/api/status", None);
        if let Some(e) = json(&status)["pipeline"]["recorder_error"].as_str() {
            break e.to_string();
        }
        assert!(Instant::now() < deadline, "no recorder error: {status}");
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(error.contains("deleted"), "{error}");
    // Seventy-five more frames at the sim's 15 Hz, images among them.
    std::thread::sleep(Duration::from_secs(5));
    assert!(!own_dir.exists(), "the deleted folder stays deleted");
}

/// A session recorded by a server killed after a few Fixes: (its sessions folder's scratch,
/// the folder, the session's id).
fn recorded_session() -> (tempfile::TempDir, PathBuf, String) {
    let scratch = tempfile::tempdir().unwrap();
    let sessions = scratch.path().join("sessions");
    std::fs::create_dir(&sessions).unwrap();
    let mut server = start_in(&sessions, &["--config", &sim_config()]);
    wait_for_guided_fixes(server.addr, 3);
    let id = own_session(server.addr);
    wait_for_recorded_image(&sessions.join(&id));
    server.child.kill().unwrap();
    server.child.wait().unwrap();
    (scratch, sessions, id)
}

/// Replaces `file` by a link to `canary`.
fn link(canary: &Path, file: &Path) {
    let _ = std::fs::remove_file(file);
    std::os::unix::fs::symlink(canary, file).unwrap();
}

/// Every text message of a WebSocket route until it closes (at most `within`); Err(status) if
/// refused.
fn ws_messages(addr: SocketAddr, path: &str, within: Duration) -> Result<Vec<String>, u16> {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let (mut ws, _) = match tokio_tungstenite::connect_async(format!("ws://{addr}{path}")).await
        {
            Ok(ws) => ws,
            Err(tokio_tungstenite::tungstenite::Error::Http(r)) => return Err(r.status().as_u16()),
            Err(e) => panic!("{e}"),
        };
        let mut out = Vec::new();
        let deadline = Instant::now() + within;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match tokio::time::timeout(left, ws.next()).await {
                Ok(Some(Ok(Message::Text(t)))) => out.push(t.to_string()),
                Ok(Some(Ok(Message::Close(_)) | Err(_)) | None) => return Ok(out),
                Ok(Some(Ok(_))) => {}
                Err(_) => panic!("{path}: still open after {within:?}"),
            }
        }
    })
}

/// A copy of the session `real` at `dir` whose files are links to the canaries in `outside`;
/// returns the linked image's path inside the session.
fn linked_copy(real: &Path, dir: &Path, outside: &Path) -> PathBuf {
    copy_dir(real, dir);
    link(&outside.join("session.json"), &dir.join("session.json"));
    link(&outside.join("fixes.jsonl"), &dir.join("fixes.jsonl"));
    link(&outside.join("events.jsonl"), &dir.join("events.jsonl"));
    link(&outside.join("fixes.jsonl"), &dir.join("inputs.jsonl"));
    link(&outside.join("canary.bin"), &dir.join("recording.rrd"));
    let image = std::fs::read_dir(dir.join("images"))
        .unwrap()
        .flatten()
        .flat_map(|camera| std::fs::read_dir(camera.path()).unwrap().flatten())
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "jpg"))
        .expect("a recorded image");
    link(&outside.join("canary.bin"), &image);
    image.strip_prefix(dir).unwrap().to_owned()
}

#[test]
fn links_in_the_sessions_folder_are_not_followed_and_errors_name_no_server_path() {
    let (scratch, sessions, id) = recorded_session();
    let real = sessions.join(&id);
    // The canaries, outside the sessions folder: real session files, marked.
    let outside = scratch.path().join("outside");
    copy_dir(&real, &outside.join("session"));
    let first_fix = std::fs::read_to_string(real.join("fixes.jsonl")).unwrap();
    let mut fix = json(first_fix.lines().next().unwrap());
    fix["frame"] = 987_654_321u64.into();
    let canary_fixes = outside.join("fixes.jsonl");
    std::fs::write(&canary_fixes, format!("{fix}\n")).unwrap();
    let meta = std::fs::read_to_string(real.join("session.json")).unwrap();
    let canary_meta = outside.join("session.json");
    std::fs::write(
        &canary_meta,
        meta.replace("\"source\": \"", "\"source\": \"CANARY "),
    )
    .unwrap();
    let canary_events = outside.join("events.jsonl");
    std::fs::write(
        &canary_events,
        "{\"time\": 0, \"kind\": \"start\", \"message\": \"CANARY\"}\n",
    )
    .unwrap();
    let canary_bytes = outside.join("canary.bin");
    std::fs::write(&canary_bytes, b"CANARY").unwrap();
    std::fs::write(
        outside.join("session/session.json"),
        meta.replace("\"source\": \"", "\"source\": \"CANARY "),
    )
    .unwrap();

    // A session folder that is a link.
    let linked_folder = "20990101T000000Z";
    std::os::unix::fs::symlink(outside.join("session"), sessions.join(linked_folder)).unwrap();
    // A session whose files are links (session.json one too: it is then unreadable).
    let linked_files = "20990102T000000Z";
    let image = linked_copy(&real, &sessions.join(linked_files), &outside);
    // The same with its session.json whole: the other files' links are met on their own.
    let linked_data = "20990103T000000Z";
    let dir = sessions.join(linked_data);
    linked_copy(&real, &dir, &outside);
    std::fs::remove_file(dir.join("session.json")).unwrap();
    std::fs::copy(real.join("session.json"), dir.join("session.json")).unwrap();

    let server = start_in(&sessions, &["--config", &sim_config()]);
    let addr = server.addr;
    let mut bodies: Vec<(String, String)> = Vec::new();
    let mut get_text = |path: String| {
        let (code, body) = get(addr, &path);
        bodies.push((path, body.clone()));
        (code, body)
    };
    let (_, list) = get_text("/api/sessions".into());
    let list = json(&list);
    let ids: Vec<&str> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["id"].as_str().unwrap())
        .collect();
    assert!(!ids.contains(&linked_folder), "{ids:?}");
    assert!(ids.contains(&linked_files) && ids.contains(&linked_data));
    let (code, _) = get_text(format!("/api/sessions/{linked_folder}"));
    assert_eq!(code, 404, "a linked folder is no session");
    let (code, info) = get_text(format!("/api/sessions/{linked_files}"));
    assert_eq!(code, 200);
    assert_eq!(json(&info)["state"], "unreadable", "{info}");
    let (code, info) = get_text(format!("/api/sessions/{linked_data}"));
    assert_eq!((code, &json(&info)["state"]), (200, &"interrupted".into()));

    for session in [linked_folder, linked_files, linked_data] {
        for route in ["fixes", "as-built.csv", "events", "recording.rrd"] {
            let (code, body) = get_text(format!("/api/sessions/{session}/{route}"));
            assert!(
                code != 200 || !body.contains("987654321"),
                "{route}: {body}"
            );
        }
        let (code, _) = get_text(format!("/api/sessions/{session}/export.tar.gz"));
        if session == linked_folder {
            assert_eq!(code, 404);
            let replay = ws_messages(
                addr,
                &format!("/api/sessions/{session}/replay?speed=100"),
                Duration::from_secs(30),
            );
            assert_eq!(replay, Err(404));
            continue;
        }
        let replayed = ws_messages(
            addr,
            &format!("/api/sessions/{session}/replay?speed=100"),
            Duration::from_secs(30),
        )
        .unwrap();
        assert!(replayed.is_empty(), "the linked Fixes: {replayed:?}");
        // The archive holds none of the links.
        let (code, bytes) = get_bytes(addr, &format!("/api/sessions/{session}/export.tar.gz"));
        assert_eq!(code, 200);
        let archive = scratch.path().join(format!("{session}.tar.gz"));
        std::fs::write(&archive, &bytes).unwrap();
        let names = check_archive(&archive).unwrap();
        for linked in [
            "fixes.jsonl",
            "events.jsonl",
            "inputs.jsonl",
            "recording.rrd",
            image.to_str().unwrap(),
        ] {
            let name = format!("{session}/{linked}");
            assert!(!names.contains(&name), "{name} exported: {names:?}");
        }
        assert!(names.iter().any(|n| n.contains("/config/")), "{names:?}");
        let content = run("tar", &["-xzOf", archive.to_str().unwrap()]).unwrap();
        assert!(!content.contains("CANARY"), "a canary in the archive");
    }
    let (code, body) = get_text(format!("/api/sessions/{linked_files}/events"));
    assert_ne!(code, 200, "{body}");
    assert!(
        body.contains(&format!("{linked_files}/events.jsonl")),
        "{body}"
    );

    // Replayed offline: the linked inputs are not read.
    let out = digsight(&["session", "replay", dir.to_str().unwrap()]);
    assert!(!out.status.success(), "{}", stdout(&out));
    assert!(
        !stdout(&out).contains("replayed 1 frames"),
        "{}",
        stdout(&out)
    );

    // No answer names where the server keeps its sessions, or a canary.
    let absolute = [
        sessions.display().to_string(),
        sessions.canonicalize().unwrap().display().to_string(),
        scratch.path().display().to_string(),
    ];
    for (path, body) in &bodies {
        for a in &absolute {
            assert!(!body.contains(a.as_str()), "{path}: {body}");
        }
        assert!(!body.contains("CANARY"), "{path}: {body}");
    }
}

#[test]
fn sessions_are_listed_by_folder_name_and_an_unreadable_one_is_listed_and_budgeted() {
    let (_scratch, sessions, id) = recorded_session();
    // A copy of the session under another name (its session.json keeps the old id).
    let copy = "20000101T000000Z";
    copy_dir(&sessions.join(&id), &sessions.join(copy));
    // A session whose session.json is not one, the oldest by its id.
    let unreadable = "19990101T000000Z";
    std::fs::create_dir(sessions.join(unreadable)).unwrap();
    std::fs::write(sessions.join(unreadable).join("session.json"), "{ torn").unwrap();
    std::fs::write(
        sessions.join(unreadable).join("fixes.jsonl"),
        vec![b'\n'; 5000],
    )
    .unwrap();

    let mut server = start_in(&sessions, &["--config", &sim_config()]);
    let list = listed(server.addr);
    let ids: Vec<&str> = list.iter().map(|s| s["id"].as_str().unwrap()).collect();
    let mut unique = ids.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), ids.len(), "no duplicate: {ids:?}");
    assert!(ids.contains(&id.as_str()) && ids.contains(&copy), "{ids:?}");
    let (code, info) = get(server.addr, &format!("/api/sessions/{copy}"));
    assert_eq!(code, 200);
    let info = json(&info);
    assert_eq!(info["id"], copy);
    assert_eq!(info["recorded_id"], id.as_str());
    let broken = list.iter().find(|s| s["id"] == unreadable).expect("listed");
    assert_eq!(broken["state"], "unreadable", "{broken}");
    assert!(broken["bytes"].as_u64().unwrap() >= 5000, "{broken}");
    let reason = broken["reason"].as_str().unwrap();
    assert!(
        reason.contains(&format!("{unreadable}/session.json")),
        "{reason}"
    );
    assert!(!reason.contains(sessions.to_str().unwrap()), "{reason}");
    assert_eq!(
        broken["start_time"], 915_148_800.0,
        "the time its id encodes"
    );
    server.child.kill().unwrap();
    server.child.wait().unwrap();

    // A budget of one byte deletes every session but the new one, the unreadable one first.
    let budgeted = start_in(
        &sessions,
        &["--config", &sim_config(), "--sessions-budget-bytes", "1"],
    );
    let own = own_session(budgeted.addr);
    let left: Vec<String> = std::fs::read_dir(&sessions)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(left, [own.as_str()]);
    let events = std::fs::read_to_string(sessions.join(&own).join("events.jsonl")).unwrap();
    let deleted: Vec<String> = events
        .lines()
        .map(json)
        .filter(|e| e["kind"] == "budget")
        .map(|e| e["message"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(deleted.len(), 4, "{deleted:?}");
    assert!(deleted[0].contains(unreadable), "{deleted:?}");
}

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The socket's next message, waited for at most 30 s.
async fn next(ws: &mut Socket) -> Option<Result<Message, tokio_tungstenite::tungstenite::Error>> {
    tokio::time::timeout(Duration::from_secs(30), ws.next())
        .await
        .expect("an answer within 30 s")
}

/// Opens a replay; Ok(socket) or Err((status, body)).
async fn open_replay(addr: SocketAddr, path: &str) -> Result<Socket, (u16, String)> {
    match tokio_tungstenite::connect_async(format!("ws://{addr}{path}")).await {
        Ok((ws, _)) => Ok(ws),
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
            let body = r.body().clone().unwrap_or_default();
            Err((
                r.status().as_u16(),
                String::from_utf8_lossy(&body).into_owned(),
            ))
        }
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn the_replay_speed_is_bounded_and_its_incoming_messages_are_capped() {
    let server = start(&["--config", &sim_config()]);
    // Enough Fixes for a replay at the slowest speed to last minutes (each gap is at most 10 s).
    wait_for_guided_fixes(server.addr, 8);
    let id = own_session(server.addr);
    let replay = |speed: &str| format!("/api/sessions/{id}/replay?speed={speed}");
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        for speed in ["1e-308", "0.001", "0", "-1", "101", "inf", "NaN"] {
            match open_replay(server.addr, &replay(speed)).await {
                Err((code, body)) => {
                    assert_eq!(code, 400, "speed {speed}: {body}");
                    assert!(
                        body.contains("speed must be from 0.01 to 100"),
                        "speed {speed}: {body}"
                    );
                }
                Ok(_) => panic!("speed {speed} accepted"),
            }
        }
        let mut ws = open_replay(server.addr, &replay("0.01")).await.unwrap();
        let first = next(&mut ws).await;
        assert!(matches!(first, Some(Ok(Message::Text(_)))), "{first:?}");
        // A small message is read and ignored: the replay goes on.
        ws.send(Message::Text("hello".into())).await.unwrap();
        let second = next(&mut ws).await;
        assert!(matches!(second, Some(Ok(Message::Text(_)))), "{second:?}");
        // 64 KiB: over the cap, the server ends the connection (instead of the next Fix,
        // 10 s later).
        ws.send(Message::Text("x".repeat(64 << 10).into()))
            .await
            .unwrap();
        let ended = loop {
            match next(&mut ws).await {
                Some(Ok(Message::Text(_))) => break false,
                Some(Ok(Message::Close(_)) | Err(_)) | None => break true,
                Some(Ok(_)) => {}
            }
        };
        assert!(ended, "a Fix came after the oversized message");
    });
}
