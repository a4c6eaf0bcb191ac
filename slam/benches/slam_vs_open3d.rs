//! The SLAM's visual odometry against Open3D's RGB-D odometry on the same frames: the
//! first 20 s of the S-path run written as a dataset (`viwo sim generate`'s format), both
//! without any motion guess from other sensors (VO only), APE RMSE (SE(3)-aligned) and
//! ms per frame side by side.
//!
//! Open3D runs in the project's Python (`$VIWO_PYTHON`, else the venv `scripts/setup.sh`
//! makes at `target/pyenv`) with `pip install open3d`; without it only our row is printed.
//! Open3D: frame-to-frame `compute_rgbd_odometry` (hybrid photometric + geometric
//! Jacobian, default pyramid), chained. Target: ≥ 3× faster at equal or better RMSE.
//!
//! `cargo bench -p viwo-slam --bench slam_vs_open3d`
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../tests/common/mod.rs"]
mod common;
mod open3d;

use std::sync::Arc;

use nalgebra::Isometry3;
use viwo_sim::dataset::{DatasetSpec, TrajectorySource, generate};
use viwo_sim::motion::Motion;
use viwo_sim::runs::ScriptedRun;
use viwo_slam::dataset::Dataset;
use viwo_slam::offline::FrameSource;
use viwo_slam::{RgbdView, Slam, SlamConfig, TrackingStatus};

const SECONDS: f64 = 20.0;

const OPEN3D: &str = r##"
import sys, time
import numpy as np
import open3d as o3d
d, fx, fy, cx, cy, w, h = sys.argv[1], *map(float, sys.argv[2:8])
intr = o3d.camera.PinholeCameraIntrinsic(int(w), int(h), fx, fy, cx, cy)
opt = o3d.pipelines.odometry.OdometryOption()
jac = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()
frames = [l.split() for l in open(d + "/associations.txt") if l.strip() and not l.startswith("#")]
def load(f):
    c = o3d.io.read_image(d + "/" + f[1]); z = o3d.io.read_image(d + "/" + f[3])
    return o3d.geometry.RGBDImage.create_from_color_and_depth(c, z, depth_scale=1000.0, depth_trunc=8.0, convert_rgb_to_intensity=True)
pose = np.eye(4); prev = None; spent = 0.0; fails = 0
for f in frames:
    cur = load(f)
    t0 = time.perf_counter()
    if prev is not None:
        ok, T, _ = o3d.pipelines.odometry.compute_rgbd_odometry(cur, prev, intr, np.eye(4), jac, opt)
        if ok:
            pose = pose @ T
        else:
            fails += 1
    spent += time.perf_counter() - t0
    prev = cur
    print(f[0], *pose.reshape(-1))
print("ms_per_frame", 1000.0 * spent / max(1, len(frames) - 1), "failures", fails)
"##;

fn main() {
    let run = ScriptedRun::SPath;
    let motion: Arc<dyn Motion> = Arc::new(run.path());
    let dir = tempfile::tempdir().unwrap();
    let mut spec = DatasetSpec::new(TrajectorySource::Run(run));
    spec.duration_s = Some(SECONDS);
    spec.threads = Some(2);
    generate(&spec, dir.path(), &mut |_| {}).unwrap();
    let mut ds = Dataset::open(dir.path()).unwrap();
    let tbc = ds.t_base_cam();
    // Ground truth at the frame stamps (dataset stamps are the true time from 0).
    let gt: Vec<(i64, Isometry3<f64>)> = ds
        .frames
        .iter()
        .map(|f| {
            (
                f.t_ns,
                common::base_pose(motion.as_ref(), f.t_ns as f64 * 1e-9),
            )
        })
        .collect();

    // Ours: VO only (no odometry guess), timed by the SLAM's stage clock.
    let clock: Arc<dyn viwo_core::time::Clock> = Arc::new(viwo_core::time::MonotonicClock::new());
    let mut slam = Slam::new(SlamConfig::default(), ds.intrinsics(), tbc, Some(clock)).unwrap();
    let (mut rgb, mut depth) = (Vec::new(), Vec::new());
    let (mut est, mut ms, mut lost) = (Vec::new(), 0.0, 0);
    for i in 0..ds.len() {
        let t = ds.read(i, &mut rgb, &mut depth).unwrap();
        let r = slam
            .process_frame(
                &RgbdView {
                    t_ns: t,
                    rgb: &rgb,
                    depth: &depth,
                },
                None,
            )
            .unwrap();
        ms += r.timings.extract_ms + r.timings.track_ms + r.timings.backend_ms;
        if r.status != TrackingStatus::Tracking {
            lost += 1;
        }
        if let Some(p) = r.pose_map_base {
            est.push((t, p));
        }
    }
    let n = ds.len() as f64;
    let ours = (common::ape_rmse(&gt, &est), ms / n);
    println!("| method | frames | APE RMSE (m) | ms/frame | lost/failed |");
    println!("|---|---|---|---|---|");
    println!(
        "| viwo-slam (VO only, no guess) | {} | {:.4} | {:.2} | {lost} |",
        ds.len(),
        ours.0,
        ours.1
    );

    let Some(py) = open3d::python() else {
        println!("Open3D: no project venv (scripts/setup.sh, or set VIWO_PYTHON): skipped");
        return;
    };
    let k = ds.intrinsics();
    let o = std::process::Command::new(&py)
        .arg("-c")
        .arg(OPEN3D)
        .arg(dir.path())
        .args(
            [
                k.fx,
                k.fy,
                k.cx,
                k.cy,
                f64::from(k.width),
                f64::from(k.height),
            ]
            .map(|v| v.to_string()),
        )
        .output()
        .unwrap();
    if !o.status.success() {
        println!(
            "Open3D: failed to run ({}): skipped",
            String::from_utf8_lossy(&o.stderr)
                .lines()
                .last()
                .unwrap_or("")
        );
        return;
    }
    let text = String::from_utf8_lossy(&o.stdout);
    let (chained, o3d_ms, fails) =
        open3d::parse_output(&text, |t| viwo_slam::dataset::parse_stamp_ns(t).unwrap());
    // Camera motion in the first camera's frame → base_link in the first base frame.
    let o3d: Vec<(i64, Isometry3<f64>)> = chained
        .into_iter()
        .map(|(t, c0c)| (t, tbc * c0c * tbc.inverse()))
        .collect();
    let theirs = common::ape_rmse(&gt, &o3d);
    println!(
        "| Open3D RGB-D odometry (hybrid) | {} | {:.4} | {:.2} | {fails} |",
        o3d.len(),
        theirs,
        o3d_ms
    );
    println!(
        "speed-up {:.1}×, RMSE ratio (ours / Open3D) {:.2}",
        o3d_ms / ours.1,
        ours.0 / theirs
    );
}
