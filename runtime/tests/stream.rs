//! A camera stream (each frame's encoder run once into the cache ring, the per-reference part
//! from the cache) gives the same bytes as a full run on the same frames, for every reference of
//! a stream longer than the ring, on the reference kernels and on the fastest path with two
//! workers; and the stream refuses what it cannot do with typed errors.

mod support;

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::{Error, Model};
use ctadepth_runtime::stream::Stream;
use ctadepth_runtime::workers::{SingleCore, ThreadPool, Workers};
use support::fixture::{as_bytes_mut, Exact};

/// Camera frames `0..n`: the fixture's four frames in turn, each shifted in brightness by its
/// index so no two frames of the stream are equal.
fn camera(exact: &Exact, n: usize) -> Vec<Vec<u8>> {
    (0..n)
        .map(|i| {
            let src = &exact.frames[i % exact.frames.len()].1;
            src.iter().map(|&p| p.wrapping_add((7 * i) as u8)).collect()
        })
        .collect()
}

/// Output bytes of one run: inverse depth, depth and poses (with their offsets).
fn bytes_of(out: &Output<'_>) -> Vec<u8> {
    let mut b: Vec<u8> = out
        .inverse_depth
        .iter()
        .chain(out.depth.iter())
        .flat_map(|v| v.to_bits().to_le_bytes())
        .collect();
    for i in 0..out.pose_count {
        b.extend(out.pose_offsets[i].to_le_bytes());
        b.extend(out.poses[i].iter().flat_map(|v| v.to_bits().to_le_bytes()));
    }
    b
}

fn full_run(model: &Model<'_>, cam: &[Vec<u8>], reference: usize, k: [f32; 4], options: &RunOptions<'_>) -> Vec<u8> {
    let (h, w) = model.input_size();
    let frames: Vec<(i32, &[u8])> = model
        .header()
        .frames
        .iter()
        .map(|&(o, _)| (o, cam[(reference as i64 + o as i64) as usize].as_slice()))
        .collect();
    let mut arena = vec![0u128; model.arena_bytes().div_ceil(16)];
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inv, &mut depth);
    Engine::run_with(model, as_bytes_mut(&mut arena), &frames, k, &mut out, options).unwrap();
    bytes_of(&out)
}

/// Streams `cam` and returns `(reference, output bytes)` for every reference that became ready.
fn stream_run(model: &Model<'_>, cam: &[Vec<u8>], k: [f32; 4], options: &RunOptions<'_>) -> Vec<(u64, Vec<u8>)> {
    let (h, w) = model.input_size();
    let mut arena = vec![0u128; model.arena_bytes().div_ceil(16)];
    let arena = as_bytes_mut(&mut arena);
    let mut stream = Stream::new(model).unwrap();
    let mut results = Vec::new();
    for (i, frame) in cam.iter().enumerate() {
        assert_eq!(stream.encode_frame(model, arena, frame, options).unwrap(), i as u64);
        if let Some(r) = stream.ready_reference() {
            assert_eq!(
                r + stream.lag(),
                i as u64,
                "the reference lags the newest frame by the lag"
            );
            let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
            let mut out = Output::new(&mut inv, &mut depth);
            stream.run_reference(model, arena, r, k, &mut out, options).unwrap();
            results.push((r, bytes_of(&out)));
        }
    }
    results
}

#[test]
#[cfg_attr(miri, ignore = "runs the 8 MB tiny blob: far too slow under Miri")]
fn streaming_equals_full_runs_on_every_reference() {
    let exact = Exact::load();
    let model = Model::parse(exact.blob()).unwrap();
    let plan = model.stream_plan().expect("the bundled blob has a stream plan");
    let n = plan.slots as usize + 4; // longer than the ring: every slot is reused
    let cam = camera(&exact, n);
    let k = exact.intrinsics;
    let pool = ThreadPool::new(2).unwrap();
    let fast = Kernels::select(KernelChoice::Auto).unwrap();
    // Every path gives the same bytes op by op (tests/network_hashes.rs); the stream logic is the
    // same on all of them, so the fastest path (one and two workers) keeps this test short.
    // Under qemu (`CTADEPTH_EMULATED`) two workers only, checked on the last two references,
    // which read slots the ring has reused (the firmware image streams on both core counts).
    let emulated = std::env::var_os("CTADEPTH_EMULATED").is_some();
    let paths: Vec<(&str, Kernels, &dyn Workers)> = if emulated {
        vec![("auto x2", fast, &pool)]
    } else {
        vec![("auto x1", fast, &SingleCore), ("auto x2", fast, &pool)]
    };
    // The references whose frames all lie in the stream: from -(earliest offset) to
    // n - 1 - (latest offset).
    let offsets: Vec<i32> = model.header().frames.iter().map(|&(o, _)| o).collect();
    let first = (-offsets.iter().copied().min().unwrap().min(0)) as usize;
    let last = n - 1 - offsets.iter().copied().max().unwrap().max(0) as usize;
    let checked = if emulated { last - 1..last + 1 } else { first..last + 1 };
    // Their full runs, once for every stream.
    let single = RunOptions {
        kernels: fast,
        workers: &SingleCore,
    };
    let full: Vec<Vec<u8>> = checked.clone().map(|r| full_run(&model, &cam, r, k, &single)).collect();
    for (name, kernels, workers) in paths {
        let options = RunOptions { kernels, workers };
        let streamed = stream_run(&model, &cam, k, &options);
        let refs: Vec<u64> = streamed.iter().map(|(r, _)| *r).collect();
        assert_eq!(
            refs,
            (first as u64..=last as u64).collect::<Vec<_>>(),
            "{name}: references made ready"
        );
        for (r, bytes) in &streamed {
            if checked.contains(&(*r as usize)) {
                assert!(
                    full[*r as usize - checked.start] == *bytes,
                    "{name}: reference {r}: streaming differs from the full run"
                );
            }
        }
    }
}

