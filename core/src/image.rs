//! Image decoding shared by the camera drivers (MJPEG from V4L2 cameras) and the field
//! log (JPEG `CompressedImage`s): one JPEG → RGB8 decoder, [`decode_jpeg_rgb8`], with
//! `zune-jpeg`, writing straight into the caller's buffer. Behind the cargo feature
//! `image`, so the crates that never see a picture do not build a JPEG decoder.

use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

/// Why a JPEG did not decode into the image it should be.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum JpegError {
    /// The data does not decode (not a JPEG, broken headers or scan, or headers that
    /// declare an image beyond the limit).
    #[error("JPEG does not decode: {0}")]
    Decode(String),
    /// The headers declare another size than the expected one.
    #[error("JPEG is {got_w}x{got_h}, expected {width}x{height}")]
    Size {
        /// Declared width, px.
        got_w: u32,
        /// Declared height, px.
        got_h: u32,
        /// Expected width, px.
        width: u32,
        /// Expected height, px.
        height: u32,
    },
    /// The destination is smaller than the image.
    #[error("destination holds {got} bytes, {need} needed")]
    Destination {
        /// Bytes available.
        got: usize,
        /// Bytes needed (`width·height·3`).
        need: usize,
    },
}

/// Decodes the JPEG `data`, which must be a `width`×`height` image, to RGB8 in
/// `dst[..width·height·3]` (the rest of `dst` is not touched).
///
/// The input may be hostile: headers that declare more than `max` (width, height) are
/// refused while they are read, and the declared size must be exactly `width`×`height`
/// before the scan is decoded, so nothing is allocated beyond the expected image.
///
/// # Errors
///
/// [`JpegError::Destination`] when `dst` is too small, [`JpegError::Decode`] when the
/// data does not decode, [`JpegError::Size`] when it is another size.
pub fn decode_jpeg_rgb8(
    data: &[u8],
    width: u32,
    height: u32,
    max: (u32, u32),
    dst: &mut [u8],
) -> Result<(), JpegError> {
    let need = width as usize * height as usize * 3;
    let got = dst.len();
    let Some(dst) = dst.get_mut(..need) else {
        return Err(JpegError::Destination { got, need });
    };
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        .set_max_width(max.0 as usize)
        .set_max_height(max.1 as usize);
    let mut dec = JpegDecoder::new_with_options(ZCursor::new(data), options);
    dec.decode_headers()
        .map_err(|e| JpegError::Decode(format!("{e:?}")))?;
    let (gw, gh) = dec.dimensions().unwrap_or((0, 0));
    if (gw as u32, gh as u32) != (width, height) {
        return Err(JpegError::Size {
            got_w: gw as u32,
            got_h: gh as u32,
            width,
            height,
        });
    }
    dec.decode_into(dst)
        .map_err(|e| JpegError::Decode(format!("{e:?}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn garbage_and_short_destinations_are_errors() {
        let mut dst = [0u8; 4 * 2 * 3];
        assert!(matches!(
            decode_jpeg_rgb8(b"not a jpeg", 4, 2, (4, 2), &mut dst),
            Err(JpegError::Decode(_))
        ));
        assert_eq!(
            decode_jpeg_rgb8(b"not a jpeg", 4, 2, (4, 2), &mut dst[..23]),
            Err(JpegError::Destination { got: 23, need: 24 })
        );
        assert!(dst.iter().all(|&b| b == 0));
    }
}
