//! A clue through the mission core: the pipeline job (its model calls out, their answers in),
//! then the decision — act, ask the operator, or confirm a sighting — and the tasks.

use super::*;

impl MissionControl {
    /// The stage 2-7 trace of a clue, if it was assessed.
    pub fn assessment(&self, clue: &ClueId) -> Option<&Assessment> {
        self.assessments.get(clue)
    }

    /// The model calls made since the last time, for the shell to run (off the core's
    /// lock, under its deadline); each answer comes back as [`MissionInput::ModelAnswer`].
    /// Calls answered in the meantime (a restart's replay) are left out.
    #[must_use]
    pub fn take_model_calls(&mut self) -> Vec<ModelCall> {
        std::mem::take(&mut self.calls_new)
            .into_iter()
            .filter_map(|k| self.calls_out.get(&k).cloned())
            .collect()
    }

    /// Clues waiting on a model, and the stages they wait for.
    pub fn reasoning(&self) -> Vec<(ClueId, Vec<cairn_kb::Stage>)> {
        self.reasoning
            .iter()
            .map(|(c, j)| (c.clone(), j.waiting_on()))
            .collect()
    }

    /// The pipeline's backend (the shell runs its calls).
    pub fn reasoner(&self) -> &std::sync::Arc<dyn crate::reasoner::Reasoner> {
        self.pipeline.backend()
    }

    /// A model's answer to one of the calls: the clue's job goes on, and when its stages
    /// are done the decision is taken as for any clue.
    pub(super) fn on_model_answer(&mut self, answer: ModelAnswer) -> Result<String, MissionError> {
        let key = (answer.clue.clone(), answer.seq);
        if self.calls_out.remove(&key).is_none() {
            return Err(MissionError::Refused(format!(
                "model answer for clue {} call {}: no such call is waiting",
                key.0, key.1
            )));
        }
        let Some(mut job) = self.reasoning.remove(&key.0) else {
            return Err(MissionError::Refused(format!(
                "model answer for clue {}: the clue is not being reasoned about",
                key.0
            )));
        };
        let what = match &answer.result {
            Ok(_) => format!("answered in {} ms", answer.elapsed_ms),
            Err(e) => format!("no answer ({e})"),
        };
        if let Err(e) = self.pipeline.answer(&mut job, &self.ctx, answer) {
            self.reasoning.insert(key.0.clone(), job);
            return Err(MissionError::Refused(e.to_string()));
        }
        self.continue_job(job);
        self.after_change();
        Ok(format!("clue {} call {}: {what}", key.0, key.1))
    }

    /// Steps a clue's job: its calls go out, or its assessment is acted on.
    pub(super) fn continue_job(&mut self, mut job: ClueJob) {
        match self.pipeline.step(&mut job, &self.ctx) {
            Step::Done(a) => {
                let c = job.clue().clone();
                self.on_assessed(*a, c);
            }
            Step::Ask(calls) => {
                for call in calls {
                    let key = (call.clue.clone(), call.seq);
                    self.calls_new.push(key.clone());
                    self.calls_out.insert(key, call);
                }
                self.reasoning.insert(job.clue().clue.clone(), job);
            }
            Step::Waiting => {
                self.reasoning.insert(job.clue().clue.clone(), job);
            }
        }
    }

    pub(super) fn on_clue(&mut self, c: ClueReport) {
        if self.clues.contains_key(&c.clue) {
            // The same clue under a new message id (a drone restart without its journal).
            return;
        }
        self.counts.clues += 1;
        self.clues.insert(c.clue.clone(), c.clone());
        self.event(
            EventKind::ClueReceived {
                clue: c.clue.clone(),
                label: c.label.clone(),
                drone: c.drone.clone(),
            },
            format!(
                "C_cv {:.2} at {:.5},{:.5}",
                c.c_cv, c.position.lat, c.position.lon
            ),
        );
        let battery = self
            .drones
            .get(&c.drone)
            .map_or(80.0, |d| d.battery_pct.clamp(0.0, 100.0));
        let input = AssessInput {
            ctx: &self.ctx,
            clue: &c,
            belief: &self.belief,
            active: Some(self.active),
            drone: DroneState {
                battery_pct: battery,
                remaining_task_minutes: DroneState::default().remaining_task_minutes,
            },
        };
        let job = match self.pipeline.begin(&input) {
            Ok(j) => j,
            Err(e) => {
                self.event(
                    EventKind::DroneAlert {
                        drone: c.drone.clone(),
                        severity: Severity::Warning,
                        text: format!("clue {} could not be assessed: {e}", c.clue),
                    },
                    "pipeline error".into(),
                );
                return;
            }
        };
        self.continue_job(job);
    }

