//! The `view` thread: the bus's odometry, SLAM pose, frame tree, IMU, camera, map, cloud and
//! health out to the live view's WebSocket server (`viwo_view::LiveView`, Foxglove's
//! protocol). It reads the bus like any other subscriber, so no sensor thread waits for
//! it, and the server's per-client queues drop the oldest messages of a client that
//! does not keep up, so no client waits for another.

use std::time::Duration;

use viwo_bus::{
    Bus, BusError, DeviceHealth, DynamicTransform, FusionHealth, ImuSample, MapCloud, MapGrid,
    Odometry, Publisher, RgbdFrame, StaticTransform, Subscriber, ViewHealth, VisualPoseMsg,
};
use viwo_core::component::{Component, Progress};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_view::{LiveView, ViewError, ViewSettings};

/// At most this many samples of one input per pass, so that the loop comes back to the
/// runner (liveness, stop) under any load.
const MAX_PER_PASS: usize = 256;

/// Why the thread failed.
#[derive(Debug, thiserror::Error)]
pub enum ViewThreadError {
    /// The bus.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The server.
    #[error(transparent)]
    View(#[from] ViewError),
}

/// The component.
pub struct ViewThread {
    view: LiveView,
    odom: Subscriber<Odometry>,
    visual: Subscriber<VisualPoseMsg>,
    tf: Subscriber<DynamicTransform>,
    tf_static: Subscriber<StaticTransform>,
    imu: Subscriber<ImuSample>,
    camera: Subscriber<RgbdFrame>,
    map: Subscriber<MapGrid>,
    cloud: Subscriber<MapCloud>,
    health: Subscriber<DeviceHealth>,
    fusion_health: Subscriber<FusionHealth>,
    view_health: Publisher<ViewHealth>,
    clock: MonotonicClock,
    next_report_ns: u64,
}

/// The view's health goes on the bus this often.
const REPORT_PERIOD_NS: u64 = 1_000_000_000;

impl std::fmt::Debug for ViewThread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ViewThread")
            .field("view", &self.view)
            .finish_non_exhaustive()
    }
}

impl ViewThread {
    /// Starts the server on `settings.listen` and subscribes to the bus.
    ///
    /// # Errors
    ///
    /// [`ViewThreadError`] when the address cannot be served or a bus port cannot be
    /// created.
    pub fn new(bus: &Bus, settings: &ViewSettings) -> Result<Self, ViewThreadError> {
        let view = LiveView::start(settings)?;
        tracing::info!(
            listen = %settings.listen,
            port = view.server().port(),
            "view: Foxglove WebSocket server on {} (open ws://{} in Foxglove)",
            settings.listen,
            settings.listen
        );
        Ok(ViewThread {
            view,
            odom: bus.subscriber()?,
            visual: bus.subscriber()?,
            tf: bus.subscriber()?,
            tf_static: bus.subscriber()?,
            imu: bus.subscriber()?,
            camera: bus.subscriber()?,
            map: bus.subscriber()?,
            cloud: bus.subscriber()?,
            health: bus.subscriber()?,
            fusion_health: bus.subscriber()?,
            view_health: bus.publisher()?,
            clock: MonotonicClock::new(),
            next_report_ns: 0,
        })
    }

    fn forward(&mut self) -> Result<bool, BusError> {
        let mut worked = false;
        let v = &mut self.view;
        for _ in 0..MAX_PER_PASS {
            let Some(o) = self.odom.recv()? else { break };
            worked = true;
            v.odometry(&o);
        }
        for _ in 0..MAX_PER_PASS {
            let Some(p) = self.visual.recv()? else { break };
            worked = true;
            v.visual_pose(&p);
        }
        for _ in 0..MAX_PER_PASS {
            let Some(DynamicTransform(t)) = self.tf.recv()? else {
                break;
            };
            worked = true;
            v.transform(&t);
        }
        for _ in 0..MAX_PER_PASS {
            let Some(StaticTransform(t)) = self.tf_static.recv()? else {
                break;
            };
            worked = true;
            v.static_transform(&t);
        }
        for _ in 0..MAX_PER_PASS {
            let Some(s) = self.imu.recv()? else { break };
            worked = true;
            v.imu(&s);
        }
        // The newest frame, grid and cloud only: older ones are not worth a client's bandwidth.
        if let (Some(f), _) = self.camera.recv_newest()? {
            worked = true;
            v.camera(&f);
        }
        if let (Some(m), _) = self.map.recv_newest()? {
            worked = true;
            v.map(&m);
        }
        if let (Some(m), _) = self.cloud.recv_newest()? {
            worked = true;
            v.cloud(&m);
        }
        for _ in 0..MAX_PER_PASS {
            let Some(h) = self.health.recv()? else { break };
            worked = true;
            v.health(&h);
        }
        for _ in 0..MAX_PER_PASS {
            let Some(h) = self.fusion_health.recv()? else {
                break;
            };
            worked = true;
            v.fusion_health(&h);
        }
        v.serve_new_subscribers();
        let now = self.clock.now_ns();
        if now >= self.next_report_ns {
            self.next_report_ns = now + REPORT_PERIOD_NS;
            let (h, behind) = v.view_health(now);
            for b in behind {
                tracing::warn!(
                    client = %b.addr,
                    dropped = b.dropped,
                    "view: client {} does not keep up: {} messages dropped for it so far \
                     (its oldest first; no other client or thread waits for it)",
                    b.addr,
                    b.dropped
                );
            }
            self.view_health.publish(&h)?;
        }
        Ok(worked)
    }
}

impl Component for ViewThread {
    type Error = ViewThreadError;

    fn name(&self) -> &str {
        "view"
    }

    fn start(&mut self) -> Result<(), ViewThreadError> {
        Ok(())
    }

    fn process(&mut self) -> Result<Progress, ViewThreadError> {
        // The odometry comes at IMU rate; new subscribers are served within 10 ms.
        self.odom.wait(Duration::from_millis(10))?;
        Ok(if self.forward()? {
            Progress::Worked
        } else {
            Progress::Idle
        })
    }

    fn stop(&mut self) {
        let s = self.view.server();
        tracing::info!(
            messages = s.sent,
            mb = s.sent_bytes as f64 / 1e6,
            "view: stopped after {} messages ({:.1} MB) to its clients",
            s.sent,
            s.sent_bytes as f64 / 1e6
        );
        self.view.stop();
    }
}
