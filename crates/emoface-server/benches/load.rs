//! A bounded load test of the service on loopback: `cargo bench -p emoface-server --bench load`.
//!
//! Phases, each bounded in count and time: whole clips, live sessions at real-time pace, FLAC bombs,
//! slow bodies, slow heads, ping-only sessions, and all of them mixed. Each prints its throughput,
//! p50/p99 latency, errors (answers other than the one the phase expects) and the process's RSS before,
//! at its peak and after (server and clients share the process; the clients' own buffers are small
//! and shared, as noted). Nothing leaves 127.0.0.1.
//!
//! The server runs with the default limits but shorter timeouts (header 3 s, body 3 s, queue 3 s,
//! idle 2 s), so that the phases that wait for them end in seconds.

#[path = "../../emoface/tests/support/flac.rs"]
mod flac;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use emoface_server::client::request;
use emoface_server::{Limits, default_engine, serve_listener};
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;

const HTTP_REQUESTS: usize = 120;
const HTTP_CONCURRENCY: usize = 8;
const SESSIONS: usize = 24;
const CHUNK_MS: usize = 20;
const BOMBS: usize = 8;
const SLOW_BODIES: usize = 24;
const SLOW_BODY_BYTES: usize = 60 << 20;
const SLOW_HEADS: usize = 60;
const PING_SESSIONS: usize = 32;

fn limits() -> Limits {
    Limits {
        header_timeout: Duration::from_secs(3),
        body_timeout: Duration::from_secs(3),
        queue_timeout: Duration::from_secs(3),
        idle_timeout: Duration::from_secs(2),
        ..Limits::default()
    }
}

/// Resident set size of this process, in MB (Linux; 0 elsewhere).
fn rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Samples the RSS every 10 ms while a phase runs; the highest seen.
struct RssPeak {
    stop: Arc<AtomicBool>,
    peak: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl RssPeak {
    fn start() -> Self {
        let (stop, peak) = (
            Arc::new(AtomicBool::new(false)),
            Arc::new(AtomicU64::new(0)),
        );
        let (s, p) = (Arc::clone(&stop), Arc::clone(&peak));
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                p.fetch_max((rss_mb() * 1024.0) as u64, Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(10));
            }
        });
        Self {
            stop,
            peak,
            thread: Some(thread),
        }
    }

    fn stop(mut self) -> f64 {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.peak.load(Ordering::Relaxed) as f64 / 1024.0
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// What a phase measured: latencies of the answers it expected, and the others.
#[derive(Default)]
struct Tally {
    latencies: Vec<f64>,
    errors: usize,
}

impl Tally {
    fn add(&mut self, ok: bool, seconds: f64) {
        if ok {
            self.latencies.push(seconds);
        } else {
            self.errors += 1;
        }
    }
}

type Shared = Arc<Mutex<Tally>>;

fn shared() -> Shared {
    Arc::new(Mutex::new(Tally::default()))
}

fn record(t: &Shared, ok: bool, seconds: f64) {
    t.lock().unwrap_or_else(|e| e.into_inner()).add(ok, seconds);
}

fn take(t: &Shared) -> Tally {
    std::mem::take(&mut *t.lock().unwrap_or_else(|e| e.into_inner()))
}

fn report(name: &str, tally: Tally, wall: Duration, unit: &str, rss: (f64, f64, f64)) {
    let mut latencies = tally.latencies;
    latencies.sort_by(f64::total_cmp);
    println!(
        "{name:<34} {:>5} ok {:>3} err {:>8.1} {unit}/s  p50 {:>8.1} ms  p99 {:>8.1} ms  RSS {:>5.0} -> peak {:>5.0} -> {:>5.0} MB",
        latencies.len(),
        tally.errors,
        latencies.len() as f64 / wall.as_secs_f64(),
        percentile(&latencies, 0.5) * 1e3,
        percentile(&latencies, 0.99) * 1e3,
        rss.0,
        rss.1,
        rss.2,
    );
}

/// Run a phase, measuring its wall time and the RSS around it.
fn phase(name: &str, unit: &str, run: impl FnOnce() -> Tally) {
    let before = rss_mb();
    let peak = RssPeak::start();
    let start = Instant::now();
    let tally = run();
    let wall = start.elapsed();
    let peak = peak.stop();
    report(name, tally, wall, unit, (before, peak, rss_mb()));
}

/// `n` threads running `job(i)` for `i` in `0..count`, shared out.
fn in_parallel(count: usize, n: usize, job: impl Fn(usize) + Send + Sync + 'static) {
    let job = Arc::new(job);
    let next = Arc::new(AtomicU64::new(0));
    let workers: Vec<_> = (0..n)
        .map(|_| {
            let (job, next) = (Arc::clone(&job), Arc::clone(&next));
            std::thread::spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed) as usize;
                    if i >= count {
                        return;
                    }
                    job(i);
                }
            })
        })
        .collect();
    for w in workers {
        let _ = w.join();
    }
}

