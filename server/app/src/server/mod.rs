//! The onboard server's HTTP side (axum): the routes, the shared state, and `serve`. The live
//! pipeline runs on its own threads (`crate::pipeline`); handlers only read what it publishes.
//!
//! Routes (README, "Server"): `/api/health`, `/api/status`, `/api/design`, `/api/designs`,
//! `/api/design/active`, `/api/utilities`, WebSocket `/api/stream`, the sessions (list, info,
//! as-built CSV, `.rrd`, export, Fixes and events of a span, WebSocket replay), `/metrics`, and
//! the static `web/` views (operator `/`, `/supervisor/`, `/review/`).

mod access;
pub mod design;
mod listen;
mod metrics;
mod sessions;
mod stream;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use axum::Router;
use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Json};
use axum::routing::get;
use tower_http::compression::CompressionLayer;
use tower_http::compression::predicate::{DefaultPredicate, NotForContentType, Predicate};
use tower_http::services::ServeDir;
use tower_http::set_header::SetResponseHeaderLayer;

use crate::pipeline::Published;
pub use access::{Access, ServerNames, Token};

/// What every handler can read.
#[derive(Clone)]
pub struct AppState {
    pub published: Published,
    /// A Fix older than this is never shown as current: the stream says `stale` instead.
    pub max_fix_age: Duration,
    /// The active design (switchable) and the utilities as the views draw them (JSON).
    pub design: design::SharedDesign,
    pub utilities: Arc<serde_json::Value>,
    pub started: std::time::Instant,
    /// The recorded sessions, if this server records.
    pub sessions: Option<crate::recorder::SessionStore>,
    /// The live stream's clients: connected now, and dropped for not taking their Fixes.
    pub stream_clients: Arc<stream::ClientCounts>,
    /// One permit per open WebSocket (live stream or replay): past the cap, a new one gets 503.
    pub stream_slots: Arc<tokio::sync::Semaphore>,
    /// Live-stream permits only the operator's token can take, so that viewers — however many,
    /// however they behave — never lock the operator's tablet out of guidance.
    pub operator_slots: Arc<tokio::sync::Semaphore>,
    /// The HTTP connections, for `/metrics`.
    pub connections: Arc<listen::Connections>,
}

/// Live-stream places kept for the operator's token beyond `--max-stream-clients`: the cab's
/// tablet and a spare or two.
pub const OPERATOR_STREAM_SLOTS: usize = 4;

/// How the server is reached and who may use it.
pub struct Listening {
    pub bind: SocketAddr,
    pub web: PathBuf,
    pub access: Access,
    /// Certificate chain and private key (PEM), for HTTPS.
    pub tls: Option<(PathBuf, PathBuf)>,
}

/// No request the views or tools make has a body near this; larger ones get 413.
const MAX_REQUEST_BODY: usize = 64 * 1024;
/// A request's handler must answer within this (streams and downloads answer at once and
/// then stream their bodies, which this does not cut).
const REQUEST_DEADLINE: Duration = Duration::from_secs(10);

