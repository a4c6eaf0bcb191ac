//! Dense RGB-D alignment: the tracker's fallback on frames where corners do not hold.
//!
//! Motion blur and fast swings (a hand-held camera, a robot's quick turn) smear the FAST
//! corners the feature tracker needs, but the image still carries its shading and the
//! depth its geometry. This aligns the current frame to the last tracked one directly
//! on intensities and depth, coarse to fine over an image pyramid, by Gauss–Newton with
//! robust weights: the photometric residual of Kerl, Sturm and Cremers' DVO ("Robust
//! odometry estimation for RGB-D cameras", ICRA 2013) plus the depth residual of their
//! "Dense visual SLAM for RGB-D cameras" (IROS 2013), which Open3D's hybrid RGB-D
//! odometry also uses. Coarse levels see a 200 px swing at 640×480 as 25 px, which a
//! constant-velocity guess brings within reach.
//!
//! Images are aligned in ideal pinhole pixels: the delivered image is resampled through
//! the lens model once per frame, at the finest level aligned, so projection stays
//! the pinhole one of the rest of the SLAM.

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use viwo_core::config::ConfigProblem;

/// `[slam.dense]`: dense alignment when feature tracking fails.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DenseConfig {
    /// Align densely when the features give no pose (default true).
    pub enabled: bool,
    /// Also when an odometry guess is given (default false: then the filter carries
    /// the frames the features lose on IMU and wheels; measured on the rendered
    /// corridor, `viwo`, three seeds: median APE 0.21 m without, 0.33 m with).
    pub with_odometry: bool,
    /// Coarsest pyramid level, 0 = full resolution (default 4: 40×30 at 640×480).
    pub coarsest_level: usize,
    /// Finest pyramid level aligned (default 1: 320×240).
    pub finest_level: usize,
    /// Gauss–Newton iterations per level at most (default 10).
    pub max_iterations: usize,
    /// Reference pixels per level at most (default 6000; a regular subsample beyond).
    pub max_points: usize,
    /// Minimum grey gradient of a reference pixel, grey levels per pixel (default 4).
    pub min_gradient: f64,
    /// Frames in a row that may be placed by dense alignment alone before the camera
    /// counts as lost (default 8): each one adds the drift of a frame-to-frame step.
    pub max_chain: usize,
    /// Fraction of the reference pixels that must land on valid pixels of the current
    /// frame and agree with it (default 0.25).
    pub min_inlier_fraction: f64,
}

impl Default for DenseConfig {
    fn default() -> Self {
        DenseConfig {
            enabled: true,
            with_odometry: false,
            coarsest_level: 4,
            finest_level: 1,
            max_iterations: 10,
            max_points: 6000,
            min_gradient: 4.0,
            max_chain: 8,
            min_inlier_fraction: 0.25,
        }
    }
}

impl DenseConfig {
    /// Problems as `(key under [slam.dense], message)`.
    pub fn problems(&self) -> Vec<ConfigProblem> {
        let mut out = Vec::new();
        if self.coarsest_level > 5 || self.finest_level > self.coarsest_level {
            out.push(ConfigProblem::new(
                "dense.coarsest_level",
                "needs finest_level ≤ coarsest_level ≤ 5",
            ));
        }
        if self.max_iterations == 0 || self.max_iterations > 100 {
            out.push(ConfigProblem::new(
                "dense.max_iterations",
                "must be 1..=100",
            ));
        }
        if self.max_points < 100 || self.max_points > 1_000_000 {
            out.push(ConfigProblem::new(
                "dense.max_points",
                "must be 100..=1000000",
            ));
        }
        if !(self.min_gradient.is_finite() && self.min_gradient >= 0.0 && self.min_gradient < 255.0)
        {
            out.push(ConfigProblem::new(
                "dense.min_gradient",
                "must be in [0, 255)",
            ));
        }
        if !(self.min_inlier_fraction > 0.0 && self.min_inlier_fraction <= 1.0) {
            out.push(ConfigProblem::new(
                "dense.min_inlier_fraction",
                "must be in (0, 1]",
            ));
        }
        out
    }
}

/// One pyramid level in ideal pinhole pixels.
#[derive(Debug, Clone, Default)]
struct Level {
    w: usize,
    h: usize,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    /// Grey, 0–255.
    gray: Vec<f32>,
    /// Depth, m; 0 = none.
    depth: Vec<f32>,
    /// Grey gradient (central differences), per pixel.
    gx: Vec<f32>,
    gy: Vec<f32>,
}

