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
