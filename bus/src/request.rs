//! Request-response services: commands that need an answer.

use std::fmt::Debug;
use std::time::Duration;

use iceoryx2::prelude::*;

use crate::{Bus, BusError, MAX_NODES, SimCommand, SimCommandAck};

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

type RequestFactory<Q> = iceoryx2::service::port_factory::request_response::PortFactory<
    ipc::Service,
    Q,
    (),
    <Q as Request>::Response,
    (),
>;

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
