//! The streaming filter: feed IMU, wheel and visual samples as they arrive (host ns
//! stamps, in any order within the history), get an [`Output`] per IMU sample and a
//! [`Health`] report on demand.
//!
//! # Time
//!
//! The filter keeps the last `history_s` of IMU samples, a snapshot of the filter state
//! at each of them, and every measurement in that window. A measurement that arrives late
//! (a SLAM pose is 30–100 ms old when it is published) is put at its own time: the state
//! is restored to the snapshot before it and re-propagated through the IMU samples,
//! re-applying the later measurements. So the output at time t contains every measurement
//! up to t that has arrived, each applied at the time it describes. A late IMU sample is
//! inserted the same way; duplicates are dropped and counted.
//!
//! Measurements stamped after the newest IMU sample wait for it (up to `max_future_s`).
//! Anything older than the history or further in the future is rejected and counted.
//!
//! # Memory
//!
//! Every buffer is allocated in [`Fusion::new`] at its final capacity; no step
//! allocates.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Matrix3, Matrix6, SMatrix, UnitQuaternion, Vector3};

use crate::config::{FusionConfig, Mode, VisualMode};
use crate::error::{FusionError, InputError};
use crate::eskf::{
    self, CalibNoise, Cov, IBA, IBG, IP, IT, IV, ImuNoise, Jacobian, Layout, Nominal, UpdateOutcome,
};
use crate::math::{chi2_quantile, rot_z, skew, yaw_between, yaw_of};
use crate::models::{self, Geometry, WheelNoise, WheelSpeeds};
use crate::types::{
    CalibrationHealth, Counts, Estimate, Health, ImuInput, KindCounts, MeasurementKind, Output,
    Phase, RejectReason, Rejection, SlipHealth, VisualPose, WheelTicks,
};

mod history;
mod imu;
mod init;
mod outputs;
mod visual;
mod wheel;

const NS: f64 = 1e-9;

/// Derived, immutable parameters.
#[derive(Debug, Clone)]
struct Params {
    mode: Mode,
    visual_mode: VisualMode,
    gravity: f64,
    history_ns: i64,
    max_future_ns: i64,
    reinit_gap_ns: i64,
    imu_noise: ImuNoise,
    calib_noise: CalibNoise,
    geom: Geometry,
    m_per_tick: f64,
    wheel_noise: WheelNoise,
    gate_pose: f64,
    gate_delta: f64,
    gate_wheel: f64,
    gate_nhc: f64,
    gate_zupt: f64,
    visual_pose_cov: Matrix6<f64>,
    planar_period_ns: i64,
    cfg: FusionConfig,
}

/// Bookkeeping that must roll back with the state when measurements are replayed.
#[derive(Debug, Clone, Copy)]
struct Aux {
    anchored: bool,
    pose_rejections_in_row: u32,
    reanchors: u64,
    /// Relative mode: stamp and VO pose of the frame the clone belongs to.
    chain: Option<(i64, Isometry3<f64>)>,
    delta_rejections_in_row: u32,
    slip: SlipHealth,
    slip_last_ns: Option<i64>,
    /// `vo+wheel`: current wheel input (forward speed m/s, yaw rate rad/s).
    kin_input: (f64, f64),
    /// 2D mode: height of base_link.
    planar_z0: f64,
    /// Newest gyro reading used (for the output twist), rad/s.
    gyro: Vector3<f64>,
    /// How far the visual map's roll/pitch may be off gravity, rad: the map takes the
    /// filter's tilt when it anchors, known well only after a standstill
    /// (`visual.map_tilt_sigma_deg`).
    map_tilt_sigma_rad: f64,
}

impl Default for Aux {
    fn default() -> Self {
        Aux {
            anchored: false,
            pose_rejections_in_row: 0,
            reanchors: 0,
            chain: None,
            delta_rejections_in_row: 0,
            slip: SlipHealth::default(),
            slip_last_ns: None,
            kin_input: (0.0, 0.0),
            planar_z0: 0.0,
            gyro: Vector3::zeros(),
            map_tilt_sigma_rad: 0.0,
        }
    }
}

