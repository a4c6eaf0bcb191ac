//! A scripted device: a [`Connector`] and [`Transport`] that play a list of [`Step`]s
//! on a stepping [`SimClock`], so stalls, hang-ups, failed opens and the backoff between
//! them happen at exact, repeatable times in a single-threaded test (or a fuzz target),
//! with no pty, socket or thread.
//!
//! A read takes what the script holds within its timeout and moves the clock by the
//! time that passed: a [`Step::Data`] `dt_ns` after the previous step arrives `dt_ns`
//! later (a read whose timeout ends first returns nothing and leaves the rest of the
//! wait for the next read), a [`Step::Quiet`] is silence, a [`Step::Unplug`] fails the
//! read like a hang-up and makes the next opens fail. After the last step the device is
//! silent. The [`Link`](crate::link::Link)'s own waits between open attempts move a
//! stepping clock forward instead of blocking.

use std::collections::VecDeque;
use std::io;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use viwo_core::time::{Clock, SimClock};

use crate::transport::{Connector, Transport, Unit};

/// One step of a script.
#[derive(Debug, Clone, PartialEq)]
pub enum Step<T> {
    /// `items` arrive `dt_ns` after the previous step (a read takes as many as fit its
    /// buffer; the rest follows at once).
    Data {
        /// Time since the previous step, ns.
        dt_ns: u64,
        /// What arrives.
        items: Vec<T>,
    },
    /// Nothing arrives for `dt_ns`.
    Quiet {
        /// How long, ns.
        dt_ns: u64,
    },
    /// The device is unplugged: the read fails, and the next `failed_opens` open
    /// attempts fail too.
    Unplug {
        /// Opens that fail after the unplug.
        failed_opens: u32,
    },
}

#[derive(Debug)]
struct Script<T> {
    steps: VecDeque<Step<T>>,
    failed_opens: u32,
    open_attempts: Vec<u64>,
    written: Vec<T>,
}

/// Opens [`ScriptedTransport`]s that share one script.
#[derive(Debug, Clone)]
pub struct ScriptedConnector<T> {
    script: Arc<Mutex<Script<T>>>,
    clock: SimClock,
    port: String,
}

fn lock<T>(s: &Mutex<Script<T>>) -> MutexGuard<'_, Script<T>> {
    // A test that panicked while holding the lock leaves a script that is still valid.
    s.lock().unwrap_or_else(|p| p.into_inner())
}

impl<T: Unit> ScriptedConnector<T> {
    /// A device named `port` playing `steps` on `clock` (make it with
    /// [`SimClock::stepping`]; a waiting clock would block the link's backoff).
    pub fn new(port: &str, clock: SimClock, steps: Vec<Step<T>>) -> Self {
        ScriptedConnector {
            script: Arc::new(Mutex::new(Script {
                steps: steps.into(),
                failed_opens: 0,
                open_attempts: Vec::new(),
                written: Vec::new(),
            })),
            clock,
            port: port.to_string(),
        }
    }

    /// The first `n` open attempts fail (a device not plugged in at start-up).
    pub fn absent_for(self, n: u32) -> Self {
        lock(&self.script).failed_opens = n;
        self
    }

    /// Host times of every open attempt so far, ns.
    pub fn open_attempts(&self) -> Vec<u64> {
        lock(&self.script).open_attempts.clone()
    }

    /// Everything the driver wrote.
    pub fn written(&self) -> Vec<T> {
        lock(&self.script).written.clone()
    }

    /// Whether every step was played.
    pub fn done(&self) -> bool {
        lock(&self.script).steps.is_empty()
    }
}

impl<T: Unit> Connector for ScriptedConnector<T> {
    type Transport = ScriptedTransport<T>;

    fn connect(&mut self) -> io::Result<ScriptedTransport<T>> {
        let mut s = lock(&self.script);
        s.open_attempts.push(self.clock.now_ns());
        if s.failed_opens > 0 {
            s.failed_opens -= 1;
            return Err(io::Error::new(
                io::ErrorKind::NotFound,
                format!("cannot open {}: no such device (scripted)", self.port),
            ));
        }
        Ok(ScriptedTransport {
            script: self.script.clone(),
            clock: self.clock.clone(),
        })
    }

    fn port(&self) -> &str {
        &self.port
    }
}

/// The open device of a [`ScriptedConnector`].
#[derive(Debug)]
pub struct ScriptedTransport<T> {
    script: Arc<Mutex<Script<T>>>,
    clock: SimClock,
}

impl<T: Unit> Transport for ScriptedTransport<T> {
    type Item = T;

    fn read(&mut self, buf: &mut [T], timeout: Duration) -> io::Result<usize> {
        let mut s = lock(&self.script);
        let mut budget = u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX);
        loop {
            match s.steps.front_mut() {
                None => {
                    self.clock.advance_ns(budget);
                    return Ok(0);
                }
                Some(Step::Quiet { dt_ns }) | Some(Step::Data { dt_ns, .. }) if *dt_ns > budget => {
                    *dt_ns -= budget;
                    self.clock.advance_ns(budget);
                    return Ok(0);
                }
                Some(Step::Quiet { dt_ns }) => {
                    budget -= *dt_ns;
                    self.clock.advance_ns(*dt_ns);
                    s.steps.pop_front();
                }
                Some(Step::Data { dt_ns, items }) => {
                    self.clock.advance_ns(*dt_ns);
                    *dt_ns = 0;
                    let n = items.len().min(buf.len());
                    buf[..n].copy_from_slice(&items[..n]);
                    items.drain(..n);
                    if items.is_empty() {
                        s.steps.pop_front();
                    }
                    return Ok(n);
                }
                Some(&mut Step::Unplug { failed_opens }) => {
                    s.steps.pop_front();
                    s.failed_opens = failed_opens;
                    return Err(io::Error::new(
                        io::ErrorKind::BrokenPipe,
                        "device unplugged (scripted)",
                    ));
                }
            }
        }
    }

    fn write_all(&mut self, data: &[T]) -> io::Result<()> {
        lock(&self.script).written.extend_from_slice(data);
        Ok(())
    }
}
