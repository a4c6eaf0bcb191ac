//! `viwo-hil-guest`: the steps the HIL VM runs inside the guest (see `vm/init.sh`).
//! Each prints one `HIL-RESULT {json}` line with what it measured; the host test
//! (`tests/vm.rs`) asserts on those numbers.
//!
//! ```text
//! viwo-hil-guest can-driver  --interface vcan0
//! viwo-hil-guest can-capture --interface vcan0 --secs 3 --log capture.jsonl
//! viwo-hil-guest v4l2        --probe /opt/bin/v4l2_probe --device /dev/video0
//! viwo-hil-guest viwod       --config can.toml --secs 5
//! viwo-hil-guest devices     --imu /run/hil/imu --can vcan0
//! ```

use std::io::Write;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use firmware_protocol::stm32::WheelCommand;
use serde_json::{Value, json};
use viwo_hil_tests::can;

fn result(step: &str, mut v: Value) {
    if let Value::Object(m) = &mut v {
        m.insert("step".into(), json!(step));
    }
    println!("HIL-RESULT {v}");
}

fn arg(args: &[String], key: &str) -> Option<String> {
    args.iter()
        .position(|a| a == key)
        .and_then(|i| args.get(i + 1).cloned())
}

fn need(args: &[String], key: &str) -> Result<String> {
    arg(args, key).with_context(|| format!("missing {key} VALUE"))
}

fn secs(args: &[String], default: f64) -> Result<f64> {
    arg(args, "--secs").map_or(Ok(default), |s| {
        s.parse().with_context(|| format!("--secs {s}"))
    })
}

fn can_driver(args: &[String]) -> Result<()> {
    let iface = need(args, "--interface")?;
    let mut rig = can::interface_rig(&iface).map_err(anyhow::Error::msg)?;
    // lock the clock estimate before measuring
    rig.run_for(Duration::from_secs(2));
    let baseline = can::baseline(&mut rig, 5.0);
    let ttl = can::ttl(&mut rig);
    let loss = can::loss(&mut rig, 0.2, 6.0);
    let bus = can::bus_errors(&mut rig);
    let down = can::interface_down_up(&mut rig, &iface, Duration::from_secs(1));
    let all = can::baseline(&mut rig, 0.0);
    result(
        "can_driver",
        json!({
            "interface": iface,
            "baseline": baseline,
            "ttl": ttl,
            "loss": loss,
            "bus_errors": bus,
            "interface_down_up": down,
            "total": {
                "samples": rig.samples.len(),
                "ticks_checked": rig.ticks(0).checked,
                "tick_mismatches": rig.ticks(0).mismatches,
                "frames": all["frames"],
            },
        }),
    );
    Ok(())
}

/// Runs the simulator and the driver for `--secs`, sending WheelCommands at 10 Hz, and
/// logs what the driver published and sent; candump records the same bus meanwhile.
fn can_capture(args: &[String]) -> Result<()> {
    let iface = need(args, "--interface")?;
    let path = need(args, "--log")?;
    let secs = secs(args, 3.0)?;
    let mut rig = can::interface_rig(&iface).map_err(anyhow::Error::msg)?;
    let mut log = std::io::BufWriter::new(
        std::fs::File::create(&path).with_context(|| format!("cannot create {path}"))?,
    );
    let mut commands = 0u32;
    let steps = (secs * 10.0).round() as u32;
    for i in 0..steps {
        let cmd = WheelCommand {
            left_mrad_s: (i as i16) * 37 - 500,
            right_mrad_s: 400 - (i as i16) * 11,
            ttl_ms: 250,
            seq: i as u8,
            flags: (i % 3) as u8,
        };
        if rig.driver.send_command(&cmd).is_ok() {
            commands += 1;
            writeln!(
                log,
                "{}",
                json!({"kind": "WheelCommand", "left_mrad_s": cmd.left_mrad_s,
                       "right_mrad_s": cmd.right_mrad_s, "ttl_ms": cmd.ttl_ms,
                       "seq": cmd.seq, "flags": cmd.flags})
            )?;
        }
        rig.run_for(Duration::from_millis(100));
    }
    rig.run_for(Duration::from_millis(100));
    for s in &rig.samples {
        writeln!(
            log,
            "{}",
            json!({"kind": "EncoderSample", "t_us": s.device_time_raw_us,
                   "left_ticks": s.left_ticks_raw, "right_ticks": s.right_ticks_raw})
        )?;
    }
    log.flush()?;
    let c = rig.driver.can_counters();
    result(
        "can_capture",
        json!({"secs": secs, "samples": rig.samples.len(), "commands": commands,
               "frames": c.frames, "pongs": rig.driver.pongs()}),
    );
    Ok(())
}

