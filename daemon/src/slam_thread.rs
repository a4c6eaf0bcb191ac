//! The SLAM thread: takes the camera's RGB-D frames (read in place in shared memory) and
//! the fused odometry, runs [`viwo_slam::Slam`] with `odom_combined` at the image time as
//! motion guess, and gives the tracked camera pose back to the filter on `visual_pose`
//! (the paper's loop), with the map→odom correction on `tf`.
//!
//! The thread starts the SLAM when the first `camera_info` arrives (the intrinsics come
//! from the camera, not from the config). It never queues frames: when it falls behind,
//! it takes the newest frame and drops the older ones, and `[slam] max_rate_hz` caps the
//! rate below the camera's.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

use nalgebra::{Isometry3, Matrix6};
use viwo_bus::{
    Bus, BusError, CameraInfo, DistortionModel, DynamicTransform, MAX_IMAGE_HEIGHT,
    MAX_IMAGE_WIDTH, Odometry, Publisher, RgbdFrame, SlamStatus, Subscriber, VisualPoseMsg,
};
use viwo_core::component::{Component, Progress};
use viwo_core::tf::frames;
use viwo_core::time::Clock;
use viwo_slam::{
    Distortion, FrameResult, Intrinsics, OdomGuess, RgbdView, Slam, SlamConfig, SlamError,
    TrackingStatus,
};

use crate::tf::transform_msg;

/// How much fused odometry the thread keeps to find the pose at an image time, ns.
const ODOM_HISTORY_NS: i64 = 2_000_000_000;
/// The nearest odometry output may be this far from the image time when the image time
/// is not bracketed (the filter's newest output is older than the image), ns.
const ODOM_MAX_GAP_NS: i64 = 50_000_000;

