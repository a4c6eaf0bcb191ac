//! APE and RPE, as evo's `evo.core.metrics` computes them, and the whole evo pipeline
//! (associate → align → metric → statistics) in [`evaluate_ape`] / [`evaluate_rpe`].
//!
//! APE (paper Eq. 19–23): per pose pair the error pose `E_i = P_est,i⁻¹ · P_ref,i` (evo's
//! `ape_base`; for SE(3) `‖E − I‖` and the angle are the same for `E` and `E⁻¹`, so this is
//! the paper's `P_ref⁻¹ P_est` too), reduced by the [`PoseRelation`]:
//! * `translation_part`: `‖p_est − p_ref‖` (m) — evo uses the position difference directly;
//! * `rotation_angle_rad` / `_deg`: the angle of `R(E_i)`;
//! * `rotation_part`: `‖R(E_i) − I₃‖_F` (unit-less);
//! * `full_transformation`: `‖E_i − I₄‖_F` (unit-less).
//!
//! RPE: for index pairs `(i, j)` chosen by [`RpeOptions`], `E = (Q_i⁻¹Q_j)⁻¹ (P_i⁻¹P_j)`
//! with `Q` reference and `P` estimate, reduced the same way (translation = `‖t(E)‖`).

use nalgebra::{Matrix3, Matrix4};

use crate::align::{AlignOptions, align_trajectory};
use crate::error::EvalError;
use crate::stats::Stats;
use crate::sync::associate_trajectories;
use crate::traj::{Pose, Trajectory, rotation_angle};

/// What part of the error pose is measured (evo's `PoseRelation`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PoseRelation {
    /// Translation error (m).
    #[value(name = "trans", alias = "trans_part")]
    TranslationPart,
    /// Rotation angle (deg).
    #[value(name = "angle_deg")]
    RotationAngleDeg,
    /// Rotation angle (rad).
    #[value(name = "angle_rad")]
    RotationAngleRad,
    /// `‖E − I₄‖_F` (unit-less).
    #[value(name = "full")]
    FullTransformation,
    /// `‖R(E) − I₃‖_F` (unit-less).
    #[value(name = "rot", alias = "rot_part")]
    RotationPart,
}

/// Units of errors and deltas (evo's `Unit` values).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    /// "m".
    Meters,
    /// "deg".
    Degrees,
    /// "rad".
    Radians,
    /// "unit-less".
    None,
    /// "frames".
    Frames,
}

impl Unit {
    /// evo's text for the unit.
    pub fn as_str(&self) -> &'static str {
        match self {
            Unit::Meters => "m",
            Unit::Degrees => "deg",
            Unit::Radians => "rad",
            Unit::None => "unit-less",
            Unit::Frames => "frames",
        }
    }
}

impl PoseRelation {
    /// evo's name (`"translation part"`, ...).
    pub fn evo_name(&self) -> &'static str {
        match self {
            PoseRelation::TranslationPart => "translation part",
            PoseRelation::RotationAngleDeg => "rotation angle in degrees",
            PoseRelation::RotationAngleRad => "rotation angle in radians",
            PoseRelation::FullTransformation => "full transformation",
            PoseRelation::RotationPart => "rotation part",
        }
    }

    /// The unit of the errors.
    pub fn unit(&self) -> Unit {
        match self {
            PoseRelation::TranslationPart => Unit::Meters,
            PoseRelation::RotationAngleDeg => Unit::Degrees,
            PoseRelation::RotationAngleRad => Unit::Radians,
            PoseRelation::FullTransformation | PoseRelation::RotationPart => Unit::None,
        }
    }

    /// The error of one error pose `e` under this relation.
    pub fn error_of(&self, e: &Pose) -> f64 {
        let r = e.rotation.matrix();
        match self {
            PoseRelation::TranslationPart => e.translation.vector.norm(),
            PoseRelation::RotationAngleRad => rotation_angle(r),
            PoseRelation::RotationAngleDeg => rotation_angle(r).to_degrees(),
            PoseRelation::RotationPart => (r - Matrix3::identity()).norm(),
            PoseRelation::FullTransformation => (e.to_homogeneous() - Matrix4::identity()).norm(),
        }
    }
}

/// `p1⁻¹ · p2` (evo's `relative_se3`; the inverse transposes the rotation).
pub fn relative(p1: &Pose, p2: &Pose) -> Pose {
    p1.inverse() * p2
}

