//! `viwo cmd wheels LEFT RIGHT`: commands to the robot, through viwod to the STM32.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Result;
use viwo_core::time::{Clock, MonotonicClock};

use crate::bus_tools::open_bus;

/// `viwo cmd`.
#[derive(Debug, clap::Subcommand)]
pub enum RobotCmd {
    /// Wheel speeds, rad/s (positive: forward), on the `wheel_cmd` topic. The STM32
    /// stops the wheels when the TTL passes without a newer command; with --for-s the
    /// command is repeated at --rate-hz until then (Ctrl-C sends a stop).
    Wheels {
        /// Left wheel, rad/s.
        #[arg(allow_negative_numbers = true)]
        left: f32,
        /// Right wheel, rad/s.
        #[arg(allow_negative_numbers = true)]
        right: f32,
        /// Time to live at the MCU, ms.
        #[arg(long, default_value_t = 300)]
        ttl_ms: u16,
        /// Keep sending for this long, s (default: once).
        #[arg(long, value_name = "S")]
        for_s: Option<f64>,
        /// Repeat rate with --for-s, Hz.
        #[arg(long, default_value_t = 10.0)]
        rate_hz: f64,
    },
}

/// `viwo cmd ...`.
pub fn run(ns: &str, cmd: &RobotCmd, stop: Arc<AtomicBool>) -> Result<()> {
    match *cmd {
        RobotCmd::Wheels {
            left,
            right,
            ttl_ms,
            for_s,
            rate_hz,
        } => wheels(
            ns,
            [left, right],
            ttl_ms,
            for_s.unwrap_or(0.0),
            rate_hz,
            stop,
        ),
    }
}

/// `viwo cmd wheels`: publishes wheel commands on `wheel_cmd`; with `for_s` > 0 repeats
/// them at `rate_hz` and ends with a zero-speed command.
fn wheels(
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
