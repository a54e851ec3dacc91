//! Round trip of the on-disk layout of docs/dataset.md.

use ctadepth_sim::dataset::{depth_to_u16, write_dataset, DatasetConfig};
use ctadepth_sim::render::{Camera, RenderOptions};
use ctadepth_sim::trajectory::Pose;
use ctadepth_sim::Sequence;
use ndarray_npy::ReadNpyExt;
use std::collections::BTreeSet;
use std::fs;
use std::path::Path;

fn config(out: &Path) -> DatasetConfig {
    DatasetConfig {
        out: out.to_path_buf(),
        sequences: 3,
        frames: 7,
        height: 48,
        width: 144,
        seed: 5,
        speed: 1.0,
        render: RenderOptions {
            supersample: 1,
            threads: 2,
        },
        val: None,
        test: None,
        velocity: true,
    }
}

fn numbers(line: &str) -> Vec<f64> {
    line.split_whitespace()
        .map(|t| t.parse::<f64>().expect("a number"))
        .collect()
}

#[test]
fn written_dataset_reads_back() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config(tmp.path());
    let mut calls = 0;
    let summary = write_dataset(&cfg, |_| calls += 1).unwrap();
    assert_eq!(calls, 21);
    assert_eq!(summary.frames, 21);
    assert_eq!(summary.sequences, [1, 1, 1]);
    assert_eq!(summary.samples, [3, 3, 3]);
    assert!(!tmp.path().join("dataset.json.tmp").exists());

    let json: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(tmp.path().join("dataset.json")).unwrap()).unwrap();
    assert_eq!(json["seed"], 5);
    assert_eq!(json["height"], 48);
    assert_eq!(json["width"], 144);
    assert_eq!(json["frame_rate_hz"], 10.0);
    assert_eq!(json["num_sequences"], 3);
    assert_eq!(json["frames_per_sequence"], 7);
    assert_eq!(json["splits"]["val"]["sequences"][0], "seq_0002");
    assert_eq!(json["splits"]["test"]["sequences"][0], "seq_0001");

    let cam = Camera::kitti_like(144, 48);
    for s in 0..3 {
        let dir = tmp.path().join(format!("seq_{s:04}"));
        let calib = numbers(fs::read_to_string(dir.join("calib.txt")).unwrap().trim());
        assert_eq!(calib, vec![cam.fx, cam.fy, cam.cx, cam.cy]);
        let seq = Sequence::new(5, s, 7, 1.0);
        let poses = fs::read_to_string(dir.join("poses.txt")).unwrap();
        let lines: Vec<&str> = poses.lines().collect();
        assert_eq!(lines.len(), 7);
        for (f, line) in lines.iter().enumerate() {
            let m: [f64; 12] = numbers(line).try_into().expect("12 numbers");
            let want = seq.t_wc(f).to_3x4();
            for (a, b) in m.iter().zip(want.iter()) {
                assert!((a - b).abs() <= 1e-11 * (1.0 + b.abs()), "pose {f}: {a} vs {b}");
            }
            let p = Pose::from_3x4(&m);
            assert!((p.r.determinant() - 1.0).abs() < 1e-9);
        }
        for f in [0usize, 3, 6] {
            let frame = seq.render(&cam, f, &cfg.render);
            let name = format!("{f:06}.png");
            let rgb = image::open(dir.join("image").join(&name)).unwrap();
            assert_eq!(rgb.color(), image::ColorType::Rgb8);
            assert_eq!(rgb.to_rgb8().into_raw(), frame.rgb);
            let depth = image::open(dir.join("depth").join(&name)).unwrap();
            assert_eq!(depth.color(), image::ColorType::L16);
            let depth = depth.to_luma16().into_raw();
            for (i, (stored, d)) in depth.iter().zip(&frame.depth).enumerate() {
                assert_eq!(*stored, depth_to_u16(*d), "pixel {i}");
                if *d > 0.0 && *d < 255.0 {
                    assert_eq!(*stored as f64, (*d as f64 * 256.0).round());
                }
            }
            let mask = image::open(dir.join("mask").join(&name)).unwrap();
            assert_eq!(mask.color(), image::ColorType::L8);
            let mask = mask.to_luma8().into_raw();
            assert!(mask.iter().all(|m| *m == 0 || *m == 255));
            assert_eq!(mask, frame.mask);
            let vel_path = dir.join("velocity").join(format!("{f:06}.npy"));
            let vel = ndarray::Array3::<f32>::read_npy(fs::File::open(&vel_path).unwrap()).unwrap();
            assert_eq!(vel.dim(), (48, 144, 3));
            for (i, (v, want)) in vel.as_slice().unwrap().chunks(3).zip(&frame.velocity).enumerate() {
                assert_eq!(v, want, "velocity of pixel {i}");
                assert!(frame.mask[i] > 0 || v == [0.0; 3], "static pixel {i} moves: {v:?}");
            }
        }
    }

    let mut seen = Vec::new();
    for split in ["train", "val", "test"] {
        let text = fs::read_to_string(tmp.path().join("splits").join(format!("{split}.txt"))).unwrap();
        let mut seqs = BTreeSet::new();
        let mut frames = Vec::new();
        for line in text.lines() {
            let (seq, f) = line.split_once(' ').unwrap();
            let f: usize = f.parse().unwrap();
            assert!((2..=7 - 3).contains(&f), "{line}");
            for off in -2i64..=2 {
                let g = (f as i64 + off) as usize;
                assert!(
                    tmp.path().join(seq).join("image").join(format!("{g:06}.png")).exists(),
                    "{line}"
                );
            }
            seqs.insert(seq.to_string());
            frames.push(f);
        }
        assert_eq!(frames, vec![2, 3, 4], "{split}");
        seen.push(seqs);
    }
    assert!(seen[0].is_disjoint(&seen[1]) && seen[0].is_disjoint(&seen[2]) && seen[1].is_disjoint(&seen[2]));
}

#[test]
fn explicit_split_counts_and_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = config(tmp.path());
    cfg.sequences = 1;
    cfg.frames = 5;
    cfg.val = Some(0);
    cfg.test = Some(1);
    let summary = write_dataset(&cfg, |_| {}).unwrap();
    assert_eq!(summary.sequences, [0, 0, 1]);
    let test = fs::read_to_string(tmp.path().join("splits/test.txt")).unwrap();
    assert_eq!(test, "seq_0000 2\n");
    assert_eq!(fs::read_to_string(tmp.path().join("splits/train.txt")).unwrap(), "");

    cfg.val = Some(1);
    assert!(write_dataset(&cfg, |_| {}).is_err());
}
