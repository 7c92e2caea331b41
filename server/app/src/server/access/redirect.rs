//! Where a login sends the browser next: only one of this server's views, never a place a link
//! could choose. A check by prefix (`starts_with('/')`) is not enough: browsers strip tabs and
//! newlines from a `Location`, so `/\t/evil.example/` becomes `//evil.example/` — another site.

/// The views a login may go back to (the paths `web/` serves them at).
const VIEWS: [&str; 3] = ["/", "/supervisor/", "/review/"];

/// `next` if it is a view of this server with a plain query (the review view's `?session=…`),
/// else `/`. What comes back is safe as a `Location` header as it stands.
pub fn safe_next(next: Option<&str>) -> String {
    let Some(next) = next else {
        return "/".into();
    };
    let (path, query) = next.split_once('?').unwrap_or((next, ""));
    let plain_query = query
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"-_.~=&%+".contains(&b));
    if VIEWS.contains(&path) && plain_query {
        next.to_string()
    } else {
        "/".into()
    }
}

/// Percent-encodes all but unreserved characters and `/`: a path and query as one parameter.
pub fn urlencode(s: &str) -> String {
    s.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' | b'/' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_login_goes_back_only_to_a_view_of_this_server() {
        assert_eq!(safe_next(Some("/supervisor/")), "/supervisor/");
        assert_eq!(
            safe_next(Some("/review/?session=20261213T120000Z")),
            "/review/?session=20261213T120000Z"
        );
        assert_eq!(safe_next(None), "/");
        for evil in [
            "//evil.example/",
            "https://evil.example/",
            "/\\evil.example",
            "/\t/evil.example/",
            "/\n/evil.example/",
            "/\r/evil.example/",
            "/\0/evil.example/",
            "/%09/evil.example/",
            "/ /evil.example/",
            "/é",
            "/review/?session=\r\nSet-Cookie: x=1",
            "/review/?a=<script>",
            "/api/sessions/x/export.tar.gz",
            "/supervisor/../..//evil.example",
            "",
        ] {
            assert_eq!(safe_next(Some(evil)), "/", "{evil:?}");
        }
        assert_eq!(urlencode("/review/?id=a b&x"), "/review/%3Fid%3Da%20b%26x");
    }
}
