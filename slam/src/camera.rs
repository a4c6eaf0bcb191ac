//! Pinhole intrinsics of the depth-aligned colour image, with its lens distortion.
//!
//! Geometry in the SLAM is pinhole: keypoints are detected in the image as the camera
//! delivers it and then *undistorted* ([`Intrinsics::undistort`]) into ideal pinhole
//! pixels, where projection, back-projection with depth and PnP work. Depth is looked up
//! at the pixel where the keypoint was found (registered depth shares the colour image's
//! raw pixel grid), and back-projected through the undistorted pixel.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Lens distortion of the colour image (ROS `sensor_msgs/CameraInfo.distortion_model`
/// names), coefficients `[k1, k2, p1, p2, k3]` in OpenCV's order.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "model", content = "coefficients", rename_all = "snake_case")]
pub enum Distortion {
    /// Rectified images (the aligned D435 stream, the simulator).
    #[default]
    None,
    /// Brown–Conrady as OpenCV and ROS write it (`plumb_bob`): the coefficients map an
    /// ideal normalized point to where the lens puts it. Undistorting inverts that
    /// iteratively (TUM RGB-D's Kinects; a V4L2 camera calibrated with OpenCV).
    PlumbBob([f64; 5]),
    /// librealsense's `RS2_DISTORTION_INVERSE_BROWN_CONRADY`: the same polynomial, but
    /// it maps the *observed* normalized point to the ideal one (undistortion is closed
    /// form; librealsense's `rs2_deproject_pixel_to_point`).
    InverseBrownConrady([f64; 5]),
}

/// `[k1, k2, p1, p2, k3]` applied to a normalized point (the Brown–Conrady polynomial).
fn brown_conrady(c: &[f64; 5], x: f64, y: f64) -> (f64, f64) {
    let [k1, k2, p1, p2, k3] = *c;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    (
        x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    )
}

/// Solves `brown_conrady(c, x, y) = (xd, yd)` for `(x, y)` by Gauss–Newton from the
/// observed point (converges in a few steps for real lenses; OpenCV uses a fixed-point
/// loop, which diverges sooner at strong barrel distortion).
fn brown_conrady_inverse(c: &[f64; 5], xd: f64, yd: f64) -> (f64, f64) {
    let (mut x, mut y) = (xd, yd);
    for _ in 0..20 {
        let (fx, fy) = brown_conrady(c, x, y);
        let (ex, ey) = (fx - xd, fy - yd);
        if ex * ex + ey * ey < 1e-24 {
            break;
        }
        // Numerical Jacobian (the polynomial is smooth; 1e-7 in normalized units).
        let h = 1e-7;
        let (ax, ay) = brown_conrady(c, x + h, y);
        let (bx, by) = brown_conrady(c, x, y + h);
        let (j00, j10, j01, j11) = ((ax - fx) / h, (ay - fy) / h, (bx - fx) / h, (by - fy) / h);
        let det = j00 * j11 - j01 * j10;
        if det.abs() < 1e-12 {
            break;
        }
        x -= (j11 * ex - j01 * ey) / det;
        y -= (-j10 * ex + j00 * ey) / det;
    }
    (x, y)
}

impl Distortion {
    /// From a ROS `distortion_model` name and `[k1, k2, p1, p2, k3]`; all-zero
    /// coefficients or an empty name mean none. `None` for a model this SLAM does not
    /// handle (equidistant, rational polynomial).
    pub fn from_ros(model: &str, c: [f64; 5]) -> Option<Distortion> {
        if c.iter().all(|v| *v == 0.0) {
            return matches!(
                model,
                "" | "none" | "plumb_bob" | "inverse_brown_conrady" | "brown_conrady"
            )
            .then_some(Distortion::None);
        }
        match model {
            "plumb_bob" | "brown_conrady" | "" => Some(Distortion::PlumbBob(c)),
            "inverse_brown_conrady" => Some(Distortion::InverseBrownConrady(c)),
            _ => None,
        }
    }

    /// The ROS `distortion_model` name.
    pub fn ros_name(&self) -> &'static str {
        match self {
            Distortion::None | Distortion::PlumbBob(_) => "plumb_bob",
            Distortion::InverseBrownConrady(_) => "inverse_brown_conrady",
        }
    }

    /// The coefficients `[k1, k2, p1, p2, k3]` (zeros for none).
    pub fn coefficients(&self) -> [f64; 5] {
        match self {
            Distortion::None => [0.0; 5],
            Distortion::PlumbBob(c) | Distortion::InverseBrownConrady(c) => *c,
        }
    }

    /// Whether it changes anything.
    pub fn is_none(&self) -> bool {
        self.coefficients().iter().all(|v| *v == 0.0)
    }

    /// The ideal (pinhole) normalized point of an observed normalized point.
    pub fn undistort_normalized(&self, x: f64, y: f64) -> (f64, f64) {
        match self {
            Distortion::None => (x, y),
            Distortion::PlumbBob(c) => brown_conrady_inverse(c, x, y),
            Distortion::InverseBrownConrady(c) => brown_conrady(c, x, y),
        }
    }

    /// Where the lens puts an ideal normalized point (the inverse of
    /// [`Distortion::undistort_normalized`]).
    pub fn distort_normalized(&self, x: f64, y: f64) -> (f64, f64) {
        match self {
            Distortion::None => (x, y),
            Distortion::PlumbBob(c) => brown_conrady(c, x, y),
            Distortion::InverseBrownConrady(c) => brown_conrady_inverse(c, x, y),
        }
    }
}

