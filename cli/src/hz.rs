//! `viwo hz TOPIC [--duration S]`: the rate of a topic, and messages lost by sequence.

use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Result, bail};
use viwo_bus::{Message, TopicFn};
use viwo_core::time::{Clock, MonotonicClock};

use crate::bus_tools::{Listened, listen, open_bus, with_topic};

/// `viwo hz`.
#[derive(Debug, clap::Args)]
pub struct HzArgs {
    /// Topic (`viwo topics` lists what the bus has).
    #[arg(value_parser = crate::topic_names())]
    topic: String,
    /// Measure this long, then print the result and exit (default: until Ctrl-C).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
}

/// Rate statistics of a topic.
#[derive(Debug, Clone, Default)]
pub struct RateStats {
    /// Messages received.
    pub count: u64,
    /// Receive time of the first message, ns.
    pub first_ns: u64,
    /// Receive time of the last message, ns.
    pub last_ns: u64,
    /// Messages missing according to the publisher's sequence numbers.
    pub lost: u64,
    last_seq: Option<u64>,
}

impl RateStats {
    fn add(&mut self, t_ns: u64, seq: Option<u64>) {
        if self.count == 0 {
            self.first_ns = t_ns;
        }
        self.count += 1;
        self.last_ns = t_ns;
        if let (Some(s), Some(last)) = (seq, self.last_seq)
            && s > last + 1
        {
            self.lost += s - last - 1;
        }
        if seq.is_some() {
            self.last_seq = seq;
        }
    }

    /// Average rate, Hz, from the first to the last message.
    pub fn rate_hz(&self) -> f64 {
        if self.count < 2 || self.last_ns <= self.first_ns {
            return 0.0;
        }
        (self.count - 1) as f64 * 1e9 / (self.last_ns - self.first_ns) as f64
    }
}

/// `viwo hz TOPIC [--duration S]`.
pub fn run(ns: &str, args: &HzArgs, stop: Arc<AtomicBool>) -> Result<()> {
    let (topic, duration) = (args.topic.as_str(), args.duration);
    struct Hz<'a>(&'a str, &'a str, Option<f64>, Arc<AtomicBool>);
    impl TopicFn for Hz<'_> {
        type Output = Result<()>;
        fn call<T: Message>(self) -> Result<()> {
            hz_t::<T>(self.0, self.1, self.2, self.3)
        }
    }
    with_topic(topic, Hz(ns, topic, duration, stop))
}

fn hz_t<T: Message>(
    ns: &str,
    name: &str,
    duration: Option<f64>,
    stop: Arc<AtomicBool>,
) -> Result<()> {
    let clock = MonotonicClock::new();
    let bus = open_bus(ns, "hz")?;
    let sub = bus.subscriber::<T>()?;
    let mut total = RateStats::default();
    let mut window = RateStats::default();
    let mut out = std::io::stdout().lock();
    // (samples queued before we started, history, would distort the rate: not counted)
    let start = listen(&sub, &clock, duration, &stop, |l| {
        match l {
            Listened::Batch(sub) => {
                let t = clock.now_ns();
                while let Some(m) = sub.recv_sample()? {
                    total.add(t, m.seq());
                    window.add(t, m.seq());
                }
            }
            Listened::Second => {
                if window.count >= 2 {
                    writeln!(
                        out,
                        "{name}: average rate {:.2} Hz (last {} messages, total {}, lost {})",
                        window.rate_hz(),
                        window.count,
                        total.count,
                        total.lost
                    )?;
                } else {
                    writeln!(out, "{name}: no new messages")?;
                }
                out.flush()?;
                window = RateStats::default();
            }
        }
        Ok(())
    })?;
    let secs = clock.secs_since(start);
    if total.count < 2 {
        writeln!(
            out,
            "{name}: no messages in {secs:.2} s (is viwod running in namespace '{ns}'?)"
        )?;
        bail!("no messages on {name}");
    }
    writeln!(
        out,
        "{name}: {:.2} Hz over {:.2} s ({} messages, {} lost)",
        total.rate_hz(),
        secs,
        total.count,
        total.lost
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_and_loss_from_sequence_numbers() {
        let mut r = RateStats::default();
        for (i, seq) in [1u64, 2, 3, 5, 6].iter().enumerate() {
            r.add(i as u64 * 5_000_000, Some(*seq));
        }
        assert_eq!(r.lost, 1);
        assert!((r.rate_hz() - 200.0).abs() < 1e-9);
    }
}
