//! The ECU: boot, then the loop over camera frames, then the report.
//!
//! Per camera frame `i` (deadline: its capture time plus `1 / hz`):
//! 1. the per-frame part (the encoder) runs once, into the stream's cache;
//! 2. the newest reference frame whose neighbours are all cached (`i − lag`) gets the
//!    per-reference part, unless frame `i` is already past its deadline: then it is dropped, so
//!    the ECU catches up, while every frame's encoder still runs and the neighbours of any later
//!    reference stay the camera frames at the model's offsets.
//!
//! Nothing in the loop allocates (the allocation guard checks it): the timings, the per-op-kind
//! tables and the depth buffers are made at boot for the frame count.

use super::alloc_guard::Guard;
use super::boot::{self, Blob, KindTable};
use super::camera::{self, Handoff};
use super::frames::FrameSet;
use super::report::{self, FrameRow, GuardReport, Profile, Report, ScrubReport, Stats, WorkerBusy};
use super::workers::{EcuWorkers, Pinning};
use super::{EcuConfig, EcuError};
use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::Kernels;
use ctadepth_runtime::model::{Error as ModelError, Model};
use ctadepth_runtime::program::{TensorDesc, MAX_FRAMES};
use ctadepth_runtime::scrub::Scrubber;
use ctadepth_runtime::stream::Stream;
use std::ops::Range;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Receives each reference frame's depth on the ECU thread, as the firmware hands it on (it must
/// not allocate: the allocation guard counts what it does).
pub trait DepthSink {
    /// Depth (`H·W` metres, 0 = invalid) of camera frame `frame`.
    fn depth(&mut self, frame: usize, depth: &[f32]);
}

/// What happened to a camera frame as a reference frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Outcome {
    /// Its neighbours are not all in the drive (the first and last frames).
    #[default]
    NoReference,
    /// Skipped: the frame that made it ready was already past its deadline.
    Dropped,
    /// Computed.
    Ran {
        /// It finished after the deadline.
        deadline_missed: bool,
    },
}

/// Timing of one camera frame (nanoseconds from the first frame's capture time).
#[derive(Clone, Copy, Debug, Default)]
pub struct FrameTiming {
    /// Capture time.
    pub captured_ns: u64,
    /// Its per-frame part.
    pub encoder_ns: u64,
    /// As a reference frame: what happened.
    pub outcome: Outcome,
    /// The camera frame whose arrival made it ready.
    pub ready_at: Option<usize>,
    /// Its per-reference part.
    pub reference_ns: u64,
    /// Capture of `ready_at` to its depth (the compute latency).
    pub latency_ns: u64,
    /// Capture of this frame itself to its depth: the latency with the stream's lag (the frames
    /// after it that the model reads) included.
    pub capture_to_depth_ns: u64,
    /// The weight-scrub step after this frame (0 with scrubbing off).
    pub scrub_ns: u64,
}

/// A finished run.
pub struct EcuRun {
    /// The report.
    pub report: Report,
    /// The drive (camera images and ground truth).
    pub drive: FrameSet,
    /// Every frame's timing.
    pub timings: Vec<FrameTiming>,
    depth: Vec<f32>,
    keep: bool,
}

impl EcuRun {
    /// Depth (`H·W`) of reference frame `frame` when it ran and the run kept depth.
    pub fn depth(&self, frame: usize) -> Option<&[f32]> {
        let pixels = self.drive.height * self.drive.width;
        let ran = matches!(self.timings.get(frame)?.outcome, Outcome::Ran { .. });
        (self.keep && ran).then(|| &self.depth[frame * pixels..(frame + 1) * pixels])
    }
}

/// Runs the simulation.
pub fn run(cfg: &EcuConfig) -> Result<EcuRun, EcuError> {
    run_inner(cfg, None)
}

/// As [`run`], handing each reference frame's depth to `sink` on the ECU thread.
pub fn run_with_sink(cfg: &EcuConfig, sink: &mut dyn DepthSink) -> Result<EcuRun, EcuError> {
    run_inner(cfg, Some(sink))
}

