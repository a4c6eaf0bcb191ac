//! Tracking a frame on the local map: the mapping step, local adjustment, the dense fallback, recovery after a loss and the floor constraint.

use super::*;

impl Slam {
    pub(super) fn mapping_step(
        &mut self,
        res: &mut FrameResult,
        view: &RgbdView<'_>,
        pred: Isometry3<f64>,
        odom: Option<&Isometry3<f64>>,
        gate_now: bool,
    ) -> Result<(), SlamError> {
        let min_in = self.cfg.tracking.min_inliers;
        let Some(last_kf) = self.last_kf else {
            // The first keyframe defines the map: the odometry frame at start.
            if self.tracker.frame().with_depth() >= 2 * min_in {
                let tb = self.now_ms();
                let id = self.add_keyframe(res.t_ns, pred, None)?;
                self.graph.fixed.insert(id);
                if self.planar {
                    self.set_floor(Floor::under(&pred, self.t_base_cam));
                }
                res.keyframe = Some(id);
                res.status = TrackingStatus::Tracking;
                res.covariance = self.min_covariance();
                self.last_pose = Some(pred);
                self.last_tracked = Some(pred);
                self.keep_dense_ref(view, pred, odom.is_some());
                self.keep_depth_ref(view, pred, odom.is_some(), res.covariance);
                if let (Some(a), Some(b)) = (tb, self.now_ms()) {
                    res.timings.backend_ms = b - a;
                }
            }
            let _ = odom;
            return Ok(());
        };
        if self.local_dirty {
            self.rebuild_local_map(&pred);
        }
        let wide = self.lost_frames > 0;
        // With odometry that carries the IMU the guess is a prior: the gate grows with
        // what the odometry moved since the last tracked frame (its drift while lost).
        // It is centred on the filter's absolute pose, which holds the IMU and wheels; a
        // centre chained from the last SLAM pose would follow the filter's pull towards
        // the SLAM and let a wrong solution walk away step by step.
        let gate = match (odom, self.last_tracked) {
            (Some(_), Some(last)) if self.prior_gate && gate_now => {
                let tc = &self.cfg.tracking;
                let moved = last.inverse() * pred;
                let g = tc.prior_gate_growth;
                Some(Gate {
                    centre: pred,
                    max_m: (tc.prior_gate_m + g * moved.translation.vector.norm())
                        .min(PRIOR_GATE_MAX_M),
                    max_rad: (tc.prior_gate_deg.to_radians() + g * moved.rotation.angle())
                        .min(PRIOR_GATE_MAX_DEG.to_radians()),
                })
            }
            // The camera alone: its constant-velocity prediction gates the frame right
            // after a tracked one. A hand-held camera does not jump 5 cm or 10° away from
            // its motion within a frame time; a PnP solution that does has locked onto
            // blur or a repeated pattern (measured on TUM fr1_rpy: single-frame jumps of
            // 0.10–0.16 m at 30–64 inliers). After a lost frame nothing gates, so a
            // wrong prediction cannot keep the camera lost.
            // Fixed bounds: scaled with the time since the last frame they were measured
            // worse on fr1_rpy at every 2nd and 3rd frame (0.053 → 0.064, 0.055 → 0.26 m).
            (None, Some(_))
                if self.motion_gate && self.lost_frames == 0 && self.velocity.is_some() =>
            {
                Some(Gate {
                    centre: pred,
                    max_m: MOTION_GATE_M,
                    max_rad: MOTION_GATE_DEG.to_radians(),
                })
            }
            _ => None,
        };
        let mut tracked = self.tracker.track_with_prior(&pred, wide, gate);
        if tracked.is_none() {
            // Guided matching needs a guess within its search window; a fast motion,
            // blur or a step of several frames leaves it without one. Match the recent
            // keyframes by descriptor alone (no window) and track again from the pose
            // that gives. Only for a lost frame: replacing a weak guided solution by
            // this one was measured worse on the simulator's repeated textures (loop
            // room, viwo: 0.027 → 0.19 m) and no better on TUM fr1_rpy.
            if let Some(g) = self.recover_pose(&pred, gate)
                && let Some(tr) = self.tracker.track_with_prior(&g, false, gate)
            {
                self.stats.recoveries += 1;
                tracked = Some(tr);
            }
        }
        if tracked.is_none()
            && self.cfg.dense.enabled
            && (odom.is_none() || self.cfg.dense.with_odometry)
            && self.dense_chain < self.cfg.dense.max_chain
            && let Some(d) = self.dense_align(view, &pred)
            && gate
                .unwrap_or(Gate {
                    centre: pred,
                    max_m: DENSE_MAX_STEP_M,
                    max_rad: DENSE_MAX_STEP_DEG.to_radians(),
                })
                .holds(&d.pose)
        {
            // Corners smeared by blur or a swing too fast for the search window: the
            // images still agree densely. Features again from that pose when they can
            // (a feature pose joins the map); else the dense pose alone, for a few
            // frames, chained frame to frame and never a keyframe.
            if let Some(tr) = self.tracker.track_with_prior(&d.pose, false, gate) {
                self.stats.dense_recoveries += 1;
                tracked = Some(tr);
            } else {
                self.stats.dense_tracked += 1;
                self.dense_chain += 1;
                self.lost_frames = 0;
                res.status = TrackingStatus::Tracking;
                res.pose_map_camera = Some(d.pose);
                res.covariance = d.covariance + self.min_covariance();
                res.inliers = 0;
                self.last_pose = Some(d.pose);
                self.last_tracked = Some(d.pose);
                // The current pyramid is the next reference.
                std::mem::swap(&mut self.dense_ref.frame, &mut self.dense_cur);
                self.dense_ref.pose = Some(d.pose);
                self.dense_ref.built = true;
                return Ok(());
            }
        }
        if tracked.is_none()
            && odom.is_some()
            && let Some(floor) = self.floor
            && let Some(d) = self.depth_align(view, &floor, &pred)
            && gate.is_none_or(|g| g.holds(&d.pose))
        {
            // Too few corners (a bare wall), but the depth still sees surfaces: the pose
            // on the floor from them, what they do not fix left to the filter's pose
            // with a covariance that says so. Never a keyframe.
            self.stats.depth_tracked += 1;
            self.depth_chain += 1;
            self.lost_frames = 0;
            res.status = TrackingStatus::Tracking;
            res.pose_map_camera = Some(d.pose);
            // Aligned to the reference: its uncertainty comes along (a turn in place on
            // depth alone holds the reference's heading error, which the gyro would not).
            res.covariance = self
                .tracker
                .output_covariance(&d.pose, &camera_covariance(&floor, &d.covariance))
                + self.depth_ref.covariance();
            res.inliers = 0;
            self.last_pose = Some(d.pose);
            self.last_tracked = Some(d.pose);
            // The view moves on from the reference: this frame is the next one.
            if d.inlier_fraction < DEPTH_REREFERENCE_FRACTION {
                self.depth_ref.keep(view.depth, d.pose, res.covariance);
            }
            return Ok(());
        }
        let tb = self.now_ms();
        match tracked {
            Some(mut tr) => {
                tr.pose = self.on_floor(&tr.pose);
                self.lost_frames = 0;
                res.status = TrackingStatus::Tracking;
                res.pose_map_camera = Some(tr.pose);
                res.covariance = tr.covariance;
                res.inliers = tr.inliers;
                self.last_pose = Some(tr.pose);
                self.last_tracked = Some(tr.pose);
                let kf_pose = self.graph.poses.get(&last_kf).copied().unwrap_or(tr.pose);
                let rel = kf_pose.inverse() * tr.pose;
                // Distance and angle count from a keyframe the frame is tracked on, not
                // from the newest one: a camera that turns back to a view it has (a
                // hand-held sweep, a robot's turn in place and back) is tracked on the old
                // keyframe and makes no new one, so no drift is added. With keyframe reuse
                // (the robot, on odometry) that is the nearest in pose of those it shares
                // at least `min_inliers` with; else the one it shares the most with (the
                // camera alone: measured so on TUM fr1_rpy).
                let reuse = self.cfg.tracking.reuse_keyframes && odom.is_some();
                let covis = if reuse {
                    tr.inliers_per_node
                        .iter()
                        .filter(|(_, c)| *c >= min_in)
                        .filter_map(|(n, _)| self.graph.poses.get(n))
                        .map(|p| p.inverse() * tr.pose)
                        .min_by(|a, b| {
                            (a.translation.vector.norm() + angle(a))
                                .total_cmp(&(b.translation.vector.norm() + angle(b)))
                        })
                        .unwrap_or(rel)
                } else {
                    tr.inliers_per_node
                        .iter()
                        .max_by_key(|(n, c)| (*c, *n))
                        .and_then(|(n, _)| self.graph.poses.get(n))
                        .map_or(rel, |p| p.inverse() * tr.pose)
                };
                let nearest = if covis.translation.vector.norm() + angle(&covis)
                    < rel.translation.vector.norm() + angle(&rel)
                {
                    covis
                } else {
                    rel
                };
                let from_kf = tr
                    .inliers_per_node
                    .iter()
                    .find(|(n, _)| *n == last_kf)
                    .map_or(0, |(_, c)| *c);
                // The reference is the first frame tracked after the keyframe was made;
                // the points the keyframe shares with older ones count for it too (the
                // local map holds one copy per keyframe, matched to whichever is nearest).
                let _ = from_kf;
                if self.kf_ref_inliers == 0 {
                    self.kf_ref_inliers = tr.inliers;
                }
                let mut far = nearest.translation.vector.norm()
                    > self.cfg.tracking.keyframe_distance_m
                    || angle(&nearest).to_degrees() > self.cfg.tracking.keyframe_angle_deg;
                let thinning = (tr.inliers as f64)
                    < self.cfg.tracking.keyframe_inlier_ratio * self.kf_ref_inliers as f64;
                // A revisit: the frame is tracked mostly on an older keyframe. The map has
                // the place; when the inliers thin out, or the keyframe ahead is not in the
                // local map yet (it is loaded only by a rebuild), the local map moves along
                // (rebuilt around the pose, the reference re-taken) before a new keyframe
                // is made, so the keyframes grow with the area, not with the laps.
                // Older than the newest keyframe made (`last_kf` itself is an old one
                // after a merge).
                let newest = self.next_id.saturating_sub(1);
                let on_old_path = tr
                    .inliers_per_node
                    .iter()
                    .max_by_key(|(n, c)| (*c, *n))
                    .is_some_and(|(n, _)| *n < newest)
                    && tr.inliers >= 2 * min_in
                    // With the odometry guiding tracking (a robot on its laps); for the
                    // camera alone it was measured worse (TUM fr1_rpy every 2nd frame).
                    && reuse;
                self.tracked_on_old = on_old_path;
                let revisit = on_old_path && !far;
                if on_old_path && (far || thinning) && !self.revisit_rebuilt {
                    self.local_dirty = true;
                    self.kf_ref_inliers = 0;
                    self.revisit_rebuilt = true;
                    far = false;
                } else if revisit && thinning {
                    self.local_dirty = true;
                    self.kf_ref_inliers = 0;
                } else if !far && !thinning {
                    self.revisit_rebuilt = false;
                }
                let need_kf = far || (thinning && !revisit) || tr.inliers < 2 * min_in;
                // A revisit that makes no keyframe is still checked for loops now and
                // then: as a keyframe that graph reduction merges right after.
                let every_s = self.cfg.loop_closure.revisit_interval_s;
                let check = !need_kf
                    && revisit
                    && self.cfg.memory.reduce_graph
                    && self.cfg.loop_closure.enabled
                    && every_s > 0.0
                    && self
                        .last_kf_t_ns
                        .is_some_and(|t| (res.t_ns - t) as f64 * 1e-9 >= every_s);
                if need_kf || check {
                    self.revisit_rebuilt = false;
                    let d = rel.translation.vector.norm();
                    let a = angle(&rel);
                    let info = info_from_sigmas(0.004 + 0.02 * d, 0.002 + 0.02 * a);
                    let id = self.add_keyframe(res.t_ns, tr.pose, Some((last_kf, rel, info)))?;
                    res.keyframe = Some(id);
                    self.kf_ref_inliers = 0;
                    // The camera alone (not a filter that has yet to give odometry:
                    // its first frames would be adjusted and the rest not).
                    if (self.motion_gate && odom.is_none())
                        || self.cfg.tracking.local_ba_with_odometry
                    {
                        self.kf_obs.insert(id, std::mem::take(&mut tr.observations));
                        self.local_adjustment();
                    }
                    // The adjustment refines the new pose by millimetres; only the
                    // loop closure below makes the map jump.
                    let adjusted = self.graph.poses.get(&id).copied().unwrap_or(tr.pose);
                    if check {
                        self.stats.revisit_checks += 1;
                    }
                    self.detect_links(id, res)?;
                    if let Some(p) = self.graph.poses.get(&id) {
                        if (p.translation.vector - adjusted.translation.vector).norm() > 1e-6 {
                            res.jumped = true;
                        }
                        res.pose_map_camera = Some(*p);
                        self.last_pose = Some(*p);
                        self.last_tracked = Some(*p);
                    }
                    if reuse && self.cfg.memory.reduce_graph {
                        // The keyframes this frame shares points with.
                        let linked: Vec<u64> = tr
                            .inliers_per_node
                            .iter()
                            .filter(|(_, c)| check || *c >= min_in)
                            .map(|(n, _)| *n)
                            .collect();
                        // A loop check's keyframe always goes (the frame was tracked
                        // within a keyframe's distance of the old ones); a keyframe made
                        // for its motion only when it is close to one.
                        let (d, a) = if check {
                            let t = &self.cfg.tracking;
                            (2.0 * t.keyframe_distance_m, 2.0 * t.keyframe_angle_deg)
                        } else {
                            let m = &self.cfg.memory;
                            (m.merge_distance_m, m.merge_angle_deg)
                        };
                        if let Some(into) = self.redundant_with(id, &linked, d, a) {
                            self.merge_into(id, into);
                            res.keyframe = None;
                        }
                    }
                    self.manage_memory(id)?;
                } else if tr.inliers as f64 >= 0.9 * self.kf_ref_inliers as f64 {
                    // Rehearsal: the robot still sees what the keyframe saw.
                    if let Some(n) = self.nodes.get_mut(&last_kf) {
                        n.weight = n.weight.saturating_add(1);
                    }
                }
                self.dense_chain = 0;
                self.depth_chain = 0;
                if let Some(p) = self.last_pose {
                    self.keep_dense_ref(view, p, odom.is_some());
                    self.keep_depth_ref(view, p, odom.is_some(), res.covariance);
                }
            }
            None => {
                self.lost_frames += 1;
                res.status = TrackingStatus::Lost;
                res.pose_map_camera = Some(pred);
                self.last_pose = Some(pred);
                // Lost for a while with enough structure in view: start a new keyframe
                // at the odometry's pose, linked by the odometry (weak) edge.
                if self.lost_frames >= 5 && self.tracker.frame().with_depth() >= 3 * min_in {
                    let pred = self.on_floor(&pred);
                    let kf_pose = self.graph.poses.get(&last_kf).copied().unwrap_or(pred);
                    let rel = kf_pose.inverse() * pred;
                    let d = rel.translation.vector.norm();
                    let a = angle(&rel);
                    let info = info_from_sigmas(0.02 + 0.05 * d, 0.01 + 0.05 * a);
                    let id = self.add_keyframe(res.t_ns, pred, Some((last_kf, rel, info)))?;
                    res.keyframe = Some(id);
                    self.kf_ref_inliers = 0;
                    self.lost_frames = 0;
                    self.detect_links(id, res)?;
                    if let Some(p) = self.graph.poses.get(&id) {
                        self.last_pose = Some(*p);
                    }
                    self.manage_memory(id)?;
                }
            }
        }
        if let (Some(a), Some(b)) = (tb, self.now_ms()) {
            res.timings.backend_ms = b - a;
        }
        Ok(())
    }

