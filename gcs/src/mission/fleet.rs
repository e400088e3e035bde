//! The drones as the core knows them: online, tracks, landings, losses, the recall.

use super::*;

impl MissionControl {
    /// Every briefed drone, by id.
    pub fn drones(&self) -> Vec<DroneView> {
        let mut out: Vec<DroneView> = self
            .drones
            .iter()
            .map(|(id, d)| DroneView {
                drone: id.clone(),
                online: d.online,
                heard: d.ever_heard,
                recalled: self.recalled.contains(id),
                battery_pct: d.battery_pct,
                last_heard: d.last_heard,
                telemetry: self.telemetry.get(id).cloned(),
                track: self
                    .tracks
                    .get(id)
                    .map(|t| t.iter().copied().collect())
                    .unwrap_or_default(),
                task: self.planner.current_task(id).cloned(),
            })
            .collect();
        out.sort_by(|a, b| a.drone.cmp(&b.drone));
        out
    }

    pub(super) fn record_track(&mut self, drone: &DroneId, t: &Telemetry) {
        let p = t.position.latlon();
        let track = self.tracks.entry(drone.clone()).or_default();
        if track
            .back()
            .is_none_or(|last| last.distance_m(&p) >= TRACK_SPACING_M)
        {
            track.push_back(p);
            if track.len() > TRACK_POINTS {
                track.pop_front();
            }
        }
    }

    /// After [`MissionControl::end_search`]: who has landed, who is lost, who is still out.
    pub fn recall_status(&self) -> Option<RecallStatus> {
        let since = self.ended?;
        let mut st = RecallStatus {
            since,
            ..RecallStatus::default()
        };
        for d in &self.ctx.briefing.drones {
            if self.landed.contains(d) {
                st.landed.push(d.clone());
            } else if self.drones.get(d).is_some_and(|i| !i.online) {
                st.lost.push(d.clone());
            } else {
                st.pending.push(d.clone());
                if self.overdue.contains(d) {
                    st.overdue.push(d.clone());
                }
            }
        }
        Some(st)
    }

    pub(super) fn mark_online(&mut self, drone: &DroneId) {
        let Some(d) = self.drones.get_mut(drone) else {
            return;
        };
        d.last_heard = self.now;
        if !d.online {
            d.online = true;
            let first = !d.ever_heard;
            d.ever_heard = true;
            self.event(
                EventKind::DroneOnline {
                    drone: drone.clone(),
                },
                if first {
                    "first heard".into()
                } else {
                    "heard again".into()
                },
            );
            if self.ended.is_some() {
                // Back after the recall went out: it may have missed the command (cut off
                // when it was sent), so it is sent again.
                if !self.landed.contains(drone) {
                    self.send(
                        Some(drone),
                        Channel::Commands,
                        Message::MissionCommand(MissionCommand::ReturnHome),
                    );
                }
            } else if !self.recalled.contains(drone) {
                self.planner
                    .handle(PlannerInput::DroneOnline(drone.clone()), self.now);
            }
        }
    }

    /// After the search ended, a drone whose agent says it is on the ground has landed.
    pub(super) fn note_landing(&mut self, drone: &DroneId, t: &Telemetry) {
        // `idle` and disarmed: it never took off, or the recall caught it before take-off.
        let on_ground = t.mission_state == "landed" || (t.mission_state == "idle" && !t.armed);
        if self.ended.is_none()
            || !on_ground
            || !self.drones.contains_key(drone)
            || !self.landed.insert(drone.clone())
        {
            return;
        }
        let from_home_m = self
            .ctx
            .briefing
            .home
            .latlon()
            .distance_m(&t.position.latlon());
        self.event(
            EventKind::DroneLanded {
                drone: drone.clone(),
                from_home_m,
            },
            format!(
                "on the ground {from_home_m:.0} m from home, {:.0} % battery",
                t.battery_pct
            ),
        );
    }

    pub(super) fn mark_lost(&mut self, drone: &DroneId, reason: &str) {
        let Some(d) = self.drones.get_mut(drone) else {
            return;
        };
        if !d.online {
            return;
        }
        d.online = false;
        if self.landed.contains(drone) {
            // Landed after the recall: its agent stopping is the end of its flight.
            self.event(
                EventKind::DroneStoodDown {
                    drone: drone.clone(),
                },
                format!("{reason}, after landing"),
            );
            return;
        }
        self.event(
            EventKind::DroneLost {
                drone: drone.clone(),
            },
            reason.into(),
        );
        self.planner
            .handle(PlannerInput::DroneOffline(drone.clone()), self.now);
    }

    /// Every 30 s after the recall, `return_home` again to each drone still out and heard:
    /// a command is published once (QoS 1, no session kept), so a drone whose link was down
    /// for a moment when it went out (a flapping radio, too short to be marked lost) never
    /// got it. Obeying it again changes nothing for a drone already on its way.
    pub(super) fn resend_recall(&mut self) {
        let Some(sent) = self.recall_sent else { return };
        if !elapsed(sent, self.now, RECALL_RESEND_S, false) {
            return;
        }
        self.recall_sent = Some(self.now);
        let out: Vec<DroneId> = self.recall_status().map(|r| r.pending).unwrap_or_default();
        for d in out {
            self.send(
                Some(&d),
                Channel::Commands,
                Message::MissionCommand(MissionCommand::ReturnHome),
            );
        }
    }

    /// Drones still out `recall_timeout_s` after the recall: reported once each.
    pub(super) fn report_overdue(&mut self) {
        let Some(since) = self.ended else { return };
        if !elapsed(since, self.now, self.cfg.recall_timeout_s, false) {
            return;
        }
        let late: Vec<DroneId> = self
            .recall_status()
            .map(|r| r.pending)
            .unwrap_or_default()
            .into_iter()
            .filter(|d| !self.overdue.contains(d))
            .collect();
        for d in late {
            tracing::warn!(drone = %d, "recalled drone has not landed in time");
            self.overdue.insert(d.clone());
            self.event(
                EventKind::DroneOverdue { drone: d },
                format!(
                    "not landed {:.0} s after the recall (mission.recall_timeout_s)",
                    self.cfg.recall_timeout_s
                ),
            );
        }
    }

    /// Whether a drone still out after the recall has not been reported overdue yet (what
    /// [`MissionTimer::RecallOverdue`] waits for).
    pub(super) fn unreported_overdue(&self) -> bool {
        self.recall_status()
            .is_some_and(|r| r.pending.iter().any(|d| !self.overdue.contains(d)))
    }

    /// Sends every drone its current task again (after a GCS restart: the assignment may
    /// not have gone out before the crash). Returns how many were sent.
    pub(super) fn reconfirm_tasks(&mut self, now: MissionTime) -> usize {
        self.now = self.now.max(now);
        // The GCS was down, not the drones: their silence while it was must not count.
        for d in self.drones.values_mut().filter(|d| d.online) {
            d.last_heard = self.now;
        }
        if self.ended.is_some() {
            self.command_all(MissionCommand::ReturnHome);
            return 0;
        }
        let current: Vec<TaskAssignment> = self
            .last_assignment
            .values()
            .filter(|t| self.planner.current_task(&t.drone) == Some(&t.task))
            .cloned()
            .collect();
        for t in &current {
            self.send(
                Some(&t.drone),
                Channel::Tasks,
                Message::TaskAssignment(t.clone()),
            );
        }
        current.len()
    }
}
