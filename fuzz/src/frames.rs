//! camera_info and RGB-D frames into the SLAM.

use std::collections::VecDeque;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use viwo_bus::{CameraInfo, DistortionModel, Odometry};
use viwo_slam::{Distortion, Intrinsics, OdomGuess, RgbdView, Slam, SlamConfig};

use crate::Depth;
use crate::input::{Input, Rng};

/// The largest image the target gives the SLAM (one execution stays fast).
pub const MAX_WIDTH: u32 = 64;
/// See [`MAX_WIDTH`].
pub const MAX_HEIGHT: u32 = 48;
/// Frames per execution at most.
pub const MAX_FRAMES: usize = 6;

/// The SLAM's configuration for these small images: the defaults, with keypoints
/// spread over 8 px cells and 6 inliers enough to track (BRIEF's 18 px border leaves a
/// 28 × 12 px detection window in a 64 × 48 image, too few corners for the defaults'
/// 32 px cells and 25 inliers: the SLAM would never leave its first frame).
pub fn small_image_config() -> SlamConfig {
    let mut cfg = SlamConfig::default();
    cfg.features.cell_px = 8;
    cfg.features.max_features = 200;
    cfg.tracking.min_inliers = 6;
    cfg
}

/// A textured wall the frames are cut from: blocks of random grey (corners for FAST)
/// with a little colour, larger than any frame so that frames can move over it.
#[derive(Debug)]
pub struct Scene {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Scene {
    /// The same scene every time.
    pub fn new() -> Scene {
        let (width, height) = (3 * MAX_WIDTH as usize, 3 * MAX_HEIGHT as usize);
        let block = 5;
        let (bw, bh) = (width.div_ceil(block), height.div_ceil(block));
        let mut rng = Rng::new(42);
        let shades: Vec<[u8; 3]> = (0..bw * bh)
            .map(|_| {
                let g = rng.next_u64() as u8;
                [g, g.wrapping_add(rng.below(24) as u8), g / 2 + 64]
            })
            .collect();
        let mut rgb = Vec::with_capacity(width * height * 3);
        for y in 0..height {
            for x in 0..width {
                rgb.extend_from_slice(&shades[(y / block) * bw + x / block]);
            }
        }
        Scene { width, height, rgb }
    }

