//! Training the EmoFace network, as the paper trains it.
//!
//! - **Objective**: MSE over all 174 values of every labelled frame of a clip (the network runs on
//!   the clip's `T` frames; the first `min(label rows, T)` are compared), batch 1.
//! - **Optimizer**: [`Adam`] (torch's, no weight decay), learning rate from [`step_lr`] (StepLR,
//!   stepped per epoch). `accumulate` clips make one step: their gradients are averaged (the last
//!   group of an epoch may be smaller; it is averaged over its own clips).
//! - **What is trained**: everything but the conv feature extractor (frozen, as the reference's
//!   `freeze_feature_encoder`) and the positional buffer (see [`crate::init`]); SpecAugment's
//!   `masked_spec_embed` is a parameter and learns from the frames it replaces. The frozen part's
//!   output does not change, so each clip's 60 fps conv features are computed once, at the start.
//! - **Regularisation** ([`Regularisation`], default the reference's): dropout, LayerDrop and
//!   SpecAugment in the training forward ([`EmoFace::decode_train`]), drawn from a stream seeded
//!   by the seed, the step and the clip's place in the step. A parameter that gets no gradient in a
//!   step (a layer LayerDrop skipped for all its clips) is not touched by Adam, as in torch.
//! - **Order**: the training clips are shuffled each epoch by a ChaCha8 stream seeded from the seed
//!   and the epoch; the validation split (without a separate validation set) by one seeded from the
//!   seed. Nothing random depends on earlier draws, so a resumed run draws what an uninterrupted
//!   one draws. Validation and checkpoints run the inference forward, without regularisation.
//! - **Per step** the network is rebuilt from the parameters as candle `Var`s (its derived tensors —
//!   folded weight norm, concatenated or folded projections — are computed at build time), run on
//!   candle's differentiable ops, and `backward` gives every trained parameter its gradient.
//!
//! A run writes to its folder: `last.safetensors` (after every epoch) and `best.safetensors` (the
//! best validation full-face MAE so far), both with their config in the metadata so that `emoface
//! animate --model` reads them; `metrics.jsonl` and `loss.png` ([`crate::metrics`]); `run.json` (the
//! options and the split); and `train-state.safetensors`, everything a resume needs — parameters,
//! Adam's moments and step count, epoch, position in the epoch, the options — as one file, so it is
//! always consistent. Every file is written to a temporary file and renamed. [`resume`] continues
//! from the state exactly: the final weights are bit-identical to those of a run that was never
//! stopped (same machine, same thread count).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use candle_core::{Device, Tensor, Var};
use emoface::Emotion;
use emoface::animation::{Animation, FPS, Frame};
use emoface::audio::Speech;
use emoface::emotion::{EmotionTrack, EmotionWeights};
use emoface::engine::{Engine, EngineError, Progress};
use emoface_neural::checkpoint::{Source, Weights, save_safetensors};
use emoface_neural::{
    EmoFace, EmoFaceConfig, LongAudio, NeuralEngine, Precision, Regularisation, TrainPass,
};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::dataset::{Clip, Dataset};
use crate::eval::{Mae, evaluate};
use crate::init::{HostTensor, Params, is_trained};
use crate::metrics::{self, EpochRecord};
use crate::optim::{Adam, step_lr};
use crate::{Error, Result};

/// Files of a run's folder.
pub const STATE_FILE: &str = "train-state.safetensors";
pub const LAST: &str = "last.safetensors";
pub const BEST: &str = "best.safetensors";
pub const METRICS: &str = "metrics.jsonl";
pub const LOSS_PNG: &str = "loss.png";
pub const RUN_JSON: &str = "run.json";
/// Temporary files of this module start with this; a run removes those a killed run left.
const TEMP_PREFIX: &str = ".emoface-train-";
/// Metadata key of the state's JSON.
const STATE_KEY: &str = "emoface.train_state";
/// Version 2 trains `masked_spec_embed` and records per-parameter Adam steps; version 1 states
/// (neither, and no regularisation) are read too.
const STATE_VERSION: u32 = 2;
/// Stream salts, so that the split, the epoch orders and the regularisation never share draws.
const SPLIT_SALT: u64 = 0x5350_4c49_5421;
const ORDER_SALT: u64 = 0x4f52_4445_5221;
const REGULARISATION_SALT: u64 = 0x0044_524f_504f_5554;

/// Everything that defines a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Training data: a reference-layout folder or a manifest ([`Dataset::open`]).
    pub data: PathBuf,
    /// A separate validation set; without one, `val_fraction` of `data` is held out.
    pub val_data: Option<PathBuf>,
    /// Share of `data` held out for validation when there is no `val_data` (0: no validation).
    #[serde(with = "exact")]
    pub val_fraction: f64,
    /// Sizes and form of the network.
    pub config: EmoFaceConfig,
    /// A Hugging Face wav2vec 2.0 checkpoint (folder or hub id) to start the audio encoder from;
    /// `None`: random initialisation (the paper's worst ablation).
    pub wav2vec2: Option<String>,
    pub epochs: usize,
    #[serde(with = "exact")]
    pub lr: f64,
    /// StepLR: the rate is multiplied by `gamma` every `step_size` epochs.
    pub step_size: usize,
    #[serde(with = "exact")]
    pub gamma: f64,
    /// Clips per optimizer step (gradients averaged).
    pub accumulate: usize,
    pub seed: u64,
    /// Validate every this many epochs (and after the last).
    pub val_every: usize,
    /// Also save the training state every this many optimizer steps (0: at epoch ends only).
    pub save_every_steps: usize,
    /// Dropout, LayerDrop and SpecAugment probabilities (a run of a version-1 state had none).
    #[serde(default = "Regularisation::none")]
    pub regularisation: Regularisation,
}

