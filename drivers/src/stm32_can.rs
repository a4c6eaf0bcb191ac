//! The STM32 wheel-controller driver over CAN (Linux SocketCAN, classic frames, 11-bit
//! ids): EncoderSample, Heartbeat, MotorStatus and TimePong in; WheelCommand and
//! TimePing out; bus error frames and bus-off counted in the health report.
//!
//! Everything after a message is decoded (stamping, tick unwrapping, pings, health) is
//! [`McuSession`], the same code as the serial driver's. What differs is the transport:
//! a `CAN_RAW` socket is a datagram stream of Linux `struct can_frame` records (16
//! bytes each: `can_id` u32 in host order with the EFF/RTR/ERR flags, `len` u8, three
//! reserved bytes, 8 data bytes); [`CanTransport`] reads and writes those records and
//! carries frames ([`socketcan::CanFrame`]: data, remote and error frames, embedded-can's
//! shape), so the [`Link`] is a frame-level link with the same reconnect, backoff and
//! stall handling as a serial one, and the framing never sees a byte. A CAN interface that goes down, or a USB CAN adapter that is unplugged, is a
//! disconnect; when it is back the driver reopens its socket and, because the MCU's
//! tick counters are cumulative, no distance is lost.
//!
//! A kernel without CAN fails at construction with [`CanError::NoKernelSupport`], which
//! says so: `socket(AF_CAN)` is probed first because opening a missing interface on
//! such a kernel reports only `ENODEV`, which hides the cause.
//!
//! How error frames reach the health report ([`DecodeCounters`] fields):
//!
//! | health field | CAN meaning |
//! |---|---|
//! | `frames` | catalog messages decoded |
//! | `crc_errors` | error frames reporting a protocol violation in the CRC field |
//! | `framing_errors` | every other error frame (protocol, controller, ACK, arbitration, bus-off, ...) and catalog ids with a wrong length |
//! | `resyncs` | bus-off episodes (the controller left the bus and had to restart) |
//! | `unknown` | ids outside the catalog, extended-id and remote frames |
//!
//! While the controller is bus-off the link state is reported as `Disconnected` with
//! the reason in `last_error`, until it reports a restart or frames arrive again.

use std::io::{self, Read};
use std::os::fd::{AsFd, OwnedFd};
use std::sync::Arc;
use std::time::Duration;

use firmware_protocol::stm32::{CanFrame, Message, MessageError};
use socketcan::errors::Location;
use socketcan::{CanError as BusError, EmbeddedFrame, ErrorCause, Frame, Socket, SocketOptions};
use viwo_bus::{LinkState, WheelSample};
use viwo_core::time::Clock;
use viwo_core::timesync::TranslatorConfig;

use crate::framed::FramedDriver;
use crate::health::DecodeCounters;
use crate::link::Link;
use crate::scripted::ScriptedConnector;
use crate::stm32::Stm32Config;
use crate::stm32_session::{McuFraming, Stm32};
use crate::transport::{Connector, Transport, Unit};
use crate::{DriverError, Outputs};

/// Bytes of one Linux `struct can_frame` record.
pub const RECORD_LEN: usize = 16;

/// Bits of a classic CAN frame with 11-bit id and 8 data bytes, with typical bit
/// stuffing (44 + 64 data bits, ~20 % stuff bits).
pub const FRAME_BITS: u64 = 130;

/// Bus bitrate assumed for the fixed latency until TimePing round trips measure it.
pub const NOMINAL_BITRATE: u64 = 500_000;

/// Why the CAN driver cannot run.
#[derive(Debug, thiserror::Error)]
pub enum CanError {
    /// `socket(AF_CAN, SOCK_RAW, CAN_RAW)` is refused: the kernel has no SocketCAN.
    #[error(
        "SocketCAN is not available: this kernel has no CAN support (socket(AF_CAN, SOCK_RAW, \
         CAN_RAW) failed: {source}). Use a kernel built with CONFIG_CAN and CONFIG_CAN_RAW \
         (as modules: `modprobe can-raw`), or set [stm32] transport = \"serial\""
    )]
    NoKernelSupport {
        /// The error of the probe.
        #[source]
        source: io::Error,
    },
    /// A CAN socket could not be created for another reason (permissions, limits).
    #[error("cannot create a CAN_RAW socket: {source}")]
    Socket {
        /// The OS error.
        #[source]
        source: io::Error,
    },
    /// The driver could not be configured.
    #[error(transparent)]
    Driver(#[from] DriverError),
}

