//! The motor command path: `wheel_cmd` topic → STM32, in the wheel reader's thread.
//!
//! [`Commanded`] wraps the STM32 driver (serial or CAN): before each `process` step it
//! drains the `wheel_cmd` subscriber and forwards every command that is still within
//! its TTL ([`command_for_mcu`]: clamped, TTL shortened by the transit time). The MCU
//! stops the wheels by itself when the TTL runs out, so a planner that dies or a
//! daemon that stops leaves the robot standing; on `stop` the driver sends an explicit
//! stop command as well. Rejected commands are counted and logged (rate-limited).

use std::sync::Arc;

use viwo_bus::{Subscriber, WheelCommandMsg};
use viwo_core::component::{Component, Progress};
use viwo_core::time::Clock;
use viwo_drivers::DriverError;
use viwo_drivers::stm32_session::{CommandLimits, WheelCommandSink, command_for_mcu};

/// Counters of the command path.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CommandCounters {
    /// Commands written to the MCU.
    pub forwarded: u64,
    /// Commands dropped (stale, not finite, TTL 0).
    pub rejected: u64,
    /// Commands whose write failed (link down).
    pub failed: u64,
}

/// Where commands come from (the `wheel_cmd` subscriber; a queue in tests).
pub trait CommandSource {
    /// The next pending command, if any.
    fn next_command(&mut self) -> Option<WheelCommandMsg>;
}

impl CommandSource for Subscriber<WheelCommandMsg> {
    fn next_command(&mut self) -> Option<WheelCommandMsg> {
        match self.recv() {
            Ok(m) => m,
            Err(e) => {
                tracing::warn!(error = %e, "wheel_cmd: receive failed");
                None
            }
        }
    }
}

impl CommandSource for std::collections::VecDeque<WheelCommandMsg> {
    fn next_command(&mut self) -> Option<WheelCommandMsg> {
        self.pop_front()
    }
}

/// The STM32 driver with the command path in front of it.
pub struct Commanded<D, S> {
    inner: D,
    source: S,
    clock: Arc<dyn Clock>,
    limits: CommandLimits,
    counters: CommandCounters,
}

impl<D, S> std::fmt::Debug for Commanded<D, S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Commanded")
            .field("limits", &self.limits)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

impl<D, S> Commanded<D, S>
where
    D: Component<Error = DriverError> + WheelCommandSink,
    S: CommandSource,
{
    /// Wraps `inner`; commands come from `source`.
    pub fn new(inner: D, source: S, clock: Arc<dyn Clock>, limits: CommandLimits) -> Self {
        Commanded {
            inner,
            source,
            clock,
            limits,
            counters: CommandCounters::default(),
        }
    }

    /// The command path's counters.
    pub fn counters(&self) -> CommandCounters {
        self.counters
    }

    /// The wrapped driver.
    pub fn inner(&self) -> &D {
        &self.inner
    }

    fn forward_pending(&mut self) {
        while let Some(msg) = self.source.next_command() {
            match command_for_mcu(&msg, self.clock.now_ns(), &self.limits) {
                Ok(cmd) => match self.inner.send_wheel_command(&cmd) {
                    Ok(()) => self.counters.forwarded += 1,
                    Err(e) => {
                        self.counters.failed += 1;
                        if self.counters.failed.is_power_of_two() {
                            tracing::warn!(error = %e, failed = self.counters.failed,
                                "wheel command not sent to the STM32");
                        }
                    }
                },
                Err(why) => {
                    self.counters.rejected += 1;
                    if self.counters.rejected.is_power_of_two() {
                        tracing::warn!(reason = %why, seq = msg.seq, rejected = self.counters.rejected,
                            "wheel command dropped");
                    }
                }
            }
        }
    }
}

impl<D, S> Component for Commanded<D, S>
where
    D: Component<Error = DriverError> + WheelCommandSink,
    S: CommandSource,
{
    type Error = DriverError;

    fn name(&self) -> &str {
        self.inner.name()
    }

    fn start(&mut self) -> Result<(), DriverError> {
        self.inner.start()
    }

    fn process(&mut self) -> Result<Progress, DriverError> {
        self.forward_pending();
        self.inner.process()
    }

    fn stop(&mut self) {
        // Commands still queued are dropped: the robot stops on shutdown.
        tracing::info!(
            forwarded = self.counters.forwarded,
            rejected = self.counters.rejected,
            failed = self.counters.failed,
            "wheel command path stopped"
        );
        self.inner.stop();
    }

    fn is_fatal(&self, err: &DriverError) -> bool {
        self.inner.is_fatal(err)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware_protocol::stm32::WheelCommand;
    use std::collections::VecDeque;
    use viwo_core::time::SimClock;

    #[derive(Default)]
    struct Fake {
        sent: Vec<WheelCommand>,
        link_up: bool,
        processed: u32,
    }

    impl Component for Fake {
        type Error = DriverError;
        fn name(&self) -> &str {
            "wheel"
        }
        fn start(&mut self) -> Result<(), DriverError> {
            Ok(())
        }
        fn process(&mut self) -> Result<Progress, DriverError> {
            self.processed += 1;
            Ok(Progress::Idle)
        }
        fn stop(&mut self) {}
    }

    impl WheelCommandSink for Fake {
        fn send_wheel_command(&mut self, cmd: &WheelCommand) -> Result<(), DriverError> {
            if !self.link_up {
                return Err(DriverError::Io {
                    port: "fake".into(),
                    what: "writing a WheelCommand",
                    source: std::io::Error::other("link down"),
                });
            }
            self.sent.push(*cmd);
            Ok(())
        }
    }

    fn msg(t: u64, seq: u8, ttl_ms: u16) -> WheelCommandMsg {
        WheelCommandMsg {
            t_host_ns: t,
            left_rad_s: 1.0,
            right_rad_s: 2.0,
            ttl_ms,
            seq,
            reserved: [0; 5],
        }
    }

    #[test]
    fn fresh_commands_are_forwarded_in_order_stale_ones_dropped() {
        let clock = Arc::new(SimClock::new(10_000_000_000));
        let q: VecDeque<_> = [
            msg(9_990_000_000, 1, 200),  // 10 ms old: forwarded, TTL 190
            msg(9_000_000_000, 2, 200),  // 1 s old: stale
            msg(10_000_000_000, 3, 100), // fresh
        ]
        .into();
        let fake = Fake {
            link_up: true,
            ..Default::default()
        };
        let mut c = Commanded::new(fake, q, clock, CommandLimits::default());
        c.process().unwrap();
        let sent: Vec<_> = c.inner().sent.iter().map(|m| (m.seq, m.ttl_ms)).collect();
        assert_eq!(sent, vec![(1, 190), (3, 100)]);
        assert_eq!(
            c.counters(),
            CommandCounters {
                forwarded: 2,
                rejected: 1,
                failed: 0
            }
        );
        assert_eq!(c.inner().processed, 1, "the driver still runs every step");
    }

    #[test]
    fn a_link_down_counts_failures_and_keeps_running() {
        let clock = Arc::new(SimClock::new(0));
        let q: VecDeque<_> = [msg(0, 1, 100), msg(0, 2, 100)].into();
        let mut c = Commanded::new(Fake::default(), q, clock, CommandLimits::default());
        assert!(c.process().is_ok());
        assert_eq!(c.counters().failed, 2);
        assert!(c.inner().sent.is_empty());
    }
}
