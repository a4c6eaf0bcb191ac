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

/// `viwo log info FILE`: topics, counts, rates, duration (like `mcap info`).
pub fn info(path: &Path) -> Result<()> {
    let log = LogFile::open(path)?;
    let info = log.info()?;
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "file:     {} ({:.1} MB, {})",
        path.display(),
        info.size as f64 / 1e6,
        if info.complete {
            "complete"
        } else {
            "cut short: `viwo log recover` makes it complete"
        }
    )?;
    let Some((first, last)) = info.span_ns() else {
        if !info.complete {
            bail!(
                "{}: not an MCAP log, or damaged from its first record",
                path.display()
            );
        }
        writeln!(out, "no messages")?;
        return Ok(());
    };
    let dur = (last - first) as f64 / 1e9;
    writeln!(
        out,
        "duration: {dur:.3} s  (log time {:.3} .. {:.3} s, host monotonic)",
        first as f64 / 1e9,
        last as f64 / 1e9
    )?;
    writeln!(out, "messages: {}", info.messages())?;
    writeln!(
        out,
        "{:<30} {:<38} {:>9} {:>10} {:>10}",
        "TOPIC", "SCHEMA", "COUNT", "RATE Hz", "MB"
    )?;
    for (topic, t) in &info.topics {
        let span = (t.last_ns - t.first_ns) as f64 / 1e9;
        let rate = if t.count > 1 && span > 0.0 {
            (t.count - 1) as f64 / span
        } else {
            0.0
        };
        writeln!(
            out,
            "{topic:<30} {:<38} {:>9} {rate:>10.2} {:>10.2}",
            t.schema,
            t.count,
            t.bytes as f64 / 1e6
        )?;
    }
    Ok(())
}

/// `viwo log recover FILE`.
pub fn recover(path: &Path) -> Result<()> {
    let r = viwo_record::recover(path)?;
    if r.was_complete {
        println!(
            "{}: was complete; rewritten with {} messages",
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
    use crate::replay_slam::{CAMERA_INFO_TOPIC, COLOR_TOPIC, DEPTH_TOPIC};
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
        let mut color: Option<(u64, Vec<u8>)> = None;
        let mut depth: Option<(u64, Vec<u8>)> = None;
        for m in log.messages()? {
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            let topic = m.topic();
            let wanted = matches!(
                topic,
                "/viwo/imu" | "/viwo/wheel" | COLOR_TOPIC | DEPTH_TOPIC | CAMERA_INFO_TOPIC
            );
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
                CAMERA_INFO_TOPIC => {
                    if let Ok(c) = ros::decode_camera_info(m.data()) {
                        info_pub.publish(&CameraInfo { fps, ..c })?;
                    }
                }
                _ => {
                    let Ok(im) = ros::decode_image(m.data()) else {
                        continue;
                    };
                    let slot = if topic == COLOR_TOPIC {
                        &mut color
                    } else {
                        &mut depth
                    };
                    *slot = Some((im.t_ns, im.data.to_vec()));
                    if let (Some((tc, c)), Some((td, d))) = (&color, &depth)
                        && tc == td
                        && let Some((w, h)) = frame_size(c.len(), d.len(), &s.camera)
                    {
                        n_frames += 1;
                        frame_pub.publish_in_place(|f| {
                            f.seq = n_frames;
                            f.t_host_ns = *tc;
                            f.t_rx_ns = t;
                            f.t_device_ns = *tc;
                            f.color_format = ColorFormat::Rgb8 as u32;
                            f.depth_scale_m = ros::DEPTH_UNIT_M as f32;
                            f.flags = RgbdFrame::HAS_COLOR | RgbdFrame::HAS_DEPTH;
                            let (rgb, dep) = f.images_mut(w, h);
                            rgb.copy_from_slice(&c[..rgb.len()]);
                            for (v, b) in dep.iter_mut().zip(d.chunks_exact(2)) {
                                *v = u16::from_le_bytes([b[0], b[1]]);
                            }
                        })?;
                        color = None;
                        depth = None;
                    }
                }
            }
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

/// Width and height of a logged frame whose color has `rgb` bytes and depth `depth`
/// bytes: camera_info's, if they match it and fit a bus frame.
fn frame_size(
    rgb: usize,
    depth: usize,
    cam: &crate::replay_slam::CameraScan,
) -> Option<(u32, u32)> {
    let c = cam.info.as_ref()?;
    let n = c.width as usize * c.height as usize;
    let fits = c.width as usize <= MAX_IMAGE_WIDTH && c.height as usize <= MAX_IMAGE_HEIGHT;
    (fits && rgb == 3 * n && depth == 2 * n).then_some((c.width, c.height))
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
            let _ = filter.push_wheel(&viwod::fusion_thread::wheel_input(&s.wheel[*i].1));
        } else if let Ok(Some(o)) = filter.push_imu(&viwod::fusion_thread::imu_input(&s.imu[*i].1))
        {
            outputs.push(viwod::fusion_thread::odometry_msg(
                &o,
                outputs.len() as u64 + 1,
            ));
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
            .map(|(_, v)| viwod::fusion_thread::imu_input(v))
            .collect(),
        wheel: s
            .wheel
            .iter()
            .map(|(_, v)| viwod::fusion_thread::wheel_input(v))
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
