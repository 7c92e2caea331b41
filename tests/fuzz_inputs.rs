//! Bad input: the short fuzz run of the test command (issue 8). Every file digsight reads has a
//! target in `fuzz/targets.rs` (shared with the cargo-fuzz project in `fuzz/`, which runs the
//! same targets under libFuzzer for as long as one likes; see fuzz/README.md).
//!
//! Per target: every seed of `fuzz/corpus/<target>/` (and, for the LandXML targets, every file
//! of `../shared/landxml/`, read in place), then mutations of them — byte flips, inserts,
//! deletes, truncations, splices of two seeds, the format's dictionary tokens
//! (`fuzz/dict/*.dict`), odd numbers (NaN, 1e308, -0, huge integers) and deep nesting — from a
//! fixed seed for `DIGSIGHT_FUZZ_SECONDS` (default 3) seconds. Each input runs on a worker
//! thread under `catch_unwind`, with a 2 s limit: a panic, a hang or an unclear error (empty, or
//! not naming the file) fails the test and writes the input to `target/fuzz-failures/<target>/`.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

// The app's modules the targets reach, as in the binary's crate root (the targets name them
// `crate::site`, …). Only what reading files needs: no server, no Rerun.
#[allow(dead_code)]
#[path = "../server/app/src/board_layout.rs"]
mod board_layout;
// Has its own `allow(dead_code)`.
#[path = "../server/app/src/calibration_files.rs"]
mod calibration_files;
#[allow(dead_code)]
#[path = "../server/app/src/estimation.rs"]
mod estimation;
#[allow(dead_code)]
#[path = "../server/app/src/frames.rs"]
mod frames;
#[allow(dead_code)]
#[path = "../server/app/src/guidance_pipeline.rs"]
mod guidance_pipeline;
#[allow(dead_code)]
#[path = "../server/app/src/layout.rs"]
mod layout;
#[allow(dead_code)]
#[path = "../server/app/src/potentiometer.rs"]
mod potentiometer;
#[allow(dead_code)]
#[path = "../server/app/src/site.rs"]
mod site;
#[allow(dead_code)]
#[path = "../server/app/src/site_calibration.rs"]
mod site_calibration;
#[allow(dead_code)]
#[path = "../server/app/src/survey.rs"]
mod survey;
#[allow(dead_code)]
#[path = "../server/app/src/v4l_source/config.rs"]
mod v4l_source;
#[allow(dead_code)]
#[path = "../server/app/src/recorder"]
mod recorder {
    pub mod records;
    pub mod session;
    pub mod writer;
}
/// What `potentiometer.rs` takes from the (server-side) pipeline module.
mod pipeline {
    pub fn now_s() -> f64 {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64())
    }
}

#[path = "../fuzz/targets.rs"]
mod targets;

use targets::Target;

pub const REPO_ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

/// Longer than any input may take.
const HANG_LIMIT: Duration = Duration::from_secs(2);
/// Mutants are cut to this.
const MAX_LEN: usize = 256 * 1024;
/// The worker's stack: a tokio blocking thread's (where the server loads designs).
const STACK: usize = 2 * 1024 * 1024;

const NUMBERS: &[&str] = &[
    "NaN",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e309",
    "5e-324",
    "-0",
    "0",
    "-1",
    "0.5",
    "4294967295",
    "4294967296",
    "9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "1e15",
    "99999999999999999999999999",
];

const NESTING: &[&str] = &["[", "{\"a\":", "<a>", "a={", "- ", "[[", "{"];

fn budget() -> Duration {
    let seconds = std::env::var("DIGSIGHT_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0)
        .unwrap_or(3.0);
    Duration::from_secs_f64(seconds)
}

/// The tokens of a libFuzzer dictionary: `"…"` or `name="…"` lines with `\\`, `\"` and `\xNN`
/// escapes.
fn dictionary(name: &str) -> Vec<Vec<u8>> {
    let path = Path::new(REPO_ROOT)
        .join("fuzz/dict")
        .join(format!("{name}.dict"));
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let mut tokens = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        let (Some(start), Some(end)) = (line.find('"'), line.rfind('"')) else {
            continue;
        };
        if line.starts_with('#') || end <= start {
            continue;
        }
        let raw = &line.as_bytes()[start + 1..end];
        let mut token = Vec::new();
        let mut i = 0;
        while i < raw.len() {
            match (raw[i], raw.get(i + 1)) {
                (b'\\', Some(b'x')) if i + 4 <= raw.len() => {
                    let hex = std::str::from_utf8(&raw[i + 2..i + 4]).unwrap();
                    token.push(u8::from_str_radix(hex, 16).unwrap());
                    i += 4;
                }
                (b'\\', Some(&c)) => {
                    token.push(c);
                    i += 2;
                }
                (c, _) => {
                    token.push(c);
                    i += 1;
                }
            }
        }
        tokens.push(token);
    }
    assert!(!tokens.is_empty(), "{}: no tokens", path.display());
    tokens
}

