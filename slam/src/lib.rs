//! viwo-slam: RGB-D SLAM in the role RTAB-Map plays in Zhou et al. (Sensors 2023): it
//! takes the fused odometry (`odom_combined`) as motion guess and the D435's frames,
//! builds a graph of keyframes with visual words, closes loops, optimizes the graph and
//! gives the corrected pose back to the VIWO filter, with a 2D occupancy grid and a dense
//! point cloud as maps.
//!
//! * [`features`]: FAST-9 keypoints spread over a grid, 256-bit BRIEF descriptors;
//! * [`frontend`]: frame-to-map tracking (guided matching, RANSAC + PnP refinement,
//!   covariance for the filter), keyframe policy; [`dense`]: direct RGB-D alignment on
//!   grey and depth (its fallback on blurred frames and fast swings); [`depth_align`]:
//!   point-to-plane alignment of depth on the floor (a ground robot's fallback where the
//!   corners run out, e.g. facing a bare wall);
//! * [`vocabulary`], [`loop_closure`]: bag of binary words (shipped vocabulary), TF-IDF
//!   scoring, RTAB-Map's Bayes filter over loop hypotheses;
//! * [`graph`]: SE(3) pose graph, sparse Levenberg–Marquardt, Cauchy kernel, rejection of
//!   loop edges that do not fit after optimization;
//! * [`slam`]: the system — STM/WM/LTM memory management, proximity links, localization
//!   mode; [`db`]: the SQLite map; [`map`]: occupancy grid, point cloud, exports;
//! * [`offline`] (feature `offline`): the closed loop SLAM ⇄ VIWO filter over a dataset,
//!   as the daemon runs it, behind `viwo eval slam`.
//!
//! Pure apart from the map database and the file exports: no bus, no clock of its own
//! (an optional injected [`viwo_core::Clock`] times the stages).

pub mod block_cholesky;
pub mod camera;
pub mod config;
pub mod db;
pub mod dense;
pub mod depth_align;
pub mod error;
pub mod features;
pub mod frontend;
pub mod geometry;
pub mod graph;
pub mod local_ba;
pub mod loop_closure;
pub mod map;
pub mod slam;
pub mod vocabulary;

#[cfg(feature = "offline")]
pub mod dataset;
#[cfg(feature = "offline")]
pub mod offline;

pub use camera::{Distortion, Intrinsics, RgbdView};
pub use config::{MemoryConfig, SlamConfig, SlamMode};
pub use db::MapDb;
pub use error::SlamError;
pub use slam::{FrameResult, GridSources, LinkEvent, OdomGuess, Slam, SlamStats, TrackingStatus};
