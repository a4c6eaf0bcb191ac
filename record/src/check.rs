//! A structural check of an MCAP file before the `mcap` crate reads it.
//!
//! The crate trusts the lengths in a file: a chunk's `uncompressed_size` or a string's
//! length is reserved before it is checked against its record, and a record longer than
//! what is left of its chunk underflows a counter (found by `fuzz/`, target
//! `log_reader`). A field log from a robot that lost power, a full disk or a bad sector
//! must be read up to its damage, never abort the tool. So every record is walked here
//! first: each length must fit its record, each chunk must decompress (bounded) to its
//! declared size and hold whole records, and the footer's offsets must point at records.
//! The readable part is the bytes before the first damaged record: the reader hands
//! only those to the crate, as it does with a file cut short.

/// A chunk may declare at most this much uncompressed data (the recorder closes chunks
/// far below it; `log::LogConfig`).
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// What [`check`] found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Checked {
    /// Bytes from the start that the reader may use.
    pub readable: usize,
    /// The first damage: its byte offset and what is wrong (`None`: every record is
    /// whole, or the file only ends early, which the reader reports as cut short).
    pub damage: Option<(usize, String)>,
}

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Walks every record of `data` (an MCAP file).
pub fn check(data: &[u8]) -> Checked {
    if data.len() < MAGIC.len() || &data[..MAGIC.len()] != MAGIC {
        // Not MCAP: the crate says so by itself.
        return Checked {
            readable: data.len(),
            damage: None,
        };
    }
    let mut starts = Vec::new();
    let mut chunk_starts = Vec::new();
    let mut footer: Option<(usize, u64, u64)> = None;
    let mut pos = MAGIC.len();
    while pos < data.len() {
        if data.len() - pos < 9 {
            // a record header cut short, or the closing magic
            break;
        }
        let op = data[pos];
        let len = u64::from_le_bytes(data[pos + 1..pos + 9].try_into().unwrap_or([0; 8]));
        let body_start = pos + 9;
        let Some(body_end) = usize::try_from(len)
            .ok()
            .and_then(|l| body_start.checked_add(l))
            .filter(|&e| e <= data.len())
        else {
            // The last record cut short (a crash): read up to it, as the crate would if
            // it did not overflow adding such a length to its position.
            return Checked {
                readable: pos,
                damage: None,
            };
        };
        let body = &data[body_start..body_end];
        if let Err(why) = check_record(op, body, true) {
            return damaged(pos, format!("record 0x{op:02x} at byte {pos}: {why}"));
        }
        starts.push(pos as u64);
        if op == 0x06 {
            chunk_starts.push(pos as u64);
        }
        if op == 0x02 {
            let mut c = Cursor::new(body);
            let (Ok(summary), Ok(offsets)) = (c.u64(), c.u64()) else {
                return damaged(pos, format!("footer at byte {pos}: too short"));
            };
            footer = Some((pos, summary, offsets));
        }
        pos = body_end;
    }
    // The footer's offsets (0 = none) and the chunk indexes must point at records, or
    // the crate would parse whatever bytes lie there.
    if let Some((at, summary, offsets)) = footer {
        for off in [summary, offsets] {
            if off != 0 && starts.binary_search(&off).is_err() {
                return damaged(
                    at,
                    format!("footer at byte {at}: offset {off} is not a record"),
                );
            }
        }
        if let Err(why) = check_chunk_indexes(data, summary, &chunk_starts) {
            return damaged(at, format!("summary: {why}"));
        }
    }
    Checked {
        readable: data.len(),
        damage: None,
    }
}

fn damaged(at: usize, why: String) -> Checked {
    Checked {
        readable: at,
        damage: Some((at, why)),
    }
}

