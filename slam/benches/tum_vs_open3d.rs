//! Real Kinect frames: the SLAM (camera only, `vo`, the path of `viwo eval slam
//! --camera tum-fr1 --mode vo`) and Open3D's RGB-D odometry on the same TUM RGB-D
//! sequence, in the same run: APE RMSE (SE(3)-aligned, stamps paired within TUM's 20 ms)
//! on the whole run and on its part after the first `--split` seconds (aligned on its
//! own), frames tracked, ms per frame.
//!
//! `cargo bench -p viwo-slam --bench tum_vs_open3d [-- DIR... [--camera tum-fr1|…|FILE.toml]
//! [--split S]]` — default: the sequences in `../shared/datasets/tum_rgbd` (a relative DIR is
//! taken from `slam/`, where cargo runs benches: pass an absolute path).
//!
//! Open3D (`$VIWO_PYTHON`, else `target/pyenv` from `scripts/setup.sh`) runs
//! frame-to-frame `compute_rgbd_odometry` (hybrid term, default pyramid) chained, on the
//! TUM pinhole intrinsics (it has no distortion model), depth scale 5000; only its calls
//! are timed. Ours is timed by the SLAM's own stage clock (feature extraction, tracking,
//! back end; image decoding excluded for both).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::Isometry3;
use viwo_eval::Trajectory;
use viwo_eval::metrics::{SyncOptions, evaluate_ape_translation_se3_or_origin_sync};
use viwo_slam::dataset::{CameraPreset, Dataset};
use viwo_slam::offline::{self, OfflineOptions, SensorStreams};
use viwo_slam::{Slam, SlamConfig};

mod open3d;

const OPEN3D: &str = r##"
import sys, time
import numpy as np
import open3d as o3d
d, fx, fy, cx, cy, w, h, scale = sys.argv[1], *map(float, sys.argv[2:9])
pairs = [l.split() for l in sys.stdin if l.strip()]
intr = o3d.camera.PinholeCameraIntrinsic(int(w), int(h), fx, fy, cx, cy)
opt = o3d.pipelines.odometry.OdometryOption()
jac = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()
def load(f):
    c = o3d.io.read_image(f[1]); z = o3d.io.read_image(f[2])
    return o3d.geometry.RGBDImage.create_from_color_and_depth(c, z, depth_scale=scale, depth_trunc=4.0, convert_rgb_to_intensity=True)
pose = np.eye(4); prev = None; spent = 0.0; fails = 0
for f in pairs:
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
print("ms_per_frame", 1000.0 * spent / max(1, len(pairs) - 1), "failures", fails)
"##;

fn traj(name: &str, v: &[(i64, Isometry3<f64>)]) -> Trajectory {
    Trajectory::from_stamped_isometries(name, v)
}

/// APE RMSE of `est` against `gt` over stamps ≥ `from_ns` (its own SE(3) alignment).
fn ape(gt: &Trajectory, est: &[(i64, Isometry3<f64>)], from_ns: i64) -> Option<f64> {
    let part: Vec<_> = est.iter().copied().filter(|(t, _)| *t >= from_ns).collect();
    if part.len() < 10 {
        return None;
    }
    let sync = SyncOptions {
        max_diff: 0.02,
        offset: 0.0,
    };
    evaluate_ape_translation_se3_or_origin_sync(gt, &traj("est", &part), &sync)
        .ok()
        .map(|(r, _)| r.stats.rmse)
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.4}"))
}

/// Open3D's chained trajectory, its ms per call and its failed calls.
type Open3dRun = (Vec<(i64, Isometry3<f64>)>, f64, usize);

