//! `viwo log info|compress|recover`: field logs, their summary, compression and recovery.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use viwo_record::reader::LogFile;
use viwo_record::ros;

use crate::log_samples::{frame_size, read_samples};

/// `viwo log`.
#[derive(Debug, clap::Subcommand)]
pub enum LogCmd {
    /// Topics, counts, rates, MB and MB/h (like `mcap info`) of a log file (with its
    /// camera file) or a log directory, and how many hours the size caps keep.
    Info {
        /// An MCAP log, or a directory of them.
        file: PathBuf,
        /// The daemon config whose [log] caps to apply (default: the built-in caps).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Rewrite a log with its camera images compressed (JPEG colour, PNG depth), as the
    /// recorder writes them with camera_format = "compressed".
    Compress {
        /// The MCAP log (its camera file is read with it).
        file: PathBuf,
        /// Write the new files here.
        #[arg(long, value_name = "DIR")]
        out_dir: PathBuf,
        /// The daemon config whose [log] settings to apply (camera_max_hz, jpeg_quality).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Rewrite a file cut short (crash, power loss, full disk) into a complete one.
    Recover {
        /// The MCAP log.
        file: PathBuf,
    },
}

/// `viwo log ...`.
pub fn run(cmd: &LogCmd) -> Result<()> {
    match cmd {
        LogCmd::Info { file, config } => info(file, config.as_deref()),
        LogCmd::Compress {
            file,
            out_dir,
            config,
        } => compress(file, out_dir, config.as_deref()),
        LogCmd::Recover { file } => recover(file),
    }
}

/// `viwo log info PATH [--config FILE]`: topics, counts, rates, MB and MB/h (like `mcap
/// info`) of one log file (with its camera twin) or of every file in a log directory;
/// for a directory also how many hours of each class the configured caps keep at the
/// measured rates.
fn info(path: &Path, config: Option<&Path>) -> Result<()> {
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
fn compress(input: &Path, out_dir: &Path, config: Option<&Path>) -> Result<()> {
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
fn recover(path: &Path) -> Result<()> {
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
