//! Local bundle adjustment of the newest keyframes.
//!
//! An RGB-D camera measures each corner's depth, so a point is anchored in the keyframe
//! that first saw it (its pixel and measured depth) and is not a free variable: the
//! adjustment moves only keyframe poses. Every later keyframe that tracked the point
//! gives a reprojection residual (pixel and disparity, as the tracker's PnP) between
//! the anchor's pose and its own, so a keyframe is held by the keyframes before it
//! *and* by those after it, instead of by the single PnP solution it was made with.
//! Poses outside the window (the anchors of older points) are fixed and hold the gauge.
//! ORB-SLAM's local BA does the same over its covisibility window with the points free;
//! with the depth measured, anchoring them keeps the problem to 6 unknowns a keyframe
//! (a dense 6n × 6n system, n ≤ a dozen).

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Matrix3x6, Point3, Vector3};

use crate::camera::Intrinsics;
use crate::frontend::{CHI2_2, CHI2_3, chi2, huber_weight, point_residual, projection_jacobian};
use crate::geometry::{exp_decoupled, skew};

/// One observation: the point anchored in pose `anchor` seen by pose `observer`.
#[derive(Debug, Clone, Copy)]
pub struct BaObservation {
    /// Index of the pose the point is anchored in.
    pub anchor: usize,
    /// The point in the anchor's camera frame, m.
    pub p_anchor: Vector3<f64>,
    /// Index of the observing pose.
    pub observer: usize,
    /// The observer's keypoint (ideal pinhole pixel), px.
    pub uv: [f64; 2],
    /// The observer's measured depth of it, m (0 = none).
    pub z: f64,
}

/// What an adjustment did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BaReport {
    /// Observations used (inliers at the end).
    pub inliers: usize,
    /// Observations dropped as outliers.
    pub outliers: usize,
    /// Robust cost before and after (sum of χ² of the inliers, clipped by Huber).
    pub cost_before: f64,
    /// See `cost_before`.
    pub cost_after: f64,
    /// Iterations run.
    pub iterations: usize,
}

/// Residual (whitened by `sigma`) of observation `o`, with the observer-frame point
/// and the world point; `None` behind the camera or off the image model.
fn residual(
    k: &Intrinsics,
    poses: &[Isometry3<f64>],
    o: &BaObservation,
    sigma: f64,
) -> Option<(Vector3<f64>, Vector3<f64>, Vector3<f64>)> {
    let pw = (poses[o.anchor] * Point3::from(o.p_anchor)).coords;
    let pc = (poses[o.observer].inverse() * Point3::from(pw)).coords;
    point_residual(k, &pc, o.uv, o.z, sigma).map(|r| (r, pc, pw))
}

fn huber_cost(e: f64) -> f64 {
    let h = CHI2_2;
    if e <= h { e } else { 2.0 * (h * e).sqrt() - h }
}

