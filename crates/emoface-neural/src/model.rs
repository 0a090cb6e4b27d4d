//! The whole EmoFace network, in the reference forward's order:
//!
//! ```text
//! samples ─> audio_encoder.feature_extractor ─> (L, 512) at ~50 Hz
//!         ─> linear interpolation to T frames (align_corners) ─> audio_encoder.{feature_projection,
//!            encoder} ─> in_fn ─> + positional encoding ─> + emotion ─> encoder (Audio2Rig) ─> out_fn
//! ```

use std::ops::Range;
use std::path::Path;

use candle_core::{Device, Tensor};
use emoface::emotion::EmotionWeights;

use crate::audio_encoder::{FeatureExtractor, Wav2Vec2};
use crate::audio2rig::Audio2Rig;
use crate::checkpoint::{self, Weights};
use crate::config::{CONTROLS, EmoFaceConfig, Form};
use crate::emotion_encoder::EmotionEncoder;
use crate::error::NeuralError;
use crate::nn::{Linear, Precision};
use crate::regularisation::{TrainPass, dropout};

type Result<T> = std::result::Result<T, NeuralError>;

pub struct EmoFace {
    config: EmoFaceConfig,
    precision: Precision,
    device: Device,
    audio_encoder: Wav2Vec2,
    in_fn: Linear,
    /// `pos_encoder.pe` rows as stored (`(max_len, 1, d)` in the reference), if the file has them.
    pe: Option<Tensor>,
    emotion: EmotionEncoder,
    encoder: Audio2Rig,
    out_fn: Linear,
}

impl EmoFace {
    /// Load a checkpoint (`.pth` or `.safetensors`), checking every tensor; exact f32.
    ///
    /// The file is memory-mapped and, on AVX2, the layers' weights are read from it in place
    /// ([`crate::checkpoint::MappedF32`]): while the model lives, the file must not be rewritten
    /// in place; replacing it by rename is safe.
    pub fn load(path: &Path) -> Result<Self> {
        Self::load_with(path, Precision::F32)
    }

    /// [`EmoFace::load`] with the weight products in `precision`.
    pub fn load_with(path: &Path, precision: Precision) -> Result<Self> {
        Self::from_weights_with(&checkpoint::load(path)?, precision)
    }

    /// [`EmoFace::load_with`] onto `device` ([`crate::parse_device`]): a CUDA model holds its
    /// weights there and runs on candle's ops, in f32.
    pub fn load_on(path: &Path, precision: Precision, device: &Device) -> Result<Self> {
        Self::from_weights_with(&checkpoint::load(path)?.on(device), precision)
    }

    /// Build from weights; the config is the one they record, else inferred from their shapes.
    pub fn from_weights(w: &Weights) -> Result<Self> {
        Self::from_weights_with(w, Precision::F32)
    }

    pub fn from_weights_with(w: &Weights, precision: Precision) -> Result<Self> {
        let config = match &w.config {
            Some(c) => c.clone(),
            None => EmoFaceConfig::infer(w)?,
        };
        Self::with_config(w, config, precision)
    }

    /// Build with an explicit config (e.g. to read reference weights as the intended form).
    ///
    /// On the CPU the weights are packed for this crate's kernels (see `cpu`); weights that
    /// track gradients, or live on another device ([`Weights::on`]), stay candle tensors and run on
    /// candle's ops there.
    pub fn with_config(w: &Weights, config: EmoFaceConfig, precision: Precision) -> Result<Self> {
        config.validate()?;
        let device = w.device();
        if !device.is_cpu() && precision != Precision::F32 {
            return Err(NeuralError::Config(
                "bf16 runs only on the CPU, with Intel AMX; on CUDA the network runs in f32".into(),
            ));
        }
        let root = w.pp("");
        let c = &config;
        let h = c.audio.hidden_size;
        let d = c.d_model;
        let audio_encoder = Wav2Vec2::load(&root.pp("audio_encoder"), &c.audio, precision)?;
        let pe = w.get_optional("pos_encoder.pe")?;
        if let Some(t) = &pe {
            let dims = t.dims();
            if !(dims.len() == 3 && dims[0] >= 1 && dims[1] == 1 && dims[2] == d) {
                return Err(NeuralError::Shape {
                    name: "pos_encoder.pe".into(),
                    expected: format!("[max_len, 1, {d}]"),
                    found: dims.to_vec(),
                });
            }
        }
        let model = Self {
            audio_encoder,
            in_fn: Linear::load(&root.pp("in_fn"), h, d)?.pack(precision)?,
            pe: pe.map(|t| t.squeeze(1)).transpose()?,
            emotion: EmotionEncoder::load(&root, c.emotion_dim, d)?,
            encoder: Audio2Rig::load(&root.pp("encoder"), c, precision)?,
            out_fn: Linear::load(&root.pp("out_fn"), d, CONTROLS)?.pack(precision)?,
            config,
            precision,
            device,
        };
        w.finish()?;
        Ok(model)
    }

