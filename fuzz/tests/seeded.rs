//! The fuzz targets on stable Rust, as `cargo test` (and so CI) runs them: for each
//! target, (a) every file of `corpus/<target>/` and `regressions/<target>/`, then (b) a
//! fixed-seed mutation loop over them (bit flips, byte inserts and deletes, interesting
//! values, splices of corpus entries, random lengths). Deterministic: the same inputs
//! every run.
//!
//! Each target runs in a child process (this test binary again, `VIWO_FUZZ_WORKER` set)
//! that announces every input before running it, so that an abort no test can catch (a
//! huge allocation, a stack overflow) is still reported with its input. Allocations over
//! 2 GiB are refused (an abort), as libFuzzer's default `-malloc_limit_mb` reports them. A panic or an
//! abort fails the test naming the target, with the input in hex, written to
//! `target/fuzz-failures/<target>-<n>.bin` (copy it into `regressions/<target>/` to keep
//! it).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::alloc::{GlobalAlloc, Layout, System};
use std::backtrace::Backtrace;
use std::cell::RefCell;
use std::fmt::Write as _;
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Once;

use viwo_fuzz::input::Rng;

/// A crash whose regression input is committed but not fixed yet: its file is skipped in
/// (a), and in (b) a panic whose report (location, message) or an abort whose output
/// contains `signature` is counted and passed over. Remove the entry with the fix, so
/// that the regression runs again.
struct KnownOpen {
    target: &'static str,
    file: &'static str,
    signature: &'static str,
}

/// Open crashes, each reported with its fix to do (see the fuzz README).
const KNOWN_OPEN: &[KnownOpen] = &[
    // none: the eight crashes found so far are fixed; their inputs in `regressions/`
    // run as regression tests (fuzz/README.md, "Crashes found").
];

/// The largest single allocation a target may ask for, as libFuzzer's default
/// `-malloc_limit_mb` (2048): a larger one is refused, which aborts the worker with the
/// size and a backtrace ("memory allocation of N bytes failed"), reported as any abort.
/// Without the limit, a request of a few GB from a few bytes of input would succeed on
/// an overcommitting system and go unnoticed.
const MAX_ALLOCATION: usize = 2048 << 20;

/// The system allocator, refusing allocations beyond [`MAX_ALLOCATION`].
struct Limited;

// SAFETY: every call is forwarded to `System` with the caller's arguments, or answered
// with null, which `GlobalAlloc` allows for any request (allocation failure).
unsafe impl GlobalAlloc for Limited {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > MAX_ALLOCATION {
            return std::ptr::null_mut();
        }
        // SAFETY: the caller's contract for `alloc` is `System::alloc`'s.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > MAX_ALLOCATION {
            return std::ptr::null_mut();
        }
        // SAFETY: as `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > MAX_ALLOCATION {
            return std::ptr::null_mut();
        }
        // SAFETY: `ptr` was allocated by this allocator, that is by `System`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by this allocator, that is by `System`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Limited = Limited;

/// Mutated executions per target: the whole test took 17 s in the test profile on two
/// cores (of which `log_reader`'s restarts after the known-open aborts are about half);
/// keep it under 30 s.
fn executions(target: &str) -> usize {
    match target {
        "hi226" => 150_000,
        "stm32_serial" => 200_000,
        "can_frames" => 30_000,
        "log_reader" => 1_500,
        "map_db" => 10_000,
        "config" => 10_000,
        "slam_frames" => 4_000,
        "bus_samples" => 15_000,
        _ => 1_000,
    }
}

/// Longest mutated input.
const MAX_LEN: usize = 70 * 1024;

/// Set in the child process: the target it runs.
const WORKER_ENV: &str = "VIWO_FUZZ_WORKER";
/// Set in the child process: the first mutant it runs (after an abort, the next one).
const START_ENV: &str = "VIWO_FUZZ_START";
/// What the child prints before each input (the parent reads the last one).
const MARK: &str = "@@fuzz-input ";
/// What precedes a failure report.
const FAIL_MARK: &str = "@@fuzz-failure";

