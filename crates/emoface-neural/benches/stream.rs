//! The neural engine on a live stream: compute per hop, real-time factor, latency and distance
//! from the offline engine, on the base-size model, in f32 and (where the CPU has AMX) bf16.
//!
//! ```sh
//! python scripts/make_neural_fixtures.py --base /tmp/emoface_base      # base.pth, once
//! RAYON_NUM_THREADS=2 cargo bench -p emoface-neural --bench stream -- /tmp/emoface_base/base.pth \
//!     [--seconds 30] [--precision f32|bf16] [CONTEXT_S:HOP_FRAMES:LOOKAHEAD_S ...]
//! ```
//!
//! The committed sentence (16 kHz) is tiled to `--seconds` and fed in 10 ms chunks (160 samples).
//! Per hop: the time of each push that completed a hop (p50, p99, max). Real-time factor: all
//! compute (pushes and the final flush) over the audio's length. Latency: the stream's algorithmic
//! latency (its `lookahead_s`, from a frame's start), and end to end that plus the p99 compute of a
//! hop (plus up to one 10 ms chunk of buffering, not counted). Distance: max and mean absolute
//! difference over all 174 values of all frames, before post-processing, from the offline engine's
//! exact f32 output (`total`), and from the offline network on the stream's time grid
//! (`window`: what the window alone costs; see `emoface_neural::stream`).

use std::path::Path;
use std::time::Instant;

use emoface::animation::Frame;
use emoface::engine::EngineStream;
use emoface::{Emotion, EmotionTrack};
use emoface_neural::stream::offline_on_stream_grid;
use emoface_neural::{EmoFace, LongAudio, NeuralEngine, NeuralStream, Precision, StreamSettings};

type Error = Box<dyn std::error::Error>;

const CHUNK: usize = 160;

fn main() -> Result<(), Error> {
    let mut args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    if args.is_empty() {
        return Err("usage: stream MODEL.pth [--seconds S] [CONTEXT_S:HOP:LOOKAHEAD_S ...]".into());
    }
    let model_path = args.remove(0);
    let mut seconds = 30.0;
    if let Some(i) = args.iter().position(|a| a == "--seconds") {
        seconds = args.get(i + 1).ok_or("--seconds needs a value")?.parse()?;
        args.drain(i..i + 2);
    }
    let mut only: Option<String> = None;
    if let Some(i) = args.iter().position(|a| a == "--precision") {
        only = Some(
            args.get(i + 1)
                .ok_or("--precision needs f32 or bf16")?
                .clone(),
        );
        args.drain(i..i + 2);
    }
    let settings: Vec<StreamSettings> = if args.is_empty() {
        // The lowest latency that keeps up in bf16, the bf16 default, the f32 default.
        vec![
            settings(0.3, 3, 0.0),
            StreamSettings::for_precision(Precision::Bf16),
            StreamSettings::for_precision(Precision::F32),
        ]
    } else {
        args.iter().map(|a| parse(a)).collect::<Result<_, _>>()?
    };

    let sentence = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface/tests/fixtures/speech/speech_16k.wav");
    let clip = emoface::audio::load(&sentence)?;
    let n = (seconds * 16_000.0) as usize;
    let samples: Vec<f32> = clip.samples().iter().copied().cycle().take(n).collect();
    let emotion: EmotionTrack = Emotion::Happy.into();
    let t = emoface::audio::frame_count(n);

    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into());
    println!(
        "{seconds} s of speech (the committed sentence, tiled), {t} frames, {CHUNK}-sample chunks, {threads} threads"
    );
    let model = EmoFace::load(Path::new(&model_path))?;
    let t0 = Instant::now();
    let exact = NeuralEngine::new(model, LongAudio::Exact)?;
    let weights = emotion.frame_weights(t, emoface::FPS);
    let reference = exact.run(
        &emoface::audio::normalise(&samples),
        &weights,
        &mut |_, _| {},
    )?;
    let offline_s = t0.elapsed().as_secs_f64();
    let grid = offline_on_stream_grid(exact.model(), &samples, &emotion)?;
    let range = reference.iter().flatten().fold(0f32, |m, v| m.max(v.abs()));
    let (gmax, gmean) = distance(&grid, &reference);
    println!(
        "offline exact f32: {offline_s:.2} s; outputs within +-{range:.2}; the stream's time grid \
         alone (whole clip, one window) is max {gmax:.4}, mean {gmean:.5} from it"
    );
    println!(
        "{:>5} {:>7} {:>3} {:>6} | {:>7} {:>7} {:>7} | {:>5} | {:>6} {:>6} | {:>8} {:>8} | {:>8} {:>8}",
        "prec",
        "context",
        "hop",
        "look",
        "p50 ms",
        "p99 ms",
        "max ms",
        "RTF",
        "alg ms",
        "e2e ms",
        "tot max",
        "tot mean",
        "win max",
        "win mean"
    );
    let mut precisions = vec![(Precision::F32, "f32")];
    if emoface_neural::amx_available() {
        precisions.push((Precision::Bf16, "bf16"));
    } else {
        println!("(no AMX on this CPU: bf16 skipped)");
    }
    precisions.retain(|(_, name)| only.as_deref().is_none_or(|o| o == *name));
    let mut model = Some(exact);
    for (precision, name) in precisions {
        let model = match (precision, model.take()) {
            (Precision::F32, Some(engine)) => engine,
            _ => NeuralEngine::new(
                EmoFace::load_with(Path::new(&model_path), precision)?,
                LongAudio::Exact,
            )?,
        };
        for s in &settings {
            let r = run(model.model(), s, &samples, &emotion)?;
            let (tmax, tmean) = distance(&r.frames, &reference);
            let (wmax, wmean) = distance(&r.frames, &grid);
            let p = |q: f64| percentile(&r.hops, q) * 1e3;
            println!(
                "{name:>5} {:>6.2}s {:>3} {:>5.2}s | {:>7.1} {:>7.1} {:>7.1} | {:>5.2} | {:>6.0} {:>6.0} | {tmax:>8.4} {tmean:>8.5} | {wmax:>8.4} {wmean:>8.5}",
                s.context_s,
                s.hop_frames,
                s.lookahead_s,
                p(0.5),
                p(0.99),
                p(1.0),
                r.compute_s / seconds,
                r.latency_s * 1e3,
                (r.latency_s + percentile(&r.hops, 0.99)) * 1e3,
            );
        }
    }
    println!(
        "RTF < 1 keeps up on average; a hop whose compute exceeds the hop's own length ({} ms per \
         frame of hop) delays the frames after it",
        1000 / emoface::FPS
    );
    Ok(())
}

