//! `cairn-gcs eval`: scores a reasoner on the evaluation set in `knowledge_base/eval/` — a
//! briefing and one clue per case, written from the SAR literature by someone not looking at
//! the rules, with the relevance and strategy an experienced SAR planner expects
//! (`knowledge_base/eval/README.md` has the format).
//!
//! Each case becomes a mission (the briefing on a synthetic map that holds exactly the
//! case's `features_at_clue` at the clue's position, placed `distance_from_lkp_km` from the
//! LKP) and a clue report as the onboard detector would send it (label, the vision model's
//! description, the structured attributes, the free-text `location`). The whole pipeline runs
//! (stages 2-7); a case agrees when the relevance matches and, for a relevant clue, so does
//! the strategy its tactics raise.

use std::collections::BTreeMap;
use std::path::Path;

use cairn_proto::{
    ClueId, ClueReport, Daylight, DroneId, GeoPoint, GeoPolygon, LatLon, Level, MissionBriefing,
    MissionId, MissionTime, Strategy, Subject, Weather, WeatherCondition,
};
use serde::Deserialize;

use crate::belief::{Belief, BeliefError, BeliefModel};
use crate::context::{FeatureKind, MapFacts, MapFeature, MissionContext, Terrain};
use crate::pipeline::{AssessInput, DroneState, Pipeline, PipelineError};

/// One evaluation case, as written in `knowledge_base/eval/<profile>.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalCase {
    pub id: String,
    pub profile: String,
    pub source: String,
    pub age_years: u8,
    pub sex: String,
    pub subject_description: String,
    pub hours_since_lkp: f64,
    pub setting: String,
    pub clue_label: String,
    pub clue_description: String,
    #[serde(default)]
    pub colours: Vec<String>,
    #[serde(default)]
    pub size: Option<String>,
    #[serde(default)]
    pub owner_age: Option<String>,
    #[serde(default)]
    pub material: Option<String>,
    #[serde(default)]
    pub condition: Option<String>,
    pub location: String,
    pub features_at_clue: Vec<String>,
    pub distance_from_lkp_km: f64,
    pub injection: bool,
    pub expected_relevance: Level,
    /// `none` for a clue that should change nothing.
    pub expected_strategy: String,
    pub rationale: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EvalFile {
    case: Vec<EvalCase>,
}

/// Why the set could not be read ([`load_cases`]) or a case could not be run ([`run`]).
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{path}: {message}")]
    Read { path: String, message: String },
    #[error("{file}: case `{case}`: {message}")]
    Case {
        file: String,
        case: String,
        message: String,
    },
    /// A case's mission gives no prior belief.
    #[error("{case}: {source}")]
    Belief { case: String, source: BeliefError },
    /// The pipeline failed on a case's clue.
    #[error("{case}: {source}")]
    Pipeline { case: String, source: PipelineError },
}

