//! MAVLink 2 signing at the link edge: the key, checking each frame in before
//! [`Autopilot::handle`], signing each frame out; the checks are [`crate::signing`]'s.

use cairn_proto::MissionTime;
use mavlink::Message;
use mavlink::dialects::ardupilotmega::*;

use super::Autopilot;
use crate::codec::Frame;
use crate::signing::{Refusal, VehicleSigning};

impl Autopilot {
    /// Turns MAVLink 2 signing on with `key` (link id 0), or off with `None`: from then on
    /// frames are given to [`Self::handle_frame`] and sent with [`Self::encode`].
    pub fn set_signing_key(&mut self, key: Option<[u8; 32]>) {
        self.signing = key.map(|k| VehicleSigning::new(k, 0, 0));
    }

    /// Whether a signing key is set.
    pub fn signing(&self) -> bool {
        self.signing.is_some()
    }

    /// A frame from the link at signing time `now_ts` (10 µs units since 2015,
    /// [`crate::signing::timestamp_from_unix_us`]): with signing on, a frame that fails the
    /// checks of [`crate::signing`] is counted and dropped without an answer, as the
    /// firmwares do; the rest goes to [`Self::handle`]. Returns whether it was taken.
    pub fn handle_frame(&mut self, frame: &Frame, now: MissionTime, now_ts: u64) -> bool {
        if let Some(s) = self.signing.as_mut() {
            let st = &mut self.stats.signing;
            match s.check(frame, now_ts) {
                Ok(()) if frame.signature.is_some() => st.accepted += 1,
                Ok(()) => st.accepted_unsigned += 1,
                Err(r) => {
                    match r {
                        Refusal::Unsigned => st.refused_unsigned += 1,
                        Refusal::BadSignature => st.refused_bad_signature += 1,
                        Refusal::Replayed => st.refused_replayed += 1,
                    }
                    tracing::debug!(
                        sysid = self.sysid,
                        from = frame.header.system_id,
                        msg = frame.msg.message_name(),
                        refusal = ?r,
                        "MAVLink frame refused by signing"
                    );
                    return false;
                }
            }
        }
        self.handle(frame.header, &frame.msg, now);
        true
    }

    /// Appends `msg` to `out` as the next frame with sequence `seq`: signed at signing time
    /// `now_ts` when a key is set, else plain MAVLink 2.
    pub fn encode(&mut self, out: &mut Vec<u8>, seq: u8, msg: &MavMessage, now_ts: u64) {
        let h = self.header(seq);
        match self.signing.as_mut() {
            Some(s) => s.sign(out, h, msg, now_ts),
            None => {
                crate::codec::encode_v2(out, h, msg);
            }
        }
    }
}
