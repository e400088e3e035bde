//! Reasoner backends behind one trait: the deterministic reasoner (default, no model), an
//! OpenAI-compatible HTTP client ([`openai`]) and a local GGUF model run in-process with
//! schema-constrained decoding ([`local`]). A backend turns a stage request (the
//! rendered prompt, the output schema, the typed facts) into raw text; the pipeline parses,
//! repairs, validates and, when it must, regenerates or falls back.

pub mod local;
pub mod openai;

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
    /// The typed facts (the deterministic reasoner reads these, never the prompt).
    pub facts: &'a StageFacts<'a>,
}

/// Why a backend gave no answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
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
        let f = req.facts;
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
