//! viwod's live view: the running daemon in Foxglove (or any client of the Foxglove
//! WebSocket protocol), through the WebSocket server of the [`foxglove`] crate.
//!
//! Every channel carries what the field log writes for the same data, encoded once by
//! the log's encoders (`viwo_record::ros`, `viwo_record::compressed`): ROS 2 CDR with
//! the `ros2msg` schemas, and JSON for viwo's own records without a ROS 2 type. A layout
//! made for a log opens the live robot too.
//!
//! | channel | type | rate |
//! |---|---|---|
//! | `/odom` | `nav_msgs/Odometry` | `odom_rate_hz` (the filter runs at the IMU's 200 Hz) |
//! | `/slam/pose` | `geometry_msgs/PoseWithCovarianceStamped` | every SLAM pose |
//! | `/tf` | `tf2_msgs/TFMessage` | map → odom on change, odom → base_link at `odom_rate_hz` |
//! | `/tf_static` | `tf2_msgs/TFMessage` | the mount table, again to each new subscriber |
//! | `/imu/data` | `sensor_msgs/Imu` | `imu_rate_hz` |
//! | `/camera/color/image_raw/compressed` | `sensor_msgs/CompressedImage` (JPEG) | `image_rate_hz`, `jpeg_quality` |
//! | `/camera/depth` | `sensor_msgs/Image` (`16UC1`, mm) | `depth_rate_hz` |
//! | `/map` | `nav_msgs/OccupancyGrid` | each new grid, again to each new subscriber |
//! | `/slam/cloud` | `sensor_msgs/PointCloud2` (x y z rgb) | each new cloud (voxel-downsampled, ≤ 65 536 points), again to each new subscriber |
//! | `/diagnostics` | `diagnostic_msgs/DiagnosticArray` | each health report |
//! | `/viwo/fusion_health` | JSON (`viwo::FusionHealth`) | 1 Hz |
//!
//! **Only subscribed channels cost anything**: a message is encoded only when a client
//! subscribes to its channel ([`RawChannel::has_sinks`]); JPEG compression, the dearest
//! step, runs only for a client that watches the image.
//!
//! **A slow client delays nobody**: the server queues messages per client and, when a
//! client's queue is full, drops its oldest (the crate's `send_lossy`); logging never
//! waits for a socket. The daemon's view thread reads the bus like any subscriber, so
//! the sensor threads never wait for it either.
//!
//! **Drops are counted**: [`LiveView::view_health`] reports, per client, what the server
//! queued and dropped (from the patched crate in `vendor/foxglove`), which the daemon
//! publishes on the bus's `view` topic and `viwo status` shows.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, SinkId, WebSocketServer};
use serde::Deserialize;
use viwo_bus::{
    DeviceHealth, FixedName, FusionHealth, ImuSample, MapCloud, MapGrid, Odometry, RgbdFrame,
    TransformMsg, ViewClient, ViewHealth, VisualPoseMsg,
};
use viwo_core::config::ConfigProblem;
use viwo_core::tf::frames;
use viwo_record::cdr::CdrWriter;
use viwo_record::compressed::{FrameView, ImageEncoder, compressed_image_schema};
use viwo_record::log::RateGate;
use viwo_record::ros;

/// The channels' topics.
pub mod topics {
    /// `nav_msgs/Odometry`.
    pub const ODOM: &str = "/odom";
    /// `geometry_msgs/PoseWithCovarianceStamped`: the SLAM's camera pose in the map.
    pub const SLAM_POSE: &str = "/slam/pose";
    /// `tf2_msgs/TFMessage`.
    pub const TF: &str = "/tf";
    /// `tf2_msgs/TFMessage`, the mounts.
    pub const TF_STATIC: &str = "/tf_static";
    /// `sensor_msgs/Imu`.
    pub const IMU: &str = "/imu/data";
    /// `sensor_msgs/CompressedImage`, JPEG.
    pub const COLOR_JPEG: &str = viwo_record::compressed::topics::COLOR_JPEG;
    /// `sensor_msgs/Image`, 16UC1 in mm.
    pub const DEPTH: &str = "/camera/depth";
    /// `nav_msgs/OccupancyGrid`.
    pub const MAP: &str = "/map";
    /// `sensor_msgs/PointCloud2`: the SLAM's dense cloud in the map.
    pub const CLOUD: &str = "/slam/cloud";
    /// `diagnostic_msgs/DiagnosticArray`.
    pub const DIAGNOSTICS: &str = "/diagnostics";
    /// JSON `viwo::FusionHealth`.
    pub const FUSION_HEALTH: &str = "/viwo/fusion_health";
}

