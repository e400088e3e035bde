//! What the agent core records: every input it is given ([`AgentInput`], in full, so a flight
//! log can be fed back through a fresh core) and everything it decides ([`AgentEvent`]), on
//! the mission clock. The flight log serialises them ([`AgentEvent::topic`],
//! [`AgentEvent::data`]): one MCAP channel per topic, one JSON object per event, in the shapes
//! `cairn-onboard log summarize` and the tests read.

use crate::agent::AgentConfig;
use crate::gcs_link::{LinkLossStage, OutboxRecord};
use crate::mission::{FlightRequest, MissionState, PreflightEvent};
use crate::planner::{LocalAction, TrackId};
use crate::safety::{Approved, Breach, FailsafeAction, Refusal};
use crate::vehicle_state::{Flavour, VehicleState};
use cairn_proto::{
    ApprovalId, ClueId, ClueReport, GeoPoint, LatLon, Message, MessageId, MissionId, MissionTime,
    NodeId, TaskId, Verdict,
};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavlinkVersion, Message as _};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::{Value, json};

/// The flight-log topic of [`AgentEvent::Input`].
pub const INPUT_TOPIC: &str = "/agent/input";

/// One input to the agent core, with everything needed to give it again. Logged by the
/// entry point that takes it, before its effects; `cairn-onboard log replay` feeds these back
/// in order, each at its logged time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "input", rename_all = "snake_case")]
pub enum AgentInput {
    /// `Agent::new`: the core's whole configuration and its message-id nonce.
    Start {
        config: Box<AgentConfig>,
        id_nonce: u64,
    },
    /// `Agent::start_seq_epoch`.
    SeqEpoch { boot: u64 },
    /// `Agent::restore_outbox`: the journal's unacknowledged records.
    RestoreOutbox { records: Vec<OutboxRecord> },
    /// `Agent::handle_mavlink`; the message as its MAVLink 2 id and payload (hex).
    Mavlink {
        sys: u32,
        comp: u8,
        #[serde(flatten)]
        msg: MavFrame,
    },
    /// `Agent::mavlink_decode_error`.
    MavlinkDecodeError { reason: String },
    /// `Agent::handle_mqtt_connected`.
    MqttConnected { up: bool },
    /// `Agent::handle_mqtt`.
    Mqtt { topic: String, payload: Bytes },
    /// `Agent::handle_detection`.
    Detection { report: Box<ClueReport> },
    /// `Agent::report_clue`.
    ReportClue { clue: Box<ClueReport> },
    /// `Agent::request_inspect`.
    Inspect { point: LatLon },
    /// `Agent::handle_timeout`.
    Timeout,
    /// `Agent::poll_mqtt` took this reliable record from the outbox to publish (its re-send
    /// timer starts now), the one output whose time the caller chooses.
    OutboxSend { id: MessageId },
    /// `Agent::journal_failed`: the shell could not make a journal op durable.
    JournalFailed { error: String },
    /// `Agent::journal_recovered`: the journal is writable again and holds every pending
    /// record (`records`).
    JournalRecovered { records: usize },
}

/// A MAVLink message kept as its id and MAVLink 2 payload, which parse back into the same
/// message.
#[derive(Debug, Clone, PartialEq)]
pub struct MavFrame(pub Box<MavMessage>);

#[derive(Serialize, Deserialize)]
struct MavFrameRepr {
    id: u32,
    payload: String,
}

impl Serialize for MavFrame {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut buf = [0u8; 280];
        let n = self.0.ser(MavlinkVersion::V2, &mut buf);
        MavFrameRepr {
            id: self.0.message_id(),
            payload: hex(&buf[..n]),
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for MavFrame {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let r = MavFrameRepr::deserialize(d)?;
        let bytes = unhex(&r.payload).ok_or_else(|| D::Error::custom("payload is not hex"))?;
        MavMessage::parse(MavlinkVersion::V2, r.id, &bytes)
            .map(|m| MavFrame(Box::new(m)))
            .map_err(|e| D::Error::custom(format!("MAVLink message {}: {e}", r.id)))
    }
}

/// Bytes as text when they are UTF-8 (MQTT payloads are JSON), else `{"hex": ...}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Bytes {
    Text(String),
    Hex { hex: String },
}

impl Bytes {
    pub fn new(b: &[u8]) -> Self {
        match std::str::from_utf8(b) {
            Ok(t) => Bytes::Text(t.to_owned()),
            Err(_) => Bytes::Hex { hex: hex(b) },
        }
    }
    pub fn to_vec(&self) -> Option<Vec<u8>> {
        match self {
            Bytes::Text(t) => Some(t.as_bytes().to_vec()),
            Bytes::Hex { hex } => unhex(hex),
        }
    }
}

