//! Tests of the frame, npy and PNG helpers.

use super::*;
use image::{GrayImage, ImageBuffer, Rgba, RgbaImage};
use ndarray::{Array2, Array4, ShapeBuilder};

/// A deterministic (3, h, w) frame with distinct values in [0, 1].
fn test_frame(h: usize, w: usize) -> Array3<f32> {
    Array3::from_shape_fn((3, h, w), |(c, y, x)| {
        ((c * 1000 + y * 37 + x * 11) % 251) as f32 / 250.0
    })
}

fn msg(e: &IoError) -> String {
    e.to_string()
}

#[test]
fn io_error_is_send_sync_for_anyhow() {
    fn assert_send_sync<T: Send + Sync + std::error::Error + 'static>() {}
    assert_send_sync::<IoError>();
}

// ---------- .npy frames ----------

#[test]
fn npy_frame_round_trip_3d() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.npy");
    let a = test_frame(4, 6);
    write_npy(&p, &a.view()).unwrap();
    let f = load_frame(&p, 6, 4).unwrap();
    assert_eq!(f.chw, a);
    assert_eq!(f.original_size, (6, 4));
    assert!(f.chw.is_standard_layout());
}

#[test]
fn npy_frame_accepts_batch_of_one() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.NPY");
    let a = test_frame(3, 5);
    let a4: Array4<f32> = a.clone().insert_axis(Axis(0));
    write_npy(&p, &a4.view()).unwrap();
    let f = load_frame(&p, 5, 3).unwrap();
    assert_eq!(f.chw, a);
    assert_eq!(f.original_size, (5, 3));
}

#[test]
fn npy_frame_fortran_order_is_read_correctly() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.npy");
    let a = test_frame(3, 4);
    let mut f_order = Array3::<f32>::zeros((3, 3, 4).f());
    f_order.assign(&a);
    ndarray_npy::write_npy(&p, &f_order).unwrap();
    let f = load_frame(&p, 4, 3).unwrap();
    assert_eq!(f.chw, a);
    assert!(f.chw.is_standard_layout());
}

#[test]
fn npy_frame_wrong_shape_names_file_and_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("wrong.npy");
    write_npy(&p, &test_frame(4, 6).view()).unwrap();
    let e = load_frame(&p, 8, 5).unwrap_err();
    assert!(matches!(e, IoError::FrameShape { .. }), "{e:?}");
    let m = msg(&e);
    assert!(m.contains(&p.display().to_string()), "{m}");
    assert!(m.contains("[3, 4, 6]"), "{m}");
    assert!(m.contains("[3, 5, 8]"), "{m}");

    // Wrong number of channels / dimensions.
    let q = dir.path().join("chan.npy");
    write_npy(&q, &Array3::<f32>::zeros((4, 5, 8)).view()).unwrap();
    let m = msg(&load_frame(&q, 8, 5).unwrap_err());
    assert!(m.contains("[4, 5, 8]") && m.contains("[3, 5, 8]"), "{m}");
    let r = dir.path().join("flat.npy");
    write_npy(&r, &Array2::<f32>::zeros((5, 8)).view()).unwrap();
    let m = msg(&load_frame(&r, 8, 5).unwrap_err());
    assert!(m.contains("[5, 8]") && m.contains("flat.npy"), "{m}");
    let s = dir.path().join("batch2.npy");
    write_npy(&s, &Array4::<f32>::zeros((2, 3, 5, 8)).view()).unwrap();
    let m = msg(&load_frame(&s, 8, 5).unwrap_err());
    assert!(m.contains("[2, 3, 5, 8]"), "{m}");
}

#[test]
fn npy_frame_nan_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nan.npy");
    let mut a = test_frame(2, 3);
    a[[1, 0, 2]] = f32::NAN;
    a[[2, 1, 1]] = f32::INFINITY;
    write_npy(&p, &a.view()).unwrap();
    let e = load_frame(&p, 3, 2).unwrap_err();
    match &e {
        IoError::NonFinite { count, index, .. } => {
            assert_eq!(*count, 2);
            assert_eq!(*index, [1, 0, 2]);
        }
        other => panic!("unexpected {other:?}"),
    }
    let m = msg(&e);
    assert!(m.contains("nan.npy") && m.contains("non-finite"), "{m}");
}

