//! The onboard server as a child process, and plain HTTP and WebSocket clients for it.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::StreamExt;

/// The server as a child process, killed when dropped, recording into its own folder.
pub struct Server {
    pub child: Child,
    pub addr: SocketAddr,
    /// Where it records.
    pub sessions: PathBuf,
    /// The sessions folder, if this server made it (removed when dropped).
    _scratch: Option<tempfile::TempDir>,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn start(args: &[&str]) -> Server {
    let scratch = tempfile::tempdir().unwrap();
    let mut server = start_in(scratch.path(), args);
    server._scratch = Some(scratch);
    server
}

/// As [`start`], recording into an existing folder (another server's sessions, say).
pub fn start_in(sessions: &Path, args: &[&str]) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_digsight"))
        .arg("serve")
        .args(args)
        .args(["--bind", "127.0.0.1:0", "--sessions"])
        .arg(sessions)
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
        sessions: sessions.to_owned(),
        _scratch: None,
    }
}

pub fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(path)
}

/// The tokens tests start servers with (README, "Access").
pub const OPERATOR_TOKEN: &str = "test-operator-7d1f0c2a9b8e4f65";
pub const VIEWER_TOKEN: &str = "test-viewer-3e9a6b1c0d2f7a48";

/// `--operator-token-file` and `--viewer-token-file` arguments, the files written into `dir`.
pub fn token_args(dir: &Path) -> Vec<String> {
    let operator = dir.join("operator.token");
    let viewer = dir.join("viewer.token");
    std::fs::write(&operator, format!("{OPERATOR_TOKEN}\n")).unwrap();
    std::fs::write(&viewer, format!("{VIEWER_TOKEN}\n")).unwrap();
    vec![
        "--operator-token-file".into(),
        operator.display().to_string(),
        "--viewer-token-file".into(),
        viewer.display().to_string(),
    ]
}

/// One plain HTTP/1.1 request (a JSON body if any): (status code, body).
pub fn request(addr: SocketAddr, method: &str, path: &str, json: Option<&str>) -> (u16, String) {
    request_with(addr, method, path, json, "")
}

/// As an operator: the operator token in the `Authorization` header.
pub fn request_as_operator(
    addr: SocketAddr,
    method: &str,
    path: &str,
    json: Option<&str>,
) -> (u16, String) {
    let auth = format!("Authorization: Bearer {OPERATOR_TOKEN}\r\n");
    request_with(addr, method, path, json, &auth)
}

/// [`request`] with extra header lines (each ending in CRLF).
pub fn request_with(
    addr: SocketAddr,
    method: &str,
    path: &str,
    json: Option<&str>,
    headers: &str,
) -> (u16, String) {
    let (code, _, body) = exchange(addr, method, path, json, headers);
    (code, body)
}

/// One request: (status code, response head, body).
pub fn exchange(
    addr: SocketAddr,
    method: &str,
    path: &str,
    json: Option<&str>,
    headers: &str,
) -> (u16, String, String) {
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
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{headers}{content}Connection: close\r\n\r\n{body}"
    )
    .unwrap();
    let mut response = Vec::new();
    s.read_to_end(&mut response).unwrap();
    let (code, body) = split_response(&response);
    let head = String::from_utf8_lossy(&response[..response.len() - body.len()]).into_owned();
    (code, head, String::from_utf8_lossy(body).into_owned())
}

/// (status code, body) of a raw HTTP/1.1 response.
fn split_response(response: &[u8]) -> (u16, &[u8]) {
    let code = std::str::from_utf8(&response[9..12])
        .unwrap()
        .parse()
        .unwrap();
    let body = response
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or(&[][..], |i| &response[i + 4..]);
    (code, body)
}

/// A GET whose body is bytes (a download).
pub fn get_bytes(addr: SocketAddr, path: &str) -> (u16, Vec<u8>) {
    get_bytes_with(addr, path, "")
}

/// [`get_bytes`] with extra header lines (each ending in CRLF).
pub fn get_bytes_with(addr: SocketAddr, path: &str, headers: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\n{headers}Connection: close\r\n\r\n"
    )
    .unwrap();
    let mut response = Vec::new();
    s.read_to_end(&mut response).unwrap();
    let (code, body) = split_response(&response);
    let head = String::from_utf8_lossy(&response[..response.len() - body.len()]).to_lowercase();
    if head.contains("transfer-encoding: chunked") {
        return (code, dechunk(body));
    }
    (code, body.to_vec())
}

/// [`get_bytes`] as a slow client reads (a reviewer on a site's mobile link): a small receive
/// buffer, `chunk` bytes at a time with a `pause` between them, so that the server's writing
/// of the body waits on the client.
pub fn get_bytes_slowly(
    addr: SocketAddr,
    path: &str,
    chunk: usize,
    pause: Duration,
) -> (u16, Vec<u8>) {
    let socket = socket2::Socket::new(
        socket2::Domain::for_address(addr),
        socket2::Type::STREAM,
        None,
    )
    .unwrap();
    socket.set_recv_buffer_size(chunk).unwrap();
    socket.connect(&addr.into()).unwrap();
    let mut s: TcpStream = socket.into();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut response = Vec::new();
    let mut buf = vec![0; chunk];
    loop {
        let n = s.read(&mut buf).unwrap();
        if n == 0 {
            break;
        }
        response.extend_from_slice(&buf[..n]);
        std::thread::sleep(pause);
    }
    let (code, body) = split_response(&response);
    let head = String::from_utf8_lossy(&response[..response.len() - body.len()]).to_lowercase();
    if head.contains("transfer-encoding: chunked") {
        return (code, dechunk(body));
    }
    (code, body.to_vec())
}

