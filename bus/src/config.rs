//! Where iceoryx2 keeps its files: `$VIWO_IPC_DIR`, the system service's directory or iceoryx2's default, and its logger.

use iceoryx2::prelude::*;

use crate::BusError;

/// Environment variable: a directory for iceoryx2's service and node files instead of
/// the default `/tmp/iceoryx2` (one per user or per deployment; every process that
/// should talk must use the same one).
pub const IPC_DIR_ENV: &str = "VIWO_IPC_DIR";

/// The system service's directory (`systemd/viwod.service`: `RuntimeDirectory=viwo
/// viwo/iceoryx2`): used when `$VIWO_IPC_DIR` is not set and it exists, so the tools on
/// the robot reach the service's bus, and another local user who creates the global
/// `/tmp/iceoryx2` first cannot stop it.
pub const SERVICE_IPC_DIR: &str = "/run/viwo/iceoryx2";

/// The directory iceoryx2 keeps its files in: `env` (`$VIWO_IPC_DIR`) if set, else
/// `service` if it is a directory, else none (iceoryx2's global default).
pub fn ipc_dir_from(
    env: Option<&std::ffi::OsStr>,
    service: &std::path::Path,
) -> Option<std::path::PathBuf> {
    match env.filter(|d| !d.is_empty()) {
        Some(d) => Some(d.into()),
        None => service.is_dir().then(|| service.to_path_buf()),
    }
}

/// The shared-memory name prefix for `dir`: its owner's uid (every user of one
/// directory shares one set of names; two directories never collide), or this
/// process's uid while it does not exist yet.
pub fn ipc_prefix(dir: &std::path::Path) -> String {
    use std::os::unix::fs::MetadataExt;
    let uid = std::fs::metadata(dir).map_or_else(
        // SAFETY: getuid has no preconditions and cannot fail.
        |_| unsafe { libc::getuid() },
        |m| m.uid(),
    );
    format!("iox2_u{uid}_")
}

/// The iceoryx2 configuration of this process: the default, or with its files under
/// [`ipc_dir_from`] (and the directory owner's prefix for the shared memory names in
/// /dev/shm, [`ipc_prefix`]).
pub fn ipc_config() -> Result<&'static iceoryx2::config::Config, BusError> {
    static CONFIG: std::sync::OnceLock<Result<iceoryx2::config::Config, String>> =
        std::sync::OnceLock::new();
    let c = CONFIG.get_or_init(|| {
        let env = std::env::var_os(IPC_DIR_ENV);
        let Some(dir) = ipc_dir_from(env.as_deref(), std::path::Path::new(SERVICE_IPC_DIR)) else {
            return Ok(iceoryx2::config::Config::global_config().clone());
        };
        let shown = dir.to_string_lossy().into_owned();
        let mut cfg = iceoryx2::config::Config::default();
        let path = iceoryx2::prelude::Path::new(shown.as_bytes()).map_err(|e| {
            format!("IPC directory '{shown}' (${IPC_DIR_ENV}) is not a usable path: {e:?}")
        })?;
        cfg.global.set_root_path(&path);
        let prefix = ipc_prefix(&dir);
        cfg.global.prefix = iceoryx2::prelude::FileName::new(prefix.as_bytes())
            .map_err(|e| format!("file prefix {prefix}: {e:?}"))?;
        Ok(cfg)
    });
    c.as_ref().map_err(|reason| BusError::Node {
        node: "(configuration)".into(),
        reason: reason.clone(),
    })
}

/// Quiets iceoryx2's own logger (it warns about a missing config file in every process)
/// unless `$IOX2_LOG_LEVEL` asks for more.
pub fn init_iceoryx2_logging() {
    set_log_level_from_env_or(LogLevel::Error);
}