/// A frame's pyramid.
#[derive(Debug, Clone, Default)]
pub struct DenseFrame {
    levels: Vec<Level>,
}

impl DenseFrame {
    /// Level `l` (0 = full resolution) in ideal pinhole pixels: width, height, grey
    /// (0–255) and depth (m, 0 = none); `None` for a level not built.
    pub fn level(&self, l: usize) -> Option<(usize, usize, &[f32], &[f32])> {
        let lv = self.levels.get(l)?;
        (!lv.gray.is_empty()).then_some((lv.w, lv.h, &lv.gray[..], &lv.depth[..]))
    }
}

/// A dense alignment result.
#[derive(Debug, Clone)]
pub struct DenseResult {
    /// `T_map_camera` of the current frame.
    pub pose: Isometry3<f64>,
    /// Covariance of [position (map axes), rotation (camera axes, right perturbation)],
    /// as [`crate::frontend::TrackResult::covariance`].
    pub covariance: Matrix6<f64>,
    /// Reference pixels that agree at the finest level.
    pub inliers: usize,
    /// Their share of the reference pixels.
    pub inlier_fraction: f64,
    /// Robust scale of the grey residual at the result, grey levels.
    pub grey_sigma: f64,
}

/// A reference pixel.
#[derive(Debug, Clone, Copy)]
struct Sample {
    /// Reference point, reference camera frame.
    p: [f32; 3],
    /// Reference grey.
    i: f32,
}

/// Dense aligner for one camera.
#[derive(Debug)]
pub struct DenseAligner {
    cfg: DenseConfig,
    k: Intrinsics,
    /// Delivered-image pixel (at the finest level) of every ideal pixel there (built on
    /// first use; `None` inside for a rectified camera).
    map: Option<Option<Vec<[f32; 2]>>>,
    /// The delivered image reduced to the finest level.
    raw: Vec<Level>,
    samples: Vec<Sample>,
    res: Vec<f32>,
    /// Warped samples of one iteration: (u, v, point in the current camera, grey residual).
    warped: Vec<(f32, f32, [f32; 3], f32)>,
}

/// Kinect-class depth noise, m, at depth `z` m (Khoshelham and Elberink 2012: σ grows
/// with z²).
pub(crate) fn depth_sigma(z: f32) -> f32 {
    0.003 + 0.0025 * z * z
}

impl DenseAligner {
    /// An aligner for camera `k`.
    pub fn new(cfg: DenseConfig, k: Intrinsics) -> DenseAligner {
        DenseAligner {
            cfg,
            k,
            map: None,
            raw: Vec::new(),
            samples: Vec::new(),
            res: Vec::new(),
            warped: Vec::new(),
        }
    }

    /// The settings.
    pub fn config(&self) -> &DenseConfig {
        &self.cfg
    }

