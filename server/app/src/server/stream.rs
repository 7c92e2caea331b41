//! WebSocket `/api/stream`: one Fix per estimated frame, as JSON text messages (README, "The
//! Fix"), stamped with its age and a per-connection sequence number; `?max_hz=` thins it for slow
//! clients. The safety rule: when no Fix younger than the server's limit exists (the pipeline
//! stalled, a camera stopped, the source ended), the stream sends `no_fix` with the reason
//! `stale` within one tick of the limit, and again every `STALE_REPEAT` while it lasts, so a
//! client is never left showing an old number as if it were current.
//!
//! A client may send `{"ping": T}` (T: its own clock, any unit); the answer `{"pong": T,
//! "server_time": S}` (S: this server's clock, s since the Unix epoch) lets it learn the offset
//! between the clocks, and so measure each Fix's age from its capture `time` — counting the
//! time the Fix waited in network buffers, which `age_s` (stamped at sending) cannot see.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use digsight_guidance::fix::{Fix, Reason, ReasonCode};
use serde::Deserialize;
use tokio::sync::OwnedSemaphorePermit;

use super::AppState;
use crate::pipeline::now_s;

/// How often staleness is checked.
const TICK: Duration = Duration::from_millis(50);
/// How often a stale notice is repeated while no fresh Fix comes.
const STALE_REPEAT: Duration = Duration::from_millis(200);
/// A client that has not taken a message for this long is dropped: it is not reading, and its
/// connection would only hold the newest Fix (the stream never queues more) until TCP gives up.
const SEND_TIMEOUT: Duration = Duration::from_secs(2);

/// The stream's clients, for `/metrics`.
#[derive(Debug, Default)]
pub struct ClientCounts {
    pub connected: AtomicU64,
    pub dropped_slow: AtomicU64,
}

/// Counts a connection while it lives.
struct Connected<'a>(&'a ClientCounts);

impl<'a> Connected<'a> {
    fn new(counts: &'a ClientCounts) -> Self {
        counts.connected.fetch_add(1, Ordering::Relaxed);
        Connected(counts)
    }
}

impl Drop for Connected<'_> {
    fn drop(&mut self) {
        self.0.connected.fetch_sub(1, Ordering::Relaxed);
    }
}

#[derive(Debug, Deserialize)]
pub struct StreamQuery {
    /// At most this many Fixes per second (stale notices are never thinned).
    max_hz: Option<f64>,
}

/// A WebSocket slot, or the 503 that says the server has as many as it takes.
pub fn slot(state: &AppState) -> Result<OwnedSemaphorePermit, Response> {
    state.stream_slots.clone().try_acquire_owned().map_err(|_| {
        let message = "the server has as many WebSocket clients as it takes; try again later";
        (
            StatusCode::SERVICE_UNAVAILABLE,
            axum::Json(serde_json::json!({ "error": message })),
        )
            .into_response()
    })
}

pub async fn stream(
    ws: WebSocketUpgrade,
    Query(query): Query<StreamQuery>,
    State(state): State<AppState>,
) -> Response {
    let slot = match slot(&state) {
        Ok(s) => s,
        Err(r) => return r,
    };
    let min_interval = query
        .max_hz
        .filter(|hz| hz.is_finite() && *hz > 0.0)
        .map(|hz| Duration::from_secs_f64(1.0 / hz));
    ws.on_upgrade(move |socket| run(socket, state, min_interval, slot))
}

async fn run(
    mut socket: WebSocket,
    state: AppState,
    min_interval: Option<Duration>,
    _slot: OwnedSemaphorePermit,
) {
    let counts = &state.stream_clients;
    let _connected = Connected::new(counts);
    let mut fixes = state.published.fix.clone();
    let max_age = state.max_fix_age.as_secs_f64();
    let mut sequence = 0u64;
    let mut last_fix_sent: Option<Instant> = None;
    let mut last_stale_sent: Option<Instant> = None;
    let mut source_open = true;
    let mut tick = tokio::time::interval(TICK);
    loop {
        tokio::select! {
            changed = fixes.changed(), if source_open => {
                if changed.is_err() {
                    // The pipeline ended (a frame folder played out): only stale notices now.
                    source_open = false;
                    continue;
                }
                let Some(fix) = fixes.borrow_and_update().clone() else { continue };
                let due = match (min_interval, last_fix_sent) {
                    (Some(min), Some(last)) => last.elapsed() >= min,
                    _ => true,
                };
                if !due {
                    continue;
                }
                let now = now_s();
                if fix.is_stale(now, max_age) {
                    // Never a number that is already too old: the tick says `stale` instead.
                    continue;
                }
                let mut fix = (*fix).clone();
                sequence += 1;
                fix.stamp(now, sequence, max_age);
                if send(&mut socket, &json(&fix), counts).await.is_err() {
                    break;
                }
                last_fix_sent = Some(Instant::now());
                last_stale_sent = None;
            }
            _ = tick.tick() => {
                let latest = fixes.borrow().clone();
                let now = now_s();
                let age = latest.as_ref().map(|f| now - f.time);
                if age.is_some_and(|a| a <= max_age) {
                    continue;
                }
                if last_stale_sent.is_some_and(|t| t.elapsed() < STALE_REPEAT) {
                    continue;
                }
                let message = match age {
                    Some(a) => format!("no valid fix for {:.0} ms (limit {:.0} ms)", a * 1e3, max_age * 1e3),
                    None => "no fix yet".to_string(),
                };
                let frame = latest.as_ref().map_or(0, |f| f.frame);
                let mut notice = Fix::no_fix(now, frame, vec![Reason::new(ReasonCode::Stale, message)]);
                sequence += 1;
                notice.sequence = sequence;
                if send(&mut socket, &json(&notice), counts).await.is_err() {
                    break;
                }
                last_stale_sent = Some(Instant::now());
            }
            message = socket.recv() => {
                match message {
                    None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break,
                    Some(Ok(Message::Text(text))) => {
                        if let Some(pong) = pong(&text)
                            && send(&mut socket, &pong, counts).await.is_err()
                        {
                            break;
                        }
                    }
                    Some(Ok(_)) => {}
                }
            }
        }
    }
}

fn json(fix: &Fix) -> String {
    serde_json::to_string(fix).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
}

/// The answer to a client's `{"ping": T}`; None for anything else a client says.
fn pong(text: &str) -> Option<String> {
    let message: serde_json::Value = serde_json::from_str(text).ok()?;
    let ping = message.get("ping")?.as_f64()?;
    Some(serde_json::json!({ "pong": ping, "server_time": now_s() }).to_string())
}

/// Sends one message; Err (the client is then dropped) if it fails or the client has not taken
/// it within [`SEND_TIMEOUT`].
async fn send(socket: &mut WebSocket, text: &str, counts: &ClientCounts) -> Result<(), ()> {
    let text = text.to_string();
    match tokio::time::timeout(SEND_TIMEOUT, socket.send(Message::Text(text.into()))).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(_)) => Err(()),
        Err(_) => {
            counts.dropped_slow.fetch_add(1, Ordering::Relaxed);
            Err(())
        }
    }
}
