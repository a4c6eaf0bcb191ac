//! CAN frames of any id, length and flags into the STM32 catalog decoder and the
//! production CAN driver.

use std::io;
use std::os::fd::OwnedFd;
use std::os::unix::net::UnixDatagram;
use std::sync::Arc;

use firmware_protocol::stm32::{DATA_LEN, Message};
use socketcan::{EmbeddedFrame, Frame};
use viwo_core::component::Component;
use viwo_core::time::SimClock;
use viwo_drivers::Collect;
use viwo_drivers::stm32::Stm32Config;
use viwo_drivers::stm32_can::{
    CanConnector, CanTransport, RECORD_LEN, Stm32CanDriver, decode_record,
};
use viwo_drivers::transport::Connector;

use crate::Depth;

/// Hands the driver one end of a Unix datagram pair: a point-to-point "bus" that carries
/// one `struct can_frame` per datagram, as a `CAN_RAW` socket does, without kernel CAN.
#[derive(Debug)]
struct PairConnector {
    fd: Option<OwnedFd>,
}

impl Connector for PairConnector {
    type Transport = CanTransport;

    fn connect(&mut self) -> io::Result<CanTransport> {
        match self.fd.take() {
            Some(fd) => CanTransport::from_fd(fd),
            None => Err(io::Error::new(
                io::ErrorKind::NotConnected,
                "fuzz: the socket pair cannot be reopened",
            )),
        }
    }

    fn port(&self) -> &str {
        "fuzz-can"
    }
}

impl CanConnector for PairConnector {}

/// The catalog decoder on one record, as the driver sees it and with every other data
/// length the record's bytes allow.
fn decode_directly(rec: &[u8; RECORD_LEN], depth: &mut Depth) {
    let raw_id = u32::from_ne_bytes([rec[0], rec[1], rec[2], rec[3]]);
    for id in [
        (raw_id & 0x7FF) as u16,
        raw_id as u16,
        (raw_id >> 16) as u16,
    ] {
        for len in 0..=rec.len() - 4 {
            if let Ok(m) = Message::from_can(id, &rec[4..4 + len]) {
                assert_eq!(len, DATA_LEN, "stm32 CAN: decoded from {len} bytes");
                assert_eq!(m.id(), id, "stm32 CAN: id of the decoded message");
                assert_eq!(
                    Message::from_can_frame(&m.to_can()),
                    Ok(m),
                    "stm32 CAN: round trip"
                );
            }
        }
    }
    match decode_record(rec) {
        socketcan::CanFrame::Data(d) => {
            if Message::from_can((d.raw_id() & 0x7FF) as u16, d.data()).is_ok() {
                depth.add("decoded", 1);
            }
        }
        socketcan::CanFrame::Remote(r) => {
            let _ = (r.raw_id(), r.dlc());
        }
        socketcan::CanFrame::Error(e) => {
            depth.add("error_frames", 1);
            let err = e.into_error();
            let _ = err.to_string();
            for cause in &err {
                let _ = format!("{cause:?}");
            }
        }
    }
}

/// Target `can_frames`: the input is a sequence of 16-byte Linux `struct can_frame`
/// records (`can_id` u32 with the EFF/RTR/ERR flags, `len`, 3 padding bytes, 8 data
/// bytes), the tail a short datagram.
///
/// Each record goes through [`Message::from_can`] with the ids and lengths it spells
/// (decoded messages round-trip) and [`decode_record`] (data, remote and error frames,
/// the error's causes); then all of them, in datagrams as written, through the
/// production [`Stm32CanDriver`] on a datagram socket pair: data frames into
/// [`viwo_drivers::stm32_session::McuSession::handle`], error frames into the bus-off
/// and error counters. The padding bytes, which the driver ignores, script the run:
/// byte 5 bit 0 ends a batch (the driver reads after each), byte 6 is the time since
/// the previous batch in ms, byte 7 with bit 7 set sends the record as a datagram of
/// `byte & 0x7F` bytes (a CAN FD frame or a truncated one).
pub fn can_frames(data: &[u8]) {
    let _ = can_frames_depth(data);
}

/// [`can_frames`], with how far it got.
pub fn can_frames_depth(data: &[u8]) -> Depth {
    let mut depth = Depth::default();
    let records: Vec<[u8; RECORD_LEN]> = data
        .chunks_exact(RECORD_LEN)
        .filter_map(|c| <[u8; RECORD_LEN]>::try_from(c).ok())
        .collect();
    for rec in &records {
        decode_directly(rec, &mut depth);
    }
    let tail = &data[records.len() * RECORD_LEN..];
    let mut padded = [0u8; RECORD_LEN];
    padded[..tail.len()].copy_from_slice(tail);
    decode_directly(&padded, &mut Depth::default());

    let Ok((host, sim)) = UnixDatagram::pair() else {
        return depth;
    };
    if sim.set_nonblocking(true).is_err() {
        return depth;
    }
    let clock = SimClock::stepping(1_000_000_000);
    let conn = PairConnector {
        fd: Some(OwnedFd::from(host)),
    };
    let Ok(mut drv) = Stm32CanDriver::new(
        Stm32Config::default(),
        conn,
        Arc::new(clock.clone()),
        Collect::default(),
    ) else {
        return depth;
    };
    if drv.start().is_err() {
        return depth;
    }
    // The first call opens the socket.
    if drv.process().is_err() {
        return depth;
    }
    let mut batch: Vec<Vec<u8>> = Vec::new();
    let mut dt_ms = 0u64;
    let mut scratch = [0u8; 128];
    let mut flush = |batch: &mut Vec<Vec<u8>>, dt_ms: u64| {
        clock.advance_ns(dt_ms * 1_000_000);
        let mut sent = 0;
        for d in batch.drain(..) {
            if sim.send(&d).is_ok() {
                sent += 1;
            }
        }
        // Only with datagrams waiting: the driver's read waits up to 20 ms for the first.
        if sent > 0 {
            let _ = drv.process();
        }
        // What the driver wrote (TimePings) is read, so its socket never fills.
        while sim.recv(&mut scratch).is_ok() {}
    };
    for rec in &records {
        let datagram = if rec[7] & 0x80 != 0 {
            let n = usize::from(rec[7] & 0x7F);
            let mut d = rec.to_vec();
            d.resize(n, 0xAA);
            d
        } else {
            rec.to_vec()
        };
        batch.push(datagram);
        dt_ms += u64::from(rec[6]);
        // At most 8 datagrams in flight: the socket queues 10.
        if rec[5] & 1 != 0 || batch.len() >= 8 {
            flush(&mut batch, dt_ms);
            dt_ms = 0;
        }
    }
    if !tail.is_empty() {
        batch.push(tail.to_vec());
    }
    flush(&mut batch, dt_ms);
    let c = drv.can_counters();
    depth.add("driver_frames", c.frames);
    depth.add("driver_error_frames", c.error_frames);
    depth.add("published", drv.outputs().samples.len() as u64);
    drv.stop();
    depth
}
