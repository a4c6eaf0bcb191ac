//! Loop closure and proximity links: candidates, verification and the links added to the graph.

use super::*;

impl Slam {
    /// Geometric verification: the current frame against node `cand` (its keypoints
    /// with depth are the 3-D reference). Returns `T_cand_current` and its information.
    pub(super) fn verify(
        &mut self,
        cand: u64,
        guess: Option<&Isometry3<f64>>,
    ) -> Option<(Isometry3<f64>, Matrix6<f64>, usize)> {
        let min_in = self.cfg.loop_closure.min_inliers;
        self.match_node(cand, guess, 64, 0.8, min_in)
    }

    /// [`Slam::verify`] with the match thresholds given: the largest Hamming distance,
    /// the best/second-best ratio and the inliers needed.
    pub(super) fn match_node(
        &mut self,
        cand: u64,
        guess: Option<&Isometry3<f64>>,
        max_hamming: u32,
        ratio: f64,
        min_in: usize,
    ) -> Option<(Isometry3<f64>, Matrix6<f64>, usize)> {
        let data = self.nodes.get(&cand)?.data.clone()?;
        let f = self.tracker.frame();
        let mut corr = Vec::new();
        for (ci, cd) in data.descriptors.iter().enumerate() {
            let z = f64::from(data.depth_m[ci]);
            if z <= 0.0 {
                continue;
            }
            let (mut d1, mut d2, mut b) = (u32::MAX, u32::MAX, usize::MAX);
            for (fi, fd) in f.descriptors.iter().enumerate() {
                let h = hamming(cd, fd);
                if h < d1 {
                    d2 = d1;
                    d1 = h;
                    b = fi;
                } else if h < d2 {
                    d2 = h;
                }
            }
            if b == usize::MAX || d1 > max_hamming || f64::from(d1) > ratio * f64::from(d2) {
                continue;
            }
            let kp = data.keypoints[ci];
            let fk = f.keypoints[b];
            corr.push(Correspondence {
                p_ref: self.k.unproject(f64::from(kp.x), f64::from(kp.y), z),
                uv: [f64::from(fk.x), f64::from(fk.y)],
                z: f64::from(f.depth_m[b]),
            });
        }
        let mut cfg = self.cfg.tracking.clone();
        cfg.ransac_iterations = cfg.ransac_iterations.max(200);
        let est = solve_pose(&self.k, &corr, guess, &cfg, min_in, &mut self.rng)?;
        // Spread check: inliers concentrated in one spot make a weak constraint.
        let t_cand_cur = est.t_cur_ref.inverse();
        let mut cov = est.cov * self.cfg.tracking.covariance_scale;
        for i in 0..3 {
            cov[(i, i)] += 0.01f64.powi(2);
            cov[(i + 3, i + 3)] += 0.3f64.to_radians().powi(2);
        }
        let info = cov.try_inverse()?;
        Some((t_cand_cur, 0.5 * (info + info.transpose()), est.n_inliers))
    }

    /// Path length along the graph between two nodes (chronological), m.
    pub(super) fn path_length(&self, a: u64, b: u64) -> f64 {
        let (lo, hi) = (a.min(b), a.max(b));
        let mut len = 0.0;
        let mut prev: Option<Isometry3<f64>> = None;
        for (_, p) in self
            .graph
            .poses
            .iter()
            .filter(|(id, _)| **id >= lo && **id <= hi)
            .collect::<BTreeMap<_, _>>()
        {
            if let Some(q) = prev {
                len += (p.translation.vector - q.translation.vector).norm();
            }
            prev = Some(*p);
        }
        len
    }

