//! Camera images in the field log as ROS image_transport writes them:
//! `sensor_msgs/CompressedImage` with JPEG colour (`compressed` transport, format
//! `rgb8; jpeg compressed bgr8`) and lossless 16-bit PNG depth (`compressedDepth`
//! transport, format `16UC1; compressedDepth png`: a 12-byte config header, then the
//! PNG). Foxglove, `ros2 bag` and `image_transport republish` read both.
//!
//! Depth is written in millimetres (REP 118), like the raw `16UC1` images of
//! [`crate::ros::encode_depth`]; PNG keeps every value, so depth is exact.

use viwo_bus::RgbdFrame;
use viwo_core::image::{JpegError, decode_jpeg_rgb8};

use crate::cdr::{CdrError, CdrReader, CdrWriter};
use crate::ros::Schema;

/// The `format` of a JPEG colour image (image_transport `compressed`).
pub const JPEG_FORMAT: &str = "rgb8; jpeg compressed bgr8";
/// The `format` of a PNG depth image (image_transport `compressedDepth`).
pub const DEPTH_PNG_FORMAT: &str = "16UC1; compressedDepth png";
/// Size of compressedDepth's `ConfigHeader` (int32 format, float32 depthQuantA/B).
const DEPTH_HEADER_LEN: usize = 12;
const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];

/// `sensor_msgs/msg/CompressedImage`.
pub fn compressed_image_schema() -> Schema {
    Schema {
        name: "sensor_msgs/msg/CompressedImage",
        text: crate::ros::with_header_deps("std_msgs/Header header\nstring format\nuint8[] data\n"),
    }
}

/// Why an image could not be compressed or read back.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// The CDR message is cut short or malformed.
    #[error("CompressedImage message: {0}")]
    Cdr(#[from] CdrError),
    /// JPEG encoding failed.
    #[error("JPEG encoding: {0}")]
    JpegEncode(String),
    /// JPEG decoding failed.
    #[error("JPEG decoding: {0}")]
    JpegDecode(String),
    /// PNG encoding or decoding failed.
    #[error("PNG: {0}")]
    Png(String),
    /// The image is not what the camera_info says.
    #[error("{what} is {got_w}×{got_h}, the camera_info says {width}×{height}")]
    Size {
        /// What was decoded.
        what: &'static str,
        /// Decoded width.
        got_w: u32,
        /// Decoded height.
        got_h: u32,
        /// Expected width.
        width: u32,
        /// Expected height.
        height: u32,
    },
    /// A format this reader does not know.
    #[error("unsupported CompressedImage format '{0}'")]
    Format(String),
}

/// The images of one RGB-D frame, borrowed (from a bus frame or an owned copy).
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    /// Host time of the frame, ns.
    pub t_ns: u64,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Metres per depth unit.
    pub depth_scale_m: f32,
    /// RGB8, `width·height·3` bytes.
    pub rgb: &'a [u8],
    /// Depth in `depth_scale_m`, `width·height` values, 0 = no data.
    pub depth: &'a [u16],
}

impl<'a> FrameView<'a> {
    /// The used part of a bus frame.
    pub fn of(f: &'a RgbdFrame) -> Self {
        FrameView {
            t_ns: f.t_host_ns,
            width: f.width,
            height: f.height,
            depth_scale_m: f.depth_scale_m,
            rgb: f.rgb(),
            depth: f.depth(),
        }
    }
}

/// An owned copy of a frame's images (what the recorder hands to its encoder thread:
/// the bus sample goes back at once).
#[derive(Debug, Clone, Default)]
pub struct OwnedFrame {
    /// See [`FrameView`].
    pub t_ns: u64,
    /// See [`FrameView`].
    pub width: u32,
    /// See [`FrameView`].
    pub height: u32,
    /// See [`FrameView`].
    pub depth_scale_m: f32,
    /// See [`FrameView`].
    pub rgb: Vec<u8>,
    /// See [`FrameView`].
    pub depth: Vec<u16>,
}

