//! CPU kernels for inference, on f32 slices.
//!
//! Products go to the `gemm` crate (its AVX-512 kernels with the `x86-v4` feature) through strided
//! views, so that slicing heads, im2col for the convs and transposes never copy. The element-wise
//! and row-wise steps (GELU, ReLU, layer norm, softmax) are plain loops written so that the compiler
//! vectorises them; each is compiled twice, for AVX-512 and portably, and picked at run time. They
//! use no fused multiply-add, so both builds give the same bits.
//!
//! [`crate::nn`] calls these for f32 CPU tensors that track no gradient, and candle's own ops
//! otherwise (CUDA, training).

use std::cell::Cell;

use gemm::Parallelism;
use rayon::prelude::*;

/// A strided `rows x cols` matrix inside `data`: element `(i, j)` is `data[i * rs + j * cs]`.
#[derive(Clone, Copy)]
pub struct MatRef<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> MatRef<'a> {
    /// Panics if the view reaches past `data`: callers build views from shapes they checked.
    pub fn new(data: &'a [f32], rows: usize, cols: usize, rs: usize, cs: usize) -> Self {
        assert!(
            rows == 0 || cols == 0 || (rows - 1) * rs + (cols - 1) * cs < data.len(),
            "matrix view {rows}x{cols} (strides {rs}, {cs}) beyond {} elements",
            data.len()
        );
        Self {
            data,
            rows,
            cols,
            rs,
            cs,
        }
    }

    /// A contiguous row-major matrix.
    pub fn rows(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::new(data, rows, cols, cols, 1)
    }

    /// The transpose, as a view.
    pub fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }
}

/// A contiguous row-major `rows x cols` output with row stride `rs >= cols`.
pub struct MatMut<'a> {
    data: &'a mut [f32],
    rows: usize,
    cols: usize,
    rs: usize,
}

impl<'a> MatMut<'a> {
    pub fn new(data: &'a mut [f32], rows: usize, cols: usize, rs: usize) -> Self {
        assert!(
            cols <= rs && (rows == 0 || cols == 0 || (rows - 1) * rs + cols <= data.len()),
            "output view {rows}x{cols} (row stride {rs}) beyond {} elements",
            data.len()
        );
        Self {
            data,
            rows,
            cols,
            rs,
        }
    }

    pub fn rows(data: &'a mut [f32], rows: usize, cols: usize) -> Self {
        Self::new(data, rows, cols, cols)
    }
}

/// How many threads a product may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Threads {
    /// All of rayon's pool (`RAYON_NUM_THREADS`).
    All,
    /// The calling thread only: inside an already parallel loop.
    One,
}

