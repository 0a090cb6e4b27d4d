//! The building blocks shared by the components: linear layers, layer norm, attention, convs.
//!
//! Every block runs on [`crate::cpu`]'s kernels when its tensors are contiguous f32 on the CPU and
//! track no gradient (inference), and on candle's differentiable ops otherwise (CUDA, training).
//! Both paths compute the same function; `tests/parity.rs` checks each against PyTorch.
//!
//! Time-major layout throughout: a sequence is `(frames, channels)`, so that a conv's im2col matrix
//! is a strided view of its input.

use std::sync::Arc;

use candle_core::{CpuStorage, D, DType, Device, Storage, Tensor};

use crate::checkpoint::Scope;
use crate::cpu::{self, Epilogue, MatMut, MatRef, Packed, RowBlock, Threads, Values};
use crate::error::NeuralError;
use crate::regularisation::TrainPass;

pub use crate::cpu::{Activation, Precision};

type Result<T> = std::result::Result<T, NeuralError>;

/// Runs `f` on the data of `ts` when the kernels of [`crate::cpu`] may run on them.
fn on_cpu<R>(ts: &[&Tensor], f: impl FnOnce(&[&[f32]]) -> R) -> Option<R> {
    if ts
        .iter()
        .any(|t| t.track_op() || t.dtype() != DType::F32 || !t.device().is_cpu())
    {
        return None;
    }
    let guards: Vec<_> = ts.iter().map(|t| t.storage_and_layout()).collect();
    let mut slices = Vec::with_capacity(ts.len());
    for (storage, layout) in &guards {
        let Storage::Cpu(CpuStorage::F32(v)) = &**storage else {
            return None;
        };
        let (start, end) = layout.contiguous_offsets()?;
        slices.push(&v[start..end]);
    }
    Some(f(&slices))
}

/// [`on_cpu`] for inputs already brought to the host with [`host`], where it cannot decline.
fn on_host<R>(ts: &[&Tensor], f: impl FnOnce(&[&[f32]]) -> R) -> Result<R> {
    on_cpu(ts, f).ok_or_else(|| NeuralError::Config("input not readable on the CPU".into()))
}

fn cpu_tensor(data: Vec<f32>, rows: usize, cols: usize) -> Result<Tensor> {
    Ok(Tensor::from_vec(data, (rows, cols), &Device::Cpu)?)
}

/// A weight matrix as torch stores it, `(out, in)`: a candle tensor; blocks of its rows where they
/// lie (a mapped checkpoint's, or memory), not yet packed; or packed (transposed, for `x W^T`) for
/// [`crate::cpu`]'s kernels.
#[derive(Clone)]
enum Matrix {
    Tensor(Tensor),
    Rows { blocks: Vec<RowBlock>, cols: usize },
    Packed(Arc<Packed>),
}

impl std::fmt::Debug for Matrix {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Matrix::Tensor(t) => write!(f, "Tensor({:?})", t.shape()),
            Matrix::Rows { blocks, cols } => {
                let rows: usize = blocks.iter().map(|(_, r)| r).sum();
                write!(f, "Rows({rows} x {cols} in {} blocks)", blocks.len())
            }
            Matrix::Packed(p) => write!(f, "{p:?}"),
        }
    }
}

impl Matrix {
    /// Packed when the kernels will read it: an f32 CPU tensor that tracks no gradient.
    fn pack(w: Tensor, precision: Precision) -> Result<Self> {
        let w = w.contiguous()?;
        let (out, inp) = w.dims2()?;
        let packed = on_cpu(&[&w], |d| {
            Packed::new(MatRef::rows(d[0], out, inp).t(), precision)
        });
        Ok(match packed {
            Some(p) => Matrix::Packed(Arc::new(p.map_err(NeuralError::Config)?)),
            None => Matrix::Tensor(w),
        })
    }

    /// [`Matrix::pack`] for any form: rows are handed to the kernels as they lie.
    fn packed(self, precision: Precision) -> Result<Self> {
        match self {
            Matrix::Tensor(w) => Matrix::pack(w, precision),
            Matrix::Rows { blocks, cols } => Ok(Matrix::Packed(Arc::new(
                Packed::from_rows(blocks, cols, precision).map_err(NeuralError::Config)?,
            ))),
            Matrix::Packed(_) => Ok(self),
        }
    }

