//! Bad inputs: non-finite values, wild jumps, stamps far in the future or older than the
//! history, duplicates, out-of-order delivery. Each is rejected (or put in its place) and
//! counted, and the filter never outputs NaN.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::*;
use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use viwo_fusion::{
    Fusion, FusionConfig, ImuInput, MeasurementKind, Mode, Output, RejectReason, VisualPose,
    WheelTicks,
};
use viwo_sim::imu::Hi226SimConfig;
use viwo_sim::stm32::Stm32SimConfig;
use viwo_sim::vo::{AbsoluteVoConfig, absolute_vo};

struct Data {
    imu: Vec<ImuInput>,
    wheel: Vec<WheelTicks>,
    visual: Vec<VisualPose>,
}

/// 12 s of the simulated robot with an absolute visual pose stream (no outliers).
fn data(seed: u64) -> Data {
    let motion = default_loop();
    let dur = 12.0;
    let run = simulate_robot(
        motion.clone(),
        Hi226SimConfig::default(),
        Stm32SimConfig::default(),
        dur,
        seed,
        None,
    );
    let gt = base_gt(motion.as_ref(), dur, 200.0);
    let cfg = AbsoluteVoConfig {
        outlier_probability: 0.0,
        dropouts: 0,
        ..AbsoluteVoConfig::default()
    };
    let vo = absolute_vo(&gt, &cfg, seed).unwrap();
    Data {
        imu: run.imu,
        wheel: run.wheel,
        visual: visual_inputs(&vo.frames),
    }
}

fn assert_finite(o: &Output) {
    assert!(o.position_m.iter().all(|v| v.is_finite()), "{o:?}");
    assert!(o.orientation.coords.iter().all(|v| v.is_finite()), "{o:?}");
    assert!(o.linear_velocity_m_s.iter().all(|v| v.is_finite()), "{o:?}");
    assert!(o.pose_covariance.iter().all(|v| v.is_finite()), "{o:?}");
    assert!(o.twist_covariance.iter().all(|v| v.is_finite()), "{o:?}");
}

/// Feeds everything in stamp order (visual 50 ms late); `tamper` may change an event.
fn feed(f: &mut Fusion, d: &Data, mut on_output: impl FnMut(&Output)) {
    let mut ev: Vec<(i64, u8, usize)> = Vec::new();
    ev.extend(d.imu.iter().enumerate().map(|(i, s)| (s.t_ns, 0, i)));
    ev.extend(d.wheel.iter().enumerate().map(|(i, s)| (s.t_ns, 1, i)));
    ev.extend(
        d.visual
            .iter()
            .enumerate()
            .map(|(i, s)| (s.t_ns + 50_000_000, 2, i)),
    );
    ev.sort();
    for (_, k, i) in ev {
        match k {
            0 => {
                if let Ok(Some(o)) = f.push_imu(&d.imu[i]) {
                    on_output(&o);
                }
            }
            1 => {
                let _ = f.push_wheel(&d.wheel[i]);
            }
            _ => {
                let _ = f.push_visual(&d.visual[i]);
            }
        }
    }
}

