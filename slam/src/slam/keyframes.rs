//! Keyframes: made, merged into an older one on a revisit, their clouds, and the local map around a pose.

use super::*;

impl Slam {
    /// Makes a keyframe of the current frame.
    pub(super) fn add_keyframe(
        &mut self,
        t_ns: i64,
        pose: Isometry3<f64>,
        link: Option<(u64, Isometry3<f64>, Matrix6<f64>)>,
    ) -> Result<u64, SlamError> {
        let id = self.next_id;
        self.next_id += 1;
        let f = self.tracker.frame();
        let data = NodeData {
            keypoints: f.keypoints.clone(),
            descriptors: f.descriptors.clone(),
            depth_m: f.depth_m.clone(),
            bow: bow_vector(&self.voc, &f.descriptors),
            // Filled by `process_frame`, which has the pixels.
            cloud: Vec::new(),
        };
        self.graph.poses.insert(id, pose);
        if let Some((from, t, info)) = link {
            self.graph.edges.push(Edge {
                from,
                to: id,
                t,
                info,
                kind: EdgeKind::Neighbor,
            });
        }
        self.nodes.insert(
            id,
            Node {
                t_ns,
                weight: 0,
                data: Some(Arc::new(data)),
                from_map: false,
                stored: false,
            },
        );
        self.last_kf = Some(id);
        self.last_kf_t_ns = Some(t_ns);
        self.stats.keyframes += 1;
        self.local_dirty = true;
        Ok(id)
    }

    /// The older keyframe that the new keyframe `id` is redundant with: among `linked`
    /// (the keyframes its frame was tracked on) and those an edge joins it to, outside
    /// the short-term memory, in working memory, the nearest within `max_m` and
    /// `max_deg` of it in the graph.
    pub(super) fn redundant_with(
        &self,
        id: u64,
        linked: &[u64],
        max_m: f64,
        max_deg: f64,
    ) -> Option<u64> {
        let stm = self.cfg.memory.stm_size as u64;
        let pk = self.graph.poses.get(&id)?;
        let by_edge = self.graph.edges.iter().filter_map(|e| {
            if e.to == id {
                Some(e.from)
            } else if e.from == id {
                Some(e.to)
            } else {
                None
            }
        });
        linked
            .iter()
            .copied()
            .chain(by_edge)
            .filter(|j| *j + stm < id)
            .filter(|j| self.nodes.get(j).is_some_and(|n| n.data.is_some()))
            .filter_map(|j| {
                let r = self.graph.poses.get(&j)?.inverse() * pk;
                let (d, a) = (r.translation.vector.norm(), angle(&r));
                (d <= max_m && a.to_degrees() <= max_deg).then_some((d + a, j))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, j)| j)
    }

    /// Graph reduction: merges the new keyframe `k` into the older keyframe `j`. Its
    /// edges are re-expressed from `j` (through the graph's `T_j_k`); an edge that would
    /// join `j` to itself or repeat a pair the graph already links is dropped, so the
    /// edges, like the nodes, grow with the area. The merged keyframe's rehearsal
    /// weight goes to `j`, and tracking goes on from `j`.
    pub(super) fn merge_into(&mut self, k: u64, j: u64) {
        let (Some(pk), Some(pj)) = (self.graph.poses.get(&k), self.graph.poses.get(&j)) else {
            return;
        };
        let t_j_k = pj.inverse() * pk;
        let t_k_j = t_j_k.inverse();
        let edges = std::mem::take(&mut self.graph.edges);
        let mut kept: Vec<Edge> = Vec::with_capacity(edges.len());
        let mut moved: Vec<Edge> = Vec::new();
        for mut e in edges {
            if e.from != k && e.to != k {
                kept.push(e);
                continue;
            }
            if e.from == k {
                e.from = j;
                e.t = t_j_k * e.t;
            }
            if e.to == k {
                e.to = j;
                e.t *= t_k_j;
            }
            if e.from != e.to {
                moved.push(e);
            }
        }
        for e in moved {
            let pair = (e.from.min(e.to), e.from.max(e.to));
            if !kept
                .iter()
                .any(|o| (o.from.min(o.to), o.from.max(o.to)) == pair)
            {
                kept.push(e);
            }
        }
        self.graph.edges = kept;
        self.graph.poses.remove(&k);
        self.graph.fixed.remove(&k);
        if let Some(n) = self.nodes.remove(&k) {
            if n.stored {
                self.unsaved_removals.push(k);
            }
            if let Some(nj) = self.nodes.get_mut(&j) {
                nj.weight = nj.weight.saturating_add(n.weight).saturating_add(1);
            }
        }
        self.index.remove(k);
        self.scores.remove(&k);
        self.kf_obs.remove(&k);
        if self.last_kf == Some(k) {
            self.last_kf = Some(j);
        }
        self.kf_ref_inliers = 0;
        self.local_dirty = true;
        self.stats.keyframes_merged += 1;
    }