fn hex(b: &[u8]) -> String {
    use std::fmt::Write;
    b.iter()
        .fold(String::with_capacity(b.len() * 2), |mut s, x| {
            let _ = write!(s, "{x:02x}");
            s
        })
}

fn unhex(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

/// Which link a rejection or a link event is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkKind {
    Mavlink,
    Mqtt,
}

/// Everything the agent core records, in the order it happens.
#[derive(Debug, Clone, PartialEq)]
pub enum AgentEvent {
    /// An input, in full (`/agent/input`).
    Input(AgentInput),
    /// A MAVLink message received (`/mavlink/in`).
    MavlinkIn {
        sys: u32,
        comp: u8,
        msg: String,
        debug: String,
    },
    /// A MAVLink message queued for the flight controller, HEARTBEATs left out
    /// (`/mavlink/out`).
    MavlinkOut { msg: String, debug: String },
    /// A MAVLink command finished (`/mavlink/command`).
    CommandDone {
        command: String,
        ok: bool,
        detail: String,
    },
    /// A mission upload finished (`/mavlink/command`, command `mission_upload`).
    MissionUpload { ok: bool, detail: String },
    /// A flight-controller STATUSTEXT (`/mavlink/statustext`).
    StatusText { severity: String, text: String },
    /// An MQTT message accepted (`/mqtt/in`).
    MqttIn {
        topic: String,
        id: MessageId,
        message: Box<Message>,
    },
    /// An MQTT message seen before (`/mqtt/in`, `duplicate`).
    MqttDuplicate { topic: String, id: MessageId },
    /// An MQTT message published or stored for publishing (`/mqtt/out`).
    MqttOut {
        topic: String,
        id: MessageId,
        message: Box<Message>,
    },
    /// Something refused at a link (`/rejected`): an undecodable MAVLink frame
    /// (`message: None`, `topic: None`), a MAVLink message (`message`) or an MQTT message
    /// (`topic`).
    Rejected {
        link: LinkKind,
        topic: Option<String>,
        message: Option<String>,
        reason: String,
    },
    /// A sender's envelope was stamped more than the time window ahead of its learnt clock;
    /// it was taken and the clock followed (`/link`).
    ClockStepped { sender: NodeId, by_s: f64 },
    /// The broker connection went up or down (`/link`).
    MqttLink { up: bool, outbox: usize },
    /// The flight controller's HEARTBEAT was (re)gained (`/link`).
    MavlinkUp { flavour: Flavour, system_id: u8 },
    /// The flight controller went silent (`/link`).
    MavlinkLost { silent_s: f64 },
    /// The journal's records are back in the outbox (`/gcs/link`).
    OutboxRestored { records: usize },
    /// A GCS link-loss stage began (`/gcs/link_loss`).
    GcsLinkLoss { stage: LinkLossStage, down_s: f64 },
    /// A clue report sent (`/clues`).
    Clue {
        clue: ClueId,
        label: String,
        c_cv: f64,
    },
    /// An inspection requested, and whether the mission took it (`/mission/inspect`).
    Inspect {
        point: LatLon,
        result: Result<(), String>,
    },
    /// A Local Planner decision (`/planner/decision`).
    PlannerDecision {
        action: LocalAction,
        track: Option<TrackId>,
        clue: Option<ClueId>,
        expected_value: f64,
        detour_min: Option<f64>,
        cost_min: Option<f64>,
        rationale: String,
    },
    /// The mission changed state (`/mission/transition`).
    Transition {
        from: MissionState,
        to: MissionState,
        cause: String,
    },
    /// Preflight progress (`/mission/preflight`).
    Preflight(PreflightEvent),
    /// An operator's decision on an approval (`/mission/decision`).
    OperatorDecision {
        approval: ApprovalId,
        verdict: Verdict,
    },
    /// The mission briefing arrived (`/mission/briefing`).
    Briefing { mission: MissionId, home: GeoPoint },
    /// The envelope was armed on the home position (`/envelope/decision`).
    EnvelopeArmed { home: GeoPoint },
    /// The envelope approved a command, and whether it went out (`/envelope/decision`).
    Approved {
        action: Approved,
        reason: String,
        sent: Result<(), String>,
    },
    /// The envelope refused a flight request (`/envelope/decision`).
    Refused {
        request: FlightRequest,
        refusal: Refusal,
    },
    /// A task refused outright (`/envelope/decision`).
    TaskRefused { task: TaskId, reason: String },
    /// The envelope latched a failsafe (`/envelope/failsafe`).
    Failsafe {
        action: FailsafeAction,
        reason: String,
        breaches: Vec<Breach>,
    },
    /// The GCS link-loss policy commanded a failsafe (`/envelope/failsafe`).
    LinkLossFailsafe {
        action: FailsafeAction,
        reason: String,
    },
    /// A failsafe hold escalated at the GCS's request, e.g. a recall flies RTL
    /// (`/envelope/failsafe`).
    FailsafeEscalated {
        action: FailsafeAction,
        reason: String,
    },
    /// A latched failsafe cleared (`/envelope/failsafe`).
    FailsafeCleared { by: String },
    /// Clearing a latched failsafe refused (`/envelope/failsafe`).
    FailsafeClearRefused { reason: String, by: String },
    /// Once a second: the vehicle and mission state (`/vehicle_state`).
    VehicleState {
        vehicle: Box<VehicleState>,
        mission_state: MissionState,
        outbox: usize,
    },
}

