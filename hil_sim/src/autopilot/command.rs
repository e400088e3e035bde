//! COMMAND_LONG / COMMAND_INT execution with the ACK result each firmware gives; arming,
//! its pre-arm checks and disarming; setting home.

use cairn_proto::{EnuFrame, GeoPoint};
use mavlink::dialects::ardupilotmega::*;

use super::Autopilot;
use super::mission::ItemState;
use super::modes::{FlightMode, Maneuver};
use crate::config::Flavour;
use crate::mission;
use crate::vehicle::{V3, wrap_2pi};

/// Magic `param2` of ARM_DISARM that bypasses checks.
const FORCE_MAGIC: f32 = 21196.0;

fn finite_or(v: f32, d: f64) -> f64 {
    if v.is_finite() { f64::from(v) } else { d }
}

impl Autopilot {
    /// Whether arming in `mode` needs a position estimate: PX4 outside its manual modes,
    /// ArduPilot in every GPS mode (its mandatory check, whatever ARMING_CHECK says).
    pub(super) fn mode_needs_position(&self, mode: FlightMode) -> bool {
        match self.flavour {
            Flavour::Px4 => !matches!(mode, FlightMode::Manual | FlightMode::AltHold),
            Flavour::ArduPilot => !matches!(
                mode,
                FlightMode::Manual | FlightMode::AltHold | FlightMode::Land
            ),
        }
    }

