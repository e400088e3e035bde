//! Per-method statistics of a [`BenchRun`], the markdown table, and an SVG plot of the
//! fraction of missions found over mission time (one line per method).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::compare::{self, Comparison};
use super::methods::Method;
use super::{BenchRun, MissionResult};

/// One row of the table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodStats {
    pub method: Method,
    pub missions: usize,
    pub found: usize,
    pub success_rate: f64,
    /// Over the missions where the person was found, minutes.
    pub median_ttf_min: Option<f64>,
    pub p90_ttf_min: Option<f64>,
    /// Over all missions, a mission not found counting as found after the time limit
    /// (right-censored): `None` when fewer than half were found ("not reached").
    pub median_ttf_all_min: Option<f64>,
    /// Mean over all missions of the time-to-find capped at the time limit (the restricted
    /// mean survival time): an unfound mission counts as the whole limit.
    pub capped_mean_ttf_min: f64,
    /// Mean per mission, all drones, km.
    pub mean_distance_km: f64,
    /// Mean per mission.
    pub mean_human_interventions: f64,
    pub safety_violations: usize,
    pub false_finds: usize,
    /// The longest time one drone had the same move refused, over all missions, s.
    pub longest_refusal_s: f64,
    /// Missions that overran their step or wall-clock budget.
    pub failures: usize,
}

/// The `q`-quantile (0..=1) of sorted values, linear between ranks.
pub fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let f = pos - lo as f64;
    Some(sorted[lo] * (1.0 - f) + sorted[hi] * f)
}

/// The median of `n` times of which `found` (sorted) are known and the rest lie beyond the
/// limit: defined only when more than half were found (then the unfound are all above it).
pub fn censored_median(found: &[f64], n: usize) -> Option<f64> {
    if n == 0 || found.len() * 2 <= n {
        return None;
    }
    let mut all = found.to_vec();
    all.resize(n, f64::INFINITY);
    quantile(&all, 0.5).filter(|m| m.is_finite())
}

/// Medians of `a`'s and `b`'s time-to-find (minutes) over the missions both found:
/// `(missions, median a, median b)`.
pub fn paired_medians(run: &BenchRun, a: Method, b: Method) -> Option<(usize, f64, f64)> {
    let ttf = |m: Method, mission: usize| {
        run.results
            .iter()
            .find(|r| r.method == m && r.mission == mission && r.found)
            .and_then(|r| r.time_to_find_s)
    };
    let (mut ta, mut tb): (Vec<f64>, Vec<f64>) = run
        .results
        .iter()
        .filter(|r| r.method == a)
        .filter_map(|r| Some((ttf(a, r.mission)? / 60.0, ttf(b, r.mission)? / 60.0)))
        .unzip();
    ta.sort_by(f64::total_cmp);
    tb.sort_by(f64::total_cmp);
    Some((ta.len(), quantile(&ta, 0.5)?, quantile(&tb, 0.5)?))
}

/// Mean of `n` times capped at `limit`, of which `found` are known (the rest count as `limit`).
pub fn capped_mean(found: &[f64], n: usize, limit: f64) -> f64 {
    if n == 0 {
        return 0.0;
    }
    let known: f64 = found.iter().map(|t| t.min(limit)).sum();
    (known + limit * n.saturating_sub(found.len()) as f64) / n as f64
}

fn of(results: &[MissionResult], m: Method) -> Vec<&MissionResult> {
    results.iter().filter(|r| r.method == m).collect()
}

pub fn stats(run: &BenchRun) -> Vec<MethodStats> {
    stats_where(run, &|_| true)
}

/// [`stats`] over the missions `keep` admits (one map, one map group).
pub fn stats_where(run: &BenchRun, keep: &dyn Fn(&MissionResult) -> bool) -> Vec<MethodStats> {
    run.config
        .methods
        .iter()
        .map(|&m| {
            let rs: Vec<&MissionResult> = of(&run.results, m)
                .into_iter()
                .filter(|r| keep(r))
                .collect();
            let n = rs.len();
            let mut ttf: Vec<f64> = rs
                .iter()
                .filter(|r| r.found)
                .filter_map(|r| r.time_to_find_s)
                .map(|s| s / 60.0)
                .collect();
            ttf.sort_by(f64::total_cmp);
            let mean = |f: &dyn Fn(&MissionResult) -> f64| {
                if n == 0 {
                    0.0
                } else {
                    rs.iter().map(|r| f(r)).sum::<f64>() / n as f64
                }
            };
            MethodStats {
                method: m,
                missions: n,
                found: ttf.len(),
                success_rate: if n == 0 {
                    0.0
                } else {
                    ttf.len() as f64 / n as f64
                },
                median_ttf_min: quantile(&ttf, 0.5),
                median_ttf_all_min: censored_median(&ttf, n),
                capped_mean_ttf_min: capped_mean(&ttf, n, run.config.time_limit_min),
                p90_ttf_min: quantile(&ttf, 0.9),
                mean_distance_km: mean(&|r| r.distance_km),
                mean_human_interventions: mean(&|r| r.human_interventions as f64),
                safety_violations: rs.iter().map(|r| r.safety_violations).sum(),
                false_finds: rs.iter().filter(|r| r.false_find).count(),
                longest_refusal_s: rs
                    .iter()
                    .filter_map(|r| r.longest_refusal.as_ref().map(|l| l.seconds))
                    .fold(0.0, f64::max),
                failures: rs.iter().filter(|r| r.failure.is_some()).count(),
            }
        })
        .collect()
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_string(), |x| format!("{x:.1}"))
}

