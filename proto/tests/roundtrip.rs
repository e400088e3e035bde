//! Every message type survives encode → decode unchanged, and corrupted payloads are
//! refused with an error, never a panic.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures: a panic is a test failure

mod common;

use cairn_proto::{DecodeError, MAX_MESSAGE_BYTES, decode, encode};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn every_message_round_trips(env in common::envelope()) {
        let bytes = encode(&env);
        prop_assert!(bytes.len() < MAX_MESSAGE_BYTES);
        let back = decode(&bytes).map_err(|e| TestCaseError::fail(format!("{e}: {}", String::from_utf8_lossy(&bytes))))?;
        prop_assert_eq!(back, env);
    }

    #[test]
    fn truncated_payloads_are_refused(env in common::envelope(), cut in 0.0..1.0f64) {
        let bytes = encode(&env);
        let n = ((bytes.len() as f64) * cut) as usize;
        prop_assert!(decode(&bytes[..n]).is_err());
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = decode(&bytes);
    }

    #[test]
    fn flipped_bytes_never_panic(env in common::envelope(), at in any::<prop::sample::Index>(), to in any::<u8>()) {
        let mut bytes = encode(&env);
        let i = at.index(bytes.len());
        bytes[i] = to;
        if let Ok(back) = decode(&bytes) {
            // Whatever decodes must still be valid: re-encoding and decoding agree.
            prop_assert_eq!(decode(&encode(&back)).ok(), Some(back));
        }
    }
}

#[test]
fn oversize_is_refused_before_parsing() {
    let bytes = vec![b' '; MAX_MESSAGE_BYTES + 1];
    assert!(matches!(decode(&bytes), Err(DecodeError::TooLarge { .. })));
}