impl TrainOptions {
    /// The paper's settings: Adam lr 1e-5, StepLR 100 epochs / 0.995, 3000 epochs, batch 1,
    /// wav2vec 2.0 random unless given, the reference's regularisation
    /// ([`Regularisation::reference`]); 5% of the data held out, validation every 10 epochs.
    pub fn paper(data: PathBuf, config: EmoFaceConfig) -> Self {
        Self {
            data,
            val_data: None,
            val_fraction: 0.05,
            config,
            wav2vec2: None,
            epochs: 3000,
            lr: 1e-5,
            step_size: 100,
            gamma: 0.995,
            accumulate: 1,
            seed: 0,
            val_every: 10,
            save_every_steps: 0,
            regularisation: Regularisation::reference(),
        }
    }

    fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Options(m));
        if self.epochs == 0 {
            return bad("--epochs must be at least 1".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("--lr {} must be a positive number", self.lr));
        }
        if !(self.gamma.is_finite() && self.gamma > 0.0) {
            return bad(format!("--gamma {} must be a positive number", self.gamma));
        }
        if self.step_size == 0 || self.accumulate == 0 || self.val_every == 0 {
            return bad("--step-size, --accumulate and --val-every must be at least 1".into());
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            return bad(format!(
                "--val-fraction {} must be at least 0 and below 1",
                self.val_fraction
            ));
        }
        self.regularisation.validate().map_err(|e| match e {
            emoface_neural::NeuralError::Config(m) => {
                Error::Options(format!("regularisation: {m}"))
            }
            e => Error::Neural(e),
        })
    }
}

/// What [`resume`] may change: more epochs, data that moved.
#[derive(Clone, Debug, Default)]
pub struct Resume {
    pub epochs: Option<usize>,
    pub data: Option<PathBuf>,
    pub val_data: Option<PathBuf>,
}

/// What a run has set up, reported once before the first step.
#[derive(Clone, Debug)]
pub struct Started {
    pub train_clips: usize,
    pub val_clips: usize,
    /// Labelled training frames.
    pub train_frames: usize,
    pub parameters: usize,
    pub trained: usize,
    /// Validation MAE of the trivial model that predicts the mean training frame.
    pub baseline: Option<Mae>,
    /// `(epochs done, steps done)` when resuming.
    pub resumed: Option<(usize, u64)>,
    /// wav2vec 2.0 tensors the checkpoint lacked (they keep their fresh values).
    pub missing_wav2vec2: Vec<String>,
    pub epochs: usize,
    pub steps_per_epoch: usize,
}

/// Progress of a run, for progress bars and logs.
#[derive(Debug)]
pub enum Event<'a> {
    /// Clips loaded (audio decoded, labels read, conv features computed).
    Loading {
        done: usize,
        total: usize,
    },
    Started(&'a Started),
    /// One optimizer step done.
    Step {
        /// 0-based.
        epoch: usize,
        /// Clips of the epoch done.
        position: usize,
        clips: usize,
        steps: u64,
        /// Mean loss of the step's clips.
        loss: f64,
        /// Mean loss of the epoch's clips so far.
        epoch_loss: f64,
        lr: f64,
    },
    /// Validation of epoch `epoch` (0-based) starts.
    Validating {
        epoch: usize,
    },
    Epoch(&'a EpochRecord),
}

/// How a run ended.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub epochs_done: usize,
    pub steps: u64,
    /// Stopped by `stop_after_steps` before the last epoch's end (a resume continues it).
    pub stopped: bool,
    /// Every epoch's record, the resumed run's earlier ones included.
    pub history: Vec<EpochRecord>,
    pub baseline: Option<Mae>,
    /// The epoch (1-based) and full-face MAE of `best.safetensors`.
    pub best: Option<(usize, f64)>,
    pub dir: PathBuf,
}

