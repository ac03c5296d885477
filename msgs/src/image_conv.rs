//! Conversions between `sensor_msgs/Image` / `CompressedImage` and `image` buffers.
//!
//! Raw images honour `step` (row padding) and `is_bigendian`; supported encodings are
//! rgb8, bgr8, rgba8, bgra8, mono8 (also `8UC1`) and mono16 (also `16UC1`). Compressed images
//! are jpeg or png; the `format` field may be `jpeg`, `png`, or image_transport's
//! `rgb8; jpeg compressed bgr8`; an empty format is guessed from the magic bytes.

use std::io::Cursor;

use image::{DynamicImage, ImageBuffer, ImageFormat, RgbImage};

use crate::{CompressedImage, Header, Image};

/// Largest width or height we accept, for raw and compressed images alike.
pub const MAX_DIMENSION: u32 = 16_384;
/// Upper bound on the memory one compressed-image decode may allocate.
pub const MAX_DECODE_ALLOC: u64 = 512 << 20;

/// Why an image message could not be converted.
#[derive(Debug, thiserror::Error)]
pub enum ImageConvError {
    /// `encoding` is not one we convert.
    #[error("unsupported image encoding {0:?} (supported: rgb8, bgr8, rgba8, bgra8, mono8, mono16)")]
    UnsupportedEncoding(String),
    /// Width or height is zero or beyond [`MAX_DIMENSION`].
    #[error("image size {width}x{height} is out of range (1..={MAX_DIMENSION} per side)")]
    BadSize {
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
    },
    /// `step` is shorter than one row of pixels.
    #[error("step {step} is less than width {width} x {bytes_per_pixel} bytes per pixel")]
    StepTooSmall {
        /// Declared step.
        step: u32,
        /// Declared width.
        width: u32,
        /// Bytes per pixel of the encoding.
        bytes_per_pixel: usize,
    },
    /// `data` holds fewer than `step * height` bytes.
    #[error("image data has {len} bytes, step {step} x height {height} needs {needed}")]
    DataTooShort {
        /// Bytes present.
        len: usize,
        /// Declared step.
        step: u32,
        /// Declared height.
        height: u32,
        /// Bytes needed.
        needed: u64,
    },
    /// The compressed `format` names a codec we do not decode.
    #[error("unsupported compressed image format {0:?} (expected jpeg or png)")]
    UnsupportedFormat(String),
    /// The `format` field and the data's magic bytes disagree.
    #[error("compressed image format {format:?} does not match its data, which looks like {detected}")]
    FormatMismatch {
        /// The format field.
        format: String,
        /// What the magic bytes say.
        detected: &'static str,
    },
    /// The compressed data could not be decoded or encoded.
    #[error("{codec} codec: {source}")]
    Codec {
        /// jpeg or png.
        codec: &'static str,
        /// The codec's error.
        #[source]
        source: image::ImageError,
    },
}

type Result<T> = std::result::Result<T, ImageConvError>;

/// A raw pixel layout we understand.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelLayout {
    /// rgb8
    Rgb8,
    /// bgr8
    Bgr8,
    /// rgba8
    Rgba8,
    /// bgra8
    Bgra8,
    /// mono8 / 8UC1
    Mono8,
    /// mono16 / 16UC1
    Mono16,
}

impl PixelLayout {
    /// Parses a `sensor_msgs/Image` encoding string.
    pub fn from_encoding(encoding: &str) -> Result<Self> {
        Ok(match encoding.trim() {
            "rgb8" => PixelLayout::Rgb8,
            "bgr8" => PixelLayout::Bgr8,
            "rgba8" => PixelLayout::Rgba8,
            "bgra8" => PixelLayout::Bgra8,
            "mono8" | "8UC1" => PixelLayout::Mono8,
            "mono16" | "16UC1" => PixelLayout::Mono16,
            other => return Err(ImageConvError::UnsupportedEncoding(other.to_string())),
        })
    }

    /// Bytes per pixel.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelLayout::Rgb8 | PixelLayout::Bgr8 => 3,
            PixelLayout::Rgba8 | PixelLayout::Bgra8 => 4,
            PixelLayout::Mono8 => 1,
            PixelLayout::Mono16 => 2,
        }
    }
}

