//! The one reader of scenario and mission files (TOML), shared by the simulator and the GCS.
//!
//! A scenario file names the map it uses, the briefing the GCS gets (E0 of the paper's
//! Eq. 1) and the hidden ground truth only the simulator sees (the person's trajectory and
//! final location, the clues placed along and around it, by clue library id). Its
//! `[briefing]` and `map` alone are a mission file ([`MissionFile`]): what the GCS may read.
//!
//! Paths in `map` are relative to the file. Clue ids refer to
//! `knowledge_base/clues/library.toml`; the profile to `knowledge_base/profiles/`.

use cairn_proto::{
    Daylight, DroneId, GeoPoint, GeoPolygon, LatLon, MissionBriefing, MissionId, Subject, Weather,
};
use geo::Contains;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

use crate::KnowledgeBase;
use crate::map::MapData;

/// A scenario that could not be read or is inconsistent; names the file, the entry and the
/// field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct ScenarioError {
    pub file: String,
    /// Dotted path of the offending entry, e.g. `truth.clues[2].clue`.
    pub field: String,
    pub message: String,
}

/// A maker of errors for `file`: `bad(field, message)`.
fn errors_in(file: &str) -> impl Fn(&str, String) -> ScenarioError + '_ {
    move |field, message| ScenarioError {
        file: file.to_owned(),
        field: field.to_owned(),
        message,
    }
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

/// Most drones one mission file may name (`uav-1` .. `uav-64`).
pub const MAX_DRONES: usize = 64;

impl BriefingSpec {
    /// Checks the briefing against its map and the knowledge base: a known profile, valid
    /// positions, a valid geofence holding the LKP and home, and the LKP on the map.
    pub fn validate(
        &self,
        file: &str,
        map: &MapData,
        kb: &KnowledgeBase,
    ) -> Result<(), ScenarioError> {
        let bad = errors_in(file);
        if kb.profile(&self.profile).is_none() {
            return Err(bad(
                "briefing.profile",
                format!("no profile `{}` in the knowledge base", self.profile),
            ));
        }
        if !(self.minutes_since_lkp.is_finite() && self.minutes_since_lkp >= 0.0) {
            return Err(bad(
                "briefing.minutes_since_lkp",
                format!("{} must be >= 0", self.minutes_since_lkp),
            ));
        }
        if self.drones == 0 || usize::from(self.drones) > MAX_DRONES {
            return Err(bad(
                "briefing.drones",
                format!("{} must be in 1..={MAX_DRONES}", self.drones),
            ));
        }
        let fence = GeoPolygon::new(self.geofence.clone());
        fence
            .check()
            .map_err(|m| bad("briefing.geofence", m.to_string()))?;
        let fence_geo = fence.to_geo();
        for (field, p) in [("briefing.lkp", &self.lkp), ("briefing.home", &self.home)] {
            if !p.is_valid() {
                return Err(bad(field, "not a WGS84 position".into()));
            }
            if !fence_geo.contains(&p.to_geo()) {
                return Err(bad(field, "outside the geofence".into()));
            }
        }
        let (s, w, n, e) = map.bounds();
        if !((s..=n).contains(&self.lkp.lat) && (w..=e).contains(&self.lkp.lon)) {
            return Err(bad("briefing.lkp", "outside the map".into()));
        }
        // The planner and the sensors' model need the map wherever a drone may fly.
        if let Some((i, p)) = self
            .geofence
            .iter()
            .enumerate()
            .find(|(_, p)| !((s..=n).contains(&p.lat) && (w..=e).contains(&p.lon)))
        {
            return Err(bad(
                &format!("briefing.geofence[{i}]"),
                format!(
                    "{:.6},{:.6} is off the map (which covers lat {s:.6}..{n:.6}, lon \
                     {w:.6}..{e:.6}): the map must cover the whole geofence",
                    p.lat, p.lon
                ),
            ));
        }
        Ok(())
    }

