//! Deterministic replay (`cairn-gcs replay REC.mcap`): the recorded inputs go into a fresh
//! mission core, built from the recording's setup, at their recorded mission times; every
//! message, timeline event (decisions and their rationale) and belief value it produces is
//! compared with what the recording holds. Any difference is a bug: the core must depend on
//! nothing but its inputs.

use cairn_kb::KnowledgeBase;
use serde::Serialize;

use crate::mission::StampedInput;
use crate::recording::{Effects, Entry, RecordedMission};
use crate::serve::ServeError;

/// At most this many differences are described.
const SHOWN: usize = 20;

/// What the replay compared.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ReplayReport {
    pub inputs: usize,
    pub outputs: usize,
    pub events: usize,
    pub beliefs: usize,
    /// Every difference found (the first [`SHOWN`] described, then a count).
    pub differences: Vec<String>,
    pub different: usize,
    /// The recording was cut short (a killed GCS); its last input group was not compared.
    pub truncated: Option<String>,
}

impl ReplayReport {
    pub fn identical(&self) -> bool {
        self.different == 0
    }
}

impl std::fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "replayed {} inputs: {} messages, {} timeline events, {} belief values compared",
            self.inputs, self.outputs, self.events, self.beliefs
        )?;
        if let Some(t) = &self.truncated {
            writeln!(
                f,
                "recording cut short ({t}); its last input was not compared"
            )?;
        }
        if self.identical() {
            writeln!(
                f,
                "identical: every decision and belief value came out the same"
            )
        } else {
            writeln!(f, "{} differences:", self.different)?;
            for d in &self.differences {
                writeln!(f, "- {d}")?;
            }
            if self.different > self.differences.len() {
                writeln!(
                    f,
                    "- ... and {} more",
                    self.different - self.differences.len()
                )?;
            }
            Ok(())
        }
    }
}

/// Replays a recording and compares.
pub fn replay(rec: &RecordedMission, kb: &KnowledgeBase) -> Result<ReplayReport, ServeError> {
    let setup = rec.header.setup.mission_setup(kb)?;
    let mut mc = setup.mission_control_with(
        rec.header.setup.planner.clone(),
        rec.header.setup.mission.clone(),
        rec.header.start,
        crate::reasoner::replay_backend(&rec.header.setup.reasoner),
    )?;
    let groups = groups(&rec.entries);
    let mut report = ReplayReport {
        truncated: rec.truncated.clone(),
        ..ReplayReport::default()
    };
    let last = groups.len().saturating_sub(1);
    for (i, (input, want)) in groups.into_iter().enumerate() {
        let (_, got) = mc.apply_collect(&input.input, input.at);
        report.inputs += 1;
        if rec.truncated.is_some() && i == last {
            break;
        }
        let at = format!("input {} ({} at {})", i + 1, input.input.kind(), input.at);
        compare(&mut report, &at, &want, &got);
    }
    Ok(report)
}

/// Each input with what was recorded after it (until the next input).
fn groups(entries: &[Entry]) -> Vec<(StampedInput, Effects)> {
    let mut out: Vec<(StampedInput, Effects)> = Vec::new();
    for e in entries {
        match e {
            Entry::Input(i) => out.push((i.clone(), Effects::default())),
            Entry::Output(o) => {
                if let Some((_, fx)) = out.last_mut() {
                    fx.outputs.push(o.as_ref().clone());
                }
            }
            Entry::Event(ev) => {
                if let Some((_, fx)) = out.last_mut() {
                    fx.events.push(ev.clone());
                }
            }
            Entry::Belief(b) => {
                if let Some((_, fx)) = out.last_mut() {
                    fx.belief = Some(b.clone());
                }
            }
        }
    }
    out
}

fn compare(report: &mut ReplayReport, at: &str, want: &Effects, got: &Effects) {
    let mut differ = |what: String| {
        report.different += 1;
        if report.differences.len() < SHOWN {
            report.differences.push(format!("{at}: {what}"));
        }
    };
    compare_lists(&mut differ, "message", &want.outputs, &got.outputs);
    compare_lists(&mut differ, "timeline event", &want.events, &got.events);
    match (&want.belief, &got.belief) {
        (None, None) => {}
        (Some(w), Some(g)) if w == g => {}
        (w, g) => differ(format!(
            "belief: recorded {}, replayed {}",
            short(&serde_json::to_value(w).unwrap_or_default()),
            short(&serde_json::to_value(g).unwrap_or_default())
        )),
    }
    report.outputs += want.outputs.len();
    report.events += want.events.len();
    report.beliefs += usize::from(want.belief.is_some());
}

fn compare_lists<T: Serialize>(differ: &mut impl FnMut(String), what: &str, want: &[T], got: &[T]) {
    let json = |v: &T| serde_json::to_value(v).unwrap_or_default();
    if want.len() != got.len() {
        differ(format!(
            "{} {what}s recorded, {} replayed",
            want.len(),
            got.len()
        ));
    }
    for (k, (w, g)) in want.iter().zip(got).enumerate() {
        let (w, g) = (json(w), json(g));
        if w != g {
            differ(format!(
                "{what} {}: recorded {}, replayed {}",
                k + 1,
                short(&w),
                short(&g)
            ));
        }
    }
}

fn short(v: &serde_json::Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 240 {
        format!("{}…", s.chars().take(240).collect::<String>())
    } else {
        s
    }
}