impl AgentEvent {
    /// The flight-log topic (MCAP channel).
    pub fn topic(&self) -> &'static str {
        use AgentEvent::*;
        match self {
            Input(_) => INPUT_TOPIC,
            MavlinkIn { .. } => "/mavlink/in",
            MavlinkOut { .. } => "/mavlink/out",
            CommandDone { .. } | MissionUpload { .. } => "/mavlink/command",
            StatusText { .. } => "/mavlink/statustext",
            MqttIn { .. } | MqttDuplicate { .. } => "/mqtt/in",
            MqttOut { .. } => "/mqtt/out",
            Rejected { .. } => "/rejected",
            MqttLink { .. } | MavlinkUp { .. } | MavlinkLost { .. } | ClockStepped { .. } => {
                "/link"
            }
            OutboxRestored { .. } => "/gcs/link",
            GcsLinkLoss { .. } => "/gcs/link_loss",
            Clue { .. } => "/clues",
            Inspect { .. } => "/mission/inspect",
            PlannerDecision { .. } => "/planner/decision",
            Transition { .. } => "/mission/transition",
            Preflight(_) => "/mission/preflight",
            OperatorDecision { .. } => "/mission/decision",
            Briefing { .. } => "/mission/briefing",
            EnvelopeArmed { .. } | Approved { .. } | Refused { .. } | TaskRefused { .. } => {
                "/envelope/decision"
            }
            Failsafe { .. }
            | LinkLossFailsafe { .. }
            | FailsafeEscalated { .. }
            | FailsafeCleared { .. }
            | FailsafeClearRefused { .. } => "/envelope/failsafe",
            VehicleState { .. } => "/vehicle_state",
        }
    }

    /// The flight log's JSON body.
    pub fn data(&self) -> Value {
        use AgentEvent::*;
        match self {
            Input(i) => json!(i),
            MavlinkIn {
                sys,
                comp,
                msg,
                debug,
            } => json!({ "sys": sys, "comp": comp, "msg": msg, "debug": debug }),
            MavlinkOut { msg, debug } => json!({ "msg": msg, "debug": debug }),
            CommandDone {
                command,
                ok,
                detail,
            } => json!({ "command": command, "ok": ok, "detail": detail }),
            MissionUpload { ok, detail } => {
                json!({ "command": "mission_upload", "ok": ok, "detail": detail })
            }
            StatusText { severity, text } => json!({ "severity": severity, "text": text }),
            MqttIn { topic, id, message } | MqttOut { topic, id, message } => {
                json!({ "topic": topic, "id": id, "message": message })
            }
            MqttDuplicate { topic, id } => json!({ "topic": topic, "id": id, "duplicate": true }),
            Rejected {
                link,
                topic,
                message,
                reason,
            } => match (topic, message) {
                (Some(t), _) => json!({ "link": link, "topic": t, "reason": reason }),
                (None, Some(m)) => json!({ "link": link, "message": m, "reason": reason }),
                (None, None) => json!({ "link": link, "reason": reason }),
            },
            ClockStepped { sender, by_s } => {
                json!({ "link": "mqtt", "event": "clock_stepped", "sender": sender, "by_s": by_s })
            }
            MqttLink { up, outbox } => {
                json!({ "link": "mqtt", "event": if *up { "up" } else { "down" }, "outbox": outbox })
            }
            MavlinkUp { flavour, system_id } => {
                json!({ "link": "mavlink", "event": "up", "flavour": flavour, "system_id": system_id })
            }
            MavlinkLost { silent_s } => {
                json!({ "link": "mavlink", "event": "lost", "silent_s": silent_s })
            }
            OutboxRestored { records } => {
                json!({ "event": "outbox_restored", "records": records })
            }
            GcsLinkLoss { stage, down_s } => json!({ "stage": stage, "down_s": down_s }),
            Clue { clue, label, c_cv } => json!({ "clue": clue, "label": label, "c_cv": c_cv }),
            Inspect { point, result } => json!({
                "lat": point.lat,
                "lon": point.lon,
                "result": format!("{result:?}"),
            }),
            PlannerDecision {
                action,
                track,
                clue,
                expected_value,
                detour_min,
                cost_min,
                rationale,
            } => json!({
                "action": action,
                "track": track,
                "clue": clue,
                "expected_value": expected_value,
                "detour_min": detour_min,
                "cost_min": cost_min,
                "rationale": rationale,
            }),
            Transition { from, to, cause } => json!({ "from": from, "to": to, "cause": cause }),
            Preflight(e) => json!(e),
            OperatorDecision { approval, verdict } => {
                json!({ "approval": approval, "verdict": verdict })
            }
            Briefing { mission, home } => json!({ "mission": mission, "home": home }),
            EnvelopeArmed { home } => json!({ "event": "envelope_armed", "home": home }),
            Approved {
                action,
                reason,
                sent,
            } => json!({
                "approved": action,
                "reason": reason,
                "sent": sent.is_ok(),
                "error": sent.as_ref().err(),
            }),
            Refused { request, refusal } => json!({
                "refused": request,
                "reason": refusal.to_string(),
                "refusal": refusal,
            }),
            TaskRefused { task, reason } => {
                json!({ "refused": { "task": task }, "reason": reason })
            }
            Failsafe {
                action,
                reason,
                breaches,
            } => json!({ "action": action, "reason": reason, "breaches": breaches }),
            LinkLossFailsafe { action, reason } => {
                json!({ "action": action, "reason": reason, "source": "gcs_link_loss" })
            }
            FailsafeEscalated { action, reason } => {
                json!({ "event": "escalated", "action": action, "reason": reason })
            }
            FailsafeCleared { by } => json!({ "event": "cleared", "by": by }),
            FailsafeClearRefused { reason, by } => {
                json!({ "event": "clear_refused", "reason": reason, "by": by })
            }
            VehicleState {
                vehicle,
                mission_state,
                outbox,
            } => json!({ "vehicle": vehicle, "mission_state": mission_state, "outbox": outbox }),
        }
    }

    /// The mission has landed: the shell closes this flight's log and opens the next.
    pub fn is_landing(&self) -> bool {
        matches!(
            self,
            AgentEvent::Transition {
                to: MissionState::Landed,
                ..
            }
        )
    }
}

