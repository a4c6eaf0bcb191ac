//! Seeded random paths through a world's free space, for the SLAM's generalization suite
//! (paths nobody scripted).
//!
//! A path is a chain of *manoeuvres*, each from the robot's state at its start to rest:
//!
//! * **pause** — stand still 0.5–2 s;
//! * **turn and go** — turn in place to face a random waypoint, drive straight to it;
//! * **spin** — turn in place by 90–360°;
//! * **drive** — 1–4 legs alternating straights and arcs without stopping in between
//!   (the speed ramps from leg to leg), ending at rest.
//!
//! Every manoeuvre is drawn at random (speeds in [`RandomPathConfig::speed_min_m_s`,
//! `speed_max_m_s`], turn rates ≤ [`RandomPathConfig::turn_rate_max_rad_s`], arcs no
//! tighter than that rate allows) and kept only if the whole manoeuvre, sampled every
//! 20 ms, stays in the world's free space and at least
//! [`RandomPathConfig::clearance_m`] from every box the renderer draws (so the camera
//! never faces a wall closer than its depth range). For some seeds the path starts *in
//! motion* (at cruise speed, as after a daemon restart while driving) instead of at
//! rest. The result is a [`ScriptedPath`] (smooth, bounded acceleration, exact in closed
//! form) that ends at rest; the same seed always gives the same path.

use std::f64::consts::PI;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::motion::{
    DEFAULT_ACCEL_M_S2, DEFAULT_YAW_ACCEL_RAD_S2, Motion, PlanarState, ScriptedPath, Segment,
};
use crate::world::World;

/// How the random paths are drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RandomPathConfig {
    /// Manoeuvres are added until the path lasts at least this long, s (the last one
    /// ends at rest, so the path is somewhat longer).
    pub duration_s: f64,
    /// Lowest cruise speed, m/s.
    pub speed_min_m_s: f64,
    /// Highest cruise speed, m/s.
    pub speed_max_m_s: f64,
    /// Lowest peak yaw rate of a turn in place, rad/s.
    pub turn_rate_min_rad_s: f64,
    /// Highest yaw rate, in place or on an arc, rad/s.
    pub turn_rate_max_rad_s: f64,
    /// Least distance from the base to any box below 2 m (walls, furniture), m.
    pub clearance_m: f64,
    /// Whether the path starts in motion: `Some(b)` for every seed, `None` for half of
    /// the seeds (drawn from the seed).
    pub start_moving: Option<bool>,
    /// Peak linear acceleration, m/s².
    pub accel_m_s2: f64,
    /// Peak yaw acceleration, rad/s².
    pub yaw_accel_rad_s2: f64,
}

impl Default for RandomPathConfig {
    fn default() -> Self {
        RandomPathConfig {
            duration_s: 30.0,
            speed_min_m_s: 0.1,
            speed_max_m_s: 0.6,
            turn_rate_min_rad_s: 0.3,
            turn_rate_max_rad_s: 0.8,
            clearance_m: 0.5,
            start_moving: None,
            accel_m_s2: DEFAULT_ACCEL_M_S2,
            yaw_accel_rad_s2: DEFAULT_YAW_ACCEL_RAD_S2,
        }
    }
}

/// A generated path.
#[derive(Debug, Clone, PartialEq)]
pub struct RandomPath {
    /// The seed it was drawn from.
    pub seed: u64,
    /// The motion (non-looping, ends at rest).
    pub path: ScriptedPath,
    /// Its segments, in order.
    pub segments: Vec<Segment>,
    /// Start pose (x, y, yaw).
    pub start: (f64, f64, f64),
    /// Whether it starts in motion.
    pub starts_moving: bool,
    /// Distance driven, m.
    pub length_m: f64,
}

/// Why no path could be drawn.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RandomPathError {
    /// The configuration is inconsistent.
    #[error("random path configuration: {0}")]
    Config(&'static str),
    /// The world's free space (shrunk by the clearance) left no room for a manoeuvre.
    #[error(
        "seed {seed}: no manoeuvre fits the free space of world {world:?} at {clearance_m} m \
         clearance after {tries} tries; lower random_path clearance_m"
    )]
    NoRoom {
        /// The seed.
        seed: u64,
        /// The world.
        world: String,
        /// The clearance asked for, m.
        clearance_m: f64,
        /// Attempts made.
        tries: usize,
    },
}

