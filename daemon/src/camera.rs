//! The camera reader thread on the robot: the D435 (feature `realsense`) or a V4L2/UVC
//! camera, writing frames straight into the loaned shared-memory samples.

use serde::Deserialize;
use viwo_bus::{Bus, CameraInfo, DeviceHealth, Publisher, RgbdFrame};
use viwo_core::config::ConfigProblem;
use viwo_drivers::camera::realsense::D435Config;
use viwo_drivers::camera::v4l2::{V4l2Config, V4l2Source};
use viwo_drivers::camera::{CameraDriver, FrameOutputs, OutputError};

use crate::runner::{Running, Spawner, StartError};

/// Which camera driver reads the camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum CameraKind {
    /// Intel RealSense D435 through librealsense2 (build with `--features realsense`).
    #[default]
    Realsense,
    /// Any V4L2 (UVC) camera, optionally with a Z16 depth node.
    V4l2,
}

/// `[camera]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSection {
    /// Read a camera (on the robot; `--sim` renders its own).
    pub enabled: bool,
    /// `realsense` or `v4l2`.
    pub driver: CameraKind,
    /// `[camera.realsense]`.
    pub realsense: D435Config,
    /// `[camera.v4l2]`.
    pub v4l2: V4l2Config,
}

impl Default for CameraSection {
    fn default() -> Self {
        CameraSection {
            enabled: false,
            driver: CameraKind::Realsense,
            realsense: D435Config::default(),
            v4l2: V4l2Config::default(),
        }
    }
}

impl CameraSection {
    /// Every problem with its key path (only for the selected driver).
    pub fn problems(&self) -> Vec<ConfigProblem> {
        if !self.enabled {
            return Vec::new();
        }
        let (prefix, problems) = match self.driver {
            CameraKind::Realsense => ("camera.realsense", self.realsense.problems()),
            CameraKind::V4l2 => ("camera.v4l2", self.v4l2.problems()),
        };
        let mut out: Vec<ConfigProblem> = problems.into_iter().map(|p| p.under(prefix)).collect();
        if self.driver == CameraKind::Realsense && !cfg!(feature = "realsense") {
            out.push(ConfigProblem::new(
                "camera.driver",
                "this viwod was built without librealsense2 support: rebuild with \
                 `cargo build --release -p viwod --features realsense` (see drivers/README.md), \
                 or use driver = \"v4l2\"",
            ));
        }
        out
    }
}

/// Publishes what a camera driver produces; frames are filled in place.
struct BusFrames {
    frames: Publisher<RgbdFrame>,
    info: Publisher<CameraInfo>,
    health: Publisher<DeviceHealth>,
}

impl FrameOutputs for BusFrames {
    fn frame(&mut self, fill: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), OutputError> {
        self.frames
            .publish_in_place(|f| fill(f))
            .map(|_| ())
            .map_err(Into::into)
    }
    fn info(&mut self, info: &CameraInfo) {
        if let Err(e) = self.info.publish_in_place(|i| *i = *info) {
            tracing::warn!(error = %e, "camera info not published");
        }
    }
    fn health(&mut self, h: &DeviceHealth) {
        if let Err(e) = self.health.publish(h) {
            tracing::debug!(error = %e, "camera health");
        }
    }
}

/// Starts the camera thread.
///
/// # Errors
///
/// [`StartError`] when the thread cannot start or the driver cannot be built.
pub fn spawn_camera(cam: &CameraSection, spawner: &Spawner) -> Result<Running, StartError> {
    let cam = cam.clone();
    let outputs = |bus: &Bus| -> Result<BusFrames, String> {
        let e = |e: viwo_bus::BusError| format!("cannot create the camera's publishers: {e}");
        Ok(BusFrames {
            frames: bus.publisher().map_err(e)?,
            info: bus.publisher().map_err(e)?,
            health: bus.publisher().map_err(e)?,
        })
    };
    match cam.driver {
        CameraKind::V4l2 => spawner.spawn_component("camera", Some("camera"), move |cx| {
            let settings = cam.v4l2.driver_settings();
            let src = V4l2Source::new(cam.v4l2.clone(), cx.clock.clone());
            CameraDriver::new(src, settings, cx.clock.clone(), outputs(cx.bus)?)
                .map_err(|e| e.to_string())
        }),
        #[cfg(feature = "realsense")]
        CameraKind::Realsense => spawner.spawn_component("camera", Some("camera"), move |cx| {
            let settings = cam.realsense.driver_settings();
            let src = viwo_drivers::camera::realsense::D435Source::new(
                cam.realsense.clone(),
                cx.clock.clone(),
            );
            CameraDriver::new(src, settings, cx.clock.clone(), outputs(cx.bus)?)
                .map_err(|e| e.to_string())
        }),
        #[cfg(not(feature = "realsense"))]
        CameraKind::Realsense => {
            let _ = outputs;
            Err(StartError::Device {
                device: "camera",
                message: "camera.driver = \"realsense\" but this viwod was built without the \
                          `realsense` feature"
                    .into(),
            })
        }
    }
}
