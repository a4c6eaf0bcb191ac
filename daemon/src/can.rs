//! `[stm32] transport = "can"`: the wheel reader thread on a SocketCAN interface, and
//! with `--sim` the simulated STM32 on that same interface (`vcan0` in the HIL VM).
//!
//! Started like every other reader (`Spawner::spawn_component` with the bus outputs); the only extra
//! step is the check that the kernel has CAN at all, done before any thread starts so
//! that viwod exits with that reason instead of retrying an interface that cannot exist.

use viwo_bus::WheelSample;
use viwo_drivers::stm32_can::{SocketCanConnector, Stm32CanDriver, probe_can_support};
use viwo_sim::Stm32Model;
use viwo_sim::can::{CanPort, CanSimOptions, spawn_can_device};

use crate::config::{Config, Mode};
use crate::runner::{BusOutputs, Running, Spawner, StartError};
use crate::wheel_cmd::Commanded;

/// The interface `--sim` uses when `[stm32] interface` is not set.
pub const SIM_INTERFACE: &str = "vcan0";

/// The simulated STM32 on the CAN interface (`--sim`); it stops when dropped.
pub type SimCanDevice = viwo_sim::can::CanDeviceHandle;

/// Starts the wheel reader on `[stm32] interface`; with `mode == Mode::Sim` also the
/// simulated STM32 (the `[sim.stm32]` model) on that interface, returned to be dropped
/// after the reader has stopped.
///
/// # Errors
///
/// [`StartError::Device`] when the kernel has no CAN support, no interface is
/// configured, the simulator cannot open the interface (with `--sim`) or the driver
/// cannot be built; [`StartError::Thread`] when a thread cannot be spawned.
pub fn spawn_wheel_can(
    cfg: &Config,
    mode: Mode,
    spawner: &Spawner,
) -> Result<(Running, Option<SimCanDevice>), StartError> {
    let device_err = |message: String| StartError::Device {
        device: "stm32",
        message,
    };
    probe_can_support().map_err(|e| device_err(e.to_string()))?;
    let interface = match (&cfg.stm32.interface, mode) {
        (Some(i), _) => i.clone(),
        (None, Mode::Sim) => SIM_INTERFACE.to_string(),
        (None, Mode::Hardware) => {
            return Err(device_err(
                "[stm32] interface is required for transport = \"can\" (e.g. \"can0\")".into(),
            ));
        }
    };
    let clock = spawner.clock().clone();
    let sim = match mode {
        Mode::Sim => {
            let port = CanPort::open(&interface).map_err(|e| device_err(e.to_string()))?;
            let model = Stm32Model::new(
                cfg.sim.stm32.clone(),
                cfg.sim.motion(),
                cfg.sim.seed.wrapping_add(2),
            );
            let t0 = clock.now_ns();
            let dev = spawn_can_device(
                model,
                port,
                CanSimOptions::default(),
                clock.clone(),
                t0,
                cfg.sim.seed.wrapping_add(3),
                None,
            )
            .map_err(|source| StartError::Thread {
                name: "sim-stm32-can".into(),
                source,
            })?;
            tracing::info!(interface = %interface, "simulated STM32 started on CAN");
            Some(dev)
        }
        Mode::Hardware => None,
    };
    let mut drv_cfg = cfg.stm32.clone();
    drv_cfg.interface = Some(interface.clone());
    let reader = spawner.spawn_component("wheel", Some("wheel"), move |cx| {
        let out = BusOutputs::<WheelSample>::new(cx.bus).map_err(|e| e.to_string())?;
        let limits = drv_cfg.commands;
        let connector = SocketCanConnector::new(&interface);
        let d = Stm32CanDriver::new(drv_cfg, connector, cx.clock.clone(), out)
            .map_err(|e| e.to_string())?;
        Commanded::on_bus(d, cx.bus, cx.clock.clone(), limits).map_err(|e| e.to_string())
    })?;
    Ok((reader, sim))
}
