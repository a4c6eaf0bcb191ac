//! Wheel odometry: each encoder interval a forward-speed/yaw-rate and non-holonomic update (zero velocity at standstill), or the motion input in `vo+wheel`; the standstill test.

use super::*;

impl Fusion {
    /// Feeds one encoder sample. In mode `viwo` each interval between two samples gives a
    /// forward-speed/yaw-rate update and a non-holonomic update at its midpoint (and a
    /// zero-velocity update at standstill); in `vo+wheel` it sets the motion input.
    /// Ignored (not counted) in the modes without wheels. A sample not newer than the
    /// previous one is dropped: the tick counters are cumulative, so nothing is lost.
    pub fn push_wheel(&mut self, s: &WheelTicks) -> Result<(), InputError> {
        let kind = MeasurementKind::Wheel;
        let mode = self.par.mode;
        if !(mode.wheel_updates() || mode.wheel_input()) {
            return Ok(());
        }
        if !stamp_ok(s.t_ns) {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::Invalid));
        }
        // A stamp far after the IMU's would become the reference for every later sample
        // and make them all look old: reject it instead.
        if let Some(last) = self.imu.back()
            && s.t_ns > last.t_ns + self.par.max_future_ns
        {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::Future));
        }
        let Some(prev) = self.last_wheel else {
            self.last_wheel = Some(*s);
            return Ok(());
        };
        if s.t_ns == prev.t_ns {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::Duplicate));
        }
        if s.t_ns < prev.t_ns {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::TooOld));
        }
        self.last_wheel = Some(*s);
        let dt = (s.t_ns - prev.t_ns) as f64 * NS;
        let dl = s.left_ticks.saturating_sub(prev.left_ticks);
        let dr = s.right_ticks.saturating_sub(prev.right_ticks);
        let ul = dl as f64 * self.par.m_per_tick / dt;
        let ur = dr as f64 * self.par.m_per_tick / dt;
        if dl != 0 || dr != 0 {
            self.wheel_last_motion_ns = Some(s.t_ns);
            self.wheel_still_since_ns = None;
        } else if self.wheel_still_since_ns.is_none() {
            self.wheel_still_since_ns = Some(prev.t_ns);
        }
        if dt > self.par.cfg.wheel.max_interval_s {
            // Samples were lost: the mean over this long says little about the speed now.
            return Ok(());
        }
        // 20 m/s at the wheel is a counter glitch, not a robot.
        if ul.abs() > 20.0 || ur.abs() > 20.0 {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::Invalid));
        }
        if self.phase != Phase::Running {
            if self.init_wheel.len() >= INIT_WHEEL_CAP {
                self.init_wheel.pop_front();
            }
            let t_mid = prev.t_ns + (s.t_ns - prev.t_ns) / 2;
            self.init_wheel
                .push_back((t_mid, 0.5 * (ul + ur), dl != 0 || dr != 0));
            return Err(self.reject_now(kind, s.t_ns, RejectReason::BeforeInit));
        }
        if mode.wheel_input() {
            let b = self.par.cfg.wheel.track_width_m;
            let rec = Rec {
                // The mean speed over the interval drives the prediction over it.
                t_eff: prev.t_ns,
                t_stamp: s.t_ns,
                kind,
                payload: Payload::WheelInput {
                    v: 0.5 * (ul + ur),
                    w: (ur - ul) / b,
                },
                status: Status::Pending,
            };
            return self.insert_meas(rec);
        }
        let t_mid = prev.t_ns + (s.t_ns - prev.t_ns) / 2;
        let speeds = WheelSpeeds {
            left_m_s: ul,
            right_m_s: ur,
        };
        let first = self.insert_meas(Rec {
            t_eff: t_mid,
            t_stamp: s.t_ns,
            kind,
            payload: Payload::Wheel(speeds),
            status: Status::Pending,
        });
        if self.par.cfg.wheel.nhc {
            let _ = self.insert_meas(Rec {
                t_eff: t_mid,
                t_stamp: s.t_ns,
                kind: MeasurementKind::Nhc,
                payload: Payload::Nhc,
                status: Status::Pending,
            });
        }
        if self.par.cfg.zupt.enabled && self.is_standstill(s.t_ns) {
            let _ = self.insert_meas(Rec {
                t_eff: t_mid,
                t_stamp: s.t_ns,
                kind: MeasurementKind::Zupt,
                payload: Payload::Zupt,
                status: Status::Pending,
            });
        }
        first
    }

    /// Wheels still for the ZUPT window and the bias-corrected gyro mean near zero.
    pub(super) fn is_standstill(&self, t_ns: i64) -> bool {
        let zc = &self.par.cfg.zupt;
        let window_ns = (zc.window_s * 1e9) as i64;
        let Some(since) = self.wheel_still_since_ns else {
            return false;
        };
        if t_ns - since < window_ns {
            return false;
        }
        let t0 = t_ns - window_ns;
        let mut n = 0usize;
        let mut sum = Vector3::zeros();
        for r in self.imu.iter().rev().take_while(|r| r.t_ns >= t0) {
            n += 1;
            sum += r.gyro;
        }
        n >= 5 && (sum / n as f64 - self.cur.x.bg).norm() <= zc.gyro_max_rad_s
    }
}
