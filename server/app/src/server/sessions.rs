//! The session routes: `GET /api/sessions` (newest first), `GET /api/sessions/{id}` (its
//! metadata), `GET /api/sessions/{id}/as-built.csv` (the as-built points), `DELETE
//! /api/sessions/{id}` (an operator action; never the running session), `GET
//! /api/sessions/{id}/recording.rrd` (the Rerun recording), `GET
//! /api/sessions/{id}/export.tar.gz` (the whole session) and WebSocket
//! `/api/sessions/{id}/replay?speed=S&from=T` (the recorded Fixes paced by their capture times,
//! from T seconds into the session), `GET /api/sessions/{id}/fixes?from=T&to=T` (the recorded
//! Fixes of that span, for the review view's scrubbing) and `GET /api/sessions/{id}/events` (the
//! session's events: alarm changes, cameras down and up, start and stop). Every id is checked against the session-id grammar before
//! any path is formed, so no request reaches outside the sessions folder, and no symbolic link
//! in it is followed (`recorder::session::open_no_follow`).
//!
//! Error messages name paths relative to the sessions folder (`<id>/fixes.jsonl`): a client
//! learns nothing of the server's file system. The full error goes to the server's log.

use std::time::Duration;

use axum::Json;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;

use super::AppState;
use crate::recorder::store::SessionError;
use crate::recorder::{RRD_FILE, SessionStore, export_tar_gz, replay_fixes, validate_id};

/// The replay's speed range (1 = real time): below it a replay would hold its WebSocket slot
/// for ever without progressing.
const MIN_SPEED: f64 = 0.01;
const MAX_SPEED: f64 = 100.0;

fn refuse(code: StatusCode, message: String) -> Response {
    (code, Json(serde_json::json!({ "error": message }))).into_response()
}

/// A refusal of an error that may name server paths: the client gets it with paths relative
/// to the sessions folder, the server's log gets it whole.
fn failed(store: &SessionStore, code: StatusCode, full: String) -> Response {
    let public = store.relative(&full);
    if public != full || code.is_server_error() {
        eprintln!("digsight: sessions: {full}");
    }
    refuse(code, public)
}

/// The answer to a store's refusal.
fn session_error(store: &SessionStore, e: &SessionError) -> Response {
    let code = match e {
        SessionError::BadId(_) => StatusCode::BAD_REQUEST,
        SessionError::NotFound(_) => StatusCode::NOT_FOUND,
        SessionError::Running(_) => StatusCode::CONFLICT,
        SessionError::Io { .. } => StatusCode::INTERNAL_SERVER_ERROR,
    };
    failed(store, code, e.to_string())
}

/// An error of reading a session's files: the store's own refusal if it is one, else
/// `otherwise`.
fn read_error(store: &SessionStore, e: &anyhow::Error, otherwise: StatusCode) -> Response {
    match e.downcast_ref::<SessionError>() {
        Some(e) => session_error(store, e),
        None => failed(store, otherwise, format!("{e:#}")),
    }
}

/// The store and a checked session id, or the response that refuses them.
fn checked(state: &AppState, id: &str) -> Result<SessionStore, Response> {
    let Some(store) = state.sessions.clone() else {
        return Err(refuse(
            StatusCode::NOT_FOUND,
            "this server records no sessions".into(),
        ));
    };
    validate_id(id).map_err(|e| refuse(StatusCode::BAD_REQUEST, e.to_string()))?;
    Ok(store)
}

/// A checked session id's store and folder, or the response that refuses them.
fn checked_dir(state: &AppState, id: &str) -> Result<(SessionStore, std::path::PathBuf), Response> {
    let store = checked(state, id)?;
    match store.dir(id) {
        Ok(dir) => Ok((store, dir)),
        Err(e) => Err(session_error(&store, &e)),
    }
}

pub async fn list(State(state): State<AppState>) -> Response {
    match &state.sessions {
        None => Json(serde_json::json!([])).into_response(),
        Some(store) => match store.list() {
            Ok(list) => Json(list).into_response(),
            Err(e) => session_error(store, &e),
        },
    }
}

pub async fn info(State(state): State<AppState>, Path(id): Path<String>) -> Response {
    let store = match checked(&state, &id) {
        Ok(s) => s,
        Err(r) => return r,
    };
    match store.info(&id) {
        Ok(info) => Json(info).into_response(),
        Err(e) => session_error(&store, &e),
    }
}

pub async fn as_built(State(state): State<AppState>, Path(id): Path<String>) -> Response {
    let store = match checked(&state, &id) {
        Ok(s) => s,
        Err(r) => return r,
    };
    match store.export_csv(&id) {
        Ok(csv) => (
            [
                (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string()),
                (
                    header::CONTENT_DISPOSITION,
                    format!("attachment; filename=\"{id}-as-built.csv\""),
                ),
            ],
            csv,
        )
            .into_response(),
        Err(e) => read_error(&store, &e, StatusCode::NOT_FOUND),
    }
}

