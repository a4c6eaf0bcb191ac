//! The SE(3) pose graph: keyframe poses linked by odometry (neighbour), loop closure and
//! proximity edges; sparse Levenberg–Marquardt with a Cauchy kernel on loop/proximity
//! edges, then rejection of the loop edges whose error stays too large.
//!
//! On a level floor (`[slam.tracking] planar`) every free node also has a unary prior:
//! its base's height and tilt off the floor ([`Floor::error`]), weighed by
//! `floor_sigma_m` / `floor_sigma_deg`, so a loop edge's small height and tilt errors do
//! not lift the map off the floor (RTAB-Map optimizes in 3 dof under `Reg/Force3DoF`).
//!
//! Residual of an edge i→j with measurement Z: `e = log(Z⁻¹ · Tᵢ⁻¹ · Tⱼ)` (translation,
//! rotation vector), right perturbations of the poses, Jacobians by central differences
//! (a dozen pose products per edge; the graphs here have hundreds of edges). The normal
//! equations are solved by a sparse block Cholesky in minimum-degree order
//! ([`crate::block_cholesky`]): in chronological order (the skyline solver this
//! replaced) every loop edge back to the first lap filled the envelope up to it, and the
//! factor grew dense and cubic in the keyframes lap after lap.

use std::collections::HashMap;

use nalgebra::{Isometry3, Matrix6, SMatrix, Vector6};
use serde::{Deserialize, Serialize};

use crate::block_cholesky::BlockCholesky;
use crate::geometry::{Floor, exp_decoupled, log_decoupled};

/// The kind of an edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeKind {
    /// Between consecutive keyframes (tracking or fused odometry).
    Neighbor,
    /// Appearance-based loop closure.
    Loop,
    /// Proximity link by space.
    Proximity,
    /// Localization against a saved map (not stored with the map).
    Localization,
}

impl EdgeKind {
    /// Stored integer code.
    pub fn code(self) -> i64 {
        match self {
            EdgeKind::Neighbor => 0,
            EdgeKind::Loop => 1,
            EdgeKind::Proximity => 2,
            EdgeKind::Localization => 3,
        }
    }
    /// From the stored code.
    pub fn from_code(c: i64) -> Option<EdgeKind> {
        Some(match c {
            0 => EdgeKind::Neighbor,
            1 => EdgeKind::Loop,
            2 => EdgeKind::Proximity,
            3 => EdgeKind::Localization,
            _ => return None,
        })
    }
    /// Whether the robust kernel and the rejection check apply.
    pub fn is_loop_like(self) -> bool {
        !matches!(self, EdgeKind::Neighbor)
    }
}

/// One edge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Edge {
    /// From node.
    pub from: u64,
    /// To node.
    pub to: u64,
    /// Measured `T_from_to`.
    pub t: Isometry3<f64>,
    /// Information (inverse covariance) of `[translation, rotation]`.
    pub info: Matrix6<f64>,
    /// Kind.
    pub kind: EdgeKind,
}

/// Optimizer settings (`[slam.graph]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraphConfig {
    /// LM iterations at most (default 20).
    pub iterations: usize,
    /// Cauchy kernel scale on loop/proximity edges, in σ (default 3).
    pub robust_sigma: f64,
    /// A loop/proximity edge whose χ² (6 dof) exceeds this after optimization is
    /// rejected and the graph re-optimized without it (default 40; RTAB-Map's
    /// `RGBD/OptimizeMaxError` in spirit).
    pub max_chi2: f64,
    /// On a level floor: σ of a keyframe base's height off the floor, m (default 0.01).
    pub floor_sigma_m: f64,
    /// On a level floor: σ of its tilt, deg (default 0.5).
    pub floor_sigma_deg: f64,
}

impl Default for GraphConfig {
    fn default() -> Self {
        GraphConfig {
            iterations: 20,
            robust_sigma: 3.0,
            max_chi2: 40.0,
            floor_sigma_m: 0.01,
            floor_sigma_deg: 0.5,
        }
    }
}

/// The pose graph.
#[derive(Debug, Clone, Default)]
pub struct PoseGraph {
    /// Node poses (`T_map_camera`), by id.
    pub poses: HashMap<u64, Isometry3<f64>>,
    /// Nodes that do not move (the first node; a loaded map in localization mode).
    pub fixed: std::collections::HashSet<u64>,
    /// Edges.
    pub edges: Vec<Edge>,
    /// The floor the free nodes are held to (a ground robot), if any.
    pub floor: Option<Floor>,
}

