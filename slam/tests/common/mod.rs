//! Shared helpers of the SLAM tests, examples and benchmarks: the simulated robot
//! (viwo-sim's renderer, Hi226 and STM32 models on one ground truth) as a
//! [`FrameSource`] plus IMU/encoder streams, and APE through viwo-eval.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use viwo_eval::Trajectory;
use viwo_fusion::{FusionConfig, ImuInput, Mode, WheelTicks};
use viwo_sim::camera::{CameraSimConfig, base_to_optical};
use viwo_sim::imu::{Hi226Model, Hi226SimConfig};
use viwo_sim::motion::Motion;
use viwo_sim::render::{FrameRequest, Renderer};
use viwo_sim::runs::ScriptedRun;
use viwo_sim::stm32::{Stm32Model, Stm32Output, Stm32SimConfig};
use viwo_sim::world::{World, WorldName};
use viwo_slam::offline::{self, FrameSource, OfflineOptions, OfflineRun};
use viwo_slam::{Distortion, Intrinsics, SlamConfig, SlamError};

/// Host-time origin of simulated runs (keeps stamps away from 0).
pub const T0_NS: i64 = 1_000_000_000_000;

pub fn ns(t_s: f64) -> i64 {
    T0_NS + (t_s * 1e9).round() as i64
}

/// The simulated D435 as the SLAM's intrinsics.
pub fn intrinsics(cam: &CameraSimConfig) -> Intrinsics {
    let c = cam.intrinsics;
    Intrinsics {
        width: c.width,
        height: c.height,
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
        depth_scale_m: 0.001,
        distortion: viwo_slam::Distortion::None,
    }
}

/// Frames rendered on the fly from a motion in a world.
pub struct SimFrames {
    pub world: World,
    pub motion: Arc<dyn Motion>,
    pub cam: CameraSimConfig,
    pub renderer: Renderer,
    pub n: usize,
}

impl SimFrames {
    pub fn new(world: WorldName, motion: Arc<dyn Motion>, duration_s: f64, seed: u64) -> SimFrames {
        let cam = CameraSimConfig::default();
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(2);
        let renderer = Renderer::new(cam, seed.wrapping_add(4))
            .unwrap()
            .with_threads(threads);
        let half = 0.5 * cam.readout_s;
        let mut n = 0u64;
        while (cam.frame_time_ns(n) as f64) * 1e-9 + half <= duration_s {
            n += 1;
        }
        SimFrames {
            world: World::named(world),
            motion,
            cam,
            renderer,
            n: n as usize,
        }
    }

    /// Ground-truth base pose at frame `i`'s stamp.
    pub fn stamp_s(&self, i: usize) -> f64 {
        self.cam.frame_time_ns(i as u64) as f64 * 1e-9
    }
}

impl FrameSource for SimFrames {
    fn intrinsics(&self) -> Intrinsics {
        intrinsics(&self.cam)
    }
    fn t_base_cam(&self) -> Isometry3<f64> {
        base_to_optical(&self.cam.mount)
    }
    fn readout_s(&self) -> Option<f64> {
        Some(self.cam.readout_s)
    }
    fn len(&self) -> usize {
        self.n
    }
    fn read(
        &mut self,
        i: usize,
        rgb: &mut Vec<u8>,
        depth: &mut Vec<u16>,
    ) -> Result<i64, SlamError> {
        let px = self.cam.intrinsics.pixels();
        rgb.resize(px * 3, 0);
        depth.resize(px, 0);
        let req = FrameRequest::from_motion(&self.cam, self.motion.as_ref(), i as u64);
        self.renderer
            .render_into(&self.world, &req, rgb, depth)
            .map_err(|e| SlamError::Camera(e.to_string()))?;
        Ok(T0_NS + self.cam.frame_time_ns(i as u64) as i64)
    }
}

/// TUM Freiburg 1's plumb-bob coefficients.
pub const FR1: [f64; 5] = [0.2624, -0.9531, -0.0054, 0.0026, 1.1633];

/// The pinhole frames of `inner` as a lens with `lens` would see them; `model` is what
/// the SLAM is told.
pub struct Distorted {
    pub inner: SimFrames,
    lens: Intrinsics,
    model: Intrinsics,
    /// Ideal pixel of every observed pixel of `lens`.
    map: Vec<[f32; 2]>,
    rgb: Vec<u8>,
    depth: Vec<u16>,
}

impl Distorted {
    pub fn new(inner: SimFrames, told: bool) -> Distorted {
        let pin = inner.intrinsics();
        let lens = Intrinsics {
            distortion: Distortion::PlumbBob(FR1),
            ..pin
        };
        let map = lens.undistortion_map().unwrap();
        Distorted {
            inner,
            lens,
            model: if told { lens } else { pin },
            map,
            rgb: Vec::new(),
            depth: Vec::new(),
        }
    }
}

