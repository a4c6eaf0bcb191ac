//! The simulated Hi226: samples the ground-truth motion at its own clock's 200 Hz,
//! adds white noise and bias random walks (the paper's Table 2 by default) and produces
//! packet 0x91 frames in the device's units (g, °/s, µT, °).

use std::sync::Arc;

use firmware_protocol::hi226::ImuSol;
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};
use serde::Deserialize;

use crate::devclock::{DeviceClock, DeviceClockConfig};
use crate::link::LinkConfig;
use crate::motion::Motion;

/// A sensor mount on the robot: pose of the sensor frame in `base_link`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Mount {
    /// Position of the sensor origin in `base_link`, m.
    pub translation_m: [f64; 3],
    /// Orientation of the sensor frame in `base_link`: roll, pitch, yaw, degrees
    /// (applied as yaw, then pitch, then roll: R = Rz(yaw)·Ry(pitch)·Rx(roll)).
    pub rpy_deg: [f64; 3],
}

impl Default for Mount {
    fn default() -> Self {
        Mount {
            translation_m: [0.05, 0.0, 0.12],
            rpy_deg: [0.0, 0.0, 0.0],
        }
    }
}

impl Mount {
    /// Rotation of the sensor frame in `base_link`.
    pub fn rotation(&self) -> Rotation3<f64> {
        let [r, p, y] = self.rpy_deg.map(f64::to_radians);
        Rotation3::from_euler_angles(r, p, y)
    }
}

/// Simulated Hi226 parameters. Noise densities follow the continuous-time convention of
/// Allan analysis (Kalibr/imu_utils): white noise σ in unit/√Hz gives a per-sample
/// standard deviation σ·√rate; a bias random walk σ_b in unit/s/√Hz grows the bias by
/// σ_b·√Δt per step.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Hi226SimConfig {
    /// Output rate on the device clock, Hz.
    pub rate_hz: f64,
    /// Gyro white noise density, rad/s/√Hz (paper Table 2: 0.00109).
    pub gyro_noise_rad_s_sqrt_hz: f64,
    /// Accelerometer white noise density, m/s²/√Hz (paper: 0.0234).
    pub accel_noise_m_s2_sqrt_hz: f64,
    /// Gyro bias random walk, rad/s²/√Hz (paper: 8.59e-6).
    pub gyro_bias_rw_rad_s2_sqrt_hz: f64,
    /// Accelerometer bias random walk, m/s³/√Hz (paper: 6.97e-4).
    pub accel_bias_rw_m_s3_sqrt_hz: f64,
    /// Initial gyro bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Initial accelerometer bias, m/s².
    pub accel_bias_m_s2: [f64; 3],
    /// Gravity used both for the true specific force and the m/s² → g conversion, m/s².
    pub gravity_m_s2: f64,
    /// Earth magnetic field in the world frame, µT.
    pub mag_world_ut: [f64; 3],
    /// Magnetometer white noise per sample, µT.
    pub mag_noise_ut: f64,
    /// Noise of the device's own attitude output, degrees per sample.
    pub attitude_noise_deg: f64,
    /// Reported temperature, °C.
    pub temperature_c: i8,
    /// Reported air pressure, Pa.
    pub pressure_pa: f32,
    /// Where the IMU sits on the robot.
    pub mount: Mount,
    /// The IMU's own clock.
    pub clock: DeviceClockConfig,
    /// Host link (USB-serial) timing.
    pub link: LinkConfig,
}

impl Default for Hi226SimConfig {
    fn default() -> Self {
        Hi226SimConfig {
            rate_hz: 200.0,
            gyro_noise_rad_s_sqrt_hz: 0.00109,
            accel_noise_m_s2_sqrt_hz: 0.0234,
            gyro_bias_rw_rad_s2_sqrt_hz: 8.59e-6,
            accel_bias_rw_m_s3_sqrt_hz: 6.97e-4,
            gyro_bias_rad_s: [0.0020, -0.0015, 0.0030],
            accel_bias_m_s2: [0.04, -0.03, 0.05],
            gravity_m_s2: 9.80665,
            mag_world_ut: [22.0, 3.0, -42.0],
            mag_noise_ut: 0.3,
            attitude_noise_deg: 0.05,
            temperature_c: 35,
            pressure_pa: 101_325.0,
            mount: Mount::default(),
            clock: DeviceClockConfig {
                offset_s: 12.345_678,
                drift_ppm: 40.0,
            },
            // The Hi226's usual setting (the driver's default baud), so the transmission
            // time the driver assumes is the one simulated.
            link: LinkConfig {
                baud: 460_800,
                ..LinkConfig::default()
            },
        }
    }
}

