//! The C API from C: builds the C99 programs of `tests/c/` (with `tests/c/support.c`) with the
//! system C compiler against the static library and checks that
//! - `run_blob.c`, on the tiny exactness fixture: its single-core and 2-thread pthread runs write
//!   exactly the bytes `Engine::run_with` writes through the Rust API (single core and the
//!   runtime's `ThreadPool`);
//! - `stream_blob.c`, on the camera-stream fixture: every reference of its streams (single core,
//!   the pthread pool, and the pool skipping late references) writes exactly the bytes of the Rust
//!   `Stream`, and its own FNV-1a hashes are those of the full runs in `hashes.txt`;
//! - every error path they drive returns the status class it should, with the runtime's words.
//!
//! The static library: cargo builds this package's `staticlib` beside the rlib this test links
//! (both are crate types of the one lib target), but only `cargo build` puts it at the stable path
//! `target/<profile>/libctadepth_capi.a`. So the test runs `cargo build -p ctadepth-capi --lib`
//! itself, with the `cargo` that runs it (`CARGO`), the same profile and target directory (where
//! the directory is `debug`, as `cargo test --workspace` builds: see `cargo_build`): the lib is
//! up to date by then, so this only copies the archive, and it is the one of this very source
//! tree.
#![cfg(unix)]

mod support;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use ctadepth_runtime::workers::{SingleCore, ThreadPool};
use support::{Camera, Fixture, Result};

/// `target/<profile>` of this test binary (`target/<profile>/deps/c_program-<hash>`).
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().and_then(Path::parent).unwrap().to_path_buf()
}

/// Builds the static library with the profile of this test and returns its path.
fn static_library() -> PathBuf {
    cargo_build(&["-p", "ctadepth-capi", "--lib"]);
    let lib = profile_dir().join("libctadepth_capi.a");
    assert!(lib.is_file(), "{} is missing", lib.display());
    lib
}

/// `cargo build ARGS` with the cargo, profile and target directory of this test. Where the
/// directory is `debug` (`cargo test`'s test profile) it builds as `cargo test --workspace` does
/// (every test and binary of the workspace, so the same features, and the library's archive
/// among them): under that command everything is up to date and nothing is rebuilt.
fn cargo_build(args: &[&str]) {
    let dir = profile_dir();
    let profile = dir.file_name().unwrap().to_str().unwrap().to_string();
    let target_dir = dir.parent().unwrap();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.arg("build").arg("--target-dir").arg(target_dir);
    match profile.as_str() {
        "debug" => {
            cmd.args(["--workspace", "--lib", "--tests", "--bins", "--profile", "test"]);
        }
        "release" => {
            cmd.args(args).arg("--release");
        }
        other => {
            cmd.args(args).args(["--profile", other]);
        }
    }
    let status = cmd.current_dir(env!("CARGO_MANIFEST_DIR")).status().unwrap();
    assert!(status.success(), "cargo build {args:?} failed");
}

/// Compiles `tests/c/<program>.c` with `tests/c/support.c` (C99, warnings as errors) into `out`.
fn compile(out: &Path, program: &str) -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let sources = [
        manifest.join(format!("tests/c/{program}.c")),
        manifest.join("tests/c/support.c"),
    ];
    compile_c(out, program, &sources, &[])
}

