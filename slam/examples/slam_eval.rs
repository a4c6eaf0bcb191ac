//! The evaluation table of the SLAM ⇄ VIWO closed loop: the three synthetic runs
//! (S-path, closed loop room, corridor) × the three modes (VIWO, VO+wheel = the paper's
//! RTAB-Map baseline, VO only), APE RMSE (SE(3)-aligned, evo's `ape -a`) against the
//! ground truth, rendered on the fly from viwo-sim.
//!
//! `cargo run --release -p viwo-slam --example slam_eval [-- RUN... [--mode MODE]
//! [--seconds S] [--step N] [--seeds A-B] [--no-dense] [--config SLAM.toml]]`
//!
//! `--seeds A-B` renders and simulates each run with every seed from A to B (sensor
//! noise, rendering noise) and adds the median and worst rows: one seed of a run is one
//! sample of a chaotic system. `--no-dense` switches `[slam.dense]` off.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../tests/common/mod.rs"]
mod common;

use viwo_fusion::Mode;
use viwo_sim::runs::ScriptedRun;
use viwo_slam::SlamConfig;

fn main() {
    let mut runs = Vec::new();
    let mut modes = vec![Mode::Viwo, Mode::VoWheel, Mode::Vo];
    let mut seconds = None;
    let mut step = 1;
    let mut seeds = 1..=1u64;
    let mut fusion = viwo_fusion::FusionConfig::default();
    let mut slam = SlamConfig::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--mode" => {
                let m: Mode = args
                    .next()
                    .expect("--mode MODE")
                    .parse()
                    .expect("vo, vo+wheel or viwo");
                modes = vec![m];
            }
            "--seconds" => {
                seconds = Some(args.next().expect("--seconds S").parse().expect("seconds"))
            }
            "--step" => step = args.next().expect("--step N").parse().expect("frame step"),
            // the filter's 2D mode ([fusion.planar]) for every mode of the table
            "--planar" => fusion.planar.enabled = true,
            "--no-dense" => slam.dense.enabled = false,
            // the keys of the daemon's [slam] section (or a file with a [slam] table)
            "--config" => {
                slam = common::slam_config_file(&args.next().expect("--config SLAM.toml"))
            }
            "--seeds" => {
                let v = args.next().expect("--seeds A-B");
                let (a, b) = v.split_once('-').unwrap_or((&v, &v));
                seeds = a.parse().expect("a seed")..=b.parse().expect("a seed");
            }
            // the SLAM's [slam.tracking] covariance_scale (how much the filter trusts it)
            "--cov-scale" => {
                slam.tracking.covariance_scale = args
                    .next()
                    .expect("--cov-scale X")
                    .parse()
                    .expect("a number")
            }
            r => runs.push(r.parse::<ScriptedRun>().expect("a run name")),
        }
    }
    if runs.is_empty() {
        runs = vec![
            ScriptedRun::SPath,
            ScriptedRun::LoopRoom,
            ScriptedRun::Corridor,
        ];
    }
    println!(
        "| run | mode | seed | frames | tracked | keyframes | loops acc/verif | APE SLAM (m) | APE fused (m) | APE keyframes (m) | visual upd acc/rej | SLAM ms/frame |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let several = seeds.end() > seeds.start();
    for run in runs {
        for &mode in &modes {
            let mut apes = Vec::new();
            for seed in seeds.clone() {
                let row = common::evaluate_with(run, mode, seconds, step, &slam, &fusion, seed);
                let r = &row.result;
                let ms = r.frame_ms.iter().sum::<f64>() / r.frame_ms.len().max(1) as f64;
                println!(
                    "| {} | {} | {seed} | {} | {:.1} % | {} | {}/{} | {:.4} | {:.4} | {:.4} | {}/{} | {:.1} |",
                    run,
                    mode.as_str(),
                    row.frames,
                    100.0 * r.stats.tracked as f64 / r.stats.frames.max(1) as f64,
                    r.stats.keyframes,
                    r.stats.loops_accepted,
                    r.stats.loops_verified,
                    row.ape_slam_m,
                    row.ape_fused_m,
                    row.ape_keyframes_m,
                    r.visual_accepted,
                    r.visual_rejected,
                    ms
                );
                apes.push(row.ape_slam_m);
            }
            if several {
                println!(
                    "| {run} | {} | median / worst of {} | | | | | {:.4} / {:.4} | | | | |",
                    mode.as_str(),
                    apes.len(),
                    common::quantile(&apes, 0.5),
                    apes.iter().copied().fold(0.0, f64::max)
                );
            }
        }
    }
}
