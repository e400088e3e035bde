//! The belief over search strategies (paper Sec. 2).
//!
//! - [`BeliefModel`]: the knowledge base's Bayesian network with exact inference; gives
//!   `P0(s | E0)` (Eq. 1) from the briefing and map facts.
//! - [`Belief`]: the runtime distribution, a sans-IO value. Clue evidence updates it by Eq. 2
//!   with `γ = α` from Eq. 3 ([`alpha`]); strategy coverage by `γ = −β` once past the
//!   threshold; operators boost, reduce or reset (Eq. 1 again); environment changes go through
//!   the network. Every update is kept in the history with its cause, γ, before and after.

pub mod inference;

use std::collections::BTreeMap;

use cairn_kb::network::Network;
use cairn_proto::{
    BeliefSnapshot, ClueId, Daylight, Level, MissionTime, Strategy, StrategyDistribution,
    WeatherCondition,
};
use serde::{Deserialize, Serialize};

use crate::context::MissionContext;
pub use inference::InferenceError;

/// Why the model or an update failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BeliefError {
    #[error("network: {0}")]
    Network(String),
    #[error("network node `{node}` has no state `{state}`")]
    UnknownState { node: String, state: String },
    #[error("network has no node `{0}`")]
    UnknownNode(String),
    #[error(transparent)]
    Inference(#[from] InferenceError),
    #[error("γ = {0} is out of range: Eq. 2 needs γ > −1 and finite")]
    InvalidGamma(f64),
    #[error("coverage {0} is not in [0, 1]")]
    InvalidCoverage(f64),
    #[error("belief config: field `{field}`: {message}")]
    Config {
        field: &'static str,
        message: String,
    },
}

/// Settings of the belief model (TOML section `[belief]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BeliefConfig {
    /// λ of Eq. 3: weight of relevance against confidence, in [0, 1]. Paper: 0.5.
    pub lambda: f64,
    /// μ of Eq. 3: weight of `C_cv` against `C_interp`, in [0, 1]. Paper: 0.5.
    pub mu: f64,
    /// Coverage of a strategy's area below which negative evidence is deferred, in [0, 1).
    /// Paper: 60 %.
    pub coverage_threshold: f64,
    /// Largest β applied for coverage, < 1 so that no strategy's belief reaches zero.
    pub max_beta: f64,
    /// Below this air temperature (°C) the `temperature` node is `cold`.
    pub cold_below_c: f64,
    /// Above this air temperature (°C) the `temperature` node is `hot`.
    pub hot_above_c: f64,
    /// Knowledge-base profile ids mapped to a network `category` state when they differ
    /// (e.g. `child_7_9 = "child_7_12"`). Ids equal to a state need no entry.
    pub category_aliases: BTreeMap<String, String>,
}

impl Default for BeliefConfig {
    fn default() -> Self {
        let aliases = [
            ("child_7_9", "child_7_12"),
            ("child_10_12", "child_7_12"),
            ("child_13_15", "child_7_12"),
            ("autism", "autistic"),
        ];
        BeliefConfig {
            lambda: 0.5,
            mu: 0.5,
            coverage_threshold: 0.6,
            max_beta: 0.95,
            cold_below_c: 5.0,
            hot_above_c: 25.0,
            category_aliases: aliases
                .iter()
                .map(|(a, b)| ((*a).to_owned(), (*b).to_owned()))
                .collect(),
        }
    }
}

impl BeliefConfig {
    pub fn validate(&self) -> Result<(), BeliefError> {
        let unit = |field, v: f64| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(BeliefError::Config {
                    field,
                    message: format!("{v} is not in [0, 1]"),
                })
            }
        };
        unit("lambda", self.lambda)?;
        unit("mu", self.mu)?;
        if !(0.0..1.0).contains(&self.coverage_threshold) {
            return Err(BeliefError::Config {
                field: "coverage_threshold",
                message: format!("{} is not in [0, 1)", self.coverage_threshold),
            });
        }
        if !(self.max_beta > 0.0 && self.max_beta < 1.0) {
            return Err(BeliefError::Config {
                field: "max_beta",
                message: format!("{} is not in (0, 1)", self.max_beta),
            });
        }
        if !(self.cold_below_c.is_finite()
            && self.hot_above_c.is_finite()
            && self.cold_below_c < self.hot_above_c)
        {
            return Err(BeliefError::Config {
                field: "cold_below_c",
                message: format!(
                    "{} must be finite and below hot_above_c ({})",
                    self.cold_below_c, self.hot_above_c
                ),
            });
        }
        Ok(())
    }
}

