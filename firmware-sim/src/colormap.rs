//! The `magma` colour map of every depth image of the project (the `ctadepth` CLI's depth PNGs
//! and the ECU simulation's frame images): inverse depth, near pixels bright and warm, far ones
//! dark.

/// Control points of matplotlib's `magma` colormap (entries 0, 16, 32, ..., 255
/// of its published 256-entry table), evenly spaced over `[0, 1]`. Its
/// lightness (and sum of RGB) rises monotonically from near-black to
/// pale yellow.
pub const MAGMA: [[f32; 3]; 17] = [
    [0.001462, 0.000466, 0.013866],
    [0.039608, 0.031090, 0.133515],
    [0.113094, 0.065492, 0.276784],
    [0.211718, 0.061992, 0.418647],
    [0.316654, 0.071690, 0.485380],
    [0.414709, 0.110431, 0.504662],
    [0.512831, 0.148179, 0.507648],
    [0.613617, 0.181811, 0.498536],
    [0.716387, 0.214982, 0.475290],
    [0.810855, 0.252861, 0.439305],
    [0.899552, 0.314616, 0.391037],
    [0.958464, 0.411324, 0.360014],
    [0.985693, 0.528148, 0.379371],
    [0.995810, 0.646344, 0.441361],
    [0.997019, 0.762398, 0.528821],
    [0.992831, 0.877168, 0.633109],
    [0.987053, 0.991438, 0.749504],
];

/// Where on the colormap the farthest valid pixels land: one step above magma's
/// near-black start, so that far pixels stay distinguishable from the black of
/// invalid ones.
pub const FLOOR: f64 = 1.0 / 16.0;

/// The magma colour at `t` in `[0, 1]` (clamped), by linear interpolation
/// between the control points, as 8-bit RGB.
pub fn magma(t: f64) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (MAGMA.len() - 1) as f64;
    let i = (x.floor() as usize).min(MAGMA.len() - 2);
    let f = (x - i as f64) as f32;
    let (a, b) = (MAGMA[i], MAGMA[i + 1]);
    let mut out = [0u8; 3];
    for c in 0..3 {
        let v = a[c] + (b[c] - a[c]) * f;
        out[c] = (v * 255.0).round().clamp(0.0, 255.0) as u8;
    }
    out
}
