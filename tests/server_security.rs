//! Who may do what on the real server (README, "Access"), and what no request can do:
//! tokens for reads and for operator actions, tokens kept out of every log and record, request
//! size and time limits, the WebSocket cap, path traversal on session ids and static files, and
//! HTTPS through rustls.

mod common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::server::*;

fn sim_args(tokens: &Path) -> Vec<String> {
    let mut args = vec![
        "--config".to_string(),
        repo("config/sim-site.toml").display().to_string(),
    ];
    args.extend(token_args(tokens));
    args
}

fn strs(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

fn bearer(token: &str) -> String {
    format!("Authorization: Bearer {token}\r\n")
}

/// A cookie header line holding `token` itself (what no login sets: it must open nothing).
fn raw_cookie(token: &str) -> String {
    format!("Cookie: other=1; digsight_login={token}\r\n")
}

/// Logs in with `token`: the `digsight_login=ID` pair the browser then sends.
fn login_pair(addr: SocketAddr, token: &str) -> String {
    let json = format!(r#"{{"token": "{token}"}}"#);
    let (code, head, body) = exchange(addr, "POST", "/api/login", Some(&json), "");
    assert_eq!(code, 200, "{body}");
    let id = head
        .lines()
        .find_map(|l| l.strip_prefix("set-cookie: digsight_login="))
        .and_then(|v| v.split(';').next())
        .expect("a login cookie");
    assert!(!id.contains(token), "the cookie never holds the token");
    format!("digsight_login={id}")
}

fn cookie_line(pair: &str) -> String {
    format!("Cookie: other=1; {pair}\r\n")
}

/// Opens a WebSocket with extra headers: Ok(first text message) or Err(HTTP status).
fn ws_first_message(
    addr: SocketAddr,
    path: &str,
    header: Option<(&'static str, String)>,
) -> Result<String, u16> {
    use futures_util::StreamExt;
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let mut request = format!("ws://{addr}{path}").into_client_request().unwrap();
        if let Some((name, value)) = header {
            request.headers_mut().insert(name, value.parse().unwrap());
        }
        match tokio_tungstenite::connect_async(request).await {
            Ok((mut ws, _)) => loop {
                let message = tokio::time::timeout(Duration::from_secs(20), ws.next())
                    .await
                    .expect("a message within 20 s")
                    .expect("the stream stays open")
                    .unwrap();
                if let tokio_tungstenite::tungstenite::Message::Text(t) = message {
                    return Ok(t.to_string());
                }
            },
            Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
                Err(response.status().as_u16())
            }
            Err(e) => panic!("{e}"),
        }
    })
}

