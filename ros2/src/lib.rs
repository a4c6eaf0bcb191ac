//! viwod's ROS 2 side, with no ROS installed: the filter's odometry, the frame tree, the
//! IMU, the SLAM's occupancy grid and the device health published over DDS
//! ([`ros2-client`](ros2_client), pure Rust on RustDDS, which speaks RTPS with Fast DDS,
//! ROS 2's default middleware), and `/cmd_vel` read back for the wheels.
//!
//! Every message is encoded once, by the field log's CDR encoders (`viwo_record::ros`):
//! what Nav2 receives is byte for byte what the MCAP log holds, but for the stamps, which
//! ROS wants in system time ([`RosStamps`]).
//!
//! QoS, as Nav2 and RViz subscribe (`ros2 topic info -v` shows them):
//!
//! | topic | reliability | durability | history |
//! |---|---|---|---|
//! | `/odom` | reliable | volatile | keep last 10 |
//! | `/tf` | reliable | volatile | keep last 100 |
//! | `/tf_static` | reliable | transient local | keep last 1 (the whole mount table) |
//! | `/imu/data` | reliable | volatile | keep last 10 |
//! | `/map` | reliable | transient local | keep last 1 (the newest grid) |
//! | `/diagnostics` | reliable | volatile | keep last 10 |
//! | `/cmd_vel` (subscribed) | reliable | volatile | keep last 10 |
//!
//! A reliable writer serves best-effort readers too (the sensor-data profile of RViz).

use std::time::Duration;

use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher,
    QosProfile, Subscription,
    qos::{Durability, History, WhenFull},
};
use serde::{Deserialize, Serialize, Serializer, ser::SerializeTuple};
use viwo_bus::{DeviceHealth, ImuSample, MapGrid, Odometry, TransformMsg};
use viwo_core::config::ConfigProblem;
use viwo_core::tf::frames;
use viwo_record::cdr::CdrWriter;
use viwo_record::ros;

/// The ROS 2 distribution this build speaks (its type and topic naming).
pub const DISTRO: &str = if cfg!(feature = "humble") && !cfg!(feature = "jazzy") {
    "humble"
} else {
    "jazzy"
};

/// `[ros2]`: the ROS 2 component of viwod (off unless `enabled` or `viwod --ros2`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Settings {
    /// Run the component.
    pub enabled: bool,
    /// DDS domain; `None`: `$ROS_DOMAIN_ID`, else 0 (as ROS 2 does).
    pub domain_id: Option<u16>,
    /// The node's name.
    pub node_name: String,
    /// The node's namespace (`/` or `/robot1`); relative topic names go below it.
    pub namespace: String,
    /// `nav_msgs/Odometry`, odom → base_link.
    pub odom_topic: String,
    /// Odometry rate, Hz: every filter output when 0, else at most this often (the
    /// filter runs at the IMU's 200 Hz).
    pub odom_rate_hz: f64,
    /// `tf2_msgs/TFMessage`: odom → base_link (at the odometry's rate) and map → odom.
    pub tf_topic: String,
    /// `tf2_msgs/TFMessage`, latched: the `[tf]` mount table.
    pub tf_static_topic: String,
    /// `sensor_msgs/Imu` (empty: not published).
    pub imu_topic: String,
    /// `nav_msgs/OccupancyGrid`, latched: the SLAM's grid, `map` frame, when it changes
    /// (at most `[slam.grid] publish_period_s`; empty: not published).
    pub map_topic: String,
    /// `diagnostic_msgs/DiagnosticArray` from the devices' health (empty: not published).
    pub diagnostics_topic: String,
    /// `geometry_msgs/Twist` in: linear.x and angular.z drive the wheels (empty: not
    /// subscribed).
    pub cmd_vel_topic: String,
    /// A wheel command from `/cmd_vel` lives this long at the MCU, ms: no `/cmd_vel` for
    /// longer and the wheels stop.
    pub cmd_vel_ttl_ms: u16,
    /// The frame ids ROS 2 sees for viwo's `map`, `odom` and `base_link` (REP 105), in
    /// every message and in the tf tree.
    pub map_frame: String,
    /// See `map_frame`.
    pub odom_frame: String,
    /// See `map_frame`.
    pub base_frame: String,
    /// Put before every frame id ROS 2 sees, the mounts' too (e.g. `robot1/` for a second
    /// robot on the same domain; empty: none).
    pub frame_prefix: String,
}

