//! The HTTP endpoints: version and whole-clip animation.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use axum::Json;
use axum::body::{Body, Bytes};
use axum::extract::{Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use emoface::EmotionTrack;
use emoface::audio::{AudioError, DecodeLimits};
use emoface::emotion::DEFAULT_TRANSITION_S;
use emoface::formats::{self, Format};
use emoface::pipeline::{self, EmotionSpec};
use emoface::post::PostSettings;
use http_body_util::BodyExt;
use serde::Deserialize;
use serde_json::json;

use crate::AppState;

/// A failed request: its status and a JSON body `{"error": message}`.
pub(crate) struct ApiError {
    status: StatusCode,
    message: String,
}

impl ApiError {
    pub(crate) fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }

    pub(crate) fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, message)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(json!({ "error": self.message }))).into_response()
    }
}

pub(crate) async fn version(State(state): State<Arc<AppState>>) -> Json<serde_json::Value> {
    Json(json!({
        "name": "emoface",
        "version": env!("CARGO_PKG_VERSION"),
        "engine": state.engine.name(),
        "fps": emoface::FPS,
        "controls": emoface::CONTROL_COUNT,
        "live_sessions": state.capacity.sessions,
        "session_cost": state.capacity.session_cost,
    }))
}

pub(crate) async fn not_found() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no such endpoint; see /health, /ready, /metrics, /version, /v1/animate, /v1/stream",
    )
}

/// Every route but the monitors' while the engine loads.
pub(crate) async fn loading() -> ApiError {
    ApiError::new(
        StatusCode::SERVICE_UNAVAILABLE,
        "the engine is still loading; try again shortly",
    )
}

/// Query of `POST /v1/animate`.
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub(crate) struct AnimateQuery {
    /// `happy`, `3`, `happy:0.6`.
    emotion: Option<String>,
    /// `0:neutral,1.5:happy:0.8`.
    timeline: Option<String>,
    /// Fade between timeline keys, seconds.
    transition: Option<f64>,
    /// `txt` (reference), `csv` or `json` (default).
    format: Option<String>,
    seed: Option<u64>,
    smooth: Option<bool>,
    blink: Option<bool>,
    gaze: Option<bool>,
}

/// The emotion track a query asks for.
pub(crate) fn emotion_track(
    emotion: Option<&str>,
    timeline: Option<&str>,
    transition: Option<f64>,
) -> Result<EmotionTrack, ApiError> {
    EmotionSpec::from_fields(emotion, timeline)
        .and_then(|spec| spec.track(transition.unwrap_or(DEFAULT_TRANSITION_S)))
        .map_err(|e| ApiError::bad_request(e.to_string()))
}

/// Post-processing switches of a query or session.
pub(crate) fn post_settings(
    seed: Option<u64>,
    smooth: Option<bool>,
    blink: Option<bool>,
    gaze: Option<bool>,
) -> PostSettings {
    let mut s = PostSettings::default();
    if let Some(seed) = seed {
        s.seed = seed;
    }
    if smooth == Some(false) {
        s.smooth = None;
    }
    if blink == Some(false) {
        s.blink = None;
    }
    if gaze == Some(false) {
        s.gaze = None;
    }
    s
}

fn format_of(name: Option<&str>) -> Result<(Format, &'static str), ApiError> {
    match name.unwrap_or("json") {
        "txt" | "reference" => Ok((Format::Reference, "text/plain; charset=utf-8")),
        "csv" => Ok((Format::Csv, "text/csv; charset=utf-8")),
        "json" => Ok((Format::Json, "application/json")),
        other => Err(ApiError::bad_request(format!(
            "unknown format {other:?}: use txt, csv or json"
        ))),
    }
}

/// Every error answer carries `{"error": message}`: those the handlers make already do; this gives
/// the others (a wrong method, the request timeout, a rejected upgrade) theirs.
pub(crate) async fn json_errors(response: Response) -> Response {
    let status = response.status();
    let is_json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|t| t.as_bytes().starts_with(b"application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return response;
    }
    let message = match status {
        StatusCode::METHOD_NOT_ALLOWED => {
            "this endpoint does not take that method (POST /v1/animate, GET for the others)".into()
        }
        StatusCode::REQUEST_TIMEOUT => "the request took longer than the time limit".into(),
        other => other
            .canonical_reason()
            .unwrap_or("the request failed")
            .to_lowercase(),
    };
    let mut json = ApiError::new(status, message).into_response();
    // Keep what the answer said besides its body (Allow on a 405, for one).
    for (name, value) in response.headers() {
        if name != header::CONTENT_TYPE && name != header::CONTENT_LENGTH {
            json.headers_mut().insert(name.clone(), value.clone());
        }
    }
    json
}

/// The body size a request declares, refused at once when it is over the limit: before any job
/// slot is taken, and before hyper would send `100 Continue`.
fn declared_length(headers: &HeaderMap, limit: usize) -> Result<Option<u64>, ApiError> {
    let Some(value) = headers.get(header::CONTENT_LENGTH) else {
        return Ok(None);
    };
    let length = value
        .to_str()
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
        .ok_or_else(|| ApiError::bad_request("Content-Length is not a number of bytes"))?;
    if length > limit as u64 {
        return Err(too_large(limit));
    }
    Ok(Some(length))
}