impl FrameSource for Distorted {
    fn intrinsics(&self) -> Intrinsics {
        self.model
    }
    fn t_base_cam(&self) -> Isometry3<f64> {
        self.inner.t_base_cam()
    }
    fn readout_s(&self) -> Option<f64> {
        self.inner.readout_s()
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn read(
        &mut self,
        i: usize,
        rgb: &mut Vec<u8>,
        depth: &mut Vec<u16>,
    ) -> Result<i64, SlamError> {
        let t = self.inner.read(i, &mut self.rgb, &mut self.depth)?;
        let (w, h) = (self.lens.width as usize, self.lens.height as usize);
        rgb.clear();
        rgb.resize(w * h * 3, 0);
        depth.clear();
        depth.resize(w * h, 0);
        for (o, [u, v]) in self.map.iter().enumerate() {
            let (u, v) = (f64::from(*u), f64::from(*v));
            if u < 0.0 || v < 0.0 || u > (w - 2) as f64 || v > (h - 2) as f64 {
                continue;
            }
            // Colour bilinear, depth nearest (no mixing across depth edges).
            let (x0, y0) = (u.floor() as usize, v.floor() as usize);
            let (fx, fy) = (u - x0 as f64, v - y0 as f64);
            for c in 0..3 {
                let p = |x: usize, y: usize| f64::from(self.rgb[(y * w + x) * 3 + c]);
                let val = p(x0, y0) * (1.0 - fx) * (1.0 - fy)
                    + p(x0 + 1, y0) * fx * (1.0 - fy)
                    + p(x0, y0 + 1) * (1.0 - fx) * fy
                    + p(x0 + 1, y0 + 1) * fx * fy;
                rgb[o * 3 + c] = val.round() as u8;
            }
            depth[o] = self.depth[v.round() as usize * w + u.round() as usize];
        }
        Ok(t)
    }
}

/// IMU and encoder streams of the simulated robot over `duration_s` (true stamps).
pub fn sensors(
    motion: &Arc<dyn Motion>,
    duration_s: f64,
    seed: u64,
) -> (Vec<ImuInput>, Vec<WheelTicks>) {
    let imu_cfg = Hi226SimConfig::default();
    let g = imu_cfg.gravity_m_s2;
    let mut im = Hi226Model::new(imu_cfg, motion.clone(), seed);
    let mut imu = Vec::new();
    loop {
        let s = im.next_sample();
        if s.t_true_s > duration_s {
            break;
        }
        imu.push(ImuInput {
            t_ns: ns(s.t_true_s),
            gyro_rad_s: s.sol.gyr_dps.map(|v| f64::from(v).to_radians()),
            accel_m_s2: s.sol.acc_g.map(|v| f64::from(v) * g),
        });
    }
    let mut stm = Stm32Model::new(
        Stm32SimConfig::default(),
        motion.clone(),
        seed.wrapping_add(2),
    );
    let mut wheel = Vec::new();
    loop {
        let (t, o) = stm.next_output();
        if t > duration_s {
            break;
        }
        if let Stm32Output::Encoder(s) = o {
            wheel.push(WheelTicks {
                t_ns: ns(s.t_true_s),
                left_ticks: s.ticks[0],
                right_ticks: s.ticks[1],
            });
        }
    }
    (imu, wheel)
}

/// base_link ground truth at `t_s`.
pub fn base_pose(motion: &dyn Motion, t_s: f64) -> Isometry3<f64> {
    let st = motion.state(t_s);
    Isometry3::from_parts(
        Translation3::new(st.x_m, st.y_m, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), st.yaw_rad),
    )
}

pub fn traj_of(name: &str, stamped: &[(i64, Isometry3<f64>)]) -> Trajectory {
    Trajectory::from_stamped_isometries(name, stamped)
}

/// Ground truth at 100 Hz over the run.
pub fn ground_truth(motion: &dyn Motion, duration_s: f64) -> Vec<(i64, Isometry3<f64>)> {
    let n = (duration_s * 100.0).floor() as usize;
    (0..=n)
        .map(|k| {
            let t = k as f64 / 100.0;
            (ns(t), base_pose(motion, t))
        })
        .collect()
}

/// SE(3)-aligned APE RMSE of the translation, m (evo's `ape -a`). A run whose positions
/// lie on one line (the corridor: out and back) has no unique SE(3) alignment; it is
/// aligned at the origin instead (evo's `--align_origin`: the map frame is the first
/// pose's), NaN if even that fails.
pub fn ape_rmse(gt: &[(i64, Isometry3<f64>)], est: &[(i64, Isometry3<f64>)]) -> f64 {
    viwo_eval::metrics::evaluate_ape_translation_se3_or_origin(
        &traj_of("gt", gt),
        &traj_of("est", est),
    )
    .map_or(f64::NAN, |(r, _)| r.stats.rmse)
}

/// One run × mode of the evaluation table.
pub struct Row {
    pub run: ScriptedRun,
    pub mode: Mode,
    pub frames: usize,
    pub ape_slam_m: f64,
    pub ape_fused_m: f64,
    pub ape_keyframes_m: f64,
    pub result: OfflineRun,
}

