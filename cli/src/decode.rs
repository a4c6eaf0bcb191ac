//! `viwo decode hi226 FILE` and `viwo decode stm32 FILE`: decode a raw capture (the
//! bytes as read from the port, e.g. `cat /dev/viwo/imu > cap.bin`) and print one JSON
//! object per frame, with an error summary on stderr.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use firmware_protocol::hi226;
use firmware_protocol::stm32::{Message, serial};
use serde_json::{Value, json};

/// `viwo decode`.
#[derive(Debug, clap::Args)]
pub struct DecodeArgs {
    /// The protocol.
    protocol: Protocol,
    /// The capture file.
    file: PathBuf,
}

/// The protocols `viwo decode` reads.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Protocol {
    /// HiPNUC Hi226 (0x5A 0xA5 frames).
    Hi226,
    /// STM32 serial (COBS frames).
    Stm32,
}

/// `viwo decode PROTOCOL FILE`: JSON lines on stdout, damaged frames on stderr. Damaged
/// frames are findings, not failures: the summary says how many, the exit code is 0.
pub fn run(args: &DecodeArgs) -> Result<()> {
    // Block-buffered: Rust's stdout flushes every line, a write(2) per frame.
    let mut out = std::io::BufWriter::with_capacity(1 << 16, std::io::stdout().lock());
    let mut err = std::io::stderr().lock();
    match args.protocol {
        Protocol::Hi226 => hi226_file(&args.file, &mut out, &mut err)?,
        Protocol::Stm32 => stm32_file(&args.file, &mut out, &mut err)?,
    };
    out.flush()?;
    Ok(())
}

/// How many individual errors are printed before only the summary counts them.
const MAX_ERRORS_SHOWN: usize = 20;

fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read capture {}", path.display()))
}

/// One 0x91 frame as `viwo decode` prints it: the keys in the order [`hi226_json`]'s
/// map has them (sorted), the floats as the f32 the device sent (shortest form).
#[derive(serde::Serialize)]
struct ImuSolLine<'a> {
    acc_g: &'a [f32; 3],
    frame: u64,
    gyr_dps: &'a [f32; 3],
    mag_ut: &'a [f32; 3],
    offset: u64,
    payload_len: u16,
    pressure_pa: f32,
    quat_wxyz: &'a [f32; 4],
    rpy_deg: &'a [f32; 3],
    status: &'a str,
    tag: &'static str,
    temp_c: i8,
    time_ms: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    unknown_tags: Option<u16>,
}

/// Writes one frame's JSON line to `out`: a 0x91 frame straight from its fields (no
/// intermediate map: this is `viwo decode`'s hot path), a legacy frame through
/// [`hi226_json`].
fn write_hi226_line(
    out: &mut dyn Write,
    f: &hi226::Frame,
    index: u64,
    offset: u64,
) -> std::io::Result<()> {
    let Some(s) = &f.imusol else {
        return writeln!(out, "{}", hi226_json(f, index, offset));
    };
    let mut status = [0u8; 6];
    let status = hex16(s.main_status, &mut status);
    let line = ImuSolLine {
        acc_g: &s.acc_g,
        frame: index,
        gyr_dps: &s.gyr_dps,
        mag_ut: &s.mag_ut,
        offset,
        payload_len: f.payload_len,
        pressure_pa: s.pressure_pa,
        quat_wxyz: &s.quat_wxyz,
        rpy_deg: &s.rpy_deg,
        status,
        tag: "0x91",
        temp_c: s.temperature_c,
        time_ms: s.time_ms,
        unknown_tags: (f.unknown_tags > 0).then_some(f.unknown_tags),
    };
    serde_json::to_writer(&mut *out, &line)?;
    out.write_all(b"\n")
}

/// `0xHHHH` of `v` in `buf`.
fn hex16(v: u16, buf: &mut [u8; 6]) -> &str {
    const HEX: &[u8; 16] = b"0123456789ABCDEF";
    buf[0] = b'0';
    buf[1] = b'x';
    for i in 0..4 {
        buf[2 + i] = HEX[usize::from((v >> (12 - 4 * i)) & 0xF)];
    }
    // ASCII throughout
    std::str::from_utf8(buf).unwrap_or("0x????")
}

