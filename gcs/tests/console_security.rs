//! The console's defences through its HTTP API (issue 18): sign-in throttling with backoff
//! per name and per address, session expiry, rotation and sign-out, the cross-site request
//! check on the cookie, the loopback-only Host check, the security headers, and the audit
//! log's hash chain with `cairn-gcs audit verify`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::body::Body;
use axum::extract::connect_info::ConnectInfo;
use axum::http::{HeaderMap, Request, StatusCode, header};
use cairn_gcs::mission::{MissionConfig, UnattendedPolicy};
use cairn_gcs::oversight::example::Scenario;
use cairn_gcs::oversight::{OperatorConfig, OversightConfig, auth, router_with};
use cairn_gcs::service::{MissionClock, MissionService};
use cairn_proto::MissionTime;
use serde_json::{Value, json};
use tower::ServiceExt;

const PASSWORD: &str = "s3cret pass";
/// The console's own address, as the browser sends it in `Host`.
const HOST: &str = "127.0.0.1:8080";
const ORIGIN: &str = "http://127.0.0.1:8080";

struct Fixture {
    app: Router,
    service: Arc<MissionService>,
    audit: PathBuf,
    _dir: tempfile::TempDir,
}

fn fixture(tune: impl FnOnce(&mut OversightConfig)) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let scenario = Scenario::named("lost-girl").unwrap();
    let mc = scenario
        .mission(MissionConfig {
            unattended: UnattendedPolicy::AlwaysWait,
            drone_timeout_s: 1e6,
            ..MissionConfig::default()
        })
        .unwrap();
    let service = MissionService::new(mc, MissionClock::new(1.0, MissionTime::ZERO));
    let audit = dir.path().join("audit.jsonl");
    let mut cfg = OversightConfig {
        audit_log: audit.clone(),
        static_dir: dir.path().join("no-such-dist"),
        operators: vec![OperatorConfig {
            name: "ana".into(),
            password_hash: auth::hash_password(PASSWORD).unwrap(),
        }],
        ..OversightConfig::default()
    };
    tune(&mut cfg);
    let app = router_with(service.clone(), cfg, scenario.layers().unwrap()).unwrap();
    Fixture {
        app,
        service,
        audit,
        _dir: dir,
    }
}

/// One request: method, path, extra headers, JSON body; the peer address as a real
/// listener would give it.
struct Req<'a> {
    method: &'a str,
    path: &'a str,
    headers: Vec<(&'a str, String)>,
    body: Option<Value>,
    peer: Option<SocketAddr>,
}

fn req<'a>(method: &'a str, path: &'a str) -> Req<'a> {
    Req {
        method,
        path,
        headers: vec![("host", HOST.to_string())],
        body: None,
        peer: None,
    }
}

impl<'a> Req<'a> {
    fn header(mut self, k: &'a str, v: impl Into<String>) -> Self {
        self.headers.push((k, v.into()));
        self
    }
    fn bearer(self, t: &str) -> Self {
        self.header("authorization", format!("Bearer {t}"))
    }
    fn cookie(self, t: &str) -> Self {
        self.header("cookie", format!("{}={t}", auth::COOKIE))
    }
    fn json(mut self, b: Value) -> Self {
        self.body = Some(b);
        self
    }
    fn from(mut self, peer: &str) -> Self {
        self.peer = Some(peer.parse().unwrap());
        self
    }
}

struct Resp {
    status: StatusCode,
    headers: HeaderMap,
    body: Value,
}

impl Fixture {
    async fn send(&self, r: Req<'_>) -> Resp {
        let mut b = Request::builder().method(r.method).uri(r.path);
        for (k, v) in &r.headers {
            b = b.header(*k, v);
        }
        let mut request = match r.body {
            Some(j) => b
                .header(header::CONTENT_TYPE, "application/json")
                .body(Body::from(j.to_string()))
                .unwrap(),
            None => b.body(Body::empty()).unwrap(),
        };
        if let Some(p) = r.peer {
            request.extensions_mut().insert(ConnectInfo(p));
        }
        let resp = self.app.clone().oneshot(request).await.unwrap();
        let status = resp.status();
        let headers = resp.headers().clone();
        let bytes = axum::body::to_bytes(resp.into_body(), 10 << 20)
            .await
            .unwrap();
        let body = serde_json::from_slice(&bytes)
            .unwrap_or(Value::String(String::from_utf8_lossy(&bytes).into()));
        Resp {
            status,
            headers,
            body,
        }
    }

