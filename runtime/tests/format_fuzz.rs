//! The blob container against hostile input: every truncation, every single bit flip, random
//! multi-bit flips, random bytes, random headers with wild offsets, re-sealed meta garbage and
//! random item references. `BlobView::parse` and the item accessors must never panic, and parse
//! must fail on every input except the unchanged blob. Then one hand-made blob per error variant.
//!
//! The blobs here are written by a small writer of this file that places every header field at
//! the byte offset `docs/format.md` gives, independently of `Header::encode`.

mod support;

use ctadepth_runtime::format::{
    AlignedBlob, BlobMeta, BlobView, FormatError, ItemRef, MetaError, Producer, RoundingMode, Section, BLOB_ALIGN,
    FORMAT_VERSION, HEADER_LEN, OLDEST_FORMAT_VERSION,
};
use ctadepth_runtime::ModelConfig;
use proptest::prelude::*;
use proptest::test_runner::Config as PropConfig;

// ---------------------------------------------------------------- test writer and helpers

/// A heap buffer whose first byte is 64-aligned.
struct Aligned {
    buf: Vec<u8>,
    start: usize,
    len: usize,
}

impl Aligned {
    fn new(bytes: &[u8]) -> Self {
        let mut buf = vec![0u8; bytes.len() + BLOB_ALIGN];
        let start = (BLOB_ALIGN - buf.as_ptr() as usize % BLOB_ALIGN) % BLOB_ALIGN;
        buf[start..start + bytes.len()].copy_from_slice(bytes);
        Self {
            buf,
            start,
            len: bytes.len(),
        }
    }

    fn bytes(&self) -> &[u8] {
        &self.buf[self.start..self.start + self.len]
    }
}

fn parse(bytes: &[u8]) -> Result<(), FormatError> {
    let a = Aligned::new(bytes);
    BlobView::parse(a.bytes()).map(|_| ())
}

fn put_u16(b: &mut [u8], at: usize, v: u16) {
    b[at..at + 2].copy_from_slice(&v.to_le_bytes());
}
fn put_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}
fn put_u64(b: &mut [u8], at: usize, v: u64) {
    b[at..at + 8].copy_from_slice(&v.to_le_bytes());
}
fn get_u64(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}

// Header offsets, as docs/format.md lists them.
const TOTAL: usize = 16;
const META_OFF: usize = 24;
const META_LEN: usize = 32;
const DATA_OFF: usize = 40;
const DATA_LEN: usize = 48;
const CRC: usize = 56;

/// Recomputes the CRC over every byte after the header.
fn reseal(b: &mut [u8]) {
    let crc = ctadepth_runtime::format::blob_checksum(b);
    put_u32(b, CRC, crc);
}

/// A canonical blob around raw meta-section bytes (record then program) and data.
fn build_raw(meta_section: &[u8], data: &[u8]) -> Vec<u8> {
    let meta_end = 64 + meta_section.len();
    let data_off = meta_end.div_ceil(64) * 64;
    let total = data_off + data.len();
    let mut b = vec![0u8; total];
    b[..8].copy_from_slice(b"CTADEPTH");
    put_u16(&mut b, 8, FORMAT_VERSION);
    b[10] = 1;
    b[11] = 0;
    put_u32(&mut b, 12, 64);
    put_u64(&mut b, TOTAL, total as u64);
    put_u64(&mut b, META_OFF, 64);
    put_u64(&mut b, META_LEN, meta_section.len() as u64);
    put_u64(&mut b, DATA_OFF, data_off as u64);
    put_u64(&mut b, DATA_LEN, data.len() as u64);
    b[64..meta_end].copy_from_slice(meta_section);
    b[data_off..].copy_from_slice(data);
    reseal(&mut b);
    b
}

fn record(meta: &BlobMeta) -> Vec<u8> {
    let mut buf = [0u8; 1024];
    postcard::to_slice(meta, &mut buf).unwrap().to_vec()
}

fn meta(config: ModelConfig, program_len: u32) -> BlobMeta {
    let mut producer = Producer::new();
    producer.push_str("format_fuzz").unwrap();
    BlobMeta {
        config,
        arena_bytes: 1 << 20,
        arena_align: 64,
        program_len,
        producer,
    }
}

fn build(meta: &BlobMeta, program: &[u8], data: &[u8]) -> Vec<u8> {
    let mut section = record(meta);
    section.extend_from_slice(program);
    build_raw(&section, data)
}

const I8_REF: ItemRef = ItemRef {
    offset: 0,
    len: 1000,
    align: 16,
};
const I16_REF: ItemRef = ItemRef {
    offset: 1008,
    len: 512,
    align: 16,
};
const I32_REF: ItemRef = ItemRef {
    offset: 1536,
    len: 1024,
    align: 64,
};
const DATA_LEN_VALID: usize = 2560;

fn valid_data() -> Vec<u8> {
    let mut data = vec![0u8; DATA_LEN_VALID];
    for (i, b) in data.iter_mut().enumerate() {
        *b = (i as u32).wrapping_mul(2_654_435_761).to_le_bytes()[3];
    }
    data
}