/// The seeds: the committed corpus, and the shared LandXML samples where the target reads them.
fn seeds(target: &Target) -> Vec<(PathBuf, Vec<u8>)> {
    let mut dirs = vec![Path::new(REPO_ROOT).join("fuzz/corpus").join(target.name)];
    if target.shared_landxml {
        dirs.push(Path::new(REPO_ROOT).join("../shared/landxml"));
    }
    let mut out = Vec::new();
    for dir in dirs {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            eprintln!("fuzz {}: no seeds in {}", target.name, dir.display());
            continue;
        };
        let mut paths: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
        paths.sort();
        for path in paths.into_iter().filter(|p| p.is_file()) {
            let bytes = std::fs::read(&path).unwrap();
            out.push((path, bytes));
        }
    }
    assert!(!out.is_empty(), "fuzz {}: no seeds", target.name);
    out
}

/// FNV-1a: a stable name for a failing input.
fn hash(data: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in data {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// A worker thread that runs the target on each input it is sent and reports a panic.
struct Worker {
    inputs: mpsc::Sender<Vec<u8>>,
    results: mpsc::Receiver<Result<bool, String>>,
}

std::thread_local! {
    /// The last panic of this thread, as the default hook would have printed it.
    static LAST_PANIC: std::cell::RefCell<Option<String>> = const { std::cell::RefCell::new(None) };
}

/// Workers' panics are noted, not printed: some are caught on purpose inside digsight (a
/// decoder's on a damaged image), and the others are reported with the failing input.
fn quiet_workers() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let worker = std::thread::current()
                .name()
                .is_some_and(|n| n.starts_with("fuzz-"));
            if worker {
                LAST_PANIC.set(Some(info.to_string()));
            } else {
                default(info);
            }
        }));
    });
}

impl Worker {
    fn start(target: &'static Target) -> Worker {
        quiet_workers();
        let (inputs, rx) = mpsc::channel::<Vec<u8>>();
        let (tx, results) = mpsc::channel();
        std::thread::Builder::new()
            .name(format!("fuzz-{}", target.name))
            .stack_size(STACK)
            .spawn(move || {
                for input in rx {
                    let outcome = catch_unwind(AssertUnwindSafe(|| (target.run)(&input)));
                    let result = outcome.map_err(|_| {
                        LAST_PANIC
                            .take()
                            .unwrap_or_else(|| "(a panic without a message)".into())
                    });
                    if tx.send(result).is_err() {
                        return;
                    }
                }
            })
            .unwrap();
        Worker { inputs, results }
    }

