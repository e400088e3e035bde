//! Sans-IO hexacopter point-mass model: kinematic limits, wind (steady + seeded gusts),
//! battery energy and voltage, GPS noise and dropout. Time is an input (`step(dt)`).
//!
//! Frame: ENU metres relative to the vehicle's home (the autopilot converts to NED / WGS84).
//! The position controller commands an *air-relative* velocity that compensates its wind
//! estimate (a low-pass of the true wind), so steady wind is rejected while gusts push the
//! vehicle off its track, and wind stronger than the airspeed limit makes it drift.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{BatteryConfig, GpsConfig, GpsDropout, LimitsConfig, WindConfig};

const GRAVITY: f64 = 9.80665;

/// 3-vector helper (ENU components).
pub type V3 = [f64; 3];

fn norm2(v: [f64; 2]) -> f64 {
    v[0].hypot(v[1])
}

/// What the autopilot asks of the airframe for one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Guidance {
    /// Motors off (disarmed) or idling on the ground.
    Idle,
    /// Fly to `target` (ENU) with horizontal speed at most `speed`, vertical speed at most
    /// `up` / `down`, and hold there.
    Position {
        target: V3,
        speed: f64,
        up: f64,
        down: f64,
        yaw: Option<f64>,
    },
    /// Follow a velocity (ENU, m/s); yaw rate rad/s.
    Velocity { vel: V3, yaw_rate: f64 },
    /// Descend at `speed` m/s holding the horizontal position `xy`.
    Land { xy: [f64; 2], speed: f64 },
}

/// Wind: steady vector plus a seeded first-order Gauss-Markov gust process.
#[derive(Debug, Clone)]
pub struct Wind {
    steady: V3,
    gust_std: f64,
    gust_tau: f64,
    gust: V3,
    rng: ChaCha8Rng,
}

impl Wind {
    pub fn new(cfg: &WindConfig, seed: u64) -> Self {
        let dir = cfg.from_deg.to_radians();
        // Wind *from* `from_deg` blows towards the opposite bearing.
        let steady = [-cfg.speed_mps * dir.sin(), -cfg.speed_mps * dir.cos(), 0.0];
        Self {
            steady,
            gust_std: cfg.gust_std_mps.max(0.0),
            gust_tau: cfg.gust_tau_s.max(0.1),
            gust: [0.0; 3],
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5749_4e44),
        }
    }

    /// Sets the steady wind (ENU m/s), e.g. from a test harness.
    pub fn set_steady(&mut self, v: V3) {
        self.steady = v;
    }

    pub fn step(&mut self, dt: f64) {
        if self.gust_std <= 0.0 {
            return;
        }
        // Exact discretisation of an Ornstein-Uhlenbeck process.
        let a = (-dt / self.gust_tau).exp();
        let s = self.gust_std * (1.0 - a * a).sqrt();
        for (i, g) in self.gust.iter_mut().enumerate() {
            let scale = if i == 2 { 0.3 } else { 1.0 };
            *g = a * *g + s * scale * gaussian(&mut self.rng);
        }
    }

    pub fn current(&self) -> V3 {
        [
            self.steady[0] + self.gust[0],
            self.steady[1] + self.gust[1],
            self.gust[2],
        ]
    }
}

/// Standard normal sample (Box-Muller), so no extra distribution crate is needed. The one
/// Gaussian sampler of the simulator (sensor noise, gusts, camera position error).
pub fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-12);
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Battery: energy bookkeeping in Wh with a LiPo open-circuit voltage curve and sag.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Battery {
    pub cfg: BatteryConfig,
    /// Energy drawn so far, Wh.
    pub used_wh: f64,
    /// Last electrical power, W.
    pub power_w: f64,
    /// Last current, A.
    pub current_a: f64,
}

/// Per-cell LiPo open-circuit voltage against state of charge (fraction).
const OCV_CURVE: [(f64, f64); 9] = [
    (0.0, 3.27),
    (0.05, 3.50),
    (0.10, 3.60),
    (0.20, 3.70),
    (0.40, 3.80),
    (0.60, 3.90),
    (0.80, 4.03),
    (0.95, 4.15),
    (1.0, 4.20),
];

impl Battery {
    pub fn new(cfg: BatteryConfig) -> Self {
        Self {
            cfg,
            used_wh: 0.0,
            power_w: 0.0,
            current_a: 0.0,
        }
    }

