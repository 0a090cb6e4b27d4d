//! The Rust network against PyTorch's outputs for the same weights (tests/fixtures, made by
//! scripts/make_neural_fixtures.py): max abs difference <= 1e-4 before post-processing.

mod common;
use common::{fixture, max_abs_diff};

use std::collections::HashMap;

use candle_core::{Device, Tensor};
use emoface::emotion::EmotionWeights;
use emoface_neural::checkpoint::{self, Source};
use emoface_neural::{EmoFace, Form, LongAudio, NeuralEngine};

const TOLERANCE: f32 = 1e-4;
const CASES: usize = 4;

fn read(name: &str) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(fixture(name), &Device::Cpu).expect("fixture readable")
}

struct Case {
    raw: Vec<f32>,
    weights: Vec<EmotionWeights>,
}

fn cases() -> Vec<Case> {
    let t = read("cases.safetensors");
    (0..CASES)
        .map(|i| {
            let w = t[&format!("case{i}.weights")].to_vec2::<f32>().unwrap();
            Case {
                raw: t[&format!("case{i}.raw")].to_vec1().unwrap(),
                weights: w.into_iter().map(|r| r.try_into().unwrap()).collect(),
            }
        })
        .collect()
}

/// Every case of a model against PyTorch; returns the worst difference.
fn check(model: &EmoFace, outputs: &str, form: Form) -> f32 {
    let expected = read(outputs);
    let mut worst = 0f32;
    for (i, case) in cases().iter().enumerate() {
        let x = emoface::audio::normalise(&case.raw);
        let y = model.forward(&x, &case.weights).unwrap();
        let d = max_abs_diff(&y, &expected[&format!("case{i}.{}", form.name())]);
        eprintln!(
            "{outputs} case {i} {}: T = {}, max abs diff {d:.3e}",
            form.name(),
            case.weights.len()
        );
        assert!(d <= TOLERANCE, "case {i}: {d} > {TOLERANCE}");
        worst = worst.max(d);
    }
    worst
}

#[test]
fn reference_form_newer_weight_norm_layout() {
    let model = EmoFace::load(&fixture("tiny_a.pth")).unwrap();
    assert_eq!(model.config().form, Form::Reference);
    assert_eq!(model.config().audio.num_attention_heads, 2);
    check(&model, "tiny_a_outputs.safetensors", Form::Reference);
}

/// Column-major matrices, vectors at an offset in a larger storage and an f64 vector: read as
/// torch stores them, they give the same outputs.
#[test]
fn torch_storage_layouts_read_as_stored() {
    let model = EmoFace::load(&fixture("tiny_a_views.pth")).unwrap();
    check(&model, "tiny_a_outputs.safetensors", Form::Reference);
}

#[test]
fn reference_form_older_weight_norm_layout() {
    let w = checkpoint::load(&fixture("tiny_b.pth")).unwrap();
    assert!(w.legacy_weight_norm);
    let model = EmoFace::from_weights(&w).unwrap();
    assert_eq!(model.config().audio.num_hidden_layers, 2);
    check(&model, "tiny_b_outputs.safetensors", Form::Reference);
}

/// The same weights saved as this project's safetensors with the intended form in the metadata.
#[test]
fn intended_form_from_safetensors_metadata() {
    let w = checkpoint::load(&fixture("tiny_a.pth")).unwrap();
    let mut config = EmoFace::from_weights(&w).unwrap().config().clone();
    config.form = Form::Intended;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("intended.safetensors");
    checkpoint::save_safetensors(&w.tensors().unwrap(), &config, &path).unwrap();
    let loaded = checkpoint::load(&path).unwrap();
    assert_eq!(loaded.source, Source::Safetensors);
    let model = EmoFace::from_weights(&loaded).unwrap();
    assert_eq!(model.config(), &config);
    check(&model, "tiny_a_outputs.safetensors", Form::Intended);
}

