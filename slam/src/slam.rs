//! The SLAM system: tracking with the fused odometry as motion guess, keyframes (nodes),
//! loop closure and proximity links, graph optimization, STM/WM/LTM memory management
//! with the SQLite map, and localization against a saved map.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::sync::Arc;

use nalgebra::{Isometry3, Matrix6, Point3};
use viwo_core::time::Clock;

use crate::camera::{Intrinsics, RgbdView};
use crate::config::{SlamConfig, SlamMode};
use crate::db::{CloudPoint, MapDb, NodeData, StoredNode};
use crate::dense::{DenseAligner, DenseFrame, DenseResult};
use crate::depth_align::{DepthAlignResult, DepthAligner, DepthRef, camera_covariance};
use crate::error::SlamError;
use crate::features::hamming;
use crate::frontend::{CameraMotion, Correspondence, Gate, Lcg, MapPoint, Tracker, solve_pose};
use crate::geometry::{Floor, angle};
use crate::graph::{Edge, EdgeKind, PoseGraph};
use crate::loop_closure::{BayesFilter, InvertedIndex, bow_vector};
use crate::map::{self, OccupancyGrid};
use crate::vocabulary::Vocabulary;

mod keyframes;
mod links;
mod localization;
mod memory;
mod output;
pub use output::GridSources;
mod tracking;

/// A keyframe's pose `T_map_camera` and its decimated cloud (camera frame).
pub type NodeCloud = (Isometry3<f64>, Vec<CloudPoint>);

/// What the tracker reports for a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackingStatus {
    /// Tracked against the local map: the pose is a measurement.
    Tracking,
    /// Not tracked (too few features or matches): the pose is the odometry's
    /// prediction and must not be fed to the filter.
    Lost,
    /// Localization mode, not yet localized in the map.
    NotLocalized,
}

/// A loop closure or proximity link event.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LinkEvent {
    /// Old node.
    pub from: u64,
    /// New node.
    pub to: u64,
    /// Loop or proximity.
    pub kind: &'static str,
    /// Inliers of the verification.
    pub inliers: usize,
    /// Accepted into the graph (false: refused by the prior gate or rejected by the
    /// optimizer check).
    pub accepted: bool,
    /// Why it was refused.
    pub refused_by: Option<&'static str>,
}

/// Per-frame processing times (filled when the system has a clock), ms.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Timings {
    /// Features and depth.
    pub extract_ms: f64,
    /// Matching and pose.
    pub track_ms: f64,
    /// Keyframe creation, loop closure, graph optimization, memory management.
    pub backend_ms: f64,
}

/// The fused odometry at an image time, as the SLAM's motion guess
/// ([`Slam::process_guess`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdomGuess {
    /// `T_odom_base`.
    pub pose: Isometry3<f64>,
    /// Whether the pose is trustworthy enough to gate the visual solution as a prior
    /// ([`OdomGuess::from_filter`] decides; the gate also needs
    /// [`Slam::set_prior_gate`]).
    pub prior: bool,
}

impl OdomGuess {
    /// A filter output as the guess, with the one rule of when it may gate the camera
    /// (the offline closed loop and the daemon's SLAM thread both use it): only once the
    /// filter is **anchored** to the SLAM's map — it has applied the SLAM's poses, so its
    /// frame is the map — and its own 1σ position and yaw uncertainty (`pose_covariance`
    /// in ROS order: x y z, rotation about x y z) are within half of what the gate can
    /// widen to. Before that its pose is not a measurement of where the camera is: a
    /// filter that initialized in motion or after its timeout starts at its own origin,
    /// with a velocity and heading it has yet to learn, and a gate centred there refuses
    /// every correct visual solution — the SLAM would stay lost, and the filter would
    /// never get the pose that anchors it.
    pub fn from_filter(
        pose: Isometry3<f64>,
        anchored: bool,
        pose_covariance: &Matrix6<f64>,
    ) -> OdomGuess {
        let c = pose_covariance;
        let sigma_m = c[(0, 0)].max(c[(1, 1)]).max(c[(2, 2)]).max(0.0).sqrt();
        let sigma_yaw = c[(5, 5)].max(0.0).sqrt();
        let prior = anchored
            && 2.0 * sigma_m <= PRIOR_GATE_MAX_M
            && 2.0 * sigma_yaw <= PRIOR_GATE_MAX_DEG.to_radians();
        OdomGuess { pose, prior }
    }
}

/// The result of one frame.
#[derive(Debug, Clone)]
pub struct FrameResult {
    /// Image time, ns.
    pub t_ns: i64,
    /// Tracking state.
    pub status: TrackingStatus,
    /// `T_map_camera` (prediction when lost; None when not localized).
    pub pose_map_camera: Option<Isometry3<f64>>,
    /// `T_map_base`.
    pub pose_map_base: Option<Isometry3<f64>>,
    /// Covariance of [position (map axes), rotation (camera axes)] of the camera pose.
    pub covariance: Matrix6<f64>,
    /// `T_map_odom`.
    pub map_to_odom: Isometry3<f64>,
    /// The map pose jumped (loop closure, relocalization): a filter should re-anchor.
    pub jumped: bool,
    /// A keyframe was made of this frame.
    pub keyframe: Option<u64>,
    /// Links found at this frame.
    pub links: Vec<LinkEvent>,
    /// Processing times.
    pub timings: Timings,
    /// Inliers of the pose.
    pub inliers: usize,
}

