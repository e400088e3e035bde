//! Messages between drones and the GCS. Every one travels inside an [`Envelope`](crate::Envelope)
//! as a [`Message`] variant, tagged on the wire by `"type"`.

use crate::geometry::{GeoPoint, GeoPolygon, LatLon};
use crate::ids::{ApprovalId, ClueId, DroneId, MessageId, MissionId, TaskId};
use crate::strategy::{Strategy, StrategyDistribution};
use crate::time::MissionTime;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Every message kind. The tag names the kind; `body` holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", content = "body", rename_all = "snake_case")]
pub enum Message {
    Telemetry(Telemetry),
    ClueReport(ClueReport),
    TaskAssignment(TaskAssignment),
    TaskStatus(TaskStatus),
    ApprovalRequest(ApprovalRequest),
    OperatorDecision(OperatorDecision),
    BeliefSnapshot(BeliefSnapshot),
    Alert(Alert),
    MissionBriefing(MissionBriefing),
    MissionCommand(MissionCommand),
    Presence(Presence),
    Ack(Ack),
}

impl Message {
    /// The wire tag, e.g. `"clue_report"`.
    pub fn kind(&self) -> &'static str {
        match self {
            Message::Telemetry(_) => "telemetry",
            Message::ClueReport(_) => "clue_report",
            Message::TaskAssignment(_) => "task_assignment",
            Message::TaskStatus(_) => "task_status",
            Message::ApprovalRequest(_) => "approval_request",
            Message::OperatorDecision(_) => "operator_decision",
            Message::BeliefSnapshot(_) => "belief_snapshot",
            Message::Alert(_) => "alert",
            Message::MissionBriefing(_) => "mission_briefing",
            Message::MissionCommand(_) => "mission_command",
            Message::Presence(_) => "presence",
            Message::Ack(_) => "ack",
        }
    }
}

/// A drone's periodic state summary (a few Hz over the mesh radio).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Telemetry {
    pub position: GeoPoint,
    /// Velocity north, east, down in m/s.
    pub velocity_ned_m_s: [f64; 3],
    /// Heading, degrees from north.
    pub heading_deg: f64,
    pub battery_pct: f64,
    pub battery_voltage_v: f64,
    pub armed: bool,
    /// The flight controller's mode name, e.g. `GUIDED` or `OFFBOARD`.
    pub flight_mode: String,
    /// The onboard mission state machine's state, e.g. `executing_task`.
    pub mission_state: String,
    pub current_task: Option<TaskId>,
    pub gps_fix: GpsFix,
    /// Whether the safety envelope currently overrides the mission.
    pub failsafe_active: bool,
}

/// GPS fix quality, as MAVLink's GPS_FIX_TYPE in coarse steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GpsFix {
    NoFix,
    Fix2d,
    Fix3d,
    Rtk,
}

/// A detector box in image pixels (origin top-left).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoundingBox {
    pub x: f64,
    pub y: f64,
    pub width: f64,
    pub height: f64,
    pub image_width: u32,
    pub image_height: u32,
}

/// A small JPEG crop of the detection, base64 on the wire (one record per clue keeps
/// store-and-forward atomic; the crop is capped so the message stays under the radio's budget).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thumbnail {
    #[serde(with = "base64_bytes")]
    pub jpeg: Vec<u8>,
    pub width: u32,
    pub height: u32,
}

impl Thumbnail {
    /// The largest JPEG accepted, bytes.
    pub const MAX_BYTES: usize = 96 * 1024;
}

