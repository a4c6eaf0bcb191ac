//! The filter's typed configuration: the daemon embeds it as the `[fusion]` section, the
//! offline runner reads it from `--config FILE` (same keys, without the section header).
//!
//! Every field has a default (listed in the field docs; `FusionConfig::default()` is the
//! single place they are set). Units are in the key names. Unknown keys are errors.
//! [`FusionConfig::validate`] is pure and returns every problem with its key path.
//!
//! Noise defaults are the paper's Table 2 (Allan analysis of a Hi226 at 200 Hz, Kalibr /
//! imu_utils continuous-time convention: white noise in unit/√Hz, bias random walk in
//! unit/s/√Hz). Wheel geometry defaults are the simulator's robot.

use std::fmt;
use std::str::FromStr;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Which sensors the filter uses (the paper's comparison set).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default, Hash)]
pub enum Mode {
    /// Visual poses only, constant-velocity motion model (IMU samples only tick time).
    #[serde(rename = "vo")]
    Vo,
    /// Visual poses with wheel odometry driving the prediction: the paper's "RTABMAP"
    /// baseline (RTAB-Map with wheel odometry as motion guess). No IMU.
    #[serde(rename = "vo+wheel")]
    VoWheel,
    /// IMU mechanization + visual updates (no wheels).
    #[serde(rename = "vo+imu")]
    VoImu,
    /// IMU mechanization + wheel odometry and non-holonomic updates + visual updates.
    #[default]
    #[serde(rename = "viwo")]
    Viwo,
}

impl Mode {
    /// Whether the IMU drives the prediction.
    pub fn uses_imu(self) -> bool {
        matches!(self, Mode::VoImu | Mode::Viwo)
    }
    /// Whether wheel odometry is fused as measurement updates (with NHC, ZUPT, slip
    /// detection and the wheel calibration states).
    pub fn wheel_updates(self) -> bool {
        self == Mode::Viwo
    }
    /// Whether wheel odometry is the motion input of the prediction.
    pub fn wheel_input(self) -> bool {
        self == Mode::VoWheel
    }
    /// The name used in config files and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Vo => "vo",
            Mode::VoWheel => "vo+wheel",
            Mode::VoImu => "vo+imu",
            Mode::Viwo => "viwo",
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A mode name that is none of `vo`, `vo+wheel`, `vo+imu`, `viwo`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown fusion mode {0:?}: expected vo, vo+wheel, vo+imu or viwo")]
pub struct UnknownMode(pub String);

impl FromStr for Mode {
    type Err = UnknownMode;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "vo" => Ok(Mode::Vo),
            "vo+wheel" | "vo-wheel" | "rtabmap" => Ok(Mode::VoWheel),
            "vo+imu" | "vo-imu" | "vio" => Ok(Mode::VoImu),
            "viwo" | "vo+imu+wheel" => Ok(Mode::Viwo),
            other => Err(UnknownMode(other.to_string())),
        }
    }
}

/// How visual poses are used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum VisualMode {
    /// Poses are absolute (SLAM, map frame, gravity aligned): full pose updates. The first
    /// pose anchors the filter's position and yaw to the map.
    #[default]
    Absolute,
    /// Poses are visual odometry in its own drifting frame: consecutive poses give
    /// relative-motion updates (stochastic cloning of the pose at the previous frame).
    Relative,
}

/// The whole `[fusion]` section.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Sensor set (default `"viwo"`).
    pub mode: Mode,
    /// Standard gravity, m/s² (default 9.80665).
    pub gravity_m_s2: f64,
    /// Length of the state/IMU history kept for late measurements, s (default 1.0).
    /// Measurements older than this (relative to the newest IMU sample) are rejected.
    pub history_s: f64,
    /// Measurements stamped more than this after the newest IMU sample are rejected as
    /// "future"; up to this they wait for the IMU, s (default 0.5).
    pub max_future_s: f64,
    /// IMU noise and sanity limits.
    pub imu: ImuConfig,
    /// Initialization from a stationary period.
    pub init: InitConfig,
    /// Wheel odometry geometry and noise.
    pub wheel: WheelConfig,
    /// Wheel-slip detection.
    pub slip: SlipConfig,
    /// Zero-velocity updates at standstill.
    pub zupt: ZuptConfig,
    /// Visual pose measurements.
    pub visual: VisualConfig,
    /// χ² (Mahalanobis) gates per measurement type.
    pub gating: GatingConfig,
    /// Online calibration states.
    pub calibration: CalibrationConfig,
    /// Motion models of the modes without IMU.
    pub kinematic: KinematicConfig,
    /// 2D (planar) mode.
    pub planar: PlanarConfig,
    /// Sensor extrinsics (the static part of the TF table).
    pub extrinsics: ExtrinsicsConfig,
}

impl Default for FusionConfig {
    fn default() -> Self {
        FusionConfig {
            mode: Mode::Viwo,
            gravity_m_s2: 9.80665,
            history_s: 1.0,
            max_future_s: 0.5,
            imu: ImuConfig::default(),
            init: InitConfig::default(),
            wheel: WheelConfig::default(),
            slip: SlipConfig::default(),
            zupt: ZuptConfig::default(),
            visual: VisualConfig::default(),
            gating: GatingConfig::default(),
            calibration: CalibrationConfig::default(),
            kinematic: KinematicConfig::default(),
            planar: PlanarConfig::default(),
            extrinsics: ExtrinsicsConfig::default(),
        }
    }
}

