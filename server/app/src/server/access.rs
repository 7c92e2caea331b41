//! Who may do what (README, "Access"). Two secrets, both optional on the cab's own loopback:
//! the **viewer token** opens every read (views, stream, sessions, downloads, metrics) and the
//! **operator token** also opens the operator actions — every request that is not a read
//! (switching the design, deleting a session, changing a setting). Without an operator token
//! those actions are refused outright; without a viewer token reads are open, which `serve`
//! allows only on a loopback address.
//!
//! A token comes as `Authorization: Bearer …` (tools, scripts) or as the `digsight_token`
//! cookie that `/api/login` sets (browsers: a WebSocket cannot carry a header). A cookie is
//! sent by the browser on its own, so it only ever grants reads: an operator action needs the
//! header, which no other site can make a browser send (no cross-site request forgery).
//! Tokens are compared in constant time and never logged, echoed or recorded.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use axum::Json;
use axum::extract::{Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Redirect, Response};
use serde::Deserialize;
use subtle::ConstantTimeEq;

/// The cookie that carries a browser's token.
const COOKIE: &str = "digsight_token";
/// A browser's login lasts a long shift, then asks again.
const COOKIE_MAX_AGE_S: u64 = 16 * 3600;
/// Shorter tokens could be guessed; these are typed once or scanned from a QR code.
const MIN_TOKEN_LEN: usize = 16;
/// A wrong token costs the caller this long, so guessing is slow even for short tokens.
const FAILED_LOGIN_DELAY: Duration = Duration::from_millis(300);

/// A secret, kept out of `Debug` output so that it cannot reach a log by accident.
#[derive(Clone)]
pub struct Token(String);

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(…)")
    }
}

impl Token {
    /// Checks a token's shape; `source` names where it came from (never the token itself).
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
                "{source}: a token may hold only printable ASCII without spaces (it must fit in a header and a cookie)"
            ));
        }
        Ok(Token(text.to_string()))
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

    fn matches(&self, offered: &str) -> bool {
        self.0.as_bytes().ct_eq(offered.as_bytes()).into()
    }
}

/// What a request may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    Viewer,
    Operator,
}

/// The server's tokens and whether its cookies must be `Secure` (under TLS).
#[derive(Debug, Clone, Default)]
pub struct Access {
    pub operator: Option<Token>,
    pub viewer: Option<Token>,
    pub secure_cookies: bool,
}

impl Access {
    /// Whether anyone who can reach the server can read without a token.
    pub fn reads_open(&self) -> bool {
        self.viewer.is_none()
    }

    fn role_of(&self, token: &str) -> Option<Role> {
        // Both are compared, always, so the time taken says nothing about which one matched.
        let operator = self.operator.as_ref().is_some_and(|t| t.matches(token));
        let viewer = self.viewer.as_ref().is_some_and(|t| t.matches(token));
        if operator {
            Some(Role::Operator)
        } else if viewer {
            Some(Role::Viewer)
        } else {
            None
        }
    }

    /// The role the request's credentials give: the header's in full, the cookie's as a reader.
    fn granted(&self, headers: &HeaderMap) -> Option<Role> {
        let bearer = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .and_then(|t| self.role_of(t.trim()));
        let cookie = cookie_token(headers)
            .and_then(|t| self.role_of(t))
            .map(|_| Role::Viewer);
        bearer.max(cookie)
    }

    fn cookie(&self, token: &str, max_age_s: u64) -> String {
        let secure = if self.secure_cookies { "; Secure" } else { "" };
        format!("{COOKIE}={token}; Path=/; HttpOnly; SameSite=Strict; Max-Age={max_age_s}{secure}")
    }
}

fn cookie_token(headers: &HeaderMap) -> Option<&str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .find_map(|pair| pair.trim().strip_prefix(COOKIE)?.strip_prefix('='))
}

