//! `viwod --sim` as a separate process, read with `viwo` from other processes, faults
//! injected through the simulated devices — what a user does before the robot.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::time::Duration;

use viwo_bus::{Bus, DeviceHealth, DeviceKind, ImuSample, LinkState};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_hil_tests::{Daemon, namespace, parse_hz_summary, viwo};

fn start(ns: &str) -> Daemon {
    let d = Daemon::spawn(&["--sim"], ns);
    assert!(
        d.wait_for_line("imu streaming", Duration::from_secs(20))
            .is_some(),
        "viwod --sim did not start streaming: {:#?}",
        d.lines()
    );
    d
}

fn stop(mut d: Daemon) {
    d.signal(libc::SIGTERM);
    let (st, took) = d
        .wait_exit(Duration::from_secs(5))
        .expect("viwod exits after SIGTERM");
    assert!(st.success(), "exit status {st:?}: {:#?}", d.lines());
    println!("viwod stopped in {} ms", took.as_millis());
}

/// Status lines: `... imu streaming 200.0 Hz crc 0 framing 0 ...`.
fn status_counter(line: &str, device: &str, key: &str) -> Option<u64> {
    let part = line
        .split(" | ")
        .find(|p| p.contains(&format!("{device} ")))?;
    let mut it = part.split_whitespace();
    while let Some(w) = it.next() {
        if w == key {
            return it.next()?.parse().ok();
        }
    }
    None
}

#[test]
fn rates_from_another_process_are_200_and_100_hz_with_zero_crc_errors() {
    let ns = namespace("rates");
    let d = start(&ns);
    let ns_imu = ns.clone();
    let imu = std::thread::spawn(move || viwo(&["hz", "imu", "--duration", "10"], &ns_imu));
    // and how old the fused pose is on arrival, in a third process
    let ns_delay = ns.clone();
    let delay = std::thread::spawn(move || {
        viwo(
            &["delay", "odom_combined", "--duration", "10", "--json"],
            &ns_delay,
        )
    });
    // and the latency per stage, from the simulator's wire times, in a fourth
    let ns_lat = ns.clone();
    let latency =
        std::thread::spawn(move || viwo(&["latency", "--duration", "10", "--json"], &ns_lat));
    let (st, out, err) = viwo(&["hz", "wheel", "--duration", "10"], &ns);
    assert!(st.success(), "{out}{err}");
    let (wheel_hz, wheel_n, wheel_lost) = parse_hz_summary(&out).expect("wheel summary");
    let (st, out, err) = imu.join().unwrap();
    assert!(st.success(), "{out}{err}");
    let (imu_hz, imu_n, imu_lost) = parse_hz_summary(&out).expect("imu summary");
    println!("viwo hz imu: {imu_hz:.2} Hz ({imu_n} messages, {imu_lost} lost)");
    println!("viwo hz wheel: {wheel_hz:.2} Hz ({wheel_n} messages, {wheel_lost} lost)");
    assert!((imu_hz - 200.0).abs() <= 2.0, "imu {imu_hz} Hz");
    assert!((wheel_hz - 100.0).abs() <= 1.0, "wheel {wheel_hz} Hz");
    assert_eq!(imu_lost, 0);
    assert_eq!(wheel_lost, 0);
    let (st, out, err) = delay.join().unwrap();
    assert!(st.success(), "{out}{err}");
    println!("viwo delay odom_combined: {}", out.trim());
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON object");
    assert!(v["messages"].as_u64().unwrap() >= 1900, "{v}");
    assert_eq!(
        (v["lost"].as_u64(), v["duplicated"].as_u64()),
        (Some(0), Some(0)),
        "{v}"
    );
    // a pose is stamped with its IMU sample's time: older than its arrival, never newer
    let p: Vec<f64> = ["p50_ms", "p90_ms", "p99_ms", "max_ms"]
        .iter()
        .map(|k| v[k].as_f64().unwrap())
        .collect();
    assert!(p[0] > 0.0 && p.windows(2).all(|w| w[0] <= w[1]), "{v}");

    let (st, out, err) = latency.join().unwrap();
    assert!(st.success(), "{out}{err}");
    println!("viwo latency: {}", out.trim());
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON object");
    let m = &v["matched"];
    let n = |k: &str| m[k].as_u64().unwrap();
    // every sample found its wire time (by the device's raw time) and every IMU sample
    // its fused pose (by stamp), bar the last ones of the 10 s: viwod's supervisor puts
    // the truth on the bus every ≤ 100 ms (20 IMU, 10 wheel samples), so the truth of
    // the newest can come after the end (the wire time itself is taken on the device)
    assert!(
        n("imu") >= 1900 && n("imu_with_truth") + 40 >= n("imu"),
        "{m}"
    );
    assert!(n("imu_with_pose") + 5 >= n("imu"), "{m}");
    assert!(
        n("wheel") >= 950 && n("wheel_with_truth") + 20 >= n("wheel"),
        "{m}"
    );
    assert!(
        n("frames") >= 100 && n("frames_with_visual_pose") >= 50,
        "{m}"
    );
    for s in v["stages"].as_array().unwrap() {
        let q: Vec<f64> = ["p50_us", "p90_us", "p99_us", "max_us"]
            .iter()
            .map(|k| s[k].as_f64().unwrap())
            .collect();
        // each stage ends after it starts, on the one host clock
        assert!(s["n"].as_u64().unwrap() > 0 && q[0] > 0.0, "{s}");
        assert!(q.windows(2).all(|w| w[0] <= w[1]), "{s}");
    }

    let lines = d.lines();
    let status: Vec<_> = lines
        .iter()
        .filter(|l| l.contains("imu streaming"))
        .collect();
    assert!(status.len() >= 8, "status every second: {status:#?}");
    let last = status.last().unwrap();
    println!("last status line: {last}");
    for dev in ["imu", "wheel"] {
        assert_eq!(status_counter(last, dev, "crc"), Some(0), "{last}");
        assert_eq!(status_counter(last, dev, "framing"), Some(0), "{last}");
    }
    stop(d);
}

