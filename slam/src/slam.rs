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
use crate::error::SlamError;
use crate::features::hamming;
use crate::frontend::{CameraMotion, Correspondence, Gate, Lcg, MapPoint, Tracker, solve_pose};
use crate::geometry::{Floor, angle};
use crate::graph::{Edge, EdgeKind, PoseGraph};
use crate::loop_closure::{BayesFilter, InvertedIndex, bow_vector};
use crate::map::{self, OccupancyGrid};
use crate::vocabulary::Vocabulary;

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

    fn mapping_step(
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
                if let Some(p) = self.last_pose {
                    self.keep_dense_ref(view, p, odom.is_some());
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
    fn local_adjustment(&mut self) {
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
    fn keep_dense_ref(&mut self, view: &RgbdView<'_>, pose: Isometry3<f64>, odom: bool) {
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

    /// Holds tracking and the graph to `floor` from now on.
    fn set_floor(&mut self, floor: Floor) {
        self.floor = Some(floor);
        self.tracker.set_floor(Some(floor));
        self.graph.floor = Some(floor);
    }

    /// The camera's motion at image time `t_ns`: over the last frame interval of the
    /// odometry `odom_cam` (`T_odom_camera`) if there is one, else the tracked velocity.
    fn camera_motion(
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
    fn on_floor(&self, pose: &Isometry3<f64>) -> Isometry3<f64> {
        match (&self.floor, self.planar) {
            (Some(f), true) => f.level(pose),
            _ => *pose,
        }
    }

    /// Dense alignment of the current frame to the reference from `pred`.
    fn dense_align(&mut self, view: &RgbdView<'_>, pred: &Isometry3<f64>) -> Option<DenseResult> {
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
    fn recover_pose(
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

    fn min_covariance(&self) -> Matrix6<f64> {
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

    /// Makes a keyframe of the current frame.
    fn add_keyframe(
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
    fn redundant_with(&self, id: u64, linked: &[u64], max_m: f64, max_deg: f64) -> Option<u64> {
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
    fn merge_into(&mut self, k: u64, j: u64) {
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
    fn set_cloud(&mut self, id: u64, view: &RgbdView<'_>) {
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

    /// The local map: points of the newest keyframes (mapping) or of the map's keyframes
    /// nearest to the pose (localization), at their graph poses.
    fn rebuild_local_map(&mut self, around: &Isometry3<f64>) {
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

    /// Geometric verification: the current frame against node `cand` (its keypoints
    /// with depth are the 3-D reference). Returns `T_cand_current` and its information.
    fn verify(
        &mut self,
        cand: u64,
        guess: Option<&Isometry3<f64>>,
    ) -> Option<(Isometry3<f64>, Matrix6<f64>, usize)> {
        let min_in = self.cfg.loop_closure.min_inliers;
        self.match_node(cand, guess, 64, 0.8, min_in)
    }

    /// [`Slam::verify`] with the match thresholds given: the largest Hamming distance,
    /// the best/second-best ratio and the inliers needed.
    fn match_node(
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
    fn path_length(&self, a: u64, b: u64) -> f64 {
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
    fn detect_links(&mut self, id: u64, res: &mut FrameResult) -> Result<(), SlamError> {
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
    fn add_link(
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

    /// Loads a node's data from long-term memory into working memory.
    fn load_node(&mut self, id: u64) -> Result<bool, SlamError> {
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
    fn retrieve_neighbors(&mut self, id: u64) -> Result<(), SlamError> {
        let depth = self.cfg.memory.retrieval_depth as u64;
        for nid in id.saturating_sub(depth)..=id + depth {
            self.load_node(nid)?;
        }
        Ok(())
    }

    /// Moves nodes to long-term memory when working memory is over its size or time
    /// budget.
    fn manage_memory(&mut self, newest: u64) -> Result<(), SlamError> {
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
    fn forget_over_cap(&mut self) -> Result<(), SlamError> {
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

    fn transfer_to_ltm(&mut self, id: u64) -> Result<(), SlamError> {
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

    fn localization_step(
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
    fn maybe_checkpoint(&mut self, t_ns: i64) {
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
            match &n.data {
                Some(d) => out.push((*pose, d.cloud.clone())),
                None => {
                    if let Some(d) = self.db.node_data(*id)? {
                        out.push((*pose, d.cloud));
                    }
                }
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
