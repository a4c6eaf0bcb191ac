//! The starting corpus, made with the crates' own encoders and writers so that every
//! seed is a valid input that reaches deep (`examples/make_corpus.rs` writes it to
//! `corpus/<target>/`).

use std::f32::consts::FRAC_1_SQRT_2;
use std::path::{Path, PathBuf};

use firmware_protocol::hi226::{self, ImuSol};
use firmware_protocol::stm32::{
    EncoderSample, Heartbeat, Message, MotorStatus, TimePing, TimePong, WheelCommand, serial,
};
use nalgebra::{Isometry3, Matrix3, Matrix6, Rotation3, Translation3, UnitQuaternion};
use viwo_bus::{
    CameraInfo, DistortionModel, ImuSample, Odometry, SimTruth, VisualPoseMsg, WheelCommandMsg,
    WheelSample,
};
use viwo_drivers::stm32_can::{RECORD_LEN, encode_record};
use viwo_record::cdr::CdrWriter;
use viwo_record::compressed::{FrameView, ImageEncoder};
use viwo_record::log::{ChannelSpec, Compression, LogClass};
use viwo_record::recorder::channels;
use viwo_record::{LogConfig, LogWriter, ros};
use viwo_slam::db::{CloudPoint, NodeData, StoredNode};
use viwo_slam::features::Keypoint;
use viwo_slam::graph::{Edge, EdgeKind};
use viwo_slam::vocabulary::Vocabulary;
use viwo_slam::{Distortion, Intrinsics, MapDb};

use crate::frames::Scene;
use crate::input::Rng;

/// One corpus file.
#[derive(Debug, Clone)]
pub struct Seed {
    /// Its target.
    pub target: &'static str,
    /// File name in `corpus/<target>/`.
    pub name: String,
    /// Contents.
    pub bytes: Vec<u8>,
}

/// Why the corpus could not be made.
pub type SeedError = String;

fn err(what: &str) -> impl Fn(String) -> SeedError + '_ {
    move |e| format!("{what}: {e}")
}

fn seed(target: &'static str, name: &str, bytes: Vec<u8>) -> Seed {
    Seed {
        target,
        name: name.to_string(),
        bytes,
    }
}

// ---------------------------------------------------------------------------- hi226

fn imusol(i: u32) -> ImuSol {
    let a = i as f32 * 0.01;
    ImuSol {
        main_status: 0x0108,
        temperature_c: 31,
        pressure_pa: 100_676.0,
        time_ms: 1_840_392 + 5 * i,
        acc_g: [0.01 * a, -0.02, 0.998],
        gyr_dps: [0.1, -0.2 + a, 0.05],
        mag_ut: [12.0, -3.0, 40.0],
        rpy_deg: [0.5, -1.0, 90.0 + a],
        quat_wxyz: [FRAC_1_SQRT_2, 0.0, 0.0, FRAC_1_SQRT_2],
    }
}

fn hi226_frame(payload: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; hi226::MAX_FRAME_LEN];
    let n = hi226::encode_frame(payload, &mut out).unwrap_or(0);
    out.truncate(n);
    out
}

fn imusol_frame(s: &ImuSol) -> Vec<u8> {
    let mut out = vec![0u8; hi226::IMUSOL_FRAME_LEN];
    let n = s.encode_frame(&mut out).unwrap_or(0);
    out.truncate(n);
    out
}

fn legacy_payload() -> Vec<u8> {
    let mut p = vec![0x90, 7];
    for (tag, v) in [
        (0xA0u8, [10i16, -20, 998]),
        (0xB0, [1, -2, 3]),
        (0xC0, [120, -30, 400]),
    ] {
        p.push(tag);
        for x in v {
            p.extend_from_slice(&x.to_le_bytes());
        }
    }
    p.push(0xD0);
    for x in [50i16, -100, 900] {
        p.extend_from_slice(&x.to_le_bytes());
    }
    p.push(0xD1);
    for x in [1.0f32, 0.0, 0.0, 0.0] {
        p.extend_from_slice(&x.to_le_bytes());
    }
    p.push(0xF0);
    p.extend_from_slice(&101_325.0f32.to_le_bytes());
    p
}

