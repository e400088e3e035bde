//! The deterministic reasoner: stages 2-5 from the knowledge base and the clue's attributes
//! (colour, size, owner age class, condition, location type) against the lost-person
//! profile and the informant's description. No model; the default backend and the fallback
//! whenever a model's answer cannot be used. Free text from the world (the clue's
//! description) is never read as an instruction here: only the detector label, the
//! structured attributes and the geometry decide. Stage 2 reads the description as the
//! stand-in for the image (as the paper's pre-tagged clue images); it can only lower
//! confidence in what the object is, never raise relevance.

use cairn_kb::{AgeClass, LocationType};
use cairn_proto::{Level, Strategy};

use super::facts::{RetrievedEntry, StageFacts};
use super::types::{
    PlanOutput, PlannedTask, ReclassifyOutput, RelevanceOutput, TacticsOutput, TaskAction,
};
use crate::context::FeatureKind;

/// Canonical item names and the words that mean them (detector labels and description words).
const ITEMS: &[(&str, &[&str])] = &[
    ("hat", &["hat", "cap", "beanie", "hood"]),
    ("shirt", &["shirt", "t-shirt", "tshirt", "top", "blouse"]),
    ("shorts", &["shorts"]),
    ("pants", &["pants", "trousers", "jeans", "leggings"]),
    (
        "jacket",
        &["jacket", "coat", "parka", "fleece", "hoodie", "vest"],
    ),
    (
        "shoe",
        &["shoe", "shoes", "sneaker", "sneakers", "trainers"],
    ),
    ("boot", &["boot", "boots"]),
    (
        "backpack",
        &["backpack", "pack", "rucksack", "bag", "daypack"],
    ),
    ("doll", &["doll"]),
    ("teddy_bear", &["teddy_bear", "teddy", "bear"]),
    ("goggles", &["goggles"]),
    ("eyeglasses", &["eyeglasses", "glasses", "spectacles"]),
    (
        "trekking_pole",
        &["trekking_pole", "trekking_poles", "pole", "poles"],
    ),
    ("bicycle", &["bicycle", "bike", "cycle"]),
    ("bottle", &["bottle", "canteen"]),
];

const COLOURS: &[&str] = &[
    "red", "orange", "yellow", "green", "blue", "purple", "pink", "brown", "tan", "black", "white",
    "gray", "grey", "silver",
];

/// Garments that share a colour when listed together ("purple jacket and hat").
const CLOTHING: &[&str] = &["hat", "shirt", "shorts", "pants", "jacket"];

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

fn canonical_item(word: &str) -> Option<&'static str> {
    let w = word.trim_matches(|c: char| !c.is_ascii_alphanumeric() && c != '_' && c != '-');
    ITEMS
        .iter()
        .find(|(_, words)| words.contains(&w))
        .map(|(name, _)| *name)
}

fn canonical_colour(word: &str) -> Option<&'static str> {
    let w = word.trim_matches(|c: char| !c.is_ascii_alphabetic());
    COLOURS
        .iter()
        .find(|c| **c == w)
        .map(|c| if *c == "grey" { "gray" } else { c })
}

/// A belonging from the informant's description, with its colours.
#[derive(Debug, Clone, PartialEq)]
pub struct Belonging {
    pub item: &'static str,
    pub colours: Vec<&'static str>,
}

