//! Endurance of the SLAM ⇄ filter closed loop, offline: laps of the daemon's default
//! loop (`viwod --sim`'s trajectory, the room world), one row per lap: the frame path's
//! time (extract + track + back end, p50 / p99 / max), frames lost, keyframes made,
//! loops accepted, and the SLAM's and the fused pose's error against the truth in the map
//! frame of the first keyframe (no alignment: drift and jumps show as they are).
//!
//! `cargo bench -p viwo-slam --bench laps [-- --laps 3] [--mode viwo] [--step 1]
//! [--seed 1] [--config SLAM.toml]`
//!
//! Target (issue "endurance"): in every lap p99 ≤ 15 ms and max ≤ 33 ms (one frame
//! period), the last lap like the first.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::sync::Arc;

use nalgebra::Isometry3;
use viwo_fusion::{FusionConfig, Mode};
use viwo_sim::motion::Motion;
use viwo_sim::runs::ScriptedRun;
use viwo_slam::{SlamConfig, TrackingStatus};

fn main() {
    let mut laps = 3usize;
    let mut mode = Mode::Viwo;
    let mut step = 1usize;
    let mut seed = 1u64;
    let mut slam = SlamConfig::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--laps" => laps = val().parse().expect("a number of laps"),
            "--mode" => mode = val().parse().expect("vo, vo+wheel or viwo"),
            "--step" => step = val().parse().expect("a frame step"),
            "--seed" => seed = val().parse().expect("a seed"),
            "--config" => slam = common::slam_config_file(&val()),
            // cargo bench passes --bench
            "--bench" => {}
            o => panic!("unknown argument {o}"),
        }
    }
    let run = ScriptedRun::DefaultLoop;
    let motion: Arc<dyn Motion> = Arc::new(run.path());
    let lap_s = motion.period_s();
    let secs = lap_s * laps as f64;
    println!(
        "default loop, {laps} laps of {lap_s:.1} s, mode {}, frame step {step}, seed {seed}",
        mode.as_str()
    );
    use viwo_core::time::Clock;
    let clock = viwo_core::time::MonotonicClock::new();
    let t_wall = clock.now_ns();
    let row = common::evaluate_motion(
        run.world(),
        motion.clone(),
        mode,
        Some(secs),
        step,
        &slam,
        &FusionConfig::default(),
        seed,
    );
    let r = &row.result;
    // The map is the base frame at the first keyframe (the robot stands still at the
    // start of every lap): truth in that frame.
    let gt0 = common::base_pose(motion.as_ref(), 0.0);
    let truth = |t_ns: i64| -> Isometry3<f64> {
        gt0.inverse() * common::base_pose(motion.as_ref(), (t_ns - common::T0_NS) as f64 * 1e-9)
    };
    let fused: std::collections::BTreeMap<i64, Isometry3<f64>> =
        r.fused_trajectory.iter().copied().collect();
    let lap_of =
        |t_ns: i64| (((t_ns - common::T0_NS) as f64 * 1e-9 / lap_s) as usize).min(laps - 1);
    let keyframe_laps: Vec<usize> = r.keyframes.iter().map(|(t, _)| lap_of(*t)).collect();
    // A jump in the odometry: its step between two frames less the true motion.
    let odom_jumps: Vec<(i64, f64)> = r
        .odom_trajectory
        .windows(2)
        .map(|w| {
            let (t0, a) = w[0];
            let (t1, b) = w[1];
            let d_odom = b.translation.vector - a.translation.vector;
            let d_true = truth(t1).translation.vector - truth(t0).translation.vector;
            (t1, (d_odom - d_true).norm())
        })
        .collect();
    println!(
        "| lap | frames | lost | frame ms p50 / p99 / max | frames > 33 ms | keyframes (map) | loops / proximity accepted | SLAM error mean / max (m) | fused error mean / max (m) | odom jump max (mm) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for lap in 0..laps {
        let idx: Vec<usize> = (0..r.frames.len())
            .filter(|&i| lap_of(r.frames[i].t_ns) == lap)
            .collect();
        let mut ms: Vec<f64> = idx.iter().map(|&i| r.frame_ms[i]).collect();
        let lost = idx
            .iter()
            .filter(|&&i| r.frames[i].status != TrackingStatus::Tracking)
            .count();
        let slow = ms.iter().filter(|&&m| m > 33.0).count();
        let loops: u32 = idx.iter().map(|&i| r.frames[i].loops_accepted).sum();
        let prox: u32 = idx.iter().map(|&i| r.frames[i].proximity_accepted).sum();
        ms.sort_by(f64::total_cmp);
        let q = |p: f64| common::quantile(&ms, p);
        let err = |traj: &mut dyn Iterator<Item = (i64, Isometry3<f64>)>| {
            let e: Vec<f64> = traj
                .filter(|(t, _)| lap_of(*t) == lap)
                .map(|(t, p)| (p.translation.vector - truth(t).translation.vector).norm())
                .collect();
            let mean = e.iter().sum::<f64>() / e.len().max(1) as f64;
            (mean, e.iter().copied().fold(0.0, f64::max))
        };
        let (sm, sx) = err(&mut r.slam_trajectory.iter().copied());
        let (fm, fx) = err(&mut fused.iter().map(|(t, p)| (*t, *p)));
        let jump = odom_jumps
            .iter()
            .filter(|(t, _)| lap_of(*t) == lap)
            .map(|j| j.1)
            .fold(0.0, f64::max);
        println!(
            "| {} | {} | {} | {:.1} / {:.1} / {:.1} | {} | {} | {} / {} | {:.4} / {:.4} | {:.4} / {:.4} | {:.1} |",
            lap + 1,
            idx.len(),
            lost,
            q(0.5),
            q(0.99),
            ms.last().copied().unwrap_or(f64::NAN),
            slow,
            keyframe_laps.iter().filter(|&&l| l == lap).count(),
            loops,
            prox,
            sm,
            sx,
            fm,
            fx,
            jump * 1e3
        );
    }
    println!(
        "whole run: APE SLAM {:.4} m, fused {:.4} m (SE(3)-aligned); loops accepted {}, refused {}; optimizations {}; keyframes made {}, merged {} ({} loop checks), in the map {}; graph edges {}; wall {:.0} s",
        row.ape_slam_m,
        row.ape_fused_m,
        r.loops_accepted(),
        r.links.iter().filter(|l| !l.accepted).count(),
        r.stats.optimizations,
        r.stats.keyframes,
        r.stats.keyframes_merged,
        r.stats.revisit_checks,
        r.keyframes.len(),
        r.graph_edges,
        (clock.now_ns() - t_wall) as f64 * 1e-9
    );
}
