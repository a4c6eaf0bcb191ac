//! `viwo topics`, `viwo echo`, `viwo hz`, `viwo status`, `viwo sim fault`: the bus tools,
//! like their ROS counterparts, reading iceoryx2 from another process and sleeping on
//! the topics' events between samples (no busy polling).

use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use viwo_bus::{Bus, DeviceHealth, DeviceKind, Message, SimCommand, SimFault, TopicFn};
use viwo_core::time::{Clock, MonotonicClock};

/// `f.call::<T>()` for the message type of topic `name` (the bus's topic table), or
/// an error that lists the topics.
fn with_topic<F: TopicFn<Output = Result<()>>>(name: &str, f: F) -> Result<()> {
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

fn open_bus(ns: &str, what: &str) -> Result<Bus> {
    let name = format!("viwo-{what}-{}", std::process::id());
    Bus::open(&name, ns).with_context(|| format!("opening the bus in namespace '{ns}'"))
}

/// `viwo topics`.
pub fn topics(ns: &str) -> Result<()> {
    let services = viwo_bus::list_services(ns)?;
    let mut out = std::io::stdout().lock();
    if services.is_empty() {
        writeln!(
            out,
            "no topics in namespace '{ns}' (is viwod running? it uses $VIWO_NAMESPACE too)"
        )?;
        return Ok(());
    }
    writeln!(
        out,
        "{:<14} {:<26} {:<22} {:>5}",
        "TOPIC", "SERVICE", "TYPE", "NODES"
    )?;
    for s in services {
        let desc = s
            .topic
            .and_then(viwo_bus::topic_by_name)
            .map(|t| t.description)
            .unwrap_or("");
        writeln!(
            out,
            "{:<14} {:<26} {:<22} {:>5}  {}",
            s.topic.unwrap_or("?"),
            s.service,
            s.type_name,
            s.nodes,
            desc
        )?;
    }
    Ok(())
}

/// `viwo echo TOPIC`.
pub fn echo(ns: &str, topic: &str, count: Option<u64>, stop: Arc<AtomicBool>) -> Result<()> {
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
pub fn hz(ns: &str, topic: &str, duration: Option<f64>, stop: Arc<AtomicBool>) -> Result<()> {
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
    // Samples queued before we started (history) would distort the rate.
    while sub.recv_sample()?.is_some() {}
    let start = clock.now_ns();
    let end = duration.map(|d| start + (d * 1e9) as u64);
    let mut total = RateStats::default();
    let mut window = RateStats::default();
    let mut next_print = start + 1_000_000_000;
    let mut out = std::io::stdout().lock();
    while !stop.load(Ordering::Relaxed) {
        let now = clock.now_ns();
        if end.is_some_and(|e| now >= e) {
            break;
        }
        let left = end.map(|e| e - now).unwrap_or(u64::MAX).min(200_000_000);
        sub.wait(Duration::from_nanos(left))?;
        let t = clock.now_ns();
        while let Some(m) = sub.recv_sample()? {
            total.add(t, m.seq());
            window.add(t, m.seq());
        }
        if t >= next_print {
            next_print += 1_000_000_000;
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

/// `viwo status`: the latest health of every device as a table.
pub fn status(ns: &str, wait_s: f64) -> Result<()> {
    let clock = MonotonicClock::new();
    let bus = open_bus(ns, "status")?;
    let sub = bus.subscriber::<DeviceHealth>()?;
    let threads = bus.subscriber::<viwo_bus::ThreadHealth>()?;
    let system = bus.subscriber::<viwo_bus::SystemHealth>()?;
    let mut latest = std::collections::BTreeMap::new();
    let mut thread_latest = std::collections::BTreeMap::new();
    let mut sys = None;
    let end = clock.now_ns() + (wait_s * 1e9) as u64;
    while clock.now_ns() < end {
        while let Some(h) = sub.recv()? {
            latest.insert(h.device, h);
        }
        while let Some(t) = threads.recv()? {
            thread_latest.insert(t.name.as_str().to_string(), t);
        }
        while let Some(s) = system.recv()? {
            sys = Some(s);
        }
        sub.wait(Duration::from_millis(100))?;
    }
    let mut out = std::io::stdout().lock();
    if let Some(s) = &sys {
        writeln!(
            out,
            "viwod: up {:.0} s, {}, threads {}/{} alive, devices {}/{} streaming{}",
            s.uptime_s,
            if s.healthy != 0 {
                "healthy"
            } else {
                "UNHEALTHY"
            },
            s.threads_alive,
            s.threads_total,
            s.devices_streaming,
            s.devices_total,
            if s.sim != 0 {
                " (simulated devices)"
            } else {
                ""
            }
        )?;
    }
    if latest.is_empty() {
        writeln!(
            out,
            "no health reports in {wait_s:.1} s (is viwod running in namespace '{ns}'?)"
        )?;
        bail!("no health reports");
    }
    writeln!(
        out,
        "{:<7} {:<13} {:>8} {:>9} {:>6} {:>8} {:>7} {:>6} {:>6} {:>6} {:>9} {:>11} {:>8} {:>7}  PORT / LAST ERROR",
        "DEVICE",
        "STATE",
        "RATE Hz",
        "FRAMES",
        "CRC",
        "FRAMING",
        "RESYNC",
        "DROPS",
        "STALLS",
        "DISC",
        "AGE ms",
        "OFFSET ms",
        "SKEW ppm",
        "σ µs",
    )?;
    for h in latest.values() {
        // age of the newest sample when the driver sent this report
        let age = if h.last_sample_age_ns == u64::MAX {
            "-".to_string()
        } else {
            format!("{:.0}", h.last_sample_age_ns as f64 / 1e6)
        };
        writeln!(
            out,
            "{:<7} {:<13} {:>8.1} {:>9} {:>6} {:>8} {:>7} {:>6} {:>6} {:>6} {:>9} {:>11.3} {:>8.1} {:>7.1}  {} {}",
            h.kind().name(),
            h.link_state().name(),
            h.rate_hz,
            h.frames,
            h.crc_errors,
            h.framing_errors,
            h.resyncs,
            h.drops,
            h.stalls,
            h.disconnects,
            age,
            h.clock_offset_ns as f64 / 1e6,
            h.clock_skew_ppm,
            h.clock_uncertainty_ns / 1e3,
            h.port.as_str(),
            h.last_error.as_str()
        )?;
    }
    if !thread_latest.is_empty() {
        let now = clock.now_ns();
        writeln!(out)?;
        writeln!(
            out,
            "{:<10} {:<9} {:>12} {:>12} {:>8} {:>14}",
            "THREAD", "STATE", "ITERATIONS", "WORKED", "ERRORS", "LAST REPORT s"
        )?;
        for t in thread_latest.values() {
            writeln!(
                out,
                "{:<10} {:<9} {:>12} {:>12} {:>8} {:>14.1}",
                t.name.as_str(),
                viwo_bus::ThreadState::from_u8(t.state).name(),
                t.iterations,
                t.worked,
                t.errors,
                now.saturating_sub(t.t_host_ns) as f64 / 1e9
            )?;
        }
    }
    Ok(())
}

/// `viwo sim fault DEVICE FAULT [--param N]`.
pub fn sim_fault(ns: &str, device: &str, fault: &str, param: u32) -> Result<()> {
    let device = match device {
        "imu" => DeviceKind::Imu,
        "wheel" | "stm32" => DeviceKind::Wheel,
        "all" => DeviceKind::Unknown,
        other => bail!("unknown device '{other}' (imu, stm32, all)"),
    };
    let Some(f) = SimFault::ALL.iter().find(|f| f.name() == fault) else {
        bail!(
            "unknown fault '{fault}'; faults: {}",
            SimFault::ALL
                .iter()
                .map(|f| f.name())
                .collect::<Vec<_>>()
                .join(", ")
        );
    };
    let bus = open_bus(ns, "sim")?;
    let client = bus.client::<SimCommand>()?;
    let cmd = SimCommand {
        seq: u64::from(std::process::id()),
        param,
        device: device as u8,
        fault: *f as u8,
        reserved: [0; 2],
    };
    match client.call(&cmd, Duration::from_secs(2))? {
        None => bail!("no simulator answered on {ns}/sim/control (is `viwod --sim` running?)"),
        Some(ack) if ack.devices == 0 => bail!("the simulator rejected {}", f.name()),
        Some(_) => {}
    }
    println!(
        "sent {} to {}",
        f.name(),
        if device == DeviceKind::Unknown {
            "all devices"
        } else {
            device.name()
        }
    );
    Ok(())
}

/// `viwo tf`: the frame tree as the daemon publishes it (static mounts and the latest
/// time-stamped transforms), with each edge's translation and roll/pitch/yaw.
pub fn tf(ns: &str, wait_s: f64) -> Result<()> {
    use viwo_bus::{DynamicTransform, StaticTransform};
    use viwo_core::tf::TfTree;
    let clock = MonotonicClock::new();
    let bus = open_bus(ns, "tf")?;
    let statics = bus.subscriber::<StaticTransform>()?;
    let dynamic = bus.subscriber::<DynamicTransform>()?;
    let mut tree = TfTree::new(Default::default());
    let mut latest = std::collections::BTreeMap::new();
    let end = clock.now_ns() + (wait_s * 1e9) as u64;
    let mut problems = Vec::new();
    while clock.now_ns() < end {
        while let Some(StaticTransform(m)) = statics.recv()? {
            if let Err(e) = viwod::tf::apply(&mut tree, &m) {
                problems.push(e.to_string());
            }
            latest.insert(
                (m.parent.as_str().to_string(), m.child.as_str().to_string()),
                m,
            );
        }
        while let Some(DynamicTransform(m)) = dynamic.recv()? {
            if let Err(e) = viwod::tf::apply(&mut tree, &m) {
                problems.push(e.to_string());
            }
            latest.insert(
                (m.parent.as_str().to_string(), m.child.as_str().to_string()),
                m,
            );
        }
        dynamic.wait(Duration::from_millis(100))?;
    }
    let mut out = std::io::stdout().lock();
    if latest.is_empty() {
        writeln!(
            out,
            "no transforms in {wait_s:.1} s (is viwod running in namespace '{ns}'?)"
        )?;
        bail!("no transforms");
    }
    write!(out, "{tree}")?;
    writeln!(out)?;
    writeln!(
        out,
        "{:<28} {:<28} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}  kind",
        "PARENT", "CHILD", "x m", "y m", "z m", "roll°", "pitch°", "yaw°"
    )?;
    for ((p, c), m) in &latest {
        let iso = viwod::tf::isometry(m);
        let (r, pi, y) = iso.rotation.euler_angles();
        let t = iso.translation.vector;
        writeln!(
            out,
            "{p:<28} {c:<28} {:>8.3} {:>8.3} {:>8.3} {:>8.2} {:>8.2} {:>8.2}  {}",
            t.x,
            t.y,
            t.z,
            r.to_degrees(),
            pi.to_degrees(),
            y.to_degrees(),
            if m.is_static != 0 {
                "static"
            } else {
                "dynamic"
            }
        )?;
    }
    for p in problems {
        writeln!(out, "warning: {p}")?;
    }
    Ok(())
}

/// `viwo cmd wheels`: publishes wheel commands on `wheel_cmd`; with `for_s` > 0 repeats
/// them at `rate_hz` and ends with a zero-speed command.
pub fn cmd_wheels(
    ns: &str,
    wheels_rad_s: [f32; 2],
    ttl_ms: u16,
    for_s: f64,
    rate_hz: f64,
    stop: Arc<AtomicBool>,
) -> Result<()> {
    anyhow::ensure!(
        wheels_rad_s.iter().all(|w| w.is_finite()),
        "wheel speeds must be numbers"
    );
    anyhow::ensure!(ttl_ms > 0, "--ttl-ms must be > 0");
    anyhow::ensure!(
        rate_hz > 0.0 && rate_hz.is_finite(),
        "--rate-hz must be > 0"
    );
    let clock = MonotonicClock::new();
    let bus = open_bus(ns, "cmd")?;
    let publisher = bus.publisher::<viwo_bus::WheelCommandMsg>()?;
    // Give viwod's wheel thread a moment to connect to this new publisher.
    std::thread::sleep(std::time::Duration::from_millis(200));
    let end = clock.now_ns() + (for_s.max(0.0) * 1e9) as u64;
    let period = (1e9 / rate_hz) as u64;
    let mut seq: u8 = 0;
    let mut send = |w: [f32; 2]| -> Result<()> {
        seq = seq.wrapping_add(1);
        publisher.publish(&viwo_bus::WheelCommandMsg {
            t_host_ns: clock.now_ns(),
            left_rad_s: w[0],
            right_rad_s: w[1],
            ttl_ms,
            seq,
            // One sender holds the wheels at a time (`[stm32.commands] lease_ms`).
            source: std::process::id(),
            ..Default::default()
        })?;
        Ok(())
    };
    let mut sent = 0u64;
    loop {
        send(wheels_rad_s)?;
        sent += 1;
        let next = clock.now_ns() + period;
        if next >= end || stop.load(Ordering::Relaxed) {
            break;
        }
        clock.sleep_until_ns(next);
    }
    if for_s > 0.0 {
        send([0.0, 0.0])?;
        sent += 1;
    }
    println!(
        "sent {sent} wheel command(s) on {ns}/wheel_cmd (left {} rad/s, right {} rad/s, TTL {ttl_ms} ms)",
        wheels_rad_s[0], wheels_rad_s[1]
    );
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