/// Reads "a red hat, yellow shirt ... carrying a doll" into belongings. A colour applies to
/// the next item; a garment joined by "and" to a coloured garment shares its colours
/// ("purple jacket and hat").
pub fn parse_belongings(description: &str) -> Vec<Belonging> {
    let lower = description
        .to_ascii_lowercase()
        .replace("teddy bear", "teddy_bear")
        .replace("trekking pole", "trekking_pole");
    let mut out: Vec<Belonging> = Vec::new();
    let mut pending: Vec<&'static str> = Vec::new();
    let mut prev_word = "";
    let mut last_was_item = false;
    for raw in lower.split_whitespace() {
        let ends_phrase = raw.ends_with(',') || raw.ends_with('.') || raw.ends_with(';');
        if let Some(c) = canonical_colour(raw) {
            pending.push(c);
        } else if let Some(item) = canonical_item(raw) {
            let colours = if !pending.is_empty() {
                std::mem::take(&mut pending)
            } else if prev_word == "and"
                && last_was_item
                && CLOTHING.contains(&item)
                && out.last().is_some_and(|b| CLOTHING.contains(&b.item))
            {
                out.last().map(|b| b.colours.clone()).unwrap_or_default()
            } else {
                Vec::new()
            };
            if !out.iter().any(|b| b.item == item && b.colours == colours) {
                out.push(Belonging { item, colours });
            }
            last_was_item = true;
            prev_word = raw;
            if ends_phrase {
                last_was_item = false;
            }
            continue;
        } else if raw != "and" && raw != "a" && raw != "an" {
            // "red and white shoes": keep pending colours across "and"; other words end them
            // unless they are adjectives between colour and item ("red mountain bike").
            if ends_phrase {
                pending.clear();
            }
        }
        if raw != "and" {
            last_was_item = false;
        }
        if ends_phrase {
            pending.clear();
            last_was_item = false;
        }
        prev_word = raw.trim_end_matches([',', '.', ';']);
    }
    out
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
                "colour" | "color" | "secondary_colour" | "secondary_color" => a.colours.push(v),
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

fn age_compatible(owner: &str, subject: AgeClass) -> bool {
    match (owner, subject) {
        ("child", AgeClass::Child) => true,
        ("child", AgeClass::Teen) | ("teen", AgeClass::Child) => true,
        ("teen", _) => subject != AgeClass::Elderly,
        ("adult" | "elderly", AgeClass::Adult | AgeClass::Elderly | AgeClass::Teen) => true,
        _ => false,
    }
}

fn age_word(a: AgeClass) -> &'static str {
    match a {
        AgeClass::Child => "child",
        AgeClass::Teen => "teen",
        AgeClass::Adult => "adult",
        AgeClass::Elderly => "elderly",
    }
}

