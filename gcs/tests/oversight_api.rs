//! The oversight HTTP API, every endpoint, in-process (`tower::ServiceExt::oneshot`) over the
//! embedded lost-girl mission. The console uses exactly these endpoints.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures

use std::sync::Arc;

use axum::Router;
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use cairn_gcs::mission::{MissionConfig, UnattendedPolicy};
use cairn_gcs::oversight::example::Scenario;
use cairn_gcs::oversight::{OperatorConfig, OversightConfig, auth, router_with};
use cairn_gcs::service::{MissionClock, MissionService};
use cairn_proto::{
    ClueReport, DroneId, Envelope, Message, MessageId, MissionTime, NodeId, Strategy, Thumbnail,
};
use serde_json::{Value, json};
use tower::ServiceExt;

struct Fixture {
    app: Router,
    service: Arc<MissionService>,
    scenario: Scenario,
    audit: std::path::PathBuf,
    _dir: tempfile::TempDir,
}

fn fixture_with(static_dir: Option<std::path::PathBuf>) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let scenario = Scenario::named("lost-girl").unwrap();
    let mc = scenario
        .mission(MissionConfig {
            unattended: UnattendedPolicy::AlwaysWait,
            drone_timeout_s: 1e6,
            ..MissionConfig::default()
        })
        .unwrap();
    // A very slow clock: mission time barely moves during a test.
    let service = MissionService::new(mc, MissionClock::new(1.0, MissionTime::ZERO));
    let audit = dir.path().join("audit.jsonl");
    let cfg = OversightConfig {
        audit_log: audit.clone(),
        static_dir: static_dir.unwrap_or_else(|| dir.path().join("no-such-dist")),
        operators: vec![OperatorConfig {
            name: "ana".into(),
            password_hash: auth::hash_password("s3cret pass").unwrap(),
        }],
        ..OversightConfig::default()
    };
    let app = router_with(service.clone(), cfg, scenario.layers().unwrap()).unwrap();
    Fixture {
        app,
        service,
        scenario,
        audit,
        _dir: dir,
    }
}

fn fixture() -> Fixture {
    fixture_with(None)
}

impl Fixture {
    async fn call(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        body: Option<Value>,
    ) -> (StatusCode, Value) {
        let mut req = Request::builder().method(method).uri(path);
        if let Some(t) = token {
            req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
        }
        let req = match body {
            Some(b) => req
                .header(header::CONTENT_TYPE, "application/json")
                .body(Body::from(b.to_string()))
                .unwrap(),
            None => req.body(Body::empty()).unwrap(),
        };
        let resp = self.app.clone().oneshot(req).await.unwrap();
        let status = resp.status();
        let bytes = axum::body::to_bytes(resp.into_body(), 10 << 20)
            .await
            .unwrap();
        let v = serde_json::from_slice(&bytes)
            .unwrap_or(Value::String(String::from_utf8_lossy(&bytes).into()));
        (status, v)
    }

    async fn get(&self, path: &str) -> Value {
        let (s, v) = self.call("GET", path, None, None).await;
        assert_eq!(s, StatusCode::OK, "{path}: {v}");
        v
    }

    async fn sign_in(&self) -> String {
        let (s, v) = self
            .call(
                "POST",
                "/api/session",
                None,
                Some(json!({"username": "ana", "password": "s3cret pass"})),
            )
            .await;
        assert_eq!(s, StatusCode::OK, "{v}");
        v["token"].as_str().unwrap().to_string()
    }

    /// The scenario's clue `i` (KB order: doll, spectacles, boots, bicycle, red cloth,
    /// red hat) reported by uav-3.
    fn report(&self, i: usize, id: u128) -> ClueReport {
        let r = self.scenario.clues[i].clone();
        let env = Envelope::new(
            MessageId::from_u128(id),
            NodeId::Drone(DroneId::new("uav-3").unwrap()),
            id as u64,
            MissionTime::ZERO,
            Message::ClueReport(r.clone()),
        );
        deliver(&self.service, env);
        r
    }

    fn audit_lines(&self) -> Vec<Value> {
        std::fs::read_to_string(&self.audit)
            .unwrap_or_default()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }
}

/// A drone's envelope as the MQTT shell hands it to the service.
fn deliver(service: &MissionService, env: Envelope) {
    let NodeId::Drone(drone) = env.sender.clone() else {
        panic!("not a drone's envelope");
    };
    let mission = service.read(|mc| mc.context().briefing.mission.clone());
    let channel = env.message.channel();
    let (r, _) = service.apply(cairn_gcs::mission::MissionInput::Envelope {
        topic: cairn_proto::topics::drone_topic(&mission, &drone, channel),
        payload: String::from_utf8(cairn_proto::encode(&env)).unwrap(),
    });
    r.unwrap();
}

