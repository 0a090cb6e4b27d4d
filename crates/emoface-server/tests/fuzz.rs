//! Fuzz targets of the service's inputs (issue 18): raw HTTP requests and WebSocket message
//! sequences, sent to a server on loopback. Each replays its regression corpus
//! (`tests/fuzz/corpus/<target>/`) and then a bounded number of mutations of its seeds (see
//! `emoface/tests/support/fuzz.rs` for longer runs).
//!
//! What is checked: every answer is HTTP with a status, and an error's body is JSON with an
//! `error`; every WebSocket message the server sends is one of its JSON messages, with finite
//! frames of 174 values, and every session ends with the server's close frame; and the server
//! answers `/health` all along.

#[path = "../../emoface/tests/support/fuzz.rs"]
mod fuzz;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::time::Duration;

use emoface_server::client::request;
use emoface_server::{Limits, default_engine, serve_listener};
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;

fn corpus(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz/corpus")
        .join(target)
}

/// Short limits, so that inputs that hold the server (an unfinished head, a body that never
/// comes, a silent session) end quickly.
fn limits() -> Limits {
    Limits {
        max_body_bytes: 1 << 20,
        max_clip_s: 5.0,
        request_timeout: Duration::from_secs(5),
        header_timeout: Duration::from_millis(100),
        body_timeout: Duration::from_millis(100),
        idle_timeout: Duration::from_millis(150),
        ..Limits::default()
    }
}

/// A server on its own runtime, for the synchronous fuzz loop.
fn server() -> (tokio::runtime::Runtime, SocketAddr) {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let addr = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        tokio::spawn(serve_listener(
            listener,
            default_engine(),
            limits(),
            std::future::pending(),
        ));
        addr
    });
    (runtime, addr)
}

/// A short WAV: 0.1 s of a tone at 16 kHz.
fn wav() -> Vec<u8> {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16_000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut bytes = std::io::Cursor::new(Vec::new());
    let mut w = hound::WavWriter::new(&mut bytes, spec).unwrap();
    for i in 0..1600 {
        w.write_sample(((i as f32 * 0.2).sin() * 9000.0) as i16)
            .unwrap();
    }
    w.finalize().unwrap();
    bytes.into_inner()
}

fn http_seeds() -> Vec<Vec<u8>> {
    let wav = wav();
    let mut post = format!(
        "POST /v1/animate?emotion=happy:0.5&format=csv&seed=3 HTTP/1.1\r\nHost: x\r\nContent-Type: audio/wav\r\nContent-Length: {}\r\n\r\n",
        wav.len()
    )
    .into_bytes();
    post.extend_from_slice(&wav);
    let mut chunked =
        b"POST /v1/animate?timeline=0:neutral,0.05:sad HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\n"
            .to_vec();
    chunked.extend_from_slice(format!("{:x}\r\n", wav.len()).as_bytes());
    chunked.extend_from_slice(&wav);
    chunked.extend_from_slice(b"\r\n0\r\n\r\n");
    vec![
        b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n".to_vec(),
        b"GET /version HTTP/1.1\r\nHost: x\r\nAccept: application/json\r\n\r\n".to_vec(),
        post,
        chunked,
        b"GET /v1/stream?encoding=f32&rate=48000 HTTP/1.1\r\nHost: x\r\nConnection: Upgrade\r\nUpgrade: websocket\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n".to_vec(),
    ]
}

/// Send raw bytes and check the answer.
fn check_http(addr: SocketAddr, bytes: &[u8]) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let _ = s.write_all(bytes);
    let mut answer = Vec::new();
    let _ = s.read_to_end(&mut answer);
    let text = String::from_utf8_lossy(&answer);
    assert!(text.starts_with("HTTP/1.1 "), "no HTTP answer: {text:?}");
    let status: u16 = text
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no status: {text:?}"));
    if status >= 400 {
        let body = text.split_once("\r\n\r\n").map_or("", |(_, b)| b);
        let v: serde_json::Value =
            serde_json::from_str(body).unwrap_or_else(|_| panic!("{status} not JSON: {text:?}"));
        assert!(v["error"].is_string(), "{text:?}");
    }
}

fn health(addr: SocketAddr) {
    let r = request(addr, "GET", "/health", &[]).expect("the server answers");
    assert_eq!(r.status, 200);
}