struct HealthWatch {
    _bus: Bus,
    sub: viwo_bus::Subscriber<DeviceHealth>,
    imu_sub: viwo_bus::Subscriber<ImuSample>,
    latest: Option<DeviceHealth>,
    clock: MonotonicClock,
}

impl HealthWatch {
    fn new(ns: &str) -> Self {
        let bus = Bus::open(&format!("hil-watch-{}", std::process::id()), ns).unwrap();
        HealthWatch {
            sub: bus.subscriber::<DeviceHealth>().unwrap(),
            imu_sub: bus.subscriber::<ImuSample>().unwrap(),
            _bus: bus,
            latest: None,
            clock: MonotonicClock::new(),
        }
    }

    /// Waits until the IMU's health satisfies `f`.
    fn wait(
        &mut self,
        timeout: Duration,
        f: impl Fn(&DeviceHealth) -> bool,
    ) -> Option<DeviceHealth> {
        let end = self.clock.now_ns() + timeout.as_nanos() as u64;
        while self.clock.now_ns() < end {
            while let Some(h) = self.sub.recv().unwrap() {
                if h.kind() == DeviceKind::Imu {
                    self.latest = Some(h);
                    if f(&h) {
                        return Some(h);
                    }
                }
            }
            self.sub.wait(Duration::from_millis(50)).unwrap();
        }
        None
    }

    /// Waits for the next IMU sample; returns how long it took.
    fn next_imu(&mut self, timeout: Duration) -> Option<Duration> {
        let start = self.clock.now_ns();
        while self.imu_sub.recv().unwrap().is_some() {}
        while self.clock.now_ns() - start < timeout.as_nanos() as u64 {
            if self.imu_sub.recv().unwrap().is_some() {
                return Some(Duration::from_nanos(self.clock.now_ns() - start));
            }
            self.imu_sub.wait(Duration::from_millis(20)).unwrap();
        }
        None
    }
}

