//! The HTTP handlers. Reads take the service's lock briefly and return JSON views; every
//! decision or action needs a signed-in operator, is audited first and then applied.

use std::collections::HashMap;
use std::convert::Infallible;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::Json;
use axum::extract::connect_info::ConnectInfo;
use axum::extract::{Extension, Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use cairn_proto::{ApprovalId, ClueId, DroneId, Strategy, TaskId, Verdict};
use serde::Deserialize;
use serde_json::{Value, json};
use tokio_stream::StreamExt;
use tokio_stream::wrappers::WatchStream;

use super::audit::{AuditEntry, AuditLog, wall_ms};
use super::auth::{self, Auth};
use super::limit::{self, Key, Throttle};
use super::views;
use crate::mission::{MissionError, MissionInput, OperatorAction, SearchOutcome};
use crate::service::MissionService;

/// What every handler shares.
#[derive(Debug)]
pub struct AppState {
    pub service: Arc<MissionService>,
    pub auth: Auth,
    /// Sign-in attempts per name and per address.
    pub throttle: Throttle,
    pub audit: AuditLog,
    pub map: Value,
    /// Mark the session cookie `Secure` (served over TLS).
    pub secure_cookie: bool,
}

pub type Shared = Arc<AppState>;

/// An API error: a status and a message, as JSON `{ "error": ... }`.
#[derive(Debug)]
pub struct ApiError(pub StatusCode, pub String);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(json!({ "error": self.1 }))).into_response()
    }
}

type ApiResult<T> = Result<T, ApiError>;

fn not_found(what: String) -> ApiError {
    ApiError(StatusCode::NOT_FOUND, what)
}

fn bad_request(what: String) -> ApiError {
    ApiError(StatusCode::BAD_REQUEST, what)
}

fn parse<T: std::str::FromStr>(s: &str, what: &str) -> ApiResult<T>
where
    T::Err: std::fmt::Display,
{
    s.parse()
        .map_err(|e| bad_request(format!("{what} `{s}`: {e}")))
}

impl AppState {
    /// The signed-in operator, or 401.
    fn operator(&self, headers: &HeaderMap) -> ApiResult<String> {
        let tok = auth::token(headers).ok_or_else(|| {
            ApiError(
                StatusCode::UNAUTHORIZED,
                "sign in first (POST /api/session)".into(),
            )
        })?;
        self.auth
            .session(&tok, Instant::now())
            .map(|s| s.operator)
            .ok_or_else(|| {
                ApiError(
                    StatusCode::UNAUTHORIZED,
                    "session expired or unknown; sign in again".into(),
                )
            })
    }

    fn audit(&self, operator: &str, event: &str, detail: Value, outcome: &str) -> ApiResult<()> {
        self.audit
            .append(&AuditEntry {
                wall_ms: wall_ms(),
                mission_s: self.service.now().as_secs_f64(),
                operator: operator.to_string(),
                event: event.to_string(),
                detail,
                outcome: outcome.to_string(),
                prev: None,
                hash: None,
            })
            .map_err(|e| {
                tracing::error!(error = %e, "audit log write failed; refusing the request");
                ApiError(
                    StatusCode::SERVICE_UNAVAILABLE,
                    format!("audit log unavailable, nothing was done: {e}"),
                )
            })
    }
}

/// Liveness and the mission at a glance (`cairn-gcs status`): mission time, the search's
/// phase, drones online/landed/lost, pending approvals, the broker link and the journal.
pub async fn health(State(s): State<Shared>) -> Json<Value> {
    let now = s.service.now();
    let mut v = s.service.read(|mc| views::health(mc, now));
    v["ok"] = json!(true);
    v["revision"] = json!(s.service.revision());
    v["broker_connected"] = json!(s.service.broker_connected());
    v["journal_records"] = json!(s.service.journal_records());
    v["log_errors"] = json!(s.service.log_errors());
    v["slow_inputs"] = json!(s.service.slow_inputs());
    Json(v)
}

