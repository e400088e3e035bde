//! SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT: offboard (PX4) and guided (ArduPilot)
//! position and velocity setpoints, checked against the geofence.

use mavlink::dialects::ardupilotmega::*;

use super::Autopilot;
use super::modes::{FlightMode, Maneuver};
use crate::config::Flavour;
use crate::mission;
use crate::vehicle::{V3, wrap_2pi};

impl Autopilot {
    pub(super) fn on_setpoint_common(&mut self) -> bool {
        self.setpoint_times.push_back(self.now);
        while self.setpoint_times.len() > 20 {
            self.setpoint_times.pop_front();
        }
        self.last_setpoint = Some(self.now);
        match self.flavour {
            Flavour::Px4 => self.mode == FlightMode::Offboard,
            Flavour::ArduPilot => self.mode == FlightMode::Guided && self.armed && self.flying(),
        }
    }

    pub(super) fn apply_setpoint(
        &mut self,
        pos: Option<V3>,
        vel: Option<V3>,
        yaw: Option<f64>,
        yaw_rate: Option<f64>,
    ) {
        if let Some(p) = pos {
            if !self.fence_allows(p) {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Setpoint outside geofence rejected",
                );
                return;
            }
            self.maneuver = Maneuver::Goto {
                target: p,
                speed: self.model.limits.max_horizontal_mps,
                yaw,
            };
        } else if let Some(v) = vel {
            self.maneuver = Maneuver::Velocity {
                vel: v,
                yaw_rate: yaw_rate.unwrap_or(0.0),
            };
        }
    }

    pub(super) fn on_local_setpoint(&mut self, s: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        let active = self.on_setpoint_common();
        if !active {
            return;
        }
        let m = s.type_mask;
        let pos_ok = !m.intersects(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE,
        );
        let vel_ok = !m.intersects(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
        );
        let yaw = (!m.contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE)
            && s.yaw.is_finite())
        .then_some(f64::from(s.yaw));
        let yaw_rate = (!m
            .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
            && s.yaw_rate.is_finite())
        .then_some(f64::from(s.yaw_rate));
        let cur = self.pos();
        let finite = [s.x, s.y, s.z, s.vx, s.vy, s.vz]
            .iter()
            .all(|v| v.is_finite());
        if !finite && (pos_ok || vel_ok) {
            return;
        }
        let (x, y, z) = (f64::from(s.x), f64::from(s.y), f64::from(s.z));
        let pos = pos_ok.then(|| match s.coordinate_frame {
            MavFrame::MAV_FRAME_LOCAL_OFFSET_NED => [cur[0] + y, cur[1] + x, cur[2] - z],
            MavFrame::MAV_FRAME_BODY_NED
            | MavFrame::MAV_FRAME_BODY_OFFSET_NED
            | MavFrame::MAV_FRAME_BODY_FRD => {
                let (sy, cy) = self.model.yaw.sin_cos();
                [
                    cur[0] + x * sy + y * cy,
                    cur[1] + x * cy - y * sy,
                    cur[2] - z,
                ]
            }
            _ => [y, x, -z],
        });
        let vel = vel_ok.then(|| [f64::from(s.vy), f64::from(s.vx), -f64::from(s.vz)]);
        self.apply_setpoint(pos, vel, yaw.map(wrap_2pi), yaw_rate);
    }

    pub(super) fn on_global_setpoint(&mut self, s: &SET_POSITION_TARGET_GLOBAL_INT_DATA) {
        let active = self.on_setpoint_common();
        if !active {
            return;
        }
        let m = s.type_mask;
        let pos_ok = !m.intersects(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE,
        );
        let vel_ok = !m.intersects(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
        );
        let yaw = (!m.contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE)
            && s.yaw.is_finite())
        .then_some(f64::from(s.yaw));
        let (lat, lon) = (f64::from(s.lat_int) / 1e7, f64::from(s.lon_int) / 1e7);
        if pos_ok
            && (!(-90.0..=90.0).contains(&lat)
                || !(-180.0..=180.0).contains(&lon)
                || !s.alt.is_finite())
        {
            return;
        }
        let relative = mission::is_relative_alt(s.coordinate_frame);
        let pos = pos_ok.then(|| self.to_local(lat, lon, f64::from(s.alt), relative));
        let vel = (vel_ok && [s.vx, s.vy, s.vz].iter().all(|v| v.is_finite()))
            .then(|| [f64::from(s.vy), f64::from(s.vx), -f64::from(s.vz)]);
        self.apply_setpoint(pos, vel, yaw.map(wrap_2pi), None);
    }
}
