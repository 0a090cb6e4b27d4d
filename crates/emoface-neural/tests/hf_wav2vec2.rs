//! Hugging Face wav2vec 2.0 checkpoints load ([`checkpoint::load_wav2vec2`]) and run as PyTorch
//! runs them.
//!
//! The fixtures (tests/fixtures/hf, made by scripts/make_hf_fixtures.py with transformers 4.52.4)
//! are a tiny random `Wav2Vec2Model` with the BASE architecture options (group-norm feature
//! extractor, post-LN layers, convs without bias), saved by `save_pretrained` in each layout a
//! model directory comes in: `config.json` with `model.safetensors`, `config.json` with
//! `pytorch_model.bin` (torch zip), and a `Wav2Vec2ForCTC` (encoder under `wav2vec2.`, plus a CTC
//! head, which is dropped). A hub id `org/name` is found in the local hub cache
//! (`models--org--name/refs/main` and `snapshots/<hash>/`). Conv features and the last hidden state
//! match PyTorch's within 1e-4 for every layout. Checkpoints that cannot load (no weights, the
//! large "stable layer norm" architecture, broken JSON, an unknown hub id, a missing tensor) give an
//! error that says why, never a panic.

mod common;
use common::max_abs_diff;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use emoface_neural::audio_encoder::Wav2Vec2;
use emoface_neural::checkpoint::{self, Source, Weights};
use emoface_neural::{Precision, Wav2Vec2Config};

const TOLERANCE: f32 = 1e-4;
const CASES: usize = 3;

fn fixture(name: &str) -> PathBuf {
    common::fixture("hf").join(name)
}

fn read(path: &Path) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(path, &Device::Cpu).expect("fixture readable")
}