struct Run {
    frames: Vec<Frame>,
    hops: Vec<f64>,
    compute_s: f64,
    latency_s: f64,
}

fn run(
    model: &EmoFace,
    s: &StreamSettings,
    samples: &[f32],
    emotion: &EmotionTrack,
) -> Result<Run, Error> {
    let mut stream = NeuralStream::new(model, s, emotion.clone())?;
    let (mut frames, mut hops, mut compute_s) = (Vec::new(), Vec::new(), 0.0);
    for chunk in samples.chunks(CHUNK) {
        let t0 = Instant::now();
        let out = stream.push(chunk)?;
        let dt = t0.elapsed().as_secs_f64();
        compute_s += dt;
        if !out.is_empty() {
            hops.push(dt);
        }
        frames.extend(out);
    }
    let t0 = Instant::now();
    frames.extend(stream.finish()?);
    compute_s += t0.elapsed().as_secs_f64();
    hops.sort_by(f64::total_cmp);
    Ok(Run {
        frames,
        hops,
        compute_s,
        latency_s: stream.lookahead_s(),
    })
}

fn settings(context_s: f64, hop_frames: usize, lookahead_s: f64) -> StreamSettings {
    StreamSettings {
        context_s,
        hop_frames,
        lookahead_s,
    }
}

fn parse(a: &str) -> Result<StreamSettings, Error> {
    let parts: Vec<&str> = a.split(':').collect();
    if parts.len() != 3 {
        return Err(format!("{a}: expected CONTEXT_S:HOP_FRAMES:LOOKAHEAD_S").into());
    }
    Ok(settings(
        parts[0].parse()?,
        parts[1].parse()?,
        parts[2].parse()?,
    ))
}

/// `q` in 0..=1 of sorted values (nearest rank).
fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

fn distance(a: &[Frame], b: &[Frame]) -> (f32, f64) {
    let (mut max, mut sum) = (0f32, 0f64);
    for (x, y) in a.iter().zip(b) {
        for (p, q) in x.iter().zip(y) {
            let d = (p - q).abs();
            max = max.max(d);
            sum += f64::from(d);
        }
    }
    (max, sum / (a.len().max(1) * emoface::CONTROL_COUNT) as f64)
}