impl OwnedFrame {
    /// Copies the used part of a bus frame.
    pub fn copy_of(f: &RgbdFrame) -> Self {
        OwnedFrame {
            t_ns: f.t_host_ns,
            width: f.width,
            height: f.height,
            depth_scale_m: f.depth_scale_m,
            rgb: f.rgb().to_vec(),
            depth: f.depth().to_vec(),
        }
    }

    /// Borrowed.
    pub fn view(&self) -> FrameView<'_> {
        FrameView {
            t_ns: self.t_ns,
            width: self.width,
            height: self.height,
            depth_scale_m: self.depth_scale_m,
            rgb: &self.rgb,
            depth: &self.depth,
        }
    }
}

/// Reusable buffers of the encoder (no allocation per frame once warmed up).
#[derive(Debug, Default)]
pub struct ImageEncoder {
    jpeg: Vec<u8>,
    png: Vec<u8>,
    scratch: Vec<u8>,
}

impl ImageEncoder {
    /// An encoder with empty buffers.
    pub fn new() -> Self {
        ImageEncoder::default()
    }

    /// Writes the colour image of `f` as a JPEG `CompressedImage` of `quality` (1–100).
    pub fn color(
        &mut self,
        f: &FrameView<'_>,
        quality: u8,
        w: &mut CdrWriter,
    ) -> Result<(), CodecError> {
        let need = f.width as usize * f.height as usize * 3;
        if f.rgb.len() != need {
            return Err(CodecError::JpegEncode(format!(
                "{} colour bytes for {}×{} RGB8 ({need} expected)",
                f.rgb.len(),
                f.width,
                f.height
            )));
        }
        if f.width > u32::from(u16::MAX) || f.height > u32::from(u16::MAX) {
            return Err(CodecError::JpegEncode(format!(
                "{}×{} is beyond JPEG's 65535 px",
                f.width, f.height
            )));
        }
        self.jpeg.clear();
        let mut enc = jpeg_encoder::Encoder::new(&mut self.jpeg, quality.clamp(1, 100));
        // 4:2:0, what cameras and image_transport's OpenCV encoder produce
        enc.set_sampling_factor(jpeg_encoder::SamplingFactor::F_2_2);
        enc.encode(
            f.rgb,
            f.width as u16,
            f.height as u16,
            jpeg_encoder::ColorType::Rgb,
        )
        .map_err(|e| CodecError::JpegEncode(e.to_string()))?;
        w.header(f.t_ns, viwo_core::tf::frames::CAMERA_COLOR_OPTICAL_FRAME);
        w.string(JPEG_FORMAT);
        w.bytes_seq(&self.jpeg);
        Ok(())
    }

    /// Writes the depth image of `f` (converted to mm) as a compressedDepth PNG.
    pub fn depth(&mut self, f: &FrameView<'_>, w: &mut CdrWriter) -> Result<(), CodecError> {
        if f.depth.len() != f.width as usize * f.height as usize {
            return Err(CodecError::Png(format!(
                "{} depth values for {}×{}",
                f.depth.len(),
                f.width,
                f.height
            )));
        }
        let to_mm = crate::ros::depth_to_mm_factor(f.depth_scale_m);
        self.scratch.clear();
        self.scratch.reserve(f.depth.len() * 2);
        for &v in f.depth {
            // PNG stores 16-bit samples big-endian
            self.scratch
                .extend_from_slice(&crate::ros::depth_to_mm(v, to_mm).to_be_bytes());
        }
        self.png.clear();
        self.png.extend_from_slice(&depth_config_header());
        {
            let mut enc = png::Encoder::new(&mut self.png, f.width, f.height);
            enc.set_color(png::ColorType::Grayscale);
            enc.set_depth(png::BitDepth::Sixteen);
            enc.set_compression(png::Compression::Fast);
            // Sub with fast deflate: 442 KB for a 640×480 simulated D435 frame in 2.3 ms;
            // default deflate saves 14 % for 20× the time
            enc.set_filter(png::FilterType::Sub);
            let mut wr = enc
                .write_header()
                .map_err(|e| CodecError::Png(e.to_string()))?;
            wr.write_image_data(&self.scratch)
                .map_err(|e| CodecError::Png(e.to_string()))?;
            wr.finish().map_err(|e| CodecError::Png(e.to_string()))?;
        }
        w.header(f.t_ns, viwo_core::tf::frames::CAMERA_COLOR_OPTICAL_FRAME);
        w.string(DEPTH_PNG_FORMAT);
        w.bytes_seq(&self.png);
        Ok(())
    }
}

