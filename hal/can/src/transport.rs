//! Frame transports behind one trait: SocketCAN (a kernel CAN interface such as `can0`) and a
//! UDP "frame bus" on loopback for machines without CAN.
//!
//! ## UDP datagram framing
//!
//! One datagram carries 1..=64 classic CAN frames (a burst, e.g. SYNC and all RxPDOs):
//!
//! ```text
//! offset 0   4 bytes  magic "CCAN"
//!        4   1 byte   version = 1
//!        5   1 byte   frame count n (1..=64)
//!        6   2 bytes  reserved, 0
//!        8   n × 16   frames, each laid out like Linux `struct can_frame`:
//!                     can_id u32 LE (bits 0–10 the 11-bit id; bit 31 EFF, 30 RTR, 29 ERR flags),
//!                     len u8 (0..=8), 3 reserved bytes, data[8]
//! ```
//!
//! A datagram whose size, magic or version is wrong counts as one malformed frame; a record
//! with EFF/RTR set, an id above 0x7FF or a length above 8 counts as one malformed frame; a
//! record with the ERR flag counts as a bus error (like a SocketCAN error frame).
//!
//! Roles: the virtual drives **bind** the address (they are the bus device); the HAL binds
//! an ephemeral loopback port and **connects** to it. The drives answer the last peer they
//! heard from, so either side may restart at any time. Both take the same
//! `--bus udp://127.0.0.1:PORT`.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

pub use chiron_ipc_types::service::wait_readable;

use crate::frame::CanFrame;

/// Most frames one UDP datagram carries.
pub const MAX_FRAMES_PER_DATAGRAM: usize = 64;
/// Size of the datagram header, bytes.
pub const DATAGRAM_HEADER: usize = 8;
/// Size of one frame record, bytes.
pub const FRAME_RECORD: usize = 16;
/// Magic at the start of every datagram.
pub const DATAGRAM_MAGIC: [u8; 4] = *b"CCAN";
/// Largest datagram, bytes.
pub const MAX_DATAGRAM: usize = DATAGRAM_HEADER + FRAME_RECORD * MAX_FRAMES_PER_DATAGRAM;

const FLAG_EFF: u32 = 1 << 31;
const FLAG_RTR: u32 = 1 << 30;
const FLAG_ERR: u32 = 1 << 29;

/// Which bus a `--bus` argument names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusSpec {
    /// A SocketCAN interface name.
    SocketCan(String),
    /// The UDP frame bus at this loopback address.
    Udp(SocketAddr),
}

impl BusSpec {
    /// Parses `can0`-style interface names and `udp://127.0.0.1:PORT`. UDP addresses must be
    /// loopback: the frame bus is for processes on one machine.
    pub fn parse(text: &str) -> Result<BusSpec, String> {
        if let Some(rest) = text.strip_prefix("udp://") {
            let addr: SocketAddr = rest
                .parse()
                .map_err(|e| format!("`{text}`: not an IP:PORT address ({e})"))?;
            if !addr.ip().is_loopback() {
                return Err(format!(
                    "`{text}`: the UDP frame bus only runs on loopback (127.0.0.0/8 or ::1)"
                ));
            }
            return Ok(BusSpec::Udp(addr));
        }
        if text.contains("://") {
            return Err(format!(
                "`{text}`: unknown bus scheme (use an interface name like can0, or udp://127.0.0.1:PORT)"
            ));
        }
        if text.is_empty()
            || text.len() > 15
            || !text
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.')
        {
            return Err(format!("`{text}`: not a network interface name"));
        }
        Ok(BusSpec::SocketCan(text.to_string()))
    }

    /// Opens the bus in the given role.
    pub fn open(&self, role: Role) -> Result<Box<dyn Transport>, TransportError> {
        match self {
            BusSpec::SocketCan(name) => Ok(Box::new(SocketCanTransport::open(name)?)),
            BusSpec::Udp(addr) => Ok(Box::new(match role {
                Role::Master => UdpTransport::connect(*addr)?,
                Role::Device => UdpTransport::bind(*addr)?,
            })),
        }
    }
}