fn down(l: Level) -> Level {
    match l {
        Level::High => Level::Medium,
        _ => Level::Low,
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

    /// Stage 3: the clue against the person's description and profile.
    pub fn relevance(&self, f: &StageFacts<'_>) -> RelevanceOutput {
        let attrs = ClueAttributes::from_map(&f.clue.attributes);
        let label = f
            .reclassified
            .map(|r| r.label.as_str())
            .unwrap_or(&f.clue.label)
            .to_ascii_lowercase();
        let belongings = parse_belongings(&f.ctx.briefing.subject.description);
        let subject_age = f.subject_age();
        let mut matches = Vec::new();
        let mut mismatches = Vec::new();
        let item = canonical_item(&label);
        let kind = attrs.kind.as_deref().unwrap_or("");
        let young = matches!(
            f.ctx.briefing.subject.profile.as_str(),
            "child_1_3" | "child_4_6"
        );
        let colour_hit: Vec<&String> = attrs
            .colours
            .iter()
            .filter(|c| belongings.iter().any(|b| b.colours.contains(&c.as_str())))
            .collect();

        // Stage 2 could not tell what the object is: no match makes it relevant yet.
        let doubtful = f
            .reclassified
            .filter(|r| r.confidence == Level::Low)
            .and_then(|r| hedge(&r.description));
        let mut level = if let Some(h) = doubtful {
            mismatches.push(format!(
                "identity unconfirmed: C_cv {:.2} and the re-classification says \"{h}\"; look closer first",
                f.clue.c_cv
            ));
            Level::Low
        } else if f.is_person() {
            matches.push("a person: possibly the subject".into());
            Level::High
        } else if let Some(owner) = attrs
            .owner_age
            .as_deref()
            .filter(|o| !age_compatible(o, subject_age))
        {
            mismatches.push(format!(
                "belongs to an {owner}, the subject is a {}",
                age_word(subject_age)
            ));
            Level::Low
        } else if kind == "signal" {
            matches.push("a deliberate ground marking".into());
            if young {
                mismatches.push("a young child is unlikely to make signals".into());
                Level::Medium
            } else {
                Level::High
            }
        } else if let Some(b) = item.and_then(|it| belongings.iter().find(|b| b.item == it)) {
            matches.push(format!("the subject has a {}", b.item.replace('_', " ")));
            if !b.colours.is_empty() && !attrs.colours.is_empty() {
                let overlap: Vec<&String> = attrs
                    .colours
                    .iter()
                    .filter(|c| b.colours.contains(&c.as_str()))
                    .collect();
                if overlap.is_empty() {
                    mismatches.push(format!(
                        "colour {} does not match the described {}",
                        attrs.colours.join("/"),
                        b.colours.join("/")
                    ));
                    Level::Low
                } else {
                    matches.push(format!("colour {} matches", overlap[0]));
                    Level::High
                }
            } else {
                Level::High
            }
        } else if kind == "trace" {
            matches.push("a trace of someone's passage".into());
            if attrs.owner_age.is_some() {
                Level::Medium
            } else {
                Level::Low
            }
        } else if !colour_hit.is_empty() && matches!(kind, "clothing" | "debris" | "") {
            matches.push(format!(
                "colour {} matches the subject's attire",
                colour_hit[0]
            ));
            Level::Medium
        } else if kind == "toy" && subject_age == AgeClass::Child {
            matches.push("a child's toy".into());
            Level::Medium
        } else {
            mismatches.push(format!(
                "a {} is not among the described belongings",
                label.replace('_', " ")
            ));
            Level::Low
        };
        if attrs.condition.as_deref() == Some("old") && level != Level::Low && !f.is_person() {
            mismatches
                .push("weathered: probably there long before the subject went missing".into());
            level = down(level);
        }
        let rationale = match level {
            Level::High => format!("Relevant: {}.", matches.join("; ")),
            Level::Medium => format!(
                "Possibly relevant: {}{}.",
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
            rationale,
            cited: cite_for(f.retrieved, None, 2),
        }
    }

    /// Stage 4: what the place of the find implies, and `C_interp`.
    pub fn tactics(&self, f: &StageFacts<'_>) -> TacticsOutput {
        let relevance = f.relevance.map_or(Level::Low, |r| r.relevance);
        let loc = f.location();
        let (strategy, decisive, implication) = match loc {
            Some(LocationType::Water | LocationType::Shoreline) => (
                Strategy::Waterways,
                true,
                "found in or at the water: the person may be on the shore or in the water",
            ),
            Some(LocationType::Stream) => (
                Strategy::Waterways,
                true,
                "found by a stream: follow the stream corridor, downstream first",
            ),
            Some(
                LocationType::Trail
                | LocationType::Trailhead
                | LocationType::Road
                | LocationType::ParkingLot,
            ) => (
                Strategy::Trail,
                true,
                "found on a trail or access point: the person is likely travelling along it",
            ),
            Some(LocationType::Structure) => (
                Strategy::Shelter,
                true,
                "found at a structure: the person may be sheltering nearby",
            ),
            Some(LocationType::Ridge | LocationType::Rock | LocationType::Drainage) => (
                Strategy::Contour,
                false,
                "found on a terrain feature: the person may be following the contour",
            ),
            Some(LocationType::NearLkp) => (
                Strategy::Region,
                true,
                "found near the LKP with no direction of travel: search the area around it",
            ),
            _ => (
                f.active,
                false,
                "found in open terrain: no direction of travel; search the area around the find",
            ),
        };
        let (strategy, c_interp, implication) = match relevance {
            Level::Low => (
                f.active,
                Level::Low,
                "not relevant: no tactical change".to_owned(),
            ),
            Level::Medium => (
                strategy,
                Level::Medium,
                format!("if confirmed, {implication}"),
            ),
            Level::High => (
                strategy,
                if decisive { Level::High } else { Level::Medium },
                implication.to_owned(),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_papers_descriptions() {
        let girl = parse_belongings(
            "A small girl wearing a red hat, yellow shirt, blue shorts, gym shoes, and a backpack, carrying a doll and teddy bear.",
        );
        let get = |v: &[Belonging], i: &str| v.iter().find(|b| b.item == i).cloned();
        assert_eq!(get(&girl, "hat").unwrap().colours, ["red"]);
        assert_eq!(get(&girl, "shirt").unwrap().colours, ["yellow"]);
        assert_eq!(get(&girl, "shorts").unwrap().colours, ["blue"]);
        assert!(get(&girl, "shoe").unwrap().colours.is_empty());
        assert!(
            get(&girl, "doll").is_some()
                && get(&girl, "teddy_bear").is_some()
                && get(&girl, "backpack").is_some()
        );
        let hiker = parse_belongings(
            "An adult male hiker wearing a purple jacket and hat, gray hiking pants, brown boots, and goggles, carrying a backpack and poles.",
        );
        assert_eq!(get(&hiker, "jacket").unwrap().colours, ["purple"]);
        assert_eq!(get(&hiker, "hat").unwrap().colours, ["purple"]);
        assert_eq!(get(&hiker, "pants").unwrap().colours, ["gray"]);
        assert_eq!(get(&hiker, "boot").unwrap().colours, ["brown"]);
        assert!(get(&hiker, "backpack").unwrap().colours.is_empty());
        let cyclist = parse_belongings("A cyclist riding a red mountain bike.");
        assert_eq!(get(&cyclist, "bicycle").unwrap().colours, ["red"]);
    }
}
