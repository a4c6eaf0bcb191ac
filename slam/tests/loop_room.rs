//! The closed loop room (viwo-sim's `loop-room` world and run: a loop around the
//! furniture island with a full turn in place, back to the start), mapped once by the
//! SLAM ⇄ VIWO closed loop at 15 fps, then:
//!
//! * the loop is closed: a loop closure is detected, verified and accepted, between
//!   keyframes that are truly near each other;
//! * the occupancy grid matches the world's floor plan (≥ 90 % of the wall cells the
//!   camera saw are occupied, ≤ 5 % of the occupied cells are off any wall);
//! * the dense cloud exports as PLY and PCD, and Open3D reads the PLY back (point count,
//!   colours, centroid; required under `VIWO_REQUIRE_CROSSCHECK=1`);
//! * the map saved to SQLite, reloaded in localization mode, relocalizes within 2 s of
//!   sim time of seeing a mapped place.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::{Arc, Mutex, OnceLock};

use nalgebra::{Isometry3, Point3};
use viwo_fusion::{FusionConfig, Mode};
use viwo_sim::camera::camera_pose;
use viwo_sim::motion::Motion;
use viwo_sim::runs::ScriptedRun;
use viwo_sim::world::{Ray, Target};
use viwo_slam::map::{self, Cell};
use viwo_slam::offline::{self, FrameSource, OfflineOptions, OfflineRun};
use viwo_slam::{RgbdView, Slam, SlamConfig, SlamMode, TrackingStatus};

struct Mapped {
    _dir: tempfile::TempDir,
    db: std::path::PathBuf,
    motion: Arc<dyn Motion>,
    slam: Mutex<Slam>,
    run: OfflineRun,
    /// `T_world_map` from the first keyframe (fixed in the graph) and its ground truth.
    t_world_map: Isometry3<f64>,
}

fn mapped() -> &'static Mapped {
    static M: OnceLock<Mapped> = OnceLock::new();
    M.get_or_init(|| {
        let run = ScriptedRun::LoopRoom;
        let motion: Arc<dyn Motion> = Arc::new(run.path());
        let dur = motion.period_s();
        let mut frames = common::SimFrames::new(run.world(), motion.clone(), dur, 1);
        let (imu, wheel) = common::sensors(&motion, dur, 1);
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("loop-room.db");
        let cfg = SlamConfig {
            map_db: Some(db.clone()),
            ..SlamConfig::default()
        };
        let mut slam = Slam::new(viwo_slam::offline::config_for(&cfg, &frames), frames.intrinsics(), frames.t_base_cam(), None).unwrap();
        let opts = OfflineOptions {
            frame_step: 2,
            max_frames: None,
        };
        let out = offline::run(
            &mut frames,
            &offline::SensorStreams { imu: &imu, wheel: &wheel },
            &mut slam,
            &FusionConfig::default(),
            Mode::Viwo,
            &opts,
            &mut |_, _| std::ops::ControlFlow::Continue(()),
        )
        .unwrap();
        slam.save().unwrap();
        let (t0, p0) = out.keyframes[0];
        let gt0 = common::base_pose(motion.as_ref(), (t0 - common::T0_NS) as f64 * 1e-9);
        let gt = common::ground_truth(motion.as_ref(), dur);
        println!(
            "loop-room @15 fps, viwo: {} frames, {} keyframes, APE SLAM {:.4} m, fused {:.4} m, keyframes {:.4} m; {:?}",
            out.slam_trajectory.len(),
            out.stats.keyframes,
            common::ape_rmse(&gt, &out.slam_trajectory),
            common::ape_rmse(&gt, &out.fused_trajectory),
            common::ape_rmse(&gt, &out.keyframes),
            out.stats
        );
        Mapped {
            _dir: dir,
            db,
            motion,
            slam: Mutex::new(slam),
            run: out,
            t_world_map: gt0 * p0.inverse(),
        }
    })
}

fn gt_at(m: &Mapped, t_ns: i64) -> Isometry3<f64> {
    common::base_pose(m.motion.as_ref(), (t_ns - common::T0_NS) as f64 * 1e-9)
}

