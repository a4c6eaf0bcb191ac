//! The services on the host, for `viwo topics`.

use iceoryx2::prelude::*;

use crate::{BusError, init_iceoryx2_logging, ipc_config, topic_by_name};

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
