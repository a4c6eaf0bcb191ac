//! Device clock → host monotonic time, one [`ClockTranslator`] per device.
//!
//! Every device stamps its samples with its own counter (Hi226: u32 ms since power-up;
//! STM32: u32 µs timer, wraps every 71.6 min; the D435: a hardware µs clock). The
//! translator turns those stamps into host monotonic ns — the time the sample was taken,
//! not the time it was read — without any help from the device beyond the stamps.
//!
//! # Method
//!
//! **Unwrapping and resets.** The raw counter (`wrap_bits` wide, `tick_ns` per tick) is
//! unwrapped against the host time that passed since the previous sample. A device
//! cannot have advanced more than the host did (times `1 + max_skew`, plus
//! `reset_tolerance_ns` for the delay the previous sample may have had): a step back, or
//! a step forward beyond that, means the device restarted (or its clock was set), and the
//! translator starts over. A reset that hides in a gap (the counter restarts at a value
//! that looks like plausible progress) shows up as every later sample arriving late
//! against the clock line: if all samples are more than `late_reset_ns` late for
//! `reset_tolerance_ns` of host time, that is a reset too. A USB stall does not trigger
//! it: the held frames are delivered together, within one instant of host time. Each
//! reset is counted once ([`ClockTranslator::resets`]) and flagged on the [`Stamp`] of
//! the first sample of the new epoch.
//!
//! **One-way lower hull.** Each sample gives a point (device time x, host receive time
//! y). The receive time is the true sample time plus the fixed latency plus a queueing
//! delay that is never negative, so every point lies on or above the line
//! `y = clock(x) + fixed latency`, and the points closest to it are the ones that were
//! not delayed. The translator keeps the lowest point (relative to the current line) of
//! each `bucket_ns` of device time over the last `window_ns`, builds the lower convex
//! hull of those points when a bucket closes (O(buckets), amortized over the samples of
//! a bucket) and takes the hull edge above the (sample-count weighted) mean device time
//! of the window. That edge is the solution of the linear program "the line below all
//! points with the least total vertical distance to them" (Moon, Skelly & Towsley,
//! 1999), which is also the maximum-likelihood line when queueing delays are
//! exponential. The alternative, the edge at the most recent time, always ends at the
//! newest point, whose random delay would tilt the slope every time; the mean-distance
//! edge is supported by the least-delayed points of the whole window. The slope is
//! capped at ±`max_skew_ppm`; a capped line is moved up until it touches the hull. Until
//! the window spans `min_span_ns` the slope is not trusted: the translator uses the
//! last slope it had (nominal rate, 0 ppm, at the very start) and the lowest point.
//!
//! **Fixed latency.** The one-way method finds the line of *minimum* receive delay; it
//! cannot tell how large that minimum is. That part — device processing, the
//! transmission of the frame at the baud rate ([`frame_latency_ns`]) and the USB
//! adapter's latency — is configured as `fixed_latency_ns` and subtracted, or measured
//! with two-way pings where the device answers them.
//!
//! **Sub-tick phase from the sample period.** When the sample instants are not locked to
//! the counter's ticks (the Hi226's sensor samples on its own oscillator, its 1 ms field
//! comes from the MCU), every stamp carries a different quantization error of up to
//! 1 ms. When `nominal_period_ns` is set the translator numbers the samples: n advances
//! by round(Δdevice / period) (robust to drops; the period is corrected for a rate error
//! measured over ≥ 10 s, so long gaps stay right), which also gives the drop count. With
//! `recover_phase`, the hull uses the continuous device time x = t0 + n·period instead of
//! the counter, so the quantization never enters the stamps: the unknown sub-tick phase
//! of t0 is a constant that the hull's offset absorbs. Any mismatch between the real and
//! the nominal period shows up as skew and is estimated with it (so `max_skew_ppm` must
//! cover the sampling oscillator's error too).
//!
//! **Two-way.** For a ping sent at host t1, stamped by the device at t2 (device time of
//! receipt) and answered at host t3, a symmetric link puts t2 at host (t1 + t3) / 2. The
//! translator keeps the last 128 pings (at most two windows old) and sets the fixed
//! latency to a weighted mean of `hull(t2) − (t1 + t3) / 2`: a ping whose round trip
//! exceeds the best one by q has an asymmetry error spread over ±q/2, so it gets the
//! weight 1/(q + q₀)² (q₀ the ⅛-quantile excess, so the single best ping does not take
//! all the weight). With iid up and down delays the errors average out by symmetry. The
//! hull supplies skew and shape from hundreds of samples per second; the pings supply
//! the one constant the hull cannot see. Device processing between receipt and reply
//! biases the estimate by half its duration; an asymmetric link by half the asymmetry.
//!
//! **Uncertainty.** [`ClockTranslator::uncertainty_ns`] is a model, not a measurement.
//! With μ the mean queueing delay (estimated robustly as median(k·h)/ln 2 over the
//! buckets, h the height of a bucket's lowest point above the line and k its sample
//! count: the minimum of k exponential delays is exponential with mean μ/k), N samples
//! in a window spanning T: the offset at the window centre has σ₀ = 4μ/N (the support
//! points are the least delayed of about N/2 samples each, which gives 2μ/N; the extra
//! factor 2 is calibrated on the synthetic devices of the tests) and the rate
//! σ_r = 2√2·σ₀/T, so at distance d from the centre σ² = σ₀² + (σ_r·d)² + q² + σ_lat²,
//! with q the counter quantization (tick/√12; 0 with phase recovery) and σ_lat the
//! standard error of the two-way latency (1/√(12·Σw) with the weights above; 0 when the
//! latency is configured, which is taken as exact). Before lock the slope is only known
//! to within the cap: the rate term is max_skew·d. The errors are heavy-tailed: in the
//! tests about 90 % fall within 1σ and 99.8 % within 3σ.
//!
//! # Example
//!
//! ```
//! use viwo_core::timesync::{ClockTranslator, TranslatorConfig, frame_latency_ns};
//!
//! // Hi226: ms counter, 200 Hz, packet 0x91 (82 bytes) at 460800 baud + 0.3 ms adapter.
//! let mut imu_clock = ClockTranslator::new(TranslatorConfig {
//!     tick_ns: 1_000_000,
//!     wrap_bits: 32,
//!     nominal_period_ns: Some(5_000_000),
//!     recover_phase: true,
//!     fixed_latency_ns: frame_latency_ns(82, 460_800, 300_000),
//!     max_skew_ppm: 1_000.0,
//!     ..TranslatorConfig::default()
//! })?;
//! // Per frame: the device's time field and the host time read() returned.
//! let stamp = imu_clock.update(1_840_392, 5_000_000_000);
//! assert!(!stamp.reset);
//! assert_eq!(stamp.t_host_ns, 5_000_000_000 - imu_clock.config().fixed_latency_ns);
//! # Ok::<(), viwo_core::timesync::TimeSyncError>(())
//! ```
//!
//! The translator is pure (no clock, no IO) and allocates only in
//! [`ClockTranslator::new`] (checked by `tests/timesync_alloc.rs`).