/// Nanoseconds as u64.
fn ns(d: Duration) -> u64 {
    d.as_nanos().min(u128::from(u64::MAX)) as u64
}

/// The `--full` pipeline: the camera frames of the model's offset span, for `Engine::run_with`.
struct FrameRing {
    frames: Vec<u8>,
    frame_bytes: usize,
    span: usize,
    next: u64,
}

impl FrameRing {
    fn frame(&self, seq: u64) -> &[u8] {
        let slot = (seq % self.span as u64) as usize;
        &self.frames[slot * self.frame_bytes..(slot + 1) * self.frame_bytes]
    }
}

/// How the program runs: streaming, or the whole network per reference frame.
// One value per run, made at boot: its size does not matter, a box would be a heap detour.
#[allow(clippy::large_enum_variant)]
enum Pipeline {
    Stream(Stream),
    Full(FrameRing),
}

/// Adds the time between observe callbacks to the kind of the op reported. What follows the last
/// callback goes to the next op of the part (an op without an output tensor: the depth output),
/// or past the part's end to [`OUTSIDE_OPS`] (the stream's copy of the features into its cache).
/// What precedes the first callback (writing the inputs, restoring cached frames) goes to the
/// first op.
struct OpTimer<'a> {
    kinds: &'a [u16],
    ns: &'a mut [u64],
    part: Range<usize>,
    last: Instant,
    next_op: usize,
}

/// The profile row of time spent in a part but in none of its ops.
pub const OUTSIDE_OPS: &str = "(outside ops)";

impl<'a> OpTimer<'a> {
    /// `ns` has one entry per kind and a last one for [`OUTSIDE_OPS`].
    fn new(kinds: &'a [u16], ns: &'a mut [u64], part: Range<usize>) -> Self {
        OpTimer {
            kinds,
            ns,
            next_op: part.start,
            part,
            last: Instant::now(),
        }
    }

    fn slot(&self, op: usize) -> usize {
        match self.kinds.get(op) {
            Some(&k) if self.part.contains(&op) => k as usize,
            _ => self.ns.len() - 1,
        }
    }

    fn tick(&mut self, op: u32) {
        let now = Instant::now();
        let slot = self.slot(op as usize);
        self.ns[slot] += ns(now - self.last);
        self.last = now;
        self.next_op = op as usize + 1;
    }

    fn finish(self) {
        let slot = self.slot(self.next_op);
        self.ns[slot] += ns(self.last.elapsed());
    }
}

/// What the loop needs besides the model.
struct Loop<'m, 'b> {
    model: &'m Model<'b>,
    kinds: &'m KindTable,
    intrinsics: [f32; 4],
    hz: f64,
    pixels: usize,
    keep: bool,
    /// Ops of the per-frame and of the per-reference part.
    parts: [Range<usize>; 2],
    /// The blob's bytes, for the weight scrubber.
    blob: &'m [u8],
}

/// Buffers of the loop, allocated at boot.
struct Buffers {
    arena: boot::AlignedBuf,
    timings: Vec<FrameTiming>,
    depth: Vec<f32>,
    inverse_depth: Vec<f32>,
    encoder_ns: Vec<u64>,
    reference_ns: Vec<u64>,
    /// The weight scrubber (`None`: off).
    scrubber: Option<Scrubber>,
}