    /// Local bundle adjustment of the newest keyframes (`tracking.local_ba_keyframes`):
    /// their poses against the points they were tracked on, each point anchored in its
    /// keyframe at its measured depth ([`crate::local_ba`]); the older keyframes those
    /// points come from stay fixed. The window's neighbour edges take the adjusted
    /// relative poses, so that a later graph optimization starts from them.
    pub(super) fn local_adjustment(&mut self) {
        let w = self.cfg.tracking.local_ba_keyframes;
        let window: Vec<u64> = self
            .nodes
            .iter()
            .rev()
            .filter(|(_, n)| n.data.is_some() && !n.from_map)
            .take(w)
            .map(|(id, _)| *id)
            .collect();
        // Observations of keyframes that left the window are not needed again.
        if let Some(&oldest) = window.last() {
            self.kf_obs.retain(|id, _| *id >= oldest);
        }
        if w == 0 || window.is_empty() {
            self.kf_obs.clear();
            return;
        }
        let mut ids: Vec<u64> = Vec::new();
        let index = |ids: &mut Vec<u64>, id: u64| match ids.iter().position(|&x| x == id) {
            Some(i) => i,
            None => {
                ids.push(id);
                ids.len() - 1
            }
        };
        let mut obs = Vec::new();
        for &kf in &window {
            let (Some(list), Some(Some(kd))) = (
                self.kf_obs.get(&kf),
                self.nodes.get(&kf).map(|n| n.data.as_ref()),
            ) else {
                continue;
            };
            for &(node, idx, kp) in list {
                if node == kf || !self.graph.poses.contains_key(&node) {
                    continue;
                }
                let Some(Some(nd)) = self.nodes.get(&node).map(|n| n.data.as_ref()) else {
                    continue;
                };
                let (idx, kp) = (idx as usize, kp as usize);
                if idx >= nd.keypoints.len() || kp >= kd.keypoints.len() {
                    continue;
                }
                let z = f64::from(nd.depth_m[idx]);
                if z <= 0.0 {
                    continue;
                }
                let a = nd.keypoints[idx];
                let b = kd.keypoints[kp];
                let anchor = index(&mut ids, node);
                let observer = index(&mut ids, kf);
                obs.push(crate::local_ba::BaObservation {
                    anchor,
                    p_anchor: self.k.unproject(f64::from(a.x), f64::from(a.y), z),
                    observer,
                    uv: [f64::from(b.x), f64::from(b.y)],
                    z: f64::from(kd.depth_m[kp]),
                });
            }
        }
        if obs.is_empty() {
            return;
        }
        // Free: the window's keyframes held by enough observations; fixed: the rest
        // (older keyframes, the map's first keyframe).
        let mut count = vec![0usize; ids.len()];
        for o in &obs {
            count[o.anchor] += 1;
            count[o.observer] += 1;
        }
        let min_obs = self.cfg.tracking.min_inliers;
        let fixed: Vec<bool> = ids
            .iter()
            .zip(&count)
            .map(|(id, &c)| !window.contains(id) || self.graph.fixed.contains(id) || c < min_obs)
            .collect();
        if fixed.iter().all(|&f| f) {
            return;
        }
        let mut poses: Vec<Isometry3<f64>> = ids.iter().map(|id| self.graph.poses[id]).collect();
        let rep = crate::local_ba::adjust(
            &self.k,
            &mut poses,
            &fixed,
            &obs,
            self.cfg.tracking.pixel_sigma,
            10,
        );
        self.stats.local_adjustments += 1;
        self.stats.local_adjustment_outliers += rep.outliers as u64;
        for (i, id) in ids.iter().enumerate() {
            if !fixed[i] {
                self.graph.poses.insert(*id, poses[i]);
            }
        }
        let moved: HashSet<u64> = ids
            .iter()
            .zip(&fixed)
            .filter(|(_, f)| !**f)
            .map(|(id, _)| *id)
            .collect();
        for e in &mut self.graph.edges {
            if e.kind == EdgeKind::Neighbor
                && (moved.contains(&e.from) || moved.contains(&e.to))
                && let (Some(a), Some(b)) =
                    (self.graph.poses.get(&e.from), self.graph.poses.get(&e.to))
            {
                e.t = a.inverse() * b;
            }
        }
        self.local_dirty = true;
    }

