//! The V4L2 source end to end, on a machine without cameras: the real binary serving a site
//! whose cameras name devices that do not exist must keep serving, say on stderr and in
//! `/api/status` which device is missing and that it keeps retrying, and stream `no_fix` with
//! `camera_down` — never a number, never a crash.

mod common;

use common::*;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::StreamExt;

const BENCH_DEVICE: &str = "/dev/v4l/by-id/digsight-test-missing-bench";
const STICK_DEVICE: &str = "/dev/video-digsight-test-missing-stick";

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(path)
        .canonicalize()
        .unwrap()
}

/// config/sim-site.toml with the files it names made absolute and, for the cameras in
/// `devices`, a `device` table.
fn site(dir: &Path, devices: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(repo("config/sim-site.toml")).unwrap();
    let stick = repo("config/sim-stick.json");
    let profiles = repo("design_profiles");
    text = text
        .replace(
            "\"sim-stick.json\"",
            &format!("{:?}", stick.display().to_string()),
        )
        .replace(
            "\"../design_profiles/",
            &format!("\"{}/", profiles.display()),
        );
    for (camera, path) in devices {
        let line = format!("name = \"{camera}\"\n");
        assert!(
            text.contains(&line),
            "no camera {camera} in the sample site"
        );
        text = text.replace(
            &line,
            &format!("{line}device = {{ path = \"{path}\", format = \"GREY\", fps = 30 }}\n"),
        );
    }
    let path = dir.join("site.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The server as a child process (killed when dropped), its stderr collected.
struct Server {
    child: Child,
    addr: SocketAddr,
    stderr: Arc<Mutex<String>>,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start(config: &Path) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_digsight"))
        .args([
            "serve",
            "--source",
            "v4l",
            "--no-record",
            "--bind",
            "127.0.0.1:0",
        ])
        .arg("--config")
        .arg(config)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    let stderr = Arc::new(Mutex::new(String::new()));
    let mut pipe = child.stderr.take().unwrap();
    let collected = Arc::clone(&stderr);
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = pipe.read(&mut buf) {
            if n == 0 {
                break;
            }
            collected
                .lock()
                .unwrap()
                .push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    });
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .rsplit("http://")
        .next()
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| {
            std::thread::sleep(Duration::from_millis(200));
            panic!("no address in {line:?}; stderr: {}", stderr.lock().unwrap())
        });
    Server {
        child,
        addr,
        stderr,
    }
}

fn get(addr: SocketAddr, path: &str) -> (u16, serde_json::Value) {
    let mut s = TcpStream::connect(addr).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut response = String::new();
    s.read_to_string(&mut response).unwrap();
    let code = response[9..12].parse().unwrap();
    let body = response.split("\r\n\r\n").nth(1).unwrap_or("");
    (
        code,
        serde_json::from_str(body).unwrap_or(serde_json::Value::Null),
    )
}