/// `[view]`: the live view (off unless `listen` is set or `viwod --view ADDR:PORT`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViewSettings {
    /// `HOST:PORT` to serve on (empty: off). Keep it on loopback and reach a robot
    /// through `ssh -L 8765:127.0.0.1:8765 robot`: the protocol has no authentication.
    pub listen: String,
    /// `/odom` and odom → base_link on `/tf`, Hz (0: every filter output).
    pub odom_rate_hz: f64,
    /// `/imu/data`, Hz (0: every sample).
    pub imu_rate_hz: f64,
    /// JPEG colour images, Hz (0: every frame).
    pub image_rate_hz: f64,
    /// JPEG quality, 1–100.
    pub jpeg_quality: u8,
    /// Depth images, Hz (0: every frame; each is 600 KB at 640×480).
    pub depth_rate_hz: f64,
    /// Messages queued per client before its oldest are dropped.
    pub client_queue: usize,
}

impl Default for ViewSettings {
    fn default() -> Self {
        ViewSettings {
            listen: String::new(),
            odom_rate_hz: 50.0,
            imu_rate_hz: 0.0,
            image_rate_hz: 5.0,
            jpeg_quality: 75,
            depth_rate_hz: 1.0,
            client_queue: 1024,
        }
    }
}

/// The default address of `viwod --view` without one.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:8765";

impl ViewSettings {
    /// Every problem, with its key under `prefix` (`view`).
    pub fn problems(&self, prefix: &str) -> Vec<ConfigProblem> {
        let mut bad = Vec::new();
        let key = |k: &str| format!("{prefix}.{k}");
        if !self.listen.is_empty()
            && let Err(e) = parse_listen(&self.listen)
        {
            bad.push(ConfigProblem::new(key("listen"), e));
        }
        for (k, v) in [
            ("odom_rate_hz", self.odom_rate_hz),
            ("imu_rate_hz", self.imu_rate_hz),
            ("image_rate_hz", self.image_rate_hz),
            ("depth_rate_hz", self.depth_rate_hz),
        ] {
            if !(v.is_finite() && (0.0..=1000.0).contains(&v)) {
                bad.push(ConfigProblem::new(
                    key(k),
                    format!("must be in [0, 1000] Hz (0: every sample), got {v}"),
                ));
            }
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            bad.push(ConfigProblem::new(
                key("jpeg_quality"),
                format!("must be in 1..=100, got {}", self.jpeg_quality),
            ));
        }
        if !(16..=1_000_000).contains(&self.client_queue) {
            bad.push(ConfigProblem::new(
                key("client_queue"),
                format!(
                    "must be in 16..=1000000 messages, got {}",
                    self.client_queue
                ),
            ));
        }
        bad
    }
}

/// `HOST:PORT` → (host, port); IPv6 hosts in brackets (`[::1]:8765`).
///
/// # Errors
///
/// What is wrong with the address, naming it.
pub fn parse_listen(s: &str) -> Result<(String, u16), String> {
    let (host, port) = s
        .rsplit_once(':')
        .ok_or_else(|| format!("'{s}' is not HOST:PORT (e.g. {DEFAULT_LISTEN})"))?;
    let port: u16 = port
        .parse()
        .map_err(|_| format!("'{s}': port '{port}' is not a number in 0..=65535"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(format!("'{s}' has no host (e.g. {DEFAULT_LISTEN})"));
    }
    Ok((host.to_string(), port))
}

/// Why the view could not start.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    /// The address.
    #[error("[view] listen: {0}")]
    Address(String),
    /// The server (bind, channels).
    #[error("view server on {addr}: {source}")]
    Server {
        /// `HOST:PORT`.
        addr: String,
        /// The crate's error.
        source: foxglove::FoxgloveError,
    },
}

