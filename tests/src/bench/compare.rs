//! Paired comparisons of two methods on the same missions (issue 19, "Statistics"): the
//! difference in success rate and in capped mean time-to-find, with percentile-bootstrap
//! 95 % intervals over missions (Efron & Tibshirani, *An Introduction to the Bootstrap*, 1993,
//! ch. 13). Missions are resampled as pairs, so map, profile and seed difficulty cancel.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::methods::Method;
use super::{BenchRun, MissionResult};

/// Bootstrap resamples per interval.
pub const RESAMPLES: usize = 2000;

/// `a` minus `b` over the missions both flew.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    pub a: Method,
    pub b: Method,
    pub missions: usize,
    /// Success rate difference, percentage points, and its 95 % interval.
    pub success_diff_pp: f64,
    pub success_ci_pp: (f64, f64),
    /// Capped mean time-to-find difference, minutes (negative: `a` is faster), its 95 %
    /// interval, and relative to `b`'s capped mean.
    pub capped_diff_min: f64,
    pub capped_ci_min: (f64, f64),
    pub capped_rel: f64,
    pub capped_rel_ci: (f64, f64),
}

/// Per mission: (found by a, found by b, capped minutes a, capped minutes b).
type Pair = (f64, f64, f64, f64);

fn capped_min(r: &MissionResult, limit_min: f64) -> f64 {
    match (r.found, r.time_to_find_s) {
        (true, Some(t)) => (t / 60.0).min(limit_min),
        _ => limit_min,
    }
}

/// The missions `keep` admits that both methods flew, paired.
pub fn pairs(
    run: &BenchRun,
    a: Method,
    b: Method,
    keep: &dyn Fn(&MissionResult) -> bool,
) -> Vec<Pair> {
    let limit = run.config.time_limit_min;
    let of = |m: Method| {
        run.results
            .iter()
            .filter(|r| r.method == m && keep(r))
            .map(|r| (r.mission, r))
            .collect::<std::collections::BTreeMap<_, _>>()
    };
    let (ra, rb) = (of(a), of(b));
    ra.iter()
        .filter_map(|(k, x)| {
            let y = rb.get(k)?;
            Some((
                f64::from(u8::from(x.found)),
                f64::from(u8::from(y.found)),
                capped_min(x, limit),
                capped_min(y, limit),
            ))
        })
        .collect()
}

fn summary(p: &[Pair]) -> (f64, f64, f64) {
    let n = p.len().max(1) as f64;
    let s = |f: &dyn Fn(&Pair) -> f64| p.iter().map(f).sum::<f64>() / n;
    let success = 100.0 * s(&|q| q.0 - q.1);
    let (ca, cb) = (s(&|q| q.2), s(&|q| q.3));
    (success, ca - cb, (ca - cb) / cb.max(1e-9))
}

fn interval(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
    (at(0.025), at(0.975))
}

/// Compares `a` with `b` on the paired missions; `None` when there are none. Deterministic:
/// the resampling is seeded.
pub fn compare(a: Method, b: Method, p: &[Pair]) -> Option<Comparison> {
    if p.is_empty() {
        return None;
    }
    let (success, capped, rel) = summary(p);
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_b007);
    let mut draws = (Vec::new(), Vec::new(), Vec::new());
    let mut sample = Vec::with_capacity(p.len());
    for _ in 0..RESAMPLES {
        sample.clear();
        sample.extend((0..p.len()).map(|_| p[rng.random_range(0..p.len())]));
        let (s, c, r) = summary(&sample);
        draws.0.push(s);
        draws.1.push(c);
        draws.2.push(r);
    }
    Some(Comparison {
        a,
        b,
        missions: p.len(),
        success_diff_pp: success,
        success_ci_pp: interval(draws.0),
        capped_diff_min: capped,
        capped_ci_min: interval(draws.1),
        capped_rel: rel,
        capped_rel_ci: interval(draws.2),
    })
}

/// CAIRN and its ablations are not baselines.
pub fn is_baseline(m: Method) -> bool {
    !m.name().starts_with("cairn")
}

/// The baseline with the lowest capped mean time-to-find over the missions `keep` admits
/// (ties: the higher success rate): the one CAIRN must beat.
pub fn strongest_baseline(run: &BenchRun, keep: &dyn Fn(&MissionResult) -> bool) -> Option<Method> {
    let limit = run.config.time_limit_min;
    run.config
        .methods
        .iter()
        .copied()
        .filter(|m| is_baseline(*m))
        .filter_map(|m| {
            let rs: Vec<&MissionResult> = run
                .results
                .iter()
                .filter(|r| r.method == m && keep(r))
                .collect();
            if rs.is_empty() {
                return None;
            }
            let n = rs.len() as f64;
            let capped = rs.iter().map(|r| capped_min(r, limit)).sum::<f64>() / n;
            let success = rs.iter().filter(|r| r.found).count() as f64 / n;
            Some((m, capped, success))
        })
        .min_by(|x, y| x.1.total_cmp(&y.1).then(y.2.total_cmp(&x.2)))
        .map(|(m, _, _)| m)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_clear_paired_difference_has_an_interval_that_excludes_zero() {
        // a finds every mission at 10 min; b finds half, at 20 min (limit 45).
        let p: Vec<Pair> = (0..100)
            .map(|i| {
                let bf = i % 2 == 0;
                (
                    1.0,
                    f64::from(u8::from(bf)),
                    10.0,
                    if bf { 20.0 } else { 45.0 },
                )
            })
            .collect();
        let c = compare(Method::Cairn, Method::Grid, &p).unwrap();
        assert!((c.success_diff_pp - 50.0).abs() < 1e-9);
        assert!((c.capped_diff_min + 22.5).abs() < 1e-9);
        assert!(
            c.success_ci_pp.0 > 30.0 && c.success_ci_pp.1 < 70.0,
            "{c:?}"
        );
        assert!(c.capped_ci_min.1 < 0.0, "{c:?}");
        assert!((c.capped_rel + 22.5 / 32.5).abs() < 1e-9);
    }

    #[test]
    fn no_difference_gives_an_interval_around_zero() {
        // The same outcomes in shuffled order: the paired difference is noise around 0.
        let p: Vec<Pair> = (0..200)
            .map(|i| {
                let (x, y) = ((i * 7) % 45, (i * 13) % 45);
                (1.0, 1.0, f64::from(x), f64::from(y))
            })
            .collect();
        let c = compare(Method::Cairn, Method::Grid, &p).unwrap();
        assert!(c.capped_ci_min.0 < 0.0 && c.capped_ci_min.1 > 0.0, "{c:?}");
        assert_eq!(c.success_ci_pp, (0.0, 0.0));
        assert!(compare(Method::Cairn, Method::Grid, &[]).is_none());
    }
}