/// `[fusion.imu]`: continuous-time noise densities and sanity limits.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuConfig {
    /// Gyro white noise σg, rad/s/√Hz (default 0.00109, Table 2).
    pub gyro_noise_rad_s_sqrt_hz: f64,
    /// Accelerometer white noise σa, m/s²/√Hz (default 0.0234, Table 2).
    pub accel_noise_m_s2_sqrt_hz: f64,
    /// Gyro bias random walk σbg, rad/s²/√Hz (default 8.59e-6, Table 2).
    pub gyro_bias_rw_rad_s2_sqrt_hz: f64,
    /// Accelerometer bias random walk σba, m/s³/√Hz (default 6.97e-4, Table 2).
    pub accel_bias_rw_m_s3_sqrt_hz: f64,
    /// Samples with |ω| above this are rejected as invalid, rad/s (default 35: the
    /// Hi226's ±2000 °/s range).
    pub max_gyro_rad_s: f64,
    /// Samples with |a| above this are rejected as invalid, m/s² (default 160: ±16 g).
    pub max_accel_m_s2: f64,
    /// Highest IMU rate the history is sized for, Hz (default 400).
    pub max_rate_hz: f64,
    /// A gap between IMU samples longer than this re-initializes the filter, s
    /// (default 1.0): integrating blind for longer is not an estimate any more.
    pub reinit_gap_s: f64,
}

impl Default for ImuConfig {
    fn default() -> Self {
        ImuConfig {
            gyro_noise_rad_s_sqrt_hz: 0.00109,
            accel_noise_m_s2_sqrt_hz: 0.0234,
            gyro_bias_rw_rad_s2_sqrt_hz: 8.59e-6,
            accel_bias_rw_m_s3_sqrt_hz: 6.97e-4,
            max_gyro_rad_s: 35.0,
            max_accel_m_s2: 160.0,
            max_rate_hz: 400.0,
            reinit_gap_s: 1.0,
        }
    }
}

/// `[fusion.init]`: initialization from a stationary period.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitConfig {
    /// Length of the stationary window, s (default 1.0).
    pub window_s: f64,
    /// Max. per-axis std of the gyro in the window, rad/s (default 0.05; a MAV idling on
    /// the ground vibrates at ~0.03).
    pub gyro_std_max_rad_s: f64,
    /// Max. per-axis std of the accelerometer in the window, m/s² (default 0.6).
    pub accel_std_max_m_s2: f64,
    /// Max. |mean gyro| in the window (bias included), rad/s (default 0.2).
    pub gyro_mean_max_rad_s: f64,
    /// Initialize anyway (larger uncertainty, no bias estimate) after this long, s
    /// (default 5.0).
    pub timeout_s: f64,
    /// Initial position σ, m (default 0.001: the origin is defined by the start).
    pub position_sigma_m: f64,
    /// Initial roll/pitch σ before the gravity update, deg (default 2.0).
    pub tilt_sigma_deg: f64,
    /// Initial yaw σ, deg (default 0.1: yaw 0 defines the odom frame).
    pub yaw_sigma_deg: f64,
    /// Initial velocity σ at a stationary start, m/s (default 0.01).
    pub velocity_sigma_m_s: f64,
    /// Prior σ of the gyro bias, rad/s (default 0.02).
    pub gyro_bias_sigma_rad_s: f64,
    /// Prior σ of the accelerometer bias, m/s² (default 0.2).
    pub accel_bias_sigma_m_s2: f64,
    /// Initialize in motion (mode `viwo`, default true): when the wheels turn, the filter
    /// does not wait for a standstill or the timeout. Roll and pitch come from the
    /// accelerometer averaged over `moving_window_s` with the motion's own acceleration
    /// (forward: the wheel speed's slope; lateral: wheel speed × gyro yaw rate) taken
    /// out, the velocity from the wheel speed; position and yaw start at 0 (the odom
    /// frame), to be anchored by the first visual pose.
    pub moving: bool,
    /// Window of the in-motion initialization, s (default 0.5).
    pub moving_window_s: f64,
    /// Max. rotation rate in that window, rad/s (default 1.0: the lateral and the lever
    /// arm's centripetal acceleration are compensated, the angular acceleration's is
    /// not).
    pub moving_gyro_max_rad_s: f64,
    /// Max. per-axis std of the motion-compensated accelerometer in the window, m/s²
    /// (default 1.0: vibration; more means motion the wheels do not explain).
    pub moving_accel_std_max_m_s2: f64,
    /// Initial velocity σ when initialized in motion, m/s, plus 10 % of the speed
    /// (default 0.05: the encoders' speed, with slip).
    pub moving_velocity_sigma_m_s: f64,
}

impl Default for InitConfig {
    fn default() -> Self {
        InitConfig {
            window_s: 1.0,
            gyro_std_max_rad_s: 0.05,
            accel_std_max_m_s2: 0.6,
            gyro_mean_max_rad_s: 0.2,
            timeout_s: 5.0,
            position_sigma_m: 0.001,
            tilt_sigma_deg: 2.0,
            yaw_sigma_deg: 0.1,
            velocity_sigma_m_s: 0.01,
            gyro_bias_sigma_rad_s: 0.02,
            accel_bias_sigma_m_s2: 0.2,
            moving: true,
            moving_window_s: 0.5,
            moving_gyro_max_rad_s: 1.0,
            moving_accel_std_max_m_s2: 1.0,
            moving_velocity_sigma_m_s: 0.05,
        }
    }
}

