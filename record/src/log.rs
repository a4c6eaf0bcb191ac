//! The field log: MCAP files with chunking and compression, rotated by size and
//! duration, capped in total size (oldest deleted first), watched for free disk space.
//!
//! Crash safety: a chunk is closed (and the file synced) at least every
//! `chunk_flush_ms`, so after SIGKILL or power loss everything up to the last closed
//! chunk is on disk; [`crate::reader::recover`] turns such a file into a complete one.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use viwo_core::config::ConfigProblem;

use crate::ros::Schema;

/// MCAP chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// zstd (smaller; the default).
    #[default]
    Zstd,
    /// LZ4 (faster).
    Lz4,
    /// No compression.
    None,
}

/// How camera images are logged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum CameraFormat {
    /// JPEG colour, lossless PNG depth (`sensor_msgs/CompressedImage`).
    #[default]
    Compressed,
    /// `sensor_msgs/Image`, as the camera delivered them (about 1.5 MB a frame).
    Raw,
}

/// The class of a topic in the log: camera images go to their own files with their own
/// share of the size cap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum LogClass {
    /// Everything but the camera images (IMU, wheels, commands, odometry, TF, health).
    Core = 0,
    /// Camera images (`*.camera.mcap`).
    Camera = 1,
}

/// The suffix of the camera files next to their core file.
pub const CAMERA_SUFFIX: &str = ".camera.mcap";

/// The camera file that belongs to a core log file (`X.mcap` → `X.camera.mcap`);
/// `None` for a camera file itself.
pub fn camera_twin(path: &Path) -> Option<PathBuf> {
    let name = path.file_name()?.to_str()?;
    if name.ends_with(CAMERA_SUFFIX) {
        return None;
    }
    let stem = name.strip_suffix(".mcap")?;
    Some(path.with_file_name(format!("{stem}{CAMERA_SUFFIX}")))
}

/// The core file a camera file belongs to (`X.camera.mcap` → `X.mcap`); `None` for a
/// file that is not a camera file.
pub fn core_of_camera(path: &Path) -> Option<PathBuf> {
    let name = path.file_name()?.to_str()?;
    let stem = name.strip_suffix(CAMERA_SUFFIX)?;
    Some(path.with_file_name(format!("{stem}.mcap")))
}

/// Whether `path` is a camera file.
pub fn is_camera_file(path: &Path) -> bool {
    path.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.ends_with(CAMERA_SUFFIX))
}

/// The `[log]` section of the daemon configuration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// Directory of the log files; logging is off when neither this nor `--log-dir` is
    /// given.
    pub dir: Option<PathBuf>,
    /// Start a new file after this many MiB.
    pub split_size_mib: f64,
    /// Start a new file after this many seconds.
    pub split_duration_s: f64,
    /// Delete the oldest files when all of them together exceed this, MiB (0 = no cap).
    pub max_total_mib: f64,
    /// Stop logging (and finish the file properly) when the file system would have less
    /// free space than this after the open chunk and the summary are written, MiB; resume
    /// when twice as much is free again.
    pub min_free_mib: f64,
    /// Record every N-th camera frame (1 = all, 0 = none).
    pub camera_decimation: u32,
    /// Record camera frames at most this often, Hz (0 = every frame the decimation
    /// leaves). Lossless depth costs about 0.4 MB a frame.
    pub camera_max_hz: f64,
    /// Record the fused odometry (`/odom_combined`) and each time-stamped transform at
    /// most this often, Hz (0 = every sample). `viwo replay --pipeline` recomputes the
    /// filter at full rate from the IMU and wheels, which are always logged in full.
    pub odom_max_hz: f64,
    /// `"compressed"` (JPEG colour and PNG depth as `sensor_msgs/CompressedImage`, what
    /// image_transport's `compressed`/`compressedDepth` write) or `"raw"`
    /// (`sensor_msgs/Image`).
    pub camera_format: CameraFormat,
    /// JPEG quality of the colour images, 1–100.
    pub jpeg_quality: u8,
    /// The camera's share of `max_total_mib`, MiB: the camera files (`*.camera.mcap`)
    /// are kept under it, and over the total cap old camera files go first, so
    /// deleting camera data never deletes IMU, wheel, odometry or TF history.
    pub camera_max_total_mib: f64,
    /// Chunk compression.
    pub compression: Compression,
    /// Close the open chunk at least this often, ms: the most data a crash can lose.
    pub chunk_flush_ms: u64,
    /// Also close a chunk when it holds this much uncompressed data, KiB.
    pub chunk_size_kib: u64,
    /// fsync after each chunk, so even a power loss keeps everything up to it.
    pub fsync: bool,
}

