//! The receiver's time window (issue 18): an envelope stamped further behind its sender's
//! clock than the window is refused as stale or replayed, so a captured message cannot be
//! played again once the receiver's de-duplication has forgotten its id (an agent remembers
//! the latest 4,096), and a command that sat in a queue for long is not obeyed late.
//!
//! Mission clocks are not synchronised: an agent's follows its flight controller from its
//! boot, the GCS's runs from the mission start. So the window learns, per sender, the offset
//! between the sender's stamps and the receiver's clock (`stamp − now`), keeping the largest
//! seen, i.e. the least-delayed envelope's. An envelope is `behind` by how much its offset
//! falls short of that; over the window it is refused. What the window cannot do:
//!
//! - tell a sender's clock stepping forward from a first envelope that was delayed (say,
//!   queued by the broker during a partition). Both raise the learned offset; a step over
//!   the window is reported ([`Observed::SteppedAhead`]) and followed, never refused: it can
//!   only make that sender's own older envelopes look stale.
//! - tell a restarted sender's clock (it starts again from its boot) from a replay; the
//!   envelope's `seq` does: a drone numbers each process from `boot << 32`, so a higher epoch
//!   (`seq >> 32`) is a restart and the offset is learnt again; a lower one is refused.
//!
//! Retained state and the last will are exempt ([`exempt`]): the broker hands them over
//! whenever a client subscribes, so their stamps say when they were set, not when sent.
//! Senders stamp every transmission, re-sends included, with the time it is sent.
//!
//! Sans-IO: the caller passes its mission time with every envelope.

use crate::envelope::Envelope;
use crate::ids::NodeId;
use crate::messages::Message;
use crate::time::MissionTime;
use std::collections::BTreeMap;
use std::time::Duration;

/// The default window: ten minutes of mission time, well above a radio partition the link
/// rides out (the fault campaign's are 90 s) and below what 4,096 remembered ids cover.
pub const DEFAULT_WINDOW: Duration = Duration::from_secs(600);

/// Why the window refused an envelope.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Stale {
    #[error(
        "stamped {behind_s:.1} s behind {sender}'s clock (window {window_s:.0} s): stale or replayed"
    )]
    Behind {
        sender: NodeId,
        behind_s: f64,
        window_s: f64,
    },
    /// Senders re-stamp re-sends, so a live sender sends nothing of an earlier epoch.
    #[error(
        "from an earlier run of {sender} (seq epoch {epoch}, now {current}): stale or replayed"
    )]
    EarlierRun {
        sender: NodeId,
        epoch: u64,
        current: u64,
    },
}

/// What an accepted envelope told the window about its sender's clock.
#[derive(Debug, Clone, PartialEq)]
pub enum Observed {
    /// Not checked: retained state or a last will ([`exempt`]).
    Exempt,
    /// The sender's first envelope: its offset is learnt.
    FirstSeen,
    /// A higher `seq` epoch: the sender restarted and its offset is learnt again.
    Restarted { epoch: u64 },
    /// Within the window.
    Fresh,
    /// Stamped more than the window ahead of what the sender's clock was thought to read.
    SteppedAhead { by_s: f64 },
}

/// Counters, for reports and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct WindowStats {
    pub checked: u64,
    pub refused: u64,
    pub restarts: u64,
    pub steps_ahead: u64,
}

#[derive(Debug, Clone, Copy)]
struct SenderClock {
    epoch: u64,
    /// The largest `stamp − now` seen in this epoch, in ms.
    offset_ms: i64,
}

/// The per-sender time window of one receiver.
#[derive(Debug, Clone)]
pub struct TimeWindow {
    window: Duration,
    senders: BTreeMap<NodeId, SenderClock>,
    stats: WindowStats,
}

/// Whether an envelope is exempt from the window: the retained briefing and belief, and
/// presence (the last will is fixed when the client connects).
pub fn exempt(message: &Message) -> bool {
    matches!(
        message,
        Message::Presence(_) | Message::MissionBriefing(_) | Message::BeliefSnapshot(_)
    )
}