/// compressedDepth's `ConfigHeader` for 16UC1 (format 0 = PNG; the quantization
/// parameters are only used for 32FC1 inverse depth).
fn depth_config_header() -> [u8; DEPTH_HEADER_LEN] {
    let mut h = [0u8; DEPTH_HEADER_LEN];
    h[..4].copy_from_slice(&0i32.to_le_bytes());
    h
}

/// A `sensor_msgs/CompressedImage` read back (the data borrowed from the message).
#[derive(Debug, Clone, Copy)]
pub struct CompressedView<'a> {
    /// Header stamp, ns.
    pub t_ns: u64,
    /// Header frame.
    pub frame_id: &'a str,
    /// `rgb8; jpeg compressed bgr8`, `16UC1; compressedDepth png`, `jpeg`, `png`, ...
    pub format: &'a str,
    /// The compressed bytes.
    pub data: &'a [u8],
}

/// Back from `sensor_msgs/CompressedImage`.
pub fn decode_compressed(b: &[u8]) -> Result<CompressedView<'_>, CdrError> {
    let mut r = CdrReader::new(b)?;
    let t_ns = r.time()?;
    let frame_id = r.string()?;
    let format = r.string()?;
    let data = r.bytes_seq()?;
    Ok(CompressedView {
        t_ns,
        frame_id,
        format,
        data,
    })
}

/// The codec named by a `format` string: `jpeg`/`png` (image_transport writes
/// `"<enc>; jpeg compressed <enc>"`, others just `"jpeg"`).
fn codec_of(format: &str) -> Option<&'static str> {
    let f = format.to_ascii_lowercase();
    if f.contains("jpeg") || f.contains("jpg") {
        Some("jpeg")
    } else if f.contains("png") {
        Some("png")
    } else {
        None
    }
}

/// Decodes a JPEG (or 8-bit RGB PNG) colour image of `width`×`height` into `dst`
/// (`width·height·3` bytes, RGB).
pub fn decode_color_into(
    im: &CompressedView<'_>,
    width: u32,
    height: u32,
    dst: &mut [u8],
) -> Result<(), CodecError> {
    let need = width as usize * height as usize * 3;
    if dst.len() < need {
        return Err(CodecError::Size {
            what: "destination",
            got_w: dst.len() as u32,
            got_h: 1,
            width,
            height,
        });
    }
    match codec_of(im.format) {
        // An image larger than the camera_info says is refused in its headers.
        Some("jpeg") => {
            decode_jpeg_rgb8(im.data, width, height, (width, height), dst).map_err(|e| match e {
                JpegError::Decode(e) => CodecError::JpegDecode(e),
                JpegError::Size { got_w, got_h, .. } => CodecError::Size {
                    what: "JPEG",
                    got_w,
                    got_h,
                    width,
                    height,
                },
                JpegError::Destination { got, .. } => CodecError::Size {
                    what: "destination",
                    got_w: got as u32,
                    got_h: 1,
                    width,
                    height,
                },
            })
        }
        Some(_) => {
            let (w, h, bytes) = decode_png(png_part(im.data))?;
            if (w, h) != (width, height) || bytes.len() != need {
                return Err(CodecError::Size {
                    what: "PNG (want RGB8)",
                    got_w: w,
                    got_h: h,
                    width,
                    height,
                });
            }
            dst[..need].copy_from_slice(&bytes);
            Ok(())
        }
        None => Err(CodecError::Format(im.format.to_string())),
    }
}

