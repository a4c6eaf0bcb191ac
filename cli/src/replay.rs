//! `viwo replay FILE [--rate X] [--loop]` (the log back onto the bus), `viwo replay FILE
//! --view [ADDR:PORT]` (the log to Foxglove clients, as the live view serves a robot) and
//! `viwo replay --pipeline FILE` (offline through the daemon's filter and SLAM).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use viwo_bus::{Bus, CameraInfo, ColorFormat, ImuSample, RgbdFrame, WheelSample};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_record::reader::LogFile;
use viwo_record::ros;

use crate::log_samples::{frame_size, read_samples};

/// `viwo replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The MCAP log.
    file: PathBuf,
    /// Speed factor (2 = twice as fast).
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Start over at the end.
    #[arg(long = "loop")]
    looping: bool,
    /// Run the daemon's filter over the log as fast as possible instead of publishing.
    #[arg(long)]
    pub pipeline: bool,
    /// With --pipeline: the daemon config whose [fusion] to use.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// With --pipeline: write the filter output as TUM.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// With --pipeline, a log with camera frames: write the replayed SLAM's
    /// `T_map_base` per frame as TUM.
    #[arg(long, value_name = "FILE", requires = "pipeline")]
    slam_out: Option<PathBuf>,
    /// With --pipeline: save the replayed SLAM's map (SQLite) here.
    #[arg(long, value_name = "MAP.db", requires = "pipeline")]
    map: Option<PathBuf>,
    /// With --pipeline: only the filter, not the SLAM, even if the log has frames.
    #[arg(long, requires = "pipeline")]
    no_slam: bool,
    /// Serve the log to Foxglove clients on ADDR:PORT at the recorded pace (× --rate)
    /// instead of publishing it on the bus, as `viwod --view` serves a robot (without a
    /// value 127.0.0.1:8765). Scrubbing back and forth stays Foxglove's, with the file.
    #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1, conflicts_with = "pipeline",
          default_missing_value = viwo_view::DEFAULT_LISTEN)]
    pub view: Option<String>,
}

/// `viwo replay`: onto the bus, or with `--pipeline` offline.
pub fn run(ns: &str, a: ReplayArgs, stop: impl FnOnce() -> Result<Arc<AtomicBool>>) -> Result<()> {
    if a.pipeline {
        let args = PipelineArgs {
            config: a.config,
            out: a.out,
            slam_out: a.slam_out,
            map: a.map,
            no_slam: a.no_slam,
        };
        pipeline(&a.file, &args)
    } else if let Some(addr) = &a.view {
        serve(&a.file, addr, a.rate, a.looping, &*stop()?)
    } else {
        replay(ns, &a.file, a.rate, a.looping, stop()?)
    }
}

/// The live view's name for a field-log topic, where the two differ (so that the layout
/// made for the live view, `view/foxglove-layout.json`, shows a log too).
fn view_topic(log_topic: &str) -> &str {
    match log_topic {
        "/odom_combined" => viwo_view::topics::ODOM,
        "/viwo/visual_pose" => viwo_view::topics::SLAM_POSE,
        "/imu" => viwo_view::topics::IMU,
        t => t,
    }
}

