//! Offline datasets: the simulated IMU, wheel ticks, RGB-D frames and ground truth of one
//! run, in formats other tools read (EuRoC csv, TUM, TUM RGB-D), deterministically from
//! a seed. `viwo sim generate` is a thin wrapper around [`generate`].
//!
//! Layout of the output directory:
//!
//! | file | content |
//! |---|---|
//! | `dataset.toml` | world, trajectory, seed, intrinsics, extrinsics, noise, wheel geometry ([`DatasetInfo`]) |
//! | `groundtruth.txt` | TUM: `base_link` in the world at `groundtruth_rate_hz` |
//! | `groundtruth_camera.txt` | TUM: `camera_color_optical_frame` in the world at every frame stamp |
//! | `imu.csv` | EuRoC: `#timestamp [ns],w_RS_S_x [rad s^-1],…,a_RS_S_z [m s^-2]`, in the IMU frame |
//! | `wheels.csv` | `#timestamp [ns],left_ticks,right_ticks`, cumulative (unwrapped) ticks |
//! | `rgb/<t>.png`, `depth/<t>.png` | RGB8 colour, 16-bit depth in mm (scale 1000 per m, 0 = no data), aligned |
//! | `rgb.txt`, `depth.txt`, `associations.txt` | TUM RGB-D lists (`t file`, and `t rgb t depth`) |
//!
//! Time: every stamp is the TRUE time of the sample since the start of the run (t = 0 is
//! the first pose of the trajectory), in ns in the csv files and in seconds with nine
//! decimals in the TUM files. The devices' own clocks (offset, drift) decide *when* they
//! sample, but the files carry the true instants, so the data can be used without time
//! synchronization; `viwod --sim` is where clock translation is exercised. Frame stamps
//! are the middle of the exposure (see [`crate::camera`]).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::camera::{CameraSimConfig, base_pose, base_to_optical, camera_pose, mount_pose};
use crate::image_io::{ImageError, PngSpeed, depth_to_png, rgb_to_png};
use crate::imu::{Hi226Model, Hi226SimConfig};
use crate::motion::Motion;
use crate::render::{FrameRequest, RenderError, Renderer};
use crate::runs::ScriptedRun;
use crate::stm32::{Stm32Model, Stm32Output, Stm32SimConfig};
use crate::tum_motion::{TumError, TumMotion};
use crate::world::{World, WorldName};

/// Where the robot's path comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum TrajectorySource {
    /// A scripted run.
    Run(ScriptedRun),
    /// A TUM file (any planar path; the first pose is the start).
    TumFile(PathBuf),
}

impl TrajectorySource {
    /// A run name if `s` is one, otherwise a path to a TUM file.
    pub fn parse(s: &str) -> TrajectorySource {
        match s.parse::<ScriptedRun>() {
            Ok(r) => TrajectorySource::Run(r),
            Err(_) => TrajectorySource::TumFile(PathBuf::from(s)),
        }
    }

    /// How the source is named in `dataset.toml`.
    pub fn describe(&self) -> String {
        match self {
            TrajectorySource::Run(r) => r.as_str().to_owned(),
            TrajectorySource::TumFile(p) => p.display().to_string(),
        }
    }
}

/// What to generate.
#[derive(Debug, Clone)]
pub struct DatasetSpec {
    /// The world (default: the run's world, or `room` for a TUM path).
    pub world: Option<WorldName>,
    /// The robot's path.
    pub trajectory: TrajectorySource,
    /// Seed of every random process (IMU, wheels, camera noise).
    pub seed: u64,
    /// Length of the run, s (default: the whole path).
    pub duration_s: Option<f64>,
    /// The camera (None: no frames).
    pub camera: Option<CameraSimConfig>,
    /// The IMU (None: no `imu.csv`).
    pub imu: Option<Hi226SimConfig>,
    /// The wheels (None: no `wheels.csv`).
    pub wheels: Option<Stm32SimConfig>,
    /// Rate of `groundtruth.txt`, Hz.
    pub groundtruth_rate_hz: f64,
    /// Rendering threads (default: all CPUs).
    pub threads: Option<usize>,
}

impl DatasetSpec {
    /// Everything on, default devices, seed 1, the whole path.
    pub fn new(trajectory: TrajectorySource) -> DatasetSpec {
        DatasetSpec {
            world: None,
            trajectory,
            seed: 1,
            duration_s: None,
            camera: Some(CameraSimConfig::default()),
            imu: Some(Hi226SimConfig::default()),
            wheels: Some(Stm32SimConfig::default()),
            groundtruth_rate_hz: 100.0,
            threads: None,
        }
    }
}

