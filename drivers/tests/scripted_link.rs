#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Failed opens, stalls, reopen after a long silence, hang-ups and the reconnect
//! backoff of the framed drivers, at exact times: a scripted device
//! ([`ScriptedConnector`]) on a stepping [`SimClock`], one thread, no pty or socket.

use std::sync::Arc;

use firmware_protocol::hi226::ImuSol;
use firmware_protocol::stm32::{EncoderSample, Message, WheelCommand};
use viwo_bus::{ImuSample, LinkState, WheelSample};
use viwo_core::component::Component;
use viwo_core::time::{Clock, SimClock};
use viwo_drivers::Collect;
use viwo_drivers::hi226::{Hi226Config, Hi226Driver};
use viwo_drivers::scripted::{ScriptedConnector, Step};
use viwo_drivers::stm32::Stm32Config;
use viwo_drivers::stm32_can::{Stm32CanDriver, to_socketcan};

const MS: u64 = 1_000_000;
const T0: u64 = 1_000 * MS;

type Imu = Hi226Driver<ScriptedConnector<u8>, Collect<ImuSample>>;

fn frame(time_ms: u32) -> Vec<u8> {
    let sol = ImuSol {
        time_ms,
        acc_g: [0.0, 0.0, 1.0],
        quat_wxyz: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    };
    let mut buf = [0u8; 128];
    let n = sol.encode_frame(&mut buf).unwrap();
    buf[..n].to_vec()
}

/// `n` frames 5 ms apart, the device clock counting from `t_ms`.
fn frames(n: u32, t_ms: u32) -> Vec<Step<u8>> {
    (0..n)
        .map(|i| Step::Data {
            dt_ns: 5 * MS,
            items: frame(t_ms + 5 * i),
        })
        .collect()
}

fn imu(steps: Vec<Step<u8>>, absent_for: u32) -> (Imu, ScriptedConnector<u8>, SimClock) {
    let clock = SimClock::stepping(T0);
    let conn = ScriptedConnector::new("imu-script", clock.clone(), steps).absent_for(absent_for);
    let drv = Hi226Driver::new(
        Hi226Config::default(),
        conn.clone(),
        Arc::new(clock.clone()),
        Collect::default(),
    )
    .unwrap();
    (drv, conn, clock)
}

/// The open attempts so far, ms since T0.
fn attempts_ms<T: viwo_drivers::transport::Unit>(conn: &ScriptedConnector<T>) -> Vec<u64> {
    conn.open_attempts().iter().map(|t| (t - T0) / MS).collect()
}

/// Runs `drv` until the script is played and `tail_ms` more have passed, noting every
/// change of the link state with its time (ms since T0).
fn run<D: Component>(
    drv: &mut D,
    conn_done: impl Fn() -> bool,
    clock: &SimClock,
    tail_ms: u64,
    state: impl Fn(&D) -> LinkState,
) -> Vec<(u64, LinkState)> {
    let mut changes = Vec::new();
    let mut last = None;
    let mut end = None;
    drv.start().unwrap();
    for _ in 0..1_000_000 {
        drv.process().unwrap();
        let now = clock.now_ns();
        let s = state(drv);
        if last != Some(s) {
            changes.push(((now - T0) / MS, s));
            last = Some(s);
        }
        if end.is_none() && conn_done() {
            end = Some(now + tail_ms * MS);
        }
        if end.is_some_and(|e| now >= e) {
            return changes;
        }
    }
    panic!("the script never ended: {changes:?}");
}

#[test]
fn an_absent_device_is_retried_on_the_doubling_backoff_until_it_appears() {
    let (mut drv, conn, clock) = imu(frames(20, 0), 5);
    let done = conn.clone();
    let changes = run(
        &mut drv,
        || done.done(),
        &clock,
        0,
        |d: &Imu| d.link().state(),
    );
    let attempts = attempts_ms(&conn);
    // 5 failures (50, 100, 200, 400, then the 400 ms cap), the 6th open works.
    assert_eq!(attempts, [0, 50, 150, 350, 750, 1150]);
    assert_eq!(drv.link().counters().connects, 1);
    assert_eq!(drv.outputs().samples.len(), 20);
    assert_eq!(changes.first(), Some(&(0, LinkState::Connecting)));
    assert_eq!(changes.last().map(|c| c.1), Some(LinkState::Streaming));
    // Streaming from the first frame, 5 ms after the open at 1150 ms.
    assert!(
        changes.contains(&(1155, LinkState::Streaming)),
        "{changes:?}"
    );
}

#[test]
fn silence_stalls_at_the_timeout_and_reopens_the_port_after_reopen_after_ms() {
    let mut steps = frames(100, 0); // 0.5 s of frames, the last at 500 ms
    steps.push(Step::Quiet { dt_ns: 150 * MS });
    steps.extend(frames(20, 655)); // 655 to 750 ms
    steps.push(Step::Quiet { dt_ns: 3_500 * MS });
    steps.extend(frames(10, 4_255));
    let (mut drv, conn, clock) = imu(steps, 0);
    let done = conn.clone();
    let changes = run(
        &mut drv,
        || done.done(),
        &clock,
        0,
        |d: &Imu| d.link().state(),
    );
    let s = LinkState::Streaming;
    let st = LinkState::Stalled;
    // Stalled 100 ms (the default stall_timeout_ms) after the last frame, both times;
    // streaming again with the next frame.
    assert!(changes.contains(&(600, st)), "{changes:?}");
    assert!(changes.contains(&(655, s)), "{changes:?}");
    assert!(changes.contains(&(850, st)), "{changes:?}");
    // 3 s without a frame (reopen_after_ms): closed and reopened at once.
    let attempts = attempts_ms(&conn);
    assert_eq!(attempts, [0, 3_750]);
    let c = drv.link().counters();
    assert_eq!((c.connects, c.disconnects), (2, 1));
    // The reopened port is quiet for the rest of the 3.5 s: a stall again, 100 ms after
    // the reopen, then frames.
    assert!(changes.contains(&(3_850, st)), "{changes:?}");
    assert!(changes.contains(&(4_255, s)), "{changes:?}");
    assert_eq!(c.stalls, 3);
    assert_eq!(drv.outputs().samples.len(), 130);
    use LinkState::{Connecting, Disconnected};
    assert_eq!(
        changes,
        [
            (0, Connecting),
            (5, s),
            (600, st),
            (655, s),
            (850, st),
            (3_750, Disconnected),
            (3_750, Connecting),
            (3_850, st),
            (4_255, s)
        ]
    );
}

