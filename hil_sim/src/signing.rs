//! MAVLink 2 message signing as the flight controllers do it
//! (<https://mavlink.io/en/guide/message_signing.html>), sans-IO: the caller gives the wall
//! clock as a signing timestamp ([`timestamp_from_unix_us`]).
//!
//! With a key set, a vehicle signs everything it sends and accepts a received frame only if
//! it is signed with its key, and its timestamp is newer than the last one accepted from that
//! stream (link id, system, component) and, for a stream not seen before, no more than a
//! minute older than the newest timestamp known. Like ArduPilot (`accept_unsigned_callback`
//! off USB) and PX4 (`MAV_SIGN_CFG`), the one unsigned message accepted is RADIO_STATUS,
//! which the radio itself injects. SETUP_SIGNING (handled by [`crate::Autopilot`]) sets the
//! key; with signing on it must itself pass these checks; an all-zero key turns signing off,
//! as on ArduPilot.
//!
//! The signature is rust-mavlink's (`MAVLinkV2MessageRaw::calculate_signature`, feature
//! `mav2-message-signing`); the per-link state is kept here, since rust-mavlink's
//! `SigningData` cannot be given a start timestamp or report why a frame was refused.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use serde::Serialize;

use crate::codec::Frame;

/// 10 µs units from 1970-01-01 to 2015-01-01, the signing epoch.
const EPOCH_2015_10US: u64 = 1_420_070_400 * 100_000;
/// A new stream may start at most this far (10 µs units, one minute) behind the newest.
const NEW_STREAM_WINDOW: u64 = 60 * 100_000;

/// The signing timestamp for a wall-clock time in µs since 1970 (0 before 2015).
pub fn timestamp_from_unix_us(unix_us: u64) -> u64 {
    (unix_us / 10).saturating_sub(EPOCH_2015_10US)
}

/// Why a received frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Refusal {
    /// Unsigned (or MAVLink 1) and not RADIO_STATUS.
    Unsigned,
    /// Signed, but not with this vehicle's key.
    BadSignature,
    /// Timestamp not newer than the last accepted on its stream (a replay), or a new stream
    /// more than a minute behind.
    Replayed,
}

/// Counters of the signing checks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SigningStats {
    /// Signed frames accepted.
    pub accepted: u64,
    /// Unsigned RADIO_STATUS frames accepted.
    pub accepted_unsigned: u64,
    pub refused_unsigned: u64,
    pub refused_bad_signature: u64,
    pub refused_replayed: u64,
}

/// One vehicle's signing state.
#[derive(Clone)]
pub struct VehicleSigning {
    key: [u8; 32],
    link_id: u8,
    /// The next timestamp this vehicle may sign with.
    next: u64,
    /// Newest accepted timestamp per (link id, system, component).
    streams: HashMap<(u8, u8, u8), u64>,
    /// Newest timestamp known (sent or accepted).
    newest: u64,
}

impl std::fmt::Debug for VehicleSigning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VehicleSigning")
            .field("key", &"<redacted>")
            .field("link_id", &self.link_id)
            .field("next", &self.next)
            .field("streams", &self.streams.len())
            .finish()
    }
}

impl VehicleSigning {
    /// Signing with `key` on `link_id`, never with a timestamp below `initial_timestamp`.
    pub fn new(key: [u8; 32], link_id: u8, initial_timestamp: u64) -> Self {
        Self {
            key,
            link_id,
            next: initial_timestamp,
            streams: HashMap::new(),
            newest: initial_timestamp,
        }
    }

    /// Checks a received frame at signing time `now_ts`; an accepted signed frame advances
    /// its stream.
    pub fn check(&mut self, frame: &Frame, now_ts: u64) -> Result<(), Refusal> {
        let Some(sig) = &frame.signature else {
            return if matches!(frame.msg, MavMessage::RADIO_STATUS(_)) {
                Ok(())
            } else {
                Err(Refusal::Unsigned)
            };
        };
        let stream = (
            sig.link_id,
            frame.header.system_id.min(255) as u8,
            frame.header.component_id,
        );
        let newest = self.newest.max(now_ts);
        match self.streams.get(&stream) {
            Some(last) if sig.timestamp <= *last => return Err(Refusal::Replayed),
            None if sig.timestamp.saturating_add(NEW_STREAM_WINDOW) < newest => {
                return Err(Refusal::Replayed);
            }
            _ => {}
        }
        if !sig.verify(&self.key) {
            return Err(Refusal::BadSignature);
        }
        self.streams.insert(stream, sig.timestamp);
        self.newest = newest.max(sig.timestamp);
        Ok(())
    }

    /// Appends `msg` as a signed MAVLink 2 frame to `out`.
    pub fn sign(&mut self, out: &mut Vec<u8>, header: MavHeader, msg: &MavMessage, now_ts: u64) {
        let ts = self.next.max(now_ts);
        self.next = ts + 1;
        self.newest = self.newest.max(ts);
        out.extend_from_slice(sign_frame(&self.key, self.link_id, ts, header, msg).raw_bytes());
    }
}