/// Pinhole intrinsics (pixel centres at integer coordinates, as OpenCV and TUM RGB-D).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Focal length x, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
    /// Metres per depth unit (D435: 0.001).
    pub depth_scale_m: f64,
    /// Lens distortion of the image as delivered.
    #[serde(default)]
    pub distortion: Distortion,
}

impl Intrinsics {
    /// The simulated and real D435 colour stream at 640 × 480.
    pub fn d435_640x480() -> Intrinsics {
        Intrinsics {
            width: 640,
            height: 480,
            fx: 615.0,
            fy: 615.0,
            cx: 319.5,
            cy: 239.5,
            depth_scale_m: 0.001,
            distortion: Distortion::None,
        }
    }

    /// The ideal pinhole pixel of an observed pixel (identity without distortion).
    pub fn undistort(&self, u: f64, v: f64) -> (f64, f64) {
        if self.distortion.is_none() {
            return (u, v);
        }
        let (x, y) = self
            .distortion
            .undistort_normalized((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        (x * self.fx + self.cx, y * self.fy + self.cy)
    }

    /// The observed pixel of an ideal pinhole pixel (inverse of [`Intrinsics::undistort`]).
    pub fn distort(&self, u: f64, v: f64) -> (f64, f64) {
        if self.distortion.is_none() {
            return (u, v);
        }
        let (x, y) = self
            .distortion
            .distort_normalized((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        (x * self.fx + self.cx, y * self.fy + self.cy)
    }

    /// Ideal pinhole pixel of every observed pixel, row-major `[u, v]` (the dense cloud's
    /// back-projection; `None` without distortion).
    pub fn undistortion_map(&self) -> Option<Vec<[f32; 2]>> {
        if self.distortion.is_none() {
            return None;
        }
        let (w, h) = (self.width as usize, self.height as usize);
        let mut m = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = self.undistort(x as f64, y as f64);
                m.push([u as f32, v as f32]);
            }
        }
        Some(m)
    }

    /// The point at depth `z` seen at pixel (u, v), camera frame.
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z)
    }