#[test]
fn non_finite_and_out_of_range_samples_are_rejected_and_counted() {
    let mut d = data(1);
    // Poison some samples after initialization.
    for k in [900usize, 1300, 1301, 1700] {
        d.imu[k].gyro_rad_s[1] = f64::NAN;
    }
    d.imu[1500].accel_m_s2[2] = f64::INFINITY;
    d.imu[1600].gyro_rad_s[0] = 1e3; // beyond the ±2000 °/s range
    d.wheel[700].left_ticks += 10_000_000; // a counter glitch: 20 m/s+
    let n_vis = d.visual.len();
    d.visual[100].pose.translation.vector.x = f64::NAN;
    d.visual[120].covariance = Some(Matrix6::from_diagonal_element(-1.0));
    d.visual[140].pose.translation.vector.y += 100.0; // a huge jump
    let mut f = Fusion::new(&FusionConfig::default()).unwrap();
    let mut n_out = 0;
    feed(&mut f, &d, |o| {
        assert_finite(o);
        n_out += 1;
    });
    f.finish();
    let h = f.health();
    println!(
        "robustness: imu {:?}\n  wheel {:?}\n  visual {:?}",
        h.counts.imu, h.counts.wheel, h.counts.visual_pose
    );
    assert_eq!(h.counts.imu.rejected_invalid, 6);
    assert!(h.counts.wheel.rejected_invalid >= 1, "{:?}", h.counts.wheel);
    assert_eq!(h.counts.visual_pose.rejected_invalid, 2);
    assert!(h.counts.visual_pose.rejected_gate >= 1);
    let mut rej = Vec::new();
    while let Some(r) = f.pop_rejection() {
        rej.push(r);
    }
    assert!(rej.iter().any(|r| r.kind == MeasurementKind::VisualPose
        && r.t_ns == d.visual[140].t_ns
        && r.reason == RejectReason::Gate));
    assert!(n_out > 2000);
    assert!(h.counts.visual_pose.accepted as usize > n_vis - 40);
}

/// A map that moved under the filter (every visual pose from 8 s on 0.3 m off): after
/// `refusing_after_rejections` gated poses in a row the output says the filter refuses the
/// camera (the SLAM then re-sets map→odom); the filter re-anchors only after
/// `reanchor_after_rejections`. With the flag off it is never raised.
#[test]
fn gated_poses_in_a_row_raise_refusing_visual_before_the_filter_re_anchors() {
    let mut d = data(2);
    let t_shift = d.visual[0].t_ns + 8_000_000_000;
    for v in &mut d.visual {
        if v.t_ns >= t_shift {
            v.pose.translation.vector.x += 0.3;
        }
    }
    let run = |cfg: &FusionConfig| {
        let mut f = Fusion::new(cfg).unwrap();
        let mut before = 0usize;
        let mut after = 0usize;
        feed(&mut f, &d, |o| {
            assert_finite(o);
            if o.refusing_visual {
                if o.t_ns < t_shift {
                    before += 1;
                } else {
                    after += 1;
                }
            }
        });
        f.finish();
        (before, after, f.health().counts.visual_pose.rejected_gate)
    };
    let cfg = FusionConfig::default();
    assert_eq!(cfg.visual.refusing_after_rejections, 2);
    assert!(cfg.visual.reanchor_after_rejections > cfg.visual.refusing_after_rejections);
    let (before, after, gated) = run(&cfg);
    assert_eq!(before, 0, "refusing before the map moved");
    assert!(after > 0 && gated >= 2, "never refusing: {gated} gated");
    let mut off = FusionConfig::default();
    off.visual.refusing_after_rejections = 0;
    let (before, after, gated) = run(&off);
    assert_eq!((before, after), (0, 0), "{gated} gated");
}

