//! A bounded load test of the service on loopback: `cargo bench -p emoface-server --bench load`.
//! Many concurrent whole-clip requests, then many concurrent live sessions fed at real-time pace;
//! prints throughput, p50/p99 latency and errors. Every loop is bounded; nothing leaves 127.0.0.1.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use emoface_server::client::request;
use emoface_server::{Limits, default_engine, router};
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;

const HTTP_REQUESTS: usize = 120;
const HTTP_CONCURRENCY: usize = 8;
const SESSIONS: usize = 24;
const CHUNK_MS: usize = 20;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn report(name: &str, mut latencies: Vec<f64>, errors: usize, wall: Duration, unit: &str) {
    latencies.sort_by(f64::total_cmp);
    println!(
        "{name:<28} {:>5} ok {:>3} errors  {:>8.1} {unit}/s  p50 {:>7.1} ms  p99 {:>7.1} ms",
        latencies.len(),
        errors,
        latencies.len() as f64 / wall.as_secs_f64(),
        percentile(&latencies, 0.5) * 1e3,
        percentile(&latencies, 0.99) * 1e3,
    );
}

fn http_load(addr: SocketAddr, clip: &Arc<Vec<u8>>) {
    let next = Arc::new(Mutex::new(0usize));
    let results = Arc::new(Mutex::new((Vec::new(), 0usize)));
    let start = Instant::now();
    let workers: Vec<_> = (0..HTTP_CONCURRENCY)
        .map(|_| {
            let (next, results, clip) = (Arc::clone(&next), Arc::clone(&results), Arc::clone(clip));
            std::thread::spawn(move || {
                loop {
                    {
                        let mut n = next.lock().unwrap_or_else(|e| e.into_inner());
                        if *n >= HTTP_REQUESTS {
                            return;
                        }
                        *n += 1;
                    }
                    let t = Instant::now();
                    let ok = matches!(request(addr, "POST", "/v1/animate?format=json&emotion=happy", &clip), Ok(r) if r.status == 200);
                    let mut r = results.lock().unwrap_or_else(|e| e.into_inner());
                    if ok {
                        r.0.push(t.elapsed().as_secs_f64());
                    } else {
                        r.1 += 1;
                    }
                }
            })
        })
        .collect();
    for w in workers {
        let _ = w.join();
    }
    let wall = start.elapsed();
    let (latencies, errors) =
        std::mem::take(&mut *results.lock().unwrap_or_else(|e| e.into_inner()));
    report(
        "POST /v1/animate (4.6 s clip)",
        latencies,
        errors,
        wall,
        "req",
    );
}

/// One live session at real-time pace; returns per-chunk latencies (chunk sent -> its frames back).
async fn session(addr: SocketAddr, samples: Arc<Vec<f32>>) -> Result<Vec<f64>, String> {
    let (mut ws, _) =
        tokio_tungstenite::connect_async(format!("ws://{addr}/v1/stream?encoding=f32"))
            .await
            .map_err(|e| e.to_string())?;
    let _ready = ws.next().await;
    let chunk = 16 * CHUNK_MS;
    // Past the look-ahead (166 ms) every 20 ms chunk makes at least one frame final, so the server
    // answers each chunk with exactly one frames message: pair them and time the round trip.
    let warmup = 15;
    let mut latencies = Vec::new();
    let start = Instant::now();
    for (i, c) in samples.chunks(chunk).enumerate() {
        tokio::time::sleep_until((start + Duration::from_millis((i * CHUNK_MS) as u64)).into())
            .await;
        let sent = Instant::now();
        let bytes: Vec<u8> = c.iter().flat_map(|s| s.to_le_bytes()).collect();
        ws.send(Message::Binary(bytes.into()))
            .await
            .map_err(|e| e.to_string())?;
        let wait = if i < warmup {
            Duration::from_millis(5)
        } else {
            Duration::from_secs(5)
        };
        loop {
            match tokio::time::timeout(wait, ws.next()).await {
                Err(_) if i < warmup => break,
                Ok(Some(Ok(Message::Text(t)))) if t.contains("\"frames\"") => {
                    if i >= warmup {
                        latencies.push(sent.elapsed().as_secs_f64());
                        break;
                    }
                }
                Ok(Some(Ok(_))) => {}
                other => return Err(format!("stream ended early: {other:?}")),
            }
        }
    }
    ws.send(Message::Text(r#"{"type":"end"}"#.into()))
        .await
        .map_err(|e| e.to_string())?;
    while let Some(Ok(m)) = ws.next().await {
        if let Message::Text(t) = m
            && t.contains("\"end\"")
        {
            break;
        }
    }
    Ok(latencies)
}

fn main() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface/tests/fixtures/speech/speech_16k.wav");
    let Ok(clip) = std::fs::read(&fixture) else {
        eprintln!("cannot read {}", fixture.display());
        std::process::exit(1);
    };
    let Ok(speech) = emoface::audio::decode(clip.clone(), None) else {
        eprintln!("cannot decode {}", fixture.display());
        std::process::exit(1);
    };
    let Ok(runtime) = tokio::runtime::Runtime::new() else {
        eprintln!("cannot start tokio");
        std::process::exit(1);
    };
    let addr = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.ok()?;
        let addr = listener.local_addr().ok()?;
        tokio::spawn(async move {
            axum::serve(listener, router(default_engine(), Limits::default())).await
        });
        Some(addr)
    });
    let Some(addr) = addr else {
        eprintln!("cannot listen on loopback");
        std::process::exit(1);
    };
    println!("loopback load test against {addr}");
    http_load(addr, &Arc::new(clip));

    let samples = Arc::new(speech.samples().to_vec());
    let start = Instant::now();
    let results = runtime.block_on(async {
        let tasks: Vec<_> = (0..SESSIONS)
            .map(|_| tokio::spawn(session(addr, Arc::clone(&samples))))
            .collect();
        let mut all = Vec::new();
        for t in tasks {
            all.push(t.await);
        }
        all
    });
    let wall = start.elapsed();
    let mut latencies = Vec::new();
    let mut errors = 0;
    for r in results {
        match r {
            Ok(Ok(l)) => latencies.extend(l),
            _ => errors += 1,
        }
    }
    println!(
        "{SESSIONS} concurrent live sessions, {CHUNK_MS} ms chunks at real-time pace, {:.1} s wall:",
        wall.as_secs_f64()
    );
    report(
        "  WebSocket chunk -> frames",
        latencies,
        errors,
        wall,
        "msg",
    );
}
