//! Training-time regularisation, as the reference trains: dropout, LayerDrop and SpecAugment.
//!
//! [`Regularisation`] holds the probabilities (a run's options); a [`TrainPass`] is one training
//! forward's random draws, passed to [`crate::EmoFace::decode_train`]. Inference never sees
//! either: without a pass every block runs as before, bit for bit.
//!
//! The sites, in the reference's modules:
//! - `audio_encoder` (transformers' `Wav2Vec2Model`, `modeling_wav2vec2.py`):
//!   `feature_projection.dropout` (`feat_proj_dropout`) after the projection; then SpecAugment's
//!   time masking (`_mask_hidden_states`): masked frames replaced by `masked_spec_embed`; the
//!   encoder's `dropout` (`hidden_dropout`) after its layer norm; per layer, LayerDrop
//!   (`layerdrop`: the whole layer skipped), `attention_dropout` on the attention probabilities,
//!   `hidden_dropout` after the attention's `out_proj`, `activation_dropout` after the FFN's GELU and
//!   `hidden_dropout` after its `output_dense`.
//! - `pos_encoder`: dropout on `x + pe` (before the emotion is added).
//! - `encoder` (torch's `nn.TransformerEncoderLayer(dropout=...)`): the attention probabilities
//!   (`MultiheadAttention`'s dropout), `dropout1` after the attention, `dropout` after the FFN's
//!   ReLU, `dropout2` after `linear2`. In the reference form attention runs over one token, so its
//!   probability dropout zeroes (or scales by `1 / (1 - p)`) a frame's whole head of the value path.
//!
//! Dropout is torch's: each value kept with probability `1 - p` and scaled by `1 / (1 - p)`.
//! SpecAugment's spans follow transformers' `_compute_mask_indices` (no attention mask, batch 1).

use candle_core::{DType, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::NeuralError;

type Result<T> = std::result::Result<T, NeuralError>;

/// The probabilities of every regularisation site (names as transformers' `Wav2Vec2Config` for
/// wav2vec 2.0's).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Regularisation {
    /// wav2vec 2.0's `feature_projection.dropout`.
    pub feat_proj_dropout: f64,
    /// wav2vec 2.0's attention probabilities.
    pub attention_dropout: f64,
    /// wav2vec 2.0: after the encoder's layer norm, after each attention and each FFN.
    pub hidden_dropout: f64,
    /// wav2vec 2.0: inside each FFN, after the GELU.
    pub activation_dropout: f64,
    /// wav2vec 2.0: probability of skipping each encoder layer.
    pub layerdrop: f64,
    /// SpecAugment: share of frames that start a masked span (before overlaps).
    pub mask_time_prob: f64,
    /// SpecAugment: frames per masked span.
    pub mask_time_length: usize,
    /// SpecAugment: fewest spans per clip.
    pub mask_time_min_masks: usize,
    /// `pos_encoder`'s dropout.
    pub pos_encoder_dropout: f64,
    /// Audio2Rig's `TransformerEncoderLayer(dropout=...)`: all four of its sites.
    pub audio2rig_dropout: f64,
}

impl Regularisation {
    /// As the reference trains: facebook/wav2vec2-base-960h's `config.json` for wav2vec 2.0 (0.1
    /// everywhere, LayerDrop 0.1, SpecAugment 0.05 x 10 frames, at least 2 spans) and 0.1 for
    /// `pos_encoder` and Audio2Rig (the spec).
    pub fn reference() -> Self {
        Self {
            feat_proj_dropout: 0.1,
            attention_dropout: 0.1,
            hidden_dropout: 0.1,
            activation_dropout: 0.1,
            layerdrop: 0.1,
            mask_time_prob: 0.05,
            mask_time_length: 10,
            mask_time_min_masks: 2,
            pos_encoder_dropout: 0.1,
            audio2rig_dropout: 0.1,
        }
    }

    /// No regularisation: a training forward computes the inference forward.
    pub fn none() -> Self {
        Self {
            feat_proj_dropout: 0.0,
            attention_dropout: 0.0,
            hidden_dropout: 0.0,
            activation_dropout: 0.0,
            layerdrop: 0.0,
            mask_time_prob: 0.0,
            pos_encoder_dropout: 0.0,
            audio2rig_dropout: 0.0,
            ..Self::reference()
        }
    }

