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
//! - Only audio is activity: pings, empty messages and controls do not keep a session open past the
//!   idle timeout. A message may hold at most [`MAX_MESSAGE_BYTES`].
//! - The server ends every session with a close handshake: it sends its close frame after the last
//!   message and reads on (discarding) until the client's close, so that nothing the client still
//!   sends makes the connection reset under the last frames.

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::Extension;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade, close_code};
use axum::extract::{Query, State};
use axum::http::StatusCode;
use axum::response::Response;
use emoface::EmotionLevel;
use emoface::audio::pcm::{PcmDecoder, PcmEncoding};
use emoface::live::stream::LiveStream;
use serde::Deserialize;
use serde_json::json;
use tokio::sync::watch;

use crate::AppState;
use crate::conn::OpenConnection;
use crate::http::{ApiError, emotion_track, post_settings};

/// Largest WebSocket message: 1 MiB is 5 s of 48 kHz f32 audio, far more than a chunk needs.
pub const MAX_MESSAGE_BYTES: usize = 1 << 20;

/// How long the server waits for the client's close frame after sending its own.
pub(crate) const CLOSE_WAIT: Duration = Duration::from_secs(5);

/// Emotion changes a session may make: a few, plus ten per second of audio, so that a client cannot
/// grow a session's emotion track without bound.
fn max_emotion_changes(seconds: f64) -> usize {
    16 + (seconds * 10.0) as usize
}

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