fn hi226_seeds(out: &mut Vec<Seed>) {
    out.push(seed("hi226", "imusol", imusol_frame(&imusol(0))));
    let stream: Vec<u8> = (0..8).flat_map(|i| imusol_frame(&imusol(i))).collect();
    out.push(seed("hi226", "imusol-200hz", stream.clone()));
    out.push(seed(
        "hi226",
        "legacy-items",
        hi226_frame(&legacy_payload()),
    ));
    // Noise with sync bytes, a frame, a cut frame, a frame after a device reset.
    let mut noisy = vec![0x5A, 0x00, 0xA5, 0x5A, 0x5A, 0x13];
    noisy.extend(imusol_frame(&imusol(1)));
    noisy.extend(&imusol_frame(&imusol(2))[..40]);
    noisy.extend(imusol_frame(&ImuSol {
        time_ms: 3,
        ..imusol(3)
    }));
    noisy.push(0x5A);
    out.push(seed("hi226", "noise-cut-reset", noisy));
    // Unknown tag, an item cut short, an over-long length field, a bad CRC.
    let mut odd = hi226_frame(&[0x91, 1, 2, 3]);
    odd.extend(hi226_frame(&[0xA0, 1, 2, 3, 4, 5, 6, 0x42, 9, 9]));
    odd.extend([0x5A, 0xA5, 0xFF, 0xFF, 0, 0, 1, 2, 3]);
    let mut bad_crc = imusol_frame(&imusol(4));
    bad_crc[4] ^= 0xFF;
    odd.extend(bad_crc);
    out.push(seed("hi226", "malformed", odd));
}

// ---------------------------------------------------------------------------- stm32

fn stm32_frame(m: &Message) -> Vec<u8> {
    let mut buf = [0u8; serial::MAX_ENCODED_LEN];
    let n = serial::encode(m, &mut buf).unwrap_or(0);
    buf[..n].to_vec()
}

fn catalog() -> Vec<Message> {
    vec![
        Message::EncoderSample(EncoderSample {
            t_us: 1_000_000,
            left_ticks: 65_530,
            right_ticks: 3,
        }),
        Message::MotorStatus(MotorStatus {
            left_current_ma: -120,
            right_current_ma: 340,
            battery_mv: 12_100,
            fault_flags: 0,
        }),
        Message::WheelCommand(WheelCommand {
            left_mrad_s: 1500,
            right_mrad_s: -1500,
            ttl_ms: 200,
            seq: 9,
            flags: 0,
        }),
        Message::TimePing(TimePing {
            seq: 1,
            host_t: 1_000_000,
        }),
        Message::TimePong(TimePong {
            seq: 1,
            t_us: 1_000_300,
        }),
        Message::Heartbeat(Heartbeat {
            state: 2,
            fw_version: 7,
            uptime_s: 3,
            error_count: 0,
        }),
    ]
}

/// Encoder samples at 100 Hz (ticks wrapping), with heartbeats and pongs to the
/// driver's first TimePings between them.
fn encoder_stream(n: u32) -> Vec<Message> {
    let mut v = Vec::new();
    for i in 0..n {
        v.push(Message::EncoderSample(EncoderSample {
            t_us: 2_000_000 + 10_000 * i,
            left_ticks: 65_500u16.wrapping_add((12 * i) as u16),
            right_ticks: (11 * i) as u16,
        }));
        if i % 10 == 5 {
            v.push(Message::Heartbeat(Heartbeat {
                state: 1,
                fw_version: 7,
                uptime_s: 2 + i / 100,
                error_count: 0,
            }));
            v.push(Message::TimePong(TimePong {
                seq: 1 + i / 10,
                t_us: 2_000_000 + 10_000 * i + 200,
            }));
        }
    }
    v
}

