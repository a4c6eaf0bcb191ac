//! Initialization: a stationary window (gravity and gyro bias), in motion (`init.moving`: compensated gravity and the wheels' forward speed), or the timeout.

use super::*;

impl Fusion {
    pub(super) fn try_init(&mut self) {
        let Some(last) = self.imu.back().copied() else {
            return;
        };
        let first = self.init_first_ns.unwrap_or(last.t_ns);
        if !self.par.mode.uses_imu() {
            self.initialize(&last, None, InitKind::Timeout);
            return;
        }
        let ic = &self.par.cfg.init;
        let window_ns = (ic.window_s * 1e9) as i64;
        let t0 = last.t_ns - window_ns;
        let mut n = 0usize;
        let (mut sg, mut sa) = (Vector3::zeros(), Vector3::zeros());
        let (mut sg2, mut sa2) = (Vector3::zeros(), Vector3::zeros());
        let mut t_min = last.t_ns;
        for r in self.imu.iter().rev().take_while(|r| r.t_ns >= t0) {
            n += 1;
            sg += r.gyro;
            sa += r.accel;
            sg2 += r.gyro.component_mul(&r.gyro);
            sa2 += r.accel.component_mul(&r.accel);
            t_min = r.t_ns;
        }
        if n < 10 {
            return;
        }
        let nf = n as f64;
        let mg = sg / nf;
        let ma = sa / nf;
        let vg = (sg2 / nf - mg.component_mul(&mg)).map(|v| v.max(0.0));
        let va = (sa2 / nf - ma.component_mul(&ma)).map(|v| v.max(0.0));
        let span_ok = (last.t_ns - t_min) as f64 >= 0.9 * window_ns as f64;
        let wheels_still = self.wheel_last_motion_ns.is_none_or(|t| t < t0);
        let stationary = span_ok
            && wheels_still
            && vg.max().sqrt() <= ic.gyro_std_max_rad_s
            && va.max().sqrt() <= ic.accel_std_max_m_s2
            && mg.norm() <= ic.gyro_mean_max_rad_s;
        let timed_out = (last.t_ns - first) as f64 * NS >= ic.timeout_s;
        if !stationary
            && ic.moving
            && self.par.mode.wheel_updates()
            && let Some((stats, v_fwd)) = self.moving_init_stats(&last)
        {
            self.initialize(&last, Some(stats), InitKind::Moving { v_fwd });
            return;
        }
        if stationary || timed_out {
            let stats = InitStats {
                mean_gyro: mg,
                mean_accel: ma,
                var_gyro: vg,
                var_accel: va,
                n: nf,
                span_s: (last.t_ns - t_min) as f64 * NS,
            };
            let kind = if stationary {
                InitKind::Stationary
            } else {
                InitKind::Timeout
            };
            self.initialize(&last, Some(stats), kind);
        }
    }

