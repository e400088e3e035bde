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
    /// Seconds a sign-in stays valid (absolute, from the sign-in; default 8 h). Each
    /// sign-in gets a new token and ends the session it was made from; signing out ends the
    /// token on the server.
    pub session_ttl_s: u64,
    /// Sign-in attempts per operator name, and per remote address, before the backoff
    /// starts (default 5). An attempt counts as failed until the password checks out.
    pub sign_in_free_failures: u32,
    /// Wait after the last free attempt, seconds (default 1); it doubles with each further
    /// failure. Meanwhile sign-ins for that name or from that address get 429 with
    /// `Retry-After`, without the password being checked. A success clears both counters;
    /// they are forgotten an hour after the last failure.
    pub sign_in_backoff_s: f64,
    /// The longest wait, seconds (default 300).
    pub sign_in_backoff_max_s: f64,
    /// Origins besides the console's own (`scheme://host[:port]`, e.g. a reverse proxy's
    /// public URL) whose pages may make state-changing requests with the session cookie.
    /// Default none: a POST/DELETE whose `Origin` (or `Referer`) is another site is refused
    /// (403), and a cookie-authenticated one without either is refused too.
    pub allowed_origins: Vec<String>,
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
            sign_in_free_failures: 5,
            sign_in_backoff_s: 1.0,
            sign_in_backoff_max_s: 300.0,
            allowed_origins: Vec::new(),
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
        if !(1..=1000).contains(&self.sign_in_free_failures) {
            return bad(format!(
                "oversight.sign_in_free_failures: {} must be in 1..=1000",
                self.sign_in_free_failures
            ));
        }
        if !(self.sign_in_backoff_s.is_finite()
            && self.sign_in_backoff_s > 0.0
            && self.sign_in_backoff_s <= 3600.0)
        {
            return bad(format!(
                "oversight.sign_in_backoff_s: {} must be in (0, 3600]",
                self.sign_in_backoff_s
            ));
        }
        if !(self.sign_in_backoff_max_s.is_finite()
            && self.sign_in_backoff_max_s >= self.sign_in_backoff_s
            && self.sign_in_backoff_max_s <= 86_400.0)
        {
            return bad(format!(
                "oversight.sign_in_backoff_max_s: {} must be in [sign_in_backoff_s, 86400]",
                self.sign_in_backoff_max_s
            ));
        }
        for (i, o) in self.allowed_origins.iter().enumerate() {
            if super::guard::parse_origin(o).is_none() {
                return bad(format!(
                    "oversight.allowed_origins[{i}]: `{o}` is not scheme://host[:port] (http or https, no path)"
                ));
            }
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
        let free = OversightConfig {
            sign_in_free_failures: 0,
            ..OversightConfig::default()
        };
        assert!(err(free).contains("sign_in_free_failures"));
        let backoff = OversightConfig {
            sign_in_backoff_s: f64::NAN,
            ..OversightConfig::default()
        };
        assert!(err(backoff).contains("sign_in_backoff_s"));
        let max = OversightConfig {
            sign_in_backoff_max_s: 0.5,
            ..OversightConfig::default()
        };
        assert!(err(max).contains("sign_in_backoff_max_s"));
        let origin = OversightConfig {
            allowed_origins: vec!["https://sar.example/console".into()],
            ..OversightConfig::default()
        };
        assert!(err(origin).contains("allowed_origins[0]"));
        OversightConfig {
            allowed_origins: vec!["https://sar.example:8443".into()],
            ..OversightConfig::default()
        }
        .validate()
        .unwrap();
    }
}