fn check_same_len(reference: &[Pose], estimate: &[Pose]) -> Result<(), EvalError> {
    if reference.len() != estimate.len() || reference.is_empty() {
        return Err(EvalError::LengthMismatch {
            reference: "reference".into(),
            ref_len: reference.len(),
            estimate: "estimate".into(),
            est_len: estimate.len(),
        });
    }
    Ok(())
}

/// APE errors of associated pose lists (same length), one per pair.
pub fn ape(
    reference: &[Pose],
    estimate: &[Pose],
    relation: PoseRelation,
) -> Result<Vec<f64>, EvalError> {
    check_same_len(reference, estimate)?;
    Ok(reference
        .iter()
        .zip(estimate)
        .map(|(r, e)| match relation {
            PoseRelation::TranslationPart => (e.translation.vector - r.translation.vector).norm(),
            _ => relation.error_of(&relative(e, r)),
        })
        .collect())
}

/// The unit of an RPE delta.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DeltaUnit {
    /// Frames (index distance).
    #[value(name = "f")]
    Frames,
    /// Meters of travelled path.
    #[value(name = "m")]
    Meters,
    /// Radians of rotation.
    #[value(name = "r")]
    Radians,
    /// Degrees of rotation.
    #[value(name = "d")]
    Degrees,
}

impl DeltaUnit {
    /// The evo unit.
    pub fn unit(&self) -> Unit {
        match self {
            DeltaUnit::Frames => Unit::Frames,
            DeltaUnit::Meters => Unit::Meters,
            DeltaUnit::Radians => Unit::Radians,
            DeltaUnit::Degrees => Unit::Degrees,
        }
    }
}

/// How RPE pose pairs are chosen (evo's `RPE(...)` arguments).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RpeOptions {
    /// The pair distance.
    pub delta: f64,
    /// Its unit.
    pub delta_unit: DeltaUnit,
    /// Relative tolerance for meter/angle deltas in all-pairs mode (evo: 0.1).
    pub rel_delta_tol: f64,
    /// Use all pairs with that distance instead of consecutive ones.
    pub all_pairs: bool,
    /// Choose pairs on the reference instead of the estimate (evo's default: estimate).
    pub pairs_from_reference: bool,
}

impl Default for RpeOptions {
    fn default() -> Self {
        RpeOptions {
            delta: 1.0,
            delta_unit: DeltaUnit::Frames,
            rel_delta_tol: 0.1,
            all_pairs: false,
            pairs_from_reference: false,
        }
    }
}

impl RpeOptions {
    /// evo's title line: `for delta = 1 (frames) using consecutive pairs`.
    pub fn title(&self) -> String {
        let delta = if self.delta_unit == DeltaUnit::Frames {
            format!("{}", self.delta as i64)
        } else {
            format!("{:?}", self.delta)
        };
        format!(
            "for delta = {delta} ({}) using {} pairs",
            self.delta_unit.unit().as_str(),
            if self.all_pairs { "all" } else { "consecutive" }
        )
    }

    fn validate(&self) -> Result<(), EvalError> {
        let bad = |reason| EvalError::InvalidArgument {
            name: "--delta",
            value: format!("{}", self.delta),
            reason,
        };
        if !(self.delta.is_finite() && self.delta >= 0.0) {
            return Err(bad("delta must be a positive number"));
        }
        match self.delta_unit {
            DeltaUnit::Frames if self.delta.fract() != 0.0 || self.delta < 1.0 => Err(bad(
                "delta must be an integer >= 1 for delta unit f (frames)",
            )),
            DeltaUnit::Degrees if self.delta > 180.0 => {
                Err(bad("delta angle must be within [0, 180] degrees"))
            }
            DeltaUnit::Radians if self.delta > std::f64::consts::PI => {
                Err(bad("delta angle must be within [0, pi] radians"))
            }
            _ => Ok(()),
        }
    }
}

/// evo's `filter_pairs_by_index`.
fn pairs_by_index(n: usize, delta: usize, all_pairs: bool) -> Vec<(usize, usize)> {
    if all_pairs {
        (0..n)
            .filter(|i| i + delta < n)
            .map(|i| (i, i + delta))
            .collect()
    } else {
        let ids: Vec<usize> = (0..n).step_by(delta).collect();
        ids.windows(2).map(|w| (w[0], w[1])).collect()
    }
}