/// Start a run in `out` (created if need be; it must not hold another run).
///
/// `stop_after_steps` stops the run after that many optimizer steps in all, with its state saved,
/// as a kill would leave it (for tests and for time-sliced jobs).
pub fn train(
    out: &Path,
    mut options: TrainOptions,
    stop_after_steps: Option<u64>,
    observer: &mut dyn FnMut(Event<'_>),
) -> Result<Outcome> {
    options.validate()?;
    std::fs::create_dir_all(out).map_err(|source| Error::Write {
        path: out.to_path_buf(),
        source,
    })?;
    let lock = lock(out)?;
    for name in [STATE_FILE, LAST, METRICS] {
        if out.join(name).exists() {
            return Err(Error::Options(format!(
                "{} already holds a training run ({name}); continue it with --resume {}, or give \
                 another --out",
                out.display(),
                out.display()
            )));
        }
    }
    options.data = absolute(&options.data)?;
    options.val_data = options.val_data.as_deref().map(absolute).transpose()?;
    let data = Dataset::open(&options.data)?;
    refuse_problems(&data)?;
    let (train_idx, val) = split(&data, &options)?;
    let mut params = Params::fresh(&options.config, options.seed)?;
    let mut missing = Vec::new();
    if let Some(model) = &options.wav2vec2 {
        let (w, hf) = emoface_neural::checkpoint::load_wav2vec2(model)?;
        missing = params.load_wav2vec2(&w, &hf, &options.config)?;
    }
    let adam = Adam::new(
        params
            .tensors
            .iter()
            .filter(|(k, _)| is_trained(k))
            .map(|(_, t)| t.data.len()),
    );
    let state = State {
        meta: StateMeta {
            version: STATE_VERSION,
            train_clips: clip_refs(&data, &train_idx),
            val_clips: val.as_ref().map(|v| v.refs.clone()).unwrap_or_default(),
            options,
            epochs_done: 0,
            position: 0,
            steps: 0,
            epoch_loss_sum: 0.0,
            best: None,
        },
        params,
        adam,
    };
    let mut run = Run::new(
        out, lock, state, data, train_idx, val, missing, None, observer,
    )?;
    run.go(stop_after_steps)
}

/// Continue the run in `out` from its saved state.
pub fn resume(
    out: &Path,
    changes: Resume,
    stop_after_steps: Option<u64>,
    observer: &mut dyn FnMut(Event<'_>),
) -> Result<Outcome> {
    let state_path = out.join(STATE_FILE);
    let lock = state_path.exists().then(|| lock(out)).transpose()?;
    let mut state = State::read(&state_path)?;
    let o = &mut state.meta.options;
    if let Some(epochs) = changes.epochs {
        // An epoch under way must be finished.
        let least = state.meta.epochs_done + usize::from(state.meta.position > 0);
        if epochs < least {
            return Err(Error::Options(format!(
                "--epochs {epochs}: the run has already done {} epochs{}",
                state.meta.epochs_done,
                if state.meta.position > 0 {
                    " and is in the middle of the next"
                } else {
                    ""
                }
            )));
        }
        o.epochs = epochs;
    }
    if let Some(d) = changes.data {
        o.data = absolute(&d)?;
    }
    if let Some(d) = changes.val_data {
        if o.val_data.is_none() {
            return Err(Error::Options(
                "--val-data: the run holds out part of its training data for validation; a \
                 separate validation set cannot be given on resume"
                    .into(),
            ));
        }
        o.val_data = Some(absolute(&d)?);
    }
    o.validate()?;
    let data = Dataset::open(&o.data)?;
    refuse_problems(&data)?;
    let train_idx = resolve(&data, &state.meta.train_clips)?;
    let val = match &o.val_data {
        Some(path) => {
            let ds = Dataset::open(path)?;
            refuse_problems(&ds)?;
            let idx = resolve(&ds, &state.meta.val_clips)?;
            Some(ValSet::new(&ds, idx))
        }
        None if state.meta.val_clips.is_empty() => None,
        None => Some(ValSet::new(&data, resolve(&data, &state.meta.val_clips)?)),
    };
    let resumed = Some((state.meta.epochs_done, state.meta.steps));
    let lock = lock.expect("a state was read, so the folder was locked");
    let mut run = Run::new(
        out,
        lock,
        state,
        data,
        train_idx,
        val,
        Vec::new(),
        resumed,
        observer,
    )?;
    run.go(stop_after_steps)
}

fn absolute(p: &Path) -> Result<PathBuf> {
    std::fs::canonicalize(p).map_err(|source| Error::Read {
        path: p.to_path_buf(),
        source,
    })
}

fn refuse_problems(ds: &Dataset) -> Result<()> {
    match ds.problems.first() {
        Some(first) => Err(Error::Invalid {
            path: ds.path.clone(),
            count: ds.problems.len(),
            first: first.message.clone(),
        }),
        None => Ok(()),
    }
}

/// A clip of a dataset as the state records it: its index and name (checked on resume).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct ClipRef {
    index: usize,
    name: String,
}

fn clip_refs(ds: &Dataset, idx: &[usize]) -> Vec<ClipRef> {
    idx.iter()
        .map(|&i| ClipRef {
            index: i,
            name: ds.clips[i].name.clone(),
        })
        .collect()
}

fn resolve(ds: &Dataset, refs: &[ClipRef]) -> Result<Vec<usize>> {
    refs.iter()
        .map(|r| match ds.clips.get(r.index) {
            Some(c) if c.name == r.name => Ok(r.index),
            _ => Err(Error::Options(format!(
                "{}: the run used clip {} ({}), which the data no longer has at that place; \
                 resume with the data it was started with",
                ds.path.display(),
                r.index,
                r.name
            ))),
        })
        .collect()
}

/// The validation clips, as a dataset of their own for [`evaluate`].
struct ValSet {
    dataset: Dataset,
    refs: Vec<ClipRef>,
}

impl ValSet {
    fn new(ds: &Dataset, idx: Vec<usize>) -> Self {
        Self {
            refs: clip_refs(ds, &idx),
            dataset: Dataset {
                path: ds.path.clone(),
                kind: ds.kind,
                clips: idx.iter().map(|&i| ds.clips[i].clone()).collect(),
                problems: Vec::new(),
            },
        }
    }
}

/// Training clip indices and the validation set of a fresh run.
fn split(data: &Dataset, o: &TrainOptions) -> Result<(Vec<usize>, Option<ValSet>)> {
    let all: Vec<usize> = (0..data.clips.len()).collect();
    if let Some(path) = &o.val_data {
        let ds = Dataset::open(path)?;
        refuse_problems(&ds)?;
        let idx = (0..ds.clips.len()).collect();
        return Ok((all, Some(ValSet::new(&ds, idx))));
    }
    let n = all.len();
    if o.val_fraction == 0.0 || n < 2 {
        return Ok((all, None));
    }
    let k = ((o.val_fraction * n as f64).round() as usize).clamp(1, n - 1);
    let mut order = all;
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(o.seed ^ SPLIT_SALT));
    let mut val: Vec<usize> = order[..k].to_vec();
    let mut train: Vec<usize> = order[k..].to_vec();
    val.sort_unstable();
    train.sort_unstable();
    Ok((train, Some(ValSet::new(data, val))))
}

