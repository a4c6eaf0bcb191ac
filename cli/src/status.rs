//! `viwo status`: the health of every device and thread as a table.

use std::io::Write;
use std::time::Duration;

use anyhow::{Result, bail};
use viwo_bus::DeviceHealth;
use viwo_core::time::{Clock, MonotonicClock};

use crate::bus_tools::open_bus;

/// `viwo status`.
#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// Listen this long for reports, s.
    #[arg(long, default_value_t = 1.5)]
    wait: f64,
}

/// `viwo status`: the latest health of every device as a table.
pub fn run(ns: &str, args: &StatusArgs) -> Result<()> {
    let wait_s = args.wait;
    let clock = MonotonicClock::new();
    let bus = open_bus(ns, "status")?;
    let sub = bus.subscriber::<DeviceHealth>()?;
    let threads = bus.subscriber::<viwo_bus::ThreadHealth>()?;
    let system = bus.subscriber::<viwo_bus::SystemHealth>()?;
    let view = bus.subscriber::<viwo_bus::ViewHealth>()?;
    let mut view_latest = None;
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
        while let Some(v) = view.recv()? {
            view_latest = Some(v);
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
    if let Some(v) = &view_latest {
        write_view(&mut out, v)?;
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

/// The live view's line, and one per client with its drops.
fn write_view(out: &mut impl Write, v: &viwo_bus::ViewHealth) -> std::io::Result<()> {
    writeln!(
        out,
        "view: ws://{}, {} client(s), {} messages sent, {} dropped for slow clients",
        v.listen.as_str(),
        v.clients,
        v.sent,
        v.dropped_total
    )?;
    for c in v.listed() {
        // (a dropped message was queued first, unless no room was found for it at all)
        let share = 100.0 * c.dropped as f64 / c.queued.max(1) as f64;
        writeln!(
            out,
            "  client {}: {} queued, {} dropped ({share:.1} % of them)",
            c.addr.as_str(),
            c.queued,
            c.dropped
        )?;
    }
    Ok(())
}
