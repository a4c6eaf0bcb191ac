//! The simulated STM32 lower controller of a 4-wheel skid-steer robot: encoder ticks from
//! the ground-truth motion through a skid-steer wheel model, a µs timer with its own
//! offset and drift, Heartbeat, MotorStatus, WheelCommand with TTL, TimePing/TimePong.
//!
//! Why not an ideal unicycle: a skid-steer robot turns by dragging its wheels sideways,
//! so its *effective* track width is larger than the geometric one (and depends on the
//! floor), and turning in place slips. Wheel odometry with the geometric track therefore
//! over-estimates yaw, as on the paper's robot, while the gyro stays accurate.

use std::sync::Arc;

use firmware_protocol::stm32::{
    EncoderSample, Heartbeat, Message, MotorStatus, TimePong, WheelCommand,
};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};
use serde::Deserialize;

use crate::devclock::{DeviceClock, DeviceClockConfig};
use crate::link::LinkConfig;
use crate::motion::Motion;

/// Simulated STM32 and wheel parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Stm32SimConfig {
    /// EncoderSample rate on the MCU clock, Hz.
    pub encoder_rate_hz: f64,
    /// Heartbeat rate, Hz.
    pub heartbeat_hz: f64,
    /// MotorStatus rate, Hz.
    pub motor_status_hz: f64,
    /// Nominal wheel radius, m.
    pub wheel_radius_m: f64,
    /// Geometric track width (distance between left and right wheels), m.
    pub track_width_m: f64,
    /// Encoder ticks per wheel revolution (after gearing).
    pub ticks_per_rev: u32,
    /// Effective track width ÷ geometric track width of the skid-steer base.
    pub effective_track_factor: f64,
    /// Relative standard deviation of the floor-dependent variation of that factor.
    pub track_factor_variation: f64,
    /// Correlation time of the floor variation, s.
    pub track_factor_time_constant_s: f64,
    /// Relative slip (std) of the wheels while turning in place.
    pub turn_slip_std: f64,
    /// Relative longitudinal slip (std) of each wheel while driving.
    pub wheel_slip_std: f64,
    /// Correlation time of the slip processes, s.
    pub slip_time_constant_s: f64,
    /// True radius of the left and right wheel relative to nominal, minus one.
    pub wheel_radius_error: [f64; 2],
    /// Firmware version reported in Heartbeat.
    pub fw_version: u16,
    /// The MCU timer.
    pub clock: DeviceClockConfig,
    /// Host link timing.
    pub link: LinkConfig,
}

impl Default for Stm32SimConfig {
    fn default() -> Self {
        Stm32SimConfig {
            encoder_rate_hz: 100.0,
            heartbeat_hz: 1.0,
            motor_status_hz: 10.0,
            wheel_radius_m: 0.0625,
            track_width_m: 0.40,
            ticks_per_rev: 4096,
            effective_track_factor: 1.5,
            track_factor_variation: 0.05,
            track_factor_time_constant_s: 20.0,
            turn_slip_std: 0.05,
            wheel_slip_std: 0.01,
            slip_time_constant_s: 2.0,
            wheel_radius_error: [0.003, -0.002],
            fw_version: 0x0102,
            clock: DeviceClockConfig {
                offset_s: 3.210_987_6,
                drift_ppm: -25.0,
            },
            link: LinkConfig::default(),
        }
    }
}

/// A first-order Gauss-Markov (Ornstein-Uhlenbeck) process with stationary std `sigma`.
#[derive(Debug, Clone, Copy)]
struct GaussMarkov {
    value: f64,
    sigma: f64,
    tau: f64,
}

impl GaussMarkov {
    fn step(&mut self, dt: f64, n: f64) {
        if self.sigma <= 0.0 || self.tau <= 0.0 {
            self.value = 0.0;
            return;
        }
        let a = (-dt / self.tau).exp();
        self.value = a * self.value + self.sigma * (1.0 - a * a).sqrt() * n;
    }
}

/// One encoder sample the simulator produced, with its truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelSimSample {
    /// Sample index since start.
    pub index: u64,
    /// True time of the sample instant, s.
    pub t_true_s: f64,
    /// The message as sent.
    pub msg: EncoderSample,
    /// Unwrapped ticks (left, right).
    pub ticks: [i64; 2],
    /// Effective track width at this instant, m.
    pub effective_track_m: f64,
    /// Host time the frame's last byte was handed to the link (the pty write returned,
    /// the CAN frame was sent), ns: where the end-to-end latency starts. 0 for a frame
    /// not sent (unplugged, stalled, overrun).
    pub t_wire_ns: u64,
}