/// Eq. 3: `α = λ·R + (1 − λ)·(μ·C_cv + (1 − μ)·C_interp)`.
pub fn alpha(relevance: f64, c_cv: f64, c_interp: f64, lambda: f64, mu: f64) -> f64 {
    lambda * relevance + (1.0 - lambda) * (mu * c_cv + (1.0 - mu) * c_interp)
}

/// Eq. 2 for one update: `P_t(s_i) = (1 + γ·δ_i)·P_{t−1}(s_i) / Σ_j (1 + γ·δ_j)·P_{t−1}(s_j)`.
pub fn eq2(prior: &StrategyDistribution, target: Strategy, gamma: f64) -> StrategyDistribution {
    let mut p = prior.to_array();
    let k = target.index();
    let z = 1.0 + gamma * p[k];
    p[k] *= 1.0 + gamma;
    StrategyDistribution::from_array(p.map(|x| x / z))
}

/// Observed network states, node name → state name.
pub type Evidence = BTreeMap<String, String>;

/// The Bayesian network plus how briefings map onto it.
#[derive(Debug, Clone)]
pub struct BeliefModel {
    network: Network,
    config: BeliefConfig,
    strategy_node: usize,
    /// For each of [`Strategy::ALL`], its state index in the strategy node.
    strategy_states: [usize; 5],
}

impl BeliefModel {
    /// The network shipped with the knowledge base.
    pub fn embedded(config: BeliefConfig) -> Result<BeliefModel, BeliefError> {
        let net = Network::embedded().map_err(|e| BeliefError::Network(e.to_string()))?;
        Self::new(net, config)
    }

    pub fn new(network: Network, config: BeliefConfig) -> Result<BeliefModel, BeliefError> {
        config.validate()?;
        let strategy_node = network
            .index_of("strategy")
            .ok_or_else(|| BeliefError::UnknownNode("strategy".into()))?;
        let node = &network.nodes()[strategy_node];
        if node.cardinality() != 5 {
            return Err(BeliefError::Network(format!(
                "node `strategy` must have the 5 strategies as states, has {}",
                node.cardinality()
            )));
        }
        let mut strategy_states = [0; 5];
        for s in Strategy::ALL {
            strategy_states[s.index()] =
                node.state_index(s.as_str())
                    .ok_or_else(|| BeliefError::UnknownState {
                        node: "strategy".into(),
                        state: s.as_str().into(),
                    })?;
        }
        Ok(BeliefModel {
            network,
            config,
            strategy_node,
            strategy_states,
        })
    }

    pub fn network(&self) -> &Network {
        &self.network
    }

    pub fn config(&self) -> &BeliefConfig {
        &self.config
    }

