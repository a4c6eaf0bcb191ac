//! The systemd HIL stage: `vm/systemd.sh` boots a Debian 12 root with systemd as PID 1
//! in QEMU, installs viwod with `scripts/install.sh` and runs the shipped unit with
//! `[stm32] transport = "can"` on vcan0, a V4L2 camera on vivid and the Hi226 on a
//! pty (`vm/systemd-guest.sh`). This test reads what the guest left in its output
//! directory and decides:
//!
//! - `systemctl start viwod` returns (Type=notify: after READY=1), the unit is active;
//! - `viwo hz imu|wheel|camera` work for a member of group viwo (through the sudo rule
//!   install.sh installs), `viwo status` for root; a non-member is refused with a
//!   message that names the group, and cannot list the bus directory;
//! - a reader thread hung with `--debug-hang` is killed by the watchdog and restarted;
//! - `systemctl stop` is clean (exit 0, no kill) and the field log reads back;
//! - a broken config fails with exit 2 and is not restarted in a loop.
//!
//! Runs only when asked, like `tests/vm.rs`:
//!
//! ```sh
//! VIWO_HIL_VM=require cargo test -p viwo-hil-tests --test vm_systemd -- --nocapture
//! ```

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::collections::HashMap;
use std::path::Path;

use viwo_hil_tests::parse_hz_summary;

struct Out<'a>(&'a Path);

impl Out<'_> {
    fn text(&self, name: &str) -> String {
        std::fs::read_to_string(self.0.join(name))
            .unwrap_or_else(|e| panic!("guest output {name}: {e}"))
    }
    fn rc(&self, name: &str) -> i32 {
        self.text(&format!("{name}.rc")).trim().parse().unwrap()
    }
    /// stdout and stderr of a capture, for failure messages.
    fn both(&self, name: &str) -> String {
        format!(
            "{name}: rc {} after {} s\n--- stdout\n{}--- stderr\n{}",
            self.rc(name),
            self.text(&format!("{name}.s")).trim(),
            self.text(&format!("{name}.out")),
            self.text(&format!("{name}.err"))
        )
    }
    fn ok(&self, name: &str) {
        assert_eq!(self.rc(name), 0, "{}", self.both(name));
    }
    /// `systemctl show` properties.
    fn show(&self, name: &str) -> HashMap<String, String> {
        self.text(&format!("{name}.show"))
            .lines()
            .filter_map(|l| l.split_once('='))
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }
    /// `viwo hz` summary of a capture: rate, messages, lost.
    fn hz(&self, name: &str) -> (f64, u64, u64) {
        self.ok(name);
        parse_hz_summary(&self.text(&format!("{name}.out")))
            .unwrap_or_else(|| panic!("no rate summary in {}", self.both(name)))
    }
}

fn state(show: &HashMap<String, String>) -> String {
    format!(
        "{}/{} result={} restarts={} exit={}:{} status='{}'",
        show["ActiveState"],
        show["SubState"],
        show["Result"],
        show["NRestarts"],
        show["ExecMainCode"],
        show["ExecMainStatus"],
        show.get("StatusText").map_or("", String::as_str)
    )
}

/// The field log of the last run (restart → stop): complete, the IMU's samples with
/// strictly increasing stamps, at the device's 200 Hz by its own clock (nothing lost
/// on the way to the log), and stamps that span the device's time: a backlog from
/// before the restart, drained in one burst and stamped at its receive time, would
/// squeeze tens of seconds of samples into a few (found here: 40 s of a pty's backlog
/// in 6 s, before the driver discarded what was buffered before its open and the
/// simulator stopped queueing frames for a reader that was gone).
fn check_field_log(path: &Path) {
    let log = viwo_record::LogFile::open(path).unwrap();
    assert!(
        log.is_complete(),
        "{} is complete after the stop",
        path.display()
    );
    let mut samples = Vec::new();
    for m in log.messages().unwrap() {
        if m.topic() == "/viwo/imu" {
            let s = viwo_record::ros::decode_viwo_imu(m.data()).unwrap();
            samples.push((s.seq, s.t_host_ns, s.t_device_ns));
        }
    }
    let n = samples.len();
    assert!(n >= 1000, "IMU samples in the field log: {n}");
    let out_of_order = samples.windows(2).filter(|w| w[1].1 <= w[0].1).count();
    let gaps: u64 = samples
        .windows(2)
        .map(|w| w[1].0.saturating_sub(w[0].0 + 1))
        .sum();
    let (first, last) = (samples[0], samples[n - 1]);
    let host_s = (last.1 - first.1) as f64 / 1e9;
    let device_s = (last.2 - first.2) as f64 / 1e9;
    let device_rate = (n - 1) as f64 / device_s;
    // samples the device sent that never reached the driver (200 Hz by its clock)
    let missing = (device_s * 200.0).round() - (n - 1) as f64;
    let squeezed_s = device_s - host_s;
    println!(
        "field log: {n} IMU samples, {device_rate:.2} Hz by the device clock ({missing} \
         missing), stamps over {host_s:.2} s for {device_s:.2} s of device time \
         ({squeezed_s:.2} s squeezed), {gaps} sequence gaps, {out_of_order} out of order"
    );
    assert_eq!(out_of_order, 0, "stamps strictly increase");
    assert_eq!(gaps, 0, "every published sample is in the log");
    // What the device sent while nobody read may be lost at the restart (as from a real
    // adapter), at most a second and a half of it; nothing after.
    assert!(
        missing <= 300.0,
        "{missing} IMU samples missing by the device clock"
    );
    // The simulator's frames from the last second before the reader came back arrive
    // at once (≤ 1 s squeezed); the backlog bug squeezed 40 s into 6.
    assert!(
        (-0.3..=1.2).contains(&squeezed_s),
        "stamps over {host_s} s for {device_s} s of device time"
    );
}

