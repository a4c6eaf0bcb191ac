//! Inputs, outputs and health of the streaming filter. Plain data: a fusion thread turns
//! bus messages into these and these into bus messages.

use nalgebra::{Isometry3, Matrix6, UnitQuaternion, Vector3};
use serde::Serialize;

/// One IMU sample (IMU frame), stamped with host monotonic time (translated by timesync).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuInput {
    /// Host time of the sample, ns.
    pub t_ns: i64,
    /// Angular rate, rad/s.
    pub gyro_rad_s: [f64; 3],
    /// Specific force, m/s².
    pub accel_m_s2: [f64; 3],
}

/// One encoder sample: cumulative (unwrapped) ticks of the left and right wheels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WheelTicks {
    /// Host time of the sample, ns.
    pub t_ns: i64,
    /// Left wheel ticks since start (forward = increasing).
    pub left_ticks: i64,
    /// Right wheel ticks since start.
    pub right_ticks: i64,
}

/// A visual pose: the pose of the camera frame (`extrinsics.base_cam`) in the visual
/// world frame (the SLAM map in absolute mode, the VO's own frame in relative mode).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisualPose {
    /// Image time (host clock), ns — not the time the pose was computed.
    pub t_ns: i64,
    /// The pose `T_world_camera`.
    pub pose: Isometry3<f64>,
    /// Covariance of [position (world axes), rotation (camera axes, right perturbation)];
    /// `None` uses `visual.position_sigma_m` / `visual.rotation_sigma_deg` (or the delta
    /// σ in relative mode).
    pub covariance: Option<Matrix6<f64>>,
    /// The source restarted (tracking lost and re-initialized): in relative mode the next
    /// delta is not taken across this frame.
    pub reset: bool,
}

impl VisualPose {
    /// The same pose in the filter's frame when the SLAM's map sits at `t_map_odom` from
    /// it (REP-105: a loop closure or a relocalization moves `T_map_odom`, never the
    /// odometry): `T_map_odom⁻¹ · pose`, the position covariance turned with it (the
    /// rotation block is in camera axes and stays).
    pub fn in_odom_frame(&self, t_map_odom: &Isometry3<f64>) -> VisualPose {
        let inv = t_map_odom.inverse();
        let covariance = self.covariance.map(|c| {
            let r = inv.rotation.to_rotation_matrix().into_inner();
            let mut t = Matrix6::identity();
            t.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
            t * c * t.transpose()
        });
        VisualPose {
            pose: inv * self.pose,
            covariance,
            ..*self
        }
    }
}

/// The measurement types the filter counts separately.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum MeasurementKind {
    /// IMU samples.
    Imu,
    /// Wheel forward speed + yaw rate (`viwo`) or wheel motion input (`vo+wheel`).
    Wheel,
    /// Non-holonomic lateral/vertical velocity ≈ 0.
    Nhc,
    /// Zero-velocity / zero-rate update at standstill.
    Zupt,
    /// Absolute visual pose.
    VisualPose,
    /// Relative visual motion between two frames.
    VisualDelta,
    /// 2D-mode pseudo-measurement.
    Planar,
}

impl MeasurementKind {
    /// Every kind, in report order.
    pub const ALL: [MeasurementKind; 7] = [
        MeasurementKind::Imu,
        MeasurementKind::Wheel,
        MeasurementKind::Nhc,
        MeasurementKind::Zupt,
        MeasurementKind::VisualPose,
        MeasurementKind::VisualDelta,
        MeasurementKind::Planar,
    ];

    /// Index into per-kind arrays.
    pub fn index(self) -> usize {
        self as usize
    }

    /// snake_case name.
    pub fn as_str(self) -> &'static str {
        match self {
            MeasurementKind::Imu => "imu",
            MeasurementKind::Wheel => "wheel",
            MeasurementKind::Nhc => "nhc",
            MeasurementKind::Zupt => "zupt",
            MeasurementKind::VisualPose => "visual_pose",
            MeasurementKind::VisualDelta => "visual_delta",
            MeasurementKind::Planar => "planar",
        }
    }
}

/// Why a measurement was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum RejectReason {
    /// The χ² gate.
    Gate,
    /// Not finite, out of sensor range, or a non-positive-definite covariance.
    Invalid,
    /// Older than the history.
    TooOld,
    /// Stamped too far after the newest IMU sample.
    Future,
    /// Same stamp as one already received.
    Duplicate,
    /// Arrived before the filter was initialized.
    BeforeInit,
    /// The update was numerically unusable (S not positive definite, non-finite result).
    Numerical,
}

impl RejectReason {
    /// snake_case name.
    pub fn as_str(self) -> &'static str {
        match self {
            RejectReason::Gate => "gate",
            RejectReason::Invalid => "invalid",
            RejectReason::TooOld => "too_old",
            RejectReason::Future => "future",
            RejectReason::Duplicate => "duplicate",
            RejectReason::BeforeInit => "before_init",
            RejectReason::Numerical => "numerical",
        }
    }
}

