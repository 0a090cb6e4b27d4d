//! The HTTP endpoints: health, version and whole-clip animation.

use std::sync::Arc;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use emoface::formats::{self, Format};
use emoface::post::PostSettings;
use emoface::{EmotionLevel, EmotionTrack};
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

pub(crate) async fn health() -> Json<serde_json::Value> {
    Json(json!({ "status": "ok" }))
}

pub(crate) async fn version(State(state): State<Arc<AppState>>) -> Json<serde_json::Value> {
    Json(json!({
        "name": "emoface",
        "version": env!("CARGO_PKG_VERSION"),
        "engine": state.engine.name(),
        "fps": emoface::FPS,
        "controls": emoface::CONTROL_COUNT,
    }))
}

pub(crate) async fn not_found() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no such endpoint; see /health, /version, /v1/animate, /v1/stream",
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

/// The emotion track a query or control message asks for.
pub(crate) fn emotion_track(
    emotion: Option<&str>,
    timeline: Option<&str>,
    transition: Option<f64>,
) -> Result<EmotionTrack, ApiError> {
    let bad = |e: emoface::emotion::EmotionError| ApiError::bad_request(e.to_string());
    let track = match (emotion, timeline) {
        (Some(_), Some(_)) => {
            return Err(ApiError::bad_request(
                "give either emotion or timeline, not both",
            ));
        }
        (_, Some(t)) => EmotionTrack::parse_timeline(t).map_err(bad)?,
        (e, None) => EmotionTrack::constant(
            e.unwrap_or("neutral")
                .parse::<EmotionLevel>()
                .map_err(bad)?,
        ),
    };
    match transition {
        Some(t) => track.with_transition(t).map_err(bad),
        None => Ok(track),
    }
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

/// `POST /v1/animate`: the body is an audio or video file in any format `emoface::audio::decode`
/// reads (WAV, AIFF, CAF, FLAC, MP1/MP2/MP3, Ogg Vorbis/Opus, MP4/M4A/MOV, MKV/WebM).
pub(crate) async fn animate(
    State(state): State<Arc<AppState>>,
    query: Result<Query<AnimateQuery>, axum::extract::rejection::QueryRejection>,
    body: Bytes,
) -> Result<Response, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let emotion = emotion_track(q.emotion.as_deref(), q.timeline.as_deref(), q.transition)?;
    let (format, content_type) = format_of(q.format.as_deref())?;
    let post = post_settings(q.seed, q.smooth, q.blink, q.gaze);
    if body.is_empty() {
        return Err(ApiError::bad_request(
            "the request body is empty: send an audio file",
        ));
    }
    let permit = tokio::time::timeout(state.limits.queue_timeout, state.jobs.acquire())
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
    let worker = Arc::clone(&state);
    let text = tokio::task::spawn_blocking(move || -> Result<String, ApiError> {
        let speech = emoface::audio::decode(body.to_vec(), None)
            .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()))?;
        if speech.duration_s() > worker.limits.max_clip_s {
            return Err(ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!(
                    "the clip is {:.0} s long; the limit is {:.0} s",
                    speech.duration_s(),
                    worker.limits.max_clip_s
                ),
            ));
        }
        let mut anim = worker
            .engine
            .animate(&speech, &emotion)
            .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
        emoface::post::apply(&mut anim, &post).map_err(|e| ApiError::bad_request(e.to_string()))?;
        Ok(formats::to_string(&anim, format))
    })
    .await
    .map_err(|_| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "the animation job failed",
        )
    })??;
    drop(permit);
    Ok(([(header::CONTENT_TYPE, content_type)], text).into_response())
}
