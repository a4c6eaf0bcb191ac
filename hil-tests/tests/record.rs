//! The field log end to end: a `viwod --sim` recording read by the Python MCAP tools
//! with exact counts and values, SIGKILL during recording, and a full disk.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use viwo_bus::{
    Bus, CameraInfo, DeviceHealth, DeviceKind, ImuSample, LinkState, Odometry, RgbdFrame,
    VisualPoseMsg,
};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_hil_tests::{Daemon, bin, namespace};

fn python() -> Option<PathBuf> {
    let venv = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../target/pyenv/bin/python"
    ));
    let py = if venv.exists() {
        venv.to_path_buf()
    } else {
        PathBuf::from("python3")
    };
    let ok = Command::new(&py)
        .args(["-c", "import mcap, mcap_ros2"])
        .status()
        .is_ok_and(|s| s.success());
    if ok {
        Some(py)
    } else {
        assert!(
            std::env::var_os("VIWO_REQUIRE_CROSSCHECK").is_none(),
            "python mcap + mcap-ros2-support missing (scripts/setup.sh installs them)"
        );
        println!("skipped: python mcap / mcap-ros2-support not installed");
        None
    }
}

/// What scripts/check_mcap.py reads from a log.
struct PyLog {
    counts: BTreeMap<String, u64>,
    /// Per JSON channel: the field names of its messages.
    fields: BTreeMap<String, Vec<String>>,
    imu: Vec<[f64; 7]>,
    /// Per CompressedImage topic: format and the kinds its headers declare, counted.
    images: serde_json::Value,
}

fn read_with_python(py: &Path, file: &Path) -> PyLog {
    let script = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scripts/check_mcap.py"
    ));
    let out = Command::new(py).arg(script).arg(file).output().unwrap();
    assert!(
        out.status.success(),
        "python could not read {}: {}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let counts = v["topics"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, t)| (k.clone(), t["count"].as_u64().unwrap()))
        .collect();
    let imu = v["imu"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let a: Vec<f64> = r
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            [a[0], a[1], a[2], a[3], a[4], a[5], a[6]]
        })
        .collect();
    let fields = v["topics"]
        .as_object()
        .unwrap()
        .iter()
        .filter_map(|(k, t)| {
            let f = t["fields"].as_array()?;
            Some((
                k.clone(),
                f.iter().map(|x| x.as_str().unwrap().to_string()).collect(),
            ))
        })
        .collect();
    PyLog {
        counts,
        fields,
        imu,
        images: v["images"].clone(),
    }
}

fn write_config(dir: &Path, extra: &str) -> PathBuf {
    let p = dir.join("viwod.toml");
    std::fs::write(&p, extra).unwrap();
    p
}

/// The core log files (IMU, wheels, odometry, TF...), oldest first.
fn log_files(dir: &Path) -> Vec<PathBuf> {
    mcap_files(dir, false)
}

/// The camera files (`*.camera.mcap`), oldest first.
fn camera_files(dir: &Path) -> Vec<PathBuf> {
    mcap_files(dir, true)
}

fn mcap_files(dir: &Path, camera: bool) -> Vec<PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .filter(|p| viwo_record::log::is_camera_file(p) == camera)
        .collect();
    v.sort();
    v
}

fn viwo_out(args: &[&str]) -> (bool, String) {
    let out = Command::new(bin("viwo")).args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr),
    )
}

