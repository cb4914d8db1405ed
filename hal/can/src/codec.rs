//! CANopen (CiA 301) messages of the predefined connection set, and the PDO layout the HAL
//! and the drives agree on (configured by SDO at start, see [`crate::sdo_config`]).
//!
//! COB-IDs (node id `n` = 1..=127):
//!
//! | message | COB-ID | DLC | payload (little endian) |
//! | --- | --- | --- | --- |
//! | NMT | 0x000 | 2 | command, node (0 = all) |
//! | SYNC | 0x080 | 0 (1 accepted: counter) | — |
//! | EMCY | 0x080+n | 8 | error code u16, error register u8, 5 vendor bytes |
//! | TxPDO1 | 0x180+n | 8 | statusword u16 (0x6041), position i32 (0x6064, counts), torque i16 (0x6077, ‰ rated) |
//! | RxPDO1 | 0x200+n | 8 (4) | controlword u16 (0x6040), target torque i16 (0x6071, ‰ rated), target position i32 (0x607A, counts; position mode only, 4 bytes otherwise) |
//! | TxPDO2 | 0x280+n | 7 | velocity i32 (0x606C, counts/s), error code u16 (0x603F), mode display i8 (0x6061) |
//! | RxPDO2 | 0x300+n | 4 | target velocity i32 (0x60FF, counts/s) |
//! | SDO server→client | 0x580+n | 8 | expedited upload/download response or abort |
//! | SDO client→server | 0x600+n | 8 | expedited upload/download request or abort |
//! | heartbeat | 0x700+n | 1 | NMT state |
//!
//! Decoding never panics and never allocates: any identifier, length or content gives either
//! a [`Message`] or a [`DecodeError`].

use crate::frame::CanFrame;

/// COB-ID of NMT commands.
pub const COB_NMT: u16 = 0x000;
/// COB-ID of SYNC (and base of EMCY).
pub const COB_SYNC: u16 = 0x080;
/// Base COB-ID of EMCY (+ node id).
pub const COB_EMCY: u16 = 0x080;
/// Base COB-ID of TxPDO1 (+ node id).
pub const COB_TPDO1: u16 = 0x180;
/// Base COB-ID of RxPDO1 (+ node id).
pub const COB_RPDO1: u16 = 0x200;
/// Base COB-ID of TxPDO2 (+ node id).
pub const COB_TPDO2: u16 = 0x280;
/// Base COB-ID of RxPDO2 (+ node id).
pub const COB_RPDO2: u16 = 0x300;
/// Base COB-ID of SDO responses, server → client (+ node id).
pub const COB_SDO_TX: u16 = 0x580;
/// Base COB-ID of SDO requests, client → server (+ node id).
pub const COB_SDO_RX: u16 = 0x600;
/// Base COB-ID of heartbeats (+ node id).
pub const COB_HEARTBEAT: u16 = 0x700;

/// Largest CANopen node id.
pub const MAX_NODE_ID: u8 = 127;

/// NMT commands (CiA 301 §7.2.8.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtCommand {
    /// Start remote node → operational.
    Start = 0x01,
    /// Stop remote node → stopped.
    Stop = 0x02,
    /// Enter pre-operational.
    PreOperational = 0x80,
    /// Reset node (application and communication).
    ResetNode = 0x81,
    /// Reset communication.
    ResetCommunication = 0x82,
}

impl NmtCommand {
    fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            0x01 => NmtCommand::Start,
            0x02 => NmtCommand::Stop,
            0x80 => NmtCommand::PreOperational,
            0x81 => NmtCommand::ResetNode,
            0x82 => NmtCommand::ResetCommunication,
            _ => return None,
        })
    }
}

/// NMT state a node reports in its heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtState {
    /// Boot-up message (sent once after a reset).
    BootUp = 0x00,
    /// Stopped.
    Stopped = 0x04,
    /// Operational: PDOs are exchanged.
    Operational = 0x05,
    /// Pre-operational: SDO only.
    PreOperational = 0x7F,
}

impl NmtState {
    fn from_u8(v: u8) -> Option<Self> {
        Some(match v & 0x7F {
            0x00 => NmtState::BootUp,
            0x04 => NmtState::Stopped,
            0x05 => NmtState::Operational,
            0x7F => NmtState::PreOperational,
            _ => return None,
        })
    }
}