    /// The rows as blocks, if they can be read on the CPU: a tensor's copied out.
    fn rows(&self) -> Option<(Vec<RowBlock>, usize)> {
        match self {
            Matrix::Rows { blocks, cols } => Some((blocks.clone(), *cols)),
            Matrix::Tensor(t) => {
                let (rows, cols) = t.dims2().ok()?;
                let values = on_cpu(&[&t.contiguous().ok()?], |d| d[0].to_vec())?;
                Some((vec![(Arc::new(values) as Values, rows)], cols))
            }
            Matrix::Packed(_) => None,
        }
    }

    /// The weight as a tensor (rows copied out).
    fn tensor(&self) -> Result<Tensor> {
        match self {
            Matrix::Tensor(t) => Ok(t.clone()),
            Matrix::Rows { blocks, cols } => {
                cpu_tensor(cpu::joined(blocks), self.out_dim()?, *cols)
            }
            Matrix::Packed(_) => Err(NeuralError::Config(
                "a packed weight cannot be changed after loading".into(),
            )),
        }
    }

    /// Output width.
    fn out_dim(&self) -> Result<usize> {
        Ok(match self {
            Matrix::Tensor(t) => t.dim(0)?,
            Matrix::Rows { blocks, .. } => blocks.iter().map(|(_, r)| r).sum(),
            Matrix::Packed(p) => p.n(),
        })
    }
}

/// `x` as contiguous f32 CPU data the kernels can read (a packed weight lives on the CPU).
fn host(x: &Tensor) -> Result<Tensor> {
    Ok(x.to_device(&Device::Cpu)?
        .to_dtype(DType::F32)?
        .detach()
        .contiguous()?)
}

/// `act` on candle's ops (the CPU kernels fuse it into their products).
fn activate(y: Tensor, act: Activation) -> Result<Tensor> {
    Ok(match act {
        Activation::None => y,
        Activation::Gelu => y.gelu_erf()?,
        Activation::Relu => y.relu()?,
    })
}

/// `y = x W^T + b`.
#[derive(Clone, Debug)]
pub struct Linear {
    w: Matrix,
    b: Option<Tensor>,
}

impl Linear {
    /// `<name>.weight` of `(out, in)` and `<name>.bias` of `(out)`.
    /// A weight in a mapped checkpoint stays there until packed.
    pub fn load(s: &Scope, in_dim: usize, out_dim: usize) -> Result<Self> {
        let shape = [out_dim, in_dim];
        let w = match s.get_mapped("weight", &shape)? {
            Some(m) => Matrix::Rows {
                blocks: vec![(Arc::new(m) as Values, out_dim)],
                cols: in_dim,
            },
            None => Matrix::Tensor(s.get("weight", &shape)?),
        };
        let b = s.get("bias", &[out_dim])?;
        Ok(Self { w, b: Some(b) })
    }

    /// From torch's `(out, in)` weight.
    pub fn new(w: Tensor, b: Option<Tensor>) -> Self {
        Self {
            w: Matrix::Tensor(w),
            b,
        }
    }

    /// The layer ready for inference: its weight packed for the CPU kernels when they will run it.
    pub fn pack(self, precision: Precision) -> Result<Self> {
        Ok(Self {
            w: self.w.packed(precision)?,
            b: self.b,
        })
    }

    /// Several layers that read the same input as one, outputs side by side: one larger GEMM.
    /// Weights the CPU reads stay where they are, as blocks of the one weight's rows.
    pub fn concat(parts: &[Linear]) -> Result<Self> {
        let bs: Option<Vec<&Tensor>> = parts.iter().map(|p| p.b.as_ref()).collect();
        let b = bs.map(|bs| Tensor::cat(&bs, 0)).transpose()?;
        let rows: Option<Vec<_>> = parts.iter().map(|p| p.w.rows()).collect();
        if let Some(rows) = rows
            && let Some(&(_, cols)) = rows.first()
            && rows.iter().all(|(_, c)| *c == cols)
        {
            let blocks = rows.into_iter().flat_map(|(blocks, _)| blocks).collect();
            return Ok(Self {
                w: Matrix::Rows { blocks, cols },
                b,
            });
        }
        let ws = parts
            .iter()
            .map(|p| p.w.tensor())
            .collect::<Result<Vec<_>>>()?;
        Ok(Self::new(Tensor::cat(&ws, 0)?, b))
    }

