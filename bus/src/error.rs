//! The bus's errors.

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
