//! The simulated STM32 on a CAN bus: the same [`Stm32Model`] as on the pty
//! ([`crate::device`]), one classic CAN frame per catalog message, run in real time on a
//! SocketCAN interface (`vcan0` in the HIL VM) or on one end of a Unix datagram pair
//! (a point-to-point "bus" for machines whose kernel has no CAN).
//!
//! Faults ([`CanFault`]) are those of a CAN bus rather than a UART: random frame loss,
//! silence, and the error frames the host's CAN controller would report (CRC and other
//! protocol errors, bus-off followed by a restart). On a real bus those error frames are
//! produced by the host's own controller; on `vcan` nobody produces them, so the
//! simulator plays that part and writes them with the `CAN_ERR_FLAG` set, which the
//! kernel delivers to every socket whose error mask asks for them. Taking the interface
//! down and up is done from outside (`ip link set vcan0 down`), as on the robot.

use std::io;
use std::os::fd::{AsFd, OwnedFd};
use std::os::unix::net::UnixDatagram;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};
use std::thread::JoinHandle;
use std::time::Duration;

use firmware_protocol::stm32::Message;
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use socketcan::errors::{Location, ViolationTypes};
use socketcan::{CanError, CanErrorFrame, CanFrame, EmbeddedFrame, ErrorCause, Frame, Socket};
use viwo_core::time::Clock;

use crate::device::{Truth, TruthSink};
use crate::stm32::{Stm32Model, Stm32Output};

/// Bits of a classic CAN frame with 11-bit id and 8 data bytes, stuff bits included.
pub const FRAME_BITS: f64 = 130.0;

/// A socket that carries one Linux `struct can_frame` per datagram.
#[derive(Debug)]
pub struct CanPort {
    sock: socketcan::CanSocket,
    name: String,
}

impl CanPort {
    /// A raw CAN socket on `interface` (e.g. `vcan0`).
    ///
    /// # Errors
    ///
    /// The OS error, with the interface named; `EAFNOSUPPORT` means the kernel has no
    /// CAN support.
    pub fn open(interface: &str) -> io::Result<CanPort> {
        let sock = socketcan::CanSocket::open(interface).map_err(|e| {
            let hint = match e.raw_os_error() {
                Some(libc::EAFNOSUPPORT) => " (this kernel has no CAN support)",
                Some(libc::ENODEV) => " (no such interface: ip link add dev vcan0 type vcan)",
                _ => "",
            };
            io::Error::new(
                e.kind(),
                format!("simulated STM32: cannot open CAN interface {interface}: {e}{hint}"),
            )
        })?;
        sock.set_nonblocking(true)?;
        Ok(CanPort {
            sock,
            name: interface.to_string(),
        })
    }

    /// A point-to-point bus: the simulator's end and the fd for the host's driver.
    ///
    /// # Errors
    ///
    /// The OS error of `socketpair`.
    pub fn pair() -> io::Result<(CanPort, OwnedFd)> {
        let (a, b) = UnixDatagram::pair()?;
        let sock = socketcan::CanSocket::from(OwnedFd::from(a));
        sock.set_nonblocking(true)?;
        Ok((
            CanPort {
                sock,
                name: "can-pair".into(),
            },
            OwnedFd::from(b),
        ))
    }

    /// The interface name (or `can-pair`).
    pub fn name(&self) -> &str {
        &self.name
    }
}

/// A fault to inject into the simulated CAN device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CanFault {
    /// From now on lose each outgoing frame with this probability (0 = none).
    Loss(f64),
    /// Send nothing for this long (samples taken meanwhile are lost).
    Stall(Duration),
    /// Error frames as the host controller reports bus errors: `crc` CRC errors, then
    /// `other` stuff errors.
    BusErrors {
        /// CRC-sequence errors.
        crc: u32,
        /// Stuff-bit errors.
        other: u32,
    },
    /// The controller goes bus-off: a bus-off error frame, no frames for this long, then
    /// a "restarted" error frame and frames again (`restart-ms`).
    BusOff(Duration),
}

