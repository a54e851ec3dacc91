//! Camera geometry of spec 5.5, shared by the float executor and the integer engine.
//!
//! All of it is f32 with a fixed order of operations and no fused multiply-add, and the
//! trigonometry goes through `libm`, so that the same inputs give the same bits on every target
//! (quantization spec 4). The conventions are DRO's:
//! - a pose is `[t_x, t_y, t_z, r_x, r_y, r_z]` with `R = Rx(r_x) * Ry(r_y) * Rz(r_z)`, and it maps
//!   points of the *reference* camera into the neighbour camera: `X_i = R X + t`;
//! - the feature grid's intrinsics follow the half-pixel rule, pixel centres are at integers;
//! - projected points are normalised as `grid_sample(align_corners = True)` expects.

/// Pinhole intrinsics without skew, in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f32,
    /// Focal length along y.
    pub fy: f32,
    /// Principal point x.
    pub cx: f32,
    /// Principal point y.
    pub cy: f32,
}

impl Intrinsics {
    /// Intrinsics from `[fx, fy, cx, cy]`.
    pub fn from_array(k: [f32; 4]) -> Self {
        Self {
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
        }
    }

    /// `[fx, fy, cx, cy]`.
    pub fn to_array(self) -> [f32; 4] {
        [self.fx, self.fy, self.cx, self.cy]
    }

    /// True when every value is finite and both focal lengths are positive: the back-projection
    /// divides by them, and a negative one would mirror the image, which no trained model saw.
    pub fn is_usable(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite()) && self.fx > 0.0 && self.fy > 0.0
    }

    /// Intrinsics of the same camera after resizing the image from `from` to `to`
    /// (`(width, height)`), by plain ratios with no half-pixel term (spec 1.A, as DRO does).
    pub fn resized(self, from: (u32, u32), to: (u32, u32)) -> Self {
        let sx = to.0 as f32 / from.0 as f32;
        let sy = to.1 as f32 / from.1 as f32;
        Self {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
        }
    }

    /// Intrinsics of the feature grid `stride` times coarser than the network input, with the
    /// half-pixel rule: `c' = (c + 0.5) / stride - 0.5` (spec 5.5).
    pub fn feature_grid(self, stride: u32) -> Self {
        let s = stride as f32;
        Self {
            fx: self.fx / s,
            fy: self.fy / s,
            cx: (self.cx + 0.5) / s - 0.5,
            cy: (self.cy + 0.5) / s - 0.5,
        }
    }

    /// Back-projects pixel `(u, v)` at depth `depth`: `X = depth * K^-1 [u, v, 1]`, with `K^-1`
    /// written out (`1/fx`, `-cx/fx`, ...), as DRO builds it.
    pub fn backproject(&self, u: f32, v: f32, depth: f32) -> [f32; 3] {
        let (ifx, ify) = (1.0 / self.fx, 1.0 / self.fy);
        let (ocx, ocy) = (-self.cx / self.fx, -self.cy / self.fy);
        let rx = u * ifx + ocx;
        let ry = v * ify + ocy;
        [depth * rx, depth * ry, depth]
    }

    /// Projects a camera-space point and normalises it to `grid_sample` coordinates in [-1, 1]
    /// over a `width` x `height` map: `z` is clamped to at least 1e-5, then
    /// `g = 2 (x/z) / (W - 1) - 1` (likewise for y).
    pub fn project_to_grid(&self, p: [f32; 3], width: u32, height: u32) -> [f32; 2] {
        let x = self.fx * p[0] + self.cx * p[2];
        let y = self.fy * p[1] + self.cy * p[2];
        let z = if p[2] < MIN_PROJECTED_Z { MIN_PROJECTED_Z } else { p[2] };
        let gx = 2.0 * (x / z) / (width as f32 - 1.0) - 1.0;
        let gy = 2.0 * (y / z) / (height as f32 - 1.0) - 1.0;
        [gx, gy]
    }
}