fn stm32_seeds(out: &mut Vec<Seed>) {
    for m in catalog() {
        out.push(seed(
            "stm32_serial",
            &format!("one-{}", m.name()),
            stm32_frame(&m),
        ));
    }
    let stream: Vec<u8> = encoder_stream(30).iter().flat_map(stm32_frame).collect();
    out.push(seed("stm32_serial", "encoders-100hz", stream));
    // Idle delimiters, noise, an unknown id, a wrong length, a bad CRC, an MCU reset.
    let mut odd = vec![0, 0, 0x13, 0x37, 0];
    let mut raw = [0u8; 300];
    let n = serial::encode_raw(0x555, &[1, 2, 3, 4, 5, 6, 7, 8], &mut raw).unwrap_or(0);
    odd.extend(&raw[..n]);
    let n = serial::encode_raw(0x101, &[1, 2, 3], &mut raw).unwrap_or(0);
    odd.extend(&raw[..n]);
    let mut bad = stm32_frame(&catalog()[0]);
    bad[2] ^= 0x40;
    odd.extend(bad);
    odd.extend(stm32_frame(&Message::EncoderSample(EncoderSample {
        t_us: 10,
        left_ticks: 1,
        right_ticks: 1,
    })));
    out.push(seed("stm32_serial", "malformed-reset", odd));
}

// ---------------------------------------------------------------------------- CAN

/// A record with the target's control bytes: `flush` ends a batch, `dt_ms` after the
/// previous one.
fn can_record(mut rec: [u8; RECORD_LEN], flush: bool, dt_ms: u8) -> [u8; RECORD_LEN] {
    rec[5] = u8::from(flush);
    rec[6] = dt_ms;
    rec
}

fn raw_record(can_id: u32, len: u8, data: [u8; 8]) -> [u8; RECORD_LEN] {
    let mut rec = [0u8; RECORD_LEN];
    rec[0..4].copy_from_slice(&can_id.to_ne_bytes());
    rec[4] = len;
    rec[8..].copy_from_slice(&data);
    rec
}

fn can_seeds(out: &mut Vec<Seed>) {
    let all: Vec<u8> = catalog()
        .iter()
        .flat_map(|m| can_record(encode_record(&m.to_can()), true, 10))
        .collect();
    out.push(seed("can_frames", "catalog", all));
    let stream: Vec<u8> = encoder_stream(40)
        .iter()
        .enumerate()
        .flat_map(|(i, m)| can_record(encode_record(&m.to_can()), i % 3 == 2, 10))
        .collect();
    out.push(seed("can_frames", "encoders-100hz", stream));
    // Error frames: a CRC error, bus-off, restarted, a controller problem; an extended
    // and a remote frame; a catalog id with a short length; a truncated datagram.
    let err_id = libc::CAN_ERR_FLAG;
    let mut odd = Vec::new();
    for rec in [
        raw_record(
            err_id | libc::CAN_ERR_PROT,
            8,
            [0, 0, 0x08, 0x08, 0, 0, 0, 0],
        ),
        raw_record(err_id | libc::CAN_ERR_BUSOFF, 8, [0; 8]),
        raw_record(err_id | libc::CAN_ERR_RESTARTED, 8, [0; 8]),
        raw_record(err_id | libc::CAN_ERR_CRTL, 8, [0, 0x04, 0, 0, 0, 0, 0, 0]),
        raw_record(libc::CAN_EFF_FLAG | 0x101, 8, [1; 8]),
        raw_record(libc::CAN_RTR_FLAG | 0x101, 0, [0; 8]),
        raw_record(0x102, 3, [1, 2, 3, 0, 0, 0, 0, 0]),
    ] {
        odd.extend(can_record(rec, false, 5));
    }
    let mut cut = can_record(encode_record(&catalog()[0].to_can()), true, 5);
    cut[7] = 0x80 | 9;
    odd.extend(cut);
    odd.extend(can_record(encode_record(&catalog()[5].to_can()), true, 5));
    odd.extend([0x01, 0x01, 0, 0, 8]);
    out.push(seed("can_frames", "errors-odd-frames", odd));
}

// ---------------------------------------------------------------------------- logs

const W: u32 = 32;
const H: u32 = 24;

fn cdr(f: impl FnOnce(&mut CdrWriter)) -> Vec<u8> {
    let mut w = CdrWriter::new();
    f(&mut w);
    w.bytes().to_vec()
}

