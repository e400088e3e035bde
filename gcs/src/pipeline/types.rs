//! Typed outputs of stages 2-6, each with a JSON schema (`schemars`) sent to the model and a
//! validation the pipeline applies to every answer, model or not.

use cairn_kb::{KnowledgeBase, Stage};
use cairn_proto::{GeoPolygon, LatLon, Level, Strategy};
use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// Schema mirror of [`Level`] (the proto type carries no schema).
#[derive(JsonSchema)]
#[serde(rename_all = "snake_case")]
#[allow(dead_code)]
enum LevelSchema {
    Low,
    Medium,
    High,
}

/// Schema mirror of [`Strategy`].
#[derive(JsonSchema)]
#[serde(rename_all = "snake_case")]
#[allow(dead_code)]
enum StrategySchema {
    Trail,
    Shelter,
    Waterways,
    Contour,
    Region,
}

/// What the validator checks against.
pub struct ValidationContext<'a> {
    pub kb: &'a KnowledgeBase,
    pub area: Option<&'a GeoPolygon>,
    pub feature_names: Vec<&'a str>,
    pub max_drones: usize,
}

/// Why a stage output that parsed is refused ([`StageOutput::validate`]); names the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OutputError {
    #[error("`{field}` is empty")]
    Empty { field: &'static str },
    #[error("`{field}` is longer than {max} characters")]
    TooLong { field: &'static str, max: usize },
    #[error("`cited` lists more than 12 entries")]
    TooManyCited,
    #[error("`cited`: `{id}` is not a knowledge-base entry id")]
    NotCitable { id: String },
    #[error("`tasks` is empty")]
    NoTasks,
    #[error("`tasks` has more than 8 tasks")]
    TooManyTasks,
    #[error("the tasks use {total} drones, the mission has {max}")]
    TooManyDrones { total: usize, max: usize },
    #[error("`tasks[{index}]`: {problem}")]
    Task { index: usize, problem: TaskProblem },
    #[error("`concerns` has more than 10 items")]
    TooManyConcerns,
}

/// What is wrong with one planned task ([`OutputError::Task`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TaskProblem {
    #[error("({lat}, {lon}) is not a valid position")]
    Position { lat: f64, lon: f64 },
    #[error("radius_m {0} is outside 10..2000")]
    Radius(f64),
    #[error("altitude_m {0} is outside 10..120")]
    Altitude(f64),
    #[error("drones must be at least 1")]
    NoDrones,
    /// `known`: the map's feature names, comma-separated.
    #[error("feature `{name}` is not on the map ({known})")]
    Feature { name: String, known: String },
    #[error("centre is outside the mission area")]
    CentreOutside,
    #[error("the {radius_m} m circle leaves the mission area")]
    CircleLeaves { radius_m: f64 },
}

/// A stage's typed output.
pub trait StageOutput: Serialize + DeserializeOwned + JsonSchema + Clone + std::fmt::Debug {
    const STAGE: Stage;
    fn validate(&self, cx: &ValidationContext<'_>) -> Result<(), OutputError>;
}

fn check_text(field: &'static str, s: &str, max: usize) -> Result<(), OutputError> {
    if s.trim().is_empty() {
        return Err(OutputError::Empty { field });
    }
    if s.chars().count() > max {
        return Err(OutputError::TooLong { field, max });
    }
    Ok(())
}

fn check_cited(cited: &[String], kb: &KnowledgeBase) -> Result<(), OutputError> {
    if cited.len() > 12 {
        return Err(OutputError::TooManyCited);
    }
    for id in cited {
        if kb.entry(id).is_none() {
            return Err(OutputError::NotCitable { id: id.clone() });
        }
    }
    Ok(())
}

/// Stage 2: open-world re-classification when `C_cv` is low.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ReclassifyOutput {
    /// What the object is, one or two words, e.g. `hat`.
    pub label: String,
    /// Confidence in the classification.
    #[schemars(with = "LevelSchema")]
    pub confidence: Level,
    /// One sentence describing the object.
    pub description: String,
}

