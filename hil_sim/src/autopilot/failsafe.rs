//! Failsafes with the firmwares' parameters: GPS loss, battery (PX4 levels, ArduPilot
//! voltage/mAh), GCS data link, PX4 offboard loss, geofence; and the battery swap that
//! clears a battery failsafe.

use mavlink::dialects::ardupilotmega::*;
use serde::Serialize;

use super::Autopilot;
use super::modes::{FlightMode, Maneuver};
use crate::config::Flavour;
use crate::vehicle::V3;

/// Which failsafe is (or last was) active.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Failsafe {
    BatteryLow,
    BatteryCritical,
    BatteryEmergency,
    DataLinkLoss,
    Geofence,
    OffboardLoss,
    GpsLoss,
}

impl Autopilot {
    /// The crew swaps the battery of a vehicle on the ground, disarmed: full charge, and a
    /// battery failsafe is cleared (as a real autopilot's is by the new pack's voltage).
    /// Refused (false) while armed or in the air.
    pub fn swap_battery(&mut self) -> bool {
        if self.is_armed() || !self.truth().landed {
            return false;
        }
        self.model.battery.used_wh = 0.0;
        self.bat_level = 0;
        self.apm_low_volt_since = None;
        if matches!(
            self.failsafe,
            Some(Failsafe::BatteryLow | Failsafe::BatteryCritical | Failsafe::BatteryEmergency)
        ) {
            self.failsafe = None;
        }
        true
    }

    pub(super) fn fence_allows(&self, target: V3) -> bool {
        let (r, alt) = self.fence_limits();
        !(r > 0.0 && target[0].hypot(target[1]) > r || alt > 0.0 && target[2] > alt)
    }

    pub(super) fn fence_limits(&self) -> (f64, f64) {
        match self.flavour {
            Flavour::Px4 => (
                self.params.get("GF_MAX_HOR_DIST"),
                self.params.get("GF_MAX_VER_DIST"),
            ),
            Flavour::ArduPilot => {
                if self.params.get("FENCE_ENABLE") == 0.0 {
                    return (0.0, 0.0);
                }
                let t = self.params.get("FENCE_TYPE") as u32;
                let r = if t & 2 != 0 {
                    self.params.get("FENCE_RADIUS")
                } else {
                    0.0
                };
                let a = if t & 1 != 0 {
                    self.params.get("FENCE_ALT_MAX")
                } else {
                    0.0
                };
                (r, a)
            }
        }
    }