#[test]
fn stamps_beyond_the_history_are_rejected() {
    let d = data(2);
    let mut f = Fusion::new(&FusionConfig::default()).unwrap();
    // Run 8 s.
    let cut = d.imu.iter().position(|s| s.t_ns > ns(8.0)).unwrap();
    let short = Data {
        imu: d.imu[..cut].to_vec(),
        wheel: d
            .wheel
            .iter()
            .filter(|w| w.t_ns < ns(8.0))
            .copied()
            .collect(),
        visual: d
            .visual
            .iter()
            .filter(|v| v.t_ns < ns(7.9))
            .copied()
            .collect(),
    };
    feed(&mut f, &short, |_| {});
    let mk = |t_ns: i64| VisualPose {
        t_ns,
        pose: Isometry3::identity(),
        covariance: None,
        reset: false,
    };
    // 5 s old (history 1 s), 100 s in the future, and a plausible one.
    let e = f.push_visual(&mk(ns(3.0))).unwrap_err();
    assert_eq!(e.reason, RejectReason::TooOld);
    let e = f.push_visual(&mk(ns(108.0))).unwrap_err();
    assert_eq!(e.reason, RejectReason::Future);
    // A future IMU stamp (one bad sample) is held, then rejected when the next sample
    // continues the old time base; the filter goes on.
    let last = *short.imu.last().unwrap();
    let bogus = ImuInput {
        t_ns: last.t_ns + 50_000_000_000,
        ..last
    };
    assert!(f.push_imu(&bogus).unwrap().is_none());
    let next = d.imu[cut];
    let out = f.push_imu(&next).unwrap().unwrap();
    assert_finite(&out);
    assert_eq!(out.t_ns, next.t_ns);
    // An encoder sample from the far future is rejected and does not block later ones.
    let w_last = *short.wheel.last().unwrap();
    let e = f
        .push_wheel(&WheelTicks {
            t_ns: w_last.t_ns + 100_000_000_000,
            ..w_last
        })
        .unwrap_err();
    assert_eq!(e.reason, RejectReason::Future);
    let w_next = d.wheel.iter().find(|w| w.t_ns > w_last.t_ns).unwrap();
    f.push_wheel(w_next).unwrap();
    // An IMU sample older than the history.
    let e = f.push_imu(&d.imu[10]).unwrap_err();
    assert_eq!(e.reason, RejectReason::TooOld);
    let h = f.health();
    println!("robustness: counts {:?}", h.counts);
    assert_eq!(h.counts.visual_pose.rejected_too_old, 1);
    assert_eq!(h.counts.visual_pose.rejected_future, 1);
    assert_eq!(h.counts.imu.rejected_future, 1);
    assert_eq!(h.counts.imu.rejected_too_old, 1);
    assert_eq!(h.counts.wheel.rejected_future, 1);
    assert_eq!(h.resets, 0);
}

#[test]
fn duplicates_are_dropped_and_out_of_order_samples_put_in_place() {
    let d = data(3);
    // Reference: in order.
    let mut a = Fusion::new(&FusionConfig::default()).unwrap();
    feed(&mut a, &d, |_| {});
    // Same data with every 50th IMU sample delivered twice and every 37th swapped with
    // its successor, every wheel sample 20th twice, visual poses shuffled in pairs.
    let mut imu = Vec::new();
    let mut k = 0;
    while k < d.imu.len() {
        if k % 37 == 36 && k + 1 < d.imu.len() {
            imu.push(d.imu[k + 1]);
            imu.push(d.imu[k]);
            k += 2;
            continue;
        }
        imu.push(d.imu[k]);
        if k % 50 == 49 {
            imu.push(d.imu[k]);
        }
        k += 1;
    }
    let mut wheel = Vec::new();
    for (i, w) in d.wheel.iter().enumerate() {
        wheel.push(*w);
        if i % 20 == 19 {
            wheel.push(*w);
        }
    }
    let mut b = Fusion::new(&FusionConfig::default()).unwrap();
    let mut outs = 0;
    // Deliver in list order (not sorted), visual pairs swapped, all 50 ms late.
    let mut vis = d.visual.clone();
    for pair in vis.chunks_mut(2) {
        pair.reverse();
    }
    let mut vi = 0;
    let mut wi = 0;
    for s in &imu {
        while wi < wheel.len() && wheel[wi].t_ns <= s.t_ns {
            let _ = b.push_wheel(&wheel[wi]);
            wi += 1;
        }
        while vi < vis.len() && vis[vi].t_ns + 100_000_000 <= s.t_ns {
            let _ = b.push_visual(&vis[vi]);
            vi += 1;
        }
        if let Ok(Some(o)) = b.push_imu(s) {
            assert_finite(&o);
            outs += 1;
        }
    }
    while vi < vis.len() {
        let _ = b.push_visual(&vis[vi]);
        vi += 1;
    }
    // Duplicate visual pose.
    let e = b.push_visual(&d.visual[d.visual.len() - 3]).unwrap_err();
    assert_eq!(e.reason, RejectReason::Duplicate);
    let (ha, hb) = (a.health(), b.health());
    println!(
        "robustness: in order imu {:?}\n  disordered imu {:?} wheel {:?}",
        ha.counts.imu, hb.counts.imu, hb.counts.wheel
    );
    assert!(hb.counts.imu.duplicates > 0);
    assert!(hb.counts.imu.reordered > 0);
    assert!(hb.counts.wheel.duplicates > 0);
    assert!(outs > 2000);
    // Late and reordered samples were put in their place: the final state matches the
    // in-order run up to the visual poses that arrived later than in the reference.
    let (_, xa) = a.nominal().unwrap();
    let (_, xb) = b.nominal().unwrap();
    let dp = (xa.p - xb.p).norm();
    println!("robustness: final position difference in-order vs disordered {dp:.2e} m");
    assert!(dp < 0.01, "{dp}");
}

