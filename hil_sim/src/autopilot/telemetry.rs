//! Telemetry: the streams and their rates (config, SET_MESSAGE_INTERVAL, ArduPilot
//! REQUEST_DATA_STREAM), one-off REQUEST_MESSAGE answers, and building each message from
//! the current state.

use mavlink::dialects::ardupilotmega::*;

use super::Autopilot;
use super::modes::{Maneuver, RtlPhase};
use crate::config::{Flavour, TelemetryRates};

#[derive(Debug, Clone)]
pub(super) struct Stream {
    pub(super) id: u32,
    pub(super) default_ms: u64,
    pub(super) interval_ms: u64,
    pub(super) next_due: u64,
}

impl Autopilot {
    pub(super) fn set_rates(&mut self, r: &TelemetryRates) {
        let ms = |hz: f64| {
            if hz > 0.0 {
                (1000.0 / hz).round() as u64
            } else {
                0
            }
        };
        self.streams = [
            (0, r.heartbeat_hz),
            (1, r.sys_status_hz),
            (33, r.global_position_int_hz),
            (32, r.local_position_ned_hz),
            (30, r.attitude_hz),
            (24, r.gps_raw_int_hz),
            (147, r.battery_status_hz),
            (245, r.extended_sys_state_hz),
            (242, r.home_position_hz),
            (2, r.system_time_hz),
            (42, r.mission_current_hz),
            (74, r.vfr_hud_hz),
            (self.estimator_msg_id(), r.estimator_status_hz),
        ]
        .into_iter()
        .map(|(id, hz)| Stream {
            id,
            default_ms: ms(hz),
            interval_ms: ms(hz),
            next_due: self.now.as_millis(),
        })
        .collect();
    }

    pub(super) fn on_request_data_stream(
        &mut self,
        stream: MavDataStream,
        rate_hz: u16,
        start: u8,
    ) {
        // ArduPilot SRx groups (GCS_MAVLink streams).
        let ids: &[u32] = match stream {
            MavDataStream::MAV_DATA_STREAM_ALL => &[1, 24, 33, 32, 30, 74, 147, 42, 2],
            MavDataStream::MAV_DATA_STREAM_EXTENDED_STATUS => &[1, 24, 42],
            MavDataStream::MAV_DATA_STREAM_POSITION => &[33, 32],
            MavDataStream::MAV_DATA_STREAM_EXTRA1 => &[30],
            MavDataStream::MAV_DATA_STREAM_EXTRA2 => &[74],
            MavDataStream::MAV_DATA_STREAM_EXTRA3 => &[147, 2, 193],
            _ => &[],
        };
        let interval = if start == 0 || rate_hz == 0 {
            0
        } else {
            (1000 / u64::from(rate_hz)).max(1)
        };
        let now = self.now.as_millis();
        for s in self.streams.iter_mut().filter(|s| ids.contains(&s.id)) {
            s.interval_ms = interval;
            s.next_due = now;
        }
    }

    /// Sends one message by id (REQUEST_MESSAGE); false if not supported.
    pub(super) fn send_by_id(&mut self, id: u32) -> bool {
        let m = match id {
            148 => self.autopilot_version(),
            0 | 1 | 2 | 24 | 30 | 32 | 33 | 42 | 74 | 147 | 193 | 230 | 242 | 245 => {
                match self.telemetry_message(id) {
                    Some(m) => m,
                    None => return false,
                }
            }
            _ => return false,
        };
        self.send(m);
        true
    }