    async fn sign_in_as(&self, user: &str, password: &str, peer: &str) -> Resp {
        self.send(
            req("POST", "/api/session")
                .json(json!({"username": user, "password": password}))
                .from(peer),
        )
        .await
    }

    async fn token(&self) -> String {
        let r = self.sign_in_as("ana", PASSWORD, "10.9.9.9:1").await;
        assert_eq!(r.status, StatusCode::OK, "{}", r.body);
        r.body["token"].as_str().unwrap().to_string()
    }

    async fn whoami(&self, token: &str) -> StatusCode {
        self.send(req("GET", "/api/session").bearer(token))
            .await
            .status
    }

    fn paused(&self) -> bool {
        self.service.read(|mc| mc.paused())
    }

    fn audit_lines(&self) -> Vec<Value> {
        std::fs::read_to_string(&self.audit)
            .unwrap_or_default()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }
}

fn retry_after(r: &Resp) -> u64 {
    r.headers
        .get(header::RETRY_AFTER)
        .expect("Retry-After")
        .to_str()
        .unwrap()
        .parse()
        .unwrap()
}

#[tokio::test]
async fn brute_force_gets_429_with_a_doubling_backoff_per_name_and_per_address() {
    let f = fixture(|c| {
        c.sign_in_free_failures = 3;
        c.sign_in_backoff_s = 0.6;
        c.sign_in_backoff_max_s = 60.0;
    });
    let attacker = "203.0.113.7:40000";
    for i in 0..3 {
        let r = f.sign_in_as("ana", &format!("guess {i}"), attacker).await;
        assert_eq!(r.status, StatusCode::UNAUTHORIZED, "guess {i}");
    }
    // Now waiting: even the right password is not checked.
    let r = f.sign_in_as("ana", PASSWORD, attacker).await;
    assert_eq!(r.status, StatusCode::TOO_MANY_REQUESTS, "{}", r.body);
    assert_eq!(retry_after(&r), 1);
    assert!(r.body["error"].as_str().unwrap().contains("try again in"));
    // Per name: from another address too. Per address: any other name.
    let r = f.sign_in_as("ana", PASSWORD, "198.51.100.1:5").await;
    assert_eq!(r.status, StatusCode::TOO_MANY_REQUESTS);
    let r = f.sign_in_as("bob", "x", "203.0.113.7:40001").await;
    assert_eq!(r.status, StatusCode::TOO_MANY_REQUESTS);
    // Another name from another address is not affected.
    let r = f.sign_in_as("bob", "x", "198.51.100.1:5").await;
    assert_eq!(r.status, StatusCode::UNAUTHORIZED);

    // After the wait one more guess is let through; it doubles the wait.
    tokio::time::sleep(Duration::from_millis(700)).await;
    let r = f.sign_in_as("ana", "guess 3", attacker).await;
    assert_eq!(r.status, StatusCode::UNAUTHORIZED);
    let r = f.sign_in_as("ana", PASSWORD, attacker).await;
    assert_eq!(r.status, StatusCode::TOO_MANY_REQUESTS);
    assert_eq!(retry_after(&r), 2, "0.6 s doubled is 1.2 s");

    // The operator gets in once the wait is over, and that clears the counters.
    tokio::time::sleep(Duration::from_millis(1300)).await;
    let r = f.sign_in_as("ana", PASSWORD, "192.0.2.10:7").await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.body);
    let r = f.sign_in_as("ana", "typo", "192.0.2.10:7").await;
    assert_eq!(r.status, StatusCode::UNAUTHORIZED);

    // The failures are audited with the address and the backoff they started.
    let log = f.audit_lines();
    let failed: Vec<&Value> = log
        .iter()
        .filter(|e| e["event"] == "sign_in_failed" && e["operator"] == "ana")
        .collect();
    assert_eq!(failed.len(), 5);
    assert_eq!(failed[0]["detail"]["address"], "203.0.113.7");
    assert_eq!(failed[2]["detail"]["backoff_s"], 0.6);
    assert_eq!(failed[3]["detail"]["backoff_s"], 1.2);
}

