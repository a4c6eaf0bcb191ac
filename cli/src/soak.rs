//! `viwo soak`: runs `viwod --sim` (or watches a running daemon) for a duration and
//! prints a row per interval: the SLAM's and the fused pose's error (in the map:
//! map→odom · `odom_combined`) against the simulator's truth (when it is on the bus; aligned on the first `--align` seconds only,
//! so later drift and jumps show), the visual pose rate and age, the SLAM's frames,
//! loops and keyframes, the daemon's RSS and CPU, and the field log's size. Writes the
//! rows as CSV and a plot of error and RSS (SVG) with `--out`.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use viwo_bus::{
    Bus, DynamicTransform, FusionHealth, Odometry, SimTruth, SlamStatus, StaticTransform,
    VisualPoseMsg,
};
use viwo_core::tf::{TfTree, frames};
use viwo_core::time::{Clock, MonotonicClock};

/// `viwo soak` arguments.
#[derive(Debug, clap::Args)]
pub struct SoakArgs {
    /// How long to run, s.
    #[arg(long, value_name = "S", default_value_t = 600.0)]
    pub duration: f64,
    /// One row per this many seconds.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub interval: f64,
    /// Align the estimates to the truth on this first part of the run only, s.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub align: f64,
    /// Do not start viwod: watch the daemon already on the bus.
    #[arg(long)]
    pub attach: bool,
    /// With --attach: the process whose RSS and CPU to report (default: none).
    #[arg(long)]
    pub pid: Option<u32>,
    /// The viwod binary (default: the one beside this `viwo`, else `viwod` on PATH).
    #[arg(long, value_name = "FILE")]
    pub viwod: Option<PathBuf>,
    /// viwod's configuration file (default: the built-in `--sim` defaults).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The simulator's trajectory (a scripted run or a TUM file; written as `[sim]
    /// trajectory` into a config in --out when no --config is given, with `repeat =
    /// true` for a run that comes back to its start: loop-room, twin-rooms).
    #[arg(long, value_name = "RUN")]
    pub trajectory: Option<String>,
    /// Record the field log into DIR (viwod --log-dir); its size is reported.
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// Write soak.csv, soak.svg and viwod.log here.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Fail (exit 1) if any row's mean SLAM error exceeds this, m.
    #[arg(long, value_name = "M")]
    pub max_slam_mean: Option<f64>,
    /// Fail if any row's largest SLAM error exceeds this, m.
    #[arg(long, value_name = "M")]
    pub max_slam_max: Option<f64>,
    /// Fail if any row's mean error of the fused pose in the map exceeds this, m.
    #[arg(long, value_name = "M")]
    pub max_fused_mean: Option<f64>,
}

/// One row of the soak.
#[derive(Debug, Clone, Default)]
struct Row {
    t0_s: f64,
    t1_s: f64,
    slam_mean: f64,
    slam_max: f64,
    fused_mean: f64,
    fused_max: f64,
    visual_hz: f64,
    age_p50_ms: f64,
    age_max_ms: f64,
    visual_refused: u64,
    /// Of those, refused as too old (arrived behind the filter's lag window).
    visual_too_old: u64,
    processed: u64,
    skipped: u64,
    tracked: u64,
    lost: u64,
    loops: u64,
    proximity: u64,
    refused_links: u64,
    /// Keyframes in the map (the pose graph's nodes) at the row's end.
    keyframes: u64,
    /// Keyframes made in the row (graph reduction merges those on revisits).
    keyframes_made: u64,
    frame_ms_max: f64,
    rss_mib: f64,
    cpu_pct: f64,
    log_mb: f64,
    odom_step_mm: f64,
}

/// Truth positions in time order, for interpolation.
#[derive(Debug, Default)]
struct Truth {
    t: Vec<i64>,
    p: Vec<(Vector3<f64>, f64)>,
}