/// Sampling step of the free-space check, s.
const CHECK_DT_S: f64 = 0.02;
/// Attempts per manoeuvre before a simpler one is tried.
const TRIES: usize = 60;

impl RandomPathConfig {
    fn validate(&self) -> Result<(), RandomPathError> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !(pos(self.duration_s)
            && pos(self.speed_min_m_s)
            && pos(self.turn_rate_min_rad_s)
            && pos(self.accel_m_s2)
            && pos(self.yaw_accel_rad_s2))
        {
            return Err(RandomPathError::Config(
                "durations, speeds, rates and accelerations must be positive",
            ));
        }
        if self.speed_max_m_s < self.speed_min_m_s
            || self.turn_rate_max_rad_s < self.turn_rate_min_rad_s
        {
            return Err(RandomPathError::Config("a maximum is below its minimum"));
        }
        if !(self.clearance_m.is_finite() && self.clearance_m >= 0.0) {
            return Err(RandomPathError::Config("clearance_m must be ≥ 0"));
        }
        Ok(())
    }
}

/// Draws the path of `seed` in `world`.
pub fn generate(
    world: &World,
    cfg: &RandomPathConfig,
    seed: u64,
) -> Result<RandomPath, RandomPathError> {
    cfg.validate()?;
    let mut g = Gen {
        world,
        cfg,
        rng: StdRng::seed_from_u64(seed ^ 0x7a11_d0c5_5eed_0001),
        segments: Vec::new(),
        start: (0.0, 0.0, 0.0),
    };
    let no_room = |tries| RandomPathError::NoRoom {
        seed,
        world: world.name().to_owned(),
        clearance_m: cfg.clearance_m,
        tries,
    };
    let starts_moving = cfg.start_moving.unwrap_or_else(|| g.rng.random_bool(0.5));
    // The start: a free pose; in motion, one with a drive ahead that fits.
    let mut placed = false;
    for _ in 0..20 * TRIES {
        let Some((x, y)) = g.free_point() else {
            continue;
        };
        let yaw = g.rng.random_range(-PI..PI);
        g.start = (x, y, yaw);
        if !starts_moving {
            placed = true;
            break;
        }
        let v0 = g.speed();
        if let Some(segs) = g.try_drive(v0, None) {
            g.segments = segs;
            placed = true;
            break;
        }
    }
    if !placed {
        return Err(no_room(20 * TRIES));
    }
    loop {
        let path = g.path();
        if path
            .as_ref()
            .is_some_and(|p| p.period_s() >= cfg.duration_s)
        {
            break;
        }
        let mut added = false;
        // Most to least demanding; the pause always fits.
        let pick = g.rng.random_range(0.0..1.0);
        let order: [u8; 3] = if g.segments.is_empty() || pick < 0.45 {
            [1, 2, 0]
        } else if pick < 0.85 {
            [2, 1, 0]
        } else if pick < 0.93 {
            [3, 1, 0]
        } else {
            [0, 1, 2]
        };
        for kind in order {
            let cand = match kind {
                0 => Some(vec![Segment::Pause {
                    secs: g.rng.random_range(0.5..2.0),
                }]),
                1 => (0..TRIES).find_map(|_| g.try_turn_and_go()),
                2 => (0..TRIES).find_map(|_| {
                    let v = g.speed();
                    g.try_drive(0.0, Some(v))
                }),
                _ => (0..TRIES).find_map(|_| g.try_spin()),
            };
            if let Some(c) = cand {
                g.segments.extend(c);
                added = true;
                break;
            }
        }
        if !added {
            return Err(no_room(TRIES));
        }
    }
    let path = g.path().ok_or_else(|| no_room(0))?;
    let length_m = driven_length(&path);
    Ok(RandomPath {
        seed,
        path,
        segments: g.segments,
        start: g.start,
        starts_moving,
        length_m,
    })
}