    /// Keeps the frame just tracked (delivered grey and depth) as the reference of
    /// dense alignment, at `T_map_camera` `pose`.
    pub(super) fn keep_dense_ref(&mut self, view: &RgbdView<'_>, pose: Isometry3<f64>, odom: bool) {
        if !self.cfg.dense.enabled || (odom && !self.cfg.dense.with_odometry) {
            return;
        }
        let r = &mut self.dense_ref;
        r.gray.clear();
        r.gray.extend_from_slice(self.tracker.gray());
        r.depth.clear();
        r.depth.extend_from_slice(view.depth);
        r.pose = Some(pose);
        r.built = false;
    }

    /// Keeps the frame just tracked (its depth) as the reference of depth alignment on
    /// the floor, at `T_map_camera` `pose`: only where that alignment runs (on the floor,
    /// with odometry).
    pub(super) fn keep_depth_ref(
        &mut self,
        view: &RgbdView<'_>,
        pose: Isometry3<f64>,
        odom: bool,
        cov: Matrix6<f64>,
    ) {
        if self.cfg.depth_align.enabled && odom && self.planar {
            self.depth_ref.keep(view.depth, pose, cov);
        }
    }

    /// Depth alignment of the current frame on `floor` from `pred`, if it is on and has
    /// not placed too many frames in a row.
    pub(super) fn depth_align(
        &mut self,
        view: &RgbdView<'_>,
        floor: &Floor,
        pred: &Isometry3<f64>,
    ) -> Option<DepthAlignResult> {
        if !self.cfg.depth_align.enabled
            || !self.planar
            || self.depth_chain >= self.cfg.depth_align.max_frames
            || !self.depth_ref.is_set()
        {
            return None;
        }
        self.depth
            .align(&mut self.depth_ref, view.depth, floor, pred)
    }

