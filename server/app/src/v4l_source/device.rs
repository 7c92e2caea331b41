//! One camera's V4L2 device on its own thread: open, negotiate the format the intrinsics were
//! calibrated for, set the rate and exposure, stream memory-mapped buffers, stamp each frame
//! with its capture time, and when anything fails say why and reopen with a growing back-off.
//! A camera that fails never stops the server or the other cameras.

use std::io;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use image::GrayImage;
use v4l::Device;
use v4l::buffer::{Flags as BufferFlags, Type};
use v4l::capability::Flags as CapabilityFlags;
use v4l::control::{Control, Description, Value};
use v4l::format::{Format, FourCC};
use v4l::fraction::Fraction;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::video::capture::Parameters;

use super::config::{DeviceConfig, ExposureConfig};
use super::convert::{Layout, to_luma};
use crate::pipeline::now_s;

/// Reopening waits this long after the first failure, doubling up to `MAX_BACKOFF`.
pub const FIRST_BACKOFF: Duration = Duration::from_millis(500);
pub const MAX_BACKOFF: Duration = Duration::from_secs(8);
/// Streams take a while to start on UVC cameras: the first frame may be this late.
const FIRST_FRAME_TIMEOUT: Duration = Duration::from_secs(3);
/// Several bad buffers in a row mean a broken stream, not a hiccup: reopen.
const BAD_FRAMES_BEFORE_REOPEN: u32 = 10;

// V4L2 control ids (linux/v4l2-controls.h); fixed by the kernel ABI.
const CID_GAIN: u32 = 0x0098_0913;
const CID_EXPOSURE_AUTO: u32 = 0x009a_0901;
const CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
// V4L2_CID_EXPOSURE_AUTO's menu.
const EXPOSURE_AUTO: i64 = 0;
const EXPOSURE_MANUAL: i64 = 1;
const EXPOSURE_APERTURE_PRIORITY: i64 = 3;

/// What a camera needs to open its device.
#[derive(Debug, Clone)]
pub struct CameraSpec {
    pub name: String,
    pub device: DeviceConfig,
    /// The intrinsics' image size: the only size that may be captured.
    pub width: u32,
    pub height: u32,
}

/// A camera's state, as `/api/status` shows it.
#[derive(Debug, Clone, Default)]
pub struct Health {
    pub delivering: bool,
    /// Why it is not delivering (with when it retries), or what it is waiting for.
    pub reason: Option<String>,
    /// Settings the device would not take, frames it spoiled: it still delivers.
    pub warnings: Vec<String>,
}

/// A converted frame and its capture time (s since the Unix epoch).
#[derive(Debug)]
pub struct CameraFrame {
    pub camera: usize,
    pub time: f64,
    pub image: GrayImage,
}

/// Starts camera `index`'s capture thread; it ends only when `frames` has no receiver.
pub fn spawn(
    index: usize,
    spec: CameraSpec,
    read_timeout: Duration,
    health: Arc<Mutex<Health>>,
    frames: Sender<CameraFrame>,
) -> io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name(format!("v4l {}", spec.name))
        .spawn(move || capture_thread(index, &spec, read_timeout, &health, &frames))
}

enum End {
    /// Nobody takes frames any more: the pipeline is gone.
    Closed,
    Failed {
        error: String,
        delivered: bool,
    },
}