/// Checks size, step and data length; returns the layout and the number of bytes of one row.
fn validate(msg: &Image) -> Result<(PixelLayout, usize)> {
    let layout = PixelLayout::from_encoding(&msg.encoding)?;
    let (width, height) = (msg.width, msg.height);
    if width == 0 || height == 0 || width > MAX_DIMENSION || height > MAX_DIMENSION {
        return Err(ImageConvError::BadSize { width, height });
    }
    let bpp = layout.bytes_per_pixel();
    let row = width as usize * bpp;
    if (msg.step as usize) < row {
        return Err(ImageConvError::StepTooSmall { step: msg.step, width, bytes_per_pixel: bpp });
    }
    let needed = msg.step as u64 * height as u64;
    if (msg.data.len() as u64) < needed {
        return Err(ImageConvError::DataTooShort { len: msg.data.len(), step: msg.step, height, needed });
    }
    Ok((layout, row))
}

/// Rows of the image without padding (validated first).
fn rows(msg: &Image, row: usize) -> impl Iterator<Item = &[u8]> {
    msg.data.chunks(msg.step as usize).take(msg.height as usize).map(move |r| &r[..row])
}

/// Converts a raw image to a `DynamicImage` in its own channel layout (bgr becomes rgb).
pub fn image_to_dynamic(msg: &Image) -> Result<DynamicImage> {
    let (layout, row) = validate(msg)?;
    let (w, h) = (msg.width, msg.height);
    let mut packed = Vec::with_capacity(row * h as usize);
    for r in rows(msg, row) {
        packed.extend_from_slice(r);
    }
    let bad = || ImageConvError::BadSize { width: w, height: h };
    Ok(match layout {
        PixelLayout::Rgb8 => DynamicImage::ImageRgb8(ImageBuffer::from_raw(w, h, packed).ok_or_else(bad)?),
        PixelLayout::Bgr8 => {
            packed.chunks_exact_mut(3).for_each(|p| p.swap(0, 2));
            DynamicImage::ImageRgb8(ImageBuffer::from_raw(w, h, packed).ok_or_else(bad)?)
        }
        PixelLayout::Rgba8 => DynamicImage::ImageRgba8(ImageBuffer::from_raw(w, h, packed).ok_or_else(bad)?),
        PixelLayout::Bgra8 => {
            packed.chunks_exact_mut(4).for_each(|p| p.swap(0, 2));
            DynamicImage::ImageRgba8(ImageBuffer::from_raw(w, h, packed).ok_or_else(bad)?)
        }
        PixelLayout::Mono8 => DynamicImage::ImageLuma8(ImageBuffer::from_raw(w, h, packed).ok_or_else(bad)?),
        PixelLayout::Mono16 => {
            let big = msg.is_bigendian != 0;
            let px: Vec<u16> = packed
                .chunks_exact(2)
                .map(|b| if big { u16::from_be_bytes([b[0], b[1]]) } else { u16::from_le_bytes([b[0], b[1]]) })
                .collect();
            DynamicImage::ImageLuma16(ImageBuffer::from_raw(w, h, px).ok_or_else(bad)?)
        }
    })
}

/// Converts a raw image of any supported encoding to rgb8 (mono is replicated, alpha dropped,
/// 16-bit scaled to 8).
pub fn image_to_rgb8(msg: &Image) -> Result<RgbImage> {
    let (layout, row) = validate(msg)?;
    if layout == PixelLayout::Rgb8 {
        // fast path: one copy per row, no intermediate
        let mut packed = Vec::with_capacity(row * msg.height as usize);
        for r in rows(msg, row) {
            packed.extend_from_slice(r);
        }
        return RgbImage::from_raw(msg.width, msg.height, packed)
            .ok_or(ImageConvError::BadSize { width: msg.width, height: msg.height });
    }
    Ok(image_to_dynamic(msg)?.into_rgb8())
}

