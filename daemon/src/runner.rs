//! How every component of viwod runs: one thread each, built inside that thread (an
//! iceoryx2 port is not `Send`), driven `start` → `process`* → `stop` by [`drive`], its
//! liveness kept in process memory for the supervisor.
//!
//! This module imports nothing else of the daemon: the wiring in `run.rs` hands it
//! closures (the `[realtime]` settings of a thread, the build of a component) and gets
//! back a [`Running`] thread or the [`StartError`] that stopped the build.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use viwo_bus::{
    Bus, BusError, DeviceHealth, FixedName, Message, Publisher, ThreadHealth, ThreadState,
};
use viwo_core::component::{Component, Progress};
use viwo_core::time::Clock;
use viwo_drivers::Outputs;

/// Why the daemon could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The bus could not be opened.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The simulator could not be started.
    #[error("cannot start the simulated devices in {dir}: {source}")]
    Sim {
        /// The runtime directory.
        dir: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The configuration cannot be used as it is (a check the loader could not make).
    #[error("configuration: {0}")]
    Config(#[from] viwo_core::ConfigProblem),
    /// A thread could not be spawned.
    #[error("cannot start thread {name}: {source}")]
    Thread {
        /// The thread.
        name: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A component (a driver, the filter, the SLAM, the recorder) could not be built.
    #[error("{device}: {message}")]
    Device {
        /// The component.
        device: &'static str,
        /// What went wrong.
        message: String,
    },
}

/// Fault injection for tests of the watchdog: the named thread stops processing (and
/// reporting) after the given time, as a thread stuck in a driver call would.
#[derive(Debug, Clone)]
pub struct DebugHang {
    /// Component name (`imu`, `wheel`).
    pub thread: String,
    /// When, after the thread started.
    pub after: Duration,
}

/// A thread's liveness as the supervisor sees it: written by the thread itself, in
/// process memory, so nothing on the bus can keep the watchdog fed for a hung thread.
#[derive(Debug)]
pub struct Liveness {
    beat_ns: AtomicU64,
    running: AtomicBool,
    ended: AtomicBool,
}

impl Liveness {
    /// A liveness whose last beat is `now_ns` (a thread that is starting).
    pub fn new(now_ns: u64) -> Self {
        Liveness {
            beat_ns: AtomicU64::new(now_ns),
            running: AtomicBool::new(false),
            ended: AtomicBool::new(false),
        }
    }

    /// The thread has started (its component's `start` returned) and entered its loop.
    pub fn set_running(&self) {
        self.running.store(true, Ordering::Release);
    }

    /// Whether the thread has entered its loop (it may have ended since).
    pub fn is_running(&self) -> bool {
        self.running.load(Ordering::Acquire)
    }

    /// The thread made progress through its loop at host time `now_ns`.
    pub fn beat(&self, now_ns: u64) {
        self.beat_ns.store(now_ns, Ordering::Relaxed);
    }

    /// The thread has ended (returned or panicked).
    pub fn end(&self) {
        self.ended.store(true, Ordering::Release);
    }

    /// Host time of the last beat.
    pub fn last_beat_ns(&self) -> u64 {
        self.beat_ns.load(Ordering::Relaxed)
    }

    /// Whether the thread has ended.
    pub fn has_ended(&self) -> bool {
        self.ended.load(Ordering::Acquire)
    }
}

/// Marks the liveness ended when the thread leaves, by return or by panic.
struct EndOnDrop(Arc<Liveness>);

impl Drop for EndOnDrop {
    fn drop(&mut self) {
        self.0.end();
    }
}

/// A component's thread.
#[derive(Debug)]
pub struct Running {
    /// The component's short name (`imu`, `wheel`, `fusion`, ...).
    pub name: &'static str,
    /// Its thread.
    pub handle: JoinHandle<()>,
    /// Its liveness.
    pub liveness: Arc<Liveness>,
}

/// Publishes a driver's outputs on the bus.
pub struct BusOutputs<T: Message + Copy> {
    samples: Publisher<T>,
    health: Publisher<DeviceHealth>,
    errors: u64,
}

impl<T: Message + Copy> BusOutputs<T> {
    /// The sample and health publishers of one driver.
    ///
    /// # Errors
    ///
    /// The bus error of a publisher that cannot be created.
    pub fn new(bus: &Bus) -> Result<Self, BusError> {
        Ok(BusOutputs {
            samples: bus.publisher::<T>()?,
            health: bus.publisher::<DeviceHealth>()?,
            errors: 0,
        })
    }

    fn failed(&mut self, e: BusError) {
        self.errors += 1;
        if self.errors == 1 || self.errors.is_power_of_two() {
            tracing::error!(error = %e, count = self.errors, "publishing failed");
        }
    }
}

impl<T: Message + Copy> Outputs<T> for BusOutputs<T> {
    fn sample(&mut self, s: &T) {
        if let Err(e) = self.samples.publish(s) {
            self.failed(e);
        }
    }
    fn health(&mut self, h: &DeviceHealth) {
        if let Err(e) = self.health.publish(h) {
            self.failed(e);
        }
    }
}

/// Runs a component until `stop` is set: liveness on every pass, thread health on the
/// bus once a second (for `viwo status`), start errors retried unless fatal.
pub fn drive<C: Component>(
    mut c: C,
    bus: &Bus,
    clock: &dyn Clock,
    stop: &AtomicBool,
    hang: Option<&DebugHang>,
    liveness: &Liveness,
) {
    let name = c.name().to_string();
    let span = tracing::info_span!("component", name = name.as_str());
    let _enter = span.enter();
    let reporter = bus.publisher::<ThreadHealth>();
    if let Err(e) = &reporter {
        tracing::warn!(error = %e, "thread health will not be published");
    }
    let mut th = ThreadHealth {
        name: FixedName::new(&name),
        ..Default::default()
    };
    let report = |th: &mut ThreadHealth, state: ThreadState| {
        th.t_host_ns = clock.now_ns();
        th.state = state as u8;
        if let Ok(p) = &reporter
            && let Err(e) = p.publish(th)
        {
            tracing::debug!(error = %e, "thread health");
        }
    };
    report(&mut th, ThreadState::Starting);
    liveness.beat(clock.now_ns());
    if let Err(e) = c.start() {
        if c.is_fatal(&e) {
            tracing::error!(error = %e, "start failed");
            c.stop();
            report(&mut th, ThreadState::Failed);
            return;
        }
        // e.g. a camera not plugged in yet: `process` retries with backoff
        tracing::warn!(error = %e, "not available at start; retrying");
    }
    let t0 = clock.now_ns();
    liveness.beat(t0);
    liveness.set_running();
    let hang_at = hang
        .filter(|h| h.thread == name)
        .map(|h| t0 + h.after.as_nanos() as u64);
    let mut next_report = t0;
    let mut failed = false;
    while !stop.load(Ordering::Relaxed) {
        th.iterations += 1;
        match c.process() {
            Ok(Progress::Worked) => th.worked += 1,
            Ok(Progress::Idle) => {}
            Err(e) => {
                th.errors += 1;
                if c.is_fatal(&e) {
                    tracing::error!(error = %e, "stopping after a fatal error");
                    failed = true;
                    break;
                }
                tracing::warn!(error = %e, "processing error");
            }
        }
        let now = clock.now_ns();
        liveness.beat(now);
        if now >= next_report {
            next_report = now + 1_000_000_000;
            report(&mut th, ThreadState::Running);
        }
        if hang_at.is_some_and(|t| now >= t) {
            tracing::warn!("debug hang injected: this thread stops processing and reporting");
            while !stop.load(Ordering::Relaxed) {
                clock.sleep_until_ns(clock.now_ns() + 50_000_000);
            }
        }
    }
    c.stop();
    report(
        &mut th,
        if failed {
            ThreadState::Failed
        } else {
            ThreadState::Stopped
        },
    );
}

/// What a component's build gets: the thread's own bus node and the clock.
pub struct Ctx<'a> {
    /// The thread's bus node (named after the thread).
    pub bus: &'a Bus,
    /// The host clock.
    pub clock: &'a Arc<dyn Clock>,
}

/// Starts components on their threads, all alike.
#[derive(Clone)]
pub struct Spawner {
    namespace: String,
    clock: Arc<dyn Clock>,
    stop: Arc<AtomicBool>,
    hang: Option<DebugHang>,
    /// Applies a thread's `[realtime]` settings, given its key, first thing in the thread.
    realtime: Arc<dyn Fn(&'static str) + Send + Sync>,
}

impl std::fmt::Debug for Spawner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Spawner")
            .field("namespace", &self.namespace)
            .field("hang", &self.hang)
            .finish_non_exhaustive()
    }
}

