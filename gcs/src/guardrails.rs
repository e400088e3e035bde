//! Stage 7: the decision-time cognitive guardrails (paper Sec. 4.1).
//!
//! - Belief entropy (Table 2): with low entropy the swarm may act within the dominant
//!   strategy or switch into it; switching away from it, or between less dominant ones,
//!   needs the human. With high entropy it may adapt among the strategies within
//!   [`GuardrailConfig::adapt_delta`] of the top one, and must notify the human; the others
//!   need the human.
//! - Cost-benefit: a task runs autonomously only when its expected value outweighs its cost;
//!   otherwise it is queued for the human and the Global Planner.
//!
//! Pure functions over numbers; [`decide`] combines them with the advocates' vote into a
//! [`Decision`].

use cairn_proto::{Level, Strategy, StrategyDistribution};
use serde::{Deserialize, Serialize};

/// Guardrail settings (TOML section `[guardrails]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardrailConfig {
    /// Normalised Shannon entropy (0..1) below which one strategy dominates. Table 2a
    /// (0.65 / 0.12 / 0.10 / 0.08 / 0.05) has 0.69, Table 2b 0.99; default 0.9.
    pub low_entropy_threshold: f64,
    /// With high entropy, strategies within this probability of the top one may be adopted
    /// autonomously (with a notification). Default 0.05.
    pub adapt_delta: f64,
    /// What a find is worth, in search minutes: the scale of a task's expected value
    /// (default 120: a confirmed clue saves about two hours of search; our judgement).
    pub value_of_find_minutes: f64,
    /// Largest cost / expected-value ratio executed without the human. Default 1.
    pub max_cost_ratio: f64,
    /// Longest task (flight minutes plus abandoned work) executed without the human.
    pub max_autonomous_minutes: f64,
    /// Battery a drone must keep after the task, percent.
    pub battery_reserve_pct: f64,
}

impl Default for GuardrailConfig {
    fn default() -> Self {
        GuardrailConfig {
            low_entropy_threshold: 0.9,
            adapt_delta: 0.05,
            value_of_find_minutes: 120.0,
            max_cost_ratio: 1.0,
            max_autonomous_minutes: 20.0,
            battery_reserve_pct: 25.0,
        }
    }
}

/// A `[pipeline.guardrails]` value out of range, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("guardrails config: field `{field}`: {value} is out of range")]
pub struct GuardrailConfigError {
    pub field: &'static str,
    pub value: f64,
}

impl GuardrailConfig {
    pub fn validate(&self) -> Result<(), GuardrailConfigError> {
        let check = |field: &'static str, value: f64, ok: bool| {
            if ok {
                Ok(())
            } else {
                Err(GuardrailConfigError { field, value })
            }
        };
        check(
            "low_entropy_threshold",
            self.low_entropy_threshold,
            (0.0..=1.0).contains(&self.low_entropy_threshold),
        )?;
        check(
            "adapt_delta",
            self.adapt_delta,
            (0.0..=1.0).contains(&self.adapt_delta),
        )?;
        check(
            "value_of_find_minutes",
            self.value_of_find_minutes,
            self.value_of_find_minutes.is_finite() && self.value_of_find_minutes > 0.0,
        )?;
        check(
            "max_cost_ratio",
            self.max_cost_ratio,
            self.max_cost_ratio.is_finite() && self.max_cost_ratio > 0.0,
        )?;
        check(
            "max_autonomous_minutes",
            self.max_autonomous_minutes,
            self.max_autonomous_minutes.is_finite() && self.max_autonomous_minutes >= 0.0,
        )?;
        check(
            "battery_reserve_pct",
            self.battery_reserve_pct,
            (0.0..100.0).contains(&self.battery_reserve_pct),
        )
    }
}

/// How much autonomy a guardrail allows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Autonomy {
    Autonomous,
    /// Autonomous, and the operator is told.
    Notify,
    HumanRequired,
}

/// The belief-entropy guardrail's finding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EntropyCheck {
    pub entropy: f64,
    pub low_entropy: bool,
    pub dominant: Strategy,
    /// Strategies the swarm may move into on its own.
    pub autonomous_strategies: Vec<Strategy>,
    pub autonomy: Autonomy,
    pub rationale: String,
}

