//! Inbound dispatch: every received message goes through [`Autopilot::handle`], which
//! filters by target and routes it to the module that acts on it; the parameter protocol
//! and TIMESYNC are answered here.

use cairn_proto::MissionTime;
use mavlink::dialects::ardupilotmega::*;
use mavlink::{MavHeader, Message};

use super::mission::ItemState;
use super::modes::FlightMode;
use super::{AUTOPILOT_COMPONENT, Autopilot};
use crate::config::Flavour;
use crate::mission;
use crate::signing::VehicleSigning;

impl Autopilot {
    /// Processes one received message from `header.system_id`.
    pub fn handle(&mut self, header: MavHeader, msg: &MavMessage, now: MissionTime) {
        if now > self.now {
            // Messages never move physics; they only carry time for timeouts.
            self.now = now;
        }
        if let Some(t) = msg.target_system_id()
            && t != 0
            && t != self.sysid
        {
            self.stats.not_for_us += 1;
            return;
        }
        if let Some(c) = msg.target_component_id()
            && c != 0
            && c != AUTOPILOT_COMPONENT
            && !matches!(msg, MavMessage::HEARTBEAT(_))
        {
            self.stats.not_for_us += 1;
            return;
        }
        let sender = (header.system_id.min(255) as u8, header.component_id);
        self.stats.handled += 1;
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                if hb.mavtype == MavType::MAV_TYPE_GCS {
                    if self.gcs_lost {
                        self.gcs_lost = false;
                        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Data link regained");
                    }
                    self.gcs_last = Some(self.now);
                }
            }
            MavMessage::COMMAND_LONG(c) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                let r = self.command(c.command, p, None);
                if let Some(r) = r {
                    self.ack(c.command, r);
                }
            }
            MavMessage::COMMAND_INT(c) => {
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                let r = self.command(c.command, p, Some((c.frame, c.x, c.y, c.z)));
                if let Some(r) = r {
                    self.ack(c.command, r);
                }
            }
            MavMessage::SET_MODE(m) => {
                let (main, sub) = match self.flavour {
                    Flavour::Px4 => ((m.custom_mode >> 16) & 0xff, (m.custom_mode >> 24) & 0xff),
                    Flavour::ArduPilot => (m.custom_mode, 0),
                };
                if let Some(mode) = self.decode_mode(main, sub) {
                    let _ = self.set_mode(mode);
                }
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => self.on_local_setpoint(s),
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(s) => self.on_global_setpoint(s),
            MavMessage::PARAM_REQUEST_LIST(_) => {
                for i in 0..self.params.len() {
                    self.send_param(i);
                }
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                let idx = if r.param_index >= 0 {
                    Some(r.param_index as usize).filter(|i| *i < self.params.len())
                } else {
                    r.param_id
                        .to_str()
                        .ok()
                        .and_then(|n| self.params.index_of(n))
                };
                if let Some(i) = idx {
                    self.send_param(i);
                }
            }
            MavMessage::PARAM_SET(s) => {
                if let Some(i) = s
                    .param_id
                    .to_str()
                    .ok()
                    .and_then(|n| self.params.set_from_wire(n, s.param_value))
                {
                    self.send_param(i);
                }
            }
            MavMessage::MISSION_COUNT(c) => self.on_mission_count(sender, c.count),
            MavMessage::MISSION_ITEM_INT(i) => self.on_mission_item(i.clone()),
            MavMessage::MISSION_ITEM(i) => self.on_mission_item(mission::item_from_float(i)),
            MavMessage::MISSION_REQUEST_LIST(_) => {
                let count = self.download_list().len() as u16;
                self.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count,
                    target_system: sender.0,
                    target_component: sender.1,
                }));
            }
            MavMessage::MISSION_REQUEST_INT(r) => self.on_mission_request(sender, r.seq, true),
            MavMessage::MISSION_REQUEST(r) => self.on_mission_request(sender, r.seq, false),
            MavMessage::MISSION_CLEAR_ALL(_) => {
                self.mission.clear();
                self.mission_current = if self.flavour == Flavour::ArduPilot {
                    1
                } else {
                    0
                };
                self.item_state = ItemState::Pending;
                if self.mode == FlightMode::Mission {
                    self.enter_mode(FlightMode::Hold);
                }
                self.mission_ack(sender, MavMissionResult::MAV_MISSION_ACCEPTED);
                self.send_mission_current();
            }
            MavMessage::MISSION_SET_CURRENT(s) => {
                if self.set_mission_current(s.seq) {
                    self.send_mission_current();
                }
            }
            MavMessage::MISSION_ACK(_) => {}
            MavMessage::TIMESYNC(t) => {
                if t.tc1 == 0 {
                    let now_ns =
                        i64::try_from(self.now.since(self.boot).as_nanos()).unwrap_or(i64::MAX);
                    self.send(MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: now_ns,
                        ts1: t.ts1,
                    }));
                }
            }
            MavMessage::REQUEST_DATA_STREAM(r) if self.flavour == Flavour::ArduPilot => {
                self.on_request_data_stream(r.req_stream_id, r.req_message_rate, r.start_stop);
            }
            // Both firmwares: a new key and start timestamp; all zeros turns signing off.
            // With signing on this frame has passed the checks (signed with the current key).
            MavMessage::SETUP_SIGNING(k) => {
                if k.secret_key.iter().all(|b| *b == 0) {
                    self.signing = None;
                    self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Signing disabled");
                } else {
                    self.signing = Some(VehicleSigning::new(k.secret_key, 0, k.initial_timestamp));
                    self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Signing key set");
                }
            }
            _ => {
                self.stats.handled -= 1;
                self.stats.ignored += 1;
            }
        }
    }

    /// Same as [`Autopilot::handle`].
    pub fn handle_mavlink(&mut self, header: MavHeader, msg: &MavMessage, now: MissionTime) {
        self.handle(header, msg, now);
    }

    pub(super) fn send_param(&mut self, i: usize) {
        let Some(p) = self.params.by_index(i).cloned() else {
            return;
        };
        let param_type = match p.kind {
            crate::params::ParamKind::Int8 => MavParamType::MAV_PARAM_TYPE_INT8,
            crate::params::ParamKind::Int16 => MavParamType::MAV_PARAM_TYPE_INT16,
            crate::params::ParamKind::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
            crate::params::ParamKind::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
        };
        let v = self.params.encode_value(&p);
        self.send(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: v,
            param_count: self.params.len() as u16,
            param_index: i as u16,
            param_id: p.name.as_str().into(),
            param_type,
        }));
    }
}
