//! The HiPNUC Hi226 driver: serial bytes in, [`ImuSample`]s (SI units) and
//! [`DeviceHealth`] out.

use std::sync::Arc;

use firmware_protocol::hi226::{self, DecodeError, Event, Frame};
use serde::Deserialize;
use viwo_bus::{DeviceKind, ImuSample};
use viwo_core::time::Clock;
use viwo_core::timesync::{ClockTranslator, TranslatorConfig, frame_latency_ns};

use crate::framed::{FramedDriver, Protocol, health_error};
use crate::health::{DecodeCounters, HealthTracker};
use crate::link::{Link, LinkSettings};
use crate::transport::{Connector, Transport};
use crate::{DriverError, Outputs};

/// The `[imu]` section of the daemon configuration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Hi226Config {
    /// Whether the daemon reads this device at all.
    pub enabled: bool,
    /// Serial device, e.g. `/dev/viwo/imu` (udev symlink) or `/dev/ttyUSB0`.
    pub port: Option<String>,
    /// Baud rate. 200 Hz of 82-byte frames needs ≥ 230400; the usual setting is 460800.
    pub baud: u32,
    /// Output rate the device is configured for, Hz (for loss and stall detection).
    pub rate_hz: f64,
    /// Standard gravity used to convert g to m/s² (HiPNUC's own decoder uses 9.8).
    pub gravity_m_s2: f64,
    /// Latency of the USB-serial adapter and the device's processing, µs; added to the
    /// frame's transmission time at `baud` to give the fixed latency the clock
    /// translator removes from every stamp.
    pub adapter_latency_us: u64,
    /// Link supervision.
    pub link: LinkSettings,
}

impl Default for Hi226Config {
    fn default() -> Self {
        Hi226Config {
            enabled: true,
            port: None,
            baud: 460_800,
            rate_hz: 200.0,
            gravity_m_s2: 9.806_65,
            adapter_latency_us: 300,
            link: LinkSettings::default(),
        }
    }
}

impl Hi226Config {
    /// The clock translator for this device: a 1 ms counter sampled on a regular period,
    /// so the sub-ms phase is recovered from the sample numbering.
    pub fn translator(&self) -> TranslatorConfig {
        TranslatorConfig {
            tick_ns: 1_000_000,
            wrap_bits: 32,
            nominal_period_ns: Some((1e9 / self.rate_hz).round() as u64),
            recover_phase: true,
            fixed_latency_ns: frame_latency_ns(
                hi226::IMUSOL_FRAME_LEN as u64,
                self.baud,
                self.adapter_latency_us * 1000,
            ),
            // The sample index is the clock: its rate also carries the sensor
            // oscillator's error, so allow more than a crystal's 200 ppm.
            max_skew_ppm: 1000.0,
            ..TranslatorConfig::default()
        }
    }
}

/// Converts a decoded frame to a bus sample (without stamps).
pub fn frame_to_sample(frame: &Frame, gravity_m_s2: f64) -> Option<ImuSample> {
    let mut s = ImuSample::default();
    if let Some(sol) = &frame.imusol {
        s.device_time_raw = sol.time_ms;
        s.status = sol.main_status;
        s.temperature_c = i16::from(sol.temperature_c);
        s.gyro_rad_s = sol.gyr_dps.map(|v| f64::from(v).to_radians());
        s.accel_m_s2 = sol.acc_g.map(|v| f64::from(v) * gravity_m_s2);
        s.mag_ut = sol.mag_ut;
        s.rpy_deg = sol.rpy_deg;
        s.quat_wxyz = sol.quat_wxyz;
        s.pressure_pa = sol.pressure_pa;
        return Some(s);
    }
    // Older firmware: separate tagged items, no time field.
    let (acc, gyr) = (frame.acc_g?, frame.gyr_dps?);
    s.gyro_rad_s = gyr.map(|v| f64::from(v).to_radians());
    s.accel_m_s2 = acc.map(|v| f64::from(v) * gravity_m_s2);
    s.mag_ut = frame.mag_ut.unwrap_or_default();
    s.rpy_deg = frame.rpy_deg.unwrap_or_default();
    s.quat_wxyz = frame.quat_wxyz.unwrap_or([1.0, 0.0, 0.0, 0.0]);
    s.pressure_pa = frame.pressure_pa.unwrap_or_default();
    Some(s)
}

/// The Hi226 driver: the framed-device loop with the Hi226 protocol. Generic over the
/// connector so the same code reads a real port, a pty with a simulated device, or a
/// test transport.
pub type Hi226Driver<C, O> = FramedDriver<C, Hi226<O>>;

/// The Hi226 protocol: frames decoded, converted to SI units and stamped on the host
/// clock through the device's 1 ms counter.
pub struct Hi226<O> {
    cfg: Hi226Config,
    decoder: hi226::Decoder,
    time: ClockTranslator,
    out: O,
    seq: u64,
    drops: u64,
    legacy_frames: u64,
    health: HealthTracker,
    last_decode_error: Option<DecodeError>,
    /// Samples of the current read (reused allocation).
    batch: Vec<ImuSample>,
    /// Host stamp of the last sample published (stamps strictly increase).
    last_published_ns: u64,
}