/// Decodes a compressedDepth (or plain 16-bit PNG) depth image of `width`×`height`, mm.
pub fn decode_depth_into(
    im: &CompressedView<'_>,
    width: u32,
    height: u32,
    dst: &mut [u16],
) -> Result<(), CodecError> {
    if codec_of(im.format) != Some("png") || im.format.to_ascii_lowercase().contains("32fc1") {
        return Err(CodecError::Format(im.format.to_string()));
    }
    let (w, h, bytes) = decode_png(png_part(im.data))?;
    let n = width as usize * height as usize;
    if (w, h) != (width, height) || bytes.len() != n * 2 || dst.len() < n {
        return Err(CodecError::Size {
            what: "16-bit PNG",
            got_w: w,
            got_h: h,
            width,
            height,
        });
    }
    for (d, b) in dst[..n].iter_mut().zip(bytes.chunks_exact(2)) {
        *d = u16::from_be_bytes([b[0], b[1]]);
    }
    Ok(())
}

/// The PNG inside a compressedDepth payload (after its config header, if any).
fn png_part(data: &[u8]) -> &[u8] {
    if data.starts_with(&PNG_SIGNATURE) {
        data
    } else if data.len() > DEPTH_HEADER_LEN && data[DEPTH_HEADER_LEN..].starts_with(&PNG_SIGNATURE)
    {
        &data[DEPTH_HEADER_LEN..]
    } else {
        data
    }
}

/// The largest decoded image accepted, bytes (a 4096 × 4096 16-bit depth image).
const MAX_DECODED_BYTES: usize = 32 << 20;

/// (width, height, raw bytes) of a PNG, no transformations (16-bit stays big-endian).
fn decode_png(data: &[u8]) -> Result<(u32, u32, Vec<u8>), CodecError> {
    let png_err = |e: png::DecodingError| CodecError::Png(e.to_string());
    let mut dec = png::Decoder::new(std::io::Cursor::new(data));
    dec.set_transformations(png::Transformations::IDENTITY);
    // a hostile header must not make us allocate gigabytes
    dec.set_limits(png::Limits { bytes: 64 << 20 });
    let mut reader = dec.read_info().map_err(png_err)?;
    // The limit covers the decoder's own buffers, not the image it is asked to fill:
    // its size comes from the header (fuzz/regressions/log_reader: 270 GB for a
    // 100-byte image) and is checked before it is allocated.
    let size = reader.output_buffer_size();
    if size > MAX_DECODED_BYTES {
        let i = reader.info();
        return Err(CodecError::Png(format!(
            "a {}×{} image of {size} bytes (at most {MAX_DECODED_BYTES})",
            i.width, i.height
        )));
    }
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(png_err)?;
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, buf))
}

/// The camera topics of the log.
pub mod topics {
    /// Colour, `sensor_msgs/Image` (`rgb8`).
    pub const COLOR_RAW: &str = "/camera/color/image_raw";
    /// Depth, `sensor_msgs/Image` (`16UC1`, mm).
    pub const DEPTH_RAW: &str = "/camera/depth/image_raw";
    /// Colour, JPEG `sensor_msgs/CompressedImage`.
    pub const COLOR_JPEG: &str = "/camera/color/image_raw/compressed";
    /// Depth, compressedDepth PNG `sensor_msgs/CompressedImage` (mm).
    pub const DEPTH_PNG: &str = "/camera/depth/image_raw/compressedDepth";
    /// Intrinsics.
    pub const CAMERA_INFO: &str = "/camera/color/camera_info";
}

/// Which image of an RGB-D frame a message holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Plane {
    /// The colour image.
    Color,
    /// The depth image.
    Depth,
}

/// The plane of an image topic (raw or compressed); `None` for other topics.
pub fn plane_of(topic: &str) -> Option<Plane> {
    match topic {
        topics::COLOR_RAW | topics::COLOR_JPEG => Some(Plane::Color),
        topics::DEPTH_RAW | topics::DEPTH_PNG => Some(Plane::Depth),
        _ => None,
    }
}

