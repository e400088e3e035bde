//! Simulator configuration (TOML, serde). Every field has a default, so an empty file is a
//! valid configuration; [`SimConfig::validate`] rejects bad values naming the field.

use std::net::IpAddr;
use std::path::Path;

use cairn_proto::GeoPoint;
use serde::{Deserialize, Serialize};

use crate::SimError;

/// Which autopilot a vehicle emulates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Flavour {
    /// PX4: `MAV_AUTOPILOT_PX4`, custom main/sub modes, UDP endpoints.
    #[default]
    Px4,
    /// ArduPilot Copter: `MAV_AUTOPILOT_ARDUPILOTMEGA`, copter mode numbers, TCP endpoint.
    #[serde(alias = "ardupilot", alias = "apm", alias = "arducopter")]
    ArduPilot,
}

/// A name that is neither autopilot flavour (as given, lower-cased).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown flavour '{name}' (expected px4 or ardupilot)")]
pub struct UnknownFlavour {
    pub name: String,
}

impl std::str::FromStr for Flavour {
    type Err = UnknownFlavour;
    fn from_str(s: &str) -> Result<Self, UnknownFlavour> {
        match s.to_ascii_lowercase().as_str() {
            "px4" => Ok(Flavour::Px4),
            "ardupilot" | "apm" | "arducopter" => Ok(Flavour::ArduPilot),
            other => Err(UnknownFlavour {
                name: other.to_owned(),
            }),
        }
    }
}

/// Home position of the first vehicle (WGS84 degrees, metres AMSL).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HomeConfig {
    /// Latitude, degrees.
    pub lat: f64,
    /// Longitude, degrees.
    pub lon: f64,
    /// Ground altitude AMSL, metres.
    pub alt_amsl_m: f64,
}

impl Default for HomeConfig {
    fn default() -> Self {
        // Rocky Mountain National Park trailhead area (matches proto's test home).
        Self {
            lat: 40.3428,
            lon: -105.6836,
            alt_amsl_m: 2900.0,
        }
    }
}

impl HomeConfig {
    pub fn geo(&self) -> GeoPoint {
        GeoPoint::new(self.lat, self.lon, self.alt_amsl_m, 0.0)
    }
}

/// Airframe limits of a SAR hexacopter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// Maximum horizontal airspeed, m/s.
    pub max_horizontal_mps: f64,
    /// Maximum climb rate, m/s.
    pub max_climb_mps: f64,
    /// Maximum descent rate, m/s.
    pub max_descent_mps: f64,
    /// Maximum acceleration, m/s².
    pub max_accel_mps2: f64,
    /// Maximum yaw rate, deg/s.
    pub max_yaw_rate_dps: f64,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        Self {
            max_horizontal_mps: 12.0,
            max_climb_mps: 3.0,
            max_descent_mps: 1.5,
            max_accel_mps2: 3.0,
            max_yaw_rate_dps: 60.0,
        }
    }
}

/// Wind: steady plus seeded gusts (Gauss-Markov).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindConfig {
    /// Steady wind speed, m/s.
    pub speed_mps: f64,
    /// Direction the wind blows from, degrees clockwise from north.
    pub from_deg: f64,
    /// Gust standard deviation per horizontal axis, m/s (0 = no gusts).
    pub gust_std_mps: f64,
    /// Gust correlation time, s.
    pub gust_tau_s: f64,
}

impl Default for WindConfig {
    fn default() -> Self {
        Self {
            speed_mps: 0.0,
            from_deg: 270.0,
            gust_std_mps: 0.0,
            gust_tau_s: 3.0,
        }
    }
}

/// Battery and power model. Defaults: 6S 700 Wh pack on a 12 kg hexacopter, about 54 min
/// hover, about 45 min at 10 m/s cruise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatteryConfig {
    /// Usable energy, Wh.
    pub capacity_wh: f64,
    /// Cells in series (LiPo, 4.2 V full).
    pub cells: u8,
    /// Pack internal resistance, ohm (voltage sag under load).
    pub internal_resistance_ohm: f64,
    /// Electrical power in hover, W.
    pub hover_w: f64,
    /// Extra power per (airspeed m/s)², W.
    pub speed_coeff_w_per_mps2: f64,
    /// Take-off mass, kg (climb power).
    pub mass_kg: f64,
    /// Fraction of electrical power turned into climb work.
    pub climb_efficiency: f64,
    /// Avionics power (always drawn), W.
    pub avionics_w: f64,
    /// Power when armed and idling on the ground, W.
    pub ground_idle_w: f64,
}

