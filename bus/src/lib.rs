//! viwo-bus: the message types and their iceoryx2 services.
//!
//! Every topic is an iceoryx2 publish-subscribe service named `<namespace>/<topic>` plus an
//! event service of the same name. Publishers notify the event service after each send, so
//! subscribers sleep in the kernel until data arrives instead of polling (a 2-core robot
//! cannot afford spinning readers). The namespace defaults to `viwo` and can be changed
//! with `$VIWO_NAMESPACE`, so tests and several robots' replays can share one host.
//!
//! ```no_run
//! use viwo_bus::{Bus, ImuSample};
//! let bus = Bus::open("example", "viwo")?;
//! let imu = bus.subscriber::<ImuSample>()?;
//! loop {
//!     while let Some(s) = imu.recv()? {
//!         println!("gyro z {:.4} rad/s", s.gyro_rad_s[2]);
//!     }
//!     imu.wait(std::time::Duration::from_secs(1))?;
//! }
//! # Ok::<(), viwo_bus::BusError>(())
//! ```

mod config;
mod error;
pub mod messages;
mod pubsub;
mod request;
mod services;
mod topics;

use std::fmt::Debug;

use iceoryx2::prelude::*;

pub use config::*;
pub use error::*;
pub use messages::*;
pub use pubsub::*;
pub use request::*;
pub use services::*;
pub use topics::*;

/// The namespace used when neither the caller nor `$VIWO_NAMESPACE` gives one.
pub const DEFAULT_NAMESPACE: &str = "viwo";
/// Environment variable that overrides the namespace.
pub const NAMESPACE_ENV: &str = "VIWO_NAMESPACE";

/// The namespace from `$VIWO_NAMESPACE`, or [`DEFAULT_NAMESPACE`].
pub fn namespace_from_env() -> String {
    std::env::var(NAMESPACE_ENV)
        .ok()
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| DEFAULT_NAMESPACE.to_string())
}

// Service limits: the same everywhere, because iceoryx2 refuses to open a service with
// settings the creator did not allow.
const MAX_PUBLISHERS: usize = 16;
pub(crate) const MAX_SUBSCRIBERS: usize = 16;
const MAX_NODES: usize = 32;
const MAX_LISTENERS: usize = 16;
const MAX_NOTIFIERS: usize = 8;

/// A process's connection to the bus: one iceoryx2 node plus the namespace.
pub struct Bus {
    node: Node<ipc::Service>,
    namespace: String,
}

impl Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bus")
            .field("namespace", &self.namespace)
            .finish()
    }
}

impl Bus {
    /// Opens a node called `node_name` in `namespace`. Signal handling is left to the
    /// caller (the daemon and CLI install their own SIGINT/SIGTERM handling).
    pub fn open(node_name: &str, namespace: &str) -> Result<Self, BusError> {
        init_iceoryx2_logging();
        let name: NodeName = node_name
            .try_into()
            .map_err(|_| BusError::Name(node_name.to_string()))?;
        let config = ipc_config()?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| BusError::Node {
                node: node_name.to_string(),
                reason: format!(
                    "{e:?} (iceoryx2 keeps its files in {}: it must be writable by this user; \
                     another user's daemon may own it — run the tools as that user, or give \
                     each deployment its own directory with ${IPC_DIR_ENV})",
                    config.global.root_path()
                ),
            })?;
        Ok(Bus {
            node,
            namespace: namespace.to_string(),
        })
    }

    /// Opens the daemon's connection, before any other of its threads. It first removes
    /// the service files that processes which died had begun and never finished
    /// ([`abandoned_services`]): iceoryx2 removes a dead process's node and ports when
    /// the next node is created, but not these, so a daemon killed while it was creating
    /// its services (SIGKILL, or `systemctl restart` during an automatic restart) made
    /// every later start fail with `HangsInCreation`, or hang.
    pub fn open_as_owner(node_name: &str, namespace: &str) -> Result<Self, BusError> {
        let removed = abandoned_services(ipc_config()?, std::time::Duration::from_secs(1));
        if !removed.is_empty() {
            tracing::warn!(
                files = ?removed,
                "bus: removed service files a process that died had begun and not finished"
            );
        }
        Self::open(node_name, namespace)
    }

    /// The namespace.
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// The full service name of `topic` in this bus's namespace.
    pub fn service_name(&self, topic: &Topic) -> String {
        service_name(&self.namespace, topic)
    }
}

