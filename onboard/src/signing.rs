//! MAVLink 2 message signing on the flight-controller link
//! (<https://mavlink.io/en/guide/message_signing.html>).
//!
//! With `[autopilot.signing] key_file` set, the agent signs every frame it sends and accepts
//! only frames signed with the same key whose timestamp is newer than the last accepted on
//! their stream (link id, system, component), a new stream no more than a minute behind the
//! newest timestamp known. Everything else (unsigned, MAVLink 1, another key, a replay) is
//! refused with its reason and counted as a rejected MAVLink frame.
//!
//! Sans-IO cores: [`Signer`] (outgoing, with the persisted timestamp) and [`Verifier`]
//! (incoming); the caller gives the wall clock as a signing timestamp
//! ([`timestamp_from_unix_us`]). The signature itself is rust-mavlink's
//! (`MAVLinkV2MessageRaw::calculate_signature`, feature `mav2-message-signing`); its
//! `SigningData` is not used because it cannot start from a persisted timestamp.
//!
//! The timestamp never goes backwards, across restarts too: [`Signer::poll_persist`] asks
//! for a high-water mark a minute ahead to be written (and synced) before a timestamp beyond
//! the last one written is sent, so after a crash the agent restarts from at least every
//! timestamp it may have used; at a clean stop [`Signer::current`] is written. On start the
//! timestamp is `max(persisted, now)`. A companion computer whose clock starts in 1970 (no
//! RTC) therefore still signs with newer timestamps than before its reboot.
//!
//! IO (the key file with its permission check, the timestamp file) is in the free functions
//! at the bottom, used by the shell and by `cairn-onboard signing setup`.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::field_error::FieldError;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, Message};
use serde::{Deserialize, Serialize};

/// 10 µs units from 1970-01-01 to 2015-01-01, the signing epoch.
const EPOCH_2015_10US: u64 = 1_420_070_400 * 100_000;
/// A new stream may start at most this far behind the newest timestamp (one minute).
const NEW_STREAM_WINDOW: u64 = 60 * 100_000;
/// How far ahead of the timestamp in use the persisted high-water mark is (one minute).
const RESERVE: u64 = 60 * 100_000;
const IFLAG_SIGNED: u8 = 0x01;

/// `[autopilot.signing]`: MAVLink 2 signing of the flight-controller link.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SigningConfig {
    /// The 32-byte secret key: a file of exactly 32 bytes, or of 64 hex digits (what
    /// `cairn-onboard signing setup --generate` writes). It must be readable by its owner
    /// only (mode 0600 or 0400), else the agent refuses to start. Unset = signing off
    /// (frames sent unsigned, unsigned frames accepted).
    pub key_file: Option<PathBuf>,
    /// Where the signing timestamp is kept across restarts; unset = the key file's path with
    /// `.timestamp` appended. Created if missing.
    pub timestamp_file: Option<PathBuf>,
    /// Our link id in every signature (0-255); the flight controller tracks replays per
    /// link id, system and component.
    pub link_id: u8,
}

impl SigningConfig {
    /// Checks the fields; `prefix` names the table (e.g. `autopilot.signing`).
    pub fn validate(&self, prefix: &str) -> Result<(), FieldError> {
        if self.key_file.is_none() && self.timestamp_file.is_some() {
            return Err(FieldError::new(
                format!("{prefix}.timestamp_file"),
                "is set but key_file is not (signing is off)",
            ));
        }
        if let Some(p) = &self.key_file
            && p.as_os_str().is_empty()
        {
            return Err(FieldError::new(format!("{prefix}.key_file"), "is empty"));
        }
        Ok(())
    }

    /// The timestamp file: `timestamp_file`, else `KEY_FILE.timestamp`.
    pub fn timestamp_path(&self) -> Option<PathBuf> {
        self.timestamp_file.clone().or_else(|| {
            self.key_file.as_ref().map(|k| {
                let mut s = k.as_os_str().to_owned();
                s.push(".timestamp");
                PathBuf::from(s)
            })
        })
    }
}

/// Errors of the key and timestamp files.
#[derive(Debug, thiserror::Error)]
pub enum SigningError {
    #[error("signing key file `{path}`: {reason}")]
    KeyFile { path: String, reason: String },
    #[error("signing timestamp file `{path}`: {reason}")]
    TimestampFile { path: String, reason: String },
}

/// The signing timestamp for a wall-clock time in µs since 1970 (0 before 2015).
pub fn timestamp_from_unix_us(unix_us: u64) -> u64 {
    (unix_us / 10).saturating_sub(EPOCH_2015_10US)
}

