//! Trajectory alignment as evo does it: Umeyama SE(3) (`-a`), Sim(3) (`-as`), scale only
//! (`-s`), origin alignment (`--align_origin`) and `--n_to_align`.
//!
//! Umeyama (IEEE PAMI 1991) finds `(R, t, c)` minimising `Σ ‖y_i − (c R x_i + t)‖²`, with
//! `x` the estimated and `y` the reference positions. evo applies the result to the
//! estimate as "scale the translations by `c`, then left-multiply every pose by `[R | t]`"
//! (so poses stay rigid), which is what [`apply_sim3`] does.

use nalgebra::{Matrix3, Matrix4, Vector3};

use crate::error::EvalError;
use crate::traj::{Pose, Trajectory, pose_from_matrix, svd3};

/// The result of [`umeyama`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Umeyama {
    /// Rotation `R`.
    pub rotation: Matrix3<f64>,
    /// Translation `t`.
    pub translation: Vector3<f64>,
    /// Scale `c` (1 without scale estimation).
    pub scale: f64,
}

impl Umeyama {
    /// The Sim(3) matrix `[[c R, t], [0, 1]]` (evo's `lie_algebra.sim3`).
    pub fn sim3(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(self.rotation * self.scale));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }
}

/// The number of point pairs and the means of `x` and `y`; an error naming `what` if the
/// sets differ in size or are empty.
fn paired_means(
    x: &[Vector3<f64>],
    y: &[Vector3<f64>],
    what: &'static str,
) -> Result<(usize, Vector3<f64>, Vector3<f64>), EvalError> {
    let n = x.len();
    if n != y.len() || n == 0 {
        return Err(EvalError::TooFewSamples {
            what,
            needed: n.max(1),
            got: y.len().min(n),
        });
    }
    let nf = n as f64;
    Ok((
        n,
        x.iter().sum::<Vector3<f64>>() / nf,
        y.iter().sum::<Vector3<f64>>() / nf,
    ))
}

/// Umeyama's least-squares similarity from `x` to `y` (evo's `geometry.umeyama_alignment`).
/// Errors if the point sets have different sizes, are empty, or the covariance has rank < 2.
pub fn umeyama(
    x: &[Vector3<f64>],
    y: &[Vector3<f64>],
    with_scale: bool,
) -> Result<Umeyama, EvalError> {
    let (n, mean_x, mean_y) = paired_means(
        x,
        y,
        "Umeyama alignment (equal, non-zero numbers of points)",
    )?;
    let nf = n as f64;
    // eq. 36
    let sigma_x = 1.0 / nf * x.iter().map(|p| (p - mean_x).norm_squared()).sum::<f64>();
    // eq. 38
    let mut outer_sum = Matrix3::zeros();
    for (xi, yi) in x.iter().zip(y) {
        outer_sum += (yi - mean_y) * (xi - mean_x).transpose();
    }
    let cov = outer_sum * (1.0 / nf);
    let (u, d, v_t) = svd3(&cov).ok_or(EvalError::DegenerateAlignment { n })?;
    if d.iter().filter(|&&s| s > f64::EPSILON).count() < 2 {
        return Err(EvalError::DegenerateAlignment { n });
    }
    // eq. 43: ensure a right-handed result (Kabsch).
    let mut s = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    // eq. 40–42
    let rotation = u * s * v_t;
    let scale = if with_scale {
        1.0 / sigma_x * (Matrix3::from_diagonal(&d) * s).trace()
    } else {
        1.0
    };
    let translation = mean_y - rotation * mean_x * scale;
    Ok(Umeyama {
        rotation,
        translation,
        scale,
    })
}

/// The rotation about z and the translation that best map `x` onto `y` in the least
/// squares (the 4-DoF alignment of gravity-aligned trajectories, rpg_trajectory_
/// evaluation's `posyaw`). Unlike [`umeyama`] it is defined for a straight path, whose
/// roll about its own line SE(3) alignment cannot fix. Errors if the sets differ in size,
/// are empty, or have no horizontal extent.
pub fn align_yaw(x: &[Vector3<f64>], y: &[Vector3<f64>]) -> Result<Umeyama, EvalError> {
    let (n, mean_x, mean_y) =
        paired_means(x, y, "yaw alignment (equal, non-zero numbers of points)")?;
    let nf = n as f64;
    // θ maximises Σ (R_z(θ) x̃)·ỹ over the horizontal components.
    let (mut c, mut s) = (0.0, 0.0);
    for (xi, yi) in x.iter().zip(y) {
        let (a, b) = (xi - mean_x, yi - mean_y);
        c += a.x * b.x + a.y * b.y;
        s += a.x * b.y - a.y * b.x;
    }
    if c.hypot(s) <= f64::EPSILON * nf {
        return Err(EvalError::DegenerateAlignment { n });
    }
    let rotation = *nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), s.atan2(c)).matrix();
    Ok(Umeyama {
        rotation,
        translation: mean_y - rotation * mean_x,
        scale: 1.0,
    })
}

