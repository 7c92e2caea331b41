//! A camera's `device` table in the site file: which V4L2 node delivers its frames and how to
//! set it up. The resolution is not here: it is the camera's (its intrinsics'), because frames
//! of any other size would not match the calibration.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceConfig {
    /// `/dev/video0`, or better a `/dev/v4l/by-id/...` link, which survives re-plugging.
    pub path: PathBuf,
    #[serde(default)]
    pub format: PixelFormat,
    /// Frames per second to ask the driver for; absent: the driver's default.
    #[serde(default)]
    pub fps: Option<f64>,
    #[serde(default)]
    pub exposure: Option<ExposureConfig>,
}

/// The pixel formats digsight turns into luma.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
pub enum PixelFormat {
    /// 8-bit grey: measurement cameras.
    #[default]
    #[serde(rename = "GREY")]
    Grey,
    /// 4:2:2 luma/chroma interleaved: what most UVC webcams deliver uncompressed.
    #[serde(rename = "YUYV")]
    Yuyv,
    /// Motion JPEG: UVC cameras at high resolutions and rates.
    #[serde(rename = "MJPG")]
    Mjpg,
}

impl PixelFormat {
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            PixelFormat::Grey => *b"GREY",
            PixelFormat::Yuyv => *b"YUYV",
            PixelFormat::Mjpg => *b"MJPG",
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            PixelFormat::Grey => "GREY",
            PixelFormat::Yuyv => "YUYV",
            PixelFormat::Mjpg => "MJPG",
        }
    }
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExposureConfig {
    /// Automatic exposure on or off; absent with `absolute` given: off (an absolute exposure
    /// only takes effect in manual mode).
    #[serde(default)]
    pub auto: Option<bool>,
    /// Exposure time in the device's unit (UVC: 100 µs).
    #[serde(default)]
    pub absolute: Option<i64>,
    /// Analogue gain in the device's unit.
    #[serde(default)]
    pub gain: Option<i64>,
}

impl DeviceConfig {
    /// What is wrong with the table, as (field under `device`, message).
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if self.path.as_os_str().is_empty() {
            return Err((
                "path",
                "expected a device path such as \"/dev/video0\"".into(),
            ));
        }
        if let Some(fps) = self.fps
            && !(fps.is_finite() && fps > 0.0 && fps <= 1000.0)
        {
            return Err(("fps", format!("{fps}: expected a rate in (0, 1000] Hz")));
        }
        if let Some(e) = &self.exposure {
            if e.auto == Some(true) && e.absolute.is_some() {
                return Err((
                    "exposure.absolute",
                    "an absolute exposure goes with auto = false (or no auto)".into(),
                ));
            }
            if let Some(a) = e.absolute
                && a <= 0
            {
                return Err((
                    "exposure.absolute",
                    format!("{a}: expected a positive exposure in the device's unit"),
                ));
            }
            if let Some(g) = e.gain
                && g < 0
            {
                return Err(("exposure.gain", format!("{g}: expected a gain ≥ 0")));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<DeviceConfig, toml::de::Error> {
        toml::from_str(text)
    }

    #[test]
    fn v4l_device_table_defaults_and_formats() {
        let d = parse("path = \"/dev/video0\"").unwrap();
        assert_eq!(d.format, PixelFormat::Grey);
        assert!(d.fps.is_none() && d.exposure.is_none());
        assert!(d.validate().is_ok());
        let d = parse(
            "path = \"/dev/v4l/by-id/usb-cam\"\nformat = \"MJPG\"\nfps = 30\n\
             exposure = { auto = false, absolute = 100, gain = 4 }",
        )
        .unwrap();
        assert_eq!(d.format, PixelFormat::Mjpg);
        assert_eq!(d.fps, Some(30.0));
        assert_eq!(d.exposure.as_ref().and_then(|e| e.absolute), Some(100));
        assert!(d.validate().is_ok());
    }

    #[test]
    fn v4l_device_table_rejects_what_it_cannot_use() {
        let unknown_format = parse("path = \"/dev/video0\"\nformat = \"RGB3\"").unwrap_err();
        assert!(
            unknown_format.to_string().contains("GREY"),
            "{unknown_format}"
        );
        let unknown_field = parse("path = \"/dev/video0\"\nwidth = 640").unwrap_err();
        assert!(
            unknown_field.to_string().contains("width"),
            "{unknown_field}"
        );
        let zero_fps = parse("path = \"/dev/video0\"\nfps = 0").unwrap();
        assert_eq!(zero_fps.validate().unwrap_err().0, "fps");
        let both =
            parse("path = \"/dev/video0\"\nexposure = { auto = true, absolute = 10 }").unwrap();
        assert_eq!(both.validate().unwrap_err().0, "exposure.absolute");
        let empty = parse("path = \"\"").unwrap();
        assert_eq!(empty.validate().unwrap_err().0, "path");
    }
}