/// `[fusion.wheel]`: encoder geometry and the wheel/NHC measurement noise.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct WheelConfig {
    /// Nominal wheel radius, m (default 0.0625).
    pub wheel_radius_m: f64,
    /// Track width (left-right wheel distance), m (default 0.40, the geometric one; a
    /// skid-steer base turns as if it were ~1.5× wider: enable
    /// `calibration.track_width` or put the effective value here).
    pub track_width_m: f64,
    /// Encoder ticks per wheel revolution after gearing (default 4096).
    pub ticks_per_rev: u32,
    /// Forward-speed noise σ, m/s (default 0.05; with `speed_noise_rel` it covers a
    /// 0.7 % longitudinal slip correlated over 2 s, by the same argument as for the yaw
    /// rate: 0.0028 m/s · √(2·2 s·100 Hz) ≈ 0.057 m/s at 0.4 m/s).
    pub speed_noise_m_s: f64,
    /// Forward-speed noise proportional to |v| (default 0.02).
    pub speed_noise_rel: f64,
    /// Yaw-rate noise σ, rad/s (default 0.05).
    pub yaw_rate_noise_rad_s: f64,
    /// Yaw-rate noise proportional to |ω| (default 1.0). A skid-steer base slips when it
    /// turns, by a few percent that stay for seconds: a slip of σc correlated over τ looks,
    /// sample by sample at rate f, like white noise of σc·√(2τf) — 5 %, 2 s, 100 Hz → 100 %.
    /// So one turn tells the track width to ~5 %, not to 0.3 % as 10 % white noise would
    /// claim.
    pub yaw_rate_noise_rel: f64,
    /// Non-holonomic lateral body-velocity σ (≈ 0), m/s (default 0.05).
    pub lateral_noise_m_s: f64,
    /// Non-holonomic vertical body-velocity σ (≈ 0), m/s (default 0.05).
    pub vertical_noise_m_s: f64,
    /// Encoder intervals longer than this are not used (lost samples), s (default 0.2).
    pub max_interval_s: f64,
    /// Non-holonomic pseudo-measurements on (default true).
    pub nhc: bool,
}

impl Default for WheelConfig {
    fn default() -> Self {
        WheelConfig {
            wheel_radius_m: 0.0625,
            track_width_m: 0.40,
            ticks_per_rev: 4096,
            speed_noise_m_s: 0.05,
            speed_noise_rel: 0.02,
            yaw_rate_noise_rad_s: 0.05,
            yaw_rate_noise_rel: 1.0,
            lateral_noise_m_s: 0.05,
            vertical_noise_m_s: 0.05,
            max_interval_s: 0.2,
            nhc: true,
        }
    }
}

/// `[fusion.slip]`: wheel-slip detection from the wheel innovations.
///
/// The detector low-pass filters the wheel forward-speed and yaw-rate innovations
/// against the state that IMU and vision keep, each normalized by its predicted σ
/// (signed, so a persistent disagreement adds up while noise averages out). It uses its
/// own per-sample noise: the fusion noise `wheel.speed_noise_m_s` is inflated to cover
/// slow, correlated slip, and with it a sudden slip would pass the gate and drag the
/// velocity along within ~0.2 s, before any window notices. So with detection on, the
/// wheel gate (`gating.wheel`) tests the detector's NIS, not the fusion one. (Holding
/// samples back while the filtered disagreement is merely high was tried and rejected:
/// when the IMU-propagated velocity itself drifts, withholding the wheels lets it drift
/// further — a feedback loop into a false slip.) Above
/// `threshold_sigma` the wheels are slipping: their variance is multiplied by
/// `deweight_factor` until the disagreement falls below `release_sigma` (and at least
/// `min_hold_s` has passed).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlipConfig {
    /// Detection on (default true).
    pub enabled: bool,
    /// Detector forward-speed σ, m/s (default 0.01).
    pub speed_sigma_m_s: f64,
    /// … plus this fraction of |v| (default 0.02: a 30 % slip at 0.4 m/s is ~5σ).
    pub speed_sigma_rel: f64,
    /// Detector yaw-rate σ, rad/s (default 0.05).
    pub yaw_rate_sigma_rad_s: f64,
    /// … plus this fraction of |ω| (default 0.3: skid-steer turns slip by design).
    pub yaw_rate_sigma_rel: f64,
    /// Time constant of the low-pass, s (default 0.1: at 100 Hz white noise leaves it a
    /// σ of 0.22, a 30 % slip at 0.4 m/s drives it to ~4).
    pub window_s: f64,
    /// Slip starts when the filtered normalized disagreement exceeds this, σ (default 2.0).
    pub threshold_sigma: f64,
    /// Slip ends below this, σ (default 1.0).
    pub release_sigma: f64,
    /// A slip lasts at least this long, s (default 0.5).
    pub min_hold_s: f64,
    /// Wheel variance multiplier while slipping (default 400, i.e. σ × 20).
    pub deweight_factor: f64,
}

impl Default for SlipConfig {
    fn default() -> Self {
        SlipConfig {
            enabled: true,
            speed_sigma_m_s: 0.01,
            speed_sigma_rel: 0.02,
            yaw_rate_sigma_rad_s: 0.05,
            yaw_rate_sigma_rel: 0.3,
            window_s: 0.1,
            threshold_sigma: 2.0,
            release_sigma: 1.0,
            min_hold_s: 0.5,
            deweight_factor: 400.0,
        }
    }
}

