//! Flight modes and guidance: mode numbers per flavour, switching (with the firmwares'
//! refusals), per-mode logic before physics, landing detection after it, and the
//! [`Guidance`](crate::vehicle::Guidance) each manoeuvre gives the airframe.

use mavlink::dialects::ardupilotmega::*;
use serde::Serialize;

use super::Autopilot;
use super::mission::ItemState;
use crate::config::Flavour;
use crate::vehicle::{Guidance, V3};

/// Flight modes common to both flavours; [`Autopilot::custom_mode`] maps them to numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum FlightMode {
    /// PX4 MANUAL / ArduPilot STABILIZE (without RC: holds position).
    Manual,
    /// PX4 ALTCTL / ArduPilot ALT_HOLD.
    AltHold,
    /// PX4 POSCTL / ArduPilot POSHOLD.
    Position,
    /// PX4 AUTO.LOITER ("Hold") / ArduPilot LOITER.
    Hold,
    /// PX4 AUTO.TAKEOFF.
    Takeoff,
    /// PX4 AUTO.MISSION / ArduPilot AUTO.
    Mission,
    /// PX4 AUTO.RTL / ArduPilot RTL.
    Rtl,
    /// PX4 AUTO.LAND / ArduPilot LAND.
    Land,
    /// PX4 OFFBOARD.
    Offboard,
    /// ArduPilot GUIDED.
    Guided,
    /// ArduPilot BRAKE.
    Brake,
}

impl FlightMode {
    /// The name the firmware's GCS would show.
    pub fn name(self, flavour: Flavour) -> &'static str {
        match (flavour, self) {
            (Flavour::Px4, FlightMode::Manual) => "MANUAL",
            (Flavour::Px4, FlightMode::AltHold) => "ALTCTL",
            (Flavour::Px4, FlightMode::Position) => "POSCTL",
            (Flavour::Px4, FlightMode::Hold)
            | (Flavour::Px4, FlightMode::Brake)
            | (Flavour::Px4, FlightMode::Guided) => "HOLD",
            (Flavour::Px4, FlightMode::Takeoff) => "TAKEOFF",
            (Flavour::Px4, FlightMode::Mission) => "MISSION",
            (Flavour::Px4, FlightMode::Rtl) => "RTL",
            (Flavour::Px4, FlightMode::Land) => "LAND",
            (Flavour::Px4, FlightMode::Offboard) => "OFFBOARD",
            (Flavour::ArduPilot, FlightMode::Manual) => "STABILIZE",
            (Flavour::ArduPilot, FlightMode::AltHold) => "ALT_HOLD",
            (Flavour::ArduPilot, FlightMode::Position) => "POSHOLD",
            (Flavour::ArduPilot, FlightMode::Hold) => "LOITER",
            (Flavour::ArduPilot, FlightMode::Mission) => "AUTO",
            (Flavour::ArduPilot, FlightMode::Rtl) => "RTL",
            (Flavour::ArduPilot, FlightMode::Land) => "LAND",
            (Flavour::ArduPilot, FlightMode::Brake) => "BRAKE",
            (Flavour::ArduPilot, FlightMode::Takeoff)
            | (Flavour::ArduPilot, FlightMode::Offboard)
            | (Flavour::ArduPilot, FlightMode::Guided) => "GUIDED",
        }
    }
}

/// PX4 main modes (px4_custom_mode.h).
mod px4 {
    pub const MAIN_MANUAL: u32 = 1;
    pub const MAIN_ALTCTL: u32 = 2;
    pub const MAIN_POSCTL: u32 = 3;
    pub const MAIN_AUTO: u32 = 4;
    pub const MAIN_OFFBOARD: u32 = 6;
    pub const MAIN_STABILIZED: u32 = 7;
    pub const SUB_TAKEOFF: u32 = 2;
    pub const SUB_LOITER: u32 = 3;
    pub const SUB_MISSION: u32 = 4;
    pub const SUB_RTL: u32 = 5;
    pub const SUB_LAND: u32 = 6;
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum RtlPhase {
    Climb,
    Return,
    Land,
}

/// What the vehicle is doing right now, from which guidance follows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Maneuver {
    /// On the ground (motors idle when armed).
    Ground,
    Hold(V3),
    Goto {
        target: V3,
        speed: f64,
        yaw: Option<f64>,
    },
    /// Climb vertically to `target[2]` over `target[0..2]`.
    Takeoff(V3),
    Land([f64; 2]),
    Rtl(RtlPhase),
    Velocity {
        vel: V3,
        yaw_rate: f64,
    },
}

fn px4_custom(main: u32, sub: u32) -> u32 {
    (main << 16) | (sub << 24)
}

