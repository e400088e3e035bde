//! Sans-IO MAVLink framing: [`FrameDecoder`] turns arbitrary bytes (UDP datagrams or a TCP
//! stream) into `(header, message)` pairs and never panics; bad CRCs, unknown ids and
//! undecodable payloads are counted and skipped. [`encode_v2`] serialises with the
//! generated `mavlink` code. [`FrameDecoder::push_frames`] also keeps what a signed frame
//! carries ([`FrameSignature`]), so [`crate::signing`] can check it.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use serde::Serialize;

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;
/// Largest buffered partial frame kept for a stream (one max frame plus slack).
const MAX_BUFFER: usize = 64 * 1024;

/// What the decoder saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct DecodeStats {
    pub frames: u64,
    pub bad_crc: u64,
    pub unknown_id: u64,
    pub malformed: u64,
    /// Bytes skipped while hunting for a start marker.
    pub garbage_bytes: u64,
}

/// One decoded frame with what signing needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub version: MavlinkVersion,
    pub header: MavHeader,
    pub msg: MavMessage,
    /// The signature block of a signed MAVLink 2 frame; `None` for unsigned and MAVLink 1.
    pub signature: Option<FrameSignature>,
}

/// A signed MAVLink 2 frame's link id and timestamp, and its bytes to check the signature.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameSignature {
    pub link_id: u8,
    /// 10 µs units since 2015-01-01 00:00 UTC (48 bits).
    pub timestamp: u64,
    raw: Vec<u8>,
}

impl FrameSignature {
    /// Whether the frame's signature is the one `key` makes (rust-mavlink's SHA-256-48 of key,
    /// header, payload, CRC, link id and timestamp).
    pub fn verify(&self, key: &[u8; 32]) -> bool {
        let mut m = MAVLinkV2MessageRaw::new();
        let n = self.raw.len().min(m.as_slice().len());
        m.as_mut_slice()[..n].copy_from_slice(&self.raw[..n]);
        let mut expected = [0u8; 6];
        m.calculate_signature(key, &mut expected);
        m.signature_value() == expected
    }
}

/// Incremental decoder for one byte stream.
#[derive(Debug, Default, Clone)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    pub stats: DecodeStats,
}

/// CRC-16/MCRF4XX (X.25) as MAVLink uses it.
fn crc_accumulate(mut crc: u16, b: u8) -> u16 {
    let mut tmp = b ^ (crc as u8);
    tmp ^= tmp << 4;
    crc = (crc >> 8) ^ (u16::from(tmp) << 8) ^ (u16::from(tmp) << 3) ^ (u16::from(tmp) >> 4);
    crc
}

fn crc(data: &[u8], extra: u8) -> u16 {
    let mut c = 0xFFFFu16;
    for &b in data {
        c = crc_accumulate(c, b);
    }
    crc_accumulate(c, extra)
}