#[test]
fn a_recording_is_read_by_python_mcap_with_the_published_counts_and_values() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    let secs: u64 = std::env::var("VIWO_RECORD_TEST_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    // camera frames at 3 Hz: every topic is in the log without gigabytes of images
    let cfg = write_config(dir.path(), "[log]\ncamera_max_hz = 3\nmin_free_mib = 16\n");
    let ns = namespace("record");
    let d = Daemon::spawn(
        &[
            "--sim",
            "--config",
            cfg.to_str().unwrap(),
            "--log-dir",
            logs.to_str().unwrap(),
            "--duration",
            &secs.to_string(),
            // the live view too (no client), so that its health topic is in the log
            "--view",
            "127.0.0.1:0",
        ],
        &ns,
    );
    let bus = Bus::open(&format!("hil-rec-{}", std::process::id()), &ns).unwrap();
    let imu = bus.subscriber::<ImuSample>().unwrap();
    let health = bus.subscriber::<DeviceHealth>().unwrap();
    let mut published: HashMap<u8, u64> = HashMap::new();
    let mut seen: HashMap<u64, ImuSample> = HashMap::new(); // by seq
    let mut d = d;
    // Wheel commands while it records: each one and its fate are in the log.
    let mut cmd: Option<std::process::Child> = None;
    while d.is_running() {
        imu.wait(Duration::from_millis(100)).unwrap();
        while let Some(s) = imu.recv().unwrap() {
            seen.insert(s.seq, s);
        }
        if cmd.is_none() && seen.len() > 400 {
            cmd = Some(
                Command::new(bin("viwo"))
                    .args(["--namespace", &ns, "cmd", "wheels", "0.5", "0.5"])
                    .args(["--for-s", "1", "--rate-hz", "20"])
                    .stdout(std::process::Stdio::null())
                    .spawn()
                    .unwrap(),
            );
        }
        while let Some(h) = health.recv().unwrap() {
            published.insert(h.device, h.published);
        }
    }
    while let Some(h) = health.recv().unwrap() {
        published.insert(h.device, h.published);
    }
    let (st, _) = d.wait_exit(Duration::from_secs(10)).unwrap();
    assert!(st.success(), "{:#?}", d.lines());
    let sent_ok = cmd.expect("wheel commands sent").wait().unwrap().success();
    assert!(sent_ok, "viwo cmd wheels");
    let files = log_files(&logs);
    assert_eq!(files.len(), 1, "{files:?}");
    let log = read_with_python(&py, &files[0]);
    println!("python mcap + mcap-ros2-support decoded: {:?}", log.counts);
    // The camera images are in their own file next to it, as image_transport's
    // compressed (JPEG) and compressedDepth (PNG) write them.
    let cams = camera_files(&logs);
    assert_eq!(cams.len(), 1, "{cams:?}");
    assert_eq!(
        viwo_record::log::camera_twin(&files[0]).as_deref(),
        Some(cams[0].as_path())
    );
    let cam = read_with_python(&py, &cams[0]);
    println!(
        "camera file: {:?}, image headers: {}",
        cam.counts, cam.images
    );
    let color = cam.counts["/camera/color/image_raw/compressed"];
    let depth = cam.counts["/camera/depth/image_raw/compressedDepth"];
    // 3 Hz over the run (the first frames come after start-up)
    assert!(color as f64 >= 2.0 * secs as f64, "{color} colour images");
    assert_eq!(color, depth);
    let c = &cam.images["/camera/color/image_raw/compressed"];
    assert_eq!(c["format"], "rgb8; jpeg compressed bgr8");
    assert_eq!(c["kinds"]["jpeg 640x480 3ch"].as_u64(), Some(color), "{c}");
    let d = &cam.images["/camera/depth/image_raw/compressedDepth"];
    assert_eq!(d["format"], "16UC1; compressedDepth png");
    assert_eq!(
        d["kinds"]["png 640x480 16bit color0 at 12"].as_u64(),
        Some(depth),
        "{d}"
    );
    let (ok, info) = viwo_out(&["log", "info", logs.to_str().unwrap()]);
    println!("{info}");
    assert!(
        ok && info.contains("MB/h") && info.contains("keep: core"),
        "{info}"
    );
    let imu_pub = published[&(DeviceKind::Imu as u8)];
    let wheel_pub = published[&(DeviceKind::Wheel as u8)];
    println!(
        "daemon published: imu {imu_pub}, wheel {wheel_pub}; this test received {} imu samples",
        seen.len()
    );
    assert_eq!(
        log.counts["/imu"], imu_pub,
        "every published IMU sample is in the log"
    );
    assert_eq!(log.counts["/viwo/imu"], imu_pub);
    assert_eq!(log.counts["/wheel/joint_states"], wheel_pub);
    assert_eq!(log.counts["/viwo/wheel"], wheel_pub);
    for topic in [
        "/odom_combined",
        "/tf",
        "/tf_static",
        "/diagnostics",
        "/camera/color/camera_info",
        "/viwo/visual_pose",
        "/viwo/sim_truth",
    ] {
        assert!(
            log.counts.get(topic).copied().unwrap_or(0) > 0,
            "{topic} recorded"
        );
    }
    // Every bus topic without a ROS 2 message is in the log too, as JSON that decodes
    // to the message's fields (the daemon publishes each of them at 1 Hz or more).
    let json = viwo_record::recorder::json_channels();
    assert!(json.len() >= 4, "{json:?}");
    let commands = log.counts.get("/viwo/wheel_cmd").copied().unwrap_or(0);
    assert!(commands >= 20, "{commands} wheel commands in the log");
    for (name, ch) in json {
        let n = log.counts.get(ch.topic).copied().unwrap_or(0);
        if *name == "wheel_cmd_fate" {
            // One per command, not a rate.
            assert_eq!(n, commands, "a fate for every command in the log");
        } else if *name == "cloud" {
            // With each grid, when the map changed (and no sooner than the map worker's
            // bound allows), not a rate.
            let maps = log.counts.get("/map").copied().unwrap_or(0);
            assert!(
                n >= 1,
                "{name}: {n} messages on {} ({maps} grids)",
                ch.topic
            );
        } else {
            assert!(
                n as f64 >= 0.5 * secs as f64,
                "{name}: {n} messages on {}",
                ch.topic
            );
        }
        let fields = &log.fields[ch.topic];
        assert!(
            fields.iter().any(|f| f == "t_host_ns"),
            "{name}: fields {fields:?}"
        );
    }
    // decoded IMU values equal the published ones, bit for bit (CDR keeps f64); the
    // log holds every sample in publish order, so its k-th IMU message is seq k + 1
    let mut compared = 0;
    for (k, r) in log.imu.iter().enumerate() {
        if let Some(s) = seen.get(&(k as u64 + 1)) {
            assert_eq!(r[0] as u64, s.t_host_ns, "stamp of seq {}", s.seq);
            assert_eq!([r[1], r[2], r[3]], s.gyro_rad_s, "gyro of seq {}", s.seq);
            assert_eq!([r[4], r[5], r[6]], s.accel_m_s2, "accel of seq {}", s.seq);
            compared += 1;
        }
    }
    println!("{compared} IMU samples compared value for value");
    assert!(
        compared as f64 >= 0.95 * imu_pub as f64,
        "{compared} of {imu_pub}"
    );
}

