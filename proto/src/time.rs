//! Mission time: the clock every core takes as input (DESIGN.md principle 2).

use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::{Add, Sub};
use std::time::{Duration, Instant};

/// Milliseconds since the mission clock's epoch (mission start). Virtual in the harness,
/// derived from a monotonic clock in deployed shells.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, Default,
)]
#[serde(transparent)]
pub struct MissionTime(pub u64);

impl MissionTime {
    pub const ZERO: MissionTime = MissionTime(0);

    pub const fn from_millis(ms: u64) -> Self {
        Self(ms)
    }
    pub fn from_secs_f64(s: f64) -> Self {
        Self((s.max(0.0) * 1000.0).round() as u64)
    }
    pub const fn as_millis(self) -> u64 {
        self.0
    }
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 / 1000.0
    }
    /// Time elapsed since `earlier`, zero if `earlier` is later.
    pub fn since(self, earlier: MissionTime) -> Duration {
        Duration::from_millis(self.0.saturating_sub(earlier.0))
    }
}

/// The longest period, timeout, hold or wait that a configuration file or a message may give,
/// s: one day. Every `*_s` field that becomes a [`Duration`] is checked against it (or a
/// tighter bound) when its file or message is validated, and every rate against its inverse.
pub const MAX_PERIOD_S: f64 = 86_400.0;

/// `s` seconds as a [`Duration`], never panicking: zero for NaN, negative or zero `s`,
/// [`Duration::MAX`] where `s` (infinity included) is beyond what a `Duration` holds.
/// (`Duration::from_secs_f64` panics on all of these.) The second line behind validation:
/// a validated value converts exactly.
pub fn secs(s: f64) -> Duration {
    if s > 0.0 {
        Duration::try_from_secs_f64(s).unwrap_or(Duration::MAX)
    } else {
        Duration::ZERO
    }
}

/// The period of a rate, `1 / hz` s, never panicking: [`Duration::MAX`] for a zero,
/// negative or NaN rate (never), and as [`secs`] otherwise (a rate so low that its period
/// is no `Duration` gives `Duration::MAX`).
pub fn period(hz: f64) -> Duration {
    if hz > 0.0 {
        secs(1.0 / hz)
    } else {
        Duration::MAX
    }
}

/// A value outside its accepted range (or not finite), from [`check_range`]; its text gives
/// the value and the range with its unit, e.g. `1e300 is outside [0.1, 3600] s`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
// `{:?}`: 1e300 as `1e300`, not 301 digits.
#[error("{value:?} is outside [{lo}, {hi}] {unit}")]
pub struct RangeError {
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
    /// `s`, `Hz`, `m`, ...
    pub unit: String,
}

/// `Err` unless `v` is finite and in `[lo, hi]`; the error gives the value and the
/// accepted range with its unit (`s`, `Hz`, `m`), for configuration checks that then name
/// the field, e.g. `1e300 is outside [0.1, 3600] s`.
pub fn check_range(v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), RangeError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(RangeError {
            value: v,
            lo,
            hi,
            unit: unit.to_owned(),
        })
    }
}

/// The mission clock of the deployed shells (GCS and agent): mission time from the
/// monotonic clock: `speedup` mission seconds per wall second, counted from
/// `start` (the instant the clock was made), plus `offset` mission time already elapsed.
#[derive(Debug, Clone, Copy)]
pub struct MissionClock {
    start: Instant,
    speedup: f64,
    offset: MissionTime,
}

impl MissionClock {
    /// A clock that starts at `offset` now and runs `speedup` times faster than real time.
    /// A non-finite or non-positive `speedup` is treated as real time.
    pub fn new(speedup: f64, offset: MissionTime) -> MissionClock {
        let speedup = if speedup.is_finite() && speedup > 0.0 {
            speedup
        } else {
            1.0
        };
        MissionClock {
            start: Instant::now(),
            speedup,
            offset,
        }
    }

    pub fn speedup(&self) -> f64 {
        self.speedup
    }

    pub fn now(&self) -> MissionTime {
        let elapsed = self.start.elapsed().as_secs_f64() * self.speedup;
        self.offset + secs(elapsed)
    }