/// A stage of generation (for progress reports).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Ground truth.
    GroundTruth,
    /// IMU samples.
    Imu,
    /// Wheel samples.
    Wheels,
    /// RGB-D frames.
    Frames,
}

/// A progress report: `done` of `total` items of `stage`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    /// The stage.
    pub stage: Stage,
    /// Items done.
    pub done: u64,
    /// Items in this stage.
    pub total: u64,
}

/// What was written.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSummary {
    /// The world used.
    pub world: WorldName,
    /// Length of the run, s.
    pub duration_s: f64,
    /// RGB-D frames written.
    pub frames: u64,
    /// IMU samples written.
    pub imu_samples: u64,
    /// Wheel samples written.
    pub wheel_samples: u64,
    /// Things the user should know (e.g. the path leaves the world's free space).
    pub warnings: Vec<String>,
}

/// Errors generating a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// Writing a file failed.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The TUM trajectory is unusable.
    #[error("trajectory: {0}")]
    Tum(#[from] TumError),
    /// Rendering failed (bad camera parameters).
    #[error("camera: {0}")]
    Render(#[from] RenderError),
    /// Encoding an image failed.
    #[error("cannot write {path}: {source}")]
    Image {
        /// The file.
        path: PathBuf,
        /// Cause.
        #[source]
        source: ImageError,
    },
    /// The specification is inconsistent.
    #[error("invalid dataset specification: {0}")]
    Spec(String),
    /// `dataset.toml` could not be serialized.
    #[error("cannot serialize dataset.toml: {0}")]
    Toml(#[from] toml::ser::Error),
}

/// A rigid transform in `dataset.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformInfo {
    /// Parent frame.
    pub parent: String,
    /// Child frame.
    pub child: String,
    /// Translation of the child origin in the parent, m.
    pub translation_m: [f64; 3],
    /// Rotation of the child in the parent, quaternion (x, y, z, w).
    pub quaternion_xyzw: [f64; 4],
}

impl TransformInfo {
    fn new(parent: &str, child: &str, t: &Isometry3<f64>) -> TransformInfo {
        let q = t.rotation.quaternion();
        let v = t.translation.vector;
        TransformInfo {
            parent: parent.into(),
            child: child.into(),
            translation_m: [v.x, v.y, v.z],
            quaternion_xyzw: [q.i, q.j, q.k, q.w],
        }
    }
}

/// `[dataset]` of `dataset.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// Generator and version.
    pub generator: String,
    /// World name.
    pub world: String,
    /// Scripted run name or TUM file.
    pub trajectory: String,
    /// Original stamp of the TUM file's first pose (t = 0 here), s.
    pub trajectory_t0_s: f64,
    /// Seed.
    pub seed: u64,
    /// Length, s.
    pub duration_s: f64,
    /// What the stamps mean.
    pub time: String,
}

/// `[camera]` of `dataset.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Focal length x, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
    /// Horizontal field of view, degrees.
    pub hfov_deg: f64,
    /// Vertical field of view, degrees.
    pub vfov_deg: f64,
    /// Frame rate, Hz.
    pub fps: f64,
    /// Depth PNG value per metre.
    pub depth_scale: f64,
    /// Rolling-shutter readout, first to last row, s.
    pub readout_s: f64,
    /// Exposure per row, s.
    pub exposure_s: f64,
    /// Frame stamp convention.
    pub stamp: String,
    /// Depth noise σ = a·z², a in 1/m.
    pub depth_sigma_a_per_m: f64,
    /// Valid depth range, m.
    pub depth_range_m: [f64; 2],
    /// Stereo baseline of the occlusion model, m.
    pub stereo_baseline_m: f64,
    /// Colour read noise, DN.
    pub color_sigma_dn: f64,
    /// Vignetting at the corners.
    pub vignetting: f64,
}

/// `[imu]` of `dataset.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImuInfo {
    /// Nominal rate on the device clock, Hz.
    pub rate_hz: f64,
    /// Gyro white noise, rad/s/√Hz.
    pub gyro_noise_density: f64,
    /// Accel white noise, m/s²/√Hz.
    pub accel_noise_density: f64,
    /// Gyro bias random walk, rad/s²/√Hz.
    pub gyro_random_walk: f64,
    /// Accel bias random walk, m/s³/√Hz.
    pub accel_random_walk: f64,
    /// Initial gyro bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Initial accel bias, m/s².
    pub accel_bias_m_s2: [f64; 3],
    /// Gravity, m/s².
    pub gravity_m_s2: f64,
}