/// One training clip, ready for steps: its conv features (computed once: the extractor is
/// frozen), its emotion per frame and its labels.
pub struct TrainClip {
    /// Conv features at 60 fps, `(T, C)`.
    pub features: Tensor,
    pub weights: Vec<EmotionWeights>,
    /// `(rows, 174)`: the first `rows <= T` frames are compared.
    pub labels: Tensor,
    pub rows: usize,
    /// For messages.
    pub audio: PathBuf,
}

impl TrainClip {
    /// A clip from its speech, emotion and labelled frames (at most the speech's frame count).
    pub fn new(
        model: &EmoFace,
        speech: &Speech,
        emotion: Emotion,
        labels: &[Frame],
        audio: PathBuf,
    ) -> Result<Self> {
        let frames = speech.frame_count();
        let rows = labels.len();
        if rows == 0 || rows > frames {
            return Err(Error::Options(format!(
                "{}: {rows} labelled frames for {frames} frames of audio",
                audio.display()
            )));
        }
        let features = model
            .features(&speech.normalised(), frames)
            .map_err(|source| Error::Network {
                audio: audio.clone(),
                source,
            })?;
        let flat: Vec<f32> = labels.iter().flatten().copied().collect();
        Ok(Self {
            features,
            weights: EmotionTrack::from(emotion).frame_weights(frames, FPS),
            labels: Tensor::from_vec(flat, (rows, emoface::CONTROL_COUNT), &Device::Cpu)?,
            rows,
            audio,
        })
    }
}

/// Where one optimizer step's time went.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepTimes {
    /// Rebuilding the network from the parameters as `Var`s.
    pub build: Duration,
    /// The forward passes and losses.
    pub forward: Duration,
    /// `backward`, and the gradients gathered (and averaged) on the host.
    pub backward: Duration,
    /// The Adam update.
    pub update: Duration,
}

/// The parameters, Adam's state and one optimizer step.
pub struct Trainer {
    config: EmoFaceConfig,
    pub params: Params,
    pub adam: Adam,
    /// Tensors that are not trained, as candle tensors, made once.
    constants: HashMap<String, Tensor>,
    /// Names of the trained tensors, in the order of Adam's buffers.
    trained: Vec<String>,
    grads: Vec<Vec<f32>>,
    /// Which trained tensors got a gradient in the current step.
    received: Vec<bool>,
    regularisation: Regularisation,
    /// Seeds the regularisation's draws, with the step and the clip's place in it.
    seed: u64,
}

impl Trainer {
    /// From parameters (checked against `config` by building the network) and Adam's state
    /// (`None`: a fresh one).
    pub fn new(config: EmoFaceConfig, params: Params, adam: Option<Adam>) -> Result<Self> {
        inference_model(&params, &config)?;
        let trained: Vec<String> = params
            .tensors
            .keys()
            .filter(|k| is_trained(k))
            .cloned()
            .collect();
        let sizes: Vec<usize> = trained
            .iter()
            .map(|k| params.tensors[k].data.len())
            .collect();
        let adam = adam.unwrap_or_else(|| Adam::new(sizes.iter().copied()));
        let fits = |b: &Vec<Vec<f32>>| {
            b.len() == sizes.len() && b.iter().zip(&sizes).all(|(m, &n)| m.len() == n)
        };
        if !fits(&adam.m) || !fits(&adam.v) || adam.steps.len() != sizes.len() {
            return Err(Error::Options(
                "the optimizer state does not fit the parameters".into(),
            ));
        }
        let constants = params
            .tensors
            .iter()
            .filter(|(k, _)| !is_trained(k))
            .map(|(k, t)| Ok((k.clone(), t.to_tensor()?)))
            .collect::<Result<HashMap<_, _>>>()?;
        Ok(Self {
            grads: sizes.iter().map(|&n| vec![0f32; n]).collect(),
            received: vec![false; sizes.len()],
            config,
            params,
            adam,
            constants,
            trained,
            regularisation: Regularisation::none(),
            seed: 0,
        })
    }

