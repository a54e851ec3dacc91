//! The blob writer: lays out the container of `docs/format.md` around a program and its data.
//!
//! The schema (header fields, [`BlobMeta`], [`ItemRef`], the CRC) belongs to the runtime's
//! [`format`](ctadepth_runtime::format) module; this side only places bytes. [`BlobWriter`]
//! collects data items (each padded to its alignment), then [`BlobWriter::finish`] writes the
//! header, the meta record, the program and the data section and checks the result with the
//! runtime's own parser, so a blob that leaves the converter is one the firmware accepts.
//!
//! ```ignore
//! let mut w = BlobWriter::new(config, plan.arena_bytes, 64);
//! let weights = w.add_item_i8(&conv.weights, 64)?;
//! let mults = w.add_item_i32(&conv.mantissas, 16)?;
//! let program = postcard_encode(&ops_referencing(weights, mults));
//! std::fs::write("model.ctd", w.finish(&program)?)?;
//! ```

use std::ops::Deref;

use ctadepth_runtime::format::{
    body_checksum, is_valid_item_align, BlobMeta, BlobView, FormatError, Header, ItemRef, MetaError, Producer,
    BLOB_ALIGN, HEADER_LEN, MAX_ITEM_ALIGN, MIN_ITEM_ALIGN,
};
use ctadepth_runtime::{ConfigError, ModelConfig};

/// Why a blob cannot be written.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum BlobError {
    /// An item alignment outside the format's rule.
    #[error("item alignment {align} is not a power of two between {MIN_ITEM_ALIGN} and {MAX_ITEM_ALIGN}")]
    BadItemAlign {
        /// The alignment asked for.
        align: u32,
    },
    /// The data section would not be addressable by a `u32` [`ItemRef`].
    #[error("data section would reach {bytes} bytes; item offsets and lengths are u32 (at most 4 GiB)")]
    DataTooLarge {
        /// Bytes the data section would need.
        bytes: u64,
    },
    /// The program is longer than a `u32` length.
    #[error("program is {len} bytes; its length is stored as u32")]
    ProgramTooLarge {
        /// Program length.
        len: usize,
    },
    /// The producer string exceeds its capacity.
    #[error(
        "producer string is {len} bytes, at most {} are stored",
        ctadepth_runtime::format::PRODUCER_CAPACITY
    )]
    ProducerTooLong {
        /// Length asked for.
        len: usize,
    },
    /// The arena alignment is not a power of two.
    #[error("arena alignment {0} is not a power of two")]
    BadArenaAlign(u32),
    /// The configuration does not validate.
    #[error("configuration: {0}")]
    Config(ConfigError),
    /// The meta record does not encode.
    #[error("meta record: {0}")]
    Meta(MetaError),
    /// The finished blob fails the runtime's parser (a writer bug).
    #[error("the written blob fails validation: {0}")]
    SelfCheck(FormatError),
}

/// Builds one blob: data items first, then [`finish`](Self::finish) with the program.
#[derive(Clone, Debug)]
pub struct BlobWriter {
    config: ModelConfig,
    arena_bytes: u64,
    arena_align: u32,
    producer: Producer,
    data: Vec<u8>,
}

impl BlobWriter {
    /// A writer for a model with this configuration and arena requirement. The producer string
    /// defaults to `ctadepth-converter <version>`.
    pub fn new(config: ModelConfig, arena_bytes: u64, arena_align: u32) -> Self {
        let mut producer = Producer::new();
        // Shorter than the capacity.
        let _ = producer.push_str(concat!("ctadepth-converter ", env!("CARGO_PKG_VERSION")));
        Self {
            config,
            arena_bytes,
            arena_align,
            producer,
            data: Vec::new(),
        }
    }

    /// Replaces the producer string (at most 64 bytes of UTF-8).
    pub fn set_producer(&mut self, producer: &str) -> Result<(), BlobError> {
        let mut p = Producer::new();
        p.push_str(producer)
            .map_err(|_| BlobError::ProducerTooLong { len: producer.len() })?;
        self.producer = p;
        Ok(())
    }

    /// Bytes in the data section so far.
    pub fn data_len(&self) -> usize {
        self.data.len()
    }

