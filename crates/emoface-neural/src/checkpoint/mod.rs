//! Reading and writing checkpoints.
//!
//! - Reference `.pth`: the torch zip format, its pickle read by candle's interpreter (which
//!   builds objects and executes nothing), its data copied out of the memory-mapped file. A state_dict nested under one key (`{"model": ...}`) is
//!   found and reported, because candle would otherwise read it as zero tensors.
//! - The positional conv's weight norm in either layout: `weight_g`/`weight_v` (older transformers)
//!   or `parametrizations.weight.original0/1` (newer). [`Weights`] folds both into `weight`.
//! - safetensors, memory-mapped, with this project's config in the metadata ([`save_safetensors`]).
//! - A Hugging Face wav2vec 2.0 directory (`model.safetensors` or `pytorch_model.bin` plus
//!   `config.json`), by path or hub id (looked up in the local hub cache).
//!
//! Every tensor is checked: [`Weights::get`] names a missing or mis-shaped tensor, and
//! [`Weights::finish`] names the ones nothing used.
//!
//! One file a job: [`Weights`] and [`load`] here, [`Scope`] (a prefixed view) in `scope`, the
//! weight-norm fold in `weight_norm`, the torch zip in `pth`, safetensors in `safetensors`, and the
//! Hugging Face directory or hub id in `hub`; `infer` reads a reference checkpoint's sizes from its
//! shapes ([`EmoFaceConfig::infer`]).

mod hub;
mod infer;
mod pth;
mod safetensors;
mod scope;
mod weight_norm;

use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::{Read, Seek, SeekFrom};
use std::ops::Range;
use std::path::Path;
use std::sync::Arc;

use candle_core::{DType, Device, Tensor};
use rayon::prelude::*;

use self::safetensors::load_safetensors;
use crate::config::EmoFaceConfig;
use crate::error::NeuralError;
use pth::{check_zip, load_pth};
use weight_norm::fold_weight_norm;

pub use self::safetensors::save_safetensors;
pub use hub::{hub_cache_root, load_wav2vec2, load_wav2vec2_from, resolve_hub};
pub use scope::Scope;

/// Where a checkpoint's tensors came from, for reports.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    Pth { nested_key: Option<String> },
    Safetensors,
}

/// A checkpoint's f32 tensors by name, plus the config it records (if any).
pub struct Weights {
    tensors: HashMap<String, Stored>,
    used: RefCell<BTreeSet<String>>,
    pub source: Source,
    pub config: Option<EmoFaceConfig>,
    /// True when the positional conv came in the `weight_g`/`weight_v` layout.
    pub legacy_weight_norm: bool,
    /// Where [`Weights::get`] puts tensors ([`Weights::on`]); `None` leaves them where they are.
    device: Option<Device>,
}

/// A tensor as a checkpoint holds it.
enum Stored {
    Tensor(Tensor),
    /// Little-endian f32 values lying in a memory-mapped file: read in place by the CPU kernels
    /// ([`Weights::get_mapped`]) or copied out when the model asks for a tensor. The model packs
    /// each copy and drops it before asking for the next, so the copies reuse memory: faulting in
    /// fresh pages for a whole second copy of the checkpoint cost more than the copying itself.
    Mapped {
        map: Arc<memmap2::Mmap>,
        bytes: Range<usize>,
        dims: Vec<usize>,
    },
}

impl Stored {
    fn dims(&self) -> &[usize] {
        match self {
            Stored::Tensor(t) => t.dims(),
            Stored::Mapped { dims, .. } => dims,
        }
    }

    fn tensor(&self) -> candle_core::Result<Tensor> {
        match self {
            Stored::Tensor(t) => Ok(t.clone()),
            Stored::Mapped { map, bytes, dims } => {
                let t = f32_tensor(&map[bytes.clone()], dims)?;
                release(map, bytes.clone());
                Ok(t)
            }
        }
    }
}

/// A tensor's f32 values where they lie in a memory-mapped checkpoint, for the CPU kernels to read
/// in place: loading copies nothing, and the page cache already holds the pages (faulting in
/// fresh memory for a copy cost about 1.2 ms per MB here). The file must not be changed in place
/// (truncated, rewritten) while a model made from it lives; replacing it by rename, as `emoface
/// convert` writes, is safe.
#[derive(Clone)]
pub struct MappedF32 {
    map: Arc<memmap2::Mmap>,
    bytes: Range<usize>,
}

impl AsRef<[f32]> for MappedF32 {
    fn as_ref(&self) -> &[f32] {
        let bytes = &self.map[self.bytes.clone()];
        // SAFETY: `Weights::get_mapped` makes one only of bytes aligned for f32, on a
        // little-endian target, so they are the values; every bit pattern is an f32.
        unsafe { std::slice::from_raw_parts(bytes.as_ptr().cast(), bytes.len() / 4) }
    }
}

