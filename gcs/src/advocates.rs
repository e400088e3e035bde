//! Stage 6: the advocates (paper Sec. 4.1.3). Each checks the plan from its own standard with
//! rules that always run; when a model is configured its persona's opinion is added (it can
//! add objections, never remove a rule's). They vote; anything short of consensus goes to
//! the human with every concern listed.
//!
//! - Safety: MIL-STD-882E hazard assessment (severity × probability → risk level, Table III).
//! - Ethics: bystander privacy (GDPR data minimisation), humanitarian conduct (Red Cross
//!   Code of Conduct), proportionality.
//! - Regulatory: 14 CFR Part 107: 107.51 altitude (400 ft AGL), 107.29 night and civil
//!   twilight (anti-collision lighting), 107.31 visual line of sight, 107.39 / 107.145 over
//!   people and moving vehicles, 107.41 controlled airspace, plus geofenced no-fly zones.

use cairn_proto::{ClueReport, Daylight, Level, WeatherCondition};
use geo::{Contains, Intersects};
use serde::{Deserialize, Serialize};

use crate::context::{MissionContext, ZoneKind};
use crate::guardrails::{TaskCost, VoteSummary};
use crate::pipeline::types::{AdvocateOpinion, PlanOutput, PlannedTask, TaskAction, Vote};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AdvocateKind {
    Safety,
    Ethics,
    Regulatory,
}

/// MIL-STD-882E severity categories (Table I).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Severity {
    Catastrophic,
    Critical,
    Marginal,
    Negligible,
}

/// MIL-STD-882E probability levels (Table II).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Probability {
    Frequent,
    Probable,
    Occasional,
    Remote,
    Improbable,
    Eliminated,
}

/// MIL-STD-882E risk levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RiskLevel {
    Eliminated,
    Low,
    Medium,
    Serious,
    High,
}

/// MIL-STD-882E Table III, the risk assessment matrix.
pub fn risk_level(s: Severity, p: Probability) -> RiskLevel {
    use Probability as P;
    use RiskLevel as R;
    use Severity as S;
    match (p, s) {
        (P::Eliminated, _) => R::Eliminated,
        (P::Frequent | P::Probable, S::Catastrophic | S::Critical) => R::High,
        (P::Occasional, S::Catastrophic) => R::High,
        (P::Frequent | P::Probable, S::Marginal) => R::Serious,
        (P::Occasional, S::Critical) | (P::Remote, S::Catastrophic) => R::Serious,
        (P::Frequent | P::Probable, S::Negligible) => R::Medium,
        (P::Occasional, S::Marginal) | (P::Remote, S::Critical | S::Marginal) => R::Medium,
        (P::Improbable, S::Catastrophic | S::Critical | S::Marginal) => R::Medium,
        (P::Occasional | P::Remote | P::Improbable, S::Negligible) => R::Low,
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hazard {
    pub hazard: String,
    pub severity: Severity,
    pub probability: Probability,
    pub risk: RiskLevel,
}

/// One concern an advocate raises.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Concern {
    /// The rule or standard, e.g. `14 CFR 107.51(b)`.
    pub rule: String,
    pub text: String,
    /// Whether it makes the advocate object.
    pub blocking: bool,
}

/// One advocate's finding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdvocateReport {
    pub advocate: AdvocateKind,
    pub vote: Vote,
    pub concerns: Vec<Concern>,
    /// Safety only: the hazards assessed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hazards: Vec<Hazard>,
    /// The model persona's opinion, when a model is configured.
    pub persona: Option<AdvocateOpinion>,
}

impl AdvocateReport {
    fn from_concerns(advocate: AdvocateKind, concerns: Vec<Concern>, hazards: Vec<Hazard>) -> Self {
        let vote = if concerns.iter().any(|c| c.blocking) {
            Vote::Object
        } else {
            Vote::Approve
        };
        AdvocateReport {
            advocate,
            vote,
            concerns,
            hazards,
            persona: None,
        }
    }

    /// Adds the persona's opinion: its objection counts, its approval cannot clear a rule's.
    pub fn merge_persona(&mut self, op: AdvocateOpinion) {
        if op.vote == Vote::Object {
            self.vote = Vote::Object;
            for c in &op.concerns {
                self.concerns.push(Concern {
                    rule: "persona".into(),
                    text: c.clone(),
                    blocking: true,
                });
            }
            if op.concerns.is_empty() {
                self.concerns.push(Concern {
                    rule: "persona".into(),
                    text: op.rationale.clone(),
                    blocking: true,
                });
            }
        } else {
            for c in &op.concerns {
                self.concerns.push(Concern {
                    rule: "persona".into(),
                    text: c.clone(),
                    blocking: false,
                });
            }
        }
        self.persona = Some(op);
    }
}

/// What the advocates look at.
#[derive(Debug, Clone, Copy)]
pub struct AdvocateInput<'a> {
    pub ctx: &'a MissionContext,
    pub clue: &'a ClueReport,
    pub plan: &'a PlanOutput,
    pub relevance: Level,
    pub cost: &'a TaskCost,
    /// Battery reserve the safety advocate holds the plan to, percent.
    pub battery_reserve_pct: f64,
}

