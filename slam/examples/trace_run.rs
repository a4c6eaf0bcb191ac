//! Per-frame trace of one closed-loop run: SLAM and fused position errors against the
//! ground truth (map frame = world frame at start), to see where a run goes wrong.
//!
//! `cargo run --release -p viwo-slam --example trace_run -- RUN [MODE] [SECONDS] [STEP] [SLAM.toml]`
//!
//! `RUN` is a scripted run's name, or `seed:N` for the generalization suite's random path
//! `N` in the loop room (`SECONDS` is then its least duration, default 30).
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::sync::Arc;

use viwo_fusion::Mode;
use viwo_sim::motion::Motion;
use viwo_sim::runs::ScriptedRun;
use viwo_sim::world::WorldName;
use viwo_slam::SlamConfig;

fn main() {
    let mut args = std::env::args().skip(1);
    let name = args.next().expect("RUN");
    let mode: Mode = args.next().map_or(Mode::Viwo, |m| m.parse().expect("mode"));
    let secs: Option<f64> = args.next().map(|s| s.parse().expect("seconds"));
    let step: usize = args.next().map_or(1, |s| s.parse().expect("step"));
    // Optional fifth argument: a SLAM configuration (TOML, the keys of `[slam]`).
    let slam: SlamConfig = args
        .next()
        .map_or_else(SlamConfig::default, |path| common::slam_config_file(&path));
    let (motion, result): (Arc<dyn Motion>, _) = match name.strip_prefix("seed:") {
        Some(seed) => {
            let seed = seed.parse().expect("a seed");
            let world = WorldName::LoopRoom;
            let motion: Arc<dyn Motion> =
                Arc::new(common::suite_path(world, secs.unwrap_or(30.0), seed).path);
            let fusion = viwo_fusion::FusionConfig::default();
            let row = common::evaluate_motion(
                world,
                motion.clone(),
                mode,
                None,
                step,
                &slam,
                &fusion,
                seed,
            );
            let ape = (row.ape_slam_m, row.ape_fused_m, row.ape_keyframes_m);
            (motion, (row.result, ape))
        }
        None => {
            let run: ScriptedRun = name.parse().expect("a run name");
            let row = common::evaluate(run, mode, secs, step, &slam, 1);
            let ape = (row.ape_slam_m, row.ape_fused_m, row.ape_keyframes_m);
            (Arc::new(run.path()), (row.result, ape))
        }
    };
    let (r, (ape_slam, ape_fused, ape_kf)) = (&result.0, result.1);
    let fused: std::collections::HashMap<i64, _> = r.fused_trajectory.iter().copied().collect();
    for (i, (t, p)) in r.slam_trajectory.iter().enumerate() {
        let ts = (t - common::T0_NS) as f64 * 1e-9;
        let gt = common::base_pose(motion.as_ref(), ts);
        let e = (p.translation.vector - gt.translation.vector).norm();
        let yaw_e = (p.rotation * gt.rotation.inverse()).angle().to_degrees();
        let fe = fused
            .range_near(*t)
            .map(|f| (f.translation.vector - gt.translation.vector).norm());
        let every: usize = std::env::var("TRACE_EVERY")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(10);
        let fl = r.frames[i];
        let oe = fl
            .odom
            .map(|o| (o.translation.vector - gt.translation.vector).norm());
        if i % every == 0 {
            println!(
                "{i:5} t {ts:7.2} {:?} {:4} gt ({:6.2},{:5.2}) slam ({:6.2},{:5.2},{:5.2}) err {e:7.3} rot {yaw_e:6.2} odom {oe:.3?} at {:.2?} fused {:.3?}",
                fl.status,
                fl.inliers,
                gt.translation.x,
                gt.translation.y,
                p.translation.x,
                p.translation.y,
                p.translation.z,
                fl.odom.map(|o| (o.translation.x, o.translation.y)),
                fe
            );
        }
    }
    println!(
        "APE slam {:.4} fused {:.4} kf {:.4}; {:?}; visual acc {} rej {}",
        ape_slam, ape_fused, ape_kf, r.stats, r.visual_accepted, r.visual_rejected
    );
    for l in &r.links {
        println!("{l:?}");
    }
}

trait Near<V> {
    fn range_near(&self, t: i64) -> Option<&V>;
}
impl<V> Near<V> for std::collections::HashMap<i64, V> {
    fn range_near(&self, t: i64) -> Option<&V> {
        self.iter()
            .min_by_key(|(k, _)| (*k - t).abs())
            .filter(|(k, _)| (*k - t).abs() < 50_000_000)
            .map(|(_, v)| v)
    }
}