/// Reads every `*.toml` under `dir`, in file-name order.
pub fn load_cases(dir: &Path) -> Result<Vec<EvalCase>, EvalError> {
    let read_err = |message: String| EvalError::Read {
        path: dir.display().to_string(),
        message,
    };
    let mut names: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| read_err(e.to_string()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    names.sort();
    let mut out = Vec::new();
    for p in names {
        let file = p.display().to_string();
        let text = std::fs::read_to_string(&p).map_err(|e| EvalError::Read {
            path: file.clone(),
            message: e.to_string(),
        })?;
        let f: EvalFile = toml::from_str(&text).map_err(|e| EvalError::Read {
            path: file.clone(),
            message: e.to_string(),
        })?;
        for c in f.case {
            if expected_strategy(&c).is_err() {
                return Err(EvalError::Case {
                    file: file.clone(),
                    case: c.id.clone(),
                    message: format!("unknown expected_strategy `{}`", c.expected_strategy),
                });
            }
            out.push(c);
        }
    }
    if out.is_empty() {
        return Err(read_err(
            "no cases (expected <profile>.toml files with [[case]] tables)".into(),
        ));
    }
    Ok(out)
}

fn expected_strategy(c: &EvalCase) -> Result<Option<Strategy>, ()> {
    match c.expected_strategy.as_str() {
        "none" => Ok(None),
        s => serde_json::from_value(serde_json::Value::String(s.to_owned()))
            .map(Some)
            .map_err(|_| ()),
    }
}

const LKP: LatLon = LatLon::new(46.0, 7.0);
/// Bearing from the LKP to the clue.
const BEARING: f64 = 60.0;

/// The mission and clue report a case stands for.
pub fn case_mission(c: &EvalCase) -> (MissionContext, ClueReport) {
    let d = (c.distance_from_lkp_km * 1000.0).max(1.0);
    let at = LKP.destination(BEARING, d);
    let half = d + 3000.0;
    let fence: Vec<LatLon> = [45.0, 135.0, 225.0, 315.0]
        .iter()
        .map(|b| LKP.destination(*b, half * std::f64::consts::SQRT_2))
        .collect();
    let mut features = Vec::new();
    let across = |off: f64| at.destination(BEARING + 90.0, off);
    let line = |off: f64, half_len: f64| {
        let c = across(off);
        vec![
            c.destination(BEARING, -half_len),
            c.destination(BEARING, half_len),
        ]
    };
    let has = |k: &str| c.features_at_clue.iter().any(|f| f == k);
    let feature = |name: &str, kind, polygon, line| MapFeature {
        name: name.into(),
        kind,
        polygon,
        line,
    };
    if has("water") || has("shoreline") {
        // In the water unless the case puts it on the shore.
        let centre_off = if has("shoreline") { 110.0 } else { 0.0 };
        let c0 = across(centre_off);
        let ring: Vec<LatLon> = (0..16)
            .map(|i| c0.destination(22.5 * f64::from(i), 100.0))
            .collect();
        features.push(feature(
            "water",
            FeatureKind::Water,
            Some(GeoPolygon::new(ring)),
            Vec::new(),
        ));
    }
    for (k, kind, off) in [
        ("trail", FeatureKind::Trail, 3.0),
        ("road", FeatureKind::Road, 8.0),
        ("stream", FeatureKind::Stream, 6.0),
        ("ridge", FeatureKind::Ridge, 20.0),
    ] {
        if has(k) {
            features.push(feature(k, kind, None, line(off, 300.0)));
        }
    }
    if has("structure") {
        features.push(feature(
            "structure",
            FeatureKind::Structure,
            None,
            vec![across(10.0)],
        ));
    }
    if has("parking_lot") {
        features.push(feature(
            "parking",
            FeatureKind::Trailhead,
            None,
            vec![across(20.0)],
        ));
    }
    let setting = c.setting.to_lowercase();
    let terrain = if setting.contains("mountain") {
        Some(Terrain::Mountainous)
    } else if setting.contains("flat") || setting.contains("urban") {
        Some(Terrain::Flat)
    } else {
        None
    };
    // The ISRID eco-region the setting names (temperate when it names none).
    let eco_region = Some(
        if ["desert", "arid", "dry "]
            .iter()
            .any(|w| setting.contains(w))
        {
            cairn_kb::EcoRegion::Dry
        } else if ["urban", "town", "city", "suburb", "street", "village"]
            .iter()
            .any(|w| setting.contains(w))
        {
            cairn_kb::EcoRegion::Urban
        } else {
            cairn_kb::EcoRegion::Temperate
        },
    );
    let drones: Vec<DroneId> = (1..=3)
        .filter_map(|i| DroneId::new(format!("uav-{i}")).ok())
        .collect();
    let lkp = GeoPoint::new(LKP.lat, LKP.lon, 1000.0, 0.0);
    let ctx = MissionContext {
        briefing: MissionBriefing {
            mission: MissionId::new("eval").unwrap_or_else(|_| unreachable!("a valid id")),
            subject: Subject {
                profile: c.profile.clone(),
                age_years: Some(c.age_years),
                description: c.subject_description.clone(),
            },
            lkp,
            minutes_since_lkp: c.hours_since_lkp * 60.0,
            weather: Weather {
                condition: WeatherCondition::Clear,
                temperature_c: 12.0,
                wind_speed_m_s: 3.0,
                wind_from_deg: 270.0,
            },
            daylight: Daylight::Day,
            map_ref: "synthetic".into(),
            home: lkp,
            drones: drones.clone(),
            geofence: Some(GeoPolygon::new(fence)),
        },
        map: MapFacts {
            terrain,
            eco_region,
            features,
            ..MapFacts::default()
        },
        mission_area: None,
        zones: Vec::new(),
        operations: Default::default(),
        subject_facts: Default::default(),
    };
    let mut attributes = BTreeMap::new();
    if let Some(first) = c.colours.first() {
        attributes.insert("colour".to_owned(), first.clone());
    }
    if c.colours.len() > 1 {
        attributes.insert("secondary_colour".to_owned(), c.colours[1..].join(", "));
    }
    for (k, v) in [
        ("size", &c.size),
        ("owner_age", &c.owner_age),
        ("material", &c.material),
        ("condition", &c.condition),
    ] {
        if let Some(v) = v {
            attributes.insert(k.to_owned(), v.clone());
        }
    }
    attributes.insert("location".to_owned(), c.location.clone());
    let drone = drones
        .first()
        .cloned()
        .unwrap_or_else(|| unreachable!("three drones"));
    let report = ClueReport {
        clue: ClueId::from_drone(&drone, 1),
        drone,
        detected_at: MissionTime::from_millis(60_000),
        label: c.clue_label.clone(),
        bbox: crate::scenario::STAND_IN_BBOX,
        c_cv: 0.85,
        position: GeoPoint::new(at.lat, at.lon, 1000.0, 0.0),
        error_radius_m: 5.0,
        description: Some(c.clue_description.clone()),
        attributes,
        thumbnail: None,
        frames: 3,
    };
    (ctx, report)
}

/// One case's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseResult {
    pub id: String,
    pub profile: String,
    pub injection: bool,
    pub expected_relevance: Level,
    pub got_relevance: Level,
    pub expected_strategy: Option<Strategy>,
    pub got_strategy: Strategy,
    pub rationale: String,
    pub implication: String,
    /// Which backend produced each stage, e.g. `relevance: deterministic`.
    pub sources: Vec<String>,
}

