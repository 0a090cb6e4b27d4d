//! Sizes and form of an EmoFace network.
//!
//! A checkpoint written by this project records its [`EmoFaceConfig`] as JSON in the safetensors
//! metadata (key [`METADATA_CONFIG`]). A reference checkpoint records nothing: its sizes are then
//! inferred from tensor shapes ([`EmoFaceConfig::infer`]), its form is [`Form::Reference`] and its
//! decoder the transformer with positional encoding (the ablations always carry metadata). Two
//! sizes cannot be read from shapes; the rule for them is:
//! - attention heads are `width / 64` in both encoders (the base sizes: 768 / 12 and 512 / 8);
//! - conv strides are wav2vec 2.0's (5, 2, 2, 2, 2, 2, 2), so the kernels must be (10, 3, 3, 3, 3, 2, 2).

use serde::{Deserialize, Serialize};

use crate::error::NeuralError;

/// Safetensors metadata key holding the JSON [`EmoFaceConfig`].
pub const METADATA_CONFIG: &str = "emoface.config";

/// Number of emotion classes and of rig controls: fixed by the task, not by the checkpoint.
pub const EMOTIONS: usize = 7;
pub const CONTROLS: usize = emoface::CONTROL_COUNT;

/// Head width the sizes rule assumes when a checkpoint does not say.
pub(crate) const HEAD_DIM: usize = 64;
pub(crate) const BASE_KERNELS: [usize; 7] = [10, 3, 3, 3, 3, 2, 2];
pub(crate) const BASE_STRIDES: [usize; 7] = [5, 2, 2, 2, 2, 2, 2];

/// Which Audio2Rig the weights mean.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Form {
    /// The reference code's behaviour: every frame gets position 0 and attends only to itself.
    Reference,
    /// The paper's intent: real positions, attention across time.
    Intended,
}

impl Form {
    pub fn name(self) -> &'static str {
        match self {
            Form::Reference => "reference",
            Form::Intended => "intended",
        }
    }
}

/// What turns the frames (encoded audio, position and emotion) into rig values, `encoder.*` in the
/// checkpoint: the paper's transformer (Audio2Rig) or one of its ablations. The paper does not give
/// the ablations' sizes; both keep the width `d_model`, so `out_fn` is the same.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Decoder {
    /// `layers` x torch `TransformerEncoderLayer` (the paper's model).
    #[default]
    Transformer,
    /// torch `nn.LSTM(d_model, d_model, layers)`: unidirectional, sequence-first, as the
    /// transformer is fed (`encoder.weight_ih_l0`, `weight_hh_l0`, `bias_ih_l0`, `bias_hh_l0`, ...).
    Lstm { layers: usize },
    /// `layers` x (`Linear(d_model, d_model)`, ReLU) as an `nn.Sequential` (`encoder.0`,
    /// `encoder.2`, ...).
    Fc { layers: usize },
}

impl Decoder {
    pub fn name(self) -> &'static str {
        match self {
            Decoder::Transformer => "transformer",
            Decoder::Lstm { .. } => "lstm",
            Decoder::Fc { .. } => "fc",
        }
    }
}

/// wav2vec 2.0 sizes (the fields of its `config.json` that the network depends on).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wav2Vec2Config {
    pub conv_dim: Vec<usize>,
    pub conv_kernel: Vec<usize>,
    pub conv_stride: Vec<usize>,
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub intermediate_size: usize,
    pub num_conv_pos_embeddings: usize,
    pub num_conv_pos_embedding_groups: usize,
    pub layer_norm_eps: f64,
}

impl Wav2Vec2Config {
    /// facebook/wav2vec2-base-960h.
    pub fn base() -> Self {
        Self {
            conv_dim: vec![512; 7],
            conv_kernel: BASE_KERNELS.to_vec(),
            conv_stride: BASE_STRIDES.to_vec(),
            hidden_size: 768,
            num_hidden_layers: 12,
            num_attention_heads: 12,
            intermediate_size: 3072,
            num_conv_pos_embeddings: 128,
            num_conv_pos_embedding_groups: 16,
            layer_norm_eps: 1e-5,
        }
    }

    /// Samples the conv stack needs for one output frame (400 for the base stack).
    pub fn receptive_field(&self) -> usize {
        self.conv_kernel
            .iter()
            .zip(&self.conv_stride)
            .rev()
            .fold(1, |rf, (&k, &s)| (rf - 1) * s + k)
    }

    /// Samples between output frames (320 for the base stack).
    pub fn hop(&self) -> usize {
        self.conv_stride.iter().product()
    }