    /// Remaining fraction of capacity in [0, 1].
    pub fn remaining(&self) -> f64 {
        if self.cfg.capacity_wh <= 0.0 {
            return 0.0;
        }
        (1.0 - self.used_wh / self.cfg.capacity_wh).clamp(0.0, 1.0)
    }

    pub fn open_circuit_voltage(&self) -> f64 {
        let soc = self.remaining();
        let mut cell = OCV_CURVE[0].1;
        for w in OCV_CURVE.windows(2) {
            let ((s0, v0), (s1, v1)) = (w[0], w[1]);
            if soc >= s0 && soc <= s1 {
                cell = v0 + (v1 - v0) * (soc - s0) / (s1 - s0);
                break;
            }
        }
        cell * f64::from(self.cfg.cells)
    }

    /// Terminal voltage under the present load.
    pub fn voltage(&self) -> f64 {
        (self.open_circuit_voltage() - self.current_a * self.cfg.internal_resistance_ohm).max(0.0)
    }

    /// Electrical power for a flight condition (W): hover power plus a parasitic term growing
    /// with airspeed squared plus climb power; avionics only when the motors are off.
    pub fn power_for(&self, motors_on: bool, airspeed: f64, climb_rate: f64) -> f64 {
        if !motors_on {
            return self.cfg.avionics_w;
        }
        let climb = if climb_rate > 0.0 {
            self.cfg.mass_kg * GRAVITY * climb_rate / self.cfg.climb_efficiency
        } else {
            // Descending recovers little; props still carry the weight.
            0.25 * self.cfg.mass_kg * GRAVITY * climb_rate / self.cfg.climb_efficiency
        };
        (self.cfg.hover_w
            + self.cfg.speed_coeff_w_per_mps2 * airspeed * airspeed
            + climb
            + self.cfg.avionics_w)
            .max(self.cfg.avionics_w)
    }

    pub fn step(&mut self, dt: f64, power_w: f64) {
        self.power_w = power_w;
        let v = self.open_circuit_voltage().max(1.0);
        self.current_a = power_w / v;
        self.used_wh += power_w * dt / 3600.0;
    }
}

/// GPS receiver: noise on position and dropout windows (seconds since sim start).
#[derive(Debug, Clone)]
pub struct Gps {
    cfg: GpsConfig,
    rng: ChaCha8Rng,
    /// Forced outage from a harness, in addition to the configured windows.
    pub forced_outage: bool,
    noise: V3,
}

impl Gps {
    pub fn new(cfg: GpsConfig, seed: u64) -> Self {
        Self {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x4750_5300),
            forced_outage: false,
            noise: [0.0; 3],
        }
    }

    /// A 3-D fix (what the estimator takes).
    pub fn has_fix(&self, t_s: f64) -> bool {
        !self.forced_outage
            && !self
                .cfg
                .dropouts
                .iter()
                .any(|d| t_s >= d.start_s && t_s < d.start_s + d.duration_s)
    }

    /// Only a degraded 2-D fix (a `degraded` dropout window, no full outage at `t_s`).
    pub fn degraded(&self, t_s: f64) -> bool {
        let active = |d: &&GpsDropout| t_s >= d.start_s && t_s < d.start_s + d.duration_s;
        !self.forced_outage
            && self.cfg.dropouts.iter().filter(active).all(|d| d.degraded)
            && self.cfg.dropouts.iter().any(|d| active(&d))
    }

    pub fn satellites(&self, t_s: f64) -> u8 {
        if self.has_fix(t_s) {
            self.cfg.satellites
        } else if self.degraded(t_s) {
            4
        } else {
            0
        }
    }

    /// Horizontal error, m (10 m on a degraded fix).
    pub fn eph_m(&self, t_s: f64) -> f64 {
        if self.degraded(t_s) {
            10.0
        } else {
            self.cfg.noise_std_m.max(0.3)
        }
    }

    /// Draws new noise (slowly varying, like a real receiver's random walk around truth).
    pub fn step(&mut self, dt: f64) {
        let sd = self.cfg.noise_std_m;
        if sd <= 0.0 {
            return;
        }
        let a = (-dt / 5.0f64).exp();
        let s = sd * (1.0 - a * a).sqrt();
        for (i, n) in self.noise.iter_mut().enumerate() {
            let scale = if i == 2 { 1.5 } else { 1.0 };
            *n = a * *n + s * scale * gaussian(&mut self.rng);
        }
    }

    /// Measured position for a true ENU position.
    pub fn measure(&self, truth: V3) -> V3 {
        [
            truth[0] + self.noise[0],
            truth[1] + self.noise[1],
            truth[2] + self.noise[2],
        ]
    }
}

