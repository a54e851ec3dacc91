//! Writer → parser round trips: every field and item the converter writes comes back unchanged
//! from the runtime's zero-copy parser.

use ctadepth_converter::blob::{AlignedBytes, BlobError, BlobWriter};
use ctadepth_runtime::format::{
    BlobView, FormatError, ItemRef, RoundingMode, BLOB_ALIGN, FORMAT_VERSION, HEADER_LEN, MAGIC,
};
use ctadepth_runtime::ModelConfig;

fn parse(bytes: &AlignedBytes) -> BlobView<'_> {
    BlobView::parse(bytes).expect("the writer's blob parses")
}

#[test]
fn tiny_config_and_items_round_trip() {
    let config = ModelConfig::tiny();
    let mut w = BlobWriter::new(config.clone(), 123_456, 64);
    w.set_producer("blob_roundtrip test").unwrap();

    let w8: Vec<i8> = (0..=254).map(|i| (i - 127) as i8).collect();
    let w16: Vec<i16> = vec![i16::MIN, -1, 0, 1, i16::MAX, 0x1234];
    let w32: Vec<i32> = vec![i32::MIN, -1, 0, 1, i32::MAX, 0x1234_5678, 1 << 30];
    let raw: Vec<u8> = (0..100u8).collect();

    let r8 = w.add_item_i8(&w8, 16).unwrap();
    let r16 = w.add_item_i16(&w16, 64).unwrap();
    let r32 = w.add_item_i32(&w32, 16).unwrap();
    let rraw = w.add_item(&raw, 64).unwrap();
    let rempty = w.add_item(&[], 16).unwrap();
    for r in [r8, r16, r32, rraw, rempty] {
        assert_eq!(r.offset % r.align, 0, "{r:?}");
    }
    assert_eq!((r16.align, rraw.align), (64, 64));
    assert_eq!(r16.offset, 256, "255 int8 bytes then padding to 64");

    let program: Vec<u8> = (0..77u8).map(|i| i.wrapping_mul(37)).collect();
    let blob = w.finish(&program).unwrap();
    let aligned = AlignedBytes::copy_from(&blob);
    let view = parse(&aligned);

    // Header.
    assert_eq!(&blob[..8], &MAGIC);
    let h = view.header();
    assert_eq!(h.version, FORMAT_VERSION);
    assert_eq!(view.rounding(), RoundingMode::HalfUpQ31);
    assert_eq!(h.flags, 0);
    assert_eq!(h.header_len as usize, HEADER_LEN);
    assert_eq!(h.total_len, blob.len() as u64);
    assert_eq!(h.meta_offset, HEADER_LEN as u64);
    assert_eq!(h.data_offset % BLOB_ALIGN as u64, 0);
    assert_eq!(h.data_offset + h.data_len, h.total_len);
    assert_eq!(&blob[60..64], &[0; 4]);

    // Meta.
    let meta = view.meta();
    assert_eq!(view.config(), &config);
    assert_eq!(meta.arena_bytes, 123_456);
    assert_eq!(meta.arena_align, 64);
    assert_eq!(meta.program_len, 77);
    assert_eq!(meta.producer.as_str(), "blob_roundtrip test");
    assert_eq!(view.program(), &program[..]);

    // Items, typed and raw, zero-copy (they point into the aligned buffer).
    assert_eq!(view.item_i8(r8).unwrap(), &w8[..]);
    assert_eq!(view.item_i16(r16).unwrap(), &w16[..]);
    assert_eq!(view.item_i32(r32).unwrap(), &w32[..]);
    assert_eq!(view.item(rraw).unwrap(), &raw[..]);
    assert_eq!(view.item(rempty).unwrap(), &[] as &[u8]);
    let base = aligned.as_ptr() as usize;
    let item = view.item(r16).unwrap();
    assert_eq!(
        item.as_ptr() as usize,
        base + h.data_offset as usize + r16.offset as usize
    );
    assert_eq!(item.as_ptr() as usize % 64, 0);
    assert_eq!(view.data().len() as u64, h.data_len);
}

