//! The RGB-D front end: features with depth, guided matching against a local map of the
//! recent keyframes' 3-D points, and robust pose estimation (RANSAC + PnP refinement).
//!
//! Pose estimation ([`solve_pose`]) is used for frame-to-map tracking and for the
//! geometric verification of loop closures alike:
//!
//! * hypotheses: the motion guess (the fused odometry's prediction) and RANSAC samples of
//!   three matches, each aligned in 3-D (the current keypoints back-projected with their
//!   depth; Horn's closed form);
//! * scoring and refinement: reprojection error (PnP) plus, where the keypoint has depth,
//!   a disparity residual (ORB-SLAM2's RGB-D "virtual stereo" term), Gauss–Newton with a
//!   Huber kernel, inliers re-selected by χ²;
//! * covariance: the inverse Gauss–Newton Hessian, scaled by the residual variance and
//!   inflated (frame-to-map errors are not white; see [`TrackerConfig::covariance_scale`]).

use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::camera::{Intrinsics, RgbdView};
use crate::features::{Descriptor, Extractor, FeatureConfig, Keypoint, hamming};
use crate::geometry::{Floor, exp_decoupled, rigid_align, skew};

/// Tracking settings (`[slam.tracking]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Depth used for 3-D points, m: nearest (default 0.25).
    pub min_depth_m: f64,
    /// Farthest depth used for 3-D points, m (default 8.0; the D435's error grows as z², but far points constrain rotation, and the disparity residual weighs their depth by 1/z²).
    pub max_depth_m: f64,
    /// Search radius around a map point's predicted pixel, px (default 14).
    pub search_radius_px: f64,
    /// Search radius when the last frame was lost or the guess is poor, px (default 60).
    pub wide_search_radius_px: f64,
    /// Largest Hamming distance of a match (of 256 bits; default 70).
    pub max_hamming: u32,
    /// Best / second-best distance ratio (default 0.85).
    pub ratio: f64,
    /// Inliers needed to call a frame tracked (default 25).
    pub min_inliers: usize,
    /// Inliers needed on the floor (`planar`: 3 degrees of freedom) while the filter's
    /// odometry gates the pose; at most `min_inliers` (default 25, the same). 12 tracks
    /// more of the frames that face a bare wall but was measured worse on the rendered
    /// corridor (see the crate README).
    pub min_inliers_on_floor: usize,
    /// RANSAC iterations (default 60).
    pub ransac_iterations: usize,
    /// Reprojection noise σ, px (default 1.0).
    pub pixel_sigma: f64,
    /// The pose covariance is the Gauss–Newton one times this (default 20): frame-to-map
    /// errors are correlated from frame to frame, which a per-frame Hessian ignores, so
    /// the filter taking each pose as independent would follow the map's slow drift.
    /// Measured on the synthetic runs (viwo mode, APE of the SLAM pose): 9 → S-path
    /// 0.017 / loop room 0.024 / corridor 0.365 m; 20 → 0.011 / 0.021 / 0.118;
    /// 36 → 0.011 / 0.039 / 0.228.
    pub covariance_scale: f64,
    /// Smallest position σ reported, m (default 0.004).
    pub min_position_sigma_m: f64,
    /// Smallest rotation σ reported, deg (default 0.15).
    pub min_rotation_sigma_deg: f64,
    /// Keyframes whose points make the local map (default 6).
    pub local_map_keyframes: usize,
    /// Older keyframes near the pose (within 2 m and 50°) added to the local map while
    /// mapping (default 2): the views the camera returns to anchor it.
    pub local_map_near_keyframes: usize,
    /// Keyframes adjusted together each time one is made (local bundle adjustment over
    /// the newest ones, the points anchored in the keyframe that saw them first; the
    /// older keyframes they were tracked on are held fixed). 0 = off; 1 adjusts the new
    /// keyframe alone. Default 10.
    pub local_ba_keyframes: usize,
    /// Whether the local bundle adjustment also runs when the filter's odometry guides
    /// tracking (default false: with it, it was measured worse on the robot's random
    /// paths; see the crate README).
    pub local_ba_with_odometry: bool,
    /// A ground robot on a level floor (RTAB-Map's `Reg/Force3DoF`): `T_map_base` keeps
    /// x, y and yaw on the floor under the first keyframe's base, level. Tracking solves
    /// for those 3 degrees of freedom, and the pose graph holds every keyframe to the
    /// floor ([`crate::graph::GraphConfig::floor_sigma_m`]). Unset: on for a wheeled
    /// base, i.e. when the fused odometry uses the wheels ([`crate::Slam::set_wheeled_base`]:
    /// the daemon, `viwo eval slam --mode viwo|vo+wheel`), off for a camera alone.
    pub planar: Option<bool>,
    /// New keyframe after this much translation, m (default 0.25).
    pub keyframe_distance_m: f64,
    /// New keyframe after this much rotation, deg (default 12).
    pub keyframe_angle_deg: f64,
    /// New keyframe when the inliers drop below this fraction of the keyframe's first
    /// frame's (default 0.55).
    pub keyframe_inlier_ratio: f64,
    /// On a revisit (tracked mostly on an older keyframe), move the local map along the
    /// old keyframes (rebuilt around the pose) before making a new one, so the keyframes
    /// grow with the area explored rather than with the laps (default true). Only with
    /// the filter's odometry guiding tracking: for the camera alone (TUM fr1_rpy at every
    /// 2nd frame) it was measured worse.
    pub reuse_keyframes: bool,
    /// Largest disagreement between the tracked pose and the odometry's prediction one
    /// frame after a tracked frame, m (default 0.05). The fused odometry is accurate to
    /// millimetres over a frame; a PnP pose far from it has locked onto something that
    /// moved (pedestrians) or onto repeated texture, and must not reach the filter.
    pub prior_gate_m: f64,
    /// The same for the rotation, deg (default 2).
    pub prior_gate_deg: f64,
    /// Rolling-shutter readout of the colour image, first row to last, s: each keypoint
    /// is moved to where it would be at the image time (the middle row's) with the
    /// camera's motion over the last frame interval (the fused odometry's, or the
    /// tracked one without it). The D435's colour sensor has a rolling shutter (its depth
    /// a global one). Unset: the camera's own where it is known (the simulator's, a
    /// dataset's `[camera] readout_s`), else 0 (off).
    pub readout_s: Option<f64>,
    /// The gate widens by this fraction of the distance and angle the odometry moved
    /// since the last tracked frame (its drift while lost; default 0.05), up to 0.5 m / 5°.
    pub prior_gate_growth: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            min_depth_m: 0.25,
            max_depth_m: 8.0,
            search_radius_px: 14.0,
            wide_search_radius_px: 60.0,
            max_hamming: 70,
            ratio: 0.85,
            min_inliers: 25,
            min_inliers_on_floor: 25,
            ransac_iterations: 60,
            pixel_sigma: 1.0,
            covariance_scale: 20.0,
            min_position_sigma_m: 0.004,
            min_rotation_sigma_deg: 0.15,
            local_map_keyframes: 6,
            local_map_near_keyframes: 2,
            local_ba_keyframes: 10,
            local_ba_with_odometry: false,
            planar: None,
            keyframe_distance_m: 0.25,
            keyframe_angle_deg: 12.0,
            keyframe_inlier_ratio: 0.55,
            reuse_keyframes: true,
            prior_gate_m: 0.05,
            prior_gate_deg: 2.0,
            readout_s: None,
            prior_gate_growth: 0.05,
        }
    }
}

