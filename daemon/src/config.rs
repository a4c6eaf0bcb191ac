//! The daemon's typed configuration (`config/viwod.toml` documents every key).
//!
//! Loading reports *every* problem at once, each with its key path and line, because a
//! robot builder editing the file over ssh should not have to fix it one error per run:
//! unknown keys and wrong types come from deserialization (the offending key is dropped
//! and deserialization retried to find the next), the rest from [`Config::validate`].

use std::path::{Path, PathBuf};

use serde::Deserialize;
use viwo_core::tf::{StaticTransformConfig, TfConfig, TfTree};
use viwo_drivers::hi226::Hi226Config;
use viwo_drivers::stm32::{Stm32Config, Stm32Transport};
use viwo_sim::SimConfig;

/// Environment variable naming the config file.
pub const CONFIG_ENV: &str = "VIWO_CONFIG";
/// The system-wide config file.
pub const SYSTEM_CONFIG: &str = "/etc/viwo/viwod.toml";

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Bus settings.
    pub bus: BusConfig,
    /// The Hi226 IMU.
    pub imu: Hi226Config,
    /// The STM32 wheel controller.
    pub stm32: Stm32Config,
    /// The simulator used by `viwod --sim`.
    pub sim: SimConfig,
    /// The status line.
    pub status: StatusConfig,
    /// Coordinate frames: sensor mounts and history settings.
    pub tf: TfSection,
    /// The VIWO filter (its extrinsics are taken from `[tf]` when `use_tf_extrinsics`).
    pub fusion: FusionSection,
    /// The field log.
    pub log: viwo_record::LogConfig,
    /// The RGB-D camera on the robot.
    pub camera: crate::camera::CameraSection,
    /// Realtime scheduling, locked memory, CPU affinity (best effort).
    pub realtime: crate::realtime::RealtimeConfig,
    /// The SLAM thread (runs when the camera does).
    pub slam: viwo_slam::SlamConfig,
    /// The ROS 2 side (off unless `enabled` or `viwod --ros2`).
    pub ros2: viwo_ros2::Ros2Settings,
    /// The live view, a Foxglove WebSocket server (off unless `listen` is set or
    /// `viwod --view`).
    pub view: viwo_view::ViewSettings,
}

/// `[fusion]`: the filter's own settings plus whether the daemon runs it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionSection {
    /// Run the fusion thread.
    pub enabled: bool,
    /// Take `extrinsics.base_imu`/`base_cam` from the TF table (`base_link → imu_link`,
    /// `base_link → camera_color_optical_frame`) instead of `[fusion.filter.extrinsics]`.
    pub use_tf_extrinsics: bool,
    /// Publish `odom_combined` (and odom→base_link) also when an encoder sample or a
    /// visual pose changes the estimate between two IMU samples: the filter's output
    /// extrapolated past the newest IMU sample, to the encoder's stamp (default true).
    /// Without, poses come at IMU samples only, and a consumer waits up to an IMU period
    /// for the wheels' or the camera's word.
    pub publish_extrapolated: bool,
    /// The filter (`fusion/fusion.default.toml` documents every key).
    pub filter: viwo_fusion::FusionConfig,
}

impl Default for FusionSection {
    fn default() -> Self {
        FusionSection {
            enabled: true,
            use_tf_extrinsics: true,
            publish_extrapolated: true,
            filter: viwo_fusion::FusionConfig::default(),
        }
    }
}

