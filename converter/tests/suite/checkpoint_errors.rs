//! Error paths (and a few happy paths) of checkpoint loading: every error must be the right
//! variant and its message must name the offending key or configuration field.

use std::collections::HashMap;

use ctadepth_converter::checkpoint::*;
use ctadepth_runtime::ModelConfig;
use safetensors::tensor::{Dtype, TensorView};

fn tensor(shape: &[usize], data: &[f32]) -> Tensor {
    Tensor {
        shape: shape.to_vec(),
        data: data.to_vec(),
    }
}

/// A handful of parameters; every value is exactly representable in f16.
fn params() -> Vec<(String, Tensor)> {
    let ramp = |n: usize| (0..n).map(|i| i as f32 * 0.25 - 1.0).collect::<Vec<_>>();
    vec![
        ("enc.conv.weight".into(), tensor(&[2, 1, 2, 2], &ramp(8))),
        ("enc.conv.bias".into(), tensor(&[2], &[0.5, -0.5])),
        ("head.fc.weight".into(), tensor(&[3, 2], &ramp(6))),
        ("head.fc.bias".into(), tensor(&[3], &[1.0, 2.0, -3.0])),
    ]
}

fn decls() -> Vec<ParamDecl> {
    params()
        .into_iter()
        .map(|(key, t)| ParamDecl { key, shape: t.shape })
        .collect()
}

fn decl(key: &str, shape: &[usize]) -> ParamDecl {
    ParamDecl {
        key: key.into(),
        shape: shape.to_vec(),
    }
}

fn good_bytes(dtype: DType) -> Vec<u8> {
    Checkpoint::write(&ModelConfig::tiny(), &params(), dtype).unwrap()
}

fn load(dtype: DType) -> Checkpoint {
    Checkpoint::from_bytes(&good_bytes(dtype)).unwrap()
}

fn tiny_json() -> serde_json::Map<String, serde_json::Value> {
    match serde_json::to_value(ModelConfig::tiny()).unwrap() {
        serde_json::Value::Object(m) => m,
        _ => unreachable!(),
    }
}

fn meta(version: Option<&str>, config: Option<String>) -> HashMap<String, String> {
    let mut m = HashMap::new();
    if let Some(v) = version {
        m.insert(VERSION_KEY.to_string(), v.to_string());
    }
    if let Some(c) = config {
        m.insert(CONFIG_KEY.to_string(), c);
    }
    m
}

fn good_meta() -> HashMap<String, String> {
    meta(Some("1"), Some(serde_json::to_string(&tiny_json()).unwrap()))
}

/// A safetensors file written directly with the library (any dtype, any metadata).
fn raw_file(metadata: Option<HashMap<String, String>>, tensors: &[(&str, Dtype, &[usize], Vec<u8>)]) -> Vec<u8> {
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|(k, dt, shape, bytes)| (k.to_string(), TensorView::new(*dt, shape.to_vec(), bytes).unwrap()))
        .collect();
    safetensors::serialize(views, &metadata).unwrap()
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn f16_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|&x| half::f16::from_f32(x).to_le_bytes()).collect()
}

/// A file with good tensors and the given metadata.
fn with_meta(metadata: Option<HashMap<String, String>>) -> Vec<u8> {
    let w = f32_bytes(&[1.0, 2.0]);
    raw_file(metadata, &[("enc.conv.bias", Dtype::F32, &[2], w)])
}

fn err_of(bytes: &[u8]) -> CheckpointError {
    Checkpoint::from_bytes(bytes).expect_err("the checkpoint should be rejected")
}

fn config_err(json: serde_json::Map<String, serde_json::Value>) -> CheckpointError {
    let config = serde_json::to_string(&json).unwrap();
    err_of(&with_meta(Some(meta(Some("1"), Some(config)))))
}

// ---------------------------------------------------------------- not a safetensors file