/// Scales every translation by `scale` (evo's `PosePath3D.scale`).
pub fn apply_scale(traj: &mut Trajectory, scale: f64) {
    for p in &mut traj.poses {
        p.translation.vector *= scale;
    }
}

/// Left-multiplies every pose by the rigid transform `[R | t]` (evo's `transform`).
pub fn apply_rigid(traj: &mut Trajectory, rotation: &Matrix3<f64>, translation: &Vector3<f64>) {
    let t = pose_from_matrix(*rotation, *translation);
    for p in &mut traj.poses {
        *p = t * *p;
    }
}

/// Applies an Umeyama result the way evo does: scale translations, then `[R | t]`.
pub fn apply_sim3(traj: &mut Trajectory, u: &Umeyama) {
    if u.scale != 1.0 {
        apply_scale(traj, u.scale);
    }
    apply_rigid(traj, &u.rotation, &u.translation);
}

/// How to align the estimate to the reference, mirroring evo's flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AlignOptions {
    /// `-a`: Umeyama SE(3) (Sim(3) with `correct_scale`).
    pub align: bool,
    /// `-s`: estimate the scale (alone: scale only, the estimate is not moved).
    pub correct_scale: bool,
    /// `--align_origin`: move the estimate's first pose onto the reference's first pose.
    pub align_origin: bool,
    /// `--n_to_align`: use only the first `n` pose pairs for Umeyama (all if `None`).
    pub n_to_align: Option<usize>,
}

impl AlignOptions {
    /// Rejects combinations evo rejects, and `n_to_align = 0`.
    pub fn validate(&self) -> Result<(), EvalError> {
        if self.align && self.align_origin {
            return Err(EvalError::InvalidArgument {
                name: "--align-origin",
                value: "with --align".into(),
                reason: "align and align_origin can't be used simultaneously; choose one",
            });
        }
        if self.n_to_align == Some(0) {
            return Err(EvalError::InvalidArgument {
                name: "--n-to-align",
                value: "0".into(),
                reason: "needs at least 3 poses (or leave it out to use all)",
            });
        }
        Ok(())
    }

    /// evo's title lines for this alignment (`(with SE(3) Umeyama alignment)`, ...).
    pub fn title(&self) -> String {
        let only_scale = self.correct_scale && !self.align;
        let mut t = String::new();
        if self.align && !self.correct_scale {
            t += "\n(with SE(3) Umeyama alignment)";
        } else if self.align && self.correct_scale {
            t += "\n(with Sim(3) Umeyama alignment)";
        } else if only_scale {
            t += "\n(scale corrected)";
        } else if !self.align_origin {
            t += "\n(not aligned)";
        }
        if let (true, Some(n)) = (self.align || self.correct_scale, self.n_to_align) {
            t += &format!(" (aligned poses: {n})");
        }
        if self.align_origin {
            t += "\n(with origin alignment)";
        }
        t
    }
}

/// Aligns `estimate` to `reference` (already associated, same length) in place, as evo's
/// `ape()`/`rpe()` do; returns the applied Sim(3)/SE(3) matrix, if any.
pub fn align_trajectory(
    estimate: &mut Trajectory,
    reference: &Trajectory,
    opts: &AlignOptions,
) -> Result<Option<Matrix4<f64>>, EvalError> {
    opts.validate()?;
    let mut applied = None;
    if opts.align || opts.correct_scale {
        let n = opts
            .n_to_align
            .unwrap_or(estimate.len())
            .min(estimate.len());
        let x: Vec<Vector3<f64>> = estimate.poses[..n]
            .iter()
            .map(|p| p.translation.vector)
            .collect();
        let y: Vec<Vector3<f64>> = reference.poses[..n.min(reference.len())]
            .iter()
            .map(|p| p.translation.vector)
            .collect();
        let u = umeyama(&x, &y, opts.correct_scale)?;
        if opts.align {
            apply_sim3(estimate, &u);
        } else {
            apply_scale(estimate, u.scale);
        }
        applied = Some(u.sim3());
    }
    if opts.align_origin {
        applied = Some(align_origin(estimate, reference).to_homogeneous());
    }
    Ok(applied)
}