impl Loop<'_, '_> {
    /// The loop over camera frames until the camera closes; the first error stops it.
    fn run(
        &self,
        pipeline: &mut Pipeline,
        buf: &mut Buffers,
        options: &RunOptions<'_>,
        handoff: &Handoff,
        t0: Instant,
        mut sink: Option<&mut dyn DepthSink>,
    ) -> Result<(), EcuError> {
        let period = (self.hz > 0.0).then(|| Duration::from_secs_f64(1.0 / self.hz));
        let engine = |frame, part, source| EcuError::Engine { frame, part, source };
        while let Some(d) = handoff.receive() {
            let i = d.frame;
            buf.timings[i].captured_ns = ns(d.captured.saturating_duration_since(t0));
            let start = Instant::now();
            let encoded = {
                let pixels = handoff.pixels(d.slot);
                let mut timer = OpTimer::new(&self.kinds.of_op, &mut buf.encoder_ns, self.parts[0].clone());
                let r = match pipeline {
                    Pipeline::Stream(s) => s.encode_frame_observed(
                        self.model,
                        buf.arena.as_mut_slice(),
                        &pixels,
                        options,
                        |op, _: &TensorDesc, _: &[u8]| timer.tick(op),
                    ),
                    Pipeline::Full(ring) => {
                        let seq = ring.next;
                        let slot = (seq % ring.span as u64) as usize;
                        let fb = ring.frame_bytes;
                        ring.frames[slot * fb..(slot + 1) * fb].copy_from_slice(&pixels);
                        ring.next += 1;
                        Ok(seq)
                    }
                };
                timer.finish();
                r
            };
            handoff.release(d.slot);
            let seq = encoded.map_err(|e| engine(i, "encoder", e))?;
            let encoded_at = Instant::now();
            buf.timings[i].encoder_ns = ns(encoded_at - start);
            // Every frame is encoded in camera order from sequence number 0, so a sequence number
            // is a camera frame index.
            debug_assert_eq!(seq, i as u64);
            let ready = match pipeline {
                Pipeline::Stream(s) => s.ready_reference(),
                Pipeline::Full(ring) => ready_reference(ring.next, self.model),
            };
            if let Some(r) = ready {
                let r = r as usize;
                buf.timings[r].ready_at = Some(i);
                let deadline = period.map(|p| d.captured + p);
                if deadline.is_some_and(|dl| Instant::now() >= dl) {
                    buf.timings[r].outcome = Outcome::Dropped;
                } else {
                    let slot = if self.keep { r } else { 0 };
                    let depth = &mut buf.depth[slot * self.pixels..(slot + 1) * self.pixels];
                    let mut out = Output::new(&mut buf.inverse_depth, depth);
                    let mut timer = OpTimer::new(&self.kinds.of_op, &mut buf.reference_ns, self.parts[1].clone());
                    let observe = |op, _: &TensorDesc, _: &[u8]| timer.tick(op);
                    let model = self.model;
                    let arena = buf.arena.as_mut_slice();
                    let result = match pipeline {
                        Pipeline::Stream(s) => s.run_reference_observed(
                            model,
                            arena,
                            r as u64,
                            self.intrinsics,
                            &mut out,
                            options,
                            observe,
                        ),
                        Pipeline::Full(ring) => {
                            let offsets = &model.header().frames;
                            let mut frames: [(i32, &[u8]); MAX_FRAMES] = [(0, &[]); MAX_FRAMES];
                            for (f, &(o, _)) in frames.iter_mut().zip(offsets.iter()) {
                                *f = (o, ring.frame((r as i64 + i64::from(o)) as u64));
                            }
                            let frames = &frames[..offsets.len()];
                            Engine::run_observed(model, arena, frames, self.intrinsics, &mut out, options, observe)
                        }
                    };
                    timer.finish();
                    result.map_err(|e| engine(r, "reference", e))?;
                    let end = Instant::now();
                    let t = &mut buf.timings[r];
                    t.reference_ns = ns(end - encoded_at);
                    t.latency_ns = ns(end.saturating_duration_since(d.captured));
                    t.capture_to_depth_ns = ns(end.saturating_duration_since(t0)).saturating_sub(t.captured_ns);
                    t.outcome = Outcome::Ran {
                        deadline_missed: deadline.is_some_and(|dl| end > dl),
                    };
                    if let Some(sink) = sink.as_deref_mut() {
                        sink.depth(r, out.depth);
                    }
                }
            }
            // One slice of the weight scrub per frame, after the frame's work.
            if let Some(s) = buf.scrubber.as_mut() {
                let t = Instant::now();
                s.step(self.blob)
                    .map_err(|source| EcuError::Scrub { frame: Some(i), source })?;
                buf.timings[i].scrub_ns = ns(t.elapsed());
            }
            handoff.finished();
        }
        Ok(())
    }
}