    /// E0 from the mission context: profile category and age, subject facts, weather,
    /// temperature, daylight and the map facts. Unknown values leave nodes unobserved.
    pub fn evidence(&self, ctx: &MissionContext) -> Result<Evidence, BeliefError> {
        let b = &ctx.briefing;
        let mut e = Evidence::new();
        let profile = b.subject.profile.as_str();
        let category = self
            .config
            .category_aliases
            .get(profile)
            .map(String::as_str)
            .unwrap_or(profile);
        if self.has_state("category", category) {
            e.insert("category".into(), category.into());
        } else {
            tracing::warn!(
                profile,
                "profile is not a network category: category left unobserved"
            );
        }
        if let Some(age) = b.subject.age_years {
            let class = match age {
                0..=12 => "child",
                13..=64 => "adult",
                _ => "elderly",
            };
            e.insert("age".into(), class.into());
        }
        let f = &ctx.subject_facts;
        for (node, v) in [
            ("experience", &f.experience),
            ("mobility", &f.mobility),
            ("mental_state", &f.mental_state),
        ] {
            if let Some(v) = v {
                e.insert(node.into(), v.clone());
            }
        }
        e.insert("weather".into(), weather_state(b.weather.condition).into());
        let t = b.weather.temperature_c;
        let temp = if t < self.config.cold_below_c {
            "cold"
        } else if t > self.config.hot_above_c {
            "hot"
        } else {
            "mild"
        };
        e.insert("temperature".into(), temp.into());
        e.insert("daylight".into(), daylight_state(b.daylight).into());
        let m = &ctx.map;
        if let Some(v) = m.terrain {
            e.insert("terrain".into(), word(&v));
        }
        if let Some(v) = m.vegetation {
            e.insert("vegetation".into(), word(&v));
        }
        if let Some(v) = m.water_nearby {
            e.insert("water_nearby".into(), if v { "yes" } else { "no" }.into());
        }
        if let Some(v) = m.trails {
            e.insert("trails".into(), word(&v));
        }
        if let Some(v) = m.structures {
            e.insert("structures".into(), if v { "some" } else { "none" }.into());
        }
        // Every value must name a real state; a typo is an error, not silently ignored.
        self.observations(&e)?;
        Ok(e)
    }

    fn has_state(&self, node: &str, state: &str) -> bool {
        self.network
            .node(node)
            .is_some_and(|n| n.state_index(state).is_some())
    }

    fn observations(&self, e: &Evidence) -> Result<Vec<(usize, usize)>, BeliefError> {
        e.iter()
            .map(|(node, state)| {
                let i = self
                    .network
                    .index_of(node)
                    .ok_or_else(|| BeliefError::UnknownNode(node.clone()))?;
                let s = self.network.nodes()[i].state_index(state).ok_or_else(|| {
                    BeliefError::UnknownState {
                        node: node.clone(),
                        state: state.clone(),
                    }
                })?;
                Ok((i, s))
            })
            .collect()
    }

    /// Eq. 1: `P0(s | E0)` by exact inference.
    pub fn posterior(&self, e: &Evidence) -> Result<StrategyDistribution, BeliefError> {
        let obs = self.observations(e)?;
        let p = inference::posterior(&self.network, self.strategy_node, &obs)?;
        Ok(StrategyDistribution::from_array(
            self.strategy_states.map(|i| p[i]),
        ))
    }

    /// The posterior of any node (for traces and the pgmpy cross-check).
    pub fn node_posterior(&self, node: &str, e: &Evidence) -> Result<Vec<f64>, BeliefError> {
        let q = self
            .network
            .index_of(node)
            .ok_or_else(|| BeliefError::UnknownNode(node.into()))?;
        let obs = self.observations(e)?;
        Ok(inference::posterior(&self.network, q, &obs)?)
    }
}

fn word<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|j| j.as_str().map(str::to_owned))
        .unwrap_or_default()
}

/// The network's `weather` state for a briefing condition.
pub fn weather_state(c: WeatherCondition) -> &'static str {
    match c {
        WeatherCondition::Clear => "clear",
        WeatherCondition::Cloudy | WeatherCondition::Fog => "overcast",
        WeatherCondition::Rain | WeatherCondition::Snow => "precipitation",
        WeatherCondition::Storm => "storm",
    }
}

/// The network's `daylight` state.
pub fn daylight_state(d: Daylight) -> &'static str {
    match d {
        Daylight::Day => "day",
        Daylight::CivilTwilight => "civil_twilight",
        Daylight::Night => "night",
    }
}

/// The clue numbers behind a positive update (Eq. 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClueEvidence {
    pub clue: Option<ClueId>,
    /// Stage 3.
    pub relevance: Level,
    /// `C_cv` as used: stage 1's level, or stage 2's when stage 1 was not High.
    pub c_cv: Level,
    /// Stage 4.
    pub c_interp: Level,
}