impl Autopilot {
    /// The HEARTBEAT custom_mode for the current mode.
    pub fn custom_mode(&self) -> u32 {
        use px4::*;
        match self.flavour {
            Flavour::Px4 => match self.mode {
                FlightMode::Manual => px4_custom(MAIN_MANUAL, 0),
                FlightMode::AltHold => px4_custom(MAIN_ALTCTL, 0),
                FlightMode::Position => px4_custom(MAIN_POSCTL, 0),
                FlightMode::Hold | FlightMode::Brake | FlightMode::Guided => {
                    px4_custom(MAIN_AUTO, SUB_LOITER)
                }
                FlightMode::Takeoff => px4_custom(MAIN_AUTO, SUB_TAKEOFF),
                FlightMode::Mission => px4_custom(MAIN_AUTO, SUB_MISSION),
                FlightMode::Rtl => px4_custom(MAIN_AUTO, SUB_RTL),
                FlightMode::Land => px4_custom(MAIN_AUTO, SUB_LAND),
                FlightMode::Offboard => px4_custom(MAIN_OFFBOARD, 0),
            },
            Flavour::ArduPilot => match self.mode {
                FlightMode::Manual => 0,
                FlightMode::AltHold => 2,
                FlightMode::Mission => 3,
                FlightMode::Guided | FlightMode::Takeoff | FlightMode::Offboard => 4,
                FlightMode::Hold => 5,
                FlightMode::Rtl => 6,
                FlightMode::Land => 9,
                FlightMode::Position => 16,
                FlightMode::Brake => 17,
            },
        }
    }

