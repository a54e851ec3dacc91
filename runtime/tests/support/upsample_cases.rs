//! The cases of `tests/paths/upsample.rs` (the `convex_upsample_s16` part kernel): the case
//! struct and its strategy, and the checks of every path's parts against the reference's full
//! call, byte for byte, and of the errors of bad calls.

use core::ops::Range;

use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::kernels::reference::attention::{
    build_convex_exp_table, convex_upsample_s16, ConvexUpsampleParams, ConvexUpsampleShape, CONVEX_EXP_LEN,
};
use ctadepth_runtime::kernels::{Buffer, Dim, KernelError};
use proptest::prelude::*;

use super::paths::{buffer_len, check_paths, part_range, refuses};
use super::rng::{codes_strategy, cuts, Codes, Rng};

// ---------------------------------------------------------------------------------------------
// Convex upsampling

#[derive(Debug)]
pub struct ConvexCase {
    pub shape: ConvexUpsampleShape,
    pub table: [u32; CONVEX_EXP_LEN],
    pub mask: Vec<i8>,
    pub inv: Vec<i16>,
    pub cuts: Vec<usize>,
}

pub fn convex_case() -> impl Strategy<Value = ConvexCase> {
    (
        (
            1usize..=6,
            1usize..=6,
            prop_oneof![3 => Just(8usize), 2 => 1usize..=17, 1 => Just(16usize)],
        ),
        (codes_strategy(&[Codes::Few, Codes::Near]), 0u8..4, any::<u64>()),
        cuts(),
    )
        .prop_map(|((h, w, f), (how, kind, seed), cuts)| {
            let mut rng = Rng::new(seed);
            let table = match kind {
                // A real table for a mask scale.
                0 | 1 => build_convex_exp_table(2f64.powf(rng.real(-8.0, 0.0))).unwrap(),
                // Any u32 entries (E[0] > 0), the largest ones included.
                2 => core::array::from_fn(|d| {
                    if d == 0 {
                        rng.int(1, u32::MAX as i64) as u32
                    } else {
                        let any = rng.next() as u32;
                        rng.pick(&[0u32, 1, u32::MAX, any])
                    }
                }),
                _ => [u32::MAX; CONVEX_EXP_LEN],
            };
            let inv = (0..h * w)
                .map(|_| match rng.int(0, 4) {
                    0 => i16::MIN,
                    1 => i16::MAX,
                    _ => rng.next() as i16,
                })
                .collect();
            ConvexCase {
                shape: ConvexUpsampleShape::new(h, w, f),
                table,
                mask: rng.codes8(h * w * 9 * f * f, how),
                inv,
                cuts,
            }
        })
}

/// Every path's parts against the reference's full convex upsampling of `case`.
pub fn check_convex(case: &ConvexCase, paths: &[Kernels]) {
    let s = &case.shape;
    let p = ConvexUpsampleParams { exp_table: &case.table };
    let (rows, row) = (s.factor * s.height, s.factor * s.width);
    let mut full = vec![0i16; rows * row];
    convex_upsample_s16(s, &p, &case.mask, &case.inv, &mut full, &mut []).unwrap();
    check_paths("convex", paths, (rows, row), &[&case.cuts], &full, |k, r, o| {
        (k.table().convex_upsample_s16)(s, &p, &case.mask, &case.inv, r, o, &mut [])
    });
}

// ---------------------------------------------------------------------------------------------
// Errors

/// Every path's convex-upsampling part gives the exact error of a bad call and leaves the output
/// untouched.
pub fn check_convex_errors(paths: &[Kernels]) {
    let cs = ConvexUpsampleShape::new(2, 3, 2);
    let table = build_convex_exp_table(0.1).unwrap();
    let mut zero_table = table;
    zero_table[0] = 0;
    let mask = vec![0i8; 2 * 3 * 36];
    let inv = vec![0i16; 6];
    type ConvexArgs<'a> = (
        ConvexUpsampleShape,
        &'a [u32; CONVEX_EXP_LEN],
        &'a [i8],
        &'a [i16],
        Range<usize>,
        usize,
        KernelError,
    );
    let convex_cases: Vec<ConvexArgs> = vec![
        (
            ConvexUpsampleShape::new(2, 3, 0),
            &table,
            &mask,
            &inv,
            0..0,
            0,
            KernelError::ZeroDimension(Dim::Factor),
        ),
        (
            cs,
            &table,
            &mask[..215],
            &inv,
            0..4,
            24,
            buffer_len(Buffer::Input, 216, 215),
        ),
        (cs, &table, &mask, &inv[..5], 0..4, 24, buffer_len(Buffer::InputB, 6, 5)),
        (cs, &table, &mask, &inv, 3..5, 12, part_range(3, 5, 4)),
        (cs, &table, &mask, &inv, 3..4, 5, buffer_len(Buffer::Output, 6, 5)),
        (cs, &zero_table, &mask, &inv, 3..4, 6, KernelError::InvalidExpTable),
    ];
    for (s, t, m, d, r, n, want) in convex_cases {
        let p = ConvexUpsampleParams { exp_table: t };
        refuses("convex", paths, want, (n, 0x3333i16), |k, o| {
            (k.table().convex_upsample_s16)(&s, &p, m, d, r.clone(), o, &mut [])
        });
    }
}