#[test]
#[cfg_attr(miri, ignore = "runs the 8 MB tiny blob: far too slow under Miri")]
fn a_reference_whose_frames_are_not_cached_is_refused() {
    let exact = Exact::load();
    let model = Model::parse(exact.blob()).unwrap();
    let slots = model.stream_plan().unwrap().slots as u64;
    let (h, w) = model.input_size();
    let mut arena = vec![0u128; model.arena_bytes().div_ceil(16)];
    let arena = as_bytes_mut(&mut arena);
    let mut stream = Stream::new(&model).unwrap();
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inv, &mut depth);
    let k = exact.intrinsics;
    let o = RunOptions {
        kernels: Kernels::select(KernelChoice::Auto).unwrap(),
        workers: &SingleCore,
    };
    assert_eq!(stream.ready_reference(), None);
    // Nothing encoded: reference 0 itself is missing (the plan's frames are checked in the
    // program's order, the reference first).
    assert_eq!(
        stream.run_reference(&model, arena, 0, k, &mut out, &o),
        Err(Error::NotCached { frame: 0 })
    );
    let cam = camera(&exact, slots as usize + 2);
    for f in &cam {
        stream.encode_frame(&model, arena, f, &o).unwrap();
    }
    let newest = cam.len() as u64 - 1;
    let ready = newest - stream.lag();
    assert_eq!(stream.ready_reference(), Some(ready));
    // The next reference needs the frame after the newest (its own with lag 0, a future
    // neighbour's otherwise).
    assert_eq!(
        stream.run_reference(&model, arena, ready + 1, k, &mut out, &o),
        Err(Error::NotCached {
            frame: newest as i64 + 1
        })
    );
    // The first reference's oldest frames (0 and 1) were overwritten by the ring: the first of
    // them in the program's frame order is named.
    let offsets: Vec<i64> = model.header().frames.iter().map(|&(o, _)| o as i64).collect();
    let first = -offsets.iter().copied().min().unwrap();
    let evicted = offsets.iter().map(|o| first + o).find(|&f| f < 2).unwrap();
    assert_eq!(
        stream.run_reference(&model, arena, first as u64, k, &mut out, &o),
        Err(Error::NotCached { frame: evicted })
    );
    // A frame of the wrong size is refused and not counted.
    assert!(matches!(
        stream.encode_frame(&model, arena, &cam[0][1..], &o),
        Err(Error::FrameSize { .. })
    ));
    assert_eq!(stream.next_frame(), cam.len() as u64);
    // A short arena is refused before anything is written.
    let short = model.arena_bytes() - 1;
    assert!(matches!(
        stream.encode_frame(&model, &mut arena[..short], &cam[0], &o),
        Err(Error::ArenaTooSmall { .. })
    ));
    // Intrinsics that are not finite or mirror the image are refused, the outputs untouched.
    for bad in [
        [-k[0], k[1], k[2], k[3]],
        [k[0], 0.0, k[2], k[3]],
        [f32::NAN, k[1], k[2], k[3]],
    ] {
        out.inverse_depth.fill(-7.0);
        assert_eq!(
            stream.run_reference(&model, arena, ready, bad, &mut out, &o),
            Err(Error::BadIntrinsics),
            "{bad:?}"
        );
        assert!(out.inverse_depth.iter().all(|&v| v == -7.0));
    }
    assert!(stream.run_reference(&model, arena, ready, k, &mut out, &o).is_ok());
}

#[test]
fn a_blob_without_a_stream_plan_cannot_stream() {
    // The fuzz seed is a format-2 blob: it still runs in full, but has no stream plan.
    let raw = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../fuzz/corpus/run/micro.ctd")).unwrap();
    let mut storage = vec![0u128; raw.len().div_ceil(16) + 4];
    let bytes = as_bytes_mut(&mut storage);
    let start = (64 - (bytes.as_ptr() as usize % 64)) % 64;
    bytes[start..start + raw.len()].copy_from_slice(&raw);
    let model = Model::parse(&bytes[start..start + raw.len()]).unwrap();
    assert_eq!(model.view().header().version, 2);
    assert!(model.stream_plan().is_none());
    assert!(matches!(Stream::new(&model), Err(Error::NoStreamPlan)));
}
