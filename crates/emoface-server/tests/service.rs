//! The service on loopback: endpoints, the errors bad requests get, and live streams equal to the
//! offline pipeline.

mod common;

use std::path::Path;
use std::time::Duration;

use common::{Socket, call, connect, connect_when_free, speech_bytes, start, start_with};
use emoface::engine::{AcousticEngine, Engine};
use emoface::live::stream::LiveStream;
use emoface::post::{self, PostSettings};
use emoface::{Emotion, EmotionTrack, Rig};
use emoface_server::Limits;
use emoface_server::client::Reply;
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;

/// The neural engine on the tiny random-weight fixture model (emoface-neural's tests).
fn neural_engine() -> emoface_neural::NeuralEngine {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../emoface-neural/tests/fixtures/tiny_a.pth");
    let model = emoface_neural::EmoFace::load(&path).unwrap();
    emoface_neural::NeuralEngine::new(model, emoface_neural::LongAudio::Exact).unwrap()
}

/// The library's live stream on `engine`, fed in chunks of `chunk` at `rate` Hz: what a session
/// must send back.
fn live_frames(
    engine: &dyn Engine,
    samples: &[f32],
    rate: u32,
    emotion: &EmotionTrack,
    settings: &PostSettings,
) -> Vec<Vec<f32>> {
    let mut live = LiveStream::new(engine, emotion.clone(), settings)
        .unwrap()
        .with_input_rate(rate)
        .unwrap();
    let mut frames = live.push(samples).unwrap();
    frames.extend(live.finish().unwrap());
    frames.iter().map(|f| f.to_vec()).collect()
}

/// JSON frames (`[[174 values], ...]`) as rows.
fn rows(v: &serde_json::Value) -> Vec<Vec<f32>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|f| {
            f.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect()
        })
        .collect()
}

fn error_of(reply: &Reply) -> String {
    let v: serde_json::Value = serde_json::from_slice(&reply.body)
        .unwrap_or_else(|_| panic!("not JSON: {}", reply.text()));
    v["error"]
        .as_str()
        .unwrap_or_else(|| panic!("no error field: {v}"))
        .to_string()
}

