//! The agent: every onboard core wired together, still sans-IO.
//!
//! Inputs: MAVLink messages, MQTT messages and connection changes, clue reports and inspect
//! requests (hooks for perception and the Local Planner, issues 6 and 7), and time. Outputs,
//! drained by the shell in this order after every input: [`Agent::poll_journal`] (append and
//! fsync before anything is published), [`Agent::poll_mavlink`], [`Agent::poll_mqtt`],
//! [`Agent::poll_event`] (the flight log; every input is among them, in full); then sleep
//! until [`Agent::poll_timeout`], the earliest entry of the timer table ([`Timer`]).
//!
//! Every flight request from the mission passes through the [`SafetyEnvelope`]; only an
//! [`ApprovedCommand`] reaches [`AutopilotLink::execute`].

pub mod event;
pub mod replay;

pub use event::{AgentEvent, AgentInput, Bytes, LinkKind, LogRecord, MavFrame, TimedEvent};

use crate::autopilot::{AutopilotConfig, AutopilotEvent, AutopilotLink, message_name};
use crate::field_error::FieldError;
use crate::gcs_link::{
    Dedup, GcsLinkConfig, JournalOp, LinkLossMonitor, LinkLossStage, Outbox, OutboxRecord,
};
use crate::mission::{
    FlightConfig, FlightRequest, InspectError, Mission, MissionOutput, MissionState, PreflightEvent,
};
use crate::planner::{
    DroneSituation, LocalAction, LocalDecision, LocalPlanner, LocalPlannerConfig,
};
use crate::safety::{ApprovedCommand, FailsafeAction, Refusal, SafetyConfig, SafetyEnvelope};
use crate::vehicle_state::{TelemetryUpdate, VehicleState};
use cairn_proto::topics::{self, Channel};
use cairn_proto::window::{Observed, TimeWindow};
use cairn_proto::{
    Alert, ApprovalRequest, ApprovalSubject, ClueReport, DroneId, Envelope, GeoPoint, LatLon,
    Message, MessageId, MissionCommand, MissionId, MissionTime, NodeId, Presence, Severity,
    TaskState, Telemetry, Verdict,
};
use mavlink::dialects::ardupilotmega::MavMessage;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::time::Duration;

/// What the agent core is configured with: the sections of the file its cores own
/// (`config::OnboardConfig::agent` builds it). The log, broker, outbox directory, perception
/// and clock settings are the shell's and never reach the core.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    pub drone: DroneId,
    pub mission: MissionId,
    pub autopilot: AutopilotConfig,
    /// `[gcs]`'s telemetry rate, re-send interval and link-loss policy.
    pub gcs: GcsLinkConfig,
    pub safety: SafetyConfig,
    pub flight: FlightConfig,
    pub planner: LocalPlannerConfig,
}

impl AgentConfig {
    /// A config for the given ids with every other field at its default.
    pub fn new(drone: DroneId, mission: MissionId) -> Self {
        Self {
            drone,
            mission,
            autopilot: AutopilotConfig::default(),
            gcs: GcsLinkConfig::default(),
            safety: SafetyConfig::default(),
            flight: FlightConfig::default(),
            planner: LocalPlannerConfig::default(),
        }
    }

    /// Checks every section (each core's own `validate`) and what spans two of them; returns
    /// the offending field (e.g. `gcs.link_loss.hold_s`) and why.
    pub fn validate(&self) -> Result<(), FieldError> {
        self.autopilot.validate("autopilot")?;
        self.gcs.validate("gcs")?;
        self.safety
            .validate("safety")
            .map_err(|e| FieldError::new(e.field, e.reason))?;
        self.flight.validate("flight")?;
        if self.flight.takeoff_alt_m > self.safety.max_alt_rel_m {
            return Err(FieldError::new(
                "flight.takeoff_alt_m",
                "above safety.max_alt_rel_m",
            ));
        }
        self.planner
            .validate("planner")
            .map_err(|e| FieldError::new(e.field, e.reason))?;
        Ok(())
    }
}

/// One MQTT publication.
#[derive(Debug, Clone, PartialEq)]
pub struct MqttPublish {
    pub topic: String,
    pub payload: Vec<u8>,
    /// 0 (telemetry) or 1 (reliable channels).
    pub qos: u8,
    pub retain: bool,
}

/// Counters, for the log summary and tests.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct AgentStats {
    pub mavlink_in: u64,
    pub mavlink_rejected: u64,
    pub mqtt_in: u64,
    /// Refused by the topic rules or the time window (`mqtt_stale` counts the latter too).
    pub mqtt_rejected: u64,
    /// GCS envelopes refused as stale or replayed by the receiver's time window.
    pub mqtt_stale: u64,
    /// GCS envelopes stamped more than the window ahead of the GCS's learnt clock: taken,
    /// and the clock followed (`cairn_proto::window::Observed::SteppedAhead`).
    pub mqtt_clock_steps: u64,
    pub mqtt_duplicates: u64,
    pub commands_approved: u64,
    pub commands_refused: u64,
    /// Inspections ended because the envelope refused to fly them.
    pub inspections_abandoned: u64,
    pub failsafes: u64,
    /// Journal ops the shell could not make durable (a full disk under the outbox).
    pub journal_failures: u64,
}

/// Mission ticks run at least this often.
const TICK: Duration = Duration::from_millis(100);

/// Everything that can wake the agent, one table keyed by this enum:
/// [`Agent::next_deadline`] is the earliest entry, [`Agent::poll_timeout`] its time. What
/// moves each entry:
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Timer {
    /// The mission tick, every 100 ms (the state machine advances; a position update ticks it
    /// too). Moved by the timeout that runs it.
    Tick,
    /// The next telemetry publication, every `1 / gcs.telemetry_rate_hz`. Moved by the
    /// timeout that publishes it.
    Telemetry,
    /// The autopilot link's deadline ([`AutopilotLink::poll_timeout`]): our 1 Hz HEARTBEAT,
    /// the PX4 setpoint stream, a command's ACK timeout and retry, a mission upload, the
    /// flight-controller link-loss timeout. Moved by MAVLink input, approved commands and
    /// timeouts.
    Autopilot,
    /// The outbox's next re-send of an unacknowledged record (only while the broker is
    /// connected). Moved by reliable sends, `outbox_send`, acks and connection changes.
    Outbox,
    /// The next GCS link-loss stage (continue, hold, then the final action). Moved by broker
    /// connection changes and the timeout that enters a stage.
    GcsLinkLoss,
    /// The Local Planner's next deadline (an inspection's end, the operator's answer). Moved
    /// by detections, operator decisions, inspections ending and timeouts.
    Planner,
}

/// The agent's own timers ([`Timer::Tick`], [`Timer::Telemetry`]) and the once-a-second
/// `/vehicle_state` record, which wakes nothing of its own: the first timeout at or after it
/// writes it (the tick fires every 100 ms).
#[derive(Debug, Clone, Copy)]
struct OwnTimers {
    tick: MissionTime,
    telemetry: MissionTime,
    state_log: MissionTime,
}