impl std::fmt::Display for BusSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BusSpec::SocketCan(n) => write!(f, "{n}"),
            BusSpec::Udp(a) => write!(f, "udp://{a}"),
        }
    }
}

/// The side of the bus a process is on (matters for UDP only).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The HAL (CANopen master).
    Master,
    /// The (virtual) drives.
    Device,
}

/// A transport failure.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The socket is unusable (interface gone, bus-off, cannot open): reconnect.
    #[error("bus lost: {0}")]
    Lost(io::Error),
    /// A failure of one send (e.g. nobody listening on the UDP port); counted as a bus error.
    #[error("bus error: {0}")]
    Transient(io::Error),
}

/// What one `recv` call produced besides the frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecvStats {
    /// Frames written to `out`.
    pub frames: usize,
    /// Malformed datagrams or records dropped.
    pub malformed: u64,
    /// Error frames seen.
    pub bus_errors: u64,
    /// An error frame reported bus-off (CAN_ERR_BUSOFF): the controller left the bus.
    pub bus_off: bool,
}

/// Error-class bit of an error frame's identifier: the controller went bus-off
/// (linux/can/error.h `CAN_ERR_BUSOFF`).
pub const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
/// Error-class bit: the controller restarted after bus-off (`CAN_ERR_RESTARTED`).
pub const CAN_ERR_RESTARTED: u32 = 0x0000_0100;

/// Whether an error frame with these error-class bits (the identifier without the ERR flag)
/// reports bus-off (and not the restart after it).
pub fn error_class_is_bus_off(class_bits: u32) -> bool {
    class_bits & CAN_ERR_BUSOFF != 0 && class_bits & CAN_ERR_RESTARTED == 0
}

/// A bidirectional CAN frame transport.
pub trait Transport: Send {
    /// Sends frames in order (as one burst where the transport can).
    fn send(&mut self, frames: &[CanFrame]) -> Result<(), TransportError>;
    /// Waits up to `timeout` (zero: do not wait) for the next datagram / frame and writes what it
    /// carried into `out` (give it at least [`MAX_FRAMES_PER_DATAGRAM`] slots).
    fn recv(
        &mut self,
        timeout: Duration,
        out: &mut [CanFrame],
    ) -> Result<RecvStats, TransportError>;
    /// Human-readable name for logs.
    fn describe(&self) -> String;
    /// Sends raw bytes as one unit where the transport can (UDP: one datagram); used only to
    /// inject garbage in tests. Default: nothing is sent.
    fn send_raw(&mut self, _bytes: &[u8]) -> Result<(), TransportError> {
        Ok(())
    }
}

/// Encodes an error frame record with these error-class bits (e.g. [`CAN_ERR_BUSOFF`]) as one
/// datagram, as a SocketCAN error frame would arrive; used by the virtual drives to inject bus
/// errors and bus-off on the UDP bus.
pub fn encode_error_datagram(class_bits: u32, buf: &mut [u8; MAX_DATAGRAM]) -> usize {
    buf[..4].copy_from_slice(&DATAGRAM_MAGIC);
    buf[4] = 1;
    buf[5] = 1;
    buf[6] = 0;
    buf[7] = 0;
    let o = DATAGRAM_HEADER;
    buf[o..o + 4].copy_from_slice(&(FLAG_ERR | (class_bits & 0x1FFF_FFFF)).to_le_bytes());
    buf[o + 4] = 8;
    buf[o + 5..o + 16].fill(0);
    DATAGRAM_HEADER + FRAME_RECORD
}

