//! Any TOML text: the GCS config (the sections `cairn-gcs --config` reads, as main.rs's
//! `GcsConfig` declares them) parses or errors, and each section's `validate()` returns Ok
//! or an error, never panics; what a section that validated derives (the live mission's
//! stage deadline) does not panic either.
#![no_main]

use libfuzzer_sys::fuzz_target;
use serde::Deserialize;

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[allow(dead_code)]
struct GcsConfig {
    belief: cairn_gcs::belief::BeliefConfig,
    pipeline: cairn_gcs::pipeline::PipelineConfig,
    openai: cairn_gcs::reasoner::openai::OpenAiConfig,
    oversight: cairn_gcs::oversight::OversightConfig,
    local: cairn_gcs::reasoner::local::LocalConfig,
    mqtt: cairn_gcs::shell::MqttConfig,
    mission: cairn_gcs::mission::MissionConfig,
    planner: cairn_gcs::planner::PlannerConfig,
    reasoning: cairn_gcs::reasoner::runner::ReasoningConfig,
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(mut cfg) = toml::from_str::<GcsConfig>(text) else {
        return;
    };
    let _ = cfg.belief.validate();
    // The library reads no environment: main.rs fills the model paths from it; none here.
    cfg.pipeline.retriever = cfg.pipeline.retriever.clone().with_paths_from(|_| None);
    let _ = cfg.pipeline.validate();
    let _ = cfg.openai.validate();
    let _ = cfg.oversight.validate();
    let _ = cfg.local.validate();
    let _ = cfg.mqtt.validate();
    let _ = cfg.mission.validate();
    let _ = cfg.planner.validate();
    if cfg.reasoning.validate().is_ok() {
        let _ = cfg.reasoning.deadline();
    }
});
