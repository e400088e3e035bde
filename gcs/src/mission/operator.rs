//! The operator's actions beyond approvals: belief adjustments, recalls, pause, the end.

use super::*;

impl MissionControl {
    /// Whether an operator paused the swarm.
    pub fn paused(&self) -> bool {
        self.paused
    }

    /// An operator's action (console, HTTP API), recorded in the timeline with who and when.
    /// Returns what was done, in words.
    pub fn operator_action(
        &mut self,
        action: OperatorAction,
        operator: &str,
        note: Option<String>,
        now: MissionTime,
    ) -> Result<String, MissionError> {
        self.now = self.now.max(now);
        let refused = |m: String| Err(MissionError::Refused(m));
        if operator.trim().is_empty() {
            return refused("operator: must not be empty".into());
        }
        let known = |mc: &Self, d: &DroneId| mc.drones.contains_key(d);
        let summary = match &action {
            OperatorAction::Boost { strategy, gamma } => {
                if !(gamma.is_finite() && *gamma > 0.0 && *gamma <= 10.0) {
                    return refused(format!("boost gamma {gamma}: must be in (0, 10]"));
                }
                self.belief
                    .operator_adjust(*strategy, *gamma, operator, note.clone(), self.now)
                    .map_err(|e| MissionError::Refused(e.to_string()))?;
                format!("boosted {strategy} with γ = {gamma} (Eq. 2)")
            }
            OperatorAction::Reduce { strategy, gamma } => {
                if !(gamma.is_finite() && *gamma > 0.0 && *gamma < 1.0) {
                    return refused(format!("reduce gamma {gamma}: must be in (0, 1)"));
                }
                self.belief
                    .operator_adjust(*strategy, -gamma, operator, note.clone(), self.now)
                    .map_err(|e| MissionError::Refused(e.to_string()))?;
                format!("reduced {strategy} with γ = -{gamma} (Eq. 2)")
            }
            OperatorAction::ResetBelief => {
                let Some(model) = &self.model else {
                    return refused("no belief model to reset from".into());
                };
                self.belief
                    .reset(model, operator, self.now)
                    .map_err(|e| MissionError::Refused(e.to_string()))?;
                "belief reset to the Eq. 1 prior".to_string()
            }
            OperatorAction::Recall { drone } => {
                if !known(self, drone) {
                    return refused(format!("no drone {drone}"));
                }
                if !self.recalled.insert(drone.clone()) {
                    return refused(format!("{drone} is already recalled"));
                }
                self.planner
                    .handle(PlannerInput::DroneOffline(drone.clone()), self.now);
                self.next_task += 1;
                let task = TaskId::new(format!("op{}", self.next_task))
                    .unwrap_or_else(|_| TaskId::from_counter(self.next_task));
                let t = TaskAssignment {
                    task,
                    drone: drone.clone(),
                    kind: TaskKind::ReturnHome,
                    priority: 9,
                    strategy: None,
                    rationale: format!("recalled by {operator}"),
                    preempt: true,
                };
                self.send(Some(drone), Channel::Tasks, Message::TaskAssignment(t));
                format!("recalled {drone}: return home; its task goes back to the queue")
            }
            OperatorAction::Release { drone } => {
                if !self.recalled.remove(drone) {
                    return refused(format!("{drone} is not recalled"));
                }
                if self.drones.get(drone).is_some_and(|d| d.online) {
                    self.planner
                        .handle(PlannerInput::DroneOnline(drone.clone()), self.now);
                }
                format!("released {drone} to the planner")
            }
            OperatorAction::Pause => {
                if self.paused {
                    return refused("the swarm is already paused".into());
                }
                self.paused = true;
                self.command_all(MissionCommand::Pause);
                "swarm paused: every drone holds".to_string()
            }
            OperatorAction::Resume => {
                if !self.paused {
                    return refused("the swarm is not paused".into());
                }
                self.paused = false;
                self.command_all(MissionCommand::Resume);
                for t in std::mem::take(&mut self.held) {
                    let drone = t.drone.clone();
                    self.send(Some(&drone), Channel::Tasks, Message::TaskAssignment(t));
                }
                "swarm resumed".to_string()
            }
            OperatorAction::Dispatch { task, drone } => {
                if self.recalled.contains(drone) {
                    return refused(format!("{drone} is recalled"));
                }
                self.planner
                    .dispatch(task, drone, self.now)
                    .map_err(|e| MissionError::Refused(e.to_string()))?;
                format!("dispatched {task} to {drone}")
            }
        };
        let rationale = match &note {
            Some(n) if !n.trim().is_empty() => format!("{summary} ({n})"),
            _ => summary.clone(),
        };
        self.event(
            EventKind::OperatorAction {
                operator: operator.to_string(),
                action,
            },
            rationale,
        );
        self.after_change();
        Ok(summary)
    }

    pub(super) fn command_all(&mut self, c: MissionCommand) {
        let drones: Vec<DroneId> = self.ctx.briefing.drones.clone();
        for d in drones {
            self.send(Some(&d), Channel::Commands, Message::MissionCommand(c));
        }
    }

    /// Ends the search (a confirmed find does this itself): every drone is commanded home
    /// and the planner's further assignments are no longer sent. Idempotent.
    pub fn end_search(&mut self, outcome: SearchOutcome, why: &str, now: MissionTime) {
        self.now = self.now.max(now);
        if self.ended.is_some() {
            return;
        }
        self.ended = Some(self.now);
        self.held.clear();
        self.event(
            EventKind::SearchEnded { outcome },
            format!("{why}: every drone is recalled to return home and land"),
        );
        self.command_all(MissionCommand::ReturnHome);
        self.recall_sent = Some(self.now);
    }
}