    /// Holds tracking and the graph to `floor` from now on.
    pub(super) fn set_floor(&mut self, floor: Floor) {
        self.floor = Some(floor);
        self.tracker.set_floor(Some(floor));
        self.graph.floor = Some(floor);
    }

    /// The camera's motion at image time `t_ns`: over the last frame interval of the
    /// odometry `odom_cam` (`T_odom_camera`) if there is one, else the tracked velocity.
    pub(super) fn camera_motion(
        &mut self,
        t_ns: i64,
        odom_cam: Option<&Isometry3<f64>>,
    ) -> Option<CameraMotion> {
        match odom_cam {
            Some(cur) => {
                let last = self.last_odom_cam.replace((t_ns, *cur));
                let (t0, prev) = last?;
                if t_ns <= t0 || t_ns - t0 > VELOCITY_MAX_GAP_NS {
                    return None;
                }
                CameraMotion::between(&prev, cur, (t_ns - t0) as f64 * 1e-9)
            }
            None => {
                let (d, dt) = self.velocity?;
                CameraMotion::between(&Isometry3::identity(), &d, dt as f64 * 1e-9)
            }
        }
    }

    /// `T_map_camera` `pose` projected onto the floor if `tracking.planar` (else
    /// unchanged): the base keeps x, y and yaw on the floor under the first keyframe.
    /// Tracked poses are solved on the floor already; this puts the odometry's
    /// prediction and a dense alignment there.
    pub(super) fn on_floor(&self, pose: &Isometry3<f64>) -> Isometry3<f64> {
        match (&self.floor, self.planar) {
            (Some(f), true) => f.level(pose),
            _ => *pose,
        }
    }

