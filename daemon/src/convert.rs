//! Conversions between the bus's messages and the filter's and the SLAM's types: one
//! definition each, used by the fusion and SLAM threads, the CLI's offline tools
//! (`viwo log`, `viwo replay --pipeline`, `viwo soak`) and the fuzz targets, so an
//! offline run converts exactly as the daemon does.

use nalgebra::{Isometry3, Matrix6};
use viwo_bus::{
    CameraInfo, DistortionModel, ImuSample, MAX_IMAGE_HEIGHT, MAX_IMAGE_WIDTH, Odometry,
    VisualPoseMsg, WheelSample,
};
use viwo_slam::{Distortion, FrameResult, Intrinsics, OdomGuess, SlamError, TrackingStatus};

/// The filter input for a bus IMU sample.
pub fn imu_input(s: &ImuSample) -> viwo_fusion::types::ImuInput {
    viwo_fusion::types::ImuInput {
        t_ns: s.t_host_ns as i64,
        gyro_rad_s: s.gyro_rad_s,
        accel_m_s2: s.accel_m_s2,
    }
}

/// The filter input for a bus wheel sample.
pub fn wheel_input(w: &WheelSample) -> viwo_fusion::types::WheelTicks {
    viwo_fusion::types::WheelTicks {
        t_ns: w.t_host_ns as i64,
        left_ticks: w.left_ticks,
        right_ticks: w.right_ticks,
    }
}

/// The filter input for a bus visual pose (all-zero covariance = configured σ), in the
/// filter's frame: the map pose moved by the message's `T_map_odom`⁻¹, so that a loop
/// closure moves map→odom and never the fused odometry (REP-105).
pub fn visual_input(v: &VisualPoseMsg) -> viwo_fusion::types::VisualPose {
    let iso = crate::tf::pose_from_xyzw;
    let pose = iso(v.position_m, v.orientation_xyzw);
    // A sender that leaves T_map_odom zeroed means the identity.
    let map_to_odom = if v.map_to_odom_xyzw.iter().all(|c| *c == 0.0) {
        Isometry3::identity()
    } else {
        iso(v.map_to_odom_position_m, v.map_to_odom_xyzw)
    };
    let covariance = if v.covariance.iter().all(|c| *c == 0.0) {
        None
    } else {
        Some(Matrix6::from_row_slice(&v.covariance))
    };
    viwo_fusion::types::VisualPose {
        t_ns: v.t_host_ns as i64,
        pose,
        covariance,
        reset: v.flags & 1 != 0,
    }
    .in_odom_frame(&map_to_odom)
}

/// The bus message for a filter output.
pub fn odometry_msg(o: &viwo_fusion::Output, seq: u64) -> Odometry {
    let q = o.orientation.quaternion();
    let flat = |m: &Matrix6<f64>| -> [f64; 36] { std::array::from_fn(|i| m[(i / 6, i % 6)]) };
    let mut flags = Odometry::INITIALIZED;
    if o.slipping {
        flags |= Odometry::SLIPPING;
    }
    if o.anchored {
        flags |= Odometry::ANCHORED;
    }
    if o.refusing_visual {
        flags |= Odometry::REFUSING_VISUAL;
    }
    if o.extrapolated_ns > 0 {
        flags |= Odometry::EXTRAPOLATED;
    }
    Odometry {
        seq,
        t_host_ns: o.t_ns.max(0) as u64,
        position_m: o.position_m.into(),
        orientation_xyzw: [q.i, q.j, q.k, q.w],
        linear_m_s: o.linear_velocity_m_s.into(),
        angular_rad_s: o.angular_velocity_rad_s.into(),
        pose_covariance: flat(&o.pose_covariance),
        twist_covariance: flat(&o.twist_covariance),
        flags,
        extrapolated_ns: u32::try_from(o.extrapolated_ns.max(0)).unwrap_or(u32::MAX),
    }
}

/// `T_odom_base` of a bus odometry message.
pub fn odom_pose(o: &Odometry) -> Isometry3<f64> {
    crate::tf::pose_from_xyzw(o.position_m, o.orientation_xyzw)
}

/// The SLAM's intrinsics from the camera's (its lens model included); an error names a
/// distortion model the SLAM does not handle.
pub fn intrinsics_of(c: &CameraInfo) -> Result<Intrinsics, SlamError> {
    let distortion = match DistortionModel::from_u32(c.distortion_model) {
        Some(DistortionModel::None) => Distortion::None,
        Some(DistortionModel::PlumbBob) => Distortion::PlumbBob(c.distortion),
        Some(DistortionModel::InverseBrownConrady) => Distortion::InverseBrownConrady(c.distortion),
        None => {
            return Err(SlamError::Camera(format!(
                "camera_info of {} has distortion model {} (coefficients {:?}), which the \
                 SLAM does not handle (plumb_bob or inverse_brown_conrady)",
                c.device.as_str(),
                c.distortion_model,
                c.distortion
            )));
        }
    };
    let k = Intrinsics {
        width: c.width,
        height: c.height,
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
        depth_scale_m: f64::from(c.depth_scale_m),
        distortion,
    };
    let fits = c.width as usize <= MAX_IMAGE_WIDTH && c.height as usize <= MAX_IMAGE_HEIGHT;
    let problem = if fits {
        k.problem()
    } else {
        Some(format!(
            "image size {}×{}: the bus carries frames up to {MAX_IMAGE_WIDTH}×{MAX_IMAGE_HEIGHT}",
            c.width, c.height
        ))
    };
    match problem {
        None => Ok(k),
        // a logged camera_info (sensor_msgs) has no device name
        Some(p) => Err(SlamError::Camera(match c.device.as_str() {
            "" => format!("camera_info: {p}"),
            d => format!("camera_info of {d}: {p}"),
        })),
    }
}

