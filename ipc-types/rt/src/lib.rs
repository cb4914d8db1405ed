//! Process plumbing every Chiron process shares — the daemon (`chirond`) and each HAL (dummy,
//! MuJoCo sim, CAN) — and nothing else: no ports, no control, no HAL runtime.
//!
//! Modules: [`clock`] (CLOCK_MONOTONIC in ns, absolute sleeps), [`thread`] (SCHED_FIFO
//! priority, CPU affinity, locked memory, prefaulted stack of the calling thread),
//! [`cpu_latency`] (the PM QoS request that keeps idle cores from sleeping deeply),
//! [`logging`] (the `tracing` subscriber every binary installs) and [`exit`] (how every
//! binary's `main` reports a fatal error); for tests and benches only,
//! [`alloc_count`] (the counting global allocator of the "the RT path allocates nothing" tests).

pub mod alloc_count;
pub mod clock;
pub mod cpu_latency;
pub mod exit;
pub mod logging;
pub mod thread;
