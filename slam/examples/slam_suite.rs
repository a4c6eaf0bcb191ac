//! The generalization suite: seeded random paths (viwo-sim's `random_path`: waypoints,
//! arcs, turns in place, stops, some starting in motion) in a world, rendered on the fly,
//! each run through the SLAM ⇄ filter closed loop in every mode. Prints a row per path and
//! mode, the distribution per mode and how often `viwo` does worse than `vo+wheel`.
//!
//! `cargo run --release -p viwo-slam --example slam_suite -- [--world loop-room]
//! [--paths 20] [--seconds 30] [--modes viwo,vo+wheel,vo] [--step 1] [--first-seed 1]
//! [--seeds 3,7] [--config SLAM.toml] [--verbose]`
//!
//! `--config` takes the keys of the daemon's `[slam]` section (a file with a `[slam]`
//! table works too), to measure a setting over the whole suite.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::sync::Arc;

use viwo_fusion::{FusionConfig, Mode};
use viwo_sim::motion::Motion;
use viwo_sim::world::WorldName;
use viwo_slam::SlamConfig;

fn main() {
    let mut world = WorldName::LoopRoom;
    let mut paths = 20u64;
    let mut first = 1u64;
    let mut seeds: Option<Vec<u64>> = None;
    let mut seconds = 30.0;
    let mut step = 1usize;
    let mut modes = vec![Mode::Viwo, Mode::VoWheel, Mode::Vo];
    let mut verbose = false;
    let mut slam = SlamConfig::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--world" => world = val().parse().expect("a world name"),
            "--paths" => paths = val().parse().expect("a number of paths"),
            "--first-seed" => first = val().parse().expect("a seed"),
            "--seeds" => {
                seeds = Some(
                    val()
                        .split(',')
                        .map(|s| s.parse().expect("a seed"))
                        .collect(),
                )
            }
            "--seconds" => seconds = val().parse().expect("seconds"),
            "--step" => step = val().parse().expect("a frame step"),
            "--modes" => {
                modes = val()
                    .split(',')
                    .map(|m| m.parse().expect("vo, vo+wheel or viwo"))
                    .collect()
            }
            "--config" => slam = common::slam_config_file(&val()),
            // the spans of lost frames of every run, on stderr
            "--verbose" => verbose = true,
            o => panic!("unknown argument {o}"),
        }
    }
    let seeds = seeds.unwrap_or_else(|| (first..first + paths).collect());
    let fusion = FusionConfig::default();
    println!(
        "world {world}, {} paths of ≥ {seconds} s, frame step {step}",
        seeds.len()
    );
    println!(
        "| seed | start | length (m) | duration (s) | mode | frames | lost (%) | APE SLAM (m) | APE fused (m) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    // (seed, mode) → (APE SLAM, APE fused, % lost)
    let mut res: Vec<(u64, Mode, f64, f64, f64)> = Vec::new();
    for &seed in &seeds {
        let p = common::suite_path(world, seconds, seed);
        let motion: Arc<dyn Motion> = Arc::new(p.path.clone());
        if verbose {
            let mut t = 0.0;
            for (k, seg) in p.segments.iter().enumerate() {
                let upto = viwo_sim::ScriptedPath::new(&p.segments[..=k], p.start, false)
                    .map_or(t, |q| q.period_s());
                eprintln!("seed {seed} {t:5.1}–{upto:5.1} s: {seg:?}");
                t = upto;
            }
        }
        for &mode in &modes {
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
            println!(
                "| {} | {} | {:.1} | {:.1} | {} | {} | {:.1} | {:.4} | {:.4} |",
                seed,
                if p.starts_moving { "moving" } else { "rest" },
                p.length_m,
                motion.period_s(),
                mode.as_str(),
                row.frames,
                row.lost_pct(),
                row.ape_slam_m,
                row.ape_fused_m
            );
            if verbose {
                // Spans of frames not tracked, s from the start.
                let t0 = row.result.frames.first().map_or(0, |f| f.t_ns);
                let mut spans: Vec<(f64, f64)> = Vec::new();
                for f in &row.result.frames {
                    if f.status == viwo_slam::TrackingStatus::Tracking {
                        continue;
                    }
                    let t = (f.t_ns - t0) as f64 * 1e-9;
                    match spans.last_mut() {
                        Some(s) if t - s.1 < 0.2 => s.1 = t,
                        _ => spans.push((t, t)),
                    }
                }
                let txt: Vec<String> = spans
                    .iter()
                    .map(|(a, b)| format!("{a:.1}–{b:.1}"))
                    .collect();
                eprintln!("seed {seed} {}: lost at {}", mode.as_str(), txt.join(", "));
            }
            res.push((seed, mode, row.ape_slam_m, row.ape_fused_m, row.lost_pct()));
        }
    }
    println!();
    println!(
        "| mode | paths | APE SLAM median / p90 / worst (m) | APE fused median / p90 / worst (m) | lost % median / max | paths > 2 % lost |"
    );
    println!("|---|---|---|---|---|---|");
    for &mode in &modes {
        let of = |k: usize| -> Vec<f64> {
            res.iter()
                .filter(|r| r.1 == mode)
                .map(|r| [r.2, r.3, r.4][k])
                // A diverged run's NaN counts as the worst.
                .map(|v| if v.is_nan() { f64::INFINITY } else { v })
                .collect()
        };
        let (s, f, l) = (of(0), of(1), of(2));
        println!(
            "| {} | {} | {:.4} / {:.4} / {:.4} | {:.4} / {:.4} / {:.4} | {:.1} / {:.1} | {} |",
            mode.as_str(),
            s.len(),
            common::quantile(&s, 0.5),
            common::quantile(&s, 0.9),
            common::quantile(&s, 1.0),
            common::quantile(&f, 0.5),
            common::quantile(&f, 0.9),
            common::quantile(&f, 1.0),
            common::quantile(&l, 0.5),
            common::quantile(&l, 1.0),
            l.iter().filter(|&&v| v > 2.0).count()
        );
    }
    if modes.contains(&Mode::Viwo) && modes.contains(&Mode::VoWheel) {
        let ape = |seed: u64, mode: Mode| {
            res.iter()
                .find(|r| r.0 == seed && r.1 == mode)
                .map_or(f64::NAN, |r| r.2)
        };
        let worse: Vec<u64> = seeds
            .iter()
            .copied()
            // NaN (a diverged run) counts as worse.
            .filter(|&s| {
                ape(s, Mode::Viwo).partial_cmp(&ape(s, Mode::VoWheel))
                    != Some(std::cmp::Ordering::Less)
                    && ape(s, Mode::Viwo) != ape(s, Mode::VoWheel)
            })
            .collect();
        println!();
        println!(
            "viwo worse than vo+wheel (APE SLAM) on {} of {} paths: {:?}",
            worse.len(),
            seeds.len(),
            worse
        );
    }
}