/// An [`AgentEvent`] at its mission time.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedEvent {
    pub time: MissionTime,
    pub event: AgentEvent,
}

impl TimedEvent {
    /// The flight log's form: topic and JSON body.
    pub fn record(&self) -> LogRecord {
        LogRecord {
            time: self.time,
            topic: self.event.topic(),
            data: self.event.data(),
        }
    }
}

/// One flight-log entry as written: a topic (MCAP channel) and a JSON body, on the mission
/// clock ([`TimedEvent::record`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogRecord {
    pub time: MissionTime,
    pub topic: &'static str,
    pub data: Value,
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{
        COMMAND_ACK_DATA, GLOBAL_POSITION_INT_DATA, STATUSTEXT_DATA,
    };

    #[test]
    fn mavlink_inputs_round_trip_through_json() {
        let msgs = [
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: 123_456,
                lat: 401_234_567,
                lon: -1_056_543_210,
                alt: 2_871_991,
                relative_alt: 20_297,
                vx: -12,
                vy: 0,
                vz: 3,
                hdg: 18_000,
            }),
            MavMessage::STATUSTEXT(STATUSTEXT_DATA::default()),
            MavMessage::COMMAND_ACK(COMMAND_ACK_DATA::default()),
        ];
        for m in msgs {
            let input = AgentInput::Mavlink {
                sys: 1,
                comp: 1,
                msg: MavFrame(Box::new(m)),
            };
            let text = serde_json::to_string(&input).unwrap();
            let back: AgentInput = serde_json::from_str(&text).unwrap();
            assert_eq!(back, input, "{text}");
        }
    }

    #[test]
    fn bytes_keep_text_and_binary() {
        for b in [&b"{\"a\":1}"[..], &[0xff, 0x00, 0x10][..]] {
            let j = serde_json::to_string(&Bytes::new(b)).unwrap();
            let back: Bytes = serde_json::from_str(&j).unwrap();
            assert_eq!(back.to_vec().as_deref(), Some(b), "{j}");
        }
        assert_eq!(unhex("abc"), None);
        assert_eq!(unhex("zz"), None);
    }
}