fn camera_info(width: u32, height: u32) -> CameraInfo {
    CameraInfo {
        t_host_ns: 1_000_000_000,
        width,
        height,
        fx: 30.0,
        fy: 30.0,
        cx: f64::from(width - 1) / 2.0,
        cy: f64::from(height - 1) / 2.0,
        distortion: [0.01, -0.002, 0.0, 0.0, 0.0],
        distortion_model: DistortionModel::PlumbBob as u32,
        depth_scale_m: 0.001,
        frame_id: viwo_bus::FixedName::new("camera_color_optical_frame"),
        device: viwo_bus::FixedName::new("fuzz"),
        ..CameraInfo::default()
    }
}

/// The messages of a short run, as the recorder encodes them: (channel, time, CDR).
fn log_messages() -> Result<Vec<(ChannelSpec, u64, Vec<u8>)>, SeedError> {
    log_messages_with(camera_info(W, H))
}

/// [`log_messages`] with this camera_info (the images stay W×H).
fn log_messages_with(info: CameraInfo) -> Result<Vec<(ChannelSpec, u64, Vec<u8>)>, SeedError> {
    let t0 = 1_000_000_000u64;
    let mut m = Vec::new();
    for i in 0..6u64 {
        let t = t0 + i * 5_000_000;
        let imu = ImuSample {
            seq: i + 1,
            t_host_ns: t,
            gyro_rad_s: [0.001, -0.002, 0.01],
            accel_m_s2: [0.01, 0.0, 9.81],
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..ImuSample::default()
        };
        m.push((
            channels::VIWO_IMU,
            t,
            cdr(|w| ros::encode_viwo_imu(&imu, w)),
        ));
        m.push((channels::IMU, t, cdr(|w| ros::encode_imu(&imu, w))));
        if i % 2 == 0 {
            let wheel = WheelSample {
                seq: i / 2 + 1,
                t_host_ns: t,
                left_ticks: 10 * i as i64,
                right_ticks: 9 * i as i64,
                ..WheelSample::default()
            };
            m.push((
                channels::VIWO_WHEEL,
                t,
                cdr(|w| ros::encode_viwo_wheel(&wheel, w)),
            ));
        }
    }
    let t = t0 + 10_000_000;
    let odom = Odometry {
        seq: 1,
        t_host_ns: t,
        orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        flags: Odometry::INITIALIZED,
        ..Odometry::default()
    };
    m.push((channels::ODOM, t, cdr(|w| ros::encode_odometry(&odom, w))));
    let vis = VisualPoseMsg {
        t_host_ns: t,
        orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        map_to_odom_xyzw: [0.0, 0.0, 0.0, 1.0],
        ..VisualPoseMsg::default()
    };
    m.push((
        channels::VISUAL_POSE,
        t,
        cdr(|w| ros::encode_visual_pose(&vis, w)),
    ));
    let cmd = WheelCommandMsg {
        t_host_ns: t,
        left_rad_s: 1.0,
        right_rad_s: 1.0,
        ttl_ms: 200,
        seq: 1,
        ..WheelCommandMsg::default()
    };
    m.push((
        channels::WHEEL_CMD,
        t,
        cdr(|w| ros::encode_wheel_command(&cmd, w)),
    ));
    let truth = SimTruth {
        t_true_ns: t,
        ..SimTruth::default()
    };
    m.push((
        channels::SIM_TRUTH,
        t,
        cdr(|w| ros::encode_truth(&truth, w)),
    ));
    m.push((
        channels::CAMERA_INFO,
        t0,
        cdr(|w| ros::encode_camera_info(&info, w)),
    ));
    // One RGB-D frame, raw and compressed.
    let mut rgb = Vec::new();
    Scene::new().cut(0, 0, W as usize, H as usize, &mut rgb);
    let depth: Vec<u16> = (0..W * H).map(|i| 800 + (i % W) as u16 * 4).collect();
    let view = FrameView {
        t_ns: t,
        width: W,
        height: H,
        depth_scale_m: 0.001,
        rgb: &rgb,
        depth: &depth,
    };
    let frame_id = viwo_core::tf::frames::CAMERA_COLOR_OPTICAL_FRAME;
    let raw_color = cdr(|w| {
        w.header(t, frame_id)
            .u32(H)
            .u32(W)
            .string("rgb8")
            .u8(0)
            .u32(W * 3);
        w.bytes_seq(&rgb);
    });
    let depth_bytes: Vec<u8> = depth.iter().flat_map(|d| d.to_le_bytes()).collect();
    let raw_depth = cdr(|w| {
        w.header(t, frame_id)
            .u32(H)
            .u32(W)
            .string("16UC1")
            .u8(0)
            .u32(W * 2);
        w.bytes_seq(&depth_bytes);
    });
    let mut enc = ImageEncoder::new();
    let mut jpeg = CdrWriter::new();
    enc.color(&view, 80, &mut jpeg)
        .map_err(|e| format!("JPEG: {e}"))?;
    let mut png = CdrWriter::new();
    enc.depth(&view, &mut png)
        .map_err(|e| format!("PNG: {e}"))?;
    // On the core file, so that one file holds camera_info and its images.
    let core = |c: &ChannelSpec| ChannelSpec {
        class: LogClass::Core,
        ..c.clone()
    };
    m.push((core(&channels::COLOR), t, raw_color));
    m.push((core(&channels::DEPTH), t, raw_depth));
    let t2 = t + 33_000_000;
    let restamp = |b: &[u8]| {
        // Same images, next stamp (the header's nanoseconds field at bytes 8..12).
        let mut b = b.to_vec();
        b[8..12].copy_from_slice(&((t2 % 1_000_000_000) as u32).to_le_bytes());
        b
    };
    m.push((core(&channels::COLOR_JPEG), t2, restamp(jpeg.bytes())));
    m.push((core(&channels::DEPTH_PNG), t2, restamp(png.bytes())));
    Ok(m)
}