fn post_clips(addr: SocketAddr, clip: &Arc<Vec<u8>>, count: usize, n: usize, t: &Shared) {
    let (clip, t) = (Arc::clone(clip), Arc::clone(t));
    in_parallel(count, n, move |_| {
        let start = Instant::now();
        let ok = matches!(
            request(addr, "POST", "/v1/animate?format=json&emotion=happy", &clip),
            Ok(r) if r.status == 200
        );
        record(&t, ok, start.elapsed().as_secs_f64());
    });
}

fn post_bombs(addr: SocketAddr, bomb: &Arc<Vec<u8>>, count: usize, t: &Shared) {
    let (bomb, t) = (Arc::clone(bomb), Arc::clone(t));
    in_parallel(count, count, move |_| {
        let start = Instant::now();
        let ok = matches!(request(addr, "POST", "/v1/animate", &bomb), Ok(r) if r.status == 413);
        record(&t, ok, start.elapsed().as_secs_f64());
    });
}

/// A body that declares 60 MB and sends all but its last byte; the answer must be 408 (admitted,
/// then out of time) or 503 (not admitted).
fn slow_bodies(addr: SocketAddr, body: &Arc<Vec<u8>>, count: usize, t: &Shared) {
    let (body, t) = (Arc::clone(body), Arc::clone(t));
    in_parallel(count, count, move |_| {
        let start = Instant::now();
        let status = (|| -> std::io::Result<u16> {
            let mut s = TcpStream::connect(addr)?;
            s.set_write_timeout(Some(Duration::from_secs(15)))?;
            s.set_read_timeout(Some(Duration::from_secs(15)))?;
            let head = format!(
                "POST /v1/animate HTTP/1.1\r\nHost: {addr}\r\nContent-Length: {}\r\n\r\n",
                body.len() + 1
            );
            s.write_all(head.as_bytes())?;
            // A server that answers early stops reading; the rest of the body is not its problem.
            let _ = s.write_all(&body);
            status_of(&mut s)
        })();
        let ok = matches!(status, Ok(408 | 503));
        record(&t, ok, start.elapsed().as_secs_f64());
    });
}

fn status_of(s: &mut TcpStream) -> std::io::Result<u16> {
    let mut answer = Vec::new();
    let _ = s.read_to_end(&mut answer);
    String::from_utf8_lossy(&answer)
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| std::io::Error::other("no status"))
}

/// A connection that sends its head a byte every 300 ms; the answer must be 408.
fn slow_heads(addr: SocketAddr, count: usize, t: &Shared) {
    let t = Arc::clone(t);
    in_parallel(count, count, move |_| {
        let start = Instant::now();
        let status = (|| -> std::io::Result<u16> {
            let mut s = TcpStream::connect(addr)?;
            s.set_read_timeout(Some(Duration::from_millis(300)))?;
            let mut answer = Vec::new();
            for &b in b"GET /health HTTP/1.1\r\nHost: x\r\nX-Slow: 1\r\n"
                .iter()
                .cycle()
            {
                if s.write_all(&[b]).is_err() || start.elapsed() > Duration::from_secs(20) {
                    break;
                }
                let mut buf = [0u8; 512];
                match s.read(&mut buf) {
                    Ok(0) => break,
                    Ok(n) => answer.extend_from_slice(&buf[..n]),
                    Err(_) => {}
                }
            }
            String::from_utf8_lossy(&answer)
                .split_whitespace()
                .nth(1)
                .and_then(|c| c.parse().ok())
                .ok_or_else(|| std::io::Error::other("no status"))
        })();
        record(&t, matches!(status, Ok(408)), start.elapsed().as_secs_f64());
    });
}