impl Default for LogConfig {
    fn default() -> Self {
        LogConfig {
            dir: None,
            split_size_mib: 1024.0,
            split_duration_s: 600.0,
            max_total_mib: 20_480.0,
            min_free_mib: 256.0,
            camera_decimation: 1,
            camera_max_hz: 15.0,
            odom_max_hz: 50.0,
            camera_format: CameraFormat::Compressed,
            jpeg_quality: 90,
            camera_max_total_mib: 10_240.0,
            compression: Compression::Zstd,
            chunk_flush_ms: 500,
            chunk_size_kib: 8192,
            fsync: true,
        }
    }
}

impl LogConfig {
    /// Every problem, with key paths under `prefix` (e.g. `log`).
    pub fn validate(&self, prefix: &str) -> Vec<ConfigProblem> {
        let mut out = Vec::new();
        let mut pos = |k: &str, v: f64| {
            if !(v > 0.0 && v.is_finite()) {
                out.push(ConfigProblem::new(
                    format!("{prefix}.{k}"),
                    format!("must be > 0, got {v}"),
                ));
            }
        };
        pos("split_size_mib", self.split_size_mib);
        pos("split_duration_s", self.split_duration_s);
        if !(self.max_total_mib >= 0.0 && self.max_total_mib.is_finite()) {
            out.push(ConfigProblem::new(
                format!("{prefix}.max_total_mib"),
                "must be ≥ 0 (0 = no cap)",
            ));
        }
        if !(self.min_free_mib >= 0.0 && self.min_free_mib.is_finite()) {
            out.push(ConfigProblem::new(
                format!("{prefix}.min_free_mib"),
                "must be ≥ 0",
            ));
        }
        if !(self.camera_max_hz >= 0.0 && self.camera_max_hz.is_finite()) {
            out.push(ConfigProblem::new(
                format!("{prefix}.camera_max_hz"),
                format!("must be ≥ 0 (0 = every frame), got {}", self.camera_max_hz),
            ));
        }
        if !(self.odom_max_hz >= 0.0 && self.odom_max_hz.is_finite()) {
            out.push(ConfigProblem::new(
                format!("{prefix}.odom_max_hz"),
                format!("must be ≥ 0 (0 = every sample), got {}", self.odom_max_hz),
            ));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            out.push(ConfigProblem::new(
                format!("{prefix}.jpeg_quality"),
                format!("must be 1..=100, got {}", self.jpeg_quality),
            ));
        }
        let cam = self.camera_max_total_mib;
        if !(cam >= 0.0 && cam.is_finite()) {
            out.push(ConfigProblem::new(
                format!("{prefix}.camera_max_total_mib"),
                "must be ≥ 0",
            ));
        } else if self.max_total_mib > 0.0 && cam >= self.max_total_mib {
            out.push(ConfigProblem::new(
                format!("{prefix}.camera_max_total_mib"),
                format!(
                    "{cam} MiB leaves nothing of max_total_mib = {} MiB for the IMU, wheel, \
                     odometry and TF history; make it smaller",
                    self.max_total_mib
                ),
            ));
        }
        if self.chunk_flush_ms == 0 || self.chunk_flush_ms > 1000 {
            out.push(ConfigProblem::new(
                format!("{prefix}.chunk_flush_ms"),
                format!(
                    "must be 1..=1000 (at most 1 s of data lost on a crash), got {}",
                    self.chunk_flush_ms
                ),
            ));
        }
        out
    }
}

/// Errors of the log writer. `DiskFull` is a state the recorder waits out; the others
/// name the file.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The directory cannot be created or read.
    #[error("log directory {dir}: {source}")]
    Dir {
        /// The directory.
        dir: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Writing a file failed.
    #[error("log file {file}: {reason}")]
    Write {
        /// The file.
        file: PathBuf,
        /// What failed.
        reason: String,
    },
    /// Not enough free space.
    #[error(
        "disk full: {free_mib:.1} MiB free in {dir}, logging needs {need_mib:.1} MiB; \
         logging resumes when space returns"
    )]
    DiskFull {
        /// The directory.
        dir: PathBuf,
        /// Free space, MiB.
        free_mib: f64,
        /// The configured minimum.
        need_mib: f64,
    },
}

