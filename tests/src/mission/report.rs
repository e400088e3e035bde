//! The mission report directory:
//!
//! ```text
//! REPORT/
//!   summary.md        outcome, counts, per-drone figures, clue verdicts vs ground truth
//!   timeline.md       every GCS event with its rationale (markdown table)
//!   timeline.json     the same events as JSON (`at` in ms of mission time, `kind`, fields, `rationale`)
//!   outcome.json      everything measured: clues, belief samples, paths, per-drone counts
//!   belief.svg        P(s) per strategy over mission time, approvals marked
//!   paths.svg         the drones' true tracks over the map, with the placed objects
//!   logs/<drone>/*.mcap  each agent's flight logs (open in Foxglove)
//! ```

use std::fmt::Write;
use std::path::{Path, PathBuf};

use cairn_gcs::mission::EventKind;

use super::MissionOutcome;

/// Writes the report into `dir` (created). Returns the files written.
pub fn write(o: &MissionOutcome, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files = crate::ReportFiles::create(dir)?;
    files.put("summary.md", summary(o))?;
    files.put(
        "timeline.md",
        format!(
            "# Timeline of {} ({})\n\nMission time in seconds; every decision with its rationale.\n\n{}",
            o.mission, o.scenario, o.timeline_markdown
        ),
    )?;
    files.put(
        "timeline.json",
        serde_json::to_string_pretty(&o.timeline).map_err(std::io::Error::other)?,
    )?;
    files.put(
        "outcome.json",
        serde_json::to_string_pretty(o).map_err(std::io::Error::other)?,
    )?;
    let marks: Vec<(f64, String)> = o
        .timeline
        .iter()
        .filter_map(|e| match &e.kind {
            EventKind::ApprovalDecided { operator, .. } => {
                Some((e.at.as_secs_f64(), format!("approved by {operator}")))
            }
            EventKind::PersonFound { .. } => Some((e.at.as_secs_f64(), "found".into())),
            EventKind::DroneLost { drone } => Some((e.at.as_secs_f64(), format!("{drone} lost"))),
            _ => None,
        })
        .collect();
    files.put(
        "belief.svg",
        super::svg::belief_svg(&o.belief, o.started_s, o.ended_s, &marks),
    )?;
    files.put("paths.svg", super::svg::paths_svg(o))?;
    let logs = dir.join("logs");
    for d in &o.per_drone {
        let to = logs.join(d.drone.as_str());
        std::fs::create_dir_all(&to)?;
        for f in &d.flight_logs {
            if let Some(name) = f.file_name() {
                let dest = to.join(name);
                std::fs::copy(f, &dest)?;
                files.written.push(dest);
            }
        }
    }
    Ok(files.written)
}

/// The first lines: what a SAR coordinator asks first.
fn headline(o: &MissionOutcome) -> String {
    let mut s = String::new();
    let mins = |t: f64| (t - o.started_s) / 60.0;
    let found = o
        .found
        .as_ref()
        .and_then(|(clue, t)| Some((o.clues.iter().find(|c| &c.clue == clue)?, *t)));
    match found {
        Some((c, t)) => {
            let strategy = o
                .belief
                .iter()
                .rev()
                .find(|b| b.t_s <= t)
                .map_or("-".to_string(), |b| b.active.to_string());
            let _ = writeln!(
                s,
                "**FOUND** at {:.6}, {:.6} ({:.0} m from the LKP, bearing {:.0}°), {:.1} mission minutes after the search started, by {} (clue {}), while the swarm searched {strategy}.\n",
                c.position.lat,
                c.position.lon,
                o.lkp.distance_m(&c.position),
                o.lkp.bearing_deg(&c.position).rem_euclid(360.0),
                mins(t),
                c.drone,
                c.clue,
            );
        }
        None => {
            let _ = writeln!(
                s,
                "**NOT FOUND** within {:.1} mission minutes (time limit {:.0} min).\n",
                mins(o.ended_s),
                o.time_limit_s / 60.0
            );
        }
    }
    let decisions = o
        .timeline
        .iter()
        .filter(|e| matches!(e.kind, EventKind::ClueDecision { .. }))
        .count();
    let c = &o.counts;
    let _ = writeln!(
        s,
        "- Clues: {} reported, {decisions} decided; {} needed a human ({} answered by a person, {} by the unattended policy).",
        c.clues, c.approvals, c.human_decisions, c.unattended_decisions
    );
    let r = &o.recall;
    let _ = writeln!(
        s,
        "- Swarm: {}/{} drones landed at home, {} lost{}.",
        r.status.landed.len(),
        o.drones.len(),
        r.status.lost.len(),
        if r.status.lost.is_empty() {
            String::new()
        } else {
            format!(" ({})", super::drone_list(&r.status.lost))
        }
    );
    if r.timed_out {
        let _ = writeln!(
            s,
            "- **Recall timed out**: still out after the recall timeout: {}.",
            super::drone_list(&r.status.pending)
        );
    }
    let failsafes: usize = o.per_drone.iter().map(|d| d.failsafes.len()).sum();
    let refusals: u64 = o.per_drone.iter().map(|d| d.refusals).sum();
    if o.breaches.is_empty() && failsafes == 0 {
        let _ = writeln!(
            s,
            "- Safety: no limit touched (no geofence or altitude breach, no failsafe; {refusals} commands refused by the envelope)."
        );
    } else {
        let _ = writeln!(
            s,
            "- Safety: **{} breaches, {failsafes} failsafes**, {refusals} commands refused by the envelope (details below).",
            o.breaches.len()
        );
    }
    s
}

