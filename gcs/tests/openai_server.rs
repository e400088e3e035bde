//! The OpenAI-compatible backend against a real OpenAI-compatible server, not a scripted
//! fake: llama.cpp (llama-cpp-python's server, `$CAIRN_LLAMA_PYTHON` from the opt-in
//! `.ci/setup.d/llama.sh`) serving the SmolLM2 GGUF (`$CAIRN_SMOLLM2_GGUF`) on a free loopback
//! port, driven through `cairn-gcs assess --reasoner openai:URL` on the paper's red hat in the
//! lake (low `C_cv`, so stage 2 asks too). Every stage that asks is answered by the model over
//! HTTP (no transport or HTTP failure), the server honours the structured-output request
//! (every answer is one JSON object), and the assessment is complete and valid.
//!
//! Skipped with a printed reason when the server or the model file is missing (CI does not
//! build llama.cpp: a cold build took 14 min on the loaded 2-core box), unless
//! `CAIRN_REQUIRE_LLAMA_SERVER=1`.
//! What that server does differently from OpenAI (`response_format` of type `json_schema`
//! refused with HTTP 500; `json_object` with a `schema` accepted and decoded under a grammar)
//! is also emulated over real HTTP by a fake here, so CI checks the client's fallback.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::extract::State;
use axum::http::StatusCode;
use axum::routing::post;
use axum::{Json, Router};
use serde_json::{Value, json};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cairn-gcs"))
}

fn ex(p: &str) -> String {
    format!("{}/examples/{p}", env!("CARGO_MANIFEST_DIR"))
}

/// The server's python and the GGUF file, or `None` (skipped) with the reason printed.
fn server_parts() -> Option<(PathBuf, PathBuf)> {
    let required = std::env::var("CAIRN_REQUIRE_LLAMA_SERVER").is_ok_and(|v| v == "1");
    let file = |var: &str, how: &str| -> Result<PathBuf, String> {
        match std::env::var_os(var) {
            Some(p) if PathBuf::from(&p).is_file() => Ok(PathBuf::from(p)),
            Some(p) => Err(format!(
                "${var} = {} is not a file",
                PathBuf::from(p).display()
            )),
            None => Err(format!("${var} is not set ({how})")),
        }
    };
    let parts = file(
        "CAIRN_LLAMA_PYTHON",
        "llama.cpp's server is opt-in: `CAIRN_LLAMA=1 . .ci/setup` builds llama-cpp-python, ~15 min cold",
    )
    .and_then(|py| {
        file("CAIRN_SMOLLM2_GGUF", "run .ci/setup.d/llm.sh").map(|gguf| (py, gguf))
    });
    match parts {
        Ok(p) => Some(p),
        Err(reason) => {
            assert!(!required, "CAIRN_REQUIRE_LLAMA_SERVER=1 but {reason}");
            eprintln!("skipped: {reason}");
            None
        }
    }
}

/// The server process; killed when the test ends, passed or not.
struct Server {
    child: Child,
    log: PathBuf,
    url: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Server {
    fn log_tail(&self) -> String {
        let bytes = std::fs::read(&self.log).unwrap_or_default();
        String::from_utf8_lossy(&bytes[bytes.len().saturating_sub(3000)..]).into_owned()
    }
}

fn start(python: &PathBuf, gguf: &PathBuf, dir: &std::path::Path) -> Server {
    // A free port: bind, read, release (the server binds it a moment later).
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let log = dir.join("server.log");
    let out = std::fs::File::create(&log).unwrap();
    let child = Command::new(python)
        .args(["-m", "llama_cpp.server", "--model"])
        .arg(gguf)
        .args(["--host", "127.0.0.1", "--port", &port.to_string()])
        // One thread: llama.cpp's threads wait for each other at every operation, and on a
        // shared 2-core box a second thread made it 5-10x slower, not faster.
        .args([
            "--n_ctx",
            "4096",
            "--n_threads",
            "1",
            "--n_threads_batch",
            "1",
        ])
        .stdin(Stdio::null())
        .stdout(out.try_clone().unwrap())
        .stderr(out)
        .spawn()
        .expect("starting llama_cpp.server");
    let mut s = Server {
        child,
        log,
        url: format!("http://127.0.0.1:{port}"),
    };
    let http = reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(2))
        .build()
        .unwrap();
    let t = Instant::now();
    loop {
        if let Some(status) = s.child.try_wait().unwrap() {
            panic!("llama_cpp.server exited ({status}):\n{}", s.log_tail());
        }
        if http
            .get(format!("{}/v1/models", s.url))
            .send()
            .is_ok_and(|r| r.status().is_success())
        {
            break;
        }
        assert!(
            t.elapsed() < Duration::from_secs(180),
            "llama_cpp.server not up after 180 s:\n{}",
            s.log_tail()
        );
        std::thread::sleep(Duration::from_millis(300));
    }
    eprintln!(
        "llama_cpp.server up at {} in {:.1} s",
        s.url,
        t.elapsed().as_secs_f64()
    );
    s
}

