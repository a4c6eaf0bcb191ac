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

pub mod messages;
mod topics;

use std::fmt::Debug;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;

pub use messages::*;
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

/// A request type served over iceoryx2 request-response (commands that need an answer;
/// a plain publish from a short-lived process could vanish with its publisher).
pub trait Request:
    ZeroCopySend + Copy + Debug + Default + serde::Serialize + Send + 'static
{
    /// Service name below the namespace.
    const SERVICE: &'static str;
    /// The answer.
    type Response: ZeroCopySend + Copy + Debug + Default + Send + 'static;
}

impl Request for SimCommand {
    const SERVICE: &'static str = "sim/control";
    type Response = SimCommandAck;
}

// Service limits: the same everywhere, because iceoryx2 refuses to open a service with
// settings the creator did not allow.
const MAX_PUBLISHERS: usize = 16;
pub(crate) const MAX_SUBSCRIBERS: usize = 16;
const MAX_NODES: usize = 32;
const MAX_LISTENERS: usize = 16;
const MAX_NOTIFIERS: usize = 8;

/// Errors of the bus. They name the service; `retryable` says whether trying again later
/// can help (e.g. a service whose creator is still starting).
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The iceoryx2 node could not be created.
    #[error("cannot create iceoryx2 node '{node}': {reason}")]
    Node {
        /// Node name.
        node: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// A name does not make a valid service name.
    #[error("'{0}' is not a valid iceoryx2 service name")]
    Name(String),
    /// The service could not be opened or created.
    #[error(
        "cannot open service '{service}': {reason} (an incompatible viwo version may be using \
         the same namespace; `viwo topics` lists the services)"
    )]
    Service {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created.
    #[error("cannot create {port} on '{service}': {reason}")]
    Port {
        /// Which port.
        port: &'static str,
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// Sending failed.
    #[error("send on '{service}' failed: {reason}")]
    Send {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// Receiving or waiting failed.
    #[error("receive on '{service}' failed: {reason}")]
    Receive {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
}

impl BusError {
    /// Whether retrying the same operation later can succeed.
    pub fn retryable(&self) -> bool {
        matches!(self, BusError::Service { .. } | BusError::Port { .. })
    }
}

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

type PubSubFactory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;
type RequestFactory<Q> = iceoryx2::service::port_factory::request_response::PortFactory<
    ipc::Service,
    Q,
    (),
    <Q as Request>::Response,
    (),
>;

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

    /// The namespace.
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// The full service name of `topic` in this bus's namespace.
    pub fn service_name(&self, topic: &Topic) -> String {
        service_name(&self.namespace, topic)
    }

    fn services<T: Message>(&self) -> Result<(String, PubSubFactory<T>, EventFactory), BusError> {
        let full = self.service_name(&T::TOPIC);
        let name: ServiceName = full
            .as_str()
            .try_into()
            .map_err(|_| BusError::Name(full.clone()))?;
        let pubsub = self
            .node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(T::TOPIC.max_subscribers)
            .max_nodes(MAX_NODES)
            .history_size(T::TOPIC.history)
            .subscriber_max_buffer_size(T::TOPIC.buffer.max(T::TOPIC.history))
            .open_or_create()
            .map_err(|e| BusError::Service {
                service: full.clone(),
                reason: format!("{e:?}"),
            })?;
        let event = self
            .node
            .service_builder(&name)
            .event()
            .max_listeners(MAX_LISTENERS)
            .max_notifiers(MAX_NOTIFIERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| BusError::Service {
                service: format!("{full} (event)"),
                reason: format!("{e:?}"),
            })?;
        Ok((full, pubsub, event))
    }

    /// A publisher for `T` on its topic.
    pub fn publisher<T: Message>(&self) -> Result<Publisher<T>, BusError> {
        let (service, pubsub, event) = self.services::<T>()?;
        let port_err = |port: &'static str, e: String| BusError::Port {
            port,
            service: service.clone(),
            reason: e,
        };
        let publisher = pubsub
            .publisher_builder()
            .create()
            .map_err(|e| port_err("publisher", format!("{e:?}")))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| port_err("notifier", format!("{e:?}")))?;
        Ok(Publisher {
            service: service.clone(),
            publisher,
            notifier,
        })
    }

    /// A subscriber for `T` on its topic.
    pub fn subscriber<T: Message>(&self) -> Result<Subscriber<T>, BusError> {
        let (service, pubsub, event) = self.services::<T>()?;
        let port_err = |port: &'static str, e: String| BusError::Port {
            port,
            service: service.clone(),
            reason: e,
        };
        let subscriber = pubsub
            .subscriber_builder()
            .create()
            .map_err(|e| port_err("subscriber", format!("{e:?}")))?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(|e| port_err("listener", format!("{e:?}")))?;
        Ok(Subscriber {
            service: service.clone(),
            subscriber,
            listener,
        })
    }
}