fn summary(o: &MissionOutcome) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Mission report: {} ({})\n", o.mission, o.scenario);
    s.push_str(&headline(o));
    s.push('\n');
    let _ = writeln!(
        s,
        "{} drones, speed-up {}x, seed {}, {:.0} s wall clock. Person (ground truth) at {:.6}, {:.6}.\n",
        o.drones.len(),
        o.speedup,
        o.seed,
        o.wall_s,
        o.person_location.lat,
        o.person_location.lon
    );
    let c = &o.counts;
    let _ = writeln!(
        s,
        "GCS: {} messages, {} duplicates de-duplicated ({} of them clue reports), {} distinct clues, {} approvals ({} by a person, {} by the unattended policy), {} tasks assigned. MQTT shell: {} received, {} rejected, {} published.\n",
        c.messages,
        c.duplicates,
        o.clue_duplicates,
        c.clues,
        c.approvals,
        c.human_decisions,
        c.unattended_decisions,
        c.tasks_assigned,
        o.gcs_shell.received,
        o.gcs_shell.rejected,
        o.gcs_shell.published
    );
    let _ = writeln!(s, "## Drones\n");
    let _ = writeln!(
        s,
        "| drone | clue reports sent | detections in (rejected) | failsafes | envelope refusals | killed | flight logs |\n|---|---:|---:|---:|---:|---|---:|"
    );
    for d in &o.per_drone {
        let _ = writeln!(
            s,
            "| {} | {} | {} ({}) | {} | {} | {} | {} |",
            d.drone,
            d.clue_reports_sent,
            d.detections_received,
            d.detections_rejected,
            d.failsafes.len(),
            d.refusals,
            if d.killed { "yes" } else { "no" },
            d.flight_logs.len()
        );
    }
    let _ = writeln!(
        s,
        "\n## Clues received, with the simulator's ground truth\n"
    );
    let _ = writeln!(
        s,
        "| clue | drone | label | object (truth) | truly relevant | relevance | decision |\n|---|---|---|---|---|---|---|"
    );
    for c in &o.clues {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            c.clue,
            c.drone,
            c.label,
            c.object.as_deref().unwrap_or("false positive"),
            match (c.person, c.truly_relevant) {
                (true, _) => "the person".to_string(),
                (_, Some(r)) => r.to_string(),
                _ => "-".into(),
            },
            c.relevance.as_deref().unwrap_or("-"),
            c.decision.as_deref().unwrap_or("-")
        );
    }
    let _ = writeln!(s, "\n## Safety envelope\n");
    if o.breaches.is_empty() {
        let _ = writeln!(
            s,
            "No true position outside the geofence or above the altitude limit."
        );
    }
    for b in &o.breaches {
        let _ = writeln!(s, "- {} at {:.0} s: {}", b.drone, b.t_s, b.what);
    }
    for d in &o.per_drone {
        for f in &d.failsafes {
            let _ = writeln!(s, "- {} failsafe: {f}", d.drone);
        }
    }
    s
}
