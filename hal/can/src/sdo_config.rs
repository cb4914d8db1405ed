//! The SDO writes that configure one drive at start, each drive-side watchdog read back:
//! mode of operation (0x6060); heartbeat producer time (0x1017); heartbeat consumer entry for
//! the master (0x1016:1, node id << 16 | consumer time ms); communication cycle period and
//! synchronous window (0x1006, 0x1007, µs); abort connection option (0x6007) and quick stop
//! option (0x605A); then the mapping and synchronous transmission type of the PDOs of the
//! operation mode (see [`layout`]). A PDO is disabled (COB-ID bit 31) while its mapping is
//! rewritten, then enabled again (CiA 301 §7.5.2.35); a PDO the mode does not use stays
//! disabled, so it takes no bus time.

/// One expedited SDO download, optionally read back (upload) and compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SdoWrite {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// Value.
    pub value: u32,
    /// Bytes, 1..=4.
    pub size: u8,
    /// Upload the object after the download and require the same value.
    pub read_back: bool,
}

/// Mode of operation object.
pub const OD_MODE: u16 = 0x6060;
/// Mode of operation display object.
pub const OD_MODE_DISPLAY: u16 = 0x6061;
/// Producer heartbeat time object, ms.
pub const OD_HEARTBEAT: u16 = 0x1017;
/// Consumer heartbeat time array: sub n = node id << 16 | time ms.
pub const OD_HEARTBEAT_CONSUMER: u16 = 0x1016;
/// Communication cycle period, µs.
pub const OD_CYCLE_PERIOD: u16 = 0x1006;
/// Synchronous window length, µs.
pub const OD_SYNC_WINDOW: u16 = 0x1007;
/// Abort connection option code (CiA 402).
pub const OD_ABORT_CONNECTION: u16 = 0x6007;
/// Quick stop option code (CiA 402).
pub const OD_QUICK_STOP_OPTION: u16 = 0x605A;
/// Statusword object.
pub const OD_STATUSWORD: u16 = 0x6041;
/// Error code object.
pub const OD_ERROR_CODE: u16 = 0x603F;

/// COB-ID bit 31: PDO not valid (disabled).
pub const PDO_DISABLED: u32 = 1 << 31;

/// RxPDO1 mapping in torque and velocity mode: controlword, target torque (4 bytes).
pub const RPDO1_MAP_SHORT: [u32; 2] = [0x6040_0010, 0x6071_0010];
/// RxPDO1 mapping in position mode: controlword, target torque (as offset), target position.
pub const RPDO1_MAP: [u32; 3] = [0x6040_0010, 0x6071_0010, 0x607A_0020];
/// RxPDO2 mapping (velocity mode only): target velocity.
pub const RPDO2_MAP: [u32; 1] = [0x60FF_0020];
/// TxPDO1 mapping: statusword, position actual, torque actual.
pub const TPDO1_MAP: [u32; 3] = [0x6041_0010, 0x6064_0020, 0x6077_0010];
/// TxPDO2 mapping: velocity actual, error code, mode display.
pub const TPDO2_MAP: [u32; 3] = [0x606C_0020, 0x603F_0010, 0x6061_0008];

/// One PDO of a layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoDef {
    /// Communication parameter object (0x14xx / 0x18xx).
    pub comm: u16,
    /// Mapping object (0x16xx / 0x1Axx).
    pub map: u16,
    /// COB-ID base (+ node id).
    pub base: u16,
    /// Mapped objects (index << 16 | sub << 8 | bits); empty: the PDO stays disabled.
    pub entries: &'static [u32],
}

impl PdoDef {
    /// Data bytes of the PDO.
    pub fn bytes(&self) -> u8 {
        (self.entries.iter().map(|e| e & 0xFF).sum::<u32>() / 8) as u8
    }
}

/// The four PDOs (RxPDO1, RxPDO2, TxPDO1, TxPDO2) of mode `mode` (10 torque, 8 position,
/// 9 velocity); a PDO with no entries is not used in that mode.
pub fn layout(mode: i8) -> [PdoDef; 4] {
    let rpdo1: &'static [u32] = if mode == 8 {
        &RPDO1_MAP
    } else {
        &RPDO1_MAP_SHORT
    };
    let rpdo2: &'static [u32] = if mode == 9 { &RPDO2_MAP } else { &[] };
    [
        PdoDef {
            comm: 0x1400,
            map: 0x1600,
            base: crate::codec::COB_RPDO1,
            entries: rpdo1,
        },
        PdoDef {
            comm: 0x1401,
            map: 0x1601,
            base: crate::codec::COB_RPDO2,
            entries: rpdo2,
        },
        PdoDef {
            comm: 0x1800,
            map: 0x1A00,
            base: crate::codec::COB_TPDO1,
            entries: &TPDO1_MAP,
        },
        PdoDef {
            comm: 0x1801,
            map: 0x1A01,
            base: crate::codec::COB_TPDO2,
            entries: &TPDO2_MAP,
        },
    ]
}

