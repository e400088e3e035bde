//! Any TOML text: the GCS config (`cairn_gcs::config::GcsConfig`, what `cairn-gcs --config`
//! reads) parses or errors, and each section's `validate()` returns Ok
//! or an error, never panics; what a section that validated derives (the live mission's
//! stage deadline) does not panic either.
#![no_main]

use libfuzzer_sys::fuzz_target;

use cairn_gcs::config::GcsConfig;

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