    /// The pyramid of a frame: `gray` is the delivered grey image, `depth` the raw depth
    /// in units of the camera's depth scale. The delivered image is reduced to the finest
    /// level aligned and resampled there into ideal pinhole pixels; the coarser levels
    /// are built from that one.
    pub fn frame(&mut self, gray: &[u8], depth: &[u16], out: &mut DenseFrame) {
        let k = self.k;
        let (w, h) = (k.width as usize, k.height as usize);
        let scale = k.depth_scale_m as f32;
        let fl = self.cfg.finest_level;
        let n_levels = self.cfg.coarsest_level + 1;
        out.levels.resize_with(n_levels, Level::default);
        self.raw.resize_with(fl + 1, Level::default);
        {
            let r0 = &mut self.raw[0];
            r0.w = w;
            r0.h = h;
            r0.fx = k.fx as f32;
            r0.fy = k.fy as f32;
            r0.cx = k.cx as f32;
            r0.cy = k.cy as f32;
            r0.gray.clear();
            r0.gray
                .extend(gray.iter().take(w * h).map(|&g| f32::from(g)));
            r0.depth.clear();
            r0.depth
                .extend(depth.iter().take(w * h).map(|&d| f32::from(d) * scale));
        }
        for l in 1..=fl {
            let (a, b) = self.raw.split_at_mut(l);
            downsample(&a[l - 1], &mut b[0]);
        }
        if self.map.is_none() {
            // Delivered pixel of every ideal pixel of the finest level.
            let s = (1usize << fl) as f64;
            let r = &self.raw[fl];
            self.map = Some((!k.distortion.is_none()).then(|| {
                let mut m = Vec::with_capacity(r.w * r.h);
                for y in 0..r.h {
                    for x in 0..r.w {
                        let (u, v) =
                            k.distort((x as f64 + 0.5) * s - 0.5, (y as f64 + 0.5) * s - 0.5);
                        m.push([((u + 0.5) / s - 0.5) as f32, ((v + 0.5) / s - 0.5) as f32]);
                    }
                }
                m
            }));
        }
        let r = &self.raw[fl];
        let o = &mut out.levels[fl];
        o.w = r.w;
        o.h = r.h;
        o.fx = r.fx;
        o.fy = r.fy;
        o.cx = r.cx;
        o.cy = r.cy;
        o.gray.clear();
        o.depth.clear();
        match self.map.as_ref().and_then(|m| m.as_ref()) {
            None => {
                o.gray.extend_from_slice(&r.gray);
                o.depth.extend_from_slice(&r.depth);
            }
            Some(m) => {
                let (w, h) = (r.w, r.h);
                for &[u, v] in m {
                    // Bilinear grey; nearest depth (no mixing across depth edges).
                    if u >= 0.0 && v >= 0.0 && u < (w - 1) as f32 && v < (h - 1) as f32 {
                        o.gray.push(bilinear(&r.gray, w, u, v));
                        o.depth
                            .push(r.depth[(v + 0.5) as usize * w + (u + 0.5) as usize]);
                    } else {
                        // Outside the delivered image: no grey (NaN, also for the
                        // gradients and coarser levels built on it), no depth.
                        o.gray.push(f32::NAN);
                        o.depth.push(0.0);
                    }
                }
            }
        }
        for l in fl + 1..n_levels {
            let (a, b) = out.levels.split_at_mut(l);
            downsample(&a[l - 1], &mut b[0]);
        }
        for lv in &mut out.levels[self.cfg.finest_level..] {
            let (w, h) = (lv.w, lv.h);
            lv.gx.clear();
            lv.gy.clear();
            lv.gx.resize(w * h, 0.0);
            lv.gy.resize(w * h, 0.0);
            for y in 1..h - 1 {
                for x in 1..w - 1 {
                    let i = y * w + x;
                    lv.gx[i] = 0.5 * (lv.gray[i + 1] - lv.gray[i - 1]);
                    lv.gy[i] = 0.5 * (lv.gray[i + w] - lv.gray[i - w]);
                }
            }
        }
    }

