//! viwo-core: the pieces every other crate shares.
//!
//! - [`time`]: the injected [`time::Clock`] (host monotonic nanoseconds), a production
//!   [`time::MonotonicClock`] and a manually advanced [`time::SimClock`].
//! - [`component`]: the lifecycle every component follows.
//! - [`timesync`]: device clock → host monotonic time ([`timesync::ClockTranslator`]:
//!   counter unwrapping, reset detection, one-way lower hull, two-way pings).
//! - [`tf`]: the tree of coordinate frames ([`tf::TfTree`]: static and time-stamped
//!   transforms, REP-103/REP-105 conventions).
//! - [`tum`]: TUM trajectory lines, the format of every trajectory viwo writes.
//! - `image` (cargo feature `image`): the JPEG → RGB8 decoder of the camera drivers and
//!   the field log.
//!
//! Nothing outside this crate reads the operating system's clocks (enforced by
//! `clippy.toml`), so every component can be driven by simulated time in tests and replay.

pub mod component;
pub mod config;
#[cfg(feature = "image")]
pub mod image;
pub mod tf;
pub mod time;
pub mod timesync;
pub mod tum;

pub use component::{Component, Progress};
pub use config::ConfigProblem;
pub use tf::{TfError, TfTree};
pub use time::{Clock, MonotonicClock, SimClock};
pub use timesync::{ClockTranslator, Stamp, TimeSyncError, TranslatorConfig};
