//! `viwo`: the command-line companion of viwod. Each command is one module with its
//! arguments and its `run`; this file only parses and dispatches.

mod access;
mod bus_tools;
mod check_config;
mod decode;
mod delay;
mod echo;
mod eval_cmd;
mod fusion_cmd;
mod hz;
mod latency;
mod log_cmd;
mod log_samples;
mod map_cmd;
mod replay;
mod replay_slam;
mod robot_cmd;
mod sim_cmd;
mod sim_generate;
mod slam_cmd;
mod snapshot;
mod soak;
mod status;
mod tf;
mod topics;
mod vo_cmd;

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Result;
use clap::{Parser, Subcommand};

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

/// Every topic of the bus's table, for the help and the argument check.
fn topic_names() -> clap::builder::PossibleValuesParser {
    clap::builder::PossibleValuesParser::new(viwo_bus::TOPICS.iter().map(|t| t.name))
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// List the topics on the bus.
    Topics,
    /// Print every message of a topic as one JSON object per line.
    Echo(echo::EchoArgs),
    /// Measure the rate of a topic.
    Hz(hz::HzArgs),
    /// How old each message of a topic is on arrival (receive time minus its stamp).
    Delay(delay::DelayArgs),
    /// The pipeline's latency per stage in `viwod --sim`: IMU and encoder frames from
    /// the wire to the fused pose, camera frames to the corrected pose.
    Latency(latency::LatencyArgs),
    /// Field logs: summary and recovery.
    Log {
        #[command(subcommand)]
        cmd: log_cmd::LogCmd,
    },
    /// Replay a field log into the bus (IMU, wheels), or (--pipeline) offline through the
    /// filter and, when the log has camera frames, the SLAM ⇄ filter closed loop.
    Replay(replay::ReplayArgs),
    /// Save the next camera frame: color PNG, colormapped depth, 16-bit depth (mm).
    Snapshot(snapshot::SnapshotArgs),
    /// Print the coordinate frame tree (static mounts and time-stamped transforms).
    Tf(tf::TfArgs),
    /// Send commands to the robot (through viwod to the STM32).
    #[command(name = "cmd")]
    Command {
        #[command(subcommand)]
        cmd: robot_cmd::RobotCmd,
    },
    /// Show the health of every device as a table.
    Status(status::StatusArgs),
    /// Decode a raw capture (bytes as read from the port) into JSON lines.
    Decode(decode::DecodeArgs),
    /// Check a viwod config file; prints every problem with its key path.
    CheckConfig(check_config::CheckConfigArgs),
    /// Control the simulated devices of `viwod --sim`.
    Sim {
        #[command(subcommand)]
        cmd: sim_cmd::SimCmd,
    },
    /// Evaluate trajectories (APE/RPE like evo) and pipelines.
    Eval {
        #[command(subcommand)]
        cmd: eval_cmd::EvalCmd,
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
        cmd: map_cmd::MapCmd,
    },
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
        | Cmd::Echo(_)
        | Cmd::Hz(_)
        | Cmd::Delay(_)
        | Cmd::Latency(_)
        | Cmd::Status(_)
        | Cmd::Command { .. }
        | Cmd::Tf(_)
        | Cmd::Snapshot(_)
        | Cmd::Soak(_) => true,
        Cmd::Sim { cmd } => cmd.uses_bus(),
        Cmd::Replay(a) => !a.pipeline && a.view.is_none(),
        _ => false,
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    let ns = cli.namespace.unwrap_or_else(viwo_bus::namespace_from_env);
    if uses_bus(&cli.cmd) {
        access::ensure_bus_access(&ns)?;
    }
    match cli.cmd {
        Cmd::Topics => topics::run(&ns)?,
        Cmd::Soak(args) => {
            if !soak::soak(&ns, &args, stop_flag()?)? {
                return Ok(ExitCode::from(1));
            }
        }
        Cmd::Echo(a) => echo::run(&ns, &a, stop_flag()?)?,
        Cmd::Hz(a) => hz::run(&ns, &a, stop_flag()?)?,
        Cmd::Delay(a) => delay::run(&ns, &a, stop_flag()?)?,
        Cmd::Latency(a) => latency::run(&ns, &a, stop_flag()?)?,
        Cmd::Status(a) => status::run(&ns, &a)?,
        Cmd::Command { cmd } => robot_cmd::run(&ns, &cmd, stop_flag()?)?,
        Cmd::Tf(a) => tf::run(&ns, &a)?,
        Cmd::Snapshot(a) => snapshot::run(&ns, &a)?,
        Cmd::Log { cmd } => log_cmd::run(&cmd)?,
        Cmd::Replay(a) => replay::run(&ns, a, stop_flag)?,
        Cmd::Decode(a) => decode::run(&a)?,
        Cmd::CheckConfig(a) => return Ok(check_config::run(&a)),
        Cmd::Sim { cmd } => sim_cmd::run(&ns, &cmd)?,
        Cmd::Eval { cmd } => return eval_cmd::run(&cmd),
        Cmd::Map { cmd } => map_cmd::run(&cmd)?,
        Cmd::Allan(a) => eval_cmd::allan(&a)?,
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
