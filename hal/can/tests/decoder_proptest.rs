//! The decoders never panic, whatever arrives: arbitrary frames into the CANopen codec and
//! arbitrary bytes into the UDP datagram decoder.

use chiron_can_hal::codec::decode;
use chiron_can_hal::frame::CanFrame;
use chiron_can_hal::transport::{
    DATAGRAM_HEADER, FRAME_RECORD, MAX_DATAGRAM, MAX_FRAMES_PER_DATAGRAM, decode_datagram,
    encode_datagram,
};
use proptest::prelude::*;

const FLAG_EFF: u32 = 1 << 31;
const FLAG_RTR: u32 = 1 << 30;
const FLAG_ERR: u32 = 1 << 29;

/// One 16-byte frame record of the UDP bus (id u32 LE, length, 3 pad bytes, 8 data bytes), its
/// identifier and length drawn so that every class of record occurs often.
fn record() -> impl Strategy<Value = [u8; FRAME_RECORD]> {
    let id = prop_oneof![
        4 => 0u32..=0x7FF,
        1 => (0u32..=0x7FF).prop_map(|i| i | FLAG_ERR),
        1 => (0u32..=0x7FF).prop_map(|i| i | FLAG_EFF),
        1 => (0u32..=0x7FF).prop_map(|i| i | FLAG_RTR),
        1 => 0x800u32..0x2000_0000,
        1 => any::<u32>(),
    ];
    let len = prop_oneof![4 => 0u8..=8, 1 => any::<u8>()];
    (id, len, any::<[u8; 3]>(), any::<[u8; 8]>()).prop_map(|(id, len, pad, data)| {
        let mut r = [0u8; FRAME_RECORD];
        r[..4].copy_from_slice(&id.to_le_bytes());
        r[4] = len;
        r[5..8].copy_from_slice(&pad);
        r[8..].copy_from_slice(&data);
        r
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20_000, ..ProptestConfig::default() })]

    #[test]
    fn codec_never_panics_and_decoded_messages_re_encode(id in 0u16..=0xFFFF, len in 0u8..=255, data in any::<[u8; 8]>()) {
        let f = CanFrame { id, len, data };
        if let Ok(m) = decode(&f) {
            // a decoded message encodes to a frame that decodes to the same message
            prop_assert_eq!(decode(&m.encode()), Ok(m));
        }
    }

    #[test]
    fn datagram_decoder_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..1200)) {
        let mut out = [CanFrame::default(); MAX_FRAMES_PER_DATAGRAM];
        let s = decode_datagram(&bytes, &mut out);
        prop_assert!(s.frames <= MAX_FRAMES_PER_DATAGRAM);
        for f in &out[..s.frames] {
            prop_assert!(f.len <= 8 && f.id <= 0x7FF);
            let _ = decode(f);
        }
    }

    /// A datagram of exactly `n` records (the length matches its header, so every case reaches
    /// the record decoder), each record's identifier drawn from valid standard ids, ids with the
    /// error / extended / remote flags, and arbitrary words, its length from 0..=8 and arbitrary
    /// bytes: every record is classified as the wire format says (error flag: a bus error;
    /// extended, remote, id above 11 bits or length above 8: malformed; else the frame, carried
    /// in order with its id, length and payload and zeros past the payload).
    #[test]
    fn datagram_with_valid_header_and_random_records_never_panics(records in proptest::collection::vec(record(), 1..=MAX_FRAMES_PER_DATAGRAM)) {
        let n = records.len();
        let mut bytes = b"CCAN".to_vec();
        bytes.extend_from_slice(&[1, n as u8, 0, 0]);
        for r in &records {
            bytes.extend_from_slice(r);
        }
        prop_assert_eq!(bytes.len(), DATAGRAM_HEADER + n * FRAME_RECORD);
        let mut out = [CanFrame::default(); MAX_FRAMES_PER_DATAGRAM];
        let s = decode_datagram(&bytes, &mut out);
        let (mut frames, mut malformed, mut bus_errors) = (Vec::new(), 0u64, 0u64);
        for r in &records {
            let raw = u32::from_le_bytes([r[0], r[1], r[2], r[3]]);
            let len = r[4];
            if raw & FLAG_ERR != 0 {
                bus_errors += 1;
            } else if raw & (FLAG_EFF | FLAG_RTR) != 0 || raw > 0x7FF || len > 8 {
                malformed += 1;
            } else {
                frames.push(CanFrame::new(raw as u16, &r[8..8 + len as usize]).unwrap());
            }
        }
        prop_assert_eq!((s.frames, s.malformed, s.bus_errors), (frames.len(), malformed, bus_errors));
        prop_assert_eq!(&out[..s.frames], &frames[..]);
        for f in &out[..s.frames] {
            let _ = decode(f);
        }
    }

    /// A datagram whose length does not match its header's record count is one malformed
    /// datagram: no frame is taken from it.
    #[test]
    fn datagram_whose_length_does_not_match_its_header_is_malformed(n in 1usize..=MAX_FRAMES_PER_DATAGRAM, records in proptest::collection::vec(any::<u8>(), 0..1100)) {
        prop_assume!(records.len() != n * FRAME_RECORD);
        let mut bytes = b"CCAN".to_vec();
        bytes.extend_from_slice(&[1, n as u8, 0, 0]);
        bytes.extend_from_slice(&records);
        let mut out = [CanFrame::default(); MAX_FRAMES_PER_DATAGRAM];
        let s = decode_datagram(&bytes, &mut out);
        prop_assert_eq!((s.frames, s.malformed, s.bus_errors), (0, 1, 0));
    }

    #[test]
    fn datagram_round_trip(frames in proptest::collection::vec((0u16..=0x7FF, proptest::collection::vec(any::<u8>(), 0..=8)), 1..=64)) {
        let frames: Vec<CanFrame> = frames.iter().map(|(id, d)| CanFrame::new(*id, d).unwrap()).collect();
        let mut buf = [0u8; MAX_DATAGRAM];
        let len = encode_datagram(&frames, &mut buf);
        let mut out = [CanFrame::default(); MAX_FRAMES_PER_DATAGRAM];
        let s = decode_datagram(&buf[..len], &mut out);
        prop_assert_eq!((s.frames, s.malformed, s.bus_errors), (frames.len(), 0, 0));
        prop_assert_eq!(&out[..s.frames], &frames[..]);
    }
}