pub struct Agent {
    cfg: AgentConfig,
    link: AutopilotLink,
    state: VehicleState,
    envelope: Option<SafetyEnvelope>,
    mission: Mission,
    planner: LocalPlanner,
    outbox: Outbox,
    dedup: Dedup,
    /// The receiver's time window over the GCS's envelopes.
    window: TimeWindow,
    gcs_loss: LinkLossMonitor,
    /// Upper 64 bits of every message id this run makes (unique per process start).
    id_nonce: u64,
    id_counter: u64,
    seq: u64,
    mqtt_up: bool,
    /// The outbox journal failed and has not been rewritten since: records made meanwhile
    /// are kept and sent, but would not survive a restart.
    journal_down: bool,
    /// The failsafe in force is the link-loss policy's hold (not an envelope breach, not its
    /// final action): the GCS link coming back clears it.
    link_loss_hold: bool,
    fc_link_lost: bool,
    /// The last refusal the GCS was alerted about, and when (refusals repeat at the
    /// setpoint rate; the operator needs each new reason once, not a flood).
    last_refusal_alert: Option<(String, MissionTime)>,
    timers: OwnTimers,
    journal: VecDeque<JournalOp>,
    /// MAVLink messages to send, taken from the autopilot link after every input.
    mavlink: VecDeque<MavMessage>,
    mqtt: VecDeque<MqttPublish>,
    log: VecDeque<TimedEvent>,
    /// Read it with [`Agent::stats`]; still public only for the `cairn` crate's lockstep
    /// tests, which read it directly.
    pub stats: AgentStats,
}

impl Agent {
    /// `id_nonce` must differ between process starts (the shell draws it at random), so
    /// message ids never repeat across restarts.
    /// Takes an [`AgentConfig`], or anything that converts into one (the whole file's
    /// `OnboardConfig` gives up its agent part).
    pub fn new(cfg: impl Into<AgentConfig>, id_nonce: u64) -> Self {
        let cfg: AgentConfig = cfg.into();
        let link = AutopilotLink::new(cfg.autopilot.clone());
        let mission = Mission::new(cfg.flight.clone(), cfg.drone.clone());
        let planner = LocalPlanner::new(cfg.planner.clone(), cfg.drone.as_str());
        let outbox = Outbox::new(cairn_proto::time::secs(cfg.gcs.resend_after_s));
        let gcs_loss = LinkLossMonitor::new(cfg.gcs.link_loss.clone());
        let window = TimeWindow::new(cairn_proto::time::secs(cfg.gcs.stale_after_s));
        let start = AgentInput::Start {
            config: Box::new(cfg.clone()),
            id_nonce,
        };
        let mut agent = Self {
            cfg,
            link,
            state: VehicleState::default(),
            envelope: None,
            mission,
            planner,
            outbox,
            dedup: Dedup::new(4096),
            window,
            gcs_loss,
            id_nonce,
            id_counter: 0,
            seq: 0,
            mqtt_up: false,
            journal_down: false,
            link_loss_hold: false,
            fc_link_lost: false,
            last_refusal_alert: None,
            timers: OwnTimers {
                tick: MissionTime::ZERO,
                telemetry: MissionTime::ZERO,
                state_log: MissionTime::ZERO,
            },
            journal: VecDeque::new(),
            mavlink: VecDeque::new(),
            mqtt: VecDeque::new(),
            log: VecDeque::new(),
            stats: AgentStats::default(),
        };
        agent.input(MissionTime::ZERO, start);
        agent
    }

    pub fn config(&self) -> &AgentConfig {
        &self.cfg
    }

    /// A copy of the counters.
    #[must_use]
    pub fn stats(&self) -> AgentStats {
        self.stats.clone()
    }

    /// Starts envelope numbering at `boot << 32` (the shell counts boots on disk), so `seq`
    /// keeps increasing across process restarts.
    pub fn start_seq_epoch(&mut self, boot: u64) {
        self.input(MissionTime::ZERO, AgentInput::SeqEpoch { boot });
        self.seq = self.seq.max(boot << 32);
    }
    pub fn vehicle(&self) -> &VehicleState {
        &self.state
    }
    pub fn mission_state(&self) -> MissionState {
        self.mission.state()
    }
    pub fn envelope(&self) -> Option<&SafetyEnvelope> {
        self.envelope.as_ref()
    }
    /// Unacknowledged reliable records, oldest first.
    pub fn pending_records(&self) -> Vec<OutboxRecord> {
        self.outbox.records()
    }
    pub fn outbox_len(&self) -> usize {
        self.outbox.len()
    }
    pub fn autopilot(&self) -> &AutopilotLink {
        &self.link
    }
    pub fn local_planner(&self) -> &LocalPlanner {
        &self.planner
    }

    /// MQTT topics the agent subscribes to: its own GCS → drone channels and the briefing.
    pub fn subscriptions(&self) -> Vec<String> {
        let (m, d) = (&self.cfg.mission, &self.cfg.drone);
        let mut v: Vec<String> = [
            Channel::Tasks,
            Channel::Commands,
            Channel::Decisions,
            Channel::Acks,
        ]
        .into_iter()
        .map(|c| topics::drone_topic(m, d, c))
        .collect();
        v.push(topics::gcs_topic(m, Channel::Briefing));
        v
    }

    fn next_id(&mut self) -> MessageId {
        self.id_counter += 1;
        MessageId::from_u128((u128::from(self.id_nonce) << 64) | u128::from(self.id_counter))
    }

    fn envelope_for(&mut self, message: Message, now: MissionTime) -> Envelope {
        let id = self.next_id();
        self.seq += 1;
        Envelope::new(
            id,
            NodeId::Drone(self.cfg.drone.clone()),
            self.seq,
            now,
            message,
        )
    }

    fn topic(&self, c: Channel) -> String {
        topics::drone_topic(&self.cfg.mission, &self.cfg.drone, c)
    }

    fn log(&mut self, now: MissionTime, event: AgentEvent) {
        self.log.push_back(TimedEvent { time: now, event });
    }

    /// Records an input in full, before its effects (what `log replay` feeds back).
    fn input(&mut self, now: MissionTime, input: AgentInput) {
        self.log(now, AgentEvent::Input(input));
    }

    /// After every input: what the autopilot link queued is taken for sending and logged
    /// (HEARTBEATs left out), so the log holds it at the time it was decided.
    fn flush_link(&mut self, now: MissionTime) {
        while let Some(m) = self.link.poll_transmit() {
            if !matches!(m, MavMessage::HEARTBEAT(_)) {
                self.log(
                    now,
                    AgentEvent::MavlinkOut {
                        msg: message_name(&m),
                        debug: format!("{m:?}"),
                    },
                );
            }
            self.mavlink.push_back(m);
        }
    }