    /// Dense alignment of the current frame to the reference from `pred`.
    pub(super) fn dense_align(
        &mut self,
        view: &RgbdView<'_>,
        pred: &Isometry3<f64>,
    ) -> Option<DenseResult> {
        let r = &mut self.dense_ref;
        let ref_pose = r.pose?;
        if !r.built {
            self.dense.frame(&r.gray, &r.depth, &mut r.frame);
            r.built = true;
        }
        self.dense
            .frame(self.tracker.gray(), view.depth, &mut self.dense_cur);
        self.dense.align(&r.frame, &ref_pose, &self.dense_cur, pred)
    }

    /// `T_map_camera` from descriptor matching (no search window) against the newest
    /// keyframes: the best-supported pose, or `None`. A pose outside the prior gate is
    /// not taken.
    pub(super) fn recover_pose(
        &mut self,
        pred: &Isometry3<f64>,
        gate: Option<Gate>,
    ) -> Option<Isometry3<f64>> {
        let cands: Vec<u64> = self
            .nodes
            .iter()
            .rev()
            .filter(|(_, n)| n.data.is_some())
            .take(RECOVERY_KEYFRAMES)
            .map(|(id, _)| *id)
            .collect();
        let mut best: Option<(usize, Isometry3<f64>)> = None;
        for cand in cands {
            let Some(pc) = self.graph.poses.get(&cand).copied() else {
                continue;
            };
            let guess = pred.inverse() * pc;
            let tc = &self.cfg.tracking;
            let (max_h, ratio, min_in) = (tc.max_hamming, tc.ratio, tc.min_inliers);
            if let Some((t_cand_cur, _, inl)) =
                self.match_node(cand, Some(&guess), max_h, ratio, min_in)
            {
                let pose = pc * t_cand_cur;
                if gate.is_some_and(|g| !g.holds(&pose)) {
                    continue;
                }
                if best.as_ref().is_none_or(|(n, _)| inl > *n) {
                    best = Some((inl, pose));
                }
            }
        }
        best.map(|(_, p)| p)
    }

    pub(super) fn min_covariance(&self) -> Matrix6<f64> {
        let sp = self.cfg.tracking.min_position_sigma_m.powi(2);
        let sr = self
            .cfg
            .tracking
            .min_rotation_sigma_deg
            .to_radians()
            .powi(2);
        let mut c = Matrix6::zeros();
        for i in 0..3 {
            c[(i, i)] = sp;
            c[(i + 3, i + 3)] = sr;
        }
        c
    }
}
