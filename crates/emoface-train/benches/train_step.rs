//! One training step of the base-size network (the paper's sizes) on a clip of speech-like audio,
//! here and in PyTorch eager (scripts/bench_train_torch.py), same thread count.
//!
//! ```sh
//! cargo bench -p emoface-train --bench train_step -- [SECONDS] [--form intended] [--no-torch]
//! ```
//!
//! The step is `emoface_train::Trainer::step`: the network rebuilt from the parameters as `Var`s,
//! forward and MSE loss, backward with the gradients gathered on the host, the Adam update. The
//! conv feature extractor is frozen, so its output is computed once per clip (timed separately as
//! "features"); PyTorch's step runs it every time (under no_grad, as the reference does), and its
//! time is reported both with and without it. Steps: one warm-up, then the median of three.

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use emoface::Emotion;
use emoface::audio::Speech;
use emoface_neural::{EmoFaceConfig, Form};
use emoface_train::{Params, TrainClip, Trainer};

type Error = Box<dyn std::error::Error>;

/// A voiced, amplitude-modulated signal with a little noise, `seconds` at 16 kHz.
fn speech_like(seconds: f64) -> Vec<f32> {
    let n = (seconds * 16_000.0) as usize;
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut phase = 0f64;
    (0..n)
        .map(|i| {
            let t = i as f64 / 16_000.0;
            phase += std::f64::consts::TAU
                * (120.0 + 30.0 * (std::f64::consts::TAU * 1.5 * t).sin())
                / 16_000.0;
            let voiced: f64 = (1..12).map(|k| (k as f64 * phase).sin() / k as f64).sum();
            let env = 0.5 + 0.5 * (std::f64::consts::TAU * 4.0 * t).sin().powi(2);
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let noise = (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
            (0.3 * env * voiced + 0.05 * noise) as f32
        })
        .collect()
}

fn median(mut v: Vec<Duration>) -> f64 {
    v.sort();
    v[v.len() / 2].as_secs_f64()
}

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let seconds: f64 = args
        .iter()
        .find(|a| !a.starts_with("--") && a.parse::<f64>().is_ok())
        .map_or(Ok(5.0), |a| a.parse())?;
    let form = if args.iter().any(|a| a == "intended") {
        Form::Intended
    } else {
        Form::Reference
    };
    // candle's pool follows RAYON_NUM_THREADS (else every core); torch gets the same count.
    let threads = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    // PyTorch first, in a process of its own, before this one holds the model (a child's peak
    // RSS counts its parent's at the fork) and while nothing else of this bench runs.
    let torch = if args.iter().any(|a| a == "--no-torch") {
        None
    } else {
        let script = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../scripts/bench_train_torch.py"
        );
        Some(
            Command::new("python3")
                .arg(script)
                .arg(seconds.to_string())
                .args(["--threads", &threads.to_string(), "--form", form.name()])
                .output(),
        )
    };
    let config = EmoFaceConfig::base(form);
    let t0 = Instant::now();
    let params = Params::fresh(&config, 0)?;
    let init_s = t0.elapsed().as_secs_f64();
    let mut trainer = Trainer::new(config, params, None)?;
    let speech = Speech::from_samples_16k(speech_like(seconds))?;
    let frames = speech.frame_count();
    let labels: Vec<[f32; emoface::CONTROL_COUNT]> = (0..frames)
        .map(|f| std::array::from_fn(|c| ((f * 7 + c * 13) % 100) as f32 / 500.0))
        .collect();
    let model = trainer.inference_model()?;
    let t0 = Instant::now();
    let clip = TrainClip::new(
        &model,
        &speech,
        Emotion::Happy,
        &labels,
        PathBuf::from("bench"),
    )?;
    let features_s = t0.elapsed().as_secs_f64();
    drop(model);
    let mut steps = Vec::new();
    for _ in 0..4 {
        let t0 = Instant::now();
        let (_, times) = trainer.step(&[&clip], 1e-5)?;
        steps.push((t0.elapsed(), times));
    }
    let runs = &steps[1..];
    let total = median(runs.iter().map(|s| s.0).collect());
    let part = |f: fn(&emoface_train::StepTimes) -> Duration| {
        median(runs.iter().map(|s| f(&s.1)).collect())
    };
    println!(
        "base-size EmoFace ({} form), {seconds} s clip ({frames} frames), {threads} threads; \
         {} parameters, {} trained; fresh init {init_s:.2} s",
        form.name(),
        trainer.params.parameter_count(),
        trainer.params.trained_count()
    );
    println!(
        "this crate: step {total:.3} s (build {:.3}, forward {:.3}, backward + gather {:.3}, \
         Adam {:.3}); features once per clip {features_s:.3} s; peak RSS {:.0} MB",
        part(|t| t.build),
        part(|t| t.forward),
        part(|t| t.backward),
        part(|t| t.update),
        peak_rss_mb()
    );
    match torch {
        None => {}
        Some(Ok(o)) if o.status.success() => {
            let line = String::from_utf8_lossy(&o.stdout);
            let j: serde_json::Value = serde_json::from_str(line.trim())?;
            let f = |k: &str| j[k].as_f64().unwrap_or(f64::NAN);
            println!(
                "torch eager: step {:.3} s (forward {:.3} incl. features {:.3}, backward {:.3}, \
                 Adam {:.3}); without the features {:.3} s; peak RSS {:.0} MB",
                f("step_s"),
                f("forward_s"),
                f("features_s"),
                f("backward_s"),
                f("adam_s"),
                f("step_s") - f("features_s"),
                f("peak_rss_mb")
            );
            println!(
                "torch / this crate: {:.2}x (torch without features: {:.2}x)",
                f("step_s") / total,
                (f("step_s") - f("features_s")) / total
            );
        }
        Some(Ok(o)) => println!(
            "torch side failed: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Some(Err(e)) => println!("torch side not run (python3: {e})"),
    }
    Ok(())
}