/// The drive-side watchdog settings written at start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watchdogs {
    /// The drive's heartbeat producer time (0x1017), ms.
    pub heartbeat_ms: u16,
    /// Node id of the master, whose heartbeat the drive consumes.
    pub master_node: u8,
    /// Consumer time for the master's heartbeat (0x1016:1), ms; 0 = off.
    pub consumer_ms: u16,
    /// Communication cycle period (0x1006), µs.
    pub cycle_period_us: u32,
    /// Synchronous window (0x1007), µs.
    pub sync_window_us: u32,
    /// Abort connection option code (0x6007).
    pub abort_connection: i16,
    /// Quick stop option code (0x605A).
    pub quick_stop: i16,
}

/// Most writes [`configuration`] produces.
pub const MAX_WRITES: usize = 40;

/// The configuration writes for drive `node`, in order, into `out`; returns how many.
pub fn configuration(node: u8, mode: i8, w: &Watchdogs, out: &mut [SdoWrite; MAX_WRITES]) -> usize {
    let mut n = 0;
    let mut push = |index: u16, sub: u8, value: u32, size: u8, read_back: bool| {
        out[n] = SdoWrite {
            index,
            sub,
            value,
            size,
            read_back,
        };
        n += 1;
    };
    push(OD_MODE, 0, mode as u8 as u32, 1, false);
    push(OD_HEARTBEAT, 0, w.heartbeat_ms as u32, 2, true);
    push(
        OD_HEARTBEAT_CONSUMER,
        1,
        if w.consumer_ms > 0 {
            (w.master_node as u32) << 16 | w.consumer_ms as u32
        } else {
            0
        },
        4,
        true,
    );
    push(OD_CYCLE_PERIOD, 0, w.cycle_period_us, 4, true);
    push(OD_SYNC_WINDOW, 0, w.sync_window_us, 4, true);
    push(OD_QUICK_STOP_OPTION, 0, w.quick_stop as u16 as u32, 2, true);
    push(
        OD_ABORT_CONNECTION,
        0,
        w.abort_connection as u16 as u32,
        2,
        true,
    );
    for p in layout(mode) {
        let cob = (p.base + node as u16) as u32;
        push(p.comm, 1, cob | PDO_DISABLED, 4, false);
        if p.entries.is_empty() {
            continue;
        }
        push(p.map, 0, 0, 1, false);
        for (i, e) in p.entries.iter().enumerate() {
            push(p.map, i as u8 + 1, *e, 4, false);
        }
        push(p.map, 0, p.entries.len() as u32, 1, false);
        push(p.comm, 2, 1, 1, false); // transmission type 1: synchronous, every SYNC
        push(p.comm, 1, cob, 4, false);
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: Watchdogs = Watchdogs {
        heartbeat_ms: 100,
        master_node: 127,
        consumer_ms: 60,
        cycle_period_us: 2000,
        sync_window_us: 1500,
        abort_connection: 3,
        quick_stop: 2,
    };

    #[test]
    fn watchdogs_are_written_and_read_back_before_the_pdos() {
        let mut w = [SdoWrite {
            index: 0,
            sub: 0,
            value: 0,
            size: 0,
            read_back: false,
        }; MAX_WRITES];
        let n = configuration(5, 10, &W, &mut w);
        let w = &w[..n];
        assert_eq!((w[0].index, w[0].value, w[0].size), (0x6060, 10, 1));
        let find = |i: u16, s: u8| *w.iter().find(|x| x.index == i && x.sub == s).unwrap();
        assert_eq!(find(0x1016, 1).value, 0x007F_003C);
        assert_eq!(find(0x1006, 0).value, 2000);
        assert_eq!(find(0x1007, 0).value, 1500);
        assert_eq!((find(0x6007, 0).value, find(0x6007, 0).size), (3, 2));
        assert_eq!(find(0x605A, 0).value, 2);
        assert_eq!(find(0x1017, 0).value, 100);
        for i in [0x1016, 0x1006, 0x1007, 0x6007, 0x605A, 0x1017] {
            assert!(
                w.iter().filter(|x| x.index == i).all(|x| x.read_back),
                "{i:04X}"
            );
        }
        // torque mode: RxPDO1 of 2 entries, RxPDO2 disabled and left so
        // the writes to one PDO's communication and mapping objects
        let pdo = |comm: u16, map: u16| -> Vec<_> {
            w.iter()
                .filter(|x| x.index == comm || x.index == map)
                .collect()
        };
        let r2 = pdo(0x1401, 0x1601);
        assert_eq!(r2.len(), 1);
        assert_eq!(r2[0].value, 0x8000_0305);
        let t1 = pdo(0x1800, 0x1A00);
        assert_eq!(t1.len(), 8);
        assert_eq!(t1[0].value, 0x8000_0185);
        assert_eq!(t1[7].value, 0x185);
        assert_eq!(layout(10)[0].bytes(), 4);
        assert_eq!(layout(8)[0].bytes(), 8);
        assert_eq!(layout(10)[3].bytes(), 7);
    }
}
