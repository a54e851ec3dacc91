//! The blob container: the one file a firmware image carries, borrowed in place from flash.
//!
//! A blob is a fixed 64-byte little-endian [`Header`], a *meta section* (the postcard-encoded
//! [`BlobMeta`] followed by the program bytes) and a *data section* (weights, per-channel
//! multipliers, tables) whose items the program names by [`ItemRef`]. `docs/format.md` gives the
//! layout byte by byte.
//!
//! [`BlobView::parse`] validates the whole container before anything is used and copies nothing:
//! no input (truncated, bit-flipped, random) makes it panic, read out of bounds or loop. Every
//! offset and length is checked with checked arithmetic, every byte after the header is covered
//! by a CRC-32, the meta decoding is bounded by the `heapless` capacities of its fields, and the
//! layout is canonical (every header field is implied by the content), so a header that differs
//! from the one the writer produced is rejected as well.
//!
//! The program bytes are opaque here ([`BlobView::program`]): the program layer decodes and
//! validates them, and reads its arrays through [`BlobView::item`] and the typed accessors, which
//! check bounds and alignment again on every call.
//!
//! Zero-copy needs the blob's first byte at an address that is a multiple of [`BLOB_ALIGN`]:
//! embed it with [`aligned_blob!`](crate::aligned_blob) (an [`AlignedBlob`] static) or place it
//! with the linker at a 64-aligned address.

use core::fmt;
use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, ModelConfig};

/// The first eight bytes of every blob.
pub const MAGIC: [u8; 8] = *b"CTADEPTH";

/// The format version the converter writes (5: the program may carry `Op::ConvWinograd1d`; 4:
/// `Op::ConvWinograd`; 3: a stream plan).
pub const FORMAT_VERSION: u16 = 5;

/// The oldest format version this runtime reads (2: the same program without a stream plan).
pub const OLDEST_FORMAT_VERSION: u16 = 2;

/// Length of the fixed header; the meta section starts right after it.
pub const HEADER_LEN: usize = 64;

/// Required alignment of the blob's first byte and of the data section's offset.
pub const BLOB_ALIGN: usize = 64;

/// Smallest alignment of an item in the data section (the SIMD kernels read weights in place).
pub const MIN_ITEM_ALIGN: u32 = 16;

/// Largest alignment of an item: the blob base and the data section are only 64-aligned.
pub const MAX_ITEM_ALIGN: u32 = 64;

/// Capacity of [`BlobMeta::producer`].
pub const PRODUCER_CAPACITY: usize = 64;

/// The free-text producer string of a blob (tool and version that wrote it).
pub type Producer = heapless::String<PRODUCER_CAPACITY>;

// Byte offsets of the header fields (docs/format.md, "Header").
const OFF_VERSION: usize = 8;
const OFF_ROUNDING: usize = 10;
const OFF_FLAGS: usize = 11;
const OFF_HEADER_LEN: usize = 12;
const OFF_TOTAL_LEN: usize = 16;
const OFF_META_OFFSET: usize = 24;
const OFF_META_LEN: usize = 32;
const OFF_DATA_OFFSET: usize = 40;
const OFF_DATA_LEN: usize = 48;
const OFF_CRC: usize = 56;
const OFF_RESERVED: usize = 60;

/// The requantization rounding mode a blob was converted for (header byte 10).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum RoundingMode {
    /// Code 1: round half toward +infinity, single rounding, Q31 multiplier `(M, shift)`, as in
    /// quantization spec 2 and [`crate::quant::scale_rounded`].
    HalfUpQ31 = 1,
}

impl RoundingMode {
    /// The mode for a header code, if this runtime implements it.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            1 => Some(Self::HalfUpQ31),
            _ => None,
        }
    }

    /// The header code of this mode.
    pub fn code(self) -> u8 {
        self as u8
    }
}

/// The two sections a header locates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Section {
    /// The meta section: [`BlobMeta`] then the program bytes.
    Meta,
    /// The data section: the items the program references.
    Data,
}

impl fmt::Display for Section {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Meta => "meta",
            Self::Data => "data",
        })
    }
}

/// Why the meta record could not be encoded or decoded (postcard's error, as a stable code).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MetaError {
    /// The meta section ended in the middle of the record.
    UnexpectedEnd,
    /// An integer's varint encoding is too long or exceeds its type.
    BadVarint,
    /// A boolean byte other than 0 or 1.
    BadBool,
    /// A string is not valid UTF-8.
    BadUtf8,
    /// An option tag other than 0 or 1.
    BadOption,
    /// An enum discriminant out of range.
    BadEnum,
    /// Some other malformed encoding.
    BadEncoding,
    /// A value does not fit its field: a string or list longer than its capacity, or an integer
    /// out of its type's range.
    OutOfRange,
    /// (Writer side) the output buffer is too small for the record.
    BufferFull,
    /// Any other postcard error.
    Other,
}