/// The true (noise-free, bias-free) IMU reading at one instant, in the IMU frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuTruth {
    /// True angular rate, rad/s.
    pub gyro_rad_s: [f64; 3],
    /// True specific force, m/s².
    pub accel_m_s2: [f64; 3],
    /// Orientation of the IMU frame in the world.
    pub attitude: UnitQuaternion<f64>,
}

/// One sample the simulated Hi226 produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSimSample {
    /// Sample index since start (0, 1, ...).
    pub index: u64,
    /// True time of the sample instant (host time since the simulator's start), s.
    pub t_true_s: f64,
    /// The frame content, as the device sends it.
    pub sol: ImuSol,
    /// Ground truth.
    pub truth: ImuTruth,
    /// Gyro bias at this sample, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Accelerometer bias at this sample, m/s².
    pub accel_bias_m_s2: [f64; 3],
    /// Host time the frame's last byte was handed to the link (the pty write returned,
    /// the CAN frame was sent), ns: where the end-to-end latency starts. 0 for a frame
    /// not sent (unplugged, stalled, overrun).
    pub t_wire_ns: u64,
}

/// The simulated Hi226 sensor (no IO: frames only).
pub struct Hi226Model {
    cfg: Hi226SimConfig,
    clock: DeviceClock,
    motion: Arc<dyn Motion>,
    rng: StdRng,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    next_index: u64,
    first_device_s: f64,
}

impl std::fmt::Debug for Hi226Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hi226Model")
            .field("next_index", &self.next_index)
            .finish()
    }
}

/// True IMU reading for a planar motion state and a mount.
pub fn imu_truth(st: &crate::motion::PlanarState, mount: &Mount, gravity_m_s2: f64) -> ImuTruth {
    let r_bi = mount.rotation();
    let lever = Vector3::from(mount.translation_m);
    let w = Vector3::new(0.0, 0.0, st.omega_rad_s);
    let w_dot = Vector3::new(0.0, 0.0, st.omega_dot_rad_s2);
    let [ax, ay] = st.body_accel_m_s2();
    // Acceleration of the IMU origin in base_link axes (rigid body, planar base motion).
    let a_base = Vector3::new(ax, ay, 0.0) + w_dot.cross(&lever) + w.cross(&w.cross(&lever));
    // Specific force = acceleration minus gravity; gravity points down (−z).
    let f_base = a_base + Vector3::new(0.0, 0.0, gravity_m_s2);
    let f_imu = r_bi.inverse() * f_base;
    let w_imu = r_bi.inverse() * w;
    let q_wb = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), st.yaw_rad);
    let attitude = q_wb * UnitQuaternion::from_rotation_matrix(&r_bi);
    ImuTruth {
        gyro_rad_s: w_imu.into(),
        accel_m_s2: f_imu.into(),
        attitude,
    }
}

impl Hi226Model {
    /// A simulated Hi226 on `motion` with random numbers from `seed`.
    pub fn new(cfg: Hi226SimConfig, motion: Arc<dyn Motion>, seed: u64) -> Self {
        let clock = DeviceClock::new(cfg.clock, 1e-3);
        let period = 1.0 / cfg.rate_hz;
        // The device samples on its own timer: the first instant after the simulator
        // starts is the next multiple of the period in device time.
        let d0 = clock.device_s(0.0);
        let first_device_s = (d0 / period).ceil() * period;
        Hi226Model {
            gyro_bias: Vector3::from(cfg.gyro_bias_rad_s),
            accel_bias: Vector3::from(cfg.accel_bias_m_s2),
            clock,
            motion,
            rng: StdRng::seed_from_u64(seed),
            next_index: 0,
            first_device_s,
            cfg,
        }
    }

    /// The device clock.
    pub fn clock(&self) -> &DeviceClock {
        &self.clock
    }

    /// The configuration.
    pub fn config(&self) -> &Hi226SimConfig {
        &self.cfg
    }

    /// True time of the next sample, s.
    pub fn next_time_s(&self) -> f64 {
        self.clock.true_s(self.device_time_of(self.next_index))
    }

    fn device_time_of(&self, index: u64) -> f64 {
        self.first_device_s + index as f64 / self.cfg.rate_hz
    }

