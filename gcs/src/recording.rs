//! The GCS's recording: every input the mission core applied, every message it queued for
//! the drones, every timeline event (decisions with their rationale) and every belief, in
//! an MCAP file Foxglove opens (JSON messages, log time = mission time). Like the agents'
//! flight logs it is flushed at every journal sync, so a killed GCS leaves a file that reads
//! up to its last flush. [`crate::replay`] feeds the recorded inputs into a fresh core and
//! checks that the rest comes out the same.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use cairn_proto::{Envelope, MissionTime};
use serde::{Deserialize, Serialize};

use crate::journal::JournalHeader;
use crate::mission::{StampedInput, TimelineEvent};

/// Channel topics.
pub const SETUP: &str = "/setup";
pub const INPUT: &str = "/input";
pub const OUTPUT: &str = "/output";
pub const TIMELINE: &str = "/timeline";
pub const BELIEF: &str = "/belief";

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("recording {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("recording {path}: {reason}")]
    Mcap { path: String, reason: String },
}

/// A message the core queued for the drones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Output {
    pub topic: String,
    pub envelope: Envelope,
}

/// The belief after a change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BeliefRecord {
    pub at: MissionTime,
    pub revision: u64,
    /// P(s) in [`cairn_proto::Strategy::ALL`] order.
    pub probabilities: Vec<f64>,
}

/// What the core did for one input: the messages it queued, its new timeline events and
/// the belief if it changed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Effects {
    pub outputs: Vec<Output>,
    pub events: Vec<TimelineEvent>,
    pub belief: Option<BeliefRecord>,
}

/// One recorded item, in file order.
#[derive(Debug, Clone, PartialEq)]
pub enum Entry {
    Input(StampedInput),
    Output(Box<Output>),
    Event(TimelineEvent),
    Belief(BeliefRecord),
}

/// An open recording.
pub struct Recording {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<&'static str, u16>,
    sequence: u32,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl Recording {
    /// Creates the file and writes the setup (the journal's header) as its first message.
    pub fn create(path: &Path, header: &JournalHeader) -> Result<Recording, RecordingError> {
        let io = |source| RecordingError::Io {
            path: path.display().to_string(),
            source,
        };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = File::create(path).map_err(io)?;
        let mcap_err = |e: mcap::McapError| RecordingError::Mcap {
            path: path.display().to_string(),
            reason: e.to_string(),
        };
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("cairn")
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        // An open JSON schema: Foxglove shows each message's fields as they are.
        let schema = writer
            .add_schema("cairn.gcs", "jsonschema", br#"{"type":"object"}"#)
            .map_err(mcap_err)?;
        let mut channels = BTreeMap::new();
        for topic in [SETUP, INPUT, OUTPUT, TIMELINE, BELIEF] {
            let id = writer
                .add_channel(schema, topic, "json", &BTreeMap::new())
                .map_err(mcap_err)?;
            channels.insert(topic, id);
        }
        let mut r = Recording {
            path: path.to_owned(),
            writer,
            channels,
            sequence: 0,
        };
        r.write(SETUP, header.start, header)?;
        r.flush()?;
        Ok(r)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn input(&mut self, input: &StampedInput) -> Result<(), RecordingError> {
        self.write(INPUT, input.at, input)
    }

    pub fn effects(&mut self, at: MissionTime, fx: &Effects) -> Result<(), RecordingError> {
        for o in &fx.outputs {
            self.write(OUTPUT, at, o)?;
        }
        for e in &fx.events {
            self.write(TIMELINE, e.at, e)?;
        }
        if let Some(b) = &fx.belief {
            self.write(BELIEF, b.at, b)?;
        }
        Ok(())
    }

    fn write<T: Serialize>(
        &mut self,
        topic: &'static str,
        at: MissionTime,
        value: &T,
    ) -> Result<(), RecordingError> {
        let channel = self.channels.get(topic).copied().unwrap_or_default();
        let data = serde_json::to_vec(value).map_err(|e| self.mcap_error(e.to_string()))?;
        self.sequence = self.sequence.wrapping_add(1);
        let t = at.as_millis().saturating_mul(1_000_000);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        self.writer
            .write_to_known_channel(&header, &data)
            .map_err(|e| self.mcap_error(e.to_string()))
    }

    fn mcap_error(&self, reason: String) -> RecordingError {
        RecordingError::Mcap {
            path: self.path.display().to_string(),
            reason,
        }
    }

    /// Writes what is buffered (the current chunk) to the file.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        self.writer
            .flush()
            .map_err(|e| self.mcap_error(e.to_string()))
    }

    /// Writes the summary and index; the file is then complete.
    pub fn finish(mut self) -> Result<PathBuf, RecordingError> {
        self.writer
            .finish()
            .map_err(|e| self.mcap_error(e.to_string()))?;
        Ok(self.path)
    }
}

/// A recording read back.
#[derive(Debug, Clone)]
pub struct RecordedMission {
    pub header: JournalHeader,
    pub entries: Vec<Entry>,
    /// Why reading stopped early (a GCS killed before it finished the file), if it did.
    pub truncated: Option<String>,
}

/// Reads a recording. A file cut short (no summary, a partial chunk) reads up to the last
/// whole chunk; `truncated` says so.
pub fn read(path: &Path) -> Result<RecordedMission, RecordingError> {
    let bytes = std::fs::read(path).map_err(|source| RecordingError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let bad = |reason: String| RecordingError::Mcap {
        path: path.display().to_string(),
        reason,
    };
    let stream = mcap::MessageStream::new_with_options(
        &bytes,
        enumset::enum_set!(mcap::read::Options::IgnoreEndMagic),
    )
    .map_err(|e| bad(e.to_string()))?;
    let mut header = None;
    let mut entries = Vec::new();
    let mut truncated = None;
    for (i, m) in stream.enumerate() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                truncated = Some(format!("after {i} messages: {e}"));
                break;
            }
        };
        let what = |e: serde_json::Error| bad(format!("message {i} on {}: {e}", m.channel.topic));
        match m.channel.topic.as_str() {
            SETUP => header = Some(serde_json::from_slice(&m.data).map_err(what)?),
            INPUT => entries.push(Entry::Input(serde_json::from_slice(&m.data).map_err(what)?)),
            OUTPUT => entries.push(Entry::Output(Box::new(
                serde_json::from_slice(&m.data).map_err(what)?,
            ))),
            TIMELINE => entries.push(Entry::Event(serde_json::from_slice(&m.data).map_err(what)?)),
            BELIEF => entries.push(Entry::Belief(
                serde_json::from_slice(&m.data).map_err(what)?,
            )),
            other => return Err(bad(format!("message {i}: unknown channel `{other}`"))),
        }
    }
    let header = header.ok_or_else(|| bad("no /setup message: not a GCS recording".into()))?;
    Ok(RecordedMission {
        header,
        entries,
        truncated,
    })
}