#[test]
fn random_bytes_are_not_safetensors() {
    let mut state = 0x1234_5678_u32;
    let random: Vec<u8> = (0..1000)
        .map(|_| {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (state >> 24) as u8
        })
        .collect();
    for bytes in [&random[..], b"definitely not a checkpoint", &[], &[0xff; 8]] {
        let err = err_of(bytes);
        assert!(matches!(err, CheckpointError::Safetensors(_)), "{err:?}");
        assert!(err.to_string().contains("not a valid safetensors file"), "{err}");
    }
}

#[test]
fn truncated_file_is_rejected() {
    let bytes = good_bytes(DType::F32);
    let err = err_of(&bytes[..bytes.len() - 4]);
    assert!(matches!(err, CheckpointError::Safetensors(_)), "{err:?}");
    assert!(err.to_string().contains("truncated"), "{err}");
    // Every truncation is an error, never a panic.
    for len in 0..bytes.len() {
        assert!(
            matches!(err_of(&bytes[..len]), CheckpointError::Safetensors(_)),
            "length {len}"
        );
    }
}

#[test]
fn corrupted_bytes_never_panic() {
    let bytes = good_bytes(DType::F16);
    for i in 0..bytes.len() {
        for flip in [0x01u8, 0x80, 0xff] {
            let mut b = bytes.clone();
            b[i] ^= flip;
            // Any outcome but a panic is fine (a flipped data byte may still parse).
            let _ = Checkpoint::from_bytes(&b);
        }
    }
}

// ---------------------------------------------------------------- metadata

#[test]
fn missing_metadata_is_named() {
    let err = err_of(&with_meta(None));
    assert!(
        matches!(err, CheckpointError::MissingMetadata { key } if key == VERSION_KEY),
        "{err:?}"
    );
    assert!(err.to_string().contains("`ctadepth.format_version`"), "{err}");

    let err = err_of(&with_meta(Some(meta(Some("1"), None))));
    assert!(
        matches!(err, CheckpointError::MissingMetadata { key } if key == CONFIG_KEY),
        "{err:?}"
    );
    assert!(err.to_string().contains("`ctadepth.config`"), "{err}");
}

#[test]
fn wrong_version_is_rejected() {
    let config = serde_json::to_string(&tiny_json()).unwrap();
    let err = err_of(&with_meta(Some(meta(Some("2"), Some(config)))));
    assert!(
        matches!(&err, CheckpointError::UnsupportedVersion { found } if found == "2"),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("ctadepth.format_version") && msg.contains("\"2\""),
        "{msg}"
    );
}

// ---------------------------------------------------------------- configuration

#[test]
fn config_unknown_field_is_named() {
    let mut json = tiny_json();
    json.insert("foo_dim".into(), 3.into());
    let err = config_err(json);
    assert!(matches!(err, CheckpointError::ConfigJson(_)), "{err:?}");
    assert!(err.to_string().contains("`foo_dim`"), "{err}");
}

#[test]
fn config_missing_field_is_named() {
    let mut json = tiny_json();
    json.remove("iters");
    let err = config_err(json);
    assert!(matches!(err, CheckpointError::ConfigJson(_)), "{err:?}");
    assert!(err.to_string().contains("`iters`"), "{err}");
}

#[test]
fn config_wrong_type_is_named() {
    let mut json = tiny_json();
    json.insert("height".into(), "tall".into());
    let err = config_err(json);
    assert!(matches!(err, CheckpointError::ConfigJson(_)), "{err:?}");
    assert!(err.to_string().contains("`height`"), "{err}");

    let mut json = tiny_json();
    json.insert("resnet_widths".into(), serde_json::json!([16, 32, 64]));
    let err = config_err(json);
    assert!(matches!(err, CheckpointError::ConfigJson(_)), "{err:?}");
    assert!(err.to_string().contains("`resnet_widths`"), "{err}");

    let mut json = tiny_json();
    json.insert("stages".into(), (-3).into());
    let err = config_err(json);
    assert!(err.to_string().contains("`stages`"), "{err}");
}

