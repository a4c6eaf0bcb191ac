//! Conformance: the production drivers (tokio-serial transport) against the simulated
//! devices on ptys, speaking the real protocols.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::sync::Arc;
use std::time::Duration;

use viwo_bus::{ImuSample, LinkState, WheelSample};
use viwo_core::{Clock, Component, MonotonicClock};
use viwo_drivers::Collect;
use viwo_drivers::hi226::{Hi226Config, Hi226Driver};
use viwo_drivers::stm32::{Stm32Config, Stm32Driver};
use viwo_drivers::transport::SerialConnector;
use viwo_sim::{Fault, SimConfig, SimStats, Simulation, Truth, TruthLog};

struct Rig {
    _dir: tempfile::TempDir,
    sim: Simulation,
    clock: Arc<dyn Clock>,
    truth: TruthLog,
}

fn rig() -> Rig {
    let dir = tempfile::tempdir().unwrap();
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let truth: TruthLog = Default::default();
    let sim = Simulation::start(
        &SimConfig::default(),
        dir.path(),
        clock.clone(),
        Some(truth.clone()),
    )
    .unwrap();
    Rig {
        _dir: dir,
        sim,
        clock,
        truth,
    }
}

fn imu_driver(r: &Rig) -> Hi226Driver<SerialConnector, Collect<ImuSample>> {
    let path = r.sim.imu.path().to_str().unwrap().to_string();
    let cfg = Hi226Config {
        port: Some(path.clone()),
        ..Default::default()
    };
    let conn = SerialConnector::new(&path, cfg.baud).unwrap();
    Hi226Driver::new(cfg, conn, r.clock.clone(), Collect::default()).unwrap()
}

fn wheel_driver(r: &Rig) -> Stm32Driver<SerialConnector, Collect<WheelSample>> {
    let path = r.sim.stm32.path().to_str().unwrap().to_string();
    let cfg = Stm32Config {
        port: Some(path.clone()),
        ..Default::default()
    };
    let conn = SerialConnector::new(&path, cfg.baud).unwrap();
    Stm32Driver::new(cfg, conn, r.clock.clone(), Collect::default()).unwrap()
}

/// Runs `d` until `done` holds or `limit` passes; returns whether `done` held.
fn run_until<D: Component>(
    d: &mut D,
    clock: &dyn Clock,
    limit: Duration,
    mut done: impl FnMut(&D) -> bool,
) -> bool {
    let end = clock.now_ns() + limit.as_nanos() as u64;
    while clock.now_ns() < end {
        d.process().unwrap();
        if done(d) {
            return true;
        }
    }
    false
}

#[test]
fn imu_samples_match_the_simulated_truth() {
    let r = rig();
    let mut d = imu_driver(&r);
    d.start().unwrap();
    let clock = r.clock.clone();
    let t0 = clock.now_ns();
    assert!(run_until(&mut d, &*clock, Duration::from_secs(10), |d| d
        .outputs()
        .samples
        .len()
        >= 400));
    let secs = clock.secs_since(t0);
    d.stop();
    let out = d.outputs();
    assert_eq!(d.decoder_stats().crc_errors, 0);
    // consecutive sequence numbers and device times 5 ms apart: nothing lost
    for w in out.samples.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1);
        assert_eq!(
            w[1].device_time_raw.wrapping_sub(w[0].device_time_raw),
            5,
            "{:?}",
            w
        );
        assert_eq!(w[1].dropped_before, 0);
        // taken in order, stamped in order: the filter drops a stamp that goes back
        assert!(
            w[1].t_host_ns > w[0].t_host_ns,
            "stamps out of order: {w:?}"
        );
    }
    // every sample equals what the device measured (device units converted to SI)
    let truth = r.truth.lock().unwrap();
    let imu_truth: Vec<_> = truth
        .iter()
        .filter_map(|t| match t {
            Truth::Imu(s) => Some(*s),
            _ => None,
        })
        .collect();
    let mut matched = 0;
    for s in &out.samples {
        if let Some(t) = imu_truth
            .iter()
            .find(|t| t.sol.time_ms == s.device_time_raw)
        {
            for i in 0..3 {
                assert!((s.gyro_rad_s[i] - f64::from(t.sol.gyr_dps[i]).to_radians()).abs() < 1e-6);
                assert!((s.accel_m_s2[i] - f64::from(t.sol.acc_g[i]) * 9.80665).abs() < 1e-5);
            }
            // receive time is after the true sample time, by the link delay
            let t_true_ns = r.sim.t0_ns + (t.t_true_s * 1e9) as u64;
            assert!(s.t_rx_ns >= t_true_ns, "received before sampled");
            // the translated stamp is the sample instant; the first frames were queued
            // in the pty before the port opened and cannot be placed until later frames
            // show the queueing (2 s of data: coarse lock only)
            let err_us = (s.t_host_ns as f64 - t_true_ns as f64) / 1e3;
            if s.seq > 100 {
                assert!(
                    err_us.abs() < 2000.0,
                    "stamp of #{} {err_us:.0} µs off",
                    s.seq
                );
            }
            assert!(
                s.t_rx_ns - t_true_ns < 200_000_000,
                "received {} ms late",
                (s.t_rx_ns - t_true_ns) / 1_000_000
            );
            matched += 1;
        }
    }
    assert!(matched >= 400, "{matched}");
    println!("imu: {} samples in {secs:.2} s", out.samples.len());
}

