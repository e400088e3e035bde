//! The Local Planner (paper Sec. 3, stage 1, and the cost-benefit guardrail of Sec. 4.1.2
//! applied onboard).
//!
//! On each detection (a stage-1 [`ClueReport`] candidate from the detector or the simulator's
//! camera model) the planner decides one [`LocalAction`]:
//! - [`LocalAction::Ignore`]: a confident non-clue (C_cv below the floor, or a label that is
//!   never a clue); nothing is reported.
//! - [`LocalAction::Report`]: report at once and let the GCS reason (confident detections, and
//!   uncertain ones worth too little to divert for).
//! - [`LocalAction::Inspect`]: "autonomously adapt its own behavior" — look closer first when
//!   the detour is cheap against the expected value, then report.
//! - [`LocalAction::RequestHelp`]: report and ask the swarm to look, when the clue is worth a
//!   look but this drone cannot take the detour (battery, mission state).
//! - [`LocalAction::DeferToHuman`]: report and ask the operator whether to divert, when the
//!   detour is affordable but costs more than the autonomy threshold.
//!
//! Repeat detections of the same object (same label, within the merge radius) merge into one
//! track: frames are counted, the position is the inverse-variance mean, and a track is
//! reported once. Sans-IO: inputs are detections, the drone's situation and the time; outputs
//! are [`LocalDecision`]s with their rationale. The agent carries them out.

use cairn_proto::{ApprovalId, ClueReport, LatLon, MissionTime};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// `[planner]`: the Local Planner's thresholds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LocalPlannerConfig {
    /// Below this detector confidence C_cv a detection is a confident non-clue and is not
    /// reported (unless it merges into a known track).
    pub ignore_below_c_cv: f64,
    /// Labels that are never clues (rocks, logs, animals): ignored when their C_cv is at least
    /// `non_clue_c_cv`.
    pub non_clue_labels: Vec<String>,
    /// Confidence at which a `non_clue_labels` detection is trusted enough to ignore.
    pub non_clue_c_cv: f64,
    /// At or above this C_cv a detection is reported at once: no closer look is needed.
    pub confident_c_cv: f64,
    /// Value of a clue to the search by label, in [0, 1] (a sighting of the person is 1).
    pub label_values: BTreeMap<String, f64>,
    /// Value of labels missing from `label_values`, in [0, 1].
    pub default_label_value: f64,
    /// Relative value bonus when one of the detection's attributes (e.g. `colour = red`)
    /// appears in the subject's description from the briefing.
    pub attribute_match_bonus: f64,
    /// Longest detour the drone takes on its own to inspect, minutes (paper: "approximately
    /// a 2 minute detour" proceeds autonomously), in (0, 1440].
    pub max_autonomous_detour_min: f64,
    /// Least expected value per minute of mission cost for an autonomous inspection.
    pub min_value_per_minute: f64,
    /// Extra cost per detour minute when a search task is under way (the work abandoned
    /// meanwhile), as a fraction of the detour.
    pub abandon_weight: f64,
    /// Expected value at or above which a detection this drone cannot inspect asks the swarm
    /// for help.
    pub help_min_value: f64,
    /// Expected value at or above which an affordable but costly inspection is put to the
    /// human; below it the clue is only reported.
    pub defer_min_value: f64,
    /// Detections of one label closer than this (or than their combined 95 % error radii)
    /// are the same object, m, in (0, 10000].
    pub merge_radius_m: f64,
    /// After commanding an inspection, report anyway after this long without a closer look,
    /// s, in [0.1, 86400].
    pub inspect_timeout_s: f64,
    /// Answer for a deferred inspection awaited this long before it is dropped, s, in
    /// [0.1, 86400].
    pub human_timeout_s: f64,
    /// Most tracks kept for merging (oldest are forgotten first).
    pub max_tracks: usize,
}

