//! The transport-independent half of the STM32 driver: what each message from the MCU
//! does to the host's state, shared by the serial ([`crate::stm32`]) and CAN
//! ([`crate::stm32_can`]) drivers.
//!
//! The two transports differ only in how a [`Message`] reaches the host (COBS frames on
//! a byte stream, or one CAN frame per message); everything after that is here, once:
//! EncoderSample → [`WheelSample`] stamped by the clock translator with the 16-bit tick
//! counters unwrapped (lost frames lose no distance), Heartbeat and MotorStatus kept for
//! health, TimePing/TimePong two-way clock samples, and the health report.
//!
//! [`Stm32`] is the wheel controller's protocol adapter for the framed-device driver
//! ([`crate::framed::FramedDriver`]); a transport is an [`McuFraming`] (decode, encode,
//! its counters and errors).

use std::sync::Arc;

use firmware_protocol::stm32::{Heartbeat, Message, MotorStatus, TimePing, WheelCommand};
use viwo_bus::{DeviceHealth, DeviceKind, LinkState, WheelCommandMsg, WheelSample};
use viwo_core::time::Clock;
use viwo_core::timesync::{ClockTranslator, TranslatorConfig};

use crate::counter::TickUnwrapper;
use crate::framed::{FramedDriver, Protocol, health_error};
use crate::health::{DecodeCounters, HealthTracker};
use crate::link::{Link, LinkCounters, LinkSettings};
use crate::transport::{Connector, Transport, Unit};
use crate::{DriverError, Outputs};

/// Outstanding TimePings: host send time by sequence number (small ring, no allocation).
#[derive(Debug, Clone, Copy, Default)]
struct Pings {
    sent: [(u32, u64); 8],
    next_seq: u32,
}

impl Pings {
    fn record(&mut self, t_ns: u64) -> u32 {
        self.next_seq = self.next_seq.wrapping_add(1);
        self.sent[self.next_seq as usize % 8] = (self.next_seq, t_ns);
        self.next_seq
    }

    fn take(&mut self, seq: u32) -> Option<u64> {
        let slot = &mut self.sent[seq as usize % 8];
        if slot.0 == seq && slot.1 != 0 {
            let t = slot.1;
            *slot = (0, 0);
            Some(t)
        } else {
            None
        }
    }
}

/// The host's view of one STM32: clock, tick counters, pings, last status messages.
#[derive(Debug)]
pub struct McuSession {
    time_ping_hz: f64,
    time: ClockTranslator,
    pings: Pings,
    next_ping_ns: u64,
    pongs: u64,
    left: TickUnwrapper,
    right: TickUnwrapper,
    seq: u64,
    drops: u64,
    heartbeat: Option<Heartbeat>,
    heartbeats: u64,
    motor: Option<MotorStatus>,
    health: HealthTracker,
}

impl McuSession {
    /// A session whose MCU clock is translated with `translator`, sending TimePings at
    /// `time_ping_hz` (0 = never), created at host time `now_ns`.
    pub fn new(
        translator: TranslatorConfig,
        time_ping_hz: f64,
        now_ns: u64,
    ) -> Result<Self, DriverError> {
        Ok(McuSession {
            time_ping_hz,
            time: ClockTranslator::new(translator).map_err(DriverError::Config)?,
            pings: Pings::default(),
            next_ping_ns: now_ns,
            pongs: 0,
            left: TickUnwrapper::new(),
            right: TickUnwrapper::new(),
            seq: 0,
            drops: 0,
            heartbeat: None,
            heartbeats: 0,
            motor: None,
            health: HealthTracker::new(DeviceKind::Wheel, 1_000_000_000, now_ns),
        })
    }

