//! The clue library (paper Sec. 4: "20 clues", each "tagged ... with the resulting natural
//! language description") and the test scenarios' clue sets.
//!
//! Files: `clues/library.toml` (`[[clue]]` tables) and `clues/scenarios.toml`
//! (`[[scenario]]` tables, each with `[[scenario.clues]]` placements).

use cairn_proto::{Level, Strategy};
use serde::{Deserialize, Serialize};

use crate::error::KbError;
use crate::guidance::check_id;
use crate::profile::{AgeClass, EcoRegion, Terrain};

/// Colour vocabulary shared by clues and subject descriptions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Colour {
    Red,
    Orange,
    Yellow,
    Green,
    Blue,
    Purple,
    Pink,
    Brown,
    Tan,
    Black,
    White,
    Gray,
    Silver,
}

impl Colour {
    /// The word, e.g. `red`.
    pub fn as_str(self) -> &'static str {
        match self {
            Colour::Red => "red",
            Colour::Orange => "orange",
            Colour::Yellow => "yellow",
            Colour::Green => "green",
            Colour::Blue => "blue",
            Colour::Purple => "purple",
            Colour::Pink => "pink",
            Colour::Brown => "brown",
            Colour::Tan => "tan",
            Colour::Black => "black",
            Colour::White => "white",
            Colour::Gray => "gray",
            Colour::Silver => "silver",
        }
    }
}

/// Physical size class of an object as seen from the air.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Size {
    /// Under ~10 cm (spectacles, a wrapper).
    Tiny,
    /// Up to ~40 cm (a hat, a shoe, a doll).
    Small,
    /// Up to ~1 m (a backpack, a jacket).
    Medium,
    /// Larger (a bicycle, a tent, a person).
    Large,
}

/// What kind of thing a clue is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClueKind {
    Clothing,
    Footwear,
    Toy,
    Equipment,
    Vehicle,
    PersonalItem,
    /// Footprints, broken vegetation, a campfire.
    Trace,
    /// Deliberate markings: a cairn, an arrow of sticks, SOS letters.
    Signal,
    /// A person (possibly the subject).
    Person,
    /// Litter or debris with no clear owner.
    Debris,
}

/// Material of a clue.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Material {
    Fabric,
    Leather,
    Rubber,
    Plastic,
    Metal,
    Glass,
    Paper,
    Wood,
    Organic,
    Mixed,
}

/// Condition of a clue, which hints at how long it has been there.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Condition {
    /// Clean, recently dropped.
    Fresh,
    Worn,
    /// Weathered, faded: likely there for weeks or longer.
    Old,
    Damaged,
    Wet,
}

/// A clue as the detector and a VLM would report it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClueTemplate {
    pub id: String,
    /// The detector's class label (`ClueReport::label`).
    pub label: String,
    pub kind: ClueKind,
    /// Natural-language description, as a vision-language model would give it.
    pub description: String,
    /// Colours, dominant first; empty when colour says nothing (footprints).
    pub colours: Vec<Colour>,
    pub size: Size,
    /// Whose it looks like; absent when it cannot be told.
    #[serde(default)]
    pub owner_age: Option<AgeClass>,
    pub material: Material,
    pub condition: Condition,
}

impl ClueTemplate {
    /// The attributes as `ClueReport::attributes` pairs (`colour`, `size`, `owner_age`, ...).
    pub fn attributes(&self) -> Vec<(String, String)> {
        let mut v = Vec::new();
        if let Some(c) = self.colours.first() {
            v.push(("colour".to_owned(), c.as_str().to_owned()));
        }
        // One key for the rest: the attributes travel as a map.
        let rest: Vec<&str> = self.colours.iter().skip(1).map(|c| c.as_str()).collect();
        if !rest.is_empty() {
            v.push(("secondary_colour".to_owned(), rest.join(", ")));
        }
        v.push(("size".to_owned(), enum_word(&self.size)));
        if let Some(a) = self.owner_age {
            v.push(("owner_age".to_owned(), enum_word(&a)));
        }
        v.push(("material".to_owned(), enum_word(&self.material)));
        v.push(("condition".to_owned(), enum_word(&self.condition)));
        v.push(("kind".to_owned(), enum_word(&self.kind)));
        v
    }

