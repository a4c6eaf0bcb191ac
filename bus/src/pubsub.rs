//! Publish-subscribe: publishers that wake their subscribers through an event service, subscribers that sleep on it.

use std::fmt::Debug;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;

use crate::{
    Bus, BusError, CameraInfo, MAX_LISTENERS, MAX_NODES, MAX_NOTIFIERS, MAX_PUBLISHERS, MapCloud,
    MapGrid, Message, RgbdFrame,
};

type PubSubFactory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

impl Bus {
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
// SAFETY: as above.
unsafe impl Zeroable for MapGrid {}
// SAFETY: as above.
unsafe impl Zeroable for MapCloud {}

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

    /// The newest queued sample in place, dropping the older ones (their memory goes
    /// back to the publisher at once), with how many were dropped: for consumers that
    /// only ever want the latest frame, grid or cloud.
    pub fn recv_newest(&self) -> Result<(Option<Sample<T>>, u64), BusError> {
        let mut newest = None;
        let mut skipped = 0;
        while let Some(s) = self.recv_sample()? {
            if newest.replace(s).is_some() {
                skipped += 1;
            }
        }
        Ok((newest, skipped))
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

/// Something a thread can sleep on until a publisher notifies: a [`Subscriber`] of any
/// topic. See [`wait_any`].
pub trait Wakeup {
    /// The listener's file descriptor (readable while notifications are pending).
    fn wakeup_fd(&self) -> i32;
    /// Consumes the pending notifications without blocking.
    fn clear(&self) -> Result<(), BusError>;
}

impl<T: Message> Wakeup for Subscriber<T> {
    fn wakeup_fd(&self) -> i32 {
        // SAFETY: the descriptor is only read here, to hand it to poll(2); the listener
        // owns it and outlives the call (it is borrowed for the whole wait).
        unsafe { self.listener.file_descriptor().native_handle() }
    }

    fn clear(&self) -> Result<(), BusError> {
        self.clear_notifications()
    }
}

/// Sleeps until any of `subs` is notified or `timeout` passes (one poll(2) on their
/// listeners), consumes the pending notifications of every one of them and returns
/// whether any was notified. A thread fed by several topics (the filter: IMU, encoders,
/// visual poses) then wakes on each, not only on its fastest one. Drain every
/// subscriber after waking: one notification may stand for several samples, and a
/// sample may come without its notification being seen here (it was consumed by the
/// clear of an earlier wake-up).
pub fn wait_any(subs: &[&dyn Wakeup], timeout: Duration) -> Result<bool, BusError> {
    const MAX: usize = 8;
    let mut fds = [libc::pollfd {
        fd: -1,
        events: 0,
        revents: 0,
    }; MAX];
    let n = subs.len();
    if n > MAX {
        return Err(BusError::Receive {
            service: "wait_any".into(),
            reason: format!("{n} subscribers, at most {MAX} can be waited on at once"),
        });
    }
    for (p, s) in fds.iter_mut().zip(subs) {
        p.fd = s.wakeup_fd();
        p.events = libc::POLLIN;
    }
    let ms = i32::try_from(timeout.as_millis()).unwrap_or(i32::MAX);
    // SAFETY: `fds` holds `n` initialized pollfd entries that live for the call.
    let r = unsafe { libc::poll(fds.as_mut_ptr(), n as libc::nfds_t, ms) };
    if r < 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(BusError::Receive {
                service: "wait_any".into(),
                reason: format!("poll: {e}"),
            });
        }
        return Ok(false);
    }
    for (p, s) in fds.iter().zip(subs) {
        if p.revents != 0 {
            s.clear()?;
        }
    }
    Ok(r > 0)
}

impl<T: Message> FileDescriptorBased for Subscriber<T> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl<T: Message> SynchronousMultiplexing for Subscriber<T> {}
