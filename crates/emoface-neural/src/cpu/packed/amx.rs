//! The bf16 kernel on Intel AMX tiles: 32 x 32 per call in four accumulator tiles.

use std::arch::asm;

/// The tile configuration: palette 1, tiles 0-7 all 16 rows x 64 bytes.
#[repr(C, align(64))]
struct Config([u8; 64]);

const CONFIG: Config = {
    let mut c = [0u8; 64];
    c[0] = 1;
    let mut t = 0;
    while t < 8 {
        c[16 + 2 * t] = 64;
        c[48 + t] = 16;
        t += 1;
    }
    Config(c)
};

/// Load the tile configuration on this thread.
pub unsafe fn configure() {
    // SAFETY: AMX is granted (checked by the caller); the config is a valid palette-1 layout.
    unsafe { asm!("ldtilecfg [{0}]", in(reg) CONFIG.0.as_ptr(), options(nostack)) };
}

pub unsafe fn release() {
    // SAFETY: drops the tile state configured by `configure`.
    unsafe { asm!("tilerelease", options(nostack, nomem)) };
}

/// `C (32 x 32 f32, row stride 32) = A (32 rows of `steps * 32` bf16, row stride `lda`
/// bytes) * B (per step: two 1 KB tiles of 16 pair-rows x 16 columns)`.
pub unsafe fn kernel(a: *const u16, lda: usize, b: *const u16, steps: usize, c: *mut f32) {
    // SAFETY: the caller guarantees the extents named in the doc comment.
    unsafe {
        asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            options(nostack, nomem)
        );
        for q in 0..steps {
            let a0 = (a as *const u8).add(q * 64);
            let a1 = a0.add(16 * lda);
            let b0 = (b as *const u8).add(q * 2048);
            let b1 = b0.add(1024);
            asm!(
                "tileloadd tmm4, [{a0} + {lda}*1]",
                "tileloadd tmm5, [{a1} + {lda}*1]",
                "tileloadd tmm6, [{b0} + {s64}*1]",
                "tileloadd tmm7, [{b1} + {s64}*1]",
                "tdpbf16ps tmm0, tmm4, tmm6",
                "tdpbf16ps tmm1, tmm4, tmm7",
                "tdpbf16ps tmm2, tmm5, tmm6",
                "tdpbf16ps tmm3, tmm5, tmm7",
                a0 = in(reg) a0,
                a1 = in(reg) a1,
                b0 = in(reg) b0,
                b1 = in(reg) b1,
                lda = in(reg) lda,
                s64 = in(reg) 64usize,
                options(nostack, readonly)
            );
        }
        let c1 = (c as *mut u8).add(64);
        let c2 = (c as *mut u8).add(16 * 128);
        let c3 = c2.add(64);
        asm!(
            "tilestored [{c0} + {s}*1], tmm0",
            "tilestored [{c1} + {s}*1], tmm1",
            "tilestored [{c2} + {s}*1], tmm2",
            "tilestored [{c3} + {s}*1], tmm3",
            c0 = in(reg) c,
            c1 = in(reg) c1,
            c2 = in(reg) c2,
            c3 = in(reg) c3,
            s = in(reg) 128usize,
            options(nostack)
        );
    }
}
