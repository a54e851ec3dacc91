//! The C API from C: builds `tests/c/run_blob.c` with the system C compiler against the static
//! library, runs it on the tiny exactness fixture and checks that
//! - its single-core and 2-thread pthread runs write exactly the bytes `Engine::run_with` writes
//!   through the Rust API (single core and the runtime's `ThreadPool`);
//! - every error path it drives returns the status class it should, with the runtime's words.
//!
//! The static library: cargo builds this package's `staticlib` beside the rlib this test links
//! (both are crate types of the one lib target), but only `cargo build` puts it at the stable path
//! `target/<profile>/libctadepth_capi.a`. So the test runs `cargo build -p ctadepth-capi --lib`
//! itself, with the `cargo` that runs it (`CARGO`), the same profile and target directory: the lib
//! is up to date by then, so this only links, and the archive is the one of this very source tree.
#![cfg(unix)]

mod support;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use ctadepth_runtime::workers::{SingleCore, ThreadPool};
use support::{Fixture, Result};

/// `target/<profile>` of this test binary (`target/<profile>/deps/c_program-<hash>`).
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().and_then(Path::parent).unwrap().to_path_buf()
}

/// Builds the static library with the profile of this test and returns its path.
fn static_library() -> PathBuf {
    let dir = profile_dir();
    let profile = dir.file_name().unwrap().to_str().unwrap().to_string();
    let target_dir = dir.parent().unwrap();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.args(["build", "-p", "ctadepth-capi", "--lib", "--target-dir"])
        .arg(target_dir);
    match profile.as_str() {
        "debug" => {}
        "release" => {
            cmd.arg("--release");
        }
        other => {
            cmd.args(["--profile", other]);
        }
    }
    let status = cmd.current_dir(env!("CARGO_MANIFEST_DIR")).status().unwrap();
    assert!(status.success(), "cargo build of the static library failed");
    let lib = dir.join("libctadepth_capi.a");
    assert!(lib.is_file(), "{} is missing", lib.display());
    lib
}

/// Compiles `tests/c/run_blob.c` (C99, warnings as errors) into `out`.
fn compile(out: &Path) -> PathBuf {
    let lib = static_library();
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let exe = out.join("run_blob");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let output = Command::new(&cc)
        .args(["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-I"])
        .arg(manifest.join("include"))
        .arg(manifest.join("tests/c/run_blob.c"))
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
    let exe = compile(&dir);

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
    let got = checks(&stdout);
    let expect: &[(&str, &str, &str)] = &[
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
        ("arena_misaligned", "CTADEPTH_ERR_ARENA_MISALIGNED", "aligned"),
        ("frames_missing", "CTADEPTH_ERR_FRAMES", "frame offsets"),
        ("frames_duplicate", "CTADEPTH_ERR_FRAMES", "frame offsets"),
        ("frames_unknown", "CTADEPTH_ERR_FRAMES", "frame offsets"),
        ("frames_too_many", "CTADEPTH_ERR_FRAMES", "10 frames"),
        ("frame_size", "CTADEPTH_ERR_FRAME_SIZE", "H x W x 3"),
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
    ];
    for &(name, status, words) in expect {
        let (s, m) = got.get(name).unwrap_or_else(|| panic!("no check {name} in:\n{stdout}"));
        assert_eq!(s, status, "check {name}: {m}");
        assert!(
            m.contains(words),
            "check {name}: message {m:?} should contain {words:?}"
        );
    }
    assert_eq!(got.len(), expect.len(), "unexpected checks in:\n{stdout}");
    std::fs::remove_dir_all(&dir).unwrap();
}
