//! safetensors checkpoints, memory-mapped, with this project's config in the metadata.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;

use candle_core::{Device, Tensor};

use super::{Source, Stored, Weights, bad};
use crate::config::{EmoFaceConfig, METADATA_CONFIG};
use crate::error::NeuralError;

pub(super) fn load_safetensors(path: &Path) -> Result<Weights, NeuralError> {
    let invalid = |e: &dyn std::fmt::Display| bad(path, format!("invalid safetensors file: {e}"));
    let file = std::fs::File::open(path).map_err(|source| NeuralError::Io {
        path: path.into(),
        source,
    })?;
    // SAFETY: the file is mapped read-only; a checkpoint changed on disk while it is mapped is the
    // usual mmap caveat, which every safetensors loader shares.
    let map = Arc::new(unsafe { memmap2::Mmap::map(&file) }.map_err(|e| invalid(&e))?);
    let st = safetensors::SafeTensors::deserialize(&map).map_err(|e| invalid(&e))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&map).map_err(|e| invalid(&e))?;
    let metadata = header.metadata().clone().unwrap_or_default();
    let tensors = st
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let t = if view.dtype() == safetensors::Dtype::F32 {
                let start = view.data().as_ptr() as usize - map.as_ptr() as usize;
                Stored::Mapped {
                    map: map.clone(),
                    bytes: start..start + view.data().len(),
                    dims: view.shape().to_vec(),
                }
            } else {
                use candle_core::safetensors::Load;
                Stored::Tensor(
                    view.load(&Device::Cpu)
                        .map_err(|e| bad(path, format!("tensor {name}: {e}")))?,
                )
            };
            Ok((name, t))
        })
        .collect::<Result<HashMap<_, _>, NeuralError>>()?;
    let config = match metadata.get(METADATA_CONFIG) {
        Some(json) => Some(serde_json::from_str(json).map_err(|e| {
            bad(
                path,
                format!("metadata {METADATA_CONFIG:?} is not a valid config: {e}"),
            )
        })?),
        None => None,
    };
    Weights::from_stored(tensors, Source::Safetensors, config)
}

/// Write tensors with `config` in the metadata, so that the file says its form and sizes. The file
/// is written as [`emoface::formats::write_atomically`] writes: to a temporary file beside `path`
/// (made with the umask's mode, removed by the next command if this one is killed) renamed over
/// `path`, so a process that has the old file mapped keeps reading it, and a failed write leaves no
/// partial file.
pub fn save_safetensors(
    tensors: &BTreeMap<&str, Tensor>,
    config: &EmoFaceConfig,
    path: &Path,
) -> Result<(), NeuralError> {
    // A config this crate would refuse to read (a NaN would even be written as null) is not written.
    config.validate()?;
    let json = serde_json::to_string(config).map_err(|e| NeuralError::Config(e.to_string()))?;
    let metadata = HashMap::from([(METADATA_CONFIG.to_string(), json)]);
    let data: Vec<(&str, Tensor)> = tensors
        .iter()
        .map(|(k, t)| Ok((*k, t.contiguous()?)))
        .collect::<Result<_, NeuralError>>()?;
    let bytes =
        safetensors::tensor::serialize(data, Some(metadata)).map_err(|e| NeuralError::Write {
            path: path.into(),
            source: std::io::Error::other(e),
        })?;
    emoface::formats::write_atomically(path, &bytes).map_err(|e| NeuralError::Write {
        path: path.into(),
        source: match e {
            emoface::formats::FormatError::Write { source, .. } => source,
            other => std::io::Error::other(other.to_string()),
        },
    })
}
