//! Load on the stream (issue 8, item 4): 50 WebSocket clients, half of them never reading, on the
//! real server playing simulated frames at 10 Hz. The readers keep their rate, the estimator
//! keeps its own, memory stays put, and every non-reader is dropped (its send waited 2 s once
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
fn fifty_clients_half_never_reading_slow_neither_the_readers_nor_the_estimator() {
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
    let counts: Vec<usize> = runtime.block_on(async move {
        let readers: Vec<_> = (0..25)
            .map(|_| {
                tokio::spawn(async move {
                    let (mut ws, _) =
                        tokio_tungstenite::connect_async(format!("ws://{addr}/api/stream"))
                            .await
                            .unwrap();
                    let until = Instant::now() + measure;
                    let mut guided = 0;
                    while let Ok(Some(Ok(m))) = tokio::time::timeout(
                        until.saturating_duration_since(Instant::now()),
                        ws.next(),
                    )
                    .await
                    {
                        if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
                            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
                            guided += usize::from(!v["teeth"].is_null());
                        }
                    }
                    guided
                })
            })
            .collect();
        let mut counts = Vec::new();
        for r in readers {
            counts.push(r.await.unwrap());
        }
        counts
    });
    let (_, status) = get(addr, "/api/status");
    let status: serde_json::Value = serde_json::from_str(&status).unwrap();
    let estimate_hz = status["pipeline"]["estimate_rate_hz"].as_f64().unwrap();
    let dropped = metric(addr, "digsight_stream_clients_dropped_total");
    let rss_end = rss_mb(server.child.id());
    let slowest = *counts.iter().min().unwrap() as f64 / measure.as_secs_f64();
    println!(
        "25 readers: slowest {slowest:.1} Fixes/s; estimator {estimate_hz:.1} Hz; {dropped} \
         non-readers dropped; RSS {rss_start:.0} -> {rss_end:.0} MB"
    );
    assert!(slowest > 8.0, "{counts:?}");
    assert!(estimate_hz > 8.5, "{estimate_hz}");
    assert_eq!(dropped, 25.0, "every non-reader is dropped within the 9 s");
    assert!(rss_end < rss_start + 50.0, "{rss_start} -> {rss_end} MB");
    drop(stalled);
}
