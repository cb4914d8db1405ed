//! The CAN IMU node: its vendor PDO layout (declared in the mapping, see
//! [`crate::mapping::ImuConfig`]) — three synchronous TxPDOs after each SYNC — the master-side
//! decoding into one reading, and the emulated node [`VirtualImu`] of `chiron-virtual-drives`.
//!
//! Frames (node id `n`, little endian, IMU link frame):
//! TxPDO1 0x180+n, 8 bytes: orientation quaternion x, y, z, w (i16 × `quaternion_lsb`);
//! TxPDO2 0x280+n, 6 bytes: angular velocity x, y, z (i16 × `gyro_lsb_rad_s`, rad/s);
//! TxPDO3 0x380+n, 6 bytes: linear acceleration x, y, z (i16 × `accel_lsb_m_s2`, m/s²).
//! The node sends them only while NMT operational (the HAL starts it with NMT start).

use std::time::Instant;

use crate::codec::{COB_TPDO1, COB_TPDO2, Message, NmtCommand, NmtState};
use crate::frame::CanFrame;
use crate::mapping::ResolvedImu;

/// Base COB-ID of TxPDO3 (+ node id).
pub const COB_TPDO3: u16 = 0x380;

/// Bit of [`ImuReading::parts`] per TxPDO: orientation, gyro, accelerometer.
pub const PART_ORIENTATION: u8 = 1;
/// Angular velocity part.
pub const PART_GYRO: u8 = 2;
/// Linear acceleration part.
pub const PART_ACCEL: u8 = 4;
/// All three parts: a complete reading.
pub const PARTS_ALL: u8 = 7;

/// One IMU reading in SI units (IMU link frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuReading {
    /// Orientation quaternion x, y, z, w (normalised on decoding).
    pub orientation_xyzw: [f64; 4],
    /// Angular velocity, rad/s.
    pub angular_velocity: [f64; 3],
    /// Linear acceleration (specific force), m/s².
    pub linear_acceleration: [f64; 3],
    /// Which parts arrived in the cycle `rx_seq` (bits `PART_*`).
    pub parts: u8,
    /// Target sequence of the bus cycle in which the last complete reading arrived (0: never).
    pub rx_seq: u64,
}

impl Default for ImuReading {
    fn default() -> Self {
        ImuReading {
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            angular_velocity: [0.0; 3],
            linear_acceleration: [0.0; 3],
            parts: 0,
            rx_seq: 0,
        }
    }
}

fn i16_at(d: &[u8], i: usize) -> i16 {
    i16::from_le_bytes([d[i], d[i + 1]])
}

/// Decodes `frame` when it is one of the IMU's TxPDOs, into `r`; returns the part's bit, or
/// `None` when the frame is not the IMU's, or 0 when it is but malformed (wrong length, a
/// non-normalisable quaternion).
pub fn decode_into(frame: &CanFrame, imu: &ResolvedImu, r: &mut ImuReading) -> Option<u8> {
    if (frame.id & 0x7F) as u8 != imu.node_id {
        return None;
    }
    let d = frame.payload();
    match frame.id & 0x780 {
        COB_TPDO1 => {
            if d.len() != 8 {
                return Some(0);
            }
            let mut q = [0.0; 4];
            for (k, v) in q.iter_mut().enumerate() {
                *v = i16_at(d, 2 * k) as f64 * imu.quaternion_lsb;
            }
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(norm > 0.5 && norm < 1.5) {
                return Some(0);
            }
            for v in q.iter_mut() {
                *v /= norm;
            }
            r.orientation_xyzw = q;
            Some(PART_ORIENTATION)
        }
        COB_TPDO2 | COB_TPDO3 => {
            if d.len() != 6 {
                return Some(0);
            }
            let gyro = frame.id & 0x780 == COB_TPDO2;
            let lsb = if gyro {
                imu.gyro_lsb_rad_s
            } else {
                imu.accel_lsb_m_s2
            };
            let mut v = [0.0; 3];
            for (k, x) in v.iter_mut().enumerate() {
                *x = i16_at(d, 2 * k) as f64 * lsb;
            }
            if gyro {
                r.angular_velocity = v;
                Some(PART_GYRO)
            } else {
                r.linear_acceleration = v;
                Some(PART_ACCEL)
            }
        }
        _ => None,
    }
}

fn sat(v: f64) -> i16 {
    if v.is_nan() {
        0
    } else {
        v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
    }
}

