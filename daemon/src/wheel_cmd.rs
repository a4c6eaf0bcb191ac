//! The motor command path: `wheel_cmd` topic → STM32, in the wheel reader's thread.
//!
//! [`Commanded`] wraps the STM32 driver (serial or CAN): before each `process` step it
//! drains the `wheel_cmd` subscriber and decides on every command
//! ([`CommandArbiter`]): within its TTL and not stamped in the future
//! ([`viwo_drivers::stm32_session::command_for_mcu`]: clamped, TTL shortened by the
//! transit time), from the source that holds the lease, its speed-up held to the
//! acceleration limit. The MCU stops the wheels by itself when the TTL runs out, so a
//! planner that dies or a daemon that stops leaves the robot standing; on `stop` the
//! driver sends an explicit stop command as well. Every command's fate goes onto
//! `wheel_cmd_fate` (and so into the field log); refusals are logged, rate-limited.

use std::sync::Arc;

use viwo_bus::{CommandFate, Publisher, Subscriber, WheelCommandFate, WheelCommandMsg};
use viwo_core::component::{Component, Progress};
use viwo_core::time::Clock;
use viwo_drivers::DriverError;
use viwo_drivers::stm32_session::{CommandArbiter, CommandLimits, WheelCommandSink};

/// Counters of the command path.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CommandCounters {
    /// Commands written to the MCU.
    pub forwarded: u64,
    /// Commands refused (stale, in the future, not finite, TTL 0, another source's lease).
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

/// Where the fates go (the `wheel_cmd_fate` publisher; a vector in tests).
pub trait FateSink {
    /// Reports one.
    fn fate(&mut self, f: &WheelCommandFate);
}

impl FateSink for Publisher<WheelCommandFate> {
    fn fate(&mut self, f: &WheelCommandFate) {
        if let Err(e) = self.publish(f) {
            tracing::debug!(error = %e, "wheel_cmd_fate");
        }
    }
}

impl FateSink for Arc<std::sync::Mutex<Vec<WheelCommandFate>>> {
    fn fate(&mut self, f: &WheelCommandFate) {
        if let Ok(mut v) = self.lock() {
            v.push(*f);
        }
    }
}

/// The STM32 driver with the command path in front of it.
pub struct Commanded<D, S> {
    inner: D,
    source: S,
    fates: Box<dyn FateSink>,
    clock: Arc<dyn Clock>,
    arbiter: CommandArbiter,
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
    /// Wraps `inner`; commands come from `source`, their fates go to `fates`.
    pub fn new(
        inner: D,
        source: S,
        fates: Box<dyn FateSink>,
        clock: Arc<dyn Clock>,
        limits: CommandLimits,
    ) -> Self {
        Commanded {
            inner,
            source,
            fates,
            clock,
            arbiter: CommandArbiter::new(limits),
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
            let now = self.clock.now_ns();
            let mut f = WheelCommandFate {
                t_host_ns: now,
                cmd_t_host_ns: msg.t_host_ns,
                left_rad_s: msg.left_rad_s,
                right_rad_s: msg.right_rad_s,
                source: msg.source,
                seq: msg.seq,
                ..WheelCommandFate::default()
            };
            match self.arbiter.admit(&msg, now) {
                Ok(a) => match self.inner.send_wheel_command(&a.cmd) {
                    Ok(()) => {
                        self.arbiter.sent(&a, now);
                        self.counters.forwarded += 1;
                        f.fate = CommandFate::Forwarded as u8;
                        f.sent_left_mrad_s = a.cmd.left_mrad_s;
                        f.sent_right_mrad_s = a.cmd.right_mrad_s;
                        f.ttl_ms = a.cmd.ttl_ms;
                        f.limited = a.limited;
                    }
                    Err(e) => {
                        self.counters.failed += 1;
                        f.fate = CommandFate::SendFailed as u8;
                        if self.counters.failed.is_power_of_two() {
                            tracing::warn!(error = %e, failed = self.counters.failed,
                                "wheel command not sent to the STM32");
                        }
                    }
                },
                Err(why) => {
                    self.counters.rejected += 1;
                    f.fate = why.fate() as u8;
                    if self.counters.rejected.is_power_of_two() {
                        tracing::warn!(reason = %why, seq = msg.seq, source = msg.source,
                            rejected = self.counters.rejected, "wheel command refused");
                    }
                }
            }
            f.forwarded = self.counters.forwarded;
            f.refused = self.counters.rejected;
            f.failed = self.counters.failed;
            f.lease_holder = self.arbiter.holder(now).unwrap_or(0);
            self.fates.fate(&f);
        }
    }
}

