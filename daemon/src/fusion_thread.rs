//! The fusion thread: feeds IMU, wheel and visual samples from the bus into the VIWO
//! filter and publishes `odom_combined` at IMU rate and on each encoder sample, the
//! odom→base_link transform (and map→odom, identity until SLAM corrects it) and the
//! filter's health.
//!
//! The thread sleeps on all three topics. An IMU sample gives the filter's output at its
//! time. An encoder sample or a visual pose changes the estimate between two IMU
//! samples; the filter's own output moves on only with the next IMU sample, so the
//! thread publishes the output extrapolated past the newest IMU sample at once
//! ([`Fusion::extrapolated`]: the state propagated on the last IMU reading, with what
//! waits for the next one applied), to the encoder's stamp, instead of leaving a
//! consumer to wait up to an IMU period (`[fusion] publish_extrapolated`).
//!
//! `odom_combined` stamps only increase. An IMU output not newer than a pose already
//! published (an encoder sample stamped after it came first: the sensors' delays
//! differ) goes into the filter and is published as the extrapolation 1 ns past the
//! newest pose, so no stamp repeats (TF consumers drop repeated stamps) and no
//! information waits. `Odometry::extrapolated_ns` says how far each pose is past its
//! newest IMU sample.

use std::sync::Arc;
use std::time::Duration;

use nalgebra::Isometry3;
use viwo_bus::{
    Bus, BusError, DynamicTransform, FusionHealth, ImuSample, Odometry, Publisher, Subscriber,
    VisualPoseMsg, WheelSample,
};
use viwo_core::component::{Component, Progress};
use viwo_core::tf::frames;
use viwo_core::time::Clock;
use viwo_fusion::{Fusion, FusionConfig};

use crate::convert::{imu_input, odometry_msg, visual_input, wheel_input};
use crate::tf::transform_msg;

/// Why the fusion thread stopped.
#[derive(Debug, thiserror::Error)]
pub enum FusionThreadError {
    /// The bus.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The filter refused its configuration.
    #[error("fusion: {0}")]
    Config(String),
}

/// The fusion component.
pub struct FusionThread {
    filter: Fusion,
    imu: Subscriber<ImuSample>,
    wheel: Subscriber<WheelSample>,
    visual: Subscriber<VisualPoseMsg>,
    odom: Publisher<Odometry>,
    tf: Publisher<DynamicTransform>,
    health: Publisher<FusionHealth>,
    clock: Arc<dyn Clock>,
    seq: u64,
    next_health_ns: u64,
    last_wheel_ns: u64,
    last_imu_ns: u64,
    published_map_odom: bool,
    input_errors: u64,
    publish_extrapolated: bool,
    /// Stamp of the newest `odom_combined` published.
    last_published_ns: i64,
    /// IMU outputs not published as they were: an extrapolated pose was newer.
    superseded: u64,
    /// How far back an IMU output may be stamped behind the newest pose published and
    /// still be taken for one that came after an extrapolation (the filter extrapolates
    /// at most this far); further back, the stream's clock jumped, and the newest pose
    /// is forgotten.
    max_future_ns: i64,
}

impl std::fmt::Debug for FusionThread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusionThread")
            .field("seq", &self.seq)
            .finish()
    }
}

