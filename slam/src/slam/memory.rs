//! Memory management: short-term, working and long-term memory, retrieval from the map database, the caps and the time budget.

use super::*;

impl Slam {
    /// Loads a node's data from long-term memory into working memory.
    pub(super) fn load_node(&mut self, id: u64) -> Result<bool, SlamError> {
        let Some(n) = self.nodes.get(&id) else {
            return Ok(false);
        };
        if n.data.is_some() {
            return Ok(true);
        }
        if self.forgotten.contains(&id) {
            return Ok(false);
        }
        let Some(d) = self.db.node_data(id)? else {
            return Ok(false);
        };
        self.index.insert(id, d.bow.clone());
        if let Some(n) = self.nodes.get_mut(&id) {
            n.data = Some(Arc::new(d));
        }
        self.stats.retrievals += 1;
        Ok(true)
    }

    /// Brings the neighbours (within `retrieval_depth` links) of a hypothesis back to WM.
    pub(super) fn retrieve_neighbors(&mut self, id: u64) -> Result<(), SlamError> {
        let depth = self.cfg.memory.retrieval_depth as u64;
        for nid in id.saturating_sub(depth)..=id + depth {
            self.load_node(nid)?;
        }
        Ok(())
    }

    /// Moves nodes to long-term memory when working memory is over its size or time
    /// budget.
    pub(super) fn manage_memory(&mut self, newest: u64) -> Result<(), SlamError> {
        let mem = self.cfg.memory.clone();
        let wm: Vec<u64> = self
            .nodes
            .iter()
            .filter(|(_, n)| n.data.is_some())
            .map(|(id, _)| *id)
            .collect();
        let over_size = mem.max_wm_nodes > 0 && wm.len() > mem.max_wm_nodes;
        if !over_size {
            return Ok(());
        }
        let protected_from =
            newest.saturating_sub(mem.stm_size as u64 + mem.retrieval_depth as u64);
        let mut cands: Vec<(u32, u64)> = wm
            .iter()
            .filter(|id| **id < protected_from)
            .map(|id| (self.nodes[id].weight, *id))
            .collect();
        cands.sort_unstable();
        let excess = wm.len().saturating_sub(mem.max_wm_nodes).max(1);
        for (_, id) in cands.into_iter().take(excess.max(mem.transfer_batch)) {
            self.transfer_to_ltm(id)?;
        }
        self.forget_over_cap()
    }

    /// Bounds the in-memory long-term memory (no `map_db`) by `memory.max_ltm_mib`: over
    /// it, the least rehearsed, oldest keyframes there lose their features and words and
    /// three quarters of their cloud, down to 90 % of the cap.
    pub(super) fn forget_over_cap(&mut self) -> Result<(), SlamError> {
        let cap_mib = self.cfg.memory.max_ltm_mib;
        if self.cfg.map_db.is_some() || cap_mib <= 0.0 {
            return Ok(());
        }
        let cap = (cap_mib * 1024.0 * 1024.0) as u64;
        let mut bytes = self.db.data_bytes()?;
        if bytes <= cap {
            return Ok(());
        }
        let mut cands: Vec<(u32, u64)> = self
            .nodes
            .iter()
            .filter(|(id, n)| n.data.is_none() && !self.forgotten.contains(id))
            .map(|(id, n)| (n.weight, *id))
            .collect();
        cands.sort_unstable();
        for (_, id) in cands {
            if bytes <= cap / 10 * 9 {
                break;
            }
            self.forgotten.insert(id);
            let Some(d) = self.db.node_data(id)? else {
                continue;
            };
            let kept = NodeData {
                cloud: d.cloud.iter().step_by(4).copied().collect(),
                ..NodeData::default()
            };
            let freed = d.to_bytes().len().saturating_sub(kept.to_bytes().len());
            self.db.replace_data(id, &kept)?;
            bytes = bytes.saturating_sub(freed as u64);
            self.stats.forgotten += 1;
        }
        Ok(())
    }

    pub(super) fn transfer_to_ltm(&mut self, id: u64) -> Result<(), SlamError> {
        let Some(n) = self.nodes.get(&id) else {
            return Ok(());
        };
        let Some(d) = n.data.clone() else {
            return Ok(());
        };
        let (stored, t_ns, weight) = (n.stored, n.t_ns, n.weight);
        let pose = self
            .graph
            .poses
            .get(&id)
            .copied()
            .unwrap_or_else(Isometry3::identity);
        if !stored {
            if self.cfg.mode == SlamMode::Mapping && self.cfg.map_db.is_some() {
                // Its data leaves RAM: save the whole map file now (one transaction), so
                // it never holds a node without the links that place it.
                self.save()?;
            } else if self.cfg.mode == SlamMode::Mapping || !self.db.has_data(id)? {
                self.db.put_node(
                    &StoredNode {
                        id,
                        t_ns,
                        weight,
                        pose,
                    },
                    Some(&d),
                )?;
            }
        }
        self.index.remove(id);
        if let Some(n) = self.nodes.get_mut(&id) {
            n.data = None;
            n.stored = true;
        }
        self.stats.transfers_to_ltm += 1;
        Ok(())
    }

    /// Applies the time budget after a step that took `elapsed_ms` (RTAB-Map's
    /// `Rtabmap/TimeThr`): moves a batch of the oldest, least rehearsed nodes to LTM.
    pub fn enforce_time_budget(&mut self, elapsed_ms: f64) -> Result<(), SlamError> {
        let mem = self.cfg.memory.clone();
        if mem.time_threshold_ms <= 0.0 || elapsed_ms <= mem.time_threshold_ms {
            return Ok(());
        }
        let newest = self.last_kf.unwrap_or(0);
        let protected_from =
            newest.saturating_sub(mem.stm_size as u64 + mem.retrieval_depth as u64);
        let mut cands: Vec<(u32, u64)> = self
            .nodes
            .iter()
            .filter(|(id, n)| n.data.is_some() && **id < protected_from)
            .map(|(id, n)| (n.weight, *id))
            .collect();
        cands.sort_unstable();
        for (_, id) in cands.into_iter().take(mem.transfer_batch.max(1)) {
            self.transfer_to_ltm(id)?;
        }
        Ok(())
    }
}
