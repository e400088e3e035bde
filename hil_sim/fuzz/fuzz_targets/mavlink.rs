//! The simulator's MAVLink codec (`cairn_sim::codec`) on any bytes, never panicking:
//! - even first byte: the rest as a byte stream, pushed whole and in chunks (1 to 128
//!   bytes, from the first byte), and as one datagram. Chunking changes neither the frames
//!   nor the counts; every frame decoded re-encodes (`encode_v2`) to a frame that decodes to
//!   the same bytes again.
//! - odd first byte: sys, comp, seq, a 16-bit message id and a payload, framed with a valid
//!   CRC (`raw_frame_v2`), so the dialect's payload parsers get the bytes behind the CRC
//!   check; the frame is counted exactly once (decoded or malformed), and what decodes
//!   round-trips as above.
#![no_main]

use cairn_sim::codec::{FrameDecoder, encode_v2, raw_frame_v2};
use libfuzzer_sys::fuzz_target;
use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::MavMessage;

/// The decoder's limit on a buffered partial frame (`codec::MAX_BUFFER`).
const MAX_BUFFER: usize = 64 * 1024;

fn encoded(frames: &[(MavHeader, MavMessage)]) -> Vec<Vec<u8>> {
    frames
        .iter()
        .map(|(h, m)| {
            let mut out = Vec::new();
            encode_v2(&mut out, *h, m);
            out
        })
        .collect()
}

/// Re-encoding a decoded frame gives one frame that decodes and re-encodes identically.
fn round_trips(frames: &[(MavHeader, MavMessage)]) {
    for bytes in encoded(frames) {
        assert!(!bytes.is_empty(), "encode_v2 wrote nothing");
        let mut d = FrameDecoder::new();
        let again = d.push_datagram(&bytes);
        assert_eq!(
            again.len(),
            1,
            "re-encoded frame {bytes:02x?} decodes to {again:?}"
        );
        assert_eq!(encoded(&again)[0], bytes, "re-encoded frame changed");
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    if mode & 1 == 0 {
        let mut whole = FrameDecoder::new();
        let all = whole.push(rest);
        let mut chunked = FrameDecoder::new();
        let mut got = Vec::new();
        for c in rest.chunks(1 + usize::from(mode >> 1)) {
            got.extend(chunked.push(c));
        }
        if rest.len() <= MAX_BUFFER {
            assert_eq!(encoded(&got), encoded(&all), "chunking changed the frames");
            assert_eq!(chunked.stats, whole.stats, "chunking changed the counts");
        }
        let mut dg = FrameDecoder::new();
        let frames = dg.push_datagram(rest);
        assert_eq!(encoded(&frames), encoded(&all));
        round_trips(&all);
    } else {
        let Some((&[sys, comp, seq, lo, hi], payload)) = rest.split_first_chunk::<5>() else {
            return;
        };
        let id = u32::from(u16::from_le_bytes([lo, hi]));
        let Some(frame) = raw_frame_v2(sys, comp, seq, id, payload) else {
            return;
        };
        let mut d = FrameDecoder::new();
        let frames = d.push_datagram(&frame);
        assert_eq!(
            d.stats.frames + d.stats.malformed,
            1,
            "a well-framed message counted as {:?}",
            d.stats
        );
        assert_eq!(frames.len() as u64, d.stats.frames);
        round_trips(&frames);
    }
});
