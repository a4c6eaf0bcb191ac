//! The wiring of viwod: which components run, on which threads, and the supervisor loop
//! on the calling thread. Threads exchange data only through iceoryx2; what they share
//! in memory is the shutdown flag and each thread's liveness (`runner.rs`).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;
use std::time::Duration;

use viwo_bus::{
    Bus, DeviceHealth, DeviceKind, ImuSample, Publisher, Server, SimCommand, SimCommandAck,
    SimFault, SimTruth, StaticTransform, SystemHealth, WheelSample,
};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_drivers::hi226::Hi226Driver;
use viwo_drivers::stm32::{Stm32Driver, Stm32Transport};
use viwo_drivers::transport::SerialConnector;
use viwo_sim::{Fault, Motion, Simulation, Truth, TruthSink};

use crate::config::{Config, Mode};
use crate::notify::Notifier;
use crate::runner::{BusOutputs, DebugHang, Running, Spawner, StartError};
use crate::supervisor::{Event, Settings, Supervisor, Tick};
use crate::wheel_cmd::Commanded;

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

/// What the daemon did, for the final log line and tests.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    /// The last health report of each device.
    pub health: Vec<DeviceHealth>,
    /// Seconds run.
    pub secs: f64,
}

/// Runs the daemon until `stop` is set (or `opts.duration` passes).
///
/// # Errors
///
/// [`StartError`] when the bus, the simulator, a thread or a component cannot start.
pub fn run(
    cfg: &Config,
    mode: Mode,
    opts: &RunOptions,
    stop: Arc<AtomicBool>,
) -> Result<RunSummary, StartError> {
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let t_start = clock.now_ns();
    let bus = Bus::open_as_owner("viwod", &cfg.bus.namespace)?;
    let health_sub = bus.subscriber::<DeviceHealth>()?;
    let system_pub = bus.publisher::<SystemHealth>()?;
    let sim = match mode {
        Mode::Sim => Some(SimSide::start(cfg, opts, &bus, &clock)?),
        Mode::Hardware => None,
    };
    // Before any thread starts, so that every thread's memory is locked too.
    cfg.realtime.lock_memory();
    // Held until viwod returns (a warning, logged, when not permitted).
    let _cpu_latency = cfg.realtime.request_cpu_latency().ok().flatten();
    let rt = cfg.realtime.clone();
    let spawner = Spawner::new(
        &cfg.bus.namespace,
        clock.clone(),
        stop.clone(),
        opts.debug_hang.clone(),
        move |key| {
            rt.apply_to_current_thread(key);
        },
    );
    // The recorder starts first and stops last (its own stop flag): it sees every sample.
    let recorder_stop = Arc::new(AtomicBool::new(false));
    let recorder = spawn_recorder(cfg, opts, &spawner.with_stop(recorder_stop.clone()))?;
    let (threads, can_sim) = spawn_components(cfg, mode, opts, sim.as_ref(), &spawner)?;
    let tf_static = publish_static_transforms(cfg, &bus)?;
    let notifier = Notifier::from_env();
    let settings = Settings {
        status_interval_s: cfg.status.interval_s,
        watchdog: notifier.watchdog(),
        sim: mode == Mode::Sim,
    };
    let liveness = threads
        .iter()
        .map(|r| (r.name, r.liveness.clone()))
        .collect();
    let mut sup = Supervisor::new(settings, liveness, t_start);
    // READY once every thread runs its loop (devices opened or retrying), so that the
    // watchdog, which systemd arms at READY, starts on a daemon that has started.
    wait_until_started(&sup, &*clock, &stop);
    notifier.ready();
    let end = opts.duration.map(|d| t_start + d.as_nanos() as u64);
    while !stop.load(Ordering::Relaxed) && end.is_none_or(|e| clock.now_ns() < e) {
        let _ = health_sub.wait(Duration::from_millis(100));
        drain_health(&health_sub, &mut sup);
        if let Some(s) = &sim {
            s.pump();
        }
        let tick = sup.tick(clock.now_ns());
        if tick.second.is_some() {
            // hand the latched static transforms to subscribers that joined since
            if let Err(e) = tf_static.update_connections() {
                tracing::debug!(error = %e, "tf_static");
            }
        }
        act(tick, &sup, opts.bus_input, &notifier, &system_pub);
    }
    tracing::info!("shutting down");
    notifier.stopping();
    stop.store(true, Ordering::SeqCst);
    join(threads);
    drop(can_sim);
    recorder_stop.store(true, Ordering::SeqCst);
    join(recorder);
    // Final health reports from the stopped drivers.
    drain_health(&health_sub, &mut sup);
    drop(sim);
    Ok(RunSummary {
        health: sup.health().copied().collect(),
        secs: clock.secs_since(t_start),
    })
}