/// The point-mass hexacopter.
#[derive(Debug, Clone)]
pub struct Multicopter {
    pub limits: LimitsConfig,
    /// True position, ENU metres from home; `u` is height above home ground.
    pub pos: V3,
    /// True ground velocity, ENU m/s.
    pub vel: V3,
    /// Commanded air-relative velocity (the controller's state), ENU m/s.
    air_vel: V3,
    /// Heading, radians clockwise from north.
    pub yaw: f64,
    pub yaw_rate: f64,
    pub on_ground: bool,
    pub motors_on: bool,
    pub wind: Wind,
    wind_est: V3,
    pub battery: Battery,
    pub gps: Gps,
    /// Last horizontal acceleration magnitude (m/s²), for tests and ATTITUDE tilt.
    pub accel: V3,
}

impl Multicopter {
    pub fn new(limits: LimitsConfig, wind: Wind, battery: Battery, gps: Gps) -> Self {
        Self {
            limits,
            pos: [0.0; 3],
            vel: [0.0; 3],
            air_vel: [0.0; 3],
            yaw: 0.0,
            yaw_rate: 0.0,
            on_ground: true,
            motors_on: false,
            wind,
            wind_est: [0.0; 3],
            battery,
            gps,
            accel: [0.0; 3],
        }
    }

    /// Airspeed magnitude (horizontal), m/s.
    pub fn airspeed(&self) -> f64 {
        norm2([self.air_vel[0], self.air_vel[1]])
    }

    /// Ground speed (horizontal), m/s.
    pub fn groundspeed(&self) -> f64 {
        norm2([self.vel[0], self.vel[1]])
    }

    /// Desired ground velocity for a guidance input.
    fn desired_velocity(&self, g: &Guidance) -> (V3, Option<f64>, f64) {
        let l = &self.limits;
        match *g {
            Guidance::Idle => ([0.0; 3], None, 0.0),
            Guidance::Position {
                target,
                speed,
                up,
                down,
                yaw,
            } => {
                let d = [target[0] - self.pos[0], target[1] - self.pos[1]];
                let dist = norm2(d);
                // Braking curve v = sqrt(2 a d) so we arrive without overshoot.
                let vmax = speed.min(l.max_horizontal_mps).max(0.0);
                let v = vmax
                    .min((2.0 * l.max_accel_mps2 * 0.8 * dist).sqrt())
                    .min(dist * 2.0);
                let h = if dist > 1e-6 {
                    [d[0] / dist * v, d[1] / dist * v]
                } else {
                    [0.0, 0.0]
                };
                let dz = target[2] - self.pos[2];
                let vz = dz.clamp(
                    -down.clamp(0.0, l.max_descent_mps),
                    up.clamp(0.0, l.max_climb_mps),
                );
                let yaw = yaw.or(if dist > 2.0 {
                    Some(d[0].atan2(d[1]))
                } else {
                    None
                });
                ([h[0], h[1], vz], yaw, 0.0)
            }
            Guidance::Velocity { vel, yaw_rate } => (vel, None, yaw_rate),
            Guidance::Land { xy, speed } => {
                let d = [xy[0] - self.pos[0], xy[1] - self.pos[1]];
                let h = [d[0].clamp(-2.0, 2.0), d[1].clamp(-2.0, 2.0)];
                (
                    [h[0], h[1], -speed.clamp(0.0, l.max_descent_mps)],
                    None,
                    0.0,
                )
            }
        }
    }

