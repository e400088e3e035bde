//! Oversight (paper Sec. 4.1, guardrails 4 and 5: the human on the loop): the HTTP API and
//! the operator console over the running [`MissionService`].
//!
//! The console (gcs/ui, built with Vite into `static_dir`) uses the same JSON API as
//! scripts. Reads are open to anyone who can reach the (loopback by default) listener;
//! decisions and actions need a signed-in operator and are written to the audit log first.
//! Sign-ins are throttled ([`limit`]), sessions expire and rotate ([`auth`]), cross-site
//! state-changing requests are refused and every response carries the security headers
//! ([`guard`]), and the audit log is a hash chain ([`audit`], `cairn-gcs audit verify`).
//!
//! | method | path | what |
//! |---|---|---|
//! | GET | `/api/health` | liveness, mission time, phase, drones, approvals, broker, journal |
//! | GET | `/api/state` | drones, tasks, coverage, belief, approvals, queue, clues |
//! | GET | `/api/map` | GeoJSON: map features, geofence, search rings, LKP, zones |
//! | GET | `/api/belief` | belief now and its history with causes (Eq. 1-3) |
//! | GET | `/api/timeline?since=&category=&limit=` | timeline/alerts, newest first |
//! | GET | `/api/clues`, `/api/clues/{id}`, `/api/clues/{id}/thumbnail` | clues and traces |
//! | GET | `/api/approvals`, `/api/queue`, `/api/drones` | pending decisions, queue, drones |
//! | GET | `/api/events` | server-sent events: `revision` after every change |
//! | POST/GET/DELETE | `/api/session` | sign in (name, password) / who am I / sign out |
//! | POST | `/api/approvals/{id}/decision` | `{verdict: approve\|reject\|modify, strategy?, note?}` |
//! | POST | `/api/queue/{task}/dispatch` | `{drone, note?}` |
//! | POST | `/api/belief/adjust` | `{strategy, action: boost\|reduce\|reset, gamma?, note?}` |
//! | POST | `/api/belief/reset` | `{note?}` |
//! | POST | `/api/drones/{id}/recall`, `/api/drones/{id}/release` | `{note?}` |
//! | POST | `/api/swarm/pause`, `/api/swarm/resume` | `{note?}` |
//! | POST | `/api/mission/end` | `{note?}`: the search is called off, every drone recalled |
//! | GET | `/api/audit?limit=` | the audit log's last entries (signed in) |

pub mod api;
pub mod audit;
pub mod auth;
pub mod config;
pub mod example;
pub mod guard;
pub mod limit;
pub mod mapview;
pub mod views;

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::response::{Html, IntoResponse};
use axum::routing::{get, post};
use tower_http::services::ServeDir;

pub use config::{OperatorConfig, OversightConfig, TlsConfig};
pub use mapview::MapLayers;

use crate::service::MissionService;

/// Oversight errors.
#[derive(Debug, thiserror::Error)]
pub enum OversightError {
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("auth: {0}")]
    Auth(String),
    #[error("audit log: {0}")]
    Audit(String),
    #[error("map: {0}")]
    Map(String),
    #[error("server: {0}")]
    Serve(String),
}

/// The API and console for `service`; the map comes from `cfg.map` (if set), the search
/// rings from the knowledge base's profile for the briefing. Validates `cfg` and opens the
/// audit log.
pub fn router(
    service: Arc<MissionService>,
    cfg: OversightConfig,
) -> Result<Router, OversightError> {
    let map =
        match &cfg.map {
            Some(p) => Some(std::fs::read_to_string(p).map_err(|e| {
                OversightError::Config(format!("oversight.map: {}: {e}", p.display()))
            })?),
            None => None,
        };
    let layers = service.read(|mc| MapLayers::for_mission(mc.context(), map.as_deref()))?;
    router_with(service, cfg, layers)
}