impl Default for BatteryConfig {
    fn default() -> Self {
        Self {
            capacity_wh: 700.0,
            cells: 6,
            internal_resistance_ohm: 0.02,
            hover_w: 760.0,
            speed_coeff_w_per_mps2: 1.8,
            mass_kg: 12.0,
            climb_efficiency: 0.6,
            avionics_w: 20.0,
            ground_idle_w: 60.0,
        }
    }
}

/// One GPS outage window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GpsDropout {
    /// Start, seconds of simulated time.
    pub start_s: f64,
    /// Length, seconds.
    pub duration_s: f64,
    /// A degraded fix instead of none: a 2-D fix from 4 satellites with 10 m error (the
    /// estimator rejects it as it rejects no fix). Default false.
    #[serde(default)]
    pub degraded: bool,
}

/// GPS receiver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GpsConfig {
    /// Position noise standard deviation (slow random walk), m; 0 = perfect.
    pub noise_std_m: f64,
    /// Satellites reported with a fix.
    pub satellites: u8,
    /// Outage windows (no fix).
    pub dropouts: Vec<GpsDropout>,
}

impl Default for GpsConfig {
    fn default() -> Self {
        Self {
            noise_std_m: 0.0,
            satellites: 14,
            dropouts: Vec::new(),
        }
    }
}

/// The flight controller's position estimator (PX4 EKF2, ArduPilot EKF3). After boot, and
/// again after every GPS outage, it needs this long with a 3-D fix before it reports an
/// absolute horizontal position (EKF_STATUS_REPORT / ESTIMATOR_STATUS `POS_HORIZ_ABS`,
/// SYS_STATUS `PREARM_CHECK` healthy) and allows arming in a mode that needs a position;
/// until then an arm command is refused with the firmware's text ("Arm: Need Position
/// Estimate" on ArduPilot). HOME_POSITION is reported from boot all the same, as ArduPilot
/// does. 0 = at once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// PX4 (EKF2 wants about 10 s of good GPS data before it uses it), seconds, in
    /// [0, 3600].
    pub px4_gps_align_s: f64,
    /// ArduPilot Copter (EKF3, about 20 s in SITL), seconds, in [0, 3600].
    pub ardupilot_gps_align_s: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            px4_gps_align_s: 10.0,
            ardupilot_gps_align_s: 20.0,
        }
    }
}

impl EstimatorConfig {
    /// The alignment time of `flavour`.
    pub fn gps_align_s(&self, flavour: Flavour) -> f64 {
        match flavour {
            Flavour::Px4 => self.px4_gps_align_s,
            Flavour::ArduPilot => self.ardupilot_gps_align_s,
        }
    }
}

/// Telemetry stream rates, Hz (0 = off). Clients may change them with
/// `MAV_CMD_SET_MESSAGE_INTERVAL`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetryRates {
    pub heartbeat_hz: f64,
    pub sys_status_hz: f64,
    pub global_position_int_hz: f64,
    pub local_position_ned_hz: f64,
    pub attitude_hz: f64,
    pub gps_raw_int_hz: f64,
    pub battery_status_hz: f64,
    pub extended_sys_state_hz: f64,
    pub home_position_hz: f64,
    pub system_time_hz: f64,
    pub mission_current_hz: f64,
    pub vfr_hud_hz: f64,
    /// EKF_STATUS_REPORT (ArduPilot) or ESTIMATOR_STATUS (PX4).
    pub estimator_status_hz: f64,
}

impl Default for TelemetryRates {
    fn default() -> Self {
        Self {
            heartbeat_hz: 1.0,
            sys_status_hz: 2.0,
            global_position_int_hz: 10.0,
            local_position_ned_hz: 10.0,
            attitude_hz: 20.0,
            gps_raw_int_hz: 5.0,
            battery_status_hz: 1.0,
            extended_sys_state_hz: 2.0,
            home_position_hz: 0.5,
            system_time_hz: 1.0,
            mission_current_hz: 1.0,
            vfr_hud_hz: 4.0,
            estimator_status_hz: 1.0,
        }
    }
}

