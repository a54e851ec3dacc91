//! Checkpoint loading: a safetensors file with the model configuration in its metadata
//! (`docs/checkpoint.md`).
//!
//! [`Checkpoint::from_bytes`] parses the file, checks the format version, reads and validates the
//! [`ModelConfig`], and converts every parameter tensor to `f32` (`num_batches_tracked` entries are
//! dropped). [`Checkpoint::check_params`] then compares the key set and the shapes with what the
//! network declares, and [`fold_batchnorm`] folds an eval-mode BatchNorm into the preceding conv
//! (spec 5.2). Every error names the offending key or configuration field.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use ctadepth_runtime::{ConfigError, ModelConfig};
use safetensors::tensor::{Dtype, SafeTensors, TensorInfo, TensorView};

/// The checkpoint format version this module reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// Metadata key holding the model configuration as JSON.
pub const CONFIG_KEY: &str = "ctadepth.config";

/// Metadata key holding the format version (as a decimal string, `"1"`).
pub const VERSION_KEY: &str = "ctadepth.format_version";

/// BatchNorm epsilon (PyTorch's default) used by [`fold_batchnorm`].
pub const BN_EPS: f64 = 1e-5;

/// Suffix of the BatchNorm step counters, which carry no parameter and are dropped on load.
const NUM_BATCHES_TRACKED: &str = ".num_batches_tracked";

/// Storage dtype of a checkpoint's tensors.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DType {
    /// IEEE-754 single precision.
    F32,
    /// IEEE-754 half precision.
    F16,
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DType::F32 => "F32",
            DType::F16 => "F16",
        })
    }
}

/// One parameter tensor, converted to f32.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Row-major shape, PyTorch's convention (conv `[O, I, kH, kW]`, linear `[out, in]`).
    pub shape: Vec<usize>,
    /// The values, row-major; `data.len()` is the product of `shape`.
    pub data: Vec<f32>,
}

/// What the network expects to find under one key.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamDecl {
    /// The checkpoint key (e.g. `mae.encoder.conv1.weight`).
    pub key: String,
    /// The shape the configuration implies for it.
    pub shape: Vec<usize>,
}

/// Everything that can go wrong while reading, checking or writing a checkpoint.
///
/// Every message names the offending file, key or configuration field.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The checkpoint file could not be read.
    #[error("cannot read checkpoint file `{}`: {source}", path.display())]
    Io {
        /// The file that was asked for.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// Not a safetensors file, or a corrupt header (the message includes the library's).
    #[error("safetensors: {0}")]
    Safetensors(String),
    /// A required metadata entry is absent.
    #[error(
        "checkpoint has no metadata entry `{key}`: it was not written by the ctadepth exporter \
         (reference/export.py) or by `Checkpoint::write`"
    )]
    MissingMetadata {
        /// The absent metadata key ([`VERSION_KEY`] or [`CONFIG_KEY`]).
        key: &'static str,
    },
    /// The format version is not [`FORMAT_VERSION`].
    #[error(
        "checkpoint metadata `{VERSION_KEY}` is {found:?}, but this converter reads only format \
         version \"{FORMAT_VERSION}\""
    )]
    UnsupportedVersion {
        /// The version string found in the file.
        found: String,
    },
    /// The configuration JSON does not describe a [`ModelConfig`] (bad, missing or unknown field).
    #[error("checkpoint metadata `{CONFIG_KEY}` is not a valid model configuration: {0}")]
    ConfigJson(String),
    /// The configuration parses but breaks a consistency rule.
    #[error("checkpoint metadata `{CONFIG_KEY}` holds an inconsistent configuration: {0}")]
    Config(ConfigError),
    /// A key the network needs is absent.
    #[error(
        "checkpoint has no key `{key}`{}: was it exported for another configuration?",
        more(*missing, "missing")
    )]
    MissingKey {
        /// The first missing key (in declaration order).
        key: String,
        /// How many distinct keys are missing in all.
        missing: usize,
    },
    /// The checkpoint holds a key the network does not use.
    #[error(
        "checkpoint has key `{key}`{}, which the configuration does not use: was it exported \
         for another configuration?",
        more(*unexpected, "unexpected")
    )]
    UnexpectedKey {
        /// The first unexpected key (sorted order).
        key: String,
        /// How many unexpected keys there are in all.
        unexpected: usize,
    },
    /// A tensor's shape differs from what the configuration implies.
    #[error("checkpoint key `{key}` has shape {found:?}, the configuration expects {expected:?}")]
    ShapeMismatch {
        /// The offending key.
        key: String,
        /// The shape the configuration implies.
        expected: Vec<usize>,
        /// The shape found.
        found: Vec<usize>,
    },
    /// A tensor is stored in a dtype other than F32 / F16.
    #[error("checkpoint key `{key}` is stored as {dtype}; only F32 and F16 tensors are supported")]
    UnsupportedDType {
        /// The offending key.
        key: String,
        /// The safetensors dtype name (e.g. `BF16`).
        dtype: String,
    },
    /// The tensors do not all share one dtype.
    #[error(
        "checkpoint key `{key}` is stored in a different dtype than the keys before it: all \
         tensors of a checkpoint must be F32, or all F16"
    )]
    MixedDType {
        /// The first key (sorted order) whose dtype differs from the first tensor's.
        key: String,
    },
    /// A tensor holds a NaN or an infinity.
    #[error("checkpoint key `{key}` contains a NaN or infinite value")]
    NonFinite {
        /// The offending key.
        key: String,
    },
}

