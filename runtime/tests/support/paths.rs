//! Checking part kernels over every kernel path this CPU runs (`Kernels::available()`): the
//! SIMD paths are reached only through their tables (`Kernels::table()`), never by ISA name.
//!
//! A check of a `*_cases` module takes the paths to compare, `&[Kernels]`, and compares each
//! path's part kernel, over parts split at arbitrary points, with the reference's full call, byte
//! for byte. [`property`] runs such a check as a proptest twice: on the reference's part variants
//! alone (`cases(n)` values, fewer under emulation) and on every SIMD path together (`n` values);
//! deterministic tests pass [`all_paths`] (the reference's part variants and every SIMD path).

use core::fmt::Debug;
use core::ops::Range;
use std::panic::Location;

use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::kernels::table::PartResult;
use ctadepth_runtime::kernels::{Buffer, KernelError};
use proptest::strategy::Strategy;
use proptest::test_runner::{Config, FileFailurePersistence, TestRunner};

use super::cases;

/// The name of the running test (libtest names each test's thread after it).
fn test_name() -> String {
    std::thread::current().name().unwrap_or("test").to_owned()
}

fn names(paths: &[Kernels]) -> String {
    paths.iter().map(Kernels::name).collect::<Vec<_>>().join(", ")
}

/// The SIMD paths this CPU runs (every path of `Kernels::available()` but the reference), after
/// printing them: `<test>: paths tested: avx2`, or `<test>: no SIMD path on this CPU: reference
/// part variants only`.
pub fn simd_paths() -> Vec<Kernels> {
    let simd: Vec<Kernels> = Kernels::available().filter(|k| !k.is_reference()).collect();
    if simd.is_empty() {
        println!(
            "{}: no SIMD path on this CPU: reference part variants only",
            test_name()
        );
    } else {
        println!("{}: paths tested: {}", test_name(), names(&simd));
    }
    simd
}

/// Every path this CPU runs, the reference first, after printing them as [`simd_paths`] does.
pub fn all_paths() -> Vec<Kernels> {
    let simd = simd_paths();
    std::iter::once(Kernels::REFERENCE).chain(simd).collect()
}

/// The proptest case count of a comparison of SIMD paths with the reference: the count the x86-64
/// file had on x86-64 and the Arm64 file on Arm64 (never reduced under emulation, where only these
/// run for NEON and the dot product).
pub fn per_arch((x86, arm64): (u32, u32)) -> u32 {
    if cfg!(target_arch = "aarch64") {
        arm64
    } else {
        x86
    }
}

/// Runs `test` on `cases` values of `strategy` (proptest: shrinking, and the failures kept in
/// `<file stem>.proptest-regressions` beside `file`), panicking with the minimal failing value.
pub fn run<S>(file: &'static str, cases: u32, strategy: &S, test: impl Fn(&S::Value))
where
    S: Strategy,
    S::Value: Debug,
{
    let config = Config {
        cases,
        source_file: Some(file),
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource("proptest-regressions"))),
        ..Config::default()
    };
    let mut runner = TestRunner::new(config);
    if let Err(e) = runner.run(strategy, |v| {
        test(&v);
        Ok(())
    }) {
        panic!("{e}\n{runner}");
    }
}

/// One property of a part kernel: `check(value, paths)` compares each of `paths` with the
/// reference's full call on one value of `strategy`. It runs on the reference's part variants
/// alone (`cases(n)` values), then on every SIMD path of this CPU together (`n` values; skipped
/// with a note where there is none), `n` from `counts` by [`per_arch`].
#[track_caller]
pub fn property<S>(counts: (u32, u32), strategy: S, check: impl Fn(&S::Value, &[Kernels]))
where
    S: Strategy,
    S::Value: Debug,
{
    let file = Location::caller().file();
    let n = per_arch(counts);
    run(file, cases(n), &strategy, |v| check(v, &[Kernels::REFERENCE]));
    let simd = simd_paths();
    if !simd.is_empty() {
        run(file, n, &strategy, |v| check(v, &simd));
    }
}

/// `total` split into consecutive parts at the (sorted) cut points `cuts % (total + 1)`; empty
/// parts are kept.
pub fn parts(total: usize, cuts: &[usize]) -> Vec<Range<usize>> {
    let mut c: Vec<usize> = cuts.iter().map(|&x| x % (total + 1)).collect();
    c.sort_unstable();
    let mut out = Vec::new();
    let mut start = 0;
    for &x in &c {
        out.push(start..x);
        start = x;
    }
    out.push(start..total);
    out
}