    /// Aligns `cur` to `reference` (whose `T_map_camera` is `ref_pose`) from the guess
    /// `guess` (`T_map_camera` of `cur`). `None` when it does not converge to a pose
    /// the images agree on.
    pub fn align(
        &mut self,
        reference: &DenseFrame,
        ref_pose: &Isometry3<f64>,
        cur: &DenseFrame,
        guess: &Isometry3<f64>,
    ) -> Option<DenseResult> {
        let cfg = self.cfg.clone();
        if reference.levels.len() <= cfg.coarsest_level || cur.levels.len() <= cfg.coarsest_level {
            return None;
        }
        // T_cur_ref: maps reference-camera points into the current camera.
        let mut t = guess.inverse() * ref_pose;
        for l in (cfg.finest_level..=cfg.coarsest_level).rev() {
            let (rl, cl) = (&reference.levels[l], &cur.levels[l]);
            self.select(rl, &cfg);
            if self.samples.len() < 100 {
                return None;
            }
            // Levenberg–Marquardt: a step that raises the cost is refused and the
            // damping raised (a plain Gauss–Newton step from a far guess trades
            // rotation for translation and lands in the wrong basin). The grey scale
            // is fixed over a level so that costs compare.
            let mut cur_ne = self.normal_equations(&t, cl, None)?;
            let sigma = cur_ne.sigma;
            let mut lambda = 1e-3;
            for _ in 0..cfg.max_iterations {
                let mut hd = cur_ne.h;
                for a in 0..6 {
                    hd[(a, a)] = hd[(a, a)] * (1.0 + lambda) + 1e-9;
                }
                let xi = hd.cholesky()?.solve(&(-cur_ne.b));
                let step = Isometry3::from_parts(
                    Translation3::new(xi[0], xi[1], xi[2]),
                    UnitQuaternion::from_scaled_axis(Vector3::new(xi[3], xi[4], xi[5])),
                );
                let t_new = step * t;
                match self.normal_equations(&t_new, cl, Some(sigma)) {
                    Some(ne) if ne.cost <= cur_ne.cost => {
                        t = t_new;
                        cur_ne = ne;
                        lambda = (lambda * 0.3).max(1e-6);
                        if xi.fixed_rows::<3>(0).norm() < 1e-4
                            && xi.fixed_rows::<3>(3).norm() < 1e-4
                        {
                            break;
                        }
                    }
                    _ => {
                        lambda *= 10.0;
                        if lambda > 1e3 {
                            break;
                        }
                    }
                }
            }
        }
        // The result's support, counted at the final pose.
        let fl = &cur.levels[cfg.finest_level];
        let Normal {
            h,
            inliers: n_in,
            sigma: grey_sigma,
            ..
        } = self.normal_equations(&t, fl, None)?;
        let n = self.samples.len();
        let frac = n_in as f64 / n as f64;
        if frac < cfg.min_inlier_fraction {
            return None;
        }
        let pose = ref_pose * t.inverse();
        // H is in whitened units over n correlated pixels; as DVO's, its inverse is far
        // too confident. One pixel in 50 counts as independent.
        let cov_left = h.try_inverse()? * (n as f64 / 50.0).max(1.0);
        // T' = exp(ξ) T ⇒ pose' = pose · exp(−ξ): ξ is (minus) a right perturbation of
        // the pose in camera axes; position in map axes rotates by R_map_cam.
        let r = pose.rotation.to_rotation_matrix().into_inner();
        let mut j = Matrix6::<f64>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        j.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&Matrix3::identity());
        let covariance = j * cov_left * j.transpose();
        Some(DenseResult {
            pose,
            covariance,
            inliers: n_in,
            inlier_fraction: frac,
            grey_sigma: f64::from(grey_sigma),
        })
    }

    /// Reference pixels of a level: valid depth and a grey gradient, on a regular
    /// subsample when there are more than `max_points`.
    fn select(&mut self, rl: &Level, cfg: &DenseConfig) {
        self.samples.clear();
        let g2 = (cfg.min_gradient * cfg.min_gradient) as f32;
        let (w, h) = (rl.w, rl.h);
        // Depth around the pixel too: an edge next to a depth hole (a silhouette, the
        // image border) does not move like the surface behind it.
        let usable = |i: usize| {
            rl.gx[i] * rl.gx[i] + rl.gy[i] * rl.gy[i] >= g2
                && [i - w, i - 1, i, i + 1, i + w]
                    .iter()
                    .all(|&j| rl.depth[j] > 0.0)
        };
        let mut cand = 0usize;
        for y in 2..h - 2 {
            for x in 2..w - 2 {
                if usable(y * w + x) {
                    cand += 1;
                }
            }
        }
        let stride = cand.div_ceil(cfg.max_points).max(1);
        let mut c = 0usize;
        for y in 2..h - 2 {
            for x in 2..w - 2 {
                let i = y * w + x;
                let z = rl.depth[i];
                if usable(i) {
                    c += 1;
                    if !c.is_multiple_of(stride) {
                        continue;
                    }
                    let px = (x as f32 - rl.cx) / rl.fx * z;
                    let py = (y as f32 - rl.cy) / rl.fy * z;
                    self.samples.push(Sample {
                        p: [px, py, z],
                        i: rl.gray[i],
                    });
                }
            }
        }
    }

    /// Gauss–Newton normal equations at `t` (whitened, robust-weighted), with the mean
    /// robust cost. The grey residual's scale is `sigma` or, without, estimated from
    /// its median absolute deviation; a brightness offset between the frames
    /// (auto-exposure) is taken out as the median residual.
    fn normal_equations(
        &mut self,
        t: &Isometry3<f64>,
        cl: &Level,
        sigma: Option<f32>,
    ) -> Option<Normal> {
        let (w, h) = (cl.w, cl.h);
        let rm = t.rotation.to_rotation_matrix().into_inner().cast::<f32>();
        let tv = t.translation.vector.cast::<f32>();
        // Pass 1: grey residuals (for the robust scale and the brightness offset).
        self.res.clear();
        let mut warped = std::mem::take(&mut self.warped);
        warped.clear();
        for s in &self.samples {
            let p = rm * Vector3::new(s.p[0], s.p[1], s.p[2]) + tv;
            if p.z < 0.1 {
                continue;
            }
            let u = cl.fx * p.x / p.z + cl.cx;
            let v = cl.fy * p.y / p.z + cl.cy;
            if !(u >= 1.0 && v >= 1.0 && u < (w - 2) as f32 && v < (h - 2) as f32) {
                continue;
            }
            let g = bilinear(&cl.gray, w, u, v);
            if !g.is_finite() {
                continue;
            }
            let r = g - s.i;
            self.res.push(r);
            warped.push((u, v, [p.x, p.y, p.z], r));
        }
        if warped.len() < 100 {
            self.warped = warped;
            return None;
        }
        let tmp = &mut self.res;
        let mid = tmp.len() / 2;
        let offset = *tmp.select_nth_unstable_by(mid, f32::total_cmp).1;
        for r in tmp.iter_mut() {
            *r = (*r - offset).abs();
        }
        let sigma = match sigma {
            Some(s) => s,
            None => (1.4826 * *tmp.select_nth_unstable_by(mid, f32::total_cmp).1).max(1.0),
        };
        let k_i = 1.345 * sigma;
        let mut hm = [0.0f64; 21];
        let mut bv = [0.0f64; 6];
        // H += wgt·j·jᵀ, b += wgt·j·r (wgt: robust weight over the variance).
        let mut add = |j: &[f32; 6], r: f32, wgt: f32| {
            let mut q = 0;
            for a in 0..6 {
                let ja = f64::from(j[a] * wgt);
                bv[a] += ja * f64::from(r);
                for jb in &j[a..] {
                    hm[q] += ja * f64::from(*jb);
                    q += 1;
                }
            }
        };
        let mut n_in = 0usize;
        let mut cost = 0.0f64;
        let k_d = 1.345f32;
        let huber = |e: f32, k: f32| {
            let a = e.abs();
            f64::from(if a <= k {
                0.5 * a * a
            } else {
                k * (a - 0.5 * k)
            })
        };
        for &(u, v, p, r0) in &warped {
            let [x, y, z] = p;
            let iz = 1.0 / z;
            let r = r0 - offset;
            // Grey term.
            let gxv = bilinear(&cl.gx, w, u, v);
            let gyv = bilinear(&cl.gy, w, u, v);
            if !(gxv.is_finite() && gyv.is_finite()) {
                continue;
            }
            let a = gxv * cl.fx * iz;
            let b = gyv * cl.fy * iz;
            let c = -(a * x + b * y) * iz;
            let jg = [a, b, c, y * c - z * b, z * a - x * c, x * b - y * a];
            let ar = r.abs();
            let wi = if ar <= k_i { 1.0 } else { k_i / ar };
            let inlier_grey = ar <= 3.0 * sigma;
            add(&jg, r, wi / (sigma * sigma));
            cost += huber(r / sigma, 1.345);
            // Depth term, where the current frame has depth on one surface around it.
            let (x0, y0) = (u as usize, v as usize);
            let i0 = y0 * w + x0;
            let zs = [
                cl.depth[i0],
                cl.depth[i0 + 1],
                cl.depth[i0 + w],
                cl.depth[i0 + w + 1],
            ];
            let mut inlier_depth = false;
            // A depth outside the gate costs what one at the gate does.
            let mut depth_cost = huber(10.0, k_d);
            if zs.iter().all(|&d| d > 0.0) {
                let (lo, hi) = zs
                    .iter()
                    .fold((f32::MAX, 0.0f32), |(l, hh), &d| (l.min(d), hh.max(d)));
                if hi - lo < 0.05 * hi + 0.01 {
                    let (ax, ay) = (u - x0 as f32, v - y0 as f32);
                    let zc = (1.0 - ay) * ((1.0 - ax) * zs[0] + ax * zs[1])
                        + ay * ((1.0 - ax) * zs[2] + ax * zs[3]);
                    let dzx = (1.0 - ay) * (zs[1] - zs[0]) + ay * (zs[3] - zs[2]);
                    let dzy = (1.0 - ax) * (zs[2] - zs[0]) + ax * (zs[3] - zs[1]);
                    let rd = zc - z;
                    let sd = depth_sigma(zc);
                    if rd.abs() < 0.1 + 10.0 * sd {
                        let a = dzx * cl.fx * iz;
                        let b = dzy * cl.fy * iz;
                        let c = -(a * x + b * y) * iz - 1.0;
                        let jd = [a, b, c, y * c - z * b, z * a - x * c, x * b - y * a];
                        let e = rd / sd;
                        depth_cost = huber(e, k_d).min(depth_cost);
                        let wd = if e.abs() <= k_d { 1.0 } else { k_d / e.abs() };
                        add(&jd, rd, wd / (sd * sd));
                        inlier_depth = e.abs() <= 3.0;
                    }
                }
                cost += depth_cost;
            }
            if inlier_grey && inlier_depth {
                n_in += 1;
            }
        }
        let warped_len = warped.len().max(1);
        self.warped = warped;
        let mut hmat = Matrix6::<f64>::zeros();
        let mut q = 0;
        for a in 0..6 {
            for bb in a..6 {
                hmat[(a, bb)] = hm[q];
                hmat[(bb, a)] = hm[q];
                q += 1;
            }
        }
        Some(Normal {
            h: hmat,
            b: Vector6::from_column_slice(&bv),
            inliers: n_in,
            sigma,
            cost: cost / warped_len as f64,
        })
    }
}

