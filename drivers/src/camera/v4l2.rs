//! Generic UVC cameras through V4L2: YUYV or MJPEG color converted to RGB8 straight into
//! the frame, and an optional `Z16 ` depth node (a RealSense through `uvcvideo` exposes
//! one on another `/dev/videoN`) paired with the color frames by timestamp.
//!
//! # Format negotiation
//!
//! The configured format, size and rate are requested (`VIDIOC_S_FMT`, `VIDIOC_S_PARM`)
//! and what the driver actually set is read back. A different pixel format or size is an
//! error that names what was asked for, what was set and what the device offers; a
//! different frame rate is a warning (the frames are still usable) and the rate the
//! driver set is what `CameraInfo.fps` reports.
//!
//! # Timestamps
//!
//! Every buffer's flags say which clock stamped it and at which instant:
//!
//! - `TIMESTAMP_MONOTONIC` (uvcvideo, vivid, every modern driver): the stamp is already
//!   on the host's `CLOCK_MONOTONIC`, so it is used directly, moved to the middle of the
//!   exposure: + exposure/2 for a start-of-exposure stamp (`TSTAMP_SRC_SOE`, what
//!   uvcvideo sets), − `readout_us` − exposure/2 for an end-of-frame stamp
//!   (`TSTAMP_SRC_EOF`). The exposure comes from `exposure_us` in the configuration or
//!   else from the `exposure_absolute` control (read at open and at most once a second,
//!   since auto exposure changes it). **When neither is known** the stamp stays at the
//!   instant the flags name (start of exposure for uvcvideo: early by half an exposure,
//!   ≤ 16 ms at 30 fps); EOF stamps still lose `readout_us`.
//! - `TIMESTAMP_UNKNOWN` (old drivers; often wall-clock time): translated like a device
//!   clock (µs, offset and rate fitted against the receive times by a
//!   [`ClockTranslator`](viwo_core::timesync::ClockTranslator)).
//! - `TIMESTAMP_COPY` or a zero stamp: no usable stamp; the receive time minus
//!   `latency_us` is used.
//!
//! The buffers' `sequence` numbers give the drop count (a gap of n means n − 1 frames
//! were lost in the kernel or on the bus).
//!
//! # Depth pairing
//!
//! With `depth_device` set, both nodes stream; each dequeued buffer is held (not
//! requeued) until its partner arrives. A color frame and a depth frame whose
//! mid-exposure stamps differ by at most `pair_tolerance_us` (default: half a frame
//! period) are published together; a color frame whose depth does not come within two
//! frame periods is published alone (`HAS_COLOR` only); stale depth frames are dropped.
//! V4L2 depth is the depth imager's raw geometry: it is **not registered to the color
//! image** (librealsense's align block does that on the `realsense` path), so it is only
//! accepted at the color image's size.
//!
//! # Why the streaming ioctls are done here
//!
//! The `v4l` crate opens the device and provides the ioctl/mmap wrappers and the kernel
//! structs used below, but its `io::mmap::Stream` cannot hold a dequeued buffer across
//! calls (needed for pairing), requeues a buffer twice after a timed-out `next()`, and
//! panics in `Drop` on some errors; its format/capability conversions also panic on
//! values they do not know (a new colorspace, a non-UTF-8 card name). A daemon must not
//! panic on what a device reports, so buffers, formats and controls are handled here.

use std::io;
use std::mem;
use std::os::raw::c_void;
use std::sync::Arc;
use std::time::Duration;

use serde::Deserialize;
use v4l::buffer::Flags as BufFlags;
use v4l::device::Handle;
use v4l::v4l_sys::{
    v4l2_buffer, v4l2_capability, v4l2_control, v4l2_fmtdesc, v4l2_format, v4l2_frmsizeenum,
    v4l2_requestbuffers, v4l2_streamparm,
};
use v4l::v4l2::{self as v4l2_api, vidioc};
use viwo_bus::{CameraInfo, ColorFormat, FixedName, RgbdFrame};
use viwo_core::time::Clock;

use super::convert::{self, MjpegDecoder, YuvRange};
use super::{
    CameraError, CameraLinkSettings, CameraSettings, CameraSource, ConfigProblem, FrameMeta,
    FrameStamp, Intrinsics, MAX_HEIGHT, MAX_WIDTH, SourceStats,
};

// Kernel UAPI values (linux/videodev2.h); stable ABI, spelled out here so the code does not
// depend on how bindgen names the enums.
const BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
const MEMORY_MMAP: u32 = 1;
const FIELD_ANY: u32 = 0;
const FIELD_NONE: u32 = 1;
const CAP_VIDEO_CAPTURE: u32 = 0x0000_0001;
const CAP_VIDEO_CAPTURE_MPLANE: u32 = 0x0000_1000;
const CAP_META_CAPTURE: u32 = 0x0080_0000;
const CAP_STREAMING: u32 = 0x0400_0000;
const CAP_DEVICE_CAPS: u32 = 0x8000_0000;
const CAP_TIMEPERFRAME: u32 = 0x1000;
const COLORSPACE_JPEG: u32 = 7;
const QUANTIZATION_FULL_RANGE: u32 = 1;
const FRMSIZE_TYPE_DISCRETE: u32 = 1;
/// Exposure time, absolute, in units of 100 µs.
const CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;

/// Pixel format of a V4L2 color stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum V4l2Format {
    /// Packed YUV 4:2:2 (`YUYV`): what every UVC camera offers; 640×480 at 30 fps is
    /// 18 MB/s, fine on USB 2.
    Yuyv,
    /// Motion-JPEG (`MJPG`): for larger sizes or rates on USB 2; costs a decode per frame.
    Mjpeg,
}

impl V4l2Format {
    fn fourcc(self) -> [u8; 4] {
        match self {
            V4l2Format::Yuyv => *b"YUYV",
            V4l2Format::Mjpeg => *b"MJPG",
        }
    }
}

