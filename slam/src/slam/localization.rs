//! Localization mode: tracking against a saved map without changing it.

use super::*;

impl Slam {
    pub(super) fn localization_step(
        &mut self,
        res: &mut FrameResult,
        pred: Isometry3<f64>,
        odom: Option<&Isometry3<f64>>,
    ) -> Result<(), SlamError> {
        let tb = self.now_ms();
        let min_in = self.cfg.tracking.min_inliers;
        let mut tracked = None;
        if self.localized {
            if self.local_dirty || self.frames_since_reloc_try.is_multiple_of(10) {
                self.rebuild_local_map(&pred);
            }
            tracked = self.tracker.track(&pred, self.lost_frames > 0);
        }
        self.frames_since_reloc_try = self.frames_since_reloc_try.saturating_add(1);
        if let Some(tr) = tracked {
            self.lost_frames = 0;
            res.status = TrackingStatus::Tracking;
            res.pose_map_camera = Some(tr.pose);
            res.covariance = tr.covariance;
            res.inliers = tr.inliers;
            self.last_pose = Some(tr.pose);
        } else {
            if self.localized {
                self.lost_frames += 1;
                res.status = TrackingStatus::Lost;
                res.pose_map_camera = Some(pred);
                self.last_pose = Some(pred);
            } else {
                res.status = TrackingStatus::NotLocalized;
                res.pose_map_camera = None;
            }
            // Relocalize: best BoW matches verified geometrically (every frame until
            // localized, every 5th frame while lost).
            if (!self.localized || self.frames_since_reloc_try >= 5)
                && self.tracker.frame().with_depth() >= 2 * min_in
            {
                self.frames_since_reloc_try = 0;
                let bow = bow_vector(&self.voc, &self.tracker.frame().descriptors);
                self.index.query(&bow, &mut self.scores);
                let mut ranked: Vec<(f64, u64)> =
                    self.scores.iter().map(|(n, s)| (*s, *n)).collect();
                ranked.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
                for (_, cand) in ranked.into_iter().take(3) {
                    if let Some((t_cand_cur, _, inl)) = self.verify(cand, None)
                        && let Some(pc) = self.graph.poses.get(&cand).copied()
                    {
                        let pose = pc * t_cand_cur;
                        self.localized = true;
                        self.lost_frames = 0;
                        self.stats.relocalizations += 1;
                        res.status = TrackingStatus::Tracking;
                        res.pose_map_camera = Some(pose);
                        res.covariance = self.min_covariance() * 4.0;
                        res.inliers = inl;
                        res.jumped = true;
                        self.last_pose = Some(pose);
                        self.local_dirty = true;
                        break;
                    }
                }
            }
        }
        let _ = odom;
        if let (Some(a), Some(b)) = (tb, self.now_ms()) {
            res.timings.backend_ms = b - a;
        }
        Ok(())
    }
}