/// Free space of the file system holding `dir`, bytes.
pub fn free_bytes(dir: &Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes())
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    let mut st: libc::statvfs = unsafe_zeroed_statvfs();
    // SAFETY: `c` is a NUL-terminated path and `st` a live statvfs the call fills in.
    let r = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    if r != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // fsblkcnt_t and c_ulong are u64 on 64-bit Linux but narrower on 32-bit targets.
    #[allow(clippy::unnecessary_cast)]
    let bytes = (st.f_bavail as u64).saturating_mul(st.f_frsize as u64);
    Ok(bytes)
}

fn unsafe_zeroed_statvfs() -> libc::statvfs {
    // SAFETY: statvfs is a plain C struct of integers; all-zero is a valid value.
    unsafe { std::mem::zeroed() }
}

const MIB: f64 = 1024.0 * 1024.0;

struct OpenFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    sync: File,
    /// Uncompressed bytes in the chunk being built (not on disk yet).
    chunk_bytes: u64,
    channels: BTreeMap<&'static str, u16>,
    schemas: BTreeMap<&'static str, u16>,
    bytes: u64,
    sequence: u32,
}

/// Counters of the log writer.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LogStats {
    /// Messages written.
    pub messages: u64,
    /// Payload bytes written (before compression).
    pub bytes: u64,
    /// Files finished.
    pub files: u64,
    /// Messages not written because the disk was full.
    pub dropped: u64,
    /// Files deleted by the total-size cap.
    pub deleted: u64,
}

/// One channel of the log: its MCAP topic, ROS 2 schema and class.
#[derive(Debug, Clone)]
pub struct ChannelSpec {
    /// MCAP topic (`/imu`).
    pub topic: &'static str,
    /// Schema (`sensor_msgs/msg/Imu`).
    pub schema: fn() -> Schema,
    /// Which files it goes to.
    pub class: LogClass,
    /// How its messages are encoded.
    pub encoding: Encoding,
}

/// How a channel's messages are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// ROS 2 CDR with a `ros2msg` schema (what ROS tools and Foxglove decode natively).
    Cdr,
    /// JSON with a `jsonschema` schema: the bus message's own fields, for a topic that
    /// has no ROS 2 message (Foxglove plots its fields; `viwo log` reads it back).
    Json,
}

impl Encoding {
    /// The MCAP message encoding.
    pub fn message_encoding(self) -> &'static str {
        match self {
            Encoding::Cdr => "cdr",
            Encoding::Json => "json",
        }
    }

    /// The MCAP schema encoding.
    pub fn schema_encoding(self) -> &'static str {
        match self {
            Encoding::Cdr => "ros2msg",
            Encoding::Json => "jsonschema",
        }
    }
}

/// Lets samples through at most `hz` by their stamps (0 = all), with a tenth of a
/// period of slack for stamp jitter, so 30 fps at 10 Hz keeps exactly every third frame.
#[derive(Debug, Clone, Copy)]
pub struct RateGate {
    period: u64,
    next: u64,
}

impl RateGate {
    /// A gate at `hz` (0 or not finite: everything passes).
    pub fn new(hz: f64) -> Self {
        RateGate {
            period: if hz > 0.0 && hz.is_finite() {
                (1e9 / hz) as u64
            } else {
                0
            },
            next: 0,
        }
    }

    /// Whether the sample stamped `t_ns` goes through (and is counted as sent).
    pub fn pass(&mut self, t_ns: u64) -> bool {
        if self.period == 0 {
            return true;
        }
        let early = self.period / 10;
        if t_ns + early < self.next {
            return false;
        }
        self.next = (self.next + self.period).max(t_ns + self.period - early);
        true
    }
}

