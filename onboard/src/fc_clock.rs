//! The agent's mission clock, following the flight controller's clock (issue 20).
//!
//! Every timer of the agent (GCS and flight-controller link loss, the battery-drain
//! estimate, command retries, the telemetry rate) runs on mission time. A sped-up simulator
//! runs its flight controller faster than real time, and a config value that says by how
//! much (`clock_speedup`) can be wrong; so the mission clock follows the flight controller's
//! own clock, `time_boot_ms` of SYSTEM_TIME (and of ATTITUDE and GLOBAL_POSITION_INT):
//!
//! - before the first sample it runs at `clock_speedup` times the local monotonic clock;
//! - from the first sample on it advances with the flight controller's clock, continuously
//!   (no jump at the switch), and between samples at the rate measured over the last
//!   [`RATE_WINDOW`] of samples: while the flight controller is silent (a lost link) it
//!   keeps running at that rate, so link-loss timers still expire;
//! - it never goes backwards: a reboot of the flight controller (its clock restarts) is
//!   followed from where the mission clock stands.
//!
//! Sans-IO: the caller passes local monotonic time (the shell: since it started) with every
//! call.

use cairn_proto::MissionTime;
use std::collections::VecDeque;
use std::time::Duration;

/// The flight controller's rate is measured over samples this far apart (local time) at most.
pub const RATE_WINDOW: Duration = Duration::from_secs(20);
/// Samples closer together than this (local time) are not kept for the rate.
const SAMPLE_SPACING: Duration = Duration::from_millis(250);
/// A rate is measured once the samples span this much local time.
const MIN_SPAN: Duration = Duration::from_millis(500);
/// A flight-controller clock this far behind the last sample is a reboot (or a wrap).
const REBOOT_BACKSTEP_MS: u64 = 2_000;

#[derive(Debug, Clone)]
struct Sync {
    /// Mission time (ms) at flight-controller time `fc0` (ms since its boot).
    mission0: f64,
    fc0: f64,
    /// (local, flight-controller ms) samples, oldest first.
    samples: VecDeque<(Duration, f64)>,
    /// The latest sample.
    last: (Duration, f64),
    /// Flight-controller ms per local ms.
    rate: f64,
    measured: bool,
}

/// The mission clock: the fallback speed-up until the flight controller's clock is seen,
/// then the flight controller's clock.
#[derive(Debug, Clone)]
pub struct FcClock {
    fallback: f64,
    sync: Option<Sync>,
    /// The latest time returned: the clock never goes backwards.
    floor: MissionTime,
}

impl FcClock {
    /// A clock at `clock_speedup` times local time until the first sample (a non-finite or
    /// non-positive value is real time).
    pub fn new(clock_speedup: f64) -> Self {
        let fallback = if clock_speedup.is_finite() && clock_speedup > 0.0 {
            clock_speedup
        } else {
            1.0
        };
        Self {
            fallback,
            sync: None,
            floor: MissionTime::ZERO,
        }
    }

    /// Whether a flight-controller clock sample has been seen.
    pub fn synced(&self) -> bool {
        self.sync.is_some()
    }

    /// Mission seconds per local second: the flight controller's measured rate, else the
    /// fallback.
    pub fn rate(&self) -> f64 {
        self.sync.as_ref().map_or(self.fallback, |s| s.rate)
    }

    /// Whether the rate has been measured from samples (not assumed).
    pub fn rate_measured(&self) -> bool {
        self.sync.as_ref().is_some_and(|s| s.measured)
    }

    fn raw(&self, local: Duration) -> f64 {
        let ms = local.as_secs_f64() * 1000.0;
        match &self.sync {
            None => ms * self.fallback,
            Some(s) => {
                let since = ms - s.last.0.as_secs_f64() * 1000.0;
                s.mission0 + (s.last.1 - s.fc0) + since.max(0.0) * s.rate
            }
        }
    }

    /// Mission time at local time `local`.
    pub fn now(&mut self, local: Duration) -> MissionTime {
        let t = MissionTime::from_millis(self.raw(local).max(0.0) as u64).max(self.floor);
        self.floor = t;
        t
    }

    /// Local time from `local` until mission time `t` (zero once it has passed).
    pub fn until(&mut self, local: Duration, t: MissionTime) -> Duration {
        let now = self.now(local);
        t.since(now).div_f64(self.rate())
    }

