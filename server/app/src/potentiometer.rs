//! The bucket potentiometer as a live input: a documented line protocol over UDP or a serial
//! port (any character device or FIFO that yields lines), paired with camera frames by time.
//!
//! **Line protocol.** ASCII, one reading per line (`\n` or `\r\n`; a UDP datagram may carry
//! several lines): `READING [TIME]` — the reading in the unit the stick calibration used (the
//! cylinder stroke in metres for `bucket_stroke_m`), and optionally its sample time in seconds
//! since the Unix epoch; without it the arrival time is used. Blank lines and lines starting
//! with `#` are ignored. A malformed line is counted and reported (`/api/status`), never fatal.
//!
//! **Pairing.** A frame at capture time t takes the reading nearest to t within the tolerance
//! (default 0.1 s); the skew |t_reading − t| is reported. No reading that close: the frame has
//! none, and its Fix says `potentiometer_out_of_range` ("no reading") instead of guessing.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::{Context, bail};
use serde::Serialize;

use crate::pipeline::now_s;

/// Readings kept for pairing (at 100 Hz, 2 s of history).
const HISTORY: usize = 200;

/// Parses one line: `(time, reading)`, or None for a blank or comment line.
pub fn parse_line(line: &str, arrival: f64) -> Result<Option<(f64, f64)>, String> {
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return Ok(None);
    }
    let mut fields = line.split_whitespace();
    let number = |f: Option<&str>, what: &str| -> Result<Option<f64>, String> {
        match f {
            None => Ok(None),
            Some(s) => s
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .map(Some)
                .ok_or_else(|| format!("{what} {s:?} is not a finite number")),
        }
    };
    let reading = number(fields.next(), "reading")?.ok_or("no reading")?;
    let time = number(fields.next(), "time")?.unwrap_or(arrival);
    if fields.next().is_some() {
        return Err(format!("{line:?}: expected `READING [TIME]`"));
    }
    Ok(Some((time, reading)))
}

/// What `/api/status` shows of the input.
#[derive(Debug, Clone, Default, Serialize)]
pub struct InputStatus {
    pub source: String,
    pub readings: u64,
    pub malformed: u64,
    pub last_error: Option<String>,
    pub last_reading_time: Option<f64>,
    /// |t_reading − t_frame| of the last paired frame, s.
    pub last_skew_s: Option<f64>,
}

#[derive(Default)]
struct Shared {
    history: VecDeque<(f64, f64)>,
    status: InputStatus,
}

/// A live potentiometer input; cloning shares it.
#[derive(Clone)]
pub struct PotentiometerInput {
    shared: Arc<Mutex<Shared>>,
    tolerance_s: f64,
}

impl PotentiometerInput {
    /// `udp:HOST:PORT` (listen there) or `serial:PATH` (read lines from a device or FIFO).
    pub fn open(spec: &str, tolerance_s: f64) -> anyhow::Result<PotentiometerInput> {
        let input = PotentiometerInput {
            shared: Arc::new(Mutex::new(Shared {
                status: InputStatus {
                    source: spec.to_string(),
                    ..InputStatus::default()
                },
                ..Shared::default()
            })),
            tolerance_s,
        };
        if let Some(addr) = spec.strip_prefix("udp:") {
            let addr: SocketAddr = addr
                .parse()
                .with_context(|| format!("--potentiometer {spec}: expected udp:HOST:PORT"))?;
            let socket = UdpSocket::bind(addr)
                .with_context(|| format!("--potentiometer {spec}: cannot listen"))?;
            let shared = Arc::clone(&input.shared);
            std::thread::Builder::new()
                .name("potentiometer-udp".into())
                .spawn(move || udp_loop(&socket, &shared))?;
        } else if let Some(path) = spec.strip_prefix("serial:") {
            let path = PathBuf::from(path);
            let shared = Arc::clone(&input.shared);
            std::thread::Builder::new()
                .name("potentiometer-serial".into())
                .spawn(move || serial_loop(&path, &shared))?;
        } else {
            bail!("--potentiometer {spec:?}: expected udp:HOST:PORT or serial:PATH");
        }
        Ok(input)
    }

    /// The reading nearest to `time` within the tolerance.
    pub fn reading_at(&self, time: f64) -> Option<f64> {
        let mut shared = self.shared.lock().expect("potentiometer lock");
        let best = shared
            .history
            .iter()
            .map(|&(t, r)| ((t - time).abs(), r))
            .min_by(|a, b| a.0.total_cmp(&b.0))?;
        shared.status.last_skew_s = Some(best.0);
        (best.0 <= self.tolerance_s).then_some(best.1)
    }

