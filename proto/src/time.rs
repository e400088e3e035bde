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
        self.offset + Duration::from_secs_f64(elapsed)
    }

    /// Wall time that covers `mission` of mission time at this clock's speed-up.
    pub fn wall(&self, mission: Duration) -> Duration {
        mission.div_f64(self.speedup)
    }

    /// Wall time until mission time `t` (zero once it has passed).
    pub fn until(&self, t: MissionTime) -> Duration {
        self.wall(t.since(self.now()))
    }
}

impl Add<Duration> for MissionTime {
    type Output = MissionTime;
    fn add(self, d: Duration) -> MissionTime {
        MissionTime(self.0.saturating_add(d.as_millis() as u64))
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
}