    /// Train with `regularisation`, its draws seeded by `seed` (with the step and the clip's place
    /// in it, so that a resumed run draws what an uninterrupted one draws); the default is none.
    pub fn with_regularisation(mut self, regularisation: Regularisation, seed: u64) -> Self {
        self.regularisation = regularisation;
        self.seed = seed;
        self
    }

    pub fn config(&self) -> &EmoFaceConfig {
        &self.config
    }

    /// The network of the current parameters, for inference.
    pub fn inference_model(&self) -> Result<EmoFace> {
        inference_model(&self.params, &self.config)
    }

    /// Forward and backward of each clip, gradients averaged, one Adam step at `lr`: the clips'
    /// mean loss (before the step) and where the time went.
    pub fn step(&mut self, clips: &[&TrainClip], lr: f64) -> Result<(f64, StepTimes)> {
        let mut times = StepTimes::default();
        let t0 = Instant::now();
        let vars = self
            .trained
            .iter()
            .map(|k| {
                let t = &self.params.tensors[k];
                Var::from_slice(&t.data, t.shape.as_slice(), &Device::Cpu)
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        let mut map = self.constants.clone();
        for (k, v) in self.trained.iter().zip(&vars) {
            map.insert(k.clone(), v.as_tensor().clone());
        }
        let w = Weights::from_tensors(map, Source::Safetensors, Some(self.config.clone()))?;
        let model = EmoFace::with_config(&w, self.config.clone(), Precision::F32)?;
        for g in self.grads.iter_mut() {
            g.fill(0.0);
        }
        self.received.fill(false);
        times.build = t0.elapsed();
        let mut loss_sum = 0f64;
        let step = self.adam.t + 1;
        for (k, clip) in clips.iter().enumerate() {
            let t0 = Instant::now();
            let mut pass = TrainPass::new(
                &self.regularisation,
                regularisation_seed(self.seed, step, k),
            );
            let y = model
                .decode_train(&clip.features, &clip.weights, &mut pass)
                .map_err(|source| Error::Network {
                    audio: clip.audio.clone(),
                    source,
                })?;
            let y = y.narrow(0, 0, clip.rows)?;
            let loss = (y - &clip.labels)?.sqr()?.mean_all()?;
            let value = f64::from(loss.to_scalar::<f32>()?);
            times.forward += t0.elapsed();
            if !value.is_finite() {
                return Err(Error::Options(format!(
                    "{}: the loss is {value} at step {step}: training diverged; try a lower --lr",
                    clip.audio.display(),
                )));
            }
            loss_sum += value;
            let t0 = Instant::now();
            let store = loss.backward()?;
            let mut missing = Vec::new();
            for (((k, var), acc), got) in self
                .trained
                .iter()
                .zip(&vars)
                .zip(self.grads.iter_mut())
                .zip(self.received.iter_mut())
            {
                match store.get(var.as_tensor()) {
                    Some(g) => {
                        let g = g.flatten_all()?.to_vec1::<f32>()?;
                        for (a, &x) in acc.iter_mut().zip(&g) {
                            *a += x;
                        }
                        *got = true;
                    }
                    // A layer LayerDrop skipped, no frame masked, a weight the decoder never
                    // reads: no gradient, as in torch.
                    None if !(pass.reads(k) && model.reads(k)) => {}
                    None => missing.push(k.as_str()),
                }
            }
            if !missing.is_empty() {
                return Err(Error::Options(format!(
                    "no gradient reaches {} of the {} trained tensors (e.g. {}); the network's \
                     training path is broken",
                    missing.len(),
                    self.trained.len(),
                    missing[..missing.len().min(3)].join(", ")
                )));
            }
            times.backward += t0.elapsed();
        }
        drop(model);
        let t0 = Instant::now();
        if clips.len() > 1 {
            let scale = 1.0 / clips.len() as f32;
            for g in self.grads.iter_mut() {
                for x in g.iter_mut() {
                    *x *= scale;
                }
            }
        }
        times.backward += t0.elapsed();
        let t0 = Instant::now();
        let mut slices: Vec<&mut [f32]> = self
            .params
            .tensors
            .iter_mut()
            .filter(|(k, _)| is_trained(k))
            .map(|(_, t)| t.data.as_mut_slice())
            .collect();
        let grads: Vec<Option<&[f32]>> = self
            .grads
            .iter()
            .zip(&self.received)
            .map(|(g, &got)| got.then_some(g.as_slice()))
            .collect();
        self.adam.step(lr, &mut slices, &grads);
        times.update = t0.elapsed();
        Ok((loss_sum / clips.len() as f64, times))
    }
}

/// The trivial model: the mean training frame, for every frame.
struct MeanEngine {
    frame: Frame,
}

impl Engine for MeanEngine {
    fn name(&self) -> &str {
        "training-label mean"
    }

    fn animate_with_progress(
        &self,
        speech: &Speech,
        _emotion: &EmotionTrack,
        _progress: Progress<'_>,
    ) -> std::result::Result<Animation, EngineError> {
        Ok(Animation::new(FPS, vec![self.frame; speech.frame_count()]))
    }
}

/// The JSON part of the state.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct StateMeta {
    version: u32,
    options: TrainOptions,
    train_clips: Vec<ClipRef>,
    val_clips: Vec<ClipRef>,
    /// Complete epochs.
    epochs_done: usize,
    /// Clips of epoch `epochs_done` done (always a multiple of `accumulate`).
    position: usize,
    /// Optimizer steps done (Adam's `t`).
    steps: u64,
    /// Sum of the losses of the current epoch's clips done.
    #[serde(with = "exact")]
    epoch_loss_sum: f64,
    best: Option<Best>,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
struct Best {
    epoch: usize,
    #[serde(with = "exact")]
    full: f64,
}

struct State {
    meta: StateMeta,
    params: Params,
    adam: Adam,
}

/// The training state as one safetensors file: the parameters (`model.*`), Adam's moments
/// (`adam.m.*`, `adam.v.*`) and step counts (`adam.step.*`, one f64 each: exact up to 2^53) and
/// the JSON of `meta` in the metadata.
fn write_state(path: &Path, meta: &StateMeta, params: &Params, adam: &Adam) -> Result<()> {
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
    fn read(path: &Path) -> Result<Self> {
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

/// Write `path` through a temporary file in its folder, synced, then renamed over it. `write` may
/// replace the temporary file with its own (safetensors does): the file renamed over `path` gets
/// the mode the temporary file was made with (0666 less the umask).
fn atomically(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let err = |source| Error::Write {
        path: path.to_path_buf(),
        source,
    };
    let tmp = emoface::formats::TempOutput::beside(path, TEMP_PREFIX, ".tmp").map_err(err)?;
    let mode = tmp.mode();
    write(tmp.path())?;
    std::fs::File::open(tmp.path())
        .and_then(|f| f.sync_all())
        .map_err(err)?;
    #[cfg(unix)]
    if let Some(mode) = mode {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(mode)).map_err(err)?;
    }
    tmp.persist(path).map_err(err)
}

/// The lock file a live run holds in its folder.
const LOCK_FILE: &str = ".emoface-train.lock";

/// Lock the run folder `dir` for this process (released when the file is dropped, or the process
/// dies), so that two runs never write one folder.
fn lock(dir: &Path) -> Result<std::fs::File> {
    let path = dir.join(LOCK_FILE);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|source| Error::Write {
            path: path.clone(),
            source,
        })?;
    fs4::FileExt::try_lock(&file).map_err(|_| {
        Error::Options(format!(
            "{}: another `emoface train` is running in this folder",
            dir.display()
        ))
    })?;
    Ok(file)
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

/// The inference network of some parameters.
fn inference_model(params: &Params, config: &EmoFaceConfig) -> Result<EmoFace> {
    Ok(EmoFace::with_config(
        &params.to_weights(config)?,
        config.clone(),
        Precision::F32,
    )?)
}

struct Run<'a> {
    dir: PathBuf,
    /// Held for the run's life.
    _lock: std::fs::File,
    meta: StateMeta,
    trainer: Trainer,
    clips: Vec<TrainClip>,
    val: Option<ValSet>,
    baseline: Option<Mae>,
    history: Vec<EpochRecord>,
    started: Instant,
    observer: &'a mut dyn FnMut(Event<'_>),
}

impl<'a> Run<'a> {
    #[allow(clippy::too_many_arguments)]
    fn new(
        out: &Path,
        lock: std::fs::File,
        state: State,
        data: Dataset,
        train_idx: Vec<usize>,
        val: Option<ValSet>,
        missing_wav2vec2: Vec<String>,
        resumed: Option<(usize, u64)>,
        observer: &'a mut dyn FnMut(Event<'_>),
    ) -> Result<Self> {
        let started = Instant::now();
        if train_idx.is_empty() {
            return Err(Error::Options(format!(
                "{}: no training clips",
                data.path.display()
            )));
        }
        let State { meta, params, adam } = state;
        let o = &meta.options;
        let trainer = Trainer::new(o.config.clone(), params, Some(adam))?
            .with_regularisation(o.regularisation.clone(), o.seed);
        let model = trainer.inference_model()?;
        let total = train_idx.len();
        let mut clips = Vec::with_capacity(total);
        let mut sum = vec![0f64; emoface::CONTROL_COUNT];
        let mut frames = 0usize;
        for (n, &i) in train_idx.iter().enumerate() {
            let clip = load_clip(&data.clips[i], &model)?;
            let labels = clip.labels.flatten_all()?.to_vec1::<f32>()?;
            for row in labels.chunks_exact(emoface::CONTROL_COUNT) {
                for (s, &v) in sum.iter_mut().zip(row) {
                    *s += f64::from(v);
                }
            }
            frames += clip.rows;
            clips.push(clip);
            observer(Event::Loading { done: n + 1, total });
        }
        drop(model);
        let mut mean = [0f32; emoface::CONTROL_COUNT];
        for (m, s) in mean.iter_mut().zip(&sum) {
            *m = (s / frames as f64) as f32;
        }
        let baseline = match &val {
            Some(v) => {
                let engine = MeanEngine { frame: mean };
                evaluate(&v.dataset, &[&engine], &mut |_, _| {})?
                    .remove(0)
                    .overall
                    .mae
            }
            None => None,
        };
        std::fs::create_dir_all(out).map_err(|source| Error::Write {
            path: out.to_path_buf(),
            source,
        })?;
        emoface::formats::remove_stale_temp_files(out);
        // A new run saves its state before anything else, so that it can be resumed wherever it
        // is killed (a folder with metrics or checkpoints but no state could be neither resumed
        // nor restarted).
        if resumed.is_none() {
            write_state(&out.join(STATE_FILE), &meta, &trainer.params, &trainer.adam)?;
        }
        let history = metrics::keep_until(&out.join(METRICS), meta.epochs_done)?;
        let o = &meta.options;
        let info = Started {
            train_clips: clips.len(),
            val_clips: val.as_ref().map_or(0, |v| v.dataset.clips.len()),
            train_frames: frames,
            parameters: trainer.params.parameter_count(),
            trained: trainer.params.trained_count(),
            baseline,
            resumed,
            missing_wav2vec2,
            epochs: o.epochs,
            steps_per_epoch: clips.len().div_ceil(o.accumulate),
        };
        write_run_json(&out.join(RUN_JSON), &meta, &info)?;
        observer(Event::Started(&info));
        Ok(Self {
            dir: out.to_path_buf(),
            _lock: lock,
            meta,
            trainer,
            clips,
            val,
            baseline,
            history,
            started,
            observer,
        })
    }

