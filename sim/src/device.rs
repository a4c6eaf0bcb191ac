//! Running a simulated device in real time on a pty: one thread per device sends each
//! frame when its link delay has passed, answers the host, and injects faults on command.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};
use std::thread::JoinHandle;
use std::time::Duration;

use firmware_protocol::hi226::{self, ImuSol};
use firmware_protocol::stm32::{self, serial};
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::os::fd::AsFd;
use viwo_core::time::Clock;

use crate::imu::{Hi226Model, ImuSimSample};
use crate::link::LinkConfig;
use crate::pty::{Pty, point_symlink};
use crate::stm32::{Stm32Model, Stm32Output, WheelSimSample};

/// A fault to inject into a running simulated device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// Write this many random bytes before the next frame.
    Garbage(u32),
    /// Corrupt the CRC of the next frame.
    BadCrc,
    /// Drop one byte from the middle of the next frame.
    DropByte,
    /// Send nothing for this long (samples taken meanwhile are lost).
    Stall(Duration),
    /// Close the pty and remove the stable path.
    Unplug,
    /// Create a new pty and point the stable path at it.
    Replug,
    /// Unplug, wait, replug.
    UnplugFor(Duration),
    /// Wheels spin `factor` times faster than the ground moves for `duration`
    /// (STM32 only).
    WheelSlip {
        /// Slip factor (1.3 = 30 % faster).
        factor: f64,
        /// How long.
        duration: Duration,
    },
}

/// Counters of what a simulated device did (for tests and the status line).
#[derive(Debug, Default)]
pub struct SimStats {
    /// Frames handed to the pty.
    pub frames_sent: AtomicU64,
    /// Frames not sent (stall, unplugged, pty buffer full).
    pub frames_lost: AtomicU64,
    /// Bytes written.
    pub bytes_sent: AtomicU64,
    /// Garbage bursts injected.
    pub garbage: AtomicU64,
    /// Frames sent with a corrupted CRC.
    pub bad_crc: AtomicU64,
    /// Frames sent with a byte missing.
    pub dropped_bytes: AtomicU64,
    /// Stalls injected.
    pub stalls: AtomicU64,
    /// Unplug events.
    pub unplugs: AtomicU64,
    /// Replug events.
    pub replugs: AtomicU64,
    /// Frames received from the host.
    pub host_frames: AtomicU64,
    /// Host frames that failed to decode.
    pub host_errors: AtomicU64,
}

impl SimStats {
    fn inc(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Relaxed);
    }

    /// Reads a counter.
    pub fn get(c: &AtomicU64) -> u64 {
        c.load(Ordering::Relaxed)
    }
}

/// Ground truth of one sample, for tests that compare what the driver published with
/// what the device measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Truth {
    /// An IMU sample.
    Imu(ImuSimSample),
    /// An encoder sample.
    Wheel(WheelSimSample),
}

impl Truth {
    /// Host time the sample's frame left the device, ns (0: not sent).
    pub fn t_wire_ns(&self) -> u64 {
        match self {
            Truth::Imu(s) => s.t_wire_ns,
            Truth::Wheel(w) => w.t_wire_ns,
        }
    }

    /// Sets [`Truth::t_wire_ns`].
    pub fn set_wire_ns(&mut self, ns: u64) {
        match self {
            Truth::Imu(s) => s.t_wire_ns = ns,
            Truth::Wheel(w) => w.t_wire_ns = ns,
        }
    }
}

/// Receives every sample's ground truth, right after its frame was sent (called on the
/// device thread; keep it cheap).
pub type TruthSink = Box<dyn FnMut(&Truth) + Send>;

/// A device model the pump can drive.
pub trait DeviceModel: Send + 'static {
    /// Short name (`imu`, `stm32`).
    fn name(&self) -> &'static str;
    /// True time of the next outgoing frame, s.
    fn next_time_s(&self) -> f64;
    /// Encodes the next frame into `out` (empty on entry). `bad_crc` asks for a corrupted
    /// checksum. Returns the sample's truth, if the frame is a sample.
    fn emit(&mut self, out: &mut Vec<u8>, bad_crc: bool) -> Option<Truth>;
    /// Bytes from the host arrived at true time `t_s`; replies go to `reply`.
    fn on_host_bytes(&mut self, bytes: &[u8], t_s: f64, reply: &mut Vec<u8>, stats: &SimStats);
    /// Link timing.
    fn link(&self) -> LinkConfig;
    /// A fault only this kind of device understands.
    fn special_fault(&mut self, _fault: Fault, _now_s: f64) {}
}

