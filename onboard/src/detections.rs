//! Detections from outside the agent (paper stage 1 input): in SITL, the simulator's camera
//! model stands in for the camera and detector and sends each detection as one UDP datagram
//! (`cairn_sim::camera_feed`). A datagram is a versioned `cairn_proto` envelope (JSON, the
//! same codec, size limit and validation as MQTT traffic) whose sender is this drone and
//! whose message is a `ClueReport`. Anything else is refused with a reason; the shell logs
//! it and counts it, and the agent never sees it.
//!
//! Config: the `[detections]` section ([`DetectionsConfig`]); off unless `sim_feed` is set.

use crate::field_error::FieldError;
use cairn_proto::{ClueReport, DroneId, Message, NodeId};
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;

/// `[detections]`: where simulated detections arrive.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectionsConfig {
    /// `udp:HOST:PORT` to listen on for the simulator's camera-model detections (SITL only),
    /// e.g. `udp:127.0.0.1:17601`. Unset (the default): no simulated detections.
    pub sim_feed: Option<String>,
}

impl DetectionsConfig {
    /// Checks `sim_feed`; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        if let Some(s) = &self.sim_feed {
            parse_sim_feed(s).map_err(|r| FieldError::new("detections.sim_feed", r.to_string()))?;
        }
        Ok(())
    }
}

/// Why a `[detections] sim_feed` is not `udp:HOST:PORT`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SimFeedError {
    #[error("`{feed}` must start with `udp:` (udp:HOST:PORT)")]
    Scheme { feed: String },
    #[error("`{feed}`: {source} (expected udp:IP:PORT, e.g. udp:127.0.0.1:17601)")]
    Address {
        feed: String,
        source: std::net::AddrParseError,
    },
}

/// Parses `udp:HOST:PORT` (HOST an IP address).
pub fn parse_sim_feed(s: &str) -> Result<SocketAddr, SimFeedError> {
    let rest = s
        .strip_prefix("udp:")
        .ok_or_else(|| SimFeedError::Scheme { feed: s.to_owned() })?;
    rest.parse::<SocketAddr>()
        .map_err(|source| SimFeedError::Address {
            feed: s.to_owned(),
            source,
        })
}

/// Why a detection datagram was refused ([`decode_detection`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectionError {
    #[error("undecodable detection: {0}")]
    Undecodable(#[source] cairn_proto::DecodeError),
    /// Sent by another node than this drone.
    #[error("detection from {sender}, not for {drone}")]
    Sender { sender: NodeId, drone: DroneId },
    /// Not a clue report.
    #[error("a `{kind}` message is not a detection")]
    NotADetection { kind: &'static str },
    /// A clue report of another drone.
    #[error("detection names drone {named}, this is {drone}")]
    OtherDrone { named: DroneId, drone: DroneId },
}

/// Counters of the detection intake.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct DetectionStats {
    pub received: u64,
    pub accepted: u64,
    pub rejected: u64,
    /// The latest refusal reason.
    pub last_rejection: Option<String>,
}

impl DetectionStats {
    /// Counts one datagram's outcome.
    pub fn record(&mut self, r: &Result<ClueReport, DetectionError>) {
        self.received += 1;
        match r {
            Ok(_) => self.accepted += 1,
            Err(e) => {
                self.rejected += 1;
                self.last_rejection = Some(e.to_string());
            }
        }
    }
}

/// Decodes one datagram meant for `drone`, or says why it is refused.
pub fn decode_detection(bytes: &[u8], drone: &DroneId) -> Result<ClueReport, DetectionError> {
    let env = cairn_proto::decode(bytes).map_err(DetectionError::Undecodable)?;
    match &env.sender {
        NodeId::Drone(d) if d == drone => {}
        other => {
            return Err(DetectionError::Sender {
                sender: other.clone(),
                drone: drone.clone(),
            });
        }
    }
    let kind = env.message.kind();
    let Message::ClueReport(report) = env.message else {
        return Err(DetectionError::NotADetection { kind });
    };
    if &report.drone != drone {
        return Err(DetectionError::OtherDrone {
            named: report.drone,
            drone: drone.clone(),
        });
    }
    Ok(report)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use cairn_proto::{BoundingBox, ClueId, Envelope, GeoPoint, MessageId, MissionTime, Presence};

    fn report(drone: &DroneId) -> ClueReport {
        ClueReport {
            clue: ClueId::from_drone(drone, 1),
            drone: drone.clone(),
            detected_at: MissionTime::from_millis(1000),
            label: "hat".into(),
            bbox: BoundingBox {
                x: 1.0,
                y: 1.0,
                width: 10.0,
                height: 10.0,
                image_width: 1280,
                image_height: 720,
            },
            c_cv: 0.8,
            position: GeoPoint::new(40.0, -105.0, 2900.0, 0.0),
            error_radius_m: 3.0,
            description: Some("a red hat".into()),
            attributes: Default::default(),
            thumbnail: None,
            frames: 1,
        }
    }

    fn datagram(sender: &DroneId, m: Message) -> Vec<u8> {
        cairn_proto::encode(&Envelope::new(
            MessageId::from_u128(1),
            NodeId::Drone(sender.clone()),
            1,
            MissionTime::ZERO,
            m,
        ))
    }

    #[test]
    fn only_our_clue_reports_are_accepted() {
        let me = DroneId::new("uav-1").unwrap();
        let other = DroneId::new("uav-2").unwrap();
        let ok = datagram(&me, Message::ClueReport(report(&me)));
        assert_eq!(decode_detection(&ok, &me).unwrap().label, "hat");
        let e = decode_detection(b"\x00\x01junk", &me)
            .unwrap_err()
            .to_string();
        assert!(e.contains("undecodable"), "{e}");
        let e = decode_detection(&datagram(&other, Message::ClueReport(report(&other))), &me)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not for uav-1"), "{e}");
        let e = decode_detection(&datagram(&me, Message::ClueReport(report(&other))), &me)
            .unwrap_err()
            .to_string();
        assert!(e.contains("names drone uav-2"), "{e}");
        let presence = Message::Presence(Presence {
            drone: me.clone(),
            online: true,
            reason: "x".into(),
        });
        let e = decode_detection(&datagram(&me, presence), &me)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a detection"), "{e}");
        // A future schema version is refused by the codec with a clear error.
        let v2 = String::from_utf8(ok)
            .unwrap()
            .replacen("\"schema\":1", "\"schema\":2", 1);
        let e = decode_detection(v2.as_bytes(), &me)
            .unwrap_err()
            .to_string();
        assert!(e.contains("schema"), "{e}");
        let mut stats = DetectionStats::default();
        stats.record(&Err(DetectionError::NotADetection { kind: "x" }));
        stats.record(&Ok(report(&me)));
        assert_eq!((stats.received, stats.accepted, stats.rejected), (2, 1, 1));
        assert_eq!(
            stats.last_rejection.as_deref(),
            Some("a `x` message is not a detection")
        );
    }

    #[test]
    fn sim_feed_addresses_are_checked() {
        assert_eq!(parse_sim_feed("udp:127.0.0.1:17601").unwrap().port(), 17601);
        assert!(parse_sim_feed("tcp:127.0.0.1:1").is_err());
        assert!(parse_sim_feed("udp:localhost").is_err());
        let c = DetectionsConfig {
            sim_feed: Some("udp:nope".into()),
        };
        assert_eq!(c.validate().unwrap_err().field, "detections.sim_feed");
        assert!(DetectionsConfig::default().validate().is_ok());
    }
}