    /// Stores a reliable message (journal first) and queues it for publishing.
    fn send_reliable(&mut self, channel: Channel, message: Message, now: MissionTime) -> MessageId {
        let env = self.envelope_for(message, now);
        let payload = String::from_utf8_lossy(&cairn_proto::encode(&env)).into_owned();
        let record = OutboxRecord {
            id: env.id,
            topic: self.topic(channel),
            payload,
        };
        self.log(
            now,
            AgentEvent::MqttOut {
                topic: record.topic.clone(),
                id: env.id,
                message: Box::new(env.message.clone()),
            },
        );
        self.journal.push_back(JournalOp::Put {
            record: record.clone(),
        });
        self.outbox.push(record);
        env.id
    }

    fn send_direct(&mut self, channel: Channel, message: Message, retain: bool, now: MissionTime) {
        let env = self.envelope_for(message, now);
        let qos = if channel.is_reliable() { 1 } else { 0 };
        self.log(
            now,
            AgentEvent::MqttOut {
                topic: self.topic(channel),
                id: env.id,
                message: Box::new(env.message.clone()),
            },
        );
        self.mqtt.push_back(MqttPublish {
            topic: self.topic(channel),
            payload: cairn_proto::encode(&env),
            qos,
            retain,
        });
    }

    fn alert(&mut self, severity: Severity, source: &str, text: String, now: MissionTime) {
        let task = self.mission.current_task().cloned();
        self.send_reliable(
            Channel::Alerts,
            Message::Alert(Alert {
                severity,
                source: source.into(),
                text,
                clue: None,
                task,
            }),
            now,
        );
    }

    /// The retained presence message and the MQTT last will (offline).
    pub fn presence(&self, online: bool, reason: &str) -> (String, Vec<u8>) {
        let msg = Message::Presence(Presence {
            drone: self.cfg.drone.clone(),
            online,
            reason: reason.into(),
        });
        // The will is fixed at connect time; its id only has to be unique.
        let id = MessageId::from_u128(
            (u128::from(self.id_nonce) << 64) | u128::from(u64::MAX - u64::from(online)),
        );
        let env = Envelope::new(
            id,
            NodeId::Drone(self.cfg.drone.clone()),
            0,
            MissionTime::ZERO,
            msg,
        );
        (self.topic(Channel::Presence), cairn_proto::encode(&env))
    }

    /// Records replayed from the journal after a restart: they are re-sent until acked.
    pub fn restore_outbox(&mut self, records: Vec<OutboxRecord>, now: MissionTime) {
        self.input(
            now,
            AgentInput::RestoreOutbox {
                records: records.clone(),
            },
        );
        let n = records.len();
        for r in records {
            self.outbox.push(r);
        }
        self.log(now, AgentEvent::OutboxRestored { records: n });
    }

    // ---- hooks for perception and the Local Planner (issues 6, 7) ----

    /// Publishes a clue report with store-and-forward; returns its message id.
    pub fn report_clue(&mut self, clue: ClueReport, now: MissionTime) -> MessageId {
        self.input(
            now,
            AgentInput::ReportClue {
                clue: Box::new(clue.clone()),
            },
        );
        let id = self.send_clue(clue, now);
        self.flush_link(now);
        id
    }

    fn send_clue(&mut self, clue: ClueReport, now: MissionTime) -> MessageId {
        self.log(
            now,
            AgentEvent::Clue {
                clue: clue.clue.clone(),
                label: clue.label.clone(),
                c_cv: clue.c_cv,
            },
        );
        self.send_reliable(Channel::Clues, Message::ClueReport(clue), now)
    }

    /// Asks the mission to inspect `point` (fly over, hover, resume).
    pub fn request_inspect(&mut self, point: LatLon, now: MissionTime) -> Result<(), InspectError> {
        self.input(now, AgentInput::Inspect { point });
        let r = self.inspect(point, now);
        self.flush_link(now);
        r
    }

    fn inspect(&mut self, point: LatLon, now: MissionTime) -> Result<(), InspectError> {
        let r = self.mission.inspect(point, now);
        self.log(
            now,
            AgentEvent::Inspect {
                point,
                result: r.map_err(|e| e.to_string()),
            },
        );
        self.drain_mission(now);
        r
    }

    /// One detection from the detector or the simulator's camera model (paper stage 1): the
    /// [`LocalPlanner`] decides, the agent carries it out, and the decision is logged on
    /// `/planner/decision` with its rationale.
    pub fn handle_detection(&mut self, report: ClueReport, now: MissionTime) -> LocalDecision {
        self.input(
            now,
            AgentInput::Detection {
                report: Box::new(report.clone()),
            },
        );
        let state = self.mission.state();
        let position = self.state.position;
        let needed = match (self.envelope.as_ref(), position) {
            (Some(env), Some(p)) => Some(env.battery_needed_pct(&GeoPoint::new(
                report.position.lat,
                report.position.lon,
                p.alt_amsl_m,
                p.alt_rel_m,
            ))),
            _ => None,
        };
        let situation = DroneSituation {
            position: position.map(|p| p.latlon()),
            battery_pct: self.state.battery_pct,
            battery_needed_at_object_pct: needed,
            drain_pct_per_min: self.cfg.safety.battery_drain_pct_per_min,
            cruise_speed_m_s: self.cfg.flight.cruise_speed_m_s,
            inspect_hold_s: self.cfg.flight.inspect_hold_s,
            can_inspect: matches!(
                state,
                MissionState::Transit | MissionState::ExecutingTask | MissionState::AwaitingTask
            ),
            task_active: self.mission.current_task().is_some(),
        };
        let d = self.planner.handle_detection(report, &situation, now);
        self.carry_out(&d, now);
        self.flush_link(now);
        d
    }

    /// Logs a Local Planner decision and sends what it asks for.
    fn carry_out(&mut self, d: &LocalDecision, now: MissionTime) {
        self.log(
            now,
            AgentEvent::PlannerDecision {
                action: d.action.clone(),
                track: d.track,
                clue: d.report.as_ref().map(|r| r.clue.clone()),
                expected_value: d.expected_value,
                detour_min: d.detour_min,
                cost_min: d.cost_min,
                rationale: d.rationale.clone(),
            },
        );
        if let Some(r) = d.report.clone() {
            let (clue, label, point) = (r.clue.clone(), r.label.clone(), r.position);
            self.send_clue(r, now);
            match &d.action {
                LocalAction::RequestHelp => {
                    let task = self.mission.current_task().cloned();
                    self.send_reliable(
                        Channel::Alerts,
                        Message::Alert(Alert {
                            severity: Severity::Info,
                            source: "local_planner".into(),
                            text: format!(
                                "help requested: inspect {label} at {:.6},{:.6}: {}",
                                point.lat, point.lon, d.rationale
                            ),
                            clue: Some(clue),
                            task,
                        }),
                        now,
                    );
                }
                LocalAction::DeferToHuman { approval } => {
                    let request = ApprovalRequest {
                        approval: approval.clone(),
                        clue: Some(clue.clone()),
                        subject: ApprovalSubject::ConfirmClue,
                        question: format!(
                            "{} saw a possible {label} ({clue}) at {:.6},{:.6}: divert {} to inspect it{}?",
                            self.cfg.drone,
                            point.lat,
                            point.lon,
                            self.cfg.drone,
                            d.detour_min
                                .map(|m| format!(" ({m:.1} min detour)"))
                                .unwrap_or_default()
                        ),
                        rationale: d.rationale.clone(),
                        requested_at: now,
                        deadline: None,
                    };
                    self.send_reliable(
                        Channel::ApprovalRequests,
                        Message::ApprovalRequest(request),
                        now,
                    );
                }
                _ => {}
            }
        }
        if let (LocalAction::Inspect { point }, Some(track)) = (&d.action, d.track)
            && let Err(why) = self.inspect(*point, now)
            && let Some(back) = self.planner.inspection_refused(track, &why.to_string())
        {
            self.carry_out(&back, now);
        }
    }