impl CanError {
    /// Whether trying again later can help (not for a kernel without CAN).
    pub fn is_retryable(&self) -> bool {
        matches!(self, CanError::Socket { .. })
    }
}

/// Checks that this kernel can open `CAN_RAW` sockets.
///
/// # Errors
///
/// [`CanError::NoKernelSupport`] when the address family or the raw protocol is
/// missing, [`CanError::Socket`] for any other failure.
pub fn probe_can_support() -> Result<(), CanError> {
    // Binding to interface index 0 (all CAN interfaces) needs no interface to exist.
    match socketcan::CanSocket::open_iface(0) {
        Ok(_) => Ok(()),
        Err(e) => match e.raw_os_error() {
            Some(libc::EAFNOSUPPORT) | Some(libc::EPROTONOSUPPORT) => {
                Err(CanError::NoKernelSupport { source: e })
            }
            _ => Err(CanError::Socket { source: e }),
        },
    }
}

/// A [`Connector`] for CAN: opens transports of CAN frames ([`CanTransport`] on a
/// socket, a [`ScriptedConnector`]'s under test) and can say whether CAN is available
/// at all.
pub trait CanConnector: Connector<Transport: Transport<Item = socketcan::CanFrame>> {
    /// Checked once when the driver is created.
    ///
    /// # Errors
    ///
    /// Why CAN cannot work here (e.g. [`CanError::NoKernelSupport`]).
    fn check_support(&self) -> Result<(), CanError> {
        Ok(())
    }
}

/// Opens a SocketCAN interface (`can0`, `vcan0`), again after every disconnect.
#[derive(Debug, Clone)]
pub struct SocketCanConnector {
    interface: String,
}

impl SocketCanConnector {
    /// A connector for `interface`.
    pub fn new(interface: &str) -> Self {
        SocketCanConnector {
            interface: interface.to_string(),
        }
    }
}

/// `IFF_UP` from `/sys/class/net/<if>/flags`, or `None` where sysfs does not tell.
fn interface_up(interface: &str) -> Option<bool> {
    let s = std::fs::read_to_string(format!("/sys/class/net/{interface}/flags")).ok()?;
    let flags = u32::from_str_radix(s.trim().trim_start_matches("0x"), 16).ok()?;
    Some(flags & 1 != 0)
}

impl Connector for SocketCanConnector {
    type Transport = CanTransport;

    fn connect(&mut self) -> io::Result<CanTransport> {
        let iface = &self.interface;
        let sock = socketcan::CanSocket::open(iface).map_err(|e| match e.raw_os_error() {
            Some(libc::ENODEV) => io::Error::new(
                io::ErrorKind::NotFound,
                format!(
                    "no CAN interface {iface} (adapter unplugged or not configured; a virtual \
                     bus: `ip link add dev {iface} type vcan && ip link set {iface} up`)"
                ),
            ),
            Some(libc::EAFNOSUPPORT) => io::Error::new(
                io::ErrorKind::Unsupported,
                format!("cannot open {iface}: this kernel has no CAN support"),
            ),
            _ => io::Error::new(e.kind(), format!("cannot open CAN interface {iface}: {e}")),
        })?;
        // Binding to a down interface succeeds and only the first read fails; refuse it
        // here so the link backs off instead of reconnecting at once, again and again.
        if interface_up(iface) == Some(false) {
            return Err(io::Error::new(
                io::ErrorKind::NotConnected,
                format!(
                    "CAN interface {iface} is down (`ip link set {iface} up`; a real controller \
                     also needs its bitrate: `ip link set {iface} type can bitrate 500000`)"
                ),
            ));
        }
        CanTransport::new(sock)
    }

    fn port(&self) -> &str {
        &self.interface
    }
}

/// A scripted CAN device (tests): CAN is always "available".
impl CanConnector for ScriptedConnector<socketcan::CanFrame> {}

impl CanConnector for SocketCanConnector {
    fn check_support(&self) -> Result<(), CanError> {
        probe_can_support()
    }
}

impl Unit for socketcan::CanFrame {
    fn blank() -> Self {
        socketcan::CanFrame::from(socketcan::frame::can_frame_default())
    }
}

/// An open CAN socket: frames in and out, read and written on the socket as `struct
/// can_frame` records. Error frames of every class are received.
#[derive(Debug)]
pub struct CanTransport {
    sock: socketcan::CanSocket,
    /// A socket error that arrived after some frames of the same read: the kernel
    /// reports it once, so it is kept for the next read.
    pending_error: Option<io::Error>,
}

