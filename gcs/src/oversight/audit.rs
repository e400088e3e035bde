//! The GCS audit log: one JSON object per line, appended and flushed per entry, so a crash
//! loses at most the entry being written. Records sign-ins, decisions and operator actions.
//!
//! The log is a hash chain: each line carries `prev`, the `hash` of the line before it
//! ([`GENESIS`] for the first), and its own `hash`, the SHA-256 (hex) of the line's
//! canonical JSON without `hash` (keys sorted, no spaces; `prev` included). Editing a line
//! breaks its hash; removing or reordering lines breaks the next line's `prev`.
//! [`verify`] (`cairn-gcs audit verify FILE`) names the line. Cutting lines off the end
//! leaves a shorter valid chain: compare the head hash it prints with one kept elsewhere.
//! The file is opened append-only and a restart continues the chain from its last line.

use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use serde_json::Value;
use sha2::{Digest, Sha256};

use super::OversightError;

/// The `prev` of the first line.
pub const GENESIS: &str = "0000000000000000000000000000000000000000000000000000000000000000";

/// One audit entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuditEntry {
    /// Wall-clock time, milliseconds since the Unix epoch (UTC).
    pub wall_ms: u128,
    /// Mission time, seconds.
    pub mission_s: f64,
    /// Operator name (or the name tried, for a failed sign-in).
    pub operator: String,
    /// `sign_in`, `sign_in_failed`, `sign_out`, `decision`, `action`, `refused`.
    pub event: String,
    /// What was decided or done, as the API received it.
    pub detail: serde_json::Value,
    /// The outcome in words.
    pub outcome: String,
    /// The previous line's `hash` (set when written).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prev: Option<String>,
    /// SHA-256 of this line without `hash` (set when written).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hash: Option<String>,
}

#[derive(Debug)]
struct Writer {
    file: std::fs::File,
    /// The last line's hash.
    head: String,
}

#[derive(Debug)]
pub struct AuditLog {
    path: PathBuf,
    file: Mutex<Writer>,
}

/// `v` as canonical JSON: object keys sorted, no whitespace.
pub fn canonical(v: &Value) -> String {
    fn put(v: &Value, out: &mut String) {
        match v {
            Value::Object(m) => {
                let mut keys: Vec<&String> = m.keys().collect();
                keys.sort();
                out.push('{');
                for (i, k) in keys.into_iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    out.push_str(&Value::String(k.clone()).to_string());
                    out.push(':');
                    put(&m[k], out);
                }
                out.push('}');
            }
            Value::Array(a) => {
                out.push('[');
                for (i, x) in a.iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    put(x, out);
                }
                out.push(']');
            }
            scalar => out.push_str(&scalar.to_string()),
        }
    }
    let mut out = String::new();
    put(v, &mut out);
    out
}

/// The chain hash of a line: SHA-256 (lower-case hex) of its canonical JSON without `hash`.
pub fn line_hash(line: &Value) -> String {
    let mut v = line.clone();
    if let Value::Object(m) = &mut v {
        m.remove("hash");
    }
    Sha256::digest(canonical(&v).as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The result of checking a log's chain.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Verification {
    /// Lines read.
    pub entries: usize,
    /// The last line's hash ([`GENESIS`] for an empty log).
    pub head: String,
    /// What is wrong, one per line found wrong (`line N: ...`); empty when the chain holds.
    pub problems: Vec<String>,
}

impl Verification {
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

/// Checks the chain of a log's text: every line's hash, and that it follows the line before.
pub fn verify(text: &str) -> Verification {
    let mut lines: Vec<&str> = text.split('\n').collect();
    if lines.last() == Some(&"") {
        lines.pop();
    }
    let mut problems = Vec::new();
    let mut expected = Some(GENESIS.to_string());
    for (i, raw) in lines.iter().enumerate() {
        let n = i + 1;
        let v: Value = match serde_json::from_str(raw) {
            Ok(v @ Value::Object(_)) => v,
            _ => {
                problems.push(format!("line {n}: not a JSON object (edited or cut short)"));
                expected = None;
                continue;
            }
        };
        let Some(hash) = v.get("hash").and_then(Value::as_str).map(str::to_string) else {
            problems.push(format!(
                "line {n}: has no hash (edited, or not from a chained log)"
            ));
            expected = None;
            continue;
        };
        if line_hash(&v) != hash {
            problems.push(format!(
                "line {n}: edited: its content does not match its hash"
            ));
        } else if let Some(exp) = &expected {
            let prev = v.get("prev").and_then(Value::as_str).unwrap_or("");
            if prev != exp {
                problems.push(if n == 1 {
                    "line 1: does not start the chain (lines before it were removed)".to_string()
                } else {
                    format!(
                        "line {n}: does not follow line {} (a line between them was removed, \
                         or line {} was rewritten)",
                        n - 1,
                        n - 1
                    )
                });
            }
        }
        expected = Some(hash);
    }
    let head = lines
        .last()
        .and_then(|l| serde_json::from_str::<Value>(l).ok())
        .and_then(|v| v.get("hash").and_then(Value::as_str).map(str::to_string))
        .unwrap_or_else(|| GENESIS.to_string());
    Verification {
        entries: lines.len(),
        head,
        problems,
    }
}

/// [`verify`] on a file.
pub fn verify_file(path: &Path) -> Result<Verification, OversightError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| OversightError::Audit(format!("{}: {e}", path.display())))?;
    Ok(verify(&text))
}