/// Encodes frames into one datagram in `buf`; returns its length. At most
/// [`MAX_FRAMES_PER_DATAGRAM`] frames are taken.
pub fn encode_datagram(frames: &[CanFrame], buf: &mut [u8; MAX_DATAGRAM]) -> usize {
    let n = frames.len().min(MAX_FRAMES_PER_DATAGRAM);
    buf[..4].copy_from_slice(&DATAGRAM_MAGIC);
    buf[4] = 1;
    buf[5] = n as u8;
    buf[6] = 0;
    buf[7] = 0;
    for (i, f) in frames[..n].iter().enumerate() {
        let o = DATAGRAM_HEADER + i * FRAME_RECORD;
        buf[o..o + 4].copy_from_slice(&(f.id as u32 & 0x7FF).to_le_bytes());
        buf[o + 4] = f.len.min(8);
        buf[o + 5..o + 8].fill(0);
        buf[o + 8..o + 16].copy_from_slice(&f.data);
    }
    DATAGRAM_HEADER + n * FRAME_RECORD
}

/// Decodes one datagram into `out`. Never panics, for any bytes.
pub fn decode_datagram(bytes: &[u8], out: &mut [CanFrame]) -> RecvStats {
    let mut stats = RecvStats::default();
    if bytes.len() < DATAGRAM_HEADER || bytes[..4] != DATAGRAM_MAGIC || bytes[4] != 1 {
        stats.malformed = 1;
        return stats;
    }
    let n = bytes[5] as usize;
    if n == 0 || n > MAX_FRAMES_PER_DATAGRAM || bytes.len() != DATAGRAM_HEADER + n * FRAME_RECORD {
        stats.malformed = 1;
        return stats;
    }
    for i in 0..n {
        let o = DATAGRAM_HEADER + i * FRAME_RECORD;
        let raw_id = u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
        let len = bytes[o + 4];
        if raw_id & FLAG_ERR != 0 {
            stats.bus_errors += 1;
            stats.bus_off |= error_class_is_bus_off(raw_id & 0x1FFF_FFFF);
            continue;
        }
        if raw_id & (FLAG_EFF | FLAG_RTR) != 0 || raw_id > 0x7FF || len > 8 {
            stats.malformed += 1;
            continue;
        }
        if stats.frames >= out.len() {
            stats.malformed += 1; // no room: dropped and counted
            continue;
        }
        let mut data = [0u8; 8];
        data[..len as usize].copy_from_slice(&bytes[o + 8..o + 8 + len as usize]);
        out[stats.frames] = CanFrame {
            id: raw_id as u16,
            len,
            data,
        };
        stats.frames += 1;
    }
    stats
}

/// The UDP frame bus (see the module documentation for framing and roles).
pub struct UdpTransport {
    socket: UdpSocket,
    /// `Some` for the device role: the last peer heard from.
    peer: Option<SocketAddr>,
    connected: bool,
    local: SocketAddr,
    target: SocketAddr,
    buf: Box<[u8; MAX_DATAGRAM]>,
    rx: Box<[u8; 2048]>,
}

impl UdpTransport {
    /// Master role: binds an ephemeral loopback port and sends to `addr`.
    pub fn connect(addr: SocketAddr) -> Result<Self, TransportError> {
        let any: SocketAddr = if addr.is_ipv4() {
            "127.0.0.1:0".parse().expect("literal")
        } else {
            "[::1]:0".parse().expect("literal")
        };
        let socket = UdpSocket::bind(any).map_err(TransportError::Lost)?;
        socket.connect(addr).map_err(TransportError::Lost)?;
        Self::from_socket(socket, addr, true)
    }

    /// Device role: binds `addr` and answers the last peer heard from.
    pub fn bind(addr: SocketAddr) -> Result<Self, TransportError> {
        let socket = UdpSocket::bind(addr).map_err(TransportError::Lost)?;
        Self::from_socket(socket, addr, false)
    }

