//! `viwod --sim --ros2` against real ROS 2: an rclpy node (the PyPI Jazzy wheels, Fast
//! DDS; `hil-tests/ros2/probe.py`) receives `/odom`, sees `/tf`, `/tf_static`,
//! `/imu/data`, `/map` and `/diagnostics` with their types and QoS, drives the simulated
//! robot through `/cmd_vel`, and, joining late, still gets the SLAM's `/map` (transient
//! local). It prints the `/odom` latency and the ros2 thread's CPU (not asserted).
//!
//! DDS discovery multicasts, so viwod and the rclpy node both run inside a network
//! namespace of their own with only loopback up (`unshare --net`), with
//! `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` and a test-unique `ROS_DOMAIN_ID`: nothing
//! leaves 127.0.0.0/8. The bus is shared memory, so this test reads `odom_combined` and
//! `wheel_cmd_fate` from outside the namespace and compares.
//!
//! Needs root (for the namespace) and the venv of `scripts/setup.sh`
//! (`target/ros2-venv`, or `$VIWO_ROS2_PYTHON`); skipped without them unless
//! `VIWO_REQUIRE_CROSSCHECK=1` (the test command).

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use viwo_hil_tests::{bin, echo_to_file as echo, json_lines, namespace};

fn require() -> bool {
    std::env::var_os("VIWO_REQUIRE_CROSSCHECK").is_some()
}

fn skip(why: &str) {
    assert!(
        !require(),
        "VIWO_REQUIRE_CROSSCHECK=1 but the ROS 2 test cannot run: {why}"
    );
    println!("skipped: {why}");
}