impl Truth {
    fn push(&mut self, m: &SimTruth) {
        let t = m.t_true_ns as i64;
        // Both simulated devices publish it; keep one sample per 5 ms, in order.
        if self.t.last().is_some_and(|&l| t < l + 5_000_000) {
            return;
        }
        self.t.push(t);
        self.p.push((Vector3::from(m.position_m), m.yaw_rad));
    }
    /// Base pose at `t` (position and yaw), if inside the samples.
    fn at(&self, t: i64) -> Option<Isometry3<f64>> {
        let k = self.t.partition_point(|&x| x < t);
        if k == 0 || k >= self.t.len() {
            return None;
        }
        let (t0, t1) = (self.t[k - 1], self.t[k]);
        if t1 - t0 > 100_000_000 {
            return None;
        }
        let s = (t - t0) as f64 / (t1 - t0) as f64;
        let (p0, y0) = self.p[k - 1];
        let (p1, y1) = self.p[k];
        let yaw = y0 + s * (y1 - y0);
        Some(Isometry3::from_parts(
            Translation3::from(p0 + s * (p1 - p0)),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        ))
    }
}

/// Estimate/truth position pairs of one stream, and the alignment once known.
#[derive(Debug, Default)]
struct Pairs {
    /// (time ns, estimate, truth)
    v: Vec<(i64, Vector3<f64>, Vector3<f64>)>,
    align: Option<(nalgebra::Matrix3<f64>, Vector3<f64>)>,
    /// Aligned by yaw and translation only (the first minute's path was a line).
    yaw_only: bool,
}

impl Pairs {
    fn errors(&self, from: i64, to: i64) -> Vec<f64> {
        let Some((r, t)) = self.align else {
            return Vec::new();
        };
        self.v
            .iter()
            .filter(|(ts, _, _)| *ts >= from && *ts < to)
            .map(|(_, e, g)| (r * e + t - g).norm())
            .collect()
    }
    fn try_align(&mut self, until: i64) {
        if self.align.is_some() {
            return;
        }
        let (x, y): (Vec<_>, Vec<_>) = self
            .v
            .iter()
            .filter(|(t, _, _)| *t < until)
            .map(|(_, e, g)| (*e, *g))
            .unzip();
        if x.len() < 10 {
            return;
        }
        // A first minute on a straight line (the twin rooms) leaves SE(3) alignment
        // without the roll about the line: both frames are gravity-aligned, so yaw and
        // translation align it.
        match viwo_eval::align::umeyama(&x, &y, false) {
            Ok(u) => self.align = Some((u.rotation, u.translation)),
            Err(viwo_eval::EvalError::DegenerateAlignment { .. }) => {
                if let Ok(u) = viwo_eval::align::align_yaw(&x, &y) {
                    self.align = Some((u.rotation, u.translation));
                    self.yaw_only = true;
                }
            }
            Err(_) => {}
        }
    }
}

/// `T_base_link_optical` from the static transforms (the camera mount).
fn mount(tf: &TfTree) -> Option<Isometry3<f64>> {
    tf.lookup(frames::BASE_LINK, frames::CAMERA_COLOR_OPTICAL_FRAME, 0)
        .ok()
}

/// RSS (MiB) and CPU time (s) of `pid`, from /proc.
fn proc_usage(pid: u32) -> Option<(f64, f64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kib: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may hold spaces) in parentheses.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // USER_HZ is 100 on every Linux this runs on.
    Some((rss_kib / 1024.0, ticks / 100.0))
}

fn dir_bytes(dir: &Path) -> u64 {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return 0;
    };
    rd.flatten()
        .map(|e| match e.metadata() {
            Ok(m) if m.is_dir() => dir_bytes(&e.path()),
            Ok(m) => m.len(),
            Err(_) => 0,
        })
        .sum()
}

fn viwod_binary(args: &SoakArgs) -> PathBuf {
    if let Some(p) = &args.viwod {
        return p.clone();
    }
    std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join("viwod")))
        .filter(|p| p.exists())
        .unwrap_or_else(|| PathBuf::from("viwod"))
}