fn valid_program() -> Vec<u8> {
    (0..45u8).map(|i| i ^ 0x5a).collect()
}

/// A valid blob: tiny config, a 45-byte program, a 2560-byte data section with three items.
fn valid_blob() -> Vec<u8> {
    let program = valid_program();
    build(
        &meta(ModelConfig::tiny(), program.len() as u32),
        &program,
        &valid_data(),
    )
}

/// The step of the exhaustive loops below: every value natively; under Miri
/// (`scripts/miri.sh`) every 61st (prime, so every byte position and bit of a byte is still hit
/// in turn), since each parse CRCs the whole blob and 20 000 of them take hours interpreted.
const EXHAUSTIVE_STEP: usize = if cfg!(miri) { 61 } else { 1 };

fn prop_config(cases: u32) -> PropConfig {
    PropConfig {
        cases,
        failure_persistence: None,
        ..PropConfig::default()
    }
}

// ---------------------------------------------------------------- the valid blob

#[test]
fn valid_blob_parses_with_every_field() {
    let blob = valid_blob();
    let a = Aligned::new(&blob);
    let v = BlobView::parse(a.bytes()).unwrap();
    assert_eq!(v.config(), &ModelConfig::tiny());
    assert_eq!(v.meta(), &meta(ModelConfig::tiny(), 45));
    assert_eq!(v.program(), &valid_program()[..]);
    assert_eq!(v.data(), &valid_data()[..]);
    assert_eq!(v.rounding(), RoundingMode::HalfUpQ31);
    assert_eq!(v.bytes().len(), blob.len());
    let data = valid_data();
    let i8s = v.item_i8(I8_REF).unwrap();
    assert_eq!(i8s.len(), 1000);
    assert!(i8s.iter().zip(&data[..1000]).all(|(a, b)| *a as u8 == *b));
    let i16s = v.item_i16(I16_REF).unwrap();
    assert_eq!(i16s.len(), 256);
    assert_eq!(i16s[3], i16::from_le_bytes([data[1008 + 6], data[1008 + 7]]));
    let i32s = v.item_i32(I32_REF).unwrap();
    assert_eq!(i32s.len(), 256);
    assert_eq!(i32s[255], i32::from_le_bytes(data[2556..2560].try_into().unwrap()));
    // Header fields as the writer placed them.
    let h = v.header();
    assert_eq!((h.meta_offset, h.data_offset % 64), (64, 0));
    assert_eq!(h.data_offset + h.data_len, blob.len() as u64);
}

/// Pins the postcard encoding of the meta record (unchanged since format version 1): a change in `BlobMeta` or
/// `ModelConfig` (a new field, a reordering) changes the wire format and must bump
/// `FORMAT_VERSION` and docs/format.md.
#[test]
fn meta_record_encoding_is_pinned() {
    let m = meta(ModelConfig::tiny(), 45);
    let bytes = record(&m);
    #[rustfmt::skip]
    let expected: &[u8] = &[
        4, b't', b'i', b'n', b'y',          // preset: varint length, UTF-8
        96, 0xa0, 0x02,                     // height 96, width 288 (LEB128)
        16, 32, 64, 0x80, 0x01,             // resnet_widths [16, 32, 64, 128]
        64,                                 // ppm_channels
        16, 32, 64, 0x80, 0x01,             // mae_dims
        2, 4, 8, 16,                        // mae_heads
        7, 4,                               // window_size, mlp_ratio
        32, 32, 32, 32, 32,                 // feature, depth_head, pose_head, cnet_up, hidden
        8, 32, 16, 32, 64,                  // context, motion, dfm, dqk, mask
        2, 1, 2,                            // refine_offsets: len 2, zigzag(-1), zigzag(1)
        3, 3, 1, 2,                         // lge_offsets: len 3, -2, -1, 1
        3, 4,                               // stages, iters
        0x80, 0x80, 0x40,                   // arena_bytes 1 << 20
        64,                                 // arena_align
        45,                                 // program_len
        11, b'f', b'o', b'r', b'm', b'a', b't', b'_', b'f', b'u', b'z', b'z', // producer
    ];
    assert_eq!(bytes, expected);
    let (decoded, rest) = BlobMeta::decode(&bytes).unwrap();
    assert_eq!((decoded, rest), (m.clone(), &[][..]));
    let mut buf = [0u8; 256];
    assert_eq!(m.encode(&mut buf), Ok(bytes.len()));
    assert_eq!(&buf[..bytes.len()], &bytes[..]);
    assert_eq!(m.encoded_len(), Ok(bytes.len()));
    assert_eq!(m.encode(&mut buf[..10]), Err(MetaError::BufferFull));
}

/// The header's CRC is the IEEE / zlib CRC-32 (check value of docs/format.md).
#[test]
fn checksum_is_ieee_crc32() {
    assert_eq!(ctadepth_runtime::format::checksum(b"123456789"), 0xCBF4_3926);
    assert_eq!(ctadepth_runtime::format::checksum(b""), 0);
}

// ---------------------------------------------------------------- exhaustive corruption