fn fault(ns: &str, device: &str, what: &str, param: u32) {
    let (st, out, err) = viwo(
        &["sim", "fault", device, what, "--param", &param.to_string()],
        ns,
    );
    assert!(st.success(), "viwo sim fault {device} {what}: {out}{err}");
}

#[test]
fn faults_injected_through_the_simulator_are_counted_and_the_daemon_recovers() {
    let ns = namespace("faults");
    let mut d = start(&ns);
    let mut w = HealthWatch::new(&ns);
    let base = w
        .wait(Duration::from_secs(5), |h| {
            h.link_state() == LinkState::Streaming
        })
        .expect("imu health");

    for _ in 0..5 {
        fault(&ns, "imu", "bad-crc", 0);
    }
    let h = w
        .wait(Duration::from_secs(5), |h| {
            h.crc_errors >= base.crc_errors + 5
        })
        .unwrap_or_else(|| panic!("5 CRC errors counted: {:?}", w.latest));
    assert_eq!(
        h.crc_errors,
        base.crc_errors + 5,
        "exactly the injected CRC errors"
    );

    let before = w.latest.unwrap();
    for _ in 0..5 {
        fault(&ns, "imu", "garbage", 50);
    }
    w.wait(Duration::from_secs(5), |h| h.resyncs >= before.resyncs + 5)
        .unwrap_or_else(|| panic!("5 resyncs counted: {:?}", w.latest));

    let before = w.latest.unwrap();
    fault(&ns, "imu", "stall", 500);
    let h = w
        .wait(Duration::from_secs(5), |h| {
            h.stalls > before.stalls && h.link_state() == LinkState::Streaming
        })
        .unwrap_or_else(|| panic!("stall counted and recovered: {:?}", w.latest));
    assert!(
        h.drops >= before.drops + 90,
        "samples lost in the stall counted: {} → {}",
        before.drops,
        h.drops
    );

    let before = w.latest.unwrap();
    let mut worst = Duration::ZERO;
    for i in 0..20 {
        fault(&ns, "imu", "unplug", 0);
        w.wait(Duration::from_secs(3), |h| {
            h.disconnects > before.disconnects + i
        })
        .unwrap_or_else(|| panic!("unplug {i} noticed: {:?}", w.latest));
        fault(&ns, "imu", "replug", 0);
        let took = w
            .next_imu(Duration::from_secs(3))
            .unwrap_or_else(|| panic!("no samples after replug {i}"));
        worst = worst.max(took);
        assert!(d.is_running(), "viwod exited during unplug {i}");
    }
    let h = w
        .wait(Duration::from_secs(3), |h| {
            h.connects >= before.connects + 20 && h.link_state() == LinkState::Streaming
        })
        .unwrap_or_else(|| panic!("20 reconnects: {:?}", w.latest));
    assert_eq!(h.disconnects, before.disconnects + 20);
    println!(
        "20 unplug/replug cycles: samples again at most {} ms after the replug command",
        worst.as_millis()
    );
    assert!(
        worst < Duration::from_secs(1),
        "samples flow within 1 s of replug, worst {worst:?}"
    );
    println!("health after the faults: {h:?}");
    stop(d);
}

#[test]
fn sigterm_stops_the_daemon_cleanly() {
    let ns = namespace("sigterm");
    let d = start(&ns);
    stop(d);
}

