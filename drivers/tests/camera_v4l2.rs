#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The V4L2 driver on a host without cameras: clear errors for a missing node and for a
//! node that is not a V4L2 device, the driver staying alive and retrying, and the
//! configuration. Capture from a real node runs in the VM against vivid
//! (`examples/v4l2_probe.rs`).

use std::sync::Arc;

use viwo_bus::{DeviceKind, LinkState};
use viwo_core::{Component, SimClock};
use viwo_drivers::camera::v4l2::{V4l2Config, V4l2Format, V4l2Source};
use viwo_drivers::camera::{CameraDriver, CameraError, CameraSource, FrameBuffer};

const MISSING: &str = "/dev/video-viwo-test-missing";

#[test]
fn a_missing_node_is_a_clear_retryable_error() {
    let clock = Arc::new(SimClock::new(1_000));
    let cfg = V4l2Config {
        device: MISSING.into(),
        ..V4l2Config::default()
    };
    let mut src = V4l2Source::new(cfg, clock);
    let err = src.open().unwrap_err();
    let text = err.to_string();
    assert!(
        text.starts_with(&format!("no V4L2 device {MISSING}: ")),
        "{text}"
    );
    assert!(text.contains("No such file or directory"), "{text}");
    assert!(text.contains("v4l2-ctl --list-devices"), "{text}");
    assert!(matches!(err, CameraError::Open { .. }));
    assert!(err.is_retryable());
}

#[test]
fn the_driver_reports_the_missing_node_and_keeps_retrying() {
    let clock = SimClock::new(5_000_000_000);
    let cfg = V4l2Config {
        device: MISSING.into(),
        ..V4l2Config::default()
    };
    let settings = cfg.driver_settings();
    let src = V4l2Source::new(cfg, Arc::new(clock.clone()));
    let mut drv =
        CameraDriver::new(src, settings, Arc::new(clock.clone()), FrameBuffer::new()).unwrap();
    let err = drv.start().unwrap_err();
    assert!(err.to_string().contains("no V4L2 device"));
    let h = *drv.outputs().health.last().unwrap();
    assert_eq!(h.kind(), DeviceKind::Camera);
    assert_eq!(h.link_state(), LinkState::Connecting);
    assert_eq!(h.port.as_str(), MISSING);
    assert!(h.last_error.as_str().starts_with("no V4L2 device"));
    for _ in 0..3 {
        clock.set_ns(drv.next_retry_ns());
        drv.process().unwrap();
    }
    assert_eq!(drv.stats().failed_attempts, 4);
    assert_eq!(drv.state(), LinkState::Connecting);
}

#[test]
fn a_node_that_is_not_v4l2_is_named_as_such() {
    let cfg = V4l2Config {
        device: "/dev/null".into(),
        ..V4l2Config::default()
    };
    let mut src = V4l2Source::new(cfg, Arc::new(SimClock::new(0)));
    let text = src.open().unwrap_err().to_string();
    assert!(text.starts_with("/dev/null is not a V4L2 device"), "{text}");
}

#[test]
fn config_parses_with_defaults_and_rejects_unknown_keys() {
    let cfg: V4l2Config = toml::from_str(
        r#"
        device = "/dev/viwo/camera"
        depth_device = "/dev/video2"
        format = "mjpeg"
        width = 848
        fps = 15
        exposure_us = 8000
        [intrinsics]
        fx = 600.0
        fy = 600.5
        cx = 424.0
        cy = 240.0
        [link]
        reconnect_max_ms = 8000
        "#,
    )
    .unwrap();
    assert_eq!(cfg.format, V4l2Format::Mjpeg);
    assert_eq!((cfg.width, cfg.height, cfg.fps), (848, 480, 15));
    assert_eq!(cfg.depth_device.as_deref(), Some("/dev/video2"));
    assert_eq!(cfg.link.reconnect_max_ms, 8000);
    assert_eq!(cfg.link.stall_timeout_ms, 500);
    assert_eq!(cfg.intrinsics.unwrap().distortion, [0.0; 5]);
    assert!(cfg.problems().is_empty(), "{:?}", cfg.problems());

    let err = toml::from_str::<V4l2Config>("devcie = \"/dev/video0\"").unwrap_err();
    assert!(err.to_string().contains("unknown field `devcie`"), "{err}");
    let err = toml::from_str::<V4l2Config>("format = \"h264\"").unwrap_err();
    assert!(err.to_string().contains("unknown variant `h264`"), "{err}");

    // A calibrated lens: coefficients and what they mean (default plumb_bob).
    let cfg: V4l2Config = toml::from_str(
        r#"
        [intrinsics]
        fx = 600.0
        fy = 600.0
        cx = 320.0
        cy = 240.0
        distortion = [0.1, -0.2, 0.001, 0.0, 0.05]
        distortion_model = "inverse_brown_conrady"
        "#,
    )
    .unwrap();
    let i = cfg.intrinsics.unwrap();
    assert_eq!(i.distortion, [0.1, -0.2, 0.001, 0.0, 0.05]);
    assert_eq!(
        i.distortion_model,
        viwo_bus::DistortionModel::InverseBrownConrady
    );
    let cfg: V4l2Config =
        toml::from_str("[intrinsics]\nfx = 600.0\nfy = 600.0\ncx = 320.0\ncy = 240.0\n").unwrap();
    assert_eq!(
        cfg.intrinsics.unwrap().distortion_model,
        viwo_bus::DistortionModel::PlumbBob
    );
    let err = toml::from_str::<V4l2Config>(
        "[intrinsics]\nfx = 1.0\nfy = 1.0\ncx = 1.0\ncy = 1.0\ndistortion_model = \"fisheye\"\n",
    )
    .unwrap_err();
    assert!(
        err.to_string().contains("unknown variant `fisheye`"),
        "{err}"
    );
}

#[test]
fn the_driver_can_move_to_the_camera_thread() {
    fn is_send<T: Send>() {}
    is_send::<CameraDriver<V4l2Source, FrameBuffer>>();
}
