//! Scripted runs matching the paper's robot tests, each in its world:
//!
//! | run | world | what |
//! |---|---|---|
//! | `s-path` | `room` | test 1: a serpentine S (three 6 m straights joined by a left and a right half-circle of 1 m radius), 0.4 m/s |
//! | `loop-room` | `loop-room` | test 2: a closed loop around the furniture island (rounded rectangle, 1 m corner radius), back to the start pose |
//! | `corridor` | `corridor` | test 3: 27 m down the corridor past the low-texture, glass and lift sections with pedestrians, turn in place, back |
//! | `twin-rooms` | `twin-rooms` | through both identical rooms and back (for false loop closures) |
//! | `default-loop` | `room` | one pass of the simulator's default loop ([`ScriptedPath::default_loop`]) |
//!
//! All start and end at rest and stay inside their world's free space (tested).

use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

use crate::motion::{PathError, ScriptedPath, Segment};
use crate::world::WorldName;

/// A scripted run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ScriptedRun {
    /// The paper's S-shaped path.
    SPath,
    /// The paper's closed loop in a room.
    LoopRoom,
    /// The paper's corridor with pedestrians.
    Corridor,
    /// Through the twin rooms and back.
    TwinRooms,
    /// One pass of the default simulator loop.
    DefaultLoop,
}

/// An unknown run name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown scripted run {0:?}; the runs are s-path, loop-room, corridor, twin-rooms, default-loop"
)]
pub struct UnknownRun(pub String);

impl ScriptedRun {
    /// Every run.
    pub const ALL: [ScriptedRun; 5] = [
        ScriptedRun::SPath,
        ScriptedRun::LoopRoom,
        ScriptedRun::Corridor,
        ScriptedRun::TwinRooms,
        ScriptedRun::DefaultLoop,
    ];

    /// The run's name.
    pub fn as_str(self) -> &'static str {
        match self {
            ScriptedRun::SPath => "s-path",
            ScriptedRun::LoopRoom => "loop-room",
            ScriptedRun::Corridor => "corridor",
            ScriptedRun::TwinRooms => "twin-rooms",
            ScriptedRun::DefaultLoop => "default-loop",
        }
    }

    /// The world the run is made for.
    pub fn world(self) -> WorldName {
        match self {
            ScriptedRun::SPath | ScriptedRun::DefaultLoop => WorldName::Room,
            ScriptedRun::LoopRoom => WorldName::LoopRoom,
            ScriptedRun::Corridor => WorldName::Corridor,
            ScriptedRun::TwinRooms => WorldName::TwinRooms,
        }
    }

    /// The ground-truth motion; the run lasts [`crate::motion::Motion::period_s`] and
    /// ends at rest.
    pub fn path(self) -> ScriptedPath {
        let p = match self {
            ScriptedRun::SPath => s_path(),
            ScriptedRun::LoopRoom => loop_room(),
            ScriptedRun::Corridor => corridor(),
            ScriptedRun::TwinRooms => twin_rooms(),
            ScriptedRun::DefaultLoop => return default_loop_once(),
        };
        match p {
            Ok(p) => p,
            // The segments are constants checked by the tests.
            Err(e) => unreachable!("scripted run {} is valid: {e}", self.as_str()),
        }
    }

    /// The motion repeated forever, for endurance runs (`[sim] repeat`): the runs that
    /// come back to their start (the loop room; the twin rooms with a turn back to the
    /// start heading at the end; the default loop). `None` for the S-path and the
    /// corridor, which end elsewhere.
    pub fn path_repeating(self) -> Option<ScriptedPath> {
        let p = match self {
            ScriptedRun::SPath | ScriptedRun::Corridor => return None,
            ScriptedRun::LoopRoom => loop_room_with(true),
            ScriptedRun::TwinRooms => twin_rooms_with(true),
            ScriptedRun::DefaultLoop => return Some(ScriptedPath::default_loop()),
        };
        match p {
            Ok(p) => Some(p),
            Err(e) => unreachable!("scripted run {} is valid: {e}", self.as_str()),
        }
    }
}

impl fmt::Display for ScriptedRun {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ScriptedRun {
    type Err = UnknownRun;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ScriptedRun::ALL
            .into_iter()
            .find(|r| r.as_str() == s)
            .ok_or_else(|| UnknownRun(s.to_owned()))
    }
}

fn straight(d: f64, v: f64, v_in: f64, v_out: f64) -> Segment {
    Segment::Straight {
        dist_m: d,
        speed_m_s: v,
        v_in_m_s: v_in,
        v_out_m_s: v_out,
    }
}

fn arc(angle: f64, v: f64, v_in: f64, v_out: f64) -> Segment {
    Segment::Arc {
        radius_m: 1.0,
        angle_rad: angle,
        speed_m_s: v,
        v_in_m_s: v_in,
        v_out_m_s: v_out,
    }
}

/// (−3, −2) → (3, −2), left half-circle to (3, 0), → (−3, 0), right half-circle to
/// (−3, 2), → (3, 2): inside x ∈ [−4, 4], y ∈ [−2, 2].
fn s_path() -> Result<ScriptedPath, PathError> {
    let v = 0.4;
    ScriptedPath::new(
        &[
            Segment::Pause { secs: 2.0 },
            straight(6.0, v, 0.0, v),
            arc(PI, v, v, v),
            straight(6.0, v, v, v),
            arc(-PI, v, v, v),
            straight(6.0, v, v, 0.0),
            Segment::Pause { secs: 2.0 },
        ],
        (-3.0, -2.0, 0.0),
        false,
    )
}