/// Removes the service files a creator began and never finished, and returns their
/// names. iceoryx2 marks a file being set up by its permissions (`iceoryx2-cal`): a
/// static service file (`<ipc dir>/services/*.service`) is read-write for its owner until
/// the service is set up and read-only after; a dynamic storage in `/dev/shm` (a service's
/// `.dynamic` config, an event's `.event_mgmt`) is write-only until initialized. A
/// creation takes milliseconds, so a file still so marked `min_age` after it was written
/// belongs to a creator that died (SIGKILL mid-start). Nobody can open such a service,
/// and opening a zero-sized write-only dynamic config waits forever in iceoryx2 0.10
/// (every process's node creation runs into it while cleaning up dead nodes). A file
/// younger than `min_age` is looked at again once it is that old (a live creator has
/// finished it by then). Only the daemon calls this, at its start; only files with this
/// user's prefix are touched.
pub fn abandoned_services(
    cfg: &iceoryx2::config::Config,
    min_age: std::time::Duration,
) -> Vec<String> {
    use std::os::unix::fs::PermissionsExt;
    let prefix = cfg.global.prefix.to_string();
    let static_dir = std::path::PathBuf::from(cfg.global.service_dir().to_string());
    let static_suffix = cfg.global.service.static_config_storage_suffix.to_string();
    // (directory, name suffixes, the mode of a file being set up)
    let places: [(std::path::PathBuf, Vec<String>, u32); 2] = [
        (static_dir, vec![static_suffix], 0o600),
        (
            std::path::PathBuf::from("/dev/shm"),
            vec![
                cfg.global.service.dynamic_config_storage_suffix.to_string(),
                format!("{}_mgmt", cfg.global.service.event_connection_suffix),
            ],
            0o200,
        ),
    ];
    // (path, age) of every file still being set up
    let unfinished = || -> Vec<(std::path::PathBuf, std::time::Duration)> {
        let mut out = Vec::new();
        for (dir, suffixes, mode) in &places {
            let Ok(entries) = std::fs::read_dir(dir) else {
                continue;
            };
            for e in entries.flatten() {
                let n = e.file_name();
                let n = n.to_string_lossy();
                if !(n.starts_with(&prefix) && suffixes.iter().any(|s| n.ends_with(s.as_str()))) {
                    continue;
                }
                let Ok(md) = e.metadata() else { continue };
                if !(md.is_file() && md.permissions().mode() & 0o777 == *mode) {
                    continue;
                }
                let age = md
                    .modified()
                    .ok()
                    .and_then(|t| t.elapsed().ok())
                    .unwrap_or_default();
                out.push((e.path(), age));
            }
        }
        out
    };
    let mut found = unfinished();
    if let Some(youngest) = found.iter().map(|(_, a)| *a).min()
        && youngest < min_age
    {
        std::thread::sleep(min_age - youngest);
        found = unfinished();
    }
    let mut out = Vec::new();
    for (path, age) in found {
        if age >= min_age && std::fs::remove_file(&path).is_ok() {
            out.push(
                path.file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned(),
            );
        }
    }
    out
}

