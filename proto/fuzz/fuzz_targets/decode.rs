//! Any bytes: `decode` returns Ok or a typed error, never panics; what decodes re-encodes
//! to something that decodes to the same value.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(env) = cairn_proto::decode(data) {
        let again = cairn_proto::decode(&cairn_proto::encode(&env)).expect("re-encoded message must decode");
        assert_eq!(again, env);
    }
});
