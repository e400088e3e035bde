//! Operators sign in with a name and password (argon2, RFC 9106) and get a session token,
//! sent back as a bearer token or an HttpOnly, SameSite=Strict cookie. Only signed-in
//! operators may decide. Sessions expire (`session_ttl_s`), a sign-in rotates the token and
//! a sign-out ends it on the server; sign-in attempts are throttled by `limit`.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use argon2::Argon2;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use axum::http::HeaderMap;
use base64::Engine;
use base64::engine::general_purpose::URL_SAFE_NO_PAD;
use rand::RngCore;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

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

/// At most this many live sessions; the oldest go first.
const MAX_SESSIONS: usize = 256;

/// The operator accounts and the live sessions. The server keeps only the SHA-256 of each
/// token, and every lookup compares against all of them in constant time.
#[derive(Debug)]
pub struct Auth {
    operators: Vec<OperatorConfig>,
    ttl: Duration,
    sessions: Mutex<Vec<([u8; 32], Session)>>,
}

fn digest(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

impl Auth {
    pub fn new(operators: Vec<OperatorConfig>, ttl: Duration) -> Auth {
        Auth {
            operators,
            ttl,
            sessions: Mutex::new(Vec::new()),
        }
    }

    pub fn ttl(&self) -> Duration {
        self.ttl
    }

    fn sessions(&self) -> std::sync::MutexGuard<'_, Vec<([u8; 32], Session)>> {
        self.sessions.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The operator named `name`, compared in constant time against every account.
    fn operator(&self, name: &str) -> Option<&OperatorConfig> {
        let mut found = None;
        for o in &self.operators {
            if bool::from(o.name.as_bytes().ct_eq(name.as_bytes())) {
                found = Some(o);
            }
        }
        found
    }

    /// Checks the password; on success a new session token. An unknown name costs the same
    /// argon2 work as a wrong password, so names cannot be probed by timing. The session
    /// the request came with (`previous`), if any, ends: a sign-in always rotates the token.
    pub fn sign_in(
        &self,
        name: &str,
        password: &str,
        previous: Option<&str>,
        now: Instant,
    ) -> Option<String> {
        let op = self.operator(name);
        let hash = op.map_or(DUMMY_HASH, |o| o.password_hash.as_str());
        // argon2's verifier compares the hash outputs in constant time.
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
        if let Some(p) = previous {
            self.sign_out(p);
        }
        let mut s = self.sessions();
        s.retain(|(_, v)| v.expires > now);
        if s.len() >= MAX_SESSIONS {
            s.sort_by_key(|(_, v)| v.expires);
            let excess = s.len() + 1 - MAX_SESSIONS;
            s.drain(..excess);
        }
        s.push((
            digest(&token),
            Session {
                operator: op.name.clone(),
                expires: now + self.ttl,
            },
        ));
        Some(token)
    }

    /// Index of the session with this token: compares with every live session, in constant
    /// time, whatever matches.
    fn find(sessions: &[([u8; 32], Session)], token: &str) -> Option<usize> {
        let d = digest(token);
        let mut found = None;
        for (i, (k, _)) in sessions.iter().enumerate() {
            if bool::from(k.ct_eq(&d)) {
                found = Some(i);
            }
        }
        found
    }

    /// The operator behind a token, if the session is live.
    pub fn session(&self, token: &str, now: Instant) -> Option<Session> {
        let mut s = self.sessions();
        let i = Self::find(&s, token)?;
        if s[i].1.expires > now {
            Some(s[i].1.clone())
        } else {
            s.swap_remove(i);
            None
        }
    }

    /// Ends the session: the token is refused from now on.
    pub fn sign_out(&self, token: &str) -> Option<Session> {
        let mut s = self.sessions();
        let i = Self::find(&s, token)?;
        Some(s.swap_remove(i).1)
    }
}

/// How a request carries its session token.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Credential {
    /// `Authorization: Bearer` (scripts, the console's own fetches): a page on another site
    /// cannot send it.
    Bearer,
    /// The session cookie, which the browser adds by itself: state-changing requests that
    /// rely on it must come from the console's own origin (see `guard`).
    Cookie,
}

/// The session token of a request and how it came: `Authorization: Bearer <token>` first,
/// else the session cookie.
pub fn credential(headers: &HeaderMap) -> Option<(String, Credential)> {
    if let Some(v) = headers
        .get(axum::http::header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        && let Some(t) = v.strip_prefix("Bearer ")
    {
        return Some((t.trim().to_string(), Credential::Bearer));
    }
    headers
        .get_all(axum::http::header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == COOKIE)
        .map(|(_, v)| (v.to_string(), Credential::Cookie))
}

/// The session token of a request: `Authorization: Bearer <token>` or the session cookie.
pub fn token(headers: &HeaderMap) -> Option<String> {
    credential(headers).map(|(t, _)| t)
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
        assert!(a.sign_in("ana", "wrong", None, t0).is_none());
        assert!(a.sign_in("bob", "correct horse", None, t0).is_none());
        assert!(a.sign_in("an", "correct horse", None, t0).is_none());
        let tok = a.sign_in("ana", "correct horse", None, t0).unwrap();
        assert_eq!(a.session(&tok, t0).unwrap().operator, "ana");
        assert!(a.session("forged", t0).is_none());
        assert!(a.session(&tok, t0 + Duration::from_secs(61)).is_none());
        let tok = a.sign_in("ana", "correct horse", None, t0).unwrap();
        assert!(a.sign_out(&tok).is_some());
        assert!(a.session(&tok, t0).is_none());
        // Signing in again from a session ends that session; others stay.
        let first = a.sign_in("ana", "correct horse", None, t0).unwrap();
        let other = a.sign_in("ana", "correct horse", None, t0).unwrap();
        let second = a.sign_in("ana", "correct horse", Some(&first), t0).unwrap();
        assert_ne!(first, second);
        assert!(a.session(&first, t0).is_none());
        assert!(a.session(&second, t0).is_some());
        assert!(a.session(&other, t0).is_some());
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
        assert_eq!(credential(&h).unwrap().1, Credential::Cookie);
        h.insert("authorization", "Bearer abc".parse().unwrap());
        assert_eq!(token(&h).as_deref(), Some("abc"));
        assert_eq!(credential(&h).unwrap().1, Credential::Bearer);
        assert_eq!(token(&HeaderMap::new()), None);
    }
}
