//! Thread wiring of viwod: one reader thread per device, the supervisor on the calling
//! thread. Threads exchange data only through iceoryx2; the only thing they share is the
//! shutdown flag.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use viwo_bus::{
    Bus, BusError, CameraInfo, DeviceHealth, DeviceKind, FixedName, ImuSample, Message, Publisher,
    RgbdFrame, SimCommand, SimCommandAck, SimFault, SimTruth, StaticTransform, SystemHealth,
    ThreadHealth, ThreadState, WheelSample,
};
use viwo_core::component::{Component, Progress};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_drivers::Outputs;
use viwo_drivers::hi226::Hi226Driver;
use viwo_drivers::stm32::{Stm32Driver, Stm32Transport};
use viwo_drivers::transport::SerialConnector;
use viwo_sim::{Fault, Motion, Simulation, Truth, TruthSink};

use crate::config::{Config, Mode};
use crate::notify::Notifier;
use crate::status::StatusLine;

/// Options that do not belong in the config file.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Stop after this long (tests, benchmarks); `None` runs until SIGINT/SIGTERM.
    pub duration: Option<Duration>,
    /// Where `--sim` puts the simulated devices' ptys; a private temporary directory
    /// when `None`.
    pub sim_dir: Option<PathBuf>,
    /// Test-only fault injection: make one thread hang.
    pub debug_hang: Option<DebugHang>,
    /// Read no devices: the filter and the SLAM consume the IMU, wheel and camera topics
    /// another process publishes (`viwo replay LOG`: a recorded run through the live
    /// threads, with the bus tools attached).
    pub bus_input: bool,
    /// Record the field log here (overrides `[log] dir`).
    pub log_dir: Option<PathBuf>,
}

/// Why the daemon could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The bus could not be opened.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The simulator could not be started.
    #[error("cannot start the simulated devices in {dir}: {source}")]
    Sim {
        /// The runtime directory.
        dir: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A thread could not be spawned.
    #[error("cannot start thread {name}: {source}")]
    Thread {
        /// The thread.
        name: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A driver could not be created.
    #[error("{device}: {message}")]
    Device {
        /// Device.
        device: &'static str,
        /// What went wrong.
        message: String,
    },
}

/// What the daemon did, for the final log line and tests.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    /// The last health report of each device.
    pub health: Vec<DeviceHealth>,
    /// Seconds run.
    pub secs: f64,
}

/// Publishes a driver's outputs on the bus.
pub(crate) struct BusOutputs<T: Message + Copy> {
    samples: Publisher<T>,
    health: Publisher<DeviceHealth>,
    errors: u64,
}

impl<T: Message + Copy> BusOutputs<T> {
    pub(crate) fn new(bus: &Bus) -> Result<Self, BusError> {
        Ok(BusOutputs {
            samples: bus.publisher::<T>()?,
            health: bus.publisher::<DeviceHealth>()?,
            errors: 0,
        })
    }

    fn failed(&mut self, e: BusError) {
        self.errors += 1;
        if self.errors == 1 || self.errors.is_power_of_two() {
            tracing::error!(error = %e, count = self.errors, "publishing failed");
        }
    }
}

impl<T: Message + Copy> Outputs<T> for BusOutputs<T> {
    fn sample(&mut self, s: &T) {
        if let Err(e) = self.samples.publish(s) {
            self.failed(e);
        }
    }
    fn health(&mut self, h: &DeviceHealth) {
        if let Err(e) = self.health.publish(h) {
            self.failed(e);
        }
    }
}

/// Fault injection for tests of the watchdog: the named thread stops processing (and
/// reporting) after the given time, as a thread stuck in a driver call would.
#[derive(Debug, Clone)]
pub struct DebugHang {
    /// Component name (`imu`, `wheel`).
    pub thread: String,
    /// When, after the thread started.
    pub after: Duration,
}