/// The session's Rerun recording, streamed from disk (range requests work: a big file can
/// be resumed).
pub async fn rrd(
    State(state): State<AppState>,
    Path(id): Path<String>,
    request: axum::extract::Request,
) -> Response {
    let (store, dir) = match checked_dir(&state, &id) {
        Ok(d) => d,
        Err(r) => return r,
    };
    let path = dir.join(RRD_FILE);
    // `ServeFile` follows links: a link is refused before it opens the file (the folder was
    // checked the same way).
    if !std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_file()) {
        return refuse(
            StatusCode::NOT_FOUND,
            format!("session {id} has no Rerun recording"),
        );
    }
    match tower_http::services::ServeFile::new(&path)
        .try_call(request)
        .await
    {
        Ok(mut response) => {
            if let Ok(value) = format!("attachment; filename=\"{id}.rrd\"").parse() {
                response
                    .headers_mut()
                    .insert(header::CONTENT_DISPOSITION, value);
            }
            response.into_response()
        }
        Err(e) => failed(&store, StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    }
}

/// The whole session as one `.tar.gz`, produced on a blocking thread as it is sent.
pub async fn export(State(state): State<AppState>, Path(id): Path<String>) -> Response {
    let (store, dir) = match checked_dir(&state, &id) {
        Ok(d) => d,
        Err(r) => return r,
    };
    let (tx, rx) = tokio::sync::mpsc::channel::<std::io::Result<axum::body::Bytes>>(8);
    let name = id.clone();
    tokio::task::spawn_blocking(move || {
        let mut out = ChannelWriter(tx.clone());
        if let Err(e) = export_tar_gz(&dir, &name, &mut out) {
            eprintln!("digsight: sessions: export of {name} failed: {e:#}");
            // The client sees a broken download rather than a truncated archive passed as whole.
            let message = store.relative(&format!("{e:#}"));
            let _ = tx.blocking_send(Err(std::io::Error::other(message)));
        }
    });
    // Fused: the compression layer (a client that accepts gzip) polls the body once more after
    // its end, which an unfused `unfold` answers with a panic — a truncated download.
    let body =
        futures_util::StreamExt::fuse(futures_util::stream::unfold(rx, |mut rx| async move {
            rx.recv().await.map(|chunk| (chunk, rx))
        }));
    (
        [
            (header::CONTENT_TYPE, "application/gzip".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{id}.tar.gz\""),
            ),
        ],
        axum::body::Body::from_stream(body),
    )
        .into_response()
}

/// `Write` into the response body's channel.
struct ChannelWriter(tokio::sync::mpsc::Sender<std::io::Result<axum::body::Bytes>>);

impl std::io::Write for ChannelWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0
            .blocking_send(Ok(axum::body::Bytes::copy_from_slice(buf)))
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::BrokenPipe, "client gone"))?;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

pub async fn delete(State(state): State<AppState>, Path(id): Path<String>) -> Response {
    let store = match checked(&state, &id) {
        Ok(s) => s,
        Err(r) => return r,
    };
    match store.delete(&id) {
        Ok(()) => StatusCode::NO_CONTENT.into_response(),
        Err(e) => session_error(&store, &e),
    }
}

#[derive(Debug, Deserialize)]
pub struct ReplayQuery {
    /// Playback speed (1 = real time; default 1; from 0.01 to 100).
    speed: Option<f64>,
    /// Start this many seconds into the session (default 0).
    from: Option<f64>,
}

pub async fn replay(
    ws: WebSocketUpgrade,
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(query): Query<ReplayQuery>,
) -> Response {
    let (_, dir) = match checked_dir(&state, &id) {
        Ok(d) => d,
        Err(r) => return r,
    };
    let speed = query.speed.unwrap_or(1.0);
    if !(MIN_SPEED..=MAX_SPEED).contains(&speed) {
        return refuse(
            StatusCode::BAD_REQUEST,
            format!("speed must be from {MIN_SPEED} to {MAX_SPEED} (1 = real time)"),
        );
    }
    let from = query.from.unwrap_or(0.0).max(0.0);
    let slot = match super::stream::slot(&state) {
        Ok(s) => s,
        Err(r) => return r,
    };
    // The replay's client sends nothing but a close: its messages are cut like the stream's.
    super::stream::capped(ws).on_upgrade(move |socket| async move {
        play(socket, dir, speed, from).await;
        drop(slot);
    })
}