#[test]
fn wheel_samples_unwrap_ticks_and_carry_device_time() {
    let r = rig();
    let mut d = wheel_driver(&r);
    d.start().unwrap();
    let clock = r.clock.clone();
    assert!(run_until(&mut d, &*clock, Duration::from_secs(10), |d| d
        .outputs()
        .samples
        .len()
        >= 200));
    assert!(run_until(&mut d, &*clock, Duration::from_secs(3), |d| d
        .heartbeat()
        .is_some()));
    d.stop();
    let out = d.outputs();
    assert_eq!(d.decoder_stats().crc_errors, 0);
    for w in out.samples.windows(2) {
        assert_eq!(
            w[1].device_time_raw_us
                .wrapping_sub(w[0].device_time_raw_us),
            10_000
        );
    }
    let truth = r.truth.lock().unwrap();
    for s in &out.samples {
        let t = truth.iter().find_map(|t| match t {
            Truth::Wheel(w) if w.msg.t_us == s.device_time_raw_us => Some(*w),
            _ => None,
        });
        let t = t.expect("every sample has a truth record");
        assert_eq!(s.left_ticks_raw, t.msg.left_ticks);
        assert_eq!(s.left_ticks.rem_euclid(65_536), i64::from(t.msg.left_ticks));
    }
    assert_eq!(d.heartbeat().unwrap().fw_version, 0x0102);
}

fn wait_state<D: Component>(
    d: &mut D,
    clock: &dyn Clock,
    h: impl Fn(&D) -> Option<LinkState>,
    want: LinkState,
    limit: Duration,
) -> bool {
    run_until(d, clock, limit, |d| h(d) == Some(want))
}