/// Every chunk index in the summary section points at a chunk.
fn check_chunk_indexes(data: &[u8], summary: u64, chunks: &[u64]) -> Result<(), String> {
    let Ok(mut pos) = usize::try_from(summary) else {
        return Ok(());
    };
    if pos == 0 {
        return Ok(());
    }
    while pos + 9 <= data.len() {
        let op = data[pos];
        let len = u64::from_le_bytes(data[pos + 1..pos + 9].try_into().unwrap_or([0; 8]));
        let end = usize::try_from(len)
            .ok()
            .and_then(|l| (pos + 9).checked_add(l))
            .filter(|&e| e <= data.len())
            .ok_or("a record runs past the end")?;
        if op == 0x02 {
            break;
        }
        if op == 0x08 {
            let mut c = Cursor::new(&data[pos + 9..end]);
            c.skip(16)?;
            let start = c.u64()?;
            if chunks.binary_search(&start).is_err() {
                return Err(format!(
                    "chunk index at byte {pos} points at {start}, not a chunk"
                ));
            }
        }
        pos = end;
    }
    Ok(())
}

/// Checks one record's layout (the MCAP specification's field list per opcode); in a
/// chunk (`top` false) only what a chunk may hold.
fn check_record(op: u8, body: &[u8], top: bool) -> Result<(), String> {
    let mut c = Cursor::new(body);
    match op {
        // Header: profile, library
        0x01 => {
            c.string()?;
            c.string()?;
        }
        // Footer: summary start, summary offset start, crc
        0x02 => c.skip(20)?,
        // Schema: id, name, encoding, data
        0x03 => {
            c.skip(2)?;
            c.string()?;
            c.string()?;
            c.bytes32()?;
        }
        // Channel: id, schema id, topic, message encoding, metadata
        0x04 => {
            c.skip(4)?;
            c.string()?;
            c.string()?;
            c.string_map()?;
        }
        // Message: channel, sequence, log time, publish time, data
        0x05 => c.skip(22)?,
        0x06 if top => check_chunk(&mut c)?,
        // Message index: channel, (time, offset) pairs
        0x07 => {
            c.skip(2)?;
            let n = c.u32()? as usize;
            if !n.is_multiple_of(16) {
                return Err(format!("index of {n} bytes is not whole entries"));
            }
            c.skip(n)?;
        }
        // Chunk index: times, offset, length, message index offsets, its length,
        // compression, sizes
        0x08 => {
            c.skip(32)?;
            let n = c.u32()? as usize;
            if !n.is_multiple_of(10) {
                return Err(format!("offset map of {n} bytes is not whole entries"));
            }
            c.skip(n)?;
            c.skip(8)?;
            c.string()?;
            c.skip(16)?;
        }
        // Attachment: times, name, media type, data, crc
        0x09 => {
            c.skip(16)?;
            c.string()?;
            c.string()?;
            let n = c.u64()?;
            c.skip(usize::try_from(n).map_err(|_| format!("data of {n} bytes"))?)?;
            c.skip(4)?;
        }
        // Attachment index: offset, length, times, size, name, media type
        0x0A => {
            c.skip(40)?;
            c.string()?;
            c.string()?;
        }
        // Statistics: message count u64, schema count u16, channel, attachment,
        // metadata and chunk counts u32, start and end times u64; per-channel counts
        0x0B => {
            c.skip(42)?;
            let n = c.u32()? as usize;
            if !n.is_multiple_of(10) {
                return Err(format!("count map of {n} bytes is not whole entries"));
            }
            c.skip(n)?;
        }
        // Metadata: name, map
        0x0C => {
            c.string()?;
            c.string_map()?;
        }
        // Metadata index: offset, length, name
        0x0D => {
            c.skip(16)?;
            c.string()?;
        }
        // Summary offset: opcode, start, length
        0x0E => c.skip(17)?,
        // Data end: crc
        0x0F => c.skip(4)?,
        0x06 => return Err("a chunk inside a chunk".into()),
        // Other opcodes are reserved or user records: the reader skips them.
        _ => {}
    }
    Ok(())
}

