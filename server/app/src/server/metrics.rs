//! `/metrics` in Prometheus' text format: the pipeline's counters, rates, stage times and the
//! age of the newest Fix.

use std::fmt::Write;

use axum::http::header;
use axum::response::IntoResponse;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;

use super::{Access, AppState};

pub async fn metrics(state: AppState, access: Arc<Access>) -> impl IntoResponse {
    let s = state.published.status.lock().expect("status lock").clone();
    let age = s
        .last_fix_time
        .map_or(f64::NAN, |t| crate::pipeline::now_s() - t);
    let mut out = String::new();
    let mut metric = |name: &str, kind: &str, help: &str, value: f64| {
        let _ = writeln!(
            out,
            "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {value}"
        );
    };
    metric(
        "digsight_frames_captured_total",
        "counter",
        "Frames the source delivered.",
        s.frames_captured as f64,
    );
    metric(
        "digsight_frames_estimated_total",
        "counter",
        "Frames through the estimator.",
        s.frames_estimated as f64,
    );
    metric(
        "digsight_frames_dropped_total",
        "counter",
        "Frames replaced by a newer one before the estimator took them.",
        s.frames_dropped as f64,
    );
    metric(
        "digsight_capture_rate_hz",
        "gauge",
        "Frames per second from the source.",
        s.capture_rate_hz,
    );
    metric(
        "digsight_estimate_rate_hz",
        "gauge",
        "Frames per second through the estimator.",
        s.estimate_rate_hz,
    );
    metric(
        "digsight_capture_seconds",
        "gauge",
        "Time to get the last frame.",
        s.capture_ms / 1e3,
    );
    metric(
        "digsight_detect_seconds",
        "gauge",
        "Time to detect and refine the last frame's tags (cameras in parallel).",
        s.detect_ms / 1e3,
    );
    metric(
        "digsight_solve_seconds",
        "gauge",
        "Time to solve the network and the guidance for the last frame.",
        s.solve_ms / 1e3,
    );
    metric(
        "digsight_estimate_seconds",
        "gauge",
        "Time to estimate the last frame.",
        s.estimate_ms / 1e3,
    );
    metric(
        "digsight_latency_seconds",
        "gauge",
        "Capture to Fix, last frame.",
        s.latency_ms / 1e3,
    );
    metric(
        "digsight_fix_age_seconds",
        "gauge",
        "Age of the newest Fix (NaN before the first).",
        age,
    );
    let clients = &state.stream_clients;
    metric(
        "digsight_stream_clients",
        "gauge",
        "WebSocket clients of /api/stream connected now.",
        clients.connected.load(Relaxed) as f64,
    );
    metric(
        "digsight_stream_clients_dropped_total",
        "counter",
        "Stream clients dropped for not taking a message within 2 s, or for holding their ack window.",
        clients.dropped_slow.load(Relaxed) as f64,
    );
    metric(
        "digsight_http_connections",
        "gauge",
        "HTTP connections open now (WebSockets included).",
        state.connections.open.load(Relaxed) as f64,
    );
    metric(
        "digsight_http_write_stalls_total",
        "counter",
        "Connections ended because the client took nothing for 20 s.",
        state.connections.write_stalled.load(Relaxed) as f64,
    );
    metric(
        "digsight_auth_failures_total",
        "counter",
        "Wrong tokens or logins offered (header, cookie or login).",
        access.strikes.total.load(Relaxed) as f64,
    );
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], out)
}
