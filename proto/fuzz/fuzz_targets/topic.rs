//! Any topic string parses or errors, never panics; parsed topics rebuild to themselves.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(s) = std::str::from_utf8(data)
        && let Ok(t) = cairn_proto::topics::parse(s)
    {
        assert_eq!(cairn_proto::topics::topic(&t.mission, &t.node, t.channel), s);
    }
});
