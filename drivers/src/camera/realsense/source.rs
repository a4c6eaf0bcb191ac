//! The D435 through librealsense2 (feature `realsense`); see the [parent module](super).

use std::collections::HashSet;
use std::ffi::CString;
use std::sync::Arc;
use std::time::Duration;

use realsense_rust::config::Config as RsConfig;
use realsense_rust::context::Context;
use realsense_rust::frame::{ColorFrame, DepthFrame, FrameEx};
use realsense_rust::kind::{
    Rs2CameraInfo, Rs2Extension, Rs2Format, Rs2FrameMetadata, Rs2Option, Rs2StreamKind,
    Rs2TimestampDomain,
};
use realsense_rust::pipeline::{ActivePipeline, FrameWaitError, InactivePipeline};
use realsense_rust::processing_blocks::align::Align;
use viwo_bus::{CameraInfo, ColorFormat, DistortionModel, FixedName, RgbdFrame};
use viwo_core::time::Clock;

use super::D435Config;
use crate::camera::convert;
use crate::camera::{CameraError, CameraSource, FrameMeta, FrameStamp};

/// A connected RealSense device, as enumerated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceSummary {
    /// Product name (`Intel RealSense D435`).
    pub name: String,
    /// Serial number.
    pub serial: String,
    /// USB type (`3.2`; a D435 on USB 2 cannot stream color + depth at 30 fps).
    pub usb: String,
    /// Firmware version.
    pub firmware: String,
}

fn lib_err(device: &str, what: &'static str, e: impl std::fmt::Display) -> CameraError {
    CameraError::Library {
        device: device.into(),
        what,
        message: e.to_string(),
    }
}

fn info_text(d: &realsense_rust::device::Device, key: Rs2CameraInfo) -> String {
    d.info(key)
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Creates a librealsense2 context and lists the connected RealSense devices.
pub fn enumerate() -> Result<Vec<DeviceSummary>, CameraError> {
    let ctx = Context::new().map_err(|e| lib_err("librealsense2", "creating a context", e))?;
    Ok(summaries(&ctx.query_devices(HashSet::new())))
}

fn summaries(devices: &[realsense_rust::device::Device]) -> Vec<DeviceSummary> {
    devices
        .iter()
        .map(|d| DeviceSummary {
            name: info_text(d, Rs2CameraInfo::Name),
            serial: info_text(d, Rs2CameraInfo::SerialNumber),
            usb: info_text(d, Rs2CameraInfo::UsbTypeDescriptor),
            firmware: info_text(d, Rs2CameraInfo::FirmwareVersion),
        })
        .collect()
}

/// librealsense's align block, movable to the camera thread.
struct SendAlign(Align);

// SAFETY: a librealsense2 processing block and its frame queue are thread-safe C++
// objects (the C API may be called from any thread); this wrapper is only used through
// `&mut` from the one thread that owns the source, and is never cloned (cloning `Align`
// would free the block twice).
unsafe impl Send for SendAlign {}

/// The aligned pair of the last frame set.
struct HeldFrames {
    color: ColorFrame,
    depth: Option<DepthFrame>,
}

/// An open D435.
struct Streaming {
    // Drop order: frames reference the pipeline's buffers, the pipeline the context.
    held: Option<HeldFrames>,
    align: SendAlign,
    pipeline: Option<ActivePipeline>,
    _context: Context,
    depth_scale_m: f32,
}

impl Drop for Streaming {
    fn drop(&mut self) {
        self.held = None;
        if let Some(p) = self.pipeline.take() {
            // Stop explicitly so the camera is released before the context goes away.
            drop(p.stop());
        }
    }
}

/// A D435 as a [`CameraSource`].
pub struct D435Source {
    cfg: D435Config,
    clock: Arc<dyn Clock>,
    port: String,
    open: Option<Streaming>,
    warned_no_metadata: bool,
}

impl std::fmt::Debug for D435Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("D435Source")
            .field("port", &self.port)
            .field("open", &self.open.is_some())
            .finish()
    }
}