/// Counters over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SlamStats {
    /// Frames processed.
    pub frames: u64,
    /// Frames tracked.
    pub tracked: u64,
    /// Frames lost.
    pub lost: u64,
    /// Keyframes made (those merged included: the map holds `keyframes −
    /// keyframes_merged`).
    pub keyframes: u64,
    /// Keyframes merged into an older one by graph reduction (`memory.reduce_graph`).
    pub keyframes_merged: u64,
    /// Tracked frames whose pose re-set map→odom because the filter was refusing the
    /// camera's poses ([`Slam::set_filter_refusing`]).
    pub refusal_resyncs: u64,
    /// Keyframes of the in-memory long-term memory forgotten over `memory.max_ltm_mib`.
    pub forgotten: u64,
    /// Revisit frames made keyframes only to be checked for loops
    /// (`loop_closure.revisit_interval_s`).
    pub revisit_checks: u64,
    /// Loop hypotheses over the threshold.
    pub loop_hypotheses: u64,
    /// Loop closures verified geometrically.
    pub loops_verified: u64,
    /// Loop closures accepted (in the graph after the optimizer check).
    pub loops_accepted: u64,
    /// Proximity links accepted.
    pub proximity_accepted: u64,
    /// Links refused by the prior (odometry) gate.
    pub links_gated: u64,
    /// Links rejected by the optimizer check.
    pub links_rejected_by_optimizer: u64,
    /// Graph optimizations.
    pub optimizations: u64,
    /// Nodes moved to long-term memory.
    pub transfers_to_ltm: u64,
    /// Nodes retrieved from long-term memory.
    pub retrievals: u64,
    /// Relocalizations (localization mode, or after being lost).
    pub relocalizations: u64,
    /// Revisits whose pose snapped onto the old keyframes by more than the filter's
    /// lag (`T_map_odom` took the step; the odometry did not).
    pub revisit_snaps: u64,
    /// Frames whose pose came from descriptor matching against the newest keyframes
    /// after guided matching failed or was weak.
    pub recoveries: u64,
    /// Frames tracked on features again from the pose of dense alignment, after guided
    /// and descriptor matching failed.
    pub dense_recoveries: u64,
    /// Frames placed by dense alignment alone (blurred, too few corners).
    pub dense_tracked: u64,
    /// Frames placed by depth alignment on the floor (too few corners, e.g. a bare
    /// wall), the position the depth does not fix left to the filter.
    pub depth_tracked: u64,
    /// Local bundle adjustments run (one per keyframe made while tracking).
    pub local_adjustments: u64,
    /// Observations the local adjustments dropped as outliers.
    pub local_adjustment_outliers: u64,
    /// Map saves into `map_db` (checkpoints while mapping, and the final one).
    pub checkpoints: u64,
    /// Checkpoints that failed (e.g. a full disk); mapping goes on, the next one
    /// retries ([`Slam::checkpoint_error`] says why).
    pub checkpoint_errors: u64,
}

#[derive(Debug, Clone)]
struct Node {
    t_ns: i64,
    weight: u32,
    /// In working memory (data loaded) or only in the database.
    data: Option<Arc<NodeData>>,
    /// Belongs to the loaded map (localization mode): fixed, never saved again.
    from_map: bool,
    /// Its row and data are in the map database (later saves write only its pose).
    stored: bool,
}

/// The reference frame of dense alignment: the last tracked frame's grey and depth as
/// delivered (its pyramid is built only when a later frame needs it).
#[derive(Debug, Default)]
struct DenseRef {
    gray: Vec<u8>,
    depth: Vec<u16>,
    /// `T_map_camera`; `None` before the first tracked frame.
    pose: Option<Isometry3<f64>>,
    /// `frame` holds the pyramid of `gray`/`depth` (or of a densely placed frame).
    built: bool,
    frame: DenseFrame,
}