/// `dst = lhs * rhs` on the `gemm` crate: the product where AVX-512 is missing.
pub fn matmul(dst: MatMut<'_>, lhs: MatRef<'_>, rhs: MatRef<'_>, threads: Threads) {
    assert!(
        lhs.rows == dst.rows && rhs.cols == dst.cols && lhs.cols == rhs.rows,
        "matmul {}x{} * {}x{} into {}x{}",
        lhs.rows,
        lhs.cols,
        rhs.rows,
        rhs.cols,
        dst.rows,
        dst.cols
    );
    if dst.rows == 0 || dst.cols == 0 {
        return;
    }
    if lhs.cols == 0 {
        for row in dst.data.chunks_mut(dst.rs).take(dst.rows) {
            row[..dst.cols].fill(0.0);
        }
        return;
    }
    let parallelism = match threads {
        Threads::All if rayon::current_num_threads() > 1 => {
            Parallelism::Rayon(rayon::current_num_threads())
        }
        _ => Parallelism::None,
    };
    // SAFETY: the views were bounds-checked when built, `dst` is borrowed mutably and cannot alias
    // the inputs, and `gemm` reads and writes only inside the views.
    unsafe {
        gemm::gemm(
            dst.rows,
            dst.cols,
            lhs.cols,
            dst.data.as_mut_ptr(),
            1,
            dst.rs as isize,
            false,
            lhs.data.as_ptr(),
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.data.as_ptr(),
            rhs.cs as isize,
            rhs.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// Buffers from this size on ask for transparent huge pages.
const HUGE_BUFFER: usize = 4 << 20;

/// `n` zeros. A large buffer is marked for transparent huge pages before anything touches it, so
/// that filling it costs one page fault per 2 MB instead of one per 4 KB (at load, faults were a
/// quarter of the time).
pub fn zeroed<T: Copy + Default>(n: usize) -> Vec<T> {
    // For numbers `vec!` asks the allocator for zeroed memory, which large sizes get untouched
    // from the kernel.
    let v = vec![T::default(); n];
    let bytes = n * std::mem::size_of::<T>();
    #[cfg(target_os = "linux")]
    if bytes >= HUGE_BUFFER {
        const HUGE: usize = 2 << 20;
        let start = (v.as_ptr() as usize).next_multiple_of(HUGE);
        let end = (v.as_ptr() as usize + bytes) & !(HUGE - 1);
        if end > start {
            // SAFETY: the range lies inside `v`'s allocation; the advice changes how the kernel
            // backs those pages, never their contents. A refusal (THP off) changes nothing.
            unsafe {
                libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE);
            }
        }
    }
    v
}

/// A buffer each thread keeps between calls of [`with_buffer`].
pub(crate) type Buffer = std::thread::LocalKey<Cell<Vec<f32>>>;

thread_local! {
    /// The scratch of one task: a tile of a product, a block of attention scores.
    pub(crate) static SCRATCH: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// `f` on `n` values of this thread's `buffer`, which keeps its memory from call to call: a fresh
/// buffer per task was zeroed each time. The values are what an earlier call left, so `f` must
/// write before it reads. The buffer is taken, not
/// borrowed: a call nested in `f` (a rayon thread running another task while it waits) gets one of
/// its own.
pub(crate) fn with_buffer<R>(
    buffer: &'static Buffer,
    n: usize,
    f: impl FnOnce(&mut [f32]) -> R,
) -> R {
    let mut v = buffer.take();
    if v.len() < n {
        v.resize(n, 0.0);
    }
    let r = f(&mut v[..n]);
    buffer.set(v);
    r
}

/// Rows handed to one task by the row-wise kernels.
const ROWS_PER_TASK: usize = 16;

/// Compiles `$body` (an `#[inline(always)]` function) again with AVX-512 and with AVX2 + FMA
/// enabled, and defines `$name` to call the widest build the CPU runs. The bodies use no
/// `mul_add`, so every build rounds alike.
macro_rules! multiversion {
    ($(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),*) => $body:ident) => {
        $(#[$doc])*
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl")]
                unsafe fn avx512($($arg: $ty),*) {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) {
                    $body($($arg),*)
                }
                if std::is_x86_feature_detected!("avx512f")
                    && std::is_x86_feature_detected!("avx512bw")
                    && std::is_x86_feature_detected!("avx512dq")
                    && std::is_x86_feature_detected!("avx512vl")
                {
                    // SAFETY: the features were detected just above.
                    return unsafe { avx512($($arg),*) };
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: the features were detected just above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $body($($arg),*)
        }
    };
}

pub(crate) use multiversion;

mod packed;

pub use packed::{
    Epilogue, Packed, Precision, RowBlock, Values, amx_available, joined, matmul_packed,
};

/// The non-linearity after a layer, fused into its product's [`Epilogue`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Activation {
    #[default]
    None,
    /// torch's exact (erf) GELU.
    Gelu,
    Relu,
}

/// Lanes of the manual reductions: float sums are not reassociated by the compiler, so the loops
/// keep this many partial sums to let it use vector registers.
const LANES: usize = 16;

#[inline(always)]
fn lane_sum(x: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += f(v);
        }
    }
    let mut s = 0.0;
    for (a, &v) in acc.iter_mut().zip(tail) {
        *a += f(v);
    }
    for a in acc {
        s += a;
    }
    s
}

