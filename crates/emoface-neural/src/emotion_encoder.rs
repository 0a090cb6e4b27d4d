//! `embed` + `emotion.*`: Embedding(7, 256) -> Linear 256->512 -> LeakyReLU(0.2) -> Linear 512->512.
//!
//! Emotion blends (intensities, timelines) mix the seven output vectors with the per-frame weights of
//! [`emoface::EmotionTrack`]. A one-hot weight gives the reference vector exactly; mixing after the
//! MLP keeps the added vector linear in the weights, so a smooth timeline moves the face smoothly.

use candle_core::Tensor;
use emoface::emotion::EmotionWeights;

use crate::checkpoint::Scope;
use crate::config::EMOTIONS;
use crate::error::NeuralError;
use crate::nn::Linear;

type Result<T> = std::result::Result<T, NeuralError>;

pub struct EmotionEncoder {
    /// The encoder's output for each of the seven emotions, `(7, d_model)`.
    vectors: Tensor,
}

impl EmotionEncoder {
    /// `s` is the model root: the names are `embed.weight`, `emotion.0.*`, `emotion.2.*`.
    pub fn load(s: &Scope, emotion_dim: usize, d_model: usize) -> Result<Self> {
        let embed = s.get("embed.weight", &[EMOTIONS, emotion_dim])?;
        let l0 = Linear::load(&s.pp("emotion.0"), emotion_dim, d_model)?;
        let l2 = Linear::load(&s.pp("emotion.2"), d_model, d_model)?;
        let h = candle_nn::ops::leaky_relu(&l0.forward(&embed)?, 0.2)?;
        Ok(Self {
            vectors: l2.forward(&h)?,
        })
    }

    /// `(T, d_model)`: each frame's blend of the emotion vectors.
    pub fn forward(&self, weights: &[EmotionWeights]) -> Result<Tensor> {
        let flat: Vec<f32> = weights.iter().flatten().copied().collect();
        let w = Tensor::from_vec(flat, (weights.len(), EMOTIONS), self.vectors.device())?;
        Ok(w.matmul(&self.vectors)?)
    }
}
