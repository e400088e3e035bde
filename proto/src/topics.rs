//! The MQTT topic scheme: `cairn/v1/<mission>/<node>/<channel>`, where `<node>` is a drone
//! id or `gcs`. Build topics with these functions; never format them by hand.

use crate::codec::DecodeError;
use crate::envelope::Envelope;
use crate::ids::{DroneId, IdError, MissionId, NodeId};
use crate::messages::Message;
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

impl Message {
    /// The one channel this message travels on.
    pub fn channel(&self) -> Channel {
        match self {
            Message::Telemetry(_) => Channel::Telemetry,
            Message::ClueReport(_) => Channel::Clues,
            Message::TaskAssignment(_) => Channel::Tasks,
            Message::TaskStatus(_) => Channel::TaskStatus,
            Message::ApprovalRequest(_) => Channel::ApprovalRequests,
            Message::OperatorDecision(_) => Channel::Decisions,
            Message::BeliefSnapshot(_) => Channel::Belief,
            Message::Alert(_) => Channel::Alerts,
            Message::MissionBriefing(_) => Channel::Briefing,
            Message::MissionCommand(_) => Channel::Commands,
            Message::Presence(_) => Channel::Presence,
            Message::Ack(_) => Channel::Acks,
        }
    }
}

/// Why a publication was refused by [`accept`]; the text names what was wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error(transparent)]
    Topic(#[from] TopicError),
    #[error("mission {theirs} is not ours ({ours})")]
    OtherMission { theirs: MissionId, ours: MissionId },
    #[error("a GCS topic (our own echo)")]
    OwnEcho,
    #[error("undecodable payload: {0}")]
    Undecodable(#[from] DecodeError),
    #[error("sender {sender} does not match the topic's drone {drone}")]
    SenderNotTopicDrone { sender: NodeId, drone: DroneId },
    #[error("topic of {topic_node}, not ours ({me})")]
    NotOurTopic { topic_node: NodeId, me: NodeId },
    #[error("sender {0} is not the GCS")]
    SenderNotGcs(NodeId),
    #[error("a drone does not send `{0}` messages")]
    NotFromDrones(&'static str),
    #[error("a drone does not accept `{0}` messages")]
    NotForDrones(&'static str),
    #[error("`{kind}` message on the `{channel}` channel")]
    WrongChannel {
        kind: &'static str,
        channel: Channel,
    },
}

/// The one acceptance rule for envelopes on topics, applied by the GCS (`me` =
/// [`NodeId::Gcs`]) and by each agent (`me` = its drone): the topic parses and is this
/// mission's; the GCS ignores its own topics; the payload decodes; a drone's message comes
/// from the drone its topic names, a drone only takes the GCS's messages; the message is one
/// the receiver takes and travels on its own channel ([`Message::channel`]).
pub fn accept(
    mission: &MissionId,
    me: &NodeId,
    topic: &str,
    payload: &[u8],
) -> Result<(Topic, Envelope), Refusal> {
    let t = parse(topic)?;
    if &t.mission != mission {
        return Err(Refusal::OtherMission {
            theirs: t.mission,
            ours: mission.clone(),
        });
    }
    if *me == NodeId::Gcs && t.node == NodeId::Gcs {
        return Err(Refusal::OwnEcho);
    }
    let env = crate::codec::decode(payload)?;
    let kind = env.message.kind();
    let channel = env.message.channel();
    match (me, &t.node) {
        (NodeId::Gcs, NodeId::Drone(drone)) => {
            if env.sender != t.node {
                return Err(Refusal::SenderNotTopicDrone {
                    sender: env.sender,
                    drone: drone.clone(),
                });
            }
            if !matches!(
                channel,
                Channel::Telemetry
                    | Channel::Clues
                    | Channel::TaskStatus
                    | Channel::Presence
                    | Channel::ApprovalRequests
                    | Channel::Alerts
            ) {
                return Err(Refusal::NotFromDrones(kind));
            }
        }
        _ => {
            if t.node != NodeId::Gcs && t.node != *me {
                return Err(Refusal::NotOurTopic {
                    topic_node: t.node,
                    me: me.clone(),
                });
            }
            if env.sender != NodeId::Gcs {
                return Err(Refusal::SenderNotGcs(env.sender));
            }
            if !matches!(
                channel,
                Channel::Tasks
                    | Channel::Commands
                    | Channel::Decisions
                    | Channel::Acks
                    | Channel::Briefing
            ) {
                return Err(Refusal::NotForDrones(kind));
            }
        }
    }
    if t.channel != channel {
        return Err(Refusal::WrongChannel {
            kind,
            channel: t.channel,
        });
    }
    Ok((t, env))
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

    fn env(sender: NodeId, message: Message) -> Vec<u8> {
        crate::encode(&Envelope::new(
            crate::MessageId::from_u128(7),
            sender,
            1,
            crate::MissionTime::ZERO,
            message,
        ))
    }

    #[test]
    fn a_drone_takes_only_the_gcs_messages_on_its_own_topics() {
        let m = MissionId::new("m").unwrap();
        let (d1, d2) = (
            DroneId::new("uav-1").unwrap(),
            DroneId::new("uav-2").unwrap(),
        );
        let me = NodeId::Drone(d1.clone());
        let cmd = Message::MissionCommand(crate::MissionCommand::Pause);
        let ours = drone_topic(&m, &d1, Channel::Commands);
        let (t, e) = accept(&m, &me, &ours, &env(NodeId::Gcs, cmd.clone())).unwrap();
        assert_eq!(
            (t.channel, e.message.channel()),
            (Channel::Commands, Channel::Commands)
        );
        // Another drone's topic, a drone as sender, the wrong channel, a drone-only message.
        let theirs = drone_topic(&m, &d2, Channel::Commands);
        assert!(matches!(
            accept(&m, &me, &theirs, &env(NodeId::Gcs, cmd.clone())),
            Err(Refusal::NotOurTopic { .. })
        ));
        assert!(matches!(
            accept(&m, &me, &ours, &env(NodeId::Drone(d2.clone()), cmd.clone())),
            Err(Refusal::SenderNotGcs(_))
        ));
        let acks = drone_topic(&m, &d1, Channel::Acks);
        assert!(matches!(
            accept(&m, &me, &acks, &env(NodeId::Gcs, cmd)),
            Err(Refusal::WrongChannel { .. })
        ));
        let alert = Message::Alert(crate::Alert {
            severity: crate::Severity::Info,
            source: "gcs".into(),
            text: "x".into(),
            clue: None,
            task: None,
        });
        let alerts = gcs_topic(&m, Channel::Alerts);
        assert!(matches!(
            accept(&m, &me, &alerts, &env(NodeId::Gcs, alert)),
            Err(Refusal::NotForDrones("alert"))
        ));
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
