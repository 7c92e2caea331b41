//! Pairing the frames of unsynchronised cameras by their capture times.
//!
//! Every camera runs on its own clock and rate. A set is emitted as soon as every camera that
//! is up has a frame within the tolerance of the others; a camera that delivered nothing for
//! the timeout is down and its place in the sets is `None` (the estimator then reports
//! `camera_down`) until it delivers again. Frames are never emitted twice and sets never go
//! back in time; a camera's surplus frames (it runs faster, or its partner skipped one) are
//! dropped and counted. A set's time is the earliest capture time of its frames, so the age of
//! the Fix made from it is never understated.
//!
//! Pure: time comes in as arguments (s since the Unix epoch), so it is tested without cameras.

use std::collections::VecDeque;

use serde::Serialize;

/// One instant of every camera: a frame, or `None` for a camera that is down or had nothing
/// within the tolerance.
#[derive(Debug)]
pub struct FrameSet<T> {
    /// The earliest capture time of its frames; with no frame at all, when it was made.
    pub time: f64,
    /// Per camera, index for index: (capture time, frame).
    pub frames: Vec<Option<(f64, T)>>,
}

/// What `/api/status` reports of the pairing.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PairingStats {
    pub tolerance_ms: f64,
    pub timeout_ms: f64,
    /// Sets emitted, and of them those missing at least one camera.
    pub sets: u64,
    pub incomplete_sets: u64,
    /// Frames that were never part of a set (a faster camera's surplus, late frames).
    pub dropped: u64,
    /// Skew of the last set and the largest so far, ms.
    pub last_skew_ms: f64,
    pub max_skew_ms: f64,
}

#[derive(Debug)]
pub struct Pairer<T> {
    tolerance: f64,
    timeout: f64,
    queues: Vec<VecDeque<(f64, T)>>,
    /// The capture time of each camera's newest frame.
    last_frame: Vec<Option<f64>>,
    /// A camera is up while its newest frame (or, before its first, the start) is younger
    /// than the timeout.
    alive: Vec<f64>,
    last_set_time: f64,
    /// `now` when the last set was emitted (or the start).
    last_emit_at: f64,
    stats: PairingStats,
}

impl<T> Pairer<T> {
    /// `tolerance` and `timeout` in s; `now` starts every camera's grace period.
    pub fn new(cameras: usize, tolerance: f64, timeout: f64, now: f64) -> Self {
        Pairer {
            tolerance,
            timeout,
            queues: (0..cameras).map(|_| VecDeque::new()).collect(),
            last_frame: vec![None; cameras],
            alive: vec![now; cameras],
            last_set_time: f64::NEG_INFINITY,
            last_emit_at: now,
            stats: PairingStats {
                tolerance_ms: tolerance * 1e3,
                timeout_ms: timeout * 1e3,
                ..PairingStats::default()
            },
        }
    }

    pub fn stats(&self) -> &PairingStats {
        &self.stats
    }

    /// Whether camera `c` counts as delivering at `now`.
    pub fn is_up(&self, c: usize, now: f64) -> bool {
        self.alive.get(c).is_some_and(|a| now - a <= self.timeout)
    }

    /// A camera's frame, captured at `time`.
    pub fn push(&mut self, camera: usize, time: f64, frame: T) {
        let Some(queue) = self.queues.get_mut(camera) else {
            return;
        };
        // A frame not after the camera's previous one, or before the last set, could only be
        // emitted out of order.
        let out_of_order =
            self.last_frame[camera].is_some_and(|last| time <= last) || time < self.last_set_time;
        if !time.is_finite() || out_of_order {
            self.stats.dropped += 1;
            return;
        }
        self.last_frame[camera] = Some(time);
        self.alive[camera] = self.alive[camera].max(time);
        queue.push_back((time, frame));
    }

