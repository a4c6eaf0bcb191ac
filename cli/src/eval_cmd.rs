//! `viwo eval ape|rpe|fusion|slam` and `viwo allan`: trajectories, the filter and the
//! SLAM evaluated offline.

use std::process::ExitCode;

use anyhow::Result;

use crate::{fusion_cmd, slam_cmd};

/// `viwo eval`.
#[derive(Debug, clap::Subcommand)]
pub enum EvalCmd {
    /// Absolute pose error (evo_ape).
    Ape(viwo_eval::cmd::ApeArgs),
    /// Relative pose error (evo_rpe).
    Rpe(viwo_eval::cmd::RpeArgs),
    /// Run the VIWO filter offline over IMU/wheel/visual files; writes TUM at IMU rate.
    Fusion(fusion_cmd::FusionArgs),
    /// Run the SLAM ⇄ filter closed loop of viwod over a dataset (`viwo sim generate`),
    /// as fast as possible; writes TUM, prints tracking, loops, timing and APE.
    Slam(slam_cmd::EvalSlamArgs),
}

/// `viwo eval ...`: the exit code is the SLAM evaluation's verdict for `slam`.
pub fn run(cmd: &EvalCmd) -> Result<ExitCode> {
    let mut out = std::io::stdout().lock();
    match cmd {
        EvalCmd::Ape(a) => viwo_eval::cmd::run_ape(a, &mut out)?,
        EvalCmd::Rpe(a) => viwo_eval::cmd::run_rpe(a, &mut out)?,
        EvalCmd::Fusion(a) => fusion_cmd::run(a)?,
        EvalCmd::Slam(a) => return slam_cmd::run(a),
    }
    Ok(ExitCode::SUCCESS)
}

/// `viwo allan FILE`.
pub fn allan(a: &viwo_eval::cmd::AllanArgs) -> Result<()> {
    Ok(viwo_eval::cmd::run_allan(a, &mut std::io::stdout().lock())?)
}
