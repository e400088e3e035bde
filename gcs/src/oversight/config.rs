//! `[oversight]`: where the console listens, who may sign in, where decisions are audited.

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::OversightError;

/// Oversight HTTP API and console settings (TOML section `[oversight]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OversightConfig {
    /// Address to listen on. Loopback by default: a field laptop's console is not a public
    /// server; another address needs `allow_remote = true`.
    pub bind: String,
    /// Allow a non-loopback `bind` (put TLS in front or set `[oversight.tls]`).
    pub allow_remote: bool,
    /// Folder with the built console (`npx vite build` in `gcs/ui`). When it is missing the
    /// API still works and `/` explains how to build the console.
    pub static_dir: PathBuf,
    /// GeoJSON map the console draws (trails, water, structures, land cover). Optional:
    /// without it the map shows the geofence, rings, tasks, drones and clues only.
    pub map: Option<PathBuf>,
    /// JSON-lines audit log: every sign-in, decision and operator action with who and when.
    pub audit_log: PathBuf,
    /// Seconds a sign-in stays valid.
    pub session_ttl_s: u64,
    /// Operators allowed to sign in. Without any, the console is read-only.
    pub operators: Vec<OperatorConfig>,
    /// Serve HTTPS with these PEM files instead of plain HTTP.
    pub tls: Option<TlsConfig>,
}

/// One operator account.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorConfig {
    /// Sign-in name, recorded with every decision.
    pub name: String,
    /// Argon2 password hash in PHC form (`$argon2id$v=19$...`), from
    /// `cairn-gcs hash-password`. Never the password itself.
    pub password_hash: String,
}

/// PEM certificate chain and private key for HTTPS.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    pub cert: PathBuf,
    pub key: PathBuf,
}

impl Default for OversightConfig {
    fn default() -> Self {
        OversightConfig {
            bind: "127.0.0.1:8080".into(),
            allow_remote: false,
            static_dir: PathBuf::from("gcs/ui/dist"),
            map: None,
            audit_log: PathBuf::from("cairn-audit.jsonl"),
            session_ttl_s: 8 * 3600,
            operators: Vec::new(),
            tls: None,
        }
    }
}

impl OversightConfig {
    /// The parsed listen address.
    pub fn addr(&self) -> Result<SocketAddr, OversightError> {
        self.bind.parse().map_err(|e| {
            OversightError::Config(format!(
                "oversight.bind: `{}` is not an address:port ({e})",
                self.bind
            ))
        })
    }

    /// Checks every field; the error names it.
    pub fn validate(&self) -> Result<(), OversightError> {
        let bad = |m: String| Err(OversightError::Config(m));
        let addr = self.addr()?;
        if !addr.ip().is_loopback() && !self.allow_remote {
            return bad(format!(
                "oversight.bind: {addr} is not loopback; set oversight.allow_remote = true to listen there"
            ));
        }
        if self.audit_log.as_os_str().is_empty() {
            return bad("oversight.audit_log: must not be empty".into());
        }
        if self.session_ttl_s == 0 || self.session_ttl_s > 7 * 24 * 3600 {
            return bad(format!(
                "oversight.session_ttl_s: {} must be in 1..=604800",
                self.session_ttl_s
            ));
        }
        let mut names = std::collections::BTreeSet::new();
        for (i, o) in self.operators.iter().enumerate() {
            let n = o.name.trim();
            if n.is_empty() || n.len() > 64 || n != o.name {
                return bad(format!(
                    "oversight.operators[{i}].name: `{}` must be 1-64 characters without surrounding spaces",
                    o.name
                ));
            }
            if !names.insert(n) {
                return bad(format!(
                    "oversight.operators[{i}].name: `{n}` is listed twice"
                ));
            }
            if let Err(e) = argon2::PasswordHash::new(&o.password_hash) {
                return bad(format!(
                    "oversight.operators[{i}].password_hash: not a PHC hash ({e}); make one with `cairn-gcs hash-password`"
                ));
            }
            if !o.password_hash.starts_with("$argon2") {
                return bad(format!(
                    "oversight.operators[{i}].password_hash: must be an argon2 hash"
                ));
            }
        }
        if let Some(t) = &self.tls {
            for (field, p) in [("cert", &t.cert), ("key", &t.key)] {
                if p.as_os_str().is_empty() {
                    return bad(format!("oversight.tls.{field}: must not be empty"));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_loopback() {
        let c = OversightConfig::default();
        c.validate().unwrap();
        assert!(c.addr().unwrap().ip().is_loopback());
    }

    #[test]
    fn errors_name_the_field() {
        let err = |c: OversightConfig| c.validate().unwrap_err().to_string();
        let remote = OversightConfig {
            bind: "0.0.0.0:8080".into(),
            ..OversightConfig::default()
        };
        assert!(err(remote.clone()).contains("oversight.bind"));
        OversightConfig {
            allow_remote: true,
            ..remote
        }
        .validate()
        .unwrap();
        let junk = OversightConfig {
            bind: "localhost".into(),
            ..OversightConfig::default()
        };
        assert!(err(junk).contains("oversight.bind"));
        let op = |name: &str, hash: &str| OperatorConfig {
            name: name.into(),
            password_hash: hash.into(),
        };
        let plain = OversightConfig {
            operators: vec![op("ana", "hunter2")],
            ..OversightConfig::default()
        };
        assert!(err(plain).contains("operators[0].password_hash"));
        let h = super::super::auth::hash_password("pw").unwrap();
        let twice = OversightConfig {
            operators: vec![op("ana", &h), op("ana", &h)],
            ..OversightConfig::default()
        };
        assert!(err(twice).contains("operators[1].name"));
        let ttl = OversightConfig {
            session_ttl_s: 0,
            ..OversightConfig::default()
        };
        assert!(err(ttl).contains("session_ttl_s"));
    }
}