#[test]
fn a_long_imu_gap_reinitializes_and_a_short_one_is_bridged() {
    let d = data(4);
    let mut f = Fusion::new(&FusionConfig::default()).unwrap();
    // 0.3 s gap at 6 s (bridged), 2.5 s gap at 8.5 s (re-initialization).
    let kept: Vec<ImuInput> = d
        .imu
        .iter()
        .filter(|s| !(ns(6.0)..ns(6.3)).contains(&s.t_ns) && !(ns(8.5)..ns(11.0)).contains(&s.t_ns))
        .copied()
        .collect();
    let data = Data {
        imu: kept,
        wheel: d.wheel.clone(),
        visual: d.visual.clone(),
    };
    feed(&mut f, &data, assert_finite);
    let h = f.health();
    println!("robustness: resets {} phase {:?}", h.resets, h.phase);
    assert_eq!(h.resets, 1);
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 24,
        failure_persistence: None,
        .. ProptestConfig::default()
    })]

    /// Arbitrary garbage mixed into a valid stream never produces NaN, never panics.
    #[test]
    fn garbage_never_produces_nan(
        ops in proptest::collection::vec((0u8..6, any::<u64>(), -1e9f64..1e9), 1..300),
        mode in 0u8..4,
    ) {
        let mode = [Mode::Vo, Mode::VoWheel, Mode::VoImu, Mode::Viwo][mode as usize];
        let cfg = FusionConfig { mode, ..FusionConfig::default() };
        let mut f = Fusion::new(&cfg).unwrap();
        let mut t = 1_000_000_000i64;
        let mut ticks = 0i64;
        for (k, (op, bits, x)) in ops.iter().enumerate() {
            // A valid stationary IMU sample every step, so the filter runs.
            t += 5_000_000;
            let good = ImuInput { t_ns: t, gyro_rad_s: [0.001, -0.002, 0.003], accel_m_s2: [0.0, 0.0, 9.80665] };
            if let Ok(Some(o)) = f.push_imu(&good) {
                prop_assert!(o.position_m.iter().all(|v| v.is_finite()));
                prop_assert!(o.pose_covariance.iter().all(|v| v.is_finite()));
            }
            let junk = f64::from_bits(*bits);
            match op {
                0 => { let _ = f.push_imu(&ImuInput { t_ns: t + (*x as i64), gyro_rad_s: [junk, *x, 0.0], accel_m_s2: [*x, junk, 9.8] }); }
                1 => { ticks += (*x as i64) % 1000; let _ = f.push_wheel(&WheelTicks { t_ns: t + (k as i64 % 3) * 1_000_000, left_ticks: ticks, right_ticks: ticks / 2 }); }
                2 => { let _ = f.push_visual(&VisualPose { t_ns: t - 20_000_000, pose: Isometry3::from_parts(Translation3::new(*x * 1e-6, junk, 0.0), UnitQuaternion::identity()), covariance: None, reset: false }); }
                3 => { let _ = f.push_visual(&VisualPose { t_ns: t + (*x as i64), pose: Isometry3::from_parts(Translation3::from(Vector3::new(*x * 1e-7, 0.0, 0.0)), UnitQuaternion::from_euler_angles(*x * 1e-9, 0.0, 0.0)), covariance: Some(Matrix6::identity() * (x.abs() * 1e-12 + 1e-9)), reset: bits % 2 == 0 }); }
                4 => { let _ = f.push_imu(&ImuInput { t_ns: t - 2_500_000, gyro_rad_s: [*x * 1e-9, 0.0, 0.0], accel_m_s2: [0.0, 0.0, 9.8] }); }
                _ => { let _ = f.push_wheel(&WheelTicks { t_ns: (*bits as i64), left_ticks: *bits as i64, right_ticks: -(*bits as i64 / 2) }); }
            }
        }
        let h = f.health();
        prop_assert!(h.accel_bias_m_s2.iter().all(|e| e.value.is_finite()));
        if let Some(o) = f.output() {
            prop_assert!(o.position_m.iter().all(|v| v.is_finite()));
        }
    }
}