/// How a session's binary messages are to be read.
struct Audio {
    decoder: PcmDecoder,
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
    Extension(open): Extension<Arc<OpenConnection>>,
    query: Result<Query<StreamQuery>, axum::extract::rejection::QueryRejection>,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let emotion = emotion_track(q.emotion.as_deref(), None, q.transition)?;
    let encoding = match q.encoding.as_deref().unwrap_or("s16") {
        "s16" => PcmEncoding::S16,
        "f32" => PcmEncoding::F32,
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
    let permit = Arc::clone(&state.sessions)
        .try_acquire_owned()
        .map_err(|_| {
            ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                format!(
                    "all {} live sessions this server can compute in real time are taken; try again later",
                    state.capacity.sessions
                ),
            )
        })?;
    let ws = ws
        .max_message_size(MAX_MESSAGE_BYTES)
        .max_frame_size(MAX_MESSAGE_BYTES);
    Ok(ws.on_upgrade(move |socket| async move {
        session(
            socket,
            state,
            emotion,
            post,
            Audio {
                decoder: PcmDecoder::new(encoding),
                resampler,
            },
            open.stopping.clone(),
        )
        .await;
        drop((permit, open));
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
    stopping: watch::Receiver<bool>,
) {
    let began = Instant::now();
    let result = run_session(&mut socket, &state, emotion, &post, audio, stopping).await;
    let (code, end) = match result {
        Ok(Ended::Client) => (close_code::NORMAL, "client"),
        Ok(Ended::Shutdown) => (close_code::AWAY, "shutdown"),
        Err(message) => {
            let _ = send_json(&mut socket, json!({ "type": "error", "error": message })).await;
            (close_code::POLICY, "error")
        }
    };
    close(socket, code).await;
    state.metrics.session_ended(end, began.elapsed());
}

/// The close handshake: our close frame, then whatever the client still sends, read and dropped,
/// until its close (or [`CLOSE_WAIT`]).
async fn close(mut socket: WebSocket, code: u16) {
    let frame = CloseFrame {
        code,
        reason: "".into(),
    };
    if socket.send(Message::Close(Some(frame))).await.is_err() {
        return;
    }
    let drain = async {
        while let Some(Ok(m)) = socket.recv().await {
            if matches!(m, Message::Close(_)) {
                break;
            }
        }
    };
    let _ = tokio::time::timeout(CLOSE_WAIT, drain).await;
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

/// Why a session ended without an error.
enum Ended {
    /// The client sent `end`, its close, or went away.
    Client,
    /// The server stopped taking connections: the session got its last frames, then `end`.
    Shutdown,
}

async fn run_session(
    socket: &mut WebSocket,
    state: &AppState,
    emotion: emoface::EmotionTrack,
    post: &emoface::post::PostSettings,
    audio: Audio,
    mut stopping: watch::Receiver<bool>,
) -> Result<Ended, String> {
    let Audio {
        mut decoder,
        resampler,
    } = audio;
    let rate = resampler.rate();
    let mut live = LiveStream::new(state.engine.as_ref(), emotion, post)
        .map_err(|e| e.to_string())?
        .with_resampler(resampler);
    let ready = json!({
        "type": "ready",
        "fps": emoface::FPS,
        "sample_rate": rate,
        "controls": emoface::CONTROL_COUNT,
        "latency_s": live.latency_s(),
    });
    if !send_json(socket, ready).await {
        return Ok(Ended::Client);
    }
    let max_samples = (state.limits.max_clip_s * f64::from(rate)) as usize;
    let (mut received, mut sent, mut changes) = (0usize, 0usize, 0usize);
    let idle = state.limits.idle_timeout;
    let mut last_audio = Instant::now();
    loop {
        let deadline = tokio::time::Instant::from_std(last_audio + idle);
        let next = tokio::select! {
            r = tokio::time::timeout_at(deadline, socket.recv()) => r,
            () = async {
                // The guard wait_for returns must not live across an await (it is not Send).
                let _ = stopping.wait_for(|s| *s).await;
            } => {
                let last = blocking(|| live.finish()).map_err(|e| e.to_string())?;
                end(socket, sent, &last, Some("the server is shutting down")).await?;
                return Ok(Ended::Shutdown);
            }
        };
        let message = match next {
            Err(_) => {
                return Err(format!("no audio for {} s; closing", idle.as_secs_f64()));
            }
            Ok(None) | Ok(Some(Err(_))) => return Ok(Ended::Client),
            Ok(Some(Ok(m))) => m,
        };
        let frames = match message {
            Message::Binary(bytes) => {
                let samples = decoder.push(&bytes);
                if samples.is_empty() {
                    continue;
                }
                last_audio = Instant::now();
                received += samples.len();
                state
                    .metrics
                    .audio("stream", samples.len() as f64 / f64::from(rate));
                if received > max_samples {
                    return Err(format!(
                        "the stream is longer than the limit of {} s",
                        state.limits.max_clip_s
                    ));
                }
                blocking(|| live.push(&samples)).map_err(|e| e.to_string())?
            }
            Message::Text(text) => match serde_json::from_str::<Control>(&text) {
                Ok(Control::Emotion { emotion }) => {
                    changes += 1;
                    if changes > max_emotion_changes(received as f64 / f64::from(rate)) {
                        return Err(
                            "too many emotion changes for the audio sent so far".to_string()
                        );
                    }
                    let level = emotion.parse::<EmotionLevel>().map_err(|e| e.to_string())?;
                    live.change_emotion(level).map_err(|e| e.to_string())?;
                    continue;
                }
                Ok(Control::End) => {
                    let last = blocking(|| live.finish()).map_err(|e| e.to_string())?;
                    end(socket, sent, &last, None).await?;
                    return Ok(Ended::Client);
                }
                Err(e) => return Err(format!("bad control message: {e}")),
            },
            Message::Close(_) => return Ok(Ended::Client),
            Message::Ping(_) | Message::Pong(_) => continue,
        };
        if !frames.is_empty() {
            let n = frames.len();
            if !send_frames(socket, sent, &frames).await? {
                return Ok(Ended::Client);
            }
            sent += n;
        }
    }
}

/// A session's last frames, then `{"type":"end","frames":T}` (with the reason when the server
/// ends it).
async fn end(
    socket: &mut WebSocket,
    sent: usize,
    last: &[emoface::Frame],
    reason: Option<&str>,
) -> Result<(), String> {
    if !last.is_empty() && !send_frames(socket, sent, last).await? {
        return Ok(());
    }
    let mut message = json!({ "type": "end", "frames": sent + last.len() });
    if let Some(reason) = reason {
        message["reason"] = reason.into();
    }
    send_json(socket, message).await;
    Ok(())
}

/// Send frames, checked: a NaN or infinite value ends the session with an error instead.
async fn send_frames(
    socket: &mut WebSocket,
    first: usize,
    frames: &[emoface::Frame],
) -> Result<bool, String> {
    emoface::animation::check_finite(frames, first).map_err(|e| format!("internal error: {e}"))?;
    Ok(send_json(socket, frames_message(first, frames)).await)
}

/// CPU seconds the engine's live stream takes per second of audio, over a few seconds of
/// synthetic speech-band audio in 20 ms chunks; `None` for an engine that cannot stream.
pub(crate) fn stream_cost(engine: &dyn emoface::engine::Engine) -> Option<f64> {
    const SECONDS: usize = 2;
    let rate = emoface::audio::SAMPLE_RATE as usize;
    // Harmonics of a 140 Hz voice, swelling and fading at a syllable rate, with a little noise: a
    // signal the engines treat as speech throughout.
    let mut noise = 0x9e37_79b9u32;
    let samples: Vec<f32> = (0..SECONDS * rate)
        .map(|i| {
            let t = i as f32 / rate as f32;
            let voice: f32 = (1..=8)
                .map(|h| (std::f32::consts::TAU * 140.0 * h as f32 * t).sin() / h as f32)
                .sum();
            noise = noise.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let hiss = (noise >> 8) as f32 / (1u32 << 24) as f32 - 0.5;
            let envelope = 0.5 + 0.5 * (std::f32::consts::TAU * 4.0 * t).sin();
            0.2 * envelope * voice + 0.01 * hiss
        })
        .collect();
    let settings = emoface::post::PostSettings::default();
    let mut live = LiveStream::new(engine, emoface::Emotion::Neutral.into(), &settings).ok()?;
    let start = cpu_seconds()?;
    for chunk in samples.chunks(rate / 50) {
        live.push(chunk).ok()?;
    }
    live.finish().ok()?;
    Some((cpu_seconds()? - start) / SECONDS as f64)
}

/// CPU time of this process, all threads, in seconds.
fn cpu_seconds() -> Option<f64> {
    #[cfg(unix)]
    {
        // SAFETY: getrusage writes the struct it is given and reads nothing else.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
            return None;
        }
        let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        Some(seconds(usage.ru_utime) + seconds(usage.ru_stime))
    }
    #[cfg(not(unix))]
    None
}