#[test]
fn every_truncation_fails() {
    let blob = valid_blob();
    for n in (0..blob.len()).step_by(EXHAUSTIVE_STEP) {
        let mut t = blob[..n].to_vec();
        assert!(parse(&t).is_err(), "prefix {n}");
        if n >= HEADER_LEN {
            // The header claims the truncated length, with and without a matching CRC.
            put_u64(&mut t, TOTAL, n as u64);
            assert!(parse(&t).is_err(), "prefix {n} with total_len patched");
            reseal(&mut t);
            assert!(parse(&t).is_err(), "prefix {n} with total_len patched and CRC resealed");
        }
    }
    assert!(parse(&blob).is_ok());
}

#[test]
fn every_single_bit_flip_fails() {
    let blob = valid_blob();
    let mut a = Aligned::new(&blob);
    for bit in (0..blob.len() * 8).step_by(EXHAUSTIVE_STEP) {
        let (byte, mask) = (bit / 8, 1u8 << (bit % 8));
        a.buf[a.start + byte] ^= mask;
        assert!(BlobView::parse(a.bytes()).is_err(), "bit {bit} (byte {byte})");
        a.buf[a.start + byte] ^= mask;
    }
    assert!(BlobView::parse(a.bytes()).is_ok());
}

#[test]
fn extended_blobs_fail() {
    let blob = valid_blob();
    for extra in [1usize, 63, 64, 1000] {
        let mut e = blob.clone();
        e.resize(blob.len() + extra, 0);
        assert!(parse(&e).is_err());
        let n = e.len() as u64;
        put_u64(&mut e, TOTAL, n);
        reseal(&mut e);
        assert!(matches!(parse(&e), Err(FormatError::TrailingBytes { .. })));
    }
}

/// Strategy for header values that stress the arithmetic: anything, the extremes, small values,
/// multiples of 64, and values around the blob's real length.
fn wild_u64(len: u64) -> impl Strategy<Value = u64> {
    prop_oneof![
        any::<u64>(),
        (0u64..128).prop_map(|d| u64::MAX - d),
        0u64..5000,
        (0u64..80).prop_map(|k| k * 64),
        (0u64..130).prop_map(move |d| len.wrapping_add(d).wrapping_sub(65)),
        Just(1u64 << 63),
        Just(u64::from(u32::MAX)),
        Just(u64::from(u32::MAX) + 1),
    ]
}

fn wild_item(data_len: u32) -> impl Strategy<Value = ItemRef> {
    let field = move || {
        prop_oneof![
            any::<u32>(),
            (0u32..64).prop_map(|d| u32::MAX - d),
            0u32..3000,
            (0u32..64).prop_map(|k| k * 16),
            (0u32..64).prop_map(move |d| data_len.wrapping_add(d).wrapping_sub(32)),
        ]
    };
    let align = prop_oneof![
        Just(16u32),
        Just(32),
        Just(64),
        any::<u32>(),
        (0u32..8).prop_map(|k| 1 << k),
        (7u32..32).prop_map(|k| 1 << k),
    ];
    (field(), field(), align).prop_map(|(offset, len, align)| ItemRef { offset, len, align })
}

