//! `[stm32] transport = "can"`: the wheel reader thread on a SocketCAN interface, and
//! with `--sim` the simulated STM32 on that same interface (`vcan0` in the HIL VM).
//!
//! Started like every other reader (`run::drive` with the bus outputs); the only extra
//! step is the check that the kernel has CAN at all, done before any thread starts so
//! that viwod exits with that reason instead of retrying an interface that cannot exist.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::thread::JoinHandle;

use viwo_bus::WheelSample;
use viwo_core::time::Clock;
use viwo_drivers::stm32_can::{SocketCanConnector, Stm32CanDriver, probe_can_support};
use viwo_sim::Stm32Model;
use viwo_sim::can::{CanPort, CanSimOptions, spawn_can_device};

use crate::config::{Config, Mode};
use crate::run::{BusOutputs, DebugHang, StartError};

/// The interface `--sim` uses when `[stm32] interface` is not set.
pub const SIM_INTERFACE: &str = "vcan0";

/// Starts the wheel reader on `[stm32] interface`; with `mode == Mode::Sim` also the
/// simulated STM32 (the `[sim.stm32]` model) on that interface, owned by the reader
/// thread and stopped with it.
///
/// # Errors
///
/// [`StartError::Device`] when the kernel has no CAN support, no interface is
/// configured, or (with `--sim`) the simulator cannot open the interface;
/// [`StartError::Thread`] when the thread cannot be spawned.
pub fn spawn_wheel_can(
    cfg: &Config,
    mode: Mode,
    clock: Arc<dyn Clock>,
    stop: Arc<AtomicBool>,
    hang: Option<DebugHang>,
) -> Result<JoinHandle<()>, StartError> {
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
    let ns = cfg.bus.namespace.clone();
    let name = "viwod-wheel";
    let rt = cfg.realtime.clone();
    std::thread::Builder::new()
        .name(name.to_string())
        .spawn(move || {
            rt.apply_to_current_thread("wheel");
            // The simulated device lives exactly as long as its reader.
            let _sim = sim;
            let Some(bus) = crate::run::open_bus(name, &ns) else {
                return;
            };
            let out = match BusOutputs::<WheelSample>::new(&bus) {
                Ok(o) => o,
                Err(e) => {
                    tracing::error!(error = %e, "wheel reader cannot create its publishers");
                    return;
                }
            };
            let connector = SocketCanConnector::new(&interface);
            let limits = drv_cfg.commands;
            match Stm32CanDriver::new(drv_cfg, connector, clock.clone(), out) {
                Ok(d) => {
                    crate::wheel_cmd::drive_stm32(d, &bus, &clock, &stop, hang.as_ref(), limits);
                }
                Err(e) => tracing::error!(error = %e, "stm32 CAN driver not started"),
            }
        })
        .map_err(|source| StartError::Thread {
            name: name.to_string(),
            source,
        })
}
