//! The backend-independent camera driver: lifecycle, reconnect with backoff, stall
//! detection, timestamps, drop counting and health.

use std::sync::Arc;
use std::time::Duration;

use viwo_bus::{CameraInfo, DeviceKind, FixedName, LinkState, RgbdFrame};
use viwo_core::component::{Component, Progress};
use viwo_core::time::Clock;
use viwo_core::timesync::{ClockTranslator, TranslatorConfig};

use super::{
    CameraError, CameraLinkSettings, CameraSource, ConfigProblem, FrameMeta, FrameOutputs,
    FrameStamp,
};
use crate::backoff::Backoff;
use crate::health::{DecodeCounters, HealthTracker};
use crate::link::LinkCounters;

const NS_PER_MS: u64 = 1_000_000;
/// How long one `process` call may wait for a frame (3 frame periods at 30 fps: short
/// enough for the runner to notice a shutdown request quickly).
const WAIT: Duration = Duration::from_millis(100);

/// What the driver needs to know about a camera, whatever its backend
/// (`V4l2Config::driver_settings`, `D435Config::driver_settings`).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSettings {
    /// Nominal frame rate, Hz (the device clock's sample period is 1/fps).
    pub fps: f64,
    /// Latency from the stamped instant to the host's receipt when nothing is queued,
    /// µs: removed from the receive time when a frame has no usable timestamp and
    /// from the clock line when the stamp is on the device's clock.
    pub latency_us: u64,
    /// Reconnect and stall settings.
    pub link: CameraLinkSettings,
}

impl CameraSettings {
    /// Every problem (keys relative to the camera's section).
    pub fn problems(&self) -> Vec<ConfigProblem> {
        let mut p = self.link.problems();
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 1000.0) {
            p.push(ConfigProblem::new(
                "fps",
                format!("{} is not a frame rate (0 < fps ≤ 1000)", self.fps),
            ));
        }
        p
    }

    /// The clock translator for a camera's 32-bit µs hardware clock: stamped finely
    /// (no phase recovery), one frame per `1/fps`.
    pub fn device_translator(&self) -> TranslatorConfig {
        TranslatorConfig {
            tick_ns: 1_000,
            wrap_bits: 32,
            nominal_period_ns: Some(self.period_ns()),
            recover_phase: false,
            fixed_latency_ns: self.latency_us * 1_000,
            ..TranslatorConfig::default()
        }
    }

    /// The translator for stamps on an unknown clock (µs, not wrapping; a wall clock may
    /// jump, which the translator takes as a reset).
    pub fn foreign_translator(&self) -> TranslatorConfig {
        TranslatorConfig {
            wrap_bits: 64,
            ..self.device_translator()
        }
    }

    fn period_ns(&self) -> u64 {
        (1e9 / self.fps).round().max(3_000.0) as u64
    }
}

/// Counters of a camera driver (cumulative since construction).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CameraStats {
    /// Frames received from the source.
    pub frames: u64,
    /// Frames published.
    pub published: u64,
    /// Frames lost before the driver (gaps in the device's frame counter).
    pub device_drops: u64,
    /// Frames the outputs refused (not published).
    pub output_errors: u64,
    /// Frames published without images because they did not convert.
    pub convert_errors: u64,
    /// Successful opens.
    pub connects: u64,
    /// Lost streams (errors, unplug, reopen after a long stall).
    pub disconnects: u64,
    /// Stall episodes.
    pub stalls: u64,
    /// Failed open attempts since the last successful one.
    pub failed_attempts: u64,
    /// Bytes received.
    pub bytes: u64,
    /// Frames stamped on the device clock (translated).
    pub device_stamps: u64,
    /// Frames stamped on the host monotonic clock by the kernel.
    pub monotonic_stamps: u64,
    /// Frames stamped on an unknown clock (translated).
    pub foreign_stamps: u64,
    /// Frames without a usable stamp (receive time minus latency).
    pub unstamped: u64,
}

/// Which translator the stamps of the current stream go through (for health).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ClockUse {
    None,
    Device,
    Foreign,
}

