//! Load on the stream (issue 8, item 4): 50 WebSocket clients on the real server playing
//! simulated frames at 10 Hz — 10 reading everything, 15 reading one message every 400 ms (10
//! of them with flow control, `?ack=1`) and 25 never reading. The readers keep their rate, the
//! slow readers with flow control skip Fixes and read fresh ones, the estimator keeps its rate,
//! memory stays put, and every non-reader is dropped (its send waited 2 s once
//! the connection's small send buffer had filled) — it never holds Fixes that would reach it
//! late looking fresh.

mod common;

use common::server::*;

use std::io::Write;
use std::net::{SocketAddr, TcpStream};
use std::os::fd::FromRawFd;
use std::time::{Duration, Instant};

use futures_util::StreamExt;

/// A TCP connection whose receive window is tiny from the first packet, so that a client that
/// never reads stops taking data within a second rather than after megabytes.
fn tiny_window(addr: SocketAddr) -> TcpStream {
    let SocketAddr::V4(v4) = addr else {
        panic!("an IPv4 loopback address")
    };
    // SAFETY: a fresh socket this function owns; setsockopt and connect with sizes of the types
    // passed; the fd is handed to TcpStream, which closes it.
    unsafe {
        let fd = libc::socket(libc::AF_INET, libc::SOCK_STREAM, 0);
        assert!(fd >= 0);
        let size: libc::c_int = 1024;
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&size as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        );
        let sa = libc::sockaddr_in {
            sin_family: libc::AF_INET as libc::sa_family_t,
            sin_port: v4.port().to_be(),
            sin_addr: libc::in_addr {
                s_addr: u32::from(*v4.ip()).to_be(),
            },
            sin_zero: [0; 8],
        };
        let rc = libc::connect(
            fd,
            (&sa as *const libc::sockaddr_in).cast(),
            std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t,
        );
        assert_eq!(rc, 0, "connect");
        TcpStream::from_raw_fd(fd)
    }
}

/// Opens `/api/stream` and never reads a byte.
fn stalled_client(addr: SocketAddr) -> TcpStream {
    let mut s = tiny_window(addr);
    write!(
        s,
        "GET /api/stream HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    .unwrap();
    s
}

fn metric(addr: SocketAddr, name: &str) -> f64 {
    let (_, text) = get(addr, "/metrics");
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{name} ")))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("{name} in {text}"))
}

/// A slow reader takes one message this often.
const SLOW: Duration = Duration::from_millis(400);

#[derive(Debug)]
struct Read {
    /// Fixes with teeth taken.
    guided: usize,
    /// The oldest any message was (capture time to being read), s.
    oldest_s: f64,
}

/// Reads the stream for `measure`, every message or one per `pace`, acknowledging each when
/// the path asks for flow control.
async fn read(addr: SocketAddr, path: &str, measure: Duration, pace: Option<Duration>) -> Read {
    use futures_util::SinkExt;
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}{path}"))
        .await
        .unwrap();
    let acks = path.contains("ack=");
    let until = Instant::now() + measure;
    let mut read = Read {
        guided: 0,
        oldest_s: 0.0,
    };
    loop {
        if let Some(pace) = pace {
            tokio::time::sleep(pace).await;
        }
        // A backlog is always ready to read: the clock, not a timeout, ends the measurement.
        let Some(left) = until.checked_duration_since(Instant::now()) else {
            break;
        };
        let Ok(Some(Ok(m))) = tokio::time::timeout(left, ws.next()).await else {
            break;
        };
        let tokio_tungstenite::tungstenite::Message::Text(t) = m else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_str(&t).unwrap();
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_secs_f64();
        read.oldest_s = read.oldest_s.max(now - v["time"].as_f64().unwrap());
        read.guided += usize::from(!v["teeth"].is_null());
        if acks {
            let ack = serde_json::json!({ "ack": v["sequence"] }).to_string();
            ws.send(tokio_tungstenite::tungstenite::Message::Text(ack.into()))
                .await
                .unwrap();
        }
    }
    read
}

fn rss_mb(pid: u32) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .unwrap()
        / 1024.0
}

#[test]
fn fifty_clients_slow_or_never_reading_slow_neither_the_readers_nor_the_estimator() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    render_sim(&repo("config/sim-site.toml"), 12, "10", &frames);
    let source = format!("frames:{}", frames.display());
    let server = start(&["--source", &source, "--loop", "--rate", "10"]);
    let addr = server.addr;
    std::thread::sleep(Duration::from_secs(1));
    let stalled: Vec<TcpStream> = (0..25).map(|_| stalled_client(addr)).collect();
    let rss_start = rss_mb(server.child.id());

    let runtime = tokio::runtime::Runtime::new().unwrap();
    let measure = Duration::from_secs(8);
    let (counts, slow_ack, slow_plain) = runtime.block_on(async move {
        let readers: Vec<_> = (0..10)
            .map(|_| tokio::spawn(read(addr, "/api/stream", measure, None)))
            .collect();
        let slow_ack: Vec<_> = (0..10)
            .map(|_| tokio::spawn(read(addr, "/api/stream?ack=1", measure, Some(SLOW))))
            .collect();
        let slow_plain: Vec<_> = (0..5)
            .map(|_| tokio::spawn(read(addr, "/api/stream", measure, Some(SLOW))))
            .collect();
        let mut out = (Vec::new(), Vec::new(), Vec::new());
        for r in readers {
            out.0.push(r.await.unwrap().guided);
        }
        for r in slow_ack {
            out.1.push(r.await.unwrap());
        }
        for r in slow_plain {
            out.2.push(r.await.unwrap());
        }
        out
    });
    let (_, status) = get(addr, "/api/status");
    let status: serde_json::Value = serde_json::from_str(&status).unwrap();
    let estimate_hz = status["pipeline"]["estimate_rate_hz"].as_f64().unwrap();
    let dropped = metric(addr, "digsight_stream_clients_dropped_total");
    let rss_end = rss_mb(server.child.id());
    let slowest = *counts.iter().min().unwrap() as f64 / measure.as_secs_f64();
    let worst_age = |r: &[Read]| r.iter().map(|r| r.oldest_s).fold(0.0, f64::max);
    let fewest = slow_ack.iter().map(|r| r.guided).min().unwrap();
    println!(
        "10 readers: slowest {slowest:.1} Fixes/s; 10 slow readers with ?ack=1: at least \
         {fewest} Fixes each, the oldest {:.2} s old when read; 5 slow readers without: the \
         oldest {:.2} s old; estimator {estimate_hz:.1} Hz; {dropped} non-readers dropped; RSS \
         {rss_start:.0} -> {rss_end:.0} MB",
        worst_age(&slow_ack),
        worst_age(&slow_plain)
    );
    // Slow readers with flow control skip Fixes and read fresh ones; without it they fall
    // behind through buffers (the operator view's clock check is what catches that).
    assert!(fewest >= 10, "{slow_ack:?}");
    assert!(worst_age(&slow_ack) < 0.8, "{slow_ack:?}");
    assert!(worst_age(&slow_plain) > 2.0, "{slow_plain:?}");
    assert!(slowest > 8.0, "{counts:?}");
    assert!(estimate_hz > 8.5, "{estimate_hz}");
    assert_eq!(dropped, 25.0, "every non-reader is dropped within the 9 s");
    assert!(rss_end < rss_start + 50.0, "{rss_start} -> {rss_end} MB");
    drop(stalled);
}