/// The normal equations of one linearization.
#[derive(Debug, Clone, Copy)]
struct Normal {
    h: Matrix6<f64>,
    b: Vector6<f64>,
    inliers: usize,
    /// Grey scale used.
    sigma: f32,
    /// Mean robust cost per sample.
    cost: f64,
}

/// Halves a level: 2 × 2 mean of grey; of depth the mean of the valid ones when they
/// lie on one surface.
fn downsample(a: &Level, b: &mut Level) {
    let (w2, h2) = (a.w / 2, a.h / 2);
    b.w = w2;
    b.h = h2;
    b.fx = a.fx * 0.5;
    b.fy = a.fy * 0.5;
    b.cx = (a.cx + 0.5) * 0.5 - 0.5;
    b.cy = (a.cy + 0.5) * 0.5 - 0.5;
    b.gray.clear();
    b.depth.clear();
    for y in 0..h2 {
        let r0 = 2 * y * a.w;
        let r1 = r0 + a.w;
        for x in 0..w2 {
            let (i, j) = (r0 + 2 * x, r1 + 2 * x);
            b.gray
                .push(0.25 * (a.gray[i] + a.gray[i + 1] + a.gray[j] + a.gray[j + 1]));
            let (mut s, mut n, mut lo, mut hi) = (0.0f32, 0u32, f32::MAX, 0.0f32);
            for z in [a.depth[i], a.depth[i + 1], a.depth[j], a.depth[j + 1]] {
                if z > 0.0 {
                    s += z;
                    n += 1;
                    lo = lo.min(z);
                    hi = hi.max(z);
                }
            }
            b.depth.push(if n >= 2 && hi - lo < 0.03 * hi + 0.01 {
                s / n as f32
            } else {
                0.0
            });
        }
    }
}