/// A camera driver for any [`CameraSource`]: the [`Component`] the daemon runs in the
/// camera thread.
///
/// A missing or unplugged camera is a state, not an exit: `start` reports the first
/// open's error (so a wrong device path or an absent camera is logged clearly at
/// start-up) and `process` keeps reopening with exponential backoff, in state
/// `Connecting` before the first success and `Disconnected` after a loss.
pub struct CameraDriver<S: CameraSource, O: FrameOutputs> {
    source: S,
    out: O,
    clock: Arc<dyn Clock>,
    settings: CameraSettings,
    device_clock: ClockTranslator,
    foreign_clock: ClockTranslator,
    clock_use: ClockUse,
    state: LinkState,
    open: bool,
    backoff: Backoff,
    last_frame_ns: u64,
    last_sequence: Option<u64>,
    seq: u64,
    stats: CameraStats,
    health: HealthTracker,
    info: Option<CameraInfo>,
    last_error: String,
    warned_unavailable: bool,
}

impl<S: CameraSource, O: FrameOutputs> std::fmt::Debug for CameraDriver<S, O> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CameraDriver")
            .field("port", &self.source.port())
            .field("state", &self.state)
            .field("stats", &self.stats)
            .finish()
    }
}

impl<S: CameraSource, O: FrameOutputs> CameraDriver<S, O> {
    /// A driver reading `source` and writing to `out`. Fails only on invalid settings.
    pub fn new(
        source: S,
        settings: CameraSettings,
        clock: Arc<dyn Clock>,
        out: O,
    ) -> Result<Self, CameraError> {
        let problems = settings.problems();
        if !problems.is_empty() {
            return Err(CameraError::Config(problems));
        }
        let device_clock =
            ClockTranslator::new(settings.device_translator()).map_err(CameraError::Clock)?;
        let foreign_clock =
            ClockTranslator::new(settings.foreign_translator()).map_err(CameraError::Clock)?;
        let now = clock.now_ns();
        Ok(CameraDriver {
            source,
            out,
            health: HealthTracker::new(DeviceKind::Camera, 1_000_000_000, now),
            clock,
            backoff: Backoff::new(
                settings.link.reconnect_min_ms,
                settings.link.reconnect_max_ms,
            ),
            settings,
            device_clock,
            foreign_clock,
            clock_use: ClockUse::None,
            state: LinkState::Starting,
            open: false,
            last_frame_ns: now,
            last_sequence: None,
            seq: 0,
            stats: CameraStats::default(),
            info: None,
            last_error: String::new(),
            warned_unavailable: false,
        })
    }

    /// Current state.
    pub fn state(&self) -> LinkState {
        self.state
    }

    /// Counters.
    pub fn stats(&self) -> CameraStats {
        self.stats
    }

    /// The intrinsics of the open camera (None before the first open).
    pub fn info(&self) -> Option<&CameraInfo> {
        self.info.as_ref()
    }

    /// Host time of the next open attempt while the camera is not open, ns.
    pub fn next_retry_ns(&self) -> u64 {
        self.backoff.next_attempt_ns()
    }

    /// The last error text (empty if none).
    pub fn last_error(&self) -> &str {
        &self.last_error
    }

    /// The outputs.
    pub fn outputs(&self) -> &O {
        &self.out
    }

    /// The outputs, mutable (tests switch a [`FrameBuffer`](super::FrameBuffer) to
    /// failing).
    pub fn outputs_mut(&mut self) -> &mut O {
        &mut self.out
    }

    /// The source.
    pub fn source(&self) -> &S {
        &self.source
    }

    /// The source, mutable (tests inject faults into a synthetic source).
    pub fn source_mut(&mut self) -> &mut S {
        &mut self.source
    }

    /// The translator of the device clock (offset, skew, resets).
    pub fn device_clock(&self) -> &ClockTranslator {
        &self.device_clock
    }