fn write_log(dir: &Path, compression: Compression) -> Result<Vec<u8>, SeedError> {
    let file = write_log_file(dir, compression, log_messages()?)?;
    std::fs::read(&file).map_err(|e| format!("{}: {e}", file.display()))
}

/// A short log (IMU, wheels, one RGB-D frame raw and compressed) whose camera_info
/// claims `width`×`height`, for the hostile-input tests of `viwo replay --pipeline`:
/// the path of the MCAP file written under `dir`.
///
/// # Errors
///
/// Encoding or writing failed.
pub fn log_with_camera_info(dir: &Path, width: u32, height: u32) -> Result<PathBuf, SeedError> {
    let mut info = camera_info(W, H);
    info.width = width;
    info.height = height;
    write_log_file(dir, Compression::Zstd, log_messages_with(info)?)
}

fn write_log_file(
    dir: &Path,
    compression: Compression,
    messages: Vec<(ChannelSpec, u64, Vec<u8>)>,
) -> Result<PathBuf, SeedError> {
    let cfg = LogConfig {
        compression,
        min_free_mib: 0.0,
        fsync: false,
        chunk_size_kib: 4,
        ..LogConfig::default()
    };
    let sub = dir.join(format!("{compression:?}"));
    let mut log = LogWriter::new(cfg, &sub, 1_700_000_000).map_err(|e| e.to_string())?;
    for (c, t, data) in messages {
        log.write(&c, t, t, &data).map_err(|e| e.to_string())?;
    }
    log.finish().map_err(|e| e.to_string())?;
    log.finished_files()
        .first()
        .cloned()
        .ok_or_else(|| "the log writer wrote no file".into())
}