    fn from_socket(
        socket: UdpSocket,
        target: SocketAddr,
        connected: bool,
    ) -> Result<Self, TransportError> {
        let local = socket.local_addr().map_err(TransportError::Lost)?;
        // Non-blocking, waits by ppoll: SO_RCVTIMEO rounds up to the kernel tick (~4 ms), far
        // too coarse for a gather deadline inside a 2 ms cycle.
        socket.set_nonblocking(true).map_err(TransportError::Lost)?;
        Ok(UdpTransport {
            socket,
            peer: None,
            connected,
            local,
            target,
            buf: Box::new([0; MAX_DATAGRAM]),
            rx: Box::new([0; 2048]),
        })
    }

    /// The local address (the bound port for the device role).
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    fn send_bytes_len(&self, bytes: &[u8], len: usize) -> Result<(), TransportError> {
        let r = if self.connected {
            self.socket.send(&bytes[..len])
        } else if let Some(peer) = self.peer {
            self.socket.send_to(&bytes[..len], peer)
        } else {
            return Ok(()); // no master heard yet: nobody to talk to
        };
        match r {
            Ok(_) => Ok(()),
            Err(e) => Err(classify(e)),
        }
    }

    fn try_recv(&mut self) -> io::Result<(usize, Option<SocketAddr>)> {
        if self.connected {
            self.socket.recv(&mut self.rx[..]).map(|n| (n, None))
        } else {
            self.socket
                .recv_from(&mut self.rx[..])
                .map(|(n, a)| (n, Some(a)))
        }
    }
}

/// Whether a failed receive only means that nothing has arrived (yet): not an error.
fn nothing_yet(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

fn classify(e: io::Error) -> TransportError {
    match e.kind() {
        io::ErrorKind::ConnectionRefused
        | io::ErrorKind::ConnectionReset
        | io::ErrorKind::WouldBlock => TransportError::Transient(e),
        _ => TransportError::Lost(e),
    }
}

impl Transport for UdpTransport {
    fn send(&mut self, frames: &[CanFrame]) -> Result<(), TransportError> {
        for chunk in frames.chunks(MAX_FRAMES_PER_DATAGRAM) {
            let len = encode_datagram(chunk, &mut self.buf);
            self.send_bytes_len(&self.buf[..], len)?;
        }
        Ok(())
    }

    fn recv(
        &mut self,
        timeout: Duration,
        out: &mut [CanFrame],
    ) -> Result<RecvStats, TransportError> {
        use std::os::fd::AsRawFd;
        let mut r = self.try_recv();
        if matches!(&r, Err(e) if e.kind() == io::ErrorKind::WouldBlock) && !timeout.is_zero() {
            match wait_readable(self.socket.as_raw_fd(), timeout) {
                Ok(true) => r = self.try_recv(),
                Ok(false) => return Ok(RecvStats::default()),
                Err(e) => return Err(TransportError::Lost(e)),
            }
        }
        match r {
            Ok((n, from)) => {
                if from.is_some() {
                    self.peer = from;
                }
                Ok(decode_datagram(&self.rx[..n], out))
            }
            Err(e) if nothing_yet(&e) => Ok(RecvStats::default()),
            Err(e) => Err(classify(e)),
        }
    }

    fn send_raw(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.send_bytes_len(bytes, bytes.len())
    }

    fn describe(&self) -> String {
        if self.connected {
            format!("udp://{} (from {})", self.target, self.local)
        } else {
            format!("udp://{} (bound)", self.local)
        }
    }
}

/// Converts a frame to the `socketcan` crate's classic frame.
pub fn to_socketcan(frame: &CanFrame) -> socketcan::CanFrame {
    use socketcan::EmbeddedFrame;
    let id = socketcan::StandardId::new(frame.id & 0x7FF).unwrap_or(socketcan::StandardId::ZERO);
    socketcan::CanFrame::new(id, frame.payload()).unwrap_or_else(|| {
        socketcan::CanFrame::new(socketcan::StandardId::ZERO, &[])
            .expect("an empty standard frame is valid")
    })
}

/// What a SocketCAN frame turned out to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SocketCanFrame {
    /// A standard data frame.
    Data(CanFrame),
    /// An extended or remote frame: not part of the protocol here (malformed).
    Unsupported,
    /// An error frame (bus-off, error passive, …).
    Error,
}