impl Default for Ros2Settings {
    fn default() -> Self {
        Ros2Settings {
            enabled: false,
            domain_id: None,
            node_name: "viwod".into(),
            namespace: "/".into(),
            odom_topic: "odom".into(),
            odom_rate_hz: 50.0,
            tf_topic: "/tf".into(),
            tf_static_topic: "/tf_static".into(),
            imu_topic: "imu/data".into(),
            map_topic: "map".into(),
            diagnostics_topic: "/diagnostics".into(),
            cmd_vel_topic: "cmd_vel".into(),
            cmd_vel_ttl_ms: 500,
            map_frame: frames::MAP.into(),
            odom_frame: frames::ODOM.into(),
            base_frame: frames::BASE_LINK.into(),
            frame_prefix: String::new(),
        }
    }
}

impl Ros2Settings {
    /// Every problem, with its key under `prefix` (`ros2`).
    pub fn problems(&self, prefix: &str) -> Vec<ConfigProblem> {
        let mut bad = Vec::new();
        let key = |k: &str| format!("{prefix}.{k}");
        if NodeName::new(&self.namespace, &self.node_name).is_err() {
            bad.push(ConfigProblem::new(
                key("node_name"),
                format!(
                    "'{}' in namespace '{}' is not a ROS 2 node name",
                    self.node_name, self.namespace
                ),
            ));
        }
        for (k, v) in [
            ("odom_topic", &self.odom_topic),
            ("tf_topic", &self.tf_topic),
            ("tf_static_topic", &self.tf_static_topic),
        ] {
            if let Err(e) = topic_name(&self.namespace, v) {
                bad.push(ConfigProblem::new(key(k), e));
            }
        }
        for (k, v) in [
            ("imu_topic", &self.imu_topic),
            ("map_topic", &self.map_topic),
            ("diagnostics_topic", &self.diagnostics_topic),
            ("cmd_vel_topic", &self.cmd_vel_topic),
        ] {
            if !v.is_empty()
                && let Err(e) = topic_name(&self.namespace, v)
            {
                bad.push(ConfigProblem::new(key(k), e));
            }
        }
        if !(self.odom_rate_hz.is_finite() && (0.0..=1000.0).contains(&self.odom_rate_hz)) {
            bad.push(ConfigProblem::new(
                key("odom_rate_hz"),
                format!("must be in [0, 1000] Hz, got {}", self.odom_rate_hz),
            ));
        }
        if self.domain_id.is_some_and(|d| d > 232) {
            bad.push(ConfigProblem::new(
                key("domain_id"),
                "must be in [0, 232] (DDS ports run out above)",
            ));
        }
        if self.cmd_vel_ttl_ms == 0 {
            bad.push(ConfigProblem::new(key("cmd_vel_ttl_ms"), "must be > 0"));
        }
        for (k, v, may_be_empty) in [
            ("map_frame", &self.map_frame, false),
            ("odom_frame", &self.odom_frame, false),
            ("base_frame", &self.base_frame, false),
            ("frame_prefix", &self.frame_prefix, true),
        ] {
            if let Some(why) = frame_id_problem(v, may_be_empty) {
                bad.push(ConfigProblem::new(key(k), format!("'{v}' {why}")));
            }
        }
        bad
    }

    /// The domain: the configured one, else `$ROS_DOMAIN_ID`, else 0.
    pub fn domain(&self) -> u16 {
        self.domain_id.unwrap_or_else(|| {
            std::env::var("ROS_DOMAIN_ID")
                .ok()
                .and_then(|v| v.trim().parse().ok())
                .unwrap_or(0)
        })
    }
}

/// A ROS name from a topic as configured: absolute (`/tf`) or relative to the node's
/// namespace (`odom` in `/robot1` is `/robot1/odom`).
pub fn topic_name(namespace: &str, topic: &str) -> Result<Name, String> {
    let full = if topic.starts_with('/') {
        topic.to_string()
    } else if namespace == "/" || namespace.is_empty() {
        format!("/{topic}")
    } else {
        format!("{namespace}/{topic}")
    };
    let (ns, base) = full.rsplit_once('/').unwrap_or(("", &full));
    let ns = if ns.is_empty() { "/" } else { ns };
    Name::new(ns, base).map_err(|e| format!("'{topic}' is not a ROS 2 topic name: {e:?}"))
}