/// The operator ends the mission: the search is called off and every drone recalled.
pub async fn end_mission(
    State(s): State<Shared>,
    headers: HeaderMap,
    Json(b): Json<NoteBody>,
) -> ApiResult<Json<Value>> {
    let op = s.operator(&headers)?;
    let note = note(b.note)?;
    let detail = json!({ "action": "end_mission", "note": note });
    s.audit(&op, "action", detail.clone(), "submitted")?;
    let why = match &note {
        Some(n) => format!("operator {op} ended the mission ({n})"),
        None => format!("operator {op} ended the mission"),
    };
    let (r, now) = s.service.apply(MissionInput::EndSearch {
        outcome: SearchOutcome::CalledOff,
        why,
    });
    match r {
        Ok(summary) => {
            s.audit(&op, "action", detail, &summary)?;
            Ok(Json(
                json!({ "operator": op, "result": summary, "at_s": now.as_secs_f64() }),
            ))
        }
        Err(e) => {
            s.audit(&op, "refused", detail, &e.to_string())?;
            Err(mission_error(e))
        }
    }
}

pub async fn state(State(s): State<Shared>) -> Json<Value> {
    let now = s.service.now();
    let rev = s.service.revision();
    Json(s.service.read(|mc| views::state(mc, now, rev)))
}

pub async fn map(State(s): State<Shared>) -> Response {
    (
        [(header::CONTENT_TYPE, "application/geo+json")],
        Json(s.map.clone()),
    )
        .into_response()
}

pub async fn belief(State(s): State<Shared>) -> Json<Value> {
    Json(s.service.read(views::belief))
}

#[derive(Debug, Deserialize)]
pub struct TimelineQuery {
    /// First sequence number to return.
    #[serde(default)]
    since: usize,
    /// Comma-separated categories (clue, approval, belief, task, drone, alert, operator, ...).
    #[serde(default)]
    category: Option<String>,
    #[serde(default)]
    limit: Option<usize>,
}

pub async fn timeline(State(s): State<Shared>, Query(q): Query<TimelineQuery>) -> Json<Value> {
    let cats: Vec<String> = q
        .category
        .as_deref()
        .unwrap_or("")
        .split(',')
        .map(|c| c.trim().to_string())
        .filter(|c| !c.is_empty())
        .collect();
    let limit = q.limit.unwrap_or(500).min(5000);
    Json(
        s.service
            .read(|mc| views::timeline(mc, q.since, &cats, limit)),
    )
}

pub async fn clues(State(s): State<Shared>) -> Json<Value> {
    Json(s.service.read(|mc| {
        Value::Array(
            mc.clues()
                .values()
                .map(|c| views::clue_summary(mc, c))
                .collect(),
        )
    }))
}

pub async fn clue(State(s): State<Shared>, Path(id): Path<String>) -> ApiResult<Json<Value>> {
    let id: ClueId = parse(&id, "clue id")?;
    s.service
        .read(|mc| mc.clues().get(&id).map(|c| views::clue_detail(mc, c)))
        .map(Json)
        .ok_or_else(|| not_found(format!("no clue {id}")))
}

pub async fn thumbnail(State(s): State<Shared>, Path(id): Path<String>) -> ApiResult<Response> {
    let id: ClueId = parse(&id, "clue id")?;
    let jpeg = s
        .service
        .read(|mc| {
            mc.clues()
                .get(&id)
                .and_then(|c| c.thumbnail.as_ref().map(|t| t.jpeg.clone()))
        })
        .ok_or_else(|| not_found(format!("clue {id} has no thumbnail")))?;
    Ok(([(header::CONTENT_TYPE, "image/jpeg")], jpeg).into_response())
}

pub async fn approvals(State(s): State<Shared>) -> Json<Value> {
    let now = s.service.now();
    Json(
        s.service
            .read(|mc| Value::Array(mc.pending().map(|p| views::approval(mc, p, now)).collect())),
    )
}