#[test]
fn a_hang_up_reconnects_after_the_minimum_delay_and_drops_the_cut_frame() {
    let mut steps = frames(10, 0);
    let half = frame(50);
    steps.push(Step::Data {
        dt_ns: 5 * MS,
        items: half[..40].to_vec(),
    });
    steps.push(Step::Unplug { failed_opens: 2 });
    steps.extend(frames(10, 300));
    let (mut drv, conn, clock) = imu(steps, 0);
    let done = conn.clone();
    let changes = run(
        &mut drv,
        || done.done(),
        &clock,
        50,
        |d: &Imu| d.link().state(),
    );
    let attempts = attempts_ms(&conn);
    // Unplugged at 55 ms: retried 50 ms later, then 50 and 100 ms after the failures.
    assert_eq!(attempts, [0, 105, 155, 255]);
    assert!(
        changes.contains(&(55, LinkState::Disconnected)),
        "{changes:?}"
    );
    // The 40 bytes before the unplug never join the new stream: 20 whole frames, no
    // CRC error, and the stamps keep increasing.
    let samples = &drv.outputs().samples;
    assert_eq!(samples.len(), 20);
    assert_eq!(drv.decoder_stats().frames, 20);
    assert_eq!(drv.decoder_stats().crc_errors, 0);
    assert!(samples.windows(2).all(|w| w[1].t_host_ns > w[0].t_host_ns));
    // Health named the cause while disconnected.
    let h = &drv.outputs().health;
    assert!(
        h.iter().any(|h| h.link_state() == LinkState::Disconnected
            && h.last_error.as_str().contains("unplugged")),
        "{h:?}"
    );
}

type Can = Stm32CanDriver<ScriptedConnector<socketcan::CanFrame>, Collect<WheelSample>>;

fn encoder(t_us: u32, ticks: u16) -> socketcan::CanFrame {
    to_socketcan(
        &Message::EncoderSample(EncoderSample {
            t_us,
            left_ticks: ticks,
            right_ticks: ticks,
        })
        .to_can(),
    )
}

#[test]
fn the_can_link_carries_frames_a_bus_off_is_a_disconnect_and_commands_go_out_as_frames() {
    let bus_off = {
        let mut raw = socketcan::frame::can_frame_default();
        raw.can_id = libc::CAN_ERR_FLAG | libc::CAN_ERR_BUSOFF;
        raw.can_dlc = 8;
        socketcan::CanFrame::from(raw)
    };
    let mut steps: Vec<Step<socketcan::CanFrame>> = (0..20)
        .map(|i| Step::Data {
            dt_ns: 10 * MS,
            items: vec![encoder(i * 10_000, (i * 3) as u16)],
        })
        .collect();
    steps.push(Step::Data {
        dt_ns: 10 * MS,
        items: vec![bus_off],
    });
    steps.push(Step::Quiet { dt_ns: 50 * MS });
    steps.extend((20..40).map(|i| Step::Data {
        dt_ns: 10 * MS,
        items: vec![encoder(i * 10_000 + 50_000, (i * 3) as u16)],
    }));
    let clock = SimClock::stepping(T0);
    let conn = ScriptedConnector::new("can-script", clock.clone(), steps);
    let mut drv: Can = Stm32CanDriver::new(
        Stm32Config::default(),
        conn.clone(),
        Arc::new(clock.clone()),
        Collect::default(),
    )
    .unwrap();
    let done = conn.clone();
    let cmd = WheelCommand {
        left_mrad_s: 100,
        right_mrad_s: -100,
        ttl_ms: 200,
        seq: 1,
        flags: 0,
    };
    let changes = run(&mut drv, || done.done(), &clock, 0, |d: &Can| d.state());
    // Bus-off at 210 ms reads as Disconnected until frames come again at 270 ms.
    assert!(
        changes.contains(&(210, LinkState::Disconnected)),
        "{changes:?}"
    );
    assert!(
        changes.contains(&(270, LinkState::Streaming)),
        "{changes:?}"
    );
    assert!(!drv.is_bus_off());
    let c = drv.can_counters();
    assert_eq!((c.frames, c.error_frames, c.bus_off), (40, 1, 1));
    assert_eq!(drv.outputs().samples.len(), 40);
    // A command goes out as one frame with its catalog id (and the time pings too).
    drv.send_command(&cmd).unwrap();
    let want = to_socketcan(&Message::WheelCommand(cmd).to_can());
    assert_eq!(conn.written().last(), Some(&want));
    // One socket the whole time: a bus-off is not a reopen.
    assert_eq!(conn.open_attempts().len(), 1);
}
