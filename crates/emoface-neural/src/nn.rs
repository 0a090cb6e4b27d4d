//! The building blocks shared by the components: linear layers, layer norm, attention.

use candle_core::{D, Tensor};

use crate::NeuralError;
use crate::checkpoint::Scope;

type Result<T> = std::result::Result<T, NeuralError>;

/// `y = x W^T + b`, with `W^T` stored contiguous so that every product is a plain GEMM.
#[derive(Clone, Debug)]
pub struct Linear {
    wt: Tensor,
    b: Option<Tensor>,
}

impl Linear {
    /// `<name>.weight` of `(out, in)` and `<name>.bias` of `(out)`.
    pub fn load(s: &Scope, in_dim: usize, out_dim: usize) -> Result<Self> {
        let w = s.get("weight", &[out_dim, in_dim])?;
        let b = s.get("bias", &[out_dim])?;
        Self::new(&w, Some(b))
    }

    pub fn new(w: &Tensor, b: Option<Tensor>) -> Result<Self> {
        Ok(Self {
            wt: w.t()?.contiguous()?,
            b,
        })
    }

    /// `x` of `(rows, in)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.matmul(&self.wt)?;
        Ok(match &self.b {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        })
    }
}

/// LayerNorm over the last dimension.
#[derive(Clone, Debug)]
pub struct LayerNorm {
    w: Tensor,
    b: Tensor,
    eps: f32,
}

impl LayerNorm {
    pub fn load(s: &Scope, dim: usize, eps: f64) -> Result<Self> {
        Ok(Self {
            w: s.get("weight", &[dim])?,
            b: s.get("bias", &[dim])?,
            eps: eps as f32,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(candle_nn::ops::layer_norm(
            &x.contiguous()?,
            &self.w,
            &self.b,
            self.eps,
        )?)
    }
}

/// Rows of queries per attention block: bounds the score matrix to `QUERY_BLOCK x T` per head.
const QUERY_BLOCK: usize = 1024;

/// Multi-head scaled dot-product attention over time, no mask. `q`, `k`, `v` are `(T, heads * hd)`;
/// `q` must already carry the `hd^-0.5` scale.
pub fn attention(q: &Tensor, k: &Tensor, v: &Tensor, heads: usize) -> Result<Tensor> {
    let (t, width) = q.dims2()?;
    let hd = width / heads;
    let mut out = Vec::with_capacity(heads);
    for h in 0..heads {
        let qh = q.narrow(1, h * hd, hd)?;
        let kt = k.narrow(1, h * hd, hd)?.t()?.contiguous()?;
        let vh = v.narrow(1, h * hd, hd)?.contiguous()?;
        let mut blocks = Vec::with_capacity(t.div_ceil(QUERY_BLOCK));
        for start in (0..t).step_by(QUERY_BLOCK) {
            let len = QUERY_BLOCK.min(t - start);
            let scores = qh.narrow(0, start, len)?.contiguous()?.matmul(&kt)?;
            let p = candle_nn::ops::softmax_last_dim(&scores)?;
            blocks.push(p.matmul(&vh)?);
        }
        out.push(Tensor::cat(&blocks, 0)?);
    }
    Ok(Tensor::cat(&out, D::Minus1)?)
}
