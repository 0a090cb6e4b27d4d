//! Fresh parameters have the reference checkpoint's key tree and PyTorch's initial statistics, build
//! the network in both forms, and take wav2vec 2.0 from a Hugging Face checkpoint.
//!
//! `tests/fixtures/init_stats.json` (scripts/make_train_fixtures.py, torch 2.16, transformers
//! 4.52.4) holds every state_dict tensor of a freshly constructed reference model, base and tiny
//! sizes, with its shape, mean and standard deviation; and for the tiny size the same statistics
//! of every tensor's values pooled over 256 seeds, so that small tensors are held to a few percent.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use emoface_neural::checkpoint::load_wav2vec2;
use emoface_neural::{EmoFace, EmoFaceConfig, Form, Precision};
use emoface_train::init::{Params, is_trained, tiny_config};

#[derive(serde::Deserialize)]
struct Stat {
    shape: Vec<usize>,
    mean: f64,
    std: f64,
}

fn torch_stats(which: &str) -> BTreeMap<String, Stat> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/init_stats.json");
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    serde_json::from_value(doc[which].clone()).unwrap()
}

fn moments(data: &[f32]) -> (f64, f64) {
    let n = data.len() as f64;
    let mean = data.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    let var = data
        .iter()
        .map(|&x| (f64::from(x) - mean).powi(2))
        .sum::<f64>()
        / n;
    (mean, var.sqrt())
}

fn assert_moments(what: &str, (mean, std): (f64, f64), torch: &Stat, tol_mean: f64, tol_std: f64) {
    assert!(
        (std - torch.std).abs() <= tol_std,
        "{what}: std {std} against torch's {} (within {tol_std:.2e})",
        torch.std
    );
    assert!(
        (mean - torch.mean).abs() <= tol_mean,
        "{what}: mean {mean} against torch's {} (within {tol_mean:.2e})",
        torch.mean
    );
}

fn compare(which: &str, config: &EmoFaceConfig) {
    let ours = Params::fresh(config, 0).unwrap();
    let torch = torch_stats(which);
    let ours_keys: Vec<&String> = ours.tensors.keys().collect();
    let torch_keys: Vec<&String> = torch.keys().collect();
    assert_eq!(ours_keys, torch_keys, "{which}: key trees differ");
    for (name, t) in &ours.tensors {
        let s = &torch[name];
        assert_eq!(t.shape, s.shape, "{which}: {name}");
        if name.starts_with("out_fn.") {
            // The reference zeroes it before training.
            assert!(t.data.iter().all(|&x| x == 0.0), "{name}");
            continue;
        }
        let (mean, std) = moments(&t.data);
        let n = t.data.len() as f64;
        // Sampling noise of two independent draws of n values (5 sigma of their difference).
        let tol_std = s.std * (0.02 + 4.0 / n.sqrt()) + 1e-7;
        let tol_mean = 7.0 * s.std.max(std) / n.sqrt() + 1e-6;
        assert_moments(
            &format!("{which}: {name}"),
            (mean, std),
            s,
            tol_mean,
            tol_std,
        );
    }
}

#[test]
fn base_parameters_match_torchs_key_tree_and_initialisation() {
    compare("base", &EmoFaceConfig::base(Form::Reference));
}

#[test]
fn tiny_parameters_match_torchs_key_tree_and_initialisation() {
    compare("tiny", &tiny_config(Form::Reference));
}

/// The tiny preset's values pooled over torch's seeds, against ours pooled over as many: with
/// `N` values per tensor, the spread within 4 / sqrt(N) of torch's (4 sigma of the difference of
/// two sample deviations), the mean within 7 sigma of the difference.
#[test]
fn tiny_initialisation_pooled_over_seeds_matches_torchs() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/init_stats.json");
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    let seeds = doc["seeds"].as_u64().unwrap();
    let torch = torch_stats("tiny_pooled");
    let config = tiny_config(Form::Reference);
    let mut pooled: BTreeMap<String, Vec<f32>> = BTreeMap::new();
    for seed in 0..seeds {
        for (name, t) in Params::fresh(&config, seed).unwrap().tensors {
            pooled.entry(name).or_default().extend(t.data);
        }
    }
    assert_eq!(
        pooled.keys().collect::<Vec<_>>(),
        torch.keys().collect::<Vec<_>>()
    );
    let mut worst = (0f64, String::new());
    for (name, data) in &pooled {
        if name.starts_with("out_fn.") || name == "pos_encoder.pe" {
            // Zeroed before training by the reference; a fixed table.
            continue;
        }
        let s = &torch[name];
        let (mean, std) = moments(data);
        let n = data.len() as f64;
        let tol_std = 4.0 * s.std / n.sqrt() + 1e-7;
        let tol_mean = 7.0 * s.std.max(std) / n.sqrt() + 1e-7;
        if s.std > 0.0 {
            let rel = (std - s.std).abs() / s.std;
            if rel > worst.0 {
                worst = (rel, name.clone());
            }
        }
        assert_moments(
            &format!("{name} ({n} values)"),
            (mean, std),
            s,
            tol_mean,
            tol_std,
        );
    }
    eprintln!(
        "{seeds} seeds: worst spread difference {:.2}% ({})",
        worst.0 * 100.0,
        worst.1
    );
}

