//! Fuzz targets of the checkpoint readers (issue 18): EmoFace checkpoints (PyTorch zip pickles and
//! safetensors with this project's metadata) and Hugging Face wav2vec 2.0 folders. Each replays
//! its regression corpus (`tests/fuzz/corpus/<target>/`) and then a bounded number of mutations of
//! its seeds (see `emoface/tests/support/fuzz.rs` for longer runs).
//!
//! What is checked: no panic, and a checkpoint that loads animates a short clip to finite frames
//! (a config that loads is one the network can run).

mod common;
#[path = "../../emoface/tests/support/fuzz.rs"]
mod fuzz;

use std::path::{Path, PathBuf};

use emoface::Emotion;
use emoface::audio::Speech;
use emoface::engine::Engine;
use emoface_neural::checkpoint;
use emoface_neural::{EmoFace, LongAudio, NeuralEngine};

fn corpus(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz/corpus")
        .join(target)
}

/// 0.3 s of a swelling tone.
fn clip() -> Speech {
    let samples = (0..4800)
        .map(|i| (i as f32 * 0.09).sin() * 0.3 * (i as f32 / 4800.0))
        .collect();
    Speech::from_samples_16k(samples).unwrap()
}

#[test]
fn emoface_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let tiny = common::fixture("tiny_b.pth");
    let w = checkpoint::load(&tiny).unwrap();
    let config = EmoFace::from_weights(&w).unwrap().config().clone();
    let st = dir.path().join("tiny_b.safetensors");
    checkpoint::save_safetensors(&w.tensors().unwrap(), &config, &st).unwrap();
    let seeds = [
        tiny,
        st,
        common::fixture("nested.pth"),
        common::fixture("no_tensors.pth"),
    ]
    .iter()
    .map(|p| std::fs::read(p).unwrap())
    .collect();
    let speech = clip();
    let path = dir.path().join("fuzzed");
    fuzz::fuzz("checkpoint", &corpus("checkpoint"), seeds, 150, |bytes| {
        std::fs::write(&path, bytes).unwrap();
        let Ok(model) = EmoFace::load(&path) else {
            return;
        };
        let Ok(engine) = NeuralEngine::new(model, LongAudio::Exact) else {
            return;
        };
        if let Ok(anim) = engine.animate(&speech, &Emotion::Happy.into()) {
            anim.check_finite().unwrap();
        }
    });
}

#[test]
fn wav2vec2_configs() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model");
    std::fs::create_dir_all(&model).unwrap();
    std::fs::copy(
        common::fixture("hf/safetensors/model.safetensors"),
        model.join("model.safetensors"),
    )
    .unwrap();
    let seeds = vec![std::fs::read(common::fixture("hf/safetensors/config.json")).unwrap()];
    let config = model.join("config.json");
    fuzz::fuzz(
        "wav2vec2_config",
        &corpus("wav2vec2_config"),
        seeds,
        300,
        |bytes| {
            std::fs::write(&config, bytes).unwrap();
            let Ok((_, c)) = checkpoint::load_wav2vec2_from(model.to_str().unwrap(), None) else {
                return;
            };
            // What loads has a frame step and a receptive field, without overflow, and a layer norm
            // that divides by something.
            assert!(c.hop() >= 1 && c.receptive_field() >= 1);
            assert!(c.layer_norm_eps.is_finite() && c.layer_norm_eps > 0.0);
        },
    );
}
