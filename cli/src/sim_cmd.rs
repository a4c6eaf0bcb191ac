//! `viwo sim fault|generate|vo`: the simulated devices of `viwod --sim` and offline
//! simulated data.

use std::time::Duration;

use anyhow::{Result, bail};
use viwo_bus::{DeviceKind, SimCommand, SimFault};

use crate::bus_tools::open_bus;
use crate::{sim_generate, vo_cmd};

/// `viwo sim`.
#[derive(Debug, clap::Subcommand)]
pub enum SimCmd {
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

impl SimCmd {
    /// Whether the command talks to the bus.
    pub fn uses_bus(&self) -> bool {
        matches!(self, SimCmd::Fault { .. })
    }
}

/// `viwo sim ...`.
pub fn run(ns: &str, cmd: &SimCmd) -> Result<()> {
    match cmd {
        SimCmd::Fault {
            device,
            fault: f,
            param,
        } => fault(ns, device, f, *param),
        SimCmd::Generate(args) => sim_generate::run(args),
        SimCmd::Vo(a) => vo_cmd::run(a),
    }
}

/// `viwo sim fault DEVICE FAULT [--param N]`.
fn fault(ns: &str, device: &str, fault: &str, param: u32) -> Result<()> {
    let device = match device {
        "imu" => DeviceKind::Imu,
        "wheel" | "stm32" => DeviceKind::Wheel,
        "all" => DeviceKind::Unknown,
        other => bail!("unknown device '{other}' (imu, stm32, all)"),
    };
    let Some(f) = SimFault::ALL.iter().find(|f| f.name() == fault) else {
        bail!(
            "unknown fault '{fault}'; faults: {}",
            SimFault::ALL
                .iter()
                .map(|f| f.name())
                .collect::<Vec<_>>()
                .join(", ")
        );
    };
    let bus = open_bus(ns, "sim")?;
    let client = bus.client::<SimCommand>()?;
    let cmd = SimCommand {
        seq: u64::from(std::process::id()),
        param,
        device: device as u8,
        fault: *f as u8,
        reserved: [0; 2],
    };
    match client.call(&cmd, Duration::from_secs(2))? {
        None => bail!("no simulator answered on {ns}/sim/control (is `viwod --sim` running?)"),
        Some(ack) if ack.devices == 0 => bail!("the simulator rejected {}", f.name()),
        Some(_) => {}
    }
    println!(
        "sent {} to {}",
        f.name(),
        if device == DeviceKind::Unknown {
            "all devices"
        } else {
            device.name()
        }
    );
    Ok(())
}
