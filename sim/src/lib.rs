//! viwo-sim: simulated devices that speak the real protocols, driven by one ground truth.
//!
//! - [`motion`]: the robot's ground-truth motion (scripted differential-drive paths).
//! - [`random_path`]: seeded random paths through a world's free space (the SLAM's
//!   generalization suite).
//! - [`imu`]: the Hi226 model (Table 2 noise, bias random walk, own clock, mount).
//! - [`stm32`]: the STM32 + skid-steer wheel model (effective track, slip, ticks).
//! - [`device`]: runs a model in real time on a pty, with fault injection.
//! - [`can`]: runs the STM32 model in real time on a CAN bus (SocketCAN or a socket pair).
//!
//! The production drivers open the pty slaves through stable symlinks, so what the tests
//! exercise is the code that runs on the robot.
//!
//! ```no_run
//! use std::sync::Arc;
//! use viwo_core::time::{Clock, MonotonicClock};
//! let dir = tempfile::tempdir()?;
//! let sim = viwo_sim::Simulation::start(&viwo_sim::SimConfig::default(), dir.path(),
//!     Arc::new(MonotonicClock::new()), None)?;
//! println!("IMU on {}", sim.imu.path().display());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod camera;
pub mod can;
pub mod dataset;
pub mod devclock;
pub mod device;
pub mod image_io;
pub mod imu;
pub mod link;
pub mod motion;
pub mod pty;
pub mod random_path;
pub mod render;
pub mod runs;
pub mod stm32;
pub mod tum_motion;
pub mod vo;
pub mod world;

use std::path::Path;
use std::sync::{Arc, Mutex};

use serde::Deserialize;
use viwo_core::time::Clock;

pub use device::{DeviceHandle, Fault, SimStats, Truth, TruthSink};
pub use imu::{Hi226Model, Hi226SimConfig, Mount};
pub use motion::{Motion, PlanarState, ScriptedPath, Segment};
pub use stm32::{Stm32Model, Stm32SimConfig};

/// Which ground-truth motion drives the simulated devices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Trajectory {
    /// The default closed loop (straights, four turns in place, an S-curve), repeated.
    #[default]
    Loop,
    /// Standing still (for Allan-variance and initialization tests).
    Stationary,
    /// The paper's S-shaped path (once, then standing still), in the `room` world.
    SPath,
    /// The paper's closed loop in a room, in the `loop-room` world.
    LoopRoom,
    /// The paper's corridor with pedestrians, in the `corridor` world.
    Corridor,
    /// Through the twin rooms and back, in the `twin-rooms` world.
    TwinRooms,
}

impl Trajectory {
    /// The scripted run behind this trajectory, if it is one.
    pub fn run(self) -> Option<runs::ScriptedRun> {
        match self {
            Trajectory::Loop | Trajectory::Stationary => None,
            Trajectory::SPath => Some(runs::ScriptedRun::SPath),
            Trajectory::LoopRoom => Some(runs::ScriptedRun::LoopRoom),
            Trajectory::Corridor => Some(runs::ScriptedRun::Corridor),
            Trajectory::TwinRooms => Some(runs::ScriptedRun::TwinRooms),
        }
    }

    /// The world this trajectory is made for (the default loop fits the `room`).
    pub fn world(self) -> world::WorldName {
        self.run()
            .map(|r| r.world())
            .unwrap_or(world::WorldName::Room)
    }

    /// The motion for this trajectory.
    pub fn motion(self) -> Arc<dyn Motion> {
        if let Some(run) = self.run() {
            return Arc::new(run.path());
        }
        if self == Trajectory::Stationary {
            let p = ScriptedPath::new(&[Segment::Pause { secs: 3600.0 }], (0.0, 0.0, 0.0), true);
            match p {
                Ok(p) => return Arc::new(p),
                Err(e) => unreachable!("a pause is a valid path: {e}"),
            }
        }
        Arc::new(ScriptedPath::default_loop())
    }
}

