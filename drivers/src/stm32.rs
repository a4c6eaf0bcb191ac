//! The STM32 wheel-controller driver over serial (COBS frames): EncoderSample →
//! [`WheelSample`] with unwrapped ticks; Heartbeat and MotorStatus are kept for health;
//! WheelCommand goes out.

use std::sync::Arc;

use firmware_protocol::stm32::{
    Message,
    serial::{self, Event, SerialError},
};
use serde::Deserialize;
use viwo_bus::WheelSample;
use viwo_core::time::Clock;
use viwo_core::timesync::{TranslatorConfig, frame_latency_ns};

use crate::framed::FramedDriver;
use crate::health::DecodeCounters;
use crate::link::{Link, LinkSettings};
use crate::stm32_session::{McuFraming, Stm32};
use crate::transport::{Connector, Transport};
use crate::{DriverError, Outputs};

/// Which transport carries the STM32 protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Stm32Transport {
    /// UART / USB CDC with COBS framing.
    #[default]
    Serial,
    /// Classic CAN through SocketCAN.
    Can,
}

/// The `[stm32]` section of the daemon configuration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Stm32Config {
    /// Whether the daemon reads this device at all.
    pub enabled: bool,
    /// `serial` or `can`.
    pub transport: Stm32Transport,
    /// Serial device (for `transport = "serial"`), e.g. `/dev/viwo/stm32`.
    pub port: Option<String>,
    /// CAN interface (for `transport = "can"`), e.g. `can0`.
    pub interface: Option<String>,
    /// Serial baud rate.
    pub baud: u32,
    /// EncoderSample rate the firmware is configured for, Hz.
    pub encoder_rate_hz: f64,
    /// Latency of the adapter (USB CDC / UART bridge) and the firmware, µs; with the
    /// frame's transmission time it is the fixed latency the clock translator removes
    /// until TimePing round trips measure it.
    pub adapter_latency_us: u64,
    /// TimePing rate for the two-way clock estimate, Hz (0 = one-way only).
    pub time_ping_hz: f64,
    /// Link supervision.
    pub link: LinkSettings,
    /// Limits on the `wheel_cmd` topic → MCU path.
    pub commands: crate::stm32_session::CommandLimits,
}

impl Default for Stm32Config {
    fn default() -> Self {
        Stm32Config {
            enabled: true,
            transport: Stm32Transport::Serial,
            port: None,
            interface: None,
            baud: 921_600,
            encoder_rate_hz: 100.0,
            adapter_latency_us: 300,
            time_ping_hz: 2.0,
            link: LinkSettings {
                stall_timeout_ms: 200,
                ..LinkSettings::default()
            },
            commands: crate::stm32_session::CommandLimits::default(),
        }
    }
}

/// Bytes of a serial EncoderSample frame on the wire (COBS of id+len+8 data+CRC, 0x00).
const ENCODER_FRAME_BYTES: u64 = 15;

impl Stm32Config {
    /// The clock translator for the MCU's µs timer.
    pub fn translator(&self) -> TranslatorConfig {
        TranslatorConfig {
            tick_ns: 1_000,
            wrap_bits: 32,
            nominal_period_ns: Some((1e9 / self.encoder_rate_hz).round() as u64),
            recover_phase: false,
            fixed_latency_ns: frame_latency_ns(
                ENCODER_FRAME_BYTES,
                self.baud,
                self.adapter_latency_us * 1000,
            ),
            ..TranslatorConfig::default()
        }
    }
}

/// The STM32 driver over a byte transport: the framed-device loop with the STM32
/// protocol on COBS frames.
pub type Stm32Driver<C, O> = FramedDriver<C, Stm32<SerialFraming, O>>;

/// COBS frames on a byte stream (UART, USB CDC).
#[derive(Debug)]
pub struct SerialFraming {
    decoder: serial::Decoder,
    last_decode_error: Option<SerialError>,
}

impl McuFraming for SerialFraming {
    type Item = u8;
    const DEVICE: &'static str = "stm32";
    const BUF_LEN: usize = 4096;

    fn decode(&mut self, data: &[u8], mut message: impl FnMut(&Message)) {
        let SerialFraming {
            decoder,
            last_decode_error,
        } = self;
        decoder.push(data, |ev| match ev {
            Event::Message(m) => message(&m),
            Event::Error(e) => *last_decode_error = Some(e),
        });
    }

    fn reset(&mut self) {
        self.decoder.reset();
    }

    fn write<C: Connector<Transport: Transport<Item = u8>>>(
        &self,
        msg: &Message,
        link: &mut Link<C>,
    ) -> Result<(), DriverError> {
        let mut frame = [0u8; serial::MAX_ENCODED_LEN];
        let n = serial::encode(msg, &mut frame).map_err(|_| DriverError::Io {
            port: link.port().to_string(),
            what: "encoding a message",
            source: std::io::Error::other("message does not fit a serial frame"),
        })?;
        link.write(&frame[..n]).map_err(|source| DriverError::Io {
            port: link.port().to_string(),
            what: "writing to the MCU",
            source,
        })
    }

    fn last_error(&self) -> Option<&dyn std::fmt::Display> {
        self.last_decode_error
            .as_ref()
            .map(|e| e as &dyn std::fmt::Display)
    }

    fn counters(&self) -> DecodeCounters {
        let s = self.decoder.stats();
        DecodeCounters {
            frames: s.frames,
            crc_errors: s.crc_errors,
            framing_errors: s.cobs_errors + s.length_errors,
            resyncs: s.cobs_errors + s.length_errors + s.crc_errors,
            bytes_skipped: s.bytes_skipped,
            unknown: s.unknown_ids,
        }
    }
}

impl<C, O> FramedDriver<C, Stm32<SerialFraming, O>>
where
    C: Connector<Transport: Transport<Item = u8>>,
    O: Outputs<WheelSample>,
{
    /// A driver reading through `connector`, publishing to `out`. Fails only on an
    /// invalid configuration.
    pub fn new(
        cfg: Stm32Config,
        connector: C,
        clock: Arc<dyn Clock>,
        out: O,
    ) -> Result<Self, DriverError> {
        let framing = SerialFraming {
            decoder: serial::Decoder::new(),
            last_decode_error: None,
        };
        Self::with_framing(
            framing,
            cfg.translator(),
            cfg.time_ping_hz,
            cfg.link,
            connector,
            clock,
            out,
        )
    }

    /// The decoder's counters.
    pub fn decoder_stats(&self) -> &serial::Stats {
        self.proto.framing.decoder.stats()
    }
}
