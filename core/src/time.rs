//! Host time.
//!
//! All timestamps in viwo are host monotonic nanoseconds (`CLOCK_MONOTONIC`), the clock
//! that does not jump when NTP or the user sets the wall clock. Components take a
//! [`Clock`] instead of calling the OS so tests and replay can run on simulated time.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// Nanoseconds per second.
pub const NS_PER_S: u64 = 1_000_000_000;

/// A source of host monotonic time in nanoseconds.
pub trait Clock: Send + Sync {
    /// Current host monotonic time, ns. Never decreases.
    fn now_ns(&self) -> u64;

    /// Block the calling thread until `now_ns() >= t_ns` (or return at once if it already
    /// is). Simulated clocks return when another thread has advanced them far enough.
    fn sleep_until_ns(&self, t_ns: u64);

    /// Seconds since `t0_ns`, as f64 (for rates and logs).
    fn secs_since(&self, t0_ns: u64) -> f64 {
        self.now_ns().saturating_sub(t0_ns) as f64 / NS_PER_S as f64
    }
}

impl<C: Clock + ?Sized> Clock for Arc<C> {
    fn now_ns(&self) -> u64 {
        (**self).now_ns()
    }
    fn sleep_until_ns(&self, t_ns: u64) {
        (**self).sleep_until_ns(t_ns)
    }
}

impl<C: Clock + ?Sized> Clock for &C {
    fn now_ns(&self) -> u64 {
        (**self).now_ns()
    }
    fn sleep_until_ns(&self, t_ns: u64) {
        (**self).sleep_until_ns(t_ns)
    }
}

/// The production clock: `CLOCK_MONOTONIC`, the same clock other processes on the host
/// see, so stamps published on the bus are comparable across processes.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl MonotonicClock {
    /// The system monotonic clock.
    pub const fn new() -> Self {
        MonotonicClock
    }
}

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_now_ns()
    }

    fn sleep_until_ns(&self, t_ns: u64) {
        // `thread::sleep` may return early on a signal: loop until the deadline.
        loop {
            let now = monotonic_now_ns();
            if now >= t_ns {
                return;
            }
            let left = t_ns - now;
            std::thread::sleep(Duration::from_nanos(left));
        }
    }
}

/// `CLOCK_MONOTONIC` in ns. `std::time::Instant` is this clock on Linux but hides the
/// absolute value; other processes need the absolute value to compare stamps.
fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `clock_gettime` writes one `timespec` through the pointer, which points to
    // a live local of that type. CLOCK_MONOTONIC always exists on Linux, so it cannot fail.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * NS_PER_S + ts.tv_nsec as u64
}

/// `CLOCK_REALTIME − CLOCK_MONOTONIC` now, ns: the offset that turns a host stamp into
/// system time for consumers that want it (ROS 2 stamps messages in system time). Read
/// once and kept, so translated stamps keep the monotonic spacing when NTP steps the
/// wall clock.
pub fn realtime_offset_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    let mono = monotonic_now_ns() as i64;
    // SAFETY: as in `monotonic_now_ns`; CLOCK_REALTIME always exists on Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_REALTIME, &mut ts);
    }
    let real = ts.tv_sec * NS_PER_S as i64 + ts.tv_nsec;
    real - mono
}

/// The wall clock (Unix time, s): only for naming things people read (log files), never
/// for stamps or durations, which use the monotonic [`Clock`].
#[allow(clippy::disallowed_methods)]
pub fn wall_clock_unix_s() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// A clock that only moves when told to: for tests, offline replay and simulation
/// faster than real time. Cloning shares the same time.
///
/// A [`SimClock::new`] clock makes a sleeper wait until another thread moves the time
/// past its wake-up; a [`SimClock::stepping`] one moves the time to the wake-up itself
/// (a discrete-event clock), so code that sleeps can be run on one thread.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    inner: Arc<SimInner>,
}

#[derive(Debug, Default)]
struct SimInner {
    now_ns: AtomicU64,
    stepping: bool,
    lock: std::sync::Mutex<()>,
    cond: std::sync::Condvar,
}

impl SimClock {
    /// A simulated clock starting at `t0_ns`.
    pub fn new(t0_ns: u64) -> Self {
        let c = SimClock::default();
        c.inner.now_ns.store(t0_ns, Ordering::SeqCst);
        c
    }

    /// A simulated clock starting at `t0_ns` on which sleeping moves the time forward
    /// to the wake-up instead of waiting.
    pub fn stepping(t0_ns: u64) -> Self {
        SimClock {
            inner: Arc::new(SimInner {
                now_ns: AtomicU64::new(t0_ns),
                stepping: true,
                ..SimInner::default()
            }),
        }
    }

    /// Set the time to `t_ns` (ignored if it would go backwards) and wake sleepers.
    pub fn set_ns(&self, t_ns: u64) {
        self.inner.now_ns.fetch_max(t_ns, Ordering::SeqCst);
        let _guard = self.inner.lock.lock();
        self.inner.cond.notify_all();
    }

    /// Advance the time by `dt_ns` and wake sleepers.
    pub fn advance_ns(&self, dt_ns: u64) {
        self.inner.now_ns.fetch_add(dt_ns, Ordering::SeqCst);
        let _guard = self.inner.lock.lock();
        self.inner.cond.notify_all();
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.inner.now_ns.load(Ordering::SeqCst)
    }

    fn sleep_until_ns(&self, t_ns: u64) {
        if self.inner.stepping {
            self.set_ns(t_ns);
            return;
        }
        let mut guard = match self.inner.lock.lock() {
            Ok(g) => g,
            Err(poisoned) => poisoned.into_inner(),
        };
        while self.now_ns() < t_ns {
            guard = match self.inner.cond.wait(guard) {
                Ok(g) => g,
                Err(poisoned) => poisoned.into_inner(),
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_never_goes_back() {
        let c = MonotonicClock::new();
        let mut last = c.now_ns();
        assert!(last > 0);
        for _ in 0..10_000 {
            let t = c.now_ns();
            assert!(t >= last);
            last = t;
        }
    }

    #[test]
    fn monotonic_sleep_reaches_deadline() {
        let c = MonotonicClock::new();
        let deadline = c.now_ns() + 2_000_000;
        c.sleep_until_ns(deadline);
        assert!(c.now_ns() >= deadline);
    }

    #[test]
    fn sim_clock_wakes_sleepers_when_advanced() {
        let c = SimClock::new(1_000);
        let c2 = c.clone();
        let h = std::thread::spawn(move || {
            c2.sleep_until_ns(5_000);
            c2.now_ns()
        });
        c.advance_ns(1_000);
        c.set_ns(5_000);
        let woke_at = h.join().unwrap();
        assert!(woke_at >= 5_000);
        c.set_ns(10); // backwards: ignored
        assert_eq!(c.now_ns(), 5_000);
    }

    #[test]
    fn a_stepping_clock_jumps_to_the_wake_up_and_never_back() {
        let c = SimClock::stepping(1_000);
        c.sleep_until_ns(5_000);
        assert_eq!(c.now_ns(), 5_000);
        c.sleep_until_ns(2_000); // in the past: no wait, no jump back
        assert_eq!(c.now_ns(), 5_000);
        let shared = c.clone();
        shared.advance_ns(500);
        assert_eq!(c.now_ns(), 5_500);
    }
}
