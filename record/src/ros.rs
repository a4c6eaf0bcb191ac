//! ROS 2 message definitions (`ros2msg` schemas) and CDR encoders for the bus messages,
//! so Foxglove, `ros2 bag` (via rosbag2_storage_mcap) and Python `mcap-ros2-support`
//! read viwo's logs. Standard types go on the usual topics; viwo's own samples are also
//! kept field for field on `/viwo/*` (custom `viwo_msgs`) so a replay is bit-exact.

use viwo_bus::{
    CameraInfo, DeviceHealth, DynamicTransform, ImuSample, MapCloud, MapGrid, RgbdFrame, SimTruth,
    StaticTransform, TransformMsg, WheelSample,
};

use crate::cdr::{CdrError, CdrReader, CdrWriter};

/// The frame ids written into messages. The field log writes viwo's own (REP 105:
/// `map`, `odom`, `base_link`, the `[tf]` mounts) with [`AsIs`]; the ROS 2 bridge maps
/// them through its `[ros2]` frame settings, one mapping for every message and the tf
/// tree alike.
pub trait FrameIds {
    /// The id to write for viwo's frame `frame`.
    fn id<'a>(&'a self, frame: &'a str) -> std::borrow::Cow<'a, str>;
}

/// viwo's frame ids unchanged.
#[derive(Debug, Clone, Copy, Default)]
pub struct AsIs;

impl FrameIds for AsIs {
    fn id<'a>(&'a self, frame: &'a str) -> std::borrow::Cow<'a, str> {
        std::borrow::Cow::Borrowed(frame)
    }
}

const SEP: &str =
    "================================================================================\n";

fn schema(top: &str, deps: &[(&str, &str)]) -> String {
    let mut s = top.to_string();
    for (name, def) in deps {
        s.push_str(SEP);
        s.push_str("MSG: ");
        s.push_str(name);
        s.push('\n');
        s.push_str(def);
    }
    s
}

const TIME: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
const HEADER: (&str, &str) = (
    "std_msgs/Header",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
);
const VECTOR3: (&str, &str) = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n");
const POINT: (&str, &str) = ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n");
const QUATERNION: (&str, &str) = (
    "geometry_msgs/Quaternion",
    "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
);
const POSE: (&str, &str) = (
    "geometry_msgs/Pose",
    "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
);
const POSE_WITH_COVARIANCE: (&str, &str) = (
    "geometry_msgs/PoseWithCovariance",
    "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
);

/// A ROS 2 message type: its name and `ros2msg` schema text.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schema {
    /// `pkg/msg/Type`.
    pub name: &'static str,
    /// The definition with its dependencies.
    pub text: String,
}

/// The JSON schema of a bus message without a ROS 2 counterpart: its type name as the
/// title, an object of its fields (the messages carry them; Foxglove reads them).
pub fn json_schema<T: viwo_bus::Message>() -> Schema {
    let name = T::TOPIC.type_name;
    Schema {
        name,
        text: format!(
            "{{\"$schema\":\"https://json-schema.org/draft/2020-12/schema\",\"title\":\"{name}\",\"type\":\"object\"}}"
        ),
    }
}

/// `sensor_msgs/msg/Imu`.
pub fn imu_schema() -> Schema {
    Schema {
        name: "sensor_msgs/msg/Imu",
        text: schema(
            "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n",
            &[HEADER, TIME, QUATERNION, VECTOR3],
        ),
    }
}

/// `sensor_msgs/msg/JointState` (wheel ticks as joint positions).
pub fn joint_state_schema() -> Schema {
    Schema {
        name: "sensor_msgs/msg/JointState",
        text: schema(
            "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
            &[HEADER, TIME],
        ),
    }
}

/// `tf2_msgs/msg/TFMessage`.
pub fn tf_schema() -> Schema {
    Schema {
        name: "tf2_msgs/msg/TFMessage",
        text: schema(
            "geometry_msgs/TransformStamped[] transforms\n",
            &[
                (
                    "geometry_msgs/TransformStamped",
                    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
                ),
                HEADER,
                TIME,
                (
                    "geometry_msgs/Transform",
                    "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
                ),
                VECTOR3,
                QUATERNION,
            ],
        ),
    }
}

/// `sensor_msgs/msg/Image`.
pub fn image_schema() -> Schema {
    Schema {
        name: "sensor_msgs/msg/Image",
        text: schema(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
            &[HEADER, TIME],
        ),
    }
}