/// Smallest depth a projected point may have (DRO clamps only z).
pub const MIN_PROJECTED_Z: f32 = 1e-5;

/// Smallest inverse depth turned into a depth (spec 0.1b).
pub const MIN_INVERSE_DEPTH: f32 = 1e-6;

/// Depth from inverse depth, the one rule used by every warp and the output:
/// `1 / max(inv, 1e-6)`, and 0 where `inv <= 0` (or is NaN).
///
/// The division is done for every `inv` and the result selected, with no branch on `inv`
/// (docs/timing.md): the same bits, the same instructions for every pixel.
#[inline]
pub fn depth_from_inverse(inv: f32) -> f32 {
    let clamped = if inv < MIN_INVERSE_DEPTH {
        MIN_INVERSE_DEPTH
    } else {
        inv
    };
    let depth = 1.0 / clamped;
    core::hint::select_unpredictable(inv > 0.0, depth, 0.0)
}

/// `grid_sample(align_corners = True)`'s map from a normalised coordinate to a pixel coordinate
/// over `size` pixels: `(g + 1) / 2 * (size - 1)`.
pub fn grid_to_pixel(g: f32, size: u32) -> f32 {
    (g + 1.0) / 2.0 * (size as f32 - 1.0)
}

/// A rotation and translation `X' = R X + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidTransform {
    /// Row-major rotation.
    pub r: [[f32; 3]; 3],
    /// Translation.
    pub t: [f32; 3],
}

fn matmul3(a: &[[f32; 3]; 3], b: &[[f32; 3]; 3]) -> [[f32; 3]; 3] {
    let mut out = [[0.0f32; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            // Left to right, one rounding per product and sum: no FMA.
            *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    out
}

/// `Rx(rx) * Ry(ry) * Rz(rz)` with the matrices of spec 5.5.
pub fn euler_to_rotation(rx: f32, ry: f32, rz: f32) -> [[f32; 3]; 3] {
    let (sx, cx) = (libm::sinf(rx), libm::cosf(rx));
    let (sy, cy) = (libm::sinf(ry), libm::cosf(ry));
    let (sz, cz) = (libm::sinf(rz), libm::cosf(rz));
    let mx = [[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]];
    let my = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]];
    let mz = [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]];
    matmul3(&matmul3(&mx, &my), &mz)
}

impl RigidTransform {
    /// The transform of a pose 6-vector `[t_x, t_y, t_z, r_x, r_y, r_z]`.
    pub fn from_pose(pose: &[f32; 6]) -> Self {
        Self {
            r: euler_to_rotation(pose[3], pose[4], pose[5]),
            t: [pose[0], pose[1], pose[2]],
        }
    }

    /// `R p + t`.
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let r = &self.r;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + self.t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + self.t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + self.t[2],
        ]
    }
}

