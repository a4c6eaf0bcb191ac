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

    // ------------------------------------------------------------------------------
    // IMU
    // ------------------------------------------------------------------------------

    /// Feeds one IMU sample. Returns the output at its time once the filter runs.
    /// Rejected samples (non-finite, out of range, duplicate, too old, in the future)
    /// are counted and returned as the error; the filter is unchanged by them.
    pub fn push_imu(&mut self, s: &ImuInput) -> Result<Option<Output>, InputError> {
        let kind = MeasurementKind::Imu;
        let g = Vector3::from(s.gyro_rad_s);
        let a = Vector3::from(s.accel_m_s2);
        if !(stamp_ok(s.t_ns)
            && g.iter().chain(a.iter()).all(|v| v.is_finite())
            && g.norm() <= self.par.cfg.imu.max_gyro_rad_s
            && a.norm() <= self.par.cfg.imu.max_accel_m_s2)
        {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::Invalid));
        }
        let rec = ImuRec {
            t_ns: s.t_ns,
            gyro: g,
            accel: a,
        };
        // A sample far after the newest one is held until the next sample says whether
        // the stream really jumped (device reset, long gap) or this stamp was bad.
        if let Some(c) = self.imu_candidate.take() {
            let consistent = rec.t_ns > c.t_ns && rec.t_ns - c.t_ns <= self.par.max_future_ns;
            if consistent {
                // A gap longer than `imu.reinit_gap_s` re-initializes in `accept_imu`.
                self.accept_imu(c);
            } else {
                self.reject_now(kind, c.t_ns, RejectReason::Future);
            }
        }
        if let Some(last) = self.imu.back().copied() {
            if rec.t_ns > last.t_ns + self.par.max_future_ns {
                self.imu_candidate = Some(rec);
                return Ok(None);
            }
            if rec.t_ns <= last.t_ns {
                return self.insert_old_imu(rec).map(|()| None);
            }
        }
        self.accept_imu(rec);
        Ok(self.output)
    }

    /// An in-order IMU sample.
    fn accept_imu(&mut self, rec: ImuRec) {
        self.counts.imu.accepted += 1;
        match self.phase {
            Phase::Initializing => {
                if self.imu.len() >= self.imu_cap {
                    self.imu.pop_front();
                }
                self.imu.push_back(rec);
                self.init_first_ns.get_or_insert(rec.t_ns);
                self.try_init();
            }
            Phase::Running => {
                if let Some(last) = self.imu.back()
                    && rec.t_ns - last.t_ns > self.par.reinit_gap_ns
                {
                    self.reset();
                    self.imu.push_back(rec);
                    self.init_first_ns = Some(rec.t_ns);
                    return;
                }
                self.imu.push_back(rec);
                let from = self.imu.len() - 2;
                self.run(from, false);
                self.after_step();
            }
        }
    }

    fn insert_old_imu(&mut self, rec: ImuRec) -> Result<(), InputError> {
        let kind = MeasurementKind::Imu;
        if self.imu.iter().any(|r| r.t_ns == rec.t_ns) {
            return Err(self.reject_now(kind, rec.t_ns, RejectReason::Duplicate));
        }
        let front = self.imu.front().map_or(i64::MIN, |r| r.t_ns);
        if rec.t_ns < front || self.phase != Phase::Running {
            return Err(self.reject_now(kind, rec.t_ns, RejectReason::TooOld));
        }
        let pos = self.imu.partition_point(|r| r.t_ns < rec.t_ns);
        self.imu.insert(pos, rec);
        let placeholder = self.snaps[pos - 1].clone();
        self.snaps.insert(pos, placeholder);
        self.counts.imu.accepted += 1;
        self.counts.imu.reordered += 1;
        self.run(pos - 1, true);
        self.after_step();
        Ok(())
    }

    /// Bookkeeping after the newest state changed: eviction, planar records, output,
    /// numerical health.
    fn after_step(&mut self) {
        if !(self.cur.x.is_finite() && eskf::covariance_ok(&self.cur.p, &self.layout)) {
            // Never publish garbage: start over (counted) rather than propagate NaN.
            self.reset();
            return;
        }
        let t_last = self.cur.t_ns;
        if self.par.cfg.planar.enabled && t_last >= self.next_planar_ns {
            self.next_planar_ns = t_last + self.par.planar_period_ns;
            let rec = Rec {
                t_eff: t_last,
                t_stamp: t_last,
                kind: MeasurementKind::Planar,
                payload: Payload::Planar,
                status: Status::Pending,
            };
            let _ = self.insert_meas(rec);
        }
        self.evict();
        self.output = Some(self.make_output());
    }

    fn evict(&mut self) {
        let Some(t_last) = self.imu.back().map(|r| r.t_ns) else {
            return;
        };
        while self.imu.len() > 2
            && (self.imu[1].t_ns <= t_last - self.par.history_ns || self.imu.len() > self.imu_cap)
        {
            self.imu.pop_front();
            self.snaps.pop_front();
        }
        let front = self.imu.front().map_or(i64::MIN, |r| r.t_ns);
        while let Some(m) = self.meas.front() {
            if m.t_eff < front || self.meas.len() > self.meas_cap {
                if let Some(m) = self.meas.pop_front() {
                    self.finalize(&m);
                }
            } else {
                break;
            }
        }
    }

    fn finalize(&mut self, m: &Rec) {
        match m.status {
            Status::Accepted => self.counts.of_mut(m.kind).accepted += 1,
            Status::Rejected(reason, nis) => {
                self.counts.of_mut(m.kind).count(reason);
                self.log_rejection(Rejection {
                    kind: m.kind,
                    t_ns: m.t_stamp,
                    reason,
                    nis,
                });
            }
            // Never reached by the IMU (the stream ended): counted as future.
            Status::Pending => self.counts.of_mut(m.kind).count(RejectReason::Future),
        }
    }

    /// Back to initialization (IMU gap, numerical failure): history dropped, counts kept.
    fn reset(&mut self) {
        self.resets += 1;
        while let Some(m) = self.meas.pop_front() {
            self.finalize(&m);
        }
        self.imu.clear();
        self.snaps.clear();
        self.phase = Phase::Initializing;
        self.init_first_ns = None;
        self.output = None;
        self.cur.aux = Aux::default();
    }

    // ------------------------------------------------------------------------------
    // Initialization
    // ------------------------------------------------------------------------------

    fn try_init(&mut self) {
        let Some(last) = self.imu.back().copied() else {
            return;
        };
        let first = self.init_first_ns.unwrap_or(last.t_ns);
        if !self.par.mode.uses_imu() {
            self.initialize(&last, None, InitKind::Timeout);
            return;
        }
        let ic = &self.par.cfg.init;
        let window_ns = (ic.window_s * 1e9) as i64;
        let t0 = last.t_ns - window_ns;
        let mut n = 0usize;
        let (mut sg, mut sa) = (Vector3::zeros(), Vector3::zeros());
        let (mut sg2, mut sa2) = (Vector3::zeros(), Vector3::zeros());
        let mut t_min = last.t_ns;
        for r in self.imu.iter().rev().take_while(|r| r.t_ns >= t0) {
            n += 1;
            sg += r.gyro;
            sa += r.accel;
            sg2 += r.gyro.component_mul(&r.gyro);
            sa2 += r.accel.component_mul(&r.accel);
            t_min = r.t_ns;
        }
        if n < 10 {
            return;
        }
        let nf = n as f64;
        let mg = sg / nf;
        let ma = sa / nf;
        let vg = (sg2 / nf - mg.component_mul(&mg)).map(|v| v.max(0.0));
        let va = (sa2 / nf - ma.component_mul(&ma)).map(|v| v.max(0.0));
        let span_ok = (last.t_ns - t_min) as f64 >= 0.9 * window_ns as f64;
        let wheels_still = self.wheel_last_motion_ns.is_none_or(|t| t < t0);
        let stationary = span_ok
            && wheels_still
            && vg.max().sqrt() <= ic.gyro_std_max_rad_s
            && va.max().sqrt() <= ic.accel_std_max_m_s2
            && mg.norm() <= ic.gyro_mean_max_rad_s;
        let timed_out = (last.t_ns - first) as f64 * NS >= ic.timeout_s;
        if !stationary
            && ic.moving
            && self.par.mode.wheel_updates()
            && let Some((stats, v_fwd)) = self.moving_init_stats(&last)
        {
            self.initialize(&last, Some(stats), InitKind::Moving { v_fwd });
            return;
        }
        if stationary || timed_out {
            let stats = InitStats {
                mean_gyro: mg,
                mean_accel: ma,
                var_gyro: vg,
                var_accel: va,
                n: nf,
                span_s: (last.t_ns - t_min) as f64 * NS,
            };
            let kind = if stationary {
                InitKind::Stationary
            } else {
                InitKind::Timeout
            };
            self.initialize(&last, Some(stats), kind);
        }
    }

    /// The in-motion initialization's window statistics (`init.moving`), if the robot
    /// drives on its wheels, turns slowly enough and the accelerometer, with the
    /// motion's acceleration the wheels and gyro explain taken out, reads gravity:
    /// the compensated mean (for roll/pitch) and the forward speed at `last`.
    fn moving_init_stats(&self, last: &ImuRec) -> Option<(InitStats, f64)> {
        let ic = &self.par.cfg.init;
        let window_ns = (ic.moving_window_s * 1e9) as i64;
        let t0 = last.t_ns - window_ns;
        // Wheel speeds over the window (a little before it, to interpolate at its start).
        let margin = 100_000_000;
        let ws = || {
            self.init_wheel
                .iter()
                .filter(move |(t, _, _)| *t >= t0 - margin && *t <= last.t_ns)
                .map(|&(t, v, _)| (t, v))
        };
        let ((ta, va_w), (tb, vb_w)) = (ws().next()?, ws().next_back()?);
        if ws().count() < 3 || last.t_ns - tb > margin || tb - ta < window_ns / 2 {
            return None;
        }
        if !self
            .init_wheel
            .iter()
            .any(|&(t, _, moved)| moved && t >= t0 && t <= last.t_ns)
        {
            // The wheels stand: the stationary window or the timeout decide.
            return None;
        }
        let a_fwd = (vb_w - va_w) / ((tb - ta) as f64 * NS);
        let speed_at = |t: i64| -> f64 {
            let mut prev = None;
            for (tw, v) in ws() {
                if tw >= t {
                    return match prev {
                        Some((tp, vp)) if tw > tp => {
                            vp + (v - vp) * (t - tp) as f64 / (tw - tp) as f64
                        }
                        _ => v,
                    };
                }
                prev = Some((tw, v));
            }
            vb_w + a_fwd * (t - tb) as f64 * NS
        };
        let r_bi = self.par.geom.r_bi;
        let r_ib = r_bi.transpose();
        // The IMU's position in base_link: it moves on a circle when the base turns.
        let lever = -(r_bi * self.par.geom.p_ib);
        let mut n = 0usize;
        let (mut sg, mut sa) = (Vector3::zeros(), Vector3::zeros());
        let (mut sg2, mut sa2) = (Vector3::zeros(), Vector3::zeros());
        let mut t_min = last.t_ns;
        for r in self.imu.iter().rev().take_while(|r| r.t_ns >= t0) {
            let w_base = r_bi * r.gyro;
            if w_base.norm() > ic.moving_gyro_max_rad_s {
                return None;
            }
            // Kinematic acceleration of the IMU on the floor, base axes: base_link's
            // (forward, lateral v·ω) and the lever arm's centripetal term.
            let a_kin = Vector3::new(a_fwd, speed_at(r.t_ns) * w_base.z, 0.0)
                + w_base.cross(&w_base.cross(&lever));
            let a = r.accel - r_ib * a_kin;
            n += 1;
            sg += r.gyro;
            sa += a;
            sg2 += r.gyro.component_mul(&r.gyro);
            sa2 += a.component_mul(&a);
            t_min = r.t_ns;
        }
        if n < 10 || ((last.t_ns - t_min) as f64) < 0.9 * window_ns as f64 {
            return None;
        }
        let nf = n as f64;
        let mg = sg / nf;
        let ma = sa / nf;
        let vg = (sg2 / nf - mg.component_mul(&mg)).map(|v| v.max(0.0));
        let va = (sa2 / nf - ma.component_mul(&ma)).map(|v| v.max(0.0));
        if va.max().sqrt() > ic.moving_accel_std_max_m_s2
            || (ma.norm() - self.par.gravity).abs() > 0.5
        {
            return None;
        }
        let stats = InitStats {
            mean_gyro: mg,
            mean_accel: ma,
            var_gyro: vg,
            var_accel: va,
            n: nf,
            span_s: (last.t_ns - t_min) as f64 * NS,
        };
        Some((stats, speed_at(last.t_ns)))
    }

    fn initialize(&mut self, last: &ImuRec, stats: Option<InitStats>, kind: InitKind) {
        let stationary = kind == InitKind::Stationary;
        let par = &self.par;
        let ic = &par.cfg.init;
        let geom = &par.geom;
        let mut x = Nominal::identity(
            par.cfg.wheel.track_width_m,
            par.cfg.calibration.time_offset_s,
        );
        let r_bi = geom.r_bi;
        let q = match &stats {
            Some(st) => {
                // Roll/pitch from gravity; yaw chosen so base_link starts at heading 0.
                let q0 = UnitQuaternion::rotation_between(&st.mean_accel, &Vector3::z())
                    .unwrap_or_else(|| {
                        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                    });
                let r_wb = q0.to_rotation_matrix().matrix() * r_bi.transpose();
                let psi = yaw_of(&r_wb);
                UnitQuaternion::from_matrix(&rot_z(-psi)) * q0
            }
            // Without an IMU: base_link level at heading 0, so R_WI = R_BI.
            None => UnitQuaternion::from_matrix(&r_bi),
        };
        x.q = q;
        let r = *q.to_rotation_matrix().matrix();
        x.p = -(r * geom.p_ib);
        let mut p = Cov::zeros();
        let set3 = |p: &mut Cov, i: usize, var: f64| {
            for k in 0..3 {
                p[(i + k, i + k)] = var;
            }
        };
        set3(&mut p, IP, ic.position_sigma_m.powi(2));
        // Attitude: tilt σ about the world horizontal axes, small σ about world z.
        let tilt = ic.tilt_sigma_deg.to_radians().powi(2);
        let yaw = ic.yaw_sigma_deg.to_radians().powi(2);
        let pw = Matrix3::from_diagonal(&Vector3::new(tilt, tilt, yaw));
        let pt = r.transpose() * pw * r;
        for a in 0..3 {
            for b in 0..3 {
                p[(IT + a, IT + b)] = pt[(a, b)];
            }
        }
        let vsig = match kind {
            InitKind::Stationary => ic.velocity_sigma_m_s,
            InitKind::Moving { v_fwd } => ic.moving_velocity_sigma_m_s + 0.1 * v_fwd.abs(),
            InitKind::Timeout => 1.0,
        };
        set3(&mut p, IV, vsig * vsig);
        set3(&mut p, IBA, ic.accel_bias_sigma_m_s2.powi(2));
        set3(&mut p, IBG, ic.gyro_bias_sigma_rad_s.powi(2));
        let cal = &par.cfg.calibration;
        let layout = self.layout;
        if let Some(i) = layout.left_scale {
            p[(i, i)] = cal.radius_scale_sigma.powi(2);
        }
        if let Some(i) = layout.right_scale {
            p[(i, i)] = cal.radius_scale_sigma.powi(2);
        }
        if let Some(i) = layout.track {
            p[(i, i)] = (cal.track_width_sigma_m / par.cfg.wheel.track_width_m.powi(2)).powi(2);
        }
        if let Some(i) = layout.time_offset {
            p[(i, i)] = cal.time_offset_sigma_s.powi(2);
        }
        if let Some(st) = &stats {
            let sa = par.imu_noise.accel;
            let sg = par.imu_noise.gyro;
            // The window mean has the white-noise variance σ²/T — or, when the platform
            // vibrates, the sample variance / n, whichever is larger. Moving (timeout):
            // the full sample variance.
            // In motion the compensated mean is as good as the wheels' acceleration
            // (their speed's slope, slip): 0.05 m/s² more, about 0.3° of tilt.
            let (var_a, var_g) = match kind {
                InitKind::Stationary => (
                    (st.var_accel / st.n).map(|v| v.max(sa * sa / st.span_s.max(1e-3)) + 1e-8),
                    (st.var_gyro / st.n).map(|v| v.max(sg * sg / st.span_s.max(1e-3)) + 1e-12),
                ),
                InitKind::Moving { .. } => (
                    (st.var_accel / st.n)
                        .map(|v| v.max(sa * sa / st.span_s.max(1e-3)) + 0.05 * 0.05),
                    st.var_gyro,
                ),
                InitKind::Timeout => (st.var_accel.map(|v| v + 0.01), st.var_gyro),
            };
            let (y, j, rr) = models::gravity(&x, &st.mean_accel, par.gravity, &var_a);
            let _ = eskf::update(&mut x, &mut p, &layout, &y, &j, &rr, f64::INFINITY);
            if stationary {
                x.bg = st.mean_gyro;
                let mut jac = Jacobian::<3>::new();
                jac.set_block(0, IBG, &Matrix3::identity());
                let y = st.mean_gyro - x.bg;
                let rr = Matrix3::from_diagonal(&var_g);
                let _ = eskf::update(&mut x, &mut p, &layout, &y, &jac, &rr, f64::INFINITY);
            }
            // Keep the origin at base_link after the tilt correction.
            let r = *x.q.to_rotation_matrix().matrix();
            x.p = -(r * geom.p_ib);
            if let InitKind::Moving { v_fwd } = kind {
                // The IMU moves with base_link (the lever arm's ω × p is left to the
                // velocity σ): forward at the wheel speed, in world axes.
                let r_wb = r * r_bi.transpose();
                x.v = r_wb * Vector3::new(v_fwd, 0.0, 0.0);
            }
        }
        let mut aux = Aux {
            gyro: last.gyro,
            // Without the IMU nothing but the map tells the tilt.
            map_tilt_sigma_rad: if stationary || !par.mode.uses_imu() {
                0.0
            } else {
                par.cfg.visual.map_tilt_sigma_deg.to_radians()
            },
            ..Aux::default()
        };
        aux.planar_z0 = (x.p + x.q.to_rotation_matrix() * geom.p_ib).z;
        self.cur = Core {
            t_ns: last.t_ns,
            x,
            p,
            aux,
        };
        // Keep only the initialization sample: the filter starts there.
        while self.imu.len() > 1 {
            self.imu.pop_front();
        }
        self.snaps.clear();
        self.snaps.push_back(self.cur.clone());
        self.phase = Phase::Running;
        self.initialized_at_ns = Some(last.t_ns);
        self.stationary_init = stationary;
        self.moving_init = matches!(kind, InitKind::Moving { .. });
        self.init_wheel.clear();
        self.next_planar_ns = last.t_ns;
        self.after_step();
    }

    // ------------------------------------------------------------------------------
    // Wheel
    // ------------------------------------------------------------------------------

    /// Feeds one encoder sample. In mode `viwo` each interval between two samples gives a
    /// forward-speed/yaw-rate update and a non-holonomic update at its midpoint (and a
    /// zero-velocity update at standstill); in `vo+wheel` it sets the motion input.
    /// Ignored (not counted) in the modes without wheels. A sample not newer than the
    /// previous one is dropped: the tick counters are cumulative, so nothing is lost.
    pub fn push_wheel(&mut self, s: &WheelTicks) -> Result<(), InputError> {
        let kind = MeasurementKind::Wheel;
        let mode = self.par.mode;
        if !(mode.wheel_updates() || mode.wheel_input()) {
            return Ok(());
        }
        if !stamp_ok(s.t_ns) {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::Invalid));
        }
        // A stamp far after the IMU's would become the reference for every later sample
        // and make them all look old: reject it instead.
        if let Some(last) = self.imu.back()
            && s.t_ns > last.t_ns + self.par.max_future_ns
        {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::Future));
        }
        let Some(prev) = self.last_wheel else {
            self.last_wheel = Some(*s);
            return Ok(());
        };
        if s.t_ns == prev.t_ns {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::Duplicate));
        }
        if s.t_ns < prev.t_ns {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::TooOld));
        }
        self.last_wheel = Some(*s);
        let dt = (s.t_ns - prev.t_ns) as f64 * NS;
        let dl = s.left_ticks.saturating_sub(prev.left_ticks);
        let dr = s.right_ticks.saturating_sub(prev.right_ticks);
        let ul = dl as f64 * self.par.m_per_tick / dt;
        let ur = dr as f64 * self.par.m_per_tick / dt;
        if dl != 0 || dr != 0 {
            self.wheel_last_motion_ns = Some(s.t_ns);
            self.wheel_still_since_ns = None;
        } else if self.wheel_still_since_ns.is_none() {
            self.wheel_still_since_ns = Some(prev.t_ns);
        }
        if dt > self.par.cfg.wheel.max_interval_s {
            // Samples were lost: the mean over this long says little about the speed now.
            return Ok(());
        }
        // 20 m/s at the wheel is a counter glitch, not a robot.
        if ul.abs() > 20.0 || ur.abs() > 20.0 {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::Invalid));
        }
        if self.phase != Phase::Running {
            if self.init_wheel.len() >= INIT_WHEEL_CAP {
                self.init_wheel.pop_front();
            }
            let t_mid = prev.t_ns + (s.t_ns - prev.t_ns) / 2;
            self.init_wheel
                .push_back((t_mid, 0.5 * (ul + ur), dl != 0 || dr != 0));
            return Err(self.reject_now(kind, s.t_ns, RejectReason::BeforeInit));
        }
        if mode.wheel_input() {
            let b = self.par.cfg.wheel.track_width_m;
            let rec = Rec {
                // The mean speed over the interval drives the prediction over it.
                t_eff: prev.t_ns,
                t_stamp: s.t_ns,
                kind,
                payload: Payload::WheelInput {
                    v: 0.5 * (ul + ur),
                    w: (ur - ul) / b,
                },
                status: Status::Pending,
            };
            return self.insert_meas(rec);
        }
        let t_mid = prev.t_ns + (s.t_ns - prev.t_ns) / 2;
        let speeds = WheelSpeeds {
            left_m_s: ul,
            right_m_s: ur,
        };
        let first = self.insert_meas(Rec {
            t_eff: t_mid,
            t_stamp: s.t_ns,
            kind,
            payload: Payload::Wheel(speeds),
            status: Status::Pending,
        });
        if self.par.cfg.wheel.nhc {
            let _ = self.insert_meas(Rec {
                t_eff: t_mid,
                t_stamp: s.t_ns,
                kind: MeasurementKind::Nhc,
                payload: Payload::Nhc,
                status: Status::Pending,
            });
        }
        if self.par.cfg.zupt.enabled && self.is_standstill(s.t_ns) {
            let _ = self.insert_meas(Rec {
                t_eff: t_mid,
                t_stamp: s.t_ns,
                kind: MeasurementKind::Zupt,
                payload: Payload::Zupt,
                status: Status::Pending,
            });
        }
        first
    }

    /// Wheels still for the ZUPT window and the bias-corrected gyro mean near zero.
    fn is_standstill(&self, t_ns: i64) -> bool {
        let zc = &self.par.cfg.zupt;
        let window_ns = (zc.window_s * 1e9) as i64;
        let Some(since) = self.wheel_still_since_ns else {
            return false;
        };
        if t_ns - since < window_ns {
            return false;
        }
        let t0 = t_ns - window_ns;
        let mut n = 0usize;
        let mut sum = Vector3::zeros();
        for r in self.imu.iter().rev().take_while(|r| r.t_ns >= t0) {
            n += 1;
            sum += r.gyro;
        }
        n >= 5 && (sum / n as f64 - self.cur.x.bg).norm() <= zc.gyro_max_rad_s
    }

    // ------------------------------------------------------------------------------
    // Visual
    // ------------------------------------------------------------------------------

    /// Feeds one visual pose (absolute or relative per `visual.mode`), stamped at its
    /// image time. Applied at `stamp + time offset`, however late it arrives within the
    /// history.
    pub fn push_visual(&mut self, m: &VisualPose) -> Result<(), InputError> {
        let kind = match self.par.visual_mode {
            VisualMode::Absolute => MeasurementKind::VisualPose,
            VisualMode::Relative => MeasurementKind::VisualDelta,
        };
        let t = m.pose.translation.vector;
        let q = m.pose.rotation.coords;
        let cov_ok = m.covariance.is_none_or(|c| {
            c.iter().all(|v| v.is_finite()) && (0.5 * (c + c.transpose())).cholesky().is_some()
        });
        if !(stamp_ok(m.t_ns)
            && t.iter().all(|v| v.is_finite() && v.abs() < 1e6)
            && q.iter().all(|v| v.is_finite())
            && (q.norm() - 1.0).abs() < 1e-3
            && cov_ok)
        {
            return Err(self.reject_now(kind, m.t_ns, RejectReason::Invalid));
        }
        if self.phase != Phase::Running {
            return Err(self.reject_now(kind, m.t_ns, RejectReason::BeforeInit));
        }
        if self
            .meas
            .iter()
            .any(|r| r.kind == kind && r.t_stamp == m.t_ns)
        {
            return Err(self.reject_now(kind, m.t_ns, RejectReason::Duplicate));
        }
        let offset_ns = (self.cur.x.time_offset_s * 1e9).round() as i64;
        let pose = Isometry3::from_parts(
            m.pose.translation,
            UnitQuaternion::new_normalize(m.pose.rotation.into_inner()),
        );
        self.insert_meas(Rec {
            t_eff: m.t_ns.saturating_add(offset_ns),
            t_stamp: m.t_ns,
            kind,
            payload: Payload::Visual {
                pose,
                cov: m.covariance.map(|c| 0.5 * (c + c.transpose())),
                reset: m.reset,
            },
            status: Status::Pending,
        })
    }

    // ------------------------------------------------------------------------------
    // History and replay
    // ------------------------------------------------------------------------------

    fn insert_meas(&mut self, rec: Rec) -> Result<(), InputError> {
        let (Some(front), Some(last)) = (self.imu.front(), self.imu.back()) else {
            return Err(self.reject_now(rec.kind, rec.t_stamp, RejectReason::BeforeInit));
        };
        let (front, last) = (front.t_ns, last.t_ns);
        if rec.t_eff < front {
            // Older than the start of the filter is "before initialization", not late.
            let reason = if self.initialized_at_ns.is_some_and(|t0| rec.t_eff < t0) {
                RejectReason::BeforeInit
            } else {
                RejectReason::TooOld
            };
            return Err(self.reject_now(rec.kind, rec.t_stamp, reason));
        }
        if rec.t_eff > last + self.par.max_future_ns {
            return Err(self.reject_now(rec.kind, rec.t_stamp, RejectReason::Future));
        }
        if self.meas.len() >= self.meas_cap
            && let Some(old) = self.meas.pop_front()
        {
            self.finalize(&old);
        }
        let pos = self.meas.partition_point(|m| m.t_eff <= rec.t_eff);
        self.meas.insert(pos, rec);
        if rec.t_eff <= last {
            let seg = self.imu.partition_point(|r| r.t_ns <= rec.t_eff) - 1;
            self.run(seg, true);
            self.after_step_keep_output();
        }
        Ok(())
    }

    /// After a replay caused by a measurement: the output at the newest IMU time changed.
    fn after_step_keep_output(&mut self) {
        if !(self.cur.x.is_finite() && eskf::covariance_ok(&self.cur.p, &self.layout)) {
            self.reset();
            return;
        }
        self.output = Some(self.make_output());
    }

    /// Re-runs the filter from IMU sample `from` to the newest one. With `restore`, the
    /// state is reset to the snapshot at `from` and every measurement from that time on
    /// is (re-)applied; without, the current state (already at `from`, with the
    /// measurements at exactly that time applied) is continued.
    fn run(&mut self, from: usize, restore: bool) {
        let Fusion {
            par,
            layout,
            imu,
            snaps,
            meas,
            cur,
            ..
        } = self;
        let t_from = imu[from].t_ns;
        let mut k = if restore {
            *cur = snaps[from].clone();
            meas.partition_point(|m| m.t_eff < t_from)
        } else {
            meas.partition_point(|m| m.t_eff <= t_from)
        };
        let len = imu.len();
        for s in from..len {
            if s > from {
                if s < snaps.len() {
                    snaps[s].clone_from(cur);
                } else {
                    snaps.push_back(cur.clone());
                }
            }
            let a = imu[s];
            let next = imu.get(s + 1).copied();
            while k < meas.len() {
                let te = meas[k].t_eff;
                let in_seg = match next {
                    Some(nx) => te < nx.t_ns,
                    None => te <= a.t_ns,
                };
                if !in_seg {
                    break;
                }
                propagate(par, layout, cur, &a, next.as_ref(), te);
                meas[k].status = apply(par, layout, cur, &a, next.as_ref(), &meas[k]);
                k += 1;
            }
            if let Some(nx) = next {
                propagate(par, layout, cur, &a, Some(&nx), nx.t_ns);
                cur.aux.gyro = nx.gyro;
            }
        }
    }

    // ------------------------------------------------------------------------------
    // Outputs
    // ------------------------------------------------------------------------------

    fn make_output(&self) -> Output {
        let x = &self.cur.x;
        let g = &self.par.geom;
        let r = *x.q.to_rotation_matrix().matrix();
        let r_wb = r * g.r_bi.transpose();
        let mut p_b = x.p + r * g.p_ib;
        let (v_b, w_b) = if self.par.mode.wheel_input() {
            let (v, w) = self.cur.aux.kin_input;
            (Vector3::new(v, 0.0, 0.0), Vector3::new(0.0, 0.0, w))
        } else if self.par.mode.uses_imu() {
            models::base_twist(x, g, &self.cur.aux.gyro)
        } else {
            (r_wb.transpose() * x.v, Vector3::zeros())
        };
        let mut q_wb = UnitQuaternion::from_matrix(&r_wb);
        if self.par.cfg.planar.enabled {
            p_b.z = self.cur.aux.planar_z0;
            q_wb = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_of(&r_wb));
        }
        // Pose covariance: δp_B = δp − R[p_IB]× δθ, world rotation error = R δθ.
        let p = &self.cur.p;
        let mut j = SMatrix::<f64, 6, 6>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-r * skew(&g.p_ib)));
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        let p6 = p.fixed_view::<6, 6>(0, 0).into_owned();
        let pose_cov = j * p6 * j.transpose();
        // Twist covariance from the velocity, attitude and gyro-bias errors.
        let mut jt = SMatrix::<f64, 6, 15>::zeros();
        let vl = r.transpose() * x.v;
        jt.fixed_view_mut::<3, 3>(0, IT)
            .copy_from(&(g.r_bi * skew(&vl)));
        jt.fixed_view_mut::<3, 3>(0, IV)
            .copy_from(&(g.r_bi * r.transpose()));
        jt.fixed_view_mut::<3, 3>(0, IBG)
            .copy_from(&(g.r_bi * skew(&g.p_ib)));
        jt.fixed_view_mut::<3, 3>(3, IBG).copy_from(&(-g.r_bi));
        let p15 = p.fixed_view::<15, 15>(0, 0).into_owned();
        let mut twist_cov = jt * p15 * jt.transpose();
        let gs = self.par.wheel_noise.gyro_sample;
        for k in 3..6 {
            twist_cov[(k, k)] += gs * gs;
        }
        Output {
            t_ns: self.cur.t_ns,
            position_m: p_b,
            orientation: q_wb,
            linear_velocity_m_s: v_b,
            angular_velocity_rad_s: w_b,
            velocity_world_m_s: r_wb * v_b,
            pose_covariance: pose_cov,
            twist_covariance: twist_cov,
            slipping: self.cur.aux.slip.active,
            anchored: self.cur.aux.anchored,
            refusing_visual: {
                let n = self.par.cfg.visual.refusing_after_rejections;
                n > 0 && self.cur.aux.pose_rejections_in_row >= n
            },
        }
    }

    /// Counts, calibration, biases, slip: the health report. Counts include the
    /// measurements still in the history with their current decision.
    pub fn health(&self) -> Health {
        let mut counts = self.counts;
        let mut window = Counts::default();
        for m in &self.meas {
            let c: &mut KindCounts = window.of_mut(m.kind);
            match m.status {
                Status::Accepted => c.accepted += 1,
                Status::Rejected(r, _) => c.count(r),
                Status::Pending => {}
            }
        }
        counts.add(&window);
        let x = &self.cur.x;
        let p = &self.cur.p;
        let running = self.phase == Phase::Running;
        let est = |v: f64, idx: Option<usize>| Estimate {
            value: v,
            sigma: idx.filter(|_| running).map(|i| p[(i, i)].max(0.0).sqrt()),
        };
        let l = self.layout;
        let b3 = |v: &Vector3<f64>, base: usize, on: bool| {
            [0, 1, 2].map(|k| est(v[k], on.then_some(base + k)))
        };
        let imu_on = self.par.mode.uses_imu();
        Health {
            t_ns: self.imu.back().map(|r| r.t_ns),
            phase: self.phase,
            initialized_at_ns: self.initialized_at_ns,
            stationary_init: self.stationary_init,
            moving_init: self.moving_init,
            resets: self.resets,
            reanchors: self.cur.aux.reanchors,
            counts,
            slip: self.cur.aux.slip,
            calibration: CalibrationHealth {
                left_radius_scale: est(x.left_scale, l.left_scale),
                right_radius_scale: est(x.right_scale, l.right_scale),
                // b = 1/κ, σ_b = σ_κ / κ² (first order).
                track_width_m: {
                    let e = est(x.inv_track_per_m, l.track);
                    let k = x.inv_track_per_m;
                    Estimate {
                        value: 1.0 / k,
                        sigma: e.sigma.map(|s| s / (k * k)),
                    }
                },
                time_offset_s: est(x.time_offset_s, l.time_offset),
            },
            accel_bias_m_s2: b3(&x.ba, IBA, imu_on),
            gyro_bias_rad_s: b3(&x.bg, IBG, imu_on),
            rejections_dropped: self.rejections_dropped,
        }
    }

    /// Finalizes every measurement still in the history (end of an offline run) so that
    /// the counts and the rejection log are complete.
    pub fn finish(&mut self) {
        while let Some(m) = self.meas.pop_front() {
            self.finalize(&m);
        }
        if let Some(c) = self.imu_candidate.take() {
            self.reject_now(MeasurementKind::Imu, c.t_ns, RejectReason::Future);
        }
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