proptest! {
    #![proptest_config(prop_config(support::cases(4096)))]

    /// Up to 8 flipped bits anywhere: only the unchanged blob parses.
    #[test]
    fn multi_bit_flips_fail(flips in prop::collection::vec(0usize..(valid_blob().len() * 8), 1..9)) {
        let blob = valid_blob();
        let mut b = blob.clone();
        for bit in &flips {
            b[bit / 8] ^= 1 << (bit % 8);
        }
        let r = parse(&b);
        if b == blob {
            prop_assert!(r.is_ok());
        } else {
            prop_assert!(r.is_err(), "flips {:?}", flips);
        }
    }

    /// Bit flips restricted to the header and the meta section, the structured part.
    #[test]
    fn header_and_meta_flips_fail(flips in prop::collection::vec(0usize..(256 * 8), 1..5)) {
        let blob = valid_blob();
        let mut b = blob.clone();
        for bit in &flips {
            b[bit / 8] ^= 1 << (bit % 8);
        }
        let r = parse(&b);
        prop_assert_eq!(r.is_ok(), b == blob);
    }

    /// Random byte strings of random lengths, with and without a plausible first 16 bytes.
    #[test]
    fn random_bytes_fail(mut bytes in prop::collection::vec(any::<u8>(), 0..4096), plausible in any::<bool>()) {
        if plausible && bytes.len() >= 16 {
            bytes[..8].copy_from_slice(b"CTADEPTH");
            bytes[8..16].copy_from_slice(&[FORMAT_VERSION as u8, 0, 1, 0, 64, 0, 0, 0]);
        }
        prop_assert!(parse(&bytes).is_err());
    }

    /// Plausible magic, version, rounding, flags and header length, but wild offsets and lengths
    /// (overflowing values included) over a random body, with the CRC right or wrong. Each field
    /// is either the value a canonical layout of the body implies (`None`) or wild, so that every
    /// check of the layout is reached, not only the first.
    #[test]
    fn wild_headers_never_panic(
        body in prop::collection::vec(any::<u8>(), 0..2048),
        meta_off in prop::option::weighted(0.2, wild_u64(2112)),
        meta_frac in 0.0f64..=1.0,
        meta_len in prop::option::weighted(0.2, wild_u64(2112)),
        data_off in prop::option::weighted(0.2, wild_u64(2112)),
        data_len in prop::option::weighted(0.2, wild_u64(2112)),
        total in prop::option::weighted(0.1, wild_u64(2112)),
        good_crc in prop::bool::weighted(0.8),
    ) {
        let mut b = vec![0u8; 64];
        b[..8].copy_from_slice(b"CTADEPTH");
        put_u16(&mut b, 8, 1);
        b[10] = 1;
        put_u32(&mut b, 12, 64);
        b.extend_from_slice(&body);
        let len = b.len() as u64;
        let meta_len = meta_len.unwrap_or((meta_frac * body.len().saturating_sub(63) as f64) as u64);
        let canonical_data = 64u64.saturating_add(meta_len).div_ceil(64).saturating_mul(64);
        let data_off = data_off.unwrap_or(canonical_data);
        // Zero padding where the canonical layout puts it, so the later checks are reached too.
        let pad_start = 64u64.saturating_add(meta_len).min(len) as usize;
        let pad_end = canonical_data.min(len) as usize;
        b[pad_start..pad_end].fill(0);
        put_u64(&mut b, TOTAL, total.unwrap_or(len));
        put_u64(&mut b, META_OFF, meta_off.unwrap_or(64));
        put_u64(&mut b, META_LEN, meta_len);
        put_u64(&mut b, DATA_OFF, data_off);
        put_u64(&mut b, DATA_LEN, data_len.unwrap_or(len.wrapping_sub(data_off)));
        if good_crc {
            reseal(&mut b);
        }
        let a = Aligned::new(&b);
        if let Ok(v) = BlobView::parse(a.bytes()) {
            // Only a consistent layout may pass (the meta would have to decode, too).
            let h = v.header();
            prop_assert_eq!(h.meta_offset, 64);
            prop_assert_eq!(h.data_offset + h.data_len, len);
        }
    }

    /// Meta-section bytes mutated and the CRC re-sealed, so the postcard decoder and the config
    /// validation see the garbage. Must never panic; a mutation that still decodes to a valid
    /// record may pass.
    #[test]
    fn resealed_meta_mutations_never_panic(
        edits in prop::collection::vec((0usize..4096, any::<u8>()), 1..6),
    ) {
        let mut b = valid_blob();
        let meta_len = get_u64(&b, META_LEN) as usize;
        for (pos, val) in &edits {
            b[64 + pos % meta_len] = *val;
        }
        reseal(&mut b);
        let a = Aligned::new(&b);
        if let Ok(v) = BlobView::parse(a.bytes()) {
            prop_assert!(v.config().validate().is_ok());
            prop_assert_eq!(v.program().len(), v.meta().program_len as usize);
        }
    }

    /// A canonical header and a correct CRC around a meta section of random bytes.
    #[test]
    fn random_meta_sections_never_panic(
        section in prop::collection::vec(any::<u8>(), 0..600),
        data in prop::collection::vec(any::<u8>(), 0..200),
    ) {
        let b = build_raw(&section, &data);
        let _ = parse(&b);
    }

    /// Random item references against a valid blob: never a panic, and what is returned lies
    /// inside the data section, aligned.
    #[test]
    fn random_item_refs_never_panic(r in wild_item(DATA_LEN_VALID as u32)) {
        let blob = valid_blob();
        let a = Aligned::new(&blob);
        let v = BlobView::parse(a.bytes()).unwrap();
        let data = v.data();
        let range = data.as_ptr() as usize..data.as_ptr() as usize + data.len();
        if let Ok(s) = v.item(r) {
            let p = s.as_ptr() as usize;
            prop_assert!(range.contains(&p) || (s.is_empty() && p == range.end));
            prop_assert!(p + s.len() <= range.end);
            prop_assert_eq!(p % r.align as usize, 0);
            prop_assert!(r.align >= 16 && r.align <= 64 && r.align.is_power_of_two());
            prop_assert_eq!(s.len(), r.len as usize);
        }
        if let Ok(s) = v.item_i16(r) {
            prop_assert_eq!(s.len() * 2, r.len as usize);
        }
        if let Ok(s) = v.item_i32(r) {
            prop_assert_eq!(s.len() * 4, r.len as usize);
        }
        let _ = v.item_i8(r);
    }
}

// ---------------------------------------------------------------- one test per error variant

fn parse_err(b: &[u8]) -> FormatError {
    parse(b).expect_err("must fail")
}

fn with_u64(at: usize, v: u64) -> Vec<u8> {
    let mut b = valid_blob();
    put_u64(&mut b, at, v);
    b
}

/// Offset of the first padding byte and the data offset of the valid blob.
fn layout() -> (u64, u64, u64) {
    let b = valid_blob();
    let meta_len = get_u64(&b, META_LEN);
    (64 + meta_len, get_u64(&b, DATA_OFF), b.len() as u64)
}