impl Config {
    /// The filter configuration the daemon runs: with extrinsics from the TF table when
    /// asked, and the wheel geometry of the simulator in `--sim` mode.
    pub fn fusion_filter(&self, mode: Mode) -> Result<viwo_fusion::FusionConfig, ConfigProblem> {
        let mut f = self.fusion.filter.clone();
        if self.fusion.use_tf_extrinsics {
            let problem = |m: String| ConfigProblem::new("fusion.use_tf_extrinsics", m);
            let tree = self.tf.tree().map_err(|e| problem(e.to_string()))?;
            f.extrinsics = viwo_fusion::config::ExtrinsicsConfig::from_tf(
                &tree,
                viwo_core::tf::frames::IMU_LINK,
                viwo_core::tf::frames::CAMERA_COLOR_OPTICAL_FRAME,
            )
            .map_err(|e| problem(format!("extrinsics from [tf]: {e}")))?;
        }
        if mode == Mode::Sim {
            f.wheel.wheel_radius_m = self.sim.stm32.wheel_radius_m;
            f.wheel.track_width_m = self.sim.stm32.track_width_m;
            f.wheel.ticks_per_rev = self.sim.stm32.ticks_per_rev;
        }
        Ok(f)
    }

    /// `T_base_link_camera` (optical frame) of the SLAM: the `[tf]` mount of
    /// `camera_color_optical_frame`, the same one the filter's `extrinsics.base_cam` is
    /// taken from.
    pub fn slam_base_cam(&self) -> Result<nalgebra::Isometry3<f64>, ConfigProblem> {
        let problem = |m: String| ConfigProblem::new("tf.static", m);
        let tree = self.tf.tree().map_err(|e| problem(e.to_string()))?;
        tree.lookup(
            viwo_core::tf::frames::BASE_LINK,
            viwo_core::tf::frames::CAMERA_COLOR_OPTICAL_FRAME,
            0,
        )
        .map_err(|e| problem(format!("camera mount from [tf]: {e}")))
    }
}

/// `[tf]`: the static transforms of the robot (sensor mounts, REP-105 frame names) and
/// the dynamic-transform history.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TfSection {
    /// Static transforms, `[[tf.static]]` tables: parent, child, translation_m,
    /// rotation = { rpy_deg | rpy_rad | quaternion_xyzw }.
    #[serde(rename = "static")]
    pub statics: Vec<StaticTransformConfig>,
    /// History kept per dynamic transform, s.
    pub history_s: f64,
    /// How far outside the history a lookup may reach, ms.
    pub max_extrapolation_ms: f64,
}

impl Default for TfSection {
    fn default() -> Self {
        use viwo_core::tf::{Rotation, frames};
        let fixed =
            |parent: &str, child: &str, t: [f64; 3], rotation: Rotation| StaticTransformConfig {
                parent: parent.into(),
                child: child.into(),
                translation_m: t,
                rotation,
            };
        let id = Rotation::RpyDeg([0.0; 3]);
        let optical = Rotation::RpyRad(viwo_core::tf::OPTICAL_RPY_RAD);
        TfSection {
            // The simulator's mounts; on the robot, measure them (config/viwod.toml).
            statics: vec![
                fixed(frames::BASE_LINK, frames::IMU_LINK, [0.05, 0.0, 0.12], id),
                fixed(
                    frames::BASE_LINK,
                    frames::CAMERA_LINK,
                    [0.15, 0.0, 0.30],
                    id,
                ),
                fixed(
                    frames::CAMERA_LINK,
                    frames::CAMERA_COLOR_OPTICAL_FRAME,
                    [0.0; 3],
                    optical,
                ),
                fixed(
                    frames::CAMERA_LINK,
                    frames::CAMERA_DEPTH_OPTICAL_FRAME,
                    [0.0; 3],
                    optical,
                ),
                fixed(
                    frames::BASE_LINK,
                    frames::LEFT_WHEEL_LINK,
                    [0.0, 0.2, 0.0625],
                    id,
                ),
                fixed(
                    frames::BASE_LINK,
                    frames::RIGHT_WHEEL_LINK,
                    [0.0, -0.2, 0.0625],
                    id,
                ),
            ],
            history_s: 10.0,
            max_extrapolation_ms: 20.0,
        }
    }
}

