//! Multi-view consistency of the rendered depth and poses: static pixels re-project onto the
//! neighbour frame's depth, moving cars do not, unless their rendered velocity moves them.

use ctadepth_runtime::geometry::Intrinsics;
use ctadepth_sim::render::{Camera, RenderOptions};
use ctadepth_sim::{Sequence, FRAME_RATE};
use glam::DVec3;

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty());
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Depth at sub-pixel `(u, v)`: bilinear where the four neighbours are valid and agree within
/// 5 %, else the nearest pixel's; `None` outside the image or without depth.
fn sample_depth(depth: &[f32], w: usize, h: usize, u: f64, v: f64) -> Option<f64> {
    if u < 0.0 || v < 0.0 || u > (w - 1) as f64 || v > (h - 1) as f64 {
        return None;
    }
    let (u0, v0) = (u.floor() as usize, v.floor() as usize);
    let (u1, v1) = ((u0 + 1).min(w - 1), (v0 + 1).min(h - 1));
    let (fu, fv) = (u - u0 as f64, v - v0 as f64);
    let q = [
        depth[v0 * w + u0],
        depth[v0 * w + u1],
        depth[v1 * w + u0],
        depth[v1 * w + u1],
    ]
    .map(|d| d as f64);
    let (lo, hi) = q.iter().fold((f64::MAX, 0.0f64), |(a, b), d| (a.min(*d), b.max(*d)));
    if lo > 0.0 && hi < lo * 1.05 {
        let top = q[0] + (q[1] - q[0]) * fu;
        let bottom = q[2] + (q[3] - q[2]) * fu;
        return Some(top + (bottom - top) * fv);
    }
    let d = depth[v.round() as usize * w + u.round() as usize] as f64;
    (d > 0.0).then_some(d)
}

/// Relative depth errors of reference pixels warped into the neighbour, split into static and
/// dynamic pixels. With `move_points`, each point first moves by its rendered velocity over the
/// time between the frames.
fn warp_errors(seq: &Sequence, cam: &Camera, r: usize, n: usize, move_points: bool) -> (Vec<f64>, Vec<f64>) {
    let opts = RenderOptions {
        supersample: 1,
        threads: 2,
    };
    let (fr, fn_) = (seq.render(cam, r, &opts), seq.render(cam, n, &opts));
    let k = Intrinsics::from_array([cam.fx as f32, cam.fy as f32, cam.cx as f32, cam.cy as f32]);
    let t_nr = seq.t_wc(n).inverse().compose(&seq.t_wc(r));
    let (mut stat, mut dyn_) = (Vec::new(), Vec::new());
    for v in 0..cam.height {
        for u in 0..cam.width {
            let i = v * cam.width + u;
            let d = fr.depth[i];
            if d <= 0.0 || d > 80.0 {
                continue;
            }
            let x = k.backproject(u as f32, v as f32, d);
            let mut x = DVec3::new(x[0] as f64, x[1] as f64, x[2] as f64);
            if move_points {
                let vel = fr.velocity[i].map(f64::from);
                x += DVec3::from_array(vel) * ((n as f64 - r as f64) / FRAME_RATE);
            } else {
                assert!(
                    fr.mask[i] > 0 || fr.velocity[i] == [0.0; 3],
                    "static pixel with a velocity"
                );
            }
            let p = t_nr.apply(x);
            if p.z < 0.5 {
                continue;
            }
            let (pu, pv) = (cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy);
            let Some(dn) = sample_depth(&fn_.depth, cam.width, cam.height, pu, pv) else {
                continue;
            };
            let err = (dn - p.z).abs() / p.z;
            if fr.mask[i] > 0 {
                dyn_.push(err);
            } else {
                stat.push(err);
            }
        }
    }
    (stat, dyn_)
}

#[test]
fn static_pixels_reproject_and_moving_cars_do_not() {
    let cam = Camera::kitti_like(288, 96);
    let (mut all_static, mut all_dynamic) = (Vec::new(), Vec::new());
    for index in 0..4 {
        let seq = Sequence::new(11, index, 20, 1.0);
        for (r, n) in [(10, 11), (10, 12), (10, 8)] {
            let (stat, dyn_) = warp_errors(&seq, &cam, r, n, false);
            assert!(stat.len() > 1000, "too few static pixels: {}", stat.len());
            let med = median(stat.clone());
            let within = fraction_within(&stat, 0.02);
            assert!(med < 0.01, "seq {index} {r}->{n}: static median relative error {med}");
            assert!(
                within > 0.8,
                "seq {index} {r}->{n}: only {within} of static pixels within 2 %"
            );
            all_static.extend(stat);
            all_dynamic.extend(dyn_);
        }
    }
    assert!(all_dynamic.len() > 200, "too few dynamic pixels: {}", all_dynamic.len());
    let (smed, dmed) = (median(all_static.clone()), median(all_dynamic.clone()));
    let (swithin, dwithin) = (fraction_within(&all_static, 0.01), fraction_within(&all_dynamic, 0.01));
    eprintln!("static: median {smed:.5}, {swithin:.3} within 1 %; dynamic: median {dmed:.5}, {dwithin:.3} within 1 %");
    assert!(dmed > 3.0 * smed, "dynamic median {dmed} vs static {smed}");
    assert!(
        dwithin < swithin - 0.3,
        "dynamic within 1 %: {dwithin} vs static {swithin}"
    );
}

#[test]
fn moving_cars_reproject_once_moved_by_their_velocity() {
    let cam = Camera::kitti_like(288, 96);
    let mut all_dynamic = Vec::new();
    for index in 0..4 {
        let seq = Sequence::new(11, index, 20, 1.0);
        for (r, n) in [(10, 11), (10, 12), (10, 8)] {
            all_dynamic.extend(warp_errors(&seq, &cam, r, n, true).1);
        }
    }
    assert!(all_dynamic.len() > 200, "too few dynamic pixels: {}", all_dynamic.len());
    let med = median(all_dynamic.clone());
    let within = fraction_within(&all_dynamic, 0.02);
    eprintln!("dynamic, moved: median {med:.5}, {within:.3} within 2 %");
    assert!(med < 0.01, "moved dynamic median relative error {med}");
    assert!(within > 0.7, "only {within} of moved dynamic pixels within 2 %");
}

fn fraction_within(errors: &[f64], tol: f64) -> f64 {
    errors.iter().filter(|e| **e < tol).count() as f64 / errors.len() as f64
}