/// Runs a component until `stop` is set, publishing its liveness once a second.
pub(crate) fn drive<C: Component>(
    mut c: C,
    bus: &Bus,
    clock: &dyn Clock,
    stop: &AtomicBool,
    hang: Option<&DebugHang>,
) {
    let name = c.name().to_string();
    let span = tracing::info_span!("component", name = name.as_str());
    let _enter = span.enter();
    let reporter = bus.publisher::<ThreadHealth>();
    if let Err(e) = &reporter {
        tracing::warn!(error = %e, "thread health will not be published");
    }
    let mut th = ThreadHealth {
        name: FixedName::new(&name),
        ..Default::default()
    };
    let report = |th: &mut ThreadHealth, state: ThreadState| {
        th.t_host_ns = clock.now_ns();
        th.state = state as u8;
        if let Ok(p) = &reporter
            && let Err(e) = p.publish(th)
        {
            tracing::debug!(error = %e, "thread health");
        }
    };
    report(&mut th, ThreadState::Starting);
    if let Err(e) = c.start() {
        if c.is_fatal(&e) {
            tracing::error!(error = %e, "start failed");
            c.stop();
            report(&mut th, ThreadState::Failed);
            return;
        }
        // e.g. a camera not plugged in yet: `process` retries with backoff
        tracing::warn!(error = %e, "not available at start; retrying");
    }
    let t0 = clock.now_ns();
    let hang_at = hang
        .filter(|h| h.thread == name)
        .map(|h| t0 + h.after.as_nanos() as u64);
    let mut next_report = t0;
    let mut failed = false;
    while !stop.load(Ordering::Relaxed) {
        th.iterations += 1;
        match c.process() {
            Ok(Progress::Worked) => th.worked += 1,
            Ok(Progress::Idle) => {}
            Err(e) => {
                th.errors += 1;
                if c.is_fatal(&e) {
                    tracing::error!(error = %e, "stopping after a fatal error");
                    failed = true;
                    break;
                }
                tracing::warn!(error = %e, "processing error");
            }
        }
        let now = clock.now_ns();
        if now >= next_report {
            next_report = now + 1_000_000_000;
            report(&mut th, ThreadState::Running);
        }
        if hang_at.is_some_and(|t| now >= t) {
            tracing::warn!("debug hang injected: this thread stops processing and reporting");
            while !stop.load(Ordering::Relaxed) {
                clock.sleep_until_ns(clock.now_ns() + 50_000_000);
            }
        }
    }
    c.stop();
    report(
        &mut th,
        if failed {
            ThreadState::Failed
        } else {
            ThreadState::Stopped
        },
    );
}

fn spawn(name: &str, f: impl FnOnce() + Send + 'static) -> Result<JoinHandle<()>, StartError> {
    std::thread::Builder::new()
        .name(name.to_string())
        .spawn(f)
        .map_err(|source| StartError::Thread {
            name: name.to_string(),
            source,
        })
}

/// [`spawn`] for a thread with `[realtime]` settings (applied first thing in the thread).
fn spawn_rt(
    name: &str,
    rt: &crate::realtime::RealtimeConfig,
    key: &'static str,
    f: impl FnOnce() + Send + 'static,
) -> Result<JoinHandle<()>, StartError> {
    let rt = rt.clone();
    spawn(name, move || {
        rt.apply_to_current_thread(key);
        f();
    })
}

/// Opens a thread's own bus node (named after the thread), or logs why it cannot.
pub(crate) fn open_bus(node: &str, ns: &str) -> Option<Bus> {
    Bus::open(node, ns)
        .map_err(|e| tracing::error!(error = %e, thread = node, "cannot open the bus"))
        .ok()
}

/// The serial connector of a device's reader thread.
fn serial_connector(
    device: &'static str,
    port: &str,
    baud: u32,
) -> Result<SerialConnector, StartError> {
    SerialConnector::new(port, baud).map_err(|e| StartError::Device {
        device,
        message: format!("cannot create the serial runtime: {e}"),
    })
}

fn spawn_imu(
    cfg: &Config,
    port: String,
    clock: Arc<dyn Clock>,
    stop: Arc<AtomicBool>,
    hang: Option<DebugHang>,
) -> Result<JoinHandle<()>, StartError> {
    let mut drv_cfg = cfg.imu.clone();
    drv_cfg.port = Some(port.clone());
    let ns = cfg.bus.namespace.clone();
    let connector = serial_connector("imu", &port, drv_cfg.baud)?;
    spawn_rt("viwod-imu", &cfg.realtime, "imu", move || {
        let Some(bus) = open_bus("viwod-imu", &ns) else {
            return;
        };
        match BusOutputs::<ImuSample>::new(&bus) {
            Ok(out) => match Hi226Driver::new(drv_cfg, connector, clock.clone(), out) {
                Ok(d) => drive(d, &bus, &*clock, &stop, hang.as_ref()),
                Err(e) => tracing::error!(error = %e, "imu driver not started"),
            },
            Err(e) => tracing::error!(error = %e, "imu reader cannot create its publishers"),
        }
    })
}

