//! The decoders never panic, whatever arrives: arbitrary frames into the CANopen codec and
//! arbitrary bytes into the UDP datagram decoder.

use chiron_can_hal::codec::decode;
use chiron_can_hal::frame::CanFrame;
use chiron_can_hal::transport::{
    MAX_DATAGRAM, MAX_FRAMES_PER_DATAGRAM, decode_datagram, encode_datagram,
};
use proptest::prelude::*;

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

    #[test]
    fn datagram_with_valid_header_and_random_records_never_panics(n in 1usize..=64, records in proptest::collection::vec(any::<u8>(), 0..1100)) {
        let mut bytes = b"CCAN".to_vec();
        bytes.extend_from_slice(&[1, n as u8, 0, 0]);
        bytes.extend_from_slice(&records);
        let mut out = [CanFrame::default(); MAX_FRAMES_PER_DATAGRAM];
        let s = decode_datagram(&bytes, &mut out);
        prop_assert!(s.frames <= n);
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