fn log_seeds(out: &mut Vec<Seed>) -> Result<(), SeedError> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let plain = write_log(dir.path(), Compression::None)?;
    // Cut short as by a crash: `viwo log recover` material.
    let cut = plain[..plain.len() * 2 / 3].to_vec();
    out.push(seed("log_reader", "log-uncompressed", plain));
    out.push(seed("log_reader", "log-cut-short", cut));
    out.push(seed(
        "log_reader",
        "log-zstd",
        write_log(dir.path(), Compression::Zstd)?,
    ));
    out.push(seed(
        "log_reader",
        "log-lz4",
        write_log(dir.path(), Compression::Lz4)?,
    ));
    // Single CDR messages (the decoders without MCAP around them).
    let msgs = log_messages()?;
    for topic in [
        channels::VIWO_IMU.topic,
        channels::CAMERA_INFO.topic,
        channels::DEPTH_PNG.topic,
    ] {
        if let Some((_, _, data)) = msgs.iter().find(|(c, _, _)| c.topic == topic) {
            let name = format!("cdr{}", topic.replace('/', "-"));
            out.push(seed("log_reader", &name, data.clone()));
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------- maps

fn node_data(i: u64, rng: &mut Rng) -> NodeData {
    let n = 6;
    let keypoints: Vec<Keypoint> = (0..n)
        .map(|j| Keypoint {
            x: 5.0 + j as f32 * 7.0,
            y: 4.0 + j as f32 * 3.0,
            score: 40.0,
        })
        .collect();
    let descriptors = (0..n)
        .map(|_| {
            [
                rng.next_u64(),
                rng.next_u64(),
                rng.next_u64(),
                rng.next_u64(),
            ]
        })
        .collect();
    let depth_m = (0..n).map(|j| 0.8 + j as f32 * 0.1).collect();
    let bow = (0..4).map(|j| (j * 3 + i as u32, 0.25)).collect();
    // A wall 1.5 m ahead from the floor to above the robot, and floor points.
    let mut cloud = Vec::new();
    for j in 0..24 {
        let x = -0.6 + 0.05 * j as f32;
        for (y, z) in [(0.25f32, 1.5f32), (0.0, 1.5), (-0.2, 1.5), (0.3, 0.9)] {
            cloud.push(CloudPoint {
                p: [x, y, z],
                rgb: [(j * 10) as u8, 100, 200],
            });
        }
    }
    NodeData {
        keypoints,
        descriptors,
        depth_m,
        bow,
        cloud,
    }
}

/// `T_map_camera` of a camera 0.3 m above the floor looking along map x (optical
/// frame: z forward, y down), `i` steps of 0.2 m along x.
fn camera_pose(i: u64) -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ));
    Isometry3::from_parts(
        Translation3::new(0.2 * i as f64, 0.0, 0.3),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn map_file(dir: &Path) -> Result<Vec<u8>, SeedError> {
    let path = dir.join("seed.db");
    let mut db = MapDb::open(&path).map_err(|e| e.to_string())?;
    let k = Intrinsics {
        depth_scale_m: 0.001,
        distortion: Distortion::PlumbBob([0.01, -0.002, 0.0, 0.0, 0.0]),
        ..crate::small_camera()
    };
    let t_base_cam =
        Isometry3::from_parts(Translation3::new(0.1, 0.0, 0.3), camera_pose(0).rotation);
    db.set_camera(&k, &t_base_cam).map_err(|e| e.to_string())?;
    let mut rng = Rng::new(7);
    let data: Vec<NodeData> = (0..3).map(|i| node_data(i, &mut rng)).collect();
    let nodes: Vec<(StoredNode, Option<&NodeData>)> = (0..3u64)
        .map(|i| {
            (
                StoredNode {
                    id: i + 1,
                    t_ns: 1_000_000_000 + i as i64 * 500_000_000,
                    weight: i as u32,
                    pose: camera_pose(i),
                },
                data.get(i as usize),
            )
        })
        .collect();
    let info = Matrix6::identity() * 100.0;
    let edges: Vec<Edge> = [
        (1, 2, EdgeKind::Neighbor),
        (2, 3, EdgeKind::Neighbor),
        (1, 3, EdgeKind::Loop),
    ]
    .into_iter()
    .map(|(from, to, kind)| Edge {
        from,
        to,
        t: camera_pose(from).inverse() * camera_pose(to),
        info,
        kind,
    })
    .collect();
    db.save_graph(&nodes, &edges, &[])
        .map_err(|e| e.to_string())?;
    drop(db);
    std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))
}

