//! Appearance-based loop closure detection in RTAB-Map's way (Labbé and Michaud, 2013):
//! TF-IDF bag-of-words similarity through an inverted index over the working memory,
//! and a discrete Bayes filter over the loop hypotheses ("no loop" + every node in WM
//! outside the short-term memory). Geometric verification is the caller's.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::features::Descriptor;
use crate::vocabulary::Vocabulary;

/// Loop closure settings (`[slam.loop_closure]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// Detect loop closures at all (default true).
    pub enabled: bool,
    /// Posterior above which the best hypothesis is verified (RTAB-Map's
    /// `Rtabmap/LoopThr`, default 0.11).
    pub threshold: f64,
    /// Probability of staying in "no loop" between two keyframes (default 0.9).
    pub p_no_loop_stay: f64,
    /// Inliers a geometric verification needs (default 30).
    pub min_inliers: usize,
    /// Also look for proximity links by space (default true).
    pub proximity: bool,
    /// Nodes within this distance of the current pose are tried for proximity links, m
    /// (default 1.0).
    pub proximity_radius_m: f64,
    /// … and within this heading difference, deg (default 35).
    pub proximity_angle_deg: f64,
    /// Proximity candidates tried per keyframe (default 2).
    pub proximity_max_candidates: usize,
    /// A verified link is added only if it agrees with the graph within this many σ of
    /// the accumulated odometry uncertainty between its two nodes, plus `gate_floor_m`
    /// (default 5; 0 disables the prior check).
    pub gate_sigma: f64,
    /// Floor of that gate, m (default 0.3).
    pub gate_floor_m: f64,
    /// A candidate whose similarity stands this many σ above the mean of all
    /// candidates' is verified even while the filter's posterior is still below
    /// `threshold` (default 3; 0 = only the filter). Keyframes are made by distance, so
    /// a revisit may span only two or three of them — too few for the filter to
    /// accumulate, which RTAB-Map avoids by making a node every second. Geometric
    /// verification, the prior gate and the optimizer check still decide.
    pub standout_sigma: f64,
    /// A vocabulary file (`examples/train_vocabulary.rs` writes one) instead of the
    /// shipped one (default none; RTAB-Map's `Kp/DictionaryPath`). A saved map's words
    /// belong to the vocabulary it was made with.
    pub vocabulary: Option<std::path::PathBuf>,
    /// On a revisit (tracked on older keyframes, with the filter's odometry), a frame
    /// that makes no keyframe is still checked for loops this often, s: it becomes a
    /// keyframe for the check and graph reduction merges it into the keyframe it was
    /// tracked on, so the map does not grow (RTAB-Map makes a node every second; its
    /// rehearsal merges the redundant ones). 0 = loops only at new keyframes (default 5).
    pub revisit_interval_s: f64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            enabled: true,
            threshold: 0.11,
            p_no_loop_stay: 0.9,
            min_inliers: 30,
            proximity: true,
            proximity_radius_m: 1.0,
            proximity_angle_deg: 35.0,
            proximity_max_candidates: 2,
            gate_sigma: 5.0,
            gate_floor_m: 0.3,
            standout_sigma: 3.0,
            vocabulary: None,
            revisit_interval_s: 5.0,
        }
    }
}

/// The candidate whose score stands at least `sigmas` σ above the mean of the
/// candidates' scores (absent = 0), with that distance in σ.
pub fn standout(candidates: &[u64], scores: &HashMap<u64, f64>, sigmas: f64) -> Option<(u64, f64)> {
    if sigmas <= 0.0 || candidates.len() < 5 {
        return None;
    }
    let s: Vec<f64> = candidates
        .iter()
        .map(|c| scores.get(c).copied().unwrap_or(0.0))
        .collect();
    let n = s.len() as f64;
    let mu = s.iter().sum::<f64>() / n;
    let sd = (s.iter().map(|x| (x - mu) * (x - mu)).sum::<f64>() / n).sqrt();
    if sd <= 1e-9 {
        return None;
    }
    let (i, best) = s.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    let z = (best - mu) / sd;
    (z >= sigmas).then_some((candidates[i], z))
}

/// A bag-of-words vector: (word, weight), sorted by word, L1-normalised TF-IDF.
pub type BowVector = Vec<(u32, f32)>;

/// The BoW vector of a set of descriptors.
pub fn bow_vector(voc: &Vocabulary, descs: &[Descriptor]) -> BowVector {
    let mut words: Vec<u32> = descs.iter().map(|d| voc.word(d)).collect();
    words.sort_unstable();
    let mut v: BowVector = Vec::new();
    for w in words {
        match v.last_mut() {
            Some((lw, c)) if *lw == w => *c += 1.0,
            _ => v.push((w, 1.0)),
        }
    }
    for (w, c) in v.iter_mut() {
        *c *= voc.idf(*w);
    }
    let s: f32 = v.iter().map(|(_, c)| c.abs()).sum();
    if s > 0.0 {
        for (_, c) in v.iter_mut() {
            *c /= s;
        }
    }
    v.retain(|(_, c)| *c > 0.0);
    v
}

/// The inverted index over the nodes in working memory.
#[derive(Debug, Clone, Default)]
pub struct InvertedIndex {
    postings: HashMap<u32, Vec<(u64, f32)>>,
    docs: HashMap<u64, BowVector>,
}

impl InvertedIndex {
    /// Adds (or replaces) a node.
    pub fn insert(&mut self, node: u64, v: BowVector) {
        self.remove(node);
        for &(w, c) in &v {
            self.postings.entry(w).or_default().push((node, c));
        }
        self.docs.insert(node, v);
    }

