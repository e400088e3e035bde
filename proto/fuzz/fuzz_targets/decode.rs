//! Any bytes: `decode` returns Ok or a typed error, never panics; what decodes re-encodes
//! to something that decodes to the same value; the receiver's time window answers every
//! decoded envelope, at a receiver time taken from the input, without panicking, and a
//! sender's envelope checked again at the same time is never refused when it was taken.
#![no_main]

use cairn_proto::window::TimeWindow;
use cairn_proto::MissionTime;
use libfuzzer_sys::fuzz_target;
use std::time::Duration;

fuzz_target!(|data: &[u8]| {
    if let Ok(env) = cairn_proto::decode(data) {
        let again = cairn_proto::decode(&cairn_proto::encode(&env)).expect("re-encoded message must decode");
        assert_eq!(again, env);
        let now = MissionTime(data.iter().fold(0u64, |a, b| a.rotate_left(8) ^ u64::from(*b)));
        let mut w = TimeWindow::new(Duration::from_millis(env.mission_time.0 ^ now.0));
        let first = w.check(&env, now);
        assert!(first.is_ok(), "a first envelope is never refused: {first:?}");
        assert!(w.check(&env, now).is_ok(), "the same envelope at the same time is refused");
    }
});