/// The README table.
pub fn markdown(run: &BenchRun) -> String {
    let st = stats(run);
    let mut s = String::new();
    s.push_str(
        "| method | missions | success | mean time-to-find capped at the limit (min) | median time-to-find, all missions (min) | median time-to-find, found (min) | p90 time-to-find, found (min) | distance flown / mission (km) | human interventions / mission | safety violations | false finds | longest refused-move run (s) | missions over budget |\n",
    );
    s.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in &st {
        let _ = writeln!(
            s,
            "| {} | {} | {:.1} % ({}) | {:.1} | {} | {} | {} | {:.1} | {:.2} | {} | {} | {:.0} | {} |",
            r.method.name(),
            r.missions,
            100.0 * r.success_rate,
            r.found,
            r.capped_mean_ttf_min,
            r.median_ttf_all_min.map_or_else(
                || format!("> {:.0}", run.config.time_limit_min),
                |m| format!("{m:.1}")
            ),
            opt(r.median_ttf_min),
            opt(r.p90_ttf_min),
            r.mean_distance_km,
            r.mean_human_interventions,
            r.safety_violations,
            r.false_finds,
            r.longest_refusal_s,
            r.failures
        );
    }
    corpus(run, &mut s);
    let grid = st.iter().find(|r| r.method == Method::Grid);
    let cairn = st.iter().find(|r| r.method == Method::Cairn);
    if let (Some(g), Some(c)) = (grid, cairn) {
        let all = match (c.median_ttf_all_min, g.median_ttf_all_min) {
            (Some(cm), Some(gm)) => {
                format!("{:+.1} % ({cm:.1} vs {gm:.1} min)", 100.0 * (cm - gm) / gm)
            }
            (Some(cm), None) => format!(
                "{cm:.1} min vs not reached (grid found fewer than half within {:.0} min)",
                run.config.time_limit_min
            ),
            (None, Some(gm)) => format!("not reached vs {gm:.1} min"),
            (None, None) => "not reached by either".into(),
        };
        let paired = paired_medians(run, Method::Cairn, Method::Grid).map_or_else(
            || "no mission found by both".to_string(),
            |(k, cm, gm)| {
                format!(
                    "{:+.1} % ({cm:.1} vs {gm:.1} min over the {k} missions both found)",
                    100.0 * (cm - gm) / gm.max(1e-9)
                )
            },
        );
        let _ = writeln!(
            s,
            "\nCAIRN vs grid: capped mean time-to-find {:+.1} % ({:.1} vs {:.1} min); median time-to-find over all missions {all}; paired {paired}; success {:.1} % vs {:.1} %.",
            100.0 * (c.capped_mean_ttf_min - g.capped_mean_ttf_min)
                / g.capped_mean_ttf_min.max(1e-9),
            c.capped_mean_ttf_min,
            g.capped_mean_ttf_min,
            100.0 * c.success_rate,
            100.0 * g.success_rate
        );
    }
    let c = &run.config;
    let _ = writeln!(
        s,
        "\n{} missions per method ({} maps × {} profiles × seeds from {}), {} drones, time limit {} min, {} min since the LKP; {} runs in {:.1} s wall on {} threads.",
        c.missions,
        run.results
            .iter()
            .map(|r| r.map.as_str())
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        run.results
            .iter()
            .map(|r| r.profile.as_str())
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        c.seed,
        c.drones,
        c.time_limit_min,
        c.minutes_since_lkp,
        run.results.len(),
        run.wall_s,
        run.threads
    );
    s
}