/// `msg` as a MAVLink 2 frame signed with `key`, `link_id` and timestamp `ts`.
pub fn sign_frame(
    key: &[u8; 32],
    link_id: u8,
    ts: u64,
    header: MavHeader,
    msg: &MavMessage,
) -> MAVLinkV2MessageRaw {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message_for_signing(header, msg);
    *raw.signature_link_id_mut() = link_id;
    raw.signature_timestamp_bytes_mut()
        .copy_from_slice(&ts.to_le_bytes()[..6]);
    let mut sig = [0u8; 6];
    raw.calculate_signature(key, &mut sig);
    raw.signature_value_mut().copy_from_slice(&sig);
    raw
}

/// A key file's contents: exactly 32 bytes, or 64 hex digits (the one parser, shared with
/// the agent).
pub use cairn_proto::signing_key::{KeyParseError, parse_key};

/// Why a signing key file could not be used; names the file.
#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    /// The file could not be read.
    #[error("signing key file {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Its group or others may read or write it.
    #[error(
        "signing key file {shown} has mode {mode:04o}; it must be readable by its owner only \
         (chmod 600 {shown})",
        shown = path.display()
    )]
    Mode { path: PathBuf, mode: u32 },
    /// Its contents are not a key.
    #[error("signing key file {}: {source}", path.display())]
    Parse {
        path: PathBuf,
        #[source]
        source: KeyParseError,
    },
}

