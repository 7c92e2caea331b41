//! What the V4L2 devices on this machine are and can deliver, for `digsight devices` and for
//! errors that must say what a device offers instead of what was asked.

use std::path::PathBuf;

use serde::Serialize;
use v4l::Device;
use v4l::format::FourCC;
use v4l::framesize::{FrameSize, FrameSizeEnum};
use v4l::video::Capture;

use super::device::io_message;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DeviceInfo {
    pub path: PathBuf,
    pub card: Option<String>,
    pub driver: Option<String>,
    pub bus: Option<String>,
    pub formats: Vec<FormatInfo>,
    /// Why the device could not be (fully) queried.
    pub error: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FormatInfo {
    pub fourcc: String,
    pub description: String,
    pub sizes: Vec<SizeInfo>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SizeInfo {
    Discrete {
        width: u32,
        height: u32,
    },
    /// Any size in the range on the steps (V4L2's stepwise and continuous).
    Stepwise {
        min_width: u32,
        max_width: u32,
        step_width: u32,
        min_height: u32,
        max_height: u32,
        step_height: u32,
    },
}

impl std::fmt::Display for SizeInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SizeInfo::Discrete { width, height } => write!(f, "{width}x{height}"),
            SizeInfo::Stepwise {
                min_width,
                max_width,
                step_width,
                min_height,
                max_height,
                step_height,
            } => write!(
                f,
                "{min_width}x{min_height} to {max_width}x{max_height} in steps of \
                 {step_width}x{step_height}"
            ),
        }
    }
}

impl From<&FrameSize> for SizeInfo {
    fn from(s: &FrameSize) -> Self {
        match &s.size {
            FrameSizeEnum::Discrete(d) => SizeInfo::Discrete {
                width: d.width,
                height: d.height,
            },
            FrameSizeEnum::Stepwise(s) => SizeInfo::Stepwise {
                min_width: s.min_width,
                max_width: s.max_width,
                step_width: s.step_width,
                min_height: s.min_height,
                max_height: s.max_height,
                step_height: s.step_height,
            },
        }
    }
}

/// A list of sizes as a person reads it: "640x480, 1280x720".
pub fn describe_sizes(sizes: &[SizeInfo]) -> String {
    if sizes.is_empty() {
        return "none listed".into();
    }
    sizes
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

pub fn sizes(sizes: &[FrameSize]) -> String {
    describe_sizes(&sizes.iter().map(SizeInfo::from).collect::<Vec<_>>())
}

/// A FourCC as text; one with unprintable bytes (a driver's private code) in hex.
pub fn fourcc_text(f: &FourCC) -> String {
    if f.repr.iter().all(|b| b.is_ascii_graphic() || *b == b' ') {
        String::from_utf8_lossy(&f.repr).trim_end().to_string()
    } else {
        format!("0x{:08x}", u32::from_le_bytes(f.repr))
    }
}

/// A device's formats as lines: "GREY (8-bit Greyscale): 640x480, 1280x960".
pub fn describe_formats(formats: &[FormatInfo]) -> Vec<String> {
    formats
        .iter()
        .map(|f| {
            format!(
                "{} ({}): {}",
                f.fourcc,
                f.description,
                describe_sizes(&f.sizes)
            )
        })
        .collect()
}

/// The V4L2 device nodes (`/dev/video*`) and what each delivers; none is an empty list, not
/// an error.
pub fn list_devices() -> Vec<DeviceInfo> {
    // The v4l crate panics on a device name in /dev that is not UTF-8 and on some driver
    // answers; a listing must survive both.
    let nodes = std::panic::catch_unwind(v4l::context::enum_devices).unwrap_or_default();
    let mut paths: Vec<PathBuf> = nodes.iter().map(|n| n.path().to_path_buf()).collect();
    paths.sort();
    paths
        .into_iter()
        .map(|path| {
            std::panic::catch_unwind(|| query(path.clone())).unwrap_or_else(|_| DeviceInfo {
                path,
                card: None,
                driver: None,
                bus: None,
                formats: Vec::new(),
                error: Some("the V4L2 interface failed while querying it".into()),
            })
        })
        .collect()
}

fn query(path: PathBuf) -> DeviceInfo {
    let mut info = DeviceInfo {
        path,
        card: None,
        driver: None,
        bus: None,
        formats: Vec::new(),
        error: None,
    };
    let dev = match Device::with_path(&info.path) {
        Ok(d) => d,
        Err(e) => {
            info.error = Some(io_message(&e));
            return info;
        }
    };
    match dev.query_caps() {
        Ok(c) => {
            info.card = Some(c.card);
            info.driver = Some(c.driver);
            info.bus = Some(c.bus);
        }
        Err(e) => info.error = Some(format!("not a V4L2 device: {}", io_message(&e))),
    }
    match dev.enum_formats() {
        Ok(formats) => {
            for f in formats {
                let sizes = dev
                    .enum_framesizes(f.fourcc)
                    .map(|s| s.iter().map(SizeInfo::from).collect())
                    .unwrap_or_default();
                info.formats.push(FormatInfo {
                    fourcc: fourcc_text(&f.fourcc),
                    description: f.description,
                    sizes,
                });
            }
        }
        // Metadata nodes (a UVC camera's second /dev/video) have no capture formats.
        Err(e) if info.error.is_none() => {
            info.error = Some(format!("no capture formats: {}", io_message(&e)));
        }
        Err(_) => {}
    }
    info
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn v4l_sizes_and_formats_read_as_text() {
        let sizes = vec![
            SizeInfo::Discrete {
                width: 640,
                height: 480,
            },
            SizeInfo::Discrete {
                width: 1280,
                height: 960,
            },
        ];
        assert_eq!(describe_sizes(&sizes), "640x480, 1280x960");
        assert_eq!(describe_sizes(&[]), "none listed");
        let stepwise = SizeInfo::Stepwise {
            min_width: 16,
            max_width: 1920,
            step_width: 2,
            min_height: 16,
            max_height: 1080,
            step_height: 2,
        };
        assert_eq!(stepwise.to_string(), "16x16 to 1920x1080 in steps of 2x2");
        let formats = vec![FormatInfo {
            fourcc: "GREY".into(),
            description: "8-bit Greyscale".into(),
            sizes,
        }];
        assert_eq!(
            describe_formats(&formats),
            vec!["GREY (8-bit Greyscale): 640x480, 1280x960".to_string()]
        );
        assert_eq!(fourcc_text(&FourCC::new(b"MJPG")), "MJPG");
        assert_eq!(fourcc_text(&FourCC::new(b"Y8  ")), "Y8");
        assert_eq!(fourcc_text(&FourCC::new(&[1, 2, 3, 4])), "0x04030201");
        let json = serde_json::to_value(&formats).unwrap();
        assert_eq!(json[0]["sizes"][0]["kind"], "discrete");
    }

    #[test]
    fn v4l_listing_without_devices_is_empty_not_an_error() {
        let present = std::fs::read_dir("/dev")
            .map(|d| {
                d.flatten()
                    .any(|e| e.file_name().to_string_lossy().starts_with("video"))
            })
            .unwrap_or(false);
        let devices = list_devices();
        if !present {
            assert!(devices.is_empty(), "{devices:?}");
        }
        // With devices, every one is listed with its path, queried or with the reason.
        for d in &devices {
            assert!(d.path.starts_with("/dev"));
            assert!(d.card.is_some() || d.error.is_some());
        }
    }
}