impl Bus {
    fn request_service<Q: Request>(&self) -> Result<(String, RequestFactory<Q>), BusError> {
        let full = format!("{}/{}", self.namespace, Q::SERVICE);
        let name: ServiceName = full
            .as_str()
            .try_into()
            .map_err(|_| BusError::Name(full.clone()))?;
        let svc = self
            .node
            .service_builder(&name)
            .request_response::<Q, Q::Response>()
            .max_servers(2)
            .max_clients(8)
            .max_nodes(MAX_NODES)
            .max_active_requests_per_client(4)
            .max_response_buffer_size(4)
            .open_or_create()
            .map_err(|e| BusError::Service {
                service: full.clone(),
                reason: format!("{e:?}"),
            })?;
        Ok((full, svc))
    }

    /// A server answering `Q` requests.
    pub fn server<Q: Request>(&self) -> Result<Server<Q>, BusError> {
        let (service, svc) = self.request_service::<Q>()?;
        let server = svc.server_builder().create().map_err(|e| BusError::Port {
            port: "server",
            service: service.clone(),
            reason: format!("{e:?}"),
        })?;
        Ok(Server { service, server })
    }

    /// A client sending `Q` requests.
    pub fn client<Q: Request>(&self) -> Result<Client<Q>, BusError> {
        let (service, svc) = self.request_service::<Q>()?;
        let client = svc.client_builder().create().map_err(|e| BusError::Port {
            port: "client",
            service: service.clone(),
            reason: format!("{e:?}"),
        })?;
        Ok(Client { service, client })
    }
}

/// Answers requests of type `Q`.
pub struct Server<Q: Request> {
    service: String,
    server: iceoryx2::port::server::Server<ipc::Service, Q, (), Q::Response, ()>,
}

impl<Q: Request> Debug for Server<Q> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Server")
            .field("service", &self.service)
            .finish()
    }
}

impl<Q: Request> Server<Q> {
    /// Answers every pending request with `handle`; returns how many were served.
    pub fn serve(&self, mut handle: impl FnMut(&Q) -> Q::Response) -> Result<usize, BusError> {
        let err = |e: String| BusError::Receive {
            service: self.service.clone(),
            reason: e,
        };
        let mut n = 0;
        while let Some(req) = self.server.receive().map_err(|e| err(format!("{e:?}")))? {
            let answer = handle(req.payload());
            req.send_copy(answer)
                .map_err(|e| err(format!("responding: {e:?}")))?;
            n += 1;
        }
        Ok(n)
    }
}

/// Sends requests of type `Q` and waits for the answer.
pub struct Client<Q: Request> {
    service: String,
    client: iceoryx2::port::client::Client<ipc::Service, Q, (), Q::Response, ()>,
}

impl<Q: Request> Debug for Client<Q> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client")
            .field("service", &self.service)
            .finish()
    }
}

impl<Q: Request> Client<Q> {
    /// Sends `req` and waits up to `timeout` for the answer. `Ok(None)`: no server
    /// answered in time.
    pub fn call(&self, req: &Q, timeout: Duration) -> Result<Option<Q::Response>, BusError> {
        use viwo_core::time::{Clock, MonotonicClock};
        let err = |e: String| BusError::Send {
            service: self.service.clone(),
            reason: e,
        };
        let pending = self
            .client
            .send_copy(*req)
            .map_err(|e| err(format!("{e:?}")))?;
        if pending.number_of_server_connections() == 0 {
            return Ok(None);
        }
        let clock = MonotonicClock::new();
        let end = clock.now_ns() + timeout.as_nanos() as u64;
        loop {
            if let Some(r) = pending.receive().map_err(|e| err(format!("{e:?}")))? {
                return Ok(Some(*r));
            }
            let now = clock.now_ns();
            if now >= end {
                return Ok(None);
            }
            // A one-shot command: a short poll costs nothing and needs no event service.
            clock.sleep_until_ns((now + 2_000_000).min(end));
        }
    }
}

