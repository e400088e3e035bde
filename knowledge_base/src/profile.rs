//! Lost-person profiles (paper Sec. 2: "a library of seven lost-person profiles"), with ISRID
//! distance rings and find-location distributions from `shared/data/` (Koester 2008).
//!
//! File format (`profiles/*.toml`), one `[[profile]]` table per profile; see
//! `profiles/children.toml` for a commented example. Every number carries a `source`.

use cairn_proto::Level;
use serde::{Deserialize, Serialize};

use crate::error::KbError;
use crate::guidance::check_id;

/// Kilometres per statute mile (exact, by definition).
pub const KM_PER_MILE: f64 = 1.609344;

/// A statement with its citation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CitedFact {
    pub text: String,
    pub source: String,
}

/// Age class of a person; also the estimated owner age of a clue (a child's shoe, an adult's
/// boot), which the relevance stage compares with the profile's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgeClass {
    Child,
    Teen,
    Adult,
    Elderly,
}

/// Outdoor experience, a profile node of the Bayesian model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Experience {
    None,
    Novice,
    Experienced,
}

/// How far and over what ground the person can travel, a profile node of the Bayesian model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mobility {
    Low,
    Medium,
    High,
}

/// Mental state, a profile node of the Bayesian model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MentalState {
    /// Oriented, making (possibly wrong) navigation decisions.
    Lucid,
    /// Dementia and similar: disoriented, does not reason about the way back.
    CognitiveImpairment,
    /// Autism spectrum and similar: may not respond to searchers, drawn to particular features.
    Developmental,
    /// Suicidal or despondent: may hide or evade.
    Despondent,
}

/// Which way the person tends to move relative to the terrain.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ElevationTendency {
    Uphill,
    Downhill,
    /// Stays on roughly the same contour.
    Level,
    /// No dominant direction.
    Variable,
}

/// How strongly the person is drawn to a feature (High/Medium/Low as in the paper's scale).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Attraction {
    pub water: Level,
    pub trails: Level,
    pub shelter: Level,
}

/// ISRID eco-region.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EcoRegion {
    Temperate,
    Dry,
    Urban,
    /// The row used when the data has no finer split.
    Any,
}

/// ISRID terrain class.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Terrain {
    Mountainous,
    Flat,
    Any,
}

/// Straight-line distance from the IPP within which 25/50/75/95 % of subjects were found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistanceRing {
    /// The `category` row of `isrid_distance_rings.csv` these values come from.
    pub isrid_row: String,
    pub eco_region: EcoRegion,
    pub terrain: Terrain,
    /// Age band this row applies to, when a profile spans two ISRID rows (e.g. child 7-12).
    #[serde(default)]
    pub age_min: Option<u8>,
    #[serde(default)]
    pub age_max: Option<u8>,
    pub p25_mi: f64,
    pub p50_mi: f64,
    /// Absent where the data has none (the abduction row).
    #[serde(default)]
    pub p75_mi: Option<f64>,
    pub p95_mi: f64,
    /// The same distances in km (miles × 1.609344, rounded to metres; checked at load).
    pub p25_km: f64,
    pub p50_km: f64,
    #[serde(default)]
    pub p75_km: Option<f64>,
    pub p95_km: f64,
    pub source: String,
}

impl DistanceRing {
    /// Whether this ring's age band (if any) contains `age`.
    pub fn covers_age(&self, age: u8) -> bool {
        self.age_min.is_none_or(|lo| age >= lo) && self.age_max.is_none_or(|hi| age <= hi)
    }
}

/// A feature type where subjects were found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FindFeature {
    Structure,
    Road,
    /// Trails, tracks and other linear features.
    Linear,
    Drainage,
    Water,
    Field,
    Woods,
    Woodland,
    Rock,
    Scrub,
    Brush,
}

/// One share of the find-location distribution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FindShare {
    pub feature: FindFeature,
    /// Percent of finds.
    pub percent: f64,
    pub source: String,
}