/// Distance driven along `m`, m (1 ms steps).
pub fn driven_length(m: &dyn Motion) -> f64 {
    let n = (m.period_s() * 1000.0).ceil() as usize;
    let mut prev = m.state(0.0);
    let mut d = 0.0;
    for k in 1..=n {
        let s = m.state((k as f64 * 1e-3).min(m.period_s()));
        d += ((s.x_m - prev.x_m).powi(2) + (s.y_m - prev.y_m).powi(2)).sqrt();
        prev = s;
    }
    d
}

struct Gen<'a> {
    world: &'a World,
    cfg: &'a RandomPathConfig,
    rng: StdRng,
    segments: Vec<Segment>,
    start: (f64, f64, f64),
}

impl Gen<'_> {
    fn build(&self, segs: &[Segment]) -> Option<ScriptedPath> {
        ScriptedPath::with_limits(
            segs,
            self.start,
            false,
            self.cfg.accel_m_s2,
            self.cfg.yaw_accel_rad_s2,
        )
        .ok()
    }

    fn path(&self) -> Option<ScriptedPath> {
        if self.segments.is_empty() {
            return None;
        }
        self.build(&self.segments)
    }

    /// The state where the next manoeuvre starts, and its start time.
    fn end_state(&self) -> (PlanarState, f64) {
        match self.path() {
            Some(p) => (p.state(p.period_s()), p.period_s()),
            None => (
                PlanarState {
                    x_m: self.start.0,
                    y_m: self.start.1,
                    yaw_rad: self.start.2,
                    ..Default::default()
                },
                0.0,
            ),
        }
    }

    fn free(&self, x: f64, y: f64) -> bool {
        self.world.in_free_space(x, y)
            && self.world.clearance_xy(x, y, 2.0, 0.0) >= self.cfg.clearance_m
    }

    fn free_point(&mut self) -> Option<(f64, f64)> {
        let b = self.world.bounds();
        for _ in 0..200 {
            let x = self
                .rng
                .random_range(f64::from(b.min[0])..f64::from(b.max[0]));
            let y = self
                .rng
                .random_range(f64::from(b.min[1])..f64::from(b.max[1]));
            if self.free(x, y) {
                return Some((x, y));
            }
        }
        None
    }

    fn speed(&mut self) -> f64 {
        self.rng
            .random_range(self.cfg.speed_min_m_s..=self.cfg.speed_max_m_s)
    }

    /// `cand` appended to the path so far, if it builds and every sample of it is free.
    fn accept(&self, cand: Vec<Segment>) -> Option<Vec<Segment>> {
        let (_, t0) = self.end_state();
        let mut all = self.segments.clone();
        all.extend_from_slice(&cand);
        let p = self.build(&all)?;
        let mut t = t0;
        let end = p.period_s();
        while t <= end + 1e-9 {
            let s = p.state(t);
            if !self.free(s.x_m, s.y_m) {
                return None;
            }
            t += CHECK_DT_S;
        }
        let s = p.state(end);
        self.free(s.x_m, s.y_m).then_some(cand)
    }

    /// A turn in place by `angle`, at a peak rate the turn is long enough to reach.
    fn turn(&mut self, angle: f64) -> Segment {
        let c = self.cfg;
        // A raised-cosine ramp up and down to rate ω covers ω²·π/(2·α).
        let reachable = (angle.abs() * 2.0 * c.yaw_accel_rad_s2 / PI).sqrt() * 0.98;
        let hi = c.turn_rate_max_rad_s.min(reachable);
        let lo = c.turn_rate_min_rad_s.min(hi);
        let rate = if hi > lo {
            self.rng.random_range(lo..=hi)
        } else {
            hi
        };
        Segment::Turn {
            angle_rad: angle,
            rate_rad_s: rate,
        }
    }

    /// Highest cruise speed a straight of `d` reaches from `v_in` and leaves at `v_out`.
    fn reachable_speed(&self, d: f64, v_in: f64, v_out: f64) -> f64 {
        // Ramp a→b covers (a+b)/2 · |b−a|·π/(2A); bisect on the cruise speed.
        let a = self.cfg.accel_m_s2;
        let need = |v: f64| {
            let r = |x: f64, y: f64| 0.5 * (x + y) * (y - x).abs() * PI / (2.0 * a);
            r(v_in, v) + r(v, v_out)
        };
        let (mut lo, mut hi) = (v_in.max(v_out), self.cfg.speed_max_m_s.max(v_in.max(v_out)));
        if need(lo) > d {
            return 0.0;
        }
        for _ in 0..40 {
            let m = 0.5 * (lo + hi);
            if need(m) <= d { lo = m } else { hi = m }
        }
        lo
    }

    fn try_turn_and_go(&mut self) -> Option<Vec<Segment>> {
        let (s, _) = self.end_state();
        let (wx, wy) = self.free_point()?;
        let (dx, dy) = (wx - s.x_m, wy - s.y_m);
        let d = dx.hypot(dy);
        if d < 0.5 {
            return None;
        }
        let angle = wrap(dy.atan2(dx) - s.yaw_rad);
        let mut segs = Vec::new();
        if angle.abs() > 3f64.to_radians() {
            segs.push(self.turn(angle));
        }
        let v = self.speed().min(self.reachable_speed(d, 0.0, 0.0));
        if v < self.cfg.speed_min_m_s {
            return None;
        }
        segs.push(Segment::Straight {
            dist_m: d,
            speed_m_s: v,
            v_in_m_s: 0.0,
            v_out_m_s: 0.0,
        });
        self.accept(segs)
    }

    fn try_spin(&mut self) -> Option<Vec<Segment>> {
        let a = self.rng.random_range(0.5 * PI..2.0 * PI);
        let angle = if self.rng.random_bool(0.5) { a } else { -a };
        let t = self.turn(angle);
        self.accept(vec![t])
    }

    /// 1–4 legs (straights and arcs) from speed `v_in` (> 0: the path starts moving at
    /// it) to rest, cruising at about `cruise` (drawn if None).
    fn try_drive(&mut self, v_in: f64, cruise: Option<f64>) -> Option<Vec<Segment>> {
        let c = *self.cfg;
        let legs = self.rng.random_range(1..=4usize);
        let mut arc_next = self.rng.random_bool(0.4);
        let mut v = v_in;
        let mut segs = Vec::with_capacity(legs);
        for k in 0..legs {
            let last = k + 1 == legs;
            let speed = cruise.unwrap_or(v_in).max(c.speed_min_m_s);
            let speed =
                (speed * self.rng.random_range(0.7..1.3)).clamp(c.speed_min_m_s, c.speed_max_m_s);
            if arc_next {
                // Yaw rate v/r ≤ the limit at the arc's speed.
                let r_min = (speed.max(v) / c.turn_rate_max_rad_s).max(0.4);
                let r = self.rng.random_range(r_min..r_min.max(2.0) + 1e-6);
                let a = self.rng.random_range(0.35..2.6);
                let angle = if self.rng.random_bool(0.5) { a } else { -a };
                let v_out = if last { 0.0 } else { speed };
                segs.push(Segment::Arc {
                    radius_m: r,
                    angle_rad: angle,
                    speed_m_s: speed,
                    v_in_m_s: v,
                    v_out_m_s: v_out,
                });
                v = v_out;
            } else {
                let d = self.rng.random_range(0.5..3.5);
                // The next leg, an arc, runs at this leg's exit speed.
                let v_out = if last { 0.0 } else { speed };
                let top = self.reachable_speed(d, v, v_out);
                if top < v.max(v_out) || top <= 0.0 {
                    return None;
                }
                segs.push(Segment::Straight {
                    dist_m: d,
                    speed_m_s: speed.min(top).max(v.max(v_out)),
                    v_in_m_s: v,
                    v_out_m_s: v_out,
                });
                v = v_out;
            }
            arc_next = !arc_next;
        }
        self.accept(segs)
    }
}

fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::WorldName;

    fn check_limits(p: &RandomPath, w: &World, cfg: &RandomPathConfig) {
        let m = &p.path;
        let mut t = 0.0;
        while t <= m.period_s() {
            let s = m.state(t);
            assert!(
                w.in_free_space(s.x_m, s.y_m),
                "seed {} t {t:.2}: ({:.2}, {:.2}) outside the free space",
                p.seed,
                s.x_m,
                s.y_m
            );
            let c = w.clearance_xy(s.x_m, s.y_m, 2.0, t);
            assert!(
                c >= cfg.clearance_m - 1e-6,
                "seed {} t {t:.2}: clearance {c:.3}",
                p.seed
            );
            assert!(
                s.v_m_s.abs() <= cfg.speed_max_m_s + 1e-9,
                "seed {} t {t:.2}: speed {}",
                p.seed,
                s.v_m_s
            );
            assert!(
                s.omega_rad_s.abs() <= cfg.turn_rate_max_rad_s + 1e-6,
                "seed {} t {t:.2}: yaw rate {}",
                p.seed,
                s.omega_rad_s
            );
            assert!(s.a_fwd_m_s2.abs() <= cfg.accel_m_s2 + 1e-9);
            t += 0.01;
        }
        let end = m.state(m.period_s());
        assert!(end.v_m_s.abs() < 1e-9 && end.omega_rad_s.abs() < 1e-9);
        assert!(m.period_s() >= cfg.duration_s);
    }

    #[test]
    fn paths_stay_in_free_space_within_the_limits() {
        for name in [WorldName::LoopRoom, WorldName::Room] {
            let w = World::named(name);
            let cfg = RandomPathConfig::default();
            for seed in 0..12 {
                let p = generate(&w, &cfg, seed).unwrap();
                check_limits(&p, &w, &cfg);
                assert!(p.length_m > 2.0, "seed {seed}: {} m", p.length_m);
            }
        }
    }

    #[test]
    fn some_paths_start_in_motion_and_cruise_speeds_span_the_range() {
        let w = World::named(WorldName::LoopRoom);
        let cfg = RandomPathConfig::default();
        let paths: Vec<_> = (0..20).map(|s| generate(&w, &cfg, s).unwrap()).collect();
        let moving = paths.iter().filter(|p| p.starts_moving).count();
        assert!((4..=16).contains(&moving), "{moving} of 20 start moving");
        for p in &paths {
            let v0 = p.path.state(0.0).v_m_s;
            assert_eq!(p.starts_moving, v0 > 0.05, "seed {}: v0 {v0}", p.seed);
        }
        let mut vmax: f64 = 0.0;
        let mut wmax: f64 = 0.0;
        let mut turns_in_place = 0;
        for p in &paths {
            let m = &p.path;
            let mut t = 0.0;
            while t < m.period_s() {
                let s = m.state(t);
                vmax = vmax.max(s.v_m_s.abs());
                wmax = wmax.max(s.omega_rad_s.abs());
                t += 0.05;
            }
            turns_in_place += p
                .segments
                .iter()
                .filter(|s| matches!(s, Segment::Turn { .. }))
                .count();
        }
        assert!(vmax > 0.45, "fastest {vmax}");
        assert!(wmax > 0.6, "fastest turn {wmax}");
        assert!(turns_in_place >= 20, "{turns_in_place}");
        let forced = RandomPathConfig {
            start_moving: Some(true),
            ..cfg
        };
        for seed in 0..5 {
            let p = generate(&w, &forced, seed).unwrap();
            assert!(p.starts_moving && p.path.state(0.0).v_m_s >= cfg.speed_min_m_s);
            check_limits(&p, &w, &forced);
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_path() {
        let w = World::named(WorldName::LoopRoom);
        let cfg = RandomPathConfig::default();
        let a = generate(&w, &cfg, 7).unwrap();
        let b = generate(&w, &cfg, 7).unwrap();
        assert_eq!(a, b);
        let c = generate(&w, &cfg, 8).unwrap();
        assert_ne!(a.segments, c.segments);
    }

    #[test]
    fn bad_configuration_and_no_room_are_errors() {
        let w = World::named(WorldName::LoopRoom);
        let bad = RandomPathConfig {
            speed_max_m_s: 0.05,
            ..Default::default()
        };
        assert!(matches!(
            generate(&w, &bad, 1),
            Err(RandomPathError::Config(_))
        ));
        let tight = RandomPathConfig {
            clearance_m: 5.0,
            ..Default::default()
        };
        assert!(matches!(
            generate(&w, &tight, 1),
            Err(RandomPathError::NoRoom { .. })
        ));
    }
}
