//! Keypoints and binary descriptors: FAST-9 corners spread over the image by a cell grid
//! (ORB-SLAM's scheme: a high threshold first, a low one in cells that stay empty), and
//! 256-bit BRIEF descriptors on a box-smoothed image.
//!
//! The descriptors are upright (not steered by the keypoint orientation): the camera of a
//! planar robot never rolls, and steering would only cost discriminability (the same
//! reasoning as BRISK's and SURF's upright variants). Everything works in buffers owned
//! by [`Extractor`], reused from frame to frame.

use serde::{Deserialize, Serialize};

/// A 256-bit binary descriptor.
pub type Descriptor = [u64; 4];

/// Hamming distance of two descriptors (0..=256).
#[inline]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    (a[0] ^ b[0]).count_ones()
        + (a[1] ^ b[1]).count_ones()
        + (a[2] ^ b[2]).count_ones()
        + (a[3] ^ b[3]).count_ones()
}

/// A detected corner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    /// Column, px.
    pub x: f32,
    /// Row, px.
    pub y: f32,
    /// FAST score (sum of absolute differences beyond the threshold).
    pub score: f32,
}

/// Feature extraction settings (`[slam.features]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeatureConfig {
    /// Keypoints wanted per frame (default 600).
    pub max_features: usize,
    /// FAST threshold tried first, grey levels (default 20).
    pub fast_threshold: u8,
    /// FAST threshold in cells where the first finds nothing (default 7).
    pub fast_threshold_low: u8,
    /// Side of the grid cells the keypoints are spread over, px (default 32).
    pub cell_px: usize,
    /// Steer the descriptor by the keypoint's orientation (intensity centroid, ORB's
    /// rBRIEF without the learned pairs; default false). Upright descriptors match a
    /// camera that never rolls slightly better; a hand-held camera, or a robot on a
    /// ramp or a bumpy floor, rolls.
    pub steered: bool,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        FeatureConfig {
            max_features: 600,
            fast_threshold: 20,
            fast_threshold_low: 7,
            cell_px: 32,
            steered: false,
        }
    }
}

/// Distance from the border where keypoints are not detected (BRIEF patch 31 × 31 plus
/// the smoothing kernel).
pub const BORDER: usize = 18;

/// The 16 pixels of the Bresenham circle of radius 3, clockwise from the top.
const CIRCLE: [(i32, i32); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -3 + 1),
    (-1, -3),
];

