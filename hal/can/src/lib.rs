//! `chiron-can-hal`: Chiron's hardware HAL for CANopen CiA 402 drives, cycled like a fieldbus —
//! one SYNC per control period, RxPDOs out and TxPDOs in every cycle, the drive power state
//! machine handled by the HAL — over SocketCAN or a UDP frame bus on loopback, plus virtual
//! drives to exercise it without hardware.
//!
//! Modules: [`frame`] (classic CAN frame), [`codec`] (CANopen messages and PDO layout),
//! [`cia402`] (power state machine, host and device side), [`sdo_config`] (start-up SDO
//! writes), [`mapping`] (YAML config and joint mapping), [`transport`] (SocketCAN and UDP),
//! [`master`] (the bus thread), [`backend`] (the [`chiron_hal::RobotBackend`]),
//! [`virtual_drive`] (emulated drives with fault injection).

#![warn(missing_docs)]

pub mod backend;
pub mod bandwidth;
pub mod cia402;
pub mod codec;
pub mod frame;
pub mod imu;
pub mod mapping;
pub mod master;
pub mod sdo_config;
pub mod transport;
pub mod virtual_drive;

pub use backend::CanBackend;
pub use mapping::CanConfig;