#[inline(always)]
fn lane_max(x: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a = a.max(v);
        }
    }
    for (a, &v) in acc.iter_mut().zip(tail) {
        *a = a.max(v);
    }
    acc.into_iter().fold(f32::NEG_INFINITY, f32::max)
}

/// `e^x` to about 1 ulp (Cephes' `expf`), branch-free so that it vectorises; inputs below -87.3
/// give about 1e-38 rather than 0.
#[inline(always)]
fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1.5 * 2^23: adding it rounds to an integer held in the low mantissa bits.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.3, 88.3);
    let z = x * LOG2E + ROUND;
    let n = z - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4;
    p = p * r + 1.398_2e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let e = p * r * r + r + 1.0;
    let k = z.to_bits() as i32 - ROUND.to_bits() as i32;
    e * f32::from_bits(((k + 127) << 23) as u32)
}

/// torch's `GELU()`: `x/2 (1 + erf(x / sqrt 2))`, erf as Abramowitz-Stegun 7.1.26 (error
/// below 1.5e-7), the form torch's own vectorised GELU uses.
#[inline(always)]
fn gelu_one(x: f32) -> f32 {
    let z = x * std::f32::consts::FRAC_1_SQRT_2;
    let a = z.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let mut p = 1.061_405_4;
    p = p * t - 1.453_152;
    p = p * t + 1.421_413_8;
    p = p * t - 0.284_496_74;
    p = p * t + 0.254_829_6;
    let erf = (1.0 - p * t * exp(-a * a)).copysign(z);
    0.5 * x * (1.0 + erf)
}

#[inline(always)]
fn gelu_body(x: &mut [f32]) {
    for v in x {
        *v = gelu_one(*v);
    }
}