    // ---- MAVLink ----

    pub fn handle_mavlink(
        &mut self,
        system_id: u32,
        component_id: u8,
        msg: &MavMessage,
        now: MissionTime,
    ) {
        self.input(
            now,
            AgentInput::Mavlink {
                sys: system_id,
                comp: component_id,
                msg: MavFrame(Box::new(msg.clone())),
            },
        );
        self.stats.mavlink_in += 1;
        self.log(
            now,
            AgentEvent::MavlinkIn {
                sys: system_id,
                comp: component_id,
                msg: message_name(msg),
                debug: format!("{msg:?}"),
            },
        );
        self.link.handle_message(system_id, component_id, msg, now);
        self.drain_link(now);
        self.flush_link(now);
    }

    /// A frame the shell could not decode (CRC, unknown id, truncated).
    pub fn mavlink_decode_error(&mut self, reason: String, now: MissionTime) {
        self.input(
            now,
            AgentInput::MavlinkDecodeError {
                reason: reason.clone(),
            },
        );
        self.stats.mavlink_rejected += 1;
        self.log(
            now,
            AgentEvent::Rejected {
                link: LinkKind::Mavlink,
                topic: None,
                message: None,
                reason,
            },
        );
    }

    fn drain_link(&mut self, now: MissionTime) {
        let mut position_update = false;
        while let Some(ev) = self.link.poll_event() {
            match &ev {
                AutopilotEvent::Telemetry(u) => {
                    self.state.apply(u, now);
                    match u {
                        TelemetryUpdate::Home(h) if self.envelope.is_none() => {
                            self.envelope = Some(SafetyEnvelope::new(self.cfg.safety.clone(), *h));
                            self.log(now, AgentEvent::EnvelopeArmed { home: *h });
                        }
                        TelemetryUpdate::Position { .. } => position_update = true,
                        _ => {}
                    }
                }
                AutopilotEvent::LinkUp { flavour, system_id } => {
                    self.log(
                        now,
                        AgentEvent::MavlinkUp {
                            flavour: *flavour,
                            system_id: *system_id,
                        },
                    );
                    if self.fc_link_lost {
                        self.fc_link_lost = false;
                        let action = self.cfg.autopilot.on_link_regained;
                        self.alert(
                            Severity::Warning,
                            "autopilot_link",
                            format!("flight-controller link regained: {action}"),
                            now,
                        );
                        self.command_failsafe(action, now);
                    }
                }
                AutopilotEvent::LinkLost { silent_s } => {
                    self.fc_link_lost = true;
                    let why =
                        format!("flight-controller link lost ({silent_s:.1} s without HEARTBEAT)");
                    self.log(
                        now,
                        AgentEvent::MavlinkLost {
                            silent_s: *silent_s,
                        },
                    );
                    if self.state.airborne() {
                        self.mission
                            .failsafe(self.cfg.autopilot.on_link_regained, &why);
                        self.stats.failsafes += 1;
                    }
                    self.alert(Severity::Critical, "autopilot_link", why, now);
                }
                AutopilotEvent::Rejected { message, reason } => {
                    self.stats.mavlink_rejected += 1;
                    tracing::debug!(message, reason, "rejected MAVLink message");
                    self.log(
                        now,
                        AgentEvent::Rejected {
                            link: LinkKind::Mavlink,
                            topic: None,
                            message: Some(message.clone()),
                            reason: reason.clone(),
                        },
                    );
                }
                AutopilotEvent::CommandDone {
                    command,
                    ok,
                    detail,
                } => {
                    if !ok {
                        tracing::warn!(command, detail, "command failed");
                    }
                    self.log(
                        now,
                        AgentEvent::CommandDone {
                            command: command.clone(),
                            ok: *ok,
                            detail: detail.clone(),
                        },
                    );
                }
                AutopilotEvent::MissionUpload { ok, detail } => {
                    self.log(
                        now,
                        AgentEvent::MissionUpload {
                            ok: *ok,
                            detail: detail.clone(),
                        },
                    );
                }
                AutopilotEvent::StatusText { severity, text } => {
                    self.log(
                        now,
                        AgentEvent::StatusText {
                            severity: severity.clone(),
                            text: text.clone(),
                        },
                    );
                }
            }
        }
        if position_update {
            self.check_envelope(now);
            self.tick_mission(now);
        }
    }

    /// The continuous envelope check; a new failsafe overrides the mission at once.
    fn check_envelope(&mut self, now: MissionTime) {
        let Some(env) = self.envelope.as_mut() else {
            return;
        };
        let status = env.check(&self.state, now);
        if let Some((action, reason)) = status.newly_triggered {
            self.stats.failsafes += 1;
            tracing::warn!(%action, reason, "failsafe");
            self.log(
                now,
                AgentEvent::Failsafe {
                    action,
                    reason: reason.clone(),
                    breaches: status.breaches.clone(),
                },
            );
            self.mission.failsafe(action, &reason);
            if let Some(cmd) = self
                .envelope
                .as_ref()
                .and_then(|e| e.failsafe_command(&self.state, now))
            {
                self.execute(cmd, now);
            }
            self.alert(
                Severity::Critical,
                "safety_envelope",
                format!("failsafe {action}: {reason}"),
                now,
            );
            self.drain_mission(now);
        }
    }

    /// Link-loss policies command a safe action directly (the envelope always approves these).
    fn command_failsafe(&mut self, action: FailsafeAction, now: MissionTime) {
        let Some(env) = self.envelope.as_ref() else {
            return;
        };
        let cmd = match action {
            FailsafeAction::Hold => match self.state.position {
                Some(p) => env.approve_hold(p, now),
                None => env.approve_land(now),
            },
            FailsafeAction::Rtl => env.approve_rtl(now),
            FailsafeAction::Land => env.approve_land(now),
        };
        self.execute(cmd, now);
    }

    fn execute(&mut self, cmd: ApprovedCommand, now: MissionTime) {
        self.stats.commands_approved += 1;
        let (action, reason) = (cmd.action().clone(), cmd.reason().to_owned());
        let r = self.link.execute(cmd, now);
        self.log(
            now,
            AgentEvent::Approved {
                action,
                reason,
                sent: r.map_err(|e| e.to_string()),
            },
        );
    }

    fn refuse(&mut self, what: &FlightRequest, refusal: &Refusal, now: MissionTime) {
        self.stats.commands_refused += 1;
        self.log(
            now,
            AgentEvent::Refused {
                request: what.clone(),
                refusal: refusal.clone(),
            },
        );
        self.alert_refusal(format!("refused {}: {refusal}", what.kind()), now);
    }