/// A channel to advertise: topic, message encoding and schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelDef {
    /// Topic.
    pub topic: String,
    /// `cdr` or `json`.
    pub message_encoding: String,
    /// Schema name (`nav_msgs/msg/Odometry`).
    pub schema_name: String,
    /// `ros2msg` or `jsonschema`.
    pub schema_encoding: String,
    /// The schema text.
    pub schema: Vec<u8>,
}

impl ChannelDef {
    /// A ROS 2 CDR channel of a field-log schema.
    pub fn cdr(topic: &str, s: ros::Schema) -> Self {
        ChannelDef {
            topic: topic.to_string(),
            message_encoding: "cdr".into(),
            schema_name: s.name.to_string(),
            schema_encoding: "ros2msg".into(),
            schema: s.text.into_bytes(),
        }
    }

    /// A JSON channel of a bus message.
    pub fn json<T: viwo_bus::Message>(topic: &str) -> Self {
        let s = ros::json_schema::<T>();
        ChannelDef {
            topic: topic.to_string(),
            message_encoding: "json".into(),
            schema_name: s.name.to_string(),
            schema_encoding: "jsonschema".into(),
            schema: s.text.into_bytes(),
        }
    }
}

/// The daemon's channels (module documentation).
pub fn daemon_channels() -> Vec<ChannelDef> {
    vec![
        ChannelDef::cdr(topics::ODOM, ros::odometry_schema()),
        ChannelDef::cdr(topics::SLAM_POSE, ros::pose_cov_stamped_schema()),
        ChannelDef::cdr(topics::TF, ros::tf_schema()),
        ChannelDef::cdr(topics::TF_STATIC, ros::tf_schema()),
        ChannelDef::cdr(topics::IMU, ros::imu_schema()),
        ChannelDef::cdr(topics::COLOR_JPEG, compressed_image_schema()),
        ChannelDef::cdr(topics::DEPTH, ros::image_schema()),
        ChannelDef::cdr(topics::MAP, ros::occupancy_grid_schema()),
        ChannelDef::cdr(topics::CLOUD, ros::point_cloud2_schema()),
        ChannelDef::cdr(topics::DIAGNOSTICS, ros::diagnostics_schema()),
        ChannelDef::json::<FusionHealth>(topics::FUSION_HEALTH),
    ]
}

fn build_channel(
    ctx: &Arc<Context>,
    c: &ChannelDef,
) -> Result<Arc<RawChannel>, foxglove::FoxgloveError> {
    let schema = (!c.schema_name.is_empty()).then(|| {
        foxglove::Schema::new(
            c.schema_name.clone(),
            c.schema_encoding.clone(),
            c.schema.clone(),
        )
    });
    ChannelBuilder::new(c.topic.clone())
        .context(ctx)
        .message_encoding(c.message_encoding.clone())
        .schema(schema)
        .build_raw()
}

/// New subscriptions, recorded by the server's listener for the thread that logs.
#[derive(Debug, Default)]
struct Subscriptions {
    new: Mutex<Vec<(Option<SinkId>, String)>>,
}

impl ServerListener for Subscriptions {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        if let Ok(mut v) = self.new.lock() {
            v.push((client.sink_id(), channel.topic().to_string()));
        }
    }
}

/// The WebSocket server and its channels.
pub struct ViewServer {
    /// The channels' context: the server and the channels hold it weakly only.
    _ctx: Arc<Context>,
    handle: Option<foxglove::WebSocketServerHandle>,
    port: u16,
    channels: BTreeMap<String, Arc<RawChannel>>,
    subscriptions: Arc<Subscriptions>,
    /// Messages handed to the server, all clients.
    pub sent: u64,
    /// Bytes handed to the server.
    pub sent_bytes: u64,
}

impl std::fmt::Debug for ViewServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ViewServer")
            .field("port", &self.port)
            .field("channels", &self.channels.keys().collect::<Vec<_>>())
            .finish_non_exhaustive()
    }
}