#[test]
fn config_not_json_is_rejected() {
    let err = err_of(&with_meta(Some(meta(Some("1"), Some("{not json".into())))));
    assert!(matches!(err, CheckpointError::ConfigJson(_)), "{err:?}");
    assert!(err.to_string().contains("ctadepth.config"), "{err}");
}

#[test]
fn config_failing_validation_names_the_field() {
    let mut config = ModelConfig::tiny();
    config.height = 100;
    let bytes = Checkpoint::write(&config, &params(), DType::F32).unwrap();
    let err = err_of(&bytes);
    assert!(
        matches!(err, CheckpointError::Config(e) if e.field == "height"),
        "{err:?}"
    );
    assert!(err.to_string().contains("`height`"), "{err}");
}

// ---------------------------------------------------------------- key set and shapes

#[test]
fn missing_key_names_the_first_and_counts() {
    let ckpt = load(DType::F32);
    let mut expected = decls();
    expected.insert(1, decl("lge.phi2.bias", &[8]));
    expected.push(decl("lge.phi1.bias", &[8]));
    expected.push(decl("lge.phi2.bias", &[8])); // declared twice: counts once
    expected.push(decl("a.first.sorted", &[1]));
    expected.push(decl("z.last", &[1]));
    let err = ckpt.check_params(&expected).unwrap_err();
    assert!(
        matches!(&err, CheckpointError::MissingKey { key, missing: 4 } if key == "lge.phi2.bias"),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("`lge.phi2.bias`") && msg.contains("3 more missing"),
        "{msg}"
    );

    // Missing keys are reported before unexpected ones.
    let err = ckpt
        .check_params(&[decl("enc.conv.weight", &[2, 1, 2, 2]), decl("x", &[1])])
        .unwrap_err();
    assert!(
        matches!(&err, CheckpointError::MissingKey { key, missing: 1 } if key == "x"),
        "{err:?}"
    );
}

#[test]
fn get_of_absent_key_is_missing_key() {
    let ckpt = load(DType::F32);
    let err = ckpt.get("no.such.key").unwrap_err();
    assert!(
        matches!(&err, CheckpointError::MissingKey { key, missing: 1 } if key == "no.such.key"),
        "{err:?}"
    );
    assert!(err.to_string().contains("`no.such.key`"), "{err}");
    assert!(!err.to_string().contains("more missing"), "{err}");
}

#[test]
fn unexpected_key_names_the_first_sorted_and_counts() {
    let ckpt = load(DType::F32);
    let expected: Vec<ParamDecl> = decls().into_iter().filter(|d| !d.key.starts_with("head.")).collect();
    let err = ckpt.check_params(&expected).unwrap_err();
    assert!(
        matches!(&err, CheckpointError::UnexpectedKey { key, unexpected: 2 } if key == "head.fc.bias"),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("`head.fc.bias`") && msg.contains("1 more unexpected"),
        "{msg}"
    );
}