impl TimeWindow {
    pub fn new(window: Duration) -> Self {
        Self {
            window,
            senders: BTreeMap::new(),
            stats: WindowStats::default(),
        }
    }

    pub fn stats(&self) -> WindowStats {
        self.stats
    }

    /// Checks `env`, received at `now` on the receiver's clock.
    pub fn check(&mut self, env: &Envelope, now: MissionTime) -> Result<Observed, Stale> {
        if exempt(&env.message) {
            return Ok(Observed::Exempt);
        }
        self.stats.checked += 1;
        let offset_ms = ms(env.mission_time.0) - ms(now.0);
        let epoch = env.seq >> 32;
        let Some(known) = self.senders.get_mut(&env.sender) else {
            self.senders
                .insert(env.sender.clone(), SenderClock { epoch, offset_ms });
            return Ok(Observed::FirstSeen);
        };
        if epoch > known.epoch {
            *known = SenderClock { epoch, offset_ms };
            self.stats.restarts += 1;
            return Ok(Observed::Restarted { epoch });
        }
        if epoch < known.epoch {
            self.stats.refused += 1;
            return Err(Stale::EarlierRun {
                sender: env.sender.clone(),
                epoch,
                current: known.epoch,
            });
        }
        let behind_ms = known.offset_ms.saturating_sub(offset_ms);
        let window_ms = i64::try_from(self.window.as_millis()).unwrap_or(i64::MAX);
        if behind_ms > window_ms {
            self.stats.refused += 1;
            return Err(Stale::Behind {
                sender: env.sender.clone(),
                behind_s: behind_ms as f64 / 1000.0,
                window_s: self.window.as_secs_f64(),
            });
        }
        if behind_ms < 0 {
            known.offset_ms = offset_ms;
            if -behind_ms > window_ms {
                self.stats.steps_ahead += 1;
                return Ok(Observed::SteppedAhead {
                    by_s: -behind_ms as f64 / 1000.0,
                });
            }
        }
        Ok(Observed::Fresh)
    }
}

