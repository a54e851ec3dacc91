//! Ray casting primitives: what a ray hits ([`Hit`], [`Target`]), the cars at a frame's time
//! ([`CarState`]), and the nearest hits of a ray `o + t d` with boxes, cylinders, spheres and
//! cars. `d` need not be unit length: `t` is in units of `d` (the renderer casts rays whose `t` is
//! the camera z).

use crate::scene::{Aabb, Car, Scene, Shape};
use glam::DVec3;

/// Nearest hit distance considered (camera z, m).
pub const NEAR: f64 = 0.05;

/// A car at the frame's time.
#[derive(Clone, Copy, Debug)]
pub struct CarState<'a> {
    /// The car.
    pub car: &'a Car,
    /// Footprint centre.
    pub pos: DVec3,
    /// Forward axis.
    pub fwd: DVec3,
    /// Right axis.
    pub right: DVec3,
}

impl CarState<'_> {
    /// Street-frame point to car-local coordinates (x right, y down from the ground, z forward).
    pub fn to_local(&self, p: DVec3) -> DVec3 {
        let q = p - self.pos;
        DVec3::new(q.dot(self.right), q.y, q.dot(self.fwd))
    }

    fn dir_to_local(&self, d: DVec3) -> DVec3 {
        DVec3::new(d.dot(self.right), d.y, d.dot(self.fwd))
    }

    /// Car-local direction to the street frame.
    pub fn dir_to_world(&self, d: DVec3) -> DVec3 {
        self.right * d.x + DVec3::Y * d.y + self.fwd * d.z
    }
}

/// What a ray hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Target {
    /// The ground plane (road, crossing, beyond the sidewalks).
    Ground,
    /// `Scene::statics[i]`.
    Static(usize),
    /// `Scene::cars[i]`, with the part: 0 body, 1 cabin, 2 wheel.
    Car(usize, u8),
}

/// The nearest hit of a ray.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter (camera z).
    pub t: f64,
    /// Unit normal (street frame; car-local for cars).
    pub n: DVec3,
    /// What was hit.
    pub target: Target,
}

/// Entry distance and outward normal of the ray `o + t d` into box `b`, if `t >= NEAR`.
#[inline]
pub fn hit_box(o: DVec3, d: DVec3, b: &Aabb) -> Option<(f64, DVec3)> {
    let mut t0 = f64::NEG_INFINITY;
    let mut t1 = f64::INFINITY;
    let mut axis = 0;
    for a in 0..3 {
        if d[a].abs() < 1e-15 {
            if o[a] < b.min[a] || o[a] > b.max[a] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[a];
        let (mut ta, mut tb) = ((b.min[a] - o[a]) * inv, (b.max[a] - o[a]) * inv);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        if ta > t0 {
            t0 = ta;
            axis = a;
        }
        t1 = t1.min(tb);
        if t0 > t1 {
            return None;
        }
    }
    if t0 < NEAR {
        return None;
    }
    let mut n = DVec3::ZERO;
    n[axis] = -d[axis].signum();
    Some((t0, n))
}

/// Nearest hit of the ray with a cylinder of radius `r` about the axis `axis` (0 x, 1 y) through
/// `c`, spanning `lo..hi` along the axis, caps included.
#[inline]
fn hit_cylinder(o: DVec3, d: DVec3, c: DVec3, r: f64, axis: usize, lo: f64, hi: f64) -> Option<(f64, DVec3)> {
    let (i, j) = if axis == 0 { (1, 2) } else { (0, 2) };
    let (oi, oj) = (o[i] - c[i], o[j] - c[j]);
    let a = d[i] * d[i] + d[j] * d[j];
    let mut best: Option<(f64, DVec3)> = None;
    if a > 1e-18 {
        let b = oi * d[i] + oj * d[j];
        let cc = oi * oi + oj * oj - r * r;
        let disc = b * b - a * cc;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let h = o[axis] + t * d[axis];
            if t >= NEAR && h >= lo && h <= hi {
                let mut n = DVec3::ZERO;
                n[i] = (oi + t * d[i]) / r;
                n[j] = (oj + t * d[j]) / r;
                best = Some((t, n));
            }
        }
    }
    if d[axis].abs() > 1e-15 {
        for (cap, sign) in [(lo, -1.0), (hi, 1.0)] {
            let t = (cap - o[axis]) / d[axis];
            if t >= NEAR && best.is_none_or(|b| t < b.0) {
                let (pi, pj) = (oi + t * d[i], oj + t * d[j]);
                if pi * pi + pj * pj <= r * r {
                    let mut n = DVec3::ZERO;
                    n[axis] = sign;
                    best = Some((t, n));
                }
            }
        }
    }
    best
}

#[inline]
fn hit_sphere(o: DVec3, d: DVec3, c: DVec3, r: f64) -> Option<(f64, DVec3)> {
    let oc = o - c;
    let a = d.length_squared();
    let b = oc.dot(d);
    let disc = b * b - a * (oc.length_squared() - r * r);
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / a;
    (t >= NEAR).then(|| (t, (oc + d * t) / r))
}