/// `" (and N more <what>)"` when `count > 1`, else nothing.
fn more(count: usize, what: &str) -> String {
    if count > 1 {
        format!(" (and {} more {what})", count - 1)
    } else {
        String::new()
    }
}

/// Element count of `shape`, `None` on overflow.
fn element_count(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

/// A checkpoint loaded in memory: the configuration and every parameter tensor as `f32`.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    /// The model configuration from the metadata (validated).
    pub config: ModelConfig,
    /// The dtype the tensors were stored in (they are held as `f32` regardless).
    pub dtype: DType,
    tensors: BTreeMap<String, Tensor>,
}

impl Checkpoint {
    /// Parses a safetensors checkpoint.
    ///
    /// Reads the metadata version (must be `"1"`) and the configuration JSON (parsed into a
    /// [`ModelConfig`], then validated), and converts every tensor to `f32`. Tensors named
    /// `*.num_batches_tracked` (any dtype) are dropped. Every other tensor must be F32 or F16, all
    /// in the same dtype, and finite.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, CheckpointError> {
        let (header_len, header) = SafeTensors::read_metadata(bytes).map_err(|e| {
            CheckpointError::Safetensors(format!(
                "the data is not a valid safetensors file (truncated file or corrupt header): {e}"
            ))
        })?;
        let meta = header.metadata();
        let entry = |key: &'static str| {
            meta.as_ref()
                .and_then(|m| m.get(key))
                .ok_or(CheckpointError::MissingMetadata { key })
        };

        let version = entry(VERSION_KEY)?;
        if *version != FORMAT_VERSION.to_string() {
            return Err(CheckpointError::UnsupportedVersion { found: version.clone() });
        }
        let config = parse_config(entry(CONFIG_KEY)?)?;
        config.validate().map_err(CheckpointError::Config)?;

        // Sorted, so that dtype errors are deterministic.
        let infos: BTreeMap<String, &TensorInfo> = header.tensors().into_iter().collect();
        // The library has checked that the offsets tile the data section exactly.
        let data_section = bytes.get(8 + header_len..).unwrap_or_default();

        let mut dtype: Option<DType> = None;
        let mut tensors = BTreeMap::new();
        for (key, info) in infos {
            if key.ends_with(NUM_BATCHES_TRACKED) {
                continue;
            }
            let this = match info.dtype {
                Dtype::F32 => DType::F32,
                Dtype::F16 => DType::F16,
                other => {
                    return Err(CheckpointError::UnsupportedDType {
                        key,
                        dtype: format!("{other:?}"),
                    })
                }
            };
            match dtype {
                None => dtype = Some(this),
                Some(d) if d != this => return Err(CheckpointError::MixedDType { key }),
                Some(_) => {}
            }
            let shape = info.shape.clone();
            let count = element_count(&shape).ok_or_else(|| {
                CheckpointError::Safetensors(format!(
                    "tensor `{key}`: the element count of shape {shape:?} overflows"
                ))
            })?;
            let (start, end) = info.data_offsets;
            let raw = data_section.get(start..end).ok_or_else(|| {
                CheckpointError::Safetensors(format!(
                    "tensor `{key}`: data offsets {start}..{end} lie outside the file"
                ))
            })?;
            let data: Vec<f32> = match this {
                DType::F32 => raw
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
                DType::F16 => raw
                    .chunks_exact(2)
                    .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
                    .collect(),
            };
            if data.len() != count {
                // The library checks this already; kept so that no input can slip through.
                return Err(CheckpointError::Safetensors(format!(
                    "tensor `{key}`: shape {shape:?} holds {count} values but the file stores {}",
                    data.len()
                )));
            }
            if data.iter().any(|v| !v.is_finite()) {
                return Err(CheckpointError::NonFinite { key });
            }
            tensors.insert(key, Tensor { shape, data });
        }

        Ok(Self {
            config,
            dtype: dtype.unwrap_or(DType::F32),
            tensors,
        })
    }

    /// Reads and parses a checkpoint file (see [`Checkpoint::from_bytes`]).
    pub fn from_path(path: &Path) -> Result<Self, CheckpointError> {
        let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }

    /// Checks the key set and shapes against what the network declares.
    ///
    /// First missing keys ([`CheckpointError::MissingKey`] names the first missing key in
    /// declaration order and how many are missing), then unexpected keys
    /// ([`CheckpointError::UnexpectedKey`] names the first in sorted order and the count), then
    /// shapes ([`CheckpointError::ShapeMismatch`], in declaration order). A key declared more than
    /// once (shared weights) counts once; each declaration's shape is checked.
    pub fn check_params(&self, expected: &[ParamDecl]) -> Result<(), CheckpointError> {
        let declared: BTreeSet<&str> = expected.iter().map(|d| d.key.as_str()).collect();

        let mut missing_seen = BTreeSet::new();
        let mut first_missing = None;
        for decl in expected {
            if !self.tensors.contains_key(&decl.key) && missing_seen.insert(decl.key.as_str()) {
                first_missing.get_or_insert(decl.key.as_str());
            }
        }
        if let Some(key) = first_missing {
            return Err(CheckpointError::MissingKey {
                key: key.to_string(),
                missing: missing_seen.len(),
            });
        }

        let mut unexpected = self.keys().filter(|k| !declared.contains(k));
        if let Some(first) = unexpected.next() {
            return Err(CheckpointError::UnexpectedKey {
                key: first.to_string(),
                unexpected: 1 + unexpected.count(),
            });
        }

        for decl in expected {
            let tensor = self.get(&decl.key)?;
            if tensor.shape != decl.shape {
                return Err(CheckpointError::ShapeMismatch {
                    key: decl.key.clone(),
                    expected: decl.shape.clone(),
                    found: tensor.shape.clone(),
                });
            }
        }
        Ok(())
    }

    /// The tensor under `key`, or [`CheckpointError::MissingKey`].
    pub fn get(&self, key: &str) -> Result<&Tensor, CheckpointError> {
        self.tensors.get(key).ok_or_else(|| CheckpointError::MissingKey {
            key: key.to_string(),
            missing: 1,
        })
    }

    /// Every key, sorted (`num_batches_tracked` entries were dropped on load).
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// Total number of parameter values (sum of the tensors' element counts).
    pub fn parameter_count(&self) -> usize {
        self.tensors.values().map(|t| t.data.len()).sum()
    }

    /// Writes a checkpoint (used by tests and tools): the tensors in `dtype` storage, the metadata
    /// with [`VERSION_KEY`] and the configuration JSON under [`CONFIG_KEY`].
    ///
    /// The configuration is written as given (not validated: [`Checkpoint::from_bytes`] does
    /// that), and so are the values: NaN stays NaN, and an f32 beyond the f16 range becomes an
    /// infinity in F16 storage, which [`Checkpoint::from_bytes`] rejects. Errors when a tensor's
    /// data length differs from its shape's element count or a key appears twice.
    pub fn write(config: &ModelConfig, tensors: &[(String, Tensor)], dtype: DType) -> Result<Vec<u8>, CheckpointError> {
        let config_json = serde_json::to_string(config).map_err(|e| CheckpointError::ConfigJson(e.to_string()))?;
        let mut seen = BTreeSet::new();
        let mut raw: Vec<(String, Vec<u8>, &[usize])> = Vec::with_capacity(tensors.len());
        for (key, tensor) in tensors {
            if !seen.insert(key.as_str()) {
                return Err(CheckpointError::Safetensors(format!(
                    "cannot write tensor `{key}`: the key appears twice"
                )));
            }
            if element_count(&tensor.shape) != Some(tensor.data.len()) {
                return Err(CheckpointError::Safetensors(format!(
                    "cannot write tensor `{key}`: shape {:?} does not hold {} values",
                    tensor.shape,
                    tensor.data.len()
                )));
            }
            let bytes: Vec<u8> = match dtype {
                DType::F32 => tensor.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                DType::F16 => tensor
                    .data
                    .iter()
                    .flat_map(|&v| half::f16::from_f32(v).to_le_bytes())
                    .collect(),
            };
            raw.push((key.clone(), bytes, &tensor.shape));
        }
        let st_dtype = match dtype {
            DType::F32 => Dtype::F32,
            DType::F16 => Dtype::F16,
        };
        let mut views = Vec::with_capacity(raw.len());
        for (key, bytes, shape) in &raw {
            let view = TensorView::new(st_dtype, shape.to_vec(), bytes)
                .map_err(|e| CheckpointError::Safetensors(format!("cannot write tensor `{key}`: {e}")))?;
            views.push((key.as_str(), view));
        }
        let metadata = HashMap::from([
            (VERSION_KEY.to_string(), FORMAT_VERSION.to_string()),
            (CONFIG_KEY.to_string(), config_json),
        ]);
        safetensors::serialize(views, &Some(metadata))
            .map_err(|e| CheckpointError::Safetensors(format!("cannot serialize the checkpoint: {e}")))
    }
}