#[test]
fn a_real_llama_cpp_server_answers_every_stage() {
    let Some((python, gguf)) = server_parts() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let server = start(&python, &gguf, dir.path());
    // Two guidance entries per stage and BM25 only, as the local backend's test; no key; one
    // request at a time (the server runs one anyway); no retry, so a failure shows.
    let cfg = dir.path().join("gcs.toml");
    std::fs::write(
        &cfg,
        "[pipeline]\nretrieval_k = 2\n\n[pipeline.retriever]\ndense = false\n\n\
         [openai]\nmodel = \"smollm2\"\napi_key_env = \"CAIRN_NO_KEY\"\ntimeout_ms = 300000\n\
         max_retries = 0\nmax_concurrency = 1\nmax_tokens = 256\n",
    )
    .unwrap();
    let girl = ex("lost_girl/briefing.json");
    let clue = bin()
        .args([
            "clue",
            "--briefing",
            &girl,
            "--library-clue",
            "red_hat_in_water",
        ])
        .args(["--location", "water", "--c-cv", "0.35"])
        .output()
        .unwrap();
    assert!(
        clue.status.success(),
        "{}",
        String::from_utf8_lossy(&clue.stderr)
    );
    let clue_path = dir.path().join("clue.json");
    std::fs::write(&clue_path, &clue.stdout).unwrap();

    let t = Instant::now();
    let out = bin()
        .arg("--config")
        .arg(&cfg)
        .args(["assess", "--briefing", &girl, "--clue"])
        .arg(&clue_path)
        .args(["--reasoner", &format!("openai:{}", server.url)])
        .output()
        .unwrap();
    let secs = t.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "{}\nserver log:\n{}",
        String::from_utf8_lossy(&out.stderr),
        server.log_tail()
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let a = &v["assessment"];
    eprintln!(
        "assess through llama.cpp: {secs:.1} s, counts {}",
        a["counts"]
    );
    assert!(
        a["backend"].as_str().unwrap().starts_with("openai:"),
        "{}",
        a["backend"]
    );
    let mut asked = 0;
    for s in a["stages"].as_array().unwrap() {
        let attempts = s["attempts"].as_array().unwrap();
        eprintln!(
            "stage {} {}: {} attempts",
            s["stage"],
            s["source"],
            attempts.len()
        );
        for at in attempts {
            let outcome = at["outcome"]["outcome"].as_str().unwrap();
            eprintln!("  {outcome}: {}", at["raw"]);
            // Failed is the backend's own failure (transport, HTTP status, no content): none.
            assert_ne!(
                outcome,
                "failed",
                "stage {}: {}\nserver log:\n{}",
                s["stage"],
                at["outcome"],
                server.log_tail()
            );
            // The server decoded under the schema it was sent: one JSON object each time.
            let raw: Result<Value, _> = serde_json::from_str(at["raw"].as_str().unwrap());
            assert!(
                raw.is_ok_and(|r| r.is_object()),
                "stage {}: structured output not honoured: {}",
                s["stage"],
                at["raw"]
            );
        }
        if !attempts.is_empty() {
            asked += 1;
            // The model's answer was used, or every answer failed validation (a tiny model
            // may cite an entry it was not shown): never a fallback for transport reasons.
            assert!(
                s["source"] == "model"
                    || attempts
                        .iter()
                        .all(|at| at["outcome"]["outcome"] == "invalid"),
                "stage {}: {}",
                s["stage"],
                s["source"]
            );
        }
    }
    // Stage 2 (re-classification, low C_cv), 3, 4, 5 and the three advocates.
    assert_eq!(asked, 7, "stages asked: {}", a["stages"]);
    assert!(a["counts"]["model_calls"].as_u64().unwrap() >= 7);
    // At least one stage's answer was the model's own and was used.
    assert!(
        a["stages"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s["source"] == "model"),
        "{}",
        a["stages"]
    );
    // The assessment is complete: a decision, a plan in one of the five strategies.
    assert!(
        ["act", "act_and_notify", "ask_human", "queue", "ignore"]
            .contains(&a["decision"]["kind"].as_str().unwrap()),
        "{}",
        a["decision"]
    );
    assert!(
        ["trail", "shelter", "waterways", "contour", "region"]
            .contains(&a["plan"]["strategy"].as_str().unwrap()),
        "{}",
        a["plan"]
    );
}

