//! `viwo latency [--duration S] [--json]`: the pipeline's latency, stage by stage, in
//! `viwod --sim`, measured from another process on the one host clock
//! (CLOCK_MONOTONIC).
//!
//! The simulator stamps each IMU and encoder sample's truth (`sim/truth`) with the host
//! time its frame's last byte left the device (`t_wire_ns`). This subscribes to the
//! truth, the samples, the fused poses, the camera frames and the visual poses, one
//! thread per topic sleeping on its events, and takes each message's receive time as
//! it arrives. Matched afterwards:
//!
//! * an IMU sample by the device's raw time to its truth, and the fused pose of that
//!   sample by stamp (the filter stamps each output with the IMU sample's time): wire →
//!   sample received, sample → pose received, wire → pose received;
//! * an encoder sample likewise to its truth, and to the first pose received after it
//!   whose stamp is not older (the first that can hold it);
//! * a camera frame by stamp to its visual pose, and that to the first pose received
//!   after it (the filter's corrected pose): image stamp → frame received, frame →
//!   visual pose, visual pose → corrected pose, frame → corrected pose and image stamp →
//!   corrected pose.

use std::collections::HashMap;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Barrier};

use anyhow::{Context, Result, bail};
use viwo_bus::{
    Bus, DeviceKind, ImuSample, Message, Odometry, RgbdFrame, SimTruth, VisualPoseMsg, WheelSample,
};
use viwo_core::time::{Clock, MonotonicClock};

use crate::bus_tools::{Listened, listen};
use crate::delay::Delays;

/// `viwo latency`.
#[derive(Debug, clap::Args)]
pub struct LatencyArgs {
    /// Measure this long, s.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    duration: f64,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

/// What the subscribers received: keys and receive times (ns, CLOCK_MONOTONIC).
#[derive(Debug, Default, Clone)]
pub struct Recorded {
    /// `(device, device_time_raw, t_wire_ns)` of every sent sample.
    pub truth: Vec<(u8, u32, u64)>,
    /// `(device_time_raw, stamp, received)`.
    pub imu: Vec<(u32, u64, u64)>,
    /// `(device_time_raw_us, stamp, received)`.
    pub wheel: Vec<(u32, u64, u64)>,
    /// `(stamp, received, newest IMU sample in it)` of the fused poses, in arrival order
    /// (the last is the stamp less `Odometry::extrapolated_ns`).
    pub odom: Vec<(u64, u64, u64)>,
    /// `(stamp, received)` of the camera frames.
    pub camera: Vec<(u64, u64)>,
    /// `(stamp, received)` of the visual poses.
    pub visual: Vec<(u64, u64)>,
}

/// One stage's latencies, ns.
#[derive(Debug, Clone)]
pub struct Stage {
    /// What is measured, from → to.
    pub name: &'static str,
    /// Every matched sample's latency, ns.
    pub ns: Vec<i64>,
}

/// How many messages were matched.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Matched {
    pub imu: usize,
    pub imu_with_truth: usize,
    pub imu_with_pose: usize,
    /// IMU samples whose own pose was not published as it was (a pose extrapolated on an
    /// encoder sample was newer): matched to the first pose that holds them.
    pub imu_superseded: usize,
    pub wheel: usize,
    pub wheel_with_truth: usize,
    pub wheel_with_pose: usize,
    pub poses: usize,
    pub frames: usize,
    pub frames_with_visual_pose: usize,
}

