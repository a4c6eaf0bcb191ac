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

use nalgebra::Isometry3;
use viwo_bus::{
    Bus, BusError, CameraInfo, DynamicTransform, Odometry, Publisher, RgbdFrame, SlamStatus,
    Subscriber, VisualPoseMsg,
};
use viwo_core::component::{Component, Progress};
use viwo_core::tf::frames;
use viwo_core::time::Clock;
use viwo_slam::{OdomGuess, RgbdView, Slam, SlamConfig, SlamError, TrackingStatus};

use crate::convert::{intrinsics_of, odom_guess, visual_pose_msg};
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
    /// The occupancy grid's worker thread could not be started.
    #[error("slam: the map worker thread: {0}")]
    MapWorker(std::io::Error),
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
    map: Option<crate::map_builder::MapBuilder>,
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
        let map =
            crate::map_builder::MapBuilder::new(&cfg.grid, bus.publisher()?, bus.publisher()?)
                .map_err(SlamThreadError::MapWorker)?;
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
            map,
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
        if let (Some(m), Some(s)) = (self.map.as_mut(), self.slam.as_ref())
            && let Err(e) = m.poll(s, self.clock.now_ns())
        {
            tracing::warn!(error = %e, "occupancy grid not updated");
        }
        self.drain_odom()?;
        if self.slam.is_none() {
            self.start_slam()?;
        }
        // The newest frame only: older ones are dropped (their memory goes back to the
        // camera as soon as the next one is taken).
        let (latest, skipped) = self.camera.recv_newest()?;
        self.counts.skipped += skipped;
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
}