/// What caused an update.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum UpdateCause {
    /// Eq. 1 at mission start.
    Initial { evidence: Evidence },
    /// Eq. 2 with γ = α (Eq. 3).
    Clue { evidence: ClueEvidence, alpha: f64 },
    /// Eq. 2 with γ = −β: `coverage` of the strategy's area searched without a find.
    Coverage { coverage: f64, beta: f64 },
    /// Eq. 2 with an operator's γ.
    Operator {
        operator: String,
        note: Option<String>,
    },
    /// Eq. 1 again, on the operator's request.
    Reset { operator: String },
    /// New environment evidence through the network (e.g. sunset).
    Environment { changes: Vec<EnvironmentChange> },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvironmentChange {
    pub node: String,
    pub from: Option<String>,
    pub to: String,
}

/// One entry of the belief history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BeliefUpdate {
    pub revision: u64,
    pub at: MissionTime,
    pub cause: UpdateCause,
    /// The strategy Eq. 2 updated directly (δ_i = 1), if the update was an Eq. 2 update.
    pub strategy: Option<Strategy>,
    pub gamma: Option<f64>,
    pub before: StrategyDistribution,
    pub after: StrategyDistribution,
    pub entropy_before: f64,
    pub entropy_after: f64,
}

/// What [`Belief::record_coverage`] did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum CoverageOutcome {
    /// Below the threshold: no change yet.
    Deferred { coverage: f64, threshold: f64 },
    /// Applied with this γ (negative).
    Applied { gamma: f64 },
    /// Coverage did not grow past what was already applied.
    Unchanged,
}

/// The runtime belief over strategies: a value the GCS shell owns and feeds updates into.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Belief {
    lambda: f64,
    mu: f64,
    coverage_threshold: f64,
    max_beta: f64,
    evidence: Evidence,
    /// `P0(s | E)` for the current environment evidence.
    prior: StrategyDistribution,
    /// Product of the Eq. 2 factors `(1 + γ·δ_i)` since the last reset, scaled to max 1.
    factors: [f64; 5],
    /// β already applied per strategy.
    coverage_applied: [f64; 5],
    current: StrategyDistribution,
    revision: u64,
    history: Vec<BeliefUpdate>,
}

impl Belief {
    /// The belief at mission start: Eq. 1 from E0.
    pub fn initial(
        model: &BeliefModel,
        evidence: Evidence,
        now: MissionTime,
    ) -> Result<Belief, BeliefError> {
        let prior = model.posterior(&evidence)?;
        let c = model.config();
        let mut b = Belief {
            lambda: c.lambda,
            mu: c.mu,
            coverage_threshold: c.coverage_threshold,
            max_beta: c.max_beta,
            evidence: evidence.clone(),
            prior,
            factors: [1.0; 5],
            coverage_applied: [0.0; 5],
            current: prior,
            revision: 0,
            history: Vec::new(),
        };
        let uniform = StrategyDistribution::uniform();
        b.push(
            now,
            UpdateCause::Initial { evidence },
            None,
            None,
            uniform,
            prior,
        );
        Ok(b)
    }

    /// A belief starting from a given distribution (e.g. the paper's Table 2), with no
    /// network evidence; resets need a model and evidence.
    pub fn from_distribution(
        p: StrategyDistribution,
        config: &BeliefConfig,
        now: MissionTime,
    ) -> Result<Belief, BeliefError> {
        config.validate()?;
        p.check_probabilities()
            .map_err(|e| BeliefError::Network(e.to_string()))?;
        let mut b = Belief {
            lambda: config.lambda,
            mu: config.mu,
            coverage_threshold: config.coverage_threshold,
            max_beta: config.max_beta,
            evidence: Evidence::new(),
            prior: p,
            factors: [1.0; 5],
            coverage_applied: [0.0; 5],
            current: p,
            revision: 0,
            history: Vec::new(),
        };
        b.push(
            now,
            UpdateCause::Initial {
                evidence: Evidence::new(),
            },
            None,
            None,
            StrategyDistribution::uniform(),
            p,
        );
        Ok(b)
    }