#[test]
fn npy_wrong_dtype_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f64.npy");
    let a = Array3::<f64>::zeros((3, 2, 2));
    ndarray_npy::write_npy(&p, &a).unwrap();
    let e = load_frame(&p, 2, 2).unwrap_err();
    assert!(matches!(e, IoError::NpyDtype { .. }), "{e:?}");
    let m = msg(&e);
    assert!(m.contains("f64.npy"), "{m}");
    assert!(m.contains("float32") && m.contains("<f8"), "{m}");
    // read_npy reports the same.
    assert!(matches!(read_npy(&p), Err(IoError::NpyDtype { .. })));
}

#[test]
fn npy_missing_and_garbage_files() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("missing.npy");
    let e = load_frame(&p, 2, 2).unwrap_err();
    assert!(matches!(e, IoError::Read { .. }), "{e:?}");
    assert!(msg(&e).contains("missing.npy"));

    let q = dir.path().join("garbage.npy");
    std::fs::write(&q, b"this is not an npy file at all").unwrap();
    let e = read_npy(&q).unwrap_err();
    assert!(matches!(e, IoError::NpyRead { .. }), "{e:?}");
    assert!(msg(&e).contains("garbage.npy"));

    // Truncated data.
    let r = dir.path().join("trunc.npy");
    write_npy(&r, &test_frame(4, 4).view()).unwrap();
    let bytes = std::fs::read(&r).unwrap();
    std::fs::write(&r, &bytes[..bytes.len() - 10]).unwrap();
    let e = load_frame(&r, 4, 4).unwrap_err();
    assert!(matches!(e, IoError::NpyRead { .. }), "{e:?}");
    assert!(msg(&e).contains("trunc.npy"));
}

#[test]
fn zero_net_size_is_an_error() {
    let e = load_frame(Path::new("x.png"), 0, 4).unwrap_err();
    assert!(matches!(e, IoError::NetSize { .. }), "{e:?}");
}

// ---------- write_npy / read_npy ----------

#[test]
fn write_npy_creates_dirs_and_writes_c_order() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a/b/c/t.npy");
    let a = Array2::from_shape_fn((3, 5), |(i, j)| (i * 10 + j) as f32);
    let t = a.t(); // Fortran-contiguous view of shape (5, 3).
    write_npy(&p, &t).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    let header = String::from_utf8_lossy(&bytes[..128]);
    assert!(header.contains("'fortran_order': False"), "{header}");
    assert!(header.contains("'<f4'"), "{header}");
    let back = read_npy(&p).unwrap();
    assert_eq!(back.shape(), &[5, 3]);
    assert_eq!(back, t.into_dyn());

    // A strided (non-contiguous) view also round-trips.
    let q = dir.path().join("strided.npy");
    let s = a.slice(ndarray::s![.., ..;2]);
    write_npy(&q, &s).unwrap();
    assert_eq!(read_npy(&q).unwrap(), s.into_dyn());

    // Scalars (0-d) and high-dimensional arrays.
    let r = dir.path().join("d0.npy");
    let z = ndarray::arr0(2.5f32);
    write_npy(&r, &z.view()).unwrap();
    assert_eq!(read_npy(&r).unwrap(), z.into_dyn());
}

#[test]
fn write_npy_to_unwritable_place_errors() {
    let dir = tempfile::tempdir().unwrap();
    let blocker = dir.path().join("file");
    std::fs::write(&blocker, b"x").unwrap();
    let p = blocker.join("sub/t.npy");
    let e = write_npy(&p, &test_frame(1, 1).view()).unwrap_err();
    assert!(matches!(e, IoError::Write { .. }), "{e:?}");
    assert!(msg(&e).contains("file"), "{}", msg(&e));
}

// ---------- image frames ----------

#[test]
fn png_at_network_size_gives_exact_values_in_chw_rgb_order() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.png");
    let (w, h) = (5u32, 3u32);
    let px = |x: u32, y: u32| [(x * 50 + y) as u8, (200 - x * 10 - y * 3) as u8, (x * y * 7 + 1) as u8];
    let img = RgbImage::from_fn(w, h, |x, y| Rgb(px(x, y)));
    img.save(&p).unwrap();
    let f = load_frame(&p, w as usize, h as usize).unwrap();
    assert_eq!(f.chw.dim(), (3, 3, 5));
    assert_eq!(f.original_size, (5, 3));
    for y in 0..h {
        for x in 0..w {
            for (c, &v) in px(x, y).iter().enumerate() {
                assert_eq!(
                    f.chw[[c, y as usize, x as usize]],
                    f32::from(v) / 255.0,
                    "c={c} y={y} x={x}"
                );
            }
        }
    }
    // Spot checks of channel order.
    assert_eq!(f.chw[[0, 2, 4]], 202.0 / 255.0);
    assert_eq!(f.chw[[1, 2, 4]], 154.0 / 255.0);
    assert_eq!(f.chw[[2, 2, 4]], 57.0 / 255.0);
}

