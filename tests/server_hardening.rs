//! What a viewer, a link or another page must not be able to do to the real server (issue 14,
//! README "Access"): send a login elsewhere, lock the operator out of guidance, guess tokens at
//! speed, hold a connection with a download it never reads, learn the token from a cookie,
//! reach a token-less server through a foreign host name or page, crash a stream with an
//! absurd rate, or fill memory with WebSocket messages.

mod common;

use std::io::{Read, Write};
use std::net::{IpAddr, SocketAddr, TcpStream};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::server::*;
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

fn sim_args(tokens: &Path, more: &[&str]) -> Vec<String> {
    let mut args = vec![
        "--config".to_string(),
        repo("config/sim-site.toml").display().to_string(),
    ];
    args.extend(token_args(tokens));
    args.extend(more.iter().map(|s| s.to_string()));
    args
}

fn strs(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

fn bearer(token: &str) -> String {
    format!("Authorization: Bearer {token}\r\n")
}

fn header_value(head: &str, name: &str) -> Option<String> {
    head.lines().find_map(|l| {
        let (n, v) = l.split_once(':')?;
        n.eq_ignore_ascii_case(name).then(|| v.trim().to_string())
    })
}

/// One request from a chosen loopback source address (127.0.0.2, …): another client.
fn request_from(
    source: IpAddr,
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &str,
) -> (u16, String) {
    let socket = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    socket.bind(&SocketAddr::new(source, 0).into()).unwrap();
    socket.connect(&addr.into()).unwrap();
    let mut s: TcpStream = socket.into();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{headers}Content-Length: 0\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut response = Vec::new();
    s.read_to_end(&mut response).unwrap();
    let text = String::from_utf8_lossy(&response).into_owned();
    let code = text.get(9..12).and_then(|c| c.parse().ok()).unwrap_or(0);
    (code, text)
}

/// A metric's value from `/metrics`.
fn metric(addr: SocketAddr, name: &str) -> f64 {
    let (code, text) = request_with(addr, "GET", "/metrics", None, &bearer(VIEWER_TOKEN));
    assert_eq!(code, 200, "{text}");
    metric_in(&text, name)
}

/// A metric's value in the text of `/metrics`.
fn metric_in(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap_or_else(|| panic!("no {name} in /metrics"))
}

/// A WebSocket request to the server with extra headers.
fn ws_request(
    addr: SocketAddr,
    path: &str,
    headers: &[(&'static str, String)],
) -> tokio_tungstenite::tungstenite::handshake::client::Request {
    let mut request = format!("ws://{addr}{path}").into_client_request().unwrap();
    for (name, value) in headers {
        request.headers_mut().insert(*name, value.parse().unwrap());
    }
    request
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Opens a WebSocket: Ok(socket) or Err(HTTP status).
async fn ws_open(
    addr: SocketAddr,
    path: &str,
    headers: &[(&'static str, String)],
) -> Result<Ws, u16> {
    match tokio_tungstenite::connect_async(ws_request(addr, path, headers)).await {
        Ok((ws, _)) => Ok(ws),
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => Err(r.status().as_u16()),
        Err(e) => panic!("{path}: {e}"),
    }
}

/// The first text message within `within`, if any.
async fn first_text(ws: &mut Ws, within: Duration) -> Option<String> {
    let deadline = tokio::time::Instant::now() + within;
    loop {
        match tokio::time::timeout_at(deadline, ws.next()).await {
            Ok(Some(Ok(Message::Text(t)))) => return Some(t.to_string()),
            Ok(Some(Ok(_))) => continue,
            _ => return None,
        }
    }
}

fn viewer_header() -> Vec<(&'static str, String)> {
    vec![("Authorization", format!("Bearer {VIEWER_TOKEN}"))]
}

fn operator_header() -> Vec<(&'static str, String)> {
    vec![("Authorization", format!("Bearer {OPERATOR_TOKEN}"))]
}

/// Item 3: a login goes back only to a view of this server; no `next` gives a 500.
#[test]
fn a_login_link_goes_back_only_to_a_view_of_this_server() {
    let tokens = tempfile::tempdir().unwrap();
    let server = start(&strs(&sim_args(tokens.path(), &["--no-record"])));
    let addr = server.addr;
    for next in [
        "/%09/evil.example/",
        "/%0a/evil.example/",
        "/%0d/evil.example/",
        "/%00/evil.example/",
        "/%C3%A9",
        "%2F%2Fevil.example%2F",
        "https://evil.example/",
        "/%5Cevil.example",
        "/%20/evil.example",
        "/api/sessions",
    ] {
        let link = format!("/api/login?token={VIEWER_TOKEN}&next={next}");
        let (code, head, _) = exchange(addr, "GET", &link, None, "");
        assert_eq!(code, 303, "next={next}: {head}");
        assert_eq!(
            header_value(&head, "location").as_deref(),
            Some("/"),
            "next={next}"
        );
    }
    let link =
        format!("/api/login?token={VIEWER_TOKEN}&next=%2Freview%2F%3Fsession%3D20260101T000000Z");
    let (_, head, _) = exchange(addr, "GET", &link, None, "");
    assert_eq!(
        header_value(&head, "location").as_deref(),
        Some("/review/?session=20260101T000000Z"),
        "a view's own query is kept"
    );
}

/// Items 4 and 9: viewers that take a place and never acknowledge cannot keep the operator's
/// token from its stream, are dropped after the ack timeout (5 s), and cannot ask for a rate
/// that stops the stream (or panics it).
#[test]
fn viewers_that_never_ack_cannot_lock_the_operator_out() {
    let tokens = tempfile::tempdir().unwrap();
    let args = sim_args(tokens.path(), &["--no-record", "--max-stream-clients", "3"]);
    let server = start(&strs(&args));
    let addr = server.addr;
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        // Three viewers fill the places and never read nor ack.
        let mut hogs = Vec::new();
        for _ in 0..3 {
            hogs.push(
                ws_open(addr, "/api/stream?ack=1", &viewer_header())
                    .await
                    .unwrap(),
            );
        }
        let filled = Instant::now();
        assert_eq!(
            ws_open(addr, "/api/stream", &viewer_header()).await.err(),
            Some(503),
            "a fourth viewer is refused"
        );
        // The operator's token still gets its stream, by header and by its login's cookie.
        let mut operator = ws_open(addr, "/api/stream", &operator_header())
            .await
            .expect("the operator's place");
        let message = first_text(&mut operator, Duration::from_secs(30)).await;
        assert!(
            message.is_some_and(|m| m.contains("\"status\"")),
            "the operator's stream delivers"
        );
        let json = format!(r#"{{"token": "{OPERATOR_TOKEN}"}}"#);
        let (_, head, _) = exchange(addr, "POST", "/api/login", Some(&json), "");
        let pair = header_value(&head, "set-cookie")
            .and_then(|c| c.split(';').next().map(str::to_owned))
            .expect("a login cookie");
        let mut tablet = ws_open(addr, "/api/stream?ack=2", &[("Cookie", pair)])
            .await
            .expect("the operator's login takes an operator place");
        assert!(
            first_text(&mut tablet, Duration::from_secs(30))
                .await
                .is_some()
        );

        // The hogs are dropped once their window has been full for 5 s, and a viewer gets in
        // again. (60 s: a safety limit for a busy machine, not the figure.)
        let deadline = Instant::now() + Duration::from_secs(60);
        while metric(addr, "digsight_stream_clients_dropped_total") < 3.0 {
            assert!(
                Instant::now() < deadline,
                "the silent viewers were never dropped"
            );
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
        println!(
            "the silent viewers were dropped {:?} after the places filled",
            filled.elapsed()
        );
        assert!(
            filled.elapsed() >= Duration::from_secs(4),
            "dropped by the ack timeout, not at once ({:?})",
            filled.elapsed()
        );
        let deadline = Instant::now() + Duration::from_secs(10);
        while ws_open(addr, "/api/stream", &viewer_header())
            .await
            .is_err()
        {
            assert!(
                Instant::now() < deadline,
                "the freed places were not given back"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        drop(hogs);
    });

    // Rates that would stop a stream (or overflow a duration) are refused up front.
    runtime.block_on(async {
        for hz in ["1e-19", "1e-308", "0", "-1", "NaN", "inf", "1e9"] {
            let path = format!("/api/stream?max_hz={hz}");
            assert_eq!(
                ws_open(addr, &path, &viewer_header()).await.err(),
                Some(400),
                "max_hz={hz}"
            );
        }
        let mut thin = ws_open(addr, "/api/stream?max_hz=0.2", &viewer_header())
            .await
            .expect("the thinnest stream allowed");
        assert!(
            first_text(&mut thin, Duration::from_secs(30))
                .await
                .is_some()
        );
    });
    assert_eq!(
        request(addr, "GET", "/api/health", None).0,
        200,
        "still serving"
    );
}

/// Item 6: wrong tokens in the header or the cookie are slowed, counted per client address,
/// logged without the token, and after ten the address is refused for a minute — other
/// addresses are not. Weak tokens are refused at start.
#[test]
fn wrong_tokens_are_slowed_limited_per_client_and_logged() {
    let scratch = tempfile::tempdir().unwrap();
    let err = scratch.path().join("stderr.txt");
    let mut args = sim_args(scratch.path(), &["--no-record"]);
    args.extend(["--bind".into(), "127.0.0.1:0".into()]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_digsight"))
        .arg("serve")
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .unwrap();
    let addr = address_from(&mut child);
    let guesses: Vec<String> = (0..10)
        .map(|i| format!("guess-{i:02}-5f0e1d2c3b4a5968"))
        .collect();
    let started = Instant::now();
    for guess in &guesses {
        let (code, _) = request_with(addr, "GET", "/api/status", None, &bearer(guess));
        assert_eq!(code, 401);
    }
    assert!(
        started.elapsed() >= Duration::from_millis(2700),
        "each wrong token costs 0.3 s: {:?}",
        started.elapsed()
    );
    let (code, head, _) = exchange(addr, "GET", "/api/status", None, &bearer(VIEWER_TOKEN));
    assert_eq!(code, 429, "blocked, even with the right token: no oracle");
    assert!(header_value(&head, "retry-after").is_some(), "{head}");
    let json = format!(r#"{{"token": "{VIEWER_TOKEN}"}}"#);
    assert_eq!(request(addr, "POST", "/api/login", Some(&json)).0, 429);
    assert_eq!(
        request(addr, "GET", "/api/health", None).0,
        200,
        "the address may still use what needs no credentials"
    );
    // Another client is not affected.
    let other: IpAddr = "127.0.0.2".parse().unwrap();
    let (code, _) = request_from(other, addr, "GET", "/api/status", &bearer(VIEWER_TOKEN));
    assert_eq!(code, 200);
    // Guessing login ids through the cookie is counted the same way.
    let third: IpAddr = "127.0.0.3".parse().unwrap();
    for i in 0..10 {
        let cookie = format!("Cookie: digsight_login={i:064x}\r\n");
        let (code, text) = request_from(third, addr, "GET", "/api/status", &cookie);
        assert_eq!(code, 401, "{text}");
        assert!(
            text.to_lowercase().contains("set-cookie: digsight_login=;"),
            "an unknown login is cleared: {text}"
        );
    }
    let cookie = format!("Cookie: digsight_login={:064x}\r\n", 99);
    assert_eq!(
        request_from(third, addr, "GET", "/api/status", &cookie).0,
        429
    );
    assert!(metric_from(other, addr, "digsight_auth_failures_total") >= 20.0);
    child.kill().unwrap();
    child.wait().unwrap();
    let log = std::fs::read_to_string(&err).unwrap();
    assert!(
        log.contains("a wrong credential from 127.0.0.1 (Authorization header)"),
        "{log}"
    );
    assert!(
        log.contains("127.0.0.1 offered 10 wrong credentials"),
        "{log}"
    );
    assert!(
        log.contains("127.0.0.3 offered 10 wrong credentials"),
        "{log}"
    );
    assert!(
        log.lines().filter(|l| l.contains("127.0.0.1")).count() <= 3,
        "a guessing client cannot flood the log: {log}"
    );
    for guess in &guesses {
        assert!(!log.contains(guess.as_str()), "a token in the log: {log}");
    }

    // Tokens a guesser would try first are refused when the server starts.
    for weak in ["aaaaaaaaaaaaaaaa", "abcdefghijklmnop", "secretsecretsecret"] {
        let file = scratch.path().join("weak.token");
        std::fs::write(&file, format!("{weak}\n")).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_digsight"))
            .args(["serve", "--no-record", "--viewer-token-file"])
            .arg(&file)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{weak} was accepted");
        assert!(
            text.contains("too easy to guess") && !text.contains(weak),
            "{text}"
        );
    }
}

fn metric_from(source: IpAddr, addr: SocketAddr, name: &str) -> f64 {
    let (code, text) = request_from(source, addr, "GET", "/metrics", &bearer(VIEWER_TOKEN));
    assert_eq!(code, 200, "{text}");
    metric_in(&text, name)
}

/// The address a server prints on its first line of stdout.
fn address_from(child: &mut std::process::Child) -> SocketAddr {
    use std::io::BufRead;
    let stdout = child.stdout.take().unwrap();
    let mut line = String::new();
    std::io::BufReader::new(stdout)
        .read_line(&mut line)
        .unwrap();
    line.trim()
        .rsplit("http://")
        .next()
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"))
}

/// Item 7: a download its client never reads ends after the write stall limit (20 s), while
/// one that is read arrives whole.
#[test]
fn a_download_that_is_never_read_does_not_hold_its_connection() {
    let tokens = tempfile::tempdir().unwrap();
    let server = start(&strs(&sim_args(tokens.path(), &[])));
    let addr = server.addr;
    // A closed session beside the running one, with a recording larger than every buffer.
    let running = session_dir(&server);
    let id = "20200101T000000Z";
    let planted = server.sessions.join(id);
    std::fs::create_dir(&planted).unwrap();
    let meta = std::fs::read_to_string(running.join("session.json")).unwrap();
    let mut meta: serde_json::Value = serde_json::from_str(&meta).unwrap();
    meta["id"] = id.into();
    meta["closed"] = true.into();
    std::fs::write(planted.join("session.json"), meta.to_string()).unwrap();
    let size = 16 << 20;
    let bytes: Vec<u8> = (0..size)
        .map(|i: usize| (i.wrapping_mul(2654435761) >> 13) as u8)
        .collect();
    std::fs::write(planted.join("recording.rrd"), &bytes).unwrap();
    let path = format!("/api/sessions/{id}/recording.rrd");

    let socket = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    socket.set_recv_buffer_size(4096).unwrap();
    socket.connect(&addr.into()).unwrap();
    let mut stalled: TcpStream = socket.into();
    write!(
        stalled,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\n{}\r\n",
        bearer(VIEWER_TOKEN)
    )
    .unwrap();
    let mut head = [0u8; 512];
    let n = stalled.read(&mut head).unwrap();
    assert!(String::from_utf8_lossy(&head[..n]).starts_with("HTTP/1.1 200"));
    let started = Instant::now();

    // Meanwhile a reader gets the whole file.
    let (code, whole) = get_bytes_with(addr, &path, &bearer(VIEWER_TOKEN));
    assert_eq!((code, whole.len()), (200, size));

    // 60 s: a safety limit for a busy machine; the server's limit is 20 s.
    let deadline = started + Duration::from_secs(60);
    while metric(addr, "digsight_http_write_stalls_total") < 1.0 {
        assert!(
            Instant::now() < deadline,
            "the unread download still holds its connection"
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    let waited = started.elapsed();
    assert!(waited >= Duration::from_secs(15), "cut after {waited:?}");
    stalled
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut rest = Vec::new();
    let _ = stalled.read_to_end(&mut rest);
    assert!(
        rest.len() + n < size,
        "the connection was ended, not served to the end ({} bytes)",
        rest.len() + n
    );
}

/// Item 8: the cookie holds a login id that dies at logout, never the token; the server
/// answers only to its own names; a WebSocket opens only from its own origin.
#[test]
fn cookies_hold_logins_and_foreign_names_and_origins_are_refused() {
    let tokens = tempfile::tempdir().unwrap();
    let args = sim_args(
        tokens.path(),
        &["--no-record", "--server-name", "ex1.site.lan"],
    );
    let server = start(&strs(&args));
    let addr = server.addr;
    let json = format!(r#"{{"token": "{OPERATOR_TOKEN}"}}"#);
    let (code, head, _) = exchange(addr, "POST", "/api/login", Some(&json), "");
    assert_eq!(code, 200);
    let cookie = header_value(&head, "set-cookie").unwrap();
    assert!(!cookie.contains(OPERATOR_TOKEN), "{cookie}");
    let pair = cookie.split(';').next().unwrap().to_string();
    let id = pair.strip_prefix("digsight_login=").unwrap();
    assert!(
        id.len() == 64 && id.bytes().all(|b| b.is_ascii_hexdigit()),
        "{id}"
    );
    let line = format!("Cookie: {pair}\r\n");
    assert_eq!(request_with(addr, "GET", "/api/status", None, &line).0, 200);
    // The id is no token: not as a Bearer header, and not for an operator action.
    assert_eq!(
        request_with(addr, "GET", "/api/status", None, &bearer(id)).0,
        401
    );
    let switch = Some(r#"{"file": "curved-trench.xml"}"#);
    assert_eq!(
        request_with(addr, "POST", "/api/design/active", switch, &line).0,
        403
    );
    // After logout the id opens nothing.
    assert_eq!(
        request_with(addr, "POST", "/api/logout", None, &line).0,
        204
    );
    assert_eq!(request_with(addr, "GET", "/api/status", None, &line).0, 401);

    // Host names: addresses, localhost and --server-name only.
    let port = addr.port();
    for (host, expected) in [
        (format!("127.0.0.1:{port}"), 200),
        (format!("localhost:{port}"), 200),
        (format!("EX1.site.lan:{port}"), 200),
        (format!("evil.example:{port}"), 421),
        (format!("127.0.0.1.evil.example:{port}"), 421),
    ] {
        let code = host_request(addr, &host);
        assert_eq!(code, expected, "Host: {host}");
    }

    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let own = format!("http://{addr}");
        for (origin, ok) in [
            (own.as_str(), true),
            ("http://evil.example", false),
            ("null", false),
            ("https://127.0.0.1", false),
        ] {
            let mut headers = viewer_header();
            headers.push(("Origin", origin.to_string()));
            let opened = ws_open(addr, "/api/stream", &headers).await;
            assert_eq!(opened.is_ok(), ok, "Origin: {origin}");
            if !ok {
                assert_eq!(opened.err(), Some(403), "Origin: {origin}");
            }
        }
    });
}

fn host_request(addr: SocketAddr, host: &str) -> u16 {
    let mut s = TcpStream::connect(addr).unwrap();
    write!(
        s,
        "GET /api/health HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut response = String::new();
    s.read_to_string(&mut response).unwrap();
    response[9..12].parse().unwrap()
}

/// Item 10 and the static half of item 11: a client's WebSocket message is cut at 4 KiB (the
/// protocol needs under 100 bytes), and a path no file can have is 404, not 500.
#[test]
fn large_websocket_messages_and_impossible_paths_are_refused() {
    let tokens = tempfile::tempdir().unwrap();
    let server = start(&strs(&sim_args(tokens.path(), &["--no-record"])));
    let addr = server.addr;
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let mut ws = ws_open(addr, "/api/stream", &viewer_header())
            .await
            .unwrap();
        ws.send(Message::Text(
            format!(r#"{{"ping": 1, "pad": "{}"}}"#, "x".repeat(64 << 10)).into(),
        ))
        .await
        .unwrap();
        // 30 s: a safety limit; the server closes at once.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
        let closed = loop {
            match tokio::time::timeout_at(deadline, ws.next()).await {
                Ok(None | Some(Err(_)) | Some(Ok(Message::Close(_)))) => break true,
                Ok(Some(Ok(_))) => continue,
                Err(_) => break false,
            }
        };
        assert!(closed, "a 64 KiB message is not taken");
        // A protocol message is still answered on a new connection.
        let mut ws = ws_open(addr, "/api/stream", &viewer_header())
            .await
            .unwrap();
        ws.send(Message::Text(r#"{"ping": 42}"#.into()))
            .await
            .unwrap();
        let mut ponged = false;
        for _ in 0..50 {
            match first_text(&mut ws, Duration::from_secs(10)).await {
                Some(t) if t.contains("\"pong\"") => {
                    ponged = true;
                    break;
                }
                Some(_) => continue,
                None => break,
            }
        }
        assert!(ponged, "a ping is answered");
    });
    for path in [
        format!("/{}", "a".repeat(256)),
        format!("/js/{}.js", "b".repeat(300)),
        format!("/{}/index.html", "c".repeat(4000)),
    ] {
        let (code, body) = request_with(addr, "GET", &path, None, &bearer(VIEWER_TOKEN));
        assert_eq!(code, 404, "{}…: {body}", &path[..20]);
    }
}

/// Item 1: a session recorded at the full rate, its `.rrd` included, does not grow the
/// server's memory (Rerun's `.rrd` footer index grew it by about 27 kB a frame before; the
/// long run and its figures are the `recording_memory` bench).
#[test]
fn the_recording_servers_memory_stays_flat_at_the_full_rate() {
    let scratch = tempfile::tempdir().unwrap();
    let frames = scratch.path().join("frames");
    render_sim(&repo("config/sim-site.toml"), 24, "12", &frames);
    let source = format!("frames:{}", frames.display());
    let server = start(&["--source", &source, "--loop", "--rate", "30"]);
    let frames_estimated = || {
        let (_, body) = get(server.addr, "/api/status");
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        v["pipeline"]["frames_estimated"].as_u64().unwrap()
    };
    // Ten samples a second apart, whose median smooths the swing of a few MB that image buffers
    // give RssAnon.
    let window = || {
        let mut rss: Vec<f64> = (0..10)
            .map(|_| {
                std::thread::sleep(Duration::from_secs(1));
                rss_anon_mb(server.child.id())
            })
            .collect();
        rss.sort_by(f64::total_cmp);
        (rss[5], frames_estimated())
    };
    // Counted in frames, not seconds, so that a busy machine (fewer frames a second) measures
    // as much recording: past the start (buffers, caches and the allocator's arenas have their
    // size after some 150 frames), then 600 frames on. 300 s: a safety limit.
    let wait_for = |frames: u64| {
        let deadline = Instant::now() + Duration::from_secs(300);
        while frames_estimated() < frames {
            assert!(Instant::now() < deadline, "the server stopped estimating");
            std::thread::sleep(Duration::from_millis(500));
        }
    };
    wait_for(150);
    let (rss_before, frames_before) = window();
    wait_for(frames_before + 600);
    let (rss_after, frames_after) = window();
    let frames = frames_after - frames_before;
    let rrd = session_dir(&server).join("recording.rrd");
    let rrd_mb = std::fs::metadata(rrd).map_or(0.0, |m| m.len() as f64 / 1e6);
    let grown = rss_after - rss_before;
    println!(
        "RssAnon (median of 10) {rss_before:.1} -> {rss_after:.1} MB over {frames} frames \
         recorded (.rrd {rrd_mb:.1} MB)"
    );
    // 2 MB of allocator noise and 5 kB a frame: the footer index alone took about 27 kB.
    let allowed = 2.0 + 0.005 * frames as f64;
    assert!(
        grown < allowed,
        "memory grew by {grown:.1} MB over {frames} frames (allowed {allowed:.1} MB)"
    );
}

/// Item 11: an operator's design switch that fails names the file and what is wrong with it,
/// never where the server keeps its files.
#[test]
fn design_switch_errors_name_no_server_path() {
    let scratch = tempfile::tempdir().unwrap();
    let designs = scratch.path().join("designs");
    copy_dir(&repo("design_profiles"), &designs);
    std::fs::write(
        designs.join("broken.xml"),
        "<LandXML><Alignments><Alignment",
    )
    .unwrap();
    let site = sim_site_copy(scratch.path(), |text| {
        text.replace(
            &repo("design_profiles").display().to_string(),
            &designs.display().to_string(),
        )
    });
    let mut args = vec![
        "--config".to_string(),
        site.display().to_string(),
        "--no-record".into(),
    ];
    args.extend(token_args(scratch.path()));
    let server = start(&strs(&args));
    let root = scratch.path().display().to_string();
    for (file, expected) in [("broken.xml", 422), ("missing.xml", 404)] {
        let json = format!(r#"{{"file": "{file}"}}"#);
        let (code, body) =
            request_as_operator(server.addr, "POST", "/api/design/active", Some(&json));
        assert_eq!(code, expected, "{file}: {body}");
        assert!(body.contains(file), "the file is named: {body}");
        assert!(!body.contains(&root), "no server path: {body}");
    }
}
