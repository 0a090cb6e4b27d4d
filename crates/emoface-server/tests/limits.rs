//! The service under hostile input and load (issues 18, 24), on loopback: bombs stop at the clip
//! limit, bodies are held only by admitted jobs, timed-out work keeps its slot until it stops,
//! heads and bodies have their limits and timeouts, every error is JSON, sessions live on audio
//! only, end at the clip limit, count as open connections, close with a handshake, and are
//! admitted by what the engine can compute. Each waits for events (a clip entering the engine, a
//! 100 Continue, a connection made), not for fixed delays.

mod common;
#[path = "../../emoface/tests/support/flac.rs"]
mod flac;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use common::{Socket, connect, connect_when_free, healthy, speech_bytes, start, start_with};
use emoface::animation::{Animation, Frame};
use emoface::audio::Speech;
use emoface::emotion::EmotionTrack;
use emoface::engine::{Engine, EngineError, EngineStream, Progress};
use emoface_server::client::request;
use emoface_server::{Capacity, Limits, default_engine, serve_listener};
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;

/// Send raw bytes, then read the whole answer (the server closes every connection).
fn raw(addr: SocketAddr, bytes: &[u8]) -> String {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let _ = s.write_all(bytes);
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    String::from_utf8_lossy(&out).into_owned()
}

async fn raw_async(addr: SocketAddr, bytes: Vec<u8>) -> String {
    tokio::task::spawn_blocking(move || raw(addr, &bytes))
        .await
        .unwrap()
}

/// The status and the `error` of a raw answer, which must be JSON.
fn json_error(answer: &str) -> (u16, String) {
    let status = answer
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no status in {answer:?}"));
    let body = answer.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    let v: serde_json::Value =
        serde_json::from_str(body).unwrap_or_else(|_| panic!("not JSON: {answer:?}"));
    (status, v["error"].as_str().unwrap_or_default().to_string())
}

async fn post(addr: SocketAddr, path: &str, body: Vec<u8>) -> (u16, String) {
    let path = path.to_string();
    let r = tokio::task::spawn_blocking(move || request(addr, "POST", &path, &body))
        .await
        .unwrap()
        .unwrap();
    let text = r.text();
    (r.status, text)
}