fn capture_thread(
    index: usize,
    spec: &CameraSpec,
    read_timeout: Duration,
    health: &Mutex<Health>,
    frames: &Sender<CameraFrame>,
) {
    let mut backoff = FIRST_BACKOFF;
    let mut last_said: Option<String> = None;
    loop {
        // The v4l crate panics on some answers a misbehaving driver can give (and when a
        // stream cannot be stopped): that must be a failed attempt, not a dead camera thread.
        let end = catch_unwind(AssertUnwindSafe(|| {
            session(index, spec, read_timeout, health, frames)
        }))
        .unwrap_or_else(|panic| End::Failed {
            error: format!(
                "{}: the V4L2 interface failed: {}",
                spec.device.path.display(),
                panic_message(panic.as_ref())
            ),
            delivered: false,
        });
        let error = match end {
            End::Closed => return,
            End::Failed { error, delivered } => {
                if delivered {
                    // A new outage: say it even if it reads as the last one did.
                    backoff = FIRST_BACKOFF;
                    last_said = None;
                }
                error
            }
        };
        {
            let mut h = lock(health);
            h.delivering = false;
            h.reason = Some(format!("{error}; retrying in {} s", backoff.as_secs_f64()));
        }
        // Said once per distinct failure: a camera left unplugged must not flood the log.
        if last_said.as_deref() != Some(error.as_str()) {
            eprintln!(
                "digsight: camera {:?}: {error}; retrying (every 0.5 s doubling to 8 s) — the \
                 server keeps running",
                spec.name
            );
            last_said = Some(error);
        }
        std::thread::sleep(backoff);
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

/// One open–stream–fail cycle of the device.
fn session(
    index: usize,
    spec: &CameraSpec,
    read_timeout: Duration,
    health: &Mutex<Health>,
    frames: &Sender<CameraFrame>,
) -> End {
    let path = spec.device.path.display().to_string();
    let failed = |error: String, delivered| End::Failed {
        error: format!("{path}: {error}"),
        delivered,
    };
    let dev = match Device::with_path(&spec.device.path) {
        Ok(d) => d,
        Err(e) => return failed(io_message(&e), false),
    };
    let caps = match dev.query_caps() {
        Ok(c) => c,
        Err(e) => return failed(format!("not a V4L2 device: {}", io_message(&e)), false),
    };
    if !caps.capabilities.contains(CapabilityFlags::VIDEO_CAPTURE) {
        return failed(
            format!(
                "{} ({}) is not a video capture device",
                caps.card, caps.driver
            ),
            false,
        );
    }
    let layout = match negotiate(&dev, spec) {
        Ok(l) => l,
        Err(e) => return failed(e, false),
    };
    let mut warnings = Vec::new();
    if let Some(fps) = spec.device.fps {
        set_rate(&dev, fps, &mut warnings);
    }
    if let Some(exposure) = &spec.device.exposure {
        set_exposure(&dev, exposure, &mut warnings);
    }
    // Re-read at every open: the wall clock may have been stepped (NTP) while the device was
    // away, and buffer times are on the monotonic clock.
    let offset = realtime_minus_monotonic();
    let mut stream = match Stream::with_buffers(&dev, Type::VideoCapture, 4) {
        Ok(s) => s,
        Err(e) => return failed(format!("cannot map buffers: {}", io_message(&e)), false),
    };
    stream.set_timeout(FIRST_FRAME_TIMEOUT);
    {
        let mut h = lock(health);
        h.warnings = warnings.iter().map(|w| format!("{path}: {w}")).collect();
        h.reason = Some(format!("{path}: opened, waiting for the first frame"));
    }
    for w in &warnings {
        eprintln!("digsight: camera {:?}: {path}: warning: {w}", spec.name);
    }

    let mut delivered = false;
    let mut bad_in_a_row = 0;
    let mut said_no_timestamps = false;
    loop {
        let timeout = if delivered {
            read_timeout
        } else {
            FIRST_FRAME_TIMEOUT
        };
        let (buffer, meta) = match CaptureStream::next(&mut stream) {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::TimedOut => {
                return failed(
                    format!("no frame for {} ms", timeout.as_millis()),
                    delivered,
                );
            }
            Err(e) => return failed(format!("read failed: {}", io_message(&e)), delivered),
        };
        let now = now_s();
        let time = capture_time(meta, offset, now);
        if time.is_none() && !said_no_timestamps {
            said_no_timestamps = true;
            lock(health).warnings.push(format!(
                "{path}: the driver gives no usable monotonic timestamps: frames are stamped \
                 when dequeued (their age is understated by the delivery delay)"
            ));
        }
        // The driver says how much it filled; 0 (some drivers) or nonsense: the whole buffer.
        let used = match meta.bytesused as usize {
            n if n > 0 && n <= buffer.len() => &buffer[..n],
            _ => buffer,
        };
        let converted = if meta.flags.contains(BufferFlags::ERROR) {
            Err("the driver marked the buffer as corrupt".to_string())
        } else {
            to_luma(&layout, used).map_err(|e| e.to_string())
        };
        match converted {
            Ok(image) => {
                bad_in_a_row = 0;
                let frame = CameraFrame {
                    camera: index,
                    time: time.unwrap_or(now),
                    image,
                };
                if frames.send(frame).is_err() {
                    return End::Closed;
                }
            }
            Err(e) => {
                bad_in_a_row += 1;
                if bad_in_a_row >= BAD_FRAMES_BEFORE_REOPEN {
                    return failed(
                        format!("{bad_in_a_row} bad frames in a row: {e}"),
                        delivered,
                    );
                }
                continue;
            }
        }
        if !delivered {
            delivered = true;
            stream.set_timeout(read_timeout);
            let mut h = lock(health);
            h.delivering = true;
            h.reason = None;
            drop(h);
            eprintln!(
                "digsight: camera {:?}: {path}: delivering {}x{} {}",
                spec.name,
                layout.width,
                layout.height,
                layout.format.name()
            );
        }
    }
}

/// Sets the camera's size and format and checks what the driver made of it: frames of another
/// size than the intrinsics' would silently give wrong positions.
fn negotiate(dev: &Device, spec: &CameraSpec) -> Result<Layout, String> {
    let format = spec.device.format;
    let fourcc = FourCC::new(&format.fourcc());
    let wanted = Format::new(spec.width, spec.height, fourcc);
    let got = dev
        .set_format(&wanted)
        .map_err(|e| format!("cannot set {}: {}", format.name(), io_message(&e)))?;
    if got.fourcc != fourcc {
        let offered = dev
            .enum_formats()
            .map(|f| {
                f.iter()
                    .map(|d| d.fourcc.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_else(|e| format!("cannot list them: {}", io_message(&e)));
        return Err(format!(
            "does not deliver {} (it offers {offered}): set device.format of camera {:?}",
            format.name(),
            spec.name
        ));
    }
    if (got.width, got.height) != (spec.width, spec.height) {
        let offered = dev
            .enum_framesizes(fourcc)
            .map(|sizes| super::describe::sizes(&sizes))
            .unwrap_or_else(|e| format!("cannot list them: {}", io_message(&e)));
        return Err(format!(
            "refuses {}x{} {} for camera {:?} (it gave {}x{}; {} sizes offered: {offered}): \
             the camera's intrinsics are for {}x{}",
            spec.width,
            spec.height,
            format.name(),
            spec.name,
            got.width,
            got.height,
            format.name(),
            spec.width,
            spec.height
        ));
    }
    Ok(Layout {
        format,
        width: got.width,
        height: got.height,
        stride: got.stride,
    })
}

/// The frame interval for `fps`, as a fraction the driver takes (7.5 fps = 2/15 s).
pub fn interval_of(fps: f64) -> Fraction {
    let denominator = (fps * 1000.0).round().max(1.0) as u32;
    let mut n = 1000u32;
    let mut d = denominator;
    let g = gcd(n, d);
    n /= g;
    d /= g;
    Fraction::new(n, d)
}

fn gcd(mut a: u32, mut b: u32) -> u32 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a.max(1)
}

fn set_rate(dev: &Device, fps: f64, warnings: &mut Vec<String>) {
    match dev.set_params(&Parameters::new(interval_of(fps))) {
        Ok(p) if p.interval.numerator > 0 => {
            let got = f64::from(p.interval.denominator) / f64::from(p.interval.numerator);
            if (got - fps).abs() > 0.01 * fps {
                warnings.push(format!(
                    "asked for {fps} fps, the device runs at {got:.2} fps"
                ));
            }
        }
        Ok(_) => {}
        Err(e) => warnings.push(format!("cannot set {fps} fps: {}", io_message(&e))),
    }
}

/// Sets the exposure controls the device offers; what it lacks or refuses is a warning (the
/// camera still delivers, only its images may be darker or blurrier than planned).
fn set_exposure(dev: &Device, e: &ExposureConfig, warnings: &mut Vec<String>) {
    let controls = match dev.query_controls() {
        Ok(c) => c,
        Err(err) => {
            warnings.push(format!(
                "cannot list the controls, exposure left as it is: {}",
                io_message(&err)
            ));
            return;
        }
    };
    let find = |id| controls.iter().find(|c| c.id == id);
    // An absolute exposure only takes effect with automatic exposure off.
    let auto = e.auto.or(e.absolute.map(|_| false));
    if let Some(auto) = auto {
        match find(CID_EXPOSURE_AUTO) {
            None => warnings.push("exposure.auto: the device has no exposure mode control".into()),
            Some(c) => {
                let value = if auto { auto_mode(c) } else { EXPOSURE_MANUAL };
                set(dev, c, value, "exposure.auto", warnings);
            }
        }
    }
    for (value, id, field) in [
        (e.absolute, CID_EXPOSURE_ABSOLUTE, "exposure.absolute"),
        (e.gain, CID_GAIN, "exposure.gain"),
    ] {
        let Some(value) = value else { continue };
        match find(id) {
            None => warnings.push(format!("{field}: the device has no such control")),
            Some(c) if value < c.minimum || value > c.maximum => warnings.push(format!(
                "{field} = {value} is outside the device's range {}..={}: not set",
                c.minimum, c.maximum
            )),
            Some(c) => set(dev, c, value, field, warnings),
        }
    }
}

/// UVC cameras offer "aperture priority" as their automatic mode, not V4L2's "auto".
fn auto_mode(c: &Description) -> i64 {
    let offered = |v: i64| {
        c.items
            .as_ref()
            .is_some_and(|items| items.iter().any(|(i, _)| i64::from(*i) == v))
    };
    if offered(EXPOSURE_AUTO) || !offered(EXPOSURE_APERTURE_PRIORITY) {
        EXPOSURE_AUTO
    } else {
        EXPOSURE_APERTURE_PRIORITY
    }
}

fn set(dev: &Device, c: &Description, value: i64, field: &str, warnings: &mut Vec<String>) {
    let control = Control {
        id: c.id,
        value: Value::Integer(value),
    };
    if let Err(e) = dev.set_control(control) {
        warnings.push(format!(
            "{field}: the device refused {value} for {:?}: {}",
            c.name,
            io_message(&e)
        ));
    }
}

/// The buffer's capture time in s since the Unix epoch, if the driver stamped it on the
/// monotonic clock (and the stamp is plausible); else None.
fn capture_time(meta: &v4l::buffer::Metadata, offset: f64, now: f64) -> Option<f64> {
    let kind = meta.flags.bits() & BufferFlags::TIMESTAMP_MASK.bits();
    if kind != BufferFlags::TIMESTAMP_MONOTONIC.bits() {
        return None;
    }
    let t = meta.timestamp.sec as f64 + meta.timestamp.usec as f64 * 1e-6 + offset;
    monotonic_plausible(t, now).then_some(t)
}

/// A converted buffer time is trusted only when it is in the last few seconds (a driver on
/// another clock, or a zero stamp, would otherwise age every Fix wrongly).
fn monotonic_plausible(t: f64, now: f64) -> bool {
    t > now - 5.0 && t <= now + 0.01
}

/// CLOCK_REALTIME − CLOCK_MONOTONIC, s: what turns a buffer's monotonic time into Unix time.
pub fn realtime_minus_monotonic() -> f64 {
    fn read(clock: libc::clockid_t) -> f64 {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime only writes the timespec it is given, which lives on the stack
        // for the call; both clocks exist on every Linux.
        let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
        if rc != 0 {
            return f64::NAN;
        }
        ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
    }
    // The realtime read bracketed by two monotonic ones: the offset is good to their gap.
    let m0 = read(libc::CLOCK_MONOTONIC);
    let r = read(libc::CLOCK_REALTIME);
    let m1 = read(libc::CLOCK_MONOTONIC);
    r - (m0 + m1) / 2.0
}

/// An io error as a person reads it: "No such file or directory", without "(os error 2)".
pub fn io_message(e: &io::Error) -> String {
    let text = e.to_string();
    match text.find(" (os error") {
        Some(i) => text[..i].to_string(),
        None => text,
    }
}

fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic".into())
}

fn lock(health: &Mutex<Health>) -> std::sync::MutexGuard<'_, Health> {
    // A poisoned lock only means another thread panicked while holding it; the health is
    // plain data and still worth showing.
    health
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::v4l_source::config::PixelFormat;

    #[test]
    fn v4l_frame_intervals_are_exact_fractions() {
        let i = interval_of(30.0);
        assert_eq!((i.numerator, i.denominator), (1, 30));
        let i = interval_of(7.5);
        assert_eq!((i.numerator, i.denominator), (2, 15));
        let i = interval_of(29.97);
        assert_eq!((i.numerator, i.denominator), (100, 2997));
    }

    #[test]
    fn v4l_monotonic_offset_is_the_unix_time_of_boot() {
        let offset = realtime_minus_monotonic();
        let now = now_s();
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: as in realtime_minus_monotonic.
        unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
        let monotonic = ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9;
        assert!(
            (monotonic + offset - now).abs() < 0.01,
            "{offset} {monotonic} {now}"
        );
        assert!(monotonic_plausible(now - 0.03, now));
        assert!(
            !monotonic_plausible(monotonic, now),
            "an unconverted stamp is refused"
        );
    }

    #[test]
    fn v4l_capture_time_needs_monotonic_stamps() {
        let offset = realtime_minus_monotonic();
        let now = now_s();
        let t = now - offset - 0.02;
        let mut meta = v4l::buffer::Metadata {
            timestamp: v4l::timestamp::Timestamp::new(t.floor() as _, ((t - t.floor()) * 1e6) as _),
            flags: BufferFlags::TIMESTAMP_MONOTONIC,
            ..Default::default()
        };
        let got = capture_time(&meta, offset, now).unwrap();
        assert!((got - (now - 0.02)).abs() < 1e-5, "{got} {now}");
        meta.flags = BufferFlags::TIMESTAMP_COPY;
        assert!(capture_time(&meta, offset, now).is_none());
    }

    #[test]
    fn v4l_a_missing_device_is_reported_by_path_and_retried() {
        let (tx, rx) = std::sync::mpsc::channel();
        let health = Arc::new(Mutex::new(Health::default()));
        let spec = CameraSpec {
            name: "bench".into(),
            device: DeviceConfig {
                path: "/dev/video-digsight-test-missing".into(),
                format: PixelFormat::Grey,
                fps: None,
                exposure: None,
            },
            width: 640,
            height: 480,
        };
        spawn(0, spec, Duration::from_millis(500), Arc::clone(&health), tx).unwrap();
        std::thread::sleep(Duration::from_millis(200));
        let h = lock(&health).clone();
        assert!(!h.delivering);
        let reason = h.reason.unwrap_or_default();
        assert!(
            reason.starts_with("/dev/video-digsight-test-missing: No such file or directory")
                && reason.contains("retrying in 0.5 s"),
            "{reason}"
        );
        assert!(rx.try_recv().is_err());
        drop(rx);
    }

    #[test]
    fn v4l_a_file_that_is_not_a_camera_is_reported_as_such() {
        let (tx, _rx) = std::sync::mpsc::channel();
        let health = Arc::new(Mutex::new(Health::default()));
        let spec = CameraSpec {
            name: "stick".into(),
            device: DeviceConfig {
                path: "/dev/null".into(),
                format: PixelFormat::Yuyv,
                fps: Some(30.0),
                exposure: None,
            },
            width: 640,
            height: 480,
        };
        spawn(1, spec, Duration::from_millis(500), Arc::clone(&health), tx).unwrap();
        std::thread::sleep(Duration::from_millis(200));
        let h = lock(&health).clone();
        assert!(!h.delivering);
        let reason = h.reason.unwrap_or_default();
        assert!(
            reason.starts_with("/dev/null: not a V4L2 device: "),
            "{reason}"
        );
    }
}
