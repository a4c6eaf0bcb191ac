//! The `[slam]` configuration section.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::dense::DenseConfig;
use crate::depth_align::DepthAlignConfig;
use crate::features::FeatureConfig;
use crate::frontend::TrackerConfig;
use crate::graph::GraphConfig;
use crate::loop_closure::LoopConfig;
use crate::map::GridConfig;

/// Mapping or localization against a saved map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SlamMode {
    /// Build (or extend) the map.
    #[default]
    Mapping,
    /// Localize in the map of `map_db`; the map is not changed.
    Localization,
}

/// Memory management (`[slam.memory]`), RTAB-Map's STM / WM / LTM.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MemoryConfig {
    /// Short-term memory: the newest keyframes, never loop closure candidates
    /// (RTAB-Map's `Mem/STMSize`, default 10).
    pub stm_size: usize,
    /// Working memory holds at most this many keyframes; older, less rehearsed ones go
    /// to long-term memory (the database) (default 400; 0 = unbounded).
    pub max_wm_nodes: usize,
    /// Time budget of one keyframe's loop-closure step, ms: above it the oldest
    /// keyframes are moved to long-term memory (RTAB-Map's `Rtabmap/TimeThr`; default
    /// 0 = off; needs a clock).
    pub time_threshold_ms: f64,
    /// Nodes moved to long-term memory per transfer (default 5).
    pub transfer_batch: usize,
    /// Neighbours of a loop hypothesis brought back from long-term memory, links deep
    /// (default 2).
    pub retrieval_depth: usize,
    /// Graph reduction (RTAB-Map's `Mem/ReduceGraph`): a new keyframe on a revisit that
    /// lies within `merge_distance_m` and `merge_angle_deg` of an older keyframe it is
    /// tracked on or linked to is merged into it (its edges move to the older keyframe,
    /// its data is dropped), so the map grows with the area explored, not with time.
    /// With the filter's odometry only (the daemon), like `tracking.reuse_keyframes`
    /// (default true).
    pub reduce_graph: bool,
    /// Graph reduction's distance, m (default 0.2).
    pub merge_distance_m: f64,
    /// Graph reduction's angle, deg (default 10).
    pub merge_angle_deg: f64,
    /// Without `map_db`, long-term memory is a database in RAM; above this many MiB of
    /// keyframe data there, the least rehearsed, oldest keyframes in it are forgotten:
    /// their features and words go (no longer loop candidates), a quarter of their
    /// cloud stays with their pose and edges, so the graph and the maps keep them
    /// (default 512, about 4700 keyframes of the default camera: 0.11 MB each; 0 = no
    /// cap). With `map_db` the long-term memory is on disk and not capped.
    pub max_ltm_mib: f64,
}

impl Default for MemoryConfig {
    fn default() -> Self {
        MemoryConfig {
            stm_size: 10,
            max_wm_nodes: 400,
            time_threshold_ms: 0.0,
            transfer_batch: 5,
            retrieval_depth: 2,
            reduce_graph: true,
            merge_distance_m: 0.2,
            merge_angle_deg: 10.0,
            max_ltm_mib: 512.0,
        }
    }
}

/// The whole `[slam]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlamConfig {
    /// Run the SLAM thread (daemon only; default true).
    pub enabled: bool,
    /// `"mapping"` (default) or `"localization"`.
    pub mode: SlamMode,
    /// The map database: long-term memory while mapping (saved on stop), the map to
    /// localize in (default none: an in-memory database, nothing saved).
    pub map_db: Option<PathBuf>,
    /// Frames per second processed at most; extra frames are skipped (default 30).
    pub max_rate_hz: f64,
    /// While mapping into `map_db`, the map is saved (one transaction) after at most
    /// this many seconds of frames, so a crash or SIGKILL loses no more (default 10).
    pub checkpoint_s: f64,
    /// Pixel step of the per-keyframe cloud for the maps (default 8).
    pub cloud_step_px: usize,
    /// Voxel of the exported dense cloud, m (default 0.02).
    pub cloud_voxel_m: f64,
    /// Keypoints and descriptors.
    pub features: FeatureConfig,
    /// Frame-to-map tracking and keyframes.
    pub tracking: TrackerConfig,
    /// Dense alignment when the features give no pose.
    pub dense: DenseConfig,
    /// Depth alignment on the floor when the features give no pose.
    pub depth_align: DepthAlignConfig,
    /// Loop closure and proximity links.
    pub loop_closure: LoopConfig,
    /// Pose graph optimization.
    pub graph: GraphConfig,
    /// STM / WM / LTM.
    pub memory: MemoryConfig,
    /// Occupancy grid.
    pub grid: GridConfig,
}

