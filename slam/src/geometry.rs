//! Small SE(3) helpers on nalgebra: exponential/logarithm, the 3-point rigid alignment
//! used by RANSAC, pose interpolation, and the level floor of a ground robot.

use nalgebra::{
    Isometry3, Matrix3, Rotation3, SMatrix, Translation3, UnitQuaternion, Vector3, Vector6,
};

/// The skew-symmetric matrix of `v` (`skew(v)·w = v × w`).
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// `exp` of a twist `[ρ, φ]` as the isometry (rotation `Exp(φ)`, translation `ρ`).
///
/// The pose graph and the tracker use the decoupled parametrisation (translation and
/// rotation perturbed separately), which is what their Jacobians are written for.
pub fn exp_decoupled(xi: &Vector6<f64>) -> Isometry3<f64> {
    let rho = Vector3::new(xi[0], xi[1], xi[2]);
    let phi = Vector3::new(xi[3], xi[4], xi[5]);
    Isometry3::from_parts(
        Translation3::from(rho),
        UnitQuaternion::from_scaled_axis(phi),
    )
}

/// Inverse of [`exp_decoupled`]: `[translation, Log(rotation)]`.
pub fn log_decoupled(t: &Isometry3<f64>) -> Vector6<f64> {
    let r = t.rotation.scaled_axis();
    let p = t.translation.vector;
    Vector6::new(p.x, p.y, p.z, r.x, r.y, r.z)
}

/// Rotation angle of an isometry, rad.
pub fn angle(t: &Isometry3<f64>) -> f64 {
    t.rotation.angle()
}

/// Rigid transform `T` minimising `Σ |T·a_i − b_i|²` (Horn/Umeyama without scale); `None`
/// for degenerate (collinear) sets.
pub fn rigid_align(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Option<Isometry3<f64>> {
    let n = a.len();
    if n < 3 || b.len() != n {
        return None;
    }
    let inv = 1.0 / n as f64;
    let ca = a.iter().sum::<Vector3<f64>>() * inv;
    let cb = b.iter().sum::<Vector3<f64>>() * inv;
    let mut h = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        h += (q - cb) * (p - ca).transpose();
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // Collinear or coincident points: the second singular value vanishes.
    if svd.singular_values[1] < 1e-9 * svd.singular_values[0].max(1e-12) {
        return None;
    }
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * v_t;
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = cb - rot * ca;
    Some(Isometry3::from_parts(Translation3::from(t), rot))
}

/// Interpolates between two poses (`s` ∈ [0, 1], extrapolates outside).
pub fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let ta = a.translation.vector;
    let tb = b.translation.vector;
    let d = a.rotation.inverse() * b.rotation;
    let q = a.rotation * UnitQuaternion::from_scaled_axis(d.scaled_axis() * s);
    Isometry3::from_parts(Translation3::from(ta + (tb - ta) * s), q)
}

/// Yaw of a rotation (z-up frames), rad.
pub fn yaw(q: &UnitQuaternion<f64>) -> f64 {
    let r = q.to_rotation_matrix();
    r[(1, 0)].atan2(r[(0, 0)])
}

/// The level floor a ground robot drives on (RTAB-Map's `Reg/Force3DoF`): in the floor
/// frame, `T_floor_base` keeps x, y and yaw, at height 0 and level. The floor frame is the
/// base at the map's first keyframe: a wheeled base's up axis is the floor's normal, so
/// the floor does not inherit the tilt the filter's gravity estimate had at that moment.
/// The camera poses it constrains are `T_map_camera = T_map_floor · T_floor_base ·
/// T_base_camera`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Floor {
    /// `T_base_camera`, the camera mount.
    pub t_base_cam: Isometry3<f64>,
    /// `T_map_floor`.
    pub t_map_floor: Isometry3<f64>,
}

impl Floor {
    /// The floor under the base of `T_map_camera` `pose`.
    pub fn under(pose: &Isometry3<f64>, t_base_cam: Isometry3<f64>) -> Floor {
        Floor {
            t_base_cam,
            t_map_floor: pose * t_base_cam.inverse(),
        }
    }

    /// The `T_map_base` on the floor nearest `T_map_camera` `pose` (its x, y and yaw on
    /// the floor).
    pub fn base(&self, pose: &Isometry3<f64>) -> Isometry3<f64> {
        let b = self.t_map_floor.inverse() * pose * self.t_base_cam.inverse();
        let on = Isometry3::from_parts(
            Translation3::new(b.translation.vector.x, b.translation.vector.y, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw(&b.rotation)),
        );
        self.t_map_floor * on
    }

    /// `T_map_camera` `pose` put on the floor: [`Floor::base`] through the mount.
    pub fn level(&self, pose: &Isometry3<f64>) -> Isometry3<f64> {
        self.base(pose) * self.t_base_cam
    }

    /// The relative camera pose `T_cam_i_cam_j` of two bases on the floor nearest `t`:
    /// their relative base pose keeps its x, y and yaw, no height change and no tilt.
    pub fn relative(&self, t: &Isometry3<f64>) -> Isometry3<f64> {
        let m = self.t_base_cam;
        let b = m * t * m.inverse();
        let flat = Floor::step(&Vector3::new(
            b.translation.vector.x,
            b.translation.vector.y,
            yaw(&b.rotation),
        ));
        m.inverse() * flat * m
    }