/// The `[camera.v4l2]` section: a UVC camera (and optionally its depth node).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct V4l2Config {
    /// Color capture node, e.g. `/dev/video0` or a udev symlink `/dev/viwo/camera`.
    pub device: String,
    /// Depth capture node streaming `Z16 ` (e.g. a RealSense's depth node), if any.
    pub depth_device: Option<String>,
    /// Image width, px (≤ 848).
    pub width: u32,
    /// Image height, px (≤ 480).
    pub height: u32,
    /// Frame rate requested, Hz.
    pub fps: u32,
    /// Color pixel format: `"yuyv"` or `"mjpeg"`.
    pub format: V4l2Format,
    /// Buffers per node (more absorb longer scheduling hiccups; each is one frame).
    pub buffers: u32,
    /// Metres per depth unit of the depth node (RealSense: 0.001).
    pub depth_scale_m: f32,
    /// Largest difference of mid-exposure stamps for a color and a depth frame to be
    /// paired, µs (default: half a frame period).
    pub pair_tolerance_us: Option<u64>,
    /// Exposure time, µs, for cameras without an `exposure_absolute` control (or to
    /// override it); used to move stamps to the middle of the exposure.
    pub exposure_us: Option<u32>,
    /// Time from the end of the exposure to an end-of-frame stamp (sensor readout and
    /// transfer), µs; subtracted from `TSTAMP_SRC_EOF` stamps.
    pub readout_us: u64,
    /// Latency from mid exposure to receipt when nothing is queued, µs, for frames whose
    /// stamps are not on the host clock (no stamp, or `TIMESTAMP_UNKNOWN`): their time is
    /// the (least-delayed) receive time minus this.
    pub latency_us: u64,
    /// Intrinsics of the color camera (V4L2 cannot report them); without them
    /// `CameraInfo` carries zeros, which SLAM must treat as "uncalibrated".
    pub intrinsics: Option<Intrinsics>,
    /// Optical frame name published in `CameraInfo`.
    pub frame_id: String,
    /// Reconnect and stall supervision.
    pub link: CameraLinkSettings,
}

impl Default for V4l2Config {
    fn default() -> Self {
        V4l2Config {
            device: "/dev/video0".into(),
            depth_device: None,
            width: 640,
            height: 480,
            fps: 30,
            format: V4l2Format::Yuyv,
            buffers: 4,
            depth_scale_m: 0.001,
            pair_tolerance_us: None,
            exposure_us: None,
            readout_us: 0,
            latency_us: 50_000,
            intrinsics: None,
            frame_id: "camera_color_optical_frame".into(),
            link: CameraLinkSettings::default(),
        }
    }
}

