//! Hostile input on the bus: what a corrupt log replayed into `viwod --bus-input` (or a
//! broken camera driver) can send. The daemon refuses it by name and runs on.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::time::Duration;

use viwo_bus::{Bus, CameraInfo, FixedName, RgbdFrame};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_hil_tests::{Daemon, namespace};

fn info(width: u32, height: u32, device: &str) -> CameraInfo {
    CameraInfo {
        width,
        height,
        fx: 615.0,
        fy: 615.0,
        cx: 319.5,
        cy: 239.5,
        depth_scale_m: 0.001,
        fps: 30.0,
        device: FixedName::new(device),
        ..CameraInfo::default()
    }
}

#[test]
fn a_corrupt_camera_info_and_a_frame_of_the_wrong_size_are_refused_and_the_daemon_runs_on() {
    let ns = namespace("hostile-camera");
    let mut d = Daemon::spawn(&["--bus-input", "--duration", "10"], &ns);
    assert!(
        d.wait_for_line("viwod running", Duration::from_secs(10))
            .is_some(),
        "{:#?}",
        d.lines()
    );
    let bus = Bus::open(&format!("hil-hostile-{}", std::process::id()), &ns).unwrap();
    let infos = bus.publisher::<CameraInfo>().unwrap();
    let frames = bus.publisher::<RgbdFrame>().unwrap();
    let clock = MonotonicClock::new();
    // 2³¹ × 2³¹: before, the SLAM sized its buffers by it and the process aborted
    // ("memory allocation of 4611686018427387904 bytes failed", exit 134).
    let refused = (0..50).find_map(|_| {
        infos.publish(&info(1 << 31, 1 << 31, "corrupt")).unwrap();
        d.wait_for_line("camera_info refused", Duration::from_millis(200))
    });
    let line = refused.unwrap_or_else(|| panic!("no refusal: {:#?}", d.lines()));
    assert!(
        line.contains("corrupt") && line.contains("2147483648×2147483648"),
        "{line}"
    );
    // A usable one starts the SLAM; then a frame of another size is refused.
    let started = (0..50).find_map(|_| {
        infos.publish(&info(640, 480, "good")).unwrap();
        d.wait_for_line("slam started", Duration::from_millis(200))
    });
    assert!(started.is_some(), "{:#?}", d.lines());
    let wrong = (0..50).find_map(|_| {
        frames
            .publish_in_place(|f| {
                f.t_host_ns = clock.now_ns();
                f.flags = RgbdFrame::HAS_COLOR | RgbdFrame::HAS_DEPTH;
                f.depth_scale_m = 0.001;
                let _ = f.images_mut(320, 240);
            })
            .unwrap();
        d.wait_for_line("frame refused", Duration::from_millis(200))
    });
    let line = wrong.unwrap_or_else(|| panic!("no frame refusal: {:#?}", d.lines()));
    assert!(line.contains("320") && line.contains("640"), "{line}");
    // It runs to its --duration and exits cleanly.
    let (st, _) = d
        .wait_exit(Duration::from_secs(20))
        .expect("viwod exits at --duration");
    assert!(st.success(), "exit status {st:?}: {:#?}", d.lines());
}

/// Two senders at once: the first holds the wheels (its lease), the second is refused
/// until the lease lapses; a command stamped in the future is refused; every command
/// has its fate on `wheel_cmd_fate`.
#[test]
fn a_second_sender_and_a_future_stamp_are_refused_and_every_command_has_its_fate() {
    use std::process::{Command, Stdio};
    use viwo_bus::{CommandFate, WheelCommandFate, WheelCommandMsg};
    let ns = namespace("hostile-cmd");
    let mut d = Daemon::spawn(&["--sim", "--no-camera"], &ns);
    assert!(
        d.wait_for_line("mcu 1", Duration::from_secs(20)).is_some(),
        "{:#?}",
        d.lines()
    );
    let bus = Bus::open(&format!("hil-hostile-cmd-{}", std::process::id()), &ns).unwrap();
    let fates = bus.subscriber::<WheelCommandFate>().unwrap();
    let sender = |speed: &str, for_s: &str| {
        Command::new(viwo_hil_tests::bin("viwo"))
            .args(["--namespace", &ns, "cmd", "wheels", speed, speed])
            .args(["--for-s", for_s, "--rate-hz", "20", "--ttl-ms", "200"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    // Drained as they come (the subscriber keeps 64).
    let mut all = Vec::new();
    let wait = |ms: u64, all: &mut Vec<WheelCommandFate>| {
        let clock = MonotonicClock::new();
        let end = clock.now_ns() + ms * 1_000_000;
        while clock.now_ns() < end {
            fates.wait(Duration::from_millis(20)).unwrap();
            while let Some(f) = fates.recv().unwrap() {
                all.push(f);
            }
        }
    };
    let mut first = sender("1.0", "3");
    wait(1200, &mut all);
    let mut second = sender("2.0", "0.5");
    let (a, b) = (first.id(), second.id());
    while first.try_wait().unwrap().is_none() || second.try_wait().unwrap().is_none() {
        wait(50, &mut all);
    }
    assert!(first.wait().unwrap().success() && second.wait().unwrap().success());
    // After the first's lease (500 ms after its last command): a stamp 1 s ahead.
    let cmds = bus.publisher::<WheelCommandMsg>().unwrap();
    wait(1000, &mut all);
    let clock = MonotonicClock::new();
    cmds.publish(&WheelCommandMsg {
        t_host_ns: clock.now_ns() + 1_000_000_000,
        left_rad_s: 1.0,
        right_rad_s: 1.0,
        ttl_ms: 200,
        seq: 1,
        source: 77,
        ..Default::default()
    })
    .unwrap();
    wait(300, &mut all);
    let of =
        |src: u32| -> Vec<&WheelCommandFate> { all.iter().filter(|f| f.source == src).collect() };
    let (fa, fb, fc) = (of(a), of(b), of(77));
    println!(
        "first {} fates, second {}, future {}; first's fates {:?}",
        fa.len(),
        fb.len(),
        fc.len(),
        fa.iter().map(|f| f.fate).collect::<Vec<_>>()
    );
    assert!(fa.len() >= 55, "{}", fa.len());
    assert!(
        fa.iter().all(|f| f.fate == CommandFate::Forwarded as u8),
        "{fa:?}"
    );
    // The first's last command is a stop, sent as 0.
    let last = fa.last().unwrap();
    assert_eq!((last.sent_left_mrad_s, last.sent_right_mrad_s), (0, 0));
    assert!(fa.iter().any(|f| f.sent_left_mrad_s == 1000));
    assert!(fb.len() >= 8, "{}", fb.len());
    assert!(
        fb.iter()
            .all(|f| f.fate == CommandFate::Leased as u8 && f.lease_holder == a),
        "{fb:?}"
    );
    assert_eq!(fc.len(), 1);
    assert_eq!(fc[0].fate, CommandFate::Future as u8, "{:?}", fc[0]);
    assert_eq!(fc[0].refused, fb.len() as u64 + 1);
    d.signal(libc::SIGTERM);
    assert!(
        d.wait_exit(Duration::from_secs(5))
            .is_some_and(|(st, _)| st.success())
    );
}
