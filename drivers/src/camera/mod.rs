//! RGB-D camera drivers: frames in, [`RgbdFrame`]s written in place into the bus sample,
//! [`CameraInfo`] and [`DeviceHealth`] out.
//!
//! - [`realsense`]: the Intel RealSense D435 through librealsense2 (color RGB8 + depth Z16
//!   aligned to color, hardware timestamps). Its configuration is always there (so a
//!   robot's config file checks on any build); the driver needs cargo feature `realsense`.
//! - [`v4l2`]: generic UVC cameras through V4L2 (YUYV or MJPEG color, an optional `Z16 `
//!   depth node paired by timestamp).
//! - [`convert`]: the pixel conversions (YUYV/MJPEG → RGB8, Z16), pure.
//!
//! Every backend is a [`CameraSource`]; one [`CameraDriver`] gives them all the same
//! [`Component`](viwo_core::Component) lifecycle, reconnect with backoff, stall
//! detection, timestamp translation and health reports. The driver never owns an image:
//! [`FrameOutputs::frame`] hands it a frame to fill (in the daemon, the loaned
//! shared-memory sample of `Publisher::publish_in_place`), and the source converts its
//! device buffer straight into it. That conversion is the only pass over the pixels
//! between the device and SLAM.
//!
//! ```no_run
//! use std::sync::Arc;
//! use viwo_core::{Component, MonotonicClock};
//! use viwo_drivers::camera::{CameraDriver, FrameBuffer, v4l2::{V4l2Config, V4l2Source}};
//! let cfg = V4l2Config { device: "/dev/video0".into(), ..Default::default() };
//! let clock = Arc::new(MonotonicClock::new());
//! let settings = cfg.driver_settings();
//! let source = V4l2Source::new(cfg, clock.clone());
//! let mut cam = CameraDriver::new(source, settings, clock, FrameBuffer::new())?;
//! if let Err(e) = cam.start() {
//!     eprintln!("{e}"); // e.g. "no V4L2 device /dev/video0: ..."; process() keeps retrying
//! }
//! loop { cam.process()?; }
//! # Ok::<(), viwo_drivers::camera::CameraError>(())
//! ```

pub mod convert;
mod driver;
pub mod realsense;
pub mod v4l2;

use std::time::Duration;

use serde::Deserialize;
use viwo_bus::{CameraInfo, DeviceHealth, MAX_IMAGE_HEIGHT, MAX_IMAGE_WIDTH, RgbdFrame};

pub use driver::{CameraDriver, CameraSettings, CameraStats};

/// Largest width a frame carries, px.
pub const MAX_WIDTH: u32 = MAX_IMAGE_WIDTH as u32;
/// Largest height a frame carries, px.
pub const MAX_HEIGHT: u32 = MAX_IMAGE_HEIGHT as u32;

/// The error a [`FrameOutputs`] implementation reports (the daemon's is a `BusError`).
pub type OutputError = Box<dyn std::error::Error + Send + Sync>;

/// Where a camera driver puts what it produces.
///
/// The daemon implements it on the bus (`frame` with `Publisher::publish_in_place`, which
/// zeroes the loaned sample before `fill` runs); tests and tools use [`FrameBuffer`].
pub trait FrameOutputs {
    /// Provides a frame for `fill` to write and publishes it afterwards. `fill` sets
    /// every header field and the used part of the images; it is called exactly once
    /// when this returns `Ok`.
    fn frame(&mut self, fill: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), OutputError>;
    /// The camera's intrinsics and depth scale (after every (re)connect).
    fn info(&mut self, info: &CameraInfo);
    /// A health report (every second and on every state change).
    fn health(&mut self, h: &DeviceHealth);
}

pub use viwo_bus::boxed_zeroed;

/// A [`FrameOutputs`] that keeps the latest frame in one heap buffer (for tests and
/// tools). Like the bus, it zeroes the frame before every fill.
#[derive(Debug)]
pub struct FrameBuffer {
    /// The latest frame.
    pub frame: Box<RgbdFrame>,
    /// Frames written so far.
    pub frames: u64,
    /// Intrinsics reports in order.
    pub infos: Vec<CameraInfo>,
    /// Health reports in order.
    pub health: Vec<DeviceHealth>,
    /// When set, `frame` fails with this message instead of publishing (to test how
    /// the driver handles a bus that refuses samples).
    pub fail_with: Option<String>,
}

