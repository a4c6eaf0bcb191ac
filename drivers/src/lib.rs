//! viwo-drivers: device bytes in, typed bus samples out.
//!
//! - [`hi226`]: the HiPNUC Hi226 IMU (serial).
//! - [`stm32`]: the STM32 wheel controller over serial; [`stm32_can`] the same over
//!   SocketCAN; [`stm32_session`] what both do with a decoded message.
//! - [`camera`]: RGB-D cameras (RealSense D435 with feature `realsense`, V4L2/UVC).
//! - [`transport`]: the transport/connector traits and the tokio-serial implementation.
//! - [`link`]: reconnect with backoff, stall detection, link state.
//! - [`framed`]: the one driver loop of the serial and CAN devices ([`framed::FramedDriver`]);
//!   each device's protocol is an adapter ([`framed::Protocol`]).
//!
//! Drivers build the bus message structs themselves (plain data) so a sample is built
//! once and written straight into shared memory, but they never open an iceoryx2 port:
//! the caller gives them an [`Outputs`] (the daemon's publishes on the bus).
//!
//! ```no_run
//! use std::sync::Arc;
//! use viwo_core::{Component, MonotonicClock};
//! use viwo_drivers::{hi226::{Hi226Config, Hi226Driver}, transport::SerialConnector};
//! let cfg = Hi226Config { port: Some("/dev/viwo/imu".into()), ..Default::default() };
//! let conn = SerialConnector::new("/dev/viwo/imu", cfg.baud)?;
//! let out = viwo_drivers::Collect::default();
//! let mut drv = Hi226Driver::new(cfg, conn, Arc::new(MonotonicClock::new()), out)?;
//! drv.start()?;
//! loop { drv.process()?; }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod backoff;
pub mod camera;
pub mod counter;
pub mod framed;
pub mod health;
pub mod hi226;
pub mod link;
pub mod scripted;
pub mod stm32;
pub mod stm32_can;
pub mod stm32_session;
pub mod transport;

use viwo_bus::DeviceHealth;

/// Where a driver puts what it produces.
pub trait Outputs<T> {
    /// A decoded, stamped sample.
    fn sample(&mut self, s: &T);
    /// A health report.
    fn health(&mut self, h: &DeviceHealth);
}

/// Collects everything in memory (for tests and tools).
#[derive(Debug, Clone)]
pub struct Collect<T> {
    /// Samples in arrival order.
    pub samples: Vec<T>,
    /// Health reports in order.
    pub health: Vec<DeviceHealth>,
}

impl<T> Default for Collect<T> {
    fn default() -> Self {
        Collect {
            samples: Vec::new(),
            health: Vec::new(),
        }
    }
}

impl<T: Copy> Outputs<T> for Collect<T> {
    fn sample(&mut self, s: &T) {
        self.samples.push(*s);
    }
    fn health(&mut self, h: &DeviceHealth) {
        self.health.push(*h);
    }
}

/// Driver errors that stop a driver (link faults are handled inside and only reported).
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    /// The configuration cannot work.
    #[error("invalid clock synchronization settings: {0}")]
    Config(#[source] viwo_core::timesync::TimeSyncError),
    /// Writing to the device failed.
    #[error("{port}: {what}: {source}")]
    Io {
        /// Port.
        port: String,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}
