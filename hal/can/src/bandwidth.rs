//! Bus bandwidth at start-up: the frames and bits one control cycle puts on each bus, at the
//! bus's bit rate, with classic CAN 2.0A frames (11-bit identifier) and worst-case bit stuffing;
//! a mapping whose cycle does not fit the period (or whose TxPDOs do not fit the gather
//! deadline) is refused with the figures.
//!
//! Worst-case length of a data frame with `n` bytes, intermission included (Davis, Burns, Bril,
//! Lukkien, Real-Time Systems 35 (2007) 239-272): `47 + 8n + floor((33 + 8n) / 4)` bit times
//! (55 for SYNC, 135 for 8 bytes).
//!
//! Per cycle a bus carries: SYNC; per drive the RxPDOs and TxPDOs of the mode's layout
//! ([`crate::sdo_config::layout`]); the IMU's three TxPDOs (8 + 6 + 6 bytes); the heartbeats
//! (master and drives) averaged over their periods; and one 8-byte frame of reserve, since an
//! acyclic frame (EMCY, SDO, heartbeat) already on the wire delays the cycle by up to its length.

use crate::mapping::{BusConfig, CanConfig, ResolvedImu, ResolvedJoint};

/// Worst-case bit times of a classic data frame with `bytes` data bytes (0..=8), stuffing and
/// the 3-bit intermission included.
pub fn frame_bits(bytes: u8) -> u32 {
    let n = bytes.min(8) as u32;
    47 + 8 * n + (33 + 8 * n) / 4
}

/// What one cycle puts on one bus.
#[derive(Debug, Clone, PartialEq)]
pub struct BusLoad {
    /// Bus name.
    pub name: String,
    /// Interface.
    pub interface: String,
    /// Bit rate, bit/s.
    pub bitrate: u32,
    /// Drives on the bus.
    pub drives: usize,
    /// True when the IMU is on this bus.
    pub imu: bool,
    /// Cyclic frames per cycle (SYNC, PDOs).
    pub frames: u32,
    /// Worst-case bit times per cycle: cyclic frames, averaged heartbeats, one reserve frame.
    pub bits: u32,
    /// Worst-case bit times from SYNC to the last TxPDO (SYNC, TxPDOs, reserve).
    pub bits_after_sync: u32,
    /// Bit times in one period.
    pub capacity: u32,
    /// Bit times in the gather deadline.
    pub deadline_capacity: u32,
}

impl BusLoad {
    /// Worst-case load, fraction of the period.
    pub fn load(&self) -> f64 {
        self.bits as f64 / self.capacity.max(1) as f64
    }

    /// One line with the figures.
    pub fn describe(&self, period_us: u32) -> String {
        format!(
            "bus `{}` ({}, {} kbit/s): {} drives{}, {} frames and {} bits per {} µs cycle worst case \
             ({:.0} % of the {} bits the period carries); SYNC→last TxPDO {} bits of the {} bits \
             in the gather deadline",
            self.name,
            self.interface,
            self.bitrate / 1000,
            self.drives,
            if self.imu { " + IMU" } else { "" },
            self.frames,
            self.bits,
            period_us,
            100.0 * self.load(),
            self.capacity,
            self.bits_after_sync,
            self.deadline_capacity
        )
    }
}

/// The load of every bus of `cfg` for `joints` (resolved) and `imu`.
pub fn bus_loads(
    cfg: &CanConfig,
    joints: &[ResolvedJoint],
    imu: Option<&ResolvedImu>,
) -> Vec<BusLoad> {
    let buses: Vec<BusConfig> = cfg.bus_list();
    let layout = crate::sdo_config::layout(cfg.mode.code());
    let (mut rx_bits, mut tx_bits, mut per_drive_frames) = (0u32, 0u32, 0u32);
    for (k, p) in layout.iter().enumerate() {
        if p.entries.is_empty() {
            continue;
        }
        per_drive_frames += 1;
        if k < 2 {
            rx_bits += frame_bits(p.bytes());
        } else {
            tx_bits += frame_bits(p.bytes());
        }
    }
    let period_us = cfg.period_us.max(1) as f64;
    let hb = |period_ms: u16| -> f64 {
        if period_ms == 0 {
            0.0
        } else {
            frame_bits(1) as f64 * period_us / (period_ms as f64 * 1000.0)
        }
    };
    buses
        .iter()
        .enumerate()
        .map(|(b, bus)| {
            let drives = joints.iter().filter(|j| j.bus == b).count() as u32;
            let has_imu = imu.is_some_and(|i| i.bus == b);
            let imu_bits = if has_imu {
                frame_bits(8) + 2 * frame_bits(6)
            } else {
                0
            };
            let reserve = frame_bits(8);
            let heartbeats =
                hb(cfg.master_heartbeat_ms) + drives as f64 * hb(cfg.heartbeat_producer_ms);
            let sync = frame_bits(0);
            let bits =
                sync + drives * (rx_bits + tx_bits) + imu_bits + reserve + heartbeats.ceil() as u32;
            let per_us = bus.bitrate as f64 * 1e-6;
            BusLoad {
                name: bus.name.clone(),
                interface: bus.interface.clone(),
                bitrate: bus.bitrate,
                drives: drives as usize,
                imu: has_imu,
                frames: 1 + drives * per_drive_frames + if has_imu { 3 } else { 0 },
                bits,
                bits_after_sync: sync + drives * tx_bits + imu_bits + reserve,
                capacity: (period_us * per_us).floor() as u32,
                deadline_capacity: (cfg.gather_deadline_us as f64 * per_us).floor() as u32,
            }
        })
        .collect()
}

