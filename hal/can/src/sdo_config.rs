//! The SDO writes that configure one drive at start: mode of operation (0x6060), heartbeat
//! producer time (0x1017), and the mapping and synchronous transmission type of the two RxPDOs
//! and two TxPDOs of [`crate::codec`]. A PDO is disabled (COB-ID bit 31) while its mapping is
//! rewritten, then enabled again (CiA 301 §7.5.2.35).

/// One expedited SDO download.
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
}

/// Mode of operation object.
pub const OD_MODE: u16 = 0x6060;
/// Mode of operation display object.
pub const OD_MODE_DISPLAY: u16 = 0x6061;
/// Producer heartbeat time object, ms.
pub const OD_HEARTBEAT: u16 = 0x1017;
/// Statusword object.
pub const OD_STATUSWORD: u16 = 0x6041;
/// Error code object.
pub const OD_ERROR_CODE: u16 = 0x603F;

/// COB-ID bit 31: PDO not valid (disabled).
pub const PDO_DISABLED: u32 = 1 << 31;

/// RxPDO1 mapping: controlword, target torque, target position (index << 16 | sub << 8 | bits).
pub const RPDO1_MAP: [u32; 3] = [0x6040_0010, 0x6071_0010, 0x607A_0020];
/// RxPDO2 mapping: target velocity.
pub const RPDO2_MAP: [u32; 1] = [0x60FF_0020];
/// TxPDO1 mapping: statusword, position actual, torque actual.
pub const TPDO1_MAP: [u32; 3] = [0x6041_0010, 0x6064_0020, 0x6077_0010];
/// TxPDO2 mapping: velocity actual, error code, mode display.
pub const TPDO2_MAP: [u32; 3] = [0x606C_0020, 0x603F_0010, 0x6061_0008];

/// The PDOs: (communication object, mapping object, COB-ID base, mapping).
pub const PDOS: [(u16, u16, u16, &[u32]); 4] = [
    (0x1400, 0x1600, crate::codec::COB_RPDO1, &RPDO1_MAP),
    (0x1401, 0x1601, crate::codec::COB_RPDO2, &RPDO2_MAP),
    (0x1800, 0x1A00, crate::codec::COB_TPDO1, &TPDO1_MAP),
    (0x1801, 0x1A01, crate::codec::COB_TPDO2, &TPDO2_MAP),
];

/// Most writes [`configuration`] produces.
pub const MAX_WRITES: usize = 40;

/// The configuration writes for drive `node`, in order, into `out`; returns how many.
pub fn configuration(
    node: u8,
    mode: i8,
    heartbeat_ms: u16,
    out: &mut [SdoWrite; MAX_WRITES],
) -> usize {
    let mut n = 0;
    let mut push = |index: u16, sub: u8, value: u32, size: u8| {
        out[n] = SdoWrite {
            index,
            sub,
            value,
            size,
        };
        n += 1;
    };
    push(OD_MODE, 0, mode as u8 as u32, 1);
    push(OD_HEARTBEAT, 0, heartbeat_ms as u32, 2);
    for (comm, map, base, entries) in PDOS {
        let cob = (base + node as u16) as u32;
        push(comm, 1, cob | PDO_DISABLED, 4);
        push(map, 0, 0, 1);
        for (i, e) in entries.iter().enumerate() {
            push(map, i as u8 + 1, *e, 4);
        }
        push(map, 0, entries.len() as u32, 1);
        push(comm, 2, 1, 1); // transmission type 1: synchronous, every SYNC
        push(comm, 1, cob, 4);
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_disables_maps_and_enables_each_pdo() {
        let mut w = [SdoWrite {
            index: 0,
            sub: 0,
            value: 0,
            size: 0,
        }; MAX_WRITES];
        let n = configuration(5, 10, 100, &mut w);
        let w = &w[..n];
        assert_eq!(
            w[0],
            SdoWrite {
                index: 0x6060,
                sub: 0,
                value: 10,
                size: 1
            }
        );
        assert_eq!(
            w[1],
            SdoWrite {
                index: 0x1017,
                sub: 0,
                value: 100,
                size: 2
            }
        );
        // TxPDO1: disable, clear, 3 entries, count, type, enable
        let t1: Vec<_> = w
            .iter()
            .filter(|x| x.index == 0x1800 || x.index == 0x1A00)
            .collect();
        assert_eq!(t1.len(), 8);
        assert_eq!(t1[0].value, 0x8000_0185);
        assert_eq!(t1[7].value, 0x185);
        assert_eq!((t1[5].sub, t1[5].value), (0, 3));
        assert_eq!(n, 2 + 4 * 5 + 3 + 1 + 3 + 3);
    }
}