fn ms(t: u64) -> i64 {
    i64::try_from(t).unwrap_or(i64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ids::{DroneId, MessageId};
    use crate::messages::{Ack, Presence};

    fn drone(n: &str) -> NodeId {
        NodeId::Drone(DroneId::new(n).expect("drone id"))
    }

    fn ack(sender: NodeId, seq: u64, stamp_s: u64) -> Envelope {
        Envelope::new(
            MessageId::from_u128(u128::from(seq)),
            sender,
            seq,
            MissionTime::from_millis(stamp_s * 1000),
            Message::Ack(Ack { messages: vec![] }),
        )
    }

    fn at(s: u64) -> MissionTime {
        MissionTime::from_millis(s * 1000)
    }

    #[test]
    fn a_sender_with_its_own_clock_is_followed_and_an_old_stamp_is_refused() {
        let mut w = TimeWindow::new(Duration::from_secs(600));
        let uav = drone("uav-1");
        // The drone's clock reads 5,000 s when ours reads 100 s.
        assert_eq!(
            w.check(&ack(uav.clone(), 1, 5_000), at(100)),
            Ok(Observed::FirstSeen)
        );
        // Delivered 90 s late (a partition): inside the window.
        assert_eq!(
            w.check(&ack(uav.clone(), 2, 5_010), at(200)),
            Ok(Observed::Fresh)
        );
        // A capture of the first envelope played 20 minutes later.
        let e = w.check(&ack(uav.clone(), 1, 5_000), at(1_300)).unwrap_err();
        let Stale::Behind {
            sender, behind_s, ..
        } = &e
        else {
            panic!("{e:?}");
        };
        assert_eq!(sender, &uav);
        assert!((behind_s - 1_200.0).abs() < 1e-9, "{e}");
        assert!(e.to_string().contains("behind uav-1's clock"), "{e}");
        // Other senders have clocks of their own.
        assert_eq!(
            w.check(&ack(drone("uav-2"), 1, 3), at(1_300)),
            Ok(Observed::FirstSeen)
        );
        assert_eq!(
            w.stats(),
            WindowStats {
                checked: 4,
                refused: 1,
                restarts: 0,
                steps_ahead: 0
            }
        );
    }

    #[test]
    fn the_least_delayed_envelope_sets_the_offset() {
        let mut w = TimeWindow::new(Duration::from_secs(60));
        let gcs = NodeId::Gcs;
        // The first one sat 100 s in a queue; the next is fresh: a step ahead, followed.
        assert_eq!(
            w.check(&ack(gcs.clone(), 1, 1_000), at(1_100)),
            Ok(Observed::FirstSeen)
        );
        assert_eq!(
            w.check(&ack(gcs.clone(), 2, 1_200), at(1_200)),
            Ok(Observed::SteppedAhead { by_s: 100.0 })
        );
        // Now a copy of the queued one is 100 s behind the sender's clock: refused.
        assert!(w.check(&ack(gcs.clone(), 1, 1_000), at(1_100)).is_err());
        assert_eq!(w.check(&ack(gcs, 3, 1_230), at(1_260)), Ok(Observed::Fresh));
    }

    #[test]
    fn a_restarted_sender_is_learnt_again_and_its_earlier_run_stays_checked() {
        let mut w = TimeWindow::new(Duration::from_secs(600));
        let uav = drone("uav-1");
        assert_eq!(
            w.check(&ack(uav.clone(), 7, 4_000), at(4_000)),
            Ok(Observed::FirstSeen)
        );
        // The agent restarted (boot 1): its clock starts again near zero.
        let boot1 = 1 << 32;
        assert_eq!(
            w.check(&ack(uav.clone(), boot1 + 1, 2), at(4_100)),
            Ok(Observed::Restarted { epoch: 1 })
        );
        assert_eq!(
            w.check(&ack(uav.clone(), boot1 + 2, 30), at(4_128)),
            Ok(Observed::Fresh)
        );
        // An envelope of the earlier run played again is refused, and does not move the
        // offset (it looks 4,000 s ahead of the new run's clock).
        assert_eq!(
            w.check(&ack(uav.clone(), 8, 4_010), at(4_130)),
            Err(Stale::EarlierRun {
                sender: uav.clone(),
                epoch: 0,
                current: 1
            })
        );
        assert_eq!(
            w.check(&ack(uav, boot1 + 3, 31), at(4_129)),
            Ok(Observed::Fresh)
        );
        assert_eq!(w.stats().restarts, 1);
    }

    #[test]
    fn retained_state_and_the_last_will_are_exempt() {
        let mut w = TimeWindow::new(Duration::from_secs(1));
        let uav = drone("uav-1");
        assert!(w.check(&ack(uav.clone(), 1, 5_000), at(0)).is_ok());
        let will = Envelope::new(
            MessageId::from_u128(9),
            uav.clone(),
            0,
            MissionTime::ZERO,
            Message::Presence(Presence {
                drone: DroneId::new("uav-1").expect("drone id"),
                online: false,
                reason: "lost".into(),
            }),
        );
        assert_eq!(w.check(&will, at(9_000)), Ok(Observed::Exempt));
        assert_eq!(w.stats().checked, 1);
    }

    #[test]
    fn extreme_stamps_never_panic() {
        let mut w = TimeWindow::new(Duration::MAX);
        let uav = drone("uav-1");
        for (stamp, now) in [(u64::MAX, 0), (0, u64::MAX), (u64::MAX, u64::MAX), (0, 0)] {
            let e = Envelope {
                mission_time: MissionTime(stamp),
                ..ack(uav.clone(), 1, 0)
            };
            let _ = w.check(&e, MissionTime(now));
        }
        let mut w = TimeWindow::new(Duration::ZERO);
        for (stamp, now) in [(u64::MAX, 0), (0, u64::MAX)] {
            let e = Envelope {
                mission_time: MissionTime(stamp),
                ..ack(uav.clone(), 1, 0)
            };
            let _ = w.check(&e, MissionTime(now));
        }
    }
}