    /// The in-motion initialization's window statistics (`init.moving`), if the robot
    /// drives on its wheels, turns slowly enough and the accelerometer, with the
    /// motion's acceleration the wheels and gyro explain taken out, reads gravity:
    /// the compensated mean (for roll/pitch) and the forward speed at `last`.
    pub(super) fn moving_init_stats(&self, last: &ImuRec) -> Option<(InitStats, f64)> {
        let ic = &self.par.cfg.init;
        let window_ns = (ic.moving_window_s * 1e9) as i64;
        let t0 = last.t_ns - window_ns;
        // Wheel speeds over the window (a little before it, to interpolate at its start).
        let margin = 100_000_000;
        let ws = || {
            self.init_wheel
                .iter()
                .filter(move |(t, _, _)| *t >= t0 - margin && *t <= last.t_ns)
                .map(|&(t, v, _)| (t, v))
        };
        let ((ta, va_w), (tb, vb_w)) = (ws().next()?, ws().next_back()?);
        if ws().count() < 3 || last.t_ns - tb > margin || tb - ta < window_ns / 2 {
            return None;
        }
        if !self
            .init_wheel
            .iter()
            .any(|&(t, _, moved)| moved && t >= t0 && t <= last.t_ns)
        {
            // The wheels stand: the stationary window or the timeout decide.
            return None;
        }
        let a_fwd = (vb_w - va_w) / ((tb - ta) as f64 * NS);
        let speed_at = |t: i64| -> f64 {
            let mut prev = None;
            for (tw, v) in ws() {
                if tw >= t {
                    return match prev {
                        Some((tp, vp)) if tw > tp => {
                            vp + (v - vp) * (t - tp) as f64 / (tw - tp) as f64
                        }
                        _ => v,
                    };
                }
                prev = Some((tw, v));
            }
            vb_w + a_fwd * (t - tb) as f64 * NS
        };
        let r_bi = self.par.geom.r_bi;
        let r_ib = r_bi.transpose();
        // The IMU's position in base_link: it moves on a circle when the base turns.
        let lever = -(r_bi * self.par.geom.p_ib);
        let mut n = 0usize;
        let (mut sg, mut sa) = (Vector3::zeros(), Vector3::zeros());
        let (mut sg2, mut sa2) = (Vector3::zeros(), Vector3::zeros());
        let mut t_min = last.t_ns;
        for r in self.imu.iter().rev().take_while(|r| r.t_ns >= t0) {
            let w_base = r_bi * r.gyro;
            if w_base.norm() > ic.moving_gyro_max_rad_s {
                return None;
            }
            // Kinematic acceleration of the IMU on the floor, base axes: base_link's
            // (forward, lateral v·ω) and the lever arm's centripetal term.
            let a_kin = Vector3::new(a_fwd, speed_at(r.t_ns) * w_base.z, 0.0)
                + w_base.cross(&w_base.cross(&lever));
            let a = r.accel - r_ib * a_kin;
            n += 1;
            sg += r.gyro;
            sa += a;
            sg2 += r.gyro.component_mul(&r.gyro);
            sa2 += a.component_mul(&a);
            t_min = r.t_ns;
        }
        if n < 10 || ((last.t_ns - t_min) as f64) < 0.9 * window_ns as f64 {
            return None;
        }
        let nf = n as f64;
        let mg = sg / nf;
        let ma = sa / nf;
        let vg = (sg2 / nf - mg.component_mul(&mg)).map(|v| v.max(0.0));
        let va = (sa2 / nf - ma.component_mul(&ma)).map(|v| v.max(0.0));
        if va.max().sqrt() > ic.moving_accel_std_max_m_s2
            || (ma.norm() - self.par.gravity).abs() > 0.5
        {
            return None;
        }
        let stats = InitStats {
            mean_gyro: mg,
            mean_accel: ma,
            var_gyro: vg,
            var_accel: va,
            n: nf,
            span_s: (last.t_ns - t_min) as f64 * NS,
        };
        Some((stats, speed_at(last.t_ns)))
    }