use std::collections::VecDeque;

use serde::Deserialize;
use thiserror::Error;

use crate::config::{ConfigProblem, join};
use crate::time::NS_PER_S;

/// Pings kept for the two-way estimate (64 s at 2 Hz; pings older than two windows also
/// leave).
const PING_CAPACITY: usize = 128;
/// Pings needed before the two-way latency replaces the configured one.
const MIN_PINGS: usize = 4;
/// σ₀ = this × μ / N in the uncertainty model. The order statistics of the support
/// points give 2; 4 makes the reported σ match the RMS error measured against the
/// synthetic devices of `tests/timesync.rs` (the bucket minima and the window start
/// add to the ideal).
const SIGMA0_PER_MU_N: f64 = 4.0;
/// Device time span over which the sample-period rate error must have been observed
/// before it is used to number samples across gaps: over a shorter span the counter
/// quantization would dominate the estimate.
const PERIOD_RATE_SPAN_NS: u64 = 10 * NS_PER_S;

/// Configuration of one device's [`ClockTranslator`].
///
/// Defaults (µs counter, 32 bits, 40 s window, ±200 ppm) fit the STM32; see the
/// crate README for the Hi226 settings.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TranslatorConfig {
    /// Resolution of the device counter, ns per tick (1_000_000 for a ms counter,
    /// 1_000 for µs).
    pub tick_ns: u64,
    /// Width of the device counter, bits (1..=64); it wraps at 2^wrap_bits ticks.
    pub wrap_bits: u32,
    /// The device's nominal sample period in device time, ns, when it samples on its own
    /// timer. Enables sample numbering (drop counts, [`Stamp::index`]).
    pub nominal_period_ns: Option<u64>,
    /// Use the continuous time t0 + n·period instead of the counter for the clock
    /// estimate (needs `nominal_period_ns`). For counters coarser than the accuracy
    /// wanted (the Hi226's 1 ms field); leave off where the device stamps each sample
    /// finely but not on a strict period.
    pub recover_phase: bool,
    /// Latency from the sample instant until the host reads the frame when nothing is
    /// queued, ns: device processing + frame transmission + adapter latency. Subtracted
    /// from every stamp; replaced by the two-way estimate once pings are available.
    pub fixed_latency_ns: u64,
    /// Length of the sliding window of points the clock line is fitted to, device ns.
    pub window_ns: u64,
    /// Width of the buckets the window is kept in (one lowest point each), device ns.
    pub bucket_ns: u64,
    /// Span of data needed before the slope is estimated from the hull, device ns.
    pub min_span_ns: u64,
    /// Largest rate difference between the device clock and the host clock that is
    /// believed, ppm. Slopes beyond it are capped.
    pub max_skew_ppm: f64,
    /// How far the device counter may run ahead of the host's elapsed time before it is
    /// taken as a reset (covers the delay of the previous frame), and how long samples
    /// must stay late before that is taken as a reset, host ns.
    pub reset_tolerance_ns: u64,
    /// Lateness against the clock line that, held for `reset_tolerance_ns`, means the
    /// device clock jumped back, ns.
    pub late_reset_ns: u64,
}

impl Default for TranslatorConfig {
    fn default() -> Self {
        TranslatorConfig {
            tick_ns: 1_000,
            wrap_bits: 32,
            nominal_period_ns: None,
            recover_phase: false,
            fixed_latency_ns: 0,
            window_ns: 40 * NS_PER_S,
            bucket_ns: 250_000_000,
            min_span_ns: 2 * NS_PER_S,
            max_skew_ppm: 200.0,
            reset_tolerance_ns: NS_PER_S,
            late_reset_ns: 100_000_000,
        }
    }
}

impl TranslatorConfig {
    /// Checks the configuration; returns every problem found.
    pub fn validate(&self) -> Result<(), TimeSyncError> {
        let mut p = Vec::new();
        let mut bad = |key: &str, reason: &str| p.push(ConfigProblem::new(key, reason));
        if self.tick_ns == 0 {
            bad("tick_ns", "must be > 0");
        }
        if !(1..=64).contains(&self.wrap_bits) {
            bad("wrap_bits", "must be in 1..=64");
        } else if self.tick_ns > 0 {
            let wrap_ns = (1u128 << self.wrap_bits) * u128::from(self.tick_ns);
            if wrap_ns < 4 * u128::from(self.reset_tolerance_ns.max(1)) {
                bad(
                    "wrap_bits",
                    "the counter wraps in less than 4 × reset_tolerance_ns: it cannot be unwrapped reliably",
                );
            }
        }
        match self.nominal_period_ns {
            Some(period) if period <= 2 * self.tick_ns => {
                bad(
                    "nominal_period_ns",
                    "must be more than 2 counter ticks, or samples cannot be numbered",
                );
            }
            None if self.recover_phase => {
                bad("recover_phase", "needs nominal_period_ns");
            }
            _ => {}
        }
        if self.bucket_ns == 0 {
            bad("bucket_ns", "must be > 0");
        } else if self.window_ns < 2 * self.bucket_ns {
            bad(
                "window_ns",
                "must hold at least two buckets (2 × bucket_ns)",
            );
        }
        if self.min_span_ns >= self.window_ns {
            bad("min_span_ns", "must be shorter than window_ns");
        }
        if !(self.max_skew_ppm.is_finite() && self.max_skew_ppm > 0.0 && self.max_skew_ppm < 1e5) {
            bad("max_skew_ppm", "must be in (0, 100000)");
        }
        if self.reset_tolerance_ns == 0 {
            bad("reset_tolerance_ns", "must be > 0");
        }
        if self.late_reset_ns == 0 {
            bad("late_reset_ns", "must be > 0");
        }
        if p.is_empty() {
            Ok(())
        } else {
            Err(TimeSyncError::InvalidConfig(p))
        }
    }
}

