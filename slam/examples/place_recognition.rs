//! Place recognition by the words alone: how well a vocabulary finds a real revisit,
//! without the SLAM's Bayes filter, geometric verification or gates in the way.
//!
//! `cargo run --release -p viwo-slam --example place_recognition -- DIR [--camera tum-fr1]
//! [--step 5] [--exclude-s 3] [VOCABULARY.bin ...]` (no file: the shipped vocabulary)
//!
//! Every `step`-th frame of a TUM RGB-D folder with a ground-truth pose is a query. Its
//! candidates are the frames at least `exclude-s` older (the recent past is the short-term
//! memory's). A query is a *revisit* when a candidate's camera centre is within 0.3 m and
//! its optical axis within 20° in the ground truth (the rule of `tum_loops`); its best
//! candidate by tf-idf L1 score (the inverted index the SLAM queries) is *correct* within
//! 0.5 m / 35°. Printed per vocabulary: recall@1 (revisits whose best candidate is
//! correct), and over a threshold on the best score, recall at 100 % precision and the
//! average precision (precision: correct among the queries above the threshold; recall:
//! correct revisits among all revisits).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;
use std::path::PathBuf;

use nalgebra::Vector3;
use viwo_slam::dataset::{CameraPreset, Dataset};
use viwo_slam::features::{Extractor, FeatureConfig};
use viwo_slam::loop_closure::{InvertedIndex, bow_vector};
use viwo_slam::offline::FrameSource;
use viwo_slam::vocabulary::Vocabulary;

fn main() {
    let mut args = std::env::args().skip(1);
    let mut dir: Option<PathBuf> = None;
    let mut camera: CameraPreset = "tum-fr1".parse().unwrap();
    let (mut step, mut exclude_s) = (5usize, 3.0f64);
    let mut vocabularies = Vec::new();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--camera" => camera = args.next().expect("--camera PRESET").parse().unwrap(),
            "--step" => step = args.next().expect("--step N").parse().unwrap(),
            "--exclude-s" => exclude_s = args.next().expect("--exclude-s S").parse().unwrap(),
            f if dir.is_none() => dir = Some(PathBuf::from(f)),
            f => vocabularies.push(PathBuf::from(f)),
        }
    }
    let dir = dir.expect("a TUM RGB-D folder");
    let mut ds = Dataset::open_tum(&dir, &camera).unwrap();
    let gt = viwo_eval::io::read_tum(&dir.join("groundtruth.txt")).unwrap();
    let k = ds.intrinsics();
    let mut ex = Extractor::new(
        FeatureConfig::default(),
        k.width as usize,
        k.height as usize,
    );
    // (time s, centre, optical axis, descriptors) of every step-th frame with a pose.
    let mut frames = Vec::new();
    let (mut rgb, mut depth, mut kps, mut descs) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in (0..ds.len()).step_by(step.max(1)) {
        let t = ds.read(i, &mut rgb, &mut depth).unwrap() as f64 * 1e-9;
        let Some(g) = gt
            .stamps
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1 - t).abs().total_cmp(&(b.1 - t).abs()))
            .filter(|(_, s)| (*s - t).abs() <= 0.02)
            .map(|(g, _)| g)
        else {
            continue;
        };
        ex.extract(&rgb, &mut kps, &mut descs);
        let p = &gt.poses[g];
        frames.push((
            t,
            p.translation.vector,
            p.rotation * Vector3::z(),
            descs.clone(),
        ));
    }
    let near = |a: usize, b: usize, m: f64, deg: f64| {
        let (_, ca, za, _) = &frames[a];
        let (_, cb, zb, _) = &frames[b];
        (ca - cb).norm() <= m && za.angle(zb).to_degrees() <= deg
    };
    let frames = &frames;
    let revisits: Vec<bool> = (0..frames.len())
        .map(|q| {
            (0..q)
                .filter(|&c| frames[c].0 <= frames[q].0 - exclude_s)
                .any(|c| near(q, c, 0.3, 20.0))
        })
        .collect();
    let n_rev = revisits.iter().filter(|&&r| r).count();
    println!(
        "{}: {} queries (every {step}th frame), {n_rev} revisits (a frame ≥ {exclude_s} s older \
         within 0.3 m / 20°)",
        dir.display(),
        frames.len()
    );
    println!("| vocabulary | words | recall@1 | recall at 100 % precision | average precision |");
    println!("|---|---|---|---|---|");
    let mut names: Vec<Option<PathBuf>> = vec![None];
    names.extend(vocabularies.into_iter().map(Some));
    for name in names {
        let voc = match &name {
            None => Vocabulary::shipped().unwrap(),
            Some(p) => Vocabulary::load(p).unwrap(),
        };
        let bows: Vec<_> = frames.iter().map(|f| bow_vector(&voc, &f.3)).collect();
        let mut index = InvertedIndex::default();
        let mut scores = HashMap::new();
        // (best score, correct, is a revisit) per query with a candidate.
        let mut best = Vec::new();
        let mut inserted = 0;
        for q in 0..frames.len() {
            while inserted < q && frames[inserted].0 <= frames[q].0 - exclude_s {
                index.insert(inserted as u64, bows[inserted].clone());
                inserted += 1;
            }
            if inserted == 0 {
                continue;
            }
            scores.clear();
            index.query(&bows[q], &mut scores);
            if let Some((&c, &s)) = scores.iter().max_by(|a, b| a.1.total_cmp(b.1)) {
                best.push((s, near(q, c as usize, 0.5, 35.0), revisits[q]));
            } else if revisits[q] {
                best.push((0.0, false, true));
            }
        }
        let r1 = best.iter().filter(|b| b.1 && b.2).count();
        best.sort_by(|a, b| b.0.total_cmp(&a.0));
        let (mut tp, mut fp, mut ap, mut r_at_p1, mut clean) = (0usize, 0usize, 0.0, 0usize, true);
        for &(_, correct, revisit) in &best {
            if correct {
                tp += 1;
                if revisit {
                    ap += tp as f64 / (tp + fp) as f64;
                }
            } else {
                fp += 1;
                clean = false;
            }
            if clean {
                r_at_p1 = best.iter().take(tp + fp).filter(|b| b.1 && b.2).count();
            }
        }
        let pct = |a: usize| 100.0 * a as f64 / n_rev.max(1) as f64;
        println!(
            "| {} | {} | {:.0} % ({r1} of {n_rev}) | {:.0} % | {:.2} |",
            name.as_ref()
                .map_or("shipped (rendered)".into(), |p| p.display().to_string()),
            voc.words(),
            pct(r1),
            pct(r_at_p1),
            ap / n_rev.max(1) as f64
        );
    }
}