    /// Every probability in `[0, 1)` (LayerDrop and SpecAugment's in `[0, 1]`), spans of at least
    /// one frame; the error names the option.
    pub fn validate(&self) -> Result<()> {
        let below_one = [
            ("feat_proj_dropout", self.feat_proj_dropout),
            ("attention_dropout", self.attention_dropout),
            ("hidden_dropout", self.hidden_dropout),
            ("activation_dropout", self.activation_dropout),
            ("pos_encoder_dropout", self.pos_encoder_dropout),
            ("audio2rig_dropout", self.audio2rig_dropout),
        ];
        for (name, p) in below_one {
            if !(0.0..1.0).contains(&p) {
                return Err(NeuralError::Config(format!(
                    "{name} {p}: a dropout probability must be at least 0 and below 1"
                )));
            }
        }
        for (name, p) in [
            ("layerdrop", self.layerdrop),
            ("mask_time_prob", self.mask_time_prob),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(NeuralError::Config(format!(
                    "{name} {p}: a probability must be between 0 and 1"
                )));
            }
        }
        if self.mask_time_length == 0 {
            return Err(NeuralError::Config(
                "mask_time_length must be at least 1 frame".into(),
            ));
        }
        Ok(())
    }
}

/// The random draws of one training forward, and what they left out (for the gradient check).
pub struct TrainPass<'a> {
    settings: &'a Regularisation,
    rng: ChaCha8Rng,
    dropped_layers: Vec<usize>,
    masked_frames: usize,
}

impl<'a> TrainPass<'a> {
    /// A pass drawing from a ChaCha8 stream seeded with `seed`: the same seed, the same draws.
    pub fn new(settings: &'a Regularisation, seed: u64) -> Self {
        Self {
            settings,
            rng: ChaCha8Rng::seed_from_u64(seed),
            dropped_layers: Vec::new(),
            masked_frames: 0,
        }
    }

    pub fn settings(&self) -> &Regularisation {
        self.settings
    }

    /// wav2vec 2.0 encoder layers LayerDrop skipped in this pass.
    pub fn dropped_layers(&self) -> &[usize] {
        &self.dropped_layers
    }

    /// Frames SpecAugment replaced with `masked_spec_embed` in this pass.
    pub fn masked_frames(&self) -> usize {
        self.masked_frames
    }

    /// Whether this pass's forward read the checkpoint tensor `name`: not the tensors of skipped
    /// layers, nor `masked_spec_embed` when no frame was masked (torch leaves their gradient
    /// unset, and Adam then skips them).
    pub fn reads(&self, name: &str) -> bool {
        if name == MASKED_SPEC_EMBED {
            return self.masked_frames > 0;
        }
        !self.dropped_layers.iter().any(|i| {
            name.strip_prefix(ENCODER_LAYERS)
                .and_then(|rest| rest.strip_prefix(&i.to_string()))
                .is_some_and(|rest| rest.starts_with('.'))
        })
    }

    /// torch's dropout of `x` with probability `p`.
    pub(crate) fn dropout(&mut self, x: &Tensor, p: f64) -> Result<Tensor> {
        if p == 0.0 {
            return Ok(x.clone());
        }
        let mask = self.keep_mask(x.dims(), p)?.to_device(x.device())?;
        Ok(x.mul(&mask.to_dtype(x.dtype())?)?)
    }

    /// Values `1 / (1 - p)` with probability `1 - p`, else 0, of `shape`.
    pub fn keep_mask(&mut self, shape: &[usize], p: f64) -> Result<Tensor> {
        let n = shape.iter().product();
        let (p, scale) = (p as f32, (1.0 / (1.0 - p)) as f32);
        let data: Vec<f32> = (0..n)
            .map(|_| {
                if self.rng.random::<f32>() < p {
                    0.0
                } else {
                    scale
                }
            })
            .collect();
        Ok(Tensor::from_vec(data, shape, &candle_core::Device::Cpu)?)
    }

    /// LayerDrop: true when encoder layer `i` is skipped in this pass (one draw per layer, as
    /// transformers' `torch.rand([]) < layerdrop`).
    pub(crate) fn skips_layer(&mut self, i: usize) -> bool {
        let p = self.settings.layerdrop;
        if p == 0.0 || self.rng.random::<f64>() >= p {
            return false;
        }
        self.dropped_layers.push(i);
        true
    }

