//! The onboard server end to end: the real binary serving the simulated excavator (rendered
//! frames through the real detector, estimator and guidance) over real HTTP and a real
//! WebSocket; and the stream's safety rule — when frames stop, `no_fix` with the reason `stale`
//! arrives within the limit, never the old number.

mod common;

use common::*;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use nalgebra::{Isometry3, Point3};

/// The server as a child process, killed when dropped, recording into its own folder.
struct Server {
    child: Child,
    addr: SocketAddr,
    sessions: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start(args: &[&str]) -> Server {
    let sessions = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_digsight"))
        .arg("serve")
        .args(args)
        .args(["--bind", "127.0.0.1:0", "--sessions"])
        .arg(sessions.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("the binary starts");
    let stdout = child.stdout.take().unwrap();
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line).unwrap();
    let addr = line
        .trim()
        .rsplit("http://")
        .next()
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    Server {
        child,
        addr,
        sessions,
    }
}

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(path)
}

/// One plain HTTP/1.1 request (a JSON body if any): (status code, body).
fn request(addr: SocketAddr, method: &str, path: &str, json: Option<&str>) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    let body = json.unwrap_or("");
    let content = json.map_or(String::new(), |j| {
        format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            j.len()
        )
    });
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{content}Connection: close\r\n\r\n{body}"
    )
    .unwrap();
    let mut response = String::new();
    s.read_to_string(&mut response).unwrap();
    let code = response[9..12].parse().unwrap();
    (
        code,
        response.split("\r\n\r\n").nth(1).unwrap_or("").to_string(),
    )
}

fn get(addr: SocketAddr, path: &str) -> (u16, String) {
    request(addr, "GET", path, None)
}

fn post(addr: SocketAddr, path: &str, json: &str) -> (u16, String) {
    request(addr, "POST", path, Some(json))
}

fn delete(addr: SocketAddr, path: &str) -> (u16, String) {
    request(addr, "DELETE", path, None)
}

/// Messages of a WebSocket route (`/api/stream`, a replay) for at most `within`, until `done`
/// says so.
fn stream(
    addr: SocketAddr,
    path: &str,
    within: Duration,
    mut done: impl FnMut(&serde_json::Value, Instant) -> bool,
) {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}{path}"))
            .await
            .expect("the WebSocket opens");
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            let left = deadline - Instant::now();
            let Ok(Some(Ok(message))) = tokio::time::timeout(left, ws.next()).await else {
                break;
            };
            if let tokio_tungstenite::tungstenite::Message::Text(text) = message {
                let v: serde_json::Value = serde_json::from_str(&text).unwrap();
                if done(&v, Instant::now()) {
                    return;
                }
            }
        }
        panic!("the stream did not deliver what was expected within {within:?}");
    });
}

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

/// A copy of config/sim-site.toml with absolute paths and the default 250 ms stale limit.
fn site_with_default_limit(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(repo("config/sim-site.toml"))
        .unwrap()
        .replace(
            "\"sim-stick.json\"",
            &format!("{:?}", repo("config/sim-stick.json")),
        )
        .replace(
            "\"../design_profiles/",
            &format!("\"{}/", repo("design_profiles").display()),
        )
        .replace("max_fix_age_ms = 900", "max_fix_age_ms = 250");
    let path = dir.join("site.toml");
    std::fs::write(&path, text).unwrap();
    path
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
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    sender.join().unwrap();
    let (_, status) = get(server.addr, "/api/status");
    let v: serde_json::Value = serde_json::from_str(&status).unwrap();
    let input = &v["pipeline"]["potentiometer"];
    assert!(input["readings"].as_u64().unwrap() > 10, "{input}");
    assert!(input["last_skew_s"].as_f64().unwrap() < 0.1, "{input}");
}

#[test]
fn the_design_is_switched_only_to_a_listed_file() {
    let server = start(&["--config", repo("config/sim-site.toml").to_str().unwrap()]);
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
    let mut server = start(&["--config", repo("config/sim-site.toml").to_str().unwrap()]);
    let mut guided = 0;
    stream(
        server.addr,
        "/api/stream",
        Duration::from_secs(60),
        |fix, _| {
            if fix["status"] != "no_fix" {
                guided += 1;
            }
            guided >= 3
        },
    );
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
    let (code, _) = delete(server.addr, &format!("/api/sessions/{id}"));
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

    // A power cut: the process killed outright. What was written replays to the same Fixes.
    server.child.kill().unwrap();
    server.child.wait().unwrap();
    let dir = server.sessions.path().join(&id);
    let run = digsight(&["session", "replay", dir.to_str().unwrap()]);
    let out = stdout(&run);
    println!("{out}{}", stderr(&run));
    assert!(run.status.success());
    assert!(out.contains("identical"), "{out}");
}
