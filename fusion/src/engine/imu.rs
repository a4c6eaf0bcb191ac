//! IMU samples: accepted in order or inserted into the history, the propagation step's bookkeeping, eviction and reset.

use super::*;

impl Fusion {
    /// Feeds one IMU sample. Returns the output at its time once the filter runs.
    /// Rejected samples (non-finite, out of range, duplicate, too old, in the future)
    /// are counted and returned as the error; the filter is unchanged by them.
    pub fn push_imu(&mut self, s: &ImuInput) -> Result<Option<Output>, InputError> {
        let kind = MeasurementKind::Imu;
        let g = Vector3::from(s.gyro_rad_s);
        let a = Vector3::from(s.accel_m_s2);
        if !(stamp_ok(s.t_ns)
            && g.iter().chain(a.iter()).all(|v| v.is_finite())
            && g.norm() <= self.par.cfg.imu.max_gyro_rad_s
            && a.norm() <= self.par.cfg.imu.max_accel_m_s2)
        {
            return Err(self.reject_now(kind, s.t_ns, RejectReason::Invalid));
        }
        let rec = ImuRec {
            t_ns: s.t_ns,
            gyro: g,
            accel: a,
        };
        // A sample far after the newest one is held until the next sample says whether
        // the stream really jumped (device reset, long gap) or this stamp was bad.
        if let Some(c) = self.imu_candidate.take() {
            let consistent = rec.t_ns > c.t_ns && rec.t_ns - c.t_ns <= self.par.max_future_ns;
            if consistent {
                // A gap longer than `imu.reinit_gap_s` re-initializes in `accept_imu`.
                self.accept_imu(c);
            } else {
                self.reject_now(kind, c.t_ns, RejectReason::Future);
            }
        }
        if let Some(last) = self.imu.back().copied() {
            if rec.t_ns > last.t_ns + self.par.max_future_ns {
                self.imu_candidate = Some(rec);
                return Ok(None);
            }
            if rec.t_ns <= last.t_ns {
                return self.insert_old_imu(rec).map(|()| None);
            }
        }
        self.accept_imu(rec);
        Ok(self.output)
    }

    /// An in-order IMU sample.
    pub(super) fn accept_imu(&mut self, rec: ImuRec) {
        self.counts.imu.accepted += 1;
        match self.phase {
            Phase::Initializing => {
                if self.imu.len() >= self.imu_cap {
                    self.imu.pop_front();
                }
                self.imu.push_back(rec);
                self.init_first_ns.get_or_insert(rec.t_ns);
                self.try_init();
            }
            Phase::Running => {
                if let Some(last) = self.imu.back()
                    && rec.t_ns - last.t_ns > self.par.reinit_gap_ns
                {
                    self.reset();
                    self.imu.push_back(rec);
                    self.init_first_ns = Some(rec.t_ns);
                    return;
                }
                self.imu.push_back(rec);
                let from = self.imu.len() - 2;
                self.run(from, false);
                self.after_step();
            }
        }
    }

    pub(super) fn insert_old_imu(&mut self, rec: ImuRec) -> Result<(), InputError> {
        let kind = MeasurementKind::Imu;
        if self.imu.iter().any(|r| r.t_ns == rec.t_ns) {
            return Err(self.reject_now(kind, rec.t_ns, RejectReason::Duplicate));
        }
        let front = self.imu.front().map_or(i64::MIN, |r| r.t_ns);
        if rec.t_ns < front || self.phase != Phase::Running {
            return Err(self.reject_now(kind, rec.t_ns, RejectReason::TooOld));
        }
        let pos = self.imu.partition_point(|r| r.t_ns < rec.t_ns);
        self.imu.insert(pos, rec);
        let placeholder = self.snaps[pos - 1].clone();
        self.snaps.insert(pos, placeholder);
        self.counts.imu.accepted += 1;
        self.counts.imu.reordered += 1;
        self.run(pos - 1, true);
        self.after_step();
        Ok(())
    }

    /// Bookkeeping after the newest state changed: eviction, planar records, output,
    /// numerical health.
    pub(super) fn after_step(&mut self) {
        if !(self.cur.x.is_finite() && eskf::covariance_ok(&self.cur.p, &self.layout)) {
            // Never publish garbage: start over (counted) rather than propagate NaN.
            self.reset();
            return;
        }
        let t_last = self.cur.t_ns;
        if self.par.cfg.planar.enabled && t_last >= self.next_planar_ns {
            self.next_planar_ns = t_last + self.par.planar_period_ns;
            let rec = Rec {
                t_eff: t_last,
                t_stamp: t_last,
                kind: MeasurementKind::Planar,
                payload: Payload::Planar,
                status: Status::Pending,
            };
            let _ = self.insert_meas(rec);
        }
        self.evict();
        self.output = Some(self.make_output());
    }

    pub(super) fn evict(&mut self) {
        let Some(t_last) = self.imu.back().map(|r| r.t_ns) else {
            return;
        };
        while self.imu.len() > 2
            && (self.imu[1].t_ns <= t_last - self.par.history_ns || self.imu.len() > self.imu_cap)
        {
            self.imu.pop_front();
            self.snaps.pop_front();
        }
        let front = self.imu.front().map_or(i64::MIN, |r| r.t_ns);
        while let Some(m) = self.meas.front() {
            if m.t_eff < front || self.meas.len() > self.meas_cap {
                if let Some(m) = self.meas.pop_front() {
                    self.finalize(&m);
                }
            } else {
                break;
            }
        }
    }

    pub(super) fn finalize(&mut self, m: &Rec) {
        match m.status {
            Status::Accepted => self.counts.of_mut(m.kind).accepted += 1,
            Status::Rejected(reason, nis) => {
                self.counts.of_mut(m.kind).count(reason);
                self.log_rejection(Rejection {
                    kind: m.kind,
                    t_ns: m.t_stamp,
                    reason,
                    nis,
                });
            }
            // Never reached by the IMU (the stream ended): counted as future.
            Status::Pending => self.counts.of_mut(m.kind).count(RejectReason::Future),
        }
    }

    /// Back to initialization (IMU gap, numerical failure): history dropped, counts kept.
    pub(super) fn reset(&mut self) {
        self.resets += 1;
        while let Some(m) = self.meas.pop_front() {
            self.finalize(&m);
        }
        self.imu.clear();
        self.snaps.clear();
        self.phase = Phase::Initializing;
        self.init_first_ns = None;
        self.output = None;
        self.cur.aux = Aux::default();
    }
}