/// Why `v` is no frame id (tf2 ids are relative, without whitespace), if it is not.
fn frame_id_problem(v: &str, may_be_empty: bool) -> Option<&'static str> {
    if v.is_empty() {
        return (!may_be_empty).then_some("is empty");
    }
    if v.starts_with('/') {
        return Some("starts with '/' (tf2 frame ids are relative)");
    }
    if v.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Some("has whitespace in it");
    }
    None
}

/// viwo's frame ids as ROS 2 sees them (`[ros2]` `map_frame`, `odom_frame`, `base_frame`,
/// `frame_prefix`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RosFrames {
    map: String,
    odom: String,
    base: String,
    prefix: String,
}

impl RosFrames {
    /// The mapping of `s`.
    pub fn new(s: &Ros2Settings) -> Self {
        RosFrames {
            map: s.map_frame.clone(),
            odom: s.odom_frame.clone(),
            base: s.base_frame.clone(),
            prefix: s.frame_prefix.clone(),
        }
    }
}

impl ros::FrameIds for RosFrames {
    fn id<'a>(&'a self, frame: &'a str) -> std::borrow::Cow<'a, str> {
        let named = match frame {
            frames::MAP => self.map.as_str(),
            frames::ODOM => self.odom.as_str(),
            frames::BASE_LINK => self.base.as_str(),
            other => other,
        };
        if self.prefix.is_empty() {
            std::borrow::Cow::Borrowed(named)
        } else {
            std::borrow::Cow::Owned(format!("{}{named}", self.prefix))
        }
    }
}

/// Host stamps (CLOCK_MONOTONIC, the bus's clock) to ROS time (system time,
/// CLOCK_REALTIME, as `rclcpp::Clock` and `rclpy` read it): one offset taken when the
/// component starts, so the stamps keep the bus's spacing exactly and never jump when
/// NTP steps the wall clock; a consumer maps them back with the same offset (the log
/// line `ros2: stamps are CLOCK_MONOTONIC + … ns`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosStamps {
    /// Realtime − monotonic, ns.
    pub offset_ns: i64,
}

impl RosStamps {
    /// The offset now.
    pub fn now() -> Self {
        RosStamps {
            offset_ns: viwo_core::time::realtime_offset_ns(),
        }
    }

    /// The ROS stamp of host time `t_ns` (0 stays 0: a static transform holds always).
    pub fn ros_ns(&self, t_ns: u64) -> u64 {
        if t_ns == 0 {
            return 0;
        }
        (t_ns as i128 + self.offset_ns as i128).clamp(0, u64::MAX as i128) as u64
    }
}

/// A CDR body (what follows the 4-byte encapsulation header) that DDS sends as it is.
/// Serialized as a tuple of bytes, which CDR writes without a length or padding.
struct RawCdr(Vec<u8>);

impl std::fmt::Debug for RawCdr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} CDR bytes", self.0.len())
    }
}

impl Serialize for RawCdr {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(self.0.len())?;
        for b in &self.0 {
            t.serialize_element(b)?;
        }
        t.end()
    }
}

/// `geometry_msgs/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize, Serialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/Twist`: what `/cmd_vel` carries (base_link, m/s and rad/s).
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize, Serialize)]
pub struct Twist {
    /// Linear velocity; x is forward.
    pub linear: Vector3,
    /// Angular velocity; z is the yaw rate.
    pub angular: Vector3,
}

impl Twist {
    /// Wheel speeds (left, right), rad/s, of a differential base: `v ∓ ω·track/2`
    /// over the radius. Only linear.x and angular.z count (the base cannot do the rest).
    pub fn wheel_speeds(&self, radius_m: f64, track_m: f64) -> [f64; 2] {
        let (v, w) = (self.linear.x, self.angular.z);
        [
            (v - w * track_m / 2.0) / radius_m,
            (v + w * track_m / 2.0) / radius_m,
        ]
    }
}