impl Default for SlamConfig {
    fn default() -> Self {
        SlamConfig {
            enabled: true,
            mode: SlamMode::Mapping,
            map_db: None,
            max_rate_hz: 30.0,
            checkpoint_s: 10.0,
            cloud_step_px: 8,
            cloud_voxel_m: 0.02,
            features: FeatureConfig::default(),
            tracking: TrackerConfig::default(),
            dense: DenseConfig::default(),
            depth_align: DepthAlignConfig::default(),
            loop_closure: LoopConfig::default(),
            graph: GraphConfig::default(),
            memory: MemoryConfig::default(),
            grid: GridConfig::default(),
        }
    }
}

pub use viwo_core::config::ConfigProblem;

impl SlamConfig {
    /// Every problem, with its key path. Pure.
    pub fn validate(&self) -> Vec<ConfigProblem> {
        let mut out = Vec::new();
        let mut bad = |k: &str, m: &str| out.push(ConfigProblem::new(k, m));
        if self.mode == SlamMode::Localization && self.map_db.is_none() {
            bad(
                "map_db",
                "localization mode needs the map database to localize in",
            );
        }
        if !(self.max_rate_hz.is_finite() && self.max_rate_hz > 0.0) {
            bad("max_rate_hz", "must be positive");
        }
        if !(self.checkpoint_s.is_finite()
            && self.checkpoint_s > 0.0
            && self.checkpoint_s <= 3600.0)
        {
            bad("checkpoint_s", "must be in (0, 3600] s");
        }
        if self.cloud_step_px == 0 || self.cloud_step_px > 64 {
            bad("cloud_step_px", "must be 1..=64");
        }
        if !(self.cloud_voxel_m > 0.0 && self.cloud_voxel_m < 1.0) {
            bad("cloud_voxel_m", "must be in (0, 1) m");
        }
        let f = &self.features;
        if f.max_features < 50 || f.max_features > 5000 {
            bad("features.max_features", "must be 50..=5000");
        }
        if f.fast_threshold_low == 0 || f.fast_threshold < f.fast_threshold_low {
            bad(
                "features.fast_threshold",
                "needs fast_threshold ≥ fast_threshold_low ≥ 1",
            );
        }
        let t = &self.tracking;
        if !(t.min_depth_m > 0.0 && t.max_depth_m > t.min_depth_m) {
            bad(
                "tracking.max_depth_m",
                "needs max_depth_m > min_depth_m > 0",
            );
        }
        if t.min_inliers < 6 {
            bad("tracking.min_inliers", "must be ≥ 6 (a pose has 6 dof)");
        }
        if t.min_inliers_on_floor < 4 {
            bad(
                "tracking.min_inliers_on_floor",
                "must be ≥ 4 (a pose on the floor has 3 dof)",
            );
        }
        if !(t.ratio > 0.0 && t.ratio <= 1.0) {
            bad("tracking.ratio", "must be in (0, 1]");
        }
        if t.covariance_scale.is_nan() || t.covariance_scale < 1.0 {
            bad("tracking.covariance_scale", "must be ≥ 1");
        }
        let gate_ok = t.prior_gate_m > 0.0 && t.prior_gate_deg > 0.0 && t.prior_gate_growth >= 0.0;
        if !(gate_ok && (t.prior_gate_m + t.prior_gate_deg + t.prior_gate_growth).is_finite()) {
            bad(
                "tracking.prior_gate_m",
                "prior_gate_m and prior_gate_deg must be > 0, prior_gate_growth ≥ 0",
            );
        }
        if t.local_map_keyframes == 0 {
            bad("tracking.local_map_keyframes", "must be ≥ 1");
        }
        if t.local_ba_keyframes > 32 {
            bad(
                "tracking.local_ba_keyframes",
                "must be ≤ 32 (0 = off; the adjustment is dense in the keyframes)",
            );
        }
        for p in self.depth_align.problems() {
            bad(&p.key, &p.message);
        }
        for p in self.dense.problems() {
            bad(&p.key, &p.message);
        }
        let l = &self.loop_closure;
        if !(l.threshold > 0.0 && l.threshold < 1.0) {
            bad("loop_closure.threshold", "must be in (0, 1)");
        }
        if !(l.standout_sigma.is_finite() && l.standout_sigma >= 0.0) {
            bad("loop_closure.standout_sigma", "must be ≥ 0 (0 = off)");
        }
        if l.min_inliers < 10 {
            bad("loop_closure.min_inliers", "must be ≥ 10");
        }
        if self.graph.max_chi2.is_nan() || self.graph.max_chi2 <= 0.0 {
            bad("graph.max_chi2", "must be positive");
        }
        let g = &self.graph;
        if !(g.floor_sigma_m.is_finite() && g.floor_sigma_m >= 1e-4 && g.floor_sigma_m <= 1.0) {
            bad("graph.floor_sigma_m", "must be in [0.0001, 1] m");
        }
        if !(g.floor_sigma_deg.is_finite()
            && g.floor_sigma_deg >= 0.01
            && g.floor_sigma_deg <= 30.0)
        {
            bad("graph.floor_sigma_deg", "must be in [0.01, 30] deg");
        }
        if self.memory.stm_size == 0 {
            bad("memory.stm_size", "must be ≥ 1");
        }
        if self.memory.max_wm_nodes != 0 && self.memory.max_wm_nodes <= self.memory.stm_size {
            bad(
                "memory.max_wm_nodes",
                "must exceed memory.stm_size (or be 0 = unbounded)",
            );
        }
        let m = &self.memory;
        if !(m.merge_distance_m.is_finite()
            && m.merge_distance_m >= 0.0
            && m.merge_distance_m <= 2.0)
        {
            bad("memory.merge_distance_m", "must be in [0, 2] m");
        }
        if !(m.merge_angle_deg.is_finite() && m.merge_angle_deg >= 0.0 && m.merge_angle_deg <= 90.0)
        {
            bad("memory.merge_angle_deg", "must be in [0, 90] deg");
        }
        if !(m.max_ltm_mib.is_finite() && m.max_ltm_mib >= 0.0) {
            bad("memory.max_ltm_mib", "must be ≥ 0 MiB (0 = no cap)");
        }
        if !(l.revisit_interval_s.is_finite() && l.revisit_interval_s >= 0.0) {
            bad(
                "loop_closure.revisit_interval_s",
                "must be ≥ 0 s (0 = loops checked at new keyframes only)",
            );
        }
        let g = &self.grid;
        if !(g.resolution_m > 0.0 && g.max_obstacle_height_m > g.min_obstacle_height_m) {
            bad(
                "grid.max_obstacle_height_m",
                "needs resolution_m > 0 and max > min obstacle height",
            );
        }
        if !(g.publish_period_s == 0.0 || (1.0..=3600.0).contains(&g.publish_period_s)) {
            bad(
                "grid.publish_period_s",
                "must be 0 (no map topic) or 1..=3600 s (the map is sent at ≤ 1 Hz)",
            );
        }
        let v = g.publish_cloud_voxel_m;
        if !(v == 0.0 || (0.005..=1.0).contains(&v)) {
            bad(
                "grid.publish_cloud_voxel_m",
                "must be 0 (no cloud topic) or 0.005..=1 m",
            );
        }
        out
    }
}
