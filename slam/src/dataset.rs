//! Reads RGB-D datasets in two layouts:
//!
//! * the simulator's (`viwo sim generate`; see viwo-sim's `dataset` module):
//!   `dataset.toml` (intrinsics, extrinsics, wheel geometry), `associations.txt`, `rgb/`
//!   and `depth/` PNGs, `imu.csv`, `wheels.csv`, `groundtruth.txt`;
//! * TUM RGB-D's as published ([`Dataset::open_tum`]): `rgb.txt`, `depth.txt`,
//!   `groundtruth.txt`, optionally `accelerometer.txt`, with the camera given by a
//!   [`CameraPreset`] (TUM's published calibration of the Freiburg 1/2/3 Kinects, or a
//!   TOML file). Colour and depth are paired as TUM's `associate.py` pairs them.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::camera::{Distortion, Intrinsics};
use crate::error::SlamError;

/// One frame entry.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameEntry {
    /// Image time, ns.
    pub t_ns: i64,
    /// Colour PNG.
    pub rgb: PathBuf,
    /// Depth PNG (16-bit).
    pub depth: PathBuf,
}

/// Wheel geometry from `dataset.toml`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelGeometry {
    /// Wheel radius, m.
    pub radius_m: f64,
    /// Geometric track, m.
    pub track_m: f64,
    /// Ticks per revolution.
    pub ticks_per_rev: u32,
}

/// An opened dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Its directory.
    pub dir: PathBuf,
    /// Camera.
    pub intrinsics: Intrinsics,
    /// `T_base_link_camera_color_optical_frame`.
    pub t_base_cam: Isometry3<f64>,
    /// `T_base_link_imu_link`.
    pub t_base_imu: Isometry3<f64>,
    /// Wheels, if any.
    pub wheels: Option<WheelGeometry>,
    /// Frames in time order.
    pub frames: Vec<FrameEntry>,
    /// Frame rate, Hz.
    pub fps: f64,
    /// Rolling-shutter readout of the colour image, s (`[camera] readout_s`), if given.
    pub readout_s: Option<f64>,
}

fn derr(path: &Path, message: impl Into<String>) -> SlamError {
    SlamError::Dataset {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn transform(t: &toml::Value, path: &Path, name: &str) -> Result<Isometry3<f64>, SlamError> {
    let e = t
        .get("extrinsics")
        .and_then(|x| x.get(name))
        .ok_or_else(|| derr(path, format!("no [extrinsics.{name}]")))?;
    let arr = |k: &str, n: usize| -> Result<Vec<f64>, SlamError> {
        let v: Vec<f64> = e
            .get(k)
            .and_then(|v| v.as_array())
            .map(|a| a.iter().filter_map(|x| x.as_float()).collect())
            .unwrap_or_default();
        if v.len() == n {
            Ok(v)
        } else {
            Err(derr(
                path,
                format!("extrinsics.{name}.{k} needs {n} numbers"),
            ))
        }
    };
    let t = arr("translation_m", 3)?;
    let q = arr("quaternion_xyzw", 4)?;
    Ok(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2])),
    ))
}

/// Decimal seconds (`12.345678901`) to ns without float rounding.
pub fn parse_stamp_ns(s: &str) -> Option<i64> {
    let (a, b) = s.split_once('.').unwrap_or((s, ""));
    let secs: i64 = a.parse().ok()?;
    let mut frac = b.to_string();
    if frac.len() > 9 || !frac.chars().all(|c| c.is_ascii_digit()) {
        return None;
    }
    while frac.len() < 9 {
        frac.push('0');
    }
    Some(secs * 1_000_000_000 + frac.parse::<i64>().ok()?)
}

