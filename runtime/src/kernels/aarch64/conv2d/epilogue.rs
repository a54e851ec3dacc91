//! The requantizing epilogue of the NEON-family convolutions (the direct NEON and dot-product
//! kernels and the NEON Winograd loops): the per-block constants of 16 output channels and their
//! vector requantization to codes (why it is exact: "The epilogue" in [`super`]).

use core::arch::aarch64::*;

use super::{copy_small, LINE};
use crate::kernels::packed::{PACK_KR, PACK_NR};
use crate::kernels::reference::PackedConv2dParams;

/// The per-block constants of 16 output channels (channels past `out_c`: offset 0, `M = 0`).
#[repr(C, align(16))]
#[derive(Clone, Copy)]
pub(crate) struct BlockConsts {
    /// `bias[c] − z_in · Σ_{k<K} w[c][k]` (wrapping).
    pub(crate) offs: [i32; PACK_NR],
    /// Mantissas `M`.
    pub(crate) mant: [i32; PACK_NR],
    /// `srshl` amounts: `31 − t` on the fast path (every channel `t ≥ 32` or `M = 0`), `−t` on
    /// the 64-bit path.
    pub(crate) sh: [i32; PACK_NR],
    /// 1 for the fast path.
    pub(crate) fast: i32,
    _pad: [i32; 3],
}

impl BlockConsts {
    const ZERO: Self = Self {
        offs: [0; PACK_NR],
        mant: [0; PACK_NR],
        sh: [0; PACK_NR],
        fast: 0,
        _pad: [0; 3],
    };

    /// The constants of 16 lanes: lane `j` requantizes channel `ch` of `params` with offset
    /// `off` where `lane(j)` is `Some((ch, off))` (`ch < out_c`), and is unused (offset 0,
    /// `M = 0`) where it is `None`. The fast path is taken when every used lane allows it.
    pub(crate) fn of_lanes(params: &PackedConv2dParams<'_>, lane: impl Fn(usize) -> Option<(usize, i32)>) -> Self {
        let mut c = Self::ZERO;
        let lanes: [Option<(usize, i32)>; PACK_NR] = core::array::from_fn(lane);
        let mut fast = true;
        for (j, l) in lanes.iter().enumerate() {
            if let Some((ch, off)) = *l {
                let m = params.multipliers[ch];
                c.offs[j] = off;
                c.mant[j] = m.mantissa;
                fast &= m.mantissa == 0 || m.shift <= -1;
            }
        }
        for (j, l) in lanes.iter().enumerate() {
            c.sh[j] = match *l {
                Some((ch, _)) => {
                    let m = params.multipliers[ch];
                    let t = 31 - m.shift; // in [1, 62]: `Multiplier::is_valid`, checked
                    if !fast {
                        -t
                    } else if m.mantissa == 0 {
                        0
                    } else {
                        31 - t
                    }
                }
                None if fast => 0,
                None => -1,
            };
        }
        c.fast = fast as i32;
        c
    }
}

/// The constants of block `b` (channels `16b..16b + 16`).
///
/// # Safety
/// NEON; the weights hold `blocks · kq` lines (checked), bias and multipliers `out_c` entries.
#[target_feature(enable = "neon")]
pub(crate) unsafe fn block_consts(
    params: &PackedConv2dParams<'_>,
    out_c: usize,
    k: usize,
    kq: usize,
    b: usize,
) -> BlockConsts {
    // Σ w over the block's lines, per channel: `saddlp` to i16 pairs, `sadalp` into i32.
    let mut sum = [vdupq_n_s32(0); 4];
    // SAFETY: the block's kq lines of 64 bytes are inside the packed weights (checked length).
    let w = unsafe { params.weights.as_ptr().add(b * kq * LINE) };
    for q in 0..kq {
        // SAFETY: line q < kq of the block.
        let l = unsafe { vld1q_s8_x4(w.add(q * LINE)) };
        let mut l = [l.0, l.1, l.2, l.3];
        let rem = k - q * PACK_KR; // taps of this group inside K (≥ 1)
        if rem < PACK_KR {
            // Mask the layout padding taps ≥ K (bytes kr ≥ rem of each 4-byte channel lane).
            let keep: u32 = (1u32 << (8 * rem)) - 1;
            let m = vreinterpretq_s8_u32(vdupq_n_u32(keep));
            for v in &mut l {
                *v = vandq_s8(*v, m);
            }
        }
        for (s, v) in sum.iter_mut().zip(l) {
            *s = vpadalq_s16(*s, vpaddlq_s8(v));
        }
    }
    let mut sums = [0i32; PACK_NR];
    for (j, s) in sum.iter().enumerate() {
        // SAFETY: 4 i32 into sums[4j..4j + 4].
        unsafe { vst1q_s32(sums.as_mut_ptr().add(4 * j), *s) };
    }
    let z = params.input_zero_point;
    let first = b * PACK_NR;
    BlockConsts::of_lanes(params, |j| {
        let ch = first + j;
        (ch < out_c).then(|| (ch, params.bias[ch].wrapping_sub(z.wrapping_mul(sums[j]))))
    })
}