impl FrameBuffer {
    /// An empty buffer (allocates one frame, zeroed).
    pub fn new() -> Self {
        FrameBuffer {
            frame: boxed_zeroed(),
            frames: 0,
            infos: Vec::new(),
            health: Vec::new(),
            fail_with: None,
        }
    }
}

impl Default for FrameBuffer {
    fn default() -> Self {
        FrameBuffer::new()
    }
}

impl FrameOutputs for FrameBuffer {
    fn frame(&mut self, fill: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), OutputError> {
        if let Some(msg) = &self.fail_with {
            return Err(msg.clone().into());
        }
        let slot: *mut RgbdFrame = &mut *self.frame;
        // SAFETY: `slot` points to the live, exclusively borrowed frame; all-zero bytes
        // are a valid RgbdFrame (`Zeroable`), which is what the bus's loan gives `fill`.
        unsafe { std::ptr::write_bytes(slot, 0, 1) };
        fill(&mut self.frame);
        self.frames += 1;
        Ok(())
    }

    fn info(&mut self, info: &CameraInfo) {
        self.infos.push(*info);
    }

    fn health(&mut self, h: &DeviceHealth) {
        self.health.push(*h);
    }
}

pub use viwo_core::config::ConfigProblem;
use viwo_core::config::join as join_problems;

/// Errors of the camera drivers. They name the device and what to check;
/// [`CameraError::is_retryable`] says whether reopening later can help.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The configuration cannot work; fix the listed keys.
    #[error("invalid camera configuration: {}", join_problems(.0))]
    Config(Vec<ConfigProblem>),
    /// No matching camera is connected (yet).
    #[error("{what}")]
    NoDevice {
        /// What was looked for and what was found, with what to check.
        what: String,
    },
    /// The device node could not be opened or queried.
    #[error("{message}: {source}; {hint}")]
    Open {
        /// What failed, naming the device.
        message: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
        /// What to check.
        hint: String,
    },
    /// The device does not offer what was asked for (format, size, frame rate, node type).
    #[error("{device}: {message}")]
    Unsupported {
        /// Device node or camera name.
        device: String,
        /// What was requested, what the device set or supports, and which key to change.
        message: String,
    },
    /// Streaming failed (the device went away, or an ioctl failed).
    #[error("{device}: {what}: {source}")]
    Io {
        /// Device node.
        device: String,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// librealsense2 reported an error.
    #[error("{device}: {what}: {message}")]
    Library {
        /// Camera name or serial number.
        device: String,
        /// What was being done.
        what: &'static str,
        /// librealsense2's message.
        message: String,
    },
    /// One frame could not be converted (it is published without images, flags 0).
    #[error("{device}: frame {sequence}: {source}")]
    Convert {
        /// Device node.
        device: String,
        /// The device's frame sequence number.
        sequence: u64,
        /// Why.
        #[source]
        source: convert::ConvertError,
    },
    /// The clock translator settings are invalid.
    #[error("invalid camera clock settings: {0}")]
    Clock(#[source] viwo_core::timesync::TimeSyncError),
    /// The outputs refused a frame (e.g. the bus could not loan a sample).
    #[error("frame could not be published: {0}")]
    Output(#[source] OutputError),
}

impl CameraError {
    /// Whether trying again later (the driver reopens with backoff) can succeed. False
    /// for configuration errors, which need the configuration changed.
    pub fn is_retryable(&self) -> bool {
        !matches!(self, CameraError::Config(_) | CameraError::Clock(_))
    }
}

/// Reconnect and stall settings of a camera (`[camera.*.link]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraLinkSettings {
    /// No frame for this long marks the camera stalled, ms.
    pub stall_timeout_ms: u64,
    /// A camera stalled this long is closed and reopened, ms.
    pub reopen_after_ms: u64,
    /// First retry delay after a failed open, ms.
    pub reconnect_min_ms: u64,
    /// Retry delay cap, ms (doubles from the minimum up to this).
    pub reconnect_max_ms: u64,
}

impl Default for CameraLinkSettings {
    fn default() -> Self {
        // A camera takes up to a second or two to enumerate after a replug and about one
        // to start streaming, so retries are slower than the serial links'.
        CameraLinkSettings {
            stall_timeout_ms: 500,
            reopen_after_ms: 3000,
            reconnect_min_ms: 250,
            reconnect_max_ms: 4000,
        }
    }
}

impl CameraLinkSettings {
    /// Every problem, keys below `link.`.
    pub fn problems(&self) -> Vec<ConfigProblem> {
        let mut p = Vec::new();
        let mut bad =
            |key: &str, message: &str| p.push(ConfigProblem::new(format!("link.{key}"), message));
        if self.stall_timeout_ms == 0 {
            bad("stall_timeout_ms", "must be > 0");
        }
        if self.reopen_after_ms < self.stall_timeout_ms {
            bad("reopen_after_ms", "must be ≥ stall_timeout_ms");
        }
        if self.reconnect_min_ms == 0 {
            bad("reconnect_min_ms", "must be > 0");
        }
        if self.reconnect_max_ms < self.reconnect_min_ms {
            bad("reconnect_max_ms", "must be ≥ reconnect_min_ms");
        }
        p
    }
}

/// Pinhole intrinsics given in the configuration, for cameras that do not report their
/// own (V4L2 has no calibration interface).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Focal length x, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
    /// Distortion coefficients k1, k2, p1, p2, k3 (OpenCV's order; default 0).
    #[serde(default)]
    pub distortion: [f64; 5],
    /// What the coefficients mean: `plumb_bob` (default: OpenCV / ROS
    /// `camera_calibration`), `inverse_brown_conrady` (librealsense) or `none`.
    #[serde(default)]
    pub distortion_model: viwo_bus::DistortionModel,
}