impl DeviceModel for Hi226Model {
    fn name(&self) -> &'static str {
        "imu"
    }
    fn next_time_s(&self) -> f64 {
        Hi226Model::next_time_s(self)
    }
    fn emit(&mut self, out: &mut Vec<u8>, bad_crc: bool) -> Option<Truth> {
        let s = self.next_sample();
        out.resize(hi226::IMUSOL_FRAME_LEN, 0);
        let n = encode_imusol(&s.sol, out);
        out.truncate(n);
        if bad_crc && out.len() >= hi226::HEADER_LEN {
            out[4] ^= 0x5A;
            out[5] ^= 0x01;
        }
        Some(Truth::Imu(s))
    }
    fn on_host_bytes(&mut self, _bytes: &[u8], _t_s: f64, _reply: &mut Vec<u8>, _st: &SimStats) {
        // AT configuration commands are accepted silently (configuring is optional).
    }
    fn link(&self) -> LinkConfig {
        self.config().link
    }
}

fn encode_imusol(sol: &ImuSol, out: &mut [u8]) -> usize {
    // The buffer is sized for the frame; a failure would be a programming error.
    sol.encode_frame(out).unwrap_or(0)
}

/// The STM32 model plus its host-side decoder.
pub struct Stm32Device {
    model: Stm32Model,
    decoder: serial::Decoder,
}

impl Stm32Device {
    /// Wraps a model.
    pub fn new(model: Stm32Model) -> Self {
        Stm32Device {
            model,
            decoder: serial::Decoder::new(),
        }
    }
}

impl DeviceModel for Stm32Device {
    fn name(&self) -> &'static str {
        "stm32"
    }
    fn next_time_s(&self) -> f64 {
        self.model.next_time_s()
    }
    fn emit(&mut self, out: &mut Vec<u8>, bad_crc: bool) -> Option<Truth> {
        let (_t, o) = self.model.next_output();
        let (msg, truth) = match o {
            Stm32Output::Encoder(s) => (stm32::Message::EncoderSample(s.msg), Some(s)),
            Stm32Output::Other(m) => (m, None),
        };
        out.resize(serial::MAX_ENCODED_LEN, 0);
        let n = if bad_crc {
            // Encode the frame with a checksum that does not match.
            let can = msg.to_can();
            encode_with_bad_crc(can.id, &can.data[..usize::from(can.len)], out)
        } else {
            serial::encode(&msg, out).unwrap_or(0)
        };
        out.truncate(n);
        truth.map(Truth::Wheel)
    }
    fn on_host_bytes(&mut self, bytes: &[u8], t_s: f64, reply: &mut Vec<u8>, stats: &SimStats) {
        let model = &mut self.model;
        self.decoder.push(bytes, |ev| match ev {
            serial::Event::Message(m) => {
                SimStats::inc(&stats.host_frames);
                if let Some(r) = model.receive(&m, t_s) {
                    let start = reply.len();
                    reply.resize(start + serial::MAX_ENCODED_LEN, 0);
                    let n = serial::encode(&r, &mut reply[start..]).unwrap_or(0);
                    reply.truncate(start + n);
                }
            }
            serial::Event::Error(_) => {
                SimStats::inc(&stats.host_errors);
                model.count_rx_error();
            }
        });
    }
    fn link(&self) -> LinkConfig {
        self.model.config().link
    }
    fn special_fault(&mut self, fault: Fault, now_s: f64) {
        if let Fault::WheelSlip { factor, duration } = fault {
            self.model
                .inject_slip(now_s, now_s + duration.as_secs_f64(), factor);
        }
    }
}