impl FusionThread {
    /// A fusion thread on `bus` with the filter configured by `cfg`.
    pub fn new(
        bus: &Bus,
        cfg: &FusionConfig,
        publish_extrapolated: bool,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, FusionThreadError> {
        let filter = Fusion::new(cfg).map_err(|e| FusionThreadError::Config(e.to_string()))?;
        let now = clock.now_ns();
        Ok(FusionThread {
            filter,
            imu: bus.subscriber()?,
            wheel: bus.subscriber()?,
            visual: bus.subscriber()?,
            odom: bus.publisher()?,
            tf: bus.publisher()?,
            health: bus.publisher()?,
            clock,
            seq: 0,
            next_health_ns: now,
            last_wheel_ns: 0,
            last_imu_ns: 0,
            published_map_odom: false,
            input_errors: 0,
            publish_extrapolated,
            last_published_ns: i64::MIN,
            superseded: 0,
            max_future_ns: (cfg.max_future_s * 1e9) as i64,
        })
    }

    fn input_error(&mut self, what: &str, e: &viwo_fusion::InputError) {
        use viwo_fusion::types::RejectReason as R;
        // Samples before initialization and re-sent duplicates are expected at start-up.
        if matches!(e.reason, R::BeforeInit | R::Duplicate) {
            tracing::debug!(input = what, error = %e, "sample not used");
            return;
        }
        self.input_errors += 1;
        if self.input_errors == 1 || self.input_errors.is_power_of_two() {
            tracing::warn!(input = what, error = %e, count = self.input_errors, "sample refused by the filter");
        }
    }

    /// Publishes an IMU output; false if it was not newer than the newest pose published
    /// (then the caller publishes the extrapolation).
    fn publish_imu_output(&mut self, o: &viwo_fusion::Output) -> Result<bool, BusError> {
        let behind = self.last_published_ns.saturating_sub(o.t_ns);
        if (0..=self.max_future_ns).contains(&behind) {
            self.superseded += 1;
            if self.superseded.is_power_of_two() {
                tracing::debug!(
                    count = self.superseded,
                    behind_ns = behind,
                    "IMU output not newer than an extrapolated pose: published as the extrapolation"
                );
            }
            return Ok(false);
        }
        self.publish_output(o)?;
        Ok(true)
    }

    fn publish_output(&mut self, o: &viwo_fusion::Output) -> Result<(), BusError> {
        self.last_published_ns = o.t_ns;
        self.seq += 1;
        let t_ns = o.t_ns.max(0) as u64;
        self.odom.publish(&odometry_msg(o, self.seq))?;
        let tf = transform_msg(frames::ODOM, frames::BASE_LINK, &o.pose(), t_ns, false);
        self.tf.publish(&DynamicTransform(tf))?;
        if !self.published_map_odom {
            // The filter's frame is the map frame once visual poses anchor it; until the
            // SLAM thread publishes corrections, map and odom coincide.
            self.published_map_odom = true;
            let id = transform_msg(
                frames::MAP,
                frames::ODOM,
                &Isometry3::identity(),
                t_ns,
                false,
            );
            self.tf.publish(&DynamicTransform(id))?;
        }
        Ok(())
    }

    fn publish_health(&mut self, now: u64) -> Result<(), BusError> {
        use viwo_fusion::types::MeasurementKind as K;
        let h = self.filter.health();
        let est = |e: &viwo_fusion::types::Estimate| [e.value, e.sigma.unwrap_or(-1.0)];
        let c = &h.calibration;
        let counts = |k: K| h.counts.of(k);
        let wheel_rej = counts(K::Wheel).rejected() + counts(K::Nhc).rejected();
        let visual = |f: fn(&viwo_fusion::types::KindCounts) -> u64| {
            f(counts(K::VisualPose)) + f(counts(K::VisualDelta))
        };
        let [l, ls] = est(&c.left_radius_scale);
        let [r, rs] = est(&c.right_radius_scale);
        let msg = FusionHealth {
            t_host_ns: now,
            imu_accepted: counts(K::Imu).accepted,
            imu_rejected: counts(K::Imu).rejected(),
            wheel_accepted: counts(K::Wheel).accepted + counts(K::Nhc).accepted,
            wheel_rejected: wheel_rej,
            visual_accepted: visual(|k| k.accepted),
            visual_rejected: visual(|k| k.rejected()),
            visual_too_old: visual(|k| k.rejected_too_old),
            slip_events: h.slip.events,
            resets: h.resets,
            track_width_m: est(&c.track_width_m),
            radius_scales: [l, ls, r, rs],
            time_offset_s: est(&c.time_offset_s),
            gyro_bias_rad_s: h.gyro_bias_rad_s.map(|e| e.value),
            gyro_bias_sigma_rad_s: h.gyro_bias_rad_s.map(|e| e.sigma.unwrap_or(-1.0)),
            accel_bias_m_s2: h.accel_bias_m_s2.map(|e| e.value),
            accel_bias_sigma_m_s2: h.accel_bias_m_s2.map(|e| e.sigma.unwrap_or(-1.0)),
            initialized: u8::from(h.phase == viwo_fusion::types::Phase::Running),
            slipping: u8::from(h.slip.active),
            degraded_no_wheels: u8::from(now.saturating_sub(self.last_wheel_ns) > 1_000_000_000),
            degraded_no_imu: u8::from(now.saturating_sub(self.last_imu_ns) > 1_000_000_000),
            reserved: [0; 4],
        };
        self.health.publish(&msg)?;
        Ok(())
    }
}

/// At most this many samples of each input per pass. A filter slower than its input
/// (an overloaded machine, a burst after a stall) then still comes back to the runner
/// between batches: its liveness shows a thread that works, so the watchdog is not
/// withheld as for a hung one, and a stop request is seen. What it cannot keep up with
/// overflows the subscriber buffers and is counted as lost there. 64 IMU samples are
/// 0.32 s at 200 Hz.
const MAX_PER_PASS: usize = 64;

impl Component for FusionThread {
    type Error = FusionThreadError;