/// `geometry_msgs/msg/PoseWithCovarianceStamped`.
pub fn pose_cov_stamped_schema() -> Schema {
    Schema {
        name: "geometry_msgs/msg/PoseWithCovarianceStamped",
        text: schema(
            "std_msgs/Header header\ngeometry_msgs/PoseWithCovariance pose\n",
            &[HEADER, TIME, POSE_WITH_COVARIANCE, POSE, POINT, QUATERNION],
        ),
    }
}

/// `sensor_msgs/msg/CameraInfo`.
pub fn camera_info_schema() -> Schema {
    Schema {
        name: "sensor_msgs/msg/CameraInfo",
        text: schema(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
            &[
                HEADER,
                TIME,
                (
                    "sensor_msgs/RegionOfInterest",
                    "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
                ),
            ],
        ),
    }
}

/// `nav_msgs/msg/OccupancyGrid`.
pub fn occupancy_grid_schema() -> Schema {
    Schema {
        name: "nav_msgs/msg/OccupancyGrid",
        text: schema(
            "std_msgs/Header header\nnav_msgs/MapMetaData info\nint8[] data\n",
            &[
                HEADER,
                TIME,
                (
                    "nav_msgs/MapMetaData",
                    "builtin_interfaces/Time map_load_time\nfloat32 resolution\nuint32 width\nuint32 height\ngeometry_msgs/Pose origin\n",
                ),
                POSE,
                POINT,
                QUATERNION,
            ],
        ),
    }
}

/// `sensor_msgs/msg/PointCloud2`.
pub fn point_cloud2_schema() -> Schema {
    Schema {
        name: "sensor_msgs/msg/PointCloud2",
        text: schema(
            "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\nbool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
            &[
                HEADER,
                TIME,
                (
                    "sensor_msgs/PointField",
                    "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n",
                ),
            ],
        ),
    }
}

/// `nav_msgs/msg/Odometry`.
pub fn odometry_schema() -> Schema {
    Schema {
        name: "nav_msgs/msg/Odometry",
        text: schema(
            "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
            &[
                HEADER,
                TIME,
                POSE_WITH_COVARIANCE,
                POSE,
                POINT,
                QUATERNION,
                (
                    "geometry_msgs/TwistWithCovariance",
                    "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
                ),
                (
                    "geometry_msgs/Twist",
                    "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
                ),
                VECTOR3,
            ],
        ),
    }
}

/// `diagnostic_msgs/msg/DiagnosticArray` (device health).
pub fn diagnostics_schema() -> Schema {
    Schema {
        name: "diagnostic_msgs/msg/DiagnosticArray",
        text: schema(
            "std_msgs/Header header\ndiagnostic_msgs/DiagnosticStatus[] status\n",
            &[
                HEADER,
                TIME,
                (
                    "diagnostic_msgs/DiagnosticStatus",
                    "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\nstring message\nstring hardware_id\ndiagnostic_msgs/KeyValue[] values\n",
                ),
                ("diagnostic_msgs/KeyValue", "string key\nstring value\n"),
            ],
        ),
    }
}

/// `viwo_msgs/msg/ImuSample`: every field of the bus sample.
pub fn viwo_imu_schema() -> Schema {
    Schema {
        name: "viwo_msgs/msg/ImuSample",
        text: "uint64 seq\nuint64 t_host_ns\nuint64 t_rx_ns\nuint64 t_device_ns\nuint32 device_time_raw\nuint16 status\nint16 temperature_c\nfloat64[3] gyro_rad_s\nfloat64[3] accel_m_s2\nfloat32[3] mag_ut\nfloat32[3] rpy_deg\nfloat32[4] quat_wxyz\nfloat32 pressure_pa\nuint32 dropped_before\n".into(),
    }
}

/// `viwo_msgs/msg/WheelSample`: every field of the bus sample.
pub fn viwo_wheel_schema() -> Schema {
    Schema {
        name: "viwo_msgs/msg/WheelSample",
        text: "uint64 seq\nuint64 t_host_ns\nuint64 t_rx_ns\nuint64 t_device_ns\nuint32 device_time_raw_us\nuint16 left_ticks_raw\nuint16 right_ticks_raw\nint64 left_ticks\nint64 right_ticks\nuint32 dropped_before\n".into(),
    }
}

/// `viwo_msgs/msg/WheelCommand`: a wheel speed command as it was sent on the bus.
pub fn viwo_wheel_command_schema() -> Schema {
    Schema {
        name: "viwo_msgs/msg/WheelCommand",
        text:
            "uint64 t_host_ns\nfloat32 left_rad_s\nfloat32 right_rad_s\nuint16 ttl_ms\nuint8 seq\nuint32 source\n"
                .into(),
    }
}