/// evo's `filter_pairs_by_path`.
fn pairs_by_path(poses: &[Pose], delta: f64, tol: f64, all_pairs: bool) -> Vec<(usize, usize)> {
    let dist = |a: &Pose, b: &Pose| (a.translation.vector - b.translation.vector).norm();
    if all_pairs {
        let mut acc = Vec::with_capacity(poses.len());
        let mut s = 0.0;
        acc.push(0.0);
        for w in poses.windows(2) {
            s += dist(&w[0], &w[1]);
            acc.push(s);
        }
        let mut pairs = Vec::new();
        for i in 0..acc.len().saturating_sub(1) {
            let mut best = i + 1;
            let mut best_d = f64::INFINITY;
            for (j, &a) in acc.iter().enumerate().skip(i + 1) {
                let d = ((a - acc[i]) - delta).abs();
                if d < best_d {
                    best = j;
                    best_d = d;
                }
            }
            if best_d <= tol {
                pairs.push((i, best));
            }
        }
        pairs
    } else {
        let mut ids = vec![0];
        let mut current = 0.0;
        for i in 1..poses.len() {
            current += dist(&poses[i], &poses[i - 1]);
            if current >= delta {
                ids.push(i);
                current = 0.0;
            }
        }
        ids.windows(2).map(|w| (w[0], w[1])).collect()
    }
}

/// evo's `filter_pairs_by_angle` (`delta` and `tol` in radians). In all-pairs mode evo
/// composes scipy rotations; the relative-matrix angle used here is the same angle.
fn pairs_by_angle(poses: &[Pose], delta: f64, tol: f64, all_pairs: bool) -> Vec<(usize, usize)> {
    let angle = |a: &Pose, b: &Pose| {
        rotation_angle(&(a.rotation.matrix().transpose() * b.rotation.matrix()))
    };
    if all_pairs {
        let (lo, hi) = (delta - tol, delta + tol);
        let mut pairs = Vec::new();
        for i in 0..poses.len().saturating_sub(1) {
            for j in i + 1..poses.len() {
                let a = angle(&poses[i], &poses[j]);
                if lo <= a && a <= hi {
                    pairs.push((i, j));
                }
            }
        }
        pairs
    } else {
        let mut pairs = Vec::new();
        let mut acc = 0.0;
        let mut start = 0;
        for i in 0..poses.len().saturating_sub(1) {
            acc += angle(&poses[i], &poses[i + 1]);
            if acc >= delta {
                pairs.push((start, i + 1));
                acc = 0.0;
                start = i + 1;
            }
        }
        pairs
    }
}

/// The index pairs RPE uses on `poses` (evo's `id_pairs_from_delta`).
pub fn rpe_pairs(poses: &[Pose], opts: &RpeOptions) -> Result<Vec<(usize, usize)>, EvalError> {
    opts.validate()?;
    let pairs = match opts.delta_unit {
        DeltaUnit::Frames => pairs_by_index(poses.len(), opts.delta as usize, opts.all_pairs),
        DeltaUnit::Meters => pairs_by_path(
            poses,
            opts.delta,
            opts.delta * opts.rel_delta_tol,
            opts.all_pairs,
        ),
        DeltaUnit::Radians => pairs_by_angle(
            poses,
            opts.delta,
            opts.delta * opts.rel_delta_tol,
            opts.all_pairs,
        ),
        DeltaUnit::Degrees => pairs_by_angle(
            poses,
            opts.delta.to_radians(),
            (opts.delta * opts.rel_delta_tol).to_radians(),
            opts.all_pairs,
        ),
    };
    if pairs.is_empty() {
        return Err(EvalError::NoPairs {
            delta: opts.delta,
            unit: opts.delta_unit.unit().as_str(),
            n: poses.len(),
        });
    }
    Ok(pairs)
}

/// RPE errors of associated pose lists: `(pairs, errors)`, one error per pair.
#[allow(clippy::type_complexity)]
pub fn rpe(
    reference: &[Pose],
    estimate: &[Pose],
    relation: PoseRelation,
    opts: &RpeOptions,
) -> Result<(Vec<(usize, usize)>, Vec<f64>), EvalError> {
    check_same_len(reference, estimate)?;
    let pairs = rpe_pairs(
        if opts.pairs_from_reference {
            reference
        } else {
            estimate
        },
        opts,
    )?;
    let errors = pairs
        .iter()
        .map(|&(i, j)| {
            let q = relative(&reference[i], &reference[j]);
            let p = relative(&estimate[i], &estimate[j]);
            relation.error_of(&relative(&q, &p))
        })
        .collect();
    Ok((pairs, errors))
}

/// Association settings (evo's `--t_max_diff`, `--t_offset`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncOptions {
    /// Max. stamp difference of a pair (s).
    pub max_diff: f64,
    /// Added to the estimate's stamps before matching (s).
    pub offset: f64,
}

impl Default for SyncOptions {
    fn default() -> Self {
        SyncOptions {
            max_diff: crate::sync::DEFAULT_MAX_DIFF,
            offset: 0.0,
        }
    }
}