impl MetaError {
    fn from_postcard(e: postcard::Error) -> Self {
        use postcard::Error as E;
        match e {
            E::DeserializeUnexpectedEnd => Self::UnexpectedEnd,
            E::DeserializeBadVarint => Self::BadVarint,
            E::DeserializeBadBool => Self::BadBool,
            E::DeserializeBadUtf8 | E::DeserializeBadChar => Self::BadUtf8,
            E::DeserializeBadOption => Self::BadOption,
            E::DeserializeBadEnum => Self::BadEnum,
            E::DeserializeBadEncoding => Self::BadEncoding,
            E::SerdeDeCustom => Self::OutOfRange,
            E::SerializeBufferFull => Self::BufferFull,
            _ => Self::Other,
        }
    }
}

impl fmt::Display for MetaError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::UnexpectedEnd => "the meta section ends in the middle of the meta record",
            Self::BadVarint => "an integer of the meta record is malformed (varint too long or too large)",
            Self::BadBool => "a boolean of the meta record is neither 0 nor 1",
            Self::BadUtf8 => "a string of the meta record is not valid UTF-8",
            Self::BadOption => "an option tag of the meta record is neither 0 nor 1",
            Self::BadEnum => "an enum tag of the meta record is out of range",
            Self::BadEncoding => "the meta record is malformed",
            Self::OutOfRange => "a value of the meta record does not fit its field (string or list too long)",
            Self::BufferFull => "the buffer is too small for the meta record",
            Self::Other => "the meta record could not be (de)serialized",
        })
    }
}

/// Every reason [`BlobView::parse`] or an item accessor rejects a blob, with the offending
/// field, offset or length. Offsets are in bytes from the blob's first byte unless named
/// otherwise.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FormatError {
    /// Fewer bytes than the fixed header.
    TooShort {
        /// Bytes given.
        len: usize,
    },
    /// The blob's first byte is not at a multiple of [`BLOB_ALIGN`].
    Misaligned {
        /// Address of the first byte.
        address: usize,
    },
    /// Bytes 0..8 are not `CTADEPTH`.
    BadMagic {
        /// The bytes found.
        found: [u8; 8],
    },
    /// A format version this runtime does not read.
    UnsupportedVersion {
        /// Version in the header.
        found: u16,
    },
    /// A rounding mode this runtime does not implement.
    UnsupportedRounding {
        /// Mode code in the header.
        found: u8,
    },
    /// Flags other than 0 (none are defined in version 1).
    UnsupportedFlags {
        /// Flags byte in the header.
        found: u8,
    },
    /// The header length field is not [`HEADER_LEN`].
    BadHeaderLength {
        /// Header length in the header.
        found: u32,
    },
    /// A reserved header byte is not zero.
    NonZeroReserved {
        /// Offset of the first non-zero reserved byte.
        offset: usize,
    },
    /// The total length in the header differs from the bytes given (truncated or padded file).
    LengthMismatch {
        /// Total length in the header.
        header: u64,
        /// Bytes given.
        actual: u64,
    },
    /// A section starts inside the header, or ends past the blob (or its end overflows).
    SectionOutOfBounds {
        /// Which section.
        section: Section,
        /// Its offset in the header.
        offset: u64,
        /// Its length in the header.
        len: u64,
    },
    /// The data section's offset is not a multiple of [`BLOB_ALIGN`].
    DataMisaligned {
        /// Data offset in the header.
        offset: u64,
    },
    /// The meta and data sections share bytes.
    SectionsOverlap {
        /// End of the meta section (exclusive).
        meta_end: u64,
        /// Start of the data section.
        data_offset: u64,
    },
    /// The meta section does not start right after the header.
    MetaNotAfterHeader {
        /// Meta offset in the header.
        offset: u64,
    },
    /// The data section does not start at the first multiple of 64 at or after the meta
    /// section's end.
    DataNotAfterMeta {
        /// Data offset in the header.
        offset: u64,
        /// The offset the layout implies.
        expected: u64,
    },
    /// Bytes follow the data section, which must end the blob.
    TrailingBytes {
        /// End of the data section (exclusive).
        data_end: u64,
        /// Total length of the blob.
        total: u64,
    },
    /// A padding byte between the meta and data sections is not zero.
    NonZeroPadding {
        /// Offset of the first non-zero padding byte.
        offset: u64,
    },
    /// The CRC-32 of the bytes after the header differs from the header's.
    CrcMismatch {
        /// CRC in the header.
        stored: u32,
        /// CRC of the bytes.
        computed: u32,
    },
    /// The meta record does not decode.
    Meta(MetaError),
    /// The program length in the meta record differs from the bytes that follow the record in
    /// the meta section.
    ProgramLengthMismatch {
        /// `program_len` of the meta record.
        program_len: u32,
        /// Bytes after the record in the meta section.
        remaining: u64,
    },
    /// The model configuration fails [`ModelConfig::validate`].
    Config(ConfigError),
    /// The arena alignment of the meta record is not a power of two.
    BadArenaAlign {
        /// `arena_align` of the meta record.
        found: u32,
    },
    /// An item's alignment is not a power of two in [`MIN_ITEM_ALIGN`]..=[`MAX_ITEM_ALIGN`].
    ItemAlignInvalid {
        /// The item's alignment.
        align: u32,
    },
    /// An item's offset is not a multiple of its alignment (or of its element type's).
    ItemMisaligned {
        /// The item's offset in the data section.
        offset: u32,
        /// The alignment it violates.
        align: u32,
    },
    /// An item ends past the data section.
    ItemOutOfBounds {
        /// The item's offset in the data section.
        offset: u32,
        /// The item's length.
        len: u32,
        /// Length of the data section.
        data_len: u64,
    },
    /// An item's length is not a multiple of the element size it is read as.
    ItemLength {
        /// The item's length.
        len: u32,
        /// Size of the element type.
        elem_size: u32,
    },
    /// Typed multi-byte items are little-endian and are read in place: a big-endian target
    /// cannot use them without a copy, so the typed accessors refuse rather than misread.
    BigEndianTarget,
}

