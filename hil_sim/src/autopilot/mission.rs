//! Missions: the upload/download protocol (MISSION_COUNT, _ITEM(_INT), _REQUEST(_INT),
//! _ACK, _SET_CURRENT) and execution of the loaded items.

use cairn_proto::MissionTime;
use mavlink::dialects::ardupilotmega::*;

use super::Autopilot;
use super::modes::{FlightMode, Maneuver, RtlPhase};
use crate::config::Flavour;
use crate::mission::{self, MissionItem, Upload, UploadStep};
use crate::vehicle::V3;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum ItemState {
    /// Not started yet.
    Pending,
    /// Flying to/at the item; `hold_until` set once reached and holding.
    Active {
        reached: bool,
        hold_until: Option<MissionTime>,
    },
    Finished,
}

impl Autopilot {
    pub(super) fn acceptance_radius(&self, item_radius: f32) -> f64 {
        if item_radius.is_finite() && item_radius > 0.0 {
            return f64::from(item_radius);
        }
        match self.flavour {
            Flavour::Px4 => self.params.get("NAV_ACC_RAD"),
            Flavour::ArduPilot => self.params.get("WPNAV_RADIUS") / 100.0,
        }
        .max(0.5)
    }

    /// Items as a client downloads them (ArduPilot: item 0 is home).
    pub(super) fn download_list(&self) -> Vec<MissionItem> {
        let mut v = self.mission.clone();
        if self.flavour == Flavour::ArduPilot {
            let home = MISSION_ITEM_INT_DATA {
                seq: 0,
                command: MavCmd::MAV_CMD_NAV_WAYPOINT,
                frame: MavFrame::MAV_FRAME_GLOBAL,
                x: (self.home.lat * 1e7).round() as i32,
                y: (self.home.lon * 1e7).round() as i32,
                z: self.home.alt_amsl_m as f32,
                autocontinue: 1,
                ..Default::default()
            };
            if v.is_empty() {
                v.push(home);
            } else {
                v[0] = home;
            }
        }
        for (i, it) in v.iter_mut().enumerate() {
            it.seq = i as u16;
            it.current = u8::from(i as u16 == self.mission_current);
        }
        v
    }