/// The outcome of [`evaluate_ape`] / [`evaluate_rpe`].
#[derive(Debug, Clone)]
pub struct PoseErrorResult {
    /// evo's title (`APE w.r.t. translation part (m)\n(with SE(3) Umeyama alignment)`).
    pub title: String,
    /// The pose relation.
    pub relation: PoseRelation,
    /// evo's statistics of `errors`.
    pub stats: Stats,
    /// One error per pose pair (APE) or per RPE pair.
    pub errors: Vec<f64>,
    /// Estimate stamp of each error (for RPE: of the pair's second pose).
    pub stamps: Vec<f64>,
    /// The associated reference.
    pub reference: Trajectory,
    /// The associated and aligned estimate.
    pub estimate: Trajectory,
    /// RPE pairs (indices into `reference`/`estimate`); empty for APE.
    pub pairs: Vec<(usize, usize)>,
    /// The alignment applied to the estimate (Sim(3) as evo reports it), if any.
    pub alignment: Option<Matrix4<f64>>,
    /// Poses in the shorter input (the most pairs association could find).
    pub max_pairs: usize,
}

/// Associates (if both are timed; else pairs by index) and aligns, as evo's CLI does.
fn prepare(
    reference: &Trajectory,
    estimate: &Trajectory,
    sync: &SyncOptions,
    align: &AlignOptions,
) -> Result<(Trajectory, Trajectory, Option<Matrix4<f64>>), EvalError> {
    align.validate()?;
    if !(sync.max_diff.is_finite() && sync.max_diff >= 0.0) {
        return Err(EvalError::InvalidArgument {
            name: "--t-max-diff",
            value: format!("{}", sync.max_diff),
            reason: "must be a finite number >= 0 (seconds)",
        });
    }
    if !sync.offset.is_finite() {
        return Err(EvalError::InvalidArgument {
            name: "--t-offset",
            value: format!("{}", sync.offset),
            reason: "must be a finite number (seconds)",
        });
    }
    let (r, mut e) = if reference.timed && estimate.timed {
        associate_trajectories(reference, estimate, sync.max_diff, sync.offset)?
    } else {
        if reference.len() != estimate.len() {
            return Err(EvalError::LengthMismatch {
                reference: reference.name.clone(),
                ref_len: reference.len(),
                estimate: estimate.name.clone(),
                est_len: estimate.len(),
            });
        }
        (reference.clone(), estimate.clone())
    };
    let alignment = align_trajectory(&mut e, &r, align)?;
    Ok((r, e, alignment))
}

fn stats_of(errors: &[f64]) -> Result<Stats, EvalError> {
    Stats::from_errors(errors).ok_or(EvalError::TooFewSamples {
        what: "error statistics",
        needed: 1,
        got: 0,
    })
}

/// The translation APE as the project reports it for its runs: SE(3)-aligned (evo's
/// `ape -a`), or, for a trajectory whose positions lie on a line or at a point (no unique
/// SE(3) alignment), aligned at the origin (evo's `--align_origin`). The second value
/// names the alignment used.
pub fn evaluate_ape_translation_se3_or_origin(
    reference: &Trajectory,
    estimate: &Trajectory,
) -> Result<(PoseErrorResult, &'static str), EvalError> {
    evaluate_ape_translation_se3_or_origin_sync(reference, estimate, &SyncOptions::default())
}

/// [`evaluate_ape_translation_se3_or_origin`] with the stamp association given (TUM
/// RGB-D's own `evaluate_ate.py` pairs stamps up to 20 ms apart: its colour and depth
/// images, and so an estimate and the ground truth, are that far apart).
pub fn evaluate_ape_translation_se3_or_origin_sync(
    reference: &Trajectory,
    estimate: &Trajectory,
    sync: &SyncOptions,
) -> Result<(PoseErrorResult, &'static str), EvalError> {
    let run = |align: AlignOptions| {
        evaluate_ape(
            reference,
            estimate,
            PoseRelation::TranslationPart,
            sync,
            &align,
        )
    };
    match run(AlignOptions {
        align: true,
        ..AlignOptions::default()
    }) {
        Ok(r) => Ok((r, "SE(3)")),
        Err(EvalError::DegenerateAlignment { .. }) => run(AlignOptions {
            align_origin: true,
            ..AlignOptions::default()
        })
        .map(|r| (r, "origin (SE(3) degenerate)")),
        Err(e) => Err(e),
    }
}

