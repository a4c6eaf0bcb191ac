//! A self-healing link to a device: opens the port, reads, notices stalls and hang-ups,
//! and reopens with exponential backoff ([`Backoff`]), so an unplugged sensor never stops
//! the daemon. The same link carries bytes (serial) and frames (CAN): what it reads is
//! its transport's [`Unit`](crate::transport::Unit).

use std::io;
use std::sync::Arc;
use std::time::Duration;

use serde::Deserialize;
use viwo_bus::LinkState;
use viwo_core::time::Clock;

use crate::backoff::Backoff;
use crate::transport::{Connector, ItemOf, Transport};

/// Reconnect and stall settings shared by the serial drivers.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkSettings {
    /// No valid frame for this long marks the device stalled, ms.
    pub stall_timeout_ms: u64,
    /// A device stalled this long is closed and reopened (USB adapters that hang), ms.
    pub reopen_after_ms: u64,
    /// First retry delay after a failed open, ms.
    pub reconnect_min_ms: u64,
    /// Retry delay cap, ms (doubles from the minimum up to this).
    pub reconnect_max_ms: u64,
}

impl Default for LinkSettings {
    fn default() -> Self {
        LinkSettings {
            stall_timeout_ms: 100,
            reopen_after_ms: 3000,
            reconnect_min_ms: 50,
            reconnect_max_ms: 400,
        }
    }
}

/// Counters of the link itself (decoding counters live in the decoders).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Successful opens.
    pub connects: u64,
    /// Lost links (read error, hang-up, reopen after a long stall).
    pub disconnects: u64,
    /// Stall episodes.
    pub stalls: u64,
    /// Units read: bytes on a serial port, frames on CAN.
    pub units: u64,
}

/// What one [`Link::poll`] produced.
#[derive(Debug)]
pub enum LinkEvent {
    /// `n` units were read into the buffer at host time `t_rx_ns`.
    Data {
        /// Number of units (bytes, frames).
        n: usize,
        /// Host time right after the read returned.
        t_rx_ns: u64,
    },
    /// Nothing happened within the wait.
    Idle,
    /// The port was (re)opened.
    Connected,
    /// The port was lost; the error says why.
    Disconnected(io::Error),
    /// The device went quiet for longer than the stall timeout.
    Stalled,
}

/// A device link with reconnect, stall detection and state.
pub struct Link<C: Connector> {
    connector: C,
    transport: Option<C::Transport>,
    clock: Arc<dyn Clock>,
    settings: LinkSettings,
    state: LinkState,
    backoff: Backoff,
    last_frame_ns: u64,
    connected_at_ns: u64,
    counters: LinkCounters,
    last_error: String,
    failed_attempts: u64,
    warned_unavailable: bool,
}

impl<C: Connector> std::fmt::Debug for Link<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("port", &self.connector.port())
            .field("state", &self.state)
            .finish()
    }
}

const NS_PER_MS: u64 = 1_000_000;

impl<C: Connector> Link<C> {
    /// A link that opens ports through `connector`.
    pub fn new(connector: C, clock: Arc<dyn Clock>, settings: LinkSettings) -> Self {
        Link {
            connector,
            transport: None,
            clock,
            settings,
            state: LinkState::Starting,
            backoff: Backoff::new(settings.reconnect_min_ms, settings.reconnect_max_ms),
            last_frame_ns: 0,
            connected_at_ns: 0,
            counters: LinkCounters::default(),
            last_error: String::new(),
            failed_attempts: 0,
            warned_unavailable: false,
        }
    }

    /// The link's clock, now (host ns).
    pub fn now_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    /// Logs what `ev` means for the user, the same way for every device (`device` names
    /// it: "imu", "stm32", "stm32 CAN"): connects at info, losses and stalls at warn, and
    /// a device that cannot be opened once per outage (not at every retry).
    pub fn log_event(&mut self, ev: &LinkEvent, device: &str) {
        let port = self.connector.port();
        match ev {
            LinkEvent::Data { .. } => {}
            LinkEvent::Connected => {
                self.warned_unavailable = false;
                tracing::info!(port, "{device} connected");
            }
            LinkEvent::Disconnected(e) => {
                tracing::warn!(port, error = %e, "{device} disconnected, reconnecting");
            }
            LinkEvent::Stalled => tracing::warn!(
                port,
                timeout_ms = self.settings.stall_timeout_ms,
                "{device} stalled: no valid frame"
            ),
            LinkEvent::Idle => {
                if self.failed_attempts > 0 && !self.warned_unavailable {
                    self.warned_unavailable = true;
                    tracing::warn!(
                        port,
                        error = self.last_error.as_str(),
                        "{device} not available, retrying with backoff"
                    );
                }
            }
        }
    }

