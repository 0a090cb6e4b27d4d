//! Hugging Face wav2vec 2.0 models: a directory, or a hub id in the local hub cache.

use std::path::{Path, PathBuf};

use super::safetensors::load_safetensors;
use super::{Weights, bad, load};
use crate::config::Wav2Vec2Config;
use crate::error::NeuralError;

/// A Hugging Face wav2vec 2.0 model: a directory, or a hub id found in the local hub cache
/// ([`hub_cache_root`]).
pub fn load_wav2vec2(model: &str) -> Result<(Weights, Wav2Vec2Config), NeuralError> {
    load_wav2vec2_from(model, hub_cache_root().as_deref())
}

/// [`load_wav2vec2`] with the hub cache root given (`None`: a hub id is not looked up).
pub fn load_wav2vec2_from(
    model: &str,
    cache_root: Option<&Path>,
) -> Result<(Weights, Wav2Vec2Config), NeuralError> {
    let dir = resolve_hub(model, cache_root)?;
    let config_path = dir.join("config.json");
    let text = std::fs::read_to_string(&config_path).map_err(|source| NeuralError::Io {
        path: config_path.clone(),
        source,
    })?;
    let config = parse_hf_config(&text).map_err(|detail| bad(&config_path, detail))?;
    let st = dir.join("model.safetensors");
    let bin = dir.join("pytorch_model.bin");
    let mut w = if st.exists() {
        load_safetensors(&st)?
    } else if bin.exists() {
        load(&bin)?
    } else {
        return Err(bad(
            &dir,
            "neither model.safetensors nor pytorch_model.bin in the directory",
        ));
    };
    // Wav2Vec2ForCTC / ForPreTraining keep the encoder under `wav2vec2.`; their heads are not ours.
    if w.tensors.keys().any(|k| k.starts_with("wav2vec2.")) {
        w.strip_prefix("wav2vec2.");
    }
    Ok((w, config))
}

fn parse_hf_config(text: &str) -> Result<Wav2Vec2Config, String> {
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("invalid JSON: {e}"))?;
    let get = |k: &str| v.get(k).ok_or_else(|| format!("no {k:?}"));
    let num = |k: &str| {
        get(k)?
            .as_u64()
            .map(|x| x as usize)
            .ok_or_else(|| format!("{k:?} is not a count"))
    };
    let list = |k: &str| -> Result<Vec<usize>, String> {
        get(k)?
            .as_array()
            .and_then(|a| a.iter().map(|x| x.as_u64().map(|x| x as usize)).collect())
            .ok_or_else(|| format!("{k:?} is not a list of counts"))
    };
    let text_is = |k: &str, want: &str| v.get(k).and_then(|x| x.as_str()).is_none_or(|x| x == want);
    if !text_is("feat_extract_norm", "group")
        || v.get("do_stable_layer_norm").and_then(|x| x.as_bool()) == Some(true)
        || v.get("conv_bias").and_then(|x| x.as_bool()) == Some(true)
    {
        return Err(
            "only the wav2vec 2.0 BASE architecture is supported (feat_extract_norm \"group\", \
                    do_stable_layer_norm false, conv_bias false), as EmoFace uses"
                .into(),
        );
    }
    if !text_is("hidden_act", "gelu") || !text_is("feat_extract_activation", "gelu") {
        return Err("only GELU activations are supported".into());
    }
    let config = Wav2Vec2Config {
        conv_dim: list("conv_dim")?,
        conv_kernel: list("conv_kernel")?,
        conv_stride: list("conv_stride")?,
        hidden_size: num("hidden_size")?,
        num_hidden_layers: num("num_hidden_layers")?,
        num_attention_heads: num("num_attention_heads")?,
        intermediate_size: num("intermediate_size")?,
        num_conv_pos_embeddings: num("num_conv_pos_embeddings")?,
        num_conv_pos_embedding_groups: num("num_conv_pos_embedding_groups")?,
        layer_norm_eps: get("layer_norm_eps")?
            .as_f64()
            .ok_or("\"layer_norm_eps\" is not a number")?,
    };
    config.validate().map_err(|e| e.to_string())?;
    Ok(config)
}

/// The local Hugging Face hub cache: `$HF_HUB_CACHE`, `$HF_HOME/hub` or
/// `~/.cache/huggingface/hub`, the first that is set.
pub fn hub_cache_root() -> Option<PathBuf> {
    std::env::var_os("HF_HUB_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HF_HOME").map(|h| PathBuf::from(h).join("hub")))
        .or_else(|| {
            std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/huggingface/hub"))
        })
}

/// A directory as given, or `org/name` in the hub cache rooted at `cache_root`:
/// `models--org--name/snapshots/<refs/main>`.
pub fn resolve_hub(model: &str, cache_root: Option<&Path>) -> Result<PathBuf, NeuralError> {
    let path = PathBuf::from(model);
    if path.is_dir() {
        return Ok(path);
    }
    let cache = cache_root.ok_or_else(|| {
        bad(
            &path,
            "not a directory, and no hub cache to look it up in (HF_HUB_CACHE, HF_HOME, HOME unset)",
        )
    })?;
    let repo = cache.join(format!("models--{}", model.replace('/', "--")));
    let refs = repo.join("refs/main");
    let snapshot = std::fs::read_to_string(&refs).map_err(|_| {
        bad(
            &path,
            format!(
                "not a directory, and not in the hub cache ({} missing)",
                refs.display()
            ),
        )
    })?;
    let dir = repo.join("snapshots").join(snapshot.trim());
    if dir.is_dir() {
        Ok(dir)
    } else {
        Err(bad(&dir, "hub cache snapshot missing"))
    }
}