/// Transmission time of an `frame_bytes` frame at `baud` on an 8N1 line (10 bits per
/// byte) plus `extra_ns` (device processing, USB adapter latency), ns: a value for
/// [`TranslatorConfig::fixed_latency_ns`].
pub fn frame_latency_ns(frame_bytes: u64, baud: u32, extra_ns: u64) -> u64 {
    let bits = u128::from(frame_bytes) * 10 * u128::from(NS_PER_S);
    let tx = bits / u128::from(baud.max(1));
    u64::try_from(tx)
        .unwrap_or(u64::MAX)
        .saturating_add(extra_ns)
}

/// Errors of the clock translator.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TimeSyncError {
    /// The configuration is inconsistent; fix the listed keys.
    #[error("invalid clock translator config: {}", join(.0))]
    InvalidConfig(Vec<ConfigProblem>),
    /// A two-way sample arrived before any device sample, so its device time cannot be
    /// unwrapped; send the next ping after the first sample.
    #[error("two-way sample before the first device sample: nothing to place it against")]
    NoSamples,
    /// The pong was received before the ping was sent: the host times are swapped or
    /// from different clocks.
    #[error("two-way sample with t3 = {t3_host_ns} ns before t1 = {t1_host_ns} ns")]
    PingOrder {
        /// Host time the ping was sent, ns.
        t1_host_ns: u64,
        /// Host time the pong was received, ns.
        t3_host_ns: u64,
    },
    /// The device time in the pong does not fall between send and receipt on the
    /// current clock line (a pong from before a device reset, or a mismatched sequence
    /// number); it was ignored.
    #[error(
        "two-way sample inconsistent with the clock line by {by_ns} ns (stale pong or device reset?); ignored"
    )]
    PingInconsistent {
        /// How far the device time lies outside the ping's send..receive span, ns.
        by_ns: i64,
    },
}

impl TimeSyncError {
    /// Whether trying again (with the next sample or ping) can succeed.
    pub fn is_retryable(&self) -> bool {
        !matches!(self, TimeSyncError::InvalidConfig(_))
    }
}

/// The translation of one device sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Stamp {
    /// Host monotonic time at which the sample was taken, ns (the line's value with the
    /// fixed latency removed, and never later than the receive time minus that latency).
    pub t_host_ns: u64,
    /// The device counter unwrapped, ns (continuous across wraps; restarts at the raw
    /// value after a reset).
    pub t_device_ns: u64,
    /// Sample number since the start of the epoch (first sample 0; counts drops when
    /// `nominal_period_ns` is set, otherwise counts samples received).
    pub index: u64,
    /// Samples missing between the previous sample and this one (0 without a nominal
    /// period, and for the first sample of an epoch).
    pub dropped_before: u64,
    /// This sample starts a new epoch because the device reset (reported once).
    pub reset: bool,
}

/// How far the translator has got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SyncState {
    /// No sample yet.
    Unsynced,
    /// Too little data for a slope: lowest point with the last known (or nominal) rate.
    Coarse,
    /// Offset and skew from the lower hull of the window.
    Locked,
}