/// JSON of one Hi226 frame (field names as in the protocol docs, units in the names).
pub fn hi226_json(f: &hi226::Frame, index: u64, offset: u64) -> Value {
    let mut o = serde_json::Map::new();
    o.insert("frame".into(), json!(index));
    o.insert("offset".into(), json!(offset));
    o.insert("payload_len".into(), json!(f.payload_len));
    if let Some(s) = &f.imusol {
        o.insert("tag".into(), json!("0x91"));
        o.insert("status".into(), json!(format!("0x{:04X}", s.main_status)));
        o.insert("temp_c".into(), json!(s.temperature_c));
        o.insert("pressure_pa".into(), json!(s.pressure_pa));
        o.insert("time_ms".into(), json!(s.time_ms));
        o.insert("acc_g".into(), json!(s.acc_g));
        o.insert("gyr_dps".into(), json!(s.gyr_dps));
        o.insert("mag_ut".into(), json!(s.mag_ut));
        o.insert("rpy_deg".into(), json!(s.rpy_deg));
        o.insert("quat_wxyz".into(), json!(s.quat_wxyz));
    } else {
        o.insert("tag".into(), json!("legacy"));
        if let Some(v) = f.user_id {
            o.insert("user_id".into(), json!(v));
        }
        if let Some(v) = f.acc_g {
            o.insert("acc_g".into(), json!(v));
        }
        if let Some(v) = f.gyr_dps {
            o.insert("gyr_dps".into(), json!(v));
        }
        if let Some(v) = f.mag_ut {
            o.insert("mag_ut".into(), json!(v));
        }
        if let Some(v) = f.rpy_deg {
            o.insert("rpy_deg".into(), json!(v));
        }
        if let Some(v) = f.quat_wxyz {
            o.insert("quat_wxyz".into(), json!(v));
        }
        if let Some(v) = f.pressure_pa {
            o.insert("pressure_pa".into(), json!(v));
        }
    }
    if f.unknown_tags > 0 {
        o.insert("unknown_tags".into(), json!(f.unknown_tags));
    }
    Value::Object(o)
}

/// Decodes a Hi226 capture; returns the number of errors.
pub fn hi226_file(path: &Path, out: &mut dyn Write, err: &mut dyn Write) -> Result<u64> {
    let data = read(path)?;
    let mut dec = hi226::Decoder::new();
    let mut index = 0u64;
    let mut shown = 0usize;
    let mut io_err = None;
    // Byte at a time, so each event's position in the file is exact.
    let mut handle = |ev: hi226::Event, dec_pos: u64| match ev {
        hi226::Event::Frame(f) => {
            let len = u64::from(f.payload_len) + hi226::HEADER_LEN as u64;
            let r = write_hi226_line(out, &f, index, dec_pos.saturating_sub(len));
            index += 1;
            if let Err(e) = r {
                io_err.get_or_insert(e);
            }
        }
        hi226::Event::Error(e) => {
            if shown < MAX_ERRORS_SHOWN {
                let _ = writeln!(err, "{}: near byte {dec_pos}: {e}", path.display());
            }
            shown += 1;
        }
    };
    for (i, b) in data.iter().enumerate() {
        let consumed = (i + 1) as u64;
        // One byte always fits after a drain (the decoder holds < 512 bytes then).
        dec.feed(std::slice::from_ref(b));
        while let Some(ev) = dec.next_event() {
            let pos = consumed - dec.buffered() as u64;
            handle(ev, pos);
        }
    }
    dec.finish();
    while let Some(ev) = dec.next_event() {
        let pos = data.len() as u64 - dec.buffered() as u64;
        handle(ev, pos);
    }
    if let Some(e) = io_err {
        return Err(e.into());
    }
    let s = dec.stats();
    if shown > MAX_ERRORS_SHOWN {
        writeln!(err, "... {} more errors", shown - MAX_ERRORS_SHOWN)?;
    }
    writeln!(
        err,
        "hi226 {}: {} bytes, {} frames, {} CRC errors, {} length errors, {} payload errors, \
         {} resyncs, {} bytes skipped, {} frames with unknown tags",
        path.display(),
        s.bytes,
        s.frames,
        s.crc_errors,
        s.length_errors,
        s.payload_errors,
        s.resyncs,
        s.bytes_skipped,
        s.unknown_tags
    )?;
    Ok(s.crc_errors + s.length_errors + s.payload_errors)
}