impl CanTransport {
    fn new(sock: socketcan::CanSocket) -> io::Result<Self> {
        sock.set_error_filter_accept_all()?;
        sock.set_nonblocking(true)?;
        Ok(CanTransport {
            sock,
            pending_error: None,
        })
    }

    /// A transport on any socket that carries one `struct can_frame` per datagram: a
    /// bound `CAN_RAW` socket, or one end of a Unix datagram pair (a point-to-point
    /// "bus" for tests on machines without SocketCAN).
    pub fn from_fd(fd: OwnedFd) -> io::Result<Self> {
        let sock = socketcan::CanSocket::from(fd);
        // Unix sockets have no CAN error filter; only CAN sockets need one.
        let _ = sock.set_error_filter_accept_all();
        sock.set_nonblocking(true)?;
        Ok(CanTransport {
            sock,
            pending_error: None,
        })
    }

    fn wait_readable(&self, timeout: Duration) -> io::Result<bool> {
        use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
        let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
        let mut fds = [PollFd::new(self.sock.as_fd(), PollFlags::POLLIN)];
        match poll(
            &mut fds,
            PollTimeout::try_from(ms).unwrap_or(PollTimeout::MAX),
        ) {
            Ok(n) => Ok(n > 0),
            Err(nix::errno::Errno::EINTR) => Ok(false),
            Err(e) => Err(io::Error::from(e)),
        }
    }
}

impl Transport for CanTransport {
    type Item = socketcan::CanFrame;

    fn read(&mut self, buf: &mut [socketcan::CanFrame], timeout: Duration) -> io::Result<usize> {
        if let Some(e) = self.pending_error.take() {
            return Err(e);
        }
        if !self.wait_readable(timeout)? {
            return Ok(0);
        }
        let mut n = 0;
        let mut rec = [0u8; RECORD_LEN];
        while n < buf.len() {
            match self.sock.read(&mut rec) {
                Ok(RECORD_LEN) => {
                    buf[n] = decode_record(&rec);
                    n += 1;
                }
                Ok(0) if n == 0 => {
                    return Err(io::Error::new(
                        io::ErrorKind::UnexpectedEof,
                        "CAN socket closed",
                    ));
                }
                // A CAN FD frame or a truncated datagram: not ours; skip it.
                Ok(_) => {}
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) if n == 0 => return Err(e),
                Err(e) => {
                    self.pending_error = Some(e);
                    break;
                }
            }
        }
        Ok(n)
    }

    fn write_all(&mut self, data: &[socketcan::CanFrame]) -> io::Result<()> {
        for frame in data {
            // (the frame's own `struct can_frame`, written as one datagram)
            match self.sock.write_frame(frame) {
                Ok(_) => {}
                // A full transmit queue (no ACK on the bus, heavy load) loses this frame
                // but not the link: report it as a timeout, which the link keeps open on.
                Err(e)
                    if e.raw_os_error() == Some(libc::ENOBUFS)
                        || e.kind() == io::ErrorKind::WouldBlock =>
                {
                    return Err(io::Error::new(
                        io::ErrorKind::TimedOut,
                        format!("CAN transmit queue full, frame dropped: {e}"),
                    ));
                }
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }
}

/// The `struct can_frame` record of a classic data frame with an 11-bit id.
pub fn encode_record(frame: &CanFrame) -> [u8; RECORD_LEN] {
    let mut rec = [0u8; RECORD_LEN];
    rec[0..4].copy_from_slice(&u32::from(frame.id & 0x7FF).to_ne_bytes());
    let len = frame.len.min(8);
    rec[4] = len;
    let n = usize::from(len);
    rec[8..8 + n].copy_from_slice(&frame.data[..n]);
    rec
}

/// The socketcan frame of a catalog frame (a classic data frame, 11-bit id).
pub fn to_socketcan(frame: &CanFrame) -> socketcan::CanFrame {
    decode_record(&encode_record(frame))
}

/// The frame a `struct can_frame` record holds (data, remote or error frame).
pub fn decode_record(rec: &[u8; RECORD_LEN]) -> socketcan::CanFrame {
    let mut raw = socketcan::frame::can_frame_default();
    raw.can_id = u32::from_ne_bytes([rec[0], rec[1], rec[2], rec[3]]);
    raw.can_dlc = rec[4];
    raw.data.copy_from_slice(&rec[8..16]);
    socketcan::CanFrame::from(raw)
}

/// What the CAN driver counted, in more detail than the health report carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CanCounters {
    /// Catalog messages decoded.
    pub frames: u64,
    /// Ids outside the catalog, extended-id and remote frames.
    pub unknown: u64,
    /// Catalog ids with the wrong data length.
    pub malformed: u64,
    /// Error frames received (any class).
    pub error_frames: u64,
    /// Error frames reporting a protocol violation in the CRC field.
    pub crc: u64,
    /// Error frames reporting other protocol violations (bit, stuff, form errors).
    pub protocol: u64,
    /// Controller problems (error-warning/passive, overflows).
    pub controller: u64,
    /// Missing ACKs (no other node on the bus).
    pub no_ack: u64,
    /// Lost arbitration.
    pub lost_arbitration: u64,
    /// Transmit timeouts.
    pub tx_timeout: u64,
    /// Bus-off events.
    pub bus_off: u64,
    /// Controller restarts after bus-off.
    pub restarts: u64,
    /// Error frames of any other class.
    pub other_errors: u64,
}

