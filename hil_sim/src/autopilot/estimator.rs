//! The estimator: GPS fix, alignment time before a position estimate, its status flags,
//! and ArduPilot's periodic PreArm report while it waits.

use mavlink::dialects::ardupilotmega::*;

use super::Autopilot;
use crate::config::Flavour;

impl Autopilot {
    pub(super) fn has_fix(&self) -> bool {
        self.model.gps.has_fix(self.t_s())
    }

    /// Whether the estimator has an absolute horizontal position: a fix, held without a
    /// break for the alignment time.
    pub fn position_estimate(&self) -> bool {
        self.has_fix()
            && self
                .gps_fix_since
                .is_some_and(|t| self.now.since(t) >= self.gps_align)
    }

    /// EKF_STATUS_REPORT on ArduPilot, ESTIMATOR_STATUS on PX4.
    pub(super) fn estimator_msg_id(&self) -> u32 {
        match self.flavour {
            Flavour::Px4 => 230,
            Flavour::ArduPilot => 193,
        }
    }

    /// The estimator's status flags (EKF_STATUS_FLAGS and ESTIMATOR_STATUS_FLAGS share bits):
    /// aligned, a full solution; before, attitude, velocities and height only, in constant
    /// position mode (0xA7, what ArduPilot sends while it waits for GPS).
    pub(super) fn estimator_flags(&self) -> u16 {
        if self.position_estimate() {
            0x33f
        } else {
            0xa7
        }
    }

    /// The estimator follows the GPS: it aligns again from the start after every outage.
    /// ArduPilot reports the missing estimate every 30 s as a PreArm failure while disarmed
    /// in a mode that needs it (as its pre-arm checks do).
    pub(super) fn estimator(&mut self) {
        if !self.has_fix() {
            self.gps_fix_since = None;
        } else if self.gps_fix_since.is_none() {
            self.gps_fix_since = Some(self.now);
        }
        if self.flavour == Flavour::ArduPilot
            && !self.armed
            && self.mode_needs_position(self.mode)
            && self.has_fix()
            && !self.position_estimate()
        {
            let due = self
                .prearm_reported
                .is_none_or(|t| self.now.since(t).as_secs() >= 30);
            if due {
                self.prearm_reported = Some(self.now);
                self.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "PreArm: Need Position Estimate",
                );
            }
        }
    }
}
