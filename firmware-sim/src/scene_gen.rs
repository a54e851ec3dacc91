//! Scene generation: a random street ([`Scene::generate`]) with its road, cross streets,
//! sidewalks, buildings, street furniture, traffic ([`crate::traffic`]) and light.

use crate::rng::Rng;
use crate::scene::{Aabb, BuildingStyle, Crossing, Material, Road, Scene, Shape, StaticObject, GROUND_Y, SIDEWALK_Y};
use crate::traffic;
use glam::{DVec3, Vec3};

/// How far sidewalk slabs reach away from the kerb.
const SIDEWALK_REACH: f64 = 60.0;

/// A random facade style.
fn random_style(rng: &mut Rng) -> BuildingStyle {
    let brick = rng.chance(0.4);
    let wall = if brick {
        Vec3::new(
            rng.range(0.45, 0.65) as f32,
            rng.range(0.22, 0.32) as f32,
            rng.range(0.15, 0.22) as f32,
        )
    } else {
        let base = rng.range(0.55, 0.85) as f32;
        Vec3::new(
            base * rng.range(0.9, 1.1) as f32,
            base * rng.range(0.88, 1.0) as f32,
            base * rng.range(0.75, 0.95) as f32,
        )
    };
    let win_w = rng.range(0.8, 1.5);
    BuildingStyle {
        wall,
        brick,
        floor_h: rng.range(2.8, 3.6),
        bay_w: win_w + rng.range(0.6, 1.8),
        win: (win_w, rng.range(1.1, 1.8)),
        frame: if rng.chance(0.5) {
            Vec3::splat(0.9)
        } else {
            Vec3::splat(rng.range(0.1, 0.4) as f32)
        },
        glass: Vec3::new(
            rng.range(0.12, 0.25) as f32,
            rng.range(0.16, 0.28) as f32,
            rng.range(0.2, 0.35) as f32,
        ),
        shop: rng.chance(0.5),
        seed: rng.next_u64(),
    }
}