/// Table 2: may the swarm move from `active` to `proposed` under `belief` on its own?
pub fn entropy_guardrail(
    belief: &StrategyDistribution,
    active: Strategy,
    proposed: Strategy,
    cfg: &GuardrailConfig,
) -> EntropyCheck {
    let entropy = belief.normalized_entropy();
    let dominant = belief.argmax();
    let low = entropy < cfg.low_entropy_threshold;
    let top = belief.get(dominant);
    let autonomous_strategies: Vec<Strategy> = if low {
        vec![dominant]
    } else {
        Strategy::ALL
            .into_iter()
            .filter(|s| top - belief.get(*s) <= cfg.adapt_delta + 1e-12)
            .collect()
    };
    // Acting within the strategy being executed is not a switch (Table 2 governs switches).
    // Under low entropy a non-dominant active strategy can only have been chosen by the
    // operator, so work within it stays autonomous.
    let (autonomy, rationale) = if proposed == active {
        let why = if proposed == dominant {
            "the dominant strategy".to_owned()
        } else {
            format!("chosen over the dominant {dominant} ({top:.2})")
        };
        (
            Autonomy::Autonomous,
            format!("acting within the current strategy {proposed} ({why}); no strategy switch"),
        )
    } else if low {
        if proposed == dominant {
            (
                Autonomy::Notify,
                format!(
                    "entropy {entropy:.2} is low and {proposed} dominates ({top:.2}): switching into the dominant strategy is autonomous"
                ),
            )
        } else {
            (
                Autonomy::HumanRequired,
                format!(
                    "entropy {entropy:.2} is low and {dominant} dominates ({top:.2}); switching from {active} to the less dominant {proposed} ({:.2}) needs the human",
                    belief.get(proposed)
                ),
            )
        }
    } else if autonomous_strategies.contains(&proposed) {
        (
            Autonomy::Notify,
            format!(
                "entropy {entropy:.2} is high; {proposed} ({:.2}) is within {:.2} of the top ({top:.2}): adapting autonomously, operator notified",
                belief.get(proposed),
                cfg.adapt_delta
            ),
        )
    } else {
        (
            Autonomy::HumanRequired,
            format!(
                "entropy {entropy:.2} is high and {proposed} ({:.2}) is more than {:.2} below the top ({top:.2}): needs the human",
                belief.get(proposed),
                cfg.adapt_delta
            ),
        )
    };
    EntropyCheck {
        entropy,
        low_entropy: low,
        dominant,
        autonomous_strategies,
        autonomy,
        rationale,
    }
}

/// What a plan costs (stage 5's tasks, estimated by the pipeline from their geometry).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TaskCost {
    /// Flight minutes of the tasks, summed over drones.
    pub flight_minutes: f64,
    /// Minutes of planned search work the drones give up to do it.
    pub abandoned_minutes: f64,
    /// Battery the most loaded drone needs, percent.
    pub battery_pct: f64,
    /// Battery that drone has now, percent.
    pub battery_available_pct: f64,
}

/// The cost-benefit guardrail's finding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CostBenefit {
    /// `value_of_find_minutes × α × P'(s)`: the find's worth scaled by the evidence strength
    /// (Eq. 3) and the belief in the strategy the task serves.
    pub expected_value_minutes: f64,
    /// Flight minutes plus abandoned work.
    pub cost_minutes: f64,
    pub ratio: f64,
    pub battery_ok: bool,
    pub autonomous: bool,
    pub rationale: String,
}