    /// The port name.
    pub fn port(&self) -> &str {
        self.connector.port()
    }

    /// Current state.
    pub fn state(&self) -> LinkState {
        self.state
    }

    /// Counters.
    pub fn counters(&self) -> LinkCounters {
        self.counters
    }

    /// The last error text (empty if none yet).
    pub fn last_error(&self) -> &str {
        &self.last_error
    }

    /// Failed open attempts since the last successful one.
    pub fn failed_attempts(&self) -> u64 {
        self.failed_attempts
    }

    /// Tells the link a valid frame arrived (clears a stall).
    pub fn frame_received(&mut self, t_ns: u64) {
        self.last_frame_ns = t_ns;
        if self.transport.is_some() {
            self.state = LinkState::Streaming;
        }
    }

    /// Writes to the device if connected.
    pub fn write(&mut self, data: &[ItemOf<C>]) -> io::Result<()> {
        match self.transport.as_mut() {
            Some(t) => {
                let r = t.write_all(data);
                if let Err(e) = &r
                    && e.kind() != io::ErrorKind::TimedOut
                {
                    let msg = format!("write failed: {e}");
                    self.drop_transport(msg, false);
                }
                r
            }
            None => Err(io::Error::new(
                io::ErrorKind::NotConnected,
                format!("{} is not connected", self.connector.port()),
            )),
        }
    }

    /// Whether a port is open.
    pub fn is_connected(&self) -> bool {
        self.transport.is_some()
    }

    fn drop_transport(&mut self, why: String, reopen_at_once: bool) {
        if self.transport.take().is_some() {
            self.counters.disconnects += 1;
        }
        self.last_error = why;
        self.state = LinkState::Disconnected;
        self.backoff.lost(self.clock.now_ns(), reopen_at_once);
    }

    /// Closes the port (e.g. before shutdown).
    pub fn close(&mut self) {
        self.transport = None;
        self.state = LinkState::Stopped;
    }

    /// Reads, (re)connects or waits, for at most about `wait`.
    pub fn poll(&mut self, buf: &mut [ItemOf<C>], wait: Duration) -> LinkEvent {
        let now = self.clock.now_ns();
        let Some(transport) = self.transport.as_mut() else {
            if !self.backoff.ready(now) {
                let until = self
                    .backoff
                    .next_attempt_ns()
                    .min(now + wait.as_nanos() as u64);
                self.clock.sleep_until_ns(until);
                return LinkEvent::Idle;
            }
            if self.state == LinkState::Starting {
                self.state = LinkState::Connecting;
            }
            return match self.connector.connect() {
                Ok(t) => {
                    self.transport = Some(t);
                    self.counters.connects += 1;
                    self.failed_attempts = 0;
                    self.backoff.succeeded();
                    let now = self.clock.now_ns();
                    self.connected_at_ns = now;
                    self.last_frame_ns = now;
                    self.state = LinkState::Connecting;
                    LinkEvent::Connected
                }
                Err(e) => {
                    self.failed_attempts += 1;
                    self.last_error = e.to_string();
                    self.backoff.failed(self.clock.now_ns());
                    LinkEvent::Idle
                }
            };
        };
        match transport.read(buf, wait) {
            Ok(0) => {
                let now = self.clock.now_ns();
                let quiet_ms = now.saturating_sub(self.last_frame_ns) / NS_PER_MS;
                if quiet_ms >= self.settings.reopen_after_ms {
                    let msg = format!("no valid data for {quiet_ms} ms, reopening the port");
                    self.drop_transport(msg.clone(), true);
                    return LinkEvent::Disconnected(io::Error::new(io::ErrorKind::TimedOut, msg));
                }
                if quiet_ms >= self.settings.stall_timeout_ms && self.state != LinkState::Stalled {
                    self.state = LinkState::Stalled;
                    self.counters.stalls += 1;
                    self.last_error = format!("no valid frame for {quiet_ms} ms");
                    return LinkEvent::Stalled;
                }
                LinkEvent::Idle
            }
            Ok(n) => {
                self.counters.units += n as u64;
                let t_rx_ns = self.clock.now_ns();
                // Bytes arrive but may be noise: stall detection still needs frames.
                let quiet_ms = t_rx_ns.saturating_sub(self.last_frame_ns) / NS_PER_MS;
                if quiet_ms >= self.settings.stall_timeout_ms && self.state != LinkState::Stalled {
                    self.state = LinkState::Stalled;
                    self.counters.stalls += 1;
                }
                LinkEvent::Data { n, t_rx_ns }
            }
            Err(e) => {
                let msg = format!("read failed: {e}");
                self.drop_transport(msg, false);
                LinkEvent::Disconnected(e)
            }
        }
    }
}