/// An SDO request from the client (the HAL) to a drive's server. Only expedited transfers
/// (values of 1–4 bytes) are used: every configuration object here fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoRequest {
    /// Expedited download (write) of `size` bytes (1..=4) of `value` to `index:sub`.
    Download {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Value, little endian in the frame; bytes past `size` are zero.
        value: u32,
        /// Number of valid bytes, 1..=4.
        size: u8,
    },
    /// Initiate upload (read) of `index:sub`.
    Upload {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// Abort of a transfer.
    Abort {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Abort code (CiA 301 table 22).
        code: u32,
    },
}

/// An SDO response from a drive's server to the client.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoResponse {
    /// The download to `index:sub` succeeded.
    Downloaded {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// Expedited upload of `size` bytes (1..=4) of `value` from `index:sub`.
    Uploaded {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Value; bytes past `size` are zero.
        value: u32,
        /// Number of valid bytes, 1..=4.
        size: u8,
    },
    /// The server aborted the transfer.
    Abort {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Abort code (CiA 301 table 22).
        code: u32,
    },
}

/// SDO abort code: object does not exist in the object dictionary.
pub const SDO_ABORT_NO_OBJECT: u32 = 0x0602_0000;
/// SDO abort code: invalid value for parameter (download only).
pub const SDO_ABORT_BAD_VALUE: u32 = 0x0609_0030;
/// SDO abort code: object cannot be mapped to the PDO / mapping exceeds PDO length.
pub const SDO_ABORT_BAD_MAPPING: u32 = 0x0604_0042;
/// SDO abort code: command specifier not valid or unknown.
pub const SDO_ABORT_BAD_COMMAND: u32 = 0x0504_0001;

/// One decoded CANopen message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    /// NMT command to `node` (0 = every node).
    Nmt {
        /// The command.
        command: NmtCommand,
        /// Target node, 0 = broadcast.
        node: u8,
    },
    /// SYNC: drives sample their feedback, apply the last RxPDO, and send their TxPDOs.
    Sync,
    /// Emergency message from `node`; `code` 0 means "error reset / no error".
    Emcy {
        /// Producer node.
        node: u8,
        /// Error code (CiA 301 / CiA 402, e.g. 0x2310 over-current).
        code: u16,
        /// Error register (object 0x1001).
        register: u8,
        /// Vendor-specific bytes.
        vendor: [u8; 5],
    },
    /// TxPDO1: the drive's statusword, position and torque sampled at the last SYNC.
    TxPdo1 {
        /// Producer node.
        node: u8,
        /// Statusword (0x6041).
        statusword: u16,
        /// Position actual value (0x6064), encoder counts.
        position: i32,
        /// Torque actual value (0x6077), per mille of rated torque.
        torque: i16,
    },
    /// TxPDO2: velocity, error code and displayed mode of operation.
    TxPdo2 {
        /// Producer node.
        node: u8,
        /// Velocity actual value (0x606C), counts/s.
        velocity: i32,
        /// Error code (0x603F), 0 when no error.
        error_code: u16,
        /// Modes of operation display (0x6061).
        mode_display: i8,
    },
    /// RxPDO1: controlword and targets, applied at the next SYNC.
    RxPdo1 {
        /// Consumer node.
        node: u8,
        /// Controlword (0x6040).
        controlword: u16,
        /// Target torque (0x6071), per mille of rated torque.
        target_torque: i16,
        /// Target position (0x607A), counts.
        target_position: i32,
    },
    /// RxPDO2: velocity target, applied at the next SYNC.
    RxPdo2 {
        /// Consumer node.
        node: u8,
        /// Target velocity (0x60FF), counts/s.
        target_velocity: i32,
    },
    /// SDO request to `node`.
    SdoRequest {
        /// Server node.
        node: u8,
        /// The request.
        request: SdoRequest,
    },
    /// SDO response from `node`.
    SdoResponse {
        /// Server node.
        node: u8,
        /// The response.
        response: SdoResponse,
    },
    /// Heartbeat of `node`.
    Heartbeat {
        /// Producer node.
        node: u8,
        /// Its NMT state.
        state: NmtState,
    },
}