/// `viwo_msgs/WheelCommand`.
pub fn encode_wheel_command(c: &viwo_bus::WheelCommandMsg, w: &mut CdrWriter) {
    w.u64(c.t_host_ns)
        .f32(c.left_rad_s)
        .f32(c.right_rad_s)
        .u16(c.ttl_ms)
        .u8(c.seq)
        .u32(c.source);
}

/// Back from `viwo_msgs/WheelCommand`.
pub fn decode_wheel_command(b: &[u8]) -> Result<viwo_bus::WheelCommandMsg, CdrError> {
    let mut r = CdrReader::new(b)?;
    Ok(viwo_bus::WheelCommandMsg {
        t_host_ns: r.u64()?,
        left_rad_s: r.f32()?,
        right_rad_s: r.f32()?,
        ttl_ms: r.u16()?,
        seq: r.u8()?,
        // Logs written before the field have none: the anonymous source.
        source: r.u32().unwrap_or(0),
        ..Default::default()
    })
}

/// `viwo_msgs/msg/SimTruth`: the simulator's ground truth per sample.
pub fn viwo_truth_schema() -> Schema {
    Schema {
        name: "viwo_msgs/msg/SimTruth",
        text: "uint64 t_true_ns\nfloat64[3] position_m\nfloat64 yaw_rad\nfloat64 v_m_s\nfloat64 omega_rad_s\nfloat64[3] gyro_bias_rad_s\nfloat64[3] accel_bias_m_s2\nfloat64 effective_track_m\nint64[2] ticks\nuint32 device_time_raw\nuint8 device\nuint64 t_wire_ns\n".into(),
    }
}

/// `sensor_msgs/Imu` from a sample (stamp = the translated sample time).
pub fn encode_imu(s: &ImuSample, w: &mut CdrWriter) {
    encode_imu_in(s, &AsIs, w);
}

/// [`encode_imu`] with the frame ids of `frames`.
pub fn encode_imu_in(s: &ImuSample, frames: &dyn FrameIds, w: &mut CdrWriter) {
    let [qw, qx, qy, qz] = s.quat_wxyz.map(f64::from);
    w.header(s.t_host_ns, &frames.id(viwo_core::tf::frames::IMU_LINK));
    w.f64s(&[qx, qy, qz, qw]);
    // the device's own attitude: roughly 0.5° (from its datasheet); −1 would mean "none"
    let att_var = 0.5f64.to_radians().powi(2);
    w.f64s(&[att_var, 0.0, 0.0, 0.0, att_var, 0.0, 0.0, 0.0, att_var]);
    w.f64s(&s.gyro_rad_s);
    w.f64s(&[0.0; 9]);
    w.f64s(&s.accel_m_s2);
    w.f64s(&[0.0; 9]);
}

/// `viwo_msgs/ImuSample`.
pub fn encode_viwo_imu(s: &ImuSample, w: &mut CdrWriter) {
    w.u64(s.seq)
        .u64(s.t_host_ns)
        .u64(s.t_rx_ns)
        .u64(s.t_device_ns);
    w.u32(s.device_time_raw).u16(s.status).i16(s.temperature_c);
    w.f64s(&s.gyro_rad_s).f64s(&s.accel_m_s2);
    for v in s.mag_ut.iter().chain(&s.rpy_deg).chain(&s.quat_wxyz) {
        w.f32(*v);
    }
    w.f32(s.pressure_pa).u32(s.dropped_before);
}

/// Back from `viwo_msgs/ImuSample`.
pub fn decode_viwo_imu(b: &[u8]) -> Result<ImuSample, CdrError> {
    let mut r = CdrReader::new(b)?;
    Ok(ImuSample {
        seq: r.u64()?,
        t_host_ns: r.u64()?,
        t_rx_ns: r.u64()?,
        t_device_ns: r.u64()?,
        device_time_raw: r.u32()?,
        status: r.u16()?,
        temperature_c: r.i16()?,
        gyro_rad_s: r.f64s()?,
        accel_m_s2: r.f64s()?,
        mag_ut: r.f32s()?,
        rpy_deg: r.f32s()?,
        quat_wxyz: r.f32s()?,
        pressure_pa: r.f32()?,
        dropped_before: r.u32()?,
    })
}

/// `sensor_msgs/JointState` with the unwrapped tick counts as positions.
pub fn encode_joint_state(s: &WheelSample, w: &mut CdrWriter) {
    w.header(s.t_host_ns, viwo_core::tf::frames::BASE_LINK);
    w.seq_len(2)
        .string("left_wheel_ticks")
        .string("right_wheel_ticks");
    // i64 ticks are exact in f64 below 2⁵³ (≈ 10¹² km of driving)
    w.seq_len(2)
        .f64(s.left_ticks as f64)
        .f64(s.right_ticks as f64);
    w.seq_len(0).seq_len(0);
}

