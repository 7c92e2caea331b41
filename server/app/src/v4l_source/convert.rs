//! A driver's buffer → the luma image the detector works on. A buffer that does not hold the
//! negotiated image is an error: drivers do hand out short or corrupt buffers (a USB hiccup),
//! and a frame must then be skipped, not crash the capture thread.

use std::fmt;

use image::GrayImage;

use super::config::PixelFormat;

/// What the driver agreed to deliver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    pub format: PixelFormat,
    pub width: u32,
    pub height: u32,
    /// Bytes from one row to the next (`bytesperline`; 0: packed). Unused for MJPG.
    pub stride: u32,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ConvertError {
    /// Fewer bytes than the layout needs.
    Short {
        needed: usize,
        got: usize,
    },
    /// A row stride narrower than a row.
    Stride {
        stride: u32,
        row: usize,
    },
    Jpeg(String),
    /// A JPEG of another size than negotiated.
    JpegSize {
        width: u32,
        height: u32,
    },
}

impl fmt::Display for ConvertError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConvertError::Short { needed, got } => {
                write!(f, "short buffer: {got} bytes, the image needs {needed}")
            }
            ConvertError::Stride { stride, row } => {
                write!(f, "bytesperline {stride} is less than a row ({row} bytes)")
            }
            ConvertError::Jpeg(e) => write!(f, "MJPG frame does not decode: {e}"),
            ConvertError::JpegSize { width, height } => {
                write!(f, "MJPG frame is {width}x{height}, not the negotiated size")
            }
        }
    }
}

impl std::error::Error for ConvertError {}

/// The luma of one buffer (`data`: the bytes the driver filled).
pub fn to_luma(layout: &Layout, data: &[u8]) -> Result<GrayImage, ConvertError> {
    let (w, h) = (layout.width as usize, layout.height as usize);
    match layout.format {
        PixelFormat::Grey => {
            let rows = rows(layout, data, w)?;
            let mut out = Vec::with_capacity(w * h);
            for row in rows {
                out.extend_from_slice(&row[..w]);
            }
            Ok(image_of(layout, out))
        }
        PixelFormat::Yuyv => {
            // Y0 U Y1 V: the luma is every even byte.
            let rows = rows(layout, data, 2 * w)?;
            let mut out = Vec::with_capacity(w * h);
            for row in rows {
                out.extend(row[..2 * w].iter().step_by(2));
            }
            Ok(image_of(layout, out))
        }
        PixelFormat::Mjpg => {
            // The JPEG's own luma plane, as frame files are read (no RGB round trip), and
            // through the decode that turns a decoder panic on damaged data — which a USB
            // camera short of bandwidth sends — into an error, not a dead camera thread.
            if !data.starts_with(&[0xFF, 0xD8]) {
                return Err(ConvertError::Jpeg("not a JPEG (no SOI marker)".into()));
            }
            let decoded =
                digsight_vision::image_io::decode_gray(std::path::Path::new("MJPG frame"), data)
                    .map_err(|e| ConvertError::Jpeg(e.to_string()))?;
            if decoded.width() != layout.width || decoded.height() != layout.height {
                return Err(ConvertError::JpegSize {
                    width: decoded.width(),
                    height: decoded.height(),
                });
            }
            Ok(decoded)
        }
    }
}

/// The image's rows in `data`, each at least `row` bytes long.
fn rows<'a>(
    layout: &Layout,
    data: &'a [u8],
    row: usize,
) -> Result<impl Iterator<Item = &'a [u8]>, ConvertError> {
    let stride = if layout.stride == 0 {
        row
    } else {
        layout.stride as usize
    };
    if stride < row {
        return Err(ConvertError::Stride {
            stride: layout.stride,
            row,
        });
    }
    let h = layout.height as usize;
    // The last row need not carry its padding.
    let needed = if h == 0 { 0 } else { stride * (h - 1) + row };
    if data.len() < needed {
        return Err(ConvertError::Short {
            needed,
            got: data.len(),
        });
    }
    Ok((0..h).map(move |r| &data[r * stride..r * stride + row]))
}

