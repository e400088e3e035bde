//! Identifiers. Drone and mission ids appear in MQTT topics, so they are restricted to
//! `[a-z0-9_-]`, 1 to 32 characters; clue, task and approval ids are unique per mission.

use serde::{Deserialize, Serialize};
use std::fmt;
use uuid::Uuid;

/// Why an id string was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid {kind} `{value}`: {reason}")]
pub struct IdError {
    pub kind: &'static str,
    pub value: String,
    pub reason: &'static str,
}

fn check_topic_safe(kind: &'static str, s: &str) -> Result<(), IdError> {
    let err = |reason| IdError {
        kind,
        value: s.to_owned(),
        reason,
    };
    if s.is_empty() || s.len() > 32 {
        return Err(err("must be 1 to 32 characters"));
    }
    if !s
        .bytes()
        .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_')
    {
        return Err(err("only a-z, 0-9, '-' and '_' are allowed"));
    }
    if s == "gcs" {
        return Err(err("`gcs` is reserved for the ground station"));
    }
    Ok(())
}

fn check_label(kind: &'static str, s: &str) -> Result<(), IdError> {
    let err = |reason| IdError {
        kind,
        value: s.to_owned(),
        reason,
    };
    if s.is_empty() || s.len() > 64 {
        return Err(err("must be 1 to 64 characters"));
    }
    if !s
        .bytes()
        .all(|b| b.is_ascii_graphic() && b != b'/' && b != b'+' && b != b'#')
    {
        return Err(err(
            "only printable ASCII without '/', '+' or '#' is allowed",
        ));
    }
    Ok(())
}

macro_rules! string_id {
    ($(#[$doc:meta])* $name:ident, $kind:literal, $check:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
        #[serde(transparent)]
        pub struct $name(String);

        impl $name {
            pub fn new(s: impl Into<String>) -> Result<Self, IdError> {
                let s = s.into();
                $check($kind, &s)?;
                Ok(Self(s))
            }
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl std::str::FromStr for $name {
            type Err = IdError;
            fn from_str(s: &str) -> Result<Self, IdError> {
                Self::new(s)
            }
        }

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = String::deserialize(d)?;
                Self::new(s).map_err(serde::de::Error::custom)
            }
        }
    };
}

string_id!(
    /// One aircraft of the swarm, e.g. `uav-3`.
    DroneId, "drone id", check_topic_safe
);
string_id!(
    /// One search mission, e.g. `lost-girl-2026-12-13`.
    MissionId, "mission id", check_topic_safe
);
string_id!(
    /// One clue, unique in a mission: the reporting drone and its counter, e.g. `uav-3:c17`.
    ClueId, "clue id", check_label
);
string_id!(
    /// One task, unique in a mission, e.g. `t42`.
    TaskId, "task id", check_label
);
string_id!(
    /// One pending human decision, e.g. `a7`.
    ApprovalId, "approval id", check_label
);

impl ClueId {
    /// The `n`-th clue reported by `drone`.
    pub fn from_drone(drone: &DroneId, n: u64) -> Self {
        Self(format!("{drone}:c{n}"))
    }
}

impl TaskId {
    /// The `n`-th task the GCS issued.
    pub fn from_counter(n: u64) -> Self {
        Self(format!("t{n}"))
    }
}

impl ApprovalId {
    /// The `n`-th approval the GCS requested.
    pub fn from_counter(n: u64) -> Self {
        Self(format!("a{n}"))
    }
}

/// A message's unique id, for de-duplication by the receiver. Cores derive it
/// deterministically (e.g. from a seeded generator); shells may use random v4 ids.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct MessageId(pub Uuid);

impl MessageId {
    pub const fn from_u128(v: u128) -> Self {
        Self(Uuid::from_u128(v))
    }
}

impl fmt::Display for MessageId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

/// Who sent a message: the GCS or one drone. On the wire `"gcs"` or the drone id.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum NodeId {
    Gcs,
    Drone(DroneId),
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NodeId::Gcs => f.write_str("gcs"),
            NodeId::Drone(d) => d.fmt(f),
        }
    }
}

impl Serialize for NodeId {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for NodeId {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        if s == "gcs" {
            Ok(NodeId::Gcs)
        } else {
            DroneId::new(s)
                .map(NodeId::Drone)
                .map_err(serde::de::Error::custom)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drone_id_refuses_topic_wildcards_and_reserved_name() {
        assert!(DroneId::new("uav-1").is_ok());
        assert!(DroneId::new("uav/1").is_err());
        assert!(DroneId::new("UAV1").is_err());
        assert!(DroneId::new("").is_err());
        assert!(DroneId::new("gcs").is_err());
        let e = DroneId::new("a+b").unwrap_err();
        assert!(e.to_string().contains("drone id"), "{e}");
    }

    #[test]
    fn node_id_round_trips_as_plain_string() {
        let d = NodeId::Drone(DroneId::new("uav-2").unwrap());
        assert_eq!(serde_json::to_string(&d).unwrap(), "\"uav-2\"");
        assert_eq!(
            serde_json::from_str::<NodeId>("\"gcs\"").unwrap(),
            NodeId::Gcs
        );
    }
}