/// What one two-way sample gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PingResult {
    /// Round trip of this ping, ns.
    pub rtt_ns: u64,
    /// The two-way fixed-latency estimate now in effect, ns (None until enough pings).
    pub latency_ns: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Pt {
    /// Device time (continuous), ns.
    x: u64,
    /// Host receive time, ns.
    y: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Bucket {
    id: u64,
    p: Pt,
    count: u32,
}

/// `y = ya + (x − xa)·(1 + rate_m1)`: host receive time (minimum delay) at device time x.
/// The rate is kept as its difference from 1 and distances as exact integers so
/// nothing cancels in f64 far from the anchor. Distances go through i64 (ample: 292
/// years) because i64 ↔ f64 is one instruction and i128 ↔ f64 a library call.
#[derive(Debug, Clone, Copy, Default)]
struct Line {
    xa: u64,
    ya: u64,
    rate_m1: f64,
}

impl Line {
    fn eval(&self, x: i128) -> i128 {
        let dx = x - i128::from(self.xa);
        let slew = (dx as i64 as f64 * self.rate_m1).round() as i64;
        i128::from(self.ya) + dx + i128::from(slew)
    }

    /// Height of `p` above the line, ns.
    fn height(&self, p: Pt) -> f64 {
        let dx = p.x.wrapping_sub(self.xa) as i64;
        let dy = p.y.wrapping_sub(self.ya) as i64;
        dy.wrapping_sub(dx) as f64 - dx as f64 * self.rate_m1
    }

    fn through(p: Pt, rate_m1: f64) -> Line {
        Line {
            xa: p.x,
            ya: p.y,
            rate_m1,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Epoch {
    raw_last: u64,
    dev_ns_last: u64,
    t_rx_last: u64,
    /// Device time of the epoch's first sample, ns (origin of n·period and of buckets).
    dev_origin: u64,
    x_last: u64,
    n_last: u64,
}

#[derive(Debug, Clone, Copy)]
struct Ping {
    x: u64,
    /// (t1 + t3) / 2, host ns.
    mid: u64,
    rtt: u64,
    t3: u64,
}

#[derive(Debug, Clone, Copy)]
struct TwoWay {
    latency_ns: f64,
    sigma_ns: f64,
}

/// Inputs of the uncertainty model, refreshed with the line.
#[derive(Debug, Clone, Copy, Default)]
struct ErrModel {
    sigma0_ns: f64,
    sigma_rate: f64,
    x_centre: u64,
}

/// Translates one device's clock to host monotonic ns (see the [module docs](self)).
#[derive(Debug, Clone)]
pub struct ClockTranslator {
    cfg: TranslatorConfig,
    mask: u64,
    wrap_ticks: u128,
    window_buckets: u64,
    rate_lo: f64,
    rate_hi: f64,
    ep: Option<Epoch>,
    open: Bucket,
    closed: VecDeque<Bucket>,
    hull: Vec<Pt>,
    scratch: Vec<f64>,
    line: Line,
    fallback_rate_m1: f64,
    state: SyncState,
    err: ErrModel,
    pings: VecDeque<Ping>,
    two_way: Option<TwoWay>,
    latency_ns: i128,
    resets: u64,
    late_since: Option<u64>,
    last: Stamp,
}

impl ClockTranslator {
    /// A translator for one device; all buffers are allocated here.
    pub fn new(cfg: TranslatorConfig) -> Result<Self, TimeSyncError> {
        cfg.validate()?;
        let cap = cfg.max_skew_ppm * 1e-6;
        let window_buckets = cfg.window_ns.div_ceil(cfg.bucket_ns);
        let n_buckets = usize::try_from(window_buckets).unwrap_or(usize::MAX / 2) + 2;
        let closed = VecDeque::with_capacity(n_buckets);
        // The hull and the scratch hold at most what `closed` can hold.
        let n_buckets = closed.capacity();
        Ok(ClockTranslator {
            mask: if cfg.wrap_bits >= 64 {
                u64::MAX
            } else {
                (1u64 << cfg.wrap_bits) - 1
            },
            wrap_ticks: 1u128 << cfg.wrap_bits,
            window_buckets,
            // skew s (device rate / host rate − 1) in ±cap ⇔ host-per-device slope
            // 1/(1+s) − 1 in this range.
            rate_lo: 1.0 / (1.0 + cap) - 1.0,
            rate_hi: 1.0 / (1.0 - cap) - 1.0,
            ep: None,
            open: Bucket::default(),
            closed,
            hull: Vec::with_capacity(n_buckets),
            scratch: Vec::with_capacity(n_buckets),
            line: Line::default(),
            fallback_rate_m1: 0.0,
            state: SyncState::Unsynced,
            err: ErrModel::default(),
            pings: VecDeque::with_capacity(PING_CAPACITY),
            two_way: None,
            latency_ns: i128::from(cfg.fixed_latency_ns),
            resets: 0,
            late_since: None,
            last: Stamp::default(),
            cfg,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TranslatorConfig {
        &self.cfg
    }

    /// Feeds one sample: its raw 32-bit device counter and the host time its frame was
    /// read, ns. Returns the sample's host stamp.
    pub fn update(&mut self, raw: u32, t_rx_ns: u64) -> Stamp {
        self.update_raw(u64::from(raw), t_rx_ns)
    }

    /// [`update`](Self::update) for counters wider than 32 bits (`wrap_bits` up to 64);
    /// bits above `wrap_bits` are ignored.
    pub fn update_raw(&mut self, raw: u64, t_rx_ns: u64) -> Stamp {
        let raw = raw & self.mask;
        let Some(ep) = self.ep else {
            return self.start_epoch(raw, t_rx_ns, false);
        };
        let Some(ticks) = self.advance(&ep, raw, t_rx_ns) else {
            return self.start_epoch(raw, t_rx_ns, true);
        };
        let step_ns = ticks.saturating_mul(self.cfg.tick_ns);
        let dev_ns = ep.dev_ns_last.saturating_add(step_ns);
        let (n, dropped_before) = match self.cfg.nominal_period_ns {
            Some(period) => {
                let period = period as f64 * (1.0 + self.period_rate_error(&ep));
                let dn = (step_ns as f64 / period).round() as u64;
                (ep.n_last + dn, dn.saturating_sub(1))
            }
            None => (ep.n_last + 1, 0),
        };
        let x = self.x_of(ep.dev_origin, n, dev_ns);
        let p = Pt { x, y: t_rx_ns };

        if self.line.height(p) > self.cfg.late_reset_ns as f64 {
            match self.late_since {
                None => self.late_since = Some(t_rx_ns),
                Some(since) if t_rx_ns.saturating_sub(since) >= self.cfg.reset_tolerance_ns => {
                    return self.start_epoch(raw, t_rx_ns, true);
                }
                Some(_) => {}
            }
        } else {
            self.late_since = None;
        }

        self.ep = Some(Epoch {
            raw_last: raw,
            dev_ns_last: dev_ns,
            t_rx_last: t_rx_ns,
            dev_origin: ep.dev_origin,
            x_last: x,
            n_last: n,
        });
        self.insert(p, ep.dev_origin);
        if self.state != SyncState::Locked && self.line.height(p) < 0.0 {
            // Before lock the line is "lowest point at the fallback rate": follow new lows.
            self.line = Line::through(p, self.line.rate_m1);
        }
        self.last = Stamp {
            t_host_ns: self.after_last(self.stamp_of(x, t_rx_ns)),
            t_device_ns: dev_ns,
            index: n,
            dropped_before,
            reset: false,
        };
        self.last
    }

    /// Host time (ns) at which the device clock read `t_device_ns` (unwrapped, as in
    /// [`Stamp::t_device_ns`] of this epoch). None before the first sample. This is the
    /// clock line alone; [`update`](Self::update) also caps a sample's stamp at its
    /// receive time minus the latency.
    pub fn translate(&self, t_device_ns: u64) -> Option<u64> {
        let ep = self.ep?;
        let x = self.x_of_device(&ep, i128::from(t_device_ns));
        Some(clamp_u64(self.line.eval(x) - self.latency_ns))
    }

    /// Host time (ns) of a raw device counter value near the latest sample (within half
    /// the wrap range), e.g. a stamp in a message that is not a sample.
    pub fn translate_raw(&self, raw: u32) -> Option<u64> {
        let ep = self.ep?;
        let dev = self.unwrap_near(&ep, u64::from(raw));
        let x = self.x_of_device(&ep, dev);
        Some(clamp_u64(self.line.eval(x) - self.latency_ns))
    }

    /// Adds a two-way sample: ping sent at host `t1_host_ns`, stamped `device_raw` by the
    /// device on receipt, pong received at host `t3_host_ns`. Uses the link's symmetry
    /// to measure the fixed latency (see the [module docs](self)).
    pub fn add_two_way(
        &mut self,
        t1_host_ns: u64,
        device_raw: u32,
        t3_host_ns: u64,
    ) -> Result<PingResult, TimeSyncError> {
        let ep = self.ep.ok_or(TimeSyncError::NoSamples)?;
        if t3_host_ns < t1_host_ns {
            return Err(TimeSyncError::PingOrder {
                t1_host_ns,
                t3_host_ns,
            });
        }
        let dev = self.unwrap_near(&ep, u64::from(device_raw) & self.mask);
        let x = self.x_of_device(&ep, dev);
        // The device stamped the ping between t1 and t3, so the line (which includes the
        // unknown latency, at most the tolerance) must put it there.
        let h = self.line.eval(x);
        let lo = i128::from(t1_host_ns) - i128::from(self.cfg.reset_tolerance_ns);
        let hi = i128::from(t3_host_ns) + i128::from(self.cfg.reset_tolerance_ns);
        if h < lo || h > hi || x < 0 {
            let by = if h < lo { h - lo } else { h - hi };
            return Err(TimeSyncError::PingInconsistent {
                by_ns: i64::try_from(by).unwrap_or(i64::MAX),
            });
        }
        let rtt = t3_host_ns - t1_host_ns;
        if self.pings.len() == PING_CAPACITY {
            self.pings.pop_front();
        }
        self.pings.push_back(Ping {
            x: clamp_u64(x),
            mid: t1_host_ns + rtt / 2,
            rtt,
            t3: t3_host_ns,
        });
        // The latency is a property of the link and does not drift like the clocks:
        // pings may stay longer than samples (the line is extrapolated back to them).
        let keep_ns = self.cfg.window_ns.saturating_mul(2);
        while self
            .pings
            .front()
            .is_some_and(|p| p.t3.saturating_add(keep_ns) < t3_host_ns)
        {
            self.pings.pop_front();
        }
        self.refresh_two_way();
        Ok(PingResult {
            rtt_ns: rtt,
            latency_ns: self.two_way.map(|t| t.latency_ns),
        })
    }

    /// Host − device at the latest sample, ns (its [`Stamp::t_host_ns`] −
    /// [`Stamp::t_device_ns`]). None before the first sample.
    pub fn offset_ns(&self) -> Option<i64> {
        self.ep?;
        let d = i128::from(self.last.t_host_ns) - i128::from(self.last.t_device_ns);
        Some(i64::try_from(d).unwrap_or(if d < 0 { i64::MIN } else { i64::MAX }))
    }

    /// Rate error of the device clock against the host clock, ppm (positive: the device
    /// clock runs fast). With `recover_phase` this is the rate of t0 + n·period, so it
    /// also contains any error of the nominal period.
    pub fn skew_ppm(&self) -> f64 {
        -self.line.rate_m1 / (1.0 + self.line.rate_m1) * 1e6
    }

    /// 1σ uncertainty of the latest sample's stamp, ns (the model in the
    /// [module docs](self)); infinite before the first sample.
    pub fn uncertainty_ns(&self) -> f64 {
        let Some(ep) = self.ep else {
            return f64::INFINITY;
        };
        let q = if self.cfg.recover_phase {
            0.0
        } else {
            self.cfg.tick_ns as f64 / 12f64.sqrt()
        };
        let lat = self.two_way.map_or(0.0, |t| t.sigma_ns);
        let rate_part = match self.state {
            SyncState::Locked => {
                self.err.sigma_rate * signed_diff(ep.x_last, self.err.x_centre).abs()
            }
            _ => self.cfg.max_skew_ppm * 1e-6 * signed_diff(ep.x_last, self.line.xa).abs(),
        };
        (self.err.sigma0_ns.powi(2) + rate_part.powi(2) + q * q + lat * lat).sqrt()
    }

    /// The fixed latency being subtracted, ns: the two-way estimate when there is one,
    /// otherwise `fixed_latency_ns`.
    pub fn latency_ns(&self) -> f64 {
        self.two_way
            .map_or(self.cfg.fixed_latency_ns as f64, |t| t.latency_ns)
    }

    /// The two-way fixed-latency estimate, ns, once enough pings arrived.
    pub fn two_way_latency_ns(&self) -> Option<f64> {
        self.two_way.map(|t| t.latency_ns)
    }

    /// Device resets detected so far.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// How far the translator has got.
    pub fn state(&self) -> SyncState {
        self.state
    }

    /// The stamp of the latest sample (all zero before the first).
    pub fn last_stamp(&self) -> Stamp {
        self.last
    }

    /// Forgets everything learnt from samples (for a different device on the same
    /// port); the next sample starts a new epoch without counting a reset. The two-way
    /// latency estimate, a property of the link, is kept.
    pub fn clear(&mut self) {
        self.ep = None;
        self.closed.clear();
        self.pings.clear();
        self.state = SyncState::Unsynced;
        self.fallback_rate_m1 = 0.0;
        self.err = ErrModel::default();
        self.late_since = None;
        self.last = Stamp::default();
    }

    // ---- internals -------------------------------------------------------------------

    fn start_epoch(&mut self, raw: u64, t_rx_ns: u64, reset: bool) -> Stamp {
        if reset {
            self.resets += 1;
        }
        let dev_ns = raw.saturating_mul(self.cfg.tick_ns);
        let p = Pt {
            x: dev_ns,
            y: t_rx_ns,
        };
        self.ep = Some(Epoch {
            raw_last: raw,
            dev_ns_last: dev_ns,
            t_rx_last: t_rx_ns,
            dev_origin: dev_ns,
            x_last: dev_ns,
            n_last: 0,
        });
        self.closed.clear();
        // Old pings live on the old device timeline; the latency estimate stays valid.
        self.pings.clear();
        self.open = Bucket { id: 0, p, count: 1 };
        // Same oscillator after a reset: keep its rate as the starting guess.
        self.line = Line::through(p, self.fallback_rate_m1);
        self.state = SyncState::Coarse;
        self.err = ErrModel::default();
        self.late_since = None;
        self.last = Stamp {
            t_host_ns: self.after_last(self.stamp_of(dev_ns, t_rx_ns)),
            t_device_ns: dev_ns,
            index: 0,
            dropped_before: 0,
            reset,
        };
        self.last
    }

    /// Device ticks elapsed since the previous sample, or None if the counter cannot
    /// have got there from the previous value (a reset).
    fn advance(&self, ep: &Epoch, raw: u64, t_rx_ns: u64) -> Option<u64> {
        let d = raw.wrapping_sub(ep.raw_last) & self.mask;
        let dt_host = t_rx_ns.saturating_sub(ep.t_rx_last) as f64;
        let tick = self.cfg.tick_ns as f64;
        let cap = self.cfg.max_skew_ppm * 1e-6;
        let tol = self.cfg.reset_tolerance_ns as f64;
        // The device may have run ahead of the host's elapsed time by the delay the
        // previous frame had (≤ tol); it may lag by any amount (this frame is delayed).
        let max_ticks = ((dt_host * (1.0 + cap) + tol) / tick).floor();
        if d as f64 > max_ticks {
            return None;
        }
        let m = self.wrap_ticks as f64;
        let k_max = ((max_ticks - d as f64) / m).floor();
        let k = ((dt_host / tick - d as f64) / m).round().clamp(0.0, k_max);
        let ticks = u128::from(d) + (k as u128) * self.wrap_ticks;
        if k >= 1.0 || dt_host >= 0.5 * m * tick {
            // Across a long gap the wrap count comes from host time alone; then a device
            // that advanced clearly less than the host did has restarted.
            let min_ticks = (dt_host * (1.0 - cap) - tol) / tick;
            if (ticks as f64) < min_ticks {
                return None;
            }
        }
        u64::try_from(ticks).ok()
    }

    /// Rate error of the real sample period against the nominal one, measured from the
    /// counter over the epoch (0 until it spans `PERIOD_RATE_SPAN_NS`).
    fn period_rate_error(&self, ep: &Epoch) -> f64 {
        let Some(period) = self.cfg.nominal_period_ns else {
            return 0.0;
        };
        let span = ep.n_last.saturating_mul(period);
        if span < PERIOD_RATE_SPAN_NS {
            return 0.0;
        }
        let r = signed_diff(ep.dev_ns_last, ep.dev_origin.saturating_add(span));
        let cap = self.cfg.max_skew_ppm * 1e-6;
        (r / span as f64).clamp(-cap, cap)
    }

    /// The device time the clock line is fitted on.
    fn x_of(&self, dev_origin: u64, n: u64, dev_ns: u64) -> u64 {
        match self.cfg.nominal_period_ns {
            Some(period) if self.cfg.recover_phase => {
                dev_origin.saturating_add(n.saturating_mul(period))
            }
            _ => dev_ns,
        }
    }

    /// Line abscissa of an unwrapped device time: the device time itself, or with phase
    /// recovery the continuous time, anchored at the latest sample.
    fn x_of_device(&self, ep: &Epoch, dev_ns: i128) -> i128 {
        if self.cfg.recover_phase {
            let d = (dev_ns - i128::from(ep.dev_ns_last)) as i64 as f64;
            let scaled = d / (1.0 + self.period_rate_error(ep));
            i128::from(ep.x_last) + i128::from(scaled.round() as i64)
        } else {
            dev_ns
        }
    }

    /// Unwraps `raw` to device ns within half the wrap range of the latest sample.
    fn unwrap_near(&self, ep: &Epoch, raw: u64) -> i128 {
        let d = i128::from(raw.wrapping_sub(ep.raw_last) & self.mask);
        let m = self.wrap_ticks as i128;
        let signed = if 2 * d >= m { d - m } else { d };
        i128::from(ep.dev_ns_last) + signed * i128::from(self.cfg.tick_ns)
    }

    /// Samples are taken in the order they are read: a stamp is never at or before the
    /// previous one, even when the line moves back (a reset inside a burst of frames
    /// read together, all capped at the one receive time). The next samples catch up
    /// with the line within a few periods.
    fn after_last(&self, t_host_ns: u64) -> u64 {
        if self.last.t_host_ns == 0 {
            return t_host_ns;
        }
        t_host_ns.max(self.last.t_host_ns + 1)
    }

    fn stamp_of(&self, x: u64, t_rx_ns: u64) -> u64 {
        // A sample cannot be read before it was taken plus the minimum latency.
        let y = self.line.eval(i128::from(x)).min(i128::from(t_rx_ns));
        clamp_u64(y - self.latency_ns)
    }

    fn insert(&mut self, p: Pt, dev_origin: u64) {
        // Both line abscissae (device time, or t0 + n·period) start at `dev_origin`.
        let id = p.x.saturating_sub(dev_origin) / self.cfg.bucket_ns;
        if id == self.open.id {
            self.open.count += 1;
            if self.line.height(p) < self.line.height(self.open.p) {
                self.open.p = p;
            }
            return;
        }
        let done = std::mem::replace(&mut self.open, Bucket { id, p, count: 1 });
        while self
            .closed
            .front()
            .is_some_and(|b| b.id + self.window_buckets <= id)
        {
            self.closed.pop_front();
        }
        if done.id + self.window_buckets > id {
            if self.closed.len() == self.closed.capacity() {
                self.closed.pop_front();
            }
            self.closed.push_back(done);
        }
        self.rebuild();
    }

    /// Refits the line to the closed buckets (called when a bucket closes).
    fn rebuild(&mut self) {
        let (Some(first), Some(last)) = (self.closed.front(), self.closed.back()) else {
            // Nothing left in the window (a long gap): keep extrapolating the old line.
            self.state = SyncState::Coarse;
            return;
        };
        let (first, last) = (first.p, last.p);
        if self.closed.len() < 2 || last.x - first.x < self.cfg.min_span_ns {
            self.state = SyncState::Coarse;
            let mut line = Line::through(self.open.p, self.fallback_rate_m1);
            for b in &self.closed {
                if line.height(b.p) < 0.0 {
                    line = Line::through(b.p, line.rate_m1);
                }
            }
            self.line = line;
            self.refresh_err_model();
            self.refresh_two_way();
            return;
        }

        // Lower convex hull (Andrew's monotone chain; buckets are sorted by x).
        self.hull.clear();
        for b in &self.closed {
            while self.hull.len() >= 2 {
                let (o, a) = (
                    self.hull[self.hull.len() - 2],
                    self.hull[self.hull.len() - 1],
                );
                if cross(o, a, b.p) <= 0 {
                    self.hull.pop();
                } else {
                    break;
                }
            }
            self.hull.push(b.p);
        }

        // The edge above the sample-weighted mean device time of the window.
        let (mut sw, mut sx) = (0.0f64, 0.0f64);
        for b in &self.closed {
            sw += f64::from(b.count);
            sx += f64::from(b.count) * (b.p.x - first.x) as f64;
        }
        let x_mean = sx / sw.max(1.0);
        let mut i = 0;
        while i + 2 < self.hull.len() && ((self.hull[i + 1].x - first.x) as f64) <= x_mean {
            i += 1;
        }
        let (a, b) = (self.hull[i], self.hull[i + 1]);
        let dx = (b.x - a.x) as i64;
        let dy = b.y.wrapping_sub(a.y) as i64;
        let rate = (dy - dx) as f64 / dx as f64;
        let line = if (self.rate_lo..=self.rate_hi).contains(&rate) {
            Line::through(a, rate)
        } else {
            // Capped slope: the highest line of that slope below the hull touches the
            // vertex where the hull's edge slopes cross it.
            let rate = rate.clamp(self.rate_lo, self.rate_hi);
            let mut line = Line::through(self.hull[0], rate);
            for &v in &self.hull {
                if line.height(v) < 0.0 {
                    line = Line::through(v, rate);
                }
            }
            line
        };
        self.line = line;
        self.fallback_rate_m1 = line.rate_m1;
        self.state = SyncState::Locked;
        self.err.x_centre = first.x + x_mean.round() as u64;
        self.refresh_err_model();
        self.refresh_two_way();
    }

    /// σ₀ and σ_rate of the uncertainty model from the buckets' heights above the line.
    fn refresh_err_model(&mut self) {
        self.scratch.clear();
        let mut n = 0.0;
        for b in &self.closed {
            n += f64::from(b.count);
            self.scratch
                .push(self.line.height(b.p).max(0.0) * f64::from(b.count));
        }
        if self.scratch.is_empty() {
            return;
        }
        let mid = self.scratch.len() / 2;
        let (_, median, _) = self.scratch.select_nth_unstable_by(mid, f64::total_cmp);
        let mu = *median / std::f64::consts::LN_2;
        let span = match (self.closed.front(), self.closed.back()) {
            (Some(f), Some(l)) => (l.p.x - f.p.x).max(1) as f64,
            _ => 1.0,
        };
        self.err.sigma0_ns = SIGMA0_PER_MU_N * mu / n.max(1.0);
        self.err.sigma_rate = 2.0 * std::f64::consts::SQRT_2 * self.err.sigma0_ns / span;
    }

    /// Recomputes the two-way latency from the stored pings against the current line.
    fn refresh_two_way(&mut self) {
        // (round-trip excess over the best ping, latency estimate of the ping)
        let mut buf = [(0.0f64, 0.0f64); PING_CAPACITY];
        let n = self.pings.len().min(PING_CAPACITY);
        if n < MIN_PINGS {
            return;
        }
        let min_rtt = self.pings.iter().map(|p| p.rtt).min().unwrap_or(0);
        for (slot, p) in buf.iter_mut().zip(&self.pings) {
            let lat = (self.line.eval(i128::from(p.x)) - i128::from(p.mid)) as i64 as f64;
            *slot = ((p.rtt - min_rtt) as f64, lat);
        }
        let pings = &mut buf[..n];
        // Given its round trip's queueing part q, a ping's asymmetry error is spread
        // over ±q/2 (uniform for iid exponential delays): variance q²/12. q is the
        // excess over the best ping plus that ping's own unknown part, taken as the
        // 1/8-quantile excess (≥ 1 µs) so the best ping does not get all the weight.
        pings.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let floor = pings[n / 8].0.max(1_000.0);
        let (mut sw, mut swl) = (0.0, 0.0);
        for &(excess, lat) in pings.iter() {
            let w = 1.0 / (excess + floor).powi(2);
            sw += w;
            swl += w * lat;
        }
        let latency = (swl / sw).max(0.0);
        self.two_way = Some(TwoWay {
            latency_ns: latency,
            sigma_ns: 1.0 / (12.0 * sw).sqrt(),
        });
        self.latency_ns = latency.round() as i128;
    }
}

/// z of (a − o) × (b − o): > 0 when o → a → b turns left.
fn cross(o: Pt, a: Pt, b: Pt) -> i128 {
    let (ax, ay) = (
        i128::from(a.x) - i128::from(o.x),
        i128::from(a.y) - i128::from(o.y),
    );
    let (bx, by) = (
        i128::from(b.x) - i128::from(o.x),
        i128::from(b.y) - i128::from(o.y),
    );
    ax * by - ay * bx
}

fn signed_diff(a: u64, b: u64) -> f64 {
    a.wrapping_sub(b) as i64 as f64
}

fn clamp_u64(v: i128) -> u64 {
    u64::try_from(v.max(0)).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg_us() -> TranslatorConfig {
        TranslatorConfig {
            nominal_period_ns: Some(10_000_000),
            ..TranslatorConfig::default()
        }
    }

    #[test]
    fn default_config_is_valid_and_bad_ones_list_every_key() {
        assert!(TranslatorConfig::default().validate().is_ok());
        let bad = TranslatorConfig {
            tick_ns: 0,
            bucket_ns: 0,
            max_skew_ppm: f64::NAN,
            recover_phase: true,
            ..TranslatorConfig::default()
        };
        let Err(TimeSyncError::InvalidConfig(p)) = bad.validate() else {
            panic!("expected config errors");
        };
        let keys: Vec<_> = p.iter().map(|p| p.key.as_str()).collect();
        assert_eq!(
            keys,
            ["tick_ns", "recover_phase", "bucket_ns", "max_skew_ppm"]
        );
        let short = TranslatorConfig {
            wrap_bits: 16,
            ..TranslatorConfig::default()
        };
        assert!(
            short.validate().is_err(),
            "a 65 ms µs counter cannot be unwrapped"
        );
    }

    #[test]
    fn frame_latency_at_baud() {
        // 82 bytes at 460800 8N1 = 1.7795 ms, + 0.3 ms adapter.
        assert_eq!(frame_latency_ns(82, 460_800, 300_000), 1_779_513 + 300_000);
    }

    #[test]
    fn first_sample_is_its_receive_time_minus_latency() {
        let mut t = ClockTranslator::new(TranslatorConfig {
            fixed_latency_ns: 500_000,
            ..cfg_us()
        })
        .unwrap();
        assert_eq!(t.state(), SyncState::Unsynced);
        assert_eq!(t.uncertainty_ns(), f64::INFINITY);
        let s = t.update(1_000, 1_000_000_000);
        assert_eq!(s.t_host_ns, 999_500_000);
        assert_eq!(s.t_device_ns, 1_000_000);
        assert!(!s.reset);
        assert_eq!(t.state(), SyncState::Coarse);
        assert_eq!(t.offset_ns(), Some(999_500_000 - 1_000_000));
    }

    #[test]
    fn exact_clock_is_reproduced_exactly() {
        let mut t = ClockTranslator::new(cfg_us()).unwrap();
        for k in 0..1_000u64 {
            let s = t.update(
                (5_000_000 + k * 10_000) as u32,
                7_000_000_000 + k * 10_000_000,
            );
            assert_eq!(s.index, k);
            assert_eq!(s.t_host_ns, 7_000_000_000 + k * 10_000_000);
        }
        assert_eq!(t.state(), SyncState::Locked);
        assert!(t.skew_ppm().abs() < 1e-6);
        assert_eq!(
            t.translate(5_000_000_000 + 2_000_000_000),
            Some(9_000_000_000)
        );
        assert_eq!(t.translate_raw(5_000_000 + 1_000), Some(7_001_000_000));
    }

    #[test]
    fn stamps_strictly_increase_under_heavy_receive_delay_and_latency_changes() {
        // A loaded host: an IMU-like device (1 ms counter, 5 ms period, phase from the
        // numbering) read up to 40 ms late, in bursts of frames read together (one
        // receive time), with resets from lateness and moving ping latency: no stamp
        // may repeat or go back, or the filter downstream drops the sample.
        for cfg in [
            cfg_us(),
            TranslatorConfig {
                tick_ns: 1_000_000,
                nominal_period_ns: Some(5_000_000),
                recover_phase: true,
                max_skew_ppm: 1000.0,
                fixed_latency_ns: 1_800_000,
                ..TranslatorConfig::default()
            },
        ] {
            let mut t = ClockTranslator::new(cfg).unwrap();
            let (tick, period) = (cfg.tick_ns, cfg.nominal_period_ns.unwrap());
            let mut seed = 0x9e37_79b9_7f4a_7c15u64;
            let mut rnd = move || {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                seed
            };
            let (mut last, mut rx_last) = (0u64, 0u64);
            for k in 0..20_000u64 {
                let dev_ns = 5_000_000_000 + k * period;
                let taken = 7_000_000_000 + k * period;
                // bursts: the reader sleeps up to 40 ms, then reads all that waited
                // and once a 2 s stall that looks like a device reset (late > 100 ms)
                let long_stall = (10_000..10_400).contains(&k);
                let stall = match (k / 50) % 4 {
                    _ if long_stall => 150_000_000,
                    1 => 40_000_000,
                    2 => rnd() % 12_000_000,
                    _ => rnd() % 1_500_000,
                };
                let mut rx = (taken + cfg.fixed_latency_ns + stall).max(rx_last);
                if long_stall || (k / 50) % 4 == 1 {
                    rx = rx.next_multiple_of(40_000_000).max(rx_last);
                }
                rx_last = rx;
                let s = t.update((dev_ns / tick) as u32, rx);
                assert!(
                    s.t_host_ns > last,
                    "sample {k}: {} after {last}",
                    s.t_host_ns
                );
                last = s.t_host_ns;
                if k % 20 == 0 {
                    let lat = 200_000 + rnd() % 6_000_000;
                    let t1 = rx + 50_000;
                    let dev = (dev_ns + 50_000 + lat) / tick;
                    let _ = t.add_two_way(t1, dev as u32, t1 + 2 * lat);
                }
            }
            assert!(t.resets() >= 1, "the long stall is a reset");
        }
    }

    #[test]
    fn backward_step_and_far_forward_jump_are_resets() {
        let mut t = ClockTranslator::new(cfg_us()).unwrap();
        t.update(50_000_000, 1_000_000_000);
        assert!(!t.update(50_010_000, 1_010_000_000).reset);
        let back = t.update(100, 1_020_000_000);
        assert!(back.reset);
        assert_eq!(back.index, 0);
        assert_eq!(t.resets(), 1);
        assert!(!t.update(10_100, 1_030_000_000).reset);
        // 10 s of device time in 10 ms of host time.
        assert!(t.update(10_010_100, 1_040_000_000).reset);
        assert_eq!(t.resets(), 2);
    }

    #[test]
    fn long_gap_counts_wraps_from_host_time() {
        let mut t = ClockTranslator::new(cfg_us()).unwrap();
        let wrap_ns = (1u64 << 32) * 1_000;
        t.update(1_000, 1_000_000_000);
        // Device silent for 1.5 wraps (107 min), still running.
        let gap = wrap_ns + wrap_ns / 2;
        let raw = ((1_000_000 + gap) / 1_000 % (1u64 << 32)) as u32;
        let s = t.update(raw, 1_000_000_000 + gap);
        assert!(!s.reset);
        assert_eq!(s.t_device_ns, 1_000_000 + gap);
        assert_eq!(s.dropped_before, gap / 10_000_000 - 1);
    }

    #[test]
    fn ping_before_samples_and_swapped_times_are_errors() {
        let mut t = ClockTranslator::new(cfg_us()).unwrap();
        assert_eq!(t.add_two_way(1, 2, 3), Err(TimeSyncError::NoSamples));
        t.update(1_000, 1_000_000_000);
        assert!(matches!(
            t.add_two_way(10, 2, 3),
            Err(TimeSyncError::PingOrder { .. })
        ));
        // Device time 30 min away from the line: stale.
        let e = t.add_two_way(1_000_000_000, 1_800_000_000, 1_001_000_000);
        assert!(matches!(e, Err(TimeSyncError::PingInconsistent { .. })));
        assert!(e.unwrap_err().is_retryable());
    }
}