/// Counters of what the simulated CAN device did.
#[derive(Debug, Default)]
pub struct CanSimStats {
    /// Frames written to the bus.
    pub frames_sent: AtomicU64,
    /// Frames not sent (loss fault, stall, bus-off, write error).
    pub frames_lost: AtomicU64,
    /// EncoderSamples written.
    pub encoders_sent: AtomicU64,
    /// EncoderSamples not sent.
    pub encoders_lost: AtomicU64,
    /// Writes the kernel refused (interface down, queue full).
    pub write_errors: AtomicU64,
    /// Error frames injected.
    pub error_frames_sent: AtomicU64,
    /// Catalog frames received from the host.
    pub host_frames: AtomicU64,
    /// Host frames that were not catalog messages.
    pub host_errors: AtomicU64,
    /// WheelCommands received.
    pub commands_received: AtomicU64,
    /// WheelCommands whose TTL ran out (the wheels were stopped).
    pub commands_expired: AtomicU64,
    /// 1 while a WheelCommand is in force.
    pub command_active: AtomicU64,
}

impl CanSimStats {
    fn inc(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Relaxed);
    }

    /// Reads a counter.
    pub fn get(c: &AtomicU64) -> u64 {
        c.load(Ordering::Relaxed)
    }
}

/// Timing of the simulated bus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanSimOptions {
    /// Bus bitrate, bit/s (transmission time of each frame).
    pub bitrate: u32,
}

impl Default for CanSimOptions {
    fn default() -> Self {
        CanSimOptions { bitrate: 500_000 }
    }
}

/// A running simulated CAN device.
pub struct CanDeviceHandle {
    name: String,
    faults: Sender<CanFault>,
    stats: Arc<CanSimStats>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for CanDeviceHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CanDeviceHandle")
            .field("bus", &self.name)
            .finish()
    }
}

impl CanDeviceHandle {
    /// The bus (interface) name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Queues a fault (applied within ~20 ms).
    pub fn inject(&self, fault: CanFault) {
        // The device thread only stops when the handle is dropped.
        let _ = self.faults.send(fault);
    }

    /// The device's counters.
    pub fn stats(&self) -> &CanSimStats {
        &self.stats
    }

