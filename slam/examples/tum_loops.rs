//! Loop closure on real revisits: the camera-only SLAM over a TUM RGB-D sequence, and
//! its loop and proximity links judged against the ground truth.
//!
//! `cargo run --release -p viwo-slam --example tum_loops -- DIR [--camera tum-fr1]
//! [--config SLAM.toml]`
//!
//! A *revisit* is a keyframe that sees what an older keyframe outside the short-term
//! memory saw: camera centres within 0.3 m and optical axes within 20° in the ground
//! truth (fr1_rpy turns in place over a desk, so its revisits are views, not places). A
//! link is *correct* when its two keyframes are a revisit pair by that rule with the
//! looser bounds 0.5 m / 35° (a loop verified on a partial overlap is still right).
//! Precision: correct accepted links over accepted links; recall: revisit keyframes
//! that got a correct accepted link over revisit keyframes.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use nalgebra::Vector3;
use viwo_slam::dataset::{CameraPreset, Dataset};
use viwo_slam::offline::{self, FrameSource, OfflineOptions, SensorStreams};
use viwo_slam::{Slam, SlamConfig};

fn main() {
    let mut args = std::env::args().skip(1);
    let mut dir: Option<PathBuf> = None;
    let mut camera: CameraPreset = "tum-fr1".parse().unwrap();
    let mut cfg = SlamConfig::default();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--camera" => camera = args.next().expect("--camera PRESET").parse().unwrap(),
            "--config" => {
                let text = std::fs::read_to_string(args.next().expect("--config FILE")).unwrap();
                cfg = toml::from_str(&text).expect("a [slam] table's keys");
            }
            d => dir = Some(PathBuf::from(d)),
        }
    }
    let dir = dir.expect("a TUM RGB-D folder");
    let mut ds = Dataset::open_tum(&dir, &camera).unwrap();
    let gt = viwo_eval::io::read_tum(&dir.join("groundtruth.txt")).unwrap();
    let stm = cfg.memory.stm_size as u64;
    let mut slam = Slam::new(cfg, ds.intrinsics(), ds.t_base_cam(), None).unwrap();
    let r = offline::run(
        &mut ds,
        &SensorStreams::default(),
        &mut slam,
        &viwo_fusion::FusionConfig::default(),
        viwo_fusion::Mode::Vo,
        &OfflineOptions {
            frame_step: 1,
            max_frames: None,
        },
        &mut |_, _| std::ops::ControlFlow::Continue(()),
    )
    .unwrap();
    // Ground-truth camera centre and optical axis of a keyframe.
    let view = |id: u64| -> Option<(Vector3<f64>, Vector3<f64>)> {
        let t = slam.node_time(id)? as f64 * 1e-9;
        let i = gt
            .stamps
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1 - t).abs().total_cmp(&(b.1 - t).abs()))?
            .0;
        if (gt.stamps[i] - t).abs() > 0.02 {
            return None;
        }
        let p = &gt.poses[i];
        Some((p.translation.vector, p.rotation * Vector3::z()))
    };
    let overlap = |a: u64, b: u64, m: f64, deg: f64| match (view(a), view(b)) {
        (Some((ca, za)), Some((cb, zb))) => {
            (ca - cb).norm() <= m && za.angle(&zb).to_degrees() <= deg
        }
        _ => false,
    };
    let ids: Vec<u64> = (1..=r.stats.keyframes)
        .filter(|&id| view(id).is_some())
        .collect();
    let revisits: Vec<u64> = ids
        .iter()
        .copied()
        .filter(|&b| ids.iter().any(|&a| a + stm < b && overlap(a, b, 0.3, 20.0)))
        .collect();
    println!(
        "{}: {} frames, {} keyframes, {} revisit keyframes (an older keyframe outside the \
         {stm}-keyframe STM within 0.3 m / 20° in the ground truth)",
        dir.display(),
        r.stats.frames,
        ids.len(),
        revisits.len()
    );
    println!("| links | verified | accepted | correct accepted | precision | recall |");
    println!("|---|---|---|---|---|---|");
    for kind in ["loop", "proximity"] {
        let links: Vec<_> = r.links.iter().filter(|l| l.kind == kind).collect();
        let accepted: Vec<_> = links.iter().filter(|l| l.accepted).collect();
        let correct: Vec<_> = accepted
            .iter()
            .filter(|l| overlap(l.from, l.to, 0.5, 35.0))
            .collect();
        let found = revisits
            .iter()
            .filter(|&&b| correct.iter().any(|l| l.to == b || l.from == b))
            .count();
        let pct = |a: usize, b: usize| {
            if b == 0 {
                "–".to_string()
            } else {
                format!("{:.0} %", 100.0 * a as f64 / b as f64)
            }
        };
        println!(
            "| {kind} | {} | {} | {} | {} | {} |",
            links.len(),
            accepted.len(),
            correct.len(),
            pct(correct.len(), accepted.len()),
            pct(found, revisits.len())
        );
    }
    println!(
        "loop hypotheses over the threshold: {}, verified {}, accepted {}",
        r.stats.loop_hypotheses, r.stats.loops_verified, r.stats.loops_accepted
    );
}