fn map_seeds(out: &mut Vec<Seed>) -> Result<(), SeedError> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    out.push(seed("map_db", "map-3-nodes", map_file(dir.path())?));
    let mut rng = Rng::new(9);
    out.push(seed(
        "map_db",
        "node-data",
        node_data(1, &mut rng).to_bytes(),
    ));
    let docs: Vec<Vec<[u64; 4]>> = (0..3)
        .map(|_| {
            (0..20)
                .map(|_| {
                    [
                        rng.next_u64(),
                        rng.next_u64(),
                        rng.next_u64(),
                        rng.next_u64(),
                    ]
                })
                .collect()
        })
        .collect();
    out.push(seed(
        "map_db",
        "vocabulary-k3-l2",
        Vocabulary::train(&docs, 3, 2, 1).to_bytes(),
    ));
    Ok(())
}

// ---------------------------------------------------------------------------- config

fn config_seeds(out: &mut Vec<Seed>) -> Result<(), SeedError> {
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/viwod.toml");
    let text =
        std::fs::read_to_string(&shipped).map_err(|e| format!("{}: {e}", shipped.display()))?;
    out.push(seed("config", "viwod.toml", text.clone().into_bytes()));
    out.push(seed("config", "empty.toml", Vec::new()));
    out.push(seed(
        "config",
        "minimal-can.toml",
        b"[imu]\nport = \"/dev/viwo/imu\"\nbaud = 460800\nrate_hz = 200.0\n\n\
          [stm32]\ntransport = \"can\"\ninterface = \"can0\"\ntime_ping_hz = 5.0\n\n\
          [stm32.commands]\nmax_wheel_rad_s = 10.0\nlease_ms = 300\n\n\
          [fusion.filter]\nmode = \"vo+imu\"\n\n\
          [log]\ncompression = \"lz4\"\ncamera_max_hz = 5.0\n"
            .to_vec(),
    ));
    out.push(seed(
        "config",
        "problems.toml",
        b"[imu]\nrate_hz = nan\nbogus = 1\n\n[stm32]\nbaud = \"fast\"\n\n\
          [slam]\nmode = \"localization\"\ncheckpoint_s = -1\n\n[log]\njpeg_quality = 0\n"
            .to_vec(),
    ));
    Ok(())
}

// ---------------------------------------------------------------------------- SLAM

/// The camera block of `slam_frames` (88 bytes, the order the target reads).
pub fn camera_block(c: &CameraInfo) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend(c.width.to_le_bytes());
    b.extend(c.height.to_le_bytes());
    for v in [c.fx, c.fy, c.cx, c.cy] {
        b.extend(v.to_bits().to_le_bytes());
    }
    for v in c.distortion {
        b.extend(v.to_bits().to_le_bytes());
    }
    b.extend(c.distortion_model.to_le_bytes());
    b.extend(c.depth_scale_m.to_bits().to_le_bytes());
    b
}

/// One frame of `slam_frames`: moving `dx`/8 px right, the wall at `wall_mm`, with a
/// filter output `odom_ms` after the previous one.
fn frame(dt_ms: i16, dx: i8, wall_mm: u16, flags: u8, odom_ms: Option<u16>) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend(dt_ms.to_le_bytes());
    b.push(dx as u8);
    b.push(0);
    b.extend(wall_mm.to_le_bytes());
    b.push(flags | u8::from(odom_ms.is_some()));
    b.push(0);
    if let Some(ms) = odom_ms {
        b.extend((ms * 10).to_le_bytes());
        b.push(0x4 | 0x2); // INITIALIZED | ANCHORED
        b.extend([0, 0, 0, 0, 0, 0, 10]);
    }
    b
}