impl Dataset {
    /// Opens the dataset in `dir`.
    pub fn open(dir: &Path) -> Result<Dataset, SlamError> {
        let info_path = dir.join("dataset.toml");
        let text =
            std::fs::read_to_string(&info_path).map_err(|e| derr(&info_path, e.to_string()))?;
        let t: toml::Value = toml::from_str(&text).map_err(|e| derr(&info_path, e.to_string()))?;
        let cam = t
            .get("camera")
            .ok_or_else(|| derr(&info_path, "no [camera]: the dataset has no frames"))?;
        let f = |k: &str| -> Result<f64, SlamError> {
            cam.get(k)
                .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
                .ok_or_else(|| derr(&info_path, format!("camera.{k} missing")))
        };
        let intrinsics = camera_from_toml(cam, &info_path)?;
        let fps = f("fps")?;
        let readout_s = match cam.get("readout_s") {
            None => None,
            Some(_) => {
                let r = f("readout_s")?;
                if !(r.is_finite() && (0.0..1.0 / fps.max(1.0)).contains(&r)) {
                    return Err(derr(
                        &info_path,
                        format!("camera.readout_s = {r}: must be in [0, 1/fps) s"),
                    ));
                }
                Some(r)
            }
        };
        let t_base_cam = transform(&t, &info_path, "T_base_camera_optical")?;
        let t_base_imu =
            transform(&t, &info_path, "T_base_imu").unwrap_or_else(|_| Isometry3::identity());
        let wheels = t.get("wheels").and_then(|w| {
            Some(WheelGeometry {
                radius_m: w.get("wheel_radius_m")?.as_float()?,
                track_m: w.get("track_width_m")?.as_float()?,
                ticks_per_rev: w.get("ticks_per_rev")?.as_integer()? as u32,
            })
        });
        let assoc = dir.join("associations.txt");
        let text = std::fs::read_to_string(&assoc).map_err(|e| derr(&assoc, e.to_string()))?;
        let mut frames = Vec::new();
        for (i, l) in text.lines().enumerate() {
            let l = l.trim();
            if l.is_empty() || l.starts_with('#') {
                continue;
            }
            let v: Vec<&str> = l.split_whitespace().collect();
            if v.len() != 4 {
                return Err(derr(
                    &assoc,
                    format!("line {}: need `t rgb t depth`", i + 1),
                ));
            }
            let t_ns = parse_stamp_ns(v[0])
                .ok_or_else(|| derr(&assoc, format!("line {}: bad stamp", i + 1)))?;
            frames.push(FrameEntry {
                t_ns,
                rgb: dir.join(v[1]),
                depth: dir.join(v[3]),
            });
        }
        Ok(Dataset {
            dir: dir.to_path_buf(),
            intrinsics,
            t_base_cam,
            t_base_imu,
            wheels,
            frames,
            fps,
            readout_s,
        })
    }

    /// Opens a folder laid out as TUM RGB-D publishes its sequences: `rgb.txt` and
    /// `depth.txt` (`timestamp filename` lines, `#` comments) paired like TUM's
    /// `associate.py` (nearest stamps at most 20 ms apart, each image used once), the
    /// camera from `camera`. The camera is the robot (`T_base_cam` = identity): the
    /// output trajectory is the camera's, comparable with `groundtruth.txt`.
    pub fn open_tum(dir: &Path, camera: &CameraPreset) -> Result<Dataset, SlamError> {
        let intrinsics = camera.intrinsics()?;
        let rgb = read_list(&dir.join("rgb.txt"))?;
        let depth = read_list(&dir.join("depth.txt"))?;
        let pairs = associate(&rgb, &depth, TUM_MAX_DIFF_NS);
        if pairs.is_empty() && !rgb.is_empty() {
            return Err(derr(
                &dir.join("depth.txt"),
                "no depth image within 20 ms of any colour image of rgb.txt",
            ));
        }
        let frames: Vec<FrameEntry> = pairs
            .iter()
            .map(|&(i, j)| FrameEntry {
                t_ns: rgb[i].0,
                rgb: dir.join(&rgb[i].1),
                depth: dir.join(&depth[j].1),
            })
            .collect();
        let fps = match (frames.first(), frames.last()) {
            (Some(a), Some(b)) if frames.len() > 1 && b.t_ns > a.t_ns => {
                (frames.len() - 1) as f64 * 1e9 / (b.t_ns - a.t_ns) as f64
            }
            _ => 30.0,
        };
        Ok(Dataset {
            dir: dir.to_path_buf(),
            intrinsics,
            t_base_cam: Isometry3::identity(),
            t_base_imu: Isometry3::identity(),
            wheels: None,
            frames,
            fps,
            readout_s: None,
        })
    }

    /// Whether `dir` is laid out as TUM RGB-D publishes it (`rgb.txt` and `depth.txt`)
    /// rather than as `viwo sim generate` writes (`dataset.toml`).
    pub fn is_tum_layout(dir: &Path) -> bool {
        dir.join("rgb.txt").is_file() && dir.join("depth.txt").is_file()
    }

