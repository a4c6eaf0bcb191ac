//! The supervisor's state, apart from any I/O: the newest health of each device, the
//! liveness of each thread, the set of degraded devices and the watchdog's schedule.
//! `run.rs` feeds it health reports and the time, and does what [`Tick`] says (log,
//! sd_notify, publish), so its decisions are tested here on plain numbers.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::sync::Arc;
use std::time::Duration;

use viwo_bus::{DeviceHealth, DeviceKind, LinkState, SystemHealth};

use crate::runner::Liveness;
use crate::status::{StatusLine, format_line};

/// A thread whose liveness has not advanced for this long is considered stuck.
pub const STUCK_AFTER_NS: u64 = 3_000_000_000;

/// A thread still starting (building its ports, opening its device: it has not entered
/// its loop yet) is considered stuck only after this long: on a slow or loaded machine
/// that takes seconds, and a thread that has not started is not hung. viwod reports
/// READY once every thread has entered its loop (`run.rs`), at most after this long.
pub const STARTUP_GRACE_NS: u64 = 60_000_000_000;

/// A streaming device whose newest sample is older than this is stale.
pub const STALE_AFTER_NS: u64 = 500_000_000;

/// Why a device is degraded. Two reports of a device compare equal when the reason is
/// the same, whatever the age: a device stale for 1.2 s and then 1.3 s stays one
/// episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Reason {
    /// The link is not streaming (stalled, disconnected, ...).
    Link(LinkState),
    /// Streaming, but the newest sample is old.
    Stale,
}

/// One degraded device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Degraded {
    /// The device (`DeviceKind` wire value).
    pub device: u8,
    /// Why.
    pub reason: Reason,
}

impl Degraded {
    /// The device's degradation in `h`, if any.
    pub fn of(h: &DeviceHealth) -> Option<Degraded> {
        let reason = match h.link_state() {
            LinkState::Streaming
                if h.last_sample_age_ns != u64::MAX && h.last_sample_age_ns > STALE_AFTER_NS =>
            {
                Reason::Stale
            }
            LinkState::Streaming => return None,
            s => Reason::Link(s),
        };
        Some(Degraded {
            device: h.device,
            reason,
        })
    }
}

impl fmt::Display for Degraded {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = DeviceKind::from_u8(self.device).name();
        match self.reason {
            Reason::Link(s) => write!(f, "{name} {}", s.name()),
            Reason::Stale => write!(f, "{name} stale"),
        }
    }
}

/// `imu stalled`, `wheel stale 1.2 s`: the degraded devices with the age of a stale
/// one, for the STATUS line.
fn describe(d: &Degraded, h: Option<&DeviceHealth>) -> String {
    match (d.reason, h) {
        (Reason::Stale, Some(h)) => format!("{d} {:.1} s", h.last_sample_age_ns as f64 / 1e9),
        _ => d.to_string(),
    }
}