async fn health(addr: SocketAddr) -> u16 {
    tokio::task::spawn_blocking(move || request(addr, "GET", "/health", &[]))
        .await
        .unwrap()
        .map_or(0, |r| r.status)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn flac_bombs_stop_at_the_clip_limit_and_the_server_answers() {
    let addr = start(Limits {
        max_clip_s: 30.0,
        ..Limits::default()
    })
    .await;
    // 1200 s of 48 kHz audio in 12 KB, eight at once, while a monitor asks for /health.
    let bomb = flac::constant_flac(48_000, 1200 * 48_000, 1000, 65_535, 1200 * 48_000);
    let bombs: Vec<_> = (0..8)
        .map(|_| tokio::spawn(post(addr, "/v1/animate", bomb.clone())))
        .collect();
    assert_eq!(health(addr).await, 200);
    for b in bombs {
        let (status, text) = b.await.unwrap();
        assert_eq!(status, 413, "{text}");
        assert!(text.contains("limit of 30 s"), "{text}");
    }
    assert_eq!(health(addr).await, 200);
}

/// An engine whose clips wait inside it until the test lets one go: it says when a clip enters,
/// and counts how many are inside at once.
struct Gated {
    entered: Mutex<mpsc::Sender<()>>,
    gate: Mutex<mpsc::Receiver<()>>,
    running: Arc<AtomicUsize>,
    most: Arc<AtomicUsize>,
}

impl Engine for Gated {
    fn name(&self) -> &str {
        "gated"
    }

    fn animate_with_progress(
        &self,
        speech: &Speech,
        _emotion: &EmotionTrack,
        _progress: Progress<'_>,
    ) -> Result<Animation, EngineError> {
        let now = self.running.fetch_add(1, Ordering::SeqCst) + 1;
        self.most.fetch_max(now, Ordering::SeqCst);
        let _ = self.entered.lock().unwrap().send(());
        let _ = self.gate.lock().unwrap().recv();
        self.running.fetch_sub(1, Ordering::SeqCst);
        Ok(Animation::zeros(speech.frame_count()))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_timed_out_job_keeps_its_slot_until_its_work_stops() {
    let (running, most) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let (entered_tx, entered) = mpsc::channel();
    let (open, gate) = mpsc::channel();
    let engine = Gated {
        entered: Mutex::new(entered_tx),
        gate: Mutex::new(gate),
        running: Arc::clone(&running),
        most: Arc::clone(&most),
    };
    let addr = start_with(
        Box::new(engine),
        Limits {
            max_jobs: 1,
            request_timeout: Duration::from_millis(1500),
            ..Limits::default()
        },
    )
    .await;
    let wait_entry = |entered: &mpsc::Receiver<()>| {
        entered
            .recv_timeout(Duration::from_secs(30))
            .expect("a clip enters the engine")
    };
    // The first clip enters and times out while its work is held inside the engine.
    let first = tokio::spawn(post(addr, "/v1/animate", speech_bytes()));
    wait_entry(&entered);
    let (status, text) = first.await.unwrap();
    assert_eq!(status, 408, "{text}");
    assert!(
        serde_json::from_str::<serde_json::Value>(&text).is_ok(),
        "{text}"
    );
    // Its slot is still taken: the next clip waits and times out without entering.
    let (status, text) = post(addr, "/v1/animate", speech_bytes()).await;
    assert_eq!(status, 408, "{text}");
    assert!(
        entered.try_recv().is_err(),
        "a second clip entered the engine"
    );
    assert_eq!(running.load(Ordering::SeqCst), 1);
    // Once the work stops, the slot serves the next clip.
    open.send(()).unwrap();
    let next = tokio::spawn(post(addr, "/v1/animate", speech_bytes()));
    wait_entry(&entered);
    open.send(()).unwrap();
    let (status, text) = next.await.unwrap();
    assert_eq!(status, 200, "{text}");
    assert_eq!(most.load(Ordering::SeqCst), 1);
    assert_eq!(running.load(Ordering::SeqCst), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bodies_are_read_only_by_admitted_jobs_and_declared_sizes_are_refused_first() {
    let addr = start(Limits {
        max_jobs: 1,
        max_body_bytes: 1 << 20,
        queue_timeout: Duration::from_millis(500),
        body_timeout: Duration::from_secs(1),
        ..Limits::default()
    })
    .await;
    // Declared past the limit: 413 at once, before any body byte, and no 100 Continue.
    let answer = raw_async(
        addr,
        b"POST /v1/animate HTTP/1.1\r\nHost: x\r\nContent-Length: 1000000000000\r\nExpect: 100-continue\r\n\r\n"
            .to_vec(),
    )
    .await;
    assert!(!answer.contains("100 Continue"), "{answer}");
    let (status, error) = json_error(&answer);
    assert_eq!(status, 413);
    assert!(error.contains("larger than the limit"), "{error}");

    // A slow body holds the one slot; another clip waits for it, and its body is not read (no 100
    // Continue) before it is refused as busy.
    let mut slow = TcpStream::connect(addr).unwrap();
    slow.write_all(
        b"POST /v1/animate HTTP/1.1\r\nHost: x\r\nContent-Length: 900000\r\nExpect: 100-continue\r\n\r\n",
    )
    .unwrap();
    // Its 100 Continue says that it holds the slot.
    slow.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let mut continued = [0u8; 25];
    slow.read_exact(&mut continued).unwrap();
    assert_eq!(&continued, b"HTTP/1.1 100 Continue\r\n\r\n");
    slow.write_all(b"RIFF").unwrap();
    let waiting = raw_async(
        addr,
        b"POST /v1/animate HTTP/1.1\r\nHost: x\r\nContent-Length: 500\r\nExpect: 100-continue\r\n\r\n"
            .to_vec(),
    )
    .await;
    assert!(!waiting.contains("100 Continue"), "{waiting}");
    let (status, error) = json_error(&waiting);
    assert_eq!(status, 503, "{error}");
    // The slow body runs out of time.
    let slow_answer = tokio::task::spawn_blocking(move || {
        let mut out = String::new();
        let _ = slow.read_to_string(&mut out);
        out
    })
    .await
    .unwrap();
    let (status, error) = json_error(&slow_answer);
    assert_eq!(status, 408);
    assert!(error.contains("body did not arrive"), "{error}");
    // A chunked body larger than the limit is cut off at the limit.
    let mut chunked =
        b"POST /v1/animate HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\n".to_vec();
    for _ in 0..20 {
        chunked.extend_from_slice(b"10000\r\n");
        chunked.extend_from_slice(&[0u8; 0x10000]);
        chunked.extend_from_slice(b"\r\n");
    }
    chunked.extend_from_slice(b"0\r\n\r\n");
    assert_eq!(json_error(&raw_async(addr, chunked).await).0, 413);
    assert_eq!(health(addr).await, 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_limit_answers_in_json() {
    let addr = start(Limits {
        header_timeout: Duration::from_millis(500),
        ..Limits::default()
    })
    .await;
    let cases: Vec<(Vec<u8>, u16, &str)> = vec![
        (
            b"GET /v1/animate HTTP/1.1\r\nHost: x\r\n\r\n".to_vec(),
            405,
            "method",
        ),
        (
            format!("GET /{} HTTP/1.1\r\nHost: x\r\n\r\n", "a".repeat(10_000)).into_bytes(),
            414,
            "request line",
        ),
        (
            format!(
                "GET /health HTTP/1.1\r\nHost: x\r\nX-Big: {}\r\n\r\n",
                "b".repeat(20_000)
            )
            .into_bytes(),
            431,
            "head is longer",
        ),
        (
            format!(
                "GET /health HTTP/1.1\r\nHost: x\r\n{}\r\n",
                (0..100)
                    .map(|i| format!("X-{i}: 1\r\n"))
                    .collect::<String>()
            )
            .into_bytes(),
            431,
            "header fields",
        ),
        (b"NOT HTTP AT ALL\r\n\r\n".to_vec(), 400, "malformed"),
        // A head that never ends: the header timeout.
        (
            b"GET /health HTTP/1.1\r\nHost: x\r\n".to_vec(),
            408,
            "head did not arrive",
        ),
        (
            b"POST /v1/animate HTTP/1.1\r\nHost: x\r\nContent-Length: 99999999999\r\n\r\n".to_vec(),
            413,
            "limit",
        ),
        (
            b"GET /nope HTTP/1.1\r\nHost: x\r\n\r\n".to_vec(),
            404,
            "no such endpoint",
        ),
    ];
    for (bytes, want, needle) in cases {
        let head = String::from_utf8_lossy(&bytes[..bytes.len().min(40)]).into_owned();
        let (status, error) = json_error(&raw_async(addr, bytes).await);
        assert_eq!(status, want, "{head:?}: {error}");
        assert!(error.contains(needle), "{head:?}: {error}");
    }
    // Limits that cannot be used are refused, named.
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let bad = Limits {
        max_clip_s: f64::NAN,
        ..Limits::default()
    };
    let e = serve_listener(listener, default_engine(), bad, std::future::pending())
        .await
        .unwrap_err()
        .to_string();
    assert!(e.contains("max_clip_s"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_heads_time_out_and_connections_are_capped() {
    let addr = start(Limits {
        header_timeout: Duration::from_millis(800),
        ..Limits::default()
    })
    .await;
    // Thirty connections that send a byte every 200 ms: all cut off at the header timeout, while
    // the server answers others.
    let began = Instant::now();
    let (connected_tx, connected) = mpsc::channel();
    let slow: Vec<_> = (0..30)
        .map(|_| {
            let connected = connected_tx.clone();
            tokio::task::spawn_blocking(move || {
                let mut s = TcpStream::connect(addr).unwrap();
                let _ = connected.send(());
                s.set_read_timeout(Some(Duration::from_millis(200)))
                    .unwrap();
                let mut out = Vec::new();
                for b in b"GET /health HTTP/1.1\r\nHost: x\r\nX-Slow: yes\r\n"
                    .iter()
                    .cycle()
                {
                    if s.write_all(&[*b]).is_err() {
                        break;
                    }
                    let mut buf = [0u8; 512];
                    match s.read(&mut buf) {
                        Ok(0) => break,
                        Ok(n) => out.extend_from_slice(&buf[..n]),
                        Err(_) => {}
                    }
                    if began.elapsed() > Duration::from_secs(10) {
                        break;
                    }
                }
                String::from_utf8_lossy(&out).into_owned()
            })
        })
        .collect();
    for _ in 0..30 {
        connected.recv_timeout(Duration::from_secs(30)).unwrap();
    }
    assert_eq!(health(addr).await, 200, "the server answers meanwhile");
    for s in slow {
        let answer = s.await.unwrap();
        assert_eq!(json_error(&answer).0, 408, "{answer}");
    }
    // Cut off by the timeout, not by the clients giving up at 10 s.
    assert!(
        began.elapsed() < Duration::from_secs(5),
        "{:?}",
        began.elapsed()
    );

    // Past the cap, a connection is refused at once. The server accepts in the order the
    // connections were made, so the 41st is taken after the 40 held open before it.
    let addr = start(Limits {
        max_connections: 40,
        ..Limits::default()
    })
    .await;
    let idle: Vec<TcpStream> = (0..40).map(|_| TcpStream::connect(addr).unwrap()).collect();
    let (status, error) =
        json_error(&raw_async(addr, b"GET /health HTTP/1.1\r\n\r\n".to_vec()).await);
    assert_eq!(status, 503, "{error}");
    assert!(error.contains("too many open connections"), "{error}");
    drop(idle);
    healthy(addr).await;

    // A live session is an open connection for as long as it lasts.
    let addr = start(Limits {
        max_connections: 2,
        ..Limits::default()
    })
    .await;
    let sessions = [connect(addr, "").await, connect(addr, "").await];
    let (status, error) =
        json_error(&raw_async(addr, b"GET /health HTTP/1.1\r\n\r\n".to_vec()).await);
    assert_eq!(status, 503, "{error}");
    drop(sessions);
    healthy(addr).await;
}

/// The text messages until the server's close, and whether it sent a close frame; the stream is
/// read on to its end, which answers the close (as a client should).
async fn read_to_close(socket: &mut Socket) -> (Vec<serde_json::Value>, bool) {
    let mut texts = Vec::new();
    let mut closed = false;
    loop {
        match tokio::time::timeout(Duration::from_secs(20), socket.next()).await {
            Ok(Some(Ok(Message::Text(t)))) => texts.push(serde_json::from_str(&t).unwrap()),
            Ok(Some(Ok(Message::Close(_)))) => closed = true,
            Ok(Some(Ok(_))) => {}
            _ => return (texts, closed),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_audio_keeps_a_session_open() {
    let addr = start(Limits {
        idle_timeout: Duration::from_millis(700),
        max_sessions: 1,
        ..Limits::default()
    })
    .await;
    let socket = connect(addr, "").await;
    let start = Instant::now();
    let (mut sink, mut stream) = socket.split();
    // Pings, empty binary messages, a lone byte (half a sample) and controls: no audio.
    let chatter = tokio::spawn(async move {
        for n in 0.. {
            let m = match n % 4 {
                0 => Message::Ping(vec![1].into()),
                1 => Message::Binary(Vec::new().into()),
                2 => Message::Binary(vec![7].into()),
                _ => Message::Text(r#"{"type":"emotion","emotion":"sad"}"#.into()),
            };
            if sink.send(m).await.is_err() || start.elapsed() > Duration::from_secs(10) {
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    let mut texts: Vec<serde_json::Value> = Vec::new();
    let mut closed = false;
    while let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(20), stream.next()).await {
        match m {
            Message::Text(t) => texts.push(serde_json::from_str(&t).unwrap()),
            Message::Close(_) => closed = true,
            _ => {}
        }
    }
    chatter.abort();
    let elapsed = start.elapsed();
    assert!(closed, "a close frame");
    let error = texts
        .iter()
        .find(|m| m["type"] == "error")
        .expect("an error");
    assert!(
        error["error"].as_str().unwrap().contains("no audio"),
        "{error}"
    );
    assert!(elapsed < Duration::from_secs(3), "{elapsed:?}");
    // The one slot is free again once the closed session has let it go.
    let mut again = connect_when_free(addr, "").await;
    let ready = match again.next().await {
        Some(Ok(Message::Text(t))) => serde_json::from_str::<serde_json::Value>(&t).unwrap(),
        other => panic!("{other:?}"),
    };
    assert_eq!(ready["type"], "ready", "{ready}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_session_ends_at_the_clip_limit() {
    let addr = start(Limits {
        max_clip_s: 1.0,
        ..Limits::default()
    })
    .await;
    let mut socket = connect(addr, "encoding=f32").await;
    // 0.75 s, then 0.375 s more: the second chunk passes the limit.
    let chunk = |n: usize| -> Vec<u8> {
        (0..n)
            .flat_map(|i| ((i as f32 * 0.05).sin() * 0.3).to_le_bytes())
            .collect()
    };
    for n in [12_000, 6_000] {
        socket.send(Message::Binary(chunk(n).into())).await.unwrap();
    }
    let (texts, closed) = read_to_close(&mut socket).await;
    assert!(closed, "a close frame");
    let frames: usize = texts
        .iter()
        .filter(|m| m["type"] == "frames")
        .map(|m| m["frames"].as_array().unwrap().len())
        .sum();
    // The first chunk's frames came back, and nothing of the chunk past the limit.
    assert!((1..=45).contains(&frames), "{frames} frames");
    let error = texts.last().unwrap();
    assert_eq!(error["type"], "error", "{texts:?}");
    assert!(
        error["error"]
            .as_str()
            .unwrap()
            .contains("longer than the limit of 1 s"),
        "{error}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_session_gets_its_last_frames_and_a_close_handshake() {
    let addr = start(Limits::default()).await;
    let audio: Vec<u8> = (0..16_000)
        .flat_map(|i| ((i as f32 * 0.05).sin() * 0.3).to_le_bytes())
        .collect();
    let sessions: Vec<_> = (0..20)
        .map(|_| {
            let audio = audio.clone();
            tokio::spawn(async move {
                let mut socket = connect(addr, "encoding=f32").await;
                socket.send(Message::Binary(audio.into())).await.unwrap();
                socket
                    .send(Message::Text(r#"{"type":"end"}"#.into()))
                    .await
                    .unwrap();
                // Pings still in flight when the server finishes.
                for i in 0..5u8 {
                    let _ = socket.send(Message::Ping(vec![i].into())).await;
                }
                read_to_close(&mut socket).await
            })
        })
        .collect();
    for s in sessions {
        let (texts, closed) = s.await.unwrap();
        let end = texts.iter().find(|m| m["type"] == "end");
        assert_eq!(
            end.map(|m| m["frames"].as_u64()),
            Some(Some(60)),
            "{texts:?}"
        );
        assert!(closed, "the server's close frame");
    }
}

/// An engine whose live stream burns `cost` of a core per second of audio.
struct Busy {
    cost: f64,
}

struct BusyStream {
    cost: f64,
    emotion: EmotionTrack,
}

impl Engine for Busy {
    fn name(&self) -> &str {
        "busy"
    }

    fn animate_with_progress(
        &self,
        speech: &Speech,
        _emotion: &EmotionTrack,
        _progress: Progress<'_>,
    ) -> Result<Animation, EngineError> {
        Ok(Animation::zeros(speech.frame_count()))
    }

    fn stream(&self, emotion: EmotionTrack) -> Result<Box<dyn EngineStream + '_>, EngineError> {
        Ok(Box::new(BusyStream {
            cost: self.cost,
            emotion,
        }))
    }
}

impl EngineStream for BusyStream {
    fn push(&mut self, samples: &[f32]) -> Result<Vec<Frame>, EngineError> {
        let until =
            Instant::now() + Duration::from_secs_f64(self.cost * samples.len() as f64 / 16e3);
        while Instant::now() < until {
            std::hint::spin_loop();
        }
        Ok(Vec::new())
    }

    fn finish(&mut self) -> Result<Vec<Frame>, EngineError> {
        Ok(Vec::new())
    }

    fn set_emotion(&mut self, emotion: EmotionTrack) {
        self.emotion = emotion;
    }

    fn emotion(&self) -> &EmotionTrack {
        &self.emotion
    }

    fn frames_out(&self) -> usize {
        0
    }

    fn lookahead_s(&self) -> f64 {
        0.0
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn live_sessions_are_admitted_by_what_the_engine_can_compute() {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    // A session that takes 0.6 of a core: three quarters of the cores hold this many.
    let heavy = Capacity::measure(&Busy { cost: 0.6 }, 64);
    let fit = (cores * 0.75 / 0.6).floor().max(1.0) as usize;
    assert!(
        (0.5..1.5).contains(&heavy.session_cost),
        "{}",
        heavy.session_cost
    );
    assert!(
        heavy.sessions <= fit + 1 && heavy.sessions >= 1,
        "{heavy:?}"
    );
    // The weights-free engine costs far less: many more sessions, up to the flag.
    let light = Capacity::measure(default_engine().as_ref(), 64);
    assert!(light.session_cost < heavy.session_cost / 5.0, "{light:?}");
    assert!(light.sessions > heavy.sessions, "{light:?} vs {heavy:?}");

    let addr = start_with(Box::new(Busy { cost: 0.6 }), Limits::default()).await;
    let version: serde_json::Value = serde_json::from_slice(
        &tokio::task::spawn_blocking(move || request(addr, "GET", "/version", &[]))
            .await
            .unwrap()
            .unwrap()
            .body,
    )
    .unwrap();
    let admitted = version["live_sessions"].as_u64().unwrap() as usize;
    assert!((1..64).contains(&admitted), "{version}");
    let mut open = Vec::new();
    for _ in 0..admitted {
        open.push(connect(addr, "").await);
    }
    match tokio_tungstenite::connect_async(format!("ws://{addr}/v1/stream")).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
            assert_eq!(r.status(), 503);
            let body =
                String::from_utf8_lossy(r.body().as_deref().unwrap_or_default()).into_owned();
            assert!(body.contains("real time"), "{body}");
        }
        other => panic!("expected 503, got {other:?}"),
    }
}