    /// Appends an item to the data section at the next multiple of `align` (zero padding before
    /// it) and returns its reference. `align` is a power of two in 16..=64.
    pub fn add_item(&mut self, bytes: &[u8], align: u32) -> Result<ItemRef, BlobError> {
        if !is_valid_item_align(align) {
            return Err(BlobError::BadItemAlign { align });
        }
        let align_bytes = align as usize;
        let start = self.data.len().div_ceil(align_bytes) * align_bytes;
        let end = start as u64 + bytes.len() as u64;
        let (Ok(offset), Ok(len), true) = (
            u32::try_from(start),
            u32::try_from(bytes.len()),
            end <= u64::from(u32::MAX),
        ) else {
            return Err(BlobError::DataTooLarge { bytes: end });
        };
        self.data.resize(start, 0);
        self.data.extend_from_slice(bytes);
        Ok(ItemRef { offset, len, align })
    }

    /// Appends int8 values (see [`add_item`](Self::add_item)).
    pub fn add_item_i8(&mut self, values: &[i8], align: u32) -> Result<ItemRef, BlobError> {
        let bytes: Vec<u8> = values.iter().map(|v| *v as u8).collect();
        self.add_item(&bytes, align)
    }

    /// Appends int16 values, little-endian (see [`add_item`](Self::add_item)).
    pub fn add_item_i16(&mut self, values: &[i16], align: u32) -> Result<ItemRef, BlobError> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.add_item(&bytes, align)
    }

    /// Appends int32 values, little-endian (see [`add_item`](Self::add_item)).
    pub fn add_item_i32(&mut self, values: &[i32], align: u32) -> Result<ItemRef, BlobError> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.add_item(&bytes, align)
    }

    /// Writes the blob: header, meta record, `program`, zero padding to 64, data section; then
    /// checks it with [`BlobView::parse`].
    pub fn finish(self, program: &[u8]) -> Result<Vec<u8>, BlobError> {
        self.config.validate().map_err(BlobError::Config)?;
        if !self.arena_align.is_power_of_two() {
            return Err(BlobError::BadArenaAlign(self.arena_align));
        }
        let program_len =
            u32::try_from(program.len()).map_err(|_| BlobError::ProgramTooLarge { len: program.len() })?;
        let meta = BlobMeta {
            config: self.config,
            arena_bytes: self.arena_bytes,
            arena_align: self.arena_align,
            program_len,
            producer: self.producer,
        };
        let record_len = meta.encoded_len().map_err(BlobError::Meta)?;
        let meta_len = (record_len + program.len()) as u64;
        let mut header = Header::for_layout(meta_len, self.data.len() as u64).ok_or(BlobError::DataTooLarge {
            bytes: self.data.len() as u64,
        })?;

        let mut blob = vec![0u8; header.total_len as usize];
        let meta_start = HEADER_LEN;
        let written = meta
            .encode(&mut blob[meta_start..meta_start + record_len])
            .map_err(BlobError::Meta)?;
        debug_assert_eq!(written, record_len);
        let program_start = meta_start + record_len;
        blob[program_start..program_start + program.len()].copy_from_slice(program);
        let data_start = header.data_offset as usize;
        blob[data_start..].copy_from_slice(&self.data);
        header.crc32 = body_checksum(header.version, &blob[HEADER_LEN..]);
        blob[..HEADER_LEN].copy_from_slice(&header.encode());

        BlobView::parse(&AlignedBytes::copy_from(&blob)).map_err(BlobError::SelfCheck)?;
        Ok(blob)
    }
}

/// A heap copy of some bytes whose first byte is at a multiple of 64 (as a blob in flash is), for
/// tests and host tools: `BlobView::parse(&aligned)`.
#[derive(Clone, Debug)]
pub struct AlignedBytes {
    buf: Vec<u8>,
    start: usize,
    len: usize,
}

impl AlignedBytes {
    /// Copies `bytes` into a fresh 64-aligned allocation.
    pub fn copy_from(bytes: &[u8]) -> Self {
        // Over-allocate by BLOB_ALIGN - 1 and start at the first aligned byte. The vector is
        // never resized afterwards, so the address stays put.
        let mut buf = vec![0u8; bytes.len() + BLOB_ALIGN - 1];
        let address = buf.as_ptr() as usize;
        let start = (BLOB_ALIGN - address % BLOB_ALIGN) % BLOB_ALIGN;
        buf[start..start + bytes.len()].copy_from_slice(bytes);
        Self {
            buf,
            start,
            len: bytes.len(),
        }
    }

    /// The bytes.
    pub fn as_slice(&self) -> &[u8] {
        &self.buf[self.start..self.start + self.len]
    }

    /// The bytes, mutable (to corrupt a blob in a test).
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        &mut self.buf[self.start..self.start + self.len]
    }
}

impl Deref for AlignedBytes {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        self.as_slice()
    }
}
