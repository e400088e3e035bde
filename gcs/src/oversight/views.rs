//! The JSON the API returns: read-only views of the mission, built under the service lock.

use cairn_proto::{ClueReport, MissionTime, Strategy};
use serde::Serialize;
use serde_json::{Value, json};

use crate::mission::{EventKind, MissionControl, PendingApproval, TimelineEvent};
use crate::planner::{QueueState, TaskView};

fn secs(t: MissionTime) -> f64 {
    t.as_secs_f64()
}

/// A clue's summary for lists and the map.
pub fn clue_summary(mc: &MissionControl, c: &ClueReport) -> Value {
    let a = mc.assessment(&c.clue);
    json!({
        "clue": c.clue,
        "label": c.label,
        "drone": c.drone,
        "c_cv": c.c_cv,
        "detected_at_s": secs(c.detected_at),
        "position": c.position,
        "error_radius_m": c.error_radius_m,
        "description": c.description,
        "has_thumbnail": c.thumbnail.is_some(),
        "decision": a.map(|a| a.decision.kind),
        "relevance": a.map(|a| a.relevance.relevance),
        "strategy": a.map(|a| a.plan.strategy),
    })
}

/// A clue with its full stage-by-stage trace (the clue inspector).
pub fn clue_detail(mc: &MissionControl, c: &ClueReport) -> Value {
    let belief_changes: Vec<&crate::belief::BeliefUpdate> = mc
        .belief()
        .history()
        .iter()
        .filter(|u| match &u.cause {
            crate::belief::UpdateCause::Clue { evidence, .. } => {
                evidence.clue.as_ref() == Some(&c.clue)
            }
            _ => false,
        })
        .collect();
    let mut report = serde_json::to_value(c).unwrap_or(Value::Null);
    if let Some(o) = report.as_object_mut() {
        // The image is served at /api/clues/{id}/thumbnail.
        o.remove("thumbnail");
    }
    json!({
        "summary": clue_summary(mc, c),
        "report": report,
        "assessment": mc.assessment(&c.clue),
        // The stages a model is still working on (null once assessed).
        "reasoning": mc.reasoning().into_iter().find(|(id, _)| id == &c.clue).map(|(_, s)| s),
        "belief_updates": belief_changes,
    })
}

/// A pending approval with everything needed to decide.
pub fn approval(mc: &MissionControl, p: &PendingApproval, now: MissionTime) -> Value {
    let a = p.assessment.as_ref();
    let clue = p
        .request
        .clue
        .as_ref()
        .and_then(|id| mc.clues().get(id))
        .map(|c| clue_summary(mc, c));
    let tasks: Vec<TaskView> = mc
        .planner()
        .tasks()
        .into_iter()
        .filter(|t| p.tasks.contains(&t.task))
        .collect();
    json!({
        "approval": p.request.approval,
        "request": p.request,
        "requested_at_s": secs(p.request.requested_at),
        "deadline_s": p.request.deadline.map(secs),
        "time_left_s": p.request.deadline.map(|d| secs(d) - secs(now)),
        "from_drone": p.from_drone,
        "clue": clue,
        "plan": a.map(|a| &a.plan),
        "cost": a.map(|a| &a.cost),
        "advocates": a.map(|a| &a.advocates),
        "decision": a.map(|a| &a.decision),
        "belief_update": a.and_then(|a| a.belief_update.as_ref()),
        "tasks": tasks,
    })
}

fn queue_state(s: &QueueState) -> (&'static str, Option<&cairn_proto::ApprovalId>) {
    match s {
        QueueState::Pending => ("pending", None),
        QueueState::Deferred => ("deferred", None),
        QueueState::AwaitingHuman(a) => ("awaiting_human", Some(a)),
    }
}

/// The deferred/pending task queue.
pub fn queue(mc: &MissionControl) -> Value {
    let q: Vec<Value> = mc
        .planner()
        .queue()
        .iter()
        .map(|t| {
            let (state, approval) = queue_state(&t.state);
            json!({
                "task": t.task,
                "strategy": t.strategy,
                "state": state,
                "approval": approval,
                "rationale": t.rationale,
            })
        })
        .collect();
    Value::Array(q)
}