    pub fn config(&self) -> &EmoFaceConfig {
        &self.config
    }

    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Where the network runs; [`EmoFace::forward`]'s output lives there.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Fewest samples the conv stack accepts (400 at 16 kHz, 25 ms, for the base stack).
    pub fn min_samples(&self) -> usize {
        self.config.audio.receptive_field()
    }

    /// Normalised 16 kHz samples and one emotion blend per output frame in, `(T, 174)` out before
    /// post-processing, `T = weights.len()`.
    pub fn forward(&self, samples: &[f32], weights: &[EmotionWeights]) -> Result<Tensor> {
        self.decode(&self.features(samples, weights.len())?, 0, weights)
    }

    /// The conv features interpolated to `t` frames, `(t, 512)`: everything before the first
    /// layer that looks beyond its neighbourhood, so any split of them in time is exact.
    pub fn features(&self, samples: &[f32], t: usize) -> Result<Tensor> {
        if samples.len() < self.min_samples() {
            return Err(NeuralError::TooShort {
                samples: samples.len(),
                min: self.min_samples(),
            });
        }
        if t == 0 {
            return Err(NeuralError::Config("no frames to animate".into()));
        }
        let features = self.audio_encoder.feature_extractor.forward(samples)?;
        interpolate_align_corners(&features, t)
    }

    /// Frames `first..first + rows` of the clip from their [`EmoFace::features`] rows: `(rows, 174)`.
    pub fn decode(
        &self,
        features: &Tensor,
        first: usize,
        weights: &[EmotionWeights],
    ) -> Result<Tensor> {
        self.decode_rows(features, first, weights, 0..features.dim(0)?)
    }

    /// [`EmoFace::decode`]'s rows `rows` only, `(rows.len(), 174)`. wav2vec 2.0 still encodes
    /// every row (they attend to each other); in the reference form Audio2Rig treats each frame
    /// on its own, so only the asked rows go through it.
    pub fn decode_rows(
        &self,
        features: &Tensor,
        first: usize,
        weights: &[EmotionWeights],
        rows: Range<usize>,
    ) -> Result<Tensor> {
        self.decode_with(features, first, weights, rows, None)
    }

    /// [`EmoFace::decode`] of a whole clip in training: dropout, LayerDrop and SpecAugment drawn
    /// by `train` (see [`crate::regularisation`]).
    pub fn decode_train(
        &self,
        features: &Tensor,
        weights: &[EmotionWeights],
        train: &mut TrainPass,
    ) -> Result<Tensor> {
        self.decode_with(features, 0, weights, 0..features.dim(0)?, Some(train))
    }

    fn decode_with(
        &self,
        features: &Tensor,
        first: usize,
        weights: &[EmotionWeights],
        rows: Range<usize>,
        mut train: Option<&mut TrainPass>,
    ) -> Result<Tensor> {
        let t = features.dim(0)?;
        let features = &features.to_device(&self.device)?;
        if rows.start >= rows.end || rows.end > t || weights.len() != t {
            return Err(NeuralError::Config(format!(
                "rows {rows:?} of {t} features with {} emotion weights",
                weights.len()
            )));
        }
        let hidden = match train.as_deref_mut() {
            Some(pass) => self.audio_encoder.encode_train(features, pass)?,
            None => self.audio_encoder.encode(features)?,
        };
        let x = match self.config.form {
            Form::Reference => {
                let x = self
                    .in_fn
                    .forward(&hidden.narrow(0, rows.start, rows.len())?)?;
                let x = self.pos_encoder(x, 0..1, train.as_deref_mut())?;
                let x = (x + self.emotion.forward(&weights[rows.clone()])?)?;
                self.encoder.forward_with(&x, train)?
            }
            Form::Intended => {
                let x = self.in_fn.forward(&hidden)?;
                let x = self.pos_encoder(x, first..first + t, train.as_deref_mut())?;
                let x = (x + self.emotion.forward(weights)?)?;
                self.encoder
                    .forward_with(&x, train)?
                    .narrow(0, rows.start, rows.len())?
            }
        };
        self.out_fn.forward(&x)
    }

