//! Hostile bus samples: IMU, wheel and visual-pose messages into the VIWO filter, and
//! wheel commands into the command path to the MCU.

use viwo_bus::{ImuSample, VisualPoseMsg, WheelCommandMsg, WheelSample};
use viwo_drivers::stm32_session::{CommandArbiter, CommandLimits, command_for_mcu};
use viwo_fusion::{Fusion, Mode};
use viwod::convert::{imu_input, odometry_msg, visual_input, wheel_input};

use crate::Depth;
use crate::input::Input;

/// Operations per execution at most.
pub const MAX_OPS: usize = 256;

/// The filter the daemon runs (its default configuration), in the mode the first byte
/// picks, with a short initialization so that a short input reaches the running filter.
fn filter(sel: u8) -> Option<Fusion> {
    let mut cfg = viwod::Config::default()
        .fusion_filter(viwod::Mode::Hardware)
        .ok()?;
    cfg.mode = [Mode::Viwo, Mode::VoImu, Mode::VoWheel, Mode::Vo][usize::from(sel & 3)];
    cfg.init.window_s = 0.05;
    cfg.init.moving_window_s = 0.05;
    cfg.init.timeout_s = 0.2;
    cfg.gating.enabled = sel & 4 == 0;
    cfg.planar.enabled = sel & 8 != 0;
    cfg.calibration.time_offset = sel & 16 != 0;
    if sel & 32 != 0 {
        cfg.visual.mode = viwo_fusion::VisualMode::Relative;
    }
    Fusion::new(&cfg).ok()
}

/// Limits for the command path: the daemon's defaults, or any values (NaN, inf, 0).
fn limits(input: &mut Input<'_>, raw: bool) -> CommandLimits {
    if !raw {
        return CommandLimits::default();
    }
    CommandLimits {
        max_wheel_rad_s: input.f64_bits(),
        max_ttl_ms: input.u16(),
        max_wheel_accel_rad_s2: input.f64_bits(),
        max_future_ms: input.u16(),
        lease_ms: input.u16(),
    }
}

/// The clock and counters the script runs on.
#[derive(Debug)]
struct State {
    now_ns: u64,
    imu_ns: u64,
    wheel_ns: u64,
    ticks: [i64; 2],
    seq: u64,
}

fn imu(input: &mut Input<'_>, st: &mut State, raw: bool, step: u8) -> ImuSample {
    if raw {
        return ImuSample {
            t_host_ns: input.u64(),
            gyro_rad_s: [input.f64_bits(), input.f64_bits(), input.f64_bits()],
            accel_m_s2: [input.f64_bits(), input.f64_bits(), input.f64_bits()],
            ..ImuSample::default()
        };
    }
    // 5 ms ± jitter (steps back and repeats included).
    let dt = 5_000_000i64 + (i64::from(step) - 16) * 250_000;
    st.imu_ns = st.imu_ns.saturating_add_signed(dt);
    let [g0, g1, g2, a0, a1, a2] = input.array::<6>().map(|b| f64::from(b as i8));
    ImuSample {
        t_host_ns: st.imu_ns,
        gyro_rad_s: [g0 / 200.0, g1 / 200.0, g2 / 200.0],
        accel_m_s2: [a0 / 50.0, a1 / 50.0, 9.806_65 + a2 / 50.0],
        ..ImuSample::default()
    }
}

fn wheel(input: &mut Input<'_>, st: &mut State, raw: bool, step: u8) -> WheelSample {
    if raw {
        return WheelSample {
            t_host_ns: input.u64(),
            left_ticks: input.u64() as i64,
            right_ticks: input.u64() as i64,
            ..WheelSample::default()
        };
    }
    let dt = 10_000_000i64 + (i64::from(step) - 16) * 500_000;
    st.wheel_ns = st.wheel_ns.saturating_add_signed(dt);
    st.ticks[0] = st.ticks[0].saturating_add(i64::from(input.i8()));
    st.ticks[1] = st.ticks[1].saturating_add(i64::from(input.i8()));
    WheelSample {
        t_host_ns: st.wheel_ns,
        left_ticks: st.ticks[0],
        right_ticks: st.ticks[1],
        ..WheelSample::default()
    }
}

fn visual(input: &mut Input<'_>, st: &State, raw: bool, step: u8) -> VisualPoseMsg {
    let mut v = VisualPoseMsg::default();
    if raw {
        v.t_host_ns = input.u64();
        v.position_m = [input.f64_bits(), input.f64_bits(), input.f64_bits()];
        v.orientation_xyzw = [
            input.f64_bits(),
            input.f64_bits(),
            input.f64_bits(),
            input.f64_bits(),
        ];
        for c in v.covariance.iter_mut().step_by(7) {
            *c = input.f64_bits();
        }
        v.covariance[1] = input.f64_bits();
        v.flags = input.u32();
        v.map_to_odom_position_m = [input.f64_bits(), input.f64_bits(), input.f64_bits()];
        v.map_to_odom_xyzw = [
            input.f64_bits(),
            input.f64_bits(),
            input.f64_bits(),
            input.f64_bits(),
        ];
        return v;
    }
    // An image some tens of ms before the newest IMU sample, near the origin.
    v.t_host_ns = st.imu_ns.saturating_sub(u64::from(step) * 5_000_000);
    let [x, y, z, qz, s, flags] = input.array::<6>().map(|b| f64::from(b as i8));
    v.position_m = [x / 100.0, y / 100.0, z / 1000.0];
    let half = qz / 400.0;
    v.orientation_xyzw = [0.0, 0.0, half.sin(), half.cos()];
    if s != 0.0 {
        for c in v.covariance.iter_mut().step_by(7) {
            *c = s.abs() * 1e-4;
        }
    }
    v.flags = u32::from(flags < 0.0);
    v
}