/// `[fusion.zupt]`: zero-velocity (and zero-angular-rate) updates when the wheels and the
/// IMU both show standstill.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZuptConfig {
    /// On (default true). Needs wheels (mode `viwo`): an IMU alone cannot tell standing
    /// from cruising.
    pub enabled: bool,
    /// Velocity σ at standstill, m/s (default 0.005).
    pub velocity_noise_m_s: f64,
    /// Max. |ω − b_g| over the window to count as standstill, rad/s (default 0.03).
    pub gyro_max_rad_s: f64,
    /// Window over which wheels and IMU must be still, s (default 0.2).
    pub window_s: f64,
}

impl Default for ZuptConfig {
    fn default() -> Self {
        ZuptConfig {
            enabled: true,
            velocity_noise_m_s: 0.005,
            gyro_max_rad_s: 0.03,
            window_s: 0.2,
        }
    }
}

/// `[fusion.visual]`: visual pose measurements.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisualConfig {
    /// `"absolute"` (SLAM poses, default) or `"relative"` (VO deltas).
    pub mode: VisualMode,
    /// Position σ per axis when the source gives no covariance, m (default 0.03).
    pub position_sigma_m: f64,
    /// Rotation σ per axis when the source gives no covariance, deg (default 1.0).
    pub rotation_sigma_deg: f64,
    /// Relative mode: translation σ per delta, m (default 0.003).
    pub delta_position_sigma_m: f64,
    /// Relative mode: translation σ proportional to the delta's length (default 0.02).
    pub delta_position_sigma_rel: f64,
    /// Relative mode: rotation σ per delta, deg (default 0.2).
    pub delta_rotation_sigma_deg: f64,
    /// Relative mode: rotation σ proportional to the delta's angle (default 0.02).
    pub delta_rotation_sigma_rel: f64,
    /// Relative mode: frames further apart than this start a new chain, s (default 0.3).
    pub max_delta_gap_s: f64,
    /// Absolute mode: the anchoring (first) pose is used with its σ times this
    /// (default 2.0), so a first frame that is an outlier is pulled back by the next ones.
    pub anchor_inflation: f64,
    /// Absolute mode, with the IMU in the filter: how far the map's roll and pitch may be
    /// off gravity after an initialization without a standstill (in motion, timeout),
    /// deg (default 0.5; 0 = the map is level). The SLAM's first keyframe takes the filter's tilt, which an
    /// initialization in motion knows less well than a standstill does; this σ, added
    /// about the world's horizontal axes to every visual pose, leaves the tilt to the
    /// accelerometer. Without it the poses held the wrong tilt, and the accelerometer's
    /// gravity error went into the bias estimate, where it turned with the robot (the
    /// generalization suite's seed 19: horizontal bias 0.2 m/s² off after a turn in
    /// place, the heading 2° off, 137 of 477 visual poses gated, 8 % of frames lost).
    pub map_tilt_sigma_deg: f64,
    /// Absolute mode: after this many consecutive gated poses the filter re-anchors to
    /// the map (default 5; 0 = never). Single-frame outliers are independent, so several
    /// in a row mean the filter (or the frame it anchored on) is wrong, not the poses. A
    /// re-anchor moves the odometry (a step in `odom_combined`), so it comes after
    /// `refusing_after_rejections`, which lets the SLAM move map→odom first (REP-105).
    pub reanchor_after_rejections: u32,
    /// Absolute mode: after this many consecutive gated poses the output says the filter
    /// is refusing the camera (`Output::refusing_visual`, the bus odometry's
    /// `REFUSING_VISUAL` flag), and the SLAM re-sets map→odom from its next tracked pose,
    /// so that the poses agree with the odometry again without a step in it (default 2;
    /// 0 = never). At the first return of the default loop, three poses gated in the
    /// minute of the first loop closures came with a 27.9 mm step in `odom_combined`
    /// (a 10-minute soak of `viwod --sim`) when the filter re-anchored after three.
    pub refusing_after_rejections: u32,
    /// Relative mode: after this many consecutive gated deltas the chain restarts at the
    /// next frame (default 3).
    pub restart_chain_after_rejections: u32,
}

impl Default for VisualConfig {
    fn default() -> Self {
        VisualConfig {
            mode: VisualMode::Absolute,
            position_sigma_m: 0.03,
            rotation_sigma_deg: 1.0,
            delta_position_sigma_m: 0.003,
            delta_position_sigma_rel: 0.02,
            delta_rotation_sigma_deg: 0.2,
            delta_rotation_sigma_rel: 0.02,
            max_delta_gap_s: 0.3,
            anchor_inflation: 2.0,
            map_tilt_sigma_deg: 0.5,
            reanchor_after_rejections: 5,
            refusing_after_rejections: 2,
            restart_chain_after_rejections: 3,
        }
    }
}

/// `[fusion.gating]`: the χ² gate of each measurement type as a confidence level (the gate
/// is the χ² quantile for the type's dimension). 1.0 turns a gate off.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct GatingConfig {
    /// Master switch (default true).
    pub enabled: bool,
    /// Visual pose, 6 dof (default 0.999).
    pub visual_pose: f64,
    /// Visual delta, 6 dof (default 0.999).
    pub visual_delta: f64,
    /// Wheel forward speed + yaw rate, 2 dof (default 0.999).
    pub wheel: f64,
    /// Non-holonomic constraint, 2 dof (default 0.9999).
    pub nhc: f64,
    /// Zero-velocity update, 3 dof (default 0.9999).
    pub zupt: f64,
}