/// Wraps an rgb8 buffer as a `sensor_msgs/Image` (step = 3·width, no padding).
pub fn rgb8_to_image(img: &RgbImage, header: Header) -> Image {
    Image {
        header,
        height: img.height(),
        width: img.width(),
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: img.width() * 3,
        data: img.as_raw().clone(),
    }
}

/// Wraps a mono8 buffer (`width`·`height` bytes, row-major) as a `sensor_msgs/Image`
/// (step = width, no padding).
pub fn mono8_to_image(width: u32, height: u32, data: Vec<u8>, header: Header) -> Image {
    Image { header, height, width, encoding: "mono8".into(), is_bigendian: 0, step: width, data }
}

/// Converts a `DynamicImage` to a raw image message in the given encoding (any of
/// [`PixelLayout`]); 16-bit mono is written little-endian.
pub fn dynamic_to_image(img: &DynamicImage, encoding: &str, header: Header) -> Result<Image> {
    let layout = PixelLayout::from_encoding(encoding)?;
    let (w, h) = (img.width(), img.height());
    let data = match layout {
        PixelLayout::Rgb8 => img.to_rgb8().into_raw(),
        PixelLayout::Bgr8 => {
            let mut d = img.to_rgb8().into_raw();
            d.chunks_exact_mut(3).for_each(|p| p.swap(0, 2));
            d
        }
        PixelLayout::Rgba8 => img.to_rgba8().into_raw(),
        PixelLayout::Bgra8 => {
            let mut d = img.to_rgba8().into_raw();
            d.chunks_exact_mut(4).for_each(|p| p.swap(0, 2));
            d
        }
        PixelLayout::Mono8 => img.to_luma8().into_raw(),
        PixelLayout::Mono16 => img.to_luma16().into_raw().iter().flat_map(|v| v.to_le_bytes()).collect(),
    };
    Ok(Image {
        header,
        height: h,
        width: w,
        encoding: encoding.trim().to_string(),
        is_bigendian: 0,
        step: w * layout.bytes_per_pixel() as u32,
        data,
    })
}

/// Codec of a compressed image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    /// JPEG with a quality of 1..=100.
    Jpeg {
        /// JPEG quality.
        quality: u8,
    },
    /// Lossless PNG.
    Png,
}

fn sniff(data: &[u8]) -> Option<ImageFormat> {
    if data.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some(ImageFormat::Jpeg)
    } else if data.starts_with(&[0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A]) {
        Some(ImageFormat::Png)
    } else {
        None
    }
}

fn format_name(f: ImageFormat) -> &'static str {
    match f {
        ImageFormat::Jpeg => "jpeg",
        ImageFormat::Png => "png",
        _ => "something else",
    }
}

/// The codec named by a CompressedImage `format` string, or `None` when it is empty.
///
/// Accepts `jpeg`, `jpg`, `png` and image_transport's `ENC; jpeg compressed ENC` /
/// `ENC; png compressed ENC`.
pub fn parse_format(format: &str) -> Result<Option<ImageFormat>> {
    let f = format.trim().to_ascii_lowercase();
    if f.is_empty() {
        return Ok(None);
    }
    // image_transport: "<orig encoding>; <codec> compressed <encoding>"
    let codec_part = match f.split_once(';') {
        Some((_, rest)) => rest.trim().to_string(),
        None => f.clone(),
    };
    let codec = codec_part.split_whitespace().next().unwrap_or_default();
    match codec {
        "jpeg" | "jpg" => Ok(Some(ImageFormat::Jpeg)),
        "png" => Ok(Some(ImageFormat::Png)),
        _ => Err(ImageConvError::UnsupportedFormat(format.to_string())),
    }
}

