//! The messages on the bus: plain `#[repr(C)]`, fixed-size data that iceoryx2 shares
//! without copying. Every field carries its unit in its name; all times are host
//! monotonic nanoseconds (`CLOCK_MONOTONIC`) unless the name says `device`.

use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;

/// A `#[repr(u8)]` enum that travels in a `u8` field of a message, with its `from_u8`
/// and, when every variant is given a name, its `name`, all from one table:
///
/// ```text
/// wire_enum! {
///     /// (doc, derives, #[repr(u8)], ... as on any enum)
///     pub enum E {
///         /// (variant doc)
///         A = 0 => "a",
///         B = 1 => "b",
///     }
///     /// (doc of from_u8)
///     fn from_u8 -> Self, else A;   // an unknown value is A
///     // or: fn from_u8 -> Option<Self>;   an unknown value is None
///     /// (doc of name)
///     fn name;                      // only with `=> "name"` on every variant
/// }
/// ```
macro_rules! wire_enum {
    // The body of `from_u8`: a fallback variant, or `None`.
    (@from_u8 $v:ident, [$fallback:ident], $($variant:ident = $value:literal),+) => {
        match $v {
            $($value => Self::$variant,)+
            _ => Self::$fallback,
        }
    };
    (@from_u8 $v:ident, [], $($variant:ident = $value:literal),+) => {
        match $v {
            $($value => Some(Self::$variant),)+
            _ => None,
        }
    };
    // Every variant named: the enum and `from_u8` by the last arm, then `name`.
    (
        $(#[$meta:meta])*
        $vis:vis enum $enum:ident {
            $($(#[$vmeta:meta])* $variant:ident = $value:literal => $text:literal,)+
        }
        $(#[$from_meta:meta])*
        fn from_u8 -> $ret:ty $(, else $fallback:ident)?;
        $(#[$name_meta:meta])*
        fn name;
    ) => {
        wire_enum! {
            $(#[$meta])*
            $vis enum $enum {
                $($(#[$vmeta])* $variant = $value,)+
            }
            $(#[$from_meta])*
            fn from_u8 -> $ret $(, else $fallback)?;
        }

        impl $enum {
            $(#[$name_meta])*
            pub fn name(self) -> &'static str {
                match self {
                    $(Self::$variant => $text,)+
                }
            }
        }
    };
    (
        $(#[$meta:meta])*
        $vis:vis enum $enum:ident {
            $($(#[$vmeta:meta])* $variant:ident = $value:literal,)+
        }
        $(#[$from_meta:meta])*
        fn from_u8 -> $ret:ty $(, else $fallback:ident)?;
    ) => {
        $(#[$meta])*
        $vis enum $enum {
            $($(#[$vmeta])* $variant = $value,)+
        }

        impl $enum {
            $(#[$from_meta])*
            pub fn from_u8(v: u8) -> $ret {
                wire_enum!(@from_u8 v, [$($fallback)?], $($variant = $value),+)
            }
        }
    };
}

/// Length of the fixed, NUL-padded text fields (device paths, names).
pub const NAME_LEN: usize = 48;

/// A fixed-size, NUL-padded UTF-8 string for messages.
#[derive(Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("viwo::FixedName")]
pub struct FixedName {
    /// UTF-8 bytes, NUL-padded; longer text is cut at a character boundary.
    pub bytes: [u8; NAME_LEN],
}

impl FixedName {
    /// Store `s`, cut to fit.
    pub fn new(s: &str) -> Self {
        let mut bytes = [0u8; NAME_LEN];
        let mut end = s.len().min(NAME_LEN);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        bytes[..end].copy_from_slice(&s.as_bytes()[..end]);
        FixedName { bytes }
    }

    /// The text up to the first NUL.
    pub fn as_str(&self) -> &str {
        let end = self.bytes.iter().position(|&b| b == 0).unwrap_or(NAME_LEN);
        std::str::from_utf8(&self.bytes[..end]).unwrap_or("<invalid utf-8>")
    }
}

impl Default for FixedName {
    fn default() -> Self {
        FixedName {
            bytes: [0; NAME_LEN],
        }
    }
}

impl std::fmt::Debug for FixedName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl Serialize for FixedName {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// One IMU sample (Hi226 packet 0x91), converted to SI units in the IMU frame
/// (`imu_link`).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::ImuSample")]
pub struct ImuSample {
    /// Counts published samples of this driver from 1; a gap means a sample was lost
    /// between driver and subscriber.
    pub seq: u64,
    /// Sample time on the host clock: the device time translated by timesync.
    pub t_host_ns: u64,
    /// Host time at which the bytes of this frame were read from the port.
    pub t_rx_ns: u64,
    /// Device clock, unwrapped across 32-bit wrap-arounds, in ns.
    pub t_device_ns: u64,
    /// The device's raw time field (Hi226: ms since power-up).
    pub device_time_raw: u32,
    /// Hi226 main status flags.
    pub status: u16,
    /// Sensor temperature, °C.
    pub temperature_c: i16,
    /// Angular rate, rad/s.
    pub gyro_rad_s: [f64; 3],
    /// Specific force (what an accelerometer measures: +g upwards at rest), m/s².
    pub accel_m_s2: [f64; 3],
    /// Magnetic field, µT.
    pub mag_ut: [f32; 3],
    /// The device's own attitude estimate: roll, pitch, yaw in degrees.
    pub rpy_deg: [f32; 3],
    /// The device's own attitude estimate as a unit quaternion w, x, y, z.
    pub quat_wxyz: [f32; 4],
    /// Air pressure, Pa.
    pub pressure_pa: f32,
    /// Samples the driver inferred as lost on the wire just before this one (device
    /// time gap larger than the nominal period).
    pub dropped_before: u32,
}

/// One wheel-encoder sample (STM32 EncoderSample), with cumulative tick counts unwrapped
/// to 64 bits.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::WheelSample")]
pub struct WheelSample {
    /// Counts published samples of this driver from 1.
    pub seq: u64,
    /// Sample time on the host clock (device time translated by timesync).
    pub t_host_ns: u64,
    /// Host time at which the frame was read.
    pub t_rx_ns: u64,
    /// MCU timer, unwrapped, in ns.
    pub t_device_ns: u64,
    /// The raw MCU timer, µs (wraps every 71.6 min).
    pub device_time_raw_us: u32,
    /// Raw 16-bit cumulative left tick counter.
    pub left_ticks_raw: u16,
    /// Raw 16-bit cumulative right tick counter.
    pub right_ticks_raw: u16,
    /// Left ticks since the driver started, unwrapped (positive = wheel forward).
    pub left_ticks: i64,
    /// Right ticks since the driver started, unwrapped.
    pub right_ticks: i64,
    /// Samples inferred as lost on the wire just before this one.
    pub dropped_before: u32,
    /// Explicit padding (keeps the layout identical across compilers and languages).
    pub reserved: u32,
}

wire_enum! {
    /// Which device a [`DeviceHealth`] describes.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
    #[repr(u8)]
    pub enum DeviceKind {
        /// Unknown / not set.
        Unknown = 0 => "unknown",
        /// The Hi226 IMU.
        Imu = 1 => "imu",
        /// The STM32 wheel controller.
        Wheel = 2 => "wheel",
        /// The RGB-D camera.
        Camera = 3 => "camera",
        /// The field-log recorder (rate_hz is its write rate in MB/s).
        Recorder = 4 => "recorder",
    }
    /// From the wire value.
    fn from_u8 -> Self, else Unknown;
    /// Short name as used by the CLI.
    fn name;
}

wire_enum! {
    /// The connection state of a device as its driver sees it.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
    #[repr(u8)]
    pub enum LinkState {
        /// The driver has not started yet.
        Starting = 0 => "starting",
        /// The port is being opened (first time or after a disconnect).
        Connecting = 1 => "connecting",
        /// Frames arrive.
        Streaming = 2 => "streaming",
        /// The port is open but no valid frame arrived for longer than the stall timeout.
        Stalled = 3 => "stalled",
        /// The port is gone (unplugged, read error); reconnecting with backoff.
        Disconnected = 4 => "disconnected",
        /// The driver stopped.
        Stopped = 5 => "stopped",
    }
    /// From the wire value.
    fn from_u8 -> Self, else Starting;
    /// Lower-case name for status lines.
    fn name;
}

/// A device driver's health, published once a second and on every state change.
/// Counters are cumulative since the driver started.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::DeviceHealth")]
pub struct DeviceHealth {
    /// Host time of this report.
    pub t_host_ns: u64,
    /// Valid frames decoded.
    pub frames: u64,
    /// Samples published on the bus.
    pub published: u64,
    /// Frames rejected for a CRC mismatch.
    pub crc_errors: u64,
    /// Frames rejected for a bad length or a broken envelope (COBS, truncated item).
    pub framing_errors: u64,
    /// Times the decoder had to skip bytes to find the next frame.
    pub resyncs: u64,
    /// Bytes skipped while resynchronizing.
    pub bytes_skipped: u64,
    /// Samples inferred lost from gaps in the device time.
    pub drops: u64,
    /// Items/messages of a type the decoder does not know (skipped).
    pub unknown: u64,
    /// Times no frame arrived for longer than the stall timeout.
    pub stalls: u64,
    /// Times the port was lost (read error, hang-up, unplug).
    pub disconnects: u64,
    /// Successful (re)opens of the port, the first one included.
    pub connects: u64,
    /// Device resets detected (device time jumped back).
    pub device_resets: u64,
    /// Age of the newest sample at report time, ns (`u64::MAX` before the first).
    pub last_sample_age_ns: u64,
    /// Sample rate over the last report interval, Hz.
    pub rate_hz: f64,
    /// Device clock offset: host time minus device time at the last sample, ns.
    pub clock_offset_ns: i64,
    /// Device clock rate error against the host clock, ppm.
    pub clock_skew_ppm: f64,
    /// One-sigma uncertainty of the translated stamps, ns.
    pub clock_uncertainty_ns: f64,
    /// The port (device path or CAN interface).
    pub port: FixedName,
    /// Text of the last error, empty if none.
    pub last_error: FixedName,
    /// [`DeviceKind`] as u8.
    pub device: u8,
    /// [`LinkState`] as u8.
    pub state: u8,
    /// Commands written to the device (STM32 WheelCommands; 0 for sensors).
    pub commands: u64,
    /// The device's own state as it reports it (STM32 Heartbeat `state`; 0 if unknown).
    pub device_state: u8,
    /// Explicit padding.
    pub reserved: [u8; 7],
}

impl DeviceHealth {
    /// The device kind.
    pub fn kind(&self) -> DeviceKind {
        DeviceKind::from_u8(self.device)
    }

    /// The link state.
    pub fn link_state(&self) -> LinkState {
        LinkState::from_u8(self.state)
    }
}

/// One coordinate transform T_parent_child (REP-105: it maps points in the child frame
/// to the parent frame; it is the child frame's pose in the parent).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::TransformMsg")]
pub struct TransformMsg {
    /// Host time the transform holds at, ns (0 for static transforms).
    pub t_ns: u64,
    /// Child origin in the parent frame, m.
    pub translation_m: [f64; 3],
    /// Child orientation in the parent frame, unit quaternion x, y, z, w (ROS order).
    pub rotation_xyzw: [f64; 4],
    /// Parent frame.
    pub parent: FixedName,
    /// Child frame.
    pub child: FixedName,
    /// 1 for a static (mount) transform, 0 for a time-stamped one.
    pub is_static: u8,
    /// Explicit padding.
    pub reserved: [u8; 7],
}

/// Ground truth of one simulated sample (`viwod --sim` only): when the device really
/// sampled, and the robot's true state then. For checking stamps and estimates
/// against the truth from any process.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::SimTruth")]
pub struct SimTruth {
    /// Host time of the sample instant, ns.
    pub t_true_ns: u64,
    /// Host time the sample's frame left the simulated device (its last byte written to
    /// the pty or the CAN frame sent), ns; 0 for a frame not sent.
    pub t_wire_ns: u64,
    /// True base_link position in the world (odom at start = world), m.
    pub position_m: [f64; 3],
    /// True heading, rad (unwrapped).
    pub yaw_rad: f64,
    /// True forward speed, m/s.
    pub v_m_s: f64,
    /// True yaw rate, rad/s.
    pub omega_rad_s: f64,
    /// IMU only: true gyro bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// IMU only: true accelerometer bias, m/s².
    pub accel_bias_m_s2: [f64; 3],
    /// Wheel only: true effective track width, m.
    pub effective_track_m: f64,
    /// Wheel only: unwrapped true tick counts (left, right).
    pub ticks: [i64; 2],
    /// The device's raw time field of this sample (matches `device_time_raw(_us)`).
    pub device_time_raw: u32,
    /// [`DeviceKind`] as u8.
    pub device: u8,
    /// Explicit padding.
    pub reserved: [u8; 3],
}

/// Liveness of one daemon thread (component), published by the thread itself once a
/// second from its processing loop: a thread stuck anywhere stops publishing.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::ThreadHealth")]
pub struct ThreadHealth {
    /// Host time of the report, ns.
    pub t_host_ns: u64,
    /// `process` calls so far.
    pub iterations: u64,
    /// Calls that handled input.
    pub worked: u64,
    /// Calls that returned an error.
    pub errors: u64,
    /// Thread/component name (`imu`, `wheel`, `fusion`, ...).
    pub name: FixedName,
    /// [`ThreadState`] as u8.
    pub state: u8,
    /// Explicit padding.
    pub reserved: [u8; 7],
}

wire_enum! {
    /// Lifecycle state of a daemon thread.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
    #[repr(u8)]
    pub enum ThreadState {
        /// Starting (before `start` returned).
        Starting = 0 => "starting",
        /// Processing.
        Running = 1 => "running",
        /// Stopped cleanly.
        Stopped = 2 => "stopped",
        /// Stopped after an error.
        Failed = 3 => "failed",
    }
    /// From the wire value.
    fn from_u8 -> Self, else Starting;
    /// Lower-case name.
    fn name;
}

/// Most clients a [`ViewHealth`] lists.
pub const MAX_VIEW_CLIENTS: usize = 8;

/// One live-view client's queue: what the server queued for it and what it dropped
/// because the client did not keep up (its oldest messages first).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::ViewClient")]
pub struct ViewClient {
    /// The client's address.
    pub addr: FixedName,
    /// Messages queued for it since it connected.
    pub queued: u64,
    /// Messages dropped for it since it connected.
    pub dropped: u64,
}

/// The live view's health (`viwod --view`), once a second while it runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("viwo::ViewHealth")]
pub struct ViewHealth {
    /// Host time, ns.
    pub t_host_ns: u64,
    /// Messages the view handed to the server since it started.
    pub sent: u64,
    /// Messages dropped for clients since the view started, those gone included.
    pub dropped_total: u64,
    /// Clients connected.
    pub clients: u32,
    /// Entries of `client` in use (≤ [`MAX_VIEW_CLIENTS`]).
    pub listed: u32,
    /// The address served.
    pub listen: FixedName,
    /// The connected clients (the first [`MAX_VIEW_CLIENTS`]).
    pub client: [ViewClient; MAX_VIEW_CLIENTS],
}

impl ViewHealth {
    /// The clients listed.
    pub fn listed(&self) -> &[ViewClient] {
        &self.client[..(self.listed as usize).min(MAX_VIEW_CLIENTS)]
    }
}

impl Serialize for ViewHealth {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("ViewHealth", 6)?;
        st.serialize_field("t_host_ns", &self.t_host_ns)?;
        st.serialize_field("listen", &self.listen)?;
        st.serialize_field("sent", &self.sent)?;
        st.serialize_field("dropped_total", &self.dropped_total)?;
        st.serialize_field("clients", &self.clients)?;
        st.serialize_field("client", self.listed())?;
        st.end()
    }
}

/// The daemon's summary, published by the supervisor once a second.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("viwo::SystemHealth")]
pub struct SystemHealth {
    /// Host time, ns.
    pub t_host_ns: u64,
    /// Seconds since viwod started.
    pub uptime_s: f64,
    /// Threads expected.
    pub threads_total: u32,
    /// Threads that reported within the liveness window.
    pub threads_alive: u32,
    /// Devices configured.
    pub devices_total: u32,
    /// Devices streaming.
    pub devices_streaming: u32,
    /// 1 while the systemd watchdog is being pinged (or no watchdog is configured and
    /// every thread is alive).
    pub healthy: u8,
    /// 1 in `--sim` mode.
    pub sim: u8,
    /// Explicit padding.
    pub reserved: [u8; 6],
    /// One-line status (what `systemctl status` shows).
    pub status: [u8; 192],
}

impl Default for SystemHealth {
    fn default() -> Self {
        SystemHealth {
            t_host_ns: 0,
            uptime_s: 0.0,
            threads_total: 0,
            threads_alive: 0,
            devices_total: 0,
            devices_streaming: 0,
            healthy: 0,
            sim: 0,
            reserved: [0; 6],
            status: [0; 192],
        }
    }
}

impl Serialize for SystemHealth {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("SystemHealth", 9)?;
        st.serialize_field("t_host_ns", &self.t_host_ns)?;
        st.serialize_field("uptime_s", &self.uptime_s)?;
        st.serialize_field("threads_total", &self.threads_total)?;
        st.serialize_field("threads_alive", &self.threads_alive)?;
        st.serialize_field("devices_total", &self.devices_total)?;
        st.serialize_field("devices_streaming", &self.devices_streaming)?;
        st.serialize_field("healthy", &self.healthy)?;
        st.serialize_field("sim", &self.sim)?;
        st.serialize_field("status", self.status_text())?;
        st.end()
    }
}

impl SystemHealth {
    /// The status text.
    pub fn status_text(&self) -> &str {
        let end = self
            .status
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(self.status.len());
        std::str::from_utf8(&self.status[..end]).unwrap_or("")
    }

    /// Sets the status text (cut to fit at a character boundary).
    pub fn set_status(&mut self, s: &str) {
        let mut end = s.len().min(self.status.len());
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        self.status = [0; 192];
        self.status[..end].copy_from_slice(&s.as_bytes()[..end]);
    }
}

/// A wheel speed command for the STM32 (`viwo cmd wheels`, a planner, teleop). The
/// daemon forwards it once; the MCU stops the wheels when `ttl_ms` passes without a
/// newer command.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::WheelCommandMsg")]
pub struct WheelCommandMsg {
    /// Host time the command was issued, ns (older than `ttl_ms` on arrival: dropped).
    pub t_host_ns: u64,
    /// Left wheel speed, rad/s.
    pub left_rad_s: f32,
    /// Right wheel speed, rad/s.
    pub right_rad_s: f32,
    /// Time to live at the MCU, ms.
    pub ttl_ms: u16,
    /// Sender's sequence number.
    pub seq: u8,
    /// Explicit padding.
    pub reserved: u8,
    /// Who sends it (`viwo cmd wheels`: its process id; a bridge: its own id). One
    /// source at a time holds the lease on the wheels (`[stm32.commands] lease_ms`).
    pub source: u32,
}

/// What the wheel thread did with one [`WheelCommandMsg`] (`wheel_cmd_fate`: every
/// command gets one, so the field log shows what moved the robot and what was refused).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::WheelCommandFate")]
pub struct WheelCommandFate {
    /// Host time of the decision, ns.
    pub t_host_ns: u64,
    /// The command's own stamp, ns.
    pub cmd_t_host_ns: u64,
    /// Commands forwarded to the MCU since start.
    pub forwarded: u64,
    /// Commands refused since start (any [`CommandFate`] but forwarded and failed).
    pub refused: u64,
    /// Commands whose write to the MCU failed since start.
    pub failed: u64,
    /// Requested left wheel speed, rad/s.
    pub left_rad_s: f32,
    /// Requested right wheel speed, rad/s.
    pub right_rad_s: f32,
    /// The command's source.
    pub source: u32,
    /// The source holding the lease after this decision (0: none, or the anonymous source 0).
    pub lease_holder: u32,
    /// Left set-point sent, mrad/s (0 unless forwarded).
    pub sent_left_mrad_s: i16,
    /// Right set-point sent, mrad/s.
    pub sent_right_mrad_s: i16,
    /// TTL sent, ms.
    pub ttl_ms: u16,
    /// The command's sequence number.
    pub seq: u8,
    /// [`CommandFate`] as u8.
    pub fate: u8,
    /// Bit 0: a speed was clamped to `max_wheel_rad_s`; bit 1: to the acceleration limit.
    pub limited: u8,
    /// Explicit padding.
    pub reserved: [u8; 7],
}

impl WheelCommandFate {
    /// [`WheelCommandFate::limited`]: clamped to the speed limit.
    pub const SPEED_LIMITED: u8 = 1;
    /// [`WheelCommandFate::limited`]: clamped to the acceleration limit.
    pub const ACCEL_LIMITED: u8 = 2;
}

wire_enum! {
    /// [`WheelCommandFate::fate`].
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
    #[repr(u8)]
    pub enum CommandFate {
        /// Sent to the MCU.
        Forwarded = 0,
        /// Older than its TTL.
        Stale = 1,
        /// Stamped in the future beyond `max_future_ms`.
        Future = 2,
        /// A speed that is not a number.
        NotFinite = 3,
        /// TTL 0.
        ZeroTtl = 4,
        /// Another source holds the lease.
        Leased = 5,
        /// The write to the MCU failed (link down).
        SendFailed = 6,
    }
    /// From the wire value.
    fn from_u8 -> Option<CommandFate>;
}

wire_enum! {
    /// Faults a simulated device can be told to inject (`viwo sim fault`).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
    #[repr(u8)]
    pub enum SimFault {
        /// Write `param` random bytes between two frames.
        Garbage = 1 => "garbage",
        /// Send the next frame with a corrupted CRC.
        BadCrc = 2 => "bad-crc",
        /// Drop one byte from the middle of the next frame.
        DropByte = 3 => "drop-byte",
        /// Send nothing for `param` ms (the device keeps sampling; the samples are lost).
        Stall = 4 => "stall",
        /// Close the pty (the device disappears); it stays away until `Replug`.
        Unplug = 5 => "unplug",
        /// Create a new pty and point the device's stable path at it.
        Replug = 6 => "replug",
        /// Unplug, stay away `param` ms, replug.
        UnplugFor = 7 => "unplug-for",
    }
    /// From the wire value.
    fn from_u8 -> Option<Self>;
    /// Name as typed on the command line.
    fn name;
}

impl SimFault {
    /// Every fault, for the CLI's help and parser.
    pub const ALL: [SimFault; 7] = [
        SimFault::Garbage,
        SimFault::BadCrc,
        SimFault::DropByte,
        SimFault::Stall,
        SimFault::Unplug,
        SimFault::Replug,
        SimFault::UnplugFor,
    ];
}

/// The simulator's answer to a [`SimCommand`].
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::SimCommandAck")]
pub struct SimCommandAck {
    /// The command's sequence number.
    pub seq: u64,
    /// Devices the fault was queued on (0 = rejected: unknown fault or device).
    pub devices: u8,
    /// Explicit padding.
    pub reserved: [u8; 7],
}

/// A command to the simulated devices (fault injection), from `viwo sim fault` or tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::SimCommand")]
pub struct SimCommand {
    /// Sequence number chosen by the sender (echoed in logs).
    pub seq: u64,
    /// Fault parameter (bytes for garbage, ms for stall / unplug-for).
    pub param: u32,
    /// Target [`DeviceKind`] as u8 (0 = every simulated device).
    pub device: u8,
    /// [`SimFault`] as u8.
    pub fault: u8,
    /// Explicit padding.
    pub reserved: [u8; 2],
}

/// Largest color/depth image a frame carries (D435: 848×480 or 640×480).
pub const MAX_IMAGE_WIDTH: usize = 848;
/// Largest image height.
pub const MAX_IMAGE_HEIGHT: usize = 480;
/// Pixels of the largest image.
pub const MAX_PIXELS: usize = MAX_IMAGE_WIDTH * MAX_IMAGE_HEIGHT;

/// Pixel format of the color image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[repr(u32)]
pub enum ColorFormat {
    /// No color image.
    None = 0,
    /// 8-bit R, G, B per pixel.
    Rgb8 = 1,
}

/// One RGB-D frame: color (RGB8) and depth (Z16, aligned to the color image so one set
/// of intrinsics serves both), both row-major, `width` × `height` of the maximum size.
/// Written in place in shared memory by the camera driver and read in place by SLAM.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("viwo::RgbdFrame")]
pub struct RgbdFrame {
    /// Frame counter of the driver (gaps = frames lost between driver and subscriber).
    pub seq: u64,
    /// Host time of the middle of the exposure, ns (device time translated).
    pub t_host_ns: u64,
    /// Host time the frame arrived, ns.
    pub t_rx_ns: u64,
    /// Device (hardware) timestamp, unwrapped, ns.
    pub t_device_ns: u64,
    /// Image width, px (≤ [`MAX_IMAGE_WIDTH`]).
    pub width: u32,
    /// Image height, px (≤ [`MAX_IMAGE_HEIGHT`]).
    pub height: u32,
    /// [`ColorFormat`] as u32.
    pub color_format: u32,
    /// Metres per depth unit (D435: 0.001).
    pub depth_scale_m: f32,
    /// Bit 0: depth present; bit 1: color present.
    pub flags: u32,
    /// Explicit padding.
    pub reserved: u32,
    /// Color, RGB8, `width*height*3` bytes used.
    pub rgb: [u8; MAX_PIXELS * 3],
    /// Depth in units of `depth_scale_m`, 0 = no data, `width*height` used.
    pub depth: [u16; MAX_PIXELS],
}

impl RgbdFrame {
    /// Flag: the depth image is valid.
    pub const HAS_DEPTH: u32 = 1;
    /// Flag: the color image is valid.
    pub const HAS_COLOR: u32 = 2;

    /// The used part of the color image.
    pub fn rgb(&self) -> &[u8] {
        let n = (self.width as usize * self.height as usize * 3).min(self.rgb.len());
        &self.rgb[..n]
    }

    /// The used part of the depth image.
    pub fn depth(&self) -> &[u16] {
        let n = (self.width as usize * self.height as usize).min(self.depth.len());
        &self.depth[..n]
    }

    /// Sets the size and returns the used parts of both images for writing.
    pub fn images_mut(&mut self, width: u32, height: u32) -> (&mut [u8], &mut [u16]) {
        self.width = width.min(MAX_IMAGE_WIDTH as u32);
        self.height = height.min(MAX_IMAGE_HEIGHT as u32);
        let n = self.width as usize * self.height as usize;
        (&mut self.rgb[..n * 3], &mut self.depth[..n])
    }
}

impl Serialize for RgbdFrame {
    /// The header only: `viwo echo camera` should not print megabytes.
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let valid = self.depth().iter().filter(|&&d| d > 0).count();
        let mut st = s.serialize_struct("RgbdFrame", 9)?;
        st.serialize_field("seq", &self.seq)?;
        st.serialize_field("t_host_ns", &self.t_host_ns)?;
        st.serialize_field("t_rx_ns", &self.t_rx_ns)?;
        st.serialize_field("t_device_ns", &self.t_device_ns)?;
        st.serialize_field("width", &self.width)?;
        st.serialize_field("height", &self.height)?;
        st.serialize_field("depth_scale_m", &self.depth_scale_m)?;
        st.serialize_field("flags", &self.flags)?;
        st.serialize_field("valid_depth_px", &valid)?;
        st.end()
    }
}

/// Most cells a [`MapGrid`] carries (1024 × 1024: 51 m square at 5 cm). A larger map is
/// sent at a coarser cell size (an integer multiple, [`MapGrid::coarsen`]).
pub const MAX_MAP_CELLS: usize = 1024 * 1024;

/// The SLAM's 2D occupancy grid in the map frame (ROS `nav_msgs/OccupancyGrid` cell
/// values: −1 unknown, 0 free, 100 occupied), row-major from the cell at `origin`
/// (row = y). Rebuilt from the keyframes at their optimized poses (≤ 1 Hz, only when
/// the map changed) and written in place; the topic keeps the newest for late
/// subscribers.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("viwo::MapGrid")]
pub struct MapGrid {
    /// Publisher's counter.
    pub seq: u64,
    /// Host time of the newest keyframe in it, ns.
    pub t_host_ns: u64,
    /// Map coordinates of the outer corner of cell (0, 0), m.
    pub origin_m: [f64; 2],
    /// Cell size, m.
    pub resolution_m: f64,
    /// Cells along x (≤ 1024 unless the other side is shorter).
    pub width: u32,
    /// Cells along y; `width * height` ≤ [`MAX_MAP_CELLS`].
    pub height: u32,
    /// Source cells per cell side: 1 unless the map had to be coarsened to fit.
    pub coarsen: u32,
    /// Keyframes the grid was built from.
    pub keyframes: u32,
    /// Cells, `width * height` used.
    pub cells: [i8; MAX_MAP_CELLS],
}

impl MapGrid {
    /// Cell value: never observed.
    pub const UNKNOWN: i8 = -1;
    /// Cell value: observed free.
    pub const FREE: i8 = 0;
    /// Cell value: occupied.
    pub const OCCUPIED: i8 = 100;

    /// The cells in use.
    pub fn used(&self) -> &[i8] {
        let n = (self.width as usize * self.height as usize).min(MAX_MAP_CELLS);
        &self.cells[..n]
    }

    /// Counts of (free, occupied) cells.
    pub fn counts(&self) -> (usize, usize) {
        let c = self.used();
        (
            c.iter().filter(|&&v| v == Self::FREE).count(),
            c.iter().filter(|&&v| v == Self::OCCUPIED).count(),
        )
    }
}

impl Serialize for MapGrid {
    /// The header and the cell counts: `viwo echo map` should not print a megabyte.
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let (free, occupied) = self.counts();
        // where the occupied cells are, in one number (a grid with the same counts but
        // moved cells has another)
        let occupied_index_sum: u64 = self
            .used()
            .iter()
            .enumerate()
            .filter(|(_, v)| **v == Self::OCCUPIED)
            .map(|(i, _)| i as u64)
            .sum();
        let mut st = s.serialize_struct("MapGrid", 11)?;
        st.serialize_field("seq", &self.seq)?;
        st.serialize_field("t_host_ns", &self.t_host_ns)?;
        st.serialize_field("origin_m", &self.origin_m)?;
        st.serialize_field("resolution_m", &self.resolution_m)?;
        st.serialize_field("width", &self.width)?;
        st.serialize_field("height", &self.height)?;
        st.serialize_field("coarsen", &self.coarsen)?;
        st.serialize_field("keyframes", &self.keyframes)?;
        st.serialize_field("free", &free)?;
        st.serialize_field("occupied", &occupied)?;
        st.serialize_field("occupied_index_sum", &occupied_index_sum)?;
        st.end()
    }
}

/// Most points a [`MapCloud`] carries (1 MB of points). A larger cloud is sent at a
/// coarser voxel ([`MapCloud::voxel_m`]).
pub const MAX_CLOUD_POINTS: usize = 65_536;

/// Floats per [`MapCloud`] point: x, y, z and the colour.
pub const CLOUD_POINT_FLOATS: usize = 4;

/// The SLAM's dense point cloud in the map frame: the keyframes' depth points at their
/// optimized poses, one point per voxel (the centroid and mean colour of its points).
/// Built with each [`MapGrid`] (only when the map changed) and written in place; the
/// topic keeps the newest for late subscribers. Each point is 4 `f32`: x, y, z in m and
/// the colour as PCL/RViz pack it (`0x00RRGGBB` in the bits of an `f32`), which is the
/// layout of a `sensor_msgs/PointCloud2` with fields x y z rgb as it is.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("viwo::MapCloud")]
pub struct MapCloud {
    /// Publisher's counter.
    pub seq: u64,
    /// Host time of the newest keyframe in it, ns.
    pub t_host_ns: u64,
    /// Voxel size, m.
    pub voxel_m: f64,
    /// Points in use, ≤ [`MAX_CLOUD_POINTS`].
    pub points: u32,
    /// Keyframes the cloud was built from.
    pub keyframes: u32,
    /// Points, [`CLOUD_POINT_FLOATS`] floats each; `points` of them in use.
    pub data: [f32; CLOUD_POINT_FLOATS * MAX_CLOUD_POINTS],
}

impl MapCloud {
    /// The floats in use.
    pub fn used(&self) -> &[f32] {
        let n = (self.points as usize).min(MAX_CLOUD_POINTS);
        &self.data[..n * CLOUD_POINT_FLOATS]
    }

    /// Point `i`: position, m, and colour.
    pub fn point(&self, i: usize) -> ([f32; 3], [u8; 3]) {
        let q = &self.used()[i * CLOUD_POINT_FLOATS..(i + 1) * CLOUD_POINT_FLOATS];
        let c = q[3].to_bits();
        (
            [q[0], q[1], q[2]],
            [(c >> 16) as u8, (c >> 8) as u8, c as u8],
        )
    }

    /// Packs a colour as the cloud carries it.
    pub fn pack_rgb(rgb: [u8; 3]) -> f32 {
        f32::from_bits(u32::from(rgb[0]) << 16 | u32::from(rgb[1]) << 8 | u32::from(rgb[2]))
    }

    /// The lowest and highest corner of the points in use (zeros when there are none).
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        let n = (self.points as usize).min(MAX_CLOUD_POINTS);
        if n == 0 {
            return ([0.0; 3], [0.0; 3]);
        }
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for i in 0..n {
            let (p, _) = self.point(i);
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo, hi)
    }
}

impl Serialize for MapCloud {
    /// The header and the bounds: `viwo echo cloud` should not print a megabyte.
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let (lo, hi) = self.bounds();
        let mut st = s.serialize_struct("MapCloud", 7)?;
        st.serialize_field("seq", &self.seq)?;
        st.serialize_field("t_host_ns", &self.t_host_ns)?;
        st.serialize_field("voxel_m", &self.voxel_m)?;
        st.serialize_field("points", &self.points)?;
        st.serialize_field("keyframes", &self.keyframes)?;
        st.serialize_field("min_m", &lo)?;
        st.serialize_field("max_m", &hi)?;
        st.end()
    }
}

/// How [`CameraInfo::distortion`] maps the image (ROS `distortion_model` names).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum DistortionModel {
    /// Rectified: the coefficients are unused.
    None = 0,
    /// Brown–Conrady as OpenCV/ROS (`plumb_bob`): ideal → observed.
    #[default]
    PlumbBob = 1,
    /// librealsense's inverse Brown–Conrady (`inverse_brown_conrady`): observed → ideal.
    InverseBrownConrady = 2,
}

impl DistortionModel {
    /// The model of a [`CameraInfo::distortion_model`] value (`None` for an unknown one).
    pub fn from_u32(v: u32) -> Option<DistortionModel> {
        match v {
            0 => Some(DistortionModel::None),
            1 => Some(DistortionModel::PlumbBob),
            2 => Some(DistortionModel::InverseBrownConrady),
            _ => None,
        }
    }

    /// The ROS `sensor_msgs/CameraInfo.distortion_model` name (`plumb_bob` with zero
    /// coefficients for none, as ROS camera drivers publish a rectified stream).
    pub fn ros_name(self) -> &'static str {
        match self {
            DistortionModel::None | DistortionModel::PlumbBob => "plumb_bob",
            DistortionModel::InverseBrownConrady => "inverse_brown_conrady",
        }
    }

    /// From a ROS name.
    pub fn from_ros_name(name: &str) -> Option<DistortionModel> {
        match name {
            "" | "none" => Some(DistortionModel::None),
            "plumb_bob" | "brown_conrady" => Some(DistortionModel::PlumbBob),
            "inverse_brown_conrady" => Some(DistortionModel::InverseBrownConrady),
            _ => None,
        }
    }
}

/// Pinhole intrinsics of the (depth-aligned) color camera and the depth scale.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::CameraInfo")]
pub struct CameraInfo {
    /// Host time these were read, ns.
    pub t_host_ns: u64,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Focal length x, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
    /// Distortion coefficients k1, k2, p1, p2, k3 of [`CameraInfo::distortion_model`]
    /// (all 0 for a rectified stream).
    pub distortion: [f64; 5],
    /// [`DistortionModel`] as u32 (0 = none: a plain number keeps all-zero bytes valid).
    pub distortion_model: u32,
    /// Metres per depth unit.
    pub depth_scale_m: f32,
    /// Nominal frame rate, Hz.
    pub fps: f32,
    /// Optical frame of the images (`camera_color_optical_frame`).
    pub frame_id: FixedName,
    /// The camera (model and serial number, or `sim`).
    pub device: FixedName,
}

/// The fused state at IMU rate (`odom_combined`): base_link in the odom frame (REP-105),
/// twist in base_link axes, covariances in ROS order.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("viwo::Odometry")]
pub struct Odometry {
    /// Counts outputs from 1.
    pub seq: u64,
    /// Host time of the state (the IMU sample's), ns.
    pub t_host_ns: u64,
    /// Position, m.
    pub position_m: [f64; 3],
    /// Orientation, unit quaternion x, y, z, w.
    pub orientation_xyzw: [f64; 4],
    /// Linear velocity in base_link axes, m/s.
    pub linear_m_s: [f64; 3],
    /// Angular velocity in base_link axes, rad/s.
    pub angular_rad_s: [f64; 3],
    /// Pose covariance, row-major 6×6 [x y z rotx roty rotz].
    pub pose_covariance: [f64; 36],
    /// Twist covariance, row-major 6×6.
    pub twist_covariance: [f64; 36],
    /// Bit 0: wheels slipping; bit 1: anchored to the visual map; bit 2: initialized;
    /// bit 3: refusing the visual poses; bit 4: extrapolated past the newest IMU sample.
    pub flags: u32,
    /// How far the pose is extrapolated past the newest IMU sample in it, ns (0 for the
    /// filter's state at an IMU sample; see [`Odometry::EXTRAPOLATED`]): its stamp minus
    /// that sample's.
    pub extrapolated_ns: u32,
}

impl Odometry {
    /// Flag: wheel slip detected.
    pub const SLIPPING: u32 = 1;
    /// Flag: the frame is anchored to the SLAM map.
    pub const ANCHORED: u32 = 2;
    /// Flag: the filter is initialized (set on every output it publishes).
    pub const INITIALIZED: u32 = 4;
    /// Flag: the filter has gated the last few visual poses in a row (the SLAM re-sets
    /// map→odom from its next tracked pose).
    pub const REFUSING_VISUAL: u32 = 8;
    /// Flag: the pose is the filter's output extrapolated past its newest IMU sample
    /// (published on an encoder sample or a visual pose, `[fusion] publish_extrapolated`;
    /// by `extrapolated_ns`), not its state at an IMU sample.
    pub const EXTRAPOLATED: u32 = 16;
}

impl Default for Odometry {
    fn default() -> Self {
        Odometry {
            seq: 0,
            t_host_ns: 0,
            position_m: [0.0; 3],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            linear_m_s: [0.0; 3],
            angular_rad_s: [0.0; 3],
            pose_covariance: [0.0; 36],
            twist_covariance: [0.0; 36],
            flags: 0,
            extrapolated_ns: 0,
        }
    }
}

impl Serialize for Odometry {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let diag = |c: &[f64; 36]| -> [f64; 6] { std::array::from_fn(|i| c[i * 7]) };
        let mut st = s.serialize_struct("Odometry", 10)?;
        st.serialize_field("seq", &self.seq)?;
        st.serialize_field("t_host_ns", &self.t_host_ns)?;
        st.serialize_field("position_m", &self.position_m)?;
        st.serialize_field("orientation_xyzw", &self.orientation_xyzw)?;
        st.serialize_field("linear_m_s", &self.linear_m_s)?;
        st.serialize_field("angular_rad_s", &self.angular_rad_s)?;
        st.serialize_field("pose_variance_diag", &diag(&self.pose_covariance))?;
        st.serialize_field("twist_variance_diag", &diag(&self.twist_covariance))?;
        st.serialize_field("flags", &self.flags)?;
        st.serialize_field("extrapolated_ns", &self.extrapolated_ns)?;
        st.end()
    }
}

/// A pose from visual SLAM/odometry for the filter: camera (or base) pose at the image
/// time in the SLAM map frame, with covariance.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("viwo::VisualPoseMsg")]
pub struct VisualPoseMsg {
    /// Host time of the image, ns.
    pub t_host_ns: u64,
    /// Position, m.
    pub position_m: [f64; 3],
    /// Orientation x, y, z, w.
    pub orientation_xyzw: [f64; 4],
    /// Covariance [position (world), rotation (camera axes)], row-major; all zero = use
    /// the filter's configured σ.
    pub covariance: [f64; 36],
    /// Bit 0: tracking restarted (no relative delta across this frame).
    pub flags: u32,
    /// Explicit padding.
    pub reserved: u32,
    /// `T_map_odom` at this frame, position, m: the filter fuses the pose in its own
    /// frame, `T_map_odom⁻¹ · pose` (REP-105: a loop closure moves this transform, not
    /// the odometry).
    pub map_to_odom_position_m: [f64; 3],
    /// `T_map_odom` at this frame, orientation x, y, z, w.
    pub map_to_odom_xyzw: [f64; 4],
}

impl Default for VisualPoseMsg {
    fn default() -> Self {
        VisualPoseMsg {
            t_host_ns: 0,
            position_m: [0.0; 3],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            covariance: [0.0; 36],
            flags: 0,
            reserved: 0,
            map_to_odom_position_m: [0.0; 3],
            map_to_odom_xyzw: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

impl Serialize for VisualPoseMsg {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("VisualPoseMsg", 6)?;
        st.serialize_field("t_host_ns", &self.t_host_ns)?;
        st.serialize_field("position_m", &self.position_m)?;
        st.serialize_field("orientation_xyzw", &self.orientation_xyzw)?;
        st.serialize_field("flags", &self.flags)?;
        st.serialize_field("map_to_odom_position_m", &self.map_to_odom_position_m)?;
        st.serialize_field("map_to_odom_xyzw", &self.map_to_odom_xyzw)?;
        st.end()
    }
}

/// The SLAM thread's status (1 Hz): counts since start and the frame path's time over
/// the last interval, for a soak or a status view.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::SlamStatus")]
pub struct SlamStatus {
    /// Host time of this report, ns.
    pub t_host_ns: u64,
    /// Frames given to the SLAM.
    pub processed: u64,
    /// Frames skipped (the SLAM was behind, or over `max_rate_hz`).
    pub skipped: u64,
    /// Frames tracked.
    pub tracked: u64,
    /// Frames lost (or not localized).
    pub lost: u64,
    /// Keyframes made.
    pub keyframes: u64,
    /// Nodes in the pose graph now.
    pub graph_nodes: u64,
    /// Loop closures accepted into the graph.
    pub loops_accepted: u64,
    /// Proximity links accepted.
    pub proximity_accepted: u64,
    /// Links refused (by the prior gate or the optimizer).
    pub links_refused: u64,
    /// Graph optimizations run.
    pub optimizations: u64,
    /// Relocalizations.
    pub relocalizations: u64,
    /// Visual poses published.
    pub published: u64,
    /// Frames processed in the last interval.
    pub interval_frames: u64,
    /// Mean time of the frame path (extract + track + back end) in the last interval, ms.
    pub frame_ms_mean: f64,
    /// The slowest frame of the last interval, ms.
    pub frame_ms_max: f64,
    /// The oldest a visual pose was when published (publish time − image time) in the
    /// last interval, ms.
    pub pose_age_ms_max: f64,
    /// Frames refused since start: their size is not the `camera_info`'s the SLAM
    /// started with.
    pub refused_frames: u64,
}

/// The filter's health: measurement counts, calibration and bias estimates with σ,
/// slip state (1 Hz).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("viwo::FusionHealth")]
pub struct FusionHealth {
    /// Host time, ns.
    pub t_host_ns: u64,
    /// Accepted / rejected IMU samples.
    pub imu_accepted: u64,
    /// Rejected IMU samples (invalid, too old, future).
    pub imu_rejected: u64,
    /// Accepted wheel updates.
    pub wheel_accepted: u64,
    /// Rejected wheel updates (gate, invalid).
    pub wheel_rejected: u64,
    /// Accepted visual updates.
    pub visual_accepted: u64,
    /// Rejected visual updates.
    pub visual_rejected: u64,
    /// Of those, refused as too old (behind the filter's lag window).
    pub visual_too_old: u64,
    /// Slip episodes.
    pub slip_events: u64,
    /// Re-initializations.
    pub resets: u64,
    /// Effective track width estimate and σ, m (σ < 0: not estimated).
    pub track_width_m: [f64; 2],
    /// Left and right wheel radius scales with σ: [left, σ, right, σ].
    pub radius_scales: [f64; 4],
    /// Camera–IMU time offset and σ, s.
    pub time_offset_s: [f64; 2],
    /// Gyro bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Gyro bias σ, rad/s.
    pub gyro_bias_sigma_rad_s: [f64; 3],
    /// Accelerometer bias, m/s².
    pub accel_bias_m_s2: [f64; 3],
    /// Accelerometer bias σ, m/s².
    pub accel_bias_sigma_m_s2: [f64; 3],
    /// 1 once initialized.
    pub initialized: u8,
    /// 1 while the wheels slip.
    pub slipping: u8,
    /// 1 while running on IMU only (no wheel data for a second).
    pub degraded_no_wheels: u8,
    /// 1 while the IMU is missing (no output).
    pub degraded_no_imu: u8,
    /// Explicit padding.
    pub reserved: [u8; 4],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_enums_read_their_values_back_and_fall_back_on_unknown_ones() {
        for f in SimFault::ALL {
            assert_eq!(SimFault::from_u8(f as u8), Some(f));
        }
        assert_eq!(SimFault::from_u8(0), None);
        assert_eq!(SimFault::UnplugFor.name(), "unplug-for");
        assert_eq!(CommandFate::from_u8(6), Some(CommandFate::SendFailed));
        assert_eq!(CommandFate::from_u8(7), None);
        assert_eq!(DeviceKind::from_u8(4).name(), "recorder");
        assert_eq!(DeviceKind::from_u8(5), DeviceKind::Unknown);
        assert_eq!(LinkState::from_u8(4), LinkState::Disconnected);
        assert_eq!(LinkState::from_u8(200).name(), "starting");
        assert_eq!(ThreadState::from_u8(3).name(), "failed");
        assert_eq!(ThreadState::from_u8(4), ThreadState::Starting);
    }
}