    /// Runs one input: whether it was accepted, or Err(what went wrong) on a panic or a hang.
    fn run(&self, input: &[u8]) -> Result<bool, String> {
        self.inputs.send(input.to_vec()).unwrap();
        match self.results.recv_timeout(HANG_LIMIT) {
            Ok(Ok(accepted)) => Ok(accepted),
            Ok(Err(panic)) => Err(format!("panicked: {panic}")),
            Err(mpsc::RecvTimeoutError::Timeout) => {
                Err(format!("hung: no result within {HANG_LIMIT:?}"))
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => Err("the worker died".into()),
        }
    }
}

/// Writes a failing input where the message says and fails the test.
fn fail(target: &Target, origin: &str, input: &[u8], what: &str) -> ! {
    let dir = Path::new(REPO_ROOT)
        .join("target/fuzz-failures")
        .join(target.name);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(hash(input));
    std::fs::write(&path, input).unwrap();
    let path = path.canonicalize().unwrap_or(path);
    panic!(
        "fuzz target {} ({}): {origin} {what}\n  input ({} bytes) saved to {}\n  reproduce: \
         copy it into fuzz/corpus/{}/ and run `cargo test --release -p digsight --test \
         fuzz_inputs`",
        target.name,
        target.reads,
        input.len(),
        path.display(),
        target.name
    );
}

/// Mutations of the seeds, with no feedback but the seeds' own structure.
struct Mutator {
    rng: StdRng,
    seeds: Vec<Vec<u8>>,
    dict: Vec<Vec<u8>>,
    /// Recent mutants, mutated further now and then.
    recent: Vec<Vec<u8>>,
}

impl Mutator {
    fn pick<'a>(&mut self, from: &'a [Vec<u8>]) -> &'a [u8] {
        &from[self.rng.random_range(0..from.len())]
    }

    fn position(&mut self, data: &[u8]) -> usize {
        self.rng.random_range(0..=data.len())
    }

    fn next(&mut self) -> Vec<u8> {
        let mut data = if !self.recent.is_empty() && self.rng.random_bool(0.3) {
            let recent = std::mem::take(&mut self.recent);
            let d = self.pick(&recent).to_vec();
            self.recent = recent;
            d
        } else {
            let seeds = std::mem::take(&mut self.seeds);
            let d = self.pick(&seeds).to_vec();
            self.seeds = seeds;
            d
        };
        let rounds = self.rng.random_range(1..=4);
        for _ in 0..rounds {
            self.mutate(&mut data);
            data.truncate(MAX_LEN);
        }
        if self.recent.len() < 64 {
            self.recent.push(data.clone());
        } else {
            let i = self.rng.random_range(0..self.recent.len());
            self.recent[i] = data.clone();
        }
        data
    }

    fn mutate(&mut self, data: &mut Vec<u8>) {
        let choice = self.rng.random_range(0..12);
        match choice {
            // A bit flipped.
            0 if !data.is_empty() => {
                let i = self.rng.random_range(0..data.len());
                data[i] ^= 1 << self.rng.random_range(0..8);
            }
            // A byte set to a random or a telling value.
            1 if !data.is_empty() => {
                let i = self.rng.random_range(0..data.len());
                const TELLING: &[u8] = b"\0\n\r\t \"'\\<>[]{}=:,.-+#&;0123456789eE\x7f\x80\xff";
                data[i] = if self.rng.random_bool(0.5) {
                    self.rng.random()
                } else {
                    TELLING[self.rng.random_range(0..TELLING.len())]
                };
            }
            // Random bytes inserted.
            2 => {
                let at = self.position(data);
                let n = self.rng.random_range(1..=8);
                let bytes: Vec<u8> = (0..n).map(|_| self.rng.random()).collect();
                data.splice(at..at, bytes);
            }
            // A range deleted.
            3 if !data.is_empty() => {
                let at = self.rng.random_range(0..data.len());
                let n = self.rng.random_range(1..=(data.len() - at).min(64));
                data.drain(at..at + n);
            }
            // Truncated.
            4 => {
                let at = self.position(data);
                data.truncate(at);
            }
            // A range duplicated elsewhere.
            5 if !data.is_empty() => {
                let from = self.rng.random_range(0..data.len());
                let n = self.rng.random_range(1..=(data.len() - from).min(256));
                let chunk = data[from..from + n].to_vec();
                let at = self.position(data);
                data.splice(at..at, chunk);
            }
            // Spliced with another seed: this one's head, the other's tail.
            6 => {
                let seeds = std::mem::take(&mut self.seeds);
                let other = self.pick(&seeds).to_vec();
                self.seeds = seeds;
                let cut = self.position(data);
                let from = self.rng.random_range(0..=other.len());
                data.truncate(cut);
                data.extend_from_slice(&other[from..]);
            }
            // A dictionary token inserted, or written over what is there.
            7 | 8 => {
                let dict = std::mem::take(&mut self.dict);
                let token = self.pick(&dict).to_vec();
                self.dict = dict;
                let at = self.position(data);
                if choice == 7 {
                    data.splice(at..at, token);
                } else {
                    let end = (at + token.len()).min(data.len());
                    data.splice(at..end, token);
                }
            }
            // A number replaced by an odd one.
            9 => {
                let starts: Vec<usize> = (0..data.len())
                    .filter(|&i| {
                        data[i].is_ascii_digit() && (i == 0 || !data[i - 1].is_ascii_digit())
                    })
                    .collect();
                let number = NUMBERS[self.rng.random_range(0..NUMBERS.len())].as_bytes();
                if starts.is_empty() {
                    let at = self.position(data);
                    data.splice(at..at, number.iter().copied());
                } else {
                    let start = starts[self.rng.random_range(0..starts.len())];
                    let end = (start..data.len())
                        .find(|&i| !(data[i].is_ascii_digit() || b".eE+-".contains(&data[i])))
                        .unwrap_or(data.len());
                    let start = if start > 0 && data[start - 1] == b'-' {
                        start - 1
                    } else {
                        start
                    };
                    data.splice(start..end, number.iter().copied());
                }
            }
            // Deep nesting.
            10 => {
                let token = NESTING[self.rng.random_range(0..NESTING.len())].as_bytes();
                let n = self.rng.random_range(64..=20_000);
                let at = self.position(data);
                let nested: Vec<u8> = token
                    .iter()
                    .copied()
                    .cycle()
                    .take(token.len() * n)
                    .collect();
                data.splice(at..at, nested);
            }
            // A line repeated (long lists, repeated tables and elements).
            _ => {
                let lines: Vec<usize> = std::iter::once(0)
                    .chain((0..data.len()).filter(|&i| data[i] == b'\n').map(|i| i + 1))
                    .collect();
                let start = lines[self.rng.random_range(0..lines.len())];
                let end = data[start..]
                    .iter()
                    .position(|&b| b == b'\n')
                    .map_or(data.len(), |i| start + i + 1);
                let line = data[start..end].to_vec();
                let times = self
                    .rng
                    .random_range(2..=200)
                    .min(MAX_LEN / line.len().max(1) + 1);
                let repeated: Vec<u8> = line
                    .iter()
                    .copied()
                    .cycle()
                    .take(line.len() * times)
                    .collect();
                data.splice(start..start, repeated);
            }
        }
    }
}