    pub(super) fn autopilot_version(&self) -> MavMessage {
        let caps = MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | match self.flavour {
                Flavour::Px4 => {
                    MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                }
                Flavour::ArduPilot => {
                    MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                }
            };
        // Version encoding: major << 24 | minor << 16 | patch << 8 | type (255 = release).
        let fw = match self.flavour {
            Flavour::Px4 => (1 << 24) | (15 << 16) | (4 << 8) | 255,
            Flavour::ArduPilot => (4 << 24) | (5 << 16) | (7 << 8) | 255,
        };
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: caps,
            uid: 0x4341_4952_4e00_0000 | u64::from(self.sysid),
            flight_sw_version: fw,
            middleware_sw_version: fw,
            os_sw_version: 0,
            board_version: 0,
            vendor_id: 0,
            product_id: 0,
            flight_custom_version: *b"cairnsim",
            middleware_custom_version: [0; 8],
            os_custom_version: [0; 8],
        })
    }

    pub(super) fn telemetry(&mut self) {
        let now = self.now.as_millis();
        for k in 0..self.streams.len() {
            let s = &self.streams[k];
            if s.interval_ms == 0 || now < s.next_due {
                continue;
            }
            let id = s.id;
            let interval = s.interval_ms;
            let next = s.next_due.saturating_add(interval);
            self.streams[k].next_due = if next <= now {
                now.saturating_add(interval)
            } else {
                next
            };
            if let Some(m) = self.telemetry_message(id) {
                self.send(m);
            }
        }
    }

    pub(super) fn landed_state(&self) -> MavLandedState {
        if !self.armed || self.model.on_ground {
            if self.armed && matches!(self.maneuver, Maneuver::Takeoff(_)) {
                MavLandedState::MAV_LANDED_STATE_TAKEOFF
            } else {
                MavLandedState::MAV_LANDED_STATE_ON_GROUND
            }
        } else {
            match self.maneuver {
                Maneuver::Takeoff(_) => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                Maneuver::Land(_) | Maneuver::Rtl(RtlPhase::Land) => {
                    MavLandedState::MAV_LANDED_STATE_LANDING
                }
                _ => MavLandedState::MAV_LANDED_STATE_IN_AIR,
            }
        }
    }

    /// Builds telemetry message `id` from the current state.
    pub(super) fn telemetry_message(&self, id: u32) -> Option<MavMessage> {
        let t_ms = self.boot_ms();
        let fix = self.has_fix();
        let degraded = self.model.gps.degraded(self.t_s());
        let meas = self.model.gps.measure(self.pos());
        // Only position messages pay for the ENU -> WGS84 conversion.
        let g = || self.to_global(meas);
        let v = self.model.vel;
        let bat = &self.model.battery;
        let pct = (bat.remaining() * 100.0).round() as i8;
        Some(match id {
            0 => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: self.custom_mode(),
                mavtype: MavType::MAV_TYPE_HEXAROTOR,
                autopilot: match self.flavour {
                    Flavour::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                    Flavour::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                },
                base_mode: self.base_mode(),
                system_status: if self.failsafe.is_some() && self.armed {
                    MavState::MAV_STATE_CRITICAL
                } else if self.armed {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                },
                mavlink_version: 3,
            }),
            1 => {
                use MavSysStatusSensor as S;
                let present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | S::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | S::MAV_SYS_STATUS_SENSOR_GPS
                    | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
                    | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                    | S::MAV_SYS_STATUS_AHRS
                    | S::MAV_SYS_STATUS_SENSOR_BATTERY
                    | S::MAV_SYS_STATUS_PREARM_CHECK;
                let mut health = present;
                if !fix {
                    health.remove(S::MAV_SYS_STATUS_SENSOR_GPS | S::MAV_SYS_STATUS_PREARM_CHECK);
                }
                // The pre-arm checks of the current mode: ArduPilot in STABILIZE passes
                // them before its EKF has a position (EKF_STATUS_REPORT tells).
                if self.mode_needs_position(self.mode) && !self.position_estimate() {
                    health.remove(S::MAV_SYS_STATUS_PREARM_CHECK);
                }
                if self.bat_level >= 2 {
                    health
                        .remove(S::MAV_SYS_STATUS_SENSOR_BATTERY | S::MAV_SYS_STATUS_PREARM_CHECK);
                }
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: present,
                    onboard_control_sensors_enabled: present,
                    onboard_control_sensors_health: health,
                    load: 250,
                    voltage_battery: (bat.voltage() * 1000.0).round().clamp(0.0, 65534.0) as u16,
                    current_battery: (bat.current_a * 100.0).round().clamp(0.0, 32767.0) as i16,
                    drop_rate_comm: 0,
                    errors_comm: 0,
                    errors_count1: 0,
                    errors_count2: 0,
                    errors_count3: 0,
                    errors_count4: 0,
                    battery_remaining: pct,
                })
            }
            33 => {
                let g = g();
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: t_ms,
                    lat: (g.lat * 1e7).round() as i32,
                    lon: (g.lon * 1e7).round() as i32,
                    alt: (g.alt_amsl_m * 1000.0).round() as i32,
                    relative_alt: (g.alt_rel_m * 1000.0).round() as i32,
                    vx: (v[1] * 100.0).round() as i16,
                    vy: (v[0] * 100.0).round() as i16,
                    vz: (-v[2] * 100.0).round() as i16,
                    hdg: ((self.model.yaw.to_degrees() * 100.0).round() as u16) % 36000,
                })
            }
            32 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t_ms,
                x: meas[1] as f32,
                y: meas[0] as f32,
                z: -meas[2] as f32,
                vx: v[1] as f32,
                vy: v[0] as f32,
                vz: -v[2] as f32,
            }),
            30 => {
                let (roll, pitch) = self.model.tilt();
                let yaw = crate::vehicle::wrap_pi(self.model.yaw);
                MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms: t_ms,
                    roll: roll as f32,
                    pitch: pitch as f32,
                    yaw: yaw as f32,
                    rollspeed: 0.0,
                    pitchspeed: 0.0,
                    yawspeed: self.model.yaw_rate as f32,
                })
            }
            24 => {
                let g = g();
                let gs = self.model.groundspeed();
                let cog = v[0].atan2(v[1]).to_degrees().rem_euclid(360.0);
                MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                    time_usec: self.now.since(self.boot).as_micros() as u64,
                    lat: if fix || degraded {
                        (g.lat * 1e7).round() as i32
                    } else {
                        0
                    },
                    lon: if fix || degraded {
                        (g.lon * 1e7).round() as i32
                    } else {
                        0
                    },
                    alt: if fix || degraded {
                        (g.alt_amsl_m * 1000.0).round() as i32
                    } else {
                        0
                    },
                    eph: if fix || degraded {
                        (self.model.gps.eph_m(self.t_s()) * 100.0) as u16
                    } else {
                        u16::MAX
                    },
                    epv: if fix || degraded {
                        (self.model.gps.eph_m(self.t_s()) * 150.0) as u16
                    } else {
                        u16::MAX
                    },
                    vel: (gs * 100.0).round() as u16,
                    cog: if gs > 0.2 {
                        (cog * 100.0).round() as u16 % 36000
                    } else {
                        0
                    },
                    fix_type: if fix {
                        GpsFixType::GPS_FIX_TYPE_3D_FIX
                    } else if degraded {
                        GpsFixType::GPS_FIX_TYPE_2D_FIX
                    } else {
                        GpsFixType::GPS_FIX_TYPE_NO_FIX
                    },
                    satellites_visible: self.model.gps.satellites(self.t_s()),
                })
            }
            147 => {
                let cells = bat.cfg.cells.min(10) as usize;
                let mut voltages = [u16::MAX; 10];
                let per = (bat.voltage() / f64::from(bat.cfg.cells) * 1000.0).round() as u16;
                for c in voltages.iter_mut().take(cells) {
                    *c = per;
                }
                let mah = bat.used_wh / bat.open_circuit_voltage().max(1.0) * 1000.0;
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    current_consumed: mah.round() as i32,
                    energy_consumed: (bat.used_wh * 36.0).round() as i32, // hJ
                    temperature: 2500,
                    voltages,
                    current_battery: (bat.current_a * 100.0).round().clamp(0.0, 32767.0) as i16,
                    id: 0,
                    battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                    mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                    battery_remaining: pct,
                })
            }
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: self.landed_state(),
            }),
            242 => MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                latitude: (self.home.lat * 1e7).round() as i32,
                longitude: (self.home.lon * 1e7).round() as i32,
                altitude: (self.home.alt_amsl_m * 1000.0).round() as i32,
                x: 0.0,
                y: 0.0,
                z: 0.0,
                q: [1.0, 0.0, 0.0, 0.0],
                approach_x: 0.0,
                approach_y: 0.0,
                approach_z: 0.0,
            }),
            2 => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: if self.unix_epoch_us > 0 {
                    self.unix_epoch_us + self.now.since(self.boot).as_micros() as u64
                } else {
                    0
                },
                time_boot_ms: t_ms,
            }),
            42 => MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                seq: self.mission_current,
            }),
            193 if self.flavour == Flavour::ArduPilot => {
                let ok = self.position_estimate();
                let var = |good: f32| if ok { good } else { 1.0 };
                MavMessage::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
                    velocity_variance: var(0.05),
                    pos_horiz_variance: var(0.02),
                    pos_vert_variance: 0.03,
                    compass_variance: 0.02,
                    terrain_alt_variance: 0.0,
                    flags: EkfStatusFlags::from_bits_truncate(self.estimator_flags()),
                })
            }
            230 if self.flavour == Flavour::Px4 => {
                let ok = self.position_estimate();
                MavMessage::ESTIMATOR_STATUS(ESTIMATOR_STATUS_DATA {
                    time_usec: self.now.since(self.boot).as_micros() as u64,
                    vel_ratio: 0.1,
                    pos_horiz_ratio: if ok { 0.1 } else { 0.0 },
                    pos_vert_ratio: 0.1,
                    mag_ratio: 0.1,
                    hagl_ratio: 0.0,
                    tas_ratio: 0.0,
                    pos_horiz_accuracy: if ok {
                        self.model.gps.eph_m(self.t_s()) as f32
                    } else {
                        f32::MAX
                    },
                    pos_vert_accuracy: (self.model.gps.eph_m(self.t_s()) * 1.5) as f32,
                    flags: EstimatorStatusFlags::from_bits_truncate(self.estimator_flags()),
                })
            }
            74 => MavMessage::VFR_HUD(VFR_HUD_DATA {
                airspeed: self.model.airspeed() as f32,
                groundspeed: self.model.groundspeed() as f32,
                alt: (self.home.alt_amsl_m + meas[2]) as f32,
                climb: v[2] as f32,
                heading: (self.model.yaw.to_degrees().round() as i16).rem_euclid(360),
                throttle: if self.armed { 50 } else { 0 },
            }),
            _ => return None,
        })
    }
}
