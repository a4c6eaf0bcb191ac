//! Depth alignment on the floor: a ground robot's fallback where the corners run out.
//!
//! A wheeled base that turns to a bare wall sees too few corners for PnP (the random
//! paths of the suite: 10–20 corners with depth against the 25 inliers needed), but its
//! depth still sees the wall, the floor and whatever stands in the room. On the floor
//! the pose has three degrees of freedom (x, y and yaw of the base): a wall's plane
//! alone fixes two of them (the distance to it and the heading), a corner or a second
//! wall the third. This aligns the frame's depth to the last tracked frame's by
//! point-to-plane ICP (Chen and Medioni 1992; projective association as in KinectFusion,
//! Newcombe et al. 2011) on a planar step of the base, from the filter's pose.
//!
//! What the geometry does not fix (the position along a bare wall) stays at the
//! filter's pose and is reported with a covariance that says so: the solve carries a
//! weak prior on the guess ([`DepthAlignConfig::prior_sigma_m`]), and the covariance is
//! that of the depth terms plus that prior, so the filter learns nothing along the wall
//! and all there is across it and in heading. A frame whose depth fixes neither the
//! heading nor one direction of the position is not placed.

use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, SMatrix, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::dense::depth_sigma;
use crate::geometry::Floor;
use viwo_core::config::ConfigProblem;

/// `[slam.depth_align]`: depth alignment on the floor when the features give no pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthAlignConfig {
    /// Align on depth when the features give no pose, on the floor (`tracking.planar`)
    /// with the filter's odometry as the guess (default true).
    pub enabled: bool,
    /// Pixel step of the current frame's depth samples (default 8: 80 × 60 at 640 × 480).
    pub stride_px: usize,
    /// Pixel step of the reference frame's points and normals (default 4).
    pub reference_stride_px: usize,
    /// Gauss–Newton iterations at most (default 12).
    pub max_iterations: usize,
    /// Frames in a row placed by depth alone before the camera counts as lost
    /// (default 90: 3 s at 30 fps).
    pub max_frames: usize,
    /// Share of the frame's depth samples that must lie on the reference's surfaces
    /// (default 0.5).
    pub min_inlier_fraction: f64,
    /// The frame is placed only if its depth fixes the heading to this, deg (1σ,
    /// default 1) …
    pub max_heading_sigma_deg: f64,
    /// … and the position in its best-fixed direction to this, m (1σ, default 0.02).
    pub max_position_sigma_m: f64,
    /// The weak prior on the filter's pose that holds what the depth does not fix, m
    /// (default 0.5) …
    pub prior_sigma_m: f64,
    /// … and deg (default 10).
    pub prior_sigma_deg: f64,
}

impl Default for DepthAlignConfig {
    fn default() -> Self {
        DepthAlignConfig {
            enabled: true,
            stride_px: 8,
            reference_stride_px: 4,
            max_iterations: 12,
            max_frames: 90,
            min_inlier_fraction: 0.5,
            max_heading_sigma_deg: 1.0,
            max_position_sigma_m: 0.02,
            prior_sigma_m: 0.5,
            prior_sigma_deg: 10.0,
        }
    }
}