/// Parses the configuration JSON, naming the offending field where serde_json does not.
///
/// serde_json names unknown and missing fields itself, but a wrongly typed value only gets a
/// line/column. In that case each field of the file is substituted, one at a time, into a known
/// good configuration ([`ModelConfig::tiny`]); the first one that fails to parse is named.
fn parse_config(json: &str) -> Result<ModelConfig, CheckpointError> {
    let err = match serde_json::from_str::<ModelConfig>(json) {
        Ok(config) => return Ok(config),
        Err(err) => err,
    };
    let msg = err.to_string();
    if msg.contains("field `") {
        return Err(CheckpointError::ConfigJson(msg));
    }
    let (Ok(serde_json::Value::Object(file)), Ok(serde_json::Value::Object(good))) = (
        serde_json::from_str::<serde_json::Value>(json),
        serde_json::to_value(ModelConfig::tiny()),
    ) else {
        return Err(CheckpointError::ConfigJson(msg));
    };
    for (field, value) in &file {
        if !good.contains_key(field) {
            continue;
        }
        let mut probe = good.clone();
        probe.insert(field.clone(), value.clone());
        if let Err(e) = serde_json::from_value::<ModelConfig>(serde_json::Value::Object(probe)) {
            return Err(CheckpointError::ConfigJson(format!("field `{field}`: {e}")));
        }
    }
    Err(CheckpointError::ConfigJson(msg))
}

