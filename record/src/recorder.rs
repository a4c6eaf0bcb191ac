//! The recorder: subscribes every topic and writes it to the field log. Runs as a
//! component on its own thread; a full disk stops logging (reported on the health
//! topic) but never the recorder, which resumes when space returns.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use viwo_bus::{
    Bus, BusError, CameraInfo, DeviceHealth, DeviceKind, DynamicTransform, FixedName, ImuSample,
    LinkState, Message, Publisher, RgbdFrame, SimTruth, StaticTransform, Subscriber, TopicVisitor,
    WheelSample,
};
use viwo_core::component::{Component, Progress};
use viwo_core::time::Clock;

use crate::cdr::CdrWriter;
use crate::compressed::{ImageEncoder, OwnedFrame};
use crate::log::{
    CameraFormat, ChannelSpec, Encoding, LogClass, LogConfig, LogError, LogWriter, RateGate,
};
use crate::ros;

/// The log's channels.
pub mod channels {
    use super::*;
    /// `sensor_msgs/Imu`.
    pub const IMU: ChannelSpec = ChannelSpec {
        topic: "/imu",
        schema: ros::imu_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// Every field of the IMU sample (for bit-exact replay).
    pub const VIWO_IMU: ChannelSpec = ChannelSpec {
        topic: "/viwo/imu",
        schema: ros::viwo_imu_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// Wheel ticks as `sensor_msgs/JointState`.
    pub const WHEEL: ChannelSpec = ChannelSpec {
        topic: "/wheel/joint_states",
        schema: ros::joint_state_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// Every field of the wheel sample.
    pub const VIWO_WHEEL: ChannelSpec = ChannelSpec {
        topic: "/viwo/wheel",
        schema: ros::viwo_wheel_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// Device health as diagnostics.
    pub const DIAGNOSTICS: ChannelSpec = ChannelSpec {
        topic: "/diagnostics",
        schema: ros::diagnostics_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// Time-stamped transforms.
    pub const TF: ChannelSpec = ChannelSpec {
        topic: "/tf",
        schema: ros::tf_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// Static transforms.
    pub const TF_STATIC: ChannelSpec = ChannelSpec {
        topic: "/tf_static",
        schema: ros::tf_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// Color images.
    pub const COLOR: ChannelSpec = ChannelSpec {
        topic: crate::compressed::topics::COLOR_RAW,
        schema: ros::image_schema,
        class: LogClass::Camera,
        encoding: Encoding::Cdr,
    };
    /// Depth images (aligned to color).
    pub const DEPTH: ChannelSpec = ChannelSpec {
        topic: crate::compressed::topics::DEPTH_RAW,
        schema: ros::image_schema,
        class: LogClass::Camera,
        encoding: Encoding::Cdr,
    };
    /// Color images, JPEG (image_transport `compressed`).
    pub const COLOR_JPEG: ChannelSpec = ChannelSpec {
        topic: crate::compressed::topics::COLOR_JPEG,
        schema: crate::compressed::compressed_image_schema,
        class: LogClass::Camera,
        encoding: Encoding::Cdr,
    };
    /// Depth images, lossless PNG (image_transport `compressedDepth`).
    pub const DEPTH_PNG: ChannelSpec = ChannelSpec {
        topic: crate::compressed::topics::DEPTH_PNG,
        schema: crate::compressed::compressed_image_schema,
        class: LogClass::Camera,
        encoding: Encoding::Cdr,
    };
    /// Intrinsics.
    pub const CAMERA_INFO: ChannelSpec = ChannelSpec {
        topic: crate::compressed::topics::CAMERA_INFO,
        schema: ros::camera_info_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// The fused odometry.
    pub const ODOM: ChannelSpec = ChannelSpec {
        topic: "/odom_combined",
        schema: ros::odometry_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// The SLAM's camera pose in the map, as given to the filter.
    pub const VISUAL_POSE: ChannelSpec = ChannelSpec {
        topic: "/viwo/visual_pose",
        schema: ros::pose_cov_stamped_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// Wheel speed commands as sent on the bus (`viwo cmd wheels`, a teleop, Nav2).
    pub const WHEEL_CMD: ChannelSpec = ChannelSpec {
        topic: "/viwo/wheel_cmd",
        schema: ros::viwo_wheel_command_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// The SLAM's occupancy grid (latched on the bus; each new grid).
    pub const MAP: ChannelSpec = ChannelSpec {
        topic: "/map",
        schema: ros::occupancy_grid_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    /// Simulator ground truth.
    pub const SIM_TRUTH: ChannelSpec = ChannelSpec {
        topic: "/viwo/sim_truth",
        schema: ros::viwo_truth_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
}

/// Every channel the recorder writes.
pub const ALL_CHANNELS: [&ChannelSpec; 17] = [
    &channels::IMU,
    &channels::VIWO_IMU,
    &channels::WHEEL,
    &channels::VIWO_WHEEL,
    &channels::DIAGNOSTICS,
    &channels::TF,
    &channels::TF_STATIC,
    &channels::COLOR,
    &channels::DEPTH,
    &channels::COLOR_JPEG,
    &channels::DEPTH_PNG,
    &channels::CAMERA_INFO,
    &channels::ODOM,
    &channels::VISUAL_POSE,
    &channels::WHEEL_CMD,
    &channels::MAP,
    &channels::SIM_TRUTH,
];

/// The bus topics the recorder writes as ROS 2 messages (the channels above); every
/// other topic of the bus's table goes to the log as JSON ([`json_channels`]).
pub const ROS_ENCODED_TOPICS: [&str; 12] = [
    "imu",
    "wheel",
    "health",
    "tf",
    "tf_static",
    "camera",
    "camera_info",
    "sim/truth",
    "odom_combined",
    "visual_pose",
    "wheel_cmd",
    "map",
];

/// The JSON channel (`/viwo/<topic>`) of every bus topic without a ROS 2 message of its
/// own: a topic added to the bus's table is in the field log with no code here.
pub fn json_channels() -> &'static [(&'static str, ChannelSpec)] {
    static CHANNELS: std::sync::OnceLock<Vec<(&'static str, ChannelSpec)>> =
        std::sync::OnceLock::new();
    CHANNELS.get_or_init(|| {
        struct Collect(Vec<(&'static str, ChannelSpec)>);
        impl TopicVisitor for Collect {
            fn visit<T: Message>(&mut self) {
                let name = T::TOPIC.name;
                if ROS_ENCODED_TOPICS.contains(&name) {
                    return;
                }
                // Once per topic and process: the log keys channels by `&'static str`.
                let topic: &'static str = Box::leak(format!("/viwo/{name}").into_boxed_str());
                self.0.push((
                    name,
                    ChannelSpec {
                        topic,
                        schema: ros::json_schema::<T>,
                        class: LogClass::Core,
                        encoding: Encoding::Json,
                    },
                ));
            }
        }
        let mut c = Collect(Vec::new());
        viwo_bus::for_each_topic(&mut c);
        c.0
    })
}

/// The recorder's channel of an MCAP topic.
pub fn channel_of(topic: &str) -> Option<&'static ChannelSpec> {
    ALL_CHANNELS
        .iter()
        .copied()
        .find(|c| c.topic == topic)
        .or_else(|| {
            json_channels()
                .iter()
                .map(|(_, c)| c)
                .find(|c| c.topic == topic)
        })
}

/// One bus topic logged as JSON.
trait JsonTopic {
    /// Everything queued, each message serialized into `buf` and handed to `put`.
    fn drain(
        &mut self,
        buf: &mut Vec<u8>,
        put: &mut dyn FnMut(&ChannelSpec, &[u8]),
    ) -> Result<u64, BusError>;
}

struct JsonSub<T: Message> {
    sub: Subscriber<T>,
    channel: ChannelSpec,
}

impl<T: Message> JsonTopic for JsonSub<T> {
    fn drain(
        &mut self,
        buf: &mut Vec<u8>,
        put: &mut dyn FnMut(&ChannelSpec, &[u8]),
    ) -> Result<u64, BusError> {
        let mut n = 0;
        while let Some(m) = self.sub.recv_sample()? {
            buf.clear();
            if serde_json::to_writer(&mut *buf, &*m).is_ok() {
                put(&self.channel, buf);
            }
            n += 1;
        }
        Ok(n)
    }
}

/// Subscribes every topic of [`json_channels`].
fn json_topics(bus: &Bus) -> Result<Vec<Box<dyn JsonTopic>>, BusError> {
    struct Subscribe<'a> {
        bus: &'a Bus,
        out: Vec<Box<dyn JsonTopic>>,
        err: Option<BusError>,
    }
    impl TopicVisitor for Subscribe<'_> {
        fn visit<T: Message>(&mut self) {
            let Some((_, ch)) = json_channels().iter().find(|(n, _)| *n == T::TOPIC.name) else {
                return;
            };
            match self.bus.subscriber::<T>() {
                Ok(sub) => self.out.push(Box::new(JsonSub {
                    sub,
                    channel: ch.clone(),
                })),
                Err(e) => self.err = self.err.take().or(Some(e)),
            }
        }
    }
    let mut s = Subscribe {
        bus,
        out: Vec::new(),
        err: None,
    };
    viwo_bus::for_each_topic(&mut s);
    match s.err {
        Some(e) => Err(e),
        None => Ok(s.out),
    }
}

struct Subs {
    imu: Subscriber<ImuSample>,
    wheel: Subscriber<WheelSample>,
    health: Subscriber<DeviceHealth>,
    tf: Subscriber<DynamicTransform>,
    tf_static: Subscriber<StaticTransform>,
    camera: Subscriber<RgbdFrame>,
    camera_info: Subscriber<CameraInfo>,
    truth: Subscriber<SimTruth>,
    odom: Subscriber<viwo_bus::Odometry>,
    visual: Subscriber<viwo_bus::VisualPoseMsg>,
    map: Subscriber<viwo_bus::MapGrid>,
    wheel_cmd: Subscriber<viwo_bus::WheelCommandMsg>,
}

/// One frame compressed: the two `CompressedImage` messages.
struct Encoded {
    t_ns: u64,
    color: CdrWriter,
    depth: CdrWriter,
}

/// Compresses camera frames on a thread of its own, so the recorder goes on draining
/// the IMU, wheels and odometry while a frame is encoded (≈ 5 ms). A frame that finds
/// the encoder busy is dropped and counted: the camera is the class that gives way.
struct CameraEncoder {
    tx: Option<std::sync::mpsc::SyncSender<OwnedFrame>>,
    rx: std::sync::mpsc::Receiver<Result<Encoded, String>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl CameraEncoder {
    fn spawn(jpeg_quality: u8) -> std::io::Result<Self> {
        let (tx, frames) = std::sync::mpsc::sync_channel::<OwnedFrame>(2);
        let (done, rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("log-encoder".into())
            .spawn(move || {
                let mut enc = ImageEncoder::new();
                for f in frames {
                    let v = f.view();
                    let mut color = CdrWriter::new();
                    let mut depth = CdrWriter::new();
                    let r = enc
                        .color(&v, jpeg_quality, &mut color)
                        .and_then(|()| enc.depth(&v, &mut depth))
                        .map(|()| Encoded {
                            t_ns: f.t_ns,
                            color,
                            depth,
                        })
                        .map_err(|e| format!("camera frame at {:.3} s: {e}", f.t_ns as f64 * 1e-9));
                    if done.send(r).is_err() {
                        break;
                    }
                }
            })?;
        Ok(CameraEncoder {
            tx: Some(tx),
            rx,
            thread: Some(thread),
        })
    }

    /// Hands a frame over; false when the encoder is busy (the frame is dropped).
    fn offer(&self, f: OwnedFrame) -> bool {
        self.tx.as_ref().is_some_and(|tx| tx.try_send(f).is_ok())
    }

    /// Waits for the frames handed over so far.
    fn close(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("the log's camera encoder thread panicked");
        }
    }
}

impl Drop for CameraEncoder {
    fn drop(&mut self) {
        self.close();
    }
}

/// The recorder component.
pub struct Recorder {
    log: LogWriter,
    subs: Subs,
    /// The topics without a ROS 2 message, as JSON.
    json: Vec<Box<dyn JsonTopic>>,
    json_buf: Vec<u8>,
    health_pub: Publisher<DeviceHealth>,
    clock: Arc<dyn Clock>,
    cdr: CdrWriter,
    counts: BTreeMap<&'static str, u64>,
    camera_frames: u64,
    camera_gate: RateGate,
    odom_gate: RateGate,
    /// One gate per child frame of the time-stamped transforms.
    tf_gates: BTreeMap<String, RateGate>,
    encoder: Option<CameraEncoder>,
    /// Frames dropped because the encoder was busy.
    camera_dropped: u64,
    next_health_ns: u64,
    last_error: String,
    write_errors: u64,
    t_start_ns: u64,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").field("log", &self.log).finish()
    }
}

/// Why the recorder cannot start.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// The bus.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The log.
    #[error(transparent)]
    Log(#[from] LogError),
}

impl Recorder {
    /// A recorder on `bus` writing into `dir`. `wall_s` (Unix seconds) names the files.
    pub fn new(
        bus: &Bus,
        cfg: LogConfig,
        dir: &Path,
        clock: Arc<dyn Clock>,
        wall_s: u64,
    ) -> Result<Self, RecorderError> {
        let subs = Subs {
            imu: bus.subscriber()?,
            wheel: bus.subscriber()?,
            health: bus.subscriber()?,
            tf: bus.subscriber()?,
            tf_static: bus.subscriber()?,
            camera: bus.subscriber()?,
            camera_info: bus.subscriber()?,
            truth: bus.subscriber()?,
            odom: bus.subscriber()?,
            visual: bus.subscriber()?,
            map: bus.subscriber()?,
            wheel_cmd: bus.subscriber()?,
        };
        let json = json_topics(bus)?;
        let now = clock.now_ns();
        let encoder = match cfg.camera_format {
            CameraFormat::Compressed => Some(CameraEncoder::spawn(cfg.jpeg_quality).map_err(
                |source| LogError::Dir {
                    dir: dir.to_path_buf(),
                    source,
                },
            )?),
            CameraFormat::Raw => None,
        };
        let (camera_gate, odom_gate) = (
            RateGate::new(cfg.camera_max_hz),
            RateGate::new(cfg.odom_max_hz),
        );
        Ok(Recorder {
            log: LogWriter::new(cfg, dir, wall_s)?,
            subs,
            json,
            json_buf: Vec::new(),
            health_pub: bus.publisher()?,
            clock,
            cdr: CdrWriter::new(),
            counts: BTreeMap::new(),
            camera_frames: 0,
            camera_gate,
            odom_gate,
            tf_gates: BTreeMap::new(),
            encoder,
            camera_dropped: 0,
            next_health_ns: now,
            last_error: String::new(),
            write_errors: 0,
            t_start_ns: now,
        })
    }

    /// Messages written per MCAP topic.
    pub fn counts(&self) -> &BTreeMap<&'static str, u64> {
        &self.counts
    }

    /// The log writer.
    pub fn log(&self) -> &LogWriter {
        &self.log
    }

    fn put(&mut self, ch: &ChannelSpec, stamp_ns: u64) {
        let cdr = std::mem::take(&mut self.cdr);
        self.put_bytes(ch, stamp_ns, cdr.bytes());
        self.cdr = cdr;
    }

    fn put_bytes(&mut self, ch: &ChannelSpec, stamp_ns: u64, data: &[u8]) {
        let now = self.clock.now_ns();
        match self.log.write(ch, now, stamp_ns, data) {
            Ok(true) => *self.counts.entry(ch.topic).or_insert(0) += 1,
            Ok(false) => {}
            Err(e) => {
                self.write_errors += 1;
                if self.write_errors == 1 || self.write_errors.is_power_of_two() {
                    tracing::error!(error = %e, "log write failed");
                }
                self.last_error = e.to_string();
            }
        }
    }

    /// Reads everything queued on the bus and writes it; returns how many messages.
    fn drain(&mut self) -> Result<u64, BusError> {
        let mut n = 0;
        while let Some(s) = self.subs.imu.recv()? {
            self.cdr.reset();
            ros::encode_imu(&s, &mut self.cdr);
            self.put(&channels::IMU, s.t_host_ns);
            self.cdr.reset();
            ros::encode_viwo_imu(&s, &mut self.cdr);
            self.put(&channels::VIWO_IMU, s.t_host_ns);
            n += 1;
        }
        while let Some(s) = self.subs.wheel.recv()? {
            self.cdr.reset();
            ros::encode_joint_state(&s, &mut self.cdr);
            self.put(&channels::WHEEL, s.t_host_ns);
            self.cdr.reset();
            ros::encode_viwo_wheel(&s, &mut self.cdr);
            self.put(&channels::VIWO_WHEEL, s.t_host_ns);
            n += 1;
        }
        while let Some(h) = self.subs.health.recv()? {
            self.cdr.reset();
            ros::encode_health(&h, &mut self.cdr);
            self.put(&channels::DIAGNOSTICS, h.t_host_ns);
            n += 1;
        }
        while let Some(t) = self.subs.tf.recv()? {
            n += 1;
            let hz = self.log.config().odom_max_hz;
            let gate = self
                .tf_gates
                .entry(t.0.child.as_str().to_string())
                .or_insert_with(|| RateGate::new(hz));
            if !gate.pass(t.0.t_ns) {
                continue;
            }
            self.cdr.reset();
            ros::encode_tf(&t.0, &mut self.cdr);
            self.put(&channels::TF, t.0.t_ns);
        }
        while let Some(t) = self.subs.tf_static.recv()? {
            self.cdr.reset();
            ros::encode_tf(&t.0, &mut self.cdr);
            self.put(&channels::TF_STATIC, t.0.t_ns);
            n += 1;
        }
        while let Some(c) = self.subs.camera_info.recv()? {
            self.cdr.reset();
            ros::encode_camera_info(&c, &mut self.cdr);
            self.put(&channels::CAMERA_INFO, c.t_host_ns);
            n += 1;
        }
        while let Some(o) = self.subs.odom.recv()? {
            n += 1;
            if !self.odom_gate.pass(o.t_host_ns) {
                continue;
            }
            self.cdr.reset();
            ros::encode_odometry(&o, &mut self.cdr);
            self.put(&channels::ODOM, o.t_host_ns);
        }
        while let Some(v) = self.subs.visual.recv()? {
            self.cdr.reset();
            ros::encode_visual_pose(&v, &mut self.cdr);
            self.put(&channels::VISUAL_POSE, v.t_host_ns);
            n += 1;
        }
        while let Some(c) = self.subs.wheel_cmd.recv()? {
            self.cdr.reset();
            ros::encode_wheel_command(&c, &mut self.cdr);
            self.put(&channels::WHEEL_CMD, c.t_host_ns);
            n += 1;
        }
        while let Some(m) = self.subs.map.recv_sample()? {
            self.cdr.reset();
            ros::encode_map(&m, m.t_host_ns, &mut self.cdr);
            self.put(&channels::MAP, m.t_host_ns);
            n += 1;
        }
        while let Some(t) = self.subs.truth.recv()? {
            self.cdr.reset();
            ros::encode_truth(&t, &mut self.cdr);
            self.put(&channels::SIM_TRUTH, t.t_true_ns);
            n += 1;
        }
        let decimation = u64::from(self.log.config().camera_decimation);
        while let Some(f) = self.subs.camera.recv_sample()? {
            self.camera_frames += 1;
            n += 1;
            if decimation == 0 || !(self.camera_frames - 1).is_multiple_of(decimation) {
                continue;
            }
            let t = f.t_host_ns;
            if !self.camera_gate.pass(t) {
                continue;
            }
            match &self.encoder {
                Some(enc) => {
                    if !enc.offer(OwnedFrame::copy_of(&f)) {
                        self.camera_dropped += 1;
                        if self.camera_dropped.is_power_of_two() {
                            tracing::warn!(
                                dropped = self.camera_dropped,
                                "the log's camera encoder is busy: frame not logged"
                            );
                        }
                    }
                }
                None => {
                    self.cdr.reset();
                    ros::encode_color(&f, &mut self.cdr);
                    self.put(&channels::COLOR, t);
                    self.cdr.reset();
                    ros::encode_depth(&f, &mut self.cdr);
                    self.put(&channels::DEPTH, t);
                }
            }
        }
        n += self.write_encoded();
        let (mut json, mut buf) = (
            std::mem::take(&mut self.json),
            std::mem::take(&mut self.json_buf),
        );
        let now = self.clock.now_ns();
        let mut result = Ok(());
        for t in &mut json {
            match t.drain(&mut buf, &mut |ch, data| self.put_bytes(ch, now, data)) {
                Ok(k) => n += k,
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
        }
        (self.json, self.json_buf) = (json, buf);
        result.map(|()| n)
    }

    /// Writes the frames the encoder finished.
    fn write_encoded(&mut self) -> u64 {
        let mut done = Vec::new();
        if let Some(enc) = &self.encoder {
            while let Ok(r) = enc.rx.try_recv() {
                done.push(r);
            }
        }
        let n = done.len() as u64;
        for r in done {
            match r {
                Ok(e) => {
                    self.put_bytes(&channels::COLOR_JPEG, e.t_ns, e.color.bytes());
                    self.put_bytes(&channels::DEPTH_PNG, e.t_ns, e.depth.bytes());
                }
                Err(msg) => {
                    self.write_errors += 1;
                    if self.write_errors == 1 || self.write_errors.is_power_of_two() {
                        tracing::error!(error = %msg, "camera frame not logged");
                    }
                    self.last_error = msg;
                }
            }
        }
        n
    }

    fn report(&mut self, now: u64, state: LinkState) {
        let s = self.log.stats();
        let err = match self.log.disk_full() {
            Some(e) => e.to_string(),
            None => self.last_error.clone(),
        };
        let state = if self.log.disk_full().is_some() {
            LinkState::Stalled
        } else {
            state
        };
        let secs = (now.saturating_sub(self.t_start_ns) as f64 / 1e9).max(1e-9);
        let h = DeviceHealth {
            t_host_ns: now,
            frames: s.messages,
            published: s.messages,
            drops: s.dropped + self.camera_dropped,
            framing_errors: self.write_errors,
            connects: s.files,
            disconnects: s.deleted,
            rate_hz: s.bytes as f64 / secs / 1e6,
            last_sample_age_ns: 0,
            port: FixedName::new(
                &self
                    .log
                    .current_file()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default(),
            ),
            last_error: FixedName::new(&err),
            device: DeviceKind::Recorder as u8,
            state: state as u8,
            ..Default::default()
        };
        if let Err(e) = self.health_pub.publish(&h) {
            tracing::debug!(error = %e, "recorder health");
        }
    }
}

impl Component for Recorder {
    type Error = RecorderError;

    fn name(&self) -> &str {
        "recorder"
    }

    fn start(&mut self) -> Result<(), RecorderError> {
        let now = self.clock.now_ns();
        self.report(now, LinkState::Streaming);
        Ok(())
    }

    fn process(&mut self) -> Result<Progress, RecorderError> {
        // The IMU is the fastest topic: waking on it bounds every topic's latency.
        self.subs.imu.wait(Duration::from_millis(20))?;
        let n = self.drain()?;
        let now = self.clock.now_ns();
        if let Err(e) = self.log.tick(now) {
            tracing::error!(error = %e, "closing a log chunk failed");
            self.last_error = e.to_string();
        }
        if now >= self.next_health_ns {
            self.next_health_ns = now + 1_000_000_000;
            self.report(now, LinkState::Streaming);
        }
        Ok(if n > 0 {
            Progress::Worked
        } else {
            Progress::Idle
        })
    }

    fn stop(&mut self) {
        // Whatever the other threads published before they stopped goes in too.
        if let Err(e) = self.drain() {
            tracing::warn!(error = %e, "draining the bus at shutdown");
        }
        // and every frame handed to the encoder
        if let Some(enc) = self.encoder.as_mut() {
            enc.close();
        }
        self.write_encoded();
        if let Err(e) = self.log.finish() {
            tracing::error!(error = %e, "finishing the log file");
        }
        let now = self.clock.now_ns();
        self.report(now, LinkState::Stopped);
        tracing::info!(
            messages = self.log.stats().messages,
            files = self.log.stats().files,
            "recorder stopped"
        );
    }
}