impl DepthAlignConfig {
    /// Problems as `(key under [slam], message)`.
    pub fn problems(&self) -> Vec<ConfigProblem> {
        let mut out = Vec::new();
        if !(1..=64).contains(&self.stride_px) {
            out.push(ConfigProblem::new(
                "depth_align.stride_px",
                "must be 1..=64",
            ));
        }
        if !(1..=64).contains(&self.reference_stride_px) {
            out.push(ConfigProblem::new(
                "depth_align.reference_stride_px",
                "must be 1..=64",
            ));
        }
        if !(1..=100).contains(&self.max_iterations) {
            out.push(ConfigProblem::new(
                "depth_align.max_iterations",
                "must be 1..=100",
            ));
        }
        if self.max_frames == 0 || self.max_frames > 100_000 {
            out.push(ConfigProblem::new(
                "depth_align.max_frames",
                "must be 1..=100000",
            ));
        }
        if !(self.min_inlier_fraction > 0.0 && self.min_inlier_fraction <= 1.0) {
            out.push(ConfigProblem::new(
                "depth_align.min_inlier_fraction",
                "must be in (0, 1]",
            ));
        }
        for (key, v, max) in [
            (
                "depth_align.max_heading_sigma_deg",
                self.max_heading_sigma_deg,
                45.0,
            ),
            (
                "depth_align.max_position_sigma_m",
                self.max_position_sigma_m,
                1.0,
            ),
            ("depth_align.prior_sigma_m", self.prior_sigma_m, 100.0),
            ("depth_align.prior_sigma_deg", self.prior_sigma_deg, 180.0),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= max) {
                out.push(ConfigProblem::new(key, format!("must be in (0, {max}]")));
            }
        }
        out
    }
}

/// A depth alignment result.
#[derive(Debug, Clone)]
pub struct DepthAlignResult {
    /// `T_map_camera` of the current frame, on the floor.
    pub pose: Isometry3<f64>,
    /// Covariance of the planar step `(x, y, yaw)` of `T_map_base` (right perturbation,
    /// base axes): the depth terms and the prior on the guess.
    pub covariance: Matrix3<f64>,
    /// Depth samples on the reference's surfaces at the result.
    pub inliers: usize,
    /// Their share of the frame's depth samples.
    pub inlier_fraction: f64,
    /// RMS of their point-to-plane distances, m.
    pub rms_m: f64,
}

/// The reference: a tracked frame's points and normals in the map frame, on a grid of
/// `reference_stride_px`.
#[derive(Debug, Default)]
pub struct DepthRef {
    depth: Vec<u16>,
    /// `T_map_camera`; `None` before the first tracked frame.
    pose: Option<Isometry3<f64>>,
    /// Its covariance in the tracker's output convention: a pose aligned to it carries
    /// the reference's own uncertainty as well.
    cov: Matrix6<f64>,
    built: bool,
    gw: usize,
    gh: usize,
    /// Per grid cell: point and unit normal in the map frame (normal zero: no surface).
    points: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
}

impl DepthRef {
    /// Keeps `depth` (raw units) at `T_map_camera` `pose`, of covariance `cov` (position
    /// in map axes, rotation in camera axes, as [`crate::frontend::TrackResult`]) as the
    /// reference; its points are built when a later frame needs them.
    pub fn keep(&mut self, depth: &[u16], pose: Isometry3<f64>, cov: Matrix6<f64>) {
        self.depth.clear();
        self.depth.extend_from_slice(depth);
        self.pose = Some(pose);
        self.cov = cov;
        self.built = false;
    }

    /// The reference's covariance (see [`DepthRef::keep`]).
    pub fn covariance(&self) -> &Matrix6<f64> {
        &self.cov
    }

    /// Whether a reference is kept.
    pub fn is_set(&self) -> bool {
        self.pose.is_some()
    }
}

/// Depth samples treated as independent in the covariance: neighbouring samples on one
/// surface share its calibration and shape errors, so their information does not add up
/// sample by sample (4800 samples of a wall would claim a sub-millimetre distance).
const EFFECTIVE_SAMPLES: f64 = 50.0;

/// Depth aligner for one camera and mount.
#[derive(Debug)]
pub struct DepthAligner {
    cfg: DepthAlignConfig,
    k: Intrinsics,
    min_z: f64,
    max_z: f64,
    /// Current frame's samples in the base frame.
    cur: Vec<Vector3<f64>>,
}

impl DepthAligner {
    /// An aligner for camera `k`, using depths in `[min_z, max_z]` m.
    pub fn new(cfg: DepthAlignConfig, k: Intrinsics, min_z: f64, max_z: f64) -> DepthAligner {
        DepthAligner {
            cfg,
            k,
            min_z,
            max_z,
            cur: Vec::new(),
        }
    }