    /// A refusal reaches the GCS as an alert and the log at WARN: each new reason at once,
    /// the same one again after 30 s of mission time.
    fn alert_refusal(&mut self, text: String, now: MissionTime) {
        const REPEAT: Duration = Duration::from_secs(30);
        let repeat = self
            .last_refusal_alert
            .as_ref()
            .is_some_and(|(last, at)| last == &text && now.since(*at) < REPEAT);
        if repeat {
            return;
        }
        tracing::warn!(%text, "safety envelope refusal");
        self.last_refusal_alert = Some((text.clone(), now));
        self.alert(Severity::Warning, "safety_envelope", text, now);
    }

    fn tick_mission(&mut self, now: MissionTime) {
        self.mission.tick(&self.state, self.envelope.as_ref(), now);
        self.drain_mission(now);
    }

    fn drain_mission(&mut self, now: MissionTime) {
        let mut inspection_over = false;
        while let Some(out) = self.mission.poll_output() {
            match out {
                MissionOutput::Transition { from, to, cause } => {
                    inspection_over |= from == MissionState::Inspecting;
                    tracing::info!(
                        from = from.as_str(),
                        to = to.as_str(),
                        cause,
                        "mission transition"
                    );
                    self.log(now, AgentEvent::Transition { from, to, cause });
                }
                MissionOutput::TaskStatus(s) => {
                    if let TaskState::Rejected { reason } = &s.state {
                        // The task itself is refused (the envelope vetted its plan, or it
                        // was not ours): the log and the GCS hear it beyond task_status.
                        self.log(
                            now,
                            AgentEvent::TaskRefused {
                                task: s.task.clone(),
                                reason: reason.clone(),
                            },
                        );
                        self.alert_refusal(format!("task {} refused: {reason}", s.task), now);
                    }
                    self.send_reliable(Channel::TaskStatus, Message::TaskStatus(s), now);
                }
                MissionOutput::Request(req) => self.approve_and_send(req, now),
                MissionOutput::Preflight(e) => self.preflight_event(e, now),
            }
        }
        if inspection_over {
            for d in self.planner.inspection_finished(now) {
                self.carry_out(&d, now);
            }
        }
    }

    /// Preflight progress: each new reason to wait at INFO, the timeout as a critical alert.
    fn preflight_event(&mut self, e: PreflightEvent, now: MissionTime) {
        match &e {
            PreflightEvent::Waiting { reason, waited_s } => {
                tracing::info!(reason, waited_s, "waiting to arm");
            }
            PreflightEvent::Ready { waited_s } => {
                tracing::info!(waited_s, "ready to arm");
            }
            PreflightEvent::TimedOut { reason, waited_s } => {
                let text = format!("not ready to arm after {waited_s:.0} s: {reason}");
                tracing::error!(reason, waited_s, "preflight timed out: not ready to arm");
                self.alert(Severity::Critical, "preflight", text, now);
            }
        }
        self.log(now, AgentEvent::Preflight(e));
    }

    /// Why preflight is waiting to arm, while it is.
    pub fn preflight_blocker(&self) -> Option<&str> {
        self.mission.preflight_blocker()
    }

    fn approve_and_send(&mut self, req: FlightRequest, now: MissionTime) {
        let Some(env) = self.envelope.as_ref() else {
            self.refuse(
                &req,
                &Refusal::NotReady {
                    what: "no home position: envelope not armed".into(),
                },
                now,
            );
            return;
        };
        let result = match &req {
            FlightRequest::Arm => env.approve_arm(&self.state, now),
            FlightRequest::Takeoff { alt_rel_m } => env.approve_takeoff(*alt_rel_m, now),
            FlightRequest::Goto { target, speed_m_s } => env
                .approve_goto(&self.state, target, *speed_m_s, now)
                .map(|(c, _)| c),
            FlightRequest::Hold => match self.state.position {
                Some(p) => Ok(env.approve_hold(p, now)),
                None => Err(Refusal::NotReady {
                    what: "no position to hold at".into(),
                }),
            },
            FlightRequest::Land => Ok(env.approve_land(now)),
        };
        match result {
            Ok(cmd) => self.execute(cmd, now),
            Err(refusal) => {
                self.refuse(&req, &refusal, now);
                // A refused inspection ends at once: the clue goes to the GCS as not
                // inspected and the drone returns to its task (never a loop of refusals).
                let is_goto = matches!(req, FlightRequest::Goto { .. });
                if is_goto && self.mission.abandon_inspection(&refusal.to_string()) {
                    self.stats.inspections_abandoned += 1;
                    for d in self.planner.inspections_refused(&refusal.to_string()) {
                        self.carry_out(&d, now);
                    }
                } else if is_goto
                    && !matches!(
                        refusal,
                        Refusal::FailsafeActive { .. } | Refusal::NotReady { .. }
                    )
                {
                    // A task leg refused from here: the autopilot must not fly on to the last
                    // approved target (the vehicle may have drifted into the fence margin).
                    self.mission.leg_refused(
                        &refusal.to_string(),
                        self.envelope.as_ref(),
                        &self.state,
                        now,
                    );
                }
                // Flying home on a refused straight line: let the autopilot's RTL do it.
                if self.mission.state() == MissionState::ReturningHome
                    && !matches!(refusal, Refusal::FailsafeActive { .. })
                    && let Some(cmd) = self.envelope.as_ref().map(|e| e.approve_rtl(now))
                {
                    self.execute(cmd, now);
                }
            }
        }
    }

    // ---- MQTT ----

    pub fn handle_mqtt_connected(&mut self, up: bool, now: MissionTime) {
        self.input(now, AgentInput::MqttConnected { up });
        if up == self.mqtt_up {
            return;
        }
        self.mqtt_up = up;
        self.outbox.set_connected(up);
        self.log(
            now,
            AgentEvent::MqttLink {
                up,
                outbox: self.outbox.len(),
            },
        );
        if up {
            self.gcs_loss.link_up();
            self.link_regained(now);
            let (topic, payload) = self.presence(true, "agent connected");
            self.mqtt.push_back(MqttPublish {
                topic,
                payload,
                qos: 1,
                retain: true,
            });
        } else {
            self.gcs_loss.link_down(now);
        }
    }

    fn reject_mqtt(&mut self, topic: &str, reason: String, now: MissionTime) {
        self.stats.mqtt_rejected += 1;
        tracing::warn!(topic, reason, "rejected MQTT message");
        self.log(
            now,
            AgentEvent::Rejected {
                link: LinkKind::Mqtt,
                topic: Some(topic.to_owned()),
                message: None,
                reason,
            },
        );
    }

    pub fn handle_mqtt(&mut self, topic: &str, payload: &[u8], now: MissionTime) {
        self.input(
            now,
            AgentInput::Mqtt {
                topic: topic.to_owned(),
                payload: Bytes::new(payload),
            },
        );
        self.mqtt_message(topic, payload, now);
        self.flush_link(now);
    }