/// Runs `run(part, out_part)` on every part of `0..total` (rows of `width` values, into outputs
/// filled with `T::default()`) and checks that each succeeds and that together they hold the bytes
/// of `full`, the reference's full output.
pub fn check_parts<T: Copy + PartialEq + Debug + Default>(
    what: &str,
    total: usize,
    width: usize,
    cuts: &[usize],
    full: &[T],
    mut run: impl FnMut(Range<usize>, &mut [T]) -> PartResult,
) {
    let mut joined = Vec::with_capacity(full.len());
    for part in parts(total, cuts) {
        let mut out = vec![T::default(); part.len() * width];
        assert_eq!(run(part.clone(), &mut out), Ok(()), "{what}: part {part:?}");
        joined.extend_from_slice(&out);
    }
    assert_eq!(joined.len(), full.len(), "{what}");
    if joined != full {
        let i = joined.iter().zip(full).position(|(a, b)| a != b).unwrap_or(0);
        panic!(
            "{what}: first difference at {i} (row {}, column {}): got {:?}, want {:?}",
            i / width.max(1),
            i % width.max(1),
            joined[i],
            full[i]
        );
    }
}

/// [`check_parts`] for every path of `paths` and every split of `splits` (cut points):
/// `run(path, part, out_part)` on the parts, against `full`.
pub fn check_paths<T: Copy + PartialEq + Debug + Default>(
    what: &str,
    paths: &[Kernels],
    (total, width): (usize, usize),
    splits: &[&[usize]],
    full: &[T],
    run: impl Fn(Kernels, Range<usize>, &mut [T]) -> PartResult,
) {
    for &k in paths {
        let name = format!("{what} {}", k.name());
        for cuts in splits {
            check_parts(&name, total, width, cuts, full, |r, o| run(k, r, o));
        }
    }
}

/// Every path of `paths` refuses a call with the error `want` and leaves its output (`len`
/// values of `fill`) as it was: `call(path, out)` is the call on one path.
pub fn refuses<T: Copy + PartialEq + Debug>(
    what: &str,
    paths: &[Kernels],
    want: KernelError,
    (len, fill): (usize, T),
    call: impl Fn(Kernels, &mut [T]) -> PartResult,
) {
    for &k in paths {
        let mut out = vec![fill; len];
        assert_eq!(call(k, &mut out), Err(want), "{what}: {}", k.name());
        assert!(out.iter().all(|&x| x == fill), "{what}: {} wrote output", k.name());
    }
}

/// Every path of `paths` gives the reference's result on a call (`call(path, out)`, into outputs
/// of `len` values of `fill`): where that is an error, leaving its output as it was; where it
/// succeeds, with the reference's bytes. Returns the reference's result.
pub fn same_as_reference<T: Copy + PartialEq + Debug>(
    what: &str,
    paths: &[Kernels],
    (len, fill): (usize, T),
    call: impl Fn(Kernels, &mut [T]) -> PartResult,
) -> PartResult {
    let mut want_out = vec![fill; len];
    let want = call(Kernels::REFERENCE, &mut want_out);
    if want.is_err() {
        assert!(
            want_out.iter().all(|&x| x == fill),
            "{what}: the reference wrote output on error"
        );
    }
    for &k in paths {
        let mut out = vec![fill; len];
        let got = call(k, &mut out);
        assert_eq!(got, want, "{what}: {}", k.name());
        if want.is_err() {
            assert!(
                out.iter().all(|&x| x == fill),
                "{what}: {} wrote output on error",
                k.name()
            );
        } else {
            assert!(out == want_out, "{what}: {} output differs", k.name());
        }
    }
    want
}

/// The faults of one call (`tests/paths/elementwise.rs`, `tests/paths/movement.rs`): the
/// reference's full call (`full(out)`) and its part `0..len` (`part(REFERENCE, 0..len, out)`, into
/// outputs of `full_len` values) fail alike or give the same bytes, and every path's part on
/// `range` gives the reference part's result ([`same_as_reference`], outputs of `out_len`).
pub fn same_faults<T: Copy + PartialEq + Debug>(
    what: &str,
    paths: &[Kernels],
    sentinel: T,
    (len, range, out_len, full_len): (usize, Range<usize>, usize, usize),
    full: impl FnOnce(&mut [T]) -> PartResult,
    part: impl Fn(Kernels, Range<usize>, &mut [T]) -> PartResult,
) {
    let mut o1 = vec![sentinel; full_len];
    let want = full(&mut o1);
    let mut o2 = vec![sentinel; full_len];
    assert_eq!(
        part(Kernels::REFERENCE, 0..len, &mut o2),
        want,
        "{what}: full vs part 0..len"
    );
    if want.is_err() {
        assert!(
            o2.iter().all(|&x| x == sentinel),
            "{what}: part 0..len wrote output on error"
        );
    } else {
        assert!(o1 == o2, "{what}: full vs part 0..len");
    }
    let _ = same_as_reference(what, paths, (out_len, sentinel), |k, o| part(k, range.clone(), o));
}

/// The error of a part `start..end` that is not inside `0..total`.
pub fn part_range(start: usize, end: usize, total: usize) -> KernelError {
    KernelError::PartRange { start, end, total }
}

/// The error of a buffer of `actual` values where the call needs `expected`.
pub fn buffer_len(buffer: Buffer, expected: usize, actual: usize) -> KernelError {
    KernelError::BufferLength {
        buffer,
        expected,
        actual,
    }
}