    /// Removes a node (moved to long-term memory).
    pub fn remove(&mut self, node: u64) {
        if let Some(v) = self.docs.remove(&node) {
            for (w, _) in v {
                if let Some(p) = self.postings.get_mut(&w) {
                    p.retain(|(n, _)| *n != node);
                }
            }
        }
    }

    /// Nodes indexed.
    pub fn len(&self) -> usize {
        self.docs.len()
    }

    /// Whether the index is empty.
    pub fn is_empty(&self) -> bool {
        self.docs.is_empty()
    }

    /// Whether a node is indexed.
    pub fn contains(&self, node: u64) -> bool {
        self.docs.contains_key(&node)
    }

    /// L1 similarity `1 − ½‖q − d‖₁` (DBoW2) of `q` with every indexed node sharing a
    /// word, accumulated into `out` (node → score).
    pub fn query(&self, q: &BowVector, out: &mut HashMap<u64, f64>) {
        out.clear();
        for &(w, qc) in q {
            if let Some(p) = self.postings.get(&w) {
                for &(n, dc) in p {
                    let s = f64::from(qc.abs() + dc.abs() - (qc - dc).abs());
                    *out.entry(n).or_insert(0.0) += 0.5 * s;
                }
            }
        }
    }
}

/// The discrete Bayes filter over loop hypotheses.
#[derive(Debug, Clone, Default)]
pub struct BayesFilter {
    /// Posterior of each node hypothesis.
    post: HashMap<u64, f64>,
    /// Posterior of "no loop".
    no_loop: f64,
}

/// The filter's decision for one keyframe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hypothesis {
    /// The most likely node.
    pub node: u64,
    /// Its posterior (summed over its neighbours, as RTAB-Map does).
    pub posterior: f64,
    /// Its raw similarity.
    pub score: f64,
}

impl BayesFilter {
    /// A filter that starts in "no loop".
    pub fn new() -> BayesFilter {
        BayesFilter {
            post: HashMap::new(),
            no_loop: 1.0,
        }
    }

    /// Posterior of "no loop".
    pub fn no_loop(&self) -> f64 {
        self.no_loop
    }

    /// One filter step over the candidate nodes `candidates` (ids in chronological
    /// order) with their similarity `scores` (absent = 0). `neighbour(a, b)` gives the
    /// graph distance in links (≤ 2 used) between two candidates.
    pub fn update(
        &mut self,
        cfg: &LoopConfig,
        candidates: &[u64],
        scores: &HashMap<u64, f64>,
    ) -> Option<Hypothesis> {
        let n = candidates.len();
        if n == 0 {
            self.post.clear();
            self.no_loop = 1.0;
            return None;
        }
        // Prediction. Candidate ids are chronological, so index distance stands in for
        // the distance along the graph's neighbour links.
        let stay = cfg.p_no_loop_stay.clamp(0.0, 1.0);
        let index: HashMap<u64, usize> = candidates
            .iter()
            .enumerate()
            .map(|(i, &c)| (c, i))
            .collect();
        let mut pred = vec![(1.0 - stay) * self.no_loop / n as f64; n];
        let kernel = [0.1, 0.24, 0.32, 0.24, 0.1];
        let mut in_loops = 0.0;
        for (node, &p) in &self.post {
            let Some(&i) = index.get(node) else {
                // A node that left the candidates gives its belief back to "no loop".
                continue;
            };
            in_loops += p;
            for (k, w) in kernel.iter().enumerate() {
                let j = i as i64 + k as i64 - 2;
                if j >= 0 && (j as usize) < n {
                    pred[j as usize] += 0.9 * p * w;
                }
            }
        }
        let pred_no =
            stay * self.no_loop + 0.1 * in_loops + (1.0 - self.no_loop - in_loops).max(0.0);
        // Likelihood (RTAB-Map): (s − μ)/σ + 1 above μ + σ, else 1; "no loop": μ/σ + 1.
        let s: Vec<f64> = candidates
            .iter()
            .map(|c| scores.get(c).copied().unwrap_or(0.0))
            .collect();
        let mu = s.iter().sum::<f64>() / n as f64;
        let var = s.iter().map(|x| (x - mu) * (x - mu)).sum::<f64>() / n as f64;
        let sd = var.sqrt();
        let mut post = vec![0.0; n];
        let mut total = 0.0;
        for i in 0..n {
            let l = if sd > 1e-9 && s[i] > mu + sd {
                (s[i] - mu) / sd + 1.0
            } else {
                1.0
            };
            post[i] = pred[i] * l;
            total += post[i];
        }
        let l_no = if sd > 1e-9 { mu / sd + 1.0 } else { 1.0 };
        let mut no = pred_no * l_no;
        total += no;
        if !(total.is_finite() && total > 0.0) {
            self.post.clear();
            self.no_loop = 1.0;
            return None;
        }
        no /= total;
        self.post.clear();
        for i in 0..n {
            let p = post[i] / total;
            if p > 1e-12 {
                self.post.insert(candidates[i], p);
            }
        }
        self.no_loop = no;
        // The hypothesis with the highest posterior summed with its neighbours.
        let mut best: Option<Hypothesis> = None;
        for i in 0..n {
            let sum = post[i.saturating_sub(1)..(i + 2).min(n)]
                .iter()
                .sum::<f64>()
                / total;
            if best.is_none_or(|b| sum > b.posterior || (sum == b.posterior && s[i] > b.score)) {
                best = Some(Hypothesis {
                    node: candidates[i],
                    posterior: sum,
                    score: s[i],
                });
            }
        }
        best
    }

    /// Forgets the belief in `node` (after a rejected verification the hypothesis should
    /// not keep winning).
    pub fn reset_to_no_loop(&mut self) {
        let p: f64 = self.post.values().sum();
        self.post.clear();
        self.no_loop = (self.no_loop + p).min(1.0);
    }
}