#[test]
fn reads_need_a_viewer_token_and_operator_actions_the_operator_token_in_a_header() {
    let tokens = tempfile::tempdir().unwrap();
    let server = start(&strs(&sim_args(tokens.path())));
    let addr = server.addr;
    let viewer = bearer(VIEWER_TOKEN);
    let operator = bearer(OPERATOR_TOKEN);

    // Reads: refused without a token, open with either token, by header or by cookie.
    let (code, head, _) = exchange(addr, "GET", "/api/status", None, "");
    assert_eq!(code, 401);
    assert!(
        head.to_lowercase().contains("www-authenticate: bearer"),
        "{head}"
    );
    let viewer_login = login_pair(addr, VIEWER_TOKEN);
    let operator_login = login_pair(addr, OPERATOR_TOKEN);
    for headers in [
        &viewer,
        &operator,
        &cookie_line(&viewer_login),
        &cookie_line(&operator_login),
    ] {
        let (code, body) = request_with(addr, "GET", "/api/status", None, headers);
        assert_eq!(code, 200, "{body}");
    }
    let (code, _) = request_with(
        addr,
        "GET",
        "/api/status",
        None,
        &bearer("test-viewer-3e9a6b1c0d2f7a4"),
    );
    assert_eq!(code, 401, "a token one character short is no token");
    for path in ["/api/sessions", "/metrics", "/api/design"] {
        assert_eq!(request(addr, "GET", path, None).0, 401, "{path}");
    }
    // Only the liveness probe and the login page are open.
    assert_eq!(request(addr, "GET", "/api/health", None).0, 200);
    let (code, page) = request(addr, "GET", "/login/", None);
    assert_eq!(code, 200);
    assert!(page.contains("id=\"login\""), "{page}");
    // A browser opening a view is sent to the login page and back.
    let (code, head, _) = exchange(addr, "GET", "/supervisor/", None, "");
    assert_eq!(code, 303);
    assert!(
        head.contains("location: /login/?next=/supervisor/"),
        "{head}"
    );

    // The stream: refused without a token, open with the viewer's header or cookie.
    assert_eq!(ws_first_message(addr, "/api/stream", None), Err(401));
    for header in [
        ("Authorization", format!("Bearer {VIEWER_TOKEN}")),
        ("Cookie", viewer_login.clone()),
    ] {
        let first = ws_first_message(addr, "/api/stream", Some(header)).unwrap();
        assert!(first.contains("\"status\""), "{first}");
    }

    // Operator actions: only the operator token, and only in the header (a cookie is sent by
    // the browser on its own, so it must not be able to act).
    let switch = Some(r#"{"file": "curved-trench.xml"}"#);
    for (headers, why) in [
        ("", "no token"),
        (viewer.as_str(), "the viewer token"),
        (&cookie_line(&operator_login), "the operator's login cookie"),
        (
            &raw_cookie(OPERATOR_TOKEN),
            "the operator token itself as a cookie",
        ),
    ] {
        let (code, body) = request_with(addr, "POST", "/api/design/active", switch, headers);
        assert!(code == 401 || code == 403, "{why}: {code} {body}");
    }
    let (_, active) = request_with(addr, "GET", "/api/design", None, &viewer);
    assert!(
        !active.contains("Curved trench"),
        "a refused switch changes nothing"
    );
    let (code, body) = request_with(addr, "POST", "/api/design/active", switch, &operator);
    assert_eq!(code, 200, "{body}");
    let (_, sessions) = request_with(addr, "GET", "/api/sessions", None, &viewer);
    let sessions: serde_json::Value = serde_json::from_str(&sessions).unwrap();
    let id = sessions[0]["id"].as_str().unwrap();
    let session = format!("/api/sessions/{id}");
    assert_eq!(request_with(addr, "DELETE", &session, None, &viewer).0, 403);
    assert_eq!(
        request_with(addr, "DELETE", &session, None, &operator).0,
        409,
        "running: kept"
    );

    // Logging in: a cookie that scripts cannot read and other sites cannot send.
    let login = |token: &str| {
        exchange(
            addr,
            "POST",
            "/api/login",
            Some(&format!(r#"{{"token": "{token}"}}"#)),
            "",
        )
    };
    let (code, head, body) = login(VIEWER_TOKEN);
    assert_eq!(code, 200, "{body}");
    let set_cookie = head
        .lines()
        .find(|l| l.to_lowercase().starts_with("set-cookie:"))
        .expect("a cookie");
    for part in ["HttpOnly", "SameSite=Strict", "Path=/"] {
        assert!(set_cookie.contains(part), "{set_cookie}");
    }
    assert!(
        !set_cookie.contains("Secure"),
        "no Secure flag over plain HTTP: {set_cookie}"
    );
    assert!(body.contains("viewer"), "{body}");
    let started = Instant::now();
    let (code, head, body) = login("not-the-token-but-long-enough");
    assert_eq!(code, 401, "{body}");
    assert!(
        started.elapsed() >= Duration::from_millis(250),
        "a wrong token costs time"
    );
    assert!(!head.to_lowercase().contains("set-cookie"), "{head}");
    // The QR-code link sets the cookie and leaves the token out of the address bar.
    let link = format!("/api/login?token={VIEWER_TOKEN}&next=/review/");
    let (code, head, _) = exchange(addr, "GET", &link, None, "");
    assert_eq!(code, 303);
    assert!(head.contains("location: /review/"), "{head}");
    let evil = format!("/api/login?token={VIEWER_TOKEN}&next=//evil.example/");
    let (_, head, _) = exchange(addr, "GET", &evil, None, "");
    assert!(
        head.contains("location: /\r\n"),
        "never an open redirect: {head}"
    );
}

/// A server with both tokens, its output captured in files, exercised with every way of
/// offering a token (right and wrong), then killed: no token appears in its output or in
/// anything it recorded.
#[test]
fn tokens_are_never_logged_or_recorded() {
    let scratch = tempfile::tempdir().unwrap();
    let sessions = scratch.path().join("sessions");
    let out = scratch.path().join("stdout.txt");
    let err = scratch.path().join("stderr.txt");
    let mut args = sim_args(scratch.path());
    args.extend(["--bind".into(), "127.0.0.1:0".into(), "--sessions".into()]);
    args.push(sessions.display().to_string());
    let mut child = Command::new(env!("CARGO_BIN_EXE_digsight"))
        .arg("serve")
        .args(&args)
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .unwrap();
    let addr = wait_for_address(&out, "http://");
    let wrong = "wrong-token-5f0e1d2c3b4a5968";
    for token in [VIEWER_TOKEN, OPERATOR_TOKEN, wrong] {
        request_with(addr, "GET", "/api/status", None, &bearer(token));
        request_with(addr, "GET", "/", None, &raw_cookie(token));
        request(addr, "GET", &format!("/api/login?token={token}"), None);
        request(
            addr,
            "POST",
            "/api/login",
            Some(&format!(r#"{{"token": "{token}"}}"#)),
        );
        request_with(
            addr,
            "POST",
            "/api/design/active",
            Some(r#"{"file": "x.xml"}"#),
            &bearer(token),
        );
        let _ = ws_first_message(
            addr,
            "/api/stream",
            Some(("Authorization", format!("Bearer {token}"))),
        );
    }
    std::thread::sleep(Duration::from_millis(1500));
    child.kill().unwrap();
    child.wait().unwrap();
    let mut files = vec![out, err];
    collect_files(&sessions, &mut files);
    assert!(files.len() > 5, "the session was recorded: {files:?}");
    for file in &files {
        let bytes = std::fs::read(file).unwrap();
        for token in [VIEWER_TOKEN, OPERATOR_TOKEN, wrong] {
            let found = bytes.windows(token.len()).any(|w| w == token.as_bytes());
            assert!(!found, "{} holds a token", file.display());
        }
    }
}

fn collect_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let path = entry.path();
        if path.is_dir() {
            collect_files(&path, out);
        } else {
            out.push(path);
        }
    }
}

/// The address the server prints, read from its captured stdout.
fn wait_for_address(stdout: &Path, scheme: &str) -> SocketAddr {
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline {
        let text = std::fs::read_to_string(stdout).unwrap_or_default();
        if let Some(addr) = text
            .lines()
            .find_map(|l| l.split(scheme).nth(1))
            .and_then(|a| a.trim().parse().ok())
        {
            return addr;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("the server printed no {scheme} address");
}

fn serve_fails(args: &[&str]) -> String {
    let output = Command::new(env!("CARGO_BIN_EXE_digsight"))
        .arg("serve")
        .args(["--no-record"])
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!output.status.success(), "{args:?} should not serve");
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[test]
fn a_server_reachable_from_other_machines_needs_a_viewer_token_and_good_tokens() {
    let err = serve_fails(&["--bind", "0.0.0.0:0"]);
    assert!(
        err.contains("viewer token") && err.contains("0.0.0.0"),
        "{err}"
    );
    let dir = tempfile::tempdir().unwrap();
    let short = dir.path().join("short.token");
    std::fs::write(&short, "hunter2\n").unwrap();
    let err = serve_fails(&["--viewer-token-file", short.to_str().unwrap()]);
    assert!(
        err.contains("short.token") && err.contains("16 characters"),
        "{err}"
    );
    assert!(!err.contains("hunter2"), "the token is not echoed: {err}");
    let missing = dir.path().join("missing.token");
    let err = serve_fails(&["--operator-token-file", missing.to_str().unwrap()]);
    assert!(err.contains("missing.token"), "{err}");
    let same = dir.path().join("same.token");
    std::fs::write(&same, "the-same-token-for-both-0123\n").unwrap();
    let same = same.to_str().unwrap();
    let err = serve_fails(&["--operator-token-file", same, "--viewer-token-file", same]);
    assert!(err.contains("the same"), "{err}");
    assert!(!err.contains("the-same-token"), "{err}");
    let err = serve_fails(&["--max-stream-clients", "0"]);
    assert!(err.contains("--max-stream-clients"), "{err}");
}

#[test]
fn oversized_requests_slow_headers_and_too_many_websockets_are_refused() {
    let tokens = tempfile::tempdir().unwrap();
    let mut args = sim_args(tokens.path());
    args.extend(["--max-stream-clients".into(), "2".into()]);
    let server = start(&strs(&args));
    let addr = server.addr;
    let operator = bearer(OPERATOR_TOKEN);

    // A body far beyond any real request.
    let big = format!(r#"{{"file": "{}"}}"#, "x".repeat(1 << 20));
    let (code, _) = request_with(addr, "POST", "/api/design/active", Some(&big), &operator);
    assert_eq!(code, 413);

    // Headers trickled in and never finished: the server hangs up after its deadline (10 s).
    let started = Instant::now();
    let mut slow = TcpStream::connect(addr).unwrap();
    slow.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    slow.write_all(b"GET /api/health HTTP/1.1\r\nHost: x\r\n")
        .unwrap();
    let mut buf = Vec::new();
    let _ = slow.read_to_end(&mut buf);
    let waited = started.elapsed();
    assert!(
        waited >= Duration::from_secs(9) && waited < Duration::from_secs(20),
        "closed after {waited:?}"
    );
    assert!(
        request(addr, "GET", "/api/health", None).0 == 200,
        "others are served meanwhile"
    );

    // The WebSocket cap: two open, the third refused with 503, a slot freed is taken again.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        use tokio_tungstenite::tungstenite::client::IntoClientRequest;
        let open = || async {
            let mut request = format!("ws://{addr}/api/stream")
                .into_client_request()
                .unwrap();
            request.headers_mut().insert(
                "Authorization",
                format!("Bearer {VIEWER_TOKEN}").parse().unwrap(),
            );
            tokio_tungstenite::connect_async(request).await
        };
        let first = open().await.expect("first");
        let _second = open().await.expect("second");
        match open().await {
            Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
                assert_eq!(r.status().as_u16(), 503)
            }
            other => panic!("a third WebSocket: {:?}", other.map(|_| ())),
        }
        drop(first);
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            match open().await {
                Ok(_) => break,
                Err(_) if Instant::now() < deadline => {
                    tokio::time::sleep(Duration::from_millis(100)).await
                }
                Err(e) => panic!("the freed slot was not given back: {e}"),
            }
        }
    });
}

/// The request target goes out byte for byte (no client normalises `..` away): the status and
/// the whole response.
fn raw(addr: SocketAddr, target: &str, method: &str) -> (u16, String) {
    let (code, head, body) = exchange(addr, method, target, None, &bearer(OPERATOR_TOKEN));
    (code, head + &body)
}

#[test]
fn no_path_reaches_outside_the_web_folder_or_the_sessions() {
    let scratch = tempfile::tempdir().unwrap();
    // A canary beside the sessions folder and one beside the web folder.
    let sessions = scratch.path().join("sessions");
    std::fs::create_dir(&sessions).unwrap();
    std::fs::write(scratch.path().join("secret.txt"), "CANARY-SESSIONS").unwrap();
    let web = scratch.path().join("web");
    copy_dir(&repo("web"), &web);
    std::fs::write(scratch.path().join("outside.txt"), "CANARY-WEB").unwrap();
    let mut args = sim_args(scratch.path());
    args.extend(["--web".into(), web.display().to_string()]);
    let server = start_in(&sessions, &strs(&args));
    let addr = server.addr;
    wait_for_guided_fixes_as_viewer(addr);

    let static_targets = [
        "/../outside.txt",
        "/%2e%2e/outside.txt",
        "/%2E%2E/outside.txt",
        "/js/../../outside.txt",
        "/js/%2e%2e/%2e%2e/outside.txt",
        "/js/..%2f..%2foutside.txt",
        "/..%5coutside.txt",
        "/js/..%5c..%5coutside.txt",
        "/%2fetc%2fpasswd",
        "//etc/passwd",
        "/.%2e/outside.txt",
        "/js/%252e%252e/%252e%252e/outside.txt",
        "/index.html%00.js",
    ];
    for target in static_targets {
        let (code, text) = raw(addr, target, "GET");
        assert!(
            !text.contains("CANARY") && !text.contains("root:"),
            "{target}: {text}"
        );
        assert_ne!(code, 200, "{target}");
    }
    let ids = [
        "..",
        "%2e%2e",
        ".%2e",
        "..%2f",
        "..%2fsecret.txt",
        "..%2F..%2Fetc",
        "..%5c..%5csecret.txt",
        "%2fetc",
        "a%00b",
        "20260101T000000Z%2f..%2f..",
    ];
    for id in ids {
        for suffix in [
            "",
            "/as-built.csv",
            "/recording.rrd",
            "/export.tar.gz",
            "/fixes",
            "/events",
        ] {
            let target = format!("/api/sessions/{id}{suffix}");
            let (code, text) = raw(addr, &target, "GET");
            assert!(!text.contains("CANARY"), "{target}: {text}");
            assert!(code == 400 || code == 404, "{target}: {code}");
        }
        let (code, _) = raw(addr, &format!("/api/sessions/{id}"), "DELETE");
        assert!(code == 400 || code == 404, "DELETE {id}: {code}");
    }
    assert!(
        scratch.path().join("secret.txt").exists(),
        "nothing outside was deleted"
    );
    assert!(
        sessions.read_dir().unwrap().count() >= 1,
        "the session is still there"
    );
}

fn wait_for_guided_fixes_as_viewer(addr: SocketAddr) {
    let first = ws_first_message(
        addr,
        "/api/stream",
        Some(("Authorization", format!("Bearer {VIEWER_TOKEN}"))),
    );
    assert!(first.is_ok(), "{first:?}");
}

#[test]
fn https_through_rustls_with_secure_cookies() {
    let scratch = tempfile::tempdir().unwrap();
    let certified = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let cert = scratch.path().join("cert.pem");
    let key = scratch.path().join("key.pem");
    std::fs::write(&cert, certified.cert.pem()).unwrap();
    std::fs::write(&key, certified.signing_key.serialize_pem()).unwrap();
    let out = scratch.path().join("stdout.txt");
    let mut args = sim_args(scratch.path());
    args.extend([
        "--no-record".into(),
        "--bind".into(),
        "127.0.0.1:0".into(),
        "--tls-cert".into(),
        cert.display().to_string(),
        "--tls-key".into(),
        key.display().to_string(),
    ]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_digsight"))
        .arg("serve")
        .args(&args)
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let addr = wait_for_address(&out, "https://");

    let runtime = tokio::runtime::Runtime::new().unwrap();
    let (health, login) = runtime.block_on(async {
        let mut roots = rustls::RootCertStore::empty();
        roots.add(certified.cert.der().clone()).unwrap();
        let provider = std::sync::Arc::new(rustls::crypto::aws_lc_rs::default_provider());
        let config = rustls::ClientConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .unwrap()
            .with_root_certificates(roots)
            .with_no_client_auth();
        let connector = tokio_rustls::TlsConnector::from(std::sync::Arc::new(config));
        let https = |request: String| {
            let connector = connector.clone();
            async move {
                use tokio::io::{AsyncReadExt, AsyncWriteExt};
                let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
                let name = rustls::pki_types::ServerName::try_from("localhost").unwrap();
                let mut tls = connector.connect(name, tcp).await.expect("the TLS handshake");
                tls.write_all(request.as_bytes()).await.unwrap();
                let mut response = Vec::new();
                let _ = tls.read_to_end(&mut response).await;
                String::from_utf8_lossy(&response).into_owned()
            }
        };
        let health = https("GET /api/health HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n".into()).await;
        let body = format!(r#"{{"token": "{VIEWER_TOKEN}"}}"#);
        let login = https(format!(
            "POST /api/login HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        ))
        .await;
        (health, login)
    });
    assert!(health.starts_with("HTTP/1.1 200"), "{health}");
    assert!(health.contains("\"status\":\"ok\""), "{health}");
    let set_cookie = login
        .lines()
        .find(|l| l.to_lowercase().starts_with("set-cookie:"))
        .unwrap_or_else(|| panic!("{login}"));
    assert!(set_cookie.contains("; Secure"), "{set_cookie}");

    // Plain HTTP to the TLS port gets no page.
    let mut plain = TcpStream::connect(addr).unwrap();
    plain
        .set_read_timeout(Some(Duration::from_secs(15)))
        .unwrap();
    plain
        .write_all(b"GET /api/health HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .unwrap();
    let mut response = Vec::new();
    let _ = plain.read_to_end(&mut response);
    assert!(!String::from_utf8_lossy(&response).contains("\"status\""));
    child.kill().unwrap();
    child.wait().unwrap();
}