#[test]
fn sigkill_during_recording_keeps_everything_up_to_the_last_second() {
    let py = python();
    let clock = MonotonicClock::new();
    let mut worst_loss_ms = 0.0f64;
    for round in 0..10u64 {
        let dir = tempfile::tempdir().unwrap();
        let logs = dir.path().join("logs");
        let ns = namespace(&format!("kill{round}"));
        let d = Daemon::spawn(
            &["--sim", "--no-camera", "--log-dir", logs.to_str().unwrap()],
            &ns,
        );
        assert!(
            d.wait_for_line("imu streaming", Duration::from_secs(20))
                .is_some(),
            "{:#?}",
            d.lines()
        );
        // vary where in the chunk cycle the kill lands
        let wait_ns = 1_500_000_000 + round * 137_000_000;
        let until = clock.now_ns() + wait_ns;
        clock.sleep_until_ns(until);
        let t_kill = clock.now_ns();
        d.signal(libc::SIGKILL);
        let mut d = d;
        d.wait_exit(Duration::from_secs(5)).expect("killed");
        let files = log_files(&logs);
        assert_eq!(files.len(), 1);
        let (ok, info) = viwo_out(&["log", "info", files[0].to_str().unwrap()]);
        assert!(ok && info.contains("cut short"), "{info}");
        let last = viwo_record::LogFile::open(&files[0])
            .unwrap()
            .info()
            .unwrap()
            .span_ns()
            .unwrap()
            .1;
        let loss_ms = (t_kill as f64 - last as f64) / 1e6;
        worst_loss_ms = worst_loss_ms.max(loss_ms);
        assert!(
            loss_ms <= 1000.0,
            "round {round}: data ends {loss_ms:.0} ms before the kill"
        );
        let cut_size = std::fs::metadata(&files[0]).unwrap().len();
        let (ok, rec) = viwo_out(&["log", "recover", files[0].to_str().unwrap()]);
        assert!(ok, "{rec}");
        assert!(viwo_record::LogFile::open(&files[0]).unwrap().is_complete());
        // The bytes it read from are kept; a complete file is not written again.
        let orig = files[0].with_extension("mcap.orig");
        assert_eq!(
            std::fs::metadata(&orig).map(|m| m.len()).ok(),
            Some(cut_size),
            "{rec}"
        );
        let bytes = std::fs::read(&files[0]).unwrap();
        let (ok, again) = viwo_out(&["log", "recover", files[0].to_str().unwrap()]);
        assert!(ok && again.contains("left as it is"), "{again}");
        assert_eq!(std::fs::read(&files[0]).unwrap(), bytes);
        if let Some(py) = &py {
            let log = read_with_python(py, &files[0]);
            assert!(log.counts["/imu"] > 100, "{:?}", log.counts);
        }
    }
    println!(
        "10 SIGKILLs: at most {worst_loss_ms:.0} ms of data before the kill was lost (bound 1000 ms)"
    );
}

