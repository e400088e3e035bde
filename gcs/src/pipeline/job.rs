//! One clue's way through stages 2-7 as a sans-IO state machine.
//!
//! [`Pipeline::begin`] takes the clue, the belief and the drone's state; [`Pipeline::step`]
//! runs the stages until one needs a model and then returns the [`ModelCall`]s to make (the
//! three advocate personas at once); [`Pipeline::answer`] takes a [`ModelAnswer`] back (the
//! text, or why there is none: a timeout, a refused connection). The job never waits and
//! never reads a clock: the shell that runs the backend keeps the deadline and reports how
//! long the answer took, so the mission core can journal answers and replay them. The
//! deterministic reasoner has no IO and answers inside `step`.

use cairn_kb::{PromptVars, Stage};
use cairn_proto::{ClueId, ClueReport, Level, Strategy};
use serde::{Deserialize, Serialize};

use super::facts::{RetrievedEntry, StageFacts};
use super::repair::{self, Fix};
use super::types::{
    self, EthicsOpinion, PlanOutput, ReclassifyOutput, RegulatoryOpinion, RelevanceOutput,
    SafetyOpinion, StageOutput, TacticsOutput, TaskAction, ValidationContext,
};
use super::{
    AssessInput, Assessment, Attempt, AttemptOutcome, Counts, DroneState, OutputSource, Pipeline,
    PipelineError, ProposedUpdate, StageTrace, belief_summary, fallback, mission_summary, truncate,
};
use crate::advocates::{self, AdvocateInput, AdvocateReport};
use crate::belief::{Belief, ClueEvidence};
use crate::context::MissionContext;
use crate::guardrails::{self, AutonomyInput, TaskCost};
use crate::reasoner::{ReasonerError, StageRequest, StageScope};

/// One request to a model backend, owned so it can go to a worker thread.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelCall {
    pub clue: ClueId,
    /// The call's number within its clue (a regeneration is a new call).
    pub seq: u32,
    pub stage: Stage,
    pub prompt: String,
    pub schema: serde_json::Value,
    pub scope: StageScope,
    /// The clue's thumbnail, for a vision backend (stage 2).
    pub image_jpeg: Option<Vec<u8>>,
}

impl ModelCall {
    /// The backend request (no facts: a model reads the prompt only).
    pub fn request(&self) -> StageRequest<'_> {
        StageRequest {
            stage: self.stage,
            prompt: &self.prompt,
            schema: &self.schema,
            schema_name: self.stage.as_str(),
            image_jpeg: self.image_jpeg.as_deref(),
            scope: &self.scope,
            facts: None,
        }
    }
}

/// What came back for a [`ModelCall`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelAnswer {
    pub clue: ClueId,
    pub seq: u32,
    /// The raw text, or why there is none.
    pub result: Result<String, ReasonerError>,
    /// Wall time from the call being made to this answer (the deadline's when it timed out).
    pub elapsed_ms: u64,
}

/// What [`Pipeline::step`] wants next.
#[derive(Debug)]
pub enum Step {
    /// Make these calls and answer each with [`Pipeline::answer`].
    Ask(Vec<ModelCall>),
    /// Calls are out; nothing new to send.
    Waiting,
    /// Stages 2-7 are done.
    Done(Box<Assessment>),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Reclassify,
    Relevance,
    Tactics,
    Plan,
    Advocates,
    Decide,
    Done,
}

#[derive(Debug)]
enum AskState {
    /// Call `seq` is out (or, with `unsent`, about to be).
    Out {
        seq: u32,
        unsent: bool,
    },
    Answered(Option<serde_json::Value>),
}

/// One stage's questions to the backend (first try and regenerations).
#[derive(Debug)]
struct Ask {
    stage: Stage,
    note: Option<String>,
    retrieved: Vec<RetrievedEntry>,
    base: String,
    prompt: String,
    schema: serde_json::Value,
    schema_text: String,
    image: Option<Vec<u8>>,
    scope: StageScope,
    tries: u32,
    attempts: Vec<Attempt>,
    state: AskState,
    elapsed_ms: u64,
}

