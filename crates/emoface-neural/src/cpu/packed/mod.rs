//! Products with a constant right-hand side packed once at load: the layers' weights.
//!
//! `C (m x n) = A (m x k) B (k x n)`. B is stored in panels of columns in the order the
//! kernel reads it, so no product ever repacks a weight. A (the activations) is read where it
//! lies by the AVX2 kernel (any row stride: a conv's overlapping windows need no im2col copy) and
//! copied per block of rows into the kernel's order for AVX-512 and AMX.
//!
//! - f32: a micro-kernel of 12 x 32 on AVX-512 (24 accumulators) or 6 x 16 on AVX2 + FMA (12
//!   accumulators), in `KC`-deep blocks: a strip of rows of A stays in L1 while up to
//!   [`NC_PANELS`] panels of B stream past it from L2 (the order of BLIS; the reverse order ran
//!   about 15% slower here). On small row counts (a 1 s clip is 60 frames) it runs about twice as
//!   fast as the `gemm` crate, which packs B on every call. Whole tiles are summed straight
//!   into `C`.
//! - bf16 (opt-in): Intel AMX tiles, 32 x 32 per kernel call in four accumulator tiles; A and B
//!   rounded to bf16 (nearest even), sums in f32. AMX is enabled through Linux's `arch_prctl`.
//! - Without either B stays row-major and the product goes to the `gemm` crate.
//!
//! On AVX2 a layer's weight `W = B^T` may instead stay where it lies, usually in the mapped
//! checkpoint ([`Packed::from_rows`]): the same kernel computes `C^T = W A^T`, reading W's rows in
//! place as its A, with A^T packed per product as its B (a copy of the activations, not of the
//! weights) and each task's tile of `C^T` transposed into `C`. Loading then copies nothing, and
//! the products ran as fast as with packed weights here (within 2% from 1 s to 30 s of audio).
//!
//! An [`Epilogue`] (per-column scale and bias, then an activation) runs on each strip of rows (or
//! AMX tile) as its last block of depth is stored, while it is in L1: a layer's bias and GELU
//! cost no pass of their own.
//!
//! The kernels are a file each: `avx512`, `avx2` (with its register transpose) and `amx`; this
//! file packs, detects the CPU and dispatches.

#[cfg(target_arch = "x86_64")]
mod amx;
#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;

use std::sync::Arc;

use rayon::prelude::*;

use super::{Activation, MatMut, MatRef, SCRATCH, Threads, with_buffer};

/// Columns per bf16 panel: two AMX tiles of 16.
const AMX_NR: usize = 32;
/// Depth of an f32 block.
const KC: usize = 256;
/// Rows per task: f32 blocks of 8 micro-kernel strips, AMX blocks of 2 tile strips.
const F32_STRIPS: usize = 8;
const MC_AMX: usize = 64;
/// Most panels per task: a task's `KC`-deep slice of B (512 KB on AVX-512, 256 KB on AVX2) stays
/// in L2 while each strip of A (12 or 6 KB) stays in L1 and runs across it.
const NC_PANELS: usize = 16;
/// The largest f32 tile, `MR x NR`, of any kernel.
const TILE: usize = 12 * 32;
/// Depth of one AMX step (a tile row holds 32 bf16).
const AMX_K: usize = 32;

/// Arithmetic of the weight products.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// Exact f32, as the reference.
    #[default]
    F32,
    /// bf16 operands with f32 sums on AMX: faster, within a measured distance of f32.
    Bf16,
}

/// An f32 micro-kernel: tiles of `mr x nr` on panels of `nr` columns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum F32Kernel {
    Avx512,
    /// BLIS's shape for Haswell and Zen: 12 accumulators and 2 panel loads in 16 registers.
    Avx2,
}

impl F32Kernel {
    /// Whether the kernel reads rows of A where they lie (any row stride, unit column stride),
    /// with no packing: AVX2's 6 rows take 6 address registers. AVX-512's 12 take packed strips.
    const fn reads_rows(self) -> bool {
        matches!(self, Self::Avx2)
    }

