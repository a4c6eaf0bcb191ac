//! A [`Motion`] that follows any planar path given as TUM poses
//! (`timestamp tx ty tz qx qy qz qw`, one per line, `#` comments).
//!
//! x(t), y(t) and the unwrapped yaw(t) are cubic splines through the poses: they pass
//! through every given pose exactly, and velocity *and* acceleration are continuous (C²)
//! while moving, so the IMU model sees bounded, continuous accelerations instead of the
//! spikes a piecewise-linear or C¹ interpolation would put at every pose. Where the path
//! stands still (position within 1 mm for 0.3 s or more; the heading likewise within
//! 0.05°, so a turn in place holds the position and a straight holds the heading) the
//! motion holds exactly, and the splines on either side start and end at zero speed: one
//! spline through the whole path would ring through every stop by micrometres, and the
//! simulated encoders would flicker between two ticks while the robot stands (which
//! also keeps the filter from seeing the standstill it initializes on). Times are shifted
//! so the first pose is at t = 0 ([`TumMotion::t0_s`] keeps the original stamp); z, roll
//! and pitch are ignored (the robot drives on a level floor).
//!
//! A differential-drive robot only moves along its heading. The forward speed is the
//! velocity projected on the yaw of the path; if the given path also moves sideways
//! (e.g. a noisy motion-capture track), [`TumMotion::max_lateral_speed_m_s`] says by how
//! much — such motion cannot be represented in a [`PlanarState`] and the simulated IMU
//! and wheels will not see it.

use std::path::Path;

use crate::motion::{Motion, PlanarState};

/// One TUM pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TumPose {
    /// Timestamp, s.
    pub t_s: f64,
    /// Position, m.
    pub p: [f64; 3],
    /// Orientation quaternion (x, y, z, w).
    pub q_xyzw: [f64; 4],
}

impl TumPose {
    /// Yaw of the orientation (rotation about z), rad.
    pub fn yaw(&self) -> f64 {
        let [x, y, z, w] = self.q_xyzw;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }

    /// A planar pose.
    pub fn planar(t_s: f64, x: f64, y: f64, yaw: f64) -> TumPose {
        let (s, c) = (0.5 * yaw).sin_cos();
        TumPose {
            t_s,
            p: [x, y, 0.0],
            q_xyzw: [0.0, 0.0, s, c],
        }
    }

    /// The pose as one TUM line (no newline), 9 decimals.
    pub fn to_line(&self) -> String {
        let [x, y, z] = self.p;
        let [qx, qy, qz, qw] = self.q_xyzw;
        format!(
            "{:.9} {x:.9} {y:.9} {z:.9} {qx:.9} {qy:.9} {qz:.9} {qw:.9}",
            self.t_s
        )
    }
}

/// Errors reading or following a TUM path.
#[derive(Debug, thiserror::Error)]
pub enum TumError {
    /// The file could not be read.
    #[error("cannot read TUM file {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// A line is not `t x y z qx qy qz qw`.
    #[error("line {line}: {why} (expected `timestamp tx ty tz qx qy qz qw`)")]
    Parse {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        why: String,
    },
    /// Timestamps must increase.
    #[error("line {line}: timestamp {t} does not increase (previous {prev})")]
    NotIncreasing {
        /// 1-based line number.
        line: usize,
        /// This stamp.
        t: f64,
        /// Previous stamp.
        prev: f64,
    },
    /// Fewer than two poses.
    #[error("a path needs at least two poses, got {0}")]
    TooShort(usize),
}