#[test]
fn shape_mismatch_names_key_and_both_shapes() {
    let ckpt = load(DType::F32);
    let mut expected = decls();
    expected[0].shape = vec![4, 1, 2, 2];
    let err = ckpt.check_params(&expected).unwrap_err();
    match &err {
        CheckpointError::ShapeMismatch { key, expected, found } => {
            assert_eq!(key, "enc.conv.weight");
            assert_eq!(expected, &[4, 1, 2, 2]);
            assert_eq!(found, &[2, 1, 2, 2]);
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(
        err.to_string(),
        "checkpoint key `enc.conv.weight` has shape [2, 1, 2, 2], the configuration expects [4, 1, 2, 2]"
    );
}

#[test]
fn duplicate_declarations_of_a_shared_key_are_accepted() {
    let ckpt = load(DType::F32);
    let mut expected = decls();
    expected.push(decl("enc.conv.weight", &[2, 1, 2, 2]));
    expected.insert(0, decl("head.fc.bias", &[3]));
    ckpt.check_params(&expected).unwrap();
    ckpt.check_params(&decls()).unwrap();
}

// ---------------------------------------------------------------- dtypes and values

#[test]
fn unsupported_dtypes_are_named() {
    let bf16: Vec<u8> = [1.0f32, 2.0]
        .iter()
        .flat_map(|&x| half::bf16::from_f32(x).to_le_bytes())
        .collect();
    let i32s: Vec<u8> = [1i32, 2].iter().flat_map(|x| x.to_le_bytes()).collect();
    for (dtype, name, bytes) in [(Dtype::BF16, "BF16", bf16), (Dtype::I32, "I32", i32s)] {
        let file = raw_file(
            Some(good_meta()),
            &[
                ("enc.conv.bias", Dtype::F32, &[2], f32_bytes(&[1.0, 2.0])),
                ("enc.scale", dtype, &[2], bytes),
            ],
        );
        let err = err_of(&file);
        assert!(
            matches!(&err, CheckpointError::UnsupportedDType { key, dtype } if key == "enc.scale" && dtype == name),
            "{err:?}"
        );
        let msg = err.to_string();
        assert!(msg.contains("`enc.scale`") && msg.contains(name), "{msg}");
    }
}

#[test]
fn mixed_dtypes_are_rejected() {
    let file = raw_file(
        Some(good_meta()),
        &[
            ("a.weight", Dtype::F32, &[2], f32_bytes(&[1.0, 2.0])),
            ("b.weight", Dtype::F16, &[2], f16_bytes(&[1.0, 2.0])),
            ("c.weight", Dtype::F32, &[1], f32_bytes(&[3.0])),
        ],
    );
    let err = err_of(&file);
    assert!(
        matches!(&err, CheckpointError::MixedDType { key } if key == "b.weight"),
        "{err:?}"
    );
    assert!(err.to_string().contains("`b.weight`"), "{err}");
}

#[test]
fn non_finite_values_are_rejected() {
    for (dtype, value) in [
        (DType::F32, f32::NAN),
        (DType::F32, f32::NEG_INFINITY),
        (DType::F16, f32::NAN),
        // Finite in f32, beyond the f16 range: becomes an infinity in F16 storage.
        (DType::F16, 1.0e6),
    ] {
        let mut tensors = params();
        tensors[2].1.data[3] = value;
        let bytes = Checkpoint::write(&ModelConfig::tiny(), &tensors, dtype).unwrap();
        let err = err_of(&bytes);
        assert!(
            matches!(&err, CheckpointError::NonFinite { key } if key == "head.fc.weight"),
            "{dtype:?} {value}: {err:?}"
        );
        assert!(err.to_string().contains("`head.fc.weight`"), "{err}");
    }
}

#[test]
fn num_batches_tracked_is_ignored() {
    let file = raw_file(
        Some(good_meta()),
        &[
            ("enc.bn.weight", Dtype::F16, &[2], f16_bytes(&[1.0, 0.5])),
            (
                "enc.bn.num_batches_tracked",
                Dtype::I64,
                &[],
                12345i64.to_le_bytes().to_vec(),
            ),
        ],
    );
    let ckpt = Checkpoint::from_bytes(&file).unwrap();
    assert_eq!(ckpt.keys().collect::<Vec<_>>(), ["enc.bn.weight"]);
    assert_eq!(ckpt.dtype, DType::F16);
    assert_eq!(ckpt.parameter_count(), 2);
    ckpt.check_params(&[decl("enc.bn.weight", &[2])]).unwrap();
    assert!(matches!(
        ckpt.get("enc.bn.num_batches_tracked"),
        Err(CheckpointError::MissingKey { .. })
    ));
}

// ---------------------------------------------------------------- files

#[test]
fn missing_file_names_the_path() {
    let path = std::env::temp_dir().join(format!("ctadepth-no-such-{}.safetensors", std::process::id()));
    let err = Checkpoint::from_path(&path).expect_err("no such file");
    match &err {
        CheckpointError::Io { path: p, source } => {
            assert_eq!(p, &path);
            assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
        }
        other => panic!("{other:?}"),
    }
    assert!(err.to_string().contains(&path.display().to_string()), "{err}");
}

#[test]
fn from_path_reads_a_written_file() {
    let path = std::env::temp_dir().join(format!("ctadepth-ckpt-{}.safetensors", std::process::id()));
    std::fs::write(&path, good_bytes(DType::F32)).unwrap();
    let result = Checkpoint::from_path(&path);
    std::fs::remove_file(&path).unwrap();
    let ckpt = result.unwrap();
    assert_eq!(ckpt.config, ModelConfig::tiny());
    ckpt.check_params(&decls()).unwrap();
}

// ---------------------------------------------------------------- round trips

#[test]
fn f32_round_trip_is_exact() {
    let mut tensors = params();
    tensors[0].1.data[1] = 0.1; // not representable in f16
    let bytes = Checkpoint::write(&ModelConfig::tiny(), &tensors, DType::F32).unwrap();
    let ckpt = Checkpoint::from_bytes(&bytes).unwrap();
    assert_eq!(ckpt.dtype, DType::F32);
    assert_eq!(ckpt.config, ModelConfig::tiny());
    for (key, t) in &tensors {
        assert_eq!(ckpt.get(key).unwrap(), t);
    }
    assert_eq!(
        ckpt.keys().collect::<Vec<_>>(),
        ["enc.conv.bias", "enc.conv.weight", "head.fc.bias", "head.fc.weight"]
    );
    assert_eq!(ckpt.parameter_count(), 8 + 2 + 6 + 3);
}

#[test]
fn f16_round_trip_is_exact_for_representable_values() {
    let mut tensors = params();
    tensors[3].1.data = vec![65504.0, -6.103_515_6e-5, 5.960_464_5e-8]; // max, min normal, min subnormal
    let bytes = Checkpoint::write(&ModelConfig::tiny(), &tensors, DType::F16).unwrap();
    let ckpt = Checkpoint::from_bytes(&bytes).unwrap();
    assert_eq!(ckpt.dtype, DType::F16);
    assert_eq!(ckpt.config, ModelConfig::tiny());
    for (key, t) in &tensors {
        assert_eq!(ckpt.get(key).unwrap(), t, "{key}");
    }
    ckpt.check_params(&decls()).unwrap();
    // F16 storage is half the size of F32 storage, give or take the header.
    assert!(bytes.len() < good_bytes(DType::F32).len());
}

#[test]
fn write_rejects_inconsistent_tensors() {
    let mut tensors = params();
    tensors[1].1.data.push(9.0);
    let err = Checkpoint::write(&ModelConfig::tiny(), &tensors, DType::F32).unwrap_err();
    assert!(matches!(err, CheckpointError::Safetensors(_)), "{err:?}");
    assert!(err.to_string().contains("`enc.conv.bias`"), "{err}");

    let mut tensors = params();
    tensors.push(tensors[0].clone());
    let err = Checkpoint::write(&ModelConfig::tiny(), &tensors, DType::F16).unwrap_err();
    assert!(err.to_string().contains("`enc.conv.weight`"), "{err}");
}

// ---------------------------------------------------------------- BatchNorm folding

fn bn_checkpoint(var: &[f32]) -> Checkpoint {
    let tensors = vec![
        ("enc.bn.weight".to_string(), tensor(&[2], &[2.0, 0.5])),
        ("enc.bn.bias".to_string(), tensor(&[2], &[0.25, -0.75])),
        ("enc.bn.running_mean".to_string(), tensor(&[2], &[1.5, -0.5])),
        ("enc.bn.running_var".to_string(), tensor(&[var.len()], var)),
    ];
    Checkpoint::from_bytes(&Checkpoint::write(&ModelConfig::tiny(), &tensors, DType::F32).unwrap()).unwrap()
}

#[test]
fn batchnorm_fold_matches_hand_computation() {
    // g = gamma / sqrt(var + 1e-5) = [2 / sqrt(3.00001), 0.5 / sqrt(0.25001)]
    //   = [1.1546986138831654, 0.9999800005999799] (f64)
    let ckpt = bn_checkpoint(&[3.0, 0.25]);
    let weight = tensor(&[2, 1, 1, 2], &[1.0, -2.0, 0.5, 4.0]);
    let bias = tensor(&[2], &[0.5, -1.0]);

    // W' = W * g per output channel; values are the f64 results rounded to f32.
    let expected_w = [0x3f93_cd2a, 0xc013_cd2a, 0x3eff_feb0, 0x407f_feb0].map(f32::from_bits);
    // b' = beta + (b - mean) * g = [0.25 - 1.0 * g0, -0.75 - 0.5 * g1]
    //    = [-0.9046986138831654, -1.24999000029999]
    let expected_b = [0xbf67_9a54, 0xbf9f_ffac].map(f32::from_bits);
    let (w, b) = fold_batchnorm(&weight, Some(&bias), "enc.bn", &ckpt).unwrap();
    assert_eq!(w.shape, [2, 1, 1, 2]);
    assert_eq!(w.data, expected_w);
    assert_eq!(b.shape, [2]);
    assert_eq!(b.data, expected_b);
    assert!((w.data[0] - 1.154_698_6).abs() < 1e-6 && (b.data[1] + 1.249_99).abs() < 1e-6);

    // Without a conv bias (b = 0): b' = [0.25 - 1.5 * g0, -0.75 + 0.5 * g1]
    //                                 = [-1.4820479208247481, -0.25000999970001003]
    let (w0, b0) = fold_batchnorm(&weight, None, "enc.bn", &ckpt).unwrap();
    assert_eq!(w0, w);
    assert_eq!(b0.data, [0xbfbd_b3bf, 0xbe80_0150].map(f32::from_bits));
}

#[test]
fn batchnorm_fold_errors_name_the_prefix() {
    let weight = tensor(&[2, 1, 1, 2], &[1.0, -2.0, 0.5, 4.0]);

    let ckpt = bn_checkpoint(&[3.0, 0.25, 1.0]);
    let err = fold_batchnorm(&weight, None, "enc.bn", &ckpt).unwrap_err();
    assert!(
        matches!(&err, CheckpointError::ShapeMismatch { key, expected, found }
            if key == "enc.bn.running_var" && expected == &[2] && found == &[3]),
        "{err:?}"
    );
    assert!(err.to_string().contains("enc.bn"), "{err}");

    let ckpt = bn_checkpoint(&[3.0, 0.25]);
    let err = fold_batchnorm(&weight, Some(&tensor(&[3], &[0.0; 3])), "enc.bn", &ckpt).unwrap_err();
    assert!(
        matches!(&err, CheckpointError::ShapeMismatch { key, .. } if key.contains("enc.bn")),
        "{err:?}"
    );

    let err = fold_batchnorm(&weight, None, "dec.bn", &ckpt).unwrap_err();
    assert!(
        matches!(&err, CheckpointError::MissingKey { key, .. } if key == "dec.bn.weight"),
        "{err:?}"
    );

    let ckpt = bn_checkpoint(&[3.0, -1.0]);
    let err = fold_batchnorm(&weight, None, "enc.bn", &ckpt).unwrap_err();
    assert!(
        matches!(&err, CheckpointError::NonFinite { key } if key == "enc.bn"),
        "{err:?}"
    );

    let bad = tensor(&[2, 1, 1, 2], &[1.0]);
    let err = fold_batchnorm(&bad, None, "enc.bn", &ckpt).unwrap_err();
    assert!(
        matches!(&err, CheckpointError::ShapeMismatch { key, .. } if key.contains("enc.bn")),
        "{err:?}"
    );
}