/// Writes the field log.
pub struct LogWriter {
    cfg: LogConfig,
    dir: PathBuf,
    /// The open file of each class (index: `LogClass as usize`), all of one sequence
    /// number: they rotate together, so each core file has at most one camera twin
    /// covering the same time.
    files: [Option<OpenFile>; 2],
    /// When the open sequence started, ns.
    seq_opened_ns: Option<u64>,
    last_flush_ns: u64,
    disk_full: Option<LogError>,
    next_space_check_ns: u64,
    /// Free bytes at the last statvfs, and the bytes written since (the estimate
    /// between checks: a camera fills a small disk well within one check interval).
    free_at_check: u64,
    written_since_check: u64,
    stats: LogStats,
    file_seq: u32,
    start_wall_s: u64,
    finished: Vec<PathBuf>,
}

impl std::fmt::Debug for LogWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWriter")
            .field("dir", &self.dir)
            .field("stats", &self.stats)
            .finish()
    }
}

impl LogWriter {
    /// A writer into `dir` (created if missing). `wall_s` (Unix seconds) names the files.
    pub fn new(cfg: LogConfig, dir: &Path, wall_s: u64) -> Result<Self, LogError> {
        std::fs::create_dir_all(dir).map_err(|source| LogError::Dir {
            dir: dir.to_path_buf(),
            source,
        })?;
        Ok(LogWriter {
            cfg,
            dir: dir.to_path_buf(),
            files: [None, None],
            seq_opened_ns: None,
            last_flush_ns: 0,
            disk_full: None,
            next_space_check_ns: 0,
            free_at_check: u64::MAX,
            written_since_check: 0,
            stats: LogStats::default(),
            file_seq: 0,
            start_wall_s: wall_s,
            finished: Vec::new(),
        })
    }

    /// Counters.
    pub fn stats(&self) -> LogStats {
        self.stats
    }

    /// The core file being written.
    pub fn current_file(&self) -> Option<&Path> {
        self.files[LogClass::Core as usize]
            .as_ref()
            .map(|f| f.path.as_path())
    }

    fn is_open(&self, path: &Path) -> bool {
        self.files.iter().flatten().any(|f| f.path == path)
    }

    /// Files finished so far (oldest first).
    pub fn finished_files(&self) -> &[PathBuf] {
        &self.finished
    }

    /// The disk-full condition, while it lasts.
    pub fn disk_full(&self) -> Option<&LogError> {
        self.disk_full.as_ref()
    }

    /// The configuration.
    pub fn config(&self) -> &LogConfig {
        &self.cfg
    }

    fn file_name(&self, class: LogClass) -> PathBuf {
        let (y, mo, d, h, mi, s) = civil_utc(self.start_wall_s);
        let suffix = match class {
            LogClass::Core => ".mcap",
            LogClass::Camera => CAMERA_SUFFIX,
        };
        self.dir.join(format!(
            "viwo-{y:04}{mo:02}{d:02}-{h:02}{mi:02}{s:02}-{:03}{suffix}",
            self.file_seq
        ))
    }

    fn open(&mut self, class: LogClass, now_ns: u64) -> Result<(), LogError> {
        if self.seq_opened_ns.is_none() {
            self.file_seq += 1;
            self.seq_opened_ns = Some(now_ns);
        }
        // Never over an existing file (a daemon restarted within the same second names
        // its first file as the last run did): the next sequence number instead.
        let mut tries = 0;
        let (path, f) = loop {
            let path = self.file_name(class);
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(f) => break (path, f),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && tries < 1000 => {
                    tries += 1;
                    self.file_seq += 1;
                }
                Err(e) => {
                    return Err(LogError::Write {
                        file: path,
                        reason: format!("cannot create: {e}"),
                    });
                }
            }
        };
        let err = |reason: String| LogError::Write {
            file: path.clone(),
            reason,
        };
        // The new name itself must survive a power cut: sync the directory entry.
        if let Some(dir) = path.parent()
            && let Ok(d) = File::open(dir)
        {
            let _ = d.sync_all();
        }
        let sync = f.try_clone().map_err(|e| err(e.to_string()))?;
        // JPEG and PNG images are compressed already: chunk compression would spend a
        // core for about nothing (raw images it does shrink).
        let images_compressed =
            class == LogClass::Camera && self.cfg.camera_format == CameraFormat::Compressed;
        let compression = match self.cfg.compression {
            _ if images_compressed => None,
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        };
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("viwo ", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            // Compression in the recorder's own thread. The crate's default, one zstd worker
            // per core, took both cores from the SLAM and held about 10 MB of context per
            // worker, allocated again with every file (measured with heaptrack: 103 MB at
            // the peak; the daemon's RSS grew with each file the heap did not give back).
            .compression_threads(0)
            .chunk_size(Some(self.cfg.chunk_size_kib * 1024))
            .create(BufWriter::with_capacity(1 << 20, f))
            .map_err(|e| err(e.to_string()))?;
        tracing::info!(file = %path.display(), "logging to a new file");
        self.files[class as usize] = Some(OpenFile {
            path,
            writer,
            sync,
            channels: BTreeMap::new(),
            schemas: BTreeMap::new(),
            bytes: 0,
            sequence: 0,
            chunk_bytes: 0,
        });
        Ok(())
    }

