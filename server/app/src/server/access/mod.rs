//! Who may do what (README, "Access"). Two secrets, both optional on the cab's own loopback:
//! the **viewer token** opens every read (views, stream, sessions, downloads, metrics) and the
//! **operator token** also opens the operator actions — every request that is not a read
//! (switching the design, deleting a session, changing a setting). Without an operator token
//! those actions are refused outright; without a viewer token reads are open, which `serve`
//! allows only on a loopback address.
//!
//! A token comes as `Authorization: Bearer …` (tools, scripts); a browser trades it at
//! `/api/login` for a login id in the `digsight_login` cookie (`logins`: the cookie never holds
//! the token). A cookie is sent by the browser on its own, so it only ever grants reads: an
//! operator action needs the header, which no other site can make a browser send (no
//! cross-site request forgery). The server answers only to its own names and its WebSockets
//! only to its own pages (`origin`); wrong credentials are slowed, logged and, repeated, refused
//! (`strikes`); a login goes back only to a view (`redirect`). Tokens are compared in constant
//! time and never logged, echoed or recorded.

mod logins;
mod origin;
mod redirect;
mod strikes;
mod token;

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;

use axum::Json;
use axum::extract::{Extension, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Redirect, Response};
use serde::Deserialize;

pub use origin::ServerNames;
use redirect::{safe_next, urlencode};
pub use strikes::Strikes;
pub use token::Token;

/// The cookie that carries a browser's login id.
const COOKIE: &str = "digsight_login";
/// The cookie earlier versions kept the token itself in: cleared wherever it is seen.
const OLD_COOKIE: &str = "digsight_token";

/// What a request may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    Viewer,
    Operator,
}

/// The peer's address of a connection, put on each of its requests by the listener.
#[derive(Debug, Clone, Copy)]
pub struct PeerAddr(pub SocketAddr);

/// Who is calling, as the access check found it; on every request's extensions.
#[derive(Debug, Clone, Copy)]
pub struct Caller {
    pub client: IpAddr,
    /// Showed the operator's token (in the header, or by logging in with it): the operator's
    /// own streams use capacity that viewers cannot take.
    pub operator: bool,
}

/// The server's tokens, its names, its browsers' logins and the wrong credentials it has seen.
#[derive(Debug, Default)]
pub struct Access {
    pub operator: Option<Token>,
    pub viewer: Option<Token>,
    /// Cookies `Secure` and WebSocket origins `https://` (under TLS).
    pub tls: bool,
    pub names: ServerNames,
    logins: logins::Logins,
    pub strikes: Strikes,
}

/// A credential as shown: none, one that holds, or a wrong one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Shown {
    Nothing,
    Good(Role),
    Wrong,
}

impl Shown {
    fn role(self) -> Option<Role> {
        match self {
            Shown::Good(r) => Some(r),
            _ => None,
        }
    }
}

/// The request's header and cookie credentials.
#[derive(Debug, Clone, Copy)]
struct Credentials {
    bearer: Shown,
    cookie: Shown,
}

impl Credentials {
    fn offered(self) -> bool {
        self.bearer != Shown::Nothing || self.cookie != Shown::Nothing
    }

    /// The role they give: the header's in full, the cookie's as a reader.
    fn granted(self) -> Option<Role> {
        let cookie = self.cookie.role().map(|_| Role::Viewer);
        self.bearer.role().max(cookie)
    }

    fn operator(self) -> bool {
        self.bearer.role() == Some(Role::Operator) || self.cookie.role() == Some(Role::Operator)
    }
}

impl Access {
    pub fn new(operator: Option<Token>, viewer: Option<Token>, names: ServerNames) -> Access {
        Access {
            operator,
            viewer,
            names,
            ..Access::default()
        }
    }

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