/// The STM32 driver over a CAN transport: the framed-device loop with the STM32
/// protocol on CAN frames.
pub type Stm32CanDriver<C, O> = FramedDriver<C, Stm32<CanFraming, O>>;

/// One STM32 message per classic CAN frame; error frames counted by cause, bus-off
/// tracked.
#[derive(Debug)]
pub struct CanFraming {
    interface: String,
    counters: CanCounters,
    /// Error frames that were not CRC errors, plus malformed frames.
    framing_errors: u64,
    bus_off: bool,
    last_error: Option<String>,
}

/// The clock translator for the MCU's µs timer when its frames come over CAN.
pub fn can_translator(cfg: &Stm32Config) -> TranslatorConfig {
    TranslatorConfig {
        fixed_latency_ns: FRAME_BITS * 1_000_000_000 / NOMINAL_BITRATE
            + cfg.adapter_latency_us * 1000,
        ..cfg.translator()
    }
}

impl<C, O> FramedDriver<C, Stm32<CanFraming, O>>
where
    C: CanConnector,
    O: Outputs<WheelSample>,
{
    /// A driver reading through `connector` (the CAN interface is `connector.port()`),
    /// publishing to `out`.
    ///
    /// # Errors
    ///
    /// [`CanError::NoKernelSupport`] when the kernel has no CAN, [`CanError::Driver`] for
    /// an invalid clock configuration.
    pub fn new(
        cfg: Stm32Config,
        connector: C,
        clock: Arc<dyn Clock>,
        out: O,
    ) -> Result<Self, CanError> {
        connector.check_support()?;
        let framing = CanFraming {
            interface: connector.port().to_string(),
            counters: CanCounters::default(),
            framing_errors: 0,
            bus_off: false,
            last_error: None,
        };
        Ok(Self::with_framing(
            framing,
            can_translator(&cfg),
            cfg.time_ping_hz,
            cfg.link,
            connector,
            clock,
            out,
        )?)
    }

    /// The CAN-level counters.
    pub fn can_counters(&self) -> CanCounters {
        self.proto.framing.counters
    }

    /// Whether the controller reported bus-off and has not recovered yet.
    pub fn is_bus_off(&self) -> bool {
        self.proto.framing.bus_off
    }

    /// The link state as reported (bus-off counts as disconnected).
    pub fn state(&self) -> LinkState {
        self.proto.framing.state(self.link.state())
    }
}

impl CanFraming {
    fn on_data_frame(&mut self, id: u16, data: &[u8], message: &mut impl FnMut(&Message)) {
        match Message::from_can(id, data) {
            Ok(m) => {
                self.counters.frames += 1;
                message(&m);
                if self.bus_off {
                    self.bus_off = false;
                    tracing::info!(
                        interface = self.interface.as_str(),
                        "CAN frames again after bus-off"
                    );
                }
            }
            Err(MessageError::UnknownId(_)) => self.counters.unknown += 1,
            Err(e @ MessageError::BadLength { .. }) => {
                self.counters.malformed += 1;
                self.framing_errors += 1;
                self.last_error = Some(e.to_string());
            }
        }
    }