/// The sizes make_hf_fixtures.py gives the model.
fn fixture_config() -> Wav2Vec2Config {
    Wav2Vec2Config {
        conv_dim: vec![16, 24, 24, 32, 32, 32, 24],
        conv_kernel: vec![10, 3, 3, 3, 3, 2, 2],
        conv_stride: vec![5, 2, 2, 2, 2, 2, 2],
        hidden_size: 32,
        num_hidden_layers: 2,
        num_attention_heads: 2,
        intermediate_size: 64,
        num_conv_pos_embeddings: 16,
        num_conv_pos_embedding_groups: 4,
        layer_norm_eps: 1e-5,
    }
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

fn load_ok(model: &str, cache_root: Option<&Path>) -> (Weights, Wav2Vec2Config) {
    match checkpoint::load_wav2vec2_from(model, cache_root) {
        Ok(loaded) => loaded,
        Err(e) => panic!("{model} did not load: {e}"),
    }
}

fn load_err(model: &str, cache_root: Option<&Path>) -> String {
    match checkpoint::load_wav2vec2_from(model, cache_root) {
        Ok(_) => panic!("{model} loaded"),
        Err(e) => e.to_string(),
    }
}

/// Loads the network, checks that it used every tensor, and compares both stages with PyTorch on
/// every clip; returns the worst (features, hidden state) differences.
fn check(name: &str, weights: &Weights, config: &Wav2Vec2Config) -> (f32, f32) {
    assert_eq!(config, &fixture_config(), "{name}: parsed config");
    let model = match Wav2Vec2::load(&weights.pp(""), config, Precision::F32) {
        Ok(m) => m,
        Err(e) => panic!("{name}: {e}"),
    };
    // SpecAugment's mask vector is a training-only parameter; nothing else may be left over (a CTC
    // model's head must have been dropped with the `wav2vec2.` prefix).
    assert!(weights.get_optional("masked_spec_embed").unwrap().is_some());
    if let Err(e) = weights.finish() {
        panic!("{name}: {e}");
    }
    let expected = read(&fixture("outputs.safetensors"));
    let (mut worst_f, mut worst_h) = (0f32, 0f32);
    for i in 0..CASES {
        let raw: Vec<f32> = expected[&format!("case{i}.raw")].to_vec1().unwrap();
        let x = emoface::audio::normalise(&raw);
        let features = model.feature_extractor.forward(&x).unwrap();
        let hidden = model.encode(&features).unwrap();
        let df = max_abs_diff(&features, &expected[&format!("case{i}.features")]);
        let dh = max_abs_diff(&hidden, &expected[&format!("case{i}.hidden")]);
        eprintln!(
            "{name} case {i}: {} samples, {} frames: max abs diff features {df:.3e}, \
             last hidden state {dh:.3e}",
            raw.len(),
            features.dim(0).unwrap()
        );
        assert!(
            df <= TOLERANCE,
            "{name} case {i} features: {df} > {TOLERANCE}"
        );
        assert!(
            dh <= TOLERANCE,
            "{name} case {i} hidden: {dh} > {TOLERANCE}"
        );
        worst_f = worst_f.max(df);
        worst_h = worst_h.max(dh);
    }
    (worst_f, worst_h)
}

#[test]
fn safetensors_directory_matches_pytorch() {
    let (w, c) = load_ok(path_str(&fixture("safetensors")), None);
    assert_eq!(w.source, Source::Safetensors);
    // transformers >= 4.4x stores the positional conv's weight norm as a parametrization.
    assert!(!w.legacy_weight_norm);
    check("safetensors", &w, &c);
}

#[test]
fn pytorch_bin_directory_matches_pytorch() {
    let (w, c) = load_ok(path_str(&fixture("bin")), None);
    assert_eq!(w.source, Source::Pth { nested_key: None });
    check("bin", &w, &c);
}

#[test]
fn ctc_model_loads_its_encoder() {
    let (w, c) = load_ok(path_str(&fixture("ctc")), None);
    assert!(
        w.names()
            .all(|k| !k.starts_with("wav2vec2.") && !k.starts_with("lm_head")),
        "prefix stripped and head dropped"
    );
    check("ctc", &w, &c);
}

/// Copies a fixture directory into a hub cache as the hub lays it out: files in `blobs/`, the
/// snapshot's entries linking to them (copies where links are not available).
fn hub_cache(root: &Path, repo: &str, fixture_dir: &str, snapshot: &str) {
    let repo_dir = root.join(format!("models--{}", repo.replace('/', "--")));
    let snap = repo_dir.join("snapshots").join(snapshot);
    std::fs::create_dir_all(repo_dir.join("refs")).unwrap();
    std::fs::create_dir_all(repo_dir.join("blobs")).unwrap();
    std::fs::create_dir_all(&snap).unwrap();
    std::fs::write(repo_dir.join("refs/main"), snapshot).unwrap();
    for (i, entry) in std::fs::read_dir(fixture(fixture_dir)).unwrap().enumerate() {
        let entry = entry.unwrap();
        let blob = repo_dir.join("blobs").join(format!("blob{i}"));
        std::fs::copy(entry.path(), &blob).unwrap();
        let link = snap.join(entry.file_name());
        #[cfg(unix)]
        std::os::unix::fs::symlink(Path::new("../../blobs").join(format!("blob{i}")), &link)
            .unwrap();
        #[cfg(not(unix))]
        std::fs::copy(&blob, &link).unwrap();
    }
}

#[test]
fn hub_id_found_in_the_cache() {
    let cache = tempfile::tempdir().unwrap();
    let snapshot = "0123456789abcdef0123456789abcdef01234567";
    hub_cache(cache.path(), "tiny-org/tiny-w2v", "safetensors", snapshot);
    let dir = checkpoint::resolve_hub("tiny-org/tiny-w2v", Some(cache.path())).unwrap();
    assert!(
        dir.ends_with(Path::new("snapshots").join(snapshot)),
        "{dir:?}"
    );
    let (w, c) = load_ok("tiny-org/tiny-w2v", Some(cache.path()));
    check("hub cache", &w, &c);
}

#[test]
fn unknown_hub_id() {
    let cache = tempfile::tempdir().unwrap();
    let e = load_err("no-such-org/no-such-model", Some(cache.path()));
    assert!(e.contains("not in the hub cache"), "{e}");
    assert!(e.contains("models--no-such-org--no-such-model"), "{e}");
    let e = load_err("no-such-org/no-such-model", None);
    assert!(e.contains("no hub cache"), "{e}");
    // refs/main names a snapshot that is not there.
    let repo = cache.path().join("models--org--gone");
    std::fs::create_dir_all(repo.join("refs")).unwrap();
    std::fs::write(repo.join("refs/main"), "deadbeef").unwrap();
    let e = load_err("org/gone", Some(cache.path()));
    assert!(e.contains("snapshot missing"), "{e}");
}

/// A copy of a fixture directory, edited.
fn edited_dir(from: &str, edit: impl FnOnce(&Path)) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(fixture(from)).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), dir.path().join(entry.file_name())).unwrap();
    }
    edit(dir.path());
    dir
}

