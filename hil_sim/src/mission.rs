//! Mission items as stored on the vehicle and the upload side of the MAVLink mission
//! protocol (<https://mavlink.io/en/services/mission.html>): COUNT → REQUEST_INT(seq)… →
//! ITEM_INT(seq)… → ACK, with re-requests on timeout. Download, clear and set-current are
//! stateless and handled by the autopilot directly.

#![allow(deprecated)] // MAV_FRAME_GLOBAL_INT & co. are still what clients send.

use cairn_proto::MissionTime;
use mavlink::dialects::ardupilotmega::{
    MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA, MavCmd, MavFrame, MavMissionResult,
};

/// Most items a vehicle stores (ArduPilot SITL allows ~700; PX4 ~2000 on SITL storage).
pub const MAX_ITEMS: u16 = 700;
/// Time before a missing item is requested again, and how often.
pub const REQUEST_TIMEOUT_MS: u64 = 1500;
pub const MAX_RETRIES: u8 = 5;

/// One stored item (the wire form, MISSION_ITEM_INT).
pub type MissionItem = MISSION_ITEM_INT_DATA;

/// Converts a legacy float MISSION_ITEM into the INT form.
pub fn item_from_float(m: &MISSION_ITEM_DATA) -> MissionItem {
    let global = is_global(m.frame);
    let to_int = |v: f32| {
        if global {
            (f64::from(v) * 1e7).round() as i32
        } else {
            (f64::from(v) * 1e4).round() as i32
        }
    };
    MISSION_ITEM_INT_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x: to_int(m.x),
        y: to_int(m.y),
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: int_frame(m.frame),
        current: m.current,
        autocontinue: m.autocontinue,
    }
}

/// The float MISSION_ITEM form of a stored item (for clients that ask with MISSION_REQUEST).
pub fn item_to_float(m: &MissionItem) -> MISSION_ITEM_DATA {
    let global = is_global(m.frame);
    let to_f = |v: i32| {
        if global {
            (f64::from(v) / 1e7) as f32
        } else {
            (f64::from(v) / 1e4) as f32
        }
    };
    MISSION_ITEM_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x: to_f(m.x),
        y: to_f(m.y),
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: float_frame(m.frame),
        current: m.current,
        autocontinue: m.autocontinue,
    }
}

pub fn is_global(f: MavFrame) -> bool {
    matches!(
        f,
        MavFrame::MAV_FRAME_GLOBAL
            | MavFrame::MAV_FRAME_GLOBAL_INT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    )
}

/// Whether the altitude of a global frame is relative to home (terrain treated as home).
pub fn is_relative_alt(f: MavFrame) -> bool {
    matches!(
        f,
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    )
}

fn int_frame(f: MavFrame) -> MavFrame {
    f
}

fn float_frame(f: MavFrame) -> MavFrame {
    f
}

/// Whether the vehicle can execute a command as a mission item (others are rejected at
/// upload with MAV_MISSION_UNSUPPORTED, as PX4 does).
pub fn supported_item(cmd: MavCmd) -> bool {
    matches!(
        cmd,
        MavCmd::MAV_CMD_NAV_WAYPOINT
            | MavCmd::MAV_CMD_NAV_TAKEOFF
            | MavCmd::MAV_CMD_NAV_LAND
            | MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH
            | MavCmd::MAV_CMD_NAV_LOITER_TIME
            | MavCmd::MAV_CMD_NAV_LOITER_UNLIM
            | MavCmd::MAV_CMD_DO_CHANGE_SPEED
            | MavCmd::MAV_CMD_DO_JUMP
            | MavCmd::MAV_CMD_NAV_DELAY
            | MavCmd::MAV_CMD_DO_SET_HOME
            | MavCmd::MAV_CMD_DO_SET_ROI
            | MavCmd::MAV_CMD_DO_SET_ROI_LOCATION
            | MavCmd::MAV_CMD_DO_SET_ROI_NONE
            | MavCmd::MAV_CMD_DO_DIGICAM_CONTROL
            | MavCmd::MAV_CMD_IMAGE_START_CAPTURE
            | MavCmd::MAV_CMD_IMAGE_STOP_CAPTURE
            | MavCmd::MAV_CMD_DO_SET_CAM_TRIGG_DIST
            | MavCmd::MAV_CMD_DO_MOUNT_CONTROL
            | MavCmd::MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
            | MavCmd::MAV_CMD_CONDITION_YAW
            | MavCmd::MAV_CMD_CONDITION_DELAY
            | MavCmd::MAV_CMD_DO_VTOL_TRANSITION
    )
}

/// An upload in progress.
#[derive(Debug, Clone)]
pub struct Upload {
    /// Who is uploading (system, component).
    pub partner: (u8, u8),
    pub count: u16,
    pub items: Vec<MissionItem>,
    /// When the last request went out.
    pub requested_at: MissionTime,
    pub retries: u8,
}