fn check_chunk(c: &mut Cursor<'_>) -> Result<(), String> {
    c.skip(16)?;
    let size = c.u64()?;
    c.skip(4)?;
    let compression = c.string()?.to_vec();
    let n = c.u64()?;
    let records = c.take(usize::try_from(n).map_err(|_| format!("records of {n} bytes"))?)?;
    if !c.rest().is_empty() {
        return Err(format!("{} bytes after the records", c.rest().len()));
    }
    if size > MAX_CHUNK_BYTES {
        return Err(format!(
            "declares {size} uncompressed bytes (at most {MAX_CHUNK_BYTES})"
        ));
    }
    let size = size as usize;
    let plain = match compression.as_slice() {
        b"" => {
            if records.len() != size {
                return Err(format!(
                    "uncompressed records of {} bytes, declared {size}",
                    records.len()
                ));
            }
            std::borrow::Cow::Borrowed(records)
        }
        b"zstd" | b"lz4" => std::borrow::Cow::Owned(decompress(&compression, records, size)?),
        other => {
            return Err(format!(
                "unknown compression {:?}",
                String::from_utf8_lossy(other)
            ));
        }
    };
    let mut pos = 0;
    while pos < plain.len() {
        let rest = &plain[pos..];
        if rest.len() < 9 {
            return Err(format!("a record header cut at byte {pos} of the chunk"));
        }
        let op = rest[0];
        let len = u64::from_le_bytes(rest[1..9].try_into().unwrap_or([0; 8]));
        let body = usize::try_from(len)
            .ok()
            .filter(|&l| l <= rest.len() - 9)
            .map(|l| &rest[9..9 + l])
            .ok_or_else(|| format!("a record of {len} bytes at byte {pos} runs past the chunk"))?;
        check_record(op, body, false)?;
        pos += 9 + body.len();
    }
    Ok(())
}

/// Decompresses a chunk's records, at most `size` bytes: more, less or an error is
/// damage.
fn decompress(compression: &[u8], records: &[u8], size: usize) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let mut out = Vec::with_capacity(size.min(records.len().saturating_mul(16)));
    let limit = size as u64 + 1;
    let got = if compression == b"zstd" {
        zstd::stream::read::Decoder::new(records)
            .map_err(|e| format!("zstd: {e}"))?
            .take(limit)
            .read_to_end(&mut out)
    } else {
        lz4::Decoder::new(records)
            .map_err(|e| format!("lz4: {e}"))?
            .take(limit)
            .read_to_end(&mut out)
    };
    let got = got.map_err(|e| {
        format!(
            "{} records do not decompress: {e}",
            String::from_utf8_lossy(compression)
        )
    })?;
    if got != size {
        return Err(format!(
            "decompresses to {}{got} bytes, declared {size}",
            if got > size { "more than " } else { "" }
        ));
    }
    Ok(out)
}

/// Reads little-endian fields of a record body, every length checked.
struct Cursor<'a> {
    b: &'a [u8],
}

impl<'a> Cursor<'a> {
    fn new(b: &'a [u8]) -> Self {
        Cursor { b }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        if n > self.b.len() {
            return Err(format!(
                "a field of {n} bytes where {} are left",
                self.b.len()
            ));
        }
        let (h, t) = self.b.split_at(n);
        self.b = t;
        Ok(h)
    }

    fn skip(&mut self, n: usize) -> Result<(), String> {
        self.take(n).map(|_| ())
    }

