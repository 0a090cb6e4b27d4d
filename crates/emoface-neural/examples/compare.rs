//! Hand check against PyTorch at any size:
//! `python scripts/make_neural_fixtures.py --base DIR` then
//! `cargo run --release -p emoface-neural --example compare -- DIR/base.pth DIR/base_cases.safetensors`
//! (a third argument, `cuda` in a build with `--features cuda`, runs the network there).

use std::path::PathBuf;
use std::time::Instant;

use candle_core::Device;
use emoface::emotion::EmotionWeights;
use emoface_neural::EmoFace;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let (model, cases, device) = match args.as_slice() {
        [model, cases] => (model, cases, Device::Cpu),
        [model, cases, device] => (
            model,
            cases,
            emoface_neural::parse_device(&device.to_string_lossy())?,
        ),
        _ => return Err("usage: compare MODEL CASES.safetensors [DEVICE]".into()),
    };
    let t0 = Instant::now();
    let model = EmoFace::load_on(model, emoface_neural::Precision::F32, &device)?;
    eprintln!("loaded in {:.2} s", t0.elapsed().as_secs_f64());
    let cases = candle_core::safetensors::load(cases, &Device::Cpu)?;
    let raw: Vec<f32> = cases["raw"].to_vec1()?;
    let weights: Vec<EmotionWeights> = cases["weights"]
        .to_vec2::<f32>()?
        .into_iter()
        .map(|r| r.try_into().map_err(|_| "weights must have 7 columns"))
        .collect::<Result<_, _>>()?;
    let t0 = Instant::now();
    let y = model.forward(&emoface::audio::normalise(&raw), &weights)?;
    let elapsed = t0.elapsed().as_secs_f64();
    let d = (&y.to_device(&Device::Cpu)? - &cases["reference"])?.abs()?;
    let max: f32 = d.flatten_all()?.max(0)?.to_scalar()?;
    let mean: f32 = d.mean_all()?.to_scalar()?;
    println!(
        "T = {}, forward {elapsed:.2} s, max abs diff {max:.3e}, mean {mean:.3e}",
        weights.len()
    );
    Ok(())
}