/// The newest reference frame with every offset encoded after `encoded` frames (the rule of
/// `Stream::ready_reference`, for the `--full` pipeline).
fn ready_reference(encoded: u64, model: &Model<'_>) -> Option<u64> {
    let (min, max) = boot::offset_range(model);
    let reference = encoded.checked_sub(1)?.checked_sub(max as u64)?;
    (reference as i64 + i64::from(min) >= 0).then_some(reference)
}

fn run_inner(cfg: &EcuConfig, sink: Option<&mut dyn DepthSink>) -> Result<EcuRun, EcuError> {
    if !(cfg.hz.is_finite() && cfg.hz >= 0.0) {
        return Err(EcuError::Hz(cfg.hz));
    }
    // Boot.
    let guard = Guard::new();
    let guard_installed = Guard::installed();
    let (blob, name) = Blob::load(cfg.model.as_deref())?;
    let model = boot::parse(blob.bytes(), &name)?;
    let (h, w) = model.input_size();
    let (min, max) = boot::offset_range(&model);
    let span = (max - min + 1) as usize;
    let kernels = Kernels::select(cfg.kernels).map_err(EcuError::Kernels)?;
    let slots = model.header().scratch_slots as usize;
    if cfg.workers == 0 || cfg.workers > slots {
        return Err(EcuError::TooManyWorkers {
            requested: cfg.workers,
            slots,
        });
    }
    let kinds = KindTable::new(&model).map_err(|source| EcuError::Model {
        name: name.clone(),
        source,
    })?;
    let plan = model.stream_plan();
    let ops = kinds.of_op.len();
    let (mut pipeline, parts) = if cfg.full {
        let ring = FrameRing {
            frames: vec![0; span * h * w * 3],
            frame_bytes: h * w * 3,
            span,
            next: 0,
        };
        (Pipeline::Full(ring), [ops..ops, 0..ops])
    } else {
        let stream = Stream::new(&model).map_err(|e| match e {
            ModelError::NoStreamPlan => EcuError::NoStreamPlan { name: name.clone() },
            source => EcuError::Model {
                name: name.clone(),
                source,
            },
        })?;
        let p = plan.ok_or_else(|| EcuError::NoStreamPlan { name: name.clone() })?;
        let encoder = p.encoder_ops.0 as usize..p.encoder_ops.1 as usize;
        (Pipeline::Stream(stream), [encoder, p.reference_first_op as usize..ops])
    };
    let drive = FrameSet::load(&cfg.source, cfg.frames, h, w)?;
    let n = drive.frames.len();
    if n < span {
        return Err(EcuError::TooFewFrames {
            frames: n,
            min,
            max,
            need: span,
        });
    }
    let arena_align = model.arena_align().max(64);
    let mut buf = Buffers {
        arena: boot::AlignedBuf::zeroed(model.arena_bytes(), arena_align)?,
        timings: vec![FrameTiming::default(); n],
        depth: vec![0.0; if cfg.keep_depth { n } else { 1 } * h * w],
        inverse_depth: vec![0.0; h * w],
        encoder_ns: vec![0; kinds.names.len() + 1],
        reference_ns: vec![0; kinds.names.len() + 1],
        scrubber: None,
    };
    let workers = EcuWorkers::new(cfg.workers, guard).map_err(EcuError::Workers)?;
    let options = RunOptions {
        kernels,
        workers: &workers,
    };
    let handoff = Arc::new(Handoff::new(h * w * 3));
    let drive = Arc::new(drive);
    let ready = workers.wait_ready();
    if ready < cfg.workers {
        return Err(EcuError::Thread(format!(
            "only {ready} of {} worker threads started within 2 s",
            cfg.workers
        )));
    }
    workers.reset_busy();
    let looped = Loop {
        model: &model,
        kinds: &kinds,
        intrinsics: drive.intrinsics,
        hz: cfg.hz,
        pixels: h * w,
        keep: cfg.keep_depth,
        parts: parts.clone(),
        blob: blob.bytes(),
    };
    buf.scrubber = match cfg.scrub_slices {
        0 => None,
        n => Some(Scrubber::new(&model, n).map_err(|source| EcuError::Scrub { frame: None, source })?),
    };
    let t0 = Instant::now();
    let camera = camera::start(Arc::clone(&drive), Arc::clone(&handoff), cfg.hz, t0)
        .map_err(|e| EcuError::Thread(format!("cannot start the camera thread: {e}")))?;

    // The loop: from here on the ECU threads must not allocate.
    guard.arm();
    let result = looped.run(&mut pipeline, &mut buf, &options, &handoff, t0, sink);
    let wall = t0.elapsed();
    guard.disarm();
    Guard::leave();
    workers.unpin_caller();

    if result.is_err() {
        handoff.abort();
    }
    let camera_ok = camera.join().is_ok();
    result?;
    if !camera_ok {
        return Err(EcuError::Thread("the camera thread panicked".into()));
    }
    guard.check()?;

    let busy = workers.busy_ns();
    let pinning = workers.pinning();
    drop(workers);
    let drive = Arc::try_unwrap(drive).unwrap_or_else(|shared| (*shared).clone());
    let summary = Summary {
        name,
        model: &model,
        cfg,
        kinds: &kinds,
        parts,
        kernels: kernels.name(),
        pinning,
        busy,
        wall,
        stalls: handoff.stalls(),
        guard_installed,
        stream_lag: max.max(0) as u64,
        span,
        scrub: buf.scrubber.as_ref().map(|s| (s.slices(), s.slice_bytes())),
    };
    let report = summary.report(&drive, &buf);
    Ok(EcuRun {
        report,
        drive,
        timings: buf.timings,
        depth: buf.depth,
        keep: cfg.keep_depth,
    })
}

