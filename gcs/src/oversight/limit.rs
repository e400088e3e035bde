//! Sign-in throttling, in process: per operator name and per remote address (an IPv6
//! address counts by its /64), `free` attempts, then a wait that starts at `backoff` and
//! doubles with each further failure up to `backoff_max`. While a name or an address waits,
//! its sign-ins are answered 429 with `Retry-After` and the password is not checked (no
//! argon2 work for a flood). An attempt counts as failed from the moment it is made, so
//! parallel guesses cannot slip past the count; a success clears the counters of its name
//! and address. Counters are forgotten [`FORGET`] after their last failure.
//!
//! A flood of wrong passwords for a name delays that operator's own sign-in too (at most
//! `backoff_max`); that is the price of stopping guessing on a console reachable by others.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Counters untouched this long are dropped.
pub const FORGET: Duration = Duration::from_secs(3600);

/// The longest wait, whatever the settings (`[oversight] sign_in_backoff_max_s` is validated
/// to at most this too): a day.
pub const MAX_WAIT: Duration = Duration::from_secs(86_400);

/// At most this many counters; beyond it the stalest go first.
const MAX_ENTRIES: usize = 65_536;

/// What a sign-in attempt is counted against.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Key {
    Operator(String),
    Address(IpAddr),
}

impl Key {
    /// The key of a remote address: IPv4 as it is, IPv6 by its /64 (one host's whole
    /// allocation), an IPv4-mapped IPv6 address as the IPv4 one.
    pub fn address(ip: IpAddr) -> Key {
        match ip {
            IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
                Some(v4) => Key::Address(IpAddr::V4(v4)),
                None => {
                    let s = v6.segments();
                    Key::Address(IpAddr::V6(std::net::Ipv6Addr::new(
                        s[0], s[1], s[2], s[3], 0, 0, 0, 0,
                    )))
                }
            },
            v4 => Key::Address(v4),
        }
    }
}

#[derive(Debug, Clone)]
struct Entry {
    failures: u32,
    until: Option<Instant>,
    last: Instant,
}

/// The sign-in throttle.
#[derive(Debug)]
pub struct Throttle {
    free: u32,
    backoff: f64,
    backoff_max: f64,
    entries: Mutex<HashMap<Key, Entry>>,
}

impl Throttle {
    /// `free` attempts, then waits of `backoff_s` seconds doubling up to `backoff_max_s`.
    pub fn new(free: u32, backoff_s: f64, backoff_max_s: f64) -> Throttle {
        Throttle {
            free: free.max(1),
            backoff: backoff_s,
            backoff_max: backoff_max_s.max(backoff_s),
            entries: Mutex::new(HashMap::new()),
        }
    }

    fn entries(&self) -> std::sync::MutexGuard<'_, HashMap<Key, Entry>> {
        self.entries.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The wait after `failures` failed attempts (none before `free`), at most [`MAX_WAIT`].
    /// Never panics, whatever `new` was given (issue 18: `Duration::from_secs_f64` panicked on
    /// a backoff of 1e300 s or NaN, and `Instant + wait` on a wait beyond the clock).
    pub fn wait_after(&self, failures: u32) -> Option<Duration> {
        let n = failures.checked_sub(self.free)?;
        let s = (self.backoff * 2f64.powi(n.min(40) as i32)).min(self.backoff_max);
        // NaN (a NaN backoff) waits the longest rather than not at all.
        let wait = if s.is_nan() {
            MAX_WAIT
        } else {
            cairn_proto::time::secs(s)
        };
        Some(wait.min(MAX_WAIT))
    }

    /// Counts an attempt against every key, or refuses it with the time left to wait when
    /// any of them is waiting. `Ok` carries the wait this attempt starts if it fails.
    pub fn attempt(&self, keys: &[Key], now: Instant) -> Result<Option<Duration>, Duration> {
        let mut m = self.entries();
        m.retain(|_, e| now.saturating_duration_since(e.last) < FORGET);
        if let Some(wait) = keys
            .iter()
            .filter_map(|k| m.get(k)?.until)
            .filter(|u| *u > now)
            .map(|u| u - now)
            .max()
        {
            return Err(wait);
        }
        if m.len() + keys.len() > MAX_ENTRIES {
            let mut by_age: Vec<(Instant, Key)> =
                m.iter().map(|(k, e)| (e.last, k.clone())).collect();
            by_age.sort_by_key(|(t, _)| *t);
            for (_, k) in by_age.into_iter().take(keys.len() + MAX_ENTRIES / 16) {
                m.remove(&k);
            }
        }
        let mut started = None;
        for k in keys {
            let e = m.entry(k.clone()).or_insert(Entry {
                failures: 0,
                until: None,
                last: now,
            });
            e.failures = e.failures.saturating_add(1);
            e.last = now;
            if let Some(w) = self.wait_after(e.failures) {
                e.until = Some(now.checked_add(w).unwrap_or(now));
                started = started.max(Some(w));
            }
        }
        Ok(started)
    }