/// The filter state at one instant: what snapshots hold.
#[derive(Debug, Clone)]
struct Core {
    t_ns: i64,
    x: Nominal,
    p: Cov,
    aux: Aux,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct ImuRec {
    t_ns: i64,
    gyro: Vector3<f64>,
    accel: Vector3<f64>,
}

// Records live in a ring allocated once; boxing the large visual variant would allocate
// per measurement, which is what the ring avoids.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
enum Payload {
    Wheel(WheelSpeeds),
    Nhc,
    WheelInput {
        v: f64,
        w: f64,
    },
    Zupt,
    Visual {
        pose: Isometry3<f64>,
        cov: Option<Matrix6<f64>>,
        reset: bool,
    },
    Planar,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Status {
    Pending,
    Accepted,
    Rejected(RejectReason, f64),
}

#[derive(Debug, Clone, Copy)]
struct Rec {
    t_eff: i64,
    t_stamp: i64,
    kind: MeasurementKind,
    payload: Payload,
    status: Status,
}

/// The VIWO filter (see the module documentation).
#[derive(Debug)]
pub struct Fusion {
    par: Params,
    layout: Layout,
    phase: Phase,
    imu: VecDeque<ImuRec>,
    snaps: VecDeque<Core>,
    meas: VecDeque<Rec>,
    imu_cap: usize,
    meas_cap: usize,
    cur: Core,
    imu_candidate: Option<ImuRec>,
    init_first_ns: Option<i64>,
    initialized_at_ns: Option<i64>,
    stationary_init: bool,
    moving_init: bool,
    /// Wheel forward speeds (interval midpoint, m/s) while initializing, for the
    /// in-motion initialization (allocated once).
    init_wheel: VecDeque<(i64, f64, bool)>,
    resets: u64,
    last_wheel: Option<WheelTicks>,
    wheel_last_motion_ns: Option<i64>,
    wheel_still_since_ns: Option<i64>,
    next_planar_ns: i64,
    counts: Counts,
    rejections: VecDeque<Rejection>,
    rejections_dropped: u64,
    output: Option<Output>,
}

/// Stamps beyond ±2⁶² ns (±146 years) are invalid: within it every difference and sum
/// the filter forms of two stamps fits in an `i64`.
pub const MAX_ABS_STAMP_NS: i64 = 1 << 62;

fn stamp_ok(t_ns: i64) -> bool {
    t_ns.unsigned_abs() <= MAX_ABS_STAMP_NS as u64
}

/// Wheel speeds kept for the in-motion initialization (2.5 s at 200 Hz).
const INIT_WHEEL_CAP: usize = 512;

/// Capacity of the rejection log (read it with [`Fusion::pop_rejection`]).
pub const REJECTION_LOG_CAPACITY: usize = 4096;

impl Fusion {
    /// A filter for `cfg` (validated: every problem is returned at once).
    pub fn new(cfg: &FusionConfig) -> Result<Fusion, FusionError> {
        let problems = cfg.validate();
        if !problems.is_empty() {
            return Err(FusionError::InvalidConfig(problems));
        }
        let mode = cfg.mode;
        let wheel_calib = mode.wheel_updates();
        let layout = Layout::new(
            wheel_calib && cfg.calibration.wheel_radius_scales,
            wheel_calib && cfg.calibration.track_width,
            cfg.calibration.time_offset,
            cfg.visual.mode == VisualMode::Relative,
        );
        let gate = |p: f64, dof: usize| {
            if cfg.gating.enabled {
                chi2_quantile(p, dof)
            } else {
                f64::INFINITY
            }
        };
        let geom = Geometry::new(
            &cfg.extrinsics.base_imu.isometry(),
            &cfg.extrinsics.base_cam.isometry(),
        );
        let sp = cfg.visual.position_sigma_m;
        let sr = cfg.visual.rotation_sigma_deg.to_radians();
        let mut visual_pose_cov = Matrix6::zeros();
        for k in 0..3 {
            visual_pose_cov[(k, k)] = sp * sp;
            visual_pose_cov[(k + 3, k + 3)] = sr * sr;
        }
        let nominal_rate = 200.0_f64.min(cfg.imu.max_rate_hz);
        let par = Params {
            mode,
            visual_mode: cfg.visual.mode,
            gravity: cfg.gravity_m_s2,
            history_ns: (cfg.history_s * 1e9) as i64,
            max_future_ns: (cfg.max_future_s * 1e9) as i64,
            reinit_gap_ns: (cfg.imu.reinit_gap_s * 1e9) as i64,
            imu_noise: ImuNoise {
                gyro: cfg.imu.gyro_noise_rad_s_sqrt_hz,
                accel: cfg.imu.accel_noise_m_s2_sqrt_hz,
                gyro_rw: cfg.imu.gyro_bias_rw_rad_s2_sqrt_hz,
                accel_rw: cfg.imu.accel_bias_rw_m_s3_sqrt_hz,
            },
            calib_noise: CalibNoise {
                scale_rw: cfg.calibration.radius_scale_rw_per_sqrt_s,
                // σ of 1/b from σ of b at the configured b: dκ = −db / b².
                inv_track_rw: cfg.calibration.track_width_rw_m_per_sqrt_s
                    / cfg.wheel.track_width_m.powi(2),
                time_offset_rw: cfg.calibration.time_offset_rw_s_per_sqrt_s,
            },
            geom,
            m_per_tick: 2.0 * std::f64::consts::PI * cfg.wheel.wheel_radius_m
                / f64::from(cfg.wheel.ticks_per_rev),
            wheel_noise: WheelNoise {
                speed: cfg.wheel.speed_noise_m_s,
                speed_rel: cfg.wheel.speed_noise_rel,
                yaw_rate: cfg.wheel.yaw_rate_noise_rad_s,
                yaw_rate_rel: cfg.wheel.yaw_rate_noise_rel,
                gyro_sample: cfg.imu.gyro_noise_rad_s_sqrt_hz * nominal_rate.sqrt(),
            },
            gate_pose: gate(cfg.gating.visual_pose, 6),
            gate_delta: gate(cfg.gating.visual_delta, 6),
            gate_wheel: gate(cfg.gating.wheel, 2),
            gate_nhc: gate(cfg.gating.nhc, 2),
            gate_zupt: gate(cfg.gating.zupt, 3),
            visual_pose_cov,
            planar_period_ns: (1e9 / cfg.planar.rate_hz) as i64,
            cfg: cfg.clone(),
        };
        let imu_cap = (cfg.history_s * cfg.imu.max_rate_hz).ceil() as usize + 16;
        // Up to 3 records per encoder sample (wheel, NHC, ZUPT) at ≤ 200 Hz, visual
        // (≤ 100 Hz), planar (≤ 100 Hz): 800/s, with margin. A full ring finalizes its
        // oldest record early, which only shortens the history for late measurements.
        let meas_cap = (cfg.history_s * 1200.0).ceil() as usize + 64;
        let cur = Core {
            t_ns: 0,
            x: Nominal::identity(cfg.wheel.track_width_m, cfg.calibration.time_offset_s),
            p: Cov::zeros(),
            aux: Aux::default(),
        };
        Ok(Fusion {
            layout,
            phase: Phase::Initializing,
            imu: VecDeque::with_capacity(imu_cap + 1),
            snaps: VecDeque::with_capacity(imu_cap + 1),
            meas: VecDeque::with_capacity(meas_cap + 1),
            imu_cap,
            meas_cap,
            cur,
            imu_candidate: None,
            init_first_ns: None,
            initialized_at_ns: None,
            stationary_init: false,
            moving_init: false,
            init_wheel: VecDeque::with_capacity(INIT_WHEEL_CAP),
            resets: 0,
            last_wheel: None,
            wheel_last_motion_ns: None,
            wheel_still_since_ns: None,
            next_planar_ns: 0,
            counts: Counts::default(),
            rejections: VecDeque::with_capacity(REJECTION_LOG_CAPACITY),
            rejections_dropped: 0,
            output: None,
            par,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &FusionConfig {
        &self.par.cfg
    }

    /// The error-state layout (which optional states are estimated).
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// Initializing or running.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The newest output (after the newest IMU sample), if running.
    pub fn output(&self) -> Option<&Output> {
        self.output.as_ref()
    }

    /// The nominal state at the newest IMU sample, with its time (ns), if running.
    pub fn nominal(&self) -> Option<(i64, &Nominal)> {
        (self.phase == Phase::Running).then_some((self.cur.t_ns, &self.cur.x))
    }

    /// The error covariance (active part is `layout().n` square), if running.
    pub fn covariance(&self) -> Option<&Cov> {
        (self.phase == Phase::Running).then_some(&self.cur.p)
    }

    /// The next rejection from the log (final decisions, oldest first).
    pub fn pop_rejection(&mut self) -> Option<Rejection> {
        self.rejections.pop_front()
    }

    fn log_rejection(&mut self, r: Rejection) {
        if self.rejections.len() >= REJECTION_LOG_CAPACITY {
            self.rejections.pop_front();
            self.rejections_dropped += 1;
        }
        self.rejections.push_back(r);
    }

    fn reject_now(&mut self, kind: MeasurementKind, t_ns: i64, reason: RejectReason) -> InputError {
        self.counts.of_mut(kind).count(reason);
        if !matches!(reason, RejectReason::BeforeInit | RejectReason::Duplicate) {
            self.log_rejection(Rejection {
                kind,
                t_ns,
                reason,
                nis: 0.0,
            });
        }
        InputError { kind, t_ns, reason }
    }
}

/// How the filter initialized.
#[derive(Debug, Clone, Copy, PartialEq)]
enum InitKind {
    /// A stationary window: gravity and gyro bias.
    Stationary,
    /// In motion (`init.moving`): compensated gravity, the wheels' forward speed, m/s.
    Moving { v_fwd: f64 },
    /// The timeout (or no IMU): whatever the window holds, large uncertainty.
    Timeout,
}

#[derive(Debug, Clone, Copy)]
struct InitStats {
    mean_gyro: Vector3<f64>,
    mean_accel: Vector3<f64>,
    var_gyro: Vector3<f64>,
    var_accel: Vector3<f64>,
    n: f64,
    span_s: f64,
}

/// IMU reading at `t` by linear interpolation in the segment `a`..`b`.
fn imu_at(a: &ImuRec, b: Option<&ImuRec>, t: i64) -> (Vector3<f64>, Vector3<f64>) {
    match b {
        Some(b) if b.t_ns > a.t_ns => {
            let f = ((t - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64).clamp(0.0, 1.0);
            (a.gyro.lerp(&b.gyro, f), a.accel.lerp(&b.accel, f))
        }
        _ => (a.gyro, a.accel),
    }
}

/// Propagates `cur` to `t_to` inside the IMU segment `a`..`b`.
fn propagate(
    par: &Params,
    layout: &Layout,
    cur: &mut Core,
    a: &ImuRec,
    b: Option<&ImuRec>,
    t_to: i64,
) {
    if t_to <= cur.t_ns {
        return;
    }
    let dt = (t_to - cur.t_ns) as f64 * NS;
    let t_mid = cur.t_ns + (t_to - cur.t_ns) / 2;
    let (gyro, accel) = imu_at(a, b, t_mid);
    match par.mode {
        Mode::VoImu | Mode::Viwo => eskf::predict_imu(
            &mut cur.x,
            &mut cur.p,
            layout,
            &gyro,
            &accel,
            dt,
            par.gravity,
            &par.imu_noise,
            &par.calib_noise,
        ),
        Mode::Vo => {
            let k = &par.cfg.kinematic;
            eskf::predict_constant_velocity(
                &mut cur.x,
                &mut cur.p,
                layout,
                dt,
                k.cv_accel_noise_m_s2_sqrt_hz,
                k.cv_angular_noise_rad_s_sqrt_hz,
            );
        }
        Mode::VoWheel => {
            let k = &par.cfg.kinematic;
            let g = &par.geom;
            let (v, w) = cur.aux.kin_input;
            let w_b = Vector3::new(0.0, 0.0, w);
            let v_b = Vector3::new(v, 0.0, 0.0) + w_b.cross(&g.p_bi);
            let v_i = g.r_bi.transpose() * v_b;
            let w_i = g.r_bi.transpose() * w_b;
            let sv = k.wheel_speed_noise_m_s_sqrt_hz.powi(2);
            let q_pp = Matrix3::identity() * sv;
            let st = k.tilt_noise_rad_sqrt_s.powi(2);
            let sw = k.wheel_yaw_rate_noise_rad_s_sqrt_hz.powi(2);
            let q_tt =
                g.r_bi.transpose() * Matrix3::from_diagonal(&Vector3::new(st, st, sw)) * g.r_bi;
            eskf::predict_kinematic(&mut cur.x, &mut cur.p, layout, &v_i, &w_i, dt, &q_pp, &q_tt);
        }
    }
    cur.t_ns = t_to;
}

fn outcome_status(o: UpdateOutcome) -> Status {
    match o {
        UpdateOutcome::Applied { .. } => Status::Accepted,
        UpdateOutcome::Gated { nis } => Status::Rejected(RejectReason::Gate, nis),
        UpdateOutcome::Singular => Status::Rejected(RejectReason::Numerical, 0.0),
    }
}

/// Applies one measurement to `cur` (already at its time). Returns its decision.
fn apply(
    par: &Params,
    layout: &Layout,
    cur: &mut Core,
    a: &ImuRec,
    b: Option<&ImuRec>,
    rec: &Rec,
) -> Status {
    let (gyro, _) = imu_at(a, b, rec.t_eff);
    let cfg = &par.cfg;
    match rec.payload {
        Payload::Wheel(u) => {
            let (y, jac, r) =
                models::wheel_speed(&cur.x, layout, &par.geom, &gyro, &u, &par.wheel_noise);
            let mut r_used = r;
            if cfg.slip.enabled {
                let sc = &cfg.slip;
                let (vb, wb) = models::base_twist(&cur.x, &par.geom, &gyro);
                let sv = sc.speed_sigma_m_s + sc.speed_sigma_rel * vb.x.abs();
                let sw = sc.yaw_rate_sigma_rad_s + sc.yaw_rate_sigma_rel * wb.z.abs();
                let r_det = SMatrix::<f64, 2, 2>::new(sv * sv, 0.0, 0.0, sw * sw);
                let s = eskf::innovation_covariance(&cur.p, layout, &jac, &r_det);
                let Some(chol) = s.cholesky() else {
                    return Status::Rejected(RejectReason::Numerical, 0.0);
                };
                let nis = y.dot(&chol.solve(&y));
                // A slipping wheel reads more motion than the base makes (spinning on a
                // smooth floor, a skid-steer turn). Wheels that read less — standing
                // still while the state moves — are evidence against the state, whose
                // speed drifts with a wrong accelerometer bias: counting them as slip
                // de-weighted the one sensor that holds the speed (measured on the
                // generalization suite: a turn in place ended with the state at
                // 0.9 m/s forward while the wheels read 0).
                let v_wheel = y[0] + vb.x;
                let z_speed = if v_wheel * y[0] > 0.0 {
                    y[0] / s[(0, 0)].sqrt()
                } else {
                    0.0
                };
                let z = (z_speed, y[1] / s[(1, 1)].sqrt());
                let level = update_slip(&cfg.slip, &mut cur.aux, rec.t_eff, z);
                if cur.aux.slip.active {
                    r_used *= cfg.slip.deweight_factor;
                } else if nis > par.gate_wheel {
                    // Gate on the per-sample (detector) NIS, see `SlipConfig`.
                    return Status::Rejected(RejectReason::Gate, nis);
                }
                let _ = level;
                let o = eskf::update(
                    &mut cur.x,
                    &mut cur.p,
                    layout,
                    &y,
                    &jac,
                    &r_used,
                    f64::INFINITY,
                );
                clamp_calibration(cur, par);
                return outcome_status(o);
            }
            let o = eskf::update(
                &mut cur.x,
                &mut cur.p,
                layout,
                &y,
                &jac,
                &r_used,
                par.gate_wheel,
            );
            clamp_calibration(cur, par);
            outcome_status(o)
        }
        Payload::Nhc => {
            let (y, jac, r) = models::nhc(
                &cur.x,
                &par.geom,
                &gyro,
                cfg.wheel.lateral_noise_m_s,
                cfg.wheel.vertical_noise_m_s,
                par.wheel_noise.gyro_sample,
            );
            outcome_status(eskf::update(
                &mut cur.x,
                &mut cur.p,
                layout,
                &y,
                &jac,
                &r,
                par.gate_nhc,
            ))
        }
        Payload::WheelInput { v, w } => {
            cur.aux.kin_input = (v, w);
            Status::Accepted
        }
        Payload::Zupt => {
            let (y, jac, r) = models::zero_velocity(&cur.x, cfg.zupt.velocity_noise_m_s);
            let o = eskf::update(&mut cur.x, &mut cur.p, layout, &y, &jac, &r, par.gate_zupt);
            if matches!(o, UpdateOutcome::Applied { .. }) {
                // The gyro reads its bias at standstill (one sample: independent noise).
                let (y, jac, r) = models::zero_rate(&cur.x, &gyro, par.wheel_noise.gyro_sample);
                let _ = eskf::update(&mut cur.x, &mut cur.p, layout, &y, &jac, &r, par.gate_zupt);
            }
            outcome_status(o)
        }
        Payload::Visual { pose, cov, reset } => match par.visual_mode {
            VisualMode::Absolute => apply_visual_pose(par, layout, cur, &gyro, &pose, cov),
            VisualMode::Relative => {
                apply_visual_delta(par, layout, cur, rec.t_stamp, &pose, cov, reset)
            }
        },
        Payload::Planar => {
            let pc = &cfg.planar;
            let (y, jac, r) = models::planar(
                &cur.x,
                &par.geom,
                cur.aux.planar_z0,
                pc.z_sigma_m,
                pc.tilt_sigma_deg.to_radians(),
                pc.vertical_speed_sigma_m_s,
            );
            outcome_status(eskf::update(
                &mut cur.x,
                &mut cur.p,
                layout,
                &y,
                &jac,
                &r,
                f64::INFINITY,
            ))
        }
    }
}

/// Keeps the wheel calibration physical: a linearization far from the truth early on
/// must not flip a sign.
fn clamp_calibration(cur: &mut Core, par: &Params) {
    let x = &mut cur.x;
    x.left_scale = x.left_scale.clamp(0.5, 1.5);
    x.right_scale = x.right_scale.clamp(0.5, 1.5);
    let b0 = par.cfg.wheel.track_width_m;
    x.inv_track_per_m = x.inv_track_per_m.clamp(0.25 / b0, 4.0 / b0);
}

/// Feeds the normalized (signed) speed and yaw-rate innovations to the detector; returns
/// the filtered disagreement level (σ).
fn update_slip(cfg: &crate::config::SlipConfig, aux: &mut Aux, t_ns: i64, z: (f64, f64)) -> f64 {
    let dt = aux
        .slip_last_ns
        .map_or(0.01, |t| ((t_ns - t) as f64 * NS).clamp(0.0, 1.0));
    aux.slip_last_ns = Some(t_ns);
    let alpha = 1.0 - (-dt / cfg.window_s).exp();
    let s = &mut aux.slip;
    // A single wild sample must not flag a slip on its own: cap its weight.
    let cap = 3.0 * cfg.threshold_sigma;
    s.speed_level_sigma += alpha * (z.0.clamp(-cap, cap) - s.speed_level_sigma);
    s.yaw_rate_level_sigma += alpha * (z.1.clamp(-cap, cap) - s.yaw_rate_level_sigma);
    let level = s.speed_level_sigma.abs().max(s.yaw_rate_level_sigma.abs());
    if !s.active && level > cfg.threshold_sigma {
        s.active = true;
        s.events += 1;
        s.last_start_ns = Some(t_ns);
    } else if s.active
        && level < cfg.release_sigma
        && s.last_start_ns
            .is_none_or(|t0| (t_ns - t0) as f64 * NS >= cfg.min_hold_s)
    {
        s.active = false;
        s.last_end_ns = Some(t_ns);
    }
    level
}

fn apply_visual_pose(
    par: &Params,
    layout: &Layout,
    cur: &mut Core,
    gyro: &Vector3<f64>,
    pose: &Isometry3<f64>,
    cov: Option<Matrix6<f64>>,
) -> Status {
    let cov = cov.unwrap_or(par.visual_pose_cov);
    let vc = &par.cfg.visual;
    let reanchor = vc.reanchor_after_rejections > 0
        && cur.aux.pose_rejections_in_row >= vc.reanchor_after_rejections;
    if !cur.aux.anchored || reanchor {
        anchor(par, layout, cur, pose);
        if reanchor {
            cur.aux.reanchors += 1;
        }
        cur.aux.anchored = true;
        cur.aux.pose_rejections_in_row = 0;
        let inflated = cov * (vc.anchor_inflation * vc.anchor_inflation);
        let (y, jac, r) = models::visual_pose(&cur.x, layout, &par.geom, gyro, pose, &inflated);
        let o = eskf::update(&mut cur.x, &mut cur.p, layout, &y, &jac, &r, f64::INFINITY);
        cur.aux.planar_z0 = (cur.x.p + cur.x.q.to_rotation_matrix() * par.geom.p_ib).z;
        return outcome_status(o);
    }
    let cov = with_map_tilt(par, cur, &cov);
    let (y, jac, r) = models::visual_pose(&cur.x, layout, &par.geom, gyro, pose, &cov);
    let o = eskf::update(&mut cur.x, &mut cur.p, layout, &y, &jac, &r, par.gate_pose);
    match o {
        UpdateOutcome::Applied { .. } => cur.aux.pose_rejections_in_row = 0,
        _ => cur.aux.pose_rejections_in_row += 1,
    }
    outcome_status(o)
}

/// `cov` (a visual pose's, rotation in camera axes) plus the map's tilt uncertainty
/// about the world's x and y axes (`visual.map_tilt_sigma_deg`, after an initialization
/// without a standstill).
fn with_map_tilt(par: &Params, cur: &Core, cov: &Matrix6<f64>) -> Matrix6<f64> {
    let s = cur.aux.map_tilt_sigma_rad;
    if s <= 0.0 {
        return *cov;
    }
    let (_, r_c) = models::camera_pose(&cur.x, &par.geom);
    let tilt = Matrix3::from_diagonal(&Vector3::new(s * s, s * s, 0.0));
    let mut out = *cov;
    let mut rot = out.fixed_view_mut::<3, 3>(3, 3);
    rot += r_c.transpose() * tilt * r_c;
    out
}

/// Moves the filter's world frame onto the visual map: the yaw and position that make
/// the predicted camera pose match `pose` (roll and pitch stay: both frames are gravity
/// aligned), then makes position and yaw uncertain so the following update sets them.
fn anchor(par: &Params, layout: &Layout, cur: &mut Core, pose: &Isometry3<f64>) {
    let (p_c, r_c) = models::camera_pose(&cur.x, &par.geom);
    let r_m = *pose.rotation.to_rotation_matrix().matrix();
    let psi = yaw_between(&r_c, &r_m);
    let rz = rot_z(psi);
    let t = pose.translation.vector - rz * p_c;
    eskf::reframe(&mut cur.x, &mut cur.p, layout, &rz, &t);
    // Old position/yaw information is about another frame: drown it.
    let big_p = 1e4;
    for k in 0..3 {
        cur.p[(IP + k, IP + k)] += big_p;
    }
    let r = *cur.x.q.to_rotation_matrix().matrix();
    let u = r.transpose() * Vector3::z();
    let big_yaw = 10.0;
    let add = u * u.transpose() * big_yaw;
    for a in 0..3 {
        for b in 0..3 {
            cur.p[(IT + a, IT + b)] += add[(a, b)];
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn apply_visual_delta(
    par: &Params,
    layout: &Layout,
    cur: &mut Core,
    t_stamp: i64,
    pose: &Isometry3<f64>,
    cov: Option<Matrix6<f64>>,
    reset: bool,
) -> Status {
    let vc = &par.cfg.visual;
    let max_gap_ns = (vc.max_delta_gap_s * 1e9) as i64;
    let start_chain = |cur: &mut Core| {
        eskf::clone_pose(&mut cur.x, &mut cur.p, layout);
        cur.aux.chain = Some((t_stamp, *pose));
        cur.aux.delta_rejections_in_row = 0;
        Status::Accepted
    };
    let Some((t1, pose1)) = cur.aux.chain else {
        return start_chain(cur);
    };
    if reset || t_stamp <= t1 || t_stamp - t1 > max_gap_ns {
        return start_chain(cur);
    }
    let delta = pose1.inverse() * pose;
    let cov = cov.unwrap_or_else(|| {
        let sp = vc.delta_position_sigma_m
            + vc.delta_position_sigma_rel * delta.translation.vector.norm();
        let sr = vc.delta_rotation_sigma_deg.to_radians()
            + vc.delta_rotation_sigma_rel * delta.rotation.angle();
        let mut c = Matrix6::zeros();
        for k in 0..3 {
            c[(k, k)] = sp * sp;
            c[(k + 3, k + 3)] = sr * sr;
        }
        c
    });
    let Some((y, jac, r)) = models::visual_delta(&cur.x, layout, &par.geom, &delta, &cov) else {
        return Status::Rejected(RejectReason::Numerical, 0.0);
    };
    let o = eskf::update(&mut cur.x, &mut cur.p, layout, &y, &jac, &r, par.gate_delta);
    match o {
        UpdateOutcome::Applied { .. } => {
            start_chain(cur);
        }
        _ => {
            cur.aux.delta_rejections_in_row += 1;
            if cur.aux.delta_rejections_in_row >= vc.restart_chain_after_rejections.max(1) {
                start_chain(cur);
            }
        }
    }
    outcome_status(o)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_filter_can_move_to_a_fusion_thread() {
        fn send<T: Send + 'static>() {}
        send::<Fusion>();
        send::<Output>();
        send::<Health>();
    }

    /// A robot already driving straight at 0.4 m/s on a floor tilted 5° (as after a
    /// restart in motion): the filter initializes within the 0.5 s window, not at the
    /// 5 s timeout, level to the floor and at the wheels' speed.
    #[test]
    fn a_start_in_motion_initializes_from_the_wheels() {
        let cfg = FusionConfig::default();
        let mut f = Fusion::new(&cfg).unwrap();
        let m_per_tick = 2.0 * std::f64::consts::PI * cfg.wheel.wheel_radius_m
            / f64::from(cfg.wheel.ticks_per_rev);
        let tilt = 5f64.to_radians();
        let t0 = 1_000_000_000i64;
        let mut out = None;
        let mut initialized_at = None;
        for k in 0..=200i64 {
            let t = t0 + k * 5_000_000;
            if k % 2 == 0 {
                let dist = 0.4 * (k as f64 * 0.005);
                let ticks = (dist / m_per_tick).round() as i64;
                let _ = f.push_wheel(&WheelTicks {
                    t_ns: t,
                    left_ticks: ticks,
                    right_ticks: ticks,
                });
            }
            let s = ImuInput {
                t_ns: t,
                gyro_rad_s: [0.0; 3],
                // pitched nose-down by 5° (the default mount has no rotation)
                accel_m_s2: [-9.80665 * tilt.sin(), 0.0, 9.80665 * tilt.cos()],
            };
            out = f.push_imu(&s).unwrap();
            if out.is_some() && initialized_at.is_none() {
                initialized_at = Some(t - t0);
            }
        }
        let out = out.unwrap();
        let h = f.health();
        assert!(h.moving_init && !h.stationary_init);
        let at = initialized_at.unwrap();
        assert!(at <= 700_000_000, "initialized after {at} ns");
        let (_, pitch, _) = out.orientation.euler_angles();
        assert!(
            (pitch.abs() - tilt).abs() < 0.5f64.to_radians(),
            "pitch {}°",
            pitch.to_degrees()
        );
        let v = out.linear_velocity_m_s;
        assert!((v.x - 0.4).abs() < 0.03 && v.y.abs() < 0.03, "{v:?}");
    }

    /// Without the in-motion initialization the same start waits for the timeout.
    #[test]
    fn a_start_in_motion_waits_for_the_timeout_without_it() {
        let mut cfg = FusionConfig::default();
        cfg.init.moving = false;
        let mut f = Fusion::new(&cfg).unwrap();
        for k in 0..=400i64 {
            let t = 1_000_000_000 + k * 5_000_000;
            let ticks = k * 6;
            let _ = f.push_wheel(&WheelTicks {
                t_ns: t,
                left_ticks: ticks,
                right_ticks: ticks,
            });
            let s = ImuInput {
                t_ns: t,
                gyro_rad_s: [0.0; 3],
                accel_m_s2: [0.0, 0.0, 9.80665],
            };
            assert!(f.push_imu(&s).unwrap().is_none(), "initialized at {k}");
        }
    }

    #[test]
    fn stationary_start_initializes_with_the_gyro_bias() {
        let cfg = FusionConfig {
            mode: Mode::VoImu,
            ..FusionConfig::default()
        };
        let mut f = Fusion::new(&cfg).unwrap();
        let bias = [0.01, -0.02, 0.005];
        let mut out = None;
        for k in 0..=220 {
            let s = ImuInput {
                t_ns: 1_000_000_000 + k * 5_000_000,
                gyro_rad_s: bias,
                // tilted 10° about x
                accel_m_s2: [
                    0.0,
                    9.80665 * 10f64.to_radians().sin(),
                    9.80665 * 10f64.to_radians().cos(),
                ],
            };
            out = f.push_imu(&s).unwrap();
        }
        let out = out.unwrap();
        let h = f.health();
        assert!(h.stationary_init);
        for (k, b) in bias.iter().enumerate() {
            assert!((h.gyro_bias_rad_s[k].value - b).abs() < 1e-9);
            assert!(h.gyro_bias_rad_s[k].sigma.unwrap() < 0.002);
        }
        // base_link (IMU mount without rotation) level after removing the tilt: its z
        // axis is the gravity direction.
        let (roll, pitch, yaw) = out.orientation.euler_angles();
        assert!((roll.to_degrees() - 10.0).abs() < 1e-6, "{roll}");
        assert!(pitch.abs() < 1e-6 && yaw.abs() < 1e-6);
        assert!(out.position_m.norm() < 1e-9);
    }
}