/// The belief now, the per-strategy history and each change's cause.
pub fn belief(mc: &MissionControl) -> Value {
    let b = mc.belief();
    json!({
        "distribution": b.distribution(),
        "dominant": b.dominant(),
        "entropy": b.entropy(),
        "revision": b.revision(),
        "active_strategy": mc.active_strategy(),
        "history": b.history(),
    })
}

/// A timeline entry's category for the console's filters.
pub fn category(k: &EventKind) -> &'static str {
    match k {
        EventKind::MissionStarted => "mission",
        EventKind::ClueReceived { .. } | EventKind::ClueDecision { .. } => "clue",
        EventKind::Duplicate { .. } => "link",
        EventKind::ApprovalRequested { .. } | EventKind::ApprovalDecided { .. } => "approval",
        EventKind::BeliefUpdated { .. } => "belief",
        EventKind::TaskAssigned { .. }
        | EventKind::TaskFinished { .. }
        | EventKind::TaskReassigned { .. } => "task",
        EventKind::DroneOnline { .. }
        | EventKind::DroneLost { .. }
        | EventKind::DroneLanded { .. }
        | EventKind::DroneStoodDown { .. }
        | EventKind::DroneOverdue { .. } => "drone",
        EventKind::SearchEnded { .. } => "mission",
        EventKind::DroneAlert { .. } => "alert",
        EventKind::PersonFound { .. } => "found",
        EventKind::OperatorAction { .. } => "operator",
    }
}

#[derive(Serialize)]
struct Entry<'a> {
    seq: usize,
    category: &'static str,
    at_s: f64,
    /// What happened, in one sentence.
    text: String,
    #[serde(flatten)]
    event: &'a TimelineEvent,
}

/// Timeline entries with `seq >= since`, optionally of some categories, newest first.
pub fn timeline(mc: &MissionControl, since: usize, categories: &[String], limit: usize) -> Value {
    let out: Vec<Entry> = mc
        .timeline()
        .iter()
        .enumerate()
        .skip(since)
        .map(|(seq, e)| Entry {
            seq,
            category: category(&e.kind),
            at_s: secs(e.at),
            text: e.sentence(),
            event: e,
        })
        .filter(|e| categories.is_empty() || categories.iter().any(|c| c == e.category))
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .take(limit)
        .collect();
    serde_json::to_value(out).unwrap_or(Value::Null)
}

/// Everything the console's main view shows, in one read.
pub fn state(mc: &MissionControl, now: MissionTime, revision: u64) -> Value {
    let approvals: Vec<Value> = mc.pending().map(|p| approval(mc, p, now)).collect();
    let clues: Vec<Value> = mc.clues().values().map(|c| clue_summary(mc, c)).collect();
    let b = mc.belief();
    json!({
        "mission": mc.context().briefing.mission,
        "now_s": secs(now),
        "revision": revision,
        "recall": mc.recall_status(),
        "paused": mc.paused(),
        "active_strategy": mc.active_strategy(),
        "found": mc.found(),
        "counts": mc.counts(),
        "belief": {
            "distribution": b.distribution(),
            "dominant": b.dominant(),
            "entropy": b.entropy(),
            "revision": b.revision(),
        },
        "coverage": mc.planner().coverage(),
        "drones": mc.drones(),
        "tasks": mc.planner().tasks(),
        "approvals": approvals,
        "queue": queue(mc),
        "clues": clues,
        "timeline_len": mc.timeline().len(),
        "strategies": Strategy::ALL,
    })
}

/// The mission at a glance (`GET /api/health`, `cairn-gcs status`).
pub fn health(mc: &MissionControl, now: MissionTime) -> Value {
    let drones = mc.drones();
    let recall = mc.recall_status();
    let phase = match &recall {
        None => "searching",
        Some(r) if r.complete() => "complete",
        Some(_) => "recalling",
    };
    let online = drones.iter().filter(|d| d.online).count();
    let unheard = drones.iter().filter(|d| !d.heard).count();
    json!({
        "mission": mc.context().briefing.mission,
        "mission_s": secs(now),
        "phase": phase,
        "found": mc.found(),
        "drones": {
            "total": drones.len(),
            "online": online,
            "landed": recall.as_ref().map_or(0, |r| r.landed.len()),
            "not_heard_yet": unheard,
            "lost": drones.len() - online - unheard,
            "recall": recall,
        },
        "pending_approvals": mc.pending().count(),
        "dominant": mc.belief().dominant(),
    })
}