    /// Advances the model by `dt` seconds under `guidance`.
    pub fn step(&mut self, dt: f64, guidance: &Guidance) {
        if dt.is_nan() || dt <= 0.0 {
            return;
        }
        self.wind.step(dt);
        self.gps.step(dt);
        let wind = self.wind.current();
        self.motors_on = !matches!(guidance, Guidance::Idle);
        if !self.motors_on || (self.on_ground && !self.wants_climb(guidance)) {
            // On the ground the vehicle sits still; wind does not move it.
            self.vel = [0.0; 3];
            self.air_vel = [0.0; 3];
            self.accel = [0.0; 3];
            self.wind_est = wind;
            self.pos[2] = self.pos[2].max(0.0);
            let p = if self.motors_on {
                self.battery.cfg.ground_idle_w
            } else {
                self.battery.cfg.avionics_w
            };
            self.battery.step(dt, p);
            return;
        }
        self.on_ground = false;
        let l = self.limits.clone();
        let (mut want, yaw_target, yaw_rate_cmd) = self.desired_velocity(guidance);
        // Clamp the desired ground velocity to the kinematic limits.
        let h = norm2([want[0], want[1]]);
        if h > l.max_horizontal_mps {
            want[0] *= l.max_horizontal_mps / h;
            want[1] *= l.max_horizontal_mps / h;
        }
        want[2] = want[2].clamp(-l.max_descent_mps, l.max_climb_mps);
        // Wind estimate lags the true wind (time constant 2 s).
        let k = 1.0 - (-dt / 2.0f64).exp();
        for (est, w) in self.wind_est.iter_mut().zip(wind) {
            *est += k * (w - *est);
        }
        // Air-relative velocity the controller wants, limited in airspeed and acceleration.
        let mut air_want = [
            want[0] - self.wind_est[0],
            want[1] - self.wind_est[1],
            want[2],
        ];
        let ah = norm2([air_want[0], air_want[1]]);
        if ah > l.max_horizontal_mps {
            air_want[0] *= l.max_horizontal_mps / ah;
            air_want[1] *= l.max_horizontal_mps / ah;
        }
        let dv = [
            air_want[0] - self.air_vel[0],
            air_want[1] - self.air_vel[1],
            air_want[2] - self.air_vel[2],
        ];
        let dvh = norm2([dv[0], dv[1]]);
        let max_dv = l.max_accel_mps2 * dt;
        let sh = if dvh > max_dv { max_dv / dvh } else { 1.0 };
        let max_dvz = l.max_accel_mps2 * dt;
        let old_air = self.air_vel;
        self.air_vel[0] += dv[0] * sh;
        self.air_vel[1] += dv[1] * sh;
        self.air_vel[2] += dv[2].clamp(-max_dvz, max_dvz);
        self.accel = [
            (self.air_vel[0] - old_air[0]) / dt,
            (self.air_vel[1] - old_air[1]) / dt,
            (self.air_vel[2] - old_air[2]) / dt,
        ];
        // Ground velocity is air velocity plus the wind actually blowing.
        self.vel = [
            self.air_vel[0] + wind[0],
            self.air_vel[1] + wind[1],
            self.air_vel[2],
        ];
        for (p, v) in self.pos.iter_mut().zip(self.vel) {
            *p += v * dt;
        }
        if self.pos[2] <= 0.0 && self.vel[2] <= 0.0 {
            self.pos[2] = 0.0;
            self.on_ground = true;
            self.vel = [0.0; 3];
            self.air_vel = [0.0; 3];
        }
        // Yaw: rate-limited towards a target, or a commanded rate.
        let max_yr = l.max_yaw_rate_dps.to_radians();
        self.yaw_rate = match yaw_target {
            Some(t) => {
                let err = wrap_pi(t - self.yaw);
                (err / dt).clamp(-max_yr, max_yr)
            }
            None => yaw_rate_cmd.clamp(-max_yr, max_yr),
        };
        self.yaw = wrap_2pi(self.yaw + self.yaw_rate * dt);
        let p = self
            .battery
            .power_for(true, self.airspeed(), self.air_vel[2]);
        self.battery.step(dt, p);
    }

    fn wants_climb(&self, g: &Guidance) -> bool {
        match *g {
            Guidance::Position { target, .. } => target[2] > self.pos[2] + 0.05,
            Guidance::Velocity { vel, .. } => vel[2] > 0.0,
            _ => false,
        }
    }

    /// Roll and pitch (radians) a real multicopter would show for the current acceleration
    /// and air-relative velocity (drag balance), for ATTITUDE messages.
    pub fn tilt(&self) -> (f64, f64) {
        let drag = 0.02;
        let ax = self.accel[0] + drag * self.air_vel[0] * self.airspeed();
        let ay = self.accel[1] + drag * self.air_vel[1] * self.airspeed();
        let (s, c) = self.yaw.sin_cos();
        // Body forward (north rotated by yaw) and right components.
        let fwd = ay * c + ax * s;
        let right = ax * c - ay * s;
        ((right / GRAVITY).atan(), -(fwd / GRAVITY).atan())
    }
}