    fn name(&self) -> &str {
        "fusion"
    }

    fn start(&mut self) -> Result<(), FusionThreadError> {
        Ok(())
    }

    fn process(&mut self) -> Result<Progress, FusionThreadError> {
        viwo_bus::wait_any(
            &[&self.imu, &self.wheel, &self.visual],
            Duration::from_millis(50),
        )?;
        let mut worked = false;
        // What the newest pose published lacks: an encoder sample or a visual pose taken
        // (the IMU outputs of this pass then carry them, if any is published), an IMU
        // output that was not published.
        let mut newest_wheel = None;
        let mut visual_taken = false;
        let mut imu_published = false;
        let mut imu_held = false;
        // Wheels and visual poses first: they are usually older than the IMU samples
        // that arrive with them, and the filter applies late ones at their own time.
        for _ in 0..MAX_PER_PASS {
            let Some(w) = self.wheel.recv()? else { break };
            worked = true;
            self.last_wheel_ns = self.clock.now_ns();
            let input = wheel_input(&w);
            match self.filter.push_wheel(&input) {
                Ok(()) => newest_wheel = Some(input.t_ns),
                Err(e) => self.input_error("wheel", &e),
            }
        }
        for _ in 0..MAX_PER_PASS {
            let Some(v) = self.visual.recv()? else { break };
            worked = true;
            match self.filter.push_visual(&visual_input(&v)) {
                Ok(()) => visual_taken = true,
                Err(e) => self.input_error("visual", &e),
            }
        }
        for _ in 0..MAX_PER_PASS {
            let Some(s) = self.imu.recv()? else { break };
            worked = true;
            self.last_imu_ns = self.clock.now_ns();
            match self.filter.push_imu(&imu_input(&s)) {
                Ok(Some(o)) => {
                    let published = self.publish_imu_output(&o)?;
                    imu_published |= published;
                    imu_held = !published;
                }
                Ok(None) => {}
                Err(e) => self.input_error("imu", &e),
            }
        }
        let last = self.last_published_ns;
        let behind = imu_held
            || newest_wheel.is_some_and(|t| t > last)
            || ((newest_wheel.is_some() || visual_taken) && !imu_published);
        if self.publish_extrapolated && behind {
            // To the encoder's stamp, or just past the newest pose.
            let t = newest_wheel.unwrap_or(i64::MIN).max(last.saturating_add(1));
            if let Some(o) = self.filter.extrapolated(t) {
                self.publish_output(&o)?;
            }
        }
        let now = self.clock.now_ns();
        if now >= self.next_health_ns {
            self.next_health_ns = now + 1_000_000_000;
            self.publish_health(now)?;
        }
        Ok(if worked {
            Progress::Worked
        } else {
            Progress::Idle
        })
    }

    fn stop(&mut self) {
        self.filter.finish();
        let now = self.clock.now_ns();
        let _ = self.publish_health(now);
    }
}
