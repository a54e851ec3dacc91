//! The procedural street scene: road, sidewalks, buildings, poles, trees and cars (the types;
//! [`Scene::generate`] makes a random one).
//!
//! Scene coordinates ("street frame") follow the camera convention, x right, y down, z forward
//! along the street, in metres; the ground is the plane `y = GROUND_Y` (the camera rides at
//! `y = 0`, 1.65 m above it). The street runs along +z; the ego camera drives in the lane centred on
//! `x = 0`. Cross streets (intersections) run along x.

use glam::{DVec3, Vec3};

/// Height of the ground plane below the nominal camera centre (KITTI's camera height).
pub const GROUND_Y: f64 = 1.65;
/// Kerb height: sidewalks are raised by this much.
pub const KERB_H: f64 = 0.15;
/// y of the sidewalk top.
pub const SIDEWALK_Y: f64 = GROUND_Y - KERB_H;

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

impl Scene {
    /// The cross street containing `z`, if any.
    pub fn crossing_at(&self, z: f64) -> Option<&Crossing> {
        self.crossings.iter().find(|c| (z - c.z).abs() <= c.half_w)
    }

    /// Number of moving cars.
    pub fn moving_cars(&self) -> usize {
        self.cars.iter().filter(|c| c.moving).count()
    }
}
