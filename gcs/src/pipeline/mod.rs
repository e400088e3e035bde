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
pub mod repair;
pub mod types;
pub mod whereabouts;

use std::sync::atomic::{AtomicU64, Ordering};

use cairn_kb::{KnowledgeBase, PromptVars, Retriever, RetrieverConfig, Stage};
use cairn_proto::{ClueId, ClueReport, Level, Strategy};
use serde::{Deserialize, Serialize};

use crate::advocates::{self, AdvocateInput, AdvocateReport};
use crate::belief::{Belief, ClueEvidence};
use crate::context::MissionContext;
use crate::guardrails::{self, AutonomyInput, Decision, GuardrailConfig, TaskCost};
use crate::reasoner::{Reasoner, StageRequest};
use deterministic::Deterministic;
use facts::{RetrievedEntry, StageFacts};
use repair::Fix;
use types::{
    EthicsOpinion, PlanOutput, ReclassifyOutput, RegulatoryOpinion, RelevanceOutput, SafetyOpinion,
    StageOutput, TacticsOutput, TaskAction, ValidationContext,
};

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

impl PipelineConfig {
    pub fn validate(&self) -> Result<(), String> {
        let pos = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("pipeline config: field `{field}`: {v} must be > 0"))
            }
        };
        if self.max_attempts == 0 {
            return Err("pipeline config: field `max_attempts`: must be >= 1".into());
        }
        if self.retrieval_k == 0 {
            return Err("pipeline config: field `retrieval_k`: must be >= 1".into());
        }
        pos("cruise_speed_m_s", self.cruise_speed_m_s)?;
        pos("sweep_spacing_m", self.sweep_spacing_m)?;
        pos("battery_pct_per_minute", self.battery_pct_per_minute)?;
        self.guardrails.validate()?;
        self.retriever.validate().map_err(|e| e.to_string())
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

impl Counts {
    fn add(&mut self, o: &Counts) {
        self.model_calls += o.model_calls;
        self.repairs += o.repairs;
        self.regenerations += o.regenerations;
        self.fallbacks += o.fallbacks;
    }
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
    backend: Box<dyn Reasoner>,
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
        config.validate().map_err(PipelineError::Config)?;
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

