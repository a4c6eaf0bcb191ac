//! `viwo delay TOPIC [--duration S]` (like `ros2 topic delay`): how old each message is
//! when it arrives, on the one host clock (CLOCK_MONOTONIC) that stamps every sample:
//! receive time minus the message's stamp ([`viwo_bus::Message::stamp_ns`]), as
//! p50/p90/p99/max, with the messages lost and duplicated by sequence number.

use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Result, bail};
use viwo_bus::{Message, TopicFn};
use viwo_core::time::{Clock, MonotonicClock};

use crate::bus_tools::{Listened, listen, open_bus, with_topic};

/// `viwo delay`.
#[derive(Debug, clap::Args)]
pub struct DelayArgs {
    /// Topic with a host-time stamp (every topic but `tf_static`, `camera_info` and
    /// `sim/truth`).
    #[arg(value_parser = stamped_topics())]
    topic: String,
    /// Measure this long, then print the result and exit (default: until Ctrl-C).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Print the result as one JSON object instead of text (the per-second lines are
    /// left out).
    #[arg(long)]
    json: bool,
}

/// The topics whose messages carry a stamp, for the argument's parser.
fn stamped_topics() -> clap::builder::PossibleValuesParser {
    clap::builder::PossibleValuesParser::new(stamped_names())
}

/// The topics whose messages carry a stamp.
fn stamped_names() -> Vec<&'static str> {
    struct Stamped(Vec<&'static str>);
    impl viwo_bus::TopicVisitor for Stamped {
        fn visit<T: Message>(&mut self) {
            if T::STAMPED {
                self.0.push(T::TOPIC.name);
            }
        }
    }
    let mut names = Stamped(Vec::new());
    viwo_bus::for_each_topic(&mut names);
    names.0
}

/// Delays of a run, ns (receive − stamp; negative if a stamp is ahead of the clock).
#[derive(Debug, Clone, Default)]
pub struct Delays {
    /// Every delay, ns, in arrival order.
    pub ns: Vec<i64>,
    /// Messages missing by sequence number.
    pub lost: u64,
    /// Messages whose sequence number was not newer than the last one.
    pub duplicated: u64,
    last_seq: Option<u64>,
}

impl Delays {
    /// Delays `ns` (no sequence numbers).
    pub fn from_ns(ns: Vec<i64>) -> Delays {
        Delays {
            ns,
            ..Delays::default()
        }
    }

    fn add(&mut self, delay_ns: i64, seq: Option<u64>) {
        self.ns.push(delay_ns);
        if let Some(s) = seq {
            match self.last_seq {
                Some(last) if s <= last => self.duplicated += 1,
                Some(last) => self.lost += s - last - 1,
                None => {}
            }
            if self.last_seq.is_none_or(|last| s > last) {
                self.last_seq = Some(s);
            }
        }
    }

    /// (p50, p90, p99, max) in ns; zeros when empty.
    pub fn percentiles(&self) -> [i64; 4] {
        if self.ns.is_empty() {
            return [0; 4];
        }
        let mut v = self.ns.clone();
        v.sort_unstable();
        let at = |q: f64| v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
        [at(0.5), at(0.9), at(0.99), v[v.len() - 1]]
    }
}

/// `viwo delay TOPIC [--duration S] [--json]`.
pub fn run(ns: &str, args: &DelayArgs, stop: Arc<AtomicBool>) -> Result<()> {
    struct Delay<'a>(&'a str, &'a DelayArgs, Arc<AtomicBool>);
    impl TopicFn for Delay<'_> {
        type Output = Result<()>;
        fn call<T: Message>(self) -> Result<()> {
            delay_t::<T>(self.0, self.1, self.2)
        }
    }
    with_topic(&args.topic, Delay(ns, args, stop))
}

fn ms(ns: i64) -> f64 {
    ns as f64 * 1e-6
}

