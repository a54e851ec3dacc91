//! Weight scrubbing: finding a bit flip in the blob (in flash, after boot) while the ECU runs, in
//! bounded slices.
//!
//! `Model::parse` checks the blob's CRC once, at boot. A [`Scrubber`] then splits the blob into
//! `n` slices of at most [`Scrubber::slice_bytes`] bytes, keeps the CRC-32 of each (computed when
//! it is made, in the same pass that re-checks the whole blob against its header's CRC, so the
//! slice CRCs describe the blob that parse accepted), and re-checks one slice per
//! [`Scrubber::step`], round robin. A flip anywhere in the blob (header, program, weights) is
//! therefore found within `n` steps of happening: call `step` once per frame and a full scrub
//! takes `n` frames. The cost of a step is one CRC-32 of a slice: the time of
//! `crc32fast::hash` on `slice_bytes` bytes (about 8 MB / 64 = 126 KB for the bundled tiny blob).
//!
//! No heap: the CRCs live in the scrubber (`MAX_SCRUB_SLICES` of them, 4 bytes each).

use crate::format::{body_checksum, HEADER_LEN};
use crate::model::Model;

/// Most slices a [`Scrubber`] splits a blob into.
pub const MAX_SCRUB_SLICES: usize = 256;

/// What a scrub found wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScrubError {
    /// A slice count of 0 or above [`MAX_SCRUB_SLICES`].
    SliceCount {
        /// The count asked for.
        requested: usize,
    },
    /// The blob no longer has the CRC its header records (it changed after `Model::parse`).
    Blob,
    /// Slice `slice` (blob bytes `start..end`) no longer has the CRC it had when the scrubber
    /// was made: the blob changed there.
    Slice {
        /// The slice's index.
        slice: usize,
        /// Its first byte in the blob.
        start: usize,
        /// One past its last byte.
        end: usize,
    },
}

impl core::fmt::Display for ScrubError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::SliceCount { requested } => {
                write!(f, "a scrubber takes 1 to {MAX_SCRUB_SLICES} slices, not {requested}")
            }
            Self::Blob => write!(f, "the blob no longer matches the CRC in its header"),
            Self::Slice { slice, start, end } => write!(
                f,
                "scrub slice {slice} (blob bytes {start}..{end}) changed since boot: the blob is corrupted"
            ),
        }
    }
}

impl core::error::Error for ScrubError {}

/// The per-slice CRCs of one blob and the next slice to check (see the module docs).
#[derive(Clone, Debug)]
pub struct Scrubber {
    crcs: heapless::Vec<u32, MAX_SCRUB_SLICES>,
    slice_bytes: usize,
    len: usize,
    next: usize,
}

impl Scrubber {
    /// The scrubber of `model`'s blob in `slices` slices (1 to [`MAX_SCRUB_SLICES`]); fails if the
    /// blob no longer has its header's CRC.
    pub fn new(model: &Model<'_>, slices: usize) -> Result<Self, ScrubError> {
        if slices == 0 || slices > MAX_SCRUB_SLICES {
            return Err(ScrubError::SliceCount { requested: slices });
        }
        let bytes = model.view().bytes();
        let slice_bytes = bytes.len().div_ceil(slices).max(1);
        let header = model.view().header();
        let mut crcs = heapless::Vec::new();
        for chunk in bytes.chunks(slice_bytes) {
            // At most `slices` chunks: `slice_bytes · slices ≥ len`.
            let _ = crcs.push(crc32fast::hash(chunk));
        }
        // The whole body again, as parse checked it, so the slice CRCs are of the accepted blob.
        let body = bytes.get(HEADER_LEN..).unwrap_or(&[]);
        if body_checksum(header.version, body) != header.crc32 {
            return Err(ScrubError::Blob);
        }
        Ok(Self {
            crcs,
            slice_bytes,
            len: bytes.len(),
            next: 0,
        })
    }

    /// Slices of the blob (the steps of a full scrub).
    pub fn slices(&self) -> usize {
        self.crcs.len()
    }

    /// Bytes of one slice (the last may be shorter): the work of one step.
    pub fn slice_bytes(&self) -> usize {
        self.slice_bytes
    }

    /// The slice the next [`step`](Self::step) checks.
    pub fn next_slice(&self) -> usize {
        self.next
    }

    /// Checks slice `slice` of `blob` (the bytes the model was parsed from, as they are now: in
    /// flash, read where they lie) against its CRC.
    pub fn check(&self, blob: &[u8], slice: usize) -> Result<(), ScrubError> {
        let bytes = blob;
        let start = slice.saturating_mul(self.slice_bytes).min(self.len);
        let end = start.saturating_add(self.slice_bytes).min(self.len);
        let ok = bytes.len() == self.len
            && self
                .crcs
                .get(slice)
                .is_some_and(|&crc| bytes.get(start..end).is_some_and(|s| crc32fast::hash(s) == crc));
        if ok {
            Ok(())
        } else {
            Err(ScrubError::Slice { slice, start, end })
        }
    }

    /// Checks the next slice and moves on to the one after (round robin); returns the slice it
    /// checked. After an error the scrubber stays on the failed slice.
    pub fn step(&mut self, blob: &[u8]) -> Result<usize, ScrubError> {
        let slice = self.next;
        self.check(blob, slice)?;
        self.next = (slice + 1) % self.crcs.len().max(1);
        Ok(slice)
    }
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;

    #[test]
    fn slice_counts_outside_the_range_are_refused_in_words() {
        let e = ScrubError::SliceCount { requested: 0 };
        assert!(std::format!("{e}").contains("1 to 256"));
        let e = ScrubError::Slice {
            slice: 3,
            start: 10,
            end: 20,
        };
        assert!(std::format!("{e}").contains("slice 3 (blob bytes 10..20)"));
    }
}