    /// A planar step `(dx, dy, dyaw)` of the base in its own frame (right perturbation of
    /// `T_map_base`): stays on the floor.
    pub fn step(d: &Vector3<f64>) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(d.x, d.y, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), d.z),
        )
    }

    /// d(left perturbation `[ρ, φ]` of `T_camera_map`) / d(planar step of `T_map_base`):
    /// `T_cam_map' = A·(P·step(ε))⁻¹ = exp(−Ad_A·ε₆)·A·P⁻¹` with `A = T_camera_base`,
    /// `ε₆ = (εx, εy, 0, 0, 0, εyaw)`; constant, since the mount is.
    pub fn jacobian(&self) -> SMatrix<f64, 6, 3> {
        let a = self.t_base_cam.inverse();
        let r = a.rotation.to_rotation_matrix().into_inner();
        let t = a.translation.vector;
        let mut b = SMatrix::<f64, 6, 3>::zeros();
        b.fixed_view_mut::<3, 1>(0, 0).copy_from(&(-r.column(0)));
        b.fixed_view_mut::<3, 1>(0, 1).copy_from(&(-r.column(1)));
        b.fixed_view_mut::<3, 1>(0, 2)
            .copy_from(&(-skew(&t) * r.column(2)));
        b.fixed_view_mut::<3, 1>(3, 2).copy_from(&(-r.column(2)));
        b
    }

    /// `[height, tilt x, tilt y]` of the base of `T_map_camera` `pose` on the floor: its
    /// height above it, m, and the x and y components of its up axis in the floor frame
    /// (≈ pitch and −roll, rad). Zero on the floor.
    pub fn error(&self, pose: &Isometry3<f64>) -> Vector3<f64> {
        let b = self.t_map_floor.inverse() * pose * self.t_base_cam.inverse();
        let up = b.rotation * Vector3::z();
        Vector3::new(b.translation.vector.z, up.x, up.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mount() -> Isometry3<f64> {
        // A camera 0.2 m ahead, 0.3 m up, looking along the base's x, pitched 5° down.
        Isometry3::from_parts(
            Translation3::new(0.2, 0.05, 0.3),
            UnitQuaternion::from_euler_angles(
                -std::f64::consts::FRAC_PI_2 - 0.087,
                0.0,
                -std::f64::consts::FRAC_PI_2,
            ),
        )
    }

    #[test]
    fn floor_jacobian_matches_a_planar_step() {
        // A floor 0.1 m up and tilted 2° in the map.
        let t_map_floor = Isometry3::from_parts(
            Translation3::new(0.3, 0.0, 0.1),
            UnitQuaternion::from_euler_angles(0.035, 0.0, 0.4),
        );
        let f = Floor {
            t_base_cam: mount(),
            t_map_floor,
        };
        let p = t_map_floor * Floor::step(&Vector3::new(1.0, -2.0, 0.7));
        let a = f.t_base_cam.inverse();
        let t_cw = a * p.inverse();
        let b = f.jacobian();
        for k in 0..3 {
            let mut e = Vector3::zeros();
            e[k] = 1e-6;
            let moved = a * (p * Floor::step(&e)).inverse();
            let d = log_decoupled(&(moved * t_cw.inverse()));
            let pred = b * e;
            assert!((d - pred).norm() < 1e-11, "column {k}: {d} vs {pred}");
        }
        let on = p * f.t_base_cam;
        assert!(f.error(&on).norm() < 1e-12);
        let up = t_map_floor.rotation * Vector3::z() * 0.05;
        let lifted = Isometry3::from_parts(Translation3::from(up), UnitQuaternion::identity()) * on;
        assert!((f.error(&lifted).x - 0.05).abs() < 1e-12);
        assert!((f.level(&lifted).translation.vector - on.translation.vector).norm() < 1e-12);
        assert!(Floor::under(&on, mount()).error(&on).norm() < 1e-12);
        let tilted = on * Isometry3::rotation(Vector3::new(0.01, 0.0, 0.0));
        assert!(f.error(&tilted).norm() > 0.005);
        assert!(f.error(&f.level(&tilted)).norm() < 1e-12);
        // Two poses on the floor: their relative pose is kept; lifted, it is flattened.
        let q = t_map_floor * Floor::step(&Vector3::new(-0.5, 0.3, -1.1)) * f.t_base_cam;
        let rel = on.inverse() * q;
        let back = f.relative(&rel);
        assert!((back.translation.vector - rel.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&rel.rotation) < 1e-12);
        let flat = f.relative(&(lifted.inverse() * q));
        assert!((flat.translation.vector - rel.translation.vector).norm() < 1e-9);
    }

    #[test]
    fn rigid_align_recovers_a_transform() {
        let t = Isometry3::from_parts(
            Translation3::new(0.3, -1.0, 2.0),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7),
        );
        let a = vec![
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(1.0, 0.0, 2.0),
            Vector3::new(0.0, 1.0, 3.0),
            Vector3::new(-1.0, 0.5, 1.5),
        ];
        let b: Vec<_> = a
            .iter()
            .map(|p| t * nalgebra::Point3::from(*p))
            .map(|p| p.coords)
            .collect();
        let e = rigid_align(&a, &b).unwrap();
        assert!((e.translation.vector - t.translation.vector).norm() < 1e-9);
        assert!(e.rotation.angle_to(&t.rotation) < 1e-9);
        let x = log_decoupled(&t);
        let back = exp_decoupled(&x);
        assert!((back.translation.vector - t.translation.vector).norm() < 1e-12);
        assert!(rigid_align(&a[..2], &b[..2]).is_none());
    }
}