    /// Stages 2-7 for one clue.
    pub fn assess(&self, input: &AssessInput<'_>) -> Result<Assessment, PipelineError> {
        let ctx = input.ctx;
        ctx.validate().map_err(PipelineError::Context)?;
        let clue = input.clue;
        let belief = *input.belief.distribution();
        let active = input.active.unwrap_or_else(|| input.belief.dominant());
        let profile = self.kb.profile(&ctx.briefing.subject.profile);
        let mut counts = Counts::default();
        let mut stages = Vec::new();
        let vcx = ValidationContext {
            kb: &self.kb,
            area: ctx.area(),
            feature_names: ctx.map.features.iter().map(|f| f.name.as_str()).collect(),
            max_drones: ctx.briefing.drones.len(),
        };
        let query_base = format!(
            "{} {} {}",
            clue.label.replace('_', " "),
            clue.attributes
                .iter()
                .map(|(k, v)| format!("{k} {v}"))
                .collect::<Vec<_>>()
                .join(" "),
            ctx.briefing.subject.profile.replace('_', " ")
        );
        let mut facts = StageFacts {
            kb: &self.kb,
            embedder: self.retriever.embedder(),
            ctx,
            clue,
            profile,
            belief: &belief,
            active,
            retrieved: &[],
            reclassified: None,
            relevance: None,
            tactics: None,
            plan: None,
        };
        let location = facts.location().map(|l| {
            serde_json::to_value(l)
                .ok()
                .and_then(|v| v.as_str().map(str::to_owned))
                .unwrap_or_default()
        });
        // One query per clue: label, attributes, profile, the person's description and the
        // place it was found; every stage searches it with its own tag filter.
        let query = self.retriever.prepare(&format!(
            "{query_base} {} {}",
            ctx.briefing.subject.description,
            location.clone().unwrap_or_default().replace('_', " ")
        ));
        let mut vars = PromptVars::new()
            .trusted(
                "profile",
                profile.map_or_else(
                    || ctx.briefing.subject.profile.clone(),
                    |p| format!("{} — {}", p.name, p.summary),
                ),
            )
            .untrusted(
                "subject_description",
                ctx.briefing.subject.description.clone(),
            )
            .trusted("mission_context", mission_summary(ctx))
            .untrusted("clue_label", clue.label.clone())
            .trusted(
                "clue_location",
                location.clone().unwrap_or_else(|| "unknown".into()),
            )
            .trusted(
                "clue_position",
                format!("{:.6}, {:.6}", clue.position.lat, clue.position.lon),
            )
            .untrusted(
                "clue_description",
                clue.description.clone().unwrap_or_default(),
            )
            .untrusted(
                "clue_attributes",
                clue.attributes
                    .iter()
                    .map(|(k, v)| format!("{k} = {v}"))
                    .collect::<Vec<_>>()
                    .join("\n"),
            )
            .trusted("c_cv", format!("{:.2}", clue.c_cv))
            .trusted("belief", belief_summary(&belief));

        // Stage 2: open-world re-classification when C_cv is not High.
        let stage1 = Level::from_score(clue.c_cv);
        let mut c_cv_used = stage1;
        let retrieved2;
        let reclassified = if stage1 == Level::High {
            stages.push(StageTrace {
                stage: Stage::Reclassify,
                paper_stage: 2,
                source: OutputSource::Skipped,
                note: Some(format!("skipped: stage 1 C_cv {:.2} is High", clue.c_cv)),
                retrieved: vec![],
                prompt_chars: 0,
                attempts: vec![],
                output: serde_json::Value::Null,
            });
            None
        } else {
            retrieved2 = self.retrieve(Stage::Reclassify, &query, None);
            let retrieved = &retrieved2;
            facts.retrieved = retrieved;
            let image = clue
                .thumbnail
                .as_ref()
                .filter(|_| self.backend.supports_vision())
                .map(|t| t.jpeg.as_slice());
            let note = if image.is_some() {
                "thumbnail sent to the vision backend".to_owned()
            } else if clue.thumbnail.is_some() {
                "no vision-capable backend: used the clue's attached description instead of the thumbnail".to_owned()
            } else {
                "no thumbnail: used the clue's attached description".to_owned()
            };
            let out: ReclassifyOutput = self.run_stage(
                &facts,
                &vars,
                retrieved,
                image,
                &vcx,
                &mut counts,
                &mut stages,
                Some(note),
            );
            c_cv_used = out.confidence;
            Some(out)
        };
        if let Some(r) = &reclassified {
            vars = vars.untrusted("clue_label", r.label.clone());
        }
        facts.reclassified = reclassified.as_ref();

        // Stage 3: relevance.
        let retrieved = self.retrieve(Stage::Relevance, &query, None);
        facts.retrieved = &retrieved;
        let relevance: RelevanceOutput = self.run_stage(
            &facts,
            &vars,
            &retrieved,
            None,
            &vcx,
            &mut counts,
            &mut stages,
            None,
        );
        vars = vars
            .trusted("relevance", relevance.relevance.to_string())
            .untrusted("relevance_rationale", relevance.rationale.clone());
        facts.relevance = Some(&relevance);

        // Stage 4: tactics and C_interp.
        let retrieved = self.retrieve(Stage::Tactics, &query, None);
        facts.retrieved = &retrieved;
        let tactics: TacticsOutput = self.run_stage(
            &facts,
            &vars,
            &retrieved,
            None,
            &vcx,
            &mut counts,
            &mut stages,
            None,
        );
        vars = vars.untrusted(
            "tactics",
            format!(
                "{} (strategy {}, C_interp {})",
                tactics.implication, tactics.strategy, tactics.c_interp
            ),
        );
        facts.tactics = Some(&tactics);

        // Stage 5: plan.
        let retrieved = self.retrieve(Stage::Plan, &query, Some(tactics.strategy));
        facts.retrieved = &retrieved;
        let plan: PlanOutput = self.run_stage(
            &facts,
            &vars,
            &retrieved,
            None,
            &vcx,
            &mut counts,
            &mut stages,
            None,
        );
        facts.plan = Some(&plan);
        let cost = self.estimate_cost(&plan, input);

        // Stage 6: advocates.
        let adv_in = AdvocateInput {
            ctx,
            clue,
            plan: &plan,
            relevance: relevance.relevance,
            cost: &cost,
            battery_reserve_pct: self.config.guardrails.battery_reserve_pct,
        };
        let mut reports = vec![
            advocates::safety(&adv_in),
            advocates::ethics(&adv_in),
            advocates::regulatory(&adv_in),
        ];
        vars = vars.untrusted("plan", serde_json::to_string(&plan).unwrap_or_default());
        if self.backend.is_model() {
            let queries: Vec<(Stage, Vec<RetrievedEntry>)> = [
                Stage::AdvocateSafety,
                Stage::AdvocateEthics,
                Stage::AdvocateRegulatory,
            ]
            .into_iter()
            .map(|s| (s, self.retrieve(s, &query, None)))
            .collect();
            // The three personas are independent: ask them concurrently.
            let results: Vec<(Option<types::AdvocateOpinion>, Counts, Vec<StageTrace>)> =
                std::thread::scope(|sc| {
                    let handles: Vec<_> = queries
                        .iter()
                        .map(|(stage, retrieved)| {
                            let (facts, vars, vcx) = (&facts, &vars, &vcx);
                            sc.spawn(move || {
                                let mut c = Counts::default();
                                let mut t = Vec::new();
                                let op = match stage {
                                    Stage::AdvocateSafety => self
                                        .run_persona::<SafetyOpinion>(
                                            facts, vars, retrieved, vcx, &mut c, &mut t,
                                        )
                                        .map(|o| o.0),
                                    Stage::AdvocateEthics => self
                                        .run_persona::<EthicsOpinion>(
                                            facts, vars, retrieved, vcx, &mut c, &mut t,
                                        )
                                        .map(|o| o.0),
                                    _ => self
                                        .run_persona::<RegulatoryOpinion>(
                                            facts, vars, retrieved, vcx, &mut c, &mut t,
                                        )
                                        .map(|o| o.0),
                                };
                                (op, c, t)
                            })
                        })
                        .collect();
                    handles
                        .into_iter()
                        .map(|h| h.join().unwrap_or((None, Counts::default(), Vec::new())))
                        .collect()
                });
            for (report, (op, c, t)) in reports.iter_mut().zip(results) {
                counts.add(&c);
                stages.extend(t);
                if let Some(op) = op {
                    report.merge_persona(op);
                }
            }
        }
        for (r, stage) in reports.iter().zip([
            Stage::AdvocateSafety,
            Stage::AdvocateEthics,
            Stage::AdvocateRegulatory,
        ]) {
            stages.push(StageTrace {
                stage,
                paper_stage: 6,
                source: OutputSource::Rules,
                note: Some(format!(
                    "{:?} rule checks{}",
                    r.advocate,
                    if r.persona.is_some() {
                        " + model persona"
                    } else {
                        ""
                    }
                )),
                retrieved: vec![],
                prompt_chars: 0,
                attempts: vec![],
                output: serde_json::to_value(r).unwrap_or_default(),
            });
        }
        let votes = advocates::tally(&reports);

        // Stage 7: guardrails.
        let evidence = ClueEvidence {
            clue: Some(clue.clue.clone()),
            relevance: relevance.relevance,
            c_cv: c_cv_used,
            c_interp: tactics.c_interp,
        };
        let alpha = input.belief.alpha(&evidence);
        let inspect_only = plan.tasks.iter().all(|t| t.action == TaskAction::Inspect);
        let is_person = clue.is_person();
        // A verify-first inspection defers the update to the close-up; a sighting does not.
        let updates_belief = relevance.relevance != Level::Low && (!inspect_only || is_person);
        let mut cited: Vec<String> = Vec::new();
        for id in relevance
            .cited
            .iter()
            .chain(&tactics.cited)
            .chain(&plan.cited)
        {
            if !cited.contains(id) {
                cited.push(id.clone());
            }
        }
        let decision = guardrails::decide(
            &AutonomyInput {
                relevance: relevance.relevance,
                alpha,
                proposed: plan.strategy,
                active,
                belief: &belief,
                updates_belief,
                cost,
                votes,
                must_notify: is_person,
                cited,
            },
            &self.config.guardrails,
        );
        stages.push(StageTrace {
            stage: Stage::Autonomy,
            paper_stage: 7,
            source: OutputSource::Rules,
            note: Some("belief-entropy and cost-benefit guardrails (rules, not a model)".into()),
            retrieved: vec![],
            prompt_chars: 0,
            attempts: vec![],
            output: serde_json::to_value(&decision).unwrap_or_default(),
        });
        use guardrails::DecisionKind as K;
        let belief_update = updates_belief.then_some(ProposedUpdate {
            strategy: plan.strategy,
            evidence,
            gamma: alpha,
            autonomous: matches!(decision.kind, K::Act | K::ActAndNotify),
        });
        if counts.fallbacks > 0 {
            tracing::warn!(clue = %clue.clue, fallbacks = counts.fallbacks, "model answers replaced by the deterministic reasoner");
        }
        Ok(Assessment {
            clue: clue.clue.clone(),
            backend: self.backend.name(),
            retrieval: format!("{:?}", self.retriever.mode()),
            stages,
            relevance,
            tactics,
            plan,
            cost,
            advocates: reports,
            decision,
            belief_update,
            counts,
        })
    }