fn start_viwod(args: &SoakArgs, ns: &str) -> Result<Child> {
    let bin = viwod_binary(args);
    let mut cmd = Command::new(&bin);
    cmd.arg("--sim").arg("--namespace").arg(ns);
    let mut config = args.config.clone();
    if config.is_none()
        && let Some(traj) = &args.trajectory
    {
        let dir = args
            .out
            .clone()
            .context("--trajectory without --config needs --out (the config is written there)")?;
        let path = dir.join("soak-viwod.toml");
        // A run that comes back to its start repeats for the whole soak (else it ends
        // at rest after one pass).
        let repeats = traj
            .parse::<viwo_sim::runs::ScriptedRun>()
            .is_ok_and(|r| r.path_repeating().is_some());
        std::fs::write(
            &path,
            format!("[sim]\ntrajectory = {traj:?}\nrepeat = {repeats}\n"),
        )
        .with_context(|| format!("writing {}", path.display()))?;
        config = Some(path);
    }
    if let Some(c) = &config {
        cmd.arg("--config").arg(c);
    }
    if let Some(d) = &args.log_dir {
        cmd.arg("--log-dir").arg(d);
    }
    let log = match &args.out {
        Some(d) => {
            let p = d.join("viwod.log");
            Stdio::from(
                std::fs::File::create(&p).with_context(|| format!("creating {}", p.display()))?,
            )
        }
        None => Stdio::null(),
    };
    cmd.stdout(Stdio::null()).stderr(log);
    cmd.spawn()
        .with_context(|| format!("starting {} --sim", bin.display()))
}