/// Why the SLAM thread stopped or skipped a frame.
#[derive(Debug, thiserror::Error)]
pub enum SlamThreadError {
    /// The bus.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The SLAM (configuration, map database, frame size).
    #[error("slam: {0}")]
    Slam(#[from] SlamError),
}

/// `T_odom_base` of a bus odometry message.
pub fn odom_pose(o: &Odometry) -> Isometry3<f64> {
    crate::tf::pose_from_xyzw(o.position_m, o.orientation_xyzw)
}

/// The SLAM's intrinsics from the camera's (its lens model included); an error names a
/// distortion model the SLAM does not handle.
pub fn intrinsics_of(c: &CameraInfo) -> Result<Intrinsics, SlamError> {
    let distortion = match DistortionModel::from_u32(c.distortion_model) {
        Some(DistortionModel::None) => Distortion::None,
        Some(DistortionModel::PlumbBob) => Distortion::PlumbBob(c.distortion),
        Some(DistortionModel::InverseBrownConrady) => Distortion::InverseBrownConrady(c.distortion),
        None => {
            return Err(SlamError::Camera(format!(
                "camera_info of {} has distortion model {} (coefficients {:?}), which the \
                 SLAM does not handle (plumb_bob or inverse_brown_conrady)",
                c.device.as_str(),
                c.distortion_model,
                c.distortion
            )));
        }
    };
    let k = Intrinsics {
        width: c.width,
        height: c.height,
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
        depth_scale_m: f64::from(c.depth_scale_m),
        distortion,
    };
    let fits = c.width as usize <= MAX_IMAGE_WIDTH && c.height as usize <= MAX_IMAGE_HEIGHT;
    let problem = if fits {
        k.problem()
    } else {
        Some(format!(
            "image size {}×{}: the bus carries frames up to {MAX_IMAGE_WIDTH}×{MAX_IMAGE_HEIGHT}",
            c.width, c.height
        ))
    };
    match problem {
        None => Ok(k),
        // a logged camera_info (sensor_msgs) has no device name
        Some(p) => Err(SlamError::Camera(match c.device.as_str() {
            "" => format!("camera_info: {p}"),
            d => format!("camera_info of {d}: {p}"),
        })),
    }
}

/// The bus message for a tracked frame (`None` unless the SLAM tracked it: lost frames
/// carry only the odometry's prediction, which must not go back into the filter).
pub fn visual_pose_msg(r: &FrameResult) -> Option<VisualPoseMsg> {
    if r.status != TrackingStatus::Tracking {
        return None;
    }
    let p = r.pose_map_camera?;
    let q = p.rotation.quaternion();
    let c: &Matrix6<f64> = &r.covariance;
    Some(VisualPoseMsg {
        t_host_ns: r.t_ns.max(0) as u64,
        position_m: p.translation.vector.into(),
        orientation_xyzw: [q.i, q.j, q.k, q.w],
        covariance: std::array::from_fn(|i| c[(i / 6, i % 6)]),
        flags: u32::from(r.jumped),
        reserved: 0,
        map_to_odom_position_m: r.map_to_odom.translation.vector.into(),
        map_to_odom_xyzw: {
            let m = r.map_to_odom.rotation.quaternion();
            [m.i, m.j, m.k, m.w]
        },
    })
}

/// The SLAM's guess from a bus odometry message: the pose, and whether it may gate the
/// camera ([`OdomGuess::from_filter`], the rule of the offline closed loop too: only an
/// initialized filter anchored to the map and sure of its pose).
pub fn odom_guess(o: &Odometry) -> OdomGuess {
    let cov = Matrix6::from_row_slice(&o.pose_covariance);
    let initialized = o.flags & Odometry::INITIALIZED != 0;
    let anchored = initialized && o.flags & Odometry::ANCHORED != 0;
    OdomGuess::from_filter(odom_pose(o), anchored, &cov)
}

/// The guess at `t_ns` from outputs in time order: the pose interpolated between the two
/// around it, or the nearest one if it is within [`ODOM_MAX_GAP_NS`]; a prior only if
/// every output it comes from is one.
pub fn odom_at(buf: &VecDeque<(i64, OdomGuess)>, t_ns: i64) -> Option<OdomGuess> {
    let after = buf.partition_point(|(t, _)| *t < t_ns);
    match (
        after.checked_sub(1).and_then(|i| buf.get(i)),
        buf.get(after),
    ) {
        (Some((ta, a)), Some((tb, b))) if tb > ta => Some(OdomGuess {
            pose: viwo_slam::geometry::interpolate(
                &a.pose,
                &b.pose,
                (i128::from(t_ns) - i128::from(*ta)) as f64
                    / (i128::from(*tb) - i128::from(*ta)) as f64,
            ),
            prior: a.prior && b.prior,
        }),
        (_, Some((tb, b))) if tb.saturating_sub(t_ns) <= ODOM_MAX_GAP_NS => Some(*b),
        (Some((ta, a)), None) if t_ns.saturating_sub(*ta) <= ODOM_MAX_GAP_NS => Some(*a),
        _ => None,
    }
}

/// Counters of the thread, logged at stop.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SlamThreadCounts {
    /// Frames given to the SLAM.
    pub processed: u64,
    /// Frames skipped (behind, or over `max_rate_hz`).
    pub skipped: u64,
    /// Frames processed without odometry at their time.
    pub without_odom: u64,
    /// Visual poses published.
    pub published: u64,
    /// Frames refused: their size is not the `camera_info`'s the SLAM started with, or
    /// their stamp is beyond any clock (≥ 2⁶³ ns).
    pub wrong_size: u64,
}

/// The SLAM component.
pub struct SlamThread {
    cfg: SlamConfig,
    t_base_cam: Isometry3<f64>,
    slam: Option<Slam>,
    camera: Subscriber<RgbdFrame>,
    info: Subscriber<CameraInfo>,
    odom: Subscriber<Odometry>,
    visual: Publisher<VisualPoseMsg>,
    tf: Publisher<DynamicTransform>,
    status: Publisher<SlamStatus>,
    clock: Arc<dyn Clock>,
    odom_buf: VecDeque<(i64, OdomGuess)>,
    filter_refusing: bool,
    last_frame_ns: Option<u64>,
    last_status: Option<TrackingStatus>,
    counts: SlamThreadCounts,
    prior_gate: bool,
    wheels: bool,
    interval: StatusInterval,
}

/// What the status report says about the frames since the last one.
#[derive(Debug, Clone, Copy, Default)]
struct StatusInterval {
    since_ns: u64,
    frames: u64,
    frame_ms_sum: f64,
    frame_ms_max: f64,
    pose_age_ms_max: f64,
}