pub async fn queue(State(s): State<Shared>) -> Json<Value> {
    Json(s.service.read(views::queue))
}

pub async fn drones(State(s): State<Shared>) -> Json<Value> {
    Json(s.service.read(|mc| json!(mc.drones())))
}

/// Live updates: one `revision` event each time the mission changes (coalesced: a slow
/// client gets the latest revision, not a backlog), with a keep-alive comment.
pub async fn events(
    State(s): State<Shared>,
) -> Sse<impl tokio_stream::Stream<Item = Result<Event, Infallible>>> {
    let svc = s.service.clone();
    let stream = WatchStream::new(s.service.subscribe()).map(move |rev| {
        let data = json!({ "revision": rev, "mission_s": svc.now().as_secs_f64() });
        Ok::<Event, Infallible>(Event::default().event("revision").data(data.to_string()))
    });
    let stream = stream.throttle(Duration::from_millis(200));
    Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(10)))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignIn {
    username: String,
    password: String,
}

/// Signs an operator in. Throttled per name and per remote address (429 with
/// `Retry-After` while either waits); a success rotates the token (the session the request
/// came with ends) and sets the `SameSite=Strict` cookie.
pub async fn sign_in(
    State(s): State<Shared>,
    peer: Option<Extension<ConnectInfo<std::net::SocketAddr>>>,
    headers: HeaderMap,
    Json(b): Json<SignIn>,
) -> ApiResult<Response> {
    let name = b.username.clone();
    let ip = peer.map(|Extension(ConnectInfo(a))| a.ip());
    let mut keys = vec![Key::Operator(name.clone())];
    keys.extend(ip.map(Key::address));
    let address = ip.map(|a| a.to_string());
    let backoff = match s.throttle.attempt(&keys, Instant::now()) {
        Ok(b) => b,
        Err(wait) => {
            let secs = limit::retry_after_s(wait);
            tracing::warn!(operator = %name, ?address, retry_after_s = secs, "oversight: sign-in throttled");
            let mut resp = ApiError(
                StatusCode::TOO_MANY_REQUESTS,
                format!("too many failed sign-ins; try again in {secs} s"),
            )
            .into_response();
            resp.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(secs));
            return Ok(resp);
        }
    };
    let previous = auth::token(&headers);
    let st = s.clone();
    // argon2 is deliberately slow: keep it off the async workers.
    let token = tokio::task::spawn_blocking(move || {
        st.auth.sign_in(
            &b.username,
            &b.password,
            previous.as_deref(),
            Instant::now(),
        )
    })
    .await
    .map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    let Some(token) = token else {
        let mut detail = json!({ "address": address });
        if let Some(w) = backoff {
            detail["backoff_s"] = json!(w.as_secs_f64());
        }
        s.audit(&name, "sign_in_failed", detail, "wrong name or password")?;
        return Err(ApiError(
            StatusCode::UNAUTHORIZED,
            "wrong name or password".into(),
        ));
    };
    s.throttle.succeeded(&keys);
    s.audit(&name, "sign_in", json!({ "address": address }), "signed in")?;
    let ttl = s.auth.ttl().as_secs();
    let cookie = format!(
        "{}={token}; Path=/; HttpOnly; SameSite=Strict; Max-Age={ttl}{}",
        auth::COOKIE,
        if s.secure_cookie { "; Secure" } else { "" }
    );
    let mut resp =
        Json(json!({ "operator": name, "token": token, "expires_in_s": ttl })).into_response();
    if let Ok(v) = HeaderValue::from_str(&cookie) {
        resp.headers_mut().insert(header::SET_COOKIE, v);
    }
    Ok(resp)
}

pub async fn whoami(State(s): State<Shared>, headers: HeaderMap) -> ApiResult<Json<Value>> {
    let op = s.operator(&headers)?;
    Ok(Json(json!({ "operator": op })))
}

