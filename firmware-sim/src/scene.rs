//! The procedural street scene: road, sidewalks, buildings, poles, trees and cars.
//!
//! Scene coordinates ("street frame") follow the camera convention, x right, y down, z forward
//! along the street, in metres; the ground is the plane `y = GROUND_Y` (the camera rides at
//! `y = 0`, 1.65 m above it). The street runs along +z; the ego camera drives in the lane centred on
//! `x = 0`. Cross streets (intersections) run along x.

use crate::rng::Rng;
use glam::{DVec3, Vec3};

/// Height of the ground plane below the nominal camera centre (KITTI's camera height).
pub const GROUND_Y: f64 = 1.65;
/// Kerb height: sidewalks are raised by this much.
pub const KERB_H: f64 = 0.15;
/// y of the sidewalk top.
pub const SIDEWALK_Y: f64 = GROUND_Y - KERB_H;
/// How far sidewalk slabs reach away from the kerb.
const SIDEWALK_REACH: f64 = 60.0;

/// Axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: DVec3,
    /// Largest corner.
    pub max: DVec3,
}

impl Aabb {
    /// The box spanned by two corners, in any order.
    pub fn new(a: DVec3, b: DVec3) -> Self {
        Self {
            min: a.min(b),
            max: a.max(b),
        }
    }

    /// The eight corners.
    pub fn corners(&self) -> [DVec3; 8] {
        let (a, b) = (self.min, self.max);
        [
            DVec3::new(a.x, a.y, a.z),
            DVec3::new(b.x, a.y, a.z),
            DVec3::new(a.x, b.y, a.z),
            DVec3::new(b.x, b.y, a.z),
            DVec3::new(a.x, a.y, b.z),
            DVec3::new(b.x, a.y, b.z),
            DVec3::new(a.x, b.y, b.z),
            DVec3::new(b.x, b.y, b.z),
        ]
    }
}

/// Geometry of a static object.
#[derive(Clone, Copy, Debug)]
pub enum Shape {
    /// Axis-aligned box.
    Box(Aabb),
    /// Vertical cylinder (axis along y) with its caps.
    CylinderY {
        /// Axis x.
        x: f64,
        /// Axis z.
        z: f64,
        /// Radius.
        r: f64,
        /// Top (smaller y).
        y0: f64,
        /// Bottom.
        y1: f64,
    },
    /// Sphere.
    Sphere {
        /// Centre.
        c: DVec3,
        /// Radius.
        r: f64,
    },
}

impl Shape {
    /// Bounding box.
    pub fn bounds(&self) -> Aabb {
        match *self {
            Shape::Box(b) => b,
            Shape::CylinderY { x, z, r, y0, y1 } => {
                Aabb::new(DVec3::new(x - r, y0, z - r), DVec3::new(x + r, y1, z + r))
            }
            Shape::Sphere { c, r } => Aabb::new(c - DVec3::splat(r), c + DVec3::splat(r)),
        }
    }
}

/// What a static object is made of (selects its texture).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Material {
    /// A building with style index into [`Scene::styles`].
    Building(u16),
    /// Raised sidewalk slab (paving on top, concrete kerb on the sides).
    Sidewalk,
    /// Metal pole (lamps, signs).
    Pole,
    /// Tree trunk.
    Trunk,
    /// Tree crown.
    Foliage,
    /// Traffic sign plate.
    Sign,
}

/// A static object.
#[derive(Clone, Copy, Debug)]
pub struct StaticObject {
    /// Geometry.
    pub shape: Shape,
    /// Material.
    pub material: Material,
    /// Texture seed.
    pub seed: u64,
}

/// Look of a building facade.
#[derive(Clone, Copy, Debug)]
pub struct BuildingStyle {
    /// Wall (plaster or brick) colour.
    pub wall: Vec3,
    /// Brick wall (else plaster).
    pub brick: bool,
    /// Storey height (m).
    pub floor_h: f64,
    /// Window bay width (m).
    pub bay_w: f64,
    /// Window width and height (m).
    pub win: (f64, f64),
    /// Window frame colour.
    pub frame: Vec3,
    /// Glass tint.
    pub glass: Vec3,
    /// Ground floor has large shop windows.
    pub shop: bool,
    /// Texture seed.
    pub seed: u64,
}

