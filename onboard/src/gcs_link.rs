//! The GCS link's sans-IO parts: the store-and-forward [`Outbox`], inbound de-duplication
//! ([`Dedup`]) and the GCS-link-loss policy ([`LinkLossMonitor`]).
//!
//! Store-and-forward contract (the agent and shell keep it): a reliable record is first
//! appended to the on-disk journal and fsynced ([`JournalOp::Put`]), and only then pushed to
//! the outbox and published. It stays in the outbox, re-sent after reconnects and every
//! `resend_after`, until the GCS acknowledges its [`MessageId`] with an application-level
//! `Ack`. Replaying the journal after a restart restores the outbox. Receivers de-duplicate by
//! message id, so at-least-once delivery becomes exactly-once processing.

use crate::field_error::FieldError;
use crate::safety::FailsafeAction;
use cairn_proto::time::{MAX_PERIOD_S, check_range, secs};
use cairn_proto::{MessageId, MissionTime};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::time::Duration;

/// `[gcs.link_loss]`: what to do while the GCS link is down.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkLossPolicy {
    /// Keep flying the current task this long after the link drops, s, in [0, 86400].
    pub continue_s: f64,
    /// Then hold position this long, s, in [0, 86400]. The link back within it ends the
    /// hold (the drone takes tasks again); a recall during it flies home (RTL).
    pub hold_s: f64,
    /// Then do this (`rtl` or `land`; `hold` keeps holding); the link back does not undo it.
    pub then: FailsafeAction,
}

impl Default for LinkLossPolicy {
    fn default() -> Self {
        Self {
            continue_s: 30.0,
            hold_s: 60.0,
            then: FailsafeAction::Rtl,
        }
    }
}

impl LinkLossPolicy {
    /// Checks every field; `prefix` is prepended to field names (e.g. `gcs.link_loss`).
    pub fn validate(&self, prefix: &str) -> Result<(), FieldError> {
        for (name, v) in [("continue_s", self.continue_s), ("hold_s", self.hold_s)] {
            check_range(v, 0.0, MAX_PERIOD_S, "s")
                .map_err(|r| FieldError::new(format!("{prefix}.{name}"), r.to_string()))?;
        }
        Ok(())
    }
}

/// The agent's side of `[gcs]`: how often it publishes telemetry, when unacknowledged
/// records are re-sent, and the link-loss policy. (The broker address, keep-alive and outbox
/// directory are the shell's: `config::GcsConfig`.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GcsLinkConfig {
    /// Unacknowledged records are re-sent after this long, s, in [0.1, 86400].
    pub resend_after_s: f64,
    /// Telemetry publish rate, Hz, in [0.01, 100].
    pub telemetry_rate_hz: f64,
    /// The receiver's time window: a GCS envelope stamped further than this behind the GCS's
    /// clock (as learnt from its envelopes) is refused as stale or replayed, mission s, in
    /// [1, 86400] (`cairn_proto::window`).
    pub stale_after_s: f64,
    pub link_loss: LinkLossPolicy,
}

impl Default for GcsLinkConfig {
    fn default() -> Self {
        Self {
            resend_after_s: 5.0,
            telemetry_rate_hz: 2.0,
            stale_after_s: cairn_proto::window::DEFAULT_WINDOW.as_secs_f64(),
            link_loss: LinkLossPolicy::default(),
        }
    }
}

impl GcsLinkConfig {
    /// Checks every field; `prefix` is prepended to field names (e.g. `gcs`).
    pub fn validate(&self, prefix: &str) -> Result<(), FieldError> {
        for (name, v, lo, hi, unit) in [
            (
                "resend_after_s",
                self.resend_after_s,
                0.1,
                MAX_PERIOD_S,
                "s",
            ),
            (
                "telemetry_rate_hz",
                self.telemetry_rate_hz,
                0.01,
                100.0,
                "Hz",
            ),
            ("stale_after_s", self.stale_after_s, 1.0, MAX_PERIOD_S, "s"),
        ] {
            check_range(v, lo, hi, unit)
                .map_err(|r| FieldError::new(format!("{prefix}.{name}"), r.to_string()))?;
        }
        self.link_loss.validate(&format!("{prefix}.link_loss"))
    }
}

