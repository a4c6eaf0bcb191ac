//! Dense RGB-D alignment (`viwo_slam::dense`), the tracker's fallback on blurred frames,
//! on rendered frame pairs whose motion is known: the loop room at 30 fps, a reference
//! frame every 2/3 s and the frame 3 and 6 frames (0.1 s, 0.2 s) later, aligned from a
//! guess 3 cm and 3° off. Once on the pinhole frames and once through TUM Freiburg 1's lens
//! (the frames warped by it and the aligner told of it).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::Arc;

use nalgebra::{Isometry3, Vector3};
use viwo_sim::motion::Motion;
use viwo_sim::runs::ScriptedRun;
use viwo_slam::dense::{DenseAligner, DenseConfig, DenseFrame};
use viwo_slam::offline::FrameSource;

fn gray(rgb: &[u8]) -> Vec<u8> {
    rgb.chunks_exact(3)
        .map(|p| ((u32::from(p[0]) * 77 + u32::from(p[1]) * 150 + u32::from(p[2]) * 29) >> 8) as u8)
        .collect()
}

/// Translation errors (m), worst rotation error (deg), pairs refused, pairs.
fn errors(
    frames: &mut dyn FrameSource,
    motion: &dyn Motion,
    stamp: impl Fn(usize) -> f64,
) -> (Vec<f64>, f64, usize, usize) {
    let k = frames.intrinsics();
    let t_bc = frames.t_base_cam();
    let mut aligner = DenseAligner::new(DenseConfig::default(), k);
    let cam = |i: usize| common::base_pose(motion, stamp(i)) * t_bc;
    let (mut rgb, mut depth) = (Vec::new(), Vec::new());
    let (mut fr, mut fc) = (DenseFrame::default(), DenseFrame::default());
    let (mut et, mut er, mut refused, mut n) = (Vec::new(), 0.0f64, 0, 0);
    for i in (30..frames.len().saturating_sub(6)).step_by(20) {
        frames.read(i, &mut rgb, &mut depth).unwrap();
        aligner.frame(&gray(&rgb), &depth, &mut fr);
        for s in [3, 6] {
            frames.read(i + s, &mut rgb, &mut depth).unwrap();
            aligner.frame(&gray(&rgb), &depth, &mut fc);
            let truth: Isometry3<f64> = cam(i).inverse() * cam(i + s);
            n += 1;
            // Poses relative to the reference; the guess is the truth off by 3 cm and
            // 3° (a constant-velocity guess in a turn that changes its rate).
            let off = Isometry3::new(
                Vector3::new(0.02, -0.01, 0.02),
                Vector3::new(0.02, 0.04, -0.03),
            );
            match aligner.align(&fr, &Isometry3::identity(), &fc, &(truth * off)) {
                Some(r) => {
                    let e = truth.inverse() * r.pose;
                    if std::env::var_os("DENSE_TEST_VERBOSE").is_some() {
                        println!(
                            "  {i}+{s}: moved {:.3} m {:.1}°, error {:.4} m {:.2}°, inliers {:.2} σ {:.1}",
                            truth.translation.vector.norm(),
                            truth.rotation.angle().to_degrees(),
                            e.translation.vector.norm(),
                            e.rotation.angle().to_degrees(),
                            r.inlier_fraction,
                            r.grey_sigma
                        );
                    }
                    et.push(e.translation.vector.norm());
                    er = er.max(e.rotation.angle().to_degrees());
                }
                None => {
                    if std::env::var_os("DENSE_TEST_VERBOSE").is_some() {
                        println!(
                            "  {i}+{s}: moved {:.3} m {:.1}°, refused",
                            truth.translation.vector.norm(),
                            truth.rotation.angle().to_degrees()
                        );
                    }
                    refused += 1
                }
            }
        }
    }
    (et, er, refused, n)
}

#[test]
fn dense_alignment_recovers_the_motion_of_rendered_pairs() {
    let run = ScriptedRun::LoopRoom;
    let motion: Arc<dyn Motion> = Arc::new(run.path());
    let mut failures = Vec::new();
    for lens in [false, true] {
        let inner = common::SimFrames::new(run.world(), motion.clone(), 24.0, 1);
        let stamps: Vec<f64> = (0..inner.len()).map(|i| inner.stamp_s(i)).collect();
        let (et, er, refused, n) = if lens {
            let mut f = common::Distorted::new(inner, true);
            errors(&mut f, motion.as_ref(), |i| stamps[i])
        } else {
            let mut f = inner;
            errors(&mut f, motion.as_ref(), |i| stamps[i])
        };
        let median = common::quantile(&et, 0.5);
        let worst = et.iter().copied().fold(0.0, f64::max);
        println!(
            "lens {lens}: {n} pairs, refused {refused}, translation error median {median:.4} m, \
             worst {worst:.4} m; rotation worst {er:.3}°"
        );
        if refused > 0 || median > 0.004 || worst > 0.02 || er > 0.5 {
            failures.push(format!(
                "lens {lens}: refused {refused} of {n}, median {median:.4} m, worst {worst:.4} m, {er:.3}°"
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}

/// Mean |grey| difference between a pyramid level of the pinhole frame and of the
/// same frame through the fr1 lens, resampled by an aligner that is told the lens or
/// not, where both have depth.
fn pyramid_difference(told: bool) -> Vec<f64> {
    let run = ScriptedRun::LoopRoom;
    let motion: Arc<dyn Motion> = Arc::new(run.path());
    let mut pin = common::SimFrames::new(run.world(), motion.clone(), 2.0, 1);
    let k = pin.intrinsics();
    let mut lens =
        common::Distorted::new(common::SimFrames::new(run.world(), motion, 2.0, 1), told);
    let (mut rgb, mut depth) = (Vec::new(), Vec::new());
    pin.read(10, &mut rgb, &mut depth).unwrap();
    let mut a = DenseAligner::new(DenseConfig::default(), k);
    let mut fa = DenseFrame::default();
    a.frame(&gray(&rgb), &depth, &mut fa);
    lens.read(10, &mut rgb, &mut depth).unwrap();
    let mut b = DenseAligner::new(DenseConfig::default(), lens.intrinsics());
    let mut fb = DenseFrame::default();
    b.frame(&gray(&rgb), &depth, &mut fb);
    let mut out = Vec::new();
    for l in 1..=4 {
        let (w, h, ga, da) = fa.level(l).unwrap();
        let (_, _, gb, db) = fb.level(l).unwrap();
        let (mut sg, mut n) = (0.0f64, 0usize);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if da[i] > 0.0 && db[i] > 0.0 && gb[i].is_finite() {
                    sg += f64::from((ga[i] - gb[i]).abs());
                    n += 1;
                }
            }
        }
        out.push(sg / n.max(1) as f64);
    }
    out
}

#[test]
fn the_pyramid_is_in_pinhole_geometry_through_a_lens() {
    let told = pyramid_difference(true);
    let not_told = pyramid_difference(false);
    println!(
        "mean |grey| difference to the pinhole frame, levels 1–4: told the lens {told:.2?}, not told {not_told:.2?}"
    );
    assert!(told[0] < 2.0, "level 1 differs by {} grey levels", told[0]);
    assert!(
        not_told[0] > 2.0 * told[0],
        "the lens model changed nothing: {told:?} vs {not_told:?}"
    );
}
