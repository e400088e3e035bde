//! The deterministic reasoner: stages 2-5 from the knowledge base and the clue's attributes
//! (colour, size, owner age class, condition, location type) against the lost-person
//! profile and the informant's description. No model; the default backend and the fallback
//! whenever a model's answer cannot be used. Free text from the world (the clue's
//! description) is never read as an instruction here: only the detector label, the
//! structured attributes and the geometry decide. Stage 2 reads the description as the
//! stand-in for the image (as the paper's pre-tagged clue images); it can only lower
//! confidence in what the object is, never raise relevance.

use cairn_proto::{Level, Strategy};

use super::evidence;
use super::facts::{RetrievedEntry, StageFacts};
use super::types::{
    PlanOutput, PlannedTask, ReclassifyOutput, RelevanceOutput, TacticsOutput, TaskAction,
};
use crate::context::FeatureKind;

/// Phrases with which a describer (a person or a vision model) says it cannot tell what the
/// object is.
const HEDGES: &[&str] = &[
    "indistinct",
    "might be",
    "could also be",
    "hard to tell",
    "unclear what",
    "cannot tell",
    "can't tell",
    "too blurry",
];

/// The hedge in `description`, if it says the object's identity is doubtful.
fn hedge(description: &str) -> Option<&'static str> {
    let d = description.to_ascii_lowercase();
    HEDGES.iter().copied().find(|h| d.contains(h))
}

/// The clue's structured attributes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ClueAttributes {
    pub colours: Vec<String>,
    pub size: Option<String>,
    pub owner_age: Option<String>,
    pub condition: Option<String>,
    pub kind: Option<String>,
    pub location: Option<String>,
}

impl ClueAttributes {
    pub fn from_map(pairs: &std::collections::BTreeMap<String, String>) -> Self {
        let mut a = ClueAttributes::default();
        for (k, v) in pairs {
            let v = v.trim().to_ascii_lowercase();
            match k.as_str() {
                "colour" | "color" | "secondary_colour" | "secondary_color" => a.colours.extend(
                    v.split([',', '/'])
                        .map(str::trim)
                        .filter(|c| !c.is_empty())
                        .map(str::to_owned),
                ),
                "size" => a.size = Some(v),
                "owner_age" => a.owner_age = Some(v),
                "condition" => a.condition = Some(v),
                "kind" => a.kind = Some(v),
                "location" => a.location = Some(v),
                _ => {}
            }
        }
        a
    }
}

/// Cites the retrieved entries that argue for `strategy` (or the best hit if none does).
fn cite_for(retrieved: &[RetrievedEntry], strategy: Option<Strategy>, n: usize) -> Vec<String> {
    let mut v: Vec<String> = retrieved
        .iter()
        .filter(|e| strategy.is_none_or(|s| e.strategies.contains(&s)))
        .take(n)
        .map(|e| e.id.clone())
        .collect();
    if v.is_empty() {
        v.extend(retrieved.iter().take(1).map(|e| e.id.clone()));
    }
    v
}

/// The deterministic reasoner. Stateless.
#[derive(Debug, Clone, Copy, Default)]
pub struct Deterministic;

impl Deterministic {
    /// Stage 2 without a vision model: the attached description stands in for the image.
    pub fn reclassify(&self, f: &StageFacts<'_>) -> ReclassifyOutput {
        let label = f.clue.label.clone();
        let description = f.clue.description.clone().unwrap_or_default();
        let words = label.replace('_', " ");
        let mentions = description
            .to_ascii_lowercase()
            .contains(&words.to_ascii_lowercase());
        let confidence = if mentions && hedge(&description).is_none() {
            Level::Medium
        } else {
            Level::Low
        };
        ReclassifyOutput {
            label,
            confidence,
            description: if description.trim().is_empty() {
                format!("a {words}")
            } else {
                description
            },
        }
    }

