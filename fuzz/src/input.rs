//! Reading a fuzz input as a script, and the deterministic helpers the targets share: a
//! seeded PRNG, a clock that only moves when told to, an in-memory serial transport.

use std::collections::VecDeque;
use std::io;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use viwo_core::time::Clock;
use viwo_drivers::transport::{Connector, Transport};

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

/// A clock that moves only when the target advances it, or when a driver sleeps on it
/// (the sleep jumps to the deadline, so nothing ever blocks).
#[derive(Debug, Default)]
pub struct FuzzClock {
    now_ns: AtomicU64,
}

impl FuzzClock {
    /// A clock at `t0_ns`.
    pub fn new(t0_ns: u64) -> Arc<FuzzClock> {
        Arc::new(FuzzClock {
            now_ns: AtomicU64::new(t0_ns),
        })
    }

    /// Moves the clock forward by `dt_ns` (saturating).
    pub fn advance(&self, dt_ns: u64) {
        let now = self.now_ns.load(Ordering::SeqCst);
        self.now_ns
            .store(now.saturating_add(dt_ns), Ordering::SeqCst);
    }
}

impl Clock for FuzzClock {
    fn now_ns(&self) -> u64 {
        self.now_ns.load(Ordering::SeqCst)
    }

    fn sleep_until_ns(&self, t_ns: u64) {
        self.now_ns.fetch_max(t_ns, Ordering::SeqCst);
    }
}

/// One step of a scripted serial link.
#[derive(Debug, Clone)]
pub enum Read {
    /// These bytes arrive after `dt_ns`.
    Bytes {
        /// Time since the previous read, ns.
        dt_ns: u64,
        /// The bytes.
        bytes: Vec<u8>,
    },
    /// The port fails (unplugged): the driver's link reconnects.
    Unplug,
}

#[derive(Debug, Default)]
struct Feed {
    reads: VecDeque<Read>,
    written: u64,
}

fn lock(feed: &Mutex<Feed>) -> MutexGuard<'_, Feed> {
    feed.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Opens [`MemTransport`]s that replay a script of reads: the production serial
/// drivers run on it unchanged (they are generic over [`Connector`]).
#[derive(Debug, Clone)]
pub struct MemConnector {
    feed: Arc<Mutex<Feed>>,
    clock: Arc<FuzzClock>,
}

impl MemConnector {
    /// A connector replaying `reads`, advancing `clock` as the bytes arrive.
    pub fn new(reads: Vec<Read>, clock: Arc<FuzzClock>) -> Self {
        MemConnector {
            feed: Arc::new(Mutex::new(Feed {
                reads: reads.into(),
                written: 0,
            })),
            clock,
        }
    }

    /// Whether the script was read to its end.
    pub fn done(&self) -> bool {
        lock(&self.feed).reads.is_empty()
    }

    /// Bytes the driver wrote.
    pub fn written(&self) -> u64 {
        lock(&self.feed).written
    }
}

impl Connector for MemConnector {
    type Transport = MemTransport;

    fn connect(&mut self) -> io::Result<MemTransport> {
        Ok(MemTransport {
            feed: self.feed.clone(),
            clock: self.clock.clone(),
        })
    }

    fn port(&self) -> &str {
        "fuzz"
    }
}

/// The transport of [`MemConnector`].
#[derive(Debug)]
pub struct MemTransport {
    feed: Arc<Mutex<Feed>>,
    clock: Arc<FuzzClock>,
}

impl Transport for MemTransport {
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        let mut feed = lock(&self.feed);
        match feed.reads.pop_front() {
            None => {
                // Nothing more will come: the read times out.
                self.clock
                    .advance(u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX));
                Ok(0)
            }
            Some(Read::Unplug) => Err(io::Error::new(
                io::ErrorKind::BrokenPipe,
                "fuzz: port unplugged",
            )),
            Some(Read::Bytes { dt_ns, mut bytes }) => {
                self.clock.advance(dt_ns);
                let n = bytes.len().min(buf.len());
                buf[..n].copy_from_slice(&bytes[..n]);
                if n < bytes.len() {
                    // The rest arrives with the next read, at once.
                    let rest = bytes.split_off(n);
                    feed.reads.push_front(Read::Bytes {
                        dt_ns: 0,
                        bytes: rest,
                    });
                }
                Ok(n)
            }
        }
    }

    fn write_all(&mut self, data: &[u8]) -> io::Result<()> {
        lock(&self.feed).written += data.len() as u64;
        Ok(())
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
pub fn serial_script(data: &[u8], max_chunk: usize, max_gap_ns: u64) -> Vec<Read> {
    let mut rng = Rng::new(hash(data));
    let mut reads = Vec::new();
    let mut rest = data;
    while !rest.is_empty() {
        if rng.one_in(64) {
            reads.push(Read::Unplug);
        }
        let n = rng.range(1, max_chunk).min(rest.len());
        let (chunk, tail) = rest.split_at(n);
        reads.push(Read::Bytes {
            dt_ns: rng.below(max_gap_ns + 1),
            bytes: chunk.to_vec(),
        });
        rest = tail;
    }
    reads
}