#[test]
fn http_requests() {
    let (_runtime, addr) = server();
    let mut n = 0;
    fuzz::fuzz("http", &corpus("http"), http_seeds(), 250, |bytes| {
        check_http(addr, bytes);
        n += 1;
        if n % 50 == 0 {
            health(addr);
        }
    });
    health(addr);
}

/// Messages of a session as bytes: per message a kind (0 binary, 1 text, 2 ping, anything else
/// ends the list), a 16-bit little-endian length and the payload. The first byte picks the
/// encoding (even: s16, odd: f32).
fn decode_session(bytes: &[u8]) -> (bool, Vec<Message>) {
    let f32 = bytes.first().is_some_and(|b| b % 2 == 1);
    let mut messages = Vec::new();
    let mut rest = bytes.get(1..).unwrap_or_default();
    while rest.len() >= 3 {
        let len = usize::from(u16::from_le_bytes([rest[1], rest[2]])).min(rest.len() - 3);
        let payload = rest[3..3 + len].to_vec();
        messages.push(match rest[0] {
            0 => Message::Binary(payload.into()),
            1 => Message::Text(String::from_utf8_lossy(&payload).into_owned().into()),
            2 => Message::Ping(payload.into()),
            _ => break,
        });
        rest = &rest[3 + len..];
    }
    (f32, messages)
}

fn encode_session(f32: bool, messages: &[(u8, Vec<u8>)]) -> Vec<u8> {
    let mut out = vec![u8::from(f32)];
    for (kind, payload) in messages {
        out.push(*kind);
        out.extend_from_slice(&(payload.len() as u16).to_le_bytes());
        out.extend_from_slice(payload);
    }
    out
}

fn websocket_seeds() -> Vec<Vec<u8>> {
    let f32_audio: Vec<u8> = (0..1600)
        .flat_map(|i| ((i as f32 * 0.1).sin() * 0.4).to_le_bytes())
        .collect();
    let s16_audio: Vec<u8> = (0..3200)
        .flat_map(|i| (((i as f32 * 0.1).sin() * 12000.0) as i16).to_le_bytes())
        .collect();
    vec![
        encode_session(
            true,
            &[
                (0, f32_audio.clone()),
                (1, br#"{"type":"emotion","emotion":"sad:0.5"}"#.to_vec()),
                (0, f32_audio),
                (1, br#"{"type":"end"}"#.to_vec()),
            ],
        ),
        encode_session(
            false,
            &[
                (0, s16_audio),
                (2, b"hi".to_vec()),
                (1, br#"{"type":"end"}"#.to_vec()),
            ],
        ),
    ]
}

/// Play a session and check what the server sends.
async fn check_session(addr: SocketAddr, bytes: &[u8]) {
    let (f32, messages) = decode_session(bytes);
    let url = format!(
        "ws://{addr}/v1/stream?encoding={}",
        if f32 { "f32" } else { "s16" }
    );
    let (socket, _) = tokio_tungstenite::connect_async(url)
        .await
        .expect("the session opens");
    let (mut sink, mut stream) = socket.split();
    let sender = tokio::spawn(async move {
        for m in messages {
            if sink.send(m).await.is_err() {
                return;
            }
        }
    });
    let mut closed = false;
    loop {
        match tokio::time::timeout(Duration::from_secs(20), stream.next()).await {
            Ok(Some(Ok(Message::Text(t)))) => {
                let v: serde_json::Value = serde_json::from_str(&t).expect("JSON");
                match v["type"].as_str() {
                    Some("ready" | "end") => {}
                    Some("error") => assert!(v["error"].is_string()),
                    Some("frames") => {
                        for frame in v["frames"].as_array().unwrap() {
                            let values = frame.as_array().unwrap();
                            assert_eq!(values.len(), 174);
                            assert!(
                                values
                                    .iter()
                                    .all(|x| x.as_f64().is_some_and(f64::is_finite))
                            );
                        }
                    }
                    other => panic!("unknown message type {other:?}: {v}"),
                }
            }
            Ok(Some(Ok(Message::Close(_)))) => closed = true,
            Ok(Some(Ok(_))) => {}
            Ok(Some(Err(_)) | None) => break,
            Err(_) => panic!("the session did not end"),
        }
    }
    let _ = sender.await;
    assert!(closed, "the session ended without the server's close frame");
}

#[test]
fn websocket_sessions() {
    let (runtime, addr) = server();
    fuzz::fuzz(
        "websocket",
        &corpus("websocket"),
        websocket_seeds(),
        60,
        |bytes| {
            runtime.block_on(check_session(addr, bytes));
        },
    );
    health(addr);
}