    /// Whether this CPU runs the kernel.
    fn available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            match self {
                Self::Avx512 => std::is_x86_feature_detected!("avx512f"),
                Self::Avx2 => {
                    std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    /// The widest kernel this CPU runs.
    fn detect() -> Option<Self> {
        [Self::Avx512, Self::Avx2]
            .into_iter()
            .find(|k| k.available())
    }

    /// [`F32Kernel::detect`], once.
    fn fastest() -> Option<Self> {
        static KERNEL: std::sync::OnceLock<Option<F32Kernel>> = std::sync::OnceLock::new();
        *KERNEL.get_or_init(Self::detect)
    }

    const fn mr(self) -> usize {
        match self {
            Self::Avx512 => 12,
            Self::Avx2 => 6,
        }
    }

    const fn nr(self) -> usize {
        match self {
            Self::Avx512 => 32,
            Self::Avx2 => 16,
        }
    }
}

/// How a weight is stored: for the `gemm` crate, for an f32 kernel or for AMX.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Layout {
    Plain,
    F32(F32Kernel),
    Bf16,
}

/// A weight matrix in the layout of the kernel that will read it.
pub struct Packed {
    k: usize,
    n: usize,
    data: Data,
}

enum Data {
    /// Row-major `k x n`, for the `gemm` crate.
    Plain(Vec<f32>),
    /// Panels of `k x kernel.nr()`.
    F32(F32Kernel, Vec<f32>),
    /// Panels of `k / 32` steps, each two 16 x 16 tiles of bf16 pairs.
    Bf16(Vec<u16>),
    /// The weight's own rows, `(n, k)` in blocks one after another, read where they lie by the
    /// AVX2 kernel, which computes `C^T = W A^T` with A packed per product; and, made on the first
    /// product of fewer than [`ROWS_MIN_M`] rows, their AVX2 panels.
    Rows(Vec<RowBlock>, std::sync::OnceLock<Box<Packed>>),
}

/// Fewer rows of A than this run on packed panels: `C^T` tiles are 16 frames wide, so a live
/// stream's short windows (about 20 frames) would waste up to half of each product.
const ROWS_MIN_M: usize = 48;

/// f32 values that the kernels may read for as long as they keep the handle: a weight's rows in a
/// mapped checkpoint, or in memory.
pub type Values = Arc<dyn AsRef<[f32]> + Send + Sync>;

/// Consecutive rows of a weight: `rows x k` values, and `rows`.
pub type RowBlock = (Values, usize);

/// Blocks of rows copied out one after another: the weight as one row-major matrix.
pub fn joined(blocks: &[RowBlock]) -> Vec<f32> {
    blocks
        .iter()
        .flat_map(|(v, _)| values(v).iter().copied())
        .collect()
}

impl std::fmt::Debug for Packed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kind = match self.data {
            Data::Plain(_) => "plain",
            Data::F32(F32Kernel::Avx512, _) => "f32, AVX-512",
            Data::F32(F32Kernel::Avx2, _) => "f32, AVX2",
            Data::Bf16(_) => "bf16",
            Data::Rows(..) => "f32, AVX2, rows in place",
        };
        write!(f, "Packed({} x {}, {kind})", self.k, self.n)
    }
}

impl Packed {
    /// Pack `b` for the fastest kernel of `precision` on this CPU. bf16 needs AMX; the error says
    /// what is missing.
    pub fn new(b: MatRef<'_>, precision: Precision) -> Result<Self, String> {
        let layout = match precision {
            Precision::Bf16 if amx_available() => Layout::Bf16,
            Precision::Bf16 => {
                return Err("bf16 needs Intel AMX (amx-bf16) with Linux's permission; \
                            this CPU or kernel does not offer it"
                    .into());
            }
            Precision::F32 => F32Kernel::fastest().map_or(Layout::Plain, Layout::F32),
        };
        Ok(Self::with_layout(b, layout))
    }

    /// `B = W^T` for a layer's weight `W` of `(n, k)`, given as blocks of its rows, each `rows x
    /// k` values, in order. In f32 on AVX2 the kernel reads them where they lie (a mapped
    /// checkpoint's pages: nothing is copied at load); any other kernel packs a copy.
    pub fn from_rows(
        blocks: Vec<RowBlock>,
        k: usize,
        precision: Precision,
    ) -> Result<Self, String> {
        if let Some((v, rows)) = blocks.iter().find(|(v, rows)| values(v).len() != rows * k) {
            return Err(format!(
                "a block of {rows} weight rows of {k} holds {} values",
                values(v).len()
            ));
        }
        let n = blocks.iter().map(|(_, rows)| rows).sum();
        if precision == Precision::F32 && F32Kernel::fastest().is_some_and(F32Kernel::reads_rows) {
            return Ok(Self {
                k,
                n,
                data: Data::Rows(blocks, std::sync::OnceLock::new()),
            });
        }
        Self::new(MatRef::rows(&joined(&blocks), n, k).t(), precision)
    }

    /// Pack `b` in `layout`, which this CPU must run: the kernels rely on it.
    fn with_layout(b: MatRef<'_>, layout: Layout) -> Self {
        match layout {
            Layout::F32(kernel) => assert!(kernel.available(), "{kernel:?} on a CPU without it"),
            Layout::Bf16 => assert!(amx_available(), "AMX on a CPU without it"),
            Layout::Plain => {}
        }
        let (k, n) = (b.rows, b.cols);
        let at = |i: usize, j: usize| b.data[i * b.rs + j * b.cs];
        let data = match layout {
            Layout::Bf16 => {
                let panels = n.div_ceil(AMX_NR);
                let steps = k.div_ceil(AMX_K);
                let mut d = super::zeroed(panels * steps * 2 * 512);
                // Panel p, step q, half h: a 16 x 16 tile of pairs, pair (r, c) holding rows
                // 2r and 2r + 1 of the step at column 16h + c of the panel.
                // Rows outer, so that the panel's 32 columns of B (a weight's rows, as
                // transposed) are read a cache line at a time.
                d.par_chunks_mut(steps * 1024)
                    .enumerate()
                    .for_each(|(p, panel)| {
                        for row in 0..k {
                            let (q, r, e) = (row / AMX_K, (row % AMX_K) / 2, row % 2);
                            for col in p * AMX_NR..n.min((p + 1) * AMX_NR) {
                                let (h, c) = ((col % AMX_NR) / 16, col % 16);
                                panel[(q * 2 + h) * 512 + r * 32 + c * 2 + e] = bf16(at(row, col));
                            }
                        }
                    });
                Data::Bf16(d)
            }
            Layout::F32(kernel) => {
                let mut d = super::zeroed(n.div_ceil(kernel.nr()) * k * kernel.nr());
                f32_panels(b, kernel.nr(), &mut d, Threads::All);
                Data::F32(kernel, d)
            }
            Layout::Plain => {
                let mut d = super::zeroed(k * n);
                for (i, row) in d.chunks_exact_mut(n.max(1)).enumerate().take(k) {
                    for (j, v) in row.iter_mut().enumerate() {
                        *v = at(i, j);
                    }
                }
                Data::Plain(d)
            }
        };
        Self { k, n, data }
    }

