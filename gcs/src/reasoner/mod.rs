//! Reasoner backends behind one trait: the deterministic reasoner (default, no model), an
//! OpenAI-compatible HTTP client ([`openai`]) and a local GGUF model run in-process with
//! schema-constrained decoding ([`local`]). A backend turns a stage request (the
//! rendered prompt, the output schema, the typed facts) into raw text; the pipeline parses,
//! repairs, validates and, when it must, regenerates or falls back.

pub mod local;
pub mod openai;
pub mod runner;

use cairn_kb::Stage;

use crate::pipeline::deterministic::Deterministic;
use crate::pipeline::facts::StageFacts;

/// One request to a backend.
pub struct StageRequest<'a> {
    pub stage: Stage,
    /// The rendered stage prompt (world text inside `<untrusted_data>` blocks).
    pub prompt: &'a str,
    /// JSON schema of the expected answer.
    pub schema: &'a serde_json::Value,
    /// Name of the schema (OpenAI `response_format.json_schema.name`).
    pub schema_name: &'a str,
    /// The clue's thumbnail, for vision-capable backends (stage 2).
    pub image_jpeg: Option<&'a [u8]>,
    /// What narrows the answer (citable entries, map features, the area).
    pub scope: &'a StageScope,
    /// The typed facts (the deterministic reasoner reads these, never the prompt); `None`
    /// when the request left the mission core for a model backend.
    pub facts: Option<&'a StageFacts<'a>>,
}

/// What a stage's answer may refer to: the entries it may cite, the map's features, the
/// mission area's bounding box and the number of drones. Owned, so a request can travel to
/// a backend's worker thread.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageScope {
    /// Ids of the guidance entries retrieved for the stage.
    pub cited: Vec<String>,
    /// Names of the map's features.
    pub features: Vec<String>,
    /// (south, west, north, east) of the mission area, degrees.
    pub bbox: Option<(f64, f64, f64, f64)>,
    pub max_drones: usize,
}

/// Why a backend gave no answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error, serde::Serialize, serde::Deserialize)]
#[serde(tag = "error", content = "detail", rename_all = "snake_case")]
pub enum ReasonerError {
    #[error("timed out after {0} ms")]
    Timeout(u64),
    #[error("transport: {0}")]
    Transport(String),
    #[error("HTTP {status}: {body}")]
    Http { status: u16, body: String },
    #[error("bad response: {0}")]
    BadResponse(String),
    #[error("stage {0} is not supported by this backend")]
    Unsupported(Stage),
}

/// A bad field of a backend's settings (`[openai]`, `[local]`, `[reasoning]`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{section} config: field `{field}`: {message}")]
pub struct ConfigError {
    pub section: &'static str,
    pub field: &'static str,
    pub message: String,
}

impl ConfigError {
    pub fn new(section: &'static str, field: &'static str, message: String) -> Self {
        ConfigError {
            section,
            field,
            message,
        }
    }
}

/// Why no backend could be built from a name and its settings.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("http client: {0}")]
    Http(String),
    #[error("reasoner `{spec}`: {error}")]
    Local {
        spec: String,
        error: local::LocalError,
    },
    #[error("reasoner `{0}`: expected deterministic, openai:URL, local or local:PATH")]
    Unknown(String),
    #[error(
        "reasoner `{0}`: expected deterministic, openai:http(s)://HOST:PORT, local or local:PATH"
    )]
    BadSpec(String),
}