/// What the report is made of besides the buffers.
struct Summary<'a, 'b> {
    name: String,
    model: &'a Model<'b>,
    cfg: &'a EcuConfig,
    kinds: &'a KindTable,
    parts: [Range<usize>; 2],
    kernels: &'static str,
    pinning: Pinning,
    busy: Vec<u64>,
    wall: Duration,
    stalls: u64,
    guard_installed: bool,
    stream_lag: u64,
    span: usize,
    /// The weight scrubber's slices and slice bytes (`None`: off).
    scrub: Option<(usize, usize)>,
}

impl Summary<'_, '_> {
    fn report(&self, drive: &FrameSet, buf: &Buffers) -> Report {
        let ms = |ns: u64| ns as f64 / 1e6;
        let t = &buf.timings;
        let ran: Vec<&FrameTiming> = t.iter().filter(|t| matches!(t.outcome, Outcome::Ran { .. })).collect();
        let wall_ns = ns(self.wall).max(1);
        let cpus = match &self.pinning {
            Pinning::Pinned { cpus } => Some(cpus.clone()),
            Pinning::Floating(_) => None,
        };
        let engine_ns: u64 = t.iter().map(|t| t.encoder_ns + t.reference_ns).sum();
        let busy = self
            .busy
            .iter()
            .enumerate()
            .map(|(worker, &b)| WorkerBusy {
                worker,
                cpu: cpus.as_ref().map(|c| c[worker]),
                tasks_ms: ms(b),
                tasks_share: b as f64 / wall_ns as f64,
                engine_share: (worker == 0).then(|| engine_ns as f64 / wall_ns as f64),
            })
            .collect();
        let mut names = self.kinds.names.clone();
        names.push(OUTSIDE_OPS);
        let counts = |part: &Range<usize>| {
            let mut c = self.kinds.counts(part.clone());
            c.push(0);
            c
        };
        let plan = if self.cfg.full { None } else { self.model.stream_plan() };
        let per_frame = t
            .iter()
            .zip(&drive.frames)
            .enumerate()
            .map(|(frame, (t, f))| {
                let ran = matches!(t.outcome, Outcome::Ran { .. });
                FrameRow {
                    frame,
                    name: f.name.clone(),
                    captured_ms: ms(t.captured_ns),
                    encoder_ms: ms(t.encoder_ns),
                    outcome: match t.outcome {
                        Outcome::NoReference => "none",
                        Outcome::Dropped => "dropped",
                        Outcome::Ran { deadline_missed: false } => "ran",
                        Outcome::Ran { deadline_missed: true } => "late",
                    },
                    ready_at_frame: t.ready_at,
                    reference_ms: ran.then(|| ms(t.reference_ns)),
                    latency_ms: ran.then(|| ms(t.latency_ns)),
                    capture_to_depth_ms: ran.then(|| ms(t.capture_to_depth_ns)),
                }
            })
            .collect();
        Report {
            model: self.name.clone(),
            input: [drive.height, drive.width],
            frame_offsets: {
                let mut o: Vec<i32> = self.model.header().frames.iter().map(|f| f.0).collect();
                o.sort_unstable();
                o
            },
            source: drive.description.clone(),
            mode: if self.cfg.full { "full" } else { "stream" },
            kernels: self.kernels,
            workers: self.busy.len(),
            pinning: match &self.pinning {
                Pinning::Pinned { cpus } => format!("pinned to CPUs {cpus:?}"),
                Pinning::Floating(why) => format!("floating ({why})"),
            },
            hz: self.cfg.hz,
            deadline_ms: (self.cfg.hz > 0.0).then(|| 1e3 / self.cfg.hz),
            frames: t.len(),
            stream_lag_frames: self.stream_lag,
            references_possible: t.len() + 1 - self.span,
            references_run: ran.len(),
            dropped: t.iter().filter(|t| t.outcome == Outcome::Dropped).count(),
            deadline_misses: t
                .iter()
                .filter(|t| t.outcome == Outcome::Ran { deadline_missed: true })
                .count(),
            camera_stalls: self.stalls,
            latency_ms: Stats::of(&ran.iter().map(|t| ms(t.latency_ns)).collect::<Vec<_>>()),
            capture_to_depth_ms: Stats::of(&ran.iter().map(|t| ms(t.capture_to_depth_ns)).collect::<Vec<_>>()),
            encoder_ms: Stats::of(&t.iter().map(|t| ms(t.encoder_ns)).collect::<Vec<_>>()),
            reference_ms: Stats::of(&ran.iter().map(|t| ms(t.reference_ns)).collect::<Vec<_>>()),
            wall_ms: ms(wall_ns),
            busy,
            arena_bytes: self.model.arena_bytes(),
            arena_align: self.model.arena_align().max(64),
            cache_bytes: plan.map_or(0, |p| p.cache_bytes()),
            cache_slots: plan.map_or(0, |p| p.slots),
            alloc_guard: GuardReport {
                installed: self.guard_installed,
                allocations_after_boot: 0,
            },
            profile: Profile {
                encoder_runs: if self.cfg.full { 0 } else { t.len() },
                encoder: report::kind_rows(&names, &counts(&self.parts[0]), &buf.encoder_ns, t.len()),
                reference_runs: ran.len(),
                reference: report::kind_rows(&names, &counts(&self.parts[1]), &buf.reference_ns, ran.len()),
            },
            scrub: self.scrub.map(|(slices, slice_bytes)| ScrubReport {
                slices,
                slice_bytes,
                full_scrub_frames: slices,
                step_ms: Stats::of(&t.iter().map(|t| ms(t.scrub_ns)).collect::<Vec<_>>()),
            }),
            per_frame,
        }
    }
}
