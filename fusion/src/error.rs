//! Errors of the fusion crate.

use crate::config::ConfigProblem;
use crate::types::{MeasurementKind, RejectReason};

/// Errors constructing or running the filter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusionError {
    /// The configuration has problems (every one is listed, with its key).
    #[error("invalid fusion configuration: {}", viwo_core::config::join(.0))]
    InvalidConfig(Vec<ConfigProblem>),
    /// An offline input is unusable (empty IMU stream, ...).
    #[error("{what}: {reason}")]
    BadInput {
        /// Which input.
        what: &'static str,
        /// What is wrong.
        reason: String,
    },
}

impl FusionError {
    /// Whether retrying with the same inputs can succeed (never: fix config or data).
    pub fn is_retryable(&self) -> bool {
        false
    }
}

/// A sample or measurement the filter did not take. Counted in the health report; the
/// filter state is unchanged. Not fatal: keep feeding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{} at {t_ns} ns not used: {}", kind.as_str(), reason.as_str())]
pub struct InputError {
    /// The measurement type.
    pub kind: MeasurementKind,
    /// Its stamp, ns.
    pub t_ns: i64,
    /// Why.
    pub reason: RejectReason,
}