/// The SLAM system.
pub struct Slam {
    cfg: SlamConfig,
    /// The odometry guess gates the visual solution (see [`Slam::set_prior_gate`]).
    prior_gate: bool,
    /// Without odometry, the constant-velocity prediction gates the frame after a
    /// tracked one (see [`Slam::set_motion_gate`]).
    motion_gate: bool,
    k: Intrinsics,
    t_base_cam: Isometry3<f64>,
    tracker: Tracker,
    voc: Vocabulary,
    index: InvertedIndex,
    bayes: BayesFilter,
    graph: PoseGraph,
    nodes: BTreeMap<u64, Node>,
    db: MapDb,
    clock: Option<Arc<dyn Clock>>,
    next_id: u64,
    last_pose: Option<Isometry3<f64>>,
    /// The last frame's time, `T_map_camera` and whether it was tracked.
    last_frame: Option<(i64, Isometry3<f64>, bool)>,
    /// The last frame's odometry camera pose `(t_ns, T_odom_camera)`: the camera's
    /// motion during a readout (`tracking.readout_s`).
    last_odom_cam: Option<(i64, Isometry3<f64>)>,
    /// The camera's last tracked motion (`T_prev_cur` over ns): the constant-velocity
    /// guess when no odometry is given.
    velocity: Option<(Isometry3<f64>, i64)>,
    /// Whether the base drives on a level floor (`tracking.planar`, resolved).
    planar: bool,
    /// The floor (`planar`): under the base at the first keyframe.
    floor: Option<Floor>,
    /// Time and `T_map_camera` of the last tracked frame (the velocity's start).
    last_tracked_frame: Option<(i64, Isometry3<f64>)>,
    /// `T_map_camera` of the last tracked frame (the prior gate's reference).
    last_tracked: Option<Isometry3<f64>>,
    last_kf: Option<u64>,
    /// Time of the newest keyframe made (merged or not), ns.
    last_kf_t_ns: Option<i64>,
    /// Keyframes whose features the in-memory long-term memory forgot.
    forgotten: HashSet<u64>,
    /// Stored nodes merged away since the last save (deleted by the next one).
    unsaved_removals: Vec<u64>,
    /// Image time of the last checkpoint (see [`SlamConfig::checkpoint_s`]).
    last_checkpoint_ns: Option<i64>,
    /// Why the latest checkpoint failed.
    checkpoint_error: Option<String>,
    /// The filter gates the visual poses in a row ([`Slam::set_filter_refusing`]).
    filter_refusing: bool,
    /// Image time of the last re-set of map→odom for the filter's refusals, ns.
    last_refusal_resync_ns: Option<i64>,
    kf_ref_inliers: usize,
    /// On a revisit, the local map was rebuilt around the pose to load the keyframes
    /// ahead before a new keyframe is made.
    revisit_rebuilt: bool,
    /// This frame was tracked mostly on older keyframes (a revisit with odometry).
    tracked_on_old: bool,
    lost_frames: u32,
    t_map_odom: Isometry3<f64>,
    localized: bool,
    frames_since_reloc_try: u32,
    local_dirty: bool,
    stats: SlamStats,
    rng: Lcg,
    scores: HashMap<u64, f64>,
    dense: DenseAligner,
    /// The last tracked frame, the reference of dense alignment.
    dense_ref: DenseRef,
    /// The current frame's pyramid (built only when dense alignment runs).
    dense_cur: DenseFrame,
    /// Frames in a row placed by dense alignment alone.
    dense_chain: usize,
    /// Depth alignment on the floor, its reference (the last tracked frame) and the
    /// frames in a row it placed.
    depth: DepthAligner,
    depth_ref: DepthRef,
    depth_chain: usize,
    /// Per keyframe of the local adjustment's window, the points it was tracked on:
    /// `(node, keypoint in the node, keypoint in this keyframe)`.
    kf_obs: BTreeMap<u64, Vec<(u64, u32, u32)>>,
}

impl std::fmt::Debug for Slam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Slam").field("stats", &self.stats).finish()
    }
}

/// `T_map_odom` is re-set from the SLAM when the map jumps (loop closure,
/// relocalization), or when the filter's pose differs from the SLAM's by more than this
/// (the filter not yet anchored, or refusing the camera), m.
const MAP_ODOM_RESYNC_M: f64 = 1.0;
/// The same for the rotation, deg.
const MAP_ODOM_RESYNC_DEG: f64 = 20.0;
/// A frame tracked on older keyframes (a revisit) whose pose is further than this from
/// where `T_map_odom` puts the filter snapped onto the old map: the lap's drift in one
/// frame. That step is the map's (REP-105): `T_map_odom` takes it, the odometry that a
/// navigation stack follows does not (it stepped 33–37 mm in every soak), m …
const MAP_ODOM_SNAP_M: f64 = 0.015;
/// … and deg.
const MAP_ODOM_SNAP_DEG: f64 = 0.75;

/// The filter's refusals re-set `T_map_odom` at most this often, ns.
const REFUSAL_RESYNC_NS: i64 = 200_000_000;

/// The prior gate never widens beyond this, m …
const PRIOR_GATE_MAX_M: f64 = 0.5;
/// The constant-velocity gate of a camera without odometry: translation, m …
const MOTION_GATE_M: f64 = 0.05;
/// … and rotation, deg.
const MOTION_GATE_DEG: f64 = 10.0;
/// The constant-velocity motion is measured over at most this gap between tracked
/// frames, ns.
const VELOCITY_MAX_GAP_NS: i64 = 300_000_000;
/// Ungated (after a lost frame), a dense solution further than this from its guess is
/// not taken, m: it has slid onto a wrong minimum (measured on TUM fr1_rpy at every 2nd
/// frame, offset 14: 0.25 m in one frame where the camera moved 3 mm, and the constant
/// velocity carried it on for six lost frames) …
const DENSE_MAX_STEP_M: f64 = 0.15;
/// … and deg.
const DENSE_MAX_STEP_DEG: f64 = 30.0;
/// A frame placed by depth alignment on fewer than this share of the reference's
/// surfaces becomes the next reference (the view moves on from it).
const DEPTH_REREFERENCE_FRACTION: f64 = 0.8;
/// Keyframes matched by descriptor alone when guided tracking fails or is weak.
const RECOVERY_KEYFRAMES: usize = 3;
/// … and deg: the gyro keeps the heading to a fraction of a degree while lost.
const PRIOR_GATE_MAX_DEG: f64 = 5.0;

fn info_from_sigmas(st: f64, sr: f64) -> Matrix6<f64> {
    let mut m = Matrix6::zeros();
    for i in 0..3 {
        m[(i, i)] = 1.0 / (st * st);
        m[(i + 3, i + 3)] = 1.0 / (sr * sr);
    }
    m
}