    /// Handles one message from the MCU read at host time `t_rx_ns`; an EncoderSample is
    /// published to `out`.
    pub fn handle<O: Outputs<WheelSample>>(&mut self, msg: &Message, t_rx_ns: u64, out: &mut O) {
        match *msg {
            Message::EncoderSample(e) => {
                let st = self.time.update(e.t_us, t_rx_ns);
                if st.reset {
                    tracing::warn!("stm32 clock jumped back: MCU reset");
                }
                let mut s = WheelSample {
                    device_time_raw_us: e.t_us,
                    left_ticks_raw: e.left_ticks,
                    right_ticks_raw: e.right_ticks,
                    left_ticks: self.left.update(e.left_ticks),
                    right_ticks: self.right.update(e.right_ticks),
                    t_device_ns: st.t_device_ns,
                    t_rx_ns,
                    t_host_ns: st.t_host_ns,
                    ..Default::default()
                };
                s.dropped_before = st.dropped_before.min(u64::from(u32::MAX)) as u32;
                self.drops += st.dropped_before;
                self.seq += 1;
                s.seq = self.seq;
                out.sample(&s);
                self.health.sample(t_rx_ns);
            }
            Message::Heartbeat(h) => {
                self.heartbeat = Some(h);
                self.heartbeats += 1;
            }
            Message::MotorStatus(m) => self.motor = Some(m),
            Message::TimePong(p) => {
                if let Some(t1) = self.pings.take(p.seq) {
                    match self.time.add_two_way(t1, p.t_us, t_rx_ns) {
                        Ok(_) => self.pongs += 1,
                        Err(e) => tracing::debug!(error = %e, "time pong rejected"),
                    }
                }
            }
            // Host → MCU messages seen on a shared bus (another host node): nothing to do.
            Message::WheelCommand(_) | Message::TimePing(_) => {}
        }
    }

    /// The TimePing to send now, if one is due (`connected`: the link is open). The ping
    /// is recorded as sent at `t_ns`; call right before writing it.
    pub fn ping_due(&mut self, now_ns: u64, connected: bool, t_ns: u64) -> Option<Message> {
        if self.time_ping_hz <= 0.0 || now_ns < self.next_ping_ns || !connected {
            return None;
        }
        self.next_ping_ns = now_ns + (1e9 / self.time_ping_hz) as u64;
        let seq = self.pings.record(t_ns);
        Some(Message::TimePing(TimePing {
            seq,
            host_t: (t_ns / 1000) as u32,
        }))
    }

    /// TimePong answers accepted (two-way clock samples).
    pub fn pongs(&self) -> u64 {
        self.pongs
    }

    /// The MCU clock translator.
    pub fn clock_translator(&self) -> &ClockTranslator {
        &self.time
    }

    /// The last Heartbeat.
    pub fn heartbeat(&self) -> Option<Heartbeat> {
        self.heartbeat
    }

    /// Heartbeats received.
    pub fn heartbeats(&self) -> u64 {
        self.heartbeats
    }

    /// The last MotorStatus.
    pub fn motor_status(&self) -> Option<MotorStatus> {
        self.motor
    }

    /// Samples published.
    pub fn published(&self) -> u64 {
        self.seq
    }

    /// Samples inferred lost on the wire (MCU time gaps).
    pub fn drops(&self) -> u64 {
        self.drops
    }

    /// Whether a health report is due (interval passed or `state` changed).
    pub fn health_due(&self, now_ns: u64, state: LinkState) -> bool {
        self.health.due(now_ns, state)
    }

    /// Builds the health report (with the clock estimate, the commands the driver wrote
    /// and the MCU's Heartbeat state) and restarts its interval.
    #[allow(clippy::too_many_arguments)]
    pub fn report(
        &mut self,
        now_ns: u64,
        state: LinkState,
        port: &str,
        last_error: &str,
        link: LinkCounters,
        dec: DecodeCounters,
        commands_sent: u64,
    ) -> DeviceHealth {
        let mut h = self.health.report(
            now_ns,
            state,
            port,
            last_error,
            self.seq,
            self.drops,
            self.time.resets(),
            link,
            dec,
        );
        crate::health::add_clock(&mut h, &self.time);
        h.commands = commands_sent;
        h.device_state = self.heartbeat.map_or(0, |hb| hb.state);
        h
    }
}

/// Why a wheel command from the bus was not forwarded to the MCU.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CommandRejected {
    /// Issued more than its TTL ago (a stale command must not move the robot).
    #[error("stale: issued {age_ms} ms ago, TTL {ttl_ms} ms")]
    Stale {
        /// Age on arrival, ms.
        age_ms: u64,
        /// Its TTL, ms.
        ttl_ms: u16,
    },
    /// A speed that is not a number.
    #[error("speed is not finite")]
    NotFinite,
    /// TTL 0 would stop the wheels at once; zero speeds do that explicitly.
    #[error("TTL of 0 ms")]
    ZeroTtl,
    /// Stamped later than now by more than `max_future_ms`: a clock the TTL cannot
    /// be trusted on (a stamp in the future would never go stale).
    #[error("stamped {ahead_ms} ms in the future")]
    Future {
        /// How far ahead, ms.
        ahead_ms: u64,
    },
    /// Another source holds the lease on the wheels.
    #[error("source {sender} refused: source {holder} holds the lease")]
    Leased {
        /// The refused source.
        sender: u32,
        /// The holder.
        holder: u32,
    },
}