/// `[wheels]` of `dataset.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WheelInfo {
    /// Encoder sample rate on the MCU clock, Hz.
    pub rate_hz: f64,
    /// Nominal wheel radius, m.
    pub wheel_radius_m: f64,
    /// Geometric track width, m.
    pub track_width_m: f64,
    /// Ticks per wheel revolution.
    pub ticks_per_rev: u32,
    /// True effective track ÷ geometric track (skid steer).
    pub effective_track_factor: f64,
    /// True wheel radius errors (left, right), relative.
    pub wheel_radius_error: [f64; 2],
}

/// The content of `dataset.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    /// The run.
    pub dataset: RunInfo,
    /// File names, by content.
    pub files: std::collections::BTreeMap<String, String>,
    /// The camera, if frames were written.
    pub camera: Option<CameraInfo>,
    /// The IMU, if written.
    pub imu: Option<ImuInfo>,
    /// The wheels, if written.
    pub wheels: Option<WheelInfo>,
    /// Static transforms: `T_base_imu`, `T_base_camera_link`, `T_base_camera_optical`.
    pub extrinsics: std::collections::BTreeMap<String, TransformInfo>,
}

/// Seconds with nine decimals from ns, exactly (no float rounding in file names).
pub fn stamp_s(ns: u64) -> String {
    viwo_core::tum::stamp_s(i64::try_from(ns).unwrap_or(i64::MAX))
}

fn ns_of(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1e9).round() as u64
}

fn tum_line(ns: u64, t: &Isometry3<f64>) -> String {
    viwo_core::tum::line(i64::try_from(ns).unwrap_or(i64::MAX), t)
}

struct Out {
    dir: PathBuf,
}

impl Out {
    fn create(&self, name: &str) -> Result<(BufWriter<File>, PathBuf), DatasetError> {
        let path = self.dir.join(name);
        let f = File::create(&path).map_err(|source| DatasetError::Io {
            path: path.clone(),
            source,
        })?;
        Ok((BufWriter::new(f), path))
    }
}