impl TfSection {
    /// The TF tree with the static transforms.
    pub fn tree(&self) -> Result<TfTree, viwo_core::tf::TfError> {
        TfTree::with_static(
            TfConfig {
                history_ns: (self.history_s * 1e9) as u64,
                max_extrapolation_ns: (self.max_extrapolation_ms * 1e6) as u64,
                ..TfConfig::default()
            },
            &self.statics,
        )
    }
}

/// `[bus]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    /// Prefix of every service name (`<namespace>/imu`, ...). `$VIWO_NAMESPACE` overrides
    /// the default; the CLI must use the same namespace.
    pub namespace: String,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            namespace: viwo_bus::namespace_from_env(),
        }
    }
}

/// `[status]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StatusConfig {
    /// Print the one-line status this often, s (0 = never).
    pub interval_s: f64,
}

impl Default for StatusConfig {
    fn default() -> Self {
        StatusConfig { interval_s: 1.0 }
    }
}

pub use viwo_core::config::ConfigProblem;

/// Why a configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The file has problems.
    #[error("{path}: {} problem(s):\n{}", problems.len(), list(problems))]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Every problem found.
        problems: Vec<ConfigProblem>,
    },
    /// No file was given or found.
    #[error(
        "no configuration: pass --config FILE, set ${CONFIG_ENV}, or install {SYSTEM_CONFIG} \
         (or run the simulator with --sim)"
    )]
    NotFound,
}