/// The full service name of `topic` in `namespace`.
pub fn service_name(namespace: &str, topic: &Topic) -> String {
    format!("{namespace}/{}", topic.name)
}

/// Publishes `T` samples and wakes the subscribers.
pub struct Publisher<T: Message> {
    service: String,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
}

impl<T: Message> Debug for Publisher<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Publisher")
            .field("service", &self.service)
            .finish()
    }
}

impl<T: Message + Zeroable> Publisher<T> {
    /// Loans a sample, zero-fills it in place (never on the stack: frames are MBs), lets
    /// `fill` write it, sends it and notifies. The bytes `fill` writes are the only
    /// copy: subscribers read them where they are. Returns the subscribers reached.
    pub fn publish_in_place(&self, fill: impl FnOnce(&mut T)) -> Result<usize, BusError> {
        let send_err = |e: String| BusError::Send {
            service: self.service.clone(),
            reason: e,
        };
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| send_err(format!("{e:?}")))?;
        let slot: *mut T = sample.payload_mut().as_mut_ptr();
        // SAFETY: `slot` points to the loaned, properly aligned payload of type T that only
        // this sample owns. `Zeroable` guarantees all-zero bytes are a valid T, so after
        // `write_bytes` the memory holds an initialized T and a `&mut T` to it is sound.
        let sample = unsafe {
            std::ptr::write_bytes(slot, 0, 1);
            fill(&mut *slot);
            sample.assume_init()
        };
        let n = sample.send().map_err(|e| send_err(format!("{e:?}")))?;
        self.notifier
            .notify()
            .map_err(|e| send_err(format!("notify: {e:?}")))?;
        Ok(n)
    }
}

/// Types for which all-zero bytes are a valid value (plain numbers and arrays of them).
///
/// # Safety
/// Implement only for `#[repr(C)]` types whose every field is an integer, a float, a
/// `bool`-free array of those, or another `Zeroable` type.
pub unsafe trait Zeroable {}

// SAFETY: RgbdFrame and CameraInfo consist of integers, floats and arrays of them.
unsafe impl Zeroable for RgbdFrame {}
// SAFETY: as above.
unsafe impl Zeroable for CameraInfo {}

/// A heap allocation of a zeroed `T`, for the 2 MB frame types that must never be built
/// on the stack.
pub fn boxed_zeroed<T: Zeroable>() -> Box<T> {
    // (`Box::new_zeroed` would do, but needs Rust 1.92; the MSRV is 1.89.)
    let layout = std::alloc::Layout::new::<T>();
    if layout.size() == 0 {
        // SAFETY: a dangling, aligned pointer is the valid Box of a zero-sized type, and
        // `Zeroable` promises that the (empty) all-zero value is a valid `T`.
        return unsafe { Box::from_raw(std::ptr::NonNull::<T>::dangling().as_ptr()) };
    }
    // SAFETY: the layout has a non-zero size, as `alloc_zeroed` requires.
    let ptr = unsafe { std::alloc::alloc_zeroed(layout) }.cast::<T>();
    if ptr.is_null() {
        std::alloc::handle_alloc_error(layout);
    }
    // SAFETY: `ptr` is a fresh global-allocator allocation with `T`'s layout, zero-filled,
    // and `Zeroable` promises that all-zero bytes are a valid `T`; the Box takes ownership.
    unsafe { Box::from_raw(ptr) }
}

impl<T: Message + Copy> Publisher<T> {
    /// Writes `value` into a shared-memory sample, sends it and notifies the listeners.
    /// Returns the number of subscribers it reached.
    pub fn publish(&self, value: &T) -> Result<usize, BusError> {
        let send_err = |e: String| BusError::Send {
            service: self.service.clone(),
            reason: e,
        };
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| send_err(format!("{e:?}")))?;
        let sample = sample.write_payload(*value);
        let n = sample.send().map_err(|e| send_err(format!("{e:?}")))?;
        self.notifier
            .notify()
            .map_err(|e| send_err(format!("notify: {e:?}")))?;
        Ok(n)
    }
}

