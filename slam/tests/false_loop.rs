//! False loop closures: viwo-sim's `twin-rooms` world has two identical rooms (one is
//! the other turned by 180°, textures and lighting included). The robot drives from room
//! A into room B, turns around and heads back — in B it then sees what it saw in A at
//! the start. Appearance alone proposes that loop; it must not end up in the graph
//! (refused by the odometry prior gate or rejected by the optimizer check), and the
//! trajectory must not be bent by it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::Arc;

use viwo_fusion::{FusionConfig, Mode};
use viwo_sim::motion::Motion;
use viwo_sim::runs::ScriptedRun;
use viwo_slam::offline::{self, FrameSource, OfflineOptions};
use viwo_slam::{Slam, SlamConfig};

#[test]
fn identical_rooms_do_not_close_a_wrong_loop() {
    let run = ScriptedRun::TwinRooms;
    let motion: Arc<dyn Motion> = Arc::new(run.path());
    // Into B, the turn, and 12 s heading back through B (where A's start view repeats).
    let dur = 55.0f64.min(motion.period_s());
    let mut frames = common::SimFrames::new(run.world(), motion.clone(), dur, 3);
    let (imu, wheel) = common::sensors(&motion, dur, 3);
    let mut slam = Slam::new(
        viwo_slam::offline::config_for(&SlamConfig::default(), &frames),
        frames.intrinsics(),
        frames.t_base_cam(),
        None,
    )
    .unwrap();
    let opts = OfflineOptions {
        frame_step: 2,
        max_frames: None,
    };
    let out = offline::run(
        &mut frames,
        &offline::SensorStreams {
            imu: &imu,
            wheel: &wheel,
        },
        &mut slam,
        &FusionConfig::default(),
        Mode::Viwo,
        &opts,
        &mut |_, _| std::ops::ControlFlow::Continue(()),
    )
    .unwrap();
    let gt_at = |t: i64| common::base_pose(motion.as_ref(), (t - common::T0_NS) as f64 * 1e-9);
    let mut wrong_proposed = 0;
    for l in out
        .links
        .iter()
        .filter(|l| l.kind == "loop" || l.kind == "proximity")
    {
        let (ta, tb) = (
            slam.node_time(l.from).unwrap(),
            slam.node_time(l.to).unwrap(),
        );
        let d = (gt_at(ta).translation.vector - gt_at(tb).translation.vector).norm();
        println!(
            "{} {} → {}: {:.2} m apart in truth, {} inliers, accepted {}, refused by {:?}",
            l.kind, l.from, l.to, d, l.inliers, l.accepted, l.refused_by
        );
        if d > 3.0 {
            wrong_proposed += 1;
            assert!(
                !l.accepted,
                "wrong {} {}→{} ({d:.1} m apart) accepted",
                l.kind, l.from, l.to
            );
        }
    }
    // The path is a straight line out and back (SE(3) alignment is degenerate): the
    // error after aligning the first poses.
    let (t0, p0) = out.slam_trajectory[0];
    let align = gt_at(t0) * p0.inverse();
    let se: f64 = out
        .slam_trajectory
        .iter()
        .map(|(t, p)| {
            ((align * p).translation.vector - gt_at(*t).translation.vector).norm_squared()
        })
        .sum();
    let ape = (se / out.slam_trajectory.len() as f64).sqrt();
    println!(
        "twin rooms: {} keyframes, {} loop hypotheses, {} verified, {} accepted, {} wrong links proposed \
         (all refused); gated {}, rejected by the optimizer {}; position RMSE (first-pose aligned) {:.4} m",
        out.stats.keyframes,
        out.stats.loop_hypotheses,
        out.stats.loops_verified,
        out.stats.loops_accepted,
        wrong_proposed,
        out.stats.links_gated,
        out.stats.links_rejected_by_optimizer,
        ape
    );
    // Nothing bent the map: the trajectory stays accurate.
    assert!(ape < 0.15, "RMSE {ape} m: a wrong constraint got in");
    // The keyframe graph holds only true links.
    for e in slam.graph().edges.iter().filter(|e| e.kind.is_loop_like()) {
        let (ta, tb) = (
            slam.node_time(e.from).unwrap(),
            slam.node_time(e.to).unwrap(),
        );
        let d = (gt_at(ta).translation.vector - gt_at(tb).translation.vector).norm();
        assert!(
            d < 3.0,
            "graph holds a link {}→{} between places {d:.1} m apart",
            e.from,
            e.to
        );
    }
}
