//! What monitors ask: `/health` (liveness: the process answers), `/ready` (readiness: it takes
//! work) and `/metrics` (Prometheus). These answer from the moment the server listens, while its
//! engine is still loading, and until it stops.

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde_json::json;

use crate::AppState;
use crate::metrics::{Metrics, UNROUTED};

/// Where a server stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Its engine is being made (a checkpoint read, the live capacity measured).
    Loading,
    /// It takes work.
    Ready,
    /// It was asked to stop: it finishes what it holds and may still answer, but asks for no more.
    Draining,
}

impl Stage {
    fn name(self) -> &'static str {
        match self {
            Stage::Loading => "loading",
            Stage::Ready => "ready",
            Stage::Draining => "draining",
        }
    }
}

/// What every router of one server shares, from before its engine is loaded until it stops.
pub(crate) struct Shared {
    pub(crate) metrics: Arc<Metrics>,
    stage: AtomicU8,
    /// The loaded service, for the gauges of what it holds.
    app: OnceLock<Arc<AppState>>,
}

impl Shared {
    pub(crate) fn new(stage: Stage) -> Shared {
        let shared = Shared {
            metrics: Arc::new(Metrics::new()),
            stage: AtomicU8::new(stage as u8),
            app: OnceLock::new(),
        };
        shared.set_stage(stage);
        shared
    }

    pub(crate) fn stage(&self) -> Stage {
        match self.stage.load(Ordering::Acquire) {
            0 => Stage::Loading,
            1 => Stage::Ready,
            _ => Stage::Draining,
        }
    }

    pub(crate) fn set_stage(&self, stage: Stage) {
        self.stage.store(stage as u8, Ordering::Release);
        self.metrics.set_ready(stage == Stage::Ready);
    }

    /// Record the loaded service: its engine and limits go into the metrics.
    pub(crate) fn loaded(&self, app: &Arc<AppState>) {
        self.metrics.set_engine(
            app.engine.name(),
            app.limits.max_jobs,
            app.capacity.sessions,
        );
        let _ = self.app.set(Arc::clone(app));
    }
}

/// `/health`, `/ready` and `/metrics`.
pub(crate) fn routes(shared: Arc<Shared>) -> Router {
    Router::new()
        .route("/health", get(health))
        .route("/ready", get(ready))
        .route("/metrics", get(metrics))
        .with_state(shared)
}

async fn health() -> Json<serde_json::Value> {
    Json(json!({ "status": "ok" }))
}

async fn ready(State(shared): State<Arc<Shared>>) -> Response {
    let stage = shared.stage();
    let status = if stage == Stage::Ready {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    let body = json!({ "ready": stage == Stage::Ready, "stage": stage.name() });
    (status, Json(body)).into_response()
}

async fn metrics(State(shared): State<Arc<Shared>>) -> Response {
    if let Some(app) = shared.app.get() {
        let in_use = |limit: usize, free: usize| limit.saturating_sub(free) as i64;
        let m = &shared.metrics;
        m.jobs_in_use
            .set(in_use(app.limits.max_jobs, app.jobs.available_permits()));
        m.sessions_in_use.set(in_use(
            app.capacity.sessions,
            app.sessions.available_permits(),
        ));
    }
    (
        [(header::CONTENT_TYPE, prometheus::TEXT_FORMAT)],
        shared.metrics.render(),
    )
        .into_response()
}

/// Middleware: count each request by its route's pattern and its answer's status, and time it.
pub(crate) async fn observe(
    State(metrics): State<Arc<Metrics>>,
    matched: Option<MatchedPath>,
    request: Request,
    next: Next,
) -> Response {
    let route = matched.map_or_else(|| UNROUTED.to_string(), |m| m.as_str().to_string());
    let start = Instant::now();
    let response = next.run(request).await;
    metrics.request(&route, response.status().as_u16(), start.elapsed());
    response
}