pub async fn sign_out(State(s): State<Shared>, headers: HeaderMap) -> ApiResult<Response> {
    let op = s.operator(&headers)?;
    if let Some(t) = auth::token(&headers) {
        s.auth.sign_out(&t);
    }
    s.audit(&op, "sign_out", json!({}), "signed out")?;
    let mut resp = Json(json!({ "signed_out": op })).into_response();
    let clear = format!(
        "{}=; Path=/; HttpOnly; SameSite=Strict; Max-Age=0",
        auth::COOKIE
    );
    if let Ok(v) = HeaderValue::from_str(&clear) {
        resp.headers_mut().insert(header::SET_COOKIE, v);
    }
    Ok(resp)
}

pub async fn audit_tail(
    State(s): State<Shared>,
    headers: HeaderMap,
    Query(q): Query<HashMap<String, String>>,
) -> ApiResult<Json<Value>> {
    s.operator(&headers)?;
    let n = q
        .get("limit")
        .map(|v| parse::<usize>(v, "limit"))
        .transpose()?
        .unwrap_or(200);
    let entries = s
        .audit
        .tail(n)
        .map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    Ok(Json(json!(entries)))
}

/// The operator's answer to an approval.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecisionBody {
    /// `approve`, `reject` or `modify`.
    verdict: String,
    /// For `modify`: the strategy to adopt instead.
    #[serde(default)]
    strategy: Option<Strategy>,
    #[serde(default)]
    note: Option<String>,
}

fn note(n: Option<String>) -> ApiResult<Option<String>> {
    match n.map(|n| n.trim().to_string()).filter(|n| !n.is_empty()) {
        Some(n) if n.chars().count() > 1000 => {
            Err(bad_request("note: at most 1000 characters".into()))
        }
        n => Ok(n),
    }
}

fn mission_error(e: MissionError) -> ApiError {
    match e {
        MissionError::UnknownApproval(a) => {
            ApiError(StatusCode::NOT_FOUND, format!("no pending approval {a}"))
        }
        MissionError::Refused(m) => ApiError(StatusCode::CONFLICT, m),
        other => ApiError(StatusCode::INTERNAL_SERVER_ERROR, other.to_string()),
    }
}

pub async fn decide(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path(id): Path<String>,
    Json(b): Json<DecisionBody>,
) -> ApiResult<Json<Value>> {
    let op = s.operator(&headers)?;
    let approval: ApprovalId = parse(&id, "approval id")?;
    let verdict = match (b.verdict.as_str(), b.strategy) {
        ("approve", None) => Verdict::Approve,
        ("reject", None) => Verdict::Reject,
        ("modify", Some(strategy)) => Verdict::Modify { strategy },
        ("modify", None) => return Err(bad_request("modify needs a strategy".into())),
        (v @ ("approve" | "reject"), Some(_)) => {
            return Err(bad_request(format!("{v} takes no strategy")));
        }
        (v, _) => {
            return Err(bad_request(format!(
                "verdict `{v}`: expected approve, reject or modify"
            )));
        }
    };
    let note = note(b.note)?;
    let known = s
        .service
        .read(|mc| mc.pending().any(|p| p.request.approval == approval));
    if !known {
        return Err(not_found(format!("no pending approval {approval}")));
    }
    let detail = json!({ "approval": approval, "verdict": verdict, "note": note });
    s.audit(&op, "decision", detail.clone(), "submitted")?;
    let (result, now) = s.service.apply(MissionInput::Decision {
        approval: approval.clone(),
        verdict: verdict.clone(),
        operator: op.clone(),
        note: note.clone(),
    });
    let result = result.map(|_| now);
    match result {
        Ok(now) => {
            s.audit(&op, "decision", detail, "applied")?;
            Ok(Json(json!({
                "approval": approval,
                "verdict": verdict,
                "operator": op,
                "decided_at_s": now.as_secs_f64(),
            })))
        }
        Err(e) => {
            s.audit(&op, "refused", detail, &e.to_string())?;
            Err(mission_error(e))
        }
    }
}