/// Renders `run` (first `duration_s` seconds, all of it if None) and runs the closed loop
/// in `mode` with `slam_cfg`.
pub fn evaluate(
    run: ScriptedRun,
    mode: Mode,
    duration_s: Option<f64>,
    frame_step: usize,
    slam_cfg: &SlamConfig,
    seed: u64,
) -> Row {
    evaluate_with(
        run,
        mode,
        duration_s,
        frame_step,
        slam_cfg,
        &FusionConfig::default(),
        seed,
    )
}

/// [`evaluate`] with a filter configuration of its own.
pub fn evaluate_with(
    run: ScriptedRun,
    mode: Mode,
    duration_s: Option<f64>,
    frame_step: usize,
    slam_cfg: &SlamConfig,
    fusion_cfg: &FusionConfig,
    seed: u64,
) -> Row {
    let motion: Arc<dyn Motion> = Arc::new(run.path());
    let m = evaluate_motion(
        run.world(),
        motion,
        mode,
        duration_s,
        frame_step,
        slam_cfg,
        fusion_cfg,
        seed,
    );
    Row {
        run,
        mode,
        frames: m.frames,
        ape_slam_m: m.ape_slam_m,
        ape_fused_m: m.ape_fused_m,
        ape_keyframes_m: m.ape_keyframes_m,
        result: m.result,
    }
}

/// One motion × mode, in any world.
pub struct MotionRow {
    pub mode: Mode,
    pub frames: usize,
    pub ape_slam_m: f64,
    pub ape_fused_m: f64,
    pub ape_keyframes_m: f64,
    pub result: OfflineRun,
}

impl MotionRow {
    /// Share of the processed frames the SLAM did not track, %.
    pub fn lost_pct(&self) -> f64 {
        let s = &self.result.stats;
        100.0 * (s.frames - s.tracked) as f64 / s.frames.max(1) as f64
    }
}

/// Renders `motion` in `world` (first `duration_s` seconds, all of it if None) and runs
/// the closed loop in `mode`.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_motion(
    world: WorldName,
    motion: Arc<dyn Motion>,
    mode: Mode,
    duration_s: Option<f64>,
    frame_step: usize,
    slam_cfg: &SlamConfig,
    fusion_cfg: &FusionConfig,
    seed: u64,
) -> MotionRow {
    // A duration past the period runs a looping path (the default loop) for more laps;
    // a path that ends stays at rest at its end.
    let dur = duration_s.unwrap_or_else(|| motion.period_s());
    let mut frames = SimFrames::new(world, motion.clone(), dur, seed);
    let (imu, wheel) = sensors(&motion, dur, seed);
    let clock: Arc<dyn viwo_core::time::Clock> = Arc::new(viwo_core::time::MonotonicClock::new());
    let mut slam = viwo_slam::Slam::new(
        viwo_slam::offline::config_for(slam_cfg, &frames),
        frames.intrinsics(),
        frames.t_base_cam(),
        Some(clock),
    )
    .unwrap();
    let opts = OfflineOptions {
        frame_step,
        max_frames: None,
    };
    let result = offline::run(
        &mut frames,
        &offline::SensorStreams {
            imu: &imu,
            wheel: &wheel,
        },
        &mut slam,
        fusion_cfg,
        mode,
        &opts,
        &mut |_, _| std::ops::ControlFlow::Continue(()),
    )
    .unwrap();
    let gt = ground_truth(motion.as_ref(), dur);
    MotionRow {
        mode,
        frames: result.slam_trajectory.len(),
        ape_slam_m: ape_rmse(&gt, &result.slam_trajectory),
        ape_fused_m: ape_rmse(&gt, &result.fused_trajectory),
        ape_keyframes_m: ape_rmse(&gt, &result.keyframes),
        result,
    }
}

/// A SLAM configuration from a TOML file holding the keys of the daemon's `[slam]`
/// section (a file with a `[slam]` table works too); panics naming the file on an error
/// (the examples' and benchmarks' `--config`).
pub fn slam_config_file(path: &str) -> SlamConfig {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let v: toml::Value = toml::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"));
    v.get("slam")
        .cloned()
        .unwrap_or(v)
        .try_into()
        .unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// The random path of `seed` in `world` (viwo-sim's generator, default limits), lasting
/// at least `seconds`.
pub fn suite_path(world: WorldName, seconds: f64, seed: u64) -> viwo_sim::random_path::RandomPath {
    let cfg = viwo_sim::random_path::RandomPathConfig {
        duration_s: seconds,
        ..Default::default()
    };
    viwo_sim::random_path::generate(&World::named(world), &cfg, seed).unwrap()
}

/// Value at quantile `q` ∈ [0, 1] of `v` (nearest rank), NaN if empty.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s: Vec<f64> = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return f64::NAN;
    }
    let k = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len());
    s[k - 1]
}
