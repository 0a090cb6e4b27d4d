//! The f32 micro-kernel on AVX2 + FMA (6 rows of A, read where they lie, times a panel of 16
//! columns) and the 8 x 8 register transpose of the rows-in-place path.

use std::arch::x86_64::*;

const NR: usize = super::F32Kernel::Avx2.nr();

/// `dst[f * ldd + i] = src[i * lds + f]` for `i < h`, `f < w` (a tile of `C^T` into `C`, rows
/// into panels), in blocks of 8 x 8 transposed in registers: copied a value at a time, the
/// transposes cost 5-10% of the products.
///
/// # Safety
/// `src` must hold `h` rows of `w` values at stride `lds`, and `dst` `w` rows of `h` at stride
/// `ldd`, not read or written by anyone else meanwhile.
#[target_feature(enable = "avx2")]
pub unsafe fn transpose(
    src: *const f32,
    lds: usize,
    h: usize,
    w: usize,
    dst: *mut f32,
    ldd: usize,
) {
    // SAFETY: every load and store is inside the rows the caller vouches for.
    unsafe {
        let (h8, w8) = (h / 8 * 8, w / 8 * 8);
        for i0 in (0..h8).step_by(8) {
            for f0 in (0..w8).step_by(8) {
                let r: [__m256; 8] =
                    std::array::from_fn(|r| _mm256_loadu_ps(src.add((i0 + r) * lds + f0)));
                let t0 = _mm256_unpacklo_ps(r[0], r[1]);
                let t1 = _mm256_unpackhi_ps(r[0], r[1]);
                let t2 = _mm256_unpacklo_ps(r[2], r[3]);
                let t3 = _mm256_unpackhi_ps(r[2], r[3]);
                let t4 = _mm256_unpacklo_ps(r[4], r[5]);
                let t5 = _mm256_unpackhi_ps(r[4], r[5]);
                let t6 = _mm256_unpacklo_ps(r[6], r[7]);
                let t7 = _mm256_unpackhi_ps(r[6], r[7]);
                // Columns 0-3 of rows 0-3 (low lanes) and 4-7 (high lanes), then rows 4-7.
                let s0 = _mm256_shuffle_ps::<0x44>(t0, t2);
                let s1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
                let s2 = _mm256_shuffle_ps::<0x44>(t1, t3);
                let s3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
                let s4 = _mm256_shuffle_ps::<0x44>(t4, t6);
                let s5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
                let s6 = _mm256_shuffle_ps::<0x44>(t5, t7);
                let s7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
                let columns = [
                    _mm256_permute2f128_ps::<0x20>(s0, s4),
                    _mm256_permute2f128_ps::<0x20>(s1, s5),
                    _mm256_permute2f128_ps::<0x20>(s2, s6),
                    _mm256_permute2f128_ps::<0x20>(s3, s7),
                    _mm256_permute2f128_ps::<0x31>(s0, s4),
                    _mm256_permute2f128_ps::<0x31>(s1, s5),
                    _mm256_permute2f128_ps::<0x31>(s2, s6),
                    _mm256_permute2f128_ps::<0x31>(s3, s7),
                ];
                for (f, v) in columns.into_iter().enumerate() {
                    _mm256_storeu_ps(dst.add((f0 + f) * ldd + i0), v);
                }
            }
        }
        for i in 0..h {
            for f in if i < h8 { w8 } else { 0 }..w {
                *dst.add(f * ldd + i) = *src.add(i * lds + f);
            }
        }
    }
}

/// `R` rows of A (value `(i, p)` at `a[i * rs + p * cs]`) times one `kc x NR` panel, into
/// (or, if `accumulate`, added to) `c` at row stride `ldc`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn kernel<const R: usize>(
    a: *const f32,
    rs: usize,
    cs: usize,
    b: *const f32,
    next: *const f32,
    kc: usize,
    c: *mut f32,
    ldc: usize,
    accumulate: bool,
) {
    // SAFETY: the caller guarantees `a` holds the `R x kc` values at those strides, `b` and
    // `next` `kc * NR` values and `c` `R` rows of `NR` at stride `ldc`.
    unsafe {
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        let step = |acc: &mut [[__m256; 2]; R], p: usize| {
            // One step of a panel is one cache line.
            _mm_prefetch::<_MM_HINT_T1>(next.add(p * NR) as *const i8);
            let b0 = _mm256_loadu_ps(b.add(p * NR));
            let b1 = _mm256_loadu_ps(b.add(p * NR + 8));
            for (r, acc) in acc.iter_mut().enumerate() {
                let av = _mm256_broadcast_ss(&*a.add(r * rs + p * cs));
                acc[0] = _mm256_fmadd_ps(av, b0, acc[0]);
                acc[1] = _mm256_fmadd_ps(av, b1, acc[1]);
            }
        };
        super::steps(kc, |p| step(&mut acc, p));
        for (r, acc) in acc.iter_mut().enumerate() {
            let row = c.add(r * ldc);
            if accumulate {
                acc[0] = _mm256_add_ps(_mm256_loadu_ps(row), acc[0]);
                acc[1] = _mm256_add_ps(_mm256_loadu_ps(row.add(8)), acc[1]);
            }
            _mm256_storeu_ps(row, acc[0]);
            _mm256_storeu_ps(row.add(8), acc[1]);
        }
    }
}