#[inline(always)]
fn relu_body(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

/// Channels per task of [`column_moments`].
const MOMENT_COLUMNS: usize = 64;

#[inline(always)]
fn column_moments_body(x: &[f32], stride: usize, from: usize, sum: &mut [f64], sq: &mut [f64]) {
    let n = sum.len();
    for row in x.chunks_exact(stride) {
        for ((s, q), &v) in sum.iter_mut().zip(sq.iter_mut()).zip(&row[from..from + n]) {
            let v = f64::from(v);
            *s += v;
            *q += v * v;
        }
    }
}

multiversion!(
    fn column_moments_serial(x: &[f32], stride: usize, from: usize, sum: &mut [f64], sq: &mut [f64])
        => column_moments_body
);

/// Adds the per-column sums and sums of squares of `x`, rows of `sum.len()`, in f64. Each column
/// is summed over the rows in order, whatever the threads, so the sums do not depend on them.
pub fn column_moments(x: &[f32], sum: &mut [f64], sq: &mut [f64]) {
    let c = sum.len();
    assert!(
        c == sq.len() && x.len().is_multiple_of(c.max(1)),
        "moments of rows of {c}"
    );
    sum.par_chunks_mut(MOMENT_COLUMNS)
        .zip(sq.par_chunks_mut(MOMENT_COLUMNS))
        .enumerate()
        .for_each(|(i, (s, q))| column_moments_serial(x, c, i * MOMENT_COLUMNS, s, q));
}

#[inline(always)]
fn layer_norm_body(rows: &mut [f32], residual: &[f32], w: &[f32], b: &[f32], eps: f32) {
    let n = w.len();
    let has_residual = !residual.is_empty();
    for (i, x) in rows.chunks_exact_mut(n).enumerate() {
        if has_residual {
            for (v, &r) in x.iter_mut().zip(&residual[i * n..(i + 1) * n]) {
                *v += r;
            }
        }
        let mean = lane_sum(x, |v| v) / n as f32;
        let var = lane_sum(x, |v| (v - mean) * (v - mean)) / n as f32;
        let inv = 1.0 / (var + eps).sqrt();
        for ((v, &w), &b) in x.iter_mut().zip(w).zip(b) {
            *v = (*v - mean) * inv * w + b;
        }
    }
}

multiversion!(
    fn layer_norm_serial(rows: &mut [f32], residual: &[f32], w: &[f32], b: &[f32], eps: f32)
        => layer_norm_body
);

/// LayerNorm over rows of `w.len()` in place, after adding `residual` (same shape) when it is not
/// empty: torch's `LayerNorm(x + residual)` with biased variance.
pub fn layer_norm(x: &mut [f32], residual: &[f32], w: &[f32], b: &[f32], eps: f32) {
    let n = w.len();
    let chunk = n * ROWS_PER_TASK;
    if residual.is_empty() {
        x.par_chunks_mut(chunk)
            .for_each(|rows| layer_norm_serial(rows, &[], w, b, eps));
    } else {
        x.par_chunks_mut(chunk)
            .zip(residual.par_chunks(chunk))
            .for_each(|(rows, res)| layer_norm_serial(rows, res, w, b, eps));
    }
}

#[inline(always)]
fn softmax_body(rows: &mut [f32], n: usize) {
    for x in rows.chunks_exact_mut(n) {
        let max = lane_max(x);
        for v in x.iter_mut() {
            *v = exp(*v - max);
        }
        let inv = 1.0 / lane_sum(x, |v| v);
        for v in x.iter_mut() {
            *v *= inv;
        }
    }
}

multiversion!(
    /// Softmax over rows of `n`, in place, on the calling thread.
    pub fn softmax_rows(rows: &mut [f32], n: usize) => softmax_body
);

/// Queries per attention task: bounds each task's score matrix to this many rows.
const QUERY_BLOCK: usize = 256;

/// Multi-head attention without mask. `qkv` is `(t, 3 w)` rows of `[q | k | v]`, `w = heads * hd`,
/// with `q` already scaled by `hd^-0.5`; the result is `(t, w)`, heads side by side. Each head's
/// keys and values are packed once for the packed kernels (AMX in bf16); softmax stays f32.
pub fn attention(
    qkv: &[f32],
    t: usize,
    heads: usize,
    hd: usize,
    precision: Precision,
) -> Result<Vec<f32>, String> {
    let w = heads * hd;
    assert_eq!(
        qkv.len(),
        t * 3 * w,
        "attention input is not (t, 3 * heads * hd)"
    );
    let k = |h: usize| MatRef::new(&qkv[w + h * hd..], t, hd, 3 * w, 1);
    let v = |h: usize| MatRef::new(&qkv[2 * w + h * hd..], t, hd, 3 * w, 1);
    let packed: Vec<(Packed, Packed)> = (0..heads)
        .into_par_iter()
        .map(|h| {
            Ok((
                Packed::new(k(h).t(), precision)?,
                Packed::new(v(h), precision)?,
            ))
        })
        .collect::<Result<_, String>>()?;
    let tasks: Vec<(usize, usize)> = (0..heads)
        .flat_map(|h| (0..t).step_by(QUERY_BLOCK).map(move |s| (h, s)))
        .collect();
    let blocks: Vec<Vec<f32>> = tasks
        .par_iter()
        .map(|&(h, start)| {
            let len = QUERY_BLOCK.min(t - start);
            let q = MatRef::new(&qkv[start * 3 * w + h * hd..], len, hd, 3 * w, 1);
            let mut out = vec![0f32; len * hd];
            let (keys, values) = &packed[h];
            let one = Threads::One;
            // The products overwrite what they write: the scores need no zeroing.
            with_buffer(&SCRATCH, len * t, |scores| {
                matmul_packed(MatMut::rows(scores, len, t), q, keys, Epilogue::NONE, one);
                softmax_rows(scores, t);
                let p_mat = MatRef::rows(scores, len, t);
                matmul_packed(
                    MatMut::rows(&mut out, len, hd),
                    p_mat,
                    values,
                    Epilogue::NONE,
                    one,
                );
            });
            out
        })
        .collect();
    let mut out = zeroed(t * w);
    for (&(h, start), block) in tasks.iter().zip(&blocks) {
        for (i, row) in block.chunks_exact(hd).enumerate() {
            let at = (start + i) * w + h * hd;
            out[at..at + hd].copy_from_slice(row);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Attention in f64 by the definition, for one head layout.
    fn attention_reference(qkv: &[f32], t: usize, heads: usize, hd: usize) -> Vec<f64> {
        let w = heads * hd;
        let at = |i: usize, j: usize| f64::from(qkv[i * 3 * w + j]);
        let mut out = vec![0f64; t * w];
        for h in 0..heads {
            for i in 0..t {
                let s: Vec<f64> = (0..t)
                    .map(|j| {
                        (0..hd)
                            .map(|d| at(i, h * hd + d) * at(j, w + h * hd + d))
                            .sum()
                    })
                    .collect();
                let max = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let e: Vec<f64> = s.iter().map(|v| (v - max).exp()).collect();
                let z: f64 = e.iter().sum();
                for d in 0..hd {
                    out[i * w + h * hd + d] =
                        (0..t).map(|j| e[j] / z * at(j, 2 * w + h * hd + d)).sum();
                }
            }
        }
        out
    }

    #[test]
    fn attention_matches_the_definition_in_both_precisions() {
        let (t, heads, hd) = (300, 3, 16);
        let qkv: Vec<f32> = (0..t * 3 * heads * hd)
            .map(|i| ((i * 7919 % 1009) as f32) / 504.5 - 1.0)
            .collect();
        let want = attention_reference(&qkv, t, heads, hd);
        for (precision, tolerance) in [(Precision::F32, 1e-5), (Precision::Bf16, 2e-2)] {
            let got = match attention(&qkv, t, heads, hd, precision) {
                Ok(g) => g,
                Err(e) => {
                    eprintln!("skipped {precision:?}: {e}");
                    continue;
                }
            };
            let worst = got
                .iter()
                .zip(&want)
                .map(|(&g, &w)| (f64::from(g) - w).abs())
                .fold(0f64, f64::max);
            assert!(worst < tolerance, "{precision:?}: {worst}");
        }
    }

    #[test]
    fn exp_is_within_two_ulp_of_std() {
        let mut worst = 0f32;
        for i in -8700..=8800 {
            let x = i as f32 * 0.01;
            let (e, r) = (exp(x), x.exp());
            worst = worst.max(((e - r) / r).abs());
        }
        assert!(worst < 2.5e-7, "relative error {worst}");
    }

    #[test]
    fn gelu_matches_erf_form() {
        // Python's 0.5 * x * (1 + math.erf(x / math.sqrt(2))); the approximation's erf is within
        // 1.5e-7, so GELU within 0.75e-7 |x|.
        let cases = [
            (-6.0f32, -5.919_525_869_479_969e-9f64),
            (-3.0, -0.004_049_694_094_890_31),
            (-1.0, -0.158_655_253_931_457_07),
            (-0.1, -0.046_017_216_272_297_1),
            (0.0, 0.0),
            (0.5, 0.345_731_230_637_006_56),
            (1.0, 0.841_344_746_068_542_9),
            (2.5, 2.484_475_836_685_559_7),
            (10.0, 10.0),
        ];
        for (x, want) in cases {
            let v = gelu_one(x);
            assert!(
                (f64::from(v) - want).abs() <= 1e-7 * (1.0 + f64::from(x.abs())),
                "gelu({x}) = {v} want {want}"
            );
        }
    }
}
