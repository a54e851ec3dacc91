//! Ray casting renderer: a pinhole camera, screen-space binning of objects, and a row-parallel
//! frame loop with stratified supersampling.
//!
//! Rays are cast with the unnormalised camera-space direction `((u - cx)/fx, (v - cy)/fy, 1)`
//! rotated into the street frame, so the ray parameter `t` of a hit is its camera z (the depth).

// The ray casting types and primitives live in `ray` (`shade` uses them without this module);
// re-exported so that their `render::` paths keep working.
pub use crate::ray::{car_states, hit_box, hit_car, hit_shape, CarState, Hit, Target, NEAR, WHEEL_R};
use crate::scene::{Aabb, Scene, GROUND_Y};
use crate::shade;
use crate::trajectory::Pose;
use glam::{DVec3, Vec3};
use std::sync::Mutex;

/// Objects whose nearest point is further than this (camera z, m) are not drawn.
pub const FAR: f64 = 1500.0;
/// Side of the screen tiles used for binning, in pixels.
const TILE: usize = 8;

/// Pinhole intrinsics of the rendered images (pixel centres at integer coordinates).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Focal lengths and principal point (pixels).
    pub fx: f64,
    /// See `fx`.
    pub fy: f64,
    /// See `fx`.
    pub cx: f64,
    /// See `fx`.
    pub cy: f64,
}

impl Camera {
    /// KITTI-like intrinsics for a `width` x `height` image: `fx = fy = 0.58 W`, principal point
    /// at the image centre `(W/2, H/2)`.
    pub fn kitti_like(width: usize, height: usize) -> Self {
        let f = 0.58 * width as f64;
        Camera {
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
        }
    }

    /// Camera-space ray direction (z = 1) through image point `(u, v)`.
    pub fn ray(&self, u: f64, v: f64) -> DVec3 {
        DVec3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }
}

/// Rendering options.
#[derive(Clone, Copy, Debug)]
pub struct RenderOptions {
    /// K: K x K stratified colour samples per pixel (depth and mask come from the pixel centre).
    pub supersample: u32,
    /// Worker threads (the result does not depend on it).
    pub threads: usize,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            supersample: 2,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

/// One rendered frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// RGB, 8 bit, row-major.
    pub rgb: Vec<u8>,
    /// Metric depth (camera z of the first hit at the pixel centre), 0 for sky.
    pub depth: Vec<f32>,
    /// 255 where the pixel centre sees a moving car, else 0.
    pub mask: Vec<u8>,
    /// Velocity (m/s) of the surface the pixel centre sees, in this frame's camera axes (x right,
    /// y down, z forward); zero for everything static. Moving cars translate without turning, so
    /// this is the whole motion of the point.
    pub velocity: Vec<[f32; 3]>,
}

/// Screen rectangle `(u0, v0, u1, v1)` (inclusive pixels, clamped) covered by box `b` seen from
/// the camera `pose`, or `None` when it is out of view.
fn screen_rect(cam: &Camera, pose: &Pose, b: &Aabb) -> Option<(usize, usize, usize, usize)> {
    let rt = pose.r.transpose();
    let pts: Vec<DVec3> = b.corners().iter().map(|p| rt * (*p - pose.t)).collect();
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    let mut zmin = f64::MAX;
    let mut add = |p: DVec3| {
        let (u, v) = (cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy);
        u0 = u0.min(u);
        v0 = v0.min(v);
        u1 = u1.max(u);
        v1 = v1.max(v);
        zmin = zmin.min(p.z);
    };
    for i in 0..8 {
        if pts[i].z >= NEAR {
            add(pts[i]);
        }
        for bit in [1, 2, 4] {
            if i & bit == 0 {
                let (a, c) = (pts[i], pts[i | bit]);
                if (a.z - NEAR) * (c.z - NEAR) < 0.0 {
                    let s = (NEAR - a.z) / (c.z - a.z);
                    add(a + (c - a) * s);
                }
            }
        }
    }
    if zmin > FAR || u0 > u1 {
        return None;
    }
    let (w, h) = (cam.width as f64, cam.height as f64);
    if u1 < -1.0 || v1 < -1.0 || u0 > w || v0 > h {
        return None;
    }
    let clamp = |x: f64, n: f64| (x.clamp(0.0, n - 1.0)) as usize;
    Some((
        clamp(u0 - 1.0, w),
        clamp(v0 - 1.0, h),
        clamp(u1 + 1.0, w),
        clamp(v1 + 1.0, h),
    ))
}

