//! viwo-record: the field log. Everything that crosses the bus is written to MCAP with
//! ROS 2 schemas (CDR), so Foxglove and ROS 2 tools open it, and read back for replay.
//!
//! - [`cdr`]: the CDR encoding ROS 2 uses.
//! - [`ros`]: message definitions and encoders (standard types + viwo's own samples).
//! - [`compressed`]: camera images as `CompressedImage` (JPEG colour, PNG depth).
//! - [`log`]: the writer: chunks, compression, rotation, size cap, free-space watch.
//! - [`reader`]: summaries, message iteration, recovery of files cut short.
//! - [`check`]: the structural check every file gets before the `mcap` crate reads it.
//! - [`recorder`]: the recorder component that subscribes every topic.

pub mod cdr;
pub mod check;
pub mod compressed;
pub mod log;
pub mod reader;
pub mod recorder;
pub mod ros;

pub use log::{LogConfig, LogError, LogWriter};
pub use reader::{LogFile, LogInfo, Messages, StreamedMessage, recover};