/// Interval of the `slam_status` report, ns.
const STATUS_PERIOD_NS: u64 = 1_000_000_000;

impl std::fmt::Debug for SlamThread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SlamThread")
            .field("counts", &self.counts)
            .finish()
    }
}

impl SlamThread {
    /// A SLAM thread on `bus` for a camera mounted at `t_base_cam` (`T_base_link_camera`
    /// optical frame, the filter's `extrinsics.base_cam`).
    pub fn new(
        bus: &Bus,
        cfg: SlamConfig,
        t_base_cam: Isometry3<f64>,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, SlamThreadError> {
        if let Some(p) = cfg.validate().into_iter().next() {
            return Err(SlamError::Config(p).into());
        }
        Ok(SlamThread {
            cfg,
            t_base_cam,
            slam: None,
            camera: bus.subscriber()?,
            info: bus.subscriber()?,
            odom: bus.subscriber()?,
            visual: bus.publisher()?,
            tf: bus.publisher()?,
            status: bus.publisher()?,
            clock,
            odom_buf: VecDeque::new(),
            filter_refusing: false,
            last_frame_ns: None,
            last_status: None,
            counts: SlamThreadCounts::default(),
            prior_gate: true,
            wheels: true,
            interval: StatusInterval::default(),
        })
    }

    /// Whether the filter's odometry gates the visual solution as a prior
    /// (`viwo_slam::Slam::set_prior_gate`: where the odometry carries the IMU).
    pub fn with_prior_gate(mut self, on: bool) -> Self {
        self.prior_gate = on;
        self
    }

    /// Whether the odometry uses the wheels of a ground robot
    /// (`viwo_slam::Slam::set_wheeled_base`: an unset `[slam.tracking] planar` then holds
    /// the map to the floor). Default true.
    pub fn with_wheeled_base(mut self, wheels: bool) -> Self {
        self.wheels = wheels;
        self
    }

    /// Counters so far.
    pub fn counts(&self) -> SlamThreadCounts {
        self.counts
    }

    fn drain_odom(&mut self) -> Result<(), BusError> {
        while let Some(o) = self.odom.recv_sample()? {
            let t = o.t_host_ns as i64;
            if self.odom_buf.back().is_some_and(|(tb, _)| *tb >= t) {
                continue;
            }
            // The newest output says whether the filter refuses the camera now (the
            // guess at the image time is older than its answer to the last poses).
            self.filter_refusing = o.flags & Odometry::REFUSING_VISUAL != 0;
            self.odom_buf.push_back((t, odom_guess(&o)));
        }
        if let Some(&(newest, _)) = self.odom_buf.back() {
            while self
                .odom_buf
                .front()
                .is_some_and(|(t, _)| newest - t > ODOM_HISTORY_NS)
            {
                self.odom_buf.pop_front();
            }
        }
        Ok(())
    }

    fn start_slam(&mut self) -> Result<(), SlamThreadError> {
        let mut newest = None;
        while let Some(i) = self.info.recv()? {
            newest = Some(i);
        }
        let Some(info) = newest else {
            return Ok(());
        };
        let k = match intrinsics_of(&info) {
            Ok(k) => k,
            Err(e) => {
                // Wait for a camera_info the SLAM can use; the rest of the daemon runs on.
                tracing::error!(error = %e, "camera_info refused; the SLAM waits for a usable one");
                return Ok(());
            }
        };
        if let Some(s) = &self.slam {
            if *s.intrinsics() != k {
                tracing::warn!(
                    ?k,
                    "camera_info changed while mapping; keeping the first intrinsics"
                );
            }
            return Ok(());
        }
        let mut slam = Slam::new(
            self.cfg.clone(),
            k,
            self.t_base_cam,
            Some(self.clock.clone()),
        )?;
        slam.set_prior_gate(self.prior_gate);
        slam.set_wheeled_base(self.wheels);
        tracing::info!(
            mode = ?self.cfg.mode,
            width = k.width,
            height = k.height,
            map = ?self.cfg.map_db,
            "slam started"
        );
        self.slam = Some(slam);
        Ok(())
    }

    fn handle(&mut self, frame: &RgbdFrame) -> Result<(), SlamThreadError> {
        let Some(slam) = self.slam.as_mut() else {
            return Ok(());
        };
        let k = slam.intrinsics();
        if (frame.width, frame.height) != (k.width, k.height) {
            // Counted and reported once a second at most (`report_status`): a camera that
            // changed its mode, or a corrupt frame; the SLAM keeps the map it has.
            if self.counts.wrong_size == 0 {
                tracing::error!(
                    frame_width = frame.width,
                    frame_height = frame.height,
                    camera_info_width = k.width,
                    camera_info_height = k.height,
                    "frame refused: its size is not the camera_info's"
                );
            }
            self.counts.wrong_size += 1;
            return Ok(());
        }
        let Ok(t) = i64::try_from(frame.t_host_ns) else {
            if self.counts.wrong_size == 0 {
                tracing::error!(
                    t_host_ns = frame.t_host_ns,
                    "frame refused: its stamp is beyond any clock"
                );
            }
            self.counts.wrong_size += 1;
            return Ok(());
        };
        let odom = odom_at(&self.odom_buf, t);
        if odom.is_none() {
            self.counts.without_odom += 1;
        }
        let view = RgbdView {
            t_ns: t,
            rgb: frame.rgb(),
            depth: frame.depth(),
        };
        slam.set_filter_refusing(self.filter_refusing);
        let failed_before = slam.stats().checkpoint_errors;
        let r = slam.process_frame_guess(&view, odom.as_ref())?;
        self.counts.processed += 1;
        if slam.stats().checkpoint_errors > failed_before {
            tracing::error!(
                map = ?self.cfg.map_db,
                error = slam.checkpoint_error().unwrap_or(""),
                failed = slam.stats().checkpoint_errors,
                "map checkpoint failed; mapping goes on, the next checkpoint retries"
            );
        }
        if self.last_status != Some(r.status) {
            tracing::info!(status = ?r.status, inliers = r.inliers, "tracking state");
            self.last_status = Some(r.status);
        }
        for l in &r.links {
            tracing::info!(from = l.from, to = l.to, kind = l.kind, inliers = l.inliers,
                accepted = l.accepted, refused_by = ?l.refused_by, "link");
        }
        if let Some(m) = visual_pose_msg(&r) {
            self.visual.publish(&m)?;
            self.counts.published += 1;
            let age_ms = self.clock.now_ns().saturating_sub(frame.t_host_ns) as f64 * 1e-6;
            self.interval.pose_age_ms_max = self.interval.pose_age_ms_max.max(age_ms);
        }
        let ms = r.timings.extract_ms + r.timings.track_ms + r.timings.backend_ms;
        self.interval.frames += 1;
        self.interval.frame_ms_sum += ms;
        self.interval.frame_ms_max = self.interval.frame_ms_max.max(ms);
        if r.status != TrackingStatus::NotLocalized {
            let tf = transform_msg(
                frames::MAP,
                frames::ODOM,
                &r.map_to_odom,
                frame.t_host_ns,
                false,
            );
            self.tf.publish(&DynamicTransform(tf))?;
        }
        tracing::debug!(
            status = ?r.status,
            inliers = r.inliers,
            extract_ms = r.timings.extract_ms,
            track_ms = r.timings.track_ms,
            backend_ms = r.timings.backend_ms,
            "frame"
        );
        Ok(())
    }
}

impl SlamThread {
    /// Publishes `slam_status` once per [`STATUS_PERIOD_NS`].
    fn report_status(&mut self) -> Result<(), BusError> {
        let now = self.clock.now_ns();
        if self.interval.since_ns == 0 {
            self.interval.since_ns = now;
            return Ok(());
        }
        if now < self.interval.since_ns.saturating_add(STATUS_PERIOD_NS) {
            return Ok(());
        }
        let st = self.slam.as_ref().map(Slam::stats).unwrap_or_default();
        let iv = std::mem::replace(
            &mut self.interval,
            StatusInterval {
                since_ns: now,
                ..StatusInterval::default()
            },
        );
        self.status.publish(&SlamStatus {
            t_host_ns: now,
            processed: self.counts.processed,
            skipped: self.counts.skipped,
            refused_frames: self.counts.wrong_size,
            tracked: st.tracked,
            lost: st.lost,
            keyframes: st.keyframes,
            graph_nodes: self
                .slam
                .as_ref()
                .map_or(0, |s| s.graph().poses.len() as u64),
            loops_accepted: st.loops_accepted,
            proximity_accepted: st.proximity_accepted,
            links_refused: st.links_gated + st.links_rejected_by_optimizer,
            optimizations: st.optimizations,
            relocalizations: st.relocalizations,
            published: self.counts.published,
            interval_frames: iv.frames,
            frame_ms_mean: if iv.frames > 0 {
                iv.frame_ms_sum / iv.frames as f64
            } else {
                0.0
            },
            frame_ms_max: iv.frame_ms_max,
            pose_age_ms_max: iv.pose_age_ms_max,
        })?;
        Ok(())
    }
}

impl Component for SlamThread {
    type Error = SlamThreadError;

