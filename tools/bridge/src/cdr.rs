//! Hand-written classic CDR (OMG CDR as Fast-CDR's `DDS_CDR`, little-endian) for the handful of
//! fixed ROS 2 message types the bridge speaks.
//!
//! A ROS 2 payload is the 4-byte encapsulation header `00 01 00 00` (CDR, little-endian)
//! followed by the message; every primitive is aligned to its own size relative to the first
//! byte after that header (see /work/shared/notes/zenoh-ros2.md §3). Strings are a `u32` length
//! that counts the terminating NUL, the bytes, and the NUL; sequences are a `u32` count then the
//! elements; fixed arrays have no count.

/// The encapsulation header of a little-endian classic-CDR payload.
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A CDR writer: appends to a byte buffer, aligning relative to the byte after the header.
#[derive(Debug, Clone)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Default for Writer {
    fn default() -> Self {
        Self::new()
    }
}

impl Writer {
    /// A writer holding only the encapsulation header.
    pub fn new() -> Self {
        let mut buf = Vec::with_capacity(256);
        buf.extend_from_slice(&ENCAPSULATION_LE);
        Writer { buf }
    }

    fn align(&mut self, n: usize) {
        let body = self.buf.len() - ENCAPSULATION_LE.len();
        let pad = (n - body % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// One octet (`byte`, `uint8`, `bool`).
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `string`: length with NUL, bytes, NUL. An interior NUL is replaced by `?` so the string
    /// stays one C string on the reader's side.
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf
            .extend(s.bytes().map(|b| if b == 0 { b'?' } else { b }));
        self.buf.push(0);
    }

    /// `float64[]` (unbounded sequence).
    pub fn f64_seq(&mut self, v: &[f64]) {
        self.u32(v.len() as u32);
        for x in v {
            self.f64(*x);
        }
    }

    /// `string[]` (unbounded sequence).
    pub fn string_seq<'a>(&mut self, v: impl ExactSizeIterator<Item = &'a str>) {
        self.u32(v.len() as u32);
        for s in v {
            self.string(s);
        }
    }

    /// The finished payload.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Why a payload could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DecodeError {
    /// Shorter than its content says.
    Truncated,
    /// The encapsulation header is not classic CDR (big- or little-endian).
    BadHeader([u8; 4]),
    /// A string that is not NUL-terminated UTF-8.
    BadString,
}

impl std::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DecodeError::Truncated => write!(f, "CDR payload truncated"),
            DecodeError::BadHeader(h) => write!(f, "not a classic-CDR payload (header {h:02x?})"),
            DecodeError::BadString => write!(f, "CDR string not NUL-terminated UTF-8"),
        }
    }
}

impl std::error::Error for DecodeError {}

/// A CDR reader over one payload (either byte order, from the header's second byte).
#[derive(Debug)]
pub struct Reader<'a> {
    body: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> Reader<'a> {
    /// Reads the encapsulation header; accepts `00 00` (big-endian) and `00 01` (little-endian)
    /// classic CDR.
    pub fn new(payload: &'a [u8]) -> Result<Self, DecodeError> {
        if payload.len() < 4 {
            return Err(DecodeError::Truncated);
        }
        let h = [payload[0], payload[1], payload[2], payload[3]];
        let little = match (h[0], h[1]) {
            (0, 1) => true,
            (0, 0) => false,
            _ => return Err(DecodeError::BadHeader(h)),
        };
        Ok(Reader {
            body: &payload[4..],
            pos: 0,
            little,
        })
    }

    fn take(&mut self, n: usize, align: usize) -> Result<&'a [u8], DecodeError> {
        let start = self.pos.div_ceil(align) * align;
        let end = start.checked_add(n).ok_or(DecodeError::Truncated)?;
        if end > self.body.len() {
            return Err(DecodeError::Truncated);
        }
        self.pos = end;
        Ok(&self.body[start..end])
    }

    /// The next `N` bytes (aligned to `N`) of a number, in little-endian order: reversed when
    /// the payload is big-endian.
    fn number<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        let mut b: [u8; N] = self.take(N, N)?.try_into().expect("N bytes");
        if !self.little {
            b.reverse();
        }
        Ok(b)
    }

    /// `uint32`.
    pub fn u32(&mut self) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.number()?))
    }

    /// `float64`.
    pub fn f64(&mut self) -> Result<f64, DecodeError> {
        Ok(f64::from_le_bytes(self.number()?))
    }

    /// `string`.
    pub fn string(&mut self) -> Result<&'a str, DecodeError> {
        let n = self.u32()? as usize;
        if n == 0 {
            return Err(DecodeError::BadString);
        }
        let b = self.take(n, 1)?;
        if b[n - 1] != 0 {
            return Err(DecodeError::BadString);
        }
        std::str::from_utf8(&b[..n - 1]).map_err(|_| DecodeError::BadString)
    }
}