#[test]
fn systemd_notifications_ready_watchdog_stopping() {
    use std::os::unix::net::UnixDatagram;
    let dir = tempfile::tempdir().unwrap();
    let sock_path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let ns = namespace("notify");
    let d = Daemon::spawn_env(
        &["--sim"],
        &ns,
        &[
            ("NOTIFY_SOCKET", sock_path.to_str().unwrap()),
            ("WATCHDOG_USEC", "1000000"),
        ],
    );
    let clock = MonotonicClock::new();
    let mut buf = [0u8; 4096];
    let mut recv = || -> (String, u64) {
        let n = sock.recv(&mut buf).expect("notification within 10 s");
        (
            String::from_utf8_lossy(&buf[..n]).into_owned(),
            clock.now_ns(),
        )
    };
    let (first, _) = recv();
    assert!(first.starts_with("READY=1"), "{first}");
    let mut pings = Vec::new();
    let mut status = None;
    while pings.len() < 6 {
        let (m, t) = recv();
        if m == "WATCHDOG=1" {
            pings.push(t);
        } else if let Some(s) = m.strip_prefix("STATUS=") {
            status = Some(s.to_string());
        }
    }
    let gaps: Vec<f64> = pings
        .windows(2)
        .map(|w| (w[1] - w[0]) as f64 / 1e6)
        .collect();
    println!("watchdog ping gaps (ms, WATCHDOG_USEC=1 s): {gaps:?}");
    for g in &gaps {
        assert!(
            *g > 300.0 && *g < 800.0,
            "pings every WatchdogSec/2: {gaps:?}"
        );
    }
    let status = status.expect("a STATUS line");
    assert!(status.contains("imu"), "{status}");
    d.signal(libc::SIGTERM);
    let mut stopping = false;
    for _ in 0..20 {
        let (m, _) = recv();
        if m == "STOPPING=1" {
            stopping = true;
            break;
        }
    }
    assert!(stopping, "STOPPING=1 after SIGTERM");
    let mut d = d;
    let (st, took) = d
        .wait_exit(Duration::from_secs(2))
        .expect("exit within 2 s of SIGTERM");
    assert!(st.success());
    println!("exit 0 {} ms after SIGTERM", took.as_millis());
}

/// p50, p99 and max of absolute values, µs.
fn percentiles_us(errors_ns: &mut [f64]) -> (f64, f64, f64) {
    for e in errors_ns.iter_mut() {
        *e = e.abs() / 1e3;
    }
    errors_ns.sort_by(f64::total_cmp);
    let n = errors_ns.len();
    let at = |q: f64| errors_ns[((n as f64 - 1.0) * q).round() as usize];
    (at(0.5), at(0.99), errors_ns[n - 1])
}