impl CommandRejected {
    /// The bus code of the refusal.
    pub fn fate(&self) -> viwo_bus::CommandFate {
        use viwo_bus::CommandFate as F;
        match self {
            CommandRejected::Stale { .. } => F::Stale,
            CommandRejected::NotFinite => F::NotFinite,
            CommandRejected::ZeroTtl => F::ZeroTtl,
            CommandRejected::Future { .. } => F::Future,
            CommandRejected::Leased { .. } => F::Leased,
        }
    }
}

/// Limits applied to commands from the bus before they reach the MCU.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CommandLimits {
    /// Largest wheel speed forwarded, rad/s (faster set-points are clamped).
    pub max_wheel_rad_s: f64,
    /// Longest TTL forwarded, ms (longer ones are shortened: a lost host must stop
    /// the robot soon).
    pub max_ttl_ms: u16,
    /// Largest wheel acceleration forwarded, rad/s² (a set-point further from the last
    /// one than this allows since it is moved towards it; slowing down is never
    /// limited). Default 50 (3.1 m/s² on 62.5 mm wheels).
    pub max_wheel_accel_rad_s2: f64,
    /// A command stamped later than now by more than this is refused, ms (the sender's
    /// clock is not the host's; default 50).
    pub max_future_ms: u16,
    /// One source commands the wheels at a time: its lease lasts this long after its
    /// last forwarded command, and commands of other sources are refused meanwhile, ms
    /// (default 500).
    pub lease_ms: u16,
}

impl CommandLimits {
    /// The wheel speed a forwarded command is clamped to, rad/s: `max_wheel_rad_s`
    /// within what the MCU's i16 mrad/s field holds. A limit that is not a number stops
    /// the wheels (the configuration refuses one; this is the last line).
    pub fn wheel_speed_cap_rad_s(&self) -> f64 {
        if self.max_wheel_rad_s.is_finite() {
            self.max_wheel_rad_s
                .clamp(0.0, f64::from(i16::MAX) / 1000.0)
        } else {
            0.0
        }
    }
}

impl Default for CommandLimits {
    fn default() -> Self {
        CommandLimits {
            max_wheel_rad_s: 20.0,
            max_ttl_ms: 500,
            max_wheel_accel_rad_s2: 50.0,
            max_future_ms: 50,
            lease_ms: 500,
        }
    }
}

/// The MCU command for a bus [`WheelCommandMsg`] received at host time `now_ns`: stale
/// commands are dropped, speeds clamped to the limits and converted to mrad/s, the TTL
/// shortened to what is left of it after the transit and capped.
///
/// # Errors
///
/// [`CommandRejected`] when the command must not be forwarded.
pub fn command_for_mcu(
    msg: &WheelCommandMsg,
    now_ns: u64,
    limits: &CommandLimits,
) -> Result<WheelCommand, CommandRejected> {
    if msg.ttl_ms == 0 {
        return Err(CommandRejected::ZeroTtl);
    }
    if !(msg.left_rad_s.is_finite() && msg.right_rad_s.is_finite()) {
        return Err(CommandRejected::NotFinite);
    }
    let ahead_ms = msg.t_host_ns.saturating_sub(now_ns) / 1_000_000;
    if ahead_ms > u64::from(limits.max_future_ms) {
        return Err(CommandRejected::Future { ahead_ms });
    }
    let age_ms = now_ns.saturating_sub(msg.t_host_ns) / 1_000_000;
    if age_ms >= u64::from(msg.ttl_ms) {
        return Err(CommandRejected::Stale {
            age_ms,
            ttl_ms: msg.ttl_ms,
        });
    }
    let max = limits.wheel_speed_cap_rad_s();
    let mrad = |w: f32| (f64::from(w).clamp(-max, max) * 1000.0).round() as i16;
    let ttl = (u64::from(msg.ttl_ms) - age_ms).min(u64::from(limits.max_ttl_ms.max(1)));
    Ok(WheelCommand {
        left_mrad_s: mrad(msg.left_rad_s),
        right_mrad_s: mrad(msg.right_rad_s),
        ttl_ms: ttl as u16,
        seq: msg.seq,
        flags: 0,
    })
}