/// The Python with rclpy and the message packages.
fn ros2_python() -> Option<PathBuf> {
    let py = std::env::var_os("VIWO_ROS2_PYTHON").map_or_else(
        || {
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../target/ros2-venv/bin/python")
                .to_path_buf()
        },
        PathBuf::from,
    );
    let ok = Command::new(&py)
        .args([
            "-c",
            "import rclpy, nav_msgs.msg, sensor_msgs.msg, geometry_msgs.msg, diagnostic_msgs.msg",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    ok.then_some(py)
}

fn netns_works() -> bool {
    Command::new("unshare")
        .args([
            "--net",
            "sh",
            "-c",
            "ip link set lo up && ip -o link | wc -l",
        ])
        .output()
        .is_ok_and(|o| o.status.success() && String::from_utf8_lossy(&o.stdout).trim() == "1")
}

#[test]
fn nav2_gets_odometry_tf_imu_map_and_diagnostics_and_drives_through_cmd_vel() {
    let Some(py) = ros2_python() else {
        return skip("no rclpy (scripts/setup.sh makes target/ros2-venv)");
    };
    if !netns_works() {
        return skip("cannot make a network namespace with only loopback (needs root)");
    }
    let ns = namespace("ros2");
    let domain = (10 + std::process::id() % 200).to_string();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (odom_bus, fates_bus) = (d.join("odom_bus.jsonl"), d.join("fates.jsonl"));
    let map_bus = d.join("map_bus.jsonl");
    let statics_bus = d.join("tf_static_bus.jsonl");
    let late_tf = d.join("late_tf_static.txt");
    let mut echoes = [
        echo(&ns, "odom_combined", &odom_bus),
        echo(&ns, "wheel_cmd_fate", &fates_bus),
        echo(&ns, "map", &map_bus),
        echo(&ns, "tf_static", &statics_bus),
    ];
    // One grid only, built from the first keyframes: a subscriber that joins later gets
    // it from the latched publisher, not from a rebuild.
    let cfg = d.join("viwod.toml");
    // and every frame id under a prefix, as a second robot on the domain would have it
    std::fs::write(
        &cfg,
        "[slam.grid]\npublish_period_s = 3600\n[ros2]\nframe_prefix = \"r1/\"\n",
    )
    .unwrap();
    let threads = d.join("threads.txt");
    let probe = Path::new(env!("CARGO_MANIFEST_DIR")).join("ros2/probe.py");
    let out = d.join("probe.json");
    let log = d.join("viwod.log");
    // viwod and the probe in one namespace; viwod stopped (SIGINT) once the probe is done
    let script = r#"set -e
ip link set lo up
"$VIWOD" --sim --ros2 --config "$CFG" --namespace "$NS" 2> "$LOG" &
pid=$!
"$PY" "$PROBE" "$OUT" --listen 10 --cmd-vel-s 3 --linear 0.3 --angular 0.5
# a late joiner on /tf_static, ~16 s after viwod sent it (decoded with RustDDS: there is
# no tf2_msgs wheel for rclpy)
"$LATE" /tf_static 10 > "$LATE_OUT" 2>&1 || true
sleep 2
# the CPU each of viwod's threads used (for the ros2 thread's share)
for t in /proc/$pid/task/*; do echo "$(cat $t/comm)) $(cut -d')' -f2- $t/stat)"; done > "$THREADS"
echo "uptime) $(cat /proc/uptime)" >> "$THREADS"
kill -INT $pid
wait $pid
"#;
    let st = Command::new("unshare")
        .args(["--net", "sh", "-c", script])
        .env("VIWOD", bin("viwod"))
        .env("NS", &ns)
        .env("LOG", &log)
        .env("PY", &py)
        .env("PROBE", &probe)
        .env("OUT", &out)
        .env("CFG", &cfg)
        .env("LATE", bin("examples/late_tf_static"))
        .env("LATE_OUT", &late_tf)
        .env("THREADS", &threads)
        .env("ROS_DOMAIN_ID", &domain)
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .status()
        .unwrap();
    for e in &mut echoes {
        let _ = e.kill();
        let _ = e.wait();
    }
    let viwod_log = std::fs::read_to_string(&log).unwrap_or_default();
    let tail = || {
        viwod_log
            .lines()
            .rev()
            .take(30)
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert!(
        st.success(),
        "viwod or the probe failed ({st:?}); viwod log:\n{}",
        tail()
    );
    let p: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();

    // --- /odom: rate and values against the bus --------------------------------------
    let offset: i128 = viwod_log
        .lines()
        .find_map(|l| {
            let rest = l.split("stamps are CLOCK_MONOTONIC + ").nth(1)?;
            rest.split_whitespace().next()?.parse().ok()
        })
        .unwrap_or_else(|| panic!("no stamp offset in the viwod log:\n{}", tail()));
    let odom = p["odom"].as_array().unwrap();
    let rx: Vec<f64> = odom.iter().map(|o| o[0].as_f64().unwrap()).collect();
    let span = rx.last().unwrap() - rx.first().unwrap();
    let rate = (odom.len() - 1) as f64 / span;
    println!(
        "/odom: {} messages in {span:.2} s = {rate:.2} Hz (first after {:.1} s)",
        odom.len(),
        p["first_odom_after_s"]
    );
    assert!(span > 9.0, "/odom for {span:.2} s only");
    assert!(rate >= 49.0, "/odom at {rate:.2} Hz, configured 50");
    let bus: std::collections::HashMap<u64, serde_json::Value> = json_lines(&odom_bus)
        .into_iter()
        .map(|v| (v["t_host_ns"].as_u64().unwrap(), v))
        .collect();
    let mut matched = 0;
    for o in odom {
        assert_eq!(o[3], "r1/odom");
        assert_eq!(o[4], "r1/base_link");
        let ros_ns =
            o[1].as_i64().unwrap() as i128 * 1_000_000_000 + o[2].as_i64().unwrap() as i128;
        let host = (ros_ns - offset) as u64;
        let Some(b) = bus.get(&host) else { continue };
        matched += 1;
        let pos = b["position_m"].as_array().unwrap();
        let q = b["orientation_xyzw"].as_array().unwrap();
        for (i, v) in pos.iter().chain(q).enumerate() {
            let ros = o[5 + i].as_f64().unwrap();
            assert!(
                (ros - v.as_f64().unwrap()).abs() <= 1e-9,
                "field {i} at {host}: ROS {ros} vs bus {v}"
            );
        }
    }
    println!(
        "/odom: {matched} of {} matched a bus odom_combined stamp exactly",
        odom.len()
    );
    // the bus reader starts before viwod and runs past the probe: every message matches
    assert_eq!(matched, odom.len(), "ROS /odom stamps not on the bus");

    // --- latency: the odometry's stamp (its IMU sample, host clock) → the rclpy callback,
    // both in system time (the bridge's stamp offset) — printed, not asserted (a shared
    // machine); the README's table comes from here.
    let mut lat_ms: Vec<f64> = odom
        .iter()
        .map(|o| {
            let ros_ns =
                o[1].as_i64().unwrap() as i128 * 1_000_000_000 + o[2].as_i64().unwrap() as i128;
            (o[12].as_i64().unwrap() as i128 - ros_ns) as f64 * 1e-6
        })
        .collect();
    lat_ms.sort_by(f64::total_cmp);
    let pct = |q: f64| lat_ms[((lat_ms.len() - 1) as f64 * q).round() as usize];
    println!(
        "/odom latency, stamp → rclpy callback: p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms ({} messages)",
        pct(0.5),
        pct(0.9),
        pct(0.99),
        pct(1.0),
        lat_ms.len()
    );
    let tick = 100.0; // USER_HZ
    let mut cpu = Vec::new();
    for l in std::fs::read_to_string(&threads)
        .unwrap_or_default()
        .lines()
    {
        let Some((name, rest)) = l.split_once(')') else {
            continue;
        };
        if name == "uptime" {
            continue;
        }
        let f: Vec<&str> = rest.split_whitespace().collect();
        if let (Some(u), Some(s)) = (f.get(11), f.get(12)) {
            let used = (u.parse::<f64>().unwrap_or(0.0) + s.parse::<f64>().unwrap_or(0.0)) / tick;
            cpu.push((name.to_string(), used));
        }
    }
    let text = std::fs::read_to_string(&threads).unwrap_or_default();
    // wall time of viwod's run: now (uptime) − its main thread's start (ticks since boot)
    let uptime: f64 = text
        .lines()
        .find_map(|l| {
            l.strip_prefix("uptime) ")?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or(0.0);
    let started: f64 = text
        .lines()
        .find_map(|l| {
            let rest = l.strip_prefix("viwod)")?;
            rest.split_whitespace().nth(19)?.parse::<f64>().ok()
        })
        .unwrap_or(0.0)
        / tick;
    let wall = (uptime - started).max(1e-9);
    let total: f64 = cpu.iter().map(|(_, c)| c).sum();
    let ros2: f64 = cpu
        .iter()
        .filter(|(n, _)| n == "viwod-ros2" || n.starts_with("RustDDS"))
        .map(|(_, c)| c)
        .sum();
    println!(
        "CPU over viwod's run: ros2 thread and RustDDS threads {ros2:.2} s of {total:.2} s for the whole daemon, over {wall:.1} s: {:.1} % of a core; per thread (s): {cpu:?}",
        100.0 * ros2 / wall
    );
    assert!(
        cpu.iter().any(|(n, _)| n == "viwod-ros2"),
        "no ros2 thread in viwod: {cpu:?}"
    );

    // --- the graph: types and QoS -----------------------------------------------------
    let topics = &p["topics"];
    for (t, ty) in [
        ("/odom", "nav_msgs/msg/Odometry"),
        ("/tf", "tf2_msgs/msg/TFMessage"),
        ("/tf_static", "tf2_msgs/msg/TFMessage"),
        ("/imu/data", "sensor_msgs/msg/Imu"),
        ("/map", "nav_msgs/msg/OccupancyGrid"),
        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
        ("/cmd_vel", "geometry_msgs/msg/Twist"),
    ] {
        assert!(
            topics[t]
                .as_array()
                .is_some_and(|a| a.iter().any(|x| x == ty)),
            "{t} is not {ty} in the graph: {topics}"
        );
    }
    let durability = |t: &str| {
        p["qos"][t][0]["durability"]
            .as_str()
            .unwrap_or("")
            .to_string()
    };
    assert_eq!(durability("/tf_static"), "TRANSIENT_LOCAL", "{}", p["qos"]);
    assert_eq!(durability("/map"), "TRANSIENT_LOCAL", "{}", p["qos"]);
    assert_eq!(durability("/odom"), "VOLATILE", "{}", p["qos"]);
    assert_eq!(
        p["qos"]["/odom"][0]["reliability"], "RELIABLE",
        "{}",
        p["qos"]
    );
    println!(
        "/imu/data {} messages, /diagnostics {} in the probe's run",
        p["imu"], p["diagnostics"]
    );
    assert!(p["imu"].as_u64().unwrap() > 1000, "/imu/data: {}", p["imu"]);
    assert!(
        p["diagnostics"].as_u64().unwrap() >= 5,
        "/diagnostics: {}",
        p["diagnostics"]
    );

    // --- /map to a late joiner: the bus's grid, cell for cell in its counts --------------
    let grids = p["late_map"].as_array().unwrap();
    println!(
        "/map: a subscriber that joined {:.1} s after the first /odom got {} grid(s) after {:.2} s: {:?}",
        p["first_odom_after_s"].as_f64().unwrap_or(0.0) + 10.0,
        grids.len(),
        p["late_map_after_s"],
        grids.first()
    );
    let g = grids.first().expect("the late /map subscriber got nothing");
    assert_eq!(g["frame_id"], "r1/map");
    let ros_ns =
        g["sec"].as_i64().unwrap() as i128 * 1_000_000_000 + g["nanosec"].as_i64().unwrap() as i128;
    let host = (ros_ns - offset) as u64;
    let bus_maps = json_lines(&map_bus);
    assert_eq!(
        bus_maps.len(),
        1,
        "one grid on the bus with a 3600 s period: {bus_maps:?}"
    );
    let b = bus_maps
        .iter()
        .find(|m| m["t_host_ns"].as_u64() == Some(host))
        .unwrap_or_else(|| panic!("no bus map at the ROS stamp's host time {host}: {bus_maps:?}"));
    for k in ["width", "height", "free", "occupied"] {
        assert_eq!(g[k], b[k], "{k}: ROS {g} vs bus {b}");
    }
    assert!(b["occupied"].as_u64().unwrap() > 0, "an empty grid: {b}");
    let cells = b["width"].as_u64().unwrap() * b["height"].as_u64().unwrap();
    assert_eq!(
        g["unknown"].as_u64().unwrap()
            + g["free"].as_u64().unwrap()
            + g["occupied"].as_u64().unwrap(),
        cells
    );
    for i in 0..2 {
        assert!(
            (g["origin"][i].as_f64().unwrap() - b["origin_m"][i].as_f64().unwrap()).abs() < 1e-9
        );
    }
    assert!((g["resolution"].as_f64().unwrap() - b["resolution_m"].as_f64().unwrap()).abs() < 1e-6);

    // --- /tf_static to a late joiner: the bus's mount table, under the frame prefix ------
    let late = std::fs::read_to_string(&late_tf).unwrap_or_default();
    let bus_statics = json_lines(&statics_bus);
    println!(
        "/tf_static: a late joiner got {} transforms; the bus has {}",
        late.lines().count(),
        bus_statics.len()
    );
    assert!(!bus_statics.is_empty(), "no tf_static on the bus");
    for b in &bus_statics {
        let (parent, child) = (
            format!("r1/{}", b["parent"].as_str().unwrap()),
            format!("r1/{}", b["child"].as_str().unwrap()),
        );
        let line = late
            .lines()
            .find(|l| {
                l.split_whitespace()
                    .take(2)
                    .eq([parent.as_str(), child.as_str()])
            })
            .unwrap_or_else(|| panic!("{parent} → {child} not given to the late joiner:\n{late}"));
        let got: Vec<f64> = line
            .split_whitespace()
            .skip(2)
            .take(7)
            .map(|v| v.parse().unwrap())
            .collect();
        let want: Vec<f64> = b["translation_m"]
            .as_array()
            .unwrap()
            .iter()
            .chain(b["rotation_xyzw"].as_array().unwrap())
            .map(|v| v.as_f64().unwrap())
            .collect();
        for (g, w) in got.iter().zip(&want) {
            assert!(
                (g - w).abs() < 1e-12,
                "{parent} → {child}: {got:?} vs bus {want:?}"
            );
        }
    }

    // --- /cmd_vel → wheel commands → the simulated MCU ----------------------------------
    // viwod --sim turns twists into wheel speeds with the simulated robot's geometry
    let sim = viwo_sim::stm32::Stm32SimConfig::default();
    let (r, track) = (sim.wheel_radius_m, sim.track_width_m);
    let want = [(0.3 - 0.5 * track / 2.0) / r, (0.3 + 0.5 * track / 2.0) / r];
    let fates: Vec<serde_json::Value> = json_lines(&fates_bus)
        .into_iter()
        // the `/cmd_vel` source id of viwod's ros2 thread ("ROS2")
        .filter(|f| f["source"] == 0x524f_5332)
        .collect();
    let sent = p["cmd_vel_sent"].as_array().unwrap().len();
    println!(
        "/cmd_vel: {sent} sent, {} wheel commands with a fate; wanted {want:.3?} rad/s",
        fates.len()
    );
    assert!(sent >= 25, "probe sent {sent} /cmd_vel");
    assert_eq!(
        fates.len(),
        sent,
        "a /cmd_vel without its wheel command (or fate)"
    );
    for f in &fates {
        let got = [
            f["left_rad_s"].as_f64().unwrap(),
            f["right_rad_s"].as_f64().unwrap(),
        ];
        for k in 0..2 {
            assert!(
                (got[k] - want[k]).abs() < 1e-5,
                "wheel {k}: {got:?} vs {want:?}"
            );
        }
    }
    let last = fates.last().unwrap();
    assert_eq!(last["fate"], 0, "last /cmd_vel not forwarded: {last}");
    let sent_mrad = [
        last["sent_left_mrad_s"].as_f64().unwrap(),
        last["sent_right_mrad_s"].as_f64().unwrap(),
    ];
    for k in 0..2 {
        assert!(
            (sent_mrad[k] / 1e3 - want[k]).abs() < 2e-3,
            "set-point {k} at the MCU {:.3} vs {:.3} rad/s",
            sent_mrad[k] / 1e3,
            want[k]
        );
    }
    // the MCU's Heartbeat: driving (2) while commanded, idle (1) again after the TTL
    let states: Vec<&str> = viwod_log
        .lines()
        .filter(|l| l.contains("wheel streaming"))
        .filter_map(|l| l.split(" mcu ").nth(1)?.split_whitespace().next())
        .collect();
    println!("MCU states in the status lines: {states:?}");
    let driving = states.iter().position(|s| *s == "2");
    assert!(driving.is_some(), "the MCU never drove: {states:?}");
    assert_eq!(
        states.last(),
        Some(&"1"),
        "the MCU did not stop after /cmd_vel ended: {states:?}"
    );
}