    pub(super) fn mission_ack(&mut self, to: (u8, u8), r: MavMissionResult) {
        self.send(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.0,
            target_component: to.1,
            mavtype: r,
        }));
    }

    pub(super) fn on_mission_count(&mut self, sender: (u8, u8), count: u16) {
        if count > mission::MAX_ITEMS {
            self.mission_ack(sender, MavMissionResult::MAV_MISSION_NO_SPACE);
            return;
        }
        if count == 0 {
            self.mission.clear();
            self.mission_ack(sender, MavMissionResult::MAV_MISSION_ACCEPTED);
            return;
        }
        self.upload = Some(Upload::new(sender, count, self.now));
        self.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: 0,
            target_system: sender.0,
            target_component: sender.1,
        }));
    }

    pub(super) fn on_mission_item(&mut self, item: MissionItem) {
        let now = self.now;
        let Some(up) = self.upload.as_mut() else {
            self.stats.ignored += 1;
            return;
        };
        let partner = up.partner;
        match up.on_item(item, now) {
            UploadStep::Request(seq) => {
                self.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq,
                    target_system: partner.0,
                    target_component: partner.1,
                }))
            }
            UploadStep::Done(r) => {
                let up = self.upload.take();
                if r == MavMissionResult::MAV_MISSION_ACCEPTED
                    && let Some(up) = up
                {
                    self.mission = up.items;
                    self.reset_jumps();
                    let first = if self.flavour == Flavour::ArduPilot {
                        1
                    } else {
                        0
                    };
                    self.mission_current = first;
                    self.item_state = ItemState::Pending;
                    if self.mode == FlightMode::Mission {
                        self.start_mission_item();
                    }
                }
                self.mission_ack(partner, r);
                if r == MavMissionResult::MAV_MISSION_ACCEPTED {
                    self.send_mission_current();
                }
            }
        }
    }

    pub(super) fn on_mission_request(&mut self, sender: (u8, u8), seq: u16, int: bool) {
        let list = self.download_list();
        let Some(mut item) = list.get(usize::from(seq)).cloned() else {
            self.mission_ack(sender, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE);
            return;
        };
        item.target_system = sender.0;
        item.target_component = sender.1;
        if int {
            self.send(MavMessage::MISSION_ITEM_INT(item));
        } else {
            self.send(MavMessage::MISSION_ITEM(mission::item_to_float(&item)));
        }
    }

    pub(super) fn reset_jumps(&mut self) {
        self.jumps_left = self
            .mission
            .iter()
            .map(|it| {
                if it.command == MavCmd::MAV_CMD_DO_JUMP {
                    if it.param2 < 0.0 {
                        -1
                    } else {
                        it.param2 as i32
                    }
                } else {
                    0
                }
            })
            .collect();
    }

    pub(super) fn set_mission_current(&mut self, seq: u16) -> bool {
        let min = if self.flavour == Flavour::ArduPilot {
            1
        } else {
            0
        };
        if usize::from(seq) >= self.mission.len() || seq < min {
            return false;
        }
        self.mission_current = seq;
        self.item_state = ItemState::Pending;
        if self.mode == FlightMode::Mission {
            self.start_mission_item();
        }
        true
    }

    pub(super) fn send_mission_current(&mut self) {
        self.send(MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq: self.mission_current,
        }));
    }

    pub(super) fn item_target(&self, it: &MissionItem) -> V3 {
        let cur = self.pos();
        let (x, y) = (it.x, it.y);
        let relative = mission::is_relative_alt(it.frame);
        let z = if it.z.is_finite() {
            f64::from(it.z)
        } else if relative {
            cur[2]
        } else {
            cur[2] + self.home.alt_amsl_m
        };
        if x == 0 && y == 0 {
            let u = if relative {
                z
            } else {
                z - self.home.alt_amsl_m
            };
            return [cur[0], cur[1], u];
        }
        self.to_local(f64::from(x) / 1e7, f64::from(y) / 1e7, z, relative)
    }

    /// Starts executing `mission_current` (skipping DO items, which take effect at once).
    pub(super) fn start_mission_item(&mut self) {
        if !self.armed {
            self.item_state = ItemState::Pending;
            self.maneuver = Maneuver::Ground;
            return;
        }
        for _ in 0..self.mission.len() + 1 {
            let Some(it) = self.mission.get(usize::from(self.mission_current)).cloned() else {
                self.mission_finished();
                return;
            };
            let cur = self.pos();
            match it.command {
                MavCmd::MAV_CMD_DO_CHANGE_SPEED => {
                    if it.param2 > 0.0 && it.param2.is_finite() {
                        self.cruise_override = Some(f64::from(it.param2));
                    }
                    // PX4 reports DO items as reached too; ArduPilot only NAV items.
                    self.advance_item(self.flavour == Flavour::Px4);
                    if self.item_state == ItemState::Finished {
                        self.mission_finished();
                        return;
                    }
                    continue;
                }
                MavCmd::MAV_CMD_DO_JUMP => {
                    // param1 = target seq, param2 = repeat count (-1 = forever).
                    let t = it.param1.max(0.0) as u16;
                    let k = usize::from(self.mission_current);
                    let left = self.jumps_left.get(k).copied().unwrap_or(0);
                    if usize::from(t) < self.mission.len() && t != self.mission_current && left != 0
                    {
                        if left > 0 {
                            self.jumps_left[k] = left - 1;
                        }
                        self.mission_current = t;
                        self.send_mission_current();
                    } else {
                        self.advance_item(false);
                        if self.item_state == ItemState::Finished {
                            self.mission_finished();
                            return;
                        }
                    }
                    continue;
                }
                MavCmd::MAV_CMD_NAV_TAKEOFF => {
                    let t = self.item_target(&it);
                    self.maneuver = Maneuver::Takeoff([cur[0], cur[1], t[2].max(1.0)]);
                }
                MavCmd::MAV_CMD_NAV_WAYPOINT
                | MavCmd::MAV_CMD_NAV_LOITER_TIME
                | MavCmd::MAV_CMD_NAV_LOITER_UNLIM => {
                    let t = self.item_target(&it);
                    if !self.flying() {
                        // Taking off into a waypoint mission: climb first (PX4 mission takeoff).
                        let alt = t[2].max(self.params.get("MIS_TAKEOFF_ALT")).max(2.0);
                        self.maneuver = Maneuver::Takeoff([cur[0], cur[1], alt]);
                    } else {
                        self.maneuver = Maneuver::Goto {
                            target: t,
                            speed: self.cruise(),
                            yaw: None,
                        };
                    }
                }
                MavCmd::MAV_CMD_NAV_LAND => {
                    let t = self.item_target(&it);
                    if t[0].hypot(t[1] - 0.0) >= 0.0 && (t[0] - cur[0]).hypot(t[1] - cur[1]) > 1.0 {
                        self.maneuver = Maneuver::Goto {
                            target: [t[0], t[1], cur[2]],
                            speed: self.cruise(),
                            yaw: None,
                        };
                    } else {
                        self.maneuver = Maneuver::Land([t[0], t[1]]);
                    }
                }
                MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                    self.maneuver = Maneuver::Rtl(RtlPhase::Climb)
                }
                _ => {
                    self.advance_item(false);
                    if self.item_state == ItemState::Finished {
                        self.mission_finished();
                        return;
                    }
                    continue;
                }
            }
            self.item_state = ItemState::Active {
                reached: false,
                hold_until: None,
            };
            return;
        }
    }

    pub(super) fn mission_finished(&mut self) {
        self.item_state = ItemState::Finished;
        let p = self.pos();
        if self.flying() {
            self.maneuver = Maneuver::Hold(p);
            if self.flavour == Flavour::Px4 {
                self.mode = FlightMode::Hold;
            }
        }
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Mission finished");
    }

    pub(super) fn advance_item(&mut self, reached: bool) {
        if reached {
            self.send(MavMessage::MISSION_ITEM_REACHED(
                MISSION_ITEM_REACHED_DATA {
                    seq: self.mission_current,
                },
            ));
        }
        if usize::from(self.mission_current) + 1 < self.mission.len() {
            self.mission_current += 1;
            self.item_state = ItemState::Pending;
            self.send_mission_current();
        } else {
            // MISSION_CURRENT stays on the last item once finished (PX4 and ArduPilot do;
            // MAVSDK's progress relies on it).
            self.item_state = ItemState::Finished;
        }
    }

    pub(super) fn mission_step(&mut self) {
        if self.item_state == ItemState::Finished {
            return;
        }
        let Some(it) = self.mission.get(usize::from(self.mission_current)).cloned() else {
            if self.item_state != ItemState::Finished {
                self.mission_finished();
            }
            return;
        };
        if self.item_state == ItemState::Pending {
            self.start_mission_item();
            return;
        }
        let ItemState::Active {
            reached,
            hold_until,
        } = self.item_state
        else {
            return;
        };
        let cur = self.pos();
        let done = match (it.command, self.maneuver) {
            (MavCmd::MAV_CMD_NAV_TAKEOFF, Maneuver::Takeoff(t)) => (cur[2] - t[2]).abs() < 0.5,
            // A waypoint mission on the ground: climb finished, now fly to the item.
            (_, Maneuver::Takeoff(t)) => {
                if (cur[2] - t[2]).abs() < 0.5 {
                    self.start_mission_item();
                }
                false
            }
            (MavCmd::MAV_CMD_NAV_LAND, Maneuver::Goto { target, .. }) => {
                if (cur[0] - target[0]).hypot(cur[1] - target[1]) < self.acceptance_radius(0.0) {
                    self.maneuver = Maneuver::Land([target[0], target[1]]);
                }
                false
            }
            (MavCmd::MAV_CMD_NAV_LAND, _) | (MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, _) => {
                !self.armed
            }
            (_, Maneuver::Goto { target, .. }) => {
                let radius = if it.command == MavCmd::MAV_CMD_NAV_WAYPOINT {
                    self.acceptance_radius(it.param2)
                } else {
                    self.acceptance_radius(0.0)
                };
                let at = (cur[0] - target[0]).hypot(cur[1] - target[1]) <= radius
                    && (cur[2] - target[2]).abs() <= 1.0;
                if at && !reached {
                    let hold_s = match it.command {
                        MavCmd::MAV_CMD_NAV_WAYPOINT | MavCmd::MAV_CMD_NAV_LOITER_TIME => {
                            f64::from(it.param1).max(0.0)
                        }
                        _ => f64::INFINITY,
                    };
                    if it.command == MavCmd::MAV_CMD_NAV_LOITER_UNLIM {
                        self.send(MavMessage::MISSION_ITEM_REACHED(
                            MISSION_ITEM_REACHED_DATA {
                                seq: self.mission_current,
                            },
                        ));
                        self.item_state = ItemState::Active {
                            reached: true,
                            hold_until: None,
                        };
                        return;
                    }
                    // `param1` is whatever the link sent (f32::MAX s panicked
                    // `Duration::from_secs_f64`): saturating, a hold that never ends.
                    let until = self.now
                        + cairn_proto::time::secs(if hold_s.is_finite() { hold_s } else { 0.0 });
                    self.item_state = ItemState::Active {
                        reached: true,
                        hold_until: Some(until),
                    };
                    false
                } else {
                    reached && hold_until.is_some_and(|t| self.now >= t)
                }
            }
            _ => false,
        };
        if done {
            self.advance_item(true);
            if self.item_state == ItemState::Finished {
                self.mission_finished();
            } else if self.armed {
                self.start_mission_item();
            }
        }
    }

    pub(super) fn poll_upload(&mut self) {
        let now = self.now;
        if let Some(up) = self.upload.as_mut() {
            let partner = up.partner;
            match up.on_tick(now) {
                None => {}
                Some(UploadStep::Request(seq)) => {
                    self.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                        seq,
                        target_system: partner.0,
                        target_component: partner.1,
                    }))
                }
                Some(UploadStep::Done(r)) => {
                    self.upload = None;
                    self.mission_ack(partner, r);
                }
            }
        }
    }
}