impl Slam {
    /// A SLAM system for camera `k` mounted at `t_base_cam` (`T_base_link_camera`
    /// optical frame). Opens `cfg.map_db` (or an in-memory database); in localization
    /// mode loads the map from it. `clock` (optional) times the stages and enables the
    /// memory time budget.
    pub fn new(
        cfg: SlamConfig,
        k: Intrinsics,
        t_base_cam: Isometry3<f64>,
        clock: Option<Arc<dyn Clock>>,
    ) -> Result<Slam, SlamError> {
        if let Some(p) = cfg.validate().into_iter().next() {
            return Err(SlamError::Config(p));
        }
        if let Some(p) = k.problem() {
            return Err(SlamError::Camera(format!("unusable intrinsics: {p}")));
        }
        let db = match &cfg.map_db {
            Some(p) => MapDb::open(p)?,
            None => MapDb::in_memory()?,
        };
        let tracker = Tracker::new(cfg.tracking.clone(), cfg.features.clone(), k);
        let mut s = Slam {
            tracker,
            voc: match &cfg.loop_closure.vocabulary {
                Some(p) => Vocabulary::load(p)?,
                None => Vocabulary::shipped()?,
            },
            index: InvertedIndex::default(),
            bayes: BayesFilter::new(),
            graph: PoseGraph::default(),
            nodes: BTreeMap::new(),
            db,
            clock,
            next_id: 1,
            last_pose: None,
            last_frame: None,
            last_odom_cam: None,
            last_tracked_frame: None,
            planar: cfg.tracking.planar.unwrap_or(false),
            floor: None,
            velocity: None,
            last_tracked: None,
            last_kf: None,
            last_kf_t_ns: None,
            forgotten: HashSet::new(),
            unsaved_removals: Vec::new(),
            last_checkpoint_ns: None,
            checkpoint_error: None,
            filter_refusing: false,
            last_refusal_resync_ns: None,
            kf_ref_inliers: 0,
            revisit_rebuilt: false,
            tracked_on_old: false,
            lost_frames: 0,
            t_map_odom: Isometry3::identity(),
            prior_gate: true,
            motion_gate: false,
            localized: false,
            frames_since_reloc_try: u32::MAX / 2,
            local_dirty: true,
            stats: SlamStats::default(),
            rng: Lcg::new(11),
            scores: HashMap::new(),
            dense: DenseAligner::new(cfg.dense.clone(), k),
            dense_ref: DenseRef::default(),
            dense_cur: DenseFrame::default(),
            dense_chain: 0,
            depth: DepthAligner::new(
                cfg.depth_align.clone(),
                k,
                cfg.tracking.min_depth_m,
                cfg.tracking.max_depth_m,
            ),
            depth_ref: DepthRef::default(),
            depth_chain: 0,
            kf_obs: BTreeMap::new(),
            cfg,
            k,
            t_base_cam,
        };
        if s.cfg.mode == SlamMode::Localization {
            s.load_map()?;
        } else if !s.db.nodes()?.is_empty() {
            // Mapping into an existing database continues that map: load it (its nodes
            // keep their poses; new ones link to them through loop closures).
            s.load_map()?;
            for n in s.nodes.values_mut() {
                n.from_map = false;
            }
            s.localized = false;
        }
        s.db.set_camera(&k, &t_base_cam)?;
        Ok(s)
    }

    fn load_map(&mut self) -> Result<(), SlamError> {
        let stored = self.db.nodes()?;
        if stored.is_empty() && self.cfg.mode == SlamMode::Localization {
            return Err(SlamError::DbFormat {
                path: self.db.path().to_path_buf(),
                message: "the map is empty: build one in mapping mode first".into(),
            });
        }
        let budget = if self.cfg.memory.max_wm_nodes == 0 {
            usize::MAX
        } else {
            self.cfg.memory.max_wm_nodes
        };
        // The most rehearsed nodes go to working memory first.
        let mut by_weight: Vec<&StoredNode> = stored.iter().collect();
        by_weight.sort_by(|a, b| b.weight.cmp(&a.weight).then(a.id.cmp(&b.id)));
        let in_wm: HashSet<u64> = by_weight.iter().take(budget).map(|n| n.id).collect();
        for n in &stored {
            let data = if in_wm.contains(&n.id) {
                self.db.node_data(n.id)?.map(Arc::new)
            } else {
                None
            };
            if let Some(d) = &data {
                self.index.insert(n.id, d.bow.clone());
            }
            self.graph.poses.insert(n.id, n.pose);
            if self.cfg.mode == SlamMode::Localization {
                self.graph.fixed.insert(n.id);
            }
            self.nodes.insert(
                n.id,
                Node {
                    t_ns: n.t_ns,
                    weight: n.weight,
                    data,
                    from_map: true,
                    stored: true,
                },
            );
            self.next_id = self.next_id.max(n.id + 1);
        }
        if let Some(first) = stored.first() {
            self.graph.fixed.insert(first.id);
        }
        self.graph.edges = self.db.links()?;
        Ok(())
    }

    /// Counters.
    pub fn stats(&self) -> SlamStats {
        self.stats
    }

    /// The configuration.
    pub fn config(&self) -> &SlamConfig {
        &self.cfg
    }

