//! The closed loop SLAM ⇄ VIWO filter over a recorded or simulated run, as the daemon
//! runs it, as fast as the CPU allows (behind `viwo eval slam`, the tests and the
//! benchmarks).
//!
//! Per frame, in arrival order:
//!
//! 1. the IMU and encoder samples up to the image time go into the filter;
//! 2. the filter's `odom_combined` at the image time (interpolated between its two
//!    outputs around it) is the motion guess of [`Slam::process_frame_guess`]; it gates
//!    the camera only once the filter is anchored to the map and sure of its pose
//!    ([`OdomGuess::from_filter`], the daemon's rule too);
//! 3. a tracked SLAM pose (`T_map_camera` with its covariance) goes back into the filter
//!    as an absolute visual update, stamped at the image time — the paper's loop.
//!
//! The mode decides what the filter does with the samples ([`viwo_fusion::Mode`]):
//! `viwo` (IMU prediction, wheel and non-holonomic updates), `vo+wheel` (wheel kinematics
//! drive the prediction, no IMU: the paper's RTAB-Map baseline) and `vo` (constant
//! velocity: the guess is the last motion). The SLAM code is the same in every mode.
//!
//! Two trajectories come out, both causal (what a realtime system would have published
//! at each frame): the SLAM's corrected `T_map_base` and the filter's output right after
//! the frame's update, put in the map frame with the SLAM's `T_map_odom`.

use std::ops::ControlFlow;

use nalgebra::Isometry3;
use viwo_fusion::{Fusion, FusionConfig, ImuInput, Mode, VisualMode, VisualPose, WheelTicks};

use crate::camera::{Intrinsics, RgbdView};
use crate::config::SlamConfig;
use crate::dataset::Dataset;
use crate::error::SlamError;
use crate::geometry::interpolate;
use crate::slam::{FrameResult, LinkEvent, OdomGuess, Slam, SlamStats, TrackingStatus};

/// Frames of a run, read one at a time into caller buffers (a dataset on disk, or a
/// renderer in the tests).
pub trait FrameSource {
    /// The camera.
    fn intrinsics(&self) -> Intrinsics;
    /// `T_base_link_camera` (optical frame).
    fn t_base_cam(&self) -> Isometry3<f64>;
    /// Rolling-shutter readout of the colour image, s, if the source knows it.
    fn readout_s(&self) -> Option<f64> {
        None
    }
    /// Number of frames.
    fn len(&self) -> usize;
    /// Whether there are no frames.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Reads frame `i` (RGB8 and depth in `depth_scale_m` units, resized to fit) and
    /// returns its image time, ns.
    fn read(&mut self, i: usize, rgb: &mut Vec<u8>, depth: &mut Vec<u16>)
    -> Result<i64, SlamError>;
}

/// `cfg` with the source's rolling-shutter readout where `cfg` leaves it unset.
pub fn config_for(cfg: &SlamConfig, src: &dyn FrameSource) -> SlamConfig {
    let mut c = cfg.clone();
    if let Some(r) = src.readout_s() {
        c.tracking.readout_s.get_or_insert(r);
    }
    c
}

impl FrameSource for Dataset {
    fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }
    fn t_base_cam(&self) -> Isometry3<f64> {
        self.t_base_cam
    }
    fn readout_s(&self) -> Option<f64> {
        self.readout_s
    }
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn read(
        &mut self,
        i: usize,
        rgb: &mut Vec<u8>,
        depth: &mut Vec<u16>,
    ) -> Result<i64, SlamError> {
        self.read_frame(i, rgb, depth)?;
        Ok(self.frames[i].t_ns)
    }
}

/// The IMU and encoder streams of a run, each in time order.
#[derive(Debug, Clone, Copy, Default)]
pub struct SensorStreams<'a> {
    /// IMU samples (IMU frame).
    pub imu: &'a [ImuInput],
    /// Encoder samples (cumulative ticks).
    pub wheel: &'a [WheelTicks],
}

/// Options of an offline run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OfflineOptions {
    /// Process every n-th frame (1 = all; the daemon's `max_rate_hz` does the same).
    pub frame_step: usize,
    /// Stop after this many processed frames.
    pub max_frames: Option<usize>,
}

impl OfflineOptions {
    /// The frame step and how many of `n` frames a run processes.
    fn frames_of(&self, n: usize) -> (usize, usize) {
        let step = self.frame_step.max(1);
        let total = n.div_ceil(step);
        (step, self.max_frames.map_or(total, |m| total.min(m)))
    }
}