    fn on_error_frame(&mut self, err: &BusError) {
        let c = &mut self.counters;
        c.error_frames += 1;
        let mut crc = false;
        for cause in err {
            match cause {
                ErrorCause::Protocol {
                    location: Location::CrcSequence | Location::CrcDelimiter,
                    ..
                } => crc = true,
                ErrorCause::Protocol { .. } => c.protocol += 1,
                ErrorCause::Controller(_) => c.controller += 1,
                ErrorCause::NoAck => c.no_ack += 1,
                ErrorCause::LostArbitration(_) => c.lost_arbitration += 1,
                ErrorCause::TransmitTimeout => c.tx_timeout += 1,
                ErrorCause::BusOff => {
                    c.bus_off += 1;
                    if !self.bus_off {
                        tracing::warn!(
                            interface = self.interface.as_str(),
                            "CAN controller is bus-off"
                        );
                    }
                    self.bus_off = true;
                }
                ErrorCause::Restarted => {
                    c.restarts += 1;
                    if self.bus_off {
                        tracing::info!(
                            interface = self.interface.as_str(),
                            "CAN controller restarted after bus-off"
                        );
                    }
                    self.bus_off = false;
                }
                _ => c.other_errors += 1,
            }
        }
        if crc {
            c.crc += 1;
        } else {
            self.framing_errors += 1;
        }
        let n = c.error_frames;
        if n == 1 || n.is_power_of_two() {
            tracing::warn!(interface = self.interface.as_str(), count = n, error = %err, "CAN error frame");
        }
        self.last_error = Some(if self.bus_off {
            format!(
                "CAN bus-off ({err}); the controller must restart (ip link set {} type can \
                 restart-ms 100)",
                self.interface.as_str()
            )
        } else {
            format!("CAN error frame: {err}")
        });
    }
}

impl McuFraming for CanFraming {
    type Item = socketcan::CanFrame;
    const DEVICE: &'static str = "stm32 CAN";
    const BUF_LEN: usize = 64;

    fn decode(&mut self, data: &[socketcan::CanFrame], mut message: impl FnMut(&Message)) {
        for frame in data {
            match frame {
                socketcan::CanFrame::Data(d) if !d.is_extended() => {
                    let id = (d.raw_id() & 0x7FF) as u16;
                    self.on_data_frame(id, d.data(), &mut message);
                }
                socketcan::CanFrame::Data(_) | socketcan::CanFrame::Remote(_) => {
                    self.counters.unknown += 1;
                }
                socketcan::CanFrame::Error(e) => self.on_error_frame(&e.into_error()),
            }
        }
    }

    fn write<C: Connector<Transport: Transport<Item = socketcan::CanFrame>>>(
        &self,
        msg: &Message,
        link: &mut Link<C>,
    ) -> Result<(), DriverError> {
        link.write(&[to_socketcan(&msg.to_can())])
            .map_err(|source| DriverError::Io {
                port: link.port().to_string(),
                what: "sending a CAN frame to the MCU",
                source,
            })
    }

    fn state(&self, link: LinkState) -> LinkState {
        if self.bus_off {
            LinkState::Disconnected
        } else {
            link
        }
    }

    fn last_error(&self) -> Option<&dyn std::fmt::Display> {
        self.last_error
            .as_ref()
            .map(|e| e as &dyn std::fmt::Display)
    }

    fn counters(&self) -> DecodeCounters {
        DecodeCounters {
            frames: self.counters.frames,
            crc_errors: self.counters.crc,
            framing_errors: self.framing_errors,
            resyncs: self.counters.bus_off,
            bytes_skipped: 0,
            unknown: self.counters.unknown,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware_protocol::stm32::EncoderSample;

    #[test]
    fn records_round_trip_catalog_frames() {
        let m = Message::EncoderSample(EncoderSample {
            t_us: 0xDEAD_BEEF,
            left_ticks: 7,
            right_ticks: 65_535,
        });
        let rec = encode_record(&m.to_can());
        assert_eq!(rec[4], 8);
        match decode_record(&rec) {
            socketcan::CanFrame::Data(d) => {
                assert_eq!(d.raw_id(), 0x101);
                assert!(!d.is_extended());
                assert_eq!(Message::from_can(0x101, d.data()), Ok(m));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn error_records_decode_as_bus_errors() {
        let mut rec = [0u8; RECORD_LEN];
        rec[0..4].copy_from_slice(&(libc::CAN_ERR_FLAG | libc::CAN_ERR_BUSOFF).to_ne_bytes());
        rec[4] = 8;
        match decode_record(&rec) {
            socketcan::CanFrame::Error(e) => {
                let err = e.into_error();
                assert!(
                    err.causes().any(|c| matches!(c, ErrorCause::BusOff)),
                    "{err}"
                );
            }
            other => panic!("{other:?}"),
        }
    }
}