    fn go(&mut self, stop_after_steps: Option<u64>) -> Result<Outcome> {
        let o = self.meta.options.clone();
        let n = self.clips.len();
        while self.meta.epochs_done < o.epochs {
            let epoch = self.meta.epochs_done;
            let lr = step_lr(o.lr, o.step_size, o.gamma, epoch);
            let order = epoch_order(n, o.seed, epoch);
            let mut stopping = false;
            while self.meta.position < n {
                let at = self.meta.position;
                let group: Vec<&TrainClip> = order[at..(at + o.accumulate).min(n)]
                    .iter()
                    .map(|&c| &self.clips[c])
                    .collect();
                let (loss, _) = self.trainer.step(&group, lr)?;
                let meta = &mut self.meta;
                meta.position += group.len();
                meta.steps += 1;
                meta.epoch_loss_sum += loss * group.len() as f64;
                (self.observer)(Event::Step {
                    epoch,
                    position: meta.position,
                    clips: n,
                    steps: meta.steps,
                    loss,
                    epoch_loss: meta.epoch_loss_sum / meta.position as f64,
                    lr,
                });
                let stop = stop_after_steps.is_some_and(|s| meta.steps >= s);
                let save =
                    o.save_every_steps > 0 && meta.steps.is_multiple_of(o.save_every_steps as u64);
                if meta.position < n && (stop || save) {
                    self.save_state()?;
                }
                if stop {
                    if self.meta.position < n {
                        return Ok(self.outcome(true));
                    }
                    stopping = true;
                }
            }
            self.end_epoch(epoch, lr)?;
            if stopping && self.meta.epochs_done < o.epochs {
                return Ok(self.outcome(true));
            }
        }
        Ok(self.outcome(false))
    }

