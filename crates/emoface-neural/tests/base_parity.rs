//! Base-size parity with PyTorch: `scripts/make_neural_fixtures.py --base` (run by the python in
//! `$EMOFACE_PYTHON`, which .ci/run sets; see emoface/tests/support/tools.rs) writes a
//! base-size random-weight model in the older weight-norm layout and PyTorch's output for 3 s of
//! speech-like audio; the Rust network loads it and must agree with it: the README measured a max
//! abs difference of 2.4e-6 (2.6e-6 on this AMD machine's AVX2 kernels); the bound leaves room for
//! other CPUs' kernels. About 80 s of the debug test run (two base-size checkpoints written to a
//! temporary folder).

#[path = "../../emoface/tests/support/tools.rs"]
mod tools;

use std::path::Path;
use std::process::Command;

use candle_core::{Device, Tensor};
use emoface::emotion::EmotionWeights;
use emoface_neural::EmoFace;

const TOLERANCE: f32 = 1e-5;

#[test]
fn base_size_network_matches_pytorch() {
    let Some(python) = tools::torch_python() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts");
    let out = Command::new(&python)
        .arg("make_neural_fixtures.py")
        .arg("--base")
        .arg(dir.path())
        .current_dir(&scripts)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The older layout (weight_g / weight_v): the one a reference checkpoint has.
    let model = EmoFace::load(&dir.path().join("base_weight_g.pth")).unwrap();
    let cases =
        candle_core::safetensors::load(dir.path().join("base_cases.safetensors"), &Device::Cpu)
            .unwrap();
    let raw: Vec<f32> = cases["raw"].to_vec1().unwrap();
    let weights: Vec<EmotionWeights> = cases["weights"]
        .to_vec2::<f32>()
        .unwrap()
        .into_iter()
        .map(|r| r.try_into().unwrap())
        .collect();
    let y = model
        .forward(&emoface::audio::normalise(&raw), &weights)
        .unwrap();
    let d: Tensor = (&y - &cases["reference"]).unwrap().abs().unwrap();
    let max: f32 = d
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar()
        .unwrap();
    let mean: f32 = d.mean_all().unwrap().to_scalar().unwrap();
    eprintln!(
        "base size, T = {}: max abs difference {max:.2e}, mean {mean:.2e}",
        weights.len()
    );
    assert!(max <= TOLERANCE, "max abs difference {max} > {TOLERANCE}");
}
