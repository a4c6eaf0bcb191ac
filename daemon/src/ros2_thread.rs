//! The `ros2` thread: the bus's odometry, frame tree, IMU and health out to ROS 2
//! (`viwo_ros2::Bridge`), and `/cmd_vel` in as wheel commands on `wheel_cmd`, so a
//! twist from Nav2 or teleop takes the same path as `viwo cmd wheels` (limits, TTL at
//! the MCU, one sender's lease, every command's fate logged).

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use viwo_bus::{
    Bus, BusError, DeviceHealth, DynamicTransform, ImuSample, MapGrid, Odometry, Publisher,
    StaticTransform, Subscriber, TransformMsg, WheelCommandMsg,
};
use viwo_core::component::{Component, Progress};
use viwo_core::tf::frames;
use viwo_core::time::Clock;
use viwo_ros2::{Bridge, Ros2Error, Ros2Settings, RosStamps};

/// At most this many samples of one input per pass, so that the loop comes back to the
/// runner (liveness, stop) under any load.
const MAX_PER_PASS: usize = 256;

/// The wheel-command source id of `/cmd_vel` (`WheelCommandMsg::source`): far from
/// process ids, which `viwo cmd wheels` uses.
pub const CMD_VEL_SOURCE: u32 = 0x524f_5332; // "ROS2"

/// Why the thread failed.
#[derive(Debug, thiserror::Error)]
pub enum Ros2ThreadError {
    /// The bus.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// ROS 2.
    #[error(transparent)]
    Ros2(#[from] Ros2Error),
}

/// The geometry `/cmd_vel` is turned into wheel speeds with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelGeometry {
    /// Wheel radius, m.
    pub radius_m: f64,
    /// Track width, m.
    pub track_m: f64,
}

/// The component.
pub struct Ros2Thread {
    bridge: Bridge,
    clock: Arc<dyn Clock>,
    odom: Subscriber<Odometry>,
    tf: Subscriber<DynamicTransform>,
    tf_static: Subscriber<StaticTransform>,
    imu: Subscriber<ImuSample>,
    health: Subscriber<DeviceHealth>,
    map: Subscriber<MapGrid>,
    wheel_cmd: Publisher<WheelCommandMsg>,
    statics: BTreeMap<(String, String), TransformMsg>,
    odom_period_ns: u64,
    last_odom_ns: Option<u64>,
    last_base_tf_ns: Option<u64>,
    geometry: WheelGeometry,
    ttl_ms: u16,
    cmd_seq: u8,
    errors: u64,
}

impl std::fmt::Debug for Ros2Thread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ros2Thread")
            .field("bridge", &self.bridge)
            .finish_non_exhaustive()
    }
}