    /// The camera.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.k
    }

    /// Whether a camera without odometry is gated by its own constant-velocity
    /// prediction in the frame after a tracked one (default `false`; on for the
    /// camera-only `vo` of [`crate::offline`], where no other sensor bounds a jump).
    /// Off where odometry is expected and only missing for a while (a filter still
    /// initializing): there the frames before it arrive are not gated at all. The same
    /// switch marks the camera alone for the local bundle adjustment
    /// (`tracking.local_ba_keyframes`), which otherwise needs
    /// `tracking.local_ba_with_odometry`.
    pub fn set_motion_gate(&mut self, on: bool) {
        self.motion_gate = on;
    }

    /// Whether the odometry given to [`Slam::process_frame`] is a prior that gates the
    /// visual solution (default `true`). Right for a filter whose odometry carries the
    /// IMU (`viwo`): its rotation does not drift in a turn. Not for wheel-only odometry
    /// (`vo+wheel`: the wheels slip in a turn in place, and a gate would hold the camera
    /// to the slip) nor for a filter that fuses the camera alone (`vo`: the guess is its
    /// own extrapolation of the SLAM's poses).
    pub fn set_prior_gate(&mut self, on: bool) {
        self.prior_gate = on;
    }

    /// Whether the camera rides a wheeled base (the fused odometry uses its wheels): an
    /// unset `tracking.planar` then holds the map to the floor. Takes effect at the
    /// first keyframe.
    pub fn set_wheeled_base(&mut self, wheels: bool) {
        self.planar = self.cfg.tracking.planar.unwrap_or(wheels);
    }

    /// Whether poses are held to a level floor (`tracking.planar`, resolved).
    pub fn planar(&self) -> bool {
        self.planar
    }

    /// `T_base_link_camera`.
    pub fn t_base_cam(&self) -> &Isometry3<f64> {
        &self.t_base_cam
    }

    /// `T_map_odom`.
    pub fn map_to_odom(&self) -> Isometry3<f64> {
        self.t_map_odom
    }

    /// Whether the filter is refusing the visual poses (it gated the last few in a row:
    /// its odometry, moved by `T_map_odom`, disagrees with the map). The next tracked
    /// frame then re-sets `T_map_odom` from its pose, as a loop closure does, so that the
    /// poses agree with the odometry again and the odometry needs no step (REP-105);
    /// otherwise the filter re-anchors and `odom_combined` steps. At most once per
    /// `REFUSAL_RESYNC_NS`: the filter's answer to the re-set poses comes a frame or
    /// two later.
    pub fn set_filter_refusing(&mut self, refusing: bool) {
        self.filter_refusing = refusing;
    }

    /// The pose graph.
    pub fn graph(&self) -> &PoseGraph {
        &self.graph
    }

    /// Keyframes in working memory / in total.
    pub fn memory_sizes(&self) -> (usize, usize) {
        let wm = self.nodes.values().filter(|n| n.data.is_some()).count();
        (wm, self.nodes.len())
    }

    /// Image time of a keyframe, ns.
    pub fn node_time(&self, id: u64) -> Option<i64> {
        self.nodes.get(&id).map(|n| n.t_ns)
    }

    /// The map database.
    pub fn db(&self) -> &MapDb {
        &self.db
    }

    fn now_ms(&self) -> Option<f64> {
        self.clock.as_ref().map(|c| c.now_ns() as f64 * 1e-6)
    }

    /// Processes one frame. `odom` is the fused odometry `T_odom_base` at the image
    /// time (the motion guess, and a prior that gates the camera if
    /// [`Slam::set_prior_gate`]); without it the last pose is the guess.
    pub fn process(
        &mut self,
        view: &RgbdView<'_>,
        odom: Option<&Isometry3<f64>>,
    ) -> Result<FrameResult, SlamError> {
        let guess = odom.map(|&pose| OdomGuess { pose, prior: true });
        self.process_guess(view, guess.as_ref())
    }

    /// [`Slam::process`] with the odometry's trust: a guess whose `prior` is false is
    /// the motion guess only, never a gate ([`OdomGuess::from_filter`]).
    pub fn process_guess(
        &mut self,
        view: &RgbdView<'_>,
        guess: Option<&OdomGuess>,
    ) -> Result<FrameResult, SlamError> {
        let odom = guess.map(|g| &g.pose);
        let gate_now = guess.is_some_and(|g| g.prior);
        let n = self.k.width as usize * self.k.height as usize;
        if view.rgb.len() < n * 3 || view.depth.len() < n {
            return Err(SlamError::Camera(format!(
                "frame has {} colour bytes and {} depth values, the {}×{} camera needs {} and {}",
                view.rgb.len(),
                view.depth.len(),
                self.k.width,
                self.k.height,
                n * 3,
                n
            )));
        }
        self.stats.frames += 1;
        self.tracked_on_old = false;
        let t0 = self.now_ms();
        if self.planar && self.floor.is_none() {
            // A loaded map: the floor under its first keyframe.
            let first = self
                .graph
                .fixed
                .iter()
                .min()
                .and_then(|id| self.graph.poses.get(id));
            if let Some(p) = first {
                self.set_floor(Floor::under(p, self.t_base_cam));
            }
        }
        let odom_cam = odom.map(|o| o * self.t_base_cam);
        let motion = self.camera_motion(view.t_ns, odom_cam.as_ref());
        self.tracker.extract(view, motion.as_ref());
        let t1 = self.now_ms();
        // Motion guess: the fused odometry at the image time, moved into the map by
        // `T_map_odom` (REP-105). The filter fuses the SLAM's poses in its own frame
        // (`T_map_odom⁻¹ · pose`), so a map jump (loop closure, relocalization) moves
        // `T_map_odom` and never the odometry, and this guess stays on the map. Chaining
        // the odometry's motion since the last frame onto the last SLAM pose instead
        // would count the filter's pull towards that pose a second time, and the loop
        // would run away.
        // Without odometry: the last pose moved on by the camera's last tracked motion
        // (constant velocity, as ORB-SLAM's motion model), or the last pose.
        let pred = match (odom_cam, self.last_pose) {
            (Some(b), _) => self.t_map_odom * b,
            (None, Some(p)) => match (self.velocity, self.last_frame) {
                (Some((d, dt)), Some((t_last, _, _))) if dt > 0 && view.t_ns > t_last => {
                    let s = ((view.t_ns - t_last) as f64 / dt as f64).min(5.0);
                    p * crate::geometry::interpolate(&Isometry3::identity(), &d, s)
                }
                _ => p,
            },
            (None, None) => self.t_base_cam,
        };
        let mut res = FrameResult {
            t_ns: view.t_ns,
            status: TrackingStatus::Lost,
            pose_map_camera: Some(pred),
            pose_map_base: Some(pred * self.t_base_cam.inverse()),
            covariance: Matrix6::identity(),
            map_to_odom: self.t_map_odom,
            jumped: false,
            keyframe: None,
            links: Vec::new(),
            timings: Timings::default(),
            inliers: 0,
        };
        if self.cfg.mode == SlamMode::Localization {
            self.localization_step(&mut res, pred, odom)?;
        } else {
            self.mapping_step(&mut res, view, pred, odom, gate_now)?;
        }
        let t3 = self.now_ms();
        if let (Some(a), Some(b), Some(c)) = (t0, t1, t3) {
            res.timings.extract_ms = b - a;
            res.timings.track_ms = (c - b - res.timings.backend_ms).max(0.0);
        }
        match res.status {
            TrackingStatus::Tracking => self.stats.tracked += 1,
            _ => self.stats.lost += 1,
        }
        if let Some(p) = res.pose_map_camera {
            res.pose_map_base = Some(p * self.t_base_cam.inverse());
            if let Some(o) = odom
                && res.status == TrackingStatus::Tracking
            {
                // Re-synchronised when the map jumped (loop closure, relocalization)
                // or the filter is far off the map (not anchored yet); small
                // differences are the filter's to correct with this pose.
                let meas = p * self.t_base_cam.inverse() * o.inverse();
                let d = self.t_map_odom.inverse() * meas;
                if self.tracked_on_old
                    && !res.jumped
                    && (d.translation.vector.norm() > MAP_ODOM_SNAP_M
                        || d.rotation.angle() > MAP_ODOM_SNAP_DEG.to_radians())
                {
                    res.jumped = true;
                    self.stats.revisit_snaps += 1;
                }
                if self.filter_refusing
                    && !res.jumped
                    && self
                        .last_refusal_resync_ns
                        .is_none_or(|t| view.t_ns - t >= REFUSAL_RESYNC_NS)
                {
                    res.jumped = true;
                    self.last_refusal_resync_ns = Some(view.t_ns);
                    self.stats.refusal_resyncs += 1;
                }
                if res.jumped
                    || d.translation.vector.norm() > MAP_ODOM_RESYNC_M
                    || d.rotation.angle() > MAP_ODOM_RESYNC_DEG.to_radians()
                {
                    self.t_map_odom = meas;
                }
            }
        }
        res.map_to_odom = self.t_map_odom;
        if let Some(p) = res.pose_map_camera {
            let tracked = res.status == TrackingStatus::Tracking;
            // The velocity spans from the last *tracked* frame, across a lost one in
            // between: kept from before the loss it is stale, its gate refuses the
            // next frame, and tracking alternates tracked / lost (measured on fr1_rpy at
            // every 2nd frame: half the frames lost in a row of 60). Too long a gap and
            // there is no velocity (nor gate) until two frames track again.
            if tracked && !res.jumped {
                self.velocity = match self.last_tracked_frame {
                    Some((t0, p0)) if view.t_ns > t0 && view.t_ns - t0 <= VELOCITY_MAX_GAP_NS => {
                        Some((p0.inverse() * p, view.t_ns - t0))
                    }
                    _ => None,
                };
            }
            if tracked {
                self.last_tracked_frame = Some((view.t_ns, p));
            }
            self.last_frame = Some((view.t_ns, p, tracked));
        }
        Ok(res)
    }

    /// Processes one frame and stores its cloud with the keyframe if one was made.
    pub fn process_frame(
        &mut self,
        view: &RgbdView<'_>,
        odom: Option<&Isometry3<f64>>,
    ) -> Result<FrameResult, SlamError> {
        let guess = odom.map(|&pose| OdomGuess { pose, prior: true });
        self.process_frame_guess(view, guess.as_ref())
    }

    /// [`Slam::process_frame`] with the odometry's trust ([`Slam::process_guess`]).
    pub fn process_frame_guess(
        &mut self,
        view: &RgbdView<'_>,
        guess: Option<&OdomGuess>,
    ) -> Result<FrameResult, SlamError> {
        let r = self.process_guess(view, guess)?;
        if let Some(id) = r.keyframe {
            self.set_cloud(id, view);
        }
        self.maybe_checkpoint(view.t_ns);
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::Keypoint;
    use nalgebra::{Translation3, UnitQuaternion};

    fn slam(cfg: SlamConfig) -> Slam {
        Slam::new(cfg, Intrinsics::d435_640x480(), Isometry3::identity(), None).unwrap()
    }

    fn at(x: f64, yaw_deg: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians()),
        )
    }

    fn data(n: usize) -> NodeData {
        NodeData {
            keypoints: vec![
                Keypoint {
                    x: 1.0,
                    y: 2.0,
                    score: 3.0
                };
                n
            ],
            descriptors: vec![[1, 2, 3, 4]; n],
            depth_m: vec![1.5; n],
            bow: (0..n as u32).map(|w| (w, 0.1)).collect(),
            cloud: (0..4 * n)
                .map(|i| CloudPoint {
                    p: [i as f32, 0.0, 1.0],
                    rgb: [1, 2, 3],
                })
                .collect(),
        }
    }

    /// A node at `pose` with its data in working memory.
    fn node(s: &mut Slam, id: u64, pose: Isometry3<f64>) {
        s.graph.poses.insert(id, pose);
        s.nodes.insert(
            id,
            Node {
                t_ns: id as i64,
                weight: 1,
                data: Some(Arc::new(data(50))),
                from_map: false,
                stored: false,
            },
        );
        s.next_id = s.next_id.max(id + 1);
    }

    fn edge(s: &mut Slam, from: u64, to: u64, kind: EdgeKind) {
        let t = s.graph.poses[&from].inverse() * s.graph.poses[&to];
        s.graph.edges.push(Edge {
            from,
            to,
            t,
            info: Matrix6::identity(),
            kind,
        });
    }

    #[test]
    fn a_redundant_keyframe_merges_into_the_old_one_and_keeps_the_graph_consistent() {
        let mut s = slam(SlamConfig::default());
        // An old lap: 0 → 1 → 2 → 3; then, laps later, keyframe 40 next to 2 (made from
        // 30, itself next to 1), with a loop edge to 3.
        for (id, x) in [(0, 0.0), (1, 0.25), (2, 0.5), (3, 0.75)] {
            node(&mut s, id, at(x, 0.0));
        }
        node(&mut s, 30, at(0.26, 1.0));
        node(&mut s, 40, at(0.52, 2.0));
        for (a, b) in [(0, 1), (1, 2), (2, 3), (1, 30)] {
            edge(&mut s, a, b, EdgeKind::Neighbor);
        }
        edge(&mut s, 30, 40, EdgeKind::Neighbor);
        edge(&mut s, 3, 40, EdgeKind::Loop);
        edge(&mut s, 2, 40, EdgeKind::Proximity);
        s.last_kf = Some(40);
        s.graph.fixed.insert(0);
        let d = SlamConfig::default().memory;
        // Too far from every node it is linked to: stays.
        assert_eq!(s.redundant_with(40, &[], 0.01, 10.0), None);
        // Not linked to 2 by tracking: still found through the proximity edge; 30 is in
        // the short-term memory of 40.
        assert_eq!(
            s.redundant_with(40, &[30], d.merge_distance_m, d.merge_angle_deg),
            Some(2)
        );
        let before: Vec<(u64, Isometry3<f64>)> = s
            .graph
            .poses
            .iter()
            .filter(|(id, _)| **id != 40)
            .map(|(id, p)| (*id, *p))
            .collect();
        s.merge_into(40, 2);
        assert!(!s.nodes.contains_key(&40) && !s.graph.poses.contains_key(&40));
        assert_eq!(s.last_kf, Some(2));
        assert_eq!(s.nodes[&2].weight, 3);
        assert_eq!(s.stats.keyframes_merged, 1);
        // No edge names the merged node, none joins a node to itself, each pair once.
        let mut pairs = std::collections::BTreeSet::new();
        for e in &s.graph.edges {
            assert!(e.from != 40 && e.to != 40 && e.from != e.to, "{e:?}");
            assert!(pairs.insert((e.from.min(e.to), e.from.max(e.to))), "{e:?}");
        }
        // 30 → 40 became 30 → 2, 3 → 40 became the existing pair 2–3 (dropped),
        // 2 → 40 a self-edge (dropped).
        assert_eq!(s.graph.edges.len(), 5);
        let e = s
            .graph
            .edges
            .iter()
            .find(|e| e.from == 30 && e.to == 2)
            .unwrap();
        // Every re-expressed edge agrees with the poses: an optimization starts at zero
        // error and nothing moves.
        for e in &s.graph.edges {
            let pred = s.graph.poses[&e.from].inverse() * s.graph.poses[&e.to];
            let r = pred.inverse() * e.t;
            assert!(r.translation.vector.norm() < 1e-9 && r.rotation.angle() < 1e-9);
        }
        assert!(e.kind == EdgeKind::Neighbor);
        let rep = s.graph.optimize_and_reject(&s.cfg.graph);
        assert!(rep.rejected.is_empty());
        for (id, p) in before {
            let q = s.graph.poses[&id];
            assert!(
                (q.translation.vector - p.translation.vector).norm() < 1e-6,
                "{id}"
            );
        }
    }

    #[test]
    fn the_in_memory_long_term_memory_forgets_its_least_rehearsed_keyframes_over_its_cap() {
        let mut cfg = SlamConfig::default();
        // 0.22 MiB a keyframe of 2000 points: ten are over the cap of 1 MiB.
        cfg.memory.max_ltm_mib = 1.0;
        let mut s = slam(cfg);
        for id in 0..10 {
            node(&mut s, id, at(id as f64, 0.0));
            s.nodes.get_mut(&id).unwrap().data = Some(Arc::new(data(2000)));
            s.nodes.get_mut(&id).unwrap().weight = if id == 2 { 100 } else { 1 };
        }
        let per = data(2000).to_bytes().len() as u64;
        assert_eq!(per, 12 + 2000 * (16 + 32 + 8) + 8000 * 15);
        for id in 0..10 {
            s.transfer_to_ltm(id).unwrap();
        }
        assert_eq!(s.db.data_bytes().unwrap(), 10 * per);
        s.forget_over_cap().unwrap();
        let cap = 1024 * 1024;
        let after = s.db.data_bytes().unwrap();
        assert!(after <= cap / 10 * 9, "{after}");
        // The oldest of the least rehearsed go first; the rehearsed one stays whole.
        assert!(s.forgotten.contains(&0) && s.forgotten.contains(&1));
        assert!(!s.forgotten.contains(&2) && !s.forgotten.contains(&9));
        assert_eq!(s.stats.forgotten, s.forgotten.len() as u64);
        // A forgotten keyframe keeps a quarter of its cloud and its pose, and is never
        // brought back to working memory.
        let d = s.db.node_data(0).unwrap().unwrap();
        assert!(d.keypoints.is_empty() && d.bow.is_empty());
        assert_eq!(d.cloud.len(), 2000);
        assert!(!s.load_node(0).unwrap());
        assert!(s.load_node(2).unwrap());
        assert!(s.graph.poses.contains_key(&0));
        // With a map file the long-term memory is on disk: no cap.
        let dir = std::env::temp_dir().join(format!("viwo-slam-ltm-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut cfg = SlamConfig::default();
        cfg.memory.max_ltm_mib = 1.0;
        cfg.map_db = Some(dir.join("map.db"));
        let mut s = slam(cfg);
        for id in 0..5 {
            node(&mut s, id, at(id as f64, 0.0));
            s.nodes.get_mut(&id).unwrap().data = Some(Arc::new(data(2000)));
            s.transfer_to_ltm(id).unwrap();
        }
        s.forget_over_cap().unwrap();
        assert!(s.forgotten.is_empty());
        drop(s);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn mapping_into_a_file_checkpoints_every_checkpoint_s_in_one_save_and_deletes_merged_nodes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.db");
        let cfg = SlamConfig {
            map_db: Some(path.clone()),
            checkpoint_s: 10.0,
            ..SlamConfig::default()
        };
        let mut s = slam(cfg);
        let stored = |p: &std::path::Path| MapDb::open_read_only(p).unwrap().nodes().unwrap();
        for (id, x) in [(1, 0.0), (2, 0.25), (3, 0.5)] {
            node(&mut s, id, at(x, 0.0));
        }
        edge(&mut s, 1, 2, EdgeKind::Neighbor);
        edge(&mut s, 2, 3, EdgeKind::Neighbor);
        s.graph.fixed.insert(1);
        // Image time 100 s starts the clock; 9.9 s later nothing is written yet.
        s.maybe_checkpoint(100_000_000_000);
        s.maybe_checkpoint(109_900_000_000);
        assert!(stored(&path).is_empty());
        assert_eq!(s.stats().checkpoints, 0);
        // At 10 s: the whole map, nodes with their data and links, in one save.
        s.maybe_checkpoint(110_000_000_000);
        assert_eq!(s.stats().checkpoints, 1);
        let db = MapDb::open_read_only(&path).unwrap();
        assert_eq!(db.nodes().unwrap().len(), 3);
        assert_eq!(db.links().unwrap().len(), 2);
        assert!(db.node_data(2).unwrap().is_some());
        drop(db);
        assert!(s.nodes.values().all(|n| n.stored));
        // A node merged away after it was stored is deleted by the next save; moved
        // poses are written; the data of stored nodes is not written again.
        node(&mut s, 4, at(0.26, 0.0));
        edge(&mut s, 3, 4, EdgeKind::Neighbor);
        s.merge_into(4, 2);
        s.graph.poses.insert(3, at(0.55, 0.0));
        s.maybe_checkpoint(115_000_000_000);
        assert_eq!(stored(&path).len(), 3, "node 4 not stored yet");
        s.maybe_checkpoint(120_000_000_000);
        assert_eq!(s.stats().checkpoints, 2);
        let nodes = stored(&path);
        assert_eq!(nodes.iter().map(|n| n.id).collect::<Vec<_>>(), [1, 2, 3]);
        assert!((nodes[2].pose.translation.x - 0.55).abs() < 1e-12);
        // Merged before its first save: never written, nothing to delete.
        assert!(s.unsaved_removals.is_empty());
        node(&mut s, 5, at(0.51, 0.0));
        edge(&mut s, 3, 5, EdgeKind::Neighbor);
        s.maybe_checkpoint(130_000_000_000);
        s.merge_into(5, 3);
        assert_eq!(s.unsaved_removals, [5]);
        s.save().unwrap();
        assert_eq!(stored(&path).len(), 3);
        let links = MapDb::open_read_only(&path).unwrap().links().unwrap();
        assert!(links.iter().all(|l| l.from != 5 && l.to != 5), "{links:?}");
    }

    #[test]
    fn a_failed_checkpoint_is_counted_and_retried_and_mapping_goes_on() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.db");
        let cfg = SlamConfig {
            map_db: Some(path.clone()),
            checkpoint_s: 1.0,
            ..SlamConfig::default()
        };
        let mut s = slam(cfg);
        node(&mut s, 1, at(0.0, 0.0));
        s.maybe_checkpoint(0);
        // Another connection holds the write lock: the save fails (busy), is counted,
        // and the next checkpoint succeeds once the lock is gone.
        let other = rusqlite::Connection::open(&path).unwrap();
        other.execute_batch("BEGIN IMMEDIATE;").unwrap();
        s.maybe_checkpoint(1_000_000_000);
        assert_eq!(s.stats().checkpoint_errors, 1);
        assert!(s.checkpoint_error().is_some_and(|e| e.contains("map.db")));
        other.execute_batch("COMMIT;").unwrap();
        s.maybe_checkpoint(2_000_000_000);
        assert_eq!((s.stats().checkpoints, s.stats().checkpoint_errors), (1, 1));
        assert_eq!(s.checkpoint_error(), None);
    }
}