/// The epilogue constants in registers (one tile's worth).
pub(crate) struct Requant {
    mant: [int32x4_t; 4],
    sh: [int32x4_t; 4],
    sh64: [int64x2_t; 8],
    fast: bool,
    z: int16x8_t,
    lo: int8x16_t,
    hi: int8x16_t,
}

impl Requant {
    /// Loads `c` and the output zero point and range.
    #[target_feature(enable = "neon")]
    #[inline]
    pub(crate) fn load(c: &BlockConsts, params: &PackedConv2dParams<'_>) -> Self {
        // SAFETY: the arrays hold 16 i32 each.
        let ld = |a: &[i32; PACK_NR], j: usize| unsafe { vld1q_s32(a.as_ptr().add(4 * j)) };
        let sh = [ld(&c.sh, 0), ld(&c.sh, 1), ld(&c.sh, 2), ld(&c.sh, 3)];
        let fast = c.fast != 0;
        let mut sh64 = [vdupq_n_s64(0); 8];
        if !fast {
            for j in 0..4 {
                sh64[2 * j] = vmovl_s32(vget_low_s32(sh[j]));
                sh64[2 * j + 1] = vmovl_high_s32(sh[j]);
            }
        }
        Self {
            mant: [ld(&c.mant, 0), ld(&c.mant, 1), ld(&c.mant, 2), ld(&c.mant, 3)],
            sh,
            sh64,
            fast,
            z: vdupq_n_s16(params.output_zero_point as i16),
            lo: vdupq_n_s8(params.range.lo as i8),
            hi: vdupq_n_s8(params.range.hi as i8),
        }
    }

    /// Requantizes 16 channel sums (4 registers, channel order) to 16 codes.
    #[target_feature(enable = "neon")]
    #[inline]
    pub(crate) fn apply(&self, acc: [int32x4_t; 4]) -> int8x16_t {
        let mut r = [vdupq_n_s32(0); 4];
        if self.fast {
            for j in 0..4 {
                r[j] = vrshlq_s32(vqdmulhq_s32(acc[j], self.mant[j]), self.sh[j]);
            }
        } else {
            for j in 0..4 {
                let lo = vmull_s32(vget_low_s32(acc[j]), vget_low_s32(self.mant[j]));
                let hi = vmull_high_s32(acc[j], self.mant[j]);
                let lo = vrshlq_s64(lo, self.sh64[2 * j]);
                let hi = vrshlq_s64(hi, self.sh64[2 * j + 1]);
                r[j] = vqmovn_high_s64(vqmovn_s64(lo), hi);
            }
        }
        let h0 = vqaddq_s16(vqmovn_high_s32(vqmovn_s32(r[0]), r[1]), self.z);
        let h1 = vqaddq_s16(vqmovn_high_s32(vqmovn_s32(r[2]), r[3]), self.z);
        let b = vqmovn_high_s16(vqmovn_s16(h0), h1);
        vminq_s8(vmaxq_s8(b, self.lo), self.hi)
    }
}

/// Stores the first `width` (1..=16) codes of `v` at `dst`.
///
/// # Safety
/// NEON; `dst` valid for `width` bytes.
#[target_feature(enable = "neon")]
#[inline]
pub(crate) unsafe fn store_codes(v: int8x16_t, dst: *mut i8, width: usize) {
    if width >= PACK_NR {
        // SAFETY: 16 bytes.
        unsafe { vst1q_s8(dst, v) };
        return;
    }
    let mut tmp = [0i8; PACK_NR];
    // SAFETY: tmp is 16 bytes.
    unsafe { vst1q_s8(tmp.as_mut_ptr(), v) };
    // SAFETY: width < 16 bytes at dst, read from tmp.
    unsafe { copy_small(tmp.as_ptr(), dst, width) };
}