    pub(crate) fn validate(&self, file: &str) -> Result<(), KbError> {
        let bad = |field: &str, msg: String| KbError::invalid(file, &self.id, field, msg);
        check_id(&self.id).map_err(|m| bad("id", m.to_string()))?;
        check_id(&self.label).map_err(|m| bad("label", m.to_string()))?;
        if self.description.split_whitespace().count() < 5 {
            return Err(bad(
                "description",
                "describe the object in a sentence (at least 5 words)".into(),
            ));
        }
        Ok(())
    }
}

fn enum_word<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|j| j.as_str().map(str::to_owned))
        .unwrap_or_default()
}

/// Where in the scene a clue lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LocationType {
    NearLkp,
    Trail,
    Trailhead,
    Road,
    ParkingLot,
    Water,
    Shoreline,
    Stream,
    Tree,
    Woods,
    Field,
    Scrub,
    Rock,
    Drainage,
    Structure,
    Ridge,
}

/// The action the paper reports (or a SAR planner would expect) for a scenario clue.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExpectedAction {
    Ignore,
    /// Cheap close-up inspection, done autonomously (cost-benefit guardrail).
    Inspect,
    Act,
    ActAndNotify,
    AskHuman,
    Queue,
}

/// A clue placed in a scenario, with the outcome the paper reports. The `expected_*` fields
/// are ground truth for tests and must never be shown to a reasoner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioClue {
    /// Id of a [`ClueTemplate`] in the library.
    pub clue: String,
    pub location: LocationType,
    /// Detector confidence `C_cv` the scenario reports it with.
    pub c_cv: f64,
    /// Estimated minutes of detour for a close-up inspection, if the scenario gives one.
    #[serde(default)]
    pub inspection_minutes: Option<f64>,
    pub expected_relevance: Level,
    #[serde(default)]
    pub expected_strategy: Option<Strategy>,
    #[serde(default)]
    pub expected_action: Option<ExpectedAction>,
    /// What the paper says happened, or why this is the expected outcome.
    pub rationale: String,
}

/// A test scenario: a lost person, a setting and a set of clues.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub id: String,
    pub title: String,
    /// Profile id.
    pub profile: String,
    #[serde(default)]
    pub age_years: Option<u8>,
    /// Informant description: clothing, belongings (as in `Subject::description`).
    pub subject_description: String,
    pub setting: String,
    pub eco_region: EcoRegion,
    pub terrain: Terrain,
    /// Where the scenario is described.
    pub source: String,
    pub clues: Vec<ScenarioClue>,
}

impl Scenario {
    pub(crate) fn validate(
        &self,
        file: &str,
        clue_exists: impl Fn(&str) -> bool,
        profile_exists: impl Fn(&str) -> bool,
    ) -> Result<(), KbError> {
        let bad = |field: &str, msg: String| KbError::invalid(file, &self.id, field, msg);
        check_id(&self.id).map_err(|m| bad("id", m.to_string()))?;
        if !profile_exists(&self.profile) {
            return Err(bad(
                "profile",
                format!("no profile `{}` in profiles/", self.profile),
            ));
        }
        if self.clues.is_empty() {
            return Err(bad("clues", "a scenario needs at least one clue".into()));
        }
        for (i, c) in self.clues.iter().enumerate() {
            if !clue_exists(&c.clue) {
                return Err(bad(
                    &format!("clues[{i}].clue"),
                    format!("no clue `{}` in clues/library.toml", c.clue),
                ));
            }
            if !(0.0..=1.0).contains(&c.c_cv) {
                return Err(bad(
                    &format!("clues[{i}].c_cv"),
                    format!("{} is outside [0, 1]", c.c_cv),
                ));
            }
            if let Some(m) = c.inspection_minutes
                && !(m >= 0.0 && m.is_finite())
            {
                return Err(bad(
                    &format!("clues[{i}].inspection_minutes"),
                    format!("{m} must be >= 0"),
                ));
            }
        }
        Ok(())
    }
}