/// `viwo_msgs/WheelSample`.
pub fn encode_viwo_wheel(s: &WheelSample, w: &mut CdrWriter) {
    w.u64(s.seq)
        .u64(s.t_host_ns)
        .u64(s.t_rx_ns)
        .u64(s.t_device_ns);
    w.u32(s.device_time_raw_us)
        .u16(s.left_ticks_raw)
        .u16(s.right_ticks_raw);
    w.i64(s.left_ticks).i64(s.right_ticks).u32(s.dropped_before);
}

/// Back from `viwo_msgs/WheelSample`.
pub fn decode_viwo_wheel(b: &[u8]) -> Result<WheelSample, CdrError> {
    let mut r = CdrReader::new(b)?;
    Ok(WheelSample {
        seq: r.u64()?,
        t_host_ns: r.u64()?,
        t_rx_ns: r.u64()?,
        t_device_ns: r.u64()?,
        device_time_raw_us: r.u32()?,
        left_ticks_raw: r.u16()?,
        right_ticks_raw: r.u16()?,
        left_ticks: r.i64()?,
        right_ticks: r.i64()?,
        dropped_before: r.u32()?,
        reserved: 0,
    })
}

/// `viwo_msgs/SimTruth`.
pub fn encode_truth(t: &SimTruth, w: &mut CdrWriter) {
    w.u64(t.t_true_ns)
        .f64s(&t.position_m)
        .f64(t.yaw_rad)
        .f64(t.v_m_s);
    w.f64(t.omega_rad_s)
        .f64s(&t.gyro_bias_rad_s)
        .f64s(&t.accel_bias_m_s2);
    w.f64(t.effective_track_m).i64(t.ticks[0]).i64(t.ticks[1]);
    w.u32(t.device_time_raw).u8(t.device).u64(t.t_wire_ns);
}

/// Back from `viwo_msgs/SimTruth`.
pub fn decode_truth(b: &[u8]) -> Result<SimTruth, CdrError> {
    let mut r = CdrReader::new(b)?;
    Ok(SimTruth {
        t_true_ns: r.u64()?,
        position_m: r.f64s()?,
        yaw_rad: r.f64()?,
        v_m_s: r.f64()?,
        omega_rad_s: r.f64()?,
        gyro_bias_rad_s: r.f64s()?,
        accel_bias_m_s2: r.f64s()?,
        effective_track_m: r.f64()?,
        ticks: [r.i64()?, r.i64()?],
        device_time_raw: r.u32()?,
        device: r.u8()?,
        // Absent from logs written before it was added.
        t_wire_ns: r.u64().unwrap_or(0),
        reserved: [0; 3],
    })
}

/// `tf2_msgs/TFMessage` with one transform.
pub fn encode_tf(m: &TransformMsg, w: &mut CdrWriter) {
    encode_tfs(std::slice::from_ref(m), w);
}

/// `tf2_msgs/TFMessage` with every transform of `all` (`/tf_static` sends the whole
/// mount table in one latched message, as tf2's static broadcaster does).
pub fn encode_tfs(all: &[TransformMsg], w: &mut CdrWriter) {
    encode_tfs_in(all, &AsIs, w);
}

/// [`encode_tfs`] with the frame ids of `frames`.
pub fn encode_tfs_in(all: &[TransformMsg], frames: &dyn FrameIds, w: &mut CdrWriter) {
    w.seq_len(all.len());
    for m in all {
        w.header(m.t_ns, &frames.id(m.parent.as_str()));
        w.string(&frames.id(m.child.as_str()));
        w.f64s(&m.translation_m);
        w.f64s(&m.rotation_xyzw);
    }
}

/// `nav_msgs/OccupancyGrid` of the SLAM's grid in the `map` frame, stamped `t_ns` (the
/// grid's own stamp in the field log; ROS time on the ROS 2 bridge). Row-major from the
/// cell at the origin, as the bus carries it.
pub fn encode_map(m: &MapGrid, t_ns: u64, w: &mut CdrWriter) {
    encode_map_in(m, t_ns, &AsIs, w);
}