    fn name(&self) -> &str {
        "slam"
    }

    fn start(&mut self) -> Result<(), SlamThreadError> {
        self.start_slam()
    }

    fn process(&mut self) -> Result<Progress, SlamThreadError> {
        self.camera.wait(Duration::from_millis(50))?;
        self.report_status()?;
        self.drain_odom()?;
        if self.slam.is_none() {
            self.start_slam()?;
        }
        // The newest frame only: older ones are dropped (their memory goes back to the
        // camera as soon as the next one is taken).
        let mut latest = None;
        while let Some(s) = self.camera.recv_sample()? {
            if latest.is_some() {
                self.counts.skipped += 1;
            }
            latest = Some(s);
        }
        let Some(frame) = latest else {
            return Ok(Progress::Idle);
        };
        let min_period_ns = (1e9 / self.cfg.max_rate_hz) as u64;
        if let Some(last) = self.last_frame_ns
            && frame.t_host_ns < last.saturating_add(min_period_ns.saturating_sub(2_000_000))
        {
            self.counts.skipped += 1;
            return Ok(Progress::Worked);
        }
        self.last_frame_ns = Some(frame.t_host_ns);
        // The filter's output at the image time may arrive a few IMU periods after
        // the frame: take what came in meanwhile.
        self.drain_odom()?;
        self.handle(&frame)?;
        Ok(Progress::Worked)
    }