/// Something the supervisor noticed on a tick, for the log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// A device became degraded.
    Degraded(Degraded),
    /// A degraded device streams fresh samples again.
    Recovered(Degraded),
    /// A thread ended while the daemon runs.
    ThreadEnded(&'static str),
    /// The watchdog ping is withheld because these threads are stuck (logged once per
    /// watchdog period).
    WatchdogWithheld(Vec<&'static str>),
}

/// The once-a-second report.
#[derive(Debug, Clone)]
pub struct Second {
    /// The systemd STATUS= text.
    pub status: String,
    /// The `system` topic's message.
    pub system: SystemHealth,
}

/// What to do after a tick.
#[derive(Debug, Clone, Default)]
pub struct Tick {
    /// The periodic status line is due (`[status] interval_s`).
    pub status_line: Option<String>,
    /// Changes to log.
    pub events: Vec<Event>,
    /// The once-a-second report is due.
    pub second: Option<Second>,
    /// Ping the systemd watchdog now.
    pub ping_watchdog: bool,
}

/// Settings of the supervisor.
#[derive(Debug, Clone, Copy)]
pub struct Settings {
    /// The status line's period (0 = none).
    pub status_interval_s: f64,
    /// The systemd watchdog period (`WATCHDOG_USEC`), if any; pinged twice per period.
    pub watchdog: Option<Duration>,
    /// `--sim` mode (reported on `system`).
    pub sim: bool,
}

/// The supervisor's state.
#[derive(Debug)]
pub struct Supervisor {
    settings: Settings,
    t_start_ns: u64,
    latest: BTreeMap<u8, DeviceHealth>,
    threads: Vec<(&'static str, Arc<Liveness>)>,
    ended: BTreeSet<&'static str>,
    degraded: BTreeSet<Degraded>,
    status: StatusLine,
    next_second_ns: u64,
    next_watchdog_ns: u64,
    healthy: bool,
}

impl Supervisor {
    /// Supervises `threads` from `now_ns` on.
    pub fn new(
        settings: Settings,
        threads: Vec<(&'static str, Arc<Liveness>)>,
        now_ns: u64,
    ) -> Self {
        Supervisor {
            settings,
            t_start_ns: now_ns,
            latest: BTreeMap::new(),
            threads,
            ended: BTreeSet::new(),
            degraded: BTreeSet::new(),
            status: StatusLine::new(settings.status_interval_s, now_ns),
            next_second_ns: now_ns,
            next_watchdog_ns: now_ns,
            healthy: true,
        }
    }

    /// A device's health report.
    pub fn on_health(&mut self, h: DeviceHealth) {
        self.latest.insert(h.device, h);
    }

    /// The newest health of every device that reported.
    pub fn health(&self) -> impl Iterator<Item = &DeviceHealth> {
        self.latest.values()
    }

    /// Whether any device has reported.
    pub fn any_device(&self) -> bool {
        !self.latest.is_empty()
    }

    /// The devices degraded at the last once-a-second report.
    pub fn degraded(&self) -> impl Iterator<Item = &Degraded> {
        self.degraded.iter()
    }

    /// Threads that ended or whose liveness has not advanced for [`STUCK_AFTER_NS`]
    /// ([`STARTUP_GRACE_NS`] while they have not entered their loop).
    pub fn stuck(&self, now_ns: u64) -> Vec<&'static str> {
        self.threads
            .iter()
            .filter(|(_, l)| {
                let limit = if l.is_running() {
                    STUCK_AFTER_NS
                } else {
                    STARTUP_GRACE_NS
                };
                l.has_ended() || now_ns.saturating_sub(l.last_beat_ns()) >= limit
            })
            .map(|(n, _)| *n)
            .collect()
    }

    /// Threads that have neither entered their loop nor ended.
    pub fn starting(&self) -> Vec<&'static str> {
        self.threads
            .iter()
            .filter(|(_, l)| !l.is_running() && !l.has_ended())
            .map(|(n, _)| *n)
            .collect()
    }

    /// Everything due at `now_ns`.
    pub fn tick(&mut self, now_ns: u64) -> Tick {
        let mut tick = Tick::default();
        for (name, l) in &self.threads {
            if l.has_ended() && self.ended.insert(name) {
                tick.events.push(Event::ThreadEnded(name));
            }
        }
        tick.status_line = self.status.poll(now_ns, self.latest.values());
        if now_ns >= self.next_second_ns {
            self.next_second_ns = now_ns + 1_000_000_000;
            tick.second = Some(self.second(now_ns, &mut tick.events));
        }
        // Ping only while every thread runs: a thread stuck anywhere stops its
        // liveness, the ping is withheld and systemd restarts the service.
        if let Some(period) = self.settings.watchdog {
            let every = period.as_nanos() as u64 / 2;
            if now_ns >= self.next_watchdog_ns {
                let stuck = self.stuck(now_ns);
                self.healthy = stuck.is_empty();
                if stuck.is_empty() {
                    tick.ping_watchdog = true;
                    self.next_watchdog_ns = now_ns + every;
                } else if now_ns >= self.next_watchdog_ns + every {
                    tick.events.push(Event::WatchdogWithheld(stuck));
                    self.next_watchdog_ns = now_ns + every;
                }
            }
        }
        tick
    }

    fn second(&mut self, now_ns: u64, events: &mut Vec<Event>) -> Second {
        let degraded: BTreeSet<Degraded> = self.latest.values().filter_map(Degraded::of).collect();
        events.extend(
            degraded
                .difference(&self.degraded)
                .map(|d| Event::Degraded(*d)),
        );
        events.extend(
            self.degraded
                .difference(&degraded)
                .map(|d| Event::Recovered(*d)),
        );
        self.degraded = degraded;
        let line = format_line(self.latest.values());
        let status = if self.degraded.is_empty() {
            line
        } else {
            let names: Vec<String> = self
                .degraded
                .iter()
                .map(|d| describe(d, self.latest.get(&d.device)))
                .collect();
            format!("DEGRADED ({}): {line}", names.join(", "))
        };
        let stuck = self.stuck(now_ns);
        let mut system = SystemHealth {
            t_host_ns: now_ns,
            uptime_s: now_ns.saturating_sub(self.t_start_ns) as f64 / 1e9,
            threads_total: self.threads.len() as u32,
            threads_alive: (self.threads.len() - stuck.len()) as u32,
            devices_total: self.latest.len() as u32,
            devices_streaming: self
                .latest
                .values()
                .filter(|h| h.link_state() == LinkState::Streaming)
                .count() as u32,
            healthy: u8::from(self.healthy && stuck.is_empty()),
            sim: u8::from(self.settings.sim),
            ..Default::default()
        };
        system.set_status(&status);
        Second { status, system }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use viwo_core::time::{Clock, SimClock};

    const S: u64 = 1_000_000_000;

    fn health(device: DeviceKind, state: LinkState, age_ns: u64) -> DeviceHealth {
        DeviceHealth {
            device: device as u8,
            state: state as u8,
            rate_hz: 200.0,
            last_sample_age_ns: age_ns,
            ..Default::default()
        }
    }

    fn settings(watchdog: Option<Duration>) -> Settings {
        Settings {
            status_interval_s: 0.0,
            watchdog,
            sim: true,
        }
    }

    /// Ticks every 100 ms from the clock's time to `until_ns`, collecting the events.
    fn run_until(
        sup: &mut Supervisor,
        clock: &SimClock,
        until_ns: u64,
        live: &[&Liveness],
    ) -> (Vec<Event>, u32) {
        let (mut events, mut pings) = (Vec::new(), 0);
        while clock.now_ns() < until_ns {
            clock.advance_ns(100_000_000);
            for l in live {
                l.beat(clock.now_ns());
            }
            let t = sup.tick(clock.now_ns());
            events.extend(t.events);
            pings += u32::from(t.ping_watchdog);
        }
        (events, pings)
    }

    #[test]
    fn a_stale_device_is_degraded_once_while_its_age_grows_and_recovers_once() {
        let clock = SimClock::new(0);
        let mut sup = Supervisor::new(settings(None), Vec::new(), 0);
        sup.on_health(health(DeviceKind::Imu, LinkState::Streaming, 1_000));
        let (events, _) = run_until(&mut sup, &clock, 2 * S, &[]);
        assert!(events.is_empty(), "{events:?}");
        // Stale for five seconds, its age different in every report.
        for k in 0..5u64 {
            sup.on_health(health(DeviceKind::Imu, LinkState::Streaming, (k + 1) * S));
            let (events, _) = run_until(&mut sup, &clock, (3 + k) * S, &[]);
            let want: Vec<Event> = if k == 0 {
                vec![Event::Degraded(Degraded {
                    device: DeviceKind::Imu as u8,
                    reason: Reason::Stale,
                })]
            } else {
                vec![]
            };
            assert_eq!(events, want, "report {k}");
        }
        let t = sup.tick(clock.now_ns() + S);
        assert!(
            t.second
                .unwrap()
                .status
                .starts_with("DEGRADED (imu stale 5.0 s)")
        );
        sup.on_health(health(DeviceKind::Imu, LinkState::Streaming, 1_000));
        let (events, _) = run_until(&mut sup, &clock, 12 * S, &[]);
        assert_eq!(events.len(), 1);
        assert!(matches!(events[0], Event::Recovered(_)));
    }

    #[test]
    fn a_stalled_then_disconnected_device_is_two_episodes() {
        let clock = SimClock::new(0);
        let mut sup = Supervisor::new(settings(None), Vec::new(), 0);
        sup.on_health(health(DeviceKind::Wheel, LinkState::Stalled, u64::MAX));
        let (a, _) = run_until(&mut sup, &clock, 2 * S, &[]);
        sup.on_health(health(DeviceKind::Wheel, LinkState::Disconnected, u64::MAX));
        let (b, _) = run_until(&mut sup, &clock, 4 * S, &[]);
        assert_eq!(a.len(), 1);
        assert_eq!(b.len(), 2, "{b:?}");
        assert_eq!(
            a[0].clone(),
            Event::Degraded(
                Degraded::of(&health(DeviceKind::Wheel, LinkState::Stalled, 0)).unwrap()
            )
        );
        let text: Vec<String> = b
            .iter()
            .map(|e| match e {
                Event::Degraded(d) => format!("+{d}"),
                Event::Recovered(d) => format!("-{d}"),
                e => format!("{e:?}"),
            })
            .collect();
        assert_eq!(text, ["+wheel disconnected", "-wheel stalled"]);
    }

    #[test]
    fn the_watchdog_is_fed_only_while_every_thread_beats() {
        let clock = SimClock::new(0);
        let imu = Arc::new(Liveness::new(0));
        let slam = Arc::new(Liveness::new(0));
        imu.set_running();
        slam.set_running();
        let threads = vec![("imu", imu.clone()), ("slam", slam.clone())];
        let mut sup = Supervisor::new(settings(Some(Duration::from_secs(2))), threads, 0);
        // Both beat: a ping every second (half the period).
        let (events, pings) = run_until(&mut sup, &clock, 10 * S, &[&imu, &slam]);
        assert!(events.is_empty());
        assert!((9..=11).contains(&pings), "{pings} pings in 10 s");
        // The SLAM hangs: pings go on until its beat is STUCK_AFTER_NS old, then stop,
        // and the withheld ping is logged once per period.
        let (events, pings) = run_until(&mut sup, &clock, 20 * S, &[&imu]);
        assert!((2..=4).contains(&pings), "{pings} pings after the hang");
        let withheld = events
            .iter()
            .filter(|e| matches!(e, Event::WatchdogWithheld(t) if t == &vec!["slam"]))
            .count();
        assert!((3..=7).contains(&withheld), "{events:?}");
        let t = sup.tick(clock.now_ns() + S);
        assert_eq!(t.second.map(|s| s.system.healthy), Some(0));
        assert_eq!(sup.stuck(clock.now_ns()), vec!["slam"]);
        // It ends: reported once.
        slam.end();
        let (events, _) = run_until(&mut sup, &clock, 22 * S, &[&imu]);
        assert_eq!(
            events
                .iter()
                .filter(|e| **e == Event::ThreadEnded("slam"))
                .count(),
            1
        );
    }

    #[test]
    fn the_system_report_counts_threads_and_devices() {
        let clock = SimClock::new(5 * S);
        let a = Arc::new(Liveness::new(5 * S));
        let b = Arc::new(Liveness::new(0));
        a.set_running();
        b.set_running();
        let mut sup = Supervisor::new(settings(None), vec![("imu", a), ("wheel", b)], 5 * S);
        sup.on_health(health(DeviceKind::Imu, LinkState::Streaming, 1_000));
        sup.on_health(health(DeviceKind::Wheel, LinkState::Disconnected, u64::MAX));
        let sys = sup.tick(clock.now_ns()).second.unwrap().system;
        assert_eq!((sys.threads_total, sys.threads_alive), (2, 1));
        assert_eq!((sys.devices_total, sys.devices_streaming), (2, 1));
        assert_eq!(sys.healthy, 0);
        assert_eq!(sys.sim, 1);
    }

    #[test]
    fn a_thread_still_starting_gets_the_startup_grace_then_counts_as_stuck() {
        let clock = SimClock::new(0);
        let cam = Arc::new(Liveness::new(0));
        let imu = Arc::new(Liveness::new(0));
        imu.set_running();
        let threads = vec![("camera", cam.clone()), ("imu", imu.clone())];
        let sup = Supervisor::new(settings(Some(Duration::from_secs(10))), threads, 0);
        assert_eq!(sup.starting(), vec!["camera"]);
        // 10 s into its start (a slow device open): not stuck; a running thread that
        // has not beaten for as long is.
        clock.advance_ns(10 * S);
        assert_eq!(sup.stuck(clock.now_ns()), vec!["imu"]);
        imu.beat(clock.now_ns());
        assert!(sup.stuck(clock.now_ns()).is_empty());
        // Past the grace it is stuck too: a start that never returns is a hang.
        cam.beat(0);
        assert_eq!(sup.stuck(STARTUP_GRACE_NS), vec!["camera", "imu"]);
        // Once in its loop the normal limit applies.
        cam.set_running();
        cam.beat(clock.now_ns());
        assert!(sup.starting().is_empty());
        assert!(sup.stuck(clock.now_ns() + STUCK_AFTER_NS - 1).is_empty());
    }
}
