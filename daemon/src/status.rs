//! The one-line status the daemon prints every second: per device, state, rate and the
//! error counters a user checks first when a sensor misbehaves.

use std::fmt::Write;

use viwo_bus::DeviceHealth;

/// Decides when to print and formats the line.
#[derive(Debug, Clone)]
pub struct StatusLine {
    interval_ns: u64,
    next_ns: u64,
}

impl StatusLine {
    /// Prints every `interval_s` seconds from `now_ns` on (0 = never).
    pub fn new(interval_s: f64, now_ns: u64) -> Self {
        let interval_ns = (interval_s * 1e9) as u64;
        StatusLine {
            interval_ns,
            next_ns: now_ns + interval_ns,
        }
    }

    /// The status line if one is due.
    pub fn poll<'a>(
        &mut self,
        now_ns: u64,
        health: impl Iterator<Item = &'a DeviceHealth>,
    ) -> Option<String> {
        if self.interval_ns == 0 || now_ns < self.next_ns {
            return None;
        }
        while self.next_ns <= now_ns {
            self.next_ns += self.interval_ns;
        }
        Some(format_line(health))
    }
}

/// `imu streaming 200.0 Hz crc 0 framing 0 resync 0 drop 0 disc 0 | wheel ...`
pub fn format_line<'a>(health: impl Iterator<Item = &'a DeviceHealth>) -> String {
    let mut s = String::new();
    for h in health {
        if !s.is_empty() {
            s.push_str(" | ");
        }
        let _ = write!(
            s,
            "{} {} {:.1} Hz crc {} framing {} resync {} drop {} stall {} disc {}",
            h.kind().name(),
            h.link_state().name(),
            h.rate_hz,
            h.crc_errors,
            h.framing_errors,
            h.resyncs,
            h.drops,
            h.stalls,
            h.disconnects,
        );
        if h.commands > 0 || h.device_state != 0 {
            let _ = write!(s, " cmd {} mcu {}", h.commands, h.device_state);
        }
    }
    if s.is_empty() {
        s.push_str("no device reports yet");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use viwo_bus::{DeviceKind, LinkState};

    #[test]
    fn line_lists_each_device_and_is_due_once_per_interval() {
        let h = DeviceHealth {
            device: DeviceKind::Imu as u8,
            state: LinkState::Streaming as u8,
            rate_hz: 200.04,
            crc_errors: 2,
            ..Default::default()
        };
        let mut st = StatusLine::new(1.0, 0);
        assert!(st.poll(500_000_000, [h].iter()).is_none());
        let line = st.poll(1_000_000_000, [h].iter()).unwrap();
        assert_eq!(
            line,
            "imu streaming 200.0 Hz crc 2 framing 0 resync 0 drop 0 stall 0 disc 0"
        );
        assert!(st.poll(1_200_000_000, [h].iter()).is_none());
        assert!(
            StatusLine::new(0.0, 0)
                .poll(u64::MAX / 2, [h].iter())
                .is_none()
        );
    }
}
