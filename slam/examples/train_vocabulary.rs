//! Trains the shipped bag-of-words vocabulary on synthetic frames: every 20th frame of
//! the simulator's default loop in the `room` world and of the corridor run (not the
//! loop-room or twin-rooms runs the tests evaluate loop closure on), FAST + BRIEF as the
//! SLAM extracts them, 12 branches × 3 levels.
//!
//! `cargo run --release -p viwo-slam --example train_vocabulary [-- OUT.bin] [--tum DIR]...`
//! (default: `slam/vocab/orb256_k12_l3.bin`). `--tum DIR` adds every frame of a TUM RGB-D
//! folder (real images; repeatable) to the rendered ones (`--no-rendered`: real ones
//! only): a vocabulary for real cameras,
//! loaded with `[slam.loop_closure] vocabulary = "FILE"`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::sync::Arc;

use viwo_sim::motion::Motion;
use viwo_sim::runs::ScriptedRun;
use viwo_slam::dataset::{CameraPreset, Dataset};
use viwo_slam::features::{Descriptor, Extractor, FeatureConfig};
use viwo_slam::offline::FrameSource;
use viwo_slam::vocabulary::Vocabulary;

fn main() {
    let mut out = concat!(env!("CARGO_MANIFEST_DIR"), "/vocab/orb256_k12_l3.bin").to_string();
    let mut tum = Vec::new();
    let mut rendered = true;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--tum" => tum.push(std::path::PathBuf::from(args.next().expect("--tum DIR"))),
            "--no-rendered" => rendered = false,
            o => out = o.to_string(),
        }
    }
    let mut docs = Vec::new();
    for dir in &tum {
        let mut ds = Dataset::open_tum(dir, &"tum-fr1".parse::<CameraPreset>().unwrap()).unwrap();
        add_docs(&mut ds, 1, &mut docs);
        eprintln!("{}: {} frames", dir.display(), ds.len());
    }
    let runs = if rendered {
        vec![ScriptedRun::DefaultLoop, ScriptedRun::Corridor]
    } else {
        Vec::new()
    };
    for run in runs {
        let motion: Arc<dyn Motion> = Arc::new(run.path());
        let mut frames = common::SimFrames::new(run.world(), motion.clone(), motion.period_s(), 99);
        add_docs(&mut frames, 20, &mut docs);
        eprintln!("{run}: {} frames", docs.len());
    }
    let n: usize = docs.iter().map(Vec::len).sum();
    let voc = Vocabulary::train(&docs, 12, 3, 5);
    let bytes = voc.to_bytes();
    std::fs::write(&out, &bytes).unwrap();
    println!(
        "{} images, {n} descriptors -> {} words, {} bytes written to {out}",
        docs.len(),
        voc.words(),
        bytes.len()
    );
}

/// The descriptors of every `step`-th frame of `src`, one document per frame, extracted
/// as the SLAM extracts them.
fn add_docs(src: &mut dyn FrameSource, step: usize, docs: &mut Vec<Vec<Descriptor>>) {
    let k = src.intrinsics();
    let mut ex = Extractor::new(
        FeatureConfig::default(),
        k.width as usize,
        k.height as usize,
    );
    let (mut rgb, mut depth) = (Vec::new(), Vec::new());
    let (mut kps, mut descs) = (Vec::new(), Vec::new());
    for i in (0..src.len()).step_by(step) {
        src.read(i, &mut rgb, &mut depth).unwrap();
        ex.extract(&rgb, &mut kps, &mut descs);
        docs.push(descs.clone());
    }
}