fn run_open3d(ds: &Dataset, py: &Path) -> Result<Open3dRun, String> {
    use std::io::Write;
    let k = ds.intrinsics;
    let mut child = std::process::Command::new(py)
        .arg("-c")
        .arg(OPEN3D)
        .arg(&ds.dir)
        .args(
            [
                k.fx,
                k.fy,
                k.cx,
                k.cy,
                f64::from(k.width),
                f64::from(k.height),
                1.0 / k.depth_scale_m,
            ]
            .map(|v| v.to_string()),
        )
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| e.to_string())?;
    {
        let mut sin = child.stdin.take().unwrap();
        for f in &ds.frames {
            writeln!(sin, "{} {} {}", f.t_ns, f.rgb.display(), f.depth.display()).unwrap();
        }
    }
    let o = child.wait_with_output().map_err(|e| e.to_string())?;
    if !o.status.success() {
        return Err(String::from_utf8_lossy(&o.stderr)
            .lines()
            .last()
            .unwrap_or("")
            .to_string());
    }
    Ok(open3d::parse_output(
        &String::from_utf8_lossy(&o.stdout),
        |t| t.parse().unwrap(),
    ))
}

fn main() {
    let mut dirs: Vec<PathBuf> = Vec::new();
    let mut camera: CameraPreset = CameraPreset::TumFr1;
    let mut split_s = 8.0;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--bench" => {}
            "--camera" => camera = args.next().expect("--camera PRESET").parse().unwrap(),
            "--split" => split_s = args.next().expect("--split S").parse().unwrap(),
            d => dirs.push(d.into()),
        }
    }
    if dirs.is_empty() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/datasets/tum_rgbd");
        dirs = ["fr1_rpy_first8s", "fr1_plant_19"]
            .iter()
            .map(|d| root.join(d))
            .filter(|d| d.is_dir())
            .collect();
    }
    println!(
        "| sequence | method | frames | tracked | APE RMSE (m) | after {split_s} s (m) | ms/frame |"
    );
    println!("|---|---|---|---|---|---|---|");
    let py = open3d::python();
    for dir in dirs {
        let name = dir.file_name().unwrap().to_string_lossy().to_string();
        let mut ds = Dataset::open_tum(&dir, &camera).unwrap();
        let gt = viwo_eval::io::read_tum(&dir.join("groundtruth.txt")).unwrap();
        let t0 = ds.frames.first().map_or(0, |f| f.t_ns);
        let split_ns = t0 + (split_s * 1e9) as i64;
        let clock: Arc<dyn viwo_core::time::Clock> =
            Arc::new(viwo_core::time::MonotonicClock::new());
        let mut slam = Slam::new(
            SlamConfig::default(),
            ds.intrinsics,
            ds.t_base_cam,
            Some(clock),
        )
        .unwrap();
        let r = offline::run(
            &mut ds,
            &SensorStreams::default(),
            &mut slam,
            &viwo_fusion::FusionConfig::default(),
            viwo_fusion::Mode::Vo,
            &OfflineOptions::default(),
            &mut |_, _| std::ops::ControlFlow::Continue(()),
        )
        .unwrap();
        let n = r.frames.len();
        let ms = r.frame_ms.iter().sum::<f64>() / n.max(1) as f64;
        println!(
            "| {name} | viwo-slam vo | {n} | {:.1} % | {} | {} | {ms:.2} |",
            100.0 * r.stats.tracked as f64 / n.max(1) as f64,
            fmt(ape(&gt, &r.slam_trajectory, i64::MIN)),
            fmt(ape(&gt, &r.slam_trajectory, split_ns)),
        );
        let Some(py) = &py else {
            println!(
                "| {name} | Open3D | skipped: no project venv (scripts/setup.sh or VIWO_PYTHON) |"
            );
            continue;
        };
        match run_open3d(&ds, py) {
            Ok((est, o_ms, fails)) => println!(
                "| {name} | Open3D RGB-D odometry (hybrid) | {} | {} failed | {} | {} | {o_ms:.2} |",
                est.len(),
                fails,
                fmt(ape(&gt, &est, i64::MIN)),
                fmt(ape(&gt, &est, split_ns)),
            ),
            Err(e) => println!("| {name} | Open3D | failed: {e} |"),
        }
    }
}
