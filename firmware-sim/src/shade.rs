//! Surface colours and lighting: textures per material, Lambert shading with a sun and an
//! ambient term, car contact shadows, sky reflections on glass, and distance haze.

use crate::ray::{CarState, Hit, Target, WHEEL_R};
use crate::scene::{Material, Scene, Shape, GROUND_Y};
use crate::texture::{asphalt, bricks, concrete, fbm, foliage, grey, hash2, hash2f, mix, paving, sky, value_noise};
use glam::{DVec3, Vec3};

const WHITE_PAINT: f32 = 0.86;

/// Colour seen along the ray `o + t d` given its nearest hit (`None`: sky).
pub fn shade(scene: &Scene, cars: &[CarState], objects: &[u32], o: DVec3, d: DVec3, hit: Option<&Hit>) -> Vec3 {
    let dir = d.normalize();
    let Some(hit) = hit else {
        return sky(
            dir,
            scene.sun,
            scene.zenith,
            scene.horizon,
            scene.clouds,
            scene.sky_seed,
        );
    };
    let p = o + d * hit.t;
    let (albedo, n, gloss) = match hit.target {
        Target::Ground => (ground(scene, p) * car_shadow(cars, objects, p), hit.n, 0.0),
        Target::Static(i) => {
            let s = &scene.statics[i];
            let (c, g) = static_colour(scene, s.material, &s.shape, s.seed, p, hit.n);
            (c, hit.n, g)
        }
        Target::Car(i, part) => {
            let cs = &cars[i];
            let (c, g) = car_colour(cs, part, cs.to_local(p), hit.n);
            (c, cs.dir_to_world(hit.n), g)
        }
    };
    let lambert = n.dot(scene.sun).max(0.0) as f32;
    let sky_light = 0.8 + 0.2 * (-n.y as f32);
    let mut c = albedo * (scene.ambient * sky_light + scene.sun_colour * lambert);
    if gloss > 0.0 {
        let refl = dir - n * (2.0 * dir.dot(n));
        let env = mix(scene.horizon, scene.zenith, ((-refl.y).max(0.0) as f32).sqrt()) * 0.9;
        c = mix(c, env, gloss);
    }
    let dist = hit.t * d.length();
    let fog = 1.0 - libm::exp(-dist / scene.haze) as f32;
    mix(c, scene.horizon, fog)
}

/// Soft darkening of the ground under and around cars (cheap contact shadows).
fn car_shadow(cars: &[CarState], objects: &[u32], p: DVec3) -> f32 {
    let mut f = 1.0f32;
    for &id in objects {
        if id & (1 << 31) == 0 {
            continue;
        }
        let cs = &cars[(id & !(1 << 31)) as usize];
        let q = cs.to_local(p);
        let (hx, hz) = (cs.car.size.y / 2.0, cs.car.size.x / 2.0);
        let ex = (q.x.abs() - hx).max(0.0);
        let ez = (q.z.abs() - hz).max(0.0);
        let e = (ex * ex + ez * ez).sqrt();
        if e < 0.5 {
            let inside = if q.x.abs() < hx - 0.2 && q.z.abs() < hz - 0.3 {
                0.35
            } else {
                0.5
            };
            f = f.min(inside + (1.0 - inside) * (e / 0.5) as f32);
        }
    }
    f
}