    fn save_state(&self) -> Result<()> {
        write_state(
            &self.dir.join(STATE_FILE),
            &self.meta,
            &self.trainer.params,
            &self.trainer.adam,
        )
    }

    fn end_epoch(&mut self, epoch: usize, lr: f64) -> Result<()> {
        let o = &self.meta.options;
        let config = o.config.clone();
        let n = self.clips.len();
        let done = epoch + 1;
        let due = done.is_multiple_of(o.val_every) || done == o.epochs;
        let val = match (&self.val, due) {
            (Some(v), true) => {
                (self.observer)(Event::Validating { epoch });
                let model = self.trainer.inference_model()?;
                let engine = NeuralEngine::new(model, LongAudio::Auto)?;
                evaluate(&v.dataset, &[&engine], &mut |_, _| {})?
                    .remove(0)
                    .overall
                    .mae
            }
            _ => None,
        };
        let best = match (val, self.meta.best) {
            (Some(m), Some(b)) => m.full < b.full,
            (Some(_), None) => true,
            _ => false,
        };
        let record = EpochRecord {
            epoch: done,
            steps: self.meta.steps,
            lr,
            train_loss: self.meta.epoch_loss_sum / n as f64,
            val_full: val.map(|m| m.full),
            val_mouth: val.map(|m| m.mouth),
            val_eye: val.map(|m| m.eye),
            best,
            elapsed_s: self.started.elapsed().as_secs_f64(),
        };
        metrics::append(&self.dir.join(METRICS), &record)?;
        write_checkpoint(&self.trainer.params, &config, &self.dir.join(LAST))?;
        if let (true, Some(m)) = (best, val) {
            write_checkpoint(&self.trainer.params, &config, &self.dir.join(BEST))?;
            self.meta.best = Some(Best {
                epoch: done,
                full: m.full,
            });
        }
        self.history.push(record);
        metrics::write_loss_curve(
            &self.dir.join(LOSS_PNG),
            &self.history,
            self.baseline.as_ref(),
        )?;
        let meta = &mut self.meta;
        meta.epochs_done = done;
        meta.position = 0;
        meta.epoch_loss_sum = 0.0;
        self.save_state()?;
        if let Some(r) = self.history.last() {
            (self.observer)(Event::Epoch(r));
        }
        Ok(())
    }