    fn credentials(&self, headers: &HeaderMap) -> Credentials {
        if self.operator.is_none() && self.viewer.is_none() {
            // Nothing to guess and nothing to grant: a tool's habitual header is no offence.
            return Credentials {
                bearer: Shown::Nothing,
                cookie: Shown::Nothing,
            };
        }
        let bearer = match headers
            .get(header::AUTHORIZATION)
            .map(|v| v.to_str().ok().and_then(|v| v.strip_prefix("Bearer ")))
        {
            None => Shown::Nothing,
            Some(token) => token
                .and_then(|t| self.role_of(t.trim()))
                .map_or(Shown::Wrong, Shown::Good),
        };
        let cookie = match cookie_value(headers, COOKIE) {
            None => Shown::Nothing,
            Some(id) => self.logins.role_of(id).map_or(Shown::Wrong, Shown::Good),
        };
        Credentials { bearer, cookie }
    }

    fn cookie(&self, name: &str, value: &str, max_age_s: u64) -> HeaderValue {
        let secure = if self.tls { "; Secure" } else { "" };
        let text = format!(
            "{name}={value}; Path=/; HttpOnly; SameSite=Strict; Max-Age={max_age_s}{secure}"
        );
        // The value is hex or empty: always a valid header.
        HeaderValue::from_str(&text).unwrap_or(HeaderValue::from_static(""))
    }

    /// The Host and, on a WebSocket, the Origin checks (`origin`); the refusal if one fails.
    fn misdirected(&self, headers: &HeaderMap) -> Option<Response> {
        let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
        if let Some(host) = host
            && !self.names.answers_to(host)
        {
            return Some(refusal(
                StatusCode::MISDIRECTED_REQUEST,
                "this server does not answer to that name: use its address, or start it with \
                 --server-name NAME",
            ));
        }
        let websocket = headers
            .get(header::UPGRADE)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|v| v.eq_ignore_ascii_case("websocket"));
        let origin = headers
            .get(header::ORIGIN)
            .map(|o| o.to_str().unwrap_or(""));
        match (websocket, origin) {
            (true, Some(origin)) if !origin::same_origin(origin, host.unwrap_or(""), self.tls) => {
                Some(refusal(
                    StatusCode::FORBIDDEN,
                    "a WebSocket of this server may be opened only by its own pages",
                ))
            }
            _ => None,
        }
    }
}

fn cookie_value<'a>(headers: &'a HeaderMap, name: &str) -> Option<&'a str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .find_map(|pair| pair.trim().strip_prefix(name)?.strip_prefix('='))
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

fn client_of(request: &Request) -> IpAddr {
    request
        .extensions()
        .get::<PeerAddr>()
        .map_or(IpAddr::V4(Ipv4Addr::UNSPECIFIED), |p| p.0.ip())
}

/// The middleware in front of every route.
pub async fn require(
    State(access): State<Arc<Access>>,
    mut request: Request,
    next: Next,
) -> Response {
    if let Some(refused) = access.misdirected(request.headers()) {
        return refused;
    }
    let client = client_of(&request);
    let needed = required(request.method(), request.uri().path());
    let credentials = access.credentials(request.headers());
    request.extensions_mut().insert(Caller {
        client,
        operator: credentials.operator(),
    });
    let Some(needed) = needed else {
        return next.run(request).await;
    };
    if credentials.offered()
        && let Some(wait) = access.strikes.blocked(client)
    {
        return too_many(wait);
    }
    let stale_cookie = credentials.cookie == Shown::Wrong;
    if credentials.bearer == Shown::Wrong || stale_cookie {
        let how = if credentials.bearer == Shown::Wrong {
            "Authorization header"
        } else {
            "cookie"
        };
        access.strikes.strike(client, how);
        tokio::time::sleep(strikes::FAILURE_DELAY).await;
    }
    let mut response = if credentials.bearer == Shown::Wrong {
        unauthorized(request.uri().path(), request.uri().path_and_query())
    } else {
        decide(&access, needed, credentials, request, next).await
    };
    if stale_cookie {
        // A login the server no longer knows (it restarted, or the login lapsed): forgotten,
        // so the browser stops offering it.
        response
            .headers_mut()
            .append(header::SET_COOKIE, access.cookie(COOKIE, "", 0));
    }
    response
}