#[test]
fn err_too_short() {
    assert_eq!(parse_err(&valid_blob()[..63]), FormatError::TooShort { len: 63 });
    assert_eq!(parse_err(&[]), FormatError::TooShort { len: 0 });
}

#[test]
fn err_misaligned() {
    let blob = valid_blob();
    let mut shifted = vec![0u8; 1];
    shifted.extend_from_slice(&blob);
    let a = Aligned::new(&shifted);
    let bytes = &a.bytes()[1..];
    assert_eq!(
        BlobView::parse(bytes).unwrap_err(),
        FormatError::Misaligned {
            address: bytes.as_ptr() as usize
        }
    );
    for k in [2, 16, 32, 63] {
        let mut shifted = vec![0u8; k];
        shifted.extend_from_slice(&blob);
        let a = Aligned::new(&shifted);
        assert!(matches!(
            BlobView::parse(&a.bytes()[k..]),
            Err(FormatError::Misaligned { .. })
        ));
    }
}

#[test]
fn err_bad_magic() {
    let mut b = valid_blob();
    b[7] = b'X';
    assert_eq!(parse_err(&b), FormatError::BadMagic { found: *b"CTADEPTX" });
}

#[test]
fn a_version_bit_flip_between_readable_versions_fails_the_crc() {
    // The readable versions are 2 to 5; the pairs one bit apart are 2 and 3 (0b010, 0b011) and
    // 4 and 5 (0b100, 0b101). The CRC from version 3 on covers the version, so a blob whose
    // version bit flipped to another readable version is refused.
    assert_eq!(FORMAT_VERSION, 5);
    assert_eq!(OLDEST_FORMAT_VERSION, 2);
    let readable = |v: u16| (OLDEST_FORMAT_VERSION..=FORMAT_VERSION).contains(&v);
    let neighbours: Vec<u16> = (0..16)
        .map(|bit| FORMAT_VERSION ^ (1 << bit))
        .filter(|&v| readable(v))
        .collect();
    assert_eq!(neighbours, [4]);
    for (from, to) in [(FORMAT_VERSION, 4), (4, FORMAT_VERSION), (3, 2)] {
        let mut b = valid_blob();
        put_u16(&mut b, 8, from);
        reseal(&mut b);
        assert!(parse(&b).is_ok(), "{from}");
        put_u16(&mut b, 8, to);
        assert!(
            matches!(parse_err(&b), FormatError::CrcMismatch { .. }),
            "{from} -> {to}"
        );
        // Resealed as the other version it is a readable container again.
        reseal(&mut b);
        assert!(parse(&b).is_ok(), "{to}");
    }
}

#[test]
fn err_unsupported_version() {
    let mut b = valid_blob();
    put_u16(&mut b, 8, FORMAT_VERSION + 1);
    assert_eq!(
        parse_err(&b),
        FormatError::UnsupportedVersion {
            found: FORMAT_VERSION + 1
        }
    );
    // Version 1 (OHWI conv weights, one scratch slot) is refused: the program it holds differs.
    put_u16(&mut b, 8, 1);
    assert_eq!(parse_err(&b), FormatError::UnsupportedVersion { found: 1 });
    put_u16(&mut b, 8, 0);
    assert_eq!(parse_err(&b), FormatError::UnsupportedVersion { found: 0 });
}

#[test]
fn err_unsupported_rounding() {
    for found in [0u8, 2, 255] {
        let mut b = valid_blob();
        b[10] = found;
        assert_eq!(parse_err(&b), FormatError::UnsupportedRounding { found });
    }
}

#[test]
fn err_unsupported_flags() {
    let mut b = valid_blob();
    b[11] = 0x80;
    assert_eq!(parse_err(&b), FormatError::UnsupportedFlags { found: 0x80 });
}

#[test]
fn err_bad_header_length() {
    let mut b = valid_blob();
    put_u32(&mut b, 12, 128);
    assert_eq!(parse_err(&b), FormatError::BadHeaderLength { found: 128 });
}

#[test]
fn err_non_zero_reserved() {
    for offset in 60..64 {
        let mut b = valid_blob();
        b[offset] = 1;
        assert_eq!(parse_err(&b), FormatError::NonZeroReserved { offset });
    }
}

#[test]
fn err_length_mismatch() {
    let blob = valid_blob();
    let n = blob.len() as u64;
    assert_eq!(
        parse_err(&blob[..100]),
        FormatError::LengthMismatch { header: n, actual: 100 }
    );
    let mut longer = blob.clone();
    longer.push(0);
    assert_eq!(
        parse_err(&longer),
        FormatError::LengthMismatch {
            header: n,
            actual: n + 1
        }
    );
    assert_eq!(
        parse_err(&with_u64(TOTAL, u64::MAX)),
        FormatError::LengthMismatch {
            header: u64::MAX,
            actual: n
        }
    );
}