impl fmt::Display for FormatError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::TooShort { len } => write!(
                f,
                "blob is {len} bytes, shorter than the {HEADER_LEN}-byte header: the file is truncated or not a blob"
            ),
            Self::Misaligned { address } => write!(
                f,
                "blob starts at address {address:#x}, not a multiple of {BLOB_ALIGN}: embed it with \
                 aligned_blob!/AlignedBlob or place it at a 64-aligned address"
            ),
            Self::BadMagic { found } => write!(
                f,
                "bytes 0..8 are {found:02x?}, not \"CTADEPTH\": this is not a ctadepth blob"
            ),
            Self::UnsupportedVersion { found } => write!(
                f,
                "blob format version {found}, this runtime reads versions {OLDEST_FORMAT_VERSION} to \
                 {FORMAT_VERSION}: convert the model again with a matching converter"
            ),
            Self::UnsupportedRounding { found } => write!(
                f,
                "blob rounding mode {found}, this runtime implements only mode 1 (half toward +inf, Q31): \
                 convert the model again"
            ),
            Self::UnsupportedFlags { found } => {
                write!(f, "header flags {found:#04x}, version 1 defines none (must be 0)")
            }
            Self::BadHeaderLength { found } => {
                write!(f, "header length field is {found}, must be {HEADER_LEN}")
            }
            Self::NonZeroReserved { offset } => {
                write!(f, "reserved header byte at offset {offset} is not zero")
            }
            Self::LengthMismatch { header, actual } => write!(
                f,
                "header says the blob is {header} bytes but {actual} bytes were given: the flash image \
                 is truncated or has extra bytes (check the size given to the parser)"
            ),
            Self::SectionOutOfBounds { section, offset, len } => write!(
                f,
                "{section} section at offset {offset}, length {len} lies outside the blob's bytes after \
                 the header"
            ),
            Self::DataMisaligned { offset } => {
                write!(f, "data section offset {offset} is not a multiple of {BLOB_ALIGN}")
            }
            Self::SectionsOverlap { meta_end, data_offset } => write!(
                f,
                "meta section ends at {meta_end} but the data section starts at {data_offset}: they overlap"
            ),
            Self::MetaNotAfterHeader { offset } => {
                write!(
                    f,
                    "meta section offset {offset}, must be {HEADER_LEN} (right after the header)"
                )
            }
            Self::DataNotAfterMeta { offset, expected } => write!(
                f,
                "data section offset {offset}, the layout requires {expected} (first multiple of 64 after \
                 the meta section)"
            ),
            Self::TrailingBytes { data_end, total } => write!(
                f,
                "data section ends at {data_end} but the blob is {total} bytes: the data section must end \
                 the blob"
            ),
            Self::NonZeroPadding { offset } => {
                write!(f, "padding byte at offset {offset} (between meta and data) is not zero")
            }
            Self::CrcMismatch { stored, computed } => write!(
                f,
                "CRC-32 of the blob body is {computed:#010x}, the header says {stored:#010x}: the blob is \
                 corrupted (flash it again)"
            ),
            Self::Meta(e) => write!(f, "meta record: {e}"),
            Self::ProgramLengthMismatch { program_len, remaining } => write!(
                f,
                "meta record declares a {program_len}-byte program but {remaining} bytes follow it in the \
                 meta section"
            ),
            Self::Config(e) => write!(f, "model configuration in the blob is invalid: {e}"),
            Self::BadArenaAlign { found } => {
                write!(f, "arena alignment {found} in the meta record is not a power of two")
            }
            Self::ItemAlignInvalid { align } => write!(
                f,
                "item alignment {align} is not a power of two between {MIN_ITEM_ALIGN} and {MAX_ITEM_ALIGN}"
            ),
            Self::ItemMisaligned { offset, align } => {
                write!(f, "item at data offset {offset} is not aligned to {align} bytes")
            }
            Self::ItemOutOfBounds { offset, len, data_len } => write!(
                f,
                "item at data offset {offset}, length {len} ends past the {data_len}-byte data section"
            ),
            Self::ItemLength { len, elem_size } => {
                write!(f, "item length {len} is not a multiple of its {elem_size}-byte element")
            }
            Self::BigEndianTarget => f.write_str(
                "typed blob items are little-endian and read in place; this big-endian target is not supported",
            ),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for FormatError {}

