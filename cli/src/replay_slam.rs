//! `viwo replay --pipeline` over a log with camera frames: the logged color and depth
//! images, IMU and wheel samples through the daemon's SLAM ⇄ filter closed loop
//! ([`viwo_slam::offline::run`], the code of `viwo eval slam`), as fast as the CPU
//! allows. A bad run from the robot is replayed at the desk with the SLAM in the loop;
//! a `viwod --sim` log also has the simulator's truth, and the APE against it is printed.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use viwo_bus::CameraInfo;
use viwo_core::time::{Clock, MonotonicClock};
use viwo_fusion::{ImuInput, Mode, WheelTicks};
use viwo_record::ros;
use viwo_record::{LogFile, Messages};
use viwo_slam::offline::{self, FrameSource, OfflineOptions, SensorStreams};
use viwo_slam::{Intrinsics, Slam, SlamError, SlamMode};

use viwo_record::compressed::{self as images, Plane, topics};

/// What the first pass over the log found for the SLAM.
#[derive(Debug, Default)]
pub struct CameraScan {
    /// The first camera_info.
    pub info: Option<CameraInfo>,
    /// Stamps of the color images, log order.
    pub color: Vec<u64>,
    /// Stamps of the depth images, log order.
    pub depth: Vec<u64>,
    /// Image messages that could not be decoded.
    pub bad: u64,
}

impl CameraScan {
    /// Notes one message of the first pass.
    pub fn note(&mut self, topic: &str, data: &[u8]) {
        if images::plane_of(topic).is_some() {
            match images::image_stamp(topic, data) {
                Ok((Plane::Color, t)) => self.color.push(t),
                Ok((Plane::Depth, t)) => self.depth.push(t),
                Err(_) => self.bad += 1,
            }
        } else if topic == topics::CAMERA_INFO && self.info.is_none() {
            match ros::decode_camera_info(data) {
                Ok(c) => self.info = Some(c),
                Err(_) => self.bad += 1,
            }
        }
    }

    /// Stamps with both a color and a depth image (an RGB-D frame), in order.
    pub fn frames(&self) -> Vec<u64> {
        let depth: std::collections::HashSet<u64> = self.depth.iter().copied().collect();
        let mut f: Vec<u64> = self
            .color
            .iter()
            .copied()
            .filter(|t| depth.contains(t))
            .collect();
        f.sort_unstable();
        f.dedup();
        f
    }
}

/// The RGB-D frames of a log, read in order in one pass (the log is not held decoded:
/// an hour at 30 fps is 160 GB of pixels).
struct LogFrames<'a> {
    msgs: Messages<'a>,
    path: &'a Path,
    k: Intrinsics,
    t_base_cam: Isometry3<f64>,
    stamps: Vec<u64>,
    next: usize,
    color: Option<(u64, Vec<u8>)>,
    depth: Option<(u64, Vec<u16>)>,
}

impl LogFrames<'_> {
    fn err(&self, what: String) -> SlamError {
        SlamError::Camera(format!("{}: {what}", self.path.display()))
    }
}

impl FrameSource for LogFrames<'_> {
    fn intrinsics(&self) -> Intrinsics {
        self.k
    }
    fn t_base_cam(&self) -> Isometry3<f64> {
        self.t_base_cam
    }
    fn len(&self) -> usize {
        self.stamps.len()
    }
    fn read(
        &mut self,
        i: usize,
        rgb: &mut Vec<u8>,
        depth: &mut Vec<u16>,
    ) -> Result<i64, SlamError> {
        if i < self.next || i >= self.stamps.len() {
            return Err(self.err(format!(
                "frame {i} asked for after frame {} (the log is read once, in order)",
                self.next
            )));
        }
        let want = self.stamps[i];
        loop {
            let have_color = self.color.as_ref().is_some_and(|c| c.0 == want);
            let have_depth = self.depth.as_ref().is_some_and(|d| d.0 == want);
            if have_color && have_depth {
                let (_, c) = self.color.take().unwrap_or_default();
                let (_, d) = self.depth.take().unwrap_or_default();
                *rgb = c;
                *depth = d;
                self.next = i + 1;
                return i64::try_from(want).map_err(|_| self.err("stamp out of range".into()));
            }
            let Some(m) = self.msgs.next() else {
                return Err(self.err(format!(
                    "the log ended before frame {i} at {:.3} s",
                    want as f64 * 1e-9
                )));
            };
            let topic = m.topic();
            let Some(plane) = images::plane_of(topic) else {
                continue;
            };
            // The first pass read these stamps: an image that fails now was not a frame.
            match images::image_stamp(topic, m.data()) {
                Ok((_, t)) if t == want => {}
                _ => continue,
            }
            let (w, h) = (self.k.width, self.k.height);
            let at = |e: images::CodecError| {
                self.err(format!("image at {:.3} s: {e}", want as f64 * 1e-9))
            };
            match plane {
                Plane::Color => {
                    let mut px = Vec::new();
                    images::decode_color(topic, m.data(), w, h, &mut px).map_err(at)?;
                    self.color = Some((want, px));
                }
                Plane::Depth => {
                    let mut d = Vec::new();
                    images::decode_depth(topic, m.data(), w, h, &mut d).map_err(at)?;
                    self.depth = Some((want, d));
                }
            }
        }
    }
}