#[test]
fn err_section_out_of_bounds() {
    let b = valid_blob();
    let (meta_len, data_off, data_len) = (get_u64(&b, META_LEN), get_u64(&b, DATA_OFF), get_u64(&b, DATA_LEN));
    let oob = |section, offset, len| FormatError::SectionOutOfBounds { section, offset, len };
    // Meta inside the header.
    assert_eq!(parse_err(&with_u64(META_OFF, 0)), oob(Section::Meta, 0, meta_len));
    assert_eq!(parse_err(&with_u64(META_OFF, 63)), oob(Section::Meta, 63, meta_len));
    // Meta past the end, and an overflowing end.
    assert_eq!(
        parse_err(&with_u64(META_LEN, u64::MAX)),
        oob(Section::Meta, 64, u64::MAX)
    );
    assert_eq!(
        parse_err(&with_u64(META_OFF, u64::MAX - 10)),
        oob(Section::Meta, u64::MAX - 10, meta_len)
    );
    assert_eq!(
        parse_err(&with_u64(META_LEN, b.len() as u64)),
        oob(Section::Meta, 64, b.len() as u64)
    );
    // Data: one byte too long, overflowing, inside the header.
    assert_eq!(
        parse_err(&with_u64(DATA_LEN, data_len + 1)),
        oob(Section::Data, data_off, data_len + 1)
    );
    assert_eq!(
        parse_err(&with_u64(DATA_LEN, u64::MAX - data_off + 1)),
        oob(Section::Data, data_off, u64::MAX - data_off + 1)
    );
    assert_eq!(parse_err(&with_u64(DATA_OFF, 0)), oob(Section::Data, 0, data_len));
    assert_eq!(
        parse_err(&with_u64(DATA_OFF, u64::MAX)),
        oob(Section::Data, u64::MAX, data_len)
    );
}

#[test]
fn err_data_misaligned() {
    let mut b = valid_blob();
    let (data_off, data_len) = (get_u64(&b, DATA_OFF), get_u64(&b, DATA_LEN));
    put_u64(&mut b, DATA_OFF, data_off + 16);
    put_u64(&mut b, DATA_LEN, data_len - 16);
    assert_eq!(parse_err(&b), FormatError::DataMisaligned { offset: data_off + 16 });
}

#[test]
fn err_sections_overlap() {
    let (meta_end, data_off, _) = layout();
    assert!(meta_end > 128, "the meta section spans 64..128");
    let mut b = valid_blob();
    put_u64(&mut b, DATA_OFF, 128);
    put_u64(&mut b, DATA_LEN, 10);
    assert_eq!(
        parse_err(&b),
        FormatError::SectionsOverlap {
            meta_end,
            data_offset: 128
        }
    );
    // Data starting inside the header is out of bounds first, not an overlap.
    assert!(data_off > 128);
}

#[test]
fn err_meta_not_after_header() {
    let mut b = valid_blob();
    let meta_len = get_u64(&b, META_LEN);
    put_u64(&mut b, META_OFF, 65);
    put_u64(&mut b, META_LEN, meta_len - 1);
    assert_eq!(parse_err(&b), FormatError::MetaNotAfterHeader { offset: 65 });
}

#[test]
fn err_data_not_after_meta() {
    let mut b = valid_blob();
    let (data_off, data_len) = (get_u64(&b, DATA_OFF), get_u64(&b, DATA_LEN));
    put_u64(&mut b, DATA_OFF, data_off + 64);
    put_u64(&mut b, DATA_LEN, data_len - 64);
    assert_eq!(
        parse_err(&b),
        FormatError::DataNotAfterMeta {
            offset: data_off + 64,
            expected: data_off
        }
    );
}

#[test]
fn err_trailing_bytes() {
    let mut b = valid_blob();
    let data_len = get_u64(&b, DATA_LEN);
    let total = b.len() as u64;
    put_u64(&mut b, DATA_LEN, data_len - 1);
    assert_eq!(
        parse_err(&b),
        FormatError::TrailingBytes {
            data_end: total - 1,
            total
        }
    );
}

#[test]
fn err_non_zero_padding() {
    let (meta_end, data_off, _) = layout();
    assert!(meta_end < data_off, "the valid blob has padding");
    for offset in [meta_end, data_off - 1] {
        let mut b = valid_blob();
        b[offset as usize] = 0xff;
        reseal(&mut b);
        assert_eq!(parse_err(&b), FormatError::NonZeroPadding { offset });
    }
}

#[test]
fn err_crc_mismatch() {
    let mut b = valid_blob();
    let stored = u32::from_le_bytes(b[CRC..CRC + 4].try_into().unwrap());
    let last = b.len() - 1;
    b[last] ^= 0x10;
    let computed = ctadepth_runtime::format::blob_checksum(&b);
    assert_eq!(parse_err(&b), FormatError::CrcMismatch { stored, computed });
    // Format 3 covers the version field: the plain CRC of the body is not what it stores.
    assert_ne!(stored, crc32fast::hash(&valid_blob()[64..]));
    let mut b = valid_blob();
    put_u32(&mut b, CRC, stored ^ 1);
    assert_eq!(
        parse_err(&b),
        FormatError::CrcMismatch {
            stored: stored ^ 1,
            computed: stored
        }
    );
}