    /// Enters a failsafe mode (`None` = warning only).
    pub(super) fn trigger(&mut self, fs: Failsafe, mode: Option<FlightMode>, text: &str) {
        self.failsafe = Some(fs);
        self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, text);
        if let Some(m) = mode
            && self.mode != m
            && !(m == FlightMode::Rtl && self.mode == FlightMode::Land)
        {
            // Failsafes override the RTL-needs-GPS rule only where the firmware would.
            if m == FlightMode::Land || self.has_fix() {
                self.enter_mode(m);
            } else {
                self.enter_mode(FlightMode::Land);
            }
        }
    }

    pub(super) fn failsafes(&mut self) {
        if !self.armed || !self.flying() {
            return;
        }
        let cur = self.pos();
        // GPS loss: both firmwares land without a position estimate.
        if self.has_fix() {
            self.gps_lost_since = None;
        } else {
            let since = *self.gps_lost_since.get_or_insert(self.now);
            if self.now.since(since).as_millis() >= 1000 && self.mode != FlightMode::Land {
                self.trigger(
                    Failsafe::GpsLoss,
                    Some(FlightMode::Land),
                    "Failsafe: GPS lost, landing",
                );
            }
        }
        // Battery.
        let rem = self.model.battery.remaining();
        match self.flavour {
            Flavour::Px4 => {
                let act = self.params.get("COM_LOW_BAT_ACT") as i32;
                let level = if rem <= self.params.get("BAT_EMERGEN_THR") {
                    3
                } else if rem <= self.params.get("BAT_CRIT_THR") {
                    2
                } else if rem <= self.params.get("BAT_LOW_THR") {
                    1
                } else {
                    0
                };
                if level > self.bat_level {
                    self.bat_level = level;
                    match (level, act) {
                        (1, _) => self.trigger(
                            Failsafe::BatteryLow,
                            None,
                            "Low battery level! Return advised",
                        ),
                        (2, 1) | (2, 3) => self.trigger(
                            Failsafe::BatteryCritical,
                            Some(FlightMode::Rtl),
                            "Critical battery level! Executing RTL",
                        ),
                        (2, 2) => self.trigger(
                            Failsafe::BatteryCritical,
                            Some(FlightMode::Land),
                            "Critical battery level! Landing",
                        ),
                        (2, _) => {
                            self.trigger(Failsafe::BatteryCritical, None, "Critical battery level!")
                        }
                        (_, 0) => self.trigger(
                            Failsafe::BatteryEmergency,
                            None,
                            "Emergency battery level!",
                        ),
                        _ => self.trigger(
                            Failsafe::BatteryEmergency,
                            Some(FlightMode::Land),
                            "Dangerous battery level! Landing",
                        ),
                    }
                }
            }
            Flavour::ArduPilot => {
                let mah_cap = self.params.get("BATT_CAPACITY");
                let mah_left = mah_cap * rem;
                let v = self.model.battery.voltage();
                let timer = self.params.get("BATT_LOW_TIMER").max(0.0);
                let low_v = self.params.get("BATT_LOW_VOLT");
                let crt_v = self.params.get("BATT_CRT_VOLT");
                let under = |thr: f64| thr > 0.0 && v < thr;
                if under(low_v) || under(crt_v) {
                    self.apm_low_volt_since.get_or_insert(self.now);
                } else {
                    self.apm_low_volt_since = None;
                }
                let volt_timed = self
                    .apm_low_volt_since
                    .is_some_and(|t| self.now.since(t).as_secs_f64() >= timer);
                let crt_mah = self.params.get("BATT_CRT_MAH");
                let low_mah = self.params.get("BATT_LOW_MAH");
                let critical =
                    (volt_timed && under(crt_v)) || (crt_mah > 0.0 && mah_left < crt_mah);
                let low = (volt_timed && under(low_v)) || (low_mah > 0.0 && mah_left < low_mah);
                let level = if critical {
                    2
                } else if low {
                    1
                } else {
                    0
                };
                if level > self.bat_level {
                    self.bat_level = level;
                    let act = if level == 2 {
                        self.params.get("BATT_FS_CRT_ACT")
                    } else {
                        self.params.get("BATT_FS_LOW_ACT")
                    } as i32;
                    let fs = if level == 2 {
                        Failsafe::BatteryCritical
                    } else {
                        Failsafe::BatteryLow
                    };
                    let mode = match act {
                        1 | 4 | 5 => Some(FlightMode::Land),
                        2 | 3 => Some(FlightMode::Rtl),
                        _ => None,
                    };
                    let text = if level == 2 {
                        "Battery 1 is critical"
                    } else {
                        "Battery 1 is low"
                    };
                    self.trigger(fs, mode, text);
                }
            }
        }
        // GCS data link.
        if let Some(last) = self.gcs_last
            && !self.gcs_lost
        {
            let (timeout, mode) = match self.flavour {
                Flavour::Px4 => (
                    self.params.get("COM_DL_LOSS_T"),
                    match self.params.get("NAV_DLL_ACT") as i32 {
                        1 => Some(Some(FlightMode::Hold)),
                        2 => Some(Some(FlightMode::Rtl)),
                        3 => Some(Some(FlightMode::Land)),
                        _ => None,
                    },
                ),
                Flavour::ArduPilot => (
                    self.params.get("FS_GCS_TIMEOUT"),
                    match self.params.get("FS_GCS_ENABLE") as i32 {
                        1 | 3 => Some(Some(FlightMode::Rtl)),
                        4 | 5 => Some(Some(FlightMode::Land)),
                        2 => Some(None),
                        _ => None,
                    },
                ),
            };
            if let Some(mode) = mode
                && self.now.since(last).as_secs_f64() >= timeout.max(0.5)
            {
                self.gcs_lost = true;
                self.trigger(Failsafe::DataLinkLoss, mode, "Failsafe: GCS data link lost");
            }
        }
        // PX4 offboard loss.
        if self.flavour == Flavour::Px4 && self.mode == FlightMode::Offboard {
            let timeout = self.params.get("COM_OF_LOSS_T").max(0.1);
            if self
                .last_setpoint
                .is_none_or(|t| self.now.since(t).as_secs_f64() > timeout)
            {
                let mode = match self.params.get("COM_OBL_RC_ACT") as i32 {
                    3 => FlightMode::Rtl,
                    4 | 6 | 7 => FlightMode::Land,
                    _ => FlightMode::Hold,
                };
                self.trigger(
                    Failsafe::OffboardLoss,
                    Some(mode),
                    "Failsafe: offboard control lost",
                );
            }
        }
        // Geofence (circle around home and maximum altitude).
        let (r, alt) = self.fence_limits();
        let outside = (r > 0.0 && cur[0].hypot(cur[1]) > r) || (alt > 0.0 && cur[2] > alt);
        if outside && !self.fence_breached {
            self.fence_breached = true;
            let mode = match self.flavour {
                Flavour::Px4 => match self.params.get("GF_ACTION") as i32 {
                    2 => Some(FlightMode::Hold),
                    3 => Some(FlightMode::Rtl),
                    4 | 5 => Some(FlightMode::Land),
                    _ => None,
                },
                Flavour::ArduPilot => match self.params.get("FENCE_ACTION") as i32 {
                    1 | 3 => Some(FlightMode::Rtl),
                    2 | 5 => Some(FlightMode::Land),
                    4 => Some(FlightMode::Brake),
                    _ => None,
                },
            };
            self.trigger(Failsafe::Geofence, mode, "Geofence breached");
            if mode == Some(FlightMode::Hold) {
                // PX4 holds where the breach happened.
                self.maneuver = Maneuver::Hold(cur);
            }
        } else if !outside && self.fence_breached {
            self.fence_breached = false;
        }
    }
}
