//! A token: the secret a viewer or the operator shows. Checked for shape and strength when the
//! server starts, compared in constant time, never printed.

use std::path::Path;

use subtle::ConstantTimeEq;

/// Shorter tokens could be guessed; these are typed once or scanned from a QR code.
const MIN_TOKEN_LEN: usize = 16;
/// A token with fewer different characters is a pattern, not a secret (`aaaa…`, `abab…`). A
/// random 16-character hex token has fewer than 6 about once in 50,000 draws.
const MIN_DISTINCT: usize = 6;

/// A secret, kept out of `Debug` output so that it cannot reach a log by accident.
#[derive(Clone)]
pub struct Token(String);

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(…)")
    }
}

impl Token {
    /// Checks a token's shape and strength; `source` names where it came from (never the
    /// token itself, which no message repeats).
    pub fn new(text: &str, source: &str) -> Result<Token, String> {
        let text = text.trim();
        if text.len() < MIN_TOKEN_LEN {
            return Err(format!(
                "{source}: a token needs at least {MIN_TOKEN_LEN} characters (it has {})",
                text.len()
            ));
        }
        if !text.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(format!(
                "{source}: a token may hold only printable ASCII without spaces (it must fit in a header)"
            ));
        }
        weakness(text.as_bytes()).map_or(Ok(Token(text.to_string())), |why| {
            Err(format!(
                "{source}: the token is too easy to guess: {why}; make one with `openssl rand -hex 16`"
            ))
        })
    }

    /// Reads a token from a file (its first line), e.g. one only the service's user can read.
    pub fn from_file(path: &Path) -> Result<Token, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("{}: cannot read the token file: {e}", path.display()))?;
        let line = text.lines().next().unwrap_or("");
        Token::new(line, &path.display().to_string())
    }

    pub fn same_as(&self, other: &Token) -> bool {
        self.matches(&other.0)
    }

    pub(super) fn matches(&self, offered: &str) -> bool {
        self.0.as_bytes().ct_eq(offered.as_bytes()).into()
    }
}

/// Why a token of acceptable length is still weak, if it is: too few different characters, one
/// short unit repeated (`abcdefabcdef…`), or a run of evenly spaced characters (`abcdefgh…`).
fn weakness(token: &[u8]) -> Option<String> {
    let mut seen = [false; 256];
    for &b in token {
        seen[usize::from(b)] = true;
    }
    let distinct = seen.iter().filter(|&&s| s).count();
    if distinct < MIN_DISTINCT {
        return Some(format!(
            "it has {distinct} different characters (at least {MIN_DISTINCT} are needed)"
        ));
    }
    let repeats = |unit: usize| (unit..token.len()).all(|i| token[i] == token[i % unit]);
    if let Some(unit) = (1..=token.len() / 2).find(|&u| repeats(u)) {
        return Some(format!("it repeats its first {unit} characters"));
    }
    let step = i16::from(token[1]) - i16::from(token[0]);
    if token
        .windows(2)
        .all(|w| i16::from(w[1]) - i16::from(w[0]) == step)
    {
        return Some("it is a run of evenly spaced characters".into());
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_spaced_and_patterned_tokens_are_refused_without_being_echoed() {
        let short = Token::new("abc", "--viewer-token-file t").unwrap_err();
        assert!(short.contains("--viewer-token-file t") && !short.contains("abc"));
        let spaced = Token::new("0123456789 abcdefgh", "env").unwrap_err();
        assert!(!spaced.contains("0123456789"));
        for weak in [
            "aaaaaaaaaaaaaaaa",
            "abababababababababab",
            "abcdefgabcdefgabcdefg",
            "abcdefghabcdefgh",
            "abcdefghijklmnopqrst",
            "0123456789:;<=>?",
        ] {
            let e = Token::new(weak, "env").unwrap_err();
            assert!(
                e.contains("too easy to guess") && !e.contains(weak),
                "{weak}: {e}"
            );
        }
        assert_eq!(
            format!("{:?}", Token::new("7d1f0c2a9b8e4f65e0", "t").unwrap()),
            "Token(…)"
        );
    }

    #[test]
    fn random_tokens_pass() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(14);
        // Random hex tokens of 16 characters (64 bits): the rule must (all but never) refuse
        // them, or `openssl rand -hex 8` would fail for no reason a user could see.
        for _ in 0..10_000 {
            let token: String = (0..16)
                .map(|_| char::from_digit(rng.random_range(0..16), 16).unwrap_or('0'))
                .collect();
            assert!(Token::new(&token, "t").is_ok(), "{token}");
        }
        for token in [
            "test-operator-7d1f0c2a9b8e4f65",
            "test-viewer-3e9a6b1c0d2f7a48",
            "0f3c9a71d2e84b5a6c1d09e7f3b2a845",
        ] {
            assert!(Token::new(token, "t").is_ok(), "{token}");
        }
    }
}
