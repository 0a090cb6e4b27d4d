//! Damaged or mismatched checkpoints give errors that name the problem, never a panic.

mod common;
use common::fixture;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use emoface_neural::EmoFace;
use emoface_neural::checkpoint::{self, Source};

fn error_of(path: &Path) -> String {
    match EmoFace::load(path) {
        Ok(_) => panic!("{} loaded", path.display()),
        Err(e) => e.to_string(),
    }
}

/// The tiny model's tensors, edited, as a safetensors file without metadata (so, as a reference
/// checkpoint would be read).
fn edited(dir: &Path, edit: impl FnOnce(&mut HashMap<String, Tensor>)) -> PathBuf {
    let mut t: HashMap<String, Tensor> = candle_core::pickle::read_all(fixture("tiny_b.pth"))
        .unwrap()
        .into_iter()
        .collect();
    edit(&mut t);
    let path = dir.join("edited.safetensors");
    candle_core::safetensors::save(&t, &path).unwrap();
    path
}

#[test]
fn truncated_pth() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture("tiny_b.pth")).unwrap();
    let path = dir.path().join("cut.pth");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = error_of(&path);
    assert!(e.contains("truncated"), "{e}");
}

#[test]
fn truncated_safetensors() {
    let dir = tempfile::tempdir().unwrap();
    let full = edited(dir.path(), |_| {});
    let bytes = std::fs::read(&full).unwrap();
    let path = dir.path().join("cut.safetensors");
    std::fs::write(&path, &bytes[..bytes.len() - 1000]).unwrap();
    let e = error_of(&path);
    assert!(e.contains("invalid safetensors"), "{e}");
}

#[test]
fn random_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("noise.pth");
    let bytes: Vec<u8> = (0..4096u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    std::fs::write(&path, bytes).unwrap();
    let e = error_of(&path);
    assert!(
        e.contains("neither a PyTorch .pth (zip) nor a safetensors file"),
        "{e}"
    );
}

#[test]
fn missing_file() {
    let e = error_of(Path::new("/nonexistent/model.pth"));
    assert!(e.contains("cannot read /nonexistent/model.pth"), "{e}");
}

#[test]
fn missing_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let path = edited(dir.path(), |t| {
        t.remove("encoder.layers.1.norm2.bias");
    });
    let e = error_of(&path);
    assert_eq!(e, "checkpoint lacks tensor encoder.layers.1.norm2.bias");
}

#[test]
fn missing_half_of_a_weight_norm_pair() {
    let dir = tempfile::tempdir().unwrap();
    let path = edited(dir.path(), |t| {
        t.remove("audio_encoder.encoder.pos_conv_embed.conv.weight_v");
    });
    let e = error_of(&path);
    assert!(
        e.contains("audio_encoder.encoder.pos_conv_embed.conv.weight_v"),
        "{e}"
    );
}

#[test]
fn extra_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let path = edited(dir.path(), |t| {
        t.insert(
            "decoder.bias".into(),
            Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap(),
        );
    });
    let e = error_of(&path);
    assert_eq!(
        e,
        "checkpoint has tensors this model does not use: decoder.bias"
    );
}

#[test]
fn wrong_shape() {
    let dir = tempfile::tempdir().unwrap();
    let path = edited(dir.path(), |t| {
        let w = Tensor::zeros((174, 63), candle_core::DType::F32, &Device::Cpu).unwrap();
        t.insert("out_fn.weight".into(), w);
    });
    let e = error_of(&path);
    assert_eq!(
        e,
        "tensor out_fn.weight has shape [174, 63], expected [174, 64]"
    );
}

/// A weight that is NaN (the checkpoint fuzz target flipped one in): the model loads, and the
/// engine refuses the frames it computes, naming the cause, offline and live.
#[test]
fn non_finite_weights_are_refused_by_the_engine() {
    use emoface::engine::Engine;
    let dir = tempfile::tempdir().unwrap();
    let path = edited(dir.path(), |t| {
        let w = &t["out_fn.bias"];
        let mut v = w.to_vec1::<f32>().unwrap();
        v[3] = f32::NAN;
        let nan = Tensor::from_vec(v, w.dims(), &Device::Cpu).unwrap();
        t.insert("out_fn.bias".into(), nan);
    });
    let engine = emoface_neural::NeuralEngine::new(
        EmoFace::load(&path).unwrap(),
        emoface_neural::LongAudio::Exact,
    )
    .unwrap();
    let speech = emoface::audio::Speech::from_samples_16k(vec![0.1; 4000]).unwrap();
    let e = engine
        .animate(&speech, &emoface::Emotion::Sad.into())
        .unwrap_err()
        .to_string();
    assert!(e.contains("NaN") && e.contains("not all finite"), "{e}");
    let mut stream = engine.stream(emoface::Emotion::Sad.into()).unwrap();
    let live = stream
        .push(&[0.1; 16_000])
        .and_then(|_| stream.finish())
        .unwrap_err()
        .to_string();
    assert!(live.contains("not all finite"), "{live}");
}