    fn depth_m(&self, d: u16) -> Option<f64> {
        let z = f64::from(d) * self.k.depth_scale_m;
        (d > 0 && z >= self.min_z && z <= self.max_z).then_some(z)
    }

    /// The camera-frame point of raw pixel (x, y) at depth z.
    fn point(&self, x: usize, y: usize, z: f64) -> Vector3<f64> {
        let (u, v) = self.k.undistort(x as f64, y as f64);
        self.k.unproject(u, v, z)
    }

    fn build(&self, r: &mut DepthRef) {
        let Some(pose) = r.pose else {
            return;
        };
        let s = self.cfg.reference_stride_px;
        let (w, h) = (self.k.width as usize, self.k.height as usize);
        let (gw, gh) = (w.div_ceil(s), h.div_ceil(s));
        r.gw = gw;
        r.gh = gh;
        r.points.clear();
        r.normals.clear();
        let mut cam = vec![None; gw * gh];
        for gy in 0..gh {
            for gx in 0..gw {
                let (x, y) = (gx * s, gy * s);
                if let Some(&d) = r.depth.get(y * w + x)
                    && let Some(z) = self.depth_m(d)
                {
                    cam[gy * gw + gx] = Some(self.point(x, y, z));
                }
            }
        }
        for gy in 0..gh {
            for gx in 0..gw {
                let i = gy * gw + gx;
                let mut n = Vector3::zeros();
                let mut p = Vector3::zeros();
                if let Some(c) = cam[i] {
                    p = c;
                    // Central differences where both neighbours exist, one-sided else;
                    // a depth step between neighbours is an edge, not a surface.
                    let near = |j: usize| {
                        cam[j].filter(|q: &Vector3<f64>| (q.z - c.z).abs() < 0.05 + 0.05 * c.z)
                    };
                    let l = (gx > 0).then(|| near(i - 1)).flatten();
                    let rr = (gx + 1 < gw).then(|| near(i + 1)).flatten();
                    let u = (gy > 0).then(|| near(i - gw)).flatten();
                    let dn = (gy + 1 < gh).then(|| near(i + gw)).flatten();
                    let dx = match (l, rr) {
                        (Some(a), Some(b)) => Some(b - a),
                        (None, Some(b)) => Some(b - c),
                        (Some(a), None) => Some(c - a),
                        _ => None,
                    };
                    let dy = match (u, dn) {
                        (Some(a), Some(b)) => Some(b - a),
                        (None, Some(b)) => Some(b - c),
                        (Some(a), None) => Some(c - a),
                        _ => None,
                    };
                    if let (Some(dx), Some(dy)) = (dx, dy) {
                        let c2 = dx.cross(&dy);
                        let len = c2.norm();
                        if len > 1e-12 {
                            n = c2 / len;
                            if n.dot(&c) > 0.0 {
                                n = -n;
                            }
                            // A surface seen nearly edge-on has no reliable normal.
                            if n.dot(&c).abs() < 0.1 * c.norm() {
                                n = Vector3::zeros();
                            }
                        }
                    }
                }
                let pm = pose * Point3::from(p);
                let nm = pose.rotation * n;
                r.points.push([pm.x as f32, pm.y as f32, pm.z as f32]);
                r.normals.push([nm.x as f32, nm.y as f32, nm.z as f32]);
            }
        }
        r.built = true;
    }