/// Drop the whole pages of `bytes` from this process's memory once they are copied: a model holds
/// its weights packed, and the mapped file would otherwise stay resident beside them. The page cache
/// keeps them, so reading them again costs no disk.
fn release(map: &memmap2::Mmap, bytes: Range<usize>) {
    #[cfg(unix)]
    {
        // SAFETY: sysconf has no preconditions.
        let page = usize::try_from(unsafe { libc::sysconf(libc::_SC_PAGESIZE) }).unwrap_or(0);
        if page == 0 {
            return;
        }
        let (start, end) = (bytes.start.next_multiple_of(page), bytes.end / page * page);
        if end > start {
            // SAFETY: the map is a read-only file mapping, so after MADV_DONTNEED a read of these
            // pages gives the file's bytes again, as before. Failure only leaves them resident.
            let _ = unsafe {
                map.unchecked_advise_range(memmap2::UncheckedAdvice::DontNeed, start, end - start)
            };
        }
    }
}

impl Weights {
    /// Tensors from a map (names verbatim), folding weight-norm pairs.
    pub fn from_tensors(
        tensors: HashMap<String, Tensor>,
        source: Source,
        config: Option<EmoFaceConfig>,
    ) -> Result<Self, NeuralError> {
        let tensors = tensors
            .into_iter()
            .map(|(k, t)| (k, Stored::Tensor(t)))
            .collect();
        Self::from_stored(tensors, source, config)
    }

    fn from_stored(
        mut tensors: HashMap<String, Stored>,
        source: Source,
        config: Option<EmoFaceConfig>,
    ) -> Result<Self, NeuralError> {
        let legacy_weight_norm = tensors.keys().any(|k| k.ends_with(".weight_g"));
        for t in tensors.values_mut() {
            if let Stored::Tensor(x) = t
                && x.dtype() != DType::F32
            {
                *t = Stored::Tensor(x.to_dtype(DType::F32)?);
            }
        }
        fold_weight_norm(&mut tensors)?;
        Ok(Self {
            tensors,
            used: RefCell::new(BTreeSet::new()),
            source,
            config,
            legacy_weight_norm,
            device: None,
        })
    }

    /// The same weights, handed out on `device`: a model built from them runs there (on CUDA, on
    /// candle's ops). Off the CPU nothing is read in place ([`Weights::get_mapped`] is `None`).
    pub fn on(self, device: &Device) -> Self {
        Self {
            device: Some(device.clone()),
            ..self
        }
    }

    /// Where the tensors come out: the device [`Weights::on`] set, else where they lie (the CPU
    /// for a file; a trainer's variables may lie elsewhere).
    pub fn device(&self) -> Device {
        if let Some(d) = &self.device {
            return d.clone();
        }
        self.tensors
            .values()
            .find_map(|t| match t {
                Stored::Tensor(t) => Some(t.device().clone()),
                Stored::Mapped { .. } => None,
            })
            .unwrap_or(Device::Cpu)
    }

    fn placed(&self, t: Tensor) -> Result<Tensor, NeuralError> {
        Ok(match &self.device {
            Some(d) => t.to_device(d)?,
            None => t,
        })
    }