#[test]
fn the_loop_is_closed_between_true_neighbours() {
    let m = mapped();
    let slam = m.slam.lock().unwrap();
    let loops: Vec<_> = m.run.links.iter().filter(|l| l.kind == "loop").collect();
    for l in &loops {
        let (ta, tb) = (
            slam.node_time(l.from).unwrap(),
            slam.node_time(l.to).unwrap(),
        );
        let d = (gt_at(m, ta).translation.vector - gt_at(m, tb).translation.vector).norm();
        println!(
            "loop {} → {} ({:.1} s apart, {:.2} m apart in truth): {} inliers, accepted {}, refused by {:?}",
            l.from,
            l.to,
            (tb - ta) as f64 * 1e-9,
            d,
            l.inliers,
            l.accepted,
            l.refused_by
        );
        if l.accepted {
            assert!(
                d < 1.5,
                "accepted loop {}→{} joins places {d:.2} m apart",
                l.from,
                l.to
            );
        }
    }
    let accepted = loops.iter().filter(|l| l.accepted).count();
    assert!(
        accepted >= 1,
        "no loop closure accepted ({} verified)",
        m.run.stats.loops_verified
    );
    // The end of the run is the start pose: after closing, the last keyframe sits on the
    // first one in the map as in the world.
    let (t0, first) = m.run.keyframes[0];
    let (t1, last) = *m.run.keyframes.last().unwrap();
    let gap = first.inverse() * last;
    let truth = gt_at(m, t0).inverse() * gt_at(m, t1);
    let err = (gap.translation.vector - truth.translation.vector).norm();
    println!(
        "first-to-last keyframe: {:.3} m in the map, {:.3} m in truth, error {err:.3} m",
        gap.translation.vector.norm(),
        truth.translation.vector.norm()
    );
    assert!(
        err < 0.1,
        "the loop is not closed: the end is {err} m off the start"
    );
}

#[test]
fn occupancy_grid_matches_the_floor_plan() {
    let m = mapped();
    let slam = m.slam.lock().unwrap();
    let grid = slam.occupancy_grid().unwrap();
    let world = viwo_sim::world::World::named(ScriptedRun::LoopRoom.world());
    let gcfg = &slam.config().grid;
    let band = |b: &viwo_sim::world::Block| {
        f64::from(b.min[2]) < gcfg.max_obstacle_height_m
            && f64::from(b.max[2]) > gcfg.min_obstacle_height_m
    };
    let map_of_world = m.t_world_map.inverse();
    // Wall cells the camera saw: rays across the field of view from every keyframe's
    // true camera pose, at the camera's height, up to the grid's range.
    let mount = viwo_sim::camera::CameraSimConfig::default().mount;
    let mut truth = std::collections::HashSet::new();
    for (t, _) in &m.run.keyframes {
        let st = m.motion.state((t - common::T0_NS) as f64 * 1e-9);
        let cam = camera_pose(&st, &mount);
        let o = cam.translation.vector;
        for k in 0..=48 {
            // Optical frame: z forward, x right; ±27° (the 640 px field of view).
            let a = (-27.0 + 54.0 * f64::from(k) / 48.0).to_radians();
            let d = cam.rotation * nalgebra::Vector3::new(a.sin(), 0.0, a.cos());
            let ray = Ray {
                o: [o.x as f32, o.y as f32, o.z as f32],
                d: [d.x as f32, d.y as f32, d.z as f32],
            };
            let Some(hit) = world.cast(&ray, &[], true) else {
                continue;
            };
            let Target::Block(i) = hit.surface.target else {
                continue;
            };
            let t = f64::from(hit.surface.t);
            if t > gcfg.max_range_m * 0.9 || !band(&world.blocks()[i as usize]) {
                continue;
            }
            let p = o + d * (t + 0.01);
            let pm = map_of_world * Point3::from(p);
            if let Some(c) = grid.index_of(pm.x, pm.y) {
                truth.insert(c);
            }
        }
    }
    let occupied_near = |(ix, iy): (usize, usize)| {
        (-1i64..=1).any(|dy| {
            (-1i64..=1).any(|dx| {
                let (x, y) = (ix as i64 + dx, iy as i64 + dy);
                x >= 0
                    && y >= 0
                    && (x as usize) < grid.width
                    && (y as usize) < grid.height
                    && grid.get(x as usize, y as usize) == Cell::Occupied
            })
        })
    };
    let found = truth.iter().filter(|c| occupied_near(**c)).count();
    let (free, occ) = grid.counts();
    let mut false_occ = 0;
    for iy in 0..grid.height {
        for ix in 0..grid.width {
            if grid.get(ix, iy) != Cell::Occupied {
                continue;
            }
            let c = grid.centre(ix, iy);
            let w = m.t_world_map * Point3::new(c[0], c[1], 0.0);
            let dmin = world
                .blocks()
                .iter()
                .filter(|b| band(b))
                .map(|b| b.distance_xy(w.x as f32, w.y as f32))
                .fold(f32::INFINITY, f32::min);
            if f64::from(dmin) > 2.0 * grid.resolution_m {
                false_occ += 1;
            }
        }
    }
    let recall = found as f64 / truth.len().max(1) as f64;
    let false_ratio = f64::from(false_occ) / occ.max(1) as f64;
    println!(
        "grid {}×{} cells of {} m: {free} free, {occ} occupied; wall cells seen {}, found {found} \
         ({:.1} %); occupied off any wall {false_occ} ({:.2} %)",
        grid.width,
        grid.height,
        grid.resolution_m,
        truth.len(),
        100.0 * recall,
        100.0 * false_ratio
    );
    assert!(
        truth.len() > 200,
        "too few wall cells in view: {}",
        truth.len()
    );
    assert!(
        recall >= 0.9,
        "only {:.1} % of the wall cells found",
        100.0 * recall
    );
    assert!(
        false_ratio <= 0.05,
        "{:.2} % of occupied cells are off the walls",
        100.0 * false_ratio
    );
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("grid.png");
    grid.write_png(&png).unwrap();
    assert!(std::fs::metadata(&png).unwrap().len() > 100);
    assert!(
        std::fs::read_to_string(png.with_extension("yaml"))
            .unwrap()
            .contains("resolution: 0.05")
    );
}