impl From<ConfigError> for FormatError {
    fn from(e: ConfigError) -> Self {
        Self::Config(e)
    }
}

impl From<MetaError> for FormatError {
    fn from(e: MetaError) -> Self {
        Self::Meta(e)
    }
}

/// The fixed 64-byte header, field by field (docs/format.md, "Header").
///
/// [`Header::decode`] only splits the bytes; [`BlobView::parse`] validates them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    /// Format version (bytes 8..10).
    pub version: u16,
    /// Rounding mode code (byte 10), see [`RoundingMode`].
    pub rounding: u8,
    /// Flags (byte 11), 0 in version 1.
    pub flags: u8,
    /// Header length (bytes 12..16), [`HEADER_LEN`].
    pub header_len: u32,
    /// Total blob length (bytes 16..24).
    pub total_len: u64,
    /// Meta section offset (bytes 24..32).
    pub meta_offset: u64,
    /// Meta section length (bytes 32..40).
    pub meta_len: u64,
    /// Data section offset (bytes 40..48).
    pub data_offset: u64,
    /// Data section length (bytes 48..56).
    pub data_len: u64,
    /// CRC-32 (IEEE) of the version field and every byte after the header (format 3; of the
    /// bytes after the header only in format 2): [`body_checksum`]. Bytes 56..60.
    pub crc32: u32,
}

fn le_u16(h: &[u8; HEADER_LEN], at: usize) -> u16 {
    let mut b = [0u8; 2];
    b.copy_from_slice(&h[at..at + 2]);
    u16::from_le_bytes(b)
}

fn le_u32(h: &[u8; HEADER_LEN], at: usize) -> u32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&h[at..at + 4]);
    u32::from_le_bytes(b)
}

fn le_u64(h: &[u8; HEADER_LEN], at: usize) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&h[at..at + 8]);
    u64::from_le_bytes(b)
}

impl Header {
    /// Splits 64 header bytes into fields (no validation; the magic and reserved bytes are not
    /// represented).
    pub fn decode(h: &[u8; HEADER_LEN]) -> Self {
        Self {
            version: le_u16(h, OFF_VERSION),
            rounding: h[OFF_ROUNDING],
            flags: h[OFF_FLAGS],
            header_len: le_u32(h, OFF_HEADER_LEN),
            total_len: le_u64(h, OFF_TOTAL_LEN),
            meta_offset: le_u64(h, OFF_META_OFFSET),
            meta_len: le_u64(h, OFF_META_LEN),
            data_offset: le_u64(h, OFF_DATA_OFFSET),
            data_len: le_u64(h, OFF_DATA_LEN),
            crc32: le_u32(h, OFF_CRC),
        }
    }