/// Parses TUM text (whitespace- or comma-separated).
pub fn parse_tum(text: &str) -> Result<Vec<TumPose>, TumError> {
    let mut out: Vec<TumPose> = Vec::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let s = raw.trim();
        if s.is_empty() || s.starts_with('#') {
            continue;
        }
        let vals: Result<Vec<f64>, _> = s
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|f| !f.is_empty())
            .map(str::parse::<f64>)
            .collect();
        let vals = vals.map_err(|e| TumError::Parse {
            line,
            why: format!("not a number: {e}"),
        })?;
        if vals.len() != 8 {
            return Err(TumError::Parse {
                line,
                why: format!("{} fields", vals.len()),
            });
        }
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(TumError::Parse {
                line,
                why: "non-finite value".into(),
            });
        }
        let qn =
            (vals[4] * vals[4] + vals[5] * vals[5] + vals[6] * vals[6] + vals[7] * vals[7]).sqrt();
        if qn.is_nan() || qn <= 1e-6 {
            return Err(TumError::Parse {
                line,
                why: "zero quaternion".into(),
            });
        }
        let pose = TumPose {
            t_s: vals[0],
            p: [vals[1], vals[2], vals[3]],
            q_xyzw: [vals[4] / qn, vals[5] / qn, vals[6] / qn, vals[7] / qn],
        };
        if let Some(last) = out.last()
            && pose.t_s <= last.t_s
        {
            return Err(TumError::NotIncreasing {
                line,
                t: pose.t_s,
                prev: last.t_s,
            });
        }
        out.push(pose);
    }
    Ok(out)
}

/// A cubic spline through (t_i, y_i): natural (zero second derivative) or clamped (a
/// given first derivative) at each end.
#[derive(Debug, Clone, PartialEq)]
struct Spline {
    t: Vec<f64>,
    y: Vec<f64>,
    /// Second derivatives at the knots.
    m: Vec<f64>,
}

impl Spline {
    /// Natural at both ends.
    #[cfg(test)]
    fn natural(t: &[f64], y: &[f64]) -> Spline {
        Spline::new(t, y, None, None)
    }

    /// `start`/`end`: the first derivative there (clamped), or `None` (natural).
    fn new(t: &[f64], y: &[f64], start: Option<f64>, end: Option<f64>) -> Spline {
        let n = t.len();
        let mut m = vec![0.0; n];
        if n >= 2 {
            // Tridiagonal system for m_0..m_{n-1}, Thomas algorithm.
            let (mut lower, mut diag, mut upper, mut rhs) =
                (vec![0.0; n], vec![1.0; n], vec![0.0; n], vec![0.0; n]);
            if let Some(s0) = start {
                let h = t[1] - t[0];
                diag[0] = 2.0 * h;
                upper[0] = h;
                rhs[0] = 6.0 * ((y[1] - y[0]) / h - s0);
            }
            if let Some(s1) = end {
                let h = t[n - 1] - t[n - 2];
                lower[n - 1] = h;
                diag[n - 1] = 2.0 * h;
                rhs[n - 1] = 6.0 * (s1 - (y[n - 1] - y[n - 2]) / h);
            }
            for i in 1..n - 1 {
                let h0 = t[i] - t[i - 1];
                let h1 = t[i + 1] - t[i];
                lower[i] = h0;
                diag[i] = 2.0 * (h0 + h1);
                upper[i] = h1;
                rhs[i] = 6.0 * ((y[i + 1] - y[i]) / h1 - (y[i] - y[i - 1]) / h0);
            }
            for r in 1..n {
                let w = lower[r] / diag[r - 1];
                diag[r] -= w * upper[r - 1];
                rhs[r] -= w * rhs[r - 1];
            }
            m[n - 1] = rhs[n - 1] / diag[n - 1];
            for r in (0..n - 1).rev() {
                m[r] = (rhs[r] - upper[r] * m[r + 1]) / diag[r];
            }
        }
        Spline {
            t: t.to_vec(),
            y: y.to_vec(),
            m,
        }
    }

    /// Value, first and second derivative at `t` (clamped to the knots' span).
    fn eval(&self, t: f64) -> (f64, f64, f64) {
        let n = self.t.len();
        let t = t.clamp(self.t[0], self.t[n - 1]);
        let i = match self.t.binary_search_by(|k| k.total_cmp(&t)) {
            Ok(i) => i.min(n - 2),
            Err(i) => i.saturating_sub(1).min(n - 2),
        };
        let h = self.t[i + 1] - self.t[i];
        let a = (self.t[i + 1] - t) / h;
        let b = (t - self.t[i]) / h;
        let (m0, m1) = (self.m[i], self.m[i + 1]);
        let (y0, y1) = (self.y[i], self.y[i + 1]);
        let y = a * y0 + b * y1 + ((a * a * a - a) * m0 + (b * b * b - b) * m1) * h * h / 6.0;
        let dy =
            (y1 - y0) / h - (3.0 * a * a - 1.0) / 6.0 * h * m0 + (3.0 * b * b - 1.0) / 6.0 * h * m1;
        let ddy = a * m0 + b * m1;
        (y, dy, ddy)
    }
}