    /// The next set that can be emitted at `now`, if any; call until `None` after every
    /// `push` and at least every few tens of ms (timeouts are only noticed here).
    pub fn next(&mut self, now: f64) -> Option<FrameSet<T>> {
        loop {
            let up: Vec<bool> = (0..self.queues.len()).map(|c| self.is_up(c, now)).collect();
            let mut changed = false;
            for (c, &is_up) in up.iter().enumerate() {
                // A down camera's frames are older than the timeout: nothing still coming
                // pairs with them. Any frame before the last set would go back in time.
                let keep_after = if is_up {
                    self.last_set_time
                } else {
                    f64::INFINITY
                };
                changed |= self.drop_while(c, |t| t < keep_after);
            }
            if changed {
                continue;
            }
            let with_frames: Vec<usize> = (0..self.queues.len())
                .filter(|&c| !self.queues[c].is_empty())
                .collect();
            if with_frames.is_empty() {
                // With every camera down, a set of nothing every timeout, so that the Fix says
                // camera_down rather than the stream only going stale.
                if !up.contains(&true) && now - self.last_emit_at >= self.timeout {
                    let time = now.max(self.last_set_time);
                    return Some(self.emit(now, time, self.queues.iter().map(|_| None).collect()));
                }
                return None;
            }
            let waiting: Vec<usize> = (0..self.queues.len())
                .filter(|&c| up[c] && self.queues[c].is_empty())
                .collect();
            let reference = with_frames
                .iter()
                .filter_map(|&c| self.queues[c].front().map(|f| f.0))
                .fold(f64::NEG_INFINITY, f64::max);
            if waiting.is_empty() {
                if self.align(reference) {
                    continue;
                }
                return Some(self.emit_heads(now));
            }
            // A waiting camera's next frame comes after its last one: a frame further than the
            // tolerance before that can never be paired with it.
            let horizon = waiting
                .iter()
                .filter_map(|&c| self.last_frame[c])
                .fold(f64::NEG_INFINITY, f64::max);
            let tolerance = self.tolerance;
            for &c in &with_frames {
                changed |= self.drop_while(c, |t| horizon >= t + tolerance);
            }
            if changed {
                continue;
            }
            // Cameras that deliver but never within the tolerance of each other: rather than
            // stall (the stream would only say stale), emit what pairs with the newest frame
            // and let the others be missing.
            if now - self.last_emit_at > self.timeout {
                if self.align(reference) {
                    continue;
                }
                return Some(self.emit_heads(now));
            }
            return None;
        }
    }

    /// Drops every queued frame further than the tolerance before `reference` (the newest
    /// head), and a head when the camera's next frame is nearer `reference` without passing
    /// it (a faster camera's older frame). Whether anything was dropped.
    fn align(&mut self, reference: f64) -> bool {
        let mut changed = false;
        let floor = reference - self.tolerance;
        for c in 0..self.queues.len() {
            changed |= self.drop_while(c, |t| t < floor);
            while self.queues[c].get(1).is_some_and(|f| f.0 <= reference) {
                self.queues[c].pop_front();
                self.stats.dropped += 1;
                changed = true;
            }
        }
        changed
    }

    fn drop_while(&mut self, c: usize, old: impl Fn(f64) -> bool) -> bool {
        let mut changed = false;
        while self.queues[c].front().is_some_and(|f| old(f.0)) {
            self.queues[c].pop_front();
            self.stats.dropped += 1;
            changed = true;
        }
        changed
    }

    /// Every camera's oldest queued frame (after `align`, all within the tolerance).
    fn emit_heads(&mut self, now: f64) -> FrameSet<T> {
        let frames: Vec<Option<(f64, T)>> =
            self.queues.iter_mut().map(VecDeque::pop_front).collect();
        let time = frames
            .iter()
            .flatten()
            .map(|f| f.0)
            .fold(f64::INFINITY, f64::min);
        self.emit(now, time, frames)
    }