    pub fn n(&self) -> usize {
        self.n
    }
}

fn values(v: &Values) -> &[f32] {
    (**v).as_ref()
}

/// Writes `b` (`k x n`) into `d` as the f32 kernels' panels: per `nr` columns, `k` steps of `nr`
/// values, the columns past `n` zero.
fn f32_panels(b: MatRef<'_>, nr: usize, d: &mut [f32], threads: Threads) {
    let (k, n) = (b.rows, b.cols);
    if k == 0 {
        return;
    }
    let at = |i: usize, j: usize| b.data[i * b.rs + j * b.cs];
    let fill = |(p, panel): (usize, &mut [f32])| {
        let cols = nr.min(n - p * nr);
        // A layer's weight (or, per product, the activations) is B transposed: each panel is a
        // transpose of `cols` contiguous rows. The f32 kernels run only where AVX2 does.
        #[cfg(target_arch = "x86_64")]
        if b.rs == 1 && std::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is present; the view (checked when built) holds `cols` columns of `k`
            // values from column `p * nr` on, each contiguous at stride `cs`, and the panel `k`
            // steps of `nr >= cols`.
            unsafe {
                avx2::transpose(
                    b.data[p * nr * b.cs..].as_ptr(),
                    b.cs,
                    cols,
                    k,
                    panel.as_mut_ptr(),
                    nr,
                );
            }
            if cols < nr {
                for step in panel.chunks_exact_mut(nr) {
                    step[cols..].fill(0.0);
                }
            }
            return;
        }
        for (q, step) in panel.chunks_exact_mut(nr).enumerate() {
            for (j, v) in step[..cols].iter_mut().enumerate() {
                *v = at(q, p * nr + j);
            }
            step[cols..].fill(0.0);
        }
    };
    match threads {
        Threads::All => d.par_chunks_mut(k * nr).enumerate().for_each(fill),
        Threads::One => d.chunks_mut(k * nr).enumerate().for_each(fill),
    }
}

/// f32 to bf16, rounding to nearest even.
#[inline(always)]
fn bf16(x: f32) -> u16 {
    let b = x.to_bits();
    ((b + 0x7FFF + ((b >> 16) & 1)) >> 16) as u16
}

#[inline(always)]
fn to_bf16_body(src: &[f32], dst: &mut [u16]) {
    for (d, &v) in dst.iter_mut().zip(src) {
        *d = bf16(v);
    }
}

super::multiversion!(
    fn to_bf16(src: &[f32], dst: &mut [u16]) => to_bf16_body
);

/// AMX-BF16 on the CPU (CPUID leaf 7) and tile data granted by the kernel, checked once.
pub fn amx_available() -> bool {
    static AMX: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *AMX.get_or_init(|| {
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        {
            let leaf7 = std::arch::x86_64::__cpuid_count(7, 0);
            let (amx_bf16, amx_tile) = (leaf7.edx & (1 << 22) != 0, leaf7.edx & (1 << 24) != 0);
            const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
            const XFEATURE_XTILEDATA: libc::c_long = 18;
            // SAFETY: a plain syscall with integer arguments; it only changes this process's
            // permitted register state.
            amx_bf16
                && amx_tile
                && unsafe {
                    libc::syscall(
                        libc::SYS_arch_prctl,
                        ARCH_REQ_XCOMP_PERM,
                        XFEATURE_XTILEDATA,
                    )
                } == 0
        }
        #[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
        {
            false
        }
    })
}

/// What is done to each output value after the product: `act(v * scale[j] + bias[j])` for column
/// `j`, each part optional.
#[derive(Clone, Copy, Debug, Default)]
pub struct Epilogue<'a> {
    pub scale: Option<&'a [f32]>,
    pub bias: Option<&'a [f32]>,
    pub act: Activation,
}

impl<'a> Epilogue<'a> {
    /// The product as it is.
    pub const NONE: Epilogue<'static> = Epilogue {
        scale: None,
        bias: None,
        act: Activation::None,
    };

    /// A layer's bias, then `act`.
    pub fn bias(bias: Option<&'a [f32]>, act: Activation) -> Self {
        Self {
            scale: None,
            bias,
            act,
        }
    }

    /// Applies the epilogue to `row`, which holds columns `from..from + row.len()`.
    fn apply(&self, row: &mut [f32], from: usize) {
        if self.scale.is_some() || self.bias.is_some() || self.act != Activation::None {
            let scale = self.scale.map_or(&[][..], |s| &s[from..]);
            let bias = self.bias.map_or(&[][..], |b| &b[from..]);
            epilogue_row(row, scale, bias, self.act);
        }
    }
}

