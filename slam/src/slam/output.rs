//! What the SLAM gives out: saving and checkpointing the map, the keyframe trajectory, clouds and the occupancy grid.

use super::*;

impl Slam {
    /// Saves the map into the database in one transaction: every node's pose and
    /// weight, the data of the nodes not stored yet (each node's data is written once),
    /// the links, and the removal of merged nodes. A kill during the save leaves the
    /// previous save. Localization mode saves nothing (the map is not changed).
    pub fn save(&mut self) -> Result<(), SlamError> {
        if self.cfg.mode == SlamMode::Localization {
            return Ok(());
        }
        let nodes: Vec<(StoredNode, Option<&NodeData>)> = self
            .nodes
            .iter()
            .map(|(id, n)| {
                let pose = self
                    .graph
                    .poses
                    .get(id)
                    .copied()
                    .unwrap_or_else(Isometry3::identity);
                let stored = StoredNode {
                    id: *id,
                    t_ns: n.t_ns,
                    weight: n.weight,
                    pose,
                };
                (stored, n.data.as_deref().filter(|_| !n.stored))
            })
            .collect();
        self.db
            .save_graph(&nodes, &self.graph.edges, &self.unsaved_removals)?;
        for n in self.nodes.values_mut() {
            n.stored |= n.data.is_some();
        }
        self.unsaved_removals.clear();
        self.stats.checkpoints += 1;
        Ok(())
    }

    /// While mapping into a map file: saves the map when `checkpoint_s` of frames have
    /// passed since the last save. A failed save (a full disk) does not stop the
    /// mapping: it is counted, kept for [`Slam::checkpoint_error`], and retried at the
    /// next checkpoint.
    pub(super) fn maybe_checkpoint(&mut self, t_ns: i64) {
        if self.cfg.mode != SlamMode::Mapping || self.cfg.map_db.is_none() {
            return;
        }
        let last = *self.last_checkpoint_ns.get_or_insert(t_ns);
        if (t_ns.saturating_sub(last) as f64) < self.cfg.checkpoint_s * 1e9 {
            return;
        }
        self.last_checkpoint_ns = Some(t_ns);
        match self.save() {
            Ok(()) => self.checkpoint_error = None,
            Err(e) => {
                self.stats.checkpoint_errors += 1;
                self.checkpoint_error = Some(e.to_string());
            }
        }
    }

    /// Why the latest checkpoint failed (`None` once one succeeds again).
    pub fn checkpoint_error(&self) -> Option<&str> {
        self.checkpoint_error.as_deref()
    }

    /// Optimized keyframe trajectory, `T_map_base` by image time.
    pub fn keyframe_trajectory(&self) -> Vec<(i64, Isometry3<f64>)> {
        let tbc = self.t_base_cam.inverse();
        self.nodes
            .iter()
            .filter_map(|(id, n)| Some((n.t_ns, self.graph.poses.get(id)? * tbc)))
            .collect()
    }

    /// Nodes with their poses and clouds (WM from memory, LTM from the database).
    pub fn clouds(&self) -> Result<Vec<NodeCloud>, SlamError> {
        let mut out = Vec::new();
        for (id, n) in &self.nodes {
            let Some(pose) = self.graph.poses.get(id) else {
                continue;
            };
            if let Some(c) = self.node_cloud(*id, n)? {
                out.push((*pose, c));
            }
        }
        Ok(out)
    }

    /// A keyframe's cloud: from working memory, else from the map database.
    fn node_cloud(&self, id: u64, n: &Node) -> Result<Option<Vec<CloudPoint>>, SlamError> {
        Ok(match &n.data {
            Some(d) => Some(d.cloud.clone()),
            None => self.db.node_data(id)?.map(|d| d.cloud),
        })
    }

    /// What a grid builder outside the SLAM needs: every keyframe's `T_map_camera` (id
    /// order) and the newest keyframe's time, plus the clouds of the keyframes not in
    /// `known`. A keyframe's cloud never changes, so each is handed out once and the
    /// builder re-places them when the graph moves (a loop closure).
    ///
    /// # Errors
    ///
    /// [`SlamError`] when a keyframe's cloud must be read from the database and cannot.
    pub fn grid_sources(&self, known: &HashSet<u64>) -> Result<GridSources, SlamError> {
        let mut out = GridSources::default();
        for (id, n) in &self.nodes {
            let Some(pose) = self.graph.poses.get(id) else {
                continue;
            };
            out.poses.push((*id, *pose));
            out.newest_t_ns = out.newest_t_ns.max(n.t_ns);
            if known.contains(id) {
                continue;
            }
            if let Some(c) = self.node_cloud(*id, n)? {
                out.clouds.push((*id, c));
            }
        }
        Ok(out)
    }

    /// The occupancy grid of the whole map.
    pub fn occupancy_grid(&self) -> Result<OccupancyGrid, SlamError> {
        let c = self.clouds()?;
        map::occupancy_grid(&self.cfg.grid, c.iter().map(|(p, v)| (*p, v.as_slice())))
            .map_err(SlamError::Map)
    }
}

/// Keyframe poses and new clouds for a grid builder ([`Slam::grid_sources`]).
#[derive(Debug, Clone, Default)]
pub struct GridSources {
    /// `(id, T_map_camera)` of every keyframe with a pose, in id order.
    pub poses: Vec<(u64, Isometry3<f64>)>,
    /// `(id, cloud in the camera frame)` of the keyframes the caller did not know.
    pub clouds: Vec<(u64, Vec<CloudPoint>)>,
    /// Time of the newest keyframe, ns (0 without any).
    pub newest_t_ns: i64,
}
