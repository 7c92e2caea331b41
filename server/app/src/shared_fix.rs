//! A Fix as the stream sends it to every client: serialised once when it is published, not once
//! per client. Only `age_s` (stamped at sending) and `sequence` (per connection) differ from one
//! client to the next, so the JSON is kept as the text around those two values, and a client's
//! message is that text with its own two numbers put in.

use digsight_guidance::fix::Fix;

/// Stand-ins written in place of the per-client values, then searched for in the text: a
/// subnormal no real age is and an odd u64 no frame count reaches, each with its key so that no
/// other field can be taken for it.
const AGE_STANDIN: f64 = 1.234_567_890_123_456_7e-300;
const SEQUENCE_STANDIN: u64 = 18_446_744_073_709_551_557;

/// The published Fix and its JSON, split where the per-client values go.
#[derive(Debug)]
pub struct SharedFix {
    pub fix: Fix,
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
    pub fn new(fix: Fix) -> Self {
        let text = Template::of(&fix);
        SharedFix { fix, text }
    }

    /// The Fix's JSON with this client's `age_s` and `sequence`: exactly what serialising the
    /// Fix with those two fields set gives. `None` if the template could not be made (then the
    /// caller serialises a stamped copy itself).
    pub fn json(&self, age_s: f64, sequence: u64) -> Option<String> {
        let t = self.text.as_ref()?;
        let age = serde_json::to_string(&age_s).ok()?;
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
        let age_key = format!("\"age_s\":{}", serde_json::to_string(&AGE_STANDIN).ok()?);
        let sequence_key = format!("\"sequence\":{SEQUENCE_STANDIN}");
        let age_at = unique(&text, &age_key)?;
        let sequence_at = unique(&text, &sequence_key)?;
        // Byte offsets of each value (after its key and colon) and their ends.
        let value = |at: usize, key: &str, name: &str| {
            let start = at + name.len() + 3;
            (start, at + key.len())
        };
        let age = value(age_at, &age_key, "age_s");
        let sequence = value(sequence_at, &sequence_key, "sequence");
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

    fn stamped(fix: &Fix, age_s: f64, sequence: u64) -> String {
        let mut f = fix.clone();
        f.age_s = age_s;
        f.sequence = sequence;
        serde_json::to_string(&f).unwrap()
    }

    #[test]
    fn each_client_gets_what_serialising_its_own_stamped_copy_gives() {
        let mut no_fix = Fix::no_fix(
            1_766_000_000.25,
            42,
            vec![Reason::new(
                ReasonCode::Stale,
                "\"age_s\":1 and \"sequence\":2 in a reason's text",
            )],
        );
        no_fix.bucket_angle_rad = Some(0.25);
        no_fix.cross_slope = Some(-0.0125);
        no_fix.rms_reprojection_px = Some(0.031);
        let shared = SharedFix::new(no_fix.clone());
        for (age, sequence) in [(0.0, 1), (0.0123, 7), (1e-9, u64::MAX), (3.5, 0)] {
            assert_eq!(
                shared.json(age, sequence).expect("a template"),
                stamped(&no_fix, age, sequence)
            );
        }
    }

    #[test]
    fn a_non_finite_age_is_written_as_serde_writes_it() {
        let fix = Fix::no_fix(10.0, 1, Vec::new());
        let shared = SharedFix::new(fix.clone());
        assert_eq!(
            shared.json(f64::NAN, 3).unwrap(),
            stamped(&fix, f64::NAN, 3)
        );
    }
}