    /// The `w`×`h` window whose top-left corner is at (`x0`, `y0`) (wrapped).
    pub fn cut(&self, x0: i64, y0: i64, w: usize, h: usize, rgb: &mut Vec<u8>) {
        rgb.clear();
        for y in 0..h {
            let sy = (y0 + y as i64).rem_euclid(self.height as i64) as usize;
            for x in 0..w {
                let sx = (x0 + x as i64).rem_euclid(self.width as i64) as usize;
                let i = (sy * self.width + sx) * 3;
                rgb.extend_from_slice(&self.rgb[i..i + 3]);
            }
        }
    }
}

impl Default for Scene {
    fn default() -> Self {
        Scene::new()
    }
}

/// A bus camera_info with every field from the input (any bit pattern).
fn raw_camera_info(input: &mut Input<'_>) -> CameraInfo {
    CameraInfo {
        width: input.u32(),
        height: input.u32(),
        fx: input.f64_bits(),
        fy: input.f64_bits(),
        cx: input.f64_bits(),
        cy: input.f64_bits(),
        distortion: [
            input.f64_bits(),
            input.f64_bits(),
            input.f64_bits(),
            input.f64_bits(),
            input.f64_bits(),
        ],
        distortion_model: input.u32(),
        depth_scale_m: input.f32_bits(),
        ..CameraInfo::default()
    }
}

/// Intrinsics a camera could have, at most [`MAX_WIDTH`]×[`MAX_HEIGHT`], from 8 bytes.
fn plausible_intrinsics(input: &mut Input<'_>) -> Intrinsics {
    let [w, h, f, cx, cy, model, k1, k2] = input.array::<8>();
    let width = 32 + u32::from(w) % (MAX_WIDTH - 31);
    let height = 32 + u32::from(h) % (MAX_HEIGHT - 31);
    let c = [
        f64::from(k1 as i8) / 500.0,
        f64::from(k2 as i8) / 500.0,
        0.0,
        0.0,
        0.0,
    ];
    Intrinsics {
        width,
        height,
        fx: 20.0 + f64::from(f),
        fy: 20.0 + f64::from(f),
        cx: f64::from(width - 1) / 2.0 + f64::from(cx as i8) / 16.0,
        cy: f64::from(height - 1) / 2.0 + f64::from(cy as i8) / 16.0,
        depth_scale_m: 0.001,
        distortion: match model % 3 {
            0 => Distortion::None,
            1 => Distortion::PlumbBob(c),
            _ => Distortion::InverseBrownConrady(c),
        },
    }
}

/// A filter output as the fusion thread publishes it, at `t_ns`: a small pose and
/// covariance (`raw == false`) or any bit patterns.
fn odometry(input: &mut Input<'_>, t_ns: u64, raw: bool) -> Odometry {
    let flags = u32::from(input.u8()) & 0xF;
    let mut o = Odometry {
        t_host_ns: t_ns,
        flags,
        ..Odometry::default()
    };
    if raw {
        o.position_m = [input.f64_bits(), input.f64_bits(), input.f64_bits()];
        o.orientation_xyzw = [
            input.f64_bits(),
            input.f64_bits(),
            input.f64_bits(),
            input.f64_bits(),
        ];
        for c in o.pose_covariance.iter_mut().step_by(7) {
            *c = input.f64_bits();
        }
        return o;
    }
    let [x, y, z, rx, ry, rz, s] = input.array::<7>().map(|b| f64::from(b as i8));
    let q = UnitQuaternion::from_scaled_axis(Vector3::new(rx, ry, rz) / 1000.0);
    o.position_m = [x / 500.0, y / 500.0, z / 500.0];
    o.orientation_xyzw = [q.i, q.j, q.k, q.w];
    for c in o.pose_covariance.iter_mut().step_by(7) {
        *c = (s.abs() + 1.0) * 1e-4;
    }
    o
}

/// Fills `out` with `n` bytes of the input, repeating what there is when the input is
/// shorter (zeros when it is empty).
fn fill(input: &mut Input<'_>, n: usize, out: &mut Vec<u8>) {
    let src = input.take(n);
    out.clear();
    if src.is_empty() {
        out.resize(n, 0);
    } else {
        out.extend(src.iter().copied().cycle().take(n));
    }
}

/// Target `slam_frames`: the input is a camera_info, then up to [`MAX_FRAMES`] frames.
///
/// The camera_info (88 bytes, any bit pattern) goes through the daemon's
/// `intrinsics_of` and [`Intrinsics::problem`], with the undistortion map of small
/// usable ones. The SLAM is then built ([`Slam::new`], [`small_image_config`]) with
/// those intrinsics when they are usable and at most 64×48, else with plausible ones
/// made from the next 8 bytes.
/// Each frame is 8 header bytes (stamp step in ms, signed: out of order and repeated
/// stamps included; image shift; depth of the wall; flags; count of pixels to
/// overwrite), optionally a raw u64 stamp and a filter output (pose and covariance
/// small, or any f64 bit pattern: NaN, inf), its pixels (the textured wall shifted, or
/// raw input bytes) and depth (a tilted plane, or raw input bytes), then the
/// overwritten pixels; every frame goes through [`Slam::process_frame_guess`] with the
/// guess the daemon's SLAM thread makes from the outputs so far (`odom_at`). The run ends with the map outputs (trajectory, occupancy
/// grid) and a save into the in-memory map database.
pub fn slam_frames(data: &[u8]) {
    let _ = slam_frames_depth(data);
}

/// [`slam_frames`], with how far it got.
pub fn slam_frames_depth(data: &[u8]) -> Depth {
    let mut depth = Depth::default();
    let mut input = Input::new(data);
    let info = raw_camera_info(&mut input);
    let from_info = viwod::convert::intrinsics_of(&info).ok();
    if let Some(k) = &from_info {
        depth.add("camera_info_usable", 1);
        assert!(
            k.problem().is_none(),
            "intrinsics_of passed unusable intrinsics"
        );
        if k.width <= MAX_WIDTH && k.height <= MAX_HEIGHT {
            let map = k.undistortion_map();
            assert!(
                map.is_none_or(|m| m.len() == k.width as usize * k.height as usize),
                "undistortion map size"
            );
        }
    }
    let fallback = plausible_intrinsics(&mut input);
    let k = match from_info {
        Some(k) if k.width <= MAX_WIDTH && k.height <= MAX_HEIGHT => k,
        _ => fallback,
    };
    if k.problem().is_some() {
        return depth;
    }
    let Ok(mut slam) = Slam::new(small_image_config(), k, Isometry3::identity(), None) else {
        return depth;
    };
    depth.add("guesses", run_frames(&mut slam, &k, &mut input));
    let _ = slam.keyframe_trajectory();
    let _ = slam.occupancy_grid();
    let st = slam.stats();
    depth.add("frames", st.frames);
    depth.add("tracked", st.tracked);
    depth.add("keyframes", st.keyframes);
    let _ = slam.save();
    depth
}

/// Runs up to [`MAX_FRAMES`] frames of `input` (see [`slam_frames`]) through `slam`,
/// with the odometry guess the daemon's SLAM thread gives it: the filter outputs so
/// far, interpolated at the frame's stamp ([`viwod::slam_thread::odom_at`]). Returns how
/// many frames had a guess.
pub fn run_frames(slam: &mut Slam, k: &Intrinsics, input: &mut Input<'_>) -> u64 {
    let scene = Scene::new();
    let (w, h) = (k.width as usize, k.height as usize);
    let mut t_ns: u64 = 1_000_000_000;
    let mut odom_t_ns: u64 = 1_000_000_000;
    let mut odom_buf: VecDeque<(i64, OdomGuess)> = VecDeque::new();
    let (mut x0, mut y0) = (0i64, 0i64);
    let mut rgb = Vec::new();
    let mut bytes = Vec::new();
    let mut depth = Vec::new();
    let mut guesses = 0;
    for _ in 0..MAX_FRAMES {
        if input.is_empty() {
            break;
        }
        let dt_ms = input.i16();
        let (dx, dy) = (input.i8(), input.i8());
        let wall_mm = input.u16();
        let flags = input.u8();
        let patches = input.u8();
        // Camera stamps: steps of ±32 s (out of order, repeated), or any u64.
        t_ns = if flags & 0x80 != 0 {
            input.u64()
        } else {
            t_ns.saturating_add_signed(i64::from(dt_ms) * 1_000_000)
        };
        if flags & 1 != 0 {
            // The filter's outputs are its own (stamps in order, within ±2^62 ns): only
            // their poses and covariances come from the input.
            odom_t_ns = odom_t_ns.saturating_add(u64::from(input.u16()) * 100_000);
            let o = odometry(input, odom_t_ns, flags & 2 != 0);
            // As `SlamThread::drain_odom`: in time order, a bounded history.
            let t = o.t_host_ns as i64;
            if odom_buf.back().is_none_or(|(tb, _)| *tb < t) {
                odom_buf.push_back((t, viwod::convert::odom_guess(&o)));
                if odom_buf.len() > 64 {
                    odom_buf.pop_front();
                }
            }
        }
        if flags & 4 != 0 {
            fill(input, w * h * 3, &mut rgb);
        } else {
            x0 += i64::from(dx / 8);
            y0 += i64::from(dy / 8);
            scene.cut(x0, y0, w, h, &mut rgb);
        }
        depth.clear();
        if flags & 8 != 0 {
            fill(input, w * h * 2, &mut bytes);
            depth.extend(
                bytes
                    .chunks_exact(2)
                    .map(|b| u16::from_le_bytes([b[0], b[1]])),
            );
        } else {
            // A wall at 0.3–65 m, tilted across the image by bits 4–6.
            let base = u32::from(wall_mm.max(300));
            let tilt = u32::from((flags >> 4) & 7);
            for y in 0..h {
                for x in 0..w {
                    let d = base + (x as u32 + y as u32) * tilt;
                    depth.push(d.min(u32::from(u16::MAX)) as u16);
                }
            }
        }
        for _ in 0..patches {
            let at = usize::from(input.u16()) % (w * h);
            let [r, g, b] = input.array::<3>();
            rgb[at * 3..at * 3 + 3].copy_from_slice(&[r, g, b]);
            depth[at] = input.u16();
        }
        // As `SlamThread::handle`: the bus stamp as the SLAM's time.
        let t = t_ns as i64;
        let guess = viwod::slam_thread::odom_at(&odom_buf, t);
        guesses += u64::from(guess.is_some());
        let view = RgbdView {
            t_ns: t,
            rgb: &rgb,
            depth: &depth,
        };
        let _ = slam.process_frame_guess(&view, guess.as_ref());
    }
    guesses
}

/// The distortion model numbers a camera_info can carry, for the corpus generator.
pub fn distortion_models() -> [DistortionModel; 3] {
    [
        DistortionModel::None,
        DistortionModel::PlumbBob,
        DistortionModel::InverseBrownConrady,
    ]
}