/// Moves the estimate so that its first pose equals the reference's first pose; returns the
/// transform `ref₀ · est₀⁻¹` that was applied (evo's `align_origin`).
pub fn align_origin(estimate: &mut Trajectory, reference: &Trajectory) -> Pose {
    let (Some(e0), Some(r0)) = (estimate.poses.first(), reference.poses.first()) else {
        return Pose::identity();
    };
    let to_ref = r0 * e0.inverse();
    for p in &mut estimate.poses {
        *p = to_ref * *p;
    }
    to_ref
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    fn cloud() -> Vec<Vector3<f64>> {
        (0..50)
            .map(|i| {
                let f = f64::from(i);
                Vector3::new((f * 0.37).sin() * 3.0, (f * 0.11).cos() * 2.0, f * 0.05)
            })
            .collect()
    }

    #[test]
    fn recovers_known_sim3() {
        let r = Rotation3::from_euler_angles(0.4, -0.3, 2.0).into_inner();
        let t = Vector3::new(1.0, -2.0, 0.5);
        let c = 0.37;
        let x = cloud();
        let y: Vec<_> = x.iter().map(|p| r * p * c + t).collect();
        let u = umeyama(&x, &y, true).unwrap();
        assert!((u.rotation - r).abs().max() < 1e-12);
        assert!((u.translation - t).abs().max() < 1e-12);
        assert!((u.scale - c).abs() < 1e-12);
        let u = umeyama(&x, &y, false).unwrap();
        assert!((u.rotation - r).abs().max() < 1e-12);
        assert_eq!(u.scale, 1.0);
    }

    #[test]
    fn degenerate_is_an_error() {
        let x: Vec<_> = (0..10)
            .map(|i| Vector3::new(f64::from(i), 0.0, 0.0))
            .collect();
        assert!(matches!(
            umeyama(&x, &x, false),
            Err(EvalError::DegenerateAlignment { .. })
        ));
        assert!(umeyama(&[], &[], false).is_err());
    }

    #[test]
    fn yaw_alignment_recovers_a_straight_path_that_umeyama_cannot() {
        // A line along x, moved by a yaw of 2.0 rad and a translation, with noise off the
        // line: SE(3) alignment is degenerate (no roll about the line), yaw is not.
        let x: Vec<_> = (0..40)
            .map(|i| Vector3::new(0.1 * f64::from(i), 0.0, 0.0))
            .collect();
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), 2.0).into_inner();
        let t = Vector3::new(3.0, -1.0, 0.2);
        let y: Vec<_> = x.iter().map(|p| r * p + t).collect();
        assert!(matches!(
            umeyama(&x, &y, false),
            Err(EvalError::DegenerateAlignment { .. })
        ));
        let u = align_yaw(&x, &y).unwrap();
        assert!((u.rotation - r).abs().max() < 1e-12, "{}", u.rotation);
        assert!((u.translation - t).abs().max() < 1e-12);
        // On a general cloud it is the yaw part of a known rigid motion.
        let c = cloud();
        let yc: Vec<_> = c.iter().map(|p| r * p + t).collect();
        let u = align_yaw(&c, &yc).unwrap();
        assert!((u.rotation - r).abs().max() < 1e-12);
        let same: Vec<_> = (0..5).map(|_| Vector3::new(1.0, 2.0, 3.0)).collect();
        assert!(align_yaw(&same, &same).is_err());
        assert!(align_yaw(&[], &[]).is_err());
    }

    #[test]
    fn titles_like_evo() {
        let o = AlignOptions {
            align: true,
            correct_scale: true,
            n_to_align: Some(5),
            ..Default::default()
        };
        assert_eq!(
            o.title(),
            "\n(with Sim(3) Umeyama alignment) (aligned poses: 5)"
        );
        assert_eq!(AlignOptions::default().title(), "\n(not aligned)");
        let o = AlignOptions {
            align_origin: true,
            ..Default::default()
        };
        assert_eq!(o.title(), "\n(with origin alignment)");
    }
}