    fn mqtt_message(&mut self, topic: &str, payload: &[u8], now: MissionTime) {
        self.stats.mqtt_in += 1;
        let me = NodeId::Drone(self.cfg.drone.clone());
        let env = match topics::accept(&self.cfg.mission, &me, topic, payload) {
            Ok((_, env)) => env,
            Err(e) => return self.reject_mqtt(topic, e.to_string(), now),
        };
        match self.window.check(&env, now) {
            Err(stale) => {
                self.stats.mqtt_stale += 1;
                return self.reject_mqtt(topic, stale.to_string(), now);
            }
            Ok(Observed::SteppedAhead { by_s }) => {
                // Followed, not refused (a step forward cannot replay anything), but it makes
                // the sender's older envelopes stale: a forged future stamp would show here.
                self.stats.mqtt_clock_steps += 1;
                tracing::warn!(sender = %env.sender, by_s, topic, "sender's clock stepped ahead");
                self.log(
                    now,
                    AgentEvent::ClockStepped {
                        sender: env.sender.clone(),
                        by_s,
                    },
                );
            }
            Ok(_) => {}
        }
        if !self.dedup.first_time(env.id) {
            self.stats.mqtt_duplicates += 1;
            self.log(
                now,
                AgentEvent::MqttDuplicate {
                    topic: topic.to_owned(),
                    id: env.id,
                },
            );
            return;
        }
        self.log(
            now,
            AgentEvent::MqttIn {
                topic: topic.to_owned(),
                id: env.id,
                message: Box::new(env.message.clone()),
            },
        );
        match env.message {
            Message::TaskAssignment(task) => {
                self.mission
                    .assign(task, self.envelope.as_ref(), &self.state, now);
                self.drain_mission(now);
            }
            Message::MissionCommand(cmd) => self.handle_command(cmd, now),
            Message::Ack(ack) => {
                let dropped = self.outbox.ack(&ack.messages);
                if !dropped.is_empty() {
                    self.journal.push_back(JournalOp::Ack { ids: dropped });
                }
            }
            Message::OperatorDecision(d) => {
                self.log(
                    now,
                    AgentEvent::OperatorDecision {
                        approval: d.approval.clone(),
                        verdict: d.verdict.clone(),
                    },
                );
                // A Local Planner deferral: divert to inspect when approved.
                let approved = !matches!(d.verdict, Verdict::Reject);
                if let Some(point) = self.planner.operator_decided(&d.approval, approved) {
                    let _ = self.inspect(point, now);
                }
            }
            Message::MissionBriefing(b) => {
                self.planner.set_subject(&b.subject.description);
                self.log(
                    now,
                    AgentEvent::Briefing {
                        mission: b.mission.clone(),
                        home: b.home,
                    },
                );
            }
            _ => {}
        }
    }

    /// Clears the envelope's latched failsafe if no breach remains, logged with who asked
    /// (`by`); a refusal is logged and alerted as "`what` refused". Returns whether cleared.
    fn clear_failsafe(&mut self, by: &str, what: &str, now: MissionTime) -> bool {
        let cleared = match self.envelope.as_mut() {
            Some(env) => env.clear_failsafe(&self.state, now),
            None => Ok(()),
        };
        match cleared {
            Ok(()) => {
                self.log(now, AgentEvent::FailsafeCleared { by: by.to_owned() });
                self.mission
                    .failsafe_cleared(self.envelope.as_ref(), &self.state, now);
                true
            }
            Err(why) => {
                self.log(
                    now,
                    AgentEvent::FailsafeClearRefused {
                        reason: why.to_string(),
                        by: by.to_owned(),
                    },
                );
                self.alert(
                    Severity::Warning,
                    "safety_envelope",
                    format!("{what} refused: {why}"),
                    now,
                );
                false
            }
        }
    }

    /// The GCS link is back after a link-loss hold: the hold was only for the silence, so it
    /// clears (when no envelope breach remains) and the drone takes tasks again; the GCS
    /// re-plans the tasks the hold aborted. A link-loss RTL or land goes on.
    fn link_regained(&mut self, now: MissionTime) {
        if !std::mem::take(&mut self.link_loss_hold) {
            return;
        }
        let envelope_latched = self
            .envelope
            .as_ref()
            .is_some_and(|e| e.failsafe().is_some());
        if self.mission.state() == MissionState::Failsafe
            && self.mission.failsafe_active() == Some(FailsafeAction::Hold)
            && !envelope_latched
            && self.clear_failsafe("GCS link regained", "resume after the link loss", now)
        {
            self.drain_mission(now);
        }
    }

    fn handle_command(&mut self, cmd: MissionCommand, now: MissionTime) {
        let recall = matches!(cmd, MissionCommand::ReturnHome | MissionCommand::Abort);
        if cmd == MissionCommand::Resume && self.mission.state() == MissionState::Failsafe {
            self.clear_failsafe("operator resume", "resume", now);
        } else if recall
            && self.mission.state() == MissionState::Failsafe
            && self.mission.failsafe_active() == Some(FailsafeAction::Hold)
            && self.state.airborne()
        {
            // A recall while a failsafe holds escalates it to RTL (the envelope always
            // approves going home); a hold that waits for nobody is how drones got stranded.
            let reason = format!("{cmd:?} command while in a failsafe hold");
            tracing::warn!(reason, "failsafe hold escalated to RTL");
            self.log(
                now,
                AgentEvent::FailsafeEscalated {
                    action: FailsafeAction::Rtl,
                    reason: reason.clone(),
                },
            );
            self.mission.command(cmd, now); // aborts the queue
            self.mission.failsafe(FailsafeAction::Rtl, &reason);
            self.command_failsafe(FailsafeAction::Rtl, now);
        } else if cmd == MissionCommand::Start
            && !self.state.airborne()
            && self
                .envelope
                .as_ref()
                .is_some_and(|e| e.failsafe().is_some())
        {
            // A failsafe that brought the drone down (a spent battery) latches; on the ground
            // a new launch clears it once no breach remains (the crew swapped the battery).
            if self.clear_failsafe("start command on the ground", "start", now) {
                self.mission.command(cmd, now);
            }
        } else {
            self.mission.command(cmd, now);
        }
        self.drain_mission(now);
    }

    // ---- time ----

    /// The timer table: every [`Timer`] and its deadline, if it has one now.
    #[must_use]
    pub fn deadlines(&self) -> [(Timer, Option<MissionTime>); 6] {
        [
            (Timer::Tick, Some(self.timers.tick)),
            (Timer::Telemetry, Some(self.timers.telemetry)),
            (Timer::Autopilot, Some(self.link.poll_timeout())),
            (Timer::Outbox, self.outbox.poll_timeout()),
            (Timer::GcsLinkLoss, self.gcs_loss.poll_timeout()),
            (Timer::Planner, self.planner.poll_timeout()),
        ]
    }

    /// The earliest deadline and whose it is (the tick always has one).
    #[must_use]
    pub fn next_deadline(&self) -> (Timer, MissionTime) {
        self.deadlines()
            .into_iter()
            .filter_map(|(timer, at)| Some((timer, at?)))
            .min_by_key(|(_, at)| *at)
            .unwrap_or((Timer::Tick, self.timers.tick))
    }