fn spawn_wheel(
    cfg: &Config,
    port: String,
    clock: Arc<dyn Clock>,
    stop: Arc<AtomicBool>,
    hang: Option<DebugHang>,
) -> Result<JoinHandle<()>, StartError> {
    let mut drv_cfg = cfg.stm32.clone();
    drv_cfg.port = Some(port.clone());
    let ns = cfg.bus.namespace.clone();
    let connector = serial_connector("stm32", &port, drv_cfg.baud)?;
    spawn_rt("viwod-wheel", &cfg.realtime, "wheel", move || {
        let Some(bus) = open_bus("viwod-wheel", &ns) else {
            return;
        };
        let limits = drv_cfg.commands;
        match BusOutputs::<WheelSample>::new(&bus) {
            Ok(out) => match Stm32Driver::new(drv_cfg, connector, clock.clone(), out) {
                Ok(d) => {
                    crate::wheel_cmd::drive_stm32(d, &bus, &clock, &stop, hang.as_ref(), limits);
                }
                Err(e) => tracing::error!(error = %e, "stm32 driver not started"),
            },
            Err(e) => tracing::error!(error = %e, "wheel reader cannot create its publishers"),
        }
    })
}

fn spawn_fusion(
    cfg: &Config,
    mode: Mode,
    clock: Arc<dyn Clock>,
    stop: Arc<AtomicBool>,
    hang: Option<DebugHang>,
) -> Result<JoinHandle<()>, StartError> {
    let ns = cfg.bus.namespace.clone();
    let filter = cfg
        .fusion_filter(mode)
        .map_err(|message| StartError::Device {
            device: "fusion",
            message,
        })?;
    spawn_rt("viwod-fusion", &cfg.realtime, "fusion", move || {
        let Some(bus) = open_bus("viwod-fusion", &ns) else {
            return;
        };
        match crate::fusion_thread::FusionThread::new(&bus, &filter, clock.clone()) {
            Ok(f) => drive(f, &bus, &*clock, &stop, hang.as_ref()),
            Err(e) => tracing::error!(error = %e, "fusion not started"),
        }
    })
}

fn spawn_slam(
    cfg: &Config,
    clock: Arc<dyn Clock>,
    stop: Arc<AtomicBool>,
    hang: Option<DebugHang>,
) -> Result<JoinHandle<()>, StartError> {
    let ns = cfg.bus.namespace.clone();
    let slam_cfg = cfg.slam.clone();
    // The odometry gates the camera only where it carries the IMU (Slam::set_prior_gate).
    let prior_gate = cfg.fusion.filter.mode.uses_imu();
    let t_base_cam = cfg.slam_base_cam().map_err(|message| StartError::Device {
        device: "slam",
        message,
    })?;
    // Not realtime: the SLAM must never delay the IMU reader or the filter.
    spawn("viwod-slam", move || {
        let Some(bus) = open_bus("viwod-slam", &ns) else {
            return;
        };
        match crate::slam_thread::SlamThread::new(&bus, slam_cfg, t_base_cam, clock.clone()) {
            Ok(s) => drive(
                s.with_prior_gate(prior_gate),
                &bus,
                &*clock,
                &stop,
                hang.as_ref(),
            ),
            Err(e) => tracing::error!(error = %e, "slam not started"),
        }
    })
}

fn spawn_recorder(
    cfg: &Config,
    dir: PathBuf,
    clock: Arc<dyn Clock>,
    stop: Arc<AtomicBool>,
) -> Result<JoinHandle<()>, StartError> {
    let ns = cfg.bus.namespace.clone();
    let log_cfg = cfg.log.clone();
    // Subscribing happens before the readers start, so the log misses nothing.
    let (tx, rx) = std::sync::mpsc::channel();
    let h = spawn("viwod-recorder", move || {
        let Some(bus) = open_bus("viwod-recorder", &ns) else {
            let _ = tx.send(());
            return;
        };
        let wall_s = viwo_core::time::wall_clock_unix_s();
        let rec = viwo_record::recorder::Recorder::new(&bus, log_cfg, &dir, clock.clone(), wall_s);
        let _ = tx.send(());
        match rec {
            Ok(r) => drive(r, &bus, &*clock, &stop, None),
            Err(e) => tracing::error!(error = %e, dir = %dir.display(), "recorder not started"),
        }
    })?;
    let _ = rx.recv_timeout(Duration::from_secs(5));
    Ok(h)
}