    /// `self` then `next`, as one layer: `B (A x + a) + b = (B A) x + (B a + b)`, the products
    /// taken in f64 so that the folded weights are the exact ones rounded once.
    pub fn then(&self, next: &Linear) -> Result<Self> {
        let f64 = |t: &Tensor| t.to_dtype(DType::F64);
        let (a, b) = (f64(&self.w.tensor()?)?, f64(&next.w.tensor()?)?);
        let w = b.matmul(&a)?.to_dtype(DType::F32)?;
        let bias = match (&self.b, &next.b) {
            (None, nb) => nb.clone(),
            (Some(sb), nb) => {
                let folded = b.matmul(&f64(sb)?.unsqueeze(1)?)?.squeeze(1)?;
                let folded = match nb {
                    Some(nb) => (folded + f64(nb)?)?,
                    None => folded,
                };
                Some(folded.to_dtype(DType::F32)?)
            }
        };
        Ok(Self::new(w, bias))
    }

    /// The layer with its weights and bias multiplied by `s`: `s (x W^T + b)`.
    pub fn scaled(&self, s: f64) -> Result<Self> {
        Ok(Self::new(
            (self.w.tensor()? * s)?,
            self.b.as_ref().map(|b| b * s).transpose()?,
        ))
    }

    /// `x` of `(rows, in)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_act(x, Activation::None)
    }

    pub fn forward_act(&self, x: &Tensor, act: Activation) -> Result<Tensor> {
        let (rows, in_dim) = x.dims2()?;
        let out_dim = self.w.out_dim()?;
        match &self.w {
            Matrix::Packed(w) => {
                let x = host(x)?;
                let b = self.b.as_ref().map(host).transpose()?;
                let mut inputs = vec![&x];
                inputs.extend(b.as_ref());
                let y = on_host(&inputs, |s| {
                    let mut y = cpu::zeroed(rows * out_dim);
                    cpu::matmul_packed(
                        MatMut::rows(&mut y, rows, out_dim),
                        MatRef::rows(s[0], rows, in_dim),
                        w,
                        Epilogue::bias(s.get(1).copied(), act),
                        Threads::All,
                    );
                    y
                })?;
                cpu_tensor(y, rows, out_dim)
            }
            Matrix::Tensor(_) | Matrix::Rows { .. } => {
                let w = self.w.tensor()?;
                let y = x.matmul(&w.t()?)?;
                let y = match &self.b {
                    Some(b) => y.broadcast_add(b)?,
                    None => y,
                };
                activate(y, act)
            }
        }
    }
}

/// LayerNorm over the last dimension (biased variance, as torch).
#[derive(Clone, Debug)]
pub struct LayerNorm {
    w: Tensor,
    b: Tensor,
    eps: f64,
}