async fn act(
    s: &Shared,
    op: String,
    action: OperatorAction,
    note: Option<String>,
) -> ApiResult<Json<Value>> {
    let detail = json!({ "action": action, "note": note });
    s.audit(&op, "action", detail.clone(), "submitted")?;
    let (r, now) = s.service.apply(MissionInput::Operator {
        action: action.clone(),
        operator: op.clone(),
        note: note.clone(),
    });
    let r = r.map(|summary| (summary, now));
    match r {
        Ok((summary, now)) => {
            s.audit(&op, "action", detail, &summary)?;
            Ok(Json(json!({
                "operator": op,
                "action": action,
                "result": summary,
                "at_s": now.as_secs_f64(),
            })))
        }
        Err(e) => {
            s.audit(&op, "refused", detail, &e.to_string())?;
            Err(mission_error(e))
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoteBody {
    #[serde(default)]
    note: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdjustBody {
    strategy: Strategy,
    /// `boost`, `reduce` or `reset`.
    action: String,
    /// Eq. 2's γ magnitude; default 0.5 for a boost, 0.3 for a reduction.
    #[serde(default)]
    gamma: Option<f64>,
    #[serde(default)]
    note: Option<String>,
}

pub async fn adjust(
    State(s): State<Shared>,
    headers: HeaderMap,
    Json(b): Json<AdjustBody>,
) -> ApiResult<Json<Value>> {
    let op = s.operator(&headers)?;
    let action = match b.action.as_str() {
        "boost" => OperatorAction::Boost {
            strategy: b.strategy,
            gamma: b.gamma.unwrap_or(0.5),
        },
        "reduce" => OperatorAction::Reduce {
            strategy: b.strategy,
            gamma: b.gamma.unwrap_or(0.3),
        },
        "reset" => OperatorAction::ResetBelief,
        other => {
            return Err(bad_request(format!(
                "action `{other}`: expected boost, reduce or reset"
            )));
        }
    };
    act(&s, op, action, note(b.note)?).await
}

pub async fn reset(
    State(s): State<Shared>,
    headers: HeaderMap,
    Json(b): Json<NoteBody>,
) -> ApiResult<Json<Value>> {
    let op = s.operator(&headers)?;
    act(&s, op, OperatorAction::ResetBelief, note(b.note)?).await
}

pub async fn recall(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path(id): Path<String>,
    Json(b): Json<NoteBody>,
) -> ApiResult<Json<Value>> {
    let op = s.operator(&headers)?;
    let drone: DroneId = parse(&id, "drone id")?;
    act(&s, op, OperatorAction::Recall { drone }, note(b.note)?).await
}

pub async fn release(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path(id): Path<String>,
    Json(b): Json<NoteBody>,
) -> ApiResult<Json<Value>> {
    let op = s.operator(&headers)?;
    let drone: DroneId = parse(&id, "drone id")?;
    act(&s, op, OperatorAction::Release { drone }, note(b.note)?).await
}

pub async fn pause(
    State(s): State<Shared>,
    headers: HeaderMap,
    Json(b): Json<NoteBody>,
) -> ApiResult<Json<Value>> {
    let op = s.operator(&headers)?;
    act(&s, op, OperatorAction::Pause, note(b.note)?).await
}

pub async fn resume(
    State(s): State<Shared>,
    headers: HeaderMap,
    Json(b): Json<NoteBody>,
) -> ApiResult<Json<Value>> {
    let op = s.operator(&headers)?;
    act(&s, op, OperatorAction::Resume, note(b.note)?).await
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DispatchBody {
    drone: DroneId,
    #[serde(default)]
    note: Option<String>,
}

pub async fn dispatch(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path(id): Path<String>,
    Json(b): Json<DispatchBody>,
) -> ApiResult<Json<Value>> {
    let op = s.operator(&headers)?;
    let task: TaskId = parse(&id, "task id")?;
    act(
        &s,
        op,
        OperatorAction::Dispatch {
            task,
            drone: b.drone,
        },
        note(b.note)?,
    )
    .await
}
