//! What protects the console in the operator's browser: the cross-site request check on
//! every state-changing request, and the security headers on every response.
//!
//! Cross-site requests: the session cookie is `SameSite=Strict`, so another *site* cannot
//! make the browser send it; but a page on the same host under another port (a different
//! origin, the same site) can. So every request other than GET/HEAD/OPTIONS whose `Origin`
//! (or, without one, `Referer`) is not the console's own origin (the `Host` it was sent to)
//! or one of `[oversight] allowed_origins` is refused with 403, signed in or not (this also
//! stops signing a victim's browser in from another page). A cookie-authenticated one that
//! carries neither header is refused too (browsers always send `Origin` on a POST). Scripts
//! send their token as `Authorization: Bearer`, which no other page can add, and need no
//! `Origin`.
//!
//! DNS rebinding: a console listening on loopback answers only requests sent to a loopback
//! `Host` (`localhost`, `127.x.x.x`, `[::1]`) or to one of `allowed_origins`; otherwise a web
//! page whose own name was made to resolve to 127.0.0.1 could read the mission (reads need
//! no sign-in). A request without `Host` (not from a browser) is let through.
//!
//! Headers: a Content-Security-Policy without inline or evaluated script (the console is
//! one bundled script file; inline `style` attributes are allowed, `<style>` elements are
//! not), frame denial (`frame-ancestors 'none'`, `X-Frame-Options: DENY`),
//! `X-Content-Type-Options: nosniff`, `Referrer-Policy: same-origin`, same-origin opener
//! and resource policies (another site cannot embed a clue's thumbnail), and
//! `Cache-Control: no-store` on the API (briefings and thumbnails stay out of the cache).

use std::sync::Arc;

use axum::Router;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderName, HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tower_http::set_header::SetResponseHeaderLayer;

use super::api::ApiError;
use super::auth::{self, Credential};

/// The console's Content-Security-Policy.
pub const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self'; \
     style-src-attr 'unsafe-inline'; img-src 'self' data: blob:; connect-src 'self'; \
     font-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; \
     frame-ancestors 'none'";

/// `scheme://host[:port]` in lower case, the scheme's default port left out; `None` for
/// anything else (a path, user info, another scheme, `null`).
pub fn parse_origin(s: &str) -> Option<String> {
    let s = s.trim().to_ascii_lowercase();
    let (scheme, rest) = s.split_once("://")?;
    let default = match scheme {
        "http" => ":80",
        "https" => ":443",
        _ => return None,
    };
    let rest = rest.strip_suffix('/').unwrap_or(rest);
    if rest.is_empty() || rest.contains(['/', '?', '#', '@', ' ']) {
        return None;
    }
    let authority = rest.strip_suffix(default).unwrap_or(rest);
    Some(format!("{scheme}://{authority}"))
}

/// `host[:port]` of an origin, a default port left out.
fn authority(origin: &str) -> &str {
    origin.split_once("://").map_or(origin, |(_, a)| a)
}

/// The origin of a `Referer` (the part before the path).
fn referer_origin(r: &str) -> Option<String> {
    let (scheme, rest) = r.split_once("://")?;
    let end = rest.find(['/', '?', '#']).unwrap_or(rest.len());
    parse_origin(&format!("{scheme}://{}", &rest[..end]))
}

/// The `Host` the request was sent to (HTTP/2: the URI's authority), lower case, without a
/// default port.
fn host(req: &Request) -> Option<String> {
    let h = req
        .headers()
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string)
        .or_else(|| req.uri().authority().map(|a| a.to_string()))?
        .to_ascii_lowercase();
    let h = h
        .strip_suffix(":80")
        .or_else(|| h.strip_suffix(":443"))
        .unwrap_or(&h);
    Some(h.to_string())
}

/// The origins allowed besides the console's own.
#[derive(Debug, Clone, Default)]
pub struct Origins(pub Vec<String>);

impl Origins {
    /// From `[oversight] allowed_origins` (validated already; bad ones are dropped).
    pub fn new(allowed: &[String]) -> Origins {
        Origins(allowed.iter().filter_map(|o| parse_origin(o)).collect())
    }
}