/// A clue being assessed: see the module docs.
pub struct ClueJob {
    clue: ClueReport,
    belief: Belief,
    active: Strategy,
    drone: DroneState,
    query: cairn_kb::Query,
    vars: PromptVars,
    c_cv_used: Level,
    phase: Phase,
    reclassified: Option<ReclassifyOutput>,
    relevance: Option<RelevanceOutput>,
    tactics: Option<TacticsOutput>,
    plan: Option<PlanOutput>,
    cost: Option<TaskCost>,
    reports: Vec<AdvocateReport>,
    stages: Vec<StageTrace>,
    counts: Counts,
    asks: Vec<Ask>,
    next_seq: u32,
}

impl std::fmt::Debug for ClueJob {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClueJob")
            .field("clue", &self.clue.clue)
            .field("phase", &self.phase)
            .field("asks", &self.asks.len())
            .finish_non_exhaustive()
    }
}

impl ClueJob {
    pub fn clue(&self) -> &ClueReport {
        &self.clue
    }

    /// The stage whose answer it waits for, if any.
    pub fn waiting_on(&self) -> Vec<Stage> {
        self.asks
            .iter()
            .filter(|a| matches!(a.state, AskState::Out { .. }))
            .map(|a| a.stage)
            .collect()
    }
}

/// Why an answer was not taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnswerError {
    #[error("clue {clue}: no call {seq} is waiting for an answer")]
    NotWaiting { clue: ClueId, seq: u32 },
}

/// Parse → repair → schema → validation, for the output type of `stage`.
fn check(
    stage: Stage,
    raw: &str,
    vcx: &ValidationContext<'_>,
) -> Result<(serde_json::Value, Vec<Fix>), String> {
    fn typed<T: StageOutput>(
        raw: &str,
        vcx: &ValidationContext<'_>,
    ) -> Result<(serde_json::Value, Vec<Fix>), String> {
        let (value, fixes) = repair::repair(raw).map_err(|e| e.to_string())?;
        let v: T =
            serde_json::from_value(value).map_err(|e| format!("does not match the schema: {e}"))?;
        v.validate(vcx).map_err(|e| e.to_string())?;
        let v = serde_json::to_value(&v).map_err(|e| e.to_string())?;
        Ok((v, fixes))
    }
    match stage {
        Stage::Reclassify => typed::<ReclassifyOutput>(raw, vcx),
        Stage::Relevance => typed::<RelevanceOutput>(raw, vcx),
        Stage::Tactics => typed::<TacticsOutput>(raw, vcx),
        Stage::Plan => typed::<PlanOutput>(raw, vcx),
        Stage::AdvocateSafety => typed::<SafetyOpinion>(raw, vcx),
        Stage::AdvocateEthics => typed::<EthicsOpinion>(raw, vcx),
        Stage::AdvocateRegulatory => typed::<RegulatoryOpinion>(raw, vcx),
        Stage::Autonomy => Err("stage 7 is rules, not a model".into()),
    }
}

fn schema_for(stage: Stage) -> serde_json::Value {
    match stage {
        Stage::Reclassify => types::schema_of::<ReclassifyOutput>(),
        Stage::Relevance => types::schema_of::<RelevanceOutput>(),
        Stage::Tactics => types::schema_of::<TacticsOutput>(),
        Stage::Plan => types::schema_of::<PlanOutput>(),
        Stage::AdvocateSafety => types::schema_of::<SafetyOpinion>(),
        Stage::AdvocateEthics => types::schema_of::<EthicsOpinion>(),
        Stage::AdvocateRegulatory => types::schema_of::<RegulatoryOpinion>(),
        Stage::Autonomy => serde_json::Value::Null,
    }
}