/// Encodes a reading as the node's three TxPDOs.
pub fn encode(imu: &ResolvedImu, r: &ImuReading, out: &mut Vec<CanFrame>) {
    let n = imu.node_id as u16;
    let mut d = [0u8; 8];
    for k in 0..4 {
        d[2 * k..2 * k + 2]
            .copy_from_slice(&sat(r.orientation_xyzw[k] / imu.quaternion_lsb).to_le_bytes());
    }
    out.push(CanFrame::new(COB_TPDO1 + n, &d).expect("valid IMU frame"));
    for (base, v, lsb) in [
        (COB_TPDO2, r.angular_velocity, imu.gyro_lsb_rad_s),
        (COB_TPDO3, r.linear_acceleration, imu.accel_lsb_m_s2),
    ] {
        let mut d = [0u8; 6];
        for k in 0..3 {
            d[2 * k..2 * k + 2].copy_from_slice(&sat(v[k] / lsb).to_le_bytes());
        }
        out.push(CanFrame::new(base + n, &d).expect("valid IMU frame"));
    }
}

/// The emulated IMU node: level and at rest (gravity on +z of its frame) with a small slow
/// wobble of the orientation, so a frozen reading is distinguishable from a live one.
pub struct VirtualImu {
    cfg: ResolvedImu,
    operational: bool,
    booted: bool,
    /// When set, the node stays silent (no PDOs, no heartbeat): a lost IMU.
    pub silent: bool,
    start: Instant,
    /// PDO sets sent.
    pub sent: u64,
}

impl VirtualImu {
    /// A node that has just powered up.
    pub fn new(cfg: ResolvedImu, now: Instant) -> Self {
        VirtualImu {
            cfg,
            operational: false,
            booted: false,
            silent: false,
            start: now,
            sent: 0,
        }
    }

    /// Handles one bus message; on SYNC, while operational, sends the reading.
    pub fn handle(&mut self, msg: &Message, now: Instant, out: &mut Vec<CanFrame>) {
        if !self.booted && !self.silent {
            self.booted = true;
            out.push(
                Message::Heartbeat {
                    node: self.cfg.node_id,
                    state: NmtState::BootUp,
                }
                .encode(),
            );
        }
        match *msg {
            Message::Nmt { command, node } if node == 0 || node == self.cfg.node_id => {
                self.operational = command == NmtCommand::Start;
            }
            Message::Sync if self.operational && !self.silent => {
                let t = now.duration_since(self.start).as_secs_f64();
                let a = 0.01 * (0.5 * t).sin(); // rad, about x
                let r = ImuReading {
                    orientation_xyzw: [(a / 2.0).sin(), 0.0, 0.0, (a / 2.0).cos()],
                    angular_velocity: [0.005 * (0.5 * t).cos(), 0.0, 0.0],
                    linear_acceleration: [0.0, 9.81 * a.sin(), 9.81 * a.cos()],
                    ..ImuReading::default()
                };
                encode(&self.cfg, &r, out);
                self.sent += 1;
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reading_round_trips_and_foreign_or_short_frames_are_told_apart() {
        let cfg = ResolvedImu {
            bus: 0,
            node_id: 100,
            quaternion_lsb: 1.0 / 32767.0,
            gyro_lsb_rad_s: 0.001,
            accel_lsb_m_s2: 0.001,
        };
        let r = ImuReading {
            orientation_xyzw: [0.0, 0.0, 0.6, 0.8],
            angular_velocity: [0.1, -0.2, 0.3],
            linear_acceleration: [0.0, 1.0, 9.81],
            ..ImuReading::default()
        };
        let mut out = Vec::new();
        encode(&cfg, &r, &mut out);
        assert_eq!(out.len(), 3);
        let mut got = ImuReading::default();
        let mut parts = 0;
        for f in &out {
            parts |= decode_into(f, &cfg, &mut got).unwrap();
        }
        assert_eq!(parts, PARTS_ALL);
        assert!((got.orientation_xyzw[2] - 0.6).abs() < 1e-3);
        assert!((got.angular_velocity[1] + 0.2).abs() < 1e-9);
        assert!((got.linear_acceleration[2] - 9.81).abs() < 1e-9);
        let other = CanFrame::new(0x180 + 5, &[0; 8]).unwrap();
        assert_eq!(decode_into(&other, &cfg, &mut got), None);
        let short = CanFrame::new(0x280 + 100, &[0; 4]).unwrap();
        assert_eq!(decode_into(&short, &cfg, &mut got), Some(0));
        let zero_q = CanFrame::new(0x180 + 100, &[0; 8]).unwrap();
        assert_eq!(decode_into(&zero_q, &cfg, &mut got), Some(0));
    }
}