    /// Drone ids `uav-1` .. `uav-N`.
    pub fn drone_ids(&self, n: usize) -> Vec<DroneId> {
        (1..=n)
            .filter_map(|i| DroneId::new(format!("uav-{i}")).ok())
            .collect()
    }

    /// The wire briefing (the one briefing builder): altitudes from the map's terrain, `n`
    /// drones, `map_ref` as the map's name on the wire.
    pub fn to_briefing(&self, map: &MapData, map_ref: &str, n: usize) -> MissionBriefing {
        let ground = |p: &LatLon| {
            map.elevation
                .as_ref()
                .and_then(|g| g.elevation_at(*p))
                .unwrap_or(0.0)
        };
        let home_alt = ground(&self.home);
        let lkp_alt = ground(&self.lkp);
        MissionBriefing {
            mission: self.mission.clone(),
            subject: Subject {
                profile: self.profile.clone(),
                age_years: self.age_years,
                description: self.description.clone(),
            },
            lkp: GeoPoint::new(self.lkp.lat, self.lkp.lon, lkp_alt, lkp_alt - home_alt),
            minutes_since_lkp: self.minutes_since_lkp,
            weather: self.weather,
            daylight: self.daylight,
            map_ref: map_ref.to_owned(),
            home: GeoPoint::new(self.home.lat, self.home.lon, home_alt, 0.0),
            drones: self.drone_ids(n),
            geofence: Some(GeoPolygon::new(self.geofence.clone())),
        }
    }
}

/// The part of a scenario file the GCS may read: its id, map and `[briefing]`. Any other
/// top-level section (the hidden `[truth]`) is skipped unread; [`MissionFile::has_truth`]
/// says whether there was one.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct MissionFile {
    pub id: String,
    /// Map file, relative to the mission file.
    pub map: String,
    pub briefing: BriefingSpec,
    #[serde(skip)]
    has_truth: bool,
}

impl MissionFile {
    /// Parses a mission file (or a scenario file's mission part).
    pub fn parse(file: &str, text: &str) -> Result<MissionFile, ScenarioError> {
        let bad = errors_in(file);
        let table: toml::Table = toml::from_str(text).map_err(|e| bad("toml", e.to_string()))?;
        let has_truth = table.contains_key("truth");
        let mut m: MissionFile = table
            .try_into()
            .map_err(|e: toml::de::Error| bad("toml", e.to_string()))?;
        m.has_truth = has_truth;
        Ok(m)
    }

    /// Reads a mission file and its map and validates the briefing against both and the
    /// knowledge base.
    pub fn load(
        path: impl AsRef<Path>,
        kb: &KnowledgeBase,
    ) -> Result<(MissionFile, MapData), ScenarioError> {
        load_file(
            path.as_ref(),
            MissionFile::parse,
            |m| &m.map,
            |m, file, map| m.briefing.validate(file, map, kb),
        )
    }

    /// Whether the file also held a `[truth]` section (which was not read).
    pub fn has_truth(&self) -> bool {
        self.has_truth
    }

    /// The map's path, resolved against the mission file's folder.
    pub fn map_path(&self, mission_path: &Path) -> PathBuf {
        map_path(mission_path, &self.map)
    }
}

/// Reads `path`, parses it, loads the map it names (relative to it) and validates.
fn load_file<T>(
    path: &Path,
    parse: impl Fn(&str, &str) -> Result<T, ScenarioError>,
    map_of: impl Fn(&T) -> &str,
    validate: impl Fn(&T, &str, &MapData) -> Result<(), ScenarioError>,
) -> Result<(T, MapData), ScenarioError> {
    let file = path.display().to_string();
    let text = read(&file, path)?;
    let value = parse(&file, &text)?;
    let map = load_map(&file, &map_path(path, map_of(&value)))?;
    validate(&value, &file, &map)?;
    Ok((value, map))
}