    /// Fills the cloud of a node from the frame (called with the frame's pixels).
    pub(super) fn set_cloud(&mut self, id: u64, view: &RgbdView<'_>) {
        let step = self.cfg.cloud_step_px.max(1);
        let (w, h) = (self.k.width as usize, self.k.height as usize);
        let mut cloud = Vec::with_capacity((w / step) * (h / step));
        for y in (step / 2..h).step_by(step) {
            for x in (step / 2..w).step_by(step) {
                let d = f64::from(view.depth[y * w + x]) * self.k.depth_scale_m;
                if d <= 0.0 || d > self.cfg.tracking.max_depth_m * 1.6 {
                    continue;
                }
                let (u, v) = match self.tracker.undistortion_map() {
                    Some(m) => (f64::from(m[y * w + x][0]), f64::from(m[y * w + x][1])),
                    None => (x as f64, y as f64),
                };
                let p = self.k.unproject(u, v, d);
                let c = &view.rgb[(y * w + x) * 3..(y * w + x) * 3 + 3];
                cloud.push(CloudPoint {
                    p: [p.x as f32, p.y as f32, p.z as f32],
                    rgb: [c[0], c[1], c[2]],
                });
            }
        }
        if let Some(n) = self.nodes.get_mut(&id)
            && let Some(d) = &mut n.data
        {
            Arc::make_mut(d).cloud = cloud;
        }
    }

    /// The local map: points of the newest keyframes (mapping) or of the map's keyframes
    /// nearest to the pose (localization), at their graph poses.
    pub(super) fn rebuild_local_map(&mut self, around: &Isometry3<f64>) {
        let kmax = self.cfg.tracking.local_map_keyframes;
        let mut ids: Vec<u64> = Vec::new();
        if self.cfg.mode == SlamMode::Mapping {
            ids.extend(
                self.nodes
                    .iter()
                    .rev()
                    .filter(|(_, n)| n.data.is_some())
                    .take(kmax)
                    .map(|(id, _)| *id),
            );
        }
        // Nodes near the pose that look the same way (revisits, localization).
        let mut near: Vec<(f64, u64)> = self
            .nodes
            .iter()
            .filter(|(id, n)| n.data.is_some() && !ids.contains(id))
            .filter_map(|(id, _)| {
                let p = self.graph.poses.get(id)?;
                let d = (p.translation.vector - around.translation.vector).norm();
                let a = p.rotation.angle_to(&around.rotation).to_degrees();
                (d < 2.0 && a < 50.0).then_some((d + a / 30.0, *id))
            })
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        let extra = if self.cfg.mode == SlamMode::Mapping {
            self.cfg.tracking.local_map_near_keyframes
        } else {
            kmax
        };
        ids.extend(near.iter().take(extra).map(|(_, id)| *id));
        let mut pts = Vec::new();
        for id in ids {
            let (Some(n), Some(pose)) = (self.nodes.get(&id), self.graph.poses.get(&id)) else {
                continue;
            };
            let Some(d) = &n.data else { continue };
            for i in 0..d.keypoints.len() {
                let z = f64::from(d.depth_m[i]);
                if z <= 0.0 {
                    continue;
                }
                let kp = d.keypoints[i];
                let pc = self.k.unproject(f64::from(kp.x), f64::from(kp.y), z);
                pts.push(MapPoint {
                    p: (pose * Point3::from(pc)).coords,
                    desc: d.descriptors[i],
                    node: id,
                    idx: i as u32,
                });
            }
        }
        self.tracker.set_local_map(pts);
        self.local_dirty = false;
    }
}
