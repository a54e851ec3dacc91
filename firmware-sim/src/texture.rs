//! Procedural textures: lattice value noise, fractal sums, bricks, paving, window grids.
//!
//! All functions are pure functions of their coordinates (metres on the surface) and a seed, so
//! a surface point has the same colour in every frame: features can be matched across frames.

use crate::rng::mix64;
use glam::Vec3;

/// Hash of an integer lattice point and a seed, as 64 bits.
#[inline]
pub fn hash2(x: i64, y: i64, seed: u64) -> u64 {
    mix64((x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ mix64((y as u64) ^ seed.rotate_left(17)))
}

/// Hash of a lattice point in [0, 1).
#[inline]
pub fn hash2f(x: i64, y: i64, seed: u64) -> f32 {
    (hash2(x, y, seed) >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

#[inline]
fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Value noise in [0, 1] with smoothstep interpolation, unit lattice spacing.
pub fn value_noise(x: f64, y: f64, seed: u64) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (xi, yi) = (xf as i64, yf as i64);
    let (tx, ty) = (smooth((x - xf) as f32), smooth((y - yf) as f32));
    let a = hash2f(xi, yi, seed);
    let b = hash2f(xi + 1, yi, seed);
    let c = hash2f(xi, yi + 1, seed);
    let d = hash2f(xi + 1, yi + 1, seed);
    let top = a + (b - a) * tx;
    let bottom = c + (d - c) * tx;
    top + (bottom - top) * ty
}

/// Fractal sum of `octaves` value-noise octaves (lacunarity 2, gain 0.5), normalised to [0, 1].
pub fn fbm(x: f64, y: f64, seed: u64, octaves: u32) -> f32 {
    let (mut sum, mut amp, mut norm, mut freq) = (0.0f32, 1.0f32, 0.0f32, 1.0f64);
    for o in 0..octaves {
        // Rotate each octave a little (and offset it) so the lattices do not line up.
        let (u, v) = (x * freq, y * freq);
        let (ru, rv) = (0.8 * u - 0.6 * v + o as f64 * 17.3, 0.6 * u + 0.8 * v - o as f64 * 9.1);
        sum += amp * value_noise(ru, rv, seed.wrapping_add(o as u64));
        norm += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / norm
}

/// Linear interpolation of colours.
#[inline]
pub fn mix(a: Vec3, b: Vec3, t: f32) -> Vec3 {
    a + (b - a) * t
}

/// A grey of the given level.
#[inline]
pub fn grey(v: f32) -> Vec3 {
    Vec3::splat(v)
}

/// Asphalt: dark grey grain at several scales plus large darker patches (repairs, wear).
pub fn asphalt(x: f64, z: f64, tone: f32, seed: u64) -> Vec3 {
    let grain = value_noise(x * 9.0, z * 9.0, seed ^ 0xA5) - 0.5;
    let fine = fbm(x * 2.3, z * 2.3, seed ^ 0x11, 3) - 0.5;
    let patch = fbm(x * 0.12, z * 0.12, seed ^ 0x77, 3);
    let patch = if patch > 0.62 { -0.05 } else { 0.0 };
    let v = tone + 0.06 * grain + 0.10 * fine + patch;
    Vec3::new(v, v, v * 1.03)
}

/// Brick wall coordinates: `(is_mortar, brick_id_x, brick_id_y)` at `(u, v)` metres, running
/// bond, bricks `bw` x `bh`, mortar joints `m` wide.
pub fn bricks(u: f64, v: f64, bw: f64, bh: f64, m: f64) -> (bool, i64, i64) {
    let row = (v / bh).floor();
    let offset = if (row as i64) & 1 == 0 { 0.0 } else { 0.5 * bw };
    let col = ((u + offset) / bw).floor();
    let fu = (u + offset) - col * bw;
    let fv = v - row * bh;
    (fu < m || fv < m, col as i64, row as i64)
}

/// Square paving slabs of side `s` with joints `m` wide: `(is_joint, id_x, id_y)`.
pub fn slabs(u: f64, v: f64, s: f64, m: f64) -> (bool, i64, i64) {
    let (cu, cv) = ((u / s).floor(), (v / s).floor());
    let (fu, fv) = (u - cu * s, v - cv * s);
    (fu < m || fv < m, cu as i64, cv as i64)
}

/// Colour of a sidewalk's top at `(x, z)`.
pub fn paving(x: f64, z: f64, tone: f32, seed: u64) -> Vec3 {
    let (joint, i, j) = slabs(x, z, 0.5, 0.02);
    if joint {
        return grey(tone * 0.55);
    }
    let slab = (hash2f(i, j, seed) - 0.5) * 0.12;
    let n = (fbm(x * 6.0, z * 6.0, seed ^ 3, 2) - 0.5) * 0.10;
    let stain = fbm(x * 0.4, z * 0.4, seed ^ 9, 2);
    let v = tone + slab + n - if stain > 0.65 { 0.06 } else { 0.0 };
    Vec3::new(v * 1.02, v, v * 0.97)
}

/// Concrete-like surface (kerb faces, poles, building sides).
pub fn concrete(u: f64, v: f64, base: Vec3, seed: u64) -> Vec3 {
    let n = fbm(u * 3.0, v * 3.0, seed, 3) - 0.5;
    let g = value_noise(u * 20.0, v * 20.0, seed ^ 5) - 0.5;
    base * (1.0 + 0.25 * n + 0.08 * g)
}

/// Foliage: clumpy green.
pub fn foliage(u: f64, v: f64, w: f64, base: Vec3, seed: u64) -> Vec3 {
    let a = fbm(u * 2.5 + w, v * 2.5 - w, seed, 4);
    let b = value_noise(u * 11.0, v * 11.0 + w * 3.0, seed ^ 1);
    base * (0.55 + 0.7 * a + 0.25 * (b - 0.5))
}

/// Sky colour seen along the normalised direction `dir` (y down): horizon-to-zenith gradient,
/// a sun glow and fractal clouds. Depends on the direction only (the sky is at infinity).
pub fn sky(dir: glam::DVec3, sun: glam::DVec3, zenith: Vec3, horizon: Vec3, clouds: f32, seed: u64) -> Vec3 {
    let up = (-dir.y).max(0.0) as f32;
    let mut c = mix(horizon, zenith, up.sqrt().min(1.0));
    let s = dir.dot(sun).max(0.0) as f32;
    let glow = s * s * s * s;
    c += Vec3::new(0.35, 0.30, 0.20) * (glow * glow * glow) + Vec3::new(0.10, 0.08, 0.05) * glow;
    if clouds > 0.0 && up > 0.0 {
        let k = 1.0 / (up as f64 + 0.08);
        let (cx, cz) = (dir.x * k * 1.6, dir.z * k * 1.6);
        let d = fbm(cx, cz, seed, 5);
        let cover = ((d - (1.0 - clouds)) * 3.0).clamp(0.0, 1.0);
        let shade = 0.80 + 0.2 * fbm(cx * 2.0 + 5.0, cz * 2.0, seed ^ 2, 2);
        c = mix(c, Vec3::splat(0.93 * shade), cover * (0.4 + 0.6 * up.sqrt()).min(1.0));
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_and_varies() {
        let mut lo = f32::MAX;
        let mut hi = f32::MIN;
        for i in 0..500 {
            let v = fbm(i as f64 * 0.37, i as f64 * 0.11, 5, 4);
            assert!((0.0..=1.0).contains(&v));
            lo = lo.min(v);
            hi = hi.max(v);
        }
        assert!(hi - lo > 0.3);
        assert_eq!(value_noise(3.0, 4.0, 1), hash2f(3, 4, 1));
    }

    #[test]
    fn bricks_have_mortar() {
        let n = 1000;
        let mortar = (0..n)
            .filter(|i| bricks(*i as f64 * 0.0137, *i as f64 * 0.0071, 0.25, 0.08, 0.012).0)
            .count();
        assert!(mortar > 50 && mortar < 500, "{mortar}");
    }
}