impl ViewServer {
    /// Serves `channels` on `listen` (`HOST:PORT`; port 0 picks a free one), with
    /// `client_queue` messages queued per client.
    ///
    /// # Errors
    ///
    /// [`ViewError`] when the address is not one or cannot be bound.
    pub fn start(
        listen: &str,
        client_queue: usize,
        name: &str,
        channels: &[ChannelDef],
    ) -> Result<Self, ViewError> {
        let (host, port) = parse_listen(listen).map_err(ViewError::Address)?;
        let server_err = |source| ViewError::Server {
            addr: listen.to_string(),
            source,
        };
        // A context of its own: nothing else in the process logs to these channels.
        let ctx = Context::new();
        let mut made = BTreeMap::new();
        for c in channels {
            made.insert(c.topic.clone(), build_channel(&ctx, c).map_err(server_err)?);
        }
        let subscriptions = Arc::new(Subscriptions::default());
        let handle = WebSocketServer::new()
            .name(name)
            .bind(host, port)
            .context(&ctx)
            .message_backlog_size(client_queue)
            .listener(subscriptions.clone())
            .start_blocking()
            .map_err(server_err)?;
        let port = handle.port();
        Ok(ViewServer {
            _ctx: ctx,
            handle: Some(handle),
            port,
            channels: made,
            subscriptions,
            sent: 0,
            sent_bytes: 0,
        })
    }

    /// Advertises one more channel to every client (a channel of that topic already
    /// served stays as it is).
    ///
    /// # Errors
    ///
    /// The crate refuses the channel (a schema its encoding needs is missing).
    pub fn add_channel(&mut self, c: &ChannelDef) -> Result<(), foxglove::FoxgloveError> {
        if !self.channels.contains_key(&c.topic) {
            let ch = build_channel(&self._ctx, c)?;
            self.channels.insert(c.topic.clone(), ch);
        }
        Ok(())
    }

    /// Whether `topic` is served.
    pub fn has_channel(&self, topic: &str) -> bool {
        self.channels.contains_key(topic)
    }

    /// The port served on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// What the server queued and dropped for each connected client.
    pub fn client_stats(&self) -> Vec<foxglove::websocket::ClientStats> {
        self.handle
            .as_ref()
            .map_or_else(Vec::new, |h| h.client_stats())
    }

    /// Clients connected.
    pub fn clients(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// Whether any client subscribes to `topic`.
    pub fn wants(&self, topic: &str) -> bool {
        self.channels.get(topic).is_some_and(|c| c.has_sinks())
    }

    /// Logs `data` on `topic` stamped `t_ns` to every subscriber (to `sink` alone when
    /// given). Unknown topics are ignored.
    pub fn log(&mut self, topic: &str, t_ns: u64, data: &[u8], sink: Option<SinkId>) {
        let Some(c) = self.channels.get(topic) else {
            return;
        };
        let meta = PartialMetadata {
            log_time: Some(t_ns),
        };
        match sink {
            Some(s) => c.log_with_meta_to_sink(data, meta, Some(s)),
            None => c.log_with_meta(data, meta),
        }
        self.sent += 1;
        self.sent_bytes += data.len() as u64;
    }

    /// The subscriptions made since the last call: (the client's sink, topic).
    pub fn take_new_subscriptions(&self) -> Vec<(Option<SinkId>, String)> {
        self.subscriptions
            .new
            .lock()
            .map(|mut v| std::mem::take(&mut *v))
            .unwrap_or_default()
    }

    /// Closes every connection and stops serving.
    pub fn stop(&mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait_blocking();
        }
    }
}

impl Drop for ViewServer {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The daemon's live view: bus messages in, the channels of [`daemon_channels`] out.
pub struct LiveView {
    server: ViewServer,
    settings: ViewSettings,
    cdr: CdrWriter,
    json: Vec<u8>,
    images: ImageEncoder,
    odom_gate: RateGate,
    base_tf_gate: RateGate,
    imu_gate: RateGate,
    image_gate: RateGate,
    depth_gate: RateGate,
    /// The mount table, sent again to each new `/tf_static` subscriber.
    statics: BTreeMap<(String, String), TransformMsg>,
    /// The newest grid, encoded, for new `/map` subscribers.
    map: Option<(u64, Vec<u8>)>,
    /// The newest cloud, encoded, for new `/slam/cloud` subscribers.
    cloud: Option<(u64, Vec<u8>)>,
    /// Messages that could not be encoded (a frame of the wrong size).
    pub encode_errors: u64,
    /// Each connected client's last counts (queued, dropped).
    clients: BTreeMap<std::net::SocketAddr, (u64, u64)>,
    /// Drops of the clients that have left.
    dropped_gone: u64,
}

/// A client that started losing messages (reported once per client).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FallingBehind {
    /// The client's address.
    pub addr: std::net::SocketAddr,
    /// Its drops so far.
    pub dropped: u64,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("server", &self.server)
            .finish_non_exhaustive()
    }
}

