//! Parameter store with a realistic parameter set per flavour (names, types and defaults as
//! in PX4 v1.15 and ArduCopter 4.5), and the PARAM_VALUE wire encoding each one uses:
//! PX4 encodes integers bytewise in the float field, ArduPilot casts them to float.

use crate::config::{BatteryConfig, Flavour, LimitsConfig};

/// A parameter's declared type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    Int8,
    Int16,
    Int32,
    Real32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// Up to 16 characters.
    pub name: String,
    pub kind: ParamKind,
    /// Value as f64 (integers are exact).
    pub value: f64,
}

/// Ordered parameter table (index = position).
#[derive(Debug, Clone)]
pub struct ParamStore {
    flavour: Flavour,
    params: Vec<Param>,
}

impl ParamStore {
    pub fn new(
        flavour: Flavour,
        sysid: u8,
        limits: &LimitsConfig,
        battery: &BatteryConfig,
    ) -> Self {
        use ParamKind::*;
        let mah = battery.capacity_wh / (3.7 * f64::from(battery.cells)) * 1000.0;
        let list: Vec<(&str, ParamKind, f64)> = match flavour {
            Flavour::Px4 => vec![
                ("MAV_SYS_ID", Int32, f64::from(sysid)),
                ("MAV_COMP_ID", Int32, 1.0),
                ("SYS_AUTOSTART", Int32, 6001.0),
                ("CA_AIRFRAME", Int32, 0.0),
                ("MIS_TAKEOFF_ALT", Real32, 2.5),
                ("MPC_XY_CRUISE", Real32, 5.0),
                ("MPC_XY_VEL_MAX", Real32, limits.max_horizontal_mps),
                ("MPC_Z_VEL_MAX_UP", Real32, limits.max_climb_mps),
                ("MPC_Z_VEL_MAX_DN", Real32, limits.max_descent_mps),
                ("MPC_ACC_HOR", Real32, limits.max_accel_mps2),
                ("MPC_YAWRAUTO_MAX", Real32, limits.max_yaw_rate_dps),
                ("MPC_LAND_SPEED", Real32, 0.7),
                ("MPC_TKO_SPEED", Real32, 1.5_f64.min(limits.max_climb_mps)),
                ("NAV_ACC_RAD", Real32, 2.0),
                ("RTL_RETURN_ALT", Real32, 60.0),
                ("RTL_DESCEND_ALT", Real32, 30.0),
                ("RTL_LAND_DELAY", Real32, 0.0),
                ("NAV_DLL_ACT", Int32, 0.0),
                ("COM_DL_LOSS_T", Int32, 10.0),
                ("COM_OF_LOSS_T", Real32, 1.0),
                ("COM_OBL_RC_ACT", Int32, 0.0),
                ("COM_LOW_BAT_ACT", Int32, 3.0),
                ("COM_DISARM_LAND", Real32, 2.0),
                ("COM_DISARM_PRFLT", Real32, 10.0),
                ("COM_ARM_WO_GPS", Int32, 0.0),
                ("BAT1_N_CELLS", Int32, f64::from(battery.cells)),
                ("BAT1_CAPACITY", Real32, mah.round()),
                ("BAT_LOW_THR", Real32, 0.15),
                ("BAT_CRIT_THR", Real32, 0.07),
                ("BAT_EMERGEN_THR", Real32, 0.05),
                ("GF_ACTION", Int32, 2.0),
                ("GF_MAX_HOR_DIST", Real32, 0.0),
                ("GF_MAX_VER_DIST", Real32, 0.0),
                ("SDLOG_MODE", Int32, 0.0),
            ],
            Flavour::ArduPilot => vec![
                ("SYSID_THISMAV", Int16, f64::from(sysid)),
                ("SYSID_MYGCS", Int16, 255.0),
                ("FRAME_CLASS", Int8, 2.0),
                ("FRAME_TYPE", Int8, 1.0),
                ("ARMING_CHECK", Int32, 1.0),
                ("DISARM_DELAY", Int8, 10.0),
                (
                    "WPNAV_SPEED",
                    Real32,
                    1000.0_f64.min(limits.max_horizontal_mps * 100.0),
                ),
                (
                    "WPNAV_SPEED_UP",
                    Real32,
                    250.0_f64.min(limits.max_climb_mps * 100.0),
                ),
                (
                    "WPNAV_SPEED_DN",
                    Real32,
                    150.0_f64.min(limits.max_descent_mps * 100.0),
                ),
                (
                    "WPNAV_ACCEL",
                    Real32,
                    250.0_f64.min(limits.max_accel_mps2 * 100.0),
                ),
                ("WPNAV_RADIUS", Real32, 200.0),
                ("LAND_SPEED", Int16, 50.0),
                ("LAND_SPEED_HIGH", Int16, 0.0),
                ("PILOT_TKOFF_ALT", Real32, 0.0),
                ("RTL_ALT", Int32, 1500.0),
                ("RTL_ALT_FINAL", Int32, 0.0),
                ("RTL_SPEED", Int16, 0.0),
                ("RTL_LOIT_TIME", Int32, 5000.0),
                ("ATC_RATE_Y_MAX", Real32, limits.max_yaw_rate_dps),
                ("FS_GCS_ENABLE", Int8, 0.0),
                ("FS_GCS_TIMEOUT", Real32, 5.0),
                ("BATT_MONITOR", Int8, 4.0),
                ("BATT_CAPACITY", Int32, mah.round()),
                ("BATT_LOW_VOLT", Real32, 3.5 * f64::from(battery.cells)),
                ("BATT_CRT_VOLT", Real32, 3.4 * f64::from(battery.cells)),
                ("BATT_LOW_MAH", Real32, 0.0),
                ("BATT_CRT_MAH", Real32, 0.0),
                ("BATT_LOW_TIMER", Int8, 10.0),
                ("BATT_FS_LOW_ACT", Int8, 2.0),
                ("BATT_FS_CRT_ACT", Int8, 1.0),
                ("FENCE_ENABLE", Int8, 0.0),
                ("FENCE_TYPE", Int8, 7.0),
                ("FENCE_ACTION", Int8, 1.0),
                ("FENCE_ALT_MAX", Real32, 100.0),
                ("FENCE_RADIUS", Real32, 150.0),
                ("FENCE_MARGIN", Real32, 2.0),
            ],
        };
        let params = list
            .into_iter()
            .map(|(n, k, v)| Param {
                name: n.to_string(),
                kind: k,
                value: v,
            })
            .collect();
        Self { flavour, params }
    }

