//! `viwod`: the viwo localization daemon.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use clap::Parser;
use viwod::{Config, ConfigError, Mode, RunOptions};

/// The viwo localization daemon: reads the IMU, wheel encoders and camera, and shares
/// every sample zero-copy over iceoryx2.
#[derive(Debug, Parser)]
#[command(name = "viwod", version, about)]
struct Args {
    /// Run against simulated devices on ptys (no hardware needed).
    #[arg(long)]
    sim: bool,
    /// Configuration file (else $VIWO_CONFIG, else /etc/viwo/viwod.toml; with --sim the
    /// built-in defaults are used when none is given).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Bus namespace (overrides [bus] namespace and $VIWO_NAMESPACE).
    #[arg(long)]
    namespace: Option<String>,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// With --sim: no synthetic camera (it costs about a core at 30 fps).
    #[arg(long)]
    no_camera: bool,
    /// Publish odometry, TF, IMU and diagnostics to ROS 2 and take /cmd_vel (`[ros2]`
    /// enabled; DDS, no ROS installation needed).
    #[arg(long)]
    ros2: bool,
    /// Serve the live view to Foxglove on ADDR:PORT (`[view] listen`; without a value
    /// 127.0.0.1:8765). Open `ws://ADDR:PORT` in Foxglove, over `ssh -L` for a robot.
    #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1,
          default_missing_value = viwo_view::DEFAULT_LISTEN)]
    view: Option<String>,
    /// Read no devices: run the filter and the SLAM on the IMU, wheel and camera topics
    /// another process publishes, e.g. `viwo replay LOG` (the built-in defaults are used
    /// when no config is given).
    #[arg(long, conflicts_with = "sim")]
    bus_input: bool,
    /// Record the field log (MCAP) into DIR (overrides `[log] dir`).
    #[arg(long, value_name = "DIR")]
    log_dir: Option<PathBuf>,
    /// Directory for the simulated devices' ptys (default: a private temporary one).
    #[arg(long, value_name = "DIR")]
    sim_dir: Option<PathBuf>,
    /// Log filter, e.g. `info`, `viwod=debug` (else $RUST_LOG, else info).
    #[arg(long, value_name = "FILTER")]
    log: Option<String>,
    /// Fault injection for watchdog tests: THREAD:SECONDS makes that thread (imu, wheel)
    /// stop processing after SECONDS, as a thread stuck in a driver call would.
    #[arg(long, value_name = "THREAD:SECONDS", hide = true)]
    debug_hang: Option<String>,
}

fn parse_hang(s: &str) -> Result<viwod::DebugHang, String> {
    let (thread, secs) = s
        .split_once(':')
        .ok_or_else(|| format!("--debug-hang wants THREAD:SECONDS, got '{s}'"))?;
    let secs: f64 = secs
        .parse()
        .map_err(|_| format!("--debug-hang: '{secs}' is not a number of seconds"))?;
    Ok(viwod::DebugHang {
        thread: thread.to_string(),
        after: Duration::from_secs_f64(secs.max(0.0)),
    })
}

fn init_logging(filter: Option<&str>) {
    let filter = filter
        .map(String::from)
        .or_else(|| std::env::var("RUST_LOG").ok())
        .unwrap_or_else(|| "info".to_string());
    // RustDDS (the ros2 thread's DDS) warns about every locator it cannot use, e.g. the
    // multicast group on a loopback-only host: its errors only, unless asked for by name.
    let filter = if filter.contains("rustdds") {
        filter
    } else {
        format!("{filter},rustdds=error,ros2_client=error")
    };
    let env = tracing_subscriber::EnvFilter::try_new(&filter)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(env)
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

fn main() -> ExitCode {
    let args = Args::parse();
    init_logging(args.log.as_deref());
    let mode = if args.sim { Mode::Sim } else { Mode::Hardware };
    let path = Config::locate(args.config.as_deref());
    let cfg = match (&path, mode) {
        (Some(p), _) => Config::load(p, mode),
        (None, Mode::Sim) => Ok(Config::default()),
        (None, Mode::Hardware) if args.bus_input => Ok(Config::default()),
        (None, Mode::Hardware) => Err(ConfigError::NotFound),
    };
    let mut cfg = match cfg {
        Ok(c) => c,
        Err(e) => {
            eprintln!("viwod: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(ns) = args.namespace {
        cfg.bus.namespace = ns;
    }
    if args.no_camera {
        cfg.sim.camera_enabled = false;
    }
    if args.ros2 {
        cfg.ros2.enabled = true;
    }
    if let Some(addr) = args.view {
        cfg.view.listen = addr;
        if let Err(e) = viwo_view::parse_listen(&cfg.view.listen) {
            eprintln!("viwod: --view: {e}");
            return ExitCode::from(2);
        }
    }
    if let Some(p) = &path {
        tracing::info!(config = %p.display(), "configuration loaded");
    }
    let stop = Arc::new(AtomicBool::new(false));
    // SIGHUP (the terminal of a viwod started by hand closed, e.g. an ssh logout) is a
    // clean stop too: the map and the log are saved and closed, not lost.
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        if let Err(e) = signal_hook::flag::register(sig, stop.clone()) {
            eprintln!("viwod: cannot install the signal handler: {e}");
            return ExitCode::from(1);
        }
    }
    let debug_hang = match args.debug_hang.as_deref().map(parse_hang).transpose() {
        Ok(h) => h,
        Err(e) => {
            eprintln!("viwod: {e}");
            return ExitCode::from(2);
        }
    };
    let opts = RunOptions {
        duration: args.duration.map(Duration::from_secs_f64),
        sim_dir: args.sim_dir,
        debug_hang,
        bus_input: args.bus_input,
        log_dir: args.log_dir,
    };
    match viwod::run(&cfg, mode, &opts, stop) {
        Ok(summary) => {
            tracing::info!(
                secs = format!("{:.1}", summary.secs),
                "stopped: {}",
                viwod::status::format_line(summary.health.iter())
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            tracing::error!("{e}");
            eprintln!("viwod: {e}");
            ExitCode::from(1)
        }
    }
}