/// Cost-benefit guardrail (Sec. 4.1.2).
pub fn cost_benefit(
    alpha: f64,
    belief_in_strategy: f64,
    cost: &TaskCost,
    cfg: &GuardrailConfig,
) -> CostBenefit {
    let ev = cfg.value_of_find_minutes * alpha * belief_in_strategy;
    let c = cost.flight_minutes + cost.abandoned_minutes;
    let ratio = if ev > 0.0 { c / ev } else { f64::INFINITY };
    let battery_ok = cost.battery_available_pct - cost.battery_pct >= cfg.battery_reserve_pct;
    let autonomous = battery_ok && ratio <= cfg.max_cost_ratio && c <= cfg.max_autonomous_minutes;
    let rationale = if !battery_ok {
        format!(
            "needs {:.0} % battery with {:.0} % available and a {:.0} % reserve: queue for another drone",
            cost.battery_pct, cost.battery_available_pct, cfg.battery_reserve_pct
        )
    } else if autonomous {
        format!(
            "cost {c:.1} min against expected value {ev:.1} min (ratio {ratio:.2} ≤ {:.2}): worth doing now",
            cfg.max_cost_ratio
        )
    } else if c > cfg.max_autonomous_minutes {
        format!(
            "cost {c:.1} min exceeds the {:.0} min autonomous limit: queue for the human and the Global Planner",
            cfg.max_autonomous_minutes
        )
    } else {
        format!(
            "cost {c:.1} min against expected value {ev:.1} min (ratio {ratio:.2} > {:.2}): queue for the human and the Global Planner",
            cfg.max_cost_ratio
        )
    };
    CostBenefit {
        expected_value_minutes: ev,
        cost_minutes: c,
        ratio,
        battery_ok,
        autonomous,
        rationale,
    }
}

/// Stage 7's output (the paper's do nothing / adapt / ask the swarm / defer to the human).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DecisionKind {
    /// Not relevant: nothing to do, no belief update.
    Ignore,
    /// Execute autonomously.
    Act,
    /// Execute autonomously and tell the operator.
    ActAndNotify,
    /// Wait for the operator (stage 8).
    AskHuman,
    /// Store the tasks for the human and the Global Planner.
    Queue,
}

/// The numbers behind a decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecisionNumbers {
    pub relevance: Level,
    pub alpha: f64,
    pub proposed: Strategy,
    pub active: Strategy,
    pub belief_before: StrategyDistribution,
    /// The belief if the clue is accepted (Eq. 2 with γ = α), what the entropy check uses.
    pub belief_after: StrategyDistribution,
    pub entropy: Option<EntropyCheck>,
    pub cost_benefit: Option<CostBenefit>,
}

/// Stage 7's decision with its rationale, the KB entries cited and the numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    pub kind: DecisionKind,
    pub rationale: Vec<String>,
    /// Guidance entry ids the reasoning cited.
    pub cited: Vec<String>,
    /// Concerns the human must see (advocates, entropy, cost).
    pub concerns: Vec<String>,
    pub numbers: DecisionNumbers,
}

/// The advocates' vote as stage 7 sees it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VoteSummary {
    /// All advocates approve.
    pub consensus: bool,
    pub concerns: Vec<String>,
}

/// Everything [`decide`] weighs.
#[derive(Debug, Clone)]
pub struct AutonomyInput<'a> {
    pub relevance: Level,
    pub alpha: f64,
    pub proposed: Strategy,
    pub active: Strategy,
    pub belief: &'a StrategyDistribution,
    /// Whether accepting the clue updates the belief now (false for verify-first inspections).
    pub updates_belief: bool,
    pub cost: TaskCost,
    pub votes: VoteSummary,
    /// The operator must be told whatever the swarm does (e.g. a possible sighting).
    pub must_notify: bool,
    pub cited: Vec<String>,
}