/// A pose on an encoder sample, before the next IMU sample: `Fusion::extrapolated` at the
/// wheel's stamp holds the wheel's update, leaves the filter as it was, and is the output
/// the filter gives when the next IMU sample comes at that stamp with the same reading.
#[test]
fn an_encoder_sample_gets_a_pose_before_the_next_imu_sample() {
    let d = data(3);
    let mut cfg = FusionConfig::default();
    // A planar record at the IMU's time would be the only difference; see below.
    cfg.planar.enabled = false;
    let mut f = Fusion::new(&cfg).unwrap();
    // Everything up to 6 s, in stamp order; then the first encoder sample after it.
    let t_cut = d.imu[0].t_ns + 6_000_000_000;
    let w_next = d.wheel.iter().position(|w| w.t_ns > t_cut).unwrap();
    let t_w = d.wheel[w_next].t_ns;
    let cut = Data {
        imu: d.imu.iter().filter(|s| s.t_ns < t_w).copied().collect(),
        wheel: d.wheel[..w_next].to_vec(),
        visual: d
            .visual
            .iter()
            .filter(|v| v.t_ns + 50_000_000 < t_w)
            .copied()
            .collect(),
    };
    feed(&mut f, &cut, |_| {});
    let last_imu = *cut.imu.last().unwrap();
    assert!(last_imu.t_ns < t_w);
    let before = f.output().copied().unwrap();
    assert!(
        f.extrapolated(last_imu.t_ns).is_none(),
        "not after the newest IMU sample"
    );
    let no_wheel = f.extrapolated(t_w).unwrap();

    f.push_wheel(&d.wheel[w_next]).unwrap();
    let e = f.extrapolated(t_w).unwrap();
    assert_eq!(e.t_ns, t_w);
    assert_finite(&e);
    // The wheel's update is in it (the robot drives at 6 s).
    let dv = (e.linear_velocity_m_s - no_wheel.linear_velocity_m_s).norm();
    assert!(dv > 1e-6, "the encoder sample changed nothing: {dv}");
    // Beyond max_future_s: none.
    assert!(f.extrapolated(t_w + 600_000_000).is_none());

    // The next IMU sample at the wheel's stamp, with the reading held: the same pose.
    let o = f
        .push_imu(&ImuInput {
            t_ns: t_w,
            ..last_imu
        })
        .unwrap()
        .unwrap();
    assert_eq!(o.t_ns, t_w);
    let dp = (o.position_m - e.position_m).norm();
    let dq = o.orientation.angle_to(&e.orientation);
    let dvel = (o.linear_velocity_m_s - e.linear_velocity_m_s).norm();
    let dcov = (o.pose_covariance - e.pose_covariance).norm();
    assert!(
        dp < 1e-9 && dq < 1e-9 && dvel < 1e-9 && dcov < 1e-12,
        "extrapolated {e:?}\nfilter {o:?}"
    );
    assert!((o.position_m - before.position_m).norm() > 0.0);
}
