//! Process plumbing Chiron's programs share — the daemon (`chirond`), each HAL (dummy, MuJoCo
//! sim, CAN), the tools and the tests — and nothing else: no ports, no control, no HAL runtime.
//!
//! Modules: [`clock`] (CLOCK_MONOTONIC in ns, absolute sleeps), [`thread`] (SCHED_FIFO
//! priority, CPU affinity, locked memory, prefaulted stack of the calling thread),
//! [`cpu_latency`] (the PM QoS request that keeps idle cores from sleeping deeply),
//! [`logging`] (the `tracing` subscriber every binary installs), [`exit`] (how every
//! binary's `main` reports a fatal error) and [`child`] (the child processes of the tools
//! and tests); for tests and benches only, [`alloc_count`] (the counting global allocator of
//! the "the RT path allocates nothing" tests).

pub mod alloc_count;
pub mod child;
pub mod clock;
pub mod cpu_latency;
pub mod exit;
pub mod logging;
pub mod thread;