    /// The shape of a tensor, if present.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        // The config rule looks at the stored layouts too, before they are folded.
        self.tensors.get(name).map(Stored::dims).or_else(|| {
            let folded = name
                .strip_suffix(".weight_v")
                .or_else(|| name.strip_suffix(".parametrizations.weight.original1"))?;
            self.tensors
                .get(&format!("{folded}.weight"))
                .map(Stored::dims)
        })
    }

    /// How many of `name(0)`, `name(1)`, ... exist in a row.
    pub fn count_indexed(&self, name: impl Fn(usize) -> String) -> usize {
        (0..)
            .take_while(|&i| self.tensors.contains_key(&name(i)))
            .count()
    }

    /// A tensor of exactly `shape`, marked as used.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor, NeuralError> {
        let t = self.get_shape(name, shape)?;
        self.used.borrow_mut().insert(name.to_string());
        self.placed(t.tensor()?)
    }

    /// The stored tensor `name`, which must have `shape`.
    fn get_shape(&self, name: &str, shape: &[usize]) -> Result<&Stored, NeuralError> {
        let t = self
            .tensors
            .get(name)
            .ok_or_else(|| NeuralError::Missing(name.to_string()))?;
        if t.dims() != shape {
            return Err(NeuralError::Shape {
                name: name.to_string(),
                expected: format!("{shape:?}"),
                found: t.dims().to_vec(),
            });
        }
        Ok(t)
    }

    /// [`Weights::get`] without the copy: the tensor's values in the mapped file, if it lies in
    /// one as aligned f32 (`None` otherwise, marking nothing: then use `get`).
    pub fn get_mapped(
        &self,
        name: &str,
        shape: &[usize],
    ) -> Result<Option<MappedF32>, NeuralError> {
        let Some(Stored::Mapped { map, bytes, .. }) = self.tensors.get(name) else {
            return Ok(None);
        };
        if self.device.as_ref().is_some_and(|d| !d.is_cpu()) {
            return Ok(None);
        }
        let aligned = map[bytes.clone()].as_ptr().cast::<f32>().is_aligned();
        if !aligned || cfg!(target_endian = "big") {
            return Ok(None);
        }
        self.get_shape(name, shape)?;
        self.used.borrow_mut().insert(name.to_string());
        Ok(Some(MappedF32 {
            map: map.clone(),
            bytes: bytes.clone(),
        }))
    }

    /// A tensor that may be absent, of the given rank.
    pub fn get_optional(&self, name: &str) -> Result<Option<Tensor>, NeuralError> {
        let Some(t) = self.tensors.get(name) else {
            return Ok(None);
        };
        self.used.borrow_mut().insert(name.to_string());
        Ok(Some(self.placed(t.tensor()?)?))
    }

    /// Fails naming the tensors nothing asked for.
    pub fn finish(&self) -> Result<(), NeuralError> {
        let used = self.used.borrow();
        let extra: Vec<String> = self
            .tensors
            .keys()
            .filter(|k| !used.contains(*k))
            .cloned()
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        if extra.is_empty() {
            Ok(())
        } else {
            Err(NeuralError::Extra(extra))
        }
    }

    /// Values in the network's weights: every tensor but the positional buffer, with the
    /// weight-norm pair counted as the one weight it makes.
    pub fn parameter_count(&self) -> usize {
        self.tensors
            .iter()
            .filter(|(k, _)| k.as_str() != "pos_encoder.pe")
            .map(|(_, t)| t.dims().iter().product::<usize>())
            .sum()
    }

    /// The tensors' names.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// All tensors by name (weight-norm pairs folded), sorted; mapped ones copied into memory.
    pub fn tensors(&self) -> Result<BTreeMap<&str, Tensor>, NeuralError> {
        self.tensors
            .iter()
            .map(|(k, t)| Ok((k.as_str(), t.tensor()?)))
            .collect()
    }

    /// Drop a prefix from every name and the tensors outside it (`wav2vec2.` of a CTC model).
    fn strip_prefix(&mut self, prefix: &str) {
        let tensors = std::mem::take(&mut self.tensors);
        self.tensors = tensors
            .into_iter()
            .filter_map(|(k, t)| k.strip_prefix(prefix).map(|k| (k.to_string(), t)))
            .collect();
    }
}

/// Read an EmoFace checkpoint: `.safetensors` by its header, anything else as a torch zip.
pub fn load(path: &Path) -> Result<Weights, NeuralError> {
    let io = |source| NeuralError::Io {
        path: path.into(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(io)?;
    // Only the head and the tail are needed to tell the formats apart and to spot a truncated zip.
    let mut head = Vec::with_capacity(16);
    (&mut file).take(16).read_to_end(&mut head).map_err(io)?;
    if head.starts_with(b"PK") {
        let len = file.metadata().map_err(io)?.len();
        let from = len.saturating_sub(ZIP_TAIL);
        file.seek(SeekFrom::Start(from)).map_err(io)?;
        let mut tail = Vec::new();
        file.read_to_end(&mut tail).map_err(io)?;
        check_zip(path, &tail)?;
        load_pth(path)
    } else if looks_like_safetensors(&head) {
        load_safetensors(path)
    } else if head.first() == Some(&0x80) {
        Err(bad(
            path,
            "a legacy (pre-1.6, non-zip) torch file; re-save it with torch.save in a current PyTorch",
        ))
    } else {
        Err(bad(
            path,
            "neither a PyTorch .pth (zip) nor a safetensors file",
        ))
    }
}

/// The zip end-of-central-directory record lies in the last 22 + 65535 bytes.
const ZIP_TAIL: u64 = 65_557;

fn bad(path: &Path, detail: impl Into<String>) -> NeuralError {
    NeuralError::Format {
        path: path.into(),
        detail: detail.into(),
    }
}

fn looks_like_safetensors(bytes: &[u8]) -> bool {
    bytes.len() > 9 && bytes[8] == b'{'
}

/// An f32 tensor of `shape` copied out of a mapped file's little-endian `bytes`, on all threads:
/// the copy is mostly the file's page faults, which then run side by side. (This measured faster
/// than zeroing a buffer and copying slices into it, and than one `memcpy`.)
fn f32_tensor(bytes: &[u8], shape: &[usize]) -> candle_core::Result<Tensor> {
    let mut values = Vec::new();
    bytes
        .par_chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect_into_vec(&mut values);
    Tensor::from_vec(values, shape, &Device::Cpu)
}