/// The bus message for a tracked frame (`None` unless the SLAM tracked it: lost frames
/// carry only the odometry's prediction, which must not go back into the filter).
pub fn visual_pose_msg(r: &FrameResult) -> Option<VisualPoseMsg> {
    if r.status != TrackingStatus::Tracking {
        return None;
    }
    let p = r.pose_map_camera?;
    let q = p.rotation.quaternion();
    let c: &Matrix6<f64> = &r.covariance;
    Some(VisualPoseMsg {
        t_host_ns: r.t_ns.max(0) as u64,
        position_m: p.translation.vector.into(),
        orientation_xyzw: [q.i, q.j, q.k, q.w],
        covariance: std::array::from_fn(|i| c[(i / 6, i % 6)]),
        flags: u32::from(r.jumped),
        reserved: 0,
        map_to_odom_position_m: r.map_to_odom.translation.vector.into(),
        map_to_odom_xyzw: {
            let m = r.map_to_odom.rotation.quaternion();
            [m.i, m.j, m.k, m.w]
        },
    })
}

/// The SLAM's guess from a bus odometry message: the pose, and whether it may gate the
/// camera ([`OdomGuess::from_filter`], the rule of the offline closed loop too: only an
/// initialized filter anchored to the map and sure of its pose).
pub fn odom_guess(o: &Odometry) -> OdomGuess {
    let cov = Matrix6::from_row_slice(&o.pose_covariance);
    let initialized = o.flags & Odometry::INITIALIZED != 0;
    let anchored = initialized && o.flags & Odometry::ANCHORED != 0;
    OdomGuess::from_filter(odom_pose(o), anchored, &cov)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64) -> Isometry3<f64> {
        Isometry3::translation(x, 0.0, 0.0)
    }

    #[test]
    fn only_an_anchored_confident_filter_gates_the_camera() {
        let mut o = Odometry {
            flags: Odometry::INITIALIZED | Odometry::ANCHORED,
            ..Default::default()
        };
        for k in [0, 7, 14, 35] {
            o.pose_covariance[k] = 0.01f64.powi(2);
        }
        assert!(odom_guess(&o).prior);
        // not anchored to the map (its start frame)
        o.flags = Odometry::INITIALIZED;
        assert!(!odom_guess(&o).prior);
        // anchored but unsure of its position (lost the camera for long)
        o.flags = Odometry::INITIALIZED | Odometry::ANCHORED;
        o.pose_covariance[0] = 0.5f64.powi(2);
        assert!(!odom_guess(&o).prior);
        o.pose_covariance[0] = 0.01f64.powi(2);
        // … or of its heading
        o.pose_covariance[35] = 10f64.to_radians().powi(2);
        assert!(!odom_guess(&o).prior);
    }

    #[test]
    fn only_tracked_frames_become_visual_poses() {
        let mut cov = Matrix6::zeros();
        cov[(0, 1)] = 2.0;
        cov[(5, 5)] = 3.0;
        let mut r = FrameResult {
            t_ns: 42,
            status: TrackingStatus::Tracking,
            pose_map_camera: Some(at(1.5)),
            pose_map_base: None,
            covariance: cov,
            map_to_odom: Isometry3::identity(),
            jumped: true,
            keyframe: None,
            links: Vec::new(),
            timings: Default::default(),
            inliers: 100,
        };
        let m = visual_pose_msg(&r).unwrap();
        assert_eq!(m.t_host_ns, 42);
        assert_eq!(m.position_m, [1.5, 0.0, 0.0]);
        assert_eq!(m.covariance[1], 2.0);
        assert_eq!(m.covariance[35], 3.0);
        assert_eq!(m.flags, 1);
        // The filter reads it back as it was.
        let v = visual_input(&m);
        assert!(v.reset);
        assert_eq!(v.covariance, Some(cov));
        r.status = TrackingStatus::Lost;
        assert!(visual_pose_msg(&r).is_none());
    }

    #[test]
    fn a_corrupt_camera_info_is_refused_with_its_reason() {
        let good = CameraInfo {
            width: 640,
            height: 480,
            fx: 615.0,
            fy: 615.0,
            cx: 319.5,
            cy: 239.5,
            depth_scale_m: 0.001,
            device: viwo_bus::FixedName::new("sim"),
            ..CameraInfo::default()
        };
        assert!(intrinsics_of(&good).is_ok());
        // The bus cannot carry this frame: refused before the SLAM sizes anything by it.
        let huge = CameraInfo {
            width: 1 << 31,
            height: 1 << 31,
            ..good
        };
        let e = intrinsics_of(&huge).unwrap_err().to_string();
        assert!(
            e.contains("sim") && e.contains("2147483648×2147483648"),
            "{e}"
        );
        let nan = CameraInfo {
            fx: f64::NAN,
            ..good
        };
        let e = intrinsics_of(&nan).unwrap_err().to_string();
        assert!(e.contains("focal"), "{e}");
    }
}