    /// Stage 3: the clue against the person's description and profile, factor by factor
    /// ([`super::evidence::judge`]); a doubtful identity or a person short-cut the weighing.
    pub fn relevance(&self, f: &StageFacts<'_>) -> RelevanceOutput {
        let attrs = ClueAttributes::from_map(&f.clue.attributes);
        let item = f.clue_item();
        // Stage 2 could not tell what the object is: no match makes it relevant yet.
        let doubtful = f
            .reclassified
            .filter(|r| r.confidence == Level::Low)
            .and_then(|r| hedge(&r.description));
        let (level, matches, mismatches, notes) = if let Some(h) = doubtful {
            (
                Level::Low,
                Vec::new(),
                vec![format!(
                    "identity unconfirmed: C_cv {:.2} and the re-classification says \"{h}\"; look closer first",
                    f.clue.c_cv
                )],
                Vec::new(),
            )
        } else if f.is_person() {
            (
                Level::High,
                vec!["a person: possibly the subject".to_owned()],
                Vec::new(),
                Vec::new(),
            )
        } else {
            let j = evidence::judge(
                f,
                &item,
                attrs.condition.as_deref(),
                attrs.owner_age.as_deref(),
            );
            (j.level, j.supports(), j.against(), j.notes())
        };
        let rationale = match level {
            Level::High | Level::Medium => format!(
                "{}: {}{}.",
                if level == Level::High {
                    "Relevant"
                } else {
                    "Possibly relevant"
                },
                matches.join("; "),
                if mismatches.is_empty() {
                    String::new()
                } else {
                    format!("; but {}", mismatches.join("; "))
                }
            ),
            Level::Low => format!(
                "Not relevant: {}.",
                if mismatches.is_empty() {
                    "nothing links it to the subject".to_owned()
                } else {
                    mismatches.join("; ")
                }
            ),
        };
        RelevanceOutput {
            relevance: level,
            matches,
            mismatches,
            rationale: if notes.is_empty() {
                rationale
            } else {
                format!("{rationale} Notes: {}.", notes.join("; "))
            },
            cited: cite_for(f.retrieved, None, 2),
        }
    }

    /// Stage 4: what the place of the find implies ([`super::whereabouts::locate`]: every
    /// source weighed, scaled by the profile's behaviour), and `C_interp`.
    pub fn tactics(&self, f: &StageFacts<'_>) -> TacticsOutput {
        let relevance = f.relevance.map_or(Level::Low, |r| r.relevance);
        let w = f.whereabouts();
        let implication = match w.strategy {
            Strategy::Waterways => {
                "in or by water: the person may be on the shore, in the water or following the watercourse"
            }
            Strategy::Trail => {
                "on a trail, road or access point: the person is likely travelling along it"
            }
            Strategy::Shelter => {
                "at a structure or shelter: the person may be sheltering in or near it"
            }
            Strategy::Contour => {
                "on a terrain feature: the person may be following the contour, ridge or drainage"
            }
            Strategy::Region => {
                "in open terrain with no direction of travel: search the area around the find"
            }
        };
        let implication = format!("{implication} [{}]", w.rationale());
        let (strategy, c_interp, implication) = match relevance {
            Level::Low => (
                f.active,
                Level::Low,
                "not relevant: no tactical change".to_owned(),
            ),
            Level::Medium => (
                w.strategy,
                Level::Medium,
                format!("if confirmed, {implication}"),
            ),
            Level::High => (
                w.strategy,
                if w.decisive() {
                    Level::High
                } else {
                    Level::Medium
                },
                implication,
            ),
        };
        TacticsOutput {
            implication,
            c_interp,
            strategy,
            cited: cite_for(f.retrieved, Some(strategy), 2),
        }
    }