    /// Aligns the frame of raw depth `depth` to the reference `r` on `floor`, from the
    /// guess `guess` (`T_map_camera`). `None` when too little of the frame lies on the
    /// reference's surfaces or the depth fixes too little of the pose.
    pub fn align(
        &mut self,
        r: &mut DepthRef,
        depth: &[u16],
        floor: &Floor,
        guess: &Isometry3<f64>,
    ) -> Option<DepthAlignResult> {
        let ref_pose = r.pose?;
        if !r.built {
            self.build(r);
        }
        let (w, h) = (self.k.width as usize, self.k.height as usize);
        if depth.len() < w * h {
            return None;
        }
        let m = floor.t_base_cam;
        let s = self.cfg.stride_px;
        self.cur.clear();
        for y in (s / 2..h).step_by(s) {
            for x in (s / 2..w).step_by(s) {
                if let Some(z) = self.depth_m(depth[y * w + x]) {
                    let pc = self.point(x, y, z);
                    self.cur.push((m * Point3::from(pc)).coords);
                }
            }
        }
        let n_samples = self.cur.len();
        if n_samples < 100 {
            return None;
        }
        let base0 = floor.base(guess);
        let mut base = base0;
        let ref_inv = ref_pose.inverse();
        let rs = self.cfg.reference_stride_px as f64;
        let lambda_prior = Matrix3::from_diagonal(&Vector3::new(
            self.cfg.prior_sigma_m.powi(-2),
            self.cfg.prior_sigma_m.powi(-2),
            self.cfg.prior_sigma_deg.to_radians().powi(-2),
        ));
        let scale = |n: usize| EFFECTIVE_SAMPLES / (n.max(1) as f64).max(EFFECTIVE_SAMPLES);
        let mut last: Option<(Matrix3<f64>, usize, f64)> = None;
        for it in 0..self.cfg.max_iterations {
            // Association radius: wide while the guess settles, then a few σ.
            let reject = if it < 3 { 0.10 } else { 0.04 };
            let mut hm = Matrix3::<f64>::zeros();
            let mut g = Vector3::<f64>::zeros();
            let mut n_in = 0usize;
            let mut sum_r2 = 0.0;
            let r_mb = base.rotation.to_rotation_matrix().into_inner();
            for pb in &self.cur {
                let pm = base * Point3::from(*pb);
                let pr = ref_inv * pm;
                let Some((u, v)) = self.k.project(&pr.coords) else {
                    continue;
                };
                let (u, v) = self.k.distort(u, v);
                let (gx, gy) = ((u / rs).round(), (v / rs).round());
                if gx < 0.0 || gy < 0.0 || gx >= r.gw as f64 || gy >= r.gh as f64 {
                    continue;
                }
                let j = gy as usize * r.gw + gx as usize;
                let nn = r.normals[j];
                if nn == [0.0; 3] {
                    continue;
                }
                let n = Vector3::new(f64::from(nn[0]), f64::from(nn[1]), f64::from(nn[2]));
                let q = r.points[j];
                let q = Vector3::new(f64::from(q[0]), f64::from(q[1]), f64::from(q[2]));
                let res = n.dot(&(pm.coords - q));
                if res.abs() > reject {
                    continue;
                }
                let sigma = f64::from(depth_sigma(pr.z as f32));
                // Huber at 2σ.
                let e = res.abs() / sigma;
                let wgt = if e <= 2.0 { 1.0 } else { 2.0 / e } / (sigma * sigma);
                // d(pm)/d(step) = R_mb · [e_x, e_y, e_z × p_b].
                let dz = Vector3::z().cross(pb);
                let col = |c: Vector3<f64>| n.dot(&(r_mb * c));
                let jrow = Vector3::new(col(Vector3::x()), col(Vector3::y()), col(dz));
                hm += wgt * jrow * jrow.transpose();
                g += wgt * jrow * res;
                n_in += 1;
                sum_r2 += res * res;
            }
            if n_in < 50 {
                return None;
            }
            let sc = scale(n_in);
            // The prior on the guess: the step taken so far counts against it.
            let so_far = planar_between(&base0, &base);
            let hs = hm * sc + lambda_prior;
            let gs = g * sc + lambda_prior * so_far;
            let ch = hs.cholesky()?;
            let dx = -ch.solve(&gs);
            base *= Floor::step(&dx);
            last = Some((hs, n_in, (sum_r2 / n_in as f64).sqrt()));
            if dx.xy().norm() < 1e-5 && dx.z.abs() < 1e-5 {
                break;
            }
        }
        let (hs, n_in, rms) = last?;
        let cov = hs.try_inverse()?;
        let frac = n_in as f64 / n_samples as f64;
        if frac < self.cfg.min_inlier_fraction || rms > 0.03 {
            return None;
        }
        // What the depth fixes: the heading, and the best-fixed direction of the position.
        let sig_yaw = cov[(2, 2)].max(0.0).sqrt();
        let pos = cov.fixed_view::<2, 2>(0, 0).into_owned();
        let best_pos = pos.symmetric_eigenvalues().min().max(0.0).sqrt();
        if sig_yaw > self.cfg.max_heading_sigma_deg.to_radians()
            || best_pos > self.cfg.max_position_sigma_m
        {
            return None;
        }
        Some(DepthAlignResult {
            pose: base * m,
            covariance: cov,
            inliers: n_in,
            inlier_fraction: frac,
            rms_m: rms,
        })
    }
}

