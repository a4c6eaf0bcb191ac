//! Outputs: the odometry output, health and the end of a run.

use super::*;

impl Fusion {
    pub(super) fn make_output(&self) -> Output {
        self.output_of(&self.cur)
    }

    /// The output for the state `core`.
    fn output_of(&self, core: &Core) -> Output {
        let x = &core.x;
        let g = &self.par.geom;
        let r = *x.q.to_rotation_matrix().matrix();
        let r_wb = r * g.r_bi.transpose();
        let mut p_b = x.p + r * g.p_ib;
        let (v_b, w_b) = if self.par.mode.wheel_input() {
            let (v, w) = core.aux.kin_input;
            (Vector3::new(v, 0.0, 0.0), Vector3::new(0.0, 0.0, w))
        } else if self.par.mode.uses_imu() {
            models::base_twist(x, g, &core.aux.gyro)
        } else {
            (r_wb.transpose() * x.v, Vector3::zeros())
        };
        let mut q_wb = UnitQuaternion::from_matrix(&r_wb);
        if self.par.cfg.planar.enabled {
            p_b.z = core.aux.planar_z0;
            q_wb = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_of(&r_wb));
        }
        // Pose covariance: δp_B = δp − R[p_IB]× δθ, world rotation error = R δθ.
        let p = &core.p;
        let mut j = SMatrix::<f64, 6, 6>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-r * skew(&g.p_ib)));
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        let p6 = p.fixed_view::<6, 6>(0, 0).into_owned();
        let pose_cov = j * p6 * j.transpose();
        // Twist covariance from the velocity, attitude and gyro-bias errors.
        let mut jt = SMatrix::<f64, 6, 15>::zeros();
        let vl = r.transpose() * x.v;
        jt.fixed_view_mut::<3, 3>(0, IT)
            .copy_from(&(g.r_bi * skew(&vl)));
        jt.fixed_view_mut::<3, 3>(0, IV)
            .copy_from(&(g.r_bi * r.transpose()));
        jt.fixed_view_mut::<3, 3>(0, IBG)
            .copy_from(&(g.r_bi * skew(&g.p_ib)));
        jt.fixed_view_mut::<3, 3>(3, IBG).copy_from(&(-g.r_bi));
        let p15 = p.fixed_view::<15, 15>(0, 0).into_owned();
        let mut twist_cov = jt * p15 * jt.transpose();
        let gs = self.par.wheel_noise.gyro_sample;
        for k in 3..6 {
            twist_cov[(k, k)] += gs * gs;
        }
        Output {
            t_ns: core.t_ns,
            position_m: p_b,
            orientation: q_wb,
            linear_velocity_m_s: v_b,
            angular_velocity_rad_s: w_b,
            velocity_world_m_s: r_wb * v_b,
            pose_covariance: pose_cov,
            twist_covariance: twist_cov,
            slipping: core.aux.slip.active,
            anchored: core.aux.anchored,
            refusing_visual: {
                let n = self.par.cfg.visual.refusing_after_rejections;
                n > 0 && core.aux.pose_rejections_in_row >= n
            },
            extrapolated_ns: 0,
        }
    }

    /// The output extrapolated to `t_ns`, after the newest IMU sample: the state
    /// propagated on that sample's reading, held, with the measurements that wait for the
    /// next IMU sample (stamped up to `t_ns`: the wheels' interval midpoints, a visual
    /// pose) applied on the way, as they will be when it comes. The filter itself is
    /// unchanged: the next IMU sample runs it from its own state as always.
    ///
    /// The fusion thread publishes it on an encoder sample, so that a consumer has the
    /// wheels' word without waiting for the next IMU sample (up to one IMU period).
    /// `None` before the filter runs, for `t_ns` not after the newest IMU sample or
    /// beyond `max_future_s`, and for a state that would not be finite.
    pub fn extrapolated(&self, t_ns: i64) -> Option<Output> {
        if self.phase != Phase::Running {
            return None;
        }
        let last = *self.imu.back()?;
        if t_ns <= self.cur.t_ns || t_ns > last.t_ns + self.par.max_future_ns {
            return None;
        }
        let mut core = self.cur.clone();
        let from = self.meas.partition_point(|m| m.t_eff <= last.t_ns);
        for m in self.meas.range(from..) {
            if m.t_eff > t_ns {
                break;
            }
            propagate(&self.par, &self.layout, &mut core, &last, None, m.t_eff);
            let _ = apply(&self.par, &self.layout, &mut core, &last, None, m);
        }
        propagate(&self.par, &self.layout, &mut core, &last, None, t_ns);
        (core.x.is_finite() && eskf::covariance_ok(&core.p, &self.layout)).then(|| Output {
            extrapolated_ns: t_ns - last.t_ns,
            ..self.output_of(&core)
        })
    }

    /// Counts, calibration, biases, slip: the health report. Counts include the
    /// measurements still in the history with their current decision.
    pub fn health(&self) -> Health {
        let mut counts = self.counts;
        let mut window = Counts::default();
        for m in &self.meas {
            let c: &mut KindCounts = window.of_mut(m.kind);
            match m.status {
                Status::Accepted => c.accepted += 1,
                Status::Rejected(r, _) => c.count(r),
                Status::Pending => {}
            }
        }
        counts.add(&window);
        let x = &self.cur.x;
        let p = &self.cur.p;
        let running = self.phase == Phase::Running;
        let est = |v: f64, idx: Option<usize>| Estimate {
            value: v,
            sigma: idx.filter(|_| running).map(|i| p[(i, i)].max(0.0).sqrt()),
        };
        let l = self.layout;
        let b3 = |v: &Vector3<f64>, base: usize, on: bool| {
            [0, 1, 2].map(|k| est(v[k], on.then_some(base + k)))
        };
        let imu_on = self.par.mode.uses_imu();
        Health {
            t_ns: self.imu.back().map(|r| r.t_ns),
            phase: self.phase,
            initialized_at_ns: self.initialized_at_ns,
            stationary_init: self.stationary_init,
            moving_init: self.moving_init,
            resets: self.resets,
            reanchors: self.cur.aux.reanchors,
            counts,
            slip: self.cur.aux.slip,
            calibration: CalibrationHealth {
                left_radius_scale: est(x.left_scale, l.left_scale),
                right_radius_scale: est(x.right_scale, l.right_scale),
                // b = 1/κ, σ_b = σ_κ / κ² (first order).
                track_width_m: {
                    let e = est(x.inv_track_per_m, l.track);
                    let k = x.inv_track_per_m;
                    Estimate {
                        value: 1.0 / k,
                        sigma: e.sigma.map(|s| s / (k * k)),
                    }
                },
                time_offset_s: est(x.time_offset_s, l.time_offset),
            },
            accel_bias_m_s2: b3(&x.ba, IBA, imu_on),
            gyro_bias_rad_s: b3(&x.bg, IBG, imu_on),
            rejections_dropped: self.rejections_dropped,
        }
    }

    /// Finalizes every measurement still in the history (end of an offline run) so that
    /// the counts and the rejection log are complete.
    pub fn finish(&mut self) {
        while let Some(m) = self.meas.pop_front() {
            self.finalize(&m);
        }
        if let Some(c) = self.imu_candidate.take() {
            self.reject_now(MeasurementKind::Imu, c.t_ns, RejectReason::Future);
        }
    }
}