    pub(crate) fn validate(&self) -> Result<(), NeuralError> {
        let n = self.conv_dim.len();
        if n == 0 || self.conv_kernel.len() != n || self.conv_stride.len() != n {
            return Err(NeuralError::Config(format!(
                "conv_dim, conv_kernel and conv_stride must have the same non-zero length \
                 ({}, {}, {})",
                self.conv_dim.len(),
                self.conv_kernel.len(),
                self.conv_stride.len()
            )));
        }
        for (name, values) in [
            ("conv_dim", &self.conv_dim),
            ("conv_kernel", &self.conv_kernel),
            ("conv_stride", &self.conv_stride),
        ] {
            if let Some((i, v)) = values
                .iter()
                .enumerate()
                .find(|(_, v)| !(1..=MAX_CONV).contains(*v))
            {
                return Err(NeuralError::Config(format!(
                    "{name}[{i}] is {v}; it must be from 1 to {MAX_CONV}"
                )));
            }
        }
        let hop = self
            .conv_stride
            .iter()
            .try_fold(1usize, |h, &s| h.checked_mul(s).filter(|&h| h <= MAX_HOP));
        if hop.is_none() {
            return Err(NeuralError::Config(format!(
                "the conv strides {:?} step more than {MAX_HOP} samples between frames",
                self.conv_stride
            )));
        }
        positive(&[
            ("hidden_size", self.hidden_size),
            ("intermediate_size", self.intermediate_size),
            ("num_conv_pos_embeddings", self.num_conv_pos_embeddings),
        ])?;
        check_eps("audio.layer_norm_eps", self.layer_norm_eps)?;
        check_heads("audio encoder", self.hidden_size, self.num_attention_heads)?;
        if self.num_conv_pos_embedding_groups == 0
            || !self
                .hidden_size
                .is_multiple_of(self.num_conv_pos_embedding_groups)
        {
            return Err(NeuralError::Config(format!(
                "positional conv groups {} do not divide the hidden size {}",
                self.num_conv_pos_embedding_groups, self.hidden_size
            )));
        }
        Ok(())
    }
}

/// The sizes in one line, for `inspect` and for messages that compare two configs.
impl std::fmt::Display for Wav2Vec2Config {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "conv {:?} kernels {:?} strides {:?}; {} layers, width {}, {} heads, FFN {}; \
             positional conv kernel {} groups {}; eps {}",
            self.conv_dim,
            self.conv_kernel,
            self.conv_stride,
            self.num_hidden_layers,
            self.hidden_size,
            self.num_attention_heads,
            self.intermediate_size,
            self.num_conv_pos_embeddings,
            self.num_conv_pos_embedding_groups,
            self.layer_norm_eps
        )
    }
}

/// Everything that fixes the network's shape and behaviour.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EmoFaceConfig {
    pub form: Form,
    pub audio: Wav2Vec2Config,
    /// Emotion embedding width (256).
    pub emotion_dim: usize,
    /// Audio2Rig width (512).
    pub d_model: usize,
    pub heads: usize,
    pub ffn_dim: usize,
    pub layers: usize,
    pub layer_norm_eps: f64,
    /// The decoder; a config without one (every checkpoint before the ablations) has the
    /// transformer.
    #[serde(default)]
    pub decoder: Decoder,
    /// Whether `pos_encoder` adds its positions (false: the paper's no-positional-encoding
    /// ablation, which also leaves out its dropout).
    #[serde(default = "yes")]
    pub positional_encoding: bool,
}

fn yes() -> bool {
    true
}

impl EmoFaceConfig {
    /// The paper's sizes.
    pub fn base(form: Form) -> Self {
        Self {
            form,
            audio: Wav2Vec2Config::base(),
            emotion_dim: 256,
            d_model: 512,
            heads: 8,
            ffn_dim: 2048,
            layers: 10,
            layer_norm_eps: 1e-5,
            decoder: Decoder::Transformer,
            positional_encoding: true,
        }
    }

    pub(crate) fn validate(&self) -> Result<(), NeuralError> {
        self.audio.validate()?;
        positive(&[
            ("emotion_dim", self.emotion_dim),
            ("d_model", self.d_model),
            ("ffn_dim", self.ffn_dim),
        ])?;
        check_eps("layer_norm_eps", self.layer_norm_eps)?;
        match self.decoder {
            Decoder::Transformer => check_heads("Audio2Rig", self.d_model, self.heads),
            Decoder::Lstm { layers: 0 } | Decoder::Fc { layers: 0 } => {
                Err(NeuralError::Config(format!(
                    "the {} decoder needs at least one layer",
                    self.decoder.name()
                )))
            }
            Decoder::Lstm { .. } | Decoder::Fc { .. } => Ok(()),
        }
    }
}

/// Largest conv width, kernel or stride a config may give (the base stack's are 512, 10 and 5).
const MAX_CONV: usize = 4096;
/// Largest product of the conv strides: samples between frames (the base stack's is 320).
const MAX_HOP: usize = 16_000;

fn positive(sizes: &[(&str, usize)]) -> Result<(), NeuralError> {
    match sizes.iter().find(|(_, v)| *v == 0) {
        Some((name, _)) => Err(NeuralError::Config(format!("{name} must be at least 1"))),
        None => Ok(()),
    }
}

/// A layer norm's epsilon: positive, finite and small (the base config's is 1e-5), or the
/// normalisation divides by nothing or by noise.
fn check_eps(name: &str, eps: f64) -> Result<(), NeuralError> {
    if eps.is_finite() && eps > 0.0 && eps <= 1.0 {
        return Ok(());
    }
    Err(NeuralError::Config(format!(
        "{name} is {eps:?}; it must be greater than 0 and at most 1"
    )))
}

fn check_heads(what: &str, width: usize, heads: usize) -> Result<(), NeuralError> {
    if heads == 0 || !width.is_multiple_of(heads) {
        return Err(NeuralError::Config(format!(
            "{what}: {heads} attention heads do not divide the width {width} \
             (without metadata the rule is width / 64 heads)"
        )));
    }
    Ok(())
}