impl Default for GatingConfig {
    fn default() -> Self {
        GatingConfig {
            enabled: true,
            visual_pose: 0.999,
            visual_delta: 0.999,
            wheel: 0.999,
            nhc: 0.9999,
            zupt: 0.9999,
        }
    }
}

/// `[fusion.calibration]`: optional augmented states (Lee et al., IROS 2020). Their
/// estimates and σ are on the health report.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Estimate left/right wheel radius scales (default true; mode `viwo` only).
    pub wheel_radius_scales: bool,
    /// Estimate the effective track width (default true; mode `viwo` only).
    pub track_width: bool,
    /// Estimate the camera–IMU time offset (default false).
    pub time_offset: bool,
    /// Prior σ of the radius scales (default 0.02).
    pub radius_scale_sigma: f64,
    /// Prior σ of the track width, m (default 0.3: the effective track of a skid-steer
    /// base can be 1.5–2× the geometric one).
    pub track_width_sigma_m: f64,
    /// Camera–IMU time offset: true image time = stamp + offset, s (default 0.0).
    pub time_offset_s: f64,
    /// Prior σ of the time offset, s (default 0.02).
    pub time_offset_sigma_s: f64,
    /// Random walk of the radius scales, 1/√s (default 1e-4: tyre wear, load).
    pub radius_scale_rw_per_sqrt_s: f64,
    /// Random walk of the track width, m/√s (default 0.003: floor-dependent).
    pub track_width_rw_m_per_sqrt_s: f64,
    /// Random walk of the time offset, s/√s (default 1e-5).
    pub time_offset_rw_s_per_sqrt_s: f64,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            wheel_radius_scales: true,
            track_width: true,
            time_offset: false,
            radius_scale_sigma: 0.02,
            track_width_sigma_m: 0.3,
            time_offset_s: 0.0,
            time_offset_sigma_s: 0.02,
            radius_scale_rw_per_sqrt_s: 1e-4,
            track_width_rw_m_per_sqrt_s: 0.003,
            time_offset_rw_s_per_sqrt_s: 1e-5,
        }
    }
}

/// `[fusion.kinematic]`: process noise of the modes without IMU.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct KinematicConfig {
    /// `vo`: random acceleration of the constant-velocity model, m/s²/√Hz (default 1.0).
    pub cv_accel_noise_m_s2_sqrt_hz: f64,
    /// `vo`: random angular rate, rad/s/√Hz (default 0.3).
    pub cv_angular_noise_rad_s_sqrt_hz: f64,
    /// `vo+wheel`: wheel speed input noise, m/s/√Hz (default 0.01).
    pub wheel_speed_noise_m_s_sqrt_hz: f64,
    /// `vo+wheel`: wheel yaw-rate input noise, rad/s/√Hz (default 0.01).
    pub wheel_yaw_rate_noise_rad_s_sqrt_hz: f64,
    /// `vo+wheel`: roll/pitch random walk, rad/√s (default 0.001).
    pub tilt_noise_rad_sqrt_s: f64,
}

impl Default for KinematicConfig {
    fn default() -> Self {
        KinematicConfig {
            cv_accel_noise_m_s2_sqrt_hz: 1.0,
            cv_angular_noise_rad_s_sqrt_hz: 0.3,
            wheel_speed_noise_m_s_sqrt_hz: 0.01,
            wheel_yaw_rate_noise_rad_s_sqrt_hz: 0.01,
            tilt_noise_rad_sqrt_s: 0.001,
        }
    }
}

/// `[fusion.planar]`: 2D mode for a robot on a level floor: pseudo-measurements keep
/// base_link at its initial height, level, with no vertical speed; outputs are flattened.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlanarConfig {
    /// On (default false).
    pub enabled: bool,
    /// Height σ, m (default 0.01).
    pub z_sigma_m: f64,
    /// Roll/pitch σ of base_link, deg (default 0.5).
    pub tilt_sigma_deg: f64,
    /// Vertical speed σ, m/s (default 0.02).
    pub vertical_speed_sigma_m_s: f64,
    /// Rate of the pseudo-measurements, Hz (default 20).
    pub rate_hz: f64,
}

impl Default for PlanarConfig {
    fn default() -> Self {
        PlanarConfig {
            enabled: false,
            z_sigma_m: 0.01,
            tilt_sigma_deg: 0.5,
            vertical_speed_sigma_m_s: 0.02,
            rate_hz: 20.0,
        }
    }
}

/// `[fusion.extrinsics]`: static transforms of the TF table.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExtrinsicsConfig {
    /// Pose of the IMU frame in base_link (default: translation [0.05, 0, 0.12], no
    /// rotation: the simulator's mount).
    pub base_imu: Extrinsic,
    /// Pose of the frame the visual poses refer to (camera) in base_link (default
    /// identity: the visual source reports base_link poses).
    pub base_cam: Extrinsic,
}

impl Default for ExtrinsicsConfig {
    fn default() -> Self {
        ExtrinsicsConfig {
            base_imu: Extrinsic {
                translation_m: [0.05, 0.0, 0.12],
                rpy_deg: [0.0; 3],
                quaternion_xyzw: None,
            },
            base_cam: Extrinsic::default(),
        }
    }
}