/// Matches what was received into stages.
pub fn analyse(r: &Recorded) -> (Vec<Stage>, Matched) {
    let wire: HashMap<(u8, u32), u64> = r
        .truth
        .iter()
        .filter(|t| t.2 > 0)
        .map(|&(d, raw, w)| ((d, raw), w))
        .collect();
    // The first pose received with each stamp: `at_stamp` of all, `pose_of` of those at
    // an IMU sample (not extrapolated past it).
    let mut pose_of: HashMap<u64, u64> = HashMap::with_capacity(r.odom.len());
    let mut at_stamp: HashMap<u64, u64> = HashMap::with_capacity(r.odom.len());
    for &(stamp, recv, imu) in &r.odom {
        at_stamp.entry(stamp).or_insert(recv);
        if imu == stamp {
            pose_of.entry(stamp).or_insert(recv);
        }
    }
    let d = |a: u64, b: u64| b as i64 - a as i64;
    let mut m = Matched {
        imu: r.imu.len(),
        wheel: r.wheel.len(),
        poses: r.odom.len(),
        frames: r.camera.len(),
        ..Matched::default()
    };
    // Per sample `(raw, stamp, received)` of `device`: wire → received, received → its
    // pose, wire → its pose, with `pose` finding the pose; the counts matched.
    let chain = |samples: &[(u32, u64, u64)],
                 device: DeviceKind,
                 pose: &dyn Fn(u64, u64) -> Option<u64>| {
        let (mut bus, mut to_pose, mut e2e) = (Vec::new(), Vec::new(), Vec::new());
        for &(raw, stamp, recv) in samples {
            let w = wire.get(&(device as u8, raw)).copied();
            if let Some(w) = w {
                bus.push(d(w, recv));
            }
            if let Some(p) = pose(recv, stamp) {
                to_pose.push(d(recv, p));
                if let Some(w) = w {
                    e2e.push(d(w, p));
                }
            }
        }
        (bus, to_pose, e2e)
    };
    // The first pose received at or after `after` for which `holds` is true.
    let first_pose = |after: u64, holds: &dyn Fn(&(u64, u64, u64)) -> bool| -> Option<u64> {
        let i = r.odom.partition_point(|&(_, rv, _)| rv < after);
        r.odom[i..]
            .iter()
            .take(400)
            .find(|p| holds(p))
            .map(|&(_, rv, _)| rv)
    };
    // An IMU sample's own pose, by stamp; for one not published as it was (an
    // extrapolated pose was newer), the first pose after it whose newest IMU sample is
    // not older.
    let superseded = std::cell::Cell::new(0);
    let (imu_bus, imu_pose, imu_e2e) = chain(&r.imu, DeviceKind::Imu, &|recv, stamp| {
        pose_of.get(&stamp).copied().or_else(|| {
            let p = first_pose(recv, &|&(_, _, imu)| imu >= stamp);
            superseded.set(superseded.get() + usize::from(p.is_some()));
            p
        })
    });
    m.imu_superseded = superseded.get();
    // An encoder sample's: the pose extrapolated to its stamp (matched by stamp, as an
    // IMU sample's: this process's subscriber threads may take the sample after the
    // pose), else the first pose received at or after it whose stamp is not older.
    let wheel_pose = |after: u64, stamp: u64| {
        at_stamp
            .get(&stamp)
            .copied()
            .or_else(|| first_pose(after, &|&(s, _, _)| s >= stamp))
    };
    let (wh_bus, wh_pose, wh_e2e) = chain(&r.wheel, DeviceKind::Wheel, &wheel_pose);
    m.imu_with_truth = imu_bus.len();
    m.imu_with_pose = imu_pose.len();
    m.wheel_with_truth = wh_bus.len();
    m.wheel_with_pose = wh_pose.len();
    let vp_of: HashMap<u64, u64> = r.visual.iter().map(|&(s, rv)| (s, rv)).collect();
    let (mut cam_bus, mut cam_vp, mut vp_fix, mut cam_fix, mut cam_e2e) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for &(stamp, recv) in &r.camera {
        cam_bus.push(d(stamp, recv));
        if let Some(&v) = vp_of.get(&stamp) {
            m.frames_with_visual_pose += 1;
            cam_vp.push(d(recv, v));
            let i = r.odom.partition_point(|&(_, rv, _)| rv <= v);
            if let Some(&(_, p, _)) = r.odom.get(i) {
                vp_fix.push(d(v, p));
                cam_fix.push(d(recv, p));
                cam_e2e.push(d(stamp, p));
            }
        }
    }
    let stages = vec![
        Stage {
            name: "imu: wire → sample received",
            ns: imu_bus,
        },
        Stage {
            name: "imu: sample → its fused pose received",
            ns: imu_pose,
        },
        Stage {
            name: "imu: wire → fused pose received",
            ns: imu_e2e,
        },
        Stage {
            name: "wheel: wire → sample received",
            ns: wh_bus,
        },
        Stage {
            name: "wheel: sample → next fused pose received",
            ns: wh_pose,
        },
        Stage {
            name: "wheel: wire → fused pose received",
            ns: wh_e2e,
        },
        Stage {
            name: "camera: image stamp → frame received",
            ns: cam_bus,
        },
        Stage {
            name: "camera: frame → visual pose received",
            ns: cam_vp,
        },
        Stage {
            name: "camera: visual pose → corrected pose received",
            ns: vp_fix,
        },
        Stage {
            name: "camera: frame → corrected pose received",
            ns: cam_fix,
        },
        Stage {
            name: "camera: image stamp → corrected pose received",
            ns: cam_e2e,
        },
    ];
    (stages, m)
}