impl StageOutput for ReclassifyOutput {
    const STAGE: Stage = Stage::Reclassify;
    fn validate(&self, _cx: &ValidationContext<'_>) -> Result<(), OutputError> {
        check_text("label", &self.label, 64)?;
        check_text("description", &self.description, 1000)
    }
}

/// Stage 3: relevance of the clue to this lost person.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RelevanceOutput {
    #[schemars(with = "LevelSchema")]
    pub relevance: Level,
    /// What matches the person's description.
    #[serde(default)]
    pub matches: Vec<String>,
    /// What contradicts it.
    #[serde(default)]
    pub mismatches: Vec<String>,
    pub rationale: String,
    /// Ids of the guidance entries relied on.
    #[serde(default)]
    pub cited: Vec<String>,
}

impl StageOutput for RelevanceOutput {
    const STAGE: Stage = Stage::Relevance;
    fn validate(&self, cx: &ValidationContext<'_>) -> Result<(), OutputError> {
        check_text("rationale", &self.rationale, 2000)?;
        check_cited(&self.cited, cx.kb)
    }
}

/// Stage 4: tactical implication and `C_interp`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TacticsOutput {
    /// What the clue implies about where the person went.
    pub implication: String,
    /// Confidence in this interpretation (`C_interp`).
    #[schemars(with = "LevelSchema")]
    pub c_interp: Level,
    /// The strategy the clue supports.
    #[schemars(with = "StrategySchema")]
    pub strategy: Strategy,
    #[serde(default)]
    pub cited: Vec<String>,
}

impl StageOutput for TacticsOutput {
    const STAGE: Stage = Stage::Tactics;
    fn validate(&self, cx: &ValidationContext<'_>) -> Result<(), OutputError> {
        check_text("implication", &self.implication, 2000)?;
        check_cited(&self.cited, cx.kb)
    }
}

/// What a planned task does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TaskAction {
    /// Close-up look at the clue (orbit), then resume.
    Inspect,
    /// Sweep the circle (or the named feature's area).
    AreaSweep,
    /// Follow a shoreline (the named water feature's outline, or the circle).
    Shoreline,
    /// Follow a trail (the named feature), downhill first.
    TrailFollow,
    /// Orbit structures in the circle.
    StructureCheck,
}

/// One task of the plan: a circle on the map, optionally tied to a named map feature.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlannedTask {
    pub action: TaskAction,
    /// Centre latitude, degrees.
    pub lat: f64,
    /// Centre longitude, degrees.
    pub lon: f64,
    /// Radius of the task's area, m (10 to 2000).
    pub radius_m: f64,
    /// Flight altitude above ground, m (10 to 120).
    pub altitude_m: f64,
    /// Drones to use (at least 1).
    pub drones: u8,
    /// Name of a map feature the task follows or sweeps, if any.
    #[serde(default)]
    pub feature: Option<String>,
}

impl PlannedTask {
    pub fn center(&self) -> LatLon {
        LatLon::new(self.lat, self.lon)
    }

    /// Points on the task circle (for containment checks).
    pub fn ring(&self, n: usize) -> Vec<LatLon> {
        (0..n)
            .map(|i| {
                self.center()
                    .destination(360.0 * i as f64 / n as f64, self.radius_m)
            })
            .collect()
    }
}

/// Stage 5: the strategic plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlanOutput {
    /// The strategy to update (Eq. 2's `s_k`) and to pursue.
    #[schemars(with = "StrategySchema")]
    pub strategy: Strategy,
    pub tasks: Vec<PlannedTask>,
    pub rationale: String,
    #[serde(default)]
    pub cited: Vec<String>,
}