impl Scene {
    /// Generates a scene for an ego drive of `frames` frames at `speed` metres per frame, at 10 Hz.
    pub fn generate(rng: &mut Rng, frames: usize, speed: f64) -> Scene {
        let drive = frames as f64 * speed;
        let (z_min, z_max) = (-40.0, drive + 300.0);
        let lanes = if rng.chance(0.35) { 2 } else { 1 };
        let lane_w = rng.range(3.0, 3.7);
        let ego_lane = rng.below(lanes as u64) as u32;
        let centre_x = -(ego_lane as f64 + 0.5) * lane_w;
        let park = [
            if rng.chance(0.7) { rng.range(2.0, 2.5) } else { 0.0 },
            if rng.chance(0.8) { rng.range(2.0, 2.5) } else { 0.0 },
        ];
        let half = lanes as f64 * lane_w;
        let road = Road {
            centre_x,
            lane_w,
            lanes,
            park,
            kerb: [centre_x - half - park[0], centre_x + half + park[1]],
            sidewalk: [rng.range(2.0, 5.0), rng.range(2.0, 5.0)],
            tone: rng.range(0.22, 0.36) as f32,
            paving: rng.range(0.5, 0.7) as f32,
            dashed: rng.chance(0.8),
            seed: rng.next_u64(),
        };

        let mut crossings = Vec::new();
        if rng.chance(0.75) {
            let mut z = rng.range(25.0, 70.0);
            while z < z_max - 20.0 {
                crossings.push(Crossing {
                    z,
                    half_w: rng.range(4.5, 7.5),
                });
                z += rng.range(70.0, 150.0);
            }
        }
        let blocked = |z0: f64, z1: f64, margin: f64| {
            crossings
                .iter()
                .any(|c| z1 > c.z - c.half_w - margin && z0 < c.z + c.half_w + margin)
        };

        let styles: Vec<BuildingStyle> = (0..8).map(|_| random_style(rng)).collect();
        let mut statics = Vec::new();
        for side in 0..2 {
            let s = if side == 0 { -1.0 } else { 1.0 };
            let kerb = road.kerb[side];
            // Sidewalk slabs, one per block between crossings.
            let mut edges = vec![z_min - 20.0];
            for c in &crossings {
                edges.push(c.z - c.half_w);
                edges.push(c.z + c.half_w);
            }
            edges.push(z_max + 20.0);
            for pair in edges.chunks(2) {
                let a = DVec3::new(kerb, SIDEWALK_Y, pair[0]);
                let b = DVec3::new(kerb + s * SIDEWALK_REACH, GROUND_Y, pair[1]);
                statics.push(StaticObject {
                    shape: Shape::Box(Aabb::new(a, b)),
                    material: Material::Sidewalk,
                    seed: road.seed ^ side as u64,
                });
            }
            // Front row of buildings at varying set-backs.
            let front = kerb + s * road.sidewalk[side];
            let mut z = z_min;
            while z < z_max {
                let w = rng.range(7.0, 26.0);
                let gap = if rng.chance(0.25) { rng.range(1.5, 7.0) } else { 0.0 };
                if blocked(z, z + w, 2.5) {
                    z += 3.0;
                    continue;
                }
                let setback = if rng.chance(0.5) { 0.0 } else { rng.range(0.5, 6.0) };
                let h = rng.range(6.0, 26.0);
                let x0 = front + s * setback;
                let depth = rng.range(10.0, 20.0);
                let a = DVec3::new(x0, GROUND_Y - h, z);
                let b = DVec3::new(x0 + s * depth, SIDEWALK_Y + 0.01, z + w);
                let style = rng.below(styles.len() as u64) as u16;
                statics.push(StaticObject {
                    shape: Shape::Box(Aabb::new(a, b)),
                    material: Material::Building(style),
                    seed: rng.next_u64(),
                });
                z += w + gap;
            }
            // Back row: taller blocks that fill the skyline.
            let back = front + s * rng.range(24.0, 34.0);
            let mut z = z_min;
            while z < z_max + 60.0 {
                let w = rng.range(15.0, 40.0);
                if !blocked(z, z + w, 2.0) {
                    let h = rng.range(12.0, 45.0);
                    let a = DVec3::new(back, GROUND_Y - h, z);
                    let b = DVec3::new(back + s * 20.0, SIDEWALK_Y + 0.01, z + w);
                    let style = rng.below(styles.len() as u64) as u16;
                    statics.push(StaticObject {
                        shape: Shape::Box(Aabb::new(a, b)),
                        material: Material::Building(style),
                        seed: rng.next_u64(),
                    });
                }
                z += w + rng.range(0.0, 4.0);
            }
            // Street furniture near the kerb: trees, lamp posts, signs.
            let tree_bias = rng.range(0.2, 0.8);
            let mut z = z_min + rng.range(0.0, 10.0);
            while z < z_max {
                let x = kerb + s * rng.range(0.6, 1.1);
                if !blocked(z - 2.0, z + 2.0, 1.0) {
                    let r = rng.f64();
                    let seed = rng.next_u64();
                    if r < tree_bias {
                        let trunk_h = rng.range(2.2, 3.5);
                        let crown = rng.range(1.3, 2.4);
                        let top = SIDEWALK_Y - trunk_h;
                        let shape = Shape::CylinderY {
                            x,
                            z,
                            r: rng.range(0.12, 0.2),
                            y0: top - 0.5,
                            y1: SIDEWALK_Y,
                        };
                        statics.push(StaticObject {
                            shape,
                            material: Material::Trunk,
                            seed,
                        });
                        let c = DVec3::new(x + s * rng.range(0.0, 0.5), top - crown * 0.7, z);
                        statics.push(StaticObject {
                            shape: Shape::Sphere { c, r: crown },
                            material: Material::Foliage,
                            seed,
                        });
                    } else if r < 0.9 {
                        let h = rng.range(6.0, 8.5);
                        let top = SIDEWALK_Y - h;
                        statics.push(StaticObject {
                            shape: Shape::CylinderY {
                                x,
                                z,
                                r: 0.08,
                                y0: top,
                                y1: SIDEWALK_Y,
                            },
                            material: Material::Pole,
                            seed,
                        });
                        let arm = Aabb::new(
                            DVec3::new(x, top, z - 0.12),
                            DVec3::new(x - s * 1.6, top + 0.18, z + 0.12),
                        );
                        statics.push(StaticObject {
                            shape: Shape::Box(arm),
                            material: Material::Pole,
                            seed,
                        });
                    } else {
                        let top = SIDEWALK_Y - 2.9;
                        statics.push(StaticObject {
                            shape: Shape::CylinderY {
                                x,
                                z,
                                r: 0.04,
                                y0: top,
                                y1: SIDEWALK_Y,
                            },
                            material: Material::Pole,
                            seed,
                        });
                        let plate = Aabb::new(
                            DVec3::new(x - 0.35, top, z - 0.06),
                            DVec3::new(x + 0.35, top + 0.7, z - 0.03),
                        );
                        statics.push(StaticObject {
                            shape: Shape::Box(plate),
                            material: Material::Sign,
                            seed,
                        });
                    }
                }
                z += rng.range(7.0, 22.0);
            }
        }

        let mut cars = traffic::place_cars(rng, &road, &crossings, frames, speed, z_min, z_max);
        // Drop any car the ego camera would drive into (after all random draws, so that the
        // rest of the scene does not change).
        cars.retain(|c| !traffic::blocks_ego(c, frames, speed));
        let elevation = rng.range(0.35, 1.1);
        let azimuth = rng.range(-3.0, 3.0);
        let (se, ce) = (libm::sin(elevation), libm::cos(elevation));
        let sun = DVec3::new(ce * libm::sin(azimuth), -se, ce * libm::cos(azimuth));
        let warm = rng.range(0.0, 0.15) as f32;
        let haze_tint = rng.range(0.0, 0.1) as f32;
        Scene {
            road,
            crossings,
            statics,
            cars,
            styles,
            sun,
            sun_colour: Vec3::new(1.0, 1.0 - 0.5 * warm, 1.0 - warm) * rng.range(0.75, 1.0) as f32,
            ambient: Vec3::new(0.36, 0.39, 0.45) * rng.range(0.85, 1.15) as f32,
            zenith: Vec3::new(0.25 + haze_tint, 0.45 + haze_tint, 0.80),
            horizon: Vec3::new(0.75 + haze_tint, 0.80 + haze_tint, 0.86),
            clouds: rng.range(0.0, 0.6) as f32,
            haze: rng.range(180.0, 450.0),
            sky_seed: rng.next_u64(),
        }
    }
}