/// Valid answers for the red hat in the lake, told apart by the schema's properties (the
/// `json_object` form carries no schema name).
fn good(schema: &Value) -> Value {
    let has = |k: &str| properties(schema)[k].is_object();
    if has("label") {
        json!({"label": "hat", "confidence": "high", "description": "a red hat floating near the shore"})
    } else if has("relevance") {
        json!({"relevance": "high", "matches": ["red hat"], "mismatches": [], "rationale": "The girl wore a red hat.", "cited": []})
    } else if has("implication") {
        json!({"implication": "she may be at the lake", "c_interp": "high", "strategy": "waterways", "cited": []})
    } else if has("tasks") {
        json!({"strategy": "waterways", "tasks": [
            {"action": "shoreline", "lat": 40.3455, "lon": -105.68, "radius_m": 120.0, "altitude_m": 35.0, "drones": 1, "feature": "lake"},
            {"action": "area_sweep", "lat": 40.3455, "lon": -105.68, "radius_m": 120.0, "altitude_m": 35.0, "drones": 3, "feature": "lake"}
        ], "rationale": "Search the shoreline and sweep the lake.", "cited": []})
    } else {
        json!({"vote": "approve", "concerns": [], "rationale": "No concern with this plan."})
    }
}

/// A schema's top-level properties (schemars puts them behind a `$ref` into `$defs`).
fn properties(schema: &Value) -> &Value {
    match schema["$ref"]
        .as_str()
        .and_then(|r| r.strip_prefix("#/$defs/"))
    {
        Some(name) => &schema["$defs"][name]["properties"],
        None => &schema["properties"],
    }
}

/// llama-cpp-python 0.3.38's answer to `response_format`: its type allows `text` and
/// `json_object` only, and the validation error comes back as HTTP 500 (its error handler's
/// body, as the real server sent it); `json_object`'s `schema` becomes its grammar.
async fn like_llama_cpp_python(
    State(log): State<Arc<Mutex<Vec<Value>>>>,
    Json(body): Json<Value>,
) -> (StatusCode, Json<Value>) {
    log.lock().unwrap().push(body["response_format"].clone());
    let rf = &body["response_format"];
    if !rf.is_null() && rf["type"] != "json_object" && rf["type"] != "text" {
        let message = format!(
            "1 validation error:\n  {{'type': 'literal_error', 'loc': ('body', 'response_format', \
             'type'), 'msg': \"Input should be 'text' or 'json_object'\", 'input': {}}}",
            rf["type"]
        );
        return (
            StatusCode::INTERNAL_SERVER_ERROR,
            Json(
                json!({"error": {"message": message, "type": "internal_server_error",
                "param": null, "code": null}}),
            ),
        );
    }
    let content = good(&rf["schema"]).to_string();
    (
        StatusCode::OK,
        Json(
            json!({"id": "chatcmpl-x", "object": "chat.completion", "model": "smollm2",
            "choices": [{"index": 0, "message": {"role": "assistant", "content": content},
                "finish_reason": "stop"}],
            "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}}),
        ),
    )
}

#[test]
fn a_server_that_refuses_json_schema_gets_json_object_with_the_schema() {
    let log: Arc<Mutex<Vec<Value>>> = Arc::default();
    let state = log.clone();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            tx.send(listener.local_addr().unwrap()).unwrap();
            let app = Router::new()
                .route("/v1/chat/completions", post(like_llama_cpp_python))
                .with_state(state);
            axum::serve(listener, app).await.unwrap();
        });
    });
    let addr = rx.recv_timeout(Duration::from_secs(10)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("gcs.toml");
    std::fs::write(
        &cfg,
        "[pipeline.retriever]\ndense = false\n\n[openai]\napi_key_env = \"CAIRN_NO_KEY\"\n",
    )
    .unwrap();
    let out = bin()
        .arg("--config")
        .arg(&cfg)
        .args(["assess", "--briefing", &ex("lost_girl/briefing.json")])
        .args(["--clue", &ex("lost_girl/red_hat_water.json")])
        .args(["--reasoner", &format!("openai:http://{addr}")])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let a = &v["assessment"];
    // Stages 3, 4, 5 and the three advocates (stage 2 skipped: C_cv 0.85), every one
    // answered by the model, none retried or replaced.
    assert_eq!(a["counts"]["model_calls"], 6, "{}", a["counts"]);
    assert_eq!(a["counts"]["fallbacks"], 0, "{}", a["stages"]);
    for s in a["stages"].as_array().unwrap() {
        if !s["attempts"].as_array().unwrap().is_empty() {
            assert_eq!(s["source"], "model", "{}", s);
        }
    }
    assert_eq!(a["decision"]["kind"], "ask_human");
    // The first request asked for json_schema and was refused; every later one (the
    // refused request again, then the other five) sent json_object with the stage's schema.
    let log = log.lock().unwrap();
    assert_eq!(log.len(), 7, "{log:?}");
    assert_eq!(log[0]["type"], "json_schema");
    for rf in &log[1..] {
        assert_eq!(rf["type"], "json_object", "{rf}");
        assert!(properties(&rf["schema"]).is_object(), "{rf}");
    }
}