    /// When to call [`Self::handle_timeout`] next: [`Self::next_deadline`]'s time.
    #[must_use]
    pub fn poll_timeout(&self) -> MissionTime {
        self.next_deadline().1
    }

    pub fn handle_timeout(&mut self, now: MissionTime) {
        self.input(now, AgentInput::Timeout);
        self.timeout(now);
        self.flush_link(now);
    }

    fn timeout(&mut self, now: MissionTime) {
        self.link.handle_timeout(now);
        self.drain_link(now);
        for d in self.planner.handle_timeout(now) {
            self.carry_out(&d, now);
        }
        if now >= self.timers.tick {
            self.timers.tick = now + TICK;
            self.tick_mission(now);
        }
        if let Some(stage) = self.gcs_loss.tick(now) {
            let down = self
                .gcs_loss
                .down_since()
                .map_or(0.0, |s| now.since(s).as_secs_f64());
            self.log(
                now,
                AgentEvent::GcsLinkLoss {
                    stage,
                    down_s: down,
                },
            );
            let action = match stage {
                LinkLossStage::Continue => None,
                LinkLossStage::Hold => Some(FailsafeAction::Hold),
                LinkLossStage::Final { action } => Some(action),
            };
            if let Some(action) = action
                && self.state.airborne()
            {
                self.stats.failsafes += 1;
                let reason = format!("GCS link lost for {down:.0} s");
                tracing::warn!(%action, reason, "link-loss failsafe");
                self.log(
                    now,
                    AgentEvent::LinkLossFailsafe {
                        action,
                        reason: reason.clone(),
                    },
                );
                // Queued with store-and-forward: the GCS reads it when the link is back.
                self.alert(
                    Severity::Critical,
                    "gcs_link_loss",
                    format!("failsafe {action}: {reason}"),
                    now,
                );
                self.link_loss_hold = action == FailsafeAction::Hold
                    && self
                        .envelope
                        .as_ref()
                        .is_none_or(|e| e.failsafe().is_none());
                self.mission.failsafe(action, &reason);
                self.drain_mission(now);
                self.command_failsafe(action, now);
            }
        }
        if now >= self.timers.telemetry {
            self.timers.telemetry = now + cairn_proto::time::period(self.cfg.gcs.telemetry_rate_hz);
            if self.mqtt_up
                && let Some(t) = self.telemetry()
            {
                self.send_direct(Channel::Telemetry, Message::Telemetry(t), false, now);
            }
        }
        if now >= self.timers.state_log {
            self.timers.state_log = now + Duration::from_secs(1);
            self.log(
                now,
                AgentEvent::VehicleState {
                    vehicle: Box::new(self.state.clone()),
                    mission_state: self.mission.state(),
                    outbox: self.outbox.len(),
                },
            );
        }
    }

    fn telemetry(&self) -> Option<Telemetry> {
        let position = self.state.position?;
        Some(Telemetry {
            position,
            velocity_ned_m_s: self.state.velocity_ned_m_s,
            heading_deg: self.state.heading_deg.rem_euclid(360.0),
            battery_pct: self.state.battery_pct.unwrap_or(0.0).clamp(0.0, 100.0),
            battery_voltage_v: self.state.battery_voltage_v.unwrap_or(0.0).max(0.0),
            armed: self.state.armed,
            flight_mode: self
                .state
                .mode
                .map(|m| m.name_for(self.state.flavour))
                .unwrap_or_else(|| "UNKNOWN".into()),
            mission_state: self.mission.state().as_str().into(),
            current_task: self.mission.current_task().cloned(),
            gps_fix: self.state.gps_fix,
            failsafe_active: self.mission.state() == MissionState::Failsafe,
        })
    }

    /// The shell could not make a journal op durable (`error`: what the OS said). The
    /// record stays in the outbox and is still sent, but a restart would lose it, so the
    /// GCS is told at once (critical alert; once per outage) and the log says why. Call
    /// [`Self::journal_recovered`] once the pending records are on disk again.
    pub fn journal_failed(&mut self, error: String, now: MissionTime) {
        self.input(
            now,
            AgentInput::JournalFailed {
                error: error.clone(),
            },
        );
        self.stats.journal_failures += 1;
        if std::mem::replace(&mut self.journal_down, true) {
            return;
        }
        tracing::error!(
            error,
            "outbox journal write failed: new records are not durable"
        );
        self.alert(
            Severity::Critical,
            "outbox_journal",
            format!(
                "outbox journal write failed ({error}): clue reports are still sent, but one \
                 not acknowledged before a restart would be lost"
            ),
            now,
        );
    }

    /// The journal was rewritten with every pending record (`records`) after a failure.
    pub fn journal_recovered(&mut self, records: usize, now: MissionTime) {
        self.input(now, AgentInput::JournalRecovered { records });
        if !std::mem::replace(&mut self.journal_down, false) {
            return;
        }
        tracing::warn!(records, "outbox journal writable again");
        self.alert(
            Severity::Warning,
            "outbox_journal",
            format!("outbox journal writable again: {records} pending record(s) on disk"),
            now,
        );
    }

    /// Whether the journal failed and has not been rewritten since.
    pub fn journal_down(&self) -> bool {
        self.journal_down
    }

    // ---- outputs ----

    #[must_use]
    pub fn poll_journal(&mut self) -> Option<JournalOp> {
        self.journal.pop_front()
    }

    /// The next MAVLink message to send (logged when it was queued, at that input's time;
    /// `_now` is kept for callers).
    #[must_use]
    pub fn poll_mavlink(&mut self, _now: MissionTime) -> Option<MavMessage> {
        self.mavlink.pop_front()
    }

    /// Call only after [`Self::poll_journal`] is drained and synced.
    #[must_use]
    pub fn poll_mqtt(&mut self, now: MissionTime) -> Option<MqttPublish> {
        if let Some(p) = self.mqtt.pop_front() {
            return Some(p);
        }
        let r = self.outbox.poll_transmit(now)?;
        self.input(now, AgentInput::OutboxSend { id: r.id });
        let payload = self.restamp(&r.payload, now);
        Some(MqttPublish {
            topic: r.topic,
            payload,
            qos: 1,
            retain: false,
        })
    }

    /// A stored record's envelope stamped with the time it is sent (the receivers' time
    /// window measures that), numbered in this run if it was made by an earlier one; its
    /// id and message stay as stored.
    fn restamp(&mut self, payload: &str, now: MissionTime) -> Vec<u8> {
        let Ok(mut env) = cairn_proto::decode(payload.as_bytes()) else {
            // Our own encoding; should it not decode, the receiver says why.
            return payload.as_bytes().to_vec();
        };
        env.mission_time = now;
        if env.seq >> 32 < self.seq >> 32 {
            self.seq += 1;
            env.seq = self.seq;
        }
        cairn_proto::encode(&env)
    }