    /// Wall time that covers `mission` of mission time at this clock's speed-up.
    pub fn wall(&self, mission: Duration) -> Duration {
        secs(mission.as_secs_f64() / self.speedup)
    }

    /// Wall time until mission time `t` (zero once it has passed).
    pub fn until(&self, t: MissionTime) -> Duration {
        self.wall(t.since(self.now()))
    }
}

impl Add<Duration> for MissionTime {
    type Output = MissionTime;
    fn add(self, d: Duration) -> MissionTime {
        // `as u64` would keep the low bits of a longer `Duration`'s milliseconds (a wrap).
        let ms = u64::try_from(d.as_millis()).unwrap_or(u64::MAX);
        MissionTime(self.0.saturating_add(ms))
    }
}

impl Sub<MissionTime> for MissionTime {
    type Output = Duration;
    fn sub(self, rhs: MissionTime) -> Duration {
        self.since(rhs)
    }
}

impl fmt::Display for MissionTime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = self.0 / 1000;
        write!(
            f,
            "T+{:02}:{:02}:{:02}.{:03}",
            s / 3600,
            (s / 60) % 60,
            s % 60,
            self.0 % 1000
        )
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn clock_runs_at_its_speedup_and_rejects_nonsense() {
        let c = MissionClock::new(100.0, MissionTime::from_millis(5_000));
        assert!(c.now() >= MissionTime::from_millis(5_000));
        assert_eq!(c.wall(Duration::from_secs(100)), Duration::from_secs(1));
        assert!(c.until(MissionTime::from_millis(4_000)).is_zero());
        assert_eq!(
            MissionClock::new(f64::NAN, MissionTime::ZERO).speedup(),
            1.0
        );
        assert_eq!(MissionClock::new(-3.0, MissionTime::ZERO).speedup(), 1.0);
    }

    use super::*;

    #[test]
    fn display_and_arithmetic() {
        let t = MissionTime::from_millis(3_723_004);
        assert_eq!(t.to_string(), "T+01:02:03.004");
        assert_eq!((t + Duration::from_secs(1)) - t, Duration::from_secs(1));
        assert_eq!(MissionTime::ZERO.since(t), Duration::ZERO);
    }

    /// Issue 18: `Duration::from_secs_f64` panics on what a fuzzed config or message gives.
    #[test]
    fn conversions_of_out_of_range_seconds_saturate_instead_of_panicking() {
        assert_eq!(secs(1.5), Duration::from_millis(1500));
        assert_eq!(secs(1e300), Duration::MAX);
        assert_eq!(secs(f64::INFINITY), Duration::MAX);
        assert_eq!(secs(f64::NAN), Duration::ZERO);
        assert_eq!(secs(-1.0), Duration::ZERO);
        assert_eq!(period(4.0), Duration::from_millis(250));
        assert_eq!(period(1e-300), Duration::MAX);
        assert_eq!(period(0.0), Duration::MAX);
        assert_eq!(period(f64::NAN), Duration::MAX);
        // Adding a `Duration` longer than u64 milliseconds saturates (it wrapped before).
        let t = MissionTime::from_millis(5);
        assert_eq!(t + Duration::MAX, MissionTime(u64::MAX));
        assert_eq!(t + secs(1e300), MissionTime(u64::MAX));
        // A clock so fast or slow that its times are no `Duration` saturates too.
        let fast = MissionClock::new(1e300, MissionTime::ZERO);
        std::thread::sleep(Duration::from_millis(2));
        assert_eq!(fast.now(), MissionTime(u64::MAX));
        let slow = MissionClock::new(1e-300, MissionTime::ZERO);
        assert_eq!(slow.wall(Duration::from_secs(1)), Duration::MAX);
        assert!(check_range(3.0, 0.1, 3600.0, "s").is_ok());
        assert_eq!(
            check_range(1e300, 0.1, 3600.0, "s")
                .unwrap_err()
                .to_string(),
            "1e300 is outside [0.1, 3600] s"
        );
        assert!(check_range(f64::NAN, 0.0, 1.0, "m").is_err());
    }
}
