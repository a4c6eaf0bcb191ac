//! `viwo echo TOPIC [-n N]`: every message of a topic as one JSON object per line.

use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Result;
use viwo_bus::{Message, TopicFn};

use crate::bus_tools::{open_bus, with_topic};

/// `viwo echo`.
#[derive(Debug, clap::Args)]
pub struct EchoArgs {
    /// Topic (`viwo topics` lists what the bus has).
    #[arg(value_parser = crate::topic_names())]
    topic: String,
    /// Stop after this many messages.
    #[arg(long, short = 'n')]
    count: Option<u64>,
}

/// `viwo echo TOPIC`.
pub fn run(ns: &str, args: &EchoArgs, stop: Arc<AtomicBool>) -> Result<()> {
    let EchoArgs { topic, count } = args;
    let (topic, count) = (topic.as_str(), *count);
    struct Echo<'a>(&'a str, Option<u64>, Arc<AtomicBool>);
    impl TopicFn for Echo<'_> {
        type Output = Result<()>;
        fn call<T: Message>(self) -> Result<()> {
            echo_t::<T>(self.0, self.1, self.2)
        }
    }
    with_topic(topic, Echo(ns, count, stop))
}

fn echo_t<T: Message>(ns: &str, count: Option<u64>, stop: Arc<AtomicBool>) -> Result<()> {
    let bus = open_bus(ns, "echo")?;
    let sub = bus.subscriber::<T>()?;
    let mut out = std::io::stdout().lock();
    let mut n = 0u64;
    while !stop.load(Ordering::Relaxed) {
        while let Some(m) = sub.recv_sample()? {
            serde_json::to_writer(&mut out, &*m)?;
            out.write_all(b"\n")?;
            n += 1;
            if count.is_some_and(|c| n >= c) {
                return Ok(());
            }
        }
        out.flush()?;
        sub.wait(Duration::from_millis(200))?;
    }
    Ok(())
}