/// evo's `evo_ape`: associate, align, APE, statistics.
pub fn evaluate_ape(
    reference: &Trajectory,
    estimate: &Trajectory,
    relation: PoseRelation,
    sync: &SyncOptions,
    align: &AlignOptions,
) -> Result<PoseErrorResult, EvalError> {
    let (r, e, alignment) = prepare(reference, estimate, sync, align)?;
    let errors = ape(&r.poses, &e.poses, relation)?;
    Ok(PoseErrorResult {
        title: format!(
            "APE w.r.t. {} ({}){}",
            relation.evo_name(),
            relation.unit().as_str(),
            align.title()
        ),
        relation,
        stats: stats_of(&errors)?,
        stamps: e.stamps.clone(),
        errors,
        pairs: Vec::new(),
        alignment,
        max_pairs: reference.len().min(estimate.len()),
        reference: r,
        estimate: e,
    })
}

/// evo's `evo_rpe`: associate, align, RPE, statistics.
pub fn evaluate_rpe(
    reference: &Trajectory,
    estimate: &Trajectory,
    relation: PoseRelation,
    rpe_opts: &RpeOptions,
    sync: &SyncOptions,
    align: &AlignOptions,
) -> Result<PoseErrorResult, EvalError> {
    let (r, e, alignment) = prepare(reference, estimate, sync, align)?;
    let (pairs, errors) = rpe(&r.poses, &e.poses, relation, rpe_opts)?;
    Ok(PoseErrorResult {
        title: format!(
            "RPE w.r.t. {} ({})\n{}{}",
            relation.evo_name(),
            relation.unit().as_str(),
            rpe_opts.title(),
            align.title()
        ),
        relation,
        stats: stats_of(&errors)?,
        stamps: pairs.iter().map(|&(_, j)| e.stamps[j]).collect(),
        errors,
        pairs,
        alignment,
        max_pairs: reference.len().min(estimate.len()),
        reference: r,
        estimate: e,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::traj::pose_from_matrix;
    use nalgebra::{Rotation3, Vector3};

    fn pose(yaw: f64, x: f64) -> Pose {
        pose_from_matrix(
            Rotation3::from_euler_angles(0.0, 0.0, yaw).into_inner(),
            Vector3::new(x, 0.0, 0.0),
        )
    }

    #[test]
    fn ape_relations() {
        let r = [pose(0.0, 0.0)];
        let e = [pose(0.1, 3.0)];
        assert_eq!(
            ape(&r, &e, PoseRelation::TranslationPart).unwrap(),
            vec![3.0]
        );
        let a = ape(&r, &e, PoseRelation::RotationAngleRad).unwrap()[0];
        assert!((a - 0.1).abs() < 1e-15);
        let d = ape(&r, &e, PoseRelation::RotationAngleDeg).unwrap()[0];
        assert!((d - 0.1f64.to_degrees()).abs() < 1e-12);
        let f = ape(&r, &e, PoseRelation::FullTransformation).unwrap()[0];
        let rot = ape(&r, &e, PoseRelation::RotationPart).unwrap()[0];
        assert!((f * f - (rot * rot + 9.0)).abs() < 1e-12);
    }

    #[test]
    fn rpe_pairs_like_evo() {
        assert_eq!(pairs_by_index(5, 2, false), vec![(0, 2), (2, 4)]);
        assert_eq!(pairs_by_index(5, 2, true), vec![(0, 2), (1, 3), (2, 4)]);
        let poses: Vec<Pose> = (0..6).map(|i| pose(0.0, f64::from(i) * 0.5)).collect();
        assert_eq!(pairs_by_path(&poses, 1.0, 0.1, false), vec![(0, 2), (2, 4)]);
        assert_eq!(
            pairs_by_path(&poses, 1.0, 0.1, true),
            vec![(0, 2), (1, 3), (2, 4), (3, 5)]
        );
        let bad = RpeOptions {
            delta: 1.5,
            ..Default::default()
        };
        assert!(rpe_pairs(&poses, &bad).is_err());
        let far = RpeOptions {
            delta: 100.0,
            ..Default::default()
        };
        assert!(matches!(
            rpe_pairs(&poses, &far),
            Err(EvalError::NoPairs { .. })
        ));
    }

    #[test]
    fn rpe_title_like_evo() {
        let o = RpeOptions::default();
        assert_eq!(o.title(), "for delta = 1 (frames) using consecutive pairs");
        let o = RpeOptions {
            delta: 10.0,
            delta_unit: DeltaUnit::Meters,
            all_pairs: true,
            ..o
        };
        assert_eq!(o.title(), "for delta = 10.0 (m) using all pairs");
    }
}
