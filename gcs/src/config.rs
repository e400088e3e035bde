//! The `cairn-gcs --config` file: one section per part that reads one. `cairn-gcs` loads and
//! validates it; the `gcs_config` fuzz target and its regression tests read the same type.

use serde::{Deserialize, Serialize};

/// The config file (`cairn-gcs default-config` prints every field with its default).
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GcsConfig {
    pub belief: crate::belief::BeliefConfig,
    pub pipeline: crate::pipeline::PipelineConfig,
    pub openai: crate::reasoner::openai::OpenAiConfig,
    pub oversight: crate::oversight::OversightConfig,
    pub local: crate::reasoner::local::LocalConfig,
    /// `serve`: the broker.
    pub mqtt: crate::shell::MqttConfig,
    /// `serve`: the mission service (approvals policy, timeouts).
    pub mission: crate::mission::MissionConfig,
    /// `serve`: the Global Planner.
    pub planner: crate::planner::PlannerConfig,
    /// `serve`: how the live mission calls its model (deadline, concurrency).
    pub reasoning: crate::reasoner::runner::ReasoningConfig,
}