impl Default for LocalPlannerConfig {
    fn default() -> Self {
        let label_values = [
            ("person", 1.0),
            ("backpack", 0.7),
            ("hat", 0.6),
            ("jacket", 0.6),
            ("cloth", 0.5),
            ("shoe", 0.5),
            ("toy", 0.6),
            ("doll", 0.6),
            ("bicycle", 0.5),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        Self {
            ignore_below_c_cv: 0.2,
            non_clue_labels: ["rock", "log", "shadow", "animal", "deer"]
                .into_iter()
                .map(String::from)
                .collect(),
            non_clue_c_cv: 0.6,
            confident_c_cv: 0.75,
            label_values,
            default_label_value: 0.4,
            attribute_match_bonus: 0.5,
            max_autonomous_detour_min: 3.0,
            min_value_per_minute: 0.08,
            abandon_weight: 0.5,
            help_min_value: 0.35,
            defer_min_value: 0.2,
            merge_radius_m: 15.0,
            inspect_timeout_s: 120.0,
            human_timeout_s: 300.0,
            max_tracks: 512,
        }
    }
}

/// A configuration value that does not make sense, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{field}`: {reason}")]
pub struct PlannerConfigError {
    pub field: String,
    pub reason: String,
}

impl LocalPlannerConfig {
    /// Checks every field; `prefix` is prepended to field names (e.g. `planner`).
    pub fn validate(&self, prefix: &str) -> Result<(), PlannerConfigError> {
        let err = |f: &str, reason: String| PlannerConfigError {
            field: format!("{prefix}.{f}"),
            reason,
        };
        let unit = |f: &str, v: f64| {
            if v.is_finite() && (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(err(f, format!("{v} must be in [0, 1]")))
            }
        };
        let non_neg = |f: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(err(f, format!("{v} must be >= 0")))
            }
        };
        let pos = |f: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(err(f, format!("{v} must be > 0")))
            }
        };
        unit("ignore_below_c_cv", self.ignore_below_c_cv)?;
        unit("non_clue_c_cv", self.non_clue_c_cv)?;
        unit("confident_c_cv", self.confident_c_cv)?;
        if self.confident_c_cv <= self.ignore_below_c_cv {
            return Err(err(
                "confident_c_cv",
                format!(
                    "{} must be above ignore_below_c_cv ({})",
                    self.confident_c_cv, self.ignore_below_c_cv
                ),
            ));
        }
        for (k, v) in &self.label_values {
            if k.trim().is_empty() {
                return Err(err("label_values", "labels must not be empty".into()));
            }
            unit(&format!("label_values.{k}"), *v)?;
        }
        if self.non_clue_labels.iter().any(|l| l.trim().is_empty()) {
            return Err(err("non_clue_labels", "labels must not be empty".into()));
        }
        unit("default_label_value", self.default_label_value)?;
        non_neg("attribute_match_bonus", self.attribute_match_bonus)?;
        pos("max_autonomous_detour_min", self.max_autonomous_detour_min)?;
        non_neg("min_value_per_minute", self.min_value_per_minute)?;
        non_neg("abandon_weight", self.abandon_weight)?;
        non_neg("help_min_value", self.help_min_value)?;
        non_neg("defer_min_value", self.defer_min_value)?;
        pos("merge_radius_m", self.merge_radius_m)?;
        pos("inspect_timeout_s", self.inspect_timeout_s)?;
        pos("human_timeout_s", self.human_timeout_s)?;
        if self.max_tracks == 0 {
            return Err(err("max_tracks", "must be at least 1".into()));
        }
        // Upper bounds: the timeouts become `Duration`s (1e300 panicked there).
        for (f, v, lo, hi, unit) in [
            (
                "max_autonomous_detour_min",
                self.max_autonomous_detour_min,
                0.0,
                1440.0,
                "min",
            ),
            ("merge_radius_m", self.merge_radius_m, 0.0, 10_000.0, "m"),
            (
                "inspect_timeout_s",
                self.inspect_timeout_s,
                0.1,
                86_400.0,
                "s",
            ),
            ("human_timeout_s", self.human_timeout_s, 0.1, 86_400.0, "s"),
        ] {
            cairn_proto::time::check_range(v, lo, hi, unit).map_err(|r| err(f, r.to_string()))?;
        }
        Ok(())
    }
}

/// What the drone is doing when a detection arrives (the agent fills it in).
#[derive(Debug, Clone, PartialEq)]
pub struct DroneSituation {
    /// Horizontal position, if known.
    pub position: Option<LatLon>,
    /// Battery now, percent.
    pub battery_pct: Option<f64>,
    /// Battery needed to fly home from the object and land with the reserve (the safety
    /// envelope's estimate), percent; `None` when the envelope is not armed yet.
    pub battery_needed_at_object_pct: Option<f64>,
    /// Expected drain, percent per minute.
    pub drain_pct_per_min: f64,
    /// Speed for the detour, m/s.
    pub cruise_speed_m_s: f64,
    /// How long an inspection hovers over its point, s.
    pub inspect_hold_s: f64,
    /// Whether the mission can take an inspection now.
    pub can_inspect: bool,
    /// Whether a search task is under way (its time is what a detour abandons).
    pub task_active: bool,
}

/// A track of repeated detections of one object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub struct TrackId(pub u64);

/// The planner's choice for a detection (paper Sec. 3: do nothing, adapt, ask the swarm,
/// defer to a human).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "action", rename_all = "snake_case")]
pub enum LocalAction {
    /// A confident non-clue: nothing is reported.
    Ignore,
    /// A repeat detection merged into a known track: nothing new to send.
    Merge,
    /// Report now; no local action.
    Report,
    /// Look closer at `point` first; the report follows the closer look.
    Inspect { point: LatLon },
    /// Report, and ask the swarm to look (this drone cannot).
    RequestHelp,
    /// Report, and ask the operator whether this drone should divert (`approval`).
    DeferToHuman { approval: ApprovalId },
}

impl LocalAction {
    pub fn name(&self) -> &'static str {
        match self {
            LocalAction::Ignore => "ignore",
            LocalAction::Merge => "merge",
            LocalAction::Report => "report",
            LocalAction::Inspect { .. } => "inspect",
            LocalAction::RequestHelp => "request_help",
            LocalAction::DeferToHuman { .. } => "defer_to_human",
        }
    }
}