fn image_of(layout: &Layout, pixels: Vec<u8>) -> GrayImage {
    // The length is width × height by construction.
    GrayImage::from_raw(layout.width, layout.height, pixels)
        .unwrap_or_else(|| GrayImage::new(layout.width, layout.height))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout(format: PixelFormat, width: u32, height: u32, stride: u32) -> Layout {
        Layout {
            format,
            width,
            height,
            stride,
        }
    }

    #[test]
    fn v4l_grey_respects_the_row_stride() {
        // 3×2 with 2 bytes of padding per row (0xEE), the last row unpadded.
        let data = [1, 2, 3, 0xEE, 0xEE, 4, 5, 6];
        let img = to_luma(&layout(PixelFormat::Grey, 3, 2, 5), &data).unwrap();
        assert_eq!(img.as_raw(), &vec![1, 2, 3, 4, 5, 6]);
        let packed = to_luma(&layout(PixelFormat::Grey, 3, 2, 0), &[1, 2, 3, 4, 5, 6]).unwrap();
        assert_eq!(packed.as_raw(), &vec![1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn v4l_yuyv_keeps_the_luma() {
        // 2×2: Y0 U Y1 V per pixel pair, rows padded to 6 bytes.
        let data = [10, 128, 20, 128, 0, 0, 30, 90, 40, 160, 0, 0];
        let img = to_luma(&layout(PixelFormat::Yuyv, 2, 2, 6), &data).unwrap();
        assert_eq!(img.as_raw(), &vec![10, 20, 30, 40]);
    }

    #[test]
    fn v4l_a_wrong_buffer_is_an_error_not_a_panic() {
        let short = to_luma(&layout(PixelFormat::Grey, 4, 4, 0), &[0; 15]).unwrap_err();
        assert_eq!(
            short,
            ConvertError::Short {
                needed: 16,
                got: 15
            }
        );
        let short_yuyv = to_luma(&layout(PixelFormat::Yuyv, 4, 2, 0), &[0; 15]).unwrap_err();
        assert!(matches!(short_yuyv, ConvertError::Short { needed: 16, .. }));
        let narrow = to_luma(&layout(PixelFormat::Grey, 4, 2, 3), &[0; 64]).unwrap_err();
        assert!(matches!(narrow, ConvertError::Stride { .. }), "{narrow}");
        let garbage = to_luma(&layout(PixelFormat::Mjpg, 4, 4, 0), &[0xFF, 0xD8, 1, 2]);
        assert!(matches!(garbage, Err(ConvertError::Jpeg(_))));
        let empty = to_luma(&layout(PixelFormat::Mjpg, 4, 4, 0), &[]);
        assert!(empty.is_err());
    }

    #[test]
    fn v4l_a_damaged_mjpg_frame_is_an_error_not_a_panic() {
        // The frame that makes zune-jpeg 0.5 panic (found by fuzzing the frame decoder).
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../fuzz/corpus/image/regression-zune-jpeg-mcu-panic.jpg"
        );
        let damaged = std::fs::read(path).unwrap();
        let got = to_luma(&layout(PixelFormat::Mjpg, 64, 48, 0), &damaged);
        assert!(matches!(got, Err(ConvertError::Jpeg(_))), "{got:?}");
    }

    #[test]
    fn v4l_mjpg_decodes_to_luma() {
        // A horizontal ramp, encoded as a colour JPEG as a UVC camera would send it.
        let (w, h) = (64u32, 48u32);
        let rgb = image::RgbImage::from_fn(w, h, |x, _| {
            let v = (x * 4) as u8;
            image::Rgb([v, v, v])
        });
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
            .encode_image(&rgb)
            .unwrap();
        let img = to_luma(&layout(PixelFormat::Mjpg, w, h, 0), &jpeg).unwrap();
        assert_eq!(img.dimensions(), (w, h));
        for x in [0, 16, 32, 63] {
            let got = img.get_pixel(x, 24)[0] as i32;
            assert!((got - (x * 4) as i32).abs() <= 6, "x {x}: {got}");
        }
        let wrong_size = to_luma(&layout(PixelFormat::Mjpg, 32, 48, 0), &jpeg).unwrap_err();
        assert_eq!(
            wrong_size,
            ConvertError::JpegSize {
                width: 64,
                height: 48
            }
        );
    }

    /// Figures for the README: what converting one 1280×960 frame costs on this machine.
    /// `cargo test --release -p digsight v4l_conversion_cost -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn v4l_conversion_cost() {
        let (w, h) = (1280u32, 960u32);
        let grey: Vec<u8> = (0..w * h).map(|i| (i % 251) as u8).collect();
        let yuyv: Vec<u8> = (0..2 * w * h).map(|i| (i % 253) as u8).collect();
        let rgb = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x ^ y) as u8; 3]));
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 85)
            .encode_image(&rgb)
            .unwrap();
        for (format, data) in [
            (PixelFormat::Grey, &grey),
            (PixelFormat::Yuyv, &yuyv),
            (PixelFormat::Mjpg, &jpeg),
        ] {
            let l = layout(format, w, h, 0);
            let n = 20;
            let started = std::time::Instant::now();
            for _ in 0..n {
                to_luma(&l, data).unwrap();
            }
            let ms = started.elapsed().as_secs_f64() * 1e3 / f64::from(n);
            println!(
                "{}: {ms:.2} ms per {w}x{h} frame ({} bytes)",
                format.name(),
                data.len()
            );
        }
    }
}