    /// SpecAugment's time masking of `(T, hidden)` states: the masked frames become `embed`.
    pub(crate) fn spec_augment(&mut self, x: &Tensor, embed: Option<&Tensor>) -> Result<Tensor> {
        let s = self.settings;
        if s.mask_time_prob == 0.0 {
            return Ok(x.clone());
        }
        let embed = embed.ok_or_else(|| {
            NeuralError::Config(format!(
                "mask_time_prob {} needs {MASKED_SPEC_EMBED}, which the weights lack",
                s.mask_time_prob
            ))
        })?;
        let (t, h) = x.dims2()?;
        let mask = time_mask(
            t,
            s.mask_time_prob,
            s.mask_time_length,
            s.mask_time_min_masks,
            &mut self.rng,
        );
        let masked = mask.iter().filter(|&&m| m).count();
        if masked == 0 {
            return Ok(x.clone());
        }
        self.masked_frames += masked;
        let m: Vec<f32> = mask.iter().map(|&m| f32::from(u8::from(m))).collect();
        let m = Tensor::from_vec(m, (t, 1), x.device())?.to_dtype(x.dtype())?;
        let keep = (1.0 - &m)?;
        // x (1 - m) + m embed: exactly x where kept, exactly embed where masked, and
        // differentiable in both.
        let spread = m.matmul(&embed.reshape((1, h))?.to_dtype(DType::F32)?)?;
        Ok((x.broadcast_mul(&keep)? + spread)?)
    }
}

/// torch's dropout of `x` at the probability `p` picks from the settings, in a training pass;
/// `x` itself otherwise.
pub(crate) fn dropout(
    train: Option<&mut TrainPass>,
    x: Tensor,
    p: impl Fn(&Regularisation) -> f64,
) -> Result<Tensor> {
    match train {
        Some(t) => {
            let p = p(t.settings);
            t.dropout(&x, p)
        }
        None => Ok(x),
    }
}

/// The checkpoint names this module's bookkeeping refers to.
const MASKED_SPEC_EMBED: &str = "audio_encoder.masked_spec_embed";
const ENCODER_LAYERS: &str = "audio_encoder.encoder.layers.";

/// transformers' `compute_num_masked_span` for one sequence of `len` frames (no padding):
/// `int(prob * len / length + epsilon)`, at least `min_masks`, at most `len / length` and
/// `len - length + 1`. `epsilon` is the draw in `[0, 1)` that rounds the expected count
/// up or down at random.
pub fn masked_span_count(
    len: usize,
    prob: f64,
    length: usize,
    min_masks: usize,
    epsilon: f64,
) -> usize {
    let mut n = ((prob * len as f64 / length as f64 + epsilon) as usize).max(min_masks);
    if n * length > len {
        n = len / length;
    }
    n.min((len + 1).saturating_sub(length))
}

/// SpecAugment's time mask of a `len`-frame sequence, as `_compute_mask_indices`: the span count
/// of [`masked_span_count`], the span starts drawn without replacement from `0..=len - length`,
/// each span `length` frames. A sequence shorter than one span is not masked (transformers
/// refuses it).
pub fn time_mask(
    len: usize,
    prob: f64,
    length: usize,
    min_masks: usize,
    rng: &mut impl Rng,
) -> Vec<bool> {
    let mut mask = vec![false; len];
    if length == 0 || length > len {
        return mask;
    }
    let epsilon = rng.random::<f64>();
    let n = masked_span_count(len, prob, length, min_masks, epsilon);
    for start in rand::seq::index::sample(rng, len - length + 1, n) {
        mask[start..start + length].fill(true);
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layer_names_are_matched_whole() {
        let s = Regularisation::reference();
        let mut pass = TrainPass::new(&s, 0);
        pass.dropped_layers.push(1);
        assert!(!pass.reads("audio_encoder.encoder.layers.1.attention.q_proj.weight"));
        assert!(pass.reads("audio_encoder.encoder.layers.11.attention.q_proj.weight"));
        assert!(pass.reads("encoder.layers.1.linear1.weight"));
        assert!(!pass.reads(MASKED_SPEC_EMBED));
    }

    #[test]
    fn options_are_named_when_out_of_range() {
        let bad = Regularisation {
            hidden_dropout: 1.0,
            ..Regularisation::reference()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("hidden_dropout"), "{e}");
        let bad = Regularisation {
            mask_time_length: 0,
            ..Regularisation::reference()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("mask_time_length")
        );
        Regularisation::reference().validate().unwrap();
        Regularisation::none().validate().unwrap();
    }
}