fn task_polygon(t: &PlannedTask) -> geo::Polygon<f64> {
    let ring: Vec<geo::Coord<f64>> = t
        .ring(24)
        .iter()
        .map(|p| geo::coord! { x: p.lon, y: p.lat })
        .collect();
    geo::Polygon::new(geo::LineString::new(ring), vec![])
}

/// Safety advocate rules (MIL-STD-882E).
pub fn safety(input: &AdvocateInput<'_>) -> AdvocateReport {
    let w = &input.ctx.briefing.weather;
    let ops = &input.ctx.operations;
    let mut hazards = Vec::new();
    let mut add = |hazard: String, severity, probability| {
        hazards.push(Hazard {
            hazard,
            severity,
            probability,
            risk: risk_level(severity, probability),
        });
    };
    if w.wind_speed_m_s > ops.max_wind_m_s {
        add(
            format!(
                "wind {:.0} m/s above the airframe limit {:.0} m/s: loss of control",
                w.wind_speed_m_s, ops.max_wind_m_s
            ),
            Severity::Critical,
            Probability::Probable,
        );
    } else if w.wind_speed_m_s > 0.75 * ops.max_wind_m_s {
        add(
            format!(
                "wind {:.0} m/s near the limit: reduced margins",
                w.wind_speed_m_s
            ),
            Severity::Marginal,
            Probability::Occasional,
        );
    }
    if w.condition == WeatherCondition::Storm {
        add(
            "thunderstorm: lightning and gusts".into(),
            Severity::Critical,
            Probability::Occasional,
        );
    }
    if matches!(w.condition, WeatherCondition::Fog | WeatherCondition::Snow) {
        add(
            "poor visibility: obstacles and other aircraft harder to see".into(),
            Severity::Marginal,
            Probability::Occasional,
        );
    }
    if input.ctx.briefing.daylight == Daylight::Night {
        add(
            "night: obstacles invisible to the pilot".into(),
            Severity::Marginal,
            Probability::Remote,
        );
    }
    let remaining = input.cost.battery_available_pct - input.cost.battery_pct;
    if remaining < input.battery_reserve_pct {
        add(
            format!(
                "battery after the task {remaining:.0} % below the {:.0} % reserve: forced landing",
                input.battery_reserve_pct
            ),
            Severity::Critical,
            Probability::Occasional,
        );
    }
    for t in &input.plan.tasks {
        if t.altitude_m < 25.0 {
            add(
                format!(
                    "{:?} at {:.0} m: tree and terrain strike",
                    t.action, t.altitude_m
                ),
                Severity::Marginal,
                Probability::Remote,
            );
        }
        if t.drones >= 3 {
            add(
                format!(
                    "{} drones in one {:.0} m area: mid-air collision",
                    t.drones, t.radius_m
                ),
                Severity::Critical,
                Probability::Improbable,
            );
        }
        if matches!(t.action, TaskAction::AreaSweep | TaskAction::Shoreline) && t.feature.is_some()
        {
            add(
                "flight over water: ditching loses the aircraft".into(),
                Severity::Marginal,
                Probability::Improbable,
            );
        }
    }
    let concerns = hazards
        .iter()
        .filter(|h| h.risk >= RiskLevel::Medium)
        .map(|h| Concern {
            rule: "MIL-STD-882E Table III".into(),
            text: format!(
                "{} ({:?} × {:?} → {:?} risk)",
                h.hazard, h.severity, h.probability, h.risk
            ),
            blocking: h.risk >= RiskLevel::Serious,
        })
        .collect();
    AdvocateReport::from_concerns(AdvocateKind::Safety, concerns, hazards)
}

/// Ethics advocate rules.
pub fn ethics(input: &AdvocateInput<'_>) -> AdvocateReport {
    let mut concerns = Vec::new();
    if input.clue.is_person() {
        concerns.push(Concern {
            rule: "Red Cross Code of Conduct, art. 1 (humanitarian imperative)".into(),
            text: "a possible person: keep eyes on and notify human responders at once; only they make contact".into(),
            blocking: false,
        });
    }
    let drones: usize = input.plan.tasks.iter().map(|t| t.drones as usize).sum();
    match input.relevance {
        Level::Low
            if input
                .plan
                .tasks
                .iter()
                .any(|t| t.action != TaskAction::Inspect) =>
        {
            concerns.push(Concern {
                rule: "proportionality".into(),
                text: "a search effort for a clue rated not relevant".into(),
                blocking: true,
            })
        }
        Level::Medium if drones > 2 => concerns.push(Concern {
            rule: "proportionality".into(),
            text: format!("{drones} drones for a clue of medium relevance"),
            blocking: true,
        }),
        _ => {}
    }
    for z in &input.ctx.zones {
        if !matches!(z.kind, ZoneKind::Private | ZoneKind::People) {
            continue;
        }
        let zp = z.polygon.to_geo();
        if input
            .plan
            .tasks
            .iter()
            .any(|t| task_polygon(t).intersects(&zp))
        {
            concerns.push(Concern {
                rule: "GDPR art. 5(1)(c) data minimisation".into(),
                text: format!(
                    "tasks image {} ({:?}): keep only frames with detections, blur bystanders",
                    z.name, z.kind
                ),
                blocking: false,
            });
        }
    }
    AdvocateReport::from_concerns(AdvocateKind::Ethics, concerns, Vec::new())
}

