//! Operators sign in with a name and password (argon2, RFC 9106) and get a session token,
//! sent back as a bearer token or an HttpOnly cookie. Only signed-in operators may decide.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use argon2::Argon2;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use axum::http::HeaderMap;
use base64::Engine;
use base64::engine::general_purpose::URL_SAFE_NO_PAD;
use rand::RngCore;

use super::OversightError;
use super::config::OperatorConfig;

/// Name of the session cookie.
pub const COOKIE: &str = "cairn_session";

/// An argon2id hash in PHC form of `password` with a fresh random salt.
pub fn hash_password(password: &str) -> Result<String, OversightError> {
    let mut salt = [0u8; 16];
    rand::rng().fill_bytes(&mut salt);
    let salt =
        SaltString::encode_b64(&salt).map_err(|e| OversightError::Auth(format!("salt: {e}")))?;
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| OversightError::Auth(format!("hashing: {e}")))
}

/// A signed-in operator.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Session {
    pub operator: String,
    pub expires: Instant,
}

/// The operator accounts and the live sessions.
#[derive(Debug)]
pub struct Auth {
    operators: Vec<OperatorConfig>,
    ttl: Duration,
    sessions: Mutex<HashMap<String, Session>>,
}

impl Auth {
    pub fn new(operators: Vec<OperatorConfig>, ttl: Duration) -> Auth {
        Auth {
            operators,
            ttl,
            sessions: Mutex::new(HashMap::new()),
        }
    }

    pub fn ttl(&self) -> Duration {
        self.ttl
    }

    fn sessions(&self) -> std::sync::MutexGuard<'_, HashMap<String, Session>> {
        self.sessions.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Checks the password; on success a new session token. An unknown name costs the same
    /// argon2 work as a wrong password, so names cannot be probed by timing.
    pub fn sign_in(&self, name: &str, password: &str, now: Instant) -> Option<String> {
        let op = self.operators.iter().find(|o| o.name == name);
        let hash = op.map_or(DUMMY_HASH, |o| o.password_hash.as_str());
        let ok = PasswordHash::new(hash)
            .map(|h| {
                Argon2::default()
                    .verify_password(password.as_bytes(), &h)
                    .is_ok()
            })
            .unwrap_or(false);
        let op = op.filter(|_| ok)?;
        let mut raw = [0u8; 32];
        rand::rng().fill_bytes(&mut raw);
        let token = URL_SAFE_NO_PAD.encode(raw);
        let mut s = self.sessions();
        s.retain(|_, v| v.expires > now);
        s.insert(
            token.clone(),
            Session {
                operator: op.name.clone(),
                expires: now + self.ttl,
            },
        );
        Some(token)
    }

    /// The operator behind a token, if the session is live.
    pub fn session(&self, token: &str, now: Instant) -> Option<Session> {
        let mut s = self.sessions();
        match s.get(token) {
            Some(v) if v.expires > now => Some(v.clone()),
            Some(_) => {
                s.remove(token);
                None
            }
            None => None,
        }
    }

    pub fn sign_out(&self, token: &str) -> Option<Session> {
        self.sessions().remove(token)
    }
}

/// The session token of a request: `Authorization: Bearer <token>` or the session cookie.
pub fn token(headers: &HeaderMap) -> Option<String> {
    if let Some(v) = headers
        .get(axum::http::header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        && let Some(t) = v.strip_prefix("Bearer ")
    {
        return Some(t.trim().to_string());
    }
    headers
        .get_all(axum::http::header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == COOKIE)
        .map(|(_, v)| v.to_string())
}

/// A valid argon2id hash of a random string, verified against for unknown names.
const DUMMY_HASH: &str = "$argon2id$v=19$m=19456,t=2,p=1$c29tZXNhbHRzb21lc2FsdA$wX6BEvbK0QyQ0mgxkPvLkBvYIjcHb8LBhAiHUKCaBOc";

#[cfg(test)]
mod tests {
    use super::*;

    fn auth() -> Auth {
        let h = hash_password("correct horse").unwrap();
        Auth::new(
            vec![OperatorConfig {
                name: "ana".into(),
                password_hash: h,
            }],
            Duration::from_secs(60),
        )
    }

    #[test]
    fn sign_in_checks_the_password_and_sessions_expire() {
        let a = auth();
        let t0 = Instant::now();
        assert!(a.sign_in("ana", "wrong", t0).is_none());
        assert!(a.sign_in("bob", "correct horse", t0).is_none());
        let tok = a.sign_in("ana", "correct horse", t0).unwrap();
        assert_eq!(a.session(&tok, t0).unwrap().operator, "ana");
        assert!(a.session("forged", t0).is_none());
        assert!(a.session(&tok, t0 + Duration::from_secs(61)).is_none());
        let tok = a.sign_in("ana", "correct horse", t0).unwrap();
        assert!(a.sign_out(&tok).is_some());
        assert!(a.session(&tok, t0).is_none());
    }

    #[test]
    fn dummy_hash_parses() {
        PasswordHash::new(DUMMY_HASH).unwrap();
    }

    #[test]
    fn token_from_bearer_or_cookie() {
        let mut h = HeaderMap::new();
        h.insert("cookie", "a=b; cairn_session=xyz".parse().unwrap());
        assert_eq!(token(&h).as_deref(), Some("xyz"));
        h.insert("authorization", "Bearer abc".parse().unwrap());
        assert_eq!(token(&h).as_deref(), Some("abc"));
        assert_eq!(token(&HeaderMap::new()), None);
    }
}