/// The `[sim]` section of the daemon configuration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Seed of every random process (noise, slip, link jitter).
    pub seed: u64,
    /// Ground-truth motion.
    pub trajectory: Trajectory,
    /// The simulated Hi226.
    pub imu: Hi226SimConfig,
    /// The simulated STM32.
    pub stm32: Stm32SimConfig,
    /// Render the synthetic RGB-D camera (costs about one core at 30 fps).
    pub camera_enabled: bool,
    /// The world the camera sees (default: the trajectory's world).
    pub world: Option<world::WorldName>,
    /// The simulated D435.
    pub camera: camera::CameraSimConfig,
    /// Repeat the scripted run forever (endurance runs: `viwo soak --trajectory`); only
    /// runs that come back to their start (`loop-room`, `twin-rooms`; the default loop
    /// always repeats).
    pub repeat: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 1,
            trajectory: Trajectory::Loop,
            imu: Hi226SimConfig::default(),
            stm32: Stm32SimConfig::default(),
            camera_enabled: true,
            world: None,
            camera: camera::CameraSimConfig::default(),
            repeat: false,
        }
    }
}

impl SimConfig {
    /// The motion: the trajectory's, repeated when `repeat` is set and the run closes
    /// (else once, as [`Trajectory::motion`]).
    pub fn motion(&self) -> Arc<dyn Motion> {
        if self.repeat
            && let Some(p) = self.trajectory.run().and_then(|r| r.path_repeating())
        {
            return Arc::new(p);
        }
        self.trajectory.motion()
    }

    /// `repeat` asked of a run that does not come back to its start.
    pub fn repeat_problem(&self) -> Option<viwo_core::ConfigProblem> {
        let run = self.trajectory.run()?;
        (self.repeat && run.path_repeating().is_none()).then(|| {
            viwo_core::ConfigProblem::new(
                "sim.repeat",
                format!("{run} ends away from its start and cannot repeat (loop-room and twin-rooms can)"),
            )
        })
    }

    /// The world the camera renders.
    pub fn world_name(&self) -> world::WorldName {
        self.world.unwrap_or(self.trajectory.world())
    }
}

/// The running simulated devices.
#[derive(Debug)]
pub struct Simulation {
    /// The Hi226 (path: `<dir>/imu`).
    pub imu: DeviceHandle,
    /// The STM32 (path: `<dir>/stm32`).
    pub stm32: DeviceHandle,
    /// Host time that is the simulation's true time 0, ns.
    pub t0_ns: u64,
}

/// Collected ground truth (a shared buffer for tests).
pub type TruthLog = Arc<Mutex<Vec<Truth>>>;

impl Simulation {
    /// Starts both devices with their stable paths in `dir`. `truth`, if given, receives
    /// every sample's ground truth.
    pub fn start(
        cfg: &SimConfig,
        dir: &Path,
        clock: Arc<dyn Clock>,
        truth: Option<TruthLog>,
    ) -> std::io::Result<Simulation> {
        let sink = |log: &Option<TruthLog>| -> Option<TruthSink> {
            log.clone().map(|l| {
                Box::new(move |t: &Truth| {
                    if let Ok(mut v) = l.lock() {
                        v.push(*t);
                    }
                }) as TruthSink
            })
        };
        Simulation::start_with_sinks(cfg, dir, clock, sink(&truth), sink(&truth))
    }

    /// As [`Simulation::start`], with one truth sink per device (e.g. a channel to a
    /// thread that publishes the truth).
    pub fn start_with_sinks(
        cfg: &SimConfig,
        dir: &Path,
        clock: Arc<dyn Clock>,
        imu_truth: Option<TruthSink>,
        stm32_truth: Option<TruthSink>,
    ) -> std::io::Result<Simulation> {
        let motion = cfg.motion();
        let t0_ns = clock.now_ns();
        let imu = device::spawn_device(
            Hi226Model::new(cfg.imu.clone(), motion.clone(), cfg.seed),
            &dir.join("imu"),
            clock.clone(),
            t0_ns,
            cfg.seed.wrapping_add(1),
            imu_truth,
        )?;
        let stm32 = device::spawn_device(
            device::Stm32Device::new(Stm32Model::new(
                cfg.stm32.clone(),
                motion,
                cfg.seed.wrapping_add(2),
            )),
            &dir.join("stm32"),
            clock,
            t0_ns,
            cfg.seed.wrapping_add(3),
            stm32_truth,
        )?;
        Ok(Simulation { imu, stm32, t0_ns })
    }
}
