//! The emoface service: `POST /v1/animate` turns a clip into an animation in any format, and the
//! WebSocket `/v1/stream` turns live audio chunks into frames as soon as they are final. `GET /health`
//! (liveness), `GET /ready` (readiness: false while the engine loads and while the server drains),
//! `GET /metrics` (Prometheus) and `GET /version` answer monitors. The API is described in
//! `docs/openapi.yaml`.
//!
//! ```
//! use emoface_server::{Limits, client, default_engine, serve_listener};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! tokio::runtime::Runtime::new()?.block_on(async {
//!     let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
//!     let addr = listener.local_addr()?;
//!     let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
//!     let shutdown = async {
//!         let _ = stopped.await;
//!     };
//!     let server = tokio::spawn(serve_listener(listener, default_engine(), Limits::default(), shutdown));
//!     // A clip in, its animation out as CSV (the blocking client, off the runtime's threads).
//!     let clip = concat!(env!("CARGO_MANIFEST_DIR"), "/../emoface/tests/fixtures/speech/speech_16k.wav");
//!     let body = std::fs::read(clip)?;
//!     let reply = tokio::task::spawn_blocking(move || {
//!         client::request(addr, "POST", "/v1/animate?emotion=happy&format=csv", &body)
//!     })
//!     .await??;
//!     assert_eq!(reply.status, 200, "{}", reply.text());
//!     assert!(reply.text().starts_with("time,"));
//!     let _ = stop.send(());
//!     server.await??;
//!     Ok(())
//! })
//! # }
//! ```
//!
//! Limits keep one client from starving the others, and every one bounds what a request may cost by
//! what it declares and by what it holds:
//! - a connection must send its request head within the header timeout, and no more than 16 KiB of
//!   it (408, 431, 414 otherwise); connections past `max_connections` are refused (503);
//! - a body whose `Content-Length` is over the limit is refused before any of it is read (413, and
//!   no `100 Continue`); a clip takes its job slot before its body is read, so at most `max_jobs`
//!   bodies are held, each of at most `max_body_bytes`, and must arrive within the body timeout;
//! - decoding stops as soon as the clip is longer than `max_clip_s` (413), before the excess is
//!   resampled; a request that times out (408) cancels its work, and its slot stays taken until the
//!   work has stopped;
//! - live sessions are admitted by what the engine can compute: a real-time session's share of
//!   the cores is measured when the router is made ([`Capacity`]), and at most as many sessions as
//!   fit in three quarters of the cores are admitted (503 past it), never more than
//!   `max_sessions`. Only audio counts as activity: a session that sends no audio for the idle
//!   timeout is closed. Every session ends with a close handshake after its last frames.
//!
//! Every error is a JSON body `{"error": "..."}`; nothing a client sends can crash the server, and
//! nothing it sends makes it write a NaN. Each connection carries one request (`Connection: close`):
//! the server reads every request head itself, so that every limit above answers in JSON.
//! `serve` shuts down gracefully on Ctrl-C or SIGTERM; after SIGTERM it first goes on serving for
//! [`Limits::drain`] with `/ready` false, so that a load balancer stops sending it work before it stops.
//! Then it refuses new connections, lets the requests in flight finish (for as long as the header
//! and request timeouts allow), and ends each live session as if the client had sent `end`: its
//! last frames, `{"type":"end","frames":T,"reason":"the server is shutting down"}` and a 1001
//! (going away) close, so that the client can go on with another server.

pub mod client;
mod conn;
mod http;
mod live;
mod metrics;
mod monitor;

pub use monitor::Stage;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::routing::{get, post};
use emoface::engine::{AcousticEngine, Engine};
use tokio::net::TcpListener;
use tokio::sync::{Semaphore, watch};
use tower_http::timeout::TimeoutLayer;

