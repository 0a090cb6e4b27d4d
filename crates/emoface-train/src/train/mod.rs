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
//!
//! One file a job: [`TrainOptions`] in `options`, the train/validation split in `split`, the
//! optimizer step ([`Trainer`]) in `step`, the saved state and checkpoints in `state`, the run
//! folder's atomic writes and lock in `files`, and the loop over epochs in `run`; here, the entry
//! points [`train`] and [`resume`] and what they report.

mod exact;
mod files;
mod options;
mod run;
mod split;
mod state;
mod step;

use std::path::{Path, PathBuf};

use crate::dataset::Dataset;
use crate::error::{Error, Result};
use crate::eval::Mae;
use crate::init::{Params, is_trained};
use crate::metrics::EpochRecord;
use crate::optim::Adam;
use files::lock;
use run::Run;
use split::{ValSet, clip_refs, refuse_problems, resolve, split};
use state::{STATE_VERSION, State, StateMeta};

pub use options::TrainOptions;
pub use state::write_checkpoint;
pub use step::{StepTimes, TrainClip, Trainer};

/// Files of a run's folder.
pub const STATE_FILE: &str = "train-state.safetensors";
pub const LAST: &str = "last.safetensors";
pub const BEST: &str = "best.safetensors";
pub const METRICS: &str = "metrics.jsonl";
pub const LOSS_PNG: &str = "loss.png";
pub const RUN_JSON: &str = "run.json";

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