    fn try_open(&mut self) -> Result<(), CameraError> {
        if self.state == LinkState::Starting {
            self.state = LinkState::Connecting;
        }
        match self.source.open() {
            Ok(mut info) => {
                let now = self.clock.now_ns();
                info.t_host_ns = now;
                self.open = true;
                self.stats.connects += 1;
                self.stats.failed_attempts = 0;
                self.backoff.succeeded();
                self.last_frame_ns = now;
                self.last_sequence = None;
                // A reopened camera may have been power-cycled: its clock and counter
                // start a new epoch.
                self.device_clock.clear();
                self.foreign_clock.clear();
                self.state = LinkState::Connecting;
                self.warned_unavailable = false;
                tracing::info!(
                    port = self.source.port(),
                    width = info.width,
                    height = info.height,
                    fps = info.fps,
                    device = info.device.as_str(),
                    "camera streaming started"
                );
                self.out.info(&info);
                self.info = Some(info);
                Ok(())
            }
            Err(e) => {
                let now = self.clock.now_ns();
                self.stats.failed_attempts += 1;
                self.last_error = e.to_string();
                self.backoff.failed(now);
                Err(e)
            }
        }
    }

    fn lose_stream(&mut self, why: String, reopen_now: bool) {
        self.source.close();
        self.open = false;
        self.stats.disconnects += 1;
        self.state = LinkState::Disconnected;
        self.backoff.lost(self.clock.now_ns(), reopen_now);
        tracing::warn!(port = self.source.port(), error = %why, "camera lost, reconnecting");
        self.last_error = why;
    }

    fn stamp(&mut self, meta: &FrameMeta) -> (u64, u64) {
        let latency_ns = self.settings.latency_us * 1_000;
        match meta.stamp {
            FrameStamp::DeviceMicros(raw) => {
                self.clock_use = ClockUse::Device;
                self.stats.device_stamps += 1;
                let st = self.device_clock.update(raw, meta.t_rx_ns);
                if st.reset {
                    tracing::warn!(
                        port = self.source.port(),
                        "camera clock jumped: device reset"
                    );
                }
                (st.t_host_ns, st.t_device_ns)
            }
            FrameStamp::ForeignMicros(us) => {
                self.clock_use = ClockUse::Foreign;
                self.stats.foreign_stamps += 1;
                let st = self.foreign_clock.update_raw(us, meta.t_rx_ns);
                (st.t_host_ns, st.t_device_ns)
            }
            FrameStamp::HostMonotonic { t_ns, device_ns } => {
                self.clock_use = ClockUse::None;
                self.stats.monotonic_stamps += 1;
                // A stamp after the receipt would be a driver bug; never publish a frame
                // from the future.
                (t_ns.min(meta.t_rx_ns), device_ns)
            }
            FrameStamp::None => {
                self.clock_use = ClockUse::None;
                self.stats.unstamped += 1;
                (meta.t_rx_ns.saturating_sub(latency_ns), 0)
            }
        }
    }

    fn handle_frame(&mut self, meta: FrameMeta) {
        self.stats.frames += 1;
        self.stats.bytes += meta.bytes;
        if let Some(s) = meta.sequence {
            if let Some(last) = self.last_sequence
                && s > last
            {
                self.stats.device_drops += s - last - 1;
            }
            // A counter that goes back restarted (device reset): no drops inferred.
            self.last_sequence = Some(s);
        }
        let (t_host_ns, t_device_ns) = self.stamp(&meta);
        self.seq += 1;
        let seq = self.seq;
        let mut fill_err = None;
        let source = &mut self.source;
        let r = self.out.frame(&mut |f: &mut RgbdFrame| {
            f.seq = seq;
            f.t_host_ns = t_host_ns;
            f.t_rx_ns = meta.t_rx_ns;
            f.t_device_ns = t_device_ns;
            if let Err(e) = source.fill(f) {
                // Consumers skip frames without the HAS_* flags.
                f.flags = 0;
                fill_err = Some(e);
            }
        });
        self.source.release();
        match r {
            Ok(()) => self.stats.published += 1,
            Err(e) => {
                self.stats.output_errors += 1;
                let e = CameraError::Output(e);
                tracing::warn!(port = self.source.port(), error = %e, "camera frame lost");
                self.last_error = e.to_string();
            }
        }
        if let Some(e) = fill_err {
            self.stats.convert_errors += 1;
            tracing::debug!(port = self.source.port(), error = %e, "camera frame did not convert");
            self.last_error = e.to_string();
        }
        self.health.sample(meta.t_rx_ns);
        self.last_frame_ns = meta.t_rx_ns;
        self.state = LinkState::Streaming;
    }

