//! The HIL VM stage: `vm/run.sh` boots Debian's kernel in QEMU (vcan, can-raw, vivid),
//! runs the guest steps, and prints their `HIL-RESULT {json}` lines; this test shows
//! them and asserts on the numbers, and compares the guest's candump capture, decoded
//! with the DBC by cantools, with firmware-protocol's decode and with what the driver
//! published.
//!
//! It boots a VM (about a minute under emulation, plus a cold build and apt), so it runs
//! only when asked (`VIWO_HIL_VM`, see `viwo_hil_tests::vm`).
//!
//! ```sh
//! VIWO_HIL_VM=require cargo test -p viwo-hil-tests --test vm -- --nocapture
//! ```

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::collections::{HashMap, HashSet};
use std::path::Path;

use firmware_protocol::stm32::Message;
use serde_json::{Value, json};

fn f(v: &Value, path: &str) -> f64 {
    let mut x = v;
    for k in path.split('.') {
        x = &x[k];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{path} missing in {v}"))
}

fn b(v: &Value, path: &str) -> bool {
    let mut x = v;
    for k in path.split('.') {
        x = &x[k];
    }
    x.as_bool()
        .unwrap_or_else(|| panic!("{path} missing in {v}"))
}

fn check_can_driver(r: &Value) {
    assert!(r.get("error").is_none(), "{r}");
    // streaming
    assert!((f(r, "baseline.rate_device_hz") - 100.0).abs() < 1.0, "{r}");
    assert!((f(r, "baseline.rate_host_hz") - 100.0).abs() < 3.0, "{r}");
    assert_eq!(f(r, "baseline.decode_errors"), 0.0);
    assert_eq!(f(r, "baseline.dropped"), 0.0);
    assert_eq!(f(r, "baseline.tick_mismatches"), 0.0);
    assert!(f(r, "baseline.pongs") >= 5.0, "two-way clock samples");
    // TTL
    assert_eq!(f(r, "ttl.commands_received"), f(r, "ttl.commands_sent"));
    assert_eq!(f(r, "ttl.expired"), 1.0, "wheels stopped once");
    assert!(b(r, "ttl.stopped") && b(r, "ttl.heartbeat_driving_seen"));
    assert!(b(r, "ttl.heartbeat_idle_after"));
    let after = f(r, "ttl.stop_after_ms");
    // the last command went out 100 ms before the wait started: expiry ≈ 200 ms later
    assert!(
        after > 100.0 && after < 600.0,
        "stopped {after} ms after the wait began"
    );
    // 20 % frame loss
    let p = f(r, "loss.loss_measured");
    assert!((0.12..0.28).contains(&p), "measured loss {p}");
    assert!(
        (f(r, "loss.dropped_counted") - f(r, "loss.encoders_lost")).abs() <= 2.0,
        "{r}"
    );
    assert_eq!(
        f(r, "loss.tick_mismatches"),
        0.0,
        "ticks continuous under loss"
    );
    // error frames and bus-off
    assert_eq!(f(r, "bus_errors.crc"), 5.0);
    assert_eq!(f(r, "bus_errors.protocol"), 7.0);
    assert_eq!(f(r, "bus_errors.health_crc_errors"), 5.0);
    assert_eq!(f(r, "bus_errors.health_framing_errors"), 7.0);
    assert!(b(r, "bus_errors.bus_off_seen") && b(r, "bus_errors.recovered"));
    assert_eq!(
        r["bus_errors"]["state_during_bus_off"],
        json!("Disconnected")
    );
    assert_eq!(f(r, "bus_errors.restarts"), 1.0);
    assert_eq!(f(r, "bus_errors.health_resyncs"), 1.0);
    assert_eq!(f(r, "bus_errors.tick_mismatches"), 0.0);
    // interface down and up
    let d = &r["interface_down_up"];
    assert!(d.get("error").is_none(), "{d}");
    assert!(b(d, "noticed") && b(d, "recovered"), "{d}");
    assert!(f(d, "disconnects") >= 1.0, "{d}");
    assert!(f(d, "recover_ms") < 2000.0, "{d}");
    assert_eq!(
        f(d, "tick_mismatches"),
        0.0,
        "ticks continuous across down/up"
    );
    assert_eq!(d["health_state_after"], json!("Streaming"));
    assert_eq!(f(r, "total.tick_mismatches"), 0.0);
}

fn signals_of(m: &Message) -> Value {
    match *m {
        Message::EncoderSample(e) => {
            json!({"t_us": e.t_us, "left_ticks": e.left_ticks, "right_ticks": e.right_ticks})
        }
        Message::MotorStatus(s) => json!({"left_current_ma": s.left_current_ma,
            "right_current_ma": s.right_current_ma, "battery_mv": s.battery_mv,
            "fault_flags": s.fault_flags}),
        Message::WheelCommand(c) => json!({"left_mrad_s": c.left_mrad_s,
            "right_mrad_s": c.right_mrad_s, "ttl_ms": c.ttl_ms, "seq": c.seq, "flags": c.flags}),
        Message::TimePing(p) => json!({"seq": p.seq, "host_t": p.host_t}),
        Message::TimePong(p) => json!({"seq": p.seq, "t_us": p.t_us}),
        Message::Heartbeat(h) => json!({"state": h.state, "fw_version": h.fw_version,
            "uptime_s": h.uptime_s, "error_count": h.error_count}),
    }
}

fn read_jsonl(p: &Path) -> Vec<Value> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// cantools' decode of every frame == firmware-protocol's; what the driver published
/// and sent == what was on the bus.
fn check_candump(r: &Value, out: &Path) {
    assert_eq!(f(r, "decode_errors"), 0.0, "{r}");
    assert_eq!(f(r, "unknown_ids"), 0.0, "{r}");
    for m in [
        "EncoderSample",
        "MotorStatus",
        "WheelCommand",
        "TimePing",
        "TimePong",
        "Heartbeat",
    ] {
        assert!(
            f(r, &format!("by_message.{m}")) >= 1.0,
            "{m} on the bus: {r}"
        );
    }
    let dbc = read_jsonl(&out.join("candump-decoded.jsonl"));
    let mut on_bus: HashMap<String, HashSet<String>> = HashMap::new();
    for rec in &dbc {
        let id = rec["id"].as_u64().unwrap() as u16;
        let data: Vec<u8> = (0..8)
            .map(|i| u8::from_str_radix(&rec["data"].as_str().unwrap()[2 * i..2 * i + 2], 16))
            .collect::<Result<_, _>>()
            .unwrap();
        let m = Message::from_can(id, &data).unwrap_or_else(|e| panic!("{rec}: {e}"));
        assert_eq!(rec["name"], json!(m.name()));
        assert_eq!(
            rec["signals"],
            signals_of(&m),
            "cantools vs firmware-protocol on {rec}"
        );
        on_bus
            .entry(m.name().to_string())
            .or_default()
            .insert(rec["signals"].to_string());
    }
    let capture = read_jsonl(&out.join("capture.jsonl"));
    let mut published = 0;
    for rec in &capture {
        let kind = rec["kind"].as_str().unwrap();
        let mut sig = rec.clone();
        if let Some(o) = sig.as_object_mut() {
            o.remove("kind");
        }
        assert!(
            on_bus
                .get(kind)
                .is_some_and(|s| s.contains(&sig.to_string())),
            "{kind} {sig} from the driver is not on the bus as decoded by cantools"
        );
        published += usize::from(kind == "EncoderSample");
    }
    let encoders_on_bus = on_bus.get("EncoderSample").map_or(0, HashSet::len);
    println!(
        "candump cross-check: {} frames decoded by cantools = firmware-protocol; {published} \
         driver samples of {encoders_on_bus} EncoderSamples on the bus, all with equal values",
        dbc.len()
    );
    assert!(
        published > 250,
        "{published} samples published during the capture"
    );
    // candump starts before the driver's socket opens and stops after it closes
    assert!(encoders_on_bus >= published && encoders_on_bus <= published + 20);
}

fn check_v4l2(r: &Value) {
    if let Some(why) = r.get("skipped") {
        println!("v4l2 step skipped in the guest: {why}");
        return;
    }
    assert!(b(r, "exit_ok"), "{r}");
    let fps = f(r, "fps_measured");
    let want = f(r, "fps_configured");
    assert!(
        (fps - want).abs() <= 0.05 * want,
        "vivid at {fps} fps, configured {want}: {r}"
    );
    assert!(b(r, "monotonic_stamps"), "{r}");
    assert_eq!(f(r, "frames"), 90.0, "{r}");
}

fn check_viwod(r: &Value) {
    assert!(r.get("error").is_none(), "{r}");
    assert!(b(r, "viwo_hz_ok"), "{r}");
    let hz = f(r, "wheel_hz");
    assert!((hz - 100.0).abs() <= 2.0, "viwo hz wheel: {hz} Hz");
    assert_eq!(f(r, "lost"), 0.0, "{r}");
    assert!(f(r, "messages") >= 450.0, "{r}");
    assert!(b(r, "exit_ok"), "viwod exits 0 after SIGTERM: {r}");
}

#[test]
fn vm_stage_can_vivid_and_viwod_on_can() {
    let Some((res, out)) = viwo_hil_tests::vm::run_stage("hil-tests/vm/run.sh") else {
        return;
    };
    let get = |k: &str| {
        res.get(k)
            .unwrap_or_else(|| panic!("no {k} result from the guest"))
    };
    let boot = get("boot");
    assert_eq!(boot["vcan0"], json!(true), "{boot}");
    assert!(f(boot, "video_devices") >= 1.0, "vivid devices: {boot}");
    check_can_driver(get("can_driver"));
    check_candump(get("candump_dbc"), &out);
    check_v4l2(get("v4l2"));
    check_viwod(get("viwod_can"));
    let t = get("timing");
    println!(
        "VM stage: {} s total (install {} s, build {} s, boot+guest {} s, accel {})",
        t["total_s"], t["install_s"], t["build_s"], t["vm_s"], t["accel"]
    );
}