/// Polls `/health` every 50 ms until `stop`; each answer's latency, or an error.
fn monitor(addr: SocketAddr, stop: Arc<AtomicBool>, t: Shared) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        while !stop.load(Ordering::Relaxed) {
            let start = Instant::now();
            let ok = matches!(request(addr, "GET", "/health", &[]), Ok(r) if r.status == 200);
            record(&t, ok, start.elapsed().as_secs_f64());
            std::thread::sleep(Duration::from_millis(50));
        }
    })
}

/// One live session at real-time pace; per-chunk latencies (chunk sent -> its frames back).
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
    let mut ended = false;
    while let Some(Ok(m)) = ws.next().await {
        if let Message::Text(t) = &m
            && t.contains("\"end\"")
        {
            ended = true;
        }
    }
    if ended {
        Ok(latencies)
    } else {
        Err("no end message".into())
    }
}

async fn sessions(addr: SocketAddr, samples: &Arc<Vec<f32>>, count: usize) -> Tally {
    let tasks: Vec<_> = (0..count)
        .map(|_| tokio::spawn(session(addr, Arc::clone(samples))))
        .collect();
    let mut tally = Tally::default();
    for t in tasks {
        match t.await {
            Ok(Ok(l)) => tally.latencies.extend(l),
            _ => tally.errors += 1,
        }
    }
    tally
}

/// A session that only pings; how long until the server closes it (it must, at the idle timeout).
async fn ping_only(addr: SocketAddr) -> Result<f64, String> {
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/v1/stream"))
        .await
        .map_err(|e| e.to_string())?;
    let start = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    loop {
        tokio::select! {
            _ = tick.tick() => {
                if ws.send(Message::Ping(vec![0].into())).await.is_err() {
                    break;
                }
            }
            m = ws.next() => match m {
                Some(Ok(_)) => {}
                _ => break,
            },
        }
        if start.elapsed() > Duration::from_secs(20) {
            return Err("still open after 20 s".into());
        }
    }
    Ok(start.elapsed().as_secs_f64())
}