/// Converts a received `socketcan` frame.
pub fn from_socketcan(frame: &socketcan::CanFrame) -> SocketCanFrame {
    use socketcan::{EmbeddedFrame, Id};
    match frame {
        socketcan::CanFrame::Error(_) => SocketCanFrame::Error,
        socketcan::CanFrame::Remote(_) => SocketCanFrame::Unsupported,
        socketcan::CanFrame::Data(d) => match d.id() {
            Id::Standard(id) => CanFrame::new(id.as_raw(), d.data())
                .map_or(SocketCanFrame::Unsupported, SocketCanFrame::Data),
            Id::Extended(_) => SocketCanFrame::Unsupported,
        },
    }
}

/// A kernel CAN interface through the `socketcan` crate.
pub struct SocketCanTransport {
    socket: socketcan::CanSocket,
    name: String,
}

impl SocketCanTransport {
    /// Opens interface `name`; the error says so clearly when the kernel has no CAN support
    /// (no `AF_CAN`) or the interface does not exist.
    pub fn open(name: &str) -> Result<Self, TransportError> {
        use socketcan::Socket;
        match socketcan::CanSocket::open(name) {
            Ok(socket) => {
                socket.set_nonblocking(true).map_err(TransportError::Lost)?;
                // receive every error frame: they are counted, and bus-off is acted on
                use socketcan::SocketOptions;
                socket
                    .set_error_filter_accept_all()
                    .map_err(TransportError::Lost)?;
                Ok(SocketCanTransport {
                    socket,
                    name: name.to_string(),
                })
            }
            Err(e) => {
                let hint = if !kernel_has_af_can() {
                    " (this kernel has no SocketCAN support, AF_CAN; use --bus udp://127.0.0.1:PORT)"
                } else if e.raw_os_error() == Some(libc::ENODEV)
                    || e.kind() == io::ErrorKind::NotFound
                {
                    " (no such interface; `ip link add dev vcan0 type vcan` creates a virtual one)"
                } else {
                    ""
                };
                Err(TransportError::Lost(io::Error::new(
                    e.kind(),
                    format!("cannot open CAN interface `{name}`: {e}{hint}"),
                )))
            }
        }
    }
}

/// True when the kernel can create SocketCAN (`AF_CAN`) sockets at all.
pub fn kernel_has_af_can() -> bool {
    // SAFETY: plain socket(2) call; the descriptor, if any, is closed right away.
    let fd = unsafe { libc::socket(libc::AF_CAN, libc::SOCK_RAW, libc::CAN_RAW) };
    if fd >= 0 {
        // SAFETY: `fd` is a descriptor this function just opened and owns.
        unsafe { libc::close(fd) };
        return true;
    }
    io::Error::last_os_error().raw_os_error() != Some(libc::EAFNOSUPPORT)
}

impl Transport for SocketCanTransport {
    fn send(&mut self, frames: &[CanFrame]) -> Result<(), TransportError> {
        use socketcan::Socket;
        for f in frames {
            if let Err(e) = self.socket.write_frame(&to_socketcan(f)) {
                return Err(match e.kind() {
                    io::ErrorKind::WouldBlock => TransportError::Transient(e), // tx queue full
                    _ => TransportError::Lost(e),
                });
            }
        }
        Ok(())
    }