/// The features of one frame with their depth.
#[derive(Debug, Clone, Default)]
pub struct FrameFeatures {
    /// Keypoints.
    pub keypoints: Vec<Keypoint>,
    /// Descriptors, one per keypoint.
    pub descriptors: Vec<Descriptor>,
    /// Depth of each keypoint, m (0 = none or unreliable).
    pub depth_m: Vec<f32>,
}

impl FrameFeatures {
    /// The camera-frame point of keypoint `i`, if it has depth.
    pub fn point(&self, k: &Intrinsics, i: usize) -> Option<Vector3<f64>> {
        let z = f64::from(self.depth_m[i]);
        (z > 0.0).then(|| {
            let kp = self.keypoints[i];
            k.unproject(f64::from(kp.x), f64::from(kp.y), z)
        })
    }

    /// Keypoints with depth.
    pub fn with_depth(&self) -> usize {
        self.depth_m.iter().filter(|&&z| z > 0.0).count()
    }
}

/// A 3-D point of the local map.
#[derive(Debug, Clone, Copy)]
pub struct MapPoint {
    /// Position in the map frame, m.
    pub p: Vector3<f64>,
    /// Descriptor.
    pub desc: Descriptor,
    /// The keyframe it comes from.
    pub node: u64,
    /// Its keypoint's index in that keyframe.
    pub idx: u32,
}

/// One 2-D–3-D correspondence for [`solve_pose`].
#[derive(Debug, Clone, Copy)]
pub struct Correspondence {
    /// The point in the reference frame, m.
    pub p_ref: Vector3<f64>,
    /// Its keypoint in the current image, px.
    pub uv: [f64; 2],
    /// The keypoint's measured depth, m (0 = none).
    pub z: f64,
}

/// The camera's motion while a frame is read out, in its own axes: `T_cam(t)⁻¹ ·
/// T_cam(t + dt) ≈ (exp(ω·dt), v·dt)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraMotion {
    /// Angular velocity, rad/s.
    pub omega: Vector3<f64>,
    /// Linear velocity, m/s.
    pub v: Vector3<f64>,
}

impl CameraMotion {
    /// The mean motion from `T_map_camera` `a` to `b`, `dt_s` apart.
    pub fn between(a: &Isometry3<f64>, b: &Isometry3<f64>, dt_s: f64) -> Option<CameraMotion> {
        if !(dt_s > 1e-4 && dt_s.is_finite()) {
            return None;
        }
        let d = a.inverse() * b;
        Some(CameraMotion {
            omega: d.rotation.scaled_axis() / dt_s,
            v: d.translation.vector / dt_s,
        })
    }

    /// Where the point `p` seen `dt_s` after the image time was at the image time
    /// (camera frame): `exp(ω·dt)·p + v·dt`.
    pub fn back(&self, p: &Vector3<f64>, dt_s: f64) -> Vector3<f64> {
        UnitQuaternion::from_scaled_axis(self.omega * dt_s) * p + self.v * dt_s
    }
}

/// A robust pose estimate.
#[derive(Debug, Clone)]
pub struct PoseEstimate {
    /// `T_current_reference`.
    pub t_cur_ref: Isometry3<f64>,
    /// Covariance of the left perturbation `[ρ, φ]` of `t_cur_ref`.
    pub cov: Matrix6<f64>,
    /// Inlier flags, one per correspondence.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub n_inliers: usize,
    /// RMS reprojection error of the inliers, px.
    pub rms_px: f64,
}

