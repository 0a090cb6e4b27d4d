//! Reference `.pth` checkpoints: the torch zip, its pickle read by candle's interpreter.

use std::collections::HashMap;
use std::io::BufReader;
use std::path::Path;
use std::sync::Arc;

use candle_core::DType;

use super::{Source, Stored, Weights, bad};
use crate::error::NeuralError;

/// Keys under which training scripts commonly nest a state_dict.
const NESTED_KEYS: [&str; 5] = ["state_dict", "model", "model_state_dict", "module", "net"];

pub(super) fn load_pth(path: &Path) -> Result<Weights, NeuralError> {
    let read = |key: Option<&str>| pth_tensors(path, key);
    let mut tensors = read(None)?;
    let mut nested_key = None;
    if tensors.is_empty() {
        let keys = top_level_keys(path)?;
        let Some(key) = NESTED_KEYS.iter().find(|k| keys.iter().any(|x| x == *k)) else {
            return Err(bad(
                path,
                format!(
                    "no tensors at the top level, and no state_dict under any of {NESTED_KEYS:?} \
                         (top-level keys: {keys:?})"
                ),
            ));
        };
        tensors = read(Some(key))?;
        if tensors.is_empty() {
            return Err(bad(path, format!("no tensors under the key {key:?}")));
        }
        nested_key = Some(key.to_string());
    }
    Weights::from_stored(tensors, Source::Pth { nested_key }, None)
}

/// The tensors of a torch zip (under `key`, if given). The pickle is read by candle (it builds
/// objects and executes nothing); the f32 tensors that lie contiguously in an uncompressed entry
/// (all that `torch.save` writes) stay in the memory-mapped file until asked for. Any other is
/// read now by candle's reader, which reopens the zip for each tensor.
fn pth_tensors(path: &Path, key: Option<&str>) -> Result<HashMap<String, Stored>, NeuralError> {
    let unreadable =
        |e: &dyn std::fmt::Display| bad(path, format!("cannot read the torch file: {e}"));
    let infos =
        candle_core::pickle::read_pth_tensor_info(path, false, key).map_err(|e| unreadable(&e))?;
    let file = std::fs::File::open(path).map_err(|source| NeuralError::Io {
        path: path.into(),
        source,
    })?;
    // SAFETY: the file is mapped read-only; a checkpoint changed on disk while it is mapped is the
    // usual mmap caveat, which every checkpoint loader shares.
    let map = Arc::new(unsafe { memmap2::Mmap::map(&file) }.map_err(|e| unreadable(&e))?);
    let mut zip =
        zip::ZipArchive::new(std::io::Cursor::new(&map[..])).map_err(|e| unreadable(&e))?;
    // Each storage's bytes in the file, where it is stored uncompressed.
    let mut storages: HashMap<&str, Option<std::ops::Range<usize>>> = HashMap::new();
    for info in &infos {
        if !storages.contains_key(info.path.as_str()) {
            let entry = zip.by_name(&info.path).map_err(|e| {
                bad(
                    path,
                    format!("tensor {}: storage {}: {e}", info.name, info.path),
                )
            })?;
            let range = entry
                .data_start()
                .filter(|_| entry.compression() == zip::CompressionMethod::Stored)
                .map(|start| start as usize..(start + entry.size()) as usize);
            storages.insert(&info.path, range);
        }
    }
    let mapped = |info: &candle_core::pickle::TensorInfo| {
        let storage = storages[info.path.as_str()].clone()?;
        if info.dtype != DType::F32 || !info.layout.is_contiguous() {
            return None;
        }
        // candle gives the layout's start in bytes.
        let start = storage.start + info.layout.start_offset();
        let end = start + info.layout.shape().elem_count() * 4;
        Some((end <= storage.end && end <= map.len()).then_some(start..end))
    };
    let fallback = if infos.iter().any(|i| mapped(i).is_none()) {
        Some(candle_core::pickle::PthTensors::new(path, key).map_err(|e| unreadable(&e))?)
    } else {
        None
    };
    infos
        .iter()
        .map(|info| {
            let named = |e: &dyn std::fmt::Display| bad(path, format!("tensor {}: {e}", info.name));
            let t = match (mapped(info), &fallback) {
                (Some(Some(bytes)), _) => Stored::Mapped {
                    map: map.clone(),
                    bytes,
                    dims: info.layout.dims().to_vec(),
                },
                (Some(None), _) => {
                    return Err(named(&"its data runs past the end of its storage"));
                }
                (None, Some(pth)) => Stored::Tensor(
                    pth.get(&info.name)
                        .map_err(|e| named(&e))?
                        .ok_or_else(|| named(&"listed but not readable"))?,
                ),
                (None, None) => unreachable!("the fallback reader exists when a tensor needs it"),
            };
            Ok((info.name.clone(), t))
        })
        .collect()
}

/// A truncated zip has no central directory: say so, instead of a zip library's message.
pub(super) fn check_zip(path: &Path, tail: &[u8]) -> Result<(), NeuralError> {
    if tail.windows(4).any(|w| w == b"PK\x05\x06") {
        Ok(())
    } else {
        Err(bad(
            path,
            "truncated torch zip file (no central directory): the file is incomplete",
        ))
    }
}

/// The string keys of the pickled top-level dict, to find a nested state_dict.
fn top_level_keys(path: &Path) -> Result<Vec<String>, NeuralError> {
    use candle_core::pickle::{Object, Stack};
    let file = std::fs::File::open(path).map_err(|source| NeuralError::Io {
        path: path.into(),
        source,
    })?;
    let mut zip =
        zip::ZipArchive::new(BufReader::new(file)).map_err(|e| bad(path, e.to_string()))?;
    let name = zip
        .file_names()
        .filter_map(|f| f.ok())
        .find(|f| f.ends_with("data.pkl"))
        .map(|f| f.into_owned());
    let Some(name) = name else {
        return Err(bad(path, "no data.pkl in the torch zip"));
    };
    let entry = zip.by_name(&name).map_err(|e| bad(path, e.to_string()))?;
    let mut stack = Stack::empty();
    stack
        .read_loop(&mut BufReader::new(entry))
        .map_err(|e| bad(path, format!("cannot parse the pickle: {e}")))?;
    match stack.finalize() {
        Ok(Object::Dict(items)) => Ok(items
            .into_iter()
            .filter_map(|(k, _)| match k {
                Object::Unicode(s) => Some(s),
                _ => None,
            })
            .collect()),
        Ok(_) => Err(bad(
            path,
            "the pickle does not hold a dict of tensors (a state_dict)",
        )),
        Err(e) => Err(bad(path, format!("cannot parse the pickle: {e}"))),
    }
}
