//! `encoder.*`: Audio2Rig, `layers` x torch `TransformerEncoderLayer` (post-LN, ReLU FFN), in both
//! forms, or one of the paper's ablation decoders ([`Decoder`]: an LSTM, a stack of fully connected
//! layers).
//!
//! - Reference form: the reference feeds a batch-first `(1, T, d)` tensor to this sequence-first
//!   module, so each frame is a sequence of one token. Softmax over one key is 1, so attention is
//!   exactly its value path: `out_proj(v_proj(x))`, with `v_proj` rows `2d..3d` of `in_proj_weight`.
//!   The query and key projections are never computed, and the two linear maps of the value path
//!   are folded into one at load (their product in f64, rounded once).
//! - Intended form: attention across all frames.
//!
//! The LSTM is fed as the transformer is: in the reference form each frame is a sequence of one step
//! from a zero state (so its recurrent weights are never read), in the intended form the frames are
//! one sequence. The fully connected stack treats every frame on its own in both forms. The
//! ablations have no dropout of their own (torch's `nn.LSTM` default; the paper gives none).

use candle_core::Tensor;

use crate::checkpoint::Scope;
use crate::config::{Decoder, EmoFaceConfig, Form};
use crate::error::NeuralError;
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
                let keep = t.keep_mask(&[rows, *heads, 1], p)?.to_device(v.device())?;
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

/// One layer of torch's `nn.LSTM`, its gates in torch's order: input, forget, cell, output.
struct LstmLayer {
    /// `weight_ih_l{k}` with `bias_ih_l{k} + bias_hh_l{k}`: the input's part of the gates, for all
    /// frames in one product.
    input: Linear,
    /// `weight_hh_l{k}`: the previous step's output's part.
    recurrent: Linear,
    hidden: usize,
}

impl LstmLayer {
    fn load(s: &Scope, k: usize, width: usize, p: Precision) -> Result<Self> {
        let g = 4 * width;
        let bias =
            (s.get(&format!("bias_ih_l{k}"), &[g])? + s.get(&format!("bias_hh_l{k}"), &[g])?)?;
        Ok(Self {
            input: Linear::new(s.get(&format!("weight_ih_l{k}"), &[g, width])?, Some(bias))
                .pack(p)?,
            recurrent: Linear::new(s.get(&format!("weight_hh_l{k}"), &[g, width])?, None)
                .pack(p)?,
            hidden: width,
        })
    }

    /// `(T, width)` in and out: the frames as one sequence, or (`sequence` false) each frame as a
    /// sequence of its own from a zero state.
    fn forward(&self, x: &Tensor, sequence: bool) -> Result<Tensor> {
        let gates = self.input.forward(x)?;
        if !sequence {
            return Ok(self.cell(&gates, None)?.0);
        }
        let mut out = Vec::with_capacity(gates.dim(0)?);
        let mut state: Option<(Tensor, Tensor)> = None;
        for t in 0..gates.dim(0)? {
            let g = gates.narrow(0, t, 1)?;
            let g = match &state {
                Some((h, _)) => (g + self.recurrent.forward(h)?)?,
                None => g,
            };
            let (h, c) = self.cell(&g, state.as_ref().map(|(_, c)| c))?;
            out.push(h.clone());
            state = Some((h, c));
        }
        Ok(Tensor::cat(&out, 0)?)
    }

    /// `(h, c)` from the gates' pre-activations and the previous cell state (`None`: zero).
    fn cell(&self, gates: &Tensor, c: Option<&Tensor>) -> Result<(Tensor, Tensor)> {
        let n = self.hidden;
        let part = |i: usize| gates.narrow(1, i * n, n);
        let input = sigmoid(&part(0)?)?;
        let cell = part(2)?.tanh()?;
        let c = match c {
            Some(c) => ((sigmoid(&part(1)?)? * c)? + (input * cell)?)?,
            None => (input * cell)?,
        };
        let h = (sigmoid(&part(3)?)? * c.tanh()?)?;
        Ok((h, c))
    }
}

/// The logistic function on candle's differentiable ops.
fn sigmoid(x: &Tensor) -> Result<Tensor> {
    Ok((x.neg()?.exp()? + 1.0)?.recip()?)
}

/// The decoder of a config.
pub struct Audio2Rig(Kind);

enum Kind {
    Transformer(Vec<Layer>),
    /// The layers, and whether the frames form one sequence (the intended form).
    Lstm(Vec<LstmLayer>, bool),
    /// `encoder.{0, 2, ...}`, each followed by a ReLU.
    Fc(Vec<Linear>),
}

impl Audio2Rig {
    pub fn load(s: &Scope, c: &EmoFaceConfig, p: Precision) -> Result<Self> {
        let d = c.d_model;
        Ok(Self(match c.decoder {
            Decoder::Transformer => Kind::Transformer(
                (0..c.layers)
                    .map(|i| Layer::load(&s.pp("layers").pp(i), c, p))
                    .collect::<Result<_>>()?,
            ),
            Decoder::Lstm { layers } => Kind::Lstm(
                (0..layers)
                    .map(|k| LstmLayer::load(s, k, d, p))
                    .collect::<Result<_>>()?,
                c.form == Form::Intended,
            ),
            Decoder::Fc { layers } => Kind::Fc(
                (0..layers)
                    .map(|i| Linear::load(&s.pp(2 * i), d, d)?.pack(p))
                    .collect::<Result<_>>()?,
            ),
        }))
    }

    /// Whether the forward reads checkpoint tensor `name` (under `encoder.`): not the recurrent
    /// weights of an LSTM whose every sequence is one step long.
    pub fn reads(&self, name: &str) -> bool {
        !matches!(self.0, Kind::Lstm(_, false) if name.starts_with("weight_hh_l"))
    }

    /// `(T, d)` in and out. Reference-form frames are independent, so any split of the rows gives
    /// the same result.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_with(x, None)
    }

    /// [`Audio2Rig::forward`], in training when `train` is given.
    pub fn forward_with(&self, x: &Tensor, mut train: Option<&mut TrainPass>) -> Result<Tensor> {
        let mut x = x.clone();
        match &self.0 {
            Kind::Transformer(layers) => {
                for layer in layers {
                    x = layer.forward(&x, train.as_deref_mut())?;
                }
            }
            Kind::Lstm(layers, sequence) => {
                for layer in layers {
                    x = layer.forward(&x, *sequence)?;
                }
            }
            Kind::Fc(layers) => {
                for layer in layers {
                    x = layer.forward_act(&x, Activation::Relu)?;
                }
            }
        }
        Ok(x)
    }
}
