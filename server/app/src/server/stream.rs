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
//!
//! With `?ack=N` a client has flow control: it acknowledges each message it has taken with
//! `{"ack": sequence}`, and at most N messages are ever unacknowledged. A client that reads
//! slowly then gets the newest Fix each time it is ready — it skips Fixes rather than falling
//! behind through buffers (which, on the client's side, no server can see filling). A client
//! that holds its window full without acknowledging for [`ACK_TIMEOUT`] is dropped: it is
//! taking a place while taking nothing.
//!
//! What a viewer can make the server do is bounded: `max_hz` within [`MIN_HZ`]–[`MAX_HZ`],
//! messages from the client of at most [`MAX_CLIENT_MESSAGE`] bytes, and the operator's token
//! has places of its own ([`super::OPERATOR_STREAM_SLOTS`]) that no viewer can take.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Extension, Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use digsight_guidance::fix::{Fix, Reason, ReasonCode};
use serde::Deserialize;
use tokio::sync::OwnedSemaphorePermit;

use super::AppState;
use super::access::Caller;
use crate::pipeline::now_s;
use crate::shared_fix::SharedFix;

/// How often staleness is checked.
const TICK: Duration = Duration::from_millis(50);
/// How often a stale notice is repeated while no fresh Fix comes.
const STALE_REPEAT: Duration = Duration::from_millis(200);
/// A client that has not taken a message for this long is dropped: it is not reading, and its
/// connection would only hold the newest Fix (the stream never queues more) until TCP gives up.
const SEND_TIMEOUT: Duration = Duration::from_secs(2);
/// A client whose ack window has been full this long is dropped (the views ack at once, and
/// their own watchdog reconnects after 3 s of silence).
const ACK_TIMEOUT: Duration = Duration::from_secs(5);
/// The thinnest stream a client may ask for: a message at least every 5 s keeps a slow client
/// honest (and `1/max_hz` a sane duration).
const MIN_HZ: f64 = 0.2;
const MAX_HZ: f64 = 1000.0;
/// The protocol's messages (`{"ping": T}`, `{"ack": N}`) are under 100 bytes: anything near
/// this is no client of ours, and is cut off before it is buffered or parsed.
pub const MAX_CLIENT_MESSAGE: usize = 4096;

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
    /// Flow control: at most this many messages not yet acknowledged (`{"ack": sequence}`).
    ack: Option<u64>,
}

/// The most unacknowledged messages a client may ask for.
const MAX_WINDOW: u64 = 16;

/// A WebSocket slot for the operator's token (its own places first), or any viewer's.
fn slot_for(state: &AppState, caller: Caller) -> Result<OwnedSemaphorePermit, Response> {
    if caller.operator
        && let Ok(permit) = state.operator_slots.clone().try_acquire_owned()
    {
        return Ok(permit);
    }
    slot(state)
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

fn bad_request(message: String) -> Response {
    (
        StatusCode::BAD_REQUEST,
        axum::Json(serde_json::json!({ "error": message })),
    )
        .into_response()
}

pub async fn stream(
    ws: WebSocketUpgrade,
    Query(query): Query<StreamQuery>,
    State(state): State<AppState>,
    Extension(caller): Extension<Caller>,
) -> Response {
    if query.ack.is_some_and(|w| !(1..=MAX_WINDOW).contains(&w)) {
        return bad_request(format!(
            "ack: expected a window of 1 to {MAX_WINDOW} messages"
        ));
    }
    if query
        .max_hz
        .is_some_and(|hz| !(MIN_HZ..=MAX_HZ).contains(&hz))
    {
        return bad_request(format!(
            "max_hz: expected {MIN_HZ} to {MAX_HZ} Fixes per second"
        ));
    }
    let slot = match slot_for(&state, caller) {
        Ok(s) => s,
        Err(r) => return r,
    };
    let min_interval = query.max_hz.map(|hz| Duration::from_secs_f64(1.0 / hz));
    capped(ws).on_upgrade(move |socket| run(socket, state, min_interval, query.ack, slot))
}

/// The upgrade with the client's messages and frames cut at [`MAX_CLIENT_MESSAGE`] (axum's
/// default is 64 MiB, which a few viewers could use to fill the server's memory).
pub fn capped(ws: WebSocketUpgrade) -> WebSocketUpgrade {
    ws.max_message_size(MAX_CLIENT_MESSAGE)
        .max_frame_size(MAX_CLIENT_MESSAGE)
}

async fn run(
    socket: WebSocket,
    state: AppState,
    min_interval: Option<Duration>,
    window: Option<u64>,
    _slot: OwnedSemaphorePermit,
) {
    let counts = &state.stream_clients;
    let _connected = Connected::new(counts);
    let mut fixes = state.published.fix.clone();
    let mut client = Client {
        socket,
        counts,
        max_age: state.max_fix_age.as_secs_f64(),
        min_interval,
        window,
        sequence: 0,
        acked: 0,
        held: false,
        full_since: None,
        last_fix_sent: None,
        last_stale_sent: None,
    };
    let mut source_open = true;
    let mut tick = tokio::time::interval(TICK);
    loop {
        let went = tokio::select! {
            changed = fixes.changed(), if source_open => {
                if changed.is_err() {
                    // The pipeline ended (a frame folder played out): only stale notices now.
                    source_open = false;
                    continue;
                }
                let Some(fix) = fixes.borrow_and_update().clone() else { continue };
                client.offer(&fix).await
            }
            _ = tick.tick() => {
                let latest = fixes.borrow().clone();
                match client.holding() {
                    Ok(()) => client.stale_notice(latest.as_deref().map(|s| &*s.fix)).await,
                    Err(()) => Err(()),
                }
            }
            message = client.socket.recv() => match message {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break,
                Some(Ok(Message::Text(text))) => {
                    let latest = fixes.borrow().clone();
                    client.heard(&text, latest).await
                }
                Some(Ok(_)) => Ok(()),
            },
        };
        if went.is_err() {
            break;
        }
    }
}

/// What a client may say.
enum ClientMessage {
    /// `{"ping": T}`: answered with the server's clock.
    Ping(f64),
    /// `{"ack": N}`: every message up to sequence N has been taken.
    Ack(u64),
}

impl ClientMessage {
    fn parse(text: &str) -> Option<ClientMessage> {
        let message: serde_json::Value = serde_json::from_str(text).ok()?;
        if let Some(t) = message.get("ping").and_then(serde_json::Value::as_f64) {
            return Some(ClientMessage::Ping(t));
        }
        message
            .get("ack")
            .and_then(serde_json::Value::as_u64)
            .map(ClientMessage::Ack)
    }
}

/// One client's stream: what it has been sent and, with flow control, what it has taken.
struct Client<'a> {
    socket: WebSocket,
    counts: &'a ClientCounts,
    max_age: f64,
    min_interval: Option<Duration>,
    window: Option<u64>,
    sequence: u64,
    acked: u64,
    /// A Fix came while the window was full: the newest goes out with the next ack.
    held: bool,
    /// Since when the window has been full.
    full_since: Option<Instant>,
    last_fix_sent: Option<Instant>,
    last_stale_sent: Option<Instant>,
}

