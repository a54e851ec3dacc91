//! Weight scrubbing on the exactness fixture's blob: a clean blob passes every slice in turn and
//! a full scrub covers every byte; a bit flipped anywhere (header, program, weights) after the
//! scrubber was made is found by the step of the slice that holds it, within one full scrub, and
//! no other slice fails; bad slice counts are refused.

mod support;

use ctadepth_runtime::model::Model;
use ctadepth_runtime::scrub::{ScrubError, Scrubber, MAX_SCRUB_SLICES};
use support::fixture::Exact;
use support::rng::Rng;

#[test]
fn a_clean_blob_passes_every_slice_round_robin() {
    let exact = Exact::load();
    let model = Model::parse(exact.blob()).unwrap();
    for n in [1, 7, 64, MAX_SCRUB_SLICES] {
        let mut s = Scrubber::new(&model, n).unwrap();
        assert_eq!(s.slices(), n);
        assert!(s.slices() * s.slice_bytes() >= exact.blob().len());
        assert!((s.slices() - 1) * s.slice_bytes() < exact.blob().len());
        for round in 0..2 {
            for i in 0..n {
                assert_eq!(s.step(exact.blob()), Ok(i), "round {round}");
            }
        }
    }
}

#[test]
fn a_flipped_bit_is_found_within_one_scrub_at_its_slice() {
    let exact = Exact::load();
    let model = Model::parse(exact.blob()).unwrap();
    let n = 64;
    let scrubber = Scrubber::new(&model, n).unwrap();
    let len = exact.blob().len();
    let mut rng = Rng::new(7);
    // The header's first and last byte, the program's first, and random bytes everywhere.
    let mut at: Vec<usize> = vec![0, 63, 64, len - 1];
    at.extend((0..40).map(|_| rng.u32() as usize % len));
    for &byte in &at {
        let mut blob = exact.blob().to_vec();
        blob[byte] ^= 1 << (rng.u32() % 8);
        let mut s = scrubber.clone();
        let mut found = None;
        for _ in 0..n {
            match s.step(&blob) {
                Ok(_) => {}
                Err(e) => {
                    found = Some(e);
                    break;
                }
            }
        }
        let want = byte / scrubber.slice_bytes();
        match found {
            Some(ScrubError::Slice { slice, start, end }) => {
                assert_eq!(slice, want, "byte {byte}");
                assert!((start..end).contains(&byte));
            }
            other => panic!("byte {byte}: {other:?}"),
        }
        // It stays on the failed slice; every other slice still passes.
        assert_eq!(s.next_slice(), want);
        for i in (0..n).filter(|&i| i != want) {
            assert_eq!(scrubber.check(&blob, i), Ok(()), "byte {byte} slice {i}");
        }
    }
}

#[test]
fn bad_slice_counts_and_a_changed_length_are_refused() {
    let exact = Exact::load();
    let model = Model::parse(exact.blob()).unwrap();
    for n in [0, MAX_SCRUB_SLICES + 1] {
        assert_eq!(
            Scrubber::new(&model, n).map(|_| ()),
            Err(ScrubError::SliceCount { requested: n })
        );
    }
    let s = Scrubber::new(&model, 8).unwrap();
    let short = &exact.blob()[..exact.blob().len() - 1];
    assert!(matches!(s.check(short, 0), Err(ScrubError::Slice { slice: 0, .. })));
    assert!(matches!(
        s.check(exact.blob(), 8),
        Err(ScrubError::Slice { slice: 8, .. })
    ));
}