fn list(problems: &[ConfigProblem]) -> String {
    problems
        .iter()
        .map(|p| format!("  {p}"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// What the daemon runs against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Real devices from the config.
    Hardware,
    /// Simulated devices on ptys (ports in the config are not used).
    Sim,
}

impl Config {
    /// Parses `text` (the contents of `path`, used in messages) and validates it for
    /// `mode`.
    pub fn parse(text: &str, path: &Path, mode: Mode) -> Result<Config, ConfigError> {
        let invalid = |problems| ConfigError::Invalid {
            path: path.to_path_buf(),
            problems,
        };
        let mut table: toml::Table = match toml::from_str(text) {
            Ok(t) => t,
            Err(e) => {
                let line = e.span().map(|s| line_of(text, s.start));
                return Err(invalid(vec![ConfigProblem {
                    line,
                    ..ConfigProblem::new("", format!("not valid TOML: {}", first_line(e.message())))
                }]));
            }
        };
        let mut problems = Vec::new();
        // TOML has `nan` and `inf`: no key of this file takes them, and a NaN limit that
        // passed here would panic a thread at its first use.
        non_finite(&toml::Value::Table(table.clone()), "", &mut |key, v| {
            problems.push(ConfigProblem {
                line: find_key_line(text, &key),
                ..ConfigProblem::new(key, format!("must be a finite number, got {v}"))
            });
        });
        let mut cfg = None;
        // Each round finds one unknown key or wrong type; drop it and look for the next.
        for _ in 0..200 {
            let value = toml::Value::Table(table.clone());
            match serde_path_to_error::deserialize::<_, Config>(value) {
                Ok(c) => {
                    cfg = Some(c);
                    break;
                }
                Err(e) => {
                    let key = e.path().to_string();
                    let message = first_line(&e.inner().to_string()).to_string();
                    let line = find_key_line(text, &key);
                    let removed = remove_path(&mut table, &key);
                    problems.push(ConfigProblem {
                        line,
                        ..ConfigProblem::new(key, message)
                    });
                    if !removed {
                        break;
                    }
                }
            }
        }
        let Some(cfg) = cfg else {
            return Err(invalid(problems));
        };
        for mut p in cfg.validate(mode) {
            // One report per key: a NaN range was named above already.
            if problems.iter().any(|q| q.key == p.key) {
                continue;
            }
            p.line = find_key_line(text, &p.key);
            problems.push(p);
        }
        if problems.is_empty() {
            Ok(cfg)
        } else {
            Err(invalid(problems))
        }
    }

    /// Reads and parses a file.
    pub fn load(path: &Path, mode: Mode) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Config::parse(&text, path, mode)
    }

    /// The file to use: `explicit`, else `$VIWO_CONFIG`, else the system file if present.
    pub fn locate(explicit: Option<&Path>) -> Option<PathBuf> {
        if let Some(p) = explicit {
            return Some(p.to_path_buf());
        }
        if let Ok(p) = std::env::var(CONFIG_ENV)
            && !p.is_empty()
        {
            return Some(PathBuf::from(p));
        }
        let sys = Path::new(SYSTEM_CONFIG);
        sys.exists().then(|| sys.to_path_buf())
    }

    /// Every semantic problem (ranges, required keys), with key paths. Pure.
    pub fn validate(&self, mode: Mode) -> Vec<ConfigProblem> {
        let mut out = Vec::new();
        out.extend(self.realtime.problems());
        let mut bad = |key: &str, message: String| out.push(ConfigProblem::new(key, message));
        if self.bus.namespace.is_empty()
            || self
                .bus
                .namespace
                .chars()
                .any(|c| !(c.is_ascii_alphanumeric() || "-_/.".contains(c)))
        {
            bad(
                "bus.namespace",
                format!(
                    "'{}' is not a valid namespace (letters, digits, - _ / . only)",
                    self.bus.namespace
                ),
            );
        }
        if mode == Mode::Hardware && self.imu.enabled && self.imu.port.is_none() {
            bad(
                "imu.port",
                "missing: the Hi226's serial device is required while imu.enabled = true \
                 (e.g. port = \"/dev/viwo/imu\")"
                    .into(),
            );
        }
        if self.imu.baud < 230_400 && self.imu.rate_hz >= 200.0 {
            bad(
                "imu.baud",
                format!(
                    "{} baud cannot carry {} Hz of 82-byte frames (needs ≥ 230400; the usual \
                     setting is 460800)",
                    self.imu.baud, self.imu.rate_hz
                ),
            );
        }
        positive(&mut bad, "imu.rate_hz", self.imu.rate_hz);
        positive(&mut bad, "imu.gravity_m_s2", self.imu.gravity_m_s2);
        link(&mut bad, "imu.link", &self.imu.link);
        translator(&mut bad, "imu", &self.imu.translator());
        if mode == Mode::Hardware && self.stm32.enabled {
            match self.stm32.transport {
                Stm32Transport::Serial if self.stm32.port.is_none() => bad(
                    "stm32.port",
                    "missing: the STM32's serial device is required for transport = \"serial\" \
                     (e.g. port = \"/dev/viwo/stm32\")"
                        .into(),
                ),
                Stm32Transport::Can if self.stm32.interface.is_none() => bad(
                    "stm32.interface",
                    "missing: the CAN interface is required for transport = \"can\" \
                     (e.g. interface = \"can0\")"
                        .into(),
                ),
                _ => {}
            }
        }
        if self.stm32.baud == 0 {
            bad("stm32.baud", "must be > 0".into());
        }
        positive(
            &mut bad,
            "stm32.encoder_rate_hz",
            self.stm32.encoder_rate_hz,
        );
        link(&mut bad, "stm32.link", &self.stm32.link);
        let ranges = [
            // The MCU's set-points are i16 mrad/s.
            (
                "stm32.commands.max_wheel_rad_s",
                self.stm32.commands.max_wheel_rad_s,
                0.0..=f64::from(i16::MAX) / 1000.0,
            ),
            ("stm32.time_ping_hz", self.stm32.time_ping_hz, 0.0..=100.0),
            (
                "stm32.commands.max_wheel_accel_rad_s2",
                self.stm32.commands.max_wheel_accel_rad_s2,
                0.0..=1e4,
            ),
        ];
        for (key, v, range) in ranges {
            if let Some(p) = viwo_core::config::check_range(key, v, range) {
                bad(&p.key, p.message);
            }
        }
        for (i, st) in self.tf.statics.iter().enumerate() {
            if let Err(e) = st.isometry() {
                bad(&format!("tf.static[{i}]"), e.to_string());
            }
        }
        if let Err(e) = self.tf.tree() {
            bad("tf.static", e.to_string());
        }
        positive(&mut bad, "tf.history_s", self.tf.history_s);
        let mut nested = self.log.validate("log");
        if mode == Mode::Hardware {
            nested.extend(self.camera.problems());
        }
        nested.extend(self.slam.validate().into_iter().map(|p| p.under("slam")));
        nested.extend(self.ros2.problems("ros2"));
        nested.extend(self.view.problems("view"));
        for p in nested {
            bad(&p.key, p.message);
        }
        match self.fusion_filter(mode) {
            Ok(f) => {
                for p in f.validate() {
                    let p = p.under("fusion.filter");
                    bad(&p.key, p.message);
                }
            }
            Err(p) => bad(&p.key, p.message),
        }
        if !(self.tf.max_extrapolation_ms >= 0.0 && self.tf.max_extrapolation_ms.is_finite()) {
            bad("tf.max_extrapolation_ms", "must be ≥ 0".into());
        }
        if !(self.status.interval_s >= 0.0 && self.status.interval_s.is_finite()) {
            bad(
                "status.interval_s",
                "must be ≥ 0 (0 disables the status line)".into(),
            );
        }
        let s = &self.sim;
        if let Some(p) = s.repeat_problem() {
            bad(&p.key, p.message);
        }
        positive(&mut bad, "sim.imu.rate_hz", s.imu.rate_hz);
        positive(
            &mut bad,
            "sim.stm32.encoder_rate_hz",
            s.stm32.encoder_rate_hz,
        );
        positive(&mut bad, "sim.stm32.heartbeat_hz", s.stm32.heartbeat_hz);
        positive(
            &mut bad,
            "sim.stm32.motor_status_hz",
            s.stm32.motor_status_hz,
        );
        positive(&mut bad, "sim.stm32.wheel_radius_m", s.stm32.wheel_radius_m);
        positive(&mut bad, "sim.stm32.track_width_m", s.stm32.track_width_m);
        positive(
            &mut bad,
            "sim.stm32.effective_track_factor",
            s.stm32.effective_track_factor,
        );
        if s.stm32.ticks_per_rev == 0 {
            bad("sim.stm32.ticks_per_rev", "must be > 0".into());
        }
        for (key, v) in [
            (
                "sim.imu.gyro_noise_rad_s_sqrt_hz",
                s.imu.gyro_noise_rad_s_sqrt_hz,
            ),
            (
                "sim.imu.accel_noise_m_s2_sqrt_hz",
                s.imu.accel_noise_m_s2_sqrt_hz,
            ),
            (
                "sim.imu.gyro_bias_rw_rad_s2_sqrt_hz",
                s.imu.gyro_bias_rw_rad_s2_sqrt_hz,
            ),
            (
                "sim.imu.accel_bias_rw_m_s3_sqrt_hz",
                s.imu.accel_bias_rw_m_s3_sqrt_hz,
            ),
            ("sim.stm32.turn_slip_std", s.stm32.turn_slip_std),
            ("sim.stm32.wheel_slip_std", s.stm32.wheel_slip_std),
            (
                "sim.stm32.track_factor_variation",
                s.stm32.track_factor_variation,
            ),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                bad(key, format!("must be ≥ 0, got {v}"));
            }
        }
        out
    }
}