/// What a request needs: nothing for the login itself, its page and the liveness probe; a
/// reader for every read; the operator for everything else.
fn required(method: &Method, path: &str) -> Option<Role> {
    let public = path == "/api/health"
        || path == "/api/login"
        || path == "/api/logout"
        || path == "/login"
        || path.starts_with("/login/")
        || path.starts_with("/css/");
    if public {
        None
    } else if matches!(*method, Method::GET | Method::HEAD) {
        Some(Role::Viewer)
    } else {
        Some(Role::Operator)
    }
}

/// The middleware in front of every route.
pub async fn require(State(access): State<Arc<Access>>, request: Request, next: Next) -> Response {
    let path = request.uri().path();
    let Some(needed) = required(request.method(), path) else {
        return next.run(request).await;
    };
    let granted = access.granted(request.headers());
    let allowed = match needed {
        Role::Viewer => access.reads_open() || granted.is_some(),
        Role::Operator => access.operator.is_some() && granted == Some(Role::Operator),
    };
    if allowed {
        return next.run(request).await;
    }
    if needed == Role::Operator {
        let why = if access.operator.is_none() {
            "operator actions are disabled: this server was started without an operator token"
        } else {
            "this is an operator action: send the operator token as `Authorization: Bearer <token>`"
        };
        return refusal(StatusCode::FORBIDDEN, why);
    }
    let is_api = path.starts_with("/api/") || path == "/metrics";
    if is_api {
        let mut response = refusal(
            StatusCode::UNAUTHORIZED,
            "a viewer or operator token is needed: `Authorization: Bearer <token>`, or log in at /login/",
        );
        response
            .headers_mut()
            .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        response
    } else {
        // A browser opening a view is sent to the login page, and back here afterwards.
        let next = urlencode(request.uri().path_and_query().map_or("/", |p| p.as_str()));
        Redirect::to(&format!("/login/?next={next}")).into_response()
    }
}

fn refusal(status: StatusCode, message: &str) -> Response {
    (status, Json(serde_json::json!({ "error": message }))).into_response()
}

#[derive(Deserialize)]
pub struct LoginBody {
    token: String,
}

/// `POST /api/login` `{"token": …}`: sets the cookie if the token is the viewer's or the
/// operator's.
pub async fn login(State(access): State<Arc<Access>>, Json(body): Json<LoginBody>) -> Response {
    match access.role_of(body.token.trim()) {
        Some(role) => logged_in(&access, body.token.trim(), role, None),
        None => failed_login().await,
    }
}

#[derive(Deserialize)]
pub struct LinkQuery {
    token: Option<String>,
    next: Option<String>,
}

/// `GET /api/login?token=…&next=/supervisor/`: the link a QR code on the tablet's mount holds.
/// The cookie is set and the browser sent on, so the token does not stay in the address bar.
pub async fn login_link(
    State(access): State<Arc<Access>>,
    Query(query): Query<LinkQuery>,
) -> Response {
    let Some(token) = query.token.as_deref().map(str::trim) else {
        return Redirect::to("/login/").into_response();
    };
    match access.role_of(token) {
        Some(role) => logged_in(&access, token, role, Some(safe_next(query.next.as_deref()))),
        None => failed_login().await,
    }
}

/// `POST /api/logout`: forgets the browser's cookie.
pub async fn logout(State(access): State<Arc<Access>>) -> Response {
    let mut response = StatusCode::NO_CONTENT.into_response();
    if let Ok(v) = HeaderValue::from_str(&access.cookie("", 0)) {
        response.headers_mut().insert(header::SET_COOKIE, v);
    }
    response
}

fn logged_in(access: &Access, token: &str, role: Role, redirect: Option<&str>) -> Response {
    let role = match role {
        Role::Viewer => "viewer",
        Role::Operator => "operator",
    };
    let mut response = match redirect {
        Some(to) => Redirect::to(to).into_response(),
        None => Json(serde_json::json!({ "role": role })).into_response(),
    };
    if let Ok(v) = HeaderValue::from_str(&access.cookie(token, COOKIE_MAX_AGE_S)) {
        response.headers_mut().insert(header::SET_COOKIE, v);
    }
    response
}

