//! The timeline in words: one sentence per event, as a SAR coordinator would log it. The
//! mission report's `timeline.md`, the runner's terminal lines and the console share these.

use super::{EventKind, OperatorAction, SearchOutcome, TimelineEvent};
use crate::guardrails::DecisionKind;
use cairn_proto::Verdict;

/// What stage 7 decided, in words.
pub fn decision_words(d: DecisionKind) -> &'static str {
    match d {
        DecisionKind::Ignore => "ignore",
        DecisionKind::Act => "act",
        DecisionKind::ActAndNotify => "act and notify the operator",
        DecisionKind::AskHuman => "ask the operator",
        DecisionKind::Queue => "queue for the operator",
    }
}

fn verdict_words(v: &Verdict) -> String {
    match v {
        Verdict::Approve => "approved".into(),
        Verdict::Reject => "rejected".into(),
        Verdict::Modify { strategy } => format!("approved with strategy {strategy}"),
    }
}

fn action_words(a: &OperatorAction) -> String {
    match a {
        OperatorAction::Boost { strategy, gamma } => format!("boosted {strategy} (γ = {gamma})"),
        OperatorAction::Reduce { strategy, gamma } => {
            format!("reduced {strategy} (γ = -{gamma})")
        }
        OperatorAction::ResetBelief => "reset the belief to the prior".into(),
        OperatorAction::Recall { drone } => format!("recalled {drone}"),
        OperatorAction::Release { drone } => format!("released {drone} to the planner"),
        OperatorAction::Pause => "paused the swarm".into(),
        OperatorAction::Resume => "resumed the swarm".into(),
        OperatorAction::Dispatch { task, drone } => format!("dispatched task {task} to {drone}"),
    }
}

impl TimelineEvent {
    /// What happened, in one sentence (no rationale; see [`TimelineEvent::rationale`]).
    pub fn sentence(&self) -> String {
        match &self.kind {
            EventKind::MissionStarted => "mission started".into(),
            EventKind::ClueReceived { clue, label, drone } => {
                format!("clue {label} ({clue}) reported by {drone}")
            }
            EventKind::Duplicate { message } => {
                format!("a re-sent copy of message {message} was dropped")
            }
            EventKind::ClueDecision {
                clue,
                label,
                decision,
                relevance,
                strategy,
            } => format!(
                "decision on {label} ({clue}): {} (relevance {relevance}, strategy {strategy})",
                decision_words(*decision)
            ),
            EventKind::ApprovalRequested { approval, clue } => match clue {
                Some(c) => format!("approval {approval} requested for clue {c}"),
                None => format!("approval {approval} requested"),
            },
            EventKind::ApprovalDecided {
                approval,
                verdict,
                operator,
            } => format!(
                "approval {approval} {} by {operator}",
                verdict_words(verdict)
            ),
            EventKind::BeliefUpdated {
                dominant,
                entropy,
                revision,
            } => format!("belief revision {revision}: {dominant} leads (entropy {entropy:.2})"),
            EventKind::TaskAssigned {
                task,
                drone,
                strategy,
            } => match strategy {
                Some(s) => format!("task {task} ({s}) assigned to {drone}"),
                None => format!("task {task} assigned to {drone}"),
            },
            EventKind::TaskFinished { task, drone, state } => {
                format!("{drone} finished task {task}: {state}")
            }
            EventKind::TaskReassigned { task, from } => {
                format!("task {task} taken from {from} for reassignment")
            }
            EventKind::DroneOnline { drone } => format!("{drone} online"),
            EventKind::DroneLost { drone } => format!("{drone} LOST"),
            EventKind::DroneLanded { drone, from_home_m } => {
                format!("{drone} landed {from_home_m:.0} m from home")
            }
            EventKind::DroneStoodDown { drone } => format!("{drone} stood down"),
            EventKind::DroneOverdue { drone } => {
                format!("{drone} OVERDUE: not landed after the recall")
            }
            EventKind::DroneAlert {
                drone,
                severity,
                text,
            } => format!(
                "{} alert from {drone}: {text}",
                format!("{severity:?}").to_lowercase()
            ),
            EventKind::PersonFound { clue, drone } => {
                format!("PERSON FOUND: {clue} by {drone}")
            }
            EventKind::SearchEnded { outcome } => match outcome {
                SearchOutcome::Found => "search ended: the person is found".into(),
                SearchOutcome::CalledOff => "search called off".into(),
            },
            EventKind::OperatorAction { operator, action } => {
                format!("{operator} {}", action_words(action))
            }
        }
    }
}

/// Joins reasons with "; ", each distinct one once, in first-seen order.
pub fn say_once<'a>(reasons: impl IntoIterator<Item = &'a String>) -> String {
    let mut seen: Vec<&str> = Vec::new();
    for r in reasons {
        if !r.trim().is_empty() && !seen.contains(&r.as_str()) {
            seen.push(r);
        }
    }
    seen.join("; ")
}

/// The timeline as a markdown table: time, what happened, why.
pub fn timeline_markdown(timeline: &[TimelineEvent]) -> String {
    let clean = |s: &str| s.replace('|', "\\|").replace('\n', " ");
    let mut out = String::from("| t (s) | event | why |\n|---:|---|---|\n");
    for e in timeline {
        out.push_str(&format!(
            "| {:.1} | {} | {} |\n",
            e.at.as_secs_f64(),
            clean(&e.sentence()),
            clean(&e.rationale)
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use cairn_proto::{ClueId, DroneId, Level, MissionTime, Strategy};

    fn ev(kind: EventKind, rationale: &str) -> TimelineEvent {
        TimelineEvent {
            at: MissionTime::from_millis(61_500),
            kind,
            rationale: rationale.into(),
        }
    }

    #[test]
    fn a_decision_reads_as_a_sentence_with_its_reason_beside_it() {
        let e = ev(
            EventKind::ClueDecision {
                clue: ClueId::new("uav-2:c1").unwrap(),
                label: "hat".into(),
                decision: DecisionKind::AskHuman,
                relevance: Level::High,
                strategy: Strategy::Waterways,
            },
            "entropy is high | so ask",
        );
        assert_eq!(
            e.sentence(),
            "decision on hat (uav-2:c1): ask the operator (relevance high, strategy waterways)"
        );
        let md = timeline_markdown(&[e]);
        assert!(md.contains("| 61.5 | decision on hat"), "{md}");
        assert!(md.contains("entropy is high \\| so ask"), "{md}");
        assert!(!md.contains('{'), "no JSON in the table: {md}");
    }

    #[test]
    fn each_reason_is_said_once() {
        let reasons = [
            "entropy 1.2 > 0.9: human required",
            "cost ok",
            "entropy 1.2 > 0.9: human required",
            "",
            "cost ok",
        ]
        .map(String::from);
        assert_eq!(
            say_once(&reasons),
            "entropy 1.2 > 0.9: human required; cost ok"
        );
    }

    #[test]
    fn a_landing_and_a_stand_down_are_not_losses() {
        let d = DroneId::new("uav-3").unwrap();
        let landed = ev(
            EventKind::DroneLanded {
                drone: d.clone(),
                from_home_m: 3.4,
            },
            "",
        );
        assert_eq!(landed.sentence(), "uav-3 landed 3 m from home");
        let down = ev(
            EventKind::DroneStoodDown { drone: d },
            "agent stopped, after landing",
        );
        assert!(!down.sentence().contains("LOST"));
    }
}