/// Serial frame with a wrong CRC: the real envelope with the checksum bits flipped.
fn encode_with_bad_crc(id: u16, data: &[u8], out: &mut [u8]) -> usize {
    let mut raw = [0u8; 16];
    raw[0..2].copy_from_slice(&id.to_le_bytes());
    raw[2] = data.len() as u8;
    raw[3..3 + data.len()].copy_from_slice(data);
    let crc = firmware_protocol::crc::crc16_ccitt_false(&raw[..3 + data.len()]) ^ 0xA5A5;
    raw[3 + data.len()..5 + data.len()].copy_from_slice(&crc.to_le_bytes());
    let n = match firmware_protocol::cobs::encode(&raw[..5 + data.len()], out) {
        Ok(n) => n,
        Err(_) => return 0,
    };
    if n < out.len() {
        out[n] = 0;
        n + 1
    } else {
        0
    }
}

/// A running simulated device.
pub struct DeviceHandle {
    name: &'static str,
    path: PathBuf,
    faults: Sender<Fault>,
    stats: Arc<SimStats>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for DeviceHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DeviceHandle")
            .field("name", &self.name)
            .field("path", &self.path)
            .finish()
    }
}

impl DeviceHandle {
    /// The stable path the driver should open.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Device name.
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// Queues a fault (applied within ~20 ms).
    pub fn inject(&self, fault: Fault) {
        // The device thread only stops when the handle is dropped.
        let _ = self.faults.send(fault);
    }

    /// The device's counters.
    pub fn stats(&self) -> &SimStats {
        &self.stats
    }

    /// Stops the device thread and removes its path.
    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = std::fs::remove_file(&self.path);
    }
}

impl Drop for DeviceHandle {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Starts `model` on a new pty reachable at `path` (a symlink that is created/replaced).
/// `t0_ns` is the host time that is true time 0 of the simulation.
pub fn spawn_device<M: DeviceModel>(
    model: M,
    path: &Path,
    clock: Arc<dyn Clock>,
    t0_ns: u64,
    seed: u64,
    truth: Option<TruthSink>,
) -> std::io::Result<DeviceHandle> {
    let pty = Pty::open()?;
    point_symlink(path, pty.slave_path())?;
    let (tx, rx) = channel();
    let stats = Arc::new(SimStats::default());
    let stop = Arc::new(AtomicBool::new(false));
    let name = model.name();
    let pump = Pump {
        model,
        pty: Some(pty),
        path: path.to_path_buf(),
        clock,
        t0_ns,
        rng: StdRng::seed_from_u64(seed ^ 0x5eed_11a7),
        faults: rx,
        stats: stats.clone(),
        stop: stop.clone(),
        truth,
        last_write_ns: 0,
        replies: std::collections::VecDeque::new(),
        pending: Pending::default(),
        stall_until_ns: 0,
        replug_at_ns: None,
    };
    let thread = std::thread::Builder::new()
        .name(format!("sim-{name}"))
        .spawn(move || pump.run())?;
    Ok(DeviceHandle {
        name,
        path: path.to_path_buf(),
        faults: tx,
        stats,
        stop,
        thread: Some(thread),
    })
}

#[derive(Debug, Default)]
struct Pending {
    garbage: u32,
    bad_crc: u32,
    drop_byte: u32,
}

struct Pump<M: DeviceModel> {
    model: M,
    pty: Option<Pty>,
    path: PathBuf,
    clock: Arc<dyn Clock>,
    t0_ns: u64,
    rng: StdRng,
    faults: Receiver<Fault>,
    stats: Arc<SimStats>,
    stop: Arc<AtomicBool>,
    truth: Option<TruthSink>,
    last_write_ns: u64,
    pending: Pending,
    stall_until_ns: u64,
    replug_at_ns: Option<u64>,
    /// Answers to the host waiting for their link delay: (host due time, bytes).
    replies: std::collections::VecDeque<(u64, Vec<u8>)>,
}

/// Longest sleep between checks of the stop flag and the fault queue.
const MAX_WAIT_NS: u64 = 20_000_000;

/// A frame due longer ago than this is lost, not written late (see `Pump::send`).
const MAX_BACKLOG_NS: u64 = 1_000_000_000;

impl<M: DeviceModel> Pump<M> {
    fn true_s(&self, host_ns: u64) -> f64 {
        host_ns.saturating_sub(self.t0_ns) as f64 * 1e-9
    }

    fn host_ns(&self, true_s: f64) -> u64 {
        self.t0_ns + (true_s.max(0.0) * 1e9) as u64
    }

