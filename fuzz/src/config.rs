//! The daemon's configuration file, and what the daemon builds from a configuration
//! that passed.

use std::path::Path;
use std::sync::Arc;

use firmware_protocol::hi226::ImuSol;
use firmware_protocol::stm32::{EncoderSample, Message, serial};
use viwo_bus::WheelCommandMsg;
use viwo_core::component::Component;
use viwo_core::time::{Clock, SimClock};
use viwo_core::timesync::ClockTranslator;
use viwo_drivers::Collect;
use viwo_drivers::hi226::Hi226Driver;
use viwo_drivers::scripted::{ScriptedConnector, Step};
use viwo_drivers::stm32::Stm32Driver;
use viwo_drivers::stm32_can::can_translator;
use viwo_drivers::stm32_session::{CommandArbiter, McuSession};
use viwo_fusion::{Fusion, ImuInput};
use viwo_record::log::RateGate;
use viwo_slam::Slam;
use viwod::{Config, Mode};

use crate::input::Input;
use crate::{Depth, frames};

/// Ten IMUSOL frames at 200 Hz: what the Hi226 driver reads with this configuration.
fn hi226_stream() -> Vec<Step<u8>> {
    (0..10u32)
        .map(|i| {
            let sol = ImuSol {
                time_ms: 1_000 + 5 * i,
                acc_g: [0.0, 0.0, 1.0],
                quat_wxyz: [1.0, 0.0, 0.0, 0.0],
                ..ImuSol::default()
            };
            let mut buf = [0u8; firmware_protocol::hi226::IMUSOL_FRAME_LEN];
            let n = sol.encode_frame(&mut buf).unwrap_or(0);
            Step::Data {
                dt_ns: 5_000_000,
                items: buf[..n].to_vec(),
            }
        })
        .collect()
}

/// Ten encoder samples at 100 Hz.
fn stm32_stream() -> Vec<Step<u8>> {
    (0..10u32)
        .map(|i| {
            let m = Message::EncoderSample(EncoderSample {
                t_us: 1_000_000 + 10_000 * i,
                left_ticks: (7 * i) as u16,
                right_ticks: (5 * i) as u16,
            });
            let mut buf = [0u8; serial::MAX_ENCODED_LEN];
            let n = serial::encode(&m, &mut buf).unwrap_or(0);
            Step::Data {
                dt_ns: 10_000_000,
                items: buf[..n].to_vec(),
            }
        })
        .collect()
}

fn run<D: Component>(drv: &mut D) {
    if drv.start().is_ok() {
        for _ in 0..14 {
            if drv.process().is_err() {
                break;
            }
        }
    }
    drv.stop();
}

/// What the daemon builds from a configuration before any device answers, each fed a
/// few samples: the drivers (clock translators, link settings), the CAN session, the
/// command limits, the filter, the TF tree, the log's rate gates and the SLAM (its map
/// file and vocabulary paths left out: the input names arbitrary paths).
fn build(cfg: &Config, mode: Mode, depth: &mut Depth) {
    let sim = SimClock::stepping(1_000_000_000);
    let clock: Arc<dyn Clock> = Arc::new(sim.clone());
    if let Ok(mut drv) = Hi226Driver::new(
        cfg.imu.clone(),
        ScriptedConnector::new("fuzz", sim.clone(), hi226_stream()),
        clock.clone(),
        Collect::default(),
    ) {
        run(&mut drv);
        depth.add("imu_samples", drv.published());
    }
    if let Ok(mut drv) = Stm32Driver::new(
        cfg.stm32.clone(),
        ScriptedConnector::new("fuzz", sim.clone(), stm32_stream()),
        clock.clone(),
        Collect::default(),
    ) {
        run(&mut drv);
        depth.add("wheel_samples", drv.outputs().samples.len() as u64);
    }
    let _ = McuSession::new(can_translator(&cfg.stm32), cfg.stm32.time_ping_hz, 0);
    let _ = ClockTranslator::new(cfg.imu.translator());
    let mut arbiter = CommandArbiter::new(cfg.stm32.commands);
    let now = clock.now_ns();
    for (i, speed) in [0.5f32, 30.0, -30.0, 0.0].into_iter().enumerate() {
        let msg = WheelCommandMsg {
            t_host_ns: now,
            left_rad_s: speed,
            right_rad_s: -speed,
            ttl_ms: 200,
            seq: i as u8,
            ..WheelCommandMsg::default()
        };
        let t = now + i as u64 * 20_000_000;
        if let Ok(a) = arbiter.admit(&msg, t) {
            arbiter.sent(&a, t);
        }
    }
    if let Ok(f) = cfg.fusion_filter(mode)
        && let Ok(mut fusion) = Fusion::new(&f)
    {
        // 1.2 s at rest at 25 Hz: the default initialization window is 1 s.
        for i in 0..30i64 {
            let _ = fusion.push_imu(&ImuInput {
                t_ns: 1_000_000_000 + i * 40_000_000,
                gyro_rad_s: [0.0; 3],
                accel_m_s2: [0.0, 0.0, f.gravity_m_s2],
            });
        }
        let _ = fusion.health();
        depth.add("filter_running", u64::from(fusion.output().is_some()));
    }
    let _ = cfg.tf.tree();
    let base_cam = cfg.slam_base_cam();
    for hz in [cfg.log.camera_max_hz, cfg.log.odom_max_hz] {
        let mut gate = RateGate::new(hz);
        for i in 0..4 {
            let _ = gate.pass(i * 33_000_000);
        }
    }
    if let Ok(t_base_cam) = base_cam {
        let mut slam_cfg = cfg.slam.clone();
        slam_cfg.map_db = None;
        slam_cfg.loop_closure.vocabulary = None;
        let k = crate::small_camera();
        if let Ok(mut slam) = Slam::new(slam_cfg, k, t_base_cam, None) {
            // Three frames of the textured wall, stepping right.
            let script = [
                0u8, 0, 0, 0, 0xE8, 3, 0, 0, // frame 1
                33, 0, 16, 0, 0xE8, 3, 0, 0, // frame 2
                33, 0, 16, 0, 0xE8, 3, 0, 0, // frame 3
            ];
            frames::run_frames(&mut slam, &k, &mut Input::new(&script));
            depth.add("slam_tracked", slam.stats().tracked);
        }
    }
}

/// Target `config`: the input is the text of `viwod.toml` (bytes that are not UTF-8
/// are replaced, so every input is text).
///
/// [`Config::parse`] for the hardware and the simulator mode (TOML, unknown keys and
/// wrong types one by one with their lines, non-finite numbers, `validate`), the error
/// text; a configuration that passes is then used as the daemon would:
/// the Hi226 and STM32 drivers built and fed a few frames, the CAN session, the
/// command arbiter, the filter fed IMU samples, the TF tree, the log's rate gates and
/// the SLAM fed three frames.
pub fn config(data: &[u8]) {
    let _ = config_depth(data);
}

/// [`config`], with how far it got.
pub fn config_depth(data: &[u8]) -> Depth {
    let mut depth = Depth::default();
    let text = String::from_utf8_lossy(data);
    for mode in [Mode::Hardware, Mode::Sim] {
        match Config::parse(&text, Path::new("fuzz.toml"), mode) {
            Ok(cfg) => {
                assert!(
                    cfg.validate(mode).is_empty(),
                    "config: parse passed what validate refuses"
                );
                depth.add("parsed", 1);
                build(&cfg, mode, &mut depth);
            }
            Err(e) => {
                depth.add("refused", 1);
                let _ = e.to_string();
            }
        }
    }
    depth
}
