//! Visual poses from the SLAM, absolute or relative per `visual.mode`, applied at their image time.

use super::*;

impl Fusion {
    /// Feeds one visual pose (absolute or relative per `visual.mode`), stamped at its
    /// image time. Applied at `stamp + time offset`, however late it arrives within the
    /// history.
    pub fn push_visual(&mut self, m: &VisualPose) -> Result<(), InputError> {
        let kind = match self.par.visual_mode {
            VisualMode::Absolute => MeasurementKind::VisualPose,
            VisualMode::Relative => MeasurementKind::VisualDelta,
        };
        let t = m.pose.translation.vector;
        let q = m.pose.rotation.coords;
        let cov_ok = m.covariance.is_none_or(|c| {
            c.iter().all(|v| v.is_finite()) && (0.5 * (c + c.transpose())).cholesky().is_some()
        });
        if !(stamp_ok(m.t_ns)
            && t.iter().all(|v| v.is_finite() && v.abs() < 1e6)
            && q.iter().all(|v| v.is_finite())
            && (q.norm() - 1.0).abs() < 1e-3
            && cov_ok)
        {
            return Err(self.reject_now(kind, m.t_ns, RejectReason::Invalid));
        }
        if self.phase != Phase::Running {
            return Err(self.reject_now(kind, m.t_ns, RejectReason::BeforeInit));
        }
        if self
            .meas
            .iter()
            .any(|r| r.kind == kind && r.t_stamp == m.t_ns)
        {
            return Err(self.reject_now(kind, m.t_ns, RejectReason::Duplicate));
        }
        let offset_ns = (self.cur.x.time_offset_s * 1e9).round() as i64;
        let pose = Isometry3::from_parts(
            m.pose.translation,
            UnitQuaternion::new_normalize(m.pose.rotation.into_inner()),
        );
        self.insert_meas(Rec {
            t_eff: m.t_ns.saturating_add(offset_ns),
            t_stamp: m.t_ns,
            kind,
            payload: Payload::Visual {
                pose,
                cov: m.covariance.map(|c| 0.5 * (c + c.transpose())),
                reset: m.reset,
            },
            status: Status::Pending,
        })
    }
}