impl ExtrinsicsConfig {
    /// The extrinsics from the daemon's TF table: `T_base_link_imu` and
    /// `T_base_link_camera` (static edges; `imu_frame` is usually `imu_link`,
    /// `camera_frame` the frame the visual poses refer to, e.g. `base_link` when SLAM
    /// reports base_link poses or `camera_color_optical_frame`).
    pub fn from_tf(
        tf: &viwo_core::TfTree,
        imu_frame: &str,
        camera_frame: &str,
    ) -> Result<ExtrinsicsConfig, viwo_core::TfError> {
        use viwo_core::tf::frames::BASE_LINK;
        let get = |child: &str| -> Result<Extrinsic, viwo_core::TfError> {
            let t = tf.lookup_latest(BASE_LINK, child)?.transform;
            Ok(Extrinsic::new(t.translation.vector.into(), t.rotation))
        };
        Ok(ExtrinsicsConfig {
            base_imu: get(imu_frame)?,
            base_cam: get(camera_frame)?,
        })
    }
}

/// One rigid transform: translation plus either roll/pitch/yaw or a quaternion.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Extrinsic {
    /// Translation, m (default [0, 0, 0]).
    pub translation_m: [f64; 3],
    /// Roll, pitch, yaw, deg, applied as R = Rz(yaw)·Ry(pitch)·Rx(roll) (default zeros).
    pub rpy_deg: [f64; 3],
    /// Rotation as a Hamilton quaternion x, y, z, w (normalized); excludes `rpy_deg`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quaternion_xyzw: Option<[f64; 4]>,
}

impl Extrinsic {
    /// An extrinsic from a translation and a rotation.
    pub fn new(translation_m: [f64; 3], rotation: UnitQuaternion<f64>) -> Self {
        let q = rotation.quaternion();
        Extrinsic {
            translation_m,
            rpy_deg: [0.0; 3],
            quaternion_xyzw: Some([q.i, q.j, q.k, q.w]),
        }
    }

    /// The rotation (quaternion if given, else roll/pitch/yaw).
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        match self.quaternion_xyzw {
            Some([x, y, z, w]) => UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
            None => {
                let [r, p, y] = self.rpy_deg.map(f64::to_radians);
                UnitQuaternion::from_euler_angles(r, p, y)
            }
        }
    }

    /// The transform as an isometry (child frame pose in the parent frame).
    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(Vector3::from(self.translation_m)),
            self.rotation(),
        )
    }
}

pub use viwo_core::config::ConfigProblem;