/// What the upload state machine wants sent next.
#[derive(Debug, Clone, PartialEq)]
pub enum UploadStep {
    /// Request item `seq`.
    Request(u16),
    /// Finished: the ACK result, and the items when accepted.
    Done(MavMissionResult),
}

impl Upload {
    pub fn new(partner: (u8, u8), count: u16, now: MissionTime) -> Self {
        Self {
            partner,
            count,
            items: Vec::with_capacity(usize::from(count)),
            requested_at: now,
            retries: 0,
        }
    }

    pub fn next_seq(&self) -> u16 {
        self.items.len() as u16
    }

    /// Accepts item `item`; out-of-sequence items re-request the expected one (as the spec
    /// says), unsupported commands or frames end the upload with an error.
    pub fn on_item(&mut self, item: MissionItem, now: MissionTime) -> UploadStep {
        let expected = self.next_seq();
        if item.seq != expected {
            self.requested_at = now;
            return UploadStep::Request(expected);
        }
        if !supported_item(item.command) {
            return UploadStep::Done(MavMissionResult::MAV_MISSION_UNSUPPORTED);
        }
        let nav = matches!(
            item.command,
            MavCmd::MAV_CMD_NAV_WAYPOINT
                | MavCmd::MAV_CMD_NAV_TAKEOFF
                | MavCmd::MAV_CMD_NAV_LAND
                | MavCmd::MAV_CMD_NAV_LOITER_TIME
                | MavCmd::MAV_CMD_NAV_LOITER_UNLIM
        );
        if nav && !is_global(item.frame) && item.frame != MavFrame::MAV_FRAME_MISSION {
            return UploadStep::Done(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
        }
        if nav
            && is_global(item.frame)
            && (item.x.unsigned_abs() > 900_000_000 || item.y.unsigned_abs() > 1_800_000_000)
        {
            return UploadStep::Done(MavMissionResult::MAV_MISSION_INVALID_PARAM5_X);
        }
        if !item.z.is_finite() && nav {
            return UploadStep::Done(MavMissionResult::MAV_MISSION_INVALID_PARAM7);
        }
        self.items.push(item);
        self.retries = 0;
        self.requested_at = now;
        if self.items.len() == usize::from(self.count) {
            UploadStep::Done(MavMissionResult::MAV_MISSION_ACCEPTED)
        } else {
            UploadStep::Request(self.next_seq())
        }
    }

    /// Re-requests on timeout; gives up after `MAX_RETRIES`.
    pub fn on_tick(&mut self, now: MissionTime) -> Option<UploadStep> {
        if now.since(self.requested_at).as_millis() < u128::from(REQUEST_TIMEOUT_MS) {
            return None;
        }
        if self.retries >= MAX_RETRIES {
            return Some(UploadStep::Done(
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
            ));
        }
        self.retries += 1;
        self.requested_at = now;
        Some(UploadStep::Request(self.next_seq()))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn wp(seq: u16) -> MissionItem {
        MISSION_ITEM_INT_DATA {
            seq,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            x: 403_428_000,
            y: -1_056_836_000,
            z: 30.0,
            ..Default::default()
        }
    }

    #[test]
    fn upload_sequence_retry_and_errors() {
        let t0 = MissionTime::ZERO;
        let mut u = Upload::new((255, 190), 2, t0);
        assert_eq!(
            u.on_item(wp(1), t0),
            UploadStep::Request(0),
            "out of order re-requests 0"
        );
        assert_eq!(u.on_item(wp(0), t0), UploadStep::Request(1));
        assert_eq!(u.on_tick(MissionTime::from_millis(100)), None);
        assert_eq!(
            u.on_tick(MissionTime::from_millis(1600)),
            Some(UploadStep::Request(1))
        );
        assert_eq!(
            u.on_item(wp(1), t0),
            UploadStep::Done(MavMissionResult::MAV_MISSION_ACCEPTED)
        );
        let mut bad = Upload::new((255, 190), 1, t0);
        let mut item = wp(0);
        item.frame = MavFrame::MAV_FRAME_BODY_FRD;
        assert_eq!(
            bad.on_item(item, t0),
            UploadStep::Done(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME)
        );
        let mut slow = Upload::new((255, 190), 1, t0);
        let mut t = 0;
        let mut last = None;
        for _ in 0..10 {
            t += 1600;
            last = slow.on_tick(MissionTime::from_millis(t));
        }
        assert_eq!(
            last,
            Some(UploadStep::Done(
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED
            ))
        );
    }

    #[test]
    fn float_and_int_forms_agree() {
        let i = wp(3);
        let back = item_from_float(&item_to_float(&i));
        assert!(
            (back.x - i.x).abs() <= 64 && (back.y - i.y).abs() <= 64,
            "{back:?}"
        );
        assert_eq!(back.seq, 3);
    }
}