const RED_HAT: usize = 5;
const DOLL: usize = 0;

#[tokio::test]
async fn reads_state_map_belief_drones_queue_and_health() {
    let f = fixture();
    let h = f.get("/api/health").await;
    assert_eq!(h["ok"], true);
    let s = f.get("/api/state").await;
    assert_eq!(s["mission"], "lost-girl-bear-lake");
    assert_eq!(s["active_strategy"], "region");
    assert_eq!(s["drones"].as_array().unwrap().len(), 7);
    assert!(
        s["tasks"]
            .as_array()
            .unwrap()
            .iter()
            .any(|t| t["phase"] == "assigned")
    );
    assert_eq!(s["approvals"].as_array().unwrap().len(), 0);
    assert_eq!(s["paused"], false);
    let m = f.get("/api/map").await;
    let kinds: Vec<&str> = m["features"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["properties"]["kind"].as_str().unwrap())
        .collect();
    for k in [
        "geofence",
        "ring",
        "lake",
        "trail",
        "landcover",
        "lkp",
        "home",
        "waterway",
        "structure",
    ] {
        assert!(kinds.contains(&k), "map lacks {k}: {kinds:?}");
    }
    assert_eq!(kinds.iter().filter(|k| **k == "ring").count(), 4);
    assert!(
        !kinds.contains(&"elevation_grid"),
        "the elevation grid is not drawn"
    );
    let b = f.get("/api/belief").await;
    assert_eq!(b["dominant"], "region");
    let sum: f64 = ["trail", "shelter", "waterways", "contour", "region"]
        .iter()
        .map(|s| b["distribution"][s].as_f64().unwrap())
        .sum();
    assert!((sum - 1.0).abs() < 1e-9);
    assert_eq!(b["history"][0]["cause"]["kind"], "initial");
    let d = f.get("/api/drones").await;
    assert_eq!(d.as_array().unwrap().len(), 7);
    let q = f.get("/api/queue").await;
    assert!(
        q.as_array()
            .unwrap()
            .iter()
            .all(|t| t["state"] != "awaiting_human")
    );
    let (s, _) = f.call("GET", "/api/nothing-here", None, None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn sign_in_is_required_to_decide_and_refusals_are_401() {
    let f = fixture();
    f.report(RED_HAT, 1);
    let a = f.get("/api/approvals").await;
    let id = a[0]["approval"].as_str().unwrap().to_string();
    let path = format!("/api/approvals/{id}/decision");
    let (s, _) = f
        .call("POST", &path, None, Some(json!({"verdict": "approve"})))
        .await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    let (s, _) = f
        .call(
            "POST",
            &path,
            Some("forged-token"),
            Some(json!({"verdict": "approve"})),
        )
        .await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    let (s, _) = f
        .call(
            "POST",
            "/api/session",
            None,
            Some(json!({"username": "ana", "password": "nope"})),
        )
        .await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    for (m, p) in [
        ("POST", "/api/swarm/pause"),
        ("POST", "/api/belief/reset"),
        ("POST", "/api/drones/uav-1/recall"),
        ("GET", "/api/audit"),
    ] {
        let (s, _) = f.call(m, p, None, Some(json!({}))).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{m} {p}");
    }
    // Still pending: nothing was decided.
    assert_eq!(f.get("/api/approvals").await.as_array().unwrap().len(), 1);
    let t = f.sign_in().await;
    let (s, who) = f.call("GET", "/api/session", Some(&t), None).await;
    assert_eq!((s, who["operator"].as_str()), (StatusCode::OK, Some("ana")));
    let (s, _) = f.call("DELETE", "/api/session", Some(&t), None).await;
    assert_eq!(s, StatusCode::OK);
    let (s, _) = f.call("GET", "/api/session", Some(&t), None).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED, "signed out");
    let log = f.audit_lines();
    assert!(
        log.iter()
            .any(|e| e["event"] == "sign_in_failed" && e["operator"] == "ana")
    );
    assert!(log.iter().any(|e| e["event"] == "sign_in"));
    assert!(log.iter().any(|e| e["event"] == "sign_out"));
}

#[tokio::test]
async fn red_hat_approval_shows_everything_and_approve_switches_to_waterways() {
    let f = fixture();
    let t = f.sign_in().await;
    let hat = f.report(RED_HAT, 1);
    let a = f.get("/api/approvals").await;
    let a = &a[0];
    assert_eq!(a["request"]["subject"]["kind"], "strategy_switch");
    assert_eq!(a["request"]["subject"]["from"], "region");
    assert_eq!(a["request"]["subject"]["to"], "waterways");
    assert!(!a["request"]["rationale"].as_str().unwrap().is_empty());
    assert_eq!(a["clue"]["clue"], json!(hat.clue));
    assert!(a["cost"]["flight_minutes"].as_f64().unwrap() > 0.0);
    assert!(!a["plan"]["tasks"].as_array().unwrap().is_empty());
    assert!(a["advocates"].as_array().unwrap().len() == 3);
    assert_eq!(a["deadline_s"], Value::Null, "always-wait: no deadline");
    assert!(
        !a["tasks"].as_array().unwrap().is_empty(),
        "the plan's tasks wait in the planner"
    );
    let q = f.get("/api/queue").await;
    assert!(
        q.as_array()
            .unwrap()
            .iter()
            .any(|t| t["state"] == "awaiting_human")
    );
    let before = f.get("/api/belief").await;
    let id = a["approval"].as_str().unwrap();
    let (s, r) = f
        .call(
            "POST",
            &format!("/api/approvals/{id}/decision"),
            Some(&t),
            Some(json!({"verdict": "approve", "note": "hat matches"})),
        )
        .await;
    assert_eq!(s, StatusCode::OK, "{r}");
    assert_eq!(r["operator"], "ana");
    let after = f.get("/api/belief").await;
    assert!(
        after["distribution"]["waterways"].as_f64().unwrap()
            > before["distribution"]["waterways"].as_f64().unwrap()
    );
    assert_eq!(after["active_strategy"], "waterways");
    let last = after["history"].as_array().unwrap().last().unwrap().clone();
    assert_eq!(last["cause"]["kind"], "clue");
    assert_eq!(last["strategy"], "waterways");
    assert!(f.get("/api/approvals").await.as_array().unwrap().is_empty());
    // Recorded with who and when, in the timeline and in the audit log.
    let tl = f.get("/api/timeline?category=approval").await;
    let decided = tl
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["kind"] == "approval_decided")
        .unwrap();
    assert_eq!(decided["operator"], "ana");
    assert!(
        decided["rationale"]
            .as_str()
            .unwrap()
            .contains("hat matches")
    );
    assert!(
        tl.as_array()
            .unwrap()
            .iter()
            .all(|e| e["category"] == "approval")
    );
    let log = f.audit_lines();
    let applied = log
        .iter()
        .find(|e| e["event"] == "decision" && e["outcome"] == "applied")
        .unwrap();
    assert_eq!(applied["operator"], "ana");
    assert_eq!(applied["detail"]["verdict"]["verdict"], "approve");
    assert!(applied["wall_ms"].as_u64().unwrap() > 0);
    // Deciding twice: the approval is gone.
    let (s, _) = f
        .call(
            "POST",
            &format!("/api/approvals/{id}/decision"),
            Some(&t),
            Some(json!({"verdict": "approve"})),
        )
        .await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    let (s, audit) = f.call("GET", "/api/audit?limit=3", Some(&t), None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(audit.as_array().unwrap().len(), 3);
}

#[tokio::test]
async fn a_rejected_clue_does_not_update_the_belief() {
    let f = fixture();
    let t = f.sign_in().await;
    f.report(RED_HAT, 1);
    let before = f.get("/api/belief").await;
    let id = f.get("/api/approvals").await[0]["approval"]
        .as_str()
        .unwrap()
        .to_string();
    let (s, _) = f
        .call(
            "POST",
            &format!("/api/approvals/{id}/decision"),
            Some(&t),
            Some(json!({"verdict": "reject", "note": "hat is not hers"})),
        )
        .await;
    assert_eq!(s, StatusCode::OK);
    let after = f.get("/api/belief").await;
    assert_eq!(after["distribution"], before["distribution"]);
    assert_eq!(after["revision"], before["revision"]);
    assert_eq!(after["active_strategy"], "region");
    let q = f.get("/api/queue").await;
    assert!(
        q.as_array()
            .unwrap()
            .iter()
            .all(|t| t["state"] != "awaiting_human"),
        "rejected tasks are dropped"
    );
}

#[tokio::test]
async fn modify_adopts_the_operators_strategy_and_bad_verdicts_are_400() {
    let f = fixture();
    let t = f.sign_in().await;
    f.report(RED_HAT, 1);
    let id = f.get("/api/approvals").await[0]["approval"]
        .as_str()
        .unwrap()
        .to_string();
    let path = format!("/api/approvals/{id}/decision");
    for bad in [
        json!({"verdict": "modify"}),
        json!({"verdict": "maybe"}),
        json!({"verdict": "approve", "strategy": "trail"}),
    ] {
        let (s, _) = f.call("POST", &path, Some(&t), Some(bad.clone())).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{bad}");
    }
    let (s, _) = f
        .call(
            "POST",
            &path,
            Some(&t),
            Some(json!({"verdict": "modify", "strategy": "shelter"})),
        )
        .await;
    assert_eq!(s, StatusCode::OK);
    let b = f.get("/api/belief").await;
    assert_eq!(b["active_strategy"], "shelter");
    assert_eq!(
        b["history"].as_array().unwrap().last().unwrap()["strategy"],
        "shelter"
    );
}

#[tokio::test]
async fn clue_list_detail_trace_and_thumbnail() {
    let f = fixture();
    let doll = f.report(DOLL, 1);
    let list = f.get("/api/clues").await;
    assert_eq!(list.as_array().unwrap().len(), 1);
    assert_eq!(list[0]["label"], json!(doll.label));
    let d = f.get(&format!("/api/clues/{}", doll.clue)).await;
    let stages = d["assessment"]["stages"].as_array().unwrap();
    assert!(stages.len() >= 5, "stage-by-stage trace: {stages:?}");
    assert!(
        !d["assessment"]["decision"]["rationale"]
            .as_array()
            .unwrap()
            .is_empty()
    );
    assert_eq!(d["summary"]["has_thumbnail"], false);
    assert_eq!(
        d["belief_updates"].as_array().unwrap().len(),
        1,
        "the doll updates the belief"
    );
    let (s, _) = f
        .call(
            "GET",
            &format!("/api/clues/{}/thumbnail", doll.clue),
            None,
            None,
        )
        .await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    let (s, _) = f.call("GET", "/api/clues/not-a-clue-id", None, None).await;
    assert!(s == StatusCode::NOT_FOUND || s == StatusCode::BAD_REQUEST);
    // A report with an image: served as JPEG.
    let mut r = f.scenario.clues[4].clone();
    let jpeg = vec![0xFF, 0xD8, 0xFF, 0xE0, 1, 2, 3, 0xFF, 0xD9];
    r.thumbnail = Some(Thumbnail {
        jpeg: jpeg.clone(),
        width: 8,
        height: 8,
    });
    let env = Envelope::new(
        MessageId::from_u128(77),
        NodeId::Drone(DroneId::new("uav-2").unwrap()),
        77,
        MissionTime::ZERO,
        Message::ClueReport(r.clone()),
    );
    deliver(&f.service, env);
    let resp = f
        .app
        .clone()
        .oneshot(
            Request::get(format!("/api/clues/{}/thumbnail", r.clue))
                .body(Body::empty())
                .unwrap(),
        )
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert_eq!(resp.headers()[header::CONTENT_TYPE], "image/jpeg");
    let bytes = axum::body::to_bytes(resp.into_body(), 1 << 20)
        .await
        .unwrap();
    assert_eq!(bytes.as_ref(), jpeg.as_slice());
}

#[tokio::test]
async fn operator_actions_boost_reduce_reset_recall_pause_dispatch() {
    let f = fixture();
    let t = f.sign_in().await;
    let p = |b: &Value, s: &str| b["distribution"][s].as_f64().unwrap();
    let b0 = f.get("/api/belief").await;
    let (s, r) = f
        .call("POST", "/api/belief/adjust", Some(&t), Some(json!({"strategy": "shelter", "action": "boost", "gamma": 0.5, "note": "cabins reported"})))
        .await;
    assert_eq!(s, StatusCode::OK, "{r}");
    let b1 = f.get("/api/belief").await;
    assert!(p(&b1, "shelter") > p(&b0, "shelter"));
    let last = b1["history"].as_array().unwrap().last().unwrap().clone();
    assert_eq!(last["cause"]["kind"], "operator");
    assert_eq!(last["cause"]["operator"], "ana");
    assert!((last["gamma"].as_f64().unwrap() - 0.5).abs() < 1e-12);
    let (s, _) = f
        .call(
            "POST",
            "/api/belief/adjust",
            Some(&t),
            Some(json!({"strategy": "region", "action": "reduce", "gamma": 0.3})),
        )
        .await;
    assert_eq!(s, StatusCode::OK);
    let b2 = f.get("/api/belief").await;
    assert!(p(&b2, "region") < p(&b1, "region"));
    let (s, _) = f
        .call(
            "POST",
            "/api/belief/adjust",
            Some(&t),
            Some(json!({"strategy": "region", "action": "reduce", "gamma": 1.5})),
        )
        .await;
    assert_eq!(s, StatusCode::CONFLICT, "γ ≤ −1 would zero a strategy");
    let (s, _) = f
        .call("POST", "/api/belief/reset", Some(&t), Some(json!({})))
        .await;
    assert_eq!(s, StatusCode::OK);
    let b3 = f.get("/api/belief").await;
    assert_eq!(
        b3["distribution"], b0["distribution"],
        "reset = Eq. 1 prior again"
    );
    assert_eq!(
        b3["history"].as_array().unwrap().last().unwrap()["cause"]["kind"],
        "reset"
    );

    // Recall: the drone is taken off its task and sent home.
    let (s, _) = f
        .call(
            "POST",
            "/api/drones/uav-2/recall",
            Some(&t),
            Some(json!({"note": "low on battery"})),
        )
        .await;
    assert_eq!(s, StatusCode::OK);
    let d = f.get("/api/drones").await;
    let uav2 = d
        .as_array()
        .unwrap()
        .iter()
        .find(|d| d["drone"] == "uav-2")
        .unwrap();
    assert_eq!(uav2["recalled"], true);
    assert_eq!(uav2["task"], Value::Null);
    // What the action queued waits in the service's outbox for the MQTT shell.
    let home_sent = f.service.take_outbox().iter().any(|o| {
        matches!(&o.envelope.message, Message::TaskAssignment(a)
            if o.topic.ends_with("/uav-2/tasks") && a.kind == cairn_proto::TaskKind::ReturnHome)
    });
    assert!(home_sent);
    let (s, _) = f
        .call(
            "POST",
            "/api/drones/uav-2/recall",
            Some(&t),
            Some(json!({})),
        )
        .await;
    assert_eq!(s, StatusCode::CONFLICT);
    let (s, _) = f
        .call(
            "POST",
            "/api/drones/uav-2/release",
            Some(&t),
            Some(json!({})),
        )
        .await;
    assert_eq!(s, StatusCode::OK);
    let (s, _) = f
        .call(
            "POST",
            "/api/drones/uav-99/recall",
            Some(&t),
            Some(json!({})),
        )
        .await;
    assert_eq!(s, StatusCode::CONFLICT);

    // Pause / resume.
    let (s, _) = f
        .call("POST", "/api/swarm/pause", Some(&t), Some(json!({})))
        .await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(f.get("/api/state").await["paused"], true);
    let (s, _) = f
        .call("POST", "/api/swarm/pause", Some(&t), Some(json!({})))
        .await;
    assert_eq!(s, StatusCode::CONFLICT);
    let (s, _) = f
        .call("POST", "/api/swarm/resume", Some(&t), Some(json!({})))
        .await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(f.get("/api/state").await["paused"], false);

    // Dispatch a queued task to a chosen drone.
    let q = f.get("/api/queue").await;
    let task = q
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["state"] == "deferred" || t["state"] == "pending")
        .expect("some task is queued")["task"]
        .as_str()
        .unwrap()
        .to_string();
    let (s, r) = f
        .call(
            "POST",
            &format!("/api/queue/{task}/dispatch"),
            Some(&t),
            Some(json!({"drone": "uav-5"})),
        )
        .await;
    assert_eq!(s, StatusCode::OK, "{r}");
    let st = f.get("/api/state").await;
    let tv = st["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["task"] == json!(task))
        .unwrap();
    assert_eq!(tv["phase"], "assigned");
    assert_eq!(tv["drone"], "uav-5");
    let (s, _) = f
        .call(
            "POST",
            &format!("/api/queue/{task}/dispatch"),
            Some(&t),
            Some(json!({"drone": "uav-5"})),
        )
        .await;
    assert_eq!(s, StatusCode::CONFLICT, "no longer queued");

    // Each action is in the timeline with the operator, and in the audit log.
    let tl = f.get("/api/timeline?category=operator&limit=100").await;
    let actions: Vec<&str> = tl
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["action"]["action"].as_str().unwrap())
        .collect();
    for a in [
        "boost",
        "reduce",
        "reset_belief",
        "recall",
        "release",
        "pause",
        "resume",
        "dispatch",
    ] {
        assert!(actions.contains(&a), "{a} missing from {actions:?}");
    }
    assert!(
        tl.as_array()
            .unwrap()
            .iter()
            .all(|e| e["operator"] == "ana")
    );
    let refused = f
        .audit_lines()
        .into_iter()
        .filter(|e| e["event"] == "refused")
        .count();
    assert!(refused >= 4, "refusals are audited too");
    assert_eq!(f.service.read(|mc| mc.active_strategy()), Strategy::Region);
}

