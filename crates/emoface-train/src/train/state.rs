//! What a run saves: the training state a resume reads back, and model checkpoints.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{Device, Tensor};
use emoface_neural::EmoFaceConfig;
use emoface_neural::checkpoint::save_safetensors;
use serde::{Deserialize, Serialize};

use super::files::atomically;
use super::split::ClipRef;
use super::{STATE_FILE, TrainOptions, exact};
use crate::error::{Error, Result};
use crate::init::{HostTensor, Params, is_trained};
use crate::optim::Adam;

/// Metadata key of the state's JSON.
const STATE_KEY: &str = "emoface.train_state";
/// Version 2 trains `masked_spec_embed` and records per-parameter Adam steps; version 1 states
/// (neither, and no regularisation) are read too.
pub(super) const STATE_VERSION: u32 = 2;

/// The JSON part of the state.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(super) struct StateMeta {
    pub(super) version: u32,
    pub(super) options: TrainOptions,
    pub(super) train_clips: Vec<ClipRef>,
    pub(super) val_clips: Vec<ClipRef>,
    /// Complete epochs.
    pub(super) epochs_done: usize,
    /// Clips of epoch `epochs_done` done (always a multiple of `accumulate`).
    pub(super) position: usize,
    /// Optimizer steps done (Adam's `t`).
    pub(super) steps: u64,
    /// Sum of the losses of the current epoch's clips done.
    #[serde(with = "exact")]
    pub(super) epoch_loss_sum: f64,
    pub(super) best: Option<Best>,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub(super) struct Best {
    pub(super) epoch: usize,
    #[serde(with = "exact")]
    pub(super) full: f64,
}

pub(super) struct State {
    pub(super) meta: StateMeta,
    pub(super) params: Params,
    pub(super) adam: Adam,
}

/// The training state as one safetensors file: the parameters (`model.*`), Adam's moments
/// (`adam.m.*`, `adam.v.*`) and step counts (`adam.step.*`, one f64 each: exact up to 2^53) and
/// the JSON of `meta` in the metadata.
pub(super) fn write_state(
    path: &Path,
    meta: &StateMeta,
    params: &Params,
    adam: &Adam,
) -> Result<()> {
    let json = serde_json::to_string(meta).map_err(|e| Error::Options(e.to_string()))?;
    let mut data: Vec<(String, Tensor)> = Vec::new();
    for (k, t) in &params.tensors {
        data.push((format!("model.{k}"), t.to_tensor()?));
    }
    let trained = params.tensors.iter().filter(|(k, _)| is_trained(k));
    for (i, (k, t)) in trained.enumerate() {
        for (which, buf) in [("m", &adam.m[i]), ("v", &adam.v[i])] {
            let tensor = Tensor::from_slice(buf, t.shape.as_slice(), &Device::Cpu)?;
            data.push((format!("adam.{which}.{k}"), tensor));
        }
        let steps = Tensor::from_slice(&[adam.steps[i] as f64], 1, &Device::Cpu)?;
        data.push((format!("adam.step.{k}"), steps));
    }
    let metadata = HashMap::from([(STATE_KEY.to_string(), json)]);
    atomically(path, |tmp| {
        safetensors::tensor::serialize_to_file(data, Some(metadata), tmp).map_err(|e| {
            Error::Write {
                path: path.to_path_buf(),
                source: std::io::Error::other(e),
            }
        })
    })
}

impl State {
    pub(super) fn read(path: &Path) -> Result<Self> {
        let bad = |detail: String| Error::State {
            path: path.to_path_buf(),
            detail,
        };
        if !path.exists() {
            return Err(bad(format!(
                "no training state here ({STATE_FILE} missing); start a run with --data and --out"
            )));
        }
        let bytes = std::fs::read(path).map_err(|source| Error::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| bad(format!("not a training state: {e}")))?;
        let json = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(STATE_KEY))
            .ok_or_else(|| bad(format!("not a training state (no {STATE_KEY} metadata)")))?;
        let meta: StateMeta =
            serde_json::from_str(json).map_err(|e| bad(format!("bad state metadata: {e}")))?;
        if !(1..=STATE_VERSION).contains(&meta.version) {
            return Err(bad(format!(
                "state version {} (this build reads 1 to {STATE_VERSION})",
                meta.version
            )));
        }
        let mut tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .map_err(|e| bad(format!("cannot read its tensors: {e}")))?;
        let mut params = BTreeMap::new();
        let names: Vec<String> = tensors.keys().cloned().collect();
        for name in names {
            if let Some(k) = name.strip_prefix("model.") {
                let t = tensors.remove(&name).expect("listed");
                params.insert(k.to_string(), HostTensor::from_tensor(&t)?);
            }
        }
        let params = Params { tensors: params };
        let (mut m, mut v, mut steps) = (Vec::new(), Vec::new(), Vec::new());
        for (k, t) in params.tensors.iter().filter(|(k, _)| is_trained(k)) {
            // Version 1 did not train masked_spec_embed: it starts with fresh moments.
            let fresh = meta.version == 1 && !tensors.contains_key(&format!("adam.m.{k}"));
            for (which, out) in [("m", &mut m), ("v", &mut v)] {
                if fresh {
                    out.push(vec![0f32; t.data.len()]);
                    continue;
                }
                let moment = tensors
                    .remove(&format!("adam.{which}.{k}"))
                    .ok_or_else(|| bad(format!("no Adam moment for {k}")))?;
                let moment = HostTensor::from_tensor(&moment)?;
                if moment.shape != t.shape {
                    return Err(bad(format!("Adam moment of {k} has the wrong shape")));
                }
                out.push(moment.data);
            }
            steps.push(match (meta.version, fresh) {
                (1, true) => 0,
                // Version 1 stepped every parameter at every step.
                (1, false) => meta.steps,
                _ => {
                    let step = tensors
                        .remove(&format!("adam.step.{k}"))
                        .ok_or_else(|| bad(format!("no Adam step count for {k}")))?;
                    let step = step.flatten_all()?.to_vec1::<f64>()?;
                    match step.as_slice() {
                        [n] if *n >= 0.0 => *n as u64,
                        _ => return Err(bad(format!("bad Adam step count for {k}"))),
                    }
                }
            });
        }
        // Held in memory, and saved again, in this version's form.
        let mut meta = meta;
        meta.version = STATE_VERSION;
        Ok(Self {
            adam: Adam {
                m,
                v,
                t: meta.steps,
                steps,
            },
            meta,
            params,
        })
    }
}

/// Write a model checkpoint (safetensors with its config), atomically.
pub fn write_checkpoint(params: &Params, config: &EmoFaceConfig, path: &Path) -> Result<()> {
    let tensors = params.to_tensors()?;
    let refs: BTreeMap<&str, Tensor> = tensors
        .iter()
        .map(|(k, t)| (k.as_str(), t.clone()))
        .collect();
    Ok(save_safetensors(&refs, config, path)?)
}
