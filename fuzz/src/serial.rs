//! The two serial links: the Hi226 decoder and the STM32 COBS decoder, each checked
//! against its documented invariants, then the production driver on the same bytes.

use firmware_protocol::hi226::{self, MAX_FRAME_LEN};
use firmware_protocol::stm32::{Message, WheelCommand, serial};
use std::sync::Arc;

use viwo_core::component::Component;
use viwo_core::time::SimClock;
use viwo_drivers::Collect;
use viwo_drivers::hi226::{Hi226Config, Hi226Driver, frame_to_sample};
use viwo_drivers::scripted::ScriptedConnector;
use viwo_drivers::stm32::{Stm32Config, Stm32Driver};

use crate::Depth;
use crate::input::{Rng, hash, serial_script};

/// How a byte stream is handed to a decoder.
#[derive(Debug, Clone, Copy)]
enum Split {
    /// One `push`.
    Whole,
    /// One byte per `feed`, draining after each.
    Bytewise,
    /// Random chunks (seeded by the input).
    Random,
}

fn chunks(data: &[u8], split: Split) -> Vec<&[u8]> {
    match split {
        Split::Whole => vec![data],
        Split::Bytewise => data.chunks(1).collect(),
        Split::Random => {
            let mut rng = Rng::new(hash(data) ^ 0x5555);
            let mut out = Vec::new();
            let mut rest = data;
            while !rest.is_empty() {
                let n = rng.range(1, 2 * MAX_FRAME_LEN).min(rest.len());
                let (a, b) = rest.split_at(n);
                out.push(a);
                rest = b;
            }
            out
        }
    }
}

/// Bytes the Hi226 decoder attributes to an event (the frame, for a CRC-valid one).
fn hi226_framed(ev: &hi226::Event) -> u64 {
    match ev {
        hi226::Event::Frame(f) => u64::from(f.payload_len) + hi226::HEADER_LEN as u64,
        hi226::Event::Error(hi226::DecodeError::Payload { len, .. }) => {
            u64::from(*len) + hi226::HEADER_LEN as u64
        }
        hi226::Event::Error(_) => 0,
    }
}

/// Every event of `data` split as `split`, end of input declared (as `Debug` text: the
/// frames carry floats, and NaN is not equal to itself).
fn hi226_events(data: &[u8], split: Split) -> Vec<String> {
    let mut dec = hi226::Decoder::new();
    let mut events = Vec::new();
    let mut framed = 0u64;
    let mut on_event = |ev: hi226::Event, events: &mut Vec<String>| {
        framed += hi226_framed(&ev);
        if let hi226::Event::Frame(f) = &ev {
            let _ = frame_to_sample(f, 9.806_65);
        }
        events.push(format!("{ev:?}"));
    };
    for chunk in chunks(data, split) {
        if matches!(split, Split::Bytewise) {
            assert_eq!(
                dec.feed(chunk),
                chunk.len(),
                "a drained decoder takes a byte"
            );
            while let Some(ev) = dec.next_event() {
                on_event(ev, &mut events);
            }
        } else {
            dec.push(chunk, |ev| on_event(ev, &mut events));
        }
        // Documented: after draining, a whole frame always fits.
        assert!(
            dec.buffered() < MAX_FRAME_LEN,
            "hi226: {} bytes held after draining",
            dec.buffered()
        );
    }
    dec.finish();
    while let Some(ev) = dec.next_event() {
        on_event(ev, &mut events);
    }
    let s = *dec.stats();
    // Documented: every byte fed is accounted for exactly once.
    assert_eq!(
        s.bytes,
        framed + s.bytes_skipped + dec.buffered() as u64,
        "hi226 byte accounting: {s:?}, framed {framed}, buffered {}",
        dec.buffered()
    );
    assert_eq!(s.bytes, data.len() as u64, "hi226: bytes counted");
    events
}

/// Target `hi226`: the input is the byte stream of a Hi226 serial port.
///
/// Decoded whole, byte by byte and in random chunks (same events each way, byte
/// accounting and buffer bound as documented), each frame converted to a bus sample;
/// then the production [`Hi226Driver`] reads the same bytes from an in-memory port in
/// random chunks and gaps (clock translation, stall and reconnect handling).
pub fn hi226(data: &[u8]) {
    let _ = hi226_depth(data);
}

/// [`hi226`], with how far it got.
pub fn hi226_depth(data: &[u8]) -> Depth {
    let mut depth = Depth::default();
    let whole = hi226_events(data, Split::Whole);
    let frames = whole.iter().filter(|e| e.starts_with("Frame")).count();
    depth.add("frames", frames as u64);
    let bytewise = hi226_events(data, Split::Bytewise);
    let random = hi226_events(data, Split::Random);
    assert_eq!(whole, bytewise, "hi226: byte-at-a-time events differ");
    assert_eq!(whole, random, "hi226: chunked events differ");

    let clock = SimClock::stepping(1_000_000_000);
    let conn = ScriptedConnector::new("fuzz", clock.clone(), serial_script(data, 300, 20_000_000));
    let Ok(mut drv) = Hi226Driver::new(
        Hi226Config::default(),
        conn.clone(),
        Arc::new(clock),
        Collect::default(),
    ) else {
        return depth;
    };
    run_driver(&mut drv, &conn, |_| {});
    depth.add("published", drv.published());
    depth
}