/// One reliable outgoing message: its id, MQTT topic and encoded envelope.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutboxRecord {
    pub id: MessageId,
    pub topic: String,
    /// The encoded envelope (JSON text).
    pub payload: String,
}

/// A journal line: a record stored, or records acknowledged.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum JournalOp {
    Put { record: OutboxRecord },
    Ack { ids: Vec<MessageId> },
}

/// Rebuilds the pending records, in order, from journal lines. A torn last line (crash
/// mid-write) and unreadable lines are skipped and counted.
pub fn replay_journal(text: &str) -> (Vec<OutboxRecord>, usize) {
    let mut order: Vec<MessageId> = Vec::new();
    let mut pending: HashMap<MessageId, OutboxRecord> = HashMap::new();
    let mut bad = 0;
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        match serde_json::from_str::<JournalOp>(line) {
            Ok(JournalOp::Put { record }) => {
                if pending.insert(record.id, record.clone()).is_none() {
                    order.push(record.id);
                }
            }
            Ok(JournalOp::Ack { ids }) => {
                for id in ids {
                    pending.remove(&id);
                }
            }
            Err(_) => bad += 1,
        }
    }
    (
        order
            .into_iter()
            .filter_map(|id| pending.remove(&id))
            .collect(),
        bad,
    )
}

#[derive(Debug, Clone)]
struct Pending {
    record: OutboxRecord,
    last_sent: Option<MissionTime>,
}

/// Reliable records waiting for the GCS's acknowledgement.
#[derive(Debug)]
pub struct Outbox {
    resend_after: Duration,
    pending: BTreeMap<u64, Pending>,
    by_id: HashMap<MessageId, u64>,
    next: u64,
    connected: bool,
    /// Publications sent, counting re-sends (for tests and the log summary).
    pub sent_total: u64,
}

impl Outbox {
    pub fn new(resend_after: Duration) -> Self {
        Self {
            resend_after,
            pending: BTreeMap::new(),
            by_id: HashMap::new(),
            next: 0,
            connected: false,
            sent_total: 0,
        }
    }

    /// Adds a record that is already durable in the journal. Duplicates are ignored.
    pub fn push(&mut self, record: OutboxRecord) {
        if self.by_id.contains_key(&record.id) {
            return;
        }
        self.by_id.insert(record.id, self.next);
        self.pending.insert(
            self.next,
            Pending {
                record,
                last_sent: None,
            },
        );
        self.next += 1;
    }

    /// Drops acknowledged records; returns the ids that were pending.
    pub fn ack(&mut self, ids: &[MessageId]) -> Vec<MessageId> {
        ids.iter()
            .filter(|id| match self.by_id.remove(id) {
                Some(k) => self.pending.remove(&k).is_some(),
                None => false,
            })
            .copied()
            .collect()
    }

    /// The broker connection came up (everything unacknowledged is re-sent) or went down.
    pub fn set_connected(&mut self, up: bool) {
        self.connected = up;
        if up {
            for p in self.pending.values_mut() {
                p.last_sent = None;
            }
        }
    }

    /// The pending records in order (for journal compaction).
    pub fn records(&self) -> Vec<OutboxRecord> {
        self.pending.values().map(|p| p.record.clone()).collect()
    }