impl FrameDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends bytes and returns every complete frame now available.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<(MavHeader, MavMessage)> {
        self.push_frames(bytes)
            .into_iter()
            .map(|f| (f.header, f.msg))
            .collect()
    }

    /// Decodes one datagram in isolation (UDP): leftovers are dropped.
    pub fn push_datagram(&mut self, bytes: &[u8]) -> Vec<(MavHeader, MavMessage)> {
        self.push_datagram_frames(bytes)
            .into_iter()
            .map(|f| (f.header, f.msg))
            .collect()
    }

    /// [`Self::push_datagram`] with each frame's version and signature.
    pub fn push_datagram_frames(&mut self, bytes: &[u8]) -> Vec<Frame> {
        let out = self.push_frames(bytes);
        if !self.buf.is_empty() {
            self.stats.malformed += 1;
            self.buf.clear();
        }
        out
    }

    /// [`Self::push`] with each frame's version and signature.
    pub fn push_frames(&mut self, bytes: &[u8]) -> Vec<Frame> {
        self.buf.extend_from_slice(bytes);
        let mut out = Vec::new();
        let mut pos = 0usize;
        loop {
            // Hunt for a start marker.
            let Some(off) = self.buf[pos..]
                .iter()
                .position(|b| *b == STX_V1 || *b == STX_V2)
            else {
                self.stats.garbage_bytes += (self.buf.len() - pos) as u64;
                pos = self.buf.len();
                break;
            };
            self.stats.garbage_bytes += off as u64;
            pos += off;
            let rest = &self.buf[pos..];
            match Self::frame_len(rest) {
                None => break, // need more bytes
                Some(len) if rest.len() < len => break,
                Some(len) => {
                    match Self::decode_frame(&mut self.stats, &rest[..len]) {
                        Ok(Some(f)) => {
                            out.push(f);
                            pos += len;
                        }
                        Ok(None) => pos += len,
                        // Bad CRC: this marker was not a frame start; resync one byte on.
                        Err(()) => pos += 1,
                    }
                }
            }
        }
        self.buf.drain(..pos);
        if self.buf.len() > MAX_BUFFER {
            self.stats.garbage_bytes += self.buf.len() as u64;
            self.buf.clear();
        }
        out
    }

    fn frame_len(b: &[u8]) -> Option<usize> {
        let stx = *b.first()?;
        let plen = usize::from(*b.get(1)?);
        if stx == STX_V1 {
            Some(6 + plen + 2)
        } else {
            let flags = *b.get(2)?;
            let sig = if flags & IFLAG_SIGNED != 0 { 13 } else { 0 };
            Some(10 + plen + 2 + sig)
        }
    }

    /// `Err` = CRC mismatch (resync); `Ok(None)` = valid frame we cannot use.
    fn decode_frame(stats: &mut DecodeStats, f: &[u8]) -> Result<Option<Frame>, ()> {
        let (version, seq, sys, comp, id, payload, crc_body, crc_rx) = if f[0] == STX_V1 {
            let plen = usize::from(f[1]);
            let body = &f[1..6 + plen];
            let rx = u16::from_le_bytes([f[6 + plen], f[7 + plen]]);
            (
                MavlinkVersion::V1,
                f[2],
                f[3],
                f[4],
                u32::from(f[5]),
                &f[6..6 + plen],
                body,
                rx,
            )
        } else {
            let plen = usize::from(f[1]);
            let flags = f[2];
            if flags & !IFLAG_SIGNED != 0 {
                // Unknown incompatibility flags: the spec says drop the frame.
                stats.malformed += 1;
                return Ok(None);
            }
            let id = u32::from_le_bytes([f[7], f[8], f[9], 0]);
            let body = &f[1..10 + plen];
            let rx = u16::from_le_bytes([f[10 + plen], f[11 + plen]]);
            (
                MavlinkVersion::V2,
                f[4],
                f[5],
                f[6],
                id,
                &f[10..10 + plen],
                body,
                rx,
            )
        };
        let extra = match MavMessage::default_message_from_id(id) {
            Some(_) => MavMessage::extra_crc(id),
            None => {
                // Cannot verify without CRC_EXTRA; treat as unknown (the spec's rule).
                stats.unknown_id += 1;
                return Ok(None);
            }
        };
        if crc(crc_body, extra) != crc_rx {
            stats.bad_crc += 1;
            return Err(());
        }
        match MavMessage::parse(version, id, payload) {
            Ok(msg) => {
                stats.frames += 1;
                let signature =
                    (version == MavlinkVersion::V2 && f[2] & IFLAG_SIGNED != 0).then(|| {
                        let s = 10 + usize::from(f[1]) + 2;
                        let mut ts = [0u8; 8];
                        ts[..6].copy_from_slice(&f[s + 1..s + 7]);
                        FrameSignature {
                            link_id: f[s],
                            timestamp: u64::from_le_bytes(ts),
                            raw: f.to_vec(),
                        }
                    });
                Ok(Some(Frame {
                    version,
                    header: MavHeader {
                        system_id: u32::from(sys),
                        component_id: comp,
                        sequence: seq,
                    },
                    msg,
                    signature,
                }))
            }
            Err(_) => {
                stats.malformed += 1;
                Ok(None)
            }
        }
    }
}

/// Builds an unsigned MAVLink 2 frame around an arbitrary payload with a correct CRC
/// (for fuzzing the parsers behind the CRC check). `None` for ids outside the dialect.
pub fn raw_frame_v2(sys: u8, comp: u8, seq: u8, msgid: u32, payload: &[u8]) -> Option<Vec<u8>> {
    MavMessage::default_message_from_id(msgid)?;
    let payload = &payload[..payload.len().min(255)];
    let id = msgid.to_le_bytes();
    let mut f = vec![
        STX_V2,
        payload.len() as u8,
        0,
        0,
        seq,
        sys,
        comp,
        id[0],
        id[1],
        id[2],
    ];
    f.extend_from_slice(payload);
    let c = crc(&f[1..], MavMessage::extra_crc(msgid));
    f.extend_from_slice(&c.to_le_bytes());
    Some(f)
}

/// Serialises `msg` as a MAVLink 2 frame appended to `out`; returns its length.
pub fn encode_v2(out: &mut Vec<u8>, header: MavHeader, msg: &MavMessage) -> usize {
    // Writing into a Vec cannot fail.
    mavlink::write_v2_msg(out, header, msg).unwrap_or(0)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::*;

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 7,
            mavtype: MavType::MAV_TYPE_GCS,
            ..Default::default()
        })
    }

    #[test]
    fn decodes_split_and_concatenated_frames_and_counts_garbage() {
        let h = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 4,
        };
        let mut bytes = vec![0x00, 0x13];
        encode_v2(&mut bytes, h, &hb());
        let mut v1 = Vec::new();
        mavlink::write_v1_msg(&mut v1, h, &hb()).unwrap();
        bytes.extend_from_slice(&v1);
        let mut d = FrameDecoder::new();
        let (a, b) = bytes.split_at(7);
        let mut got = d.push(a);
        got.extend(d.push(b));
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].0, h);
        assert!(matches!(got[1].1, MavMessage::HEARTBEAT(ref x) if x.custom_mode == 7));
        assert_eq!(d.stats.garbage_bytes, 2);
    }

    #[test]
    fn bad_crc_and_unknown_ids_are_counted() {
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let mut bytes = Vec::new();
        encode_v2(&mut bytes, h, &hb());
        let n = bytes.len();
        bytes[n - 1] ^= 0xFF;
        let mut d = FrameDecoder::new();
        assert!(d.push_datagram(&bytes).is_empty());
        assert_eq!(d.stats.bad_crc, 1);
        // A frame with an id that is in no dialect.
        let frame = [0xFD, 0, 0, 0, 0, 1, 1, 0xFF, 0xFF, 0x7F, 0, 0];
        assert!(d.push_datagram(&frame).is_empty());
        assert_eq!(d.stats.unknown_id, 1);
    }
}
