//! Same seed, same bytes; thread count does not matter; seeds matter.

use ctadepth_sim::dataset::{write_dataset, DatasetConfig};
use ctadepth_sim::render::{Camera, RenderOptions};
use ctadepth_sim::Sequence;
use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

fn files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().display().to_string(),
                    fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn same_seed_gives_identical_bytes_with_any_thread_count() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = |out: &Path, threads| DatasetConfig {
        out: out.to_path_buf(),
        sequences: 2,
        frames: 5,
        height: 48,
        width: 144,
        seed: 42,
        speed: 1.0,
        render: RenderOptions {
            supersample: 2,
            threads,
        },
        val: Some(1),
        test: Some(0),
        velocity: true,
    };
    write_dataset(&cfg(a.path(), 1), |_| {}).unwrap();
    write_dataset(&cfg(b.path(), 3), |_| {}).unwrap();
    let (fa, fb) = (files(a.path()), files(b.path()));
    // dataset.json, splits, per sequence calib, poses, 3 PNGs and a velocity array per frame
    assert_eq!(fa.len(), 1 + 3 + 2 * (2 + 4 * 5));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (name, bytes) in &fa {
        assert!(bytes == &fb[name], "{name} differs");
    }
}

#[test]
fn thread_count_does_not_change_frames_and_seeds_do() {
    let cam = Camera::kitti_like(144, 48);
    let seq = Sequence::new(3, 1, 10, 1.0);
    let one = seq.render(
        &cam,
        4,
        &RenderOptions {
            supersample: 3,
            threads: 1,
        },
    );
    for threads in [2, 5, 16] {
        assert_eq!(
            one,
            seq.render(
                &cam,
                4,
                &RenderOptions {
                    supersample: 3,
                    threads
                }
            ),
            "{threads} threads"
        );
    }
    let other = Sequence::new(4, 1, 10, 1.0).render(
        &cam,
        4,
        &RenderOptions {
            supersample: 3,
            threads: 2,
        },
    );
    assert_ne!(one.rgb, other.rgb);
    let next = Sequence::new(3, 2, 10, 1.0).render(
        &cam,
        4,
        &RenderOptions {
            supersample: 3,
            threads: 2,
        },
    );
    assert_ne!(one.rgb, next.rgb, "sequences of one seed differ");
}
