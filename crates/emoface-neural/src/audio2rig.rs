//! `encoder.*`: Audio2Rig, `layers` x torch `TransformerEncoderLayer` (post-LN, ReLU FFN), in both
//! forms.
//!
//! - Reference form: the reference feeds a batch-first `(1, T, d)` tensor to this sequence-first
//!   module, so each frame is a sequence of one token. Softmax over one key is 1, so attention is
//!   exactly its value path: `out_proj(v_proj(x))`, with `v_proj` rows `2d..3d` of `in_proj_weight`.
//!   The query and key projections are never computed, and the two linear maps of the value path
//!   are folded into one at load (their product in f64, rounded once).
//! - Intended form: attention across all frames.

use candle_core::Tensor;

use crate::NeuralError;
use crate::checkpoint::Scope;
use crate::config::{EmoFaceConfig, Form};
use crate::nn::{Activation, LayerNorm, Linear, Precision, attention, attention_train};
use crate::regularisation::{TrainPass, dropout};

type Result<T> = std::result::Result<T, NeuralError>;

/// The self-attention block up to its output projection.
enum SelfAttention {
    /// Reference form: `out_proj(v_proj(x))` as one layer. Training keeps the two apart as
    /// well (`split`, in builds whose weights track gradients): the attention dropout sits
    /// between them.
    Value {
        folded: Linear,
        split: Option<(Linear, Linear)>,
        heads: usize,
    },
    /// Intended form: `q` (scaled), `k`, `v` as one layer, then `out_proj`.
    Full {
        qkv: Linear,
        out: Linear,
        heads: usize,
        precision: Precision,
    },
}

struct Layer {
    attention: SelfAttention,
    norm1: LayerNorm,
    linear1: Linear,
    linear2: Linear,
    norm2: LayerNorm,
}

impl Layer {
    fn load(s: &Scope, c: &EmoFaceConfig, p: Precision) -> Result<Self> {
        let d = c.d_model;
        let a = s.pp("self_attn");
        let w = a.get("in_proj_weight", &[3 * d, d])?;
        let b = a.get("in_proj_bias", &[3 * d])?;
        let part = |i: usize| -> Result<Linear> {
            Ok(Linear::new(
                w.narrow(0, i * d, d)?,
                Some(b.narrow(0, i * d, d)?),
            ))
        };
        let out = Linear::load(&a.pp("out_proj"), d, d)?;
        let attention = match c.form {
            Form::Reference => SelfAttention::Value {
                folded: part(2)?.then(&out)?.pack(p)?,
                split: w
                    .track_op()
                    .then(|| Ok::<_, NeuralError>((part(2)?, out.clone())))
                    .transpose()?,
                heads: c.heads,
            },
            Form::Intended => SelfAttention::Full {
                qkv: Linear::concat(&[
                    part(0)?.scaled(((d / c.heads) as f64).powf(-0.5))?,
                    part(1)?,
                    part(2)?,
                ])?
                .pack(p)?,
                out: out.pack(p)?,
                heads: c.heads,
                precision: p,
            },
        };
        Ok(Self {
            attention,
            norm1: LayerNorm::load(&s.pp("norm1"), d, c.layer_norm_eps)?,
            linear1: Linear::load(&s.pp("linear1"), d, c.ffn_dim)?.pack(p)?,
            linear2: Linear::load(&s.pp("linear2"), c.ffn_dim, d)?.pack(p)?,
            norm2: LayerNorm::load(&s.pp("norm2"), d, c.layer_norm_eps)?,
        })
    }

    /// With `train`, the dropout sites of torch's `TransformerEncoderLayer`, all at
    /// `audio2rig_dropout`.
    fn forward(&self, x: &Tensor, mut train: Option<&mut TrainPass>) -> Result<Tensor> {
        let p = train
            .as_ref()
            .map_or(0.0, |t| t.settings().audio2rig_dropout);
        let a = match &self.attention {
            SelfAttention::Value { folded, .. } if p == 0.0 => folded.forward(x)?,
            SelfAttention::Value { split, heads, .. } => {
                let (Some(t), Some((v_proj, out_proj))) = (train.as_deref_mut(), split) else {
                    return Err(NeuralError::Config(
                        "attention dropout in the reference form needs weights that track \
                         gradients (a training build)"
                            .into(),
                    ));
                };
                // The softmax over one key is 1: its dropout keeps (scaled) or drops each
                // frame's head of the value path.
                let v = v_proj.forward(x)?;
                let (rows, d) = v.dims2()?;
                let keep = t.keep_mask(&[rows, *heads, 1], p)?;
                let v = v.reshape((rows, *heads, d / heads))?.broadcast_mul(&keep)?;
                out_proj.forward(&v.reshape((rows, d))?)?
            }
            SelfAttention::Full {
                qkv,
                out,
                heads,
                precision,
            } => {
                let qkv = qkv.forward(x)?;
                let a = match train.as_deref_mut() {
                    Some(t) => attention_train(&qkv, *heads, *precision, t, p)?,
                    None => attention(&qkv, *heads, *precision)?,
                };
                out.forward(&a)?
            }
        };
        let a = dropout(train.as_deref_mut(), a, |r| r.audio2rig_dropout)?;
        let x = self.norm1.forward_residual(&a, x)?;
        let h = self.linear1.forward_act(&x, Activation::Relu)?;
        let h = dropout(train.as_deref_mut(), h, |r| r.audio2rig_dropout)?;
        let f = dropout(train, self.linear2.forward(&h)?, |r| r.audio2rig_dropout)?;
        self.norm2.forward_residual(&f, &x)
    }
}

pub struct Audio2Rig {
    layers: Vec<Layer>,
}

impl Audio2Rig {
    pub fn load(s: &Scope, c: &EmoFaceConfig, p: Precision) -> Result<Self> {
        Ok(Self {
            layers: (0..c.layers)
                .map(|i| Layer::load(&s.pp("layers").pp(i), c, p))
                .collect::<Result<_>>()?,
        })
    }

    /// `(T, d)` in and out. Reference-form frames are independent, so any split of the rows gives
    /// the same result.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_with(x, None)
    }

    /// [`Audio2Rig::forward`], in training when `train` is given.
    pub fn forward_with(&self, x: &Tensor, mut train: Option<&mut TrainPass>) -> Result<Tensor> {
        let mut x = x.clone();
        for layer in &self.layers {
            x = layer.forward(&x, train.as_deref_mut())?;
        }
        Ok(x)
    }
}
