//! The run's report: latency statistics, deadlines, per-core busy shares, memory, the per-op-kind
//! profile and every frame's timing; as a terminal table and as JSON.

use serde::Serialize;
use std::fmt::Write as _;

/// Order statistics of a set of durations (milliseconds).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Stats {
    /// Values.
    pub count: usize,
    /// Smallest.
    pub min: f64,
    /// Median (nearest rank).
    pub p50: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Largest.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

impl Stats {
    /// Statistics of `ms` (`None` when empty).
    pub fn of(ms: &[f64]) -> Option<Stats> {
        if ms.is_empty() {
            return None;
        }
        let mut v = ms.to_vec();
        v.sort_by(f64::total_cmp);
        // Nearest rank: the smallest value with at least p of the values at or below it.
        let rank = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Some(Stats {
            count: v.len(),
            min: v[0],
            p50: rank(0.50),
            p99: rank(0.99),
            max: v[v.len() - 1],
            mean: v.iter().sum::<f64>() / v.len() as f64,
        })
    }
}

/// One worker's busy time.
#[derive(Clone, Debug, Serialize)]
pub struct WorkerBusy {
    /// Worker index (0 = the ECU thread).
    pub worker: usize,
    /// CPU it was pinned to.
    pub cpu: Option<usize>,
    /// Milliseconds inside tasks (the parts of ops split over the workers).
    pub tasks_ms: f64,
    /// `tasks_ms` over the loop's wall time.
    pub tasks_share: f64,
    /// Worker 0 only: the share of the wall time the ECU thread spent in the engine (its task
    /// parts, the ops that run whole on it, and waiting for helpers).
    pub engine_share: Option<f64>,
}

/// Time of one op kind within one part of the program.
#[derive(Clone, Debug, Serialize)]
pub struct KindRow {
    /// `Op::kind()`.
    pub kind: &'static str,
    /// Ops of this kind in the part.
    pub ops: usize,
    /// Total milliseconds over the run.
    pub total_ms: f64,
    /// Milliseconds per execution of the part.
    pub per_run_ms: f64,
    /// Share of the part's time.
    pub share: f64,
}

/// The per-op-kind profile of both parts.
#[derive(Clone, Debug, Serialize)]
pub struct Profile {
    /// Executions of the per-frame part (the encoder; in `--full` mode the frame copy only).
    pub encoder_runs: usize,
    /// Per-frame part, slowest kind first.
    pub encoder: Vec<KindRow>,
    /// Executions of the per-reference part (in `--full` mode the whole network).
    pub reference_runs: usize,
    /// Per-reference part, slowest kind first.
    pub reference: Vec<KindRow>,
}

/// The allocation guard's verdict.
#[derive(Clone, Debug, Serialize)]
pub struct GuardReport {
    /// The counting allocator is the process's global allocator (else nothing was checked).
    pub installed: bool,
    /// Allocations on ECU threads after boot.
    pub allocations_after_boot: u64,
}

/// One camera frame.
#[derive(Clone, Debug, Serialize)]
pub struct FrameRow {
    /// Index.
    pub frame: usize,
    /// Name.
    pub name: String,
    /// Capture time from the first frame's (ms).
    pub captured_ms: f64,
    /// Its encoder (per-frame part) time.
    pub encoder_ms: f64,
    /// As a reference frame: `ran`, `late` (ran, missed the deadline), `dropped` or `none` (its
    /// neighbours are not all in the drive).
    pub outcome: &'static str,
    /// Camera frame whose arrival made it ready.
    pub ready_at_frame: Option<usize>,
    /// Its per-reference part time.
    pub reference_ms: Option<f64>,
    /// From the capture of `ready_at_frame` to its depth.
    pub latency_ms: Option<f64>,
    /// From its own capture to its depth (the stream's lag included).
    pub capture_to_depth_ms: Option<f64>,
}