    pub fn len(&self) -> usize {
        self.params.len()
    }

    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.params.iter().position(|p| p.name == name)
    }

    pub fn by_index(&self, i: usize) -> Option<&Param> {
        self.params.get(i)
    }

    /// Value of a known parameter (0 when absent: every name used is in the table).
    pub fn get(&self, name: &str) -> f64 {
        self.params
            .iter()
            .find(|p| p.name == name)
            .map(|p| p.value)
            .unwrap_or(0.0)
    }

    /// Decodes a PARAM_SET value with this flavour's encoding and stores it, rounding and
    /// saturating integers to their type. Returns the index, or `None` for unknown names or
    /// non-finite values.
    pub fn set_from_wire(&mut self, name: &str, wire: f32) -> Option<usize> {
        let flavour = self.flavour;
        let i = self.index_of(name)?;
        let p = &mut self.params[i];
        let v = decode_value(flavour, p.kind, wire);
        if !v.is_finite() {
            return None;
        }
        p.value = match p.kind {
            ParamKind::Int8 => v.round().clamp(-128.0, 127.0),
            ParamKind::Int16 => v.round().clamp(-32768.0, 32767.0),
            ParamKind::Int32 => v.round().clamp(-2_147_483_648.0, 2_147_483_647.0),
            ParamKind::Real32 => f64::from(v as f32),
        };
        Some(i)
    }

    /// Sets a value directly (harness use).
    pub fn set(&mut self, name: &str, value: f64) -> bool {
        match self.params.iter_mut().find(|p| p.name == name) {
            Some(p) => {
                p.value = value;
                true
            }
            None => false,
        }
    }

    /// The float that goes into PARAM_VALUE.param_value for parameter `p`.
    pub fn encode_value(&self, p: &Param) -> f32 {
        match (self.flavour, p.kind) {
            (_, ParamKind::Real32) => p.value as f32,
            // PX4: MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE.
            (Flavour::Px4, _) => f32::from_bits((p.value as i32) as u32),
            // ArduPilot: MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST.
            (Flavour::ArduPilot, _) => p.value as f32,
        }
    }
}

fn decode_value(flavour: Flavour, kind: ParamKind, wire: f32) -> f64 {
    match (flavour, kind) {
        (_, ParamKind::Real32) => f64::from(wire),
        (Flavour::Px4, _) => f64::from(wire.to_bits() as i32),
        (Flavour::ArduPilot, _) => f64::from(wire),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn px4_ints_are_bytewise_and_ardupilot_casts() {
        let l = LimitsConfig::default();
        let b = BatteryConfig::default();
        let mut px4 = ParamStore::new(Flavour::Px4, 3, &l, &b);
        let p = px4
            .by_index(px4.index_of("MAV_SYS_ID").unwrap())
            .unwrap()
            .clone();
        assert_eq!(px4.encode_value(&p).to_bits(), 3);
        let i = px4.set_from_wire("NAV_DLL_ACT", f32::from_bits(2)).unwrap();
        assert_eq!(px4.by_index(i).unwrap().value, 2.0);
        assert!(px4.set_from_wire("NO_SUCH_PARAM", 1.0).is_none());
        let mut apm = ParamStore::new(Flavour::ArduPilot, 3, &l, &b);
        apm.set_from_wire("FENCE_ENABLE", 1.0).unwrap();
        assert_eq!(apm.get("FENCE_ENABLE"), 1.0);
        apm.set_from_wire("DISARM_DELAY", 500.0).unwrap();
        assert_eq!(apm.get("DISARM_DELAY"), 127.0, "saturates to INT8");
        assert!(apm.set_from_wire("FENCE_RADIUS", f32::NAN).is_none());
        assert!(px4.len() > 30 && apm.len() > 30);
        assert!(
            px4.params
                .iter()
                .chain(apm.params.iter())
                .all(|p| p.name.len() <= 16)
        );
    }
}