fn spawn_sim_camera(
    cfg: &Config,
    clock: Arc<dyn Clock>,
    t0_ns: u64,
    stop: Arc<AtomicBool>,
    hang: Option<DebugHang>,
) -> Result<JoinHandle<()>, StartError> {
    let ns = cfg.bus.namespace.clone();
    let sim = cfg.sim.clone();
    spawn_rt("viwod-camera", &cfg.realtime, "camera", move || {
        let setup = || -> Result<_, BusError> {
            let bus = Bus::open("viwod-camera", &ns)?;
            let frames = bus.publisher::<RgbdFrame>()?;
            let info = bus.publisher::<CameraInfo>()?;
            let health = bus.publisher::<DeviceHealth>()?;
            Ok((bus, frames, info, health))
        };
        let (bus, frames, info, health) = match setup() {
            Ok(p) => p,
            Err(e) => {
                tracing::error!(error = %e, "simulated camera cannot open the bus");
                return;
            }
        };
        let world = viwo_sim::world::World::named(sim.world_name());
        let cam = crate::sim_camera::SimCamera::new(
            sim.camera,
            world,
            sim.motion(),
            sim.seed.wrapping_add(7),
            clock.clone(),
            t0_ns,
            &frames,
            &info,
            &health,
        );
        match cam {
            Ok(c) => drive(c, &bus, &*clock, &stop, hang.as_ref()),
            Err(e) => tracing::error!(error = %e, "simulated camera not started"),
        }
    })
}

/// A private directory for the simulated devices' stable paths.
fn sim_dir(opts: &RunOptions) -> Result<(PathBuf, Option<tempfile::TempDir>), StartError> {
    if let Some(d) = &opts.sim_dir {
        std::fs::create_dir_all(d).map_err(|source| StartError::Sim {
            dir: d.clone(),
            source,
        })?;
        return Ok((d.clone(), None));
    }
    let base = std::env::var_os("XDG_RUNTIME_DIR")
        .map(PathBuf::from)
        .filter(|p| p.is_dir())
        .unwrap_or_else(std::env::temp_dir);
    let t = tempfile::Builder::new()
        .prefix("viwo-sim-")
        .tempdir_in(&base)
        .map_err(|source| StartError::Sim {
            dir: base.clone(),
            source,
        })?;
    Ok((t.path().to_path_buf(), Some(t)))
}

fn to_fault(cmd: &SimCommand) -> Option<Fault> {
    let ms = Duration::from_millis(u64::from(cmd.param));
    Some(match SimFault::from_u8(cmd.fault)? {
        SimFault::Garbage => Fault::Garbage(cmd.param.max(1)),
        SimFault::BadCrc => Fault::BadCrc,
        SimFault::DropByte => Fault::DropByte,
        SimFault::Stall => Fault::Stall(ms),
        SimFault::Unplug => Fault::Unplug,
        SimFault::Replug => Fault::Replug,
        SimFault::UnplugFor => Fault::UnplugFor(ms),
    })
}

fn apply_sim_command(sim: &Simulation, cmd: &SimCommand) -> SimCommandAck {
    let mut ack = SimCommandAck {
        seq: cmd.seq,
        ..Default::default()
    };
    let Some(fault) = to_fault(cmd) else {
        tracing::warn!(fault = cmd.fault, "unknown simulator fault, ignored");
        return ack;
    };
    let targets: Vec<_> = match DeviceKind::from_u8(cmd.device) {
        DeviceKind::Imu => vec![&sim.imu],
        DeviceKind::Wheel => vec![&sim.stm32],
        _ => vec![&sim.imu, &sim.stm32],
    };
    for t in targets {
        tracing::info!(
            device = t.name(),
            ?fault,
            seq = cmd.seq,
            "injecting simulator fault"
        );
        t.inject(fault);
        ack.devices += 1;
    }
    ack
}