#[test]
fn bad_metadata_config() {
    let dir = tempfile::tempdir().unwrap();
    let w = checkpoint::load(&fixture("tiny_b.pth")).unwrap();
    let mut config = EmoFace::from_weights(&w).unwrap().config().clone();
    config.d_model = 96;
    let path = dir.path().join("m.safetensors");
    checkpoint::save_safetensors(&w.tensors().unwrap(), &config, &path).unwrap();
    let e = error_of(&path);
    assert!(e.contains("has shape") && e.contains("expected"), "{e}");
}

/// Sizes in a checkpoint's metadata that would divide by zero or normalise by nothing (issue 18):
/// refused, named, before any layer is built.
#[test]
fn metadata_sizes_that_cannot_work_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let w = checkpoint::load(&fixture("tiny_b.pth")).unwrap();
    let good = serde_json::to_value(EmoFace::from_weights(&w).unwrap().config()).unwrap();
    let tensors = w.tensors().unwrap();
    let cases: Vec<(&str, serde_json::Value, &str)> = vec![
        ("/audio/conv_stride/0", 0.into(), "conv_stride[0] is 0"),
        ("/audio/conv_kernel/3", 0.into(), "conv_kernel[3] is 0"),
        (
            "/audio/conv_stride/1",
            (1u64 << 40).into(),
            "conv_stride[1]",
        ),
        (
            "/audio/conv_stride",
            serde_json::json!([4000, 4000, 4000, 4000, 4000, 4000, 4000]),
            "conv strides",
        ),
        ("/layer_norm_eps", (-1e30).into(), "layer_norm_eps is -1e30"),
        (
            "/audio/layer_norm_eps",
            0.0.into(),
            "audio.layer_norm_eps is 0.0",
        ),
        ("/audio/layer_norm_eps", 1e300.into(), "at most 1"),
        ("/ffn_dim", 0.into(), "ffn_dim must be at least 1"),
    ];
    for (pointer, value, needle) in cases {
        let mut config = good.clone();
        *config.pointer_mut(pointer).unwrap() = value;
        let metadata = HashMap::from([(
            emoface_neural::config::METADATA_CONFIG.to_string(),
            config.to_string(),
        )]);
        let path = dir.path().join("m.safetensors");
        let data: Vec<(&str, Tensor)> = tensors.iter().map(|(k, t)| (*k, t.clone())).collect();
        safetensors::tensor::serialize_to_file(data, Some(metadata), &path).unwrap();
        let e = error_of(&path);
        assert!(e.contains(needle), "{pointer}: {e}");
    }
    // Nor does the library write such a file.
    let mut config = EmoFace::from_weights(&w).unwrap().config().clone();
    config.layer_norm_eps = f64::NAN;
    let path = dir.path().join("nan.safetensors");
    let e = checkpoint::save_safetensors(&tensors, &config, &path).unwrap_err();
    assert!(e.to_string().contains("layer_norm_eps"), "{e}");
    assert!(!path.exists());
}

/// `torch.save({"model": {...}, "epoch": 3})` is read from its key, and says so.
#[test]
fn nested_state_dict_is_found_and_reported() {
    let w = checkpoint::load(&fixture("nested.pth")).unwrap();
    assert_eq!(
        w.source,
        Source::Pth {
            nested_key: Some("model".into())
        }
    );
    assert_eq!(w.shape("in_fn.bias"), Some(&[3][..]));
}

#[test]
fn dict_without_tensors() {
    let e = error_of(&fixture("no_tensors.pth"));
    assert!(
        e.contains("no tensors at the top level") && e.contains("\"epoch\""),
        "{e}"
    );
}
