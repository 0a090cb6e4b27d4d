//! The live endpoint: a WebSocket that takes audio chunks and control messages and sends frames back
//! as soon as they are final.
//!
//! - Connect to `/v1/stream?emotion=happy&encoding=s16&rate=48000` (also `seed`, `smooth`, `blink`,
//!   `gaze`, `transition`; `encoding` is `s16` (default) or `f32`, little-endian, mono; `rate` the
//!   audio's sample rate, 16000 by default, resampled to 16 kHz as it arrives).
//! - The server greets with `{"type": "ready", "fps": 60, "sample_rate": 48000, "latency_s": ...}`.
//! - Binary messages are audio; text messages are controls: `{"type": "emotion", "emotion": "sad:0.5"}`
//!   fades to a new emotion from the next frame, `{"type": "end"}` flushes the last frames.
//! - The server sends `{"type": "frames", "first": N, "frames": [[174 values], ...]}` and, after `end`,
//!   `{"type": "end", "frames": T}`. A problem is `{"type": "error", "error": "..."}`, then the close.

use std::sync::Arc;

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::StatusCode;
use axum::response::Response;
use emoface::EmotionLevel;
use emoface::stream::LiveStream;
use serde::Deserialize;
use serde_json::json;

use crate::AppState;
use crate::http::{ApiError, emotion_track, post_settings};

/// Query of `GET /v1/stream`.
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub(crate) struct StreamQuery {
    emotion: Option<String>,
    transition: Option<f64>,
    encoding: Option<String>,
    rate: Option<u32>,
    seed: Option<u64>,
    smooth: Option<bool>,
    blink: Option<bool>,
    gaze: Option<bool>,
}

#[derive(Clone, Copy)]
enum Encoding {
    S16,
    F32,
}

/// How a session's binary messages are to be read.
struct Audio {
    encoding: Encoding,
    resampler: emoface::audio::StreamResampler,
}

#[derive(Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
enum Control {
    Emotion { emotion: String },
    End,
}

pub(crate) async fn upgrade(
    State(state): State<Arc<AppState>>,
    query: Result<Query<StreamQuery>, axum::extract::rejection::QueryRejection>,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let emotion = emotion_track(q.emotion.as_deref(), None, q.transition)?;
    let encoding = match q.encoding.as_deref().unwrap_or("s16") {
        "s16" => Encoding::S16,
        "f32" => Encoding::F32,
        other => {
            return Err(ApiError::bad_request(format!(
                "unknown encoding {other:?}: use s16 or f32"
            )));
        }
    };
    let rate = q.rate.unwrap_or(emoface::audio::SAMPLE_RATE);
    // Made here so that a bad rate is a 400 before the upgrade, not an error message after it.
    let resampler = emoface::audio::StreamResampler::new(rate)
        .map_err(|e| ApiError::bad_request(e.to_string()))?;
    let post = post_settings(q.seed, q.smooth, q.blink, q.gaze);
    let permit = state.sessions_handle().try_acquire_owned().map_err(|_| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "too many live sessions; try again later",
        )
    })?;
    Ok(ws.on_upgrade(move |socket| async move {
        session(
            socket,
            state,
            emotion,
            post,
            Audio {
                encoding,
                resampler,
            },
        )
        .await;
        drop(permit);
    }))
}

fn frames_message(first: usize, frames: &[emoface::Frame]) -> serde_json::Value {
    let rows: Vec<&[f32]> = frames.iter().map(|f| f.as_slice()).collect();
    json!({ "type": "frames", "first": first, "frames": rows })
}

async fn send_json(socket: &mut WebSocket, value: serde_json::Value) -> bool {
    socket
        .send(Message::Text(value.to_string().into()))
        .await
        .is_ok()
}

async fn session(
    mut socket: WebSocket,
    state: Arc<AppState>,
    emotion: emoface::EmotionTrack,
    post: emoface::post::PostSettings,
    audio: Audio,
) {
    let result = run_session(&mut socket, &state, emotion, &post, audio).await;
    if let Err(message) = result {
        let _ = send_json(&mut socket, json!({ "type": "error", "error": message })).await;
    }
    let _ = socket.send(Message::Close(None)).await;
}

