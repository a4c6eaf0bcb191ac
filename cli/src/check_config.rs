//! `viwo check-config FILE [--sim]`: every problem of a viwod config with its key path
//! and line; exit 2 when there is one.

use std::path::PathBuf;
use std::process::ExitCode;

use viwod::{Config, ConfigError, Mode};

/// `viwo check-config`.
#[derive(Debug, clap::Args)]
pub struct CheckConfigArgs {
    /// The file.
    file: PathBuf,
    /// Check it for `viwod --sim` (device ports not required).
    #[arg(long)]
    sim: bool,
}

/// `viwo check-config`: 0 when the file is good, 2 otherwise.
pub fn run(args: &CheckConfigArgs) -> ExitCode {
    let file = &args.file;
    let mode = if args.sim { Mode::Sim } else { Mode::Hardware };
    match Config::load(file, mode) {
        Ok(_) => {
            println!("{}: OK", file.display());
            ExitCode::SUCCESS
        }
        Err(ConfigError::Invalid { path, problems }) => {
            for p in &problems {
                eprintln!("{}: {p}", path.display());
            }
            eprintln!("{}: {} problem(s)", path.display(), problems.len());
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("viwo: {e}");
            ExitCode::from(2)
        }
    }
}