/// The BRIEF test pattern: 256 pairs of offsets within ±15 px, drawn once from an
/// isotropic Gaussian (σ = 31/5, Calonder et al.'s G II) with a fixed seed so every
/// build (and every saved map) uses the same descriptor.
fn pattern() -> [[i8; 4]; 256] {
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        // splitmix64
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let mut gauss = || {
        // Box–Muller from two uniforms in (0, 1].
        let u1 = ((next() >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
        let u2 = ((next() >> 11) as f64) / (1u64 << 53) as f64;
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };
    let mut out = [[0i8; 4]; 256];
    for p in out.iter_mut() {
        for v in p.iter_mut() {
            *v = (gauss() * 31.0 / 5.0).round().clamp(-15.0, 15.0) as i8;
        }
    }
    out
}

/// Extracts keypoints and descriptors; owns its scratch buffers.
#[derive(Debug, Clone)]
pub struct Extractor {
    cfg: FeatureConfig,
    width: usize,
    height: usize,
    gray: Vec<u8>,
    smooth: Vec<u8>,
    tmp: Vec<u16>,
    score: Vec<u16>,
    cand: Vec<(u32, u16)>,
    pattern: Vec<(isize, isize)>,
    /// The pattern rotated to each of [`ORIENTATION_BINS`] orientations (steered).
    rotated: Vec<Vec<(isize, isize)>>,
    /// Half-widths of the orientation patch's rows (a disc of radius [`PATCH_RADIUS`]).
    disc: [usize; PATCH_RADIUS + 1],
}

/// Orientation bins of the steered descriptor (ORB uses 30; 32 keeps the bins binary).
pub const ORIENTATION_BINS: usize = 32;
/// Radius of the patch whose intensity centroid gives a keypoint's orientation, px.
const PATCH_RADIUS: usize = 15;

impl Extractor {
    /// An extractor for `width` × `height` images.
    pub fn new(cfg: FeatureConfig, width: usize, height: usize) -> Extractor {
        let n = width * height;
        let base = pattern();
        let offsets = |angle: f64| -> Vec<(isize, isize)> {
            let (sn, cs) = angle.sin_cos();
            // Rotated offsets stay within the border (smoothing is already done on the
            // whole image, so only the pixel itself must exist).
            let lim = (BORDER - 1) as f64;
            let rot = |x: i8, y: i8| -> isize {
                let (x, y) = (f64::from(x), f64::from(y));
                let rx = (cs * x - sn * y).round().clamp(-lim, lim) as isize;
                let ry = (sn * x + cs * y).round().clamp(-lim, lim) as isize;
                ry * width as isize + rx
            };
            base.iter()
                .map(|p| (rot(p[0], p[1]), rot(p[2], p[3])))
                .collect()
        };
        let pat = offsets(0.0);
        let rotated = (0..ORIENTATION_BINS)
            .map(|b| offsets(b as f64 * std::f64::consts::TAU / ORIENTATION_BINS as f64))
            .collect();
        let mut disc = [0usize; PATCH_RADIUS + 1];
        for (dy, d) in disc.iter_mut().enumerate() {
            let r = PATCH_RADIUS as f64 + 0.5;
            *d = (r * r - (dy * dy) as f64).max(0.0).sqrt().floor() as usize;
        }
        Extractor {
            cfg,
            width,
            height,
            gray: vec![0; n],
            smooth: vec![0; n],
            tmp: vec![0; n],
            score: vec![0; n],
            cand: Vec::with_capacity(8192),
            pattern: pat,
            rotated,
            disc,
        }
    }

    /// Image width this extractor was made for.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The grey image of the last frame.
    pub fn gray(&self) -> &[u8] {
        &self.gray
    }

    /// Detects keypoints in an RGB8 image and describes them; appends to the outputs
    /// (cleared first).
    pub fn extract(&mut self, rgb: &[u8], kps: &mut Vec<Keypoint>, descs: &mut Vec<Descriptor>) {
        kps.clear();
        descs.clear();
        let (w, h) = (self.width, self.height);
        if rgb.len() < w * h * 3 || w < 2 * BORDER + 8 || h < 2 * BORDER + 8 {
            return;
        }
        for (g, px) in self.gray.iter_mut().zip(rgb.chunks_exact(3)) {
            *g = ((u32::from(px[0]) * 77 + u32::from(px[1]) * 150 + u32::from(px[2]) * 29) >> 8)
                as u8;
        }
        self.box_blur();
        self.detect(kps);
        descs.reserve(kps.len());
        for k in kps.iter() {
            let (x, y) = (k.x as usize, k.y as usize);
            let pattern = if self.cfg.steered {
                &self.rotated[self.orientation_bin(x, y)]
            } else {
                &self.pattern
            };
            descs.push(self.describe(x, y, pattern));
        }
    }

    /// 5 × 5 box filter (separable running sums) into `smooth`: BRIEF's pairs compare
    /// smoothed intensities, which makes them robust to noise.
    fn box_blur(&mut self) {
        let (w, h) = (self.width, self.height);
        for y in 0..h {
            let row = &self.gray[y * w..(y + 1) * w];
            let out = &mut self.tmp[y * w..(y + 1) * w];
            let mut acc: u16 = row[..5].iter().map(|&v| u16::from(v)).sum();
            out[..2].fill(acc);
            for x in 2..w - 3 {
                out[x] = acc;
                acc = acc + u16::from(row[x + 3]) - u16::from(row[x - 2]);
            }
            out[w - 3..].fill(acc);
        }
        for x in 0..w {
            let col = |y: usize| u32::from(self.tmp[y * w + x]);
            let mut acc: u32 = (0..5).map(col).sum();
            for y in 0..h {
                let yc = y.clamp(2, h - 3);
                if y > 2 && y <= h - 3 {
                    acc = acc + col(yc + 2) - col(yc - 3);
                }
                self.smooth[y * w + x] = (acc / 25) as u8;
            }
        }
    }

    /// FAST-9 corners with a 3 × 3 non-maximum suppression, spread over a grid.
    fn detect(&mut self, kps: &mut Vec<Keypoint>) {
        let (w, h) = (self.width, self.height);
        let lo = self.cfg.fast_threshold_low.max(1);
        let hi = self.cfg.fast_threshold.max(lo);
        let offs: [isize; 16] = CIRCLE.map(|(dx, dy)| dy as isize * w as isize + dx as isize);
        self.score.fill(0);
        self.cand.clear();
        let g = &self.gray;
        for y in BORDER..h - BORDER {
            for x in BORDER..w - BORDER {
                let i = y * w + x;
                let p = i16::from(g[i]);
                let t = i16::from(lo);
                let px = |k: usize| i16::from(g[(i as isize + offs[k]) as usize]);
                // Any arc of 9 of the 16 spans 8 steps, so it holds two compass pixels
                // that are neighbours on the circle (0 and 4, 4 and 8, …): a cheap
                // test that rejects most pixels of a noisy real image.
                let (a, b, c, d) = (px(0), px(4), px(8), px(12));
                let (hi_t, lo_t) = (p + t, p - t);
                // 4-bit masks in circle order; a pair of neighbours is a bit set in both
                // the mask and the mask rotated by one.
                let bright = u8::from(a > hi_t)
                    | u8::from(b > hi_t) << 1
                    | u8::from(c > hi_t) << 2
                    | u8::from(d > hi_t) << 3;
                let dark = u8::from(a < lo_t)
                    | u8::from(b < lo_t) << 1
                    | u8::from(c < lo_t) << 2
                    | u8::from(d < lo_t) << 3;
                let pair = |m: u8| m & ((m << 1 | m >> 3) & 0xF) != 0;
                if !pair(bright) && !pair(dark) {
                    continue;
                }
                let mut mb: u32 = 0;
                let mut md: u32 = 0;
                let mut sb: u32 = 0;
                let mut sd: u32 = 0;
                for (k, o) in offs.iter().enumerate() {
                    let v = i16::from(g[(i as isize + o) as usize]);
                    if v > p + t {
                        mb |= 1 << k;
                        sb += (v - p - t) as u32;
                    } else if v < p - t {
                        md |= 1 << k;
                        sd += (p - t - v) as u32;
                    }
                }
                let arc9 = |m: u32| {
                    let mut m = m | (m << 16);
                    for _ in 0..8 {
                        m &= m >> 1;
                    }
                    m & 0xFFFF != 0
                };
                let s = if arc9(mb) {
                    sb
                } else if arc9(md) {
                    sd
                } else {
                    continue;
                };
                let s = s.min(u32::from(u16::MAX)) as u16;
                self.score[i] = s.max(1);
            }
        }
        // Non-maximum suppression; each candidate remembers whether it passes `hi`.
        for y in BORDER..h - BORDER {
            for x in BORDER..w - BORDER {
                let i = y * w + x;
                let s = self.score[i];
                if s == 0 {
                    continue;
                }
                let sc = &self.score;
                let nb = [
                    i - w - 1,
                    i - w,
                    i - w + 1,
                    i - 1,
                    i + 1,
                    i + w - 1,
                    i + w,
                    i + w + 1,
                ];
                if nb.iter().enumerate().any(|(k, &j)| {
                    // Ties broken by position so exactly one of two equal neighbours stays.
                    sc[j] > s || (sc[j] == s && k < 4)
                }) {
                    continue;
                }
                self.cand.push((i as u32, s));
            }
        }
        // Spread over the grid: per cell the strongest corners, a share of the budget.
        let cell = self.cfg.cell_px.max(8);
        let (gx, gy) = (
            (w - 2 * BORDER).div_ceil(cell),
            (h - 2 * BORDER).div_ceil(cell),
        );
        let ncell = gx * gy;
        let per_cell = self.cfg.max_features.div_ceil(ncell).max(1);
        // Threshold on the score that corresponds to passing the high FAST threshold:
        // at least 9 arc pixels each `hi − lo` brighter than the low threshold.
        let strong = 9 * u32::from(hi - lo);
        let mut buckets: Vec<Vec<(u32, u16)>> = vec![Vec::new(); ncell];
        for &(i, s) in &self.cand {
            let (x, y) = (i as usize % w, i as usize / w);
            let c = ((y - BORDER) / cell).min(gy - 1) * gx + ((x - BORDER) / cell).min(gx - 1);
            buckets[c].push((i, s));
        }
        let mut extra: Vec<(u32, u16)> = Vec::new();
        for b in &mut buckets {
            b.sort_unstable_by(|p, q| q.1.cmp(&p.1).then(p.0.cmp(&q.0)));
            let has_strong = b.first().is_some_and(|c| u32::from(c.1) >= strong);
            let mut taken = 0;
            for &(i, s) in b.iter() {
                // In cells with strong corners the weak ones are noise; elsewhere they
                // are all there is (low texture).
                if has_strong && u32::from(s) < strong / 2 {
                    break;
                }
                if taken < per_cell {
                    kps.push(Keypoint {
                        x: (i as usize % w) as f32,
                        y: (i as usize / w) as f32,
                        score: f32::from(s),
                    });
                    taken += 1;
                } else {
                    extra.push((i, s));
                }
            }
        }
        if kps.len() < self.cfg.max_features {
            extra.sort_unstable_by(|p, q| q.1.cmp(&p.1).then(p.0.cmp(&q.0)));
            for &(i, s) in extra.iter().take(self.cfg.max_features - kps.len()) {
                kps.push(Keypoint {
                    x: (i as usize % w) as f32,
                    y: (i as usize / w) as f32,
                    score: f32::from(s),
                });
            }
        }
    }

    /// The orientation bin of the intensity centroid of the disc around (x, y) (Rosin's
    /// measure, as ORB).
    fn orientation_bin(&self, x: usize, y: usize) -> usize {
        let w = self.width;
        let g = &self.gray;
        let (mut m10, mut m01) = (0i64, 0i64);
        for (dy, &half) in self.disc.iter().enumerate() {
            let dy_i = dy as i64;
            for dx in 0..=2 * half {
                let xx = x + dx - half;
                let dx_i = dx as i64 - half as i64;
                let lo = i64::from(g[(y - dy) * w + xx]);
                if dy == 0 {
                    m10 += dx_i * lo;
                    continue;
                }
                let hi = i64::from(g[(y + dy) * w + xx]);
                m10 += dx_i * (lo + hi);
                m01 += dy_i * (hi - lo);
            }
        }
        let a = (m01 as f64)
            .atan2(m10 as f64)
            .rem_euclid(std::f64::consts::TAU);
        ((a / std::f64::consts::TAU * ORIENTATION_BINS as f64).round() as usize) % ORIENTATION_BINS
    }

    fn describe(&self, x: usize, y: usize, pattern: &[(isize, isize)]) -> Descriptor {
        let c = (y * self.width + x) as isize;
        let s = &self.smooth;
        let mut d = [0u64; 4];
        for (k, &(a, b)) in pattern.iter().enumerate() {
            let va = s[(c + a) as usize];
            let vb = s[(c + b) as usize];
            if va < vb {
                d[k >> 6] |= 1 << (k & 63);
            }
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker(w: usize, h: usize, shift: usize) -> Vec<u8> {
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                let v = if ((x + shift) / 12 + y / 12).is_multiple_of(2) {
                    40
                } else {
                    210
                };
                let v = v + ((x * 7 + y * 13) % 17) as u8;
                rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].fill(v);
            }
        }
        rgb
    }

    #[test]
    fn corners_are_found_and_descriptors_repeat() {
        let (w, h) = (160, 120);
        let mut ex = Extractor::new(FeatureConfig::default(), w, h);
        let (mut k1, mut d1, mut k2, mut d2) = (vec![], vec![], vec![], vec![]);
        ex.extract(&checker(w, h, 0), &mut k1, &mut d1);
        ex.extract(&checker(w, h, 0), &mut k2, &mut d2);
        assert!(k1.len() > 20, "{}", k1.len());
        assert_eq!(k1, k2);
        assert_eq!(d1, d2);
        // A flat image has no corners.
        let flat = vec![128u8; w * h * 3];
        ex.extract(&flat, &mut k1, &mut d1);
        assert!(k1.is_empty());
    }
}
