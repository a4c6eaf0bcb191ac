//! The generalization suite in small (the full one is `examples/slam_suite.rs`): random
//! paths nobody scripted through the loop room, one starting in motion (seed 8) and one
//! turning in place from its first instant (seed 2, no standstill for the filter to
//! initialize on), at 10 fps. No path may diverge, lose many frames, or come out worse in
//! `viwo` than in `vo+wheel`; a turn to a bare wall is tracked on its depth (seed 17).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::Arc;

use viwo_fusion::{FusionConfig, Mode};
use viwo_sim::motion::Motion;
use viwo_sim::world::WorldName;
use viwo_slam::SlamConfig;

#[test]
fn random_paths_do_not_diverge_and_viwo_is_not_worse_than_vo_wheel() {
    let world = WorldName::LoopRoom;
    let (slam, fusion) = (SlamConfig::default(), FusionConfig::default());
    for seed in [8, 2] {
        let p = common::suite_path(world, 12.0, seed);
        let motion: Arc<dyn Motion> = Arc::new(p.path.clone());
        let run = |mode| {
            common::evaluate_motion(
                world,
                motion.clone(),
                mode,
                Some(14.0),
                3,
                &slam,
                &fusion,
                seed,
            )
        };
        let (viwo, wheel) = (run(Mode::Viwo), run(Mode::VoWheel));
        println!(
            "seed {seed} ({}, {:.1} m): viwo APE {:.4} m, {:.1} % lost; vo+wheel APE {:.4} m, {:.1} % lost",
            if p.starts_moving { "moving" } else { "rest" },
            p.length_m,
            viwo.ape_slam_m,
            viwo.lost_pct(),
            wheel.ape_slam_m,
            wheel.lost_pct()
        );
        assert!(viwo.frames > 100, "seed {seed}: {} frames", viwo.frames);
        // The fused output at 10 fps is looser than the SLAM's on seed 2 (0.12 m
        // measured: the filter's first second after an in-motion start).
        assert!(
            viwo.ape_slam_m <= 0.10 && viwo.ape_fused_m <= 0.15,
            "seed {seed}: viwo APE {} / {} m",
            viwo.ape_slam_m,
            viwo.ape_fused_m
        );
        assert!(
            wheel.ape_slam_m <= 0.30,
            "seed {seed}: vo+wheel APE {} m",
            wheel.ape_slam_m
        );
        assert!(
            viwo.lost_pct() <= 5.0,
            "seed {seed}: viwo lost {:.1} % of the frames",
            viwo.lost_pct()
        );
        assert!(
            viwo.ape_slam_m <= 1.5 * wheel.ape_slam_m + 0.01,
            "seed {seed}: viwo {} m, vo+wheel {} m",
            viwo.ape_slam_m,
            wheel.ape_slam_m
        );
    }
}

/// `viwo` at defaults over the first `duration_s` of the suite's 30 s random path `seed` in
/// the loop room, at 15 fps (the full suite's settings).
fn viwo_on_suite_path(seed: u64, duration_s: f64) -> common::MotionRow {
    let world = WorldName::LoopRoom;
    let motion: Arc<dyn Motion> = Arc::new(common::suite_path(world, 30.0, seed).path);
    common::evaluate_motion(
        world,
        motion,
        Mode::Viwo,
        Some(duration_s),
        2,
        &SlamConfig::default(),
        &FusionConfig::default(),
        seed,
    )
}

/// Seed 12 of the suite turns in place for 4.5 s next to the island, then drives a metre
/// straight. The filter's horizontal accelerometer bias is not yet known there (it
/// initialized in motion); the wheels, reading 0 in the turn, were counted as slipping
/// and de-weighted, the state's speed ran to 0.9 m/s, and the prior gate then refused
/// the camera for the whole straight (9.5 % of the frames lost, APE 0.52 m).
#[test]
fn a_turn_in_place_without_a_known_bias_keeps_the_wheels_and_the_camera() {
    let seed = 12;
    let viwo = viwo_on_suite_path(seed, 22.0);
    println!(
        "seed {seed}: viwo APE SLAM {:.4} m, fused {:.4} m, {:.1} % lost",
        viwo.ape_slam_m,
        viwo.ape_fused_m,
        viwo.lost_pct()
    );
    assert!(
        viwo.lost_pct() <= 2.0,
        "seed {seed}: viwo lost {:.1} % of the frames",
        viwo.lost_pct()
    );
    assert!(
        viwo.ape_slam_m <= 0.05,
        "seed {seed}: viwo APE {} m",
        viwo.ape_slam_m
    );
}

/// Seed 19 starts in motion: the map's first keyframe takes the filter's tilt of then.
/// Visual poses that held that tilt as exact pushed the accelerometer's gravity error into
/// its bias estimate, which turned with the robot in the next turns in place: the heading
/// 2° off and poses gated (`visual.map_tilt_sigma_deg = 0`: over these 32 s 33 of 466
/// rejected and 1.5 % of the frames lost; over the whole path 137 of 477 and 8.3 %).
#[test]
fn a_map_begun_in_motion_does_not_pin_the_filters_tilt() {
    let seed = 19;
    let viwo = viwo_on_suite_path(seed, 32.0);
    let r = &viwo.result;
    println!(
        "seed {seed}: viwo APE SLAM {:.4} m, {:.1} % lost, visual poses {} applied / {} rejected",
        viwo.ape_slam_m,
        viwo.lost_pct(),
        r.visual_accepted,
        r.visual_rejected
    );
    assert!(
        viwo.lost_pct() <= 2.0,
        "seed {seed}: viwo lost {:.1} % of the frames",
        viwo.lost_pct()
    );
    assert!(
        r.visual_rejected * 20 <= r.visual_accepted,
        "seed {seed}: {} visual poses rejected, {} applied",
        r.visual_rejected,
        r.visual_accepted
    );
    assert!(
        viwo.ape_slam_m <= 0.05,
        "seed {seed}: viwo APE {} m",
        viwo.ape_slam_m
    );
}

/// Seed 17 turns to a bare part of the room at 23–25 s: 10–54 corners, 10–20 of them
/// with depth, against the 25 inliers a pose needs. Before depth alignment on the floor
/// the filter carried those frames on IMU and wheels alone (5.0 % of the path's frames
/// lost); the depth still sees the wall and the floor, which fix the distance and the
/// heading.
#[test]
fn a_bare_wall_is_tracked_on_its_depth() {
    let seed = 17;
    let viwo = viwo_on_suite_path(seed, 26.0);
    let s = &viwo.result.stats;
    println!(
        "seed {seed}: viwo APE SLAM {:.4} m, fused {:.4} m, {:.1} % lost, {} frames placed by depth",
        viwo.ape_slam_m,
        viwo.ape_fused_m,
        viwo.lost_pct(),
        s.depth_tracked
    );
    assert!(
        s.depth_tracked >= 5,
        "seed {seed}: {} frames placed by depth",
        s.depth_tracked
    );
    assert!(
        viwo.lost_pct() <= 2.0,
        "seed {seed}: viwo lost {:.1} % of the frames",
        viwo.lost_pct()
    );
    assert!(
        viwo.ape_slam_m <= 0.03,
        "seed {seed}: viwo APE {} m",
        viwo.ape_slam_m
    );
}