    /// Finishes the open files (summary and footer: complete MCAPs).
    pub fn finish(&mut self) -> Result<(), LogError> {
        self.seq_opened_ns = None;
        let mut first_err = None;
        for class in [LogClass::Core, LogClass::Camera] {
            if let Err(e) = self.finish_class(class) {
                first_err.get_or_insert(e);
            }
        }
        first_err.map_or(Ok(()), Err)
    }

    fn finish_class(&mut self, class: LogClass) -> Result<(), LogError> {
        if let Some(mut f) = self.files[class as usize].take() {
            let err = |reason: String| LogError::Write {
                file: f.path.clone(),
                reason,
            };
            f.writer.finish().map_err(|e| err(e.to_string()))?;
            drop(f.writer);
            if self.cfg.fsync {
                f.sync.sync_all().map_err(|e| err(e.to_string()))?;
            }
            tracing::info!(file = %f.path.display(), messages = f.sequence, "log file finished");
            self.stats.files += 1;
            self.finished.push(f.path);
        }
        Ok(())
    }

    /// Bytes that must still fit on disk besides the configured minimum: the chunk being
    /// built, the write buffer and the summary with its indexes.
    /// The same whether files are open or not (a reserve that fell when the files are
    /// finished would resume logging at once and stop again: hundreds of tiny files).
    fn reserve_bytes(&self, incoming: usize) -> u64 {
        let chunks: u64 = self.files.iter().flatten().map(|f| f.chunk_bytes).sum();
        // per class: the write buffer and the summary with its indexes
        let per_file = (1 << 20) + (256 << 10);
        chunks + incoming as u64 + self.files.len() as u64 * per_file
    }

    fn check_space(&mut self, now_ns: u64, incoming: usize) -> bool {
        if now_ns >= self.next_space_check_ns {
            self.next_space_check_ns = now_ns + 1_000_000_000;
            self.free_at_check = free_bytes(&self.dir).unwrap_or(u64::MAX);
            self.written_since_check = 0;
        }
        let est_free = self.free_at_check.saturating_sub(self.written_since_check);
        let usable = est_free.saturating_sub(self.reserve_bytes(incoming));
        let free = usable as f64 / MIB;
        let need = self.cfg.min_free_mib;
        match &self.disk_full {
            None if free < need => {
                // Finish while there is still room for the summary.
                if let Err(e) = self.finish() {
                    tracing::error!(error = %e, "finishing the log file on a full disk");
                }
                let e = LogError::DiskFull {
                    dir: self.dir.clone(),
                    free_mib: free,
                    need_mib: need,
                };
                tracing::error!(error = %e, "logging stopped");
                self.disk_full = Some(e);
                false
            }
            Some(_) if free >= 2.0 * need.max(1.0) => {
                tracing::info!(free_mib = free, "disk space is back, logging resumes");
                self.disk_full = None;
                true
            }
            Some(_) => false,
            None => true,
        }
    }

    fn rotate_if_due(&mut self, now_ns: u64) -> Result<(), LogError> {
        let big = self
            .files
            .iter()
            .flatten()
            .any(|f| f.bytes as f64 >= self.cfg.split_size_mib * MIB);
        let old = self
            .seq_opened_ns
            .is_some_and(|t| now_ns.saturating_sub(t) as f64 >= self.cfg.split_duration_s * 1e9);
        let due = big || old;
        if due {
            self.finish()?;
            self.enforce_cap()?;
        }
        Ok(())
    }