fn comparison_line(c: &Comparison) -> String {
    format!(
        "{} vs {} on {} paired missions: success {:+.1} pp [95 % CI {:+.1}, {:+.1}]; capped mean time-to-find {:+.1} min [{:+.1}, {:+.1}], {:+.1} % [{:+.1}, {:+.1}]",
        c.a.name(),
        c.b.name(),
        c.missions,
        c.success_diff_pp,
        c.success_ci_pp.0,
        c.success_ci_pp.1,
        c.capped_diff_min,
        c.capped_ci_min.0,
        c.capped_ci_min.1,
        100.0 * c.capped_rel,
        100.0 * c.capped_rel_ci.0,
        100.0 * c.capped_rel_ci.1,
    )
}

/// CAIRN below the baseline beyond the interval: its success interval lies below zero or its
/// capped-mean interval above zero.
pub fn worse_beyond_interval(c: &Comparison) -> bool {
    c.success_ci_pp.1 < 0.0 || c.capped_ci_min.0 > 0.0
}

/// The corpus sections: CAIRN against the strongest baseline overall, per map group and per
/// map, with paired bootstrap intervals; the ablations; the missions that overran.
fn corpus(run: &BenchRun, s: &mut String) {
    let methods = &run.config.methods;
    let cairn = methods.contains(&Method::Cairn);
    if cairn && let Some(b) = compare::strongest_baseline(run, &|_| true) {
        let p = compare::pairs(run, Method::Cairn, b, &|_| true);
        if let Some(c) = compare::compare(Method::Cairn, b, &p) {
            let _ = writeln!(
                s,
                "\nStrongest baseline (lowest capped mean over all missions): **{}**. {}.",
                b.name(),
                comparison_line(&c)
            );
        }
    }
    // Ablations: what each part of CAIRN adds.
    if cairn {
        for m in methods
            .iter()
            .filter(|m| **m != Method::Cairn && !compare::is_baseline(**m))
        {
            let p = compare::pairs(run, Method::Cairn, *m, &|_| true);
            if let Some(c) = compare::compare(Method::Cairn, *m, &p) {
                let _ = writeln!(s, "\nAblation: {}.", comparison_line(&c));
            }
        }
    }
    let groups: std::collections::BTreeSet<&str> =
        run.results.iter().map(|r| r.map_group.as_str()).collect();
    if groups.len() > 1 {
        let _ = writeln!(s, "\n#### Per map group\n");
        let _ = writeln!(
            s,
            "| map group | maps | method | missions | success | capped mean (min) |\n|---|---:|---|---:|---:|---:|"
        );
        for g in &groups {
            let keep = |r: &MissionResult| r.map_group == *g;
            let maps = run
                .results
                .iter()
                .filter(|r| keep(r))
                .map(|r| r.map.as_str())
                .collect::<std::collections::BTreeSet<_>>()
                .len();
            for st in stats_where(run, &keep) {
                let _ = writeln!(
                    s,
                    "| {g} | {maps} | {} | {} | {:.1} % | {:.1} |",
                    st.method.name(),
                    st.missions,
                    100.0 * st.success_rate,
                    st.capped_mean_ttf_min
                );
            }
        }
        if cairn {
            let _ = writeln!(s);
            for g in &groups {
                let keep = |r: &MissionResult| r.map_group == *g;
                if let Some(b) = compare::strongest_baseline(run, &keep)
                    && let Some(c) = compare::compare(
                        Method::Cairn,
                        b,
                        &compare::pairs(run, Method::Cairn, b, &keep),
                    )
                {
                    let _ = writeln!(s, "- {g}: {}.", comparison_line(&c));
                }
            }
        }
    }
    if cairn {
        let maps: std::collections::BTreeSet<(&str, &str)> = run
            .results
            .iter()
            .map(|r| (r.map_group.as_str(), r.map.as_str()))
            .collect();
        let _ = writeln!(
            s,
            "\n#### Per map: CAIRN against that map's strongest baseline\n\n| map | group | missions | baseline | success CAIRN / baseline | capped mean CAIRN / baseline (min) | difference [95 % CI] (min) | below beyond its interval |\n|---|---|---:|---|---:|---:|---:|---|"
        );
        let mut below = 0;
        for (g, m) in &maps {
            let keep = |r: &MissionResult| r.map == *m && r.map_group == *g;
            let Some(b) = compare::strongest_baseline(run, &keep) else {
                continue;
            };
            let st = stats_where(run, &keep);
            let row = |x: Method| st.iter().find(|r| r.method == x);
            let (Some(cs), Some(bs)) = (row(Method::Cairn), row(b)) else {
                continue;
            };
            let Some(c) = compare::compare(
                Method::Cairn,
                b,
                &compare::pairs(run, Method::Cairn, b, &keep),
            ) else {
                continue;
            };
            let worse = worse_beyond_interval(&c);
            below += usize::from(worse);
            let _ = writeln!(
                s,
                "| {m} | {g} | {} | {} | {:.0} % / {:.0} % | {:.1} / {:.1} | {:+.1} [{:+.1}, {:+.1}] | {} |",
                c.missions,
                b.name(),
                100.0 * cs.success_rate,
                100.0 * bs.success_rate,
                cs.capped_mean_ttf_min,
                bs.capped_mean_ttf_min,
                c.capped_diff_min,
                c.capped_ci_min.0,
                c.capped_ci_min.1,
                if worse { "**yes**" } else { "no" }
            );
        }
        let _ = writeln!(
            s,
            "\nMaps where CAIRN is below its strongest baseline beyond the interval: {below} of {}.",
            maps.len()
        );
    }
    let long: Vec<&MissionResult> = run
        .results
        .iter()
        .filter(|r| r.longest_refusal.as_ref().is_some_and(|l| l.seconds > 60.0))
        .collect();
    let _ = writeln!(
        s,
        "\nRuns with a drone repeating a refused move for more than 60 s: {}.",
        long.len()
    );
    for r in long.iter().take(10) {
        if let Some(l) = &r.longest_refusal {
            let _ = writeln!(
                s,
                "- {} mission {} (seed {}, {} , {}): drone {} for {:.0} s, {} refusals: {}",
                r.method.name(),
                r.mission,
                r.seed,
                r.map,
                r.profile,
                l.drone,
                l.seconds,
                l.refusals,
                l.reason
            );
        }
    }
    let failed: Vec<&MissionResult> = run.results.iter().filter(|r| r.failure.is_some()).collect();
    if !failed.is_empty() {
        let _ = writeln!(s, "\n**Missions over budget: {}.**", failed.len());
        for r in failed {
            let _ = writeln!(
                s,
                "- {} mission {} (seed {}, map {}, profile {}): {}",
                r.method.name(),
                r.mission,
                r.seed,
                r.map,
                r.profile,
                r.failure.as_deref().unwrap_or_default()
            );
        }
    }
}