    pub fn len(&self) -> usize {
        self.pending.len()
    }
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }
    pub fn contains(&self, id: &MessageId) -> bool {
        self.by_id.contains_key(id)
    }

    /// The next record to publish now: never sent on this connection, or unacknowledged for
    /// `resend_after`. Oldest first.
    pub fn poll_transmit(&mut self, now: MissionTime) -> Option<OutboxRecord> {
        if !self.connected {
            return None;
        }
        let resend = self.resend_after;
        let p = self
            .pending
            .values_mut()
            .find(|p| p.last_sent.is_none_or(|t| now.since(t) >= resend))?;
        p.last_sent = Some(now);
        self.sent_total += 1;
        Some(p.record.clone())
    }

    /// When a re-send is next due.
    pub fn poll_timeout(&self) -> Option<MissionTime> {
        if !self.connected {
            return None;
        }
        self.pending
            .values()
            .map(|p| {
                p.last_sent
                    .map_or(MissionTime::ZERO, |t| t + self.resend_after)
            })
            .min()
    }
}

/// Remembers the last `capacity` message ids seen; [`Dedup::first_time`] is false for repeats.
#[derive(Debug)]
pub struct Dedup {
    seen: HashSet<MessageId>,
    order: VecDeque<MessageId>,
    capacity: usize,
    pub duplicates: u64,
}

impl Dedup {
    pub fn new(capacity: usize) -> Self {
        Self {
            seen: HashSet::new(),
            order: VecDeque::new(),
            capacity: capacity.max(1),
            duplicates: 0,
        }
    }
    pub fn first_time(&mut self, id: MessageId) -> bool {
        if !self.seen.insert(id) {
            self.duplicates += 1;
            return false;
        }
        self.order.push_back(id);
        if self.order.len() > self.capacity
            && let Some(old) = self.order.pop_front()
        {
            self.seen.remove(&old);
        }
        true
    }
}

/// What the GCS-link-loss policy asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "stage", rename_all = "snake_case")]
pub enum LinkLossStage {
    /// Link up, or down for less than `continue_s`: carry on.
    Continue,
    /// Down for `continue_s`: hold position.
    Hold,
    /// Down for `continue_s + hold_s`: the final action.
    Final { action: FailsafeAction },
}

/// Tracks how long the GCS link has been down and which policy stage applies.
#[derive(Debug)]
pub struct LinkLossMonitor {
    policy: LinkLossPolicy,
    down_since: Option<MissionTime>,
    stage: LinkLossStage,
}