fn fuzz_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The files of `dir` by name (none if it does not exist).
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<(String, Vec<u8>)> = rd
        .filter_map(Result::ok)
        .filter(|e| e.path().is_file())
        .map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            (name, std::fs::read(e.path()).unwrap())
        })
        .collect();
    v.sort();
    v
}

fn is_known_open(target: &str, file: &str) -> bool {
    KNOWN_OPEN
        .iter()
        .any(|k| k.target == target && k.file == file)
}

fn known_open_crash(target: &str, report: &str) -> bool {
    KNOWN_OPEN
        .iter()
        .any(|k| k.target == target && report.contains(k.signature))
}

thread_local! {
    /// Where and why the last panic on this thread happened, with its backtrace.
    static LAST_PANIC: RefCell<(String, Option<Backtrace>)> = const { RefCell::new((String::new(), None)) };
}

/// Keeps each panic's location, message and (unresolved) backtrace for the report,
/// instead of printing it: known-open panics in the mutation loop stay quiet and cheap.
fn install_hook() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        panic::set_hook(Box::new(move |info| {
            let loc = info
                .location()
                .map(|l| format!("{}:{}:{}", l.file(), l.line(), l.column()))
                .unwrap_or_default();
            let msg = info
                .payload()
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| info.payload().downcast_ref::<String>().cloned())
                .unwrap_or_default();
            let bt = Backtrace::force_capture();
            LAST_PANIC.with(|p| *p.borrow_mut() = (format!("{loc}: {msg}"), Some(bt)));
        }));
    });
}