/// The longest interval an acceleration step is allowed over, s.
pub const ACCEL_WINDOW_S: f64 = 0.1;

/// A command the [`CommandArbiter`] lets through: what to send, and which limits it met.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Admitted {
    /// The MCU command.
    pub cmd: WheelCommand,
    /// [`viwo_bus::WheelCommandFate::limited`] bits.
    pub limited: u8,
}

/// The stateful part of the command path: one source at a time (a lease), and an
/// acceleration limit against what the MCU runs now. Stateless checks and the speed
/// clamp are [`command_for_mcu`]'s.
#[derive(Debug, Clone)]
pub struct CommandArbiter {
    limits: CommandLimits,
    /// `(source, until_ns)`.
    lease: Option<(u32, u64)>,
    /// The last set-point sent: `(sent_ns, left, right mrad/s, until_ns)`.
    last: Option<(u64, i16, i16, u64)>,
}

impl CommandArbiter {
    /// An arbiter with `limits`.
    pub fn new(limits: CommandLimits) -> Self {
        CommandArbiter {
            limits,
            lease: None,
            last: None,
        }
    }

    /// The source holding the lease at `now_ns`, if any.
    pub fn holder(&self, now_ns: u64) -> Option<u32> {
        self.lease
            .filter(|&(_, until)| now_ns < until)
            .map(|(s, _)| s)
    }

    /// Decides on `msg` at host time `now_ns`.
    ///
    /// # Errors
    ///
    /// [`CommandRejected`] when it must not be forwarded.
    pub fn admit(
        &mut self,
        msg: &WheelCommandMsg,
        now_ns: u64,
    ) -> Result<Admitted, CommandRejected> {
        let mut cmd = command_for_mcu(msg, now_ns, &self.limits)?;
        if let Some(holder) = self.holder(now_ns)
            && holder != msg.source
        {
            return Err(CommandRejected::Leased {
                sender: msg.source,
                holder,
            });
        }
        let mut limited = 0;
        let max = self.limits.max_wheel_rad_s;
        if f64::from(msg.left_rad_s).abs() > max || f64::from(msg.right_rad_s).abs() > max {
            limited |= viwo_bus::WheelCommandFate::SPEED_LIMITED;
        }
        // What the wheels run now: the last set-point until its TTL, then standing.
        let (since_ns, l0, r0) = match self.last {
            Some((t, l, r, until)) if now_ns < until => (t, l, r),
            Some((t, ..)) => (t, 0, 0),
            None => (0, 0, 0),
        };
        let accel = self.limits.max_wheel_accel_rad_s2;
        if accel.is_finite() && accel > 0.0 {
            // The MCU holds each set-point until the next: a step may be what the limit
            // allows over the interval since the last command, over 100 ms at most (a
            // sender at 10 Hz or faster ramps at the limit; from standing, one such step).
            let dt_s = (now_ns.saturating_sub(since_ns) as f64 * 1e-9).min(ACCEL_WINDOW_S);
            let step = (accel * dt_s * 1000.0).max(1.0);
            let mut ramp = |target: i16, from: i16| -> i16 {
                let (t, f) = (f64::from(target), f64::from(from));
                // Slowing down (towards zero, same direction) is never held back.
                if t * f >= 0.0 && t.abs() <= f.abs() {
                    return target;
                }
                let v = t.clamp(f - step, f + step);
                if v != t {
                    limited |= viwo_bus::WheelCommandFate::ACCEL_LIMITED;
                }
                v.round() as i16
            };
            cmd.left_mrad_s = ramp(cmd.left_mrad_s, l0);
            cmd.right_mrad_s = ramp(cmd.right_mrad_s, r0);
        }
        self.lease = Some((
            msg.source,
            now_ns + u64::from(self.limits.lease_ms) * 1_000_000,
        ));
        Ok(Admitted { cmd, limited })
    }

