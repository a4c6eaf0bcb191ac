//! Recorder throughput and CPU share at nominal rates (200 Hz IMU, 100 Hz wheels,
//! 640×480 RGB-D at 30 fps, plus odometry and TF at IMU rate), for each compression.
//!
//! `cargo bench -p viwo-record --bench recorder` — prints MB/s (uncompressed input) when
//! writing as fast as possible, and the recorder's CPU time per second of data at the
//! nominal rates (its CPU share). Frames are rendered once by the simulator (real image
//! statistics, so compression ratios are realistic) and reused.

#![allow(clippy::expect_used)] // a bench: a panic is the failure report
use viwo_bus::{ImuSample, Odometry, RgbdFrame, WheelSample};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_record::cdr::CdrWriter;
use viwo_record::compressed::{FrameView, ImageEncoder};
use viwo_record::log::{Compression, LogConfig, LogWriter};
use viwo_record::recorder::channels;
use viwo_record::ros;

fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into a live local.
    unsafe {
        libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn frames() -> Vec<Box<RgbdFrame>> {
    use viwo_sim::camera::CameraSimConfig;
    use viwo_sim::render::{FrameRequest, Renderer};
    use viwo_sim::runs::ScriptedRun;
    use viwo_sim::world::World;
    let cfg = CameraSimConfig::default();
    let run = ScriptedRun::SPath;
    let world = World::named(run.world());
    let path = run.path();
    let mut r = Renderer::new(cfg, 1).expect("renderer");
    (0..30)
        .map(|i| {
            let mut f = zeroed_frame();
            let (w, h) = (cfg.intrinsics.width, cfg.intrinsics.height);
            let (rgb, depth) = f.images_mut(w, h);
            let req = FrameRequest::from_motion(&cfg, &path, 30 + i * 10);
            r.render_into(&world, &req, rgb, depth).expect("render");
            f.t_host_ns = req.t_s as u64;
            f.depth_scale_m = 0.001;
            f
        })
        .collect()
}

/// A zeroed frame on the heap (2 MB: never on the stack).
fn zeroed_frame() -> Box<RgbdFrame> {
    viwo_bus::boxed_zeroed()
}

/// Writes `secs` of data at nominal rates; returns (input bytes, file bytes, CPU ns).
fn write(
    compression: Compression,
    jpeg_quality: Option<u8>,
    secs: u64,
    frames: &[Box<RgbdFrame>],
) -> (u64, u64, u64, (u64, u64, u64)) {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = LogConfig {
        compression,
        fsync: false,
        min_free_mib: 0.0,
        ..LogConfig::default()
    };
    let mut log = LogWriter::new(cfg, dir.path(), 0).expect("log");
    let mut cdr = CdrWriter::new();
    let mut enc = ImageEncoder::new();
    // compressed colour and depth bytes, frames
    let mut cam = (0u64, 0u64, 0u64);
    let put = |log: &mut LogWriter, ch, t: u64, cdr: &CdrWriter| {
        log.write(ch, t, t, cdr.bytes()).expect("write");
    };
    let cpu0 = thread_cpu_ns();
    let mut input = 0u64;
    let step_ns = 5_000_000u64; // 200 Hz
    for k in 0..secs * 200 {
        let t = k * step_ns;
        let imu = ImuSample {
            seq: k + 1,
            t_host_ns: t,
            gyro_rad_s: [0.01 * (k as f64).sin(), 0.002, -0.3],
            accel_m_s2: [0.1, -0.05, 9.81 + 0.01 * (k as f64).cos()],
            ..Default::default()
        };
        cdr.reset();
        ros::encode_imu(&imu, &mut cdr);
        input += cdr.bytes().len() as u64;
        put(&mut log, &channels::IMU, t, &cdr);
        cdr.reset();
        ros::encode_viwo_imu(&imu, &mut cdr);
        input += cdr.bytes().len() as u64;
        put(&mut log, &channels::VIWO_IMU, t, &cdr);
        let odom = Odometry {
            seq: k + 1,
            t_host_ns: t,
            position_m: [k as f64 * 0.002, 0.0, 0.0],
            ..Default::default()
        };
        cdr.reset();
        ros::encode_odometry(&odom, &mut cdr);
        input += cdr.bytes().len() as u64;
        put(&mut log, &channels::ODOM, t, &cdr);
        if k % 2 == 0 {
            let w = WheelSample {
                seq: k / 2 + 1,
                t_host_ns: t,
                left_ticks: k as i64 * 3,
                right_ticks: k as i64 * 3,
                ..Default::default()
            };
            cdr.reset();
            ros::encode_joint_state(&w, &mut cdr);
            input += cdr.bytes().len() as u64;
            put(&mut log, &channels::WHEEL, t, &cdr);
            cdr.reset();
            ros::encode_viwo_wheel(&w, &mut cdr);
            input += cdr.bytes().len() as u64;
            put(&mut log, &channels::VIWO_WHEEL, t, &cdr);
        }
        // 30 fps ≈ every 6.67 IMU samples
        if (k * 30) / 200 != ((k + 1) * 30) / 200 {
            let f = &frames[(k as usize / 7) % frames.len()];
            input += (f.rgb().len() + 2 * f.depth().len()) as u64;
            if let Some(q) = jpeg_quality {
                cdr.reset();
                enc.color(&FrameView::of(f), q, &mut cdr).expect("jpeg");
                cam.0 += cdr.bytes().len() as u64;
                put(&mut log, &channels::COLOR_JPEG, t, &cdr);
                cdr.reset();
                enc.depth(&FrameView::of(f), &mut cdr).expect("png");
                cam.1 += cdr.bytes().len() as u64;
                cam.2 += 1;
                put(&mut log, &channels::DEPTH_PNG, t, &cdr);
            } else {
                cdr.reset();
                ros::encode_color(f, &mut cdr);
                put(&mut log, &channels::COLOR, t, &cdr);
                cdr.reset();
                ros::encode_depth(f, &mut cdr);
                put(&mut log, &channels::DEPTH, t, &cdr);
            }
        }
        if k % 100 == 0 {
            log.tick(t).expect("tick");
        }
    }
    log.finish().expect("finish");
    let cpu = thread_cpu_ns() - cpu0;
    let file: u64 = log
        .finished_files()
        .iter()
        .map(|p| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0))
        .sum();
    (input, file, cpu, cam)
}