#[test]
fn imu_faults_are_counted_and_the_driver_recovers() {
    let r = rig();
    let mut d = imu_driver(&r);
    d.start().unwrap();
    let clock = r.clock.clone();
    assert!(run_until(&mut d, &*clock, Duration::from_secs(10), |d| d
        .outputs()
        .samples
        .len()
        >= 50));

    // bad CRC ×5: exactly five CRC errors, the neighbours survive
    for _ in 0..5 {
        r.sim.imu.inject(Fault::BadCrc);
        let n = r
            .sim
            .imu
            .stats()
            .bad_crc
            .load(std::sync::atomic::Ordering::Relaxed);
        assert!(run_until(
            &mut d,
            &*clock,
            Duration::from_secs(2),
            |_| SimStats::get(&r.sim.imu.stats().bad_crc) > n
        ));
    }
    let n = d.outputs().samples.len();
    assert!(run_until(&mut d, &*clock, Duration::from_secs(2), |d| d
        .outputs()
        .samples
        .len()
        > n + 20));
    assert_eq!(d.decoder_stats().crc_errors, 5);

    // garbage ×5: at least five resyncs
    let resyncs = d.decoder_stats().resyncs;
    for _ in 0..5 {
        let g = SimStats::get(&r.sim.imu.stats().garbage);
        r.sim.imu.inject(Fault::Garbage(37));
        assert!(run_until(
            &mut d,
            &*clock,
            Duration::from_secs(2),
            |_| SimStats::get(&r.sim.imu.stats().garbage) > g
        ));
    }
    let n = d.outputs().samples.len();
    assert!(run_until(&mut d, &*clock, Duration::from_secs(2), |d| d
        .outputs()
        .samples
        .len()
        > n + 20));
    assert!(d.decoder_stats().resyncs >= resyncs + 5);

    // stall: counted, and the lost samples show up as drops
    let drops_before: u64 = d
        .outputs()
        .samples
        .iter()
        .map(|s| u64::from(s.dropped_before))
        .sum();
    r.sim.imu.inject(Fault::Stall(Duration::from_millis(500)));
    let stalled = run_until(&mut d, &*clock, Duration::from_secs(3), |d| {
        d.outputs().health.last().map(|h| h.link_state()) == Some(LinkState::Stalled)
    });
    assert!(stalled, "stall reported in health");
    let n = d.outputs().samples.len();
    assert!(run_until(&mut d, &*clock, Duration::from_secs(3), |d| d
        .outputs()
        .samples
        .len()
        > n + 20));
    let drops_after: u64 = d
        .outputs()
        .samples
        .iter()
        .map(|s| u64::from(s.dropped_before))
        .sum();
    assert!(
        drops_after - drops_before >= 90,
        "{drops_before} → {drops_after}"
    );

    // unplug/replug 20×: each time samples flow again within 1 s of the replug
    for i in 0..20u64 {
        r.sim.imu.inject(Fault::Unplug);
        assert!(
            wait_state(
                &mut d,
                &*clock,
                |d| d.outputs().health.last().map(|h| h.link_state()),
                LinkState::Disconnected,
                Duration::from_secs(2)
            ),
            "unplug {i} noticed"
        );
        r.sim.imu.inject(Fault::Replug);
        assert!(run_until(
            &mut d,
            &*clock,
            Duration::from_secs(1),
            |_| SimStats::get(&r.sim.imu.stats().replugs) > i
        ));
        let t_replug = clock.now_ns();
        let n = d.outputs().samples.len();
        assert!(
            run_until(&mut d, &*clock, Duration::from_secs(2), |d| d
                .outputs()
                .samples
                .len()
                > n),
            "samples after replug {i}"
        );
        let dt_ms = (clock.now_ns() - t_replug) / 1_000_000;
        assert!(dt_ms < 1000, "replug {i}: samples after {dt_ms} ms");
    }
    d.stop();
    let h = d.outputs().health.last().unwrap();
    assert_eq!(h.disconnects, 20);
    assert_eq!(h.connects, 21);
    assert!(h.stalls >= 1);
}

#[test]
fn mcu_timer_wrap_keeps_device_time_continuous_and_commands_reach_the_mcu() {
    use firmware_protocol::stm32::WheelCommand;
    let dir = tempfile::tempdir().unwrap();
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let mut cfg = SimConfig::default();
    // the MCU's µs timer wraps 1.5 s after the start
    cfg.stm32.clock.offset_s = 4_294_967_296.0 * 1e-6 - 1.5;
    let sim = Simulation::start(&cfg, dir.path(), clock.clone(), None).unwrap();
    let path = sim.stm32.path().to_str().unwrap().to_string();
    let dcfg = Stm32Config {
        port: Some(path.clone()),
        ..Default::default()
    };
    let conn = SerialConnector::new(&path, dcfg.baud).unwrap();
    let mut d = Stm32Driver::new(dcfg, conn, clock.clone(), Collect::default()).unwrap();
    d.start().unwrap();
    assert!(run_until(&mut d, &*clock, Duration::from_secs(10), |d| d
        .outputs()
        .samples
        .len()
        >= 300));
    let s = &d.outputs().samples;
    let wrapped = s
        .windows(2)
        .filter(|w| w[1].device_time_raw_us < w[0].device_time_raw_us)
        .count();
    assert_eq!(wrapped, 1, "the raw µs timer wrapped once");
    for w in s.windows(2) {
        assert_eq!(
            w[1].t_device_ns - w[0].t_device_ns,
            10_000_000,
            "unwrapped time is continuous"
        );
        assert_eq!(w[1].dropped_before, 0);
    }
    assert_eq!(
        d.outputs().health.iter().map(|h| h.device_resets).max(),
        Some(0),
        "a wrap is not a reset"
    );

    let cmd = WheelCommand {
        left_mrad_s: 500,
        right_mrad_s: -500,
        ttl_ms: 200,
        seq: 1,
        flags: 0,
    };
    d.send_command(&cmd).unwrap();
    assert!(run_until(
        &mut d,
        &*clock,
        Duration::from_secs(2),
        |_| SimStats::get(&sim.stm32.stats().host_frames) >= 1
    ));
    assert_eq!(SimStats::get(&sim.stm32.stats().host_errors), 0);
    d.stop();
}