    pub fn status(&self) -> InputStatus {
        self.shared
            .lock()
            .expect("potentiometer lock")
            .status
            .clone()
    }
}

fn accept(shared: &Mutex<Shared>, text: &str) {
    let arrival = now_s();
    let mut s = shared.lock().expect("potentiometer lock");
    for line in text.lines() {
        match parse_line(line, arrival) {
            Ok(Some((t, r))) => {
                s.history.push_back((t, r));
                if s.history.len() > HISTORY {
                    s.history.pop_front();
                }
                s.status.readings += 1;
                s.status.last_reading_time = Some(t);
            }
            Ok(None) => {}
            Err(e) => {
                s.status.malformed += 1;
                s.status.last_error = Some(e);
            }
        }
    }
}

fn udp_loop(socket: &UdpSocket, shared: &Mutex<Shared>) {
    let mut buffer = [0u8; 2048];
    loop {
        match socket.recv(&mut buffer) {
            Ok(n) => accept(shared, &String::from_utf8_lossy(&buffer[..n])),
            Err(e) => {
                shared.lock().expect("potentiometer lock").status.last_error =
                    Some(format!("udp: {e}"));
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
        }
    }
}

/// Reads lines until the device closes, then reopens it with a growing back-off (a serial
/// adapter unplugged and plugged back in).
fn serial_loop(path: &PathBuf, shared: &Mutex<Shared>) {
    let mut backoff = std::time::Duration::from_millis(100);
    loop {
        match std::fs::File::open(path) {
            Ok(file) => {
                backoff = std::time::Duration::from_millis(100);
                for line in BufReader::new(file).lines() {
                    match line {
                        Ok(line) => accept(shared, &line),
                        Err(e) => {
                            shared.lock().expect("potentiometer lock").status.last_error =
                                Some(format!("{}: {e}", path.display()));
                            break;
                        }
                    }
                }
            }
            Err(e) => {
                shared.lock().expect("potentiometer lock").status.last_error =
                    Some(format!("{}: {e}", path.display()));
            }
        }
        std::thread::sleep(backoff);
        backoff = (backoff * 2).min(std::time::Duration::from_secs(5));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_protocol() {
        assert_eq!(parse_line("0.812", 100.0), Ok(Some((100.0, 0.812))));
        assert_eq!(
            parse_line("  0.8 1797176611.25\r", 1.0),
            Ok(Some((1797176611.25, 0.8)))
        );
        assert_eq!(parse_line("# comment", 1.0), Ok(None));
        assert_eq!(parse_line("", 1.0), Ok(None));
        assert!(parse_line("abc", 1.0).unwrap_err().contains("reading"));
        assert!(parse_line("0.8 NaN", 1.0).unwrap_err().contains("time"));
        assert!(
            parse_line("0.8 1 2", 1.0)
                .unwrap_err()
                .contains("READING [TIME]")
        );
    }

    #[test]
    fn udp_readings_pair_with_frames_by_time() {
        let probe = UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = probe.local_addr().unwrap();
        drop(probe);
        let input = PotentiometerInput::open(&format!("udp:{addr}"), 0.1).unwrap();
        let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
        sender
            .send_to(
                b"0.70 1000.00\n0.72 1000.10\nbad line\n0.74 1000.20\n",
                addr,
            )
            .unwrap();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while input.status().readings < 3 && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let status = input.status();
        assert_eq!((status.readings, status.malformed), (3, 1), "{status:?}");
        assert_eq!(input.reading_at(1000.12), Some(0.72));
        assert!((input.status().last_skew_s.unwrap() - 0.02).abs() < 1e-9);
        assert_eq!(
            input.reading_at(1000.5),
            None,
            "0.3 s away: beyond the tolerance"
        );
    }

    #[test]
    fn a_serial_device_is_read_line_by_line_and_reopened() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tty");
        std::fs::write(&path, "0.9 2000.0\n0.91 2000.1\n").unwrap();
        let input = PotentiometerInput::open(&format!("serial:{}", path.display()), 0.05).unwrap();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while input.status().readings < 2 && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert_eq!(input.reading_at(2000.09), Some(0.91));
        assert!(PotentiometerInput::open("tcp:1.2.3.4:5", 0.1).is_err());
    }
}