/// What an optimization did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OptimizeReport {
    /// Iterations run.
    pub iterations: usize,
    /// Total χ² before.
    pub chi2_before: f64,
    /// Total χ² after.
    pub chi2_after: f64,
    /// Loop/proximity edges rejected (from, to, χ²).
    pub rejected: Vec<(u64, u64, f64)>,
}

fn residual(e: &Edge, ti: &Isometry3<f64>, tj: &Isometry3<f64>) -> Vector6<f64> {
    log_decoupled(&(e.t.inverse() * ti.inverse() * tj))
}

/// The floor prior's whitened residual of node pose `t`.
fn floor_residual(f: &Floor, cfg: &GraphConfig, t: &Isometry3<f64>) -> nalgebra::Vector3<f64> {
    let e = f.error(t);
    let st = cfg.floor_sigma_deg.to_radians();
    nalgebra::Vector3::new(e.x / cfg.floor_sigma_m, e.y / st, e.z / st)
}

impl PoseGraph {
    /// Total weighted χ² (robust kernel on loop-like edges).
    pub fn chi2(&self, cfg: &GraphConfig) -> f64 {
        self.floor_chi2(cfg)
            + self
                .edges
                .iter()
                .filter_map(|e| {
                    let (ti, tj) = (self.poses.get(&e.from)?, self.poses.get(&e.to)?);
                    let r = residual(e, ti, tj);
                    let c = (r.transpose() * e.info * r)[(0, 0)];
                    Some(if e.kind.is_loop_like() {
                        let s2 = cfg.robust_sigma * cfg.robust_sigma;
                        s2 * (1.0 + c / s2).ln()
                    } else {
                        c
                    })
                })
                .sum::<f64>()
    }

    /// χ² of the floor prior over the free nodes (0 without a floor).
    fn floor_chi2(&self, cfg: &GraphConfig) -> f64 {
        let Some(f) = &self.floor else {
            return 0.0;
        };
        self.poses
            .iter()
            .filter(|(id, _)| !self.fixed.contains(id))
            .map(|(_, t)| floor_residual(f, cfg, t).norm_squared())
            .sum()
    }

    /// χ² of one edge.
    pub fn edge_chi2(&self, e: &Edge) -> Option<f64> {
        let (ti, tj) = (self.poses.get(&e.from)?, self.poses.get(&e.to)?);
        let r = residual(e, ti, tj);
        Some((r.transpose() * e.info * r)[(0, 0)])
    }