/// Calls `found(key, value)` for every NaN or infinite number under `v` (arrays by
/// index: `key[2]`).
fn non_finite(v: &toml::Value, key: &str, found: &mut impl FnMut(String, f64)) {
    match v {
        toml::Value::Float(f) if !f.is_finite() => found(key.to_string(), *f),
        toml::Value::Table(t) => {
            for (k, v) in t {
                let sub = if key.is_empty() {
                    k.clone()
                } else {
                    format!("{key}.{k}")
                };
                non_finite(v, &sub, found);
            }
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                non_finite(v, &format!("{key}[{i}]"), found);
            }
        }
        _ => {}
    }
}

fn positive(bad: &mut impl FnMut(&str, String), key: &str, v: f64) {
    if !(v > 0.0 && v.is_finite()) {
        bad(key, format!("must be > 0, got {v}"));
    }
}

fn link(bad: &mut impl FnMut(&str, String), key: &str, l: &viwo_drivers::link::LinkSettings) {
    if l.stall_timeout_ms == 0 {
        bad(&format!("{key}.stall_timeout_ms"), "must be > 0".into());
    }
    if l.reconnect_min_ms == 0 || l.reconnect_min_ms > l.reconnect_max_ms {
        bad(
            &format!("{key}.reconnect_min_ms"),
            format!(
                "must be > 0 and ≤ reconnect_max_ms ({} > {})",
                l.reconnect_min_ms, l.reconnect_max_ms
            ),
        );
    }
}