impl LiveView {
    /// Serves the daemon's channels on `settings.listen`.
    ///
    /// # Errors
    ///
    /// [`ViewError`] when it cannot be served there.
    pub fn start(settings: &ViewSettings) -> Result<Self, ViewError> {
        let server = ViewServer::start(
            &settings.listen,
            settings.client_queue,
            "viwod",
            &daemon_channels(),
        )?;
        Ok(LiveView {
            server,
            settings: settings.clone(),
            cdr: CdrWriter::new(),
            json: Vec::new(),
            images: ImageEncoder::new(),
            odom_gate: RateGate::new(settings.odom_rate_hz),
            base_tf_gate: RateGate::new(settings.odom_rate_hz),
            imu_gate: RateGate::new(settings.imu_rate_hz),
            image_gate: RateGate::new(settings.image_rate_hz),
            depth_gate: RateGate::new(settings.depth_rate_hz),
            statics: BTreeMap::new(),
            map: None,
            cloud: None,
            encode_errors: 0,
            clients: BTreeMap::new(),
            dropped_gone: 0,
        })
    }

    /// The view's health at `t_ns`: clients, and what the server queued and dropped for
    /// each; with the clients that lost their first messages since the last report.
    pub fn view_health(&mut self, t_ns: u64) -> (ViewHealth, Vec<FallingBehind>) {
        let stats = self.server.client_stats();
        let now: BTreeMap<_, _> = stats
            .iter()
            .map(|s| (s.addr, (s.queued, s.dropped)))
            .collect();
        let mut behind = Vec::new();
        for (addr, &(_, dropped)) in &now {
            let before = self.clients.get(addr).map_or(0, |c| c.1);
            if before == 0 && dropped > 0 {
                behind.push(FallingBehind {
                    addr: *addr,
                    dropped,
                });
            }
        }
        for (addr, (_, dropped)) in &self.clients {
            if !now.contains_key(addr) {
                self.dropped_gone += dropped;
            }
        }
        self.clients = now;
        let mut h = ViewHealth {
            t_host_ns: t_ns,
            sent: self.server.sent,
            dropped_total: self.dropped_gone + self.clients.values().map(|c| c.1).sum::<u64>(),
            clients: self.clients.len() as u32,
            listen: FixedName::new(&self.settings.listen),
            ..ViewHealth::default()
        };
        for (slot, (addr, (queued, dropped))) in h.client.iter_mut().zip(&self.clients) {
            *slot = ViewClient {
                addr: FixedName::new(&addr.to_string()),
                queued: *queued,
                dropped: *dropped,
            };
            h.listed += 1;
        }
        (h, behind)
    }

    /// The server.
    pub fn server(&self) -> &ViewServer {
        &self.server
    }

    fn send_cdr(&mut self, topic: &str, t_ns: u64) {
        let Self { server, cdr, .. } = self;
        server.log(topic, t_ns, cdr.bytes(), None);
    }

    /// A filter output.
    pub fn odometry(&mut self, o: &Odometry) {
        if !self.server.wants(topics::ODOM) || !self.odom_gate.pass(o.t_host_ns) {
            return;
        }
        self.cdr.reset();
        ros::encode_odometry(o, &mut self.cdr);
        self.send_cdr(topics::ODOM, o.t_host_ns);
    }

    /// A SLAM pose.
    pub fn visual_pose(&mut self, v: &VisualPoseMsg) {
        if !self.server.wants(topics::SLAM_POSE) {
            return;
        }
        self.cdr.reset();
        ros::encode_visual_pose(v, &mut self.cdr);
        self.send_cdr(topics::SLAM_POSE, v.t_host_ns);
    }