    /// The 64 header bytes: magic, these fields, zero reserved bytes.
    pub fn encode(&self) -> [u8; HEADER_LEN] {
        let mut h = [0u8; HEADER_LEN];
        h[..8].copy_from_slice(&MAGIC);
        h[OFF_VERSION..OFF_VERSION + 2].copy_from_slice(&self.version.to_le_bytes());
        h[OFF_ROUNDING] = self.rounding;
        h[OFF_FLAGS] = self.flags;
        h[OFF_HEADER_LEN..OFF_HEADER_LEN + 4].copy_from_slice(&self.header_len.to_le_bytes());
        h[OFF_TOTAL_LEN..OFF_TOTAL_LEN + 8].copy_from_slice(&self.total_len.to_le_bytes());
        h[OFF_META_OFFSET..OFF_META_OFFSET + 8].copy_from_slice(&self.meta_offset.to_le_bytes());
        h[OFF_META_LEN..OFF_META_LEN + 8].copy_from_slice(&self.meta_len.to_le_bytes());
        h[OFF_DATA_OFFSET..OFF_DATA_OFFSET + 8].copy_from_slice(&self.data_offset.to_le_bytes());
        h[OFF_DATA_LEN..OFF_DATA_LEN + 8].copy_from_slice(&self.data_len.to_le_bytes());
        h[OFF_CRC..OFF_CRC + 4].copy_from_slice(&self.crc32.to_le_bytes());
        h
    }

    /// The canonical header of a blob whose meta section is `meta_len` bytes and whose data
    /// section is `data_len` bytes, with a zero CRC (the writer fills it in with [`checksum`]).
    /// `None` when the lengths overflow a `u64`.
    pub fn for_layout(meta_len: u64, data_len: u64) -> Option<Self> {
        let meta_offset = HEADER_LEN as u64;
        let data_offset = align_up(meta_offset.checked_add(meta_len)?, BLOB_ALIGN as u64)?;
        Some(Self {
            version: FORMAT_VERSION,
            rounding: RoundingMode::HalfUpQ31.code(),
            flags: 0,
            header_len: HEADER_LEN as u32,
            total_len: data_offset.checked_add(data_len)?,
            meta_offset,
            meta_len,
            data_offset,
            data_len,
            crc32: 0,
        })
    }
}

/// `x` rounded up to a multiple of the power of two `align`, `None` on overflow.
fn align_up(x: u64, align: u64) -> Option<u64> {
    Some(x.checked_add(align - 1)? & !(align - 1))
}

/// The CRC-32 (IEEE 802.3, as zlib and crc32fast compute it) of `bytes`: what a format-2 header
/// stores for the bytes after the header.
pub fn checksum(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

/// The CRC-32 a header of format `version` stores for `body` (every byte after the header): from
/// format 3 on the CRC runs over the version field's two bytes (little endian) and then the
/// body, so that a flipped bit in the version cannot turn a blob of one readable format into a
/// blob of another (3 and 2 differ in one bit); format 2 covers the body only.
pub fn body_checksum(version: u16, body: &[u8]) -> u32 {
    if version >= 3 {
        let mut h = crc32fast::Hasher::new();
        h.update(&version.to_le_bytes());
        h.update(body);
        h.finalize()
    } else {
        checksum(body)
    }
}

/// [`body_checksum`] of a whole blob (header included), with the version its header names; the
/// CRC of nothing for fewer than [`HEADER_LEN`] bytes. For tools that patch a blob and reseal it.
pub fn blob_checksum(blob: &[u8]) -> u32 {
    match blob.split_first_chunk::<HEADER_LEN>() {
        Some((header, body)) => body_checksum(le_u16(header, OFF_VERSION), body),
        None => checksum(&[]),
    }
}

/// The record at the start of the meta section (postcard-encoded, field order as declared).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BlobMeta {
    /// The model configuration (validated by [`ModelConfig::validate`] on load).
    pub config: ModelConfig,
    /// Arena size the program needs, in bytes (the converter's memory plan).
    pub arena_bytes: u64,
    /// Alignment the arena's first byte needs (a power of two).
    pub arena_align: u32,
    /// Length of the program bytes that follow this record in the meta section.
    pub program_len: u32,
    /// Tool and version that wrote the blob (informational).
    pub producer: Producer,
}

impl BlobMeta {
    /// Bytes of the postcard encoding of this record.
    pub fn encoded_len(&self) -> Result<usize, MetaError> {
        postcard::serialize_with_flavor(self, postcard::ser_flavors::Size::default()).map_err(MetaError::from_postcard)
    }

    /// Writes the postcard encoding into the start of `buf` and returns its length.
    pub fn encode(&self, buf: &mut [u8]) -> Result<usize, MetaError> {
        postcard::to_slice(self, buf)
            .map(|used| used.len())
            .map_err(MetaError::from_postcard)
    }