/// Why the ROS 2 side failed.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// DDS or the node could not start.
    #[error("ROS 2 (domain {domain}): {what}: {reason}")]
    Start {
        /// The domain.
        domain: u16,
        /// What was being created.
        what: String,
        /// ros2-client's error.
        reason: String,
    },
    /// A publish failed.
    #[error("ROS 2 publish on {topic}: {reason}")]
    Publish {
        /// The topic.
        topic: &'static str,
        /// ros2-client's error.
        reason: String,
    },
}

struct Out {
    topic: &'static str,
    publisher: Publisher<RawCdr>,
}

/// The node, its publishers and its `/cmd_vel` subscription.
pub struct Bridge {
    // The publishers and the subscription belong to the node: it is dropped last.
    odom: Out,
    tf: Out,
    tf_static: Out,
    imu: Option<Out>,
    map: Option<Out>,
    diagnostics: Option<Out>,
    cmd_vel: Option<Subscription<Twist>>,
    _node: Node,
    stamps: RosStamps,
    frames: RosFrames,
    w: CdrWriter,
}

impl std::fmt::Debug for Bridge {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bridge")
            .field("stamps", &self.stamps)
            .finish_non_exhaustive()
    }
}

fn qos(durability: Durability, depth: usize) -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Wait(Duration::from_millis(5)))
        .durability(durability)
        .history(History::KeepLast { depth })
}

impl Bridge {
    /// Joins the domain and creates the node's publishers (and `/cmd_vel`).
    ///
    /// # Errors
    ///
    /// [`Ros2Error::Start`] when DDS, the node or a topic cannot be created.
    pub fn new(s: &Ros2Settings, stamps: RosStamps) -> Result<Self, Ros2Error> {
        let domain = s.domain();
        let err = |what: &str, e: &dyn std::fmt::Debug| Ros2Error::Start {
            domain,
            what: what.to_string(),
            reason: format!("{e:?}"),
        };
        let ctx = Context::with_options(ContextOptions::new().domain_id(domain))
            .map_err(|e| err("DDS participant", &e))?;
        let name = NodeName::new(&s.namespace, &s.node_name).map_err(|e| err("node name", &e))?;
        let mut node = ctx
            .new_node(name, NodeOptions::new().enable_rosout(false))
            .map_err(|e| err("node", &e))?;
        let mut out = |topic: &'static str,
                       configured: &str,
                       ty: (&str, &str),
                       q: QosProfile|
         -> Result<Out, Ros2Error> {
            let name = topic_name(&s.namespace, configured)
                .map_err(|e| err(&format!("topic {configured}"), &e))?;
            let t = node
                .create_topic(&name, MessageTypeName::new(ty.0, ty.1), &q)
                .map_err(|e| err(&format!("topic {configured}"), &e))?;
            let publisher = node
                .create_publisher::<RawCdr>(&t, None)
                .map_err(|e| err(&format!("publisher {configured}"), &e))?;
            Ok(Out { topic, publisher })
        };
        let odom = out(
            "odom",
            &s.odom_topic,
            ("nav_msgs", "Odometry"),
            qos(Durability::Volatile, 10),
        )?;
        let tf = out(
            "tf",
            &s.tf_topic,
            ("tf2_msgs", "TFMessage"),
            qos(Durability::Volatile, 100),
        )?;
        let tf_static = out(
            "tf_static",
            &s.tf_static_topic,
            ("tf2_msgs", "TFMessage"),
            qos(Durability::TransientLocal, 1),
        )?;
        let imu = (!s.imu_topic.is_empty())
            .then(|| {
                out(
                    "imu",
                    &s.imu_topic,
                    ("sensor_msgs", "Imu"),
                    qos(Durability::Volatile, 10),
                )
            })
            .transpose()?;
        let map = (!s.map_topic.is_empty())
            .then(|| {
                out(
                    "map",
                    &s.map_topic,
                    ("nav_msgs", "OccupancyGrid"),
                    qos(Durability::TransientLocal, 1),
                )
            })
            .transpose()?;
        let diagnostics = (!s.diagnostics_topic.is_empty())
            .then(|| {
                out(
                    "diagnostics",
                    &s.diagnostics_topic,
                    ("diagnostic_msgs", "DiagnosticArray"),
                    qos(Durability::Volatile, 10),
                )
            })
            .transpose()?;
        let cmd_vel = if s.cmd_vel_topic.is_empty() {
            None
        } else {
            let name = topic_name(&s.namespace, &s.cmd_vel_topic)
                .map_err(|e| err(&format!("topic {}", s.cmd_vel_topic), &e))?;
            let q = qos(Durability::Volatile, 10);
            let t = node
                .create_topic(&name, MessageTypeName::new("geometry_msgs", "Twist"), &q)
                .map_err(|e| err(&format!("topic {}", s.cmd_vel_topic), &e))?;
            Some(
                node.create_subscription::<Twist>(&t, None)
                    .map_err(|e| err(&format!("subscription {}", s.cmd_vel_topic), &e))?,
            )
        };
        Ok(Bridge {
            odom,
            tf,
            tf_static,
            imu,
            map,
            diagnostics,
            cmd_vel,
            _node: node,
            stamps,
            frames: RosFrames::new(s),
            w: CdrWriter::new(),
        })
    }

