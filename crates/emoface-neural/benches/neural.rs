//! This engine against PyTorch eager on the same base-size random model, 2 threads.
//!
//! ```sh
//! python scripts/make_neural_fixtures.py --base /tmp/emoface_base      # base.pth, once
//! RAYON_NUM_THREADS=2 cargo bench -p emoface-neural --bench neural -- /tmp/emoface_base/base.pth [SECONDS...]
//! ```
//!
//! Each length runs in a fresh process per engine (this binary with `--one`, once in exact f32 and
//! once in bf16 where the CPU has AMX, and scripts/bench_neural_torch.py), so that peak memory is
//! that length's. GFLOP/s count the multiply-adds each side performs (torch also computes the
//! Audio2Rig query and key projections, which the reference form never needs; this engine folds
//! the value path's two products into one) against the f32 matmul peak each side measures here.
//! The last columns are the bf16 output's distance from the f32 output (max and mean absolute,
//! over all 174 values of all frames, before post-processing), and the f32 model's load time.
//!
//! `--rounds N` (default 3) runs the three engines in turn N times per length and keeps each one's
//! best: on a shared machine whose speed drifts over tens of seconds, alternating keeps the ratios
//! fair.
//!
//! The `animate` columns time the whole user command in the same rounds, `emoface animate
//! CLIP.wav --model MODEL -o OUT.txt` from process start to exit (decode, load, forward,
//! post-processing, write), against torch's forward alone: the release binary beside this bench
//! (`cargo build --release -p emoface-cli`), or the one `EMOFACE_BIN` names.
//!
//! `--one MODEL SECONDS f32|bf16 [DEVICE]` times one length in this process (on `cuda` in a build
//! with `--features cuda`: scripts/device_check.sh runs it on a GPU machine).

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use emoface_neural::{EmoFace, EmoFaceConfig, Precision};

type Error = Box<dyn std::error::Error>;

fn main() -> Result<(), Error> {
    let mut args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let mut rounds = 3;
    if let Some(i) = args.iter().position(|a| a == "--rounds") {
        rounds = args
            .get(i + 1)
            .ok_or("--rounds needs a count")?
            .parse::<usize>()?
            .max(1);
        args.drain(i..i + 2);
    }
    match args.first().map(String::as_str) {
        Some("--one") => {
            let device = emoface_neural::parse_device(args.get(4).map_or("cpu", String::as_str))?;
            return one(&args[1], args[2].parse()?, precision(&args[3])?, &device);
        }
        Some("--distance") => return distance(&args[1], args[2].parse()?),
        _ => {}
    }
    let Some(model) = args.first() else {
        return Err("usage: neural MODEL.pth [SECONDS...] [--rounds N]".into());
    };
    let lengths: Vec<f64> = if args.len() > 1 {
        args[1..]
            .iter()
            .map(|s| s.parse())
            .collect::<Result<_, _>>()?
    } else {
        vec![1.0, 4.0, 10.0, 30.0, 60.0]
    };
    let config = EmoFace::load(Path::new(model))?.config().clone();
    let rust_peak = matmul_peak()?;
    let torch_peak = torch(model, 1.0, true)
        .ok()
        .and_then(|j| j["matmul_gflops"].as_f64());
    println!(
        "matmul peak (2048^3 f32): candle {rust_peak:.0} GFLOP/s, torch {}",
        torch_peak.map_or("n/a".into(), |p| format!("{p:.0} GFLOP/s"))
    );
    let bf16 = emoface_neural::amx_available();
    if !bf16 {
        println!("bf16 not run: this CPU has no Intel AMX");
    }
    println!(
        "{:>6} | {:>8} {:>7} {:>8} | {:>8} {:>8} | {:>8} {:>7} {:>8} | {:>8} {:>8} | {:>9} {:>9} | {:>6} | {:>8} {:>13}",
        "audio",
        "f32",
        "GFLOP/s",
        "peak MB",
        "bf16",
        "peak MB",
        "torch",
        "GFLOP/s",
        "peak MB",
        "torch/f32",
        "torch/bf16",
        "bf16 max",
        "bf16 mean",
        "load",
        "animate",
        "animate/torch"
    );
    let exe = std::env::current_exe()?;
    let run = |args: &[&str]| -> Result<serde_json::Value, Error> {
        let out = Command::new(&exe).args(args).output()?;
        serde_json::from_slice(&out.stdout).map_err(|e| {
            format!(
                "{args:?} failed: {e}: {}",
                String::from_utf8_lossy(&out.stderr)
            )
            .into()
        })
    };
    let num = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    // The faster of two results (a missing one loses).
    let faster = |a: serde_json::Value, b: serde_json::Value| {
        if num(&b, "time_s") < num(&a, "time_s") || a.is_null() {
            b
        } else {
            a
        }
    };
    let null = serde_json::Value::Null;
    let cli = emoface_bin();
    if cli.is_none() {
        println!(
            "animate not run: no release emoface beside this bench (cargo build --release -p \
             emoface-cli) and no EMOFACE_BIN"
        );
    }
    let clips = tempfile::tempdir()?;
    for s in lengths {
        let secs = s.to_string();
        let clip = clips.path().join(format!("{secs}s.wav"));
        write_clip(&clip, seconds_of_speech(s))?;
        let (mut f, mut b, mut t) = (null.clone(), null.clone(), null.clone());
        let mut whole = f64::INFINITY;
        for _ in 0..rounds {
            f = faster(f, run(&["--one", model, &secs, "f32"])?);
            if bf16 {
                b = faster(b, run(&["--one", model, &secs, "bf16"])?);
            }
            t = faster(t, torch(model, s, false).unwrap_or(null.clone()));
            if let Some(cli) = &cli {
                whole = whole.min(animate(cli, &clip, model, &clips.path().join("out.txt"))?);
            }
        }
        let d = if bf16 {
            run(&["--distance", model, &secs])?
        } else {
            null.clone()
        };
        let (rf, tf) = flops(&config, s);
        let (ft, bt, tt) = (num(&f, "time_s"), num(&b, "time_s"), num(&t, "time_s"));
        // A figure that was not measured (no AMX, no torch) shows as n/a.
        let show = |v: f64, text: String| if v.is_finite() { text } else { "n/a".into() };
        println!(
            "{:>5}s | {:>8} {:>7} {:>8} | {:>8} {:>8} | {:>8} {:>7} {:>8} | {:>9} {:>10} | {:>9} {:>9} | {:>6} | {:>8} {:>13}",
            s,
            show(ft, format!("{ft:.3}s")),
            show(ft, format!("{:.0}", rf / ft / 1e9)),
            show(ft, format!("{:.0}", num(&f, "peak_rss_mb"))),
            show(bt, format!("{bt:.3}s")),
            show(bt, format!("{:.0}", num(&b, "peak_rss_mb"))),
            show(tt, format!("{tt:.3}s")),
            show(tt, format!("{:.0}", tf / tt / 1e9)),
            show(tt, format!("{:.0}", num(&t, "peak_rss_mb"))),
            show(tt / ft, format!("{:.2}x", tt / ft)),
            show(tt / bt, format!("{:.2}x", tt / bt)),
            show(num(&d, "max_abs"), format!("{:.2e}", num(&d, "max_abs"))),
            show(num(&d, "mean_abs"), format!("{:.2e}", num(&d, "mean_abs"))),
            show(num(&f, "load_s"), format!("{:.2}s", num(&f, "load_s"))),
            show(whole, format!("{whole:.3}s")),
            show(whole / tt, format!("{:.2}x", whole / tt)),
        );
    }
    Ok(())
}

