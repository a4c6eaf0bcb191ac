//! `viwo eval slam`: the daemon's SLAM ⇄ VIWO closed loop ([`viwo_slam::offline::run`])
//! over a dataset written by `viwo sim generate`, as fast as the CPU allows. Writes the
//! SLAM's causal `T_map_base` per frame as TUM and prints a summary, with the APE against
//! the dataset's ground truth when there is one.

use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Isometry3;
use serde::Deserialize;
use signal_hook::consts::{SIGINT, SIGTERM};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_eval::Trajectory;
use viwo_eval::metrics::PoseErrorResult;
use viwo_fusion::config::Extrinsic;
use viwo_fusion::{FusionConfig, Mode, WheelTicks};
use viwo_slam::dataset::{CameraPreset, Dataset};
use viwo_slam::offline::{self, OfflineOptions, OfflineRun, SensorStreams};
use viwo_slam::{Slam, SlamConfig, SlamMode, TrackingStatus};

/// Arguments of `viwo eval slam`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalSlamArgs {
    /// The dataset directory: one written by `viwo sim generate --out DIR` (dataset.toml,
    /// associations.txt, rgb/, depth/, imu.csv, wheels.csv, groundtruth.txt), or a TUM
    /// RGB-D sequence as published (rgb.txt, depth.txt, groundtruth.txt; give --camera).
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// The camera of a TUM-layout dataset: tum-fr1, tum-fr2, tum-fr3 (TUM's published
    /// calibration, distortion and depth scale of each Kinect) or FILE.toml with a
    /// [camera] table (width, height, fx, fy, cx, cy, depth_scale in units per metre,
    /// distortion_model, distortion = [k1, k2, p1, p2, k3]).
    #[arg(long, value_name = "PRESET|FILE.toml")]
    pub camera: Option<CameraPreset>,
    /// What the filter fuses with the SLAM poses: vo (constant velocity), vo+wheel (wheel
    /// odometry drives the prediction: the paper's RTAB-Map baseline) or viwo.
    #[arg(long, default_value = "viwo", value_parser = parse_mode)]
    pub mode: Mode,
    /// Output: the SLAM's `T_map_base` at every processed frame, TUM.
    #[arg(long, value_name = "EST.tum")]
    pub out: PathBuf,
    /// SLAM configuration, TOML: the keys of the daemon's `[slam]` section (a file with a
    /// `[slam]` table, such as viwod.toml, works too). Its `map_db` is ignored: see --map.
    #[arg(long, value_name = "SLAM.toml")]
    pub config: Option<PathBuf>,
    /// Filter configuration, TOML, as for `viwo eval fusion --config`. The dataset's IMU
    /// mount and wheel geometry replace the file's.
    #[arg(long, value_name = "FILE")]
    pub fusion_config: Option<PathBuf>,
    /// The SLAM map database: written at the end of the run (an existing map is
    /// continued), or with --localize the map to localize in (not changed).
    #[arg(long, value_name = "MAP.db")]
    pub map: Option<PathBuf>,
    /// Localization mode: track against the saved map of --map instead of mapping.
    #[arg(long, requires = "map")]
    pub localize: bool,
    /// Reference trajectory for the APE, TUM (default: the dataset's groundtruth.txt, if
    /// it has one).
    #[arg(long, value_name = "GT.tum")]
    pub gt: Option<PathBuf>,
    /// Also write the filter's output after each frame's update (map frame), TUM.
    #[arg(long, value_name = "FILE")]
    pub fused: Option<PathBuf>,
    /// Also write the optimized keyframe trajectory at the end (`T_map_base`), TUM.
    #[arg(long, value_name = "FILE")]
    pub keyframes: Option<PathBuf>,
    /// Also write one CSV line per processed frame: image time, tracking state, PnP
    /// inliers, map jump, SLAM time, and the odometry guess the SLAM had (`T_odom_base`).
    #[arg(long, value_name = "FILE.csv")]
    pub frame_log: Option<PathBuf>,
    /// Process every n-th frame.
    #[arg(long, default_value_t = 1, value_name = "N",
          value_parser = clap::value_parser!(u64).range(1..))]
    pub step: u64,
    /// Stop after this many processed frames.
    #[arg(long, value_name = "N")]
    pub max_frames: Option<usize>,
    /// No progress bar.
    #[arg(long, short = 'q')]
    pub quiet: bool,
}

