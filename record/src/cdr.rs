//! OMG CDR (XCDR1, little endian) as ROS 2 serializes messages: a 4-byte encapsulation
//! header `00 01 00 00`, then every primitive aligned to its own size counted from the
//! end of that header, strings as u32 length (with the NUL) + bytes + NUL, sequences as
//! u32 count + elements, fixed arrays without a count.

/// Writes one CDR message into a reusable buffer.
#[derive(Debug, Default, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    /// A writer with the encapsulation header already in place.
    pub fn new() -> Self {
        let mut w = CdrWriter {
            buf: Vec::with_capacity(256),
        };
        w.reset();
        w
    }

    /// Starts a new message in the same allocation.
    pub fn reset(&mut self) {
        self.buf.clear();
        self.buf.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
    }

    /// The encoded message.
    pub fn bytes(&self) -> &[u8] {
        &self.buf
    }

    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - 4;
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// An unsigned byte (also `bool`, `byte`, `char`).
    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }
    /// uint16.
    pub fn u16(&mut self, v: u16) -> &mut Self {
        self.align(2);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// int16.
    pub fn i16(&mut self, v: i16) -> &mut Self {
        self.align(2);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// uint32.
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// int32.
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// uint64.
    pub fn u64(&mut self, v: u64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// int64.
    pub fn i64(&mut self, v: i64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// float32.
    pub fn f32(&mut self, v: f32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// float64.
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// A fixed-size array of float64 (no count).
    pub fn f64s(&mut self, v: &[f64]) -> &mut Self {
        for x in v {
            self.f64(*x);
        }
        self
    }
    /// string.
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }
    /// The count of a sequence that follows.
    pub fn seq_len(&mut self, n: usize) -> &mut Self {
        self.u32(n as u32)
    }
    /// uint8[] (count + bytes).
    pub fn bytes_seq(&mut self, b: &[u8]) -> &mut Self {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
        self
    }
    /// A `builtin_interfaces/Time` from host ns.
    pub fn time(&mut self, t_ns: u64) -> &mut Self {
        self.i32((t_ns / 1_000_000_000) as i32);
        self.u32((t_ns % 1_000_000_000) as u32)
    }
    /// A `std_msgs/Header`.
    pub fn header(&mut self, t_ns: u64, frame_id: &str) -> &mut Self {
        self.time(t_ns);
        self.string(frame_id)
    }
}

/// Reads a CDR message written by [`CdrWriter`] (for replaying viwo's own channels).
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
}

/// A message is shorter than its schema says, or has a bad header.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("CDR message cut short or malformed at byte {at} (of {len})")]
pub struct CdrError {
    /// Offset of the field that did not fit.
    pub at: usize,
    /// Message length.
    pub len: usize,
}

impl<'a> CdrReader<'a> {
    /// A reader over a whole message (with its encapsulation header).
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        if buf.len() < 4 || buf[..2] != [0x00, 0x01] {
            return Err(CdrError {
                at: 0,
                len: buf.len(),
            });
        }
        Ok(CdrReader { buf, pos: 4 })
    }

    fn take(&mut self, n: usize, align: usize) -> Result<&'a [u8], CdrError> {
        let rel = self.pos - 4;
        let pad = (align - rel % align) % align;
        let start = self.pos + pad;
        let end = start + n;
        let s = self.buf.get(start..end).ok_or(CdrError {
            at: start,
            len: self.buf.len(),
        })?;
        self.pos = end;
        Ok(s)
    }

    /// uint8.
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take(1, 1)?[0])
    }
    /// uint16.
    pub fn u16(&mut self) -> Result<u16, CdrError> {
        let b = self.take(2, 2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    /// int16.
    pub fn i16(&mut self) -> Result<i16, CdrError> {
        Ok(self.u16()? as i16)
    }
    /// uint32.
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        let b = self.take(4, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    /// int32.
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        Ok(self.u32()? as i32)
    }
    /// uint64.
    pub fn u64(&mut self) -> Result<u64, CdrError> {
        let b = self.take(8, 8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    /// int64.
    pub fn i64(&mut self) -> Result<i64, CdrError> {
        Ok(self.u64()? as i64)
    }
    /// float32.
    pub fn f32(&mut self) -> Result<f32, CdrError> {
        Ok(f32::from_bits(self.u32()?))
    }
    /// float64.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        Ok(f64::from_bits(self.u64()?))
    }
    /// N float64.
    pub fn f64s<const N: usize>(&mut self) -> Result<[f64; N], CdrError> {
        let mut a = [0.0; N];
        for x in &mut a {
            *x = self.f64()?;
        }
        Ok(a)
    }
    /// N float32.
    pub fn f32s<const N: usize>(&mut self) -> Result<[f32; N], CdrError> {
        let mut a = [0.0; N];
        for x in &mut a {
            *x = self.f32()?;
        }
        Ok(a)
    }
    /// string.
    pub fn string(&mut self) -> Result<&'a str, CdrError> {
        let n = self.u32()? as usize;
        let at = self.pos;
        let b = self.take(n, 1)?;
        let s = b.strip_suffix(&[0]).unwrap_or(b);
        std::str::from_utf8(s).map_err(|_| CdrError {
            at,
            len: self.buf.len(),
        })
    }
    /// `uint8[]` (a length, then the bytes), borrowed.
    pub fn bytes_seq(&mut self) -> Result<&'a [u8], CdrError> {
        let n = self.u32()? as usize;
        self.take(n, 1)
    }
    /// `float64[]` of any length.
    pub fn f64_seq(&mut self) -> Result<Vec<f64>, CdrError> {
        let n = self.u32()? as usize;
        if n > self.buf.len() / 8 {
            return Err(CdrError {
                at: self.pos,
                len: self.buf.len(),
            });
        }
        (0..n).map(|_| self.f64()).collect()
    }
    /// `builtin_interfaces/Time` as ns.
    pub fn time(&mut self) -> Result<u64, CdrError> {
        let s = self.i32()?;
        let ns = self.u32()?;
        Ok((s.max(0) as u64) * 1_000_000_000 + u64::from(ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_and_round_trip() {
        let mut w = CdrWriter::new();
        w.u8(7)
            .f64(1.5)
            .string("imu_link")
            .u16(3)
            .u64(u64::MAX)
            .f32(-2.0);
        let b = w.bytes().to_vec();
        // u8 at 4, f64 aligned to 8 (offset 8 after the header, index 12)
        assert_eq!(b[4], 7);
        assert_eq!(&b[12..20], &1.5f64.to_le_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u8().unwrap(), 7);
        assert_eq!(r.f64().unwrap(), 1.5);
        assert_eq!(r.string().unwrap(), "imu_link");
        assert_eq!(r.u16().unwrap(), 3);
        assert_eq!(r.u64().unwrap(), u64::MAX);
        assert_eq!(r.f32().unwrap(), -2.0);
        assert!(
            r.u32().is_err(),
            "reading past the end is an error, not a panic"
        );
    }
}