/// [`encode_map`] with the frame ids of `frames`.
pub fn encode_map_in(m: &MapGrid, t_ns: u64, frames: &dyn FrameIds, w: &mut CdrWriter) {
    w.header(t_ns, &frames.id(viwo_core::tf::frames::MAP));
    w.time(t_ns)
        .f32(m.resolution_m as f32)
        .u32(m.width)
        .u32(m.height);
    w.f64s(&[m.origin_m[0], m.origin_m[1], 0.0]);
    w.f64s(&[0.0, 0.0, 0.0, 1.0]);
    let cells: Vec<u8> = m.used().iter().map(|&v| v as u8).collect();
    w.bytes_seq(&cells);
}

/// `sensor_msgs/PointCloud2` of the SLAM's dense cloud in the `map` frame, stamped
/// `t_ns`: one row of points, fields x y z rgb (`FLOAT32`, the colour packed as PCL and
/// RViz read it), little-endian, dense, which is how the bus carries it.
pub fn encode_cloud(m: &MapCloud, t_ns: u64, w: &mut CdrWriter) {
    encode_cloud_in(m, t_ns, &AsIs, w);
}

/// [`encode_cloud`] with the frame ids of `frames`.
pub fn encode_cloud_in(m: &MapCloud, t_ns: u64, frames: &dyn FrameIds, w: &mut CdrWriter) {
    /// `sensor_msgs/PointField::FLOAT32`.
    const FLOAT32: u8 = 7;
    let step = (viwo_bus::CLOUD_POINT_FLOATS * 4) as u32;
    w.header(t_ns, &frames.id(viwo_core::tf::frames::MAP));
    w.u32(1).u32(m.points);
    w.seq_len(4);
    for (i, name) in ["x", "y", "z", "rgb"].iter().enumerate() {
        w.string(name).u32(4 * i as u32).u8(FLOAT32).u32(1);
    }
    w.u8(0).u32(step).u32(step * m.points);
    let data: Vec<u8> = m.used().iter().flat_map(|v| v.to_le_bytes()).collect();
    w.bytes_seq(&data);
    w.u8(1);
}

/// The transform inside a static or dynamic wrapper.
pub fn transform_of_static(t: &StaticTransform) -> &TransformMsg {
    &t.0
}

/// The transform inside a dynamic wrapper.
pub fn transform_of_dynamic(t: &DynamicTransform) -> &TransformMsg {
    &t.0
}

/// `sensor_msgs/Image` of the color image (`rgb8`), every `decimate`-th frame handled by
/// the caller.
pub fn encode_color(f: &RgbdFrame, w: &mut CdrWriter) {
    w.header(
        f.t_host_ns,
        viwo_core::tf::frames::CAMERA_COLOR_OPTICAL_FRAME,
    );
    w.u32(f.height)
        .u32(f.width)
        .string("rgb8")
        .u8(0)
        .u32(f.width * 3);
    w.bytes_seq(f.rgb());
}

/// `sensor_msgs/Image` of the depth image (`16UC1` in millimetres, as REP 118 has it,
/// whatever the camera's `depth_scale_m`: a D435 set to 0.1 mm units is rounded to mm;
/// aligned to color so its frame is the color optical frame). 0 = no data stays 0.
pub fn encode_depth(f: &RgbdFrame, w: &mut CdrWriter) {
    w.header(
        f.t_host_ns,
        viwo_core::tf::frames::CAMERA_COLOR_OPTICAL_FRAME,
    );
    w.u32(f.height)
        .u32(f.width)
        .string("16UC1")
        .u8(0)
        .u32(f.width * 2);
    let d = f.depth();
    let to_mm = depth_to_mm_factor(f.depth_scale_m);
    let mut bytes = Vec::with_capacity(d.len() * 2);
    for &v in d {
        bytes.extend_from_slice(&depth_to_mm(v, to_mm).to_le_bytes());
    }
    w.bytes_seq(&bytes);
}

/// The factor from a camera's depth unit to the log's millimetres; `None` when the
/// values are kept as they are (already mm, or a scale that makes no sense).
pub fn depth_to_mm_factor(depth_scale_m: f32) -> Option<f64> {
    // f32 → f64 carries the f32's rounding (0.0001 → 0.099999997 mm): keep 7 digits
    let to_mm = (f64::from(depth_scale_m) / DEPTH_UNIT_M * 1e7).round() / 1e7;
    let exact = !(to_mm.is_finite() && to_mm > 0.0) || (to_mm - 1.0).abs() < 1e-6;
    (!exact).then_some(to_mm)
}

/// One depth value in mm (see [`depth_to_mm_factor`]); 0 = no data stays 0.
pub fn depth_to_mm(v: u16, to_mm: Option<f64>) -> u16 {
    match to_mm {
        None => v,
        Some(k) => (f64::from(v) * k).round().min(f64::from(u16::MAX)) as u16,
    }
}

