//! Reading a fuzz input as a script, and the deterministic helpers the targets share: a
//! seeded PRNG and the script of a serial link. The drivers read their scripts through
//! [`viwo_drivers::scripted::ScriptedConnector`] on a stepping
//! [`viwo_core::time::SimClock`] (a driver's sleep jumps to its deadline, so nothing
//! ever blocks).

use std::io;

use viwo_drivers::scripted::Step;

/// Reads values from the front of a fuzz input. Past its end every read gives zeros, so
/// any byte string is a complete script (libFuzzer's mutations never make it invalid).
#[derive(Debug, Clone)]
pub struct Input<'a> {
    data: &'a [u8],
}

impl<'a> Input<'a> {
    /// A reader over `data`.
    pub fn new(data: &'a [u8]) -> Self {
        Input { data }
    }

    /// Whether every byte was read.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Bytes not read yet.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Up to `n` bytes (fewer at the end).
    pub fn take(&mut self, n: usize) -> &'a [u8] {
        let (head, rest) = self.data.split_at(n.min(self.data.len()));
        self.data = rest;
        head
    }

    /// Everything not read yet.
    pub fn rest(&mut self) -> &'a [u8] {
        self.take(self.data.len())
    }

    /// `N` bytes, zero-padded at the end of the input.
    pub fn array<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        let src = self.take(N);
        out[..src.len()].copy_from_slice(src);
        out
    }

    /// One byte.
    pub fn u8(&mut self) -> u8 {
        self.array::<1>()[0]
    }

    /// Little-endian u16.
    pub fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.array())
    }

    /// Little-endian u32.
    pub fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.array())
    }

    /// Little-endian u64.
    pub fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.array())
    }

    /// A signed byte.
    pub fn i8(&mut self) -> i8 {
        i8::from_le_bytes(self.array())
    }

    /// Little-endian i16.
    pub fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.array())
    }

    /// Any f32 bit pattern (NaN payloads, infinities, subnormals included).
    pub fn f32_bits(&mut self) -> f32 {
        f32::from_bits(self.u32())
    }

    /// Any f64 bit pattern.
    pub fn f64_bits(&mut self) -> f64 {
        f64::from_bits(self.u64())
    }
}

/// FNV-1a of `data`: seeds the PRNG from the input, so a given input always splits and
/// times its bytes the same way.
pub fn hash(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// xorshift64*: small and deterministic.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator seeded with `seed` (any value, zero included).
    pub fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in `0..n` (0 for `n == 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        if n == 0 { 0 } else { self.next_u64() % n }
    }

    /// Uniform in `lo..=hi`.
    pub fn range(&mut self, lo: usize, hi: usize) -> usize {
        lo + self.below((hi - lo) as u64 + 1) as usize
    }

    /// True once in `n` calls on average.
    pub fn one_in(&mut self, n: u64) -> bool {
        self.below(n) == 0
    }
}

/// A temporary directory for the targets that need files (logs, maps), on tmpfs where
/// there is one: a file system that never waits for a disk makes those targets several
/// times faster (SQLite and the log writer sync their files).
pub fn scratch_dir() -> io::Result<tempfile::TempDir> {
    let shm = std::path::Path::new("/dev/shm");
    if shm.is_dir()
        && let Ok(d) = tempfile::Builder::new()
            .prefix("viwo-fuzz-")
            .tempdir_in(shm)
    {
        return Ok(d);
    }
    tempfile::Builder::new().prefix("viwo-fuzz-").tempdir()
}

/// Splits `data` into the reads of a serial link: chunk sizes and gaps drawn from a
/// PRNG seeded by the input, with an occasional unplug.
pub fn serial_script(data: &[u8], max_chunk: usize, max_gap_ns: u64) -> Vec<Step<u8>> {
    let mut rng = Rng::new(hash(data));
    let mut reads = Vec::new();
    let mut rest = data;
    while !rest.is_empty() {
        if rng.one_in(64) {
            reads.push(Step::Unplug { failed_opens: 0 });
        }
        let n = rng.range(1, max_chunk).min(rest.len());
        let (chunk, tail) = rest.split_at(n);
        reads.push(Step::Data {
            dt_ns: rng.below(max_gap_ns + 1),
            items: chunk.to_vec(),
        });
        rest = tail;
    }
    reads
}