fn command(input: &mut Input<'_>, st: &State, raw: bool, step: u8) -> WheelCommandMsg {
    if raw {
        return WheelCommandMsg {
            t_host_ns: input.u64(),
            left_rad_s: input.f32_bits(),
            right_rad_s: input.f32_bits(),
            ttl_ms: input.u16(),
            seq: input.u8(),
            reserved: input.u8(),
            source: input.u32(),
        };
    }
    let [l, r, ttl, src] = input.array::<4>();
    WheelCommandMsg {
        // Up to 80 ms old or 80 ms ahead of the host clock.
        t_host_ns: st
            .now_ns
            .saturating_add_signed((i64::from(step) - 16) * 5_000_000),
        left_rad_s: f32::from(l as i8) / 4.0,
        right_rad_s: f32::from(r as i8) / 4.0,
        ttl_ms: u16::from(ttl) * 4,
        seq: step,
        reserved: 0,
        source: u32::from(src % 3),
    }
}

/// Checks what the command path promises of a command it forwards.
fn check_forwarded(cmd: &firmware_protocol::stm32::WheelCommand, limits: &CommandLimits) {
    let max = limits.wheel_speed_cap_rad_s();
    for v in [cmd.left_mrad_s, cmd.right_mrad_s] {
        assert!(
            f64::from(v).abs() <= max * 1000.0 + 0.5,
            "wheel command: {v} mrad/s beyond the limit {max} rad/s"
        );
    }
    assert!(
        cmd.ttl_ms >= 1 && cmd.ttl_ms <= limits.max_ttl_ms.max(1),
        "wheel command: TTL {} ms outside 1..={}",
        cmd.ttl_ms,
        limits.max_ttl_ms.max(1)
    );
}

/// Target `bus_samples`: the input is a script of bus messages.
///
/// Byte 0 picks the filter's mode and options (gating, planar, time offset, relative
/// visual mode), byte 1 whether the command limits are the defaults or any values
/// (then read next). Each operation is one byte (bits 0–1: IMU, wheel, visual pose,
/// wheel command; bit 2: any bit patterns instead of plausible values; bits 3–7: a
/// time step, which may go backwards) and its fields. IMU, wheel and visual messages
/// are converted as the daemon's fusion thread converts them (`imu_input`,
/// `wheel_input`, `visual_input`) and pushed into the [`Fusion`] filter, each output
/// turned into the bus `Odometry`, the health and rejection log read; commands go
/// through [`CommandArbiter::admit`] (lease, acceleration limit) and
/// [`command_for_mcu`], and what is forwarded must be within the limits.
pub fn bus_samples(data: &[u8]) {
    let _ = bus_samples_depth(data);
}

/// [`bus_samples`], with how far it got.
pub fn bus_samples_depth(data: &[u8]) -> Depth {
    let mut depth = Depth::default();
    let mut input = Input::new(data);
    let Some(mut fusion) = filter(input.u8()) else {
        return depth;
    };
    let limit_sel = input.u8();
    let limits = limits(&mut input, limit_sel & 1 != 0);
    let mut arbiter = CommandArbiter::new(limits);
    let mut st = State {
        now_ns: 10_000_000_000,
        imu_ns: 10_000_000_000,
        wheel_ns: 10_000_000_000,
        ticks: [0, 0],
        seq: 0,
    };
    for i in 0..MAX_OPS {
        if input.is_empty() {
            break;
        }
        let op = input.u8();
        let raw = op & 4 != 0;
        let step = op >> 3;
        match op & 3 {
            0 => {
                let s = imu(&mut input, &mut st, raw, step);
                st.now_ns = st.now_ns.max(s.t_host_ns.min(1 << 62));
                if let Ok(Some(o)) = fusion.push_imu(&imu_input(&s)) {
                    st.seq += 1;
                    let m = odometry_msg(&o, st.seq);
                    let _ = (m.flags, o.pose());
                    depth.add("outputs", 1);
                }
            }
            1 => {
                let w = wheel(&mut input, &mut st, raw, step);
                let _ = fusion.push_wheel(&wheel_input(&w));
            }
            2 => {
                let v = visual(&mut input, &st, raw, step);
                if fusion.push_visual(&visual_input(&v)).is_ok() {
                    depth.add("visual_taken", 1);
                }
            }
            _ => {
                let msg = command(&mut input, &st, raw, step);
                let now = st.now_ns;
                match arbiter.admit(&msg, now) {
                    Ok(a) => {
                        check_forwarded(&a.cmd, &limits);
                        arbiter.sent(&a, now);
                        depth.add("commands_forwarded", 1);
                    }
                    Err(e) => {
                        let _ = (e.fate(), e.to_string());
                    }
                }
                let _ = arbiter.holder(now);
                if let Ok(cmd) = command_for_mcu(&msg, now, &limits) {
                    check_forwarded(&cmd, &limits);
                }
            }
        }
        if i % 16 == 15 {
            // As the fusion thread: health now and then, the rejection log drained.
            let _ = fusion.health();
            while fusion.pop_rejection().is_some() {}
        }
    }
    fusion.finish();
    let _ = fusion.health();
    depth.add("running", u64::from(fusion.nominal().is_some()));
    let _ = fusion.phase();
    depth
}