/// The SLAM part of `viwo replay --pipeline`.
pub struct SlamReplay<'a> {
    /// The log.
    pub log: &'a LogFile,
    /// The daemon configuration ([slam], [tf], [fusion]).
    pub cfg: &'a viwod::Config,
    /// The filter configuration the daemon would run.
    pub filter: viwo_fusion::FusionConfig,
    /// IMU and wheel inputs, log order.
    pub imu: Vec<ImuInput>,
    /// See `imu`.
    pub wheel: Vec<WheelTicks>,
    /// The simulator's base_link truth (IMU samples), if the log has it.
    pub truth: Vec<(i64, Isometry3<f64>)>,
    /// The live SLAM's camera poses from the log (`/viwo/visual_pose`).
    pub live: Vec<(u64, [f64; 3], [f64; 4])>,
    /// Write the SLAM's `T_map_base` per frame here (TUM).
    pub slam_out: Option<&'a PathBuf>,
    /// Save the map here (SQLite, as the daemon's map_db).
    pub map: Option<&'a PathBuf>,
}

impl SlamReplay<'_> {
    /// The replayed SLAM's camera poses against the live run's at the frames both
    /// tracked (the live SLAM saw every frame, the log may hold one in N; both maps
    /// start at their first frame).
    fn compare_live(
        &self,
        replayed: &[(i64, Isometry3<f64>)],
        frames: &[offline::FrameLog],
        t_base_cam: Isometry3<f64>,
        out: &mut impl Write,
    ) -> Result<()> {
        let tracked: std::collections::HashSet<i64> = frames
            .iter()
            .filter(|f| f.status == viwo_slam::TrackingStatus::Tracking)
            .map(|f| f.t_ns)
            .collect();
        let live: std::collections::HashMap<i64, ([f64; 3], [f64; 4])> = self
            .live
            .iter()
            .map(|(t, p, q)| (*t as i64, (*p, *q)))
            .collect();
        let (mut n, mut sum2, mut max_dp, mut max_da) = (0usize, 0.0, 0.0f64, 0.0f64);
        for (t, base) in replayed {
            let Some((p, q)) = live.get(t) else { continue };
            if !tracked.contains(t) {
                continue;
            }
            let cam = base * t_base_cam;
            let dp = (cam.translation.vector - Vector3::from(*p)).norm();
            let lq =
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
            let da = cam.rotation.angle_to(&lq);
            sum2 += dp * dp;
            max_dp = max_dp.max(dp);
            max_da = max_da.max(da);
            n += 1;
        }
        if n == 0 {
            writeln!(
                out,
                "vs the live SLAM: no frame tracked by both ({} live poses in the log)",
                self.live.len()
            )?;
        } else {
            writeln!(
                out,
                "vs the live SLAM: {n} frames tracked by both, position difference rms {:.4} m, \
                 max {:.4} m, max rotation difference {:.3}°",
                (sum2 / n as f64).sqrt(),
                max_dp,
                max_da.to_degrees()
            )?;
        }
        Ok(())
    }
}

/// The simulator truth of an IMU sample as `T_world_base`.
pub fn truth_pose(t: &viwo_bus::SimTruth) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(Vector3::from(t.position_m)),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), t.yaw_rad),
    )
}