#[inline(always)]
fn epilogue_body(row: &mut [f32], scale: &[f32], bias: &[f32], act: Activation) {
    if !scale.is_empty() {
        for (v, &s) in row.iter_mut().zip(scale) {
            *v *= s;
        }
    }
    if !bias.is_empty() {
        for (v, &b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
    match act {
        Activation::None => {}
        Activation::Gelu => super::gelu_body(row),
        Activation::Relu => super::relu_body(row),
    }
}

super::multiversion!(
    fn epilogue_row(row: &mut [f32], scale: &[f32], bias: &[f32], act: Activation) => epilogue_body
);

/// The output pointer shared by the tasks, each of which writes its own block of `C`.
#[derive(Clone, Copy)]
struct Out(*mut f32);
// SAFETY: tasks write disjoint blocks of rows x columns.
unsafe impl Send for Out {}
unsafe impl Sync for Out {}

impl Out {
    /// The address `offset` values on.
    ///
    /// # Safety
    /// As `pointer::add`: the result must lie inside the output.
    unsafe fn add(self, offset: usize) -> *mut f32 {
        // SAFETY: as the caller guarantees.
        unsafe { self.0.add(offset) }
    }
}

/// `dst = epilogue(lhs * rhs)`, on the calling thread or on all of rayon's.
pub fn matmul_packed(
    dst: MatMut<'_>,
    lhs: MatRef<'_>,
    rhs: &Packed,
    epilogue: Epilogue<'_>,
    threads: Threads,
) {
    assert!(
        lhs.rows == dst.rows && rhs.n == dst.cols && lhs.cols == rhs.k,
        "packed matmul {}x{} * {}x{} into {}x{}",
        lhs.rows,
        lhs.cols,
        rhs.k,
        rhs.n,
        dst.rows,
        dst.cols
    );
    let (m, n, k) = (dst.rows, dst.cols, rhs.k);
    if m == 0 || n == 0 {
        return;
    }
    if let Some(b) = epilogue.bias {
        assert_eq!(b.len(), n, "bias of {} for {n} columns", b.len());
    }
    if let Some(s) = epilogue.scale {
        assert_eq!(s.len(), n, "scale of {} for {n} columns", s.len());
    }
    let (mc, nr) = match rhs.data {
        Data::Plain(ref b) => {
            let rs = dst.rs;
            let out = dst.data.as_mut_ptr();
            super::matmul(dst, lhs, MatRef::rows(b, k, n), threads);
            for i in 0..m {
                // SAFETY: row `i` of the output view, which `matmul` has finished with.
                let row = unsafe { std::slice::from_raw_parts_mut(out.add(i * rs), n) };
                epilogue.apply(row, 0);
            }
            return;
        }
        Data::F32(kernel, _) => (F32_STRIPS * kernel.mr(), kernel.nr()),
        Data::Bf16(_) => (MC_AMX, AMX_NR),
        Data::Rows(ref blocks, ref panels) if m < ROWS_MIN_M => {
            let panels = panels.get_or_init(|| {
                let w = joined(blocks);
                let layout = Layout::F32(F32Kernel::Avx2);
                Box::new(Packed::with_layout(MatRef::rows(&w, n, k).t(), layout))
            });
            return matmul_packed(dst, lhs, panels, epilogue, threads);
        }
        Data::Rows(ref blocks, _) => {
            return matmul_rows(dst, lhs, blocks, k, &epilogue, threads);
        }
    };
    let panels = n.div_ceil(nr);
    let row_blocks = m.div_ceil(mc);
    let workers = match threads {
        Threads::All => rayon::current_num_threads(),
        Threads::One => 1,
    };
    let groups = (4 * workers)
        .div_ceil(row_blocks)
        .max(panels.div_ceil(NC_PANELS))
        .clamp(1, panels);
    let per = panels.div_ceil(groups);
    let tasks: Vec<(usize, usize)> = (0..row_blocks)
        .flat_map(|rb| (0..panels).step_by(per).map(move |p| (rb, p)))
        .collect();
    let out = Out(dst.data.as_mut_ptr());
    let rs = dst.rs;
    let block_rows = |rb: usize| rb * mc..(rb * mc + mc).min(m);
    // When several tasks share a block of rows, its A is packed once for all of them.
    let shared: Option<Vec<APack>> = (per < panels).then(|| {
        (0..row_blocks)
            .into_par_iter()
            .map(|rb| APack::new(lhs, block_rows(rb), k, &rhs.data))
            .collect()
    });
    let task = |&(rb, p0): &(usize, usize)| {
        let rows = block_rows(rb);
        let own;
        let a = match &shared {
            Some(all) => &all[rb],
            None => {
                own = APack::new(lhs, rows.clone(), k, &rhs.data);
                &own
            }
        };
        let panels = p0..(p0 + per).min(panels);
        match (a, &rhs.data) {
            (APack::F32(a), &Data::F32(kernel, ref b)) => block_f32(
                kernel,
                rows,
                panels,
                Some(a),
                lhs,
                b,
                k,
                n,
                out,
                rs,
                &epilogue,
            ),
            (APack::InPlace, &Data::F32(kernel, ref b)) => {
                block_f32(kernel, rows, panels, None, lhs, b, k, n, out, rs, &epilogue)
            }
            (APack::Bf16(a), Data::Bf16(b)) => {
                block_amx(rows, panels, a, b, k, n, out, rs, &epilogue)
            }
            _ => unreachable!("A is packed for the kernel of B"),
        }
    };
    match threads {
        Threads::All => tasks.par_iter().for_each(task),
        Threads::One => tasks.iter().for_each(task),
    }
}

thread_local! {
    /// The panels of A^T for [`matmul_rows`], kept between products so that a long clip's
    /// activations do not fault in fresh pages for each one.
    static PANELS: std::cell::Cell<Vec<f32>> = const { std::cell::Cell::new(Vec::new()) };
}

/// [`matmul_packed`] for a weight kept as its rows: `C^T = W A^T` on the AVX2 kernel, W read in
/// place as its A and A^T packed once into panels as its B. Each task takes a block of W's rows
/// (inside one of its blocks) and a group of panels, computes that tile of `C^T` in a buffer of its
/// own and writes it into `C` transposed, with the epilogue.
fn matmul_rows(
    dst: MatMut<'_>,
    lhs: MatRef<'_>,
    blocks: &[RowBlock],
    k: usize,
    epilogue: &Epilogue<'_>,
    threads: Threads,
) {
    let kernel = F32Kernel::Avx2;
    let (mr, nr) = (kernel.mr(), kernel.nr());
    let (m, n) = (dst.rows, dst.cols);
    let panels = m.div_ceil(nr);
    let workers = match threads {
        Threads::All => rayon::current_num_threads(),
        Threads::One => 1,
    };
    // A^T is read once per block of W's rows: no more blocks than give each thread about 16
    // tasks to balance, so that a long clip's A^T (larger than the L3 at 60 s) is not streamed
    // from memory once per 48 rows.
    let min_groups = panels.div_ceil(NC_PANELS);
    let mc = n
        .div_ceil((16 * workers).div_ceil(min_groups))
        .next_multiple_of(mr);
    // The panels live as long as the product; the tasks run inside.
    with_buffer(&PANELS, panels * k * nr, |at| {
        f32_panels(lhs.t(), nr, at, threads);
        // (block, first row in it, first column of C, rows)
        let mut strips = Vec::new();
        let mut col = 0;
        for (i, &(_, rows)) in blocks.iter().enumerate() {
            for r in (0..rows).step_by(mc) {
                strips.push((i, r, col + r, mc.min(rows - r)));
            }
            col += rows;
        }
        let groups = (16 * workers)
            .div_ceil(strips.len().max(1))
            .max(min_groups)
            .clamp(1, panels);
        let per = panels.div_ceil(groups);
        let tasks: Vec<_> = strips
            .iter()
            .flat_map(|&s| (0..panels).step_by(per).map(move |p| (s, p)))
            .collect();
        let out = Out(dst.data.as_mut_ptr());
        let rs = dst.rs;
        let task = |&((block, r, c, h), p0): &((usize, usize, usize, usize), usize)| {
            let p1 = (p0 + per).min(panels);
            let width = (p1 - p0) * nr;
            let frames = width.min(m - p0 * nr);
            let w = &values(&blocks[block].0)[r * k..(r + h) * k];
            // The kernels overwrite the tile before they add to it: it needs no zeroing.
            with_buffer(&SCRATCH, h * width, |ct| {
                block_f32(
                    kernel,
                    0..h,
                    0..p1 - p0,
                    None,
                    MatRef::rows(w, h, k),
                    &at[p0 * k * nr..p1 * k * nr],
                    k,
                    m - p0 * nr,
                    Out(ct.as_mut_ptr()),
                    width,
                    &Epilogue::NONE,
                );
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `ct` holds `h` rows of `width >= frames` values; rows `p0 * nr ..`
                // `p0 * nr + frames` <= m and columns `c .. c + h` <= n lie inside the output
                // view, in this task's block, which no other task touches. Rows in place exist
                // only where AVX2 runs.
                unsafe {
                    avx2::transpose(ct.as_ptr(), width, h, frames, out.add(p0 * nr * rs + c), rs);
                }
                #[cfg(not(target_arch = "x86_64"))]
                unreachable!("weights stay in rows only on x86-64");
                for f in p0 * nr..p0 * nr + frames {
                    // SAFETY: as above, row `f` of this task's block.
                    let row = unsafe { std::slice::from_raw_parts_mut(out.add(f * rs + c), h) };
                    epilogue.apply(row, c);
                }
            });
        };
        match threads {
            Threads::All => tasks.par_iter().for_each(task),
            Threads::One => tasks.iter().for_each(task),
        }
    });
}

/// A block of rows of A in the order its kernel reads them.
enum APack {
    /// Per `KC` block of depth, strips of the kernel's rows (the last one shorter), each strip `kc`
    /// steps of its rows' values.
    F32(Vec<f32>),
    /// Rows padded with zeros to whole 32-row tiles, each `k` rounded up to 32, in bf16.
    Bf16(Vec<u16>),
    /// Nothing: the kernel reads A's rows where they are.
    InPlace,
}

impl APack {
    fn new(lhs: MatRef<'_>, rows: std::ops::Range<usize>, k: usize, b: &Data) -> Self {
        let row = |r: usize| &lhs.data[r * lhs.rs..];
        match b {
            // In place, a conv's overlapping windows are not copied `k / rs` times (128 for the
            // positional conv: there about 1.5x faster); distinct rows run as fast either way.
            &Data::F32(kernel, _) if kernel.reads_rows() && lhs.cs == 1 => APack::InPlace,
            &Data::F32(kernel, _) => {
                let mr = kernel.mr();
                let at = |i: usize, p: usize| lhs.data[i * lhs.rs + p * lhs.cs];
                // Written in order, so the buffer needs no zeroing first.
                let mut a = Vec::with_capacity(rows.len() * k);
                for k0 in (0..k).step_by(KC) {
                    for r in rows.clone().step_by(mr) {
                        let strip = r..(r + mr).min(rows.end);
                        for p in k0..(k0 + KC).min(k) {
                            a.extend(strip.clone().map(|i| at(i, p)));
                        }
                    }
                }
                APack::F32(a)
            }
            Data::Bf16(_) => {
                let kpad = k.div_ceil(AMX_K) * AMX_K;
                let mut a = vec![0u16; rows.len().div_ceil(32) * 32 * kpad];
                for (dst, r) in a.chunks_exact_mut(kpad).zip(rows) {
                    let src = row(r);
                    if lhs.cs == 1 {
                        to_bf16(&src[..k], &mut dst[..k]);
                    } else {
                        for (p, d) in dst[..k].iter_mut().enumerate() {
                            *d = bf16(src[p * lhs.cs]);
                        }
                    }
                }
                APack::Bf16(a)
            }
            Data::Plain(_) => unreachable!("plain weights use the gemm crate"),
            Data::Rows(..) => unreachable!("weights in rows take matmul_rows"),
        }
    }
}

/// Writes a `rows x nr` tile (row stride `nr`) into `C` at `(r, p * nr)`, keeping the columns
/// below `n`; adds to what is there unless `overwrite`, then applies `last`, the epilogue, after
/// the last block of depth.
#[allow(clippy::too_many_arguments)]
fn store_tile(
    tile: &[f32],
    nr: usize,
    rows: usize,
    r: usize,
    p: usize,
    n: usize,
    out: Out,
    rs: usize,
    overwrite: bool,
    last: Option<&Epilogue<'_>>,
) {
    let cols = nr.min(n - p * nr);
    for i in 0..rows {
        // SAFETY: row `r + i` < m and columns `p * nr .. p * nr + cols` <= n lie inside the output
        // view, in this task's block, which no other task touches.
        let dst = unsafe { std::slice::from_raw_parts_mut(out.0.add((r + i) * rs + p * nr), cols) };
        let src = &tile[i * nr..i * nr + cols];
        if overwrite {
            dst.copy_from_slice(src);
        } else {
            for (d, s) in dst.iter_mut().zip(src) {
                *d += s;
            }
        }
        if let Some(e) = last {
            e.apply(dst, p * nr);
        }
    }
}

/// One task's block of `C`: `rows` x the columns of `panels`, over all of `k`, A from `packed`
/// (its [`APack::F32`]) or else from `lhs` in place. Whole tiles go straight into `C`; a last,
/// narrower panel goes through a tile. The epilogue runs on each strip of rows once its last
/// block of depth is stored, while the strip is in L1.
#[allow(clippy::too_many_arguments)]
fn block_f32(
    kernel: F32Kernel,
    rows: std::ops::Range<usize>,
    panels: std::ops::Range<usize>,
    packed: Option<&[f32]>,
    lhs: MatRef<'_>,
    b: &[f32],
    k: usize,
    n: usize,
    out: Out,
    rs: usize,
    epilogue: &Epilogue<'_>,
) {
    let (mr, nr) = (kernel.mr(), kernel.nr());
    let cols = panels.start * nr..n.min(panels.end * nr);
    let mut tile = [0f32; TILE];
    for k0 in (0..k).step_by(KC) {
        let kc = KC.min(k - k0);
        let mut off = rows.len() * k0;
        for r in rows.clone().step_by(mr) {
            let h = mr.min(rows.end - r);
            // This strip's rows of A, and the strides of its rows and its depth.
            let a = match packed {
                Some(a) => A {
                    data: &a[off..off + h * kc],
                    rs: 1,
                    cs: h,
                },
                None => A {
                    data: &lhs.data[r * lhs.rs + k0..],
                    rs: lhs.rs,
                    cs: 1,
                },
            };
            for p in panels.clone() {
                let panel = |p: usize| &b[(p * k + k0) * nr..(p * k + k0 + kc) * nr];
                // The first strip meets each panel straight from memory: it fetches the next one
                // into L2 as it goes.
                let next = if r == rows.start && p + 1 < panels.end {
                    panel(p + 1)
                } else {
                    &[]
                };
                if (p + 1) * nr <= n {
                    // SAFETY: rows `r .. r + h` < m and columns `p * nr ..` `(p + 1) * nr` <= n
                    // lie inside the output view, in this task's block, which no other task
                    // touches.
                    unsafe {
                        kernel_f32(
                            kernel,
                            a,
                            panel(p),
                            next,
                            h,
                            kc,
                            out.0.add(r * rs + p * nr),
                            rs,
                            k0 > 0,
                        );
                    }
                } else {
                    // SAFETY: the tile holds `h x nr` values at row stride `nr`.
                    unsafe {
                        kernel_f32(
                            kernel,
                            a,
                            panel(p),
                            next,
                            h,
                            kc,
                            tile.as_mut_ptr(),
                            nr,
                            false,
                        );
                    }
                    store_tile(&tile, nr, h, r, p, n, out, rs, k0 == 0, None);
                }
            }
            if k0 + kc == k {
                for i in r..r + h {
                    // SAFETY: row `i` of this task's block, which the kernels above have finished.
                    let row = unsafe {
                        std::slice::from_raw_parts_mut(out.0.add(i * rs + cols.start), cols.len())
                    };
                    epilogue.apply(row, cols.start);
                }
            }
            off += h * kc;
        }
    }
}

/// A strip of A for the kernel: value `(i, p)` at `data[i * rs + p * cs]`.
#[derive(Clone, Copy)]
struct A<'a> {
    data: &'a [f32],
    rs: usize,
    cs: usize,
}

/// `c[i][j] (+)= sum_p a(i, p) * b[p * nr + j]` for `i < h <= mr`, `j < nr` (row stride `ldc`),
/// added to what `c` holds if `accumulate`; prefetches `next` (empty, or a panel of the same
/// extent as `b`) into L2. AVX-512 reads only packed strips (`rs == 1`, `cs == h`).
///
/// # Safety
/// `c` must be valid for writes (and reads, if `accumulate`) of `h` rows of `nr` values at row
/// stride `ldc`, and no one else may access them meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn kernel_f32(
    kernel: F32Kernel,
    a: A<'_>,
    b: &[f32],
    next: &[f32],
    h: usize,
    kc: usize,
    c: *mut f32,
    ldc: usize,
    accumulate: bool,
) {
    let nr = kernel.nr();
    assert!(kc > 0 && b.len() >= kc * nr && (1..=kernel.mr()).contains(&h));
    assert!(a.data.len() > (h - 1) * a.rs + (kc - 1) * a.cs);
    assert!(kernel.reads_rows() || (a.rs == 1 && a.cs == h));
    assert!(next.is_empty() || next.len() >= kc * nr);
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: f32 panels for `kernel` are packed only where it is available (asserted in
        // `Packed::with_layout`); the slices hold the values of A and the `kc * nr` of B the kernel reads
        // (checked above) and the caller vouches for `c`.
        unsafe {
            let (rs, cs) = (a.rs, a.cs);
            let (a, b) = (a.data.as_ptr(), b.as_ptr());
            // Prefetching an address is harmless even where nothing is mapped; an empty `next`
            // prefetches `b` itself, already on its way.
            let nx = if next.is_empty() { b } else { next.as_ptr() };
            let acc = accumulate;
            match (kernel, h) {
                (F32Kernel::Avx512, 12) => avx512::kernel::<12>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx512, 11) => avx512::kernel::<11>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx512, 10) => avx512::kernel::<10>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx512, 9) => avx512::kernel::<9>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx512, 8) => avx512::kernel::<8>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx512, 7) => avx512::kernel::<7>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx512, 6) => avx512::kernel::<6>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx512, 5) => avx512::kernel::<5>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx512, 4) => avx512::kernel::<4>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx512, 3) => avx512::kernel::<3>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx512, 2) => avx512::kernel::<2>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx512, _) => avx512::kernel::<1>(a, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx2, 6) => avx2::kernel::<6>(a, rs, cs, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx2, 5) => avx2::kernel::<5>(a, rs, cs, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx2, 4) => avx2::kernel::<4>(a, rs, cs, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx2, 3) => avx2::kernel::<3>(a, rs, cs, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx2, 2) => avx2::kernel::<2>(a, rs, cs, b, nx, kc, c, ldc, acc),
                (F32Kernel::Avx2, _) => avx2::kernel::<1>(a, rs, cs, b, nx, kc, c, ldc, acc),
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    unreachable!("f32 panels are packed only on x86-64");
}