/// The clock translator a section derives must be valid (rates and latencies feed it).
fn translator(
    bad: &mut impl FnMut(&str, String),
    section: &str,
    t: &viwo_core::timesync::TranslatorConfig,
) {
    if let Err(viwo_core::timesync::TimeSyncError::InvalidConfig(problems)) = t.validate() {
        for p in problems {
            bad(
                &format!("{section}.rate_hz"),
                format!(
                    "gives an unusable clock translator: {}: {}",
                    p.key, p.message
                ),
            );
        }
    }
}

fn first_line(s: &str) -> &str {
    s.lines().next().unwrap_or("").trim()
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())]
        .bytes()
        .filter(|&b| b == b'\n')
        .count()
        + 1
}

/// Removes the value at dotted `path` from `table`; false if nothing was removed.
fn remove_path(table: &mut toml::Table, path: &str) -> bool {
    let parts: Vec<&str> = path.split('.').collect();
    let Some((last, parents)) = parts.split_last() else {
        return false;
    };
    let mut t = table;
    for p in parents {
        match t.get_mut(*p) {
            Some(toml::Value::Table(inner)) => t = inner,
            _ => return false,
        }
    }
    t.remove(*last).is_some()
}

/// 1-based line where dotted `key` is set, found with the TOML parser's spans.
fn find_key_line(text: &str, key: &str) -> Option<usize> {
    use toml::de::{DeTable, DeValue};
    let doc = DeTable::parse(text).ok()?;
    let parts: Vec<&str> = key.split('.').collect();
    let mut table = doc.get_ref();
    let mut line = None;
    for (i, part) in parts.iter().enumerate() {
        let (k, v) = table.iter().find(|(k, _)| k.get_ref().as_ref() == *part)?;
        line = Some(line_of(text, k.span().start));
        if i + 1 < parts.len() {
            match v.get_ref() {
                DeValue::Table(t) => table = t,
                _ => return line,
            }
        }
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str, mode: Mode) -> Result<Config, Vec<ConfigProblem>> {
        match Config::parse(text, Path::new("test.toml"), mode) {
            Ok(c) => Ok(c),
            Err(ConfigError::Invalid { problems, .. }) => Err(problems),
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn the_documented_default_config_is_valid() {
        let text = include_str!("../../config/viwod.toml");
        let cfg = parse(text, Mode::Hardware).unwrap();
        assert_eq!(cfg.imu.port.as_deref(), Some("/dev/viwo/imu"));
        assert_eq!(cfg.stm32.port.as_deref(), Some("/dev/viwo/stm32"));
    }

    #[test]
    fn every_problem_is_reported_with_key_and_line() {
        let text = "[imu]\nport = \"/dev/x\"\nbaudd = 460800\nrate_hz = \"fast\"\n\n[stm32]\nlink = { stall_timeout_ms = -1 }\n[nope]\n";
        let problems = parse(text, Mode::Hardware).unwrap_err();
        let keys: Vec<_> = problems.iter().map(|p| p.key.as_str()).collect();
        assert!(keys.contains(&"imu.baudd"), "{problems:?}");
        assert!(keys.contains(&"imu.rate_hz"), "{problems:?}");
        assert!(
            keys.contains(&"stm32.link.stall_timeout_ms"),
            "{problems:?}"
        );
        assert!(keys.contains(&"nope"), "{problems:?}");
        let baudd = problems.iter().find(|p| p.key == "imu.baudd").unwrap();
        assert_eq!(baudd.line, Some(3));
        assert!(baudd.message.contains("unknown field"), "{}", baudd.message);
        let rate = problems.iter().find(|p| p.key == "imu.rate_hz").unwrap();
        assert_eq!(rate.line, Some(4));
    }

    #[test]
    fn nan_and_infinity_are_refused_in_every_section_by_key_and_line() {
        let text = "[stm32]\ntime_ping_hz = nan\n\n[stm32.commands]\nmax_wheel_rad_s = nan\n\n\
                    [tf]\nhistory_s = inf\n\n[slam.graph]\nfloor_sigma_m = -inf\n";
        let problems = parse(text, Mode::Sim).unwrap_err();
        let at = |key: &str| {
            let found: Vec<_> = problems.iter().filter(|p| p.key == key).collect();
            assert_eq!(found.len(), 1, "{key}: {problems:?}");
            (found[0].line, found[0].message.clone())
        };
        assert_eq!(at("stm32.time_ping_hz").0, Some(2));
        let (line, message) = at("stm32.commands.max_wheel_rad_s");
        assert_eq!(line, Some(5));
        assert!(message.contains("finite"), "{message}");
        assert_eq!(at("tf.history_s").0, Some(8));
        assert_eq!(at("slam.graph.floor_sigma_m").0, Some(11));
        // Finite but out of range: the i16 mrad/s of the MCU.
        let problems = parse("[stm32.commands]\nmax_wheel_rad_s = 40.0\n", Mode::Sim).unwrap_err();
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(problems[0].message.contains("32.767"), "{problems:?}");
    }

    #[test]
    fn missing_ports_are_required_only_for_hardware() {
        let problems = parse("[imu]\nbaud = 460800\n", Mode::Hardware).unwrap_err();
        let keys: Vec<_> = problems.iter().map(|p| p.key.as_str()).collect();
        assert_eq!(keys, vec!["imu.port", "stm32.port"]);
        assert!(parse("", Mode::Sim).is_ok());
        let can = parse(
            "[imu]\nenabled = false\n[stm32]\ntransport = \"can\"\n",
            Mode::Hardware,
        )
        .unwrap_err();
        assert_eq!(can[0].key, "stm32.interface");
    }

    #[test]
    fn semantic_checks_name_the_key() {
        let problems = parse(
            "[imu]\nport = \"/dev/a\"\nbaud = 115200\n[stm32]\nport = \"/dev/b\"\n[sim.stm32]\nwheel_radius_m = 0\n",
            Mode::Hardware,
        )
        .unwrap_err();
        let keys: Vec<_> = problems.iter().map(|p| p.key.as_str()).collect();
        assert_eq!(
            keys,
            vec!["imu.baud", "sim.stm32.wheel_radius_m"],
            "{problems:?}"
        );
        assert_eq!(problems[0].line, Some(3));
        assert_eq!(problems[1].line, Some(7));
    }

    #[test]
    fn syntax_errors_have_a_line() {
        let problems = parse("[imu]\nport = \n", Mode::Hardware).unwrap_err();
        assert_eq!(problems.len(), 1);
        assert_eq!(problems[0].line, Some(2));
        assert!(problems[0].message.starts_with("not valid TOML"));
    }
}
