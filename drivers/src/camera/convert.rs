//! Pixel conversions from what cameras send to what the bus carries (RGB8, Z16), written
//! straight into the destination (the loaned frame): no intermediate image.
//!
//! - [`yuyv_to_rgb`]: packed YUV 4:2:2 (`YUYV`, the UVC default) → RGB8, BT.601, limited
//!   or full range.
//! - [`MjpegDecoder`]: MJPEG (`MJPG`) → RGB8 with [`viwo_core::image`] (`zune-jpeg`),
//!   including the UVC/AVI flavour that omits the Huffman tables.
//! - [`z16_copy`]: 16-bit little-endian depth (`Z16 `) → `u16` with the source stride.
//!
//! All functions are pure and return [`ConvertError`] on inconsistent sizes instead of
//! panicking: the input comes from a device.

use viwo_core::image::{JpegError, decode_jpeg_rgb8};

/// Why a frame could not be converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConvertError {
    /// The source holds fewer bytes than the format and size need (truncated transfer,
    /// or a driver that reports a different stride).
    #[error("short frame: {got} bytes, {need} needed for {width}x{height} (stride {stride})")]
    Short {
        /// Bytes available.
        got: usize,
        /// Bytes needed.
        need: usize,
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
        /// Bytes per source row.
        stride: usize,
    },
    /// The destination is smaller than the image.
    #[error("destination holds {got} elements, {need} needed")]
    Destination {
        /// Elements available.
        got: usize,
        /// Elements needed.
        need: usize,
    },
    /// The stride is smaller than a row.
    #[error("stride {stride} bytes is less than one row of {row} bytes")]
    Stride {
        /// Bytes per source row.
        stride: usize,
        /// Bytes of one row of pixels.
        row: usize,
    },
    /// YUYV needs an even width (pixels come in pairs sharing U and V).
    #[error("YUYV width {0} is odd")]
    OddWidth(u32),
    /// The JPEG data is broken.
    #[error("MJPEG frame does not decode: {0}")]
    Jpeg(String),
    /// The JPEG decodes to another size than the negotiated format.
    #[error("MJPEG frame is {got_w}x{got_h}, the negotiated format is {width}x{height}")]
    JpegSize {
        /// Decoded width, px.
        got_w: u32,
        /// Decoded height, px.
        got_h: u32,
        /// Expected width, px.
        width: u32,
        /// Expected height, px.
        height: u32,
    },
}

/// Quantization range of Y'CbCr samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum YuvRange {
    /// Y in 16..=235, Cb/Cr in 16..=240 (V4L2's default for YUYV, what UVC cameras send).
    #[default]
    Limited,
    /// Y, Cb, Cr in 0..=255 (JPEG's range; some cameras flag it for YUYV too).
    Full,
}