fn is_compressed(topic: &str) -> bool {
    matches!(topic, topics::COLOR_JPEG | topics::DEPTH_PNG)
}

/// The header stamp of an image message, without decoding its pixels.
pub fn image_stamp(topic: &str, data: &[u8]) -> Result<(Plane, u64), CodecError> {
    let plane = plane_of(topic).ok_or_else(|| CodecError::Format(topic.to_string()))?;
    let t = if is_compressed(topic) {
        decode_compressed(data)?.t_ns
    } else {
        crate::ros::decode_image(data)?.t_ns
    };
    Ok((plane, t))
}

fn check_raw(
    im: &crate::ros::ImageView<'_>,
    encoding: &'static str,
    bpp: u32,
    width: u32,
    height: u32,
) -> Result<usize, CodecError> {
    if im.encoding != encoding || im.width != width || im.height != height {
        return Err(CodecError::Size {
            what: if bpp == 3 {
                "rgb8 image"
            } else {
                "16UC1 image"
            },
            got_w: im.width,
            got_h: im.height,
            width,
            height,
        });
    }
    let row = (width * bpp) as usize;
    if im.step as usize != row {
        return Err(CodecError::Format(format!(
            "{} with rows of {} bytes, not {row}",
            im.encoding, im.step
        )));
    }
    Ok(row * height as usize)
}

/// Decodes the colour image of a message on `topic` (raw `rgb8` or JPEG/PNG) of
/// `width`×`height` into `out` (resized); returns its stamp.
pub fn decode_color(
    topic: &str,
    data: &[u8],
    width: u32,
    height: u32,
    out: &mut Vec<u8>,
) -> Result<u64, CodecError> {
    out.resize(width as usize * height as usize * 3, 0);
    if is_compressed(topic) {
        let v = decode_compressed(data)?;
        decode_color_into(&v, width, height, out)?;
        Ok(v.t_ns)
    } else {
        let im = crate::ros::decode_image(data)?;
        let n = check_raw(&im, "rgb8", 3, width, height)?;
        out.copy_from_slice(&im.data[..n]);
        Ok(im.t_ns)
    }
}

/// Decodes the depth image of a message on `topic` (raw `16UC1` or compressedDepth PNG)
/// of `width`×`height` into `out` (resized), mm; returns its stamp.
pub fn decode_depth(
    topic: &str,
    data: &[u8],
    width: u32,
    height: u32,
    out: &mut Vec<u16>,
) -> Result<u64, CodecError> {
    out.resize(width as usize * height as usize, 0);
    if is_compressed(topic) {
        let v = decode_compressed(data)?;
        decode_depth_into(&v, width, height, out)?;
        Ok(v.t_ns)
    } else {
        let im = crate::ros::decode_image(data)?;
        let n = check_raw(&im, "16UC1", 2, width, height)?;
        for (d, b) in out.iter_mut().zip(im.data[..n].chunks_exact(2)) {
            *d = u16::from_le_bytes([b[0], b[1]]);
        }
        Ok(im.t_ns)
    }
}

/// Pairs a log's colour and depth images by stamp into RGB-D frames: each image message
/// is decoded into the slot of its plane, and a frame is complete when both slots hold
/// the same stamp.
#[derive(Debug, Default)]
pub struct FramePairer {
    color: (Option<u64>, Vec<u8>),
    depth: (Option<u64>, Vec<u16>),
}

impl FramePairer {
    /// A pairer with empty slots.
    pub fn new() -> Self {
        FramePairer::default()
    }

    /// Decodes an image message on `topic` (raw or compressed, `width`×`height`); returns
    /// the frame's stamp when it completes one ([`Self::rgb`] and [`Self::depth`] hold it
    /// until the next call). A message that fails to decode empties its plane's slot.
    pub fn push(
        &mut self,
        topic: &str,
        data: &[u8],
        width: u32,
        height: u32,
    ) -> Result<Option<u64>, CodecError> {
        match plane_of(topic).ok_or_else(|| CodecError::Format(topic.to_string()))? {
            Plane::Color => {
                self.color.0 = None;
                self.color.0 = Some(decode_color(topic, data, width, height, &mut self.color.1)?);
            }
            Plane::Depth => {
                self.depth.0 = None;
                self.depth.0 = Some(decode_depth(topic, data, width, height, &mut self.depth.1)?);
            }
        }
        match (self.color.0, self.depth.0) {
            (Some(c), Some(d)) if c == d => {
                (self.color.0, self.depth.0) = (None, None);
                Ok(Some(c))
            }
            _ => Ok(None),
        }
    }