/// Everything `--report` writes.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// The blob.
    pub model: String,
    /// Input `[height, width]`.
    pub input: [usize; 2],
    /// Frame offsets the model reads.
    pub frame_offsets: Vec<i32>,
    /// The drive.
    pub source: String,
    /// `stream` (encoder once per frame, cached) or `full` (the whole network per reference).
    pub mode: &'static str,
    /// Kernel path.
    pub kernels: &'static str,
    /// Worker cores.
    pub workers: usize,
    /// Where they ran.
    pub pinning: String,
    /// Camera rate (0: paced by the ECU).
    pub hz: f64,
    /// Deadline per frame (`1 / hz`).
    pub deadline_ms: Option<f64>,
    /// Camera frames.
    pub frames: usize,
    /// Frames the reference lags the newest camera frame.
    pub stream_lag_frames: u64,
    /// Frames with every neighbour in the drive.
    pub references_possible: usize,
    /// Reference frames computed.
    pub references_run: usize,
    /// Reference frames skipped because their frame was past its deadline.
    pub dropped: usize,
    /// Reference frames computed after their deadline.
    pub deadline_misses: usize,
    /// Times the camera found every hand-off buffer taken.
    pub camera_stalls: u64,
    /// Depth latency per reference frame: capture of the frame that made it ready to its depth
    /// (the compute latency).
    pub latency_ms: Option<Stats>,
    /// Capture-to-depth latency per reference frame: its own capture to its depth, the stream's
    /// lag (`stream_lag_frames` camera periods for the future frames it reads) included.
    pub capture_to_depth_ms: Option<Stats>,
    /// Per-frame part per camera frame.
    pub encoder_ms: Option<Stats>,
    /// Per-reference part per computed reference frame.
    pub reference_ms: Option<Stats>,
    /// Loop wall time, first capture to last frame done.
    pub wall_ms: f64,
    /// Each worker's busy time.
    pub busy: Vec<WorkerBusy>,
    /// The arena (allocated once at boot).
    pub arena_bytes: usize,
    /// Its alignment.
    pub arena_align: usize,
    /// Bytes of the stream's feature cache inside the arena (0 for `full`).
    pub cache_bytes: usize,
    /// Cache slots.
    pub cache_slots: u32,
    /// The allocation guard.
    pub alloc_guard: GuardReport,
    /// Per-op-kind profile.
    pub profile: Profile,
    /// The weight scrub (`None`: off).
    pub scrub: Option<ScrubReport>,
    /// Every camera frame.
    pub per_frame: Vec<FrameRow>,
}

/// The weight scrub of the run: one slice's CRC re-checked after every camera frame.
#[derive(Clone, Debug, Serialize)]
pub struct ScrubReport {
    /// Slices of the blob.
    pub slices: usize,
    /// Bytes of one slice (the last may be shorter).
    pub slice_bytes: usize,
    /// Camera frames a full scrub takes (one slice per frame): a bit flipped in the blob is found
    /// within this many frames.
    pub full_scrub_frames: usize,
    /// Time of one step (ms).
    pub step_ms: Option<Stats>,
}

/// `stats` as `min / p50 / p99 / max` (ms), or a dash.
fn stats_line(stats: &Option<Stats>) -> String {
    match stats {
        Some(s) => format!(
            "{:8.2} {:8.2} {:8.2} {:8.2}   ({} values)",
            s.min, s.p50, s.p99, s.max, s.count
        ),
        None => "       -        -        -        -   (none)".into(),
    }
}

