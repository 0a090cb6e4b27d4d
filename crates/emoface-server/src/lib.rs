//! The emoface service: `POST /v1/animate` turns a clip into an animation in any format, and the
//! WebSocket `/v1/stream` turns live audio chunks into frames as soon as they are final. `GET /health`
//! and `GET /version` answer monitors. The API is described in `docs/openapi.yaml`.
//!
//! Limits keep one client from starving the others: a maximum body size and clip length, a maximum
//! number of concurrent jobs and live sessions (503 past it), a request timeout and an idle timeout on
//! live sessions. Bad requests get a 4xx status with a JSON body `{"error": "..."}`; nothing a client
//! sends can crash the server. `serve` shuts down gracefully on Ctrl-C or SIGTERM.

pub mod client;
mod http;
mod live;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::routing::{get, post};
use emoface::engine::{AcousticEngine, Engine};
use tokio::net::TcpListener;
use tokio::sync::Semaphore;
use tower_http::timeout::TimeoutLayer;

/// Service limits.
#[derive(Clone, Debug)]
pub struct Limits {
    /// Largest request body in bytes.
    pub max_body_bytes: usize,
    /// Longest clip, in seconds of audio.
    pub max_clip_s: f64,
    /// Clips animated at once; more wait for a slot up to `queue_timeout`, then get 503.
    pub max_jobs: usize,
    /// Live WebSocket sessions at once; more get 503.
    pub max_sessions: usize,
    /// Time limit of one HTTP request.
    pub request_timeout: Duration,
    /// A live session that receives nothing for this long is closed.
    pub idle_timeout: Duration,
    /// How long a clip may wait for a job slot.
    pub queue_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_body_bytes: 64 << 20,
            max_clip_s: 600.0,
            max_jobs: std::thread::available_parallelism().map_or(2, |n| n.get() * 2),
            max_sessions: 64,
            request_timeout: Duration::from_secs(120),
            idle_timeout: Duration::from_secs(30),
            queue_timeout: Duration::from_secs(30),
        }
    }
}

/// What the handlers share.
pub(crate) struct AppState {
    engine: Box<dyn Engine + Send + Sync>,
    limits: Limits,
    jobs: Semaphore,
    sessions: Arc<Semaphore>,
}

impl AppState {
    fn sessions_handle(&self) -> Arc<Semaphore> {
        Arc::clone(&self.sessions)
    }
}

/// A problem starting or running the service.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("the server stopped: {0}")]
    Run(#[source] std::io::Error),
}

/// The service's routes over an engine.
pub fn router(engine: Box<dyn Engine + Send + Sync>, limits: Limits) -> Router {
    let state = Arc::new(AppState {
        jobs: Semaphore::new(limits.max_jobs),
        sessions: Arc::new(Semaphore::new(limits.max_sessions)),
        engine,
        limits: limits.clone(),
    });
    Router::new()
        .route("/health", get(http::health))
        .route("/version", get(http::version))
        .route("/v1/animate", post(http::animate))
        .route("/v1/stream", get(live::upgrade))
        .fallback(http::not_found)
        .layer(DefaultBodyLimit::max(limits.max_body_bytes))
        .layer(TimeoutLayer::with_status_code(
            axum::http::StatusCode::REQUEST_TIMEOUT,
            limits.request_timeout,
        ))
        .with_state(state)
}

/// The weights-free engine, the service's default.
pub fn default_engine() -> Box<dyn Engine + Send + Sync> {
    Box::new(AcousticEngine::default())
}

/// Bind `addr` and serve until Ctrl-C or SIGTERM; `ready` is called with the bound address (useful
/// with port 0).
pub async fn serve(
    addr: SocketAddr,
    engine: Box<dyn Engine + Send + Sync>,
    limits: Limits,
    ready: impl FnOnce(SocketAddr),
) -> Result<(), ServeError> {
    let listener = TcpListener::bind(addr)
        .await
        .map_err(|source| ServeError::Bind { addr, source })?;
    let local = listener.local_addr().map_err(ServeError::Run)?;
    ready(local);
    axum::serve(listener, router(engine, limits))
        .with_graceful_shutdown(shutdown_signal())
        .await
        .map_err(ServeError::Run)
}

async fn shutdown_signal() {
    let ctrl_c = async {
        // If the handler cannot be installed the server still stops with the process.
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
}