    /// Records that `a` reached the MCU at `now_ns`.
    pub fn sent(&mut self, a: &Admitted, now_ns: u64) {
        let until = now_ns + u64::from(a.cmd.ttl_ms) * 1_000_000;
        self.last = Some((now_ns, a.cmd.left_mrad_s, a.cmd.right_mrad_s, until));
    }
}

/// A driver that can send wheel commands to the MCU (serial or CAN).
pub trait WheelCommandSink {
    /// Sends one command now.
    ///
    /// # Errors
    ///
    /// The driver's error when the link is down or the write fails.
    fn send_wheel_command(&mut self, cmd: &WheelCommand) -> Result<(), DriverError>;
}

/// The command that stops both wheels at once (sent on shutdown rather than waiting for
/// the last command's TTL).
pub const STOP_COMMAND: WheelCommand = WheelCommand {
    left_mrad_s: 0,
    right_mrad_s: 0,
    ttl_ms: 0,
    seq: 0,
    flags: 0,
};

/// How STM32 messages travel: COBS frames on a byte stream
/// ([`crate::stm32::SerialFraming`]) or one CAN frame each
/// ([`crate::stm32_can::CanFraming`]). Everything else the driver does is [`Stm32`]'s.
pub trait McuFraming {
    /// The device as log lines name it.
    const DEVICE: &'static str;
    /// What the link carries: bytes (serial) or frames (CAN).
    type Item: Unit;
    /// Size of the read buffer, in items.
    const BUF_LEN: usize;

    /// Decodes `data` (one read), calling `message` for every valid message in order and
    /// counting everything else.
    fn decode(&mut self, data: &[Self::Item], message: impl FnMut(&Message));

    /// The link reconnected: a new stream starts (drop a partial frame).
    fn reset(&mut self) {}

    /// Writes `msg` to the MCU.
    ///
    /// # Errors
    ///
    /// [`DriverError::Io`] when it cannot be encoded or written.
    fn write<C: Connector<Transport: Transport<Item = Self::Item>>>(
        &self,
        msg: &Message,
        link: &mut Link<C>,
    ) -> Result<(), DriverError>;

    /// The state health reports, from the link's (a CAN bus-off counts as disconnected).
    fn state(&self, link: LinkState) -> LinkState {
        link
    }

    /// The last decoding or bus error, for health.
    fn last_error(&self) -> Option<&dyn std::fmt::Display>;

    /// The decode counters for health.
    fn counters(&self) -> DecodeCounters;
}

/// A [`Connector`] whose transport carries `I`: what [`Stm32`] over an [`McuFraming`]
/// with `Item = I` needs of its connector (bytes for serial, CAN frames for CAN).
pub trait McuConnector<I>: Connector<Transport: Transport<Item = I>> {}

impl<I, C: Connector<Transport: Transport<Item = I>>> McuConnector<I> for C {}

/// The STM32 protocol over framing `F`: messages into [`McuSession::handle`], TimePings
/// at `time_ping_hz`, wheel commands out, a stop command at shutdown.
pub struct Stm32<F, O> {
    pub(crate) framing: F,
    mcu: McuSession,
    out: O,
    clock: Arc<dyn Clock>,
    commands_sent: u64,
}

impl<F: McuFraming, O: Outputs<WheelSample>> Stm32<F, O> {
    /// The protocol for `framing`, publishing to `out`, with the clock translator and
    /// ping rate of `cfg` (`translator`: the framing's fixed latency).
    pub(crate) fn new(
        framing: F,
        translator: TranslatorConfig,
        time_ping_hz: f64,
        clock: Arc<dyn Clock>,
        out: O,
    ) -> Result<Self, DriverError> {
        let mcu = McuSession::new(translator, time_ping_hz, clock.now_ns())?;
        Ok(Stm32 {
            framing,
            mcu,
            out,
            clock,
            commands_sent: 0,
        })
    }

    fn send_command<C: McuConnector<F::Item>>(
        &mut self,
        link: &mut Link<C>,
        cmd: &WheelCommand,
    ) -> Result<(), DriverError> {
        self.framing.write(&Message::WheelCommand(*cmd), link)?;
        self.commands_sent += 1;
        Ok(())
    }
}