    fn recv(
        &mut self,
        timeout: Duration,
        out: &mut [CanFrame],
    ) -> Result<RecvStats, TransportError> {
        use socketcan::Socket;
        use std::os::fd::AsRawFd;
        let mut stats = RecvStats::default();
        if !timeout.is_zero()
            && !wait_readable(self.socket.as_raw_fd(), timeout).map_err(TransportError::Lost)?
        {
            return Ok(stats);
        }
        match self.socket.read_frame() {
            Ok(frame) => match from_socketcan(&frame) {
                SocketCanFrame::Data(f) if !out.is_empty() => {
                    out[0] = f;
                    stats.frames = 1;
                }
                SocketCanFrame::Data(_) | SocketCanFrame::Unsupported => stats.malformed = 1,
                SocketCanFrame::Error => {
                    stats.bus_errors = 1;
                    if let socketcan::CanFrame::Error(ef) = &frame {
                        stats.bus_off = error_class_is_bus_off(ef.error_bits());
                    }
                }
            },
            Err(e) if nothing_yet(&e) => {}
            Err(e) => return Err(TransportError::Lost(e)),
        }
        Ok(stats)
    }

    fn describe(&self) -> String {
        format!("socketcan {}", self.name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_spec_parses_both_forms_and_refuses_others() {
        assert_eq!(
            BusSpec::parse("can0"),
            Ok(BusSpec::SocketCan("can0".into()))
        );
        assert_eq!(
            BusSpec::parse("udp://127.0.0.1:4000"),
            Ok(BusSpec::Udp("127.0.0.1:4000".parse().unwrap()))
        );
        assert!(
            BusSpec::parse("udp://10.0.0.1:4000")
                .unwrap_err()
                .contains("loopback")
        );
        assert!(BusSpec::parse("udp://localhost").is_err());
        assert!(BusSpec::parse("tcp://127.0.0.1:1").is_err());
        assert!(BusSpec::parse("").is_err());
    }

    #[test]
    fn error_frames_are_counted_and_bus_off_is_told_apart() {
        assert!(error_class_is_bus_off(CAN_ERR_BUSOFF));
        assert!(error_class_is_bus_off(CAN_ERR_BUSOFF | 0x04)); // with controller problems
        assert!(!error_class_is_bus_off(CAN_ERR_BUSOFF | CAN_ERR_RESTARTED));
        assert!(!error_class_is_bus_off(0x04)); // controller problem only (error passive…)
        let mut buf = [0u8; MAX_DATAGRAM];
        let mut out = [CanFrame::default(); 4];
        let n = encode_error_datagram(CAN_ERR_BUSOFF, &mut buf);
        let r = decode_datagram(&buf[..n], &mut out);
        assert_eq!((r.frames, r.bus_errors, r.bus_off), (0, 1, true));
        let n = encode_error_datagram(0x04, &mut buf);
        let r = decode_datagram(&buf[..n], &mut out);
        assert_eq!((r.frames, r.bus_errors, r.bus_off), (0, 1, false));
        // the SocketCAN conversion sees an error frame as such
        let ef = socketcan::CanErrorFrame::new_error(CAN_ERR_BUSOFF, &[0; 8]).unwrap();
        let f = socketcan::CanFrame::Error(ef);
        assert_eq!(from_socketcan(&f), SocketCanFrame::Error);
        if let socketcan::CanFrame::Error(e) = &f {
            assert!(error_class_is_bus_off(e.error_bits()));
        }
    }

    #[test]
    fn datagram_round_trip_and_malformed_records() {
        let frames = [
            CanFrame::new(0x80, &[]).unwrap(),
            CanFrame::new(0x201, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap(),
        ];
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = encode_datagram(&frames, &mut buf);
        assert_eq!(n, 8 + 32);
        let mut out = [CanFrame::default(); MAX_FRAMES_PER_DATAGRAM];
        let s = decode_datagram(&buf[..n], &mut out);
        assert_eq!((s.frames, s.malformed, s.bus_errors), (2, 0, 0));
        assert_eq!(&out[..2], &frames);
        // truncated datagram
        assert_eq!(decode_datagram(&buf[..n - 1], &mut out).malformed, 1);
        // bad magic
        let mut bad = buf;
        bad[0] = b'X';
        assert_eq!(decode_datagram(&bad[..n], &mut out).malformed, 1);
        // one record with RTR, one with ERR
        let mut flagged = buf;
        flagged[8 + 3] = 0x40; // RTR on record 0
        flagged[16 + 8 + 3] = 0x20; // ERR on record 1
        let s = decode_datagram(&flagged[..n], &mut out);
        assert_eq!((s.frames, s.malformed, s.bus_errors), (0, 1, 1));
        // too small an output buffer drops and counts
        let s = decode_datagram(&buf[..n], &mut out[..1]);
        assert_eq!((s.frames, s.malformed), (1, 1));
    }

    #[test]
    fn udp_frames_flow_both_ways_on_loopback() {
        let mut dev = UdpTransport::bind("127.0.0.1:0".parse().unwrap()).unwrap();
        let mut master = UdpTransport::connect(dev.local_addr()).unwrap();
        let mut out = [CanFrame::default(); MAX_FRAMES_PER_DATAGRAM];
        // the device knows no peer yet: its send is a silent no-op
        dev.send(&[CanFrame::new(0x701, &[0]).unwrap()]).unwrap();
        let many: Vec<CanFrame> = (0..100u16)
            .map(|i| CanFrame::new(0x200 + (i % 127) + 1, &[i as u8]).unwrap())
            .collect();
        master.send(&many).unwrap();
        let mut got = Vec::new();
        while got.len() < 100 {
            let s = dev.recv(Duration::from_millis(500), &mut out).unwrap();
            assert!(s.frames > 0, "timed out after {} frames", got.len());
            got.extend_from_slice(&out[..s.frames]);
        }
        assert_eq!(got, many);
        dev.send(&[CanFrame::new(0x181, &[1; 8]).unwrap()]).unwrap();
        let s = master.recv(Duration::from_millis(500), &mut out).unwrap();
        assert_eq!((s.frames, out[0].id), (1, 0x181));
        // garbage bytes are counted, not fatal
        dev.send_raw(b"hello").unwrap();
        let s = master.recv(Duration::from_millis(500), &mut out).unwrap();
        assert_eq!((s.frames, s.malformed), (0, 1));
        assert!(master.recv(Duration::ZERO, &mut out).unwrap().frames == 0);
    }

    #[test]
    fn socketcan_frame_conversion() {
        let f = CanFrame::new(0x181, &[0x27, 0x06, 1, 2, 3, 4, 5, 6]).unwrap();
        let s = to_socketcan(&f);
        assert_eq!(from_socketcan(&s), SocketCanFrame::Data(f));
        let e = CanFrame::new(0x080, &[]).unwrap();
        assert_eq!(from_socketcan(&to_socketcan(&e)), SocketCanFrame::Data(e));
        use socketcan::EmbeddedFrame;
        let ext =
            socketcan::CanFrame::new(socketcan::ExtendedId::new(0x1234).unwrap(), &[1]).unwrap();
        assert_eq!(from_socketcan(&ext), SocketCanFrame::Unsupported);
        let rtr =
            socketcan::CanFrame::new_remote(socketcan::StandardId::new(0x181).unwrap(), 8).unwrap();
        assert_eq!(from_socketcan(&rtr), SocketCanFrame::Unsupported);
    }

    #[test]
    fn socketcan_open_fails_clearly_without_the_interface() {
        // On this machine the kernel has no AF_CAN; elsewhere the interface does not exist.
        match SocketCanTransport::open("chironnone0") {
            Ok(_) => panic!("an interface named chironnone0 should not exist"),
            Err(e) => {
                let text = e.to_string();
                assert!(
                    text.contains("cannot open CAN interface `chironnone0`"),
                    "{text}"
                );
                eprintln!("SocketCAN open (expected to fail here): {text}");
            }
        }
    }
}