/// [`router`] with the map layers given.
pub fn router_with(
    service: Arc<MissionService>,
    cfg: OversightConfig,
    layers: MapLayers,
) -> Result<Router, OversightError> {
    cfg.validate()?;
    let audit = audit::AuditLog::open(&cfg.audit_log)?;
    if cfg.operators.is_empty() {
        tracing::warn!("oversight: no operators configured; the console is read-only");
    }
    let map = service.read(|mc| layers.geojson(mc.context()));
    let state = Arc::new(api::AppState {
        service,
        auth: auth::Auth::new(
            cfg.operators.clone(),
            Duration::from_secs(cfg.session_ttl_s),
        ),
        throttle: limit::Throttle::new(
            cfg.sign_in_free_failures,
            cfg.sign_in_backoff_s,
            cfg.sign_in_backoff_max_s,
        ),
        audit,
        map,
        secure_cookie: cfg.tls.is_some(),
    });
    let api = Router::new()
        .route("/api/health", get(api::health))
        .route("/api/state", get(api::state))
        .route("/api/map", get(api::map))
        .route("/api/belief", get(api::belief))
        .route("/api/belief/adjust", post(api::adjust))
        .route("/api/belief/reset", post(api::reset))
        .route("/api/timeline", get(api::timeline))
        .route("/api/clues", get(api::clues))
        .route("/api/clues/{id}", get(api::clue))
        .route("/api/clues/{id}/thumbnail", get(api::thumbnail))
        .route("/api/approvals", get(api::approvals))
        .route("/api/approvals/{id}/decision", post(api::decide))
        .route("/api/queue", get(api::queue))
        .route("/api/queue/{task}/dispatch", post(api::dispatch))
        .route("/api/drones", get(api::drones))
        .route("/api/drones/{id}/recall", post(api::recall))
        .route("/api/drones/{id}/release", post(api::release))
        .route("/api/swarm/pause", post(api::pause))
        .route("/api/swarm/resume", post(api::resume))
        .route("/api/mission/end", post(api::end_mission))
        .route("/api/events", get(api::events))
        .route(
            "/api/session",
            post(api::sign_in).get(api::whoami).delete(api::sign_out),
        )
        .route("/api/audit", get(api::audit_tail))
        .route_layer(guard::no_store());
    let dir = cfg.static_dir.clone();
    let router = if dir.join("index.html").is_file() {
        api.fallback_service(ServeDir::new(dir))
    } else {
        tracing::warn!(
            static_dir = %dir.display(),
            "oversight: console not built (no index.html); the API works, / explains"
        );
        let msg = missing_console(&dir);
        api.route(
            "/",
            get(move || async move { Html(msg.clone()).into_response() }),
        )
    };
    let policy = guard::Policy {
        origins: guard::Origins::new(&cfg.allowed_origins),
        loopback_only: cfg.addr()?.ip().is_loopback(),
    };
    Ok(guard::protect(router.with_state(state), policy))
}

fn missing_console(dir: &std::path::Path) -> String {
    format!(
        "<!doctype html><meta charset=utf-8><title>CAIRN console not built</title>\
         <h1>CAIRN console not built</h1><p>No <code>index.html</code> in <code>{}</code>. \
         Build it with <code>cd gcs/ui &amp;&amp; npm ci &amp;&amp; npx vite build</code>, or \
         set <code>[oversight] static_dir</code>. The JSON API under <code>/api/</code> works \
         without it.</p>",
        html_escape(&dir.display().to_string())
    )
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Serves `router` on `cfg.bind` (HTTPS when `cfg.tls` is set) until `shutdown` resolves.
/// Returns once the listener is closed.
pub async fn serve(
    router: Router,
    cfg: &OversightConfig,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), OversightError> {
    cfg.validate()?;
    let addr = cfg.addr()?;
    let serve_err = |e: std::io::Error| OversightError::Serve(format!("{addr}: {e}"));
    match &cfg.tls {
        None => {
            let listener = tokio::net::TcpListener::bind(addr)
                .await
                .map_err(serve_err)?;
            serve_listener(listener, router, shutdown).await
        }
        Some(t) => {
            // rustls picks its provider from the crate features (ring only in this build).
            let tls = axum_server::tls_rustls::RustlsConfig::from_pem_file(&t.cert, &t.key)
                .await
                .map_err(|e| {
                    OversightError::Config(format!(
                        "oversight.tls: {} / {}: {e}",
                        t.cert.display(),
                        t.key.display()
                    ))
                })?;
            let handle = axum_server::Handle::new();
            let h = handle.clone();
            tokio::spawn(async move {
                shutdown.await;
                h.graceful_shutdown(Some(Duration::from_secs(5)));
            });
            tracing::info!(%addr, "oversight: serving HTTPS");
            axum_server::bind_rustls(addr, tls)
                .handle(handle)
                .serve(router.into_make_service_with_connect_info::<std::net::SocketAddr>())
                .await
                .map_err(serve_err)
        }
    }
}

/// Serves plain HTTP on a bound listener (tests bind port 0 and read the address). Handlers
/// see the peer's address (`ConnectInfo`), which the sign-in throttle counts by.
pub async fn serve_listener(
    listener: tokio::net::TcpListener,
    router: Router,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), OversightError> {
    let addr = listener
        .local_addr()
        .map_err(|e| OversightError::Serve(e.to_string()))?;
    tracing::info!(%addr, "oversight: serving HTTP");
    axum::serve(
        listener,
        router.into_make_service_with_connect_info::<std::net::SocketAddr>(),
    )
    .with_graceful_shutdown(shutdown)
    .await
    .map_err(|e| OversightError::Serve(format!("{addr}: {e}")))
}