    pub fn distribution(&self) -> &StrategyDistribution {
        &self.current
    }

    pub fn get(&self, s: Strategy) -> f64 {
        self.current.get(s)
    }

    /// The dominant strategy (highest belief).
    pub fn dominant(&self) -> Strategy {
        self.current.argmax()
    }

    /// Normalised Shannon entropy in [0, 1].
    pub fn entropy(&self) -> f64 {
        self.current.normalized_entropy()
    }

    pub fn evidence(&self) -> &Evidence {
        &self.evidence
    }

    pub fn history(&self) -> &[BeliefUpdate] {
        &self.history
    }

    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// (λ, μ) used for Eq. 3.
    pub fn weights(&self) -> (f64, f64) {
        (self.lambda, self.mu)
    }

    /// Eq. 3 with this belief's λ and μ.
    pub fn alpha(&self, e: &ClueEvidence) -> f64 {
        alpha(
            e.relevance.value(),
            e.c_cv.value(),
            e.c_interp.value(),
            self.lambda,
            self.mu,
        )
    }

    /// The distribution a clue update would give, without applying it (stage 7 looks ahead).
    pub fn prospective(&self, target: Strategy, gamma: f64) -> StrategyDistribution {
        eq2(&self.current, target, gamma)
    }

    pub fn snapshot(&self) -> BeliefSnapshot {
        let cause = self
            .history
            .last()
            .map(|u| describe(&u.cause, u.gamma))
            .unwrap_or_default();
        BeliefSnapshot {
            probabilities: self.current,
            entropy: self.entropy(),
            cause,
            revision: self.revision,
        }
    }

    /// Stage 9: positive clue evidence, Eq. 2 with γ = α (Eq. 3). Returns γ.
    pub fn apply_clue(
        &mut self,
        target: Strategy,
        evidence: ClueEvidence,
        now: MissionTime,
    ) -> Result<f64, BeliefError> {
        let a = self.alpha(&evidence);
        self.apply_eq2(target, a, UpdateCause::Clue { evidence, alpha: a }, now)?;
        Ok(a)
    }

    /// Operator boost (γ > 0) or reduction (−1 < γ < 0) of one strategy, Eq. 2.
    pub fn operator_adjust(
        &mut self,
        target: Strategy,
        gamma: f64,
        operator: &str,
        note: Option<String>,
        now: MissionTime,
    ) -> Result<(), BeliefError> {
        self.apply_eq2(
            target,
            gamma,
            UpdateCause::Operator {
                operator: operator.into(),
                note,
            },
            now,
        )
    }

    /// Negative evidence from coverage (Sec. 2.2): deferred below the threshold, then Eq. 2
    /// with γ = −β. When coverage grows after an update, only the increment is applied so
    /// the total factor on the strategy is `1 − β_latest`.
    pub fn record_coverage(
        &mut self,
        target: Strategy,
        coverage: f64,
        now: MissionTime,
    ) -> Result<CoverageOutcome, BeliefError> {
        if !(0.0..=1.0).contains(&coverage) {
            return Err(BeliefError::InvalidCoverage(coverage));
        }
        if coverage < self.coverage_threshold {
            return Ok(CoverageOutcome::Deferred {
                coverage,
                threshold: self.coverage_threshold,
            });
        }
        let beta = coverage.min(self.max_beta);
        let old = self.coverage_applied[target.index()];
        if beta <= old {
            return Ok(CoverageOutcome::Unchanged);
        }
        // (1 + γ) = (1 − β) / (1 − β_old)
        let gamma = (old - beta) / (1.0 - old);
        self.apply_eq2(target, gamma, UpdateCause::Coverage { coverage, beta }, now)?;
        self.coverage_applied[target.index()] = beta;
        Ok(CoverageOutcome::Applied { gamma })
    }

