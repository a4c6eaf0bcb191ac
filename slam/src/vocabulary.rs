//! A bag-of-binary-words vocabulary: a hierarchical k-majority tree (Gálvez-López and
//! Tardós's DBoW2 scheme) with an IDF weight per word, trained offline on synthetic frames
//! (`cargo run --release -p viwo-slam --example train_vocabulary`) and shipped in
//! `vocab/` (12 branches, 3 levels: ≤ 1728 words, ≈ 80 KB).

use crate::error::SlamError;
use crate::features::{Descriptor, hamming};
use crate::frontend::Lcg;

#[derive(Debug, Clone, Copy, PartialEq)]
struct VNode {
    desc: Descriptor,
    first_child: u32,
    n_children: u32,
    /// Word id of a leaf (u32::MAX for inner nodes).
    word: u32,
}

/// The vocabulary tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Vocabulary {
    k: u32,
    levels: u32,
    nodes: Vec<VNode>,
    idf: Vec<f32>,
}

/// The vocabulary shipped with the crate.
const SHIPPED: &[u8] = include_bytes!("../vocab/orb256_k12_l3.bin");
const MAGIC: &[u8; 8] = b"VIWOVOC1";

impl Vocabulary {
    /// The vocabulary trained on the simulator's frames, shipped with the crate.
    pub fn shipped() -> Result<Vocabulary, SlamError> {
        Vocabulary::from_bytes(SHIPPED)
    }

