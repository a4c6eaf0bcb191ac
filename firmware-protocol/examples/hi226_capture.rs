//! Writes a Hi226 capture of N 0x91 frames (a 200 Hz recording with changing values),
//! for timing `viwo decode hi226` and other decoders on the same bytes:
//!
//! ```text
//! cargo run --release -p firmware-protocol --example hi226_capture -- OUT [N]
//! ```

use firmware_protocol::hi226::ImuSol;

fn main() {
    let mut args = std::env::args().skip(1);
    let Some(out) = args.next() else {
        eprintln!("usage: hi226_capture OUT [FRAMES (default 200000)]");
        std::process::exit(2);
    };
    let n: u32 = args.next().map_or(200_000, |s| {
        s.parse().unwrap_or_else(|_| {
            eprintln!("FRAMES must be a whole number, got {s:?}");
            std::process::exit(2)
        })
    });
    let mut bytes = Vec::with_capacity(n as usize * 82);
    let mut frame = [0u8; 128];
    for i in 0..n {
        // a slow turn with vibration: every field changes from frame to frame
        let t = f64::from(i) * 0.005;
        let (s, c) = (t.sin() as f32, t.cos() as f32);
        let wiggle = ((i.wrapping_mul(2_654_435_761) >> 16) % 1000) as f32 * 1e-5;
        let sol = ImuSol {
            main_status: 0x0001,
            temperature_c: 31 + (i / 20_000 % 5) as i8,
            pressure_pa: 101_325.0 + 10.0 * s,
            time_ms: i * 5,
            acc_g: [0.01 * s + wiggle, 0.02 * c - wiggle, 1.0 + wiggle],
            gyr_dps: [0.5 * c, -0.3 * s + wiggle, 12.0 * s],
            mag_ut: [20.0 * c, 20.0 * s, -40.0 + wiggle],
            rpy_deg: [1.0 * s, -0.5 * c, (t * 57.295_78 % 360.0) as f32 - 180.0],
            quat_wxyz: [c, 0.01 * s, 0.02 * c, s],
        };
        let len = sol
            .encode_frame(&mut frame)
            .unwrap_or_else(|e| panic!("a 0x91 frame fits 128 bytes: {e:?}"));
        bytes.extend_from_slice(&frame[..len]);
    }
    if let Err(e) = std::fs::write(&out, &bytes) {
        eprintln!("cannot write {out}: {e}");
        std::process::exit(1);
    }
    eprintln!("{out}: {n} frames, {} bytes", bytes.len());
}