    fn gauss(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    fn gauss3(&mut self) -> Vector3<f64> {
        Vector3::new(self.gauss(), self.gauss(), self.gauss())
    }

    /// Produces the next sample.
    pub fn next_sample(&mut self) -> ImuSimSample {
        let index = self.next_index;
        self.next_index += 1;
        let device_s = self.device_time_of(index);
        let t = self.clock.true_s(device_s);
        let st = self.motion.state(t);
        let truth = imu_truth(&st, &self.cfg.mount, self.cfg.gravity_m_s2);

        let rate = self.cfg.rate_hz;
        let dt = 1.0 / rate;
        if index > 0 {
            let bg = self.gauss3() * (self.cfg.gyro_bias_rw_rad_s2_sqrt_hz * dt.sqrt());
            let ba = self.gauss3() * (self.cfg.accel_bias_rw_m_s3_sqrt_hz * dt.sqrt());
            self.gyro_bias += bg;
            self.accel_bias += ba;
        }
        let gyro = Vector3::from(truth.gyro_rad_s)
            + self.gyro_bias
            + self.gauss3() * (self.cfg.gyro_noise_rad_s_sqrt_hz * rate.sqrt());
        let accel = Vector3::from(truth.accel_m_s2)
            + self.accel_bias
            + self.gauss3() * (self.cfg.accel_noise_m_s2_sqrt_hz * rate.sqrt());

        let att_noise = self.gauss3() * self.cfg.attitude_noise_deg.to_radians();
        let att = truth.attitude * UnitQuaternion::from_scaled_axis(att_noise);
        let (roll, pitch, yaw) = att.euler_angles();
        let mag_imu = truth.attitude.inverse() * Vector3::from(self.cfg.mag_world_ut)
            + self.gauss3() * self.cfg.mag_noise_ut;
        let g = self.cfg.gravity_m_s2;
        let q = att.quaternion();
        let sol = ImuSol {
            main_status: 0x0000,
            temperature_c: self.cfg.temperature_c,
            pressure_pa: self.cfg.pressure_pa,
            time_ms: self.clock.raw_at_device(device_s),
            acc_g: [
                (accel.x / g) as f32,
                (accel.y / g) as f32,
                (accel.z / g) as f32,
            ],
            gyr_dps: [
                gyro.x.to_degrees() as f32,
                gyro.y.to_degrees() as f32,
                gyro.z.to_degrees() as f32,
            ],
            mag_ut: [mag_imu.x as f32, mag_imu.y as f32, mag_imu.z as f32],
            rpy_deg: [
                roll.to_degrees() as f32,
                pitch.to_degrees() as f32,
                yaw.to_degrees() as f32,
            ],
            quat_wxyz: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        };
        ImuSimSample {
            index,
            t_true_s: t,
            sol,
            truth,
            gyro_bias_rad_s: self.gyro_bias.into(),
            accel_bias_m_s2: self.accel_bias.into(),
            t_wire_ns: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::ScriptedPath;

    fn model(cfg: Hi226SimConfig) -> Hi226Model {
        Hi226Model::new(cfg, Arc::new(ScriptedPath::default_loop()), 7)
    }

    #[test]
    fn standstill_reads_gravity_plus_bias_with_table2_noise() {
        let mut m = model(Hi226SimConfig::default());
        // the default loop begins with a 2 s pause: 400 samples
        let n = 380;
        let mut sum = Vector3::zeros();
        let mut sum_sq = 0.0;
        let mut sum_az = 0.0;
        for _ in 0..n {
            let s = m.next_sample();
            let g = s.sol.gyr_dps.map(|v| (v as f64).to_radians());
            sum += Vector3::from(g);
            sum_sq += (g[2] - 0.0030).powi(2);
            sum_az += s.sol.acc_g[2] as f64 * 9.80665;
        }
        let az = sum_az / n as f64;
        // mean of 380 samples with σ = 0.33 m/s² each: within ±0.05
        assert!((az - 9.80665 - 0.05).abs() < 0.05, "{az}");
        let mean = sum / n as f64;
        assert!((mean.z - 0.0030).abs() < 0.003, "{mean}");
        let std = (sum_sq / n as f64).sqrt();
        let expected = 0.00109 * 200f64.sqrt();
        assert!((std / expected - 1.0).abs() < 0.15, "{std} vs {expected}");
    }

    #[test]
    fn sample_instants_follow_the_device_clock() {
        let mut m = model(Hi226SimConfig::default());
        let a = m.next_sample();
        let b = m.next_sample();
        let dt = b.t_true_s - a.t_true_s;
        // 5 ms of device time is 5 ms / (1 + 40 ppm) of true time
        assert!((dt - 0.005 / (1.0 + 40e-6)).abs() < 1e-12);
        assert_eq!(b.sol.time_ms.wrapping_sub(a.sol.time_ms), 5);
    }

    #[test]
    fn lever_arm_adds_centripetal_acceleration_in_a_turn() {
        let st = crate::motion::PlanarState {
            omega_rad_s: 1.0,
            ..Default::default()
        };
        let mount = Mount {
            translation_m: [0.1, 0.0, 0.0],
            rpy_deg: [0.0, 0.0, 0.0],
        };
        let t = imu_truth(&st, &mount, 9.8);
        assert!((t.accel_m_s2[0] + 0.1).abs() < 1e-12, "{:?}", t.accel_m_s2);
        assert!((t.accel_m_s2[2] - 9.8).abs() < 1e-12);
        assert!((t.gyro_rad_s[2] - 1.0).abs() < 1e-12);
    }
}
