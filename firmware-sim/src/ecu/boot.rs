//! Boot: the blob, the arena and the tables the loop reads, all made before the first frame.

use super::EcuError;
use ctadepth_runtime::format::{AlignedBlob, BLOB_ALIGN};
use ctadepth_runtime::model::Model;
use std::alloc::Layout;
use std::path::Path;

/// The bundled model: the `tiny` exactness fixture, 64-aligned in `.rodata` as `Model::parse`
/// wants it for zero-copy weights ([`BLOB_ALIGN`]).
static BUNDLED: AlignedBlob<{ include_bytes!("../../../tests/fixtures/exact/tiny.ctd").len() }> =
    AlignedBlob(*include_bytes!("../../../tests/fixtures/exact/tiny.ctd"));

/// The bundled model's bytes.
pub static BUNDLED_MODEL: &[u8] = BUNDLED.as_bytes();

/// What the report calls the bundled model.
pub const BUNDLED_NAME: &str = "bundled (tests/fixtures/exact/tiny.ctd)";

/// Heap memory with a chosen alignment, zero-filled, allocated once.
pub struct AlignedBuf {
    ptr: *mut u8,
    len: usize,
    layout: Layout,
}

// SAFETY: the buffer owns its memory exclusively (like a `Vec<u8>`).
unsafe impl Send for AlignedBuf {}
// SAFETY: shared access only hands out `&[u8]`.
unsafe impl Sync for AlignedBuf {}

impl AlignedBuf {
    /// `len` zero bytes whose first byte is a multiple of `align` (a power of two).
    pub fn zeroed(len: usize, align: usize) -> Result<Self, EcuError> {
        let failed = EcuError::Arena { bytes: len, align };
        // A zero-sized layout may not be allocated; one byte stands in for it.
        let layout = Layout::from_size_align(len.max(1), align).map_err(|_| failed)?;
        // SAFETY: the layout has a non-zero size.
        let ptr = unsafe { std::alloc::alloc_zeroed(layout) };
        if ptr.is_null() {
            return Err(EcuError::Arena { bytes: len, align });
        }
        Ok(AlignedBuf { ptr, len, layout })
    }

    /// The bytes.
    pub fn as_slice(&self) -> &[u8] {
        // SAFETY: `len` initialised bytes owned by `self`.
        unsafe { std::slice::from_raw_parts(self.ptr, self.len) }
    }

    /// The bytes, mutably.
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        // SAFETY: `len` initialised bytes owned exclusively by `self`.
        unsafe { std::slice::from_raw_parts_mut(self.ptr, self.len) }
    }
}

impl Drop for AlignedBuf {
    fn drop(&mut self) {
        // SAFETY: allocated in `zeroed` with this layout.
        unsafe { std::alloc::dealloc(self.ptr, self.layout) }
    }
}

/// A blob: the bundled one, or a file read once into 64-aligned memory.
pub enum Blob {
    /// [`BUNDLED_MODEL`].
    Bundled,
    /// A file's bytes.
    File(AlignedBuf),
}

impl Blob {
    /// Reads `path` (or takes the bundled model); returns the blob and its name for messages.
    pub fn load(path: Option<&Path>) -> Result<(Blob, String), EcuError> {
        let Some(path) = path else {
            return Ok((Blob::Bundled, BUNDLED_NAME.to_string()));
        };
        let bytes = std::fs::read(path).map_err(|source| EcuError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let mut buf = AlignedBuf::zeroed(bytes.len(), BLOB_ALIGN)?;
        buf.as_mut_slice().copy_from_slice(&bytes);
        Ok((Blob::File(buf), path.display().to_string()))
    }

    /// The bytes (64-aligned).
    pub fn bytes(&self) -> &[u8] {
        match self {
            Blob::Bundled => BUNDLED_MODEL,
            Blob::File(buf) => buf.as_slice(),
        }
    }
}

/// Parses and validates a blob.
pub fn parse<'a>(bytes: &'a [u8], name: &str) -> Result<Model<'a>, EcuError> {
    Model::parse(bytes).map_err(|source| EcuError::Model {
        name: name.to_string(),
        source,
    })
}

/// The kind of every op (decoded once, so the loop's profile is an index per callback).
pub struct KindTable {
    /// Distinct kinds, in order of first appearance.
    pub names: Vec<&'static str>,
    /// Index into `names` of every op.
    pub of_op: Vec<u16>,
}

impl KindTable {
    /// Decodes `model`'s program.
    pub fn new(model: &Model<'_>) -> Result<Self, ctadepth_runtime::model::Error> {
        let mut names: Vec<&'static str> = Vec::new();
        let mut of_op = Vec::new();
        for op in model.ops() {
            let kind = op?.kind();
            let index = names.iter().position(|k| *k == kind).unwrap_or_else(|| {
                names.push(kind);
                names.len() - 1
            });
            of_op.push(index as u16);
        }
        Ok(KindTable { names, of_op })
    }

    /// Ops of each kind among ops `range`.
    pub fn counts(&self, range: std::ops::Range<usize>) -> Vec<usize> {
        let mut counts = vec![0; self.names.len()];
        for &k in self.of_op.get(range).unwrap_or(&[]) {
            counts[k as usize] += 1;
        }
        counts
    }
}

/// Frame offsets the model reads: `(min, max)`, offset 0 included.
pub fn offset_range(model: &Model<'_>) -> (i32, i32) {
    let offsets = model.header().frames.iter().map(|f| f.0).chain([0]);
    (offsets.clone().min().unwrap_or(0), offsets.max().unwrap_or(0))
}