    pub(super) fn base_mode(&self) -> MavModeFlag {
        let mut f = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if self.armed {
            f |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        match self.mode {
            FlightMode::Manual | FlightMode::AltHold => {
                f |= MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            }
            FlightMode::Position => {
                f |= MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
            }
            _ => {
                f |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED
            }
        }
        f
    }

    /// Mode requested by number (DO_SET_MODE / SET_MODE), per flavour.
    pub(super) fn decode_mode(&self, custom_main: u32, custom_sub: u32) -> Option<FlightMode> {
        use px4::*;
        match self.flavour {
            Flavour::Px4 => match (custom_main, custom_sub) {
                (MAIN_MANUAL, _) | (MAIN_STABILIZED, _) => Some(FlightMode::Manual),
                (MAIN_ALTCTL, _) => Some(FlightMode::AltHold),
                (MAIN_POSCTL, _) => Some(FlightMode::Position),
                (MAIN_OFFBOARD, _) => Some(FlightMode::Offboard),
                (MAIN_AUTO, SUB_TAKEOFF) => Some(FlightMode::Takeoff),
                (MAIN_AUTO, SUB_LOITER) => Some(FlightMode::Hold),
                (MAIN_AUTO, SUB_MISSION) => Some(FlightMode::Mission),
                (MAIN_AUTO, SUB_RTL) => Some(FlightMode::Rtl),
                (MAIN_AUTO, SUB_LAND) => Some(FlightMode::Land),
                _ => None,
            },
            Flavour::ArduPilot => match custom_main {
                0 => Some(FlightMode::Manual),
                2 => Some(FlightMode::AltHold),
                3 => Some(FlightMode::Mission),
                4 => Some(FlightMode::Guided),
                5 => Some(FlightMode::Hold),
                6 => Some(FlightMode::Rtl),
                9 => Some(FlightMode::Land),
                16 => Some(FlightMode::Position),
                17 => Some(FlightMode::Brake),
                _ => None,
            },
        }
    }

    pub(super) fn offboard_ready(&self) -> bool {
        // PX4 needs a setpoint stream above 2 Hz before it accepts OFFBOARD.
        let recent = self
            .setpoint_times
            .iter()
            .filter(|t| self.now.since(**t).as_millis() <= 1000)
            .count();
        let fresh = self
            .last_setpoint
            .is_some_and(|t| self.now.since(t).as_millis() <= 500);
        recent >= 2 && fresh
    }

    /// Switches mode; the error is the ACK result the firmware would give.
    pub fn set_mode(&mut self, mode: FlightMode) -> Result<(), MavResult> {
        let reject = match self.flavour {
            Flavour::Px4 => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            Flavour::ArduPilot => MavResult::MAV_RESULT_FAILED,
        };
        let needs_position = !matches!(
            mode,
            FlightMode::Manual | FlightMode::AltHold | FlightMode::Land
        );
        if needs_position && !self.has_fix() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Mode change denied: no position estimate",
            );
            return Err(reject);
        }
        match mode {
            FlightMode::Offboard if self.flavour == Flavour::Px4 && !self.offboard_ready() => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Switching to Offboard is currently not available",
                );
                return Err(reject);
            }
            FlightMode::Mission if self.mission.is_empty() => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Mission mode unavailable: no mission",
                );
                return Err(reject);
            }
            FlightMode::Takeoff | FlightMode::Offboard if self.flavour == Flavour::ArduPilot => {
                return Err(reject);
            }
            FlightMode::Guided | FlightMode::Brake if self.flavour == Flavour::Px4 => {
                return Err(reject);
            }
            _ => {}
        }
        self.enter_mode(mode);
        Ok(())
    }

    pub(super) fn enter_mode(&mut self, mode: FlightMode) {
        let was = self.mode;
        self.mode = mode;
        let p = self.pos();
        self.maneuver = match mode {
            _ if !self.flying() && !matches!(mode, FlightMode::Takeoff) => Maneuver::Ground,
            FlightMode::Takeoff => {
                let alt = self.params.get("MIS_TAKEOFF_ALT").max(1.0);
                if self.flying() && p[2] >= alt {
                    Maneuver::Hold(p)
                } else {
                    Maneuver::Takeoff([p[0], p[1], alt])
                }
            }
            FlightMode::Land => Maneuver::Land([p[0], p[1]]),
            FlightMode::Rtl => Maneuver::Rtl(RtlPhase::Climb),
            FlightMode::Brake => Maneuver::Velocity {
                vel: [0.0; 3],
                yaw_rate: 0.0,
            },
            FlightMode::Offboard | FlightMode::Guided
                if matches!(
                    self.maneuver,
                    Maneuver::Goto { .. } | Maneuver::Velocity { .. }
                ) && was == mode =>
            {
                self.maneuver
            }
            _ => Maneuver::Hold(p),
        };
        if mode == FlightMode::Mission {
            if self.item_state == ItemState::Finished {
                self.mission_current = if self.flavour == Flavour::ArduPilot {
                    1
                } else {
                    0
                };
                self.item_state = ItemState::Pending;
                self.reset_jumps();
            }
            self.start_mission_item();
        }
        if was != mode {
            tracing::info!(
                sysid = self.sysid,
                from = was.name(self.flavour),
                to = mode.name(self.flavour),
                "mode change"
            );
        }
    }

    pub(super) fn cruise(&self) -> f64 {
        let base = match self.flavour {
            Flavour::Px4 => self.params.get("MPC_XY_CRUISE"),
            Flavour::ArduPilot => self.params.get("WPNAV_SPEED") / 100.0,
        };
        self.cruise_override
            .unwrap_or(base)
            .clamp(0.5, self.model.limits.max_horizontal_mps)
    }

    pub(super) fn up_speed(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.params.get("MPC_Z_VEL_MAX_UP"),
            Flavour::ArduPilot => self.params.get("WPNAV_SPEED_UP") / 100.0,
        }
    }

    pub(super) fn takeoff_speed(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.params.get("MPC_TKO_SPEED"),
            Flavour::ArduPilot => self.params.get("WPNAV_SPEED_UP") / 100.0,
        }
    }

    pub(super) fn down_speed(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.params.get("MPC_Z_VEL_MAX_DN"),
            Flavour::ArduPilot => self.params.get("WPNAV_SPEED_DN") / 100.0,
        }
    }

    /// Final-approach landing speed below 10 m (PX4 MPC_LAND_SPEED, ArduPilot LAND_SPEED).
    pub(super) fn land_speed(&self) -> f64 {
        let low = match self.flavour {
            Flavour::Px4 => self.params.get("MPC_LAND_SPEED"),
            Flavour::ArduPilot => self.params.get("LAND_SPEED") / 100.0,
        };
        if self.pos()[2] > 10.0 {
            self.down_speed()
        } else {
            low.max(0.1)
        }
    }

    pub(super) fn rtl_alt(&self) -> f64 {
        match self.flavour {
            Flavour::Px4 => self.params.get("RTL_RETURN_ALT"),
            Flavour::ArduPilot => self.params.get("RTL_ALT") / 100.0,
        }
    }

    pub(super) fn rtl_speed(&self) -> f64 {
        match self.flavour {
            Flavour::ArduPilot if self.params.get("RTL_SPEED") > 0.0 => {
                self.params.get("RTL_SPEED") / 100.0
            }
            _ => self.cruise(),
        }
    }

    pub(super) fn guidance(&self) -> Guidance {
        if !self.armed {
            return Guidance::Idle;
        }
        let cur = self.pos();
        let (up, down) = (self.up_speed(), self.down_speed());
        match self.maneuver {
            Maneuver::Ground => Guidance::Position {
                target: [cur[0], cur[1], 0.0],
                speed: 0.0,
                up,
                down,
                yaw: None,
            },
            Maneuver::Hold(p) => Guidance::Position {
                target: p,
                speed: self.cruise(),
                up,
                down,
                yaw: None,
            },
            Maneuver::Goto { target, speed, yaw } => Guidance::Position {
                target,
                speed,
                up,
                down,
                yaw,
            },
            Maneuver::Takeoff(t) => Guidance::Position {
                target: t,
                speed: 1.0,
                up: self.takeoff_speed(),
                down,
                yaw: None,
            },
            Maneuver::Land(xy) => Guidance::Land {
                xy,
                speed: self.land_speed(),
            },
            Maneuver::Velocity { vel, yaw_rate } => Guidance::Velocity { vel, yaw_rate },
            Maneuver::Rtl(phase) => {
                let alt = self.rtl_alt().max(cur[2]);
                match phase {
                    RtlPhase::Climb => Guidance::Position {
                        target: [cur[0], cur[1], alt],
                        speed: 0.0,
                        up,
                        down,
                        yaw: None,
                    },
                    RtlPhase::Return => Guidance::Position {
                        target: [0.0, 0.0, cur[2]],
                        speed: self.rtl_speed(),
                        up,
                        down,
                        yaw: None,
                    },
                    RtlPhase::Land => Guidance::Land {
                        xy: [0.0, 0.0],
                        speed: self.land_speed(),
                    },
                }
            }
        }
    }

    /// Mode logic before physics: phases, timeouts, failsafes.
    pub(super) fn logic(&mut self) {
        let cur = self.pos();
        match self.maneuver {
            Maneuver::Takeoff(t)
                if matches!(self.mode, FlightMode::Takeoff | FlightMode::Guided)
                    && (cur[2] - t[2]).abs() < 0.3 =>
            {
                if self.mode == FlightMode::Takeoff {
                    self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Takeoff complete");
                    self.mode = FlightMode::Hold;
                }
                self.maneuver = Maneuver::Hold(t);
            }
            Maneuver::Rtl(RtlPhase::Climb)
                if cur[2] >= self.rtl_alt() - 0.5 || cur[0].hypot(cur[1]) < 2.0 =>
            {
                self.maneuver = Maneuver::Rtl(RtlPhase::Return);
            }
            Maneuver::Rtl(RtlPhase::Return)
                if cur[0].hypot(cur[1]) < 1.0 && self.model.groundspeed() < 0.5 =>
            {
                self.maneuver = Maneuver::Rtl(RtlPhase::Land);
            }
            _ => {}
        }
        if self.mode == FlightMode::Mission && self.armed {
            self.mission_step();
        }
        // ArduPilot guided velocity commands time out after 3 s.
        if self.flavour == Flavour::ArduPilot
            && self.mode == FlightMode::Guided
            && matches!(self.maneuver, Maneuver::Velocity { .. })
            && self
                .last_setpoint
                .is_none_or(|t| self.now.since(t).as_millis() > 3000)
        {
            self.maneuver = Maneuver::Hold(cur);
        }
        self.failsafes();
    }

    pub(super) fn after_physics(&mut self) {
        let landed = self.model.on_ground;
        if !self.armed {
            self.landed_since = None;
            return;
        }
        let cur = self.pos();
        if landed {
            let since = *self.landed_since.get_or_insert(self.now);
            let landing = matches!(
                self.maneuver,
                Maneuver::Land(_) | Maneuver::Rtl(RtlPhase::Land)
            );
            let elapsed = self.now.since(since).as_secs_f64();
            if landing {
                let delay = match self.flavour {
                    Flavour::Px4 => self.params.get("COM_DISARM_LAND"),
                    Flavour::ArduPilot => 1.0,
                };
                if delay >= 0.0 && elapsed >= delay {
                    self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
                    if self.mode == FlightMode::Mission {
                        self.advance_item(true);
                        self.item_state = ItemState::Finished;
                    }
                    self.disarm("Disarmed by auto disarm on land");
                }
            } else if !(matches!(self.maneuver, Maneuver::Takeoff(_))
                || self.mode == FlightMode::Mission && self.item_state != ItemState::Finished)
            {
                // Armed but idle on the ground: auto-disarm (COM_DISARM_PRFLT / DISARM_DELAY).
                let delay = match self.flavour {
                    Flavour::Px4 => self.params.get("COM_DISARM_PRFLT"),
                    Flavour::ArduPilot => self.params.get("DISARM_DELAY"),
                };
                let idle_since = self.armed_idle_since.unwrap_or(since).max(since);
                if delay > 0.0 && self.now.since(idle_since).as_secs_f64() >= delay {
                    self.disarm("Disarmed by auto preflight disarming");
                }
                if !matches!(self.maneuver, Maneuver::Ground) {
                    self.maneuver = Maneuver::Ground;
                }
            }
        } else {
            self.landed_since = None;
            self.armed_idle_since = Some(self.now);
            if matches!(self.maneuver, Maneuver::Ground) {
                self.maneuver = Maneuver::Hold(cur);
            }
        }
    }
}