/// Decode little-endian PCM, keeping a partial sample for the next message.
fn decode(encoding: Encoding, pending: &mut Vec<u8>, bytes: &[u8]) -> Result<Vec<f32>, String> {
    pending.extend_from_slice(bytes);
    let width = match encoding {
        Encoding::S16 => 2,
        Encoding::F32 => 4,
    };
    let whole = pending.len() / width * width;
    let samples: Vec<f32> = pending[..whole]
        .chunks_exact(width)
        .map(|b| match encoding {
            Encoding::S16 => f32::from(i16::from_le_bytes([b[0], b[1]])) / 32768.0,
            Encoding::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
        })
        .collect();
    pending.drain(..whole);
    if let Some(i) = samples.iter().position(|s| !s.is_finite()) {
        return Err(format!(
            "sample {i} of the last chunk is not a finite number"
        ));
    }
    Ok(samples)
}

/// Engine work inside a session: the neural engine computes for tens of milliseconds a hop, so
/// on a multi-threaded runtime the worker hands its other tasks on while it does.
fn blocking<T>(work: impl FnOnce() -> T) -> T {
    use tokio::runtime::{Handle, RuntimeFlavor};
    if Handle::current().runtime_flavor() == RuntimeFlavor::MultiThread {
        tokio::task::block_in_place(work)
    } else {
        work()
    }
}

async fn run_session(
    socket: &mut WebSocket,
    state: &AppState,
    emotion: emoface::EmotionTrack,
    post: &emoface::post::PostSettings,
    audio: Audio,
) -> Result<(), String> {
    let rate = audio.resampler.rate();
    let mut live = LiveStream::new(state.engine.as_ref(), emotion, post)
        .map_err(|e| e.to_string())?
        .with_resampler(audio.resampler);
    let ready = json!({
        "type": "ready",
        "fps": emoface::FPS,
        "sample_rate": rate,
        "controls": emoface::CONTROL_COUNT,
        "latency_s": live.latency_s(),
    });
    if !send_json(socket, ready).await {
        return Ok(());
    }
    let max_samples = (state.limits.max_clip_s * f64::from(rate)) as usize;
    let (mut pending, mut received, mut sent) = (Vec::new(), 0usize, 0usize);
    loop {
        let message = match tokio::time::timeout(state.limits.idle_timeout, socket.recv()).await {
            Err(_) => {
                return Err(format!(
                    "no message for {} s; closing",
                    state.limits.idle_timeout.as_secs()
                ));
            }
            Ok(None) | Ok(Some(Err(_))) => return Ok(()),
            Ok(Some(Ok(m))) => m,
        };
        let frames = match message {
            Message::Binary(bytes) => {
                let samples = decode(audio.encoding, &mut pending, &bytes)?;
                received += samples.len();
                if received > max_samples {
                    return Err(format!(
                        "the stream is longer than the limit of {:.0} s",
                        state.limits.max_clip_s
                    ));
                }
                blocking(|| live.push(&samples)).map_err(|e| e.to_string())?
            }
            Message::Text(text) => match serde_json::from_str::<Control>(&text) {
                Ok(Control::Emotion { emotion }) => {
                    let level = emotion.parse::<EmotionLevel>().map_err(|e| e.to_string())?;
                    live.change_emotion(level).map_err(|e| e.to_string())?;
                    continue;
                }
                Ok(Control::End) => {
                    let last = blocking(|| live.finish()).map_err(|e| e.to_string())?;
                    let n = last.len();
                    if n > 0 && !send_json(socket, frames_message(sent, &last)).await {
                        return Ok(());
                    }
                    send_json(socket, json!({ "type": "end", "frames": sent + n })).await;
                    return Ok(());
                }
                Err(e) => return Err(format!("bad control message: {e}")),
            },
            Message::Close(_) => return Ok(()),
            Message::Ping(_) | Message::Pong(_) => continue,
        };
        if !frames.is_empty() {
            let n = frames.len();
            if !send_json(socket, frames_message(sent, &frames)).await {
                return Ok(());
            }
            sent += n;
        }
    }
}