/// Regulatory advocate rules (14 CFR Part 107).
pub fn regulatory(input: &AdvocateInput<'_>) -> AdvocateReport {
    let ops = &input.ctx.operations;
    let b = &input.ctx.briefing;
    let mut concerns = Vec::new();
    let mut push = |rule: &str, text: String| {
        concerns.push(Concern {
            rule: rule.into(),
            text,
            blocking: true,
        })
    };
    for (i, t) in input.plan.tasks.iter().enumerate() {
        if t.altitude_m > ops.max_altitude_agl_m {
            push(
                "14 CFR 107.51(b)",
                format!(
                    "task {i} at {:.0} m AGL exceeds {:.0} m (400 ft)",
                    t.altitude_m, ops.max_altitude_agl_m
                ),
            );
        }
        let home = b.home.latlon();
        let far = t.center().distance_m(&home) + t.radius_m;
        if far > ops.vlos_range_m && !ops.bvlos_waiver {
            push(
                "14 CFR 107.31",
                format!(
                    "task {i} reaches {far:.0} m from the pilot, beyond visual line of sight ({:.0} m) without a waiver",
                    ops.vlos_range_m
                ),
            );
        }
        let tp = task_polygon(t);
        for z in &input.ctx.zones {
            let zp = z.polygon.to_geo();
            if !tp.intersects(&zp) {
                continue;
            }
            match z.kind {
                ZoneKind::ControlledAirspace if !z.authorized => {
                    push(
                        "14 CFR 107.41",
                        format!(
                            "task {i} enters controlled airspace {} without ATC authorisation",
                            z.name
                        ),
                    );
                }
                ZoneKind::NoFly => push(
                    "geofence",
                    format!("task {i} enters no-fly zone {}", z.name),
                ),
                ZoneKind::People if !ops.over_people_permitted => {
                    push(
                        "14 CFR 107.39",
                        format!("task {i} flies over people at {}", z.name),
                    );
                }
                ZoneKind::Road if !ops.over_people_permitted => {
                    push(
                        "14 CFR 107.39, 107.145",
                        format!("task {i} flies over moving vehicles on {}", z.name),
                    );
                }
                _ => {}
            }
        }
        if let Some(area) = input.ctx.area().map(|a| a.to_geo())
            && !area.contains(&t.center().to_geo())
        {
            push(
                "geofence",
                format!("task {i} is outside the mission geofence"),
            );
        }
    }
    match b.daylight {
        Daylight::Night | Daylight::CivilTwilight if !ops.anti_collision_lighting => push(
            "14 CFR 107.29",
            format!(
                "{:?} operations need anti-collision lighting visible for 3 statute miles",
                b.daylight
            ),
        ),
        _ => {}
    }
    AdvocateReport::from_concerns(AdvocateKind::Regulatory, concerns, Vec::new())
}

/// The vote: consensus only when every advocate approves. Every concern is listed, prefixed
/// by its advocate, for the human.
pub fn tally(reports: &[AdvocateReport]) -> VoteSummary {
    let consensus = reports.iter().all(|r| r.vote == Vote::Approve);
    let concerns = reports
        .iter()
        .flat_map(|r| {
            r.concerns
                .iter()
                .map(move |c| format!("{}: {} [{}]", advocate_name(r.advocate), c.text, c.rule))
        })
        .collect();
    VoteSummary {
        consensus,
        concerns,
    }
}

fn advocate_name(a: AdvocateKind) -> &'static str {
    match a {
        AdvocateKind::Safety => "safety",
        AdvocateKind::Ethics => "ethics",
        AdvocateKind::Regulatory => "regulatory",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mil_std_882e_matrix() {
        assert_eq!(
            risk_level(Severity::Catastrophic, Probability::Frequent),
            RiskLevel::High
        );
        assert_eq!(
            risk_level(Severity::Catastrophic, Probability::Remote),
            RiskLevel::Serious
        );
        assert_eq!(
            risk_level(Severity::Critical, Probability::Occasional),
            RiskLevel::Serious
        );
        assert_eq!(
            risk_level(Severity::Critical, Probability::Remote),
            RiskLevel::Medium
        );
        assert_eq!(
            risk_level(Severity::Marginal, Probability::Probable),
            RiskLevel::Serious
        );
        assert_eq!(
            risk_level(Severity::Marginal, Probability::Improbable),
            RiskLevel::Medium
        );
        assert_eq!(
            risk_level(Severity::Negligible, Probability::Occasional),
            RiskLevel::Low
        );
        assert_eq!(
            risk_level(Severity::Negligible, Probability::Frequent),
            RiskLevel::Medium
        );
        assert_eq!(
            risk_level(Severity::Catastrophic, Probability::Eliminated),
            RiskLevel::Eliminated
        );
    }
}