/// Stage 1: a candidate clue the onboard detector found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClueReport {
    pub clue: ClueId,
    pub drone: DroneId,
    pub detected_at: MissionTime,
    /// The detector's class label mapped to a clue label, e.g. `hat` or `person`.
    pub label: String,
    pub bbox: BoundingBox,
    /// Detector confidence `C_cv` in [0, 1].
    pub c_cv: f64,
    /// Ground position of the object.
    pub position: GeoPoint,
    /// Radius (m) within which the true position lies with ~95 % probability.
    pub error_radius_m: f64,
    /// Natural-language description (from a VLM, or the simulator's clue library).
    pub description: Option<String>,
    /// Descriptive attributes, e.g. `colour = red`.
    pub attributes: BTreeMap<String, String>,
    pub thumbnail: Option<Thumbnail>,
    /// Number of frames merged into this report.
    pub frames: u32,
}

/// The detector class (and structured `kind` attribute) that marks a sighting of a person.
pub const PERSON: &str = "person";

/// The one rule for "is this a person?" on a label: the class [`PERSON`], in any case.
/// Free text (descriptions, writing on objects) never makes a clue a person.
pub fn is_person_label(label: &str) -> bool {
    label.trim().eq_ignore_ascii_case(PERSON)
}

impl ClueReport {
    /// Whether the detector reports a person: its label, or the structured `kind`
    /// attribute, is [`PERSON`].
    pub fn is_person(&self) -> bool {
        is_person_label(&self.label)
            || self
                .attributes
                .get("kind")
                .is_some_and(|k| is_person_label(k))
    }
}

/// How an area is swept.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "pattern", rename_all = "snake_case", deny_unknown_fields)]
pub enum SweepPattern {
    /// Parallel tracks `spacing_m` apart along `heading_deg`.
    Lawnmower { spacing_m: f64, heading_deg: f64 },
    /// Square spiral outward from the area's centre.
    ExpandingSquare { spacing_m: f64 },
}

/// What a task asks a drone to do.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TaskKind {
    /// Fly through waypoints in order (altitudes relative to home).
    WaypointPath {
        waypoints: Vec<GeoPoint>,
        speed_m_s: Option<f64>,
    },
    /// Sweep a polygon at a fixed height above home.
    AreaSweep {
        area: GeoPolygon,
        pattern: SweepPattern,
        altitude_rel_m: f64,
        speed_m_s: Option<f64>,
    },
    /// Circle a point to look at it.
    Orbit {
        center: LatLon,
        radius_m: f64,
        altitude_rel_m: f64,
        turns: f64,
    },
    /// Follow a polyline (trail, shoreline, contour), `offsets_m` either side.
    FollowLine {
        line: Vec<LatLon>,
        altitude_rel_m: f64,
        offsets_m: Vec<f64>,
        speed_m_s: Option<f64>,
    },
    /// Hold position, for a time or until the next task.
    Hold { duration_s: Option<f64> },
    /// Fly home and land.
    ReturnHome,
}

/// A task the GCS (Global Planner) assigns to a drone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskAssignment {
    pub task: TaskId,
    pub drone: DroneId,
    pub kind: TaskKind,
    /// Higher runs first; 0 is background search.
    pub priority: u8,
    /// The strategy the task serves; `None` for housekeeping (hold, return home).
    pub strategy: Option<Strategy>,
    /// Why the planner issued it.
    pub rationale: String,
    /// Replaces the drone's current task at once when true; otherwise queues after it.
    pub preempt: bool,
}

/// Where a task stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "snake_case", deny_unknown_fields)]
pub enum TaskState {
    Accepted,
    /// Refused, e.g. by the safety envelope; `reason` says why.
    Rejected {
        reason: String,
    },
    Active,
    Completed,
    /// Stopped before completion (failsafe, battery reserve, preemption).
    Aborted {
        reason: String,
    },
}

/// Progress on a task, reported by the drone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskStatus {
    pub task: TaskId,
    pub drone: DroneId,
    pub state: TaskState,
    /// Fraction done, [0, 1].
    pub progress: f64,
    /// Ground area imaged so far for this task, m².
    pub area_covered_m2: f64,
    /// Distance flown on this task, m.
    pub distance_flown_m: f64,
}