    /// The password checked out: the counters of these keys start again.
    pub fn succeeded(&self, keys: &[Key]) {
        let mut m = self.entries();
        for k in keys {
            m.remove(k);
        }
    }
}

/// Whole seconds for `Retry-After`, rounded up, at least 1.
pub fn retry_after_s(wait: Duration) -> u64 {
    (wait.as_secs_f64().ceil() as u64).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_attempts_then_doubling_waits_per_name_and_address() {
        let t = Throttle::new(3, 1.0, 5.0);
        let ana = Key::Operator("ana".into());
        let ip = Key::address("10.0.0.7".parse().unwrap());
        let t0 = Instant::now();
        assert_eq!(t.attempt(&[ana.clone(), ip.clone()], t0), Ok(None));
        assert_eq!(t.attempt(&[ana.clone(), ip.clone()], t0), Ok(None));
        assert_eq!(
            t.attempt(&[ana.clone(), ip.clone()], t0),
            Ok(Some(Duration::from_secs(1)))
        );
        // Waiting: by name from anywhere, and from the address for any name.
        assert!(t.attempt(std::slice::from_ref(&ana), t0).is_err());
        assert!(
            t.attempt(&[Key::Operator("bob".into()), ip.clone()], t0)
                .is_err()
        );
        assert!(t.attempt(&[Key::Operator("bob".into())], t0).is_ok());
        let t1 = t0 + Duration::from_millis(1001);
        assert_eq!(
            t.attempt(&[ana.clone(), ip.clone()], t1),
            Ok(Some(Duration::from_secs(2)))
        );
        assert_eq!(
            t.attempt(std::slice::from_ref(&ana), t1 + Duration::from_millis(500)),
            Err(Duration::from_millis(1500))
        );
        // Capped at the maximum.
        assert_eq!(t.wait_after(10), Some(Duration::from_secs(5)));
        assert_eq!(t.wait_after(2), None);
        // A success clears the counters; an hour without failures forgets them.
        t.succeeded(&[ana.clone(), ip.clone()]);
        assert_eq!(t.attempt(&[ana.clone(), ip.clone()], t1), Ok(None));
        let t2 = t1 + Duration::from_millis(2001);
        t.attempt(std::slice::from_ref(&ana), t2).unwrap();
        t.attempt(std::slice::from_ref(&ana), t2).unwrap();
        assert!(t.attempt(std::slice::from_ref(&ana), t2).is_err());
        assert_eq!(t.attempt(&[ana], t2 + FORGET), Ok(None));
    }

    /// Issue 18: a throttle made with an out-of-range backoff (1e300 s, infinity, NaN)
    /// panicked in `Duration::from_secs_f64` at the first counted failure; now the wait is
    /// at most a day.
    #[test]
    fn an_out_of_range_backoff_waits_at_most_a_day_and_never_panics() {
        for (b, max) in [
            (1e300, 1e300),
            (f64::INFINITY, f64::INFINITY),
            (f64::NAN, f64::NAN),
        ] {
            let t = Throttle::new(1, b, max);
            let ana = Key::Operator("ana".into());
            let got = t.attempt(std::slice::from_ref(&ana), Instant::now());
            assert_eq!(got, Ok(Some(MAX_WAIT)), "{b} {max}");
            assert!(t.attempt(&[ana], Instant::now()).is_err());
            assert_eq!(t.wait_after(u32::MAX), Some(MAX_WAIT));
        }
        let t = Throttle::new(1, -5.0, -1.0);
        assert_eq!(t.wait_after(3), Some(Duration::ZERO));
    }

    #[test]
    fn ipv6_counts_by_its_64_and_mapped_ipv4_as_ipv4() {
        let a = Key::address("2001:db8:1:2:aaaa::1".parse().unwrap());
        let b = Key::address("2001:db8:1:2:bbbb::9".parse().unwrap());
        assert_eq!(a, b);
        assert_ne!(a, Key::address("2001:db8:1:3::1".parse().unwrap()));
        assert_eq!(
            Key::address("::ffff:10.0.0.7".parse().unwrap()),
            Key::address("10.0.0.7".parse().unwrap())
        );
        assert_eq!(retry_after_s(Duration::from_millis(1200)), 2);
        assert_eq!(retry_after_s(Duration::ZERO), 1);
    }
}