    /// A time-stamped transform: odom → base_link at the odometry rate, others as they
    /// come.
    pub fn transform(&mut self, t: &TransformMsg) {
        if !self.server.wants(topics::TF) {
            return;
        }
        let base = t.parent.as_str() == frames::ODOM && t.child.as_str() == frames::BASE_LINK;
        if base && !self.base_tf_gate.pass(t.t_ns) {
            return;
        }
        self.cdr.reset();
        ros::encode_tf(t, &mut self.cdr);
        self.send_cdr(topics::TF, t.t_ns);
    }

    /// A mount from the bus: kept, and the whole table sent when it changed.
    pub fn static_transform(&mut self, t: &TransformMsg) {
        let key = (t.parent.as_str().to_string(), t.child.as_str().to_string());
        if self.statics.get(&key) == Some(t) {
            return;
        }
        self.statics.insert(key, *t);
        self.send_statics(None);
    }

    fn send_statics(&mut self, sink: Option<SinkId>) {
        if self.statics.is_empty() || !self.server.wants(topics::TF_STATIC) {
            return;
        }
        let all: Vec<TransformMsg> = self.statics.values().copied().collect();
        let t_ns = all.iter().map(|t| t.t_ns).max().unwrap_or(0);
        self.cdr.reset();
        ros::encode_tfs(&all, &mut self.cdr);
        let Self { server, cdr, .. } = self;
        server.log(topics::TF_STATIC, t_ns, cdr.bytes(), sink);
    }

    /// An IMU sample.
    pub fn imu(&mut self, s: &ImuSample) {
        if !self.server.wants(topics::IMU) || !self.imu_gate.pass(s.t_host_ns) {
            return;
        }
        self.cdr.reset();
        ros::encode_imu(s, &mut self.cdr);
        self.send_cdr(topics::IMU, s.t_host_ns);
    }

    /// A camera frame: JPEG colour and depth, each at its rate and only if watched.
    pub fn camera(&mut self, f: &RgbdFrame) {
        let t = f.t_host_ns;
        if self.server.wants(topics::COLOR_JPEG) && self.image_gate.pass(t) {
            self.cdr.reset();
            let q = self.settings.jpeg_quality;
            match self.images.color(&FrameView::of(f), q, &mut self.cdr) {
                Ok(()) => self.send_cdr(topics::COLOR_JPEG, t),
                Err(e) => self.encode_error(&e),
            }
        }
        if self.server.wants(topics::DEPTH) && self.depth_gate.pass(t) {
            let n = f.width as usize * f.height as usize;
            if f.depth().len() == n {
                self.cdr.reset();
                ros::encode_depth(f, &mut self.cdr);
                self.send_cdr(topics::DEPTH, t);
            } else {
                self.encode_error(&format!(
                    "{} depth values for {}×{}",
                    f.depth().len(),
                    f.width,
                    f.height
                ));
            }
        }
    }

    fn encode_error(&mut self, e: &dyn std::fmt::Display) {
        self.encode_errors += 1;
        if self.encode_errors.is_power_of_two() {
            tracing::warn!(
                count = self.encode_errors,
                "view: camera frame not encoded: {e}"
            );
        }
    }

    /// A new occupancy grid: kept for late subscribers, sent if watched.
    pub fn map(&mut self, m: &MapGrid) {
        let t_ns = m.t_host_ns;
        self.cdr.reset();
        ros::encode_map(m, t_ns, &mut self.cdr);
        self.map = Some((t_ns, self.cdr.bytes().to_vec()));
        if self.server.wants(topics::MAP) {
            self.send_cdr(topics::MAP, t_ns);
        }
    }

    /// A new dense cloud: kept for late subscribers, sent if watched.
    pub fn cloud(&mut self, m: &MapCloud) {
        let t_ns = m.t_host_ns;
        self.cdr.reset();
        ros::encode_cloud(m, t_ns, &mut self.cdr);
        self.cloud = Some((t_ns, self.cdr.bytes().to_vec()));
        if self.server.wants(topics::CLOUD) {
            self.send_cdr(topics::CLOUD, t_ns);
        }
    }