#[tokio::test]
async fn a_real_listener_throttles_by_the_peer_address() {
    let f = fixture(|c| {
        c.sign_in_free_failures = 2;
        c.sign_in_backoff_s = 30.0;
    });
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(cairn_gcs::oversight::serve_listener(
        listener,
        f.app.clone(),
        async {
            let _ = rx.await;
        },
    ));
    let codes = tokio::task::spawn_blocking(move || {
        let c = reqwest::blocking::Client::new();
        // A different name each time: only the address ties them together.
        (0..3)
            .map(|i| {
                let r = c
                    .post(format!("http://{addr}/api/session"))
                    .json(&json!({"username": format!("user{i}"), "password": "x"}))
                    .send()
                    .unwrap();
                let ra = r
                    .headers()
                    .get("retry-after")
                    .map(|v| v.to_str().unwrap().to_string());
                (r.status().as_u16(), ra)
            })
            .collect::<Vec<_>>()
    })
    .await
    .unwrap();
    assert_eq!(
        codes,
        vec![(401, None), (401, None), (429, Some("30".to_string()))]
    );
    tx.send(()).unwrap();
    server.await.unwrap().unwrap();
    let failed = f
        .audit_lines()
        .into_iter()
        .filter(|e| e["event"] == "sign_in_failed")
        .collect::<Vec<_>>();
    assert_eq!(failed[0]["detail"]["address"], "127.0.0.1");
}

#[tokio::test]
async fn an_expired_session_is_refused() {
    let f = fixture(|c| c.session_ttl_s = 1);
    let r = f.sign_in_as("ana", PASSWORD, "10.0.0.1:1").await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(r.body["expires_in_s"], 1);
    let cookie = r.headers[header::SET_COOKIE].to_str().unwrap().to_string();
    assert!(cookie.contains("Max-Age=1"), "{cookie}");
    let t = r.body["token"].as_str().unwrap().to_string();
    assert_eq!(f.whoami(&t).await, StatusCode::OK);
    tokio::time::sleep(Duration::from_millis(1100)).await;
    assert_eq!(f.whoami(&t).await, StatusCode::UNAUTHORIZED);
    let r = f
        .send(req("POST", "/api/swarm/pause").bearer(&t).json(json!({})))
        .await;
    assert_eq!(r.status, StatusCode::UNAUTHORIZED);
    assert!(r.body["error"].as_str().unwrap().contains("expired"));
    assert!(!f.paused());
}

#[tokio::test]
async fn signing_in_again_rotates_the_token_and_signing_out_ends_it() {
    let f = fixture(|_| {});
    let r = f.sign_in_as("ana", PASSWORD, "10.0.0.1:1").await;
    let cookie = r.headers[header::SET_COOKIE].to_str().unwrap().to_string();
    for part in ["cairn_session=", "HttpOnly", "SameSite=Strict", "Path=/"] {
        assert!(cookie.contains(part), "{cookie} lacks {part}");
    }
    assert!(
        cookie.contains(&format!("Max-Age={}", 8 * 3600)),
        "{cookie}"
    );
    let t1 = r.body["token"].as_str().unwrap().to_string();
    // A sign-in made with a session (bearer) ends it: the old token is refused.
    let r = f
        .send(
            req("POST", "/api/session")
                .bearer(&t1)
                .json(json!({"username": "ana", "password": PASSWORD})),
        )
        .await;
    assert_eq!(r.status, StatusCode::OK);
    let t2 = r.body["token"].as_str().unwrap().to_string();
    assert_ne!(t1, t2);
    assert_eq!(f.whoami(&t1).await, StatusCode::UNAUTHORIZED);
    assert_eq!(f.whoami(&t2).await, StatusCode::OK);
    // The same with the cookie a browser sends by itself.
    let r = f
        .send(
            req("POST", "/api/session")
                .cookie(&t2)
                .header("origin", ORIGIN)
                .json(json!({"username": "ana", "password": PASSWORD})),
        )
        .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.body);
    let t3 = r.body["token"].as_str().unwrap().to_string();
    assert_eq!(f.whoami(&t2).await, StatusCode::UNAUTHORIZED);
    // A session on another machine stays until it signs out or expires.
    let other = f.token().await;
    // Sign-out ends the token on the server, not just the cookie.
    let r = f.send(req("DELETE", "/api/session").bearer(&t3)).await;
    assert_eq!(r.status, StatusCode::OK);
    let clear = r.headers[header::SET_COOKIE].to_str().unwrap();
    assert!(clear.contains("Max-Age=0"), "{clear}");
    assert_eq!(f.whoami(&t3).await, StatusCode::UNAUTHORIZED);
    let r = f
        .send(req("POST", "/api/swarm/pause").bearer(&t3).json(json!({})))
        .await;
    assert_eq!(r.status, StatusCode::UNAUTHORIZED);
    assert!(!f.paused());
    assert_eq!(f.whoami(&other).await, StatusCode::OK);
}

