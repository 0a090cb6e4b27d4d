//! Hand check against PyTorch at any size:
//! `python scripts/make_neural_fixtures.py --base DIR` then
//! `cargo run --release -p emoface-neural --example compare -- DIR/base.pth DIR/base_cases.safetensors`.

use std::path::PathBuf;
use std::time::Instant;

use candle_core::Device;
use emoface::emotion::EmotionWeights;
use emoface_neural::EmoFace;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [model, cases] = args.as_slice() else {
        return Err("usage: compare MODEL CASES.safetensors".into());
    };
    let t0 = Instant::now();
    let model = EmoFace::load(model)?;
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
    let d = (&y - &cases["reference"])?.abs()?;
    let max: f32 = d.flatten_all()?.max(0)?.to_scalar()?;
    let mean: f32 = d.mean_all()?.to_scalar()?;
    println!(
        "T = {}, forward {elapsed:.2} s, max abs diff {max:.3e}, mean {mean:.3e}",
        weights.len()
    );
    Ok(())
}