/// Road, markings, crossings and whatever ground lies beyond the sidewalks.
fn ground(scene: &Scene, p: DVec3) -> Vec3 {
    let road = &scene.road;
    let (x, z) = (p.x, p.z);
    let on_main = x >= road.kerb[0] && x <= road.kerb[1];
    let crossing = scene.crossing_at(z);
    if !on_main && crossing.is_none() {
        let g = fbm(x * 0.5, z * 0.5, road.seed ^ 0x99, 3);
        return Vec3::new(0.30, 0.36, 0.20) * (0.7 + 0.6 * g);
    }
    let base = asphalt(x, z, road.tone, road.seed);
    let wear = fbm(x * 1.7, z * 0.9, road.seed ^ 0x3C, 3);
    let paint = |c: Vec3| mix(c, base, (wear - 0.35).max(0.0) * 1.2);
    let white = Vec3::new(WHITE_PAINT, WHITE_PAINT, WHITE_PAINT * 0.97);
    if let Some(c) = crossing {
        // Dashed centre line of the cross street, outside the main carriageway.
        if !on_main && (z - c.z).abs() < 0.07 && x.rem_euclid(8.0) < 3.0 {
            return paint(white);
        }
        return base;
    }
    // Zebra crossings and stop lines just before and after each cross street.
    for c in &scene.crossings {
        let dz = (z - c.z).abs() - c.half_w;
        if (0.8..4.0).contains(&dz) && x > road.kerb[0] + road.park[0] && x < road.kerb[1] - road.park[1] {
            if (x - road.centre_x).rem_euclid(1.0) < 0.5 {
                return paint(white);
            }
            return base;
        }
        if (4.5..4.9).contains(&dz) {
            return paint(white);
        }
    }
    let half = road.lanes as f64 * road.lane_w;
    let dx = x - road.centre_x;
    // Double solid centre line.
    if (dx.abs() - 0.12).abs() < 0.06 {
        return paint(white);
    }
    // Lane dividers.
    for i in 1..road.lanes {
        let lx = i as f64 * road.lane_w;
        if (dx.abs() - lx).abs() < 0.07 && (!road.dashed || z.rem_euclid(9.0) < 3.0) {
            return paint(white);
        }
    }
    // Edge lines between the traffic lanes and the parking strips.
    if (dx.abs() - half).abs() < 0.08 {
        return paint(white);
    }
    // Parking bay separators.
    if dx.abs() > half && z.rem_euclid(6.0) < 0.12 && (dx.abs() - half) < 1.2 {
        return paint(white * 0.9);
    }
    base
}

/// Colour and glossiness of a static object's surface.
fn static_colour(scene: &Scene, m: Material, shape: &Shape, seed: u64, p: DVec3, n: DVec3) -> (Vec3, f32) {
    match m {
        Material::Building(style) => building(scene, style as usize, shape, seed, p, n),
        Material::Sidewalk => {
            let road = &scene.road;
            if n.y < -0.5 {
                let near_kerb = (p.x - road.kerb[0]).abs() < 0.25 || (p.x - road.kerb[1]).abs() < 0.25;
                if near_kerb {
                    (concrete(p.x * 4.0, p.z, grey(0.7), seed), 0.0)
                } else {
                    (paving(p.x, p.z, road.paving, seed), 0.0)
                }
            } else {
                (concrete(p.z + p.x, p.y * 4.0, grey(0.62), seed), 0.0)
            }
        }
        Material::Pole => (concrete(p.x + p.z, p.y, Vec3::new(0.40, 0.42, 0.44), seed), 0.1),
        Material::Trunk => (
            concrete((p.x + p.z) * 4.0, p.y * 0.5, Vec3::new(0.30, 0.22, 0.14), seed),
            0.0,
        ),
        Material::Foliage => {
            let base = Vec3::new(0.16 + 0.1 * hash2f(seed as i64, 0, 1), 0.30, 0.10);
            (foliage(p.x + 0.6 * p.z, p.y - 0.4 * p.z, p.z * 0.3, base, seed), 0.0)
        }
        Material::Sign => {
            if n.z > -0.5 {
                return (grey(0.5), 0.0);
            }
            let Shape::Box(b) = shape else { return (grey(0.5), 0.0) };
            let c = (b.min + b.max) * 0.5;
            let (dx, dy) = (p.x - c.x, p.y - c.y);
            let r = (dx * dx + dy * dy).sqrt();
            let kind = seed % 3;
            let col = match kind {
                0 if r > 0.26 => Vec3::new(0.75, 0.08, 0.08),
                0 => grey(0.92),
                1 if (p.y - c.y).abs() < 0.07 && (p.x - c.x).abs() < 0.22 => grey(0.95),
                1 => Vec3::new(0.10, 0.25, 0.65),
                _ if r > 0.3 => grey(0.9),
                _ => Vec3::new(0.85, 0.7, 0.1),
            };
            (col, 0.0)
        }
    }
}

