//! The reconnect schedule every device retries on: the serial and CAN links
//! ([`crate::link::Link`]) and the camera ([`crate::camera::CameraDriver`]).
//!
//! A failed open waits the current delay and doubles it, up to the cap; a successful
//! open brings the delay back to the minimum; a device lost while open is retried after
//! the minimum delay (or at once, when the loss was the driver's own decision to reopen
//! a port that stayed silent).

const NS_PER_MS: u64 = 1_000_000;

/// Exponential backoff between open attempts, on host time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backoff {
    min_ms: u64,
    max_ms: u64,
    delay_ms: u64,
    next_attempt_ns: u64,
}

impl Backoff {
    /// A schedule from `min_ms` doubling up to `max_ms` (a cap below the minimum is
    /// the minimum). The first attempt may be made at once.
    pub fn new(min_ms: u64, max_ms: u64) -> Self {
        Backoff {
            min_ms,
            max_ms: max_ms.max(min_ms),
            delay_ms: min_ms,
            next_attempt_ns: 0,
        }
    }

    /// Whether an attempt may be made at `now_ns`.
    pub fn ready(&self, now_ns: u64) -> bool {
        now_ns >= self.next_attempt_ns
    }

    /// Host time of the next attempt, ns.
    pub fn next_attempt_ns(&self) -> u64 {
        self.next_attempt_ns
    }

    /// The delay the next failure will wait, ms.
    pub fn delay_ms(&self) -> u64 {
        self.delay_ms
    }

    /// An attempt at `now_ns` failed: the next one waits the current delay, and the one
    /// after twice as long (up to the cap).
    pub fn failed(&mut self, now_ns: u64) {
        self.next_attempt_ns = now_ns.saturating_add(self.delay_ms.saturating_mul(NS_PER_MS));
        self.delay_ms = self.delay_ms.saturating_mul(2).min(self.max_ms);
    }

    /// An attempt worked: a later failure starts from the minimum again.
    pub fn succeeded(&mut self) {
        self.delay_ms = self.min_ms;
    }

    /// The device was lost at `now_ns`: retry after the minimum delay, or at once.
    pub fn lost(&mut self, now_ns: u64, at_once: bool) {
        self.delay_ms = self.min_ms;
        self.next_attempt_ns = if at_once {
            now_ns
        } else {
            now_ns.saturating_add(self.min_ms.saturating_mul(NS_PER_MS))
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = NS_PER_MS;

    /// The times of the attempts when every one fails, starting at 0.
    fn attempts(b: &mut Backoff, n: usize) -> Vec<u64> {
        let mut t = 0;
        let mut out = Vec::new();
        for _ in 0..n {
            assert!(b.ready(t));
            out.push(t / MS);
            b.failed(t);
            assert!(!b.ready(t));
            t = b.next_attempt_ns();
        }
        out
    }

    #[test]
    fn failures_double_the_delay_up_to_the_cap() {
        let mut b = Backoff::new(50, 400);
        assert_eq!(attempts(&mut b, 7), [0, 50, 150, 350, 750, 1150, 1550]);
    }

    #[test]
    fn a_success_starts_the_next_outage_at_the_minimum() {
        let mut b = Backoff::new(50, 400);
        attempts(&mut b, 5);
        assert_eq!(b.delay_ms(), 400);
        b.succeeded();
        assert_eq!(b.delay_ms(), 50);
        b.failed(10_000 * MS);
        assert_eq!(b.next_attempt_ns(), 10_050 * MS);
    }

    #[test]
    fn a_loss_retries_after_the_minimum_or_at_once() {
        let mut b = Backoff::new(50, 400);
        attempts(&mut b, 4);
        b.lost(5_000 * MS, false);
        assert!(!b.ready(5_049 * MS));
        assert!(b.ready(5_050 * MS));
        assert_eq!(b.delay_ms(), 50);
        b.lost(6_000 * MS, true);
        assert!(b.ready(6_000 * MS));
    }

    #[test]
    fn a_cap_below_the_minimum_is_the_minimum() {
        let mut b = Backoff::new(100, 10);
        assert_eq!(attempts(&mut b, 3), [0, 100, 200]);
    }
}