/// A car: a body box, a cabin box and four wheels, moving at constant velocity.
#[derive(Clone, Copy, Debug)]
pub struct Car {
    /// Centre of the footprint on the ground at time 0 (street frame).
    pub p0: DVec3,
    /// Velocity (m/s).
    pub vel: DVec3,
    /// Yaw about y: the car's forward axis is `(sin h, 0, cos h)`.
    pub heading: f64,
    /// Length, width, total height (m).
    pub size: DVec3,
    /// Ground clearance and body height (the body spans `clearance..clearance+body_h` above ground).
    pub clearance: f64,
    /// Body height.
    pub body_h: f64,
    /// Distance from the front and from the back to the cabin.
    pub cab_front: f64,
    /// See `cab_front`.
    pub cab_back: f64,
    /// Paint colour.
    pub colour: Vec3,
    /// Moving (dynamic) or parked.
    pub moving: bool,
    /// Texture seed.
    pub seed: u64,
}

impl Car {
    /// Footprint centre at time `t` seconds.
    pub fn position(&self, t: f64) -> DVec3 {
        self.p0 + self.vel * t
    }

    /// Bounding box (street frame) at time `t`.
    pub fn bounds(&self, t: f64) -> Aabb {
        let p = self.position(t);
        let r = 0.5 * (self.size.x * self.size.x + self.size.y * self.size.y).sqrt() + 0.05;
        Aabb::new(
            DVec3::new(p.x - r, p.y - self.size.z, p.z - r),
            DVec3::new(p.x + r, p.y, p.z + r),
        )
    }
}

/// Cross-section of the main street.
#[derive(Clone, Copy, Debug)]
pub struct Road {
    /// x of the centre line.
    pub centre_x: f64,
    /// Lane width.
    pub lane_w: f64,
    /// Lanes per direction.
    pub lanes: u32,
    /// Parking strip width on the left and right (0 = none).
    pub park: [f64; 2],
    /// x of the left and right kerbs.
    pub kerb: [f64; 2],
    /// Sidewalk width on the left and right.
    pub sidewalk: [f64; 2],
    /// Asphalt brightness.
    pub tone: f32,
    /// Sidewalk brightness.
    pub paving: f32,
    /// Lane dividers are dashed (else solid).
    pub dashed: bool,
    /// Texture seed.
    pub seed: u64,
}

impl Road {
    /// Centre x of lane `i` (0 = next to the centre line) of the same direction (`same`) or
    /// the oncoming one.
    pub fn lane_x(&self, i: u32, same: bool) -> f64 {
        let off = (i as f64 + 0.5) * self.lane_w;
        if same {
            self.centre_x + off
        } else {
            self.centre_x - off
        }
    }
}

/// A cross street along x, centred on `z`.
#[derive(Clone, Copy, Debug)]
pub struct Crossing {
    /// Centre z.
    pub z: f64,
    /// Half width of its carriageway.
    pub half_w: f64,
}

/// A whole scene.
#[derive(Clone, Debug)]
pub struct Scene {
    /// The main street.
    pub road: Road,
    /// Cross streets, sorted by z.
    pub crossings: Vec<Crossing>,
    /// Buildings, sidewalks, poles, trees.
    pub statics: Vec<StaticObject>,
    /// Parked and moving cars.
    pub cars: Vec<Car>,
    /// Facade styles.
    pub styles: Vec<BuildingStyle>,
    /// Unit vector towards the sun (y down, so its y is negative).
    pub sun: DVec3,
    /// Sun light colour.
    pub sun_colour: Vec3,
    /// Ambient light colour.
    pub ambient: Vec3,
    /// Sky colour at the zenith and at the horizon (also the haze colour).
    pub zenith: Vec3,
    /// See `zenith`.
    pub horizon: Vec3,
    /// Cloud cover in [0, 1].
    pub clouds: f32,
    /// Distance (m) over which haze reaches 63 %.
    pub haze: f64,
    /// Sky texture seed.
    pub sky_seed: u64,
}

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

        let mut cars = crate::traffic::place_cars(rng, &road, &crossings, frames, speed, z_min, z_max);
        // Drop any car the ego camera would drive into (after all random draws, so that the
        // rest of the scene does not change).
        cars.retain(|c| !crate::traffic::blocks_ego(c, frames, speed));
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

    /// The cross street containing `z`, if any.
    pub fn crossing_at(&self, z: f64) -> Option<&Crossing> {
        self.crossings.iter().find(|c| (z - c.z).abs() <= c.half_w)
    }

    /// Number of moving cars.
    pub fn moving_cars(&self) -> usize {
        self.cars.iter().filter(|c| c.moving).count()
    }
}