    /// Loop closure (appearance) and proximity links for the new keyframe `id`.
    pub(super) fn detect_links(&mut self, id: u64, res: &mut FrameResult) -> Result<(), SlamError> {
        let lc = self.cfg.loop_closure.clone();
        if !lc.enabled {
            return Ok(());
        }
        let stm = self.cfg.memory.stm_size as u64;
        let Some(bow) = self
            .nodes
            .get(&id)
            .and_then(|n| n.data.as_ref())
            .map(|d| d.bow.clone())
        else {
            return Ok(());
        };
        let candidates: Vec<u64> = self
            .nodes
            .iter()
            .filter(|(nid, n)| n.data.is_some() && **nid + stm < id)
            .map(|(nid, _)| *nid)
            .collect();
        self.index.query(&bow, &mut self.scores);
        let scores = std::mem::take(&mut self.scores);
        let hyp = self.bayes.update(&lc, &candidates, &scores);
        let strong = crate::loop_closure::standout(&candidates, &scores, lc.standout_sigma);
        self.scores = scores;
        self.index.insert(id, bow);
        let mut added = false;
        let hyp = match (hyp, strong) {
            (Some(h), _) if h.posterior > lc.threshold => Some(h),
            (_, Some((node, _))) => Some(crate::loop_closure::Hypothesis {
                node,
                posterior: 1.0,
                score: self.scores.get(&node).copied().unwrap_or(0.0),
            }),
            _ => None,
        };
        if let Some(h) = hyp {
            self.stats.loop_hypotheses += 1;
            self.retrieve_neighbors(h.node)?;
            // The best-scoring node among the hypothesis and its neighbours.
            let best = [h.node.saturating_sub(1), h.node, h.node + 1]
                .into_iter()
                .filter(|c| candidates.contains(c))
                .max_by(|a, b| {
                    let sa = self.scores.get(a).copied().unwrap_or(0.0);
                    let sb = self.scores.get(b).copied().unwrap_or(0.0);
                    sa.total_cmp(&sb)
                })
                .unwrap_or(h.node);
            if let Some((t, info, inl)) = self.verify(best, None) {
                self.stats.loops_verified += 1;
                let ev = self.add_link(best, id, t, info, EdgeKind::Loop, inl);
                if ev.accepted {
                    added = true;
                    self.stats.loops_accepted += 1;
                } else {
                    self.bayes.reset_to_no_loop();
                }
                res.links.push(ev);
            } else {
                self.bayes.reset_to_no_loop();
            }
        }
        if lc.proximity && !added {
            let Some(cur) = self.graph.poses.get(&id).copied() else {
                return Ok(());
            };
            let mut near: Vec<(f64, u64)> = self
                .graph
                .poses
                .iter()
                .filter(|(nid, _)| **nid + stm < id)
                .filter(|(nid, _)| {
                    !self.graph.edges.iter().any(|e| {
                        e.kind.is_loop_like()
                            && ((e.from == **nid && e.to + 3 >= id)
                                || (e.to == **nid && e.from + 3 >= id))
                    })
                })
                .filter_map(|(nid, p)| {
                    let d = (p.translation.vector - cur.translation.vector).norm();
                    let a = p.rotation.angle_to(&cur.rotation).to_degrees();
                    (d < lc.proximity_radius_m && a < lc.proximity_angle_deg)
                        .then_some((d + a / 45.0, *nid))
                })
                .collect();
            near.sort_by(|a, b| a.0.total_cmp(&b.0));
            for (_, cand) in near.into_iter().take(lc.proximity_max_candidates) {
                if self.nodes.get(&cand).is_some_and(|n| n.data.is_none()) {
                    self.load_node(cand)?;
                }
                let Some(pc) = self.graph.poses.get(&cand).copied() else {
                    continue;
                };
                let guess = cur.inverse() * pc;
                if let Some((t, info, inl)) = self.verify(cand, Some(&guess)) {
                    let ev = self.add_link(cand, id, t, info, EdgeKind::Proximity, inl);
                    if ev.accepted {
                        self.stats.proximity_accepted += 1;
                        res.links.push(ev);
                        break;
                    }
                    res.links.push(ev);
                }
            }
        }
        Ok(())
    }

    /// Gates, adds and optimizes a loop/proximity link.
    pub(super) fn add_link(
        &mut self,
        from: u64,
        to: u64,
        t: Isometry3<f64>,
        info: Matrix6<f64>,
        kind: EdgeKind,
        inliers: usize,
    ) -> LinkEvent {
        let lc = &self.cfg.loop_closure;
        let kname = if kind == EdgeKind::Loop {
            "loop"
        } else {
            "proximity"
        };
        let mut ev = LinkEvent {
            from,
            to,
            kind: kname,
            inliers,
            accepted: false,
            refused_by: None,
        };
        if lc.gate_sigma > 0.0
            && let (Some(a), Some(b)) = (self.graph.poses.get(&from), self.graph.poses.get(&to))
        {
            let pred = a.inverse() * b;
            let dt = (pred.translation.vector - t.translation.vector).norm();
            let da = pred.rotation.angle_to(&t.rotation);
            // Odometry drift model: 2 % of the path and 1°/m between the two nodes.
            let len = self.path_length(from, to);
            let gate_t = lc.gate_floor_m + lc.gate_sigma * 0.02 * len;
            let gate_a = (10.0 + lc.gate_sigma * 0.5 * len).to_radians();
            if dt > gate_t || da > gate_a {
                self.stats.links_gated += 1;
                ev.refused_by = Some("prior_gate");
                return ev;
            }
        }
        // On a level floor a link that lifts or tilts the base by a little is its
        // measurement error, flattened; by much (10 cm, 5°), a wrong place.
        let t = match (&self.floor, self.planar) {
            (Some(f), true) => {
                let m = f.t_base_cam;
                let b = m * t * m.inverse();
                let up = b.rotation * nalgebra::Vector3::z();
                if b.translation.vector.z.abs() > 0.10 || up.z < 5f64.to_radians().cos() {
                    self.stats.links_gated += 1;
                    ev.refused_by = Some("off_floor");
                    return ev;
                }
                f.relative(&t)
            }
            _ => t,
        };
        self.graph.edges.push(Edge {
            from,
            to,
            t,
            info,
            kind,
        });
        let rep = self.graph.optimize_and_reject(&self.cfg.graph);
        self.stats.optimizations += 1;
        let rejected_new = rep.rejected.iter().any(|(a, b, _)| *a == from && *b == to);
        self.stats.links_rejected_by_optimizer += rep.rejected.len() as u64;
        self.local_dirty = true;
        if rejected_new {
            ev.refused_by = Some("optimizer_check");
        } else {
            ev.accepted = true;
        }
        ev
    }
}