/// What the STM32 has to send next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stm32Output {
    /// An encoder sample.
    Encoder(WheelSimSample),
    /// Any other message.
    Other(Message),
}

/// The active wheel command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActiveCommand {
    /// The command.
    pub cmd: WheelCommand,
    /// Device time at which it expires, s.
    pub expires_device_s: f64,
}

/// The simulated STM32 (no IO: messages only).
pub struct Stm32Model {
    cfg: Stm32SimConfig,
    clock: DeviceClock,
    motion: Arc<dyn Motion>,
    rng: StdRng,
    // wheel integration state
    t_s: f64,
    angle_rad: [f64; 2],
    track_var: GaussMarkov,
    turn_slip: GaussMarkov,
    slip: [GaussMarkov; 2],
    extra_slip: Option<(f64, f64, f64)>, // (start, end, factor)
    // schedules (device time, s)
    next_encoder: u64,
    next_heartbeat: u64,
    next_motor: u64,
    first_device_s: f64,
    command: Option<ActiveCommand>,
    commands_received: u64,
    commands_expired: u64,
    rx_errors: u8,
}

impl std::fmt::Debug for Stm32Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stm32Model")
            .field("t_s", &self.t_s)
            .field("command", &self.command)
            .finish()
    }
}

const SUBSTEP_S: f64 = 0.001;

impl Stm32Model {
    /// A simulated STM32 on `motion`, random numbers from `seed`.
    pub fn new(cfg: Stm32SimConfig, motion: Arc<dyn Motion>, seed: u64) -> Self {
        let clock = DeviceClock::new(cfg.clock, 1e-6);
        let d0 = clock.device_s(0.0);
        // all schedules are aligned to whole 10 ms of MCU time after start
        let first_device_s = (d0 / 0.01).ceil() * 0.01;
        Stm32Model {
            track_var: GaussMarkov {
                value: 0.0,
                sigma: cfg.track_factor_variation,
                tau: cfg.track_factor_time_constant_s,
            },
            turn_slip: GaussMarkov {
                value: 0.0,
                sigma: cfg.turn_slip_std,
                tau: cfg.slip_time_constant_s,
            },
            slip: [GaussMarkov {
                value: 0.0,
                sigma: cfg.wheel_slip_std,
                tau: cfg.slip_time_constant_s,
            }; 2],
            clock,
            motion,
            rng: StdRng::seed_from_u64(seed),
            t_s: 0.0,
            angle_rad: [0.0; 2],
            extra_slip: None,
            next_encoder: 0,
            next_heartbeat: 0,
            next_motor: 0,
            first_device_s,
            command: None,
            commands_received: 0,
            commands_expired: 0,
            rx_errors: 0,
            cfg,
        }
    }

    /// The MCU clock.
    pub fn clock(&self) -> &DeviceClock {
        &self.clock
    }

    /// The configuration.
    pub fn config(&self) -> &Stm32SimConfig {
        &self.cfg
    }

    /// The wheel command in force at true time `t_s` (expired commands are dropped:
    /// the firmware stops the wheels when the TTL runs out).
    pub fn active_command(&mut self, t_s: f64) -> Option<ActiveCommand> {
        let now_dev = self.clock.device_s(t_s);
        if let Some(c) = self.command
            && now_dev >= c.expires_device_s
        {
            self.command = None;
            self.commands_expired += 1;
        }
        self.command
    }

    /// WheelCommands received, and how many ran out their TTL.
    pub fn command_counts(&self) -> (u64, u64) {
        (self.commands_received, self.commands_expired)
    }

    /// Makes both wheels spin `factor` times faster than the ground moves between true
    /// times `start_s` and `end_s` (wheel slip on a wet floor).
    pub fn inject_slip(&mut self, start_s: f64, end_s: f64, factor: f64) {
        self.extra_slip = Some((start_s, end_s, factor));
    }

    fn encoder_device_s(&self, k: u64) -> f64 {
        self.first_device_s + k as f64 / self.cfg.encoder_rate_hz
    }
    fn heartbeat_device_s(&self, k: u64) -> f64 {
        self.first_device_s + k as f64 / self.cfg.heartbeat_hz
    }
    fn motor_device_s(&self, k: u64) -> f64 {
        self.first_device_s + 0.005 + k as f64 / self.cfg.motor_status_hz
    }

    /// True time of the next outgoing message, s.
    pub fn next_time_s(&self) -> f64 {
        let d = self
            .encoder_device_s(self.next_encoder)
            .min(self.heartbeat_device_s(self.next_heartbeat))
            .min(self.motor_device_s(self.next_motor));
        self.clock.true_s(d)
    }