/// Checks that every bus fits: worst-case bits per cycle within `max_bus_load` of the period
/// and SYNC→last TxPDO within the gather deadline. The error names the bus and the figures.
pub fn check(
    cfg: &CanConfig,
    joints: &[ResolvedJoint],
    imu: Option<&ResolvedImu>,
) -> Result<Vec<BusLoad>, String> {
    let loads = bus_loads(cfg, joints, imu);
    for l in &loads {
        let limit = (cfg.max_bus_load * l.capacity as f64).floor() as u32;
        if l.bits > limit {
            return Err(format!(
                "{}: does not fit the {} µs period (limit {} bits = {:.0} % of the period, \
                 `max_bus_load`); split the drives over more buses or map fewer PDOs",
                l.describe(cfg.period_us),
                cfg.period_us,
                limit,
                100.0 * cfg.max_bus_load
            ));
        }
        if l.bits_after_sync > l.deadline_capacity {
            return Err(format!(
                "{}: the TxPDOs do not fit the {} µs gather deadline (`gather_deadline_us`); \
                 split the drives over more buses",
                l.describe(cfg.period_us),
                cfg.gather_deadline_us
            ));
        }
    }
    Ok(loads)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> Vec<crate::mapping::ModelJoint> {
        chiron_hal::robot::joints_from_urdf_str(chiron_hal::defaults::DEFAULT_URDF, "built-in")
            .unwrap()
            .iter()
            .map(crate::mapping::ModelJoint::from)
            .collect()
    }

    #[test]
    fn the_shipped_centauro_mapping_fits_every_bus() {
        let cfg = CanConfig::builtin();
        let joints = cfg.resolve(Some(&model()), "builtin").unwrap();
        let imu = cfg.resolve_imu("builtin").unwrap();
        assert!(imu.is_some());
        let loads = check(&cfg, &joints, imu.as_ref()).unwrap();
        assert_eq!(loads.len(), 10);
        assert_eq!(loads.iter().map(|l| l.drives).sum::<usize>(), 37);
        for l in &loads {
            eprintln!("{}", l.describe(cfg.period_us));
            assert!(l.load() <= 0.9, "{}", l.describe(cfg.period_us));
        }
        let leg = loads.iter().find(|l| l.name == "leg1").unwrap();
        // 55 SYNC + 4 x (95 + 135 + 125) + 135 reserve + ceil(6.5 + 4 x 1.3) heartbeats
        assert_eq!(leg.bits, 55 + 4 * 355 + 135 + 12);
        assert_eq!(leg.frames, 1 + 4 * 3);
    }

    #[test]
    fn all_37_drives_on_one_bus_are_refused_with_the_figures() {
        let mut cfg = CanConfig::builtin();
        cfg.bus = cfg.buses[0].interface.clone();
        cfg.buses.clear();
        for j in cfg.joints.iter_mut() {
            j.bus = None;
        }
        cfg.imu.as_mut().unwrap().bus = None;
        let joints = cfg.resolve(Some(&model()), "one-bus").unwrap();
        let imu = cfg.resolve_imu("one-bus").unwrap();
        let e = check(&cfg, &joints, imu.as_ref()).unwrap_err();
        eprintln!("{e}");
        // 55 + 37 x 355 + 365 (IMU) + 135 + ceil(6.5 + 37 x 1.3 = 54.6) = 13745 bits
        assert!(e.contains("bus `bus0`"), "{e}");
        assert!(e.contains("37 drives + IMU"), "{e}");
        assert!(e.contains("13745 bits per 2000 µs cycle"), "{e}");
        assert!(e.contains("of the 2000 bits"), "{e}");
        assert!(e.contains("does not fit"), "{e}");
        // the same drives in position mode (8-byte RxPDO) need even more
        cfg.mode = crate::mapping::OperationMode::Position;
        let l = &bus_loads(&cfg, &joints, imu.as_ref())[0];
        assert_eq!(l.bits, 13745 + 37 * (135 - 95));
    }

    #[test]
    fn a_bus_within_the_period_but_not_the_gather_deadline_is_refused() {
        let mut cfg = CanConfig::builtin();
        cfg.gather_deadline_us = 800;
        let joints = cfg.resolve(Some(&model()), "builtin").unwrap();
        let e = check(&cfg, &joints, None).unwrap_err();
        assert!(e.contains("gather deadline") && e.contains("800 µs"), "{e}");
    }

    #[test]
    fn worst_case_frame_lengths_match_the_literature() {
        assert_eq!(frame_bits(0), 55);
        assert_eq!(frame_bits(1), 65);
        assert_eq!(frame_bits(8), 135);
        assert_eq!(frame_bits(4), 95);
        assert_eq!(frame_bits(7), 125);
    }
}
