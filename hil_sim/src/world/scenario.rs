//! A scenario file (TOML): the map it uses, the briefing the GCS gets (E0 of the paper's
//! Eq. 1) and the hidden ground truth only the simulator sees (the person's trajectory and
//! final location, the clues placed along and around it, by clue library id).
//!
//! Paths in `map` are relative to the scenario file. Clue ids refer to
//! `knowledge_base/clues/library.toml`; the profile to `knowledge_base/profiles/`.

use cairn_kb::KnowledgeBase;
use cairn_proto::{
    Daylight, DroneId, GeoPoint, GeoPolygon, LatLon, MissionBriefing, MissionId, Subject, Weather,
};
use geo::Contains;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

use super::map::MapData;

/// A scenario that could not be read or is inconsistent; names the file, the entry and the
/// field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct ScenarioError {
    pub file: String,
    /// Dotted path of the offending entry, e.g. `truth.clues[2].clue`.
    pub field: String,
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}: {}", self.file, self.field, self.message)
    }
}

/// The briefing part, as written in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BriefingSpec {
    /// Mission id (`[a-z0-9_-]`, at most 32 characters).
    pub mission: MissionId,
    /// Lost-person profile id from the knowledge base, e.g. `child_4_6`.
    pub profile: String,
    #[serde(default)]
    pub age_years: Option<u8>,
    /// The informant's description: clothing, belongings.
    pub description: String,
    pub lkp: LatLon,
    pub minutes_since_lkp: f64,
    pub weather: Weather,
    pub daylight: Daylight,
    /// Number of drones; they are named `uav-1` .. `uav-N`.
    pub drones: u8,
    /// Launch point.
    pub home: LatLon,
    /// Geofence vertices (the flight area), at least 3.
    pub geofence: Vec<LatLon>,
}

/// One point of the person's path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryPoint {
    /// Minutes since the LKP time.
    pub t_min: f64,
    pub lat: f64,
    pub lon: f64,
}

impl TrajectoryPoint {
    pub fn latlon(&self) -> LatLon {
        LatLon::new(self.lat, self.lon)
    }
}

/// A clue placed in the world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClueTruth {
    /// Clue library id.
    pub clue: String,
    pub lat: f64,
    pub lon: f64,
    /// Whether it really belongs to the lost person (ground truth for scoring, never shown
    /// to a reasoner).
    pub relevant: bool,
    /// Detector confidence to report it with, overriding the camera model's estimate (the
    /// paper's scenarios fix `C_cv` per clue).
    #[serde(default)]
    pub c_cv: Option<f64>,
    /// Fraction of the object hidden from above beyond the land cover's canopy (e.g. a cloth
    /// in a tree: 0), in [0, 1].
    #[serde(default)]
    pub extra_occlusion: Option<f64>,
    #[serde(default)]
    pub note: Option<String>,
}

impl ClueTruth {
    pub fn latlon(&self) -> LatLon {
        LatLon::new(self.lat, self.lon)
    }
}

/// What only the simulator knows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundTruth {
    /// Clue library entry whose description and attributes the camera reports for the person.
    pub person_clue: String,
    /// Overrides the library entry's description of the person (e.g. an adult subject when
    /// the library only pictures a child).
    #[serde(default)]
    pub person_description: Option<String>,
    /// Where the person is at mission start (`minutes_since_lkp`), and stays.
    pub final_location: LatLon,
    /// The path from the LKP, times increasing; the last point is the final location.
    pub trajectory: Vec<TrajectoryPoint>,
    #[serde(default)]
    pub clues: Vec<ClueTruth>,
}

/// A whole scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    pub id: String,
    pub title: String,
    /// Map file, relative to the scenario file.
    pub map: String,
    /// The knowledge base's clue-set scenario (`scenarios/paper.toml`) this one realises.
    #[serde(default)]
    pub kb_scenario: Option<String>,
    /// Where the scenario comes from.
    pub source: String,
    pub briefing: BriefingSpec,
    pub truth: GroundTruth,
}