async fn ping_sessions(addr: SocketAddr, count: usize) -> Tally {
    let tasks: Vec<_> = (0..count).map(|_| tokio::spawn(ping_only(addr))).collect();
    let mut tally = Tally::default();
    for t in tasks {
        match t.await {
            Ok(Ok(s)) => tally.add(true, s),
            _ => tally.errors += 1,
        }
    }
    tally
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
    let limits = limits();
    let max_clip_s = limits.max_clip_s;
    let addr = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.ok()?;
        let addr = listener.local_addr().ok()?;
        tokio::spawn(serve_listener(
            listener,
            default_engine(),
            limits,
            std::future::pending(),
        ));
        Some(addr)
    });
    let Some(addr) = addr else {
        eprintln!("cannot listen on loopback");
        std::process::exit(1);
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "loopback load test against {addr} ({cores} cores), RSS {:.0} MB",
        rss_mb()
    );
    if let Ok(r) = request(addr, "GET", "/version", &[])
        && let Ok(v) = serde_json::from_slice::<serde_json::Value>(&r.body)
    {
        println!(
            "live capacity: {} sessions, one takes {:.2} % of a core",
            v["live_sessions"],
            v["session_cost"].as_f64().unwrap_or(f64::NAN) * 100.0
        );
    }
    let clip = Arc::new(clip);
    let samples = Arc::new(speech.samples().to_vec());
    // 1200 s of 48 kHz FLAC in 12 KB, twice the clip limit.
    let bomb = Arc::new(flac::constant_flac(
        48_000,
        1200 * 48_000,
        1000,
        65_535,
        1200 * 48_000,
    ));
    // One body shared by every slow client, so that the clients add 60 MB to the RSS, not 1.4 GB.
    let body = Arc::new(vec![0u8; SLOW_BODY_BYTES - 1]);

    phase("POST /v1/animate (4.6 s clip)", "req", || {
        let t = shared();
        post_clips(addr, &clip, HTTP_REQUESTS, HTTP_CONCURRENCY, &t);
        take(&t)
    });
    phase(
        &format!("{SESSIONS} live sessions, chunk -> frames"),
        "msg",
        || runtime.block_on(sessions(addr, &samples, SESSIONS)),
    );
    let (before, peak, start) = (rss_mb(), RssPeak::start(), Instant::now());
    let (bombs, health) = (shared(), shared());
    let stop = Arc::new(AtomicBool::new(false));
    let m = monitor(addr, Arc::clone(&stop), Arc::clone(&health));
    post_bombs(addr, &bomb, BOMBS, &bombs);
    stop.store(true, Ordering::Relaxed);
    let _ = m.join();
    let (wall, rss) = (start.elapsed(), (before, peak.stop(), rss_mb()));
    println!(
        "{BOMBS} FLAC bombs at once (12 KB, 1200 s at 48 kHz declared and held; limit {max_clip_s} s):"
    );
    report("  POST /v1/animate (413)", take(&bombs), wall, "req", rss);
    report("  GET /health meanwhile", take(&health), wall, "req", rss);
    phase(
        &format!("{SLOW_BODIES} slow 60 MB bodies (408/503)"),
        "req",
        || {
            let t = shared();
            slow_bodies(addr, &body, SLOW_BODIES, &t);
            take(&t)
        },
    );
    phase(
        &format!("{SLOW_HEADS} slow heads, 1 B / 300 ms (408)"),
        "conn",
        || {
            let t = shared();
            slow_heads(addr, SLOW_HEADS, &t);
            take(&t)
        },
    );
    phase(
        &format!("{PING_SESSIONS} ping-only sessions (closed)"),
        "conn",
        || runtime.block_on(ping_sessions(addr, PING_SESSIONS)),
    );

    // Everything at once: the whole clips and live sessions are the ones measured.
    let before = rss_mb();
    let peak = RssPeak::start();
    let start = Instant::now();
    let (clips, bombs, slow, heads) = (shared(), shared(), shared(), shared());
    let health = shared();
    let stop = Arc::new(AtomicBool::new(false));
    let m = monitor(addr, Arc::clone(&stop), Arc::clone(&health));
    let background = {
        let (bomb, body, bombs, slow, heads) = (
            Arc::clone(&bomb),
            Arc::clone(&body),
            Arc::clone(&bombs),
            Arc::clone(&slow),
            Arc::clone(&heads),
        );
        std::thread::spawn(move || {
            let b = std::thread::spawn(move || post_bombs(addr, &bomb, 4, &bombs));
            let s = std::thread::spawn(move || slow_bodies(addr, &body, 4, &slow));
            slow_heads(addr, 8, &heads);
            let _ = b.join();
            let _ = s.join();
        })
    };
    let http = {
        let (clip, clips) = (Arc::clone(&clip), Arc::clone(&clips));
        std::thread::spawn(move || post_clips(addr, &clip, 40, 4, &clips))
    };
    let (live, pings) = runtime.block_on(async {
        let pings = tokio::spawn(ping_sessions(addr, 8));
        let live = sessions(addr, &samples, 8).await;
        (live, pings.await.unwrap_or_default())
    });
    let _ = http.join();
    let _ = background.join();
    stop.store(true, Ordering::Relaxed);
    let _ = m.join();
    let wall = start.elapsed();
    let rss = (before, peak.stop(), rss_mb());
    println!("mixed load, {:.1} s wall:", wall.as_secs_f64());
    report(
        "  POST /v1/animate (4 clients)",
        take(&clips),
        wall,
        "req",
        rss,
    );
    report("  8 live sessions, chunk -> frames", live, wall, "msg", rss);
    report("  4 FLAC bombs (413)", take(&bombs), wall, "req", rss);
    report(
        "  4 slow 60 MB bodies (408/503)",
        take(&slow),
        wall,
        "req",
        rss,
    );
    report("  8 slow heads (408)", take(&heads), wall, "conn", rss);
    report("  8 ping-only sessions (closed)", pings, wall, "conn", rss);
    report("  GET /health", take(&health), wall, "req", rss);
}