/// Folds an eval-mode BatchNorm into the preceding conv (spec 5.2).
///
/// Reads `{bn_prefix}.weight` (gamma), `.bias` (beta), `.running_mean` and `.running_var` from
/// `ckpt`. With `g = gamma / sqrt(var + BN_EPS)` per output channel: `W' = W * g` (output channel
/// = first dim of the conv weight `[O, I, kh, kw]`) and `b' = beta + (b - mean) * g`, with `b = 0`
/// when the conv has no bias. Computed in f64, returned as f32 (`W'` with `weight`'s shape, `b'`
/// of shape `[O]`).
///
/// Errors: [`CheckpointError::MissingKey`] for an absent BatchNorm entry;
/// [`CheckpointError::ShapeMismatch`] (naming `bn_prefix`) when a BatchNorm vector or the conv
/// bias does not have `O` elements, or the conv weight is not a tensor of rank >= 1 whose data
/// matches its shape; [`CheckpointError::NonFinite`] (naming `bn_prefix`) when a folded value is
/// not finite (e.g. a negative running variance).
pub fn fold_batchnorm(
    weight: &Tensor,
    bias: Option<&Tensor>,
    bn_prefix: &str,
    ckpt: &Checkpoint,
) -> Result<(Tensor, Tensor), CheckpointError> {
    let conv_weight_key = || format!("{bn_prefix} (weight of the preceding conv)");
    let Some(&out_channels) = weight.shape.first() else {
        return Err(CheckpointError::ShapeMismatch {
            key: conv_weight_key(),
            expected: vec![0],
            found: Vec::new(),
        });
    };
    if element_count(&weight.shape) != Some(weight.data.len()) {
        return Err(CheckpointError::ShapeMismatch {
            key: conv_weight_key(),
            expected: weight.shape.clone(),
            found: vec![weight.data.len()],
        });
    }

    let vector = |key: String, tensor: &Tensor| -> Result<Vec<f64>, CheckpointError> {
        if tensor.data.len() != out_channels || tensor.shape.as_slice() != [out_channels] {
            return Err(CheckpointError::ShapeMismatch {
                key,
                expected: vec![out_channels],
                found: tensor.shape.clone(),
            });
        }
        Ok(tensor.data.iter().map(|&v| f64::from(v)).collect())
    };
    let bn = |name: &str| -> Result<Vec<f64>, CheckpointError> {
        let key = format!("{bn_prefix}.{name}");
        let tensor = ckpt.get(&key)?;
        vector(key, tensor)
    };
    let gamma = bn("weight")?;
    let beta = bn("bias")?;
    let mean = bn("running_mean")?;
    let var = bn("running_var")?;
    let conv_bias = match bias {
        Some(b) => vector(format!("{bn_prefix} (bias of the preceding conv)"), b)?,
        None => vec![0.0; out_channels],
    };

    let non_finite = || CheckpointError::NonFinite {
        key: bn_prefix.to_string(),
    };
    let scale: Vec<f64> = gamma.iter().zip(&var).map(|(&g, &v)| g / (v + BN_EPS).sqrt()).collect();
    // Values per output channel (0 for an empty weight).
    let per_channel = weight.data.len().checked_div(out_channels).unwrap_or(0);
    let mut folded_w = Vec::with_capacity(weight.data.len());
    if per_channel > 0 {
        for (chunk, &g) in weight.data.chunks_exact(per_channel).zip(&scale) {
            folded_w.extend(chunk.iter().map(|&w| (f64::from(w) * g) as f32));
        }
    }
    let folded_b: Vec<f32> = (0..out_channels)
        .map(|o| (beta[o] + (conv_bias[o] - mean[o]) * scale[o]) as f32)
        .collect();
    if folded_w.iter().chain(&folded_b).any(|v| !v.is_finite()) {
        return Err(non_finite());
    }
    Ok((
        Tensor {
            shape: weight.shape.clone(),
            data: folded_w,
        },
        Tensor {
            shape: vec![out_channels],
            data: folded_b,
        },
    ))
}