/// Facade: brick or plaster wall with a storey/bay grid of framed windows, shop fronts, dirt.
fn building(scene: &Scene, style: usize, shape: &Shape, seed: u64, p: DVec3, n: DVec3) -> (Vec3, f32) {
    let st = &scene.styles[style];
    let Shape::Box(b) = shape else { return (st.wall, 0.0) };
    if n.y.abs() > 0.5 {
        return (concrete(p.x, p.z, grey(0.35), seed), 0.0);
    }
    // Facade coordinates: u along the wall from the building's corner, v height above ground.
    let u = if n.x.abs() > 0.5 {
        p.z - b.min.z
    } else {
        p.x.min(b.max.x) - b.min.x
    };
    let v = GROUND_Y - p.y;
    let height = GROUND_Y - b.min.y;
    let dirt = 0.82 + 0.3 * fbm(u * 0.35, v * 0.35, seed, 3);
    let wall = if st.brick {
        let (mortar, i, j) = bricks(u, v, 0.24, 0.075, 0.012);
        if mortar {
            grey(0.62)
        } else {
            st.wall * (0.85 + 0.3 * hash2f(i, j, st.seed))
        }
    } else {
        concrete(u, v, st.wall, st.seed)
    };
    let wall = wall * dirt;
    if v > height - 0.45 {
        return (wall * 0.7, 0.0);
    }
    let floor = (v / st.floor_h).floor();
    let width = if n.x.abs() > 0.5 {
        b.max.z - b.min.z
    } else {
        b.max.x - b.min.x
    };
    // Centre the bays on the wall.
    let bays = ((width - 0.6) / st.bay_w).floor().max(0.0);
    let margin = 0.5 * (width - bays * st.bay_w);
    let bay = ((u - margin) / st.bay_w).floor();
    if bay < 0.0 || bay >= bays {
        return (wall, 0.0);
    }
    let lu = u - margin - bay * st.bay_w - 0.5 * (st.bay_w - st.win.0);
    let (win_w, win_h, sill) = if floor == 0.0 && st.shop {
        (st.bay_w - 0.25, st.floor_h - 0.9, 0.35)
    } else {
        (st.win.0, st.win.1, 0.9)
    };
    let lu = if floor == 0.0 && st.shop {
        lu + 0.5 * (st.win.0 - win_w)
    } else {
        lu
    };
    let lv = v - floor * st.floor_h - sill;
    if floor == 0.0 && !st.shop && hash2(bay as i64, 7, seed).is_multiple_of(5) {
        // A door instead of a window.
        if lu > 0.0 && lu < win_w && v < 2.3 {
            return (st.frame * 0.5, 0.0);
        }
    }
    if lu < 0.0 || lu > win_w || lv < 0.0 || lv > win_h {
        // Sill under the window.
        if lu > -0.08 && lu < win_w + 0.08 && lv < 0.0 && lv > -0.1 {
            return (grey(0.75) * dirt, 0.0);
        }
        return (wall, 0.0);
    }
    let fw = 0.07;
    let mullion = (lu - win_w * 0.5).abs() < fw * 0.5 && floor > 0.0;
    if lu < fw || lu > win_w - fw || lv < fw || lv > win_h - fw || mullion {
        return (st.frame, 0.0);
    }
    let h = hash2f(bay as i64, floor as i64, seed);
    let curtain = value_noise(lu * 2.0 + bay * 3.1, lv * 0.7, seed ^ 0xC) * 0.25;
    if h > 0.93 {
        return (Vec3::new(0.95, 0.85, 0.55), 0.0);
    }
    (st.glass * (0.6 + 0.8 * h) + grey(curtain * 0.5), 0.35)
}