/// One stretch of a [`Track`].
#[derive(Debug, Clone, PartialEq)]
enum Piece {
    /// Standing still at `value` from `t0`.
    Hold { t0: f64, value: f64 },
    /// Moving: a spline, clamped to zero speed where it meets a hold.
    Move { t0: f64, spline: Spline },
}

impl Piece {
    fn t0(&self) -> f64 {
        match self {
            Piece::Hold { t0, .. } | Piece::Move { t0, .. } => *t0,
        }
    }
}

/// One coordinate of the path over time: splines through the poses, and exact holds
/// where the path stands still. A single spline through a path that stops and starts
/// rings through every stop (a cubic spline is global): the robot would creep back and
/// forth by micrometres while standing, and its encoders would flicker between two ticks.
#[derive(Debug, Clone, PartialEq)]
struct Track {
    pieces: Vec<Piece>,
}

impl Track {
    /// Through (t_i, y_i), holding still over the index ranges `holds` (sorted, disjoint,
    /// each at least two poses) at the median of their values.
    fn new(t: &[f64], y: &[f64], holds: &[(usize, usize)]) -> Track {
        let n = t.len();
        let mut pieces = Vec::new();
        let mut cursor = 0usize;
        let mut from_hold: Option<f64> = None;
        let add_move =
            |a: usize, b: usize, start: Option<f64>, end: Option<f64>, out: &mut Vec<Piece>| {
                let mut ys = y[a..=b].to_vec();
                if let Some(v) = start {
                    ys[0] = v;
                }
                if let Some(v) = end {
                    ys[b - a] = v;
                }
                let spline = Spline::new(&t[a..=b], &ys, start.map(|_| 0.0), end.map(|_| 0.0));
                out.push(Piece::Move { t0: t[a], spline });
            };
        for &(a, b) in holds {
            // The median: exact for a clean track whose run took in the first pose of
            // the next move (within the tolerance), the noise's centre for a mocap track.
            let mut v = y[a..=b].to_vec();
            v.sort_by(f64::total_cmp);
            let value = if v.len() % 2 == 1 {
                v[v.len() / 2]
            } else {
                0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2])
            };
            if a > cursor {
                add_move(cursor, a, from_hold, Some(value), &mut pieces);
            }
            pieces.push(Piece::Hold { t0: t[a], value });
            cursor = b;
            from_hold = Some(value);
        }
        if cursor < n - 1 {
            add_move(cursor, n - 1, from_hold, None, &mut pieces);
        }
        Track { pieces }
    }

    /// Value, first and second derivative at `t`.
    fn eval(&self, t: f64) -> (f64, f64, f64) {
        let k = self
            .pieces
            .partition_point(|p| p.t0() <= t)
            .saturating_sub(1);
        match &self.pieces[k] {
            Piece::Hold { value, .. } => (*value, 0.0, 0.0),
            Piece::Move { spline, .. } => spline.eval(t),
        }
    }
}

/// Index ranges (first, last) of runs of consecutive poses all within `tol` of the run's
/// first pose (by `dist`) and lasting at least `min_s`, with the poses at either end that
/// stand out of the run's noise left out: on a clean track those are the robot creeping
/// off or to a stop, which the move before or after must keep (held, the move would
/// start ~`tol` late and catch up with a jolt).
fn still_runs(
    t: &[f64],
    dist: impl Fn(usize, usize) -> f64,
    tol: f64,
    min_s: f64,
) -> Vec<(usize, usize)> {
    let mut runs = Vec::new();
    let mut i = 0;
    while i + 1 < t.len() {
        let mut j = i;
        while j + 1 < t.len() && dist(i, j + 1) <= tol {
            j += 1;
        }
        let (mut a, mut b) = (i, j);
        let mid = (a + b) / 2;
        // The track's noise here: the median distance from the middle pose (0 on a clean
        // track, where then anything that moved at all is trimmed).
        let mut d: Vec<f64> = (a..=b).map(|k| dist(mid, k)).collect();
        d.sort_by(f64::total_cmp);
        let keep = (4.0 * d[d.len() / 2]).max(1e-7);
        while b > mid && dist(mid, b) > keep {
            b -= 1;
        }
        while a < mid && dist(mid, a) > keep {
            a += 1;
        }
        if b > a && t[b] - t[a] >= min_s {
            runs.push((a, b));
            i = b;
        }
        i += 1;
    }
    runs
}