/// Compiles `sources` (C99, warnings as errors, with `include/` and `includes` on the include
/// path) against the static library into `out/<name>`.
fn compile_c(out: &Path, name: &str, sources: &[PathBuf], includes: &[&Path]) -> PathBuf {
    let lib = static_library();
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let exe = out.join(name);
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let mut cmd = Command::new(&cc);
    cmd.args(["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-I"])
        .arg(manifest.join("include"));
    for dir in includes {
        cmd.arg("-I").arg(dir);
    }
    let output = cmd
        .args(sources)
        .arg(&lib)
        .args(["-lpthread", "-ldl", "-lm", "-o"])
        .arg(&exe)
        .output()
        .unwrap_or_else(|e| panic!("cannot run the C compiler `{cc}`: {e}"));
    assert!(
        output.status.success(),
        "{cc} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    exe
}

/// The bytes the C program wrote for run `tag`.
fn c_result(dir: &Path, tag: &str) -> Result {
    let read = |name: &str| std::fs::read(dir.join(format!("{tag}.{name}"))).unwrap();
    Result {
        inverse_depth: read("inverse_depth.f32"),
        depth: read("depth.f32"),
        poses: read("poses.f32"),
        pose_offsets: read("pose_offsets.i32"),
    }
}

/// The status of every `check NAME STATUS MESSAGE` line, with its message.
fn checks(stdout: &str) -> HashMap<String, (String, String)> {
    stdout
        .lines()
        .filter_map(|l| l.strip_prefix("check "))
        .map(|l| {
            let mut it = l.splitn(3, ' ');
            let name = it.next().unwrap().to_string();
            let status = it.next().unwrap_or("").to_string();
            (name, (status, it.next().unwrap_or("").to_string()))
        })
        .collect()
}

#[test]
fn c_program_matches_the_rust_api_and_reports_every_error_path() {
    let f = Fixture::load();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("capi-c-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let exe = compile(&dir, "run_blob");

    let blob = dir.join("tiny.ctd");
    std::fs::write(&blob, f.blob()).unwrap();
    let mut cmd = Command::new(&exe);
    cmd.arg(&blob).arg(&f.intrinsics_text).arg(&dir);
    for (o, rgb) in &f.frames {
        let p = dir.join(format!("frame{o}.u8"));
        std::fs::write(&p, rgb).unwrap();
        cmd.arg(format!("{o}={}", p.display()));
    }
    let output = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "run_blob failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );

    // Exactness: both C runs equal both Rust runs, byte for byte.
    let single = support::rust_run(&f, &SingleCore);
    let pool = ThreadPool::new(2).unwrap();
    assert_eq!(
        support::rust_run(&f, &pool),
        single,
        "the Rust API differs between worker counts"
    );
    let (h, w) = f.size;
    assert_eq!(single.inverse_depth.len(), 4 * h * w);
    assert!(!single.poses.is_empty(), "the fixture returns poses");
    for tag in ["single", "threads"] {
        let c = c_result(&dir, tag);
        assert!(
            c.inverse_depth == single.inverse_depth,
            "{tag}: inverse depth differs from the Rust API"
        );
        assert!(c.depth == single.depth, "{tag}: depth differs from the Rust API");
        assert_eq!(c.poses, single.poses, "{tag}: poses differ from the Rust API");
        assert_eq!(c.pose_offsets, single.pose_offsets, "{tag}: pose offsets differ");
    }

    // Error paths: the status of each, and words of the message where the runtime gives one.
    let model = ctadepth_runtime::model::Model::parse(f.blob()).unwrap();
    let mut offsets: Vec<i32> = model.header().frames.iter().map(|f| f.0).collect();
    offsets.sort_unstable();
    let listed = offsets.iter().map(i32::to_string).collect::<Vec<_>>().join(", ");
    let missing = format!(
        "{} frames given, the model takes {}: one per frame offset (the model's frame offsets: {listed})",
        offsets.len() - 1,
        offsets.len()
    );
    let unknown = format!("frames[0] has offset 1000, which is not one of the model's frame offsets ({listed})");
    expect_checks(&stdout, &expected_run_checks(&missing, &unknown));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every check line of `stdout` has the status and message words of `expect`, and there is no
/// other.
fn expect_checks(stdout: &str, expect: &[(&str, &str, &str)]) {
    let got = checks(stdout);
    for &(name, status, words) in expect {
        let (s, m) = got.get(name).unwrap_or_else(|| panic!("no check {name} in:\n{stdout}"));
        assert_eq!(s, status, "check {name}: {m}");
        assert!(
            m.contains(words),
            "check {name}: message {m:?} should contain {words:?}"
        );
    }
    assert_eq!(got.len(), expect.len(), "unexpected checks in:\n{stdout}");
}

/// The check lines of `run_blob.c`, with the messages that name the blob's frame offsets.
fn expected_run_checks<'a>(missing: &'a str, unknown: &'a str) -> Vec<(&'static str, &'static str, &'a str)> {
    vec![
        ("parse_null_blob", "CTADEPTH_ERR_NULL_POINTER", "`blob` is NULL"),
        ("parse_null_model", "CTADEPTH_ERR_NULL_POINTER", "`model` is NULL"),
        ("parse_truncated", "CTADEPTH_ERR_BAD_BLOB", "truncated"),
        ("parse_empty", "CTADEPTH_ERR_BAD_BLOB", "shorter than"),
        ("parse_misaligned", "CTADEPTH_ERR_BLOB_MISALIGNED", "64"),
        ("parse_corrupt", "CTADEPTH_ERR_BAD_BLOB", "CRC"),
        ("parse_version", "CTADEPTH_ERR_UNSUPPORTED_VERSION", "version 99"),
        ("message_cut", "CTADEPTH_OK", "7"),
        ("query_unparsed", "CTADEPTH_ERR_NOT_PARSED", ""),
        ("query_after_failed_parse", "CTADEPTH_ERR_NOT_PARSED", ""),
        ("query_null_model", "CTADEPTH_ERR_NULL_POINTER", ""),
        ("parse", "CTADEPTH_OK", ""),
        ("query_null_out", "CTADEPTH_ERR_NULL_POINTER", ""),
        ("query_small_buffer", "CTADEPTH_ERR_BUFFER_TOO_SMALL", ""),
        ("query_small_buffer_count", "CTADEPTH_OK", "4"),
        ("query_count_only", "CTADEPTH_OK", ""),
        ("run_null_model", "CTADEPTH_ERR_NULL_POINTER", "`model` is NULL"),
        ("run_unparsed", "CTADEPTH_ERR_NOT_PARSED", "ctadepth_model_parse"),
        ("run_null_frame", "CTADEPTH_ERR_NULL_POINTER", "rgb"),
        ("run_null_arena", "CTADEPTH_ERR_NULL_POINTER", "`arena` is NULL"),
        ("run_null_output", "CTADEPTH_ERR_NULL_POINTER", "`output.depth` is NULL"),
        ("arena_small", "CTADEPTH_ERR_ARENA_TOO_SMALL", "the blob needs"),
        (
            "arena_misaligned",
            "CTADEPTH_ERR_ARENA_MISALIGNED",
            "which is not a multiple of 16",
        ),
        ("frames_missing", "CTADEPTH_ERR_FRAMES", missing),
        (
            "frames_duplicate",
            "CTADEPTH_ERR_FRAMES",
            "frames[0] and frames[1] both have offset",
        ),
        ("frames_unknown", "CTADEPTH_ERR_FRAMES", unknown),
        ("frames_too_many", "CTADEPTH_ERR_FRAMES", "10 frames"),
        (
            "frame_size",
            "CTADEPTH_ERR_FRAME_SIZE",
            "has 82943 bytes, the model takes 82944 (H x W x 3",
        ),
        (
            "frame_size_in_arena",
            "CTADEPTH_ERR_OVERLAP",
            "`arena` and `frames[i].rgb` share bytes",
        ),
        ("output_size", "CTADEPTH_ERR_OUTPUT_SIZE", "H x W"),
        ("output_misaligned", "CTADEPTH_ERR_OUTPUT_MISALIGNED", "`output.depth`"),
        ("overlap_outputs", "CTADEPTH_ERR_OVERLAP", "share bytes"),
        ("overlap_arena_output", "CTADEPTH_ERR_OVERLAP", "`arena`"),
        ("intrinsics_zero_focal", "CTADEPTH_ERR_BAD_INTRINSICS", "focal length"),
        ("intrinsics_nan", "CTADEPTH_ERR_BAD_INTRINSICS", "finite"),
        ("kernel_choice", "CTADEPTH_ERR_KERNEL_CHOICE", "99"),
        ("kernel_unavailable", "CTADEPTH_ERR_KERNEL_UNAVAILABLE", "lacks"),
        ("workers_zero", "CTADEPTH_ERR_WORKERS", "count 0"),
        ("workers_too_many", "CTADEPTH_ERR_WORKERS", "this run takes 1 to"),
        ("workers_no_run", "CTADEPTH_ERR_WORKERS", "no run function"),
        ("workers_skip", "CTADEPTH_ERR_WORKERS", "contract"),
        ("workers_bad_index", "CTADEPTH_ERR_WORKERS", "contract"),
        ("workers_repeat", "CTADEPTH_ERR_WORKERS", "contract"),
        ("failed_run_pose_count", "CTADEPTH_OK", "0"),
    ]
}

/// The `stream MODE reference R ...` lines of `stdout`, by mode, as `hashes.txt` lines.
fn stream_hashes(stdout: &str) -> HashMap<String, Vec<String>> {
    let mut by_mode: HashMap<String, Vec<String>> = HashMap::new();
    for l in stdout.lines().filter_map(|l| l.strip_prefix("stream ")) {
        if let Some((mode, rest)) = l.split_once(' ') {
            if rest.starts_with("reference ") {
                by_mode.entry(mode.to_string()).or_default().push(rest.to_string());
            }
        }
    }
    by_mode
}

#[test]
fn c_stream_matches_the_rust_stream_and_the_full_run_hashes_and_reports_every_error_path() {
    let f = Fixture::load();
    let cam = Camera::load(f.size);
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("capi-stream-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let exe = compile(&dir, "stream_blob");

    let blob = dir.join("tiny.ctd");
    std::fs::write(&blob, f.blob()).unwrap();
    // A format-2 blob (the fuzz seed): it runs in full but has no stream plan.
    let no_plan = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/run/micro.ctd");
    let output = Command::new(&exe)
        .arg(&blob)
        .arg(&no_plan)
        .arg(&cam.intrinsics_text)
        .arg(&cam.frames_path)
        .arg(&dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "stream_blob failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );

    // The Rust stream on one core and on the runtime's pool: the same bytes, and the full runs'
    // hashes.
    let single = support::rust_stream(&f, &cam, &SingleCore);
    let pool = ThreadPool::new(2).unwrap();
    assert!(
        support::rust_stream(&f, &cam, &pool) == single,
        "the Rust stream differs between worker counts"
    );
    let lines: Vec<String> = single.iter().map(|(r, res)| support::hash_line(*r, res)).collect();
    assert_eq!(
        lines, cam.hashes,
        "the Rust stream differs from the full runs of hashes.txt"
    );
    let model = ctadepth_runtime::model::Model::parse(f.blob()).unwrap();
    // The stream start rule (capi/README.md): offsets min..=max, the first reference is frame
    // -min, ready once max - min + 1 frames are encoded; each later frame readies one more.
    let offsets: Vec<i32> = model.header().frames.iter().map(|f| f.0).collect();
    let (min, max) = (*offsets.iter().min().unwrap(), *offsets.iter().max().unwrap());
    assert_eq!(max - min + 1, 4, "the C program's checks assume a span of four frames");
    let lag = max.max(0) as u64;
    let first = (-min) as u64;
    let refs: Vec<u64> = single.iter().map(|(r, _)| *r).collect();
    assert_eq!(
        refs,
        (first..cam.frames.len() as u64 - lag).collect::<Vec<_>>(),
        "every reference of the camera"
    );

    let c_hashes = stream_hashes(&stdout);
    for (mode, late) in [("single", false), ("threads", false), ("late", true)] {
        // "late" skips the odd references (their deadline passed) and runs the others.
        let expected: Vec<&(u64, Result)> = single.iter().filter(|(r, _)| !late || r % 2 == 0).collect();
        let expected_hashes: Vec<String> = expected.iter().map(|(r, res)| support::hash_line(*r, res)).collect();
        assert_eq!(
            c_hashes.get(mode),
            Some(&expected_hashes),
            "{mode}: the C program's own hashes differ from hashes.txt"
        );
        for (r, rust) in expected {
            let c = c_result(&dir, &format!("{mode}.{r}"));
            assert!(c == *rust, "{mode}: reference {r} differs from the Rust stream");
        }
        if late {
            assert!(stdout.contains("skip late reference 3"), "{stdout}");
            assert!(
                !dir.join("late.3.depth.f32").exists(),
                "a skipped reference wrote outputs"
            );
        }
    }

    let start = format!("frames {} reference {}", max - min + 1, -min);
    let plan = model.stream_plan().unwrap();
    // After the camera's frames the ring holds the newest `slots`; reference 3's first frame in
    // the program's order that fell out names the refusal.
    let oldest_cached = cam.frames.len() as i64 - plan.slots as i64;
    let evicted = offsets
        .iter()
        .map(|&o| 3 + o as i64)
        .find(|&f| f < oldest_cached)
        .expect("reference 3 reads an evicted frame");
    let evicted = format!("camera frame {evicted} ");
    let lag_text = lag.to_string();
    let ready_after_broken = (3 - lag).to_string();
    let cache = plan.cache_bytes();
    assert!(cache > 0 && cache < model.arena_bytes());
    let cache = cache.to_string();
    let expect: Vec<(&str, &str, &str)> = vec![
        ("stream_start", "CTADEPTH_OK", start.as_str()),
        ("cache_bytes", "CTADEPTH_OK", cache.as_str()),
        ("cache_bytes_no_plan", "CTADEPTH_OK", "0"),
        ("init_no_plan", "CTADEPTH_ERR_NO_STREAM_PLAN", ""),
        ("init_null_model", "CTADEPTH_ERR_NULL_POINTER", ""),
        ("init_unparsed", "CTADEPTH_ERR_NOT_PARSED", ""),
        ("init_null_stream", "CTADEPTH_ERR_NULL_POINTER", ""),
        ("init_misaligned", "CTADEPTH_ERR_STORAGE_MISALIGNED", ""),
        ("ready_after_failed_init", "CTADEPTH_ERR_NOT_PARSED", ""),
        ("encode_uninit", "CTADEPTH_ERR_NOT_PARSED", "ctadepth_stream_init"),
        ("ready_uninit", "CTADEPTH_ERR_NOT_PARSED", ""),
        ("ready_empty", "CTADEPTH_OK", "0"),
        ("ready_null_out", "CTADEPTH_ERR_NULL_POINTER", ""),
        ("lag", "CTADEPTH_OK", lag_text.as_str()),
        ("encode_null_rgb", "CTADEPTH_ERR_NULL_POINTER", "`rgb` is NULL"),
        ("encode_null_stream", "CTADEPTH_ERR_NULL_POINTER", "`stream` is NULL"),
        (
            "encode_frame_size",
            "CTADEPTH_ERR_FRAME_SIZE",
            "the camera frame has 82943 bytes, the model takes 82944 (H x W x 3 = 96 x 288 x 3",
        ),
        ("encode_arena_small", "CTADEPTH_ERR_ARENA_TOO_SMALL", "the blob needs"),
        (
            "encode_arena_misaligned",
            "CTADEPTH_ERR_ARENA_MISALIGNED",
            "which is not a multiple of 16 (the alignment ctadepth_model_arena gives)",
        ),
        ("encode_overlap_rgb_arena", "CTADEPTH_ERR_OVERLAP", "`rgb`"),
        (
            "encode_overlap_stream_arena",
            "CTADEPTH_ERR_OVERLAP",
            "`stream` and `arena`",
        ),
        ("encode_other_model", "CTADEPTH_ERR_STREAM_MISMATCH", "another blob"),
        ("refused_frames_not_counted", "CTADEPTH_OK", "0"),
        ("ready_before_start", "CTADEPTH_OK", "0"),
        ("run_not_yet_encoded", "CTADEPTH_ERR_NOT_CACHED", "camera frame 3 "),
        ("run_before_first_frame", "CTADEPTH_ERR_NOT_CACHED", "camera frame -"),
        ("encode_other_arena", "CTADEPTH_ERR_STREAM_MISMATCH", "another arena"),
        ("run_other_arena", "CTADEPTH_ERR_STREAM_MISMATCH", "another arena"),
        ("encode_workers_broken", "CTADEPTH_ERR_WORKERS", "contract"),
        ("broken_frame_sequence", "CTADEPTH_OK", "3"),
        ("ready_after_broken", "CTADEPTH_OK", ready_after_broken.as_str()),
        ("run_needs_broken_frame", "CTADEPTH_ERR_NOT_CACHED", "camera frame 3 "),
        ("run_after_broken", "CTADEPTH_OK", ""),
        ("run_null_output", "CTADEPTH_ERR_NULL_POINTER", "`output.depth` is NULL"),
        ("run_bad_intrinsics", "CTADEPTH_ERR_BAD_INTRINSICS", "focal length"),
        ("run_arena_small", "CTADEPTH_ERR_ARENA_TOO_SMALL", "the blob needs"),
        ("run_uninit", "CTADEPTH_ERR_NOT_PARSED", "ctadepth_stream_init"),
        ("run_workers_broken", "CTADEPTH_ERR_WORKERS", "contract"),
        ("failed_run_pose_count", "CTADEPTH_OK", "0"),
        ("run_after_failed_run", "CTADEPTH_OK", ""),
        ("run_evicted", "CTADEPTH_ERR_NOT_CACHED", "not in the stream's cache"),
        ("late_reference_evicted", "CTADEPTH_ERR_NOT_CACHED", evicted.as_str()),
    ];
    expect_checks(&stdout, &expect);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_example_streams_the_camera_fixture_with_a_static_arena_sized_by_inspect_c_header() {
    let f = Fixture::load();
    let cam = Camera::load(f.size);
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("capi-example-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let blob = dir.join("tiny.ctd");
    std::fs::write(&blob, f.blob()).unwrap();
    // model.h as `ctadepth inspect BLOB --c-header model.h` writes it (the CLI calls this
    // function; tests/suite/cli.rs runs the command itself).
    let header = dir.join("model.h");
    let model = ctadepth_runtime::model::Model::parse(f.blob()).unwrap();
    let text = ctadepth_capi::c_header::render(
        &model,
        f.blob().len(),
        "tiny.ctd",
        ctadepth_capi::c_header::DEFAULT_PREFIX,
    );
    std::fs::write(&header, text).unwrap();
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let exe = compile_c(
        &dir,
        "depth_camera",
        &[manifest.join("examples/depth_camera.c")],
        &[dir.as_path()],
    );
    let output = Command::new(&exe)
        .arg(&blob)
        .arg(&cam.frames_path)
        .arg(&cam.intrinsics_text)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "depth_camera failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    // Its stream is the full runs of hashes.txt, one reference per frame from the first on.
    let streamed: Vec<&str> = stdout.lines().filter(|l| l.starts_with("reference ")).collect();
    assert_eq!(streamed, cam.hashes, "the example's stream differs from hashes.txt");
    // Its full run of the first reference is the stream's.
    let full = stdout.lines().find_map(|l| l.strip_prefix("full ")).unwrap();
    assert_eq!(full, cam.hashes[0], "the full run differs from the stream");
    let offsets: Vec<i32> = model.header().frames.iter().map(|f| f.0).collect();
    let (min, max) = (*offsets.iter().min().unwrap(), *offsets.iter().max().unwrap());
    let start = format!("first reference {} after {} frames", -min, max - min + 1);
    assert!(stdout.contains(&start), "{start:?} missing in:\n{stdout}");
    for error in [
        "error CTADEPTH_ERR_FRAME_SIZE: the camera frame has 82943 bytes",
        "error CTADEPTH_ERR_NOT_CACHED: ",
        "error CTADEPTH_ERR_FRAMES: frames[0] and frames[1] both have offset",
    ] {
        assert!(stdout.contains(error), "missing {error:?} in:\n{stdout}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