fn precision(name: &str) -> Result<Precision, Error> {
    match name {
        "f32" => Ok(Precision::F32),
        "bf16" => Ok(Precision::Bf16),
        _ => Err(format!("unknown precision {name}").into()),
    }
}

/// Speech-like samples at 16 kHz.
fn seconds_of_speech(seconds: f64) -> Vec<f32> {
    let n = (seconds * 16_000.0) as usize;
    (0..n)
        .map(|i| ((i as f32) * 0.013).sin() + 0.3 * ((i as f32) * 0.0007).cos())
        .collect()
}

/// Normalised speech-like samples and one emotion per frame.
fn input(seconds: f64) -> (Vec<f32>, Vec<emoface::emotion::EmotionWeights>) {
    let samples = seconds_of_speech(seconds);
    let weights = vec![
        emoface::EmotionLevel::full(emoface::Emotion::Sad).weights();
        emoface::audio::frame_count(samples.len())
    ];
    (emoface::audio::normalise(&samples), weights)
}

/// A 16 kHz float WAV of `samples`, scaled into [-1, 1].
fn write_clip(path: &Path, samples: Vec<f32>) -> Result<(), Error> {
    let peak = samples.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-6);
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16_000,
        bits_per_sample: 32,
        sample_format: hound::SampleFormat::Float,
    };
    let mut w = hound::WavWriter::create(path, spec)?;
    for x in samples {
        w.write_sample(x / peak * 0.9)?;
    }
    w.finalize()?;
    Ok(())
}

/// The release `emoface` binary: `EMOFACE_BIN`, or the one in the target folder of this bench.
fn emoface_bin() -> Option<std::path::PathBuf> {
    if let Some(bin) = std::env::var_os("EMOFACE_BIN") {
        return Some(bin.into());
    }
    // This bench runs as target/release/deps/neural-<hash>.
    let exe = std::env::current_exe().ok()?;
    let bin = exe.parent()?.parent()?.join("emoface");
    bin.is_file().then_some(bin)
}