#[test]
fn a_full_disk_stops_logging_but_not_fusion_and_the_file_stays_valid() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        println!("skipped: mounting a small tmpfs needs root (CI runs as root)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("small");
    std::fs::create_dir(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=5m", "tmpfs"])
        .arg(&mnt)
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        println!("skipped: cannot mount a tmpfs here");
        return;
    }
    struct Unmount(PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(&self.0).status();
        }
    }
    let _guard = Unmount(mnt.clone());
    // camera frames fill 5 MiB in about a second
    let cfg = write_config(
        dir.path(),
        "[log]\nmin_free_mib = 1.0\nchunk_size_kib = 512\nfsync = false\n",
    );
    let ns = namespace("diskfull");
    let mut d = Daemon::spawn(
        &[
            "--sim",
            "--config",
            cfg.to_str().unwrap(),
            "--log-dir",
            mnt.to_str().unwrap(),
        ],
        &ns,
    );
    let bus = Bus::open(&format!("hil-df-{}", std::process::id()), &ns).unwrap();
    let health = bus.subscriber::<DeviceHealth>().unwrap();
    let odom = bus.subscriber::<Odometry>().unwrap();
    let clock = MonotonicClock::new();
    let end = clock.now_ns() + 40_000_000_000;
    let mut full = None;
    while clock.now_ns() < end && full.is_none() {
        health.wait(Duration::from_millis(100)).unwrap();
        while let Some(h) = health.recv().unwrap() {
            if h.kind() == DeviceKind::Recorder && h.last_error.as_str().starts_with("disk full") {
                full = Some(h);
            }
        }
    }
    let full = full.unwrap_or_else(|| panic!("no disk-full report: {:#?}", d.lines()));
    println!(
        "recorder health on the full tmpfs: state {:?}, error: {}",
        full.link_state(),
        full.last_error.as_str()
    );
    assert_eq!(full.link_state(), LinkState::Stalled);
    // fusion goes on
    while odom.recv().unwrap().is_some() {}
    let t0 = clock.now_ns();
    let mut n = 0u64;
    while clock.now_ns() - t0 < 2_000_000_000 {
        odom.wait(Duration::from_millis(100)).unwrap();
        while odom.recv().unwrap().is_some() {
            n += 1;
        }
    }
    let rate = n as f64 / ((clock.now_ns() - t0) as f64 / 1e9);
    println!("odom_combined while the disk is full: {rate:.1} Hz");
    assert!(rate > 150.0, "fusion keeps running: {rate} Hz");
    assert!(d.is_running());
    d.signal(libc::SIGTERM);
    d.wait_exit(Duration::from_secs(10)).unwrap();
    let files = log_files(&mnt);
    assert!(!files.is_empty());
    for f in files.iter().chain(&camera_files(&mnt)) {
        let log = viwo_record::LogFile::open(f).unwrap();
        assert!(
            log.is_complete(),
            "{} was finished before the disk filled",
            f.display()
        );
        if let Some(py) = python() {
            // python reads every file; the core ones hold the IMU
            let l = read_with_python(&py, f);
            if !viwo_record::log::is_camera_file(f) {
                assert!(l.counts.get("/imu").copied().unwrap_or(0) > 0);
            }
        }
    }
}