impl Default for OfflineOptions {
    fn default() -> Self {
        OfflineOptions {
            frame_step: 1,
            max_frames: None,
        }
    }
}

/// What an offline run produced.
#[derive(Debug, Clone)]
pub struct OfflineRun {
    /// The filter mode that ran.
    pub mode: Mode,
    /// SLAM's `T_map_base` at every processed frame (tracked: the SLAM pose; lost: the
    /// odometry carried on from the last tracked pose), by image time.
    pub slam_trajectory: Vec<(i64, Isometry3<f64>)>,
    /// The filter's output just after each frame's update, map frame.
    pub fused_trajectory: Vec<(i64, Isometry3<f64>)>,
    /// The same in the filter's own frame (odom, REP-105): what a navigation stack
    /// gets, which must stay continuous when the map jumps.
    pub odom_trajectory: Vec<(i64, Isometry3<f64>)>,
    /// The optimized keyframe trajectory at the end (`T_map_base`).
    pub keyframes: Vec<(i64, Isometry3<f64>)>,
    /// Every loop closure / proximity link event.
    pub links: Vec<LinkEvent>,
    /// Edges of the pose graph at the end.
    pub graph_edges: usize,
    /// SLAM counters.
    pub stats: SlamStats,
    /// Visual poses the filter applied / rejected.
    pub visual_accepted: u64,
    /// Visual poses the filter rejected (gate, too old, …).
    pub visual_rejected: u64,
    /// Per processed frame: what the SLAM reported and the odometry guess it had.
    pub frames: Vec<FrameLog>,
    /// Per-frame SLAM processing times (extract, track, back end summed), ms, if the SLAM
    /// has a clock.
    pub frame_ms: Vec<f64>,
    /// The progress callback stopped the run before the last frame (everything above
    /// covers the frames processed until then).
    pub interrupted: bool,
}

/// One processed frame of an offline run.
#[derive(Debug, Clone, Copy)]
pub struct FrameLog {
    /// Image time, ns.
    pub t_ns: i64,
    /// Tracking state.
    pub status: TrackingStatus,
    /// PnP inliers.
    pub inliers: usize,
    /// The fused odometry `T_odom_base` given as motion guess.
    pub odom: Option<Isometry3<f64>>,
    /// The map pose jumped.
    pub jumped: bool,
    /// Loop closures (appearance) accepted at this frame.
    pub loops_accepted: u32,
    /// Proximity links accepted at this frame.
    pub proximity_accepted: u32,
}

impl OfflineRun {
    /// An empty run of `mode` with room for `total` frames.
    fn with_capacity(mode: Mode, total: usize) -> OfflineRun {
        OfflineRun {
            mode,
            slam_trajectory: Vec::with_capacity(total),
            fused_trajectory: Vec::with_capacity(total),
            odom_trajectory: Vec::with_capacity(total),
            keyframes: Vec::new(),
            links: Vec::new(),
            graph_edges: 0,
            stats: SlamStats::default(),
            visual_accepted: 0,
            visual_rejected: 0,
            frames: Vec::with_capacity(total),
            frame_ms: Vec::with_capacity(total),
            interrupted: false,
        }
    }

    /// Records what the SLAM reported for the frame at `t_ns` (with the guess it had).
    fn record_frame(&mut self, t_ns: i64, r: &FrameResult, odom: Option<Isometry3<f64>>) {
        self.frame_ms
            .push(r.timings.extract_ms + r.timings.track_ms + r.timings.backend_ms);
        self.links.extend(r.links.iter().copied());
        self.frames.push(FrameLog {
            t_ns,
            status: r.status,
            inliers: r.inliers,
            odom,
            jumped: r.jumped,
            loops_accepted: r
                .links
                .iter()
                .filter(|l| l.accepted && l.kind == "loop")
                .count() as u32,
            proximity_accepted: r
                .links
                .iter()
                .filter(|l| l.accepted && l.kind != "loop")
                .count() as u32,
        });
        if let Some(p) = r.pose_map_base {
            self.slam_trajectory.push((t_ns, p));
        }
    }

    /// Loop closures accepted into the graph.
    pub fn loops_accepted(&self) -> usize {
        self.links
            .iter()
            .filter(|l| l.kind == "loop" && l.accepted)
            .count()
    }
}

/// How far past an image time the feed looks for the filter's next output, ns (the
/// daemon's SLAM thread takes the nearest output within the same 50 ms).
const MAX_LOOKAHEAD_NS: i64 = 50_000_000;