#[test]
fn vm_stage_viwod_under_systemd_as_pid_1() {
    let Some((res, dir)) = viwo_hil_tests::vm::run_stage("hil-tests/vm/systemd.sh") else {
        return;
    };
    let o = Out(&dir);
    let boot = &res["boot"];
    assert_eq!(boot["pid1"], "systemd", "PID 1: {boot}");
    println!("boot: {}", o.text("boot-time.out").trim());
    o.ok("modules");
    o.ok("install");

    // 1. started: Type=notify, so `systemctl start` returned after READY=1
    o.ok("start");
    let started = o.show("start");
    assert_eq!(
        (
            started["ActiveState"].as_str(),
            started["SubState"].as_str()
        ),
        ("active", "running"),
        "after start: {}\n{}",
        state(&started),
        o.text("start.journal")
    );
    println!("start: {} s, {}", o.text("start.s").trim(), state(&started));

    // 2. the tools: a member through sudo, root, a non-member refused
    let (imu_hz, imu_n, imu_lost) = o.hz("alice_imu");
    let (wheel_hz, wheel_n, wheel_lost) = o.hz("alice_wheel");
    let (cam_hz, cam_n, _) = o.hz("alice_camera");
    println!(
        "member: imu {imu_hz} Hz ({imu_n}, {imu_lost} lost), wheel {wheel_hz} Hz \
         ({wheel_n}, {wheel_lost} lost), camera {cam_hz} Hz ({cam_n})"
    );
    assert!((imu_hz - 200.0).abs() <= 10.0, "imu {imu_hz} Hz");
    assert!((wheel_hz - 100.0).abs() <= 5.0, "wheel {wheel_hz} Hz");
    assert!(
        cam_n >= 4,
        "camera frames from vivid: {}",
        o.both("alice_camera")
    );
    o.ok("root_status");
    let status = o.text("root_status.out");
    for dev in ["imu", "wheel", "camera"] {
        assert!(status.contains(dev), "viwo status as root: {status}");
    }
    assert_ne!(o.rc("mallory_imu"), 0, "{}", o.both("mallory_imu"));
    let refused = o.text("mallory_imu.err");
    assert!(
        refused.contains("members of group viwo") && refused.contains("mallory"),
        "a non-member's refusal names the group and the user: {refused}"
    );
    assert_ne!(o.rc("mallory_dir"), 0, "{}", o.both("mallory_dir"));

    // 3. the watchdog restarts a hung viwod
    let restarts = o.text("watchdog.restarts");
    let counts: Vec<u64> = restarts
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    let journal = o.text("watchdog.journal");
    assert!(
        counts[1] > counts[0],
        "no restart after the hang ({restarts}):\n{journal}"
    );
    assert!(
        journal.contains("Watchdog timeout"),
        "the restart was the watchdog's:\n{journal}"
    );
    println!(
        "watchdog: restarted {} s after the restart with --debug-hang imu:3",
        o.text("watchdog.s").trim()
    );
    assert_eq!(
        o.rc("restart"),
        0,
        "{}\n--- journal\n{}",
        o.both("restart"),
        o.text("restart.journal")
    );
    let (again_hz, _, _) = o.hz("restarted_imu");
    assert!(again_hz > 150.0, "imu after the restart: {again_hz} Hz");

    // 4. a clean stop, the field log complete
    o.ok("stop");
    let stopped = o.show("stopped");
    assert_eq!(
        (
            stopped["Result"].as_str(),
            stopped["ExecMainCode"].as_str(),
            stopped["ExecMainStatus"].as_str()
        ),
        ("success", "1", "0"),
        "stop: exited 0, not killed: {}\n{}",
        state(&stopped),
        o.text("stop.journal")
    );
    println!("stop: {} s", o.text("stop.s").trim());
    o.ok("log_info");
    println!("field log:\n{}", o.text("log_info.out"));
    check_field_log(&dir.join("field.mcap"));

    // 5. a broken config: exit 2, failed, not restarted
    assert_ne!(o.rc("broken_start"), 0, "{}", o.both("broken_start"));
    let broken = o.show("broken");
    let journal = o.text("broken.journal");
    assert_eq!(
        (
            broken["ActiveState"].as_str(),
            broken["ExecMainStatus"].as_str(),
            broken["NRestarts"].as_str()
        ),
        ("failed", "2", "0"),
        "broken config: {}\n{journal}",
        state(&broken)
    );
    assert!(journal.contains("imu.baud"), "names the key: {journal}");

    let t = &res["timing"];
    println!(
        "systemd stage: {} s total (install {} s, build {} s, image {} s, boot+checks {} s, accel {})",
        t["total_s"], t["install_s"], t["build_s"], t["image_s"], t["vm_s"], t["accel"]
    );
}

/// The field-log check alone, on the output of an earlier run of the stage
/// (`VIWO_HIL_SYSTEMD_OUT=$PWD/target/hil-vm/systemd-share/out` from the repository
/// root: an absolute path, the test runs in `hil-tests/`), without booting the VM.
#[test]
fn field_log_of_an_earlier_run() {
    let Some(dir) = std::env::var_os("VIWO_HIL_SYSTEMD_OUT") else {
        return;
    };
    check_field_log(&Path::new(&dir).join("field.mcap"));
}