    fn emit(&mut self, now: f64, time: f64, frames: Vec<Option<(f64, T)>>) -> FrameSet<T> {
        let latest = frames
            .iter()
            .flatten()
            .map(|f| f.0)
            .fold(f64::NEG_INFINITY, f64::max);
        let skew = if latest.is_finite() {
            latest - time
        } else {
            0.0
        };
        self.last_set_time = time;
        self.last_emit_at = now;
        let s = &mut self.stats;
        s.sets += 1;
        if frames.iter().any(Option::is_none) {
            s.incomplete_sets += 1;
        }
        s.last_skew_ms = skew * 1e3;
        s.max_skew_ms = s.max_skew_ms.max(skew * 1e3);
        FrameSet { time, frames }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: f64 = 1e-3;
    const T0: f64 = 1.7e9;

    /// Pushes frames (camera, capture ms after T0, arrival ms after T0) in arrival order and
    /// collects every set emitted, polling every millisecond up to `until_ms`.
    fn run(
        frames: &[(usize, f64, f64)],
        cameras: usize,
        until_ms: f64,
    ) -> (Vec<FrameSet<(usize, f64)>>, PairingStats) {
        let mut p = Pairer::new(cameras, 15.0 * MS, 500.0 * MS, T0);
        let mut sorted: Vec<_> = frames.to_vec();
        sorted.sort_by(|a, b| a.2.total_cmp(&b.2));
        let mut sets = Vec::new();
        let mut next = 0;
        for now_ms in 0..=(until_ms as u64) {
            let now = T0 + now_ms as f64 * MS;
            while next < sorted.len() && sorted[next].2 <= now_ms as f64 {
                let (c, t, _) = sorted[next];
                p.push(c, T0 + t * MS, (c, t));
                next += 1;
            }
            while let Some(set) = p.next(now) {
                sets.push(set);
            }
        }
        let stats = p.stats().clone();
        (sets, stats)
    }

    fn times(set: &FrameSet<(usize, f64)>) -> Vec<Option<f64>> {
        set.frames
            .iter()
            .map(|f| f.as_ref().map(|(_, (_, t))| *t))
            .collect()
    }

    /// Latest minus earliest capture time of a set's frames, s.
    fn skew(set: &FrameSet<(usize, f64)>) -> f64 {
        let t: Vec<f64> = set.frames.iter().flatten().map(|f| f.0).collect();
        t.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - t.iter().copied().fold(f64::INFINITY, f64::min)
    }

    fn assert_never_twice_never_back(sets: &[FrameSet<(usize, f64)>]) {
        let mut seen = std::collections::HashSet::new();
        for w in sets.windows(2) {
            assert!(w[1].time >= w[0].time, "sets went back in time");
        }
        for s in sets {
            for (_, (c, t)) in s.frames.iter().flatten() {
                assert!(
                    seen.insert((*c, t.to_bits())),
                    "frame {c}@{t} emitted twice"
                );
            }
        }
    }

    #[test]
    fn v4l_pairing_matches_frames_of_two_cameras_at_the_same_rate() {
        // 30 fps, the second camera 7 ms behind, each delivered 5 ms after capture.
        let mut frames = Vec::new();
        for k in 0..30 {
            let t = 100.0 + k as f64 * 33.3;
            frames.push((0, t, t + 5.0));
            frames.push((1, t + 7.0, t + 12.0));
        }
        let (sets, stats) = run(&frames, 2, 1200.0);
        assert_eq!(sets.len(), 30);
        assert_eq!(stats.dropped, 0);
        assert_eq!(stats.incomplete_sets, 0);
        for (k, s) in sets.iter().enumerate() {
            let t = 100.0 + k as f64 * 33.3;
            assert_eq!(times(s), vec![Some(t), Some(t + 7.0)]);
            // The set's time is the earliest of its frames.
            assert!((s.time - (T0 + t * MS)).abs() < 1e-6);
            assert!((skew(s) - 7.0 * MS).abs() < 1e-6);
        }
        assert!((stats.max_skew_ms - 7.0).abs() < 1e-3);
        assert!((stats.last_skew_ms - 7.0).abs() < 1e-3);
    }

    #[test]
    fn v4l_pairing_drops_the_faster_cameras_older_frames() {
        // Camera 0 at 100 fps, camera 1 at 50 fps 1 ms later.
        let mut frames = Vec::new();
        for k in 0..40 {
            let t = 100.0 + k as f64 * 10.0;
            frames.push((0, t, t + 2.0));
            if k % 2 == 0 {
                frames.push((1, t + 1.0, t + 3.0));
            }
        }
        let (sets, stats) = run(&frames, 2, 700.0);
        assert_eq!(sets.len(), 20);
        for s in &sets {
            let [Some(a), Some(b)] = times(s)[..] else {
                panic!("incomplete set {:?}", times(s));
            };
            assert!((b - a - 1.0).abs() < 1e-9, "{a} {b}");
        }
        // The odd frames of camera 0 never had a partner; the last one still waits for
        // camera 1's next frame (camera 1 is not down yet).
        assert_eq!(stats.dropped, 19);
        assert_never_twice_never_back(&sets);
    }

    #[test]
    fn v4l_pairing_prefers_the_nearer_of_two_queued_frames() {
        // Camera 1 is late: camera 0 has two frames queued when camera 1's arrives; the one
        // nearer (and not after) it is paired, the older dropped.
        let frames = [(0, 100.0, 101.0), (0, 110.0, 111.0), (1, 112.0, 130.0)];
        let (sets, stats) = run(&frames, 2, 200.0);
        assert_eq!(sets.len(), 1);
        assert_eq!(times(&sets[0]), vec![Some(110.0), Some(112.0)]);
        assert_eq!(stats.dropped, 1);
    }

    #[test]
    fn v4l_pairing_reports_a_camera_that_stops_as_missing() {
        // Both at 20 fps; camera 1 stops after 300 ms.
        let mut frames = Vec::new();
        for k in 0..40 {
            let t = 100.0 + k as f64 * 50.0;
            frames.push((0, t, t + 5.0));
            if t < 400.0 {
                frames.push((1, t + 3.0, t + 8.0));
            }
        }
        let (sets, stats) = run(&frames, 2, 2200.0);
        assert_never_twice_never_back(&sets);
        let complete = sets.iter().filter(|s| s.frames[1].is_some()).count();
        assert_eq!(complete, 6);
        // Every frame of camera 0 is emitted: while camera 1 was still up they waited, then
        // went out with camera 1 missing.
        assert_eq!(sets.len(), 40);
        assert_eq!(stats.incomplete_sets, 34);
        assert_eq!(stats.dropped, 0);
        // Once camera 1 is down, camera 0's frames go out as they come, not a timeout late.
        let last = sets.last().unwrap();
        assert!(last.frames[1].is_none());
        assert_eq!(times(last)[0], Some(100.0 + 39.0 * 50.0));
    }

    #[test]
    fn v4l_pairing_emits_empty_sets_every_timeout_when_every_camera_is_down() {
        let (sets, stats) = run(&[], 2, 2100.0);
        // At 500, 1000, 1500 and 2000 ms.
        assert_eq!(sets.len(), 4);
        assert!(sets.iter().all(|s| s.frames.iter().all(Option::is_none)));
        assert!(
            (sets[0].time - (T0 + 0.5)).abs() < 2e-3,
            "{}",
            sets[0].time - T0
        );
        assert_eq!(stats.incomplete_sets, 4);
        assert_eq!(stats.last_skew_ms, 0.0);
    }

    #[test]
    fn v4l_pairing_never_reorders_late_or_repeated_frames() {
        let mut p = Pairer::new(2, 15.0 * MS, 500.0 * MS, T0);
        p.push(0, T0 + 0.100, 'a');
        p.push(1, T0 + 0.105, 'b');
        let set = p.next(T0 + 0.110).unwrap();
        assert!((set.time - (T0 + 0.100)).abs() < 1e-9);
        // Camera 1's clock going back, and a frame from before the last set: dropped.
        p.push(1, T0 + 0.105, 'c');
        p.push(0, T0 + 0.090, 'd');
        assert!(p.next(T0 + 0.120).is_none());
        assert_eq!(p.stats().dropped, 2);
        p.push(0, T0 + 0.133, 'e');
        p.push(1, T0 + 0.138, 'f');
        let set = p.next(T0 + 0.140).unwrap();
        let payload: Vec<char> = set.frames.iter().flatten().map(|f| f.1).collect();
        assert_eq!(payload, vec!['e', 'f']);
    }

    #[test]
    fn v4l_pairing_does_not_stall_when_cameras_never_agree() {
        // Two cameras at 30 fps half a period apart, so that every frame is 16.6 ms or more
        // from the other camera's, beyond the 15 ms tolerance: after the timeout a set goes
        // out with the newest frame and the other camera missing, instead of none.
        let mut frames = Vec::new();
        for k in 0..60 {
            let t = 100.0 + k as f64 * 33.3;
            frames.push((0, t, t + 2.0));
            frames.push((1, t + 16.6, t + 18.6));
        }
        let (sets, stats) = run(&frames, 2, 2200.0);
        assert!(!sets.is_empty());
        assert!(sets.iter().all(|s| s.frames.iter().any(Option::is_none)));
        assert!(stats.max_skew_ms <= 15.0);
        assert_never_twice_never_back(&sets);
    }

    #[test]
    fn v4l_pairing_with_jitter_keeps_its_promises() {
        // Three free-running cameras at slightly different rates with delivery jitter: every
        // set within the tolerance, no frame twice, sets in time order, and nothing lost
        // unaccounted for.
        let mut seed = 12345u64;
        let mut rand = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) as f64 / (1u64 << 31) as f64
        };
        let mut frames = Vec::new();
        for (c, period) in [(0, 33.3), (1, 33.5), (2, 16.6)] {
            let mut t = 50.0 + rand() * 10.0;
            while t < 3000.0 {
                frames.push((c, t, t + 3.0 + rand() * 20.0));
                t += period + (rand() - 0.5) * 2.0;
            }
        }
        let total = frames.len() as u64;
        let (sets, stats) = run(&frames, 3, 3600.0);
        assert_never_twice_never_back(&sets);
        for s in &sets {
            assert!(skew(s) <= 15.0 * MS + 1e-9, "skew {}", skew(s));
        }
        let emitted: u64 = sets
            .iter()
            .map(|s| s.frames.iter().flatten().count() as u64)
            .sum();
        assert_eq!(emitted + stats.dropped, total);
        assert!(sets.len() > 50, "{} sets", sets.len());
    }
}