/// A measurement the filter did not use (final decision).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rejection {
    /// What it was.
    pub kind: MeasurementKind,
    /// Its stamp as given (image time for visual poses), ns.
    pub t_ns: i64,
    /// Why.
    pub reason: RejectReason,
    /// The NIS for gate rejections (else 0).
    pub nis: f64,
}

/// Counts of one measurement type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct KindCounts {
    /// Applied.
    pub accepted: u64,
    /// Rejected by the χ² gate.
    pub rejected_gate: u64,
    /// Rejected as invalid (NaN, out of range, bad covariance) or numerically unusable.
    pub rejected_invalid: u64,
    /// Rejected as older than the history.
    pub rejected_too_old: u64,
    /// Rejected as too far in the future.
    pub rejected_future: u64,
    /// Duplicates dropped.
    pub duplicates: u64,
    /// Arrived before initialization (not used, not an error).
    pub before_init: u64,
    /// Out-of-order samples that were put in their place and re-propagated.
    pub reordered: u64,
}

impl KindCounts {
    /// All rejections (gate, invalid, too old, future).
    pub fn rejected(&self) -> u64 {
        self.rejected_gate + self.rejected_invalid + self.rejected_too_old + self.rejected_future
    }

    pub(crate) fn count(&mut self, reason: RejectReason) {
        match reason {
            RejectReason::Gate => self.rejected_gate += 1,
            RejectReason::Invalid | RejectReason::Numerical => self.rejected_invalid += 1,
            RejectReason::TooOld => self.rejected_too_old += 1,
            RejectReason::Future => self.rejected_future += 1,
            RejectReason::Duplicate => self.duplicates += 1,
            RejectReason::BeforeInit => self.before_init += 1,
        }
    }

    pub(crate) fn add(&mut self, o: &KindCounts) {
        self.accepted += o.accepted;
        self.rejected_gate += o.rejected_gate;
        self.rejected_invalid += o.rejected_invalid;
        self.rejected_too_old += o.rejected_too_old;
        self.rejected_future += o.rejected_future;
        self.duplicates += o.duplicates;
        self.before_init += o.before_init;
        self.reordered += o.reordered;
    }
}

/// Counts of every type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Counts {
    /// IMU samples.
    pub imu: KindCounts,
    /// Wheel speed/yaw-rate (or wheel input).
    pub wheel: KindCounts,
    /// Non-holonomic constraints.
    pub nhc: KindCounts,
    /// Zero-velocity updates.
    pub zupt: KindCounts,
    /// Absolute visual poses.
    pub visual_pose: KindCounts,
    /// Relative visual deltas.
    pub visual_delta: KindCounts,
    /// 2D pseudo-measurements.
    pub planar: KindCounts,
}

impl Counts {
    /// The counts of one kind.
    pub fn of(&self, k: MeasurementKind) -> &KindCounts {
        match k {
            MeasurementKind::Imu => &self.imu,
            MeasurementKind::Wheel => &self.wheel,
            MeasurementKind::Nhc => &self.nhc,
            MeasurementKind::Zupt => &self.zupt,
            MeasurementKind::VisualPose => &self.visual_pose,
            MeasurementKind::VisualDelta => &self.visual_delta,
            MeasurementKind::Planar => &self.planar,
        }
    }

    /// Mutable counts of one kind.
    pub fn of_mut(&mut self, k: MeasurementKind) -> &mut KindCounts {
        match k {
            MeasurementKind::Imu => &mut self.imu,
            MeasurementKind::Wheel => &mut self.wheel,
            MeasurementKind::Nhc => &mut self.nhc,
            MeasurementKind::Zupt => &mut self.zupt,
            MeasurementKind::VisualPose => &mut self.visual_pose,
            MeasurementKind::VisualDelta => &mut self.visual_delta,
            MeasurementKind::Planar => &mut self.planar,
        }
    }

    pub(crate) fn add(&mut self, o: &Counts) {
        for k in MeasurementKind::ALL {
            self.of_mut(k).add(o.of(k));
        }
    }
}

/// An estimate with its standard deviation (`sigma_none` when the quantity is fixed
/// from the configuration rather than estimated).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    /// Value.
    pub value: f64,
    /// 1σ, or `None` if not estimated.
    pub sigma: Option<f64>,
}

/// Online calibration estimates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CalibrationHealth {
    /// Left wheel radius scale.
    pub left_radius_scale: Estimate,
    /// Right wheel radius scale.
    pub right_radius_scale: Estimate,
    /// Effective track width, m.
    pub track_width_m: Estimate,
    /// Camera–IMU time offset, s.
    pub time_offset_s: Estimate,
}

/// Wheel-slip detector state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct SlipHealth {
    /// Slipping now (wheels de-weighted).
    pub active: bool,
    /// Slip episodes detected so far.
    pub events: u64,
    /// Start of the current or last episode, ns.
    pub last_start_ns: Option<i64>,
    /// End of the last finished episode, ns.
    pub last_end_ns: Option<i64>,
    /// Low-passed normalized disagreement of wheels vs. state, forward speed, σ.
    pub speed_level_sigma: f64,
    /// The same for the yaw rate, σ.
    pub yaw_rate_level_sigma: f64,
}