/// Colour of a car part at car-local point `q` with local normal `n`.
fn car_colour(cs: &CarState, part: u8, q: DVec3, n: DVec3) -> (Vec3, f32) {
    let car = cs.car;
    let (l, w) = (car.size.x, car.size.y);
    let paint = car.colour;
    match part {
        2 => {
            // Wheel: tyre with a lighter rim and spokes on the outer cap.
            if n.x.abs() > 0.5 {
                let (dy, dz) = (q.y + WHEEL_R, q.z.abs() - (l / 2.0 - 0.55 - WHEEL_R));
                let r = (dy * dy + dz * dz).sqrt();
                if r < 0.19 {
                    let a = libm::atan2(dy, dz);
                    let spoke = (a * 5.0 / std::f64::consts::PI).rem_euclid(2.0) < 0.6;
                    return (grey(if spoke || r < 0.05 { 0.62 } else { 0.25 }), 0.1);
                }
            }
            (grey(0.06), 0.0)
        }
        1 => {
            // Cabin: glass with pillars, roof in body colour.
            if n.y < -0.5 {
                return (paint, 0.2);
            }
            let top = -car.size.z;
            let bottom = -(car.clearance + car.body_h);
            let near_top = q.y < top + 0.07;
            let near_bottom = q.y > bottom - 0.05;
            let side = n.x.abs() > 0.5;
            let (z0, z1) = (-l / 2.0 + car.cab_back, l / 2.0 - car.cab_front);
            let pillar = if side {
                q.z < z0 + 0.12 || q.z > z1 - 0.12 || (q.z - 0.5 * (z0 + z1) + 0.1).abs() < 0.06
            } else {
                q.x.abs() > w / 2.0 - 0.18
            };
            if near_top || near_bottom || pillar {
                return (paint, 0.2);
            }
            (Vec3::new(0.08, 0.10, 0.12), 0.45)
        }
        _ => {
            let top = -(car.clearance + car.body_h);
            let y_rel = q.y - top; // 0 at the body top, body_h at its bottom
            if n.y < -0.5 {
                return (paint, 0.25);
            }
            if y_rel > car.body_h - 0.12 {
                return (grey(0.08), 0.0); // plastic sill/bumper strip
            }
            if n.z.abs() > 0.5 {
                let front = n.z > 0.0;
                let lamp = q.x.abs() > w / 2.0 - 0.42 && q.x.abs() < w / 2.0 - 0.08 && (0.1..0.26).contains(&y_rel);
                if lamp {
                    let c = if front {
                        Vec3::new(0.95, 0.95, 0.85)
                    } else {
                        Vec3::new(0.75, 0.05, 0.05)
                    };
                    return (c, 0.3);
                }
                let plate = q.x.abs() < 0.26 && (0.33..0.45).contains(&y_rel);
                if plate {
                    return (grey(0.92), 0.0);
                }
                if front && q.x.abs() < w / 2.0 - 0.5 && (0.12..0.3).contains(&y_rel) {
                    return (grey(0.1), 0.0); // grille
                }
                return (paint, 0.15);
            }
            // Sides: door gaps and handles.
            let door = (q.z - 0.1).abs() < 0.015 || (q.z - (l / 2.0 - car.cab_front + 0.05)).abs() < 0.015;
            let handle = (0.12..0.17).contains(&y_rel) && ((q.z - 0.4).rem_euclid(1.05) < 0.15);
            if door || handle {
                return (paint * 0.45, 0.0);
            }
            let shade = 0.92 + 0.08 * (1.0 - (y_rel / car.body_h) as f32);
            (paint * shade, 0.15)
        }
    }
}
