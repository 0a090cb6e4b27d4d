//! `encoder.*`: Audio2Rig, `layers` x torch `TransformerEncoderLayer` (post-LN, ReLU FFN), in both
//! forms.
//!
//! - Reference form: the reference feeds a batch-first `(1, T, d)` tensor to this sequence-first
//!   module, so each frame is a sequence of one token. Softmax over one key is 1, so attention is
//!   exactly its value path: `out_proj(v_proj(x))`, with `v_proj` rows `2d..3d` of `in_proj_weight`.
//!   The query and key projections are never computed.
//! - Intended form: attention across all frames.

use candle_core::Tensor;

use crate::NeuralError;
use crate::checkpoint::Scope;
use crate::config::{EmoFaceConfig, Form};
use crate::nn::{LayerNorm, Linear, attention};

type Result<T> = std::result::Result<T, NeuralError>;

struct Layer {
    /// `q`, `k` only in the intended form.
    qk: Option<(Linear, Linear)>,
    v: Linear,
    out: Linear,
    norm1: LayerNorm,
    linear1: Linear,
    linear2: Linear,
    norm2: LayerNorm,
    heads: usize,
}

impl Layer {
    fn load(s: &Scope, c: &EmoFaceConfig) -> Result<Self> {
        let d = c.d_model;
        let a = s.pp("self_attn");
        let w = a.get("in_proj_weight", &[3 * d, d])?;
        let b = a.get("in_proj_bias", &[3 * d])?;
        let part = |i: usize| Linear::new(&w.narrow(0, i * d, d)?, Some(b.narrow(0, i * d, d)?));
        let qk = match c.form {
            Form::Reference => None,
            Form::Intended => Some((part(0)?, part(1)?)),
        };
        Ok(Self {
            qk,
            v: part(2)?,
            out: Linear::load(&a.pp("out_proj"), d, d)?,
            norm1: LayerNorm::load(&s.pp("norm1"), d, c.layer_norm_eps)?,
            linear1: Linear::load(&s.pp("linear1"), d, c.ffn_dim)?,
            linear2: Linear::load(&s.pp("linear2"), c.ffn_dim, d)?,
            norm2: LayerNorm::load(&s.pp("norm2"), d, c.layer_norm_eps)?,
            heads: c.heads,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let v = self.v.forward(x)?;
        let a = match &self.qk {
            None => v,
            Some((q, k)) => {
                let scale = ((x.dim(1)? / self.heads) as f64).powf(-0.5);
                attention(&(q.forward(x)? * scale)?, &k.forward(x)?, &v, self.heads)?
            }
        };
        let x = self.norm1.forward(&(x + self.out.forward(&a)?)?)?;
        let f = self.linear2.forward(&self.linear1.forward(&x)?.relu()?)?;
        self.norm2.forward(&(x + f)?)
    }
}

pub struct Audio2Rig {
    layers: Vec<Layer>,
}

impl Audio2Rig {
    pub fn load(s: &Scope, c: &EmoFaceConfig) -> Result<Self> {
        Ok(Self {
            layers: (0..c.layers)
                .map(|i| Layer::load(&s.pp("layers").pp(i), c))
                .collect::<Result<_>>()?,
        })
    }

    /// `(T, d)` in and out. Reference-form frames are independent, so any split of the rows gives
    /// the same result.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = x.clone();
        for layer in &self.layers {
            x = layer.forward(&x)?;
        }
        Ok(x)
    }
}
