//! What the bus commands (`viwo topics|echo|hz|status|tf|cmd|sim fault|snapshot`) share:
//! opening the bus from another process and dispatching on a topic's message type.
//! They read iceoryx2 like their ROS counterparts and sleep on the topics' events
//! between samples (no busy polling).

use anyhow::{Context, Result, bail};
use viwo_bus::{Bus, TopicFn};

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