/// A schema with `std_msgs/Header` (and its `builtin_interfaces/Time`) as dependencies.
pub(crate) fn with_header_deps(top: &str) -> String {
    schema(top, &[HEADER, TIME])
}

/// The depth unit of the logged `16UC1` images, m (millimetres).
pub const DEPTH_UNIT_M: f64 = 0.001;

/// A `sensor_msgs/Image` read back (the data borrowed from the message).
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    /// Header stamp (host time of the frame), ns.
    pub t_ns: u64,
    /// Header frame.
    pub frame_id: &'a str,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// `rgb8`, `16UC1`, ...
    pub encoding: &'a str,
    /// Bytes per row.
    pub step: u32,
    /// The pixels.
    pub data: &'a [u8],
}

/// Back from `sensor_msgs/Image`; the data must hold `step × height` bytes.
pub fn decode_image(b: &[u8]) -> Result<ImageView<'_>, CdrError> {
    let mut r = CdrReader::new(b)?;
    let t_ns = r.time()?;
    let frame_id = r.string()?;
    let height = r.u32()?;
    let width = r.u32()?;
    let encoding = r.string()?;
    let _big_endian = r.u8()?;
    let step = r.u32()?;
    let data = r.bytes_seq()?;
    if (data.len() as u64) < u64::from(step) * u64::from(height) {
        return Err(CdrError {
            at: b.len(),
            len: b.len(),
        });
    }
    Ok(ImageView {
        t_ns,
        frame_id,
        width,
        height,
        encoding,
        step,
        data,
    })
}

/// Back from `sensor_msgs/CameraInfo` (up to K; R, P and the ROI are not needed) as
/// the bus message: depth in the log's unit ([`DEPTH_UNIT_M`]); `fps` is not logged (0).
pub fn decode_camera_info(b: &[u8]) -> Result<CameraInfo, CdrError> {
    let mut r = CdrReader::new(b)?;
    let t_host_ns = r.time()?;
    let frame_id = viwo_bus::FixedName::new(r.string()?);
    let height = r.u32()?;
    let width = r.u32()?;
    let model = r.string()?;
    let mut distortion = [0.0; 5];
    for (d, v) in distortion.iter_mut().zip(r.f64_seq()?) {
        *d = v;
    }
    // A model the bus has no number for (equidistant, rational_polynomial) with
    // coefficients stays unknown (u32::MAX): the SLAM refuses it rather than treating
    // the lens as pinhole.
    let distortion_model = match viwo_bus::DistortionModel::from_ros_name(model) {
        Some(m) => m as u32,
        None if distortion.iter().all(|c| *c == 0.0) => viwo_bus::DistortionModel::None as u32,
        None => u32::MAX,
    };
    let k: [f64; 9] = r.f64s()?;
    Ok(CameraInfo {
        t_host_ns,
        width,
        height,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        distortion,
        distortion_model,
        depth_scale_m: DEPTH_UNIT_M as f32,
        frame_id,
        ..Default::default()
    })
}