/// Runs a driver until its script is read (and a little past, for the stall paths),
/// calling `between` after each `process`.
fn run_driver<D: Component>(
    drv: &mut D,
    conn: &ScriptedConnector<u8>,
    mut between: impl FnMut(&mut D),
) {
    if drv.start().is_err() {
        return;
    }
    let mut extra = 0;
    for _ in 0..100_000 {
        if drv.process().is_err() {
            break;
        }
        between(drv);
        if conn.done() {
            extra += 1;
            if extra > 3 {
                break;
            }
        }
    }
    drv.stop();
}

fn stm32_encoded_len(m: &Message) -> u64 {
    let mut buf = [0u8; serial::MAX_ENCODED_LEN];
    match serial::encode(m, &mut buf) {
        Ok(n) => n as u64,
        Err(e) => panic!("stm32: a decoded message does not encode: {m:?}: {e}"),
    }
}

fn stm32_events(data: &[u8], split: Split) -> Vec<serial::Event> {
    let mut dec = serial::Decoder::new();
    let mut events = Vec::new();
    for chunk in chunks(data, split) {
        if matches!(split, Split::Bytewise) {
            assert_eq!(
                dec.feed(chunk),
                chunk.len(),
                "a drained decoder takes a byte"
            );
            while let Some(ev) = dec.next_event() {
                events.push(ev);
            }
        } else {
            dec.push(chunk, |ev| events.push(ev));
        }
    }
    let mut framed = 0;
    for ev in &events {
        if let serial::Event::Message(m) = ev {
            framed += stm32_encoded_len(m);
            // Round trips: the CAN frame and the serial frame of a message decode to it.
            assert_eq!(
                Message::from_can_frame(&m.to_can()),
                Ok(*m),
                "stm32: CAN round trip"
            );
            let mut buf = [0u8; serial::MAX_ENCODED_LEN];
            let n = serial::encode(m, &mut buf).unwrap_or(0);
            let mut again = serial::Decoder::new();
            let mut back = Vec::new();
            again.push(&buf[..n], |ev| back.push(ev));
            assert_eq!(back, vec![*ev], "stm32: serial round trip");
        }
    }
    let s = *dec.stats();
    // Documented: every byte fed is accounted for exactly once.
    assert_eq!(
        s.bytes,
        framed + s.bytes_skipped + dec.buffered() as u64,
        "stm32 byte accounting: {s:?}, framed {framed}, buffered {}",
        dec.buffered()
    );
    assert_eq!(s.bytes, data.len() as u64, "stm32: bytes counted");
    events
}

/// Target `stm32_serial`: the input is the byte stream of the STM32's serial port.
///
/// Decoded whole, byte by byte and in random chunks (same events, byte accounting, every
/// message round-trips through its CAN and serial encodings); then the production
/// [`Stm32Driver`] reads the same bytes from an in-memory port, so each message goes
/// through [`viwo_drivers::stm32_session::McuSession::handle`] (tick unwrapping, MCU
/// clock translation, TimePong two-way samples against the driver's own TimePings),
/// with wheel commands written in between.
pub fn stm32_serial(data: &[u8]) {
    let _ = stm32_serial_depth(data);
}

/// [`stm32_serial`], with how far it got.
pub fn stm32_serial_depth(data: &[u8]) -> Depth {
    let mut depth = Depth::default();
    let whole = stm32_events(data, Split::Whole);
    let messages = whole
        .iter()
        .filter(|e| matches!(e, serial::Event::Message(_)))
        .count();
    depth.add("messages", messages as u64);
    let bytewise = stm32_events(data, Split::Bytewise);
    let random = stm32_events(data, Split::Random);
    assert_eq!(whole, bytewise, "stm32: byte-at-a-time events differ");
    assert_eq!(whole, random, "stm32: chunked events differ");

    let clock = SimClock::stepping(1_000_000_000);
    // Gaps up to 300 ms: the 2 Hz TimePings go out between reads.
    let conn = ScriptedConnector::new("fuzz", clock.clone(), serial_script(data, 64, 300_000_000));
    let Ok(mut drv) = Stm32Driver::new(
        Stm32Config::default(),
        conn.clone(),
        Arc::new(clock),
        Collect::default(),
    ) else {
        return depth;
    };
    let mut rng = Rng::new(hash(data) ^ 0xC0DE);
    run_driver(&mut drv, &conn, |drv| {
        if rng.one_in(8) {
            let cmd = WheelCommand {
                left_mrad_s: rng.next_u64() as i16,
                right_mrad_s: rng.next_u64() as i16,
                ttl_ms: rng.next_u64() as u16,
                seq: rng.next_u64() as u8,
                flags: 0,
            };
            let _ = drv.send_command(&cmd);
        }
    });
    depth.add("published", drv.outputs().samples.len() as u64);
    depth.add("pongs", drv.pongs());
    depth.add("heartbeats", u64::from(drv.heartbeat().is_some()));
    depth
}