    fn run(mut self) {
        let mut frame = Vec::with_capacity(128);
        let link = self.model.link();
        while !self.stop.load(Ordering::Relaxed) {
            let t_sample = self.model.next_time_s();
            // Typical frame sizes decide the transmission time; the exact length is
            // known only after encoding, which must happen at the sample instant.
            let delay = link.delay_s(self.model_frame_len(), &mut self.rng);
            let due = self.host_ns(t_sample + delay).max(self.last_write_ns);
            if !self.wait_until(due) {
                break;
            }
            frame.clear();
            let bad_crc = self.pending.bad_crc > 0;
            let truth = self.model.emit(&mut frame, bad_crc);
            self.last_write_ns = due;
            let sent = self.send(&mut frame, bad_crc);
            if let (Some(sink), Some(mut t)) = (self.truth.as_mut(), truth) {
                if sent {
                    t.set_wire_ns(self.clock.now_ns());
                }
                sink(&t);
            }
        }
        // Leave no path behind that points at a dead pty.
        self.pty = None;
        let _ = std::fs::remove_file(&self.path);
    }

    fn model_frame_len(&self) -> usize {
        match self.model.name() {
            "imu" => hi226::IMUSOL_FRAME_LEN,
            _ => 14,
        }
    }

    /// Sends one frame; whether all of it went out.
    fn send(&mut self, frame: &mut Vec<u8>, bad_crc: bool) -> bool {
        let now = self.clock.now_ns();
        let unplugged = self.pty.is_none();
        if unplugged || now < self.stall_until_ns {
            SimStats::inc(&self.stats.frames_lost);
            return false;
        }
        if bad_crc {
            self.pending.bad_crc -= 1;
            SimStats::inc(&self.stats.bad_crc);
        }
        if self.pending.drop_byte > 0 && frame.len() > 4 {
            self.pending.drop_byte -= 1;
            let mid = frame.len() / 2;
            frame.remove(mid);
            SimStats::inc(&self.stats.dropped_bytes);
        }
        let mut out = Vec::new();
        if self.pending.garbage > 0 {
            let n = std::mem::take(&mut self.pending.garbage);
            out.extend((0..n).map(|_| self.rng.random::<u8>()));
            SimStats::inc(&self.stats.garbage);
        }
        out.extend_from_slice(frame);
        // A frame this thread writes late (it was descheduled: the machine is busy) is
        // one a real device would have sent on time, spread over the interval the
        // simulator missed; the reader had that interval to drain it. So a late frame
        // may wait for room in the pty as long as it is late (at most 100 ms); a frame
        // on time that finds the pty full is an overrun: the reader is not reading.
        let late_ns = now.saturating_sub(self.last_write_ns);
        if late_ns > MAX_BACKLOG_NS {
            // Due this long ago: earlier frames waited for room in a pty nobody reads. A
            // real device sent it into the void (an overrun); it does not queue seconds
            // of frames for a reader that comes back later.
            SimStats::inc(&self.stats.frames_lost);
            return false;
        }
        let wait_ns = if late_ns > 2_000_000 {
            late_ns.min(100_000_000)
        } else {
            0
        };
        if let Some(pty) = &self.pty {
            // in 0.5 ms steps (counted, so that a simulated clock cannot stall this)
            let mut steps_left = wait_ns / 500_000;
            let mut written = 0;
            let mut failed = false;
            loop {
                match pty.write_nonblocking(&out[written..]) {
                    Ok(n) => written += n,
                    Err(_) => {
                        failed = true;
                        break;
                    }
                }
                if written == out.len() || steps_left == 0 {
                    break;
                }
                steps_left -= 1;
                std::thread::sleep(std::time::Duration::from_micros(500));
            }
            self.stats
                .bytes_sent
                .fetch_add(written as u64, Ordering::Relaxed);
            if !failed && written == out.len() {
                SimStats::inc(&self.stats.frames_sent);
                return true;
            }
            // Nobody reads: the pty buffer is full, as a UART overrun.
            SimStats::inc(&self.stats.frames_lost);
        }
        false
    }