/// `convert`'s round trip: the reference form survives safetensors unchanged.
#[test]
fn safetensors_round_trip_keeps_the_reference_outputs() {
    for (pth, outputs) in [
        ("tiny_a.pth", "tiny_a_outputs.safetensors"),
        ("tiny_b.pth", "tiny_b_outputs.safetensors"),
    ] {
        let w = checkpoint::load(&fixture(pth)).unwrap();
        let config = EmoFace::from_weights(&w).unwrap().config().clone();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.safetensors");
        checkpoint::save_safetensors(&w.tensors().unwrap(), &config, &path).unwrap();
        let model = EmoFace::load(&path).unwrap();
        check(&model, outputs, Form::Reference);
    }
}

/// A safetensors file whose data starts off a 4-byte boundary (its header one byte longer) cannot
/// be read in place as f32: its weights are copied, and the outputs are the same.
#[test]
fn misaligned_safetensors_data_is_copied_not_read_in_place() {
    let w = checkpoint::load(&fixture("tiny_a.pth")).unwrap();
    let config = EmoFace::from_weights(&w).unwrap().config().clone();
    let dir = tempfile::tempdir().unwrap();
    let aligned = dir.path().join("aligned.safetensors");
    checkpoint::save_safetensors(&w.tensors().unwrap(), &config, &aligned).unwrap();
    let bytes = std::fs::read(&aligned).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header = bytes[8..8 + n].to_vec();
    header.push(b' ');
    let mut shifted = (header.len() as u64).to_le_bytes().to_vec();
    shifted.extend(&header);
    shifted.extend(&bytes[8 + n..]);
    let path = dir.path().join("shifted.safetensors");
    std::fs::write(&path, shifted).unwrap();
    assert_eq!((8 + header.len()) % 4, 1, "the data must start misaligned");
    let model = EmoFace::load(&path).unwrap();
    check(&model, "tiny_a_outputs.safetensors", Form::Reference);
}

/// The engine path (Speech, EmotionTrack, normalisation inside) gives the same frames.
#[test]
fn engine_matches_for_a_constant_emotion() {
    use emoface::engine::Engine;
    let model = EmoFace::load(&fixture("tiny_a.pth")).unwrap();
    let engine = NeuralEngine::new(model, LongAudio::Exact).unwrap();
    let case = &cases()[1];
    let speech = emoface::audio::Speech::from_samples_16k(case.raw.clone()).unwrap();
    let anim = engine
        .animate(&speech, &emoface::Emotion::Sad.into())
        .unwrap();
    let expected = read("tiny_a_outputs.safetensors")["case1.reference"]
        .to_vec2::<f32>()
        .unwrap();
    assert_eq!(anim.len(), expected.len());
    for (a, b) in anim.frames().iter().zip(&expected) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= TOLERANCE);
        }
    }
}

/// The same weights as variables (as training holds them): every block then runs on candle's
/// differentiable ops instead of this crate's CPU kernels, and must give the same outputs; and a
/// gradient must reach every parameter the forward reads.
#[test]
fn differentiable_path_matches_and_reaches_every_parameter() {
    use candle_core::Var;
    let w = checkpoint::load(&fixture("tiny_a.pth")).unwrap();
    let reference = EmoFace::from_weights(&w).unwrap().config().clone();
    let vars: HashMap<String, Var> = w
        .tensors()
        .unwrap()
        .into_iter()
        .map(|(k, t)| (k.to_string(), Var::from_tensor(&t).unwrap()))
        .collect();
    let tensors = vars
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    let w = checkpoint::Weights::from_tensors(tensors, Source::Safetensors, None).unwrap();
    for form in [Form::Reference, Form::Intended] {
        let config = emoface_neural::EmoFaceConfig {
            form,
            ..reference.clone()
        };
        let model = EmoFace::with_config(&w, config, emoface_neural::Precision::F32).unwrap();
        check(&model, "tiny_a_outputs.safetensors", form);
        let case = &cases()[2];
        let y = model
            .forward(&emoface::audio::normalise(&case.raw), &case.weights)
            .unwrap();
        let grads = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        // Not read by the inference forward: SpecAugment's mask vector (training only) and the
        // stored positional table (a buffer, not a parameter).
        let unused = ["audio_encoder.masked_spec_embed", "pos_encoder.pe"];
        // The frozen conv feature extractor passes its output on as data, without a graph.
        let frozen = "audio_encoder.feature_extractor.";
        for (name, var) in &vars {
            if unused.contains(&name.as_str()) || name.starts_with(frozen) {
                continue;
            }
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{}: no gradient for {name}", form.name()));
            let norm: f32 = g.sqr().unwrap().sum_all().unwrap().to_scalar().unwrap();
            assert!(norm.is_finite(), "{name}: gradient {norm}");
        }
    }
}