impl FusionConfig {
    /// Every semantic problem (ranges, contradictions) with its key path. Pure.
    pub fn validate(&self) -> Vec<ConfigProblem> {
        let mut out = Vec::new();
        let mut bad = |key: &str, message: String| out.push(ConfigProblem::new(key, message));
        let positive = [
            ("gravity_m_s2", self.gravity_m_s2),
            ("history_s", self.history_s),
            ("imu.max_gyro_rad_s", self.imu.max_gyro_rad_s),
            ("imu.max_accel_m_s2", self.imu.max_accel_m_s2),
            ("imu.max_rate_hz", self.imu.max_rate_hz),
            ("imu.reinit_gap_s", self.imu.reinit_gap_s),
            ("init.window_s", self.init.window_s),
            ("init.gyro_std_max_rad_s", self.init.gyro_std_max_rad_s),
            ("init.accel_std_max_m_s2", self.init.accel_std_max_m_s2),
            ("init.gyro_mean_max_rad_s", self.init.gyro_mean_max_rad_s),
            ("init.timeout_s", self.init.timeout_s),
            ("init.position_sigma_m", self.init.position_sigma_m),
            ("init.tilt_sigma_deg", self.init.tilt_sigma_deg),
            ("init.yaw_sigma_deg", self.init.yaw_sigma_deg),
            ("init.velocity_sigma_m_s", self.init.velocity_sigma_m_s),
            (
                "init.gyro_bias_sigma_rad_s",
                self.init.gyro_bias_sigma_rad_s,
            ),
            (
                "init.accel_bias_sigma_m_s2",
                self.init.accel_bias_sigma_m_s2,
            ),
            ("init.moving_window_s", self.init.moving_window_s),
            (
                "init.moving_gyro_max_rad_s",
                self.init.moving_gyro_max_rad_s,
            ),
            (
                "init.moving_accel_std_max_m_s2",
                self.init.moving_accel_std_max_m_s2,
            ),
            (
                "init.moving_velocity_sigma_m_s",
                self.init.moving_velocity_sigma_m_s,
            ),
            ("wheel.wheel_radius_m", self.wheel.wheel_radius_m),
            ("wheel.track_width_m", self.wheel.track_width_m),
            ("wheel.speed_noise_m_s", self.wheel.speed_noise_m_s),
            (
                "wheel.yaw_rate_noise_rad_s",
                self.wheel.yaw_rate_noise_rad_s,
            ),
            ("wheel.lateral_noise_m_s", self.wheel.lateral_noise_m_s),
            ("wheel.vertical_noise_m_s", self.wheel.vertical_noise_m_s),
            ("wheel.max_interval_s", self.wheel.max_interval_s),
            ("slip.window_s", self.slip.window_s),
            ("slip.speed_sigma_m_s", self.slip.speed_sigma_m_s),
            ("slip.yaw_rate_sigma_rad_s", self.slip.yaw_rate_sigma_rad_s),
            ("slip.threshold_sigma", self.slip.threshold_sigma),
            ("slip.release_sigma", self.slip.release_sigma),
            ("slip.deweight_factor", self.slip.deweight_factor),
            ("zupt.velocity_noise_m_s", self.zupt.velocity_noise_m_s),
            ("zupt.gyro_max_rad_s", self.zupt.gyro_max_rad_s),
            ("zupt.window_s", self.zupt.window_s),
            ("visual.position_sigma_m", self.visual.position_sigma_m),
            ("visual.rotation_sigma_deg", self.visual.rotation_sigma_deg),
            (
                "visual.delta_position_sigma_m",
                self.visual.delta_position_sigma_m,
            ),
            (
                "visual.delta_rotation_sigma_deg",
                self.visual.delta_rotation_sigma_deg,
            ),
            ("visual.max_delta_gap_s", self.visual.max_delta_gap_s),
            ("visual.anchor_inflation", self.visual.anchor_inflation),
            (
                "calibration.radius_scale_sigma",
                self.calibration.radius_scale_sigma,
            ),
            (
                "calibration.track_width_sigma_m",
                self.calibration.track_width_sigma_m,
            ),
            (
                "calibration.time_offset_sigma_s",
                self.calibration.time_offset_sigma_s,
            ),
            (
                "kinematic.cv_accel_noise_m_s2_sqrt_hz",
                self.kinematic.cv_accel_noise_m_s2_sqrt_hz,
            ),
            (
                "kinematic.cv_angular_noise_rad_s_sqrt_hz",
                self.kinematic.cv_angular_noise_rad_s_sqrt_hz,
            ),
            (
                "kinematic.wheel_speed_noise_m_s_sqrt_hz",
                self.kinematic.wheel_speed_noise_m_s_sqrt_hz,
            ),
            (
                "kinematic.wheel_yaw_rate_noise_rad_s_sqrt_hz",
                self.kinematic.wheel_yaw_rate_noise_rad_s_sqrt_hz,
            ),
            ("planar.z_sigma_m", self.planar.z_sigma_m),
            ("planar.tilt_sigma_deg", self.planar.tilt_sigma_deg),
            (
                "planar.vertical_speed_sigma_m_s",
                self.planar.vertical_speed_sigma_m_s,
            ),
            ("planar.rate_hz", self.planar.rate_hz),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                bad(key, format!("must be a finite number > 0, got {v}"));
            }
        }
        let non_negative = [
            ("max_future_s", self.max_future_s),
            (
                "imu.gyro_noise_rad_s_sqrt_hz",
                self.imu.gyro_noise_rad_s_sqrt_hz,
            ),
            (
                "imu.accel_noise_m_s2_sqrt_hz",
                self.imu.accel_noise_m_s2_sqrt_hz,
            ),
            (
                "imu.gyro_bias_rw_rad_s2_sqrt_hz",
                self.imu.gyro_bias_rw_rad_s2_sqrt_hz,
            ),
            (
                "imu.accel_bias_rw_m_s3_sqrt_hz",
                self.imu.accel_bias_rw_m_s3_sqrt_hz,
            ),
            ("wheel.speed_noise_rel", self.wheel.speed_noise_rel),
            ("wheel.yaw_rate_noise_rel", self.wheel.yaw_rate_noise_rel),
            ("slip.min_hold_s", self.slip.min_hold_s),
            ("visual.map_tilt_sigma_deg", self.visual.map_tilt_sigma_deg),
            ("slip.speed_sigma_rel", self.slip.speed_sigma_rel),
            ("slip.yaw_rate_sigma_rel", self.slip.yaw_rate_sigma_rel),
            (
                "visual.delta_position_sigma_rel",
                self.visual.delta_position_sigma_rel,
            ),
            (
                "visual.delta_rotation_sigma_rel",
                self.visual.delta_rotation_sigma_rel,
            ),
            (
                "calibration.radius_scale_rw_per_sqrt_s",
                self.calibration.radius_scale_rw_per_sqrt_s,
            ),
            (
                "calibration.track_width_rw_m_per_sqrt_s",
                self.calibration.track_width_rw_m_per_sqrt_s,
            ),
            (
                "calibration.time_offset_rw_s_per_sqrt_s",
                self.calibration.time_offset_rw_s_per_sqrt_s,
            ),
            (
                "kinematic.tilt_noise_rad_sqrt_s",
                self.kinematic.tilt_noise_rad_sqrt_s,
            ),
        ];
        for (key, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                bad(key, format!("must be a finite number >= 0, got {v}"));
            }
        }
        if self.mode.uses_imu() {
            // A zero IMU noise makes the covariance singular: the filter would ignore
            // every other sensor.
            if self.imu.gyro_noise_rad_s_sqrt_hz <= 0.0 {
                bad(
                    "imu.gyro_noise_rad_s_sqrt_hz",
                    "must be > 0 in IMU modes".into(),
                );
            }
            if self.imu.accel_noise_m_s2_sqrt_hz <= 0.0 {
                bad(
                    "imu.accel_noise_m_s2_sqrt_hz",
                    "must be > 0 in IMU modes".into(),
                );
            }
        }
        if self.wheel.ticks_per_rev == 0 {
            bad("wheel.ticks_per_rev", "must be > 0".into());
        }
        if self.slip.release_sigma > self.slip.threshold_sigma {
            bad(
                "slip.release_sigma",
                format!(
                    "must not exceed slip.threshold_sigma ({}), got {}",
                    self.slip.threshold_sigma, self.slip.release_sigma
                ),
            );
        }
        if self.history_s.is_finite() && self.history_s > 10.0 {
            bad(
                "history_s",
                format!(
                    "at most 10 s (memory grows with it), got {}",
                    self.history_s
                ),
            );
        }
        if !self.calibration.time_offset_s.is_finite() || self.calibration.time_offset_s.abs() > 1.0
        {
            bad(
                "calibration.time_offset_s",
                format!(
                    "must be finite and within ±1 s, got {}",
                    self.calibration.time_offset_s
                ),
            );
        }
        for (key, p) in [
            ("gating.visual_pose", self.gating.visual_pose),
            ("gating.visual_delta", self.gating.visual_delta),
            ("gating.wheel", self.gating.wheel),
            ("gating.nhc", self.gating.nhc),
            ("gating.zupt", self.gating.zupt),
        ] {
            if !(p.is_finite() && p > 0.5 && p <= 1.0) {
                bad(
                    key,
                    format!("a confidence level in (0.5, 1] (1 = no gate), got {p}"),
                );
            }
        }
        for (key, e) in [
            ("extrinsics.base_imu", &self.extrinsics.base_imu),
            ("extrinsics.base_cam", &self.extrinsics.base_cam),
        ] {
            if e.translation_m.iter().any(|v| !v.is_finite()) {
                bad(&format!("{key}.translation_m"), "must be finite".into());
            }
            if e.rpy_deg.iter().any(|v| !v.is_finite()) {
                bad(&format!("{key}.rpy_deg"), "must be finite".into());
            }
            if let Some(q) = e.quaternion_xyzw {
                let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                if !(n.is_finite() && (n - 1.0).abs() < 1e-3) {
                    bad(
                        &format!("{key}.quaternion_xyzw"),
                        format!("must be a unit quaternion x, y, z, w; its norm is {n}"),
                    );
                }
                if e.rpy_deg != [0.0; 3] {
                    bad(
                        &format!("{key}.rpy_deg"),
                        "give either rpy_deg or quaternion_xyzw, not both".into(),
                    );
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_match_the_paper() {
        let c = FusionConfig::default();
        assert!(c.validate().is_empty(), "{:?}", c.validate());
        assert_eq!(c.imu.gyro_noise_rad_s_sqrt_hz, 0.00109);
        assert_eq!(c.imu.accel_noise_m_s2_sqrt_hz, 0.0234);
        assert_eq!(c.imu.gyro_bias_rw_rad_s2_sqrt_hz, 8.59e-6);
        assert_eq!(c.imu.accel_bias_rw_m_s3_sqrt_hz, 6.97e-4);
        assert_eq!(c.wheel.wheel_radius_m, 0.0625);
        assert_eq!(c.wheel.track_width_m, 0.40);
        assert_eq!(c.wheel.ticks_per_rev, 4096);
    }

    #[test]
    fn every_problem_has_its_key() {
        let mut c = FusionConfig {
            history_s: -1.0,
            ..FusionConfig::default()
        };
        c.wheel.ticks_per_rev = 0;
        c.gating.wheel = 2.0;
        c.extrinsics.base_cam.quaternion_xyzw = Some([0.0, 0.0, 0.0, 2.0]);
        c.extrinsics.base_cam.rpy_deg = [1.0, 0.0, 0.0];
        let keys: Vec<String> = c.validate().into_iter().map(|p| p.key).collect();
        for k in [
            "history_s",
            "wheel.ticks_per_rev",
            "gating.wheel",
            "extrinsics.base_cam.quaternion_xyzw",
            "extrinsics.base_cam.rpy_deg",
        ] {
            assert!(keys.iter().any(|x| x == k), "{k} missing in {keys:?}");
        }
    }

    #[test]
    fn modes_parse() {
        for m in [Mode::Vo, Mode::VoWheel, Mode::VoImu, Mode::Viwo] {
            assert_eq!(m.as_str().parse::<Mode>(), Ok(m));
        }
        assert!("imu".parse::<Mode>().is_err());
    }

    #[test]
    fn extrinsics_come_from_the_tf_table() {
        use viwo_core::tf::{Rotation, StaticTransformConfig, TfConfig, TfTree, frames};
        let imu = StaticTransformConfig {
            parent: frames::BASE_LINK.into(),
            child: frames::IMU_LINK.into(),
            translation_m: [0.05, 0.0, 0.12],
            rotation: Rotation::RpyDeg([0.0, 0.0, 90.0]),
        };
        let tf = TfTree::with_static(TfConfig::default(), &[imu]).unwrap();
        let e = ExtrinsicsConfig::from_tf(&tf, frames::IMU_LINK, frames::BASE_LINK).unwrap();
        assert_eq!(e.base_imu.translation_m, [0.05, 0.0, 0.12]);
        let (_, _, yaw) = e.base_imu.rotation().euler_angles();
        assert!((yaw.to_degrees() - 90.0).abs() < 1e-9);
        assert!(e.base_cam.isometry().translation.vector.norm() < 1e-12);
        assert!(ExtrinsicsConfig::from_tf(&tf, "nope", frames::BASE_LINK).is_err());
    }

    #[test]
    fn extrinsic_rpy_and_quaternion_agree() {
        let e = Extrinsic {
            translation_m: [0.1, 0.2, 0.3],
            rpy_deg: [10.0, -20.0, 30.0],
            quaternion_xyzw: None,
        };
        let q = e.rotation();
        let e2 = Extrinsic::new([0.1, 0.2, 0.3], q);
        assert!(e2.rotation().angle_to(&q) < 1e-12);
        let (r, p, y) = q.euler_angles();
        assert!((r.to_degrees() - 10.0).abs() < 1e-9);
        assert!((p.to_degrees() + 20.0).abs() < 1e-9);
        assert!((y.to_degrees() - 30.0).abs() < 1e-9);
    }
}