/// Reads a key file, refusing one that its group or others may read or write (it must be
/// mode 0600 or 0400, as SSH requires of private keys).
pub fn read_key_file(path: &Path) -> Result<[u8; 32], KeyFileError> {
    let io = |source| KeyFileError::Io {
        path: path.to_owned(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(io)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(KeyFileError::Mode {
                path: path.to_owned(),
                mode,
            });
        }
    }
    #[cfg(not(unix))]
    let _ = meta;
    let bytes = std::fs::read(path).map_err(io)?;
    parse_key(&bytes).map_err(|source| KeyFileError::Parse {
        path: path.to_owned(),
        source,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::codec::FrameDecoder;
    use mavlink::Message;
    use mavlink::dialects::ardupilotmega::*;

    const KEY: [u8; 32] = [7; 32];
    const NOW: u64 = 400_000_000_000;

    fn hdr() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 191,
            sequence: 0,
        }
    }

    fn disarm() -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        })
    }

    fn frame(bytes: &[u8]) -> Frame {
        let mut f = FrameDecoder::new().push_datagram_frames(bytes);
        assert_eq!(f.len(), 1);
        f.remove(0)
    }

    fn signed(key: &[u8; 32], ts: u64, msg: &MavMessage) -> Frame {
        frame(sign_frame(key, 0, ts, hdr(), msg).raw_bytes())
    }

    #[test]
    fn only_signed_frames_newer_on_their_stream_are_accepted() {
        let mut s = VehicleSigning::new(KEY, 0, 0);
        assert_eq!(s.check(&signed(&KEY, NOW, &disarm()), NOW), Ok(()));
        // The same frame again, and an older one: replays.
        assert_eq!(
            s.check(&signed(&KEY, NOW, &disarm()), NOW),
            Err(Refusal::Replayed)
        );
        assert_eq!(
            s.check(&signed(&KEY, NOW - 5, &disarm()), NOW),
            Err(Refusal::Replayed)
        );
        assert_eq!(s.check(&signed(&KEY, NOW + 1, &disarm()), NOW), Ok(()));
        // Another key; unsigned; an unsigned RADIO_STATUS is let through.
        assert_eq!(
            s.check(&signed(&[8; 32], NOW + 2, &disarm()), NOW),
            Err(Refusal::BadSignature)
        );
        let mut plain = Vec::new();
        crate::codec::encode_v2(&mut plain, hdr(), &disarm());
        assert_eq!(s.check(&frame(&plain), NOW), Err(Refusal::Unsigned));
        let mut radio = Vec::new();
        crate::codec::encode_v2(
            &mut radio,
            hdr(),
            &MavMessage::RADIO_STATUS(RADIO_STATUS_DATA::default()),
        );
        assert_eq!(s.check(&frame(&radio), NOW), Ok(()));
        // A new stream (another component) two minutes behind is refused, one second is not.
        let mut h = hdr();
        h.component_id = 190;
        let late = |ts| frame(sign_frame(&KEY, 0, ts, h, &disarm()).raw_bytes());
        assert_eq!(
            s.check(&late(NOW - 120 * 100_000), NOW),
            Err(Refusal::Replayed)
        );
        assert_eq!(s.check(&late(NOW - 100_000), NOW), Ok(()));
    }

    #[test]
    fn a_tampered_payload_fails_the_signature() {
        let mut bytes = sign_frame(&KEY, 0, NOW, hdr(), &disarm())
            .raw_bytes()
            .to_vec();
        // Flip a payload bit and fix the CRC so the frame still decodes.
        bytes[10] ^= 1;
        let plen = usize::from(bytes[1]);
        let crc = mavlink::calculate_crc(&bytes[1..10 + plen], MavMessage::extra_crc(76));
        bytes[10 + plen..12 + plen].copy_from_slice(&crc.to_le_bytes());
        let mut s = VehicleSigning::new(KEY, 0, 0);
        assert_eq!(s.check(&frame(&bytes), NOW), Err(Refusal::BadSignature));
    }

    #[test]
    fn outgoing_timestamps_never_go_backwards() {
        let mut s = VehicleSigning::new(KEY, 3, NOW + 1000);
        let mut out = Vec::new();
        s.sign(&mut out, hdr(), &disarm(), NOW);
        let a = frame(&out).signature.unwrap();
        out.clear();
        s.sign(&mut out, hdr(), &disarm(), NOW);
        let b = frame(&out).signature.unwrap();
        assert_eq!(
            (a.link_id, a.timestamp, b.timestamp),
            (3, NOW + 1000, NOW + 1001)
        );
        assert!(b.verify(&KEY) && !b.verify(&[0; 32]));
    }

    #[test]
    fn key_files_are_32_bytes_or_64_hex_digits_and_private() {
        assert_eq!(parse_key(&[1; 32]), Ok([1; 32]));
        assert_eq!(
            parse_key(format!("{}\n", "0a".repeat(32)).as_bytes()),
            Ok([10; 32])
        );
        assert!(parse_key(b"short").is_err());
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("k");
        std::fs::write(&p, "ff".repeat(32)).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
            let e = read_key_file(&p).unwrap_err().to_string();
            assert!(e.contains("mode 0644") && e.contains("chmod 600"), "{e}");
            let shown = p.display();
            assert_eq!(
                e,
                format!(
                    "signing key file {shown} has mode 0644; it must be readable by its owner \
                     only (chmod 600 {shown})"
                )
            );
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        }
        assert_eq!(read_key_file(&p).unwrap(), [0xff; 32]);
        std::fs::write(&p, "abcd").unwrap();
        assert_eq!(
            read_key_file(&p).unwrap_err().to_string(),
            format!(
                "signing key file {}: 4 bytes: neither 32 bytes nor 64 hex digits",
                p.display()
            )
        );
    }

    #[test]
    fn setup_signing_turns_signing_on_and_then_unsigned_commands_are_ignored() {
        use crate::{Autopilot, SimConfig};
        use cairn_proto::MissionTime;
        let mut ap = Autopilot::new(&SimConfig::default(), 0, MissionTime::ZERO);
        let now = MissionTime::from_millis(1000);
        let plain = |m: &MavMessage| {
            let mut b = Vec::new();
            crate::codec::encode_v2(&mut b, hdr(), m);
            frame(&b)
        };
        let acks = |ap: &mut Autopilot| {
            ap.drain_outgoing()
                .filter(|m| matches!(m, MavMessage::COMMAND_ACK(_)))
                .count()
        };
        // No key yet: an unsigned SETUP_SIGNING is taken (the trusted set-up link).
        ap.handle_frame(
            &plain(&MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
                initial_timestamp: NOW,
                target_system: 1,
                target_component: 1,
                secret_key: KEY,
            })),
            now,
            NOW,
        );
        assert!(ap.signing());
        // Everything it sends from now on is signed with the key, at or after NOW.
        let mut out = Vec::new();
        ap.encode(
            &mut out,
            0,
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
            0,
        );
        let sig = frame(&out).signature.unwrap();
        assert!(sig.verify(&KEY) && sig.timestamp >= NOW);
        // An unsigned disarm and a wrongly signed one: no answer, counted.
        ap.drain_outgoing().for_each(drop);
        ap.handle_frame(&plain(&disarm()), now, NOW);
        ap.handle_frame(&signed(&[9; 32], NOW + 1, &disarm()), now, NOW);
        assert_eq!(acks(&mut ap), 0);
        assert_eq!(ap.stats.signing.refused_unsigned, 1);
        assert_eq!(ap.stats.signing.refused_bad_signature, 1);
        // Signed with the key: answered.
        ap.handle_frame(&signed(&KEY, NOW + 2, &disarm()), now, NOW);
        assert_eq!(acks(&mut ap), 1);
        assert_eq!(ap.stats.signing.accepted, 1);
        // An unsigned SETUP_SIGNING cannot take signing away; a signed all-zero key can.
        let off = MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        ap.handle_frame(&plain(&off), now, NOW);
        assert!(ap.signing());
        ap.handle_frame(&signed(&KEY, NOW + 3, &off), now, NOW);
        assert!(!ap.signing());
    }

    #[test]
    fn the_signing_epoch_is_2015() {
        assert_eq!(timestamp_from_unix_us(1_420_070_400_000_000), 0);
        assert_eq!(timestamp_from_unix_us(1_420_070_401_000_000), 100_000);
        assert_eq!(timestamp_from_unix_us(5), 0);
    }
}