impl Ros2Thread {
    /// Joins the ROS 2 domain and subscribes to the bus.
    ///
    /// # Errors
    ///
    /// [`Ros2ThreadError`] when DDS or a bus port cannot be created.
    pub fn new(
        bus: &Bus,
        settings: &Ros2Settings,
        geometry: WheelGeometry,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, Ros2ThreadError> {
        let stamps = RosStamps::now();
        let bridge = Bridge::new(settings, stamps)?;
        tracing::info!(
            domain = settings.domain(),
            distro = viwo_ros2::DISTRO,
            offset_ns = stamps.offset_ns,
            "ros2: stamps are CLOCK_MONOTONIC + {} ns (CLOCK_REALTIME at start)",
            stamps.offset_ns
        );
        let odom_period_ns = if settings.odom_rate_hz > 0.0 {
            (1e9 / settings.odom_rate_hz) as u64
        } else {
            0
        };
        Ok(Ros2Thread {
            bridge,
            clock,
            odom: bus.subscriber()?,
            tf: bus.subscriber()?,
            tf_static: bus.subscriber()?,
            imu: bus.subscriber()?,
            health: bus.subscriber()?,
            map: bus.subscriber()?,
            wheel_cmd: bus.publisher()?,
            statics: BTreeMap::new(),
            odom_period_ns,
            last_odom_ns: None,
            last_base_tf_ns: None,
            geometry,
            ttl_ms: settings.cmd_vel_ttl_ms,
            cmd_seq: 0,
            errors: 0,
        })
    }

    /// Whether a sample stamped `t_ns` is due at the odometry rate after `last`. A tenth
    /// of the period is forgiven: the filter's outputs come at the IMU's stamps, which
    /// jitter by microseconds, and a strict bound would skip to the next one (50 Hz from
    /// 200 Hz would come out at 40).
    fn due(&self, last: Option<u64>, t_ns: u64) -> bool {
        let period = self.odom_period_ns - self.odom_period_ns / 10;
        last.is_none_or(|l| t_ns >= l.saturating_add(period))
    }

    fn report(&mut self, e: &Ros2Error) {
        self.errors += 1;
        if self.errors == 1 || self.errors.is_power_of_two() {
            tracing::warn!(error = %e, count = self.errors, "ros2");
        }
    }

    fn forward(&mut self) -> Result<bool, BusError> {
        let mut worked = false;
        for _ in 0..MAX_PER_PASS {
            let Some(o) = self.odom.recv()? else { break };
            worked = true;
            if self.due(self.last_odom_ns, o.t_host_ns) {
                self.last_odom_ns = Some(o.t_host_ns);
                if let Err(e) = self.bridge.odometry(&o) {
                    self.report(&e);
                }
            }
        }
        for _ in 0..MAX_PER_PASS {
            let Some(DynamicTransform(t)) = self.tf.recv()? else {
                break;
            };
            worked = true;
            let base = t.parent.as_str() == frames::ODOM && t.child.as_str() == frames::BASE_LINK;
            if base {
                // odom → base_link comes at IMU rate: sent at the odometry's rate
                if !self.due(self.last_base_tf_ns, t.t_ns) {
                    continue;
                }
                self.last_base_tf_ns = Some(t.t_ns);
            }
            if let Err(e) = self.bridge.transform(&t) {
                self.report(&e);
            }
        }
        let mut statics_changed = false;
        for _ in 0..MAX_PER_PASS {
            let Some(StaticTransform(t)) = self.tf_static.recv()? else {
                break;
            };
            worked = true;
            let key = (t.parent.as_str().to_string(), t.child.as_str().to_string());
            if self.statics.get(&key) != Some(&t) {
                self.statics.insert(key, t);
                statics_changed = true;
            }
        }
        if statics_changed {
            let all: Vec<TransformMsg> = self.statics.values().copied().collect();
            if let Err(e) = self.bridge.static_transforms(&all) {
                self.report(&e);
            }
        }
        for _ in 0..MAX_PER_PASS {
            let Some(s) = self.imu.recv()? else { break };
            worked = true;
            if let Err(e) = self.bridge.imu(&s) {
                self.report(&e);
            }
        }
        // The newest grid only (the bus keeps one; ROS 2 latches one).
        if let (Some(m), _) = self.map.recv_newest()? {
            worked = true;
            if let Err(e) = self.bridge.map(&m) {
                self.report(&e);
            }
        }
        for _ in 0..MAX_PER_PASS {
            let Some(h) = self.health.recv()? else { break };
            worked = true;
            if let Err(e) = self.bridge.health(&h) {
                self.report(&e);
            }
        }
        Ok(worked)
    }

    /// `/cmd_vel` → `wheel_cmd`, stamped now: the wheel thread applies its limits,
    /// lease and TTL as for any sender.
    fn commands(&mut self) -> Result<bool, BusError> {
        let mut worked = false;
        for _ in 0..MAX_PER_PASS {
            let Some(twist) = self.bridge.cmd_vel() else {
                break;
            };
            worked = true;
            let [l, r] = twist.wheel_speeds(self.geometry.radius_m, self.geometry.track_m);
            if !(l.is_finite() && r.is_finite()) {
                tracing::debug!(?twist, "ros2: /cmd_vel without finite speeds, dropped");
                continue;
            }
            self.cmd_seq = self.cmd_seq.wrapping_add(1);
            self.wheel_cmd.publish(&WheelCommandMsg {
                t_host_ns: self.clock.now_ns(),
                left_rad_s: l as f32,
                right_rad_s: r as f32,
                ttl_ms: self.ttl_ms,
                seq: self.cmd_seq,
                source: CMD_VEL_SOURCE,
                ..Default::default()
            })?;
        }
        Ok(worked)
    }
}

impl Component for Ros2Thread {
    type Error = Ros2ThreadError;

    fn name(&self) -> &str {
        "ros2"
    }

    fn start(&mut self) -> Result<(), Ros2ThreadError> {
        Ok(())
    }

    fn process(&mut self) -> Result<Progress, Ros2ThreadError> {
        // The odometry comes at IMU rate; /cmd_vel is polled at least every 10 ms.
        self.odom.wait(Duration::from_millis(10))?;
        let forwarded = self.forward()?;
        let commanded = self.commands()?;
        Ok(if forwarded || commanded {
            Progress::Worked
        } else {
            Progress::Idle
        })
    }

    fn stop(&mut self) {
        if self.errors > 0 {
            tracing::warn!(errors = self.errors, "ros2: publish errors in this run");
        }
    }
}