/// Virtual stereo baseline × focal of the disparity residual, px·m (ORB-SLAM2 uses the
/// sensor's; the value only sets the scale of the depth residual).
pub(crate) const BF: f64 = 0.05 * 615.0;
/// χ² gates: 2 dof (pixel only) and 3 dof (pixel + disparity), 95 %.
pub(crate) const CHI2_2: f64 = 5.991;
pub(crate) const CHI2_3: f64 = 7.815;

fn residual(
    k: &Intrinsics,
    t: &Isometry3<f64>,
    c: &Correspondence,
    sigma: f64,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let pc = (t * Point3::from(c.p_ref)).coords;
    point_residual(k, &pc, c.uv, c.z, sigma).map(|r| (r, pc))
}

/// The (pixel, disparity) residual whitened by `sigma` of the camera-frame point `pc`
/// against keypoint `uv` of measured depth `z` (0 = none: no disparity term); `None`
/// behind the camera or off the image model. The local bundle adjustment uses the same.
pub(crate) fn point_residual(
    k: &Intrinsics,
    pc: &Vector3<f64>,
    uv: [f64; 2],
    z: f64,
    sigma: f64,
) -> Option<Vector3<f64>> {
    if pc.z < 0.05 {
        return None;
    }
    let (u, v) = k.project(pc)?;
    let rd = if z > 0.0 {
        (BF / pc.z - BF / z) / sigma
    } else {
        0.0
    };
    Some(Vector3::new((u - uv[0]) / sigma, (v - uv[1]) / sigma, rd))
}

/// d(u, v, disparity)/d(p_c) of [`point_residual`], whitened by `sigma`.
pub(crate) fn projection_jacobian(k: &Intrinsics, pc: &Vector3<f64>, sigma: f64) -> Matrix3<f64> {
    let iz = 1.0 / pc.z;
    let iz2 = iz * iz;
    Matrix3::new(
        k.fx * iz,
        0.0,
        -k.fx * pc.x * iz2,
        0.0,
        k.fy * iz,
        -k.fy * pc.y * iz2,
        0.0,
        0.0,
        -BF * iz2,
    ) / sigma
}

/// Huber weight of a residual of squared norm `e` at threshold `huber` (on the norm).
pub(crate) fn huber_weight(e: f64, huber: f64) -> f64 {
    if e.sqrt() <= huber {
        1.0
    } else {
        huber / e.sqrt()
    }
}

/// Squared norm of a whitened residual and its 95 % gate: pixel only without depth.
pub(crate) fn chi2(r: &Vector3<f64>, has_depth: bool) -> (f64, f64) {
    let e = r.x * r.x + r.y * r.y + if has_depth { r.z * r.z } else { 0.0 };
    (e, if has_depth { CHI2_3 } else { CHI2_2 })
}

fn count_inliers(k: &Intrinsics, t: &Isometry3<f64>, corr: &[Correspondence], sigma: f64) -> usize {
    corr.iter()
        .filter(|c| {
            residual(k, t, c, sigma).is_some_and(|(r, _)| {
                let (e, g) = chi2(&r, c.z > 0.0);
                e < g
            })
        })
        .count()
}

/// A small deterministic generator for RANSAC (reproducible runs).
#[derive(Debug, Clone)]
pub struct Lcg(u64);

impl Lcg {
    /// Seeded generator.
    pub fn new(seed: u64) -> Lcg {
        Lcg(seed ^ 0x2545_F491_4F6C_DD1D)
    }
    /// Next index below `n` (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 33) as usize) % n.max(1)
    }
}

/// Robust pose of the current camera relative to a reference frame from 2-D–3-D
/// correspondences (module documentation). `None` if fewer than `min_inliers` survive.
pub fn solve_pose(
    k: &Intrinsics,
    corr: &[Correspondence],
    guess: Option<&Isometry3<f64>>,
    cfg: &TrackerConfig,
    min_inliers: usize,
    rng: &mut Lcg,
) -> Option<PoseEstimate> {
    solve_pose_from(k, corr, guess, cfg, min_inliers, rng, true, None)
}