impl<C, F, O> Protocol<C> for Stm32<F, O>
where
    C: McuConnector<F::Item>,
    F: McuFraming,
    O: Outputs<WheelSample>,
{
    const COMPONENT: &'static str = "wheel";
    const DEVICE: &'static str = F::DEVICE;
    const BUF_LEN: usize = F::BUF_LEN;

    fn on_data(&mut self, data: &[F::Item], t_rx_ns: u64, link: &mut Link<C>) {
        let Stm32 {
            framing, mcu, out, ..
        } = self;
        framing.decode(data, |m| {
            mcu.handle(m, t_rx_ns, out);
            link.frame_received(t_rx_ns);
        });
    }

    fn on_connected(&mut self) {
        self.framing.reset();
    }

    fn tick(&mut self, now_ns: u64, link: &mut Link<C>) {
        let t = self.clock.now_ns();
        if let Some(ping) = self.mcu.ping_due(now_ns, link.is_connected(), t)
            && let Err(e) = self.framing.write(&ping, link)
        {
            tracing::debug!(error = %e, "time ping not sent");
        }
    }

    fn health_due(&self, now_ns: u64, link: &Link<C>) -> bool {
        self.mcu
            .health_due(now_ns, self.framing.state(link.state()))
    }

    fn publish_health(&mut self, now_ns: u64, link: &Link<C>) {
        let err = health_error(link, self.framing.last_error());
        let h: DeviceHealth = self.mcu.report(
            now_ns,
            self.framing.state(link.state()),
            link.port(),
            &err,
            link.counters(),
            self.framing.counters(),
            self.commands_sent,
        );
        self.out.health(&h);
    }

    fn before_close(&mut self, link: &mut Link<C>) {
        // Stop the wheels explicitly rather than waiting for the TTL.
        if self.commands_sent > 0 && link.is_connected() {
            let _ = self.send_command(link, &STOP_COMMAND);
        }
    }

    fn published(&self) -> u64 {
        self.mcu.published()
    }
}

impl<C, F, O> FramedDriver<C, Stm32<F, O>>
where
    C: McuConnector<F::Item>,
    F: McuFraming,
    O: Outputs<WheelSample>,
{
    /// The driver for `framing` over `connector` with `link` settings, publishing to
    /// `out` (`translator`: the framing's fixed latency; `time_ping_hz`: the TimePing
    /// rate).
    pub(crate) fn with_framing(
        framing: F,
        translator: TranslatorConfig,
        time_ping_hz: f64,
        link: LinkSettings,
        connector: C,
        clock: Arc<dyn Clock>,
        out: O,
    ) -> Result<Self, DriverError> {
        let proto = Stm32::new(framing, translator, time_ping_hz, clock.clone(), out)?;
        Ok(FramedDriver::from_parts(
            Link::new(connector, clock, link),
            proto,
        ))
    }

    /// TimePong answers received (two-way clock samples).
    pub fn pongs(&self) -> u64 {
        self.proto.mcu.pongs()
    }

    /// The MCU clock translator (offset, skew, latency estimates).
    pub fn clock_translator(&self) -> &ClockTranslator {
        self.proto.mcu.clock_translator()
    }

    /// The last Heartbeat.
    pub fn heartbeat(&self) -> Option<Heartbeat> {
        self.proto.mcu.heartbeat()
    }

    /// Heartbeats received.
    pub fn heartbeats(&self) -> u64 {
        self.proto.mcu.heartbeats()
    }

    /// The last MotorStatus.
    pub fn motor_status(&self) -> Option<MotorStatus> {
        self.proto.mcu.motor_status()
    }

    /// The outputs.
    pub fn outputs(&self) -> &O {
        &self.proto.out
    }

    /// The outputs, mutably (e.g. to drain collected samples).
    pub fn outputs_mut(&mut self) -> &mut O {
        &mut self.proto.out
    }

    /// WheelCommands written.
    pub fn commands_sent(&self) -> u64 {
        self.proto.commands_sent
    }

    /// Sends a wheel command (the MCU stops the wheels when its TTL runs out).
    ///
    /// # Errors
    ///
    /// [`DriverError::Io`] when the link is down or the write fails.
    pub fn send_command(&mut self, cmd: &WheelCommand) -> Result<(), DriverError> {
        self.proto.send_command(&mut self.link, cmd)
    }

    /// Sends any host → MCU message.
    ///
    /// # Errors
    ///
    /// [`DriverError::Io`] when the link is down or the write fails.
    pub fn send(&mut self, msg: &Message) -> Result<(), DriverError> {
        self.proto.framing.write(msg, &mut self.link)
    }
}