impl ScenarioFile {
    /// Reads a scenario and its map, and validates both against the knowledge base.
    pub fn load(
        path: impl AsRef<Path>,
        kb: &KnowledgeBase,
    ) -> Result<(ScenarioFile, MapData), ScenarioError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            file: file.clone(),
            field: "file".into(),
            message: e.to_string(),
        })?;
        let scenario = ScenarioFile::parse(&file, &text)?;
        let map_path = scenario.map_path(path);
        let map = MapData::load(&map_path).map_err(|e| ScenarioError {
            file: file.clone(),
            field: "map".into(),
            message: e.to_string(),
        })?;
        scenario.validate(&file, &map, kb)?;
        Ok((scenario, map))
    }

    /// Parses the TOML (structure only; [`ScenarioFile::validate`] checks consistency).
    pub fn parse(file: &str, text: &str) -> Result<ScenarioFile, ScenarioError> {
        toml::from_str(text).map_err(|e| ScenarioError {
            file: file.to_owned(),
            field: "toml".into(),
            message: e.to_string(),
        })
    }

    /// The map's path, resolved against the scenario file's folder.
    pub fn map_path(&self, scenario_path: &Path) -> PathBuf {
        scenario_path
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(&self.map)
    }

    /// Checks the scenario against its map and the knowledge base.
    pub fn validate(
        &self,
        file: &str,
        map: &MapData,
        kb: &KnowledgeBase,
    ) -> Result<(), ScenarioError> {
        let bad = |field: &str, message: String| ScenarioError {
            file: file.to_owned(),
            field: field.to_owned(),
            message,
        };
        let b = &self.briefing;
        if kb.profile(&b.profile).is_none() {
            return Err(bad(
                "briefing.profile",
                format!("no profile `{}` in the knowledge base", b.profile),
            ));
        }
        if let Some(s) = &self.kb_scenario
            && kb.scenario(s).is_none()
        {
            return Err(bad(
                "kb_scenario",
                format!("no scenario `{s}` in knowledge_base/scenarios/"),
            ));
        }
        if !(b.minutes_since_lkp.is_finite() && b.minutes_since_lkp >= 0.0) {
            return Err(bad(
                "briefing.minutes_since_lkp",
                format!("{} must be >= 0", b.minutes_since_lkp),
            ));
        }
        if b.drones == 0 {
            return Err(bad("briefing.drones", "at least one drone".into()));
        }
        let fence = GeoPolygon::new(b.geofence.clone());
        fence.check().map_err(|m| bad("briefing.geofence", m))?;
        let fence_geo = fence.to_geo();
        let inside = |p: &LatLon| fence_geo.contains(&p.to_geo());
        for (field, p) in [("briefing.lkp", &b.lkp), ("briefing.home", &b.home)] {
            if !p.is_valid() {
                return Err(bad(field, "not a WGS84 position".into()));
            }
            if !inside(p) {
                return Err(bad(field, "outside the geofence".into()));
            }
        }
        let (s, w, n, e) = map.bounds();
        let on_map = |p: &LatLon| (s..=n).contains(&p.lat) && (w..=e).contains(&p.lon);
        if !on_map(&b.lkp) {
            return Err(bad("briefing.lkp", "outside the map".into()));
        }
        let t = &self.truth;
        if kb.clue(&t.person_clue).is_none() {
            return Err(bad(
                "truth.person_clue",
                format!("no clue `{}` in the clue library", t.person_clue),
            ));
        }
        if t.trajectory.len() < 2 {
            return Err(bad(
                "truth.trajectory",
                "at least the LKP and the final location".into(),
            ));
        }
        for (i, p) in t.trajectory.iter().enumerate() {
            let field = format!("truth.trajectory[{i}]");
            if !p.latlon().is_valid() || !on_map(&p.latlon()) {
                return Err(bad(&field, "not a position on the map".into()));
            }
            if i > 0 && p.t_min < t.trajectory[i - 1].t_min {
                return Err(bad(
                    &format!("{field}.t_min"),
                    "times must not decrease".into(),
                ));
            }
            if p.t_min > b.minutes_since_lkp + 1e-6 {
                return Err(bad(
                    &format!("{field}.t_min"),
                    format!(
                        "{} is after mission start ({} min)",
                        p.t_min, b.minutes_since_lkp
                    ),
                ));
            }
        }
        if t.trajectory[0].latlon().distance_m(&b.lkp) > 5.0 {
            return Err(bad(
                "truth.trajectory[0]",
                "the path must start at the LKP".into(),
            ));
        }
        if let Some(last) = t.trajectory.last()
            && last.latlon().distance_m(&t.final_location) > 5.0
        {
            return Err(bad(
                "truth.final_location",
                "must equal the trajectory's last point".into(),
            ));
        }
        if !inside(&t.final_location) {
            return Err(bad(
                "truth.final_location",
                "outside the geofence: the search cannot succeed".into(),
            ));
        }
        for (i, c) in t.clues.iter().enumerate() {
            let field = format!("truth.clues[{i}]");
            if kb.clue(&c.clue).is_none() {
                return Err(bad(
                    &format!("{field}.clue"),
                    format!("no clue `{}` in the clue library", c.clue),
                ));
            }
            if !c.latlon().is_valid() || !on_map(&c.latlon()) {
                return Err(bad(&field, "not a position on the map".into()));
            }
            if let Some(v) = c.c_cv
                && !(0.0..=1.0).contains(&v)
            {
                return Err(bad(
                    &format!("{field}.c_cv"),
                    format!("{v} is outside [0, 1]"),
                ));
            }
            if let Some(v) = c.extra_occlusion
                && !(0.0..=1.0).contains(&v)
            {
                return Err(bad(
                    &format!("{field}.extra_occlusion"),
                    format!("{v} is outside [0, 1]"),
                ));
            }
        }
        Ok(())
    }

    /// The drones' ids, `uav-1` .. `uav-N`.
    pub fn drone_ids(&self) -> Vec<DroneId> {
        (1..=self.briefing.drones)
            .filter_map(|i| DroneId::new(format!("uav-{i}")).ok())
            .collect()
    }

    /// The wire briefing (`cairn_proto::MissionBriefing`); altitudes from the map's terrain.
    pub fn briefing(&self, map: &MapData) -> MissionBriefing {
        let b = &self.briefing;
        let ground = |p: &LatLon| {
            map.elevation
                .as_ref()
                .and_then(|g| g.elevation_at(*p))
                .unwrap_or(0.0)
        };
        let home_alt = ground(&b.home);
        let lkp_alt = ground(&b.lkp);
        MissionBriefing {
            mission: b.mission.clone(),
            subject: Subject {
                profile: b.profile.clone(),
                age_years: b.age_years,
                description: b.description.clone(),
            },
            lkp: GeoPoint::new(b.lkp.lat, b.lkp.lon, lkp_alt, lkp_alt - home_alt),
            minutes_since_lkp: b.minutes_since_lkp,
            weather: b.weather,
            daylight: b.daylight,
            map_ref: map.file.clone(),
            home: GeoPoint::new(b.home.lat, b.home.lon, home_alt, 0.0),
            drones: self.drone_ids(),
            geofence: Some(GeoPolygon::new(b.geofence.clone())),
        }
    }
}