    fn publish_health(&mut self, now: u64) {
        let src = self.source.stats();
        let drops = self.stats.device_drops + self.stats.output_errors;
        let link = LinkCounters {
            connects: self.stats.connects,
            disconnects: self.stats.disconnects,
            stalls: self.stats.stalls,
            units: self.stats.bytes,
        };
        let dec = DecodeCounters {
            frames: self.stats.frames,
            framing_errors: self.stats.convert_errors + src.corrupt,
            ..DecodeCounters::default()
        };
        let resets = self.device_clock.resets() + self.foreign_clock.resets();
        let mut h = self.health.report(
            now,
            self.state,
            self.source.port(),
            &self.last_error,
            self.stats.published,
            drops,
            resets,
            link,
            dec,
        );
        match self.clock_use {
            ClockUse::Device => crate::health::add_clock(&mut h, &self.device_clock),
            ClockUse::Foreign => crate::health::add_clock(&mut h, &self.foreign_clock),
            ClockUse::None => {}
        }
        h.port = FixedName::new(self.source.port());
        self.out.health(&h);
    }

    fn report_if_due(&mut self) {
        let now = self.clock.now_ns();
        if self.health.due(now, self.state) {
            self.publish_health(now);
        }
    }
}

impl<S: CameraSource, O: FrameOutputs> Component for CameraDriver<S, O> {
    type Error = CameraError;

    fn name(&self) -> &str {
        "camera"
    }

    /// Opens the camera once. On failure the error (retryable: no device yet) is
    /// returned and reported; `process` keeps retrying with backoff.
    fn start(&mut self) -> Result<(), CameraError> {
        let r = self.try_open();
        let now = self.clock.now_ns();
        self.publish_health(now);
        r
    }

    fn process(&mut self) -> Result<Progress, CameraError> {
        if !self.open {
            let now = self.clock.now_ns();
            if !self.backoff.ready(now) {
                let until = self
                    .backoff
                    .next_attempt_ns()
                    .min(now + WAIT.as_nanos() as u64);
                self.clock.sleep_until_ns(until);
                self.report_if_due();
                return Ok(Progress::Idle);
            }
            let r = self.try_open();
            self.report_if_due();
            return match r {
                Ok(()) => Ok(Progress::Worked),
                Err(e) if !e.is_retryable() => Err(e),
                Err(e) => {
                    // A camera that is not there is a state (reported in health), not an
                    // error of this step: warn once per outage.
                    if !self.warned_unavailable {
                        self.warned_unavailable = true;
                        tracing::warn!(
                            port = self.source.port(),
                            error = %e,
                            "camera not available, retrying with backoff"
                        );
                    }
                    Ok(Progress::Idle)
                }
            };
        }
        let progress = match self.source.next_frame(WAIT) {
            Ok(Some(meta)) => {
                self.handle_frame(meta);
                Progress::Worked
            }
            Ok(None) => {
                let now = self.clock.now_ns();
                let quiet_ms = now.saturating_sub(self.last_frame_ns) / NS_PER_MS;
                if quiet_ms >= self.settings.link.reopen_after_ms {
                    self.lose_stream(format!("no frame for {quiet_ms} ms, reopening"), true);
                } else if quiet_ms >= self.settings.link.stall_timeout_ms
                    && self.state != LinkState::Stalled
                {
                    self.state = LinkState::Stalled;
                    self.stats.stalls += 1;
                    self.last_error = format!("no frame for {quiet_ms} ms");
                    tracing::warn!(port = self.source.port(), quiet_ms, "camera stalled");
                }
                Progress::Idle
            }
            Err(e) => {
                self.lose_stream(e.to_string(), false);
                Progress::Worked
            }
        };
        self.report_if_due();
        Ok(progress)
    }

    fn stop(&mut self) {
        if self.open {
            self.source.close();
            self.open = false;
        }
        self.state = LinkState::Stopped;
        let now = self.clock.now_ns();
        self.publish_health(now);
    }

    fn is_fatal(&self, err: &CameraError) -> bool {
        !err.is_retryable()
    }
}