/// Lets the request through, or refuses it, by the role it needs and the one it has.
async fn decide(
    access: &Access,
    needed: Role,
    credentials: Credentials,
    request: Request,
    next: Next,
) -> Response {
    let granted = credentials.granted();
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
    unauthorized(request.uri().path(), request.uri().path_and_query())
}

/// 401 for the API; for a view, the login page, which comes back here afterwards.
fn unauthorized(path: &str, path_and_query: Option<&axum::http::uri::PathAndQuery>) -> Response {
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
        let next = urlencode(path_and_query.map_or("/", |p| p.as_str()));
        Redirect::to(&format!("/login/?next={next}")).into_response()
    }
}

fn refusal(status: StatusCode, message: &str) -> Response {
    (status, Json(serde_json::json!({ "error": message }))).into_response()
}

fn too_many(wait: std::time::Duration) -> Response {
    let seconds = wait.as_secs().max(1);
    let mut response = refusal(
        StatusCode::TOO_MANY_REQUESTS,
        &format!("too many wrong tokens from this address: try again in {seconds} s"),
    );
    if let Ok(v) = HeaderValue::from_str(&seconds.to_string()) {
        response.headers_mut().insert(header::RETRY_AFTER, v);
    }
    response
}

#[derive(Deserialize)]
pub struct LoginBody {
    token: String,
}

/// `POST /api/login` `{"token": …}`: opens a login if the token is the viewer's or the
/// operator's.
pub async fn login(
    State(access): State<Arc<Access>>,
    Extension(caller): Extension<Caller>,
    Json(body): Json<LoginBody>,
) -> Response {
    match checked_login(&access, caller.client, body.token.trim()).await {
        Ok(role) => logged_in(&access, role, None),
        Err(refused) => refused,
    }
}

#[derive(Deserialize)]
pub struct LinkQuery {
    token: Option<String>,
    next: Option<String>,
}

/// `GET /api/login?token=…&next=/supervisor/`: the link a QR code on the tablet's mount holds.
/// The login is opened and the browser sent on, so the token does not stay in the address bar.
pub async fn login_link(
    State(access): State<Arc<Access>>,
    Extension(caller): Extension<Caller>,
    Query(query): Query<LinkQuery>,
) -> Response {
    let Some(token) = query.token.as_deref().map(str::trim) else {
        return Redirect::to("/login/").into_response();
    };
    match checked_login(&access, caller.client, token).await {
        Ok(role) => logged_in(&access, role, Some(&safe_next(query.next.as_deref()))),
        Err(refused) => refused,
    }
}

/// The role a login token gives, or the refusal (blocked, or wrong: counted and slowed).
async fn checked_login(access: &Access, client: IpAddr, token: &str) -> Result<Role, Response> {
    if let Some(wait) = access.strikes.blocked(client) {
        return Err(too_many(wait));
    }
    match access.role_of(token) {
        Some(role) => Ok(role),
        None => {
            access.strikes.strike(client, "login");
            tokio::time::sleep(strikes::FAILURE_DELAY).await;
            Err(refusal(
                StatusCode::UNAUTHORIZED,
                "that token is not valid on this server",
            ))
        }
    }
}

/// `POST /api/logout`: ends the browser's login and forgets its cookie.
pub async fn logout(State(access): State<Arc<Access>>, headers: HeaderMap) -> Response {
    if let Some(id) = cookie_value(&headers, COOKIE) {
        access.logins.close(id);
    }
    let mut response = StatusCode::NO_CONTENT.into_response();
    response
        .headers_mut()
        .append(header::SET_COOKIE, access.cookie(COOKIE, "", 0));
    response
}

