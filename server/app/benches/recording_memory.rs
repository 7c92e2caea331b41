//! The recording server's memory over a long run at the full rate (issue 14, item 1): the real
//! server plays rendered frames of the simulated excavator as fast as it estimates them
//! (`--source frames:DIR --loop --rate 30`), recording its session and the session's `.rrd`
//! as in the field; its anonymous resident memory (RssAnon) is sampled every few seconds.
//! Before the fix Rerun's `.rrd` footer index grew by about 7.5 MB a minute at 2 Hz.
//!
//! `DIGSIGHT_MEMORY_CLIENTS` WebSocket clients (default 20: issue 16's soak) read the stream of
//! Fixes throughout, as the cab's tablet and the office's browsers would.
//!
//! `cargo bench -p digsight --bench recording_memory` runs 10 minutes (`DIGSIGHT_MEMORY_MINUTES`
//! sets it: 60 for issue 16's hour) and prints the samples, the growth after the first minute
//! and the steady samples' spread about their mean (issue 16: within ±5 %), and exits non-zero
//! if the growth exceeds the target; under `cargo test` a 10-second run checks the bench works.

#[path = "../../../tests/common/server.rs"]
#[allow(dead_code)]
mod server;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use futures_util::StreamExt;

/// Growth allowed after the warm-up: 1 MB an hour would be 8 MB a shift.
const TARGET_MB_PER_HOUR: f64 = 10.0;

struct Sample {
    seconds: f64,
    rss_mb: f64,
    frames: u64,
    rrd_mb: f64,
}

fn status_frames(addr: std::net::SocketAddr) -> u64 {
    let (_, body) = server::get(addr, "/api/status");
    serde_json::from_str::<serde_json::Value>(&body)
        .ok()
        .and_then(|v| v["pipeline"]["frames_estimated"].as_u64())
        .unwrap_or(0)
}

/// Least-squares slope of RSS over time, MB per hour.
fn slope_mb_per_hour(samples: &[&Sample]) -> f64 {
    let n = samples.len() as f64;
    let mt = samples.iter().map(|s| s.seconds).sum::<f64>() / n;
    let mr = samples.iter().map(|s| s.rss_mb).sum::<f64>() / n;
    let num: f64 = samples
        .iter()
        .map(|s| (s.seconds - mt) * (s.rss_mb - mr))
        .sum();
    let den: f64 = samples.iter().map(|s| (s.seconds - mt).powi(2)).sum();
    num / den * 3600.0
}

/// `clients` WebSocket clients reading `/api/stream` until `stop`; each one's count of messages.
fn stream_clients(
    addr: std::net::SocketAddr,
    clients: usize,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<Vec<u64>> {
    std::thread::spawn(move || {
        let runtime = server::client_runtime();
        runtime.block_on(async move {
            let tasks: Vec<_> = (0..clients)
                .map(|_| {
                    let stop = Arc::clone(&stop);
                    tokio::spawn(async move {
                        let mut received = 0u64;
                        let (mut ws, _) =
                            tokio_tungstenite::connect_async(format!("ws://{addr}/api/stream"))
                                .await
                                .expect("the WebSocket opens");
                        while !stop.load(Ordering::Relaxed) {
                            match tokio::time::timeout(Duration::from_millis(500), ws.next()).await
                            {
                                Ok(Some(Ok(_))) => received += 1,
                                Ok(_) => break,
                                Err(_) => {}
                            }
                        }
                        received
                    })
                })
                .collect();
            let mut counts = Vec::new();
            for t in tasks {
                counts.push(t.await.unwrap());
            }
            counts
        })
    })
}

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    let minutes: f64 = std::env::var("DIGSIGHT_MEMORY_MINUTES")
        .ok()
        .and_then(|m| m.parse().ok())
        .unwrap_or(10.0);
    let clients: usize = std::env::var("DIGSIGHT_MEMORY_CLIENTS")
        .ok()
        .and_then(|m| m.parse().ok())
        .unwrap_or(20);
    let (seconds, every, warm_up) = if full {
        (minutes * 60.0, 10.0, 60.0)
    } else {
        (10.0, 2.0, 4.0)
    };
    let frames = tempfile::tempdir().unwrap();
    let dir = frames.path().join("frames");
    server::render_sim(&server::repo("config/sim-site.toml"), 24, "12", &dir);
    let source = format!("frames:{}", dir.display());
    let server = server::start(&["--source", &source, "--loop", "--rate", "30"]);
    let rrd = server::session_dir(&server).join("recording.rrd");
    let stop = Arc::new(AtomicBool::new(false));
    let readers = stream_clients(server.addr, clients, Arc::clone(&stop));
    let started = Instant::now();
    let mut samples = Vec::new();
    while started.elapsed().as_secs_f64() < seconds {
        std::thread::sleep(Duration::from_secs_f64(every));
        samples.push(Sample {
            seconds: started.elapsed().as_secs_f64(),
            rss_mb: server::rss_anon_mb(server.child.id()),
            frames: status_frames(server.addr),
            rrd_mb: std::fs::metadata(&rrd).map_or(0.0, |m| m.len() as f64 / 1e6),
        });
    }
    stop.store(true, Ordering::Relaxed);
    let received = readers.join().unwrap();
    println!(
        "recording server, 2 cameras 1280x960 at up to 30 Hz, session and .rrd recorded, \
         {clients} stream clients, {seconds:.0} s"
    );
    println!("| t s | RssAnon MB | frames estimated | Fixes/s | .rrd MB |");
    println!("| --- | --- | --- | --- | --- |");
    let mut previous: Option<&Sample> = None;
    for s in &samples {
        let rate = previous.map_or(f64::NAN, |p| {
            (s.frames - p.frames) as f64 / (s.seconds - p.seconds)
        });
        println!(
            "| {:.0} | {:.1} | {} | {:.1} | {:.1} |",
            s.seconds, s.rss_mb, s.frames, rate, s.rrd_mb
        );
        previous = Some(s);
    }
    let steady: Vec<&Sample> = samples.iter().filter(|s| s.seconds >= warm_up).collect();
    let slope = slope_mb_per_hour(&steady);
    println!("growth after {warm_up:.0} s: {slope:.1} MB/h (target < {TARGET_MB_PER_HOUR} MB/h)");
    let mean = steady.iter().map(|s| s.rss_mb).sum::<f64>() / steady.len().max(1) as f64;
    let spread = steady
        .iter()
        .map(|s| (s.rss_mb / mean - 1.0).abs())
        .fold(0.0, f64::max);
    println!(
        "steady RssAnon {mean:.1} MB, every sample within {:.1} % of it (issue 16: ±5 %)",
        100.0 * spread
    );
    let least = received.iter().min().copied().unwrap_or(0);
    println!(
        "stream clients: {clients}, the least served received {least} messages ({:.1}/s)",
        least as f64 / seconds
    );
    assert!(
        samples.last().is_some_and(|s| s.frames > 0),
        "the server estimated frames"
    );
    assert!(
        clients == 0 || least > 0,
        "every stream client received Fixes"
    );
    if full && slope > TARGET_MB_PER_HOUR {
        eprintln!("recording_memory: growth {slope:.1} MB/h misses the target");
        std::process::exit(1);
    }
}