/// The project's Python (`$VIWO_PYTHON`, or the venv of `scripts/setup.sh`).
fn python() -> Option<std::path::PathBuf> {
    if let Some(p) = std::env::var_os("VIWO_PYTHON") {
        return Some(p.into());
    }
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/pyenv/bin/python");
    p.is_file().then_some(p)
}

#[test]
fn dense_cloud_exports_as_ply() {
    let m = mapped();
    let slam = m.slam.lock().unwrap();
    let clouds = slam.clouds().unwrap();
    let pts = map::point_cloud(
        slam.config().cloud_voxel_m,
        4.0,
        clouds.iter().map(|(p, c)| (*p, c.as_slice())),
    );
    assert!(pts.len() > 5000, "{} points", pts.len());
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("map.ply");
    map::write_ply(&ply, &pts).unwrap();
    let bytes = std::fs::read(&ply).unwrap();
    let end = b"end_header\n";
    let h = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
    let header = std::str::from_utf8(&bytes[..h]).unwrap();
    assert!(
        header.contains(&format!("element vertex {}", pts.len())),
        "{header}"
    );
    assert_eq!(
        bytes.len() - h,
        pts.len() * 15,
        "binary body is 3 floats + 3 bytes per point"
    );
    let pcd = dir.path().join("map.pcd");
    map::write_pcd(&pcd, &pts).unwrap();
    let t = std::fs::read_to_string(&pcd).unwrap();
    assert_eq!(t.lines().count(), 11 + pts.len());
    open3d_reads_ply(&ply, &pts);
}