impl StageOutput for PlanOutput {
    const STAGE: Stage = Stage::Plan;
    fn validate(&self, cx: &ValidationContext<'_>) -> Result<(), OutputError> {
        check_text("rationale", &self.rationale, 2000)?;
        check_cited(&self.cited, cx.kb)?;
        if self.tasks.is_empty() {
            return Err(OutputError::NoTasks);
        }
        if self.tasks.len() > 8 {
            return Err(OutputError::TooManyTasks);
        }
        let total: usize = self.tasks.iter().map(|t| t.drones as usize).sum();
        if total > cx.max_drones.max(1) {
            return Err(OutputError::TooManyDrones {
                total,
                max: cx.max_drones,
            });
        }
        let area = cx.area.map(GeoPolygon::to_geo);
        for (index, t) in self.tasks.iter().enumerate() {
            let f = |problem| OutputError::Task { index, problem };
            if !t.center().is_valid() {
                return Err(f(TaskProblem::Position {
                    lat: t.lat,
                    lon: t.lon,
                }));
            }
            if !(10.0..=2000.0).contains(&t.radius_m) {
                return Err(f(TaskProblem::Radius(t.radius_m)));
            }
            if !(10.0..=120.0).contains(&t.altitude_m) {
                return Err(f(TaskProblem::Altitude(t.altitude_m)));
            }
            if t.drones == 0 {
                return Err(f(TaskProblem::NoDrones));
            }
            if let Some(name) = &t.feature
                && !cx.feature_names.contains(&name.as_str())
            {
                return Err(f(TaskProblem::Feature {
                    name: name.clone(),
                    known: cx.feature_names.join(", "),
                }));
            }
            if let Some(area) = &area {
                use geo::Contains;
                if !area.contains(&t.center().to_geo()) {
                    return Err(f(TaskProblem::CentreOutside));
                }
                if t.ring(16).iter().any(|p| !area.contains(&p.to_geo())) {
                    return Err(f(TaskProblem::CircleLeaves {
                        radius_m: t.radius_m,
                    }));
                }
            }
        }
        Ok(())
    }
}

/// An advocate's vote.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Vote {
    Approve,
    Object,
}

/// Stage 6: an advocate persona's opinion (model output; the rule checks run regardless).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct AdvocateOpinion {
    pub vote: Vote,
    #[serde(default)]
    pub concerns: Vec<String>,
    pub rationale: String,
    #[serde(default)]
    pub cited: Vec<String>,
}

macro_rules! advocate_output {
    ($name:ident, $stage:expr) => {
        /// An [`AdvocateOpinion`] for one advocate's stage.
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
        #[serde(transparent)]
        pub struct $name(pub AdvocateOpinion);

        impl StageOutput for $name {
            const STAGE: Stage = $stage;
            fn validate(&self, cx: &ValidationContext<'_>) -> Result<(), OutputError> {
                check_text("rationale", &self.0.rationale, 2000)?;
                if self.0.concerns.len() > 10 {
                    return Err(OutputError::TooManyConcerns);
                }
                check_cited(&self.0.cited, cx.kb)
            }
        }
    };
}

advocate_output!(SafetyOpinion, Stage::AdvocateSafety);
advocate_output!(EthicsOpinion, Stage::AdvocateEthics);
advocate_output!(RegulatoryOpinion, Stage::AdvocateRegulatory);

/// The JSON schema of a stage's output, as sent to the model.
pub fn schema_of<T: StageOutput>() -> serde_json::Value {
    serde_json::to_value(schemars::schema_for!(T)).unwrap_or(serde_json::Value::Null)
}

#[cfg(test)]
mod output_error_tests {
    use super::*;

    #[test]
    fn output_errors_read_as_the_refusal_reasons_did() {
        let e = OutputError::Task {
            index: 2,
            problem: TaskProblem::Radius(5.0),
        };
        assert_eq!(e.to_string(), "`tasks[2]`: radius_m 5 is outside 10..2000");
        let e = OutputError::TooLong {
            field: "rationale",
            max: 2000,
        };
        assert_eq!(e.to_string(), "`rationale` is longer than 2000 characters");
        let e = OutputError::Task {
            index: 0,
            problem: TaskProblem::Feature {
                name: "pond".into(),
                known: "lake, trail".into(),
            },
        };
        assert_eq!(
            e.to_string(),
            "`tasks[0]`: feature `pond` is not on the map (lake, trail)"
        );
    }
}