/// Filter phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Waiting for a stationary period (or the timeout).
    Initializing,
    /// Estimating.
    Running,
}

/// Everything a health topic needs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Health {
    /// Time of the newest IMU sample, ns.
    pub t_ns: Option<i64>,
    /// Phase.
    pub phase: Phase,
    /// When the filter initialized, ns.
    pub initialized_at_ns: Option<i64>,
    /// Whether initialization found a stationary period (else it initialized in motion
    /// or timed out).
    pub stationary_init: bool,
    /// Whether the filter initialized in motion (`init.moving`: tilt from the
    /// motion-compensated accelerometer, velocity from the wheels).
    pub moving_init: bool,
    /// Re-initializations (IMU gaps, numerical failure).
    pub resets: u64,
    /// Re-anchorings to the visual map after consecutive rejections.
    pub reanchors: u64,
    /// Per-type measurement counts (final decisions plus those still in the history).
    pub counts: Counts,
    /// Wheel slip.
    pub slip: SlipHealth,
    /// Calibration states.
    pub calibration: CalibrationHealth,
    /// Accelerometer bias estimate, m/s², and σ.
    pub accel_bias_m_s2: [Estimate; 3],
    /// Gyro bias estimate, rad/s, and σ.
    pub gyro_bias_rad_s: [Estimate; 3],
    /// Rejections that did not fit the rejection log before it was read.
    pub rejections_dropped: u64,
}

/// The filter output at IMU rate: `odom_combined` (base_link in the odom frame) with twist.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    /// Time, ns (the IMU sample's).
    pub t_ns: i64,
    /// Position of base_link in the odom/world frame, m.
    pub position_m: Vector3<f64>,
    /// Orientation of base_link in the odom/world frame.
    pub orientation: UnitQuaternion<f64>,
    /// Linear velocity of base_link in base_link axes (the ROS twist convention), m/s.
    pub linear_velocity_m_s: Vector3<f64>,
    /// Angular velocity of base_link in base_link axes, rad/s.
    pub angular_velocity_rad_s: Vector3<f64>,
    /// Velocity of base_link in world axes, m/s.
    pub velocity_world_m_s: Vector3<f64>,
    /// Pose covariance: [x y z (world), rotation about world x y z], ROS order.
    pub pose_covariance: Matrix6<f64>,
    /// Twist covariance: [linear (base axes), angular (base axes)].
    pub twist_covariance: Matrix6<f64>,
    /// Wheels are slipping (de-weighted).
    pub slipping: bool,
    /// Absolute visual mode: the world frame has been anchored to the visual map (before
    /// the first visual pose it is the start pose, and it jumps at anchoring).
    pub anchored: bool,
    /// Absolute visual mode: the last `visual.refusing_after_rejections` visual poses
    /// were all gated (the SLAM's map→odom disagrees with the odometry).
    pub refusing_visual: bool,
    /// How far this is extrapolated past the newest IMU sample in it, ns
    /// ([`crate::Fusion::extrapolated`]); 0 for the filter's state at an IMU sample.
    pub extrapolated_ns: i64,
}

impl Output {
    /// The pose as an isometry `T_world_base`.
    pub fn pose(&self) -> Isometry3<f64> {
        Isometry3::from_parts(self.position_m.into(), self.orientation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    /// A map 90° to the left of the odometry frame and 1 m along its y: the pose and the
    /// position covariance come back in odometry axes, the rotation block unchanged.
    #[test]
    fn a_visual_pose_moves_into_the_odometry_frame() {
        let t_map_odom = Isometry3::from_parts(
            Translation3::new(0.0, 1.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        let mut cov = Matrix6::zeros();
        for (k, v) in [1.0, 4.0, 9.0, 0.1, 0.2, 0.3].into_iter().enumerate() {
            cov[(k, k)] = v;
        }
        let v = VisualPose {
            t_ns: 7,
            pose: Isometry3::translation(1.0, 1.0, 0.5),
            covariance: Some(cov),
            reset: true,
        };
        let o = v.in_odom_frame(&t_map_odom);
        // map (1, 1) is 1 m along the map's x from the odometry origin's (0, 1): along
        // the odometry frame's −y.
        let p = o.pose.translation.vector;
        assert!((p - Vector3::new(0.0, -1.0, 0.5)).norm() < 1e-12, "{p}");
        let c = o.covariance.unwrap();
        let want = [4.0, 1.0, 9.0, 0.1, 0.2, 0.3];
        for (k, w) in want.into_iter().enumerate() {
            assert!((c[(k, k)] - w).abs() < 1e-12, "{k}: {}", c[(k, k)]);
        }
        assert_eq!((o.t_ns, o.reset), (7, true));
        assert_eq!(v.in_odom_frame(&Isometry3::identity()), v);
    }
}