fn number_after(text: &str, key: &str) -> f64 {
    let line = text
        .lines()
        .find(|l| l.contains(key))
        .unwrap_or_else(|| panic!("no `{key}` in:\n{text}"));
    let rest = &line[line.find(key).unwrap() + key.len()..];
    rest.split_whitespace()
        .next()
        .and_then(|v| {
            v.trim_matches(|c: char| !(c.is_ascii_digit() || c == '.'))
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("no number after `{key}` in {line:?}"))
}

/// A bad run replayed at the desk: a `viwod --sim` recording (s-path, camera frames at
/// 15 Hz, compressed as on the robot) through `viwo replay --pipeline` — the filter alone, deterministic, then the
/// SLAM ⇄ filter closed loop over the logged RGB-D frames, scored against the logged
/// simulator truth — and `viwo replay` back onto the bus at 4× speed.
#[test]
fn a_recording_replays_through_the_filter_and_the_slam_and_onto_the_bus() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    let cfg = write_config(
        dir.path(),
        "[log]\ncamera_max_hz = 15\n[sim]\ntrajectory = \"s-path\"\n",
    );
    let ns = namespace("replay");
    let mut d = Daemon::spawn(
        &[
            "--sim",
            "--config",
            cfg.to_str().unwrap(),
            "--log-dir",
            logs.to_str().unwrap(),
            "--duration",
            "15",
        ],
        &ns,
    );
    let (st, _) = d.wait_exit(Duration::from_secs(40)).unwrap();
    assert!(st.success(), "{:#?}", d.lines());
    let files = log_files(&logs);
    assert_eq!(files.len(), 1, "{files:?}");
    let log = files[0].to_str().unwrap();
    let (tum, map) = (dir.path().join("slam.tum"), dir.path().join("map.db"));

    let (ok, out) = viwo_out(&[
        "replay",
        "--pipeline",
        log,
        "--config",
        cfg.to_str().unwrap(),
        "--slam-out",
        tum.to_str().unwrap(),
        "--map",
        map.to_str().unwrap(),
    ]);
    println!("{out}");
    assert!(ok, "{out}");
    let digest = |o: &str| {
        o.lines()
            .find_map(|l| l.split("digest ").nth(1).map(str::to_owned))
            .unwrap_or_else(|| panic!("no digest in {o}"))
    };
    let imu = number_after(&out, "pipeline:") as u64;
    assert!(imu > 2500, "{imu} IMU samples in 15 s");
    // The SLAM tracked the logged frames and its poses match the simulator's truth.
    let frames = number_after(&out, "slam (viwo):");
    let tracked = number_after(&out, "tracked");
    // 15 s at 15 fps is 225; the debug-build renderer drops frames on a loaded machine
    assert!(frames >= 50.0, "{frames} RGB-D frames from 15 s at 15 fps");
    assert!(tracked >= 0.9 * frames, "tracked {tracked} of {frames}");
    let ape = number_after(&out, "truth: slam  rmse");
    assert!(ape > 0.0 && ape < 0.05, "APE {ape} m: {out}");
    // The live run's SLAM poses are in the log: the replay (15 fps of the live 30)
    // tracks the same way. (A loaded machine makes the live SLAM skip frames: it takes
    // the newest; the logged ones it skipped have no live pose to compare.)
    assert!(
        number_after(&out, "vs the live SLAM:") >= 0.5 * frames,
        "{out}"
    );
    let live_rms = number_after(&out, "position difference rms");
    assert!(live_rms < 0.05, "replayed vs live SLAM {live_rms} m: {out}");
    let fused = number_after(&out, "truth: fused rmse");
    assert!(fused > 0.0 && fused < 0.05, "fused APE {fused} m: {out}");
    let rows = std::fs::read_to_string(&tum)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .count();
    assert_eq!(rows as f64, frames, "one T_map_base per frame");
    let (ok, info) = viwo_out(&["map", "info", map.to_str().unwrap()]);
    assert!(ok && number_after(&info, "Nodes:") >= 3.0, "{info}");

    // Deterministic: the filter alone gives the same outputs again.
    let (ok, again) = viwo_out(&[
        "replay",
        "--pipeline",
        log,
        "--config",
        cfg.to_str().unwrap(),
        "--no-slam",
    ]);
    assert!(ok, "{again}");
    assert_eq!(digest(&again), digest(&out));
    assert!(again.contains("not replayed (--no-slam)"), "{again}");

    // A log cut short (a crash): replayed up to its last intact record, and said so.
    let bytes = std::fs::read(log).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let (ok, part) = viwo_out(&["replay", "--pipeline", cut.to_str().unwrap(), "--no-slam"]);
    assert!(ok, "{part}");
    assert!(part.contains("cut short"), "{part}");
    let imu_part = number_after(&part, "pipeline:") as u64;
    assert!(
        imu_part > 0 && imu_part < imu,
        "{imu_part} of {imu}: {part}"
    );

    // Onto the bus at 4× speed: every logged IMU sample arrives, stamps as recorded, and
    // the camera frames and camera_info with them.
    let bus = Bus::open(&format!("hil-replay-{}", std::process::id()), &ns).unwrap();
    let sub = bus.subscriber::<ImuSample>().unwrap();
    let cam = bus.subscriber::<RgbdFrame>().unwrap();
    let info = bus.subscriber::<CameraInfo>().unwrap();
    let mut child = Command::new(bin("viwo"))
        .args(["--namespace", &ns, "replay", log, "--rate", "4"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (mut n, mut last, mut ordered) = (0u64, 0u64, true);
    let mut disorder: Vec<(u64, u64, u64)> = Vec::new();
    let (mut n_frames, mut last_frame, mut frames_ok) = (0u64, 0u64, true);
    let mut infos: Vec<CameraInfo> = Vec::new();
    let mut drain = || {
        while let Some(s) = sub.recv().unwrap() {
            if s.t_host_ns <= last && disorder.len() < 5 {
                disorder.push((n, last, s.t_host_ns));
            }
            ordered &= s.t_host_ns > last;
            last = s.t_host_ns;
            n += 1;
        }
        while let Some(f) = cam.recv_sample().unwrap() {
            frames_ok &= f.t_host_ns > last_frame
                && (f.width, f.height) == (640, 480)
                && f.flags == RgbdFrame::HAS_COLOR | RgbdFrame::HAS_DEPTH
                && f.depth().iter().any(|&d| d > 0);
            last_frame = f.t_host_ns;
            n_frames += 1;
        }
        while let Some(c) = info.recv().unwrap() {
            infos.push(c);
        }
    };
    while child.try_wait().unwrap().is_none() {
        sub.wait(Duration::from_millis(50)).unwrap();
        drain();
    }
    drain();
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    println!(
        "bus replay: {n} IMU samples, {n_frames} of {frames} camera frames, {} camera_info received; {err}",
        infos.len()
    );
    assert_eq!(n, imu, "{err}");
    assert!(
        ordered,
        "stamps in recorded order; first (index, previous, this): {disorder:?}"
    );
    // the camera topic keeps 2 frames per subscriber: a slow reader may miss some
    assert!(
        n_frames as f64 >= 0.8 * frames,
        "{n_frames} of {frames} frames"
    );
    assert!(
        frames_ok,
        "frames as recorded: 640×480, color + depth, in order"
    );
    let c = infos.last().expect("camera_info replayed");
    assert!((c.width, c.height) == (640, 480) && c.fx > 100.0, "{c:?}");

    // Into a live viwod without devices (`--bus-input`): its filter and SLAM threads run
    // on the replayed samples and frames and publish as on the robot.
    let ns2 = namespace("replay-live");
    let mut live = Daemon::spawn(&["--bus-input", "--duration", "20"], &ns2);
    assert!(
        live.wait_for_line("viwod running", Duration::from_secs(10))
            .is_some(),
        "{:#?}",
        live.lines()
    );
    let bus2 = Bus::open(&format!("hil-replay-live-{}", std::process::id()), &ns2).unwrap();
    let odom = bus2.subscriber::<Odometry>().unwrap();
    let vis = bus2.subscriber::<VisualPoseMsg>().unwrap();
    let mut child = Command::new(bin("viwo"))
        .args(["--namespace", &ns2, "replay", log, "--rate", "2"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (mut n_odom, mut n_vis) = (0u64, 0u64);
    let mut count = || {
        while odom.recv().unwrap().is_some() {
            n_odom += 1;
        }
        while vis.recv().unwrap().is_some() {
            n_vis += 1;
        }
    };
    while child.try_wait().unwrap().is_none() {
        odom.wait(Duration::from_millis(50)).unwrap();
        count();
    }
    // the last frames still in the SLAM
    std::thread::sleep(Duration::from_millis(500));
    count();
    assert!(child.wait().unwrap().success());
    live.signal(libc::SIGTERM);
    let (st, _) = live.wait_exit(Duration::from_secs(10)).unwrap();
    assert!(st.success(), "{:#?}", live.lines());
    println!("live viwod on the replay: {n_odom} odom_combined, {n_vis} visual_pose");
    assert!(
        n_odom as f64 >= 0.5 * imu as f64,
        "{n_odom} outputs for {imu} IMU samples"
    );
    assert!(
        n_vis as f64 >= 0.5 * frames,
        "{n_vis} visual poses for {frames} frames"
    );
}
