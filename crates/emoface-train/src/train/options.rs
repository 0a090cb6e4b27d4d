//! [`TrainOptions`]: everything that defines a run, and its check.

use std::path::PathBuf;

use emoface_neural::{EmoFaceConfig, Regularisation};
use serde::{Deserialize, Serialize};

use super::exact;
use crate::error::{Error, Result};

/// Everything that defines a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Training data: a reference-layout folder or a manifest ([`crate::Dataset::open`]).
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

    pub(super) fn validate(&self) -> Result<()> {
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