    /// Whether the forward reads checkpoint tensor `name` (trainers check that every trained tensor
    /// it reads gets a gradient): not the recurrent weights of the reference form's LSTM, whose
    /// every sequence is one frame long.
    pub fn reads(&self, name: &str) -> bool {
        name.strip_prefix("encoder.")
            .is_none_or(|rest| self.encoder.reads(rest))
    }

    /// The conv stack (`audio_encoder.feature_extractor`), for callers that run it in pieces.
    pub fn feature_extractor(&self) -> &FeatureExtractor {
        &self.audio_encoder.feature_extractor
    }

    /// `pos_encoder`: the positions of `rows` added (one row is broadcast to every frame), then its
    /// dropout in training; nothing without positional encoding (the ablation).
    fn pos_encoder(
        &self,
        x: Tensor,
        rows: Range<usize>,
        train: Option<&mut TrainPass>,
    ) -> Result<Tensor> {
        if !self.config.positional_encoding {
            return Ok(x);
        }
        let x = x.broadcast_add(&self.positions(rows.start, rows.end)?)?;
        dropout(train, x, |r| r.pos_encoder_dropout)
    }

    /// Rows `from..to` of the sinusoidal table: the stored buffer's, computed beyond it.
    fn positions(&self, from: usize, to: usize) -> Result<Tensor> {
        let d = self.config.d_model;
        let stored = self.pe.as_ref().map_or(Ok(0), |pe| pe.dim(0))?;
        let split = to.min(stored).max(from);
        let mut rows = Vec::with_capacity(2);
        if let Some(pe) = self.pe.as_ref().filter(|_| split > from) {
            rows.push(pe.narrow(0, from, split - from)?);
        }
        if to > split {
            rows.push(sinusoid(split, to, d, &self.device)?);
        }
        Ok(Tensor::cat(&rows, 0)?)
    }
}

/// The positional buffer as torch builds it, in f32: `PE(p, 2i) = sin(p * exp(2i * -ln(1e4) / d))`.
fn sinusoid(from: usize, to: usize, d: usize, device: &Device) -> Result<Tensor> {
    let k = (-(10000f64.ln()) / d as f64) as f32;
    let div: Vec<f32> = (0..d).step_by(2).map(|i| (i as f32 * k).exp()).collect();
    let mut pe = vec![0f32; (to - from) * d];
    for (row, p) in pe.chunks_exact_mut(d).zip(from..to) {
        for (i, &dv) in div.iter().enumerate() {
            let a = p as f32 * dv;
            row[2 * i] = a.sin();
            if 2 * i + 1 < d {
                row[2 * i + 1] = a.cos();
            }
        }
    }
    Ok(Tensor::from_vec(pe, (to - from, d), device)?)
}

/// `F.interpolate(mode="linear", align_corners=True)` along time, `(L, C)` to `(T, C)`, in f32 as
/// torch computes it (on the host: it is a small part of the work; the result goes back to `x`'s
/// device).
pub fn interpolate_align_corners(x: &Tensor, t: usize) -> Result<Tensor> {
    let (l, c) = x.dims2()?;
    let src = x.flatten_all()?.to_vec1::<f32>()?;
    let scale = if t > 1 {
        (l - 1) as f32 / (t - 1) as f32
    } else {
        0.0
    };
    let mut out = vec![0f32; t * c];
    for (i, row) in out.chunks_exact_mut(c).enumerate() {
        let pos = scale * i as f32;
        let i0 = (pos as usize).min(l - 1);
        let i1 = if i0 + 1 < l { i0 + 1 } else { i0 };
        let lambda1 = pos - i0 as f32;
        let lambda0 = 1.0 - lambda1;
        let (a, b) = (&src[i0 * c..(i0 + 1) * c], &src[i1 * c..(i1 + 1) * c]);
        for ((o, &a), &b) in row.iter_mut().zip(a).zip(b) {
            *o = lambda0 * a + lambda1 * b;
        }
    }
    Ok(Tensor::from_vec(out, (t, c), x.device())?)
}