/// Runs the daemon until `stop` is set (or `opts.duration` passes).
pub fn run(
    cfg: &Config,
    mode: Mode,
    opts: &RunOptions,
    stop: Arc<AtomicBool>,
) -> Result<RunSummary, StartError> {
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let t_start = clock.now_ns();
    let bus = Bus::open("viwod", &cfg.bus.namespace)?;
    let health_sub = bus.subscriber::<DeviceHealth>()?;
    let threads_sub = bus.subscriber::<ThreadHealth>()?;
    let system_pub = bus.publisher::<SystemHealth>()?;

    let mut _sim_tmp = None;
    let mut sim = None;
    let mut truth_rx = None;
    let (imu_port, stm32_port) = match mode {
        Mode::Sim => {
            let (dir, tmp) = sim_dir(opts)?;
            _sim_tmp = tmp;
            let (tx, rx) = std::sync::mpsc::sync_channel::<Truth>(4096);
            let sink = |tx: std::sync::mpsc::SyncSender<Truth>| -> TruthSink {
                // Never block the device thread: drop truth if the supervisor lags.
                Box::new(move |t: &Truth| {
                    let _ = tx.try_send(*t);
                })
            };
            truth_rx = Some(rx);
            let s = Simulation::start_with_sinks(
                &cfg.sim,
                &dir,
                clock.clone(),
                Some(sink(tx.clone())),
                Some(sink(tx)),
            )
            .map_err(|source| StartError::Sim {
                dir: dir.clone(),
                source,
            })?;
            tracing::info!(
                imu = %s.imu.path().display(),
                stm32 = %s.stm32.path().display(),
                "simulated devices started"
            );
            let ports = (path_str(s.imu.path()), path_str(s.stm32.path()));
            sim = Some(s);
            (Some(ports.0), Some(ports.1))
        }
        Mode::Hardware => (cfg.imu.port.clone(), cfg.stm32.port.clone()),
    };
    let (sim_sub, truth_pub) = match sim {
        Some(_) => (
            Some(bus.server::<SimCommand>()?),
            Some(bus.publisher::<SimTruth>()?),
        ),
        None => (None, None),
    };
    let motion = cfg.sim.motion();
    let t0_sim_ns = sim.as_ref().map(|s| s.t0_ns).unwrap_or(0);

    // Before any thread starts, so that every thread's memory is locked too.
    cfg.realtime.lock_memory();
    let mut threads: Vec<(&'static str, JoinHandle<()>)> = Vec::new();
    // The recorder starts first and stops last (own stop flag): it sees every sample.
    let recorder_stop = Arc::new(AtomicBool::new(false));
    let log_dir = opts.log_dir.clone().or_else(|| cfg.log.dir.clone());
    let recorder = match log_dir {
        Some(dir) => {
            tracing::info!(dir = %dir.display(), "field log enabled");
            Some(spawn_recorder(
                cfg,
                dir,
                clock.clone(),
                recorder_stop.clone(),
            )?)
        }
        None => None,
    };
    if opts.bus_input {
        tracing::info!("bus input: no device readers; the filter and the SLAM read the bus");
    }
    if cfg.imu.enabled
        && !opts.bus_input
        && let Some(port) = imu_port
    {
        threads.push((
            "imu",
            spawn_imu(
                cfg,
                port,
                clock.clone(),
                stop.clone(),
                opts.debug_hang.clone(),
            )?,
        ));
    }
    if cfg.stm32.enabled && !opts.bus_input {
        match (cfg.stm32.transport, stm32_port) {
            (Stm32Transport::Serial, Some(port)) => {
                threads.push((
                    "wheel",
                    spawn_wheel(
                        cfg,
                        port,
                        clock.clone(),
                        stop.clone(),
                        opts.debug_hang.clone(),
                    )?,
                ));
            }
            (Stm32Transport::Can, _) => {
                threads.push((
                    "wheel",
                    crate::can::spawn_wheel_can(
                        cfg,
                        mode,
                        clock.clone(),
                        stop.clone(),
                        opts.debug_hang.clone(),
                    )?,
                ));
            }
            _ => {}
        }
    }
    if cfg.fusion.enabled {
        threads.push((
            "fusion",
            spawn_fusion(
                cfg,
                mode,
                clock.clone(),
                stop.clone(),
                opts.debug_hang.clone(),
            )?,
        ));
    }
    if mode == Mode::Hardware && cfg.camera.enabled && !opts.bus_input {
        threads.push((
            "camera",
            crate::camera::spawn_camera(
                &cfg.camera,
                &cfg.bus.namespace,
                &cfg.realtime,
                clock.clone(),
                stop.clone(),
                opts.debug_hang.clone(),
            )?,
        ));
    }
    if mode == Mode::Sim && cfg.sim.camera_enabled {
        threads.push((
            "camera",
            spawn_sim_camera(
                cfg,
                clock.clone(),
                t0_sim_ns,
                stop.clone(),
                opts.debug_hang.clone(),
            )?,
        ));
    }
    let camera_runs = opts.bus_input
        || match mode {
            Mode::Hardware => cfg.camera.enabled,
            Mode::Sim => cfg.sim.camera_enabled,
        };
    if cfg.slam.enabled && camera_runs {
        threads.push((
            "slam",
            spawn_slam(cfg, clock.clone(), stop.clone(), opts.debug_hang.clone())?,
        ));
    }
    tracing::info!(
        namespace = %cfg.bus.namespace,
        mode = ?mode,
        readers = threads.len(),
        "viwod running"
    );

    // Static transforms, latched in the topic's history for late subscribers.
    let tf_static = bus.publisher::<StaticTransform>()?;
    for st in &cfg.tf.statics {
        match st.isometry() {
            Ok(iso) => {
                let msg = crate::tf::transform_msg(&st.parent, &st.child, &iso, 0, true);
                tf_static.publish(&StaticTransform(msg))?;
            }
            Err(e) => tracing::error!(error = %e, "static transform not published"),
        }
    }

    let notifier = Notifier::from_env();
    notifier.ready();
    let watchdog_every_ns = notifier.watchdog().map(|w| w.as_nanos() as u64 / 2);
    let mut next_watchdog = t_start;
    let mut next_systemd_status = t_start;
    let mut status = StatusLine::new(cfg.status.interval_s, t_start);
    let mut latest: BTreeMap<u8, DeviceHealth> = BTreeMap::new();
    let mut thread_latest: BTreeMap<String, ThreadHealth> = BTreeMap::new();
    let end = opts.duration.map(|d| t_start + d.as_nanos() as u64);
    let mut reported_dead = Vec::new();
    let mut degraded_before: Vec<String> = Vec::new();
    let mut healthy = true;
    while !stop.load(Ordering::Relaxed) {
        let now = clock.now_ns();
        if end.is_some_and(|e| now >= e) {
            break;
        }
        let _ = health_sub.wait(Duration::from_millis(100));
        loop {
            match health_sub.recv() {
                Ok(Some(h)) => {
                    latest.insert(h.device, h);
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(error = %e, "health topic");
                    break;
                }
            }
        }
        while let Ok(Some(t)) = threads_sub.recv() {
            thread_latest.insert(t.name.as_str().to_string(), t);
        }
        if let (Some(rx), Some(p)) = (&truth_rx, &truth_pub) {
            while let Ok(t) = rx.try_recv() {
                let msg = sim_truth(&t, &*motion, t0_sim_ns);
                if let Err(e) = p.publish(&msg) {
                    tracing::debug!(error = %e, "sim truth not published");
                }
            }
        }
        if let (Some(s), Some(server)) = (&sim, &sim_sub)
            && let Err(e) = server.serve(|cmd| apply_sim_command(s, cmd))
        {
            tracing::warn!(error = %e, "simulator control");
        }
        for (name, t) in &threads {
            if t.is_finished() && !reported_dead.contains(name) {
                reported_dead.push(*name);
                tracing::error!(thread = name, "reader thread ended unexpectedly");
            }
        }
        let now = clock.now_ns();
        if let Some(line) = status.poll(now, latest.values()) {
            if opts.bus_input && latest.is_empty() {
                tracing::info!(
                    target: "viwod::status",
                    "bus input: no device readers here; the filter and the SLAM read what \
                     another process publishes (viwo replay)"
                );
            } else {
                tracing::info!(target: "viwod::status", "{line}");
            }
        }
        if now >= next_systemd_status {
            next_systemd_status = now + 1_000_000_000;
            // hand the latched static transforms to subscribers that joined since
            if let Err(e) = tf_static.update_connections() {
                tracing::debug!(error = %e, "tf_static");
            }
            let degraded = crate::status::degraded(latest.values());
            for d in &degraded {
                if !degraded_before.contains(d) {
                    tracing::warn!(device = %d, "device degraded");
                }
            }
            for d in &degraded_before {
                if !degraded.contains(d) {
                    tracing::info!(device = %d, "device recovered");
                }
            }
            let line = crate::status::format_line(latest.values());
            let text = if degraded.is_empty() {
                line
            } else {
                format!("DEGRADED ({}): {line}", degraded.join(", "))
            };
            degraded_before = degraded;
            notifier.status(&text);
            let stuck = readers_stuck(&threads, &thread_latest, now);
            let mut sys = SystemHealth {
                t_host_ns: now,
                uptime_s: clock.secs_since(t_start),
                threads_total: threads.len() as u32,
                threads_alive: (threads.len() - stuck.len()) as u32,
                devices_total: latest.len() as u32,
                devices_streaming: latest
                    .values()
                    .filter(|h| h.link_state() == viwo_bus::LinkState::Streaming)
                    .count() as u32,
                healthy: u8::from(healthy && stuck.is_empty()),
                sim: u8::from(mode == Mode::Sim),
                ..Default::default()
            };
            sys.set_status(&text);
            if let Err(e) = system_pub.publish(&sys) {
                tracing::debug!(error = %e, "system health");
            }
        }
        // Ping the watchdog only while every reader thread runs and reports: a thread
        // stuck anywhere stops its health reports, systemd then restarts the service.
        if let Some(every) = watchdog_every_ns
            && now >= next_watchdog
        {
            let stuck = readers_stuck(&threads, &thread_latest, now);
            healthy = stuck.is_empty();
            if stuck.is_empty() {
                notifier.watchdog_ping();
                next_watchdog = now + every;
            } else if now >= next_watchdog + every {
                tracing::error!(threads = ?stuck, "reader threads stopped reporting; withholding the watchdog ping");
                next_watchdog = now + every;
            }
        }
    }
    tracing::info!("shutting down");
    notifier.stopping();
    stop.store(true, Ordering::SeqCst);
    for (name, t) in threads {
        if t.join().is_err() {
            tracing::error!(thread = name, "reader thread panicked");
        }
    }
    if let Some(r) = recorder {
        recorder_stop.store(true, Ordering::SeqCst);
        if r.join().is_err() {
            tracing::error!("recorder thread panicked");
        }
    }
    // Final health reports from the stopped drivers.
    while let Ok(Some(h)) = health_sub.recv() {
        latest.insert(h.device, h);
    }
    drop(sim);
    let secs = clock.secs_since(t_start);
    Ok(RunSummary {
        health: latest.into_values().collect(),
        secs,
    })
}

/// The bus message for one simulated sample's truth.
fn sim_truth(t: &Truth, motion: &dyn Motion, t0_ns: u64) -> SimTruth {
    let (t_true_s, device, raw) = match t {
        Truth::Imu(s) => (s.t_true_s, DeviceKind::Imu, s.sol.time_ms),
        Truth::Wheel(w) => (w.t_true_s, DeviceKind::Wheel, w.msg.t_us),
    };
    let st = motion.state(t_true_s);
    let mut m = SimTruth {
        t_true_ns: t0_ns + (t_true_s * 1e9).round() as u64,
        position_m: [st.x_m, st.y_m, 0.0],
        yaw_rad: st.yaw_rad,
        v_m_s: st.v_m_s,
        omega_rad_s: st.omega_rad_s,
        device_time_raw: raw,
        device: device as u8,
        ..Default::default()
    };
    match t {
        Truth::Imu(s) => {
            m.gyro_bias_rad_s = s.gyro_bias_rad_s;
            m.accel_bias_m_s2 = s.accel_bias_m_s2;
        }
        Truth::Wheel(w) => {
            m.effective_track_m = w.effective_track_m;
            m.ticks = w.ticks;
        }
    }
    m
}

/// A reader that has not reported health for this long is considered stuck.
const STUCK_AFTER_NS: u64 = 3_000_000_000;

/// Names of threads that ended or stopped reporting their liveness.
fn readers_stuck(
    threads: &[(&'static str, JoinHandle<()>)],
    latest: &BTreeMap<String, ThreadHealth>,
    now: u64,
) -> Vec<&'static str> {
    threads
        .iter()
        .filter(|(name, t)| {
            let fresh = latest
                .get(*name)
                .is_some_and(|h| now.saturating_sub(h.t_host_ns) < STUCK_AFTER_NS);
            t.is_finished() || !fresh
        })
        .map(|(n, _)| *n)
        .collect()
}

fn path_str(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}