    fn stop(&mut self) {
        if let Some(s) = self.slam.as_mut() {
            let st = s.stats();
            tracing::info!(counts = ?self.counts, stats = ?st, "slam stopping");
            if self.cfg.map_db.is_some()
                && let Err(e) = s.save()
            {
                tracing::error!(error = %e, "the map was not saved");
            }
        }
    }

    fn is_fatal(&self, err: &SlamThreadError) -> bool {
        match err {
            SlamThreadError::Slam(SlamError::Config(_)) => true,
            // A map file that cannot be opened (corrupt, not a map, another format
            // version) is refused once, with its path: retrying on every camera_info
            // cannot help. The rest of the daemon runs on without the SLAM.
            SlamThreadError::Slam(e @ (SlamError::Db { .. } | SlamError::DbFormat { .. })) => {
                self.slam.is_none() && !e.is_retryable()
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64) -> Isometry3<f64> {
        Isometry3::translation(x, 0.0, 0.0)
    }

    fn guess(x: f64, prior: bool) -> OdomGuess {
        OdomGuess { pose: at(x), prior }
    }

    #[test]
    fn odometry_is_interpolated_at_the_image_time() {
        let buf: VecDeque<_> = [
            (0, guess(0.0, false)),
            (10_000_000, guess(1.0, true)),
            (20_000_000, guess(3.0, true)),
        ]
        .into_iter()
        .collect();
        let p = odom_at(&buf, 15_000_000).unwrap();
        assert!((p.pose.translation.x - 2.0).abs() < 1e-12 && p.prior);
        // between an output that is no prior and one that is: no prior
        let p = odom_at(&buf, 5_000_000).unwrap();
        assert!((p.pose.translation.x - 0.5).abs() < 1e-12 && !p.prior);
        let p = odom_at(&buf, 10_000_000).unwrap();
        assert!((p.pose.translation.x - 1.0).abs() < 1e-12);
        // newer than the newest output: the nearest, within the gap
        let p = odom_at(&buf, 40_000_000).unwrap();
        assert!((p.pose.translation.x - 3.0).abs() < 1e-12);
        assert!(odom_at(&buf, 20_000_000 + ODOM_MAX_GAP_NS + 1).is_none());
        assert!(odom_at(&buf, -ODOM_MAX_GAP_NS - 1).is_none());
        assert!(odom_at(&VecDeque::new(), 0).is_none());
        // Stamps at the ends of the range (fuzz/regressions/slam_frames): no overflow.
        assert!(odom_at(&buf, i64::MIN).is_none());
        assert!(odom_at(&buf, i64::MAX).is_none());
        let far: VecDeque<(i64, OdomGuess)> =
            [(i64::MIN, guess(0.0, true)), (i64::MAX, guess(1.0, true))].into();
        let p = odom_at(&far, 0).unwrap();
        assert!((p.pose.translation.x - 0.5).abs() < 1e-9);
    }

    #[test]
    fn only_an_anchored_confident_filter_gates_the_camera() {
        let mut o = Odometry {
            flags: Odometry::INITIALIZED | Odometry::ANCHORED,
            ..Default::default()
        };
        for k in [0, 7, 14, 35] {
            o.pose_covariance[k] = 0.01f64.powi(2);
        }
        assert!(odom_guess(&o).prior);
        // not anchored to the map (its start frame)
        o.flags = Odometry::INITIALIZED;
        assert!(!odom_guess(&o).prior);
        // anchored but unsure of its position (lost the camera for long)
        o.flags = Odometry::INITIALIZED | Odometry::ANCHORED;
        o.pose_covariance[0] = 0.5f64.powi(2);
        assert!(!odom_guess(&o).prior);
        o.pose_covariance[0] = 0.01f64.powi(2);
        // … or of its heading
        o.pose_covariance[35] = 10f64.to_radians().powi(2);
        assert!(!odom_guess(&o).prior);
    }

    #[test]
    fn only_tracked_frames_become_visual_poses() {
        let mut cov = Matrix6::zeros();
        cov[(0, 1)] = 2.0;
        cov[(5, 5)] = 3.0;
        let mut r = FrameResult {
            t_ns: 42,
            status: TrackingStatus::Tracking,
            pose_map_camera: Some(at(1.5)),
            pose_map_base: None,
            covariance: cov,
            map_to_odom: Isometry3::identity(),
            jumped: true,
            keyframe: None,
            links: Vec::new(),
            timings: Default::default(),
            inliers: 100,
        };
        let m = visual_pose_msg(&r).unwrap();
        assert_eq!(m.t_host_ns, 42);
        assert_eq!(m.position_m, [1.5, 0.0, 0.0]);
        assert_eq!(m.covariance[1], 2.0);
        assert_eq!(m.covariance[35], 3.0);
        assert_eq!(m.flags, 1);
        // The filter reads it back as it was.
        let v = crate::fusion_thread::visual_input(&m);
        assert!(v.reset);
        assert_eq!(v.covariance, Some(cov));
        r.status = TrackingStatus::Lost;
        assert!(visual_pose_msg(&r).is_none());
    }

    #[test]
    fn a_corrupt_camera_info_is_refused_with_its_reason() {
        let good = CameraInfo {
            width: 640,
            height: 480,
            fx: 615.0,
            fy: 615.0,
            cx: 319.5,
            cy: 239.5,
            depth_scale_m: 0.001,
            device: viwo_bus::FixedName::new("sim"),
            ..CameraInfo::default()
        };
        assert!(intrinsics_of(&good).is_ok());
        // The bus cannot carry this frame: refused before the SLAM sizes anything by it.
        let huge = CameraInfo {
            width: 1 << 31,
            height: 1 << 31,
            ..good
        };
        let e = intrinsics_of(&huge).unwrap_err().to_string();
        assert!(
            e.contains("sim") && e.contains("2147483648×2147483648"),
            "{e}"
        );
        let nan = CameraInfo {
            fx: f64::NAN,
            ..good
        };
        let e = intrinsics_of(&nan).unwrap_err().to_string();
        assert!(e.contains("focal"), "{e}");
    }
}
