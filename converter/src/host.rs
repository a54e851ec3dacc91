//! Host-side glue for running the integer engine from `std` code (the CLI and the tests): an
//! aligned arena, frames on the engine's u8 camera grid, and observed tensors back to float.

use ctadepth_runtime::engine::RunOptions;
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels, PathError};
use ctadepth_runtime::program::{DType, TensorDesc};
use ctadepth_runtime::workers::{SingleCore, ThreadPool, Workers, WorkersError};
use ndarray::Array3;

/// A zeroed, 16-byte aligned arena of at least the requested size.
pub struct HostArena {
    storage: Vec<u128>,
}

impl HostArena {
    /// An arena of at least `bytes` bytes (never empty).
    pub fn new(bytes: usize) -> Self {
        Self {
            storage: vec![0u128; bytes.div_ceil(16).max(1)],
        }
    }

    /// The arena as bytes.
    pub fn bytes_mut(&mut self) -> &mut [u8] {
        let len = self.storage.len() * 16;
        // SAFETY: u128 storage viewed as bytes: fully initialised, 16-aligned, exclusively borrowed
        // for the lifetime of the returned slice.
        unsafe { std::slice::from_raw_parts_mut(self.storage.as_mut_ptr().cast::<u8>(), len) }
    }
}

/// A float CHW frame in [0, 1] as the engine's interleaved RGB u8 (exact for frames read from
/// 8-bit files, whose values are k / 255).
pub fn frame_to_u8(f: &Array3<f32>) -> Vec<u8> {
    let (_, h, w) = f.dim();
    let mut v = Vec::with_capacity(3 * h * w);
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                v.push((255.0 * f[[c, y, x]]).round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    v
}

/// Dequantizes an NHWC tensor observed in the arena into `[C, H, W]`.
pub fn dequantize(d: &TensorDesc, bytes: &[u8]) -> Array3<f32> {
    let (h, w, c) = (d.h as usize, d.w as usize, d.c as usize);
    let get = |i: usize| -> f32 {
        match d.dtype {
            DType::I8 => d.scale * (bytes[i] as i8 as i32 - d.zero_point) as f32,
            DType::I16 => d.scale * i16::from_le_bytes([bytes[2 * i], bytes[2 * i + 1]]) as f32,
            DType::U16 => u16::from_le_bytes([bytes[2 * i], bytes[2 * i + 1]]) as f32 / 65535.0,
            DType::F32 => f32::from_le_bytes([bytes[4 * i], bytes[4 * i + 1], bytes[4 * i + 2], bytes[4 * i + 3]]),
        }
    };
    Array3::from_shape_fn((c, h, w), |(ci, y, x)| get((y * w + x) * c + ci))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arena_is_aligned_zeroed_and_large_enough() {
        let mut a = HostArena::new(33);
        let b = a.bytes_mut();
        assert!(b.len() >= 33 && (b.as_ptr() as usize).is_multiple_of(16) && b.iter().all(|x| *x == 0));
        assert!(!HostArena::new(0).bytes_mut().is_empty());
    }

    #[test]
    fn u8_grid_round_trips() {
        let f = Array3::from_shape_fn((3, 2, 2), |(c, y, x)| (c * 4 + y * 2 + x) as f32 * 20.0 / 255.0);
        let v = frame_to_u8(&f);
        assert_eq!(v.len(), 12);
        assert_eq!(&v[..3], &[0, 80, 160]); // pixel (0, 0): channels 0, 1, 2
    }
}

/// How long an idle worker of the host pool spins before it parks. An inference's split ops are
/// separated by gaps of microseconds to about a millisecond (the serial ops between them): a
/// worker that parks after the pool's default 100 µs pays a wake-up on most ops, which measured
/// `tiny` at 2 threads as slow as at 1 (105-110 vs 115-120 ms); spinning 5 ms keeps it awake for
/// the whole run (68-76 ms) and costs 5 ms of one core after the last op.
pub const HOST_SPIN: std::time::Duration = std::time::Duration::from_millis(5);

/// How the host runs the engine: a kernel path and a persistent pool of worker threads (made
/// once, reused by every run).
pub struct HostExec {
    kernels: Kernels,
    pool: Option<ThreadPool>,
}

/// Why a [`HostExec`] could not be made.
#[derive(Debug, thiserror::Error)]
pub enum HostExecError {
    /// The kernel path is not available.
    #[error("{0}")]
    Path(PathError),
    /// The thread pool could not be made.
    #[error("worker threads: {0}")]
    Workers(WorkersError),
}

impl HostExec {
    /// `threads` workers (1 = the caller's thread only) on the path `choice`.
    pub fn new(choice: KernelChoice, threads: usize) -> Result<Self, HostExecError> {
        let kernels = Kernels::select(choice).map_err(HostExecError::Path)?;
        let pool = if threads == 1 {
            None
        } else {
            Some(ThreadPool::with_spin(threads, HOST_SPIN).map_err(HostExecError::Workers)?)
        };
        Ok(Self { kernels, pool })
    }

    /// The reference kernels on one thread.
    pub fn reference() -> Self {
        Self {
            kernels: Kernels::REFERENCE,
            pool: None,
        }
    }

    /// The selected path.
    pub fn kernels(&self) -> Kernels {
        self.kernels
    }

    /// Worker count.
    pub fn threads(&self) -> usize {
        self.pool.as_ref().map_or(1, |p| p.count())
    }

    /// The engine's run options.
    pub fn options(&self) -> RunOptions<'_> {
        RunOptions {
            kernels: self.kernels,
            workers: match &self.pool {
                Some(p) => p as &dyn Workers,
                None => &SingleCore,
            },
        }
    }
}