    /// Decodes a record from the start of `bytes`, returning it and the bytes after it. Bounded:
    /// every string and list has a fixed capacity and postcard reads each byte at most once.
    pub fn decode(bytes: &[u8]) -> Result<(Self, &[u8]), MetaError> {
        postcard::take_from_bytes(bytes).map_err(MetaError::from_postcard)
    }
}

/// A reference from the program to one item of the data section.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ItemRef {
    /// Offset from the data section's start, a multiple of `align`.
    pub offset: u32,
    /// Length in bytes.
    pub len: u32,
    /// Alignment: a power of two in [`MIN_ITEM_ALIGN`]..=[`MAX_ITEM_ALIGN`].
    pub align: u32,
}

/// True for the item alignments the format allows.
pub fn is_valid_item_align(align: u32) -> bool {
    align.is_power_of_two() && (MIN_ITEM_ALIGN..=MAX_ITEM_ALIGN).contains(&align)
}

/// A validated blob, borrowed: the header, the decoded meta record and slices of the program and
/// data sections, all pointing into the caller's bytes.
#[derive(Clone, Debug)]
pub struct BlobView<'a> {
    bytes: &'a [u8],
    header: Header,
    meta: BlobMeta,
    program: &'a [u8],
    data: &'a [u8],
}

/// The element types the typed accessors can read in place. Sealed: every bit pattern of each is
/// a valid value.
trait Scalar: Copy {}
impl Scalar for i8 {}
impl Scalar for i16 {}
impl Scalar for i32 {}

impl<'a> BlobView<'a> {
    /// Validates `bytes` as a blob and borrows it. Checks, in this order (the first failure is
    /// returned):
    /// 1. at least [`HEADER_LEN`] bytes; first byte at a multiple of [`BLOB_ALIGN`];
    /// 2. header: magic, version, rounding mode, flags, header length, reserved bytes;
    /// 3. total length equals `bytes.len()`;
    /// 4. each section inside `HEADER_LEN..total` (checked `offset + len`), data offset a
    ///    multiple of 64, sections disjoint;
    /// 5. canonical layout: meta at 64, data at the first multiple of 64 after the meta section,
    ///    data ending the blob, zero padding between them;
    /// 6. CRC-32 of every byte after the header;
    /// 7. the meta record decodes (bounded), `program_len` equals the bytes that follow it in the
    ///    meta section, `arena_align` is a power of two, the configuration validates.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, FormatError> {
        let raw: &[u8; HEADER_LEN] = bytes
            .first_chunk::<HEADER_LEN>()
            .ok_or(FormatError::TooShort { len: bytes.len() })?;
        let address = bytes.as_ptr() as usize;
        if !address.is_multiple_of(BLOB_ALIGN) {
            return Err(FormatError::Misaligned { address });
        }

        let mut magic = [0u8; 8];
        magic.copy_from_slice(&raw[..8]);
        if magic != MAGIC {
            return Err(FormatError::BadMagic { found: magic });
        }
        let header = Header::decode(raw);
        if !(OLDEST_FORMAT_VERSION..=FORMAT_VERSION).contains(&header.version) {
            return Err(FormatError::UnsupportedVersion { found: header.version });
        }
        if RoundingMode::from_code(header.rounding).is_none() {
            return Err(FormatError::UnsupportedRounding { found: header.rounding });
        }
        if header.flags != 0 {
            return Err(FormatError::UnsupportedFlags { found: header.flags });
        }
        if header.header_len != HEADER_LEN as u32 {
            return Err(FormatError::BadHeaderLength {
                found: header.header_len,
            });
        }
        if let Some(i) = raw[OFF_RESERVED..].iter().position(|&b| b != 0) {
            return Err(FormatError::NonZeroReserved {
                offset: OFF_RESERVED + i,
            });
        }

        let actual = u64::try_from(bytes.len()).unwrap_or(u64::MAX);
        if header.total_len != actual {
            return Err(FormatError::LengthMismatch {
                header: header.total_len,
                actual,
            });
        }
        let total = header.total_len;

        let meta_end = section_end(Section::Meta, header.meta_offset, header.meta_len, total)?;
        let data_end = section_end(Section::Data, header.data_offset, header.data_len, total)?;
        if !header.data_offset.is_multiple_of(BLOB_ALIGN as u64) {
            return Err(FormatError::DataMisaligned {
                offset: header.data_offset,
            });
        }
        let both_nonempty = header.meta_len > 0 && header.data_len > 0;
        if both_nonempty && header.meta_offset < data_end && header.data_offset < meta_end {
            return Err(FormatError::SectionsOverlap {
                meta_end,
                data_offset: header.data_offset,
            });
        }