pub fn wrap_pi(a: f64) -> f64 {
    let mut x = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if x < -std::f64::consts::PI {
        x += std::f64::consts::TAU;
    }
    x
}

pub fn wrap_2pi(a: f64) -> f64 {
    a.rem_euclid(std::f64::consts::TAU)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::config::SimConfig;

    fn model(wind: WindConfig) -> Multicopter {
        let c = SimConfig::default();
        Multicopter::new(
            c.limits.clone(),
            Wind::new(&wind, 1),
            Battery::new(c.battery.clone()),
            Gps::new(c.gps.clone(), 1),
        )
    }

    fn calm() -> WindConfig {
        WindConfig {
            speed_mps: 0.0,
            from_deg: 0.0,
            gust_std_mps: 0.0,
            gust_tau_s: 3.0,
        }
    }

    #[test]
    fn limits_are_respected_on_a_long_dash() {
        let mut m = model(calm());
        let g = Guidance::Position {
            target: [2000.0, 1000.0, 120.0],
            speed: 50.0,
            up: 9.0,
            down: 9.0,
            yaw: None,
        };
        let dt = 0.02;
        let mut max_h: f64 = 0.0;
        let mut max_up: f64 = 0.0;
        let mut last = m.vel;
        for _ in 0..(120.0 / dt) as usize {
            m.step(dt, &g);
            max_h = max_h.max(m.groundspeed());
            max_up = max_up.max(m.vel[2]);
            let acc = norm2([(m.vel[0] - last[0]) / dt, (m.vel[1] - last[1]) / dt]);
            assert!(acc <= 3.0 + 1e-6, "horizontal accel {acc}");
            assert!(m.yaw_rate.abs() <= 60f64.to_radians() + 1e-9);
            last = m.vel;
        }
        assert!(
            max_h <= 12.0 + 1e-9 && max_h > 11.9,
            "max horizontal {max_h}"
        );
        assert!(max_up <= 3.0 + 1e-9 && max_up > 2.9, "max climb {max_up}");
        // Descend: never faster than 1.5 m/s.
        let g = Guidance::Position {
            target: [m.pos[0], m.pos[1], 10.0],
            speed: 5.0,
            up: 9.0,
            down: 9.0,
            yaw: None,
        };
        let mut max_dn: f64 = 0.0;
        for _ in 0..5000 {
            m.step(dt, &g);
            max_dn = max_dn.max(-m.vel[2]);
        }
        assert!(max_dn <= 1.5 + 1e-9 && max_dn > 1.4, "max descent {max_dn}");
        assert!((m.pos[2] - 10.0).abs() < 0.5);
    }

    #[test]
    fn arrives_at_target_without_overshoot() {
        let mut m = model(calm());
        m.on_ground = false;
        m.pos = [0.0, 0.0, 30.0];
        let g = Guidance::Position {
            target: [0.0, 300.0, 30.0],
            speed: 12.0,
            up: 9.0,
            down: 9.0,
            yaw: None,
        };
        let mut max_n: f64 = 0.0;
        for _ in 0..3000 {
            m.step(0.02, &g);
            max_n = max_n.max(m.pos[1]);
        }
        assert!((m.pos[1] - 300.0).abs() < 0.5, "{:?}", m.pos);
        assert!(max_n < 301.0, "overshoot to {max_n}");
    }

    #[test]
    fn battery_drains_as_modelled_in_hover() {
        let mut m = model(calm());
        let g = Guidance::Position {
            target: [0.0, 0.0, 20.0],
            speed: 5.0,
            up: 9.0,
            down: 9.0,
            yaw: None,
        };
        let dt = 0.02;
        for _ in 0..(20.0 / dt) as usize {
            m.step(dt, &g);
        }
        let before = m.battery.used_wh;
        let steps = (600.0 / dt) as usize;
        for _ in 0..steps {
            m.step(dt, &g);
        }
        let cfg = &m.battery.cfg;
        let expect = (cfg.hover_w + cfg.avionics_w) * 600.0 / 3600.0;
        let used = m.battery.used_wh - before;
        assert!(
            (used - expect).abs() / expect < 0.01,
            "used {used} Wh, expected {expect} Wh"
        );
        // Endurance of the default craft: 40-60 min hover.
        let endurance_min = cfg.capacity_wh / (cfg.hover_w + cfg.avionics_w) * 60.0;
        assert!((40.0..=60.0).contains(&endurance_min), "{endurance_min}");
        // Voltage falls as charge is used and under load.
        let v_mid = m.battery.voltage();
        m.battery.used_wh = cfg.capacity_wh * 0.9;
        assert!(m.battery.voltage() < v_mid);
        assert!((m.battery.remaining() - 0.1).abs() < 1e-9);
    }

    #[test]
    fn cruise_costs_more_than_hover() {
        let m = model(calm());
        assert!(m.battery.power_for(true, 12.0, 0.0) > m.battery.power_for(true, 0.0, 0.0));
        assert!(m.battery.power_for(true, 0.0, 3.0) > m.battery.power_for(true, 0.0, 0.0));
        assert!(m.battery.power_for(false, 0.0, 0.0) < 50.0);
    }

    #[test]
    fn steady_wind_is_rejected_but_overpowering_wind_drifts() {
        // 6 m/s from the west: the hold stays put.
        let mut m = model(WindConfig {
            speed_mps: 6.0,
            from_deg: 270.0,
            gust_std_mps: 0.0,
            gust_tau_s: 3.0,
        });
        let g = Guidance::Position {
            target: [0.0, 0.0, 30.0],
            speed: 5.0,
            up: 9.0,
            down: 9.0,
            yaw: None,
        };
        for _ in 0..6000 {
            m.step(0.02, &g);
        }
        assert!(norm2([m.pos[0], m.pos[1]]) < 1.0, "{:?}", m.pos);
        // 16 m/s exceeds the 12 m/s airspeed limit: drift east at about 4 m/s.
        m.wind.set_steady([16.0, 0.0, 0.0]);
        let e0 = m.pos[0];
        for _ in 0..1500 {
            m.step(0.02, &g);
        }
        let drift = (m.pos[0] - e0) / 30.0;
        assert!(drift > 2.5 && drift < 4.5, "drift {drift} m/s");
    }

    #[test]
    fn gusts_are_seeded_and_move_the_vehicle() {
        let w = WindConfig {
            speed_mps: 3.0,
            from_deg: 0.0,
            gust_std_mps: 2.0,
            gust_tau_s: 2.0,
        };
        let run = || {
            let mut m = model(w.clone());
            let g = Guidance::Position {
                target: [0.0, 0.0, 30.0],
                speed: 5.0,
                up: 9.0,
                down: 9.0,
                yaw: None,
            };
            let mut max_err: f64 = 0.0;
            for i in 0..6000 {
                m.step(0.02, &g);
                if i > 1000 {
                    max_err = max_err.max(norm2([m.pos[0], m.pos[1]]));
                }
            }
            (m.pos, max_err)
        };
        let (a, err) = run();
        let (b, _) = run();
        assert_eq!(a, b, "same seed, same trajectory");
        assert!(err > 0.05 && err < 15.0, "gust position error {err}");
    }

    #[test]
    fn gps_dropout_windows_and_noise() {
        let mut cfg = SimConfig::default().gps;
        cfg.dropouts = vec![
            GpsDropout {
                start_s: 10.0,
                duration_s: 5.0,
                degraded: false,
            },
            GpsDropout {
                start_s: 20.0,
                duration_s: 5.0,
                degraded: true,
            },
        ];
        cfg.noise_std_m = 1.0;
        let mut gps = Gps::new(cfg, 7);
        assert!(gps.has_fix(9.9) && !gps.has_fix(10.0) && !gps.has_fix(14.9) && gps.has_fix(15.0));
        // A degraded window: no 3-D fix, a 2-D one from 4 satellites with 10 m error.
        assert!(!gps.degraded(12.0) && !gps.has_fix(21.0) && gps.degraded(21.0));
        assert_eq!((gps.satellites(12.0), gps.satellites(21.0)), (0, 4));
        assert_eq!(gps.eph_m(21.0), 10.0);
        assert!(gps.has_fix(25.0) && !gps.degraded(25.0));
        let mut sq = 0.0;
        let n = 20000;
        for _ in 0..n {
            gps.step(0.1);
            let e = gps.measure([0.0; 3]);
            sq += e[0] * e[0];
        }
        let sd = (sq / n as f64).sqrt();
        assert!(sd > 0.6 && sd < 1.4, "gps noise sd {sd}");
    }
}
