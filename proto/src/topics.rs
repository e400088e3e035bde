//! The MQTT topic scheme: `cairn/v1/<mission>/<node>/<channel>`, where `<node>` is a drone
//! id or `gcs`. Build topics with these functions; never format them by hand.

use crate::ids::{DroneId, IdError, MissionId, NodeId};
use std::fmt;

/// Prefix of every CAIRN topic; the `v1` follows [`crate::SCHEMA_VERSION`] majors.
pub const ROOT: &str = "cairn/v1";

/// What flows on a topic. Drone → GCS: telemetry, clues, task_status, presence, approvals
/// (requests). GCS → drone: tasks, commands, decisions, acks, briefing. GCS → all: belief, alerts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Channel {
    Telemetry,
    Clues,
    TaskStatus,
    Presence,
    ApprovalRequests,
    Tasks,
    Commands,
    Decisions,
    Acks,
    Briefing,
    Belief,
    Alerts,
}

impl Channel {
    pub const ALL: [Channel; 12] = [
        Channel::Telemetry,
        Channel::Clues,
        Channel::TaskStatus,
        Channel::Presence,
        Channel::ApprovalRequests,
        Channel::Tasks,
        Channel::Commands,
        Channel::Decisions,
        Channel::Acks,
        Channel::Briefing,
        Channel::Belief,
        Channel::Alerts,
    ];

    pub const fn as_str(self) -> &'static str {
        match self {
            Channel::Telemetry => "telemetry",
            Channel::Clues => "clues",
            Channel::TaskStatus => "task_status",
            Channel::Presence => "presence",
            Channel::ApprovalRequests => "approval_requests",
            Channel::Tasks => "tasks",
            Channel::Commands => "commands",
            Channel::Decisions => "decisions",
            Channel::Acks => "acks",
            Channel::Briefing => "briefing",
            Channel::Belief => "belief",
            Channel::Alerts => "alerts",
        }
    }

    /// Whether losing a message on this channel loses data (MQTT QoS 1 + store-and-forward),
    /// as opposed to periodic state where the next sample supersedes it (QoS 0).
    pub const fn is_reliable(self) -> bool {
        !matches!(self, Channel::Telemetry | Channel::Belief)
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// `cairn/v1/<mission>/<node>/<channel>`.
pub fn topic(mission: &MissionId, node: &NodeId, channel: Channel) -> String {
    format!("{ROOT}/{mission}/{node}/{}", channel.as_str())
}

/// A drone's own topic for `channel`.
pub fn drone_topic(mission: &MissionId, drone: &DroneId, channel: Channel) -> String {
    topic(mission, &NodeId::Drone(drone.clone()), channel)
}

/// The GCS's topic for `channel` (belief, alerts, briefing broadcast).
pub fn gcs_topic(mission: &MissionId, channel: Channel) -> String {
    topic(mission, &NodeId::Gcs, channel)
}

/// Subscription filter for `channel` from every drone: `cairn/v1/<mission>/+/<channel>`.
pub fn all_drones_filter(mission: &MissionId, channel: Channel) -> String {
    format!("{ROOT}/{mission}/+/{}", channel.as_str())
}

/// A parsed topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topic {
    pub mission: MissionId,
    pub node: NodeId,
    pub channel: Channel,
}

/// Why a topic did not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TopicError {
    #[error("topic `{0}` is not under `{ROOT}/`")]
    NotCairn(String),
    #[error("topic `{0}` should have 5 levels: {ROOT}/<mission>/<node>/<channel>")]
    Shape(String),
    #[error("topic `{topic}` has unknown channel `{channel}`")]
    UnknownChannel { topic: String, channel: String },
    #[error("topic `{topic}`: {source}")]
    BadId { topic: String, source: IdError },
}

/// Parses a topic built by [`topic`].
pub fn parse(topic: &str) -> Result<Topic, TopicError> {
    let rest = topic
        .strip_prefix(ROOT)
        .and_then(|r| r.strip_prefix('/'))
        .ok_or_else(|| TopicError::NotCairn(topic.to_owned()))?;
    let parts: Vec<&str> = rest.split('/').collect();
    let [mission, node, channel] = parts.as_slice() else {
        return Err(TopicError::Shape(topic.to_owned()));
    };
    let bad_id = |source| TopicError::BadId {
        topic: topic.to_owned(),
        source,
    };
    let mission = MissionId::new(*mission).map_err(bad_id)?;
    let node = if *node == "gcs" {
        NodeId::Gcs
    } else {
        NodeId::Drone(DroneId::new(*node).map_err(bad_id)?)
    };
    let channel = Channel::ALL
        .into_iter()
        .find(|c| c.as_str() == *channel)
        .ok_or_else(|| TopicError::UnknownChannel {
            topic: topic.to_owned(),
            channel: (*channel).to_owned(),
        })?;
    Ok(Topic {
        mission,
        node,
        channel,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_round_trip_through_parse() {
        let m = MissionId::new("lost-girl").unwrap();
        let d = DroneId::new("uav-3").unwrap();
        for c in Channel::ALL {
            let t = drone_topic(&m, &d, c);
            let p = parse(&t).unwrap();
            assert_eq!(
                (p.mission.clone(), p.node.clone(), p.channel),
                (m.clone(), NodeId::Drone(d.clone()), c)
            );
        }
        assert_eq!(
            gcs_topic(&m, Channel::Belief),
            "cairn/v1/lost-girl/gcs/belief"
        );
        assert_eq!(
            all_drones_filter(&m, Channel::Clues),
            "cairn/v1/lost-girl/+/clues"
        );
    }

    #[test]
    fn bad_topics_are_named() {
        assert!(matches!(parse("other/x"), Err(TopicError::NotCairn(_))));
        assert!(matches!(
            parse("cairn/v1/m/uav-1"),
            Err(TopicError::Shape(_))
        ));
        assert!(matches!(
            parse("cairn/v1/m/uav-1/nope"),
            Err(TopicError::UnknownChannel { .. })
        ));
        assert!(matches!(
            parse("cairn/v1/M/uav-1/clues"),
            Err(TopicError::BadId { .. })
        ));
    }
}
