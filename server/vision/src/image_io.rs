//! Reading camera images from files as the 8-bit grey the detector works on.

use std::path::{Path, PathBuf};

use image::{DynamicImage, GrayImage};

#[derive(Debug, thiserror::Error)]
pub enum ImageLoadError {
    #[error("cannot read image {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path}: not an image format digsight reads (expected PNG, JPEG or PGM/PPM){}",
        detail.as_deref().map(|d| format!(": {d}")).unwrap_or_default()
    )]
    UnsupportedFormat {
        path: PathBuf,
        detail: Option<String>,
    },
    #[error("{path}: the image is damaged or truncated")]
    Decode {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
}

/// Loads an image file as grey. The format comes from the file's content, never its name.
pub fn load_gray(path: &Path) -> Result<GrayImage, ImageLoadError> {
    let bytes = std::fs::read(path).map_err(|source| ImageLoadError::Io {
        path: path.to_owned(),
        source,
    })?;
    decode_gray(path, &bytes)
}

/// [`load_gray`] of a file's bytes; `path` names it in errors.
pub fn decode_gray(path: &Path, bytes: &[u8]) -> Result<GrayImage, ImageLoadError> {
    let format = image::guess_format(bytes).map_err(|_| ImageLoadError::UnsupportedFormat {
        path: path.to_owned(),
        detail: None,
    })?;
    if format == image::ImageFormat::Jpeg {
        return decode_jpeg_luma(path, bytes);
    }
    let image =
        image::load_from_memory_with_format(bytes, format).map_err(|source| match source {
            image::ImageError::Unsupported(e) => ImageLoadError::UnsupportedFormat {
                path: path.to_owned(),
                detail: Some(e.to_string()),
            },
            // The file was read whole, so an I/O error here is the decoder running off its end.
            source => ImageLoadError::Decode {
                path: path.to_owned(),
                source,
            },
        })?;
    Ok(to_gray(image))
}

/// A JPEG's own luma plane, as the AprilTag library's reader takes it: no round trip through RGB,
/// whose rounding and clipping would move edges by hundredths of a pixel.
fn decode_jpeg_luma(path: &Path, bytes: &[u8]) -> Result<GrayImage, ImageLoadError> {
    use zune_core::bytestream::ZCursor;
    use zune_core::colorspace::ColorSpace;
    use zune_core::options::DecoderOptions;

    let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::Luma);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    let damaged = |detail: String| ImageLoadError::Decode {
        path: path.to_owned(),
        source: image::ImageError::Decoding(image::error::DecodingError::new(
            image::ImageFormat::Jpeg.into(),
            detail,
        )),
    };
    // zune-jpeg 0.5 can panic on a damaged file (a slice index out of range in its baseline
    // MCU decoding, found by fuzzing): a damaged frame must be an error, not a crash.
    let pixels = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| decoder.decode()))
        .map_err(|_| damaged("the JPEG decoder failed on its data".into()))?
        .map_err(|e| damaged(e.to_string()))?;
    let (w, h) = decoder
        .dimensions()
        .ok_or_else(|| damaged("no image size after decoding".into()))?;
    GrayImage::from_raw(w as u32, h as u32, pixels).ok_or_else(|| {
        damaged(format!(
            "decoder gave the wrong number of pixels for {w}x{h}"
        ))
    })
}

/// Grey as a JPEG's own luma channel defines it (ITU-R BT.601 weights), which is what the
/// AprilTag library's JPEG reader hands its detector; `image`'s own conversion uses BT.709.
pub fn to_gray(image: DynamicImage) -> GrayImage {
    match image {
        DynamicImage::ImageLuma8(g) => g,
        DynamicImage::ImageLumaA8(_)
        | DynamicImage::ImageLuma16(_)
        | DynamicImage::ImageLumaA16(_) => image.into_luma8(),
        other => {
            let rgb = other.into_rgb8();
            let (w, h) = rgb.dimensions();
            let data = rgb
                .pixels()
                .map(|p| {
                    let [r, g, b] = p.0.map(f64::from);
                    (0.299 * r + 0.587 * g + 0.114 * b)
                        .round()
                        .clamp(0.0, 255.0) as u8
                })
                .collect();
            GrayImage::from_raw(w, h, data).expect("one grey byte per pixel")
        }
    }
}