/// A rounded rectangle around the island, x ∈ [−3.5, 3.5], y ∈ [−2.5, 2.5], counter-
/// clockwise from (−2.5, −2.5) heading +x, with a turn in place on the way (the hard case
/// for visual odometry).
fn loop_room() -> Result<ScriptedPath, PathError> {
    loop_room_with(false)
}

fn loop_room_with(looping: bool) -> Result<ScriptedPath, PathError> {
    let v = 0.4;
    let q = PI / 2.0;
    ScriptedPath::new(
        &[
            Segment::Pause { secs: 2.0 },
            straight(5.0, v, 0.0, v),
            arc(q, v, v, v),
            straight(3.0, v, v, v),
            arc(q, v, v, v),
            straight(2.5, v, v, 0.0),
            Segment::Turn {
                angle_rad: 2.0 * PI,
                rate_rad_s: 0.6,
            },
            straight(2.5, v, 0.0, v),
            arc(q, v, v, v),
            straight(3.0, v, v, v),
            arc(q, v, v, 0.0),
            Segment::Pause { secs: 2.0 },
        ],
        (-2.5, -2.5, 0.0),
        looping,
    )
}

/// Down the corridor's centre line from x = 0 to 27, turn around, back to x = 1.
fn corridor() -> Result<ScriptedPath, PathError> {
    let v = 0.5;
    ScriptedPath::new(
        &[
            Segment::Pause { secs: 2.0 },
            straight(27.0, v, 0.0, 0.0),
            Segment::Pause { secs: 1.0 },
            Segment::Turn {
                angle_rad: PI,
                rate_rad_s: 0.5,
            },
            straight(26.0, v, 0.0, 0.0),
            Segment::Pause { secs: 2.0 },
        ],
        (0.0, 0.0, 0.0),
        false,
    )
}

/// From room A (−7, 0) through the passage to room B (7, 0), turn, back.
fn twin_rooms() -> Result<ScriptedPath, PathError> {
    twin_rooms_with(false)
}

/// Repeated, the run turns back to its start heading at the end.
fn twin_rooms_with(looping: bool) -> Result<ScriptedPath, PathError> {
    let v = 0.4;
    let turn = Segment::Turn {
        angle_rad: PI,
        rate_rad_s: 0.5,
    };
    let mut segs = vec![
        Segment::Pause { secs: 2.0 },
        straight(14.0, v, 0.0, 0.0),
        turn,
        straight(14.0, v, 0.0, 0.0),
        Segment::Pause { secs: 2.0 },
    ];
    if looping {
        segs.push(turn);
    }
    ScriptedPath::new(&segs, (-7.0, 0.0, 0.0), looping)
}

/// The default loop repeats; a run of it lasts one period.
fn default_loop_once() -> ScriptedPath {
    ScriptedPath::default_loop()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::Motion;

    #[test]
    fn names_round_trip_and_paths_are_valid() {
        for r in ScriptedRun::ALL {
            assert_eq!(r.as_str().parse::<ScriptedRun>().unwrap(), r);
            let p = r.path();
            assert!(p.period_s() > 10.0);
        }
        assert!("zigzag".parse::<ScriptedRun>().is_err());
    }

    #[test]
    fn repeated_runs_close_and_repeat() {
        for r in ScriptedRun::ALL {
            let Some(p) = r.path_repeating() else {
                assert!(matches!(r, ScriptedRun::SPath | ScriptedRun::Corridor));
                continue;
            };
            let t = p.period_s();
            for k in [0.3, 0.6] {
                let a = p.state(k * t);
                let b = p.state(k * t + 3.0 * t);
                assert!(
                    (a.x_m - b.x_m).abs() < 1e-6 && (a.y_m - b.y_m).abs() < 1e-6,
                    "{r}: {a:?} {b:?}"
                );
                let dyaw = (b.yaw_rad - a.yaw_rad).rem_euclid(2.0 * PI);
                assert!(dyaw < 1e-6 || 2.0 * PI - dyaw < 1e-6, "{r}: {dyaw}");
            }
        }
    }

    #[test]
    fn loop_room_returns_to_its_start() {
        let p = ScriptedRun::LoopRoom.path();
        let a = p.state(0.0);
        let b = p.state(p.period_s());
        assert!(
            (a.x_m - b.x_m).abs() < 1e-6 && (a.y_m - b.y_m).abs() < 1e-6,
            "{b:?}"
        );
        let dyaw = (b.yaw_rad - a.yaw_rad).rem_euclid(2.0 * PI);
        assert!(dyaw < 1e-6 || 2.0 * PI - dyaw < 1e-6, "{dyaw}");
        assert!(b.v_m_s.abs() < 1e-9);
    }

    #[test]
    fn s_path_ends_where_planned() {
        let p = ScriptedRun::SPath.path();
        let b = p.state(p.period_s());
        assert!(
            (b.x_m - 3.0).abs() < 1e-6 && (b.y_m - 2.0).abs() < 1e-6,
            "{b:?}"
        );
    }
}