    fn u32(&mut self) -> Result<u32, String> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Result<u64, String> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    fn string(&mut self) -> Result<&'a [u8], String> {
        let n = self.u32()? as usize;
        self.take(n)
    }

    fn bytes32(&mut self) -> Result<&'a [u8], String> {
        self.string()
    }

    /// A map of strings to strings: its byte length, then whole entries.
    fn string_map(&mut self) -> Result<(), String> {
        let n = self.u32()? as usize;
        let mut m = Cursor::new(self.take(n)?);
        while !m.b.is_empty() {
            m.string()?;
            m.string()?;
        }
        Ok(())
    }

    fn rest(&self) -> &'a [u8] {
        self.b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(op: u8, body: &[u8]) -> Vec<u8> {
        let mut v = vec![op];
        v.extend_from_slice(&(body.len() as u64).to_le_bytes());
        v.extend_from_slice(body);
        v
    }

    fn string(s: &[u8]) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s);
        v
    }

    fn file(records: &[Vec<u8>]) -> Vec<u8> {
        let mut v = MAGIC.to_vec();
        for r in records {
            v.extend_from_slice(r);
        }
        v
    }

    fn header() -> Vec<u8> {
        rec(0x01, &[string(b"ros2"), string(b"viwo")].concat())
    }

    fn chunk(compression: &[u8], declared: u64, records: &[u8]) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(&0u64.to_le_bytes());
        b.extend_from_slice(&0u64.to_le_bytes());
        b.extend_from_slice(&declared.to_le_bytes());
        b.extend_from_slice(&0u32.to_le_bytes());
        b.extend_from_slice(&string(compression));
        b.extend_from_slice(&(records.len() as u64).to_le_bytes());
        b.extend_from_slice(records);
        rec(0x06, &b)
    }

    fn message() -> Vec<u8> {
        rec(0x05, &[0u8; 30])
    }

    #[test]
    fn whole_files_and_files_cut_short_are_readable_to_their_end() {
        let inner = [message(), message()].concat();
        let f = file(&[header(), chunk(b"", inner.len() as u64, &inner)]);
        assert_eq!(
            check(&f),
            Checked {
                readable: f.len(),
                damage: None
            }
        );
        // cut inside the chunk: the crate reads up to there by itself
        let cut = &f[..f.len() - 7];
        assert_eq!(check(cut).damage, None);
        // not MCAP at all: left to the crate's own error
        assert_eq!(check(b"hello").damage, None);
    }

    #[test]
    fn lengths_that_do_not_fit_are_damage_and_the_file_is_read_before_them() {
        let good = chunk(b"", 39, &message());
        let at = MAGIC.len() + header().len() + good.len();
        // a string longer than its record (the crate reserved 3.7 GB for it)
        let bad_header = rec(0x01, &[0xff, 0xff, 0xff, 0xdd, b'x']);
        let f = file(&[bad_header]);
        let c = check(&f);
        assert_eq!(c.readable, MAGIC.len());
        assert!(c.damage.unwrap().1.contains("0x01"));
        // a record longer than what is left of its chunk
        let mut long = message();
        long[1..9].copy_from_slice(&1000u64.to_le_bytes());
        let f = file(&[header(), good.clone(), chunk(b"", long.len() as u64, &long)]);
        let c = check(&f);
        assert_eq!(c.readable, at);
        assert!(c.damage.unwrap().1.contains("runs past the chunk"));
        // an absurd declared size
        let f = file(&[
            header(),
            good.clone(),
            chunk(b"zstd", u64::MAX / 2, &[1, 2, 3]),
        ]);
        assert!(check(&f).damage.unwrap().1.contains("uncompressed bytes"));
        // compressed records that do not give their declared size
        let z = zstd::encode_all(&message()[..], 3).unwrap();
        let f = file(&[header(), good.clone(), chunk(b"zstd", 1000, &z)]);
        assert!(check(&f).damage.unwrap().1.contains("declared 1000"));
        let f = file(&[header(), good, chunk(b"zstd", 39, &z)]);
        assert_eq!(check(&f).damage, None);
    }

    #[test]
    fn a_footer_pointing_into_the_middle_of_a_record_is_damage() {
        let mut footer = Vec::new();
        footer.extend_from_slice(&12u64.to_le_bytes());
        footer.extend_from_slice(&0u64.to_le_bytes());
        footer.extend_from_slice(&0u32.to_le_bytes());
        let f = file(&[header(), rec(0x02, &footer)]);
        let c = check(&f);
        assert_eq!(c.readable, MAGIC.len() + header().len());
        assert!(c.damage.unwrap().1.contains("offset 12 is not a record"));
    }
}