fn main() {
    let secs = 10;
    println!("rendering 30 distinct 640x480 RGB-D frames from the simulator ...");
    let frames = frames();
    let clock = MonotonicClock::new();
    println!(
        "recorder at nominal rates ({secs} s of data: 200 Hz IMU + odometry, 100 Hz wheels, 30 fps RGB-D):"
    );
    let modes = [
        (Compression::Zstd, None),
        (Compression::Lz4, None),
        (Compression::None, None),
        (Compression::Zstd, Some(90)),
        (Compression::Zstd, Some(80)),
    ];
    for (c, q) in modes {
        let t0 = clock.now_ns();
        let (input, file, cpu, cam) = write(c, q, secs, &frames);
        let wall = (clock.now_ns() - t0) as f64 / 1e9;
        println!(
            "  {:<26} input {:>7.1} MB → file {:>7.1} MB ({:.2}×), {:>6.1} MB/s written flat out, CPU {:.2} s per {secs} s of data = {:.1} % of one core",
            match q {
                None => format!("{c:?}, raw camera").to_lowercase(),
                Some(q) => format!("{c:?}, jpeg q{q} + png depth").to_lowercase(),
            },
            input as f64 / 1e6,
            file as f64 / 1e6,
            input as f64 / file.max(1) as f64,
            input as f64 / 1e6 / wall,
            cpu as f64 / 1e9,
            100.0 * cpu as f64 / 1e9 / secs as f64
        );
        if cam.2 > 0 {
            println!(
                "    per frame: colour {:.1} KB, depth {:.1} KB",
                cam.0 as f64 / cam.2 as f64 / 1e3,
                cam.1 as f64 / cam.2 as f64 / 1e3
            );
        }
    }
}