fn parse_mode(s: &str) -> Result<Mode, String> {
    match s.parse::<Mode>() {
        Ok(m @ (Mode::Vo | Mode::VoWheel | Mode::Viwo)) => Ok(m),
        Ok(m) => Err(format!(
            "{m} is not a SLAM closed-loop mode: choose vo, vo+wheel or viwo"
        )),
        Err(e) => Err(e.to_string()),
    }
}

/// Reads a SLAM config: the whole file, or its `[slam]` table if it has one (such as
/// viwod.toml). Returns it unvalidated, with the key prefix of its problems.
pub fn read_slam_config(path: &Path) -> Result<(SlamConfig, &'static str)> {
    #[derive(Deserialize)]
    struct WithSection {
        #[serde(default)]
        slam: SlamConfig,
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the SLAM config {}", path.display()))?;
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("{}: not valid TOML", path.display()))?;
    let (cfg, prefix) = if table.contains_key("slam") {
        let f: WithSection = toml::from_str(&text)
            .with_context(|| format!("{}: [slam] configuration", path.display()))?;
        (f.slam, "slam.")
    } else {
        let c: SlamConfig = toml::from_str(&text)
            .with_context(|| format!("{}: SLAM configuration", path.display()))?;
        (c, "")
    };
    Ok((cfg, prefix))
}

/// `cfg` (read from `path`) if valid, else every problem with its key path.
pub fn validated(cfg: SlamConfig, prefix: &str, path: &Path) -> Result<SlamConfig> {
    let problems = cfg.validate();
    if !problems.is_empty() {
        let list: Vec<String> = problems
            .iter()
            .map(|p| format!("  {prefix}{}: {}", p.key, p.message))
            .collect();
        bail!(
            "{}: invalid SLAM configuration:\n{}",
            path.display(),
            list.join("\n")
        );
    }
    Ok(cfg)
}

/// A viwo-eval trajectory of stamped poses (exact ns stamps kept).
pub fn trajectory(name: &str, stamped: &[(i64, Isometry3<f64>)]) -> Trajectory {
    Trajectory::from_stamped_isometries(name, stamped)
}

/// APE of the translation, SE(3)-aligned, or origin-aligned for a straight run
/// ([`viwo_eval::metrics::evaluate_ape_translation_se3_or_origin`]).
pub fn ape(
    reference: &Trajectory,
    estimate: &Trajectory,
) -> Result<(PoseErrorResult, &'static str)> {
    Ok(viwo_eval::metrics::evaluate_ape_translation_se3_or_origin(
        reference, estimate,
    )?)
}

fn read_wheels(path: &Path) -> Result<Vec<WheelTicks>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the wheel csv {}", path.display()))?;
    Ok(viwo_fusion::io::parse_wheel_csv(
        &text,
        &path.display().to_string(),
    )?)
}

/// The filter configuration with the dataset's IMU mount and wheel geometry (what the
/// daemon does with the simulator's in `--sim`).
fn fusion_for(ds: &Dataset, base: FusionConfig) -> FusionConfig {
    let mut f = base;
    let t = ds.t_base_imu;
    f.extrinsics.base_imu = Extrinsic::new(t.translation.vector.into(), t.rotation);
    if let Some(w) = ds.wheels {
        f.wheel.wheel_radius_m = w.radius_m;
        f.wheel.track_width_m = w.track_m;
        f.wheel.ticks_per_rev = w.ticks_per_rev;
    }
    f
}