/// The library's offline pipeline, for comparison.
fn offline(samples: &[f32], emotion: &EmotionTrack, settings: &PostSettings) -> Vec<Vec<f32>> {
    let speech = emoface::audio::Speech::from_samples_16k(samples.to_vec()).unwrap();
    let mut anim = AcousticEngine::default().animate(&speech, emotion).unwrap();
    post::apply(&mut anim, settings).unwrap();
    anim.frames().iter().map(|f| f.to_vec()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_version_answer() {
    let addr = start(Limits::default()).await;
    let r = call(addr, "GET", "/health", vec![]).await;
    assert_eq!(r.status, 200);
    assert_eq!(
        serde_json::from_slice::<serde_json::Value>(&r.body).unwrap()["status"],
        "ok"
    );
    let r = call(addr, "GET", "/version", vec![]).await;
    let v: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
    assert_eq!(v["engine"], "acoustic");
    assert_eq!(v["fps"], 60);
    let r = call(addr, "GET", "/nope", vec![]).await;
    assert_eq!(r.status, 404);
    assert!(error_of(&r).contains("/v1/animate"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_clip_comes_back_as_the_offline_pipeline_animates_it() {
    let addr = start(Limits::default()).await;
    let r = call(
        addr,
        "POST",
        "/v1/animate?emotion=happy:0.7&seed=5&format=json",
        speech_bytes(),
    )
    .await;
    assert_eq!(r.status, 200, "{}", r.text());
    let v: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
    let frames = rows(&v["frames"]);
    let speech = emoface::audio::decode(speech_bytes(), None).unwrap();
    let emotion = EmotionTrack::constant("happy:0.7".parse().unwrap());
    let want = offline(
        speech.samples(),
        &emotion,
        &PostSettings {
            seed: 5,
            ..PostSettings::default()
        },
    );
    assert_eq!(frames, want);
    let r = call(
        addr,
        "POST",
        "/v1/animate?format=txt&blink=false",
        speech_bytes(),
    )
    .await;
    assert_eq!(r.status, 200);
    assert_eq!(r.text().lines().count(), want.len());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_get_4xx_with_a_json_error() {
    let limits = Limits {
        max_body_bytes: 1 << 20,
        max_clip_s: 2.0,
        ..Limits::default()
    };
    let addr = start(limits).await;
    let cases: Vec<(&str, Vec<u8>, u16, &str)> = vec![
        ("/v1/animate", vec![], 400, "empty"),
        (
            "/v1/animate",
            b"not audio at all, just words".to_vec(),
            422,
            "unrecognised",
        ),
        (
            "/v1/animate?emotion=grumpy",
            speech_bytes(),
            400,
            "unknown emotion",
        ),
        (
            "/v1/animate?format=fbx",
            speech_bytes(),
            400,
            "unknown format",
        ),
        ("/v1/animate?colour=red", speech_bytes(), 400, "colour"),
        (
            "/v1/animate?emotion=happy&timeline=0:sad",
            speech_bytes(),
            400,
            "either",
        ),
        ("/v1/animate", vec![0u8; 2 << 20], 413, ""),
        ("/v1/animate", speech_bytes(), 413, "limit of 2 s"),
    ];
    for (path, body, status, needle) in cases {
        let r = call(addr, "POST", path, body).await;
        assert_eq!(r.status, status, "{path}: {}", r.text());
        if !needle.is_empty() {
            assert!(error_of(&r).contains(needle), "{path}: {}", r.text());
        }
    }
    // The server is still up.
    assert_eq!(call(addr, "GET", "/health", vec![]).await.status, 200);
}

async fn next_json(socket: &mut Socket) -> serde_json::Value {
    loop {
        match tokio::time::timeout(Duration::from_secs(20), socket.next())
            .await
            .unwrap()
            .unwrap()
            .unwrap()
        {
            Message::Text(t) => return serde_json::from_str(&t).unwrap(),
            Message::Close(_) => return serde_json::Value::Null,
            _ => continue,
        }
    }
}

/// Stream f32 samples in chunks; collect the frames until the server's `end`.
async fn stream_all(
    socket: &mut Socket,
    samples: &[f32],
    chunk: usize,
    mut between: impl FnMut(usize) -> Option<String>,
) -> Vec<Vec<f32>> {
    let ready = next_json(socket).await;
    assert_eq!(ready["type"], "ready", "{ready}");
    for (i, c) in samples.chunks(chunk).enumerate() {
        if let Some(control) = between(i) {
            socket.send(Message::Text(control.into())).await.unwrap();
        }
        let bytes: Vec<u8> = c.iter().flat_map(|s| s.to_le_bytes()).collect();
        socket.send(Message::Binary(bytes.into())).await.unwrap();
    }
    end_and_receive(socket).await
}

/// The end message, then every frame the session sends until its end.
async fn end_and_receive(socket: &mut Socket) -> Vec<Vec<f32>> {
    socket
        .send(Message::Text(r#"{"type": "end"}"#.into()))
        .await
        .unwrap();
    let mut frames = Vec::new();
    loop {
        let m = next_json(socket).await;
        match m["type"].as_str() {
            Some("frames") => {
                assert_eq!(m["first"].as_u64().unwrap() as usize, frames.len());
                frames.extend(rows(&m["frames"]));
            }
            Some("end") => {
                assert_eq!(m["frames"].as_u64().unwrap() as usize, frames.len());
                return frames;
            }
            _ => panic!("unexpected message {m}"),
        }
    }
}

/// `frames` of a session with `emotion=sad&seed=9` are the offline pipeline's of `samples`.
fn assert_sad_9_offline(frames: &[Vec<f32>], samples: &[f32], what: &str) {
    let want = offline(
        samples,
        &EmotionTrack::from(Emotion::Sad),
        &PostSettings {
            seed: 9,
            ..PostSettings::default()
        },
    );
    assert_eq!(frames.len(), want.len());
    assert!(frames == want, "{what}: live frames differ from offline");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_stream_equals_the_offline_pipeline() {
    let addr = start(Limits::default()).await;
    let samples = emoface::audio::decode(speech_bytes(), None)
        .unwrap()
        .samples()
        .to_vec();
    let mut socket = connect(addr, "emotion=sad&encoding=f32&seed=9").await;
    // 10 ms chunks, as a headset microphone sends them.
    let frames = stream_all(&mut socket, &samples, 160, |_| None).await;
    assert_sad_9_offline(&frames, &samples, "f32");
}

/// The default encoding, 16-bit samples, in messages whose sizes split samples: a sample's two
/// bytes may arrive in two messages.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_default_s16_stream_split_at_odd_bytes_equals_the_offline_pipeline() {
    let addr = start(Limits::default()).await;
    let samples = emoface::audio::decode(speech_bytes(), None)
        .unwrap()
        .samples()
        .to_vec();
    // The committed clip is 16-bit, so its samples are exact in s16.
    let bytes: Vec<u8> = samples
        .iter()
        .flat_map(|&s| ((s * 32768.0) as i16).to_le_bytes())
        .collect();
    let mut socket = connect(addr, "emotion=sad&seed=9").await;
    let ready = next_json(&mut socket).await;
    assert_eq!(ready["type"], "ready", "{ready}");
    let sizes = [1usize, 3, 1, 321, 2, 777, 1001, 5];
    let (mut at, mut k) = (0, 0);
    while at < bytes.len() {
        let end = (at + sizes[k % sizes.len()]).min(bytes.len());
        let part = bytes[at..end].to_vec();
        socket.send(Message::Binary(part.into())).await.unwrap();
        at = end;
        k += 1;
    }
    let frames = end_and_receive(&mut socket).await;
    assert_sad_9_offline(&frames, &samples, "s16");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_emotion_message_changes_the_face_mid_stream() {
    let addr = start(Limits::default()).await;
    let samples = emoface::audio::decode(speech_bytes(), None)
        .unwrap()
        .samples()
        .to_vec();
    let mut socket = connect(addr, "encoding=f32&blink=false&gaze=false").await;
    let frames = stream_all(&mut socket, &samples, 1600, |i| {
        (i == 20).then(|| r#"{"type": "emotion", "emotion": "angry"}"#.to_string())
    })
    .await;
    let brow = Rig::metahuman().column("CTRL_L_brow_down-translateY");
    assert!(frames[60][brow].abs() < 1e-3, "neutral first");
    assert!(
        frames[frames.len() - 1][brow] > 0.5,
        "angry after the message"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn live_sessions_are_limited_and_bad_messages_are_errors() {
    let addr = start(Limits {
        max_sessions: 1,
        ..Limits::default()
    })
    .await;
    let mut first = connect(addr, "").await;
    assert_eq!(next_json(&mut first).await["type"], "ready");
    let second = tokio_tungstenite::connect_async(format!("ws://{addr}/v1/stream")).await;
    match second {
        Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
            assert_eq!(response.status(), 503)
        }
        other => panic!("expected 503, got {other:?}"),
    }
    first
        .send(Message::Text(r#"{"type": "dance"}"#.into()))
        .await
        .unwrap();
    let m = next_json(&mut first).await;
    assert_eq!(m["type"], "error");
    assert!(
        m["error"].as_str().unwrap().contains("bad control message"),
        "{m}"
    );
    // The server closes the session after the error; the close handshake ends it, and the slot
    // comes back once the session has ended: the connection closing is the event waited for.
    // (tungstenite answers the server's close frame while it reads on, to the end of the stream.)
    while let Some(Ok(_)) = first.next().await {}
    drop(first);
    // The slot is released just after the connection closes: a 503 in between is asked again.
    let mut again = connect_when_free(addr, "emotion=happy").await;
    assert_eq!(next_json(&mut again).await["type"], "ready");
    let bad = tokio_tungstenite::connect_async(format!("ws://{addr}/v1/stream?encoding=mp3")).await;
    assert!(
        matches!(bad, Err(tokio_tungstenite::tungstenite::Error::Http(r)) if r.status() == 400)
    );
}

/// The committed sentence at 48 kHz, as stored.
fn samples_48k() -> Vec<f32> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface/tests/fixtures/speech/speech_48k.wav");
    let mut reader = hound::WavReader::open(path).unwrap();
    let scale = 2f32.powi(i32::from(reader.spec().bits_per_sample) - 1);
    reader
        .samples::<i32>()
        .map(|s| s.unwrap() as f32 / scale)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_48k_live_stream_is_resampled_as_it_arrives() {
    let addr = start(Limits::default()).await;
    let samples = samples_48k();
    let mut socket = connect(addr, "emotion=happy&encoding=f32&seed=3&rate=48000").await;
    let frames = stream_all(&mut socket, &samples, 480, |_| None).await;
    let settings = PostSettings {
        seed: 3,
        ..PostSettings::default()
    };
    let want = live_frames(
        &AcousticEngine::default(),
        &samples,
        48000,
        &Emotion::Happy.into(),
        &settings,
    );
    assert_eq!(frames.len(), emoface::audio::frame_count(samples.len() / 3));
    assert!(
        frames == want,
        "48 kHz session differs from the library's stream"
    );
    let mut socket = connect(addr, "rate=44100").await;
    let ready = next_json(&mut socket).await;
    assert_eq!(ready["sample_rate"], 44100, "{ready}");
    for bad in ["rate=5", "rate=2000000", "rate=fast"] {
        let r = tokio_tungstenite::connect_async(format!("ws://{addr}/v1/stream?{bad}")).await;
        assert!(
            matches!(r, Err(tokio_tungstenite::tungstenite::Error::Http(ref r)) if r.status() == 400),
            "{bad}: {r:?}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_service_runs_the_neural_engine() {
    let addr = start_with(Box::new(neural_engine()), Limits::default()).await;
    let r = call(addr, "GET", "/version", vec![]).await;
    let v: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
    assert_eq!(v["engine"], "neural");
    // A whole clip: the offline neural pipeline.
    let r = call(
        addr,
        "POST",
        "/v1/animate?emotion=sad&seed=4&format=json",
        speech_bytes(),
    )
    .await;
    assert_eq!(r.status, 200, "{}", r.text());
    let got = rows(&serde_json::from_slice::<serde_json::Value>(&r.body).unwrap()["frames"]);
    let speech = emoface::audio::decode(speech_bytes(), None).unwrap();
    let settings = PostSettings {
        seed: 4,
        ..PostSettings::default()
    };
    let engine = neural_engine();
    let mut anim = engine.animate(&speech, &Emotion::Sad.into()).unwrap();
    post::apply(&mut anim, &settings).unwrap();
    let want: Vec<Vec<f32>> = anim.frames().iter().map(|f| f.to_vec()).collect();
    assert_eq!(got, want);
    // A live session: the neural stream's frames, every one, in order.
    let mut socket = connect(addr, "emotion=sad&encoding=f32&seed=4").await;
    let frames = stream_all(&mut socket, speech.samples(), 160, |_| None).await;
    let want = live_frames(
        &engine,
        speech.samples(),
        16000,
        &Emotion::Sad.into(),
        &settings,
    );
    assert_eq!(frames.len(), speech.frame_count());
    assert!(
        frames == want,
        "neural session differs from the library's stream"
    );
}