impl LayerNorm {
    pub fn load(s: &Scope, dim: usize, eps: f64) -> Result<Self> {
        Ok(Self {
            w: s.get("weight", &[dim])?,
            b: s.get("bias", &[dim])?,
            eps,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.norm(x, None)
    }

    /// `LayerNorm(x + residual)`, the post-LN sublayer's end, in one pass on the CPU.
    pub fn forward_residual(&self, x: &Tensor, residual: &Tensor) -> Result<Tensor> {
        self.norm(x, Some(residual))
    }

    fn norm(&self, x: &Tensor, residual: Option<&Tensor>) -> Result<Tensor> {
        let x = x.contiguous()?;
        let residual = residual.map(Tensor::contiguous).transpose()?;
        let (rows, dim) = x.dims2()?;
        let mut inputs = vec![&self.w, &self.b, &x];
        inputs.extend(residual.as_ref());
        let fast = on_cpu(&inputs, |s| {
            let mut y = s[2].to_vec();
            cpu::layer_norm(
                &mut y,
                s.get(3).copied().unwrap_or(&[]),
                s[0],
                s[1],
                self.eps as f32,
            );
            y
        });
        if let Some(y) = fast {
            return cpu_tensor(y, rows, dim);
        }
        let x = match &residual {
            Some(r) => (x + r)?,
            None => x,
        };
        let mean = x.mean_keepdim(D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        let normed = centred.broadcast_div(&(var + self.eps)?.sqrt()?)?;
        Ok(normed.broadcast_mul(&self.w)?.broadcast_add(&self.b)?)
    }
}

/// Multi-head scaled dot-product attention over time, no mask. `qkv` is `(T, 3 * width)`, rows of
/// `[q | k | v]`, `q` already scaled by `head_dim^-0.5`; the result is `(T, width)`.
pub fn attention(qkv: &Tensor, heads: usize, precision: Precision) -> Result<Tensor> {
    let qkv = qkv.contiguous()?;
    let (t, width3) = qkv.dims2()?;
    let width = width3 / 3;
    let hd = width / heads;
    if let Some(y) = on_cpu(&[&qkv], |s| cpu::attention(s[0], t, heads, hd, precision)) {
        return cpu_tensor(y.map_err(NeuralError::Config)?, t, width);
    }
    attention_ops(&qkv, heads, ops_block(t), Ok)
}

/// [`attention`] in training, with dropout of probability `p` on the attention probabilities (as
/// torch's `MultiheadAttention` and transformers' `Wav2Vec2Attention`).
pub fn attention_train(
    qkv: &Tensor,
    heads: usize,
    precision: Precision,
    train: &mut TrainPass,
    p: f64,
) -> Result<Tensor> {
    if p == 0.0 {
        return attention(qkv, heads, precision);
    }
    let t = qkv.dim(0)?;
    attention_ops(&qkv.contiguous()?, heads, ops_block(t), |probs| {
        train.dropout(&probs, p)
    })
}

/// Queries per block of [`attention_ops`] over `t` frames: at most 2^24 scores (64 MB) at once,
/// however long the clip.
fn ops_block(t: usize) -> usize {
    ((1 << 24) / t.max(1)).max(1)
}

/// [`attention`] on candle's differentiable ops, `probs` applied to each head's probabilities,
/// `block` queries at a time.
fn attention_ops(
    qkv: &Tensor,
    heads: usize,
    block: usize,
    mut probs: impl FnMut(Tensor) -> Result<Tensor>,
) -> Result<Tensor> {
    let (t, width3) = qkv.dims2()?;
    let width = width3 / 3;
    let hd = width / heads;
    let mut out = Vec::with_capacity(heads);
    for h in 0..heads {
        // Contiguous: cuBLAS takes no row stride wider than a row.
        let part = |i: usize| qkv.narrow(1, i * width + h * hd, hd)?.contiguous();
        let (q, k, v) = (part(0)?, part(1)?.t()?, part(2)?);
        let mut rows = Vec::with_capacity(t.div_ceil(block));
        for r in (0..t).step_by(block) {
            let scores = q.narrow(0, r, block.min(t - r))?.matmul(&k)?;
            let p = probs(candle_nn::ops::softmax(&scores, D::Minus1)?)?;
            rows.push(p.matmul(&v)?);
        }
        out.push(Tensor::cat(&rows, 0)?);
    }
    Ok(Tensor::cat(&out, D::Minus1)?)
}

/// Conv1d without padding or bias, time-major: `(L, in)` to `(L_out, out)`, `L_out = (L - k) /
/// stride + 1`. The weight is stored as a linear layer's `(out, k * in)`, column `j * in + c`
/// holding tap `j` of input channel `c`: output frame `i` is input rows `i * stride .. i * stride
/// + k`, read as one row of `k * in` values, through that layer.
#[derive(Clone, Debug)]
pub struct Conv {
    wk: Matrix,
    c_in: usize,
    kernel: usize,
    stride: usize,
}

impl Conv {
    /// From torch's `(out, in, k)` weight.
    pub fn new(w: &Tensor, stride: usize, precision: Precision) -> Result<Self> {
        let (c_out, c_in, kernel) = w.dims3()?;
        // `(out, k * in)`, column `j * in + c` holding tap `j` of input channel `c`.
        let wk = w.permute((0, 2, 1))?.reshape((c_out, kernel * c_in))?;
        Ok(Self {
            wk: Matrix::pack(wk, precision)?,
            c_in,
            kernel,
            stride,
        })
    }

    pub fn kernel(&self) -> usize {
        self.kernel
    }

    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Output frames for `len` input frames (`len >= kernel`).
    pub fn out_len(&self, len: usize) -> usize {
        (len - self.kernel) / self.stride + 1
    }

    pub fn forward_act(&self, x: &Tensor, act: Activation) -> Result<Tensor> {
        let (len, c_in) = x.dims2()?;
        let c_out = self.wk.out_dim()?;
        let (k, s) = (self.kernel, self.stride);
        if len < k || c_in != self.c_in {
            return Err(NeuralError::Config(format!(
                "conv of kernel {k} over {c_in} channels for {} channels, {len} frames",
                self.c_in
            )));
        }
        let l_out = self.out_len(len);
        match &self.wk {
            Matrix::Packed(_) => {
                let x = host(x)?;
                let y = on_host(&[&x], |d| {
                    self.forward_cpu(d[0], Epilogue::bias(None, act), Threads::All)
                })?
                .ok_or_else(|| NeuralError::Config("conv weights are not packed".into()))?;
                cpu_tensor(y, l_out, c_out)
            }
            Matrix::Tensor(_) | Matrix::Rows { .. } => {
                let w = self.wk.tensor()?;
                let w = w.reshape((c_out, k, c_in))?.permute((0, 2, 1))?;
                let y = x.t()?.unsqueeze(0)?.conv1d(&w.contiguous()?, 0, s, 1, 1)?;
                activate(y.squeeze(0)?.t()?, act)
            }
        }
    }

    /// Output channels (the weight's rows, known from its shape since loading).
    pub fn out_channels(&self) -> usize {
        self.wk.out_dim().unwrap_or(0)
    }

    /// Whether [`Conv::forward_cpu`] runs: the weight is packed for the CPU kernels.
    pub fn is_packed(&self) -> bool {
        matches!(self.wk, Matrix::Packed(_))
    }

    /// The conv on time-major rows of `c_in` values (at least `kernel` rows) with `epilogue` after
    /// it, `(L_out * out)` values out; `None` when the weight is not packed.
    pub fn forward_cpu(
        &self,
        x: &[f32],
        epilogue: Epilogue<'_>,
        threads: Threads,
    ) -> Option<Vec<f32>> {
        let Matrix::Packed(w) = &self.wk else {
            return None;
        };
        let (k, s, c_in) = (self.kernel, self.stride, self.c_in);
        let l_out = self.out_len(x.len() / c_in);
        let mut y = cpu::zeroed(l_out * w.n());
        cpu::matmul_packed(
            MatMut::rows(&mut y, l_out, w.n()),
            MatRef::new(x, l_out, k * c_in, s * c_in, 1),
            w,
            epilogue,
            threads,
        );
        Some(y)
    }
}

/// wav2vec 2.0's positional embedding: a grouped conv over time with `kernel / 2` zero padding on
/// both sides (an even kernel gives one frame too many, which is dropped), plus bias, then GELU;
/// `(T, C)` to `(T, C)`. The weight is stored per group as [`Conv`]'s, `(groups, cg, k * cg)`.
#[derive(Clone, Debug)]
pub struct GroupedConv {
    /// `(groups, cg, k * cg)` as a tensor, or one packed matrix per group.
    wk: GroupWeights,
    b: Tensor,
    channels: usize,
    kernel: usize,
    groups: usize,
}

#[derive(Clone, Debug)]
enum GroupWeights {
    Tensor(Tensor),
    Packed(Vec<Arc<Packed>>),
}

impl GroupedConv {
    /// From torch's `(C, C / groups, k)` weight and `(C)` bias.
    pub fn new(w: &Tensor, b: Tensor, groups: usize, precision: Precision) -> Result<Self> {
        let (c, cg, kernel) = w.dims3()?;
        let wk = w
            .reshape((groups, c / groups, cg, kernel))?
            .permute((0, 1, 3, 2))?
            .reshape((groups, c / groups, kernel * cg))?
            .contiguous()?;
        let packed = (0..groups)
            .map(|g| match Matrix::pack(wk.get(g)?, precision)? {
                Matrix::Packed(p) => Ok(Some(p)),
                Matrix::Tensor(_) | Matrix::Rows { .. } => Ok(None),
            })
            .collect::<Result<Option<Vec<_>>>>()?;
        Ok(Self {
            wk: packed.map_or(GroupWeights::Tensor(wk), GroupWeights::Packed),
            b,
            channels: c,
            kernel,
            groups,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (t, c) = x.dims2()?;
        if c != self.channels {
            return Err(NeuralError::Config(format!(
                "positional conv over {} channels given {c}",
                self.channels
            )));
        }
        let (g, k) = (self.groups, self.kernel);
        let cg = c / g;
        let pad = k / 2;
        match &self.wk {
            GroupWeights::Packed(ws) => {
                let (x, b) = (host(x)?, host(&self.b)?);
                let y = on_host(&[&x, &b], |d| {
                    let mut y = cpu::zeroed(t * c);
                    let mut xg = vec![0f32; (t + 2 * pad) * cg];
                    for (gi, w) in ws.iter().enumerate() {
                        for (row, src) in xg[pad * cg..]
                            .chunks_exact_mut(cg)
                            .zip(d[0].chunks_exact(c))
                        {
                            row.copy_from_slice(&src[gi * cg..(gi + 1) * cg]);
                        }
                        // Straight into this group's columns of the output.
                        let bias = &d[1][gi * cg..(gi + 1) * cg];
                        cpu::matmul_packed(
                            MatMut::new(&mut y[gi * cg..], t, cg, c),
                            MatRef::new(&xg, t, k * cg, cg, 1),
                            w,
                            Epilogue::bias(Some(bias), Activation::Gelu),
                            Threads::All,
                        );
                    }
                    y
                })?;
                cpu_tensor(y, t, c)
            }
            GroupWeights::Tensor(wk) => {
                let w = wk
                    .reshape((g, cg, k, cg))?
                    .permute((0, 1, 3, 2))?
                    .reshape((c, cg, k))?
                    .contiguous()?;
                let y = x.t()?.unsqueeze(0)?.conv1d(&w, pad, 1, 1, g)?;
                let y = y.narrow(2, 0, t)?.squeeze(0)?.t()?;
                Ok(y.broadcast_add(&self.b)?.gelu_erf()?)
            }
        }
    }
}

/// `gelu((x - mean) * scale + shift)` per channel of time-major `x`: wav2vec 2.0's layer-0
/// GroupNorm (one group per channel) with its statistics given, then the layer's GELU; on candle's
/// ops (the CPU path fuses it into layer 0's product).
pub fn channel_norm_gelu(
    x: &Tensor,
    mean: &Tensor,
    scale: &Tensor,
    shift: &Tensor,
) -> Result<Tensor> {
    Ok(x.broadcast_sub(mean)?
        .broadcast_mul(scale)?
        .broadcast_add(shift)?
        .gelu_erf()?)
}

/// Adds the per-column sums and sums of squares of `(rows, C)` `x` to `sum` and `sq`, in f64,
/// reduced where `x` lives (only `2 C` values come back from a GPU).
pub fn column_moments(x: &Tensor, sum: &mut [f64], sq: &mut [f64]) -> Result<()> {
    let x = x.to_dtype(DType::F64)?;
    let add = |acc: &mut [f64], t: Tensor| -> Result<()> {
        for (a, v) in acc.iter_mut().zip(t.to_vec1::<f64>()?) {
            *a += v;
        }
        Ok(())
    };
    add(sum, x.sum(0)?)?;
    add(sq, x.sqr()?.sum(0)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blocked attention of candle's ops (CUDA's, training's) against this crate's CPU kernel
    /// on the same `[q | k | v]`, for blocks that split the queries evenly, raggedly, or not at all.
    #[test]
    fn blocked_attention_on_ops_matches_the_cpu_kernel() {
        let (t, heads, hd) = (37, 3, 4);
        let width = heads * hd;
        let values: Vec<f32> = (0..t * 3 * width)
            .map(|i| ((i as f32 * 0.37).sin() * 1.5).fract())
            .collect();
        let qkv = cpu_tensor(values, t, 3 * width).unwrap();
        let kernel = attention(&qkv, heads, Precision::F32).unwrap();
        for block in [1, 5, 36, 37, 100] {
            let ops = attention_ops(&qkv, heads, block, Ok).unwrap();
            let d: f32 = (ops - &kernel)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar()
                .unwrap();
            assert!(d < 1e-5, "block {block}: max abs diff {d}");
        }
        assert_eq!(ops_block(1 << 20), 16);
        assert_eq!(ops_block(1 << 30), 1);
    }
}