    /// Asks the backend for stage `T`, validating and regenerating; falls back to the
    /// deterministic reasoner.
    #[allow(clippy::too_many_arguments)]
    fn run_stage<T: StageOutput>(
        &self,
        facts: &StageFacts<'_>,
        vars: &PromptVars,
        retrieved: &[RetrievedEntry],
        image: Option<&[u8]>,
        vcx: &ValidationContext<'_>,
        counts: &mut Counts,
        trace: &mut Vec<StageTrace>,
        note: Option<String>,
    ) -> T {
        let facts = StageFacts {
            retrieved,
            ..*facts
        };
        let (out, source, attempts, prompt_chars) = match self
            .ask::<T>(&facts, vars, retrieved, image, vcx, counts)
        {
            (Some(v), attempts, n) => (
                v,
                if self.backend.is_model() {
                    OutputSource::Model
                } else {
                    OutputSource::Deterministic
                },
                attempts,
                n,
            ),
            (None, attempts, n) => {
                counts.fallbacks += 1;
                self.fallbacks.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(stage = %T::STAGE, backend = %self.backend.name(), "no valid answer: falling back to the deterministic reasoner");
                (fallback::<T>(&facts), OutputSource::Fallback, attempts, n)
            }
        };
        trace.push(StageTrace {
            stage: T::STAGE,
            paper_stage: T::STAGE.paper_stage(),
            source,
            note,
            retrieved: retrieved.iter().map(|e| e.id.clone()).collect(),
            prompt_chars,
            attempts,
            output: serde_json::to_value(&out).unwrap_or_default(),
        });
        out
    }