    /// A vocabulary file written by [`Vocabulary::to_bytes`]; errors name the file.
    pub fn load(path: &std::path::Path) -> Result<Vocabulary, SlamError> {
        let b = std::fs::read(path).map_err(|source| SlamError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Vocabulary::from_bytes(&b)
            .map_err(|e| SlamError::Vocabulary(format!("{}: {e}", path.display())))
    }

    /// Number of words.
    pub fn words(&self) -> usize {
        self.idf.len()
    }

    /// The IDF weight of a word.
    pub fn idf(&self, word: u32) -> f32 {
        self.idf.get(word as usize).copied().unwrap_or(0.0)
    }

    /// The word of a descriptor (greedy descent of the tree).
    pub fn word(&self, d: &Descriptor) -> u32 {
        let mut n = 0usize;
        loop {
            let node = &self.nodes[n];
            if node.n_children == 0 {
                return node.word;
            }
            let s = node.first_child as usize;
            let e = s + node.n_children as usize;
            let mut best = (u32::MAX, s);
            for c in s..e {
                let h = hamming(d, &self.nodes[c].desc);
                if h < best.0 {
                    best = (h, c);
                }
            }
            n = best.1;
        }
    }

    /// Trains a vocabulary of `k` branches and `levels` levels on `docs` (descriptors per
    /// image); the IDF of a word is ln(N / nᵢ) over the training images.
    pub fn train(docs: &[Vec<Descriptor>], k: u32, levels: u32, seed: u64) -> Vocabulary {
        let all: Vec<Descriptor> = docs.iter().flatten().copied().collect();
        let mut nodes = vec![VNode {
            desc: [0; 4],
            first_child: 0,
            n_children: 0,
            word: u32::MAX,
        }];
        let mut rng = Lcg::new(seed);
        // Breadth-first: (node, its descriptors, level).
        let mut queue: std::collections::VecDeque<(usize, Vec<Descriptor>, u32)> =
            std::collections::VecDeque::new();
        queue.push_back((0, all, 0));
        while let Some((n, data, level)) = queue.pop_front() {
            if level >= levels || data.len() <= k as usize {
                continue;
            }
            let clusters = kmajority(&data, k as usize, &mut rng);
            let first = nodes.len();
            nodes[n].first_child = first as u32;
            nodes[n].n_children = clusters.len() as u32;
            for (c, members) in clusters {
                nodes.push(VNode {
                    desc: c,
                    first_child: 0,
                    n_children: 0,
                    word: u32::MAX,
                });
                queue.push_back((nodes.len() - 1, members, level + 1));
            }
        }
        let mut n_words = 0u32;
        for node in nodes.iter_mut().skip(1) {
            if node.n_children == 0 {
                node.word = n_words;
                n_words += 1;
            }
        }
        let mut v = Vocabulary {
            k,
            levels,
            nodes,
            idf: vec![0.0; n_words as usize],
        };
        let mut df = vec![0u32; n_words as usize];
        for d in docs {
            let mut ws: Vec<u32> = d.iter().map(|x| v.word(x)).collect();
            ws.sort_unstable();
            ws.dedup();
            for w in ws {
                df[w as usize] += 1;
            }
        }
        let n = docs.len().max(1) as f32;
        for (i, c) in df.iter().enumerate() {
            v.idf[i] = (n / (*c).max(1) as f32).ln().max(0.0);
        }
        v
    }

    /// The binary file format (little endian): magic, k, levels, node count, word count,
    /// per node (descriptor, first child, child count, word), per word the IDF.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(32 + self.nodes.len() * 44 + self.idf.len() * 4);
        out.extend_from_slice(MAGIC);
        for v in [
            self.k,
            self.levels,
            self.nodes.len() as u32,
            self.idf.len() as u32,
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for n in &self.nodes {
            for w in n.desc {
                out.extend_from_slice(&w.to_le_bytes());
            }
            for v in [n.first_child, n.n_children, n.word] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        for f in &self.idf {
            out.extend_from_slice(&f.to_le_bytes());
        }
        out
    }

    /// Reads [`Vocabulary::to_bytes`].
    pub fn from_bytes(b: &[u8]) -> Result<Vocabulary, SlamError> {
        let bad = |why: &str| SlamError::Vocabulary(why.to_string());
        if b.len() < 24 || &b[..8] != MAGIC {
            return Err(bad("not a viwo vocabulary (bad magic)"));
        }
        let u32_at = |o: usize| -> Result<u32, SlamError> {
            b.get(o..o + 4)
                .and_then(|s| s.try_into().ok())
                .map(u32::from_le_bytes)
                .ok_or_else(|| bad("truncated"))
        };
        let (k, levels, nn, nw) = (
            u32_at(8)?,
            u32_at(12)?,
            u32_at(16)? as usize,
            u32_at(20)? as usize,
        );
        let need = 24 + nn * 44 + nw * 4;
        if b.len() != need || nn == 0 {
            return Err(bad("size does not match its header"));
        }
        let mut nodes = Vec::with_capacity(nn);
        for i in 0..nn {
            let o = 24 + i * 44;
            let mut desc = [0u64; 4];
            for (j, w) in desc.iter_mut().enumerate() {
                let s = &b[o + j * 8..o + j * 8 + 8];
                *w = u64::from_le_bytes(s.try_into().map_err(|_| bad("truncated"))?);
            }
            let node = VNode {
                desc,
                first_child: u32_at(o + 32)?,
                n_children: u32_at(o + 36)?,
                word: u32_at(o + 40)?,
            };
            let end = node.first_child as usize + node.n_children as usize;
            if node.n_children > 0 && (end > nn || node.first_child as usize <= i) {
                return Err(bad("child index out of range"));
            }
            if node.n_children == 0 && i > 0 && node.word as usize >= nw {
                return Err(bad("word id out of range"));
            }
            nodes.push(node);
        }
        let o = 24 + nn * 44;
        let idf = (0..nw)
            .map(|i| {
                f32::from_le_bytes([
                    b[o + 4 * i],
                    b[o + 4 * i + 1],
                    b[o + 4 * i + 2],
                    b[o + 4 * i + 3],
                ])
            })
            .collect();
        if nodes[0].n_children == 0 {
            return Err(bad("empty tree"));
        }
        Ok(Vocabulary {
            k,
            levels,
            nodes,
            idf,
        })
    }
}

/// k-majority clustering (k-medoids seeding, majority-bit centres, 6 rounds).
fn kmajority(data: &[Descriptor], k: usize, rng: &mut Lcg) -> Vec<(Descriptor, Vec<Descriptor>)> {
    // k-means++ seeding on Hamming distance.
    let mut centres = vec![data[rng.below(data.len())]];
    let mut dist: Vec<u32> = data.iter().map(|d| hamming(d, &centres[0])).collect();
    while centres.len() < k {
        let total: u64 = dist.iter().map(|&d| u64::from(d) * u64::from(d)).sum();
        if total == 0 {
            break;
        }
        let mut r = (rng.below(usize::MAX / 2) as u64) % total;
        let mut pick = 0;
        for (i, &d) in dist.iter().enumerate() {
            let w = u64::from(d) * u64::from(d);
            if r < w {
                pick = i;
                break;
            }
            r -= w;
        }
        centres.push(data[pick]);
        for (i, d) in data.iter().enumerate() {
            dist[i] = dist[i].min(hamming(d, &data[pick]));
        }
    }
    let mut assign = vec![0usize; data.len()];
    for _ in 0..6 {
        for (i, d) in data.iter().enumerate() {
            let mut best = (u32::MAX, 0);
            for (c, cd) in centres.iter().enumerate() {
                let h = hamming(d, cd);
                if h < best.0 {
                    best = (h, c);
                }
            }
            assign[i] = best.1;
        }
        for (c, centre) in centres.iter_mut().enumerate() {
            let mut counts = [0u32; 256];
            let mut n = 0u32;
            for (i, d) in data.iter().enumerate() {
                if assign[i] != c {
                    continue;
                }
                n += 1;
                for (b, cnt) in counts.iter_mut().enumerate() {
                    *cnt += ((d[b >> 6] >> (b & 63)) & 1) as u32;
                }
            }
            if n == 0 {
                continue;
            }
            let mut m = [0u64; 4];
            for (b, &cnt) in counts.iter().enumerate() {
                if 2 * cnt > n {
                    m[b >> 6] |= 1 << (b & 63);
                }
            }
            *centre = m;
        }
    }
    let mut out: Vec<(Descriptor, Vec<Descriptor>)> =
        centres.iter().map(|c| (*c, Vec::new())).collect();
    for (i, d) in data.iter().enumerate() {
        out[assign[i]].1.push(*d);
    }
    out.retain(|(_, m)| !m.is_empty());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_vocabulary_file_loads_and_a_bad_one_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("voc.bin");
        std::fs::write(&good, Vocabulary::shipped().unwrap().to_bytes()).unwrap();
        let v = Vocabulary::load(&good).unwrap();
        assert_eq!(v.words(), Vocabulary::shipped().unwrap().words());
        let bad = dir.path().join("not-a-voc.bin");
        std::fs::write(&bad, b"hello").unwrap();
        let e = Vocabulary::load(&bad).unwrap_err().to_string();
        assert!(
            e.contains("not-a-voc.bin") && e.contains("bad magic"),
            "{e}"
        );
        let missing = dir.path().join("missing.bin");
        let e = Vocabulary::load(&missing).unwrap_err().to_string();
        assert!(e.contains("missing.bin"), "{e}");
    }
}