/// Wall time of the whole `emoface animate CLIP --model MODEL -o OUT` process.
fn animate(cli: &Path, clip: &Path, model: &str, out: &Path) -> Result<f64, Error> {
    let t0 = Instant::now();
    let run = Command::new(cli)
        .arg("animate")
        .arg(clip)
        .args(["--model", model, "-o"])
        .arg(out)
        .output()?;
    let elapsed = t0.elapsed().as_secs_f64();
    if !run.status.success() {
        return Err(format!(
            "{} animate failed: {}",
            cli.display(),
            String::from_utf8_lossy(&run.stderr)
        )
        .into());
    }
    Ok(elapsed)
}

/// The bf16 output's distance from the f32 output.
fn distance(model: &str, seconds: f64) -> Result<(), Error> {
    let (x, weights) = input(seconds);
    let exact = EmoFace::load_with(Path::new(model), Precision::F32)?.forward(&x, &weights)?;
    let fast = EmoFace::load_with(Path::new(model), Precision::Bf16)?.forward(&x, &weights)?;
    let d = (exact - fast)?.abs()?.flatten_all()?;
    println!(
        "{}",
        serde_json::json!({
            "max_abs": d.max(0)?.to_scalar::<f32>()?,
            "mean_abs": d.mean(0)?.to_scalar::<f32>()?,
        })
    );
    Ok(())
}

/// One length in this process: best of a few runs, then the process's peak RSS. On a GPU the
/// first run also compiles the kernels, and a run ends when its output is on the host.
fn one(
    model: &str,
    seconds: f64,
    precision: Precision,
    device: &candle_core::Device,
) -> Result<(), Error> {
    let t0 = Instant::now();
    let model = EmoFace::load_on(Path::new(model), precision, device)?;
    let load_s = t0.elapsed().as_secs_f64();
    let (x, weights) = input(seconds);
    let runs = if seconds <= 10.0 || !device.is_cpu() {
        3
    } else {
        1
    };
    let mut best = f64::INFINITY;
    for _ in 0..runs {
        let t0 = Instant::now();
        model.forward(&x, &weights)?.to_vec2::<f32>()?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    println!(
        "{}",
        serde_json::json!({"time_s": best, "load_s": load_s, "peak_rss_mb": peak_rss_mb()})
    );
    Ok(())
}

fn torch(model: &str, seconds: f64, peak: bool) -> Result<serde_json::Value, Error> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/bench_neural_torch.py");
    let mut cmd = Command::new("python3");
    cmd.arg(script)
        .args([model, &seconds.to_string(), "--threads", "2"]);
    if peak {
        cmd.arg("--peak");
    }
    let out = cmd.output()?;
    Ok(serde_json::from_slice(&out.stdout)?)
}

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|v| v.parse::<f64>().ok())
            })
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn matmul_peak() -> Result<f64, Error> {
    let dev = candle_core::Device::Cpu;
    let a = candle_core::Tensor::randn(0f32, 1.0, (2048, 2048), &dev)?;
    let b = candle_core::Tensor::randn(0f32, 1.0, (2048, 2048), &dev)?;
    a.matmul(&b)?;
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t0 = Instant::now();
        a.matmul(&b)?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    Ok(2.0 * 2048f64.powi(3) / best / 1e9)
}

/// FLOPs (2 per multiply-add) of one forward: (this engine, torch).
fn flops(c: &EmoFaceConfig, seconds: f64) -> (f64, f64) {
    let a = &c.audio;
    let n = seconds * 16_000.0;
    let t = (n * 60.0 / 16_000.0).floor();
    let mut f = 0.0;
    let (mut len, mut c_in) = (n, 1.0);
    for ((&dim, &k), &s) in a.conv_dim.iter().zip(&a.conv_kernel).zip(&a.conv_stride) {
        len = ((len - k as f64) / s as f64).floor() + 1.0;
        f += 2.0 * len * dim as f64 * c_in * k as f64;
        c_in = dim as f64;
    }
    let h = a.hidden_size as f64;
    f += 2.0 * t * c_in * h;
    f += 2.0
        * t
        * h
        * (h / a.num_conv_pos_embedding_groups as f64)
        * a.num_conv_pos_embeddings as f64;
    let per_layer =
        2.0 * t * (4.0 * h * h + 2.0 * h * a.intermediate_size as f64) + 4.0 * t * t * h;
    f += a.num_hidden_layers as f64 * per_layer;
    let d = c.d_model as f64;
    f += 2.0 * t * (h * d + d * 174.0);
    let ffn = 2.0 * t * 2.0 * d * c.ffn_dim as f64;
    let rust = f + c.layers as f64 * (ffn + 2.0 * t * 2.0 * d * d);
    let torch = f + c.layers as f64 * (ffn + 2.0 * t * 4.0 * d * d);
    (rust, torch)
}