#[test]
fn translated_stamps_match_the_simulators_true_sample_times() {
    use std::collections::HashMap;
    use viwo_bus::{SimTruth, WheelSample};
    let ns = namespace("timesync");
    let d = start(&ns);
    let bus = Bus::open(&format!("hil-ts-{}", std::process::id()), &ns).unwrap();
    let imu = bus.subscriber::<ImuSample>().unwrap();
    let wheel = bus.subscriber::<WheelSample>().unwrap();
    let truth = bus.subscriber::<SimTruth>().unwrap();
    let clock = MonotonicClock::new();
    let start_ns = clock.now_ns();
    let mut true_time: HashMap<(u8, u32), u64> = HashMap::new();
    let mut imu_stamps = Vec::new();
    let mut wheel_stamps = Vec::new();
    // 10 s to lock, then 8 s measured
    while clock.now_ns() - start_ns < 18_000_000_000 {
        truth.wait(Duration::from_millis(50)).unwrap();
        while let Some(t) = truth.recv().unwrap() {
            true_time.insert((t.device, t.device_time_raw), t.t_true_ns);
        }
        let late = clock.now_ns() - start_ns > 10_000_000_000;
        while let Some(s) = imu.recv().unwrap() {
            if late {
                imu_stamps.push((s.device_time_raw, s.t_host_ns));
            }
        }
        while let Some(s) = wheel.recv().unwrap() {
            if late {
                wheel_stamps.push((s.device_time_raw_us, s.t_host_ns));
            }
        }
    }
    let errors = |dev: DeviceKind, stamps: &[(u32, u64)]| -> Vec<f64> {
        stamps
            .iter()
            .filter_map(|(raw, t)| {
                true_time
                    .get(&(dev as u8, *raw))
                    .map(|tt| *t as f64 - *tt as f64)
            })
            .collect()
    };
    let mut e_imu = errors(DeviceKind::Imu, &imu_stamps);
    let mut e_wheel = errors(DeviceKind::Wheel, &wheel_stamps);
    assert!(
        e_imu.len() > 1400,
        "matched {} imu stamps of {}",
        e_imu.len(),
        imu_stamps.len()
    );
    assert!(
        e_wheel.len() > 700,
        "matched {} wheel stamps of {}",
        e_wheel.len(),
        wheel_stamps.len()
    );
    let mean_imu = e_imu.iter().sum::<f64>() / e_imu.len() as f64 / 1e3;
    let mean_wheel = e_wheel.iter().sum::<f64>() / e_wheel.len() as f64 / 1e3;
    let (p50, p99, max) = percentiles_us(&mut e_imu);
    println!(
        "imu stamp error vs truth (after 10 s, {} samples): mean {mean_imu:+.1} µs, |e| p50 {p50:.1} p99 {p99:.1} max {max:.1} µs",
        e_imu.len()
    );
    assert!(p99 <= 200.0, "imu p99 {p99} µs");
    let (p50, p99, max) = percentiles_us(&mut e_wheel);
    println!(
        "wheel stamp error vs truth (after 10 s, {} samples): mean {mean_wheel:+.1} µs, |e| p50 {p50:.1} p99 {p99:.1} max {max:.1} µs",
        e_wheel.len()
    );
    // The same bound as the IMU's (25× under one IMU period): on a loaded 2-core
    // machine the simulator's and the reader's scheduling delays reach ~110 µs.
    assert!(p99 <= 200.0, "wheel p99 {p99} µs");
    assert!(max <= 500.0, "wheel max {max} µs");
    stop(d);
}

/// Collects sd_notify datagrams with their arrival times on a background thread.
struct FakeSystemd {
    _dir: tempfile::TempDir,
    path: std::path::PathBuf,
    rx: std::sync::mpsc::Receiver<(String, u64)>,
}

impl FakeSystemd {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify.sock");
        let sock = std::os::unix::net::UnixDatagram::bind(&path).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let clock = MonotonicClock::new();
            let mut buf = [0u8; 4096];
            while let Ok(n) = sock.recv(&mut buf) {
                let msg = String::from_utf8_lossy(&buf[..n]).into_owned();
                if tx.send((msg, clock.now_ns())).is_err() {
                    break;
                }
            }
        });
        FakeSystemd {
            _dir: dir,
            path,
            rx,
        }
    }

    /// Watchdog ping times up to `until_ns` (host monotonic; waits for it), and the
    /// STATUS lines seen, including everything queued since the last call.
    fn pings_until(&self, until_ns: u64) -> (Vec<u64>, Vec<String>) {
        let clock = MonotonicClock::new();
        let (mut pings, mut status) = (Vec::new(), Vec::new());
        loop {
            let now = clock.now_ns();
            let wait = Duration::from_nanos(until_ns.saturating_sub(now));
            let next = match self.rx.try_recv() {
                Ok(m) => Some(m),
                Err(_) if now >= until_ns => None,
                Err(_) => self.rx.recv_timeout(wait).ok(),
            };
            let Some((m, t)) = next else {
                return (pings, status);
            };
            if m == "WATCHDOG=1" {
                pings.push(t);
            } else if let Some(s) = m.strip_prefix("STATUS=") {
                status.push(s.to_string());
            }
            if t >= until_ns {
                return (pings, status);
            }
        }
    }
}

fn max_gap_ms(t: &[u64]) -> f64 {
    t.windows(2)
        .map(|w| (w[1] - w[0]) as f64 / 1e6)
        .fold(0.0, f64::max)
}