    /// Path of a file of the dataset.
    pub fn file(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Reads frame `i` into `rgb` (RGB8) and `depth` (Z16), resized to fit.
    pub fn read_frame(
        &self,
        i: usize,
        rgb: &mut Vec<u8>,
        depth: &mut Vec<u16>,
    ) -> Result<(), SlamError> {
        let e = self
            .frames
            .get(i)
            .ok_or_else(|| derr(&self.dir, format!("no frame {i}")))?;
        let (w, h) = (
            self.intrinsics.width as usize,
            self.intrinsics.height as usize,
        );
        read_png(
            &e.rgb,
            rgb,
            png::ColorType::Rgb,
            png::BitDepth::Eight,
            w * h * 3,
        )?;
        let mut raw = Vec::new();
        read_png(
            &e.depth,
            &mut raw,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            w * h * 2,
        )?;
        depth.clear();
        depth.extend(
            raw.chunks_exact(2)
                .map(|c| u16::from_be_bytes([c[0], c[1]])),
        );
        Ok(())
    }
}

fn read_png(
    path: &Path,
    out: &mut Vec<u8>,
    color: png::ColorType,
    bits: png::BitDepth,
    bytes: usize,
) -> Result<(), SlamError> {
    let f = File::open(path).map_err(|e| derr(path, e.to_string()))?;
    let dec = png::Decoder::new(BufReader::new(f));
    let mut r = dec.read_info().map_err(|e| derr(path, e.to_string()))?;
    out.resize(r.output_buffer_size(), 0);
    let info = r.next_frame(out).map_err(|e| derr(path, e.to_string()))?;
    if info.color_type != color || info.bit_depth != bits || info.buffer_size() != bytes {
        return Err(derr(
            path,
            format!(
                "expected {color:?} {bits:?} of {bytes} bytes, found {:?} {:?} of {}",
                info.color_type,
                info.bit_depth,
                info.buffer_size()
            ),
        ));
    }
    out.truncate(bytes);
    Ok(())
}

/// TUM's `associate.py` default: colour and depth stamps at most 20 ms apart.
pub const TUM_MAX_DIFF_NS: i64 = 20_000_000;

/// The camera of a TUM-layout dataset: TUM's published calibration of a Freiburg
/// Kinect, or a TOML file with a `[camera]` table.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraPreset {
    /// Freiburg 1 (fx 517.3, fy 516.5, cx 318.6, cy 255.3, plumb-bob distortion).
    TumFr1,
    /// Freiburg 2 (fx 520.9, fy 521.0, cx 325.1, cy 249.7, plumb-bob distortion).
    TumFr2,
    /// Freiburg 3 (fx 535.4, fy 539.2, cx 320.1, cy 247.6; its images are published
    /// undistorted).
    TumFr3,
    /// `[camera]`: `width`, `height`, `fx`, `fy`, `cx`, `cy`, `depth_scale` (depth units
    /// per metre: 5000 for TUM, 1000 for a D435 in mm), optional `distortion_model`
    /// (`plumb_bob`, `inverse_brown_conrady`, `none`) and `distortion = [k1, k2, p1, p2,
    /// k3]`.
    File(PathBuf),
}

impl std::str::FromStr for CameraPreset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "tum-fr1" => Ok(CameraPreset::TumFr1),
            "tum-fr2" => Ok(CameraPreset::TumFr2),
            "tum-fr3" => Ok(CameraPreset::TumFr3),
            f if f.ends_with(".toml") => Ok(CameraPreset::File(PathBuf::from(f))),
            other => Err(format!(
                "unknown camera {other:?}: tum-fr1, tum-fr2, tum-fr3 or a FILE.toml with a \
                 [camera] table"
            )),
        }
    }
}

/// TUM RGB-D's depth images: 5000 units per metre (all three Kinects).
const TUM_DEPTH_UNITS_PER_M: f64 = 5000.0;