    /// The next event for the flight log: inputs in full and everything decided.
    #[must_use]
    pub fn poll_event(&mut self) -> Option<TimedEvent> {
        self.log.pop_front()
    }

    /// [`Self::poll_event`] in the flight log's form (topic and JSON body).
    #[must_use]
    pub fn poll_log(&mut self) -> Option<LogRecord> {
        self.poll_event().map(|e| e.record())
    }

    /// Publications sent from the outbox, re-sends included.
    pub fn outbox_sent_total(&self) -> u64 {
        self.outbox.sent_total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_timer_table_gives_the_next_deadline() {
        let d = DroneId::new("uav-1").unwrap();
        let m = MissionId::new("m-1").unwrap();
        let mut a = Agent::new(AgentConfig::new(d, m), 1);
        a.handle_timeout(MissionTime::ZERO);
        let table = a.deadlines();
        assert_eq!(table[0], (Timer::Tick, Some(MissionTime::from_millis(100))));
        assert_eq!(
            table[1],
            (Timer::Telemetry, Some(MissionTime::from_millis(500)))
        );
        // No broker: no re-sends and no link-loss stage yet.
        assert_eq!(table[3], (Timer::Outbox, None));
        let (timer, at) = a.next_deadline();
        assert_eq!(a.poll_timeout(), at);
        assert!(at <= MissionTime::from_millis(100), "{timer:?} at {at}");
        assert_eq!(a.stats(), a.stats);
    }

    fn agent() -> Agent {
        let d = DroneId::new("uav-1").unwrap();
        let m = MissionId::new("m-1").unwrap();
        Agent::new(AgentConfig::new(d, m), 1)
    }

    fn stored(a: &Agent, id: u128, seq: u64, at: MissionTime) -> OutboxRecord {
        let env = Envelope::new(
            MessageId::from_u128(id),
            NodeId::Drone(a.cfg.drone.clone()),
            seq,
            at,
            Message::Alert(Alert {
                severity: Severity::Info,
                source: "test".into(),
                text: "stored".into(),
                clue: None,
                task: None,
            }),
        );
        OutboxRecord {
            id: env.id,
            topic: a.topic(Channel::Alerts),
            payload: String::from_utf8_lossy(&cairn_proto::encode(&env)).into_owned(),
        }
    }

    fn gcs_ack(a: &Agent, id: u128, stamp: MissionTime, acked: MessageId) -> (String, Vec<u8>) {
        let env = Envelope::new(
            MessageId::from_u128(id),
            NodeId::Gcs,
            u64::try_from(id).unwrap(),
            stamp,
            Message::Ack(cairn_proto::Ack {
                messages: vec![acked],
            }),
        );
        let topic = topics::drone_topic(&a.cfg.mission, &a.cfg.drone, Channel::Acks);
        (topic, cairn_proto::encode(&env))
    }

    /// An agent with one record in its outbox (its id returned) that has heard the GCS once,
    /// stamped 1,000 s on the GCS's clock at 40 s on its own.
    fn agent_hearing_the_gcs_at_1000_s() -> (Agent, MessageId) {
        let mut a = agent();
        let s = MissionTime::from_millis;
        let record = stored(&a, 7, 1, s(0));
        let kept = record.id;
        a.restore_outbox(vec![record], s(0));
        let (t, p) = gcs_ack(&a, 1, s(1_000_000), MessageId::from_u128(99));
        a.handle_mqtt(&t, &p, s(40_000));
        (a, kept)
    }

    #[test]
    fn a_gcs_envelope_stamped_behind_the_window_is_refused_and_logged() {
        let s = MissionTime::from_millis;
        // One record in the outbox; the GCS's clock reads 1,000 s when ours reads 40 s.
        let (mut a, kept) = agent_hearing_the_gcs_at_1000_s();
        // Twenty minutes later, an ack stamped back then (kept, or forged from a capture).
        let (t, p) = gcs_ack(&a, 2, s(1_000_000), kept);
        a.handle_mqtt(&t, &p, s(1_240_000));
        assert_eq!(a.stats().mqtt_stale, 1);
        assert_eq!(a.outbox_len(), 1, "a stale ack dropped the record");
        let logged: Vec<TimedEvent> = std::iter::from_fn(|| a.poll_event()).collect();
        assert!(
            logged
                .iter()
                .any(|e| matches!(&e.event, AgentEvent::Rejected { reason, .. }
                if reason.contains("behind gcs's clock") && reason.contains("window 600 s"))),
            "{logged:?}"
        );
        // The same ack stamped now is taken.
        let (t, p) = gcs_ack(&a, 3, s(2_200_000), kept);
        a.handle_mqtt(&t, &p, s(1_240_000));
        assert_eq!(a.outbox_len(), 0);
        assert_eq!(a.stats().mqtt_stale, 1);
    }

    #[test]
    fn a_gcs_clock_stepping_ahead_beyond_the_window_is_followed_counted_and_logged() {
        let s = MissionTime::from_millis;
        // One record in the outbox; the GCS's clock reads 1,000 s when ours reads 40 s.
        let (mut a, kept) = agent_hearing_the_gcs_at_1000_s();
        assert_eq!(a.stats().mqtt_clock_steps, 0);
        // One second later on our clock, the GCS's reads 1,000 s further: taken, not refused.
        let (t, p) = gcs_ack(&a, 2, s(2_001_000), kept);
        a.handle_mqtt(&t, &p, s(41_000));
        assert_eq!(a.outbox_len(), 0, "the stepped ack was refused");
        assert_eq!(a.stats().mqtt_clock_steps, 1);
        assert_eq!(a.stats().mqtt_stale, 0);
        let logged: Vec<TimedEvent> = std::iter::from_fn(|| a.poll_event()).collect();
        assert!(
            logged.iter().any(|e| matches!(&e.event,
                AgentEvent::ClockStepped { sender: NodeId::Gcs, by_s } if (*by_s - 1000.0).abs() < 1e-6)),
            "{logged:?}"
        );
        // The clock is followed: an envelope stamped by the old clock is now stale.
        let (t, p) = gcs_ack(&a, 3, s(1_002_000), MessageId::from_u128(98));
        a.handle_mqtt(&t, &p, s(42_000));
        assert_eq!(a.stats().mqtt_stale, 1);
    }

    #[test]
    fn a_record_of_an_earlier_run_is_sent_stamped_now_in_this_run() {
        let mut a = agent();
        a.start_seq_epoch(3);
        let s = MissionTime::from_millis;
        let record = stored(&a, 7, (2 << 32) + 5, s(10_000));
        a.restore_outbox(vec![record.clone()], s(1_000));
        a.handle_mqtt_connected(true, s(500_000));
        let sent = std::iter::from_fn(|| a.poll_mqtt(s(500_000)))
            .find(|p| p.topic == record.topic)
            .expect("the stored record is sent");
        let env = cairn_proto::decode(&sent.payload).unwrap();
        assert_eq!(env.id, record.id);
        assert_eq!(env.mission_time, s(500_000));
        assert_eq!(env.seq >> 32, 3, "seq {:#x}", env.seq);
        assert!(matches!(env.message, Message::Alert(_)));
    }
}
