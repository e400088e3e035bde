//! The operator's approvals: raised with their deadline, decided by a person or the
//! unattended policy, and what a decision releases or drops.

use super::*;

impl MissionControl {
    /// Approvals waiting, oldest first.
    pub fn pending(&self) -> impl Iterator<Item = &PendingApproval> {
        self.pending.values()
    }
    /// An operator's decision on a pending approval (from the HTTP API or the console).
    pub fn decide(
        &mut self,
        approval: &ApprovalId,
        decision: OperatorDecision,
    ) -> Result<(), MissionError> {
        if !self.pending.contains_key(approval) || &decision.approval != approval {
            return Err(MissionError::UnknownApproval(approval.clone()));
        }
        self.now = self.now.max(decision.decided_at);
        self.counts.human_decisions += 1;
        self.resolve(decision);
        self.after_change();
        Ok(())
    }

    pub(super) fn resolve(&mut self, d: OperatorDecision) {
        let Some(p) = self.pending.remove(&d.approval) else {
            return;
        };
        let approved = !matches!(d.verdict, Verdict::Reject);
        if !approved && let Some(clue) = &p.request.clue {
            self.travel_pending.remove(clue);
        }
        let mut rationale = format!("{} decided {:?}", d.operator, d.verdict);
        if let Some(n) = &d.note {
            rationale.push_str(&format!(" ({n})"));
        }
        self.event(
            EventKind::ApprovalDecided {
                approval: d.approval.clone(),
                verdict: d.verdict.clone(),
                operator: d.operator.clone(),
            },
            rationale,
        );
        // A find is the operator's to confirm: its tasks already run, nothing else waits.
        if matches!(p.request.subject, ApprovalSubject::ConfirmClue) && p.from_drone.is_none() {
            if approved && let Some(clue) = &p.request.clue {
                self.mark_found(clue);
            }
        } else if let Some(a) = &p.assessment
            && approved
        {
            let target = match d.verdict {
                Verdict::Modify { strategy } => strategy,
                _ => a.plan.strategy,
            };
            if let Some(u) = &a.belief_update
                && let Err(e) = self.belief.apply_clue(target, u.evidence.clone(), self.now)
            {
                tracing::warn!(error = %e, "approved belief update refused");
            }
            if target != self.active {
                self.active = target;
            }
            if let Some(clue) = &p.request.clue
                && let Some(travel) = self.travel_pending.remove(clue)
            {
                self.planner.handle(travel, self.now);
            }
        }
        self.planner.handle(
            PlannerInput::ApprovalResolved {
                approval: d.approval.clone(),
                approved,
            },
            self.now,
        );
        if let Some(drone) = p.from_drone {
            self.send(
                Some(&drone),
                Channel::Decisions,
                Message::OperatorDecision(d),
            );
        }
    }

    pub(super) fn open_approval(
        &mut self,
        a: Assessment,
        c: &ClueReport,
        tasks: Vec<TaskAssignment>,
    ) {
        let subject = if a.plan.strategy != self.active {
            ApprovalSubject::StrategySwitch {
                from: self.active,
                to: a.plan.strategy,
            }
        } else if !a.decision.concerns.is_empty() && a.decision.kind == DecisionKind::AskHuman {
            ApprovalSubject::AdvocateConcern {
                concerns: a.decision.concerns.clone(),
            }
        } else {
            ApprovalSubject::CostlyTasks {
                tasks: tasks.clone(),
                cost_minutes: a.cost.flight_minutes + a.cost.abandoned_minutes,
            }
        };
        let question = format!(
            "{} ({}) suggests {}: approve {} task(s)?",
            c.label,
            c.clue,
            a.plan.strategy,
            tasks.len()
        );
        // The concerns repeat the guardrails' sentences that raised them: say each once.
        let rationale =
            narrative::say_once(a.decision.rationale.iter().chain(&a.decision.concerns));
        let note = rationale.clone();
        self.raise_approval(a, c, subject, question, rationale, note, tasks);
    }

    /// Publishes an approval request about clue `c`, logs it, and holds `tasks` in the
    /// planner until the operator answers.
    #[allow(clippy::too_many_arguments)] // one call site per kind of request
    pub(super) fn raise_approval(
        &mut self,
        a: Assessment,
        c: &ClueReport,
        subject: ApprovalSubject,
        question: String,
        rationale: String,
        note: String,
        tasks: Vec<TaskAssignment>,
    ) {
        self.next_approval += 1;
        let id = ApprovalId::from_counter(self.next_approval);
        let request = ApprovalRequest {
            approval: id.clone(),
            clue: Some(c.clue.clone()),
            subject,
            question,
            rationale,
            requested_at: self.now,
            deadline: self.deadline(self.now),
        };
        self.counts.approvals += 1;
        self.event(
            EventKind::ApprovalRequested {
                approval: id.clone(),
                clue: Some(c.clue.clone()),
            },
            note,
        );
        self.send(
            None,
            Channel::ApprovalRequests,
            Message::ApprovalRequest(request.clone()),
        );
        let ids = tasks.iter().map(|t| t.task.clone()).collect();
        self.planner.handle(
            PlannerInput::PendingApproval {
                approval: id.clone(),
                tasks,
            },
            self.now,
        );
        self.pending.insert(
            id,
            PendingApproval {
                request,
                assessment: Some(a),
                from_drone: None,
                tasks: ids,
            },
        );
    }

    pub(super) fn deadline(&self, at: MissionTime) -> Option<MissionTime> {
        match self.cfg.unattended {
            // Saturating (`after_s` is validated to a day; 1e300 overflowed the addition).
            UnattendedPolicy::ApproveAfter { after_s } => {
                Some(at + cairn_proto::time::secs(after_s))
            }
            UnattendedPolicy::AlwaysWait => None,
        }
    }
}
