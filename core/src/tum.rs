//! TUM trajectory lines (`timestamp tx ty tz qx qy qz qw`): the one format every
//! trajectory viwo writes is in (datasets, SLAM outputs), so that evo and the TUM tools
//! read them. Stamps are integer ns written as decimal seconds with nine digits (exact);
//! the pose with nine decimals (1 nm, 1e-9 of a quaternion component).

use nalgebra::Isometry3;

/// Decimal seconds of a ns stamp, nine digits (`1403715529112143517` →
/// `1403715529.112143517`; negative stamps keep their sign).
pub fn stamp_s(ns: i64) -> String {
    let sign = if ns < 0 { "-" } else { "" };
    let a = ns.unsigned_abs();
    format!("{sign}{}.{:09}", a / 1_000_000_000, a % 1_000_000_000)
}

/// One TUM line for `pose` at `ns`, with its newline.
pub fn line(ns: i64, pose: &Isometry3<f64>) -> String {
    let v = pose.translation.vector;
    let q = pose.rotation.quaternion();
    format!(
        "{} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}\n",
        stamp_s(ns),
        v.x,
        v.y,
        v.z,
        q.i,
        q.j,
        q.k,
        q.w
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn stamps_are_exact_and_poses_have_nine_decimals() {
        assert_eq!(stamp_s(1_403_715_529_112_143_517), "1403715529.112143517");
        assert_eq!(stamp_s(5), "0.000000005");
        assert_eq!(stamp_s(-1_500_000_000), "-1.500000000");
        let p = Isometry3::from_parts(
            Translation3::new(1.0, -2.5, 1e-10),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        assert_eq!(
            line(2_000_000_001, &p),
            "2.000000001 1.000000000 -2.500000000 0.000000000 0.000000000 0.000000000 0.707106781 0.707106781\n"
        );
    }
}