#[test]
fn serves_without_cameras_and_says_which_device_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let config = site(
        dir.path(),
        &[("bench", BENCH_DEVICE), ("stick", STICK_DEVICE)],
    );
    let started = Instant::now();
    let server = start(&config);

    // Serving, and still serving 2 s later: a missing camera never stops the server.
    while started.elapsed() < Duration::from_millis(2500) {
        let (code, health) = get(server.addr, "/api/health");
        assert_eq!(code, 200);
        assert_eq!(health["status"], "ok", "{health}");
        std::thread::sleep(Duration::from_millis(250));
    }
    assert!(server.child.id() > 0);

    let (code, status) = get(server.addr, "/api/status");
    assert_eq!(code, 200);
    let pipeline = &status["pipeline"];
    assert_eq!(pipeline["source"], "v4l (2 cameras)", "{status}");
    assert_eq!(pipeline["state"], "running", "{status}");
    let cameras = pipeline["cameras"].as_array().unwrap();
    assert_eq!(cameras.len(), 2);
    for (camera, device) in cameras.iter().zip([BENCH_DEVICE, STICK_DEVICE]) {
        assert_eq!(camera["delivering"], false, "{camera}");
        let reason = camera["reason"].as_str().unwrap_or_default();
        assert!(
            reason.starts_with(&format!("{device}: No such file or directory"))
                && reason.contains("retrying in"),
            "{camera}"
        );
    }
    // With both cameras down the pairing still emits (empty) sets for the estimator.
    let pairing = &pipeline["pairing"];
    assert_eq!(pairing["tolerance_ms"], 15.0, "{status}");
    assert_eq!(pairing["timeout_ms"], 500.0, "{status}");
    assert!(pairing["sets"].as_u64().unwrap_or(0) >= 3, "{status}");
    assert!(
        pipeline["frames_estimated"].as_u64().unwrap_or(0) >= 1,
        "{status}"
    );

    let stderr = server.stderr.lock().unwrap().clone();
    for (camera, device) in [("bench", BENCH_DEVICE), ("stick", STICK_DEVICE)] {
        let said = stderr.lines().find(|l| l.contains(device));
        let said = said.unwrap_or_else(|| panic!("stderr names no {device}: {stderr}"));
        assert!(
            said.contains(&format!("{camera:?}")) && said.contains("retrying"),
            "{said}"
        );
    }
    // Said once, not at every retry.
    assert_eq!(stderr.matches(BENCH_DEVICE).count(), 1, "{stderr}");

    // The stream says no_fix because the cameras are down, never a number.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let reasons = runtime.block_on(async {
        let (mut ws, _) =
            tokio_tungstenite::connect_async(format!("ws://{}/api/stream", server.addr))
                .await
                .expect("the WebSocket opens");
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            let left = deadline - Instant::now();
            let Ok(Some(Ok(message))) = tokio::time::timeout(left, ws.next()).await else {
                break;
            };
            if let tokio_tungstenite::tungstenite::Message::Text(text) = message {
                let fix: serde_json::Value = serde_json::from_str(&text).unwrap();
                assert_eq!(fix["status"], "no_fix", "{fix}");
                let reasons = fix["reasons"].to_string();
                if reasons.contains("camera_down") {
                    return reasons;
                }
            }
        }
        panic!("no no_fix with camera_down within 5 s");
    });
    assert!(
        reasons.contains("bench") && reasons.contains("stick"),
        "{reasons}"
    );
}

#[test]
fn a_camera_without_a_device_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let config = site(dir.path(), &[("bench", BENCH_DEVICE)]);
    let out = digsight(&[
        "serve",
        "--source",
        "v4l",
        "--no-record",
        "--bind",
        "127.0.0.1:0",
        "--config",
        config.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("cameras[1] (\"stick\").device: missing") && err.contains("site.toml"),
        "{err}"
    );
}

/// `serve --source v4l` with this site: it must refuse; its stderr.
fn refused(config: &std::path::Path) -> String {
    let out = digsight(&[
        "serve",
        "--source",
        "v4l",
        "--config",
        config.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    stderr(&out)
}

#[test]
fn a_bad_device_table_names_the_site_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let config = site(
        dir.path(),
        &[("bench", BENCH_DEVICE), ("stick", STICK_DEVICE)],
    );
    let text = std::fs::read_to_string(&config)
        .unwrap()
        .replacen("fps = 30", "fps = -1", 1);
    std::fs::write(&config, text).unwrap();
    let err = refused(&config);
    assert!(
        err.contains("site.toml") && err.contains("cameras[0] (\"bench\").device.fps"),
        "{err}"
    );

    let config = site(
        dir.path(),
        &[("bench", BENCH_DEVICE), ("stick", STICK_DEVICE)],
    );
    let mut text = std::fs::read_to_string(&config).unwrap();
    assert!(
        text.trim_end().ends_with("max_fix_age_ms = 250"),
        "[server] is the last table"
    );
    text.push_str("pairing_tolerance_ms = 0\n");
    std::fs::write(&config, text).unwrap();
    let err = refused(&config);
    assert!(
        err.contains("site.toml") && err.contains("server.pairing_tolerance_ms"),
        "{err}"
    );
}

#[test]
fn devices_lists_none_on_a_machine_without_cameras() {
    let present = std::fs::read_dir("/dev")
        .map(|d| {
            d.flatten()
                .any(|e| e.file_name().to_string_lossy().starts_with("video"))
        })
        .unwrap_or(false);
    let out = digsight(&["devices"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json = digsight(&["devices", "--json"]);
    assert!(json.status.success(), "{}", stderr(&json));
    let listed: serde_json::Value = serde_json::from_str(&stdout(&json)).unwrap();
    if !present {
        assert_eq!(stdout(&out), "no V4L2 devices (/dev/video*)\n");
        assert_eq!(listed, serde_json::json!([]));
    }
}