/// Runs the V4L2 probe example on vivid and turns its summary line into JSON.
fn v4l2(args: &[String]) -> Result<()> {
    let probe = need(args, "--probe")?;
    let device = need(args, "--device")?;
    let fps = arg(args, "--fps").unwrap_or_else(|| "30".into());
    let out = std::process::Command::new(&probe)
        .args([
            "--device", &device, "--format", "yuyv", "--width", "640", "--height",
        ])
        .args(["360", "--fps", &fps, "--frames", "90"])
        .output()
        .with_context(|| format!("cannot run {probe}"))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .find(|l| l.starts_with("V4L2 "))
        .unwrap_or_default()
        .to_string();
    let mut m = serde_json::Map::new();
    for word in line.split_whitespace().skip(1) {
        if let Some((k, v)) = word.split_once('=') {
            let val = v
                .parse::<f64>()
                .map(|f| json!(f))
                .unwrap_or_else(|_| match v {
                    "true" => json!(true),
                    "false" => json!(false),
                    _ => json!(v),
                });
            m.insert(k.to_string(), val);
        }
    }
    // "format=YUYV 640x360": the size is the word after the format
    if let Some(size) = line.split_whitespace().find(|w| {
        w.contains('x') && !w.contains('=') && w.chars().next().is_some_and(|c| c.is_ascii_digit())
    }) {
        m.insert("size".into(), json!(size));
    }
    m.insert(
        "fps_configured".into(),
        json!(fps.parse::<f64>().unwrap_or(0.0)),
    );
    m.insert("exit_ok".into(), json!(out.status.success()));
    m.insert("line".into(), json!(line));
    if !out.status.success() {
        m.insert(
            "stderr".into(),
            json!(
                String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            ),
        );
    }
    result("v4l2", Value::Object(m));
    Ok(())
}

/// `viwod --sim --config FILE` with the STM32 on CAN, `viwo hz wheel` from another
/// process, SIGTERM.
fn viwod(args: &[String]) -> Result<()> {
    use viwo_hil_tests::{Daemon, parse_hz_summary, viwo};
    let config = need(args, "--config")?;
    let secs = secs(args, 5.0)?;
    let ns = "hil-vm";
    let mut d = Daemon::spawn(&["--sim", "--config", &config], ns);
    let streaming = d
        .wait_for_line("wheel streaming", Duration::from_secs(60))
        .is_some();
    if !streaming {
        let lines = d.lines();
        let tail: Vec<_> = lines.iter().rev().take(8).rev().cloned().collect();
        bail!(
            "viwod did not report the wheel streaming: {}",
            tail.join(" / ")
        );
    }
    let (st, out, err) = viwo(&["hz", "wheel", "--duration", &secs.to_string()], ns);
    let hz = parse_hz_summary(&out);
    let status_line = d
        .lines()
        .into_iter()
        .rev()
        .find(|l| l.contains("wheel streaming"))
        .unwrap_or_default();
    d.signal(libc::SIGTERM);
    let exit = d.wait_exit(Duration::from_secs(10));
    let can_lines = d
        .lines()
        .into_iter()
        .filter(|l| l.contains("CAN") || l.contains("can"))
        .take(5)
        .collect::<Vec<_>>();
    result(
        "viwod_can",
        json!({
            "viwo_hz_ok": st.success(),
            "wheel_hz": hz.map(|h| h.0),
            "messages": hz.map(|h| h.1),
            "lost": hz.map(|h| h.2),
            "viwo_stderr": err.lines().last().unwrap_or(""),
            "status_line": status_line,
            "exit_ok": exit.is_some_and(|(s, _)| s.success()),
            "exit_ms": exit.map(|(_, t)| t.as_millis() as u64),
            "can_log": can_lines,
        }),
    );
    Ok(())
}