#[test]
fn a_stuck_reader_stops_the_watchdog_but_device_faults_do_not() {
    let fake = FakeSystemd::new();
    let ns = namespace("watchdog");
    let path = fake.path.to_str().unwrap().to_string();
    let env = [
        ("NOTIFY_SOCKET", path.as_str()),
        ("WATCHDOG_USEC", "1000000"),
    ];
    let mut d = Daemon::spawn_env(&["--sim", "--debug-hang", "wheel:25"], &ns, &env);
    assert!(
        d.wait_for_line("imu streaming", Duration::from_secs(20))
            .is_some(),
        "{:#?}",
        d.lines()
    );
    let clock = MonotonicClock::new();
    let t0 = clock.now_ns();

    // Device faults: a 5 s stall, then 10 unplug/replug cycles. The daemon stays up,
    // the health shows fault and recovery, and the watchdog keeps being pinged.
    let mut w = HealthWatch::new(&ns);
    let base = w
        .wait(Duration::from_secs(5), |h| {
            h.link_state() == LinkState::Streaming
        })
        .unwrap();
    fault(&ns, "imu", "stall", 5000);
    w.wait(Duration::from_secs(3), |h| {
        h.link_state() == LinkState::Stalled
    })
    .unwrap_or_else(|| panic!("stall shown in health: {:?}", w.latest));
    w.wait(Duration::from_secs(8), |h| {
        h.link_state() == LinkState::Streaming && h.stalls > base.stalls
    })
    .unwrap_or_else(|| panic!("recovery after the stall: {:?}", w.latest));
    for i in 0..10 {
        fault(&ns, "imu", "unplug", 0);
        w.wait(Duration::from_secs(3), |h| {
            h.disconnects > base.disconnects + i
        })
        .unwrap_or_else(|| panic!("unplug {i}: {:?}", w.latest));
        fault(&ns, "imu", "replug", 0);
        w.next_imu(Duration::from_secs(3))
            .unwrap_or_else(|| panic!("samples after replug {i}"));
    }
    assert!(d.is_running());
    let t_faults_done = clock.now_ns();
    let (pings, status) = fake.pings_until(t_faults_done);
    let fault_secs = (t_faults_done - t0) as f64 / 1e9;
    println!(
        "during {fault_secs:.1} s of device faults: {} watchdog pings, largest gap {:.0} ms",
        pings.len(),
        max_gap_ms(&pings)
    );
    assert!(
        max_gap_ms(&pings) < 1000.0,
        "watchdog kept alive through device faults"
    );
    assert!(
        status.iter().any(|s| s.starts_with("DEGRADED (imu")),
        "STATUS shows the stale device: {status:?}"
    );

    // A stuck thread (the wheel reader hangs 25 s after start): the pings stop.
    let hang_at = t0 + 25_000_000_000;
    let (pings, _) = fake.pings_until(hang_at + 8_000_000_000);
    let last = *pings.last().expect("pings before the hang");
    let after: Vec<_> = pings
        .iter()
        .filter(|&&t| t > hang_at + 3_500_000_000)
        .collect();
    println!(
        "wheel thread hung at +25 s: last watchdog ping {:.1} s after the hang, {} pings after +3.5 s",
        (last as f64 - hang_at as f64) / 1e9,
        after.len()
    );
    assert!(
        after.is_empty(),
        "no watchdog pings once the wheel thread stopped reporting"
    );
    assert!(
        d.lines()
            .iter()
            .any(|l| l.contains("withholding the watchdog ping")),
        "the stuck thread is logged"
    );
    assert!(
        d.is_running(),
        "a stuck thread is systemd's job to handle (restart), not a crash"
    );
    d.signal(libc::SIGTERM);
    let _ = d.wait_exit(Duration::from_secs(5));
}