impl LinkLossMonitor {
    pub fn new(policy: LinkLossPolicy) -> Self {
        Self {
            policy,
            down_since: None,
            stage: LinkLossStage::Continue,
        }
    }
    pub fn stage(&self) -> LinkLossStage {
        self.stage
    }
    pub fn down_since(&self) -> Option<MissionTime> {
        self.down_since
    }
    pub fn link_down(&mut self, now: MissionTime) {
        self.down_since.get_or_insert(now);
    }
    /// The link is back: the policy stops escalating (the agent ends a link-loss hold; a
    /// started final RTL or land goes on).
    pub fn link_up(&mut self) {
        self.down_since = None;
        self.stage = LinkLossStage::Continue;
    }
    /// Advances the policy; returns the stage when it changed.
    pub fn tick(&mut self, now: MissionTime) -> Option<LinkLossStage> {
        let since = self.down_since?;
        let down = now.since(since).as_secs_f64();
        let stage = if down >= self.policy.continue_s + self.policy.hold_s {
            LinkLossStage::Final {
                action: self.policy.then,
            }
        } else if down >= self.policy.continue_s {
            LinkLossStage::Hold
        } else {
            LinkLossStage::Continue
        };
        (stage != self.stage).then(|| {
            self.stage = stage;
            stage
        })
    }
    pub fn poll_timeout(&self) -> Option<MissionTime> {
        let since = self.down_since?;
        let next = match self.stage {
            LinkLossStage::Continue => self.policy.continue_s,
            LinkLossStage::Hold => self.policy.continue_s + self.policy.hold_s,
            LinkLossStage::Final { .. } => return None,
        };
        Some(since + secs(next))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(n: u128) -> OutboxRecord {
        OutboxRecord {
            id: MessageId::from_u128(n),
            topic: "t".into(),
            payload: format!("{{\"n\":{n}}}"),
        }
    }
    fn t(s: u64) -> MissionTime {
        MissionTime::from_millis(s * 1000)
    }

    #[test]
    fn outbox_resends_until_acked_and_after_reconnect() {
        let mut o = Outbox::new(Duration::from_secs(5));
        o.push(rec(1));
        o.push(rec(2));
        o.push(rec(1)); // duplicate push ignored
        assert_eq!(
            o.poll_transmit(t(0)),
            None,
            "nothing goes out while disconnected"
        );
        o.set_connected(true);
        assert_eq!(
            o.poll_transmit(t(0)).map(|r| r.id),
            Some(MessageId::from_u128(1))
        );
        assert_eq!(
            o.poll_transmit(t(0)).map(|r| r.id),
            Some(MessageId::from_u128(2))
        );
        assert_eq!(o.poll_transmit(t(1)), None);
        assert_eq!(o.poll_timeout(), Some(t(5)));
        assert_eq!(
            o.ack(&[MessageId::from_u128(1), MessageId::from_u128(9)]),
            vec![MessageId::from_u128(1)]
        );
        assert_eq!(
            o.poll_transmit(t(5)).map(|r| r.id),
            Some(MessageId::from_u128(2))
        );
        o.set_connected(false);
        o.set_connected(true);
        assert_eq!(
            o.poll_transmit(t(6)).map(|r| r.id),
            Some(MessageId::from_u128(2))
        );
        o.ack(&[MessageId::from_u128(2)]);
        assert!(o.is_empty());
        assert_eq!(o.sent_total, 4);
    }

    #[test]
    fn journal_replay_keeps_unacked_in_order_and_skips_torn_line() {
        let mut text = String::new();
        for op in [
            JournalOp::Put { record: rec(1) },
            JournalOp::Put { record: rec(2) },
            JournalOp::Put { record: rec(3) },
            JournalOp::Ack {
                ids: vec![MessageId::from_u128(2)],
            },
        ] {
            text.push_str(&serde_json::to_string(&op).unwrap());
            text.push('\n');
        }
        text.push_str("{\"op\":\"put\",\"rec"); // torn write
        let (pending, bad) = replay_journal(&text);
        assert_eq!(
            pending.iter().map(|r| r.id).collect::<Vec<_>>(),
            vec![MessageId::from_u128(1), MessageId::from_u128(3)]
        );
        assert_eq!(bad, 1);
    }

    #[test]
    fn dedup_counts_repeats_within_capacity() {
        let mut d = Dedup::new(2);
        let (a, b, c) = (
            MessageId::from_u128(1),
            MessageId::from_u128(2),
            MessageId::from_u128(3),
        );
        assert!(d.first_time(a));
        assert!(!d.first_time(a));
        assert!(d.first_time(b));
        assert!(d.first_time(c)); // evicts a
        assert!(d.first_time(a));
        assert_eq!(d.duplicates, 1);
    }

    #[test]
    fn link_loss_policy_continues_then_holds_then_returns() {
        let mut m = LinkLossMonitor::new(LinkLossPolicy {
            continue_s: 10.0,
            hold_s: 20.0,
            then: FailsafeAction::Rtl,
        });
        assert_eq!(m.tick(t(100)), None);
        m.link_down(t(100));
        m.link_down(t(105)); // repeated reports keep the first time
        assert_eq!(m.tick(t(109)), None);
        assert_eq!(m.poll_timeout(), Some(t(110)));
        assert_eq!(m.tick(t(110)), Some(LinkLossStage::Hold));
        assert_eq!(m.tick(t(120)), None);
        assert_eq!(
            m.tick(t(130)),
            Some(LinkLossStage::Final {
                action: FailsafeAction::Rtl
            })
        );
        m.link_up();
        assert_eq!(m.stage(), LinkLossStage::Continue);
        assert_eq!(m.tick(t(200)), None);
    }
}