impl<D> Commanded<D, Subscriber<WheelCommandMsg>>
where
    D: Component<Error = DriverError> + WheelCommandSink,
{
    /// Wraps `inner` with the command path on `bus`: commands from `wheel_cmd`, their
    /// fates onto `wheel_cmd_fate` (the serial and the CAN wheel thread alike).
    pub fn on_bus(
        inner: D,
        bus: &viwo_bus::Bus,
        clock: Arc<dyn Clock>,
        limits: CommandLimits,
    ) -> Result<Self, viwo_bus::BusError> {
        let fates = bus.publisher::<WheelCommandFate>()?;
        Ok(Commanded::new(
            inner,
            bus.subscriber::<WheelCommandMsg>()?,
            Box::new(fates),
            clock,
            limits,
        ))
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
            ..Default::default()
        }
    }

    type Fates = Arc<std::sync::Mutex<Vec<WheelCommandFate>>>;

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
        let fates = Fates::default();
        let mut c = Commanded::new(
            fake,
            q,
            Box::new(fates.clone()),
            clock,
            CommandLimits::default(),
        );
        c.process().unwrap();
        let sent: Vec<_> = c.inner().sent.iter().map(|m| (m.seq, m.ttl_ms)).collect();
        assert_eq!(sent, vec![(1, 190), (3, 100)]);
        // Every command has its fate, the forwarded ones as sent.
        let f = fates.lock().unwrap().clone();
        let what: Vec<_> = f
            .iter()
            .map(|f| (f.seq, CommandFate::from_u8(f.fate)))
            .collect();
        assert_eq!(
            what,
            vec![
                (1, Some(CommandFate::Forwarded)),
                (2, Some(CommandFate::Stale)),
                (3, Some(CommandFate::Forwarded))
            ]
        );
        assert_eq!(
            (f[0].sent_left_mrad_s, f[0].sent_right_mrad_s, f[0].ttl_ms),
            (1000, 2000, 190)
        );
        assert_eq!((f[2].forwarded, f[2].refused, f[2].failed), (2, 1, 0));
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
        let fates = Fates::default();
        let mut c = Commanded::new(
            Fake::default(),
            q,
            Box::new(fates.clone()),
            clock,
            CommandLimits::default(),
        );
        assert!(c.process().is_ok());
        assert_eq!(c.counters().failed, 2);
        assert!(c.inner().sent.is_empty());
        let f = fates.lock().unwrap().clone();
        assert!(
            f.iter().all(|f| f.fate == CommandFate::SendFailed as u8),
            "{f:?}"
        );
    }

    #[test]
    fn a_second_sender_is_refused_while_the_first_holds_the_wheels() {
        let clock = Arc::new(SimClock::new(10_000_000_000));
        let from = |source: u32, seq: u8| WheelCommandMsg {
            source,
            ..msg(10_000_000_000, seq, 200)
        };
        let q: VecDeque<_> = [from(7, 1), from(9, 2), from(7, 3)].into();
        let fake = Fake {
            link_up: true,
            ..Default::default()
        };
        let fates = Fates::default();
        let mut c = Commanded::new(
            fake,
            q,
            Box::new(fates.clone()),
            clock,
            CommandLimits::default(),
        );
        c.process().unwrap();
        let f = fates.lock().unwrap().clone();
        let what: Vec<_> = f
            .iter()
            .map(|f| (f.source, f.fate, f.lease_holder))
            .collect();
        assert_eq!(
            what,
            vec![
                (7, CommandFate::Forwarded as u8, 7),
                (9, CommandFate::Leased as u8, 7),
                (7, CommandFate::Forwarded as u8, 7)
            ]
        );
        assert_eq!(c.counters().rejected, 1);
    }
}
