//! The clue pipeline, stages 2-7 of the paper (Sec. 3, Table 1), typed.
//!
//! For each stage: retrieve guidance for the stage's tag prefixes, render the stage prompt
//! (world text quoted as `<untrusted_data>`), ask the backend, then parse → repair →
//! validate; an answer that still fails is regenerated with the validation error fed back,
//! a bounded number of times, and then replaced by the deterministic reasoner's answer.
//! Every repair, regeneration and fallback is counted and logged. Stage 6 runs the three
//! advocates (concurrently when a model is asked), stage 7 the guardrails.
//!
//! The pipeline holds no mutable mission state: [`Pipeline::assess`] takes the mission, the
//! clue and the current [`Belief`] and returns an [`Assessment`]; applying its belief update
//! (stage 9) is the caller's decision. IO happens only inside model backends.

pub mod deterministic;
pub mod evidence;
pub mod facts;
pub mod job;
pub mod repair;
pub mod types;
pub mod whereabouts;

use std::sync::atomic::{AtomicU64, Ordering};

use cairn_kb::{KnowledgeBase, Retriever, RetrieverConfig, Stage};
use cairn_proto::{ClueId, ClueReport, Strategy};
use serde::{Deserialize, Serialize};

use crate::advocates::AdvocateReport;
use crate::belief::{Belief, ClueEvidence};
use crate::context::MissionContext;
use crate::guardrails::{Decision, GuardrailConfig, TaskCost};
use crate::reasoner::{Reasoner, ReasonerError};
use deterministic::Deterministic;
use facts::{RetrievedEntry, StageFacts};
use repair::Fix;
use types::{PlanOutput, RelevanceOutput, StageOutput, TacticsOutput, TaskAction};

/// Pipeline settings (TOML section `[pipeline]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    /// Answers asked of a model per stage (first try plus regenerations), >= 1.
    pub max_attempts: u32,
    /// Guidance entries retrieved per stage, >= 1.
    pub retrieval_k: usize,
    /// Cruise speed for cost estimates, m/s.
    pub cruise_speed_m_s: f64,
    /// Track spacing of area sweeps, m.
    pub sweep_spacing_m: f64,
    /// Battery used per flight minute, percent (2.5: a 40-minute airframe).
    pub battery_pct_per_minute: f64,
    pub guardrails: GuardrailConfig,
    pub retriever: RetrieverConfig,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            max_attempts: 3,
            retrieval_k: 4,
            cruise_speed_m_s: 8.0,
            sweep_spacing_m: 40.0,
            battery_pct_per_minute: 2.5,
            guardrails: GuardrailConfig::default(),
            retriever: RetrieverConfig::default(),
        }
    }
}

/// A bad `[pipeline]` value: one of its own fields, the guardrails' or the retriever's.
#[derive(Debug, thiserror::Error)]
pub enum PipelineConfigError {
    #[error("pipeline config: field `{field}`: {reason}")]
    Field { field: &'static str, reason: String },
    #[error(transparent)]
    Guardrails(#[from] crate::guardrails::GuardrailConfigError),
    #[error(transparent)]
    Retriever(#[from] cairn_kb::KbError),
}

impl PipelineConfig {
    pub fn validate(&self) -> Result<(), PipelineConfigError> {
        let bad = |field, reason: String| Err(PipelineConfigError::Field { field, reason });
        let pos = |field, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                bad(field, format!("{v} must be > 0"))
            }
        };
        if self.max_attempts == 0 {
            return bad("max_attempts", "must be >= 1".into());
        }
        if self.retrieval_k == 0 {
            return bad("retrieval_k", "must be >= 1".into());
        }
        pos("cruise_speed_m_s", self.cruise_speed_m_s)?;
        pos("sweep_spacing_m", self.sweep_spacing_m)?;
        pos("battery_pct_per_minute", self.battery_pct_per_minute)?;
        self.guardrails.validate()?;
        Ok(self.retriever.validate()?)
    }
}

/// The reporting drone's state, for the cost-benefit guardrail.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DroneState {
    pub battery_pct: f64,
    /// Minutes left on its current task (work abandoned if it is re-tasked).
    pub remaining_task_minutes: f64,
}