/// [`solve_pose`], with RANSAC (`ransac`) or from the guess's inliers only; on `floor`
/// (the reference is the map, the pose `T_camera_map`) with 3 degrees of freedom: the
/// base's x, y and yaw, each hypothesis put on the floor and the refinement a planar
/// step of the base, so the pose fits its inliers on the floor rather than being
/// projected there after a 6-dof fit.
#[allow(clippy::too_many_arguments)]
fn solve_pose_from(
    k: &Intrinsics,
    corr: &[Correspondence],
    guess: Option<&Isometry3<f64>>,
    cfg: &TrackerConfig,
    min_inliers: usize,
    rng: &mut Lcg,
    ransac: bool,
    floor: Option<&Floor>,
) -> Option<PoseEstimate> {
    if corr.len() < min_inliers.max(4) {
        return None;
    }
    let sigma = cfg.pixel_sigma.max(0.1);
    let on_floor = |t_cw: &Isometry3<f64>| match floor {
        Some(f) => f.level(&t_cw.inverse()).inverse(),
        None => *t_cw,
    };
    let mut best: Option<(usize, Isometry3<f64>)> = guess.map(|g| {
        let g = on_floor(g);
        (count_inliers(k, &g, corr, sigma), g)
    });
    let with_depth: Vec<usize> = (0..corr.len()).filter(|&i| corr[i].z > 0.0).collect();
    // Skip RANSAC when the guess already explains nearly everything.
    let good_guess = best
        .as_ref()
        .is_some_and(|(n, _)| *n as f64 >= 0.8 * corr.len() as f64);
    if ransac && with_depth.len() >= 3 && !good_guess {
        let mut iters = cfg.ransac_iterations;
        let mut it = 0;
        while it < iters {
            it += 1;
            let i0 = with_depth[rng.below(with_depth.len())];
            let i1 = with_depth[rng.below(with_depth.len())];
            let i2 = with_depth[rng.below(with_depth.len())];
            if i0 == i1 || i1 == i2 || i0 == i2 {
                continue;
            }
            let a: Vec<Vector3<f64>> = [i0, i1, i2].iter().map(|&i| corr[i].p_ref).collect();
            let b: Vec<Vector3<f64>> = [i0, i1, i2]
                .iter()
                .map(|&i| k.unproject(corr[i].uv[0], corr[i].uv[1], corr[i].z))
                .collect();
            let Some(t) = rigid_align(&a, &b) else {
                continue;
            };
            let t = on_floor(&t);
            let n = count_inliers(k, &t, corr, sigma);
            if best.as_ref().is_none_or(|(m, _)| n > *m) {
                best = Some((n, t));
                // Adaptive stop: 99 % confidence of an all-inlier sample.
                let w = n as f64 / corr.len() as f64;
                let p_good = w * w * w;
                if p_good > 1e-6 {
                    let need = ((1.0f64 - 0.99).ln() / (1.0 - p_good).max(1e-9).ln()).ceil();
                    iters = iters.min(need.max(8.0) as usize);
                }
            }
        }
    }
    let (n0, mut t) = best?;
    if n0 < min_inliers.min(corr.len()).max(3) {
        return None;
    }
    let mut inl = vec![false; corr.len()];
    let huber = CHI2_2.sqrt();
    let mut h = Matrix6::<f64>::zeros();
    let mut sum_e = 0.0;
    let mut n_in = 0usize;
    for iter in 0..10 {
        // Inliers are (re)selected on the first iterations, then frozen for convergence.
        if iter < 6 {
            for (i, c) in corr.iter().enumerate() {
                inl[i] = residual(k, &t, c, sigma).is_some_and(|(r, _)| {
                    let (e, g) = chi2(&r, c.z > 0.0);
                    e < g * if iter == 0 { 4.0 } else { 1.0 }
                });
            }
        }
        h.fill(0.0);
        let mut g = Vector6::<f64>::zeros();
        sum_e = 0.0;
        n_in = 0;
        for (i, c) in corr.iter().enumerate() {
            if !inl[i] {
                continue;
            }
            let Some((r, pc)) = residual(k, &t, c, sigma) else {
                continue;
            };
            let (e, _) = chi2(&r, c.z > 0.0);
            sum_e += e;
            n_in += 1;
            let w = huber_weight(e, huber);
            let dp = projection_jacobian(k, &pc, sigma);
            // d(p_c)/d[ρ, φ] for the left perturbation exp(δ)·T.
            let mut dpx = nalgebra::Matrix3x6::<f64>::zeros();
            dpx.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&nalgebra::Matrix3::identity());
            dpx.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-skew(&pc)));
            let mut j = dp * dpx;
            let mut rr = r;
            if c.z <= 0.0 {
                j.row_mut(2).fill(0.0);
                rr.z = 0.0;
            }
            h += w * j.transpose() * j;
            g += w * j.transpose() * rr;
        }
        if n_in < 6 {
            return None;
        }
        let step = match floor {
            None => {
                let ch = (h + Matrix6::identity() * 1e-9).cholesky()?;
                let dx = -ch.solve(&g);
                t = exp_decoupled(&dx) * t;
                dx.norm()
            }
            Some(f) => {
                let b = f.jacobian();
                let ch = (b.transpose() * h * b + Matrix3::identity() * 1e-9).cholesky()?;
                let dx = -ch.solve(&(b.transpose() * g));
                let base = f.base(&t.inverse());
                t = (base * Floor::step(&dx) * f.t_base_cam).inverse();
                dx.norm()
            }
        };
        if step < 1e-7 {
            break;
        }
    }
    let n_inliers = inl.iter().filter(|&&b| b).count();
    if n_inliers < min_inliers {
        return None;
    }
    let free = if floor.is_some() { 3.0 } else { 6.0 };
    let dof = (n_in as f64 * 2.0 - free).max(1.0);
    let s2 = (sum_e / dof).max(1.0);
    let cov = match floor {
        None => (h + Matrix6::identity() * 1e-9).try_inverse()? * s2,
        // Rank 3: no uncertainty off the floor (the output covariance floors it).
        Some(f) => {
            let b = f.jacobian();
            let c3 = (b.transpose() * h * b + Matrix3::identity() * 1e-9).try_inverse()? * s2;
            b * c3 * b.transpose()
        }
    };
    Some(PoseEstimate {
        t_cur_ref: t,
        cov,
        inliers: inl,
        n_inliers,
        rms_px: (sum_e / n_in.max(1) as f64).sqrt() * sigma,
    })
}