    pub(super) fn can_arm(&mut self) -> Result<(), MavResult> {
        let reject = match self.flavour {
            Flavour::Px4 => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            Flavour::ArduPilot => MavResult::MAV_RESULT_FAILED,
        };
        let checks = match self.flavour {
            Flavour::Px4 => true,
            Flavour::ArduPilot => self.params.get("ARMING_CHECK") != 0.0,
        };
        if checks && !self.has_fix() {
            let t = match self.flavour {
                Flavour::Px4 => "Arming denied: GPS fix too low",
                Flavour::ArduPilot => "PreArm: GPS 3D Fix Required",
            };
            self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, t);
            return Err(reject);
        }
        if self.mode_needs_position(self.mode) && !self.position_estimate() {
            let t = match self.flavour {
                Flavour::Px4 => "Arming denied: no global position estimate",
                Flavour::ArduPilot => "Arm: Need Position Estimate",
            };
            self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, t);
            return Err(reject);
        }
        if checks && self.bat_level >= 2 {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: battery critical",
            );
            return Err(reject);
        }
        let armable = match self.flavour {
            Flavour::Px4 => !matches!(self.mode, FlightMode::Rtl | FlightMode::Land),
            Flavour::ArduPilot => matches!(
                self.mode,
                FlightMode::Manual
                    | FlightMode::AltHold
                    | FlightMode::Position
                    | FlightMode::Hold
                    | FlightMode::Guided
            ),
        };
        if !armable {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: mode not armable",
            );
            return Err(reject);
        }
        if self.mode == FlightMode::Offboard && !self.offboard_ready() {
            return Err(reject);
        }
        Ok(())
    }

    pub(super) fn arm(&mut self) {
        self.armed = true;
        self.armed_idle_since = Some(self.now);
        self.landed_since = None;
        self.failsafe = None;
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Armed");
        // Arming in TAKEOFF or (PX4) MISSION starts the climb.
        if self.mode == FlightMode::Takeoff {
            self.enter_mode(FlightMode::Takeoff);
        }
        if self.mode == FlightMode::Mission && self.flavour == Flavour::Px4 {
            self.start_mission_item();
        }
    }

    pub(super) fn disarm(&mut self, reason: &str) {
        if !self.armed {
            return;
        }
        self.armed = false;
        self.maneuver = Maneuver::Ground;
        self.armed_idle_since = None;
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, reason);
        if self.flavour == Flavour::Px4
            && matches!(
                self.mode,
                FlightMode::Land | FlightMode::Rtl | FlightMode::Takeoff
            )
        {
            // PX4 falls back to Hold after an auto-disarm.
            self.mode = FlightMode::Hold;
        }
        if self.flavour == Flavour::ArduPilot && self.mode == FlightMode::Mission {
            self.mission_current = 1;
            self.item_state = ItemState::Pending;
        }
    }

    /// Executes a command; `None` means send no ACK.
    pub(super) fn command(
        &mut self,
        cmd: MavCmd,
        p: [f32; 7],
        int: Option<(MavFrame, i32, i32, f32)>,
    ) -> Option<MavResult> {
        use MavResult::*;
        let reject = match self.flavour {
            Flavour::Px4 => MAV_RESULT_TEMPORARILY_REJECTED,
            Flavour::ArduPilot => MAV_RESULT_FAILED,
        };
        // Global position from either COMMAND_INT (x, y in 1e7 deg, z per frame) or
        // COMMAND_LONG (params 5-7, degrees and metres AMSL).
        let global = |ap: &Self| -> Option<V3> {
            let cur = ap.pos();
            match int {
                Some((frame, x, y, z)) => {
                    let relative = mission::is_relative_alt(frame);
                    let (lat, lon) = (f64::from(x) / 1e7, f64::from(y) / 1e7);
                    if x == 0 && y == 0 {
                        return Some([
                            cur[0],
                            cur[1],
                            if z.is_finite() {
                                ap.to_local(0.0, 0.0, f64::from(z), relative)[2]
                            } else {
                                cur[2]
                            },
                        ]);
                    }
                    if !(-90.0..=90.0).contains(&lat) || !(-180.0..=180.0).contains(&lon) {
                        return None;
                    }
                    let alt = if z.is_finite() {
                        f64::from(z)
                    } else if relative {
                        cur[2]
                    } else {
                        cur[2] + ap.home.alt_amsl_m
                    };
                    Some(ap.to_local(lat, lon, alt, relative))
                }
                None => {
                    let (lat, lon, alt) = (p[4], p[5], p[6]);
                    let alt = finite_or(alt, cur[2] + ap.home.alt_amsl_m);
                    if !lat.is_finite() || !lon.is_finite() || (lat == 0.0 && lon == 0.0) {
                        return Some([cur[0], cur[1], ap.to_local(0.0, 0.0, alt, false)[2]]);
                    }
                    if !(-90.0..=90.0).contains(&lat) || !(-180.0..=180.0).contains(&lon) {
                        return None;
                    }
                    Some(ap.to_local(f64::from(lat), f64::from(lon), alt, false))
                }
            }
        };
        let r = match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let force = (p[1] - FORCE_MAGIC).abs() < 0.5;
                if p[0] >= 0.5 {
                    if self.armed {
                        MAV_RESULT_ACCEPTED
                    } else {
                        match if force { Ok(()) } else { self.can_arm() } {
                            Ok(()) => {
                                self.arm();
                                MAV_RESULT_ACCEPTED
                            }
                            Err(r) => {
                                self.stats.arm_refused += 1;
                                r
                            }
                        }
                    }
                } else if !self.armed {
                    MAV_RESULT_ACCEPTED
                } else if self.flying() && !force {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Disarming denied: not landed",
                    );
                    reject
                } else {
                    self.disarm("Disarmed by command");
                    if force && self.flying() {
                        self.maneuver = Maneuver::Ground;
                    }
                    MAV_RESULT_ACCEPTED
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => match self.flavour {
                Flavour::Px4 => {
                    if !self.has_fix() {
                        reject
                    } else {
                        if p[6].is_finite() {
                            let rel = f64::from(p[6]) - self.home.alt_amsl_m;
                            self.params.set("MIS_TAKEOFF_ALT", rel.max(1.0));
                        }
                        self.enter_mode(FlightMode::Takeoff);
                        MAV_RESULT_ACCEPTED
                    }
                }
                Flavour::ArduPilot => {
                    if self.mode != FlightMode::Guided || !self.armed || self.flying() {
                        MAV_RESULT_FAILED
                    } else {
                        let alt = finite_or(p[6], 0.0).max(1.0);
                        let c = self.pos();
                        self.maneuver = Maneuver::Takeoff([c[0], c[1], alt]);
                        MAV_RESULT_ACCEPTED
                    }
                }
            },
            MavCmd::MAV_CMD_NAV_LAND => {
                self.enter_mode(FlightMode::Land);
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => match self.set_mode(FlightMode::Rtl) {
                Ok(()) => MAV_RESULT_ACCEPTED,
                Err(r) => r,
            },
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let base = p[0] as u32;
                if base & 1 == 0 {
                    MAV_RESULT_UNSUPPORTED
                } else {
                    match self.decode_mode(p[1].max(0.0) as u32, p[2].max(0.0) as u32) {
                        Some(m) => match self.set_mode(m) {
                            Ok(()) => MAV_RESULT_ACCEPTED,
                            Err(r) => r,
                        },
                        None => match self.flavour {
                            Flavour::Px4 => MAV_RESULT_UNSUPPORTED,
                            Flavour::ArduPilot => MAV_RESULT_FAILED,
                        },
                    }
                }
            }
            MavCmd::MAV_CMD_DO_REPOSITION => {
                if !self.armed || !self.flying() {
                    reject
                } else {
                    match global(self) {
                        None => MAV_RESULT_DENIED,
                        Some(t) if !self.fence_allows(t) => MAV_RESULT_DENIED,
                        Some(t) => {
                            let speed = if p[0] > 0.0 {
                                f64::from(p[0])
                            } else {
                                self.cruise()
                            };
                            let yaw = p[3]
                                .is_finite()
                                .then(|| wrap_2pi(f64::from(p[3]).to_radians()));
                            let mode = match self.flavour {
                                Flavour::Px4 => FlightMode::Hold,
                                Flavour::ArduPilot => FlightMode::Guided,
                            };
                            self.mode = mode;
                            self.maneuver = Maneuver::Goto {
                                target: t,
                                speed,
                                yaw,
                            };
                            MAV_RESULT_ACCEPTED
                        }
                    }
                }
            }
            MavCmd::MAV_CMD_DO_CHANGE_SPEED => {
                if p[1] > 0.0 && p[1].is_finite() {
                    self.cruise_override = Some(f64::from(p[1]));
                    if let Maneuver::Goto { target, yaw, .. } = self.maneuver {
                        self.maneuver = Maneuver::Goto {
                            target,
                            speed: f64::from(p[1]),
                            yaw,
                        };
                    }
                } else {
                    self.cruise_override = None;
                }
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_NAV_LOITER_UNLIM => {
                if !self.flying() {
                    reject
                } else {
                    match global(self) {
                        None => MAV_RESULT_DENIED,
                        Some(t) => {
                            self.mode = match self.flavour {
                                Flavour::Px4 => FlightMode::Hold,
                                Flavour::ArduPilot => FlightMode::Guided,
                            };
                            self.maneuver = Maneuver::Goto {
                                target: t,
                                speed: self.cruise(),
                                yaw: None,
                            };
                            MAV_RESULT_ACCEPTED
                        }
                    }
                }
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                if self.send_by_id(p[0] as u32) {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = p[0] as u32;
                let now = self.now.as_millis();
                let stream = if p[1].is_finite() {
                    self.streams.iter_mut().find(|s| s.id == id)
                } else {
                    None
                };
                match stream {
                    Some(s) => {
                        let us = p[1];
                        s.interval_ms = if us < 0.0 {
                            0
                        } else if us == 0.0 {
                            s.default_ms
                        } else {
                            ((f64::from(us) / 1000.0).round() as u64).clamp(1, 3_600_000)
                        };
                        s.next_due = now;
                        MAV_RESULT_ACCEPTED
                    }
                    None => MAV_RESULT_DENIED,
                }
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                self.send_by_id(148);
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_GET_HOME_POSITION => {
                self.send_by_id(242);
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_MISSION_START => {
                if self.mission.is_empty() || !self.armed {
                    reject
                } else {
                    let first = p[0].max(0.0) as u16;
                    if first > 0 {
                        self.set_mission_current(first);
                    }
                    match self.set_mode(FlightMode::Mission) {
                        Ok(()) => {
                            if !self.flying() {
                                self.start_mission_item();
                            }
                            MAV_RESULT_ACCEPTED
                        }
                        Err(r) => r,
                    }
                }
            }
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT => {
                if self.set_mission_current(p[0].max(0.0) as u16) {
                    self.send_mission_current();
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_DO_SET_HOME => {
                if p[0] >= 0.5 {
                    let h = self.to_global(self.pos());
                    self.set_home(GeoPoint::new(h.lat, h.lon, h.alt_amsl_m, 0.0));
                    MAV_RESULT_ACCEPTED
                } else if p[4].is_finite()
                    && p[5].is_finite()
                    && p[6].is_finite()
                    && (-90.0..=90.0).contains(&p[4])
                    && (-180.0..=180.0).contains(&p[5])
                {
                    self.set_home(GeoPoint::new(
                        f64::from(p[4]),
                        f64::from(p[5]),
                        f64::from(p[6]),
                        0.0,
                    ));
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_DENIED
                }
            }
            _ => MAV_RESULT_UNSUPPORTED,
        };
        Some(r)
    }

    pub(super) fn set_home(&mut self, h: GeoPoint) {
        // Keep the vehicle where it is: re-express the ENU state in the new frame.
        let here = self.to_global(self.pos());
        self.home = h;
        self.frame = EnuFrame::new(h);
        let p = self.to_local(here.lat, here.lon, here.alt_amsl_m, false);
        self.model.pos = p;
        self.send_by_id(242);
    }
}
