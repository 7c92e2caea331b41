//! The live server on the simulator, end to end (issue 6): frames of the simulated excavator
//! (two 1280×960 cameras, rendered once by `digsight sim render`) played by the real server as
//! a camera would deliver them (`--source frames:DIR --loop --rate HZ`), recording its session
//! and `.rrd` as in the field, and N WebSocket clients on loopback. Latency is each Fix's
//! arrival at a client minus its capture time (one clock: the same machine).
//!
//! `cargo bench -p digsight --bench live_server` prints the table; under `cargo test` (CI) a
//! short run checks that the bench works, without its figures meaning anything.

#[path = "../../../tests/common/server.rs"]
#[allow(dead_code)]
mod server;

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::StreamExt;

struct Run {
    rate_hz: f64,
    clients: usize,
    seconds: f64,
}

#[derive(Default)]
struct Observed {
    latencies_ms: Vec<f64>,
    per_client_fixes: Vec<usize>,
    detect_ms: Vec<f64>,
    solve_ms: Vec<f64>,
    captured: u64,
    dropped: u64,
    peak_rss_mb: f64,
}

fn now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// Fixes with teeth arriving at `clients` WebSocket clients for `seconds` after a warm-up.
fn listen(addr: SocketAddr, clients: usize, seconds: f64) -> (Vec<f64>, Vec<usize>) {
    let runtime = server::client_runtime();
    runtime.block_on(async move {
        let warm_up = Duration::from_secs(2);
        let measure_from = Instant::now() + warm_up;
        let until = measure_from + Duration::from_secs_f64(seconds);
        let tasks: Vec<_> = (0..clients)
            .map(|_| {
                tokio::spawn(async move {
                    let (mut ws, _) =
                        tokio_tungstenite::connect_async(format!("ws://{addr}/api/stream"))
                            .await
                            .expect("the WebSocket opens");
                    let mut latencies = Vec::new();
                    while Instant::now() < until {
                        let left = until.saturating_duration_since(Instant::now());
                        let Ok(Some(Ok(message))) = tokio::time::timeout(left, ws.next()).await
                        else {
                            break;
                        };
                        let arrived = now_s();
                        let tokio_tungstenite::tungstenite::Message::Text(text) = message else {
                            continue;
                        };
                        let fix: serde_json::Value = serde_json::from_str(&text).unwrap();
                        if Instant::now() < measure_from || fix["teeth"].is_null() {
                            continue;
                        }
                        latencies.push((arrived - fix["time"].as_f64().unwrap()) * 1e3);
                    }
                    latencies
                })
            })
            .collect();
        let mut all = Vec::new();
        let mut counts = Vec::new();
        for t in tasks {
            let l = t.await.unwrap();
            counts.push(l.len());
            all.extend(l);
        }
        (all, counts)
    })
}

fn measure(frames: &std::path::Path, run: &Run) -> Observed {
    let source = format!("frames:{}", frames.display());
    let rate = run.rate_hz.to_string();
    let server = server::start(&["--source", &source, "--loop", "--rate", &rate]);
    let addr = server.addr;
    let samples = Arc::new(Mutex::new((Vec::new(), Vec::new())));
    let sampling = Arc::clone(&samples);
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stopping = Arc::clone(&stop);
    let sampler = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(2));
        while !stopping.load(std::sync::atomic::Ordering::Relaxed) {
            let (_, body) = server::get(addr, "/api/status");
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&body) {
                let mut s = sampling.lock().unwrap();
                s.0.push(v["pipeline"]["detect_ms"].as_f64().unwrap_or(f64::NAN));
                s.1.push(v["pipeline"]["solve_ms"].as_f64().unwrap_or(f64::NAN));
            }
            std::thread::sleep(Duration::from_millis(250));
        }
    });
    let (latencies_ms, per_client_fixes) = listen(addr, run.clients, run.seconds);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    sampler.join().unwrap();
    let (_, status) = server::get(addr, "/api/status");
    let status: serde_json::Value = serde_json::from_str(&status).unwrap();
    let (detect_ms, solve_ms) = std::mem::take(&mut *samples.lock().unwrap());
    Observed {
        latencies_ms,
        per_client_fixes,
        detect_ms,
        solve_ms,
        captured: status["pipeline"]["frames_captured"].as_u64().unwrap_or(0),
        dropped: status["pipeline"]["frames_dropped"].as_u64().unwrap_or(0),
        peak_rss_mb: server::proc_status_mb(server.child.id(), "VmHWM"),
    }
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    let (frame_count, runs) = if full {
        let runs = [(15.0, 1), (15.0, 20), (30.0, 1), (30.0, 20)]
            .map(|(rate_hz, clients)| Run {
                rate_hz,
                clients,
                seconds: 20.0,
            })
            .into_iter()
            .collect::<Vec<_>>();
        (36, runs)
    } else {
        let smoke = Run {
            rate_hz: 10.0,
            clients: 2,
            seconds: 1.0,
        };
        (3, vec![smoke])
    };
    let frames = tempfile::tempdir().unwrap();
    let dir = frames.path().join("frames");
    let site = server::repo("config/sim-site.toml");
    server::render_sim(&site, frame_count, "12", &dir);

    println!(
        "live server on the simulator: 2 cameras 1280x960, {frame_count} rendered frames looped; \
         recording the session and its .rrd; latency = capture to WebSocket client (loopback)"
    );
    println!(
        "| capture Hz | clients | Fixes/s per client (min) | latency p50 ms | p99 ms | max ms | \
         detect ms | solve ms | frames dropped | peak RSS MB |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for run in &runs {
        let o = measure(&dir, run);
        let mut l = o.latencies_ms.clone();
        l.sort_by(f64::total_cmp);
        let min_rate = o.per_client_fixes.iter().min().copied().unwrap_or(0) as f64 / run.seconds;
        println!(
            "| {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.0} % | {:.0} |",
            run.rate_hz,
            run.clients,
            min_rate,
            quantile(&l, 0.5),
            quantile(&l, 0.99),
            l.last().copied().unwrap_or(f64::NAN),
            mean(&o.detect_ms),
            mean(&o.solve_ms),
            100.0 * o.dropped as f64 / o.captured.max(1) as f64,
            o.peak_rss_mb,
        );
        if !full {
            assert!(!l.is_empty(), "the smoke run received Fixes");
        }
    }
    println!("targets: p50 < 40 ms, p99 < 80 ms, >= 15 Fixes/s with 20 clients, RSS < 300 MB");
}
