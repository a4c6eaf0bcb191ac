//! `viwo`: the command-line companion of viwod.

mod access;
mod bus_tools;
mod decode;
mod fusion_cmd;
mod log_cmd;
mod map_cmd;
mod replay_slam;
mod sim_generate;
mod slam_cmd;
mod snapshot;
mod soak;
mod vo_cmd;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Result;
use clap::{Parser, Subcommand, ValueEnum};
use viwod::{Config, ConfigError, Mode};

/// Inspect and operate viwo: bus tools like the ROS ones, capture decoders, config checks.
#[derive(Debug, Parser)]
#[command(name = "viwo", version, about)]
struct Cli {
    /// Bus namespace (default: $VIWO_NAMESPACE, else "viwo"; must match viwod's).
    #[arg(long, global = true)]
    namespace: Option<String>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum RobotCmd {
    /// Wheel speeds, rad/s (positive: forward), on the `wheel_cmd` topic. The STM32
    /// stops the wheels when the TTL passes without a newer command; with --for-s the
    /// command is repeated at --rate-hz until then (Ctrl-C sends a stop).
    Wheels {
        /// Left wheel, rad/s.
        #[arg(allow_negative_numbers = true)]
        left: f32,
        /// Right wheel, rad/s.
        #[arg(allow_negative_numbers = true)]
        right: f32,
        /// Time to live at the MCU, ms.
        #[arg(long, default_value_t = 300)]
        ttl_ms: u16,
        /// Keep sending for this long, s (default: once).
        #[arg(long, value_name = "S")]
        for_s: Option<f64>,
        /// Repeat rate with --for-s, Hz.
        #[arg(long, default_value_t = 10.0)]
        rate_hz: f64,
    },
}

/// Every topic of the bus's table, for the help and the argument check.
fn topic_names() -> clap::builder::PossibleValuesParser {
    clap::builder::PossibleValuesParser::new(viwo_bus::TOPICS.iter().map(|t| t.name))
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// List the topics on the bus.
    Topics,
    /// Print every message of a topic as one JSON object per line.
    Echo {
        /// Topic (`viwo topics` lists what the bus has).
        #[arg(value_parser = topic_names())]
        topic: String,
        /// Stop after this many messages.
        #[arg(long, short = 'n')]
        count: Option<u64>,
    },
    /// Measure the rate of a topic.
    Hz {
        /// Topic (`viwo topics` lists what the bus has).
        #[arg(value_parser = topic_names())]
        topic: String,
        /// Measure this long, then print the result and exit (default: until Ctrl-C).
        #[arg(long, value_name = "S")]
        duration: Option<f64>,
    },
    /// Field logs: summary and recovery.
    Log {
        #[command(subcommand)]
        cmd: LogCmd,
    },
    /// Replay a field log into the bus (IMU, wheels), or (--pipeline) offline through the
    /// filter and, when the log has camera frames, the SLAM ⇄ filter closed loop.
    Replay {
        /// The MCAP log.
        file: PathBuf,
        /// Speed factor (2 = twice as fast).
        #[arg(long, default_value_t = 1.0)]
        rate: f64,
        /// Start over at the end.
        #[arg(long = "loop")]
        looping: bool,
        /// Run the daemon's filter over the log as fast as possible instead of publishing.
        #[arg(long)]
        pipeline: bool,
        /// With --pipeline: the daemon config whose [fusion] to use.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// With --pipeline: write the filter output as TUM.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// With --pipeline, a log with camera frames: write the replayed SLAM's
        /// `T_map_base` per frame as TUM.
        #[arg(long, value_name = "FILE", requires = "pipeline")]
        slam_out: Option<PathBuf>,
        /// With --pipeline: save the replayed SLAM's map (SQLite) here.
        #[arg(long, value_name = "MAP.db", requires = "pipeline")]
        map: Option<PathBuf>,
        /// With --pipeline: only the filter, not the SLAM, even if the log has frames.
        #[arg(long, requires = "pipeline")]
        no_slam: bool,
    },
    /// Save the next camera frame: color PNG, colormapped depth, 16-bit depth (mm).
    Snapshot {
        /// Color image file; depth goes next to it (`<name>_depth.png`, `<name>_depth16.png`).
        #[arg(long, default_value = "frame.png")]
        out: PathBuf,
        /// Wait this long for a frame, s.
        #[arg(long, default_value_t = 5.0)]
        timeout: f64,
    },
    /// Print the coordinate frame tree (static mounts and time-stamped transforms).
    Tf {
        /// Listen this long, s.
        #[arg(long, default_value_t = 1.0)]
        wait: f64,
    },
    /// Send commands to the robot (through viwod to the STM32).
    #[command(name = "cmd")]
    Command {
        #[command(subcommand)]
        cmd: RobotCmd,
    },
    /// Show the health of every device as a table.
    Status {
        /// Listen this long for reports, s.
        #[arg(long, default_value_t = 1.5)]
        wait: f64,
    },
    /// Decode a raw capture (bytes as read from the port) into JSON lines.
    Decode {
        /// The protocol.
        protocol: Protocol,
        /// The capture file.
        file: PathBuf,
    },
    /// Check a viwod config file; prints every problem with its key path.
    CheckConfig {
        /// The file.
        file: PathBuf,
        /// Check it for `viwod --sim` (device ports not required).
        #[arg(long)]
        sim: bool,
    },
    /// Control the simulated devices of `viwod --sim`.
    Sim {
        #[command(subcommand)]
        cmd: SimCmd,
    },
    /// Evaluate trajectories (APE/RPE like evo) and pipelines.
    Eval {
        #[command(subcommand)]
        cmd: EvalCmd,
    },
    /// Allan deviation of IMU data (EuRoC csv): white noise, bias instability, random walk.
    Allan(viwo_eval::cmd::AllanArgs),
    /// Run `viwod --sim` (or watch a running daemon) for a while: a row per interval of
    /// SLAM and fused error against the simulator's truth, visual pose rate and age,
    /// frames, loops, keyframes, RSS, CPU and log size.
    Soak(soak::SoakArgs),
    /// SLAM maps (the SQLite database of viwod's SLAM or `viwo eval slam --map`).
    Map {
        #[command(subcommand)]
        cmd: MapCmd,
    },
}

#[derive(Debug, Subcommand)]
enum MapCmd {
    /// Nodes, links by kind, time span, camera, size (like `ros2 bag info`).
    Info {
        /// The map database.
        #[arg(value_name = "MAP.db")]
        map: PathBuf,
    },
    /// Dense cloud (PLY/PCD), occupancy grid (PNG + YAML), keyframe trajectory (TUM).
    Export(map_cmd::ExportArgs),
}

#[derive(Debug, Subcommand)]
enum EvalCmd {
    /// Absolute pose error (evo_ape).
    Ape(viwo_eval::cmd::ApeArgs),
    /// Relative pose error (evo_rpe).
    Rpe(viwo_eval::cmd::RpeArgs),
    /// Run the VIWO filter offline over IMU/wheel/visual files; writes TUM at IMU rate.
    Fusion(fusion_cmd::FusionArgs),
    /// Run the SLAM ⇄ filter closed loop of viwod over a dataset (`viwo sim generate`),
    /// as fast as possible; writes TUM, prints tracking, loops, timing and APE.
    Slam(slam_cmd::EvalSlamArgs),
}

#[derive(Debug, Subcommand)]
enum LogCmd {
    /// Topics, counts, rates, MB and MB/h (like `mcap info`) of a log file (with its
    /// camera file) or a log directory, and how many hours the size caps keep.
    Info {
        /// An MCAP log, or a directory of them.
        file: PathBuf,
        /// The daemon config whose [log] caps to apply (default: the built-in caps).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Rewrite a log with its camera images compressed (JPEG colour, PNG depth), as the
    /// recorder writes them with camera_format = "compressed".
    Compress {
        /// The MCAP log (its camera file is read with it).
        file: PathBuf,
        /// Write the new files here.
        #[arg(long, value_name = "DIR")]
        out_dir: PathBuf,
        /// The daemon config whose [log] settings to apply (camera_max_hz, jpeg_quality).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Rewrite a file cut short (crash, power loss, full disk) into a complete one.
    Recover {
        /// The MCAP log.
        file: PathBuf,
    },
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Protocol {
    /// HiPNUC Hi226 (0x5A 0xA5 frames).
    Hi226,
    /// STM32 serial (COBS frames).
    Stm32,
}

#[derive(Debug, Subcommand)]
enum SimCmd {
    /// Inject a fault: garbage, bad-crc, drop-byte, stall, unplug, replug, unplug-for.
    Fault {
        /// imu, stm32 or all.
        device: String,
        /// The fault.
        fault: String,
        /// Bytes for garbage, ms for stall and unplug-for.
        #[arg(long, default_value_t = 100)]
        param: u32,
    },
    /// Generate an offline dataset (IMU, wheel ticks, RGB-D frames, ground truth) from the
    /// simulator, deterministically from a seed.
    Generate(sim_generate::GenerateArgs),
    /// Simulated visual poses (noise, outliers, dropouts or drift) from a ground-truth TUM file.
    Vo(vo_cmd::VoArgs),
}

fn check_config(file: &std::path::Path, sim: bool) -> ExitCode {
    let mode = if sim { Mode::Sim } else { Mode::Hardware };
    match Config::load(file, mode) {
        Ok(_) => {
            println!("{}: OK", file.display());
            ExitCode::SUCCESS
        }
        Err(ConfigError::Invalid { path, problems }) => {
            for p in &problems {
                eprintln!("{}: {p}", path.display());
            }
            eprintln!("{}: {} problem(s)", path.display(), problems.len());
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("viwo: {e}");
            ExitCode::from(2)
        }
    }
}

/// The error and its causes, `: `-separated, without repeating a cause that an error's
/// own message already quotes (`file: No such file (os error 2)` once, not twice).
fn report(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for cause in e.chain() {
        let c = cause.to_string();
        if !msg.contains(&c) {
            if !msg.is_empty() {
                msg.push_str(": ");
            }
            msg.push_str(&c);
        }
    }
    msg
}

fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone())?;
    }
    Ok(stop)
}

/// Whether the command talks to the bus (and so needs [`access::ensure_bus_access`]).
fn uses_bus(cmd: &Cmd) -> bool {
    match cmd {
        Cmd::Topics
        | Cmd::Echo { .. }
        | Cmd::Hz { .. }
        | Cmd::Status { .. }
        | Cmd::Command { .. }
        | Cmd::Tf { .. }
        | Cmd::Snapshot { .. }
        | Cmd::Soak(_)
        | Cmd::Sim {
            cmd: SimCmd::Fault { .. },
        } => true,
        Cmd::Replay { pipeline, .. } => !pipeline,
        _ => false,
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    let ns = cli.namespace.unwrap_or_else(viwo_bus::namespace_from_env);
    if uses_bus(&cli.cmd) {
        access::ensure_bus_access(&ns)?;
    }
    match cli.cmd {
        Cmd::Topics => bus_tools::topics(&ns)?,
        Cmd::Soak(args) => {
            if !soak::soak(&ns, &args, stop_flag()?)? {
                return Ok(ExitCode::from(1));
            }
        }
        Cmd::Echo { topic, count } => bus_tools::echo(&ns, &topic, count, stop_flag()?)?,
        Cmd::Hz { topic, duration } => bus_tools::hz(&ns, &topic, duration, stop_flag()?)?,
        Cmd::Status { wait } => bus_tools::status(&ns, wait)?,
        Cmd::Command {
            cmd:
                RobotCmd::Wheels {
                    left,
                    right,
                    ttl_ms,
                    for_s,
                    rate_hz,
                },
        } => bus_tools::cmd_wheels(
            &ns,
            [left, right],
            ttl_ms,
            for_s.unwrap_or(0.0),
            rate_hz,
            stop_flag()?,
        )?,
        Cmd::Tf { wait } => bus_tools::tf(&ns, wait)?,
        Cmd::Snapshot { out, timeout } => snapshot::run(&ns, &out, timeout)?,
        Cmd::Log {
            cmd: LogCmd::Info { file, config },
        } => log_cmd::info(&file, config.as_deref())?,
        Cmd::Log {
            cmd:
                LogCmd::Compress {
                    file,
                    out_dir,
                    config,
                },
        } => log_cmd::compress(&file, &out_dir, config.as_deref())?,
        Cmd::Log {
            cmd: LogCmd::Recover { file },
        } => log_cmd::recover(&file)?,
        Cmd::Replay {
            file,
            rate,
            looping,
            pipeline,
            config,
            out,
            slam_out,
            map,
            no_slam,
        } => {
            if pipeline {
                let args = log_cmd::PipelineArgs {
                    config,
                    out,
                    slam_out,
                    map,
                    no_slam,
                };
                log_cmd::pipeline(&file, &args)?
            } else {
                log_cmd::replay(&ns, &file, rate, looping, stop_flag()?)?
            }
        }
        Cmd::Decode { protocol, file } => {
            let mut out = std::io::stdout().lock();
            let mut err = std::io::stderr().lock();
            let errors = match protocol {
                Protocol::Hi226 => decode::hi226_file(&file, &mut out, &mut err)?,
                Protocol::Stm32 => decode::stm32_file(&file, &mut out, &mut err)?,
            };
            // Damaged frames are findings, not failures: exit 0, the summary says it.
            let _ = errors;
        }
        Cmd::CheckConfig { file, sim } => return Ok(check_config(&file, sim)),
        Cmd::Sim { cmd } => match cmd {
            SimCmd::Fault {
                device,
                fault,
                param,
            } => bus_tools::sim_fault(&ns, &device, &fault, param)?,
            SimCmd::Generate(args) => sim_generate::run(&args)?,
            SimCmd::Vo(a) => vo_cmd::run(&a)?,
        },
        Cmd::Eval { cmd } => {
            let mut out = std::io::stdout().lock();
            match cmd {
                EvalCmd::Ape(a) => viwo_eval::cmd::run_ape(&a, &mut out)?,
                EvalCmd::Rpe(a) => viwo_eval::cmd::run_rpe(&a, &mut out)?,
                EvalCmd::Fusion(a) => fusion_cmd::run(&a)?,
                EvalCmd::Slam(a) => return slam_cmd::run(&a),
            }
        }
        Cmd::Map { cmd } => match cmd {
            MapCmd::Info { map } => map_cmd::info(&map)?,
            MapCmd::Export(a) => map_cmd::export(&a)?,
        },
        Cmd::Allan(a) => viwo_eval::cmd::run_allan(&a, &mut std::io::stdout().lock())?,
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            // A closed stdout (e.g. `viwo echo imu | head`) is a normal way to stop.
            if let Some(io) = e.downcast_ref::<std::io::Error>()
                && io.kind() == std::io::ErrorKind::BrokenPipe
            {
                return ExitCode::SUCCESS;
            }
            eprintln!("viwo: {}", report(&e));
            ExitCode::from(1)
        }
    }
}
