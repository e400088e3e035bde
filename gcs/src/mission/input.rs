//! Everything that can change the mission core, as one value: what the journal writes
//! before the core acts on it, what a restart feeds back in, and what `cairn-gcs replay`
//! reads from a recording. The core is deterministic in these inputs and their times, so
//! the same sequence gives the same belief, decisions and messages.

use cairn_proto::window::Observed;
use cairn_proto::{ApprovalId, MissionTime, OperatorDecision, Verdict, topics};
use serde::{Deserialize, Serialize};

use super::{MissionControl, MissionError, OperatorAction, SearchOutcome};

/// One input to [`MissionControl`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// No `deny_unknown_fields`: serde cannot combine it with the flattening in StampedInput.
#[serde(tag = "input", rename_all = "snake_case")]
pub enum MissionInput {
    /// A drone's publication as it came off the broker: topic and the raw payload, checked
    /// again by [`topics::accept`] when applied (a refused one changes nothing).
    Envelope { topic: String, payload: String },
    /// Time passes (unattended approvals, silent drones, coverage, allocation).
    Tick,
    /// An operator's decision on a pending approval.
    Decision {
        approval: ApprovalId,
        verdict: Verdict,
        operator: String,
        note: Option<String>,
    },
    /// An operator's action beyond approvals.
    Operator {
        action: OperatorAction,
        operator: String,
        note: Option<String>,
    },
    /// The search ends (operator, time limit); every drone is recalled.
    EndSearch { outcome: SearchOutcome, why: String },
    /// The GCS restarted: every drone's current task is sent again (agents ignore a task
    /// they already hold).
    Resumed,
    /// A model backend's answer to a call the core made (or why there is none: the
    /// deadline passed, the connection was refused), as the shell got it.
    ModelAnswer(crate::pipeline::job::ModelAnswer),
}

/// An input with the mission time it was applied at.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StampedInput {
    pub at: MissionTime,
    #[serde(flatten)]
    pub input: MissionInput,
}

impl MissionInput {
    /// The input's name, e.g. `envelope` or `tick`.
    pub fn kind(&self) -> &'static str {
        match self {
            MissionInput::Envelope { .. } => "envelope",
            MissionInput::Tick => "tick",
            MissionInput::Decision { .. } => "decision",
            MissionInput::Operator { .. } => "operator",
            MissionInput::EndSearch { .. } => "end_search",
            MissionInput::Resumed => "resumed",
            MissionInput::ModelAnswer(_) => "model_answer",
        }
    }

    /// Whether the operator is waiting on the answer (the journal syncs these at once).
    pub fn is_operator(&self) -> bool {
        matches!(
            self,
            MissionInput::Decision { .. }
                | MissionInput::Operator { .. }
                | MissionInput::EndSearch { .. }
        )
    }
}

impl MissionControl {
    /// Applies one input at `now`; returns what was done, in words, or why it was refused.
    /// A drone envelope the topic rules refuse is an `Err` and changes nothing.
    pub fn apply(
        &mut self,
        input: &MissionInput,
        now: MissionTime,
    ) -> Result<String, MissionError> {
        match input {
            MissionInput::Envelope { topic, payload } => {
                let mission = self.ctx.briefing.mission.clone();
                let (_, env) = topics::accept(
                    &mission,
                    &cairn_proto::NodeId::Gcs,
                    topic,
                    payload.as_bytes(),
                )
                .map_err(|r| MissionError::Refused(format!("{topic}: {r}")))?;
                // Before de-duplication and the ack: a stale envelope is not acked, so a live
                // drone sends it again, stamped afresh.
                match self.window.check(&env, now) {
                    Err(stale) => {
                        self.counts.stale += 1;
                        return Err(MissionError::Refused(format!("{topic}: {stale}")));
                    }
                    Ok(Observed::SteppedAhead { by_s }) => {
                        // Followed, not refused; it makes the drone's older envelopes stale,
                        // so a forged future stamp shows here.
                        self.counts.clock_steps += 1;
                        tracing::warn!(sender = %env.sender, by_s, topic, "drone's clock stepped ahead");
                    }
                    Ok(_) => {}
                }
                let kind = env.message.kind();
                self.handle(env, now);
                Ok(format!("handled {kind}"))
            }
            MissionInput::Tick => {
                self.tick(now);
                Ok("tick".into())
            }
            MissionInput::Decision {
                approval,
                verdict,
                operator,
                note,
            } => {
                self.decide(
                    approval,
                    OperatorDecision {
                        approval: approval.clone(),
                        verdict: verdict.clone(),
                        operator: operator.clone(),
                        note: note.clone(),
                        decided_at: now,
                    },
                )?;
                Ok(format!("{operator} decided {verdict:?} on {approval}"))
            }
            MissionInput::Operator {
                action,
                operator,
                note,
            } => self.operator_action(action.clone(), operator, note.clone(), now),
            MissionInput::EndSearch { outcome, why } => {
                if self.recall_status().is_some() {
                    return Err(MissionError::Refused("the search has already ended".into()));
                }
                self.end_search(*outcome, why, now);
                Ok(format!("search ended: {why}"))
            }
            MissionInput::Resumed => {
                let n = self.reconfirm_tasks(now);
                Ok(format!("resumed; {n} current tasks sent again"))
            }
            MissionInput::ModelAnswer(a) => {
                self.now = self.now.max(now);
                self.on_model_answer(a.clone())
            }
        }
    }
}

impl MissionControl {
    /// [`MissionControl::apply`], and what the core did for it: the messages it queued
    /// (drained), the timeline events it added and the belief if it changed.
    pub fn apply_collect(
        &mut self,
        input: &MissionInput,
        now: MissionTime,
    ) -> (Result<String, MissionError>, crate::recording::Effects) {
        let events_before = self.timeline.len();
        let revision_before = self.belief.revision();
        let result = self.apply(input, now);
        let outputs = std::iter::from_fn(|| self.poll_outgoing())
            .map(|(topic, envelope)| crate::recording::Output { topic, envelope })
            .collect();
        let events = self.timeline[events_before.min(self.timeline.len())..].to_vec();
        let belief =
            (self.belief.revision() != revision_before).then(|| crate::recording::BeliefRecord {
                at: self.now,
                revision: self.belief.revision(),
                probabilities: self.belief.distribution().iter().map(|(_, p)| p).collect(),
            });
        (
            result,
            crate::recording::Effects {
                outputs,
                events,
                belief,
            },
        )
    }
}