fn slam_seeds(out: &mut Vec<Seed>) {
    let mut info = camera_info(64, 48);
    info.distortion_model = DistortionModel::None as u32;
    info.distortion = [0.0; 5];
    // The camera slides along the wall (2 px a frame), no odometry; one frame out of
    // order.
    let mut moving = camera_block(&info);
    moving.extend([0u8; 8]);
    for i in 0..6 {
        moving.extend(frame(33, 16, 1200, 0x10, None));
        if i == 3 {
            moving.extend(frame(-50, 8, 1200, 0x10, None));
        }
    }
    out.push(seed("slam_frames", "wall-64x48-moving", moving));
    // Standing still with the filter's outputs as guesses (the SLAM thread's odom_at).
    let mut guided = camera_block(&info);
    guided.extend([0u8; 8]);
    for _ in 0..6 {
        guided.extend(frame(33, 0, 1000, 0x10, Some(33)));
    }
    out.push(seed("slam_frames", "wall-64x48-still-odometry", guided));
    // Intrinsics refused by intrinsics_of (width 640): the plausible ones from the next
    // 8 bytes (48×32, plumb_bob), then raw pixels and depth.
    let mut fallback = camera_block(&camera_info(640, 480));
    fallback.extend([16, 0, 40, 0, 0, 1, 5, 251]);
    fallback.extend(frame(0, 0, 900, 0x20, None));
    fallback.extend(frame(33, 8, 900, 0x20, None));
    let mut raw = frame(33, 0, 0, 0x04 | 0x08, None);
    let mut rng = Rng::new(3);
    raw.extend((0..64).map(|_| rng.next_u64() as u8));
    fallback.extend(raw);
    out.push(seed("slam_frames", "fallback-distorted-raw", fallback));
}

// ---------------------------------------------------------------------------- bus

fn bus_seeds(out: &mut Vec<Seed>) {
    // Mode viwo, default limits; 0.3 s standing still, then driving: IMU every op,
    // wheels every second, a visual pose every tenth, commands.
    let mut s = vec![0u8, 0u8];
    for i in 0..60u8 {
        s.push(16 << 3);
        let turn = if i > 20 { 10 } else { 0 };
        s.extend([0, 0, turn, if i > 20 { 5 } else { 0 }, 0, 0]);
        if i % 2 == 0 {
            s.push((16 << 3) | 1);
            let v = if i > 20 { 12 } else { 0 };
            s.extend([v, v]);
        }
        if i % 10 == 9 {
            s.push((4 << 3) | 2);
            s.extend([i / 4, 0, 0, 0, 10, 0]);
        }
        if i % 15 == 7 {
            s.push((16 << 3) | 3);
            s.extend([8, 8, 50, 0]);
        }
    }
    out.push(seed("bus_samples", "drive-viwo", s));
    // Mode vo+imu, raw limits (NaN speed limit), raw samples between plausible ones.
    let mut s = vec![1u8, 1u8];
    s.extend(f64::NAN.to_bits().to_le_bytes());
    s.extend(200u16.to_le_bytes());
    s.extend(50.0f64.to_bits().to_le_bytes());
    s.extend(50u16.to_le_bytes());
    s.extend(500u16.to_le_bytes());
    for i in 0..30u8 {
        s.push(16 << 3);
        s.extend([0u8; 6]);
        if i % 7 == 3 {
            s.push(4);
            s.extend(u64::MAX.to_le_bytes());
            s.extend(f64::INFINITY.to_bits().to_le_bytes());
            s.extend([0u8; 40]);
        }
        if i % 9 == 4 {
            s.push((16 << 3) | 3 | 4);
            s.extend(0u64.to_le_bytes());
            s.extend(f32::NAN.to_bits().to_le_bytes());
            s.extend(1.0f32.to_bits().to_le_bytes());
            s.extend([100, 0, 1, 0, 2, 0, 0, 0]);
        }
    }
    out.push(seed("bus_samples", "hostile-vo-imu", s));
}

/// Every seed of every target.
pub fn all() -> Result<Vec<Seed>, SeedError> {
    let mut out = Vec::new();
    hi226_seeds(&mut out);
    stm32_seeds(&mut out);
    can_seeds(&mut out);
    log_seeds(&mut out).map_err(err("log_reader seeds"))?;
    map_seeds(&mut out).map_err(err("map_db seeds"))?;
    config_seeds(&mut out).map_err(err("config seeds"))?;
    slam_seeds(&mut out);
    bus_seeds(&mut out);
    Ok(out)
}