    /// Deletes the oldest finished files while the caps are exceeded: camera files over
    /// `camera_max_total_mib`; then, over `max_total_mib`, camera files first and core
    /// files only when no finished camera file is left.
    fn enforce_cap(&mut self) -> Result<(), LogError> {
        if self.cfg.max_total_mib <= 0.0 {
            return Ok(());
        }
        let mut files: Vec<(PathBuf, u64)> = std::fs::read_dir(&self.dir)
            .map_err(|source| LogError::Dir {
                dir: self.dir.clone(),
                source,
            })?
            .filter_map(|e| e.ok())
            .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
            .filter_map(|e| Some((e.path(), e.metadata().ok()?.len())))
            .collect();
        // by name: the names start with the time, so this is oldest first
        files.sort();
        let (camera, core): (Vec<_>, Vec<_>) =
            files.into_iter().partition(|(p, _)| is_camera_file(p));
        let mut camera_total: u64 = camera.iter().map(|f| f.1).sum();
        let mut total: u64 = camera_total + core.iter().map(|f| f.1).sum::<u64>();
        let cap = (self.cfg.max_total_mib * MIB) as u64;
        let camera_cap = (self.cfg.camera_max_total_mib * MIB) as u64;
        let mut camera = camera.into_iter();
        let mut core = core.into_iter();
        loop {
            let (path, len, why) = if camera_total > camera_cap || total > cap {
                match camera.find(|(p, _)| !self.is_open(p)) {
                    Some((p, l)) => (p, l, "camera size cap"),
                    None if total > cap => match core.find(|(p, _)| !self.is_open(p)) {
                        Some((p, l)) => (p, l, "total size cap, no camera file left"),
                        None => break,
                    },
                    None => break,
                }
            } else {
                break;
            };
            match std::fs::remove_file(&path) {
                Ok(()) => {
                    tracing::info!(file = %path.display(), cap = why, "deleted the oldest log file");
                    total = total.saturating_sub(len);
                    if is_camera_file(&path) {
                        camera_total = camera_total.saturating_sub(len);
                    }
                    self.stats.deleted += 1;
                }
                Err(e) => {
                    tracing::warn!(file = %path.display(), error = %e, "cannot delete");
                    // it still counts; the next candidate is tried
                }
            }
        }
        Ok(())
    }

