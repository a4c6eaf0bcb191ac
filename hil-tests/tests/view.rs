//! `viwod --sim --view` against a real client of the Foxglove WebSocket protocol: the
//! Python `websockets` client of `hil-tests/view/client.py` (subprotocol
//! `foxglove.sdk.v1`) reads `serverInfo` and `advertise`, subscribes to every channel,
//! decodes each message with `mcap-ros2-support`'s ROS 2 decoder from the advertised
//! schema (JSON for viwo's own), and joins again late for the latched `/map` and
//! `/tf_static`. What it decoded is compared with the bus, read at the same time with
//! `viwo echo`.
//!
//! The server listens on 127.0.0.1 only (no discovery protocol: plain TCP on loopback).
//! Needs the venv of `scripts/setup.sh` (`target/pyenv` with `websockets`,
//! `mcap-ros2-support` and Pillow); skipped without it unless
//! `VIWO_REQUIRE_CROSSCHECK=1` (the test command).

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use viwo_core::time::{Clock, MonotonicClock};
use viwo_hil_tests::{Daemon, bin, echo_to_file as echo, json_lines, namespace};

fn python() -> Option<PathBuf> {
    let py = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/pyenv/bin/python");
    let ok = Command::new(&py)
        .args(["-c", "import websockets, mcap_ros2._dynamic, PIL"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    ok.then_some(py)
}

/// The venv's Python, or `None` after saying the test is skipped (a failure instead
/// under `VIWO_REQUIRE_CROSSCHECK=1`, the test command).
fn python_or_skip() -> Option<PathBuf> {
    let py = python();
    if py.is_none() {
        assert!(
            std::env::var_os("VIWO_REQUIRE_CROSSCHECK").is_none(),
            "VIWO_REQUIRE_CROSSCHECK=1 but target/pyenv lacks websockets / mcap-ros2-support"
        );
        println!("skipped: no target/pyenv with websockets (scripts/setup.sh)");
    }
    py
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn a_foxglove_client_sees_the_bus_live() {
    let Some(py) = python_or_skip() else {
        return;
    };
    let ns = namespace("view");
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (odom_bus, map_bus, cloud_bus, statics_bus) = (
        d.join("odom.jsonl"),
        d.join("map.jsonl"),
        d.join("cloud.jsonl"),
        d.join("tf_static.jsonl"),
    );
    let mut echoes = [
        echo(&ns, "odom_combined", &odom_bus),
        echo(&ns, "map", &map_bus),
        echo(&ns, "cloud", &cloud_bus),
        echo(&ns, "tf_static", &statics_bus),
    ];
    let cfg = d.join("viwod.toml");
    std::fs::write(&cfg, "[slam.grid]\npublish_period_s = 2\n").unwrap();
    let addr = format!("127.0.0.1:{}", free_port());
    let mut daemon = Daemon::spawn(
        &["--sim", "--config", cfg.to_str().unwrap(), "--view", &addr],
        &ns,
    );
    assert!(
        daemon
            .wait_for_line("viwod running", Duration::from_secs(30))
            .is_some(),
        "viwod did not start:\n{}",
        daemon.lines().join("\n")
    );
    // the first keyframes and a grid
    std::thread::sleep(Duration::from_secs(3));
    let out = d.join("client.json");
    let st = Command::new(&py)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("view/client.py"))
        .args([
            &format!("ws://{addr}"),
            out.to_str().unwrap(),
            "--seconds",
            "8",
        ])
        .status()
        .unwrap();
    daemon.signal(libc::SIGINT);
    let exit = daemon.wait_exit(Duration::from_secs(20));
    for e in &mut echoes {
        let _ = e.kill();
        let _ = e.wait();
    }
    assert!(st.success(), "the client failed: {st:?}");
    assert!(
        exit.is_some_and(|(s, _)| s.success()),
        "viwod did not stop cleanly: {exit:?}\n{}",
        daemon.lines().join("\n")
    );
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();

    // --- the handshake and the channels -------------------------------------------------
    assert_eq!(c["subprotocol"], "foxglove.sdk.v1");
    assert_eq!(c["server_info"]["name"], "viwod");
    let channels: Vec<(String, String, String)> = c["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|ch| {
            (
                ch["topic"].as_str().unwrap().to_string(),
                ch["schemaName"].as_str().unwrap().to_string(),
                ch["encoding"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let want = [
        (
            "/camera/color/image_raw/compressed",
            "sensor_msgs/msg/CompressedImage",
            "cdr",
        ),
        ("/camera/depth", "sensor_msgs/msg/Image", "cdr"),
        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", "cdr"),
        ("/imu/data", "sensor_msgs/msg/Imu", "cdr"),
        ("/map", "nav_msgs/msg/OccupancyGrid", "cdr"),
        ("/odom", "nav_msgs/msg/Odometry", "cdr"),
        ("/slam/cloud", "sensor_msgs/msg/PointCloud2", "cdr"),
        (
            "/slam/pose",
            "geometry_msgs/msg/PoseWithCovarianceStamped",
            "cdr",
        ),
        ("/tf", "tf2_msgs/msg/TFMessage", "cdr"),
        ("/tf_static", "tf2_msgs/msg/TFMessage", "cdr"),
        ("/viwo/fusion_health", "viwo::FusionHealth", "json"),
    ];
    let want: Vec<(String, String, String)> = want
        .iter()
        .map(|(a, b, e)| (a.to_string(), b.to_string(), e.to_string()))
        .collect();
    assert_eq!(channels, want);
    let watched = c["watched_s"].as_f64().unwrap();
    let topics = &c["topics"];
    let count = |t: &str| topics[t]["count"].as_u64().unwrap_or(0);
    // rates by the messages' own stamps (the bus clock), not by how fast the client ran
    let rate_of = |t: &str| {
        let (a, b) = (
            topics[t]["first_log_ns"].as_u64().unwrap_or(0),
            topics[t]["last_log_ns"].as_u64().unwrap_or(0),
        );
        (count(t).saturating_sub(1)) as f64 / ((b.saturating_sub(a)) as f64 * 1e-9).max(1e-9)
    };
    println!("received in {watched:.2} s: {topics}");

    // --- /odom: at 50 Hz, every message a bus odometry, value for value -----------------
    let odom = c["odom"].as_array().unwrap();
    let rate = rate_of("/odom");
    assert!(
        (45.0..=55.0).contains(&rate),
        "/odom at {rate:.1} Hz, configured 50"
    );
    let bus: HashMap<u64, serde_json::Value> = json_lines(&odom_bus)
        .into_iter()
        .map(|v| (v["t_host_ns"].as_u64().unwrap(), v))
        .collect();
    for o in odom {
        let t = o[0].as_u64().unwrap();
        assert_eq!(o[1].as_u64(), Some(t), "log time = header stamp");
        assert_eq!(
            (o[2].as_str(), o[3].as_str()),
            (Some("odom"), Some("base_link"))
        );
        let b = bus
            .get(&t)
            .unwrap_or_else(|| panic!("/odom at {t} is not a bus odom_combined stamp"));
        let pos = b["position_m"].as_array().unwrap();
        let q = b["orientation_xyzw"].as_array().unwrap();
        for (i, v) in pos.iter().chain(q).enumerate() {
            let got = o[4 + i].as_f64().unwrap();
            assert!(
                (got - v.as_f64().unwrap()).abs() <= 1e-12,
                "field {i} at {t}: view {got} vs bus {v}"
            );
        }
    }
    println!(
        "/odom: {} messages ({rate:.1} Hz), each a bus odometry exactly",
        odom.len()
    );

    // --- the other streams at their rates -----------------------------------------------
    let imu_rate = rate_of("/imu/data");
    assert!(imu_rate > 180.0, "/imu/data at {imu_rate:.1} Hz");
    assert!(
        rate_of("/slam/pose") > 10.0,
        "/slam/pose: {}",
        count("/slam/pose")
    );
    assert!(
        count("/diagnostics") >= 6,
        "/diagnostics: {}",
        count("/diagnostics")
    );
    assert!(c["fusion_health"]["imu_accepted"].as_u64().unwrap() > 0);
    let images = c["images"].as_array().unwrap();
    let jpeg_rate = rate_of("/camera/color/image_raw/compressed");
    assert!(
        (4.0..=6.0).contains(&jpeg_rate),
        "JPEG at {jpeg_rate:.1} Hz, configured 5"
    );
    for im in images {
        assert_eq!(im["size"], serde_json::json!([640, 480]), "{im}");
        assert!(
            im["distinct"].as_u64().unwrap() > 16,
            "a uniform image: {im}"
        );
    }
    let depth = c["depth"].as_array().unwrap();
    assert!(
        !depth.is_empty() && rate_of("/camera/depth") <= 1.5,
        "{} depth images",
        depth.len()
    );
    for dm in depth {
        assert_eq!(
            (dm["width"].as_u64(), dm["height"].as_u64()),
            (Some(640), Some(480))
        );
        assert_eq!(dm["encoding"], "16UC1");
        assert_eq!(dm["bytes"].as_u64(), Some(640 * 480 * 2));
    }
    let tf: Vec<String> = c["tf"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.to_string())
        .collect();
    assert!(
        tf.contains(&r#"["odom","base_link"]"#.to_string()),
        "{tf:?}"
    );
    assert!(tf.contains(&r#"["map","odom"]"#.to_string()), "{tf:?}");

    // --- /map: the bus's grids, cell counts and all -------------------------------------
    let bus_maps: HashMap<u64, serde_json::Value> = json_lines(&map_bus)
        .into_iter()
        .map(|v| (v["t_host_ns"].as_u64().unwrap(), v))
        .collect();
    let maps = c["maps"].as_array().unwrap();
    assert!(
        maps.len() >= 2,
        "{} grids in 8 s at a 2 s period",
        maps.len()
    );
    let check_grid = |g: &serde_json::Value| {
        let t = g["stamp_ns"].as_u64().unwrap();
        let b = bus_maps
            .get(&t)
            .unwrap_or_else(|| panic!("a /map at {t} that the bus never had"));
        for k in ["width", "height", "free", "occupied", "occupied_index_sum"] {
            assert_eq!(g[k], b[k], "{k}: view {g} vs bus {b}");
        }
        assert!(b["occupied"].as_u64().unwrap() > 0, "an empty grid: {b}");
        assert_eq!(g["frame_id"], "map");
    };
    maps.iter().for_each(check_grid);

    // --- a late joiner gets the latched channels at once --------------------------------
    let late = &c["late"];
    println!("late joiner: {late}");
    assert!(late["after_s"].as_f64().unwrap() < 2.0, "{late}");
    let late_maps = late["maps"].as_array().unwrap();
    assert!(!late_maps.is_empty(), "no /map for a late subscriber");
    late_maps.iter().for_each(check_grid);

    // --- /slam/cloud: the bus's clouds, point for point in count and extent -------------
    let bus_clouds: HashMap<u64, serde_json::Value> = json_lines(&cloud_bus)
        .into_iter()
        .map(|v| (v["t_host_ns"].as_u64().unwrap(), v))
        .collect();
    let check_cloud = |g: &serde_json::Value| {
        let t = g["stamp_ns"].as_u64().unwrap();
        let b = bus_clouds
            .get(&t)
            .unwrap_or_else(|| panic!("a /slam/cloud at {t} that the bus never had"));
        let n = b["points"].as_u64().unwrap();
        assert!(n > 100, "a cloud of {n} points: {b}");
        assert_eq!(g["points"].as_u64(), Some(n), "view {g} vs bus {b}");
        assert_eq!(
            (g["width"].as_u64(), g["height"].as_u64()),
            (Some(n), Some(1))
        );
        assert_eq!(g["point_step"], 16);
        assert_eq!(g["row_step"].as_u64(), Some(16 * n));
        assert_eq!(
            g["fields"],
            serde_json::json!([
                ["x", 0, 7, 1],
                ["y", 4, 7, 1],
                ["z", 8, 7, 1],
                ["rgb", 12, 7, 1]
            ])
        );
        assert_eq!(g["frame_id"], "map");
        assert_eq!(g["finite"], true);
        for k in ["min_m", "max_m"] {
            for i in 0..3 {
                let (v, w) = (g[k][i].as_f64().unwrap(), b[k][i].as_f64().unwrap());
                assert!((v - w).abs() < 1e-6, "{k}[{i}]: view {v} vs bus {w}");
            }
        }
        // a room: metres across, and colours from the images, not one value
        assert!(g["max_m"][0].as_f64().unwrap() - g["min_m"][0].as_f64().unwrap() > 1.0);
        assert!(g["distinct_rgb"].as_u64().unwrap() > 16, "{g}");
    };
    let clouds = c["clouds"].as_array().unwrap();
    assert!(!clouds.is_empty(), "no /slam/cloud in 8 s at a 2 s period");
    clouds.iter().for_each(check_cloud);
    let late_clouds = late["clouds"].as_array().unwrap();
    assert!(
        !late_clouds.is_empty(),
        "no /slam/cloud for a late subscriber"
    );
    late_clouds.iter().for_each(check_cloud);
    println!(
        "/slam/cloud: {} clouds, the last of {} points, voxel {} m",
        clouds.len(),
        clouds
            .last()
            .map_or(0, |g| g["points"].as_u64().unwrap_or(0)),
        bus_clouds
            .values()
            .max_by_key(|b| b["t_host_ns"].as_u64())
            .map_or(0.0, |b| b["voxel_m"].as_f64().unwrap_or(0.0))
    );
    let mut bus_statics: Vec<String> = json_lines(&statics_bus)
        .iter()
        .map(|b| {
            format!(
                r#"["{}","{}"]"#,
                b["parent"].as_str().unwrap(),
                b["child"].as_str().unwrap()
            )
        })
        .collect();
    bus_statics.sort();
    bus_statics.dedup();
    for statics in [&c["tf_static"], &late["tf_static"]] {
        let got: Vec<String> = statics
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p.to_string())
            .collect();
        assert_eq!(got, bus_statics, "/tf_static against the bus's mounts");
    }
}

/// utime + stime of each of `pid`'s threads, s, by thread name.
fn thread_cpu(pid: u32) -> HashMap<String, f64> {
    let tick = 100.0; // USER_HZ
    let mut out = HashMap::new();
    for t in std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .flatten()
    {
        let stat = std::fs::read_to_string(t.path().join("stat")).unwrap_or_default();
        let name = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
            continue;
        };
        let f: Vec<&str> = rest.split_whitespace().collect();
        // fields 14 and 15 of stat (utime, stime) are 11 and 12 after the ')'
        let used =
            (f[11].parse::<f64>().unwrap_or(0.0) + f[12].parse::<f64>().unwrap_or(0.0)) / tick;
        *out.entry(name.trim().to_string()).or_insert(0.0) += used;
    }
    out
}

fn rss_mb(pid: u32) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// The largest step between consecutive stamps inside [a, b], ms.
fn max_gap_ms(stamps: &[u64], a: u64, b: u64) -> f64 {
    stamps
        .windows(2)
        .filter(|w| w[0] >= a && w[1] <= b)
        .map(|w| (w[1] - w[0]) as f64 * 1e-6)
        .fold(0.0, f64::max)
}

#[test]
fn a_client_that_stops_reading_delays_nobody() {
    let Some(py) = python_or_skip() else {
        return;
    };
    let ns = namespace("view-load");
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let imu_bus = d.join("imu.jsonl");
    let view_bus = d.join("view.jsonl");
    let wheel_bus = d.join("wheel.jsonl");
    let mut echo_imu = echo(&ns, "imu", &imu_bus);
    let mut echo_wheel = echo(&ns, "wheel", &wheel_bus);
    let mut echo_view = echo(&ns, "view", &view_bus);
    let addr = format!("127.0.0.1:{}", free_port());
    // a small queue, so that ten seconds of not reading overflow it
    let cfg = d.join("viwod.toml");
    std::fs::write(&cfg, "[view]\nclient_queue = 256\n").unwrap();
    let mut daemon = Daemon::spawn(
        &["--sim", "--config", cfg.to_str().unwrap(), "--view", &addr],
        &ns,
    );
    assert!(
        daemon
            .wait_for_line("viwod running", Duration::from_secs(30))
            .is_some(),
        "viwod did not start:\n{}",
        daemon.lines().join("\n")
    );
    std::thread::sleep(Duration::from_secs(2));
    let pid = daemon.pid();
    let cpu0 = thread_cpu(pid);
    let clock = MonotonicClock::new();
    let t0 = clock.now_ns();
    let rss0 = rss_mb(pid);
    let out = d.join("client.json");
    // 60 s subscribed to everything; from 20 s on, 10 s without reading
    let mut client = Command::new(&py)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("view/client.py"))
        .args([&format!("ws://{addr}"), out.to_str().unwrap()])
        .args([
            "--seconds",
            "60",
            "--stall-at",
            "20",
            "--stall-s",
            "10",
            "--no-late",
        ])
        .spawn()
        .unwrap();
    let mut rss_max = rss0;
    let st = loop {
        if let Some(st) = client.try_wait().unwrap() {
            break st;
        }
        rss_max = rss_max.max(rss_mb(pid));
        std::thread::sleep(Duration::from_millis(500));
    };
    let wall = (clock.now_ns() - t0) as f64 * 1e-9;
    let cpu1 = thread_cpu(pid);
    // the client has gone; its drops stay in the view's health
    std::thread::sleep(Duration::from_millis(1500));
    let status = Command::new(bin("viwo"))
        .args(["--namespace", &ns, "status", "--wait", "2"])
        .output()
        .unwrap();
    daemon.signal(libc::SIGINT);
    let exit = daemon.wait_exit(Duration::from_secs(20));
    for e in [&mut echo_imu, &mut echo_wheel, &mut echo_view] {
        let _ = e.kill();
        let _ = e.wait();
    }
    assert!(st.success(), "the client failed: {st:?}");
    assert!(exit.is_some_and(|(s, _)| s.success()), "viwod: {exit:?}");
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();

    // --- the client fell behind: the server dropped its messages ------------------------
    let stall = c["stall"].as_array().expect("the client did not stall");
    let (s0, s1) = (stall[0].as_u64().unwrap(), stall[1].as_u64().unwrap());
    let odom: Vec<u64> = c["odom"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o[0].as_u64().unwrap())
        .collect();
    let expected = ((odom.last().unwrap() - odom[0]) as f64 * 1e-9 * 50.0).round() as u64 + 1;
    let missing = expected.saturating_sub(odom.len() as u64);
    let gap = max_gap_ms(&odom, 0, u64::MAX);
    println!(
        "client: {} /odom messages of {expected} at 50 Hz, {missing} dropped for it by the \
         server (the largest gap {:.0} ms) during a {:.1} s stall; {} messages in all",
        odom.len(),
        gap,
        (s1 - s0) as f64 * 1e-9,
        c["topics"]
            .as_object()
            .unwrap()
            .values()
            .map(|t| t["count"].as_u64().unwrap())
            .sum::<u64>()
    );
    assert!(
        missing > 50 && gap > 1000.0,
        "a client that did not read for 10 s got its messages late instead of losing them \
         ({missing} missing, largest gap {gap:.0} ms)"
    );
    // and it is served again after the stall
    assert!(
        odom.iter().filter(|&&t| t > s1).count() > 1000,
        "the client got little after its stall"
    );

    // --- the drops are counted in the view's health (the bus's `view`, viwo status) -----
    let reports = json_lines(&view_bus);
    let dropped_at = |r: &serde_json::Value| {
        r["client"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["dropped"].as_u64().unwrap())
            .max()
    };
    let with_client: Vec<&serde_json::Value> = reports
        .iter()
        .filter(|r| r["clients"].as_u64() == Some(1))
        .collect();
    assert!(
        with_client.len() > 50,
        "{} view reports with the client",
        with_client.len()
    );
    let before: u64 = with_client
        .iter()
        .filter(|r| r["t_host_ns"].as_u64().unwrap() < s0)
        .filter_map(|r| dropped_at(r))
        .max()
        .unwrap_or(0);
    let last = with_client.last().unwrap();
    let counted = dropped_at(last).unwrap();
    let queued = last["client"][0]["queued"].as_u64().unwrap();
    let gone = reports.last().unwrap();
    println!(
        "view health: {counted} messages dropped for the client ({before} before its stall), \
         {queued} queued for it; after it left: {} clients, {} dropped in all",
        gone["clients"], gone["dropped_total"]
    );
    // every /odom the client missed is among the drops (a few of slack for the 50 Hz gate)
    assert!(
        counted + 5 >= missing && counted > 50,
        "the view counted {counted} drops; the client missed {missing} /odom alone"
    );
    assert!(counted <= queued, "{counted} dropped of {queued} queued");
    assert_eq!(gone["clients"], 0, "{gone}");
    assert!(gone["dropped_total"].as_u64().unwrap() >= counted, "{gone}");
    let status = String::from_utf8_lossy(&status.stdout);
    println!("viwo status, after the client left:\n{status}");
    let view_line = status
        .lines()
        .find(|l| l.starts_with("view: "))
        .unwrap_or_else(|| panic!("no view line in viwo status:\n{status}"));
    let shown: u64 = view_line
        .split(" dropped for slow clients")
        .next()
        .and_then(|h| h.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no drop count in {view_line:?}"));
    assert!(
        shown >= counted,
        "viwo status shows {shown} drops: {view_line}"
    );

    // --- nobody else waited: the IMU and wheels on the bus lost nothing, kept their rate -
    for (topic, file, hz) in [("imu", &imu_bus, 200.0), ("wheel", &wheel_bus, 100.0)] {
        let samples: Vec<(u64, u64)> = json_lines(file)
            .iter()
            .map(|v| (v["seq"].as_u64().unwrap(), v["t_host_ns"].as_u64().unwrap()))
            .collect();
        let lost: u64 = samples
            .windows(2)
            .map(|w| w[1].0.saturating_sub(w[0].0 + 1))
            .sum();
        let stamps: Vec<u64> = samples.iter().map(|s| s.1).collect();
        let before = max_gap_ms(&stamps, s0 - 10_000_000_000, s0);
        let during = max_gap_ms(&stamps, s0, s1);
        let rate_in = |a: u64, b: u64| {
            let n = stamps.iter().filter(|&&t| t >= a && t < b).count();
            n as f64 / ((b - a) as f64 * 1e-9)
        };
        let (rate_before, rate_during) = (rate_in(s0 - 10_000_000_000, s0), rate_in(s0, s1));
        println!(
            "bus {topic}: {} samples, {lost} lost; {rate_before:.1} Hz and a largest gap of \
             {before:.1} ms in the 10 s before the stall, {rate_during:.1} Hz and {during:.1} ms \
             during it",
            samples.len()
        );
        assert_eq!(
            lost, 0,
            "{topic} samples lost on the bus while a view client stalled"
        );
        for r in [rate_before, rate_during] {
            assert!(
                (r - hz).abs() <= 0.03 * hz,
                "bus {topic} at {r:.1} Hz (nominal {hz})"
            );
        }
    }

    // --- bounded memory, and what the view costs ----------------------------------------
    println!("viwod RSS {rss0:.1} MB before the client, at most {rss_max:.1} MB during its 60 s");
    assert!(
        rss_max - rss0 < 64.0,
        "viwod grew by {:.1} MB with one stalled client",
        rss_max - rss0
    );
    let used = |n: &str| cpu1.get(n).copied().unwrap_or(0.0) - cpu0.get(n).copied().unwrap_or(0.0);
    let view = used("viwod-view");
    let all: f64 = cpu1.keys().map(|n| used(n)).sum();
    let server: f64 = cpu1
        .keys()
        .filter(|n| n.starts_with("tokio") || n.contains("foxglove"))
        .map(|n| used(n))
        .sum();
    println!(
        "CPU over {wall:.1} s with the client: view thread {:.1} %, the server's threads {:.1} % \
         of a core; viwod {:.1} %; per thread: {:?}",
        100.0 * view / wall,
        100.0 * server / wall,
        100.0 * all / wall,
        cpu1.keys()
            .map(|n| (n.clone(), (used(n) * 100.0).round() / 100.0))
            .collect::<Vec<_>>()
    );
    assert!(cpu1.contains_key("viwod-view"), "no view thread: {cpu1:?}");
}

#[test]
fn a_field_log_is_served_to_a_foxglove_client() {
    let Some(py) = python_or_skip() else {
        return;
    };
    let ns = namespace("view-replay");
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("log");
    let mut daemon = Daemon::spawn(
        &[
            "--sim",
            "--log-dir",
            logs.to_str().unwrap(),
            "--duration",
            "6",
        ],
        &ns,
    );
    let exit = daemon.wait_exit(Duration::from_secs(60));
    assert!(exit.is_some_and(|(s, _)| s.success()), "viwod: {exit:?}");
    let file = std::fs::read_dir(&logs)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            p.extension().is_some_and(|e| e == "mcap") && !p.to_string_lossy().contains(".camera.")
        })
        .expect("a field log");
    let log = viwo_record::LogFile::open(&file).unwrap();
    let info = log.info().unwrap();
    let odom_log: Vec<u64> = log
        .messages()
        .unwrap()
        .filter(|m| m.topic() == "/odom_combined")
        .map(|m| m.log_time_ns())
        .collect();
    let addr = format!("127.0.0.1:{}", free_port());
    let replay = Command::new(bin("viwo"))
        .args(["replay", file.to_str().unwrap(), "--view", &addr])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = dir.path().join("client.json");
    // the replay waits for its first client; the client reads until the replay ends
    std::thread::sleep(Duration::from_millis(500));
    let st = Command::new(&py)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("view/client.py"))
        .args([&format!("ws://{addr}"), out.to_str().unwrap()])
        .args(["--seconds", "30", "--channels", "10", "--no-late"])
        .status()
        .unwrap();
    let r = replay.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(
        st.success() && r.status.success(),
        "client {st:?}, replay: {stderr}"
    );
    println!("{}", stderr.trim());
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    // every message of the log, under the live view's names where they differ
    for (topic, t) in &info.topics {
        let served = match topic.as_str() {
            "/odom_combined" => "/odom",
            "/viwo/visual_pose" => "/slam/pose",
            "/imu" => "/imu/data",
            t => t,
        };
        assert_eq!(
            c["topics"][served]["count"].as_u64(),
            Some(t.count),
            "{topic} as {served}: the log has {}, the client got {}",
            t.count,
            c["topics"][served]
        );
    }
    let odom: Vec<u64> = c["odom"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o[1].as_u64().unwrap())
        .collect();
    assert_eq!(
        odom, odom_log,
        "/odom log times against the log's /odom_combined"
    );
    let images = c["images"].as_array().unwrap();
    assert!(!images.is_empty(), "no JPEG from the log");
    assert!(
        images
            .iter()
            .all(|i| i["size"] == serde_json::json!([640, 480]))
    );
    assert!(
        !c["maps"].as_array().unwrap().is_empty(),
        "no /map from the log"
    );
    println!(
        "replay --view: {} messages on {} channels, every one of the log's",
        info.messages(),
        info.topics.len()
    );
}

#[test]
fn a_browser_draws_the_camera_image_and_the_map() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let page = root.join("target/view-browser/index.html");
    let have_chromium = ["chromium", "chromium-browser", "google-chrome"]
        .iter()
        .any(|c| {
            Command::new("sh")
                .args(["-c", &format!("command -v {c}")])
                .stdout(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        });
    let (Some(py), true, true) = (
        python(),
        have_chromium,
        root.join("target/view-browser/bundle.js").exists(),
    ) else {
        assert!(
            std::env::var_os("VIWO_REQUIRE_CROSSCHECK").is_none(),
            "VIWO_REQUIRE_CROSSCHECK=1 but the browser test cannot run: needs chromium and \
             target/view-browser (scripts/setup.sh)"
        );
        println!("skipped: no chromium or target/view-browser (scripts/setup.sh)");
        return;
    };
    let ns = namespace("view-browser");
    let addr = format!("127.0.0.1:{}", free_port());
    let mut daemon = Daemon::spawn(&["--sim", "--view", &addr], &ns);
    assert!(
        daemon
            .wait_for_line("viwod running", Duration::from_secs(30))
            .is_some(),
        "viwod did not start:\n{}",
        daemon.lines().join("\n")
    );
    // a grid exists after the first keyframes
    std::thread::sleep(Duration::from_secs(3));
    let artefacts = root.join("target/artifacts");
    std::fs::create_dir_all(&artefacts).unwrap();
    let png = artefacts.join("view-browser.png");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("browser.json");
    let url = format!(
        "file://{}?ws=ws://{addr}",
        page.canonicalize().unwrap().display()
    );
    let st = Command::new(&py)
        .arg(root.join("hil-tests/view/browser.py"))
        .args([&url, png.to_str().unwrap(), out.to_str().unwrap()])
        .args(["--timeout", "20"])
        .status()
        .unwrap();
    daemon.signal(libc::SIGINT);
    let _ = daemon.wait_exit(Duration::from_secs(20));
    assert!(st.success(), "the browser driver failed: {st:?}");
    let b: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    println!("browser: {b}; screenshot {}", png.display());
    let s = &b["status"];
    assert_eq!(
        b["title"], "drawn",
        "the page did not draw both canvases: {b}"
    );
    assert!(s["error"].is_null(), "{b}");
    assert_eq!(
        (s["image"]["width"].as_u64(), s["image"]["height"].as_u64()),
        (Some(640), Some(480))
    );
    // non-uniform pixels on both canvases (the page samples its own canvases)
    assert!(
        s["image"]["colours"].as_u64().unwrap() > 50,
        "a uniform camera image: {b}"
    );
    assert!(
        s["map"]["colours"].as_u64().unwrap() >= 3,
        "free, occupied and unknown: {b}"
    );
    assert!(s["map"]["occupied"].as_u64().unwrap() > 0, "{b}");
    assert!(
        std::fs::metadata(&png).unwrap().len() > 10_000,
        "a blank screenshot"
    );
}