/// One decision, with what to send and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LocalDecision {
    /// The track, when the detection was tracked (everything but a new ignored one).
    pub track: Option<TrackId>,
    pub action: LocalAction,
    /// The (merged) clue report to send now, if any.
    pub report: Option<ClueReport>,
    /// C_cv × label value (× attribute bonus).
    pub expected_value: f64,
    /// Minutes the inspection detour would take, when it was costed.
    pub detour_min: Option<f64>,
    /// Mission cost of the detour in minutes (detour plus abandoned work).
    pub cost_min: Option<f64>,
    pub rationale: String,
}

#[derive(Debug, Clone, PartialEq)]
enum TrackState {
    /// Inspection commanded; report when it ends or at the deadline.
    Inspecting { deadline: MissionTime },
    /// Reported; further frames only merge.
    Reported,
}

#[derive(Debug, Clone)]
struct Track {
    id: TrackId,
    label: String,
    position: LatLon,
    error_radius_m: f64,
    frames: u32,
    /// The detection with the best confidence so far.
    best: ClueReport,
    last_seen: MissionTime,
    state: TrackState,
}

impl Track {
    fn report(&self) -> ClueReport {
        let mut r = self.best.clone();
        r.position.lat = self.position.lat;
        r.position.lon = self.position.lon;
        r.error_radius_m = self.error_radius_m;
        r.frames = self.frames;
        r
    }
}

/// The Local Planner core.
#[derive(Debug, Clone)]
pub struct LocalPlanner {
    cfg: LocalPlannerConfig,
    tracks: Vec<Track>,
    next_track: u64,
    next_approval: u64,
    approval_prefix: String,
    /// Pending human answers: approval → (track, point, asked at).
    awaiting: BTreeMap<ApprovalId, (TrackId, LatLon, MissionTime)>,
    /// Lower-case words of the subject's description (briefing), for attribute matching.
    subject_words: Vec<String>,
}

fn words(s: &str) -> Vec<String> {
    s.split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_lowercase)
        .collect()
}

impl LocalPlanner {
    /// `approval_prefix` makes this drone's approval ids unique in the mission (the drone id).
    pub fn new(cfg: LocalPlannerConfig, approval_prefix: &str) -> Self {
        Self {
            cfg,
            tracks: Vec::new(),
            next_track: 0,
            next_approval: 0,
            approval_prefix: approval_prefix.to_string(),
            awaiting: BTreeMap::new(),
            subject_words: Vec::new(),
        }
    }

    pub fn config(&self) -> &LocalPlannerConfig {
        &self.cfg
    }

    /// The subject's description from the briefing (attributes that match it add value).
    pub fn set_subject(&mut self, description: &str) {
        self.subject_words = words(description);
    }

    /// Number of tracks kept.
    pub fn tracks(&self) -> usize {
        self.tracks.len()
    }

    /// Frames merged into a track so far.
    pub fn frames(&self, track: TrackId) -> Option<u32> {
        self.tracks.iter().find(|t| t.id == track).map(|t| t.frames)
    }

    /// The earliest deadline (inspection or human answer) to call [`Self::handle_timeout`] at.
    pub fn poll_timeout(&self) -> Option<MissionTime> {
        let insp = self.tracks.iter().filter_map(|t| match t.state {
            TrackState::Inspecting { deadline } => Some(deadline),
            TrackState::Reported => None,
        });
        let human = self
            .awaiting
            .values()
            .map(|(_, _, at)| *at + cairn_proto::time::secs(self.cfg.human_timeout_s));
        insp.chain(human).min()
    }

    fn label_value(&self, label: &str) -> f64 {
        self.cfg
            .label_values
            .get(label)
            .copied()
            .unwrap_or(self.cfg.default_label_value)
    }

    fn attribute_match(&self, r: &ClueReport) -> Option<String> {
        r.attributes
            .iter()
            .find(|(_, v)| {
                let w = words(v);
                !w.is_empty() && w.iter().all(|x| self.subject_words.contains(x))
            })
            .map(|(k, v)| format!("{k} = {v}"))
    }

    /// Expected value of the detection (C_cv × label value, × (1 + bonus) when an attribute
    /// matches the subject) and the matching attribute.
    pub fn expected_value(&self, r: &ClueReport) -> (f64, Option<String>) {
        let m = self.attribute_match(r);
        let bonus = if m.is_some() {
            1.0 + self.cfg.attribute_match_bonus
        } else {
            1.0
        };
        (
            r.c_cv.clamp(0.0, 1.0) * self.label_value(&r.label) * bonus,
            m,
        )
    }