const COLOURS: [&str; 8] = [
    "#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#7f7f7f",
];

/// Fraction of missions found by mission time t, per method (a step line each).
pub fn svg(run: &BenchRun) -> String {
    svg_where(run, &|_| true, "")
}

/// [`svg`] over the missions `keep` admits; `title` names them.
pub fn svg_where(run: &BenchRun, keep: &dyn Fn(&MissionResult) -> bool, title: &str) -> String {
    let (w, h) = (720.0, 420.0);
    let (l, r, t, b) = (60.0, 200.0, 30.0, 50.0);
    let tmax = run.config.time_limit_min;
    let x = |m: f64| l + (w - l - r) * (m / tmax).clamp(0.0, 1.0);
    let y = |f: f64| h - b - (h - t - b) * f.clamp(0.0, 1.0);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="18" text-anchor="middle" font-size="14">Missions found by mission time{title} ({} missions per method)</text>"#,
        (l + w - r) / 2.0,
        run.results
            .iter()
            .filter(|r| r.method == run.config.methods[0] && keep(r))
            .count()
    );
    for k in 0..=5 {
        let f = k as f64 / 5.0;
        let _ = writeln!(
            s,
            r##"<line x1="{l}" y1="{0}" x2="{1}" y2="{0}" stroke="#ddd"/><text x="{2}" y="{3}" text-anchor="end">{4:.0} %</text>"##,
            y(f),
            w - r,
            l - 6.0,
            y(f) + 4.0,
            100.0 * f
        );
    }
    // Round ticks that fit the span (the same rule as the mission report's belief plot).
    let (ticks, _, unit) = crate::mission::svg::time_axis(tmax * 60.0, 8);
    for (dt, label) in ticks {
        let _ = writeln!(
            s,
            r##"<line x1="{0}" y1="{1}" x2="{0}" y2="{2}" stroke="#ddd"/><text x="{0}" y="{3}" text-anchor="middle">{label}</text>"##,
            x(dt / 60.0),
            t,
            h - b,
            h - b + 16.0,
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">mission time ({unit})</text>"#,
        (l + w - r) / 2.0,
        h - 12.0
    );
    let _ = writeln!(
        s,
        r##"<rect x="{l}" y="{t}" width="{}" height="{}" fill="none" stroke="#333"/>"##,
        w - l - r,
        h - t - b
    );
    for (k, &method) in run.config.methods.iter().enumerate() {
        let rs: Vec<&MissionResult> = of(&run.results, method)
            .into_iter()
            .filter(|r| keep(r))
            .collect();
        let n = rs.len().max(1) as f64;
        let mut ttf: Vec<f64> = rs
            .iter()
            .filter(|r| r.found)
            .filter_map(|r| r.time_to_find_s)
            .map(|v| v / 60.0)
            .collect();
        ttf.sort_by(f64::total_cmp);
        let c = COLOURS[k % COLOURS.len()];
        let mut d = format!("M{:.1},{:.1}", x(0.0), y(0.0));
        for (i, v) in ttf.iter().enumerate() {
            let _ = write!(
                d,
                " L{:.1},{:.1} L{:.1},{:.1}",
                x(*v),
                y(i as f64 / n),
                x(*v),
                y((i + 1) as f64 / n)
            );
        }
        let _ = write!(d, " L{:.1},{:.1}", x(tmax), y(ttf.len() as f64 / n));
        let _ = writeln!(
            s,
            r#"<path d="{d}" fill="none" stroke="{c}" stroke-width="2"/>"#
        );
        let ly = t + 20.0 + 22.0 * k as f64;
        let _ = writeln!(
            s,
            r#"<line x1="{0}" y1="{ly}" x2="{1}" y2="{ly}" stroke="{c}" stroke-width="3"/><text x="{2}" y="{3}">{4} ({5:.0} %)</text>"#,
            w - r + 12.0,
            w - r + 36.0,
            w - r + 42.0,
            ly + 4.0,
            method.name(),
            100.0 * ttf.len() as f64 / n
        );
    }
    s.push_str("</svg>\n");
    s
}