/// Why a frame could not be decoded. Every variant is counted as a malformed frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The COB-ID belongs to no message of the connection set used here.
    #[error("unknown COB-ID 0x{0:03X}")]
    UnknownCobId(u16),
    /// The data length does not match the message type.
    #[error("COB-ID 0x{id:03X}: wrong length {len}")]
    BadLength {
        /// COB-ID.
        id: u16,
        /// Received DLC.
        len: u8,
    },
    /// A field holds a value the protocol does not define (e.g. an NMT command byte).
    #[error("COB-ID 0x{id:03X}: invalid content ({what})")]
    BadContent {
        /// COB-ID.
        id: u16,
        /// What was wrong.
        what: &'static str,
    },
}

fn u16_at(d: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([d[i], d[i + 1]])
}
fn u32_at(d: &[u8], i: usize) -> u32 {
    u32::from_le_bytes([d[i], d[i + 1], d[i + 2], d[i + 3]])
}

fn expect_len(frame: &CanFrame, len: u8) -> Result<&[u8], DecodeError> {
    if frame.len == len {
        Ok(frame.payload())
    } else {
        Err(DecodeError::BadLength {
            id: frame.id,
            len: frame.len,
        })
    }
}

/// Size (1..=4) from the `n` bits (number of unused bytes) of an expedited SDO command byte.
fn expedited_size(cmd: u8) -> u8 {
    4 - ((cmd >> 2) & 0x3)
}

fn masked(value: u32, size: u8) -> u32 {
    if size >= 4 {
        value
    } else {
        value & ((1u32 << (8 * size as u32)) - 1)
    }
}

/// Decodes one frame. Never panics, for any id, length and data.
pub fn decode(frame: &CanFrame) -> Result<Message, DecodeError> {
    let id = frame.id;
    if frame.len > 8 {
        return Err(DecodeError::BadLength { id, len: frame.len });
    }
    let base = id & 0x780;
    let node = (id & 0x7F) as u8;
    match (base, node) {
        (COB_NMT, 0) => {
            let d = expect_len(frame, 2)?;
            let command = NmtCommand::from_u8(d[0]).ok_or(DecodeError::BadContent {
                id,
                what: "NMT command",
            })?;
            if d[1] > MAX_NODE_ID {
                return Err(DecodeError::BadContent {
                    id,
                    what: "NMT node id",
                });
            }
            Ok(Message::Nmt {
                command,
                node: d[1],
            })
        }
        (0x080, 0) => {
            if frame.len <= 1 {
                Ok(Message::Sync)
            } else {
                Err(DecodeError::BadLength { id, len: frame.len })
            }
        }
        (_, 0) => Err(DecodeError::UnknownCobId(id)),
        (0x080, _) => {
            let d = expect_len(frame, 8)?;
            let mut vendor = [0u8; 5];
            vendor.copy_from_slice(&d[3..8]);
            Ok(Message::Emcy {
                node,
                code: u16_at(d, 0),
                register: d[2],
                vendor,
            })
        }
        (COB_TPDO1, _) => {
            let d = expect_len(frame, 8)?;
            Ok(Message::TxPdo1 {
                node,
                statusword: u16_at(d, 0),
                position: u32_at(d, 2) as i32,
                torque: u16_at(d, 6) as i16,
            })
        }
        (COB_RPDO1, _) => {
            // 8 bytes (position mode) or 4 (torque / velocity mode: no target position)
            let d = if frame.len == 4 {
                frame.payload()
            } else {
                expect_len(frame, 8)?
            };
            Ok(Message::RxPdo1 {
                node,
                controlword: u16_at(d, 0),
                target_torque: u16_at(d, 2) as i16,
                target_position: if d.len() == 8 { u32_at(d, 4) as i32 } else { 0 },
            })
        }
        (COB_TPDO2, _) => {
            let d = expect_len(frame, 7)?;
            Ok(Message::TxPdo2 {
                node,
                velocity: u32_at(d, 0) as i32,
                error_code: u16_at(d, 4),
                mode_display: d[6] as i8,
            })
        }
        (COB_RPDO2, _) => {
            let d = expect_len(frame, 4)?;
            Ok(Message::RxPdo2 {
                node,
                target_velocity: u32_at(d, 0) as i32,
            })
        }
        (COB_SDO_TX, _) => Ok(Message::SdoResponse {
            node,
            response: SdoResponse::decode(expect_len(frame, 8)?, id)?,
        }),
        (COB_SDO_RX, _) => Ok(Message::SdoRequest {
            node,
            request: SdoRequest::decode(expect_len(frame, 8)?, id)?,
        }),
        (COB_HEARTBEAT, _) => {
            let d = expect_len(frame, 1)?;
            let state = NmtState::from_u8(d[0]).ok_or(DecodeError::BadContent {
                id,
                what: "heartbeat state",
            })?;
            Ok(Message::Heartbeat { node, state })
        }
        _ => Err(DecodeError::UnknownCobId(id)),
    }
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    let mut f = CanFrame {
        id: id & 0x7FF,
        len: data.len().min(8) as u8,
        data: [0; 8],
    };
    let n = data.len().min(8);
    f.data[..n].copy_from_slice(&data[..n]);
    f
}