impl Spawner {
    /// Components on the bus `namespace`, stopped by `stop`; `realtime(key)` is called
    /// at the start of each thread spawned with a realtime key.
    pub fn new(
        namespace: &str,
        clock: Arc<dyn Clock>,
        stop: Arc<AtomicBool>,
        hang: Option<DebugHang>,
        realtime: impl Fn(&'static str) + Send + Sync + 'static,
    ) -> Self {
        Spawner {
            namespace: namespace.to_string(),
            clock,
            stop,
            hang,
            realtime: Arc::new(realtime),
        }
    }

    /// The host clock the components run on.
    pub fn clock(&self) -> &Arc<dyn Clock> {
        &self.clock
    }

    /// The same spawner with another stop flag (the recorder stops after the others).
    pub fn with_stop(&self, stop: Arc<AtomicBool>) -> Self {
        Spawner {
            stop,
            ..self.clone()
        }
    }

    /// Spawns thread `viwod-{name}`: applies the `[realtime]` settings of
    /// `realtime_key` (none for a thread that must never take a core from the readers),
    /// opens the thread's bus node, builds the component with `build` and drives it.
    /// Returns once the build has finished, so a component that cannot be built stops
    /// the start with its own reason.
    ///
    /// # Errors
    ///
    /// [`StartError::Thread`] when the thread cannot be spawned, [`StartError::Device`]
    /// with the build's (or the bus's) message when the component cannot be built.
    pub fn spawn_component<C, B>(
        &self,
        name: &'static str,
        realtime_key: Option<&'static str>,
        build: B,
    ) -> Result<Running, StartError>
    where
        C: Component,
        B: FnOnce(Ctx<'_>) -> Result<C, String> + Send + 'static,
    {
        let thread = format!("viwod-{name}");
        let liveness = Arc::new(Liveness::new(self.clock.now_ns()));
        let (built_tx, built_rx) = std::sync::mpsc::sync_channel::<Result<(), String>>(1);
        let me = self.clone();
        let live = liveness.clone();
        let node = thread.clone();
        let handle = std::thread::Builder::new()
            .name(thread.clone())
            .spawn(move || {
                let _ended = EndOnDrop(live.clone());
                if let Some(key) = realtime_key {
                    (me.realtime)(key);
                }
                let bus = match Bus::open(&node, &me.namespace) {
                    Ok(b) => b,
                    Err(e) => {
                        let _ = built_tx.send(Err(format!("cannot open the bus: {e}")));
                        return;
                    }
                };
                let built = build(Ctx {
                    bus: &bus,
                    clock: &me.clock,
                });
                let component = match built {
                    Ok(c) => {
                        let _ = built_tx.send(Ok(()));
                        c
                    }
                    Err(e) => {
                        let _ = built_tx.send(Err(e));
                        return;
                    }
                };
                drive(
                    component,
                    &bus,
                    &*me.clock,
                    &me.stop,
                    me.hang.as_ref(),
                    &live,
                );
            })
            .map_err(|source| StartError::Thread {
                name: thread.clone(),
                source,
            })?;
        match built_rx.recv() {
            Ok(Ok(())) => Ok(Running {
                name,
                handle,
                liveness,
            }),
            Ok(Err(message)) => {
                let _ = handle.join();
                Err(StartError::Device {
                    device: name,
                    message,
                })
            }
            // The build panicked: its message is on stderr.
            Err(_) => {
                let _ = handle.join();
                Err(StartError::Device {
                    device: name,
                    message: "the component's build panicked".into(),
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("never")]
    struct Never;

    struct Counts(u32);

    impl Component for Counts {
        type Error = Never;
        fn name(&self) -> &str {
            "counts"
        }
        fn start(&mut self) -> Result<(), Never> {
            Ok(())
        }
        fn process(&mut self) -> Result<Progress, Never> {
            self.0 += 1;
            std::thread::sleep(Duration::from_millis(1));
            Ok(Progress::Worked)
        }
        fn stop(&mut self) {}
    }

    fn spawner(ns: &str, stop: &Arc<AtomicBool>) -> Spawner {
        let clock: Arc<dyn Clock> = Arc::new(viwo_core::time::MonotonicClock::new());
        Spawner::new(ns, clock, stop.clone(), None, |_| {})
    }

    #[test]
    fn a_build_error_comes_back_as_the_start_error_with_its_reason() {
        let stop = Arc::new(AtomicBool::new(false));
        let ns = format!("runner-test-{}", std::process::id());
        let err = spawner(&ns, &stop)
            .spawn_component("imu", None, |_| -> Result<Counts, String> {
                Err("port /dev/ttyUSB9: no such device".into())
            })
            .unwrap_err();
        assert_eq!(err.to_string(), "imu: port /dev/ttyUSB9: no such device");
    }

    #[test]
    fn a_running_component_beats_and_its_liveness_ends_with_the_thread() {
        let stop = Arc::new(AtomicBool::new(false));
        let ns = format!("runner-test-live-{}", std::process::id());
        let r = spawner(&ns, &stop)
            .spawn_component("counts", None, |_| Ok(Counts(0)))
            .unwrap();
        assert_eq!(r.handle.thread().name(), Some("viwod-counts"));
        let first = r.liveness.last_beat_ns();
        let mut later = first;
        for _ in 0..200 {
            std::thread::sleep(Duration::from_millis(5));
            later = r.liveness.last_beat_ns();
            if later > first {
                break;
            }
        }
        assert!(later > first, "the thread's liveness did not advance");
        assert!(!r.liveness.has_ended());
        stop.store(true, Ordering::SeqCst);
        r.handle.join().unwrap();
        assert!(r.liveness.has_ended());
    }
}
