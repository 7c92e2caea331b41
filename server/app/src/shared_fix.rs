//! A Fix as the stream sends it to every client: serialised once when it is published, not once
//! per client. Only `age_s` (stamped at sending) and `sequence` (per connection) differ from one
//! client to the next, so the JSON is kept as the text around those two values, and a client's
//! message is that text with its own two numbers put in.

use std::sync::Arc;

use digsight_guidance::fix::Fix;

/// Stand-ins written in place of the per-client values, then searched for in the text: a
/// subnormal no real age is and an odd u64 no frame count reaches, each with its key so that no
/// other field can be taken for it.
const AGE_STANDIN: f64 = 1.234_567_890_123_456_7e-300;
const SEQUENCE_STANDIN: u64 = 18_446_744_073_709_551_557;

/// The published Fix (the same one the visualiser logs) and its JSON, split where the
/// per-client values go.
#[derive(Debug)]
pub struct SharedFix {
    pub fix: Arc<Fix>,
    text: Option<Template>,
}

/// The JSON as `parts[0] <first value> parts[1] <second value> parts[2]`.
#[derive(Debug)]
struct Template {
    parts: [String; 3],
    /// Whether `age_s` comes before `sequence` (the Fix's field order, but not assumed).
    age_first: bool,
}

impl SharedFix {
    pub fn new(fix: Arc<Fix>) -> Self {
        let text = Template::of(&fix);
        SharedFix { fix, text }
    }

    /// The Fix's JSON as sent at `now` to a client as its message `sequence`: exactly what
    /// [`Fix::stamp`] and serialising give for a Fix that is not stale. `None` if the template
    /// could not be made (then the caller stamps and serialises a copy itself).
    pub fn json(&self, now: f64, sequence: u64) -> Option<String> {
        let t = self.text.as_ref()?;
        let age = serde_json::to_string(&(now - self.fix.time)).ok()?;
        let sequence = sequence.to_string();
        let (first, second) = if t.age_first {
            (age, sequence)
        } else {
            (sequence, age)
        };
        let [a, b, c] = &t.parts;
        let mut out = String::with_capacity(a.len() + b.len() + c.len() + 40);
        for piece in [a, &first, b, &second, c] {
            out.push_str(piece);
        }
        Some(out)
    }
}

impl Template {
    fn of(fix: &Fix) -> Option<Template> {
        let mut marked = fix.clone();
        marked.age_s = AGE_STANDIN;
        marked.sequence = SEQUENCE_STANDIN;
        let text = serde_json::to_string(&marked).ok()?;
        let age = Self::value_at(
            &text,
            "\"age_s\":",
            &serde_json::to_string(&AGE_STANDIN).ok()?,
        )?;
        let sequence = Self::value_at(&text, "\"sequence\":", &SEQUENCE_STANDIN.to_string())?;
        let age_first = age.0 < sequence.0;
        let (first, second) = if age_first {
            (age, sequence)
        } else {
            (sequence, age)
        };
        Some(Template {
            parts: [
                text[..first.0].to_string(),
                text[first.1..second.0].to_string(),
                text[second.1..].to_string(),
            ],
            age_first,
        })
    }

    /// The byte range of `value` in `text` where it follows `key`, if `key` + `value` occurs
    /// exactly once.
    fn value_at(text: &str, key: &str, value: &str) -> Option<(usize, usize)> {
        let at = unique(text, &format!("{key}{value}"))? + key.len();
        Some((at, at + value.len()))
    }
}

/// Where `needle` occurs in `text`, if it occurs exactly once.
fn unique(text: &str, needle: &str) -> Option<usize> {
    let at = text.find(needle)?;
    text[at + 1..].find(needle).is_none().then_some(at)
}

#[cfg(test)]
mod tests {
    use super::*;
    use digsight_guidance::fix::{Reason, ReasonCode};

    /// What the stream sent before: a stamped copy, serialised.
    fn stamped(fix: &Fix, now: f64, sequence: u64) -> String {
        let mut f = fix.clone();
        f.stamp(now, sequence, f64::INFINITY);
        serde_json::to_string(&f).unwrap()
    }

    #[test]
    fn each_client_gets_what_serialising_its_own_stamped_copy_gives() {
        let mut fix = Fix::no_fix(
            1_766_000_000.25,
            42,
            vec![Reason::new(
                ReasonCode::Stale,
                "\"age_s\":1 and \"sequence\":2 in a reason's text",
            )],
        );
        fix.bucket_angle_rad = Some(0.25);
        fix.cross_slope = Some(-0.0125);
        fix.rms_reprojection_px = Some(0.031);
        let shared = SharedFix::new(Arc::new(fix.clone()));
        for (after, sequence) in [(0.0, 1), (0.0123, 7), (1e-9, u64::MAX), (3.5, 0)] {
            let now = fix.time + after;
            assert_eq!(
                shared.json(now, sequence).expect("a template"),
                stamped(&fix, now, sequence)
            );
        }
    }
}