/// Where subjects of this profile were found, by feature type.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FindLocations {
    /// The `category` row of `find_locations.csv` used (`all` when the data has no row for
    /// this category).
    pub row: String,
    /// Why that row was used, when it is not the profile's own.
    #[serde(default)]
    pub note: Option<String>,
    pub shares: Vec<FindShare>,
}

/// A lost-person profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    /// Key used by `Subject::profile` in a briefing, e.g. `child_4_6`.
    pub id: String,
    pub name: String,
    pub summary: String,
    pub age_min: u8,
    pub age_max: u8,
    /// The age class of the person, and so of their belongings.
    pub age_class: AgeClass,
    pub experience: Experience,
    pub mobility: Mobility,
    pub mental_state: MentalState,
    pub elevation_tendency: ElevationTendency,
    pub attraction: Attraction,
    /// Whether the person can be expected to answer searchers' calls.
    pub responds_to_calls: bool,
    /// Whether the person tends to hide or evade searchers.
    pub evasive: bool,
    /// Citation for the categorical fields above (our encoding of the source's descriptions).
    pub traits_source: String,
    pub behaviours: Vec<CitedFact>,
    pub distance_rings: Vec<DistanceRing>,
    pub find_locations: FindLocations,
    /// Why a ring row other than the profile's own was used, if one was.
    #[serde(default)]
    pub rings_note: Option<String>,
}

impl Profile {
    /// The distance ring for an eco-region, terrain and (if known) age. Prefers an exact
    /// eco-region/terrain match, then a row with `any` in one or both; among equals (and when no
    /// row matches at all) the widest ring (largest p95) wins, since under-sizing the search
    /// area is the costlier error.
    pub fn distance_ring(
        &self,
        eco: EcoRegion,
        terrain: Terrain,
        age: Option<u8>,
    ) -> Option<&DistanceRing> {
        let rank = |r: &DistanceRing| -> Option<u8> {
            let eco_ok = r.eco_region == eco;
            let ter_ok = r.terrain == terrain;
            let eco_any = r.eco_region == EcoRegion::Any;
            let ter_any = r.terrain == Terrain::Any;
            match (eco_ok, ter_ok) {
                (true, true) => Some(0),
                (true, false) if ter_any => Some(1),
                (false, true) if eco_any => Some(2),
                _ if eco_any && ter_any => Some(3),
                _ => None,
            }
        };
        let candidates: Vec<&DistanceRing> = self
            .distance_rings
            .iter()
            .filter(|r| age.is_none_or(|a| r.covers_age(a)))
            .collect();
        let widest = |a: &&DistanceRing, b: &&DistanceRing| a.p95_mi.total_cmp(&b.p95_mi);
        let best_rank = candidates.iter().filter_map(|r| rank(r)).min();
        match best_rank {
            Some(best) => candidates
                .into_iter()
                .filter(|r| rank(r) == Some(best))
                .max_by(widest),
            None => candidates.into_iter().max_by(widest),
        }
    }

    /// Percent of finds at `feature`, if the distribution lists it.
    pub fn find_percent(&self, feature: FindFeature) -> Option<f64> {
        self.find_locations
            .shares
            .iter()
            .find(|s| s.feature == feature)
            .map(|s| s.percent)
    }