impl<C: Connector<Transport: Transport<Item = u8>>, O: Outputs<ImuSample>>
    FramedDriver<C, Hi226<O>>
{
    /// A driver reading through `connector`, publishing to `out`. Fails only on an
    /// invalid configuration.
    pub fn new(
        cfg: Hi226Config,
        connector: C,
        clock: Arc<dyn Clock>,
        out: O,
    ) -> Result<Self, DriverError> {
        let now = clock.now_ns();
        let time = ClockTranslator::new(cfg.translator()).map_err(DriverError::Config)?;
        let link = Link::new(connector, clock, cfg.link);
        Ok(FramedDriver::from_parts(
            link,
            Hi226 {
                health: HealthTracker::new(DeviceKind::Imu, 1_000_000_000, now),
                cfg,
                decoder: hi226::Decoder::new(),
                time,
                out,
                seq: 0,
                drops: 0,
                legacy_frames: 0,
                last_decode_error: None,
                batch: Vec::with_capacity(64),
                last_published_ns: 0,
            },
        ))
    }

    /// The decoder's counters.
    pub fn decoder_stats(&self) -> &hi226::Stats {
        self.proto.decoder.stats()
    }

    /// The outputs (for tests that collect samples).
    pub fn outputs(&self) -> &O {
        &self.proto.out
    }
}

impl<O: Outputs<ImuSample>> Hi226<O> {
    fn decode_counters(&self) -> DecodeCounters {
        let s = self.decoder.stats();
        DecodeCounters {
            frames: s.frames,
            crc_errors: s.crc_errors,
            framing_errors: s.length_errors + s.payload_errors,
            resyncs: s.resyncs,
            bytes_skipped: s.bytes_skipped,
            unknown: s.unknown_tags,
        }
    }
}

impl<C: Connector<Transport: Transport<Item = u8>>, O: Outputs<ImuSample>> Protocol<C>
    for Hi226<O>
{
    const COMPONENT: &'static str = "imu";
    const DEVICE: &'static str = "imu";
    const BUF_LEN: usize = 4096;

    fn on_data(&mut self, data: &[u8], t_rx_ns: u64, link: &mut Link<C>) {
        let gravity = self.cfg.gravity_m_s2;
        let fixed_latency = self.time.config().fixed_latency_ns;
        let Hi226 {
            decoder,
            time,
            seq,
            drops,
            legacy_frames,
            last_decode_error,
            batch,
            ..
        } = self;
        batch.clear();
        let mut epoch_from = 0;
        decoder.push(data, |ev| match ev {
            Event::Frame(frame) => {
                let Some(mut s) = frame_to_sample(&frame, gravity) else {
                    return;
                };
                if frame.imusol.is_some() {
                    let st = time.update(s.device_time_raw, t_rx_ns);
                    if st.reset {
                        tracing::warn!("imu clock jumped back: device reset");
                        epoch_from = batch.len();
                    }
                    s.dropped_before = st.dropped_before.min(u64::from(u32::MAX)) as u32;
                    *drops += st.dropped_before;
                    s.t_device_ns = st.t_device_ns;
                    s.t_host_ns = st.t_host_ns;
                } else {
                    // Legacy items carry no device time: the receive time minus the
                    // frame's fixed latency is the best stamp there is.
                    *legacy_frames += 1;
                    s.t_host_ns = t_rx_ns.saturating_sub(fixed_latency);
                }
                *seq += 1;
                s.seq = *seq;
                s.t_rx_ns = t_rx_ns;
                batch.push(s);
                link.frame_received(t_rx_ns);
            }
            Event::Error(e) => *last_decode_error = Some(e),
        });
        crate::health::refine_batch_stamps(
            &self.time,
            &mut self.batch,
            epoch_from,
            |s| (s.device_time_raw != 0 || s.t_device_ns != 0).then_some(s.t_device_ns),
            |s| &mut s.t_host_ns,
        );
        // Refining lowers stamps to the newest line, which may have moved below the
        // stamps already published from the previous batch: samples leave in the order
        // they were taken, so no stamp may repeat or go back across batches either.
        for s in &mut self.batch {
            if s.t_host_ns <= self.last_published_ns {
                s.t_host_ns = self.last_published_ns + 1;
            }
            self.last_published_ns = s.t_host_ns;
        }
        for s in &self.batch {
            self.out.sample(s);
            self.health.sample(t_rx_ns);
        }
    }

    fn on_connected(&mut self) {
        // Bytes of a frame cut by the disconnect must not join the new stream.
        self.decoder.reset();
    }

    fn health_due(&self, now_ns: u64, link: &Link<C>) -> bool {
        self.health.due(now_ns, link.state())
    }

    fn publish_health(&mut self, now_ns: u64, link: &Link<C>) {
        let err = health_error(
            link,
            self.last_decode_error
                .as_ref()
                .map(|e| e as &dyn std::fmt::Display),
        );
        let mut h = self.health.report(
            now_ns,
            link.state(),
            link.port(),
            &err,
            self.seq,
            self.drops,
            self.time.resets(),
            link.counters(),
            self.decode_counters(),
        );
        crate::health::add_clock(&mut h, &self.time);
        self.out.health(&h);
    }

    fn published(&self) -> u64 {
        self.seq
    }
}
