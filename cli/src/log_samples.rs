//! What `viwo log compress`, `viwo replay` and `viwo replay --pipeline` read from a log:
//! its bus samples, decoded, and its camera topics.

use anyhow::{Result, bail};
use viwo_bus::{ImuSample, MAX_IMAGE_HEIGHT, MAX_IMAGE_WIDTH, WheelSample};
use viwo_record::reader::LogFile;
use viwo_record::ros;

/// The native samples of a log, in log order.
#[derive(Debug, Default)]
pub struct Samples {
    /// IMU samples.
    pub imu: Vec<(u64, ImuSample)>,
    /// Wheel samples.
    pub wheel: Vec<(u64, WheelSample)>,
    /// The live filter's output (`/odom_combined`): (stamp ns, position, quaternion xyzw).
    pub odom: Vec<(u64, [f64; 3], [f64; 4])>,
    /// The live SLAM's camera poses (`/viwo/visual_pose`): (stamp ns, position, xyzw).
    pub visual: Vec<(u64, [f64; 3], [f64; 4])>,
    /// The simulator's truth of the IMU samples (`/viwo/sim_truth`): `T_world_base`.
    pub truth: Vec<(i64, nalgebra::Isometry3<f64>)>,
    /// The camera topics.
    pub camera: crate::replay_slam::CameraScan,
}

/// Reads the `/viwo/*` channels (every field of the bus samples) and `/odom_combined`.
pub fn read_samples(log: &LogFile) -> Result<Samples> {
    let path = log.path();
    let mut s = Samples::default();
    let mut bad = 0u64;
    let (mut first_ns, mut last_ns) = (u64::MAX, 0u64);
    let (n, clean) = log.for_each(|m| {
        first_ns = first_ns.min(m.log_time_ns);
        last_ns = last_ns.max(m.log_time_ns);
        match m.topic {
            "/viwo/imu" => match ros::decode_viwo_imu(m.data) {
                Ok(v) => s.imu.push((m.log_time_ns, v)),
                Err(_) => bad += 1,
            },
            "/viwo/wheel" => match ros::decode_viwo_wheel(m.data) {
                Ok(v) => s.wheel.push((m.log_time_ns, v)),
                Err(_) => bad += 1,
            },
            "/odom_combined" => match ros::decode_odometry_pose(m.data) {
                Ok(v) => s.odom.push(v),
                Err(_) => bad += 1,
            },
            "/viwo/visual_pose" => match ros::decode_visual_pose(m.data) {
                Ok(v) => s.visual.push(v),
                Err(_) => bad += 1,
            },
            "/viwo/sim_truth" => match ros::decode_truth(m.data) {
                Ok(t) if t.device == viwo_bus::DeviceKind::Imu as u8 => {
                    let pose = crate::replay_slam::truth_pose(&t);
                    s.truth.push((t.t_true_ns as i64, pose));
                }
                Ok(_) => {}
                Err(_) => bad += 1,
            },
            topic => s.camera.note(topic, m.data),
        }
    })?;
    if n == 0 && !clean {
        bail!(
            "{}: not an MCAP log, or damaged from its first record",
            path.display()
        );
    }
    if !clean {
        eprintln!(
            "{}: cut short (a crash or a full disk?): using the {n} messages of its first \
             {:.3} s (`viwo log recover` makes the file complete)",
            path.display(),
            last_ns.saturating_sub(first_ns) as f64 * 1e-9
        );
    }
    bad += s.camera.bad;
    if bad > 0 {
        eprintln!(
            "{}: {bad} messages could not be decoded and were skipped",
            path.display()
        );
    }
    Ok(s)
}

/// Width and height of the logged frames: camera_info's, if they fit a bus frame.
pub fn frame_size(cam: &crate::replay_slam::CameraScan) -> Option<(u32, u32)> {
    let c = cam.info.as_ref()?;
    let fits = c.width > 0
        && c.height > 0
        && c.width as usize <= MAX_IMAGE_WIDTH
        && c.height as usize <= MAX_IMAGE_HEIGHT;
    fits.then_some((c.width, c.height))
}