    pub(super) fn initialize(&mut self, last: &ImuRec, stats: Option<InitStats>, kind: InitKind) {
        let stationary = kind == InitKind::Stationary;
        let par = &self.par;
        let ic = &par.cfg.init;
        let geom = &par.geom;
        let mut x = Nominal::identity(
            par.cfg.wheel.track_width_m,
            par.cfg.calibration.time_offset_s,
        );
        let r_bi = geom.r_bi;
        let q = match &stats {
            Some(st) => {
                // Roll/pitch from gravity; yaw chosen so base_link starts at heading 0.
                let q0 = UnitQuaternion::rotation_between(&st.mean_accel, &Vector3::z())
                    .unwrap_or_else(|| {
                        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                    });
                let r_wb = q0.to_rotation_matrix().matrix() * r_bi.transpose();
                let psi = yaw_of(&r_wb);
                UnitQuaternion::from_matrix(&rot_z(-psi)) * q0
            }
            // Without an IMU: base_link level at heading 0, so R_WI = R_BI.
            None => UnitQuaternion::from_matrix(&r_bi),
        };
        x.q = q;
        let r = *q.to_rotation_matrix().matrix();
        x.p = -(r * geom.p_ib);
        let mut p = Cov::zeros();
        let set3 = |p: &mut Cov, i: usize, var: f64| {
            for k in 0..3 {
                p[(i + k, i + k)] = var;
            }
        };
        set3(&mut p, IP, ic.position_sigma_m.powi(2));
        // Attitude: tilt σ about the world horizontal axes, small σ about world z.
        let tilt = ic.tilt_sigma_deg.to_radians().powi(2);
        let yaw = ic.yaw_sigma_deg.to_radians().powi(2);
        let pw = Matrix3::from_diagonal(&Vector3::new(tilt, tilt, yaw));
        let pt = r.transpose() * pw * r;
        for a in 0..3 {
            for b in 0..3 {
                p[(IT + a, IT + b)] = pt[(a, b)];
            }
        }
        let vsig = match kind {
            InitKind::Stationary => ic.velocity_sigma_m_s,
            InitKind::Moving { v_fwd } => ic.moving_velocity_sigma_m_s + 0.1 * v_fwd.abs(),
            InitKind::Timeout => 1.0,
        };
        set3(&mut p, IV, vsig * vsig);
        set3(&mut p, IBA, ic.accel_bias_sigma_m_s2.powi(2));
        set3(&mut p, IBG, ic.gyro_bias_sigma_rad_s.powi(2));
        let cal = &par.cfg.calibration;
        let layout = self.layout;
        if let Some(i) = layout.left_scale {
            p[(i, i)] = cal.radius_scale_sigma.powi(2);
        }
        if let Some(i) = layout.right_scale {
            p[(i, i)] = cal.radius_scale_sigma.powi(2);
        }
        if let Some(i) = layout.track {
            p[(i, i)] = (cal.track_width_sigma_m / par.cfg.wheel.track_width_m.powi(2)).powi(2);
        }
        if let Some(i) = layout.time_offset {
            p[(i, i)] = cal.time_offset_sigma_s.powi(2);
        }
        if let Some(st) = &stats {
            let sa = par.imu_noise.accel;
            let sg = par.imu_noise.gyro;
            // The window mean has the white-noise variance σ²/T — or, when the platform
            // vibrates, the sample variance / n, whichever is larger. Moving (timeout):
            // the full sample variance.
            // In motion the compensated mean is as good as the wheels' acceleration
            // (their speed's slope, slip): 0.05 m/s² more, about 0.3° of tilt.
            let (var_a, var_g) = match kind {
                InitKind::Stationary => (
                    (st.var_accel / st.n).map(|v| v.max(sa * sa / st.span_s.max(1e-3)) + 1e-8),
                    (st.var_gyro / st.n).map(|v| v.max(sg * sg / st.span_s.max(1e-3)) + 1e-12),
                ),
                InitKind::Moving { .. } => (
                    (st.var_accel / st.n)
                        .map(|v| v.max(sa * sa / st.span_s.max(1e-3)) + 0.05 * 0.05),
                    st.var_gyro,
                ),
                InitKind::Timeout => (st.var_accel.map(|v| v + 0.01), st.var_gyro),
            };
            let (y, j, rr) = models::gravity(&x, &st.mean_accel, par.gravity, &var_a);
            let _ = eskf::update(&mut x, &mut p, &layout, &y, &j, &rr, f64::INFINITY);
            if stationary {
                x.bg = st.mean_gyro;
                let mut jac = Jacobian::<3>::new();
                jac.set_block(0, IBG, &Matrix3::identity());
                let y = st.mean_gyro - x.bg;
                let rr = Matrix3::from_diagonal(&var_g);
                let _ = eskf::update(&mut x, &mut p, &layout, &y, &jac, &rr, f64::INFINITY);
            }
            // Keep the origin at base_link after the tilt correction.
            let r = *x.q.to_rotation_matrix().matrix();
            x.p = -(r * geom.p_ib);
            if let InitKind::Moving { v_fwd } = kind {
                // The IMU moves with base_link (the lever arm's ω × p is left to the
                // velocity σ): forward at the wheel speed, in world axes.
                let r_wb = r * r_bi.transpose();
                x.v = r_wb * Vector3::new(v_fwd, 0.0, 0.0);
            }
        }
        let mut aux = Aux {
            gyro: last.gyro,
            // Without the IMU nothing but the map tells the tilt.
            map_tilt_sigma_rad: if stationary || !par.mode.uses_imu() {
                0.0
            } else {
                par.cfg.visual.map_tilt_sigma_deg.to_radians()
            },
            ..Aux::default()
        };
        aux.planar_z0 = (x.p + x.q.to_rotation_matrix() * geom.p_ib).z;
        self.cur = Core {
            t_ns: last.t_ns,
            x,
            p,
            aux,
        };
        // Keep only the initialization sample: the filter starts there.
        while self.imu.len() > 1 {
            self.imu.pop_front();
        }
        self.snaps.clear();
        self.snaps.push_back(self.cur.clone());
        self.phase = Phase::Running;
        self.initialized_at_ns = Some(last.t_ns);
        self.stationary_init = stationary;
        self.moving_init = matches!(kind, InitKind::Moving { .. });
        self.init_wheel.clear();
        self.next_planar_ns = last.t_ns;
        self.after_step();
    }
}
