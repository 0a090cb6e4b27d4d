//! The sizes of a checkpoint that records no config, from its tensor shapes: the rule the
//! [`crate::config`] module's docs give. Here, beside the reading, so that the config knows
//! nothing of checkpoints.

use super::Weights;
use crate::config::{
    BASE_KERNELS, BASE_STRIDES, Decoder, EmoFaceConfig, Form, HEAD_DIM, Wav2Vec2Config,
};
use crate::error::NeuralError;

impl EmoFaceConfig {
    /// Sizes of a checkpoint without metadata, from its tensor shapes (see the module docs).
    pub fn infer(w: &Weights) -> Result<Self, NeuralError> {
        let dim = |name: &str, axis: usize| -> Result<usize, NeuralError> {
            let shape = w
                .shape(name)
                .ok_or_else(|| NeuralError::Missing(name.to_string()))?;
            shape.get(axis).copied().ok_or_else(|| NeuralError::Shape {
                name: name.to_string(),
                expected: format!("at least {} dimensions", axis + 1),
                found: shape.to_vec(),
            })
        };
        let conv =
            |i: usize| format!("audio_encoder.feature_extractor.conv_layers.{i}.conv.weight");
        let conv_layers = w.count_indexed(conv);
        if conv_layers == 0 {
            return Err(NeuralError::Missing(conv(0)));
        }
        let conv_dim = (0..conv_layers)
            .map(|i| dim(&conv(i), 0))
            .collect::<Result<Vec<_>, _>>()?;
        let conv_kernel = (0..conv_layers)
            .map(|i| dim(&conv(i), 2))
            .collect::<Result<Vec<_>, _>>()?;
        if conv_kernel != BASE_KERNELS {
            return Err(NeuralError::Config(format!(
                "conv kernels {conv_kernel:?} are not wav2vec 2.0's {BASE_KERNELS:?}, so the strides \
                 cannot be inferred; save the model with its config (safetensors metadata)"
            )));
        }
        let hidden_size = dim("audio_encoder.feature_projection.projection.weight", 0)?;
        let pos = if w
            .shape("audio_encoder.encoder.pos_conv_embed.conv.weight_v")
            .is_some()
        {
            "audio_encoder.encoder.pos_conv_embed.conv.weight_v"
        } else {
            "audio_encoder.encoder.pos_conv_embed.conv.parametrizations.weight.original1"
        };
        let per_group = dim(pos, 1)?;
        let d_model = dim("in_fn.weight", 0)?;
        let config = Self {
            form: Form::Reference,
            audio: Wav2Vec2Config {
                conv_dim,
                conv_kernel,
                conv_stride: BASE_STRIDES.to_vec(),
                hidden_size,
                num_hidden_layers: w.count_indexed(|i| {
                    format!("audio_encoder.encoder.layers.{i}.attention.q_proj.weight")
                }),
                num_attention_heads: hidden_size / HEAD_DIM,
                intermediate_size: dim(
                    "audio_encoder.encoder.layers.0.feed_forward.intermediate_dense.weight",
                    0,
                )?,
                num_conv_pos_embeddings: dim(pos, 2)?,
                num_conv_pos_embedding_groups: hidden_size.checked_div(per_group).unwrap_or(0),
                layer_norm_eps: 1e-5,
            },
            emotion_dim: dim("embed.weight", 1)?,
            d_model,
            heads: d_model / HEAD_DIM,
            ffn_dim: dim("encoder.layers.0.linear1.weight", 0)?,
            layers: w.count_indexed(|i| format!("encoder.layers.{i}.linear1.weight")),
            layer_norm_eps: 1e-5,
            decoder: Decoder::Transformer,
            positional_encoding: true,
        };
        config.validate()?;
        Ok(config)
    }
}