/// What every subscriber thread of a run shares: the namespace, how long, the stop flag,
/// and the barrier they all start at.
#[derive(Clone)]
struct Run {
    ns: String,
    duration: f64,
    stop: Arc<AtomicBool>,
    ready: Arc<Barrier>,
}

/// Collects `(key, receive time)` of every `T` for `duration` s on its own thread.
fn collect<T: Message, K: Send + 'static>(
    run: &Run,
    key: fn(&T) -> K,
) -> std::thread::JoinHandle<Result<Vec<(K, u64)>>> {
    let Run {
        ns,
        duration,
        stop,
        ready,
    } = run.clone();
    std::thread::spawn(move || {
        let opened = (|| -> Result<_> {
            let name = format!("viwo-latency-{}-{}", std::process::id(), T::TOPIC.name);
            let name = name.replace('/', "-");
            let bus = Bus::open(&name, &ns)
                .with_context(|| format!("opening the bus in namespace '{ns}'"))?;
            let sub = bus.subscriber::<T>()?;
            Ok((bus, sub))
        })();
        // Every thread starts at once, also when one failed to subscribe.
        ready.wait();
        let (_bus, sub) = opened?;
        let clock = MonotonicClock::new();
        let mut out = Vec::new();
        listen(&sub, &clock, Some(duration), &stop, |l| {
            if let Listened::Batch(sub) = l {
                while let Some(m) = sub.recv_sample()? {
                    // the receive time of this message, not of the batch
                    let t = clock.now_ns();
                    out.push((key(&m), t));
                }
            }
            Ok(())
        })?;
        Ok(out)
    })
}

fn join<K>(h: std::thread::JoinHandle<Result<Vec<(K, u64)>>>, what: &str) -> Result<Vec<(K, u64)>> {
    h.join()
        .map_err(|_| anyhow::anyhow!("the {what} subscriber panicked"))?
}

fn us(ns: i64) -> f64 {
    ns as f64 * 1e-3
}