fn write_frame_log(path: &Path, r: &OfflineRun) -> Result<()> {
    let io = |e| anyhow::Error::new(e).context(format!("writing {}", path.display()));
    let f = std::fs::File::create(path).map_err(io)?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(
        w,
        "#t [s],status,inliers,jumped,slam [ms],odom_x [m],odom_y [m],odom_z [m],odom_yaw [deg]"
    )
    .map_err(io)?;
    for (fl, ms) in r.frames.iter().zip(&r.frame_ms) {
        let status = match fl.status {
            TrackingStatus::Tracking => "tracking",
            TrackingStatus::Lost => "lost",
            TrackingStatus::NotLocalized => "not_localized",
        };
        let odom = fl.odom.map_or_else(
            || ",,,".to_string(),
            |o| {
                let v = o.translation.vector;
                let yaw = o.rotation.euler_angles().2.to_degrees();
                format!("{:.6},{:.6},{:.6},{yaw:.3}", v.x, v.y, v.z)
            },
        );
        writeln!(
            w,
            "{},{status},{},{},{ms:.3},{odom}",
            viwo_eval::io::ns_to_decimal_seconds(fl.t_ns),
            fl.inliers,
            u8::from(fl.jumped)
        )
        .map_err(io)?;
    }
    w.flush().map_err(io)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

/// Runs `viwo eval slam`. Ctrl-C (or SIGTERM) ends the run after the current frame and
/// still writes the outputs, the map and the summary of the frames done, then exits 130;
/// a second Ctrl-C exits at once.
pub fn run(args: &EvalSlamArgs) -> Result<ExitCode> {
    let dir = &args.dataset;
    if !dir.exists() {
        bail!(
            "dataset directory {} does not exist (write one with `viwo sim generate --out DIR`)",
            dir.display()
        );
    }
    if !dir.is_dir() {
        bail!("dataset {} is not a directory", dir.display());
    }
    let tum = Dataset::is_tum_layout(dir) && !dir.join("dataset.toml").is_file();
    let mut ds = match (&args.camera, tum) {
        (Some(cam), _) if Dataset::is_tum_layout(dir) => Dataset::open_tum(dir, cam)?,
        (Some(_), _) => bail!(
            "dataset {}: --camera is for a TUM RGB-D layout (rgb.txt and depth.txt), which \
             this folder does not have",
            dir.display()
        ),
        (None, true) => bail!(
            "dataset {} is laid out as TUM RGB-D (rgb.txt, depth.txt): give its camera with \
             --camera tum-fr1|tum-fr2|tum-fr3|FILE.toml",
            dir.display()
        ),
        (None, false) => Dataset::open(dir)?,
    };
    let tum = args.camera.is_some();
    let list_name = if tum { "rgb.txt" } else { "associations.txt" };
    if ds.frames.is_empty() {
        bail!("dataset {}: no frames listed", ds.file(list_name).display());
    }
    // Every image is there before a run of minutes stops at the first missing one.
    let missing: Vec<&Path> = ds
        .frames
        .iter()
        .flat_map(|f| [f.rgb.as_path(), f.depth.as_path()])
        .filter(|p| !p.is_file())
        .collect();
    if let Some(first) = missing.first() {
        bail!(
            "dataset {}: {} image(s) listed in {} are missing, the first {}",
            dir.display(),
            missing.len(),
            ds.file(list_name).display(),
            first.display()
        );
    }
    let imu_path = ds.file("imu.csv");
    let mode = args.mode;
    let imu = if imu_path.is_file() {
        crate::fusion_cmd::read_imu(&imu_path)
            .with_context(|| format!("reading {}", imu_path.display()))?
    } else if mode == Mode::Vo {
        // The camera alone: the SLAM's own motion model is the guess.
        Vec::new()
    } else {
        bail!(
            "dataset {}: missing; mode {mode} fuses the IMU (use --mode vo for the camera \
             alone)",
            imu_path.display()
        );
    };
    let wheel_path = ds.file("wheels.csv");
    let wheel = if wheel_path.is_file() {
        read_wheels(&wheel_path)?
    } else {
        Vec::new()
    };
    if (mode.wheel_updates() || mode.wheel_input()) && wheel.is_empty() {
        bail!(
            "dataset {}: missing or empty; mode {mode} fuses wheel odometry (use --mode vo)",
            wheel_path.display()
        );
    }

    let (mut slam_cfg, prefix) = match &args.config {
        Some(p) => read_slam_config(p)?,
        None => (SlamConfig::default(), ""),
    };
    // The config's map_db is the robot's map: an offline run writes only where --map says.
    slam_cfg.map_db = args.map.clone();
    if args.localize {
        slam_cfg.mode = SlamMode::Localization;
    }
    if slam_cfg.mode == SlamMode::Localization && slam_cfg.map_db.is_none() {
        bail!(
            "localization mode needs the map to localize in: give --map MAP.db (a \
             config's map_db is not used offline)"
        );
    }
    if let Some(p) = &args.config {
        slam_cfg = validated(slam_cfg, prefix, p)?;
    }
    if let Some(m) = &args.map
        && slam_cfg.mode == SlamMode::Mapping
        && m.is_file()
    {
        let n = viwo_slam::MapDb::open_read_only(m)?.nodes()?.len();
        if n > 0 {
            eprintln!(
                "viwo: {} already holds {n} keyframes: continuing that map (remove the file \
                 for a fresh one)",
                m.display()
            );
        }
    }
    let fusion_base = match &args.fusion_config {
        Some(p) => crate::fusion_cmd::load_config(p)?,
        None => FusionConfig::default(),
    };
    let fusion = fusion_for(&ds, fusion_base);

    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let slam_cfg = viwo_slam::offline::config_for(&slam_cfg, &ds);
    let mut slam = Slam::new(slam_cfg, ds.intrinsics, ds.t_base_cam, Some(clock.clone()))?;

    let bar = (!args.quiet).then(|| {
        let pb = ProgressBar::new(0);
        if let Ok(style) = ProgressStyle::with_template(
            "{spinner} slam [{bar:40}] {pos}/{len} frames {per_sec} eta {eta}",
        ) {
            pb.set_style(style.progress_chars("=> "));
        }
        pb
    });
    let opts = OfflineOptions {
        frame_step: usize::try_from(args.step).unwrap_or(usize::MAX),
        max_frames: args.max_frames,
    };
    let dataset_frames = ds.frames.len();
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM] {
        // Order matters: the second signal finds the flag set and exits.
        signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())?;
        signal_hook::flag::register(sig, stop.clone())?;
    }
    eprintln!(
        "viwo: SLAM + {mode} filter over {} of the {dataset_frames} frames of {} \
         (Ctrl-C stops and keeps what was done)",
        dataset_frames
            .div_ceil(opts.frame_step.max(1))
            .min(opts.max_frames.unwrap_or(usize::MAX)),
        dir.display()
    );
    let t0 = clock.now_ns();
    let result = offline::run(
        &mut ds,
        &SensorStreams {
            imu: &imu,
            wheel: &wheel,
        },
        &mut slam,
        &fusion,
        mode,
        &opts,
        &mut |done, total| {
            if let Some(pb) = &bar {
                pb.set_length(total as u64);
                pb.set_position(done as u64);
            }
            if stop.load(Ordering::Relaxed) {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        },
    )
    .with_context(|| format!("running the SLAM over {}", dir.display()))?;
    let wall_s = clock.secs_since(t0);
    if let Some(pb) = &bar {
        pb.finish_and_clear();
    }
    if result.interrupted {
        eprintln!(
            "viwo: interrupted after {} frames: writing the outputs{} of those",
            result.frames.len(),
            if args.map.is_some() {
                " and the map"
            } else {
                ""
            }
        );
    }
    if args.map.is_some() {
        slam.save()?;
    }

    viwo_slam::map::write_tum(&args.out, &result.slam_trajectory)?;
    if let Some(p) = &args.fused {
        viwo_slam::map::write_tum(p, &result.fused_trajectory)?;
    }
    if let Some(p) = &args.keyframes {
        viwo_slam::map::write_tum(p, &result.keyframes)?;
    }
    if let Some(p) = &args.frame_log {
        write_frame_log(p, &result)?;
    }

    let gt_path = match &args.gt {
        Some(p) => Some(p.clone()),
        None => Some(ds.file("groundtruth.txt")).filter(|p| p.is_file()),
    };
    let gt = gt_path
        .as_ref()
        .map(|p| viwo_eval::io::read_tum(p).with_context(|| format!("reading {}", p.display())))
        .transpose()?;
    let mut out = std::io::stdout().lock();
    let localization = slam.config().mode == SlamMode::Localization;
    summary(
        &mut out,
        args,
        &result,
        dataset_frames,
        wall_s,
        localization,
        gt.as_ref().zip(gt_path.as_deref()),
    )?;
    if let Some(m) = &args.map
        && !localization
    {
        let db = slam.db();
        writeln!(
            out,
            "map: {} ({} keyframes, {} links; `viwo map info` for more)",
            m.display(),
            db.nodes()?.len(),
            db.links()?.len()
        )?;
    }
    Ok(if result.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

fn summary(
    out: &mut impl Write,
    args: &EvalSlamArgs,
    r: &OfflineRun,
    dataset_frames: usize,
    wall_s: f64,
    localization: bool,
    gt: Option<(&Trajectory, &Path)>,
) -> Result<()> {
    let s = &r.stats;
    let pct = |n: u64| 100.0 * n as f64 / s.frames.max(1) as f64;
    writeln!(
        out,
        "{}: {} poses ({}), from {} of the {} frames of {}",
        args.out.display(),
        r.slam_trajectory.len(),
        r.mode,
        r.frames.len(),
        dataset_frames,
        args.dataset.display()
    )?;
    writeln!(
        out,
        "frames: {}, tracked {} ({:.1} %), lost {}, relocalizations {}, recovered by \
         descriptor matching {}, by dense alignment {}, placed by dense alignment alone {}, \
         by depth on the floor {}",
        s.frames,
        s.tracked,
        pct(s.tracked),
        s.lost,
        s.relocalizations,
        s.recoveries,
        s.dense_recoveries,
        s.dense_tracked,
        s.depth_tracked
    )?;
    writeln!(
        out,
        "keyframes: {}; loops: {} hypotheses, {} verified, {} accepted; proximity links {}; \
         links gated {}, rejected by the optimizer {}",
        s.keyframes,
        s.loop_hypotheses,
        s.loops_verified,
        s.loops_accepted,
        s.proximity_accepted,
        s.links_gated,
        s.links_rejected_by_optimizer
    )?;
    writeln!(
        out,
        "filter: visual poses accepted {}, rejected {}",
        r.visual_accepted, r.visual_rejected
    )?;
    writeln!(
        out,
        "time: SLAM {:.2} ms/frame mean, {:.2} ms p95; whole run {:.2} s ({:.1} frames/s, \
         with image decoding and the filter)",
        mean(&r.frame_ms),
        percentile(&r.frame_ms, 0.95),
        wall_s,
        r.frames.len() as f64 / wall_s.max(1e-9)
    )?;
    let Some((gt, gt_path)) = gt else {
        writeln!(out, "APE: no ground truth (give --gt GT.tum)")?;
        return Ok(());
    };
    writeln!(
        out,
        "APE w.r.t. translation (m) against {}:",
        gt_path.display()
    )?;
    for (name, traj) in [
        ("slam", &r.slam_trajectory),
        ("fused", &r.fused_trajectory),
        ("keyframes", &r.keyframes),
    ] {
        if name == "keyframes" && localization {
            // The keyframes are the saved map's, from another run.
            continue;
        }
        let res = if args.camera.is_some() {
            // TUM's evaluate_ate.py pairs stamps up to 20 ms apart (colour and depth,
            // hence estimate and ground truth, are up to that far apart).
            viwo_eval::metrics::evaluate_ape_translation_se3_or_origin_sync(
                gt,
                &trajectory(name, traj),
                &viwo_eval::metrics::SyncOptions {
                    max_diff: 0.02,
                    offset: 0.0,
                },
            )
            .map_err(anyhow::Error::from)
        } else {
            ape(gt, &trajectory(name, traj))
        };
        match res {
            Ok((a, how)) => writeln!(
                out,
                "  {name:<10} rmse {:.4}  mean {:.4}  median {:.4}  max {:.4}  ({} pairs, {how} aligned)",
                a.stats.rmse,
                a.stats.mean,
                a.stats.median,
                a.stats.max,
                a.errors.len()
            )?,
            Err(e) => writeln!(out, "  {name:<10} not computed: {e:#}")?,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_are_the_three_closed_loop_ones() {
        assert_eq!(parse_mode("viwo"), Ok(Mode::Viwo));
        assert_eq!(parse_mode("vo+wheel"), Ok(Mode::VoWheel));
        assert_eq!(parse_mode("vo"), Ok(Mode::Vo));
        assert!(
            parse_mode("vo+imu")
                .unwrap_err()
                .contains("vo, vo+wheel or viwo")
        );
        assert!(parse_mode("lidar").is_err());
    }

    #[test]
    fn slam_config_from_a_section_or_a_whole_file_with_key_paths() {
        let load = |p: &Path| read_slam_config(p).and_then(|(c, pre)| validated(c, pre, p));
        let dir = tempfile::tempdir().unwrap();
        let whole = dir.path().join("slam.toml");
        std::fs::write(&whole, "max_rate_hz = 10.0\n[tracking]\nmin_inliers = 20\n").unwrap();
        let c = load(&whole).unwrap();
        assert_eq!(c.max_rate_hz, 10.0);
        assert_eq!(c.tracking.min_inliers, 20);

        let daemon = dir.path().join("viwod.toml");
        std::fs::write(&daemon, "[imu]\nport = \"x\"\n[slam]\ncloud_step_px = 4\n").unwrap();
        assert_eq!(load(&daemon).unwrap().cloud_step_px, 4);

        let bad = dir.path().join("bad.toml");
        std::fs::write(
            &bad,
            "[slam]\nmax_rate_hz = -1.0\n[slam.memory]\nstm_size = 0\n",
        )
        .unwrap();
        let e = format!("{:#}", load(&bad).unwrap_err());
        assert!(
            e.contains("slam.max_rate_hz") && e.contains("slam.memory.stm_size"),
            "{e}"
        );

        let typo = dir.path().join("typo.toml");
        std::fs::write(&typo, "[slam]\nmax_rate = 5.0\n").unwrap();
        let e = format!("{:#}", load(&typo).unwrap_err());
        assert!(e.contains("max_rate") && e.contains("line 2"), "{e}");
    }
}