/// Merged IMU/encoder feed in time order (IMU first at equal stamps).
struct Feed<'a> {
    imu: &'a [ImuInput],
    wheel: &'a [WheelTicks],
    i: usize,
    w: usize,
}

impl Feed<'_> {
    /// Pushes every sample stamped ≤ `t_ns`; returns the outputs bracketing `t_ns`.
    fn advance(&mut self, f: &mut Fusion, t_ns: i64, before: &mut Option<(i64, Isometry3<f64>)>) {
        loop {
            let ti = self.imu.get(self.i).map(|s| s.t_ns);
            let tw = self.wheel.get(self.w).map(|s| s.t_ns);
            let next_imu = match (ti, tw) {
                (Some(a), Some(b)) => a <= b,
                (Some(_), None) => true,
                (None, Some(_)) => false,
                (None, None) => return,
            };
            let t = if next_imu { ti } else { tw }.unwrap_or(i64::MAX);
            if t > t_ns {
                return;
            }
            if next_imu {
                // Bad samples are counted by the filter; the run goes on.
                if let Ok(Some(o)) = f.push_imu(&self.imu[self.i]) {
                    *before = Some((o.t_ns, o.pose()));
                }
                self.i += 1;
            } else {
                let _ = f.push_wheel(&self.wheel[self.w]);
                self.w += 1;
            }
        }
    }

    /// Pushes samples until the filter gives an output stamped after `t_ns`.
    fn next_output(&mut self, f: &mut Fusion, t_ns: i64) -> Option<(i64, Isometry3<f64>)> {
        while self.i < self.imu.len() {
            if self.imu[self.i].t_ns > t_ns + MAX_LOOKAHEAD_NS {
                // An initializing filter has no output yet: never run it ahead of the
                // image (its first output, seconds later, is no guess for this frame).
                return None;
            }
            while self.w < self.wheel.len() && self.wheel[self.w].t_ns <= self.imu[self.i].t_ns {
                let _ = f.push_wheel(&self.wheel[self.w]);
                self.w += 1;
            }
            let r = f.push_imu(&self.imu[self.i]);
            self.i += 1;
            if let Ok(Some(o)) = r
                && o.t_ns > t_ns
            {
                return Some((o.t_ns, o.pose()));
            }
        }
        None
    }
}

/// The filter configuration of a closed loop with `slam`: absolute visual poses of the
/// camera optical frame (`extrinsics.base_cam` = the SLAM's `T_base_cam`).
pub fn fusion_config_for(base: &FusionConfig, slam: &Slam, mode: Mode) -> FusionConfig {
    let mut c = base.clone();
    c.mode = mode;
    c.visual.mode = VisualMode::Absolute;
    let t = slam.t_base_cam();
    c.extrinsics.base_cam =
        viwo_fusion::config::Extrinsic::new(t.translation.vector.into(), t.rotation);
    c
}

