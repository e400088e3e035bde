//! The clue pipeline with the local GGUF backend (SmolLM2-135M-Instruct Q4_1 on the CPU):
//! wall time per stage and per clue, with token counts. A model answer takes seconds, so this
//! is a plain timing run over the lost girl's clues rather than a criterion loop.
//!
//! `CAIRN_SMOLLM2_GGUF=... cargo bench -p cairn-gcs --bench local_llm` (the file comes from
//! `.ci/setup.d/llm.sh`); prints a table and skips when the file is absent.

#![allow(clippy::unwrap_used)] // bench fixtures

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use cairn_gcs::belief::{Belief, BeliefConfig, BeliefModel};
use cairn_gcs::context::MissionContext;
use cairn_gcs::pipeline::{AssessInput, DroneState, Pipeline, PipelineConfig};
use cairn_gcs::reasoner::local::{AnswerStats, LocalConfig, LocalReasoner, SMOLLM2_ENV};
use cairn_gcs::reasoner::{Reasoner, ReasonerError, StageRequest};
use cairn_kb::{KnowledgeBase, LocationType, RetrieverConfig, Stage};
use cairn_proto::MissionTime;

type Log = Arc<Mutex<Vec<(Stage, Duration, AnswerStats)>>>;

/// Times each backend call (the pipeline itself holds no clock).
struct Timed {
    inner: Arc<LocalReasoner>,
    log: Log,
}

impl Reasoner for Timed {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn complete(&self, req: &StageRequest<'_>) -> Result<String, ReasonerError> {
        let t = Instant::now();
        let r = self.inner.complete(req);
        let stats = self.inner.last_stats();
        self.log
            .lock()
            .unwrap()
            .push((req.stage, t.elapsed(), stats));
        r
    }
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` passes nothing: run only once then.
    let Some(path) = std::env::var_os(SMOLLM2_ENV) else {
        eprintln!("skipped: ${SMOLLM2_ENV} is not set (run .ci/setup.d/llm.sh)");
        return;
    };
    let t = Instant::now();
    let local = Arc::new(LocalReasoner::load(path.as_ref(), LocalConfig::default()).unwrap());
    println!("model load: {:.2} s", t.elapsed().as_secs_f64());
    let log: Log = Arc::default();
    let kb = KnowledgeBase::embedded().unwrap();
    // As in tests/local_llm.rs: two guidance entries per stage.
    let cfg = PipelineConfig {
        retriever: RetrieverConfig::bm25_only(),
        retrieval_k: 2,
        ..PipelineConfig::default()
    };
    let p = Pipeline::new(
        kb.clone(),
        Box::new(Timed {
            inner: local,
            log: log.clone(),
        }),
        cfg,
    )
    .unwrap();
    let ctx: MissionContext =
        serde_json::from_str(include_str!("../examples/lost_girl/briefing.json")).unwrap();
    let model = BeliefModel::embedded(BeliefConfig::default()).unwrap();
    let belief = Belief::initial(&model, model.evidence(&ctx).unwrap(), MissionTime::ZERO).unwrap();
    let clues = [
        ("red_hat_in_water", LocationType::Water, 0.35),
        ("doll", LocationType::NearLkp, 0.9),
        ("red_cloth_in_tree", LocationType::Tree, 0.35),
    ];
    // `seconds`: the call's wall time (the three advocates run concurrently and wait for the
    // one model); `compute`: its own prefill + decode + mask time.
    println!(
        "{:<18} {:>4} {:<20} {:>7} {:>7} {:>6} {:>6} {:>6} {:>6} {:>8} {:>8} {:>7}",
        "clue",
        "C_cv",
        "stage",
        "seconds",
        "compute",
        "prompt",
        "cached",
        "chosen",
        "forced",
        "prefill",
        "tok/s",
        "mask ms"
    );
    let mut per_stage: Vec<(Stage, f64)> = Vec::new();
    let mut per_clue = Vec::new();
    // (tokens, seconds) of prefill and of decoding (forward passes and masks).
    let mut prefill = (0usize, 0f64);
    let mut decode = (0usize, 0f64);
    for (n, (id, loc, c_cv)) in clues.iter().enumerate() {
        let r = cairn_gcs::scenario::clue_report(
            &ctx,
            kb.clue(id).unwrap(),
            *loc,
            *c_cv,
            None,
            n as u64 + 1,
        );
        log.lock().unwrap().clear();
        let t = Instant::now();
        let a = p
            .assess(&AssessInput {
                ctx: &ctx,
                clue: &r,
                belief: &belief,
                active: None,
                drone: DroneState::default(),
            })
            .unwrap();
        let total = t.elapsed().as_secs_f64();
        for (stage, d, s) in log.lock().unwrap().iter() {
            let us = |v: u64| v as f64 / 1e6;
            let compute = us(s.prefill_us + s.decode_us + s.mask_us);
            println!(
                "{:<18} {:>4.2} {:<20} {:>7.2} {:>7.2} {:>6} {:>6} {:>6} {:>6} {:>7.2}s {:>8.1} {:>7.0}",
                id,
                c_cv,
                stage.as_str(),
                d.as_secs_f64(),
                compute,
                s.prompt_tokens,
                s.cached_tokens,
                s.sampled_tokens,
                s.forced_tokens,
                us(s.prefill_us),
                s.sampled_tokens as f64 / us(s.decode_us + s.mask_us).max(1e-9),
                s.mask_us as f64 / 1e3
            );
            per_stage.push((*stage, compute));
            prefill.0 += s.prompt_tokens.saturating_sub(s.cached_tokens);
            prefill.1 += us(s.prefill_us);
            decode.0 += s.sampled_tokens;
            decode.1 += us(s.decode_us + s.mask_us);
        }
        println!(
            "{:<18} {:>4.2} {:<20} {:>7.2}   decision {:?}, {} model calls, {} fallbacks",
            id,
            c_cv,
            "CLUE TOTAL",
            total,
            a.decision.kind,
            a.counts.model_calls,
            a.counts.fallbacks
        );
        per_clue.push(total);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let stage_times: Vec<f64> = per_stage.iter().map(|s| s.1).collect();
    println!(
        "mean per model call: {:.2} s over {} calls; mean per clue: {:.2} s over {} clues",
        mean(&stage_times),
        stage_times.len(),
        mean(&per_clue),
        per_clue.len()
    );
    println!(
        "prefill: {:.0} tokens/s ({} tokens); decoding under the grammar: {:.1} tokens/s ({} tokens)",
        prefill.0 as f64 / prefill.1.max(1e-9),
        prefill.0,
        decode.0 as f64 / decode.1.max(1e-9),
        decode.0
    );
}