/// How the time of a frame is known.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameStamp {
    /// The camera's own µs clock (32-bit, wraps every 71.6 min) at the middle of the
    /// exposure: translated to host time by the driver's clock translator.
    DeviceMicros(u32),
    /// Already host monotonic time of the middle of the exposure (V4L2 buffers stamped
    /// with `CLOCK_MONOTONIC`), ns; `device_ns` is the stamp as the device gave it.
    HostMonotonic {
        /// Mid-exposure host time, ns.
        t_ns: u64,
        /// The raw buffer timestamp, ns.
        device_ns: u64,
    },
    /// A timestamp on an unknown clock (V4L2 `TIMESTAMP_UNKNOWN`, e.g. wall-clock time),
    /// µs: translated like a device clock (offset and rate estimated against receive
    /// times).
    ForeignMicros(u64),
    /// No usable timestamp: the receive time minus the configured latency is used.
    None,
}

/// What a source reports about a frame it holds, before the frame is filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameMeta {
    /// Host time the frame was received (dequeued), ns.
    pub t_rx_ns: u64,
    /// The frame's timestamp.
    pub stamp: FrameStamp,
    /// The device's frame counter, when it has one (gaps are frames lost).
    pub sequence: Option<u64>,
    /// Bytes the device delivered for this frame (all streams).
    pub bytes: u64,
}

/// Counters a source keeps of frames it dropped itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SourceStats {
    /// Frames the device marked as corrupted (`V4L2_BUF_FLAG_ERROR`), or that failed a
    /// size check before pairing; not delivered.
    pub corrupt: u64,
    /// Color frames delivered without depth because no depth frame matched in time.
    pub unpaired_color: u64,
    /// Depth frames discarded because no color frame matched them.
    pub unpaired_depth: u64,
}

/// One camera backend. The [`CameraDriver`] calls `open` (with backoff until it works),
/// then per frame `next_frame` → `fill` (inside the output's loan) → `release`, and
/// `close` on a disconnect or at shutdown.
pub trait CameraSource {
    /// The device's name for logs and health (`/dev/video0`, `D435 123456789`).
    fn port(&self) -> &str;

    /// Opens the camera and starts streaming. Returns its intrinsics (`t_host_ns` is set
    /// by the driver).
    fn open(&mut self) -> Result<CameraInfo, CameraError>;

    /// Waits at most about `timeout` for the next frame and keeps it until `release`.
    /// `Ok(None)`: no frame in time. An error means the stream is lost; the driver
    /// closes and reopens.
    fn next_frame(&mut self, timeout: Duration) -> Result<Option<FrameMeta>, CameraError>;

    /// Writes the held frame into `frame`: size (`images_mut`), images, `flags`,
    /// `color_format` and `depth_scale_m`. The driver has set the stamps and `seq`.
    fn fill(&mut self, frame: &mut RgbdFrame) -> Result<(), CameraError>;

    /// Hands the held frame's buffers back to the device.
    fn release(&mut self);

    /// Stops streaming and closes the device (also when it is already gone).
    fn close(&mut self);

    /// Frames the source dropped itself.
    fn stats(&self) -> SourceStats {
        SourceStats::default()
    }
}
