//! A witness of machine stalls, independent of the processes under test: one thread per core,
//! pinned, at SCHED_FIFO 95 (above the daemon's 60 and the HALs' 70-80), waking every 1 ms on
//! an absolute clock. A wake later than `threshold` means that core ran nothing of this
//! priority or below for that long: a hypervisor that descheduled the virtual CPU, or a
//! higher-priority hog (`scripts/stall`). A deadline miss of a real-time loop that no witness
//! saw a stall for is the loop's own doing; a miss inside a witnessed stall may be the
//! machine's. Tests whose subject is "X does not cause misses" use it to tell the two apart.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// One stall seen by a witness thread: it should have woken at `start_ns` and woke at
/// `start_ns + len_ns` (CLOCK_MONOTONIC, the clock of the state and command stamps).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stall {
    /// The core whose witness saw it.
    pub core: usize,
    /// When the witness should have woken, ns (CLOCK_MONOTONIC).
    pub start_ns: u64,
    /// How late it woke, ns.
    pub len_ns: u64,
}

/// The running witness threads; stops them on drop.
pub struct StallWitness {
    stop: Arc<AtomicBool>,
    stalls: Arc<Mutex<Vec<Stall>>>,
    threads: Vec<JoinHandle<()>>,
    /// Whether every thread got SCHED_FIFO 95 and its core (root); without, it sees less.
    pub real_time: bool,
}

/// CLOCK_MONOTONIC now, ns (the clock of the state and command stamps).
pub use chiron_rt::clock::monotonic_ns;
use chiron_rt::clock::sleep_until;

/// Pins the calling thread to `core` at SCHED_FIFO `prio`; false if not allowed.
fn pin_fifo(core: usize, prio: i32) -> bool {
    // SAFETY: plain system calls on the calling thread (pid 0) with valid arguments.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(core, &mut set);
        let pinned = libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0;
        let param = libc::sched_param {
            sched_priority: prio,
        };
        pinned && libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0
    }
}

impl StallWitness {
    /// Starts one witness per core this process may run on; a wake later than `threshold`
    /// is recorded as a stall.
    pub fn start(threshold: Duration) -> StallWitness {
        let stop = Arc::new(AtomicBool::new(false));
        let stalls = Arc::new(Mutex::new(Vec::new()));
        let ok = Arc::new(AtomicBool::new(true));
        let cores: Vec<usize> = (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| {
                // SAFETY: reads this process's affinity mask.
                unsafe {
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set)
                        == 0
                        && libc::CPU_ISSET(c, &set)
                }
            })
            .collect();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let threads = cores
            .into_iter()
            .map(|core| {
                let (stop, stalls, ok, ready) =
                    (stop.clone(), stalls.clone(), ok.clone(), ready_tx.clone());
                let threshold = threshold.as_nanos() as u64;
                std::thread::spawn(move || {
                    if !pin_fifo(core, 95) {
                        ok.store(false, Ordering::Relaxed);
                    }
                    let _ = ready.send(());
                    let period = 1_000_000u64;
                    let mut next = monotonic_ns() + period;
                    while !stop.load(Ordering::Relaxed) {
                        sleep_until(next);
                        let now = monotonic_ns();
                        if now > next + threshold {
                            stalls.lock().unwrap().push(Stall {
                                core,
                                start_ns: next,
                                len_ns: now - next,
                            });
                        }
                        next = (next + period).max(now + period / 2);
                    }
                })
            })
            .collect::<Vec<_>>();
        for _ in &threads {
            let _ = ready_rx.recv();
        }
        StallWitness {
            stop,
            stalls,
            real_time: ok.load(Ordering::Relaxed),
            threads,
        }
    }

    /// The stalls that overlap `[from_ns, to_ns]`.
    pub fn stalls_between(&self, from_ns: u64, to_ns: u64) -> Vec<Stall> {
        self.stalls
            .lock()
            .unwrap()
            .iter()
            .filter(|s| s.start_ns <= to_ns && s.start_ns + s.len_ns >= from_ns)
            .copied()
            .collect()
    }

    /// How many deadline misses of a loop with period `period_ns` the stalls overlapping
    /// `[from_ns, to_ns]` can explain: a stall of length L of at least half a period holds up
    /// every state due while it lasts, ⌈L / period⌉, plus the one in progress. A shorter one
    /// explains none: the loop answers within 0.3 ms of its state (p99, README), so a stall
    /// of under half a period does not push an answer past its deadline.
    pub fn explainable_misses(&self, from_ns: u64, to_ns: u64, period_ns: u64) -> u64 {
        // One stall of the whole machine is seen by every core's witness: count the union.
        let mut spans: Vec<(u64, u64)> = self
            .stalls_between(from_ns, to_ns)
            .iter()
            .map(|s| (s.start_ns, s.start_ns + s.len_ns))
            .collect();
        spans.sort_unstable();
        let mut merged: Vec<(u64, u64)> = Vec::new();
        for (a, b) in spans {
            match merged.last_mut() {
                Some(last) if a <= last.1 => last.1 = last.1.max(b),
                _ => merged.push((a, b)),
            }
        }
        merged
            .iter()
            .map(|(a, b)| b - a)
            .filter(|len| 2 * len >= period_ns)
            .map(|len| len.div_ceil(period_ns) + 1)
            .sum()
    }
}

impl Drop for StallWitness {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