fn io_at(path: &Path) -> impl Fn(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `text` lines to a file.
fn finish(mut w: BufWriter<File>, path: &Path) -> Result<(), DatasetError> {
    w.flush().map_err(io_at(path))
}

/// Generates the dataset `spec` into `out` (created if missing; files in it are
/// overwritten), reporting progress.
pub fn generate(
    spec: &DatasetSpec,
    out: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<DatasetSummary, DatasetError> {
    if !(spec.groundtruth_rate_hz.is_finite() && spec.groundtruth_rate_hz > 0.0) {
        return Err(DatasetError::Spec(format!(
            "groundtruth_rate_hz must be positive, got {}",
            spec.groundtruth_rate_hz
        )));
    }
    let mut warnings = Vec::new();
    let (motion, world_name, t0): (Arc<dyn Motion>, WorldName, f64) = match &spec.trajectory {
        TrajectorySource::Run(r) => (Arc::new(r.path()), r.world(), 0.0),
        TrajectorySource::TumFile(p) => {
            let m = TumMotion::from_file(p)?;
            let lat = m.max_lateral_speed_m_s();
            if lat > 0.05 {
                warnings.push(format!(
                    "the path moves sideways at up to {lat:.2} m/s; a differential drive cannot, so \
                     the IMU and wheels only see its forward part"
                ));
            }
            let t0 = m.t0_s();
            (Arc::new(m), WorldName::Room, t0)
        }
    };
    let world_name = spec.world.unwrap_or(world_name);
    let duration = spec.duration_s.unwrap_or_else(|| motion.period_s());
    if !(duration.is_finite() && duration > 0.0) {
        return Err(DatasetError::Spec(format!(
            "duration must be positive, got {duration} s"
        )));
    }
    let world = World::named(world_name);
    if duration > motion.period_s() + 1e-9 {
        warnings.push(format!(
            "duration {duration:.3} s is longer than the path ({:.3} s): the robot stands still at the end",
            motion.period_s()
        ));
    }
    check_free_space(&world, motion.as_ref(), spec, duration, &mut warnings);

    let dir = out.to_path_buf();
    std::fs::create_dir_all(&dir).map_err(io_at(&dir))?;
    let o = Out { dir: dir.clone() };
    let mut files = std::collections::BTreeMap::new();

    // Ground truth.
    let n_gt = (duration * spec.groundtruth_rate_hz).floor() as u64 + 1;
    {
        let (mut w, path) = o.create("groundtruth.txt")?;
        w.write_all(b"# ground truth: base_link in world (REP-103, floor at z = 0)\n# timestamp tx ty tz qx qy qz qw\n")
            .map_err(io_at(&path))?;
        for k in 0..n_gt {
            let ns = ((k as f64) * 1e9 / spec.groundtruth_rate_hz).round() as u64;
            let st = motion.state(ns as f64 * 1e-9);
            w.write_all(tum_line(ns, &base_pose(&st)).as_bytes())
                .map_err(io_at(&path))?;
        }
        finish(w, &path)?;
        files.insert("groundtruth".into(), "groundtruth.txt".into());
        progress(Progress {
            stage: Stage::GroundTruth,
            done: n_gt,
            total: n_gt,
        });
    }

    // IMU.
    let mut imu_samples = 0;
    if let Some(cfg) = &spec.imu {
        let (mut w, path) = o.create("imu.csv")?;
        w.write_all(
            b"#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n",
        )
        .map_err(io_at(&path))?;
        let mut model = Hi226Model::new(cfg.clone(), motion.clone(), spec.seed);
        let g = cfg.gravity_m_s2;
        let expected = (duration * cfg.rate_hz) as u64;
        while model.next_time_s() <= duration {
            let s = model.next_sample();
            let gy = s.sol.gyr_dps.map(|v| f64::from(v).to_radians());
            let ac = s.sol.acc_g.map(|v| f64::from(v) * g);
            writeln!(
                w,
                "{},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9}",
                ns_of(s.t_true_s),
                gy[0],
                gy[1],
                gy[2],
                ac[0],
                ac[1],
                ac[2]
            )
            .map_err(io_at(&path))?;
            imu_samples += 1;
            if imu_samples % 2000 == 0 {
                progress(Progress {
                    stage: Stage::Imu,
                    done: imu_samples,
                    total: expected,
                });
            }
        }
        finish(w, &path)?;
        files.insert("imu".into(), "imu.csv".into());
        progress(Progress {
            stage: Stage::Imu,
            done: imu_samples,
            total: imu_samples,
        });
    }

    // Wheels.
    let mut wheel_samples = 0;
    if let Some(cfg) = &spec.wheels {
        let (mut w, path) = o.create("wheels.csv")?;
        w.write_all(b"#timestamp [ns],left_ticks,right_ticks\n")
            .map_err(io_at(&path))?;
        let mut model = Stm32Model::new(cfg.clone(), motion.clone(), spec.seed.wrapping_add(2));
        let expected = (duration * cfg.encoder_rate_hz) as u64;
        loop {
            let (t, msg) = model.next_output();
            if t > duration {
                break;
            }
            if let Stm32Output::Encoder(s) = msg {
                writeln!(w, "{},{},{}", ns_of(s.t_true_s), s.ticks[0], s.ticks[1])
                    .map_err(io_at(&path))?;
                wheel_samples += 1;
                if wheel_samples % 1000 == 0 {
                    progress(Progress {
                        stage: Stage::Wheels,
                        done: wheel_samples,
                        total: expected,
                    });
                }
            }
        }
        finish(w, &path)?;
        files.insert("wheels".into(), "wheels.csv".into());
        progress(Progress {
            stage: Stage::Wheels,
            done: wheel_samples,
            total: wheel_samples,
        });
    }

    // Frames.
    let mut frames = 0;
    if let Some(cam) = &spec.camera {
        frames = write_frames(&o, &world, motion.as_ref(), cam, spec, duration, progress)?;
        for (k, v) in [
            ("rgb_list", "rgb.txt"),
            ("depth_list", "depth.txt"),
            ("associations", "associations.txt"),
            ("groundtruth_camera", "groundtruth_camera.txt"),
            ("rgb_dir", "rgb/"),
            ("depth_dir", "depth/"),
        ] {
            files.insert(k.into(), v.into());
        }
    }

    let info = dataset_info(spec, world_name, t0, duration, files);
    let text = toml::to_string(&info)?;
    let (mut w, path) = o.create("dataset.toml")?;
    w.write_all(b"# Written by viwo-sim: a synthetic dataset (see sim/README.md).\n")
        .map_err(io_at(&path))?;
    w.write_all(text.as_bytes()).map_err(io_at(&path))?;
    finish(w, &path)?;

    Ok(DatasetSummary {
        world: world_name,
        duration_s: duration,
        frames,
        imu_samples,
        wheel_samples,
        warnings,
    })
}

/// Warns when the base leaves the world's free space or the camera enters geometry.
fn check_free_space(
    world: &World,
    motion: &dyn Motion,
    spec: &DatasetSpec,
    duration: f64,
    warnings: &mut Vec<String>,
) {
    let mount = spec
        .camera
        .map(|c| c.mount)
        .unwrap_or_else(crate::camera::default_camera_mount);
    let (mut outside, mut inside) = (None, None);
    let mut t = 0.0;
    while t <= duration {
        let st = motion.state(t);
        if outside.is_none() && !world.in_free_space(st.x_m, st.y_m) {
            outside = Some((t, st.x_m, st.y_m));
        }
        let c = camera_pose(&st, &mount).translation.vector;
        if inside.is_none() && world.inside_geometry([c.x, c.y, c.z], t) {
            inside = Some(t);
        }
        t += 0.05;
    }
    if let Some((t, x, y)) = outside {
        warnings.push(format!(
            "the path leaves the free space of world {} at t = {t:.2} s (x = {x:.2}, y = {y:.2})",
            world.name()
        ));
    }
    if let Some(t) = inside {
        warnings.push(format!(
            "the camera is inside geometry at t = {t:.2} s; those frames are garbage"
        ));
    }
}

fn write_frames(
    o: &Out,
    world: &World,
    motion: &dyn Motion,
    cam: &CameraSimConfig,
    spec: &DatasetSpec,
    duration: f64,
    progress: &mut dyn FnMut(Progress),
) -> Result<u64, DatasetError> {
    let mut renderer = Renderer::new(*cam, spec.seed.wrapping_add(4))?;
    if let Some(n) = spec.threads {
        renderer = renderer.with_threads(n);
    }
    for sub in ["rgb", "depth"] {
        let d = o.dir.join(sub);
        std::fs::create_dir_all(&d).map_err(io_at(&d))?;
    }
    // Frames whose whole readout lies within the run.
    let half = 0.5 * cam.readout_s;
    let mut total = 0u64;
    while (cam.frame_time_ns(total) as f64) * 1e-9 + half <= duration {
        total += 1;
    }
    let (mut rgb_txt, rgb_path) = o.create("rgb.txt")?;
    let (mut depth_txt, depth_path) = o.create("depth.txt")?;
    let (mut assoc, assoc_path) = o.create("associations.txt")?;
    let (mut gtc, gtc_path) = o.create("groundtruth_camera.txt")?;
    rgb_txt
        .write_all(b"# color images (RGB8)\n# timestamp filename\n")
        .map_err(io_at(&rgb_path))?;
    depth_txt
        .write_all(b"# depth images (16-bit, mm: divide by 1000 for m, 0 = no data), aligned to color\n# timestamp filename\n")
        .map_err(io_at(&depth_path))?;
    gtc.write_all(b"# camera_color_optical_frame in world at each frame stamp\n# timestamp tx ty tz qx qy qz qw\n")
        .map_err(io_at(&gtc_path))?;
    let ci = cam.intrinsics;
    let mut rgb = vec![0u8; ci.pixels() * 3];
    let mut depth = vec![0u16; ci.pixels()];
    let mut scratch = Vec::new();
    for k in 0..total {
        let req = FrameRequest::from_motion(cam, motion, k);
        let info = renderer.render_into(world, &req, &mut rgb, &mut depth)?;
        let ns = cam.frame_time_ns(k);
        let stamp = stamp_s(ns);
        let rgb_name = format!("rgb/{stamp}.png");
        let depth_name = format!("depth/{stamp}.png");
        let img_err = |path: PathBuf| move |source| DatasetError::Image { path, source };
        {
            let path = o.dir.join(&rgb_name);
            let f = File::create(&path).map_err(io_at(&path))?;
            rgb_to_png(BufWriter::new(f), ci.width, ci.height, &rgb, PngSpeed::Fast)
                .map_err(img_err(path.clone()))?;
        }
        {
            let path = o.dir.join(&depth_name);
            let f = File::create(&path).map_err(io_at(&path))?;
            depth_to_png(
                BufWriter::new(f),
                ci.width,
                ci.height,
                &depth,
                PngSpeed::Fast,
                &mut scratch,
            )
            .map_err(img_err(path.clone()))?;
        }
        writeln!(rgb_txt, "{stamp} {rgb_name}").map_err(io_at(&rgb_path))?;
        writeln!(depth_txt, "{stamp} {depth_name}").map_err(io_at(&depth_path))?;
        writeln!(assoc, "{stamp} {rgb_name} {stamp} {depth_name}").map_err(io_at(&assoc_path))?;
        let pose = camera_pose(&motion.state(info.t_s), &cam.mount);
        gtc.write_all(tum_line(ns, &pose).as_bytes())
            .map_err(io_at(&gtc_path))?;
        progress(Progress {
            stage: Stage::Frames,
            done: k + 1,
            total,
        });
    }
    finish(rgb_txt, &rgb_path)?;
    finish(depth_txt, &depth_path)?;
    finish(assoc, &assoc_path)?;
    finish(gtc, &gtc_path)?;
    Ok(total)
}

fn dataset_info(
    spec: &DatasetSpec,
    world: WorldName,
    t0: f64,
    duration: f64,
    files: std::collections::BTreeMap<String, String>,
) -> DatasetInfo {
    let mut extrinsics = std::collections::BTreeMap::new();
    if let Some(imu) = &spec.imu {
        extrinsics.insert(
            "T_base_imu".into(),
            TransformInfo::new("base_link", "imu_link", &mount_pose(&imu.mount)),
        );
    }
    let camera = spec.camera.map(|c| {
        extrinsics.insert(
            "T_base_camera_link".into(),
            TransformInfo::new("base_link", "camera_link", &mount_pose(&c.mount)),
        );
        extrinsics.insert(
            "T_base_camera_optical".into(),
            TransformInfo::new("base_link", "camera_color_optical_frame", &base_to_optical(&c.mount)),
        );
        let i = c.intrinsics;
        CameraInfo {
            width: i.width,
            height: i.height,
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            hfov_deg: i.hfov_deg(),
            vfov_deg: i.vfov_deg(),
            fps: c.fps,
            depth_scale: 1000.0,
            readout_s: c.readout_s,
            exposure_s: c.exposure_s,
            stamp: "middle of the exposure of the middle row; row r at t + readout_s*(r/(height-1) - 0.5)".into(),
            depth_sigma_a_per_m: if c.depth.enabled { c.depth.sigma_a_per_m } else { 0.0 },
            depth_range_m: [c.depth.min_m, c.depth.max_m],
            stereo_baseline_m: c.depth.baseline_m,
            color_sigma_dn: c.color.sigma_dn,
            vignetting: c.color.vignetting,
        }
    });
    let imu = spec.imu.as_ref().map(|c| ImuInfo {
        rate_hz: c.rate_hz,
        gyro_noise_density: c.gyro_noise_rad_s_sqrt_hz,
        accel_noise_density: c.accel_noise_m_s2_sqrt_hz,
        gyro_random_walk: c.gyro_bias_rw_rad_s2_sqrt_hz,
        accel_random_walk: c.accel_bias_rw_m_s3_sqrt_hz,
        gyro_bias_rad_s: c.gyro_bias_rad_s,
        accel_bias_m_s2: c.accel_bias_m_s2,
        gravity_m_s2: c.gravity_m_s2,
    });
    let wheels = spec.wheels.as_ref().map(|c| WheelInfo {
        rate_hz: c.encoder_rate_hz,
        wheel_radius_m: c.wheel_radius_m,
        track_width_m: c.track_width_m,
        ticks_per_rev: c.ticks_per_rev,
        effective_track_factor: c.effective_track_factor,
        wheel_radius_error: c.wheel_radius_error,
    });
    DatasetInfo {
        dataset: RunInfo {
            generator: format!("viwo-sim {}", env!("CARGO_PKG_VERSION")),
            world: world.as_str().into(),
            trajectory: spec.trajectory.describe(),
            trajectory_t0_s: t0,
            seed: spec.seed,
            duration_s: duration,
            time: "true time since the start of the run (t = 0 at the first pose); ns in csv, s in TUM files".into(),
        },
        files,
        camera,
        imu,
        wheels,
        extrinsics,
    }
}

/// Reads a dataset's `dataset.toml`.
pub fn read_info(dir: &Path) -> Result<DatasetInfo, DatasetError> {
    let path = dir.join("dataset.toml");
    let text = std::fs::read_to_string(&path).map_err(io_at(&path))?;
    toml::from_str(&text).map_err(|e| DatasetError::Spec(format!("{}: {e}", path.display())))
}