fn clamp_u8(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

/// Fixed-point (8 fractional bits) BT.601 coefficients for one range.
struct Coeffs {
    y_off: i32,
    y: i32,
    rv: i32,
    gu: i32,
    gv: i32,
    bu: i32,
}

const LIMITED: Coeffs = Coeffs {
    y_off: 16,
    y: 298,  // 255/219 · 256
    rv: 409, // 1.402 · 255/224 · 256
    gu: 100, // 0.344 · 255/224 · 256
    gv: 208, // 0.714 · 255/224 · 256
    bu: 516, // 1.772 · 255/224 · 256
};

const FULL: Coeffs = Coeffs {
    y_off: 0,
    y: 256,
    rv: 359, // 1.402 · 256
    gu: 88,  // 0.344 · 256
    gv: 183, // 0.714 · 256
    bu: 454, // 1.772 · 256
};

/// Converts packed YUYV (Y0 U Y1 V per pixel pair) to RGB8.
///
/// `src` holds `height` rows of `stride` bytes (`stride ≥ 2·width`; V4L2's
/// `bytesperline`); `dst` receives `width·height·3` bytes, rows without padding.
pub fn yuyv_to_rgb(
    src: &[u8],
    stride: usize,
    width: u32,
    height: u32,
    range: YuvRange,
    dst: &mut [u8],
) -> Result<(), ConvertError> {
    if !width.is_multiple_of(2) {
        return Err(ConvertError::OddWidth(width));
    }
    let (w, h) = (width as usize, height as usize);
    check_src(src.len(), stride, w * 2, width, height)?;
    if dst.len() < w * h * 3 {
        return Err(ConvertError::Destination {
            got: dst.len(),
            need: w * h * 3,
        });
    }
    let c = match range {
        YuvRange::Limited => &LIMITED,
        YuvRange::Full => &FULL,
    };
    for (row_in, row_out) in src.chunks(stride).take(h).zip(dst.chunks_exact_mut(w * 3)) {
        for (px, out) in row_in[..w * 2]
            .chunks_exact(4)
            .zip(row_out.chunks_exact_mut(6))
        {
            let d = i32::from(px[1]) - 128;
            let e = i32::from(px[3]) - 128;
            let r_add = c.rv * e + 128;
            let g_add = -c.gu * d - c.gv * e + 128;
            let b_add = c.bu * d + 128;
            for (k, y) in [px[0], px[2]].into_iter().enumerate() {
                let yy = c.y * (i32::from(y) - c.y_off);
                out[k * 3] = clamp_u8((yy + r_add) >> 8);
                out[k * 3 + 1] = clamp_u8((yy + g_add) >> 8);
                out[k * 3 + 2] = clamp_u8((yy + b_add) >> 8);
            }
        }
    }
    Ok(())
}

/// Copies 16-bit little-endian depth (`Z16 `) rows of `stride` bytes into `dst`
/// (`width·height` values, rows without padding).
pub fn z16_copy(
    src: &[u8],
    stride: usize,
    width: u32,
    height: u32,
    dst: &mut [u16],
) -> Result<(), ConvertError> {
    let (w, h) = (width as usize, height as usize);
    check_src(src.len(), stride, w * 2, width, height)?;
    if dst.len() < w * h {
        return Err(ConvertError::Destination {
            got: dst.len(),
            need: w * h,
        });
    }
    for (row_in, row_out) in src.chunks(stride).take(h).zip(dst.chunks_exact_mut(w)) {
        for (b, d) in row_in[..w * 2].chunks_exact(2).zip(row_out.iter_mut()) {
            *d = u16::from_le_bytes([b[0], b[1]]);
        }
    }
    Ok(())
}

/// Copies packed RGB8 rows of `stride` bytes into `dst` (rows without padding).
pub fn rgb_copy(
    src: &[u8],
    stride: usize,
    width: u32,
    height: u32,
    dst: &mut [u8],
) -> Result<(), ConvertError> {
    let (w, h) = (width as usize, height as usize);
    check_src(src.len(), stride, w * 3, width, height)?;
    if dst.len() < w * h * 3 {
        return Err(ConvertError::Destination {
            got: dst.len(),
            need: w * h * 3,
        });
    }
    for (row_in, row_out) in src.chunks(stride).take(h).zip(dst.chunks_exact_mut(w * 3)) {
        row_out.copy_from_slice(&row_in[..w * 3]);
    }
    Ok(())
}

/// Checks that `len` bytes hold `height` rows of `row` bytes at `stride`.
fn check_src(
    len: usize,
    stride: usize,
    row: usize,
    width: u32,
    height: u32,
) -> Result<(), ConvertError> {
    if stride < row {
        return Err(ConvertError::Stride { stride, row });
    }
    let need = match height as usize {
        0 => 0,
        h => stride * (h - 1) + row,
    };
    if len < need {
        return Err(ConvertError::Short {
            got: len,
            need,
            width,
            height,
            stride,
        });
    }
    Ok(())
}

/// The Huffman tables of JPEG Annex K.3 (K.3–K.6) as one DHT segment. Motion-JPEG from
/// UVC cameras (and AVI's MJPG) leaves them out and expects the decoder to use these;
/// decoders only do that when the frame carries an `AVI1` APP0 marker, which most UVC
/// cameras do not send, so the segment is inserted when a frame has none.
const DEFAULT_DHT: [u8; 420] = {
    const DC_LUM_BITS: [u8; 16] = [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0];
    const DC_CHR_BITS: [u8; 16] = [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0];
    const DC_VALS: [u8; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];
    const AC_LUM_BITS: [u8; 16] = [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 0x7d];
    const AC_LUM_VALS: [u8; 162] = [
        0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61,
        0x07, 0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42, 0xb1, 0xc1, 0x15, 0x52,
        0xd1, 0xf0, 0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0a, 0x16, 0x17, 0x18, 0x19, 0x1a, 0x25,
        0x26, 0x27, 0x28, 0x29, 0x2a, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45,
        0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64,
        0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x83,
        0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99,
        0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6,
        0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3,
        0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe1, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8,
        0xe9, 0xea, 0xf1, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa,
    ];
    const AC_CHR_BITS: [u8; 16] = [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 0x77];
    const AC_CHR_VALS: [u8; 162] = [
        0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61,
        0x71, 0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xa1, 0xb1, 0xc1, 0x09, 0x23, 0x33,
        0x52, 0xf0, 0x15, 0x62, 0x72, 0xd1, 0x0a, 0x16, 0x24, 0x34, 0xe1, 0x25, 0xf1, 0x17, 0x18,
        0x19, 0x1a, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44,
        0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63,
        0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a,
        0x82, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97,
        0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4,
        0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca,
        0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7,
        0xe8, 0xe9, 0xea, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa,
    ];
    let mut out = [0u8; 420];
    // marker, then the segment length (everything after the marker: 418 bytes)
    out[0] = 0xff;
    out[1] = 0xc4;
    out[2] = (418u16 >> 8) as u8;
    out[3] = (418u16 & 0xff) as u8;
    let mut at = 4;
    // (table class << 4 | id, code counts, values): DC0, AC0, DC1, AC1
    let tables: [(u8, &[u8; 16], &[u8]); 4] = [
        (0x00, &DC_LUM_BITS, &DC_VALS),
        (0x10, &AC_LUM_BITS, &AC_LUM_VALS),
        (0x01, &DC_CHR_BITS, &DC_VALS),
        (0x11, &AC_CHR_BITS, &AC_CHR_VALS),
    ];
    let mut t = 0;
    while t < tables.len() {
        let (class_id, bits, vals) = tables[t];
        out[at] = class_id;
        at += 1;
        let mut i = 0;
        while i < 16 {
            out[at] = bits[i];
            at += 1;
            i += 1;
        }
        let mut i = 0;
        while i < vals.len() {
            out[at] = vals[i];
            at += 1;
            i += 1;
        }
        t += 1;
    }
    assert!(at == 420, "DHT segment size");
    out
};

/// Whether a JPEG stream defines Huffman tables (a DHT segment before the first scan).
/// `None` when the data is not a well-formed JPEG up to its first scan.
pub fn has_huffman_tables(data: &[u8]) -> Option<bool> {
    if data.len() < 4 || data[0] != 0xff || data[1] != 0xd8 {
        return None;
    }
    let mut i = 2;
    loop {
        // Markers may be preceded by any number of 0xFF fill bytes.
        while *data.get(i)? == 0xff && *data.get(i + 1)? == 0xff {
            i += 1;
        }
        if *data.get(i)? != 0xff {
            return None;
        }
        let marker = *data.get(i + 1)?;
        match marker {
            0xc4 => return Some(true),
            0xda => return Some(false),
            // stand-alone markers without a length
            0x01 | 0xd0..=0xd7 => i += 2,
            _ => {
                let len = usize::from(u16::from_be_bytes([*data.get(i + 2)?, *data.get(i + 3)?]));
                if len < 2 {
                    return None;
                }
                i += 2 + len;
            }
        }
    }
}

/// Decodes MJPEG frames to RGB8 straight into a destination buffer.
///
/// Holds one scratch buffer (grown to the largest frame that needed it) for frames
/// without Huffman tables, which get the standard tables inserted; frames with tables
/// are decoded from the source as they are.
#[derive(Debug, Default)]
pub struct MjpegDecoder {
    scratch: Vec<u8>,
}

impl MjpegDecoder {
    /// A decoder with an empty scratch buffer.
    pub fn new() -> Self {
        MjpegDecoder::default()
    }

    /// A decoder whose scratch buffer is allocated up front for frames of up to `bytes`
    /// (so the capture loop does not allocate).
    pub fn with_capacity(bytes: usize) -> Self {
        MjpegDecoder {
            scratch: Vec::with_capacity(bytes + DEFAULT_DHT.len()),
        }
    }

    /// Decodes one JPEG frame of `width`×`height` into `dst` (`width·height·3` bytes).
    pub fn decode(
        &mut self,
        src: &[u8],
        width: u32,
        height: u32,
        dst: &mut [u8],
    ) -> Result<(), ConvertError> {
        let need = width as usize * height as usize * 3;
        if dst.len() < need {
            return Err(ConvertError::Destination {
                got: dst.len(),
                need,
            });
        }
        let data: &[u8] = match has_huffman_tables(src) {
            None => {
                return Err(ConvertError::Jpeg(
                    "not a JPEG stream (no SOI marker, or broken segments before the first scan)"
                        .into(),
                ));
            }
            Some(true) => src,
            Some(false) => {
                self.scratch.clear();
                self.scratch.extend_from_slice(&src[..2]);
                self.scratch.extend_from_slice(&DEFAULT_DHT);
                self.scratch.extend_from_slice(&src[2..]);
                &self.scratch
            }
        };
        // Up to the largest frame a camera may have; then it must be the negotiated size.
        let max = (crate::camera::MAX_WIDTH, crate::camera::MAX_HEIGHT);
        decode_jpeg_rgb8(data, width, height, max, dst).map_err(|e| match e {
            JpegError::Decode(e) => ConvertError::Jpeg(e),
            JpegError::Size {
                got_w,
                got_h,
                width,
                height,
            } => ConvertError::JpegSize {
                got_w,
                got_h,
                width,
                height,
            },
            JpegError::Destination { got, need } => ConvertError::Destination { got, need },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_dht_has_the_standard_layout() {
        assert_eq!(&DEFAULT_DHT[..4], &[0xff, 0xc4, 0x01, 0xa2]);
        // each table: 1 + 16 + Σcounts bytes, and Σcounts is the value count
        let mut at = 4;
        let mut sizes = Vec::new();
        while at < DEFAULT_DHT.len() {
            let n: usize = DEFAULT_DHT[at + 1..at + 17]
                .iter()
                .map(|&b| b as usize)
                .sum();
            sizes.push((DEFAULT_DHT[at], n));
            at += 17 + n;
        }
        assert_eq!(at, DEFAULT_DHT.len());
        assert_eq!(
            sizes,
            vec![(0x00, 12), (0x10, 162), (0x01, 12), (0x11, 162)]
        );
    }

    #[test]
    fn marker_scan_finds_tables_or_their_absence() {
        // SOI, APP0 (len 4), DHT
        assert_eq!(
            has_huffman_tables(&[0xff, 0xd8, 0xff, 0xe0, 0, 4, 1, 2, 0xff, 0xc4, 0, 2]),
            Some(true)
        );
        // SOI, fill bytes, SOS
        assert_eq!(
            has_huffman_tables(&[0xff, 0xd8, 0xff, 0xff, 0xda, 0, 2]),
            Some(false)
        );
        assert_eq!(has_huffman_tables(&[0x00, 0xd8, 0xff, 0xda]), None);
        assert_eq!(has_huffman_tables(&[0xff, 0xd8, 0xff, 0xe0, 0, 200]), None);
        assert_eq!(has_huffman_tables(&[0xff, 0xd8, 0xff, 0xe0, 0, 1]), None);
        assert_eq!(has_huffman_tables(&[]), None);
    }
}