impl Default for DroneState {
    fn default() -> Self {
        DroneState {
            battery_pct: 80.0,
            remaining_task_minutes: 10.0,
        }
    }
}

/// One clue to assess.
#[derive(Debug, Clone, Copy)]
pub struct AssessInput<'a> {
    pub ctx: &'a MissionContext,
    pub clue: &'a ClueReport,
    pub belief: &'a Belief,
    /// The strategy being executed; the belief's dominant one when `None`.
    pub active: Option<Strategy>,
    pub drone: DroneState,
}

/// Repairs, regenerations and fallbacks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Counts {
    pub model_calls: u64,
    pub repairs: u64,
    pub regenerations: u64,
    pub fallbacks: u64,
}

/// How one answer fared.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum AttemptOutcome {
    Valid,
    Repaired { fixes: Vec<Fix> },
    Invalid { error: String },
    Failed { error: String },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// The raw answer, truncated to 2000 characters.
    pub raw: String,
    pub outcome: AttemptOutcome,
    /// How long the model took on it, wall time (none for the deterministic reasoner).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elapsed_ms: Option<u64>,
}

/// Where a stage's output came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputSource {
    Deterministic,
    Model,
    /// The model's answers could not be used; the deterministic reasoner's replaced them.
    Fallback,
    Rules,
    Skipped,
}

/// One stage in the trace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageTrace {
    pub stage: Stage,
    pub paper_stage: u8,
    pub source: OutputSource,
    pub note: Option<String>,
    /// Guidance entries retrieved for it.
    pub retrieved: Vec<String>,
    pub prompt_chars: usize,
    pub attempts: Vec<Attempt>,
    pub output: serde_json::Value,
    /// The model backend asked for this stage (none for rules and the deterministic reasoner).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backend: Option<String>,
    /// The model's wall time over every attempt of the stage.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elapsed_ms: Option<u64>,
}

/// Stage 9's update, if the clue is accepted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProposedUpdate {
    pub strategy: Strategy,
    pub evidence: ClueEvidence,
    /// γ = α of Eq. 3.
    pub gamma: f64,
    /// Whether the decision lets it be applied now (Act / ActAndNotify); otherwise after
    /// the human approves.
    pub autonomous: bool,
}

/// The full trace and decision for one clue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Assessment {
    pub clue: ClueId,
    pub backend: String,
    pub retrieval: String,
    pub stages: Vec<StageTrace>,
    pub relevance: RelevanceOutput,
    pub tactics: TacticsOutput,
    pub plan: PlanOutput,
    pub cost: TaskCost,
    pub advocates: Vec<AdvocateReport>,
    pub decision: Decision,
    pub belief_update: Option<ProposedUpdate>,
    pub counts: Counts,
}

impl Assessment {
    /// Stage 9: applies the update to `belief` (Eq. 2 with γ = α). The caller decides when:
    /// at once for autonomous decisions, after approval otherwise.
    pub fn apply(&self, belief: &mut Belief, now: cairn_proto::MissionTime) -> Option<f64> {
        let u = self.belief_update.as_ref()?;
        belief.apply_clue(u.strategy, u.evidence.clone(), now).ok()
    }
}

/// Why a clue could not be assessed at all.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PipelineError {
    #[error("mission context: {0}")]
    Context(String),
    #[error("config: {0}")]
    Config(String),
}

/// Tag prefixes retrieved per stage.
fn tag_prefixes(stage: Stage) -> &'static [&'static str] {
    match stage {
        Stage::Reclassify => &["clue", "relevance"],
        Stage::Relevance => &["relevance", "clue", "behavior"],
        Stage::Tactics => &["tactics", "behavior"],
        Stage::Plan => &["tactics", "planning"],
        Stage::AdvocateSafety => &["safety"],
        Stage::AdvocateEthics => &["ethics"],
        Stage::AdvocateRegulatory => &["regulation"],
        Stage::Autonomy => &["autonomy"],
    }
}

