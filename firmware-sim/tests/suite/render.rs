//! Properties of the rendered images: textured, with sky, with moving cars in the mask, and a
//! camera 1.65 m above a flat road with the stated intrinsics.

use ctadepth_sim::render::{Camera, RenderOptions};
use ctadepth_sim::trajectory::Trajectory;
use ctadepth_sim::Sequence;

const OPTS: RenderOptions = RenderOptions {
    supersample: 2,
    threads: 2,
};

#[test]
fn images_are_textured_and_have_sky() {
    let cam = Camera::kitti_like(144, 48);
    for index in 0..3 {
        let seq = Sequence::new(21, index, 10, 1.0);
        let f = seq.render(&cam, 5, &OPTS);
        let lum: Vec<f64> = f
            .rgb
            .chunks(3)
            .map(|c| (c[0] as f64 + c[1] as f64 + c[2] as f64) / 3.0)
            .collect();
        let mean = lum.iter().sum::<f64>() / lum.len() as f64;
        let std = (lum.iter().map(|l| (l - mean) * (l - mean)).sum::<f64>() / lum.len() as f64).sqrt();
        assert!(std > 15.0, "seq {index}: luminance std {std}");
        // Local texture: mean absolute difference of horizontal neighbours.
        let mut grad = 0.0;
        for row in lum.chunks(cam.width) {
            grad += row.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>();
        }
        grad /= (cam.height * (cam.width - 1)) as f64;
        assert!(grad > 3.0, "seq {index}: mean horizontal gradient {grad}");
        let colours: std::collections::HashSet<&[u8]> = f.rgb.chunks(3).collect();
        assert!(colours.len() > 1000, "seq {index}: {} colours", colours.len());
        let sky: Vec<usize> = (0..f.depth.len()).filter(|i| f.depth[*i] == 0.0).collect();
        assert!(sky.len() > 20, "seq {index}: {} sky pixels", sky.len());
        let bluish = sky.iter().filter(|i| f.rgb[**i * 3 + 2] >= f.rgb[**i * 3]).count();
        assert!(bluish * 10 > sky.len() * 7, "seq {index}: sky not blue");
        assert!(f.depth.iter().filter(|d| **d > 0.0).count() > f.depth.len() / 2);
    }
}

#[test]
fn moving_cars_show_in_the_mask() {
    let cam = Camera::kitti_like(144, 48);
    let mut frames_with_cars = 0;
    for index in 0..4 {
        let seq = Sequence::new(8, index, 30, 1.0);
        assert!(seq.scene.moving_cars() > 0);
        for f in [0, 15, 29] {
            let fr = seq.render(&cam, f, &OPTS);
            let n = fr.mask.iter().filter(|m| **m == 255).count();
            assert!(fr.mask.iter().all(|m| *m == 0 || *m == 255));
            assert!((0..fr.mask.len()).all(|i| fr.mask[i] == 0 || fr.depth[i] > 0.0));
            if n > 0 {
                frames_with_cars += 1;
            }
        }
    }
    assert!(
        frames_with_cars >= 6,
        "only {frames_with_cars} of 12 frames show a moving car"
    );
}

#[test]
fn flat_road_at_camera_height() {
    let cam = Camera::kitti_like(144, 48);
    let mut seq = Sequence::new(2, 0, 10, 1.0);
    seq.trajectory = Trajectory::straight(1.0);
    seq.scene.cars.clear();
    let f = seq.render(&cam, 3, &OPTS);
    let u = cam.width / 2;
    for v in cam.height - 8..cam.height {
        let want = 1.65 * cam.fy / (v as f64 - cam.cy);
        let got = f.depth[v * cam.width + u] as f64;
        assert!(
            (got - want).abs() < 1e-4 * want,
            "row {v}: depth {got}, flat road at 1.65 m gives {want}"
        );
    }
    assert_eq!(cam.fx, 0.58 * 144.0);
    assert_eq!((cam.cx, cam.cy), (72.0, 24.0));
}

#[test]
fn supersampling_changes_colour_not_depth() {
    let cam = Camera::kitti_like(144, 48);
    let seq = Sequence::new(9, 0, 10, 1.0);
    let render = |k| {
        seq.render(
            &cam,
            2,
            &RenderOptions {
                supersample: k,
                threads: 2,
            },
        )
    };
    let (a, b, c) = (render(1), render(2), render(3));
    assert_eq!(a.depth, b.depth);
    assert_eq!(a.depth, c.depth);
    assert_eq!(a.mask, c.mask);
    assert_ne!(a.rgb, b.rgb);
    assert_ne!(b.rgb, c.rgb);
}