/// Network endpoints. Vehicle `i` uses, with `o = port_offset`:
/// - PX4: binds `bind:px4_local_base+i+o` (PX4 SITL's `-u 14580+i`) and sends to
///   `remote:px4_remote_base+i+o` (PX4's `-o 14540+i`, where MAVSDK's `udpin://:14540`
///   listens); after the first packet it answers whoever last talked to it, as PX4 does.
///   A second GCS link binds `px4_gcs_local_base+i+o` (18570+i) and sends to
///   `remote:px4_gcs_remote_port+o` (14550).
/// - ArduPilot: a TCP server on `bind:ardupilot_tcp_base+ardupilot_tcp_stride*i+o` (5760+10i).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PortsConfig {
    /// Address the sim binds.
    pub bind: IpAddr,
    /// Address of the clients the PX4 links send to first.
    pub remote: IpAddr,
    /// Added to every port below (parallel runs).
    pub port_offset: u16,
    pub px4_local_base: u16,
    pub px4_remote_base: u16,
    /// Whether PX4 vehicles also open the GCS link.
    pub px4_gcs_link: bool,
    pub px4_gcs_local_base: u16,
    pub px4_gcs_remote_port: u16,
    pub ardupilot_tcp_base: u16,
    pub ardupilot_tcp_stride: u16,
}

impl Default for PortsConfig {
    fn default() -> Self {
        Self {
            bind: IpAddr::from([127, 0, 0, 1]),
            remote: IpAddr::from([127, 0, 0, 1]),
            port_offset: 0,
            px4_local_base: 14580,
            px4_remote_base: 14540,
            px4_gcs_link: true,
            px4_gcs_local_base: 18570,
            px4_gcs_remote_port: 14550,
            ardupilot_tcp_base: 5760,
            ardupilot_tcp_stride: 10,
        }
    }
}

/// Per-vehicle overrides.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleOverride {
    /// Vehicle index (0-based; system id is index + 1).
    pub index: usize,
    /// Autopilot flavour for this vehicle.
    pub flavour: Option<Flavour>,
    /// Home of this vehicle (instead of the spaced default).
    pub home: Option<HomeConfig>,
    /// Address this vehicle's PX4 links send to first, instead of `ports.remote` (each
    /// companion computer on a host of its own).
    pub remote: Option<IpAddr>,
}

/// `[signing]`: MAVLink 2 message signing ([`crate::signing`]). Without a key a vehicle
/// accepts anything until a SETUP_SIGNING sets one.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SigningConfig {
    /// Key files (32 bytes, or 64 hex digits; readable by their owner only, mode 0600):
    /// none = signing off, one = every vehicle's key, or one per vehicle in index order.
    pub key_files: Vec<std::path::PathBuf>,
}

impl SigningConfig {
    /// Reads the key of each of `vehicles` vehicles (`None` = signing off); the error names
    /// the field and the file.
    pub fn load_keys(&self, vehicles: usize) -> Result<Vec<Option<[u8; 32]>>, SimError> {
        let read = |i: usize, p: &Path| {
            crate::signing::read_key_file(p)
                .map(Some)
                .map_err(|e| SimError::Config(format!("signing.key_files[{i}]: {e}")))
        };
        match self.key_files.as_slice() {
            [] => Ok(vec![None; vehicles]),
            [one] => Ok(vec![read(0, one)?; vehicles]),
            many => many.iter().enumerate().map(|(i, p)| read(i, p)).collect(),
        }
    }
}