#[test]
fn audio2rig_layers_start_as_copies_as_in_torch() {
    let p = Params::fresh(&tiny_config(Form::Reference), 5).unwrap();
    let t = |n: &str| &p.tensors[n].data;
    assert_eq!(
        t("encoder.layers.0.linear1.weight"),
        t("encoder.layers.1.linear1.weight")
    );
    assert_ne!(
        t("audio_encoder.encoder.layers.0.attention.q_proj.weight"),
        t("audio_encoder.encoder.layers.1.attention.q_proj.weight")
    );
}

#[test]
fn the_seed_fixes_the_parameters() {
    let c = tiny_config(Form::Reference);
    assert_eq!(Params::fresh(&c, 1).unwrap(), Params::fresh(&c, 1).unwrap());
    assert_ne!(Params::fresh(&c, 1).unwrap(), Params::fresh(&c, 2).unwrap());
}

#[test]
fn fresh_parameters_build_the_network_in_both_forms() {
    for config in [
        tiny_config(Form::Reference),
        EmoFaceConfig::base(Form::Reference),
    ] {
        let p = Params::fresh(&config, 0).unwrap();
        for form in [Form::Reference, Form::Intended] {
            let c = EmoFaceConfig {
                form,
                ..config.clone()
            };
            let w = p.to_weights(&c).unwrap();
            let model = EmoFace::with_config(&w, c, Precision::F32).unwrap();
            let weights = vec![[0f32, 0., 0., 1., 0., 0., 0.]; 6];
            let y = model.forward(&vec![0.1f32; 1700], &weights).unwrap();
            assert_eq!(y.dims(), [6, 174]);
            // out_fn starts at zero.
            let v = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert!(v.iter().all(|&x| x == 0.0));
        }
        assert!(p.trained_count() < p.parameter_count());
    }
}

#[test]
fn frozen_and_buffer_tensors_are_not_trained_the_rest_is() {
    assert!(!is_trained(
        "audio_encoder.feature_extractor.conv_layers.0.conv.weight"
    ));
    assert!(!is_trained(
        "audio_encoder.feature_extractor.conv_layers.0.layer_norm.bias"
    ));
    assert!(!is_trained("pos_encoder.pe"));
    // SpecAugment's vector is a parameter; the reference freezes only the feature extractor.
    assert!(is_trained("audio_encoder.masked_spec_embed"));
    assert!(is_trained(
        "audio_encoder.feature_projection.projection.weight"
    ));
    assert!(is_trained(
        "audio_encoder.encoder.pos_conv_embed.conv.parametrizations.weight.original1"
    ));
    assert!(is_trained("encoder.layers.0.self_attn.in_proj_weight"));
}

fn hf_fixture(layout: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface-neural/tests/fixtures/hf")
        .join(layout)
}

#[test]
fn wav2vec2_comes_from_a_hugging_face_checkpoint() {
    let config = tiny_config(Form::Reference);
    for layout in ["safetensors", "bin", "ctc"] {
        let dir = hf_fixture(layout);
        let (w, hf) = load_wav2vec2(dir.to_str().unwrap()).unwrap();
        let mut p = Params::fresh(&config, 0).unwrap();
        let fresh = p.clone();
        let missing = p.load_wav2vec2(&w, &hf, &config).unwrap();
        assert!(missing.len() <= 1, "{layout}: {missing:?}");
        // Every wav2vec 2.0 tensor it has is taken over; nothing else changes.
        let theirs = w.tensors().unwrap();
        for (name, t) in &p.tensors {
            let Some(key) = name.strip_prefix("audio_encoder.") else {
                assert_eq!(t, &fresh.tensors[name], "{name} changed");
                continue;
            };
            if let Some(v) = theirs.get(key) {
                let v = v.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                assert_eq!(t.data, v, "{layout}: {name}");
            }
        }
        // The stored weight-norm pair gives back the checkpoint's effective weight.
        let rebuilt = p.to_weights(&config).unwrap();
        let key = "audio_encoder.encoder.pos_conv_embed.conv.weight";
        let a = rebuilt.tensors().unwrap()[key]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let b = theirs["encoder.pos_conv_embed.conv.weight"]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let diff = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(
            diff < 1e-6,
            "{layout}: weight norm round trip off by {diff}"
        );
        EmoFace::with_config(&rebuilt, config.clone(), Precision::F32).unwrap();
    }
}

#[test]
fn a_wav2vec2_checkpoint_of_other_sizes_is_refused() {
    let (w, hf) = load_wav2vec2(hf_fixture("safetensors").to_str().unwrap()).unwrap();
    let config = EmoFaceConfig::base(Form::Reference);
    let mut p = Params::fresh(&tiny_config(Form::Reference), 0).unwrap();
    let e = p.load_wav2vec2(&w, &hf, &config).unwrap_err().to_string();
    assert!(
        e.contains("sizes") && e.contains("width 32") && e.contains("width 768"),
        "{e}"
    );
}