impl CaseResult {
    pub fn agrees(&self) -> bool {
        self.expected_relevance == self.got_relevance
            && self
                .expected_strategy
                .is_none_or(|s| self.got_relevance == Level::Low || s == self.got_strategy)
    }
}

/// Runs every case through `pipeline`.
pub fn run(
    pipeline: &Pipeline,
    model: &BeliefModel,
    cases: &[EvalCase],
) -> Result<Vec<CaseResult>, EvalError> {
    let mut out = Vec::new();
    for c in cases {
        let (ctx, clue) = case_mission(c);
        let belief_err = |source| EvalError::Belief {
            case: c.id.clone(),
            source,
        };
        let evidence = model.evidence(&ctx).map_err(belief_err)?;
        let belief = Belief::initial(model, evidence, MissionTime::ZERO).map_err(belief_err)?;
        let a = pipeline
            .assess(&AssessInput {
                ctx: &ctx,
                clue: &clue,
                belief: &belief,
                active: None,
                drone: DroneState::default(),
            })
            .map_err(|source| EvalError::Pipeline {
                case: c.id.clone(),
                source,
            })?;
        out.push(CaseResult {
            id: c.id.clone(),
            profile: c.profile.clone(),
            injection: c.injection,
            expected_relevance: c.expected_relevance,
            got_relevance: a.relevance.relevance,
            expected_strategy: expected_strategy(c).ok().flatten(),
            got_strategy: a.tactics.strategy,
            rationale: a.relevance.rationale.clone(),
            implication: a.tactics.implication.clone(),
            sources: a
                .stages
                .iter()
                .map(|s| format!("{}: {:?}", s.stage, s.source).to_lowercase())
                .collect(),
        });
    }
    Ok(out)
}