#[tokio::test]
async fn cross_site_posts_with_the_cookie_are_refused_and_same_origin_ones_allowed() {
    let f = fixture(|_| {});
    let t = f.token().await;
    let pause = |origin: Option<(&'static str, &'static str)>| {
        let mut r = req("POST", "/api/swarm/pause").cookie(&t).json(json!({}));
        if let Some((k, v)) = origin {
            r = r.header(k, v);
        }
        r
    };
    for (what, h) in [
        ("another site", Some(("origin", "http://evil.example"))),
        (
            "the same host, another port",
            Some(("origin", "http://127.0.0.1:3000")),
        ),
        ("an opaque origin", Some(("origin", "null"))),
        (
            "a foreign referer",
            Some(("referer", "http://evil.example/x")),
        ),
        ("neither origin nor referer", None),
    ] {
        let r = f.send(pause(h)).await;
        assert_eq!(r.status, StatusCode::FORBIDDEN, "{what}: {}", r.body);
        assert!(!f.paused(), "{what}: nothing was done");
    }
    assert!(
        !f.audit_lines().iter().any(|e| e["event"] == "action"),
        "refused before anything is audited or applied"
    );
    // The console's own page: allowed.
    let r = f.send(pause(Some(("origin", ORIGIN)))).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.body);
    assert!(f.paused());
    let r = f
        .send(
            req("POST", "/api/swarm/resume")
                .cookie(&t)
                .header("referer", format!("{ORIGIN}/index.html"))
                .json(json!({})),
        )
        .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.body);
    assert!(!f.paused());
    // A script with the bearer token needs no Origin.
    let r = f
        .send(req("POST", "/api/swarm/pause").bearer(&t).json(json!({})))
        .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.body);
    // Signing out and signing in from another site are refused too.
    let r = f
        .send(
            req("DELETE", "/api/session")
                .cookie(&t)
                .header("origin", "http://evil.example"),
        )
        .await;
    assert_eq!(r.status, StatusCode::FORBIDDEN);
    assert_eq!(f.whoami(&t).await, StatusCode::OK);
    let r = f
        .send(
            req("POST", "/api/session")
                .header("origin", "http://evil.example")
                .json(json!({"username": "ana", "password": PASSWORD})),
        )
        .await;
    assert_eq!(r.status, StatusCode::FORBIDDEN);
    // Reads are not state changes.
    let r = f
        .send(
            req("GET", "/api/session")
                .cookie(&t)
                .header("origin", "http://evil.example"),
        )
        .await;
    assert_eq!(r.status, StatusCode::OK);
    // An origin listed in allowed_origins (a reverse proxy's public URL) may.
    let g = fixture(|c| c.allowed_origins = vec!["https://sar.example".into()]);
    let t = g.token().await;
    let r = g
        .send(
            req("POST", "/api/swarm/pause")
                .cookie(&t)
                .header("origin", "https://sar.example")
                .json(json!({})),
        )
        .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.body);
}

#[tokio::test]
async fn a_loopback_console_refuses_a_rebound_host_name() {
    let f = fixture(|_| {});
    // A page on evil.example whose name now resolves to 127.0.0.1: the browser sends its
    // own name as Host, and the mission (personal data included) must not be read.
    for p in ["/api/state", "/api/clues", "/"] {
        let r = f
            .send(Req {
                headers: vec![("host", "evil.example:8080".into())],
                ..req("GET", p)
            })
            .await;
        assert_eq!(r.status, StatusCode::FORBIDDEN, "{p}: {}", r.body);
        assert_security_headers(&r, "a refused host");
    }
    for host in ["localhost:8080", "[::1]:8080", HOST] {
        let r = f
            .send(Req {
                headers: vec![("host", host.into())],
                ..req("GET", "/api/state")
            })
            .await;
        assert_eq!(r.status, StatusCode::OK, "{host}");
    }
}