impl<C, F, O> WheelCommandSink for FramedDriver<C, Stm32<F, O>>
where
    C: McuConnector<F::Item>,
    F: McuFraming,
    O: Outputs<WheelSample>,
{
    fn send_wheel_command(&mut self, cmd: &WheelCommand) -> Result<(), DriverError> {
        self.send_command(cmd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Collect;
    use firmware_protocol::stm32::{EncoderSample, TimePong};

    fn session() -> McuSession {
        let cfg = crate::stm32::Stm32Config::default();
        McuSession::new(cfg.translator(), 2.0, 1_000).unwrap()
    }

    #[test]
    fn encoder_samples_are_unwrapped_and_counted() {
        let mut s = session();
        let mut out = Collect::default();
        for (i, ticks) in [65_530u16, 2, 10].into_iter().enumerate() {
            let m = Message::EncoderSample(EncoderSample {
                t_us: 1_000_000 + i as u32 * 10_000,
                left_ticks: ticks,
                right_ticks: ticks,
            });
            s.handle(&m, 2_000_000_000 + i as u64 * 10_000_000, &mut out);
        }
        let l: Vec<i64> = out.samples.iter().map(|w| w.left_ticks).collect();
        assert_eq!(l, vec![65_530, 65_538, 65_546]);
        assert_eq!(out.samples[2].seq, 3);
        assert_eq!(s.published(), 3);
    }

    #[test]
    fn pings_are_paced_and_answered_pongs_count() {
        let t0 = 2_000_000_000u64;
        let cfg = crate::stm32::Stm32Config::default();
        let mut s = McuSession::new(cfg.translator(), 2.0, t0).unwrap();
        let mut out = Collect::default();
        // a clock estimate first: 100 Hz samples, 300 µs after their MCU time
        for i in 0..=10u32 {
            let m = Message::EncoderSample(EncoderSample {
                t_us: 1_000_000 + i * 10_000,
                left_ticks: 0,
                right_ticks: 0,
            });
            s.handle(&m, t0 + u64::from(i) * 10_000_000 + 300_000, &mut out);
        }
        assert!(
            s.ping_due(t0 - 1, true, t0 - 1).is_none(),
            "not before the start time"
        );
        let t1 = t0 + 100_000_000;
        let Some(Message::TimePing(p)) = s.ping_due(t1, true, t1) else {
            panic!("ping due");
        };
        assert!(
            s.ping_due(t1 + 1_000, true, t1 + 1_000).is_none(),
            "2 Hz pacing"
        );
        assert!(
            s.ping_due(t1 + 600_000_000, false, 0).is_none(),
            "not while closed"
        );
        let pong = Message::TimePong(TimePong {
            seq: p.seq,
            t_us: 1_100_200,
        });
        s.handle(&pong, t1 + 400_000, &mut out);
        assert_eq!(s.pongs(), 1);
        // a second answer to the same ping is ignored
        s.handle(&pong, t1 + 500_000, &mut out);
        assert_eq!(s.pongs(), 1);
    }

    fn msg(t_host_ns: u64, l: f32, r: f32, ttl_ms: u16) -> WheelCommandMsg {
        WheelCommandMsg {
            t_host_ns,
            left_rad_s: l,
            right_rad_s: r,
            ttl_ms,
            seq: 7,
            ..Default::default()
        }
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn commands_stamped_in_the_future_are_refused() {
        let lim = CommandLimits::default();
        let now = 10_000 * MS;
        assert_eq!(
            command_for_mcu(&msg(now + 100 * MS, 1.0, 1.0, 100), now, &lim),
            Err(CommandRejected::Future { ahead_ms: 100 })
        );
        // Within the tolerance: forwarded with its full TTL.
        let c = command_for_mcu(&msg(now + 20 * MS, 1.0, 1.0, 100), now, &lim).unwrap();
        assert_eq!(c.ttl_ms, 100);
    }

    #[test]
    fn one_source_holds_the_wheels_until_its_lease_lapses() {
        let mut a = CommandArbiter::new(CommandLimits::default());
        let from = |source: u32, t: u64| WheelCommandMsg {
            source,
            ..msg(t, 0.0, 0.0, 200)
        };
        let t0 = 1_000 * MS;
        let ok = a.admit(&from(1, t0), t0).unwrap();
        a.sent(&ok, t0);
        assert_eq!(a.holder(t0), Some(1));
        assert_eq!(
            a.admit(&from(2, t0 + 100 * MS), t0 + 100 * MS),
            Err(CommandRejected::Leased {
                sender: 2,
                holder: 1
            })
        );
        // The holder renews it; the other gets it 500 ms after the holder's last.
        a.admit(&from(1, t0 + 300 * MS), t0 + 300 * MS).unwrap();
        assert!(a.admit(&from(2, t0 + 799 * MS), t0 + 799 * MS).is_err());
        a.admit(&from(2, t0 + 800 * MS), t0 + 800 * MS).unwrap();
        assert_eq!(a.holder(t0 + 800 * MS), Some(2));
        // A refused command never takes the lease, even from a free source.
        assert!(a.admit(&from(3, 0), 3_000 * MS).is_err());
        assert_eq!(a.holder(3_000 * MS), None);
    }

    #[test]
    fn speeding_up_is_limited_to_the_acceleration_and_slowing_down_is_not() {
        let mut a = CommandArbiter::new(CommandLimits::default()); // 50 rad/s²
        let t0 = 1_000 * MS;
        let step = |a: &mut CommandArbiter, t: u64, l: f32, r: f32| {
            let ad = a.admit(&msg(t, l, r, 300), t).unwrap();
            a.sent(&ad, t);
            (ad.cmd.left_mrad_s, ad.cmd.right_mrad_s, ad.limited)
        };
        // From standing: one 100 ms step, 5 rad/s.
        assert_eq!(step(&mut a, t0, 10.0, -10.0), (5000, -5000, 2));
        // 50 ms later: 2.5 rad/s more.
        assert_eq!(step(&mut a, t0 + 50 * MS, 10.0, -10.0), (7500, -7500, 2));
        assert_eq!(step(&mut a, t0 + 100 * MS, 8.0, -8.0), (8000, -8000, 0));
        // A stop passes at once.
        assert_eq!(step(&mut a, t0 + 110 * MS, 0.0, 0.0), (0, 0, 0));
        // Reversing is speeding up: from 0, 20 ms is 1 rad/s.
        assert_eq!(step(&mut a, t0 + 130 * MS, -3.0, 0.5), (-1000, 500, 2));
        // After the TTL ran out the wheels stand: the ramp starts from 0 again.
        let later = t0 + 2_000 * MS;
        assert_eq!(step(&mut a, later, 30.0, 0.0), (5000, 0, 3));
    }

    #[test]
    fn commands_are_converted_clamped_and_aged() {
        let lim = CommandLimits::default();
        let c = command_for_mcu(&msg(1_000_000_000, 1.5, -2.25, 300), 1_050_000_000, &lim).unwrap();
        assert_eq!(
            (c.left_mrad_s, c.right_mrad_s, c.ttl_ms, c.seq),
            (1500, -2250, 250, 7)
        );
        let c = command_for_mcu(&msg(0, 99.0, -99.0, 2000), 0, &lim).unwrap();
        assert_eq!(
            (c.left_mrad_s, c.right_mrad_s, c.ttl_ms),
            (20_000, -20_000, 500)
        );
        assert_eq!(
            command_for_mcu(&msg(0, 1.0, 1.0, 100), 100_000_000, &lim),
            Err(CommandRejected::Stale {
                age_ms: 100,
                ttl_ms: 100
            })
        );
        assert_eq!(
            command_for_mcu(&msg(0, f32::NAN, 1.0, 100), 0, &lim),
            Err(CommandRejected::NotFinite)
        );
        assert_eq!(
            command_for_mcu(&msg(0, 0.0, 0.0, 0), 0, &lim),
            Err(CommandRejected::ZeroTtl)
        );
        // A NaN limit (refused by the configuration) stops the wheels instead of panicking.
        let nan = CommandLimits {
            max_wheel_rad_s: f64::NAN,
            ..lim
        };
        let c = command_for_mcu(&msg(0, 1.0, -1.0, 100), 0, &nan).unwrap();
        assert_eq!((c.left_mrad_s, c.right_mrad_s), (0, 0));
    }
}