impl D435Source {
    /// A source for the configured camera; nothing is opened until
    /// [`CameraSource::open`].
    pub fn new(cfg: D435Config, clock: Arc<dyn Clock>) -> Self {
        let port = match &cfg.serial {
            Some(s) => format!("D435 {s}"),
            None => "D435".to_string(),
        };
        D435Source {
            cfg,
            clock,
            port,
            open: None,
            warned_no_metadata: false,
        }
    }

    fn stamp(&mut self, color: &ColorFrame) -> FrameStamp {
        if let Some(t) = color.metadata(Rs2FrameMetadata::SensorTimestamp) {
            // The 32-bit counter: the translator unwraps it (truncation is the point).
            return FrameStamp::DeviceMicros(t as u32);
        }
        if let Some(t) = color.metadata(Rs2FrameMetadata::FrameTimestamp) {
            let half_exp = color
                .metadata(Rs2FrameMetadata::ActualExposure)
                .map_or(0, |e| (e / 2) as u32);
            return FrameStamp::DeviceMicros((t as u32).wrapping_sub(half_exp));
        }
        if color.timestamp_domain() == Rs2TimestampDomain::HardwareClock {
            // ms on the hardware clock (as f64): back to the µs counter.
            return FrameStamp::DeviceMicros((color.timestamp() * 1000.0) as u64 as u32);
        }
        if !self.warned_no_metadata {
            self.warned_no_metadata = true;
            tracing::warn!(
                port = %self.port,
                domain = color.timestamp_domain().as_str(),
                "no frame metadata (kernel without UVC metadata support?): stamps are receive \
                 times minus latency_us"
            );
        }
        FrameStamp::None
    }
}

/// Pixel data of a librealsense frame (empty when librealsense gives no buffer).
fn frame_bytes<K>(f: &realsense_rust::frame::ImageFrame<K>) -> &[u8] {
    let n = f.get_data_size();
    // SAFETY: `get_data` only reads the frame's data pointer from librealsense; `f` is a
    // live frame.
    let p = unsafe { f.get_data() } as *const std::os::raw::c_void as *const u8;
    // A frame without data (an error inside librealsense) is a null pointer; the caller
    // refuses a frame whose size is not the stream's.
    if p.is_null() || n == 0 || n > isize::MAX as usize {
        return &[];
    }
    // SAFETY: `p` is non-null and librealsense guarantees that the frame's data buffer of
    // `get_data_size()` bytes stays valid and unchanged while the frame is referenced;
    // `f` holds that reference for the lifetime of the returned slice.
    unsafe { std::slice::from_raw_parts(p, n) }
}

impl CameraSource for D435Source {
    fn port(&self) -> &str {
        &self.port
    }