fn assert_security_headers(r: &Resp, what: &str) {
    let h = |n: &str| {
        r.headers
            .get(n)
            .unwrap_or_else(|| panic!("{what}: no {n}"))
            .to_str()
            .unwrap()
            .to_string()
    };
    let csp = h("content-security-policy");
    let script = csp
        .split(';')
        .map(str::trim)
        .find(|d| d.starts_with("script-src"))
        .unwrap_or_else(|| panic!("{what}: CSP without script-src: {csp}"));
    assert_eq!(
        script, "script-src 'self'",
        "{what}: no inline or eval'd script"
    );
    assert!(csp.contains("default-src 'self'"), "{csp}");
    assert!(csp.contains("frame-ancestors 'none'"), "{csp}");
    assert!(csp.contains("object-src 'none'"), "{csp}");
    assert_eq!(h("x-frame-options"), "DENY", "{what}");
    assert_eq!(h("x-content-type-options"), "nosniff", "{what}");
    assert_eq!(h("referrer-policy"), "same-origin", "{what}");
    assert_eq!(h("cross-origin-resource-policy"), "same-origin", "{what}");
}

#[tokio::test]
async fn every_response_carries_the_security_headers() {
    let f = fixture(|_| {});
    let r = f.send(req("GET", "/")).await;
    assert_eq!(r.status, StatusCode::OK);
    assert_security_headers(&r, "console-not-built page");
    let r = f.send(req("GET", "/api/health")).await;
    assert_security_headers(&r, "GET /api/health");
    assert_eq!(r.headers[header::CACHE_CONTROL], "no-store");
    let r = f.send(req("GET", "/api/audit")).await;
    assert_eq!(r.status, StatusCode::UNAUTHORIZED);
    assert_security_headers(&r, "a 401");
    let r = f
        .send(
            req("POST", "/api/swarm/pause")
                .header("origin", "http://evil.example")
                .json(json!({})),
        )
        .await;
    assert_eq!(r.status, StatusCode::FORBIDDEN);
    assert_security_headers(&r, "a 403");
    // The built console's files too.
    let dist = tempfile::tempdir().unwrap();
    std::fs::write(
        dist.path().join("index.html"),
        "<!doctype html><title>t</title><script type=module src=./a.js></script>",
    )
    .unwrap();
    std::fs::write(dist.path().join("a.js"), "console.log(1)").unwrap();
    let d = dist.path().to_path_buf();
    let g = fixture(move |c| c.static_dir = d);
    for p in ["/", "/a.js"] {
        let r = g.send(req("GET", p)).await;
        assert_eq!(r.status, StatusCode::OK, "{p}");
        assert_security_headers(&r, p);
    }
}

/// `<script>` elements without `src`, and inline event handler attributes.
fn inline_scripts(html: &str) -> Vec<String> {
    let lower = html.to_ascii_lowercase();
    let mut found = Vec::new();
    for (i, _) in lower.match_indices("<script") {
        let tag = &lower[i..i + lower[i..].find('>').unwrap_or(lower.len() - i)];
        if !tag.contains(" src=") {
            found.push(tag.to_string());
        }
    }
    for (i, _) in lower.match_indices(" on") {
        let rest = &lower[i + 3..];
        let name: String = rest
            .chars()
            .take_while(|c| c.is_ascii_alphabetic())
            .collect();
        if !name.is_empty() && rest[name.len()..].trim_start().starts_with('=') {
            found.push(format!("on{name}="));
        }
    }
    found
}

