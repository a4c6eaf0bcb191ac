//! What the bus commands (`viwo topics|echo|hz|status|tf|cmd|sim fault|snapshot`) share:
//! opening the bus from another process and dispatching on a topic's message type.
//! They read iceoryx2 like their ROS counterparts and sleep on the topics' events
//! between samples (no busy polling).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use viwo_bus::{Bus, TopicFn};
use viwo_core::time::{Clock, MonotonicClock};

/// `f.call::<T>()` for the message type of topic `name` (the bus's topic table), or
/// an error that lists the topics.
pub fn with_topic<F: TopicFn<Output = Result<()>>>(name: &str, f: F) -> Result<()> {
    viwo_bus::with_topic(name, f).unwrap_or_else(|| {
        bail!(
            "unknown topic '{name}'; known topics: {}",
            viwo_bus::TOPICS
                .iter()
                .map(|t| t.name)
                .collect::<Vec<_>>()
                .join(", ")
        )
    })
}

pub fn open_bus(ns: &str, what: &str) -> Result<Bus> {
    let name = format!("viwo-{what}-{}", std::process::id());
    Bus::open(&name, ns).with_context(|| format!("opening the bus in namespace '{ns}'"))
}

/// What [`listen`] hands its callback.
pub enum Listened<'a, T: viwo_bus::Message> {
    /// The subscriber may have samples: drain it.
    Batch(&'a viwo_bus::Subscriber<T>),
    /// A second has passed.
    Second,
}

/// The loop of `viwo hz` and `viwo delay`: drops what `sub` had queued before (history:
/// old by design), then until `duration` s have passed (none: until `stop`) calls `on`
/// with [`Listened::Batch`] whenever `sub` may have samples and with
/// [`Listened::Second`] once a second. Returns the start time, ns on `clock`.
pub fn listen<T: viwo_bus::Message>(
    sub: &viwo_bus::Subscriber<T>,
    clock: &MonotonicClock,
    duration: Option<f64>,
    stop: &AtomicBool,
    mut on: impl FnMut(Listened<'_, T>) -> Result<()>,
) -> Result<u64> {
    while sub.recv_sample()?.is_some() {}
    let start = clock.now_ns();
    let end = duration.map(|d| start + (d * 1e9) as u64);
    let mut next_print = start + 1_000_000_000;
    while !stop.load(Ordering::Relaxed) {
        let now = clock.now_ns();
        if end.is_some_and(|e| now >= e) {
            break;
        }
        let left = end.map(|e| e - now).unwrap_or(u64::MAX).min(200_000_000);
        sub.wait(Duration::from_nanos(left))?;
        on(Listened::Batch(sub))?;
        if clock.now_ns() >= next_print {
            next_print += 1_000_000_000;
            on(Listened::Second)?;
        }
    }
    Ok(start)
}