    /// The colour image of the frame [`Self::push`] completed, RGB8.
    pub fn rgb(&self) -> &[u8] {
        &self.color.1
    }

    /// The depth image of the frame [`Self::push`] completed, mm.
    pub fn depth(&self) -> &[u16] {
        &self.depth.1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: u32, h: u32) -> Box<RgbdFrame> {
        let mut f: Box<RgbdFrame> = viwo_bus::boxed_zeroed();
        let (rgb, depth) = f.images_mut(w, h);
        for (i, p) in rgb.chunks_exact_mut(3).enumerate() {
            let (x, y) = (i as u32 % w, i as u32 / w);
            p.copy_from_slice(&[(x * 4) as u8, (y * 4) as u8, ((x + y) * 2) as u8]);
        }
        for (i, d) in depth.iter_mut().enumerate() {
            *d = if i % 17 == 0 {
                0
            } else {
                500 + (i as u16 % 4000)
            };
        }
        f.t_host_ns = 1_234_567_890;
        f.depth_scale_m = 0.001;
        f
    }

    #[test]
    fn depth_round_trips_exactly_and_color_closely() {
        let f = frame(64, 48);
        let mut enc = ImageEncoder::new();
        let mut w = CdrWriter::new();
        enc.depth(&FrameView::of(&f), &mut w).unwrap();
        let v = decode_compressed(w.bytes()).unwrap();
        assert_eq!(v.format, DEPTH_PNG_FORMAT);
        assert_eq!(v.t_ns, f.t_host_ns);
        assert_eq!(
            &v.data[DEPTH_HEADER_LEN..DEPTH_HEADER_LEN + 8],
            &PNG_SIGNATURE
        );
        let mut d = vec![0u16; 64 * 48];
        decode_depth_into(&v, 64, 48, &mut d).unwrap();
        assert_eq!(d, f.depth());

        let mut w = CdrWriter::new();
        enc.color(&FrameView::of(&f), 90, &mut w).unwrap();
        let v = decode_compressed(w.bytes()).unwrap();
        assert_eq!(v.format, JPEG_FORMAT);
        let mut rgb = vec![0u8; 64 * 48 * 3];
        decode_color_into(&v, 64, 48, &mut rgb).unwrap();
        let err: f64 = rgb
            .iter()
            .zip(f.rgb())
            .map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs())
            .sum::<f64>()
            / rgb.len() as f64;
        assert!(err < 4.0, "mean abs error {err}");
    }

    #[test]
    fn raw_and_compressed_topics_decode_alike() {
        let f = frame(32, 16);
        let mut enc = ImageEncoder::new();
        let (mut rgb_raw, mut rgb_jpeg) = (Vec::new(), Vec::new());
        let (mut d_raw, mut d_png) = (Vec::new(), Vec::new());
        let mut w = CdrWriter::new();
        crate::ros::encode_color(&f, &mut w);
        assert_eq!(
            image_stamp(topics::COLOR_RAW, w.bytes()).unwrap(),
            (Plane::Color, f.t_host_ns)
        );
        decode_color(topics::COLOR_RAW, w.bytes(), 32, 16, &mut rgb_raw).unwrap();
        assert!(decode_color(topics::COLOR_RAW, w.bytes(), 16, 16, &mut Vec::new()).is_err());
        let mut w = CdrWriter::new();
        enc.color(&FrameView::of(&f), 95, &mut w).unwrap();
        decode_color(topics::COLOR_JPEG, w.bytes(), 32, 16, &mut rgb_jpeg).unwrap();
        assert_eq!(rgb_raw, f.rgb());
        assert_eq!(rgb_jpeg.len(), rgb_raw.len());
        let mut w = CdrWriter::new();
        crate::ros::encode_depth(&f, &mut w);
        decode_depth(topics::DEPTH_RAW, w.bytes(), 32, 16, &mut d_raw).unwrap();
        let mut w = CdrWriter::new();
        enc.depth(&FrameView::of(&f), &mut w).unwrap();
        assert_eq!(
            image_stamp(topics::DEPTH_PNG, w.bytes()).unwrap(),
            (Plane::Depth, f.t_host_ns)
        );
        decode_depth(topics::DEPTH_PNG, w.bytes(), 32, 16, &mut d_png).unwrap();
        assert_eq!(d_raw, d_png);
        assert_eq!(d_raw, f.depth());
        assert_eq!(plane_of("/imu"), None);
    }

    #[test]
    fn frames_pair_by_stamp_and_a_bad_image_breaks_its_pair() {
        let f = frame(16, 8);
        let mut enc = ImageEncoder::new();
        let (mut c, mut d) = (CdrWriter::new(), CdrWriter::new());
        enc.color(&FrameView::of(&f), 90, &mut c).unwrap();
        enc.depth(&FrameView::of(&f), &mut d).unwrap();
        let mut p = FramePairer::new();
        assert_eq!(p.push(topics::COLOR_JPEG, c.bytes(), 16, 8).unwrap(), None);
        assert_eq!(
            p.push(topics::DEPTH_PNG, d.bytes(), 16, 8).unwrap(),
            Some(f.t_host_ns)
        );
        assert_eq!(p.depth(), f.depth());
        assert_eq!(p.rgb().len(), 16 * 8 * 3);
        // a colour image that fails leaves no colour for the next depth to pair with
        assert_eq!(p.push(topics::COLOR_JPEG, c.bytes(), 16, 8).unwrap(), None);
        assert!(p.push(topics::COLOR_JPEG, &c.bytes()[..40], 16, 8).is_err());
        assert_eq!(p.push(topics::DEPTH_PNG, d.bytes(), 16, 8).unwrap(), None);
        assert!(p.push("/imu", c.bytes(), 16, 8).is_err());
    }

    #[test]
    fn depth_in_other_units_is_written_in_mm() {
        let mut f = frame(8, 4);
        f.depth_scale_m = 0.0001; // 0.1 mm units
        let raw: Vec<u16> = f.depth().to_vec();
        let mut w = CdrWriter::new();
        ImageEncoder::new()
            .depth(&FrameView::of(&f), &mut w)
            .unwrap();
        let mut d = vec![0u16; 32];
        decode_depth_into(&decode_compressed(w.bytes()).unwrap(), 8, 4, &mut d).unwrap();
        for (mm, r) in d.iter().zip(raw) {
            assert_eq!(*mm, ((f64::from(r) * 0.1).round()) as u16);
        }
    }

    #[test]
    fn wrong_size_bad_bytes_and_unknown_formats_are_errors() {
        let f = frame(16, 8);
        let mut enc = ImageEncoder::new();
        let mut w = CdrWriter::new();
        enc.color(&FrameView::of(&f), 80, &mut w).unwrap();
        let v = decode_compressed(w.bytes()).unwrap();
        let mut rgb = vec![0u8; 32 * 8 * 3];
        assert!(matches!(
            decode_color_into(&v, 32, 8, &mut rgb),
            Err(CodecError::Size { .. })
        ));
        let broken = CompressedView {
            data: &v.data[..v.data.len() / 3],
            ..v
        };
        assert!(decode_color_into(&broken, 16, 8, &mut rgb).is_err());
        let unknown = CompressedView { format: "rvl", ..v };
        assert!(matches!(
            decode_depth_into(&unknown, 16, 8, &mut [0u16; 128]),
            Err(CodecError::Format(_))
        ));
        assert!(decode_compressed(&w.bytes()[..10]).is_err());
    }
}