fn read(file: &str, path: &Path) -> Result<String, ScenarioError> {
    std::fs::read_to_string(path).map_err(|e| errors_in(file)("file", e.to_string()))
}

fn load_map(file: &str, map_path: &Path) -> Result<MapData, ScenarioError> {
    MapData::load(map_path).map_err(|e| errors_in(file)("map", e.to_string()))
}

fn map_path(file_path: &Path, map: &str) -> PathBuf {
    file_path
        .parent()
        .unwrap_or_else(|| Path::new("."))
        .join(map)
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
        load_file(
            path.as_ref(),
            ScenarioFile::parse,
            |s| &s.map,
            |s, file, map| s.validate(file, map, kb),
        )
    }

    /// Parses the TOML (structure only; [`ScenarioFile::validate`] checks consistency).
    pub fn parse(file: &str, text: &str) -> Result<ScenarioFile, ScenarioError> {
        toml::from_str(text).map_err(|e| errors_in(file)("toml", e.to_string()))
    }

    /// The map's path, resolved against the scenario file's folder.
    pub fn map_path(&self, scenario_path: &Path) -> PathBuf {
        map_path(scenario_path, &self.map)
    }

    /// Checks the scenario against its map and the knowledge base.
    pub fn validate(
        &self,
        file: &str,
        map: &MapData,
        kb: &KnowledgeBase,
    ) -> Result<(), ScenarioError> {
        let bad = errors_in(file);
        if let Some(s) = &self.kb_scenario
            && kb.scenario(s).is_none()
        {
            return Err(bad(
                "kb_scenario",
                format!("no scenario `{s}` in knowledge_base/scenarios/"),
            ));
        }
        self.briefing.validate(file, map, kb)?;
        let b = &self.briefing;
        let fence_geo = GeoPolygon::new(b.geofence.clone()).to_geo();
        let inside = |p: &LatLon| fence_geo.contains(&p.to_geo());
        let (s, w, n, e) = map.bounds();
        let on_map = |p: &LatLon| (s..=n).contains(&p.lat) && (w..=e).contains(&p.lon);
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
        self.briefing.drone_ids(usize::from(self.briefing.drones))
    }

    /// The wire briefing (`cairn_proto::MissionBriefing`); altitudes from the map's terrain.
    pub fn briefing(&self, map: &MapData) -> MissionBriefing {
        self.briefing
            .to_briefing(map, &map.file, usize::from(self.briefing.drones))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/missions");

    #[test]
    fn a_scenarios_briefing_is_a_mission_file_and_its_truth_is_not_read() {
        let kb = KnowledgeBase::embedded().unwrap();
        let path = Path::new(DIR).join("lost_girl_bear_lake.toml");
        let (m, map) = MissionFile::load(&path, &kb).unwrap();
        assert!(m.has_truth());
        let (s, _) = ScenarioFile::load(&path, &kb).unwrap();
        assert_eq!(m.briefing, s.briefing);
        // The one briefing builder: both readers give the same wire briefing.
        assert_eq!(
            m.briefing
                .to_briefing(&map, &map.file, usize::from(m.briefing.drones)),
            s.briefing(&map)
        );
    }

    #[test]
    fn a_briefing_with_the_lkp_outside_the_geofence_is_refused_naming_the_field() {
        let kb = KnowledgeBase::embedded().unwrap();
        let path = Path::new(DIR).join("lost_girl_bear_lake.toml");
        let (mut m, map) = MissionFile::load(&path, &kb).unwrap();
        m.briefing.lkp = m.briefing.lkp.destination(0.0, 50_000.0);
        let e = m.briefing.validate("x.toml", &map, &kb).unwrap_err();
        assert_eq!(
            (e.file.as_str(), e.field.as_str()),
            ("x.toml", "briefing.lkp")
        );
        m.briefing.profile = "astronaut".into();
        let e = m.briefing.validate("x.toml", &map, &kb).unwrap_err();
        assert_eq!(e.field, "briefing.profile");
    }
}