        if header.meta_offset != HEADER_LEN as u64 {
            return Err(FormatError::MetaNotAfterHeader {
                offset: header.meta_offset,
            });
        }
        // meta_end <= total = bytes.len(), so neither the rounding nor the conversions overflow;
        // they are checked all the same.
        let expected = align_up(meta_end, BLOB_ALIGN as u64).ok_or(FormatError::SectionOutOfBounds {
            section: Section::Meta,
            offset: header.meta_offset,
            len: header.meta_len,
        })?;
        if header.data_offset != expected {
            return Err(FormatError::DataNotAfterMeta {
                offset: header.data_offset,
                expected,
            });
        }
        if data_end != total {
            return Err(FormatError::TrailingBytes { data_end, total });
        }

        let meta_range = to_range(Section::Meta, header.meta_offset, header.meta_len, meta_end)?;
        let data_range = to_range(Section::Data, header.data_offset, header.data_len, data_end)?;
        let padding = bytes.get(meta_range.end..data_range.start).unwrap_or(&[]);
        if let Some(i) = padding.iter().position(|&b| b != 0) {
            return Err(FormatError::NonZeroPadding {
                offset: meta_end + i as u64,
            });
        }

        let body = bytes.get(HEADER_LEN..).unwrap_or(&[]);
        let computed = body_checksum(header.version, body);
        if computed != header.crc32 {
            return Err(FormatError::CrcMismatch {
                stored: header.crc32,
                computed,
            });
        }

        let meta_bytes = bytes.get(meta_range).unwrap_or(&[]);
        let data = bytes.get(data_range).unwrap_or(&[]);
        let (meta, program) = BlobMeta::decode(meta_bytes)?;
        if program.len() as u64 != u64::from(meta.program_len) {
            return Err(FormatError::ProgramLengthMismatch {
                program_len: meta.program_len,
                remaining: program.len() as u64,
            });
        }
        if !meta.arena_align.is_power_of_two() {
            return Err(FormatError::BadArenaAlign {
                found: meta.arena_align,
            });
        }
        meta.config.validate()?;

        Ok(Self {
            bytes,
            header,
            meta,
            program,
            data,
        })
    }

    /// The whole blob.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// The header fields.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The rounding mode the blob was converted for.
    pub fn rounding(&self) -> RoundingMode {
        // parse() accepted the code.
        RoundingMode::from_code(self.header.rounding).unwrap_or(RoundingMode::HalfUpQ31)
    }

    /// The decoded meta record.
    pub fn meta(&self) -> &BlobMeta {
        &self.meta
    }

    /// The model configuration (validated).
    pub fn config(&self) -> &ModelConfig {
        &self.meta.config
    }

    /// The program bytes (postcard, decoded and validated by the program layer).
    pub fn program(&self) -> &'a [u8] {
        self.program
    }

    /// The whole data section (its first byte is 64-aligned in memory).
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// This view over `bytes` instead (same length, 64-aligned): the decoded header and meta
    /// are kept, the sections are re-sliced at the same offsets, nothing is validated. For
    /// fault-injection campaigns (`Model::with_blob_changed_after_parse`).
    #[cfg(feature = "fault-injection")]
    pub fn rebind<'b>(&self, bytes: &'b [u8]) -> Option<BlobView<'b>> {
        if bytes.len() != self.bytes.len() || !(bytes.as_ptr() as usize).is_multiple_of(BLOB_ALIGN) {
            return None;
        }
        let base = self.bytes.as_ptr() as usize;
        let at = |s: &[u8]| s.as_ptr() as usize - base;
        Some(BlobView {
            bytes,
            header: self.header,
            meta: self.meta.clone(),
            program: bytes.get(at(self.program)..at(self.program) + self.program.len())?,
            data: bytes.get(at(self.data)..at(self.data) + self.data.len())?,
        })
    }

    /// The bytes of one item, after checking its alignment rule, its offset's alignment (in the
    /// data section and in memory) and its bounds.
    pub fn item(&self, r: ItemRef) -> Result<&'a [u8], FormatError> {
        if !is_valid_item_align(r.align) {
            return Err(FormatError::ItemAlignInvalid { align: r.align });
        }
        if !r.offset.is_multiple_of(r.align) {
            return Err(FormatError::ItemMisaligned {
                offset: r.offset,
                align: r.align,
            });
        }
        let out_of_bounds = FormatError::ItemOutOfBounds {
            offset: r.offset,
            len: r.len,
            data_len: self.data.len() as u64,
        };
        let start = usize::try_from(r.offset).map_err(|_| out_of_bounds)?;
        let len = usize::try_from(r.len).map_err(|_| out_of_bounds)?;
        let end = start.checked_add(len).ok_or(out_of_bounds)?;
        let bytes = self.data.get(start..end).ok_or(out_of_bounds)?;
        // Implied by parse() (64-aligned base and data offset) but cheap, and what the SIMD
        // kernels rely on.
        if !(bytes.as_ptr() as usize).is_multiple_of(r.align as usize) {
            return Err(FormatError::ItemMisaligned {
                offset: r.offset,
                align: r.align,
            });
        }
        Ok(bytes)
    }

    fn typed<T: Scalar>(&self, r: ItemRef) -> Result<&'a [T], FormatError> {
        let size = core::mem::size_of::<T>();
        if size > 1 && cfg!(target_endian = "big") {
            return Err(FormatError::BigEndianTarget);
        }
        let bytes = self.item(r)?;
        if !bytes.len().is_multiple_of(size) {
            return Err(FormatError::ItemLength {
                len: r.len,
                elem_size: size as u32,
            });
        }
        let align = core::mem::align_of::<T>();
        if !(bytes.as_ptr() as usize).is_multiple_of(align) {
            return Err(FormatError::ItemMisaligned {
                offset: r.offset,
                align: align as u32,
            });
        }
        // SAFETY: the pointer is aligned for T (checked above), the `len / size * size` bytes it
        // covers lie inside `bytes` (one borrowed allocation living for 'a, never written through
        // a shared borrow), and every bit pattern is a valid T (Scalar is implemented only for
        // i8, i16 and i32). On a little-endian target the in-memory value is the stored one.
        Ok(unsafe { core::slice::from_raw_parts(bytes.as_ptr().cast::<T>(), bytes.len() / size) })
    }

    /// An item as int8 values, in place.
    pub fn item_i8(&self, r: ItemRef) -> Result<&'a [i8], FormatError> {
        self.typed(r)
    }

    /// An item as little-endian int16 values, in place (error on big-endian targets).
    pub fn item_i16(&self, r: ItemRef) -> Result<&'a [i16], FormatError> {
        self.typed(r)
    }

    /// An item as little-endian int32 values, in place (error on big-endian targets).
    pub fn item_i32(&self, r: ItemRef) -> Result<&'a [i32], FormatError> {
        self.typed(r)
    }
}