    /// An advocate persona (model only); `None` when no valid answer came.
    fn run_persona<T: StageOutput>(
        &self,
        facts: &StageFacts<'_>,
        vars: &PromptVars,
        retrieved: &[RetrievedEntry],
        vcx: &ValidationContext<'_>,
        counts: &mut Counts,
        trace: &mut Vec<StageTrace>,
    ) -> Option<T> {
        let facts = StageFacts {
            retrieved,
            ..*facts
        };
        let (out, attempts, prompt_chars) =
            self.ask::<T>(&facts, vars, retrieved, None, vcx, counts);
        if out.is_none() {
            counts.fallbacks += 1;
            self.fallbacks.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(stage = %T::STAGE, "persona gave no valid answer: rule checks only");
        }
        trace.push(StageTrace {
            stage: T::STAGE,
            paper_stage: 6,
            source: if out.is_some() {
                OutputSource::Model
            } else {
                OutputSource::Fallback
            },
            note: Some("advocate persona".into()),
            retrieved: retrieved.iter().map(|e| e.id.clone()).collect(),
            prompt_chars,
            attempts,
            output: out
                .as_ref()
                .and_then(|o| serde_json::to_value(o).ok())
                .unwrap_or_default(),
        });
        out
    }

    fn ask<T: StageOutput>(
        &self,
        facts: &StageFacts<'_>,
        vars: &PromptVars,
        retrieved: &[RetrievedEntry],
        image: Option<&[u8]>,
        vcx: &ValidationContext<'_>,
        counts: &mut Counts,
    ) -> (Option<T>, Vec<Attempt>, usize) {
        let schema = types::schema_of::<T>();
        let schema_text = serde_json::to_string(&schema).unwrap_or_default();
        let guidance = retrieved
            .iter()
            .map(|e| format!("- [{}] {} (source: {})", e.id, e.text, e.source))
            .collect::<Vec<_>>()
            .join("\n");
        let vars = vars
            .clone()
            .trusted("guidance", guidance)
            .trusted("output_schema", schema_text.clone());
        let base = match self.kb.prompts().render(T::STAGE, &vars) {
            Ok(p) => p,
            Err(e) => {
                tracing::warn!(stage = %T::STAGE, error = %e, "prompt could not be rendered");
                return (
                    None,
                    vec![Attempt {
                        raw: String::new(),
                        outcome: AttemptOutcome::Failed {
                            error: e.to_string(),
                        },
                    }],
                    0,
                );
            }
        };
        let mut prompt = base.clone();
        let mut attempts = Vec::new();
        let tries = if self.backend.is_model() {
            self.config.max_attempts
        } else {
            1
        };
        for n in 0..tries {
            if n > 0 {
                counts.regenerations += 1;
                self.regenerations.fetch_add(1, Ordering::Relaxed);
            }
            if self.backend.is_model() {
                counts.model_calls += 1;
                self.model_calls.fetch_add(1, Ordering::Relaxed);
            }
            let req = StageRequest {
                stage: T::STAGE,
                prompt: &prompt,
                schema: &schema,
                schema_name: T::STAGE.as_str(),
                image_jpeg: image,
                facts,
            };
            let raw = match self.backend.complete(&req) {
                Ok(r) => r,
                Err(e) => {
                    // Transport failures were already retried by the backend: give up.
                    attempts.push(Attempt {
                        raw: String::new(),
                        outcome: AttemptOutcome::Failed {
                            error: e.to_string(),
                        },
                    });
                    return (None, attempts, prompt.len());
                }
            };
            let error = match repair::repair(&raw) {
                Err(e) => e,
                Ok((value, fixes)) => match serde_json::from_value::<T>(value) {
                    Err(e) => format!("does not match the schema: {e}"),
                    Ok(v) => match v.validate(vcx) {
                        Err(e) => e,
                        Ok(()) => {
                            let outcome = if fixes.is_empty() {
                                AttemptOutcome::Valid
                            } else {
                                counts.repairs += 1;
                                self.repairs.fetch_add(1, Ordering::Relaxed);
                                AttemptOutcome::Repaired { fixes }
                            };
                            attempts.push(Attempt {
                                raw: truncate(&raw, 2000),
                                outcome,
                            });
                            return (Some(v), attempts, prompt.len());
                        }
                    },
                },
            };
            tracing::info!(stage = %T::STAGE, attempt = n + 1, %error, "invalid answer");
            attempts.push(Attempt {
                raw: truncate(&raw, 2000),
                outcome: AttemptOutcome::Invalid {
                    error: error.clone(),
                },
            });
            let rv = PromptVars::new()
                .trusted("validation_error", error)
                .untrusted("previous_answer", truncate(&raw, 4000))
                .trusted("output_schema", schema_text.clone());
            prompt = match self.kb.prompts().render_named("repair", &rv) {
                Ok(r) => format!("{base}\n\n{r}"),
                Err(_) => base.clone(),
            };
        }
        (None, attempts, prompt.len())
    }

    /// Minutes, battery and abandoned work of a plan, from its geometry.
    fn estimate_cost(&self, plan: &PlanOutput, input: &AssessInput<'_>) -> TaskCost {
        let cfg = &self.config;
        let clue_at = input.clue.position.latlon();
        let detour = input
            .clue
            .attributes
            .get("detour_minutes")
            .and_then(|v| v.trim().parse::<f64>().ok())
            .filter(|m| m.is_finite() && *m >= 0.0);
        let feature = |name: &Option<String>| {
            name.as_ref()
                .and_then(|n| input.ctx.map.features.iter().find(|f| &f.name == n))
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
                input.drone.remaining_task_minutes
            },
            battery_pct: worst_drone * cfg.battery_pct_per_minute,
            battery_available_pct: input.drone.battery_pct,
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
