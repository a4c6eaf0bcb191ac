//! The transport a device driver reads from, and the connector that (re)opens it.
//!
//! Drivers are generic over these traits: on the robot the transport is a tokio-serial
//! port on `/dev/viwo/imu` (its [`Unit`] a byte) or a SocketCAN socket (its unit a CAN
//! frame, [`crate::stm32_can::CanTransport`]); under test it is the same tokio-serial port
//! opened on a pty that a simulated device writes to, or a
//! [`crate::scripted::ScriptedConnector`] that plays a script on a simulated clock.

use std::io;
use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// What a transport carries: a byte on a serial port, a frame on a CAN bus (the frame
/// type is embedded-can's shape: id, data, remote and error frames).
pub trait Unit: Copy + Send + 'static {
    /// A value to fill a read buffer with before the first read.
    fn blank() -> Self;
}

impl Unit for u8 {
    fn blank() -> u8 {
        0
    }
}

/// A bidirectional stream of [`Unit`]s to a device.
pub trait Transport: Send {
    /// What one element of a read or write is.
    type Item: Unit;

    /// Reads what is available into `buf`, waiting at most `timeout` for the first
    /// item. `Ok(0)` means the timeout passed without data; an error means the link is
    /// gone (unplugged, hang-up) and must be reopened.
    fn read(&mut self, buf: &mut [Self::Item], timeout: Duration) -> io::Result<usize>;

    /// Writes all of `data`.
    fn write_all(&mut self, data: &[Self::Item]) -> io::Result<()>;
}

/// The unit of a connector's transport.
pub type ItemOf<C> = <<C as Connector>::Transport as Transport>::Item;

/// Opens a [`Transport`], again after every disconnect.
pub trait Connector: Send {
    /// The transport it opens.
    type Transport: Transport;

    /// Tries to open the port once.
    fn connect(&mut self) -> io::Result<Self::Transport>;

    /// The port's name for logs and health (device path, interface).
    fn port(&self) -> &str;
}

/// Opens serial ports with tokio-serial on a small current-thread runtime owned by the
/// reader thread (one runtime per device thread; no shared executor).
pub struct SerialConnector {
    path: String,
    baud: u32,
    rt: Arc<tokio::runtime::Runtime>,
}

impl std::fmt::Debug for SerialConnector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialConnector")
            .field("path", &self.path)
            .field("baud", &self.baud)
            .finish()
    }
}

impl SerialConnector {
    /// A connector for `path` at `baud` (8N1, no flow control).
    pub fn new(path: &str, baud: u32) -> io::Result<Self> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .enable_time()
            .build()?;
        Ok(SerialConnector {
            path: path.to_string(),
            baud,
            rt: Arc::new(rt),
        })
    }
}

impl Connector for SerialConnector {
    type Transport = SerialTransport;

    fn connect(&mut self) -> io::Result<SerialTransport> {
        let _guard = self.rt.enter();
        let builder = tokio_serial::new(&self.path, self.baud)
            .data_bits(tokio_serial::DataBits::Eight)
            .parity(tokio_serial::Parity::None)
            .stop_bits(tokio_serial::StopBits::One)
            .flow_control(tokio_serial::FlowControl::None);
        let port = tokio_serial::SerialStream::open(&builder).map_err(|e| {
            let kind = match e.kind {
                tokio_serial::ErrorKind::NoDevice => io::ErrorKind::NotFound,
                tokio_serial::ErrorKind::Io(k) => k,
                _ => io::ErrorKind::Other,
            };
            io::Error::new(
                kind,
                format!("cannot open {}: {}", self.path, e.description),
            )
        })?;
        // Bytes the kernel (or the adapter) buffered before this open are from before
        // it: after a restart, seconds of old frames that would arrive in one burst and
        // be stamped at their receive time. The stream starts now.
        if let Err(e) = tokio_serial::SerialPort::clear(&port, tokio_serial::ClearBuffer::Input) {
            tracing::warn!(port = %self.path, error = %e, "cannot discard the input buffered before the open");
        }
        Ok(SerialTransport {
            port,
            rt: self.rt.clone(),
        })
    }

    fn port(&self) -> &str {
        &self.path
    }
}

/// An open tokio-serial port.
pub struct SerialTransport {
    port: tokio_serial::SerialStream,
    rt: Arc<tokio::runtime::Runtime>,
}

impl std::fmt::Debug for SerialTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialTransport").finish()
    }
}

impl Transport for SerialTransport {
    type Item = u8;

    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        let port = &mut self.port;
        self.rt.block_on(async {
            match tokio::time::timeout(timeout, port.read(buf)).await {
                Err(_elapsed) => Ok(0),
                // A serial read of zero bytes is end-of-file: the device hung up.
                Ok(Ok(0)) => Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "port closed (hang-up)",
                )),
                Ok(r) => r,
            }
        })
    }

    fn write_all(&mut self, data: &[u8]) -> io::Result<()> {
        let port = &mut self.port;
        self.rt.block_on(async {
            match tokio::time::timeout(Duration::from_millis(100), port.write_all(data)).await {
                Ok(r) => r,
                Err(_) => Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    "write timed out (device not reading?)",
                )),
            }
        })
    }
}