#[test]
fn empty_program_and_no_data() {
    let blob = BlobWriter::new(ModelConfig::tiny(), 0, 16).finish(&[]).unwrap();
    let aligned = AlignedBytes::copy_from(&blob);
    let view = parse(&aligned);
    assert!(view.program().is_empty());
    assert!(view.data().is_empty());
    assert_eq!(view.meta().program_len, 0);
    assert_eq!(view.header().data_offset, blob.len() as u64);
    assert_eq!(blob.len() % 64, 0);
}

#[test]
fn paper_config_round_trips() {
    let mut w = BlobWriter::new(ModelConfig::paper(), u64::MAX, 1 << 12);
    let r = w.add_item(&[7; 1000], 32).unwrap();
    let blob = w.finish(b"p").unwrap();
    let aligned = AlignedBytes::copy_from(&blob);
    let view = parse(&aligned);
    assert_eq!(view.config(), &ModelConfig::paper());
    assert_eq!(view.meta().arena_bytes, u64::MAX);
    assert_eq!(view.meta().arena_align, 4096);
    assert_eq!(view.item(r).unwrap(), &[7; 1000][..]);
}

#[test]
fn writer_is_deterministic() {
    let build = || {
        let mut w = BlobWriter::new(ModelConfig::tiny(), 10, 16);
        w.add_item_i32(&[1, 2, 3], 16).unwrap();
        w.finish(&[9, 9]).unwrap()
    };
    assert_eq!(build(), build());
}

#[test]
fn writer_rejects_what_the_parser_would() {
    let mut w = BlobWriter::new(ModelConfig::tiny(), 0, 16);
    for align in [0, 1, 8, 24, 128] {
        assert_eq!(w.add_item(&[1], align), Err(BlobError::BadItemAlign { align }));
    }
    assert!(matches!(
        w.set_producer(&"x".repeat(65)),
        Err(BlobError::ProducerTooLong { len: 65 })
    ));
    let mut bad = ModelConfig::tiny();
    bad.height = 100;
    assert!(matches!(
        BlobWriter::new(bad, 0, 16).finish(&[]),
        Err(BlobError::Config(e)) if e.field == "height"
    ));
    assert_eq!(
        BlobWriter::new(ModelConfig::tiny(), 0, 3).finish(&[]),
        Err(BlobError::BadArenaAlign(3))
    );
}

#[test]
fn written_blob_rejects_corruption_and_bad_refs() {
    let mut w = BlobWriter::new(ModelConfig::tiny(), 0, 16);
    let r = w.add_item(&[1; 64], 64).unwrap();
    let blob = w.finish(&[5; 10]).unwrap();

    // Misaligned base.
    let mut shifted = vec![0u8; blob.len() + 1];
    shifted[1..].copy_from_slice(&blob);
    let aligned_shifted = AlignedBytes::copy_from(&shifted);
    assert!(matches!(
        BlobView::parse(&aligned_shifted[1..]),
        Err(FormatError::Misaligned { .. })
    ));

    // A flipped data byte.
    let mut corrupt = AlignedBytes::copy_from(&blob);
    let last = corrupt.len() - 1;
    corrupt.as_mut_slice()[last] ^= 1;
    assert!(matches!(
        BlobView::parse(&corrupt),
        Err(FormatError::CrcMismatch { .. })
    ));

    let aligned = AlignedBytes::copy_from(&blob);
    let view = BlobView::parse(&aligned).unwrap();
    let past = ItemRef { offset: 64, ..r };
    assert!(matches!(view.item(past), Err(FormatError::ItemOutOfBounds { .. })));
    let odd = ItemRef { len: 63, ..r };
    assert!(matches!(
        view.item_i16(odd),
        Err(FormatError::ItemLength { len: 63, elem_size: 2 })
    ));
}