    fn open(&mut self) -> Result<CameraInfo, CameraError> {
        self.open = None;
        let context = Context::new()
            .map_err(|e| lib_err(&self.port, "creating the librealsense2 context", e))?;
        // One enumeration for both: a camera plugged in between two would shift them.
        let devices = context.query_devices(HashSet::new());
        let all = summaries(&devices);
        let found = devices.into_iter().zip(all.iter()).find(|(_, s)| {
            s.name.contains("D435")
                && self
                    .cfg
                    .serial
                    .as_ref()
                    .is_none_or(|want| &s.serial == want)
        });
        let Some((device, summary)) = found else {
            let list = if all.is_empty() {
                String::new()
            } else {
                format!(
                    ": {}",
                    all.iter()
                        .map(|s| format!("{} #{}", s.name, s.serial))
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            let wanted = match &self.cfg.serial {
                Some(s) => format!("no D435 with serial {s} found"),
                None => "no D435 found".to_string(),
            };
            return Err(CameraError::NoDevice {
                what: format!(
                    "{wanted} ({} RealSense devices connected{list}); check the USB 3 cable and \
                     port (`lsusb | grep 8086`), the udev rules (99-realsense-libusb.rules) and \
                     `serial` in [camera.realsense]",
                    all.len()
                ),
            });
        };
        self.port = format!("D435 {}", summary.serial);
        if !summary.usb.starts_with('3') {
            tracing::warn!(
                port = %self.port,
                usb = %summary.usb,
                "D435 is on a USB {} link: color + depth at full rate needs USB 3",
                summary.usb
            );
        }

        // viwo translates the hardware clock itself (see the module docs).
        let mut depth_scale_m = 0.001f32;
        for mut sensor in device.sensors() {
            if sensor.supports_option(Rs2Option::GlobalTimeEnabled)
                && !sensor.is_option_read_only(Rs2Option::GlobalTimeEnabled)
                && let Err(e) = sensor.set_option(Rs2Option::GlobalTimeEnabled, 0.0)
            {
                tracing::warn!(port = %self.port, error = %e, "cannot disable global time");
            }
            if sensor.extension() == Rs2Extension::DepthSensor
                && let Some(u) = sensor.get_option(Rs2Option::DepthUnits)
            {
                depth_scale_m = u;
            }
        }

        let serial = CString::new(summary.serial.clone())
            .map_err(|e| lib_err(&self.port, "reading the serial number", e))?;
        let (w, h, fps) = (
            self.cfg.width as usize,
            self.cfg.height as usize,
            self.cfg.fps as usize,
        );
        let mut config = RsConfig::new();
        config
            .enable_device_from_serial(&serial)
            .map_err(|e| lib_err(&self.port, "selecting the camera", e))?
            .disable_all_streams()
            .map_err(|e| lib_err(&self.port, "configuring streams", e))?
            .enable_stream(Rs2StreamKind::Color, None, w, h, Rs2Format::Rgb8, fps)
            .map_err(|e| lib_err(&self.port, "enabling the color stream", e))?
            .enable_stream(Rs2StreamKind::Depth, None, w, h, Rs2Format::Z16, fps)
            .map_err(|e| lib_err(&self.port, "enabling the depth stream", e))?;
        let pipeline = InactivePipeline::try_from(&context)
            .map_err(|e| lib_err(&self.port, "creating a pipeline", e))?;
        if !pipeline.can_resolve(&config) {
            return Err(CameraError::Unsupported {
                device: self.port.clone(),
                message: format!(
                    "cannot stream color RGB8 + depth Z16 at {w}x{h} {fps} fps (USB {} link; \
                     `rs-enumerate-devices` lists the modes): change width/height/fps in \
                     [camera.realsense]",
                    summary.usb
                ),
            });
        }
        let pipeline = pipeline
            .start(Some(config))
            .map_err(|e| lib_err(&self.port, "starting the pipeline", e))?;

        let mut info = CameraInfo {
            width: self.cfg.width,
            height: self.cfg.height,
            depth_scale_m,
            fps: self.cfg.fps as f32,
            frame_id: FixedName::new(&self.cfg.frame_id),
            device: FixedName::new(&format!("{} {}", summary.name, summary.serial)),
            ..CameraInfo::default()
        };
        let color_profile = pipeline
            .profile()
            .streams()
            .iter()
            .find(|s| s.kind() == Rs2StreamKind::Color);
        match color_profile.map(|s| s.intrinsics()) {
            Some(Ok(i)) => {
                info.fx = f64::from(i.fx());
                info.fy = f64::from(i.fy());
                info.cx = f64::from(i.ppx());
                info.cy = f64::from(i.ppy());
                info.distortion = i.0.coeffs.map(f64::from);
                info.distortion_model = distortion_model_of(i.0.model as i32, &info.distortion)
                    .map_err(|m| lib_err(&self.port, "reading the color intrinsics", m))?
                    as u32;
            }
            Some(Err(e)) => {
                return Err(lib_err(&self.port, "reading the color intrinsics", e));
            }
            None => {
                return Err(lib_err(
                    &self.port,
                    "reading the color intrinsics",
                    "the started pipeline has no color stream",
                ));
            }
        }
        let align = Align::new(Rs2StreamKind::Color, 1)
            .map_err(|e| lib_err(&self.port, "creating the align block", e))?;
        tracing::info!(
            port = %self.port,
            firmware = %summary.firmware,
            usb = %summary.usb,
            depth_scale_m,
            "D435 streaming"
        );
        self.open = Some(Streaming {
            held: None,
            align: SendAlign(align),
            pipeline: Some(pipeline),
            _context: context,
            depth_scale_m,
        });
        Ok(info)
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<Option<FrameMeta>, CameraError> {
        let port = self.port.clone();
        let Some(s) = self.open.as_mut() else {
            return Err(lib_err(&port, "reading a frame", "the camera is not open"));
        };
        s.held = None;
        let Some(pipeline) = s.pipeline.as_mut() else {
            return Err(lib_err(&port, "reading a frame", "the pipeline is stopped"));
        };
        let frames = match pipeline.wait(Some(timeout)) {
            Ok(f) => f,
            Err(FrameWaitError::DidTimeoutBeforeFrameArrival) => return Ok(None),
            Err(e) => return Err(lib_err(&port, "waiting for frames (unplugged?)", e)),
        };
        let t_rx_ns = self.clock.now_ns();
        s.align
            .0
            .queue(frames)
            .map_err(|e| lib_err(&port, "aligning depth to color", e))?;
        let aligned = s
            .align
            .0
            .wait(Duration::from_millis(500))
            .map_err(|e| lib_err(&port, "aligning depth to color", e))?;
        let Some(color) = aligned.frames_of_type::<ColorFrame>().into_iter().next() else {
            // A frame set without color (the streams start at different times).
            return Ok(None);
        };
        let depth = aligned.frames_of_type::<DepthFrame>().into_iter().next();
        let bytes =
            (color.get_data_size() + depth.as_ref().map_or(0, |d| d.get_data_size())) as u64;
        let sequence = Some(color.frame_number());
        let stamp = self.stamp(&color);
        if let Some(s) = self.open.as_mut() {
            s.held = Some(HeldFrames { color, depth });
        }
        Ok(Some(FrameMeta {
            t_rx_ns,
            stamp,
            sequence,
            bytes,
        }))
    }

    fn fill(&mut self, frame: &mut RgbdFrame) -> Result<(), CameraError> {
        let port = &self.port;
        let Some(s) = self.open.as_ref() else {
            return Ok(());
        };
        let Some(held) = s.held.as_ref() else {
            return Ok(());
        };
        let (w, h) = (held.color.width() as u32, held.color.height() as u32);
        let sequence = held.color.frame_number();
        let conv = |source| CameraError::Convert {
            device: port.clone(),
            sequence,
            source,
        };
        frame.color_format = ColorFormat::Rgb8 as u32;
        let (rgb, depth_out) = frame.images_mut(w, h);
        if held.color.stream_profile().format() != Rs2Format::Rgb8 {
            return Err(lib_err(
                port,
                "reading a color frame",
                "the color frame is not RGB8",
            ));
        }
        convert::rgb_copy(frame_bytes(&held.color), held.color.stride(), w, h, rgb)
            .map_err(conv)?;
        let mut flags = RgbdFrame::HAS_COLOR;
        if let Some(d) = &held.depth
            && (d.width() as u32, d.height() as u32) == (w, h)
        {
            convert::z16_copy(frame_bytes(d), d.stride(), w, h, depth_out).map_err(conv)?;
            flags |= RgbdFrame::HAS_DEPTH;
            frame.depth_scale_m = s.depth_scale_m;
        }
        frame.flags = flags;
        Ok(())
    }

    fn release(&mut self) {
        if let Some(s) = self.open.as_mut() {
            s.held = None;
        }
    }

    fn close(&mut self) {
        self.open = None;
    }
}

/// The bus model of a librealsense `rs2_distortion` value (the C enum's order: none,
/// modified Brown–Conrady, inverse Brown–Conrady, F-theta, Brown–Conrady,
/// Kannala–Brandt). The modified model (tangential terms applied after the radial ones)
/// is taken as plumb-bob: the two differ by products of the tangential and radial
/// coefficients, far below a pixel for a D4xx colour lens. Fisheye models are refused,
/// not silently treated as pinhole.
fn distortion_model_of(model: i32, coeffs: &[f64; 5]) -> Result<DistortionModel, String> {
    if coeffs.iter().all(|c| *c == 0.0) {
        return Ok(DistortionModel::None);
    }
    match model {
        0 => Ok(DistortionModel::None),
        1 | 4 => Ok(DistortionModel::PlumbBob),
        2 => Ok(DistortionModel::InverseBrownConrady),
        m => Err(format!(
            "the color stream's distortion model (rs2_distortion {m}) is a fisheye model, \
             which the SLAM does not handle"
        )),
    }
}