/// Decodes a compressed image to a `DynamicImage` (colors as stored: OpenCV's BGR input is
/// already RGB in the file).
pub fn decode_compressed(msg: &CompressedImage) -> Result<DynamicImage> {
    let declared = parse_format(&msg.format)?;
    let detected = sniff(&msg.data);
    let format = match (declared, detected) {
        (Some(d), Some(s)) if d != s => {
            return Err(ImageConvError::FormatMismatch { format: msg.format.clone(), detected: format_name(s) });
        }
        (Some(d), _) => d,
        (None, Some(s)) => s,
        (None, None) => return Err(ImageConvError::UnsupportedFormat(msg.format.clone())),
    };
    let codec = format_name(format);
    let mut reader = image::ImageReader::with_format(Cursor::new(&msg.data[..]), format);
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_DIMENSION);
    limits.max_image_height = Some(MAX_DIMENSION);
    // No decode may allocate far beyond what its input could plausibly hold.
    let plausible = (msg.data.len() as u64).saturating_mul(1024).max(64 << 20);
    limits.max_alloc = Some(plausible.min(MAX_DECODE_ALLOC));
    reader.limits(limits);
    reader.decode().map_err(|source| ImageConvError::Codec { codec, source })
}

/// Decodes a compressed image to rgb8.
pub fn compressed_to_rgb8(msg: &CompressedImage) -> Result<RgbImage> {
    Ok(decode_compressed(msg)?.into_rgb8())
}

/// Encodes an rgb8 buffer as a CompressedImage (format `rgb8; jpeg compressed rgb8` or
/// `rgb8; png compressed rgb8`, as image_transport writes).
pub fn rgb8_to_compressed(img: &RgbImage, codec: Codec, header: Header) -> Result<CompressedImage> {
    let mut data = Vec::new();
    let format = match codec {
        Codec::Jpeg { quality } => {
            let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut data, quality.clamp(1, 100));
            img.write_with_encoder(enc).map_err(|source| ImageConvError::Codec { codec: "jpeg", source })?;
            "rgb8; jpeg compressed rgb8"
        }
        Codec::Png => {
            let enc = image::codecs::png::PngEncoder::new(&mut data);
            img.write_with_encoder(enc).map_err(|source| ImageConvError::Codec { codec: "png", source })?;
            "rgb8; png compressed rgb8"
        }
    };
    Ok(CompressedImage { header, format: format.into(), data })
}

