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

use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{DType, Device, Tensor};
use rayon::prelude::*;

use crate::NeuralError;
use crate::config::{EmoFaceConfig, METADATA_CONFIG, Wav2Vec2Config};

/// Keys under which training scripts commonly nest a state_dict.
const NESTED_KEYS: [&str; 5] = ["state_dict", "model", "model_state_dict", "module", "net"];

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

    /// A view whose names are prefixed: `w.pp("encoder").get("x", ..)` reads `encoder.x`.
    pub fn pp(&self, prefix: impl AsRef<str>) -> Scope<'_> {
        Scope {
            w: self,
            prefix: prefix.as_ref().to_string(),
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

/// A prefixed view of [`Weights`], as candle's `VarBuilder::pp`.
#[derive(Clone)]
pub struct Scope<'a> {
    w: &'a Weights,
    prefix: String,
}

impl Scope<'_> {
    pub fn pp(&self, name: impl std::fmt::Display) -> Self {
        Scope {
            w: self.w,
            prefix: self.join(name),
        }
    }

    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor, NeuralError> {
        self.w.get(&self.join(name), shape)
    }

    /// [`Weights::get_mapped`].
    pub fn get_mapped(
        &self,
        name: &str,
        shape: &[usize],
    ) -> Result<Option<MappedF32>, NeuralError> {
        self.w.get_mapped(&self.join(name), shape)
    }

    /// A tensor that may be absent; present, it must have `shape`.
    pub fn get_optional(&self, name: &str, shape: &[usize]) -> Result<Option<Tensor>, NeuralError> {
        let name = self.join(name);
        if self.w.shape(&name).is_none() {
            return Ok(None);
        }
        self.w.get(&name, shape).map(Some)
    }

    fn join(&self, name: impl std::fmt::Display) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }
}

/// `w = g * v / ||v||`, the norm over dims 0 and 1: weight norm with `dim=2`, as wav2vec 2.0's
/// positional conv uses it. Both stored layouts become one `<module>.weight`.
fn fold_weight_norm(tensors: &mut HashMap<String, Stored>) -> Result<(), NeuralError> {
    let pairs: Vec<(String, String, String)> = tensors
        .keys()
        .filter_map(|k| {
            if let Some(m) = k.strip_suffix(".weight_g") {
                Some((m.to_string(), k.clone(), format!("{m}.weight_v")))
            } else {
                k.strip_suffix(".parametrizations.weight.original0")
                    .map(|m| {
                        (
                            m.to_string(),
                            k.clone(),
                            format!("{m}.parametrizations.weight.original1"),
                        )
                    })
            }
        })
        .collect();
    for (module, g_name, v_name) in pairs {
        let Some(v) = tensors.remove(&v_name) else {
            return Err(NeuralError::Missing(v_name));
        };
        let g = tensors
            .remove(&g_name)
            .ok_or_else(|| NeuralError::Missing(g_name.clone()))?;
        let [_, _, k] = *v.dims() else {
            return Err(NeuralError::Shape {
                name: v_name,
                expected: "3 dimensions (out, in / groups, kernel)".into(),
                found: v.dims().to_vec(),
            });
        };
        if g.dims() != [1, 1, k] {
            return Err(NeuralError::Shape {
                name: g_name,
                expected: format!("[1, 1, {k}] (weight norm over dim 2)"),
                found: g.dims().to_vec(),
            });
        }
        let (v, g) = (v.tensor()?, g.tensor()?);
        let w = if v.track_op() || g.track_op() {
            weight_norm_differentiable(&v, &g)?
        } else {
            weight_norm(&v, &g)?
        };
        tensors.insert(format!("{module}.weight"), Stored::Tensor(w));
    }
    Ok(())
}

/// `g * v / ||v||` on candle's ops, so that gradients reach `g` and `v` in training. The norm in
/// f64: closer to the exact value than torch's f32 sum, and well within 1e-7.
fn weight_norm_differentiable(v: &Tensor, g: &Tensor) -> candle_core::Result<Tensor> {
    let v64 = v.to_dtype(DType::F64)?;
    let norm = v64.sqr()?.sum_keepdim(0)?.sum_keepdim(1)?.sqrt()?;
    v64.broadcast_div(&norm)?
        .broadcast_mul(&g.to_dtype(DType::F64)?)?
        .to_dtype(DType::F32)
}

/// [`weight_norm_differentiable`] for loading, the same sums in plain loops: candle's f64 ops
/// took a seventh of a second on the base model's positional conv.
fn weight_norm(v: &Tensor, g: &Tensor) -> candle_core::Result<Tensor> {
    let k = v.dim(2)?;
    let v_values = v.flatten_all()?.to_vec1::<f32>()?;
    let mut sq = vec![0f64; k];
    for row in v_values.chunks_exact(k) {
        for (s, &x) in sq.iter_mut().zip(row) {
            *s += f64::from(x) * f64::from(x);
        }
    }
    let scale: Vec<f64> = sq
        .iter()
        .zip(g.flatten_all()?.to_vec1::<f32>()?)
        .map(|(s, g)| f64::from(g) / s.sqrt())
        .collect();
    let w: Vec<f32> = v_values
        .chunks_exact(k)
        .flat_map(|row| {
            row.iter()
                .zip(&scale)
                .map(|(&x, s)| (f64::from(x) * s) as f32)
        })
        .collect();
    Tensor::from_vec(w, v.dims(), v.device())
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

fn load_pth(path: &Path) -> Result<Weights, NeuralError> {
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
fn check_zip(path: &Path, tail: &[u8]) -> Result<(), NeuralError> {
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

fn load_safetensors(path: &Path) -> Result<Weights, NeuralError> {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Loading folds the weight norm in loops, training on candle's ops: the same weight.
    #[test]
    fn both_weight_norm_folds_agree() {
        let (o, i, k) = (6, 4, 5);
        let v: Vec<f32> = (0..o * i * k)
            .map(|x| ((x * 37 % 23) as f32 - 11.0) / 7.0)
            .collect();
        let g: Vec<f32> = (0..k).map(|x| 0.5 + x as f32).collect();
        let v = Tensor::from_vec(v, (o, i, k), &Device::Cpu).unwrap();
        let g = Tensor::from_vec(g, (1, 1, k), &Device::Cpu).unwrap();
        let loops = weight_norm(&v, &g).unwrap().flatten_all().unwrap();
        let ops = weight_norm_differentiable(&v, &g)
            .unwrap()
            .flatten_all()
            .unwrap();
        for (a, b) in loops
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .zip(ops.to_vec1::<f32>().unwrap())
        {
            assert!((a - b).abs() <= f32::EPSILON * b.abs(), "{a} vs {b}");
        }
        // Each of the k columns has the norm g.
        let w = weight_norm(&v, &g).unwrap().to_dtype(DType::F64).unwrap();
        let norms = w.sqr().unwrap().sum((0, 1)).unwrap().sqrt().unwrap();
        for (n, g) in norms.to_vec1::<f64>().unwrap().iter().zip(0..k) {
            assert!((n - (0.5 + g as f64)).abs() < 1e-6, "column {g}: norm {n}");
        }
    }
}