#[test]
fn png_of_other_size_is_resized_and_original_size_reported() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("big.png");
    // Left half dark, right half bright, constant green.
    let img = RgbImage::from_fn(
        16,
        12,
        |x, _| {
            if x < 8 {
                Rgb([20, 100, 0])
            } else {
                Rgb([230, 100, 255])
            }
        },
    );
    img.save(&p).unwrap();
    let f = load_frame(&p, 8, 6).unwrap();
    assert_eq!(f.chw.dim(), (3, 6, 8));
    assert_eq!(f.original_size, (16, 12));
    // Constant channel stays constant (up to rounding), all in [0, 1].
    for &v in f.chw.index_axis(Axis(0), 1).iter() {
        assert!((v - 100.0 / 255.0).abs() <= 1.0 / 255.0 + 1e-6, "{v}");
    }
    assert!(f.chw.iter().all(|v| (0.0..=1.0).contains(v)));
    // The edge is preserved in the right place.
    assert!(f.chw[[0, 3, 0]] < 0.1 && f.chw[[0, 3, 7]] > 0.9);

    // Upscaling works as well.
    let g = load_frame(&p, 20, 15).unwrap();
    assert_eq!(g.chw.dim(), (3, 15, 20));
    assert_eq!(g.original_size, (16, 12));
}

#[test]
fn grey_png_becomes_three_equal_channels() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("grey.png");
    let img = GrayImage::from_fn(4, 2, |x, y| image::Luma([(x * 60 + y * 7) as u8]));
    img.save(&p).unwrap();
    let f = load_frame(&p, 4, 2).unwrap();
    for y in 0..2 {
        for x in 0..4 {
            let v = (x * 60 + y * 7) as f32 / 255.0;
            for c in 0..3 {
                assert_eq!(f.chw[[c, y, x]], v);
            }
        }
    }
}

#[test]
fn rgba_png_drops_alpha() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rgba.png");
    let img = RgbaImage::from_pixel(3, 2, Rgba([10, 20, 30, 0]));
    img.save(&p).unwrap();
    let f = load_frame(&p, 3, 2).unwrap();
    assert_eq!(f.chw[[0, 1, 2]], 10.0 / 255.0);
    assert_eq!(f.chw[[1, 1, 2]], 20.0 / 255.0);
    assert_eq!(f.chw[[2, 1, 2]], 30.0 / 255.0);
}

#[test]
fn sixteen_bit_png_is_scaled_by_65535() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("deep.png");
    let img: ImageBuffer<Rgb<u16>, Vec<u16>> =
        ImageBuffer::from_fn(3, 2, |x, y| Rgb([x as u16 * 20000, 65535, y as u16 * 300]));
    img.save(&p).unwrap();
    let f = load_frame(&p, 3, 2).unwrap();
    assert_eq!(f.chw[[0, 0, 2]], 40000.0 / 65535.0);
    assert_eq!(f.chw[[1, 1, 0]], 1.0);
    assert_eq!(f.chw[[2, 1, 1]], 300.0 / 65535.0);

    let q = dir.path().join("deep_grey.png");
    let g: ImageBuffer<image::Luma<u16>, Vec<u16>> = ImageBuffer::from_pixel(2, 2, image::Luma([32768]));
    g.save(&q).unwrap();
    let f = load_frame(&q, 2, 2).unwrap();
    assert!(f.chw.iter().all(|&v| v == 32768.0 / 65535.0));
}

#[test]
fn jpeg_frame_decodes_approximately() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.jpg");
    let img = RgbImage::from_pixel(16, 16, Rgb([200, 50, 100]));
    img.save(&p).unwrap();
    let f = load_frame(&p, 16, 16).unwrap();
    assert_eq!(f.original_size, (16, 16));
    let want = [200.0 / 255.0, 50.0 / 255.0, 100.0 / 255.0];
    for (c, &v) in want.iter().enumerate() {
        assert!((f.chw[[c, 8, 8]] - v).abs() < 0.03);
    }
}