impl Report {
    /// The terminal table.
    pub fn table(&self) -> String {
        let mut t = String::new();
        let mib = |b: usize| b as f64 / (1u64 << 20) as f64;
        let _ = writeln!(
            t,
            "ECU simulation: {} ({}x{}, offsets {:?})",
            self.model, self.input[0], self.input[1], self.frame_offsets
        );
        let _ = writeln!(t, "  drive     {}", self.source);
        let deadline = self
            .deadline_ms
            .map_or("none (--hz 0)".into(), |d| format!("{d:.1} ms"));
        let _ = writeln!(
            t,
            "  mode      {} (reference lags the newest frame by {}), kernels {}, {} worker(s) {}, camera {} Hz, deadline {deadline}",
            self.mode, self.stream_lag_frames, self.kernels, self.workers, self.pinning, self.hz
        );
        let _ = writeln!(
            t,
            "  memory    arena {} bytes ({:.2} MiB, align {}), of it feature cache {} bytes in {} slots",
            self.arena_bytes,
            mib(self.arena_bytes),
            self.arena_align,
            self.cache_bytes,
            self.cache_slots
        );
        match &self.scrub {
            Some(s) => {
                let _ = writeln!(
                    t,
                    "  scrub     the blob's CRC in {} slices of {} bytes, one per frame: a full scrub every {} frames",
                    s.slices, s.slice_bytes, s.full_scrub_frames
                );
            }
            None => {
                let _ = writeln!(t, "  scrub     off (--scrub-slices 0)");
            }
        }
        let _ = writeln!(
            t,
            "  frames    {} camera frames, {} reference frames possible: {} run, {} dropped, {} deadline misses, {} camera stalls",
            self.frames, self.references_possible, self.references_run, self.dropped, self.deadline_misses, self.camera_stalls
        );
        let _ = writeln!(t, "  {:<22} {:>8} {:>8} {:>8} {:>8}", "ms", "min", "p50", "p99", "max");
        let _ = writeln!(t, "  {:<22} {}", "latency (per ref.)", stats_line(&self.latency_ms));
        let _ = writeln!(
            t,
            "  {:<22} {}",
            "capture to depth",
            stats_line(&self.capture_to_depth_ms)
        );
        let _ = writeln!(t, "  {:<22} {}", "encoder (per frame)", stats_line(&self.encoder_ms));
        let _ = writeln!(t, "  {:<22} {}", "reference part", stats_line(&self.reference_ms));
        if let Some(s) = &self.scrub {
            let _ = writeln!(t, "  {:<22} {}", "weight scrub step", stats_line(&s.step_ms));
        }
        let busy: Vec<String> = self
            .busy
            .iter()
            .map(|b| {
                let engine = b
                    .engine_share
                    .map_or(String::new(), |e| format!(" (in the engine {:.1} %)", 100.0 * e));
                format!("worker {} {:.1} %{engine}", b.worker, 100.0 * b.tasks_share)
            })
            .collect();
        let _ = writeln!(
            t,
            "  busy      inside tasks of {:.0} ms wall: {}",
            self.wall_ms,
            busy.join(", "),
        );
        let guard = if self.alloc_guard.installed {
            format!(
                "{} allocations on ECU threads after boot",
                self.alloc_guard.allocations_after_boot
            )
        } else {
            "not installed (no check)".into()
        };
        let _ = writeln!(t, "  alloc     {guard}");
        for (part, runs, rows) in [
            (
                "per-frame part (encoder)",
                self.profile.encoder_runs,
                &self.profile.encoder,
            ),
            (
                "per-reference part",
                self.profile.reference_runs,
                &self.profile.reference,
            ),
        ] {
            let _ = writeln!(t, "  profile of the {part}, {runs} runs, ms per run:");
            for r in rows.iter().filter(|r| r.total_ms > 0.0).take(10) {
                let _ = writeln!(
                    t,
                    "    {:<20} {:>5} ops {:>9.3} ms {:>6.1} %",
                    r.kind,
                    r.ops,
                    r.per_run_ms,
                    100.0 * r.share
                );
            }
        }
        t
    }

    /// The JSON text.
    pub fn json(&self) -> String {
        // Plain data (strings, numbers, options, vectors): serialising cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }
}

/// Rows of one part's profile from its total nanoseconds and op counts per kind.
pub fn kind_rows(names: &[&'static str], counts: &[usize], ns: &[u64], runs: usize) -> Vec<KindRow> {
    let total: u64 = ns.iter().sum();
    let mut rows: Vec<KindRow> = names
        .iter()
        .zip(counts)
        .zip(ns)
        .filter(|((_, &ops), &ns)| ops > 0 || ns > 0)
        .map(|((&kind, &ops), &ns)| KindRow {
            kind,
            ops,
            total_ms: ns as f64 / 1e6,
            per_run_ms: ns as f64 / 1e6 / runs.max(1) as f64,
            share: if total > 0 { ns as f64 / total as f64 } else { 0.0 },
        })
        .collect();
    rows.sort_by(|a, b| b.total_ms.total_cmp(&a.total_ms));
    rows
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        assert_eq!(Stats::of(&[]), None);
        let s = Stats::of(&[3.0, 1.0, 2.0]).unwrap();
        assert_eq!((s.min, s.p50, s.p99, s.max, s.mean), (1.0, 2.0, 3.0, 3.0, 2.0));
        let v: Vec<f64> = (1..=200).map(f64::from).collect();
        let s = Stats::of(&v).unwrap();
        assert_eq!((s.p50, s.p99), (100.0, 198.0));
    }

    #[test]
    fn kind_rows_sorted_with_shares() {
        let rows = kind_rows(&["conv", "pad", "warp"], &[2, 0, 1], &[3_000_000, 0, 1_000_000], 2);
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[0].kind, rows[0].per_run_ms, rows[0].share), ("conv", 1.5, 0.75));
        assert_eq!((rows[1].kind, rows[1].ops), ("warp", 1));
    }
}
