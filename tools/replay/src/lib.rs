//! `chiron-replay` (run as `chirond replay`): replays a `chiron-monitor` MCAP recording
//! through chirond's own RT loop ([`chiron_daemon::rt_loop::RtLoop`] over [`chiron_daemon::ports::MemoryPorts`])
//! and compares every command with the recorded one byte for byte; with an override
//! controller file it replays the same inputs through other gains (an offline what-if).
//!
//! [`recording`] reads the MCAP file, [`mirror`] rebuilds the daemon's configuration from its
//! attachments, [`replay`] drives the loop, [`compare`] names the first difference,
//! [`alter`] rewrites a recording with one state value changed (for tests of the replay).

pub mod alter;
pub mod compare;
pub mod mirror;
pub mod recording;
pub mod replay;