#[test]
fn corrupt_or_missing_image_names_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("corrupt.png");
    // A PNG signature followed by garbage.
    let mut bytes = b"\x89PNG\r\n\x1a\n".to_vec();
    bytes.extend_from_slice(b"garbage garbage garbage garbage");
    std::fs::write(&p, &bytes).unwrap();
    let e = load_frame(&p, 4, 4).unwrap_err();
    assert!(matches!(e, IoError::Decode { .. }), "{e:?}");
    assert!(msg(&e).contains(&p.display().to_string()), "{}", msg(&e));

    let q = dir.path().join("text.jpg");
    std::fs::write(&q, b"hello").unwrap();
    let e = load_frame(&q, 4, 4).unwrap_err();
    assert!(matches!(e, IoError::Decode { .. }), "{e:?}");
    assert!(msg(&e).contains("text.jpg"));

    let r = dir.path().join("nope.png");
    let e = load_frame(&r, 4, 4).unwrap_err();
    assert!(matches!(e, IoError::Read { .. }), "{e:?}");
    assert!(msg(&e).contains("nope.png"));
}

// ---------- argument parsing ----------

#[test]
fn intrinsics_good() {
    assert_eq!(
        parse_intrinsics("518.8,519.5,325.6,253.7").unwrap(),
        [518.8, 519.5, 325.6, 253.7]
    );
    assert_eq!(
        parse_intrinsics(" 500 , 500.5,320 , 2.4e2 ").unwrap(),
        [500.0, 500.5, 320.0, 240.0]
    );
    assert_eq!(parse_intrinsics("-1,+2,0,3").unwrap(), [-1.0, 2.0, 0.0, 3.0]);
}

#[test]
fn intrinsics_bad() {
    for bad in [
        "1,2,3",
        "1,2,3,4,5",
        "",
        "1,2,,4",
        "1,2,three,4",
        "1;2;3;4",
        "NaN,1,2,3",
        "1,inf,2,3",
        "1,2,-infinity,3",
        "1,2,3,1e39",
    ] {
        let e = parse_intrinsics(bad).unwrap_err();
        assert!(matches!(e, IoError::Intrinsics { .. }), "{bad}: {e:?}");
        assert!(msg(&e).contains(&format!("'{bad}'")), "{}", msg(&e));
    }
    assert!(msg(&parse_intrinsics("1,2,3").unwrap_err()).contains("found 3"));
    assert!(msg(&parse_intrinsics("1,x,3,4").unwrap_err()).contains("fy"));
    assert!(msg(&parse_intrinsics("1,2,nan,4").unwrap_err()).contains("not finite"));
}

#[test]
fn frame_arg_good() {
    assert_eq!(parse_frame_arg("-1=a.png").unwrap(), (-1, PathBuf::from("a.png")));
    assert_eq!(parse_frame_arg("+1=b.npy").unwrap(), (1, PathBuf::from("b.npy")));
    assert_eq!(parse_frame_arg("0=c").unwrap(), (0, PathBuf::from("c")));
    assert_eq!(
        parse_frame_arg("1=dir/x=y.png").unwrap(),
        (1, PathBuf::from("dir/x=y.png"))
    );
    assert_eq!(
        parse_frame_arg(" -2 =/abs/p.png").unwrap(),
        (-2, PathBuf::from("/abs/p.png"))
    );
}

#[test]
fn frame_arg_bad() {
    for bad in ["x=a", "1", "=a", "1=", "1.5=a", "--1=a", "", "99999999999=a"] {
        let e = parse_frame_arg(bad).unwrap_err();
        assert!(matches!(e, IoError::FrameArg { .. }), "{bad}: {e:?}");
        assert!(msg(&e).contains(&format!("'{bad}'")), "{}", msg(&e));
    }
    assert!(msg(&parse_frame_arg("1").unwrap_err()).contains("missing '='"));
    assert!(msg(&parse_frame_arg("=a").unwrap_err()).contains("missing OFFSET"));
    assert!(msg(&parse_frame_arg("x=a").unwrap_err()).contains("not an integer"));
}

// ---------- depth PNG ----------

