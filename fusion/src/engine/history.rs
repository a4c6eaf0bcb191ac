//! History and replay: a late measurement is inserted and the filter re-run from the state before it.

use super::*;

impl Fusion {
    pub(super) fn insert_meas(&mut self, rec: Rec) -> Result<(), InputError> {
        let (Some(front), Some(last)) = (self.imu.front(), self.imu.back()) else {
            return Err(self.reject_now(rec.kind, rec.t_stamp, RejectReason::BeforeInit));
        };
        let (front, last) = (front.t_ns, last.t_ns);
        if rec.t_eff < front {
            // Older than the start of the filter is "before initialization", not late.
            let reason = if self.initialized_at_ns.is_some_and(|t0| rec.t_eff < t0) {
                RejectReason::BeforeInit
            } else {
                RejectReason::TooOld
            };
            return Err(self.reject_now(rec.kind, rec.t_stamp, reason));
        }
        if rec.t_eff > last + self.par.max_future_ns {
            return Err(self.reject_now(rec.kind, rec.t_stamp, RejectReason::Future));
        }
        if self.meas.len() >= self.meas_cap
            && let Some(old) = self.meas.pop_front()
        {
            self.finalize(&old);
        }
        let pos = self.meas.partition_point(|m| m.t_eff <= rec.t_eff);
        self.meas.insert(pos, rec);
        if rec.t_eff <= last {
            let seg = self.imu.partition_point(|r| r.t_ns <= rec.t_eff) - 1;
            self.run(seg, true);
            self.after_step_keep_output();
        }
        Ok(())
    }

    /// After a replay caused by a measurement: the output at the newest IMU time changed.
    pub(super) fn after_step_keep_output(&mut self) {
        if !(self.cur.x.is_finite() && eskf::covariance_ok(&self.cur.p, &self.layout)) {
            self.reset();
            return;
        }
        self.output = Some(self.make_output());
    }

    /// Re-runs the filter from IMU sample `from` to the newest one. With `restore`, the
    /// state is reset to the snapshot at `from` and every measurement from that time on
    /// is (re-)applied; without, the current state (already at `from`, with the
    /// measurements at exactly that time applied) is continued.
    pub(super) fn run(&mut self, from: usize, restore: bool) {
        let Fusion {
            par,
            layout,
            imu,
            snaps,
            meas,
            cur,
            ..
        } = self;
        let t_from = imu[from].t_ns;
        let mut k = if restore {
            *cur = snaps[from].clone();
            meas.partition_point(|m| m.t_eff < t_from)
        } else {
            meas.partition_point(|m| m.t_eff <= t_from)
        };
        let len = imu.len();
        for s in from..len {
            if s > from {
                if s < snaps.len() {
                    snaps[s].clone_from(cur);
                } else {
                    snaps.push_back(cur.clone());
                }
            }
            let a = imu[s];
            let next = imu.get(s + 1).copied();
            while k < meas.len() {
                let te = meas[k].t_eff;
                let in_seg = match next {
                    Some(nx) => te < nx.t_ns,
                    None => te <= a.t_ns,
                };
                if !in_seg {
                    break;
                }
                propagate(par, layout, cur, &a, next.as_ref(), te);
                meas[k].status = apply(par, layout, cur, &a, next.as_ref(), &meas[k]);
                k += 1;
            }
            if let Some(nx) = next {
                propagate(par, layout, cur, &a, Some(&nx), nx.t_ns);
                cur.aux.gyro = nx.gyro;
            }
        }
    }
}