pub fn router(state: AppState, web: PathBuf, access: Access) -> Router {
    let access = Arc::new(access);
    let metrics = {
        let access = Arc::clone(&access);
        move |State(state): State<AppState>| metrics::metrics(state, Arc::clone(&access))
    };
    let login = Router::new()
        .route("/api/login", get(access::login_link).post(access::login))
        .route("/api/logout", axum::routing::post(access::logout))
        .with_state(access.clone());
    let api = Router::new()
        .route("/api/health", get(health))
        .route("/api/status", get(status))
        .route("/api/design", get(design::active))
        .route("/api/designs", get(design::list))
        .route("/api/design/active", axum::routing::post(design::switch))
        .route("/api/utilities", get(utilities))
        .route("/api/stream", get(stream::stream))
        .route("/api/sessions", get(sessions::list))
        .route(
            "/api/sessions/{id}",
            get(sessions::info).delete(sessions::delete),
        )
        .route("/api/sessions/{id}/as-built.csv", get(sessions::as_built))
        .route("/api/sessions/{id}/recording.rrd", get(sessions::rrd))
        .route("/api/sessions/{id}/export.tar.gz", get(sessions::export))
        .route("/api/sessions/{id}/replay", get(sessions::replay))
        .route("/api/sessions/{id}/fixes", get(sessions::fixes))
        .route("/api/sessions/{id}/events", get(sessions::events))
        .route("/metrics", get(metrics))
        .layer(SetResponseHeaderLayer::overriding(
            header::CACHE_CONTROL,
            HeaderValue::from_static("no-store"),
        ));
    let static_files = Router::new()
        .fallback_service(ServeDir::new(web).append_index_html_on_directories(true))
        .layer(axum::middleware::from_fn(plain_static_path))
        .layer(SetResponseHeaderLayer::if_not_present(
            header::CACHE_CONTROL,
            HeaderValue::from_static("public, max-age=300"),
        ));
    api.merge(static_files)
        .with_state(state)
        .merge(login)
        .layer(axum::extract::DefaultBodyLimit::max(MAX_REQUEST_BODY))
        .layer(tower_http::timeout::TimeoutLayer::with_status_code(
            axum::http::StatusCode::REQUEST_TIMEOUT,
            REQUEST_DEADLINE,
        ))
        .layer(axum::middleware::from_fn_with_state(
            access,
            access::require,
        ))
        // Archives and recordings are compressed already: gzip would only spend the CPU.
        .layer(
            CompressionLayer::new().compress_when(
                DefaultPredicate::new()
                    .and(NotForContentType::const_new("application/gzip"))
                    .and(NotForContentType::const_new("application/octet-stream")),
            ),
        )
}

/// Binds (printing the address, so that scripts and tests can find an ephemeral port) and
/// serves until the process is stopped.
pub async fn serve(state: AppState, listening: Listening) -> anyhow::Result<()> {
    let Listening {
        bind,
        web,
        mut access,
        tls,
    } = listening;
    let tls = tls
        .map(|(cert, key)| listen::tls_acceptor(&cert, &key))
        .transpose()?;
    access.tls = tls.is_some();
    let listener = tokio::net::TcpListener::bind(bind)
        .await
        .with_context(|| format!("cannot listen on {bind}"))?;
    let addr = listener.local_addr()?;
    println!("digsight: serving on {}", listen::url(addr, tls.is_some()));
    let (stopping, stopped) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        stop_signal().await;
        let _ = stopping.send(true);
    });
    let connections = Arc::clone(&state.connections);
    let app = router(state, web, access);
    listen::serve(listener, tls, app, connections, stopped, SHUTDOWN_GRACE).await
}

/// How long open connections get to finish once the server is told to stop.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);

/// Ctrl-C, or SIGTERM (what a service manager sends to stop the server).
async fn stop_signal() {
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        () = terminate => {}
    }
}

/// Longest path segment a file name can have (Linux's NAME_MAX): a longer one is no file of
/// `web/`, and asking the file system would fail with an error the client sees as a 500.
const MAX_SEGMENT: usize = 255;

/// 404 for a static path no file can have, before the file system is asked.
async fn plain_static_path(
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    let path = request.uri().path();
    if path.split('/').any(|segment| segment.len() > MAX_SEGMENT) {
        return axum::http::StatusCode::NOT_FOUND.into_response();
    }
    next.run(request).await
}

async fn health(State(state): State<AppState>) -> impl IntoResponse {
    Json(serde_json::json!({
        "status": "ok",
        "version": env!("CARGO_PKG_VERSION"),
        "uptime_s": state.started.elapsed().as_secs_f64(),
    }))
}

async fn status(State(state): State<AppState>) -> impl IntoResponse {
    let s = state.published.status.lock().expect("status lock").clone();
    let now = crate::pipeline::now_s();
    let fix_age_s = s.last_fix_time.map(|t| now - t);
    Json(serde_json::json!({
        "pipeline": s,
        "fix_age_s": fix_age_s,
        "max_fix_age_s": state.max_fix_age.as_secs_f64(),
    }))
}

async fn utilities(State(state): State<AppState>) -> impl IntoResponse {
    Json(state.utilities.as_ref().clone())
}