    fn outcome(&self, stopped: bool) -> Outcome {
        Outcome {
            epochs_done: self.meta.epochs_done,
            steps: self.meta.steps,
            stopped,
            history: self.history.clone(),
            baseline: self.baseline,
            best: self.meta.best.map(|b| (b.epoch, b.full)),
            dir: self.dir.clone(),
        }
    }
}

/// The clip order of epoch `epoch`: a permutation from a stream of its own.
fn epoch_order(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    let stream = seed ^ ORDER_SALT ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(stream));
    order
}

/// The seed of the regularisation draws of clip `k` of optimizer step `step` (1-based): a stream
/// of its own, whatever came before.
fn regularisation_seed(seed: u64, step: u64, k: usize) -> u64 {
    seed ^ REGULARISATION_SALT
        ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (k as u64).wrapping_mul(0xD1B5_4A32_D192_ED03)
}

fn load_clip(clip: &Clip, model: &EmoFace) -> Result<TrainClip> {
    let loaded = clip.load()?;
    if loaded.controls.is_empty() {
        return Err(Error::Options(format!(
            "{}: no labelled frames",
            clip.controls.display()
        )));
    }
    TrainClip::new(
        model,
        &loaded.speech,
        clip.emotion,
        loaded.controls.frames(),
        clip.audio.clone(),
    )
}

/// `run.json`: the options, the split and the sizes, for people and scripts.
fn write_run_json(path: &Path, meta: &StateMeta, info: &Started) -> Result<()> {
    #[derive(Serialize)]
    struct RunJson<'a> {
        options: &'a TrainOptions,
        train_clips: Vec<&'a str>,
        val_clips: Vec<&'a str>,
        train_frames: usize,
        parameters: usize,
        trained: usize,
        baseline_val: Option<Mae>,
    }
    let doc = RunJson {
        options: &meta.options,
        train_clips: meta.train_clips.iter().map(|c| c.name.as_str()).collect(),
        val_clips: meta.val_clips.iter().map(|c| c.name.as_str()).collect(),
        train_frames: info.train_frames,
        parameters: info.parameters,
        trained: info.trained,
        baseline_val: info.baseline,
    };
    let mut text = serde_json::to_string_pretty(&doc).map_err(|e| Error::Options(e.to_string()))?;
    text.push('\n');
    emoface::formats::write_atomically_with_prefix(path, text.as_bytes(), TEMP_PREFIX)?;
    Ok(())
}

/// f64 as the shortest text that reads back to the same bits (serde_json's default float parser
/// may be one ulp off); numbers are accepted too.
mod exact {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format!("{x:?}"))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Num {
            Text(String),
            Number(f64),
        }
        match Num::deserialize(d)? {
            Num::Number(x) => Ok(x),
            Num::Text(s) => s.parse().map_err(serde::de::Error::custom),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epoch_orders_are_permutations_and_differ() {
        let a = epoch_order(20, 7, 0);
        let b = epoch_order(20, 7, 1);
        let mut s = a.clone();
        s.sort_unstable();
        assert_eq!(s, (0..20).collect::<Vec<_>>());
        assert_ne!(a, b);
        assert_eq!(a, epoch_order(20, 7, 0));
    }

    #[test]
    fn a_locked_run_folder_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let held = lock(dir.path()).unwrap();
        let e = lock(dir.path()).unwrap_err().to_string();
        assert!(e.contains("another `emoface train`"), "{e}");
        drop(held);
        lock(dir.path()).unwrap();
    }

    #[test]
    fn exact_floats_round_trip() {
        #[derive(Serialize, Deserialize)]
        struct X {
            #[serde(with = "exact")]
            x: f64,
        }
        for x in [
            1e-5,
            0.995,
            0.1 + 0.2,
            f64::MIN_POSITIVE,
            12_345.678_901_234_567,
        ] {
            let s = serde_json::to_string(&X { x }).unwrap();
            let back: X = serde_json::from_str(&s).unwrap();
            assert_eq!(back.x.to_bits(), x.to_bits(), "{s}");
        }
        let plain: X = serde_json::from_str(r#"{"x": 0.5}"#).unwrap();
        assert_eq!(plain.x, 0.5);
    }
}
