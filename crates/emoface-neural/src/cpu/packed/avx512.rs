//! The f32 micro-kernel on AVX-512: 12 rows of packed A times a panel of 32 columns.

use std::arch::x86_64::*;

const NR: usize = super::F32Kernel::Avx512.nr();

/// `R` rows of packed A times one `kc x NR` panel, into (or, if `accumulate`, added to) `c`
/// at row stride `ldc`.
#[target_feature(enable = "avx512f")]
pub unsafe fn kernel<const R: usize>(
    a: *const f32,
    b: *const f32,
    next: *const f32,
    kc: usize,
    c: *mut f32,
    ldc: usize,
    accumulate: bool,
) {
    // SAFETY: the caller guarantees `a` holds `kc * R`, `b` and `next` `kc * NR` values and
    // `c` `R` rows of `NR` at stride `ldc`.
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        let step = |acc: &mut [[__m512; 2]; R], p: usize| {
            _mm_prefetch::<_MM_HINT_T1>(next.add(p * NR) as *const i8);
            _mm_prefetch::<_MM_HINT_T1>(next.add(p * NR + 16) as *const i8);
            let b0 = _mm512_loadu_ps(b.add(p * NR));
            let b1 = _mm512_loadu_ps(b.add(p * NR + 16));
            for (r, acc) in acc.iter_mut().enumerate() {
                let av = _mm512_set1_ps(*a.add(p * R + r));
                acc[0] = _mm512_fmadd_ps(av, b0, acc[0]);
                acc[1] = _mm512_fmadd_ps(av, b1, acc[1]);
            }
        };
        super::steps(kc, |p| step(&mut acc, p));
        for (r, acc) in acc.iter_mut().enumerate() {
            let row = c.add(r * ldc);
            if accumulate {
                acc[0] = _mm512_add_ps(_mm512_loadu_ps(row), acc[0]);
                acc[1] = _mm512_add_ps(_mm512_loadu_ps(row.add(16)), acc[1]);
            }
            _mm512_storeu_ps(row, acc[0]);
            _mm512_storeu_ps(row.add(16), acc[1]);
        }
    }
}
