//! Traffic: parked cars along the kerbs and moving cars (same direction, oncoming, crossing at
//! intersections, some drifting sideways), each with its own constant velocity.

use crate::rng::Rng;
use crate::scene::{Car, Crossing, Road, GROUND_Y};
use glam::{DVec3, Vec3};

const PAINTS: [[f32; 3]; 10] = [
    [0.92, 0.92, 0.90],
    [0.08, 0.08, 0.09],
    [0.62, 0.63, 0.65],
    [0.35, 0.36, 0.38],
    [0.70, 0.10, 0.08],
    [0.12, 0.22, 0.55],
    [0.10, 0.30, 0.18],
    [0.85, 0.70, 0.20],
    [0.70, 0.62, 0.48],
    [0.45, 0.12, 0.35],
];

fn random_car(rng: &mut Rng, p0: DVec3, heading: f64, vel: DVec3, moving: bool) -> Car {
    let kind = rng.below(3);
    let (l, w, h, cf, cb) = match kind {
        0 => (
            rng.range(4.2, 4.8),
            rng.range(1.72, 1.85),
            rng.range(1.38, 1.5),
            rng.range(1.2, 1.5),
            rng.range(0.7, 1.0),
        ),
        1 => (
            rng.range(3.7, 4.2),
            rng.range(1.65, 1.78),
            rng.range(1.42, 1.55),
            rng.range(1.0, 1.2),
            rng.range(0.35, 0.55),
        ),
        _ => (
            rng.range(4.5, 5.1),
            rng.range(1.85, 2.0),
            rng.range(1.65, 1.95),
            rng.range(1.0, 1.3),
            rng.range(0.25, 0.45),
        ),
    };
    let paint = PAINTS[rng.below(PAINTS.len() as u64) as usize];
    let jitter = rng.range(0.85, 1.12) as f32;
    Car {
        p0,
        vel,
        heading,
        size: DVec3::new(l, w, h),
        clearance: rng.range(0.2, 0.3),
        body_h: rng.range(0.62, 0.78),
        cab_front: cf,
        cab_back: cb,
        colour: (Vec3::from(paint) * jitter).min(Vec3::ONE),
        moving,
        seed: rng.next_u64(),
    }
}

/// Places the cars of a street: parked ones in the parking strips, moving ones in the lanes and
/// across the intersections.
pub fn place_cars(
    rng: &mut Rng,
    road: &Road,
    crossings: &[Crossing],
    frames: usize,
    speed: f64,
    z_min: f64,
    z_max: f64,
) -> Vec<Car> {
    let ego_v = speed * crate::FRAME_RATE;
    let duration = frames as f64 / crate::FRAME_RATE;
    let density = rng.range(0.6, 1.4);
    let near_crossing = |z: f64, m: f64| crossings.iter().any(|c| (z - c.z).abs() < c.half_w + m);
    let mut cars = Vec::new();
    // Parked cars along the kerbs.
    for side in 0..2 {
        if road.park[side] == 0.0 {
            continue;
        }
        let s = if side == 0 { -1.0 } else { 1.0 };
        let x = road.kerb[side] - s * road.park[side] * 0.5;
        let mut z = z_min + rng.range(0.0, 5.0);
        while z < z_max {
            let heading = if rng.chance(0.85) == (side == 1) {
                0.0
            } else {
                std::f64::consts::PI
            };
            let jitter = rng.range(-0.15, 0.15);
            let mut car = random_car(rng, DVec3::new(x + jitter, GROUND_Y, z), heading, DVec3::ZERO, false);
            let l = car.size.x;
            car.p0.z += l * 0.5;
            if !near_crossing(car.p0.z, l * 0.5 + 4.0) && rng.chance(0.55 + 0.3 * (density - 1.0)) {
                cars.push(car);
            }
            z += l + rng.range(0.7, 3.5);
        }
    }
    // Moving traffic along the street, both directions.
    let ego_lane = (0..road.lanes)
        .find(|i| road.lane_x(*i, true).abs() < 1e-9)
        .unwrap_or(0);
    for lane in 0..road.lanes {
        for same in [true, false] {
            let x = road.lane_x(lane, same);
            let in_ego_lane = same && lane == ego_lane;
            let lane_v = if in_ego_lane {
                ego_v + rng.range(1.5, 4.0)
            } else {
                rng.range(6.0, 15.0)
            };
            let (mut z, end) = if in_ego_lane {
                (rng.range(10.0, 30.0), z_max)
            } else if same {
                (z_min + rng.range(0.0, 20.0), z_max)
            } else {
                (rng.range(-10.0, 20.0), z_max + lane_v * duration)
            };
            while z < end {
                let v = lane_v + rng.range(-0.3, 0.3);
                let mut vel = DVec3::new(0.0, 0.0, if same { v } else { -v });
                if same && !in_ego_lane && rng.chance(0.25) {
                    vel.x = rng.sign() * rng.range(0.3, 0.6);
                }
                let heading = libm::atan2(vel.x, vel.z);
                cars.push(random_car(rng, DVec3::new(x, GROUND_Y, z), heading, vel, true));
                z += rng.range(14.0, 60.0) / density;
            }
        }
    }
    // Crossing traffic at intersections: timed to pass in front of the ego camera.
    for c in crossings {
        for _ in 0..rng.below(3) {
            let dir = rng.sign();
            let v = rng.range(4.0, 9.0);
            let ahead = rng.range(12.0, 60.0);
            let t_cross = if ego_v > 0.1 {
                (c.z - ahead) / ego_v
            } else {
                ahead / 60.0 * duration
            };
            let lane_z = c.z - dir * c.half_w * 0.5;
            let x0 = road.centre_x - dir * v * t_cross;
            let heading = if dir > 0.0 {
                std::f64::consts::FRAC_PI_2
            } else {
                -std::f64::consts::FRAC_PI_2
            };
            cars.push(random_car(
                rng,
                DVec3::new(x0, GROUND_Y, lane_z),
                heading,
                DVec3::new(dir * v, 0.0, 0.0),
                true,
            ));
        }
    }
    cars
}

/// True when the ego camera (near `x = 0`, at `speed` metres per frame) comes within a safety
/// margin of the car's footprint during the `frames` frames (and a second beyond).
pub fn blocks_ego(car: &Car, frames: usize, speed: f64) -> bool {
    let (s, c) = (libm::sin(car.heading), libm::cos(car.heading));
    (0..frames + 10).any(|f| {
        let t = f as f64 / crate::FRAME_RATE;
        let q = DVec3::new(0.0, 0.0, f as f64 * speed) - car.position(t);
        let (lx, lz) = (q.x * c - q.z * s, q.x * s + q.z * c);
        lx.abs() < car.size.y / 2.0 + 0.9 && lz.abs() < car.size.x / 2.0 + 1.5
    })
}