    pub(crate) fn validate(&self, file: &str) -> Result<(), KbError> {
        let bad = |field: &str, msg: String| KbError::invalid(file, &self.id, field, msg);
        check_id(&self.id).map_err(|m| bad("id", m.to_string()))?;
        for (field, v) in [
            ("name", &self.name),
            ("summary", &self.summary),
            ("traits_source", &self.traits_source),
        ] {
            if v.trim().is_empty() {
                return Err(bad(field, "must not be empty".into()));
            }
        }
        if self.age_min > self.age_max {
            return Err(bad(
                "age_max",
                format!("{} is below age_min {}", self.age_max, self.age_min),
            ));
        }
        if self.behaviours.is_empty() {
            return Err(bad(
                "behaviours",
                "at least one cited behaviour is required".into(),
            ));
        }
        for (i, b) in self.behaviours.iter().enumerate() {
            if b.text.trim().is_empty() || b.source.trim().is_empty() {
                return Err(bad(
                    &format!("behaviours[{i}]"),
                    "needs text and source".into(),
                ));
            }
        }
        if self.distance_rings.is_empty() {
            return Err(bad(
                "distance_rings",
                "at least one ring row is required".into(),
            ));
        }
        for (i, r) in self.distance_rings.iter().enumerate() {
            validate_ring(r).map_err(|(f, m)| bad(&format!("distance_rings[{i}].{f}"), m))?;
            let dup = self.distance_rings[..i].iter().any(|o| {
                o.eco_region == r.eco_region
                    && o.terrain == r.terrain
                    && o.age_min == r.age_min
                    && o.age_max == r.age_max
            });
            if dup {
                return Err(bad(
                    &format!("distance_rings[{i}]"),
                    "duplicate eco_region/terrain/age band".into(),
                ));
            }
        }
        let fl = &self.find_locations;
        if fl.row.trim().is_empty() {
            return Err(bad(
                "find_locations.row",
                "must name the CSV row used".into(),
            ));
        }
        if fl.shares.is_empty() {
            return Err(bad(
                "find_locations.shares",
                "at least one share is required".into(),
            ));
        }
        let mut total = 0.0;
        for (i, s) in fl.shares.iter().enumerate() {
            let field = format!("find_locations.shares[{i}]");
            if !(s.percent > 0.0 && s.percent <= 100.0) {
                return Err(bad(
                    &format!("{field}.percent"),
                    format!("{} is outside (0, 100]", s.percent),
                ));
            }
            if s.source.trim().is_empty() {
                return Err(bad(&format!("{field}.source"), "must not be empty".into()));
            }
            if fl.shares[..i].iter().any(|o| o.feature == s.feature) {
                return Err(bad(&format!("{field}.feature"), "listed twice".into()));
            }
            total += s.percent;
        }
        // Published shares are rounded to whole percents: allow half a percent each.
        let slack = 0.5 * fl.shares.len() as f64;
        if total > 100.0 + slack {
            return Err(bad(
                "find_locations.shares",
                format!("percents add up to {total}, over 100 (+{slack} rounding)"),
            ));
        }
        Ok(())
    }
}

fn validate_ring(r: &DistanceRing) -> Result<(), (&'static str, String)> {
    if r.source.trim().is_empty() {
        return Err(("source", "must not be empty".into()));
    }
    if let (Some(lo), Some(hi)) = (r.age_min, r.age_max)
        && lo > hi
    {
        return Err(("age_max", format!("{hi} is below age_min {lo}")));
    }
    let miles = [Some(r.p25_mi), Some(r.p50_mi), r.p75_mi, Some(r.p95_mi)];
    let mut last = 0.0;
    for (name, v) in ["p25_mi", "p50_mi", "p75_mi", "p95_mi"]
        .into_iter()
        .zip(miles)
    {
        if let Some(v) = v {
            if !(v > 0.0 && v.is_finite()) {
                return Err((name, format!("{v} must be a positive distance")));
            }
            if v < last {
                return Err((
                    name,
                    format!("{v} is below the previous percentile's {last}"),
                ));
            }
            last = v;
        }
    }
    let pairs = [
        ("p25_km", Some(r.p25_mi), Some(r.p25_km)),
        ("p50_km", Some(r.p50_mi), Some(r.p50_km)),
        ("p75_km", r.p75_mi, r.p75_km),
        ("p95_km", Some(r.p95_mi), Some(r.p95_km)),
    ];
    for (name, mi, km) in pairs {
        match (mi, km) {
            (Some(mi), Some(km)) if (mi * KM_PER_MILE - km).abs() > 0.0006 => {
                return Err((
                    name,
                    format!(
                        "{km} km does not equal {mi} mi × 1.609344 = {:.3} km",
                        mi * KM_PER_MILE
                    ),
                ));
            }
            (Some(_), None) | (None, Some(_)) => {
                return Err((
                    name,
                    "give the percentile in both miles and km, or in neither".into(),
                ));
            }
            _ => {}
        }
    }
    Ok(())
}