impl CameraPreset {
    /// The camera's intrinsics (reads the file of [`CameraPreset::File`]).
    pub fn intrinsics(&self) -> Result<Intrinsics, SlamError> {
        // TUM RGB-D "file formats" page: the ROS default calibration of each Kinect,
        // OpenCV's distortion order d0..d4 = k1 k2 p1 p2 k3.
        let tum = |fx, fy, cx, cy, d: [f64; 5]| Intrinsics {
            width: 640,
            height: 480,
            fx,
            fy,
            cx,
            cy,
            depth_scale_m: 1.0 / TUM_DEPTH_UNITS_PER_M,
            distortion: if d.iter().all(|v| *v == 0.0) {
                Distortion::None
            } else {
                Distortion::PlumbBob(d)
            },
        };
        match self {
            CameraPreset::TumFr1 => Ok(tum(
                517.3,
                516.5,
                318.6,
                255.3,
                [0.2624, -0.9531, -0.0054, 0.0026, 1.1633],
            )),
            CameraPreset::TumFr2 => Ok(tum(
                520.9,
                521.0,
                325.1,
                249.7,
                [0.2312, -0.7849, -0.0033, -0.0001, 0.9172],
            )),
            CameraPreset::TumFr3 => Ok(tum(535.4, 539.2, 320.1, 247.6, [0.0; 5])),
            CameraPreset::File(path) => {
                let text = std::fs::read_to_string(path).map_err(|e| derr(path, e.to_string()))?;
                let t: toml::Value =
                    toml::from_str(&text).map_err(|e| derr(path, e.to_string()))?;
                let cam = t
                    .get("camera")
                    .ok_or_else(|| derr(path, "no [camera] table"))?;
                camera_from_toml(cam, path)
            }
        }
    }
}

/// A `[camera]` table (dataset.toml, or a camera file): `depth_scale` in units per metre.
fn camera_from_toml(cam: &toml::Value, path: &Path) -> Result<Intrinsics, SlamError> {
    let f = |k: &str| -> Result<f64, SlamError> {
        cam.get(k)
            .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
            .ok_or_else(|| derr(path, format!("camera.{k} missing or not a number")))
    };
    let coeffs: [f64; 5] = match cam.get("distortion") {
        None => [0.0; 5],
        Some(v) => {
            let c: Vec<f64> = v
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64)))
                        .collect()
                })
                .unwrap_or_default();
            c.try_into().map_err(|_| {
                derr(
                    path,
                    "camera.distortion needs 5 numbers: k1, k2, p1, p2, k3",
                )
            })?
        }
    };
    let model = match cam.get("distortion_model") {
        None => "plumb_bob",
        Some(v) => v
            .as_str()
            .ok_or_else(|| derr(path, "camera.distortion_model must be a string"))?,
    };
    let distortion = Distortion::from_ros(if model == "none" { "" } else { model }, coeffs)
        .filter(|_| model != "none" || coeffs.iter().all(|c| *c == 0.0))
        .ok_or_else(|| {
            derr(
                path,
                format!(
                    "camera.distortion_model {model:?} with coefficients {coeffs:?}: use \
                     plumb_bob, inverse_brown_conrady, or none with zero coefficients"
                ),
            )
        })?;
    let k = Intrinsics {
        width: f("width")? as u32,
        height: f("height")? as u32,
        fx: f("fx")?,
        fy: f("fy")?,
        cx: f("cx")?,
        cy: f("cy")?,
        depth_scale_m: 1.0 / f("depth_scale")?,
        distortion,
    };
    if let Some(p) = k.problem() {
        return Err(derr(path, format!("camera: {p}")));
    }
    Ok(k)
}

/// A TUM list (`timestamp filename` per line, `#` comments), in file order.
fn read_list(path: &Path) -> Result<Vec<(i64, String)>, SlamError> {
    let text = std::fs::read_to_string(path).map_err(|e| derr(path, e.to_string()))?;
    let mut out = Vec::new();
    for (i, l) in text.lines().enumerate() {
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let mut it = l.split_whitespace();
        let (Some(t), Some(f)) = (it.next(), it.next()) else {
            return Err(derr(
                path,
                format!("line {}: need `timestamp filename`", i + 1),
            ));
        };
        let t_ns = parse_stamp_ns(t)
            .ok_or_else(|| derr(path, format!("line {}: bad stamp {t:?}", i + 1)))?;
        out.push((t_ns, f.to_string()));
    }
    Ok(out)
}