impl SlamReplay<'_> {
    /// Runs the closed loop over the RGB-D frames at `stamps` ([`CameraScan::frames`])
    /// with the camera `info` and prints the summary.
    pub fn run(
        &self,
        info: Option<&CameraInfo>,
        stamps: Vec<u64>,
        out: &mut impl Write,
    ) -> Result<()> {
        let path = self.log.path();
        let Some(info) = info else {
            bail!(
                "{}: camera images but no {}: the SLAM needs the intrinsics",
                path.display(),
                topics::CAMERA_INFO
            );
        };
        if stamps.is_empty() {
            bail!(
                "{}: no RGB-D frame (a color and a depth image with the same stamp)",
                path.display()
            );
        }
        if self.imu.is_empty() {
            bail!(
                "{}: no /viwo/imu samples: the closed loop needs the IMU stream",
                path.display()
            );
        }
        // The log's depth unit exactly (camera_info carries it as f32).
        let k = Intrinsics {
            depth_scale_m: ros::DEPTH_UNIT_M,
            ..viwod::convert::intrinsics_of(info)?
        };
        let t_base_cam = self
            .cfg
            .slam_base_cam()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut slam_cfg = self.cfg.slam.clone();
        slam_cfg.map_db = self.map.cloned();
        if slam_cfg.mode == SlamMode::Localization && slam_cfg.map_db.is_none() {
            bail!("[slam] mode = \"localization\" needs the map: give --map MAP.db");
        }
        let mode = match self.filter.mode {
            m @ (Mode::Vo | Mode::VoWheel | Mode::Viwo) => m,
            other => {
                eprintln!(
                    "viwo: the filter mode {other} takes no visual poses: replaying the SLAM \
                     with viwo"
                );
                Mode::Viwo
            }
        };
        let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
        let mut slam = Slam::new(slam_cfg, k, t_base_cam, Some(clock.clone()))?;
        let mut frames = LogFrames {
            msgs: self.log.messages()?,
            path,
            k,
            t_base_cam,
            stamps,
            next: 0,
            color: None,
            depth: None,
        };
        let total = frames.stamps.len();
        let bar = indicatif::ProgressBar::new(total as u64);
        let t0 = clock.now_ns();
        let r = offline::run(
            &mut frames,
            &SensorStreams {
                imu: &self.imu,
                wheel: &self.wheel,
            },
            &mut slam,
            &self.filter,
            mode,
            &OfflineOptions::default(),
            &mut |done, _| {
                bar.set_position(done as u64);
                std::ops::ControlFlow::Continue(())
            },
        )
        .with_context(|| format!("replaying the SLAM over {}", path.display()))?;
        bar.finish_and_clear();
        let wall = clock.secs_since(t0);
        if self.map.is_some() {
            slam.save()?;
        }
        if let Some(p) = self.slam_out {
            viwo_slam::map::write_tum(p, &r.slam_trajectory)?;
        }
        let s = &r.stats;
        let ms = r.frame_ms.iter().sum::<f64>() / r.frame_ms.len().max(1) as f64;
        writeln!(
            out,
            "slam ({mode}): {} RGB-D frames, tracked {} ({:.1} %), lost {}; {} keyframes, \
             loops {} accepted of {} hypotheses; SLAM {ms:.2} ms/frame, whole replay {wall:.2} s; \
             visual poses accepted {}, rejected {}",
            s.frames,
            s.tracked,
            100.0 * s.tracked as f64 / s.frames.max(1) as f64,
            s.lost,
            s.keyframes,
            r.loops_accepted(),
            s.loop_hypotheses,
            r.visual_accepted,
            r.visual_rejected
        )?;
        if let Some(p) = self.slam_out {
            writeln!(out, "wrote {} (T_map_base per frame)", p.display())?;
        }
        if let Some(m) = self.map {
            writeln!(out, "map: {} ({} keyframes)", m.display(), s.keyframes)?;
        }
        if !self.live.is_empty() {
            self.compare_live(&r.slam_trajectory, &r.frames, t_base_cam, out)?;
        }
        if !self.truth.is_empty() {
            let gt = crate::slam_cmd::trajectory("sim truth", &self.truth);
            for (name, est) in [("slam", &r.slam_trajectory), ("fused", &r.fused_trajectory)] {
                let e = crate::slam_cmd::trajectory(name, est);
                match crate::slam_cmd::ape(&gt, &e) {
                    Ok((a, how)) => writeln!(
                        out,
                        "APE vs the simulator's truth: {name:<5} rmse {:.4} m, max {:.4} m \
                         ({} pairs, {how} aligned)",
                        a.stats.rmse,
                        a.stats.max,
                        a.errors.len()
                    )?,
                    Err(e) => writeln!(out, "APE vs the simulator's truth: {name}: {e}")?,
                }
            }
        }
        Ok(())
    }
}