    /// Stages 2-7 are done for clue `c`: the decision, the belief and the tasks.
    pub(super) fn on_assessed(&mut self, a: Assessment, c: ClueReport) {
        let kind = a.decision.kind;
        self.assessments.insert(c.clue.clone(), a.clone());
        self.event(
            EventKind::ClueDecision {
                clue: c.clue.clone(),
                label: c.label.clone(),
                decision: kind,
                relevance: a.relevance.relevance,
                strategy: a.plan.strategy,
            },
            a.decision.rationale.join("; "),
        );
        if kind != DecisionKind::Ignore && is_sighting(&a, &c) {
            // The drones go to the sighting when that is autonomous; the find itself, and
            // anything the guardrails held back, wait for the operator.
            let tasks = self.tasks_for(&a, &c);
            let held = if matches!(kind, DecisionKind::Act | DecisionKind::ActAndNotify) {
                self.planner
                    .handle(PlannerInput::ApprovedTasks(tasks), self.now);
                Vec::new()
            } else {
                tasks
            };
            self.ask_to_confirm_find(a, &c, held);
            return;
        }
        if self.cfg.ablate_clue_updates {
            // Ablation: the clue moves neither the belief nor the plan.
            return;
        }
        // Where a relevant clue lies shows the direction of travel, whatever the strategy;
        // like the belief update it waits for the operator when the decision does.
        let strength = match a.relevance.relevance {
            cairn_proto::Level::High => 1.0,
            cairn_proto::Level::Medium => 0.5,
            _ => 0.0,
        };
        if strength > 0.0 {
            let travel = PlannerInput::ClueAt {
                at: c.position.latlon(),
                strength,
                label: format!("{} ({})", c.label, c.clue),
            };
            match kind {
                DecisionKind::Act | DecisionKind::ActAndNotify => {
                    self.planner.handle(travel, self.now);
                }
                DecisionKind::AskHuman | DecisionKind::Queue => {
                    self.travel_pending.insert(c.clue.clone(), travel);
                }
                DecisionKind::Ignore => {}
            }
        }
        match kind {
            DecisionKind::Ignore => {}
            DecisionKind::Act | DecisionKind::ActAndNotify => {
                if let Some(u) = &a.belief_update
                    && u.autonomous
                {
                    a.apply(&mut self.belief, self.now);
                }
                self.active = a.plan.strategy;
                let tasks = self.tasks_for(&a, &c);
                self.planner
                    .handle(PlannerInput::ApprovedTasks(tasks), self.now);
                if kind == DecisionKind::ActAndNotify {
                    self.send(
                        None,
                        Channel::Alerts,
                        Message::Alert(Alert {
                            severity: Severity::Info,
                            source: "guardrails".into(),
                            text: format!(
                                "acted on {} ({}): {}",
                                c.label,
                                c.clue,
                                a.decision.rationale.join("; ")
                            ),
                            clue: Some(c.clue.clone()),
                            task: None,
                        }),
                    );
                }
            }
            DecisionKind::AskHuman | DecisionKind::Queue => {
                let tasks = self.tasks_for(&a, &c);
                self.open_approval(a, &c, tasks);
            }
        }
    }

    /// A sighting of the person: the drones already act on it (inspect, orbit); the operator
    /// confirms from the image that it is the person before the mission counts as found.
    pub(super) fn ask_to_confirm_find(
        &mut self,
        a: Assessment,
        c: &ClueReport,
        held: Vec<TaskAssignment>,
    ) {
        let question = format!(
            "possible sighting of the person ({}, C_cv {:.2}) by {}: is it the person?",
            c.clue, c.c_cv, c.drone
        );
        let rationale = a.decision.rationale.join("; ");
        let note = format!("confirm the find: {rationale}");
        self.raise_approval(
            a,
            c,
            ApprovalSubject::ConfirmClue,
            question,
            rationale,
            note,
            held,
        );
    }

    /// Stage 5's circles as drone tasks (the planner re-homes them to the best drone).
    pub(super) fn tasks_for(&mut self, a: &Assessment, c: &ClueReport) -> Vec<TaskAssignment> {
        let mut out = Vec::new();
        for t in &a.plan.tasks {
            self.next_task += 1;
            let task = TaskId::new(format!("mc{}", self.next_task))
                .unwrap_or_else(|_| TaskId::from_counter(self.next_task));
            out.push(TaskAssignment {
                task,
                drone: c.drone.clone(),
                kind: task_kind(t, &self.cfg),
                priority: 5,
                strategy: Some(a.plan.strategy),
                rationale: format!("clue {} ({}): {}", c.clue, c.label, a.plan.rationale),
                preempt: t.action == TaskAction::Inspect,
            });
        }
        out
    }
}

/// Whether an accepted clue is a sighting of the person themself: a person
/// ([`ClueReport::is_person`]) judged highly relevant.
fn is_sighting(a: &Assessment, c: &ClueReport) -> bool {
    c.is_person() && a.relevance.relevance == cairn_proto::Level::High
}

/// A circle as a 16-gon.
fn circle(t: &PlannedTask) -> GeoPolygon {
    GeoPolygon::new(t.ring(16))
}

fn task_kind(t: &PlannedTask, cfg: &MissionConfig) -> TaskKind {
    let alt = t.altitude_m;
    match t.action {
        TaskAction::Inspect | TaskAction::StructureCheck => TaskKind::Orbit {
            center: t.center(),
            radius_m: if t.action == TaskAction::Inspect {
                cfg.inspect_radius_m
            } else {
                t.radius_m.min(100.0)
            },
            altitude_rel_m: alt,
            turns: 1.0,
        },
        TaskAction::AreaSweep => TaskKind::AreaSweep {
            area: circle(t),
            pattern: SweepPattern::Lawnmower {
                spacing_m: cfg.sweep_spacing_m,
                heading_deg: 0.0,
            },
            altitude_rel_m: alt,
            speed_m_s: None,
        },
        TaskAction::Shoreline | TaskAction::TrailFollow => {
            let mut line = t.ring(16);
            if let Some(first) = line.first().copied() {
                line.push(first);
            }
            TaskKind::FollowLine {
                line,
                altitude_rel_m: alt,
                offsets_m: vec![0.0],
                speed_m_s: None,
            }
        }
    }
}