/// Writes `summary.md`, `found_over_time.svg`, `results.json` and `results.csv` to `dir`.
pub fn write(run: &BenchRun, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files = crate::ReportFiles::create(dir)?;
    files.put("summary.md", markdown(run))?;
    files.put("found_over_time.svg", svg(run))?;
    let groups: std::collections::BTreeSet<&str> =
        run.results.iter().map(|r| r.map_group.as_str()).collect();
    if groups.len() > 1 {
        for g in groups {
            let file: String = g
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '-' {
                        c
                    } else {
                        '_'
                    }
                })
                .collect();
            files.put(
                &format!("found_over_time_{file}.svg"),
                svg_where(run, &|r| r.map_group == g, &format!(", {g}")),
            )?;
        }
    }
    let json = serde_json::to_string_pretty(run).map_err(std::io::Error::other)?;
    files.put("results.json", json)?;
    let mut csv = String::from(
        "mission,method,map,map_group,profile,seed,found,time_to_find_s,false_find,person_first_seen_s,distance_km,human_interventions,safety_violations,clues_reported,detections,inspections,longest_refusal_s,over_budget,sim_s,wall_ms\n",
    );
    for r in &run.results {
        let o = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.1}"));
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{},{:.3},{},{},{},{},{},{},{},{:.1},{:.1}",
            r.mission,
            r.method.name(),
            r.map,
            r.map_group,
            r.profile,
            r.seed,
            r.found,
            o(r.time_to_find_s),
            r.false_find,
            o(r.person_first_seen_s),
            r.distance_km,
            r.human_interventions,
            r.safety_violations,
            r.clues_reported,
            r.detections,
            r.local_planner.inspect,
            o(r.longest_refusal.as_ref().map(|l| l.seconds)),
            r.failure.is_some(),
            r.sim_s,
            r.wall_ms
        );
    }
    files.put("results.csv", csv)?;
    Ok(files.written)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_censored_median_counts_unfound_missions_as_beyond_the_limit() {
        // 3 of 5 found: the median is the 3rd smallest of (1, 2, 4, inf, inf).
        assert_eq!(censored_median(&[1.0, 2.0, 4.0], 5), Some(4.0));
        // Half or fewer found: the median is not reached.
        assert_eq!(censored_median(&[1.0, 2.0], 4), None);
        assert_eq!(censored_median(&[], 0), None);
        // All found: the ordinary median.
        assert_eq!(censored_median(&[1.0, 3.0], 2), Some(2.0));
        // The capped mean counts the unfound as the limit.
        assert_eq!(capped_mean(&[1.0, 3.0], 4, 10.0), 6.0);
        assert_eq!(capped_mean(&[], 0, 10.0), 0.0);
    }

    #[test]
    fn quantiles_interpolate() {
        assert_eq!(quantile(&[], 0.5), None);
        assert_eq!(quantile(&[3.0], 0.9), Some(3.0));
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.5), Some(2.5));
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        assert!((quantile(&v, 0.9).unwrap() - 9.1).abs() < 1e-9);
    }
}