impl Pipeline {
    /// Starts assessing a clue; nothing is asked until [`Pipeline::step`].
    pub fn begin(&self, input: &AssessInput<'_>) -> Result<ClueJob, PipelineError> {
        let ctx = input.ctx;
        ctx.validate()
            .map_err(|e| PipelineError::Context(e.to_string()))?;
        let clue = input.clue;
        let active = input.active.unwrap_or_else(|| input.belief.dominant());
        let profile = self.kb.profile(&ctx.briefing.subject.profile);
        let belief = *input.belief.distribution();
        let facts = StageFacts {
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
        // One query per clue: label, attributes, profile, the person's description and the
        // place it was found; every stage searches it with its own tag filter.
        let query = self.retriever.prepare(&format!(
            "{query_base} {} {}",
            ctx.briefing.subject.description,
            location.clone().unwrap_or_default().replace('_', " ")
        ));
        let vars = PromptVars::new()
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
                location.unwrap_or_else(|| "unknown".into()),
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
        Ok(ClueJob {
            clue: clue.clone(),
            belief: input.belief.clone(),
            active,
            drone: input.drone,
            query,
            vars,
            c_cv_used: Level::from_score(clue.c_cv),
            phase: Phase::Reclassify,
            reclassified: None,
            relevance: None,
            tactics: None,
            plan: None,
            cost: None,
            reports: Vec::new(),
            stages: Vec::new(),
            counts: Counts::default(),
            asks: Vec::new(),
            next_seq: 0,
        })
    }

    /// Runs the job as far as it can go without a model's answer. `ctx` is the mission the
    /// job was begun with.
    pub fn step(&self, job: &mut ClueJob, ctx: &MissionContext) -> Step {
        loop {
            if !job.asks.is_empty() {
                let unsent: Vec<ModelCall> = job
                    .asks
                    .iter_mut()
                    .filter_map(|a| match &mut a.state {
                        AskState::Out { seq, unsent } if *unsent => {
                            *unsent = false;
                            Some(ModelCall {
                                clue: job.clue.clue.clone(),
                                seq: *seq,
                                stage: a.stage,
                                prompt: a.prompt.clone(),
                                schema: a.schema.clone(),
                                scope: a.scope.clone(),
                                image_jpeg: a.image.clone(),
                            })
                        }
                        _ => None,
                    })
                    .collect();
                if !unsent.is_empty() {
                    return Step::Ask(unsent);
                }
                if job
                    .asks
                    .iter()
                    .any(|a| matches!(a.state, AskState::Out { .. }))
                {
                    return Step::Waiting;
                }
                self.finish_phase(job, ctx);
                continue;
            }
            match job.phase {
                Phase::Reclassify => {
                    if job.c_cv_used == Level::High {
                        job.stages.push(StageTrace {
                            stage: Stage::Reclassify,
                            paper_stage: 2,
                            source: OutputSource::Skipped,
                            note: Some(format!(
                                "skipped: stage 1 C_cv {:.2} is High",
                                job.clue.c_cv
                            )),
                            retrieved: vec![],
                            prompt_chars: 0,
                            attempts: vec![],
                            output: serde_json::Value::Null,
                            backend: None,
                            elapsed_ms: None,
                        });
                        job.phase = Phase::Relevance;
                        continue;
                    }
                    let retrieved = self.retrieve(Stage::Reclassify, &job.query, None);
                    let image = job
                        .clue
                        .thumbnail
                        .as_ref()
                        .filter(|_| self.backend.supports_vision())
                        .map(|t| t.jpeg.clone());
                    let note = if image.is_some() {
                        "thumbnail sent to the vision backend".to_owned()
                    } else if job.clue.thumbnail.is_some() {
                        "no vision-capable backend: used the clue's attached description instead of the thumbnail".to_owned()
                    } else {
                        "no thumbnail: used the clue's attached description".to_owned()
                    };
                    self.start_ask(job, ctx, Stage::Reclassify, retrieved, image, Some(note));
                }
                Phase::Relevance => {
                    let retrieved = self.retrieve(Stage::Relevance, &job.query, None);
                    self.start_ask(job, ctx, Stage::Relevance, retrieved, None, None);
                }
                Phase::Tactics => {
                    let retrieved = self.retrieve(Stage::Tactics, &job.query, None);
                    self.start_ask(job, ctx, Stage::Tactics, retrieved, None, None);
                }
                Phase::Plan => {
                    let favour = job.tactics.as_ref().map(|t| t.strategy);
                    let retrieved = self.retrieve(Stage::Plan, &job.query, favour);
                    self.start_ask(job, ctx, Stage::Plan, retrieved, None, None);
                }
                Phase::Advocates => {
                    self.advocates_rules(job, ctx);
                    if self.backend.is_model() {
                        // The three personas are independent: asked at once.
                        for s in [
                            Stage::AdvocateSafety,
                            Stage::AdvocateEthics,
                            Stage::AdvocateRegulatory,
                        ] {
                            let retrieved = self.retrieve(s, &job.query, None);
                            self.start_ask(job, ctx, s, retrieved, None, None);
                        }
                    } else {
                        job.phase = Phase::Decide;
                    }
                }
                Phase::Decide => {
                    job.phase = Phase::Done;
                    return match self.conclude(job) {
                        Some(a) => Step::Done(Box::new(a)),
                        None => Step::Waiting,
                    };
                }
                Phase::Done => return Step::Waiting,
            }
        }
    }

    /// Takes a model's answer (or its absence) for one of the job's calls. Step the job
    /// again afterwards.
    pub fn answer(
        &self,
        job: &mut ClueJob,
        ctx: &MissionContext,
        answer: ModelAnswer,
    ) -> Result<(), AnswerError> {
        let idx = job
            .asks
            .iter()
            .position(|a| matches!(a.state, AskState::Out { seq, .. } if seq == answer.seq))
            .filter(|_| answer.clue == job.clue.clue)
            .ok_or_else(|| AnswerError::NotWaiting {
                clue: answer.clue.clone(),
                seq: answer.seq,
            })?;
        self.take_answer(job, ctx, idx, answer.result, Some(answer.elapsed_ms));
        Ok(())
    }

    fn facts<'a>(
        &'a self,
        job: &'a ClueJob,
        ctx: &'a MissionContext,
        retrieved: &'a [RetrievedEntry],
    ) -> StageFacts<'a> {
        StageFacts {
            kb: &self.kb,
            embedder: self.retriever.embedder(),
            ctx,
            clue: &job.clue,
            profile: self.kb.profile(&ctx.briefing.subject.profile),
            belief: job.belief.distribution(),
            active: job.active,
            retrieved,
            reclassified: job.reclassified.as_ref(),
            relevance: job.relevance.as_ref(),
            tactics: job.tactics.as_ref(),
            plan: job.plan.as_ref(),
        }
    }

    fn vcx<'a>(&'a self, ctx: &'a MissionContext) -> ValidationContext<'a> {
        ValidationContext {
            kb: &self.kb,
            area: ctx.area(),
            feature_names: ctx.map.features.iter().map(|f| f.name.as_str()).collect(),
            max_drones: ctx.briefing.drones.len(),
        }
    }

    fn scope(ctx: &MissionContext, retrieved: &[RetrievedEntry]) -> StageScope {
        let bbox = ctx.area().and_then(|a| {
            let (lats, lons): (Vec<f64>, Vec<f64>) =
                a.exterior.iter().map(|p| (p.lat, p.lon)).unzip();
            let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
            let max = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (!lats.is_empty()).then(|| (min(&lats), min(&lons), max(&lats), max(&lons)))
        });
        StageScope {
            cited: retrieved.iter().map(|e| e.id.clone()).collect(),
            features: ctx.map.features.iter().map(|f| f.name.clone()).collect(),
            bbox,
            max_drones: ctx.briefing.drones.len(),
        }
    }

    /// Renders the stage's prompt and asks: a model through a [`ModelCall`], the
    /// deterministic reasoner at once.
    fn start_ask(
        &self,
        job: &mut ClueJob,
        ctx: &MissionContext,
        stage: Stage,
        retrieved: Vec<RetrievedEntry>,
        image: Option<Vec<u8>>,
        note: Option<String>,
    ) {
        let schema = schema_for(stage);
        let schema_text = serde_json::to_string(&schema).unwrap_or_default();
        let guidance = retrieved
            .iter()
            .map(|e| format!("- [{}] {} (source: {})", e.id, e.text, e.source))
            .collect::<Vec<_>>()
            .join("\n");
        let vars = job
            .vars
            .clone()
            .trusted("guidance", guidance)
            .trusted("output_schema", schema_text.clone());
        let is_model = self.backend.is_model();
        let (base, state, attempts) = match self.kb.prompts().render(stage, &vars) {
            Ok(p) => {
                let seq = job.next_seq;
                job.next_seq += 1;
                if is_model {
                    self.count_call(&mut job.counts, false);
                }
                (p, AskState::Out { seq, unsent: true }, Vec::new())
            }
            Err(e) => {
                tracing::warn!(stage = %stage, error = %e, "prompt could not be rendered");
                (
                    String::new(),
                    AskState::Answered(None),
                    vec![Attempt {
                        raw: String::new(),
                        outcome: AttemptOutcome::Failed {
                            error: e.to_string(),
                        },
                        elapsed_ms: None,
                    }],
                )
            }
        };
        let scope = Self::scope(ctx, &retrieved);
        job.asks.push(Ask {
            stage,
            note,
            retrieved,
            prompt: base.clone(),
            base,
            schema,
            schema_text,
            image,
            scope,
            tries: if is_model {
                self.config.max_attempts
            } else {
                1
            },
            attempts,
            state,
            elapsed_ms: 0,
        });
        if !is_model && let Some(idx) = job.asks.len().checked_sub(1) {
            // No IO: the deterministic reasoner answers from the facts, here.
            if matches!(job.asks[idx].state, AskState::Out { .. }) {
                let ask = &job.asks[idx];
                let facts = self.facts(job, ctx, &ask.retrieved);
                let req = StageRequest {
                    stage,
                    prompt: &ask.prompt,
                    schema: &ask.schema,
                    schema_name: stage.as_str(),
                    image_jpeg: ask.image.as_deref(),
                    scope: &ask.scope,
                    facts: Some(&facts),
                };
                let result = self.backend.complete(&req);
                self.take_answer(job, ctx, idx, result, None);
            }
        }
    }

    fn count_call(&self, counts: &mut Counts, regeneration: bool) {
        use std::sync::atomic::Ordering;
        if regeneration {
            counts.regenerations += 1;
            self.regenerations.fetch_add(1, Ordering::Relaxed);
        }
        counts.model_calls += 1;
        self.model_calls.fetch_add(1, Ordering::Relaxed);
    }

    fn take_answer(
        &self,
        job: &mut ClueJob,
        ctx: &MissionContext,
        idx: usize,
        result: Result<String, ReasonerError>,
        elapsed_ms: Option<u64>,
    ) {
        let vcx = self.vcx(ctx);
        let is_model = self.backend.is_model();
        let mut regenerate = false;
        {
            let ask = &mut job.asks[idx];
            ask.elapsed_ms += elapsed_ms.unwrap_or(0);
            match result {
                Err(e) => {
                    // Transport failures and timeouts were already retried by the backend or
                    // are past the deadline: give up on this stage.
                    ask.attempts.push(Attempt {
                        raw: String::new(),
                        outcome: AttemptOutcome::Failed {
                            error: e.to_string(),
                        },
                        elapsed_ms,
                    });
                    ask.state = AskState::Answered(None);
                }
                Ok(raw) => match check(ask.stage, &raw, &vcx) {
                    Ok((value, fixes)) => {
                        let outcome = if fixes.is_empty() {
                            AttemptOutcome::Valid
                        } else {
                            job.counts.repairs += 1;
                            self.repairs
                                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            AttemptOutcome::Repaired { fixes }
                        };
                        ask.attempts.push(Attempt {
                            raw: truncate(&raw, 2000),
                            outcome,
                            elapsed_ms,
                        });
                        ask.state = AskState::Answered(Some(value));
                    }
                    Err(error) => {
                        tracing::info!(stage = %ask.stage, attempt = ask.attempts.len() + 1, %error, "invalid answer");
                        ask.attempts.push(Attempt {
                            raw: truncate(&raw, 2000),
                            outcome: AttemptOutcome::Invalid {
                                error: error.clone(),
                            },
                            elapsed_ms,
                        });
                        if (ask.attempts.len() as u32) < ask.tries {
                            let rv = PromptVars::new()
                                .trusted("validation_error", error)
                                .untrusted("previous_answer", truncate(&raw, 4000))
                                .trusted("output_schema", ask.schema_text.clone());
                            ask.prompt = match self.kb.prompts().render_named("repair", &rv) {
                                Ok(r) => format!("{}\n\n{r}", ask.base),
                                Err(_) => ask.base.clone(),
                            };
                            ask.state = AskState::Out {
                                seq: job.next_seq,
                                unsent: true,
                            };
                            job.next_seq += 1;
                            regenerate = true;
                        } else {
                            ask.state = AskState::Answered(None);
                        }
                    }
                },
            }
        }
        if regenerate && is_model {
            self.count_call(&mut job.counts, true);
        } else if regenerate {
            // The deterministic reasoner cannot be asked again; it never answers invalidly.
            job.asks[idx].state = AskState::Answered(None);
        }
    }

    /// Every ask of the phase is answered: the outputs (or the deterministic fallback) go
    /// into the trace and the job moves on.
    fn finish_phase(&self, job: &mut ClueJob, ctx: &MissionContext) {
        let asks = std::mem::take(&mut job.asks);
        match job.phase {
            Phase::Reclassify => {
                let out: ReclassifyOutput = self.conclude_ask(job, ctx, asks);
                job.c_cv_used = out.confidence;
                job.vars = job.vars.clone().untrusted("clue_label", out.label.clone());
                job.reclassified = Some(out);
                job.phase = Phase::Relevance;
            }
            Phase::Relevance => {
                let out: RelevanceOutput = self.conclude_ask(job, ctx, asks);
                job.vars = job
                    .vars
                    .clone()
                    .trusted("relevance", out.relevance.to_string())
                    .untrusted("relevance_rationale", out.rationale.clone());
                job.relevance = Some(out);
                job.phase = Phase::Tactics;
            }
            Phase::Tactics => {
                let out: TacticsOutput = self.conclude_ask(job, ctx, asks);
                job.vars = job.vars.clone().untrusted(
                    "tactics",
                    format!(
                        "{} (strategy {}, C_interp {})",
                        out.implication, out.strategy, out.c_interp
                    ),
                );
                job.tactics = Some(out);
                job.phase = Phase::Plan;
            }
            Phase::Plan => {
                let out: PlanOutput = self.conclude_ask(job, ctx, asks);
                job.vars = job
                    .vars
                    .clone()
                    .untrusted("plan", serde_json::to_string(&out).unwrap_or_default());
                job.plan = Some(out);
                job.phase = Phase::Advocates;
            }
            Phase::Advocates => {
                for ask in asks {
                    let stage = ask.stage;
                    let op = self.persona_trace(job, ask);
                    let i = match stage {
                        Stage::AdvocateSafety => 0,
                        Stage::AdvocateEthics => 1,
                        _ => 2,
                    };
                    if let (Some(op), Some(report)) = (op, job.reports.get_mut(i)) {
                        report.merge_persona(op);
                    }
                }
                job.phase = Phase::Decide;
            }
            Phase::Decide | Phase::Done => {}
        }
    }

    /// The stage's output from its answer, else the deterministic reasoner's; traced.
    fn conclude_ask<T: StageOutput>(
        &self,
        job: &mut ClueJob,
        ctx: &MissionContext,
        mut asks: Vec<Ask>,
    ) -> T {
        let Some(ask) = asks.pop() else {
            let facts = self.facts(job, ctx, &[]);
            return fallback::<T>(&facts);
        };
        let answered = match ask.state {
            AskState::Answered(Some(v)) => serde_json::from_value::<T>(v).ok(),
            _ => None,
        };
        let model = self.backend.is_model();
        let (out, source) = match answered {
            Some(v) => (
                v,
                if model {
                    OutputSource::Model
                } else {
                    OutputSource::Deterministic
                },
            ),
            None => {
                job.counts.fallbacks += 1;
                self.fallbacks
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                tracing::warn!(stage = %T::STAGE, backend = %self.backend.name(), "no valid answer: falling back to the deterministic reasoner");
                let facts = self.facts(job, ctx, &ask.retrieved);
                (fallback::<T>(&facts), OutputSource::Fallback)
            }
        };
        job.stages.push(StageTrace {
            stage: T::STAGE,
            paper_stage: T::STAGE.paper_stage(),
            source,
            note: ask.note,
            retrieved: ask.retrieved.iter().map(|e| e.id.clone()).collect(),
            prompt_chars: ask.prompt.len(),
            attempts: ask.attempts,
            output: serde_json::to_value(&out).unwrap_or_default(),
            backend: model.then(|| self.backend.name()),
            elapsed_ms: model.then_some(ask.elapsed_ms),
        });
        out
    }

    /// A persona's opinion, if it gave a valid one; traced either way.
    fn persona_trace(&self, job: &mut ClueJob, ask: Ask) -> Option<types::AdvocateOpinion> {
        let op: Option<types::AdvocateOpinion> = match &ask.state {
            AskState::Answered(Some(v)) => serde_json::from_value(v.clone()).ok(),
            _ => None,
        };
        if op.is_none() {
            job.counts.fallbacks += 1;
            self.fallbacks
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            tracing::warn!(stage = %ask.stage, "persona gave no valid answer: rule checks only");
        }
        job.stages.push(StageTrace {
            stage: ask.stage,
            paper_stage: 6,
            source: if op.is_some() {
                OutputSource::Model
            } else {
                OutputSource::Fallback
            },
            note: Some("advocate persona".into()),
            retrieved: ask.retrieved.iter().map(|e| e.id.clone()).collect(),
            prompt_chars: ask.prompt.len(),
            attempts: ask.attempts,
            output: op
                .as_ref()
                .and_then(|o| serde_json::to_value(o).ok())
                .unwrap_or_default(),
            backend: Some(self.backend.name()),
            elapsed_ms: Some(ask.elapsed_ms),
        });
        op
    }

    /// Stage 6's rule checks (always run; a model's personas add to them).
    fn advocates_rules(&self, job: &mut ClueJob, ctx: &MissionContext) {
        let (Some(plan), Some(relevance)) = (&job.plan, &job.relevance) else {
            return;
        };
        let cost = self.estimate_cost(plan, &job.clue, job.drone, ctx);
        let adv_in = AdvocateInput {
            ctx,
            clue: &job.clue,
            plan,
            relevance: relevance.relevance,
            cost: &cost,
            battery_reserve_pct: self.config.guardrails.battery_reserve_pct,
        };
        job.reports = vec![
            advocates::safety(&adv_in),
            advocates::ethics(&adv_in),
            advocates::regulatory(&adv_in),
        ];
        job.cost = Some(cost);
    }

    /// Stage 6's rule traces and stage 7: the decision.
    fn conclude(&self, job: &mut ClueJob) -> Option<Assessment> {
        let relevance = job.relevance.clone()?;
        let tactics = job.tactics.clone()?;
        let plan = job.plan.clone()?;
        let cost = job.cost?;
        let clue = &job.clue;
        for (r, stage) in job.reports.iter().zip([
            Stage::AdvocateSafety,
            Stage::AdvocateEthics,
            Stage::AdvocateRegulatory,
        ]) {
            job.stages.push(StageTrace {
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
                backend: None,
                elapsed_ms: None,
            });
        }
        let votes = advocates::tally(&job.reports);
        let evidence = ClueEvidence {
            clue: Some(clue.clue.clone()),
            relevance: relevance.relevance,
            c_cv: job.c_cv_used,
            c_interp: tactics.c_interp,
        };
        let alpha = job.belief.alpha(&evidence);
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
        let belief = *job.belief.distribution();
        let decision = guardrails::decide(
            &AutonomyInput {
                relevance: relevance.relevance,
                alpha,
                proposed: plan.strategy,
                active: job.active,
                belief: &belief,
                updates_belief,
                cost,
                votes,
                must_notify: is_person,
                cited,
            },
            &self.config.guardrails,
        );
        job.stages.push(StageTrace {
            stage: Stage::Autonomy,
            paper_stage: 7,
            source: OutputSource::Rules,
            note: Some("belief-entropy and cost-benefit guardrails (rules, not a model)".into()),
            retrieved: vec![],
            prompt_chars: 0,
            attempts: vec![],
            output: serde_json::to_value(&decision).unwrap_or_default(),
            backend: None,
            elapsed_ms: None,
        });
        use guardrails::DecisionKind as K;
        let belief_update = updates_belief.then_some(ProposedUpdate {
            strategy: plan.strategy,
            evidence,
            gamma: alpha,
            autonomous: matches!(decision.kind, K::Act | K::ActAndNotify),
        });
        if job.counts.fallbacks > 0 {
            tracing::warn!(clue = %clue.clue, fallbacks = job.counts.fallbacks, "model answers replaced by the deterministic reasoner");
        }
        Some(Assessment {
            clue: clue.clue.clone(),
            backend: self.backend.name(),
            retrieval: format!("{:?}", self.retriever.mode()),
            stages: std::mem::take(&mut job.stages),
            relevance,
            tactics,
            plan,
            cost,
            advocates: std::mem::take(&mut job.reports),
            decision,
            belief_update,
            counts: job.counts,
        })
    }
}
