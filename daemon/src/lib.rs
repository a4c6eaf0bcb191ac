//! viwod's internals: configuration, thread wiring, status. The binary in `main.rs`
//! parses the command line and calls [`run::run`].

pub mod camera;
pub mod can;
pub mod config;
pub mod convert;
pub mod fusion_thread;
pub mod map_builder;
pub mod notify;
pub mod realtime;
pub mod ros2_thread;
pub mod run;
pub mod runner;
pub mod sim_camera;
pub mod slam_thread;
pub mod status;
pub mod supervisor;
pub mod tf;
pub mod view_thread;
pub mod wheel_cmd;

pub use config::{Config, ConfigError, ConfigProblem, Mode};
pub use run::{RunOptions, RunSummary, run};
pub use runner::{DebugHang, StartError};