impl V4l2Config {
    /// Every problem in the section (keys relative to it), empty if it can work.
    pub fn problems(&self) -> Vec<ConfigProblem> {
        let mut p = Vec::new();
        let mut bad = |key: &str, message: String| p.push(ConfigProblem::new(key, message));
        if self.device.is_empty() {
            bad(
                "device",
                "must name the color capture node, e.g. \"/dev/video0\"".into(),
            );
        }
        if self.depth_device.as_deref() == Some(self.device.as_str()) {
            bad(
                "depth_device",
                "is the same node as `device`; a RealSense exposes depth on another /dev/videoN \
                 (`v4l2-ctl --list-devices`)"
                    .into(),
            );
        }
        if self.width == 0 || self.width > MAX_WIDTH {
            bad("width", format!("{} is not in 1..={MAX_WIDTH}", self.width));
        } else if self.format == V4l2Format::Yuyv && !self.width.is_multiple_of(2) {
            bad(
                "width",
                format!("{} is odd; YUYV needs an even width", self.width),
            );
        }
        if self.height == 0 || self.height > MAX_HEIGHT {
            bad(
                "height",
                format!("{} is not in 1..={MAX_HEIGHT}", self.height),
            );
        }
        if self.fps == 0 || self.fps > 240 {
            bad("fps", format!("{} is not in 1..=240", self.fps));
        }
        if !(2..=32).contains(&self.buffers) {
            bad("buffers", format!("{} is not in 2..=32", self.buffers));
        }
        if !(self.depth_scale_m.is_finite() && self.depth_scale_m > 0.0) {
            bad("depth_scale_m", "must be > 0 (RealSense: 0.001)".into());
        }
        if let Some(i) = &self.intrinsics
            && !(i.fx > 0.0 && i.fy > 0.0 && i.cx.is_finite() && i.cy.is_finite())
        {
            bad(
                "intrinsics",
                "fx and fy must be > 0, cx and cy finite".into(),
            );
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

    fn pair_tolerance_ns(&self, fps: f64) -> u64 {
        match self.pair_tolerance_us {
            Some(us) => us * 1_000,
            None => (0.5e9 / fps.max(1.0)) as u64,
        }
    }
}

fn fourcc_str(code: [u8; 4]) -> String {
    code.iter()
        .map(|&b| {
            if b.is_ascii_graphic() || b == b' ' {
                b as char
            } else {
                '?'
            }
        })
        .collect()
}

fn c_text(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// Issues one ioctl on `fd` with `arg`.
///
/// # Safety
///
/// `request` must take a pointer to exactly `T` (the kernel UAPI fixes the pairs:
/// QUERYCAP ↔ `v4l2_capability`, S_FMT ↔ `v4l2_format`, ...): the kernel reads and
/// writes `size_of::<T>()` bytes through it, and whatever pointers `T` holds must be
/// valid for the request.
unsafe fn ioctl<T>(fd: i32, request: vidioc::_IOC_TYPE, arg: &mut T) -> io::Result<()> {
    // SAFETY: the caller guarantees the request/type pair; `arg` is a live, exclusively
    // borrowed value of that type.
    unsafe { v4l2_api::ioctl(fd, request, arg as *mut T as *mut c_void) }
}

/// Zero-initialized kernel struct.
fn zeroed<T: KernelStruct>() -> T {
    // SAFETY: the kernel structs listed as `KernelStruct` consist of integers, arrays,
    // raw pointers and unions of those, for which all-zero bytes are valid (this is how
    // the V4L2 API expects them to be initialized).
    unsafe { mem::zeroed() }
}

/// Kernel structs for which all-zero bytes are a valid value.
trait KernelStruct {}
impl KernelStruct for v4l2_buffer {}
impl KernelStruct for v4l2_capability {}
impl KernelStruct for v4l2_control {}
impl KernelStruct for v4l2_fmtdesc {}
impl KernelStruct for v4l2_format {}
impl KernelStruct for v4l2_frmsizeenum {}
impl KernelStruct for v4l2_requestbuffers {}
impl KernelStruct for v4l2_streamparm {}

/// Memory-mapped capture buffers of one node.
struct Stream {
    handle: Arc<Handle>,
    maps: Vec<(*mut u8, usize)>,
    streaming: bool,
}

// SAFETY: the mappings are private to this Stream (created in `new`, unmapped in `drop`)
// and only read through `&self` while the buffer is dequeued, so moving the Stream to
// another thread cannot race with anything; the fd is owned by the `Arc<Handle>`.
unsafe impl Send for Stream {}

impl Stream {
    fn new(handle: Arc<Handle>, count: u32) -> io::Result<Stream> {
        // Built empty first so that `Drop` cleans up whatever part of the setup worked.
        let mut s = Stream {
            handle,
            maps: Vec::new(),
            streaming: false,
        };
        let fd = s.handle.fd();
        let mut req: v4l2_requestbuffers = zeroed();
        req.count = count;
        req.type_ = BUF_TYPE_VIDEO_CAPTURE;
        req.memory = MEMORY_MMAP;
        // SAFETY: VIDIOC_REQBUFS takes a v4l2_requestbuffers, which `req` is.
        unsafe { ioctl(fd, vidioc::VIDIOC_REQBUFS, &mut req) }?;
        if req.count < 2 {
            return Err(io::Error::other(format!(
                "the driver granted {} buffers, at least 2 are needed",
                req.count
            )));
        }
        for index in 0..req.count {
            let mut buf: v4l2_buffer = zeroed();
            buf.index = index;
            buf.type_ = BUF_TYPE_VIDEO_CAPTURE;
            buf.memory = MEMORY_MMAP;
            // SAFETY: VIDIOC_QUERYBUF takes a v4l2_buffer, which `buf` is.
            unsafe { ioctl(fd, vidioc::VIDIOC_QUERYBUF, &mut buf) }?;
            let len = buf.length as usize;
            // SAFETY: the union member `offset` is the one the kernel fills for MMAP
            // buffers; reading a u32 from it is always defined.
            let offset = unsafe { buf.m.offset };
            // SAFETY: maps `len` bytes of the device's buffer `index` at the offset the
            // kernel gave for it (a fresh mapping that overlaps no Rust object).
            let ptr = unsafe {
                v4l2_api::mmap(
                    std::ptr::null_mut(),
                    len,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_SHARED,
                    fd,
                    libc::off_t::from(offset),
                )?
            };
            s.maps.push((ptr.cast::<u8>(), len));
        }
        for index in 0..req.count {
            s.queue(index)?;
        }
        let mut typ = BUF_TYPE_VIDEO_CAPTURE;
        // SAFETY: VIDIOC_STREAMON takes the buffer type (a u32), which `typ` is.
        unsafe { ioctl(fd, vidioc::VIDIOC_STREAMON, &mut typ) }?;
        s.streaming = true;
        Ok(s)
    }

    fn fd(&self) -> i32 {
        self.handle.fd()
    }

    fn queue(&self, index: u32) -> io::Result<()> {
        let mut buf: v4l2_buffer = zeroed();
        buf.index = index;
        buf.type_ = BUF_TYPE_VIDEO_CAPTURE;
        buf.memory = MEMORY_MMAP;
        // SAFETY: VIDIOC_QBUF takes a v4l2_buffer, which `buf` is.
        unsafe { ioctl(self.fd(), vidioc::VIDIOC_QBUF, &mut buf) }
    }

    /// A filled buffer, or None if none is ready (the fd is non-blocking).
    fn dequeue(&self) -> io::Result<Option<v4l2_buffer>> {
        let mut buf: v4l2_buffer = zeroed();
        buf.type_ = BUF_TYPE_VIDEO_CAPTURE;
        buf.memory = MEMORY_MMAP;
        // SAFETY: VIDIOC_DQBUF takes a v4l2_buffer, which `buf` is.
        match unsafe { ioctl(self.fd(), vidioc::VIDIOC_DQBUF, &mut buf) } {
            Ok(()) => Ok(Some(buf)),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// The first `bytes` bytes of buffer `index` (which must be dequeued).
    fn data(&self, index: u32, bytes: u32) -> &[u8] {
        match self.maps.get(index as usize) {
            Some(&(ptr, len)) => {
                // SAFETY: the mapping of `len` bytes stays valid until `drop`; the buffer
                // is dequeued (held by the caller), so the device does not write it while
                // this shared borrow of `self` lives.
                unsafe { std::slice::from_raw_parts(ptr, (bytes as usize).min(len)) }
            }
            None => &[],
        }
    }
}

impl Drop for Stream {
    fn drop(&mut self) {
        // Errors are ignored: after an unplug every call fails with ENODEV and there is
        // nothing left to release; the mappings go away with the process otherwise.
        let fd = self.handle.fd();
        if self.streaming {
            let mut typ = BUF_TYPE_VIDEO_CAPTURE;
            // SAFETY: VIDIOC_STREAMOFF takes the buffer type (a u32), which `typ` is.
            let _ = unsafe { ioctl(fd, vidioc::VIDIOC_STREAMOFF, &mut typ) };
        }
        for &(ptr, len) in &self.maps {
            // SAFETY: unmaps a mapping made in `new`; no slice into it outlives `&self`.
            let _ = unsafe { v4l2_api::munmap(ptr.cast::<c_void>(), len) };
        }
        if !self.maps.is_empty() {
            let mut req: v4l2_requestbuffers = zeroed();
            req.type_ = BUF_TYPE_VIDEO_CAPTURE;
            req.memory = MEMORY_MMAP;
            // SAFETY: VIDIOC_REQBUFS takes a v4l2_requestbuffers, which `req` is.
            let _ = unsafe { ioctl(fd, vidioc::VIDIOC_REQBUFS, &mut req) };
        }
    }
}

/// Which stream a node carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Color,
    Depth,
}

/// One open, streaming capture node.
struct Node {
    // Field order matters: the stream (mappings, STREAMOFF) goes before the device closes.
    stream: Stream,
    _dev: v4l::Device,
    path: String,
    card: String,
    fourcc: [u8; 4],
    width: u32,
    height: u32,
    stride: usize,
    range: YuvRange,
    fps: f64,
    exposure_ctrl: bool,
    exposure_us: Option<u32>,
    exposure_read_ns: u64,
}

/// A dequeued buffer waiting to be paired or published.
#[derive(Debug, Clone, Copy)]
struct Held {
    index: u32,
    bytes: u32,
    sequence: u32,
    /// Mid-exposure time on the buffer's clock, ns (0 if unknown).
    mid_ns: u64,
    /// The raw buffer stamp, ns.
    raw_ns: u64,
    /// Which clock stamped it.
    clock: StampClock,
    t_rx_ns: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StampClock {
    Monotonic,
    Unknown,
    None,
}

/// What `next_frame` handed out, kept for `fill` and `release`.
#[derive(Debug, Clone, Copy)]
struct Ready {
    color: Held,
    depth: Option<Held>,
}

/// Where a buffer stamp lies relative to the exposure, and what to subtract or add.
fn mid_exposure_ns(raw_ns: u64, flags: u32, exposure_us: Option<u32>, readout_us: u64) -> u64 {
    let half_exp_ns = exposure_us.map_or(0, |e| u64::from(e) * 500);
    let src = flags & BufFlags::TSTAMP_SRC_MASK.bits();
    if src == BufFlags::TSTAMP_SRC_SOE.bits() {
        raw_ns + half_exp_ns
    } else {
        raw_ns.saturating_sub(readout_us * 1_000 + half_exp_ns)
    }
}

/// Pairs color and depth frames by their stamps (no IO: the source dequeues, this
/// decides, the source requeues what it gives back).
#[derive(Debug, Clone)]
struct Pairer {
    /// Whether a depth stream exists (without one, color frames pass straight through).
    with_depth: bool,
    /// Largest stamp difference of a pair, ns.
    tolerance_ns: u64,
    /// Frame period, ns (a color frame waits at most two for its depth).
    period_ns: u64,
    color: Option<Held>,
    depth: Option<Held>,
}

impl Pairer {
    fn new(with_depth: bool, tolerance_ns: u64, period_ns: u64) -> Self {
        Pairer {
            with_depth,
            tolerance_ns,
            period_ns,
            color: None,
            depth: None,
        }
    }

    /// The time two frames are compared by: the mid-exposure stamp, or the receive
    /// time for unstamped buffers.
    fn time(h: &Held) -> u64 {
        if h.clock == StampClock::None {
            h.t_rx_ns
        } else {
            h.mid_ns
        }
    }

    /// Holds a new frame; returns the frame of the same stream it replaces (which found
    /// no partner in time), for the device.
    fn hold(&mut self, role: Role, h: Held, stats: &mut SourceStats) -> Option<Held> {
        let old = match role {
            Role::Color => self.color.replace(h),
            Role::Depth => self.depth.replace(h),
        };
        if old.is_some() {
            match role {
                Role::Color => stats.unpaired_color += 1,
                Role::Depth => stats.unpaired_depth += 1,
            }
        }
        old
    }

    /// A frame to publish, if one is complete at host time `now_ns`. A depth buffer given
    /// up on (at most one per call: only one is held) is left in `back` for the device.
    fn take(
        &mut self,
        now_ns: u64,
        stats: &mut SourceStats,
        back: &mut Option<u32>,
    ) -> Option<Ready> {
        if !self.with_depth {
            return self.color.take().map(|c| Ready {
                color: c,
                depth: None,
            });
        }
        loop {
            let c = self.color?;
            let Some(d) = self.depth else {
                // No depth yet: wait up to two frame periods for it.
                if now_ns.saturating_sub(c.t_rx_ns) > 2 * self.period_ns {
                    self.color = None;
                    stats.unpaired_color += 1;
                    return Some(Ready {
                        color: c,
                        depth: None,
                    });
                }
                return None;
            };
            let (tc, td) = (Self::time(&c), Self::time(&d));
            if tc.abs_diff(td) <= self.tolerance_ns {
                self.color = None;
                self.depth = None;
                return Some(Ready {
                    color: c,
                    depth: Some(d),
                });
            }
            if td < tc {
                // This depth frame is older than any color frame still to come.
                self.depth = None;
                stats.unpaired_depth += 1;
                *back = Some(d.index);
                continue;
            }
            // The depth is newer: the color frame's partner is gone.
            self.color = None;
            stats.unpaired_color += 1;
            return Some(Ready {
                color: c,
                depth: None,
            });
        }
    }

    fn clear(&mut self) {
        self.color = None;
        self.depth = None;
    }
}

/// A V4L2 camera as a [`CameraSource`].
pub struct V4l2Source {
    cfg: V4l2Config,
    clock: Arc<dyn Clock>,
    // the depth node first: nodes drop in field order, the color node last
    depth: Option<Node>,
    color: Option<Node>,
    pairer: Pairer,
    ready: Option<Ready>,
    pending_error: Option<CameraError>,
    mjpeg: MjpegDecoder,
    stats: SourceStats,
}

impl std::fmt::Debug for V4l2Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4l2Source")
            .field("device", &self.cfg.device)
            .field("depth_device", &self.cfg.depth_device)
            .field("open", &self.color.is_some())
            .finish()
    }
}

impl V4l2Source {
    /// A source for the configured node(s); nothing is opened until
    /// [`CameraSource::open`].
    pub fn new(cfg: V4l2Config, clock: Arc<dyn Clock>) -> Self {
        let fps = f64::from(cfg.fps.max(1));
        let max_jpeg = (cfg.width as usize) * (cfg.height as usize) * 2;
        V4l2Source {
            pairer: Pairer::new(
                cfg.depth_device.is_some(),
                cfg.pair_tolerance_ns(fps),
                (1e9 / fps) as u64,
            ),
            mjpeg: MjpegDecoder::with_capacity(if cfg.format == V4l2Format::Mjpeg {
                max_jpeg
            } else {
                0
            }),
            cfg,
            clock,
            depth: None,
            color: None,
            ready: None,
            pending_error: None,
            stats: SourceStats::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &V4l2Config {
        &self.cfg
    }

    /// What was negotiated on the color node: (fourcc, width, height, fps), while open.
    pub fn negotiated(&self) -> Option<(String, u32, u32, f64)> {
        self.color
            .as_ref()
            .map(|n| (fourcc_str(n.fourcc), n.width, n.height, n.fps))
    }

    fn open_node(&self, path: &str, role: Role) -> Result<Node, CameraError> {
        let dev = v4l::Device::with_path(path).map_err(|e| open_error(path, e))?;
        let fd = dev.handle().fd();

        let mut cap: v4l2_capability = zeroed();
        // SAFETY: VIDIOC_QUERYCAP takes a v4l2_capability, which `cap` is.
        unsafe { ioctl(fd, vidioc::VIDIOC_QUERYCAP, &mut cap) }.map_err(|e| CameraError::Open {
            message: format!("{path} is not a V4L2 device (VIDIOC_QUERYCAP failed)"),
            source: e,
            hint: "check that `device` names a /dev/videoN node".into(),
        })?;
        let caps = if cap.capabilities & CAP_DEVICE_CAPS != 0 {
            cap.device_caps
        } else {
            cap.capabilities
        };
        let card = c_text(&cap.card);
        let driver = c_text(&cap.driver);
        if caps & CAP_VIDEO_CAPTURE == 0 || caps & CAP_STREAMING == 0 {
            let what = if caps & CAP_META_CAPTURE != 0 {
                "a metadata node (uvcvideo adds one per camera), not an image node"
            } else if caps & CAP_VIDEO_CAPTURE_MPLANE != 0 {
                "a multi-planar capture node, which this driver does not support"
            } else if caps & CAP_VIDEO_CAPTURE != 0 {
                "a capture node without streaming I/O"
            } else {
                "not a video capture node"
            };
            return Err(CameraError::Unsupported {
                device: path.into(),
                message: format!(
                    "'{card}' (driver {driver}) is {what} (capabilities 0x{caps:08x}); \
                     `v4l2-ctl --list-devices` and `v4l2-ctl -d NODE --list-formats` show \
                     which node streams {}",
                    match role {
                        Role::Color => "YUYV/MJPG",
                        Role::Depth => "Z16",
                    }
                ),
            });
        }

        let (want, fps) = match role {
            Role::Color => (self.cfg.format.fourcc(), self.cfg.fps),
            Role::Depth => (*b"Z16 ", self.cfg.fps),
        };
        let mut fmt: v4l2_format = zeroed();
        fmt.type_ = BUF_TYPE_VIDEO_CAPTURE;
        // `pix` is the union member for single-planar capture formats (type_ 1).
        fmt.fmt.pix.width = self.cfg.width;
        fmt.fmt.pix.height = self.cfg.height;
        fmt.fmt.pix.pixelformat = u32::from_le_bytes(want);
        fmt.fmt.pix.field = FIELD_NONE;
        // SAFETY: VIDIOC_S_FMT takes a v4l2_format, which `fmt` is.
        unsafe { ioctl(fd, vidioc::VIDIOC_S_FMT, &mut fmt) }
            .map_err(|e| busy_or(path, e, "VIDIOC_S_FMT"))?;
        let mut got: v4l2_format = zeroed();
        got.type_ = BUF_TYPE_VIDEO_CAPTURE;
        // SAFETY: VIDIOC_G_FMT takes a v4l2_format, which `got` is.
        unsafe { ioctl(fd, vidioc::VIDIOC_G_FMT, &mut got) }.map_err(|e| CameraError::Io {
            device: path.into(),
            what: "VIDIOC_G_FMT",
            source: e,
        })?;
        // SAFETY: as above; the kernel filled `pix` for a single-planar capture type.
        let pix = unsafe { got.fmt.pix };
        let got_fourcc = pix.pixelformat.to_le_bytes();
        let fourcc_ok = got_fourcc == want
            || (role == Role::Color && want == *b"MJPG" && got_fourcc == *b"JPEG");
        if !fourcc_ok || pix.width != self.cfg.width || pix.height != self.cfg.height {
            return Err(CameraError::Unsupported {
                device: path.into(),
                message: format!(
                    "requested {} {}x{}, the driver set {} {}x{}; the device offers {} \
                     (`v4l2-ctl -d {path} --list-formats-ext`): change `format`, `width` \
                     and `height` in [camera.v4l2]",
                    fourcc_str(want),
                    self.cfg.width,
                    self.cfg.height,
                    fourcc_str(got_fourcc),
                    pix.width,
                    pix.height,
                    offered(fd, want)
                ),
            });
        }
        if pix.field != FIELD_NONE && pix.field != FIELD_ANY {
            return Err(CameraError::Unsupported {
                device: path.into(),
                message: format!(
                    "the driver set interlaced field order {}; only progressive frames are \
                     supported",
                    pix.field
                ),
            });
        }
        let min_stride = self.cfg.width as usize * 2;
        let stride = pix.bytesperline as usize;
        if want != *b"MJPG" && stride < min_stride {
            return Err(CameraError::Unsupported {
                device: path.into(),
                message: format!(
                    "the driver reports {stride} bytes per line, less than {min_stride} for \
                     {} at width {}",
                    fourcc_str(want),
                    self.cfg.width
                ),
            });
        }
        let range = if pix.quantization == QUANTIZATION_FULL_RANGE
            || (pix.quantization == 0 && pix.colorspace == COLORSPACE_JPEG)
        {
            YuvRange::Full
        } else {
            YuvRange::Limited
        };

        let actual_fps = set_frame_rate(fd, path, fps)?;

        let stream = Stream::new(dev.handle(), self.cfg.buffers)
            .map_err(|e| busy_or(path, e, "setting up the capture buffers"))?;

        let exposure = read_exposure_us(fd);
        let now = self.clock.now_ns();
        tracing::info!(
            device = path,
            card = %card,
            driver = %driver,
            format = %fourcc_str(got_fourcc),
            width = pix.width,
            height = pix.height,
            fps = actual_fps,
            exposure_us = ?exposure,
            "v4l2 node streaming"
        );
        Ok(Node {
            stream,
            _dev: dev,
            path: path.into(),
            card,
            fourcc: got_fourcc,
            width: pix.width,
            height: pix.height,
            stride,
            range,
            fps: actual_fps,
            exposure_ctrl: exposure.is_some(),
            exposure_us: exposure,
            exposure_read_ns: now,
        })
    }

    /// Takes one buffer off `node` and turns it into a [`Held`] (None: none ready, or
    /// it was corrupted and went straight back).
    fn take(&mut self, role: Role) -> Result<Option<Held>, CameraError> {
        let now = self.clock.now_ns();
        let exposure_override = self.cfg.exposure_us;
        let readout_us = self.cfg.readout_us;
        let node = match role {
            Role::Color => self.color.as_mut(),
            Role::Depth => self.depth.as_mut(),
        };
        let Some(node) = node else {
            return Ok(None);
        };
        let Some(buf) = node.stream.dequeue().map_err(|e| CameraError::Io {
            device: node.path.clone(),
            what: "VIDIOC_DQBUF (unplugged?)",
            source: e,
        })?
        else {
            return Ok(None);
        };
        if buf.flags & BufFlags::ERROR.bits() != 0 {
            // The driver says the data is damaged (e.g. USB packets lost): give it back.
            self.stats.corrupt += 1;
            node.stream.queue(buf.index).map_err(|e| CameraError::Io {
                device: node.path.clone(),
                what: "VIDIOC_QBUF",
                source: e,
            })?;
            return Ok(None);
        }
        // Auto exposure changes the exposure all the time: refresh it once a second (a
        // control read goes to the camera over USB, too slow for every frame).
        if node.exposure_ctrl && now.saturating_sub(node.exposure_read_ns) >= 1_000_000_000 {
            node.exposure_read_ns = now;
            node.exposure_us = read_exposure_us(node.stream.fd()).or(node.exposure_us);
        }
        let sec = u64::try_from(buf.timestamp.tv_sec).unwrap_or(0);
        let usec = u64::try_from(buf.timestamp.tv_usec).unwrap_or(0);
        let raw_ns = sec * 1_000_000_000 + usec * 1_000;
        let kind = buf.flags & BufFlags::TIMESTAMP_MASK.bits();
        let clock = if raw_ns == 0 || kind == BufFlags::TIMESTAMP_COPY.bits() {
            StampClock::None
        } else if kind == BufFlags::TIMESTAMP_MONOTONIC.bits() {
            StampClock::Monotonic
        } else {
            StampClock::Unknown
        };
        let mid_ns = if clock == StampClock::None {
            0
        } else {
            mid_exposure_ns(
                raw_ns,
                buf.flags,
                exposure_override.or(node.exposure_us),
                readout_us,
            )
        };
        Ok(Some(Held {
            index: buf.index,
            bytes: buf.bytesused,
            sequence: buf.sequence,
            mid_ns,
            raw_ns,
            clock,
            t_rx_ns: now,
        }))
    }

    fn requeue(&mut self, role: Role, index: u32) {
        let node = match role {
            Role::Color => self.color.as_ref(),
            Role::Depth => self.depth.as_ref(),
        };
        if let Some(node) = node
            && let Err(e) = node.stream.queue(index)
            && self.pending_error.is_none()
        {
            self.pending_error = Some(CameraError::Io {
                device: node.path.clone(),
                what: "VIDIOC_QBUF",
                source: e,
            });
        }
    }

    /// Pairs what is held; buffers the pairing gives up on go back to the device.
    fn try_pair(&mut self) -> Option<Ready> {
        let now = self.clock.now_ns();
        let mut back = None;
        let r = self.pairer.take(now, &mut self.stats, &mut back);
        if let Some(index) = back {
            self.requeue(Role::Depth, index);
        }
        r
    }

    fn hold(&mut self, role: Role, h: Held) {
        if let Some(old) = self.pairer.hold(role, h, &mut self.stats) {
            self.requeue(role, old.index);
        }
    }

    fn meta(&self, r: &Ready) -> FrameMeta {
        let c = &r.color;
        let stamp = match c.clock {
            StampClock::Monotonic => FrameStamp::HostMonotonic {
                t_ns: c.mid_ns,
                device_ns: c.raw_ns,
            },
            StampClock::Unknown => FrameStamp::ForeignMicros(c.mid_ns / 1_000),
            StampClock::None => FrameStamp::None,
        };
        FrameMeta {
            t_rx_ns: c.t_rx_ns,
            stamp,
            sequence: Some(u64::from(c.sequence)),
            bytes: u64::from(c.bytes) + r.depth.map_or(0, |d| u64::from(d.bytes)),
        }
    }

    fn release_all(&mut self) {
        if let Some(r) = self.ready.take() {
            self.requeue(Role::Color, r.color.index);
            if let Some(d) = r.depth {
                self.requeue(Role::Depth, d.index);
            }
        }
    }
}

fn open_error(path: &str, e: io::Error) -> CameraError {
    let (message, hint) = match e.raw_os_error() {
        Some(libc::ENOENT) | Some(libc::ENODEV) | Some(libc::ENXIO) => (
            format!("no V4L2 device {path}"),
            "check that the camera is plugged in and enumerated (`v4l2-ctl --list-devices`, \
             `dmesg | grep uvcvideo`) and that `device` in [camera.v4l2] names its node"
                .to_string(),
        ),
        Some(libc::EACCES) | Some(libc::EPERM) => (
            format!("cannot open V4L2 device {path}"),
            "permission denied: run viwod as a member of the `video` group (or install the \
             udev rule from systemd/)"
                .to_string(),
        ),
        Some(libc::EBUSY) => (
            format!("V4L2 device {path} is busy"),
            format!("another process is streaming from it (`fuser {path}`)"),
        ),
        _ => (
            format!("cannot open V4L2 device {path}"),
            "check the device node and `dmesg`".to_string(),
        ),
    };
    CameraError::Open {
        message,
        source: e,
        hint,
    }
}

fn busy_or(path: &str, e: io::Error, what: &'static str) -> CameraError {
    if e.raw_os_error() == Some(libc::EBUSY) {
        open_error(path, e)
    } else {
        CameraError::Io {
            device: path.into(),
            what,
            source: e,
        }
    }
}

/// Formats (and for the wanted one its discrete sizes) the node offers, for messages.
fn offered(fd: i32, want: [u8; 4]) -> String {
    let mut out = Vec::new();
    for index in 0..64 {
        let mut d: v4l2_fmtdesc = zeroed();
        d.index = index;
        d.type_ = BUF_TYPE_VIDEO_CAPTURE;
        // SAFETY: VIDIOC_ENUM_FMT takes a v4l2_fmtdesc, which `d` is.
        if unsafe { ioctl(fd, vidioc::VIDIOC_ENUM_FMT, &mut d) }.is_err() {
            break;
        }
        out.push(fourcc_str(d.pixelformat.to_le_bytes()));
    }
    let mut sizes = Vec::new();
    for index in 0..64 {
        let mut s: v4l2_frmsizeenum = zeroed();
        s.index = index;
        s.pixel_format = u32::from_le_bytes(want);
        // SAFETY: VIDIOC_ENUM_FRAMESIZES takes a v4l2_frmsizeenum, which `s` is.
        if unsafe { ioctl(fd, vidioc::VIDIOC_ENUM_FRAMESIZES, &mut s) }.is_err() {
            break;
        }
        if s.type_ != FRMSIZE_TYPE_DISCRETE {
            sizes.push("stepwise sizes".to_string());
            break;
        }
        // SAFETY: `discrete` is the union member the kernel fills for type DISCRETE.
        let dsz = unsafe { s.__bindgen_anon_1.discrete };
        sizes.push(format!("{}x{}", dsz.width, dsz.height));
    }
    // A test driver like vivid offers ~60 formats: the common ones come first.
    const SHOWN: usize = 12;
    let formats = match out.len() {
        0 => "no formats".to_string(),
        n if n > SHOWN => format!("{} (+{} more)", out[..SHOWN].join(", "), n - SHOWN),
        _ => out.join(", "),
    };
    if sizes.is_empty() {
        formats
    } else {
        format!("{formats}; {} at {}", fourcc_str(want), sizes.join(", "))
    }
}

/// Requests `fps` and returns the rate the driver set (warns on a mismatch).
fn set_frame_rate(fd: i32, path: &str, fps: u32) -> Result<f64, CameraError> {
    let mut parm: v4l2_streamparm = zeroed();
    parm.type_ = BUF_TYPE_VIDEO_CAPTURE;
    // SAFETY: VIDIOC_G_PARM takes a v4l2_streamparm, which `parm` is.
    let _ = unsafe { ioctl(fd, vidioc::VIDIOC_G_PARM, &mut parm) };
    // SAFETY: `capture` is the union member for capture buffer types.
    let can_set = unsafe { parm.parm.capture.capability } & CAP_TIMEPERFRAME != 0;
    if can_set {
        parm.parm.capture.timeperframe.numerator = 1;
        parm.parm.capture.timeperframe.denominator = fps;
        // SAFETY: VIDIOC_S_PARM takes a v4l2_streamparm, which `parm` is.
        unsafe { ioctl(fd, vidioc::VIDIOC_S_PARM, &mut parm) }.map_err(|e| CameraError::Io {
            device: path.into(),
            what: "VIDIOC_S_PARM (frame rate)",
            source: e,
        })?;
    }
    let mut got: v4l2_streamparm = zeroed();
    got.type_ = BUF_TYPE_VIDEO_CAPTURE;
    // SAFETY: VIDIOC_G_PARM takes a v4l2_streamparm, which `got` is.
    let actual = match unsafe { ioctl(fd, vidioc::VIDIOC_G_PARM, &mut got) } {
        Ok(()) => {
            // SAFETY: `capture` is the union member for capture buffer types.
            let tpf = unsafe { got.parm.capture.timeperframe };
            if tpf.numerator > 0 && tpf.denominator > 0 {
                f64::from(tpf.denominator) / f64::from(tpf.numerator)
            } else {
                f64::from(fps)
            }
        }
        Err(_) => f64::from(fps),
    };
    if !can_set {
        tracing::warn!(
            device = path,
            requested_fps = fps,
            "the driver cannot set the frame rate; streaming at its own rate"
        );
    } else if (actual - f64::from(fps)).abs() > 0.01 * f64::from(fps) {
        tracing::warn!(
            device = path,
            requested_fps = fps,
            actual_fps = actual,
            "the driver set another frame rate than requested (check `v4l2-ctl -d {path} \
             --list-formats-ext` for the rates of this format and size)"
        );
    }
    Ok(actual)
}

/// The exposure time from the `exposure_absolute` control, µs (None if the node has none).
fn read_exposure_us(fd: i32) -> Option<u32> {
    let mut c: v4l2_control = zeroed();
    c.id = CID_EXPOSURE_ABSOLUTE;
    // SAFETY: VIDIOC_G_CTRL takes a ?, which `c` is.
    unsafe { ioctl(fd, vidioc::VIDIOC_G_CTRL, &mut c) }.ok()?;
    u32::try_from(c.value).ok().map(|v| v.saturating_mul(100))
}

impl CameraSource for V4l2Source {
    fn port(&self) -> &str {
        &self.cfg.device
    }

    fn open(&mut self) -> Result<CameraInfo, CameraError> {
        self.close();
        let color = self.open_node(&self.cfg.device.clone(), Role::Color)?;
        let depth = match self.cfg.depth_device.clone() {
            Some(path) => {
                let d = self.open_node(&path, Role::Depth)?;
                if (d.width, d.height) != (color.width, color.height) {
                    return Err(CameraError::Unsupported {
                        device: path,
                        message: format!(
                            "depth is {}x{}, color {}x{}: V4L2 depth is not registered to \
                             color, so both must have the same size",
                            d.width, d.height, color.width, color.height
                        ),
                    });
                }
                Some(d)
            }
            None => None,
        };
        self.pairer = Pairer::new(
            depth.is_some(),
            self.cfg.pair_tolerance_ns(color.fps),
            (1e9 / color.fps.max(1.0)) as u64,
        );
        let mut info = CameraInfo {
            width: color.width,
            height: color.height,
            depth_scale_m: if depth.is_some() {
                self.cfg.depth_scale_m
            } else {
                0.0
            },
            fps: color.fps as f32,
            frame_id: FixedName::new(&self.cfg.frame_id),
            device: FixedName::new(&format!("{} {}", color.card, color.path)),
            ..CameraInfo::default()
        };
        match &self.cfg.intrinsics {
            Some(i) => {
                info.fx = i.fx;
                info.fy = i.fy;
                info.cx = i.cx;
                info.cy = i.cy;
                info.distortion = i.distortion;
                info.distortion_model = if i.distortion.iter().all(|c| *c == 0.0) {
                    viwo_bus::DistortionModel::None as u32
                } else {
                    i.distortion_model as u32
                };
            }
            None => tracing::warn!(
                device = %self.cfg.device,
                "no [camera.v4l2.intrinsics]: CameraInfo carries zeros (uncalibrated)"
            ),
        }
        self.color = Some(color);
        self.depth = depth;
        Ok(info)
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<Option<FrameMeta>, CameraError> {
        if let Some(e) = self.pending_error.take() {
            return Err(e);
        }
        if let Some(r) = self.try_pair() {
            self.ready = Some(r);
            return Ok(Some(self.meta(&r)));
        }
        let Some(color) = &self.color else {
            return Err(CameraError::Io {
                device: self.cfg.device.clone(),
                what: "reading a frame",
                source: io::Error::new(io::ErrorKind::NotConnected, "the device is not open"),
            });
        };
        let mut fds = [
            libc::pollfd {
                fd: color.stream.fd(),
                events: libc::POLLIN,
                revents: 0,
            },
            libc::pollfd {
                fd: self.depth.as_ref().map_or(-1, |d| d.stream.fd()),
                events: libc::POLLIN,
                revents: 0,
            },
        ];
        let n_fds: libc::nfds_t = if self.depth.is_some() { 2 } else { 1 };
        let ms = i32::try_from(timeout.as_millis()).unwrap_or(i32::MAX);
        // SAFETY: `fds` is a live array of `n_fds` (≤ 2) pollfd structs.
        let n = unsafe { libc::poll(fds.as_mut_ptr(), n_fds, ms) };
        if n < 0 {
            let e = io::Error::last_os_error();
            if e.kind() == io::ErrorKind::Interrupted {
                return Ok(None);
            }
            return Err(CameraError::Io {
                device: self.cfg.device.clone(),
                what: "poll",
                source: e,
            });
        }
        for (i, role) in [(0, Role::Color), (1, Role::Depth)] {
            if i >= n_fds as usize || fds[i].revents == 0 {
                continue;
            }
            match self.take(role)? {
                Some(h) => self.hold(role, h),
                None if fds[i].revents & (libc::POLLERR | libc::POLLHUP | libc::POLLNVAL) != 0 => {
                    let path = match role {
                        Role::Color => self.cfg.device.clone(),
                        Role::Depth => self.cfg.depth_device.clone().unwrap_or_default(),
                    };
                    return Err(CameraError::Io {
                        device: path,
                        what: "poll",
                        source: io::Error::new(
                            io::ErrorKind::BrokenPipe,
                            "the device reported an error (unplugged, or streaming stopped)",
                        ),
                    });
                }
                None => {}
            }
        }
        if let Some(e) = self.pending_error.take() {
            return Err(e);
        }
        match self.try_pair() {
            Some(r) => {
                self.ready = Some(r);
                Ok(Some(self.meta(&r)))
            }
            None => Ok(None),
        }
    }

    fn fill(&mut self, frame: &mut RgbdFrame) -> Result<(), CameraError> {
        let Some(r) = self.ready else {
            return Ok(());
        };
        let Some(color) = &self.color else {
            return Ok(());
        };
        let (w, h) = (color.width, color.height);
        let sequence = u64::from(r.color.sequence);
        let conv = |source| CameraError::Convert {
            device: color.path.clone(),
            sequence,
            source,
        };
        frame.color_format = ColorFormat::Rgb8 as u32;
        let (rgb, depth_out) = frame.images_mut(w, h);
        let data = color.stream.data(r.color.index, r.color.bytes);
        match &color.fourcc {
            b"YUYV" => convert::yuyv_to_rgb(data, color.stride, w, h, color.range, rgb),
            _ => self.mjpeg.decode(data, w, h, rgb),
        }
        .map_err(conv)?;
        let mut flags = RgbdFrame::HAS_COLOR;
        if let (Some(d), Some(node)) = (r.depth, &self.depth) {
            let data = node.stream.data(d.index, d.bytes);
            convert::z16_copy(data, node.stride, w, h, depth_out).map_err(conv)?;
            flags |= RgbdFrame::HAS_DEPTH;
            frame.depth_scale_m = self.cfg.depth_scale_m;
        }
        frame.flags = flags;
        Ok(())
    }

    fn release(&mut self) {
        self.release_all();
    }

    fn close(&mut self) {
        self.ready = None;
        self.pairer.clear();
        self.pending_error = None;
        // Dropping the nodes stops streaming, unmaps the buffers and closes the fds.
        self.depth = None;
        self.color = None;
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_move_to_mid_exposure() {
        let soe = BufFlags::TIMESTAMP_MONOTONIC.bits() | BufFlags::TSTAMP_SRC_SOE.bits();
        let eof = BufFlags::TIMESTAMP_MONOTONIC.bits();
        assert_eq!(
            mid_exposure_ns(1_000_000_000, soe, Some(10_000), 0),
            1_005_000_000
        );
        assert_eq!(mid_exposure_ns(1_000_000_000, soe, None, 0), 1_000_000_000);
        assert_eq!(
            mid_exposure_ns(1_000_000_000, eof, Some(10_000), 20_000),
            1_000_000_000 - 25_000_000
        );
        assert_eq!(mid_exposure_ns(1_000, eof, Some(10_000), 0), 0);
    }

    #[test]
    fn config_problems_name_their_keys() {
        let cfg = V4l2Config {
            device: String::new(),
            depth_device: Some(String::new()),
            width: 641,
            height: 0,
            fps: 0,
            buffers: 1,
            depth_scale_m: 0.0,
            ..V4l2Config::default()
        };
        let keys: Vec<String> = cfg.problems().into_iter().map(|p| p.key).collect();
        for k in [
            "device",
            "depth_device",
            "width",
            "height",
            "fps",
            "buffers",
            "depth_scale_m",
        ] {
            assert!(keys.iter().any(|x| x == k), "{k} missing in {keys:?}");
        }
        assert!(V4l2Config::default().problems().is_empty());
    }

    fn held(index: u32, mid_ms: u64, rx_ms: u64) -> Held {
        Held {
            index,
            bytes: 0,
            sequence: index,
            mid_ns: mid_ms * 1_000_000,
            raw_ns: mid_ms * 1_000_000,
            clock: StampClock::Monotonic,
            t_rx_ns: rx_ms * 1_000_000,
        }
    }

    /// 30 fps: 33 ms period, pairs within 16 ms.
    fn pairer() -> Pairer {
        Pairer::new(true, 16_000_000, 33_333_333)
    }

    #[test]
    fn close_stamps_pair() {
        let (mut p, mut st, mut back) = (pairer(), SourceStats::default(), None);
        assert!(p.hold(Role::Color, held(1, 1000, 1040), &mut st).is_none());
        assert!(
            p.take(1_040_000_000, &mut st, &mut back).is_none(),
            "waits for depth"
        );
        assert!(p.hold(Role::Depth, held(7, 1010, 1045), &mut st).is_none());
        let r = p.take(1_045_000_000, &mut st, &mut back).unwrap();
        assert_eq!((r.color.index, r.depth.map(|d| d.index)), (1, Some(7)));
        assert_eq!((back, st), (None, SourceStats::default()));
        assert!(p.take(1_050_000_000, &mut st, &mut back).is_none());
    }

    #[test]
    fn stale_depth_goes_back_and_the_next_one_pairs() {
        let (mut p, mut st, mut back) = (pairer(), SourceStats::default(), None);
        p.hold(Role::Depth, held(3, 967, 1000), &mut st);
        p.hold(Role::Color, held(1, 1000, 1040), &mut st);
        assert!(p.take(1_040_000_000, &mut st, &mut back).is_none());
        assert_eq!(back, Some(3));
        assert_eq!(st.unpaired_depth, 1);
        p.hold(Role::Depth, held(4, 1001, 1041), &mut st);
        let r = p.take(1_041_000_000, &mut st, &mut back).unwrap();
        assert_eq!(r.depth.map(|d| d.index), Some(4));
    }

    #[test]
    fn color_goes_alone_when_its_depth_is_lost() {
        let (mut p, mut st, mut back) = (pairer(), SourceStats::default(), None);
        // the next depth is already a frame later: this color frame's partner is gone
        p.hold(Role::Color, held(1, 1000, 1040), &mut st);
        p.hold(Role::Depth, held(2, 1033, 1070), &mut st);
        let r = p.take(1_070_000_000, &mut st, &mut back).unwrap();
        assert_eq!((r.color.index, r.depth.is_none()), (1, true));
        assert_eq!(st.unpaired_color, 1);
        // no depth at all: published after two frame periods
        p.hold(Role::Color, held(5, 1033, 1073), &mut st);
        assert_eq!(
            p.take(1_073_000_000, &mut st, &mut back)
                .unwrap()
                .depth
                .map(|d| d.index),
            Some(2)
        );
        p.hold(Role::Color, held(6, 1066, 1100), &mut st);
        assert!(p.take(1_166_000_000, &mut st, &mut back).is_none());
        let r = p.take(1_167_000_000, &mut st, &mut back).unwrap();
        assert_eq!((r.color.index, r.depth.is_none()), (6, true));
        assert_eq!(st.unpaired_color, 2);
    }

    #[test]
    fn a_newer_frame_replaces_an_unpaired_one() {
        let (mut p, mut st) = (pairer(), SourceStats::default());
        p.hold(Role::Color, held(1, 1000, 1040), &mut st);
        let old = p.hold(Role::Color, held(2, 1033, 1073), &mut st).unwrap();
        assert_eq!((old.index, st.unpaired_color), (1, 1));
        // without a depth stream every color frame passes at once
        let mut solo = Pairer::new(false, 0, 33_333_333);
        solo.hold(Role::Color, held(9, 1000, 1040), &mut st);
        assert_eq!(solo.take(0, &mut st, &mut None).unwrap().color.index, 9);
    }

    #[test]
    fn fourcc_text_is_printable() {
        assert_eq!(fourcc_str(*b"Z16 "), "Z16 ");
        assert_eq!(fourcc_str([0x59, 0, 0xff, 0x56]), "Y??V");
    }
}