    /// The stamp translation in use.
    pub fn stamps(&self) -> RosStamps {
        self.stamps
    }

    fn send(w: &CdrWriter, out: &Out) -> Result<(), Ros2Error> {
        // The writer's bytes start with the encapsulation header DDS writes itself.
        let body = w.bytes().get(4..).unwrap_or_default().to_vec();
        out.publisher
            .publish(RawCdr(body))
            .map_err(|e| Ros2Error::Publish {
                topic: out.topic,
                reason: format!("{e:?}"),
            })
    }

    /// `/odom`.
    ///
    /// # Errors
    ///
    /// [`Ros2Error::Publish`].
    pub fn odometry(&mut self, o: &Odometry) -> Result<(), Ros2Error> {
        let mut ros = *o;
        ros.t_host_ns = self.stamps.ros_ns(o.t_host_ns);
        self.w.reset();
        ros::encode_odometry_in(&ros, &self.frames, &mut self.w);
        Self::send(&self.w, &self.odom)
    }

    /// A time-stamped transform (odom → base_link from the filter, map → odom from the
    /// SLAM) on `/tf`.
    ///
    /// # Errors
    ///
    /// [`Ros2Error::Publish`].
    pub fn transform(&mut self, m: &TransformMsg) -> Result<(), Ros2Error> {
        let mut ros = *m;
        ros.t_ns = self.stamps.ros_ns(m.t_ns);
        self.w.reset();
        ros::encode_tfs_in(std::slice::from_ref(&ros), &self.frames, &mut self.w);
        Self::send(&self.w, &self.tf)
    }

    /// The whole mount table on `/tf_static` (latched: late subscribers get it).
    ///
    /// # Errors
    ///
    /// [`Ros2Error::Publish`].
    pub fn static_transforms(&mut self, all: &[TransformMsg]) -> Result<(), Ros2Error> {
        self.w.reset();
        ros::encode_tfs_in(all, &self.frames, &mut self.w);
        Self::send(&self.w, &self.tf_static)
    }

    /// `/imu/data`, when configured.
    ///
    /// # Errors
    ///
    /// [`Ros2Error::Publish`].
    pub fn imu(&mut self, s: &ImuSample) -> Result<(), Ros2Error> {
        let Some(out) = &self.imu else {
            return Ok(());
        };
        let mut ros = *s;
        ros.t_host_ns = self.stamps.ros_ns(s.t_host_ns);
        self.w.reset();
        ros::encode_imu_in(&ros, &self.frames, &mut self.w);
        Self::send(&self.w, out)
    }

    /// `/map` (latched), when configured.
    ///
    /// # Errors
    ///
    /// [`Ros2Error::Publish`].
    pub fn map(&mut self, m: &MapGrid) -> Result<(), Ros2Error> {
        let Some(out) = &self.map else {
            return Ok(());
        };
        self.w.reset();
        ros::encode_map_in(
            m,
            self.stamps.ros_ns(m.t_host_ns),
            &self.frames,
            &mut self.w,
        );
        Self::send(&self.w, out)
    }

    /// `/diagnostics` from a device's health, when configured.
    ///
    /// # Errors
    ///
    /// [`Ros2Error::Publish`].
    pub fn health(&mut self, h: &DeviceHealth) -> Result<(), Ros2Error> {
        let Some(out) = &self.diagnostics else {
            return Ok(());
        };
        let mut ros = *h;
        ros.t_host_ns = self.stamps.ros_ns(h.t_host_ns);
        self.w.reset();
        ros::encode_health(&ros, &mut self.w);
        Self::send(&self.w, out)
    }