/// The robot's devices for the systemd stage (`vm/systemd-guest.sh`), in their own
/// process as real hardware would be: the Hi226 on a pty reachable at `--imu PATH` and
/// the STM32 on the CAN interface `--can IFACE`, both the default `[sim]` models, until
/// the process is killed.
fn devices(args: &[String]) -> Result<()> {
    use std::sync::Arc;
    use viwo_core::time::{Clock, MonotonicClock};
    let imu_path = need(args, "--imu")?;
    let iface = need(args, "--can")?;
    let cfg = viwo_sim::SimConfig::default();
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let t0 = clock.now_ns();
    let motion = cfg.motion();
    let imu = viwo_sim::device::spawn_device(
        viwo_sim::Hi226Model::new(cfg.imu.clone(), motion.clone(), cfg.seed),
        std::path::Path::new(&imu_path),
        clock.clone(),
        t0,
        cfg.seed.wrapping_add(1),
        None,
    )
    .with_context(|| format!("simulated Hi226 at {imu_path}"))?;
    let port = viwo_sim::can::CanPort::open(&iface).with_context(|| format!("CAN {iface}"))?;
    let stm32 = viwo_sim::can::spawn_can_device(
        viwo_sim::Stm32Model::new(cfg.stm32.clone(), motion, cfg.seed.wrapping_add(2)),
        port,
        viwo_sim::can::CanSimOptions::default(),
        clock,
        t0,
        cfg.seed.wrapping_add(3),
        None,
    )
    .with_context(|| format!("simulated STM32 on {iface}"))?;
    result(
        "devices",
        json!({"imu": imu_path, "pty": imu.path().display().to_string(), "can": iface}),
    );
    std::io::stdout().flush()?;
    let _running = (imu, stm32);
    // A USB adapter's exclusive flag (TIOCEXCL, set by the serial driver) goes with the
    // last close: once a killed viwod's file is closed, the restarted one can open the
    // port. This simulator holds the pty's slave open (raw settings, buffering), which
    // would keep a killed daemon's flag forever and the restart would get EBUSY; so the
    // device clears it (TIOCNXCL) as the kernel would. Root may open an exclusive tty.
    let slave = std::fs::canonicalize(&imu_path).with_context(|| imu_path.clone())?;
    loop {
        std::thread::sleep(Duration::from_millis(200));
        let f = std::os::unix::fs::OpenOptionsExt::custom_flags(
            std::fs::OpenOptions::new().read(true),
            libc::O_NOCTTY,
        )
        .open(&slave);
        if let Ok(f) = f {
            use std::os::fd::AsRawFd;
            // SAFETY: TIOCNXCL takes no argument; the fd is open for the call.
            unsafe { libc::ioctl(f.as_raw_fd(), libc::TIOCNXCL) };
        }
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(cmd) = args.first().cloned() else {
        eprintln!("usage: viwo-hil-guest can-driver|can-capture|v4l2|viwod|devices ...");
        return ExitCode::from(2);
    };
    let rest = &args[1..];
    let r = match cmd.as_str() {
        "can-driver" => can_driver(rest),
        "can-capture" => can_capture(rest),
        "v4l2" => v4l2(rest),
        "viwod" => viwod(rest),
        "devices" => devices(rest),
        other => Err(anyhow::anyhow!("unknown step {other}")),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let step = match cmd.as_str() {
                "viwod" => "viwod_can".to_string(),
                c => c.replace('-', "_"),
            };
            result(&step, json!({"error": format!("{e:#}")}));
            ExitCode::from(1)
        }
    }
}