/// Plays the replay while reading what the client sends: its close ends the replay at once,
/// and a message over [`super::stream::MAX_CLIENT_MESSAGE`] (an error of the socket) ends the
/// connection.
async fn play(socket: WebSocket, dir: std::path::PathBuf, speed: f64, from: f64) {
    let (mut sender, mut receiver) = socket.split();
    let listening = async move {
        while let Some(Ok(message)) = receiver.next().await {
            if matches!(message, Message::Close(_)) {
                return;
            }
        }
    };
    tokio::select! {
        () = send_fixes(&mut sender, dir, speed, from) => {}
        () = listening => {}
    }
}

/// Sends the recorded Fixes, each after the recorded gap to the previous one divided by the
/// speed; the file is read on a blocking thread.
async fn send_fixes(
    socket: &mut futures_util::stream::SplitSink<WebSocket, Message>,
    dir: std::path::PathBuf,
    speed: f64,
    from: f64,
) {
    let (tx, mut rx) = tokio::sync::mpsc::channel::<(f64, String)>(64);
    tokio::task::spawn_blocking(move || {
        let Ok(fixes) = replay_fixes(&dir) else {
            return;
        };
        let mut start = None;
        for (time, fix) in fixes {
            let first = *start.get_or_insert(time);
            if time - first < from {
                continue;
            }
            let Ok(text) = serde_json::to_string(&fix) else {
                continue;
            };
            if tx.blocking_send((time, text)).is_err() {
                return;
            }
        }
    });
    let mut previous: Option<f64> = None;
    while let Some((time, text)) = rx.recv().await {
        if let Some(p) = previous {
            let gap = ((time - p) / speed).clamp(0.0, 10.0);
            tokio::time::sleep(Duration::from_secs_f64(gap)).await;
        }
        previous = Some(time);
        if socket.send(Message::Text(text.into())).await.is_err() {
            return;
        }
    }
    let _ = socket.send(Message::Close(None)).await;
}

#[derive(Debug, Deserialize)]
pub struct FixesQuery {
    /// From this many seconds into the session (the first Fix's capture time is 0, as for the
    /// replay; default 0).
    from: Option<f64>,
    /// To this many seconds into it (default: the end).
    to: Option<f64>,
}

/// At most this many Fixes in one answer (a view asks for a window, not a whole day).
const MAX_FIXES: usize = 5000;

/// `{start, end, count, truncated, fixes}`: the first and last Fix's capture time (s since the
/// Unix epoch; null without Fixes), how many the session has, and those from `from` to `to`
/// seconds into it (at most [`MAX_FIXES`], the first ones; `truncated` says so).
pub async fn fixes(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(query): Query<FixesQuery>,
) -> Response {
    let store = match checked(&state, &id) {
        Ok(s) => s,
        Err(r) => return r,
    };
    let from = query.from.unwrap_or(0.0);
    let to = query.to.unwrap_or(f64::INFINITY);
    if from.is_nan() || to.is_nan() {
        return refuse(
            StatusCode::BAD_REQUEST,
            "from and to must be numbers".into(),
        );
    }
    let reader = store.clone();
    let read = tokio::task::spawn_blocking(move || reader.fixes(&id)).await;
    let all = match read {
        Ok(Ok((all, _))) => all,
        Ok(Err(e)) => return read_error(&store, &e, StatusCode::NOT_FOUND),
        Err(e) => return refuse(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    };
    let start = all.first().map(|f| f.time);
    let end = all.last().map(|f| f.time);
    let mut picked: Vec<&digsight_guidance::fix::Fix> = match start {
        Some(s) => all
            .iter()
            .filter(|f| (from..=to).contains(&(f.time - s)))
            .collect(),
        None => Vec::new(),
    };
    let truncated = picked.len() > MAX_FIXES;
    picked.truncate(MAX_FIXES);
    Json(serde_json::json!({
        "start": start,
        "end": end,
        "count": all.len(),
        "truncated": truncated,
        "fixes": picked,
    }))
    .into_response()
}

/// The session's events (`events.jsonl`) as one array of `{time, kind, message}`.
pub async fn events(State(state): State<AppState>, Path(id): Path<String>) -> Response {
    let (store, dir) = match checked_dir(&state, &id) {
        Ok(d) => d,
        Err(r) => return r,
    };
    let path = dir.join(crate::recorder::session::EVENTS_FILE);
    let read = tokio::task::spawn_blocking(move || {
        crate::recorder::writer::JsonlReader::<serde_json::Value>::open(&path)
            .map(|r| r.read_all().0)
    })
    .await;
    match read {
        Ok(Ok(events)) => Json(events).into_response(),
        Ok(Err(e)) => read_error(&store, &e, StatusCode::INTERNAL_SERVER_ERROR),
        Err(e) => refuse(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    }
}
