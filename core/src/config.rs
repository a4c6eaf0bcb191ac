//! The one type every crate reports a configuration problem with: a dotted key path and
//! what is wrong (and, once the daemon has found the key in its file, the line). A crate
//! validates its own section with keys relative to it; whoever embeds the section adds
//! the prefix ([`ConfigProblem::under`]).

use std::fmt;
use std::ops::RangeInclusive;

/// One configuration problem.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigProblem {
    /// Dotted key path (`imu.baud`, `tracking.min_inliers`), or empty for the file as a
    /// whole.
    pub key: String,
    /// What is wrong and what would be right.
    pub message: String,
    /// 1-based line of the key in the config file, when known.
    pub line: Option<usize>,
}

impl ConfigProblem {
    /// A problem with `key`.
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        ConfigProblem {
            key: key.into(),
            message: message.into(),
            line: None,
        }
    }

    /// The same problem with its key below `prefix` (`under("slam")`: `tracking.x` →
    /// `slam.tracking.x`).
    #[must_use]
    pub fn under(mut self, prefix: &str) -> Self {
        self.key = match (prefix.is_empty(), self.key.is_empty()) {
            (true, _) => self.key,
            (false, true) => prefix.to_string(),
            (false, false) => format!("{prefix}.{}", self.key),
        };
        self
    }
}

impl fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.line, self.key.is_empty()) {
            (Some(l), false) => write!(f, "line {l}: {}: {}", self.key, self.message),
            (Some(l), true) => write!(f, "line {l}: {}", self.message),
            (None, false) => write!(f, "{}: {}", self.key, self.message),
            (None, true) => write!(f, "{}", self.message),
        }
    }
}

impl std::error::Error for ConfigProblem {}

/// `a: x; b: y`, for an error that carries several problems.
pub fn join(problems: &[ConfigProblem]) -> String {
    problems
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

/// A problem unless `value` is finite and inside `range` (NaN and ±∞ never pass).
pub fn check_range(key: &str, value: f64, range: RangeInclusive<f64>) -> Option<ConfigProblem> {
    (!(value.is_finite() && range.contains(&value))).then(|| {
        ConfigProblem::new(
            key,
            format!(
                "must be a finite number in {}..={} (got {value})",
                range.start(),
                range.end()
            ),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_problem_names_its_full_key_and_line() {
        let p = ConfigProblem::new("tracking.min_inliers", "must be >= 6").under("slam");
        assert_eq!(p.to_string(), "slam.tracking.min_inliers: must be >= 6");
        let p = ConfigProblem {
            line: Some(12),
            ..p
        };
        assert_eq!(
            p.to_string(),
            "line 12: slam.tracking.min_inliers: must be >= 6"
        );
        assert_eq!(
            ConfigProblem::new("", "not TOML").under("").to_string(),
            "not TOML"
        );
        assert_eq!(ConfigProblem::new("", "bad").under("camera").key, "camera");
    }

    #[test]
    fn ranges_refuse_nan_and_infinity() {
        assert!(check_range("k", 1.0, 0.0..=2.0).is_none());
        assert!(check_range("k", 2.0, 0.0..=2.0).is_none());
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.1, 2.1] {
            let p = check_range("stm32.commands.max_wheel_rad_s", bad, 0.0..=2.0).unwrap();
            assert!(
                p.to_string()
                    .starts_with("stm32.commands.max_wheel_rad_s: must be a finite"),
                "{p}"
            );
        }
    }
}
