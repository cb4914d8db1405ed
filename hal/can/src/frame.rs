//! The classic CAN 2.0A data frame every transport carries (11-bit identifier, 0–8 data bytes).
//!
//! CANopen as used here needs only standard (11-bit) data frames; extended, remote and error
//! frames arriving from a transport are counted as malformed or as bus errors by the
//! transport and never reach the codec.

/// Largest 11-bit identifier.
pub const MAX_STD_ID: u16 = 0x7FF;

/// One classic CAN data frame: 11-bit identifier (the CANopen COB-ID) and up to 8 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CanFrame {
    /// 11-bit identifier (0..=0x7FF).
    pub id: u16,
    /// Data length code, 0..=8.
    pub len: u8,
    /// Payload; bytes past `len` are zero.
    pub data: [u8; 8],
}

impl CanFrame {
    /// Builds a frame; `None` when `id` exceeds 11 bits or `data` is longer than 8 bytes.
    pub fn new(id: u16, data: &[u8]) -> Option<Self> {
        if id > MAX_STD_ID || data.len() > 8 {
            return None;
        }
        let mut frame = CanFrame {
            id,
            len: data.len() as u8,
            data: [0; 8],
        };
        frame.data[..data.len()].copy_from_slice(data);
        Some(frame)
    }

    /// The valid payload bytes.
    pub fn payload(&self) -> &[u8] {
        &self.data[..(self.len as usize).min(8)]
    }
}
