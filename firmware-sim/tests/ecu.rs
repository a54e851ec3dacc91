//! The ECU simulation (`ctadepth-sim ecu`): streaming gives the bytes of full runs, the allocation
//! guard trips on an ECU-thread allocation after boot, `--out-dir` holds the bytes `ctadepth run`
//! writes, and bad inputs are errors before the loop. Nothing here is timed.

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::workers::SingleCore;
use ctadepth_sim::ecu::boot::BUNDLED_MODEL;
use ctadepth_sim::ecu::{self, CountingAlloc, DepthSink, EcuConfig, EcuError, EcuRun, FrameSource, Guard, Outcome};
use std::path::{Path, PathBuf};
use std::process::Command;

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

/// A short run at `--hz 0` on the bundled model, keeping the depth.
fn short(frames: usize) -> EcuConfig {
    EcuConfig {
        frames: Some(frames),
        hz: 0.0,
        keep_depth: true,
        ..EcuConfig::default()
    }
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Depth of a full `Engine::run_with` on the camera frames around reference `r`.
fn full_run(model: &Model<'_>, run: &EcuRun, r: usize) -> Vec<f32> {
    let (h, w) = model.input_size();
    let frames: Vec<(i32, &[u8])> = model
        .header()
        .frames
        .iter()
        .map(|&(o, _)| (o, run.drive.frames[(r as i64 + i64::from(o)) as usize].rgb.as_slice()))
        .collect();
    let mut arena = vec![0u128; model.arena_bytes().div_ceil(16)];
    // SAFETY: u128 storage viewed as bytes: initialised, 16-aligned, borrowed exclusively.
    let arena = unsafe { std::slice::from_raw_parts_mut(arena.as_mut_ptr().cast::<u8>(), arena.len() * 16) };
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let options = RunOptions {
        kernels: Kernels::select(KernelChoice::Auto).unwrap(),
        workers: &SingleCore,
    };
    Engine::run_with(
        model,
        arena,
        &frames,
        run.drive.intrinsics,
        &mut Output::new(&mut inv, &mut depth),
        &options,
    )
    .unwrap();
    depth
}

/// The bundled blob's first reference (`-min` of its offsets) and lag (`max`): the camera frames
/// that get a depth are `first..frames - lag`, each ready `lag` frames after its own.
fn first_and_lag() -> (usize, usize) {
    let model = Model::parse(BUNDLED_MODEL).unwrap();
    let offsets: Vec<i32> = model.header().frames.iter().map(|f| f.0).collect();
    let (min, max) = (*offsets.iter().min().unwrap(), *offsets.iter().max().unwrap());
    ((-min) as usize, max as usize)
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn streamed_depth_is_byte_identical_to_full_runs() {
    let model = Model::parse(BUNDLED_MODEL).unwrap();
    assert!(model.stream_plan().is_some(), "the bundled model streams");
    let stream = ecu::run(&short(6)).unwrap();
    let full = ecu::run(&EcuConfig { full: true, ..short(6) }).unwrap();
    assert!(stream.report.alloc_guard.installed);
    assert_eq!((stream.report.mode, full.report.mode), ("stream", "full"));
    // The frames of 0..6 that have all their neighbours: 3, 4 and 5 for the bundled -3..=0.
    let (first, lag) = first_and_lag();
    let refs = first..6 - lag;
    assert_eq!(refs.len(), 3);
    for f in 0..6 {
        let expected = if refs.contains(&f) {
            Outcome::Ran { deadline_missed: false }
        } else {
            Outcome::NoReference
        };
        assert_eq!(stream.timings[f].outcome, expected, "frame {f}");
        assert_eq!(full.timings[f].outcome, expected, "frame {f} (--full)");
    }
    assert_eq!((stream.report.references_run, stream.report.dropped), (3, 0));
    for r in refs.clone() {
        let want = bits(&full_run(&model, &stream, r));
        assert_eq!(bits(stream.depth(r).unwrap()), want, "streamed frame {r}");
        assert_eq!(bits(full.depth(r).unwrap()), want, "--full frame {r}");
        assert_eq!(stream.timings[r].ready_at, Some(r + lag), "reference lags by the lag");
    }
    assert!((0..6).filter(|f| !refs.contains(f)).all(|f| stream.depth(f).is_none()));
}

/// A sink that allocates on the ECU thread, as a careless consumer of the depth would.
struct Allocating(Vec<Vec<f32>>);

impl DepthSink for Allocating {
    fn depth(&mut self, _frame: usize, depth: &[f32]) {
        self.0.push(depth.to_vec());
    }
}

/// A sink that only writes memory it was given before the run.
struct Counting([usize; 8]);

impl DepthSink for Counting {
    fn depth(&mut self, frame: usize, _depth: &[f32]) {
        self.0[frame] += 1;
    }
}

#[test]
fn allocation_on_an_ecu_thread_after_boot_fails_the_run() {
    let err = ecu::run_with_sink(&short(5), &mut Allocating(Vec::new()))
        .err()
        .expect("the run must fail");
    match &err {
        EcuError::Allocations(a) => assert!(a.allocations >= 1 && a.bytes > 0, "{a:?}"),
        other => panic!("expected the allocation guard, got {other}"),
    }
    assert!(err.to_string().contains("after boot"), "{err}");

    let mut sink = Counting([0; 8]);
    let run = ecu::run_with_sink(&short(5), &mut sink).unwrap();
    assert_eq!(run.report.alloc_guard.allocations_after_boot, 0);
    let (first, lag) = first_and_lag();
    let expected: Vec<usize> = (0..5).map(|f| usize::from((first..5 - lag).contains(&f))).collect();
    assert_eq!(
        sink.0[..5],
        expected[..],
        "the sink gets each reference of 5 frames once (3 and 4 for the bundled -3..=0)"
    );
}

#[test]
fn guard_counts_only_its_armed_ecu_threads() {
    assert!(Guard::installed());
    let guard = Guard::new();
    guard.enter();
    drop(std::hint::black_box(vec![1u8; 64]));
    assert_eq!(guard.counted().allocations, 0, "boot allocations are not counted");
    // Spawning allocates on the spawning thread, so the other thread starts before arming and
    // allocates between two barrier waits (which do not allocate) after it.
    let barrier = std::sync::Arc::new(std::sync::Barrier::new(2));
    let other = {
        let barrier = std::sync::Arc::clone(&barrier);
        std::thread::spawn(move || {
            barrier.wait();
            drop(std::hint::black_box(vec![1u8; 64]));
            barrier.wait();
        })
    };
    guard.arm();
    barrier.wait();
    barrier.wait();
    assert_eq!(guard.counted().allocations, 0, "other threads are not ECU threads");
    guard.disarm();
    other.join().unwrap();
    guard.arm();
    drop(std::hint::black_box(vec![1u8; 64]));
    assert!(guard.counted().allocations >= 1 && guard.counted().bytes >= 64);
    assert!(guard.check().is_err());
    Guard::leave();
    let before = guard.counted();
    drop(std::hint::black_box(vec![1u8; 64]));
    assert_eq!(guard.counted(), before, "after leave the thread is not an ECU thread");
}

/// The `ctadepth` binary of this target directory and profile, built if needed (the CLI's own
/// `run` path, not a copy of it). Where the directory is `debug` (`cargo test`'s test profile),
/// it is built as `cargo test --workspace` builds it (every test and binary of the workspace, so
/// the same features): under that command it is already up to date and nothing is rebuilt.
fn ctadepth_binary() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let profile_dir = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
    let target_dir = profile_dir.parent().unwrap();
    let profile = profile_dir.file_name().unwrap().to_string_lossy().into_owned();
    let mut cmd = Command::new(env!("CARGO"));
    cmd.current_dir(repo()).args(["build", "-q"]);
    if profile == "debug" {
        cmd.args(["--workspace", "--lib", "--tests", "--bins", "--profile", "test"]);
    } else {
        cmd.args(["-p", "ctadepth", "--bin", "ctadepth", "--profile", &profile]);
    }
    let status = cmd.env("CARGO_TARGET_DIR", target_dir).status().expect("cargo runs");
    assert!(status.success(), "building the ctadepth binary failed");
    profile_dir.join(format!("ctadepth{}", std::env::consts::EXE_SUFFIX))
}

#[test]
fn out_dir_holds_the_bytes_of_ctadepth_run() {
    let seq = repo().join("models/test-sequence/seq_0000");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ecu");
    let sim = Command::new(env!("CARGO_BIN_EXE_ctadepth-sim"))
        .args(["ecu", "--hz", "0", "--frames", "6", "--images"])
        .arg(seq.join("image"))
        .arg("--out-dir")
        .arg(&out)
        .output()
        .unwrap();
    assert!(sim.status.success(), "{}", String::from_utf8_lossy(&sim.stderr));
    let calib = std::fs::read_to_string(seq.join("calib.txt")).unwrap();
    let intrinsics = calib.split_whitespace().collect::<Vec<_>>().join(",");
    let ctadepth = ctadepth_binary();
    let model = repo().join("tests/fixtures/exact/tiny.ctd");
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    // The bundled blob reads offsets -3..=0: references 3 to 5 of six frames.
    assert_eq!(names, ["000003.npy", "000004.npy", "000005.npy"]);
    let offsets: Vec<i32> = Model::parse(BUNDLED_MODEL)
        .unwrap()
        .header()
        .frames
        .iter()
        .map(|f| f.0)
        .collect();
    for name in &names {
        let r: i32 = name.trim_end_matches(".npy").parse().unwrap();
        let want = tmp.path().join(format!("run-{name}"));
        let mut cmd = Command::new(&ctadepth);
        cmd.arg("run").arg("--model").arg(&model);
        for &o in &offsets {
            cmd.arg("--frame")
                .arg(format!("{o}={}", seq.join(format!("image/{:06}.png", r + o)).display()));
        }
        let run = cmd
            .args(["--intrinsics", &intrinsics])
            .arg("--out")
            .arg(&want)
            .output()
            .unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        assert_eq!(
            std::fs::read(out.join(name)).unwrap(),
            std::fs::read(&want).unwrap(),
            "{name}: ctadepth-sim ecu --out-dir and ctadepth run --out differ"
        );
    }
}

/// A one-frame sequence folder: a `width x height` PNG and a calib file.
fn sequence(dir: &Path, width: u32, height: u32, calib: Option<&str>) -> PathBuf {
    let images = dir.join("image");
    std::fs::create_dir_all(&images).unwrap();
    image::RgbImage::from_pixel(width, height, image::Rgb([90, 120, 150]))
        .save(images.join("000000.png"))
        .unwrap();
    if let Some(c) = calib {
        std::fs::write(dir.join("calib.txt"), c).unwrap();
    }
    images
}

#[test]
fn bad_inputs_are_clear_errors_before_the_loop() {
    let tmp = tempfile::tempdir().unwrap();
    let garbage = tmp.path().join("garbage.ctd");
    std::fs::write(&garbage, b"CTADEPTH but not really a blob").unwrap();
    let with = |f: &dyn Fn(&mut EcuConfig)| {
        let mut cfg = short(6);
        f(&mut cfg);
        ecu::run(&cfg).err().expect("must fail")
    };
    let e = with(&|c| c.model = Some(garbage.clone()));
    assert!(
        matches!(e, EcuError::Model { .. }) && e.to_string().contains("garbage.ctd"),
        "{e}"
    );
    let e = with(&|c| c.model = Some(tmp.path().join("missing.ctd")));
    assert!(
        matches!(e, EcuError::Read { .. }) && e.to_string().contains("missing.ctd"),
        "{e}"
    );
    let e = with(&|c| c.source = FrameSource::Images(tmp.path().join("nowhere")));
    assert!(matches!(e, EcuError::Read { .. }), "{e}");

    let small = sequence(&tmp.path().join("small"), 64, 32, Some("50 50 32 16\n"));
    let e = with(&|c| {
        c.source = FrameSource::Images(small.clone());
        c.frames = None;
    });
    assert!(
        matches!(
            e,
            EcuError::FrameSize {
                found: (64, 32),
                expected: (288, 96),
                ..
            }
        ),
        "{e}"
    );
    let e = with(&|c| c.source = FrameSource::Images(small.clone()));
    assert!(
        matches!(
            e,
            EcuError::TooFewImages {
                found: 1,
                wanted: 6,
                ..
            }
        ),
        "{e}"
    );
    let uncalibrated = sequence(&tmp.path().join("nocalib"), 288, 96, None);
    let e = with(&|c| {
        c.source = FrameSource::Images(uncalibrated.clone());
        c.frames = None;
    });
    assert!(
        matches!(e, EcuError::Calib { .. }) && e.to_string().contains("calib.txt"),
        "{e}"
    );
    let badcalib = sequence(&tmp.path().join("badcalib"), 288, 96, Some("167 167 144\n"));
    let e = with(&|c| {
        c.source = FrameSource::Images(badcalib.clone());
        c.frames = None;
    });
    assert!(
        matches!(e, EcuError::Calib { .. }) && e.to_string().contains("expected 4"),
        "{e}"
    );
    let one = sequence(&tmp.path().join("one"), 288, 96, Some("167 167 144 48\n"));
    let e = with(&|c| {
        c.source = FrameSource::Images(one.clone());
        c.frames = None;
    });
    assert!(matches!(e, EcuError::TooFewFrames { frames: 1, need: 4, .. }), "{e}");

    assert!(matches!(
        with(&|c| c.frames = Some(3)),
        EcuError::TooFewFrames { need: 4, .. }
    ));
    assert!(matches!(
        with(&|c| c.workers = 3),
        EcuError::TooManyWorkers { requested: 3, slots: 2 }
    ));
    assert!(matches!(with(&|c| c.hz = -1.0), EcuError::Hz(_)));
    assert!(matches!(with(&|c| c.hz = f64::NAN), EcuError::Hz(_)));
}

#[test]
fn the_binary_reports_bad_input_with_a_non_zero_exit() {
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_ctadepth-sim"))
            .args(args)
            .output()
            .unwrap()
    };
    let out = run(&["ecu", "--model", "/nonexistent/m.ctd"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/nonexistent/m.ctd") && err.contains("cannot read"),
        "{err}"
    );
    let out = run(&["ecu", "--seed", "1", "--images", "x"]);
    assert!(!out.status.success(), "--seed and --images conflict");
    let help = run(&["ecu", "--help"]);
    let help = String::from_utf8_lossy(&help.stdout);
    for flag in [
        "--model",
        "--seed",
        "--images",
        "--frames",
        "--hz",
        "--workers",
        "--kernels",
        "--full",
        "--report",
        "--png-dir",
        "--out-dir",
    ] {
        assert!(help.contains(flag), "--help lacks {flag}");
    }
}

#[test]
fn report_and_images_cover_every_frame() {
    let run = ecu::run(&short(5)).unwrap();
    let r = &run.report;
    assert_eq!((r.frames, r.references_possible, r.references_run), (5, 2, 2));
    assert_eq!(r.arena_bytes, Model::parse(BUNDLED_MODEL).unwrap().arena_bytes());
    assert!(r.cache_bytes > 0 && r.cache_bytes < r.arena_bytes);
    assert!(r.profile.encoder.iter().any(|k| k.kind == "conv" && k.ops > 0));
    assert!(r.profile.reference.iter().any(|k| k.kind == "depth_output"));
    let json: serde_json::Value = serde_json::from_str(&r.json()).unwrap();
    assert_eq!(json["per_frame"].as_array().unwrap().len(), 5);
    let (first, _) = first_and_lag();
    assert_eq!(json["per_frame"][first]["outcome"], "ran");
    let tmp = tempfile::tempdir().unwrap();
    let files = ecu::images::write_pngs(&run, tmp.path()).unwrap();
    assert_eq!(files.len(), 6, "one PNG per frame and the strip");
    let frame = image::open(tmp.path().join("000002.png")).unwrap();
    assert_eq!(
        (frame.width(), frame.height()),
        (288, 3 * 96),
        "camera, depth, ground truth"
    );
    let strip = image::open(tmp.path().join("strip.png")).unwrap();
    assert_eq!(strip.width(), 5 * (144 + 2));
}

/// The weight scrub runs one slice per frame inside the no-allocation loop and reports its slices
/// and step times; `scrub_slices: 0` turns it off; a slice count above 256 stops the run at boot.
#[test]
fn the_weight_scrub_checks_one_slice_per_frame() {
    let run = ecu::run(&short(5)).unwrap();
    let s = run.report.scrub.as_ref().expect("scrubbing is on by default");
    assert_eq!(
        (s.slices, s.full_scrub_frames),
        (ecu::DEFAULT_SCRUB_SLICES, ecu::DEFAULT_SCRUB_SLICES)
    );
    assert!(s.slices * s.slice_bytes >= BUNDLED_MODEL.len());
    assert_eq!(s.step_ms.as_ref().map(|t| t.count), Some(5));
    assert!(run.report.table().contains("a full scrub every 64 frames"));
    let off = ecu::run(&EcuConfig {
        scrub_slices: 0,
        ..short(4)
    })
    .unwrap();
    assert!(off.report.scrub.is_none());
    let err = ecu::run(&EcuConfig {
        scrub_slices: 300,
        ..short(4)
    })
    .err()
    .expect("300 slices are refused");
    assert!(matches!(err, EcuError::Scrub { frame: None, .. }), "{err}");
}

/// A blob of `weights` (a checkpoint in models/) converted into `dir` the fast way (2 calibration
/// sets, direct convolutions): the ECU loop's figures do not depend on the calibration.
fn convert(dir: &Path, weights: &str) -> PathBuf {
    let blob = dir.join(weights.replace(".safetensors", ".ctd"));
    let out = Command::new(ctadepth_binary())
        .args(["convert", "--calib-synthetic", "2", "--conv", "direct", "--weights"])
        .arg(repo().join("models").join(weights))
        .arg("--out")
        .arg(&blob)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    blob
}

/// Capture-to-depth counts the stream's lag: with a model that reads future frames
/// (`models/tiny-wide-sim.safetensors`, offsets -2..=2, lag 2), every reference that ran is made
/// ready by the frame two after it, and its capture-to-depth is the compute latency plus the time
/// from its own capture to that frame's (at `--hz 0` the frames come as fast as the ECU takes
/// them, so only the ordering holds; at a camera rate the lag is whole periods).
#[test]
fn capture_to_depth_includes_the_lag() {
    let tmp = tempfile::tempdir().unwrap();
    let config = EcuConfig {
        model: Some(convert(tmp.path(), "tiny-wide-sim.safetensors")),
        source: FrameSource::Images(repo().join("models/test-sequence/seq_0000/image")),
        ..short(7)
    };
    let run = ecu::run(&config).unwrap();
    let mut checked = 0;
    for (r, t) in run.timings.iter().enumerate() {
        if !matches!(t.outcome, Outcome::Ran { .. }) {
            continue;
        }
        assert_eq!(t.ready_at, Some(r + 2), "reference {r} is ready with frame {r} + 2");
        let gap = run.timings[r + 2].captured_ns - t.captured_ns;
        // Capture-to-depth and latency are measured to the same instant from two captures.
        assert!(t.capture_to_depth_ns >= t.latency_ns + gap - 1_000, "reference {r}");
        assert!(t.capture_to_depth_ns <= t.latency_ns + gap + 1_000, "reference {r}");
        assert!(gap > 0, "reference {r}: the lag adds time");
        checked += 1;
    }
    assert_eq!(checked, 3, "references 2 to 4 of seven frames");
    assert!(run.report.capture_to_depth_ms.is_some());
    assert!(run.report.table().contains("capture to depth"));
}

/// The bundled model is causal (every refine and LGE offset in the past:
/// `models/tiny-causal-sim.safetensors`, offsets -3..=0) and streams with lag 0: the depth of
/// camera frame `t` is ready when frame `t` is encoded, the first reference is frame 3, the
/// streamed depth equals full runs, capture-to-depth equals the compute latency, and the C header
/// says so (`STREAM_LAG 0u`).
#[test]
fn the_bundled_causal_model_streams_with_no_lag() {
    let blob_path = repo().join("tests/fixtures/exact/tiny.ctd");
    let header = Command::new(ctadepth_binary())
        .arg("inspect")
        .arg(&blob_path)
        .args(["--c-header", "-"])
        .output()
        .unwrap();
    let header = String::from_utf8_lossy(&header.stdout);
    for line in [
        "MODEL_STREAM_LAG 0u",
        "MODEL_STREAM_FIRST_REFERENCE 3u",
        "MODEL_STREAM_START_FRAMES 4u",
    ] {
        assert!(header.contains(line), "no {line} in:\n{header}");
    }

    let model = Model::parse(BUNDLED_MODEL).unwrap();
    let stream = ctadepth_runtime::stream::Stream::new(&model).unwrap();
    assert_eq!(stream.lag(), 0);

    let config = EcuConfig {
        source: FrameSource::Images(repo().join("models/test-sequence/seq_0000/image")),
        ..short(6)
    };
    let streamed = ecu::run(&config).unwrap();
    let full = ecu::run(&EcuConfig { full: true, ..config }).unwrap();
    for f in 0..6 {
        let expected = if f >= 3 {
            Outcome::Ran { deadline_missed: false }
        } else {
            Outcome::NoReference
        };
        assert_eq!(streamed.timings[f].outcome, expected, "frame {f}");
        assert_eq!(full.timings[f].outcome, expected, "frame {f} (--full)");
    }
    for r in 3..6 {
        let t = &streamed.timings[r];
        assert_eq!(t.ready_at, Some(r), "frame {r}'s depth is ready with frame {r}");
        assert!(
            t.capture_to_depth_ns.abs_diff(t.latency_ns) <= 1_000,
            "no lag: capture-to-depth is the latency"
        );
        let want = bits(&full_run(&model, &streamed, r));
        assert_eq!(bits(streamed.depth(r).unwrap()), want, "streamed frame {r}");
        assert_eq!(bits(full.depth(r).unwrap()), want, "--full frame {r}");
    }
}