fn truncate(s: &str, n: usize) -> String {
    if s.chars().count() <= n {
        s.to_owned()
    } else {
        s.chars().take(n).collect::<String>() + "…"
    }
}

/// The clue pipeline.
pub struct Pipeline {
    kb: KnowledgeBase,
    retriever: Retriever,
    backend: std::sync::Arc<dyn Reasoner>,
    config: PipelineConfig,
    model_calls: AtomicU64,
    repairs: AtomicU64,
    regenerations: AtomicU64,
    fallbacks: AtomicU64,
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("backend", &self.backend.name())
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl Pipeline {
    pub fn new(
        kb: KnowledgeBase,
        backend: Box<dyn Reasoner>,
        config: PipelineConfig,
    ) -> Result<Pipeline, PipelineError> {
        Self::with_shared(kb, std::sync::Arc::from(backend), config)
    }

    /// A pipeline whose backend is shared with the shell that runs its calls.
    pub fn with_shared(
        kb: KnowledgeBase,
        backend: std::sync::Arc<dyn Reasoner>,
        config: PipelineConfig,
    ) -> Result<Pipeline, PipelineError> {
        config
            .validate()
            .map_err(|e| PipelineError::Config(e.to_string()))?;
        let retriever = Retriever::new(&kb, config.retriever.clone());
        Ok(Pipeline {
            kb,
            retriever,
            backend,
            config,
            model_calls: AtomicU64::new(0),
            repairs: AtomicU64::new(0),
            regenerations: AtomicU64::new(0),
            fallbacks: AtomicU64::new(0),
        })
    }

    /// The deterministic pipeline (no model).
    pub fn deterministic(
        kb: KnowledgeBase,
        config: PipelineConfig,
    ) -> Result<Pipeline, PipelineError> {
        Self::new(kb, Box::new(Deterministic), config)
    }

    pub fn kb(&self) -> &KnowledgeBase {
        &self.kb
    }

    pub fn config(&self) -> &PipelineConfig {
        &self.config
    }

    /// Totals since the pipeline was built.
    pub fn stats(&self) -> Counts {
        Counts {
            model_calls: self.model_calls.load(Ordering::Relaxed),
            repairs: self.repairs.load(Ordering::Relaxed),
            regenerations: self.regenerations.load(Ordering::Relaxed),
            fallbacks: self.fallbacks.load(Ordering::Relaxed),
        }
    }

    /// Guidance for `stage` from the clue's query, scored once per clue by
    /// [`Retriever::prepare`] (one embedding per clue, not one per stage). With `favour`, the
    /// entries that argue for that strategy move ahead among the top 2k hits (stage 5 plans
    /// for the strategy stage 4 chose; a re-rank costs no second embedding).
    fn retrieve(
        &self,
        stage: Stage,
        query: &cairn_kb::Query,
        favour: Option<Strategy>,
    ) -> Vec<RetrievedEntry> {
        let k = self.config.retrieval_k;
        let mut hits = self.retriever.search_prepared(
            query,
            stage,
            tag_prefixes(stage),
            if favour.is_some() { 2 * k } else { k },
        );
        if let Some(s) = favour {
            // Stable: ties keep the retriever's order.
            hits.sort_by_key(|h| {
                !self
                    .kb
                    .entry(&h.entry_id)
                    .is_some_and(|e| e.strategies.contains(&s))
            });
            hits.truncate(k);
        }
        hits.into_iter()
            .filter_map(|h| {
                let e = self.kb.entry(&h.entry_id)?;
                Some(RetrievedEntry {
                    id: e.id.clone(),
                    text: e.text.clone(),
                    source: e.source.clone(),
                    strategies: e.strategies.clone(),
                    score: h.score,
                })
            })
            .collect()
    }

    /// Stages 2-7 for one clue, asking the backend in this thread (the advocates' personas
    /// concurrently): [`Pipeline::begin`], [`Pipeline::step`] and [`Pipeline::answer`] run
    /// with the backend as the shell. The live mission drives the same job without waiting
    /// ([`crate::mission`]).
    pub fn assess(&self, input: &AssessInput<'_>) -> Result<Assessment, PipelineError> {
        let ctx = input.ctx;
        let mut job = self.begin(input)?;
        loop {
            match self.step(&mut job, ctx) {
                job::Step::Done(a) => return Ok(*a),
                job::Step::Waiting => {
                    return Err(PipelineError::Context(
                        "the clue job waits for an answer no call was made for".into(),
                    ));
                }
                job::Step::Ask(calls) => {
                    let answers: Vec<job::ModelAnswer> = if calls.len() == 1 {
                        calls.iter().map(|c| self.call_backend(c)).collect()
                    } else {
                        std::thread::scope(|sc| {
                            let handles: Vec<_> = calls
                                .iter()
                                .map(|c| sc.spawn(move || self.call_backend(c)))
                                .collect();
                            handles
                                .into_iter()
                                .zip(&calls)
                                .map(|(h, c)| {
                                    h.join().unwrap_or_else(|_| job::ModelAnswer {
                                        clue: c.clue.clone(),
                                        seq: c.seq,
                                        result: Err(ReasonerError::Transport(
                                            "the backend thread panicked".into(),
                                        )),
                                        elapsed_ms: 0,
                                    })
                                })
                                .collect()
                        })
                    };
                    for a in answers {
                        // Each answer is for a call this job just made.
                        let _ = self.answer(&mut job, ctx, a);
                    }
                }
            }
        }
    }

    /// One call to the backend, timed.
    fn call_backend(&self, call: &job::ModelCall) -> job::ModelAnswer {
        let started = std::time::Instant::now();
        let result = self.backend.complete(&call.request());
        job::ModelAnswer {
            clue: call.clue.clone(),
            seq: call.seq,
            result,
            elapsed_ms: started.elapsed().as_millis() as u64,
        }
    }

    /// The backend that answers this pipeline's model calls.
    pub fn backend(&self) -> &std::sync::Arc<dyn Reasoner> {
        &self.backend
    }

    /// Minutes, battery and abandoned work of a plan, from its geometry.
    fn estimate_cost(
        &self,
        plan: &PlanOutput,
        clue: &ClueReport,
        drone: DroneState,
        ctx: &MissionContext,
    ) -> TaskCost {
        let cfg = &self.config;
        let clue_at = clue.position.latlon();
        let detour = clue
            .attributes
            .get("detour_minutes")
            .and_then(|v| v.trim().parse::<f64>().ok())
            .filter(|m| m.is_finite() && *m >= 0.0);
        let feature = |name: &Option<String>| {
            name.as_ref()
                .and_then(|n| ctx.map.features.iter().find(|f| &f.name == n))
        };
        let mut flight = 0.0;
        let mut worst_drone: f64 = 0.0;
        for t in &plan.tasks {
            let transit = clue_at.distance_m(&t.center());
            let r = t.radius_m;
            let perimeter = |f: Option<&crate::context::MapFeature>| {
                f.and_then(|f| f.polygon.as_ref())
                    .map(|p| {
                        p.exterior
                            .iter()
                            .zip(p.exterior.iter().cycle().skip(1))
                            .map(|(a, b)| a.distance_m(b))
                            .sum::<f64>()
                    })
                    .unwrap_or(2.0 * std::f64::consts::PI * r)
            };
            let work_m = match t.action {
                TaskAction::Inspect => {
                    2.0 * 2.0 * std::f64::consts::PI * r + 60.0 * cfg.cruise_speed_m_s
                }
                TaskAction::AreaSweep => std::f64::consts::PI * r * r / cfg.sweep_spacing_m,
                TaskAction::Shoreline => perimeter(feature(&t.feature)),
                TaskAction::TrailFollow => feature(&t.feature)
                    .map(|f| {
                        f.line
                            .windows(2)
                            .map(|w| w[0].distance_m(&w[1]))
                            .sum::<f64>()
                    })
                    .filter(|l| *l > 0.0)
                    .unwrap_or(2.0 * r)
                    .max(2.0 * r),
                TaskAction::StructureCheck => 4.0 * std::f64::consts::PI * r,
            };
            let drones = f64::from(t.drones.max(1));
            let per_drone_min = match (t.action, detour) {
                (TaskAction::Inspect, Some(m)) => m,
                _ => (transit + work_m / drones) / cfg.cruise_speed_m_s / 60.0,
            };
            flight += per_drone_min * drones;
            worst_drone = worst_drone.max(per_drone_min);
        }
        let inspect_only = plan.tasks.iter().all(|t| t.action == TaskAction::Inspect);
        TaskCost {
            flight_minutes: flight,
            abandoned_minutes: if inspect_only {
                0.0
            } else {
                drone.remaining_task_minutes
            },
            battery_pct: worst_drone * cfg.battery_pct_per_minute,
            battery_available_pct: drone.battery_pct,
        }
    }
}

fn fallback<T: StageOutput>(f: &StageFacts<'_>) -> T {
    let d = Deterministic;
    let v = match T::STAGE {
        Stage::Reclassify => serde_json::to_value(d.reclassify(f)),
        Stage::Relevance => serde_json::to_value(d.relevance(f)),
        Stage::Tactics => serde_json::to_value(d.tactics(f)),
        Stage::Plan => serde_json::to_value(d.plan(f)),
        _ => Ok(serde_json::Value::Null),
    };
    // The deterministic outputs are the same types, so this conversion cannot fail for the
    // stages above; advocates never fall back here (their rules always run).
    match v.ok().and_then(|v| serde_json::from_value(v).ok()) {
        Some(t) => t,
        None => unreachable_fallback::<T>(),
    }
}

#[cold]
fn unreachable_fallback<T: StageOutput>() -> T {
    // Only reachable if a stage without a deterministic answer is asked to fall back; the
    // pipeline never does that. Panicking here would be a logic error, so report it loudly.
    tracing::error!(stage = %T::STAGE, "no deterministic answer for this stage");
    panic!("no deterministic fallback for stage {}", T::STAGE)
}

fn mission_summary(ctx: &MissionContext) -> String {
    let b = &ctx.briefing;
    let m = &ctx.map;
    let features: Vec<String> = m
        .features
        .iter()
        .map(|f| format!("{} ({:?})", f.name, f.kind))
        .collect();
    format!(
        "LKP {:.5}, {:.5}, {:.0} min ago. Weather {:?}, {:.0} °C, wind {:.0} m/s. Daylight {:?}. Terrain {:?}, vegetation {:?}, water nearby {:?}, trails {:?}, structures {:?}. Map features: {}. Drones: {}. Mission area: {}.",
        b.lkp.lat,
        b.lkp.lon,
        b.minutes_since_lkp,
        b.weather.condition,
        b.weather.temperature_c,
        b.weather.wind_speed_m_s,
        b.daylight,
        m.terrain,
        m.vegetation,
        m.water_nearby,
        m.trails,
        m.structures,
        if features.is_empty() {
            "none".into()
        } else {
            features.join(", ")
        },
        b.drones.len(),
        ctx.area().map_or("unbounded".to_owned(), |a| format!(
            "polygon of {} vertices",
            a.exterior.len()
        ))
    )
}

fn belief_summary(p: &cairn_proto::StrategyDistribution) -> String {
    p.iter()
        .map(|(s, v)| format!("{s} {v:.3}"))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests;
