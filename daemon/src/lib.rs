//! `chirond`: Chiron's real-time active-suspension control daemon.
//!
//! Process model (see `DESIGN.md`): the HAL owns the clock and publishes one state sample per
//! period; the RT thread ([`rt_loop`]) wakes on it, runs the plugins ([`plugin`], [`plugins`])
//! and publishes one command echoing the state's sequence. The main thread ([`daemon`]) does
//! everything that may block or allocate: histograms ([`stats`]), status, systemd
//! ([`notify`]), signals and logs. Configuration: [`config`]; robot and joint mapping:
//! [`robot`]; iceoryx2 ports: [`ports`]; RT/non-RT shared counters: [`shared`]; the daemon
//! hold and the final torque-rate limit: [`safety`]; the control socket for operators of
//! other users: [`operator`].

pub mod config;
pub mod control_service;
pub mod daemon;
pub mod notify;
pub mod operator;
pub mod plugin;
pub mod plugins;
pub mod ports;
pub mod robot;
pub mod rt_loop;
pub mod safety;
pub mod shared;
pub mod stats;