/// Result of tracking one frame against the local map.
#[derive(Debug, Clone)]
pub struct TrackResult {
    /// `T_map_camera`.
    pub pose: Isometry3<f64>,
    /// Covariance of [position (map axes), rotation (camera axes, right perturbation)],
    /// the convention of the fusion filter's visual update.
    pub covariance: Matrix6<f64>,
    /// Matches found.
    pub matches: usize,
    /// Inliers of the pose.
    pub inliers: usize,
    /// Inliers per local-map keyframe `(node, count)`.
    pub inliers_per_node: Vec<(u64, usize)>,
    /// The inliers: `(node, keypoint index in the node, keypoint index in this frame)`,
    /// what a keyframe made of this frame keeps for the local bundle adjustment.
    pub observations: Vec<(u64, u32, u32)>,
}

/// Frame-to-map tracker: owns the extractor, the current frame's features and the
/// local map.
#[derive(Debug)]
pub struct Tracker {
    cfg: TrackerConfig,
    k: Intrinsics,
    extractor: Extractor,
    frame: FrameFeatures,
    local: Vec<MapPoint>,
    cells: Vec<u32>,
    cell_start: Vec<u32>,
    corr: Vec<Correspondence>,
    corr_mp: Vec<u32>,
    /// The current frame's keypoint of each correspondence.
    corr_kp: Vec<u32>,
    best: Vec<(u32, u32)>,
    rng: Lcg,
    gate: Option<Gate>,
    /// The floor tracked poses stay on (`planar`), once the map has one.
    floor: Option<Floor>,
    /// Ideal pinhole pixel of every image pixel (`None` for a rectified camera).
    undistort: Option<Vec<[f32; 2]>>,
}

/// A prior on the tracked pose: solutions farther than `max_m` / `max_rad` from
/// `centre` (`T_map_camera`) are refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    /// Where the odometry says the camera is.
    pub centre: Isometry3<f64>,
    /// Translation bound, m.
    pub max_m: f64,
    /// Rotation bound, rad.
    pub max_rad: f64,
}

impl Gate {
    /// Whether `T_map_camera` `pose` lies within the bounds.
    pub fn holds(&self, pose: &Isometry3<f64>) -> bool {
        let d = self.centre.inverse() * pose;
        d.translation.vector.norm() <= self.max_m && d.rotation.angle() <= self.max_rad
    }
}

const GRID: usize = 16;

impl Tracker {
    /// A tracker for camera `k`.
    pub fn new(cfg: TrackerConfig, features: FeatureConfig, k: Intrinsics) -> Tracker {
        let (w, h) = (k.width as usize, k.height as usize);
        Tracker {
            cfg,
            k,
            extractor: Extractor::new(features, w, h),
            frame: FrameFeatures::default(),
            local: Vec::new(),
            cells: Vec::new(),
            cell_start: Vec::new(),
            corr: Vec::new(),
            corr_mp: Vec::new(),
            corr_kp: Vec::new(),
            best: Vec::new(),
            rng: Lcg::new(7),
            gate: None,
            floor: None,
            undistort: k.undistortion_map(),
        }
    }

    /// Tracks with 3 degrees of freedom on `floor` from now on (`None`: 6).
    pub fn set_floor(&mut self, floor: Option<Floor>) {
        self.floor = floor;
    }