fn too_large(limit: usize) -> ApiError {
    ApiError::new(
        StatusCode::PAYLOAD_TOO_LARGE,
        format!("the request body is larger than the limit of {limit} bytes"),
    )
}

/// Read a body of at most `limit` bytes.
async fn read_body(body: Body, limit: usize) -> Result<Bytes, ApiError> {
    let mut body = body;
    let mut data = Vec::new();
    while let Some(frame) = body.frame().await {
        let frame = frame
            .map_err(|e| ApiError::bad_request(format!("cannot read the request body: {e}")))?;
        if let Ok(chunk) = frame.into_data() {
            if data.len() + chunk.len() > limit {
                return Err(too_large(limit));
            }
            data.extend_from_slice(&chunk);
        }
    }
    Ok(Bytes::from(data))
}

/// Sets its flag when dropped: the request's future is dropped when the request times out or the
/// client goes away, and the work it started stops at its next check.
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// `POST /v1/animate`: the body is an audio or video file in any format `emoface::audio::decode`
/// reads (WAV, AIFF, CAF, FLAC, MP1/MP2/MP3, Ogg Vorbis/Opus, MP4/M4A/MOV, MKV/WebM).
pub(crate) async fn animate(
    State(state): State<Arc<AppState>>,
    query: Result<Query<AnimateQuery>, axum::extract::rejection::QueryRejection>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let emotion = emotion_track(q.emotion.as_deref(), q.timeline.as_deref(), q.transition)?;
    let (format, content_type) = format_of(q.format.as_deref())?;
    let post = post_settings(q.seed, q.smooth, q.blink, q.gaze);
    let limits = &state.limits;
    let empty = || ApiError::bad_request("the request body is empty: send an audio file");
    if declared_length(&headers, limits.max_body_bytes)? == Some(0) {
        return Err(empty());
    }
    // The slot first, then the body: at most max_jobs bodies are held at once.
    let permit = tokio::time::timeout(
        limits.queue_timeout,
        Arc::clone(&state.jobs).acquire_owned(),
    )
    .await
    .map_err(|_| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "the server is busy; try again later",
        )
    })?
    .map_err(|_| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "the server is shutting down",
        )
    })?;
    let body = tokio::time::timeout(limits.body_timeout, read_body(body, limits.max_body_bytes))
        .await
        .map_err(|_| {
            ApiError::new(
                StatusCode::REQUEST_TIMEOUT,
                format!(
                    "the request body did not arrive within {} s",
                    limits.body_timeout.as_secs_f64()
                ),
            )
        })??;
    if body.is_empty() {
        return Err(empty());
    }
    let cancel = Arc::new(AtomicBool::new(false));
    let _cancel_on_drop = CancelOnDrop(Arc::clone(&cancel));
    let worker = Arc::clone(&state);
    let (text, warning) = tokio::task::spawn_blocking(move || {
        // The slot is the work's: it is given back when the work stops, not when the request does.
        let _permit = permit;
        animate_clip(&worker, body, &emotion, &post, format, &cancel)
    })
    .await
    .map_err(|_| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "the animation job failed",
        )
    })??;
    let mut response = ([(header::CONTENT_TYPE, content_type)], text).into_response();
    if let Some(value) = warning.and_then(|w| HeaderValue::from_str(&w).ok()) {
        response.headers_mut().insert(WARNING_HEADER, value);
    }
    Ok(response)
}

/// Header of a response whose clip was cut short (it holds less than its header declares).
pub const WARNING_HEADER: &str = "emoface-warning";

/// Decode, animate, post-process and format a clip, stopping early once `cancel` is set.
fn animate_clip(
    state: &AppState,
    body: Bytes,
    emotion: &EmotionTrack,
    post: &PostSettings,
    format: Format,
    cancel: &Arc<AtomicBool>,
) -> Result<(String, Option<String>), ApiError> {
    let cancelled = || ApiError::new(StatusCode::REQUEST_TIMEOUT, "the request was cancelled");
    let limits = DecodeLimits {
        max_s: state.limits.max_clip_s,
        cancel: Some(Arc::clone(cancel)),
    };
    let speech = emoface::audio::decode_with(body, None, &limits).map_err(|e| match e {
        AudioError::TooLong { limit_s, .. } => ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!("the clip is longer than the limit of {limit_s} s"),
        ),
        AudioError::Cancelled { .. } => cancelled(),
        other => ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, other.to_string()),
    })?;
    if cancel.load(Ordering::Relaxed) {
        return Err(cancelled());
    }
    state.metrics.audio("clip", speech.duration_s());
    let anim =
        pipeline::animate(state.engine.as_ref(), &speech, emotion, post).map_err(|e| match e {
            emoface::Error::Post(e) => ApiError::bad_request(e.to_string()),
            emoface::Error::NonFinite(e) => ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("internal error: {e}"),
            ),
            other => ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, other.to_string()),
        })?;
    if cancel.load(Ordering::Relaxed) {
        return Err(cancelled());
    }
    let warning = speech.truncation().map(|t| t.to_string());
    Ok((formats::to_string(&anim, format), warning))
}