/// What the middleware checks against.
#[derive(Debug, Clone, Default)]
pub struct Policy {
    pub origins: Origins,
    /// Listening on loopback: only loopback `Host` names (or allowed origins) are served.
    pub loopback_only: bool,
}

/// Whether `host` (`name[:port]`, lower case) names this machine's loopback interface.
pub fn loopback_host(host: &str) -> bool {
    let name = match host.strip_prefix('[') {
        Some(rest) => rest.split(']').next().unwrap_or(""),
        None => match host.rsplit_once(':') {
            Some((n, p)) if p.chars().all(|c| c.is_ascii_digit()) => n,
            _ => host,
        },
    };
    name == "localhost"
        || name
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// Why a request is refused for the `Host` it was sent to, if it is.
pub fn foreign_host(host: Option<&str>, policy: &Policy) -> Option<String> {
    let h = host?;
    if !policy.loopback_only
        || loopback_host(h)
        || policy.origins.0.iter().any(|o| authority(o) == h)
    {
        return None;
    }
    Some(format!(
        "Host `{h}` is not this console (it listens on loopback); a name that resolves to \
         127.0.0.1 is not enough (list a proxy's origin in [oversight] allowed_origins)"
    ))
}

/// Why a state-changing request is refused as cross-site, if it is.
pub fn cross_site(
    method: &Method,
    headers: &HeaderMap,
    host: Option<&str>,
    allowed: &Origins,
) -> Option<String> {
    if matches!(
        *method,
        Method::GET | Method::HEAD | Method::OPTIONS | Method::TRACE
    ) {
        return None;
    }
    let header = |n: HeaderName| headers.get(n).and_then(|v| v.to_str().ok());
    let sent = header(header::ORIGIN)
        .map(|o| (o, parse_origin(o)))
        .or_else(|| header(header::REFERER).map(|r| (r, referer_origin(r))));
    match sent {
        Some((raw, parsed)) => {
            let ok = parsed.as_deref().is_some_and(|o| {
                host.is_some_and(|h| authority(o) == h) || allowed.0.iter().any(|a| a == o)
            });
            (!ok).then(|| {
                format!(
                    "cross-site request refused: it comes from `{raw}`, not from this console \
                     (another origin may be listed in [oversight] allowed_origins)"
                )
            })
        }
        None => {
            if let Some(site) = header(HeaderName::from_static("sec-fetch-site"))
                && !matches!(site, "same-origin" | "none")
            {
                return Some(format!(
                    "cross-site request refused (Sec-Fetch-Site: {site})"
                ));
            }
            matches!(auth::credential(headers), Some((_, Credential::Cookie))).then(|| {
                "a change made with the session cookie needs an Origin or Referer header; \
                 scripts send the token as Authorization: Bearer"
                    .to_string()
            })
        }
    }
}

/// Middleware: refuses requests to a foreign `Host` on a loopback console, and cross-site
/// state-changing requests, with 403.
pub async fn csrf(State(policy): State<Arc<Policy>>, req: Request, next: Next) -> Response {
    let host = host(&req);
    let refused = foreign_host(host.as_deref(), &policy).or_else(|| {
        cross_site(
            req.method(),
            req.headers(),
            host.as_deref(),
            &policy.origins,
        )
    });
    if let Some(why) = refused {
        tracing::warn!(method = %req.method(), path = %req.uri().path(), %why, "oversight: refused");
        return ApiError(StatusCode::FORBIDDEN, why).into_response();
    }
    next.run(req).await
}

/// The security headers on every response of `router`, and the host and cross-site checks.
pub fn protect(router: Router, policy: Policy) -> Router {
    let h = |v: &'static str| HeaderValue::from_static(v);
    router
        .layer(axum::middleware::from_fn_with_state(Arc::new(policy), csrf))
        .layer(SetResponseHeaderLayer::overriding(
            header::CONTENT_SECURITY_POLICY,
            h(CSP),
        ))
        .layer(SetResponseHeaderLayer::overriding(
            header::X_FRAME_OPTIONS,
            h("DENY"),
        ))
        .layer(SetResponseHeaderLayer::overriding(
            header::X_CONTENT_TYPE_OPTIONS,
            h("nosniff"),
        ))
        .layer(SetResponseHeaderLayer::overriding(
            header::REFERRER_POLICY,
            h("same-origin"),
        ))
        .layer(SetResponseHeaderLayer::overriding(
            HeaderName::from_static("cross-origin-opener-policy"),
            h("same-origin"),
        ))
        .layer(SetResponseHeaderLayer::overriding(
            HeaderName::from_static("cross-origin-resource-policy"),
            h("same-origin"),
        ))
        .layer(SetResponseHeaderLayer::overriding(
            HeaderName::from_static("permissions-policy"),
            h("camera=(), microphone=(), geolocation=()"),
        ))
}

/// `Cache-Control: no-store` for the API's answers (a layer for its routes).
pub fn no_store() -> SetResponseHeaderLayer<HeaderValue> {
    SetResponseHeaderLayer::overriding(header::CACHE_CONTROL, HeaderValue::from_static("no-store"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(pairs: &[(&str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.append(
                HeaderName::from_bytes(k.as_bytes()).unwrap(),
                v.parse().unwrap(),
            );
        }
        h
    }

    #[test]
    fn origins_parse_to_scheme_and_authority() {
        assert_eq!(
            parse_origin("HTTP://127.0.0.1:8080").as_deref(),
            Some("http://127.0.0.1:8080")
        );
        assert_eq!(
            parse_origin("https://sar.example:443/").as_deref(),
            Some("https://sar.example")
        );
        assert_eq!(parse_origin("null"), None);
        assert_eq!(parse_origin("https://a.example/x"), None);
        assert_eq!(parse_origin("ftp://a.example"), None);
        assert_eq!(
            referer_origin("http://127.0.0.1:8080/index.html?x").as_deref(),
            Some("http://127.0.0.1:8080")
        );
    }

    #[test]
    fn a_loopback_console_answers_loopback_host_names_only() {
        for h in [
            "127.0.0.1:8080",
            "localhost:8080",
            "localhost",
            "[::1]:8080",
            "127.0.0.2",
        ] {
            assert!(loopback_host(h), "{h}");
        }
        for h in [
            "evil.example:8080",
            "10.0.0.5:8080",
            "localhost.evil.example",
            "[2001:db8::1]:80",
        ] {
            assert!(!loopback_host(h), "{h}");
        }
        let lo = Policy {
            loopback_only: true,
            origins: Origins::new(&["https://sar.example".into()]),
        };
        assert!(foreign_host(Some("evil.example:8080"), &lo).is_some());
        assert!(foreign_host(Some("sar.example"), &lo).is_none());
        assert!(foreign_host(None, &lo).is_none());
        let remote = Policy::default();
        assert!(foreign_host(Some("evil.example:8080"), &remote).is_none());
    }

    #[test]
    fn state_changes_must_come_from_the_console_origin() {
        let none = Origins::default();
        let host = Some("127.0.0.1:8080");
        let post = Method::POST;
        let check = |h: &[(&str, &str)]| cross_site(&post, &headers(h), host, &none);
        assert!(check(&[("origin", "http://127.0.0.1:8080")]).is_none());
        assert!(check(&[("origin", "http://evil.example")]).is_some());
        // Same site, other port: another origin.
        assert!(check(&[("origin", "http://127.0.0.1:3000")]).is_some());
        assert!(check(&[("origin", "null")]).is_some());
        assert!(check(&[("referer", "http://127.0.0.1:8080/")]).is_none());
        assert!(check(&[("referer", "http://evil.example/a")]).is_some());
        // No Origin: fine with a bearer token or nothing, refused with only the cookie.
        assert!(check(&[("authorization", "Bearer t")]).is_none());
        assert!(check(&[]).is_none());
        assert!(check(&[("cookie", "cairn_session=t")]).is_some());
        assert!(check(&[("sec-fetch-site", "cross-site")]).is_some());
        // Reads are not checked.
        assert!(
            cross_site(
                &Method::GET,
                &headers(&[("origin", "http://evil.example")]),
                host,
                &none
            )
            .is_none()
        );
        // An allowed origin.
        let proxy = Origins::new(&["https://sar.example".into()]);
        assert!(
            cross_site(
                &post,
                &headers(&[("origin", "https://sar.example")]),
                host,
                &proxy
            )
            .is_none()
        );
    }
}