    /// Levenberg–Marquardt over the free nodes.
    pub fn optimize(&mut self, cfg: &GraphConfig) -> OptimizeReport {
        let mut ids: Vec<u64> = self
            .poses
            .keys()
            .copied()
            .filter(|id| !self.fixed.contains(id))
            .collect();
        ids.sort_unstable();
        let mut rep = OptimizeReport {
            chi2_before: self.chi2(cfg),
            ..Default::default()
        };
        rep.chi2_after = rep.chi2_before;
        if ids.is_empty() || self.edges.is_empty() {
            return rep;
        }
        let index: HashMap<u64, usize> = ids.iter().enumerate().map(|(i, &id)| (id, i)).collect();
        let nb = ids.len();
        let pairs: Vec<(usize, usize)> = self
            .edges
            .iter()
            .filter_map(|e| Some((*index.get(&e.from)?, *index.get(&e.to)?)))
            .collect();
        let pattern = BlockCholesky::new(nb, &pairs);
        let mut lambda = 1e-4;
        let mut cost = rep.chi2_before;
        for it in 0..cfg.iterations {
            rep.iterations = it + 1;
            let mut h = pattern.clone();
            let mut g = vec![0.0; nb * 6];
            for e in &self.edges {
                let (Some(ti), Some(tj)) = (self.poses.get(&e.from), self.poses.get(&e.to)) else {
                    continue;
                };
                let r = residual(e, ti, tj);
                let mut w = 1.0;
                if e.kind.is_loop_like() {
                    let c = (r.transpose() * e.info * r)[(0, 0)];
                    let s2 = cfg.robust_sigma * cfg.robust_sigma;
                    w = 1.0 / (1.0 + c / s2);
                }
                let ii = index.get(&e.from).copied();
                let jj = index.get(&e.to).copied();
                let eps = 1e-6;
                let mut ji = SMatrix::<f64, 6, 6>::zeros();
                let mut jj_m = SMatrix::<f64, 6, 6>::zeros();
                for k in 0..6 {
                    let mut d = Vector6::zeros();
                    d[k] = eps;
                    if ii.is_some() {
                        let rp = residual(e, &(ti * exp_decoupled(&d)), tj);
                        let rm = residual(e, &(ti * exp_decoupled(&-d)), tj);
                        ji.set_column(k, &((rp - rm) / (2.0 * eps)));
                    }
                    if jj.is_some() {
                        let rp = residual(e, ti, &(tj * exp_decoupled(&d)));
                        let rm = residual(e, ti, &(tj * exp_decoupled(&-d)));
                        jj_m.set_column(k, &((rp - rm) / (2.0 * eps)));
                    }
                }
                let om = e.info * w;
                let blocks = [(ii, ji), (jj, jj_m)];
                for (a, ja) in blocks.iter() {
                    let Some(a) = *a else { continue };
                    let ga = ja.transpose() * om * r;
                    for k in 0..6 {
                        g[a * 6 + k] += ga[k];
                    }
                    for (b, jb) in blocks.iter() {
                        let Some(b) = *b else { continue };
                        // Each pair of nodes once: (a, b) adds its transpose at (b, a).
                        if b > a {
                            continue;
                        }
                        h.add(a, b, &(ja.transpose() * om * jb));
                    }
                }
            }
            if let Some(f) = &self.floor {
                let eps = 1e-6;
                for (a, id) in ids.iter().enumerate() {
                    let t = self.poses[id];
                    let r = floor_residual(f, cfg, &t);
                    let mut j = SMatrix::<f64, 3, 6>::zeros();
                    for k in 0..6 {
                        let mut d = Vector6::zeros();
                        d[k] = eps;
                        let rp = floor_residual(f, cfg, &(t * exp_decoupled(&d)));
                        let rm = floor_residual(f, cfg, &(t * exp_decoupled(&-d)));
                        j.set_column(k, &((rp - rm) / (2.0 * eps)));
                    }
                    let ga = j.transpose() * r;
                    for k in 0..6 {
                        g[a * 6 + k] += ga[k];
                    }
                    h.add(a, a, &(j.transpose() * j));
                }
            }
            // Damping (Marquardt: scaled diagonal) and a tiny absolute term that fixes the
            // gauge when no node is fixed.
            let diag: Vec<Vector6<f64>> = (0..nb).map(|i| h.diagonal(i)).collect();
            let mut accepted = false;
            for _ in 0..8 {
                let mut hd = h.clone();
                for (i, d) in diag.iter().enumerate() {
                    hd.add_diagonal(i, &(d * lambda + Vector6::repeat(1e-9)));
                }
                if !hd.factor() {
                    lambda *= 10.0;
                    continue;
                }
                let mut dx: Vec<f64> = g.iter().map(|v| -v).collect();
                hd.solve(&mut dx);
                let old: Vec<Isometry3<f64>> = ids.iter().map(|id| self.poses[id]).collect();
                for (k, id) in ids.iter().enumerate() {
                    let d = Vector6::from_column_slice(&dx[k * 6..k * 6 + 6]);
                    if let Some(p) = self.poses.get_mut(id) {
                        *p *= exp_decoupled(&d);
                    }
                }
                let new_cost = self.chi2(cfg);
                if new_cost.is_finite() && new_cost < cost {
                    let rel = (cost - new_cost) / cost.max(1e-12);
                    cost = new_cost;
                    lambda = (lambda / 3.0).max(1e-9);
                    accepted = true;
                    if rel < 1e-6 {
                        rep.chi2_after = cost;
                        return rep;
                    }
                    break;
                }
                for (k, id) in ids.iter().enumerate() {
                    self.poses.insert(*id, old[k]);
                }
                lambda *= 4.0;
            }
            if !accepted {
                break;
            }
        }
        rep.chi2_after = cost;
        rep
    }