/// A backend from its name: `deterministic`, `openai:URL` (with `openai`'s other
/// settings), `local` (`local`'s `model_path`; a binary sets it from `$CAIRN_SMOLLM2_GGUF`
/// with [`local::LocalConfig::with_model_from`]) or `local:PATH`.
pub fn from_spec(
    spec: &str,
    openai: &openai::OpenAiConfig,
    local: &local::LocalConfig,
) -> Result<std::sync::Arc<dyn Reasoner>, BackendError> {
    use std::sync::Arc;
    if spec == "deterministic" {
        return Ok(Arc::new(Deterministic));
    }
    if let Some(url) = spec.strip_prefix("openai:") {
        let oc = openai::OpenAiConfig {
            base_url: url.to_owned(),
            ..openai.clone()
        };
        return Ok(Arc::new(openai::OpenAiReasoner::new(oc)?));
    }
    let local_error = |error| BackendError::Local {
        spec: spec.to_owned(),
        error,
    };
    if spec == "local" {
        return local::LocalReasoner::new(local.clone())
            .map(|r| Arc::new(r) as Arc<dyn Reasoner>)
            .map_err(local_error);
    }
    if let Some(path) = spec.strip_prefix("local:") {
        return local::LocalReasoner::load(std::path::Path::new(path), local.clone())
            .map(|r| Arc::new(r) as Arc<dyn Reasoner>)
            .map_err(local_error);
    }
    Err(BackendError::Unknown(spec.to_owned()))
}

/// The backend a replay builds for a recording made with `spec`: the deterministic
/// reasoner, or a model that is never called (its answers are in the recording).
pub fn replay_backend(spec: &str) -> std::sync::Arc<dyn Reasoner> {
    if spec == "deterministic" {
        std::sync::Arc::new(Deterministic)
    } else {
        std::sync::Arc::new(Recorded {
            name: spec.to_owned(),
        })
    }
}

/// A model backend whose answers come from a recording, never from a call.
#[derive(Debug, Clone)]
pub struct Recorded {
    pub name: String,
}

impl Reasoner for Recorded {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn complete(&self, _req: &StageRequest<'_>) -> Result<String, ReasonerError> {
        Err(ReasonerError::Transport(
            "a replay takes the model's answers from the recording".into(),
        ))
    }
}

/// Checks a reasoner name without building the backend (no model is loaded).
pub fn check_spec(spec: &str) -> Result<(), BackendError> {
    let ok = spec == "deterministic"
        || spec == "local"
        || spec.strip_prefix("local:").is_some_and(|p| !p.is_empty())
        || spec
            .strip_prefix("openai:")
            .is_some_and(|u| u.starts_with("http://") || u.starts_with("https://"));
    if ok {
        Ok(())
    } else {
        Err(BackendError::BadSpec(spec.to_owned()))
    }
}

/// A reasoning backend.
pub trait Reasoner: Send + Sync {
    /// For traces, e.g. `openai:gpt-4o@http://...`.
    fn name(&self) -> String;
    /// Whether this is a model (its answers are untrusted and validated) rather than the
    /// deterministic reasoner.
    fn is_model(&self) -> bool {
        true
    }
    /// Whether the backend accepts image input (stage 2 sends the thumbnail).
    fn supports_vision(&self) -> bool {
        false
    }
    /// Calls it can work on at once (more wait inside `complete`); `None`: no limit of its
    /// own. A live mission runs no more calls than this at a time, so a queued call's
    /// deadline is not spent waiting on a lock.
    fn concurrency(&self) -> Option<usize> {
        None
    }
    /// The raw answer text.
    fn complete(&self, req: &StageRequest<'_>) -> Result<String, ReasonerError>;
}

impl Reasoner for Deterministic {
    fn name(&self) -> String {
        "deterministic".into()
    }

    fn is_model(&self) -> bool {
        false
    }

    fn complete(&self, req: &StageRequest<'_>) -> Result<String, ReasonerError> {
        let Some(f) = req.facts else {
            return Err(ReasonerError::BadResponse(
                "the deterministic reasoner needs the stage's facts".into(),
            ));
        };
        let v = match req.stage {
            Stage::Reclassify => serde_json::to_string(&self.reclassify(f)),
            Stage::Relevance => serde_json::to_string(&self.relevance(f)),
            Stage::Tactics => serde_json::to_string(&self.tactics(f)),
            Stage::Plan => serde_json::to_string(&self.plan(f)),
            other => return Err(ReasonerError::Unsupported(other)),
        };
        v.map_err(|e| ReasonerError::BadResponse(e.to_string()))
    }
}