    fn find_track(&self, r: &ClueReport) -> Option<usize> {
        let p = r.position.latlon();
        self.tracks
            .iter()
            .enumerate()
            .filter(|(_, t)| t.label == r.label)
            .map(|(i, t)| (i, t.position.distance_m(&p), t.error_radius_m))
            .filter(|(_, d, e)| *d <= self.cfg.merge_radius_m.max(e + r.error_radius_m))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _, _)| i)
    }

    fn new_track(&mut self, r: &ClueReport, now: MissionTime, state: TrackState) -> TrackId {
        self.next_track += 1;
        let id = TrackId(self.next_track);
        if self.tracks.len() >= self.cfg.max_tracks {
            // Forget the track seen longest ago (never one still being inspected).
            if let Some(i) = self
                .tracks
                .iter()
                .enumerate()
                .filter(|(_, t)| t.state == TrackState::Reported)
                .min_by_key(|(_, t)| t.last_seen)
                .map(|(i, _)| i)
            {
                self.tracks.swap_remove(i);
            }
        }
        self.tracks.push(Track {
            id,
            label: r.label.clone(),
            position: r.position.latlon(),
            error_radius_m: r.error_radius_m.max(0.1),
            frames: r.frames.max(1),
            best: r.clone(),
            last_seen: now,
            state,
        });
        id
    }

    /// One detection: merge it into its track or decide what to do about a new object.
    pub fn handle_detection(
        &mut self,
        r: ClueReport,
        s: &DroneSituation,
        now: MissionTime,
    ) -> LocalDecision {
        let (ev, matched) = self.expected_value(&r);
        if let Some(i) = self.find_track(&r) {
            return self.merge(i, r, ev, now);
        }
        let c = r.c_cv;
        let cfg = &self.cfg;
        let (confident, bonus) = (cfg.confident_c_cv, cfg.attribute_match_bonus);
        if c < cfg.ignore_below_c_cv {
            return LocalDecision {
                track: None,
                action: LocalAction::Ignore,
                report: None,
                expected_value: ev,
                detour_min: None,
                cost_min: None,
                rationale: format!(
                    "confident non-clue: C_cv {c:.2} < {:.2} for `{}`",
                    cfg.ignore_below_c_cv, r.label
                ),
            };
        }
        if cfg.non_clue_labels.contains(&r.label) && c >= cfg.non_clue_c_cv {
            return LocalDecision {
                track: None,
                action: LocalAction::Ignore,
                report: None,
                expected_value: 0.0,
                detour_min: None,
                cost_min: None,
                rationale: format!(
                    "confident non-clue: `{}` is never a clue (C_cv {c:.2} >= {:.2})",
                    r.label, cfg.non_clue_c_cv
                ),
            };
        }
        let value_note = match &matched {
            Some(m) => format!(
                "EV {ev:.2} = C_cv {c:.2} x value {:.2} x (1 + {:.2}, {m} matches the subject)",
                self.label_value(&r.label),
                bonus
            ),
            None => format!(
                "EV {ev:.2} = C_cv {c:.2} x value {:.2}",
                self.label_value(&r.label)
            ),
        };
        if c >= confident {
            let id = self.new_track(&r, now, TrackState::Reported);
            return LocalDecision {
                track: Some(id),
                action: LocalAction::Report,
                report: Some(r),
                expected_value: ev,
                detour_min: None,
                cost_min: None,
                rationale: format!(
                    "confident detection (C_cv {c:.2} >= {confident:.2}): report, no closer look needed; {value_note}"
                ),
            };
        }
        self.decide_uncertain(r, s, ev, value_note, now)
    }

    /// The cost-benefit guardrail for an uncertain detection (Sec. 4.1.2).
    fn decide_uncertain(
        &mut self,
        r: ClueReport,
        s: &DroneSituation,
        ev: f64,
        value_note: String,
        now: MissionTime,
    ) -> LocalDecision {
        let cfg = self.cfg.clone();
        let point = r.position.latlon();
        let detour = s.position.map(|p| {
            let d = p.distance_m(&point);
            (2.0 * d / s.cruise_speed_m_s.max(0.5) + s.inspect_hold_s) / 60.0
        });
        let cost = detour.map(|m| {
            m * (1.0
                + if s.task_active {
                    cfg.abandon_weight
                } else {
                    0.0
                })
        });
        let battery = match (s.battery_pct, s.battery_needed_at_object_pct, detour) {
            (Some(b), Some(need), Some(m)) => {
                let after = b - m * s.drain_pct_per_min;
                (
                    after >= need,
                    format!(
                        "battery {b:.0} % -> {after:.0} % after the detour, {need:.0} % needed to return"
                    ),
                )
            }
            (None, _, _) => (false, "battery unknown".to_string()),
            _ => (
                false,
                "return energy unknown (envelope not armed)".to_string(),
            ),
        };
        let mut blockers = Vec::new();
        if !s.can_inspect {
            blockers.push("the mission cannot inspect now".to_string());
        }
        if detour.is_none() {
            blockers.push("own position unknown".to_string());
        }
        if !battery.0 {
            blockers.push(battery.1.clone());
        }
        let (action, why) = if blockers.is_empty() {
            let (m, c) = (detour.unwrap_or(0.0), cost.unwrap_or(0.0));
            let ratio = ev / c.max(1e-3);
            if m <= cfg.max_autonomous_detour_min && ratio >= cfg.min_value_per_minute {
                (
                    LocalAction::Inspect { point },
                    format!(
                        "cheap detour: {m:.1} min <= {:.1}, EV/cost {ratio:.2}/min >= {:.2}; {}",
                        cfg.max_autonomous_detour_min, cfg.min_value_per_minute, battery.1
                    ),
                )
            } else if ev >= cfg.defer_min_value {
                self.next_approval += 1;
                let approval =
                    ApprovalId::new(format!("{}:a{}", self.approval_prefix, self.next_approval))
                        .unwrap_or_else(|_| ApprovalId::from_counter(self.next_approval));
                (
                    LocalAction::DeferToHuman { approval },
                    format!(
                        "costly detour: {m:.1} min (limit {:.1}), EV/cost {ratio:.2}/min (least {:.2}); EV {ev:.2} >= {:.2}: the operator decides",
                        cfg.max_autonomous_detour_min,
                        cfg.min_value_per_minute,
                        cfg.defer_min_value
                    ),
                )
            } else {
                (
                    LocalAction::Report,
                    format!(
                        "not worth a detour: {m:.1} min, EV {ev:.2} < {:.2}",
                        cfg.defer_min_value
                    ),
                )
            }
        } else if ev >= cfg.help_min_value {
            (
                LocalAction::RequestHelp,
                format!(
                    "worth a look (EV {ev:.2} >= {:.2}) but {}: the swarm is asked",
                    cfg.help_min_value,
                    blockers.join("; ")
                ),
            )
        } else {
            (
                LocalAction::Report,
                format!(
                    "cannot inspect ({}) and EV {ev:.2} < {:.2}",
                    blockers.join("; "),
                    cfg.help_min_value
                ),
            )
        };
        let (state, report) = match &action {
            LocalAction::Inspect { .. } => (
                TrackState::Inspecting {
                    deadline: now + cairn_proto::time::secs(cfg.inspect_timeout_s),
                },
                None,
            ),
            _ => (TrackState::Reported, Some(r.clone())),
        };
        let id = self.new_track(&r, now, state);
        if let LocalAction::DeferToHuman { approval } = &action {
            self.awaiting.insert(approval.clone(), (id, point, now));
        }
        LocalDecision {
            track: Some(id),
            action,
            report,
            expected_value: ev,
            detour_min: detour,
            cost_min: cost,
            rationale: format!(
                "uncertain `{}` (C_cv {:.2}): {why}; {value_note}",
                r.label, r.c_cv
            ),
        }
    }

    fn merge(&mut self, i: usize, r: ClueReport, ev: f64, now: MissionTime) -> LocalDecision {
        let confident = self.cfg.confident_c_cv;
        let t = &mut self.tracks[i];
        // Inverse-variance mean of the positions (95 % radii as sigmas up to a constant).
        let (w0, w1) = (
            1.0 / t.error_radius_m.powi(2).max(1e-6),
            1.0 / r.error_radius_m.powi(2).max(1e-6),
        );
        let p = r.position.latlon();
        t.position = LatLon::new(
            (t.position.lat * w0 + p.lat * w1) / (w0 + w1),
            (t.position.lon * w0 + p.lon * w1) / (w0 + w1),
        );
        t.error_radius_m = (1.0 / (w0 + w1)).sqrt();
        t.frames = t.frames.saturating_add(r.frames.max(1));
        t.last_seen = now;
        if r.c_cv > t.best.c_cv {
            t.best = r;
        }
        let id = t.id;
        let frames = t.frames;
        // A confident frame during the closer look ends the inspection at once.
        if matches!(t.state, TrackState::Inspecting { .. }) && t.best.c_cv >= confident {
            t.state = TrackState::Reported;
            return LocalDecision {
                track: Some(id),
                action: LocalAction::Report,
                report: Some(t.report()),
                expected_value: ev,
                detour_min: None,
                cost_min: None,
                rationale: format!(
                    "closer look confirms `{}`: C_cv {:.2} >= {confident:.2} after {frames} frames",
                    t.label, t.best.c_cv
                ),
            };
        }
        LocalDecision {
            track: Some(id),
            action: LocalAction::Merge,
            report: None,
            expected_value: ev,
            detour_min: None,
            cost_min: None,
            rationale: format!(
                "repeat detection of `{}` merged into track {} ({frames} frames, best C_cv {:.2})",
                t.label, id.0, t.best.c_cv
            ),
        }
    }

    fn finish_inspections(
        &mut self,
        due: impl Fn(MissionTime) -> bool,
        why: &str,
    ) -> Vec<LocalDecision> {
        let mut out = Vec::new();
        for t in &mut self.tracks {
            if let TrackState::Inspecting { deadline } = t.state
                && due(deadline)
            {
                t.state = TrackState::Reported;
                out.push(LocalDecision {
                    track: Some(t.id),
                    action: LocalAction::Report,
                    report: Some(t.report()),
                    expected_value: 0.0,
                    detour_min: None,
                    cost_min: None,
                    rationale: format!(
                        "{why}: report `{}` with the best look (C_cv {:.2}, {} frames)",
                        t.label, t.best.c_cv, t.frames
                    ),
                });
            }
        }
        out
    }

    /// The mission left its inspection (done, refused or overridden): report what was seen.
    pub fn inspection_finished(&mut self, now: MissionTime) -> Vec<LocalDecision> {
        let _ = now;
        self.finish_inspections(|_| true, "inspection over")
    }

    /// The mission refused the inspection of `track`: report it and ask the swarm instead.
    pub fn inspection_refused(&mut self, track: TrackId, reason: &str) -> Option<LocalDecision> {
        let t = self.tracks.iter_mut().find(|t| t.id == track)?;
        if !matches!(t.state, TrackState::Inspecting { .. }) {
            return None;
        }
        t.state = TrackState::Reported;
        Some(LocalDecision {
            track: Some(track),
            action: LocalAction::RequestHelp,
            report: Some(t.report()),
            expected_value: 0.0,
            detour_min: None,
            cost_min: None,
            rationale: format!(
                "inspection of `{}` refused ({reason}): report and ask the swarm",
                t.label
            ),
        })
    }

    /// The envelope refused to fly the inspection under way: every inspecting track is
    /// reported as not inspected, and the swarm asked instead.
    pub fn inspections_refused(&mut self, reason: &str) -> Vec<LocalDecision> {
        let ids: Vec<TrackId> = self
            .tracks
            .iter()
            .filter(|t| matches!(t.state, TrackState::Inspecting { .. }))
            .map(|t| t.id)
            .collect();
        ids.into_iter()
            .filter_map(|id| self.inspection_refused(id, reason))
            .collect()
    }

    /// Deadlines: inspections without a closer look are reported; unanswered deferrals are
    /// dropped (the clue is already with the GCS).
    pub fn handle_timeout(&mut self, now: MissionTime) -> Vec<LocalDecision> {
        let limit = cairn_proto::time::secs(self.cfg.human_timeout_s);
        self.awaiting.retain(|_, (_, _, at)| *at + limit > now);
        self.finish_inspections(|d| d <= now, "no closer look before the deadline")
    }

    /// The operator's answer to a deferral: the point to inspect when approved.
    pub fn operator_decided(&mut self, approval: &ApprovalId, approved: bool) -> Option<LatLon> {
        let (_, point, _) = self.awaiting.remove(approval)?;
        approved.then_some(point)
    }

    /// Whether `approval` is one of this planner's deferrals still awaiting an answer.
    pub fn is_awaiting(&self, approval: &ApprovalId) -> bool {
        self.awaiting.contains_key(approval)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use cairn_proto::{BoundingBox, ClueId, DroneId, GeoPoint};

    const LAT: f64 = 40.3428;
    const LON: f64 = -105.6836;

    /// A point `e`, `n` metres east/north of the base point.
    fn at(e: f64, n: f64) -> LatLon {
        let dlat = n / 111_320.0;
        let dlon = e / (111_320.0 * LAT.to_radians().cos());
        LatLon::new(LAT + dlat, LON + dlon)
    }

    fn det(id: u64, label: &str, c_cv: f64, e: f64, n: f64) -> ClueReport {
        let p = at(e, n);
        ClueReport {
            clue: ClueId::new(format!("uav-1:c{id}")).unwrap(),
            drone: DroneId::new("uav-1").unwrap(),
            detected_at: MissionTime::ZERO,
            label: label.into(),
            bbox: BoundingBox {
                x: 10.0,
                y: 10.0,
                width: 8.0,
                height: 8.0,
                image_width: 1280,
                image_height: 720,
            },
            c_cv,
            position: GeoPoint::new(p.lat, p.lon, 2900.0, -30.0),
            error_radius_m: 3.0,
            description: Some("a thing".into()),
            attributes: BTreeMap::new(),
            thumbnail: None,
            frames: 1,
        }
    }

    fn flying() -> DroneSituation {
        DroneSituation {
            position: Some(at(0.0, 0.0)),
            battery_pct: Some(80.0),
            battery_needed_at_object_pct: Some(35.0),
            drain_pct_per_min: 2.0,
            cruise_speed_m_s: 8.0,
            inspect_hold_s: 10.0,
            can_inspect: true,
            task_active: true,
        }
    }

    fn planner() -> LocalPlanner {
        LocalPlanner::new(LocalPlannerConfig::default(), "uav-1")
    }

    fn t(s: f64) -> MissionTime {
        MissionTime::from_secs_f64(s)
    }

    #[test]
    fn default_config_is_valid_and_errors_name_the_field() {
        LocalPlannerConfig::default().validate("planner").unwrap();
        let c = LocalPlannerConfig {
            confident_c_cv: 0.1,
            ..LocalPlannerConfig::default()
        };
        let e = c.validate("planner").unwrap_err();
        assert_eq!(e.field, "planner.confident_c_cv");
        let mut c = LocalPlannerConfig::default();
        c.label_values.insert("hat".into(), 1.5);
        assert_eq!(
            c.validate("planner").unwrap_err().field,
            "planner.label_values.hat"
        );
        let c = LocalPlannerConfig {
            merge_radius_m: 0.0,
            ..LocalPlannerConfig::default()
        };
        assert_eq!(
            c.validate("planner").unwrap_err().field,
            "planner.merge_radius_m"
        );
    }

    #[test]
    fn low_confidence_is_a_confident_non_clue_and_not_reported() {
        let mut p = planner();
        let d = p.handle_detection(det(1, "hat", 0.1, 20.0, 0.0), &flying(), t(1.0));
        assert_eq!(d.action, LocalAction::Ignore);
        assert!(d.report.is_none());
        assert!(d.rationale.contains("non-clue"), "{}", d.rationale);
        assert_eq!(p.tracks(), 0);
    }

    #[test]
    fn a_label_that_is_never_a_clue_is_ignored_when_confident() {
        let mut p = planner();
        let d = p.handle_detection(det(1, "rock", 0.9, 20.0, 0.0), &flying(), t(1.0));
        assert_eq!(d.action, LocalAction::Ignore);
        // Unsure it is a rock: it might be something else, so it is not ignored.
        let d = p.handle_detection(det(2, "rock", 0.4, 60.0, 0.0), &flying(), t(1.0));
        assert_ne!(d.action, LocalAction::Ignore);
    }

    #[test]
    fn confident_detection_is_reported_at_once() {
        let mut p = planner();
        let d = p.handle_detection(det(1, "backpack", 0.9, 20.0, 0.0), &flying(), t(1.0));
        assert_eq!(d.action, LocalAction::Report);
        assert_eq!(d.report.as_ref().unwrap().clue.as_str(), "uav-1:c1");
    }

    #[test]
    fn cheap_detour_inspects_autonomously_then_reports_after_the_closer_look() {
        let mut p = planner();
        // 40 m away at 8 m/s: 2 x 5 s + 10 s hover = 20 s detour.
        let d = p.handle_detection(det(1, "hat", 0.5, 40.0, 0.0), &flying(), t(1.0));
        let LocalAction::Inspect { point } = d.action else {
            panic!("{d:?}")
        };
        assert!(point.distance_m(&at(40.0, 0.0)) < 0.5);
        assert!(d.report.is_none(), "the report waits for the closer look");
        let m = d.detour_min.unwrap();
        assert!((m - 20.0 / 60.0).abs() < 0.01, "{m}");
        // Another frame of the same hat, not yet confident: merged.
        let d2 = p.handle_detection(det(2, "hat", 0.6, 41.0, 1.0), &flying(), t(3.0));
        assert_eq!(d2.action, LocalAction::Merge);
        assert_eq!(d2.track, d.track);
        // The closer look is confident: reported with both frames merged, as the first clue.
        let d3 = p.handle_detection(det(3, "hat", 0.85, 40.0, 0.5), &flying(), t(6.0));
        assert_eq!(d3.action, LocalAction::Report);
        let r = d3.report.unwrap();
        assert_eq!(r.frames, 3);
        assert!((r.c_cv - 0.85).abs() < 1e-9);
        assert!(r.error_radius_m < 3.0, "merging narrows the error");
        // Later frames only merge; nothing is reported twice.
        let d4 = p.handle_detection(det(4, "hat", 0.9, 40.0, 0.0), &flying(), t(8.0));
        assert_eq!(d4.action, LocalAction::Merge);
        assert!(d4.report.is_none());
        assert_eq!(p.frames(d.track.unwrap()), Some(4));
    }

    #[test]
    fn inspection_end_or_deadline_reports_the_best_look() {
        let mut p = planner();
        let d = p.handle_detection(det(1, "hat", 0.5, 40.0, 0.0), &flying(), t(1.0));
        assert!(matches!(d.action, LocalAction::Inspect { .. }));
        let deadline = p.poll_timeout().unwrap();
        assert_eq!(deadline, t(121.0));
        assert!(p.handle_timeout(t(60.0)).is_empty());
        let out = p.handle_timeout(deadline);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].action, LocalAction::Report);
        assert!(out[0].report.is_some());
        assert!(p.poll_timeout().is_none());

        let d = p.handle_detection(det(2, "shoe", 0.5, -40.0, 0.0), &flying(), t(200.0));
        assert!(matches!(d.action, LocalAction::Inspect { .. }));
        let out = p.inspection_finished(t(230.0));
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].report.as_ref().unwrap().label, "shoe");
    }

    #[test]
    fn costly_detour_is_deferred_to_the_human_and_approval_gives_the_point() {
        let mut p = planner();
        // 900 m away: 2 x 112 s + 10 s = 3.9 min > 3 min.
        let d = p.handle_detection(det(1, "backpack", 0.6, 900.0, 0.0), &flying(), t(1.0));
        let LocalAction::DeferToHuman { approval } = d.action.clone() else {
            panic!("{d:?}")
        };
        assert_eq!(approval.as_str(), "uav-1:a1");
        assert!(
            d.report.is_some(),
            "the clue is reported while the human decides"
        );
        assert!(d.detour_min.unwrap() > 3.0);
        assert!(p.is_awaiting(&approval));
        let point = p.operator_decided(&approval, true).unwrap();
        assert!(point.distance_m(&at(900.0, 0.0)) < 0.5);
        assert!(
            p.operator_decided(&approval, true).is_none(),
            "answered once"
        );
    }

    #[test]
    fn rejected_or_unanswered_deferral_does_not_divert() {
        let mut p = planner();
        let d = p.handle_detection(det(1, "backpack", 0.6, 900.0, 0.0), &flying(), t(1.0));
        let LocalAction::DeferToHuman { approval } = d.action else {
            panic!()
        };
        assert!(p.operator_decided(&approval, false).is_none());
        let d = p.handle_detection(det(2, "backpack", 0.6, -900.0, 0.0), &flying(), t(1.0));
        let LocalAction::DeferToHuman { approval } = d.action else {
            panic!()
        };
        assert_eq!(p.poll_timeout(), Some(t(301.0)));
        assert!(p.handle_timeout(t(301.0)).is_empty());
        assert!(!p.is_awaiting(&approval));
    }

    #[test]
    fn low_battery_asks_the_swarm_for_a_valuable_clue() {
        let mut p = planner();
        let mut s = flying();
        s.battery_pct = Some(35.5); // 35.5 - 0.33 min x 2 %/min < 35 % needed
        let d = p.handle_detection(det(1, "hat", 0.6, 40.0, 0.0), &s, t(1.0));
        assert_eq!(d.action, LocalAction::RequestHelp, "{}", d.rationale);
        assert!(d.report.is_some());
        assert!(d.rationale.contains("battery"), "{}", d.rationale);
    }

    #[test]
    fn mission_busy_asks_the_swarm_and_low_value_is_only_reported() {
        let mut p = planner();
        let mut s = flying();
        s.can_inspect = false;
        let d = p.handle_detection(det(1, "person", 0.5, 40.0, 0.0), &s, t(1.0));
        assert_eq!(d.action, LocalAction::RequestHelp);
        // A low-value label, uncertain: reported, nobody is bothered.
        let d = p.handle_detection(det(2, "cup", 0.3, 80.0, 0.0), &s, t(1.0));
        assert_eq!(d.action, LocalAction::Report, "{}", d.rationale);
        assert!(d.report.is_some());
    }

    #[test]
    fn cheap_but_worthless_is_reported_without_a_detour() {
        let mut p = planner();
        let c = LocalPlannerConfig {
            default_label_value: 0.05,
            ..LocalPlannerConfig::default()
        };
        p.cfg = c;
        let d = p.handle_detection(det(1, "cup", 0.3, 900.0, 0.0), &flying(), t(1.0));
        assert_eq!(d.action, LocalAction::Report, "{}", d.rationale);
    }

    #[test]
    fn matching_attribute_raises_the_expected_value() {
        let mut p = planner();
        p.set_subject("A small girl wearing a red hat, yellow shirt");
        let mut red = det(1, "hat", 0.5, 40.0, 0.0);
        red.attributes.insert("colour".into(), "red".into());
        let mut blue = det(2, "hat", 0.5, 40.0, 0.0);
        blue.attributes.insert("colour".into(), "blue".into());
        let (ev_red, m) = p.expected_value(&red);
        let (ev_blue, none) = p.expected_value(&blue);
        assert_eq!(m.as_deref(), Some("colour = red"));
        assert!(none.is_none());
        assert!((ev_red - 1.5 * ev_blue).abs() < 1e-9);
    }

    #[test]
    fn different_objects_make_different_tracks() {
        let mut p = planner();
        let a = p.handle_detection(det(1, "hat", 0.9, 40.0, 0.0), &flying(), t(1.0));
        let b = p.handle_detection(det(2, "hat", 0.9, 140.0, 0.0), &flying(), t(1.0));
        let c = p.handle_detection(det(3, "shoe", 0.9, 40.0, 0.0), &flying(), t(1.0));
        assert_ne!(a.track, b.track);
        assert_ne!(a.track, c.track);
        assert_eq!(p.tracks(), 3);
        assert!(c.report.is_some());
    }

    #[test]
    fn refused_inspection_falls_back_to_the_swarm() {
        let mut p = planner();
        let d = p.handle_detection(det(1, "hat", 0.5, 40.0, 0.0), &flying(), t(1.0));
        let back = p.inspection_refused(d.track.unwrap(), "failsafe").unwrap();
        assert_eq!(back.action, LocalAction::RequestHelp);
        assert!(back.report.is_some());
        assert!(p.poll_timeout().is_none());
    }

    #[test]
    fn track_memory_is_bounded() {
        let c = LocalPlannerConfig {
            max_tracks: 4,
            ..LocalPlannerConfig::default()
        };
        let mut p = LocalPlanner::new(c, "uav-1");
        for i in 0..10 {
            p.handle_detection(
                det(i, "hat", 0.9, 100.0 * i as f64, 0.0),
                &flying(),
                t(i as f64),
            );
        }
        assert_eq!(p.tracks(), 4);
    }
}