    /// A device health report.
    pub fn health(&mut self, h: &DeviceHealth) {
        if !self.server.wants(topics::DIAGNOSTICS) {
            return;
        }
        self.cdr.reset();
        ros::encode_health(h, &mut self.cdr);
        self.send_cdr(topics::DIAGNOSTICS, h.t_host_ns);
    }

    /// The filter's health.
    pub fn fusion_health(&mut self, h: &FusionHealth) {
        if !self.server.wants(topics::FUSION_HEALTH) {
            return;
        }
        self.json.clear();
        if serde_json::to_writer(&mut self.json, h).is_ok() {
            let Self { server, json, .. } = self;
            server.log(topics::FUSION_HEALTH, h.t_host_ns, json, None);
        }
    }

    /// The latched channels (`/tf_static`, `/map`, `/slam/cloud`) to each client that subscribed
    /// since the last call.
    pub fn serve_new_subscribers(&mut self) {
        for (sink, topic) in self.server.take_new_subscriptions() {
            let Some(sink) = sink else { continue };
            match topic.as_str() {
                topics::TF_STATIC => self.send_statics(Some(sink)),
                topics::MAP => {
                    if let Some((t, bytes)) = &self.map {
                        self.server.log(topics::MAP, *t, bytes, Some(sink));
                    }
                }
                topics::CLOUD => {
                    if let Some((t, bytes)) = &self.cloud {
                        self.server.log(topics::CLOUD, *t, bytes, Some(sink));
                    }
                }
                _ => {}
            }
        }
    }

    /// Closes the server.
    pub fn stop(&mut self) {
        self.server.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_are_checked() {
        assert_eq!(
            parse_listen("127.0.0.1:8765").unwrap(),
            ("127.0.0.1".to_string(), 8765)
        );
        assert_eq!(parse_listen("[::1]:0").unwrap(), ("::1".to_string(), 0));
        assert!(parse_listen("8765").unwrap_err().contains("HOST:PORT"));
        assert!(parse_listen("localhost:http").unwrap_err().contains("port"));
        assert!(parse_listen(":8765").unwrap_err().contains("no host"));
    }

    #[test]
    fn settings_are_checked() {
        assert!(ViewSettings::default().problems("view").is_empty());
        let s = ViewSettings {
            listen: "nowhere".into(),
            image_rate_hz: f64::NAN,
            jpeg_quality: 0,
            client_queue: 1,
            ..ViewSettings::default()
        };
        let keys: Vec<String> = s.problems("view").into_iter().map(|p| p.key).collect();
        assert_eq!(
            keys,
            [
                "view.listen",
                "view.image_rate_hz",
                "view.jpeg_quality",
                "view.client_queue"
            ]
        );
    }

    /// Every topic the shipped Foxglove layout shows is one the view serves.
    #[test]
    fn the_layout_shows_served_channels_only() {
        let text = include_str!("../foxglove-layout.json");
        let layout: serde_json::Value = serde_json::from_str(text).unwrap();
        let served: Vec<String> = daemon_channels().into_iter().map(|c| c.topic).collect();
        fn strings(v: &serde_json::Value, out: &mut Vec<String>) {
            match v {
                serde_json::Value::String(s) => out.push(s.clone()),
                serde_json::Value::Array(a) => a.iter().for_each(|v| strings(v, out)),
                serde_json::Value::Object(o) => o.iter().for_each(|(k, v)| {
                    out.push(k.clone());
                    strings(v, out);
                }),
                _ => {}
            }
        }
        let mut all = Vec::new();
        strings(&layout, &mut all);
        let topics: Vec<&String> = all.iter().filter(|s| s.starts_with('/')).collect();
        assert!(topics.len() >= 8, "{topics:?}");
        for t in topics {
            // a message path: the topic, then `.field`
            let topic = t.split('.').next().unwrap_or(t);
            assert!(
                served.iter().any(|s| s == topic),
                "{t} is not a channel of the view"
            );
        }
    }

    #[test]
    fn a_port_in_use_is_a_clear_error() {
        let a = ViewServer::start("127.0.0.1:0", 64, "a", &daemon_channels()).unwrap();
        let addr = format!("127.0.0.1:{}", a.port());
        let e = ViewServer::start(&addr, 64, "b", &daemon_channels()).unwrap_err();
        assert!(e.to_string().contains(&addr), "{e}");
    }
}
