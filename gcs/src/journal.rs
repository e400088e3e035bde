//! The GCS journal: a write-ahead log of every [`MissionInput`] the mission core applied, so
//! `cairn-gcs serve` killed mid-mission resumes the same mission when started again.
//!
//! JSON lines: a [`JournalHeader`] (the mission, how it was set up, the clock), then one
//! [`StampedInput`] per line. Lines are written as inputs are applied and fsynced before the
//! GCS acts on them ([`Journal::sync`]: before anything is published, and at once for an
//! operator's input), like the agents' outbox. The core is deterministic in its inputs, so
//! replaying the journal into a fresh core gives back the belief, the approvals and the
//! clues already applied. A torn last line (the process died mid-write; that input was
//! never acted on) is cut off when the journal is opened again.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use cairn_proto::{MissionId, MissionTime};
use serde::{Deserialize, Serialize};

use crate::mission::StampedInput;

/// The first line of a journal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JournalHeader {
    /// Always [`JOURNAL_FORMAT`].
    pub format: String,
    pub mission: MissionId,
    /// Everything the core was built from.
    pub setup: crate::serve::ServeSetup,
    /// The mission clock: mission time `start` was at this Unix time (milliseconds), and it
    /// runs `speedup` times faster than the wall clock.
    pub start: MissionTime,
    pub epoch_unix_ms: u64,
    pub speedup: f64,
}

pub const JOURNAL_FORMAT: &str = "cairn-gcs-journal/1";

#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    #[error("journal {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("journal {path}, line {line}: {reason}")]
    Corrupt {
        path: String,
        line: usize,
        reason: String,
    },
}

/// An open journal, appending.
#[derive(Debug)]
pub struct Journal {
    path: PathBuf,
    out: BufWriter<File>,
    /// Lines written since the last fsync.
    unsynced: u64,
    records: u64,
}

/// A journal read back: its header and the inputs in order.
#[derive(Debug, Clone)]
pub struct JournalContents {
    pub header: JournalHeader,
    pub inputs: Vec<StampedInput>,
    /// Bytes of a torn last line that were cut off.
    pub torn_bytes: u64,
}

impl Journal {
    /// Starts a new journal at `path`; refuses to overwrite one.
    pub fn create(path: &Path, header: &JournalHeader) -> Result<Journal, JournalError> {
        let io = io_error(path);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(&io)?;
        }
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(&io)?;
        let mut j = Journal {
            path: path.to_owned(),
            out: BufWriter::new(file),
            unsynced: 0,
            records: 0,
        };
        j.write_line(header)?;
        j.sync()?;
        // The directory entry too, so the new file survives a power cut.
        if let Some(dir) = path.parent()
            && let Ok(d) = File::open(dir)
        {
            let _ = d.sync_all();
        }
        Ok(j)
    }

    /// Reads a journal and opens it for appending after its last whole line.
    pub fn open(path: &Path) -> Result<(Journal, JournalContents), JournalError> {
        let contents = read(path)?;
        let io = io_error(path);
        let mut file = OpenOptions::new().write(true).open(path).map_err(&io)?;
        if contents.torn_bytes > 0 {
            let len = file.metadata().map_err(&io)?.len();
            file.set_len(len - contents.torn_bytes).map_err(&io)?;
            file.sync_all().map_err(&io)?;
        }
        file.seek(SeekFrom::End(0)).map_err(&io)?;
        let records = contents.inputs.len() as u64;
        Ok((
            Journal {
                path: path.to_owned(),
                out: BufWriter::new(file),
                unsynced: 0,
                records,
            },
            contents,
        ))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Inputs in the journal.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Appends one input (buffered; [`Journal::sync`] makes it durable).
    pub fn append(&mut self, input: &StampedInput) -> Result<(), JournalError> {
        self.write_line(input)?;
        self.records += 1;
        Ok(())
    }

    /// Flushes and fsyncs what was appended since the last sync (no-op when nothing was).
    pub fn sync(&mut self) -> Result<(), JournalError> {
        if self.unsynced == 0 {
            return Ok(());
        }
        let io = io_error(&self.path);
        self.out.flush().map_err(&io)?;
        self.out.get_ref().sync_data().map_err(&io)?;
        self.unsynced = 0;
        Ok(())
    }

    fn write_line<T: Serialize>(&mut self, value: &T) -> Result<(), JournalError> {
        let mut line = serde_json::to_vec(value).map_err(|e| JournalError::Corrupt {
            path: self.path.display().to_string(),
            line: self.records as usize + 2,
            reason: e.to_string(),
        })?;
        line.push(b'\n');
        self.out.write_all(&line).map_err(io_error(&self.path))?;
        self.unsynced += 1;
        Ok(())
    }
}

fn io_error(path: &Path) -> impl Fn(std::io::Error) -> JournalError + '_ {
    move |source| JournalError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Reads a journal without opening it for writing. Every line must parse, except a last
/// line without its newline (torn by a crash), which is reported in `torn_bytes`.
pub fn read(path: &Path) -> Result<JournalContents, JournalError> {
    let file = File::open(path).map_err(io_error(path))?;
    let mut reader = BufReader::new(file);
    let corrupt = |line: usize, reason: String| JournalError::Corrupt {
        path: path.display().to_string(),
        line,
        reason,
    };
    let mut header: Option<JournalHeader> = None;
    let mut inputs = Vec::new();
    let mut torn_bytes = 0;
    let mut buf = Vec::new();
    let mut n = 0;
    loop {
        buf.clear();
        let got = reader.read_until(b'\n', &mut buf).map_err(io_error(path))?;
        if got == 0 {
            break;
        }
        n += 1;
        if buf.last() != Some(&b'\n') {
            // Never fsynced as a whole line: the core did not act on it.
            torn_bytes = got as u64;
            break;
        }
        let text = &buf[..buf.len() - 1];
        if header.is_none() {
            let h: JournalHeader = serde_json::from_slice(text)
                .map_err(|e| corrupt(n, format!("not a journal header: {e}")))?;
            if h.format != JOURNAL_FORMAT {
                return Err(corrupt(
                    n,
                    format!("format `{}`, expected `{JOURNAL_FORMAT}`", h.format),
                ));
            }
            header = Some(h);
        } else {
            inputs.push(serde_json::from_slice(text).map_err(|e| corrupt(n, e.to_string()))?);
        }
    }
    let header = header.ok_or_else(|| corrupt(1, "empty: no header".into()))?;
    Ok(JournalContents {
        header,
        inputs,
        torn_bytes,
    })
}
