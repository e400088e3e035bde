//! The GCS audit log: one JSON object per line, appended and flushed per entry, so a crash
//! loses at most the entry being written. Records sign-ins, decisions and operator actions.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};

use super::OversightError;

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
}

#[derive(Debug)]
pub struct AuditLog {
    path: PathBuf,
    file: Mutex<std::fs::File>,
}

impl AuditLog {
    /// Opens (creating) the log for appending.
    pub fn open(path: &Path) -> Result<AuditLog, OversightError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| {
                OversightError::Config(format!("oversight.audit_log: {}: {e}", dir.display()))
            })?;
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| {
                OversightError::Config(format!("oversight.audit_log: {}: {e}", path.display()))
            })?;
        Ok(AuditLog {
            path: path.to_path_buf(),
            file: Mutex::new(file),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one entry; an IO error is returned so the caller can refuse the decision
    /// rather than act unrecorded.
    pub fn append(&self, e: &AuditEntry) -> Result<(), OversightError> {
        let mut line = serde_json::to_vec(e).map_err(|x| OversightError::Audit(x.to_string()))?;
        line.push(b'\n');
        let mut f = self.file.lock().unwrap_or_else(|p| p.into_inner());
        f.write_all(&line)
            .and_then(|_| f.flush())
            .map_err(|x| OversightError::Audit(format!("{}: {x}", self.path.display())))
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