/// The whole simulator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Number of vehicles.
    pub vehicles: usize,
    /// Flavour of every vehicle without an override.
    pub flavour: Flavour,
    /// Home of vehicle 0; others are placed `spacing_m` apart towards the east.
    pub home: HomeConfig,
    /// East spacing of vehicle homes, m.
    pub spacing_m: f64,
    /// Real-time speed-up factor for the socket runner (1 = real time), in [0.01, 1000].
    pub speedup: f64,
    /// Physics rate, Hz (the step is rounded to whole milliseconds).
    pub physics_hz: f64,
    /// Seed of every random process (wind gusts, GPS noise); vehicle i uses seed + i.
    pub seed: u64,
    pub limits: LimitsConfig,
    pub wind: WindConfig,
    pub battery: BatteryConfig,
    pub gps: GpsConfig,
    pub estimator: EstimatorConfig,
    pub telemetry: TelemetryRates,
    pub ports: PortsConfig,
    /// Per-vehicle overrides.
    pub overrides: Vec<VehicleOverride>,
    pub signing: SigningConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            vehicles: 1,
            flavour: Flavour::Px4,
            home: HomeConfig::default(),
            spacing_m: 5.0,
            speedup: 1.0,
            physics_hz: 50.0,
            seed: 1,
            limits: LimitsConfig::default(),
            wind: WindConfig::default(),
            battery: BatteryConfig::default(),
            gps: GpsConfig::default(),
            estimator: EstimatorConfig::default(),
            telemetry: TelemetryRates::default(),
            ports: PortsConfig::default(),
            overrides: Vec::new(),
            signing: SigningConfig::default(),
        }
    }
}

fn positive(field: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(SimError::Config(format!(
            "{field} must be a positive number, got {v}"
        )))
    }
}

fn non_negative(field: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(SimError::Config(format!("{field} must be >= 0, got {v}")))
    }
}

fn check_home(field: &str, h: &HomeConfig) -> Result<(), SimError> {
    if !h.geo().is_valid() {
        return Err(SimError::Config(format!(
            "{field} is not a valid WGS84 position: {h:?}"
        )));
    }
    Ok(())
}

