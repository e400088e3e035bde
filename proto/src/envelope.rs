//! The header every message travels in.

use crate::ids::{MessageId, NodeId};
use crate::messages::Message;
use crate::time::MissionTime;
use serde::{Deserialize, Serialize};

/// The wire schema version. Bump it on any incompatible change; decoders refuse others.
pub const SCHEMA_VERSION: u32 = 1;

/// One message with its header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Envelope {
    /// Always [`SCHEMA_VERSION`] when encoded by this crate.
    pub schema: u32,
    /// Unique per message; receivers de-duplicate on it.
    pub id: MessageId,
    pub sender: NodeId,
    /// Per-sender counter, increasing by one per message sent (gaps reveal losses). Drones
    /// start each process at `boot_count << 32`, so it never goes backwards across restarts;
    /// a stored message re-sent by a later process takes a number of that process.
    pub seq: u64,
    /// When this transmission was sent on the sender's mission clock (re-sends are stamped
    /// again): what the receivers' time window ([`crate::window`]) measures.
    pub mission_time: MissionTime,
    /// Wall-clock time (Unix ms) where the sender has one, for correlating with other logs.
    pub wall_time_unix_ms: Option<u64>,
    pub message: Message,
}

impl Envelope {
    pub fn new(
        id: MessageId,
        sender: NodeId,
        seq: u64,
        mission_time: MissionTime,
        message: Message,
    ) -> Self {
        Self {
            schema: SCHEMA_VERSION,
            id,
            sender,
            seq,
            mission_time,
            wall_time_unix_ms: None,
            message,
        }
    }
}