#[allow(clippy::too_many_arguments)]
fn block_amx(
    rows: std::ops::Range<usize>,
    panels: std::ops::Range<usize>,
    a: &[u16],
    b: &[u16],
    k: usize,
    n: usize,
    out: Out,
    rs: usize,
    epilogue: &Epilogue<'_>,
) {
    let steps = k.div_ceil(AMX_K);
    let kpad = steps * AMX_K;
    let strips = rows.len().div_ceil(32);
    assert!(a.len() >= strips * 32 * kpad);
    let mut tile = [0f32; 32 * AMX_NR];
    #[cfg(target_arch = "x86_64")]
    // SAFETY: bf16 panels exist only when `amx_available` granted the tiles; every tile load
    // reads inside `a` (strips x 32 rows x kpad, checked above) and inside the panel's `steps` x
    // 2 KB of `b`; stores write the 32 x 32 `tile`.
    unsafe {
        amx::configure();
        for p in panels {
            let bp = b[p * steps * 1024..(p + 1) * steps * 1024].as_ptr();
            for s in 0..strips {
                let r = rows.start + s * 32;
                amx::kernel(
                    a[s * 32 * kpad..].as_ptr(),
                    kpad * 2,
                    bp,
                    steps,
                    tile.as_mut_ptr(),
                );
                // The tile is 32 rows of two 16-column halves side by side: row stride AMX_NR.
                let rows = 32.min(rows.end - r);
                store_tile(&tile, AMX_NR, rows, r, p, n, out, rs, true, Some(epilogue));
            }
        }
        amx::release();
    }
    #[cfg(not(target_arch = "x86_64"))]
    unreachable!("bf16 panels are packed only with AMX");
}

