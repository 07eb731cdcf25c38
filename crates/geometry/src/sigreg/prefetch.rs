//! SIGReg's directions drawn one gradient step ahead on a second thread.
//!
//! Why: the directions of step `n` depend only on `(seed, n)`, not on the network, so they
//! can be drawn while step `n − 1` runs; on a small network the draw is a sizeable part of
//! SIGReg's cost. A persistent worker blocked on a channel is woken right after a step takes
//! its directions, so its wake-up and the draw both overlap the rest of that step (forward,
//! backward, optimizer); the training thread only swaps buffers. Not `rayon::join`: called
//! from outside the pool, `join` sends both closures to the pool and waits. Measurements:
//! docs/results/fast-path-notes.md.
//!
//! The directions are the same numbers [`SigReg::directions_into`] draws, whichever thread
//! draws them, so runs stay reproducible and resumable. If the worker is gone (it panicked,
//! or could not be spawned) the directions are drawn in place.

use std::sync::mpsc::{channel, Receiver, Sender};
use std::thread::JoinHandle;

use super::SigReg;

/// Steps drawn per job: the worker is woken (a futex call, microseconds) once per this many
/// steps rather than at every step.
const JOB_STEPS: u64 = 8;
/// A new job is sent when fewer than this many requested steps are left undelivered.
const LOW_WATER: u64 = 3;

/// A job: the first step and one buffer per step to draw into.
type Job = (u64, Vec<Vec<f32>>);

/// Directions of consecutive gradient steps, drawn ahead of the step that uses them.
#[derive(Debug)]
pub struct DirectionPrefetch {
    sig: SigReg,
    dim: usize,
    worker: Option<Worker>,
    /// The next step the worker will deliver.
    next: u64,
    /// One past the last step requested from the worker (`next..requested` are on the way).
    requested: u64,
    /// Buffers handed back by the caller, for the next job.
    spare: Vec<Vec<f32>>,
}

#[derive(Debug)]
struct Worker {
    jobs: Sender<Job>,
    done: Receiver<(u64, Vec<f32>)>,
    handle: JoinHandle<()>,
}

impl DirectionPrefetch {
    /// A prefetcher of `sig`'s directions for embeddings of width `dim`. The worker thread
    /// starts here and ends when this is dropped.
    pub fn new(sig: &SigReg, dim: usize) -> Self {
        let (jobs, inbox) = channel::<Job>();
        let (outbox, done) = channel::<(u64, Vec<f32>)>();
        let worker_sig = sig.clone();
        let worker = std::thread::Builder::new()
            .name("isorl-sigreg-directions".into())
            .spawn(move || {
                for (first, bufs) in inbox {
                    for (step, mut buf) in (first..).zip(bufs) {
                        worker_sig.directions_into(dim, step, &mut buf);
                        if outbox.send((step, buf)).is_err() {
                            return;
                        }
                    }
                }
            })
            .ok()
            .map(|handle| Worker { jobs, done, handle });
        Self {
            sig: sig.clone(),
            dim,
            worker,
            next: 0,
            requested: 0,
            spare: Vec::new(),
        }
    }

    /// The embedding width the directions are drawn for.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Puts the directions of `step` (D × K, as [`SigReg::directions`]) in `out`, and keeps
    /// those of the next steps coming. `out`'s old buffer is reused for a later draw.
    pub fn take(&mut self, step: u64, out: &mut Vec<f32>) {
        if step != self.next || self.next == self.requested {
            // First call, or the run jumped (a resume): drop what is on the way, start at `step`.
            self.drain();
            self.sig.directions_into(self.dim, step, out);
            self.next = step + 1;
            self.requested = step + 1;
            self.request();
            return;
        }
        let delivered = self.worker.as_ref().and_then(|w| w.done.recv().ok());
        match delivered {
            Some((drawn, buf)) => {
                debug_assert_eq!(drawn, step, "directions arrive in order");
                self.spare.push(std::mem::replace(out, buf));
            }
            None => {
                self.worker = None;
                self.sig.directions_into(self.dim, step, out);
            }
        }
        self.next = step + 1;
        if self.requested < self.next {
            self.requested = self.next;
        }
        self.request();
    }

    /// Sends the next job if few requested steps are left.
    fn request(&mut self) {
        let Some(w) = &self.worker else { return };
        if self.requested - self.next >= LOW_WATER {
            return;
        }
        let bufs: Vec<Vec<f32>> = (0..JOB_STEPS)
            .map(|_| self.spare.pop().unwrap_or_default())
            .collect();
        if w.jobs.send((self.requested, bufs)).is_ok() {
            self.requested += JOB_STEPS;
        } else {
            self.worker = None;
        }
    }

    /// Waits for the steps still on the way and keeps their buffers.
    fn drain(&mut self) {
        if let Some(w) = &self.worker {
            for _ in self.next..self.requested {
                match w.done.recv() {
                    Ok((_, buf)) => self.spare.push(buf),
                    Err(_) => {
                        self.worker = None;
                        break;
                    }
                }
            }
        }
        self.next = self.requested;
    }
}

impl Drop for DirectionPrefetch {
    fn drop(&mut self) {
        if let Some(Worker { jobs, done, handle }) = self.worker.take() {
            // Closing both channels ends the worker's loop.
            drop(jobs);
            drop(done);
            let _ = handle.join();
        }
    }
}