    /// The next `/cmd_vel` message, if one arrived.
    pub fn cmd_vel(&mut self) -> Option<Twist> {
        let sub = self.cmd_vel.as_ref()?;
        match sub.take() {
            Ok(Some((t, _info))) => Some(t),
            Ok(None) => None,
            Err(e) => {
                tracing::debug!(error = ?e, "ros2: /cmd_vel");
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn topic_names_absolute_and_relative() {
        assert!(topic_name("/", "odom").is_ok());
        assert!(topic_name("/robot1", "imu/data").is_ok());
        assert!(topic_name("/", "/tf").is_ok());
        assert!(topic_name("/", "bad name").is_err());
    }

    #[test]
    fn defaults_are_valid_and_bad_values_are_named() {
        assert!(Ros2Settings::default().problems("ros2").is_empty());
        let s = Ros2Settings {
            odom_rate_hz: f64::NAN,
            cmd_vel_ttl_ms: 0,
            odom_topic: "no spaces".into(),
            ..Default::default()
        };
        let keys: Vec<String> = s.problems("ros2").iter().map(|p| p.key.clone()).collect();
        assert_eq!(
            keys,
            [
                "ros2.odom_topic",
                "ros2.odom_rate_hz",
                "ros2.cmd_vel_ttl_ms"
            ]
        );
    }

    #[test]
    fn twist_to_wheels_of_a_differential_base() {
        let t = Twist {
            linear: Vector3 {
                x: 0.3,
                ..Default::default()
            },
            angular: Vector3 {
                z: 0.5,
                ..Default::default()
            },
        };
        let [l, r] = t.wheel_speeds(0.05, 0.3);
        assert!((l - (0.3 - 0.075) / 0.05).abs() < 1e-12);
        assert!((r - (0.3 + 0.075) / 0.05).abs() < 1e-12);
    }

    #[test]
    fn frame_ids_are_renamed_and_prefixed_in_every_message() {
        use ros::FrameIds;
        let s = Ros2Settings {
            odom_frame: "odom_viwo".into(),
            frame_prefix: "robot1/".into(),
            ..Ros2Settings::default()
        };
        assert!(s.problems("ros2").is_empty());
        let f = RosFrames::new(&s);
        assert_eq!(f.id(frames::MAP), "robot1/map");
        assert_eq!(f.id(frames::ODOM), "robot1/odom_viwo");
        assert_eq!(f.id(frames::BASE_LINK), "robot1/base_link");
        assert_eq!(f.id(frames::IMU_LINK), "robot1/imu_link");
        // the odometry message carries both ids, as the tf tree does
        let mut w = CdrWriter::new();
        ros::encode_odometry_in(&Odometry::default(), &f, &mut w);
        let mut r = viwo_record::cdr::CdrReader::new(w.bytes()).unwrap();
        r.time().unwrap();
        assert_eq!(r.string().unwrap(), "robot1/odom_viwo");
        assert_eq!(r.string().unwrap(), "robot1/base_link");
        // the defaults are REP 105's, unchanged
        let d = RosFrames::new(&Ros2Settings::default());
        assert_eq!(d.id(frames::ODOM), frames::ODOM);
        assert_eq!(d.id("camera_link"), "camera_link");
    }

    #[test]
    fn frame_settings_that_tf2_refuses_are_named() {
        let s = Ros2Settings {
            base_frame: "/base_link".into(),
            map_frame: String::new(),
            frame_prefix: "robot 1/".into(),
            ..Ros2Settings::default()
        };
        let keys: Vec<String> = s.problems("ros2").iter().map(|p| p.key.clone()).collect();
        assert_eq!(
            keys,
            ["ros2.map_frame", "ros2.base_frame", "ros2.frame_prefix"],
            "{:?}",
            s.problems("ros2")
        );
    }

    #[test]
    fn stamps_keep_the_spacing_and_zero() {
        let s = RosStamps { offset_ns: 1_000 };
        assert_eq!(s.ros_ns(0), 0);
        assert_eq!(s.ros_ns(5) + 10, s.ros_ns(15));
    }
}