/// Waits until every thread has entered its loop or ended, at most
/// [`STARTUP_GRACE_NS`](crate::supervisor::STARTUP_GRACE_NS), or a stop.
fn wait_until_started(sup: &Supervisor, clock: &dyn Clock, stop: &AtomicBool) {
    let t0 = clock.now_ns();
    let limit = t0 + crate::supervisor::STARTUP_GRACE_NS;
    loop {
        let starting = sup.starting();
        let now = clock.now_ns();
        if starting.is_empty() {
            if now - t0 > 1_000_000_000 {
                tracing::info!(waited_s = (now - t0) as f64 / 1e9, "every thread started");
            }
            return;
        }
        if now >= limit || stop.load(Ordering::Relaxed) {
            tracing::warn!(
                threads = ?starting,
                "threads still starting; reporting ready anyway (the watchdog stops if they never run)"
            );
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Every health report waiting on the topic into the supervisor.
fn drain_health(sub: &viwo_bus::Subscriber<DeviceHealth>, sup: &mut Supervisor) {
    loop {
        match sub.recv() {
            Ok(Some(h)) => sup.on_health(h),
            Ok(None) => break,
            Err(e) => {
                tracing::warn!(error = %e, "health topic");
                break;
            }
        }
    }
}

/// Does what a supervisor tick asks: log, STATUS=, the `system` topic, the watchdog.
fn act(
    tick: Tick,
    sup: &Supervisor,
    bus_input: bool,
    notifier: &Notifier,
    system_pub: &Publisher<SystemHealth>,
) {
    for e in &tick.events {
        match e {
            Event::Degraded(d) => tracing::warn!(device = %d, "device degraded"),
            Event::Recovered(d) => tracing::info!(device = %d, "device recovered"),
            Event::ThreadEnded(name) => {
                tracing::error!(thread = name, "component thread ended unexpectedly");
            }
            Event::WatchdogWithheld(stuck) => tracing::error!(
                threads = ?stuck,
                "threads stopped making progress; withholding the watchdog ping"
            ),
        }
    }
    if let Some(line) = tick.status_line {
        if bus_input && !sup.any_device() {
            tracing::info!(
                target: "viwod::status",
                "bus input: no device readers here; the filter and the SLAM read what \
                 another process publishes (viwo replay)"
            );
        } else {
            tracing::info!(target: "viwod::status", "{line}");
        }
    }
    if let Some(second) = tick.second {
        notifier.status(&second.status);
        if let Err(e) = system_pub.publish(&second.system) {
            tracing::debug!(error = %e, "system health");
        }
    }
    if tick.ping_watchdog {
        notifier.watchdog_ping();
    }
}

fn join(threads: impl IntoIterator<Item = Running>) {
    for r in threads {
        if r.handle.join().is_err() {
            tracing::error!(thread = r.name, "component thread panicked");
        }
    }
}

/// The static transforms of `[tf]`, latched in the topic's history for late subscribers.
fn publish_static_transforms(
    cfg: &Config,
    bus: &Bus,
) -> Result<Publisher<StaticTransform>, StartError> {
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
    Ok(tf_static)
}

/// The field log, when `--log-dir` or `[log] dir` asks for one. Built (subscribed)
/// before any reader starts, so the log misses nothing.
fn spawn_recorder(
    cfg: &Config,
    opts: &RunOptions,
    spawner: &Spawner,
) -> Result<Option<Running>, StartError> {
    let Some(dir) = opts.log_dir.clone().or_else(|| cfg.log.dir.clone()) else {
        return Ok(None);
    };
    tracing::info!(dir = %dir.display(), "field log enabled");
    let log_cfg = cfg.log.clone();
    let r = spawner.spawn_component("recorder", None, move |cx| {
        let wall_s = viwo_core::time::wall_clock_unix_s();
        viwo_record::recorder::Recorder::new(cx.bus, log_cfg, &dir, cx.clock.clone(), wall_s)
            .map_err(|e| e.to_string())
    })?;
    Ok(Some(r))
}

/// The device readers, the filter, the camera and the SLAM, as `cfg` and `mode` ask;
/// with CAN in `--sim`, the simulated STM32 on the CAN interface too (stopped after
/// its reader).
fn spawn_components(
    cfg: &Config,
    mode: Mode,
    opts: &RunOptions,
    sim: Option<&SimSide>,
    spawner: &Spawner,
) -> Result<(Vec<Running>, Option<crate::can::SimCanDevice>), StartError> {
    let mut threads = Vec::new();
    let mut can_sim = None;
    let readers = !opts.bus_input;
    if !readers {
        tracing::info!("bus input: no device readers; the filter and the SLAM read the bus");
    }
    let imu_port = sim.map(SimSide::imu_port).or_else(|| cfg.imu.port.clone());
    if readers
        && cfg.imu.enabled
        && let Some(port) = imu_port
    {
        threads.push(spawn_imu(cfg, port, spawner)?);
    }
    if readers && cfg.stm32.enabled {
        let port = sim
            .map(SimSide::stm32_port)
            .or_else(|| cfg.stm32.port.clone());
        match (cfg.stm32.transport, port) {
            (Stm32Transport::Serial, Some(port)) => threads.push(spawn_wheel(cfg, port, spawner)?),
            (Stm32Transport::Can, _) => {
                let (r, dev) = crate::can::spawn_wheel_can(cfg, mode, spawner)?;
                threads.push(r);
                can_sim = dev;
            }
            (Stm32Transport::Serial, None) => {}
        }
    }
    if cfg.fusion.enabled {
        threads.push(spawn_fusion(cfg, mode, spawner)?);
    }
    let camera = match mode {
        Mode::Hardware => cfg.camera.enabled,
        Mode::Sim => cfg.sim.camera_enabled,
    };
    match (readers && camera, sim) {
        (true, None) => threads.push(crate::camera::spawn_camera(&cfg.camera, spawner)?),
        (true, Some(s)) => threads.push(spawn_sim_camera(cfg, s.t0_ns(), spawner)?),
        (false, _) => {}
    }
    if cfg.slam.enabled && (camera || opts.bus_input) {
        // The simulated camera's rolling shutter is known; a real one's is configured.
        let readout = sim.is_some().then_some(cfg.sim.camera.readout_s);
        threads.push(spawn_slam(cfg, readout, spawner)?);
    }
    if cfg.ros2.enabled {
        threads.push(spawn_ros2(cfg, mode, spawner)?);
    }
    if !cfg.view.listen.is_empty() {
        let settings = cfg.view.clone();
        threads.push(spawner.spawn_component("view", None, move |cx| {
            crate::view_thread::ViewThread::new(cx.bus, &settings).map_err(|e| e.to_string())
        })?);
    }
    tracing::info!(
        namespace = %cfg.bus.namespace,
        mode = ?mode,
        threads = threads.len(),
        "viwod running"
    );
    Ok((threads, can_sim))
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

fn spawn_imu(cfg: &Config, port: String, spawner: &Spawner) -> Result<Running, StartError> {
    let mut drv_cfg = cfg.imu.clone();
    drv_cfg.port = Some(port.clone());
    let connector = serial_connector("imu", &port, drv_cfg.baud)?;
    spawner.spawn_component("imu", Some("imu"), move |cx| {
        let out = BusOutputs::<ImuSample>::new(cx.bus).map_err(|e| e.to_string())?;
        Hi226Driver::new(drv_cfg, connector, cx.clock.clone(), out).map_err(|e| e.to_string())
    })
}

fn spawn_wheel(cfg: &Config, port: String, spawner: &Spawner) -> Result<Running, StartError> {
    let mut drv_cfg = cfg.stm32.clone();
    drv_cfg.port = Some(port.clone());
    let connector = serial_connector("stm32", &port, drv_cfg.baud)?;
    spawner.spawn_component("wheel", Some("wheel"), move |cx| {
        let limits = drv_cfg.commands;
        let out = BusOutputs::<WheelSample>::new(cx.bus).map_err(|e| e.to_string())?;
        let d = Stm32Driver::new(drv_cfg, connector, cx.clock.clone(), out)
            .map_err(|e| e.to_string())?;
        Commanded::on_bus(d, cx.bus, cx.clock.clone(), limits).map_err(|e| e.to_string())
    })
}

fn spawn_fusion(cfg: &Config, mode: Mode, spawner: &Spawner) -> Result<Running, StartError> {
    let filter = cfg.fusion_filter(mode)?;
    let on_wheel = cfg.fusion.publish_extrapolated;
    spawner.spawn_component("fusion", Some("fusion"), move |cx| {
        crate::fusion_thread::FusionThread::new(cx.bus, &filter, on_wheel, cx.clock.clone())
            .map_err(|e| e.to_string())
    })
}

fn spawn_ros2(cfg: &Config, mode: Mode, spawner: &Spawner) -> Result<Running, StartError> {
    let wheel = cfg.fusion_filter(mode)?.wheel;
    let geometry = crate::ros2_thread::WheelGeometry {
        radius_m: wheel.wheel_radius_m,
        track_m: wheel.track_width_m,
    };
    let settings = cfg.ros2.clone();
    spawner.spawn_component("ros2", None, move |cx| {
        crate::ros2_thread::Ros2Thread::new(cx.bus, &settings, geometry, cx.clock.clone())
            .map_err(|e| e.to_string())
    })
}

fn spawn_slam(
    cfg: &Config,
    readout_s: Option<f64>,
    spawner: &Spawner,
) -> Result<Running, StartError> {
    let mut slam_cfg = cfg.slam.clone();
    if let Some(r) = readout_s {
        slam_cfg.tracking.readout_s.get_or_insert(r);
    }
    // The odometry gates the camera only where it carries the IMU (Slam::set_prior_gate).
    let prior_gate = cfg.fusion.filter.mode.uses_imu();
    let fused = cfg.fusion.filter.mode;
    let wheels = fused.wheel_updates() || fused.wheel_input();
    let t_base_cam = cfg.slam_base_cam()?;
    // Not realtime: the SLAM must never delay the IMU reader or the filter.
    spawner.spawn_component("slam", None, move |cx| {
        crate::slam_thread::SlamThread::new(cx.bus, slam_cfg, t_base_cam, cx.clock.clone())
            .map(|s| s.with_prior_gate(prior_gate).with_wheeled_base(wheels))
            .map_err(|e| e.to_string())
    })
}

fn spawn_sim_camera(cfg: &Config, t0_ns: u64, spawner: &Spawner) -> Result<Running, StartError> {
    let sim = cfg.sim.clone();
    spawner.spawn_component("camera", Some("camera"), move |cx| {
        let world = viwo_sim::world::World::named(sim.world_name());
        crate::sim_camera::SimCamera::new(
            sim.camera,
            world,
            sim.motion(),
            sim.seed.wrapping_add(7),
            cx.clock.clone(),
            t0_ns,
            cx.bus,
        )
        .map_err(|e| e.to_string())
    })
}

/// The simulated devices of `--sim` and what the supervisor does for them: their truth
/// onto `sim/truth`, fault requests from `viwo sim fault`.
struct SimSide {
    sim: Simulation,
    _dir: Option<tempfile::TempDir>,
    truth_rx: Receiver<Truth>,
    truth_pub: Publisher<SimTruth>,
    server: Server<SimCommand>,
    motion: Arc<dyn Motion>,
}

impl SimSide {
    fn start(
        cfg: &Config,
        opts: &RunOptions,
        bus: &Bus,
        clock: &Arc<dyn Clock>,
    ) -> Result<SimSide, StartError> {
        let (dir, tmp) = sim_dir(opts)?;
        let (tx, truth_rx) = std::sync::mpsc::sync_channel::<Truth>(4096);
        let sink = |tx: std::sync::mpsc::SyncSender<Truth>| -> TruthSink {
            // Never block the device thread: drop truth if the supervisor lags.
            Box::new(move |t: &Truth| {
                let _ = tx.try_send(*t);
            })
        };
        let sim = Simulation::start_with_sinks(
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
            imu = %sim.imu.path().display(),
            stm32 = %sim.stm32.path().display(),
            "simulated devices started"
        );
        Ok(SimSide {
            sim,
            _dir: tmp,
            truth_rx,
            truth_pub: bus.publisher::<SimTruth>()?,
            server: bus.server::<SimCommand>()?,
            motion: cfg.sim.motion(),
        })
    }

    fn imu_port(&self) -> String {
        path_str(self.sim.imu.path())
    }

    fn stm32_port(&self) -> String {
        path_str(self.sim.stm32.path())
    }

    fn t0_ns(&self) -> u64 {
        self.sim.t0_ns
    }

    /// Publishes the truth that arrived, answers the fault requests waiting.
    fn pump(&self) {
        while let Ok(t) = self.truth_rx.try_recv() {
            let msg = sim_truth(&t, &*self.motion, self.sim.t0_ns);
            if let Err(e) = self.truth_pub.publish(&msg) {
                tracing::debug!(error = %e, "sim truth not published");
            }
        }
        if let Err(e) = self.server.serve(|cmd| apply_sim_command(&self.sim, cmd)) {
            tracing::warn!(error = %e, "simulator control");
        }
    }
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

/// The bus message for one simulated sample's truth.
fn sim_truth(t: &Truth, motion: &dyn Motion, t0_ns: u64) -> SimTruth {
    let (t_true_s, device, raw) = match t {
        Truth::Imu(s) => (s.t_true_s, DeviceKind::Imu, s.sol.time_ms),
        Truth::Wheel(w) => (w.t_true_s, DeviceKind::Wheel, w.msg.t_us),
    };
    let st = motion.state(t_true_s);
    let mut m = SimTruth {
        t_true_ns: t0_ns + (t_true_s * 1e9).round() as u64,
        t_wire_ns: t.t_wire_ns(),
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

fn path_str(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}