/// Why an image message (raw or compressed, as a CDR payload) could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum ImageMessageError {
    /// The payload is not valid CDR for its type.
    #[error(transparent)]
    Cdr(#[from] crate::CdrError),
    /// The message decoded but its pixels did not.
    #[error(transparent)]
    Conv(#[from] ImageConvError),
    /// The type is neither sensor_msgs/Image nor sensor_msgs/CompressedImage.
    #[error("{0} is not an image type")]
    NotAnImage(String),
}

/// True for `sensor_msgs/Image` and `sensor_msgs/CompressedImage` (any spelling).
pub fn is_image_type(type_name: &str) -> bool {
    let t = crate::normalize_type_name(type_name);
    t == <Image as crate::RosMessage>::ROS_NAME || t == <CompressedImage as crate::RosMessage>::ROS_NAME
}

/// Decodes a CDR payload of a raw or compressed image message to its header and rgb8 pixels.
pub fn decode_image_message(
    type_name: &str,
    payload: &[u8],
) -> std::result::Result<(Header, RgbImage), ImageMessageError> {
    let t = crate::normalize_type_name(type_name);
    if t == <Image as crate::RosMessage>::ROS_NAME {
        let msg: Image = crate::decode(payload)?;
        let rgb = image_to_rgb8(&msg)?;
        Ok((msg.header, rgb))
    } else if t == <CompressedImage as crate::RosMessage>::ROS_NAME {
        let msg: CompressedImage = crate::decode(payload)?;
        let rgb = compressed_to_rgb8(&msg)?;
        Ok((msg.header, rgb))
    } else {
        Err(ImageMessageError::NotAnImage(type_name.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    fn raw(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>) -> Image {
        Image { header: Header::default(), height: h, width: w, encoding: encoding.into(), is_bigendian: 0, step, data }
    }

    #[test]
    fn bgr8_with_padding() {
        // 2x2 bgr8 with 2 bytes of padding per row
        let data = vec![1, 2, 3, 4, 5, 6, 99, 99, 7, 8, 9, 10, 11, 12, 99, 99];
        let img = image_to_rgb8(&raw("bgr8", 2, 2, 8, data)).unwrap();
        assert_eq!(img.as_raw(), &vec![3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]);
    }

    #[test]
    fn mono16_endianness() {
        let mut m = raw("mono16", 1, 1, 2, vec![0x12, 0x34]);
        let DynamicImage::ImageLuma16(le) = image_to_dynamic(&m).unwrap() else { panic!() };
        assert_eq!(le.as_raw()[0], 0x3412);
        m.is_bigendian = 1;
        let DynamicImage::ImageLuma16(be) = image_to_dynamic(&m).unwrap() else { panic!() };
        assert_eq!(be.as_raw()[0], 0x1234);
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert!(matches!(image_to_rgb8(&raw("rgb8", 4, 2, 11, vec![0; 24])), Err(ImageConvError::StepTooSmall { .. })));
        assert!(matches!(image_to_rgb8(&raw("rgb8", 4, 2, 12, vec![0; 23])), Err(ImageConvError::DataTooShort { .. })));
        assert!(matches!(
            image_to_rgb8(&raw("yuv422", 4, 2, 8, vec![0; 16])),
            Err(ImageConvError::UnsupportedEncoding(_))
        ));
        assert!(matches!(
            image_to_rgb8(&raw("rgb8", u32::MAX, u32::MAX, u32::MAX, vec![0; 16])),
            Err(ImageConvError::BadSize { .. })
        ));
        assert!(matches!(image_to_rgb8(&raw("rgb8", 0, 2, 0, vec![])), Err(ImageConvError::BadSize { .. })));
    }

    #[test]
    fn round_trip_all_encodings() {
        let src = RgbImage::from_fn(5, 3, |x, y| Rgb([x as u8 * 40, y as u8 * 80, 200]));
        for enc in ["rgb8", "bgr8", "rgba8", "bgra8"] {
            let msg = dynamic_to_image(&DynamicImage::ImageRgb8(src.clone()), enc, Header::default()).unwrap();
            assert_eq!(image_to_rgb8(&msg).unwrap(), src, "{enc}");
        }
        let gray = DynamicImage::ImageRgb8(src.clone()).to_luma8();
        for enc in ["mono8", "mono16"] {
            let msg = dynamic_to_image(&DynamicImage::ImageLuma8(gray.clone()), enc, Header::default()).unwrap();
            assert_eq!(image_to_dynamic(&msg).unwrap().to_luma8(), gray, "{enc}");
        }
    }

    #[test]
    fn compressed_formats() {
        let src = RgbImage::from_fn(16, 8, |x, y| Rgb([x as u8 * 16, y as u8 * 32, 128]));
        let png = rgb8_to_compressed(&src, Codec::Png, Header::default()).unwrap();
        assert_eq!(compressed_to_rgb8(&png).unwrap(), src);
        let mut jpeg = rgb8_to_compressed(&src, Codec::Jpeg { quality: 95 }, Header::default()).unwrap();
        let back = compressed_to_rgb8(&jpeg).unwrap();
        let err: i32 =
            back.as_raw().iter().zip(src.as_raw()).map(|(a, b)| (*a as i32 - *b as i32).abs()).max().unwrap();
        assert!(err < 24, "jpeg error {err}");
        for f in ["", "jpeg", "bgr8; jpeg compressed bgr8", "JPG"] {
            jpeg.format = f.into();
            assert!(compressed_to_rgb8(&jpeg).is_ok(), "{f}");
        }
        jpeg.format = "png".into();
        assert!(matches!(compressed_to_rgb8(&jpeg), Err(ImageConvError::FormatMismatch { .. })));
        jpeg.format = "h264".into();
        assert!(matches!(compressed_to_rgb8(&jpeg), Err(ImageConvError::UnsupportedFormat(_))));
        // corrupt JPEG: header intact, body garbage
        jpeg.format = "jpeg".into();
        let n = jpeg.data.len();
        jpeg.data.truncate(n / 3);
        jpeg.data.extend(std::iter::repeat_n(0x55, 50));
        assert!(compressed_to_rgb8(&jpeg).is_err());
    }
}