/// `viwo replay FILE --view ADDR:PORT`: every message of the log, as logged (its own
/// schemas and encodings), to Foxglove WebSocket clients at the recorded pace.
fn serve(path: &Path, addr: &str, rate: f64, looping: bool, stop: &AtomicBool) -> Result<()> {
    if !(rate > 0.0 && rate.is_finite()) {
        bail!("--rate must be > 0, got {rate}");
    }
    let log = LogFile::open(path)?;
    let mut server = viwo_view::ViewServer::start(addr, 4096, "viwo replay", &[])
        .with_context(|| format!("serving {}", path.display()))?;
    eprintln!(
        "serving {} on ws://{addr} (port {}; open it in Foxglove)",
        path.display(),
        server.port()
    );
    // Advertised at once where the summary lists them; the rest as they come.
    let mut refused = std::collections::HashSet::new();
    let summary = log.summary_channels();
    let listed = summary.len();
    for (topic, message_encoding, schema_name, schema_encoding, schema) in summary {
        let def = viwo_view::ChannelDef {
            topic: view_topic(&topic).to_string(),
            message_encoding,
            schema_name,
            schema_encoding,
            schema,
        };
        if let Err(e) = server.add_channel(&def) {
            eprintln!("{}: {topic} not served: {e}", path.display());
            refused.insert(def.topic);
        }
    }
    let clock = MonotonicClock::new();
    // Nobody watching, nothing to show: the log starts when the first client is there
    // (and has had a second to subscribe its panels).
    eprintln!("{listed} channels; waiting for a client (Ctrl-C to stop)");
    while server.clients() == 0 {
        if stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_secs(1));
    let mut pass = 0u64;
    loop {
        pass += 1;
        let t_start = clock.now_ns();
        let mut t_log0: Option<u64> = None;
        let mut sent = 0u64;
        for m in log.messages()? {
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            let topic = view_topic(m.topic());
            if refused.contains(topic) {
                continue;
            }
            if !server.has_channel(topic) {
                let (name, enc, data) = m.schema();
                let def = viwo_view::ChannelDef {
                    topic: topic.to_string(),
                    message_encoding: m.message_encoding().to_string(),
                    schema_name: name.to_string(),
                    schema_encoding: enc.to_string(),
                    schema: data.to_vec(),
                };
                if let Err(e) = server.add_channel(&def) {
                    eprintln!("{}: {topic} not served: {e}", path.display());
                    refused.insert(topic.to_string());
                    continue;
                }
            }
            let t = m.log_time_ns();
            let t0 = *t_log0.get_or_insert(t);
            clock.sleep_until_ns(t_start + (t.saturating_sub(t0) as f64 / rate) as u64);
            server.log(topic, t, m.data(), None);
            sent += 1;
        }
        eprintln!(
            "served {sent} messages in {:.2} s to {} client(s), pass {pass}",
            clock.secs_since(t_start),
            server.clients()
        );
        if !looping {
            // Stopping the server drops what its client queues still hold: the last
            // messages logged are on their way. A second lets them arrive.
            let t_end = clock.now_ns() + LINGER_NS;
            while clock.now_ns() < t_end && server.clients() > 0 && !stop.load(Ordering::Relaxed) {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            return Ok(());
        }
    }
}

/// How long `viwo replay --view` keeps serving after the log's last message, so that the
/// clients' queues drain before the server closes them.
const LINGER_NS: u64 = 1_000_000_000;

/// `viwo replay FILE`: publishes what the log's sensors published — IMU and wheel
/// samples, camera frames and camera_info — back onto the bus at the recorded pace
/// (× `rate`), optionally in a loop, so the daemon's consumers (a viwod without devices,
/// `viwo echo|hz|snapshot`, other processes) see the run again. Samples keep their
/// recorded stamps. One pass over the file per loop: frames are never all decoded at once.
fn replay(ns: &str, path: &Path, rate: f64, looping: bool, stop: Arc<AtomicBool>) -> Result<()> {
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

/// What `viwo replay --pipeline` writes and runs.
#[derive(Debug, Clone, Default)]
struct PipelineArgs {
    /// The daemon config whose [fusion], [slam] and [tf] to use.
    config: Option<PathBuf>,
    /// The filter output (odom frame, every IMU sample), TUM.
    out: Option<PathBuf>,
    /// The SLAM's `T_map_base` per camera frame, TUM.
    slam_out: Option<PathBuf>,
    /// Save the replayed SLAM map here.
    map: Option<PathBuf>,
    /// Only the filter, even when the log has camera frames.
    no_slam: bool,
}

/// `viwo replay --pipeline FILE`: runs the daemon's filter over the log as fast as
/// possible, deterministically (same input order every time: the log's), and compares
/// with the live run's `/odom_combined` when the log has it. When the log has camera
/// frames, then runs the SLAM ⇄ filter closed loop over them too
/// ([`crate::replay_slam`]).
fn pipeline(path: &Path, args: &PipelineArgs) -> Result<()> {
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