/// Objects binned by screen tile: entries are static indices, or car indices with the top bit set.
struct Bins {
    tiles_x: usize,
    lists: Vec<Vec<u32>>,
}

const CAR_BIT: u32 = 1 << 31;

impl Bins {
    fn build(scene: &Scene, cars: &[CarState], cam: &Camera, pose: &Pose, time: f64) -> Bins {
        let tiles_x = cam.width.div_ceil(TILE);
        let tiles_y = cam.height.div_ceil(TILE);
        let mut lists = vec![Vec::new(); tiles_x * tiles_y];
        let mut put = |b: &Aabb, id: u32| {
            if let Some((u0, v0, u1, v1)) = screen_rect(cam, pose, b) {
                for ty in v0 / TILE..=v1 / TILE {
                    for tx in u0 / TILE..=u1 / TILE {
                        lists[ty * tiles_x + tx].push(id);
                    }
                }
            }
        };
        for (i, s) in scene.statics.iter().enumerate() {
            put(&s.shape.bounds(), i as u32);
        }
        for (i, c) in cars.iter().enumerate() {
            put(&c.car.bounds(time), i as u32 | CAR_BIT);
        }
        Bins { tiles_x, lists }
    }

    fn at(&self, u: usize, v: usize) -> &[u32] {
        &self.lists[(v / TILE) * self.tiles_x + u / TILE]
    }
}

/// Nearest hit of a ray among the ground and the objects of one tile.
pub fn trace(scene: &Scene, cars: &[CarState], objects: &[u32], o: DVec3, d: DVec3) -> Option<Hit> {
    let mut best: Option<Hit> = None;
    if d.y > 1e-12 {
        let t = (GROUND_Y - o.y) / d.y;
        if (NEAR..FAR).contains(&t) {
            best = Some(Hit {
                t,
                n: DVec3::NEG_Y,
                target: Target::Ground,
            });
        }
    }
    for &id in objects {
        let closer = |t: f64, best: &Option<Hit>| best.is_none_or(|b| t < b.t);
        if id & CAR_BIT != 0 {
            let i = (id & !CAR_BIT) as usize;
            if let Some((t, n, part)) = hit_car(o, d, &cars[i]) {
                if closer(t, &best) {
                    best = Some(Hit {
                        t,
                        n,
                        target: Target::Car(i, part),
                    });
                }
            }
        } else if let Some((t, n)) = hit_shape(o, d, &scene.statics[id as usize].shape) {
            if closer(t, &best) {
                best = Some(Hit {
                    t,
                    n,
                    target: Target::Static(id as usize),
                });
            }
        }
    }
    best
}

struct Chunk<'a> {
    row0: usize,
    rgb: &'a mut [u8],
    depth: &'a mut [f32],
    mask: &'a mut [u8],
    velocity: &'a mut [[f32; 3]],
}