/// The pieces a stream runs: the conv stack on raw (unnormalised) samples with layer 0's
/// statistics given and its epsilon scaled by the input's variance, then only some rows decoded.
/// Both forms must give PyTorch's rows of the whole-clip forward.
#[test]
fn raw_samples_and_a_range_of_rows_give_the_reference_rows() {
    use emoface_neural::audio_encoder::GROUP_NORM_EPS;
    use emoface_neural::model::interpolate_align_corners;
    let w = checkpoint::load(&fixture("tiny_a.pth")).unwrap();
    let expected = read("tiny_a_outputs.safetensors");
    for form in [Form::Reference, Form::Intended] {
        let mut config = EmoFace::from_weights(&w).unwrap().config().clone();
        config.form = form;
        let model = EmoFace::with_config(&w, config, emoface_neural::Precision::F32).unwrap();
        for (i, case) in cases().iter().enumerate() {
            let n = case.raw.len() as f64;
            let mean = case.raw.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
            let var = case
                .raw
                .iter()
                .map(|&x| (f64::from(x) - mean).powi(2))
                .sum::<f64>()
                / n;
            let extractor = model.feature_extractor();
            let mut moments = extractor.layer0_moments();
            extractor
                .add_layer0_moments(&case.raw, &mut moments)
                .unwrap();
            let conv = extractor
                .forward_with(&case.raw, &moments, GROUP_NORM_EPS * (var + 1e-7))
                .unwrap();
            let t = case.weights.len();
            let features = interpolate_align_corners(&conv, t).unwrap();
            let rows = t / 3..(2 * t / 3).max(t / 3 + 1);
            let y = model
                .decode_rows(&features, 0, &case.weights, rows.clone())
                .unwrap();
            let want = expected[&format!("case{i}.{}", form.name())]
                .narrow(0, rows.start, rows.len())
                .unwrap();
            let d = max_abs_diff(&y, &want);
            eprintln!("case {i} {} rows {rows:?} of {t}: {d:.3e}", form.name());
            assert!(d <= TOLERANCE, "case {i} {}: {d}", form.name());
        }
    }
    let model = EmoFace::from_weights(&w).unwrap();
    let case = &cases()[1];
    let f = model
        .features(&emoface::audio::normalise(&case.raw), case.weights.len())
        .unwrap();
    let t = case.weights.len();
    let backwards = std::ops::Range { start: 2, end: 1 };
    for rows in [0..0, backwards, 0..t + 1] {
        assert!(model.decode_rows(&f, 0, &case.weights, rows).is_err());
    }
}

/// The paper's ablations (an LSTM decoder, a fully connected decoder, no positional encoding)
/// against PyTorch (scripts/make_ablation_fixtures.py): safetensors with their config in the
/// metadata, both forms.
#[test]
fn ablations_match_pytorch() {
    let all = cases();
    for name in ["lstm", "fc", "no_pe"] {
        let w = checkpoint::load(&fixture(&format!("ablation_{name}.safetensors"))).unwrap();
        let stored = w.config.clone().expect("the fixture records its config");
        let expected = read(&format!("ablation_{name}_outputs.safetensors"));
        for form in [Form::Reference, Form::Intended] {
            let config = emoface_neural::EmoFaceConfig {
                form,
                ..stored.clone()
            };
            let model = EmoFace::with_config(&w, config, emoface_neural::Precision::F32).unwrap();
            for i in [0, 2] {
                let x = emoface::audio::normalise(&all[i].raw);
                let y = model.forward(&x, &all[i].weights).unwrap();
                let d = max_abs_diff(&y, &expected[&format!("case{i}.{}", form.name())]);
                eprintln!(
                    "ablation {name} case {i} {}: max abs diff {d:.3e}",
                    form.name()
                );
                assert!(d <= TOLERANCE, "{name} case {i} {}: {d}", form.name());
            }
        }
    }
}