/// JSON of one STM32 message (signal names as in `config/stm32.dbc`).
pub fn stm32_json(m: &Message, index: u64) -> Value {
    let signals = match m {
        Message::EncoderSample(e) => json!({
            "t_us": e.t_us, "left_ticks": e.left_ticks, "right_ticks": e.right_ticks}),
        Message::MotorStatus(s) => json!({
            "left_current_ma": s.left_current_ma, "right_current_ma": s.right_current_ma,
            "battery_mv": s.battery_mv, "fault_flags": s.fault_flags}),
        Message::WheelCommand(c) => json!({
            "left_mrad_s": c.left_mrad_s, "right_mrad_s": c.right_mrad_s,
            "ttl_ms": c.ttl_ms, "seq": c.seq, "flags": c.flags}),
        Message::TimePing(p) => json!({"seq": p.seq, "host_t": p.host_t}),
        Message::TimePong(p) => json!({"seq": p.seq, "t_us": p.t_us}),
        Message::Heartbeat(h) => json!({
            "state": h.state, "fw_version": h.fw_version,
            "uptime_s": h.uptime_s, "error_count": h.error_count}),
    };
    let mut o = serde_json::Map::new();
    o.insert("frame".into(), json!(index));
    o.insert("name".into(), json!(m.name()));
    o.insert("id".into(), json!(format!("0x{:03X}", m.id())));
    if let Value::Object(s) = signals {
        o.extend(s);
    }
    Value::Object(o)
}

/// Decodes an STM32 serial capture; returns the number of errors.
pub fn stm32_file(path: &Path, out: &mut dyn Write, err: &mut dyn Write) -> Result<u64> {
    let data = read(path)?;
    let mut dec = serial::Decoder::new();
    let mut index = 0u64;
    let mut shown = 0usize;
    let mut io_err = None;
    dec.push(&data, |ev| match ev {
        serial::Event::Message(m) => {
            if let Err(e) = writeln!(out, "{}", stm32_json(&m, index)) {
                io_err.get_or_insert(e);
            }
            index += 1;
        }
        serial::Event::Error(e) => {
            if shown < MAX_ERRORS_SHOWN {
                let _ = writeln!(err, "{}: frame after #{index}: {e}", path.display());
            }
            shown += 1;
        }
    });
    if let Some(e) = io_err {
        return Err(e.into());
    }
    let s = dec.stats();
    if shown > MAX_ERRORS_SHOWN {
        writeln!(err, "... {} more errors", shown - MAX_ERRORS_SHOWN)?;
    }
    let trailing = dec.buffered();
    writeln!(
        err,
        "stm32 {}: {} bytes, {} frames, {} CRC errors, {} COBS errors, {} length errors, \
         {} unknown ids, {} bytes skipped{}",
        path.display(),
        s.bytes,
        s.frames,
        s.crc_errors,
        s.cobs_errors,
        s.length_errors,
        s.unknown_ids,
        s.bytes_skipped,
        if trailing > 0 {
            format!(", {trailing} bytes of an unterminated frame at the end")
        } else {
            String::new()
        }
    )?;
    Ok(s.crc_errors + s.cobs_errors + s.length_errors + s.unknown_ids)
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware_protocol::hi226::ImuSol;
    use firmware_protocol::stm32::EncoderSample;

    #[test]
    fn hi226_capture_with_noise_decodes_with_offsets_and_summary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cap.bin");
        let mut bytes = vec![0x11, 0x22, 0x5A];
        let mut frame = [0u8; 82];
        ImuSol {
            time_ms: 1234,
            acc_g: [0.0, 0.0, 1.0],
            ..Default::default()
        }
        .encode_frame(&mut frame)
        .unwrap();
        bytes.extend(frame);
        let mut bad = frame;
        bad[40] ^= 1;
        bytes.extend(bad);
        bytes.extend(frame);
        std::fs::write(&path, &bytes).unwrap();
        let (mut out, mut err) = (Vec::new(), Vec::new());
        let errors = hi226_file(&path, &mut out, &mut err).unwrap();
        assert_eq!(errors, 1);
        let lines: Vec<Value> = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0]["offset"], 3);
        assert_eq!(lines[1]["offset"], 3 + 82 + 82);
        assert_eq!(lines[0]["time_ms"], 1234);
        assert_eq!(lines[0]["acc_g"][2], 1.0);
        let err = String::from_utf8(err).unwrap();
        assert!(err.contains("2 frames, 1 CRC errors"), "{err}");
    }

    #[test]
    fn stm32_capture_decodes_signals_by_dbc_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cap.bin");
        let mut buf = [0u8; serial::MAX_ENCODED_LEN];
        let m = Message::EncoderSample(EncoderSample {
            t_us: 99,
            left_ticks: 5,
            right_ticks: 65535,
        });
        let n = serial::encode(&m, &mut buf).unwrap();
        std::fs::write(&path, &buf[..n]).unwrap();
        let (mut out, mut err) = (Vec::new(), Vec::new());
        assert_eq!(stm32_file(&path, &mut out, &mut err).unwrap(), 0);
        let v: Value = serde_json::from_slice(out.split(|&b| b == b'\n').next().unwrap()).unwrap();
        assert_eq!(v["name"], "EncoderSample");
        assert_eq!(v["id"], "0x101");
        assert_eq!(v["right_ticks"], 65535);
    }
}