/// What the human is asked to decide.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ApprovalSubject {
    /// Switch the dominant strategy (belief-entropy guardrail).
    StrategySwitch { from: Strategy, to: Strategy },
    /// Run tasks that cost more than the autonomy threshold (cost-benefit guardrail).
    CostlyTasks {
        tasks: Vec<TaskAssignment>,
        cost_minutes: f64,
    },
    /// Advocates disagree about a plan.
    AdvocateConcern { concerns: Vec<String> },
    /// Whether a clue is real (e.g. a possible sighting of the person).
    ConfirmClue,
}

/// A decision the GCS or a drone defers to the operator (stage 8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApprovalRequest {
    pub approval: ApprovalId,
    pub clue: Option<ClueId>,
    pub subject: ApprovalSubject,
    pub question: String,
    pub rationale: String,
    pub requested_at: MissionTime,
    /// When the unattended policy (or escalation) takes over.
    pub deadline: Option<MissionTime>,
}

/// The operator's answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "verdict", rename_all = "snake_case", deny_unknown_fields)]
pub enum Verdict {
    Approve,
    Reject,
    /// Approve with a different strategy.
    Modify {
        strategy: Strategy,
    },
}

/// A human decision, with who made it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorDecision {
    pub approval: ApprovalId,
    pub verdict: Verdict,
    pub operator: String,
    pub note: Option<String>,
    pub decided_at: MissionTime,
}

/// The GCS's current belief over strategies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeliefSnapshot {
    pub probabilities: StrategyDistribution,
    /// Normalised Shannon entropy in [0, 1].
    pub entropy: f64,
    /// What caused the latest change, e.g. `clue uav-2:c4 (γ = 0.80)`.
    pub cause: String,
    /// Count of updates applied so far.
    pub revision: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Severity {
    Info,
    Warning,
    Critical,
}

/// A notification for operators: autonomous adaptations, failsafes, link events.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Alert {
    pub severity: Severity,
    /// Which part raised it, e.g. `safety_envelope`.
    pub source: String,
    pub text: String,
    pub clue: Option<ClueId>,
    pub task: Option<TaskId>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeatherCondition {
    Clear,
    Cloudy,
    Rain,
    Snow,
    Fog,
    Storm,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Weather {
    pub condition: WeatherCondition,
    pub temperature_c: f64,
    pub wind_speed_m_s: f64,
    /// Direction the wind blows from, degrees.
    pub wind_from_deg: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Daylight {
    Day,
    CivilTwilight,
    Night,
}

/// Who is lost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Subject {
    /// Key of a lost-person profile in the knowledge base, e.g. `child_4_6`.
    pub profile: String,
    pub age_years: Option<u8>,
    /// Free text: clothing, belongings, condition.
    pub description: String,
}

/// What the GCS knows at the start (E0 of Eq. 1) and tells every drone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionBriefing {
    pub mission: MissionId,
    pub subject: Subject,
    /// Last known point.
    pub lkp: GeoPoint,
    pub minutes_since_lkp: f64,
    pub weather: Weather,
    pub daylight: Daylight,
    /// Name of the map / scenario file the mission uses.
    pub map_ref: String,
    pub home: GeoPoint,
    pub drones: Vec<DroneId>,
    pub geofence: Option<GeoPolygon>,
}

/// A mission-level command from the GCS to a drone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissionCommand {
    Start,
    Pause,
    Resume,
    ReturnHome,
    Land,
    Abort,
}

/// A drone coming online or going offline (the MQTT last will is `online: false`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Presence {
    pub drone: DroneId,
    pub online: bool,
    pub reason: String,
}

/// Application-level acknowledgement: the receiver has stored these messages, so the
/// sender's store-and-forward queue may drop them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ack {
    pub messages: Vec<MessageId>,
}

mod base64_bytes {
    use base64::Engine;
    use base64::engine::general_purpose::STANDARD;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&STANDARD.encode(v))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        let s = String::deserialize(d)?;
        STANDARD.decode(s).map_err(serde::de::Error::custom)
    }
}