/// TUM's `associate.py`: every (colour, depth) pair within `max_diff_ns`, taken greedily
/// by increasing stamp difference with each image used once; returned in colour order.
pub fn associate(
    a: &[(i64, String)],
    b: &[(i64, String)],
    max_diff_ns: i64,
) -> Vec<(usize, usize)> {
    let mut cand: Vec<(i64, usize, usize)> = Vec::new();
    let mut sorted_b: Vec<(i64, usize)> = b.iter().enumerate().map(|(j, e)| (e.0, j)).collect();
    sorted_b.sort_unstable();
    for (i, (ta, _)) in a.iter().enumerate() {
        let lo = sorted_b.partition_point(|(t, _)| *t < ta - max_diff_ns);
        for &(tb, j) in sorted_b[lo..]
            .iter()
            .take_while(|(t, _)| *t <= ta + max_diff_ns)
        {
            cand.push(((ta - tb).abs(), i, j));
        }
    }
    cand.sort_unstable();
    let (mut used_a, mut used_b) = (vec![false; a.len()], vec![false; b.len()]);
    let mut pairs = Vec::new();
    for (_, i, j) in cand {
        if !used_a[i] && !used_b[j] {
            used_a[i] = true;
            used_b[j] = true;
            pairs.push((i, j));
        }
    }
    pairs.sort_unstable_by_key(|&(i, _)| a[i].0);
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;

    fn list(ts: &[i64]) -> Vec<(i64, String)> {
        ts.iter().map(|t| (*t, format!("{t}.png"))).collect()
    }

    #[test]
    fn association_is_greedy_by_difference_and_one_to_one() {
        let ms = 1_000_000;
        // rgb at 0, 33, 66 ms; depth at 10, 40, 41, 200 ms
        let a = list(&[0, 33 * ms, 66 * ms]);
        let b = list(&[10 * ms, 40 * ms, 41 * ms, 200 * ms]);
        let p = associate(&a, &b, TUM_MAX_DIFF_NS);
        // 33↔40 (7 ms) first, then 0↔10 (10 ms), then 66 can only take 41 (25 ms > 20): none.
        assert_eq!(p, vec![(0, 0), (1, 1)]);
        assert!(associate(&a, &list(&[500 * ms]), TUM_MAX_DIFF_NS).is_empty());
    }

    #[test]
    fn presets_and_camera_files() {
        let k = CameraPreset::TumFr1.intrinsics().unwrap();
        assert_eq!((k.fx, k.cy, k.depth_scale_m), (517.3, 255.3, 0.0002));
        assert!(matches!(k.distortion, Distortion::PlumbBob(c) if c[0] == 0.2624));
        assert!(
            CameraPreset::TumFr3
                .intrinsics()
                .unwrap()
                .distortion
                .is_none()
        );
        assert!("tum-fr4".parse::<CameraPreset>().is_err());
        let dir = std::env::temp_dir().join(format!("viwo-camfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("cam.toml");
        std::fs::write(
            &f,
            "[camera]\nwidth = 640\nheight = 480\nfx = 600\nfy = 601.5\ncx = 320\ncy = 240\n\
             depth_scale = 1000\ndistortion_model = \"inverse_brown_conrady\"\n\
             distortion = [0.1, 0, 0, 0, 0]\n",
        )
        .unwrap();
        let k = CameraPreset::File(f.clone()).intrinsics().unwrap();
        assert_eq!((k.fy, k.depth_scale_m), (601.5, 0.001));
        assert_eq!(
            k.distortion,
            Distortion::InverseBrownConrady([0.1, 0.0, 0.0, 0.0, 0.0])
        );
        std::fs::write(&f, "[camera]\nwidth = 640\nheight = 480\nfx = 600\n").unwrap();
        let e = CameraPreset::File(f.clone())
            .intrinsics()
            .unwrap_err()
            .to_string();
        assert!(e.contains("camera.fy"), "{e}");
        std::fs::write(
            &f,
            "[camera]\nwidth = 640\nheight = 480\nfx = 600\nfy = 600\ncx = 320\ncy = 240\n\
             depth_scale = 1000\ndistortion_model = \"equidistant\"\ndistortion = [0.1, 0, 0, 0, 0]\n",
        )
        .unwrap();
        let e = CameraPreset::File(f).intrinsics().unwrap_err().to_string();
        assert!(e.contains("equidistant"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