/// Err: the client is gone (or dropped for not taking its messages).
type Sent = Result<(), ()>;

impl Client<'_> {
    fn window_full(&self) -> bool {
        self.window
            .is_some_and(|w| self.sequence.saturating_sub(self.acked) >= w)
    }

    /// Err (the client is then dropped) once its window has been full for [`ACK_TIMEOUT`].
    fn holding(&mut self) -> Sent {
        if !self.window_full() {
            self.full_since = None;
            return Ok(());
        }
        let since = *self.full_since.get_or_insert_with(Instant::now);
        if since.elapsed() < ACK_TIMEOUT {
            return Ok(());
        }
        self.counts.dropped_slow.fetch_add(1, Ordering::Relaxed);
        Err(())
    }

    /// Sends the newest Fix if it is due, not stale, and the client's window has room; a
    /// client that reads slowly with flow control so skips Fixes instead of falling behind.
    async fn offer(&mut self, shared: &SharedFix) -> Sent {
        let fix = &shared.fix;
        let due = match (self.min_interval, self.last_fix_sent) {
            (Some(min), Some(last)) => last.elapsed() >= min,
            _ => true,
        };
        let now = now_s();
        // Never a number that is already too old: the tick says `stale` instead.
        if !due || fix.is_stale(now, self.max_age) {
            return Ok(());
        }
        if self.window_full() {
            self.held = true;
            return Ok(());
        }
        self.held = false;
        self.sequence += 1;
        // Not stale (checked above), so stamping would set only `age_s` and `sequence`: the text
        // made once for every client, with this client's two numbers in it.
        let text = shared.json(now, self.sequence).unwrap_or_else(|| {
            let mut fix = Fix::clone(fix);
            fix.stamp(now, self.sequence, self.max_age);
            json(&fix)
        });
        send(&mut self.socket, &text, self.counts).await?;
        self.last_fix_sent = Some(Instant::now());
        self.last_stale_sent = None;
        Ok(())
    }

    /// `stale` while no Fix younger than the limit exists, every [`STALE_REPEAT`].
    async fn stale_notice(&mut self, latest: Option<&Fix>) -> Sent {
        let now = now_s();
        let age = latest.map(|f| now - f.time);
        let repeated_lately = self
            .last_stale_sent
            .is_some_and(|t| t.elapsed() < STALE_REPEAT);
        // A client whose window is full is not taking messages; its own clock says stale.
        if age.is_some_and(|a| a <= self.max_age) || repeated_lately || self.window_full() {
            return Ok(());
        }
        let message = match age {
            Some(a) => format!(
                "no valid fix for {:.0} ms (limit {:.0} ms)",
                a * 1e3,
                self.max_age * 1e3
            ),
            None => "no fix yet".to_string(),
        };
        let frame = latest.map_or(0, |f| f.frame);
        let mut notice = Fix::no_fix(now, frame, vec![Reason::new(ReasonCode::Stale, message)]);
        self.sequence += 1;
        notice.sequence = self.sequence;
        send(&mut self.socket, &json(&notice), self.counts).await?;
        self.last_stale_sent = Some(Instant::now());
        Ok(())
    }

    async fn heard(&mut self, text: &str, latest: Option<std::sync::Arc<SharedFix>>) -> Sent {
        match ClientMessage::parse(text) {
            Some(ClientMessage::Ping(t)) => {
                let pong = serde_json::json!({ "pong": t, "server_time": now_s() });
                send(&mut self.socket, &pong.to_string(), self.counts).await
            }
            Some(ClientMessage::Ack(n)) => {
                let acked = n.min(self.sequence);
                if acked > self.acked {
                    // Progress: the client is taking its messages, however slowly.
                    self.full_since = None;
                }
                self.acked = self.acked.max(acked);
                match latest {
                    Some(fix) if self.held => self.offer(&fix).await,
                    _ => Ok(()),
                }
            }
            None => Ok(()),
        }
    }
}

fn json(fix: &Fix) -> String {
    serde_json::to_string(fix).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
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