impl SimConfig {
    /// Reads and validates a TOML file.
    pub fn from_toml_file(path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| SimError::Config(format!("cannot read {}: {e}", path.display())))?;
        Self::from_toml_str(&text).map_err(|e| SimError::Config(format!("{}: {e}", path.display())))
    }

    pub fn from_toml_str(text: &str) -> Result<Self, SimError> {
        let cfg: SimConfig = toml::from_str(text).map_err(|e| SimError::Config(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every field; the error names the offending one.
    pub fn validate(&self) -> Result<(), SimError> {
        if self.vehicles == 0 || self.vehicles > 250 {
            return Err(SimError::Config(format!(
                "vehicles must be in 1..=250, got {}",
                self.vehicles
            )));
        }
        check_home("home", &self.home)?;
        non_negative("spacing_m", self.spacing_m)?;
        positive("speedup", self.speedup)?;
        positive("physics_hz", self.physics_hz)?;
        if self.physics_hz > 1000.0 {
            return Err(SimError::Config(format!(
                "physics_hz must be <= 1000, got {}",
                self.physics_hz
            )));
        }
        let l = &self.limits;
        positive("limits.max_horizontal_mps", l.max_horizontal_mps)?;
        positive("limits.max_climb_mps", l.max_climb_mps)?;
        positive("limits.max_descent_mps", l.max_descent_mps)?;
        positive("limits.max_accel_mps2", l.max_accel_mps2)?;
        positive("limits.max_yaw_rate_dps", l.max_yaw_rate_dps)?;
        non_negative("wind.speed_mps", self.wind.speed_mps)?;
        if !self.wind.from_deg.is_finite() {
            return Err(SimError::Config("wind.from_deg must be finite".into()));
        }
        non_negative("wind.gust_std_mps", self.wind.gust_std_mps)?;
        positive("wind.gust_tau_s", self.wind.gust_tau_s)?;
        let b = &self.battery;
        positive("battery.capacity_wh", b.capacity_wh)?;
        if b.cells == 0 {
            return Err(SimError::Config("battery.cells must be >= 1".into()));
        }
        non_negative("battery.internal_resistance_ohm", b.internal_resistance_ohm)?;
        positive("battery.hover_w", b.hover_w)?;
        non_negative("battery.speed_coeff_w_per_mps2", b.speed_coeff_w_per_mps2)?;
        positive("battery.mass_kg", b.mass_kg)?;
        positive("battery.climb_efficiency", b.climb_efficiency)?;
        non_negative("battery.avionics_w", b.avionics_w)?;
        non_negative("battery.ground_idle_w", b.ground_idle_w)?;
        non_negative("gps.noise_std_m", self.gps.noise_std_m)?;
        for (i, d) in self.gps.dropouts.iter().enumerate() {
            non_negative(&format!("gps.dropouts[{i}].start_s"), d.start_s)?;
            positive(&format!("gps.dropouts[{i}].duration_s"), d.duration_s)?;
        }
        non_negative("estimator.px4_gps_align_s", self.estimator.px4_gps_align_s)?;
        non_negative(
            "estimator.ardupilot_gps_align_s",
            self.estimator.ardupilot_gps_align_s,
        )?;
        // Upper bounds (issue 18): the alignment times become `Duration`s (1e300 s panicked
        // there); a speed-up of 1e300 stepped the physics towards the end of time.
        for (field, v, lo, hi, unit) in [
            (
                "estimator.px4_gps_align_s",
                self.estimator.px4_gps_align_s,
                0.0,
                3600.0,
                "s",
            ),
            (
                "estimator.ardupilot_gps_align_s",
                self.estimator.ardupilot_gps_align_s,
                0.0,
                3600.0,
                "s",
            ),
            ("speedup", self.speedup, 0.01, 1000.0, "times real time"),
        ] {
            cairn_proto::time::check_range(v, lo, hi, unit)
                .map_err(|r| SimError::Config(format!("{field}: {r}")))?;
        }
        let t = &self.telemetry;
        for (name, v) in [
            ("heartbeat_hz", t.heartbeat_hz),
            ("sys_status_hz", t.sys_status_hz),
            ("global_position_int_hz", t.global_position_int_hz),
            ("local_position_ned_hz", t.local_position_ned_hz),
            ("attitude_hz", t.attitude_hz),
            ("gps_raw_int_hz", t.gps_raw_int_hz),
            ("battery_status_hz", t.battery_status_hz),
            ("extended_sys_state_hz", t.extended_sys_state_hz),
            ("home_position_hz", t.home_position_hz),
            ("system_time_hz", t.system_time_hz),
            ("mission_current_hz", t.mission_current_hz),
            ("vfr_hud_hz", t.vfr_hud_hz),
            ("estimator_status_hz", t.estimator_status_hz),
        ] {
            non_negative(&format!("telemetry.{name}"), v)?;
            if v > 1000.0 {
                return Err(SimError::Config(format!(
                    "telemetry.{name} must be <= 1000 Hz, got {v}"
                )));
            }
        }
        let p = &self.ports;
        let n = self.vehicles as u32;
        let o = u32::from(p.port_offset);
        let top = |base: u16, stride: u32| u32::from(base) + stride * (n - 1) + o;
        for (name, base, stride) in [
            ("ports.px4_local_base", p.px4_local_base, 1),
            ("ports.px4_remote_base", p.px4_remote_base, 1),
            ("ports.px4_gcs_local_base", p.px4_gcs_local_base, 1),
            ("ports.px4_gcs_remote_port", p.px4_gcs_remote_port, 0),
            (
                "ports.ardupilot_tcp_base",
                p.ardupilot_tcp_base,
                u32::from(p.ardupilot_tcp_stride),
            ),
        ] {
            if top(base, stride) > 65535 {
                return Err(SimError::Config(format!(
                    "{name} + port_offset puts vehicle {} beyond port 65535",
                    n - 1
                )));
            }
        }
        let keys = self.signing.key_files.len();
        if keys > 1 && keys != self.vehicles {
            return Err(SimError::Config(format!(
                "signing.key_files has {keys} files for {} vehicles (give one for all, or one \
                 per vehicle)",
                self.vehicles
            )));
        }
        for (k, ov) in self.overrides.iter().enumerate() {
            if ov.index >= self.vehicles {
                return Err(SimError::Config(format!(
                    "overrides[{k}].index is {} but there are only {} vehicles",
                    ov.index, self.vehicles
                )));
            }
            if let Some(h) = &ov.home {
                check_home(&format!("overrides[{k}].home"), h)?;
            }
        }
        Ok(())
    }

    /// Flavour of vehicle `i`.
    pub fn flavour_of(&self, i: usize) -> Flavour {
        self.overrides
            .iter()
            .rev()
            .find(|o| o.index == i)
            .and_then(|o| o.flavour)
            .unwrap_or(self.flavour)
    }

    /// Address vehicle `i`'s PX4 links send to first: an override, or `ports.remote`.
    pub fn remote_of(&self, i: usize) -> IpAddr {
        self.overrides
            .iter()
            .rev()
            .find(|o| o.index == i)
            .and_then(|o| o.remote)
            .unwrap_or(self.ports.remote)
    }

    /// Home of vehicle `i`: an override, or `spacing_m * i` east of `home`.
    pub fn home_of(&self, i: usize) -> GeoPoint {
        if let Some(h) = self
            .overrides
            .iter()
            .rev()
            .find(|o| o.index == i)
            .and_then(|o| o.home)
        {
            return h.geo();
        }
        let h = self.home.geo();
        if i == 0 || self.spacing_m == 0.0 {
            return h;
        }
        let p = h.latlon().destination(90.0, self.spacing_m * i as f64);
        GeoPoint::new(p.lat, p.lon, h.alt_amsl_m, 0.0)
    }

    /// Physics step in whole milliseconds (at least 1).
    pub fn physics_step_ms(&self) -> u64 {
        ((1000.0 / self.physics_hz).round() as u64).max(1)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_example_file_is_valid() {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sim.example.toml");
        let c = SimConfig::from_toml_file(&p).unwrap();
        assert_eq!(c.vehicles, 4);
        assert_eq!(c.flavour_of(3), Flavour::ArduPilot);
        assert_eq!(c.gps.dropouts.len(), 1);
    }

    #[test]
    fn flavours_parse_by_name_and_alias() {
        assert_eq!("PX4".parse::<Flavour>(), Ok(Flavour::Px4));
        assert_eq!("apm".parse::<Flavour>(), Ok(Flavour::ArduPilot));
        assert_eq!(
            "Betaflight".parse::<Flavour>().unwrap_err().to_string(),
            "unknown flavour 'betaflight' (expected px4 or ardupilot)"
        );
    }

    #[test]
    fn empty_toml_is_the_default() {
        let c = SimConfig::from_toml_str("").unwrap();
        assert_eq!(c, SimConfig::default());
    }

    #[test]
    fn toml_round_trip_and_overrides() {
        let text = r#"
            vehicles = 3
            flavour = "ardupilot"
            [home]
            lat = 47.0
            lon = 8.0
            alt_amsl_m = 500.0
            [wind]
            speed_mps = 4.0
            [[overrides]]
            index = 1
            flavour = "px4"
        "#;
        let c = SimConfig::from_toml_str(text).unwrap();
        assert_eq!(c.flavour_of(0), Flavour::ArduPilot);
        assert_eq!(c.flavour_of(1), Flavour::Px4);
        let d = c.home_of(2).distance_m(&c.home_of(0));
        assert!((d - 10.0).abs() < 0.01, "{d}");
        let back: SimConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn errors_name_the_field() {
        let e = SimConfig::from_toml_str("[battery]\ncapacity_wh = -1.0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("battery.capacity_wh"), "{e}");
        let e = SimConfig::from_toml_str("[limits]\nmax_speed = 3.0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_speed"), "{e}");
        let e = SimConfig::from_toml_str("vehicles = 2\n[[overrides]]\nindex = 5")
            .unwrap_err()
            .to_string();
        assert!(e.contains("overrides[0].index"), "{e}");
        let e = SimConfig::from_toml_str("vehicles = 3\n[ports]\nport_offset = 65000")
            .unwrap_err()
            .to_string();
        assert!(e.contains("port_offset"), "{e}");
    }

    /// Issue 18: `estimator.*_gps_align_s = 1e300` passed and the vehicle's
    /// `Duration::from_secs_f64` panicked; a speed-up of 1e300 passed too.
    #[test]
    fn periods_and_speedup_out_of_range_are_refused_naming_field_and_range() {
        for (text, want) in [
            (
                "[estimator]\npx4_gps_align_s = 1e300",
                "estimator.px4_gps_align_s: 1e300 is outside [0, 3600] s",
            ),
            (
                "[estimator]\nardupilot_gps_align_s = 3601.0",
                "estimator.ardupilot_gps_align_s: 3601.0 is outside [0, 3600] s",
            ),
            (
                "speedup = 1e300",
                "speedup: 1e300 is outside [0.01, 1000] times real time",
            ),
        ] {
            let e = SimConfig::from_toml_str(text).unwrap_err().to_string();
            assert!(e.contains(want), "{text}: {e}");
        }
        assert!(SimConfig::from_toml_str("speedup = 20.0").is_ok());
    }
}
