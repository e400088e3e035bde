//! `cairn-onboard log replay`: a flight log's inputs fed back through a fresh core, and the
//! outputs it produces compared with the ones the log holds. Sans-IO: takes the log's records
//! (time, topic, JSON body) in order; `flight_log::read_records` reads them from MCAP files.
//!
//! The log holds every input in full (`/agent/input`, [`AgentInput`]), each before its
//! effects: `start` (the core's [`AgentConfig`](crate::agent::AgentConfig) and id nonce) rebuilds the core, every other
//! input is given to it at its logged time, and `outbox_send` takes the next record from its
//! outbox at that time, as the shell's `poll_mqtt` did. After each input, the records the
//! replayed core logs are compared, one by one, with the records that follow that input in
//! the log up to the next input. A difference in one input's records does not shift the
//! comparison of later inputs.

use super::{Agent, AgentInput, TimedEvent, event::INPUT_TOPIC};
use cairn_proto::MissionTime;
use serde_json::Value;

/// One flight-log record as read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Logged {
    pub time: MissionTime,
    pub topic: String,
    pub data: Value,
}

/// A record the replay did not reproduce: what the log holds and what the core produced
/// (`None`: nothing there).
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// The input after which it happened: its index among the inputs and its time.
    pub input: usize,
    pub time: MissionTime,
    pub logged: Option<Logged>,
    pub replayed: Option<Logged>,
}

/// What a replay found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplayReport {
    /// Inputs fed back (process starts included).
    pub inputs: usize,
    /// Process starts (`start` inputs) in the log.
    pub starts: usize,
    /// Output records compared.
    pub compared: usize,
    /// Every record that differed, counted.
    pub different: usize,
    /// The first differences, in log order (at most the limit given to [`replay`]).
    pub differences: Vec<Difference>,
}

impl ReplayReport {
    pub fn identical(&self) -> bool {
        self.different == 0
    }
}

/// Why a log cannot be replayed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    #[error(
        "the log does not start with the agent's start record (`/agent/input` start): it \
         continues an earlier file of the same run (give that file first) or was written by an \
         agent that did not log its inputs"
    )]
    NoStart,
    #[error("input {index} at {time}: cannot read it: {reason}")]
    BadInput {
        index: usize,
        time: MissionTime,
        reason: String,
    },
}

/// The record in the flight log's form, as it reads back from disk.
fn logged(e: &TimedEvent) -> Logged {
    let r = e.record();
    let data = serde_json::to_vec(&r.data)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or(Value::Null);
    Logged {
        time: r.time,
        topic: r.topic.to_owned(),
        data,
    }
}

/// Feeds one input to the core; what it logs goes to the core's event queue.
fn feed(agent: &mut Agent, input: AgentInput, now: MissionTime) -> Result<(), String> {
    match input {
        AgentInput::Start { .. } => unreachable!("handled by replay"),
        AgentInput::SeqEpoch { boot } => agent.start_seq_epoch(boot),
        AgentInput::RestoreOutbox { records } => agent.restore_outbox(records, now),
        AgentInput::Mavlink { sys, comp, msg } => agent.handle_mavlink(sys, comp, &msg.0, now),
        AgentInput::MavlinkDecodeError { reason } => agent.mavlink_decode_error(reason, now),
        AgentInput::MqttConnected { up } => agent.handle_mqtt_connected(up, now),
        AgentInput::Mqtt { topic, payload } => {
            let bytes = payload.to_vec().ok_or("the payload is not hex")?;
            agent.handle_mqtt(&topic, &bytes, now);
        }
        AgentInput::Detection { report } => {
            agent.handle_detection(*report, now);
        }
        AgentInput::ReportClue { clue } => {
            agent.report_clue(*clue, now);
        }
        AgentInput::Inspect { point } => {
            let _ = agent.request_inspect(point, now);
        }
        AgentInput::Timeout => agent.handle_timeout(now),
        AgentInput::OutboxSend { .. } => {
            // The direct publications were drained after the last input; this reaches the
            // outbox, which logs the record it gives (or nothing: a difference).
            let _ = agent.poll_mqtt(now);
        }
        AgentInput::JournalFailed { error } => agent.journal_failed(error, now),
        AgentInput::JournalRecovered { records } => agent.journal_recovered(records, now),
    }
    // What the shell would send: already logged, not compared again.
    agent.journal.clear();
    agent.mavlink.clear();
    agent.mqtt.clear();
    Ok(())
}

/// Replays `records` (one or more flight logs of one agent run, in order) and compares; keeps
/// the first `max_differences` differences.
pub fn replay(records: &[Logged], max_differences: usize) -> Result<ReplayReport, ReplayError> {
    let mut report = ReplayReport::default();
    let mut agent: Option<Agent> = None;
    let mut i = 0;
    while i < records.len() {
        let rec = &records[i];
        if rec.topic != INPUT_TOPIC {
            // Outputs before the first input: the log does not start at a start record.
            return Err(ReplayError::NoStart);
        }
        let input: AgentInput =
            serde_json::from_value(rec.data.clone()).map_err(|e| ReplayError::BadInput {
                index: report.inputs,
                time: rec.time,
                reason: e.to_string(),
            })?;
        let core = match (input, agent.as_mut()) {
            (AgentInput::Start { config, id_nonce }, _) => {
                report.starts += 1;
                agent.insert(Agent::new(*config, id_nonce))
            }
            (_, None) => return Err(ReplayError::NoStart),
            (input, Some(a)) => {
                feed(a, input, rec.time).map_err(|reason| ReplayError::BadInput {
                    index: report.inputs,
                    time: rec.time,
                    reason,
                })?;
                a
            }
        };
        // The logged records of this input: itself and its outputs, up to the next input.
        let end = records[i + 1..]
            .iter()
            .position(|r| r.topic == INPUT_TOPIC)
            .map_or(records.len(), |p| i + 1 + p);
        let produced: Vec<Logged> = std::iter::from_fn(|| core.poll_event())
            .map(|e| logged(&e))
            .collect();
        let expected = &records[i..end];
        let n = expected.len().max(produced.len());
        // The input record itself is compared too (it must read back as it was written).
        report.compared += n.saturating_sub(1);
        for k in 0..n {
            let (l, p) = (expected.get(k), produced.get(k));
            if l != p {
                report.different += 1;
                if report.differences.len() < max_differences {
                    report.differences.push(Difference {
                        input: report.inputs,
                        time: rec.time,
                        logged: l.cloned(),
                        replayed: p.cloned(),
                    });
                }
            }
        }
        report.inputs += 1;
        i = end;
    }
    if report.starts == 0 {
        return Err(ReplayError::NoStart);
    }
    Ok(report)
}

impl std::fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.identical() {
            return write!(
                f,
                "identical: {} inputs ({} start(s)) replayed, {} output records reproduced",
                self.inputs, self.starts, self.compared
            );
        }
        writeln!(
            f,
            "different: {} of {} output records after {} inputs; the first {}:",
            self.different,
            self.compared,
            self.inputs,
            self.differences.len()
        )?;
        let show = |r: &Option<Logged>| match r {
            Some(r) => format!("{} {} {}", r.time, r.topic, r.data),
            None => "(nothing)".into(),
        };
        for d in &self.differences {
            writeln!(f, "- after input {} at {}:", d.input, d.time)?;
            writeln!(f, "    logged:   {}", show(&d.logged))?;
            writeln!(f, "    replayed: {}", show(&d.replayed))?;
        }
        Ok(())
    }
}