/// `viwo cmd wheels` → `wheel_cmd` topic → viwod's wheel thread → the simulated STM32
/// over its pty (COBS WheelCommand): every command is forwarded, the MCU's Heartbeat
/// reports "driving" (state 2) while one is in force and "idle" (1) once the last
/// command's TTL has run out.
#[test]
fn wheel_commands_reach_the_mcu_and_expire_with_their_ttl() {
    let ns = namespace("wheel-cmd");
    let d = Daemon::spawn(&["--sim", "--no-camera"], &ns);
    assert!(
        d.wait_for_line("mcu 1", Duration::from_secs(20)).is_some(),
        "no wheel status with the MCU's heartbeat state: {:#?}",
        d.lines()
    );
    let before = d.lines().len();
    let (st, out, err) = viwo(
        &[
            "cmd",
            "wheels",
            "1.5",
            "-1.5",
            "--for-s",
            "3",
            "--ttl-ms",
            "300",
            "--rate-hz",
            "20",
        ],
        &ns,
    );
    assert!(st.success(), "viwo cmd wheels failed: {out}{err}");
    let sent: u64 = out
        .split_whitespace()
        .nth(1)
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count in {out:?}"));
    assert!(sent >= 50, "{out}");
    // Heartbeats come at 1 Hz, status lines at 1 Hz: wait for two of each after the TTL.
    std::thread::sleep(Duration::from_millis(2600));
    let lines: Vec<String> = d.lines()[before..]
        .iter()
        .filter(|l| l.contains("wheel streaming"))
        .cloned()
        .collect();
    let states: Vec<u64> = lines
        .iter()
        .filter_map(|l| status_counter(l, "wheel", "mcu"))
        .collect();
    let cmds: Vec<u64> = lines
        .iter()
        .filter_map(|l| status_counter(l, "wheel", "cmd"))
        .collect();
    println!("sent {sent}; wheel mcu states {states:?}, cmd counts {cmds:?}");
    assert!(
        states.contains(&2),
        "the MCU never reported driving: {lines:#?}"
    );
    assert_eq!(
        states.last(),
        Some(&1),
        "the MCU did not stop after the TTL: {lines:#?}"
    );
    assert_eq!(
        cmds.last(),
        Some(&sent),
        "commands forwarded vs sent: {lines:#?}"
    );
    stop(d);
}

/// The SLAM thread on the simulated camera: visual poses reach the bus at a useful rate,
/// the filter takes them as updates, and the map is saved on SIGTERM.
#[test]
fn slam_thread_feeds_visual_poses_to_the_filter_and_saves_its_map() {
    use viwo_bus::{FusionHealth, VisualPoseMsg};
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("map.db");
    let cfg = dir.path().join("slam.toml");
    std::fs::write(
        &cfg,
        format!(
            "[slam]\nenabled = true\nmap_db = {:?}\n",
            map.to_str().unwrap()
        ),
    )
    .unwrap();
    let ns = namespace("slam");
    let d = Daemon::spawn(&["--sim", "--config", cfg.to_str().unwrap()], &ns);
    assert!(
        d.wait_for_line("slam started", Duration::from_secs(30))
            .is_some(),
        "the SLAM thread did not start: {:#?}",
        d.lines()
    );
    let bus = Bus::open(&format!("hil-slam-{}", std::process::id()), &ns).unwrap();
    let poses = bus.subscriber::<VisualPoseMsg>().unwrap();
    let health = bus.subscriber::<FusionHealth>().unwrap();
    let clock = MonotonicClock::new();
    let secs = 10.0;
    let end = clock.now_ns() + (secs * 1e9) as u64;
    let (mut n, mut first, mut last) = (0u64, None, None);
    let mut newest_health = None;
    while clock.now_ns() < end {
        while let Some(p) = poses.recv().unwrap() {
            assert!(
                p.position_m.iter().all(|v| v.is_finite()),
                "visual pose {:?}",
                p.position_m
            );
            n += 1;
            first.get_or_insert(p.t_host_ns);
            last = Some(p.t_host_ns);
        }
        while let Some(h) = health.recv().unwrap() {
            newest_health = Some(h);
        }
        poses.wait(Duration::from_millis(50)).unwrap();
    }
    let span_s = match (first, last) {
        (Some(a), Some(b)) if b > a => (b - a) as f64 / 1e9,
        _ => 0.0,
    };
    let rate = if span_s > 0.0 {
        (n - 1) as f64 / span_s
    } else {
        0.0
    };
    let h = newest_health.expect("fusion_health was published");
    println!(
        "visual_pose: {n} in {secs} s ({rate:.1} Hz); fusion visual updates accepted {} rejected {}",
        h.visual_accepted, h.visual_rejected
    );
    // The camera renders 30 fps; the SLAM thread takes the newest frame and may skip
    // some on a loaded machine, but it must keep up with a good fraction.
    assert!(rate >= 5.0, "visual_pose at {rate:.1} Hz");
    assert!(
        h.visual_accepted as f64 >= 0.5 * n as f64,
        "the filter accepted {} of {n} visual poses",
        h.visual_accepted
    );
    stop(d);
    let size = std::fs::metadata(&map).map(|m| m.len()).unwrap_or(0);
    println!("map saved: {size} bytes");
    assert!(size > 0, "no map at {}", map.display());
}