/// The frame `id` whose data are `fields` back to back (little-endian fields, at most 8 bytes
/// in all: the layouts of the module table).
fn frame_of(id: u16, fields: &[&[u8]]) -> CanFrame {
    let mut data = [0u8; 8];
    let mut n = 0;
    for f in fields {
        data[n..n + f.len()].copy_from_slice(f);
        n += f.len();
    }
    frame(id, &data[..n])
}

fn node_id(base: u16, node: u8) -> u16 {
    base + (node & 0x7F) as u16
}

fn sdo_bytes(cmd: u8, index: u16, sub: u8, value: u32) -> [u8; 8] {
    let i = index.to_le_bytes();
    let v = value.to_le_bytes();
    [cmd, i[0], i[1], sub, v[0], v[1], v[2], v[3]]
}

fn size_bits(size: u8) -> u8 {
    let size = size.clamp(1, 4);
    (4 - size) << 2
}

/// The expedited SDO codec of `$ty`, whose variants `$no_data { index, sub }`,
/// `$data { index, sub, value, size }` and `Abort { index, sub, code }` travel as command
/// bytes `$no_data_cmd`, `$data_cmd` with the size bits, and 0x80. Requests and responses
/// share this frame layout (CiA 301 §7.2.4.3) and differ only in those bytes and names.
macro_rules! expedited_sdo {
    ($ty:ident, $no_data:ident = $no_data_cmd:literal, $data:ident = $data_cmd:literal, $what:literal) => {
        impl $ty {
            /// Decodes the 8 data bytes `d` of a frame with COB-ID `id` (named in errors).
            fn decode(d: &[u8], id: u16) -> Result<Self, DecodeError> {
                let (cmd, index, sub, value) = (d[0], u16_at(d, 1), d[3], u32_at(d, 4));
                Ok(match cmd {
                    $no_data_cmd => $ty::$no_data { index, sub },
                    0x80 => $ty::Abort {
                        index,
                        sub,
                        code: value,
                    },
                    c if c & 0xE3 == $data_cmd => {
                        let size = expedited_size(c);
                        let value = masked(value, size);
                        $ty::$data {
                            index,
                            sub,
                            value,
                            size,
                        }
                    }
                    _ => return Err(DecodeError::BadContent { id, what: $what }),
                })
            }

            /// The 8 data bytes of the frame; sizes are clamped to 1..=4.
            fn payload(self) -> [u8; 8] {
                match self {
                    $ty::$no_data { index, sub } => sdo_bytes($no_data_cmd, index, sub, 0),
                    $ty::$data {
                        index,
                        sub,
                        value,
                        size,
                    } => {
                        let value = masked(value, size.clamp(1, 4));
                        sdo_bytes($data_cmd | size_bits(size), index, sub, value)
                    }
                    $ty::Abort { index, sub, code } => sdo_bytes(0x80, index, sub, code),
                }
            }
        }
    };
}

expedited_sdo!(
    SdoRequest,
    Upload = 0x40,
    Download = 0x23,
    "SDO request command (only expedited)"
);
expedited_sdo!(
    SdoResponse,
    Downloaded = 0x60,
    Uploaded = 0x43,
    "SDO response command (only expedited)"
);