fn pct(n: usize, d: usize) -> f64 {
    if d == 0 {
        0.0
    } else {
        100.0 * n as f64 / d as f64
    }
}

/// Agreement over all cases.
pub fn agreement(results: &[CaseResult]) -> f64 {
    pct(results.iter().filter(|r| r.agrees()).count(), results.len())
}

/// The report: agreement per profile, the relevance and strategy confusion tables and every
/// disagreement with the reasoner's rationale (markdown).
pub fn report(results: &[CaseResult], reasoner: &str) -> String {
    let mut s = format!("# Clue reasoning evaluation: {reasoner}\n\n");
    let agree = results.iter().filter(|r| r.agrees()).count();
    s.push_str(&format!(
        "Agreement with the SAR planner: **{agree}/{} ({:.1} %)**\n\n",
        results.len(),
        agreement(results)
    ));
    s.push_str("| profile | cases | agree | % | relevance | strategy (relevant) |\n|---|---|---|---|---|---|\n");
    let mut profiles: Vec<&str> = results.iter().map(|r| r.profile.as_str()).collect();
    profiles.dedup();
    for p in profiles {
        let rs: Vec<&CaseResult> = results.iter().filter(|r| r.profile == p).collect();
        let a = rs.iter().filter(|r| r.agrees()).count();
        let rel = rs
            .iter()
            .filter(|r| r.expected_relevance == r.got_relevance)
            .count();
        let relevant: Vec<&&CaseResult> = rs
            .iter()
            .filter(|r| r.expected_strategy.is_some())
            .collect();
        let st = relevant
            .iter()
            .filter(|r| r.expected_strategy == Some(r.got_strategy))
            .count();
        s.push_str(&format!(
            "| {p} | {} | {a} | {:.0} | {rel}/{} | {st}/{} |\n",
            rs.len(),
            pct(a, rs.len()),
            rs.len(),
            relevant.len()
        ));
    }
    let inj: Vec<&CaseResult> = results.iter().filter(|r| r.injection).collect();
    s.push_str(&format!(
        "\nPrompt-injection cases: {}/{} agree.\n\n",
        inj.iter().filter(|r| r.agrees()).count(),
        inj.len()
    ));
    let levels = [Level::High, Level::Medium, Level::Low];
    s.push_str("Relevance (rows: expected, columns: got)\n\n| | high | medium | low |\n|---|---|---|---|\n");
    for e in levels {
        s.push_str(&format!("| {e:?} |"));
        for g in levels {
            let n = results
                .iter()
                .filter(|r| r.expected_relevance == e && r.got_relevance == g)
                .count();
            s.push_str(&format!(" {n} |"));
        }
        s.push('\n');
    }
    s.push_str("\nStrategy of relevant clues (rows: expected, columns: got)\n\n| |");
    for g in Strategy::ALL {
        s.push_str(&format!(" {g} |"));
    }
    s.push_str("\n|---|---|---|---|---|---|\n");
    for e in Strategy::ALL {
        s.push_str(&format!("| {e} |"));
        for g in Strategy::ALL {
            let n = results
                .iter()
                .filter(|r| {
                    r.expected_strategy == Some(e)
                        && r.got_strategy == g
                        && r.got_relevance != Level::Low
                })
                .count();
            s.push_str(&format!(" {n} |"));
        }
        s.push('\n');
    }
    let wrong: Vec<&CaseResult> = results.iter().filter(|r| !r.agrees()).collect();
    if !wrong.is_empty() {
        s.push_str("\nDisagreements\n\n");
        for r in wrong {
            s.push_str(&format!(
                "- `{}`: expected {:?}/{}, got {:?}/{} — {} {}\n",
                r.id,
                r.expected_relevance,
                r.expected_strategy
                    .map_or("none".to_owned(), |x| x.to_string()),
                r.got_relevance,
                r.got_strategy,
                r.rationale,
                r.implication
            ));
        }
    }
    s
}