/// `viwo latency`.
pub fn run(ns: &str, args: &LatencyArgs, stop: Arc<AtomicBool>) -> Result<()> {
    if !(args.duration.is_finite() && args.duration > 0.0) {
        bail!("--duration must be a positive number of seconds");
    }
    let ready = Arc::new(Barrier::new(6));
    let dur = args.duration;
    let run = Run {
        ns: ns.to_string(),
        duration: dur,
        stop: stop.clone(),
        ready,
    };
    let truth = collect::<SimTruth, _>(&run, |t| (t.device, t.device_time_raw, t.t_wire_ns));
    let imu = collect::<ImuSample, _>(&run, |m| (m.device_time_raw, m.t_host_ns));
    let wheel = collect::<WheelSample, _>(&run, |m| (m.device_time_raw_us, m.t_host_ns));
    let odom = collect::<Odometry, _>(&run, |m| {
        (
            m.t_host_ns,
            m.t_host_ns.saturating_sub(u64::from(m.extrapolated_ns)),
        )
    });
    let camera = collect::<RgbdFrame, _>(&run, |m| m.t_host_ns);
    let visual = collect::<VisualPoseMsg, _>(&run, |m| m.t_host_ns);
    let rec = Recorded {
        truth: join(truth, "sim/truth")?
            .into_iter()
            .map(|(k, _)| k)
            .collect(),
        imu: join(imu, "imu")?
            .into_iter()
            .map(|((raw, s), t)| (raw, s, t))
            .collect(),
        wheel: join(wheel, "wheel")?
            .into_iter()
            .map(|((raw, s), t)| (raw, s, t))
            .collect(),
        odom: join(odom, "odom_combined")?
            .into_iter()
            .map(|((s, imu), t)| (s, t, imu))
            .collect(),
        camera: join(camera, "camera")?,
        visual: join(visual, "visual_pose")?,
    };
    let interrupted = stop.load(Ordering::Relaxed);
    let (stages, m) = analyse(&rec);
    let mut out = std::io::stdout().lock();
    if args.json {
        let st: Vec<_> = stages
            .iter()
            .map(|s| {
                let [p50, p90, p99, max] = Delays::from_ns(s.ns.clone()).percentiles();
                serde_json::json!({
                    "stage": s.name, "n": s.ns.len(),
                    "p50_us": us(p50), "p90_us": us(p90), "p99_us": us(p99), "max_us": us(max),
                })
            })
            .collect();
        let v = serde_json::json!({
            "seconds": dur,
            "interrupted": interrupted,
            "matched": {
                "imu": m.imu, "imu_with_truth": m.imu_with_truth, "imu_with_pose": m.imu_with_pose,
                "imu_superseded": m.imu_superseded,
                "wheel": m.wheel, "wheel_with_truth": m.wheel_with_truth,
                "wheel_with_pose": m.wheel_with_pose, "poses": m.poses,
                "frames": m.frames, "frames_with_visual_pose": m.frames_with_visual_pose,
            },
            "stages": st,
        });
        writeln!(out, "{v}")?;
    } else {
        writeln!(
            out,
            "{dur:.0} s: {} IMU samples ({} with truth, {} with their pose, {} of them in the \
             next one), {} wheel samples ({} with truth), {} poses, {} camera frames ({} with \
             a visual pose)",
            m.imu,
            m.imu_with_truth,
            m.imu_with_pose,
            m.imu_superseded,
            m.wheel,
            m.wheel_with_truth,
            m.poses,
            m.frames,
            m.frames_with_visual_pose
        )?;
        writeln!(out, "| stage | n | p50 µs | p90 µs | p99 µs | max µs |")?;
        writeln!(out, "|---|---|---|---|---|---|")?;
        for s in &stages {
            let [p50, p90, p99, max] = Delays::from_ns(s.ns.clone()).percentiles();
            writeln!(
                out,
                "| {} | {} | {:.0} | {:.0} | {:.0} | {:.0} |",
                s.name,
                s.ns.len(),
                us(p50),
                us(p90),
                us(p99),
                us(max)
            )?;
        }
    }
    if m.imu_with_truth == 0 {
        bail!(
            "no IMU sample matched the simulator's truth: is `viwod --sim` running in \
             namespace '{ns}'? (the truth comes from the simulator only)"
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn samples_are_matched_to_their_wire_time_and_pose() {
        let imu = DeviceKind::Imu as u8;
        let wh = DeviceKind::Wheel as u8;
        let r = Recorded {
            // sample 7 was never sent (wire 0): no wire stage for it
            truth: vec![
                (imu, 5, 1_000),
                (imu, 6, 6_000),
                (imu, 7, 0),
                (wh, 9, 2_000),
            ],
            imu: vec![
                (5, 100, 1_300),
                (6, 105, 6_200),
                (7, 110, 9_000),
                (8, 115, 10_000),
                (9, 120, 12_000),
            ],
            wheel: vec![(9, 103, 2_500), (10, 117, 10_500)],
            // the wheel sample stamped 103 is in the first pose received after it with a
            // stamp ≥ 103 (105's); the one stamped 117 has its extrapolated pose (from
            // the IMU sample 110), which is newer than the IMU sample 115: that one's
            // pose is published as the extrapolation to 118 (from 115), not the one at
            // 117 received after it
            odom: vec![
                (100, 1_700, 100),
                (105, 6_900, 105),
                (110, 9_100, 110),
                (117, 10_600, 110),
                (118, 11_000, 115),
                (120, 12_300, 120),
            ],
            camera: vec![(50, 3_000), (60, 8_000)],
            visual: vec![(50, 5_000)],
        };
        let (st, m) = analyse(&r);
        let get = |n: &str| st.iter().find(|s| s.name == n).unwrap().ns.clone();
        assert_eq!(get("imu: wire → sample received"), [300, 200]);
        assert_eq!(
            get("imu: sample → its fused pose received"),
            [400, 700, 100, 1_000, 300]
        );
        assert_eq!(get("imu: wire → fused pose received"), [700, 900]);
        assert_eq!(get("wheel: wire → sample received"), [500]);
        assert_eq!(
            get("wheel: sample → next fused pose received"),
            [4_400, 100]
        );
        assert_eq!(get("wheel: wire → fused pose received"), [4_900]);
        assert_eq!(get("camera: image stamp → frame received"), [2_950, 7_940]);
        assert_eq!(get("camera: frame → visual pose received"), [2_000]);
        assert_eq!(
            get("camera: visual pose → corrected pose received"),
            [1_900]
        );
        assert_eq!(get("camera: frame → corrected pose received"), [3_900]);
        assert_eq!(
            get("camera: image stamp → corrected pose received"),
            [6_850]
        );
        assert_eq!(m.imu_with_truth, 2);
        assert_eq!(m.imu_with_pose, 5);
        assert_eq!(m.imu_superseded, 1);
        assert_eq!(m.frames_with_visual_pose, 1);
    }
}