/// Map saved by one run, the daemon restarted in localization mode on it: the first
/// localized pose comes within 2 s of the SLAM's start (the simulated robot starts where
/// the mapping run started: a known place from the first frame).
#[test]
fn restarted_in_localization_mode_the_daemon_relocalizes_in_its_saved_map() {
    use viwo_bus::VisualPoseMsg;
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("map.db");
    let config = |mode: &str| {
        let cfg = dir.path().join(format!("{mode}.toml"));
        std::fs::write(
            &cfg,
            format!(
                "[slam]\nenabled = true\nmode = {mode:?}\nmap_db = {:?}\n",
                map.to_str().unwrap()
            ),
        )
        .unwrap();
        cfg
    };
    let mapping = config("mapping");
    let ns = namespace("reloc-map");
    let d = Daemon::spawn(&["--sim", "--config", mapping.to_str().unwrap()], &ns);
    assert!(
        d.wait_for_line("slam started", Duration::from_secs(30))
            .is_some(),
        "the SLAM thread did not start: {:#?}",
        d.lines()
    );
    std::thread::sleep(Duration::from_secs(10));
    stop(d);
    let size = std::fs::metadata(&map).map(|m| m.len()).unwrap_or(0);
    assert!(size > 0, "no map at {}", map.display());

    let localization = config("localization");
    let ns = namespace("reloc-loc");
    let clock = MonotonicClock::new();
    let bus = Bus::open(&format!("hil-reloc-{}", std::process::id()), &ns).unwrap();
    let poses = bus.subscriber::<VisualPoseMsg>().unwrap();
    let t_spawn = clock.now_ns();
    let d = Daemon::spawn(&["--sim", "--config", localization.to_str().unwrap()], &ns);
    assert!(
        d.wait_for_line("slam started", Duration::from_secs(30))
            .is_some(),
        "the SLAM thread did not start: {:#?}",
        d.lines()
    );
    let t_started = clock.now_ns();
    let deadline = t_started + 10_000_000_000;
    let first = loop {
        if let Some(p) = poses.recv().unwrap() {
            break Some(p);
        }
        if clock.now_ns() > deadline {
            break None;
        }
        poses.wait(Duration::from_millis(50)).unwrap();
    };
    let p = first.unwrap_or_else(|| {
        panic!(
            "no localized pose within 10 s of the SLAM's start in localization mode: {:#?}",
            d.lines()
        )
    });
    let after_start_s = p.t_host_ns.saturating_sub(t_started) as f64 / 1e9;
    let after_spawn_s = p.t_host_ns.saturating_sub(t_spawn) as f64 / 1e9;
    println!(
        "map {size} bytes; localized: first pose's image {after_start_s:.3} s after \"slam started\" \
         was seen, {after_spawn_s:.3} s after the daemon was spawned"
    );
    assert!(
        after_start_s <= 2.0,
        "relocalized {after_start_s:.3} s after start"
    );
    stop(d);
}
