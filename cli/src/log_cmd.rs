//! `viwo log info|recover FILE` and `viwo replay FILE [--rate X] [--loop] [--pipeline]`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use viwo_bus::{
    Bus, CameraInfo, ColorFormat, ImuSample, MAX_IMAGE_HEIGHT, MAX_IMAGE_WIDTH, RgbdFrame,
    WheelSample,
};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_record::reader::LogFile;
use viwo_record::ros;

/// `viwo log info PATH [--config FILE]`: topics, counts, rates, MB and MB/h (like `mcap
/// info`) of one log file (with its camera twin) or of every file in a log directory;
/// for a directory also how many hours of each class the configured caps keep at the
/// measured rates.
pub fn info(path: &Path, config: Option<&Path>) -> Result<()> {
    use viwo_record::log::{core_of_camera, is_camera_file};
    let mut out = std::io::stdout().lock();
    let files = if path.is_dir() {
        let mut v: Vec<PathBuf> = std::fs::read_dir(path)
            .with_context(|| format!("log directory {}", path.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            // a camera file is read with its core file; an orphan (its core file
            // deleted by hand) on its own
            .filter(|p| !is_camera_file(p) || !core_of_camera(p).is_some_and(|c| c.exists()))
            .collect();
        v.sort();
        if v.is_empty() {
            bail!("{}: no .mcap files", path.display());
        }
        v
    } else {
        vec![path.to_path_buf()]
    };
    let mut topics: std::collections::BTreeMap<String, viwo_record::reader::TopicInfo> =
        Default::default();
    let (mut size, mut span_s, mut incomplete) = (0u64, 0.0f64, Vec::new());
    let (mut first, mut last) = (u64::MAX, 0u64);
    for (i, f) in files.iter().enumerate() {
        if files.len() > 1 {
            eprint!("\rreading {} of {} files ...", i + 1, files.len());
        }
        let log = LogFile::open(f)?;
        let info = log.info()?;
        size += info.size;
        if !info.complete {
            incomplete.push(f.clone());
        }
        if let Some((a, b)) = info.span_ns() {
            span_s += (b - a) as f64 / 1e9;
            first = first.min(a);
            last = last.max(b);
        }
        for (name, t) in info.topics {
            let e = topics
                .entry(name)
                .or_insert_with(|| viwo_record::reader::TopicInfo {
                    schema: t.schema.clone(),
                    first_ns: t.first_ns,
                    ..Default::default()
                });
            e.count += t.count;
            e.bytes += t.bytes;
            e.first_ns = e.first_ns.min(t.first_ns);
            e.last_ns = e.last_ns.max(t.last_ns);
        }
        if files.len() == 1 {
            let twin = log
                .camera_path()
                .map(|p| format!(" + {}", p.display()))
                .unwrap_or_default();
            writeln!(
                out,
                "file:     {}{twin} ({:.1} MB, {})",
                f.display(),
                info.size as f64 / 1e6,
                if info.complete {
                    "complete"
                } else {
                    "cut short: `viwo log recover` makes it complete"
                }
            )?;
        }
    }
    if files.len() > 1 {
        eprintln!();
        writeln!(
            out,
            "directory: {} ({} logs, {:.1} MB{})",
            path.display(),
            files.len(),
            size as f64 / 1e6,
            if incomplete.is_empty() {
                String::new()
            } else {
                format!(
                    "; {} cut short, `viwo log recover` makes them complete",
                    incomplete.len()
                )
            }
        )?;
    }
    if topics.is_empty() {
        if !incomplete.is_empty() {
            bail!(
                "{}: not an MCAP log, or damaged from its first record",
                path.display()
            );
        }
        writeln!(out, "no messages")?;
        return Ok(());
    }
    writeln!(
        out,
        "duration: {span_s:.3} s logged  (log time {:.3} .. {:.3} s, host monotonic)",
        first as f64 / 1e9,
        last as f64 / 1e9
    )?;
    writeln!(
        out,
        "messages: {}",
        topics.values().map(|t| t.count).sum::<u64>()
    )?;
    writeln!(
        out,
        "{:<40} {:<36} {:>9} {:>9} {:>10} {:>9}",
        "TOPIC", "SCHEMA", "COUNT", "RATE Hz", "MB", "MB/h"
    )?;
    let per_h = |bytes: u64| {
        if span_s > 0.0 {
            bytes as f64 / 1e6 / (span_s / 3600.0)
        } else {
            0.0
        }
    };
    let (mut cam_bytes, mut core_bytes) = (0u64, 0u64);
    for (topic, t) in &topics {
        let rate = if t.count > 1 && span_s > 0.0 {
            t.count as f64 / span_s
        } else {
            0.0
        };
        if viwo_record::compressed::plane_of(topic).is_some() {
            cam_bytes += t.bytes;
        } else {
            core_bytes += t.bytes;
        }
        writeln!(
            out,
            "{topic:<40} {:<36} {:>9} {rate:>9.2} {:>10.2} {:>9.1}",
            t.schema,
            t.count,
            t.bytes as f64 / 1e6,
            per_h(t.bytes)
        )?;
    }
    // On disk the classes are their files (MCAP chunks are compressed): split the file
    // sizes by class.
    let (mut core_disk, mut cam_disk) = (0u64, 0u64);
    for f in &files {
        let len = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
        if is_camera_file(f) {
            cam_disk += len(f);
        } else {
            core_disk += len(f);
            if let Some(t) = viwo_record::log::camera_twin(f).filter(|t| t.exists()) {
                cam_disk += len(&t);
            }
        }
    }
    writeln!(
        out,
        "on disk: core {:.1} MB/h (payload {:.1} MB/h), camera {:.1} MB/h (payload {:.1} MB/h), \
         {:.2} MB/s in all",
        per_h(core_disk),
        per_h(core_bytes),
        per_h(cam_disk),
        per_h(cam_bytes),
        if span_s > 0.0 {
            (core_disk + cam_disk) as f64 / 1e6 / span_s
        } else {
            0.0
        }
    )?;
    let cfg = match config {
        Some(p) => viwod::Config::load(p, viwod::Mode::Sim)?.log,
        None => viwo_record::LogConfig::default(),
    };
    if cfg.max_total_mib > 0.0 && span_s > 0.0 {
        let mb = |mib: f64| mib * 1024.0 * 1024.0 / 1e6;
        let cam_cap = mb(cfg.camera_max_total_mib);
        // with camera files the camera fills its share; without, the core has it all
        let core_cap = if cam_disk > 0 {
            mb(cfg.max_total_mib) - cam_cap
        } else {
            mb(cfg.max_total_mib)
        };
        let hours = |cap_mb: f64, per_h: f64| {
            if per_h > 0.0 {
                format!("{:.1} h", cap_mb / per_h)
            } else {
                "unbounded".to_string()
            }
        };
        writeln!(
            out,
            "at these rates the caps (max_total_mib {}, camera_max_total_mib {}{}) keep: \
             core {}, camera {}",
            cfg.max_total_mib,
            cfg.camera_max_total_mib,
            if config.is_some() {
                ""
            } else {
                ", the defaults"
            },
            hours(core_cap, per_h(core_disk)),
            hours(cam_cap, per_h(cam_disk)),
        )?;
    }
    Ok(())
}

/// `viwo log compress IN --out-dir DIR [--config FILE]`: rewrites a log (with its
/// camera file) as the recorder writes it with `camera_format = "compressed"`: the raw
/// camera images as JPEG colour and PNG depth at `[log]`'s `camera_max_hz` and
/// `jpeg_quality`, into their own camera file; every other message copied as it is
/// (log and publish times kept). Shrinks an old raw log, and gives the compressed twin
/// of the same run for comparing replays.
pub fn compress(input: &Path, out_dir: &Path, config: Option<&Path>) -> Result<()> {
    use viwo_record::cdr::CdrWriter;
    use viwo_record::compressed::{self as images, FramePairer, FrameView, ImageEncoder};
    use viwo_record::recorder::{channel_of, channels};
    let mut cfg = match config {
        Some(p) => viwod::Config::load(p, viwod::Mode::Sim)?.log,
        None => viwo_record::LogConfig::default(),
    };
    cfg.camera_format = viwo_record::log::CameraFormat::Compressed;
    let log = LogFile::open(input)?;
    let scan = read_samples(&log)?.camera;
    let size = frame_size(&scan);
    let wall_s = viwo_core::time::wall_clock_unix_s();
    let mut w = viwo_record::LogWriter::new(cfg.clone(), out_dir, wall_s)?;
    let mut enc = ImageEncoder::new();
    let mut gate = viwo_record::log::RateGate::new(cfg.camera_max_hz);
    let mut cdr = CdrWriter::new();
    let mut pairer = FramePairer::new();
    let (mut copied, mut frames, mut kept, mut bad, mut unknown) = (0u64, 0u64, 0u64, 0u64, 0u64);
    for m in log.messages()? {
        let m = m.as_logged();
        if images::plane_of(m.topic).is_none() {
            match channel_of(m.topic) {
                Some(ch) => {
                    w.write(ch, m.log_time_ns, m.publish_time_ns, m.data)?;
                    copied += 1;
                }
                None => unknown += 1,
            }
            continue;
        }
        let Some((width, height)) = size else {
            bad += 1;
            continue;
        };
        let tc = match pairer.push(m.topic, m.data, width, height) {
            Ok(Some(t)) => t,
            Ok(None) => continue,
            Err(_) => {
                bad += 1;
                continue;
            }
        };
        frames += 1;
        if !gate.pass(tc) {
            continue;
        }
        let f = FrameView {
            t_ns: tc,
            width,
            height,
            depth_scale_m: ros::DEPTH_UNIT_M as f32,
            rgb: pairer.rgb(),
            depth: pairer.depth(),
        };
        cdr.reset();
        enc.color(&f, cfg.jpeg_quality, &mut cdr)?;
        w.write(&channels::COLOR_JPEG, m.log_time_ns, tc, cdr.bytes())?;
        cdr.reset();
        enc.depth(&f, &mut cdr)?;
        w.write(&channels::DEPTH_PNG, m.log_time_ns, tc, cdr.bytes())?;
        kept += 1;
    }
    w.finish()?;
    let in_mb: u64 = std::iter::once(log.path())
        .chain(log.camera_path())
        .map(|p| std::fs::metadata(p).map_or(0, |m| m.len()))
        .sum();
    let out_mb: u64 = w
        .finished_files()
        .iter()
        .map(|p| std::fs::metadata(p).map_or(0, |m| m.len()))
        .sum();
    println!(
        "{} ({:.1} MB) → {} files in {} ({:.1} MB): {copied} messages copied, {kept} of {frames} \
         RGB-D frames compressed (camera_max_hz {}, jpeg_quality {})",
        input.display(),
        in_mb as f64 / 1e6,
        w.finished_files().len(),
        out_dir.display(),
        out_mb as f64 / 1e6,
        cfg.camera_max_hz,
        cfg.jpeg_quality
    );
    for f in w.finished_files() {
        println!("  {}", f.display());
    }
    if bad + unknown > 0 {
        eprintln!(
            "{}: {bad} camera images could not be decoded (or had no camera_info) and \
             {unknown} messages on topics the recorder does not write were left out",
            input.display()
        );
    }
    Ok(())
}

/// `viwo log recover FILE`: the file and, when it has one, its camera twin.
pub fn recover(path: &Path) -> Result<()> {
    recover_one(path)?;
    if let Some(twin) = viwo_record::log::camera_twin(path).filter(|t| t.exists()) {
        recover_one(&twin)?;
    }
    Ok(())
}

fn recover_one(path: &Path) -> Result<()> {
    let r = viwo_record::recover(path)?;
    if r.was_complete {
        println!(
            "{}: complete ({} messages); left as it is",
            path.display(),
            r.messages
        );
    } else {
        println!(
            "{}: recovered {} messages up to log time {:.3} s; the file is complete now",
            path.display(),
            r.messages,
            r.last_ns as f64 / 1e9
        );
        if let Some(o) = &r.original {
            println!(
                "{}: the original bytes, kept (what could not be read is in there); delete it once the recovered log reads well",
                o.display()
            );
        }
    }
    Ok(())
}

/// The native samples of a log, in log order.
#[derive(Debug, Default)]
pub struct Samples {
    /// IMU samples.
    pub imu: Vec<(u64, ImuSample)>,
    /// Wheel samples.
    pub wheel: Vec<(u64, WheelSample)>,
    /// The live filter's output (`/odom_combined`): (stamp ns, position, quaternion xyzw).
    pub odom: Vec<(u64, [f64; 3], [f64; 4])>,
    /// The live SLAM's camera poses (`/viwo/visual_pose`): (stamp ns, position, xyzw).
    pub visual: Vec<(u64, [f64; 3], [f64; 4])>,
    /// The simulator's truth of the IMU samples (`/viwo/sim_truth`): `T_world_base`.
    pub truth: Vec<(i64, nalgebra::Isometry3<f64>)>,
    /// The camera topics.
    pub camera: crate::replay_slam::CameraScan,
}

/// Reads the `/viwo/*` channels (every field of the bus samples) and `/odom_combined`.
pub fn read_samples(log: &LogFile) -> Result<Samples> {
    let path = log.path();
    let mut s = Samples::default();
    let mut bad = 0u64;
    let (mut first_ns, mut last_ns) = (u64::MAX, 0u64);
    let (n, clean) = log.for_each(|m| {
        first_ns = first_ns.min(m.log_time_ns);
        last_ns = last_ns.max(m.log_time_ns);
        match m.topic {
            "/viwo/imu" => match ros::decode_viwo_imu(m.data) {
                Ok(v) => s.imu.push((m.log_time_ns, v)),
                Err(_) => bad += 1,
            },
            "/viwo/wheel" => match ros::decode_viwo_wheel(m.data) {
                Ok(v) => s.wheel.push((m.log_time_ns, v)),
                Err(_) => bad += 1,
            },
            "/odom_combined" => match ros::decode_odometry_pose(m.data) {
                Ok(v) => s.odom.push(v),
                Err(_) => bad += 1,
            },
            "/viwo/visual_pose" => match ros::decode_visual_pose(m.data) {
                Ok(v) => s.visual.push(v),
                Err(_) => bad += 1,
            },
            "/viwo/sim_truth" => match ros::decode_truth(m.data) {
                Ok(t) if t.device == viwo_bus::DeviceKind::Imu as u8 => {
                    let pose = crate::replay_slam::truth_pose(&t);
                    s.truth.push((t.t_true_ns as i64, pose));
                }
                Ok(_) => {}
                Err(_) => bad += 1,
            },
            topic => s.camera.note(topic, m.data),
        }
    })?;
    if n == 0 && !clean {
        bail!(
            "{}: not an MCAP log, or damaged from its first record",
            path.display()
        );
    }
    if !clean {
        eprintln!(
            "{}: cut short (a crash or a full disk?): using the {n} messages of its first \
             {:.3} s (`viwo log recover` makes the file complete)",
            path.display(),
            last_ns.saturating_sub(first_ns) as f64 * 1e-9
        );
    }
    bad += s.camera.bad;
    if bad > 0 {
        eprintln!(
            "{}: {bad} messages could not be decoded and were skipped",
            path.display()
        );
    }
    Ok(s)
}

/// `viwo replay FILE`: publishes what the log's sensors published — IMU and wheel
/// samples, camera frames and camera_info — back onto the bus at the recorded pace
/// (× `rate`), optionally in a loop, so the daemon's consumers (a viwod without devices,
/// `viwo echo|hz|snapshot`, other processes) see the run again. Samples keep their
/// recorded stamps. One pass over the file per loop: frames are never all decoded at once.
pub fn replay(
    ns: &str,
    path: &Path,
    rate: f64,
    looping: bool,
    stop: Arc<AtomicBool>,
) -> Result<()> {
    use viwo_record::compressed::{self as images, topics};
    if !(rate > 0.0 && rate.is_finite()) {
        bail!("--rate must be > 0, got {rate}");
    }
    let log = LogFile::open(path)?;
    let s = read_samples(&log)?;
    let frames = s.camera.frames();
    if s.imu.is_empty() && s.wheel.is_empty() && frames.is_empty() {
        bail!(
            "{}: no /viwo/imu, /viwo/wheel or camera messages to replay",
            path.display()
        );
    }
    let bus = Bus::open(&format!("viwo-replay-{}", std::process::id()), ns)?;
    let imu_pub = bus.publisher::<ImuSample>()?;
    let wheel_pub = bus.publisher::<WheelSample>()?;
    let frame_pub = bus.publisher::<RgbdFrame>()?;
    let info_pub = bus.publisher::<CameraInfo>()?;
    // The camera's nominal rate, from the logged frames (camera_info does not log it).
    let fps = match (frames.first(), frames.last()) {
        (Some(a), Some(b)) if frames.len() > 1 && b > a => {
            ((frames.len() - 1) as f64 / ((b - a) as f64 * 1e-9)) as f32
        }
        _ => 0.0,
    };
    let clock = MonotonicClock::new();
    let mut pass = 0u64;
    loop {
        pass += 1;
        let t_start = clock.now_ns();
        let mut t_log0: Option<u64> = None;
        let (mut n_imu, mut n_wheel, mut n_frames) = (0u64, 0u64, 0u64);
        let mut pairer = viwo_record::compressed::FramePairer::new();
        let mut bad_images = 0u64;
        for m in log.messages()? {
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            let topic = m.topic();
            let wanted = matches!(topic, "/viwo/imu" | "/viwo/wheel" | topics::CAMERA_INFO)
                || images::plane_of(topic).is_some();
            if !wanted {
                continue;
            }
            let t = m.log_time_ns();
            let t0 = *t_log0.get_or_insert(t);
            clock.sleep_until_ns(t_start + (t.saturating_sub(t0) as f64 / rate) as u64);
            // Messages the first pass could not decode were counted there; skip them.
            match topic {
                "/viwo/imu" => {
                    if let Ok(v) = ros::decode_viwo_imu(m.data()) {
                        imu_pub.publish(&v)?;
                        n_imu += 1;
                    }
                }
                "/viwo/wheel" => {
                    if let Ok(v) = ros::decode_viwo_wheel(m.data()) {
                        wheel_pub.publish(&v)?;
                        n_wheel += 1;
                    }
                }
                topics::CAMERA_INFO => {
                    if let Ok(c) = ros::decode_camera_info(m.data()) {
                        info_pub.publish(&CameraInfo { fps, ..c })?;
                    }
                }
                _ => {
                    let Some((w, h)) = frame_size(&s.camera) else {
                        continue;
                    };
                    let tc = match pairer.push(topic, m.data(), w, h) {
                        Ok(Some(t)) => t,
                        Ok(None) => continue,
                        Err(_) => {
                            bad_images += 1;
                            continue;
                        }
                    };
                    n_frames += 1;
                    frame_pub.publish_in_place(|f| {
                        f.seq = n_frames;
                        f.t_host_ns = tc;
                        f.t_rx_ns = t;
                        f.t_device_ns = tc;
                        f.color_format = ColorFormat::Rgb8 as u32;
                        f.depth_scale_m = ros::DEPTH_UNIT_M as f32;
                        f.flags = RgbdFrame::HAS_COLOR | RgbdFrame::HAS_DEPTH;
                        let (rgb, dep) = f.images_mut(w, h);
                        rgb.copy_from_slice(&pairer.rgb()[..rgb.len()]);
                        dep.copy_from_slice(&pairer.depth()[..dep.len()]);
                    })?;
                }
            }
        }
        if bad_images > 0 {
            eprintln!(
                "{}: {bad_images} camera images could not be decoded and were skipped",
                path.display()
            );
        }
        eprintln!(
            "replayed {n_imu} imu, {n_wheel} wheel samples and {n_frames} camera frames in {:.2} s, pass {pass}",
            clock.secs_since(t_start)
        );
        if !looping {
            return Ok(());
        }
    }
}

/// Width and height of the logged frames: camera_info's, if they fit a bus frame.
fn frame_size(cam: &crate::replay_slam::CameraScan) -> Option<(u32, u32)> {
    let c = cam.info.as_ref()?;
    let fits = c.width > 0
        && c.height > 0
        && c.width as usize <= MAX_IMAGE_WIDTH
        && c.height as usize <= MAX_IMAGE_HEIGHT;
    fits.then_some((c.width, c.height))
}

/// What `viwo replay --pipeline` writes and runs.
#[derive(Debug, Clone, Default)]
pub struct PipelineArgs {
    /// The daemon config whose [fusion], [slam] and [tf] to use.
    pub config: Option<PathBuf>,
    /// The filter output (odom frame, every IMU sample), TUM.
    pub out: Option<PathBuf>,
    /// The SLAM's `T_map_base` per camera frame, TUM.
    pub slam_out: Option<PathBuf>,
    /// Save the replayed SLAM map here.
    pub map: Option<PathBuf>,
    /// Only the filter, even when the log has camera frames.
    pub no_slam: bool,
}

/// `viwo replay --pipeline FILE`: runs the daemon's filter over the log as fast as
/// possible, deterministically (same input order every time: the log's), and compares
/// with the live run's `/odom_combined` when the log has it. When the log has camera
/// frames, then runs the SLAM ⇄ filter closed loop over them too
/// ([`crate::replay_slam`]).
pub fn pipeline(path: &Path, args: &PipelineArgs) -> Result<()> {
    use viwod::{Config, Mode};
    let log = LogFile::open(path)?;
    let s = read_samples(&log)?;
    let frames = s.camera.frames();
    if s.imu.is_empty() {
        bail!(
            "{}: no /viwo/imu messages: nothing for the filter to run on",
            path.display()
        );
    }
    // A log of `viwod --sim` has the simulator's truth: its wheel geometry is [sim]'s.
    let mode = if s.truth.is_empty() {
        Mode::Hardware
    } else {
        Mode::Sim
    };
    let cfg = match &args.config {
        Some(p) => Config::load(p, mode)?,
        None => Config::default(),
    };
    let filter_cfg = cfg
        .fusion_filter(mode)
        .map_err(|e| anyhow::anyhow!("fusion config: {e}"))?;
    let out = args.out.as_ref();
    let mut filter = viwo_fusion::Fusion::new(&filter_cfg).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut events: Vec<(u64, u8, usize)> = s
        .imu
        .iter()
        .enumerate()
        .map(|(i, (t, _))| (*t, 1u8, i))
        .chain(s.wheel.iter().enumerate().map(|(i, (t, _))| (*t, 0u8, i)))
        .collect();
    // log order; at equal log times wheels first, as the fusion thread drains them first
    events.sort();
    let bar = indicatif::ProgressBar::new(events.len() as u64);
    let mut outputs: Vec<viwo_bus::Odometry> = Vec::with_capacity(s.imu.len());
    for (k, (_, kind, i)) in events.iter().enumerate() {
        if k % 10_000 == 0 {
            bar.set_position(k as u64);
        }
        if *kind == 0 {
            let _ = filter.push_wheel(&viwod::convert::wheel_input(&s.wheel[*i].1));
        } else if let Ok(Some(o)) = filter.push_imu(&viwod::convert::imu_input(&s.imu[*i].1)) {
            outputs.push(viwod::convert::odometry_msg(&o, outputs.len() as u64 + 1));
        }
    }
    bar.finish_and_clear();
    let mut digest = 0xcbf2_9ce4_8422_2325u64;
    for o in &outputs {
        for v in o.position_m.iter().chain(&o.orientation_xyzw) {
            digest = (digest ^ v.to_bits()).wrapping_mul(0x0100_0000_01b3);
        }
    }
    println!(
        "pipeline: {} imu + {} wheel samples → {} outputs, digest {digest:016x}",
        s.imu.len(),
        s.wheel.len(),
        outputs.len()
    );
    if let Some(out) = out {
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(out)
                .with_context(|| format!("cannot create {}", out.display()))?,
        );
        for o in &outputs {
            let [x, y, z] = o.position_m;
            let [qx, qy, qz, qw] = o.orientation_xyzw;
            writeln!(
                f,
                "{:.9} {x:.9} {y:.9} {z:.9} {qx:.9} {qy:.9} {qz:.9} {qw:.9}",
                o.t_host_ns as f64 / 1e9
            )?;
        }
        println!("wrote {}", out.display());
    }
    if !s.odom.is_empty() {
        let live: std::collections::HashMap<u64, ([f64; 3], [f64; 4])> =
            s.odom.iter().map(|(t, p, q)| (*t, (*p, *q))).collect();
        let (mut n, mut max_dp, mut max_da) = (0u64, 0.0f64, 0.0f64);
        for o in &outputs {
            if let Some((p, q)) = live.get(&o.t_host_ns) {
                let dp = (0..3)
                    .map(|i| (p[i] - o.position_m[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let dot: f64 = (0..4)
                    .map(|i| q[i] * o.orientation_xyzw[i])
                    .sum::<f64>()
                    .abs()
                    .min(1.0);
                max_dp = max_dp.max(dp);
                max_da = max_da.max(2.0 * dot.acos());
                n += 1;
            }
        }
        println!(
            "vs the live run: {n} common stamps, max position difference {:.6} m, max rotation difference {:.6}°{}",
            max_dp,
            max_da.to_degrees(),
            if frames.is_empty() {
                ""
            } else {
                " (the live filter also had the SLAM's poses; this replay of the filter alone has not)"
            }
        );
    }
    if frames.is_empty() || args.no_slam {
        if !frames.is_empty() {
            println!(
                "slam: {} RGB-D frames in the log, not replayed (--no-slam)",
                frames.len()
            );
        }
        return Ok(());
    }
    let replay = crate::replay_slam::SlamReplay {
        log: &log,
        cfg: &cfg,
        filter: filter_cfg,
        imu: s
            .imu
            .iter()
            .map(|(_, v)| viwod::convert::imu_input(v))
            .collect(),
        wheel: s
            .wheel
            .iter()
            .map(|(_, v)| viwod::convert::wheel_input(v))
            .collect(),
        truth: s.truth,
        live: s.visual,
        slam_out: args.slam_out.as_ref(),
        map: args.map.as_ref(),
    };
    replay.run(
        s.camera.info.as_ref(),
        frames,
        &mut std::io::stdout().lock(),
    )
}