    /// Stops the device thread.
    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for CanDeviceHandle {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Starts `model` on `port`; `t0_ns` is the host time that is true time 0.
///
/// # Errors
///
/// The thread could not be spawned.
pub fn spawn_can_device(
    model: Stm32Model,
    port: CanPort,
    opts: CanSimOptions,
    clock: Arc<dyn Clock>,
    t0_ns: u64,
    seed: u64,
    truth: Option<TruthSink>,
) -> io::Result<CanDeviceHandle> {
    let (tx, rx) = channel();
    let stats = Arc::new(CanSimStats::default());
    let stop = Arc::new(AtomicBool::new(false));
    let name = port.name.clone();
    let pump = CanPump {
        model,
        port,
        opts,
        clock,
        t0_ns,
        rng: StdRng::seed_from_u64(seed ^ 0xca11_b05e),
        faults: rx,
        stats: stats.clone(),
        stop: stop.clone(),
        truth,
        last_write_ns: 0,
        loss: 0.0,
        silent_until_ns: 0,
        restart_at_ns: None,
        replies: std::collections::VecDeque::new(),
    };
    let thread = std::thread::Builder::new()
        .name("sim-stm32-can".into())
        .spawn(move || pump.run())?;
    Ok(CanDeviceHandle {
        name,
        faults: tx,
        stats,
        stop,
        thread: Some(thread),
    })
}

struct CanPump {
    model: Stm32Model,
    port: CanPort,
    opts: CanSimOptions,
    clock: Arc<dyn Clock>,
    t0_ns: u64,
    rng: StdRng,
    faults: Receiver<CanFault>,
    stats: Arc<CanSimStats>,
    stop: Arc<AtomicBool>,
    truth: Option<TruthSink>,
    last_write_ns: u64,
    loss: f64,
    silent_until_ns: u64,
    restart_at_ns: Option<u64>,
    /// Answers to the host waiting for their link delay: (host due time, message).
    replies: std::collections::VecDeque<(u64, Message)>,
}

/// Longest sleep between checks of the stop flag and the fault queue.
const MAX_WAIT_NS: u64 = 20_000_000;

impl CanPump {
    fn true_s(&self, host_ns: u64) -> f64 {
        host_ns.saturating_sub(self.t0_ns) as f64 * 1e-9
    }

    fn host_ns(&self, true_s: f64) -> u64 {
        self.t0_ns + (true_s.max(0.0) * 1e9) as u64
    }

    /// Sample instant → frame complete on the bus: firmware latency and jitter from the
    /// model's link settings, plus the frame's transmission time.
    fn frame_delay_s(&mut self) -> f64 {
        let link = self.model.config().link;
        link.delay_s(0, &mut self.rng) + FRAME_BITS / f64::from(self.opts.bitrate.max(1))
    }

    fn run(mut self) {
        while !self.stop.load(Ordering::Relaxed) {
            let t_sample = self.model.next_time_s();
            let delay = self.frame_delay_s();
            let due = self.host_ns(t_sample + delay).max(self.last_write_ns);
            if !self.wait_until(due) {
                break;
            }
            let (_t, out) = self.model.next_output();
            let (msg, truth) = match out {
                Stm32Output::Encoder(s) => (Message::EncoderSample(s.msg), Some(s)),
                Stm32Output::Other(m) => (m, None),
            };
            self.last_write_ns = due;
            let sent = self.send(&msg, truth.is_some());
            if let (Some(sink), Some(mut s)) = (self.truth.as_mut(), truth) {
                if sent {
                    s.t_wire_ns = self.clock.now_ns();
                }
                sink(&Truth::Wheel(s));
            }
            self.update_commands();
        }
    }

    fn update_commands(&mut self) {
        let t = self.true_s(self.clock.now_ns());
        let active = self.model.active_command(t).is_some();
        let (received, expired) = self.model.command_counts();
        self.stats
            .commands_received
            .store(received, Ordering::Relaxed);
        self.stats
            .commands_expired
            .store(expired, Ordering::Relaxed);
        self.stats
            .command_active
            .store(u64::from(active), Ordering::Relaxed);
    }

    fn write(&self, frame: &CanFrame) -> bool {
        match self.port.sock.write_frame(frame) {
            Ok(()) => true,
            Err(_) => {
                CanSimStats::inc(&self.stats.write_errors);
                false
            }
        }
    }

    /// Sends one message; whether it went out.
    fn send(&mut self, msg: &Message, encoder: bool) -> bool {
        let now = self.clock.now_ns();
        let lost = now < self.silent_until_ns
            || self.restart_at_ns.is_some()
            || (self.loss > 0.0 && self.rng.random::<f64>() < self.loss);
        let sent = !lost
            && match to_frame(msg) {
                Some(f) => self.write(&f),
                None => false,
            };
        if sent {
            CanSimStats::inc(&self.stats.frames_sent);
            if encoder {
                CanSimStats::inc(&self.stats.encoders_sent);
            }
        } else {
            CanSimStats::inc(&self.stats.frames_lost);
            if encoder {
                CanSimStats::inc(&self.stats.encoders_lost);
            }
        }
        sent
    }

    fn send_error(&mut self, cause: ErrorCause) {
        let frame = CanErrorFrame::from(CanError::new(cause));
        if self.write(&CanFrame::Error(frame)) {
            CanSimStats::inc(&self.stats.error_frames_sent);
        }
    }

    /// Waits until host time `due_ns`, serving host frames and faults meanwhile. Returns
    /// false when told to stop.
    fn wait_until(&mut self, due_ns: u64) -> bool {
        loop {
            if self.stop.load(Ordering::Relaxed) {
                return false;
            }
            self.handle_faults();
            let now = self.clock.now_ns();
            if let Some(at) = self.restart_at_ns
                && now >= at
            {
                self.restart_at_ns = None;
                self.send_error(ErrorCause::Restarted);
            }
            while let Some((at, _)) = self.replies.front()
                && *at <= now
            {
                if let Some((_, m)) = self.replies.pop_front() {
                    let silent = now < self.silent_until_ns || self.restart_at_ns.is_some();
                    match to_frame(&m) {
                        Some(f) if !silent => {
                            self.write(&f);
                        }
                        _ => CanSimStats::inc(&self.stats.frames_lost),
                    }
                }
            }
            if now >= due_ns {
                return true;
            }
            let next_reply = self.replies.front().map_or(u64::MAX, |r| r.0);
            let restart = self.restart_at_ns.unwrap_or(u64::MAX);
            let wake = due_ns.min(next_reply).min(restart).min(now + MAX_WAIT_NS);
            let ms = (wake - now).div_ceil(1_000_000).min(u64::from(u16::MAX)) as u16;
            let mut fds = [PollFd::new(self.port.sock.as_fd(), PollFlags::POLLIN)];
            let ready = poll(&mut fds, PollTimeout::from(ms)).unwrap_or(0);
            if ready > 0 {
                let readable = fds[0]
                    .revents()
                    .is_some_and(|r| r.intersects(PollFlags::POLLIN | PollFlags::POLLERR));
                if readable {
                    self.serve_host();
                } else {
                    // POLLHUP: the other end of a pair is gone; do not spin.
                    self.clock.sleep_until_ns(wake);
                }
            }
        }
    }

    fn serve_host(&mut self) {
        loop {
            match self.port.sock.read_frame() {
                Ok(CanFrame::Data(d)) if !d.is_extended() => {
                    let now = self.clock.now_ns();
                    let down_s = self.frame_delay_s();
                    let t = self.true_s(now) + down_s;
                    match Message::from_can((d.raw_id() & 0x7FF) as u16, d.data()) {
                        Ok(m) => {
                            CanSimStats::inc(&self.stats.host_frames);
                            if let Some(reply) = self.model.receive(&m, t) {
                                let up_s = self.frame_delay_s();
                                let due = now + ((down_s + up_s) * 1e9) as u64;
                                self.replies.push_back((due, reply));
                            }
                            self.update_commands();
                        }
                        Err(_) => {
                            CanSimStats::inc(&self.stats.host_errors);
                            self.model.count_rx_error();
                        }
                    }
                }
                // Extended, remote and error frames are not for the MCU.
                Ok(_) => {}
                // WouldBlock: all read. ENETDOWN (interface taken down) is reported once
                // per socket; the socket stays bound and works again when it is up.
                Err(_) => return,
            }
        }
    }

    fn handle_faults(&mut self) {
        loop {
            match self.faults.try_recv() {
                Ok(f) => self.apply(f),
                Err(TryRecvError::Empty) => return,
                Err(TryRecvError::Disconnected) => {
                    self.stop.store(true, Ordering::SeqCst);
                    return;
                }
            }
        }
    }

    fn apply(&mut self, f: CanFault) {
        let now = self.clock.now_ns();
        match f {
            CanFault::Loss(p) => self.loss = p.clamp(0.0, 1.0),
            CanFault::Stall(d) => self.silent_until_ns = now + d.as_nanos() as u64,
            CanFault::BusErrors { crc, other } => {
                for _ in 0..crc {
                    self.send_error(ErrorCause::Protocol {
                        types: ViolationTypes::empty(),
                        location: Location::CrcSequence,
                    });
                }
                for _ in 0..other {
                    self.send_error(ErrorCause::Protocol {
                        types: ViolationTypes::STUFF,
                        location: Location::DataSection,
                    });
                }
            }
            CanFault::BusOff(d) => {
                self.send_error(ErrorCause::BusOff);
                self.restart_at_ns = Some(now + d.as_nanos() as u64);
            }
        }
    }
}

/// A catalog message as a classic data frame.
fn to_frame(msg: &Message) -> Option<CanFrame> {
    let c = msg.to_can();
    socketcan::CanDataFrame::from_raw_id(u32::from(c.id), c.payload()).map(CanFrame::Data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::ScriptedPath;
    use crate::stm32::Stm32SimConfig;
    use viwo_core::time::MonotonicClock;

    #[test]
    fn the_pair_carries_encoder_frames_and_answers_pings() {
        let (port, host) = CanPort::pair().unwrap();
        let host = socketcan::CanSocket::from(host);
        host.set_read_timeout(Duration::from_secs(2)).unwrap();
        let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
        let model = Stm32Model::new(
            Stm32SimConfig::default(),
            Arc::new(ScriptedPath::default_loop()),
            1,
        );
        let t0 = clock.now_ns();
        let dev =
            spawn_can_device(model, port, CanSimOptions::default(), clock, t0, 2, None).unwrap();
        let ping = Message::TimePing(firmware_protocol::stm32::TimePing { seq: 5, host_t: 1 });
        host.write_frame(&to_frame(&ping).unwrap()).unwrap();
        let (mut encoders, mut pong) = (0, false);
        while encoders < 20 || !pong {
            let CanFrame::Data(d) = host.read_frame().unwrap() else {
                continue;
            };
            match Message::from_can(d.raw_id() as u16, d.data()).unwrap() {
                Message::EncoderSample(_) => encoders += 1,
                Message::TimePong(p) => {
                    assert_eq!(p.seq, 5);
                    pong = true;
                }
                _ => {}
            }
        }
        assert_eq!(CanSimStats::get(&dev.stats().host_frames), 1);
    }
}
