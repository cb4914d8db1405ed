//! chiron-bridge: Chiron's daemon on the network through Zenoh, compatible with ROS 2's
//! rmw_zenoh (key expressions, liveliness tokens, CDR payloads and the 33-byte attachment of
//! rmw_zenoh Jazzy ≥ 0.2.4; README "The robot on the network: Zenoh / ROS 2").
//!
//! A separate, non-real-time process: it reads the daemon's and the HAL's iceoryx2 services
//! like `chironctl` does and talks to the daemon only through its control-request service.

pub mod bridge;
pub mod cdr;
pub mod config;
pub mod msgs;
pub mod ros;

pub use bridge::{Bridge, Counters};
pub use config::BridgeConfig;