/// The planar step `(x, y, yaw)` from base `a` to base `b`, both on one floor, in `a`'s
/// axes (the inverse of [`Floor::step`]).
fn planar_between(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Vector3<f64> {
    let d = a.inverse() * b;
    Vector3::new(
        d.translation.vector.x,
        d.translation.vector.y,
        crate::geometry::yaw(&d.rotation),
    )
}

/// The covariance of the left perturbation `[ρ, φ]` of `T_camera_map` for a planar
/// covariance `c3` of `T_map_base` (rank 3), the frame-to-map tracker's convention.
pub fn camera_covariance(floor: &Floor, c3: &Matrix3<f64>) -> SMatrix<f64, 6, 6> {
    let b = floor.jacobian();
    b * c3 * b.transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A camera 0.1 m ahead, 0.3 m up on the base, looking along the base's x.
    fn floor() -> Floor {
        Floor {
            t_base_cam: Isometry3::from_parts(
                Translation3::new(0.1, 0.0, 0.3),
                UnitQuaternion::from_euler_angles(
                    -std::f64::consts::FRAC_PI_2,
                    0.0,
                    -std::f64::consts::FRAC_PI_2,
                ),
            ),
            t_map_floor: Isometry3::identity(),
        }
    }

    fn camera(x: f64, y: f64, yaw: f64) -> Isometry3<f64> {
        Floor::step(&Vector3::new(x, y, yaw)) * floor().t_base_cam
    }

    /// Raw depth (mm) seen from `T_map_camera` `pose` of the planes `n·p = d`.
    fn render(k: &Intrinsics, pose: &Isometry3<f64>, planes: &[(Vector3<f64>, f64)]) -> Vec<u16> {
        let o = pose.translation.vector;
        let mut out = Vec::with_capacity((k.width * k.height) as usize);
        for v in 0..k.height {
            for u in 0..k.width {
                let dir_c = Vector3::new(
                    (f64::from(u) - k.cx) / k.fx,
                    (f64::from(v) - k.cy) / k.fy,
                    1.0,
                );
                let dir = pose.rotation * dir_c;
                let t = planes
                    .iter()
                    .filter_map(|(n, d)| {
                        let den = n.dot(&dir);
                        (den.abs() > 1e-9)
                            .then(|| (d - n.dot(&o)) / den)
                            .filter(|t| *t > 0.0)
                    })
                    .fold(f64::INFINITY, f64::min);
                // dir_c has z = 1: t is the depth.
                out.push(if t < 8.0 {
                    (t * 1000.0).round() as u16
                } else {
                    0
                });
            }
        }
        out
    }

    fn planar_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Vector3<f64> {
        let f = floor();
        planar_between(&f.base(a), &f.base(b))
    }

    #[test]
    fn a_corner_fixes_the_pose_and_a_bare_wall_only_what_it_sees() {
        let k = Intrinsics::d435_640x480();
        let f = floor();
        let floor_plane = (Vector3::z(), 0.0);
        let front = (Vector3::x(), 3.0);
        let left = (Vector3::y(), 1.0);
        let mut al = DepthAligner::new(DepthAlignConfig::default(), k, 0.2, 8.0);

        // A corner (two walls and the floor): the pose is found from 6 cm and 1° off.
        let ref_pose = camera(0.0, 0.0, 0.3);
        let truth = camera(0.05, -0.03, 0.32);
        let scene = [floor_plane, front, left];
        let mut r = DepthRef::default();
        r.keep(&render(&k, &ref_pose, &scene), ref_pose, Matrix6::zeros());
        let cur = render(&k, &truth, &scene);
        let res = al.align(&mut r, &cur, &f, &ref_pose).expect("aligned");
        let e = planar_error(&res.pose, &truth);
        assert!(e.xy().norm() < 0.004, "corner: position off by {e}");
        assert!(
            e.z.abs() < 0.1f64.to_radians(),
            "corner: heading off by {e}"
        );
        assert!(res.inlier_fraction > 0.9, "{}", res.inlier_fraction);
        assert!(res.covariance[(0, 0)].sqrt() < 0.01 && res.covariance[(1, 1)].sqrt() < 0.01);

        // A bare wall ahead and the floor: distance and heading from the depth, the
        // position along the wall stays at the guess, with a covariance that says so.
        let scene = [floor_plane, front];
        let ref_pose = camera(0.0, 0.0, 0.0);
        let truth = camera(0.04, 0.10, 0.015);
        r.keep(&render(&k, &ref_pose, &scene), ref_pose, Matrix6::zeros());
        let cur = render(&k, &truth, &scene);
        let res = al.align(&mut r, &cur, &f, &ref_pose).expect("aligned");
        let e = planar_error(&res.pose, &truth);
        let base = f.base(&res.pose);
        let b_truth = f.base(&truth);
        // Across the wall (map x) and in heading: fixed.
        assert!(
            (base.translation.vector.x - b_truth.translation.vector.x).abs() < 0.004,
            "wall: distance off by {e}"
        );
        assert!(e.z.abs() < 0.1f64.to_radians(), "wall: heading off by {e}");
        // Along it (map y): the guess's, 0.10 m off, and σ far beyond the error.
        assert!((base.translation.vector.y - 0.0).abs() < 0.01, "{base}");
        let sig_along = res.covariance[(1, 1)].sqrt();
        assert!(sig_along > 0.3, "σ along the wall {sig_along}");
        assert!(res.covariance[(0, 0)].sqrt() < 0.01);

        // Only the floor in view: nothing of x, y or yaw is fixed, no pose.
        let scene = [floor_plane];
        r.keep(&render(&k, &ref_pose, &scene), ref_pose, Matrix6::zeros());
        let cur = render(&k, &truth, &scene);
        assert!(al.align(&mut r, &cur, &f, &ref_pose).is_none());

        // No depth at all: no pose.
        let none = vec![0u16; (k.width * k.height) as usize];
        r.keep(
            &render(&k, &ref_pose, &[floor_plane, front]),
            ref_pose,
            Matrix6::zeros(),
        );
        assert!(al.align(&mut r, &none, &f, &ref_pose).is_none());
    }

    #[test]
    fn a_broken_setting_is_named() {
        let bad = DepthAlignConfig {
            stride_px: 0,
            min_inlier_fraction: 1.5,
            prior_sigma_m: f64::NAN,
            ..DepthAlignConfig::default()
        };
        let keys: Vec<String> = bad.problems().into_iter().map(|p| p.key).collect();
        assert_eq!(
            keys,
            [
                "depth_align.stride_px",
                "depth_align.min_inlier_fraction",
                "depth_align.prior_sigma_m"
            ]
        );
        assert!(DepthAlignConfig::default().problems().is_empty());
    }
}