/// Service limits.
#[derive(Clone, Debug)]
pub struct Limits {
    /// Largest request body in bytes.
    pub max_body_bytes: usize,
    /// Longest clip, in seconds of audio.
    pub max_clip_s: f64,
    /// Clips animated at once (each holds its body while it waits for it and while it is
    /// animated); more wait for a slot up to `queue_timeout`, then get 503.
    pub max_jobs: usize,
    /// Live WebSocket sessions at once, at most; the engine's [`Capacity`] may admit fewer. More
    /// get 503.
    pub max_sessions: usize,
    /// Open connections at once, live sessions included; more are answered 503 and closed.
    pub max_connections: usize,
    /// Time limit of one HTTP request.
    pub request_timeout: Duration,
    /// Time a connection has to send its request head.
    pub header_timeout: Duration,
    /// Time an admitted clip's body has to arrive.
    pub body_timeout: Duration,
    /// A live session that sends no audio for this long is closed.
    pub idle_timeout: Duration,
    /// How long a clip may wait for a job slot.
    pub queue_timeout: Duration,
    /// How long the server goes on serving after SIGTERM, with `/ready` false, before it stops
    /// taking connections (a load balancer's time to take it out of rotation).
    pub drain: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_body_bytes: 64 << 20,
            max_clip_s: 600.0,
            max_jobs: std::thread::available_parallelism().map_or(2, |n| n.get() * 2),
            max_sessions: 64,
            max_connections: 1024,
            request_timeout: Duration::from_secs(120),
            header_timeout: Duration::from_secs(10),
            body_timeout: Duration::from_secs(60),
            idle_timeout: Duration::from_secs(30),
            queue_timeout: Duration::from_secs(30),
            drain: Duration::ZERO,
        }
    }
}

/// A limit that cannot be used, named as the field of [`Limits`].
#[derive(Debug, thiserror::Error)]
#[error("{setting} {problem}")]
pub struct LimitsError {
    pub setting: &'static str,
    pub problem: String,
}

/// Longest clip a server may be set to take: a day of audio (5.5 GB at 16 kHz).
pub const MAX_CLIP_S_LIMIT: f64 = 86_400.0;

impl Limits {
    /// Check that every limit can be used: counts of at least 1, finite positive clip lengths,
    /// timeouts from 1 ms to a day.
    pub fn validate(&self) -> Result<(), LimitsError> {
        let bad = |setting, problem: String| Err(LimitsError { setting, problem });
        for (setting, n) in [
            ("max_body_bytes", self.max_body_bytes),
            ("max_jobs", self.max_jobs),
            ("max_sessions", self.max_sessions),
            ("max_connections", self.max_connections),
        ] {
            if n == 0 {
                return bad(setting, "must be at least 1".into());
            }
        }
        if !(self.max_clip_s > 0.0 && self.max_clip_s <= MAX_CLIP_S_LIMIT) {
            return bad(
                "max_clip_s",
                format!(
                    "must be a number of seconds above 0 and at most {MAX_CLIP_S_LIMIT}, got {}",
                    self.max_clip_s
                ),
            );
        }
        let day = Duration::from_secs(86_400);
        if self.drain > day {
            return bad(
                "drain",
                format!("must be at most a day, got {} s", self.drain.as_secs_f64()),
            );
        }
        for (setting, d) in [
            ("request_timeout", self.request_timeout),
            ("header_timeout", self.header_timeout),
            ("body_timeout", self.body_timeout),
            ("idle_timeout", self.idle_timeout),
            ("queue_timeout", self.queue_timeout),
        ] {
            if d < Duration::from_millis(1) || d > day {
                return bad(
                    setting,
                    format!("must be from 1 ms to a day, got {} s", d.as_secs_f64()),
                );
            }
        }
        Ok(())
    }
}

/// How many live sessions the engine can keep in real time on this machine.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Capacity {
    /// Cores one real-time session keeps busy (CPU seconds per second of audio), as measured.
    pub session_cost: f64,
    /// Sessions admitted at once: those that fit in three quarters of the cores, at least 1 and at
    /// most [`Limits::max_sessions`].
    pub sessions: usize,
}

/// Share of the cores that live sessions may take; the rest is left for the clips and for bursts.
const LIVE_SHARE: f64 = 0.75;

