//! Conversions between the TF tree's transforms and the bus's `TransformMsg`.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use viwo_bus::{FixedName, TransformMsg};
use viwo_core::tf::TfTree;

/// The bus message for T_parent_child.
pub fn transform_msg(
    parent: &str,
    child: &str,
    iso: &Isometry3<f64>,
    t_ns: u64,
    is_static: bool,
) -> TransformMsg {
    let q = iso.rotation.quaternion();
    TransformMsg {
        t_ns,
        translation_m: iso.translation.vector.into(),
        rotation_xyzw: [q.i, q.j, q.k, q.w],
        parent: FixedName::new(parent),
        child: FixedName::new(child),
        is_static: u8::from(is_static),
        reserved: [0; 7],
    }
}

/// The pose of a bus message's position and orientation (x, y, z, w, ROS order).
pub fn pose_from_xyzw(translation: [f64; 3], [x, y, z, w]: [f64; 4]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(translation),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    )
}

/// T_parent_child of a bus message.
pub fn isometry(m: &TransformMsg) -> Isometry3<f64> {
    pose_from_xyzw(m.translation_m, m.rotation_xyzw)
}

/// Adds a bus transform to a tree (static or time-stamped).
pub fn apply(tree: &mut TfTree, m: &TransformMsg) -> Result<(), viwo_core::tf::TfError> {
    let iso = isometry(m);
    if m.is_static != 0 {
        tree.set_static(m.parent.as_str(), m.child.as_str(), iso)
    } else {
        tree.set_transform(m.parent.as_str(), m.child.as_str(), m.t_ns, iso)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn message_round_trip() {
        let iso = Isometry3::new(
            nalgebra::Vector3::new(0.1, -0.2, 0.3),
            nalgebra::Vector3::new(0.4, 0.1, -0.7),
        );
        let m = transform_msg("base_link", "imu_link", &iso, 42, false);
        let back = isometry(&m);
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-15);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-12);
        let mut tree = TfTree::new(Default::default());
        apply(&mut tree, &m).unwrap();
        let got = tree.lookup("base_link", "imu_link", 42).unwrap();
        assert!((got.translation.vector - iso.translation.vector).norm() < 1e-12);
    }
}