async fn failed_login() -> Response {
    tokio::time::sleep(FAILED_LOGIN_DELAY).await;
    refusal(
        StatusCode::UNAUTHORIZED,
        "that token is not valid on this server",
    )
}

/// Only a path of this server: `//host` or `https://…` would make the login an open redirect.
fn safe_next(next: Option<&str>) -> &str {
    match next {
        Some(n) if n.starts_with('/') && !n.starts_with("//") && !n.contains('\\') => n,
        _ => "/",
    }
}

fn urlencode(s: &str) -> String {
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

    fn access() -> Access {
        Access {
            operator: Some(Token::new("operator-token-0123456789", "test").unwrap()),
            viewer: Some(Token::new("viewer-token-0123456789", "test").unwrap()),
            secure_cookies: false,
        }
    }

    fn headers(pairs: &[(header::HeaderName, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.append(k.clone(), HeaderValue::from_str(v).unwrap());
        }
        h
    }

    #[test]
    fn a_cookie_never_grants_an_operator_action() {
        let a = access();
        let by_cookie = headers(&[(
            header::COOKIE,
            "x=1; digsight_token=operator-token-0123456789",
        )]);
        assert_eq!(a.granted(&by_cookie), Some(Role::Viewer));
        let by_header = headers(&[(header::AUTHORIZATION, "Bearer operator-token-0123456789")]);
        assert_eq!(a.granted(&by_header), Some(Role::Operator));
        let viewer = headers(&[(header::AUTHORIZATION, "Bearer viewer-token-0123456789")]);
        assert_eq!(a.granted(&viewer), Some(Role::Viewer));
        let wrong = headers(&[(header::AUTHORIZATION, "Bearer viewer-token-012345678")]);
        assert_eq!(a.granted(&wrong), None);
    }

    #[test]
    fn reads_need_a_viewer_and_everything_else_the_operator() {
        assert_eq!(required(&Method::GET, "/api/stream"), Some(Role::Viewer));
        assert_eq!(required(&Method::GET, "/supervisor/"), Some(Role::Viewer));
        assert_eq!(
            required(&Method::POST, "/api/design/active"),
            Some(Role::Operator)
        );
        assert_eq!(
            required(&Method::DELETE, "/api/sessions/x"),
            Some(Role::Operator)
        );
        assert_eq!(
            required(&Method::PUT, "/api/anything-new"),
            Some(Role::Operator)
        );
        assert_eq!(required(&Method::GET, "/api/health"), None);
        assert_eq!(required(&Method::POST, "/api/login"), None);
        assert_eq!(required(&Method::GET, "/login/"), None);
    }

    #[test]
    fn a_short_or_spaced_token_is_refused_without_being_echoed() {
        let short = Token::new("abc", "--viewer-token-file t").unwrap_err();
        assert!(short.contains("--viewer-token-file t") && !short.contains("abc"));
        let spaced = Token::new("0123456789 abcdefgh", "env").unwrap_err();
        assert!(!spaced.contains("0123456789"));
        assert_eq!(format!("{:?}", access().operator), "Some(Token(…))");
    }

    #[test]
    fn the_login_goes_back_only_to_this_server() {
        assert_eq!(safe_next(Some("/supervisor/")), "/supervisor/");
        assert_eq!(safe_next(Some("//evil.example/")), "/");
        assert_eq!(safe_next(Some("https://evil.example/")), "/");
        assert_eq!(safe_next(Some("/\\evil.example")), "/");
        assert_eq!(safe_next(None), "/");
        assert_eq!(urlencode("/review/?id=a b&x"), "/review/%3Fid%3Da%20b%26x");
    }
}