#[test]
fn err_meta() {
    let rec = record(&meta(ModelConfig::tiny(), 0));
    // Cut in the middle of the record.
    assert_eq!(
        parse_err(&build_raw(&rec[..20], &[])),
        FormatError::Meta(MetaError::UnexpectedEnd)
    );
    assert_eq!(
        parse_err(&build_raw(&[], &[])),
        FormatError::Meta(MetaError::UnexpectedEnd)
    );
    // A preset longer than its 32-byte capacity.
    let mut long = vec![33u8];
    long.extend_from_slice(&[b'a'; 33]);
    long.extend_from_slice(&rec[5..]);
    assert_eq!(
        parse_err(&build_raw(&long, &[])),
        FormatError::Meta(MetaError::OutOfRange)
    );
    // Too many refine offsets for the 8-entry list (the list's length byte is at 35, see
    // meta_record_encoding_is_pinned).
    let refine_at = 35;
    assert_eq!(&rec[refine_at..refine_at + 3], &[2, 1, 2]);
    let mut many = rec[..refine_at].to_vec();
    many.push(9);
    many.extend_from_slice(&[2; 9]);
    many.extend_from_slice(&rec[refine_at + 3..]);
    assert_eq!(
        parse_err(&build_raw(&many, &[])),
        FormatError::Meta(MetaError::OutOfRange)
    );
    // A preset that is not UTF-8.
    let mut bad_utf8 = rec.clone();
    bad_utf8[1] = 0xff;
    assert_eq!(
        parse_err(&build_raw(&bad_utf8, &[])),
        FormatError::Meta(MetaError::BadUtf8)
    );
    // A height varint of five bytes exceeding u32.
    let mut varint = rec[..5].to_vec();
    varint.extend_from_slice(&[0xff; 5]);
    varint.extend_from_slice(&rec[6..]);
    assert_eq!(
        parse_err(&build_raw(&varint, &[])),
        FormatError::Meta(MetaError::BadVarint)
    );
}

#[test]
fn err_program_length_mismatch() {
    let rec = record(&meta(ModelConfig::tiny(), 10));
    for (given, remaining) in [(9usize, 9u64), (11, 11), (0, 0)] {
        let mut section = rec.clone();
        section.extend(std::iter::repeat_n(7u8, given));
        assert_eq!(
            parse_err(&build_raw(&section, &[])),
            FormatError::ProgramLengthMismatch {
                program_len: 10,
                remaining
            }
        );
    }
    let mut section = rec.clone();
    section.extend_from_slice(&[7; 10]);
    assert!(parse(&build_raw(&section, &[])).is_ok());
}

#[test]
fn err_config() {
    let mut c = ModelConfig::tiny();
    c.height = 100;
    match parse_err(&build(&meta(c, 0), &[], &[])) {
        FormatError::Config(e) => assert_eq!(e.field, "height"),
        e => panic!("{e:?}"),
    }
    let mut c = ModelConfig::tiny();
    c.refine_offsets.clear();
    match parse_err(&build(&meta(c, 0), &[], &[])) {
        FormatError::Config(e) => assert_eq!(e.field, "refine_offsets"),
        e => panic!("{e:?}"),
    }
}

#[test]
fn err_bad_arena_align() {
    for found in [0u32, 3, 48, u32::MAX] {
        let mut m = meta(ModelConfig::tiny(), 0);
        m.arena_align = found;
        assert_eq!(parse_err(&build(&m, &[], &[])), FormatError::BadArenaAlign { found });
    }
}