/// The seeds, then mutants until the budget is spent.
fn fuzz(name: &str) {
    let target = targets::target(name);
    let worker = Worker::start(target);
    let seeds = seeds(target);
    let started = Instant::now();
    let mut seeds_accepted = 0;
    for (path, bytes) in &seeds {
        match worker.run(bytes) {
            Ok(accepted) => seeds_accepted += usize::from(accepted),
            Err(what) => fail(target, &format!("seed {}", path.display()), bytes, &what),
        }
    }
    let seeded = started.elapsed();
    let mut mutator = Mutator {
        // Fixed: the same run every time, and a different one per target.
        rng: StdRng::seed_from_u64(
            0x6469_6773 ^ u64::from_str_radix(&hash(name.as_bytes()), 16).unwrap(),
        ),
        seeds: seeds.into_iter().map(|(_, b)| b).collect(),
        dict: dictionary(target.dict),
        recent: Vec::new(),
    };
    let budget = budget();
    let fuzzing = Instant::now();
    let (mut executed, mut accepted) = (0u64, 0u64);
    while fuzzing.elapsed() < budget {
        let input = mutator.next();
        match worker.run(&input) {
            Ok(ok) => accepted += u64::from(ok),
            Err(what) => fail(target, &format!("mutant {executed}"), &input, &what),
        }
        executed += 1;
    }
    println!(
        "fuzz {name}: {} seeds ({seeds_accepted} accepted) in {:.2} s, {executed} mutants \
         ({accepted} accepted) in {:.2} s ({:.0}/s)",
        mutator.seeds.len(),
        seeded.as_secs_f64(),
        fuzzing.elapsed().as_secs_f64(),
        executed as f64 / fuzzing.elapsed().as_secs_f64().max(1e-9)
    );
}

#[test]
fn every_target_has_a_test_here() {
    let tests = std::fs::read_to_string(Path::new(REPO_ROOT).join("tests/fuzz_inputs.rs")).unwrap();
    for t in targets::TARGETS {
        assert!(
            tests.contains(&format!("fn fuzz_{}()", t.name)),
            "target {} has no test",
            t.name
        );
        assert!(
            Path::new(REPO_ROOT)
                .join("fuzz/fuzz_targets")
                .join(format!("{}.rs", t.name))
                .is_file(),
            "target {} has no fuzz/fuzz_targets/{}.rs",
            t.name,
            t.name
        );
    }
}

#[test]
fn fuzz_site() {
    fuzz("site");
}

#[test]
fn fuzz_board_layout() {
    fuzz("board_layout");
}

#[test]
fn fuzz_survey() {
    fuzz("survey");
}

#[test]
fn fuzz_intrinsics() {
    fuzz("intrinsics");
}

#[test]
fn fuzz_cluster() {
    fuzz("cluster");
}

#[test]
fn fuzz_stick() {
    fuzz("stick");
}

#[test]
fn fuzz_design() {
    fuzz("design");
}

#[test]
fn fuzz_utilities() {
    fuzz("utilities");
}

#[test]
fn fuzz_session_meta() {
    fuzz("session_meta");
}

#[test]
fn fuzz_session_logs() {
    fuzz("session_logs");
}

#[test]
fn fuzz_replay() {
    fuzz("replay");
}

#[test]
fn fuzz_sensors() {
    fuzz("sensors");
}

#[test]
fn fuzz_image() {
    fuzz("image");
}

#[test]
fn fuzz_potentiometer() {
    fuzz("potentiometer");
}