/// Where reference pixel `(u, v)` of a `width` x `height` feature grid, at inverse depth `inv`,
/// lands in the neighbour's grid, as `grid_sample` coordinates in [-1, 1]. `k` are the feature
/// grid's intrinsics ([`Intrinsics::feature_grid`]).
pub fn warp_to_grid(
    k: &Intrinsics,
    transform: &RigidTransform,
    u: u32,
    v: u32,
    inv: f32,
    width: u32,
    height: u32,
) -> [f32; 2] {
    let x = k.backproject(u as f32, v as f32, depth_from_inverse(inv));
    k.project_to_grid(transform.apply(x), width, height)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() <= 1e-6 * (1.0 + b.abs())
    }

    #[test]
    fn usable_intrinsics_are_finite_with_positive_focal_lengths() {
        assert!(Intrinsics::from_array([167.04, 184.32, 144.0, 48.0]).is_usable());
        for bad in [
            [0.0, 184.32, 144.0, 48.0],
            [167.04, -184.32, 144.0, 48.0],
            [-167.04, 184.32, 144.0, 48.0],
            [f32::NAN, 184.32, 144.0, 48.0],
            [167.04, 184.32, f32::INFINITY, 48.0],
        ] {
            assert!(!Intrinsics::from_array(bad).is_usable(), "{bad:?}");
        }
    }

    #[test]
    fn depth_rule() {
        assert_eq!(depth_from_inverse(0.5), 2.0);
        assert_eq!(depth_from_inverse(1e-9), 1e6);
        assert_eq!(depth_from_inverse(0.0), 0.0);
        assert_eq!(depth_from_inverse(-3.0), 0.0);
        assert_eq!(depth_from_inverse(f32::NAN), 0.0);
    }

    #[test]
    fn rotation_order_is_x_then_y_then_z() {
        // Rx(a) * Ry(b) applied to e_z: Ry(b) e_z = (sin b, 0, cos b); Rx(a) of that.
        let (a, b) = (0.3f32, -0.2f32);
        let r = euler_to_rotation(a, b, 0.0);
        let col_z = [r[0][2], r[1][2], r[2][2]];
        let expect = [b.sin(), -a.sin() * b.cos(), a.cos() * b.cos()];
        for i in 0..3 {
            assert!(close(col_z[i], expect[i]), "{col_z:?} vs {expect:?}");
        }
        // Rz acts first on a vector: R e_x = Rx Ry (cos c, sin c, 0).
        let r = euler_to_rotation(0.0, 0.0, 0.5);
        assert!(close(r[1][0], 0.5f32.sin()) && close(r[0][1], -0.5f32.sin()));
    }

    #[test]
    fn feature_intrinsics_half_pixel() {
        let k = Intrinsics::from_array([800.0, 400.0, 479.5, 159.5]).feature_grid(8);
        assert_eq!(k.to_array(), [100.0, 50.0, 59.5, 19.5]);
    }

    #[test]
    fn identity_pose_maps_pixels_to_themselves() {
        let k = Intrinsics::from_array([20.0, 22.0, 17.3, 5.1]);
        let id = RigidTransform::from_pose(&[0.0; 6]);
        for (u, v) in [(0u32, 0u32), (35, 11), (7, 3)] {
            let g = warp_to_grid(&k, &id, u, v, 0.25, 36, 12);
            assert!(close(grid_to_pixel(g[0], 36), u as f32), "{g:?}");
            assert!(close(grid_to_pixel(g[1], 12), v as f32), "{g:?}");
        }
    }

    #[test]
    fn translation_shifts_by_focal_over_depth() {
        // Depth 4, t_x = 1: x moves by fx * 1 / 4 pixels.
        let k = Intrinsics::from_array([20.0, 20.0, 10.0, 5.0]);
        let t = RigidTransform::from_pose(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let g = warp_to_grid(&k, &t, 3, 2, 0.25, 36, 12);
        assert!(close(grid_to_pixel(g[0], 36), 8.0), "{g:?}");
        assert!(close(grid_to_pixel(g[1], 12), 2.0), "{g:?}");
    }

    #[test]
    fn zero_depth_projects_the_translation_with_clamped_z() {
        let k = Intrinsics::from_array([10.0, 10.0, 0.0, 0.0]);
        let t = RigidTransform::from_pose(&[1e-6, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let g = warp_to_grid(&k, &t, 5, 5, -1.0, 11, 11);
        // x = fx * 1e-6, z clamped to 1e-5: x/z = 1.0 pixel.
        assert!(close(grid_to_pixel(g[0], 11), 1.0), "{g:?}");
    }

    #[test]
    fn resize_is_plain_ratio() {
        let k = Intrinsics::from_array([721.5, 721.5, 609.6, 172.9]).resized((1242, 375), (960, 320));
        assert!(close(k.fx, 721.5 * 960.0 / 1242.0));
        assert!(close(k.cy, 172.9 * 320.0 / 375.0));
    }
}