/// The full service name of `topic` in `namespace`.
pub fn service_name(namespace: &str, topic: &Topic) -> String {
    format!("{namespace}/{}", topic.name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn unique_ns(tag: &str) -> String {
        format!("viwo-test-{tag}-{}", std::process::id())
    }

    #[test]
    fn the_ipc_directory_is_the_environment_s_then_the_service_s_and_named_by_its_owner() {
        let base = std::env::temp_dir().join(format!("viwo-ipc-test-{}", std::process::id()));
        let service = base.join("run-viwo-iceoryx2");
        let _ = std::fs::remove_dir_all(&base);
        // No variable, no service directory: iceoryx2's global default.
        assert_eq!(ipc_dir_from(None, &service), None);
        assert_eq!(ipc_dir_from(Some("".as_ref()), &service), None);
        std::fs::create_dir_all(&service).unwrap();
        // The service's, once it exists; the variable wins over it.
        assert_eq!(ipc_dir_from(None, &service), Some(service.clone()));
        assert_eq!(
            ipc_dir_from(Some("/elsewhere".as_ref()), &service),
            Some("/elsewhere".into())
        );
        // Named after the directory's owner (here this process's user, as before it exists).
        // SAFETY: getuid has no preconditions.
        let me = unsafe { libc::getuid() };
        assert_eq!(ipc_prefix(&service), format!("iox2_u{me}_"));
        assert_eq!(ipc_prefix(&base.join("missing")), format!("iox2_u{me}_"));
        if me == 0 {
            // Another owner: every user of the directory shares its names.
            let ok = std::process::Command::new("chown")
                .arg("65534")
                .arg(&service)
                .status()
                .is_ok_and(|s| s.success());
            if ok {
                assert_eq!(ipc_prefix(&service), "iox2_u65534_");
            }
        }
        let _ = std::fs::remove_dir_all(&base);
    }

    #[test]
    fn publish_subscribe_roundtrip_wakes_subscriber() {
        let ns = unique_ns("roundtrip");
        let bus = Bus::open("bus-test", &ns).unwrap();
        let sub = bus.subscriber::<ImuSample>().unwrap();
        let publisher = bus.publisher::<ImuSample>().unwrap();
        let sample = ImuSample {
            seq: 7,
            gyro_rad_s: [0.1, 0.2, 0.3],
            ..Default::default()
        };
        assert_eq!(publisher.publish(&sample).unwrap(), 1);
        assert!(sub.wait(Duration::from_secs(2)).unwrap());
        assert_eq!(sub.recv().unwrap(), Some(sample));
        assert_eq!(sub.recv().unwrap(), None);
        // nothing published: wait times out
        assert!(!sub.wait(Duration::from_millis(20)).unwrap());
    }

    #[test]
    fn wait_any_wakes_on_each_of_its_topics_and_times_out_without_one() {
        let ns = unique_ns("wait-any");
        let bus = Bus::open("bus-wait-any", &ns).unwrap();
        let imu = bus.subscriber::<ImuSample>().unwrap();
        let wheel = bus.subscriber::<WheelSample>().unwrap();
        let pub_imu = bus.publisher::<ImuSample>().unwrap();
        let pub_wheel = bus.publisher::<WheelSample>().unwrap();
        let subs: [&dyn Wakeup; 2] = [&imu, &wheel];
        // Nothing published: the timeout.
        assert!(!wait_any(&subs, Duration::from_millis(20)).unwrap());
        // The second topic alone wakes it, and its notification is consumed.
        pub_wheel.publish(&WheelSample::default()).unwrap();
        assert!(wait_any(&subs, Duration::from_secs(2)).unwrap());
        assert!(wheel.recv().unwrap().is_some());
        assert!(imu.recv().unwrap().is_none());
        assert!(!wait_any(&subs, Duration::from_millis(20)).unwrap());
        // And the first.
        pub_imu.publish(&ImuSample::default()).unwrap();
        assert!(wait_any(&subs, Duration::from_secs(2)).unwrap());
        assert!(imu.recv().unwrap().is_some());
        assert!(!wait_any(&subs, Duration::from_millis(20)).unwrap());
    }

    #[test]
    fn services_are_listed_with_topic_and_type() {
        let ns = unique_ns("list");
        let bus = Bus::open("bus-list", &ns).unwrap();
        let _p = bus.publisher::<WheelSample>().unwrap();
        let services = list_services(&ns).unwrap();
        let wheel = services
            .iter()
            .find(|s| s.topic == Some("wheel"))
            .expect("wheel service listed");
        assert_eq!(wheel.service, format!("{ns}/wheel"));
        assert_eq!(wheel.type_name, "viwo::WheelSample");
        assert!(wheel.nodes >= 1);
    }

    #[test]
    fn fixed_name_cuts_at_char_boundary() {
        let long = "é".repeat(40); // 80 bytes
        let n = FixedName::new(&long);
        assert!(n.as_str().len() <= NAME_LEN);
        assert!(n.as_str().chars().all(|c| c == 'é'));
        assert_eq!(FixedName::new("/dev/ttyUSB0").as_str(), "/dev/ttyUSB0");
    }

    #[test]
    fn topics_resolve_by_short_name() {
        assert_eq!(topic_by_name("imu"), Some(&IMU));
        assert_eq!(topic_by_name("nope"), None);
        assert_eq!(service_name("viwo", &WHEEL), "viwo/wheel");
    }
}