/// Renders the scene at time `time` (seconds) from the camera-to-street pose `pose`.
pub fn render(scene: &Scene, cam: &Camera, pose: &Pose, time: f64, opts: &RenderOptions) -> Frame {
    let (w, h) = (cam.width, cam.height);
    let cars = car_states(scene, time);
    let bins = Bins::build(scene, &cars, cam, pose, time);
    let mut frame = Frame {
        width: w,
        height: h,
        rgb: vec![0; w * h * 3],
        depth: vec![0.0; w * h],
        mask: vec![0; w * h],
        velocity: vec![[0.0; 3]; w * h],
    };
    let rows_per_chunk = 4;
    let chunks: Vec<Chunk> = frame
        .rgb
        .chunks_mut(rows_per_chunk * w * 3)
        .zip(frame.depth.chunks_mut(rows_per_chunk * w))
        .zip(frame.mask.chunks_mut(rows_per_chunk * w))
        .zip(frame.velocity.chunks_mut(rows_per_chunk * w))
        .enumerate()
        .map(|(i, (((rgb, depth), mask), velocity))| Chunk {
            row0: i * rows_per_chunk,
            rgb,
            depth,
            mask,
            velocity,
        })
        .collect();
    let queue = Mutex::new(chunks.into_iter());
    let k = opts.supersample.max(1) as usize;
    let threads = opts.threads.max(1);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let Some(chunk) = queue.lock().expect("queue").next() else {
                    break;
                };
                render_rows(scene, &cars, &bins, cam, pose, k, chunk);
            });
        }
    });
    frame
}

fn render_rows(scene: &Scene, cars: &[CarState], bins: &Bins, cam: &Camera, pose: &Pose, k: usize, chunk: Chunk) {
    let w = cam.width;
    let rows = chunk.depth.len() / w;
    let offsets: Vec<f64> = (0..k).map(|i| (i as f64 + 0.5) / k as f64 - 0.5).collect();
    let centre_in_grid = k % 2 == 1;
    for r in 0..rows {
        let v = chunk.row0 + r;
        for u in 0..w {
            let objects = bins.at(u, v);
            let mut sum = Vec3::ZERO;
            let mut centre = None;
            for &dv in &offsets {
                for &du in &offsets {
                    let d = pose.r * cam.ray(u as f64 + du, v as f64 + dv);
                    let hit = trace(scene, cars, objects, pose.t, d);
                    sum += shade::shade(scene, cars, objects, pose.t, d, hit.as_ref());
                    if centre_in_grid && du == 0.0 && dv == 0.0 {
                        centre = Some(hit);
                    }
                }
            }
            let centre =
                centre.unwrap_or_else(|| trace(scene, cars, objects, pose.t, pose.r * cam.ray(u as f64, v as f64)));
            let c = sum / (k * k) as f32;
            let i = r * w + u;
            for ch in 0..3 {
                chunk.rgb[i * 3 + ch] = (c[ch].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            }
            if let Some(hit) = centre {
                chunk.depth[i] = hit.t as f32;
                if let Target::Car(ci, _) = hit.target {
                    if cars[ci].car.moving {
                        chunk.mask[i] = 255;
                        let v = pose.r.transpose() * cars[ci].car.vel;
                        chunk.velocity[i] = [v.x as f32, v.y as f32, v.z as f32];
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn culling_and_binning_rects() {
        let cam = Camera::kitti_like(64, 32);
        let pose = Pose::IDENTITY;
        let behind = Aabb::new(DVec3::new(-1.0, -1.0, -10.0), DVec3::new(1.0, 1.0, -5.0));
        assert!(screen_rect(&cam, &pose, &behind).is_none());
        let ahead = Aabb::new(DVec3::new(-1.0, -1.0, 10.0), DVec3::new(1.0, 1.0, 12.0));
        let (u0, v0, u1, v1) = screen_rect(&cam, &pose, &ahead).unwrap();
        assert!(
            u0 <= 28 && u1 >= 35 && v0 <= 12 && v1 >= 19 && u1 < 40,
            "{u0} {v0} {u1} {v1}"
        );
        // A long box through the camera plane is clipped, not dropped.
        let long = Aabb::new(DVec3::new(2.0, 1.5, -50.0), DVec3::new(6.0, 1.65, 200.0));
        let (_, _, u1, v1) = screen_rect(&cam, &pose, &long).unwrap();
        assert_eq!((u1, v1), (63, 31));
    }
}