    /// Pixel of a camera-frame point (None behind the camera).
    pub fn project(&self, p: &Vector3<f64>) -> Option<(f64, f64)> {
        if p.z <= 1e-6 {
            return None;
        }
        Some((self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Whether a pixel lies inside the image with `margin` px to spare.
    pub fn inside(&self, u: f64, v: f64, margin: f64) -> bool {
        u >= margin
            && v >= margin
            && u <= f64::from(self.width) - 1.0 - margin
            && v <= f64::from(self.height) - 1.0 - margin
    }

    /// Whether the parameters are usable.
    pub fn is_valid(&self) -> bool {
        self.problem().is_none()
    }

    /// What makes these intrinsics unusable, naming the field (`None`: usable). Bounds
    /// beyond any RGB-D camera's are refused as well as impossible values: the SLAM
    /// sizes its buffers from them, and a corrupt `camera_info` must not take the
    /// process down with an allocation of 2⁶² bytes.
    pub fn problem(&self) -> Option<String> {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        let size = (32..=MAX_SIDE_PX).contains(&self.width)
            && (32..=MAX_SIDE_PX).contains(&self.height)
            && u64::from(self.width) * u64::from(self.height) <= MAX_PIXELS;
        if !size {
            return Some(format!(
                "image size {}×{}: each side must be 32–{MAX_SIDE_PX} px and the image at most {MAX_PIXELS} px",
                self.width, self.height
            ));
        }
        let focal = |f: f64| f.is_finite() && f > 0.0 && f <= 100.0 * w.max(h);
        if !(focal(self.fx) && focal(self.fy)) {
            return Some(format!(
                "focal lengths fx {} fy {} px: must be positive and at most 100 × the image side",
                self.fx, self.fy
            ));
        }
        let centre = |c: f64, side: f64| c.is_finite() && c.abs() <= 2.0 * side;
        if !(centre(self.cx, w) && centre(self.cy, h)) {
            return Some(format!(
                "principal point ({}, {}) px: must lie within twice the image size",
                self.cx, self.cy
            ));
        }
        if !(self.depth_scale_m.is_finite()
            && self.depth_scale_m > 0.0
            && self.depth_scale_m <= 1.0)
        {
            return Some(format!(
                "depth scale {} m per unit: must be in (0, 1]",
                self.depth_scale_m
            ));
        }
        let c = self.distortion.coefficients();
        if !c.iter().all(|c| c.is_finite() && c.abs() <= 1e3) {
            return Some(format!(
                "distortion coefficients {c:?}: must be finite, |c| ≤ 1000"
            ));
        }
        None
    }
}

/// The largest image side the SLAM takes, px.
pub const MAX_SIDE_PX: u32 = 8192;
/// The largest image the SLAM takes, px (8K UHD).
pub const MAX_PIXELS: u64 = 7680 * 4320;

/// One RGB-D frame as borrowed slices (read in place from shared memory by the daemon).
#[derive(Debug, Clone, Copy)]
pub struct RgbdView<'a> {
    /// Image time (middle of the exposure), ns.
    pub t_ns: i64,
    /// RGB8, row-major, `width·height·3` bytes.
    pub rgb: &'a [u8],
    /// Depth in units of `depth_scale_m`, 0 = no data, `width·height` values.
    pub depth: &'a [u16],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn impossible_or_enormous_intrinsics_are_refused_by_name() {
        let ok = Intrinsics::d435_640x480();
        assert_eq!(ok.problem(), None);
        let huge = Intrinsics {
            width: 1 << 31,
            height: 1 << 31,
            ..ok
        };
        assert!(
            huge.problem().unwrap().contains("image size"),
            "{:?}",
            huge.problem()
        );
        let cases = [
            (
                Intrinsics {
                    width: 8192,
                    height: 8192,
                    ..ok
                },
                "image size",
            ),
            (Intrinsics { width: 16, ..ok }, "image size"),
            (Intrinsics { fx: f64::NAN, ..ok }, "focal"),
            (Intrinsics { fy: 1e9, ..ok }, "focal"),
            (Intrinsics { cx: -5000.0, ..ok }, "principal point"),
            (
                Intrinsics {
                    depth_scale_m: 0.0,
                    ..ok
                },
                "depth scale",
            ),
            (
                Intrinsics {
                    distortion: Distortion::PlumbBob([f64::INFINITY, 0.0, 0.0, 0.0, 0.0]),
                    ..ok
                },
                "distortion",
            ),
        ];
        for (k, what) in cases {
            let p = k.problem().unwrap_or_default();
            assert!(p.contains(what), "{k:?}: {p:?}");
            assert!(!k.is_valid());
        }
        // The largest real streams pass.
        assert_eq!(
            Intrinsics {
                width: 1920,
                height: 1080,
                fx: 1380.0,
                fy: 1380.0,
                cx: 960.0,
                cy: 540.0,
                ..ok
            }
            .problem(),
            None
        );
    }

    fn fr1() -> Intrinsics {
        Intrinsics {
            width: 640,
            height: 480,
            fx: 517.3,
            fy: 516.5,
            cx: 318.6,
            cy: 255.3,
            depth_scale_m: 1.0 / 5000.0,
            distortion: Distortion::PlumbBob([0.2624, -0.9531, -0.0054, 0.0026, 1.1633]),
        }
    }

    #[test]
    fn plumb_bob_round_trips_over_the_image() {
        let k = fr1();
        let mut worst: f64 = 0.0;
        let mut moved: f64 = 0.0;
        for y in (0..480).step_by(20) {
            for x in (0..640).step_by(20) {
                let (u, v) = k.undistort(f64::from(x), f64::from(y));
                let (a, b) = k.distort(u, v);
                worst = worst.max((a - f64::from(x)).hypot(b - f64::from(y)));
                moved = moved.max((u - f64::from(x)).hypot(v - f64::from(y)));
            }
        }
        assert!(worst < 1e-6, "round trip off by {worst} px");
        // fr1's lens moves the corners by several pixels: the model does something.
        assert!(moved > 3.0, "undistortion moved at most {moved} px");
    }

    #[test]
    fn inverse_brown_conrady_undistorts_in_closed_form() {
        let c = [0.1, -0.05, 0.001, -0.002, 0.01];
        let d = Distortion::InverseBrownConrady(c);
        let (x, y) = d.undistort_normalized(0.3, -0.2);
        assert_eq!((x, y), brown_conrady(&c, 0.3, -0.2));
        let (a, b) = d.distort_normalized(x, y);
        assert!((a - 0.3).abs() < 1e-10 && (b + 0.2).abs() < 1e-10);
    }

    #[test]
    fn ros_names() {
        assert_eq!(
            Distortion::from_ros("plumb_bob", [0.0; 5]),
            Some(Distortion::None)
        );
        assert_eq!(
            Distortion::from_ros("inverse_brown_conrady", [0.1, 0.0, 0.0, 0.0, 0.0]),
            Some(Distortion::InverseBrownConrady([0.1, 0.0, 0.0, 0.0, 0.0]))
        );
        assert_eq!(
            Distortion::from_ros("equidistant", [0.1, 0.0, 0.0, 0.0, 0.0]),
            None
        );
        assert_eq!(
            Distortion::InverseBrownConrady([0.0; 5]).ros_name(),
            "inverse_brown_conrady"
        );
    }
}