    /// The settings.
    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    /// The camera.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.k
    }

    /// The current frame's features.
    pub fn frame(&self) -> &FrameFeatures {
        &self.frame
    }

    /// Grey image of the current frame.
    pub fn gray(&self) -> &[u8] {
        self.extractor.gray()
    }

    /// Ideal pinhole pixel of every image pixel, row-major (`None` without distortion).
    pub fn undistortion_map(&self) -> Option<&[[f32; 2]]> {
        self.undistort.as_deref()
    }

    /// The local map.
    pub fn local_map(&self) -> &[MapPoint] {
        &self.local
    }

    /// Replaces the local map.
    pub fn set_local_map(&mut self, points: impl IntoIterator<Item = MapPoint>) {
        self.local.clear();
        self.local.extend(points);
    }

    /// Extracts the features of a frame and their depth; with the camera's `motion` and
    /// a rolling-shutter readout, each keypoint is moved to the image time.
    pub fn extract(&mut self, view: &RgbdView<'_>, motion: Option<&CameraMotion>) {
        let f = &mut self.frame;
        self.extractor
            .extract(view.rgb, &mut f.keypoints, &mut f.descriptors);
        f.depth_m.clear();
        let w = self.k.width as usize;
        let h = self.k.height as usize;
        let scale = self.k.depth_scale_m as f32;
        let (zmin, zmax) = (self.cfg.min_depth_m as f32, self.cfg.max_depth_m as f32);
        for kp in &f.keypoints {
            let (x, y) = (kp.x as usize, kp.y as usize);
            let mut z = 0.0f32;
            if view.depth.len() >= w * h && x > 0 && y > 0 && x + 1 < w && y + 1 < h {
                let c = f32::from(view.depth[y * w + x]) * scale;
                // Corners sit on depth edges often; a pixel whose 3 × 3 neighbourhood
                // spans more than 4 % of its depth mixes two surfaces: no depth.
                let (mut lo, mut hi) = (f32::MAX, 0.0f32);
                let mut holes = 0;
                for dy in 0..3 {
                    for dx in 0..3 {
                        let d = f32::from(view.depth[(y + dy - 1) * w + x + dx - 1]) * scale;
                        if d <= 0.0 {
                            holes += 1;
                        } else {
                            lo = lo.min(d);
                            hi = hi.max(d);
                        }
                    }
                }
                if c > 0.0 && holes <= 2 && hi - lo < 0.04 * c + 0.01 && c >= zmin && c <= zmax {
                    z = c;
                }
            }
            f.depth_m.push(z);
        }
        // From here on keypoints are ideal pinhole pixels (depth was read above where
        // the corner is in the delivered image).
        let readout = self.cfg.readout_s.unwrap_or(0.0);
        let rows = f64::from(self.k.height.saturating_sub(1).max(1));
        for (kp, z) in f.keypoints.iter_mut().zip(f.depth_m.iter_mut()) {
            // The sensor row the corner was read at (before undistortion moves it).
            let dt = readout * (f64::from(kp.y) / rows - 0.5);
            if let Some(map) = &self.undistort {
                let [u, v] = map[kp.y as usize * w + kp.x as usize];
                kp.x = u;
                kp.y = v;
            }
            if let Some(m) = motion
                && readout > 0.0
            {
                let (k, u, v) = (&self.k, f64::from(kp.x), f64::from(kp.y));
                // Without depth the ray at unit depth, rotated only.
                let p = if *z > 0.0 {
                    m.back(&k.unproject(u, v, f64::from(*z)), dt)
                } else {
                    UnitQuaternion::from_scaled_axis(m.omega * dt) * k.unproject(u, v, 1.0)
                };
                if p.z > 1e-3 {
                    kp.x = (k.fx * p.x / p.z + k.cx) as f32;
                    kp.y = (k.fy * p.y / p.z + k.cy) as f32;
                    if *z > 0.0 {
                        *z = p.z as f32;
                    }
                }
            }
        }
        // Keypoint grid (CSR) for radius searches.
        let (gx, gy) = (w.div_ceil(GRID), h.div_ceil(GRID));
        let cell_of = |kp: &Keypoint| {
            let cx = (kp.x.max(0.0) as usize / GRID).min(gx - 1);
            let cy = (kp.y.max(0.0) as usize / GRID).min(gy - 1);
            cy * gx + cx
        };
        self.cell_start.clear();
        self.cell_start.resize(gx * gy + 1, 0);
        for kp in &f.keypoints {
            let c = cell_of(kp);
            self.cell_start[c + 1] += 1;
        }
        for i in 0..gx * gy {
            self.cell_start[i + 1] += self.cell_start[i];
        }
        self.cells.clear();
        self.cells.resize(f.keypoints.len(), 0);
        let mut fill: Vec<u32> = self.cell_start[..gx * gy].to_vec();
        for (i, kp) in f.keypoints.iter().enumerate() {
            let c = cell_of(kp);
            self.cells[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
    }

    /// Tracks the current frame against the local map from the pose guess `guess`
    /// (`T_map_camera`). `wide` searches a larger window (after a lost frame).
    pub fn track(&mut self, guess: &Isometry3<f64>, wide: bool) -> Option<TrackResult> {
        self.track_with_prior(guess, wide, None)
    }

    /// [`Tracker::track`] with a prior: a pose outside `gate` is re-estimated from the
    /// matches that agree with the gate's centre, and refused (`None`) if it is still
    /// outside.
    pub fn track_with_prior(
        &mut self,
        guess: &Isometry3<f64>,
        wide: bool,
        gate: Option<Gate>,
    ) -> Option<TrackResult> {
        self.gate = gate;
        let mut r = self.track_radius(
            guess,
            if wide {
                self.cfg.wide_search_radius_px
            } else {
                self.cfg.search_radius_px
            },
        );
        if r.is_none() && !wide {
            r = self.track_radius(guess, self.cfg.wide_search_radius_px);
        }
        r
    }

    /// Inliers a tracked frame needs: fewer on the floor under the odometry's gate.
    fn needed_inliers(&self) -> usize {
        if self.floor.is_some() && self.gate.is_some() {
            self.cfg.min_inliers_on_floor.min(self.cfg.min_inliers)
        } else {
            self.cfg.min_inliers
        }
    }

    fn track_radius(&mut self, guess: &Isometry3<f64>, radius: f64) -> Option<TrackResult> {
        let n_kp = self.frame.keypoints.len();
        let needed = self.needed_inliers();
        if n_kp < needed || self.local.is_empty() {
            return None;
        }
        let t_cw = guess.inverse();
        let (w, h) = (self.k.width as usize, self.k.height as usize);
        let gx = w.div_ceil(GRID);
        let gy = h.div_ceil(GRID);
        self.best.clear();
        self.best.resize(n_kp, (u32::MAX, u32::MAX));
        let f = &self.frame;
        for (mi, mp) in self.local.iter().enumerate() {
            let pc = (t_cw * Point3::from(mp.p)).coords;
            if pc.z < self.cfg.min_depth_m * 0.5 {
                continue;
            }
            let Some((u, v)) = self.k.project(&pc) else {
                continue;
            };
            if !self.k.inside(u, v, 0.0) {
                continue;
            }
            let x0 = ((u - radius).max(0.0) as usize) / GRID;
            let x1 = (((u + radius) as usize) / GRID).min(gx - 1);
            let y0 = ((v - radius).max(0.0) as usize) / GRID;
            let y1 = (((v + radius) as usize) / GRID).min(gy - 1);
            let (mut d1, mut d2, mut b1) = (u32::MAX, u32::MAX, usize::MAX);
            for cy in y0..=y1 {
                for cx in x0..=x1 {
                    let c = cy * gx + cx;
                    let (s, e) = (self.cell_start[c] as usize, self.cell_start[c + 1] as usize);
                    for &ki in &self.cells[s..e] {
                        let ki = ki as usize;
                        let kp = f.keypoints[ki];
                        if (f64::from(kp.x) - u).abs() > radius
                            || (f64::from(kp.y) - v).abs() > radius
                        {
                            continue;
                        }
                        let z = f64::from(f.depth_m[ki]);
                        // Depth must agree with the prediction (repeated textures).
                        if z > 0.0 && (z - pc.z).abs() > 0.25 + 0.1 * pc.z {
                            continue;
                        }
                        let d = hamming(&mp.desc, &f.descriptors[ki]);
                        if d < d1 {
                            d2 = d1;
                            d1 = d;
                            b1 = ki;
                        } else if d < d2 {
                            d2 = d;
                        }
                    }
                }
            }
            if b1 == usize::MAX || d1 > self.cfg.max_hamming {
                continue;
            }
            if d2 != u32::MAX && f64::from(d1) > self.cfg.ratio * f64::from(d2) {
                continue;
            }
            if d1 < self.best[b1].0 {
                self.best[b1] = (d1, mi as u32);
            }
        }
        self.corr.clear();
        self.corr_mp.clear();
        self.corr_kp.clear();
        for (ki, &(d, mi)) in self.best.iter().enumerate() {
            if d == u32::MAX {
                continue;
            }
            let kp = f.keypoints[ki];
            self.corr.push(Correspondence {
                p_ref: self.local[mi as usize].p,
                uv: [f64::from(kp.x), f64::from(kp.y)],
                z: f64::from(f.depth_m[ki]),
            });
            self.corr_mp.push(mi);
            self.corr_kp.push(ki as u32);
        }
        let matches = self.corr.len();
        let mut est = solve_pose_from(
            &self.k,
            &self.corr,
            Some(&t_cw),
            &self.cfg,
            needed,
            &mut self.rng,
            true,
            self.floor.as_ref(),
        )?;
        if let Some(g) = self.gate {
            let outside = |e: &PoseEstimate| !g.holds(&e.t_cur_ref.inverse());
            if outside(&est) {
                // RANSAC's consensus is not the static scene the odometry agrees with:
                // take the matches that fit the odometry instead.
                let t_cw_prior = g.centre.inverse();
                est = solve_pose_from(
                    &self.k,
                    &self.corr,
                    Some(&t_cw_prior),
                    &self.cfg,
                    needed,
                    &mut self.rng,
                    false,
                    self.floor.as_ref(),
                )?;
                if outside(&est) {
                    return None;
                }
            }
        }
        let pose = est.t_cur_ref.inverse();
        let mut per: Vec<(u64, usize)> = Vec::new();
        let mut observations = Vec::with_capacity(est.n_inliers);
        for (i, &ok) in est.inliers.iter().enumerate() {
            if ok {
                let mp = &self.local[self.corr_mp[i] as usize];
                let node = mp.node;
                observations.push((node, mp.idx, self.corr_kp[i]));
                match per.iter_mut().find(|(n, _)| *n == node) {
                    Some(e) => e.1 += 1,
                    None => per.push((node, 1)),
                }
            }
        }
        let covariance = self.output_covariance(&pose, &est.cov);
        Some(TrackResult {
            pose,
            covariance,
            matches,
            inliers: est.n_inliers,
            inliers_per_node: per,
            observations,
        })
    }

    /// The estimate's covariance in the filter's convention, inflated and floored.
    pub fn output_covariance(
        &self,
        pose: &Isometry3<f64>,
        cov_left: &Matrix6<f64>,
    ) -> Matrix6<f64> {
        // T_wc = T_cw⁻¹: position error −R_wc ρ, rotation (right, camera axes) −φ.
        let r = pose.rotation.to_rotation_matrix().into_inner();
        let mut j = Matrix6::<f64>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-r));
        j.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(-nalgebra::Matrix3::identity()));
        let mut c = j * cov_left * j.transpose() * self.cfg.covariance_scale;
        c = 0.5 * (c + c.transpose());
        let sp = self.cfg.min_position_sigma_m.powi(2);
        let sr = self.cfg.min_rotation_sigma_deg.to_radians().powi(2);
        for i in 0..3 {
            c[(i, i)] = c[(i, i)].max(sp);
            c[(i + 3, i + 3)] = c[(i + 3, i + 3)].max(sr);
        }
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    fn mount() -> Isometry3<f64> {
        // Optical frame (z forward, x right, y down) on a base (x forward, z up), 0.3 m up.
        Isometry3::from_parts(
            Translation3::new(0.1, 0.0, 0.3),
            UnitQuaternion::from_euler_angles(
                -std::f64::consts::FRAC_PI_2,
                0.0,
                -std::f64::consts::FRAC_PI_2,
            ),
        )
    }

    /// Points 1–5 m ahead of `pose` (`T_map_camera`) and their noisy observations.
    fn observe(k: &Intrinsics, pose: &Isometry3<f64>, n: usize) -> Vec<Correspondence> {
        let mut rng = Lcg::new(3);
        let mut u = |a: f64, b: f64| a + (b - a) * rng.below(10_000) as f64 / 10_000.0;
        (0..n)
            .map(|_| {
                let pc = Vector3::new(u(-1.5, 1.5), u(-1.0, 1.0), u(1.0, 5.0));
                let (x, y) = k.project(&pc).unwrap();
                Correspondence {
                    p_ref: (pose * Point3::from(pc)).coords,
                    uv: [x + u(-0.5, 0.5), y + u(-0.5, 0.5)],
                    z: pc.z * (1.0 + u(-0.002, 0.002)),
                }
            })
            .collect()
    }

    #[test]
    fn a_pose_on_the_floor_is_solved_with_three_degrees_of_freedom() {
        let k = Intrinsics::d435_640x480();
        let cfg = TrackerConfig::default();
        // A floor tilted 1° in the map (the map is the filter's frame at start).
        let floor = Floor {
            t_base_cam: mount(),
            t_map_floor: Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 0.02),
                UnitQuaternion::from_euler_angles(0.0175, 0.0, 0.0),
            ),
        };
        let base = floor.t_map_floor * Floor::step(&Vector3::new(2.0, -1.0, 0.6));
        let truth = base * mount();
        // The observations of a camera 0.11° off the floor (a bump, depth bias): the 6-dof
        // solution follows the tilt, the planar one stays level.
        let tilted = truth * Isometry3::rotation(Vector3::new(0.002, 0.0, 0.0));
        let corr = observe(&k, &tilted, 300);
        let guess = (truth
            * Isometry3::from_parts(
                Translation3::new(0.03, -0.02, 0.04),
                UnitQuaternion::from_euler_angles(0.02, -0.01, 0.03),
            ))
        .inverse();
        let mut rng = Lcg::new(1);
        let six = solve_pose_from(&k, &corr, Some(&guess), &cfg, 20, &mut rng, true, None).unwrap();
        let three = solve_pose_from(
            &k,
            &corr,
            Some(&guess),
            &cfg,
            20,
            &mut rng,
            true,
            Some(&floor),
        )
        .unwrap();
        let p6 = six.t_cur_ref.inverse();
        let p3 = three.t_cur_ref.inverse();
        assert!(
            floor.error(&p6).norm() > 0.0015,
            "6-dof: {}",
            floor.error(&p6)
        );
        assert!(
            floor.error(&p3).norm() < 1e-9,
            "planar: {}",
            floor.error(&p3)
        );
        let d = truth.inverse() * p3;
        assert!(
            d.translation.vector.norm() < 0.02,
            "{}",
            d.translation.vector
        );
        assert!(d.rotation.angle() < 0.01, "{}", d.rotation.angle());
        assert!(three.n_inliers > 250, "{}", three.n_inliers);
        // Its covariance has no spread off the floor.
        let b = floor.jacobian();
        let proj = b * (b.transpose() * b).try_inverse().unwrap() * b.transpose();
        let off = three.cov - proj * three.cov * proj;
        assert!(off.norm() < 1e-9 * three.cov.norm(), "{off}");
        // Exact observations on the floor are solved exactly.
        let exact: Vec<Correspondence> = observe(&k, &truth, 200)
            .into_iter()
            .map(|c| {
                let pc = (truth.inverse() * Point3::from(c.p_ref)).coords;
                let (u, v) = k.project(&pc).unwrap();
                Correspondence {
                    uv: [u, v],
                    z: pc.z,
                    ..c
                }
            })
            .collect();
        let e = solve_pose_from(
            &k,
            &exact,
            Some(&guess),
            &cfg,
            20,
            &mut rng,
            false,
            Some(&floor),
        )
        .unwrap();
        let d = truth.inverse() * e.t_cur_ref.inverse();
        assert!(
            d.translation.vector.norm() < 1e-6 && d.rotation.angle() < 1e-7,
            "{d}"
        );
    }

    #[test]
    fn a_point_seen_during_the_readout_is_moved_to_the_image_time() {
        let omega = Vector3::new(0.1, -0.8, 0.2);
        let v = Vector3::new(0.3, 0.0, 0.5);
        let at = |t: f64| {
            Isometry3::from_parts(Translation3::new(1.0, 2.0, 0.3), UnitQuaternion::identity())
                * crate::geometry::exp_decoupled(&Vector6::new(
                    v.x * t,
                    v.y * t,
                    v.z * t,
                    omega.x * t,
                    omega.y * t,
                    omega.z * t,
                ))
        };
        let m = CameraMotion::between(&at(-0.033), &at(0.0), 0.033).unwrap();
        assert!(
            (m.omega - omega).norm() < 1e-9 && (m.v - v).norm() < 0.03,
            "{m:?}"
        );
        let p_world = Point3::new(1.5, 2.2, 3.0);
        for dt in [-0.01, 0.004, 0.01] {
            let seen = (at(dt).inverse() * p_world).coords;
            let then = (at(0.0).inverse() * p_world).coords;
            let back = m.back(&seen, dt);
            // Left: first order in dt (and the velocity is the last interval's mean).
            let (left, was) = ((back - then).norm(), (seen - then).norm());
            assert!(
                left < 0.05 * was,
                "dt {dt}: {back} vs {then}, uncorrected {seen}"
            );
            assert!((seen - then).norm() > 1e-3);
        }
    }
}