/// Adjusts the poses (`T_map_camera`) not marked `fixed` to the observations,
/// Levenberg–Marquardt with a Huber kernel; outliers (χ² above the 95 % gate ×16 at the
/// start poses, then ×4 and ×1 at the adjusted ones) are dropped. If no pose is fixed the first
/// one is held. Poses are changed only if the robust cost went down.
pub fn adjust(
    k: &Intrinsics,
    poses: &mut [Isometry3<f64>],
    fixed: &[bool],
    obs: &[BaObservation],
    sigma: f64,
    max_iterations: usize,
) -> BaReport {
    let n = poses.len();
    let mut fixed = fixed.to_vec();
    if !fixed.iter().any(|&f| f) && n > 0 {
        fixed[0] = true;
    }
    // Block index of each free pose.
    let mut block = vec![usize::MAX; n];
    let mut nb = 0;
    for i in 0..n {
        if !fixed[i] {
            block[i] = nb;
            nb += 1;
        }
    }
    let mut report = BaReport::default();
    if nb == 0 || obs.is_empty() {
        return report;
    }
    let sigma = sigma.max(0.1);
    let mut inl: Vec<bool> = obs
        .iter()
        .map(|o| {
            residual(k, poses, o, sigma).is_some_and(|(r, _, _)| {
                let (e, g) = chi2(&r, o.z > 0.0);
                e < 16.0 * g
            })
        })
        .collect();
    let cost = |poses: &[Isometry3<f64>], inl: &[bool]| -> f64 {
        obs.iter()
            .zip(inl)
            .filter(|(_, ok)| **ok)
            .map(|(o, _)| {
                residual(k, poses, o, sigma)
                    .map_or(4.0 * CHI2_3, |(r, _, _)| huber_cost(chi2(&r, o.z > 0.0).0))
            })
            .sum()
    };
    let start = poses.to_vec();
    report.cost_before = cost(poses, &inl);
    let mut cur = report.cost_before;
    let mut lambda = 1e-4;
    let dim = 6 * nb;
    let mut h = DMatrix::<f64>::zeros(dim, dim);
    let mut g = DVector::<f64>::zeros(dim);
    let huber = CHI2_2.sqrt();
    for iter in 0..max_iterations {
        report.iterations = iter + 1;
        h.fill(0.0);
        g.fill(0.0);
        for (o, &ok) in obs.iter().zip(&inl) {
            if !ok || o.anchor == o.observer {
                continue;
            }
            let Some((r, pc, pw)) = residual(k, poses, o, sigma) else {
                continue;
            };
            let (e, _) = chi2(&r, o.z > 0.0);
            let w = huber_weight(e, huber);
            let mut dp = projection_jacobian(k, &pc, sigma);
            let mut rr = r;
            if o.z <= 0.0 {
                dp.row_mut(2).fill(0.0);
                rr.z = 0.0;
            }
            // p_c = R_oᵀ (p_w − t_o); left perturbations exp(δ)·T of both poses:
            // ∂p_c/∂δ_anchor = R_oᵀ [I, −[p_w]×], ∂p_c/∂δ_observer = −R_oᵀ [I, −[p_w]×].
            let rot_t = poses[o.observer]
                .rotation
                .to_rotation_matrix()
                .into_inner()
                .transpose();
            let mut dw = Matrix3x6::<f64>::zeros();
            dw.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&Matrix3::identity());
            dw.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-skew(&pw)));
            let ja = dp * rot_t * dw;
            let blocks = [(block[o.anchor], ja), (block[o.observer], -ja)];
            for &(bi, ji) in &blocks {
                if bi == usize::MAX {
                    continue;
                }
                let gi = w * ji.transpose() * rr;
                let mut gv = g.rows_mut(6 * bi, 6);
                gv += gi;
                for &(bj, jj) in &blocks {
                    if bj == usize::MAX {
                        continue;
                    }
                    let hij = w * ji.transpose() * jj;
                    let mut hv = h.view_mut((6 * bi, 6 * bj), (6, 6));
                    hv += hij;
                }
            }
        }
        // Levenberg–Marquardt: try steps until one lowers the cost.
        let mut stepped = false;
        for _ in 0..6 {
            let mut hd = h.clone();
            for i in 0..dim {
                hd[(i, i)] += lambda * h[(i, i)].max(1e-6) + 1e-9;
            }
            let Some(ch) = hd.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let dx = -ch.solve(&g);
            let mut trial = poses.to_vec();
            for i in 0..n {
                if block[i] != usize::MAX {
                    let d = dx.rows(6 * block[i], 6).into_owned();
                    let d6 = nalgebra::Vector6::from_column_slice(d.as_slice());
                    trial[i] = exp_decoupled(&d6) * trial[i];
                }
            }
            let c = cost(&trial, &inl);
            if c < cur {
                poses.copy_from_slice(&trial);
                stepped = (cur - c) > 1e-9 * cur && dx.norm() > 1e-9;
                cur = c;
                lambda = (lambda * 0.3).max(1e-7);
                break;
            }
            lambda *= 10.0;
        }
        // Outliers are re-selected at the new poses on the first iterations, the gate
        // narrowing from 16× to 4× to the 95 % χ² bound.
        if iter < 3 {
            let scale = [4.0, 1.0, 1.0][iter];
            for (i, o) in obs.iter().enumerate() {
                inl[i] = residual(k, poses, o, sigma).is_some_and(|(r, _, _)| {
                    let (e, g) = chi2(&r, o.z > 0.0);
                    e < scale * g
                });
            }
            cur = cost(poses, &inl);
        } else if !stepped {
            break;
        }
    }
    report.cost_after = cur;
    report.inliers = inl.iter().filter(|&&b| b).count();
    report.outliers = obs.len() - report.inliers;
    // A cost on a different inlier set is not comparable: judge on the final set.
    if cost(&start, &inl) < cur {
        poses.copy_from_slice(&start);
        report.cost_after = cost(&start, &inl);
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn cam() -> Intrinsics {
        Intrinsics::d435_640x480()
    }

    /// Three keyframes along x looking down z at a wall of points; the middle one
    /// perturbed. The adjustment brings it back from the points the others share.
    #[test]
    fn a_perturbed_keyframe_is_pulled_back_by_its_neighbours() {
        let k = cam();
        let truth: Vec<Isometry3<f64>> = (0..3)
            .map(|i| {
                Isometry3::from_parts(
                    Translation3::new(0.15 * i as f64, 0.0, 0.0),
                    UnitQuaternion::from_euler_angles(0.0, 0.03 * i as f64, 0.0),
                )
            })
            .collect();
        let mut lcg = crate::frontend::Lcg::new(3);
        let mut world = Vec::new();
        for _ in 0..300 {
            let x = lcg.below(4000) as f64 / 1000.0 - 1.7;
            let y = lcg.below(3000) as f64 / 1000.0 - 1.5;
            let z = 2.0 + lcg.below(2000) as f64 / 1000.0;
            world.push(Vector3::new(x, y, z));
        }
        let mut obs = Vec::new();
        for (a, ta) in truth.iter().enumerate() {
            for (b, tb) in truth.iter().enumerate().skip(a + 1) {
                for pw in &world {
                    let pa = (ta.inverse() * Point3::from(*pw)).coords;
                    let pb = (tb.inverse() * Point3::from(*pw)).coords;
                    let (Some((ua, va)), Some((ub, vb))) = (k.project(&pa), k.project(&pb)) else {
                        continue;
                    };
                    if !k.inside(ua, va, 0.0) || !k.inside(ub, vb, 0.0) {
                        continue;
                    }
                    // Half a pixel of deterministic noise.
                    let nu = (lcg.below(1000) as f64 / 1000.0 - 0.5) * 0.5;
                    let nv = (lcg.below(1000) as f64 / 1000.0 - 0.5) * 0.5;
                    obs.push(BaObservation {
                        anchor: a,
                        p_anchor: pa,
                        observer: b,
                        uv: [ub + nu, vb + nv],
                        z: pb.z,
                    });
                }
            }
        }
        // Two wrong matches among them.
        obs[5].uv[0] += 40.0;
        obs[9].uv[1] -= 35.0;
        let mut poses = truth.clone();
        poses[1] = Isometry3::from_parts(
            Translation3::new(0.02, -0.015, 0.01),
            UnitQuaternion::from_euler_angles(0.01, -0.008, 0.005),
        ) * poses[1];
        poses[2] = Isometry3::translation(0.0, 0.004, -0.004) * poses[2];
        let before = (poses[1].translation.vector - truth[1].translation.vector).norm();
        let rep = adjust(&k, &mut poses, &[true, false, false], &obs, 1.0, 10);
        let after = (poses[1].translation.vector - truth[1].translation.vector).norm();
        let after2 = (poses[2].translation.vector - truth[2].translation.vector).norm();
        assert!(before > 0.01, "{before}");
        assert!(
            after < 0.001,
            "middle keyframe still {after} m off ({rep:?})"
        );
        assert!(
            after2 < 0.001,
            "last keyframe still {after2} m off ({rep:?})"
        );
        assert!(poses[1].rotation.angle_to(&truth[1].rotation) < 1e-3);
        assert!(rep.outliers >= 2, "{rep:?}");
        assert!(rep.cost_after < rep.cost_before);
        // The fixed pose did not move.
        assert_eq!(poses[0], truth[0]);
    }
}