/// The payload of a chunked HTTP/1.1 body.
fn dechunk(mut body: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let line_end = body
            .windows(2)
            .position(|w| w == b"\r\n")
            .expect("a chunk size line");
        let size_text = std::str::from_utf8(&body[..line_end]).unwrap();
        let size = usize::from_str_radix(size_text.split(';').next().unwrap().trim(), 16).unwrap();
        if size == 0 {
            return out;
        }
        let start = line_end + 2;
        out.extend_from_slice(&body[start..start + size]);
        body = &body[start + size + 2..];
    }
}

pub fn get(addr: SocketAddr, path: &str) -> (u16, String) {
    request(addr, "GET", path, None)
}

pub fn post(addr: SocketAddr, path: &str, json: &str) -> (u16, String) {
    request(addr, "POST", path, Some(json))
}

pub fn delete(addr: SocketAddr, path: &str) -> (u16, String) {
    request(addr, "DELETE", path, None)
}

/// A runtime of one worker for a bench's WebSocket clients, which must leave the cores to the
/// server under test.
pub fn client_runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap()
}

/// Messages of a WebSocket route (`/api/stream`, a replay) for at most `within`, until `done`
/// says so.
pub fn stream(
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

/// Waits (at most a minute) until the server's stream has delivered `n` Fixes with teeth.
pub fn wait_for_guided_fixes(addr: SocketAddr, n: usize) {
    let mut guided = 0;
    stream(addr, "/api/stream", Duration::from_secs(60), |fix, _| {
        guided += usize::from(fix["status"] != "no_fix");
        guided >= n
    });
}

/// Waits (30 s at most) until the session at `dir` has a recorded image on disk: the recorder
/// writes them behind the Fixes, and at the simulator's 15 Hz a few Fixes come first.
pub fn wait_for_recorded_image(dir: &Path) {
    let images = dir.join("images");
    let has_jpg = |camera: std::fs::DirEntry| {
        std::fs::read_dir(camera.path()).is_ok_and(|mut files| {
            files.any(|f| f.is_ok_and(|f| f.path().extension().is_some_and(|e| e == "jpg")))
        })
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    while !std::fs::read_dir(&images).is_ok_and(|cameras| cameras.flatten().any(has_jpg)) {
        assert!(
            Instant::now() < deadline,
            "no recorded image in {}",
            images.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The folder of the one session a server recorded (the server may be gone).
pub fn session_dir(server: &Server) -> PathBuf {
    std::fs::read_dir(&server.sessions)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.is_dir())
        .expect("a session folder")
}

/// A copy of config/sim-site.toml with absolute paths (its stale limit is the default 250 ms);
/// `edit` may change its text further.
pub fn sim_site_copy(dir: &Path, edit: impl FnOnce(String) -> String) -> PathBuf {
    let text = std::fs::read_to_string(repo("config/sim-site.toml"))
        .unwrap()
        .replace(
            "\"sim-stick.json\"",
            &format!("{:?}", repo("config/sim-stick.json")),
        )
        .replace(
            "\"../design_profiles/",
            &format!("\"{}/", repo("design_profiles").display()),
        );
    let path = dir.join("site.toml");
    std::fs::write(&path, edit(text)).unwrap();
    path
}

/// [`sim_site_copy`] unchanged.
pub fn site_with_default_limit(dir: &Path) -> PathBuf {
    sim_site_copy(dir, |t| t)
}

/// `digsight sim render` of a site's first `frames` frames at `rate` Hz into `out` (PGM).
pub fn render_sim(site: &Path, frames: u64, rate: &str, out: &Path) {
    let rendered = Command::new(env!("CARGO_BIN_EXE_digsight"))
        .args([
            "sim", "render", "--format", "pgm", "--rate", rate, "--config",
        ])
        .arg(site)
        .args(["--frames", &frames.to_string(), "--out"])
        .arg(out)
        .output()
        .expect("the binary runs");
    assert!(
        rendered.status.success(),
        "{}",
        String::from_utf8_lossy(&rendered.stderr)
    );
}

/// A memory figure of a process from `/proc/PID/status` (e.g. `RssAnon`, `VmHWM`), MB.
pub fn proc_status_mb(pid: u32, field: &str) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// A process's resident anonymous memory (heap and stacks, not mapped files), MB.
pub fn rss_anon_mb(pid: u32) -> f64 {
    proc_status_mb(pid, "RssAnon")
}

/// Copies a folder and everything in it.
pub fn copy_dir(from: &Path, to: &Path) {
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