    fn gauss(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    /// Integrates the wheel angles up to true time `t_s`.
    fn advance_wheels(&mut self, t_s: f64) {
        while self.t_s < t_s {
            let dt = SUBSTEP_S.min(t_s - self.t_s);
            let st = self.motion.state(self.t_s + 0.5 * dt);
            let n = [self.gauss(), self.gauss(), self.gauss(), self.gauss()];
            self.track_var.step(dt, n[0]);
            self.turn_slip.step(dt, n[1]);
            self.slip[0].step(dt, n[2]);
            self.slip[1].step(dt, n[3]);
            let b_eff = self.cfg.track_width_m
                * self.cfg.effective_track_factor
                * (1.0 + self.track_var.value);
            let v = st.v_m_s;
            let w = st.omega_rad_s;
            let mut ground = [v - 0.5 * w * b_eff, v + 0.5 * w * b_eff];
            let turning_in_place = v.abs() < 1e-3 && w.abs() > 1e-3;
            for (i, g) in ground.iter_mut().enumerate() {
                let mut s = 1.0 + self.slip[i].value;
                if turning_in_place {
                    s += self.turn_slip.value;
                }
                if let Some((a, b, f)) = self.extra_slip
                    && self.t_s >= a
                    && self.t_s < b
                {
                    s *= f;
                }
                *g *= s;
            }
            for (i, g) in ground.iter().enumerate() {
                let r = self.cfg.wheel_radius_m * (1.0 + self.cfg.wheel_radius_error[i]);
                self.angle_rad[i] += g / r * dt;
            }
            self.t_s += dt;
        }
    }

    fn ticks(&self) -> [i64; 2] {
        let per_rad = f64::from(self.cfg.ticks_per_rev) / (2.0 * std::f64::consts::PI);
        self.angle_rad.map(|a| (a * per_rad).floor() as i64)
    }

    /// Effective track width at true time `t_s` (after [`Self::next_output`] got there).
    pub fn effective_track_m(&self) -> f64 {
        self.cfg.track_width_m * self.cfg.effective_track_factor * (1.0 + self.track_var.value)
    }

    /// Produces the next due message.
    pub fn next_output(&mut self) -> (f64, Stm32Output) {
        let enc = self.encoder_device_s(self.next_encoder);
        let hb = self.heartbeat_device_s(self.next_heartbeat);
        let mo = self.motor_device_s(self.next_motor);
        if enc <= hb && enc <= mo {
            let index = self.next_encoder;
            self.next_encoder += 1;
            let t = self.clock.true_s(enc);
            self.advance_wheels(t);
            let ticks = self.ticks();
            let msg = EncoderSample {
                t_us: self.clock.raw_at_device(enc),
                left_ticks: ticks[0] as u16,
                right_ticks: ticks[1] as u16,
            };
            let s = WheelSimSample {
                index,
                t_true_s: t,
                msg,
                ticks,
                effective_track_m: self.effective_track_m(),
                t_wire_ns: 0,
            };
            (t, Stm32Output::Encoder(s))
        } else if hb <= mo {
            self.next_heartbeat += 1;
            let t = self.clock.true_s(hb);
            let driving = self.active_command(t).is_some();
            let msg = Message::Heartbeat(Heartbeat {
                state: if driving { 2 } else { 1 },
                fw_version: self.cfg.fw_version,
                uptime_s: hb as u32,
                error_count: self.rx_errors,
            });
            (t, Stm32Output::Other(msg))
        } else {
            self.next_motor += 1;
            let t = self.clock.true_s(mo);
            let st = self.motion.state(t);
            let load = 300.0 + 2000.0 * st.a_fwd_m_s2.abs() + 800.0 * st.omega_rad_s.abs();
            let msg = Message::MotorStatus(MotorStatus {
                left_current_ma: load as i16,
                right_current_ma: load as i16,
                battery_mv: (24_000.0 - t * 0.05).max(20_000.0) as u16,
                fault_flags: 0,
            });
            (t, Stm32Output::Other(msg))
        }
    }

    /// Handles a message from the host received at true time `t_s`; returns a reply.
    pub fn receive(&mut self, msg: &Message, t_s: f64) -> Option<Message> {
        match msg {
            Message::WheelCommand(cmd) => {
                self.commands_received += 1;
                let now_dev = self.clock.device_s(t_s);
                self.command = Some(ActiveCommand {
                    cmd: *cmd,
                    expires_device_s: now_dev + f64::from(cmd.ttl_ms) * 1e-3,
                });
                None
            }
            Message::TimePing(p) => Some(Message::TimePong(TimePong {
                seq: p.seq,
                t_us: self.clock.raw(t_s),
            })),
            _ => {
                // messages the MCU never receives: count like the firmware would
                self.rx_errors = self.rx_errors.saturating_add(1);
                None
            }
        }
    }

    /// Counts a frame from the host that failed to decode.
    pub fn count_rx_error(&mut self) {
        self.rx_errors = self.rx_errors.saturating_add(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::ScriptedPath;
    use firmware_protocol::stm32::TimePing;

    fn model() -> Stm32Model {
        Stm32Model::new(
            Stm32SimConfig::default(),
            Arc::new(ScriptedPath::default_loop()),
            3,
        )
    }

    fn encoders(m: &mut Stm32Model, until_s: f64) -> Vec<WheelSimSample> {
        let mut out = Vec::new();
        loop {
            let (t, o) = m.next_output();
            if t > until_s {
                return out;
            }
            if let Stm32Output::Encoder(s) = o {
                out.push(s);
            }
        }
    }

    #[test]
    fn rates_are_100_hz_encoders_and_1_hz_heartbeat() {
        let mut m = model();
        let (mut enc, mut hb) = (0, 0);
        loop {
            let (t, o) = m.next_output();
            if t > 10.0 {
                break;
            }
            match o {
                Stm32Output::Encoder(_) => enc += 1,
                Stm32Output::Other(Message::Heartbeat(_)) => hb += 1,
                _ => {}
            }
        }
        assert!((999..=1001).contains(&enc), "{enc}");
        assert!((10..=11).contains(&hb), "{hb}");
    }

    #[test]
    fn straight_driving_distance_matches_ticks() {
        let mut m = model();
        let path = ScriptedPath::default_loop();
        // the first straight (6 m from x = −3) ends before 18.5 s
        let samples = encoders(&mut m, 18.5);
        let last = samples.last().unwrap();
        let driven = path.state(last.t_true_s).x_m + 3.0;
        let per_m = 4096.0 / (2.0 * std::f64::consts::PI * 0.0625);
        for (wheel, radius_err) in [(0, 0.003), (1, -0.002)] {
            let wheel_m = last.ticks[wheel] as f64 / per_m;
            // ticks measure rotation: a larger true radius turns less per metre
            let expected = driven / (1.0 + radius_err);
            assert!(
                (wheel_m - expected).abs() < 0.02 * driven,
                "wheel {wheel}: {wheel_m} m vs {expected} m"
            );
        }
    }

    #[test]
    fn wheel_yaw_overestimates_turns_like_a_skid_steer() {
        let mut m = model();
        let p = ScriptedPath::default_loop();
        // find the end of the first turn in place (~after 2 s pause + 6 m straight)
        let samples = encoders(&mut m, p.period_s());
        let per_m = 4096.0 / (2.0 * std::f64::consts::PI * 0.0625);
        let first = samples.first().unwrap();
        let last = samples.last().unwrap();
        let dl = (last.ticks[0] - first.ticks[0]) as f64 / per_m;
        let dr = (last.ticks[1] - first.ticks[1]) as f64 / per_m;
        let wheel_yaw = (dr - dl) / 0.40;
        // four left turns = 2π; with an effective track 1.5× wider, wheels say ~3π
        let ratio = wheel_yaw / (2.0 * std::f64::consts::PI);
        assert!(ratio > 1.3 && ratio < 1.7, "wheel yaw / true yaw = {ratio}");
    }

    #[test]
    fn wheel_command_expires_after_ttl() {
        let mut m = model();
        let cmd = WheelCommand {
            left_mrad_s: 100,
            right_mrad_s: 100,
            ttl_ms: 200,
            seq: 1,
            flags: 0,
        };
        assert!(m.receive(&Message::WheelCommand(cmd), 1.0).is_none());
        assert!(m.active_command(1.1).is_some());
        assert!(m.active_command(1.25).is_none());
        assert_eq!(m.command_counts(), (1, 1));
    }

    #[test]
    fn ping_is_answered_with_mcu_time() {
        let mut m = model();
        let r = m.receive(&Message::TimePing(TimePing { seq: 9, host_t: 5 }), 2.0);
        match r {
            Some(Message::TimePong(p)) => {
                assert_eq!(p.seq, 9);
                assert_eq!(p.t_us, m.clock().raw(2.0));
            }
            other => panic!("{other:?}"),
        }
    }
}