/// The signing timestamp of the system clock now.
pub fn timestamp_now() -> u64 {
    timestamp_from_unix_us(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(0),
    )
}

/// Signs outgoing frames; owns the timestamp.
pub struct Signer {
    key: [u8; 32],
    link_id: u8,
    /// The next timestamp that may be used.
    next: u64,
    /// The persisted high-water mark: no timestamp at or above it has been used.
    reserved: u64,
    /// A new high-water mark to write before the frame just signed is sent.
    to_persist: Option<u64>,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Signer")
            .field("key", &"<redacted>")
            .field("link_id", &self.link_id)
            .field("next", &self.next)
            .field("reserved", &self.reserved)
            .finish()
    }
}

impl Signer {
    /// Starts at `max(persisted, now_ts)`: `persisted` is what the timestamp file held.
    pub fn new(key: [u8; 32], link_id: u8, persisted: Option<u64>, now_ts: u64) -> Self {
        let next = persisted.unwrap_or(0).max(now_ts);
        Self {
            key,
            link_id,
            next,
            reserved: next,
            to_persist: None,
        }
    }

    /// `msg` as a signed MAVLink 2 frame. Before sending it, write what
    /// [`Self::poll_persist`] returns.
    pub fn sign(
        &mut self,
        header: MavHeader,
        msg: &MavMessage,
        now_ts: u64,
    ) -> MAVLinkV2MessageRaw {
        let ts = self.next.max(now_ts);
        self.next = ts + 1;
        if self.next > self.reserved.saturating_sub(RESERVE / 2) {
            self.reserved = self.next + RESERVE;
            self.to_persist = Some(self.reserved);
        }
        sign_frame(&self.key, self.link_id, ts, header, msg)
    }

    /// A high-water mark to write (and sync) to the timestamp file before the last signed
    /// frame leaves; about once every 30 s of signing.
    pub fn poll_persist(&mut self) -> Option<u64> {
        self.to_persist.take()
    }

    /// The next timestamp: what to write at a clean stop.
    pub fn current(&self) -> u64 {
        self.next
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

/// Why a received frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("unsigned frame (signing is on)")]
    Unsigned,
    #[error("signature does not match the key")]
    BadSignature,
    #[error("timestamp not newer than the last on its stream (replay)")]
    Replayed,
    #[error("new stream more than a minute behind the newest timestamp")]
    StaleStream,
    #[error("undecodable payload: {0}")]
    Undecodable(&'static str),
}

/// Checks incoming frames.
pub struct Verifier {
    key: [u8; 32],
    streams: HashMap<(u8, u32, u8), u64>,
    newest: u64,
}

impl std::fmt::Debug for Verifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Verifier")
            .field("key", &"<redacted>")
            .field("streams", &self.streams.len())
            .field("newest", &self.newest)
            .finish()
    }
}

impl Verifier {
    pub fn new(key: [u8; 32]) -> Self {
        Self {
            key,
            streams: HashMap::new(),
            newest: 0,
        }
    }

    /// Checks `raw` at signing time `now_ts` and decodes it; an accepted frame advances its
    /// stream.
    pub fn accept(
        &mut self,
        raw: &MAVLinkMessageRaw,
        now_ts: u64,
    ) -> Result<(MavHeader, MavMessage), Refusal> {
        let MAVLinkMessageRaw::V2(m) = raw else {
            return Err(Refusal::Unsigned);
        };
        if m.incompatibility_flags() & IFLAG_SIGNED == 0 {
            return Err(Refusal::Unsigned);
        }
        let stream = (m.signature_link_id(), m.system_id(), m.component_id());
        let ts = m.signature_timestamp();
        let newest = self.newest.max(now_ts);
        match self.streams.get(&stream) {
            Some(last) if ts <= *last => return Err(Refusal::Replayed),
            None if ts.saturating_add(NEW_STREAM_WINDOW) < newest => {
                return Err(Refusal::StaleStream);
            }
            _ => {}
        }
        let mut sig = [0u8; 6];
        m.calculate_signature(&self.key, &mut sig);
        if sig != m.signature_value() {
            return Err(Refusal::BadSignature);
        }
        let msg = MavMessage::parse(mavlink::MavlinkVersion::V2, m.message_id(), m.payload())
            .map_err(|_| Refusal::Undecodable("payload does not parse"))?;
        self.streams.insert(stream, ts);
        self.newest = newest.max(ts);
        Ok((
            MavHeader {
                system_id: m.system_id(),
                component_id: m.component_id(),
                sequence: m.sequence(),
            },
            msg,
        ))
    }
}