impl Message {
    /// Encodes the message as a frame. Node ids are taken modulo 128 (callers pass validated
    /// ids 1..=127); SDO sizes are clamped to 1..=4.
    pub fn encode(&self) -> CanFrame {
        match *self {
            Message::Nmt { command, node } => frame(COB_NMT, &[command as u8, node & 0x7F]),
            Message::Sync => frame(COB_SYNC, &[]),
            Message::Emcy {
                node,
                code,
                register,
                vendor,
            } => frame_of(
                node_id(COB_EMCY, node),
                &[&code.to_le_bytes(), &[register], &vendor],
            ),
            Message::TxPdo1 {
                node,
                statusword,
                position,
                torque,
            } => frame_of(
                node_id(COB_TPDO1, node),
                &[
                    &statusword.to_le_bytes(),
                    &position.to_le_bytes(),
                    &torque.to_le_bytes(),
                ],
            ),
            Message::RxPdo1 {
                node,
                controlword,
                target_torque,
                target_position,
            } => frame_of(
                node_id(COB_RPDO1, node),
                &[
                    &controlword.to_le_bytes(),
                    &target_torque.to_le_bytes(),
                    &target_position.to_le_bytes(),
                ],
            ),
            Message::TxPdo2 {
                node,
                velocity,
                error_code,
                mode_display,
            } => frame_of(
                node_id(COB_TPDO2, node),
                &[
                    &velocity.to_le_bytes(),
                    &error_code.to_le_bytes(),
                    &[mode_display as u8],
                ],
            ),
            Message::RxPdo2 {
                node,
                target_velocity,
            } => frame(node_id(COB_RPDO2, node), &target_velocity.to_le_bytes()),
            Message::SdoRequest { node, request } => {
                frame(node_id(COB_SDO_RX, node), &request.payload())
            }
            Message::SdoResponse { node, response } => {
                frame(node_id(COB_SDO_TX, node), &response.payload())
            }
            Message::Heartbeat { node, state } => {
                frame(node_id(COB_HEARTBEAT, node), &[state as u8])
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip(m: Message) -> CanFrame {
        let f = m.encode();
        assert_eq!(decode(&f), Ok(m), "frame {f:?}");
        f
    }

    #[test]
    fn nmt_frames() {
        let f = round_trip(Message::Nmt {
            command: NmtCommand::Start,
            node: 5,
        });
        assert_eq!((f.id, f.payload()), (0x000, &[0x01, 5][..]));
        let f = round_trip(Message::Nmt {
            command: NmtCommand::PreOperational,
            node: 0,
        });
        assert_eq!(f.payload(), &[0x80, 0]);
        for c in [
            NmtCommand::Stop,
            NmtCommand::ResetNode,
            NmtCommand::ResetCommunication,
        ] {
            round_trip(Message::Nmt {
                command: c,
                node: 127,
            });
        }
        assert!(matches!(
            decode(&CanFrame::new(0, &[0x03, 1]).unwrap()),
            Err(DecodeError::BadContent { .. })
        ));
        assert!(matches!(
            decode(&CanFrame::new(0, &[0x01, 200]).unwrap()),
            Err(DecodeError::BadContent { .. })
        ));
        assert!(matches!(
            decode(&CanFrame::new(0, &[0x01]).unwrap()),
            Err(DecodeError::BadLength { .. })
        ));
    }

    #[test]
    fn sync_frame() {
        let f = round_trip(Message::Sync);
        assert_eq!((f.id, f.len), (0x080, 0));
        assert_eq!(
            decode(&CanFrame::new(0x80, &[7]).unwrap()),
            Ok(Message::Sync)
        );
        assert!(decode(&CanFrame::new(0x80, &[7, 8]).unwrap()).is_err());
    }

    #[test]
    fn emcy_frame() {
        let f = round_trip(Message::Emcy {
            node: 3,
            code: 0x2310,
            register: 0x03,
            vendor: [1, 2, 3, 4, 5],
        });
        assert_eq!(f.id, 0x083);
        assert_eq!(f.payload(), &[0x10, 0x23, 0x03, 1, 2, 3, 4, 5]);
    }

    #[test]
    fn pdo_frames_have_the_documented_layout() {
        let f = round_trip(Message::TxPdo1 {
            node: 1,
            statusword: 0x0627,
            position: -2,
            torque: -300,
        });
        assert_eq!(f.id, 0x181);
        assert_eq!(
            f.payload(),
            &[0x27, 0x06, 0xFE, 0xFF, 0xFF, 0xFF, 0xD4, 0xFE]
        );
        let f = round_trip(Message::RxPdo1 {
            node: 0x10,
            controlword: 0x000F,
            target_torque: 1000,
            target_position: 0x01020304,
        });
        assert_eq!(f.id, 0x210);
        assert_eq!(f.payload(), &[0x0F, 0x00, 0xE8, 0x03, 4, 3, 2, 1]);
        let f = round_trip(Message::TxPdo2 {
            node: 127,
            velocity: 100_000,
            error_code: 0x8700,
            mode_display: 10,
        });
        assert_eq!((f.id, f.len), (0x2FF, 7));
        let f = round_trip(Message::RxPdo2 {
            node: 2,
            target_velocity: -5,
        });
        assert_eq!((f.id, f.len), (0x302, 4));
        // wrong DLC on each PDO is rejected
        for id in [0x181u16, 0x201, 0x281, 0x301] {
            let bad = CanFrame::new(id, &[0; 3]).unwrap();
            assert!(
                matches!(decode(&bad), Err(DecodeError::BadLength { .. })),
                "id {id:#x}"
            );
        }
    }

    #[test]
    fn sdo_expedited_download_and_upload() {
        for (size, cmd) in [(1u8, 0x2F), (2, 0x2B), (3, 0x27), (4, 0x23)] {
            let value = 0xA1B2C3D4u32
                & if size == 4 {
                    u32::MAX
                } else {
                    (1 << (8 * size)) - 1
                };
            let f = round_trip(Message::SdoRequest {
                node: 7,
                request: SdoRequest::Download {
                    index: 0x6060,
                    sub: 0,
                    value,
                    size,
                },
            });
            assert_eq!(
                (f.id, f.data[0], f.data[1], f.data[2], f.data[3]),
                (0x607, cmd, 0x60, 0x60, 0)
            );
            let f = round_trip(Message::SdoResponse {
                node: 7,
                response: SdoResponse::Uploaded {
                    index: 0x1017,
                    sub: 0,
                    value,
                    size,
                },
            });
            assert_eq!((f.id, f.data[0]), (0x587, cmd + 0x20));
        }
        let f = round_trip(Message::SdoRequest {
            node: 7,
            request: SdoRequest::Upload {
                index: 0x6041,
                sub: 0,
            },
        });
        assert_eq!(f.data[0], 0x40);
        let f = round_trip(Message::SdoResponse {
            node: 7,
            response: SdoResponse::Downloaded {
                index: 0x6060,
                sub: 0,
            },
        });
        assert_eq!(f.data[0], 0x60);
        round_trip(Message::SdoResponse {
            node: 7,
            response: SdoResponse::Abort {
                index: 0x1234,
                sub: 1,
                code: SDO_ABORT_NO_OBJECT,
            },
        });
        round_trip(Message::SdoRequest {
            node: 7,
            request: SdoRequest::Abort {
                index: 0x1234,
                sub: 1,
                code: SDO_ABORT_BAD_COMMAND,
            },
        });
        // a segmented-transfer initiate is not supported and says so
        let seg = CanFrame::new(0x607, &[0x21, 0, 0x10, 0, 0, 0, 0, 0]).unwrap();
        assert!(matches!(decode(&seg), Err(DecodeError::BadContent { .. })));
    }

    #[test]
    fn heartbeat_frames() {
        for s in [
            NmtState::BootUp,
            NmtState::Stopped,
            NmtState::Operational,
            NmtState::PreOperational,
        ] {
            let f = round_trip(Message::Heartbeat { node: 9, state: s });
            assert_eq!((f.id, f.len), (0x709, 1));
        }
        // toggle bit ignored
        assert_eq!(
            decode(&CanFrame::new(0x709, &[0x85]).unwrap()),
            Ok(Message::Heartbeat {
                node: 9,
                state: NmtState::Operational
            })
        );
        assert!(decode(&CanFrame::new(0x709, &[0x33]).unwrap()).is_err());
    }

    #[test]
    fn unknown_cob_ids_are_rejected() {
        for id in [
            0x001u16, 0x100, 0x180, 0x381, 0x401, 0x481, 0x501, 0x681, 0x781, 0x7FF,
        ] {
            assert_eq!(
                decode(&CanFrame::new(id, &[0; 8]).unwrap()),
                Err(DecodeError::UnknownCobId(id)),
                "id {id:#x}"
            );
        }
    }
}