fn logged_in(access: &Access, role: Role, redirect: Option<&str>) -> Response {
    let id = access.logins.open(role);
    let name = match role {
        Role::Viewer => "viewer",
        Role::Operator => "operator",
    };
    let mut response = match redirect {
        Some(to) => Redirect::to(to).into_response(),
        None => Json(serde_json::json!({ "role": name })).into_response(),
    };
    let max_age = logins::LOGIN_LIFETIME.as_secs();
    let headers = response.headers_mut();
    headers.append(header::SET_COOKIE, access.cookie(COOKIE, &id, max_age));
    headers.append(header::SET_COOKIE, access.cookie(OLD_COOKIE, "", 0));
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    fn access() -> Access {
        Access::new(
            Some(Token::new("operator-token-7d1f0c2a9b", "test").unwrap()),
            Some(Token::new("viewer-token-3e9a6b1c0d", "test").unwrap()),
            ServerNames::default(),
        )
    }

    fn headers(pairs: &[(header::HeaderName, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.append(k.clone(), HeaderValue::from_str(v).unwrap());
        }
        h
    }

    #[test]
    fn a_cookie_holds_a_login_and_never_grants_an_operator_action() {
        let a = access();
        let id = a.logins.open(Role::Operator);
        let by_cookie = headers(&[(header::COOKIE, &format!("x=1; digsight_login={id}"))]);
        let c = a.credentials(&by_cookie);
        assert_eq!(c.granted(), Some(Role::Viewer));
        assert!(
            c.operator(),
            "an operator's login still uses the operator's capacity"
        );
        let token_as_cookie =
            headers(&[(header::COOKIE, "digsight_login=operator-token-7d1f0c2a9b")]);
        assert_eq!(a.credentials(&token_as_cookie).cookie, Shown::Wrong);
        let by_header = headers(&[(header::AUTHORIZATION, "Bearer operator-token-7d1f0c2a9b")]);
        assert_eq!(a.credentials(&by_header).granted(), Some(Role::Operator));
        let viewer = headers(&[(header::AUTHORIZATION, "Bearer viewer-token-3e9a6b1c0d")]);
        let v = a.credentials(&viewer);
        assert_eq!((v.granted(), v.operator()), (Some(Role::Viewer), false));
        let wrong = headers(&[(header::AUTHORIZATION, "Bearer viewer-token-3e9a6b1c0")]);
        assert_eq!(a.credentials(&wrong).bearer, Shown::Wrong);
        let basic = headers(&[(header::AUTHORIZATION, "Basic dXNlcjpwYXNz")]);
        assert_eq!(a.credentials(&basic).bearer, Shown::Wrong);
        assert!(!a.credentials(&HeaderMap::new()).offered());
        let open = Access::default();
        assert!(
            !open.credentials(&wrong).offered(),
            "a server without tokens ignores them"
        );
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
    fn foreign_names_and_foreign_websocket_origins_are_refused() {
        let a = access();
        let ok = headers(&[(header::HOST, "127.0.0.1:8080")]);
        assert!(a.misdirected(&ok).is_none());
        let rebound = headers(&[(header::HOST, "evil.example:8080")]);
        assert!(a.misdirected(&rebound).is_some());
        let ws = |origin: &str| {
            headers(&[
                (header::HOST, "127.0.0.1:8080"),
                (header::UPGRADE, "websocket"),
                (header::ORIGIN, origin),
            ])
        };
        assert!(a.misdirected(&ws("http://127.0.0.1:8080")).is_none());
        assert!(a.misdirected(&ws("http://evil.example")).is_some());
        // A plain GET with a foreign Origin is left to the browser's same-origin rule.
        let get = headers(&[
            (header::HOST, "127.0.0.1:8080"),
            (header::ORIGIN, "http://evil.example"),
        ]);
        assert!(a.misdirected(&get).is_none());
    }
}