/// `sensor_msgs/CameraInfo`.
pub fn encode_camera_info(c: &CameraInfo, w: &mut CdrWriter) {
    w.header(c.t_host_ns, c.frame_id.as_str());
    let model = viwo_bus::DistortionModel::from_u32(c.distortion_model)
        .unwrap_or(viwo_bus::DistortionModel::None);
    w.u32(c.height).u32(c.width).string(model.ros_name());
    w.seq_len(5).f64s(&c.distortion);
    w.f64s(&[c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0]);
    w.f64s(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    w.f64s(&[
        c.fx, 0.0, c.cx, 0.0, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
    ]);
    w.u32(0).u32(0);
    w.u32(0).u32(0).u32(0).u32(0).u8(0);
}

/// The SLAM's pose of the camera optical frame in the map, `PoseWithCovarianceStamped`
/// (frame `map`; covariance as the filter takes it: position in the map, rotation about
/// the camera axes).
pub fn encode_visual_pose(v: &viwo_bus::VisualPoseMsg, w: &mut CdrWriter) {
    w.header(v.t_host_ns, viwo_core::tf::frames::MAP);
    w.f64s(&v.position_m)
        .f64s(&v.orientation_xyzw)
        .f64s(&v.covariance);
}

/// Back from [`encode_visual_pose`]: (stamp ns, position, quaternion xyzw).
pub fn decode_visual_pose(b: &[u8]) -> Result<(u64, [f64; 3], [f64; 4]), CdrError> {
    let mut r = CdrReader::new(b)?;
    let t = r.time()?;
    r.string()?;
    Ok((t, r.f64s()?, r.f64s()?))
}

/// `nav_msgs/Odometry` (odom → base_link).
pub fn encode_odometry(o: &viwo_bus::Odometry, w: &mut CdrWriter) {
    encode_odometry_in(o, &AsIs, w);
}

/// [`encode_odometry`] with the frame ids of `frames`.
pub fn encode_odometry_in(o: &viwo_bus::Odometry, frames: &dyn FrameIds, w: &mut CdrWriter) {
    w.header(o.t_host_ns, &frames.id(viwo_core::tf::frames::ODOM));
    w.string(&frames.id(viwo_core::tf::frames::BASE_LINK));
    w.f64s(&o.position_m)
        .f64s(&o.orientation_xyzw)
        .f64s(&o.pose_covariance);
    w.f64s(&o.linear_m_s)
        .f64s(&o.angular_rad_s)
        .f64s(&o.twist_covariance);
}

/// The pose of an [`encode_odometry`] message: (stamp ns, position, quaternion xyzw).
pub fn decode_odometry_pose(b: &[u8]) -> Result<(u64, [f64; 3], [f64; 4]), CdrError> {
    let mut r = CdrReader::new(b)?;
    let t = r.time()?;
    r.string()?;
    r.string()?;
    Ok((t, r.f64s()?, r.f64s()?))
}

/// `diagnostic_msgs/DiagnosticArray` with one status for a device.
pub fn encode_health(h: &DeviceHealth, w: &mut CdrWriter) {
    let state = h.link_state();
    let level: u8 = match state {
        viwo_bus::LinkState::Streaming => 0,
        viwo_bus::LinkState::Starting | viwo_bus::LinkState::Connecting => 1,
        viwo_bus::LinkState::Stalled | viwo_bus::LinkState::Disconnected => 2,
        viwo_bus::LinkState::Stopped => 3,
    };
    w.header(h.t_host_ns, "");
    w.seq_len(1);
    w.u8(level)
        .string(&format!("viwo/{}", h.kind().name()))
        .string(state.name())
        .string(h.port.as_str());
    let values: [(&str, String); 13] = [
        ("rate_hz", format!("{:.2}", h.rate_hz)),
        ("frames", h.frames.to_string()),
        ("published", h.published.to_string()),
        ("crc_errors", h.crc_errors.to_string()),
        ("framing_errors", h.framing_errors.to_string()),
        ("resyncs", h.resyncs.to_string()),
        ("drops", h.drops.to_string()),
        ("stalls", h.stalls.to_string()),
        ("disconnects", h.disconnects.to_string()),
        ("connects", h.connects.to_string()),
        ("clock_offset_ns", h.clock_offset_ns.to_string()),
        ("clock_skew_ppm", format!("{:.3}", h.clock_skew_ppm)),
        ("last_error", h.last_error.as_str().to_string()),
    ];
    w.seq_len(values.len());
    for (k, v) in values {
        w.string(k).string(&v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wheel_commands_round_trip() {
        let c = viwo_bus::WheelCommandMsg {
            t_host_ns: 123_456_789,
            left_rad_s: 1.5,
            right_rad_s: -0.25,
            ttl_ms: 300,
            seq: 7,
            source: 4242,
            ..Default::default()
        };
        let mut w = CdrWriter::new();
        encode_wheel_command(&c, &mut w);
        let back = decode_wheel_command(w.bytes()).unwrap();
        assert_eq!(back, c);
        assert!(decode_wheel_command(&w.bytes()[..10]).is_err());
    }

    #[test]
    fn native_samples_round_trip_exactly() {
        let s = ImuSample {
            seq: 9,
            t_host_ns: 123_456_789_012,
            gyro_rad_s: [0.1, -0.2, std::f64::consts::PI],
            accel_m_s2: [1e-9, 9.80665, -3.0],
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            dropped_before: 2,
            ..Default::default()
        };
        let mut w = CdrWriter::new();
        encode_viwo_imu(&s, &mut w);
        assert_eq!(decode_viwo_imu(w.bytes()).unwrap(), s);
        let wh = WheelSample {
            seq: 3,
            left_ticks: -70_000,
            right_ticks: 1 << 40,
            left_ticks_raw: 65_000,
            ..Default::default()
        };
        w.reset();
        encode_viwo_wheel(&wh, &mut w);
        assert_eq!(decode_viwo_wheel(w.bytes()).unwrap(), wh);
    }

    #[test]
    fn images_camera_info_and_truth_read_back() {
        let mut f = viwo_bus::boxed_zeroed::<RgbdFrame>();
        f.t_host_ns = 5_000_000_123;
        let (rgb, depth) = f.images_mut(4, 2);
        for (i, v) in rgb.iter_mut().enumerate() {
            *v = i as u8;
        }
        depth.copy_from_slice(&[0, 1, 2, 15, 10_000, 65_535, 7, 8]);
        // 0.1 mm units: logged in mm, rounded, 0 kept as "no data"
        f.depth_scale_m = 0.0001;
        let mut w = CdrWriter::new();
        encode_color(&f, &mut w);
        let c = decode_image(w.bytes()).unwrap();
        assert_eq!(
            (c.t_ns, c.width, c.height, c.step),
            (5_000_000_123, 4, 2, 12)
        );
        assert_eq!(
            (c.encoding, c.frame_id),
            ("rgb8", "camera_color_optical_frame")
        );
        assert_eq!(c.data, f.rgb());
        let mut w = CdrWriter::new();
        encode_depth(&f, &mut w);
        let d = decode_image(w.bytes()).unwrap();
        assert_eq!((d.encoding, d.step), ("16UC1", 8));
        let mm: Vec<u16> = d
            .data
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        assert_eq!(mm, [0, 0, 0, 2, 1000, 6554, 1, 1]);
        // mm units: the values as they are
        f.depth_scale_m = 0.001;
        let mut w = CdrWriter::new();
        encode_depth(&f, &mut w);
        let d = decode_image(w.bytes()).unwrap();
        let raw: Vec<u8> = f.depth().iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(d.data, &raw[..]);
        // cut short: an error, not a panic
        assert!(decode_image(&w.bytes()[..w.bytes().len() - 3]).is_err());

        let ci = CameraInfo {
            t_host_ns: 42,
            width: 640,
            height: 480,
            fx: 615.0,
            fy: 616.5,
            cx: 319.5,
            cy: 239.25,
            distortion: [0.1, -0.2, 0.0, 0.0, 0.05],
            distortion_model: viwo_bus::DistortionModel::InverseBrownConrady as u32,
            frame_id: viwo_bus::FixedName::new("camera_color_optical_frame"),
            ..Default::default()
        };
        let mut w = CdrWriter::new();
        encode_camera_info(&ci, &mut w);
        let back = decode_camera_info(w.bytes()).unwrap();
        assert_eq!(
            (back.width, back.height, back.fx, back.fy, back.cx, back.cy),
            (640, 480, 615.0, 616.5, 319.5, 239.25)
        );
        assert_eq!(back.distortion, ci.distortion);
        assert_eq!(back.distortion_model, ci.distortion_model);
        assert_eq!(back.frame_id.as_str(), "camera_color_optical_frame");
        assert_eq!((back.t_host_ns, back.depth_scale_m), (42, 0.001));

        let t = SimTruth {
            t_true_ns: 7,
            position_m: [1.0, -2.0, 0.5],
            yaw_rad: 3.5,
            ticks: [-3, 1 << 35],
            device: 1,
            ..Default::default()
        };
        let mut w = CdrWriter::new();
        encode_truth(&t, &mut w);
        assert_eq!(decode_truth(w.bytes()).unwrap(), t);

        let v = viwo_bus::VisualPoseMsg {
            t_host_ns: 9_000_000_001,
            position_m: [0.5, -1.0, 0.25],
            orientation_xyzw: [0.0, 0.0, 0.6, 0.8],
            ..Default::default()
        };
        let mut w = CdrWriter::new();
        encode_visual_pose(&v, &mut w);
        assert_eq!(
            decode_visual_pose(w.bytes()).unwrap(),
            (v.t_host_ns, v.position_m, v.orientation_xyzw)
        );
        let o = viwo_bus::Odometry {
            t_host_ns: 9_000_000_002,
            position_m: [1.5, 2.0, 0.0],
            orientation_xyzw: [0.0, 0.0, 0.8, 0.6],
            ..Default::default()
        };
        let mut w = CdrWriter::new();
        encode_odometry(&o, &mut w);
        assert_eq!(
            decode_odometry_pose(w.bytes()).unwrap(),
            (o.t_host_ns, o.position_m, o.orientation_xyzw)
        );
    }

    #[test]
    fn schemas_name_their_dependencies() {
        let s = odometry_schema();
        assert!(s.text.contains("MSG: geometry_msgs/PoseWithCovariance"));
        assert!(s.text.contains("MSG: builtin_interfaces/Time"));
        assert!(
            tf_schema()
                .text
                .starts_with("geometry_msgs/TransformStamped[] transforms")
        );
    }
}