/// Hit of the ray with a static shape.
#[inline]
pub fn hit_shape(o: DVec3, d: DVec3, s: &Shape) -> Option<(f64, DVec3)> {
    match *s {
        Shape::Box(b) => hit_box(o, d, &b),
        Shape::CylinderY { x, z, r, y0, y1 } => hit_cylinder(o, d, DVec3::new(x, 0.0, z), r, 1, y0, y1),
        Shape::Sphere { c, r } => hit_sphere(o, d, c, r),
    }
}

/// Wheel radius of every car.
pub const WHEEL_R: f64 = 0.32;

/// Hit of the ray with a car: `(t, car-local normal, part)`.
#[inline]
pub fn hit_car(o: DVec3, d: DVec3, cs: &CarState) -> Option<(f64, DVec3, u8)> {
    let car = cs.car;
    let (lo, ld) = (cs.to_local(o), cs.dir_to_local(d));
    let (l, w, h) = (car.size.x, car.size.y, car.size.z);
    let outer = Aabb::new(
        DVec3::new(-w / 2.0 - 0.04, -h, -l / 2.0),
        DVec3::new(w / 2.0 + 0.04, 0.0, l / 2.0),
    );
    hit_box(lo, ld, &outer)?;
    let top = car.clearance + car.body_h;
    let body = Aabb::new(
        DVec3::new(-w / 2.0, -top, -l / 2.0),
        DVec3::new(w / 2.0, -car.clearance, l / 2.0),
    );
    let cabin = Aabb::new(
        DVec3::new(-w / 2.0 + 0.1, -h, -l / 2.0 + car.cab_back),
        DVec3::new(w / 2.0 - 0.1, -top + 0.01, l / 2.0 - car.cab_front),
    );
    let mut best: Option<(f64, DVec3, u8)> = None;
    let mut take = |r: Option<(f64, DVec3)>, part: u8| {
        if let Some((t, n)) = r {
            if best.is_none_or(|b| t < b.0) {
                best = Some((t, n, part));
            }
        }
    };
    take(hit_box(lo, ld, &body), 0);
    take(hit_box(lo, ld, &cabin), 1);
    let wz = l / 2.0 - 0.55 - WHEEL_R;
    for sx in [-1.0, 1.0] {
        for sz in [-1.0, 1.0] {
            let c = DVec3::new(0.0, -WHEEL_R, sz * wz);
            let (a, b) = (sx * (w / 2.0 - 0.22), sx * (w / 2.0 + 0.03));
            take(hit_cylinder(lo, ld, c, WHEEL_R, 0, a.min(b), a.max(b)), 2);
        }
    }
    best
}

/// The cars of `scene` at time `time` (seconds).
pub fn car_states(scene: &Scene, time: f64) -> Vec<CarState<'_>> {
    scene
        .cars
        .iter()
        .map(|car| {
            let (s, c) = (libm::sin(car.heading), libm::cos(car.heading));
            CarState {
                car,
                pos: car.position(time),
                fwd: DVec3::new(s, 0.0, c),
                right: DVec3::new(c, 0.0, -s),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives() {
        let o = DVec3::ZERO;
        let b = Aabb::new(DVec3::new(-1.0, -1.0, 4.0), DVec3::new(1.0, 1.0, 6.0));
        let (t, n) = hit_box(o, DVec3::new(0.1, 0.0, 1.0), &b).unwrap();
        assert!((t - 4.0).abs() < 1e-12 && n == DVec3::NEG_Z);
        assert!(hit_box(o, DVec3::new(0.0, 0.0, -1.0), &b).is_none());
        assert!(hit_box(o, DVec3::new(1.0, 0.0, 1.0), &b).is_none());
        // Vertical cylinder 5 m ahead, radius 0.5: the front at z = 4.5.
        let (t, n) = hit_shape(
            o,
            DVec3::Z,
            &Shape::CylinderY {
                x: 0.0,
                z: 5.0,
                r: 0.5,
                y0: -3.0,
                y1: 1.0,
            },
        )
        .unwrap();
        assert!((t - 4.5).abs() < 1e-12 && (n - DVec3::NEG_Z).length() < 1e-12);
        // Looking down onto its top cap.
        let (t, n) = hit_cylinder(
            DVec3::new(0.0, -5.0, 5.0),
            DVec3::Y,
            DVec3::new(0.0, 0.0, 5.0),
            0.5,
            1,
            -3.0,
            1.0,
        )
        .unwrap();
        assert!((t - 2.0).abs() < 1e-12 && n == DVec3::NEG_Y);
        // A sphere hit with an unnormalised direction: t is in units of that direction.
        let (t, _) = hit_shape(
            o,
            DVec3::new(0.0, 0.0, 2.0),
            &Shape::Sphere {
                c: DVec3::new(0.0, 0.0, 10.0),
                r: 1.0,
            },
        )
        .unwrap();
        assert!((t - 4.5).abs() < 1e-12);
    }
}
