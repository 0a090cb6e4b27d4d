//! Live streaming cost of the weights-free engine with post-processing: `cargo bench -p emoface
//! --bench stream`. Feeds one minute of speech in 10 ms chunks and prints the compute time per chunk,
//! the real-time factor and the latency from audio in to frame out.

use std::path::Path;
use std::time::Instant;

use emoface::engine::{AcousticEngine, Engine};
use emoface::live::stream::LiveStream;
use emoface::post::PostSettings;
use emoface::{Emotion, EmotionTrack};

const CHUNK: usize = 160;

fn main() {
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/speech/speech_16k.wav");
    let Ok(speech) = emoface::audio::load(&fixture) else {
        eprintln!("cannot read {}", fixture.display());
        std::process::exit(1);
    };
    let minute: Vec<f32> = speech
        .samples()
        .iter()
        .copied()
        .cycle()
        .take(60 * 16_000)
        .collect();
    let engine = AcousticEngine::default();
    let Ok(mut live) = LiveStream::new(
        &engine as &dyn Engine,
        EmotionTrack::from(Emotion::Happy),
        &PostSettings::default(),
    ) else {
        eprintln!("cannot start the stream");
        std::process::exit(1);
    };
    let mut times = Vec::with_capacity(minute.len() / CHUNK);
    let mut frames = 0;
    let start = Instant::now();
    for chunk in minute.chunks(CHUNK) {
        let t = Instant::now();
        frames += live.push(chunk).map_or(0, |f| f.len());
        times.push(t.elapsed().as_secs_f64());
    }
    let total = start.elapsed().as_secs_f64();
    times.sort_by(f64::total_cmp);
    let p = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize] * 1e3;
    let mean = times.iter().sum::<f64>() / times.len() as f64 * 1e3;
    println!("weights-free engine + post, one minute of speech in 10 ms chunks ({frames} frames):");
    println!(
        "  compute per 10 ms chunk: mean {mean:.4} ms, p50 {:.4} ms, p99 {:.4} ms, max {:.4} ms",
        p(0.5),
        p(0.99),
        p(1.0)
    );
    println!(
        "  real-time factor: {:.5} ({:.0}x faster than real time)",
        total / 60.0,
        60.0 / total
    );
    let algorithmic = live.latency_s() * 1e3;
    println!(
        "  latency audio in -> frame out: {algorithmic:.1} ms algorithmic (look-ahead) + up to one 10 ms chunk of buffering + {:.3} ms compute (p99) = {:.1} ms",
        p(0.99),
        algorithmic + 10.0 + p(0.99)
    );
}