    /// Writes one message. `Ok(false)`: not written (disk full). A write error drops the
    /// open file (it stays recoverable up to its last chunk) and is returned.
    pub fn write(
        &mut self,
        channel: &ChannelSpec,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<bool, LogError> {
        if !self.check_space(log_time_ns, data.len()) {
            self.stats.dropped += 1;
            return Ok(false);
        }
        self.rotate_if_due(log_time_ns)?;
        let class = channel.class as usize;
        if self.files[class].is_none() {
            self.open(channel.class, log_time_ns)?;
        }
        let Some(f) = self.files[class].as_mut() else {
            return Ok(false);
        };
        let path = f.path.clone();
        let err = |reason: String| LogError::Write {
            file: path.clone(),
            reason,
        };
        let channel_id = match f.channels.get(channel.topic) {
            Some(id) => *id,
            None => {
                let schema = (channel.schema)();
                let schema_id = match f.schemas.get(schema.name) {
                    Some(id) => *id,
                    None => {
                        let id = f
                            .writer
                            .add_schema(
                                schema.name,
                                channel.encoding.schema_encoding(),
                                schema.text.as_bytes(),
                            )
                            .map_err(|e| err(e.to_string()))?;
                        f.schemas.insert(schema.name, id);
                        id
                    }
                };
                let id = f
                    .writer
                    .add_channel(
                        schema_id,
                        channel.topic,
                        channel.encoding.message_encoding(),
                        &BTreeMap::new(),
                    )
                    .map_err(|e| err(e.to_string()))?;
                f.channels.insert(channel.topic, id);
                id
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: f.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        if let Err(e) = f.writer.write_to_known_channel(&header, data) {
            // e.g. ENOSPC: the file keeps what reached the disk; recover it later. The
            // next write starts a new sequence (never reopening this file's name).
            self.files[class] = None;
            if let Err(e2) = self.finish() {
                tracing::warn!(error = %e2, "finishing the other log file after a write error");
            }
            return Err(err(e.to_string()));
        }
        f.sequence = f.sequence.wrapping_add(1);
        f.bytes += data.len() as u64;
        f.chunk_bytes += data.len() as u64;
        if f.chunk_bytes >= self.cfg.chunk_size_kib * 1024 {
            // the MCAP writer closes a chunk when it reaches the chunk size
            f.chunk_bytes = 0;
        }
        // worst case: the chunk reaches the disk uncompressed
        self.written_since_check += data.len() as u64;
        self.stats.messages += 1;
        self.stats.bytes += data.len() as u64;
        Ok(true)
    }

    /// Closes the open chunk if `chunk_flush_ms` passed (call often, e.g. every loop).
    pub fn tick(&mut self, now_ns: u64) -> Result<(), LogError> {
        let _ = self.check_space(now_ns, 0);
        if now_ns.saturating_sub(self.last_flush_ns) < self.cfg.chunk_flush_ms * 1_000_000 {
            return Ok(());
        }
        self.last_flush_ns = now_ns;
        let fsync = self.cfg.fsync;
        let mut first_err = None;
        for slot in &mut self.files {
            let Some(f) = slot.as_mut() else { continue };
            f.chunk_bytes = 0;
            let path = f.path.clone();
            let r = f.writer.flush().map_err(|e| e.to_string()).and_then(|()| {
                if fsync {
                    f.sync.sync_data().map_err(|e| e.to_string())
                } else {
                    Ok(())
                }
            });
            if let Err(reason) = r {
                *slot = None;
                first_err.get_or_insert(LogError::Write { file: path, reason });
            }
        }
        if let Some(e) = first_err {
            // the next write starts a new sequence of files
            if let Err(e2) = self.finish() {
                tracing::warn!(error = %e2, "finishing the other log file after a write error");
            }
            return Err(e);
        }
        Ok(())
    }
}

/// (year, month, day, hour, minute, second) in UTC of Unix time `t` (for file names;
/// Howard Hinnant's civil-from-days).
pub fn civil_utc(t: u64) -> (i64, u32, u32, u32, u32, u32) {
    let days = (t / 86_400) as i64;
    let secs = t % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (
        if m <= 2 { y + 1 } else { y },
        m,
        d,
        (secs / 3600) as u32,
        (secs / 60 % 60) as u32,
        (secs % 60) as u32,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates() {
        assert_eq!(civil_utc(0), (1970, 1, 1, 0, 0, 0));
        assert_eq!(civil_utc(951_782_400), (2000, 2, 29, 0, 0, 0));
        assert_eq!(civil_utc(1_797_119_999), (2026, 12, 12, 23, 59, 59));
    }

    #[test]
    fn rate_gate_keeps_every_third_frame_of_30_fps_at_10_hz() {
        let mut g = RateGate::new(10.0);
        // 30 fps stamps with ±1 ms jitter
        let kept: Vec<u64> = (0..30u64)
            .filter(|k| g.pass(k * 33_333_333 + (k % 3) * 1_000_000 - (k % 2) * 500_000))
            .collect();
        assert_eq!(kept, (0..30).step_by(3).collect::<Vec<_>>());
        let mut all = RateGate::new(0.0);
        assert!((0..5).all(|k| all.pass(k)));
        // after a gap the next sample passes at once
        let mut g = RateGate::new(50.0);
        assert!(g.pass(1_000_000_000) && !g.pass(1_010_000_000) && g.pass(5_000_000_000));
    }

    fn noise(n: usize, seed: &mut u64) -> Vec<u8> {
        (0..n)
            .map(|_| {
                *seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                (*seed >> 33) as u8
            })
            .collect()
    }

    type Files = Vec<(PathBuf, u64)>;

    /// (camera files, core files) with their sizes, by name.
    fn mcaps(dir: &Path) -> (Files, Files) {
        let mut v: Vec<(PathBuf, u64)> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .map(|p| {
                let len = std::fs::metadata(&p).unwrap().len();
                (p, len)
            })
            .collect();
        v.sort();
        v.into_iter().partition(|(p, _)| is_camera_file(p))
    }

    const CORE: ChannelSpec = ChannelSpec {
        topic: "/imu",
        schema: crate::ros::imu_schema,
        class: LogClass::Core,
        encoding: Encoding::Cdr,
    };
    const CAMERA: ChannelSpec = ChannelSpec {
        topic: "/camera/color/image_raw/compressed",
        schema: crate::compressed::compressed_image_schema,
        class: LogClass::Camera,
        encoding: Encoding::Cdr,
    };

    #[test]
    fn old_camera_files_go_first_and_core_history_stays() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = LogConfig {
            split_size_mib: 0.05,
            max_total_mib: 1.0,
            camera_max_total_mib: 0.5,
            min_free_mib: 0.0,
            fsync: false,
            ..Default::default()
        };
        let mut log = LogWriter::new(cfg, dir.path(), 0).unwrap();
        let mut seed = 1;
        for k in 0..300u64 {
            let t = k * 10_000_000;
            assert!(log.write(&CORE, t, t, &noise(300, &mut seed)).unwrap());
            if k % 2 == 0 {
                assert!(log.write(&CAMERA, t, t, &noise(8000, &mut seed)).unwrap());
            }
            log.tick(t).unwrap();
        }
        log.finish().unwrap();
        let (camera, core) = mcaps(dir.path());
        let camera_total: u64 = camera.iter().map(|f| f.1).sum();
        let core_total: u64 = core.iter().map(|f| f.1).sum();
        // every core file of the run is there, numbered 1..=n without a gap
        let n = log.file_seq as usize;
        assert!(n > 20, "{n} rotations");
        assert_eq!(core.len(), n, "{core:?}");
        assert!(log.stats().deleted > 0);
        // the camera kept its share (one file of slack: the cap is applied at rotation)
        assert!(
            camera_total as f64 <= 0.5 * MIB + 0.06 * MIB,
            "camera {camera_total} B"
        );
        assert!(core_total + camera_total <= (1.06 * MIB) as u64);
        // the newest camera files are the ones kept, each next to its core file
        let newest = camera.last().unwrap().0.clone();
        assert!(
            newest
                .to_str()
                .unwrap()
                .contains(&format!("-{n:03}.camera"))
        );
        for (c, _) in &camera {
            let core_name = c.to_str().unwrap().replace(CAMERA_SUFFIX, ".mcap");
            assert!(Path::new(&core_name).exists(), "{core_name}");
            assert_eq!(
                camera_twin(Path::new(&core_name)).as_deref(),
                Some(c.as_path())
            );
        }
        assert_eq!(camera_twin(&camera[0].0), None);
        assert_eq!(
            core_of_camera(&camera[0].0)
                .and_then(|c| camera_twin(&c))
                .as_deref(),
            Some(camera[0].0.as_path())
        );
    }

    #[test]
    fn without_camera_files_the_oldest_core_files_go() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = LogConfig {
            split_size_mib: 0.02,
            max_total_mib: 0.2,
            camera_max_total_mib: 0.1,
            min_free_mib: 0.0,
            fsync: false,
            ..Default::default()
        };
        let mut log = LogWriter::new(cfg, dir.path(), 0).unwrap();
        let mut seed = 7;
        for k in 0..400u64 {
            let t = k * 10_000_000;
            log.write(&CORE, t, t, &noise(1000, &mut seed)).unwrap();
        }
        log.finish().unwrap();
        let (camera, core) = mcaps(dir.path());
        assert!(camera.is_empty());
        let total: u64 = core.iter().map(|f| f.1).sum();
        assert!(total as f64 <= 0.23 * MIB, "{total} B");
        // the newest survive
        let last = core.last().unwrap().0.to_str().unwrap().to_string();
        assert!(
            last.ends_with(&format!("-{:03}.mcap", log.file_seq)),
            "{last}"
        );
        assert!(core.len() < log.file_seq as usize);
    }

    #[test]
    fn config_limits_are_checked() {
        let c = LogConfig {
            chunk_flush_ms: 5000,
            split_size_mib: 0.0,
            ..Default::default()
        };
        let keys: Vec<_> = c.validate("log").into_iter().map(|p| p.key).collect();
        assert_eq!(keys, vec!["log.split_size_mib", "log.chunk_flush_ms"]);
        let c = LogConfig {
            camera_max_hz: f64::NAN,
            odom_max_hz: -1.0,
            jpeg_quality: 0,
            camera_max_total_mib: 30_000.0,
            ..Default::default()
        };
        let keys: Vec<_> = c.validate("log").into_iter().map(|p| p.key).collect();
        assert_eq!(
            keys,
            vec![
                "log.camera_max_hz",
                "log.odom_max_hz",
                "log.jpeg_quality",
                "log.camera_max_total_mib"
            ]
        );
    }
}