/// Positions closer than this to a run's first pose count as standing still, m (mocap
/// noise is 0.1–0.3 mm; a robot starting at 0.5 m/s² leaves it after 63 ms).
pub const STILL_POSITION_M: f64 = 1e-3;
/// Headings closer than this to a run's first pose count as not turning, rad (0.05°).
pub const STILL_YAW_RAD: f64 = 8.7e-4;
/// The shortest standstill that is held exactly, s.
pub const STILL_MIN_S: f64 = 0.3;

/// A robot motion through given TUM poses.
#[derive(Debug, Clone, PartialEq)]
pub struct TumMotion {
    x: Track,
    y: Track,
    yaw: Track,
    /// The pose times (from 0).
    t: Vec<f64>,
    t0_s: f64,
    duration_s: f64,
}

impl TumMotion {
    /// Follows `poses` (at least two, increasing stamps). Where the poses stand still
    /// (within [`STILL_POSITION_M`] for at least [`STILL_MIN_S`]) the robot stands
    /// exactly still at their median position; likewise for the heading with
    /// [`STILL_YAW_RAD`] (a turn in place holds the position, not the heading).
    pub fn from_poses(poses: &[TumPose]) -> Result<TumMotion, TumError> {
        if poses.len() < 2 {
            return Err(TumError::TooShort(poses.len()));
        }
        for (k, w) in poses.windows(2).enumerate() {
            if w[1].t_s <= w[0].t_s {
                return Err(TumError::NotIncreasing {
                    line: k + 2,
                    t: w[1].t_s,
                    prev: w[0].t_s,
                });
            }
        }
        let t0 = poses[0].t_s;
        let t: Vec<f64> = poses.iter().map(|p| p.t_s - t0).collect();
        let xs: Vec<f64> = poses.iter().map(|p| p.p[0]).collect();
        let ys: Vec<f64> = poses.iter().map(|p| p.p[1]).collect();
        let mut yaw = Vec::with_capacity(poses.len());
        let mut prev = poses[0].yaw();
        yaw.push(prev);
        for p in &poses[1..] {
            let raw = p.yaw();
            let mut d = raw - prev.rem_euclid(std::f64::consts::TAU);
            d = (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            prev += d;
            yaw.push(prev);
        }
        let still_xy = still_runs(
            &t,
            |i, j| (xs[j] - xs[i]).hypot(ys[j] - ys[i]),
            STILL_POSITION_M,
            STILL_MIN_S,
        );
        let still_yaw = still_runs(
            &t,
            |i, j| (yaw[j] - yaw[i]).abs(),
            STILL_YAW_RAD,
            STILL_MIN_S,
        );
        let duration_s = t[t.len() - 1];
        Ok(TumMotion {
            x: Track::new(&t, &xs, &still_xy),
            y: Track::new(&t, &ys, &still_xy),
            yaw: Track::new(&t, &yaw, &still_yaw),
            t,
            t0_s: t0,
            duration_s,
        })
    }

    /// Reads and follows a TUM file.
    pub fn from_file(path: &Path) -> Result<TumMotion, TumError> {
        let text = std::fs::read_to_string(path).map_err(|source| TumError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_poses(&parse_tum(&text)?)
    }

    /// The original timestamp of the first pose (simulation time 0), s.
    pub fn t0_s(&self) -> f64 {
        self.t0_s
    }

    /// The largest sideways speed of the path (motion a differential drive cannot make),
    /// sampled at the poses and half-way between them, m/s.
    pub fn max_lateral_speed_m_s(&self) -> f64 {
        let mut worst: f64 = 0.0;
        for w in self.t.windows(2) {
            for t in [w[0], 0.5 * (w[0] + w[1])] {
                let (_, vx, _) = self.x.eval(t);
                let (_, vy, _) = self.y.eval(t);
                let (yaw, _, _) = self.yaw.eval(t);
                worst = worst.max((-vx * yaw.sin() + vy * yaw.cos()).abs());
            }
        }
        worst
    }
}

impl Motion for TumMotion {
    fn state(&self, t_s: f64) -> PlanarState {
        let t = t_s.clamp(0.0, self.duration_s);
        let (x, vx, ax) = self.x.eval(t);
        let (y, vy, ay) = self.y.eval(t);
        let (yaw, w, wd) = self.yaw.eval(t);
        if t_s > self.duration_s || t_s < 0.0 {
            // Before the start and after the end the robot stands at the end poses.
            return PlanarState {
                t_s,
                x_m: x,
                y_m: y,
                yaw_rad: yaw,
                ..Default::default()
            };
        }
        let (s, c) = yaw.sin_cos();
        let v = vx * c + vy * s;
        // d/dt (vx cos ψ + vy sin ψ)
        let a_fwd = ax * c + ay * s + w * (-vx * s + vy * c);
        PlanarState {
            t_s,
            x_m: x,
            y_m: y,
            yaw_rad: yaw,
            v_m_s: v,
            omega_rad_s: w,
            a_fwd_m_s2: a_fwd,
            omega_dot_rad_s2: wd,
        }
    }

    fn period_s(&self) -> f64 {
        self.duration_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::ScriptedPath;

    #[test]
    fn spline_interpolates_and_is_exact_on_cubics_inside() {
        let t: Vec<f64> = (0..20).map(|k| k as f64 * 0.3).collect();
        let y: Vec<f64> = t.iter().map(|t| 2.0 * t + 1.0).collect();
        let s = Spline::natural(&t, &y);
        for k in 0..200 {
            let tt = k as f64 * 0.0285;
            let (v, d, dd) = s.eval(tt);
            assert!((v - (2.0 * tt + 1.0)).abs() < 1e-12);
            assert!((d - 2.0).abs() < 1e-12 && dd.abs() < 1e-12);
        }
    }

    #[test]
    fn clamped_spline_has_the_given_end_slopes() {
        let t = [0.0, 0.4, 1.0, 1.3];
        let y = [0.0, 0.2, 0.1, 0.5];
        let s = Spline::new(&t, &y, Some(0.0), Some(-1.5));
        assert!(s.eval(0.0).1.abs() < 1e-12 && (s.eval(1.3).1 + 1.5).abs() < 1e-12);
        for (tk, yk) in t.iter().zip(y) {
            assert!((s.eval(*tk).0 - yk).abs() < 1e-12);
        }
        // two knots, both clamped: the smooth step
        let s = Spline::new(&[0.0, 2.0], &[1.0, 3.0], Some(0.0), Some(0.0));
        assert!((s.eval(1.0).0 - 2.0).abs() < 1e-12 && (s.eval(1.0).1 - 1.5).abs() < 1e-12);
    }

    /// A mocap-like track (±0.2 mm noise): 2 s still, 1 m straight, 2 s still. The robot
    /// stands exactly still (no creeping, so no encoder flicker) and drives between.
    #[test]
    fn standstills_are_held_exactly_through_noise() {
        let noise = |k: usize| 2e-4 * (((k * 7919) % 101) as f64 / 50.0 - 1.0);
        let poses: Vec<TumPose> = (0..=600)
            .map(|k| {
                let t = k as f64 * 0.01;
                let u = ((t - 2.0) / 2.0).clamp(0.0, 1.0);
                let x = u * u * (3.0 - 2.0 * u); // smoothstep: starts and ends at rest
                TumPose::planar(t, x + noise(k), noise(k + 3), 0.001 * noise(k + 5))
            })
            .collect();
        let m = TumMotion::from_poses(&poses).unwrap();
        let before = m.state(0.0);
        for k in 0..190 {
            let s = m.state(k as f64 * 0.01);
            assert_eq!(
                (s.v_m_s, s.omega_rad_s, s.a_fwd_m_s2),
                (0.0, 0.0, 0.0),
                "{s:?}"
            );
            assert_eq!(
                (s.x_m, s.y_m, s.yaw_rad),
                (before.x_m, before.y_m, before.yaw_rad)
            );
        }
        assert!(
            before.x_m.abs() < 2e-4 && before.y_m.abs() < 2e-4,
            "{before:?}"
        );
        let after = m.state(5.0);
        assert_eq!(after.v_m_s, 0.0);
        assert!((after.x_m - 1.0).abs() < 2e-4, "{after:?}");
        let mid = m.state(3.0);
        assert!((mid.v_m_s - 0.75).abs() < 0.01, "{mid:?}");
    }

    #[test]
    fn parse_rejects_bad_lines() {
        assert!(matches!(
            parse_tum("0 1 2 3 0 0 0\n"),
            Err(TumError::Parse { line: 1, .. })
        ));
        assert!(matches!(
            parse_tum("# c\n1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n"),
            Err(TumError::NotIncreasing { line: 3, .. })
        ));
        let p = parse_tum("1,0,0,0,0,0,0,1\n\n2 1 0 0 0 0 0 2\n").unwrap();
        assert_eq!(p.len(), 2);
        assert!((p[1].q_xyzw[3] - 1.0).abs() < 1e-12);
        assert!(TumMotion::from_poses(&p[..1]).is_err());
    }

    #[test]
    fn yaw_is_unwrapped_across_pi() {
        let poses: Vec<TumPose> = (0..50)
            .map(|k| TumPose::planar(k as f64 * 0.1, 0.0, 0.0, 3.0 + 0.05 * k as f64))
            .collect();
        let m = TumMotion::from_poses(&poses).unwrap();
        let end = m.state(m.period_s());
        assert!((end.yaw_rad - (3.0 + 0.05 * 49.0)).abs() < 1e-9);
        assert!((m.state(2.0).omega_rad_s - 0.5).abs() < 1e-6);
    }

    #[test]
    fn follows_a_scripted_path_sampled_at_10_hz() {
        let path = ScriptedPath::default_loop();
        let poses: Vec<TumPose> = (0..=(path.period_s() * 10.0) as usize)
            .map(|k| {
                let s = path.state(k as f64 * 0.1);
                TumPose::planar(100.0 + s.t_s, s.x_m, s.y_m, s.yaw_rad)
            })
            .collect();
        let m = TumMotion::from_poses(&poses).unwrap();
        assert!((m.t0_s() - 100.0).abs() < 1e-12);
        // Exact at the poses, but for a pose where a move starts that the standstill
        // before it took in (within the stillness tolerances).
        let mut off = 0;
        for p in &poses {
            let s = m.state(p.t_s - 100.0);
            let dp = (s.x_m - p.p[0]).hypot(s.y_m - p.p[1]);
            let dyaw = (s.yaw_rad - p.yaw() + std::f64::consts::PI)
                .rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            assert!(
                dp <= STILL_POSITION_M && dyaw.abs() <= STILL_YAW_RAD,
                "{p:?}"
            );
            off += usize::from(dp > 1e-9 || dyaw.abs() > 1e-9);
        }
        // 11 of 654: a pose where a move starts or ends, next to a stop or a turn
        assert!(
            off * 20 <= poses.len(),
            "{off} of {} poses not exact",
            poses.len()
        );
        // Close in between, with consistent speeds and bounded accelerations.
        let mut t = 0.05;
        while t < path.period_s() - 0.2 {
            let a = path.state(t);
            let b = m.state(t);
            assert!(
                (a.x_m - b.x_m).abs() < 2e-3 && (a.y_m - b.y_m).abs() < 2e-3,
                "t={t}"
            );
            assert!(
                (a.v_m_s - b.v_m_s).abs() < 0.02,
                "t={t}: {} vs {}",
                a.v_m_s,
                b.v_m_s
            );
            // The default loop's S-curve switches curvature at speed: a step in yaw rate
            // that no smooth interpolation can follow; the spline rings for ~0.5 s.
            let step = (-60..60).any(|k| {
                let t0 = t + f64::from(k) * 0.01;
                (path.state(t0).omega_rad_s - path.state(t0 + 0.01).omega_rad_s).abs() > 0.05
            });
            if !step {
                assert!(
                    (a.omega_rad_s - b.omega_rad_s).abs() < 0.03,
                    "t={t}: {a:?} {b:?}"
                );
            }
            assert!(b.a_fwd_m_s2.abs() < 0.6, "t={t}: {b:?}");
            assert!(step || b.omega_dot_rad_s2.abs() < 1.8, "t={t}: {b:?}");
            t += 0.037;
        }
        assert!(
            m.max_lateral_speed_m_s() < 0.01,
            "{}",
            m.max_lateral_speed_m_s()
        );
    }
}