/// `step(p)` for `p < kc`, unrolled by four: about 8% faster here than the plain loop.
#[inline(always)]
fn steps(kc: usize, mut step: impl FnMut(usize)) {
    let mut p = 0;
    while p + 4 <= kc {
        step(p);
        step(p + 1);
        step(p + 2);
        step(p + 3);
        p += 4;
    }
    while p < kc {
        step(p);
        p += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The product in f64, and `sum_p |a_ip b_pj|`, the scale of any rounding error.
    fn reference(a: &[f32], b: &[f32], m: usize, n: usize, k: usize) -> (Vec<f64>, Vec<f64>) {
        let mut c = vec![0f64; m * n];
        let mut scale = vec![0f64; m * n];
        for i in 0..m {
            for p in 0..k {
                for j in 0..n {
                    let v = f64::from(a[i * k + p]) * f64::from(b[p * n + j]);
                    c[i * n + j] += v;
                    scale[i * n + j] += v.abs();
                }
            }
        }
        (c, scale)
    }

    /// `relative` bounds the error as a fraction of `sum |a b|`. The epilogue (scale 2 - j/n,
    /// bias j/n, then ReLU) checks that each column gets its own.
    fn check(m: usize, n: usize, k: usize, layout: Layout, relative: f64) {
        let a: Vec<f32> = (0..m * k)
            .map(|i| ((i * 37 % 101) as f32) / 50.3 - 1.0)
            .collect();
        let b: Vec<f32> = (0..k * n)
            .map(|i| ((i * 53 % 97) as f32) / 48.7 - 1.0)
            .collect();
        // B two ways: its rows, and the transpose of its column-major copy (a layer's weight).
        let b_columns: Vec<f32> = (0..k * n).map(|i| b[(i % k) * n + i / k]).collect();
        let mut packings = vec![
            ("rows", Packed::with_layout(MatRef::rows(&b, k, n), layout)),
            (
                "transposed",
                Packed::with_layout(MatRef::new(&b_columns, n, k, k, 1).t(), layout),
            ),
        ];
        if layout == Layout::F32(F32Kernel::Avx2) {
            // The weight's rows read in place, whole and as two blocks (as q, k and v side by side).
            let block = |rows: std::ops::Range<usize>| -> RowBlock {
                (
                    Arc::new(b_columns[rows.start * k..rows.end * k].to_vec()),
                    rows.len(),
                )
            };
            let in_place = |blocks: Vec<RowBlock>| Packed {
                k,
                n,
                data: Data::Rows(blocks, std::sync::OnceLock::new()),
            };
            packings.push(("rows in place", in_place(vec![block(0..n)])));
            let cut = n / 3;
            packings.push((
                "rows in place, two blocks",
                in_place(vec![block(0..cut), block(cut..n)]),
            ));
        }
        let (want, scale) = reference(&a, &b, m, n, k);
        let col_scale: Vec<f32> = (0..n).map(|j| 2.0 - j as f32 / n as f32).collect();
        let col_bias: Vec<f32> = (0..n).map(|j| j as f32 / n as f32).collect();
        let epilogue = Epilogue {
            scale: Some(&col_scale),
            bias: Some(&col_bias),
            act: Activation::Relu,
        };
        // A three ways: its rows, its rows with a gap after each (as a conv's overlapping
        // windows are read), and the transpose of a column-major copy (read through APack).
        let gap = 3;
        let mut gapped = vec![f32::NAN; m * (k + gap)];
        for (dst, src) in gapped
            .chunks_exact_mut(k + gap)
            .zip(a.chunks_exact(k.max(1)))
        {
            dst[..k].copy_from_slice(src);
        }
        let columns: Vec<f32> = (0..m * k).map(|i| a[(i % m) * k + i / m]).collect();
        let views = [
            MatRef::rows(&a, m, k),
            MatRef::new(&gapped, m, k, k + gap, 1),
            MatRef::new(&columns, k, m, m, 1).t(),
        ];
        for ((lhs, threads), (b_as, packed)) in views
            .into_iter()
            .flat_map(|v| [(v, Threads::All), (v, Threads::One)])
            .flat_map(|v| packings.iter().map(move |p| (v, p)))
        {
            // Garbage in the output checks that nothing is added to what was there.
            let mut c = vec![f32::NAN; m * n];
            matmul_packed(MatMut::rows(&mut c, m, n), lhs, packed, epilogue, threads);
            for (i, ((&c, &w), &s)) in c.iter().zip(&want).zip(&scale).enumerate() {
                let j = i % n;
                let expected = (w * f64::from(col_scale[j]) + f64::from(col_bias[j])).max(0.0);
                let err = (f64::from(c) - expected).abs();
                assert!(
                    err <= 2.0 * relative * (s + 1.0),
                    "{layout:?} {threads:?} A strides {} x {}, B as {b_as}, {m}x{n}x{k} at {i}: {c} vs {expected}, error {err}",
                    lhs.rs,
                    lhs.cs
                );
            }
        }
    }

    /// Every f32 layout this CPU runs: the `gemm` crate's always, then each kernel it has.
    fn f32_layouts() -> Vec<Layout> {
        let kernels = [F32Kernel::Avx512, F32Kernel::Avx2];
        for k in kernels.iter().filter(|k| !k.available()) {
            eprintln!("{k:?} is not on this CPU: not checked");
        }
        std::iter::once(Layout::Plain)
            .chain(
                kernels
                    .into_iter()
                    .filter(|k| k.available())
                    .map(Layout::F32),
            )
            .collect()
    }

    #[test]
    fn f32_matches_f64_reference_on_ragged_sizes() {
        for layout in f32_layouts() {
            for &(m, n, k) in &[
                (1, 1, 1),
                (13, 33, 7),
                (60, 70, 300),
                (97, 64, 513),
                (200, 5, 40),
                // More panels than one task takes: of B, and of A^T when W is read in place.
                (30, 600, 40),
                (600, 30, 40),
                (300, 100, 700),
            ] {
                check(m, n, k, layout, 4.0 * k as f64 * f64::from(f32::EPSILON));
            }
        }
    }

    #[test]
    fn f32_layout_follows_the_cpu() {
        let p = Packed::new(MatRef::rows(&[1.0; 6], 2, 3), Precision::F32).unwrap();
        let want = F32Kernel::detect().map_or(Layout::Plain, Layout::F32);
        let got = match p.data {
            Data::Plain(_) => Layout::Plain,
            Data::F32(kernel, _) => Layout::F32(kernel),
            Data::Bf16(_) => Layout::Bf16,
            Data::Rows(..) => Layout::F32(F32Kernel::Avx2),
        };
        assert_eq!(got, want);
    }

    #[test]
    fn bf16_is_within_bf16_rounding_of_f64_reference() {
        if !amx_available() {
            let e = Packed::new(MatRef::rows(&[1.0], 1, 1), Precision::Bf16).unwrap_err();
            assert!(e.contains("AMX"), "{e}");
            eprintln!("skipped: {e}");
            return;
        }
        // Each operand rounded to 8 significant bits: a product is off by at most 2^-8 of itself.
        for &(m, n, k) in &[(1, 1, 1), (13, 33, 7), (70, 70, 100), (33, 64, 65)] {
            check(m, n, k, Layout::Bf16, 2f64.powi(-8) + 1e-5);
        }
    }
}