impl Capacity {
    /// Measure `engine`'s live stream on a few seconds of synthetic speech-band audio (the least CPU
    /// time of two runs, so that a moment of contention does not halve the capacity).
    pub fn measure(engine: &dyn Engine, max_sessions: usize) -> Capacity {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let session_cost = (0..2)
            .filter_map(|_| live::stream_cost(engine))
            .fold(f64::INFINITY, f64::min);
        let fit = (cores as f64 * LIVE_SHARE / session_cost).floor();
        // An engine that cannot stream, or a cost too small to measure, leaves max_sessions.
        let sessions = if fit.is_finite() {
            (fit as usize).clamp(1, max_sessions)
        } else {
            max_sessions
        };
        Capacity {
            session_cost: if session_cost.is_finite() {
                session_cost
            } else {
                0.0
            },
            sessions,
        }
    }
}

/// What the handlers share.
pub(crate) struct AppState {
    engine: Box<dyn Engine + Send + Sync>,
    limits: Limits,
    capacity: Capacity,
    jobs: Arc<Semaphore>,
    sessions: Arc<Semaphore>,
    metrics: Arc<metrics::Metrics>,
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
    #[error("invalid limit: {0}")]
    Limits(#[from] LimitsError),
    #[error("cannot load the engine: {0}")]
    Load(String),
}

/// The service's routes over an engine, with the live capacity measured here. Served with
/// [`serve_listener`] (or [`serve`]), every limit holds; another server loses the header limits
/// and the JSON bodies of errors found while reading request heads.
pub fn router(engine: Box<dyn Engine + Send + Sync>, limits: Limits) -> Router {
    let capacity = Capacity::measure(engine.as_ref(), limits.max_sessions);
    router_with(
        engine,
        limits,
        capacity,
        &Arc::new(monitor::Shared::new(Stage::Ready)),
    )
}

fn router_with(
    engine: Box<dyn Engine + Send + Sync>,
    limits: Limits,
    capacity: Capacity,
    shared: &Arc<monitor::Shared>,
) -> Router {
    let state = Arc::new(AppState {
        jobs: Arc::new(Semaphore::new(limits.max_jobs)),
        sessions: Arc::new(Semaphore::new(capacity.sessions)),
        engine,
        limits: limits.clone(),
        capacity,
        metrics: Arc::clone(&shared.metrics),
    });
    shared.loaded(&state);
    let app = Router::new()
        .route("/version", get(http::version))
        .route("/v1/animate", post(http::animate))
        .route("/v1/stream", get(live::upgrade))
        .fallback(http::not_found)
        .with_state(state)
        .merge(monitor::routes(Arc::clone(shared)))
        .layer(TimeoutLayer::with_status_code(
            axum::http::StatusCode::REQUEST_TIMEOUT,
            limits.request_timeout,
        ));
    observed(app, shared)
}

/// What a server answers while its engine loads: the monitors' routes, and 503 for the rest.
fn loading_router(shared: &Arc<monitor::Shared>) -> Router {
    let app = Router::new()
        .fallback(http::loading)
        .merge(monitor::routes(Arc::clone(shared)));
    observed(app, shared)
}

/// Every answer in JSON, counted and timed.
fn observed(app: Router, shared: &monitor::Shared) -> Router {
    app.layer(axum::middleware::map_response(http::json_errors))
        .layer(axum::middleware::from_fn_with_state(
            Arc::clone(&shared.metrics),
            monitor::observe,
        ))
}

/// The weights-free engine, the service's default.
pub fn default_engine() -> Box<dyn Engine + Send + Sync> {
    Box::new(AcousticEngine::default())
}

/// Bind `addr` and serve until Ctrl-C or SIGTERM; `ready` is called with the bound address (useful
/// with port 0) and the live capacity.
pub async fn serve(
    addr: SocketAddr,
    engine: Box<dyn Engine + Send + Sync>,
    limits: Limits,
    ready: impl FnOnce(SocketAddr, Capacity),
) -> Result<(), ServeError> {
    serve_loading(addr, limits, move || Ok(engine), ready).await
}

/// Bind `addr` at once, make the engine with `load` on a blocking thread, and serve until Ctrl-C or
/// SIGTERM. While `load` runs, `/health` answers 200, `/ready` 503 and the work routes 503; `ready`
/// is called with the bound address and the live capacity once the engine serves. A `load` that
/// fails stops the server with [`ServeError::Load`].
pub async fn serve_loading<L>(
    addr: SocketAddr,
    limits: Limits,
    load: L,
    ready: impl FnOnce(SocketAddr, Capacity),
) -> Result<(), ServeError>
where
    L: FnOnce() -> Result<Box<dyn Engine + Send + Sync>, String> + Send + 'static,
{
    limits.validate()?;
    let listener = TcpListener::bind(addr)
        .await
        .map_err(|source| ServeError::Bind { addr, source })?;
    let local = listener.local_addr().map_err(ServeError::Run)?;
    run(
        listener,
        limits,
        load,
        move |capacity| ready(local, capacity),
        shutdown_signal(),
    )
    .await
}

/// Serve on a bound listener until `shutdown` completes, with every limit of [`Limits`]. The live
/// capacity is measured before the first connection is taken, so the service is ready from it on.
pub async fn serve_listener(
    listener: TcpListener,
    engine: Box<dyn Engine + Send + Sync>,
    limits: Limits,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), ServeError> {
    limits.validate()?;
    let shared = Arc::new(monitor::Shared::new(Stage::Ready));
    let capacity = Capacity::measure(engine.as_ref(), limits.max_sessions);
    let (_routers, router) = watch::channel(router_with(engine, limits.clone(), capacity, &shared));
    conn::serve(listener, router, limits, &shared.metrics, shutdown).await;
    Ok(())
}

/// [`serve_loading`] on a bound listener, until `shutdown` completes (then at once, with no
/// [`Limits::drain`]): `ready` is called with the live capacity once the engine serves.
pub async fn serve_listener_loading<L>(
    listener: TcpListener,
    limits: Limits,
    load: L,
    ready: impl FnOnce(Capacity),
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), ServeError>
where
    L: FnOnce() -> Result<Box<dyn Engine + Send + Sync>, String> + Send + 'static,
{
    limits.validate()?;
    let stop = async {
        shutdown.await;
        Signal::Interrupt
    };
    run(listener, limits, load, ready, stop).await
}

/// Answer the monitors at once, load the engine, then serve it until `stop`: `/ready` turns false
/// at the signal, and after SIGTERM the server goes on for [`Limits::drain`] before it stops taking
/// connections.
async fn run<L>(
    listener: TcpListener,
    limits: Limits,
    load: L,
    ready: impl FnOnce(Capacity),
    stop: impl std::future::Future<Output = Signal>,
) -> Result<(), ServeError>
where
    L: FnOnce() -> Result<Box<dyn Engine + Send + Sync>, String> + Send + 'static,
{
    let shared = Arc::new(monitor::Shared::new(Stage::Loading));
    let (routers, router) = watch::channel(loading_router(&shared));
    let max_sessions = limits.max_sessions;
    let loader = tokio::task::spawn_blocking(move || {
        let engine = load()?;
        let capacity = Capacity::measure(engine.as_ref(), max_sessions);
        Ok::<_, String>((engine, capacity))
    });
    let startup = async {
        let (engine, capacity) = loader
            .await
            .map_err(|_| "the loading thread stopped".to_string())??;
        let _ = routers.send(router_with(engine, limits.clone(), capacity, &shared));
        shared.set_stage(Stage::Ready);
        ready(capacity);
        std::future::pending::<Result<(), String>>().await
    };
    let mut load_error = None;
    let shutdown = async {
        tokio::select! {
            signal = stop => {
                shared.set_stage(Stage::Draining);
                if signal == Signal::Terminate {
                    tokio::time::sleep(limits.drain).await;
                }
            }
            Err(e) = startup => load_error = Some(e),
        }
    };
    conn::serve(listener, router, limits.clone(), &shared.metrics, shutdown).await;
    match load_error {
        Some(e) => Err(ServeError::Load(e)),
        None => Ok(()),
    }
}

/// The signal that stopped the server.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Signal {
    Interrupt,
    Terminate,
}

async fn shutdown_signal() -> Signal {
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
        () = ctrl_c => Signal::Interrupt,
        () = terminate => Signal::Terminate,
    }
}
