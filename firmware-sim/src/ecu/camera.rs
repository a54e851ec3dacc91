//! The vehicle's camera: its own thread, delivering frames at a fixed rate into a bounded
//! hand-off of frame buffers (as a camera DMAs into a small set of buffers the ECU owns in turn).
//!
//! The hand-off never grows: it has [`SLOTS`] buffers, allocated at boot. The camera writes frame
//! `i` into a free buffer at its capture time `t0 + i / hz` and queues it; the ECU takes the oldest
//! queued buffer, encodes it, and frees it. When every buffer is taken (the ECU is that far
//! behind), the camera waits and counts a stall rather than overwrite a frame, because every
//! frame's encoder must run. With `hz == 0` the camera delivers frame `i + 1` the moment the ECU
//! has finished frame `i` and stamps it then.

use super::frames::FrameSet;
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Frame buffers in the hand-off.
pub const SLOTS: usize = 2;

/// A queued frame.
#[derive(Clone, Copy, Debug)]
pub struct Delivery {
    /// The buffer it is in.
    pub slot: usize,
    /// Camera frame index.
    pub frame: usize,
    /// When it was captured.
    pub captured: Instant,
}

/// Ring state, under one lock.
struct State {
    /// Queued frames, oldest first (`queued` of them from `head`).
    queue: [Option<Delivery>; SLOTS],
    head: usize,
    queued: usize,
    /// Which buffers the camera may write.
    free: [bool; SLOTS],
    /// Frames the ECU has finished.
    done: usize,
    /// The camera has delivered its last frame.
    closed: bool,
    /// The ECU gave up (an error): the camera stops.
    aborted: bool,
    /// Times the camera found no free buffer.
    stalls: u64,
}

/// The bounded hand-off between the camera and the ECU.
pub struct Handoff {
    state: Mutex<State>,
    changed: Condvar,
    buffers: [Mutex<Vec<u8>>; SLOTS],
}

impl Handoff {
    /// A hand-off of [`SLOTS`] buffers of `frame_bytes` each.
    pub fn new(frame_bytes: usize) -> Self {
        Handoff {
            state: Mutex::new(State {
                queue: [None; SLOTS],
                head: 0,
                queued: 0,
                free: [true; SLOTS],
                done: 0,
                closed: false,
                aborted: false,
                stalls: 0,
            }),
            changed: Condvar::new(),
            buffers: std::array::from_fn(|_| Mutex::new(vec![0u8; frame_bytes])),
        }
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn wait<'a>(&self, guard: MutexGuard<'a, State>) -> MutexGuard<'a, State> {
        self.changed.wait(guard).unwrap_or_else(PoisonError::into_inner)
    }

    /// ECU side: the oldest queued frame, waiting for one; `None` once the camera is done.
    pub fn receive(&self) -> Option<Delivery> {
        let mut s = self.lock();
        loop {
            if s.queued > 0 {
                let head = s.head;
                let d = s.queue[head].take();
                s.head = (s.head + 1) % SLOTS;
                s.queued -= 1;
                return d;
            }
            if s.closed || s.aborted {
                return None;
            }
            s = self.wait(s);
        }
    }

    /// ECU side: the pixels of a delivered frame (the camera does not touch them until
    /// [`Handoff::release`]).
    pub fn pixels(&self, slot: usize) -> MutexGuard<'_, Vec<u8>> {
        self.buffers[slot].lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// ECU side: buffer `slot` may be written again.
    pub fn release(&self, slot: usize) {
        self.lock().free[slot] = true;
        self.changed.notify_all();
    }

    /// ECU side: one more frame is finished (paces the camera at `hz == 0`).
    pub fn finished(&self) {
        self.lock().done += 1;
        self.changed.notify_all();
    }

    /// ECU side: stop the camera (the loop failed).
    pub fn abort(&self) {
        self.lock().aborted = true;
        self.changed.notify_all();
    }

    /// Camera side: waits for a free buffer (counting a stall when it has to), fills it through
    /// `fill` and queues frame `frame`. `captured: None` stamps the moment of queueing. False when
    /// the ECU aborted.
    fn deliver(&self, frame: usize, captured: Option<Instant>, fill: impl FnOnce(&mut [u8])) -> bool {
        let mut s = self.lock();
        let mut stalled = false;
        let slot = loop {
            if s.aborted {
                return false;
            }
            if let Some(slot) = s.free.iter().position(|f| *f) {
                break slot;
            }
            if !stalled {
                stalled = true;
                s.stalls += 1;
            }
            s = self.wait(s);
        };
        s.free[slot] = false;
        drop(s);
        fill(&mut self.pixels(slot));
        let mut s = self.lock();
        let tail = (s.head + s.queued) % SLOTS;
        s.queue[tail] = Some(Delivery {
            slot,
            frame,
            captured: captured.unwrap_or_else(Instant::now),
        });
        s.queued += 1;
        drop(s);
        self.changed.notify_all();
        true
    }

    /// Camera side: waits until the ECU has finished `n` frames. False when it aborted.
    fn wait_done(&self, n: usize) -> bool {
        let mut s = self.lock();
        while s.done < n && !s.aborted {
            s = self.wait(s);
        }
        !s.aborted
    }

    fn close(&self) {
        self.lock().closed = true;
        self.changed.notify_all();
    }

    /// Times the camera found every buffer taken.
    pub fn stalls(&self) -> u64 {
        self.lock().stalls
    }
}

/// Frame `i`'s capture time at `hz` (> 0) from `t0`.
pub fn capture_time(t0: Instant, hz: f64, i: usize) -> Instant {
    t0 + Duration::from_secs_f64(i as f64 / hz)
}

/// Starts the camera thread: frames of `drive` at `hz` (0: paced by the ECU) from `t0` on.
pub fn start(drive: Arc<FrameSet>, handoff: Arc<Handoff>, hz: f64, t0: Instant) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new().name("camera".into()).spawn(move || {
        for (i, frame) in drive.frames.iter().enumerate() {
            let captured = if hz > 0.0 {
                let at = capture_time(t0, hz, i);
                let now = Instant::now();
                if at > now {
                    std::thread::sleep(at - now);
                }
                Some(at)
            } else {
                if !handoff.wait_done(i) {
                    return;
                }
                None
            };
            if !handoff.deliver(i, captured, |buf| buf.copy_from_slice(&frame.rgb)) {
                return;
            }
        }
        handoff.close();
    })
}
