//! The running mission as the GCS shells share it: one [`MissionControl`] behind a lock,
//! a mission clock, and a revision counter that wakes live views.
//!
//! The MQTT shell feeds drone envelopes and ticks through [`MissionService::update`] and
//! publishes what the core queues; the oversight HTTP API reads state with
//! [`MissionService::read`] and submits operator decisions with `update`. Every `update`
//! bumps the revision, so a server-sent-events stream can wait on
//! [`MissionService::subscribe`] instead of polling.

use crate::mission::MissionControl;
use cairn_proto::MissionTime;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// Mission time from the wall clock: `speedup` mission seconds per wall second, counted from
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
}

/// The shared mission: see the module docs.
pub struct MissionService {
    mission: Mutex<MissionControl>,
    clock: MissionClock,
    revision: watch::Sender<u64>,
}

impl std::fmt::Debug for MissionService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MissionService")
            .field("revision", &*self.revision.borrow())
            .finish_non_exhaustive()
    }
}

impl MissionService {
    pub fn new(mission: MissionControl, clock: MissionClock) -> Arc<MissionService> {
        Arc::new(MissionService {
            mission: Mutex::new(mission),
            clock,
            revision: watch::Sender::new(0),
        })
    }

    pub fn clock(&self) -> &MissionClock {
        &self.clock
    }

    pub fn now(&self) -> MissionTime {
        self.clock.now()
    }

    /// A poisoned lock still holds a consistent core (every core method leaves it whole),
    /// so a panic elsewhere must not take the ground station down with it.
    fn lock(&self) -> MutexGuard<'_, MissionControl> {
        self.mission.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Reads the mission; does not wake subscribers.
    pub fn read<R>(&self, f: impl FnOnce(&MissionControl) -> R) -> R {
        f(&self.lock())
    }

    /// Changes the mission at the clock's current time, then wakes subscribers.
    pub fn update<R>(&self, f: impl FnOnce(&mut MissionControl, MissionTime) -> R) -> R {
        let now = self.clock.now();
        let out = f(&mut self.lock(), now);
        self.revision.send_modify(|r| *r += 1);
        out
    }

    /// The revision counter; it changes after every [`MissionService::update`].
    pub fn subscribe(&self) -> watch::Receiver<u64> {
        self.revision.subscribe()
    }

    pub fn revision(&self) -> u64 {
        *self.revision.borrow()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clock_runs_at_its_speedup_and_rejects_nonsense() {
        let c = MissionClock::new(100.0, MissionTime::from_millis(5_000));
        assert!(c.now() >= MissionTime::from_millis(5_000));
        assert_eq!(c.wall(Duration::from_secs(100)), Duration::from_secs(1));
        assert_eq!(
            MissionClock::new(f64::NAN, MissionTime::ZERO).speedup(),
            1.0
        );
        assert_eq!(MissionClock::new(-3.0, MissionTime::ZERO).speedup(), 1.0);
    }
}
