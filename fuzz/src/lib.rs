//! viwo-fuzz: fuzz targets for the code that reads bytes from outside the process —
//! serial and CAN links, log files, map files, the configuration, camera frames and
//! other bus samples.
//!
//! Each target is a plain `fn(&[u8])` that must return for every input without
//! panicking, aborting or allocating without bound, deterministically (no wall clock,
//! no randomness but what the input seeds). Two drivers run them:
//!
//! * `tests/seeded.rs` (stable Rust, part of `cargo test`): the committed corpus
//!   (`corpus/<target>/`), the crash regressions (`regressions/<target>/`) and a
//!   fixed-seed mutation loop;
//! * `libfuzzer/` (cargo-fuzz, nightly): coverage-guided runs, `scripts/fuzz.sh`.
//!
//! Besides "no panic", the targets check the invariants the code documents (byte
//! accounting of the decoders, round trips of encodings, limits of forwarded wheel
//! commands, what `log recover` keeps): a broken invariant is a failed assertion, which
//! the fuzzers report like any panic.
//!
//! `seeds` writes the starting corpus with the crates' own encoders
//! (`cargo run -p viwo-fuzz --example make_corpus`).

pub mod bus;
pub mod can;
pub mod config;
pub mod frames;
pub mod input;
pub mod log;
pub mod map;
pub mod seeds;
pub mod serial;

/// The 64×48 camera of the targets that build a SLAM (`config`, `map_db`) and of the
/// seed map: small, so that a SLAM per input stays cheap.
pub fn small_camera() -> viwo_slam::Intrinsics {
    viwo_slam::Intrinsics {
        width: 64,
        height: 48,
        fx: 60.0,
        fy: 60.0,
        cx: 31.5,
        cy: 23.5,
        ..viwo_slam::Intrinsics::d435_640x480()
    }
}

pub use bus::bus_samples;
pub use can::can_frames;
pub use config::config;
pub use frames::slam_frames;
pub use log::log_reader;
pub use map::map_db;
pub use serial::{hi226, stm32_serial};

/// A fuzz target: any bytes in, returns (or panics: a finding).
pub type Target = fn(&[u8]);

/// A target run that reports how far it got.
pub type DepthRun = fn(&[u8]) -> Depth;

/// Every target by name (the names of `corpus/<name>/` and of the cargo-fuzz targets):
/// `&[(&str, fn(&[u8]))]`.
pub const TARGETS: &[(&str, Target)] = &[
    ("hi226", hi226),
    ("stm32_serial", stm32_serial),
    ("can_frames", can_frames),
    ("log_reader", log_reader),
    ("map_db", map_db),
    ("config", config),
    ("slam_frames", slam_frames),
    ("bus_samples", bus_samples),
];

/// The target called `name`.
pub fn target(name: &str) -> Option<Target> {
    TARGETS.iter().find(|(n, _)| *n == name).map(|(_, f)| *f)
}

/// How far one execution got: named counters (frames decoded, samples published,
/// filter outputs, ...). The tests use them to check that the corpus reaches deep.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Depth(pub Vec<(&'static str, u64)>);

impl Depth {
    /// Adds `n` to counter `key`.
    pub fn add(&mut self, key: &'static str, n: u64) {
        match self.0.iter_mut().find(|(k, _)| *k == key) {
            Some((_, v)) => *v += n,
            None => self.0.push((key, n)),
        }
    }

    /// Counter `key` (0 if never added to).
    pub fn get(&self, key: &str) -> u64 {
        self.0
            .iter()
            .find(|(k, _)| *k == key)
            .map_or(0, |(_, v)| *v)
    }
}

/// Every target's run with its [`Depth`], by name (same order as [`TARGETS`]).
pub const DEPTHS: &[(&str, DepthRun)] = &[
    ("hi226", serial::hi226_depth),
    ("stm32_serial", serial::stm32_serial_depth),
    ("can_frames", can::can_frames_depth),
    ("log_reader", log::log_reader_depth),
    ("map_db", map::map_db_depth),
    ("config", config::config_depth),
    ("slam_frames", frames::slam_frames_depth),
    ("bus_samples", bus::bus_samples_depth),
];

/// The run of target `name` with its [`Depth`].
pub fn depth(name: &str) -> Option<DepthRun> {
    DEPTHS.iter().find(|(n, _)| *n == name).map(|(_, f)| *f)
}