    /// Stage 5: tasks for the strategy, sized to the mission area and the mapped features.
    pub fn plan(&self, f: &StageFacts<'_>) -> PlanOutput {
        let relevance = f.relevance.map_or(Level::Low, |r| r.relevance);
        let tactics = f.tactics.map_or(f.active, |t| t.strategy);
        let at = f.clue.position.latlon();
        let alt = 35.0;
        let task =
            |action, lat: f64, lon: f64, radius_m: f64, drones: u8, feature: Option<String>| {
                let radius_m = f.fit_radius(lat, lon, radius_m);
                PlannedTask {
                    action,
                    lat,
                    lon,
                    radius_m,
                    altitude_m: alt,
                    drones,
                    feature,
                }
            };
        let drones = f.ctx.briefing.drones.len().clamp(1, 255) as u8;
        let person = f.is_person();
        if relevance != Level::High || person {
            // Verify first: a close-up look, then resume; no strategy change yet. A possible
            // sighting is watched from above while responders come.
            return PlanOutput {
                strategy: if person { tactics } else { f.active },
                tasks: vec![task(TaskAction::Inspect, at.lat, at.lon, 15.0, 1, None)],
                rationale: "Inspect the object at close range before changing the search.".into(),
                cited: cite_for(f.retrieved, None, 1),
            };
        }
        let nearest = |kind: FeatureKind| f.nearest_feature(kind, 400.0);
        let mut tasks = Vec::new();
        let rationale;
        match tactics {
            Strategy::Waterways => {
                if let Some((feat, centre, radius)) = nearest(FeatureKind::Water) {
                    tasks.push(task(
                        TaskAction::Shoreline,
                        centre.lat,
                        centre.lon,
                        radius.max(20.0),
                        1,
                        Some(feat.clone()),
                    ));
                    tasks.push(task(
                        TaskAction::AreaSweep,
                        centre.lat,
                        centre.lon,
                        radius.max(20.0),
                        drones.saturating_sub(1).clamp(1, 3),
                        Some(feat),
                    ));
                    rationale =
                        "Search the shoreline and sweep the water body where the clue was found.";
                } else {
                    tasks.push(task(TaskAction::Shoreline, at.lat, at.lon, 150.0, 1, None));
                    tasks.push(task(
                        TaskAction::AreaSweep,
                        at.lat,
                        at.lon,
                        150.0,
                        drones.clamp(1, 2),
                        None,
                    ));
                    rationale = "Search the water's edge and sweep around the clue.";
                }
            }
            Strategy::Trail => {
                if let Some((feat, _, _)) = nearest(FeatureKind::Trail) {
                    tasks.push(task(
                        TaskAction::TrailFollow,
                        at.lat,
                        at.lon,
                        300.0,
                        2.min(drones),
                        Some(feat),
                    ));
                } else {
                    tasks.push(task(
                        TaskAction::TrailFollow,
                        at.lat,
                        at.lon,
                        300.0,
                        2.min(drones),
                        None,
                    ));
                }
                tasks.push(task(TaskAction::AreaSweep, at.lat, at.lon, 100.0, 1, None));
                rationale = "Directional trail search from the clue, downhill first, and a sweep around the find.";
            }
            Strategy::Shelter => {
                tasks.push(task(
                    TaskAction::StructureCheck,
                    at.lat,
                    at.lon,
                    250.0,
                    2.min(drones),
                    nearest(FeatureKind::Structure).map(|x| x.0),
                ));
                rationale = "Check structures and natural shelter near the clue.";
            }
            Strategy::Contour => {
                tasks.push(task(
                    TaskAction::AreaSweep,
                    at.lat,
                    at.lon,
                    300.0,
                    2.min(drones),
                    None,
                ));
                rationale = "Sweep along the contour band through the clue.";
            }
            Strategy::Region => {
                tasks.push(task(
                    TaskAction::AreaSweep,
                    at.lat,
                    at.lon,
                    200.0,
                    2.min(drones),
                    None,
                ));
                rationale = "Intensify the area search around the clue.";
            }
        }
        PlanOutput {
            strategy: tactics,
            tasks,
            rationale: rationale.into(),
            cited: cite_for(f.retrieved, Some(tactics), 2),
        }
    }
}