/// Bilinear sample at (u, v), which must lie inside `[0, w−2] × [0, h−2]`.
fn bilinear(img: &[f32], w: usize, u: f32, v: f32) -> f32 {
    let (x0, y0) = (u as usize, v as usize);
    let (ax, ay) = (u - x0 as f32, v - y0 as f32);
    let i = y0 * w + x0;
    (1.0 - ay) * ((1.0 - ax) * img[i] + ax * img[i + 1])
        + ay * ((1.0 - ax) * img[i + w] + ax * img[i + w + 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_problems_name_their_key() {
        assert!(DenseConfig::default().problems().is_empty());
        let bad = DenseConfig {
            finest_level: 3,
            coarsest_level: 2,
            min_gradient: f64::NAN,
            ..DenseConfig::default()
        };
        let keys: Vec<_> = bad.problems().into_iter().map(|p| p.key).collect();
        assert_eq!(keys, ["dense.coarsest_level", "dense.min_gradient"]);
        let cfg = crate::SlamConfig {
            dense: bad,
            ..crate::SlamConfig::default()
        };
        assert!(
            cfg.validate()
                .iter()
                .any(|p| p.key == "dense.coarsest_level")
        );
    }

    #[test]
    fn halving_keeps_one_surface_and_drops_mixed_depth() {
        let a = Level {
            w: 4,
            h: 2,
            fx: 100.0,
            fy: 100.0,
            cx: 1.5,
            cy: 0.5,
            gray: vec![0.0, 4.0, 10.0, 10.0, 8.0, 4.0, 10.0, 10.0],
            depth: vec![1.0, 1.01, 1.0, 3.0, 1.0, 0.0, 1.0, 3.0],
            ..Level::default()
        };
        let mut b = Level::default();
        downsample(&a, &mut b);
        assert_eq!((b.w, b.h), (2, 1));
        assert_eq!(b.gray, vec![4.0, 10.0]);
        assert!((b.depth[0] - 1.00333).abs() < 1e-4, "{:?}", b.depth);
        assert_eq!(b.depth[1], 0.0, "1 m and 3 m are two surfaces");
        assert_eq!((b.fx, b.cx, b.cy), (50.0, 0.5, 0.0));
    }
}