fn brightness(img: &RgbImage, x: u32, y: u32) -> u32 {
    img.get_pixel(x, y).0.iter().map(|&v| u32::from(v)).sum()
}

#[test]
fn magma_table_brightness_is_monotonic() {
    let mut last = 0u32;
    for i in 0..=256 {
        let c = magma(f64::from(i) / 256.0);
        let s = c.iter().map(|&v| u32::from(v)).sum::<u32>();
        assert!(s >= last, "t={}", i);
        last = s;
    }
    assert_eq!(magma(-1.0), magma(0.0));
    assert_eq!(magma(2.0), magma(1.0));
    assert_eq!(magma(f64::NAN), magma(0.0));
}

#[test]
fn depth_png_size_ordering_and_invalid_pixels() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("out/depth.png");
    let (h, w) = (5usize, 7usize);
    // Depth grows to the right: x = 0 nearest.
    let mut d = Array2::from_shape_fn((h, w), |(_, x)| 1.0 + x as f32);
    d[[2, 3]] = 0.0;
    d[[4, 6]] = f32::NAN;
    d[[0, 5]] = -3.0;
    d[[1, 1]] = f32::INFINITY;
    write_depth_png(&p, &d.view()).unwrap();
    let img = image::open(&p).unwrap();
    assert_eq!((img.width(), img.height()), (w as u32, h as u32));
    let img = img.to_rgb8();
    for (x, y) in [(3, 2), (6, 4), (5, 0), (1, 1)] {
        assert_eq!(img.get_pixel(x, y).0, [0, 0, 0], "({x}, {y})");
    }
    // Row 3 is fully valid: brightness falls as depth grows.
    for x in 1..w as u32 {
        assert!(brightness(&img, x - 1, 3) > brightness(&img, x, 3), "x={x}");
    }
    // Even the farthest valid pixel is not black.
    assert!(brightness(&img, 6, 3) > 0);
}

#[test]
fn depth_png_is_robust_to_outliers() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("depth.png");
    // 400 pixels: 2% is 8 pixels, so 3 outliers at each end are cut off.
    let mut d = Array2::from_shape_fn((20, 20), |(y, x)| 2.0 + (y * 20 + x) as f32 * 0.02);
    d[[0, 0]] = 1e-4; // absurdly near
    d[[0, 1]] = 1e-30; // 1/d overflows f32
    d[[0, 2]] = 1e-3;
    d[[19, 19]] = 1e30; // absurdly far
    d[[19, 18]] = 1e6;
    d[[19, 17]] = 1e4;
    write_depth_png(&p, &d.view()).unwrap();
    let img = image::open(&p).unwrap().to_rgb8();
    // Without percentiles, everything but the outliers would share one
    // colour; with them, the ordinary range spans most of the map.
    let near = brightness(&img, 3, 0);
    let far = brightness(&img, 16, 19);
    assert!(near > far + 300, "near {near} far {far}");
}

#[test]
fn depth_png_degenerate_maps_do_not_panic() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("invalid.png");
    write_depth_png(&p, &Array2::<f32>::zeros((3, 4)).view()).unwrap();
    let img = image::open(&p).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (4, 3));
    assert!(img.pixels().all(|px| px.0 == [0, 0, 0]));

    let q = dir.path().join("const.png");
    write_depth_png(&q, &Array2::<f32>::from_elem((3, 4), 2.5).view()).unwrap();
    let img = image::open(&q).unwrap().to_rgb8();
    let first = *img.get_pixel(0, 0);
    assert!(img.pixels().all(|px| *px == first));
    assert_ne!(first.0, [0, 0, 0]);

    let r = dir.path().join("one.png");
    write_depth_png(&r, &Array2::<f32>::from_elem((1, 1), 7.0).view()).unwrap();

    let e = write_depth_png(&dir.path().join("empty.png"), &Array2::<f32>::zeros((0, 4)).view()).unwrap_err();
    assert!(matches!(e, IoError::DepthSize { .. }), "{e:?}");
    assert!(msg(&e).contains("empty.png"));

    // Non-standard layout input (transposed view).
    let t = Array2::from_shape_fn((3, 6), |(y, x)| 1.0 + (x + y) as f32);
    let s = dir.path().join("t.png");
    write_depth_png(&s, &t.t()).unwrap();
    assert_eq!(image::open(&s).unwrap().to_rgb8().dimensions(), (3, 6));
}
