//! The Intel RealSense D435 through librealsense2 (`realsense-rust`; cargo feature
//! `realsense`).
//!
//! Streams color RGB8 and depth Z16 at 640×480 or 848×480, aligns depth to color with
//! librealsense's align processing block (so one set of intrinsics, the color camera's,
//! serves both images), reads the depth scale from the depth sensor's `DEPTH_UNITS`
//! option, and publishes the color intrinsics as [`CameraInfo`].
//!
//! # Timestamps
//!
//! Frames carry the camera's hardware clock in their metadata: `SENSOR_TIMESTAMP` (µs,
//! middle of the exposure) or, where only that is available, `FRAME_TIMESTAMP` (start of
//! readout) minus half the `ACTUAL_EXPOSURE`. The value is the camera's 32-bit µs
//! counter, which wraps every 71.6 minutes. librealsense's "global time" (its own
//! device→host mapping) is switched off on every sensor: it has mis-stepped at that wrap
//! for years (librealsense issues #7922, #12451), and viwo maps every device clock the same
//! way anyway, through the [`ClockTranslator`](viwo_core::timesync::ClockTranslator)
//! (tick 1 µs, 32-bit wrap unwrapped against host time, nominal period 1/fps). The
//! hardware frame counter gives the drop count.
//!
//! Metadata needs the kernel's UVC metadata support (librealsense's DKMS patch on older
//! kernels, stock since 4.16 for D4xx through the metadata node) or the RSUSB backend;
//! without it the frames only have host receive times, and the driver uses the receive
//! time minus `latency_us` (warned once).

use serde::Deserialize;

use super::{CameraLinkSettings, CameraSettings, ConfigProblem};

#[cfg(feature = "realsense")]
mod source;
#[cfg(feature = "realsense")]
pub use source::{D435Source, DeviceSummary, enumerate};

/// The `[camera.realsense]` section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct D435Config {
    /// Serial number of the camera to use; the first D435 found when unset.
    pub serial: Option<String>,
    /// Image width, px: 640 or 848.
    pub width: u32,
    /// Image height, px: 480.
    pub height: u32,
    /// Frame rate, Hz: 6, 15, 30 or 60.
    pub fps: u32,
    /// Latency from mid-exposure to the host's receipt when nothing is queued, µs
    /// (readout, USB transfer, librealsense's processing). The one-way clock fit finds
    /// the least-delayed frames but cannot see this constant: measure it on the robot.
    pub latency_us: u64,
    /// Optical frame name published in `CameraInfo`.
    pub frame_id: String,
    /// Reconnect and stall supervision.
    pub link: CameraLinkSettings,
}

impl Default for D435Config {
    fn default() -> Self {
        D435Config {
            serial: None,
            width: 640,
            height: 480,
            fps: 30,
            latency_us: 35_000,
            frame_id: "camera_color_optical_frame".into(),
            link: CameraLinkSettings::default(),
        }
    }
}

impl D435Config {
    /// Every problem in the section (keys relative to it), empty if it can work.
    pub fn problems(&self) -> Vec<ConfigProblem> {
        let mut p = Vec::new();
        if !matches!((self.width, self.height), (640, 480) | (848, 480)) {
            p.push(ConfigProblem::new(
                "width",
                format!(
                    "{}x{} is not a D435 color+depth mode viwo carries: use 640x480 or 848x480",
                    self.width, self.height
                ),
            ));
        }
        if ![6, 15, 30, 60].contains(&self.fps) {
            p.push(ConfigProblem::new(
                "fps",
                format!(
                    "{} is not a D435 rate for these sizes (6, 15, 30, 60)",
                    self.fps
                ),
            ));
        }
        if let Some(s) = &self.serial
            && (s.is_empty() || s.contains('\0'))
        {
            p.push(ConfigProblem::new(
                "serial",
                "must be the camera's serial number (`rs-enumerate-devices -s`)",
            ));
        }
        p.extend(self.driver_settings().problems());
        p
    }

    /// The settings the [`CameraDriver`](super::CameraDriver) needs.
    pub fn driver_settings(&self) -> CameraSettings {
        CameraSettings {
            fps: f64::from(self.fps.max(1)),
            latency_us: self.latency_us,
            link: self.link,
        }
    }
}