/// How many refused frames a second are reported one by one ([`RefusalLog`]).
pub const REFUSALS_PER_SECOND: u32 = 10;

/// Keeps a flood of refused frames (an injector on the link) from filling the flight log:
/// at most [`REFUSALS_PER_SECOND`] a second are reported, the rest counted into the next
/// report. Sans-IO: `now` is any monotonic time.
#[derive(Debug, Default)]
pub struct RefusalLog {
    window: Option<std::time::Duration>,
    in_window: u32,
    suppressed: u64,
}

impl RefusalLog {
    /// A refusal at `now`: `Some(n)` = report it, with `n` refusals not reported since the
    /// last report; `None` = count it silently.
    pub fn admit(&mut self, now: std::time::Duration) -> Option<u64> {
        let second = std::time::Duration::from_secs(1);
        if self.window.is_none_or(|w| now.saturating_sub(w) >= second) {
            self.window = Some(now);
            self.in_window = 0;
        }
        if self.in_window < REFUSALS_PER_SECOND {
            self.in_window += 1;
            Some(std::mem::take(&mut self.suppressed))
        } else {
            self.suppressed += 1;
            None
        }
    }
}

/// The SETUP_SIGNING that gives `target` the key, its timestamp starting at `initial_ts`.
pub fn setup_signing_message(
    target_system: u8,
    target_component: u8,
    key: [u8; 32],
    initial_ts: u64,
) -> MavMessage {
    MavMessage::SETUP_SIGNING(mavlink::dialects::ardupilotmega::SETUP_SIGNING_DATA {
        initial_timestamp: initial_ts,
        target_system,
        target_component,
        secret_key: key,
    })
}

// ------------------------------------------------------------------------------- files

/// A key file's contents: exactly 32 bytes, or 64 hex digits (the one parser, shared with
/// the simulator).
pub use cairn_proto::signing_key::{KeyParseError, parse_key};

fn key_err(path: &Path, reason: impl Into<String>) -> SigningError {
    SigningError::KeyFile {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Reads a key file, refusing one its group or others may access (0600 or 0400 only).
pub fn read_key_file(path: &Path) -> Result<[u8; 32], SigningError> {
    let meta = std::fs::metadata(path).map_err(|e| key_err(path, e.to_string()))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(key_err(
                path,
                format!(
                    "mode {mode:04o} lets others read it; it must be readable by its owner only \
                     (chmod 600 {})",
                    path.display()
                ),
            ));
        }
    }
    #[cfg(not(unix))]
    let _ = meta;
    let bytes = std::fs::read(path).map_err(|e| key_err(path, e.to_string()))?;
    let key = parse_key(&bytes).map_err(|r| key_err(path, r.to_string()))?;
    if key == [0; 32] {
        return Err(key_err(
            path,
            "an all-zero key turns signing off on ArduPilot",
        ));
    }
    Ok(key)
}

/// Writes a new random key (64 hex digits, from `/dev/urandom`) to `path`, created with mode
/// 0600; refuses to overwrite an existing file.
pub fn generate_key_file(path: &Path) -> Result<[u8; 32], SigningError> {
    let mut key = [0u8; 32];
    {
        use std::io::Read;
        let mut r = std::fs::File::open("/dev/urandom")
            .map_err(|e| key_err(path, format!("/dev/urandom: {e}")))?;
        r.read_exact(&mut key)
            .map_err(|e| key_err(path, format!("/dev/urandom: {e}")))?;
    }
    let mut opts = std::fs::OpenOptions::new();
    opts.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        opts.mode(0o600);
    }
    let mut f = opts.open(path).map_err(|e| key_err(path, e.to_string()))?;
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    f.write_all(format!("{hex}\n").as_bytes())
        .and_then(|()| f.sync_all())
        .map_err(|e| key_err(path, e.to_string()))?;
    Ok(key)
}