fn delay_t<T: Message>(ns: &str, args: &DelayArgs, stop: Arc<AtomicBool>) -> Result<()> {
    let name = args.topic.as_str();
    if !T::STAMPED {
        bail!("{name}: its messages carry no stamp (a latched table); no delay to measure");
    }
    let clock = MonotonicClock::new();
    let bus = open_bus(ns, "delay")?;
    let sub = bus.subscriber::<T>()?;
    let mut total = Delays::default();
    let mut window = Delays::default();
    let mut out = std::io::stdout().lock();
    // (what was queued before we started, history, is old by design: not counted)
    let start = listen(&sub, &clock, args.duration, &stop, |l| {
        match l {
            Listened::Batch(sub) => {
                while let Some(m) = sub.recv_sample()? {
                    // the receive time of this message, not of the batch
                    let t = clock.now_ns();
                    let Some(stamp) = m.stamp_ns() else { continue };
                    let d = t as i64 - stamp as i64;
                    total.add(d, m.seq());
                    window.add(d, m.seq());
                }
            }
            Listened::Second => {
                if !args.json {
                    if window.ns.is_empty() {
                        writeln!(out, "{name}: no new messages")?;
                    } else {
                        let [p50, p90, p99, max] = window.percentiles();
                        writeln!(
                            out,
                            "{name}: delay p50 {:.3} ms, p90 {:.3} ms, p99 {:.3} ms, max \
                             {:.3} ms (last {} messages; total {}, lost {}, duplicated {})",
                            ms(p50),
                            ms(p90),
                            ms(p99),
                            ms(max),
                            window.ns.len(),
                            total.ns.len(),
                            total.lost,
                            total.duplicated
                        )?;
                    }
                }
                window = Delays {
                    last_seq: window.last_seq,
                    ..Delays::default()
                };
            }
        }
        Ok(())
    })?;
    let secs = clock.now_ns().saturating_sub(start) as f64 * 1e-9;
    let [p50, p90, p99, max] = total.percentiles();
    if args.json {
        let v = serde_json::json!({
            "topic": name,
            "seconds": secs,
            "messages": total.ns.len(),
            "lost": total.lost,
            "duplicated": total.duplicated,
            "p50_ms": ms(p50),
            "p90_ms": ms(p90),
            "p99_ms": ms(p99),
            "max_ms": ms(max),
        });
        writeln!(out, "{v}")?;
    } else {
        writeln!(
            out,
            "{name}: {} messages in {secs:.1} s: delay p50 {:.3} ms, p90 {:.3} ms, p99 {:.3} ms, \
             max {:.3} ms; lost {}, duplicated {}",
            total.ns.len(),
            ms(p50),
            ms(p90),
            ms(p99),
            ms(max),
            total.lost,
            total.duplicated
        )?;
    }
    if total.ns.is_empty() {
        bail!("{name}: no messages in {secs:.1} s (is viwod running in namespace '{ns}'?)");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn percentiles_lost_and_duplicated() {
        let mut d = Delays::default();
        for (i, seq) in [1u64, 2, 3, 5, 5, 6, 4, 7].iter().enumerate() {
            d.add(i as i64 * 1_000_000, Some(*seq));
        }
        assert_eq!(d.lost, 1, "4 came after 5: lost once, then a duplicate");
        assert_eq!(d.duplicated, 2, "the second 5 and the late 4");
        assert_eq!(
            d.percentiles(),
            [4_000_000, 6_000_000, 7_000_000, 7_000_000]
        );
        assert_eq!(Delays::default().percentiles(), [0; 4]);
    }

    #[test]
    fn the_stamped_topics_are_the_ones_that_carry_a_stamp() {
        let names: Vec<String> = stamped_names().iter().map(|n| n.to_string()).collect();
        for t in [
            "imu",
            "wheel",
            "odom_combined",
            "visual_pose",
            "camera",
            "tf",
        ] {
            assert!(names.contains(&t.to_string()), "{t} in {names:?}");
        }
        for t in ["tf_static", "camera_info", "sim/truth"] {
            assert!(!names.contains(&t.to_string()), "{t} in {names:?}");
        }
    }
}