    /// Optimizes, then removes the loop-like edges whose χ² exceeds `max_chi2` (worst
    /// first, one at a time, re-optimizing from the pre-optimization poses each time).
    pub fn optimize_and_reject(&mut self, cfg: &GraphConfig) -> OptimizeReport {
        let start = self.poses.clone();
        let mut rep = self.optimize(cfg);
        let mut rejected = Vec::new();
        loop {
            let worst = self
                .edges
                .iter()
                .enumerate()
                .filter(|(_, e)| e.kind.is_loop_like())
                .filter_map(|(i, e)| Some((i, self.edge_chi2(e)?)))
                .max_by(|a, b| a.1.total_cmp(&b.1));
            match worst {
                Some((i, c)) if c > cfg.max_chi2 => {
                    let e = self.edges.remove(i);
                    rejected.push((e.from, e.to, c));
                    self.poses = start.clone();
                    rep = self.optimize(cfg);
                }
                _ => break,
            }
        }
        rep.rejected = rejected;
        rep
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn info(s_t: f64, s_r: f64) -> Matrix6<f64> {
        let mut m = Matrix6::zeros();
        for i in 0..3 {
            m[(i, i)] = 1.0 / (s_t * s_t);
            m[(i + 3, i + 3)] = 1.0 / (s_r * s_r);
        }
        m
    }

    /// A square loop with drifting odometry: the loop edge pulls the end back.
    #[test]
    fn a_loop_edge_removes_drift_and_a_false_one_is_rejected() {
        let mut g = PoseGraph::default();
        let step = Isometry3::from_parts(
            Translation3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2 / 5.0),
        );
        let drift = Isometry3::from_parts(
            Translation3::new(0.01, 0.005, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.01),
        );
        let mut truth = vec![Isometry3::identity()];
        let mut est = vec![Isometry3::identity()];
        for k in 1..=20 {
            truth.push(truth[k - 1] * step);
            est.push(est[k - 1] * step * drift);
            g.edges.push(Edge {
                from: k as u64 - 1,
                to: k as u64,
                t: step * drift,
                info: info(0.02, 0.01),
                kind: EdgeKind::Neighbor,
            });
        }
        for (k, p) in est.iter().enumerate() {
            g.poses.insert(k as u64, *p);
        }
        g.fixed.insert(0);
        let end_err =
            |g: &PoseGraph| (g.poses[&20].translation.vector - truth[20].translation.vector).norm();
        let before = end_err(&g);
        g.edges.push(Edge {
            from: 0,
            to: 20,
            t: truth[0].inverse() * truth[20],
            info: info(0.01, 0.005),
            kind: EdgeKind::Loop,
        });
        // A wrong loop: 5 m off.
        g.edges.push(Edge {
            from: 5,
            to: 15,
            t: Isometry3::translation(5.0, 0.0, 0.0),
            info: info(0.01, 0.005),
            kind: EdgeKind::Loop,
        });
        let rep = g.optimize_and_reject(&GraphConfig::default());
        let after = end_err(&g);
        assert!(after < 0.2 * before, "{before} → {after}");
        assert_eq!(rep.rejected.len(), 1, "{rep:?}");
        assert_eq!((rep.rejected[0].0, rep.rejected[0].1), (5, 15));
    }

    /// A loop edge that says the end is 5 cm up and tilted lifts the map without the
    /// floor prior, and not with a tight one. (The SLAM flattens such an edge before it
    /// gets to the graph; the prior holds what is left.)
    #[test]
    fn the_floor_prior_holds_a_lifting_loop_edge_down() {
        let step = Isometry3::from_parts(
            Translation3::new(0.5, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3),
        );
        let build = |floor: Option<Floor>| {
            let mut g = PoseGraph {
                floor,
                ..Default::default()
            };
            let mut p = Isometry3::identity();
            for k in 0..10u64 {
                g.poses.insert(k, p);
                if k > 0 {
                    g.edges.push(Edge {
                        from: k - 1,
                        to: k,
                        t: step,
                        info: info(0.05, 0.02),
                        kind: EdgeKind::Neighbor,
                    });
                }
                p *= step;
            }
            g.fixed.insert(0);
            let lifted = Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 0.05),
                UnitQuaternion::from_euler_angles(0.02, 0.0, 0.0),
            );
            g.edges.push(Edge {
                from: 0,
                to: 9,
                t: g.poses[&9] * lifted,
                info: info(0.005, 0.002),
                kind: EdgeKind::Loop,
            });
            g.optimize(&GraphConfig {
                floor_sigma_m: 0.001,
                floor_sigma_deg: 0.05,
                ..Default::default()
            });
            g
        };
        let free = build(None);
        let floor = Floor {
            t_base_cam: Isometry3::identity(),
            t_map_floor: Isometry3::identity(),
        };
        let held = build(Some(floor));
        let z = |g: &PoseGraph| g.poses[&9].translation.vector.z;
        assert!(z(&free) > 0.015, "{}", z(&free));
        assert!(z(&held).abs() < 0.005, "{} vs {}", z(&held), z(&free));
        let tilt = |g: &PoseGraph| floor.error(&g.poses[&9]).fixed_rows::<2>(1).norm();
        assert!(
            tilt(&held) < 0.2 * tilt(&free),
            "{} vs {}",
            tilt(&held),
            tilt(&free)
        );
    }
}