/// Combines the guardrails. Precedence: irrelevant → Ignore; advocates without consensus →
/// AskHuman; entropy needs the human → AskHuman; cost over threshold → Queue; otherwise Act
/// (ActAndNotify when the strategy changes or entropy is high).
pub fn decide(input: &AutonomyInput<'_>, cfg: &GuardrailConfig) -> Decision {
    let after = if input.updates_belief {
        crate::belief::eq2(input.belief, input.proposed, input.alpha)
    } else {
        *input.belief
    };
    let mut numbers = DecisionNumbers {
        relevance: input.relevance,
        alpha: input.alpha,
        proposed: input.proposed,
        active: input.active,
        belief_before: *input.belief,
        belief_after: after,
        entropy: None,
        cost_benefit: None,
    };
    let mut rationale = Vec::new();
    let mut concerns = Vec::new();
    if input.relevance == Level::Low {
        rationale.push(
            "relevance is low: the clue is not acted on and the belief is not updated".into(),
        );
        return Decision {
            kind: DecisionKind::Ignore,
            rationale,
            cited: input.cited.clone(),
            concerns,
            numbers,
        };
    }
    // Table 2 reads the current belief, before this clue's own update: the action must align
    // with what the swarm believed, so a clue cannot authorise its own strategy switch.
    let ent = entropy_guardrail(input.belief, input.active, input.proposed, cfg);
    rationale.push(ent.rationale.clone());
    let cb = cost_benefit(input.alpha, after.get(input.proposed), &input.cost, cfg);
    rationale.push(cb.rationale.clone());
    let kind = if !input.votes.consensus {
        concerns.extend(input.votes.concerns.iter().cloned());
        rationale.push(
            "the advocates did not reach consensus: escalated to the human with each concern"
                .into(),
        );
        DecisionKind::AskHuman
    } else if ent.autonomy == Autonomy::HumanRequired {
        concerns.push(ent.rationale.clone());
        if !cb.autonomous {
            concerns.push(cb.rationale.clone());
        }
        DecisionKind::AskHuman
    } else if !cb.autonomous {
        concerns.push(cb.rationale.clone());
        DecisionKind::Queue
    } else if ent.autonomy == Autonomy::Notify || input.must_notify {
        DecisionKind::ActAndNotify
    } else {
        DecisionKind::Act
    };
    if input.votes.consensus {
        // Approving advocates' notes still travel with the decision.
        concerns.extend(input.votes.concerns.iter().cloned());
    }
    numbers.entropy = Some(ent);
    numbers.cost_benefit = Some(cb);
    Decision {
        kind,
        rationale,
        cited: input.cited.clone(),
        concerns,
        numbers,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table_2a() -> StrategyDistribution {
        // trail, shelter, waterways, contour, region
        StrategyDistribution::from_array([0.10, 0.08, 0.12, 0.05, 0.65])
    }

    fn table_2b() -> StrategyDistribution {
        StrategyDistribution::from_array([0.22, 0.21, 0.22, 0.12, 0.23])
    }

    #[test]
    fn table_2a_low_entropy_region_dominates() {
        let cfg = GuardrailConfig::default();
        let b = table_2a();
        let c = entropy_guardrail(&b, Strategy::Region, Strategy::Region, &cfg);
        assert!(c.low_entropy, "entropy {}", c.entropy);
        assert_eq!(c.dominant, Strategy::Region);
        assert_eq!(c.autonomy, Autonomy::Autonomous);
        // The backpack example: switching to Trail Search needs human confirmation.
        assert_eq!(
            entropy_guardrail(&b, Strategy::Region, Strategy::Trail, &cfg).autonomy,
            Autonomy::HumanRequired
        );
        // Every switch away from the dominant strategy, or between the others, needs the human.
        for to in [
            Strategy::Trail,
            Strategy::Shelter,
            Strategy::Waterways,
            Strategy::Contour,
        ] {
            assert_eq!(
                entropy_guardrail(&b, Strategy::Region, to, &cfg).autonomy,
                Autonomy::HumanRequired,
                "{to}"
            );
            if to != Strategy::Trail {
                assert_eq!(
                    entropy_guardrail(&b, Strategy::Trail, to, &cfg).autonomy,
                    Autonomy::HumanRequired,
                    "{to}"
                );
            }
        }
        // Work within a non-dominant strategy the operator chose is not a switch.
        assert_eq!(
            entropy_guardrail(&b, Strategy::Trail, Strategy::Trail, &cfg).autonomy,
            Autonomy::Autonomous
        );
        // Switching into the dominant strategy from a less dominant one is allowed.
        assert_eq!(
            entropy_guardrail(&b, Strategy::Trail, Strategy::Region, &cfg).autonomy,
            Autonomy::Notify
        );
    }

    #[test]
    fn table_2b_high_entropy_adapts_within_delta_except_contour() {
        let cfg = GuardrailConfig::default();
        let b = table_2b();
        let c = entropy_guardrail(&b, Strategy::Region, Strategy::Region, &cfg);
        assert!(!c.low_entropy, "entropy {}", c.entropy);
        assert_eq!(
            c.autonomous_strategies,
            [
                Strategy::Trail,
                Strategy::Shelter,
                Strategy::Waterways,
                Strategy::Region
            ]
        );
        for to in [Strategy::Trail, Strategy::Shelter, Strategy::Waterways] {
            assert_eq!(
                entropy_guardrail(&b, Strategy::Region, to, &cfg).autonomy,
                Autonomy::Notify,
                "{to}"
            );
        }
        assert_eq!(
            entropy_guardrail(&b, Strategy::Region, Strategy::Contour, &cfg).autonomy,
            Autonomy::HumanRequired
        );
        // A tighter delta narrows the set: shelter (0.21) is 0.02 below the top.
        let tight = GuardrailConfig {
            adapt_delta: 0.015,
            ..cfg
        };
        assert_eq!(
            entropy_guardrail(&b, Strategy::Region, Strategy::Shelter, &tight).autonomy,
            Autonomy::HumanRequired
        );
        assert_eq!(
            entropy_guardrail(&b, Strategy::Region, Strategy::Trail, &tight).autonomy,
            Autonomy::Notify
        );
    }

    #[test]
    fn cost_benefit_cheap_inspection_is_autonomous_and_a_long_one_is_queued() {
        let cfg = GuardrailConfig::default();
        // Red cloth in a tree: α = 0.4 (all Medium), region belief 0.55, 10 min inspection.
        let cheap = TaskCost {
            flight_minutes: 10.0,
            abandoned_minutes: 0.0,
            battery_pct: 25.0,
            battery_available_pct: 80.0,
        };
        let cb = cost_benefit(0.4, 0.55, &cheap, &cfg);
        assert!(cb.autonomous, "{cb:?}");
        assert!((cb.expected_value_minutes - 120.0 * 0.4 * 0.55).abs() < 1e-12);
        let long = TaskCost {
            flight_minutes: 18.0,
            abandoned_minutes: 12.0,
            ..cheap
        };
        assert!(!cost_benefit(0.4, 0.55, &long, &cfg).autonomous);
        let flat = TaskCost {
            battery_available_pct: 45.0,
            ..cheap
        };
        let cb = cost_benefit(0.4, 0.55, &flat, &cfg);
        assert!(!cb.battery_ok && !cb.autonomous);
        // A weak clue does not justify even a cheap detour.
        assert!(!cost_benefit(0.1, 0.1, &cheap, &cfg).autonomous);
    }

    #[test]
    fn decide_applies_the_precedence() {
        let cfg = GuardrailConfig::default();
        let b = table_2a();
        let cheap = TaskCost {
            flight_minutes: 5.0,
            abandoned_minutes: 0.0,
            battery_pct: 10.0,
            battery_available_pct: 90.0,
        };
        let base = AutonomyInput {
            relevance: Level::High,
            alpha: 0.8,
            proposed: Strategy::Region,
            active: Strategy::Region,
            belief: &b,
            updates_belief: true,
            cost: cheap,
            votes: VoteSummary {
                consensus: true,
                concerns: vec![],
            },
            must_notify: false,
            cited: vec!["tactics/x".into()],
        };
        assert_eq!(decide(&base, &cfg).kind, DecisionKind::Act);
        assert_eq!(
            decide(
                &AutonomyInput {
                    must_notify: true,
                    ..base.clone()
                },
                &cfg
            )
            .kind,
            DecisionKind::ActAndNotify
        );
        let low = AutonomyInput {
            relevance: Level::Low,
            ..base.clone()
        };
        assert_eq!(decide(&low, &cfg).kind, DecisionKind::Ignore);
        let split = AutonomyInput {
            votes: VoteSummary {
                consensus: false,
                concerns: vec!["regulatory: airspace".into()],
            },
            ..base.clone()
        };
        let d = decide(&split, &cfg);
        assert_eq!(d.kind, DecisionKind::AskHuman);
        assert_eq!(d.concerns, ["regulatory: airspace"]);
        let switch = AutonomyInput {
            proposed: Strategy::Trail,
            ..base.clone()
        };
        assert_eq!(decide(&switch, &cfg).kind, DecisionKind::AskHuman);
        let costly = AutonomyInput {
            cost: TaskCost {
                flight_minutes: 40.0,
                ..cheap
            },
            ..base.clone()
        };
        assert_eq!(decide(&costly, &cfg).kind, DecisionKind::Queue);
        let d = decide(&base, &cfg);
        assert_eq!(d.cited, ["tactics/x"]);
        assert!(d.numbers.belief_after.region > b.region);
    }

    #[test]
    fn config_validation_names_the_field() {
        let bad = GuardrailConfig {
            adapt_delta: 2.0,
            ..GuardrailConfig::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("`adapt_delta`")
        );
        GuardrailConfig::default().validate().unwrap();
    }
}
