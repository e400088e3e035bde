//! The flight log: every [`TimedEvent`] of the agent core (its inputs in full, inbound and
//! outbound messages, transitions, envelope decisions, failsafes, link events) in an MCAP
//! file that Foxglove opens, one channel per topic ([`crate::agent::AgentEvent::topic`]), JSON
//! messages, log time = the mission clock in nanoseconds. One file per flight.
//! [`summarize`] backs `cairn-onboard log summarize FILE`, [`read_records`] and
//! [`crate::agent::replay`] `cairn-onboard log replay FILE...`.

use crate::agent::replay::Logged;
use crate::agent::{LogRecord, TimedEvent};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum FlightLogError {
    #[error("flight log `{path}`: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("flight log `{path}`: {reason}")]
    Mcap { path: String, reason: String },
}

/// An open MCAP flight log.
pub struct FlightLog {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schema: u16,
    channels: HashMap<&'static str, u16>,
    sequence: u32,
}

impl FlightLog {
    /// Creates `dir/flight-<drone>-<stamp>.mcap` (the shell passes a unique stamp).
    pub fn create(dir: &Path, drone: &str, stamp: &str) -> Result<Self, FlightLogError> {
        let io = |source| FlightLogError::Io {
            path: dir.display().to_string(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        let path = dir.join(format!("flight-{drone}-{stamp}.mcap"));
        let file = File::create(&path).map_err(|source| FlightLogError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let mcap_err = |e: mcap::McapError| FlightLogError::Mcap {
            path: path.display().to_string(),
            reason: e.to_string(),
        };
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("cairn")
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        // An open JSON schema: Foxglove shows the fields of each message as they are.
        let schema = writer
            .add_schema("cairn.LogRecord", "jsonschema", br#"{"type":"object"}"#)
            .map_err(mcap_err)?;
        Ok(Self {
            path,
            writer,
            schema,
            channels: HashMap::new(),
            sequence: 0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn mcap_err(&self, e: mcap::McapError) -> FlightLogError {
        FlightLogError::Mcap {
            path: self.path.display().to_string(),
            reason: e.to_string(),
        }
    }

    /// Writes one event of the agent core.
    pub fn write_event(&mut self, e: &TimedEvent) -> Result<(), FlightLogError> {
        self.write(&e.record())
    }

    /// Writes one record (an event in the flight log's form).
    pub fn write(&mut self, r: &LogRecord) -> Result<(), FlightLogError> {
        let channel = match self.channels.get(r.topic) {
            Some(c) => *c,
            None => {
                let c = self
                    .writer
                    .add_channel(self.schema, r.topic, "json", &BTreeMap::new())
                    .map_err(|e| self.mcap_err(e))?;
                self.channels.insert(r.topic, c);
                c
            }
        };
        self.sequence = self.sequence.wrapping_add(1);
        let t = r.time.as_millis().saturating_mul(1_000_000);
        let data = serde_json::to_vec(&r.data).unwrap_or_default();
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        self.writer
            .write_to_known_channel(&header, &data)
            .map_err(|e| self.mcap_err(e))
    }

    /// Writes the summary and index; the file is then complete.
    pub fn finish(mut self) -> Result<PathBuf, FlightLogError> {
        self.writer.finish().map_err(|e| self.mcap_err(e))?;
        let path = self.path.clone();
        drop(self.writer);
        Ok(path)
    }

    /// Flushes buffered records (so a crash loses at most the unflushed tail).
    pub fn flush(&mut self) -> Result<(), FlightLogError> {
        self.writer.flush().map_err(|e| self.mcap_err(e))
    }
}

/// What a flight log contains.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Summary {
    pub messages: u64,
    pub first_ms: Option<u64>,
    pub last_ms: Option<u64>,
    pub per_topic: BTreeMap<String, u64>,
    pub transitions: Vec<String>,
    pub failsafes: Vec<String>,
    pub refusals: Vec<String>,
    /// Arm commands the flight controller refused: its arm-time STATUSTEXTs ("Arm: ...",
    /// "Arming denied: ...") and arm COMMAND_ACKs that were not ACCEPTED.
    pub arm_refusals: Vec<String>,
    pub rejected: u64,
}

/// Whether a flight-controller STATUSTEXT refuses an arm command (ArduPilot "Arm: ...", PX4
/// "Arming denied..."); "PreArm: ..." reports the checks while disarmed and refuses nothing.
pub fn is_arm_refusal_text(text: &str) -> bool {
    text.starts_with("Arm: ") || text.starts_with("Arming denied")
}

/// Every record of the flight logs `paths`, file after file, each in its written order.
pub fn read_records(paths: &[PathBuf]) -> Result<Vec<Logged>, FlightLogError> {
    let mut out = Vec::new();
    for path in paths {
        let bytes = std::fs::read(path).map_err(|source| FlightLogError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let mcap_err = |e: mcap::McapError| FlightLogError::Mcap {
            path: path.display().to_string(),
            reason: e.to_string(),
        };
        for m in mcap::MessageStream::new(&bytes).map_err(mcap_err)? {
            let m = m.map_err(mcap_err)?;
            out.push(Logged {
                time: cairn_proto::MissionTime::from_millis(m.log_time / 1_000_000),
                topic: m.channel.topic.clone(),
                data: serde_json::from_slice(&m.data).map_err(|e| FlightLogError::Mcap {
                    path: path.display().to_string(),
                    reason: format!("record {} is not JSON: {e}", m.sequence),
                })?,
            });
        }
    }
    Ok(out)
}

/// Reads a flight log and summarises it.
pub fn summarize(path: &Path) -> Result<Summary, FlightLogError> {
    let bytes = std::fs::read(path).map_err(|source| FlightLogError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| FlightLogError::Mcap {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    let mut s = Summary::default();
    for m in stream {
        let m = m.map_err(|e| FlightLogError::Mcap {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        s.messages += 1;
        let ms = m.log_time / 1_000_000;
        s.first_ms = Some(s.first_ms.map_or(ms, |f| f.min(ms)));
        s.last_ms = Some(s.last_ms.map_or(ms, |l| l.max(ms)));
        *s.per_topic.entry(m.channel.topic.clone()).or_default() += 1;
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap_or_default();
        let t = cairn_proto::MissionTime::from_millis(ms);
        match m.channel.topic.as_str() {
            "/mission/transition" => s.transitions.push(format!(
                "{t} {} -> {}: {}",
                v["from"],
                v["to"],
                v["cause"].as_str().unwrap_or("")
            )),
            "/envelope/failsafe" => s.failsafes.push(format!("{t} {v}")),
            "/envelope/decision" if v.get("refused").is_some() => s
                .refusals
                .push(format!("{t} {}", v["reason"].as_str().unwrap_or(""))),
            "/rejected" => s.rejected += 1,
            "/mavlink/statustext" if v["text"].as_str().is_some_and(is_arm_refusal_text) => {
                s.arm_refusals
                    .push(format!("{t} {}", v["text"].as_str().unwrap_or("")));
            }
            "/mavlink/command" if v["command"] == "arm" && v["ok"] == false => s
                .arm_refusals
                .push(format!("{t} arm: {}", v["detail"].as_str().unwrap_or(""))),
            _ => {}
        }
    }
    Ok(s)
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let span = match (self.first_ms, self.last_ms) {
            (Some(a), Some(b)) => format!(
                "{} to {}",
                cairn_proto::MissionTime(a),
                cairn_proto::MissionTime(b)
            ),
            _ => "empty".into(),
        };
        writeln!(f, "{} records, {span}", self.messages)?;
        for (topic, n) in &self.per_topic {
            writeln!(f, "  {topic:<24} {n}")?;
        }
        writeln!(f, "transitions ({}):", self.transitions.len())?;
        for t in &self.transitions {
            writeln!(f, "  {t}")?;
        }
        writeln!(f, "failsafes ({}):", self.failsafes.len())?;
        for t in &self.failsafes {
            writeln!(f, "  {t}")?;
        }
        writeln!(f, "envelope refusals ({}):", self.refusals.len())?;
        for t in &self.refusals {
            writeln!(f, "  {t}")?;
        }
        writeln!(
            f,
            "arm refusals by the flight controller ({}):",
            self.arm_refusals.len()
        )?;
        for t in &self.arm_refusals {
            writeln!(f, "  {t}")?;
        }
        write!(f, "rejected inbound messages: {}", self.rejected)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cairn_proto::MissionTime;
    use serde_json::json;

    #[test]
    fn writes_mcap_and_summarizes_it() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = FlightLog::create(dir.path(), "uav-1", "0001").unwrap();
        let recs = [
            LogRecord {
                time: MissionTime(1000),
                topic: "/mission/transition",
                data: json!({"from": "idle", "to": "preflight", "cause": "start"}),
            },
            LogRecord {
                time: MissionTime(2000),
                topic: "/envelope/decision",
                data: json!({"refused": {"kind": "goto"}, "reason": "path crosses exclusion zone 0"}),
            },
            LogRecord {
                time: MissionTime(2500),
                topic: "/rejected",
                data: json!({"reason": "bad"}),
            },
            LogRecord {
                time: MissionTime(3000),
                topic: "/envelope/failsafe",
                data: json!({"action": "rtl"}),
            },
            LogRecord {
                time: MissionTime(3500),
                topic: "/mission/transition",
                data: json!({"from": "transit", "to": "failsafe", "cause": "failsafe rtl"}),
            },
            LogRecord {
                time: MissionTime(4000),
                topic: "/mavlink/statustext",
                data: json!({"severity": "MAV_SEVERITY_CRITICAL", "text": "Arm: Need Position Estimate"}),
            },
            LogRecord {
                time: MissionTime(4000),
                topic: "/mavlink/statustext",
                data: json!({"severity": "MAV_SEVERITY_CRITICAL", "text": "PreArm: Need Position Estimate"}),
            },
            LogRecord {
                time: MissionTime(4100),
                topic: "/mavlink/command",
                data: json!({"command": "arm", "ok": false, "detail": "MAV_RESULT_FAILED"}),
            },
        ];
        for r in &recs {
            log.write(r).unwrap();
        }
        let path = log.finish().unwrap();
        let s = summarize(&path).unwrap();
        assert_eq!(s.messages, 8);
        assert_eq!((s.first_ms, s.last_ms), (Some(1000), Some(4100)));
        assert_eq!(s.per_topic["/mission/transition"], 2);
        assert_eq!(s.transitions.len(), 2);
        assert!(
            s.transitions[0].contains("\"idle\" -> \"preflight\": start"),
            "{:?}",
            s.transitions
        );
        assert_eq!(s.failsafes.len(), 1);
        assert!(s.refusals[0].contains("exclusion zone 0"));
        assert_eq!(s.rejected, 1);
        assert_eq!(s.arm_refusals.len(), 2, "{:?}", s.arm_refusals);
        assert!(s.arm_refusals[1].contains("MAV_RESULT_FAILED"));
        assert!(s.to_string().contains("8 records"));
        assert!(
            s.to_string()
                .contains("arm refusals by the flight controller (2)")
        );
    }
}