    /// Environment change during the mission (sunset, rain, a temperature drop): the network
    /// is re-queried with the new evidence and the updates since the last reset are carried
    /// over, i.e. `P_t ∝ P0(s | E') · Π (1 + γ_k·δ_ik)`.
    pub fn update_environment(
        &mut self,
        model: &BeliefModel,
        changes: &[(String, String)],
        now: MissionTime,
    ) -> Result<(), BeliefError> {
        let mut e = self.evidence.clone();
        let mut recorded = Vec::new();
        for (node, state) in changes {
            let from = e.insert(node.clone(), state.clone());
            if from.as_deref() != Some(state.as_str()) {
                recorded.push(EnvironmentChange {
                    node: node.clone(),
                    from,
                    to: state.clone(),
                });
            }
        }
        let prior = model.posterior(&e)?;
        let before = self.current;
        let mut p = prior.to_array();
        for (x, f) in p.iter_mut().zip(self.factors) {
            *x *= f;
        }
        let after = StrategyDistribution::from_array(p)
            .normalized()
            .ok_or_else(|| BeliefError::Network("belief collapsed to zero".into()))?;
        self.evidence = e;
        self.prior = prior;
        self.current = after;
        self.push(
            now,
            UpdateCause::Environment { changes: recorded },
            None,
            None,
            before,
            after,
        );
        Ok(())
    }

    /// Full reset by the operator: Eq. 1 again from the current evidence; past clue,
    /// coverage and operator updates are dropped (they stay in the history).
    pub fn reset(
        &mut self,
        model: &BeliefModel,
        operator: &str,
        now: MissionTime,
    ) -> Result<(), BeliefError> {
        let prior = model.posterior(&self.evidence)?;
        let before = self.current;
        self.prior = prior;
        self.factors = [1.0; 5];
        self.coverage_applied = [0.0; 5];
        self.current = prior;
        self.push(
            now,
            UpdateCause::Reset {
                operator: operator.into(),
            },
            None,
            None,
            before,
            prior,
        );
        Ok(())
    }

    fn apply_eq2(
        &mut self,
        target: Strategy,
        gamma: f64,
        cause: UpdateCause,
        now: MissionTime,
    ) -> Result<(), BeliefError> {
        if !(gamma.is_finite() && gamma > -1.0) {
            return Err(BeliefError::InvalidGamma(gamma));
        }
        let before = self.current;
        let after = eq2(&before, target, gamma);
        let k = target.index();
        self.factors[k] *= 1.0 + gamma;
        let max = self
            .factors
            .iter()
            .copied()
            .fold(f64::MIN_POSITIVE, f64::max);
        for f in &mut self.factors {
            *f /= max;
        }
        self.current = after;
        self.push(now, cause, Some(target), Some(gamma), before, after);
        Ok(())
    }

    fn push(
        &mut self,
        at: MissionTime,
        cause: UpdateCause,
        strategy: Option<Strategy>,
        gamma: Option<f64>,
        before: StrategyDistribution,
        after: StrategyDistribution,
    ) {
        if !self.history.is_empty() {
            self.revision += 1;
        }
        self.history.push(BeliefUpdate {
            revision: self.revision,
            at,
            cause,
            strategy,
            gamma,
            entropy_before: before.normalized_entropy(),
            entropy_after: after.normalized_entropy(),
            before,
            after,
        });
    }
}

fn describe(cause: &UpdateCause, gamma: Option<f64>) -> String {
    let g = gamma.map(|g| format!(" (γ = {g:.2})")).unwrap_or_default();
    match cause {
        UpdateCause::Initial { .. } => "initial belief (Eq. 1)".into(),
        UpdateCause::Clue { evidence, .. } => match &evidence.clue {
            Some(c) => format!("clue {c}{g}"),
            None => format!("clue{g}"),
        },
        UpdateCause::Coverage { coverage, .. } => format!("coverage {:.0} %{g}", coverage * 100.0),
        UpdateCause::Operator { operator, .. } => format!("operator {operator}{g}"),
        UpdateCause::Reset { operator } => format!("reset by {operator} (Eq. 1)"),
        UpdateCause::Environment { changes } => {
            let c: Vec<String> = changes
                .iter()
                .map(|c| format!("{} → {}", c.node, c.to))
                .collect();
            format!("environment: {}", c.join(", "))
        }
    }
}

#[cfg(test)]
mod tests;
