//! `digsight devices`: the V4L2 cameras on this machine and what each can deliver, so that a
//! site camera's `device` table asks for a format and size its device offers.

use std::io::Write;

use anyhow::Context;

use crate::cli::DevicesArgs;
use crate::v4l_source::describe::{DeviceInfo, describe_formats, list_devices};

pub fn run(args: &DevicesArgs) -> anyhow::Result<()> {
    let devices = list_devices();
    let mut out = std::io::stdout().lock();
    if args.json {
        serde_json::to_writer_pretty(&mut out, &devices).context("writing the device list")?;
        writeln!(out)?;
        return Ok(());
    }
    write!(out, "{}", report(&devices))?;
    Ok(())
}

/// The listing as text, one block per device.
pub fn report(devices: &[DeviceInfo]) -> String {
    if devices.is_empty() {
        return "no V4L2 devices (/dev/video*)\n".into();
    }
    let mut text = String::new();
    for d in devices {
        let mut head = d.path.display().to_string();
        if let Some(card) = &d.card {
            head.push_str(&format!(": {card}"));
        }
        let details: Vec<&str> = [&d.driver, &d.bus]
            .into_iter()
            .flatten()
            .map(String::as_str)
            .collect();
        if !details.is_empty() {
            head.push_str(&format!(" ({})", details.join(", ")));
        }
        text.push_str(&head);
        text.push('\n');
        if let Some(e) = &d.error {
            text.push_str(&format!("  {e}\n"));
        }
        for line in describe_formats(&d.formats) {
            text.push_str(&format!("  {line}\n"));
        }
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::v4l_source::describe::{FormatInfo, SizeInfo};

    #[test]
    fn v4l_devices_report_reads_as_a_list() {
        assert_eq!(report(&[]), "no V4L2 devices (/dev/video*)\n");
        let devices = vec![
            DeviceInfo {
                path: "/dev/video0".into(),
                card: Some("Mono Camera".into()),
                driver: Some("uvcvideo".into()),
                bus: Some("usb-0000:00:14.0-1".into()),
                formats: vec![FormatInfo {
                    fourcc: "GREY".into(),
                    description: "8-bit Greyscale".into(),
                    sizes: vec![SizeInfo::Discrete {
                        width: 1280,
                        height: 960,
                    }],
                }],
                error: None,
            },
            DeviceInfo {
                path: "/dev/video1".into(),
                card: Some("Mono Camera".into()),
                driver: Some("uvcvideo".into()),
                bus: None,
                formats: Vec::new(),
                error: Some("no capture formats: Invalid argument".into()),
            },
        ];
        assert_eq!(
            report(&devices),
            "/dev/video0: Mono Camera (uvcvideo, usb-0000:00:14.0-1)\n  \
             GREY (8-bit Greyscale): 1280x960\n\
             /dev/video1: Mono Camera (uvcvideo)\n  no capture formats: Invalid argument\n"
        );
    }
}