fn with_view(f: impl FnOnce(&BlobView<'_>)) {
    let blob = valid_blob();
    let a = Aligned::new(&blob);
    f(&BlobView::parse(a.bytes()).unwrap());
}

#[test]
fn err_item_align_invalid() {
    with_view(|v| {
        for align in [0u32, 1, 2, 4, 8, 24, 48, 128, 1 << 31, u32::MAX] {
            let r = ItemRef {
                offset: 0,
                len: 16,
                align,
            };
            assert_eq!(v.item(r), Err(FormatError::ItemAlignInvalid { align }));
            assert_eq!(v.item_i32(r), Err(FormatError::ItemAlignInvalid { align }));
        }
    });
}

#[test]
fn err_item_misaligned() {
    with_view(|v| {
        let r = ItemRef {
            offset: 16,
            len: 16,
            align: 32,
        };
        assert_eq!(v.item(r), Err(FormatError::ItemMisaligned { offset: 16, align: 32 }));
        let r = ItemRef {
            offset: 1,
            len: 0,
            align: 16,
        };
        assert_eq!(v.item_i8(r), Err(FormatError::ItemMisaligned { offset: 1, align: 16 }));
    });
}

#[test]
fn err_item_out_of_bounds() {
    with_view(|v| {
        let data_len = DATA_LEN_VALID as u64;
        for (offset, len) in [
            (0u32, 2561u32),
            (2560 - 16, 17),
            (2576, 0),
            (u32::MAX - 15, 16),
            (0, u32::MAX),
        ] {
            let r = ItemRef { offset, len, align: 16 };
            assert_eq!(v.item(r), Err(FormatError::ItemOutOfBounds { offset, len, data_len }));
        }
        // The last byte and an empty item at the end are inside.
        let r = ItemRef {
            offset: 2560 - 16,
            len: 16,
            align: 16,
        };
        assert_eq!(v.item(r).unwrap().len(), 16);
        let r = ItemRef {
            offset: 2560,
            len: 0,
            align: 64,
        };
        assert_eq!(v.item(r).unwrap().len(), 0);
    });
}

#[test]
fn err_item_length() {
    with_view(|v| {
        let r = ItemRef {
            offset: 0,
            len: 6,
            align: 16,
        };
        assert_eq!(v.item_i32(r), Err(FormatError::ItemLength { len: 6, elem_size: 4 }));
        let r = ItemRef { len: 7, ..r };
        assert_eq!(v.item_i16(r), Err(FormatError::ItemLength { len: 7, elem_size: 2 }));
        assert_eq!(v.item_i8(r).unwrap().len(), 7);
    });
}

/// On a big-endian target the multi-byte accessors refuse; on little-endian ones they read in
/// place (the other tests), and int8 works everywhere.
#[test]
fn err_big_endian_target() {
    with_view(|v| {
        if cfg!(target_endian = "big") {
            assert_eq!(v.item_i16(I16_REF), Err(FormatError::BigEndianTarget));
            assert_eq!(v.item_i32(I32_REF), Err(FormatError::BigEndianTarget));
        } else {
            assert!(v.item_i16(I16_REF).is_ok() && v.item_i32(I32_REF).is_ok());
        }
        assert!(v.item_i8(I8_REF).is_ok());
    });
}

#[test]
fn every_error_displays_an_actionable_message() {
    let errors = [
        FormatError::TooShort { len: 3 },
        FormatError::Misaligned { address: 0x2001 },
        FormatError::BadMagic { found: *b"NOTABLOB" },
        FormatError::UnsupportedVersion { found: 9 },
        FormatError::UnsupportedRounding { found: 4 },
        FormatError::UnsupportedFlags { found: 1 },
        FormatError::BadHeaderLength { found: 0 },
        FormatError::NonZeroReserved { offset: 61 },
        FormatError::LengthMismatch { header: 10, actual: 9 },
        FormatError::SectionOutOfBounds {
            section: Section::Data,
            offset: 1,
            len: 2,
        },
        FormatError::DataMisaligned { offset: 65 },
        FormatError::SectionsOverlap {
            meta_end: 200,
            data_offset: 128,
        },
        FormatError::MetaNotAfterHeader { offset: 65 },
        FormatError::DataNotAfterMeta {
            offset: 256,
            expected: 192,
        },
        FormatError::TrailingBytes { data_end: 5, total: 6 },
        FormatError::NonZeroPadding { offset: 100 },
        FormatError::CrcMismatch { stored: 1, computed: 2 },
        FormatError::Meta(MetaError::UnexpectedEnd),
        FormatError::ProgramLengthMismatch {
            program_len: 3,
            remaining: 4,
        },
        FormatError::Config(ctadepth_runtime::ConfigError {
            field: "height",
            reason: "must be a positive multiple of 32",
        }),
        FormatError::BadArenaAlign { found: 3 },
        FormatError::ItemAlignInvalid { align: 8 },
        FormatError::ItemMisaligned { offset: 1, align: 16 },
        FormatError::ItemOutOfBounds {
            offset: 1,
            len: 2,
            data_len: 3,
        },
        FormatError::ItemLength { len: 3, elem_size: 2 },
        FormatError::BigEndianTarget,
    ];
    let mut seen = std::collections::HashSet::new();
    for e in errors {
        let s = e.to_string();
        assert!(s.len() > 20, "{e:?}: {s}");
        assert!(seen.insert(s), "{e:?}: duplicate message");
    }
    assert!(FormatError::Misaligned { address: 0x2001 }
        .to_string()
        .contains("0x2001"));
    assert!(FormatError::Config(ctadepth_runtime::ConfigError {
        field: "height",
        reason: "x"
    })
    .to_string()
    .contains("height"));
}

// ---------------------------------------------------------------- embedding

#[test]
fn aligned_blob_macro_embeds_at_64() {
    let bytes: &'static [u8] = ctadepth_runtime::aligned_blob!("format_fuzz.rs");
    assert_eq!(bytes.as_ptr() as usize % 64, 0);
    assert_eq!(bytes, include_bytes!("format_fuzz.rs"));

    static BLOB: AlignedBlob<5> = AlignedBlob(*b"abcde");
    assert_eq!(BLOB.as_bytes().as_ptr() as usize % 64, 0);
    assert_eq!(core::mem::align_of::<AlignedBlob<1>>(), 64);

    // A valid blob copied into an AlignedBlob on the stack parses in place.
    let blob = valid_blob();
    let mut stack = AlignedBlob([0u8; 4096]);
    stack.0[..blob.len()].copy_from_slice(&blob);
    let v = BlobView::parse(&stack.as_bytes()[..blob.len()]).unwrap();
    assert_eq!(v.data().as_ptr() as usize % 64, 0);
}