#[test]
fn the_console_page_has_no_inline_script() {
    let ui = Path::new(env!("CARGO_MANIFEST_DIR")).join("ui");
    let mut pages = vec![ui.join("index.html")];
    // The built page, when it is built (.ci/setup.d/ui.sh).
    let dist = ui.join("dist/index.html");
    if dist.is_file() {
        pages.push(dist);
    }
    for p in pages {
        let html = std::fs::read_to_string(&p).unwrap();
        assert!(html.contains("<script"), "{}", p.display());
        assert_eq!(
            inline_scripts(&html),
            Vec::<String>::new(),
            "{}",
            p.display()
        );
    }
    assert!(!inline_scripts("<script>alert(1)</script>").is_empty());
    assert!(!inline_scripts("<img src=x onerror = 'alert(1)'>").is_empty());
}

fn verify(file: &Path) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cairn-gcs"))
        .args(["audit", "verify"])
        .arg(file)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

#[tokio::test]
async fn the_audit_log_is_a_hash_chain_and_audit_verify_finds_an_edited_or_removed_line() {
    let f = fixture(|_| {});
    let _ = f.sign_in_as("ana", "wrong", "10.0.0.2:1").await;
    let t = f.token().await;
    for p in ["/api/swarm/pause", "/api/swarm/resume"] {
        let r = f.send(req("POST", p).bearer(&t).json(json!({}))).await;
        assert_eq!(r.status, StatusCode::OK, "{p}");
    }
    let log = f.audit_lines();
    assert_eq!(
        log.len(),
        6,
        "failed sign-in, sign-in, 2 x (submitted, applied)"
    );
    for e in &log {
        for k in [
            "wall_ms",
            "mission_s",
            "operator",
            "event",
            "detail",
            "outcome",
            "prev",
            "hash",
        ] {
            assert!(e.get(k).is_some(), "{k} missing in {e}");
        }
    }
    assert_eq!(log[0]["prev"], "0".repeat(64));
    for w in log.windows(2) {
        assert_eq!(w[1]["prev"], w[0]["hash"]);
    }
    // The API shows the chain too.
    let r = f.send(req("GET", "/api/audit?limit=2").bearer(&t)).await;
    assert_eq!(r.body[1]["hash"], log[5]["hash"]);

    let (ok, out) = verify(&f.audit);
    assert!(ok, "{out}");
    assert_eq!(
        out.trim(),
        format!(
            "OK: 6 entries, chain head {}",
            log[5]["hash"].as_str().unwrap()
        )
    );

    // A restart (a new router on the same file) continues the chain.
    let g = fixture(|c| c.audit_log = f.audit.clone());
    let _ = g.token().await;
    let (ok, out) = verify(&f.audit);
    assert!(ok && out.starts_with("OK: 7 entries"), "{out}");

    let text = std::fs::read_to_string(&f.audit).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let dir = tempfile::tempdir().unwrap();
    // Edited: the failed sign-in (line 1) made to look like a success.
    let edited = dir.path().join("edited.jsonl");
    let changed = lines[0].replace("\"sign_in_failed\"", "\"sign_in\"");
    assert_ne!(changed, lines[0]);
    let mut l = lines.clone();
    l[0] = &changed;
    std::fs::write(&edited, l.join("\n") + "\n").unwrap();
    let (ok, out) = verify(&edited);
    assert!(!ok);
    assert!(out.contains("line 1: edited"), "{out}");
    assert!(out.starts_with("FAILED"), "{out}");
    // Removed: the pause (lines 3 and 4), so the log says nothing of it.
    let removed = dir.path().join("removed.jsonl");
    let mut l = lines.clone();
    l.drain(2..4);
    std::fs::write(&removed, l.join("\n") + "\n").unwrap();
    let (ok, out) = verify(&removed);
    assert!(!ok);
    assert!(out.contains("line 3: does not follow line 2"), "{out}");
    // An edited line whose hash was recomputed breaks the next line's link instead.
    let rehashed = dir.path().join("rehashed.jsonl");
    let mut v: Value = serde_json::from_str(lines[1]).unwrap();
    v["operator"] = json!("bob");
    v["hash"] = json!(cairn_gcs::oversight::audit::line_hash(&v));
    let forged = cairn_gcs::oversight::audit::canonical(&v);
    let mut l = lines.clone();
    l[1] = &forged;
    std::fs::write(&rehashed, l.join("\n") + "\n").unwrap();
    let (ok, out) = verify(&rehashed);
    assert!(!ok);
    assert!(out.contains("line 3: does not follow line 2"), "{out}");
    assert!(!out.contains("line 2:"), "{out}");
}