impl AuditLog {
    /// Opens (creating) the log for appending; the chain goes on from its last line.
    pub fn open(path: &Path) -> Result<AuditLog, OversightError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| {
                OversightError::Config(format!("oversight.audit_log: {}: {e}", dir.display()))
            })?;
        }
        let cfg_err = |e: std::io::Error| {
            OversightError::Config(format!("oversight.audit_log: {}: {e}", path.display()))
        };
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .open(path)
            .map_err(cfg_err)?;
        let mut text = String::new();
        file.seek(std::io::SeekFrom::Start(0))
            .and_then(|_| file.read_to_string(&mut text))
            .map_err(cfg_err)?;
        // A line cut short by a crash stays as it is (verify reports it); the next entry
        // starts on a line of its own and follows the last whole line.
        if !text.is_empty() && !text.ends_with('\n') {
            file.write_all(b"\n").map_err(cfg_err)?;
        }
        let check = verify(&text);
        if !check.ok() {
            tracing::warn!(
                path = %path.display(),
                problems = ?check.problems,
                "oversight: the audit log's chain is broken; appending after it"
            );
        }
        let head = text
            .lines()
            .rev()
            .filter_map(|l| serde_json::from_str::<Value>(l).ok())
            .find_map(|v| v.get("hash").and_then(Value::as_str).map(str::to_string))
            .unwrap_or_else(|| GENESIS.to_string());
        Ok(AuditLog {
            path: path.to_path_buf(),
            file: Mutex::new(Writer { file, head }),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one entry; an IO error is returned so the caller can refuse the decision
    /// rather than act unrecorded.
    pub fn append(&self, e: &AuditEntry) -> Result<(), OversightError> {
        let mut v = serde_json::to_value(e).map_err(|x| OversightError::Audit(x.to_string()))?;
        let mut w = self.file.lock().unwrap_or_else(|p| p.into_inner());
        let Value::Object(m) = &mut v else {
            return Err(OversightError::Audit("an entry is not an object".into()));
        };
        m.remove("hash");
        m.insert("prev".into(), Value::String(w.head.clone()));
        let hash = line_hash(&v);
        if let Value::Object(m) = &mut v {
            m.insert("hash".into(), Value::String(hash.clone()));
        }
        let mut line = canonical(&v).into_bytes();
        line.push(b'\n');
        w.file
            .write_all(&line)
            .and_then(|_| w.file.flush())
            .map_err(|x| OversightError::Audit(format!("{}: {x}", self.path.display())))?;
        w.head = hash;
        Ok(())
    }

    /// The last `n` entries (newest last).
    pub fn tail(&self, n: usize) -> Result<Vec<AuditEntry>, OversightError> {
        let text = std::fs::read_to_string(&self.path)
            .map_err(|x| OversightError::Audit(format!("{}: {x}", self.path.display())))?;
        let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
        let start = lines.len().saturating_sub(n);
        Ok(lines[start..]
            .iter()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect())
    }
}

/// Milliseconds since the Unix epoch.
pub fn wall_ms() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(i: u32) -> AuditEntry {
        AuditEntry {
            wall_ms: 1_700_000_000_000 + u128::from(i),
            mission_s: f64::from(i) * 1.5,
            operator: "ana".into(),
            event: "action".into(),
            detail: serde_json::json!({ "note": format!("n\u{e9} {i} \"q\""), "z": [1, 2.5] }),
            outcome: "applied".into(),
            prev: None,
            hash: None,
        }
    }

    #[test]
    fn the_chain_holds_across_a_reopen_and_breaks_where_edited_or_removed() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.jsonl");
        let log = AuditLog::open(&p).unwrap();
        for i in 0..3 {
            log.append(&entry(i)).unwrap();
        }
        drop(log);
        let log = AuditLog::open(&p).unwrap();
        log.append(&entry(3)).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let v = verify(&text);
        assert!(v.ok(), "{:?}", v.problems);
        assert_eq!(v.entries, 4);
        let tail = log.tail(10).unwrap();
        assert_eq!(tail.len(), 4);
        assert_eq!(tail[0].prev.as_deref(), Some(GENESIS));
        assert_eq!(tail[3].hash.as_deref(), Some(v.head.as_str()));
        assert_eq!(tail[1].detail, entry(1).detail);
        let lines: Vec<&str> = text.lines().collect();
        // Edited: line 2's outcome.
        let edited = text.replacen("\"applied\"", "\"refused\"", 2).replacen(
            "\"refused\"",
            "\"applied\"",
            1,
        );
        assert_eq!(
            verify(&edited).problems,
            vec!["line 2: edited: its content does not match its hash"]
        );
        // Removed: line 3.
        let removed = format!("{}\n{}\n{}\n", lines[0], lines[1], lines[3]);
        let r = verify(&removed);
        assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
        assert!(r.problems[0].starts_with("line 3: does not follow line 2"));
        // Removed: the first line.
        let first = format!("{}\n{}\n", lines[1], lines[2]);
        assert!(verify(&first).problems[0].starts_with("line 1: does not start"));
        // Swapped.
        let swapped = format!("{}\n{}\n{}\n{}\n", lines[0], lines[2], lines[1], lines[3]);
        assert!(!verify(&swapped).ok());
        // Cut short by a crash: reported; the next entry starts a line of its own.
        std::fs::write(&p, format!("{}\n{}", lines[0], &lines[1][..20])).unwrap();
        drop(log);
        let log = AuditLog::open(&p).unwrap();
        log.append(&entry(9)).unwrap();
        let v = verify_file(&p).unwrap();
        assert_eq!(v.entries, 3);
        assert_eq!(v.problems.len(), 1, "{:?}", v.problems);
        assert!(v.problems[0].starts_with("line 2: not a JSON object"));
    }
}