/// Runs `slam` and the filter in closed loop over `frames` with the IMU and encoder
/// `sensors` (module documentation). `progress(done, total)` is called after every frame;
/// returning `ControlFlow::Break` ends the run there (`OfflineRun::interrupted`), with the
/// outputs of the frames done (a Ctrl-C keeps what was computed).
pub fn run(
    frames: &mut dyn FrameSource,
    sensors: &SensorStreams<'_>,
    slam: &mut Slam,
    fusion: &FusionConfig,
    mode: Mode,
    opts: &OfflineOptions,
    progress: &mut dyn FnMut(usize, usize) -> ControlFlow<()>,
) -> Result<OfflineRun, SlamError> {
    let k = frames.intrinsics();
    if k != *slam.intrinsics() {
        return Err(SlamError::Camera(format!(
            "the frames' camera {k:?} is not the SLAM's {:?}",
            slam.intrinsics()
        )));
    }
    if sensors.imu.is_empty() {
        if mode != Mode::Vo {
            return Err(SlamError::Fusion(format!(
                "mode {mode} needs the IMU stream (only vo runs on the camera alone)"
            )));
        }
        return run_camera_only(frames, slam, opts, progress);
    }
    let cfg = fusion_config_for(fusion, slam, mode);
    // The odometry gates the camera only where it carries the IMU (Slam::set_prior_gate).
    slam.set_prior_gate(mode.uses_imu());
    slam.set_wheeled_base(mode.wheel_updates() || mode.wheel_input());
    let mut f = Fusion::new(&cfg).map_err(|e| SlamError::Fusion(e.to_string()))?;
    let mut feed = Feed {
        imu: sensors.imu,
        wheel: sensors.wheel,
        i: 0,
        w: 0,
    };
    let (step, total) = opts.frames_of(frames.len());
    let mut out = OfflineRun::with_capacity(mode, total);
    let (mut rgb, mut depth) = (Vec::new(), Vec::new());
    let mut before: Option<(i64, Isometry3<f64>)> = None;
    for done in 0..total {
        let t = frames.read(done * step, &mut rgb, &mut depth)?;
        feed.advance(&mut f, t, &mut before);
        // odom_combined at the image time: between the last output before it and the
        // next one (at most one IMU period of look-ahead, as the daemon's buffer).
        let odom = match (before, f.output().map(|o| (o.t_ns, o.pose()))) {
            (Some((ta, a)), _) if ta == t => Some(a),
            (Some((ta, a)), _) => {
                let nxt = feed.next_output(&mut f, ta);
                match nxt {
                    Some((tb, b)) if tb > ta => {
                        before = Some((tb, b));
                        Some(interpolate(&a, &b, (t - ta) as f64 / (tb - ta) as f64))
                    }
                    _ => Some(a),
                }
            }
            (None, o) => o.map(|x| x.1),
        };
        let view = RgbdView {
            t_ns: t,
            rgb: &rgb,
            depth: &depth,
        };
        // Whether the guess may gate the camera: the filter's newest state (at most one
        // IMU period after the image) decides, by the rule the daemon uses too.
        slam.set_filter_refusing(f.output().is_some_and(|o| o.refusing_visual));
        let guess = odom.map(|pose| match f.output() {
            Some(o) => OdomGuess::from_filter(pose, o.anchored, &o.pose_covariance),
            None => OdomGuess { pose, prior: false },
        });
        let r = slam.process_frame_guess(&view, guess.as_ref())?;
        out.record_frame(t, &r, odom);
        if r.status == TrackingStatus::Tracking
            && let Some(p) = r.pose_map_camera
        {
            // In the filter's frame: a loop closure moves T_map_odom, not the odometry.
            let v = VisualPose {
                t_ns: t,
                pose: p,
                covariance: Some(r.covariance),
                reset: r.jumped,
            };
            let _ = f.push_visual(&v.in_odom_frame(&r.map_to_odom));
        }
        if let Some((tn, p)) = feed.next_output(&mut f, t) {
            // The filter's frame is the map once anchored; T_map_odom carries what the
            // SLAM corrected since (loop closures it has not followed).
            if r.status != TrackingStatus::NotLocalized {
                out.fused_trajectory.push((tn, r.map_to_odom * p));
                out.odom_trajectory.push((tn, p));
            }
            before = Some((tn, p));
        }
        if progress(done + 1, total).is_break() {
            out.interrupted = done + 1 < total;
            break;
        }
    }
    f.finish();
    let h = f.health();
    out.visual_accepted = h.counts.visual_pose.accepted;
    out.visual_rejected = h.counts.visual_pose.rejected();
    out.keyframes = slam.keyframe_trajectory();
    out.graph_edges = slam.graph().edges.len();
    out.stats = slam.stats();
    Ok(out)
}

/// `vo` on the camera alone (a dataset without IMU, such as TUM RGB-D's): no filter; the
/// SLAM's own constant-velocity motion model is the guess. The fused trajectory is the
/// SLAM's (there is nothing to fuse).
fn run_camera_only(
    frames: &mut dyn FrameSource,
    slam: &mut Slam,
    opts: &OfflineOptions,
    progress: &mut dyn FnMut(usize, usize) -> ControlFlow<()>,
) -> Result<OfflineRun, SlamError> {
    slam.set_prior_gate(false);
    slam.set_motion_gate(true);
    let (step, total) = opts.frames_of(frames.len());
    let mut out = OfflineRun::with_capacity(Mode::Vo, total);
    let (mut rgb, mut depth) = (Vec::new(), Vec::new());
    for done in 0..total {
        let t = frames.read(done * step, &mut rgb, &mut depth)?;
        let view = RgbdView {
            t_ns: t,
            rgb: &rgb,
            depth: &depth,
        };
        let r = slam.process_frame(&view, None)?;
        out.record_frame(t, &r, None);
        if progress(done + 1, total).is_break() {
            out.interrupted = done + 1 < total;
            break;
        }
    }
    out.fused_trajectory = out.slam_trajectory.clone();
    out.keyframes = slam.keyframe_trajectory();
    out.graph_edges = slam.graph().edges.len();
    out.stats = slam.stats();
    Ok(out)
}