/// Open3D reads the PLY back: same point count, colours present, same centroid and
/// mean colour (so the binary body was parsed as we meant it, not only the header).
/// Skipped without open3d, unless `VIWO_REQUIRE_CROSSCHECK=1` (the test command sets
/// it; `scripts/setup.sh` installs open3d in the project venv), where that fails.
fn open3d_reads_ply(ply: &std::path::Path, pts: &[map::MapPoint3]) {
    let require = std::env::var("VIWO_REQUIRE_CROSSCHECK").is_ok_and(|v| v == "1");
    let skip = |why: String| {
        assert!(
            !require,
            "VIWO_REQUIRE_CROSSCHECK=1 but the Open3D check cannot run: {why} \
             (scripts/setup.sh installs open3d-cpu in target/pyenv)"
        );
        eprintln!("SKIPPED the Open3D check: {why}");
    };
    let Some(py) = python() else {
        return skip("no project venv (run scripts/setup.sh or set VIWO_PYTHON)".into());
    };
    let o = std::process::Command::new(&py)
        .arg("-c")
        .arg(
            "import sys, numpy as np, open3d as o3d\n\
             p = o3d.io.read_point_cloud(sys.argv[1])\n\
             x = np.asarray(p.points); c = np.asarray(p.colors) * 255.0\n\
             print(len(x), p.has_colors(), *x.mean(axis=0), *c.mean(axis=0))",
        )
        .arg(ply)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    if !o.status.success() && err.contains("No module named") {
        let what = err.lines().last().unwrap_or_default();
        return skip(format!("{}: {what}", py.display()));
    }
    assert!(o.status.success(), "open3d failed: {err}");
    let out = String::from_utf8_lossy(&o.stdout);
    let f: Vec<&str> = out.split_whitespace().collect();
    assert_eq!(f.len(), 8, "Open3D printed {out}");
    assert_eq!(f[0], pts.len().to_string(), "point count read by Open3D");
    assert_eq!(f[1], "True", "Open3D found no colours");
    let n = pts.len() as f64;
    let mut want = [0.0_f64; 6];
    for p in pts {
        for k in 0..3 {
            want[k] += f64::from(p.p[k]) / n;
            want[3 + k] += f64::from(p.rgb[k]) / n;
        }
    }
    for (k, w) in want.iter().enumerate() {
        let got: f64 = f[2 + k].parse().unwrap();
        let tol = if k < 3 { 1e-4 } else { 1e-3 };
        assert!(
            (got - w).abs() <= tol,
            "Open3D's mean of column {k} is {got}, ours {w}"
        );
    }
    println!(
        "Open3D read the PLY: {} points with colours, centroid ({}, {}, {}) m, mean colour ({}, {}, {}) — same as written",
        f[0], f[2], f[3], f[4], f[5], f[6], f[7]
    );
}

#[test]
fn saved_map_relocalizes_within_two_seconds() {
    let m = mapped();
    let motion = m.motion.clone();
    let (k, tbc) = {
        let s = m.slam.lock().unwrap();
        (*s.intrinsics(), *s.t_base_cam())
    };
    let cfg = SlamConfig {
        mode: SlamMode::Localization,
        map_db: Some(m.db.clone()),
        ..SlamConfig::default()
    };
    let mut loc = Slam::new(cfg, k, tbc, None).unwrap();
    let (wm, all) = loc.memory_sizes();
    assert!(
        all >= 10 && wm > 0,
        "map has {all} nodes, {wm} in working memory"
    );
    // The robot restarts at 20 s into the run (on the first long side, mapped), with a
    // fresh odometry frame.
    let start_s = 20.0;
    let mut frames = common::SimFrames::new(
        ScriptedRun::LoopRoom.world(),
        motion.clone(),
        start_s + 3.0,
        7,
    );
    let first = (start_s * frames.cam.fps) as usize;
    let gt_start = common::base_pose(motion.as_ref(), frames.stamp_s(first));
    let (mut rgb, mut depth) = (Vec::new(), Vec::new());
    let mut localized_at = None;
    for i in first..frames.len() {
        let t = frames.read(i, &mut rgb, &mut depth).unwrap();
        let ts = frames.stamp_s(i);
        let odom = gt_start.inverse() * common::base_pose(motion.as_ref(), ts);
        let r = loc
            .process_frame(
                &RgbdView {
                    t_ns: t,
                    rgb: &rgb,
                    depth: &depth,
                },
                Some(&odom),
            )
            .unwrap();
        if r.status == TrackingStatus::Tracking {
            let p = r.pose_map_base.unwrap();
            let err = ((m.t_world_map * p).translation.vector
                - common::base_pose(motion.as_ref(), ts).translation.vector)
                .norm();
            localized_at = Some((ts - frames.stamp_s(first), err));
            break;
        }
    }
    let (after_s, err) = localized_at.expect("never relocalized in 3 s");
    println!("relocalized {after_s:.3} s after restarting, position error {err:.3} m");
    assert!(after_s <= 2.0, "relocalized only after {after_s} s");
    assert!(err < 0.15, "relocalized {err} m off");
    assert_eq!(loc.stats().relocalizations, 1);
}