fn edit_config(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("config.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

#[test]
fn directory_without_weights() {
    let dir = edited_dir("safetensors", |d| {
        std::fs::remove_file(d.join("model.safetensors")).unwrap();
    });
    let e = load_err(path_str(dir.path()), None);
    assert!(
        e.contains("neither model.safetensors nor pytorch_model.bin"),
        "{e}"
    );
}

#[test]
fn directory_without_config() {
    let dir = edited_dir("safetensors", |d| {
        std::fs::remove_file(d.join("config.json")).unwrap();
    });
    let e = load_err(path_str(dir.path()), None);
    assert!(e.contains("config.json"), "{e}");
}

#[test]
fn stable_layer_norm_architecture_is_refused() {
    // wav2vec2-large-lv60 and its kin: pre-LN layers, layer-norm feature extractor, conv biases.
    let variants: [(&str, serde_json::Value); 3] = [
        ("do_stable_layer_norm", true.into()),
        ("feat_extract_norm", "layer".into()),
        ("conv_bias", true.into()),
    ];
    for (key, value) in variants {
        let dir = edited_dir("safetensors", |d| {
            edit_config(d, |v| v[key] = value.clone());
        });
        let e = load_err(path_str(dir.path()), None);
        assert!(
            e.contains("only the wav2vec 2.0 BASE architecture"),
            "{key}: {e}"
        );
        assert!(e.contains("config.json"), "{key}: {e}");
    }
}

#[test]
fn invalid_config() {
    let dir = edited_dir("safetensors", |d| {
        std::fs::write(d.join("config.json"), "{\"hidden_size\": 32,").unwrap();
    });
    let e = load_err(path_str(dir.path()), None);
    assert!(e.contains("invalid JSON"), "{e}");
    assert!(e.contains("config.json"), "{e}");
    // Valid JSON with a size missing, and sizes that do not fit together.
    let dir = edited_dir("safetensors", |d| {
        edit_config(d, |v| {
            v.as_object_mut().unwrap().remove("intermediate_size");
        });
    });
    let e = load_err(path_str(dir.path()), None);
    assert!(e.contains("intermediate_size"), "{e}");
    let dir = edited_dir("safetensors", |d| {
        edit_config(d, |v| v["num_attention_heads"] = 5.into());
    });
    let e = load_err(path_str(dir.path()), None);
    assert!(e.contains("head"), "{e}");
}

#[test]
fn missing_tensor_is_named() {
    let missing = "encoder.layers.1.attention.k_proj.weight";
    let dir = edited_dir("safetensors", |d| {
        let path = d.join("model.safetensors");
        let mut t = read(&path);
        t.remove(missing).unwrap();
        candle_core::safetensors::save(&t, &path).unwrap();
    });
    let (w, c) = load_ok(path_str(dir.path()), None);
    match Wav2Vec2::load(&w.pp(""), &c, Precision::F32) {
        Ok(_) => panic!("loaded without {missing}"),
        Err(e) => {
            let e = e.to_string();
            assert!(e.contains(missing), "{e}");
        }
    }
}