#[tokio::test]
async fn events_stream_sends_the_revision() {
    let f = fixture();
    let resp = f
        .app
        .clone()
        .oneshot(Request::get("/api/events").body(Body::empty()).unwrap())
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert!(
        resp.headers()[header::CONTENT_TYPE]
            .to_str()
            .unwrap()
            .starts_with("text/event-stream")
    );
    let mut body = resp.into_body().into_data_stream();
    use tokio_stream::StreamExt;
    let first = tokio::time::timeout(std::time::Duration::from_secs(5), body.next())
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    let text = String::from_utf8_lossy(&first).to_string();
    assert!(text.contains("event: revision"), "{text}");
    let rev0 = f.service.revision();
    assert!(text.contains(&format!("\"revision\":{rev0}")), "{text}");
    f.report(DOLL, 1);
    let next = tokio::time::timeout(std::time::Duration::from_secs(5), body.next())
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    let text = String::from_utf8_lossy(&next).to_string();
    assert!(
        text.contains(&format!("\"revision\":{}", rev0 + 1)),
        "{text}"
    );
}

#[tokio::test]
async fn static_console_is_served_or_explained() {
    let f = fixture();
    let (s, v) = f.call("GET", "/", None, None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(v.as_str().unwrap().contains("console not built"), "{v}");
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("index.html"),
        "<!doctype html><title>CAIRN test</title>",
    )
    .unwrap();
    let g = fixture_with(Some(dir.path().to_path_buf()));
    let (s, v) = g.call("GET", "/", None, None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(v.as_str().unwrap().contains("CAIRN test"));
    // The API still answers beside the static files.
    assert_eq!(g.get("/api/health").await["ok"], true);
}

#[tokio::test]
async fn real_listener_on_loopback() {
    let f = fixture();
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
    let body = tokio::task::spawn_blocking(move || {
        reqwest::blocking::get(format!("http://{addr}/api/health"))
            .unwrap()
            .text()
            .unwrap()
    })
    .await
    .unwrap();
    assert!(body.contains("\"ok\":true"), "{body}");
    tx.send(()).unwrap();
    server.await.unwrap().unwrap();
}

#[tokio::test]
async fn ending_the_mission_recalls_every_drone_and_health_says_so() {
    let f = fixture();
    let h = f.get("/api/health").await;
    assert_eq!(h["phase"], "searching");
    assert_eq!(h["drones"]["total"], 7);
    assert_eq!(h["pending_approvals"], 0);
    assert_eq!(
        h["broker_connected"], false,
        "no MQTT shell in this fixture"
    );
    let (s, _) = f
        .call("POST", "/api/mission/end", None, Some(json!({})))
        .await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    let t = f.sign_in().await;
    let (s, v) = f
        .call(
            "POST",
            "/api/mission/end",
            Some(&t),
            Some(json!({"note": "weather closing in"})),
        )
        .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert!(
        v["result"].as_str().unwrap().contains("weather closing in"),
        "{v}"
    );
    let homes = f
        .service
        .take_outbox()
        .iter()
        .filter(|o| {
            matches!(&o.envelope.message, Message::MissionCommand(c)
                if *c == cairn_proto::MissionCommand::ReturnHome)
        })
        .count();
    assert_eq!(homes, 7, "every drone is recalled");
    let h = f.get("/api/health").await;
    assert_eq!(h["phase"], "recalling");
    assert_eq!(
        h["drones"]["recall"]["pending"].as_array().unwrap().len(),
        7
    );
    // Twice is refused, and audited as refused.
    let (s, v) = f
        .call("POST", "/api/mission/end", Some(&t), Some(json!({})))
        .await;
    assert!(s.is_client_error(), "{s} {v}");
    assert!(f.audit_lines().iter().any(|l| l["event"] == "refused"));
}
