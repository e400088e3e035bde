//! The receiver's time window as a property: whatever the offset between the two clocks, a
//! live sender whose envelopes are delayed by at most the window is never refused, and a
//! copy of any of its envelopes played back later than the window plus that delay is.

use cairn_proto::window::{Observed, Stale, TimeWindow};
use cairn_proto::{Ack, DroneId, Envelope, Message, MessageId, MissionTime, NodeId};
use proptest::prelude::*;
use std::time::Duration;

const WINDOW_MS: u64 = 600_000;

fn envelope(seq: u64, stamp_ms: u64) -> Envelope {
    Envelope::new(
        MessageId::from_u128(u128::from(seq)),
        NodeId::Drone(DroneId::new("uav-1").expect("drone id")),
        seq,
        MissionTime(stamp_ms),
        Message::Ack(Ack { messages: vec![] }),
    )
}

proptest! {
    #[test]
    fn a_live_sender_passes_and_late_copies_do_not(
        // The sender's clock minus the receiver's, ms (either may be ahead).
        offset_ms in -10_000_000i64..10_000_000,
        start_ms in 20_000_000u64..30_000_000,
        // (gap since the previous send, delivery delay), ms; the delay at most the window.
        sends in prop::collection::vec((0u64..120_000, 0u64..=WINDOW_MS), 1..60),
        replayed in any::<prop::sample::Index>(),
        late_ms in 1u64..5_000_000,
    ) {
        let mut w = TimeWindow::new(Duration::from_millis(WINDOW_MS));
        let mut sent_at = start_ms;
        let mut sent = Vec::new();
        let mut deliveries = Vec::new();
        for (i, (gap, delay)) in sends.iter().enumerate() {
            sent_at += gap;
            let stamp = sent_at.checked_add_signed(offset_ms).expect("in range");
            sent.push((i as u64, stamp, sent_at));
            deliveries.push((sent_at + delay, i as u64, stamp));
        }
        // Delivered in order of arrival, as a broker would after a partition.
        deliveries.sort();
        let max_delay = sends.iter().map(|(_, d)| *d).max().unwrap_or(0);
        for (arrival, seq, stamp) in &deliveries {
            let r = w.check(&envelope(*seq, *stamp), MissionTime(*arrival));
            prop_assert!(r.is_ok(), "envelope {seq} refused: {r:?}");
        }
        // A copy of one of them, received later than the window plus the largest delay.
        let (seq, stamp, at) = sent[replayed.index(sent.len())];
        let last_arrival = deliveries.iter().map(|d| d.0).max().unwrap_or(0);
        let now = (at + WINDOW_MS + max_delay + late_ms).max(last_arrival);
        let r = w.check(&envelope(seq, stamp), MissionTime(now));
        prop_assert!(matches!(r, Err(Stale::Behind { .. })), "copy accepted: {r:?}");
        prop_assert_eq!(w.stats().refused, 1);
    }

    #[test]
    fn any_stamp_and_time_is_answered_without_panicking(
        window_ms in any::<u64>(),
        checks in prop::collection::vec((any::<u64>(), any::<u64>(), any::<u64>()), 1..20),
    ) {
        let mut w = TimeWindow::new(Duration::from_millis(window_ms));
        for (seq, stamp, now) in checks {
            let r = w.check(&envelope(seq, stamp), MissionTime(now));
            prop_assert!(r != Ok(Observed::Exempt), "an ack is never exempt");
        }
    }
}