/// `viwo soak`.
pub fn soak(ns: &str, args: &SoakArgs, stop: Arc<AtomicBool>) -> Result<bool> {
    if !(args.duration > 0.0 && args.interval > 0.0 && args.align > 0.0) {
        bail!("--duration, --interval and --align must be > 0");
    }
    if let Some(d) = &args.out {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let mut child = if args.attach {
        None
    } else {
        Some(start_viwod(args, ns)?)
    };
    let pid = child.as_ref().map(Child::id).or(args.pid);
    let result = watch(ns, args, pid, &stop, &mut child);
    if let Some(c) = child.as_mut() {
        // SIGTERM: the daemon stops its threads and closes the log.
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(c.id().to_string())
            .status();
        let clock = MonotonicClock::new();
        let t0 = clock.now_ns();
        loop {
            if let Ok(Some(_)) = c.try_wait() {
                break;
            }
            if clock.now_ns() - t0 > 20_000_000_000 {
                eprintln!("viwod did not stop within 20 s of SIGTERM; killing it");
                let _ = c.kill();
                let _ = c.wait();
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    result
}

#[allow(clippy::too_many_lines)]
fn watch(
    ns: &str,
    args: &SoakArgs,
    pid: Option<u32>,
    stop: &AtomicBool,
    child: &mut Option<Child>,
) -> Result<bool> {
    let bus = Bus::open(&format!("viwo-soak-{}", std::process::id()), ns)
        .with_context(|| format!("opening the bus in namespace '{ns}'"))?;
    let truth_sub = bus.subscriber::<SimTruth>()?;
    let vis_sub = bus.subscriber::<VisualPoseMsg>()?;
    let odom_sub = bus.subscriber::<Odometry>()?;
    let status_sub = bus.subscriber::<SlamStatus>()?;
    let fusion_sub = bus.subscriber::<FusionHealth>()?;
    let tf_sub = bus.subscriber::<StaticTransform>()?;
    let dyn_sub = bus.subscriber::<DynamicTransform>()?;
    // The SLAM's map→odom (REP-105) by time: the fused pose in the map is T_map_odom ·
    // odom_combined, what a navigation stack localizes with.
    let mut map_odom: std::collections::VecDeque<(i64, Isometry3<f64>)> =
        std::collections::VecDeque::new();
    // The last output: seq, time, position and velocity in the odom frame.
    let mut last_odom: Option<(u64, i64, Vector3<f64>, Vector3<f64>)> = None;
    let mut odom_step_max = 0.0f64;
    // Outputs this reader missed (seq gaps: the soak fell behind, not the daemon).
    let mut odom_missed = 0u64;
    let clock = MonotonicClock::new();
    let start = clock.now_ns() as i64;
    let end = start + (args.duration * 1e9) as i64;
    let interval = (args.interval * 1e9) as i64;
    let align_until = start + (args.align * 1e9) as i64;
    let mut truth = Truth::default();
    // The static mounts (a bad one leaves the mount unknown; reported at the end).
    let mut tf = TfTree::new(Default::default());
    let mut cam_mount = None;
    let mut slam = Pairs::default();
    let mut fused = Pairs::default();
    // Visual poses waiting for the truth to pass their time: (t, T_map_camera).
    let mut pending: Vec<(i64, Isometry3<f64>)> = Vec::new();
    let mut ages: BTreeMap<i64, f64> = BTreeMap::new();
    let mut last_odom_t = 0i64;
    let mut status: Option<SlamStatus> = None;
    let mut status_at_row: Option<SlamStatus> = None;
    let mut fusion_refused = 0u64;
    let mut fusion_refused_at_row = 0u64;
    let mut fusion_too_old = 0u64;
    let mut fusion_too_old_at_row = 0u64;
    let mut frame_ms_max = 0.0f64;
    // When accepted links arrive: appearance loops, and loops or proximity links.
    let mut loop_gaps = LinkGaps::default();
    let mut link_gaps = LinkGaps::default();
    let mut cpu_at_row = pid.and_then(proc_usage).map_or(0.0, |u| u.1);
    let mut log_at_row = args.log_dir.as_deref().map_or(0, dir_bytes);
    let mut rows: Vec<Row> = Vec::new();
    let mut row_start = start;
    let mut ok = true;
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "soak {:.0} s, a row per {:.0} s, aligned on the first {:.0} s{}",
        args.duration,
        args.interval,
        args.align,
        pid.map_or(String::new(), |p| format!(", viwod pid {p}"))
    )?;
    writeln!(
        out,
        "| t (s) | SLAM err mean / max (m) | fused (map) err mean / max (m) | odom jump max (mm) | visual Hz | age p50 / max (ms) | visual refused (too old) | frames proc / skip / tracked / lost | loops / proximity / refused | keyframes map (made) | frame ms max | RSS MiB | CPU % | log MB (MB/s) |"
    )?;
    writeln!(
        out,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )?;
    out.flush()?;
    while !stop.load(Ordering::Relaxed) {
        let now = clock.now_ns() as i64;
        if let Some(c) = child.as_mut()
            && let Some(st) = c.try_wait()?
        {
            bail!("viwod exited ({st}) during the soak");
        }
        while let Some(m) = truth_sub.recv_sample()? {
            truth.push(&m);
        }
        while let Some(m) = tf_sub.recv_sample()? {
            let _ = viwod::tf::apply(&mut tf, &m.0);
            cam_mount = mount(&tf);
        }
        while let Some(m) = vis_sub.recv_sample()? {
            let t = m.t_host_ns as i64;
            ages.insert(t, (now - t) as f64 * 1e-6);
            pending.push((
                t,
                viwod::tf::pose_from_xyzw(m.position_m, m.orientation_xyzw),
            ));
        }
        while let Some(m) = dyn_sub.recv_sample()? {
            let t = &m.0;
            if t.parent.as_str() == frames::MAP && t.child.as_str() == frames::ODOM {
                map_odom.push_back((t.t_ns as i64, viwod::tf::isometry(t)));
                while map_odom.len() > 64 {
                    map_odom.pop_front();
                }
            }
        }
        while let Some(m) = odom_sub.recv_sample()? {
            let t = m.t_host_ns as i64;
            let p = Vector3::from(m.position_m);
            let pose = viwod::convert::odom_pose(&m);
            let v = pose.rotation * Vector3::from(m.linear_m_s);
            // Continuity of odom_combined: its largest jump between two consecutive
            // outputs, the step less the motion its velocity gives over their interval
            // (a step across outputs this reader missed would count the motion).
            if let Some((seq, tq, q, vq)) = last_odom {
                if m.seq == seq + 1 {
                    let dt = (t - tq) as f64 * 1e-9;
                    let jump = (p - q) - 0.5 * (v + vq) * dt;
                    odom_step_max = odom_step_max.max(jump.norm());
                } else if m.seq > seq {
                    odom_missed += m.seq - seq - 1;
                }
            }
            last_odom = Some((m.seq, t, p, v));
            // 20 Hz is plenty for the error.
            if t - last_odom_t < 50_000_000 {
                continue;
            }
            last_odom_t = t;
            let t_map_odom = map_odom
                .iter()
                .rev()
                .find(|(tm, _)| *tm <= t)
                .map_or_else(Isometry3::identity, |(_, x)| *x);
            if let Some(g) = truth.at(t) {
                let in_map = t_map_odom * viwod::convert::odom_pose(&m);
                fused
                    .v
                    .push((t, in_map.translation.vector, g.translation.vector));
            }
        }
        while let Some(m) = status_sub.recv_sample()? {
            frame_ms_max = frame_ms_max.max(m.frame_ms_max);
            loop_gaps.see(now, m.loops_accepted);
            link_gaps.see(now, m.loops_accepted + m.proximity_accepted);
            status = Some(*m);
        }
        while let Some(m) = fusion_sub.recv_sample()? {
            fusion_refused = m.visual_rejected;
            fusion_too_old = m.visual_too_old;
        }
        if let Some(mt) = cam_mount {
            let newest = truth.t.last().copied().unwrap_or(0);
            pending.retain(|(t, p)| {
                if *t > newest {
                    return true;
                }
                if let Some(g) = truth.at(*t) {
                    let base = p * mt.inverse();
                    slam.v
                        .push((*t, base.translation.vector, g.translation.vector));
                }
                false
            });
        }
        if now >= align_until {
            slam.try_align(align_until);
            fused.try_align(align_until);
        }
        if now >= row_start + interval || now >= end {
            let row_end = now.min(row_start + interval);
            let s = |v: &[f64]| {
                if v.is_empty() {
                    (f64::NAN, f64::NAN)
                } else {
                    (
                        v.iter().sum::<f64>() / v.len() as f64,
                        v.iter().copied().fold(0.0, f64::max),
                    )
                }
            };
            let (sm, sx) = s(&slam.errors(row_start, row_end));
            let (fm, fx) = s(&fused.errors(row_start, row_end));
            let row_ages: Vec<f64> = ages.range(row_start..row_end).map(|(_, a)| *a).collect();
            let mut sorted = row_ages.clone();
            sorted.sort_by(f64::total_cmp);
            let st = status.unwrap_or_default();
            let s0 = status_at_row.unwrap_or_default();
            let (rss, cpu) = pid.and_then(proc_usage).unwrap_or((f64::NAN, cpu_at_row));
            let log = args.log_dir.as_deref().map_or(0, dir_bytes);
            let dt = (row_end - row_start) as f64 * 1e-9;
            let row = Row {
                t0_s: (row_start - start) as f64 * 1e-9,
                t1_s: (row_end - start) as f64 * 1e-9,
                slam_mean: sm,
                slam_max: sx,
                fused_mean: fm,
                fused_max: fx,
                visual_hz: row_ages.len() as f64 / dt,
                age_p50_ms: sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN),
                age_max_ms: sorted.last().copied().unwrap_or(f64::NAN),
                visual_refused: fusion_refused - fusion_refused_at_row.min(fusion_refused),
                visual_too_old: fusion_too_old - fusion_too_old_at_row.min(fusion_too_old),
                processed: st.processed - s0.processed.min(st.processed),
                skipped: st.skipped - s0.skipped.min(st.skipped),
                tracked: st.tracked - s0.tracked.min(st.tracked),
                lost: st.lost - s0.lost.min(st.lost),
                loops: st.loops_accepted - s0.loops_accepted.min(st.loops_accepted),
                proximity: st.proximity_accepted - s0.proximity_accepted.min(st.proximity_accepted),
                refused_links: st.links_refused - s0.links_refused.min(st.links_refused),
                keyframes: st.graph_nodes,
                keyframes_made: st.keyframes - s0.keyframes.min(st.keyframes),
                frame_ms_max,
                rss_mib: rss,
                cpu_pct: 100.0 * (cpu - cpu_at_row) / dt,
                log_mb: log as f64 / 1e6,
                odom_step_mm: odom_step_max * 1e3,
            };
            let log_rate = (log.saturating_sub(log_at_row)) as f64 / 1e6 / dt;
            writeln!(
                out,
                "| {:.0}–{:.0} | {:.4} / {:.4} | {:.4} / {:.4} | {:.1} | {:.1} | {:.0} / {:.0} | {} ({}) | {} / {} / {} / {} | {} / {} / {} | {} ({}) | {:.1} | {:.1} | {:.0} | {:.1} ({:.2}) |",
                row.t0_s,
                row.t1_s,
                row.slam_mean,
                row.slam_max,
                row.fused_mean,
                row.fused_max,
                row.odom_step_mm,
                row.visual_hz,
                row.age_p50_ms,
                row.age_max_ms,
                row.visual_refused,
                row.visual_too_old,
                row.processed,
                row.skipped,
                row.tracked,
                row.lost,
                row.loops,
                row.proximity,
                row.refused_links,
                row.keyframes,
                row.keyframes_made,
                row.frame_ms_max,
                row.rss_mib,
                row.cpu_pct,
                row.log_mb,
                log_rate
            )?;
            out.flush()?;
            // An error that could not be computed fails a bound too.
            let over = |v: f64, lim: Option<f64>| lim.is_some_and(|l| v.is_nan() || v > l);
            if over(row.slam_mean, args.max_slam_mean)
                || over(row.slam_max, args.max_slam_max)
                || over(row.fused_mean, args.max_fused_mean)
            {
                ok = false;
            }
            rows.push(row);
            // Forget what the rows no longer need (the alignment keeps its pairs).
            if slam.align.is_some() {
                slam.v.retain(|(t, _, _)| *t >= row_end);
            }
            if fused.align.is_some() {
                fused.v.retain(|(t, _, _)| *t >= row_end);
            }
            ages = ages.split_off(&row_end);
            let keep_from = row_end - 1_000_000_000;
            let k = truth.t.partition_point(|&t| t < keep_from);
            truth.t.drain(..k);
            truth.p.drain(..k);
            status_at_row = status;
            fusion_refused_at_row = fusion_refused;
            fusion_too_old_at_row = fusion_too_old;
            frame_ms_max = 0.0;
            odom_step_max = 0.0;
            cpu_at_row = cpu;
            log_at_row = log;
            row_start = row_end;
            if now >= end {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let now = clock.now_ns() as i64;
    writeln!(
        out,
        "odom_combined outputs missed by this reader (not counted in the jumps): {odom_missed}"
    )?;
    if slam.yaw_only || fused.yaw_only {
        writeln!(
            out,
            "aligned by yaw and translation only: the first {:.0} s are a straight line, which SE(3) alignment cannot roll",
            args.align
        )?;
    }
    for (what, g) in [
        ("loops", &loop_gaps),
        ("loops or proximity links", &link_gaps),
    ] {
        match g.first {
            Some(first) => writeln!(
                out,
                "accepted {what}: the first at {:.0} s, then at most {:.0} s without one (the run's end included)",
                (first - start) as f64 * 1e-9,
                g.longest_gap(now) as f64 * 1e-9
            )?,
            None => writeln!(out, "accepted {what}: none")?,
        }
    }
    if truth.t.is_empty() && rows.iter().all(|r| r.slam_mean.is_nan()) {
        writeln!(out, "no simulator truth on the bus: errors not computed")?;
    } else if cam_mount.is_none() {
        writeln!(
            out,
            "no base_link → {} on tf_static: SLAM error not computed",
            frames::CAMERA_COLOR_OPTICAL_FRAME
        )?;
    }
    if let Some(d) = &args.out {
        write_csv(&d.join("soak.csv"), &rows)?;
        write_svg(&d.join("soak.svg"), &rows)?;
        writeln!(
            out,
            "rows: {}, plot: {}",
            d.join("soak.csv").display(),
            d.join("soak.svg").display()
        )?;
    }
    if !ok {
        writeln!(out, "FAILED: a row exceeded the error bounds given")?;
    }
    Ok(ok)
}

/// When a cumulative count of accepted links grew: the longest time without one after
/// the first (every lap after the first closes a loop when it is shorter than a lap).
#[derive(Debug, Default)]
struct LinkGaps {
    count: u64,
    first: Option<i64>,
    last: Option<i64>,
    max_gap: i64,
}

impl LinkGaps {
    fn see(&mut self, now: i64, count: u64) {
        if count <= self.count {
            return;
        }
        self.count = count;
        if let Some(t) = self.last {
            self.max_gap = self.max_gap.max(now - t);
        }
        self.first.get_or_insert(now);
        self.last = Some(now);
    }

    fn longest_gap(&self, end: i64) -> i64 {
        self.last.map_or(0, |t| self.max_gap.max(end - t))
    }
}

fn write_csv(path: &Path, rows: &[Row]) -> Result<()> {
    let mut f =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    writeln!(
        f,
        "t0_s,t1_s,slam_err_mean_m,slam_err_max_m,fused_err_mean_m,fused_err_max_m,odom_jump_max_mm,visual_hz,age_p50_ms,age_max_ms,visual_refused,visual_too_old,processed,skipped,tracked,lost,loops,proximity,links_refused,keyframes,keyframes_made,frame_ms_max,rss_mib,cpu_pct,log_mb"
    )?;
    for r in rows {
        writeln!(
            f,
            "{:.1},{:.1},{:.5},{:.5},{:.5},{:.5},{:.2},{:.2},{:.1},{:.1},{},{},{},{},{},{},{},{},{},{},{},{:.2},{:.1},{:.1},{:.2}",
            r.t0_s,
            r.t1_s,
            r.slam_mean,
            r.slam_max,
            r.fused_mean,
            r.fused_max,
            r.odom_step_mm,
            r.visual_hz,
            r.age_p50_ms,
            r.age_max_ms,
            r.visual_refused,
            r.visual_too_old,
            r.processed,
            r.skipped,
            r.tracked,
            r.lost,
            r.loops,
            r.proximity,
            r.refused_links,
            r.keyframes,
            r.keyframes_made,
            r.frame_ms_max,
            r.rss_mib,
            r.cpu_pct,
            r.log_mb
        )?;
    }
    Ok(())
}

/// Error (SLAM, fused; left axis) and RSS (right axis) over time, as SVG polylines.
fn write_svg(path: &Path, rows: &[Row]) -> Result<()> {
    let (w, h, m) = (800.0, 360.0, 50.0);
    let t_max = rows.last().map_or(1.0, |r| r.t1_s).max(1.0);
    let finite = |v: f64| if v.is_finite() { v } else { 0.0 };
    let e_max = rows
        .iter()
        .map(|r| finite(r.slam_max).max(finite(r.fused_max)))
        .fold(0.01, f64::max);
    let rss_max = rows.iter().map(|r| finite(r.rss_mib)).fold(1.0, f64::max);
    let x = |t: f64| m + (w - 2.0 * m) * t / t_max;
    let y = |v: f64, top: f64| h - m - (h - 2.0 * m) * (finite(v) / top);
    let line = |f: &dyn Fn(&Row) -> f64, top: f64| -> String {
        rows.iter()
            .map(|r| format!("{:.1},{:.1}", x(r.t1_s), y(f(r), top)))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut s = String::new();
    s += &format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n"
    );
    s += &format!(
        "<rect x=\"{m}\" y=\"{m}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"#888\"/>\n",
        w - 2.0 * m,
        h - 2.0 * m
    );
    for (f, top, colour) in [
        (
            &(|r: &Row| r.slam_mean) as &dyn Fn(&Row) -> f64,
            e_max,
            "#d62728",
        ),
        (&|r: &Row| r.slam_max, e_max, "#ff9896"),
        (&|r: &Row| r.fused_mean, e_max, "#1f77b4"),
        (&|r: &Row| r.rss_mib, rss_max, "#2ca02c"),
    ] {
        s += &format!(
            "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"2\" points=\"{}\"/>\n",
            line(f, top)
        );
    }
    s += &format!(
        "<text x=\"{m}\" y=\"20\">error (m, left, top {e_max:.3}): SLAM mean (red), SLAM max (pink), fused mean (blue); RSS (MiB, right, top {rss_max:.0}, green)</text>\n"
    );
    s += &format!(
        "<text x=\"{}\" y=\"{}\">time (s), 0–{t_max:.0}</text>\n</svg>\n",
        w / 2.0 - 40.0,
        h - 15.0
    );
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}
