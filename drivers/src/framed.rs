//! The framed-device driver: one loop for every device that sends frames over a
//! [`Link`]. [`FramedDriver`] owns the link and the read buffer and is the one
//! [`Component`] of them all: each `process` polls the link for at most [`WAIT`],
//! hands what arrived to the device's [`Protocol`], tells it about a reconnect (so a
//! frame cut by the disconnect never joins the new stream), lets it do its periodic
//! work (time pings) and publishes health when due; `stop` lets the protocol send a last
//! word (stop the wheels), closes the link and publishes a final report.
//!
//! The protocols are adapters: [`crate::hi226::Hi226`] for the IMU,
//! [`crate::stm32_session::Stm32`] for the wheel controller over either framing (COBS
//! on a serial port, [`crate::stm32::SerialFraming`]; CAN frames,
//! [`crate::stm32_can::CanFraming`]).

use std::time::Duration;

use viwo_bus::LinkState;
use viwo_core::component::{Component, Progress};

use crate::DriverError;
use crate::link::{Link, LinkEvent};
use crate::transport::{Connector, ItemOf, Unit};

/// How long one `process` call may block waiting for bytes.
pub const WAIT: Duration = Duration::from_millis(20);

/// What a device's protocol adds to the framed-device loop.
pub trait Protocol<C: Connector> {
    /// The component's name (`imu`, `wheel`).
    const COMPONENT: &'static str;
    /// The device as log lines name it.
    const DEVICE: &'static str;
    /// Size of the read buffer, in the link's units (bytes, CAN frames).
    const BUF_LEN: usize;

    /// What was read from the link (bytes, CAN frames), received at `t_rx_ns` (host
    /// clock). The protocol calls [`Link::frame_received`] for every valid frame, which
    /// keeps the link streaming.
    fn on_data(&mut self, data: &[ItemOf<C>], t_rx_ns: u64, link: &mut Link<C>);

    /// The link (re)connected: a new byte stream starts.
    fn on_connected(&mut self) {}

    /// Once per `process`, after the read (e.g. time pings).
    fn tick(&mut self, _now_ns: u64, _link: &mut Link<C>) {}

    /// Whether a health report is due at `now_ns`.
    fn health_due(&self, now_ns: u64, link: &Link<C>) -> bool;

    /// Publishes a health report.
    fn publish_health(&mut self, now_ns: u64, link: &Link<C>);

    /// At `stop`, before the link closes (e.g. a last stop command).
    fn before_close(&mut self, _link: &mut Link<C>) {}

    /// Samples published so far.
    fn published(&self) -> u64;
}

/// A device driver: a [`Link`] plus a [`Protocol`].
pub struct FramedDriver<C: Connector, P: Protocol<C>> {
    pub(crate) link: Link<C>,
    pub(crate) proto: P,
    buf: Vec<ItemOf<C>>,
}

impl<C: Connector, P: Protocol<C>> std::fmt::Debug for FramedDriver<C, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FramedDriver")
            .field("device", &P::DEVICE)
            .field("port", &self.link.port())
            .field("published", &self.proto.published())
            .finish()
    }
}

impl<C: Connector, P: Protocol<C>> FramedDriver<C, P> {
    /// A driver for `proto` over `link`.
    pub(crate) fn from_parts(link: Link<C>, proto: P) -> Self {
        FramedDriver {
            link,
            proto,
            buf: vec![ItemOf::<C>::blank(); P::BUF_LEN],
        }
    }

    /// The protocol adapter (its counters and state).
    pub fn protocol(&self) -> &P {
        &self.proto
    }

    /// The link (state, counters, port).
    pub fn link(&self) -> &Link<C> {
        &self.link
    }

    /// Samples published so far.
    pub fn published(&self) -> u64 {
        self.proto.published()
    }

    fn publish_health(&mut self) {
        let now = self.link.now_ns();
        self.proto.publish_health(now, &self.link);
    }
}

impl<C: Connector, P: Protocol<C>> Component for FramedDriver<C, P> {
    type Error = DriverError;

    fn name(&self) -> &str {
        P::COMPONENT
    }

    fn start(&mut self) -> Result<(), DriverError> {
        // The port is opened by `process` with backoff: a missing device is a state,
        // not a start-up failure.
        self.publish_health();
        Ok(())
    }

    fn process(&mut self) -> Result<Progress, DriverError> {
        let ev = self.link.poll(&mut self.buf, WAIT);
        self.link.log_event(&ev, P::DEVICE);
        let progress = match ev {
            LinkEvent::Data { n, t_rx_ns } => {
                self.proto.on_data(&self.buf[..n], t_rx_ns, &mut self.link);
                Progress::Worked
            }
            LinkEvent::Connected => {
                self.proto.on_connected();
                Progress::Worked
            }
            LinkEvent::Disconnected(_) | LinkEvent::Stalled => Progress::Worked,
            LinkEvent::Idle => Progress::Idle,
        };
        let now = self.link.now_ns();
        self.proto.tick(now, &mut self.link);
        if self.proto.health_due(now, &self.link) {
            self.proto.publish_health(now, &self.link);
        }
        Ok(progress)
    }

    fn stop(&mut self) {
        self.proto.before_close(&mut self.link);
        self.link.close();
        self.publish_health();
    }
}

/// The error a health report shows: the link's while it is not streaming, else the
/// protocol's last decode error, else the link's last one (or none).
pub fn health_error<C: Connector>(
    link: &Link<C>,
    protocol: Option<&dyn std::fmt::Display>,
) -> String {
    let link_err = link.last_error();
    match protocol {
        _ if !link_err.is_empty() && link.state() != LinkState::Streaming => link_err.to_string(),
        Some(e) => e.to_string(),
        None => link_err.to_string(),
    }
}