    /// The flight controller's clock read `fc_boot_ms` at local time `local`.
    pub fn observe(&mut self, local: Duration, fc_boot_ms: u32) {
        let fc = f64::from(fc_boot_ms);
        let now = self.now(local);
        let restart = match &self.sync {
            None => true,
            Some(s) => fc + (REBOOT_BACKSTEP_MS as f64) < s.last.1,
        };
        if restart {
            // First sample, or the flight controller rebooted: follow it from here.
            let rate = self.sync.as_ref().map_or(self.fallback, |s| s.rate);
            let measured = self.sync.as_ref().is_some_and(|s| s.measured);
            self.sync = Some(Sync {
                mission0: now.as_millis() as f64,
                fc0: fc,
                samples: VecDeque::from([(local, fc)]),
                last: (local, fc),
                rate,
                measured,
            });
            return;
        }
        let Some(s) = self.sync.as_mut() else { return };
        if fc < s.last.1 {
            return; // an older message arriving late
        }
        s.last = (local, fc);
        if s.samples
            .back()
            .is_none_or(|(l, _)| local.saturating_sub(*l) >= SAMPLE_SPACING)
        {
            s.samples.push_back((local, fc));
        }
        while s.samples.len() > 2
            && s.samples
                .front()
                .is_some_and(|(l, _)| local.saturating_sub(*l) > RATE_WINDOW)
        {
            s.samples.pop_front();
        }
        if let (Some(a), Some(b)) = (s.samples.front(), s.samples.back()) {
            let span = b.0.saturating_sub(a.0);
            if span >= MIN_SPAN && b.1 > a.1 {
                s.rate = (b.1 - a.1) / (span.as_secs_f64() * 1000.0);
                s.measured = true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn l(ms: u64) -> Duration {
        Duration::from_millis(ms)
    }

    /// A flight controller running 10x faster than configured (1x): the clock follows it.
    #[test]
    fn follows_the_flight_controllers_rate_not_the_config() {
        let mut c = FcClock::new(1.0);
        assert_eq!(c.now(l(1_000)), MissionTime::from_millis(1_000));
        // Its clock reads 50 s at local 1 s and runs 10x local.
        for i in 0..=40u64 {
            let local = 1_000 + i * 100;
            c.observe(l(local), (50_000 + i * 1_000) as u32);
        }
        assert!(c.rate_measured());
        assert!((c.rate() - 10.0).abs() < 1e-9, "{}", c.rate());
        // Continuous at the switch: mission time 1 s when the first sample came, then FC
        // time elapsed since (40 s).
        assert_eq!(c.now(l(5_000)), MissionTime::from_millis(41_000));
        // Silent flight controller: keeps running at its rate (link-loss timers expire).
        assert_eq!(c.now(l(5_300)), MissionTime::from_millis(44_000));
        // Local time until mission time 47 s: 0.3 s.
        assert_eq!(c.until(l(5_300), MissionTime::from_millis(47_000)), l(300));
    }

    #[test]
    fn never_goes_backwards_and_follows_a_reboot() {
        let mut c = FcClock::new(5.0);
        c.observe(l(0), 10_000);
        c.observe(l(1_000), 15_000);
        let before = c.now(l(2_000));
        assert_eq!(before, MissionTime::from_millis(10_000));
        // The next sample says the estimate ran ahead (the FC is at 19 s, predicted 20 s):
        // the clock holds instead of stepping back.
        c.observe(l(2_000), 19_000);
        assert_eq!(c.now(l(2_000)), before);
        // A late, older message changes nothing.
        c.observe(l(2_100), 18_500);
        assert!(c.now(l(2_100)) >= before);
        // Reboot: the FC's clock restarts at 0; mission time continues from where it is.
        let t = c.now(l(3_000));
        c.observe(l(3_000), 100);
        assert_eq!(c.now(l(3_000)), t);
        for i in 1..=3u64 {
            c.observe(l(3_000 + i * 1_000), (100 + i * 4_000) as u32);
            assert!(c.now(l(3_000 + i * 1_000)) >= t);
        }
        assert_eq!(
            c.now(l(6_000)).as_millis() - t.as_millis(),
            12_000,
            "12 s of FC time after the reboot"
        );
    }

    #[test]
    fn bad_fallback_is_real_time() {
        let mut c = FcClock::new(f64::NAN);
        assert_eq!(c.now(l(1_500)), MissionTime::from_millis(1_500));
        assert!(!c.synced());
    }
}
