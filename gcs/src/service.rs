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
use tokio::sync::watch;

/// The one mission clock (proto), shared with the onboard shell.
pub use cairn_proto::MissionClock;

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