fn hex(data: &[u8]) -> String {
    let mut s = String::with_capacity(data.len() * 2);
    for b in data {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// Runs `input` through `f`: the panic's location and message if it panicked.
fn run_one(f: fn(&[u8]), input: &[u8]) -> Result<(), String> {
    match panic::catch_unwind(AssertUnwindSafe(|| f(input))) {
        Ok(()) => Ok(()),
        Err(_) => Err(LAST_PANIC.with(|p| p.borrow().0.clone())),
    }
}

/// `target/fuzz-failures/`.
fn failures_dir() -> PathBuf {
    // CARGO_TARGET_TMPDIR is `<target dir>/tmp`.
    Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .map_or_else(|| PathBuf::from("target"), Path::to_path_buf)
        .join("fuzz-failures")
}

/// Fails the test with the input, after writing it to `target/fuzz-failures/`.
fn fail(target: &str, n: usize, what: &str, input: &[u8], report: &str) -> ! {
    let dir = failures_dir();
    let file = dir.join(format!("{target}-{n}.bin"));
    let saved = std::fs::create_dir_all(&dir)
        .and_then(|()| std::fs::write(&file, input))
        .map_or_else(
            |e| format!("(not saved: {e})"),
            |()| file.display().to_string(),
        );
    let text = format!(
        "fuzz target `{target}` failed on {what} ({} bytes, saved to {saved}):\n{report}\n\
         input (hex): {}",
        input.len(),
        hex(input)
    );
    // The worker's panic hook prints nothing: the report goes to stderr, marked.
    eprintln!("{FAIL_MARK}\n{text}");
    panic!("{text}");
}

/// Values that often sit on a boundary.
const INTERESTING: [u64; 12] = [
    0,
    1,
    0x7F,
    0x80,
    0xFF,
    0x7FFF,
    0x8000,
    0xFFFF,
    0x7FFF_FFFF,
    0x8000_0000,
    0xFFFF_FFFF,
    u64::MAX,
];

/// One mutant of a corpus entry (or fresh random bytes).
fn mutant(rng: &mut Rng, corpus: &[Vec<u8>]) -> Vec<u8> {
    let mut v = if corpus.is_empty() || rng.one_in(8) {
        let n = rng.range(0, 512);
        (0..n).map(|_| rng.next_u64() as u8).collect()
    } else {
        corpus[rng.below(corpus.len() as u64) as usize].clone()
    };
    for _ in 0..rng.range(1, 6) {
        let len = v.len();
        let at = rng.below(len as u64 + 1) as usize;
        match rng.below(9) {
            0 if len > 0 => {
                let i = at.min(len - 1);
                v[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = at.min(len - 1);
                v[i] = rng.next_u64() as u8;
            }
            2 => {
                let n = rng.range(1, 8);
                for _ in 0..n {
                    v.insert(at, rng.next_u64() as u8);
                }
            }
            3 if len > 0 => {
                let n = rng.range(1, 8).min(len - at.min(len - 1));
                v.drain(at.min(len - 1)..at.min(len - 1) + n);
            }
            4 if len > 0 => {
                let value = INTERESTING[rng.below(INTERESTING.len() as u64) as usize];
                let width = [1, 2, 4, 8][rng.below(4) as usize];
                let i = at.min(len - 1);
                let bytes = if rng.one_in(2) {
                    value.to_le_bytes()
                } else {
                    value.to_be_bytes()
                };
                for (k, b) in bytes.iter().take(width).enumerate() {
                    if let Some(slot) = v.get_mut(i + k) {
                        *slot = *b;
                    }
                }
            }
            5 if !corpus.is_empty() => {
                // Splice: a piece of another entry, inserted or written over.
                let other = &corpus[rng.below(corpus.len() as u64) as usize];
                if !other.is_empty() {
                    let a = rng.below(other.len() as u64) as usize;
                    let b = (a + rng.range(1, 256)).min(other.len());
                    if rng.one_in(2) {
                        v.splice(at..at, other[a..b].iter().copied());
                    } else {
                        for (k, &x) in other[a..b].iter().enumerate() {
                            if let Some(slot) = v.get_mut(at + k) {
                                *slot = x;
                            }
                        }
                    }
                }
            }
            6 => {
                // A random length: cut, or grown with random bytes.
                let n = rng.range(0, len + 64);
                if n <= len {
                    v.truncate(n);
                } else {
                    v.extend((len..n).map(|_| rng.next_u64() as u8));
                }
            }
            7 if len > 1 => {
                // A chunk copied elsewhere.
                let a = rng.below(len as u64) as usize;
                let b = (a + rng.range(1, 64)).min(len);
                let chunk = v[a..b].to_vec();
                v.splice(at..at, chunk);
            }
            8 if len > 0 => {
                let i = at.min(len - 1);
                v[i] = v[i].wrapping_add(rng.range(1, 35) as u8).wrapping_sub(17);
            }
            _ => {}
        }
    }
    v.truncate(MAX_LEN);
    v
}

/// The committed inputs of a target, without the known-open ones.
fn committed(name: &str) -> Vec<(String, Vec<u8>)> {
    let dir = fuzz_dir();
    let corpus = files(&dir.join("corpus").join(name));
    assert!(!corpus.is_empty(), "fuzz/corpus/{name}/ is empty");
    let mut all = Vec::new();
    for (kind, list) in [
        ("corpus", corpus),
        ("regressions", files(&dir.join("regressions").join(name))),
    ] {
        for (file, data) in list {
            if is_known_open(name, &file) {
                eprintln!("{name}: {kind}/{name}/{file} skipped: known open crash");
            } else {
                all.push((format!("{kind}/{name}/{file}"), data));
            }
        }
    }
    all
}

/// The mutants of a target, in order: the `n`-th (from 1) is always the same.
struct Mutants {
    rng: Rng,
    seeds: Vec<Vec<u8>>,
}

impl Mutants {
    fn new(name: &str, committed: &[(String, Vec<u8>)]) -> Self {
        Mutants {
            rng: Rng::new(viwo_fuzz::input::hash(name.as_bytes())),
            seeds: committed.iter().map(|(_, d)| d.clone()).collect(),
        }
    }

    fn next(&mut self) -> Vec<u8> {
        mutant(&mut self.rng, &self.seeds)
    }
}

/// The child's work: (a) then (b) from mutant `start`, each input announced first.
fn work(name: &str, start: usize) {
    install_hook();
    let f = viwo_fuzz::target(name).unwrap_or_else(|| panic!("no fuzz target `{name}`"));
    let committed = committed(name);
    if start <= 1 {
        for (i, (what, data)) in committed.iter().enumerate() {
            println!("{MARK}c{i}");
            if let Err(msg) = run_one(f, data) {
                let bt = LAST_PANIC.with(|p| p.borrow_mut().1.take());
                let report = format!("  {msg}\n{}", bt.map(|b| b.to_string()).unwrap_or_default());
                fail(name, 0, what, data, &report);
            }
        }
    }
    let mut mutants = Mutants::new(name, &committed);
    for n in 1..=executions(name) {
        let input = mutants.next();
        if n < start {
            continue;
        }
        println!("{MARK}m{n}");
        if let Err(msg) = run_one(f, &input) {
            let bt = LAST_PANIC
                .with(|p| p.borrow_mut().1.take())
                .map(|b| b.to_string())
                .unwrap_or_default();
            let report = format!("  {msg}\n{bt}");
            if known_open_crash(name, &report) {
                println!("{MARK}p{n}");
                continue;
            }
            fail(name, n, &format!("mutant {n}"), &input, &report);
        }
    }
    println!("{MARK}done");
}

/// Runs the target in child processes: again after each known-open abort, from the
/// mutant after it.
fn supervise(name: &str) {
    let exe = std::env::current_exe().unwrap();
    let mut start = 1;
    let (mut aborts, mut panics) = (0, 0);
    loop {
        let out = Command::new(&exe)
            .args([name, "--exact", "--nocapture", "--test-threads=1"])
            .env(WORKER_ENV, name)
            .env(START_ENV, start.to_string())
            .env("RUST_BACKTRACE", "1")
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        let marks: Vec<&str> = stdout
            .lines()
            .filter_map(|l| l.find(MARK).map(|i| &l[i + MARK.len()..]))
            .collect();
        panics += marks.iter().filter(|m| m.starts_with('p')).count();
        let last = marks
            .iter()
            .rev()
            .find(|m| !m.starts_with('p'))
            .copied()
            .unwrap_or("");
        if out.status.success() {
            if last == "done" {
                eprintln!(
                    "{name}: {} mutants; known-open crashes passed over: {panics} panics, \
                     {aborts} aborts",
                    executions(name)
                );
                return;
            }
            panic!("fuzz target `{name}`: the worker ran no test:\n{stdout}\n{stderr}");
        }
        if let Some(i) = stderr.find(FAIL_MARK) {
            // A panic the worker caught and reported (the report has the input).
            panic!("{}", &stderr[i + FAIL_MARK.len()..]);
        }
        // An abort: the input announced last caused it.
        let committed = committed(name);
        let (n, what, input) = if let Some(i) = last.strip_prefix('c') {
            let i: usize = i.parse().unwrap();
            let (what, data) = committed[i].clone();
            (0, what, data)
        } else if let Some(n) = last.strip_prefix('m') {
            let n: usize = n.parse().unwrap();
            let mut mutants = Mutants::new(name, &committed);
            let input = (0..n).map(|_| mutants.next()).last().unwrap();
            (n, format!("mutant {n}"), input)
        } else {
            panic!(
                "fuzz target `{name}`: the worker died before its first input ({}):\n{stdout}\n{stderr}",
                out.status
            );
        };
        let report = format!("  the process died ({}):\n{stderr}", out.status);
        if n > 0 && known_open_crash(name, &stderr) {
            aborts += 1;
            start = n + 1;
            continue;
        }
        fail(name, n, &what, &input, &report);
    }
}

fn run_target(name: &str) {
    match std::env::var(WORKER_ENV) {
        Ok(w) if w == name => {
            let start = std::env::var(START_ENV)
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(1);
            work(name, start);
        }
        // In a worker, the other targets' tests do nothing.
        Ok(_) => {}
        Err(_) => supervise(name),
    }
}

macro_rules! seeded {
    ($($name:ident),* $(,)?) => {
        $(
            #[test]
            fn $name() {
                run_target(stringify!($name));
            }
        )*

        #[test]
        fn every_target_is_run_here() {
            let here = [$(stringify!($name)),*];
            let all: Vec<&str> = viwo_fuzz::TARGETS.iter().map(|(n, _)| *n).collect();
            assert_eq!(here.as_slice(), all.as_slice());
        }
    };
}

seeded!(
    hi226,
    stm32_serial,
    can_frames,
    log_reader,
    map_db,
    config,
    slam_frames,
    bus_samples,
);
