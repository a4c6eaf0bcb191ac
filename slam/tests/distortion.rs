//! Lens distortion end to end: frames of the S-path rendered by viwo-sim and warped
//! through a known plumb-bob lens (TUM Freiburg 1's coefficients on the simulated D435's
//! focal length), tracked by the camera-only SLAM with the lens model and without it.
//! With the model the keypoints are undistorted and the depth back-projected through the
//! ideal pixel: the trajectory is as good as on the pinhole frames; without it the
//! geometry is bent and the trajectory is measurably worse.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::Arc;

use viwo_sim::motion::Motion;
use viwo_sim::runs::ScriptedRun;
use viwo_slam::offline::{self, FrameSource, OfflineOptions, SensorStreams};
use viwo_slam::{Slam, SlamConfig};

fn run(told: bool, seconds: f64) -> (f64, f64) {
    let motion: Arc<dyn Motion> = Arc::new(ScriptedRun::SPath.path());
    let inner = common::SimFrames::new(ScriptedRun::SPath.world(), motion.clone(), seconds, 1);
    let mut frames = common::Distorted::new(inner, told);
    let mut slam = Slam::new(
        viwo_slam::offline::config_for(&SlamConfig::default(), &frames),
        frames.intrinsics(),
        frames.t_base_cam(),
        None,
    )
    .unwrap();
    let r = offline::run(
        &mut frames,
        &SensorStreams::default(),
        &mut slam,
        &viwo_fusion::FusionConfig::default(),
        viwo_fusion::Mode::Vo,
        &OfflineOptions {
            frame_step: 2,
            max_frames: None,
        },
        &mut |_, _| std::ops::ControlFlow::Continue(()),
    )
    .unwrap();
    let gt = common::ground_truth(motion.as_ref(), seconds);
    let tracked = r.stats.tracked as f64 / r.stats.frames.max(1) as f64;
    (common::ape_rmse(&gt, &r.slam_trajectory), tracked)
}

#[test]
fn keypoints_are_undistorted_with_the_lens_model() {
    let (with, tracked_with) = run(true, 12.0);
    let (without, tracked_without) = run(false, 12.0);
    println!(
        "S-path 12 s through an fr1 lens, camera only: with the model APE {with:.4} m \
         (tracked {:.1} %), without {without:.4} m (tracked {:.1} %)",
        100.0 * tracked_with,
        100.0 * tracked_without
    );
    assert!(tracked_with > 0.97, "tracked {:.1} %", 100.0 * tracked_with);
    assert!(with < 0.01, "APE with the lens model {with} m");
    assert!(
        without > 3.0 * with,
        "the lens model made no difference: {with} m with, {without} m without"
    );
}
