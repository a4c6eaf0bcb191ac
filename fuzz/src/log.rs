//! Field logs: the MCAP reader, every CDR decoder the tools use on a log's messages,
//! image decoding, and `viwo log recover`.

use std::path::Path;

use viwo_bus::{CameraInfo, MAX_IMAGE_HEIGHT, MAX_IMAGE_WIDTH};
use viwo_record::compressed::{self as images, FramePairer, topics};
use viwo_record::recorder::channels;
use viwo_record::{LogFile, recover, ros};

use crate::Depth;

/// What the first pass over a log found for its images (as `viwo replay` keeps it).
#[derive(Debug, Default)]
struct Scan {
    info: Option<CameraInfo>,
    pairer: FramePairer,
    frames: u64,
}

impl Scan {
    /// The frame size to decode images at: the first camera_info's, if the bus could
    /// carry it (what `viwo replay` accepts).
    fn frame_size(&self) -> Option<(u32, u32)> {
        let c = self.info.as_ref()?;
        let fits = c.width > 0
            && c.height > 0
            && c.width as usize <= MAX_IMAGE_WIDTH
            && c.height as usize <= MAX_IMAGE_HEIGHT;
        fits.then_some((c.width, c.height))
    }
}

/// One message as the log tools read it: decoded by topic (`viwo log`, `viwo replay`,
/// `viwo eval`), camera_info turned into the SLAM's intrinsics, images paired into
/// RGB-D frames.
fn decode_message(topic: &str, data: &[u8], scan: &mut Scan) {
    match topic {
        t if t == channels::VIWO_IMU.topic => {
            let _ = ros::decode_viwo_imu(data);
        }
        t if t == channels::VIWO_WHEEL.topic => {
            let _ = ros::decode_viwo_wheel(data);
        }
        t if t == channels::ODOM.topic => {
            let _ = ros::decode_odometry_pose(data);
        }
        t if t == channels::VISUAL_POSE.topic => {
            let _ = ros::decode_visual_pose(data);
        }
        t if t == channels::SIM_TRUTH.topic => {
            let _ = ros::decode_truth(data);
        }
        t if t == channels::WHEEL_CMD.topic => {
            let _ = ros::decode_wheel_command(data);
        }
        topics::CAMERA_INFO => {
            if let Ok(c) = ros::decode_camera_info(data) {
                let _ = viwod::convert::intrinsics_of(&c);
                if scan.info.is_none() {
                    scan.info = Some(c);
                }
            }
        }
        t if images::plane_of(t).is_some() => {
            let _ = images::image_stamp(t, data);
            if let Some((w, h)) = scan.frame_size()
                && let Ok(Some(_)) = scan.pairer.push(t, data, w, h)
            {
                scan.frames += 1;
                let px = w as usize * h as usize;
                assert_eq!(scan.pairer.rgb().len(), px * 3, "paired colour size");
                assert_eq!(scan.pairer.depth().len(), px, "paired depth size");
            }
        }
        _ => {}
    }
}

/// Every CDR decoder on `data` as one message (no MCAP around it); how many decoded it.
fn decode_cdr(data: &[u8]) -> u64 {
    let mut ok = [
        ros::decode_viwo_imu(data).is_ok(),
        ros::decode_viwo_wheel(data).is_ok(),
        ros::decode_odometry_pose(data).is_ok(),
        ros::decode_visual_pose(data).is_ok(),
        ros::decode_truth(data).is_ok(),
        ros::decode_wheel_command(data).is_ok(),
        ros::decode_image(data).is_ok(),
    ]
    .iter()
    .filter(|&&b| b)
    .count() as u64;
    if let Ok(c) = ros::decode_camera_info(data) {
        ok += 1;
        let _ = viwod::convert::intrinsics_of(&c);
    }
    if let Ok(v) = images::decode_compressed(data) {
        // Small sizes: the decoders check the image's own size against them.
        let mut rgb = vec![0u8; 32 * 24 * 3];
        ok += u64::from(images::decode_color_into(&v, 32, 24, &mut rgb).is_ok());
        let mut depth = vec![0u16; 32 * 24];
        ok += u64::from(images::decode_depth_into(&v, 32, 24, &mut depth).is_ok());
    }
    for topic in [
        topics::COLOR_RAW,
        topics::DEPTH_RAW,
        topics::COLOR_JPEG,
        topics::DEPTH_PNG,
    ] {
        let _ = images::image_stamp(topic, data);
        let mut pairer = FramePairer::new();
        let _ = pairer.push(topic, data, 32, 24);
    }
    ok
}

/// Reads a log as `viwo log info` and `viwo replay` do; returns (messages, clean end,
/// RGB-D frames paired).
fn read_log(path: &Path) -> Option<(u64, bool, u64)> {
    let log = LogFile::open_alone(path).ok()?;
    let _ = log.is_complete();
    if let Ok(info) = log.info() {
        let _ = (info.messages(), info.span_ns());
    }
    let mut scan = Scan::default();
    let mut msgs = log.messages().ok()?;
    let mut n = 0;
    for m in msgs.by_ref() {
        let logged = m.as_logged();
        let _ = (logged.schema, logged.publish_time_ns, m.log_time_ns());
        decode_message(m.topic(), m.data(), &mut scan);
        n += 1;
    }
    Some((n, msgs.clean_end(), scan.frames))
}

/// Target `log_reader`: the input is a log file (`*.mcap`).
///
/// Every CDR decoder runs on the input as one message; then the file is read like
/// `viwo log info` and `viwo replay` read it (MCAP chunks, zstd/lz4, a file cut short,
/// every message decoded by its topic, camera_info into the SLAM's intrinsics, images
/// decoded and paired) and recovered like `viwo log recover`: a recovered file must be
/// complete with every message the report counts and the original kept byte for byte;
/// a file that is not recovered must be left as it was.
pub fn log_reader(data: &[u8]) {
    let _ = log_reader_depth(data);
}

/// [`log_reader`], with how far it got.
pub fn log_reader_depth(data: &[u8]) -> Depth {
    let mut depth = Depth::default();
    depth.add("cdr_decoded", decode_cdr(data));
    let Ok(dir) = crate::input::scratch_dir() else {
        return depth;
    };
    let path = dir.path().join("fuzz.mcap");
    if std::fs::write(&path, data).is_err() {
        return depth;
    }
    if let Some((n, clean, frames)) = read_log(&path) {
        depth.add("messages", n);
        depth.add("clean", u64::from(clean));
        depth.add("frames", frames);
    }
    match recover(&path) {
        Ok(r) if !r.was_complete => {
            depth.add("recovered", r.messages);
            let original = r.original.as_deref().map(std::fs::read);
            assert!(
                matches!(&original, Some(Ok(b)) if b == data),
                "log recover: the original is not kept as it was"
            );
            let log = LogFile::open_alone(&path);
            assert!(
                log.as_ref().is_ok_and(LogFile::is_complete),
                "log recover: the recovered file is not complete"
            );
            let (n, clean, _) = read_log(&path).unwrap_or((0, false, 0));
            assert!(
                clean,
                "log recover: the recovered file ends in a damaged record"
            );
            assert_eq!(n, r.messages, "log recover: messages in the recovered file");
        }
        _ => {
            let now = std::fs::read(&path);
            assert!(
                matches!(&now, Ok(b) if b == data),
                "log recover: a file it did not recover was changed"
            );
        }
    }
    depth
}