/// End of a section, after checking it lies inside `HEADER_LEN..=total` without overflow.
fn section_end(section: Section, offset: u64, len: u64, total: u64) -> Result<u64, FormatError> {
    let err = FormatError::SectionOutOfBounds { section, offset, len };
    let end = offset.checked_add(len).ok_or(err)?;
    if offset < HEADER_LEN as u64 || end > total {
        return Err(err);
    }
    Ok(end)
}

/// A section's byte range as `usize` (checked conversion).
fn to_range(section: Section, offset: u64, len: u64, end: u64) -> Result<core::ops::Range<usize>, FormatError> {
    let err = FormatError::SectionOutOfBounds { section, offset, len };
    let start = usize::try_from(offset).map_err(|_| err)?;
    let end = usize::try_from(end).map_err(|_| err)?;
    Ok(start..end)
}

/// A byte array aligned to [`BLOB_ALIGN`], to embed a blob in flash with the alignment
/// [`BlobView::parse`] requires. Use [`aligned_blob!`](crate::aligned_blob), or by hand:
///
/// ```ignore
/// static MODEL: AlignedBlob<{ include_bytes!("model.ctd").len() }> =
///     AlignedBlob(*include_bytes!("model.ctd"));
/// let view = BlobView::parse(MODEL.as_bytes())?;
/// ```
#[repr(C, align(64))]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AlignedBlob<const N: usize>(pub [u8; N]);

impl<const N: usize> AlignedBlob<N> {
    /// The bytes (the first one at a multiple of 64).
    pub const fn as_bytes(&self) -> &[u8] {
        &self.0
    }
}

/// Embeds a file as a `&'static [u8]` whose first byte is 64-aligned: an immutable
/// [`AlignedBlob`] static (so it stays in flash / `.rodata`), ready for [`BlobView::parse`].
/// The path is relative to the file that invokes the macro, as for `include_bytes!`.
///
/// ```ignore
/// let blob: &'static [u8] = ctadepth_runtime::aligned_blob!("../models/tiny.ctd");
/// let view = ctadepth_runtime::format::BlobView::parse(blob)?;
/// ```
#[macro_export]
macro_rules! aligned_blob {
    ($path:expr) => {{
        static BLOB: $crate::format::AlignedBlob<{ include_bytes!($path).len() }> =
            $crate::format::AlignedBlob(*include_bytes!($path));
        BLOB.as_bytes()
    }};
}