    /// Waits until host time `due_ns`, serving host bytes and faults meanwhile. Returns
    /// false when told to stop.
    fn wait_until(&mut self, due_ns: u64) -> bool {
        let mut buf = [0u8; 256];
        loop {
            if self.stop.load(Ordering::Relaxed) {
                return false;
            }
            self.handle_faults();
            let now = self.clock.now_ns();
            if let Some(at) = self.replug_at_ns
                && now >= at
            {
                self.replug_at_ns = None;
                self.replug();
            }
            while let Some((at, _)) = self.replies.front()
                && *at <= now
            {
                if let (Some((_, bytes)), Some(pty)) = (self.replies.pop_front(), &self.pty) {
                    let _ = pty.write_nonblocking(&bytes);
                }
            }
            if now >= due_ns {
                return true;
            }
            let next_reply = self.replies.front().map_or(u64::MAX, |r| r.0);
            let wake = due_ns.min(next_reply).min(now + MAX_WAIT_NS);
            match &self.pty {
                Some(pty) => {
                    let ms = ((wake - now) / 1_000_000).min(u64::from(u16::MAX)) as u16;
                    let mut fds = [PollFd::new(pty.master().as_fd(), PollFlags::POLLIN)];
                    let ready = poll(&mut fds, PollTimeout::from(ms)).unwrap_or(0);
                    let readable = ready > 0
                        && fds[0]
                            .revents()
                            .is_some_and(|r| r.contains(PollFlags::POLLIN));
                    if readable {
                        self.serve_host(&mut buf);
                    } else if ready > 0 {
                        // POLLHUP without data: no driver has the slave open.
                        self.clock.sleep_until_ns(wake.min(now + 1_000_000));
                    } else if ms == 0 {
                        self.clock.sleep_until_ns(wake);
                    }
                }
                None => self.clock.sleep_until_ns(wake),
            }
        }
    }

    fn serve_host(&mut self, buf: &mut [u8]) {
        let Some(pty) = &self.pty else { return };
        let n = pty.read_nonblocking(buf).unwrap_or(0);
        if n == 0 {
            return;
        }
        // The link is symmetric: the device gets the bytes one link delay after the host
        // wrote them (we read them at once), and its answer takes another link delay
        // back. Two-way clock estimates then see what a real UART/USB link shows.
        let now = self.clock.now_ns();
        let link = self.model.link();
        let down_s = link.delay_s(n, &mut self.rng);
        let t = self.true_s(now) + down_s;
        let mut reply = Vec::new();
        self.model
            .on_host_bytes(&buf[..n], t, &mut reply, &self.stats);
        if !reply.is_empty() {
            let up_s = link.delay_s(reply.len(), &mut self.rng);
            let due = now + ((down_s + up_s) * 1e9) as u64;
            self.replies.push_back((due, reply));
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

    fn apply(&mut self, f: Fault) {
        let now = self.clock.now_ns();
        match f {
            Fault::Garbage(n) => self.pending.garbage += n.max(1),
            Fault::BadCrc => self.pending.bad_crc += 1,
            Fault::DropByte => self.pending.drop_byte += 1,
            Fault::Stall(d) => {
                SimStats::inc(&self.stats.stalls);
                self.stall_until_ns = now + d.as_nanos() as u64;
            }
            Fault::Unplug => self.unplug(),
            Fault::Replug => self.replug(),
            Fault::UnplugFor(d) => {
                self.unplug();
                self.replug_at_ns = Some(now + d.as_nanos() as u64);
            }
            Fault::WheelSlip { .. } => {
                let t = self.true_s(now);
                self.model.special_fault(f, t);
            }
        }
    }

    fn unplug(&mut self) {
        if self.pty.take().is_some() {
            SimStats::inc(&self.stats.unplugs);
            let _ = std::fs::remove_file(&self.path);
        }
    }

    fn replug(&mut self) {
        if self.pty.is_some() {
            return;
        }
        match Pty::open() {
            Ok(pty) => {
                if point_symlink(&self.path, pty.slave_path()).is_ok() {
                    self.pty = Some(pty);
                    SimStats::inc(&self.stats.replugs);
                }
            }
            Err(_) => {
                // Out of ptys: try again shortly.
                self.replug_at_ns = Some(self.clock.now_ns() + 100_000_000);
            }
        }
    }
}
