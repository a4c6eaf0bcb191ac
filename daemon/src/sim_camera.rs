//! The synthetic D435 of `viwod --sim`: renders the simulator's world from the same
//! ground-truth motion that drives the simulated IMU and STM32, straight into the loaned
//! shared-memory frame (the renderer writes the pixels in place; nothing is copied on
//! the way to SLAM).

use std::sync::Arc;

use viwo_bus::{
    Bus, CameraInfo, ColorFormat, DeviceHealth, DeviceKind, FixedName, LinkState, Publisher,
    RgbdFrame,
};
use viwo_core::component::{Component, Progress};
use viwo_core::time::Clock;
use viwo_drivers::health::{DecodeCounters, HealthTracker};
use viwo_drivers::link::LinkCounters;
use viwo_sim::Motion;
use viwo_sim::camera::CameraSimConfig;
use viwo_sim::render::{FrameRequest, RenderError, Renderer};
use viwo_sim::world::World;

/// Why the simulated camera stopped.
#[derive(Debug, thiserror::Error)]
pub enum SimCameraError {
    /// The renderer refused the configuration or a buffer.
    #[error("simulated camera: {0}")]
    Render(#[from] RenderError),
    /// Publishing failed.
    #[error("simulated camera: {0}")]
    Bus(#[from] viwo_bus::BusError),
}

/// The simulated camera as a component.
pub struct SimCamera {
    renderer: Renderer,
    world: World,
    motion: Arc<dyn Motion>,
    cfg: CameraSimConfig,
    clock: Arc<dyn Clock>,
    t0_ns: u64,
    next_index: u64,
    frames: Publisher<RgbdFrame>,
    info: Publisher<CameraInfo>,
    health_pub: Publisher<DeviceHealth>,
    health: HealthTracker,
    published: u64,
    dropped: u64,
    next_info_ns: u64,
}

impl SimCamera {
    /// A camera rendering `world` along `motion`, time 0 at host `t0_ns`, publishing on
    /// `bus`.
    pub fn new(
        cfg: CameraSimConfig,
        world: World,
        motion: Arc<dyn Motion>,
        seed: u64,
        clock: Arc<dyn Clock>,
        t0_ns: u64,
        bus: &Bus,
    ) -> Result<Self, SimCameraError> {
        let now = clock.now_ns();
        Ok(SimCamera {
            renderer: Renderer::new(cfg, seed)?,
            world,
            motion,
            cfg,
            clock,
            t0_ns,
            next_index: 0,
            frames: bus.publisher()?,
            info: bus.publisher()?,
            health_pub: bus.publisher()?,
            health: HealthTracker::new(DeviceKind::Camera, 1_000_000_000, now),
            published: 0,
            dropped: 0,
            next_info_ns: now,
        })
    }

    fn camera_info(&self) -> CameraInfo {
        let k = self.cfg.intrinsics;
        CameraInfo {
            t_host_ns: self.clock.now_ns(),
            width: k.width,
            height: k.height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            distortion: [0.0; 5],
            distortion_model: viwo_bus::DistortionModel::None as u32,
            depth_scale_m: 0.001,
            fps: self.cfg.fps as f32,
            frame_id: FixedName::new(viwo_core::tf::frames::CAMERA_COLOR_OPTICAL_FRAME),
            device: FixedName::new("sim D435"),
        }
    }

    fn report(&mut self, now: u64, state: LinkState) -> Result<(), SimCameraError> {
        let h = self.health.report(
            now,
            state,
            "sim",
            "",
            self.published,
            self.dropped,
            0,
            LinkCounters {
                connects: 1,
                ..Default::default()
            },
            DecodeCounters {
                frames: self.published,
                ..Default::default()
            },
        );
        self.health_pub.publish(&h)?;
        Ok(())
    }
}

impl Component for SimCamera {
    type Error = SimCameraError;

    fn name(&self) -> &str {
        "camera"
    }

    fn start(&mut self) -> Result<(), SimCameraError> {
        self.info.publish_in_place(|i| *i = self.camera_info())?;
        let now = self.clock.now_ns();
        self.report(now, LinkState::Connecting)
    }

    fn process(&mut self) -> Result<Progress, SimCameraError> {
        let period_ns = (1e9 / self.cfg.fps) as u64;
        let stamp_ns = |i: u64| self.cfg.frame_time_ns(i);
        // A frame is ready when its last row has been read out.
        let readout_ns = (self.cfg.readout_s * 0.5 * 1e9) as u64;
        let due = self.t0_ns + stamp_ns(self.next_index) + readout_ns;
        let now = self.clock.now_ns();
        if now < due {
            self.clock.sleep_until_ns(due.min(now + 50_000_000));
            return Ok(Progress::Idle);
        }
        // Rendering fell behind real time (starved CPU): skip to the current frame, as a
        // camera whose frames nobody fetched in time drops them.
        let behind = (now - due) / period_ns;
        if behind > 0 {
            self.next_index += behind;
            self.dropped += behind;
        }
        let index = self.next_index;
        self.next_index += 1;
        let req = FrameRequest::from_motion(&self.cfg, &*self.motion, index);
        let (w, h) = (self.cfg.intrinsics.width, self.cfg.intrinsics.height);
        let t_stamp = self.t0_ns + stamp_ns(index);
        let mut result = Ok(());
        let renderer = &mut self.renderer;
        let world = &self.world;
        let clock = &self.clock;
        self.frames.publish_in_place(|f| {
            let (rgb, depth) = f.images_mut(w, h);
            match renderer.render_into(world, &req, rgb, depth) {
                Ok(_) => {
                    f.seq = index + 1;
                    f.t_host_ns = t_stamp;
                    f.t_device_ns = t_stamp;
                    f.t_rx_ns = clock.now_ns();
                    f.color_format = ColorFormat::Rgb8 as u32;
                    f.depth_scale_m = 0.001;
                    f.flags = RgbdFrame::HAS_COLOR | RgbdFrame::HAS_DEPTH;
                }
                Err(e) => result = Err(e),
            }
        })?;
        result?;
        self.published += 1;
        let now = self.clock.now_ns();
        self.health.sample(now);
        if now >= self.next_info_ns {
            // latched for late subscribers
            self.next_info_ns = now + 1_000_000_000;
            self.info.update_connections()?;
        }
        if self.health.due(now, LinkState::Streaming) {
            self.report(now, LinkState::Streaming)?;
        }
        Ok(Progress::Worked)
    }

    fn stop(&mut self) {
        let now = self.clock.now_ns();
        let _ = self.report(now, LinkState::Stopped);
    }
}