fn ts_err(path: &Path, reason: impl Into<String>) -> SigningError {
    SigningError::TimestampFile {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

/// The persisted timestamp, `None` if the file does not exist yet.
pub fn read_timestamp(path: &Path) -> Result<Option<u64>, SigningError> {
    match std::fs::read_to_string(path) {
        Ok(t) => t
            .trim()
            .parse::<u64>()
            .map(Some)
            .map_err(|e| ts_err(path, format!("not a timestamp: {e}"))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(ts_err(path, e.to_string())),
    }
}

/// Writes `ts` to `path` durably (temporary file, sync, rename).
pub fn write_timestamp(path: &Path, ts: u64) -> Result<(), SigningError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let r = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(ts.to_string().as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    r.map_err(|e| ts_err(path, e.to_string()))
}

/// What the shell needs to sign a link.
#[derive(Debug)]
pub struct LinkKeys {
    pub signer: Signer,
    pub verifier: Verifier,
    /// Where [`Signer::poll_persist`]'s marks and the final timestamp go.
    pub timestamp_file: PathBuf,
}

/// Reads the key and the persisted timestamp of `cfg` and starts the signer at
/// `max(persisted, now_ts)`, writing that start first; `None` when signing is off.
pub fn open(cfg: &SigningConfig, now_ts: u64) -> Result<Option<LinkKeys>, SigningError> {
    let (Some(key_file), Some(timestamp_file)) = (&cfg.key_file, cfg.timestamp_path()) else {
        return Ok(None);
    };
    let key = read_key_file(key_file)?;
    let persisted = read_timestamp(&timestamp_file)?;
    let signer = Signer::new(key, cfg.link_id, persisted, now_ts);
    // Fails early (at start, not mid-flight) if the file cannot be written.
    write_timestamp(&timestamp_file, signer.current())?;
    Ok(Some(LinkKeys {
        signer,
        verifier: Verifier::new(key),
        timestamp_file,
    }))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::*;

    const KEY: [u8; 32] = [5; 32];
    const NOW: u64 = 400_000_000_000;

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 4,
            ..Default::default()
        })
    }

    fn hdr(sys: u32) -> MavHeader {
        MavHeader {
            system_id: sys,
            component_id: 1,
            sequence: 9,
        }
    }

    fn v2(raw: MAVLinkV2MessageRaw) -> MAVLinkMessageRaw {
        MAVLinkMessageRaw::V2(raw)
    }

    #[test]
    fn only_frames_signed_with_the_key_and_newer_on_their_stream_are_accepted() {
        let mut v = Verifier::new(KEY);
        let (h, m) = v
            .accept(&v2(sign_frame(&KEY, 0, NOW, hdr(1), &hb())), NOW)
            .unwrap();
        assert_eq!((h.system_id, h.sequence), (1, 9));
        assert!(matches!(m, MavMessage::HEARTBEAT(ref x) if x.custom_mode == 4));
        let again = v2(sign_frame(&KEY, 0, NOW, hdr(1), &hb()));
        assert_eq!(v.accept(&again, NOW).unwrap_err(), Refusal::Replayed);
        let other_key = v2(sign_frame(&[6; 32], 0, NOW + 1, hdr(1), &hb()));
        assert_eq!(
            v.accept(&other_key, NOW).unwrap_err(),
            Refusal::BadSignature
        );
        let mut plain = MAVLinkV2MessageRaw::new();
        plain.serialize_message(hdr(1), &hb());
        assert_eq!(v.accept(&v2(plain), NOW).unwrap_err(), Refusal::Unsigned);
        // A new stream (system 2) two minutes behind: refused; a second behind: accepted.
        let late = v2(sign_frame(&KEY, 0, NOW - 120 * 100_000, hdr(2), &hb()));
        assert_eq!(v.accept(&late, NOW).unwrap_err(), Refusal::StaleStream);
        let fine = v2(sign_frame(&KEY, 0, NOW - 100_000, hdr(2), &hb()));
        assert!(v.accept(&fine, NOW).is_ok());
        // The refused other-key frame did not advance the stream.
        assert!(
            v.accept(&v2(sign_frame(&KEY, 0, NOW + 1, hdr(1), &hb())), NOW)
                .is_ok()
        );
    }

    #[test]
    fn the_timestamp_starts_at_the_persisted_mark_when_the_clock_is_behind_and_is_persisted_ahead()
    {
        // The clock reads 1970 (no RTC) after a reboot: the persisted mark wins.
        let mut s = Signer::new(KEY, 2, Some(NOW), 0);
        let a = s.sign(hdr(1), &hb(), 0);
        assert_eq!((a.signature_timestamp(), a.signature_link_id()), (NOW, 2));
        // The first frame asks for a mark a minute ahead, written before it is sent.
        assert_eq!(s.poll_persist(), Some(NOW + 1 + RESERVE));
        let b = s.sign(hdr(1), &hb(), 0);
        assert_eq!(b.signature_timestamp(), NOW + 1);
        assert_eq!(s.poll_persist(), None, "within the reserved minute");
        // The clock jumps ahead: timestamps follow it and a new mark is asked for.
        let c = s.sign(hdr(1), &hb(), NOW + RESERVE);
        assert_eq!(c.signature_timestamp(), NOW + RESERVE);
        assert_eq!(s.poll_persist(), Some(NOW + RESERVE + 1 + RESERVE));
        assert_eq!(s.current(), NOW + RESERVE + 1);
        // A clock ahead of the persisted mark wins.
        let s = Signer::new(KEY, 0, Some(5), NOW);
        assert_eq!(s.current(), NOW);
        // What we sign, the verifier accepts.
        let mut v = Verifier::new(KEY);
        assert!(v.accept(&v2(c), NOW).is_ok());
    }

    #[test]
    fn restarts_never_reuse_a_timestamp() {
        let dir = tempfile::tempdir().unwrap();
        let ts_file = dir.path().join("k.timestamp");
        let mut used = Vec::new();
        let mut persisted = read_timestamp(&ts_file).unwrap();
        assert_eq!(persisted, None);
        for boot in 0..3 {
            // Each boot's clock reads zero; the second ends in a crash (no final write).
            let mut s = Signer::new(KEY, 0, persisted, 0);
            for _ in 0..5 {
                let f = s.sign(hdr(1), &hb(), 0);
                if let Some(mark) = s.poll_persist() {
                    write_timestamp(&ts_file, mark).unwrap();
                }
                used.push(f.signature_timestamp());
            }
            if boot != 1 {
                write_timestamp(&ts_file, s.current()).unwrap();
            }
            persisted = read_timestamp(&ts_file).unwrap();
        }
        assert!(used.windows(2).all(|w| w[0] < w[1]), "{used:?}");
    }

    #[test]
    fn key_files_must_be_private_and_well_formed() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("fc.key");
        let key = generate_key_file(&p).unwrap();
        assert_eq!(
            std::fs::metadata(&p).unwrap().permissions().mode() & 0o777,
            0o600
        );
        assert_eq!(read_key_file(&p).unwrap(), key);
        assert!(generate_key_file(&p).is_err(), "never overwrites a key");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = read_key_file(&p).unwrap_err().to_string();
        assert!(
            e.contains("fc.key") && e.contains("mode 0644") && e.contains("chmod 600"),
            "{e}"
        );
        let raw = dir.path().join("raw.key");
        std::fs::write(&raw, [3u8; 32]).unwrap();
        std::fs::set_permissions(&raw, std::fs::Permissions::from_mode(0o400)).unwrap();
        assert_eq!(read_key_file(&raw).unwrap(), [3; 32]);
        let short = dir.path().join("short.key");
        std::fs::write(&short, "abcd").unwrap();
        std::fs::set_permissions(&short, std::fs::Permissions::from_mode(0o600)).unwrap();
        let e = read_key_file(&short).unwrap_err().to_string();
        assert!(e.contains("neither 32 bytes nor 64 hex digits"), "{e}");
    }

    #[test]
    fn a_flood_of_refusals_is_reported_ten_a_second_and_the_rest_counted() {
        use std::time::Duration;
        let mut log = RefusalLog::default();
        let ms = Duration::from_millis;
        let reported: Vec<_> = (0..1000).filter_map(|i| log.admit(ms(i))).collect();
        // 10 in the first second, all with nothing suppressed before them.
        assert_eq!(reported, vec![0; 10]);
        // The next second's first report carries the 990 not reported.
        assert_eq!(log.admit(ms(1000)), Some(990));
        assert_eq!(log.admit(ms(1001)), Some(0));
    }

    #[test]
    fn config_names_the_timestamp_file_and_refuses_one_without_a_key() {
        let c = SigningConfig {
            key_file: Some("/etc/cairn/fc.key".into()),
            ..Default::default()
        };
        assert_eq!(
            c.timestamp_path(),
            Some(PathBuf::from("/etc/cairn/fc.key.timestamp"))
        );
        assert!(c.validate("autopilot.signing").is_ok());
        let bad = SigningConfig {
            timestamp_file: Some("t".into()),
            ..Default::default()
        };
        let e = bad.validate("autopilot.signing").unwrap_err();
        assert_eq!(e.field, "autopilot.signing.timestamp_file");
    }
}
