//! Lens distortion end to end: frames of the S-path rendered by viwo-sim and warped
//! through a known plumb-bob lens (TUM Freiburg 1's coefficients on the simulated D435's
//! focal length), tracked by the camera-only SLAM with the lens model and without it.
//! With the model the keypoints are undistorted and the depth back-projected through the
//! ideal pixel: the trajectory is as good as on the pinhole frames; without it the
//! geometry is bent and the trajectory is measurably worse.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::Arc;

use nalgebra::Isometry3;
use viwo_sim::motion::Motion;
use viwo_sim::runs::ScriptedRun;
use viwo_slam::offline::{self, FrameSource, OfflineOptions, SensorStreams};
use viwo_slam::{Distortion, Intrinsics, Slam, SlamConfig, SlamError};

const FR1: [f64; 5] = [0.2624, -0.9531, -0.0054, 0.0026, 1.1633];

/// The pinhole frames of `inner` as a lens with `lens` would see them; `model` is what
/// the SLAM is told.
struct Distorted {
    inner: common::SimFrames,
    lens: Intrinsics,
    model: Intrinsics,
    /// Ideal pixel of every observed pixel of `lens`.
    map: Vec<[f32; 2]>,
    rgb: Vec<u8>,
    depth: Vec<u16>,
}

impl Distorted {
    fn new(inner: common::SimFrames, told: bool) -> Distorted {
        let pin = inner.intrinsics();
        let lens = Intrinsics {
            distortion: Distortion::PlumbBob(FR1),
            ..pin
        };
        let map = lens.undistortion_map().unwrap();
        Distorted {
            inner,
            lens,
            model: if told { lens } else { pin },
            map,
            rgb: Vec::new(),
            depth: Vec::new(),
        }
    }
}

impl FrameSource for Distorted {
    fn intrinsics(&self) -> Intrinsics {
        self.model
    }
    fn t_base_cam(&self) -> Isometry3<f64> {
        self.inner.t_base_cam()
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn read(
        &mut self,
        i: usize,
        rgb: &mut Vec<u8>,
        depth: &mut Vec<u16>,
    ) -> Result<i64, SlamError> {
        let t = self.inner.read(i, &mut self.rgb, &mut self.depth)?;
        let (w, h) = (self.lens.width as usize, self.lens.height as usize);
        rgb.clear();
        rgb.resize(w * h * 3, 0);
        depth.clear();
        depth.resize(w * h, 0);
        for (o, [u, v]) in self.map.iter().enumerate() {
            let (u, v) = (f64::from(*u), f64::from(*v));
            if u < 0.0 || v < 0.0 || u > (w - 2) as f64 || v > (h - 2) as f64 {
                continue;
            }
            // Colour bilinear, depth nearest (no mixing across depth edges).
            let (x0, y0) = (u.floor() as usize, v.floor() as usize);
            let (fx, fy) = (u - x0 as f64, v - y0 as f64);
            for c in 0..3 {
                let p = |x: usize, y: usize| f64::from(self.rgb[(y * w + x) * 3 + c]);
                let val = p(x0, y0) * (1.0 - fx) * (1.0 - fy)
                    + p(x0 + 1, y0) * fx * (1.0 - fy)
                    + p(x0, y0 + 1) * (1.0 - fx) * fy
                    + p(x0 + 1, y0 + 1) * fx * fy;
                rgb[o * 3 + c] = val.round() as u8;
            }
            depth[o] = self.depth[v.round() as usize * w + u.round() as usize];
        }
        Ok(t)
    }
}

fn run(told: bool, seconds: f64) -> (f64, f64) {
    let motion: Arc<dyn Motion> = Arc::new(ScriptedRun::SPath.path());
    let inner = common::SimFrames::new(ScriptedRun::SPath.world(), motion.clone(), seconds, 1);
    let mut frames = Distorted::new(inner, told);
    let mut slam = Slam::new(
        SlamConfig::default(),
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