impl<T: Message> Publisher<T> {
    /// The service name.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Connects subscribers that appeared since the last send and hands them the
    /// topic's history. Publishers that send rarely (latched topics like `tf_static`)
    /// call this periodically; every send does it implicitly.
    pub fn update_connections(&self) -> Result<(), BusError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .map_err(|e| BusError::Send {
                service: self.service.clone(),
                reason: format!("update connections: {e:?}"),
            })?;
        // Wake late subscribers so they pick up the history.
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| BusError::Send {
                service: self.service.clone(),
                reason: format!("notify: {e:?}"),
            })
    }
}

/// Receives `T` samples; sleeps on the topic's event service between them.
pub struct Subscriber<T: Message> {
    service: String,
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
}

impl<T: Message> Debug for Subscriber<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Subscriber")
            .field("service", &self.service)
            .finish()
    }
}

/// A received sample, read in place in shared memory (derefs to `T`).
pub type Sample<T> = iceoryx2::sample::Sample<ipc::Service, T, ()>;

impl<T: Message + Copy> Subscriber<T> {
    /// The next queued sample, copied out, or `None`.
    pub fn recv(&self) -> Result<Option<T>, BusError> {
        Ok(self.recv_sample()?.map(|s| *s))
    }
}

impl<T: Message> Subscriber<T> {
    /// The next queued sample in place (no copy), or `None`. Holding it keeps its
    /// shared memory from being reused; drop it when done.
    pub fn recv_sample(&self) -> Result<Option<Sample<T>>, BusError> {
        self.subscriber.receive().map_err(|e| BusError::Receive {
            service: self.service.clone(),
            reason: format!("{e:?}"),
        })
    }

    /// Sleeps until a publisher notifies or `timeout` passes. Returns whether a
    /// notification arrived. Always drain with [`Subscriber::recv`] after waking: one
    /// notification may stand for several samples.
    pub fn wait(&self, timeout: Duration) -> Result<bool, BusError> {
        let n = self
            .listener
            .timed_wait(|_| {}, timeout)
            .map_err(|e| BusError::Receive {
                service: self.service.clone(),
                reason: format!("wait: {e:?}"),
            })?;
        Ok(n > 0)
    }

    /// Consumes pending notifications without blocking.
    pub fn clear_notifications(&self) -> Result<(), BusError> {
        self.listener
            .try_wait(|_| {})
            .map(|_| ())
            .map_err(|e| BusError::Receive {
                service: self.service.clone(),
                reason: format!("wait: {e:?}"),
            })
    }

    /// The service name.
    pub fn service(&self) -> &str {
        &self.service
    }
}

impl<T: Message> FileDescriptorBased for Subscriber<T> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl<T: Message> SynchronousMultiplexing for Subscriber<T> {}

/// A service found on the host, for `viwo topics`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceInfo {
    /// Full service name.
    pub service: String,
    /// Short topic name if it is a known viwo topic.
    pub topic: Option<&'static str>,
    /// Payload type name.
    pub type_name: String,
    /// Nodes attached to the service.
    pub nodes: usize,
}

/// Lists the publish-subscribe services in `namespace`.
pub fn list_services(namespace: &str) -> Result<Vec<ServiceInfo>, BusError> {
    init_iceoryx2_logging();
    let prefix = format!("{namespace}/");
    let mut out = Vec::new();
    ipc::Service::list(ipc_config()?, |details| {
        let name = details.static_details.name().as_str().to_string();
        if let (
            true,
            iceoryx2::service::static_config::messaging_pattern::MessagingPattern::PublishSubscribe(
                ps,
            ),
        ) = (
            name.starts_with(&prefix),
            details.static_details.messaging_pattern(),
        ) {
            let type_name = ps.message_type_details().payload.type_name().to_string();
            let short = &name[prefix.len()..];
            out.push(ServiceInfo {
                topic: topic_by_name(short).map(|t| t.name),
                service: name.clone(),
                type_name,
                nodes: details.dynamic_details.map(|d| d.nodes.len()).unwrap_or(0),
            });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::Service {
        service: format!("{namespace}/*"),
        reason: format!("listing failed: {e:?}"),
    })?;
    out.sort_by(|a, b| a.service.cmp(&b.service));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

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
